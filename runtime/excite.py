"""The open-loop identification experiment on any backend (``chairpilot excite``).

:func:`run_excitation` plays one :class:`chairpilot.runtime.excitation.Excitation` on the chair's two
inputs, open loop, under the safety supervisor (:mod:`chairpilot.runtime.supervisor`), and streams the log
that :mod:`chairpilot.design.identification.identifier` fits the drive model to: CSV columns ``t,u1,u2,v,w`` [s, input
units, m/s, rad/s] and the odometry pose ``x,y,theta`` (extra columns, ignored by the fit).
``u(k)`` is the input written at ``t(k)`` and held until ``t(k+1)``; ``v(k)``, ``w(k)`` are what
the wheel encoders measure: the change of the wheel angles over the period ending at ``t(k)``,
through the odometry geometry, divided by the period -- the MEAN speed over [t(k-1), t(k)],
not the speed at t(k).

Per period (one :func:`excite_step`, pure, explicit state):

1. the encoder frame is classified (:func:`chairpilot.runtime.supervisor.check_frame`) and integrated by
   the odometry (:mod:`chairpilot.runtime.odometry`);
2. what only the log needs (:func:`stop_cause`): a frame that is missing or implausible, or a
   cycle that started late, leaves the log no longer uniform and measured, so it ends there and
   the supervisor is asked to stop; so does a stop requested from outside (SIGINT, SIGTERM:
   ``stop_request``) and the end of the signal;
3. the supervisor in its open-loop mode (:func:`chairpilot.runtime.supervisor.supervisor_step`,
   ``SupervisorConfig.open_loop``; :func:`excite_config`): lifecycle, re-arm (S1, S6), stale and
   implausible data (S2, S3), the deadline monitor (S5), the S10/S17 wheel checks against the
   drive model's prediction of the inputs written, a measured |v|, |w| or rim speed beyond its
   limit and the geofence (the distance from where the signal began plus the way a stop from
   now takes reaching ``radius_m``); every stop is its S18 feed-forward stop through the drive
   model (inputs that bring the model to rest at the deceleration limits), ending in STOPPED
   (brakes on, a new re-arm needed, S6) or, after implausible motion, in FAULT;
4. the chair inputs -- the signal while RUNNING -- pass the supervisor's gate
   (:func:`chairpilot.runtime.supervisor.supervisor_gate`: S3 on the values, +-u_max, the S17
   governor, the stop's inputs, zero and brakes unless moving in ACTIVE, the first command of a
   run zero).

After the stop the chair is held braked until measured at rest for ``hold_s`` (S13, the
hold of :func:`chairpilot.runtime.loop.run_loop`), then deactivated.

:func:`run_excitation` owns time like :func:`chairpilot.runtime.loop.run_loop` (a clock paces the steps;
the backend I/O is the loop's: :func:`chairpilot.runtime.loop.read_frame`,
:func:`chairpilot.runtime.loop.write_command`, :func:`chairpilot.runtime.loop.brake` -- always braked
and deactivated at the end) and keeps the log it wrote when the run ends early or is
interrupted (it holds only uniform, measured rows). Its sequencer (:class:`ExcitePhase`) and
:func:`excite_step` are still its own, beside :func:`chairpilot.runtime.loop.loop_step`: the
loop's step is built around a drive design and a path, which an experiment on a bare model
has not.
:func:`plan_excitation` chooses the signals and their amplitude before anything moves: the
nominal chair's predicted motion (:func:`predict_motion`) must stay within the limits.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> from chairpilot.runtime.excitation import excitation_signal
>>> from chairpilot.runtime.clock import SimClock
>>> m = load_model()
>>> x = excitation_signal("prbs", duration=20.0, ts=m.ts, amplitude=(0.3, 0.3))
>>> res = run_excitation(chair, x, excite_config(m), clock=SimClock(m.ts))  # doctest: +SKIP
>>> res.completed, res.samples                                             # doctest: +SKIP
(True, 1000)
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .clock import RealClock, SimClock
from .errors import ChairpilotError
from .excitation import Excitation, ExcitationError
from .log import CsvLog
from .loop import (NO_FRAME, REST_V, REST_W, Backend, Command, EncoderFrame, brake, read_frame,
                   write_command)
from .lti import c2d_zoh, mimo_tf_to_ss
from .model import ChairModel, Geometry, Limits, Plant
from .odometry import OdometryState, odometry_init, odometry_rebase, odometry_step
from .records import keyword_only
from .supervisor import (ACTIVE, FAULT, FRAME_BAD, FRAME_OK, INACTIVE, RUNNING, STOPPED, Drive,
                         Request, SupervisorConfig, SupervisorInputs, SupervisorState,
                         check_frame, supervisor_config, supervisor_gate, supervisor_init,
                         supervisor_step)

__all__ = [
    "LOG_FIELDS",
    "RADIUS_M",
    "EXCITE_STALL_SPEED",
    "EXCITE_STALL_RATIO",
    "ExcitePhase",
    "ExciteConfig",
    "ExciteState",
    "ExciteRecord",
    "ExciteResult",
    "MotionPrediction",
    "excite_config",
    "excite_init",
    "excite_step",
    "stop_cause",
    "run_excitation",
    "predict_motion",
    "amplitude_scale",
    "ExcitePlan",
    "plan_excitation",
]

#: the log's columns: the identification data, then the odometry pose (ignored by the fit)
LOG_FIELDS = ("t", "u1", "u2", "v", "w", "x", "y", "theta")
#: the chair stays within this distance of where the experiment started [m]
RADIUS_M = 3.0
#: the drive's lag assumed for the radius check when the model has no plant [s]
DEFAULT_LAG_S = 1.0
#: the supervisor's ``stall_speed`` in an experiment, at least [m/s]: the chair differs from
#: the nominal drive model (that is why it is identified), and near a zero crossing of the
#: signal a predicted rim speed of a few cm/s may have the other sign than the measured one
#: (the physics chair of the paper's model: 0.056 m/s for 0.2 s); frozen or stuck wheels are
#: still caught from a predicted rim speed of twice this
EXCITE_STALL_SPEED = 0.06
#: ... and its ``stall_ratio`` at most: a wheel is judged stalled only when it measures less
#: than this fraction of its predicted rim speed (an unknown chair's couplings differ: the
#: identification tests' true chair, g12 of the other sign, measured a quarter of the
#: prediction on one wheel for 0.2 s); frozen counts (zero) are still caught
EXCITE_STALL_RATIO = 0.1


class ExcitePhase(StrEnum):
    """The runner's sequence."""

    CONFIGURE = "configure"
    ACTIVATE = "activate"
    ARM = "arm"  # the neutral re-arm (S6)
    EXCITE = "excite"  # the signal
    STOP = "stop"  # the supervisor's stop, until it has stopped
    HOLD = "hold"  # stopped, braked, until measured at rest for hold_s (S13)
    DEACTIVATE = "deactivate"
    DONE = "done"


