"""SAFETY S11: termination -- SIGINT, SIGTERM, SIGHUP (a closed terminal) or an exception in the
loop -> a controlled stop through the backend, then deactivate; the log and metrics written so
far are kept (closed, flushed, renamed), no temporary file is left; exit 130 / 143 / 129.

In-process: :mod:`chairpilot.runtime.termination` and :func:`chairpilot.runtime.loop.run_loop` with a stop request or
an exception mid-run. Subprocesses: a real signal sent mid-run to ``chairpilot simulate`` and to
``chairpilot run --backend sim``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.log import read_log
from chairpilot.runtime.loop import StepRecord, make_loop_config, run_loop
from chairpilot.runtime.supervisor import ACTIVE, INACTIVE, RUNNING, STOPPED, STOPPING
from chairpilot.runtime.termination import (EXIT_STATUS, StopRequest, Terminated, current_stop,
                                 handle_termination)
from chairpilot.runtime.trajectory import waypoint_trajectory
from chairpilot.simulation.sim_chair import SimChair

ROOT = Path(__file__).resolve().parents[2]
DESIGN_PATH = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
DESIGN = load_design(DESIGN_PATH)
TS = DESIGN.ts
SIGNALS = [(signal.SIGINT, 130), (signal.SIGTERM, 143), (signal.SIGHUP, 129)]


# --------------------------------------------------------------------------- the context manager

@pytest.mark.parametrize("signum, status", SIGNALS, ids=lambda x: str(x))
def test_a_signal_is_only_recorded_and_ends_the_block_with_its_exit_status(signum, status):
    before = signal.getsignal(signum)
    assert current_stop() is None
    with pytest.raises(Terminated) as info:
        with handle_termination() as stop:
            assert current_stop() is stop and not stop.requested
            os.kill(os.getpid(), signum)  # delivered here, in the main thread: only recorded
            time.sleep(0.01)
            assert stop.signum == signum and stop.requested
            reached = True
    assert reached
    exc = info.value
    assert isinstance(exc, SystemExit) and exc.code == status == exc.exit_code
    assert EXIT_STATUS[int(signum)] == status and "\n" not in str(exc)
    assert signal.getsignal(signum) is before and current_stop() is None


def test_later_signals_are_counted_the_first_is_reported():
    with pytest.raises(Terminated) as info:
        with handle_termination() as stop:
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
            assert stop.count == 2 and stop.name == "SIGTERM"
    assert info.value.exit_code == 143 and str(info.value) == "terminated by SIGTERM"


def test_no_signal_no_exit_and_exceptions_pass_unchanged():
    with handle_termination() as stop:
        pass
    assert not stop.requested
    with pytest.raises(KeyError):
        with handle_termination():
            raise KeyError("x")
    # after a signal the signal's status wins; the exception is kept as the cause (after
    # SIGHUP, printing to the closed terminal fails, for instance)
    with pytest.raises(Terminated) as info:
        with handle_termination():
            os.kill(os.getpid(), signal.SIGHUP)
            time.sleep(0.01)
            raise OSError(5, "Input/output error")
    assert info.value.exit_code == 129 and isinstance(info.value.__cause__, OSError)


def test_outside_the_main_thread_the_request_still_works_without_handlers():
    import threading

    seen = {}

    def work():
        with handle_termination() as stop:
            seen["inner"] = current_stop() is stop
            stop.request(signal.SIGTERM)
    t = threading.Thread(target=lambda: seen.setdefault("exc", _catch(work)))
    t.start()
    t.join()
    assert seen["inner"] and isinstance(seen["exc"], Terminated)


def _catch(fn):
    try:
        fn()
    except BaseException as exc:  # noqa: BLE001 - the test inspects it
        return exc
    return None


# --------------------------------------------------------------------------- the loop

LINE = waypoint_trajectory(np.array([[0.0, 0.0], [8.0, 0.0]]), limits=DESIGN.limits, speed=0.8,
                           wheelbase=DESIGN.geometry.wheelbase, name="line")


class Recorder:
    """Records every write and deactivation of the simulated chair behind it."""

    def __init__(self, chair):
        self.chair = chair
        self.writes: list[tuple[float, float, float, bool]] = []
        self.deactivated = 0

    def configure(self):
        self.chair.configure()

    def activate(self):
        self.chair.activate()

    def read(self, t, dt):
        return self.chair.read(t, dt)

    def write(self, t, dt, cmd):
        self.writes.append((t, cmd.u1, cmd.u2, cmd.enable))
        self.chair.write(t, dt, cmd)

    def deactivate(self):
        self.deactivated += 1
        self.chair.deactivate()


def _loop(tmp_path, *, on_record=None, stop=None, chair=None):
    cfg = make_loop_config(DESIGN, LINE, controller="pid")
    chair = chair or SimChair(plant=DESIGN.plant, geometry=DESIGN.geometry, ts=TS,
                              limits=DESIGN.limits)
    be = Recorder(chair)
    truth = []

    def record(rec):
        truth.append(chair.true_velocity)
        if on_record is not None:
            on_record(rec)
    log = tmp_path / "log.csv"
    res = run_loop(be, cfg, clock=SimClock(TS), on_record=record, log=str(log), stop=stop)
    return res, be, np.array(truth), log


def _check_log_complete(log: Path, n_rows: int) -> dict:
    cols = read_log(log)
    assert list(cols) == list(StepRecord._fields)
    np.testing.assert_array_equal(cols["k"], np.arange(n_rows))  # every period, in order
    assert not list(log.parent.glob("*.tmp")), "no temporary file is left"
    return cols


def test_a_stop_request_mid_run_stops_through_the_backend_then_deactivates(tmp_path):
    stop = StopRequest()
    t_sig = 4.0

    def signal_at(rec):
        if rec.t >= t_sig - 1e-9 and not stop.requested:
            assert rec.mode == RUNNING
            stop.request(signal.SIGTERM)
    res, be, truth, log = _loop(tmp_path, on_record=signal_at, stop=stop)
    ev = res.events
    assert ev.terminated == "SIGTERM" and not ev.completed and ev.final_state == INACTIVE
    recs = res.records
    k = next(i for i, r in enumerate(recs) if r.t >= t_sig - 1e-9)
    assert truth[k, 0] > 0.5  # the request came at speed
    after = recs[k + 1:]
    modes = [(r.state, r.mode) for r in after]
    assert modes[0] == (ACTIVE, STOPPING)  # the controlled stop starts the next period
    assert modes[-1] == (INACTIVE, "")  # deactivated once stopped (STOPPED may not show)
    assert set(modes) <= {(ACTIVE, STOPPING), (ACTIVE, STOPPED), (INACTIVE, "")}
    vc = np.array([r.v_c for r in after if r.mode == STOPPING])
    assert np.all(np.diff(vc) <= 1e-12)  # a controlled stop: never increasing, at a_dec
    assert np.max(-np.diff(vc)) <= DESIGN.limits.a_max * TS * 1.001
    assert abs(truth[-1, 0]) < 0.02  # at rest: the stop went through the backend
    assert be.writes[-1][1:] == (0.0, 0.0, False) and be.deactivated == 1
    assert all(w[1:] == (0.0, 0.0, False) for w in be.writes[-2:])  # INACTIVE, final brake
    cols = _check_log_complete(log, res.steps)
    assert cols["state"][-1] == "inactive" and cols["u1"][-1] == 0.0 and cols["enable"][-1] == 0
    assert "stopping" in cols["mode"][k:].tolist()


def test_a_stop_request_while_arming_or_before_the_start_never_moves(tmp_path):
    stop = StopRequest()

    def at(rec):
        if rec.t >= 0.2:
            stop.request(signal.SIGINT)
    res, be, truth, log = _loop(tmp_path, on_record=at, stop=stop)
    assert res.events.terminated == "SIGINT" and res.events.final_state == INACTIVE
    assert all(w[1:] == (0.0, 0.0, False) for w in be.writes)
    assert res.records[-1].t < 0.3
    early = StopRequest()
    early.request(signal.SIGTERM)
    res, be, truth, log = _loop(tmp_path, stop=early)
    assert res.steps == 1 and all(w[1:] == (0.0, 0.0, False) for w in be.writes)
    assert be.deactivated == 1
    _check_log_complete(log, 1)


def test_the_loop_sees_the_active_handle_termination_block(tmp_path):
    seen = []
    with pytest.raises(Terminated):
        with handle_termination():
            def sig(rec):
                if rec.t >= 2.0 and not seen:
                    seen.append(rec.t)
                    os.kill(os.getpid(), signal.SIGTERM)
            res, be, truth, log = _loop(tmp_path, on_record=sig)
            assert res.events.terminated == "SIGTERM"
            assert res.events.final_state == INACTIVE and abs(truth[-1, 0]) < 0.02
    _check_log_complete(log, res.steps)


@pytest.mark.parametrize("exc", [RuntimeError("controller crashed"), KeyboardInterrupt()],
                         ids=("exception", "keyboard-interrupt"))
def test_an_exception_in_the_loop_brakes_deactivates_and_keeps_the_log(tmp_path, exc):
    def boom(rec):
        if rec.t >= 3.0:
            raise exc
    with pytest.raises(type(exc)):
        _loop(tmp_path, on_record=boom)
    log = tmp_path / "log.csv"
    cols = read_log(log)
    assert cols["t"][-1] == pytest.approx(3.0) and cols["state"][-1] == "active"
    np.testing.assert_array_equal(cols["k"], np.arange(len(cols["k"])))
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob(".*"))


def test_an_exception_keeps_the_log_and_the_backend_sees_zero_and_brakes(tmp_path):
    chair = SimChair(plant=DESIGN.plant, geometry=DESIGN.geometry, ts=TS, limits=DESIGN.limits)
    holder = {}

    def boom(rec):
        if rec.t >= 3.0:
            holder["v"] = chair.true_velocity[0]
            raise RuntimeError("boom")
    cfg = make_loop_config(DESIGN, LINE, controller="pid")
    be = Recorder(chair)
    with pytest.raises(RuntimeError):
        run_loop(be, cfg, clock=SimClock(TS), on_record=boom, log=str(tmp_path / "l.csv"))
    assert holder["v"] > 0.3 and be.writes[-1][1:] == (0.0, 0.0, False)
    assert be.deactivated == 1 and chair.braking


def test_an_exception_in_a_simulated_run_keeps_its_log(tmp_path):
    """The harness's log (with the true pose) too: the rows written so far are kept."""
    from chairpilot.simulation.harness import simulate_run

    chair = SimChair(plant=DESIGN.plant, geometry=DESIGN.geometry, ts=TS, limits=DESIGN.limits)
    read = chair.read

    def failing_read(t, dt):
        if t >= 2.0:
            raise RuntimeError("simulated crash")
        return read(t, dt)
    chair.read = failing_read
    log = tmp_path / "log.csv"
    with pytest.raises(RuntimeError, match="simulated crash"):
        simulate_run(DESIGN, LINE, controller="pid", chair=chair, log=str(log))
    cols = read_log(log)
    assert cols["t"][-1] == pytest.approx(2.0 - TS) and "x_true" in cols
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]
    assert chair.braking  # zero set-point, brakes on, deactivated


