"""The real-time loop of the paper's Fig. 1: read -> odometry -> tracker -> drive -> write at Ts.

Per period (one :func:`loop_step`, pure, explicit state):

1. **read** (the caller): one encoder frame; :func:`runtime.supervisor.check_frame` classifies it
   (missing, non-finite, an increment beyond the physical maximum);
2. **odometry** integrates good frames into the pose estimate q and the measured (v, w);
3. **path generator**: the reference q_r, (v_r, w_r) at the trajectory time (which runs only while
   tracking, so a stop pauses the path);
4. **tracker** (Kanayama): the targets (v_t, w_t);
5. **supervisor** (:func:`runtime.supervisor.supervisor_step`): state machine, S2/S3/S5 checks and
   the S4 limits on the targets -> the limited targets (v_c, w_c) or a controlled-stop ramp;
6. **drive loops** + compensator (:func:`runtime.drive.drive_step`) -> chair inputs (u1, u2);
7. **gate** (:func:`runtime.supervisor.supervisor_gate`): S3 on the chair inputs, +-u_max, zero
   and brakes unless moving in ACTIVE -> the :class:`Command` to **write**.

:func:`run_loop` owns time (STYLE: ros2_control's read(time, period) / write(time, period)): it
paces the steps with a clock (:mod:`runtime.clock`; a late cycle is never made up by a burst),
sequences the lifecycle explicitly -- configure -> activate -> re-arm with neutral input for 0.5 s
-> track -> stop at the end of the path -> deactivate -- measures the read / step / write
durations and always deactivates the backend (brakes on), even on an exception.

The step allocates no more than its results: the supervisor's inputs and the next
:class:`LoopState` are built without the frozen-dataclass ``__init__`` (they are complete and
never mutated), the drive's input arrays are the state's two preallocated ``scratch`` buffers,
and :func:`run_loop` keeps only the last frame read (for a failed read), not a copy per period.

An encoder frame whose increment is implausible (S3: a jump) is not integrated: odometry is
re-referenced to it (:func:`runtime.odometry.odometry_rebase`), so a counter jump never enters
the pose, and the next increment is checked against one period, not against the time since
the last good frame (which would let a persistent jump pass as plausible after a few periods).

The runtime does not import hw_io: backends are duck-typed (``configure, activate,
read(t, dt) -> frame with t, ticks_right, ticks_left, seq, valid``, ``write(t, dt, command)``,
``deactivate``), and :class:`Command` has the fields of ``hw_io.base.Command``
(u1, u2, enable).

Example
-------
>>> cfg = make_loop_config(load_design("build/design.json"), trajectory)   # doctest: +SKIP
>>> result = run_loop(SimChair.from_model(model), cfg, clock=SimClock(cfg.ts))  # doctest: +SKIP
>>> result.events.completed, result.timing.step.median                    # doctest: +SKIP
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .artefact import DriveDesign
from .drive import DriveCoeffs, DriveState, drive_coeffs, drive_init, drive_reset, drive_step
from .errors import ChairpilotError
from .log import CsvLog
from .model import Geometry, TrackerGains
from .odometry import METHODS, OdometryState, odometry_init, odometry_rebase, odometry_step
from .supervisor import (ACTIVE, FAULT, FLAG_BAD_FRAME, FLAG_BAD_OUTPUT, FLAG_BAD_REFERENCE,
                         FLAG_BAD_TARGET, FLAG_DRIVE_FALLBACK, FLAG_FALLBACK, FLAG_LATCHED,
                         FLAG_STALE, FRAME_BAD, FRAME_OK, INACTIVE, RUNNING, STOPPED, STOPPING,
                         SupervisorConfig, SupervisorState, check_frame, reference_plausible,
                         supervisor_config, supervisor_gate, supervisor_init, supervisor_inputs,
                         supervisor_step)
from .tracker import tracker_step
from .trajectory import reference_at

__all__ = [
    "Command",
    "LoopConfig",
    "LoopState",
    "StepRecord",
    "Stats",
    "TimingStats",
    "LoopEvents",
    "LoopResult",
    "FAULT_FLAGS",
    "make_loop_config",
    "loop_init",
    "loop_step",
    "run_loop",
]

#: flags that count as a detected fault for :class:`LoopEvents`
FAULT_FLAGS = (FLAG_STALE | FLAG_BAD_FRAME | FLAG_BAD_REFERENCE | FLAG_BAD_TARGET
               | FLAG_BAD_OUTPUT | FLAG_FALLBACK | FLAG_LATCHED | FLAG_DRIVE_FALLBACK)


@dataclass(frozen=True, slots=True)
class Command:
    """The chair's two inputs and the enable flag (the fields of ``hw_io.base.Command``)."""

    u1: float
    u2: float
    enable: bool


