"""Jitter is not a fault (SAFETY S10): free-running emulator runs on the wall clock complete
their path with a busy process beside them on this 2-core machine.

Each test starts its own busy process (a Python loop at the test's own priority), runs the
short path (tests/data/hw_io/short_path.csv, ~4 s at 0.6 m/s) through the loop in real time
over the free-running emulator on a pseudo-terminal, and always kills the busy process. The
emulator and the backend then see each other late, in bursts and with skipped periods: the
run must still complete with no fault, judged on the device's own time stamps and measured
periods, not on when the frames happened to arrive.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("serial")

from chairpilot.runtime.artefact import load_design  # noqa: E402
from chairpilot.runtime.model import load_model  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PATH_CSV = str(ROOT / "tests" / "data" / "hw_io" / "short_path.csv")
DESIGN = load_design(ROOT / "tests" / "data" / "sim" / "design_minimal.json")


@pytest.fixture
def busy():
    """One busy process beside the test, for the test's duration (always killed)."""
    proc = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        yield proc
    finally:
        proc.kill()
        proc.wait(timeout=10)


def _check(run, busy) -> None:
    """Completed, stopped only by the end of the path, no device fault. (The loop's S5
    fallback for cycles that really overran is a warning of a completed run, not a fault.)"""
    m = run.metrics
    assert busy.poll() is None, "the busy process ran beside the whole run"
    assert m["completed"] and m["reasons"] == ["end of the path reached"], m["reasons"]
    assert m["device_trips"] == 0 and m["device_fault"] is None, m["device_fault"]
    assert m["disconnected"] is False if "disconnected" in m else True


def _say(what: str, run, emu) -> None:
    m = run.metrics
    print(f"\n{what} beside a busy process: {m['reasons']}, overruns {m['overruns']}, "
          f"missed deadlines {m['missed_deadlines']}, emulator late ticks {emu.overruns}, "
          f"warnings {m.get('warnings')}")


def test_free_running_serial_run_completes_beside_a_busy_process(busy):
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.simulation.emulators.serial import Emulator

    with Emulator.from_model(load_model()) as emu:
        run = device_run(DESIGN, PATH_CSV, port=emu.path, controller="pid")
    _say("serial", run, emu)
    _check(run, busy)


def test_free_running_whill_run_completes_beside_a_busy_process(busy):
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.hw_io.whill import WhillChair
    from chairpilot.simulation.emulators.whill import WhillEmulator

    with WhillEmulator.from_model(load_model()) as emu:
        chair = WhillChair(emu.path, ts=DESIGN.ts, power_on_wait_s=0.01)
        run = device_run(DESIGN, PATH_CSV, port=emu.path, backend=chair, controller="pid")
    _say("WHILL", run, emu)
    _check(run, busy)