_REQUEST = {ExcitePhase.CONFIGURE: Request.CONFIGURE, ExcitePhase.ACTIVATE: Request.ACTIVATE,
            ExcitePhase.ARM: Request.ARM, ExcitePhase.EXCITE: None,
            ExcitePhase.STOP: Request.STOP, ExcitePhase.HOLD: None,
            ExcitePhase.DEACTIVATE: Request.DEACTIVATE,
            ExcitePhase.DONE: None}


@dataclass(frozen=True, kw_only=True)
class ExciteConfig:
    """What the runner needs (build with :func:`excite_config`).

    Attributes
    ----------
    ts : period [s]
    geometry : the odometry geometry (the nominal one: the log is what the encoders measure
        through it)
    limits : the chair's limits
    supervisor : the supervisor's parameters, in its open-loop mode (its ``radius_m`` and
        ``geofence_lag_s``: the geofence)
    arm_timeout_s : give up when the re-arm has not completed within this time [s]
    stop_timeout_s : brake when the stop has not completed within this time [s]
    hold_s : after the stop, time the chair must be measured at rest (braked, |v| <
        :data:`chairpilot.runtime.loop.REST_V`, |w| < ``REST_W``) before the deactivation (S13) [s]
    hold_timeout_s : longest hold [s]; after it the runner deactivates (brakes on) anyway
    odometry_method : "arc" or "euler"
    """

    ts: float
    geometry: Geometry
    limits: Limits
    supervisor: SupervisorConfig
    arm_timeout_s: float = 5.0
    stop_timeout_s: float = 10.0
    hold_s: float = 1.0
    hold_timeout_s: float = 5.0
    odometry_method: str = "arc"