# --------------------------------------------------------------------------- real signals

def _laps(tmp_path: Path, laps: int) -> Path:
    pts = [(0, 0), (10, 0), (10, 10), (0, 10)] * laps + [(0, 0)]
    f = tmp_path / "laps.csv"
    f.write_text("x,y\n" + "".join(f"{x},{y}\n" for x, y in pts))
    return f


def _start(tmp_path: Path, *argv: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "chairpilot.cli", *argv], cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_rows(proc: subprocess.Popen, directory: Path, min_bytes: int,
                   timeout: float = 60.0) -> None:
    """Until the streamed log holds ``min_bytes``: the loop is running. (A run's log is in place
    under its own name from its first row, written through every period.)"""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()
        for f in [*directory.glob(".log.csv.*.tmp"), directory / "log.csv"]:
            try:
                if f.stat().st_size >= min_bytes:
                    return
            except FileNotFoundError:
                pass
        time.sleep(0.02)
    proc.kill()
    raise AssertionError("the loop did not start in time")


def _check_terminated_run(proc, tmp_path: Path, status: int, name: str) -> None:
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == status, (proc.returncode, out, err)
    assert "Traceback" not in err
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["terminated"] == name and m["completed"] is False
    cols = read_log(tmp_path / "log.csv")  # complete to that instant and it parses
    n = len(cols["k"])
    assert n == m["steps"]
    np.testing.assert_array_equal(cols["k"], np.arange(n))
    modes = cols["mode"].tolist()
    i_run = modes.index("running")
    assert "stopping" in modes[i_run:]  # the controlled stop went through the backend
    assert cols["state"][-1] == "inactive" and cols["u1"][-1] == 0.0 == cols["u2"][-1]
    assert cols["enable"][-1] == 0
    # at rest (the stop completes below the neutral speed; the brakes take the rest)
    assert abs(cols["v_true"][-1]) < 0.05 and np.max(np.abs(cols["v_true"][:i_run])) < 1e-9
    assert sorted(p.name for p in tmp_path.iterdir()) == ["laps.csv", "log.csv", "m.json"]


