"""Jitter is not a fault (SAFETY S10): runs over a free-running serial device whose frames and
the host's cycles come late complete their path with no fault.

The default tests are deterministic, on simulated time: the device (the emulator's
:class:`ChairDevice`, free-running on its period grid) ticks up to 2.5 T late now and then
(periods skipped, one frame stamped with the grid time), the loop's cycles are up to 3 T late
now and then (deadlines missed, the device's frames read in bursts), seeded, through the real
serial backend and loop; nothing depends on the machine's load.

Under ``-m slow`` the same on the wall clock: each test starts its own busy process (a Python
loop at the test's own priority), runs the short path (tests/data/hw_io/short_path.csv, ~4 s at
0.6 m/s) through the loop in real time over the free-running emulator on a pseudo-terminal, and
always kills the busy process. These need the machine not to starve the emulator's thread for
more than 3 periods (a starved emulator is retried, three starved runs fail). Every run must
complete with no fault, judged on the device's own time stamps and measured periods, not on
when the frames happened to arrive.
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
    """Up to 3 runs: a run that stops on stale data (S2: a stop, or the latch of a chair
    not yet running, "no encoder data"), or is refused at start-up, while the emulator (a
    thread of this process, standing in for real-time firmware) was itself not scheduled for
    more than 3 T is the emulator failing real time, not the backend reading jitter as a
    fault, and is retried; any other failure fails at once."""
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
            or error is None and run.metrics["reasons"][:1] in (["stale encoder data"],
                                                                ["no encoder data"]))
        if not perturbed:
            if error is not None:
                raise error
            assert run.metrics["reasons"] == ["end of the path reached"], (
                run.metrics["reasons"], f"emulator silent up to {1e3 * gap:.0f} ms")
            _check(run, None)
        starved.append(f"{error or run.metrics['reasons']} (emulator silent {1e3 * gap:.0f} ms)")
    pytest.fail(f"{what}: 3 runs with the emulator itself starved (machine overloaded?): "
                f"{starved}")


@pytest.mark.slow
def test_free_running_serial_run_completes_beside_a_busy_process(busy):
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.simulation.emulators.serial import Emulator

    def make_run():
        with Emulator.from_model(load_model()) as emu:
            return device_run(DESIGN, PATH_CSV, port=emu.path, controller="pid"), emu, None
    _attempts(make_run, "serial")
    assert busy.poll() is None, "the busy process ran beside the runs"


@pytest.mark.slow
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


# --------------------------------------------------------------------------- on simulated time

class _Link:
    """The serial link to a free-running :class:`ChairDevice` on simulated time.

    The device ticks on its own period grid of the simulated clock, each tick late by a seeded
    amount (its thread not scheduled, up to ``device_late_s``): a late tick advances the chair
    by every period that went by and sends one frame, as the free-running emulator does. What
    the device sent up to now waits in the link until the host reads it (a host that comes late
    reads a burst)."""

    def __init__(self, device, clock, *, device_late_s: float, seed: int):
        import numpy as np

        self.dev, self.clock = device, clock
        self.rng = np.random.default_rng(seed)
        self.late_s = float(device_late_s)
        self.rx = bytearray()
        self.due = 0.0  # the next tick's grid time
        self.at = self._late(0.0)  # when that tick runs
        self.longest_gap_s = 0.0
        self._last_tick = None

    def _late(self, due: float) -> float:
        r = self.rng.random()
        late = self.late_s * self.rng.random() if r < 0.08 else 0.004 * self.rng.random()
        return due + late

    def run_until(self, now: float) -> None:
        while self.at <= now:
            if self._last_tick is not None:
                self.longest_gap_s = max(self.longest_gap_s, self.at - self._last_tick)
            self._last_tick = self.at
            self.rx += self.dev.tick(now=self.at)
            self.due = self.dev._k * self.dev.ts  # the device's next grid boundary
            self.at = max(self._late(self.due), self.at)


class _Port:
    """A pyserial ``Serial`` stand-in on the :class:`_Link` (no file descriptor: the backend
    then waits by sleeping on its device clock, which moves the simulated time)."""

    def __init__(self, link: _Link):
        self.link = link

    def _now(self) -> float:
        t = self.link.clock.elapsed()
        self.link.run_until(t)
        return t

    def reset_input_buffer(self) -> None:
        self._now()
        self.link.rx.clear()

    @property
    def in_waiting(self) -> int:
        self._now()
        return len(self.link.rx)

    def read(self, n: int) -> bytes:
        self._now()
        out = bytes(self.link.rx[:n])
        del self.link.rx[:n]
        return out

    def write(self, data: bytes) -> int:
        self.link.rx += self.link.dev.receive(bytes(data), now=self._now())
        return len(data)

    def fileno(self) -> int:
        raise OSError("a simulated link has no file descriptor")

    def close(self) -> None:
        pass


def _host_jitter(seed: int, late_s: float):
    """The loop's work time per cycle (``SimClock``'s ``delay_fn``): mostly a few ms, now and
    then the host descheduled for up to ``late_s`` (its deadlines missed, the device's frames
    queued up meanwhile)."""
    import numpy as np

    rng = np.random.default_rng(seed)

    def delay(k: int, t: float) -> float:
        return late_s * rng.random() if rng.random() < 0.08 else 0.006 * rng.random()

    return delay


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_jitter_on_both_sides_of_the_link_is_not_a_fault(monkeypatch, seed):
    """The same short path over the serial protocol, deterministic on simulated time: the
    device free-runs on its grid with its ticks up to 2.5 T late, the host's cycles up to 3 T
    late (bursts of frames, skipped periods, frames older than a period when read); the run
    completes with no fault, judged as the real-time runs are."""
    import types

    from chairpilot.hw_io import serial_chair
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.runtime.clock import SimClock
    from chairpilot.simulation.emulators.serial import ChairDevice

    ts = DESIGN.ts
    clock = SimClock(ts, delay_fn=_host_jitter(seed, 3 * ts))
    dev = ChairDevice.from_model(load_model(), seed=seed)
    dev.start()
    link = _Link(dev, clock, device_late_s=2.5 * ts, seed=100 + seed)
    fake = types.SimpleNamespace(Serial=lambda *a, **k: _Port(link),
                                 SerialException=OSError)
    monkeypatch.setattr(serial_chair, "import_pyserial", lambda port, device: fake)
    run = device_run(DESIGN, PATH_CSV, port="simulated-link", controller="pid", clock=clock,
                     device_clock=clock.device_time())
    _check(run, None)
    m = run.metrics
    # the jitter was there: the device skipped periods, the loop missed deadlines
    assert dev.skipped_periods > 0 and m["missed_deadlines"] > 0, (dev.skipped_periods, m)
    assert link.longest_gap_s > 2 * ts
    print(f"\nsimulated jitter (seed {seed}): {m['reasons']}, device skipped periods "
          f"{dev.skipped_periods}, device silent up to {1e3 * link.longest_gap_s:.0f} ms, "
          f"missed deadlines {m['missed_deadlines']}, overruns {m['overruns']}, "
          f"warnings {m.get('warnings')}")