class _Frame(NamedTuple):
    """A missing frame (used when the backend's read raised)."""

    t: float
    ticks_right: int
    ticks_left: int
    seq: int
    valid: bool


class StepRecord(NamedTuple):
    """Every signal of Fig. 1 in one period (a NamedTuple: cheap to build in the hot path).

    t [s]; k; reference q_r = (x_r, y_r, theta_r) [m, m, rad] and (v_r [m/s], w_r [rad/s]);
    odometry q = (x, y, theta); tracker targets (v_t, w_t); limited targets fed to the drive
    loops (v_c, w_c); loop errors e_v = v_c - v, e_w = w_c - w; loop outputs (u_v, u_w); chair
    inputs written (u1, u2) and enable; measured (v, w) (the last good values when the frame was
    not); supervisor state, mode, flags (bits of ``runtime.supervisor.FLAG_*``); frame status
    (0 ok, 1 missing, 2 bad); trajectory time ref_time [s]; cycle time [s]; drive_fallback (S7).
    """

    t: float
    k: int
    x_r: float
    y_r: float
    theta_r: float
    v_r: float
    w_r: float
    x: float
    y: float
    theta: float
    v_t: float
    w_t: float
    v_c: float
    w_c: float
    e_v: float
    e_w: float
    u_v: float
    u_w: float
    u1: float
    u2: float
    enable: bool
    v: float
    w: float
    state: str
    mode: str
    flags: int
    frame: int
    ref_time: float
    cycle_time: float
    drive_fallback: bool


@dataclass(frozen=True)
class LoopConfig:
    """Everything the loop needs, frozen (build with :func:`make_loop_config`).

    Attributes
    ----------
    design : the loaded drive design
    trajectory : the reference (``duration`` [s]; read through ``reference_at``)
    controller : "nn" or "pid"
    coeffs : the drive coefficients (from the design)
    geometry : odometry geometry (nominal or calibrated)
    odometry_method : "arc" or "euler"
    supervisor : supervisor and limit parameters
    tracker : Kanayama gains
    ts : period [s]
    settle_s : tracking time allowed after the end of the path before the stop is requested [s]
    post_fault_s : time the loop keeps running (braked) after a safety stop or fault [s]
    arm_timeout_s : give up when the re-arm has not completed within this time [s]
    """

    design: DriveDesign
    trajectory: Any
    controller: str
    coeffs: DriveCoeffs
    geometry: Geometry
    odometry_method: str
    supervisor: SupervisorConfig
    tracker: TrackerGains
    ts: float
    settle_s: float = 3.0
    post_fault_s: float = 3.0
    arm_timeout_s: float = 5.0


def make_loop_config(design: DriveDesign, trajectory, *, controller: str = "nn",
                     geometry: Geometry | None = None, odometry_method: str = "arc",
                     adapt: bool = True, learning_rate: float | None = None,
                     supervisor: SupervisorConfig | None = None, settle_s: float = 3.0,
                     post_fault_s: float = 3.0, arm_timeout_s: float = 5.0,
                     feedforward: bool = True) -> LoopConfig:
    """Build a :class:`LoopConfig` from a design and a trajectory.

    ``geometry`` defaults to the design's (pass a calibrated one to use it for odometry);
    ``supervisor`` defaults to :func:`runtime.supervisor.supervisor_config` of the design's
    limits and geometry at the design's period. ``feedforward=False`` leaves out the design's
    static reference feed-forward (the paper's structure of Fig. 1).
    """
    if odometry_method not in METHODS:
        raise ChairpilotError(f"odometry method {odometry_method!r} is unknown "
                              f"(expected one of {', '.join(METHODS)})")
    coeffs = drive_coeffs(design, controller, adapt=adapt, learning_rate=learning_rate,
                          feedforward=feedforward)
    geometry = geometry if geometry is not None else design.geometry
    sup = supervisor if supervisor is not None else supervisor_config(
        design.limits, geometry, design.ts)
    return LoopConfig(design, trajectory, controller, coeffs, geometry, odometry_method, sup,
                      design.tracker, float(design.ts), float(settle_s), float(post_fault_s),
                      float(arm_timeout_s))


