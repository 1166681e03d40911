"""runtime/log.py: streamed CSV log of every Fig. 1 signal, written atomically; its reader."""

from __future__ import annotations

import math
import os
from collections import namedtuple

import numpy as np
import pytest

from chairpilot.runtime.log import CsvLog, LogError, read_log

Rec = namedtuple("Rec", "t v enable state flags")


def test_round_trip_full_precision(tmp_path):
    p = tmp_path / "log.csv"
    rows = [Rec(k * 0.02, 0.1 + k / 3.0, k % 2 == 0, "active", k) for k in range(50)]
    rows.append(Rec(1.0, math.nan, False, "fault", 256))
    with CsvLog(p, Rec._fields, flush_every=7) as log:
        for r in rows:
            log.write(r)
        assert not p.exists()  # streamed to a temporary file, moved into place on close
    assert p.read_text().splitlines()[0] == "t,v,enable,state,flags"  # header first
    cols = read_log(p)
    np.testing.assert_array_equal(cols["v"][:-1], [r.v for r in rows[:-1]])  # bit-exact
    assert math.isnan(cols["v"][-1])
    assert cols["enable"].tolist() == [float(r.enable) for r in rows]
    assert cols["state"].tolist() == [r.state for r in rows]
    assert log.rows == len(rows)


def test_failure_leaves_no_partial_file(tmp_path):
    p = tmp_path / "log.csv"
    with pytest.raises(RuntimeError):
        with CsvLog(p, Rec._fields) as log:
            log.write(Rec(0.0, 1.0, True, "active", 0))
            raise RuntimeError("boom")
    assert not p.exists()
    assert list(tmp_path.iterdir()) == []


def test_reader_errors_name_file_and_line(tmp_path):
    with pytest.raises(LogError, match="not found"):
        read_log(tmp_path / "missing.csv")
    bad = tmp_path / "bad.csv"
    bad.write_text("t,v\n0.0,1.0\n0.02\n")
    with pytest.raises(LogError, match=r"bad.csv: line 3"):
        read_log(bad)
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    with pytest.raises(LogError, match="header"):
        read_log(empty)


def test_unwritable_target_is_a_one_line_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(LogError, match="cannot create"):
        CsvLog(blocker / "log.csv", Rec._fields)


def test_a_log_is_never_written_over_a_non_regular_file(tmp_path):
    fifo = tmp_path / "log.csv"
    os.mkfifo(fifo)
    with pytest.raises(LogError, match=f"^{fifo}: .*not a regular file"):
        CsvLog(fifo, Rec._fields)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]


def test_two_logs_of_one_path_and_a_repeated_close(tmp_path):
    p = tmp_path / "log.csv"
    a, b = CsvLog(p, Rec._fields), CsvLog(p, Rec._fields)  # unique temporary names
    a.write(Rec(0.0, 1.0, True, "a", 0))
    b.write(Rec(0.0, 2.0, True, "b", 0))
    a.close()
    b.close()
    a.close()
    assert read_log(p)["state"].tolist() == ["b"]
    assert [x.name for x in tmp_path.iterdir()] == ["log.csv"]


def test_finish_keeps_the_rows_written_so_far_and_never_raises(tmp_path):
    """S11: after a signal or an exception the partial log is moved into place whole (rows
    written so far, flushed); a log without rows leaves nothing; a log that cannot be moved
    into place is dropped without an exception."""
    p = tmp_path / "log.csv"
    log = CsvLog(p, Rec._fields, flush_every=1000)
    for k in range(3):
        log.write(Rec(k * 0.02, 0.5, True, "active", 0))
    assert not p.exists() and log.finish() is True
    assert read_log(p)["t"].tolist() == [0.0, 0.02, 0.04]
    assert [x.name for x in tmp_path.iterdir()] == ["log.csv"]

    empty = CsvLog(tmp_path / "empty.csv", Rec._fields)
    assert empty.finish() is False and not (tmp_path / "empty.csv").exists()

    blocked = tmp_path / "blocked.csv"
    log = CsvLog(blocked, Rec._fields)
    log.write(Rec(0.0, 0.5, True, "active", 0))
    blocked.mkdir()  # the target became a directory meanwhile: never replaced
    assert log.finish() is False
    assert blocked.is_dir() and sorted(x.name for x in tmp_path.iterdir()) == [
        "blocked.csv", "log.csv"]


def _documented_columns() -> dict[str, list[str]]:
    """Column name -> its (unit, meaning) cells in docs/log.md's column table."""
    import re
    from pathlib import Path

    doc = Path(__file__).resolve().parents[2] / "docs" / "log.md"
    text = doc.read_text(encoding="utf-8")
    table = text[text.index("## Columns"):text.index("## Flags")]
    rows = {}
    for line in table.splitlines():
        m = re.match(r"\|\s*`([^`]+)`\s*\|(.*)\|\s*$", line)
        if m:
            rows[m.group(1)] = [c.strip() for c in m.group(2).split("|")]
    return rows


