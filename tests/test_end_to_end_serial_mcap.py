"""``chairpilot run --backend serial --log run.mcap`` end to end, then ``chairpilot plot run.mcap``.

The emulated chair runs in another process behind a pseudo-terminal, lock-stepped (it advances
one period per set-point it receives: its physics do not depend on the machine's load); the
command line runs the loop in real time, so on a loaded machine the supervisor may stop the
chair early (exit status 1): the log must hold every period the loop ran either way. Its MCAP
is written by the logger process (the loop only copies numbers into shared memory)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from test_end_to_end_serial import DESIGN, PATH_CSV, ROOT, _start_emulator, _stop

mcap_reader = pytest.importorskip("mcap.reader")
pytest.importorskip("matplotlib")


def test_a_serial_run_logs_every_period_as_mcap_and_plot_reads_it(tmp_path):
    from chairpilot.hw_io.device_run import RUN_LOG_FIELDS
    from chairpilot.runtime.mcaplog import read_mcap_log

    emu, link, _ = _start_emulator(tmp_path, "lockstep")
    log, out = tmp_path / "run.mcap", tmp_path / "run.json"
    try:
        run = subprocess.run([sys.executable, "-m", "chairpilot.cli", "run", "--backend",
                              "serial", "--port", str(link), "--design", str(DESIGN), "--path",
                              str(PATH_CSV), "--controller", "pid", "--log", str(log), "--out",
                              str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    finally:
        _stop(emu)
    metrics = json.loads(out.read_text())
    assert run.returncode == (0 if metrics["completed"] else 1), run.stderr
    assert "log_error" not in metrics and "log_dropped_rows" not in metrics, metrics
    with open(log, "rb") as f:
        reader = mcap_reader.make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        rows = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/log"])]
    assert topics == {"/log", "/pose/estimated", "/scene"}  # a real chair: no true pose
    assert len(rows) == metrics["steps"] > 100 and set(rows[0]) == set(RUN_LOG_FIELDS)
    assert [r["k"] for r in rows] == list(range(len(rows)))
    cols = read_mcap_log(log)
    assert list(cols) == list(RUN_LOG_FIELDS)  # (the schema keeps the columns' order)
    assert cols["state"][-1] == "inactive" and sorted(p.name for p in tmp_path.iterdir()
                                                      if p.suffix == ".mcap") == ["run.mcap"]
    plot = subprocess.run([sys.executable, "-m", "chairpilot.cli", "plot", str(log), "--out",
                           str(tmp_path / "run.png")], cwd=ROOT, capture_output=True, text=True,
                          timeout=120)
    assert plot.returncode == 0, plot.stderr
    assert f"{len(rows)} periods" in plot.stdout and (tmp_path / "run.png").stat().st_size > 0


def test_a_ctrl_c_mid_run_keeps_a_whole_mcap_log(tmp_path):
    """Ctrl-C reaches the whole process group (the command and its logger process): the loop
    stops the chair and closes the log, the logger does not die of it first (S11): exit 130,
    a whole file with every period the loop ran."""
    import os
    import signal
    import time

    emu, link, _ = _start_emulator(tmp_path, "lockstep")
    log, out = tmp_path / "run.mcap", tmp_path / "run.json"
    try:
        run = subprocess.Popen([sys.executable, "-m", "chairpilot.cli", "run", "--backend",
                                "serial", "--port", str(link), "--design", str(DESIGN),
                                "--path", str(PATH_CSV), "--controller", "pid", "--log",
                                str(log), "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, start_new_session=True)
        time.sleep(6.0)  # (the start takes a few seconds on a loaded machine; the path ~9 s)
        os.killpg(run.pid, signal.SIGINT)
        _, err = run.communicate(timeout=60)
    finally:
        _stop(emu)
    metrics = json.loads(out.read_text())
    if metrics.get("completed"):  # the path ended before the signal: nothing to test
        pytest.skip("the run ended before the signal (a slow start)")
    assert run.returncode == 130, err
    with open(log, "rb") as f:
        reader = mcap_reader.make_reader(f, validate_crcs=True)
        n = sum(1 for _ in reader.iter_messages(topics=["/log"]))
    assert n == metrics["steps"] > 0 and "log_error" not in metrics
