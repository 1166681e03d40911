"""chairpilot.runtime.logproc: the MCAP run log written by a logger process over a shared-memory
ring. The file is the in-process writer's, byte for byte; a full ring drops and counts, never
blocks; a failing disk in the logger is one warning and the run goes on; a dead parent leaves a
whole file; the logger never outlives its log."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import pytest

from chairpilot.runtime.log import LogError, LogWarning
from chairpilot.runtime.logproc import ProcessLog, process_log_available
from chairpilot.runtime.mcaplog import McapLog, open_log, read_mcap_log
from chairpilot.runtime.model import load_model
from chairpilot.runtime.trajectory import load_path

from test_mcaplog import FIELDS, rows

pytestmark = pytest.mark.skipif(not process_log_available(),
                                reason="no anonymous shared memory on this platform")
WRITER = "chairpilot.runtime.mcaplog:McapLog"


class SlowMcap(McapLog):
    """The MCAP writer with a slow disk: 2 ms per record (a logger that falls behind)."""

    def write(self, record):
        time.sleep(0.002)
        super().write(record)


class FailingMcap(McapLog):
    """The MCAP writer on a disk that fails after 50 records (``errno`` from the options)."""

    def __init__(self, path, fields, *, code=errno.ENOSPC, **kw):
        super().__init__(path, fields, **kw)
        self._code = code

    def write(self, record):
        if self.rows == 50:
            raise OSError(self._code, os.strerror(self._code))
        super().write(record)


@pytest.fixture(scope="module")
def door():
    m = load_model()
    return load_path("door", limits=m.limits, wheelbase=m.geometry.wheelbase)


def odd_rows(n: int = 700):
    """The rows of test_mcaplog with values that do not fit the ring (None, a text in a number
    column) and a text first seen late."""
    for r in rows(n):
        r = list(r)
        k = r[1]
        if k == 100:
            r[4] = None
        if k == 200:
            r[8] = "n/a"
        if k >= 300:
            r[10] = "fault"
        yield tuple(r)


def _in_process(path, records, scene):
    with McapLog(path, FIELDS, scene=scene) as log:
        for r in records:
            log.write(r)
    return path.read_bytes()


def _loggers() -> list[int]:
    """The logger processes that are children of this one (zombies included)."""
    found = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == os.getpid() and b"chairpilot.runtime.logproc" in cmd:
            found.append(int(d.name))
    return found


def _gone(pid: int) -> bool:
    """The process has ended (no such process, or a zombie that nobody waits for)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return True
    return stat.rsplit(")", 1)[1].split()[0] == "Z"


@pytest.mark.parametrize("capacity, when_full", [(4096, "drop"), (5, "wait")])
def test_the_file_is_byte_for_byte_the_in_process_writers(tmp_path, door, capacity, when_full):
    """Same records, same bytes: floats, ints, bools, texts, NaN, None, a text in a number
    column, a text first seen late; with a ring that wraps around over a hundred times."""
    path = tmp_path / "proc.mcap"
    log = ProcessLog(path, FIELDS, writer=WRITER, options={"scene": door}, capacity=capacity,
                     when_full=when_full)
    for r in odd_rows():
        log.write(r)
    log.close()
    assert log.dropped == 0 and log.error is None and log.rows == 700
    assert path.read_bytes() == _in_process(tmp_path / "inproc.mcap", odd_rows(), door)
    cols = read_mcap_log(path)
    assert cols["state"][-1] == "fault" and str(cols["v"][200]) == "n/a"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["inproc.mcap", "proc.mcap"]


def test_open_log_writes_mcap_through_the_logger_process(tmp_path, door):
    log = open_log(tmp_path / "a.mcap", FIELDS, scene=door)
    assert isinstance(log, ProcessLog)
    for r in rows(50):
        log.write(r)
    log.close()
    assert log.path.read_bytes() == _in_process(tmp_path / "b.mcap", rows(50), door)


def test_a_full_ring_drops_and_counts_rows_with_one_warning(tmp_path):
    """A logger that falls behind (2 ms a record) behind a ring of 8: the loop never waits,
    the records that find no room are counted, one warning line; the file holds the others
    in order."""
    path = tmp_path / "slow.mcap"
    log = ProcessLog(path, FIELDS, writer=f"{__name__}:SlowMcap", capacity=8)
    with pytest.warns(LogWarning) as caught:
        for r in rows(300):
            log.write(r)
        log.close()
    assert len(caught) == 1 and "fell behind" in str(caught[0].message)
    assert "\n" not in str(caught[0].message) and str(path) in str(caught[0].message)
    assert log.rows == 300 and 0 < log.dropped < 300 and log.error is None
    k = read_mcap_log(path)["k"]
    assert len(k) == 300 - log.dropped and k[0] == 0 and (k[1:] > k[:-1]).all()


