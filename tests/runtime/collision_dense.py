"""Dense samplings of the chair's way after a command, for the collision monitor's tests: the
real S4 limiter (:func:`chairpilot.runtime.limits.limit_velocity`, period by period) towards
the command for the latency and then towards 0, and the monitor's own continuous model of it
(:func:`chairpilot.runtime.collision._way`'s channels), both sampled finely along the
way. Not imported by the project."""

from __future__ import annotations

import math

import numpy as np

from chairpilot.runtime import collision as C
from chairpilot.runtime.collision import footprint_clearance
from chairpilot.runtime.limits import LimiterState, limit_velocity, motion_limits
from chairpilot.runtime.model import load_model

MODEL = load_model()
LIM = motion_limits(MODEL.limits, MODEL.geometry)
TS = 0.02


def limiter_speeds(v, w, now, latency, ts=TS, most=600):
    """The real limiter's outputs, one per period: towards (v, w) for round(latency / ts)
    periods from the state ``now`` = (v, w, a, alpha), then towards 0 until at rest."""
    st = LimiterState(*map(float, now))
    out = []
    for k in range(most):
        target = (v, w) if k < round(latency / ts) else (0.0, 0.0)
        vo, wo, st = limit_velocity(LIM, st, target[0], target[1], ts)
        out.append((vo, wo))
        if k >= round(latency / ts) and max(abs(st.v), abs(st.w), abs(st.a),
                                            abs(st.alpha)) < 1e-9:
            break
    return np.array(out)


def _poses(speeds, ts, sub):
    """Poses (complex position, heading) in the frame now, each period's (v, w) held as an
    exact arc and sampled ``sub`` times in it."""
    z, th = [0j], [0.0]
    for vo, wo in speeds:
        for _ in range(sub):
            h = ts / sub
            if abs(wo) > 1e-12:
                z.append(z[-1] + (vo / wo) * (np.exp(1j * (th[-1] + wo * h))
                                              - np.exp(1j * th[-1])) / 1j)
            else:
                z.append(z[-1] + vo * h * np.exp(1j * th[-1]))
            th.append(th[-1] + wo * h)
    return np.array(z), np.array(th)


def _at(rows, t):
    """A channel's value and integral at the times t, from its knots (:func:`C._channel`),
    evaluated piece by piece here."""
    start, x, a, j, s = np.array(rows).T
    i = np.searchsorted(start, t, side="right") - 1
    tau = t - start[i]
    return (x[i] + a[i] * tau + j[i] * tau ** 2 / 2,
            s[i] + x[i] * tau + a[i] * tau ** 2 / 2 + j[i] * tau ** 3 / 6)


def model_poses(cfg, v, w, now, dt=1e-3):
    """The monitor's model of the way, densely: its channels (exact in time) integrated every
    ``dt`` [s] (the chord along the middle heading)."""
    kv = C._channel(now[0], now[2], v, cfg.a_dec, cfg.jerk, cfg.latency_s)
    kw = C._channel(now[1], now[3], w, cfg.alpha_dec, cfg.angular_jerk, cfg.latency_s)
    end = max(kv[-1][0], kw[-1][0])
    n = max(2, math.ceil(end / dt))
    t = np.linspace(0.0, end, 2 * n + 1)
    _, s = _at(kv, t)
    _, th = _at(kw, t)
    z = np.zeros(n + 1, dtype=complex)
    np.cumsum(np.diff(s[0::2]) * np.exp(1j * th[1::2]), out=z[1:])
    return z, th[0::2]


def limiter_poses(v, w, now, latency, sub=10):
    """The real limiter's way (:func:`limiter_speeds`) as poses, ``sub`` per period."""
    return _poses(limiter_speeds(v, w, now, latency), TS, sub)


def clearances(cfg, pz, z, th):
    """(K, N) [m] the clearance of the points (complex, chair frame now) to the footprint at
    each pose (negative inside)."""
    q = np.multiply.outer(np.exp(-1j * th), pz) - (z * np.exp(-1j * th))[:, None]
    return footprint_clearance(cfg, q.real, q.imag)