def excite_config(model: ChairModel, *, radius_m: float = RADIUS_M,
                  geometry: Geometry | None = None, **supervisor_overrides: Any
                  ) -> ExciteConfig:
    """The runner's configuration from the nominal model (``--model BASE``).

    The supervisor's parameters come from the model's limits, geometry and plant (its drive
    model: :func:`chairpilot.runtime.supervisor.supervisor_config`) in the open-loop mode with the
    geofence ``radius_m``, ``stall_speed`` at least :data:`EXCITE_STALL_SPEED` and
    ``stall_ratio`` at most :data:`EXCITE_STALL_RATIO`;
    ``supervisor_overrides`` set any other field. The geofence's
    drive lag ``geofence_lag_s`` is the sum of the time constants of the nominal g11 (the mean
    delay of a low-pass; :data:`DEFAULT_LAG_S` without a plant).

    Raises
    ------
    ChairpilotError
        a radius that is not a positive number of metres.
    """
    if not (isinstance(radius_m, (int, float)) and math.isfinite(radius_m) and radius_m > 0):
        raise ChairpilotError(f"radius {radius_m!r} m: must be a positive number of metres")
    geo = geometry if geometry is not None else model.geometry
    lag = DEFAULT_LAG_S
    if model.plant is not None:
        den = model.plant.g11.den_array
        lag = float(den[-2] / den[-1]) if len(den) > 1 and den[-1] != 0 else DEFAULT_LAG_S
    overrides: dict[str, Any] = {"open_loop": True, "radius_m": float(radius_m),
                                 "geofence_lag_s": max(0.0, lag), **supervisor_overrides}
    sup = supervisor_config(model.limits, geo, model.ts, plant=model.plant, **overrides)
    if "stall_speed" not in supervisor_overrides:
        sup = dataclasses.replace(sup, stall_speed=max(sup.stall_speed, EXCITE_STALL_SPEED))
    if "stall_ratio" not in supervisor_overrides:
        sup = dataclasses.replace(sup, stall_ratio=min(sup.stall_ratio, EXCITE_STALL_RATIO))
    return ExciteConfig(ts=float(model.ts), geometry=geo, limits=model.limits, supervisor=sup)


# --------------------------------------------------------------------------- records

@keyword_only
class ExciteState(NamedTuple):
    """Explicit state of :func:`excite_step`.

    Attributes
    ----------
    phase, since : the runner's phase and when it began [s]
    odo : odometry (from (0, 0, 0): the log's pose is relative to where the chair stood)
    frame_t : time of the frame whose counters odometry holds [s] (None before the first)
    sup : the supervisor
    k_sig : samples of the signal played
    reason : why the experiment ended before the end of the signal ("" none)
    logging : rows are still written (False from the first period that is not uniform,
        measured and driven)
    origin : where odometry stood when the signal began (None before) [m]
    max_radius : the largest distance from ``origin`` so far [m]
    rest_since : since when the chair has been measured at rest, braked (the hold) [s]
    """

    phase: ExcitePhase
    since: float
    odo: OdometryState
    sup: SupervisorState
    frame_t: float | None = None
    k_sig: int = 0
    reason: str = ""
    logging: bool = True
    origin: tuple[float, float] | None = None
    max_radius: float = 0.0
    rest_since: float | None = None


@keyword_only
class ExciteRecord(NamedTuple):
    """One period: the log's row (``t .. theta``) and what happened.

    t [s]; u1, u2 the chair inputs written [input units]; v [m/s], w [rad/s] the measured mean
    speeds over the period ending at t (NaN when the frame was not good); x, y, theta the
    odometry pose [m, m, rad]; enable; the phase, supervisor state and mode; flags
    (``chairpilot.runtime.supervisor.FLAG_*``); frame status (0 ok, 1 missing, 2 bad); logged: the row
    belongs in the log.
    """

    t: float
    u1: float
    u2: float
    v: float
    w: float
    x: float
    y: float
    theta: float
    enable: bool
    phase: str
    state: str
    mode: str
    flags: int
    frame: int
    logged: bool


def excite_init(config: ExciteConfig) -> ExciteState:
    """The runner before configuration."""
    return ExciteState(phase=ExcitePhase.CONFIGURE, since=0.0, odo=odometry_init(),
                       sup=supervisor_init(config.supervisor))


# --------------------------------------------------------------------------- the step

def _measure(c: ExciteConfig, st: ExciteState, m: EncoderFrame, t: float
             ) -> tuple[int, OdometryState, float | None, float, float]:
    """Classify the frame (S2/S3) and integrate it when good: (frame, odometry, frame time,
    v [m/s], w [rad/s]); v, w are NaN unless the frame is good (as in the loop)."""
    elapsed = t - st.frame_t if st.frame_t is not None else c.ts
    if not elapsed > 0.0:
        elapsed = c.ts
    odo = st.odo
    frame = check_frame(c.supervisor, bool(m.valid), m.ticks_right, m.ticks_left,
                        odo.ticks_right, odo.ticks_left, elapsed)
    if frame == FRAME_OK:
        odo, v, w = odometry_step(c.geometry, odo, int(m.ticks_right), int(m.ticks_left),
                                  elapsed, method=c.odometry_method)
        return frame, odo, t, v, w
    if (frame == FRAME_BAD and odo.ticks_right is not None and check_frame(
            c.supervisor, True, m.ticks_right, m.ticks_left, None, None, 0.0) == FRAME_OK):
        odo = odometry_rebase(odo, int(m.ticks_right), int(m.ticks_left))  # S3: a jump
        return frame, odo, t, math.nan, math.nan
    return frame, odo, st.frame_t, math.nan, math.nan


