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
    assert busy is None or busy.poll() is None, "the busy process ran beside the whole run"
    assert m["completed"] and m["reasons"] == ["end of the path reached"], m["reasons"]
    assert m["device_trips"] == 0 and m["device_fault"] is None, m["device_fault"]
    assert m["disconnected"] is False if "disconnected" in m else True


def _say(what: str, run, emu) -> None:
    m = run.metrics
    print(f"\n{what} beside a busy process: {m['reasons']}, overruns {m['overruns']}, "
          f"missed deadlines {m['missed_deadlines']}, emulator late ticks {emu.overruns}, "
          f"warnings {m.get('warnings')}")


def _attempts(make_run, what: str) -> None:
    """Up to 3 runs: a run that stops on stale data, or is refused at start-up, while the
    emulator (a thread of this process, standing in for real-time firmware) was itself not
    scheduled for more than 3 T is the emulator failing real time, not the backend reading
    jitter as a fault, and is retried; any other failure fails at once."""
    from chairpilot.hw_io.errors import HardwareError

    starved = []
    for _ in range(3):
        run, emu, error = make_run()
        gap = emu.longest_tick_gap_s
        if error is None and run.metrics["reasons"] == ["end of the path reached"]:
            _say(what, run, emu)
            return
        perturbed = gap > 3 * DESIGN.ts and (
            isinstance(error, HardwareError) and "slower than the design's period" in str(error)
            or error is None and run.metrics["reasons"][:1] == ["stale encoder data"])
        if not perturbed:
            if error is not None:
                raise error
            _check(run, None)
        starved.append(f"{error or run.metrics['reasons']} (emulator silent {1e3 * gap:.0f} ms)")
    pytest.fail(f"{what}: 3 runs with the emulator itself starved (machine overloaded?): "
                f"{starved}")


def test_free_running_serial_run_completes_beside_a_busy_process(busy):
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.simulation.emulators.serial import Emulator

    def make_run():
        with Emulator.from_model(load_model()) as emu:
            return device_run(DESIGN, PATH_CSV, port=emu.path, controller="pid"), emu, None
    _attempts(make_run, "serial")
    assert busy.poll() is None, "the busy process ran beside the runs"


def test_free_running_whill_run_completes_beside_a_busy_process(busy):
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.hw_io.errors import HardwareError
    from chairpilot.hw_io.whill import WhillChair
    from chairpilot.simulation.emulators.whill import WhillEmulator

    def make_run():
        with WhillEmulator.from_model(load_model()) as emu:
            chair = WhillChair(emu.path, ts=DESIGN.ts, power_on_wait_s=0.01)
            try:
                return (device_run(DESIGN, PATH_CSV, port=emu.path, backend=chair,
                                   controller="pid"), emu, None)
            except HardwareError as exc:
                return None, emu, exc
    _attempts(make_run, "WHILL")
    assert busy.poll() is None, "the busy process ran beside the runs"
