"""The safety supervisor: lifecycle state machine, stops, stale/implausible data, deadlines.

A pure state machine (SAFETY.md S1-S6; S7 is reported). Two pure functions run every period,
around the drive loops:

* :func:`supervisor_step` (before the drive loops) takes the frame status, the measured and the
  target velocities, the cycle time and an optional request, and decides the lifecycle state,
  the mode, the **limited** targets for the drive loops (S4 limits act here, see
  :mod:`runtime.limits`), whether the drive loops run closed-loop, open-loop (stop ramp on the
  chair inputs) or not at all, and whether their states are reset.
* :func:`supervisor_gate` (after the drive loops) checks the chair inputs the controller
  produced (S3) and returns the command to write: zero and ``enable=False`` unless moving in
  ACTIVE.

Lifecycle (S1): ``UNCONFIGURED -configure-> INACTIVE -activate-> ACTIVE``; ACTIVE
``-deactivate->`` INACTIVE (after a controlled stop if moving); ACTIVE ``-latched fault->`` FAULT
``-reset->`` INACTIVE. Motion only in ACTIVE, whose modes are:

* ``arming``: zero output, brakes on; an explicit ``"arm"`` request held with neutral input (valid
  frames, chair at rest, ``neutral`` flag) for ``rearm_s`` (0.5 s) enters ``running`` (S6).
* ``running``: tracking; the first command is zero (S1).
* ``stopping``: a controlled stop (below). It ends in ``stopped``.
* ``stopped``: zero output, brakes on; leaving it needs a new re-arm (S6: no restart into
  motion after any stop or fault).

Entering ACTIVE, entering ``running``, completing a stop and leaving ACTIVE reset the drive
loops' integrators, NN increments and filter states (``reset_drive``; the loop calls
:func:`runtime.drive.drive_reset`). A closed-loop stop keeps them (the stop is bumpless).

Controlled stop. The targets (v0, w0) at the start of the stop (the commanded ones, so the target
stays continuous within the S4 deceleration limit; or the measured ones when they are smaller,
of the same sign, by more than one period of deceleration ``a_dec T`` -- a chair that really lags
its target is never asked to speed up, while the encoder's quantisation noise does not turn
into a step of the target) are
scaled by a factor s that falls from 1 to 0: at the rate giving |dv/dt| = a_dec (or
|dw/dt| = alpha_dec, whichever takes longer; curvature is kept), never increasing, and in the last
part with a rate that falls linearly to zero (constant jerk within jerk_max: a jerk-limited
arrival at standstill). The deceleration *onset* is immediate: a stop must never first speed up
(ramping a positive acceleration down at the jerk limit would) and must meet S2's time budget.
With valid measurements and a healthy controller the stop is **closed-loop** (the drive loops
track the ramp); when the measurements are stale or implausible or the controller output is bad,
it is **open-loop**: the chair inputs are the last good ones scaled by s.

Faults and their reactions:

* S2 stale: no valid frame for more than ``stale_stop_periods`` T -> open-loop stop; for
  ``stale_latch_periods`` T -> FAULT (latched, drive inhibited) until ``"reset"``.
* S3 bad values (NaN, +-Inf, encoder increments beyond the physical maximum, implausible
  references, non-finite targets or chair inputs): the last good value is held for this period
  (flag ``HOLD``), and the controlled stop starts the next period.
  An implausible encoder frame in ACTIVE also makes the encoders **untrusted** until
  ``"reset"`` (or the next activation): later frames, even plausible-looking ones, are not
  used (flag ``BAD_FRAME``), so the stop runs open-loop and, with no trusted data, the S2
  latch engages at ``stale_latch_periods`` T after the last trusted frame (drive inhibited,
  brakes on). A counter that jumped once may be offset or may jump again; and an allowance
  that grows with the time since the last good frame would otherwise let a persistent jump
  pass as "plausible" after a few periods (the loop re-references the odometry at a jump, so
  the pose is not corrupted either).
* S5 overrun: a cycle longer than ``overrun_factor`` T is counted; more than ``overrun_max`` in
  ``overrun_window_s`` -> fallback mode (speed limits x ``fallback_scale``, learning frozen) until
  the next activation. The supervisor advances every ramp by one period per cycle, never by the
  elapsed time, so a late cycle never produces a jump ("no burst").

Example
-------
>>> from runtime.model import load_model
>>> m = load_model()
>>> cfg = supervisor_config(m.limits, m.geometry, m.ts)
>>> st = supervisor_init(cfg)
>>> d, st = supervisor_step(cfg, st, SupervisorInputs(t=0.0, request="configure"))
>>> d.state
'inactive'
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from .limits import (LimiterState, MotionLimits, limit_chair_inputs, limit_velocity, limiter_init,
                     limiter_track, motion_limits)
from .model import Geometry, Limits

__all__ = [
    "UNCONFIGURED", "INACTIVE", "ACTIVE", "FAULT", "STATES",
    "ARMING", "RUNNING", "STOPPING", "STOPPED", "MODES",
    "REQUESTS",
    "FRAME_OK", "FRAME_MISSING", "FRAME_BAD",
    "FLAG_STALE", "FLAG_BAD_FRAME", "FLAG_BAD_REFERENCE", "FLAG_BAD_TARGET", "FLAG_BAD_OUTPUT",
    "FLAG_HOLD", "FLAG_OVERRUN", "FLAG_FALLBACK", "FLAG_LATCHED", "FLAG_DRIVE_FALLBACK",
    "FLAG_FIRST_ZERO", "FLAG_OPEN_LOOP", "flag_names",
    "SupervisorConfig", "SupervisorState", "SupervisorInputs", "Decision",
    "supervisor_config", "supervisor_init", "supervisor_step", "supervisor_gate", "check_frame",
    "supervisor_inputs",
    "reference_plausible",
]

UNCONFIGURED, INACTIVE, ACTIVE, FAULT = "unconfigured", "inactive", "active", "fault"
STATES = (UNCONFIGURED, INACTIVE, ACTIVE, FAULT)
ARMING, RUNNING, STOPPING, STOPPED = "arming", "running", "stopping", "stopped"
MODES = (ARMING, RUNNING, STOPPING, STOPPED)
REQUESTS = (None, "configure", "activate", "arm", "stop", "deactivate", "reset")

FRAME_OK, FRAME_MISSING, FRAME_BAD = 0, 1, 2

FLAG_STALE = 1 << 0  # no valid frame for more than stale_stop_periods T
FLAG_BAD_FRAME = 1 << 1  # S3: encoder frame non-finite or implausible
FLAG_BAD_REFERENCE = 1 << 2  # S3: reference non-finite or implausible
FLAG_BAD_TARGET = 1 << 3  # S3: tracker output non-finite or implausible
FLAG_BAD_OUTPUT = 1 << 4  # S3: chair inputs from the controller non-finite or implausible
FLAG_HOLD = 1 << 5  # the last good value was held this period
FLAG_OVERRUN = 1 << 6  # this cycle was an overrun
FLAG_FALLBACK = 1 << 7  # S5 reduced-speed fallback active
FLAG_LATCHED = 1 << 8  # a latched fault (FAULT state)
FLAG_DRIVE_FALLBACK = 1 << 9  # S7: the drive switched to its PID fallback (reported)
FLAG_FIRST_ZERO = 1 << 10  # first command of a run, forced to zero
FLAG_OPEN_LOOP = 1 << 11  # open-loop stop ramp on the chair inputs
_FLAG_NAMES = ("stale", "bad_frame", "bad_reference", "bad_target", "bad_output", "hold",
               "overrun", "fallback", "latched", "drive_fallback", "first_zero", "open_loop")


def flag_names(flags: int) -> tuple[str, ...]:
    """The names of the bits set in ``flags``."""
    return tuple(n for i, n in enumerate(_FLAG_NAMES) if flags >> i & 1)


@dataclass(frozen=True)
class SupervisorConfig:
    """Parameters of the supervisor (build with :func:`supervisor_config`).

    Attributes
    ----------
    ts : period T [s]
    limits : MotionLimits (S4)
    a_dec [m/s^2], alpha_dec [rad/s^2] : deceleration of a controlled stop
    stale_stop_periods, stale_latch_periods : S2 thresholds [periods]
    overrun_factor, overrun_max, overrun_window_s : S5
    fallback_scale : speed-limit factor in the S5 fallback
    rearm_s : neutral-input time needed to re-arm [s] (S6)
    neutral_v [m/s], neutral_w [rad/s] : "at rest" thresholds for arming and the end of a stop
    stop_settle_s : after the closed-loop ramp ends, how long to wait for the measured speed to
        settle below the neutral thresholds before declaring the stop complete anyway [s]
    max_ticks_per_s : (right, left) largest plausible encoder rate [ticks/s] (S3)
    counter_bits : encoder counter width
    ref_v_max [m/s], ref_w_max [rad/s], ref_pos_max [m] : plausibility bounds of a reference
    output_factor : chair inputs beyond output_factor * u_max are implausible (the drive
        saturates at u_max); between u_max and that they are clamped
    target_factor : tracker targets beyond target_factor * (v_max, w_max) are implausible (a
        tracking error of many metres); below that the S4 limiter saturates them
    """

    ts: float
    limits: MotionLimits
    a_dec: float
    alpha_dec: float
    stale_stop_periods: float = 3.0
    stale_latch_periods: float = 25.0
    overrun_factor: float = 1.5
    overrun_max: int = 5
    overrun_window_s: float = 1.0
    fallback_scale: float = 0.5
    rearm_s: float = 0.5
    neutral_v: float = 0.02
    neutral_w: float = 0.05
    stop_settle_s: float = 3.0
    max_ticks_per_s: tuple[float, float] = (1e9, 1e9)
    counter_bits: int = 32
    ref_v_max: float = math.inf
    ref_w_max: float = math.inf
    ref_pos_max: float = 1e4
    output_factor: float = 1.5
    target_factor: float = 10.0


def supervisor_config(limits: Limits, geometry: Geometry, ts: float, *,
                      plausibility_margin: float = 2.0, **overrides) -> SupervisorConfig:
    """The supervisor's parameters from the model's limits and geometry.

    The largest plausible encoder rate is ``plausibility_margin`` times the rate of a wheel whose
    rim runs at ``wheel_speed_max``: ``wheel_speed_max / (pi D) * ticks_per_rev`` [ticks/s], plus
    two ticks of quantisation per frame (added in :func:`check_frame`). References are
    implausible beyond ``plausibility_margin`` times v_max / w_max. ``overrides`` set any other
    field of :class:`SupervisorConfig`.
    """
    lim = motion_limits(limits, geometry)
    tpr = geometry.ticks_per_rev
    ticks = tuple(plausibility_margin * lim.wheel_speed_max / (math.pi * d) * tpr
                  for d in (geometry.d_right, geometry.d_left))
    base = dict(ts=float(ts), limits=lim, a_dec=lim.a_max, alpha_dec=lim.alpha_max,
                max_ticks_per_s=ticks, counter_bits=geometry.counter_bits,
                ref_v_max=plausibility_margin * lim.v_max,
                ref_w_max=plausibility_margin * lim.w_max)
    base.update(overrides)
    return SupervisorConfig(**base)


@dataclass(frozen=True)
class SupervisorInputs:
    """What the supervisor sees in one period.

    Attributes
    ----------
    t : loop time [s]
    request : one of :data:`REQUESTS` (None: keep going)
    frame : FRAME_OK, FRAME_MISSING (no fresh frame) or FRAME_BAD (see :func:`check_frame`)
    v_meas [m/s], w_meas [rad/s] : measured velocities (used only when ``frame == FRAME_OK``)
    reference_ok : the reference passed :func:`reference_plausible`
    v_target [m/s], w_target [rad/s] : the tracker's targets (may be non-finite: S3)
    cycle_time : time since the previous cycle started [s] (None: not measured)
    neutral : the user's input is neutral (no joystick deflection / no motion request)
    drive_fallback : the drive reports its S7 fallback (reported, not acted upon)
    """

    t: float
    request: str | None = None
    frame: int = FRAME_OK
    v_meas: float = 0.0
    w_meas: float = 0.0
    reference_ok: bool = True
    v_target: float = 0.0
    w_target: float = 0.0
    cycle_time: float | None = None
    neutral: bool = True
    drive_fallback: bool = False


@dataclass(frozen=True)
class Decision:
    """What the loop does this period.

    ``drive`` is "off" (no drive step, zero output), "closed" (drive loops track
    ``(v_target, w_target)``) or "open" (the gate writes the scaled stop inputs).
    """

    t: float
    state: str
    mode: str | None
    drive: str
    v_target: float
    w_target: float
    v_meas: float
    w_meas: float
    reset_drive: bool
    learn: bool
    flags: int
    reason: str


@dataclass(frozen=True)
class SupervisorState:
    """Explicit state of the supervisor (see :func:`supervisor_init`)."""

    state: str = UNCONFIGURED
    mode: str | None = None
    limiter: LimiterState = LimiterState()
    last_valid_t: float | None = None
    v_good: float = 0.0
    w_good: float = 0.0
    vt_good: float = 0.0
    wt_good: float = 0.0
    u_good: tuple[float, float] = (0.0, 0.0)
    pending_stop: str = ""  # reason of a stop scheduled by a hold ("" none)
    pending_open: bool = False
    stop_open: bool = False
    stop_s: float = 0.0
    stop_tau: float = 1.0
    stop_sr: float = 1.0
    stop_v0: float = 0.0
    stop_w0: float = 0.0
    stop_u0: tuple[float, float] = (0.0, 0.0)
    stop_s0: float = 1.0
    ramp_end_t: float | None = None
    deactivate_pending: bool = False
    first_zero: bool = False
    arm_since: float | None = None
    overrun_times: tuple[float, ...] = ()
    overruns: int = 0
    fallback: bool = False
    reason: str = ""
    fault_t: float | None = None  # first detection of a fault or bad value (this activation)
    stopped_t: float | None = None  # when the last stop completed
    encoder_untrusted: bool = False  # S3: an implausible frame was seen (until reset/activate)


_STATE_FIELDS = frozenset(f.name for f in fields(SupervisorState))
_DECISION_FIELDS = tuple(f.name for f in fields(Decision))
_INPUT_FIELDS = tuple(f.name for f in fields(SupervisorInputs))


def _evolve(st: SupervisorState, changes: dict) -> SupervisorState:
    """``dataclasses.replace(st, **changes)`` without its per-field ``__init__`` (the hot path
    runs this every period on a 33-field state): a new object, the old one is untouched."""
    if not _STATE_FIELDS.issuperset(changes):
        unknown = sorted(changes.keys() - _STATE_FIELDS)
        raise TypeError(f"SupervisorState has no field(s) {unknown}")
    new = object.__new__(SupervisorState)
    d = new.__dict__
    d.update(st.__dict__)
    d.update(changes)
    return new


def _decision(*values) -> Decision:
    """``Decision(*values)`` (all fields, in order) without the frozen per-field ``__init__``."""
    new = object.__new__(Decision)
    new.__dict__.update(zip(_DECISION_FIELDS, values))
    return new


def supervisor_inputs(t: float, request: str | None, frame: int, v_meas: float, w_meas: float,
                      reference_ok: bool, v_target: float, w_target: float,
                      cycle_time: float | None, neutral: bool = True,
                      drive_fallback: bool = False) -> SupervisorInputs:
    """``SupervisorInputs(...)`` with every field given, built without the frozen per-field
    ``__init__`` (the loop builds one every period)."""
    new = object.__new__(SupervisorInputs)
    new.__dict__.update(zip(_INPUT_FIELDS, (t, request, frame, v_meas, w_meas, reference_ok,
                                            v_target, w_target, cycle_time, neutral,
                                            drive_fallback)))
    return new


def supervisor_init(config: SupervisorConfig) -> SupervisorState:
    """The supervisor before configuration (UNCONFIGURED, no motion)."""
    return SupervisorState()


# --------------------------------------------------------------------------- boundary checks

def check_frame(config: SupervisorConfig, valid: bool, ticks_right, ticks_left,
                prev_right: int | None, prev_left: int | None, elapsed: float) -> int:
    """Classify one encoder frame (S2, S3).

    Parameters
    ----------
    valid : the backend's ``Measurement.valid``
    ticks_right, ticks_left : raw counters of this frame
    prev_right, prev_left : counters the odometry holds: the last good frame, or the last
        implausible one it was re-referenced to (None before the first)
    elapsed : time since that frame [s]

    Returns
    -------
    FRAME_MISSING when not valid; FRAME_BAD for non-integral, non-finite or out-of-range
    counters, or an increment beyond ``max_ticks_per_s * elapsed + 2`` ticks; else FRAME_OK.
    """
    if not valid:
        return FRAME_MISSING
    span = 1 << config.counter_bits
    if type(ticks_right) is int and type(ticks_left) is int:  # the usual frame: exact ints
        if abs(ticks_right) >= span or abs(ticks_left) >= span:
            return FRAME_BAD
        vals = (ticks_right, ticks_left)
    else:
        vals = []
        for x in (ticks_right, ticks_left):
            if isinstance(x, bool):
                return FRAME_BAD
            try:
                f = float(x)
            except (TypeError, ValueError, OverflowError):
                return FRAME_BAD
            if not math.isfinite(f) or f != math.floor(f) or abs(f) >= span:
                return FRAME_BAD
            vals.append(int(f))
    if prev_right is None or prev_left is None:
        return FRAME_OK
    half = span >> 1
    rate_r, rate_l = config.max_ticks_per_s
    dt = elapsed if elapsed > 0.0 else 0.0
    d = (vals[0] - prev_right) % span
    if abs(d - span if d >= half else d) > rate_r * dt + 2.0:
        return FRAME_BAD
    d = (vals[1] - prev_left) % span
    if abs(d - span if d >= half else d) > rate_l * dt + 2.0:
        return FRAME_BAD
    return FRAME_OK


def reference_plausible(config: SupervisorConfig, ref) -> bool:
    """True when the reference (x_r, y_r, theta_r, v_r, w_r) is finite and within bounds."""
    try:
        x, y, th, v, w = map(float, ref[:5])
    except (TypeError, ValueError, IndexError):
        return False
    # one test for all five: a NaN or an infinity makes the sum non-finite (a finite sum that
    # overflows would need values far beyond the bounds below)
    if not math.isfinite(x + y + th + v + w):
        return False
    return (abs(x) <= config.ref_pos_max and abs(y) <= config.ref_pos_max
            and abs(th) <= 1e6 and abs(v) <= config.ref_v_max and abs(w) <= config.ref_w_max)


# --------------------------------------------------------------------------- stop ramp

def _stop_fields(config: SupervisorConfig, v0: float, w0: float, u0, *, open_loop: bool) -> dict:
    lim = config.limits
    tau = max(abs(v0) / config.a_dec, abs(w0) / config.alpha_dec, config.ts)
    sr = max(abs(v0) / (2.0 * tau * tau * lim.jerk_max),
             abs(w0) / (2.0 * tau * tau * lim.angular_jerk_max))
    return dict(mode=STOPPING, stop_open=open_loop, stop_s=1.0, stop_tau=tau,
                stop_sr=min(1.0, max(sr, 1e-9)), stop_v0=v0, stop_w0=w0,
                stop_u0=(float(u0[0]), float(u0[1])), stop_s0=1.0, ramp_end_t=None,
                pending_stop="", pending_open=False)


def _ramp(s: float, tau: float, sr: float, dt: float) -> float:
    """One period of the stop factor: rate 1/tau, falling as sqrt(s/sr) below sr (constant
    jerk); never increasing, exactly 0 at the end."""
    rate = 1.0 / tau if s >= sr else math.sqrt(s / sr) / tau
    s = s - dt * rate
    return s if s > 1e-12 else 0.0


def _start_v(cmd: float, meas: float, valid: bool, band: float) -> float:
    """Stop from the commanded value, or from the measured one if it is smaller with the same
    sign by more than ``band`` (one period of deceleration: noise is not a lag)."""
    if valid and cmd * meas > 0.0 and abs(meas) < abs(cmd) - band:
        return meas
    return cmd


# --------------------------------------------------------------------------- the step

def _lifecycle(config: SupervisorConfig, st: SupervisorState, t: float, req: str | None,
               frame_ok: bool, ch: dict) -> None:
    """Apply an explicit request (mutates the change set ``ch``)."""
    state = ch.get("state", st.state)
    if req == "configure" and state == UNCONFIGURED:
        ch["state"] = INACTIVE
    elif req == "activate" and state == INACTIVE:
        ch.update(state=ACTIVE, mode=ARMING, limiter=limiter_init(), arm_since=None,
                  first_zero=False, fallback=False, overrun_times=(), deactivate_pending=False,
                  pending_stop="", reason="", fault_t=None, stopped_t=None,
                  u_good=(0.0, 0.0), encoder_untrusted=False, reset=True)
        if st.last_valid_t is None:
            ch["last_valid_t"] = t  # staleness counts from activation at the latest
    elif req == "reset" and state == FAULT and frame_ok:
        ch.update(state=INACTIVE, mode=None, encoder_untrusted=False, reset=True)
    elif req == "deactivate" and state == ACTIVE:
        ch["deactivate_pending"] = True


def supervisor_step(config: SupervisorConfig, state: SupervisorState, inputs: SupervisorInputs
                    ) -> tuple[Decision, SupervisorState]:
    """One period of the supervisor, before the drive loops (see the module docstring).

    Returns
    -------
    (Decision, SupervisorState)
    """
    c, st, x = config, state, inputs
    ts, t = c.ts, float(x.t)
    ch: dict = {}
    flags = 0
    frame_ok = x.frame == FRAME_OK
    reason = st.reason

    # ---- measurements (S2 stale, S3 bad frame): always tracked, whatever the state
    last_valid = st.last_valid_t
    v_m, w_m = st.v_good, st.w_good
    # S3: after an implausible frame the encoders are not trusted until a reset (from FAULT) or
    # a new activation (from INACTIVE); the frame that comes with that request is judged alone
    fresh_start = ((x.request == "reset" and st.state == FAULT)
                   or (x.request == "activate" and st.state == INACTIVE))
    if frame_ok and st.encoder_untrusted and not fresh_start:
        frame_ok = False
        flags |= FLAG_BAD_FRAME
    if frame_ok:
        vm, wm = float(x.v_meas), float(x.w_meas)
        if math.isfinite(vm) and math.isfinite(wm):
            v_m, w_m, last_valid = vm, wm, t
            ch.update(v_good=vm, w_good=wm, last_valid_t=t)
        else:
            frame_ok = False
            flags |= FLAG_BAD_FRAME
    elif x.frame == FRAME_BAD:
        flags |= FLAG_BAD_FRAME
    if flags & FLAG_BAD_FRAME and st.state == ACTIVE and not st.encoder_untrusted:
        ch["encoder_untrusted"] = True
    age = 0.0 if last_valid is None else t - last_valid
    stale = age > c.stale_stop_periods * ts * (1.0 + 1e-6)
    latch = age >= c.stale_latch_periods * ts * (1.0 - 1e-6)
    if stale:
        flags |= FLAG_STALE

    _lifecycle(c, st, t, x.request, frame_ok, ch)
    reset = ch.pop("reset", False)
    cur = ch.get("state", st.state)
    mode = ch.get("mode", st.mode)
    lim_state = ch.get("limiter", st.limiter)

    # ---- S5 deadline monitor
    fallback = ch.get("fallback", st.fallback)
    if x.cycle_time is not None and x.cycle_time > c.overrun_factor * ts:
        flags |= FLAG_OVERRUN
        times = tuple(q for q in ch.get("overrun_times", st.overrun_times)
                      if q > t - c.overrun_window_s) + (t,)
        times = times[-(c.overrun_max + 1):]
        ch.update(overrun_times=times, overruns=st.overruns + 1)
        if cur == ACTIVE and len(times) > c.overrun_max:
            fallback = True
            ch["fallback"] = True
    if fallback:
        flags |= FLAG_FALLBACK
    if x.drive_fallback:
        flags |= FLAG_DRIVE_FALLBACK

    fault_t = ch.get("fault_t", st.fault_t)

    def note_fault(why: str) -> None:
        nonlocal fault_t, reason
        if fault_t is None:
            fault_t = t
            ch["fault_t"] = t
        if not reason:
            reason = why
            ch["reason"] = why

    # ---- S2 latch
    if cur == ACTIVE and latch:
        note_fault("no encoder data")
        ch.update(state=FAULT, mode=None, limiter=limiter_init(), arm_since=None)
        cur, mode, reset = FAULT, None, True
    if cur == FAULT:
        flags |= FLAG_LATCHED

    # ---- boundary checks on the reference and the targets (S3)
    vt, wt = x.v_target, x.w_target
    bad_input = ""
    if not x.reference_ok:
        flags |= FLAG_BAD_REFERENCE
        bad_input = "implausible reference"
    try:
        vt, wt = float(vt), float(wt)
        targets_ok = (math.isfinite(vt) and math.isfinite(wt)
                      and abs(vt) <= c.target_factor * c.limits.v_max
                      and abs(wt) <= c.target_factor * c.limits.w_max)
    except (TypeError, ValueError):
        targets_ok = False
    if not targets_ok:
        flags |= FLAG_BAD_TARGET
        bad_input = bad_input or "non-finite or implausible target"
    if not x.reference_ok or not targets_ok:
        vt, wt = st.vt_good, st.wt_good
    else:
        ch.update(vt_good=vt, wt_good=wt)

    drive, learn = "off", False
    v_out = w_out = 0.0
    open_loop_flag = False
    if cur != ACTIVE:
        ch["limiter"] = limiter_init()
        mode = None
    else:
        # ---- ACTIVE: modes
        if mode in (ARMING, STOPPED):
            neutral = (x.request == "arm" and frame_ok and x.neutral and abs(v_m) < c.neutral_v
                       and abs(w_m) < c.neutral_w and not stale)
            if ch.get("deactivate_pending", st.deactivate_pending):
                ch.update(state=INACTIVE, mode=None, deactivate_pending=False, arm_since=None)
                cur, mode, reset = INACTIVE, None, True
            elif neutral:
                since = st.arm_since if st.arm_since is not None else t
                if t - since >= c.rearm_s - 1e-9 * ts:
                    ch.update(mode=RUNNING, arm_since=None, first_zero=True,
                              limiter=limiter_init(), pending_stop="", reason="",
                              fault_t=None)
                    mode, reset, reason = RUNNING, True, ""
                else:
                    ch["arm_since"] = since
            else:
                ch["arm_since"] = None
        if mode == RUNNING:
            why, open_loop = "", False
            if stale:
                why, open_loop = "stale encoder data", True
            elif st.pending_stop:
                why, open_loop = st.pending_stop, st.pending_open
            elif x.request == "stop" or ch.get("deactivate_pending", st.deactivate_pending):
                why = "stop requested"
            if why:
                if why != "stop requested":
                    note_fault(why)
                ch["reason"] = reason = reason or why
                v0 = _start_v(lim_state.v, v_m, frame_ok, c.a_dec * ts)
                w0 = _start_v(lim_state.w, w_m, frame_ok, c.alpha_dec * ts)
                ch.update(_stop_fields(c, v0, w0, st.u_good, open_loop=open_loop))
                mode = STOPPING  # the drive loops keep their state: a bumpless stop
            elif x.frame == FRAME_BAD or (flags & FLAG_BAD_FRAME):
                # S3: hold the last good measurement this period, stop from the next
                note_fault("implausible encoder frame")
                flags |= FLAG_HOLD
                ch.update(pending_stop="implausible encoder frame", pending_open=True)
            elif bad_input:
                note_fault(bad_input)
                flags |= FLAG_HOLD
                ch.update(pending_stop=bad_input, pending_open=False)
        if mode == RUNNING:
            if st.first_zero or ch.get("first_zero"):
                flags |= FLAG_FIRST_ZERO
                ch["limiter"] = lim_state = limiter_init()
                v_out = w_out = 0.0
            else:
                scale = c.fallback_scale if fallback else 1.0
                v_out, w_out, lim_state = limit_velocity(c.limits, lim_state, vt, wt, ts,
                                                         scale=scale)
                ch["limiter"] = lim_state
            drive, learn = "closed", not fallback
        elif mode == STOPPING:
            s_open = ch.get("stop_open", st.stop_open)
            if not s_open and (stale or flags & FLAG_BAD_FRAME or st.pending_open):
                # measurements or controller failed during a closed-loop stop: continue
                # open-loop from the last good chair inputs
                s_now = ch.get("stop_s", st.stop_s)
                ch.update(stop_open=True, stop_u0=st.u_good, stop_s0=max(s_now, 1e-9),
                          pending_stop="", pending_open=False)
                s_open = True
            s = _ramp(ch.get("stop_s", st.stop_s), ch.get("stop_tau", st.stop_tau),
                      ch.get("stop_sr", st.stop_sr), ts)
            ch["stop_s"] = s
            v_out = ch.get("stop_v0", st.stop_v0) * s
            w_out = ch.get("stop_w0", st.stop_w0) * s
            ch["limiter"] = limiter_track(lim_state, v_out, w_out, ts)
            done = False
            if s == 0.0:
                end = ch.get("ramp_end_t", st.ramp_end_t)
                if end is None:
                    ch["ramp_end_t"] = end = t
                at_rest = frame_ok and abs(v_m) < c.neutral_v and abs(w_m) < c.neutral_w
                done = s_open or at_rest or t - end >= c.stop_settle_s
            if done:
                ch.update(mode=STOPPED, stopped_t=t, limiter=limiter_init(), arm_since=None,
                          pending_stop="", pending_open=False)
                mode, reset = STOPPED, True
                if ch.get("deactivate_pending", st.deactivate_pending):
                    ch.update(state=INACTIVE, mode=None, deactivate_pending=False)
                    cur, mode = INACTIVE, None
            else:
                drive = "open" if s_open else "closed"
                open_loop_flag = s_open
        if mode in (ARMING, STOPPED) or cur != ACTIVE:
            drive, v_out, w_out = "off", 0.0, 0.0
            if cur != ACTIVE:
                ch["limiter"] = limiter_init()
    if open_loop_flag:
        flags |= FLAG_OPEN_LOOP
    if cur == FAULT:
        flags |= FLAG_LATCHED
    if ch.get("mode", st.mode) != mode:
        ch["mode"] = mode
    new = _evolve(st, ch) if ch else st
    return _decision(t, cur, mode, drive, v_out, w_out, v_m, w_m, reset, learn, flags,
                     reason), new


def supervisor_gate(config: SupervisorConfig, state: SupervisorState, decision: Decision,
                    u) -> tuple[float, float, bool, int, SupervisorState]:
    """The last check before ``write``: the command that reaches the motors.

    Parameters
    ----------
    u : the chair inputs (u1, u2) from the drive loops (ignored unless ``decision.drive`` is
        "closed").

    Returns
    -------
    (u1, u2, enable, flags, state): zero and ``enable=False`` unless ACTIVE and running or
    stopping. A non-finite or implausible ``u`` (beyond ``output_factor * u_max``) is replaced by
    the last good inputs for this period (flags ``BAD_OUTPUT | HOLD``) and an open-loop stop
    starts the next period; the first command of a run is zero.
    """
    c, st, d = config, state, decision
    flags = d.flags
    if d.state != ACTIVE or d.drive == "off":
        if st.u_good != (0.0, 0.0):
            st = _evolve(st, {"u_good": (0.0, 0.0)})
        return 0.0, 0.0, False, flags, st
    umax = c.limits.u_max
    if d.drive == "open":
        r = st.stop_s / st.stop_s0 if st.stop_s0 > 0 else 0.0
        u1, u2 = limit_chair_inputs((st.stop_u0[0] * r, st.stop_u0[1] * r), umax)
        return u1, u2, True, flags, _evolve(st, {"u_good": (u1, u2)})
    if flags & FLAG_FIRST_ZERO:
        return 0.0, 0.0, True, flags, _evolve(st, {"first_zero": False,
                                                     "u_good": (0.0, 0.0)})
    ok = True
    try:
        u1, u2 = float(u[0]), float(u[1])
        ok = (math.isfinite(u1) and math.isfinite(u2) and abs(u1) <= c.output_factor * umax[0]
              and abs(u2) <= c.output_factor * umax[1])
    except (TypeError, ValueError, IndexError):
        ok = False
    if not ok:
        flags |= FLAG_BAD_OUTPUT | FLAG_HOLD
        u1, u2 = st.u_good
        ch = dict(pending_stop=st.pending_stop or "bad controller output", pending_open=True)
        if st.fault_t is None:
            ch["fault_t"] = d.t
        if not st.reason:
            ch["reason"] = "bad controller output"
        return u1, u2, True, flags, _evolve(st, ch)
    u1, u2 = limit_chair_inputs((u1, u2), umax)
    return u1, u2, True, flags, _evolve(st, {"u_good": (u1, u2)})