def stop_cause(c: ExciteConfig, signal: Excitation, st: ExciteState, frame: int, *,
               late: float, requested: str | None) -> str:
    """Why the experiment must stop this period for its log ("" when it goes on; "end of
    signal" at the end): a request, a late cycle, a frame that is not good (the log would no
    longer be uniform and measured). Checked only while the signal plays; the supervisor's own
    stops (the geofence, the speeds, S2, S3, S10, S17) are its open-loop mode's."""
    if requested:
        return requested
    if late > 0.0:
        return f"a cycle started {1e3 * late:.1f} ms late: the log ends there"
    if frame != FRAME_OK:
        return ("encoder frame missing: the log ends there" if frame != FRAME_BAD
                else "implausible encoder frame: the log ends there")
    return "end of signal" if st.k_sig >= signal.n else ""


def _begin_stop(st: ExciteState, why: str, t: float) -> ExciteState:
    """EXCITE -> STOP: the supervisor is asked to stop (its S18 open-loop stop)."""
    return st._replace(phase=ExcitePhase.STOP, since=t,
                       reason="" if why == "end of signal" else why)


def _inputs(signal: Excitation, st: ExciteState, drive: Drive, mode: object
            ) -> tuple[tuple[float, float], ExciteState]:
    """The chair inputs for the gate: the signal while RUNNING, else zero (in a stop the gate
    writes the supervisor's stop inputs)."""
    if drive != Drive.CLOSED:
        return (0.0, 0.0), st
    if st.phase in (ExcitePhase.ARM, ExcitePhase.EXCITE) and mode == RUNNING:
        if st.origin is None:
            st = st._replace(origin=(st.odo.x, st.odo.y), phase=ExcitePhase.EXCITE)
        return signal.at(st.k_sig), st._replace(k_sig=st.k_sig + 1)
    return (0.0, 0.0), st


def _next_phase(c: ExciteConfig, st: ExciteState, state: str, mode: object, t: float,
                frame: int = FRAME_OK) -> ExciteState:
    """The sequencer: the phase for the next period (the hold as
    :func:`chairpilot.runtime.loop.run_loop`'s: braked until measured at rest for ``hold_s``,
    at most ``hold_timeout_s``; after a fault, only while the frames are good -- with the
    encoders gone there is nothing left to watch)."""
    p = st.phase
    nxt: ExcitePhase | None = None
    why = ""
    if p == ExcitePhase.CONFIGURE and state == INACTIVE:
        nxt = ExcitePhase.ACTIVATE
    elif p == ExcitePhase.ACTIVATE and state == ACTIVE:
        nxt = ExcitePhase.ARM
    elif p == ExcitePhase.ARM and t - st.since > c.arm_timeout_s:
        nxt, why = ExcitePhase.DEACTIVATE, "the re-arm did not complete"
    elif p in (ExcitePhase.EXCITE, ExcitePhase.STOP) and state == INACTIVE:
        nxt = ExcitePhase.DEACTIVATE
    elif p in (ExcitePhase.EXCITE, ExcitePhase.STOP) and (state == FAULT or mode == STOPPED):
        nxt = ExcitePhase.HOLD
    elif p == ExcitePhase.HOLD and (
            (st.rest_since is not None and t - st.rest_since >= c.hold_s - 1e-9)
            or t - st.since >= c.hold_timeout_s - 1e-9 or state == INACTIVE
            or (state == FAULT and frame != FRAME_OK)):
        nxt = ExcitePhase.DEACTIVATE
    elif p == ExcitePhase.STOP and t - st.since > c.stop_timeout_s:
        nxt, why = ExcitePhase.DEACTIVATE, "the stop did not complete in time"
    elif p == ExcitePhase.DEACTIVATE and state in (INACTIVE, FAULT):
        nxt = ExcitePhase.DONE
    if nxt is None:
        return st
    return st._replace(phase=nxt, since=t, reason=st.reason or why)