@dataclass(frozen=True)
class LoopState:
    """Explicit state of :func:`loop_step`.

    ``scratch`` holds two preallocated (2,) arrays that the step overwrites as the drive's
    input buffers; they carry no state from one step to the next.
    """

    odo: OdometryState
    drive: DriveState
    sup: SupervisorState
    frame_t: float | None = None  # time of the frame whose counters odometry holds [s]
    ref_time: float = 0.0  # trajectory time [s]
    prev_t: float | None = None
    prev_mode: str | None = None
    k: int = 0
    scratch: tuple[np.ndarray, np.ndarray] = field(
        default_factory=lambda: (np.zeros(2), np.zeros(2)), compare=False)


_LOOP_STATE_FIELDS = tuple(f.name for f in fields(LoopState))


def loop_init(config: LoopConfig) -> LoopState:
    """The loop before configuration: odometry at the path's start pose, drive at rest."""
    start = getattr(config.trajectory, "start_pose", (0.0, 0.0, 0.0))
    return LoopState(odometry_init(start), drive_init(config.coeffs),
                     supervisor_init(config.supervisor))


def loop_step(config: LoopConfig, state: LoopState, measurement, t: float, *,
              request: str | None = None, cycle_time: float | None = None
              ) -> tuple[Command, LoopState, StepRecord]:
    """One period of Fig. 1 (pure: everything it depends on is in its arguments).

    Parameters
    ----------
    config, state
    measurement : the encoder frame (t, ticks_right, ticks_left, seq, valid)
    t : loop time of this period [s]
    request : None or a lifecycle request for the supervisor ("configure", "activate",
        "arm", "stop", "deactivate", "reset")
    cycle_time : time since the previous period started [s]; default: from the previous ``t``

    Returns
    -------
    (Command, LoopState, StepRecord)
    """
    c, s = config, state
    sc = c.supervisor
    t = float(t)
    odo = s.odo
    elapsed = t - s.frame_t if s.frame_t is not None else c.ts
    if not elapsed > 0.0:
        elapsed = c.ts
    frame = check_frame(sc, bool(measurement.valid), measurement.ticks_right,
                        measurement.ticks_left, odo.ticks_right, odo.ticks_left, elapsed)
    frame_t = s.frame_t
    v_m = w_m = math.nan
    if frame == FRAME_OK:
        odo, v_m, w_m = odometry_step(c.geometry, odo, int(measurement.ticks_right),
                                      int(measurement.ticks_left), elapsed,
                                      method=c.odometry_method)
        frame_t = t
    elif (frame == FRAME_BAD and odo.ticks_right is not None
          and check_frame(sc, True, measurement.ticks_right, measurement.ticks_left, None, None,
                          0.0) == FRAME_OK):
        # S3: finite counters with an implausible increment (a jump): not integrated, and the
        # next increment is measured from here, so the jump never enters the pose
        odo = odometry_rebase(odo, int(measurement.ticks_right), int(measurement.ticks_left))
        frame_t = t
    if cycle_time is None:
        cycle_time = t - s.prev_t if s.prev_t is not None else c.ts
    ref_time = s.ref_time + (t - s.prev_t) if s.prev_mode == RUNNING else s.ref_time

    ref = reference_at(c.trajectory, ref_time)
    ref_ok = reference_plausible(sc, ref)
    if ref_ok:
        v_t, w_t = tracker_step(c.tracker, (odo.x, odo.y, odo.theta), ref)
    else:
        v_t = w_t = math.nan

    drive = s.drive
    fb = bool(drive.fallback)  # the loop drives one chair: a 0-d flag
    d, sup = supervisor_step(sc, s.sup, supervisor_inputs(
        t, request, frame, v_m, w_m, ref_ok, v_t, w_t, cycle_time, True, fb))
    if d.reset_drive:
        drive = drive_reset(c.coeffs, drive)
    u_c = (0.0, 0.0)
    u_v = u_w = e_v = e_w = 0.0
    if d.drive == "closed":
        target, measured = s.scratch
        target[0], target[1] = d.v_target, d.w_target
        measured[0], measured[1] = d.v_meas, d.w_meas
        u, drive = drive_step(c.coeffs, drive, target, measured, learn=d.learn)
        u_c = u.tolist()
        u_v, u_w = drive.u.tolist()
        e_v, e_w = d.v_target - d.v_meas, d.w_target - d.w_meas
    u1, u2, enable, flags, sup = supervisor_gate(sc, sup, d, u_c)

    cmd = Command(u1, u2, enable)
    rec = StepRecord(t, s.k, float(ref[0]), float(ref[1]), float(ref[2]), float(ref[3]),
                     float(ref[4]), odo.x, odo.y, odo.theta, v_t, w_t, d.v_target, d.w_target,
                     e_v, e_w, u_v, u_w, u1, u2, enable, d.v_meas, d.w_meas, d.state,
                     d.mode or "", flags, frame, ref_time, cycle_time, fb)
    new = object.__new__(LoopState)  # all fields, without the frozen per-field __init__
    new.__dict__.update(zip(_LOOP_STATE_FIELDS, (
        odo, drive, sup, frame_t, ref_time, t, d.mode if d.state == ACTIVE else None, s.k + 1,
        s.scratch)))
    return cmd, new, rec


