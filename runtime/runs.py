"""What a run of the loop did, simulated or on a chair: the pieces both kinds of run share.

:class:`Belief` keeps what the loop believed (the odometry's metrics, streamed on a long run,
the progress calls, the tracker's solve times), :class:`CounterTap` the raw encoder counters
of the frame read last (the logs' ``ticks_left, ticks_right``), :func:`loop_summary` the
loop's own account (state, reasons, timing); :func:`task_failure` says in one line why a run
that ran did not succeed (not completed, a collision, a fault scheduled after the run ended, a
latched fault, a disconnect, a device that braked by itself), or None -- the commands exit 1
with it -- and :func:`task_warning` which fallbacks a run that succeeded went through.

The simulated runs (:mod:`chairpilot.simulation.harness`) and the runs on a device backend
(:mod:`chairpilot.hw_io.device_run`) are built of these.
"""

from __future__ import annotations

import math
from array import array
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np

from .artefact import DriveDesign
from .errors import ArtefactError, ChairpilotError
from .loop import LoopResult, StepRecord
from .metrics import GOAL_TOLERANCE, STOP_SPEED, MetricsStream, odometry_metrics
from .nmpc import tracker_metrics
from .trajectory import Trajectory

__all__ = ["Progress", "PROGRESS_EVERY", "BELIEF_TAIL", "TICK_FIELDS", "CounterTap", "Belief",
           "check_controller", "loop_summary", "disconnect_message", "device_trip_message",
           "task_failure", "task_warning"]

#: ``progress(fraction, ref_time_s, duration_s)``: how far along the path a run is, called
#: about once per simulated second (fraction in [0, 1] of the trajectory's duration)
Progress = Callable[[float, float, float], None]
PROGRESS_EVERY = 50  # periods between progress calls
BELIEF_TAIL = 1024  # periods a long run keeps of the loop's belief (the last ~20 s)

#: the raw encoder counters of the period, as the loop read them (they wrap per counter_bits)
TICK_FIELDS = ("ticks_left", "ticks_right")


def check_controller(design: DriveDesign, controller: str) -> None:
    """Refuse a controller the design has no trained coefficients for (one line)."""
    if controller not in ("nn", "pid"):
        raise ChairpilotError(f"unknown controller {controller!r} (expected nn or pid)")
    if getattr(design, controller) is None:
        raise ArtefactError(f"{design.source}: has no '{controller}' section; run "
                            f"`chairpilot train --design {design.source}` first")