def excite_step(config: ExciteConfig, signal: Excitation, state: ExciteState,
                measurement: EncoderFrame, t: float, *, cycle_time: float | None = None,
                late: float = 0.0, stop_request: str | None = None
                ) -> tuple[Command, ExciteState, ExciteRecord]:
    """One period of the experiment (pure: everything it depends on is in its arguments).

    Parameters
    ----------
    config, signal, state
    measurement : the encoder frame (t, ticks_right, ticks_left, seq, valid)
    t : loop time [s]
    cycle_time : time since the previous period started [s] (default: one period)
    late : how much later than due this cycle started [s] (``chairpilot.runtime.clock.Tick.late``)
    stop_request : a reason to stop from outside (None: none)

    Returns
    -------
    (Command, ExciteState, ExciteRecord)
    """
    c, st = config, state
    t = float(t)
    frame, odo, frame_t, v, w = _measure(c, st, measurement, t)
    st = st._replace(odo=odo, frame_t=frame_t)
    if st.origin is not None:
        r = math.hypot(odo.x - st.origin[0], odo.y - st.origin[1])
        st = st._replace(max_radius=max(st.max_radius, r))
    if st.phase == ExcitePhase.EXCITE:
        why = stop_cause(c, signal, st, frame, late=late, requested=stop_request)
        if why:
            st = _begin_stop(st, why, t)
    elif stop_request and st.phase in (ExcitePhase.CONFIGURE, ExcitePhase.ACTIVATE,
                                       ExcitePhase.ARM):
        st = st._replace(phase=ExcitePhase.DEACTIVATE, since=t, reason=stop_request)
    d, sup = supervisor_step(c.supervisor, st.sup, SupervisorInputs(
        t=t, request=_REQUEST[st.phase], frame=frame, v_meas=v, w_meas=w, reference_ok=True,
        v_target=0.0, w_target=0.0, cycle_time=c.ts if cycle_time is None else cycle_time,
        neutral=True, x=odo.x, y=odo.y))
    if st.phase == ExcitePhase.EXCITE and d.mode != RUNNING:  # the supervisor stopped it
        st = _begin_stop(st, sup.reason or "the supervisor stopped the chair", t)
    u, st = _inputs(signal, st, d.drive, d.mode)
    u1, u2, enable, flags, sup = supervisor_gate(c.supervisor, sup, d, u)
    started = st.origin is not None
    row_ok = (enable and frame == FRAME_OK and late <= 0.0
              and st.phase in (ExcitePhase.EXCITE, ExcitePhase.STOP))
    logged = st.logging and started and row_ok
    resting = (not enable and frame == FRAME_OK and abs(v) < REST_V and abs(w) < REST_W)
    st = st._replace(sup=sup, logging=st.logging and (row_ok or not started),
                     rest_since=(st.rest_since if st.rest_since is not None else t) if resting
                     else None)
    rec = ExciteRecord(t=t, u1=u1, u2=u2, v=v, w=w, x=odo.x, y=odo.y, theta=odo.theta,
                       enable=enable, phase=st.phase.value, state=str(d.state),
                       mode=str(d.mode or ""), flags=flags, frame=frame, logged=logged)
    return Command(u1, u2, enable), _next_phase(c, st, d.state, d.mode, t, frame), rec


# --------------------------------------------------------------------------- run

@dataclass(frozen=True, kw_only=True)
class ExciteResult:
    """The outcome of :func:`run_excitation`.

    Attributes
    ----------
    completed : the whole signal was played and the chair stopped and was deactivated
    reason : why the experiment ended early ("" when completed)
    samples : rows in the log
    log_span_s : the logged time span [s]
    max_radius_m : largest distance from where the signal began (odometry) [m]
    final_state : the supervisor's state at the end (its value: "inactive", "fault", ...)
    steps : periods stepped
    io_errors : reads and writes that raised
    log : the log file (None when nothing was logged)
    """

    completed: bool
    reason: str
    samples: int
    log_span_s: float
    max_radius_m: float
    final_state: str
    steps: int
    io_errors: int
    log: str | None