def test_docs_describe_every_column_of_both_logs_in_order():
    """docs/log.md's column table holds every column a simulated run and a real chair's run
    write (with a unit and a meaning), in the order of the simulated log; the ticks and the
    ground truth under a calibration log's names are among them."""
    from chairpilot.hw_io.device_run import RUN_LOG_FIELDS
    from chairpilot.simulation.harness import SIMULATED_LOG_FIELDS

    rows = _documented_columns()
    for name in SIMULATED_LOG_FIELDS + RUN_LOG_FIELDS:
        assert name in rows, f"docs/log.md does not describe column {name}"
        assert len(rows[name]) >= 2 and rows[name][0] and rows[name][1], name
    assert list(rows) == list(SIMULATED_LOG_FIELDS)
    assert set(RUN_LOG_FIELDS) <= set(SIMULATED_LOG_FIELDS)
    for name in ("ticks_left", "ticks_right", "x_gt", "y_gt", "theta_gt"):
        assert name in SIMULATED_LOG_FIELDS
    assert RUN_LOG_FIELDS[-2:] == ("ticks_left", "ticks_right")


# ---------------------------------------------------------------------------- S18, S11


class _FullDisk:
    """A file descriptor that takes ``budget`` bytes, then half of the next write, then fails
    with ENOSPC (a disk that fills up in the middle of a row)."""

    def __init__(self, raw, budget: int):
        self.raw, self.budget = raw, budget

    def write(self, b):
        import errno

        if self.budget <= 0:
            raise OSError(errno.ENOSPC, "No space left on device")
        n = len(b) if len(b) <= self.budget else max(1, len(b) // 2)
        n = min(n, self.budget)
        self.budget -= n
        return self.raw.write(bytes(b[:n]))

    def fileno(self):
        return self.raw.fileno()


@pytest.mark.parametrize("live", [False, True])
def test_a_full_disk_keeps_the_whole_rows_and_warns_once(tmp_path, live):
    from chairpilot.runtime.log import LogWarning

    p = tmp_path / "log.csv"
    log = CsvLog(p, Rec._fields, flush_every=1, live=live)
    header = len("t,v,enable,state,flags\n")
    row = len(",".join(["0.0", "0.5", "1", "active", "0"]) + "\n")
    log._raw = _FullDisk(log._raw, header + 3 * row + 5)  # 3 rows and part of the 4th fit
    with pytest.warns(LogWarning) as caught:
        for k in range(10):
            log.write(Rec(0.0, 0.5, True, "active", 0))  # never raises
    assert len(caught) == 1 and "No space left on device" in str(caught[0].message)
    assert "\n" not in str(caught[0].message) and str(p) in str(caught[0].message)
    log.close()  # never raises after a write failure
    assert log.rows == 10 and log.rows_written == 3 and "after 3 rows" in log.error
    cols = read_log(p)  # whole rows only: the partly written 4th is cut off
    assert len(cols["t"]) == 3


def test_a_live_log_is_in_place_and_readable_from_its_first_row(tmp_path):
    p = tmp_path / "log.csv"
    log = CsvLog(p, Rec._fields, live=True)
    assert not p.exists()  # nothing before the first row (a run that logged none leaves none)
    for k in range(5):
        log.write(Rec(k * 0.02, 0.5, True, "active", 0))
        assert len(read_log(p)["t"]) == k + 1  # every row reaches the OS in its period
    assert [x.name for x in tmp_path.iterdir()] == ["log.csv"]  # no temporary file left
    log.close()
    assert len(read_log(p)["t"]) == 5


def test_a_killed_run_leaves_its_log_readable_under_its_own_name(tmp_path):
    """SIGKILL in the middle of a run (no handler can run): the log is there, whole rows up to
    the last period."""
    import signal
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    p = tmp_path / "run.csv"
    code = f"""
import os, signal
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.loop import make_loop_config, run_loop
from chairpilot.runtime.trajectory import waypoint_trajectory
from chairpilot.simulation.sim_chair import SimChair
d = load_design({str(root / "tests/data/sim/design_minimal.json")!r})
traj = waypoint_trajectory([(0.0, 0.0), (4.0, 0.0)], limits=d.limits, speed=0.5)
chair = SimChair(plant=d.plant, geometry=d.geometry, ts=d.ts, limits=d.limits)
cfg = make_loop_config(d, traj, controller="pid")
def kill(rec):
    if rec.k == 300:
        os.kill(os.getpid(), signal.SIGKILL)
run_loop(chair, cfg, clock=SimClock(d.ts), log={str(p)!r}, on_record=kill)
"""
    env = {**__import__("os").environ, "PYTHONPATH": str(root)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == -signal.SIGKILL, out.stderr
    cols = read_log(p)
    assert len(cols["t"]) == 301 and cols["k"][-1] == 300.0
    assert [x.name for x in tmp_path.iterdir()] == ["run.csv"]
