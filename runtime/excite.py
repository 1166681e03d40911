"""The open-loop identification experiment on any backend (``chairpilot excite``).

:func:`run_excitation` plays one :class:`chairpilot.runtime.excitation.Excitation` on the chair's two
inputs, open loop, under the safety supervisor (:mod:`chairpilot.runtime.supervisor`), and streams the log
that :mod:`chairpilot.design.identification.identifier` fits the drive model to: CSV columns ``t,u1,u2,v,w`` [s, input
units, m/s, rad/s] and the odometry pose ``x,y,theta`` (extra columns, ignored by the fit).
``u(k)`` is the input written at ``t(k)`` and held until ``t(k+1)``; ``v(k)``, ``w(k)`` are what
the wheel encoders measure: the change of the wheel angles over the period ending at ``t(k)``,
through the odometry geometry, divided by the period -- the MEAN speed over [t(k-1), t(k)],
not the speed at t(k).

The experiment runs in the loop of ``chairpilot run``: :func:`chairpilot.runtime.loop.run_loop`
with an :class:`chairpilot.runtime.loop.OpenLoopConfig` whose command source is the signal
(:class:`ExciteSource`). The loop owns time, the backend I/O (always braked and deactivated at
the end), the sequencer (configure, activate, the neutral re-arm S6, the signal, its stop, the
S13 hold until measured at rest, the deactivation), S11 termination (SIGINT, SIGTERM, SIGHUP:
a controlled stop, the run returns normally) and, per period
(:func:`chairpilot.runtime.loop.open_loop_step`), the odometry, the supervisor in its open-loop
mode (:func:`excite_config`: every stop the S18 feed-forward stop through the drive model, the
S10/S17 wheel checks against the drive model's prediction, a measured speed beyond its limit,
the geofence ``radius_m``) and the gate. What is excite's own:

* the source's stop rule (:meth:`ExciteSource.stop_cause`): a frame that is missing or
  implausible, or a cycle that started late, leaves the log no longer uniform and measured, so
  the experiment stops there;
* the log (:class:`ExciteLog`, the loop's record sink): rows from the first period the signal
  plays, while the drive is enabled, the frame good and trusted and the cycle on time; the
  first period that is not ends the log there (a log holds only uniform, measured rows, also
  when the run ends early or is interrupted);
* :func:`plan_excitation`, which chooses the signals and their amplitude before anything
  moves: the nominal chair's predicted motion (:func:`predict_motion`) must stay within the
  limits (:func:`amplitude_scale`); and the result record (:class:`ExciteResult`).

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
from pathlib import Path
from typing import Any

import numpy as np

from .clock import RealClock, SimClock
from .errors import ChairpilotError
from .excitation import Excitation, ExcitationError
from .log import CsvLog
from .loop import (Backend, OpenLoopConfig, OpenLoopState, StepRecord, late_by, run_loop)
from .lti import c2d_zoh, mimo_tf_to_ss
from .model import ChairModel, Geometry, Limits, Plant
from .supervisor import (FLAG_BAD_FRAME, FRAME_BAD, FRAME_OK, RUNNING, SupervisorConfig,
                         supervisor_config)
from .termination import StopRequest

__all__ = [
    "LOG_FIELDS",
    "RADIUS_M",
    "EXCITE_STALL_SPEED",
    "EXCITE_STALL_RATIO",
    "ExciteConfig",
    "ExciteSource",
    "ExciteLog",
    "ExciteResult",
    "MotionPrediction",
    "excite_config",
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


@dataclass(frozen=True, kw_only=True)
class ExciteConfig:
    """What the experiment needs besides its signal (build with :func:`excite_config`).

    Attributes
    ----------
    ts : period [s]
    geometry : the odometry geometry (the nominal one: the log is what the encoders measure
        through it)
    limits : the chair's limits
    supervisor : the supervisor's parameters, in its open-loop mode (its ``radius_m`` and
        ``geofence_lag_s``: the geofence)
    arm_timeout_s : give up when the re-arm has not completed within this time [s]
    hold_s : after the stop, time the chair must be measured at rest (braked, |v| <
        :data:`chairpilot.runtime.loop.REST_V`, |w| < ``REST_W``) before the deactivation (S13) [s]
    hold_timeout_s : longest hold [s]; after it the loop deactivates (brakes on) anyway
    post_fault_s : after a stop the loop did not ask for (the supervisor's, or the log's own:
        :meth:`ExciteSource.stop_cause`) the chair is held braked at least this long, and
        then until measured at rest while the frames are good (the loop's POST) [s]
    odometry_method : "arc" or "euler"
    """

    ts: float
    geometry: Geometry
    limits: Limits
    supervisor: SupervisorConfig
    arm_timeout_s: float = 5.0
    hold_s: float = 1.0
    hold_timeout_s: float = 5.0
    post_fault_s: float = 3.0
    odometry_method: str = "arc"


def excite_config(model: ChairModel, *, radius_m: float = RADIUS_M,
                  geometry: Geometry | None = None, **supervisor_overrides: Any
                  ) -> ExciteConfig:
    """The experiment's configuration from the nominal model (``--model BASE``).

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


# --------------------------------------------------------------------------- the source, the log

@dataclass(frozen=True)
class ExciteSource:
    """The signal as the loop's open-loop command source
    (:class:`chairpilot.runtime.loop.CommandSource`): sample k is the chair inputs of the k-th
    period the supervisor runs."""

    signal: Excitation

    @property
    def n(self) -> int:
        """Samples in the signal."""
        return self.signal.n

    def at(self, k: int) -> tuple[float, float]:
        """The chair inputs (u1, u2) of sample ``k`` [input units]."""
        return self.signal.at(k)

    def stop_cause(self, k: int, frame: int, late: float) -> str:
        """Why the experiment must stop this period for its log ("" when it goes on): a late
        cycle, a frame that is not good -- the log would no longer be uniform and measured.
        (The end of the signal is the loop's; the supervisor's own stops -- the geofence, the
        speeds, S2, S3, S10, S17 -- are its open-loop mode's.)"""
        if late > 0.0:
            return f"a cycle started {1e3 * late:.1f} ms late: the log ends there"
        if frame != FRAME_OK:
            return ("encoder frame missing: the log ends there" if frame != FRAME_BAD
                    else "implausible encoder frame: the log ends there")
        return ""


class ExciteLog:
    """The loop's record sink that writes the experiment's log (:data:`LOG_FIELDS`).

    A row per period from the first one the supervisor runs the signal in, while the drive is
    enabled, the frame is good and trusted and the cycle started on time; the first period
    that is not ends the log (it holds only uniform, measured rows). Also keeps the largest
    distance from where the signal began [m] (``max_radius``) and the logged span.

    Parameters
    ----------
    path : the CSV log (written atomically; None: no file, only the distance)
    ts : the period [s]
    """

    def __init__(self, path: str | Path | None, ts: float):
        self.csv = CsvLog(path, LOG_FIELDS) if path is not None else None
        self.ts = float(ts)
        self.origin: tuple[float, float] | None = None
        self.logging = True
        self.max_radius = 0.0
        self.first = self.last = math.nan

    @property
    def rows(self) -> int:
        """Rows in the log."""
        return self.csv.rows if self.csv is not None else 0

    def write(self, rec: StepRecord) -> None:
        """One period's record."""
        if self.origin is None:
            if rec.mode != RUNNING:
                return
            self.origin = (rec.x, rec.y)
        else:
            self.max_radius = max(self.max_radius, math.hypot(rec.x - self.origin[0],
                                                              rec.y - self.origin[1]))
        if not self.logging:
            return
        if not (rec.enable and rec.frame == FRAME_OK and not rec.flags & FLAG_BAD_FRAME
                and not late_by(rec.cycle_time, self.ts)):
            self.logging = False
            return
        if self.csv is not None:
            self.csv.write((rec.t, rec.u1, rec.u2, rec.v, rec.w, rec.x, rec.y, rec.theta))
            if self.csv.rows == 1:
                self.first = rec.t
            self.last = rec.t

    def close(self, *, failed: bool = False) -> None:
        """Keep the log when it holds rows (after a failure too, never raising then), else
        drop it."""
        if self.csv is None:
            return
        if failed:
            self.csv.finish()
        elif self.csv.rows:
            self.csv.close()
        else:
            self.csv.abort()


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
                   on_record: Callable[[StepRecord], None] | None = None,
                   stop: StopRequest | None = None) -> ExciteResult:
    """Play ``signal`` on ``backend`` and log the response (in
    :func:`chairpilot.runtime.loop.run_loop`).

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
    on_record : called with every period's :class:`chairpilot.runtime.loop.StepRecord`
        (``ref_time``: the signal's time played [s])
    stop : the stop request read once per period (S11: a controlled stop, the log so far is
        kept); default: that of the active
        :func:`chairpilot.runtime.termination.handle_termination` block, if any

    Raises
    ------
    ExcitationError
        the signal's period differs from the configuration's.
    """
    if abs(signal.ts - config.ts) > 1e-12:
        raise ExcitationError(f"the signal's period {signal.ts:g} s differs from the chair's "
                              f"{config.ts:g} s")
    cfg = OpenLoopConfig(source=ExciteSource(signal), geometry=config.geometry,
                         limits=config.limits, supervisor=config.supervisor, ts=config.ts,
                         odometry_method=config.odometry_method,
                         arm_timeout_s=config.arm_timeout_s, hold_s=config.hold_s,
                         hold_timeout_s=config.hold_timeout_s,
                         post_fault_s=config.post_fault_s)
    sink = ExciteLog(log, config.ts)
    try:
        res = run_loop(backend, cfg, clock=clock, log=sink, on_record=on_record,
                       keep_records=False, stop=stop)
    except BaseException:
        sink.close(failed=True)
        raise
    sink.close()
    state = res.state
    assert isinstance(state, OpenLoopState)
    ev = res.events
    played = state.played >= signal.n
    completed = (played and not state.reason and ev.final_state == "inactive"
                 and ev.phase == "done")
    reason = state.reason
    if not completed and not reason:
        reason = (f"interrupted ({ev.terminated})" if ev.terminated and not played
                  else "the signal was not played to its end" if not played
                  else ev.reasons[-1] if ev.reasons else "the chair was not deactivated")
    return ExciteResult(completed=completed, reason=reason, samples=sink.rows,
                        log_span_s=float(sink.last - sink.first) if sink.rows else 0.0,
                        max_radius_m=float(sink.max_radius), final_state=ev.final_state,
                        steps=res.steps, io_errors=res.timing.io_errors,
                        log=str(log) if log is not None and sink.rows else None)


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