def run_excitation(backend: Backend, signal: Excitation, config: ExciteConfig, *,
                   clock: RealClock | SimClock, log: str | Path | None = None,
                   on_record: Callable[[ExciteRecord], None] | None = None,
                   stop_request: Callable[[], str | None] | None = None) -> ExciteResult:
    """Play ``signal`` on ``backend`` and log the response.

    Parameters
    ----------
    backend : a Backend (``chairpilot.hw_io.base`` protocol); configured and activated here, always
        braked and deactivated on return
    signal : the excitation (its ``ts`` must be the configuration's)
    config : :class:`ExciteConfig`
    clock : :class:`chairpilot.runtime.clock.SimClock` (as fast as possible) or
        :class:`chairpilot.runtime.clock.RealClock` (the chair)
    log : the CSV log to write (:data:`LOG_FIELDS`; atomically, kept when the run ends early
        or is interrupted, dropped when nothing was logged)
    on_record : called with every :class:`ExciteRecord`
    stop_request : polled every period; a non-empty string stops the experiment with that
        reason (a signal handler sets it)

    Raises
    ------
    ExcitationError
        the signal's period differs from the configuration's.
    """
    if abs(signal.ts - config.ts) > 1e-12:
        raise ExcitationError(f"the signal's period {signal.ts:g} s differs from the chair's "
                              f"{config.ts:g} s")
    ts = config.ts
    limit = (signal.duration + config.arm_timeout_s + config.stop_timeout_s
             + config.hold_timeout_s + 10.0)
    sink = CsvLog(log, LOG_FIELDS) if log is not None else None
    state = excite_init(config)
    last: EncoderFrame = NO_FRAME
    steps = io_errors = 0
    span = [math.inf, -math.inf]
    t = 0.0
    try:
        backend.configure()
        backend.activate()
        tick = clock.start()
        while tick.t <= limit and state.phase != ExcitePhase.DONE:
            t = tick.t
            dt = tick.cycle if tick.k else ts
            m, failed = read_frame(backend, t, dt, last)
            cmd, state, rec = excite_step(config, signal, state, m, t,
                                          cycle_time=dt if tick.k else None, late=tick.late,
                                          stop_request=stop_request() if stop_request else None)
            write_failed = write_command(backend, t, dt, cmd)
            last, steps, io_errors = m, steps + 1, io_errors + failed + write_failed
            if rec.logged and sink is not None:
                sink.write(rec[:len(LOG_FIELDS)])
                span = [min(span[0], t), max(span[1], t)]
            if on_record is not None:
                on_record(rec)
            if state.phase == ExcitePhase.DONE:
                break
            tick = clock.wait_next()
    finally:
        brake(backend, t, ts)
        if sink is not None:
            if sink.rows:
                sink.close()
            else:
                sink.abort()
    return _result(state, signal, steps, io_errors, sink, span, log)


def _result(st: ExciteState, signal: Excitation, steps: int, io_errors: int,
            sink: CsvLog | None, span: Sequence[float], log: str | Path | None
            ) -> ExciteResult:
    rows = sink.rows if sink is not None else 0
    played = st.k_sig >= signal.n
    reason = st.reason or ("" if played else "the signal was not played to its end")
    return ExciteResult(completed=played and not st.reason and st.phase == ExcitePhase.DONE
                        and st.sup.state == INACTIVE,
                        reason=reason, samples=rows,
                        log_span_s=float(span[1] - span[0]) if rows else 0.0,
                        max_radius_m=float(st.max_radius), final_state=str(st.sup.state),
                        steps=steps, io_errors=io_errors,
                        log=str(log) if log is not None and rows else None)


# --------------------------------------------------------------------------- prediction

@dataclass(frozen=True, kw_only=True)
class MotionPrediction:
    """The nominal chair's response to a signal (exact ZOH sampling, at the sample times).

    Attributes
    ----------
    v_peak [m/s], w_peak [rad/s], rim_peak [m/s] : largest |v|, |w| and wheel rim speed
    a_peak [m/s^2], alpha_peak [rad/s^2] : largest |dv/dt|, |dw/dt| (one-period differences)
    radius_m : largest distance from the start of the integrated pose [m]
    """

    v_peak: float
    w_peak: float
    rim_peak: float
    a_peak: float
    alpha_peak: float
    radius_m: float


def predict_motion(plant: Plant, geometry: Geometry, u: np.ndarray, ts: float
                   ) -> MotionPrediction:
    """Simulate the plant's (v, w) for the inputs ``u`` (n, 2) held over each period ``ts``.

    Used to choose and check an amplitude before the chair moves; the chair itself may differ
    (that is why it is identified), so the runner still checks the measured motion.
    """
    d = c2d_zoh(mimo_tf_to_ss(plant.entries), ts)
    x = np.zeros(d.A.shape[0])
    y = np.empty((u.shape[0], 2))
    for k in range(u.shape[0]):
        y[k] = d.C @ x
        x = d.A @ x + d.B @ u[k]
    th = np.concatenate(([0.0], np.cumsum(y[:-1, 1]) * ts))
    pos = np.cumsum(np.column_stack((y[:, 0] * np.cos(th), y[:, 0] * np.sin(th))), axis=0) * ts
    acc = np.abs(np.diff(y, axis=0)) / ts if u.shape[0] > 1 else np.zeros((1, 2))
    rim = np.abs(y[:, 0]) + 0.5 * geometry.wheelbase * np.abs(y[:, 1])
    return MotionPrediction(v_peak=float(np.abs(y[:, 0]).max()),
                            w_peak=float(np.abs(y[:, 1]).max()), rim_peak=float(rim.max()),
                            a_peak=float(acc[:, 0].max()), alpha_peak=float(acc[:, 1].max()),
                            radius_m=float(np.hypot(pos[:, 0], pos[:, 1]).max()))


