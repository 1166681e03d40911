"""The real-time loop of the paper's Fig. 1: read -> odometry -> tracker -> drive -> write at Ts
(or, open loop, read -> odometry -> a command source -> write).

Per period (one :func:`loop_step`, pure, explicit state):

1. **read** (the caller): one encoder frame; :func:`chairpilot.runtime.supervisor.check_frame` classifies it
   (missing, non-finite, an increment beyond the physical maximum);
2. **odometry** integrates good frames into the pose estimate q and the measured (v, w);
3. **path generator**: the reference q_r, (v_r, w_r) at the trajectory time (which runs only while
   tracking, so a stop pauses the path);
4. **tracker** (Kanayama): the targets (v_t, w_t), and the tracking error (cross-track in the
   reference's frame, heading error) the supervisor's S10 check watches;
5. **supervisor** (:func:`chairpilot.runtime.supervisor.supervisor_step`): state machine, S2/S3/S5/S10
   checks and the S4 limits on the targets -> the limited targets (v_c, w_c) or a
   controlled-stop ramp;
6. **drive loops** + compensator (:func:`chairpilot.runtime.drive.drive_step`) -> chair inputs (u1, u2);
7. **gate** (:func:`chairpilot.runtime.supervisor.supervisor_gate`): S3 on the chair inputs, +-u_max, zero
   and brakes unless moving in ACTIVE;
8. **set-points within the chair** (S12, :mod:`chairpilot.runtime.setpoints`): the command is scaled down
   as a whole when it would ask either wheel for more than ``wheel_speed_max`` or the device's
   own velocity limit (``setpoint_clamped`` in the record), and it is zero with the brakes on
   from the period the device reports itself disarmed (an axis error, out of closed loop) ->
   the :class:`Command` to **write**.

:func:`run_loop` owns time (STYLE: ros2_control's read(time, period) / write(time, period)): it
paces the steps with a clock (:mod:`chairpilot.runtime.clock`; a late cycle is never made up by a burst),
sequences the lifecycle explicitly (:class:`Phase`: configure -> activate -> re-arm with neutral
input for 0.5 s -> track -> stop at the end of the path -> hold -> deactivate), measures the read /
step / write durations and always deactivates the backend (brakes on), even on an exception.

Termination (S11): a stop request (:class:`chairpilot.runtime.termination.StopRequest`, set by SIGINT,
SIGTERM or SIGHUP inside :func:`chairpilot.runtime.termination.handle_termination`) is read once per
period; it turns the sequencer to a deactivation -- a controlled stop through the backend and
the hold when moving, then INACTIVE -- and the loop returns normally (``LoopEvents.terminated`` names the
signal), so the caller keeps its log and metrics. On an exception the backend gets a zero
set-point with the brakes on and is deactivated, and a log the loop writes keeps the rows
written so far (:meth:`chairpilot.runtime.log.CsvLog.finish`).

The step allocates no more than its results: the records it builds (the supervisor's inputs,
the next :class:`LoopState`, the :class:`StepRecord`) are keyword-only named tuples
(:func:`chairpilot.runtime.records.keyword_only`), the drive's input arrays are the state's two
preallocated ``scratch`` buffers, and :func:`run_loop` keeps only the last frame read (for a
failed read), not a copy per period.

An encoder frame whose increment is implausible (S3: a jump) is not integrated: odometry is
re-referenced to it (:func:`chairpilot.runtime.odometry.odometry_rebase`), so a counter jump never enters
the pose, and the next increment is checked against one period, not against the time since
the last good frame (which would let a persistent jump pass as plausible after a few periods).

Hold (S13): a controlled stop is not the end of a run. Once the supervisor reports the stop
complete (mode STOPPED: zero output, brakes on), the loop keeps stepping, reading and logging
(:attr:`Phase.HOLD`) until the chair has been measured at rest (a good frame, |v| <
:data:`REST_V`, |w| < :data:`REST_W`) without interruption for ``hold_s`` (1 s), so the log
shows that the chair stays put, and only then deactivates -- at rest. The hold gives up after
``hold_timeout_s`` (the brakes stay on; the log shows why). After a safety stop or a fault the
braked wait (``post_fault_s``) ends by the same rule while the frames are good (with a device
gone there is nothing left to watch).

One shell, two command sources. :func:`run_loop` runs either configuration: a
:class:`LoopConfig` follows its path (steps 3-6 above: the path generator, the tracker, the
drive loops), an :class:`OpenLoopConfig` plays an open-loop :class:`CommandSource` -- the
identification experiment of ``chairpilot excite``
(:class:`chairpilot.runtime.excite.ExciteSource`) -- through :func:`open_loop_step`: the same
odometry, the supervisor in its open-loop mode (the chair inputs are the command; every stop its
S18 feed-forward stop), the next sample while RUNNING, the same gate and S12 clamp. The
sequencer's TRACK plays the source to its last sample, then STOP (a requested stop), HOLD and
the deactivation; a stop the source asks for itself (``stop_cause``: its own rule, applied in
the period it is seen) or the supervisor's is POST, as a safety stop of a path. The clock, the
backend I/O, S11 termination, the S13 hold and the log are the same code.

The runtime does not import hw_io: backends are duck-typed (:class:`Backend`: ``configure,
activate, read(t, dt) -> frame with t, ticks_right, ticks_left, seq, valid``, ``write(t, dt,
command)``, ``deactivate``). :class:`Command` is defined here, once; ``chairpilot.hw_io.base`` re-exports
it.

Example
-------
>>> from chairpilot.runtime.artefact import load_design                  # doctest: +SKIP
>>> from chairpilot.simulation.sim_chair import SimChair                  # doctest: +SKIP
>>> cfg = make_loop_config(load_design("build/design.json"), trajectory)   # doctest: +SKIP
>>> result = run_loop(SimChair.from_model(model), cfg, clock=SimClock(cfg.ts))  # doctest: +SKIP
>>> result.events.completed, result.timing.step.median                    # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace
from enum import StrEnum
from pathlib import Path
from typing import NamedTuple, Protocol, cast

import numpy as np

from .artefact import DriveDesign
from .clock import RealClock, SimClock
from .drive_lag import drive_lag, lead_reference
from .drive import (ANCHOR_EVERY, DriveCoeffs, DriveState, drive_anchor, drive_coeffs,
                    drive_init, drive_reset, drive_step)
from .errors import ChairpilotError
from .log import CsvLog, LogWarning
from .logproc import ProcessLog
from .mcaplog import McapLog, open_log
from .model import Geometry, Limits, TrackerGains
from .odometry import METHODS, OdometryState, odometry_init, odometry_rebase, odometry_step
from .records import keyword_only
from .shared_control import SharedConfig, SharedState, shared_init, shared_step
from .setpoints import SetpointMap, clamp_setpoints, plant_setpoint_map
from .supervisor import (ACTIVE, FAULT, FLAG_BAD_FRAME, FLAG_BAD_OUTPUT, FLAG_BAD_REFERENCE,
                         FLAG_BAD_TARGET, FLAG_DRIVE_FALLBACK, FLAG_FALLBACK,
                         FLAG_IMPLAUSIBLE_MOTION, FLAG_LATCHED, FLAG_STALE, FRAME_BAD, FRAME_OK,
                         INACTIVE, RUNNING, STOPPED, STOPPING, flag_names,
                         Drive, Lifecycle, Mode, Request, SupervisorConfig,
                         SupervisorInputs, SupervisorState, check_frame, drive_model_of,
                         reference_plausible, supervisor_config, supervisor_gate, supervisor_init, supervisor_step)
from .termination import StopRequest, current_stop
from .tracker import tracker_step
from .trajectory import Trajectory, reference_at, speed_at
from .userinput import NO_INPUT, InputSource, UserInput

__all__ = [
    "Command",
    "EncoderFrame",
    "Backend",
    "RecordSink",
    "LoopConfig",
    "LoopState",
    "CommandSource",
    "OpenLoopConfig",
    "OpenLoopState",
    "StepRecord",
    "Stats",
    "TimingStats",
    "LoopEvents",
    "LoopResult",
    "Phase",
    "FAULT_FLAGS",
    "REST_V",
    "REST_W",
    "at_rest",
    "make_loop_config",
    "loop_init",
    "loop_step",
    "open_loop_init",
    "open_loop_step",
    "late_by",
    "run_loop",
]

_CLOSED = Drive.CLOSED  # (a global is faster than an Enum attribute in the hot path)

#: flags that count as a detected fault for :class:`LoopEvents`
FAULT_FLAGS = (FLAG_STALE | FLAG_BAD_FRAME | FLAG_BAD_REFERENCE | FLAG_BAD_TARGET
               | FLAG_BAD_OUTPUT | FLAG_FALLBACK | FLAG_LATCHED | FLAG_DRIVE_FALLBACK
               | FLAG_IMPLAUSIBLE_MOTION)
_TWO_PI = 2.0 * math.pi
#: fallbacks that let the run go on: reported as warnings, not as a failed run
_WARNINGS = ((FLAG_DRIVE_FALLBACK, "the network fell back to the PID"),
             (FLAG_FALLBACK, "cycles overran: the reduced-speed fallback took over"))
_WARN_FLAGS = FLAG_DRIVE_FALLBACK | FLAG_FALLBACK
_STOP_FLAGS = FAULT_FLAGS & ~_WARN_FLAGS
#: the reason of a run whose chair never came to rest at the end of its path
TIMEOUT_REASON = "the chair did not reach the end of the path within its time budget"


@dataclass(frozen=True, slots=True)
class Command:
    """The chair's two inputs (after the compensator and every limit), and the enable flag.

    ``enable=False`` means brakes on / drive inhibited whatever the set-points say. The one
    definition: ``chairpilot.hw_io.base.Command`` is this class.
    """

    u1: float
    u2: float
    enable: bool


class EncoderFrame(Protocol):
    """What the loop reads from a backend each period (``chairpilot.hw_io.base.Measurement``)."""

    @property
    def t(self) -> float: ...

    @property
    def ticks_right(self) -> int: ...

    @property
    def ticks_left(self) -> int: ...

    @property
    def seq(self) -> int: ...

    @property
    def valid(self) -> bool: ...


class Backend(Protocol):
    """The hardware-backend protocol as the loop uses it (``chairpilot.hw_io.base.Backend``)."""

    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def read(self, t: float, dt: float) -> EncoderFrame: ...

    def write(self, t: float, dt: float, command: Command) -> None: ...

    def deactivate(self) -> None: ...


class ControlEngine(Protocol):
    """Where the loop's control step runs (:class:`chairpilot.runtime.cengine.CEngine`: generated C)."""

    def check(self, design: DriveDesign, coeffs: DriveCoeffs) -> None: ...

    def track(self, gains: TrackerGains, pose, ref) -> tuple[float, float]: ...

    def drive_step(self, coeffs: DriveCoeffs, state: DriveState, target, measured, *,
                   learn: bool = True) -> tuple[np.ndarray, DriveState]: ...