@pytest.mark.parametrize("signum, status", SIGNALS, ids=("SIGINT", "SIGTERM", "SIGHUP"))
def test_a_signal_mid_run_of_simulate_stops_keeps_log_and_metrics(tmp_path, signum, status):
    """Two laps: some 8000 periods, the signal comes after some 700 (six laps only took the
    process longer to build its path)."""
    path = _laps(tmp_path, 2)
    proc = _start(tmp_path, "simulate", "--design", str(DESIGN_PATH), "--path", str(path),
                  "--controller", "pid", "--log", "log.csv", "--out", "m.json")
    _wait_for_rows(proc, tmp_path, 200_000)  # some 700 periods: cruising on the first leg
    proc.send_signal(signum)
    _check_terminated_run(proc, tmp_path, status, signal.Signals(signum).name)


@pytest.mark.parametrize("signum, status", SIGNALS[:2], ids=("SIGINT", "SIGTERM"))
def test_a_signal_mid_run_of_run_backend_sim_stops_keeps_log_and_metrics(tmp_path, signum,
                                                                         status):
    path = _laps(tmp_path, 1)
    proc = _start(tmp_path, "run", "--backend", "sim", "--design", str(DESIGN_PATH), "--path",
                  str(path), "--controller", "pid", "--log", "log.csv", "--out", "m.json")
    # ~2 s of wall-clock periods: past the re-arm, and with the sleep the chair faster than the
    # speed below which a stop brakes at once (so that the stop ramps through the backend)
    _wait_for_rows(proc, tmp_path, 40_000)
    time.sleep(0.5)
    proc.send_signal(signum)
    _check_terminated_run(proc, tmp_path, status, signal.Signals(signum).name)