def amplitude_scale(pred: MotionPrediction, limits: Limits, radius_m: float, *,
                    margin: float = 0.8, accelerations: bool = True) -> tuple[float, str]:
    """The largest factor by which a signal may be scaled so that its predicted motion stays
    within ``margin`` times every limit (the speeds, the rim speed, the radius and, with
    ``accelerations``, a_max and alpha_max); and the limit that binds it.

    The response is linear in the amplitude, so the factor is the smallest ratio of a limit to
    its predicted peak; the radius is treated as linear too (a first-order estimate).
    """
    pairs = [(limits.v_max, pred.v_peak, "v_max"), (limits.w_max, pred.w_peak, "w_max"),
             (limits.wheel_speed_max, pred.rim_peak, "wheel_speed_max"),
             (radius_m, pred.radius_m, "the radius")]
    if accelerations:
        pairs += [(limits.a_max, pred.a_peak, "a_max"),
                  (limits.alpha_max, pred.alpha_peak, "alpha_max")]
    best, name = math.inf, ""
    for lim, peak, what in pairs:
        if peak > 0.0 and margin * lim / peak < best:
            best, name = margin * lim / peak, what
    return best, name


# --------------------------------------------------------------------------- the plan

@dataclass(frozen=True, kw_only=True)
class ExcitePlan:
    """The signals of a series of experiments, their amplitude and what the nominal chair
    would do with them.

    Attributes
    ----------
    signals : one :class:`chairpilot.runtime.excitation.Excitation` per experiment (seeds seed, seed+1,
        ...)
    amplitude : (a1, a2) [input units]
    prediction : the nominal chair's motion, the worst over the signals
    chosen_by : the limit that set a default amplitude ("" when it was given)
    warnings : one line per predicted acceleration beyond its limit
    """

    signals: tuple[Excitation, ...]
    amplitude: tuple[float, float]
    prediction: MotionPrediction
    chosen_by: str
    warnings: tuple[str, ...]


#: a default amplitude is at most this fraction of u_max
DEFAULT_AMPLITUDE_FRACTION = 1.0 / 3.0
#: ... and keeps the nominal chair's predicted motion within this fraction of every limit
DEFAULT_MARGIN = 0.8


def _worst(preds: Sequence[MotionPrediction]) -> MotionPrediction:
    return MotionPrediction(**{f.name: max(getattr(p, f.name) for p in preds)
                               for f in dataclasses.fields(MotionPrediction)})


def _signals(kind: str, amp: tuple[float, float], duration: float, ts: float, repeats: int,
             seed: int) -> tuple[Excitation, ...]:
    from .excitation import excitation_signal

    return tuple(excitation_signal(kind, duration=duration, ts=ts, amplitude=amp,
                                   seed=seed + r) for r in range(repeats))