class CounterTap:
    """The backend as the loop sees it, remembering the raw counters of the last frame read
    (the log's ``ticks_left, ticks_right``: what the loop measured, faults included -- an
    injected non-finite counter is logged as it came). A read that raises leaves the previous
    counters, as the loop repeats them (H4)."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend
        self.counters: tuple = (0, 0)  # (left, right) [counts]

    def configure(self) -> None:
        self.backend.configure()

    def activate(self) -> None:
        self.backend.activate()

    def read(self, t: float, dt: float):
        m = self.backend.read(t, dt)
        self.counters = (m.ticks_left, m.ticks_right)
        return m

    def write(self, t: float, dt: float, command) -> None:
        self.backend.write(t, dt, command)

    def deactivate(self) -> None:
        self.backend.deactivate()

    def __getattr__(self, name: str):  # everything else is the backend's (stats, close, ...)
        return getattr(self.backend, name)


class Belief:
    """What the loop believed during a run (per period: loop and trajectory times, the odometry
    pose, the measured speed, the enable flag), and the progress calls.

    ``keep=False`` (long runs, D3): the odometry metrics are streamed
    (:class:`chairpilot.runtime.metrics.MetricsStream`) and only the last :data:`BELIEF_TAIL`
    periods are kept, so memory does not grow with the run's length."""

    def __init__(self, traj: Trajectory, progress: Progress | None, *, keep: bool = True):
        self.traj = traj
        self.progress = progress
        self.keep = keep
        self.periods = 0
        self.rows: list[tuple[float, float, float, float, float, float, bool]] | deque = (
            [] if keep else deque(maxlen=BELIEF_TAIL))
        self.stream = None if keep else MetricsStream(traj, odometry=True)
        self.solve_ms = array("d")  # the periods that solved (8 bytes each: 4 MB for 3 h, D3)
        self.tracker_fallbacks = 0

    def add(self, rec: StepRecord) -> None:
        self.rows.append((rec.t, rec.ref_time, rec.x, rec.y, rec.theta, rec.v, rec.enable))
        self.periods += 1
        self.last_ref_time = rec.ref_time
        if rec.tracker_solve_ms > 0.0:
            self.solve_ms.append(rec.tracker_solve_ms)
        self.tracker_fallbacks += bool(rec.tracker_fallback)
        if self.stream is not None:
            self.stream.add(rec.t, rec.ref_time, rec.x, rec.y, rec.theta, rec.v)
        if self.progress is not None and self.periods % PROGRESS_EVERY == 0:
            self._report(rec.ref_time)

    def _report(self, ref_time: float) -> None:
        d = self.traj.duration
        assert self.progress is not None
        self.progress(min(ref_time / d, 1.0) if d > 0 else 1.0, ref_time, d)

    def finish(self) -> None:
        """The last progress call: where the run ended (when not just reported)."""
        if self.progress is not None and self.periods % PROGRESS_EVERY:
            self._report(self.last_ref_time)

    def array(self) -> np.ndarray:
        """(n, 7): t, ref_time, x, y, theta, v, enable."""
        return np.array(self.rows, dtype=float).reshape(-1, 7)

    def times(self) -> np.ndarray:
        """(n, 2): loop and trajectory times [s]."""
        return self.array()[:, :2]

    def metrics(self) -> dict:
        """The ``odometry_*`` metrics of the run."""
        if self.stream is not None:
            return self.stream.result()
        a = self.array()
        return odometry_metrics(self.traj, t=a[:, 0], ref_time=a[:, 1], x=a[:, 2], y=a[:, 3],
                                theta=a[:, 4], v=a[:, 5])

    def tracker(self, cfg) -> dict:
        """The tracker metrics (:func:`chairpilot.runtime.nmpc.tracker_metrics`)."""
        strategy = cfg.tracker_strategy
        if strategy is None:
            return tracker_metrics("kanayama", self.solve_ms, self.tracker_fallbacks)
        budget = getattr(getattr(strategy, "params", None), "solver", None)
        return tracker_metrics("nmpc", self.solve_ms, self.tracker_fallbacks,
                               budget.budget_ms if budget is not None else None)

    def at_rest_and_braked_before(self, t: float | None) -> bool:
        """The last period before loop time ``t`` [s] wrote brakes on, at rest (odometry)."""
        if t is None:
            return False
        before = [r for r in self.rows if r[0] < t]
        if not before:
            return True  # nothing was ever commanded
        last = before[-1]
        return (not last[6]) and math.isfinite(last[5]) and abs(last[5]) < STOP_SPEED


def disconnect_message(metrics: dict) -> str:
    """The one line of a run whose device disconnected (from its metrics): when, why, and who
    stopped the chair -- the runtime only when its stop had reached the device before the link
    was lost; otherwise nothing the runtime sent after the loss could arrive, and the chair is
    braked by the device's own command watchdog (which the host cannot confirm)."""
    t = metrics.get("disconnect_t_s")
    when = "" if t is None else f" at t = {t:.2f} s"
    reason = metrics.get("disconnect_reason") or "device gone"
    head = f"serial device {metrics.get('port')} disconnected{when} ({reason})"
    if metrics.get("stopped_by") == "runtime":
        how = ("the chair had already been stopped and braked by the runtime before the link "
               "was lost")
    else:
        wd = metrics.get("device_watchdog_ms")
        watchdog = "its command watchdog" if wd is None else f"its {wd} ms command watchdog"
        how = ("the chair was moving and the runtime could no longer reach it: only the "
               f"device's own brake on {watchdog} stops it, which this host cannot confirm")
    tail = ("the path had been completed before" if metrics.get("loop_completed")
            else "the path was not completed")
    return f"{head}; {how}; {tail}"