# --------------------------------------------------------------------------- run_loop

@dataclass(frozen=True)
class Stats:
    """median, p99, max [s] of a duration."""

    median: float
    p99: float
    max: float

    @classmethod
    def of(cls, a: np.ndarray) -> "Stats":
        if a.size == 0:
            return cls(math.nan, math.nan, math.nan)
        return cls(float(np.median(a)), float(np.percentile(a, 99)), float(np.max(a)))


@dataclass(frozen=True)
class TimingStats:
    """Wall-clock durations of backend read, loop step and backend write; cycle statistics.

    ``overruns`` counts cycles (start to start, on the loop's clock) longer than
    ``overrun_factor`` T; ``missed`` the deadlines the clock skipped.
    """

    read: Stats
    step: Stats
    write: Stats
    cycle: Stats
    overruns: int
    missed: int
    io_errors: int


@dataclass(frozen=True)
class LoopEvents:
    """What happened in a run.

    completed : the path was tracked to its end, the chair stopped and was deactivated
    fault_detected_s : first time a fault flag was raised (None: none) [s]
    stop_completed_s : first time after that at which the chair was stopped (mode stopped) or
        the drive inhibited (FAULT) [s]
    final_state, final_mode : supervisor state at the end
    reasons : distinct stop/fault reasons, in order
    phase : the sequencer's last phase
    """

    completed: bool
    fault_detected_s: float | None
    stop_completed_s: float | None
    final_state: str
    final_mode: str
    reasons: tuple[str, ...]
    phase: str


@dataclass(frozen=True)
class LoopResult:
    steps: int
    records: tuple[StepRecord, ...]
    timing: TimingStats
    events: LoopEvents
    state: LoopState


def _next_phase(config: LoopConfig, phase: str, rec: StepRecord, since: float
                ) -> tuple[str, float]:
    """The lifecycle sequencer of :func:`run_loop`: (phase, time the phase started)."""
    t = rec.t
    sc = config.supervisor
    if phase not in ("post", "deactivate", "done") and (
            rec.state == FAULT or (phase in ("arm", "track")
                                   and rec.mode in (STOPPING, STOPPED) and rec.state == ACTIVE)):
        return "post", t
    if phase == "configure" and rec.state == INACTIVE:
        return "activate", t
    if phase == "activate" and rec.state == ACTIVE:
        return "arm", t
    if phase == "arm":
        if rec.mode == RUNNING:
            return "track", t
        if t - since > config.arm_timeout_s:
            return "deactivate", t
    if phase == "track":
        end = getattr(config.trajectory, "duration", 0.0)
        if rec.ref_time >= end:
            at_rest = abs(rec.v) < sc.neutral_v and abs(rec.v_t) < sc.neutral_v
            if at_rest or rec.ref_time >= end + config.settle_s:
                return "stop", t
    if phase == "stop" and rec.mode == STOPPED:
        return "deactivate", t
    if phase == "post":
        settled = rec.state == FAULT or rec.mode == STOPPED or rec.state == INACTIVE
        if not settled:
            return "post", t  # restart the wait while the stop is still running
        if t - since >= config.post_fault_s:
            return ("done", t) if rec.state != ACTIVE else ("deactivate", t)
    if phase == "deactivate" and rec.state in (INACTIVE, FAULT):
        return "done", t
    return phase, since


_REQUEST = {"configure": "configure", "activate": "activate", "arm": "arm", "track": None,
            "stop": "stop", "deactivate": "deactivate", "post": None, "done": None}


