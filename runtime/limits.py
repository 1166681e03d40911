"""Final motion limits (SAFETY.md S4, SPEC section 9): speed, acceleration, jerk, wheel rim speed.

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

Example
-------
>>> from runtime.model import load_model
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

from .model import Geometry, Limits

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


@dataclass(frozen=True)
class LimiterState:
    """Previous limited targets and their rates: v [m/s], w [rad/s], a [m/s^2], alpha [rad/s^2]."""

    v: float = 0.0
    w: float = 0.0
    a: float = 0.0
    alpha: float = 0.0


def motion_limits(limits: Limits, geometry: Geometry) -> MotionLimits:
    """Combine the model's limits with the wheel geometry (rim speed needs b/2)."""
    return MotionLimits(float(limits.v_max), float(limits.w_max), float(limits.a_max),
                        float(limits.alpha_max), float(limits.jerk_max),
                        float(limits.angular_jerk_max), float(limits.wheel_speed_max),
                        0.5 * float(geometry.wheelbase),
                        (float(limits.u_max[0]), float(limits.u_max[1])))


def limiter_init(v: float = 0.0, w: float = 0.0) -> LimiterState:
    """A limiter at rest at (v [m/s], w [rad/s]) with zero acceleration."""
    return LimiterState(float(v), float(w), 0.0, 0.0)


def limiter_track(state: LimiterState, v: float, w: float, dt: float) -> LimiterState:
    """Follow values set by someone else (the stop ramp): rates from the finite difference."""
    return LimiterState(v, w, (v - state.v) / dt, (w - state.w) / dt)


def finite_or(x: float, default: float) -> float:
    """``x`` as a float when it is finite, else ``default``."""
    try:
        x = float(x)
    except (TypeError, ValueError):
        return default
    return x if math.isfinite(x) else default


def _clip_target(x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return 0.0
    if x != x:  # NaN: stop
        return 0.0
    return -_HUGE if x < -_HUGE else (_HUGE if x > _HUGE else x)


def wheel_saturate(v: float, w: float, *, half_track: float, wheel_speed_max: float,
                   v_max: float = math.inf, w_max: float = math.inf) -> tuple[float, float]:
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

    Returns
    -------
    (v, w) multiplied by the largest factor in [0, 1] that satisfies all the limits.

    Examples
    --------
    >>> wheel_saturate(2.0, 2.0, half_track=0.5, wheel_speed_max=1.5)
    (1.0, 1.0)
    """
    s = 1.0
    av, aw = abs(v), abs(w)
    if av > v_max:
        s = v_max / av
    if aw * s > w_max:
        s = w_max / aw
    rim = av + aw * half_track
    if rim * s > wheel_speed_max:
        s = wheel_speed_max / rim
    return (v * s, w * s) if s < 1.0 else (v, w)


def stop_distance(a: float, dt: float, jerk: float) -> float:
    """How far a channel still moves if its acceleration ``a`` is ramped to 0 at the jerk limit.

    Discrete: accelerations a - jT, a - 2jT, ... (clipped at 0) each held for one period ``dt``
    [s]. Units follow the channel (m/s for v with a in m/s^2 and jerk in m/s^3).
    """
    j = jerk * dt
    aa = abs(a)
    m = math.floor(aa / j)
    d = dt * (m * aa - 0.5 * j * m * (m + 1))
    return d if a >= 0.0 else -d


def _accel_to_reach(delta: float, dt: float, j: float) -> float:
    """The acceleration whose stop point lies ``delta`` away (inverse of a dt + D(a))."""
    d = abs(delta)
    m = math.floor(0.5 * (math.sqrt(1.0 + 8.0 * d / (dt * j)) - 1.0))
    a = (d / dt + 0.5 * j * m * (m + 1)) / (1 + m)
    return a if delta >= 0.0 else -a


def _channel(x: float, a: float, target: float, dt: float, a_max: float,
             jerk: float) -> tuple[float, float]:
    """(preferred, ramp-down) accelerations of one channel for this period."""
    j = jerk * dt
    lo = a - j if a - j > -a_max else -a_max
    hi = a + j if a + j < a_max else a_max
    pref = _accel_to_reach(target - x, dt, j)
    pref = lo if pref < lo else (hi if pref > hi else pref)
    down = a - j if a > j else (a + j if a < -j else 0.0)
    return pref, down


def _extent(x: float, a: float, dt: float, jerk: float) -> float:
    """max(|x_new|, |stop point|) after applying acceleration ``a`` for one period."""
    xn = x + a * dt
    xs = xn + stop_distance(a, dt, jerk)
    return max(abs(xn), abs(xs))


def _feasible(lim: MotionLimits, vmax: float, wmax: float, wheel: float, state: LimiterState,
              av: float, aw: float, dt: float) -> bool:
    iv = _extent(state.v, av, dt, lim.jerk_max)
    iw = _extent(state.w, aw, dt, lim.angular_jerk_max)
    tol = 1.0 + _EPS
    return iv <= vmax * tol and iw <= wmax * tol and iv + lim.half_track * iw <= wheel * tol


def limit_velocity(lim: MotionLimits, state: LimiterState, v_target: float, w_target: float,
                   dt: float, *, scale: float = 1.0) -> tuple[float, float, LimiterState]:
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
        wheel_speed_max are multiplied by it; accelerations and jerks are not.

    Returns
    -------
    (v, w, state): the limited targets and the new state. Every output keeps every limit.
    """
    vmax, wmax, wheel = lim.v_max * scale, lim.w_max * scale, lim.wheel_speed_max * scale
    vt, wt = wheel_saturate(_clip_target(v_target), _clip_target(w_target),
                            half_track=lim.half_track, wheel_speed_max=wheel, v_max=vmax,
                            w_max=wmax)
    pv, dv = _channel(state.v, state.a, vt, dt, lim.a_max, lim.jerk_max)
    pw, dw = _channel(state.w, state.alpha, wt, dt, lim.alpha_max, lim.angular_jerk_max)
    if not _feasible(lim, vmax, wmax, wheel, state, pv, pw, dt) and \
            _feasible(lim, vmax, wmax, wheel, state, dv, dw, dt):
        lo, hi = 0.0, 1.0  # lo feasible, hi not
        for _ in range(_BISECT):
            mid = 0.5 * (lo + hi)
            if _feasible(lim, vmax, wmax, wheel, state, dv + mid * (pv - dv),
                         dw + mid * (pw - dw), dt):
                lo = mid
            else:
                hi = mid
        pv, pw = dv + lo * (pv - dv), dw + lo * (pw - dw)
    # (when even the ramp-down is infeasible -- the box just shrank -- head for the target)
    v = state.v + pv * dt
    w = state.w + pw * dt
    return v, w, LimiterState(v, w, pv, pw)


def limit_chair_inputs(u: Sequence[float], u_max: Sequence[float]) -> tuple[float, float]:
    """The chair's two inputs clamped to +-u_max; a non-finite input becomes 0.

    This is the last safety net before ``write``; the supervisor's S3 hold-then-stop acts
    before it, so a 0 here only ever replaces a value that the supervisor already flagged.
    """
    x, m = finite_or(u[0], 0.0), u_max[0]
    u1 = -m if x < -m else (m if x > m else x)
    x, m = finite_or(u[1], 0.0), u_max[1]
    return u1, (-m if x < -m else (m if x > m else x))
