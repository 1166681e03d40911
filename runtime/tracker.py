"""Kanayama's tracking law (Kanayama et al. 1990; paper (3.4)-(3.5)).

The supervisory level compares the pose estimate q = (x, y, theta) with the reference pose
q_r = (x_r, y_r, theta_r) and reference velocities (v_r, omega_r), and returns the target
velocities (v_t, omega_t) for the drive loops:

    x_e =  cos(theta) (x_r - x) + sin(theta) (y_r - y)
    y_e = -sin(theta) (x_r - x) + cos(theta) (y_r - y)
    theta_e = wrap(theta_r - theta)            in (-pi, pi]

    v_t = v_r cos(theta_e) + K_x x_e
    omega_t = omega_r + v_r (K_y y_e + K_theta sin(theta_e))

With K_x, K_y, K_theta > 0 and v_r > 0, V = (x_e^2 + y_e^2)/2 + (1 - cos theta_e)/K_y does not
increase along the closed loop; linearised about zero error with omega_r = 0 there is a pole at
-K_x and a pair with omega_n = v_r sqrt(K_y), zeta = K_theta / (2 sqrt(K_y)) (see
:func:`linearised_poles`).

Pure functions, written once for one chair (Python floats, the default) and for a batch of
chairs (numpy arrays along leading axes, ``ops=BATCH``) with the same bits for both; see
:mod:`chairpilot.runtime.numerics`. The hot path allocates nothing beyond a tuple.

Example
-------
>>> from chairpilot.runtime.model import TrackerGains
>>> g = TrackerGains(kx=1.0, ky=3.0, ktheta=2.0)
>>> tracker_step(g, (0.0, 0.0, 0.0), (0.1, 0.0, 0.0, 0.5, 0.0))
(0.6, 0.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .model import TrackerGains
from .numerics import SCALAR, Ops, Real, wrap_angle

__all__ = ["wrap_angle", "tracking_error", "tracker_step", "lyapunov", "error_dynamics",
           "linearised_poles"]


def tracking_error(pose, ref: Sequence[Real], *, ops: Ops = SCALAR) -> tuple[Real, Real, Real]:
    """Tracking error (3.4) in the chair frame.

    Parameters
    ----------
    pose
        (x [m], y [m], theta [rad]) of the chair (a 3-sequence or an object with ``x``, ``y``,
        ``theta``, e.g. an odometry state); for a batch, three arrays of the batch shape.
    ref
        The reference: at least (x_r [m], y_r [m], theta_r [rad]) (a
        :class:`chairpilot.runtime.trajectory.Reference` works); floats, or arrays that broadcast with the
        pose.
    ops
        :data:`chairpilot.runtime.numerics.SCALAR` (floats, the default) or
        :data:`chairpilot.runtime.numerics.BATCH` (arrays, leading batch axes).

    Returns
    -------
    (x_e [m], y_e [m], theta_e [rad]) with theta_e wrapped to (-pi, pi].
    """
    return _error(pose, ref, ops)


def _error(pose, ref: Sequence[Real], ops: Ops) -> tuple[Real, Real, Real]:
    real = ops.real
    if hasattr(pose, "theta"):
        x, y, th = real(pose.x), real(pose.y), real(pose.theta)
    else:
        x, y, th = real(pose[0]), real(pose[1]), real(pose[2])
    dx, dy = real(ref[0]) - x, real(ref[1]) - y
    c, s = ops.cos(th), ops.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(real(ref[2]) - th, ops)


def tracker_step(gains: TrackerGains, pose, ref: Sequence[Real], *,
                 ops: Ops = SCALAR) -> tuple[Real, Real]:
    """Target velocities (3.5) for the drive loops.

    Parameters
    ----------
    gains
        K_x [1/s], K_y [1/m^2], K_theta [1/m].
    pose
        Pose estimate (x [m], y [m], theta [rad]) (see :func:`tracking_error`).
    ref
        (x_r, y_r, theta_r, v_r [m/s], omega_r [rad/s]).
    ops
        Number system (see :func:`tracking_error`); a batch gives arrays of the batch shape.

    Returns
    -------
    (v_t [m/s], omega_t [rad/s]). Not limited: the supervisor's limits apply afterwards.
    """
    xe, ye, the = _error(pose, ref, ops)
    vr, wr = ops.real(ref[3]), ops.real(ref[4])
    return (vr * ops.cos(the) + gains.kx * xe,
            wr + vr * (gains.ky * ye + gains.ktheta * ops.sin(the)))


def lyapunov(gains: TrackerGains, error: Sequence[float]) -> float:
    """Kanayama's Lyapunov function V = (x_e^2 + y_e^2)/2 + (1 - cos theta_e)/K_y."""
    xe, ye, the = error
    return 0.5 * (xe * xe + ye * ye) + (1.0 - math.cos(the)) / gains.ky


def error_dynamics(gains: TrackerGains, error: Sequence[float], v_r: float,
                   w_r: float) -> tuple[float, float, float]:
    """Time derivative of the error (x_e, y_e, theta_e) when the chair moves at (v_t, omega_t).

    The chair-frame error obeys x_e' = omega y_e - v + v_r cos theta_e,
    y_e' = -omega x_e + v_r sin theta_e, theta_e' = omega_r - omega; with (v, omega) =
    (v_t, omega_t) of (3.5) this is the closed loop of an ideal (lag-free) drive level.
    """
    xe, ye, the = error
    v = v_r * math.cos(the) + gains.kx * xe
    w = w_r + v_r * (gains.ky * ye + gains.ktheta * math.sin(the))
    return w * ye - v + v_r * math.cos(the), -w * xe + v_r * math.sin(the), w_r - w


def linearised_poles(gains: TrackerGains, v_r: float) -> tuple[complex, complex, complex]:
    """Poles of the closed-loop error dynamics linearised about zero error, omega_r = 0.

    The pole -K_x (x_e) and the roots of s^2 + v_r K_theta s + v_r^2 K_y (y_e, theta_e), i.e.
    omega_n = v_r sqrt(K_y) [rad/s], zeta = K_theta / (2 sqrt(K_y)).
    """
    wn = v_r * math.sqrt(gains.ky)
    zeta = gains.ktheta / (2.0 * math.sqrt(gains.ky))
    disc = complex(zeta * zeta - 1.0) ** 0.5
    return complex(-gains.kx), -zeta * wn + wn * disc, -zeta * wn - wn * disc