def device_trip_message(metrics: dict) -> str:
    """The one line of a run in which the device braked by itself (from its metrics)."""
    t = metrics.get("device_trip_t_s")
    when = "" if t is None else f" at t = {t:.2f} s"
    if metrics.get("device_fault"):  # a backend that names the cause (WHILL, ODrive)
        return (f"device {metrics.get('port')}{when}: {metrics['device_fault']}; the runtime "
                "stopped the chair (controlled stop) and inhibited the drive; the path was not "
                "completed")
    what = ("its command watchdog tripped: set-points came too late"
            if metrics.get("stopped_by") == "device_watchdog" else "it reported a device fault")
    return (f"serial device {metrics.get('port')} braked by itself{when} ({what}); the device "
            "stopped the chair, the runtime then inhibited the drive; the path was not "
            "completed")


def task_failure(metrics: dict) -> str | None:
    """Why a run that ran did not succeed (one line), or None when it did.

    A run succeeds when the path was completed, nothing touched the task's obstacles (the door
    frame) and no fault latched. The metrics document of
    :func:`chairpilot.simulation.harness.simulate_run` or
    :func:`chairpilot.hw_io.device_run.device_run` is all it needs.
    """
    if metrics.get("terminated"):
        return f"ended by {metrics['terminated']} (controlled stop); the path was not completed"
    if metrics.get("disconnected"):
        return disconnect_message(metrics)
    if metrics.get("device_trips"):
        return device_trip_message(metrics)
    if metrics.get("collision"):
        src = " (by odometry)" if metrics.get("metrics_source") == "odometry" else ""
        what = "an obstacle" if metrics.get("collisions") else "the door frame"
        return f"the chair's footprint touched {what}{src}: collision"
    if metrics.get("faults_never_injected"):
        return (f"the fault {', '.join(metrics['faults_never_injected'])} was never injected "
                "(scheduled after the run ended): the run does not show its detection")
    reasons = ", ".join(metrics.get("reasons") or ()) or "no reason recorded"
    if metrics.get("final_state") == "fault":
        det = metrics.get("fault_detected_s")
        if det is None:
            at = ""
        elif "fault_time_s" in metrics:  # simulated faults: measured from the injection
            at = f" {round(det, 2) + 0.0:.2f} s after the injected fault"  # never "-0.00"
        else:
            at = f" at t = {det:.2f} s"
        return f"a fault latched{at}: {reasons}; the drive was inhibited"
    if metrics.get("completed"):
        return None
    if not metrics.get("loop_completed", True):
        return f"the run was stopped before the end of the path: {reasons}"
    err = metrics.get("final_position_error_m", metrics.get("odometry_final_position_error_m"))
    at = "" if err is None else f" {100 * err:.1f} cm from the end of the path"
    past = metrics.get("overshoot_m")
    if err is not None and past is not None and past > 0.5 * err:
        at += (f", {100 * past:.1f} cm past it (a stop does not reverse to come back: the "
               "chair overshot the end)")
    return (f"the chair did not come to rest within {100 * GOAL_TOLERANCE:g} cm of the end of "
            f"the path: it ended{at}")


def task_warning(metrics: dict) -> str | None:
    """The fallbacks a run that succeeded went through (one line; the commands print it as
    a warning and exit 0), or None."""
    warnings = metrics.get("warnings") or ()
    if not warnings or task_failure(metrics) is not None:
        return None
    return "; ".join(warnings) + " -- the path was completed"


def loop_summary(res: LoopResult, controller: str, design: DriveDesign, chair) -> dict:
    tm, ev = res.timing, res.events

    def us(x: float) -> float | None:
        return None if not math.isfinite(x) else 1e6 * x
    out = {
        "controller": controller,
        "design_sha256": design.sha256,
        "loop_completed": bool(ev.completed),
        "steps": int(res.steps),
        "final_state": ev.final_state,
        "final_mode": ev.final_mode,
        "reasons": list(ev.reasons),
        "warnings": list(ev.warnings),
        "overruns": int(tm.overruns),
        "missed_deadlines": int(tm.missed),
        "io_errors": int(tm.io_errors),
        "step_us_median": us(tm.step.median),
        "step_us_p99": us(tm.step.p99),
        "step_us_max": us(tm.step.max),
    }
    if ev.terminated:  # S11: a signal ended the run (controlled stop, then deactivated)
        out["terminated"] = ev.terminated
    if chair is not None:
        out["seed"] = int(getattr(chair, "seed", 0))
        out["rejected_commands"] = int(getattr(chair, "rejected_commands", 0))
    return out