def plan_excitation(model: ChairModel, *, kind: str, duration: float, repeats: int,
                    seed: int = 0, amplitude: float | None = None,
                    radius_m: float = RADIUS_M) -> ExcitePlan:
    """The signals for ``repeats`` experiments on the chair ``model`` describes.

    Without ``amplitude`` each input gets the largest amplitude up to
    :data:`DEFAULT_AMPLITUDE_FRACTION` of its ``u_max`` for which the nominal chair's
    predicted motion stays within :data:`DEFAULT_MARGIN` of the limits of the speed it mostly
    drives (u1: v_max, a_max and the radius; u2: w_max, alpha_max), and then of every limit
    together (the rim speed, the couplings). A given ``amplitude`` [input units] applies to both inputs; it
    must be within both ``u_max``, and the nominal chair's predicted speeds and distance must
    stay within the limits and the radius (predicted accelerations beyond a_max or alpha_max
    only give a warning: the chair's own response sets them).

    Raises
    ------
    ExcitationError
        an amplitude beyond u_max, or one that would take the nominal chair beyond its speed
        limits or the radius (the message gives the largest that would not).
    """
    if isinstance(repeats, bool) or not isinstance(repeats, int) or not 1 <= repeats <= 100:
        raise ExcitationError(f"--repeats {repeats!r}: must be a whole number in [1, 100]")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ExcitationError(f"--seed {seed!r}: must be a non-negative whole number")
    umax = model.limits.u_max
    if model.plant is None:
        raise ExcitationError(f"{model.source}: [plant] is needed to plan an excitation")
    if amplitude is None:
        amp, chosen = _default_amplitude(model, kind, duration, repeats, seed, radius_m)
    else:
        a = float(amplitude)
        for j, m in enumerate(umax):
            if not (math.isfinite(a) and 0.0 < a <= m):
                raise ExcitationError(f"--amplitude {amplitude!r}: must be in (0, {m:g}], the "
                                      f"range u_max of input {j + 1}")
        amp, chosen = (a, a), ""
    sigs = _signals(kind, amp, duration, model.ts, repeats, seed)
    pred = _worst([predict_motion(model.plant, model.geometry, s.u, model.ts) for s in sigs])
    k, why = amplitude_scale(pred, model.limits, radius_m, margin=1.0, accelerations=False)
    if k < 1.0:
        raise ExcitationError(f"--amplitude {amp[0]:g}: the nominal chair would exceed {why} "
                              f"with this signal; use at most {amp[0] * k:.3g}")
    return ExcitePlan(signals=sigs, amplitude=amp, prediction=pred, chosen_by=chosen,
                      warnings=_acceleration_warnings(pred, model.limits, amp))


def _channel_scales(pred: MotionPrediction, lim: Limits, radius_m: float
                    ) -> list[tuple[float, str]]:
    """Per input: the factor that brings the speed it mostly drives within DEFAULT_MARGIN of
    its limits (u1: v_max, a_max, the radius; u2: w_max, alpha_max), and the binding one."""
    out = []
    for pairs in (((lim.v_max, pred.v_peak, "v_max"), (lim.a_max, pred.a_peak, "a_max"),
                   (radius_m, pred.radius_m, "the radius")),
                  ((lim.w_max, pred.w_peak, "w_max"),
                   (lim.alpha_max, pred.alpha_peak, "alpha_max"))):
        out.append(min((DEFAULT_MARGIN * x / p if p > 0 else math.inf, n) for x, p, n in pairs))
    return out


def _default_amplitude(model: ChairModel, kind: str, duration: float, repeats: int, seed: int,
                       radius_m: float) -> tuple[tuple[float, float], str]:
    """Per input, up to DEFAULT_AMPLITUDE_FRACTION of u_max, as far as the limits of the speed
    it mostly drives allow (a few rounds: the couplings), then both together within every
    limit at DEFAULT_MARGIN (the rim speed)."""
    plant = model.plant
    assert plant is not None  # checked by the caller
    umax, lim = model.limits.u_max, model.limits
    amp = [DEFAULT_AMPLITUDE_FRACTION * umax[0], DEFAULT_AMPLITUDE_FRACTION * umax[1]]
    why = [f"{DEFAULT_AMPLITUDE_FRACTION:.2g} u_max"] * 2

    def worst(a: Sequence[float]) -> MotionPrediction:
        sigs = _signals(kind, (a[0], a[1]), duration, model.ts, repeats, seed)
        return _worst([predict_motion(plant, model.geometry, s.u, model.ts) for s in sigs])
    for _ in range(3):
        scales = _channel_scales(worst(amp), lim, radius_m)
        if all(k >= 1.0 - 1e-9 for k, _ in scales):
            break
        for j, (k, name) in enumerate(scales):
            if k < 1.0:
                amp[j] *= k
                why[j] = name
    k, name = amplitude_scale(worst(amp), lim, radius_m, margin=DEFAULT_MARGIN)
    if k < 1.0:
        return (amp[0] * k, amp[1] * k), f"{name}"
    return (amp[0], amp[1]), f"u1 by {why[0]}, u2 by {why[1]}"


def _acceleration_warnings(pred: MotionPrediction, limits: Limits,
                           amp: tuple[float, float]) -> tuple[str, ...]:
    out = []
    if pred.a_peak > limits.a_max:
        out.append(f"--amplitude {amp[0]:.3g}: the nominal chair's acceleration would reach "
                   f"{pred.a_peak:.2f} m/s^2, beyond a_max {limits.a_max:g} m/s^2")
    if pred.alpha_peak > limits.alpha_max:
        out.append(f"--amplitude {amp[0]:.3g}: the nominal chair's angular acceleration would "
                   f"reach {pred.alpha_peak:.2f} rad/s^2, beyond alpha_max "
                   f"{limits.alpha_max:g} rad/s^2")
    return tuple(out)