def test_a_simulated_run_waits_for_its_logger_and_drops_nothing(tmp_path):
    path = tmp_path / "slow.mcap"
    log = ProcessLog(path, FIELDS, writer=f"{__name__}:SlowMcap", capacity=4, when_full="wait")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for r in rows(100):
            log.write(r)
        log.close()
    assert log.dropped == 0 and len(read_mcap_log(path)["k"]) == 100


@pytest.mark.parametrize("code", [errno.ENOSPC, errno.EIO])
def test_a_write_failure_in_the_logger_is_one_warning_and_the_loop_goes_on(tmp_path, code):
    path = tmp_path / "full.mcap"
    log = ProcessLog(path, FIELDS, writer=f"{__name__}:FailingMcap", options={"code": code})
    with pytest.warns(LogWarning) as caught:
        for r in rows(400):
            log.write(r)  # never raises
            if r[1] == 100:
                time.sleep(0.5)  # (the logger reaches the failure while the loop runs)
        log.close()  # never raises after a reported failure
    assert len(caught) == 1, [str(c.message) for c in caught]
    msg = str(caught[0].message)
    assert os.strerror(code) in msg and "after 50 rows" in msg and "\n" not in msg
    assert log.error == msg and log.rows == 400
    assert log._off  # the loop stopped copying once it knew
    assert len(read_mcap_log(path)["k"]) == 50  # (this writer could still end its file)


def test_the_simulation_reports_log_error_and_dropped_rows_in_its_metrics(tmp_path,
                                                                          monkeypatch):
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation import harness

    design = load_design(Path(__file__).resolve().parents[1] / "data" / "sim"
                         / "design_minimal.json")
    for writer, key, full in (("FailingMcap", "log_error", "wait"),
                              ("SlowMcap", "log_dropped_rows", "drop")):
        monkeypatch.setattr(harness, "open_log", lambda path, fields, scene=None, **kw:
                            ProcessLog(path, fields, writer=f"{__name__}:{writer}",
                                       options={"scene": scene}, capacity=4, when_full=full))
        with pytest.warns(LogWarning):
            run = harness.simulate_run(design, "door", controller="pid",
                                       log=str(tmp_path / f"{writer}.mcap"))
        assert run.metrics["completed"] is True and run.metrics[key], writer
        other = {"log_error": "log_dropped_rows", "log_dropped_rows": "log_error"}[key]
        if key == "log_dropped_rows":
            n = len(read_mcap_log(tmp_path / f"{writer}.mcap")["t"])
            assert n + run.metrics[key] == run.metrics["steps"]
        assert other not in run.metrics


SCRIPT = r"""
import json, os, signal, sys
sys.path[:] = json.loads(sys.argv[1])
from test_mcaplog import FIELDS, rows
from chairpilot.runtime.mcaplog import open_log
log = open_log(sys.argv[2], FIELDS, when_full="wait")  # (every row: a slow start drops none)
for r in rows(500):
    log.write(r)
print(log.logger_pid, flush=True)
if sys.argv[3] == "kill":
    os.kill(os.getpid(), signal.SIGKILL)
raise RuntimeError("the loop crashed")  # uncaught: the log is never closed
"""


