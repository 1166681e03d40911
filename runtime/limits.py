"""Final motion limits (S4; the chair limits of the model file): speed, acceleration, jerk, wheel rim speed.

Where the limits act in the structure of the paper's Fig. 1
------------------------------------------------------------
* On the **targets** (v_t, w_t) that the tracking law (or a fallback) hands to the drive loops:
  :func:`limit_velocity` bounds |v| <= v_max, |w| <= w_max, both wheels' rim speeds
  |v +- w b/2| <= wheel_speed_max, |dv/dt| <= a_max, |dw/dt| <= alpha_max and the jerks
  |d2v/dt2| <= jerk_max, |d2w/dt2| <= angular_jerk_max. Every controller (NN, PID, fallback)
  tracks these limited targets, so whatever the controller does, it is never *asked* to move
  faster or harder than the limits. The supervisor calls it every period (and bypasses it only
  for its controlled-stop ramp, which is slower than the limits by construction).
* On the **chair inputs** after the compensator K = D V: :func:`limit_chair_inputs` clamps them to
  +-u_max (the motor controller's range) and replaces non-finite values, as the very last
  operation before ``write``.

The velocity limiter
--------------------
Each channel x (v or w) is a discrete jerk-limited double integrator
``a(k) in [a(k-1) - J T, a(k-1) + J T] & [-a_max, a_max]``, ``x(k) = x(k-1) + T a(k)``. The
acceleration chosen each period puts the *stop point* -- where x ends if the acceleration is
ramped to zero at the jerk limit from now on, ``x + D(a)`` with
``D(a) = T (m|a| - J T m (m + 1)/2) sign a``, ``m = floor(|a| / (J T))`` -- as close as possible to
the target. The limiter keeps the invariant ``I = max(|x|, |x + D(a)|)`` inside the speed box and
the wheel diamond ``I_v + (b/2) I_w <= wheel_speed_max``; the jerk-limited ramp-down keeps I from
growing, so a feasible acceleration always exists and **every** output satisfies every limit
exactly (no final clipping that would break the acceleration or jerk bounds). When the preferred
accelerations would leave the feasible set, the limiter moves along the segment from the
ramp-down to the preferred accelerations as far as is feasible (bisection).

Targets beyond the speed or wheel limits are first scaled -- v and w by the *same* factor -- so the
commanded curvature w/v is kept (:func:`wheel_saturate`); the output converges to that scaled
target. Non-finite targets are treated as a request to stop (0); huge ones saturate.

One chair or a batch
--------------------
:func:`limit_velocity` (and :func:`wheel_saturate`, :func:`stop_distance`) is written once
against an ops namespace (:mod:`chairpilot.runtime.numerics`): Python floats for the chair (the default,
its 20 ms hot path), numpy arrays along a leading batch axis with ``ops=BATCH`` for the Monte
Carlo (:func:`limiter_init` with ``batch_shape`` gives the state; ``scale`` may be one per
chair). Each chair of a batch gets the bits it would get alone (tested); branches are selects,
and the only control flow is on guards that skip work no chair needs (the bisection above,
clips where nothing is out of range).

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> m = load_model()
>>> lim = motion_limits(m.limits, m.geometry)
>>> s = limiter_init()
>>> v, w, s = limit_velocity(lim, s, 5.0, 0.0, 0.02)
>>> round(v, 6)                    # first period: jerk-limited, a = J T = 0.08 m/s^2
0.0016
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .model import Geometry, Limits
from .numerics import BATCH, SCALAR, Ops, Real, stop_distance

__all__ = [
    "MotionLimits",
    "LimiterState",
    "motion_limits",
    "limiter_init",
    "limiter_track",
    "wheel_saturate",
    "stop_distance",
    "limit_velocity",
    "limit_chair_inputs",
    "finite_or",
]

_HUGE = 1e6  # targets are clipped to +-_HUGE before any arithmetic (Inf-safe)
_EPS = 1e-12  # relative slack for floating-point round-off in the feasibility test
_BISECT = 12  # bisection steps when the preferred accelerations are infeasible


@dataclass(frozen=True)
class MotionLimits:
    """The numbers the limiter needs (from the model's ``[limits]`` and ``[geometry]``).

    Attributes
    ----------
    v_max [m/s], w_max [rad/s], a_max [m/s^2], alpha_max [rad/s^2], jerk_max [m/s^3],
    angular_jerk_max [rad/s^3], wheel_speed_max [m/s] (rim speed of either wheel),
    half_track [m] (b/2: rim speed = v +- w b/2), u_max (u1_max, u2_max) [input units].
    """

    v_max: float
    w_max: float
    a_max: float
    alpha_max: float
    jerk_max: float
    angular_jerk_max: float
    wheel_speed_max: float
    half_track: float
    u_max: tuple[float, float]


class LimiterState(NamedTuple):
    """Previous limited targets and their rates: v [m/s], w [rad/s], a [m/s^2], alpha [rad/s^2].

    Floats for one chair; arrays of the batch shape for a batch (:func:`limiter_init` with
    ``batch_shape``). Immutable (a NamedTuple: built in a third of a frozen dataclass's time).
    """

    v: Real = 0.0
    w: Real = 0.0
    a: Real = 0.0
    alpha: Real = 0.0


def motion_limits(limits: Limits, geometry: Geometry) -> MotionLimits:
    """Combine the model's limits with the wheel geometry (rim speed needs b/2)."""
    return MotionLimits(float(limits.v_max), float(limits.w_max), float(limits.a_max),
                        float(limits.alpha_max), float(limits.jerk_max),
                        float(limits.angular_jerk_max), float(limits.wheel_speed_max),
                        0.5 * float(geometry.wheelbase),
                        (float(limits.u_max[0]), float(limits.u_max[1])))


def limiter_init(v: Real = 0.0, w: Real = 0.0, *,
                 batch_shape: tuple[int, ...] | None = None) -> LimiterState:
    """A limiter at rest at (v [m/s], w [rad/s]) with zero acceleration.

    ``batch_shape`` None (default): one chair, floats; a shape: arrays of that shape (a batch).
    """
    if batch_shape is None:
        return LimiterState(float(v), float(w), 0.0, 0.0)
    return LimiterState(np.full(batch_shape, v, dtype=float), np.full(batch_shape, w, dtype=float),
                        np.zeros(batch_shape), np.zeros(batch_shape))


def limiter_track(state: LimiterState, v: Real, w: Real, dt: float) -> LimiterState:
    """Follow values set by someone else (the stop ramp): rates from the finite difference."""
    return LimiterState(v, w, (v - state.v) / dt, (w - state.w) / dt)


def finite_or(x: float, default: float) -> float:
    """``x`` as a float when it is finite, else ``default``."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def wheel_saturate(v: Real, w: Real, *, half_track: float, wheel_speed_max: Real,
                   v_max: Real = math.inf, w_max: Real = math.inf,
                   ops: Ops = SCALAR) -> tuple[Real, Real]:
    """Scale (v, w) by one common factor so that every speed limit holds; curvature w/v is kept.

    Parameters
    ----------
    v, w
        Requested velocities [m/s], [rad/s] (finite).
    half_track
        b/2 [m]; the wheels' rim speeds are v + w b/2 and v - w b/2.
    wheel_speed_max
        Largest rim speed of either wheel [m/s].
    v_max, w_max
        Optional body-speed limits [m/s], [rad/s].
    ops
        :data:`chairpilot.runtime.numerics.SCALAR` (floats, the default) or
        :data:`chairpilot.runtime.numerics.BATCH` (arrays).

    Returns
    -------
    (v, w) multiplied by the largest factor in [0, 1] that satisfies all the limits.

    Examples
    --------
    >>> wheel_saturate(2.0, 2.0, half_track=0.5, wheel_speed_max=1.5)
    (1.0, 1.0)
    """
    return _wheel_saturate(v, w, half_track, wheel_speed_max, v_max, w_max, ops)


def _wheel_saturate(v: Real, w: Real, half_track: float, wheel_speed_max: Real, v_max: Real,
                    w_max: Real, ops: Ops) -> tuple[Real, Real]:
    av, aw = ops.abs(v), ops.abs(w)
    rim = av + aw * half_track
    if not ops.any((av > v_max) | (aw > w_max) | (rim > wheel_speed_max)):
        return v, w  # (every factor below would be 1)
    # Each factor is taken only where it applies; ``x + (x == 0)`` is x itself for x > 0 and 1
    # for x == 0: a division-safe denominator for a factor that is then not selected.
    where = ops.where
    over = av > v_max
    s = where(over, v_max / (av + (av == 0.0)), 1.0)
    over = aw * s > w_max
    s = where(over, w_max / (aw + (aw == 0.0)), s)
    over = rim * s > wheel_speed_max
    s = where(over, wheel_speed_max / (rim + (rim == 0.0)), s)
    return v * s, w * s  # s <= 1; s == 1 leaves v and w bit for bit


def _accel_to_reach(delta: Real, dt: float, j: Real, ops: Ops) -> Real:
    """The acceleration whose stop point lies ``delta`` away (inverse of a dt + D(a))."""
    d = ops.abs(delta)
    m = ops.floor(0.5 * (ops.sqrt(1.0 + 8.0 * d / (dt * j)) - 1.0))
    return ops.copysign((d / dt + 0.5 * j * m * (m + 1)) / (1 + m), delta)


def _preferred(x: Real, a: Real, target: Real, dt: float, a_max: Real, j: Real,
               ops: Ops) -> Real:
    """The acceleration heading for ``target``, inside [a - j, a + j] & [-a_max, a_max].

    (The guards only skip selects that would change nothing: the window inside the
    acceleration limits, the acceleration inside the window.)
    """
    lo, hi = a - j, a + j
    if not ops.all((lo > -a_max) & (hi < a_max)):
        where = ops.where
        lo, hi = where(lo > -a_max, lo, -a_max), where(hi < a_max, hi, a_max)
    acc = _accel_to_reach(target - x, dt, j, ops)
    if ops.all((acc >= lo) & (acc <= hi)):
        return acc
    return ops.clip(acc, lo, hi)


def _ramp_down(a: Real, j: float, ops: Ops) -> Real:
    """The acceleration one jerk step closer to 0: a - j if a > j, a + j if a < -j, else 0
    (a > j exactly when a - j > 0)."""
    return ops.clip(0.0, a - j, a + j)


def _invariant(x: Real, a: Real, dt: float, jerk: Real, ops: Ops) -> Real:
    """The invariant I = max(|x_new|, |stop point|) of a channel at ``x`` [m/s or rad/s]
    accelerating at ``a`` for ``dt`` (jerk limit ``jerk``): element-wise, so one call serves
    one channel or both stacked on a last axis."""
    x = x + a * dt  # x_new
    xn, xs = ops.abs(x), ops.abs(x + stop_distance(a, dt, jerk, ops=ops))
    return ops.where(xs > xn, xs, xn)


def _within(lim: MotionLimits, box: tuple[Real, Real, Real], iv: Real, iw: Real):
    """Whether the invariants (iv, iw) lie inside ``box`` = (v limit, w limit, rim-speed
    limit): the speed box and the wheel diamond I_v + (b/2) I_w."""
    vlim, wlim, wheel = box
    return (iv <= vlim) & (iw <= wlim) & (iv + lim.half_track * iw <= wheel)


def _feasible(lim: MotionLimits, box: tuple[Real, Real, Real], v: Real, w: Real, av: Real,
              aw: Real, dt: float, ops: Ops):
    """Whether accelerations (av, aw) from (v, w) keep the invariant of both channels inside
    ``box`` (:func:`_invariant`, :func:`_within`)."""
    return _within(lim, box, _invariant(v, av, dt, lim.jerk_max, ops),
                   _invariant(w, aw, dt, lim.angular_jerk_max, ops))


def _pair(a: Real, b: Real) -> np.ndarray:
    """``a`` and ``b`` (arrays of one batch shape) stacked on a new last axis (..., 2)."""
    out = np.empty(np.broadcast_shapes(np.shape(a), np.shape(b)) + (2,))
    out[..., 0] = a
    out[..., 1] = b
    return out


def _limit_pair(lim: MotionLimits, box: tuple[Real, Real, Real], state: LimiterState,
                vt: Real, wt: Real, jv: float, jw: float, dt: float, ops: Ops
                ) -> tuple[Real, Real, Real, Real, Real]:
    """The preferred accelerations (pv, pw), whether they are feasible, and the targets they
    reach (v, w). A batch steps both channels stacked on a last axis: the same element-wise
    operations on the same numbers, in half the calls (a guard that skips a select for one
    channel skips it for both only where it changes nothing in either)."""
    v0, w0, a0, alpha0 = state
    if ops is not BATCH:
        pv = _preferred(v0, a0, vt, dt, lim.a_max, jv, ops)
        pw = _preferred(w0, alpha0, wt, dt, lim.alpha_max, jw, ops)
        return pv, pw, _feasible(lim, box, v0, w0, pv, pw, dt, ops), v0 + pv * dt, w0 + pw * dt
    x = _pair(v0, w0)
    p = _preferred(x, _pair(a0, alpha0), _pair(vt, wt), dt, np.array([lim.a_max, lim.alpha_max]),
                   np.array([jv, jw]), ops)
    inv = _invariant(x, p, dt, np.array([lim.jerk_max, lim.angular_jerk_max]), ops)
    x = x + p * dt
    return (p[..., 0], p[..., 1], _within(lim, box, inv[..., 0], inv[..., 1]), x[..., 0],
            x[..., 1])


def limit_velocity(lim: MotionLimits, state: LimiterState, v_target: Real, w_target: Real,
                   dt: float, *, scale: Real = 1.0,
                   ops: Ops = SCALAR) -> tuple[Real, Real, LimiterState]:
    """Limit the targets (v_t, w_t) for this period (S4).

    Parameters
    ----------
    lim
        The limits (:func:`motion_limits`).
    state
        The previous output and rates (:func:`limiter_init` at rest).
    v_target, w_target
        Requested v [m/s], w [rad/s] from any controller; NaN means stop, +-Inf saturates.
    dt
        Period [s] (> 0).
    scale
        Speed scale in (0, 1] (the supervisor's reduced-speed fallback): v_max, w_max and
        wheel_speed_max are multiplied by it; accelerations and jerks are not. For a batch a
        float or an array (one scale per chair).
    ops
        :data:`chairpilot.runtime.numerics.SCALAR` (floats, the default: the chair) or
        :data:`chairpilot.runtime.numerics.BATCH` (targets, state and scale as arrays of the batch shape).

    Returns
    -------
    (v, w, state): the limited targets and the new state. Every output keeps every limit.
    """
    vmax, wmax, wheel = lim.v_max * scale, lim.w_max * scale, lim.wheel_speed_max * scale
    # requests as numbers: NaN (or not a number) means stop, +-Inf saturates
    vt, wt = ops.real_or_zero(v_target), ops.real_or_zero(w_target)
    if ops.any((ops.abs(vt) > _HUGE) | (ops.abs(wt) > _HUGE)):
        vt, wt = ops.clip(vt, -_HUGE, _HUGE), ops.clip(wt, -_HUGE, _HUGE)
    vt, wt = _wheel_saturate(vt, wt, lim.half_track, wheel, vmax, wmax, ops)
    v0, w0, a0, alpha0 = state
    jv, jw = lim.jerk_max * dt, lim.angular_jerk_max * dt
    tol = 1.0 + _EPS
    box = (vmax * tol, wmax * tol, wheel * tol)
    pv, pw, feasible, v, w = _limit_pair(lim, box, state, vt, wt, jv, jw, dt, ops)
    if not ops.all(feasible):
        pv, pw = _bisect(lim, box, state, feasible, pv, pw, jv, jw, dt, ops)
        v = v0 + pv * dt
        w = w0 + pw * dt
    return v, w, LimiterState(v, w, pv, pw)


def _bisect(lim: MotionLimits, box: tuple[Real, Real, Real], state: LimiterState,
            feasible, pv: Real, pw: Real, jv: float, jw: float, dt: float,
            ops: Ops) -> tuple[Real, Real]:
    """Where the preferred accelerations (pv, pw) are infeasible but the ramp-down is not: the
    feasible point found by bisection on the segment from the ramp-down to (pv, pw).

    (Where even the ramp-down is infeasible -- the box just shrank -- (pv, pw) stay: head for
    the target.)
    """
    v0, w0, a0, alpha0 = state
    dv, dw = _ramp_down(a0, jv, ops), _ramp_down(alpha0, jw, ops)
    bisect = ops.not_(feasible) & _feasible(lim, box, v0, w0, dv, dw, dt, ops)
    if not ops.any(bisect):
        return pv, pw
    where = ops.where
    lo, hi = 0.0, 1.0  # lo feasible, hi not
    for _ in range(_BISECT):
        mid = 0.5 * (lo + hi)
        ok = _feasible(lim, box, v0, w0, dv + mid * (pv - dv), dw + mid * (pw - dw), dt, ops)
        lo, hi = where(ok, mid, lo), where(ok, hi, mid)
    return where(bisect, dv + lo * (pv - dv), pv), where(bisect, dw + lo * (pw - dw), pw)


def limit_chair_inputs(u: Sequence[float], u_max: Sequence[float]) -> tuple[float, float]:
    """The chair's two inputs clamped to +-u_max; a non-finite input becomes 0.

    This is the last safety net before ``write``; the supervisor's S3 hold-then-stop acts
    before it, so a 0 here only ever replaces a value that the supervisor already flagged.
    """
    return _clamp_input(u[0], u_max[0]), _clamp_input(u[1], u_max[1])


def _clamp_input(x, m: float) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return 0.0
    if not math.isfinite(x):
        return 0.0
    return -m if x < -m else (m if x > m else x)