class TrackerStrategy(Protocol):
    """A tracker other than Kanayama's law, chosen by the config (:class:`chairpilot.runtime.nmpc.NmpcTracker`)."""

    def init(self, pose) -> object: ...

    def step(self, state, trajectory: Trajectory, ref_time: float, advancing: bool, pose,
             v_meas: float, w_meas: float, fallback: Callable[[], tuple[float, float]],
             issued: tuple[float, float] | None) -> tuple[float, float, object, bool, float]: ...


class RecordSink(Protocol):
    """Anything that takes one :class:`StepRecord` per period (a :class:`chairpilot.runtime.log.CsvLog`)."""

    def write(self, record: StepRecord) -> None: ...


class _Frame(NamedTuple):
    """A missing frame (used when the backend's read raised)."""

    t: float
    ticks_right: int
    ticks_left: int
    seq: int
    valid: bool


@keyword_only
class StepRecord(NamedTuple):
    """Every signal of Fig. 1 in one period (a NamedTuple: cheap to build in the hot path).

    t [s]; k; reference q_r = (x_r, y_r, theta_r) [m, m, rad] and (v_r [m/s], w_r [rad/s]);
    odometry q = (x, y, theta); tracker targets (v_t, w_t); limited targets fed to the drive
    loops (v_c, w_c); loop errors e_v = v_c - v, e_w = w_c - w; loop outputs (u_v, u_w); chair
    inputs written (u1, u2) and enable; measured (v, w) (the last good values when the frame was
    not); supervisor state (a :class:`chairpilot.runtime.supervisor.Lifecycle`, a str), mode (the
    :class:`chairpilot.runtime.supervisor.Mode`'s value, "" outside ACTIVE), flags (bits of
    ``chairpilot.runtime.supervisor.FLAG_*``); frame status (0 ok, 1 missing, 2 bad); trajectory time
    ref_time [s]; cycle time [s]; drive_fallback (S7); tracker_fallback (the NMPC tracker used
    Kanayama's command this period) and tracker_solve_ms (its solve time [ms], 0 for
    Kanayama: no solve); setpoint_clamped: the command was scaled down to keep the rim
    speeds within the chair's and the device's limits, or zeroed for a disarmed device
    (S12). The field order is the log's columns.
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
    tracker_fallback: bool = False
    tracker_solve_ms: float = 0.0
    # shared control (chairpilot.runtime.shared_control): the user's joystick (x forward, y left), the
    # command asked before the collision monitor (the user's or the tracker's), the monitor's
    # action, factor and the footprint's clearance to the scan [m] (at most the scan's range;
    # -1: no monitor or no scan); paused: the user paused the path
    user_x: float = 0.0
    user_y: float = 0.0
    v_user: float = 0.0
    w_user: float = 0.0
    monitor: str = ""
    monitor_scale: float = 1.0
    clearance: float = -1.0
    paused: bool = False
    setpoint_clamped: bool = False


@dataclass(frozen=True, kw_only=True)
class LoopConfig:
    """Everything the loop needs, frozen (build with :func:`make_loop_config`).

    Attributes
    ----------
    design : the loaded drive design
    trajectory : the reference (read through :func:`chairpilot.runtime.trajectory.reference_at`)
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
    hold_s : after a controlled stop, time the chair must be measured at rest before the loop
        deactivates (S13) [s]
    hold_timeout_s : longest hold [s]; after it the loop deactivates (brakes on) anyway
    start_pose : where the chair stands when armed (x [m], y [m], theta [rad]): odometry starts
        there (None: the trajectory's start pose)
    engine : the control step's engine (None: the Python kernels); an object with ``track``
        and ``drive_step`` of the signatures of :func:`chairpilot.runtime.tracker.tracker_step` and
        :func:`chairpilot.runtime.drive.drive_step` (:class:`chairpilot.runtime.cengine.CEngine`, the generated C)
    tracker_strategy : None (Kanayama's law, the default) or a strategy with
        ``init(pose) -> state`` and ``step(state, trajectory, ref_time, advancing, pose, v, w,
        fallback, issued) -> chairpilot.runtime.nmpc.TrackerOutput`` (:class:`chairpilot.runtime.nmpc.NmpcTracker`);
        ``fallback()`` gives Kanayama's command for the period, ``issued`` the targets the
        motion limiter passed on to the drive loops last period, None where the collision
        monitor scaled the tracker's command down (:func:`_issued`)
    lead_s : how far ahead of the reference's time the tracker reads the reference speed v_r
        [s]: the drive loops' lag (:func:`chairpilot.runtime.drive_lag.drive_lag`), so the chair's speed
        keeps up with the reference's and it comes to rest at the end of its path instead of
        past it (S13: a stop never reverses, so an overshoot stays); 0: none
    shared : shared control (:mod:`chairpilot.runtime.shared_control`: the mode, the collision monitor);
        None: path following alone, the input neutral
    setpoints : the rim-speed map and limit every command is clamped to (S12,
        :mod:`chairpilot.runtime.setpoints`); None: no clamp. :func:`run_loop` replaces it by the
        backend's own (``backend.setpoint_map(geometry, limits)``) when the backend has one
    """

    design: DriveDesign
    trajectory: Trajectory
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
    hold_s: float = 1.0
    hold_timeout_s: float = 5.0
    start_pose: tuple[float, float, float] | None = None
    engine: ControlEngine | None = None
    tracker_strategy: TrackerStrategy | None = None
    shared: SharedConfig | None = None
    setpoints: SetpointMap | None = None
    lead_s: float = 0.0


def make_loop_config(design: DriveDesign, trajectory: Trajectory, *, controller: str = "nn",
                     geometry: Geometry | None = None, odometry_method: str = "arc",
                     adapt: bool = True, learning_rate: float | None = None,
                     supervisor: SupervisorConfig | None = None, settle_s: float = 3.0,
                     post_fault_s: float = 3.0, arm_timeout_s: float = 5.0,
                     hold_s: float = 1.0, hold_timeout_s: float = 5.0,
                     feedforward: bool = True,
                     start_pose: tuple[float, float, float] | None = None,
                     engine: ControlEngine | None = None,
                     tracker_strategy: TrackerStrategy | None = None,
                     shared: SharedConfig | None = None,
                     setpoints: SetpointMap | None | str = "plant",
                     lead: float | None = None) -> LoopConfig:
    """Build a :class:`LoopConfig` from a design and a trajectory.

    ``geometry`` defaults to the design's (pass a calibrated one to use it for odometry);
    ``supervisor`` defaults to :func:`chairpilot.runtime.supervisor.supervisor_config` of the design's
    limits and geometry at the design's period. ``feedforward=False`` leaves out the design's
    static reference feed-forward (the paper's structure of Fig. 1). ``settle_s``,
    ``post_fault_s``, ``arm_timeout_s``, ``hold_s`` and ``hold_timeout_s`` [s]: see
    :class:`LoopConfig`. ``engine``: the
    control step's engine, checked against these coefficients (``engine.check``).
    ``tracker_strategy``: see :class:`LoopConfig` (None: Kanayama).
    ``setpoints``: the S12 clamp's map; "plant" (default) the design's plant at rest
    (:func:`chairpilot.runtime.setpoints.plant_setpoint_map`), None none.
    ``lead`` [s]: the tracker's look-ahead of the reference speed (:class:`LoopConfig`
    ``lead_s``); None (default) the drive loops' lag measured on the design's nominal plant
    (:func:`chairpilot.runtime.drive_lag.drive_lag`), 0 none.
    """
    if odometry_method not in METHODS:
        raise ChairpilotError(f"odometry method {odometry_method!r} is unknown "
                              f"(expected one of {', '.join(METHODS)})")
    coeffs = drive_coeffs(design, controller, adapt=adapt, learning_rate=learning_rate,
                          feedforward=feedforward)
    geometry = geometry if geometry is not None else design.geometry
    sup = supervisor if supervisor is not None else supervisor_config(
        design.limits, geometry, design.ts, plant=design.plant)
    if sup.drive_gain is None:  # S17/S18: the supervisor's drive model is the design's
        gain, lags = drive_model_of(design.plant)
        sup = dataclasses.replace(sup, drive_gain=gain, drive_lags=lags)
    static = bool(np.any(np.asarray(coeffs.feedforward) != 0.0))  # S13: the stop's lead only
    if sup.loop_feedforward != static:
        sup = dataclasses.replace(sup, loop_feedforward=static)
    if engine is not None:
        engine.check(design, coeffs)
    if isinstance(setpoints, str):
        if setpoints != "plant":
            raise ChairpilotError(f"setpoints {setpoints!r} is unknown (expected 'plant', a "
                                  "SetpointMap or None)")
        setpoints = plant_setpoint_map(design.plant, geometry, design.limits)
    lead_s = drive_lag(design, coeffs) if lead is None else float(lead)
    if not (math.isfinite(lead_s) and lead_s >= 0.0):
        raise ChairpilotError(f"lead {lead!r} must be a non-negative number of seconds")
    return LoopConfig(design=design, trajectory=trajectory, controller=controller, coeffs=coeffs,
                      geometry=geometry, odometry_method=odometry_method, supervisor=sup,
                      tracker=design.tracker, ts=float(design.ts), settle_s=float(settle_s),
                      post_fault_s=float(post_fault_s), arm_timeout_s=float(arm_timeout_s),
                      hold_s=float(hold_s), hold_timeout_s=float(hold_timeout_s),
                      start_pose=None if start_pose is None else (
                          float(start_pose[0]), float(start_pose[1]), float(start_pose[2])),
                      engine=engine, tracker_strategy=tracker_strategy, shared=shared,
                      setpoints=setpoints, lead_s=lead_s)


@keyword_only
class LoopState(NamedTuple):
    """Explicit state of :func:`loop_step`.

    Attributes
    ----------
    odo : odometry
    drive : the drive loops
    sup : the supervisor
    frame_t : time of the frame whose counters odometry holds [s] (None before the first)
    frame_dev_t : that frame's device time stamp [s] (None: none)
    ref_time : trajectory time [s]
    prev_t : loop time of the previous period [s] (None before the first)
    prev_mode : the supervisor's mode in the previous period (None outside ACTIVE)
    k : periods stepped
    tracker_state : the tracker strategy's state (None for Kanayama)
    scratch : two preallocated (2,) arrays that the step overwrites as the drive's input
        buffers; they carry no state from one step to the next (the same two arrays in every
        state of a run, so states compare by identity there)
    """

    odo: OdometryState
    drive: DriveState
    sup: SupervisorState
    scratch: tuple[np.ndarray, np.ndarray]
    frame_t: float | None = None
    frame_dev_t: float | None = None
    ref_time: float = 0.0
    prev_t: float | None = None
    prev_mode: Mode | None = None
    k: int = 0
    tracker_state: object = None
    shared: SharedState | None = None


def loop_init(config: LoopConfig) -> LoopState:
    """The loop before configuration: odometry at the path's start pose, drive at rest."""
    start = config.start_pose if config.start_pose is not None else config.trajectory.start_pose
    strategy = config.tracker_strategy
    return LoopState(odo=odometry_init(start),
                     drive=drive_init(config.coeffs), sup=supervisor_init(config.supervisor),
                     scratch=(np.zeros(2), np.zeros(2)),
                     tracker_state=None if strategy is None else strategy.init(start),
                     shared=None if config.shared is None else shared_init())


def _odometry(c: LoopConfig | OpenLoopConfig, s: LoopState | OpenLoopState,
              measurement: EncoderFrame, t: float
              ) -> tuple[int, OdometryState, float | None, float | None, float, float]:
    """Classify the frame (S2/S3) and integrate it when good.

    Returns
    -------
    (frame, odo, frame_t, frame_dev_t, v, w): the frame status, odometry, the loop and the
    device time of the frame its counters come from [s], and the measured velocities (NaN
    unless the frame is good) [m/s, rad/s].
    """
    odo = s.odo
    elapsed = t - s.frame_t if s.frame_t is not None else c.ts
    if not elapsed > 0.0:
        elapsed = c.ts
    dev = _device_time(measurement)
    if s.frame_dev_t is not None and dev is not None:
        # S10/S17: motion is judged on the device's time stamps when they are plausible, so
        # a late loop cycle (jitter) is not read as a wheel that slowed down
        d = dev - s.frame_dev_t
        if 0.25 * c.ts < d <= 10.0 * c.ts:
            elapsed = d
    sc = c.supervisor
    frame = check_frame(sc, bool(measurement.valid), measurement.ticks_right,
                        measurement.ticks_left, odo.ticks_right, odo.ticks_left, elapsed)
    if frame == FRAME_OK:
        odo, v_m, w_m = odometry_step(c.geometry, odo, int(measurement.ticks_right),
                                      int(measurement.ticks_left), elapsed,
                                      method=c.odometry_method)
        return frame, odo, t, dev, v_m, w_m
    if (frame == FRAME_BAD and odo.ticks_right is not None
            and check_frame(sc, True, measurement.ticks_right, measurement.ticks_left, None,
                            None, 0.0) == FRAME_OK):
        # S3: finite counters with an implausible increment (a jump): not integrated, and the
        # next increment is measured from here, so the jump never enters the pose
        odo = odometry_rebase(odo, int(measurement.ticks_right), int(measurement.ticks_left))
        return frame, odo, t, dev, math.nan, math.nan
    return frame, odo, s.frame_t, s.frame_dev_t, math.nan, math.nan


def _device_time(measurement: EncoderFrame) -> float | None:
    """The frame's device time stamp [s], or None when it has none usable."""
    try:
        dev = float(measurement.t)
    except (TypeError, ValueError):
        return None
    return dev if math.isfinite(dev) else None


def loop_step(config: LoopConfig, state: LoopState, measurement: EncoderFrame, t: float, *,
              request: str | None = None, cycle_time: float | None = None,
              user: UserInput = NO_INPUT, scan=None,
              disarmed: bool = False) -> tuple[Command, LoopState, StepRecord]:
    """One period of Fig. 1 (pure: everything it depends on is in its arguments).

    Parameters
    ----------
    config, state
    measurement : the encoder frame (t, ticks_right, ticks_left, seq, valid)
    t : loop time of this period [s]
    request : None or a lifecycle request for the supervisor (a
        :class:`chairpilot.runtime.supervisor.Request` value: "configure", "activate", "arm", "stop",
        "deactivate", "reset")
    cycle_time : time since the previous period started [s]; default: from the previous ``t``
    user : the user's input this period (:class:`chairpilot.runtime.userinput.UserInput`; default neutral)
    scan : the newest range scan (:class:`chairpilot.runtime.collision.Scan`) or None
    disarmed : the device reports an axis error or left closed-loop control: the command is
        zero with the brakes on (S12), whatever the supervisor decided

    Returns
    -------
    (Command, LoopState, StepRecord)
    """
    c, s = config, state
    t = float(t)
    frame, odo, frame_t, frame_dev_t, v_m, w_m = _odometry(c, s, measurement, t)
    if cycle_time is None:
        cycle_time = t - s.prev_t if s.prev_t is not None else c.ts
    rate = _fallback_rate(c, s)
    ref_time = _advance_ref_time(c, s, t, rate)
    ref = reference_at(c.trajectory, ref_time)
    ref_ok = reference_plausible(c.supervisor, ref)
    v_t = w_t = math.nan
    cross = heading = along = 0.0
    t_state, t_fallback, t_ms = s.tracker_state, False, 0.0
    if ref_ok:
        track = tracker_step if c.engine is None else c.engine.track
        pose = (odo.x, odo.y, odo.theta)
        fed = lead_reference(c.trajectory, c.lead_s, ref, ref_time)
        if rate < 1.0:  # the reference moves at its speed times the rate: so is it fed
            fed = fed._replace(v=fed.v * rate, w=fed.w * rate)
        if c.tracker_strategy is None:
            v, w = track(c.tracker, pose, fed)
        else:
            out = c.tracker_strategy.step(
                t_state, c.trajectory, ref_time, s.prev_mode == RUNNING, pose, v_m, w_m,
                lambda: track(c.tracker, pose, fed),
                issued=_issued(s))
            v, w, t_state, t_fallback, t_ms = out
        v_t, w_t = float(v), float(w)
        # the tracking error for S10: lateral offset in the reference's frame, heading error
        th_r = ref.theta
        cos_r, sin_r = math.cos(th_r), math.sin(th_r)
        cross = cos_r * (odo.y - ref.y) - sin_r * (odo.x - ref.x)
        along = cos_r * (odo.x - ref.x) + sin_r * (odo.y - ref.y)
        heading = math.remainder(odo.theta - th_r, _TWO_PI)

    fb = bool(s.drive.fallback)  # the loop drives one chair: a 0-d flag
    shared = s.shared
    sh = None
    if c.shared is not None and shared is not None:  # the hook: a filter on the command
        sh, shared = shared_step(c.shared, shared, t=t, user=user, scan=scan,
                                 pose=(odo.x, odo.y, odo.theta), v_t=v_t, w_t=w_t,
                                 sup_mode=s.sup.mode if s.sup.state == ACTIVE else None,
                                 request=request, v_meas=v_m, v_ref=ref.v,
                                 v_now=s.sup.limiter.v, w_now=s.sup.limiter.w,
                                 a_now=s.sup.limiter.a, alpha_now=s.sup.limiter.alpha)
        v_t, w_t, request = sh.v, sh.w, sh.request
    v_ref = ref.v if ref_ok else 0.0
    if sh is not None and not sh.tracking:  # the user drives: no path to judge tracking by
        cross = heading = along = v_ref = 0.0
    d, sup = supervisor_step(c.supervisor, s.sup, SupervisorInputs(
        t=t, request=request, frame=frame, v_meas=v_m, w_meas=w_m, reference_ok=ref_ok,
        v_target=v_t, w_target=w_t, cycle_time=cycle_time, neutral=user.neutral,
        drive_fallback=fb, cross_track=cross, heading_error=heading, along_track=along,
        v_ref=v_ref))
    drive = drive_reset(c.coeffs, s.drive) if d.reset_drive else s.drive  # S1
    u_c = (0.0, 0.0)
    u_v = u_w = e_v = e_w = 0.0
    if d.drive == _CLOSED:
        target, measured = s.scratch
        target[0], target[1] = d.v_target, d.w_target
        measured[0], measured[1] = d.v_meas, d.w_meas
        step = drive_step if c.engine is None else c.engine.drive_step
        u, drive = step(c.coeffs, drive, target, measured, learn=d.learn)
        if s.k % ANCHOR_EVERY == 0 and d.learn:  # D3: learning bounded over hours
            drive = drive_anchor(c.coeffs, drive, periods=ANCHOR_EVERY)
        u_c = u.tolist()
        u_v, u_w = drive.u.tolist()
        e_v, e_w = d.v_target - d.v_meas, d.w_target - d.w_meas
    u1, u2, enable, flags, sup = supervisor_gate(c.supervisor, sup, d, u_c)
    u1, u2, enable, clamped = _within_the_chair(c, u1, u2, enable, disarmed)

    rec = StepRecord(
        t=t, k=s.k, x_r=ref.x, y_r=ref.y, theta_r=ref.theta, v_r=ref.v, w_r=ref.w,
        x=odo.x, y=odo.y, theta=odo.theta, v_t=v_t, w_t=w_t, v_c=d.v_target, w_c=d.w_target,
        e_v=e_v, e_w=e_w, u_v=u_v, u_w=u_w, u1=u1, u2=u2, enable=enable,
        v=d.v_meas, w=d.w_meas, state=d.state, mode=d.mode or "", flags=flags, frame=frame,
        ref_time=ref_time, cycle_time=cycle_time, drive_fallback=fb,
        tracker_fallback=t_fallback, tracker_solve_ms=t_ms, setpoint_clamped=clamped)
    if sh is not None and shared is not None and c.shared is not None:
        rec = rec._replace(user_x=user.x, user_y=user.y, v_user=sh.v_user, w_user=sh.w_user,
                           monitor=sh.monitor.action.value, monitor_scale=sh.monitor.scale,
                           clearance=_clearance(c.shared, sh.monitor.clearance),
                           paused=shared.paused)
    new = LoopState(odo=odo, drive=drive, sup=sup, scratch=s.scratch, frame_t=frame_t,
                    frame_dev_t=frame_dev_t, ref_time=ref_time, prev_t=t,
                    prev_mode=d.mode if d.state == ACTIVE else None, k=s.k + 1, shared=shared,
                    tracker_state=t_state)
    return Command(u1, u2, enable), new, rec


def _issued(s: LoopState) -> tuple[float, float] | None:
    """The targets the motion limiter passed on last period, for the tracker to plan from, or
    None where the collision monitor scaled the tracker's command down last period (its
    factor below 1): the limiter then followed a command the tracker did not give, and a
    tracker planning from it takes the monitor's factor for its own command and is scaled
    again, period after period, to a standstill while its reference runs on.

    >>> from types import SimpleNamespace as N
    >>> lim = N(v=0.3, w=0.1)
    >>> _issued(N(sup=N(limiter=lim), shared=None))
    (0.3, 0.1)
    >>> _issued(N(sup=N(limiter=lim), shared=N(scale=0.5))) is None
    True
    """
    if s.shared is not None and s.shared.scale < 1.0:
        return None
    return s.sup.limiter.v, s.sup.limiter.w


def _fallback_rate(c: LoopConfig, s: LoopState) -> float:
    """The reference's time rate this period: 1, and in the S5 fallback the chair's trusted
    measured speed over the path's, within [``fallback_scale``, 1]: the reference slows with
    the chair as the chair slows (S17). (A rate that dropped to the factor at once, the
    tracker fed the path's full speed, left a chair slowing from 1.54 m/s 1.0 m ahead of its
    reference, and the tracking check tripped; one that fell at a_dec left a sluggish chair
    behind its ramp so far ahead that the tracker's target turned against the path.)"""
    if not s.sup.deadline.fallback:
        return 1.0
    scale = c.supervisor.fallback_scale
    v_path = abs(speed_at(c.trajectory, s.ref_time))
    if v_path <= 1e-9:
        return scale
    return max(scale, min(1.0, abs(float(s.sup.v_good)) / v_path))


def _advance_ref_time(c: LoopConfig, s: LoopState, t: float, rate: float = 1.0) -> float:
    """The reference's time this period: it runs while the path is followed (RUNNING); under
    shared control at the monitor's factor, and with the chair's own progress while the user
    pauses the path; in the S5 fallback at ``rate`` (:func:`_fallback_rate`: the reference
    slows with the chair, it never runs ahead)."""
    if s.prev_t is None:
        return s.ref_time
    dt = (t - s.prev_t) * rate
    if s.shared is not None:
        if s.prev_mode == RUNNING or s.shared.paused:
            return s.ref_time + dt * s.shared.rate
        return s.ref_time
    return s.ref_time + dt if s.prev_mode == RUNNING else s.ref_time


def _within_the_chair(c: LoopConfig | OpenLoopConfig, u1: float, u2: float, enable: bool,
                      disarmed: bool) -> tuple[float, float, bool, bool]:
    """S12, after the drive level: zero with the brakes on while the device is disarmed (a
    drive that keeps its last set-point must never be handed a non-zero one), else the command
    clamped to the chair's rim-speed limits. Returns (u1, u2, enable, clamped)."""
    if disarmed:
        return 0.0, 0.0, False, bool(enable or u1 != 0.0 or u2 != 0.0)
    if c.setpoints is not None and enable:
        u1, u2, clamped = clamp_setpoints(c.setpoints, u1, u2)
        return u1, u2, enable, clamped
    return u1, u2, enable, False


# --------------------------------------------------------------------------- the open loop

class CommandSource(Protocol):
    """The open-loop command source: chair inputs sample by sample, played one per period
    while the supervisor runs (an identification signal:
    :class:`chairpilot.runtime.excite.ExciteSource`), and why its experiment must stop.

    ``n`` samples; ``at(k)`` the chair inputs (u1, u2) of sample k [input units];
    ``stop_cause(k, frame, late)`` why to stop while sample k is next ("" none) given this
    period's frame status (FRAME_OK, ...) and how late the cycle started [s].
    """

    @property
    def n(self) -> int: ...

    def at(self, k: int) -> tuple[float, float]: ...

    def stop_cause(self, k: int, frame: int, late: float) -> str: ...


@dataclass(frozen=True, kw_only=True)
class OpenLoopConfig:
    """What :func:`run_loop` needs to play an open-loop :class:`CommandSource` instead of
    following a path (:func:`open_loop_step`).

    Attributes
    ----------
    source : the command source
    geometry, odometry_method, ts : as in :class:`LoopConfig`
    limits : the chair's limits (a backend's own S12 set-point map is built from them)
    supervisor : the supervisor in its open-loop mode (``open_loop``: the geofence, the speed
        bounds, every stop the S18 feed-forward one)
    arm_timeout_s, hold_s, hold_timeout_s, post_fault_s, setpoints : as in
        :class:`LoopConfig` (``post_fault_s``: after a stop the sequencer did not ask for --
        the supervisor's, or the source's own -- the chair is held braked at least this long,
        then until measured at rest while the frames are good, S13)
    """

    source: CommandSource
    geometry: Geometry
    limits: Limits
    supervisor: SupervisorConfig
    ts: float
    odometry_method: str = "arc"
    arm_timeout_s: float = 5.0
    hold_s: float = 1.0
    hold_timeout_s: float = 5.0
    post_fault_s: float = 3.0
    setpoints: SetpointMap | None = None

    def __post_init__(self) -> None:
        if not self.supervisor.open_loop:
            raise ChairpilotError("an open-loop run needs the supervisor in its open-loop mode "
                                  "(SupervisorConfig.open_loop)")
        if self.odometry_method not in METHODS:
            raise ChairpilotError(f"odometry method {self.odometry_method!r} is unknown "
                                  f"(expected one of {', '.join(METHODS)})")
        if not (math.isfinite(self.ts) and self.ts > 0.0):
            raise ChairpilotError(f"period {self.ts!r} s must be a positive number of seconds")

    @property
    def duration(self) -> float:
        """The source's length [s]."""
        return self.source.n * self.ts


@keyword_only
class OpenLoopState(NamedTuple):
    """Explicit state of :func:`open_loop_step` (the fields it shares with :class:`LoopState`
    mean the same).

    Attributes
    ----------
    played : samples of the source played
    reason : why the source stopped before its end ("" none): its own stop cause, or the
        supervisor's reason when the supervisor stopped it
    """

    odo: OdometryState
    sup: SupervisorState
    frame_t: float | None = None
    frame_dev_t: float | None = None
    prev_t: float | None = None
    prev_mode: Mode | None = None
    k: int = 0
    played: int = 0
    reason: str = ""
    shared: None = None


#: the configuration of either kind of run
AnyLoopConfig = LoopConfig | OpenLoopConfig


def open_loop_init(config: OpenLoopConfig) -> OpenLoopState:
    """Before configuration: odometry at (0, 0, 0) (the pose is relative to where the chair
    stood), nothing played."""
    return OpenLoopState(odo=odometry_init(), sup=supervisor_init(config.supervisor))


#: a cycle whose start came more than this after one period [s] started late (float noise of
#: the clock's sums is far below it)
LATE_TOLERANCE = 1e-9


def late_by(cycle_time: float, ts: float) -> float:
    """How much later than due a cycle of ``cycle_time`` started [s] (0.0 when on time): the
    clock starts a cycle one period after the previous one, or later (never earlier)."""
    late = cycle_time - ts
    return late if late > LATE_TOLERANCE else 0.0


def open_loop_step(config: OpenLoopConfig, state: OpenLoopState, measurement: EncoderFrame,
                   t: float, *, request: str | None = None, cycle_time: float | None = None,
                   disarmed: bool = False) -> tuple[Command, OpenLoopState, StepRecord]:
    """One period of an open-loop run (pure): :func:`loop_step` with the command source in
    place of the tracker and the drive loops.

    The frame is classified and integrated as in :func:`loop_step`; while the source plays,
    its own stop cause (``source.stop_cause``) turns this period's request into a stop; the
    supervisor in its open-loop mode decides; while RUNNING the next sample is the chair
    inputs; the gate and S12 follow as in :func:`loop_step`. The record is a
    :class:`StepRecord` without a reference (zero) whose ``ref_time`` is the source's time
    played [s], ``v_c, w_c`` the supervisor's drive-model prediction and ``u_v, u_w`` the
    source's inputs before the gate.

    Parameters and returns as :func:`loop_step` (no user input, no scan).
    """
    c, s = config, state
    t = float(t)
    frame, odo, frame_t, frame_dev_t, v_m, w_m = _odometry(c, s, measurement, t)
    if cycle_time is None:
        cycle_time = t - s.prev_t if s.prev_t is not None else c.ts
    reason, asked = s.reason, request
    playing = s.prev_mode == RUNNING
    if playing and not reason:
        reason = c.source.stop_cause(s.played, frame, late_by(cycle_time, c.ts))
        if reason and request is None:
            request = Request.STOP
    d, sup = supervisor_step(c.supervisor, s.sup, SupervisorInputs(
        t=t, request=request, frame=frame, v_meas=v_m, w_meas=w_m, cycle_time=cycle_time,
        x=odo.x, y=odo.y))
    if playing and not reason and asked is None and d.mode != RUNNING:
        reason = sup.reason or "the supervisor stopped the chair"
    played = s.played
    u = (0.0, 0.0)
    if d.drive == _CLOSED and d.mode == RUNNING and played < c.source.n:
        u = c.source.at(played)
        played += 1
    u1, u2, enable, flags, sup = supervisor_gate(c.supervisor, sup, d, u)
    u1, u2, enable, clamped = _within_the_chair(c, u1, u2, enable, disarmed)
    rec = StepRecord(
        t=t, k=s.k, x_r=0.0, y_r=0.0, theta_r=0.0, v_r=0.0, w_r=0.0,
        x=odo.x, y=odo.y, theta=odo.theta, v_t=0.0, w_t=0.0, v_c=d.v_target, w_c=d.w_target,
        e_v=0.0, e_w=0.0, u_v=float(u[0]), u_w=float(u[1]), u1=u1, u2=u2, enable=enable,
        v=d.v_meas, w=d.w_meas, state=d.state, mode=d.mode or "", flags=flags, frame=frame,
        ref_time=played * c.ts, cycle_time=cycle_time, drive_fallback=False,
        setpoint_clamped=clamped)
    new = OpenLoopState(odo=odo, sup=sup, frame_t=frame_t, frame_dev_t=frame_dev_t, prev_t=t,
                        prev_mode=d.mode if d.state == ACTIVE else None, k=s.k + 1,
                        played=played, reason=reason)
    return Command(u1, u2, enable), new, rec


# --------------------------------------------------------------------------- run_loop

@dataclass(frozen=True, kw_only=True)
class Stats:
    """median, p99, max [s] of a duration."""

    median: float
    p99: float
    max: float

    @classmethod
    def of(cls, a: np.ndarray) -> Stats:
        """The statistics of the durations ``a`` [s] (NaN when empty)."""
        if a.size == 0:
            return cls(median=math.nan, p99=math.nan, max=math.nan)
        return cls(median=float(np.median(a)), p99=float(np.percentile(a, 99)),
                   max=float(np.max(a)))


@dataclass(frozen=True, kw_only=True)
class TimingStats:
    """Wall-clock durations of backend read, loop step and backend write; cycle statistics.

    ``overruns`` counts cycles (start to start, on the loop's clock) longer than
    ``overrun_factor`` T; ``missed`` the deadlines the clock skipped; ``io_errors`` the reads
    and writes that raised.
    """

    read: Stats
    step: Stats
    write: Stats
    cycle: Stats
    overruns: int
    missed: int
    io_errors: int


@dataclass(frozen=True, kw_only=True)
class LoopEvents:
    """What happened in a run.

    completed : the path was tracked to its end, the chair stopped and was deactivated
    fault_detected_s : first time a fault flag was raised (None: none) [s]
    stop_completed_s : first time after that at which the chair was stopped (mode stopped) or
        the drive inhibited (FAULT) [s]
    final_state, final_mode : supervisor state at the end (the values: "fault", "stopped", ...;
        mode "" outside ACTIVE)
    reasons : distinct stop/fault reasons, in order
    phase : the sequencer's last phase (a :class:`Phase` value)
    terminated : the signal that ended the run early ("SIGTERM", ...; "" none) (S11)
    log_error : the log's write failure, one line ("" none): the run went on without it (S18)
    warnings : fallbacks the run went on through (the drive's NN-to-PID fallback, the S5
        reduced-speed fallback), each naming when: they do not fail a run that completes
    """

    completed: bool
    fault_detected_s: float | None
    stop_completed_s: float | None
    final_state: str
    final_mode: str
    reasons: tuple[str, ...]
    phase: str
    terminated: str = ""
    log_error: str = ""
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True, kw_only=True)
class LoopResult:
    """The outcome of :func:`run_loop`: periods stepped, the records (if kept), timing, events
    and the final state (an :class:`OpenLoopState` for an open-loop run)."""

    steps: int
    records: tuple[StepRecord, ...]
    timing: TimingStats
    events: LoopEvents
    state: LoopState | OpenLoopState


class Phase(StrEnum):
    """The lifecycle sequencer of :func:`run_loop`."""

    CONFIGURE = "configure"
    ACTIVATE = "activate"
    ARM = "arm"  # the neutral re-arm (S6)
    TRACK = "track"
    STOP = "stop"  # the end-of-path (or requested) stop
    HOLD = "hold"  # stopped, braked, stepping and logging until at rest for hold_s (S13)
    POST = "post"  # braked after a safety stop or fault, for post_fault_s
    DEACTIVATE = "deactivate"
    DONE = "done"


#: the request each phase sends to the supervisor every period
_PHASE_REQUEST: dict[Phase, str | None] = {
    Phase.CONFIGURE: Request.CONFIGURE, Phase.ACTIVATE: Request.ACTIVATE, Phase.ARM: Request.ARM,
    Phase.TRACK: None, Phase.STOP: Request.FINISH, Phase.DEACTIVATE: Request.DEACTIVATE,
    Phase.HOLD: None, Phase.POST: None, Phase.DONE: None}

def _phase_request(phase: Phase, terminated: str | bool) -> str | None:
    """The phase's request; the stop of a signal (or of an open-loop source's end) is a
    requested stop ("stop requested"), the end of the path's is not."""
    if phase == Phase.STOP and terminated:
        return Request.STOP
    return _PHASE_REQUEST[phase]


#: "at rest" for the hold (S13) [m/s], [rad/s]
REST_V = 0.01
REST_W = 0.02


def at_rest(rec: StepRecord) -> bool:
    """The chair is held at rest this period: the drive is off (braked) and the period's good
    frame measured it below S13's thresholds. (A chair standing at the end of its path while
    the path still runs is not yet held: the hold counts from the braked standstill.)"""
    return (not rec.enable and rec.frame == FRAME_OK and abs(rec.v) < REST_V
            and abs(rec.w) < REST_W)


#: the chair has not stayed put once its odometry left the pose it came to rest at by more
#: than this [m], [rad] (a chair creeping below the speed thresholds between encoder ticks)
REST_DRIFT_M = 0.002
REST_DRIFT_RAD = 0.005


def _rest(rec: StepRecord, since: float | None, pose: tuple[float, float, float] | None
          ) -> tuple[float | None, tuple[float, float, float] | None]:
    """Since when, and at which odometry pose, the chair has been at rest (S13): measured at
    rest every period, and never further than :data:`REST_DRIFT_M` / :data:`REST_DRIFT_RAD` from
    where the rest began (else the rest begins anew, here)."""
    if not at_rest(rec):
        return None, None
    here = (rec.x, rec.y, rec.theta)
    if since is None or pose is None or math.hypot(here[0] - pose[0], here[1] - pose[1]) > \
            REST_DRIFT_M or abs(math.remainder(here[2] - pose[2], _TWO_PI)) > REST_DRIFT_RAD:
        return rec.t, here
    return since, pose


def _safety_stopped(phase: Phase, rec: StepRecord) -> bool:
    """A fault, or a stop the sequencer did not ask for: wait braked (phase POST)."""
    if phase in (Phase.POST, Phase.DEACTIVATE, Phase.DONE) or (
            phase == Phase.HOLD and rec.state != FAULT):
        return False
    return rec.state == FAULT or (phase in (Phase.ARM, Phase.TRACK) and rec.state == ACTIVE
                                  and rec.mode in (STOPPING, STOPPED) and not rec.paused)


def _after_arm(config: AnyLoopConfig, rec: StepRecord, since: float, rest_s: float
               ) -> Phase | None:
    if rec.mode == RUNNING:
        return Phase.TRACK
    return Phase.DEACTIVATE if rec.t - since > config.arm_timeout_s else None


def _note_timeout(config: LoopConfig | OpenLoopConfig, tally: _Tally, prev: Phase, phase: Phase,
                  rec: StepRecord) -> None:
    """The end-of-path stop began because the settle time ran out: the run says so."""
    if (prev == Phase.TRACK and phase == Phase.STOP and isinstance(config, LoopConfig)
            and not _came_to_rest(config, rec)):
        tally.reasons.append(TIMEOUT_REASON)


def _came_to_rest(config: LoopConfig, rec: StepRecord) -> bool:
    """At the end of the path, the chair and its limited target at rest (a tracker target
    against the path's direction is held at zero: S13)."""
    sc = config.supervisor
    return abs(rec.v) < sc.neutral_v and abs(rec.v_c) < sc.neutral_v


def _after_track(config: AnyLoopConfig, rec: StepRecord, since: float, rest_s: float
                 ) -> Phase | None:
    assert isinstance(config, LoopConfig)  # (the open loop's is _after_signal)
    end = config.trajectory.duration
    if rec.ref_time < end:
        return None
    resting = _came_to_rest(config, rec)
    return Phase.STOP if resting or rec.ref_time >= end + config.settle_s else None


def _held(config: AnyLoopConfig, rec: StepRecord, since: float, rest_s: float) -> bool:
    """The hold is over: at rest for ``hold_s``, or ``hold_timeout_s`` since ``since``."""
    return rest_s >= config.hold_s - 1e-9 or rec.t - since >= config.hold_timeout_s - 1e-9


def _after_hold(config: AnyLoopConfig, rec: StepRecord, since: float, rest_s: float
                ) -> Phase | None:
    return Phase.DEACTIVATE if _held(config, rec, since, rest_s) else None


def _after_post(config: AnyLoopConfig, rec: StepRecord, since: float, rest_s: float
                ) -> Phase | None:
    if not (rec.state == FAULT or rec.mode == STOPPED or rec.state == INACTIVE):
        return Phase.POST  # restart the wait while the stop is still running
    if rec.t - since < config.post_fault_s:
        return None
    if rec.frame == FRAME_OK and not _held(config, rec, since, rest_s):
        return None  # S13: the chair is watched until it is at rest
    return Phase.DEACTIVATE if rec.state == ACTIVE else Phase.DONE


_After = Callable[[AnyLoopConfig, StepRecord, float, float], "Phase | None"]


def _phase_when(condition: Callable[[StepRecord], bool], then: Phase) -> _After:
    """A phase that ends as soon as ``condition(record)`` holds."""
    def after(config: AnyLoopConfig, rec: StepRecord, since: float, rest_s: float
              ) -> Phase | None:
        return then if condition(rec) else None
    return after


#: per phase: the next phase after this period's record, the phase's start [s] and the time the
#: chair has been at rest [s] (None: stay)
_AFTER: dict[Phase, _After] = {
    Phase.CONFIGURE: _phase_when(lambda r: r.state == INACTIVE, Phase.ACTIVATE),
    Phase.ACTIVATE: _phase_when(lambda r: r.state == ACTIVE, Phase.ARM),
    Phase.ARM: _after_arm,
    Phase.TRACK: _after_track,
    Phase.STOP: _phase_when(lambda r: r.mode == STOPPED, Phase.HOLD),
    Phase.HOLD: _after_hold,
    Phase.POST: _after_post,
    Phase.DEACTIVATE: _phase_when(lambda r: r.state in (INACTIVE, FAULT), Phase.DONE),
    Phase.DONE: lambda config, rec, since, rest_s: None,  # the last phase
}


def _after_signal(config: AnyLoopConfig, rec: StepRecord, since: float, rest_s: float
                  ) -> Phase | None:
    """TRACK of an open-loop run: the source plays until its last sample has been played;
    then its stop (a requested one, S18 through the drive model)."""
    assert isinstance(config, OpenLoopConfig)
    return Phase.STOP if rec.ref_time >= config.duration - 1e-9 else None


#: the sequencer of an open-loop run: TRACK plays the command source
_AFTER_OPEN: dict[Phase, _After] = {**_AFTER, Phase.TRACK: _after_signal}


def _terminate(phase: Phase, rec: StepRecord) -> Phase:
    """S11: the phase a stop request (a signal) turns ``phase`` into: a deactivation -- a
    controlled stop and the hold first when moving (S13), then INACTIVE -- or the end when
    nothing is active."""
    if phase in (Phase.CONFIGURE, Phase.ACTIVATE):
        return Phase.DONE  # not active yet: the final brake and deactivation suffice
    if phase in (Phase.DEACTIVATE, Phase.DONE, Phase.STOP, Phase.HOLD):
        return phase  # already stopping or holding: that ends in a deactivation
    if rec.state != ACTIVE:
        return Phase.DONE
    return Phase.STOP if rec.mode in (RUNNING, STOPPING) else Phase.DEACTIVATE


def _next_phase(config: AnyLoopConfig, phase: Phase, rec: StepRecord, since: float,
                rest_s: float = 0.0) -> tuple[Phase, float]:
    """The lifecycle sequencer of :func:`run_loop`: (phase, time the phase started [s]);
    ``rest_s``: how long the chair has been measured at rest without interruption [s]."""
    if _safety_stopped(phase, rec):
        return Phase.POST, rec.t
    nxt = (_AFTER_OPEN if isinstance(config, OpenLoopConfig) else _AFTER)[phase](
        config, rec, since, rest_s)
    return (phase, since) if nxt is None else (nxt, rec.t)


#: periods whose durations are kept exactly (21.8 min at 20 ms, 2 MB); a longer run keeps a
#: uniform sample of this size (reservoir sampling) and the exact maxima, so the loop's memory
#: does not grow with the run's length (D3)
TIMING_SAMPLES = 65536


class _Tally:
    """What :func:`run_loop` keeps of a run besides the records (the imperative shell's
    accumulator: preallocated duration arrays -- bounded, see :data:`TIMING_SAMPLES` --,
    counters and the events so far)."""

    def __init__(self, n_cap: int):
        self.n_cap = n_cap = max(1, min(int(n_cap), TIMING_SAMPLES))
        self.durations = np.zeros((3, n_cap))  # read, step, write [s]
        self.cycles = np.zeros(n_cap)  # [s]
        self.peaks = [0.0, 0.0, 0.0, 0.0]  # exact maxima of read, step, write, cycle [s]
        self._sample = random.Random(0)  # which periods a long run keeps (deterministic)
        self.steps = self.io_errors = self.overruns = 0
        self.fault_t: float | None = None
        self.stop_t: float | None = None
        self.reasons: list[str] = []
        self.warnings: list[str] = []
        self.stop_fault_t: float | None = None  # the first fault that is not only a warning
        self.completed = False
        self.terminated = ""
        self.log_error = ""

    def count(self, rec: StepRecord, reason: str, times: tuple[float, float, float, float],
              cycle: float, overrun: bool, read_error: str = "") -> None:
        """Account for one period: durations from the four perf-counter ``times`` [s]. A stop
        on stale data while the reads fail names the device's error first (its real cause)."""
        n = self.steps
        slot = n if n < self.n_cap else self._sample.randrange(n + 1)
        if slot < self.n_cap:
            r0, r1, r2, r3 = times
            self.durations[0, slot], self.durations[1, slot], self.durations[2, slot] = (
                r1 - r0, r2 - r1, r3 - r2)
            self.cycles[slot] = cycle
        if n >= self.n_cap:  # the exact maxima, whatever the sample keeps
            r0, r1, r2, r3 = times
            pk = self.peaks
            pk[0], pk[1], pk[2] = max(pk[0], r1 - r0), max(pk[1], r2 - r1), max(pk[2], r3 - r2)
            pk[3] = max(pk[3], cycle)
        self.steps = n + 1
        self.overruns += overrun
        if rec.flags & FAULT_FLAGS and self.fault_t is None:
            self.fault_t = rec.t
        if rec.flags & _STOP_FLAGS and self.stop_fault_t is None:
            self.stop_fault_t = rec.t
        if rec.flags & _WARN_FLAGS:
            self.warn(rec)
        if self.fault_t is not None and self.stop_t is None and (
                rec.mode == STOPPED or rec.state == FAULT):
            self.stop_t = rec.t
        if read_error and rec.flags & FLAG_STALE:
            cause = f"the device's reads failed: {read_error}"
            if cause not in self.reasons:
                self.reasons.append(cause)
        if reason and (not self.reasons or self.reasons[-1] != reason):
            self.reasons.append(reason)

    def warn(self, rec: StepRecord) -> None:
        """A fallback that lets the run go on: a warning, once per kind (its first time)."""
        for flag, what in _WARNINGS:
            if rec.flags & flag and not any(w.startswith(what) for w in self.warnings):
                self.warnings.append(f"{what} at t = {rec.t:.2f} s (flag {flag_names(flag)[0]})")

    def timing(self, missed: int) -> TimingStats:
        """The run's timing statistics (``missed``: deadlines the clock skipped)."""
        n = min(self.steps, self.n_cap)
        d = self.durations
        stats = [Stats.of(d[0, :n]), Stats.of(d[1, :n]), Stats.of(d[2, :n]),
                 Stats.of(self.cycles[1:n])]
        if self.steps > self.n_cap:  # a sample: the maxima are the exact ones
            stats = [Stats(median=x.median, p99=x.p99, max=max(x.max, pk))
                     for x, pk in zip(stats, self.peaks)]
        return TimingStats(read=stats[0], step=stats[1], write=stats[2], cycle=stats[3],
                           overruns=self.overruns, missed=missed, io_errors=self.io_errors)


def _read(backend: Backend, t: float, dt: float, last: EncoderFrame
          ) -> tuple[EncoderFrame, str]:
    """The backend's frame, or a missing one repeating the last counters when the read raised
    (H4). Returns (frame, the read's error in one line: "" when it did not raise)."""
    try:
        return backend.read(t, dt), ""
    except (ChairpilotError, OSError) as exc:
        why = " ".join(str(exc).split()) or type(exc).__name__
        return _Frame(t, last.ticks_right, last.ticks_left, last.seq, False), why


def _write(backend: Backend, t: float, dt: float, cmd: Command) -> bool:
    """Write the command; True when the write raised (H4: the loop goes on, the data go
    stale and the supervisor stops the chair)."""
    try:
        backend.write(t, dt, cmd)
    except (ChairpilotError, OSError):
        return True
    return False


def _open_log(log: str | Path | RecordSink | None, scene: Trajectory | None = None,
              simulated: bool = False) -> tuple[CsvLog | McapLog | ProcessLog | None,
                                                RecordSink | None]:
    """(the log run_loop owns, the sink it writes to): a path is opened here, as a CsvLog or,
    for a ``.mcap`` path, an MCAP log that also draws ``scene`` (``simulated``: a run on a
    simulated clock waits for its logger rather than drop a row)."""
    if isinstance(log, (str, Path)):
        own = open_log(log, StepRecord._fields, scene=scene, live=True,
                       when_full="wait" if simulated else "drop")
        return own, own
    return None, log


def _device_setpoints(config: AnyLoopConfig, backend: Backend) -> AnyLoopConfig:
    """The config with the backend's own set-point map (S12), when it declares one
    (``backend.setpoint_map(geometry, limits) -> SetpointMap | None``)."""
    declare = getattr(backend, "setpoint_map", None)
    if not callable(declare):
        return config
    m = declare(config.geometry, config.limits if isinstance(config, OpenLoopConfig)
                else config.design.limits)
    if m is None:
        return config
    return replace(config, setpoints=m)


def _disarmed(backend: Backend) -> bool:
    """The device reports an axis error or left closed-loop control (``backend.disarmed``)."""
    return bool(getattr(backend, "disarmed", False))


def _logged(sink: RecordSink, rec: StepRecord, tally: _Tally) -> bool:
    """Write the record to the sink; False when the write failed (ENOSPC, EIO, ...): the
    failure is reported once (one warning line, ``LoopEvents.log_error``) and the run goes on
    -- logging never stops the chair (S18)."""
    try:
        sink.write(rec)
    except OSError as exc:
        reason = getattr(exc, "reason", None) or exc.strerror or exc.__class__.__name__
        tally.log_error = (f"the run log could not be written at t = {rec.t:.2f} s "
                           f"({reason}); the run goes on without it")
        warnings.warn(tally.log_error, LogWarning, stacklevel=3)
        return False
    return True


def _brake(backend: Backend, t: float, ts: float) -> None:
    """Zero set-point, then deactivate (brakes on) -- whatever happened before (S11)."""
    try:
        backend.write(t, ts, Command(0.0, 0.0, False))
    except Exception:  # noqa: BLE001 - the brakes below must still be applied
        pass
    backend.deactivate()


def run_loop(backend: Backend, config: AnyLoopConfig, *, clock: RealClock | SimClock,
             duration: float | None = None,
             on_record: Callable[[StepRecord], None] | None = None,
             log: str | Path | RecordSink | None = None,
             keep_records: bool = True, stop: StopRequest | None = None,
             user_input: InputSource | None = None) -> LoopResult:
    """Run the loop on a backend until the path is done (or ``duration`` [s] of loop time).

    The command source is the config's: a :class:`LoopConfig` follows its path
    (:func:`loop_step`), an :class:`OpenLoopConfig` plays its :class:`CommandSource`
    (:func:`open_loop_step`: TRACK plays it, then STOP, HOLD and the deactivation; a stop the
    sequencer did not ask for, its source's own included, is POST) -- the same clock, I/O,
    sequencer, S11 termination, S13 hold and log.

    Parameters
    ----------
    backend : a Backend (chairpilot.hw_io.base protocol); configured and activated here, always
        deactivated on return (brakes on)
    config : :class:`LoopConfig` or :class:`OpenLoopConfig`
    clock : :class:`chairpilot.runtime.clock.RealClock` or :class:`chairpilot.runtime.clock.SimClock`
    duration : hard limit of loop time [s]; default: path duration (over the S5 fallback's
        speed factor) + settle + arming + 60 s; for an open-loop source its length + arming +
        the hold's timeout + 20 s
    on_record : called with every :class:`StepRecord` (outside the timed step)
    log : a path (a :class:`chairpilot.runtime.log.CsvLog` is written there; for a ``.mcap`` path a
        :class:`chairpilot.runtime.mcaplog.McapLog`) or an object with ``write(record)``
    keep_records : keep every record in the result (False for long soak runs)
    stop : a stop request read once per period (S11); default: that of the active
        :func:`chairpilot.runtime.termination.handle_termination` block, if any
    user_input : the user's input device, polled once per period (non-blocking; None:
        neutral); the backend's optional ``scan()`` gives the range scan of the collision
        monitor (:mod:`chairpilot.runtime.collision`)

    Returns
    -------
    LoopResult
    """
    config = _device_setpoints(config, backend)
    ts = config.ts
    # the command source: an open-loop one (open_cfg), or the path (path_cfg)
    open_cfg = config if isinstance(config, OpenLoopConfig) else None
    path_cfg = config if isinstance(config, LoopConfig) else None
    state, duration, own_log, sink = _start(config, duration, log, isinstance(clock, SimClock))
    request = stop if stop is not None else current_stop()
    tally = _Tally(int(duration / ts) + 16)
    records: list[StepRecord] = []
    phase, since = Phase.CONFIGURE, 0.0
    last: EncoderFrame = _Frame(0.0, 0, 0, -1, False)  # the last frame read (for a failed read)
    perf = time.perf_counter
    overrun_s = config.supervisor.overrun_factor * ts
    t = 0.0
    rest_since: float | None = None  # loop time since which the chair is at rest (S13) [s]
    rest_pose: tuple[float, float, float] | None = None  # the odometry pose since then
    ok = False
    scan_of = (getattr(backend, "scan", None)
               if path_cfg is not None and path_cfg.shared is not None else None)
    try:
        backend.configure()
        backend.activate()
        tick = clock.start()
        while tick.t <= duration + 1e-9 and phase != Phase.DONE:
            t = tick.t
            dt = tick.cycle if tick.k else ts
            r0 = perf()
            m, read_error = _read(backend, t, dt, last)
            r1 = perf()
            if open_cfg is not None:
                cmd, state, rec = open_loop_step(open_cfg, cast(OpenLoopState, state), m, t,
                                                 request=_phase_request(phase, True),
                                                 cycle_time=dt if tick.k else None,
                                                 disarmed=_disarmed(backend))
            else:
                user = user_input.poll(t) if user_input is not None else NO_INPUT
                cmd, state, rec = loop_step(cast(LoopConfig, path_cfg), cast(LoopState, state),
                                            m, t,
                                            request=_phase_request(phase, tally.terminated),
                                            cycle_time=dt if tick.k else None, user=user,
                                            scan=scan_of() if scan_of is not None else None,
                                            disarmed=_disarmed(backend))
            r2 = perf()
            write_failed = _write(backend, t, dt, cmd)
            r3 = perf()
            last = m
            tally.io_errors += bool(read_error) + write_failed
            tally.count(rec, _reason(state), (r0, r1, r2, r3), dt,
                        bool(tick.k) and dt > overrun_s, read_error)
            if keep_records:
                records.append(rec)
            if sink is not None and not _logged(sink, rec, tally):
                sink = None  # S18: the run goes on without its log
            if on_record is not None:
                on_record(rec)
            prev = phase
            rest_since, rest_pose = _rest(rec, rest_since, rest_pose)
            phase, since = _next_phase(config, phase, rec, since,
                                       0.0 if rest_since is None else rec.t - rest_since)
            _note_timeout(config, tally, prev, phase, rec)
            if request is not None and request.signum and not tally.terminated:
                tally.terminated = request.name  # S11: stop, deactivate, return normally
                phase, since = _terminate(phase, rec), rec.t
            if prev == Phase.DEACTIVATE and phase == Phase.DONE and rec.state == INACTIVE:
                tally.completed = tally.completed or _tracked_to_end(config, rec)
            if phase == Phase.DONE:
                break
            tick = clock.wait_next()
        ok = True
    finally:
        try:
            _brake(backend, t, ts)
        finally:
            if own_log is not None:
                if ok:
                    own_log.close()
                else:  # S11: an exception in the loop keeps the rows written so far
                    own_log.finish()
    own_error = getattr(own_log, "error", None)  # a CsvLog keeps its write failure (S18)
    if own_error and not tally.log_error:
        tally.log_error = own_error
    return _result(tally, records, state, phase, int(getattr(clock, "missed_total", 0)))


def _start(config: AnyLoopConfig, duration: float | None, log: str | Path | RecordSink | None,
           simulated: bool = False
           ) -> tuple[LoopState | OpenLoopState, float, CsvLog | McapLog | ProcessLog | None,
                      RecordSink | None]:
    """A run's initial state, its time limit [s] and its log (:func:`run_loop`; ``simulated``:
    on a simulated clock, see :func:`_open_log`)."""
    if isinstance(config, OpenLoopConfig):
        if duration is None:
            duration = config.duration + config.arm_timeout_s + config.hold_timeout_s + 20.0
        return (open_loop_init(config), duration) + _open_log(log, simulated=simulated)
    if duration is None:  # (the S5 fallback slows the reference: room for that too)
        duration = (config.trajectory.duration / config.supervisor.fallback_scale
                    + config.settle_s + config.arm_timeout_s + 60.0)
    return (loop_init(config), duration) + _open_log(log, config.trajectory, simulated)


def _result(tally: _Tally, records: list[StepRecord], state: LoopState | OpenLoopState,
            phase: Phase,
            missed: int) -> LoopResult:
    """The :class:`LoopResult` of a finished run (states and phase as their plain values)."""
    sup = state.sup
    events = LoopEvents(completed=tally.completed and tally.stop_fault_t is None,
                        fault_detected_s=tally.fault_t, stop_completed_s=tally.stop_t,
                        final_state=Lifecycle(sup.state).value,
                        final_mode=Mode(sup.mode).value if sup.mode is not None else "",
                        reasons=tuple(tally.reasons), phase=Phase(phase).value,
                        terminated=tally.terminated, log_error=tally.log_error,
                        warnings=tuple(tally.warnings))
    return LoopResult(steps=tally.steps, records=tuple(records), timing=tally.timing(missed),
                      events=events, state=state)


def _clearance(c: SharedConfig, clearance: float) -> float:
    """The log's clearance: at most the scan's range, -1 when none was measured."""
    if c.monitor is None or math.isnan(clearance):
        return -1.0
    return min(clearance, c.monitor.range_max)


def _reason(state: LoopState | OpenLoopState) -> str:
    """The stop reason of this period: shared control's (a pause, a device gone, a blocked
    path) or an open-loop source's before the supervisor's."""
    if isinstance(state, OpenLoopState):
        return state.reason or state.sup.reason
    sh = state.shared
    return sh.reason if sh is not None and sh.reason else state.sup.reason


def _tracked_to_end(config: AnyLoopConfig, rec: StepRecord) -> bool:
    """The path was followed, or the source played, to its end."""
    end = config.duration if isinstance(config, OpenLoopConfig) else config.trajectory.duration
    return rec.ref_time >= end - 1e-9