@pytest.mark.parametrize("how", ["kill", "raise"])
def test_a_parent_that_dies_leaves_a_whole_file_with_every_row(tmp_path, how):
    """SIGKILL (no handler runs) or an uncaught exception (nobody closes the log): the logger
    sees the end of its pipe, writes every row the ring holds and the summary, moves the file
    into place and ends."""
    path = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-c", SCRIPT, json.dumps(sys.path), str(path), how],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == (-signal.SIGKILL if how == "kill" else 1), proc.stderr
    pid = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 60
    while not _gone(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _gone(pid), "the logger outlived its parent"
    assert path.read_bytes() == _in_process(tmp_path / "ref.mcap", rows(500), None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ref.mcap", "run.mcap"]


def test_the_logger_ignores_a_ctrl_c_and_ends_with_its_log(tmp_path):
    """A Ctrl-C reaches the whole process group: the loop stops the chair and closes the log;
    the logger must not die of it first."""
    path = tmp_path / "run.mcap"
    log = ProcessLog(path, FIELDS, writer=WRITER)
    for r in rows(300):
        log.write(r)
        if r[1] == 100:
            for sig in (signal.SIGINT, signal.SIGHUP, signal.SIGTERM):
                os.kill(log.logger_pid, sig)
    log.close()
    assert len(read_mcap_log(path)["k"]) == 300 and _loggers() == []


@pytest.mark.parametrize("end", ["close", "abort", "finish", "finish_empty", "error"])
def test_no_logger_process_outlives_its_log(tmp_path, end):
    path = tmp_path / "run.mcap"
    log = ProcessLog(path, FIELDS, writer=f"{__name__}:FailingMcap" if end == "error"
                     else WRITER)
    pid = log.logger_pid
    assert _loggers() == [pid]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LogWarning)
        for r in rows(0 if end == "finish_empty" else 120):
            log.write(r)
        if end == "abort":
            log.abort()
        elif end in ("finish", "finish_empty"):
            assert log.finish() is (end == "finish")
        else:
            log.close()
    assert _loggers() == [] and _gone(pid)
    assert path.exists() is (end in ("close", "finish", "error"))
    assert [p.name for p in tmp_path.iterdir()] == ([path.name] if path.exists() else [])


def test_a_log_that_cannot_be_created_is_one_line_and_leaves_no_process(tmp_path):
    (tmp_path / "dir.mcap").mkdir()
    with pytest.raises(LogError) as exc:
        ProcessLog(tmp_path / "dir.mcap", FIELDS, writer=WRITER)
    assert "dir.mcap" in str(exc.value) and "\n" not in str(exc.value)
    assert _loggers() == []


def test_a_process_forked_from_the_loop_lets_go_of_the_loggers_pipe(tmp_path):
    """A fork of the loop's process (a helper, a multiprocessing worker) closes its copy of the
    pipe: the logger still sees its end when the loop's process dies; the log stays the
    parent's."""
    log = ProcessLog(tmp_path / "run.mcap", FIELDS, writer=WRITER)
    for r in rows(10):
        log.write(r)
    pid = os.fork()
    if pid == 0:  # the child: its copy is closed, writing and closing do nothing
        ok = log._ctrl.closed and log._status.closed
        log.write(next(rows(1)))
        log.close()
        os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    for r in list(rows(20))[10:]:
        log.write(r)
    log.close()
    assert len(read_mcap_log(log.path)["k"]) == 20


FULL = r"""
import json, resource, signal, sys, warnings
sys.path[:] = json.loads(sys.argv[1])
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (1 << 20, 1 << 20))  # (the logger inherits it)
from test_mcaplog import FIELDS, rows
from chairpilot.runtime.mcaplog import open_log
log = open_log(sys.argv[2], FIELDS)
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    for r in rows(3000):
        log.write(r)
    log.close()
print(json.dumps({"warnings": [str(w.message) for w in caught], "error": log.error,
                  "rows": log.rows, "pid": log.logger_pid}))
"""


def test_a_real_write_failure_in_the_logger_leaves_no_broken_file(tmp_path):
    """The file system refuses the logger's writes past 1 MB (RLIMIT_FSIZE, EFBIG; no fake):
    one warning line, the loop goes on, and the file, cut inside a chunk, is not finished into
    something that looks whole: nothing is left, no temporary file either."""
    path = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-c", FULL, json.dumps(sys.path), str(path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert len(out["warnings"]) == 1 and "File too large" in out["warnings"][0]
    assert out["error"] == out["warnings"][0] and out["rows"] == 3000
    assert _gone(out["pid"]) and list(tmp_path.iterdir()) == []


class StuckMcap(McapLog):
    """The MCAP writer on a disk that hangs for 3 s at the first record."""

    def write(self, record):
        if self.rows == 0:
            time.sleep(3.0)
        super().write(record)


def test_a_full_pipe_drops_and_counts_rows_and_never_blocks(tmp_path):
    """Records that go whole over the pipe (a value that is no number) while the logger hangs:
    once the pipe would be full they are dropped and counted; no write waits (a blocked write
    would keep the thread alive)."""
    import threading

    log = ProcessLog(tmp_path / "run.mcap", FIELDS, writer=f"{__name__}:StuckMcap")
    odd = [r[:8] + ("n/a",) + r[9:] if r[1] else r for r in rows(1000)]

    def loop():
        for r in odd:
            log.write(r)
    with pytest.warns(LogWarning) as caught:  # (the warnings filters are the process's)
        thread = threading.Thread(target=loop, daemon=True)
        thread.start()
        thread.join(2.5)  # the logger hangs 3 s: a write that waited for it is still in there
        assert not thread.is_alive(), "a write blocked on the full pipe"
        log.close()
    assert len(caught) == 1 and "fell behind" in str(caught[0].message)
    assert 0 < log.dropped < 1000
    assert len(read_mcap_log(log.path)["k"]) == 1000 - log.dropped