def run_loop(backend, config: LoopConfig, *, clock, duration: float | None = None,
             on_record: Callable[[StepRecord], None] | None = None, log=None,
             keep_records: bool = True) -> LoopResult:
    """Run the loop on a backend until the path is done (or ``duration`` [s] of loop time).

    Parameters
    ----------
    backend : a Backend (hw_io.base protocol); configured and activated here, always
        deactivated on return (brakes on)
    config : :class:`LoopConfig`
    clock : :class:`runtime.clock.RealClock` or :class:`runtime.clock.SimClock`
    duration : hard limit of loop time [s]; default: path duration + settle + arming + 60 s
    on_record : called with every :class:`StepRecord` (outside the timed step)
    log : a path (a :class:`runtime.log.CsvLog` is written there) or an object with
        ``write(record)``
    keep_records : keep every record in the result (False for long soak runs)

    Returns
    -------
    LoopResult
    """
    ts = config.ts
    if duration is None:
        duration = (getattr(config.trajectory, "duration", 0.0) + config.settle_s
                    + config.arm_timeout_s + 60.0)
    n_cap = int(duration / ts) + 16
    dur = np.zeros((3, n_cap))
    cyc = np.zeros(n_cap)
    own_log = isinstance(log, (str, Path))
    sink = CsvLog(log, StepRecord._fields) if own_log else log
    records: list[StepRecord] = []
    state = loop_init(config)
    phase, since = "configure", 0.0
    steps = io_errors = overruns = 0
    fault_t = stop_t = None
    reasons: list[str] = []
    completed = False
    last = _Frame(0.0, 0, 0, -1, False)  # the last frame read (its counters, if a read fails)
    perf = time.perf_counter
    t = 0.0
    ok = False
    try:
        backend.configure()
        backend.activate()
        tick = clock.start()
        while tick.t <= duration + 1e-9 and phase != "done":
            t = tick.t
            dt = tick.cycle if tick.k else ts
            r0 = perf()
            try:
                m = backend.read(t, dt)
            except (ChairpilotError, OSError):
                io_errors += 1
                m = _Frame(t, last.ticks_right, last.ticks_left, last.seq, False)
            r1 = perf()
            cmd, state, rec = loop_step(config, state, m, t, request=_REQUEST[phase],
                                        cycle_time=dt if tick.k else None)
            r2 = perf()
            try:
                backend.write(t, dt, cmd)
            except (ChairpilotError, OSError):
                io_errors += 1
            r3 = perf()
            last = m
            if steps < n_cap:
                dur[0, steps], dur[1, steps], dur[2, steps] = r1 - r0, r2 - r1, r3 - r2
                cyc[steps] = dt
            steps += 1
            if tick.k and dt > config.supervisor.overrun_factor * ts:
                overruns += 1
            if rec.flags & FAULT_FLAGS and fault_t is None:
                fault_t = t
            if fault_t is not None and stop_t is None and (rec.mode == STOPPED
                                                           or rec.state == FAULT):
                stop_t = t
            reason = state.sup.reason
            if reason and (not reasons or reasons[-1] != reason):
                reasons.append(reason)
            if keep_records:
                records.append(rec)
            if sink is not None:
                sink.write(rec)
            if on_record is not None:
                on_record(rec)
            prev = phase
            phase, since = _next_phase(config, phase, rec, since)
            if prev == "deactivate" and phase == "done" and rec.state == INACTIVE:
                completed = completed or _tracked_to_end(config, rec)
            if phase == "done":
                break
            tick = clock.wait_next()
        ok = True
    finally:
        try:
            backend.write(t, ts, Command(0.0, 0.0, False))
        except Exception:  # noqa: BLE001 - the brakes below must still be applied
            pass
        backend.deactivate()
        if own_log:
            if ok:
                sink.close()
            else:
                sink.abort()
    n = min(steps, n_cap)
    timing = TimingStats(Stats.of(dur[0, :n]), Stats.of(dur[1, :n]), Stats.of(dur[2, :n]),
                         Stats.of(cyc[1:n]), overruns, int(getattr(clock, "missed_total", 0)),
                         io_errors)
    events = LoopEvents(completed and fault_t is None, fault_t, stop_t, state.sup.state,
                        state.sup.mode or "", tuple(reasons), phase)
    return LoopResult(steps, tuple(records), timing, events, state)


def _tracked_to_end(config: LoopConfig, rec: StepRecord) -> bool:
    return rec.ref_time >= getattr(config.trajectory, "duration", math.inf) - 1e-9
