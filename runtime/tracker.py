"""Kanayama's tracking law (Kanayama et al. 1990; SPEC section 4, paper (3.4)-(3.5)).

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

Pure functions on floats (the hot path allocates nothing beyond a tuple).

Example
-------
>>> from runtime.model import TrackerGains
>>> g = TrackerGains(kx=1.0, ky=3.0, ktheta=2.0)
>>> tracker_step(g, (0.0, 0.0, 0.0), (0.1, 0.0, 0.0, 0.5, 0.0))
(0.6, 0.0)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .model import TrackerGains

__all__ = ["wrap_angle", "tracking_error", "tracker_step", "lyapunov", "error_dynamics",
           "linearised_poles"]

_TWO_PI = 2.0 * math.pi


def wrap_angle(a: float) -> float:
    """``a`` wrapped to (-pi, pi] [rad]."""
    w = math.remainder(a, _TWO_PI)  # in [-pi, pi]
    return math.pi if w == -math.pi else w


def _pose(pose) -> tuple[float, float, float]:
    """(x, y, theta) from a 3-sequence or an object with x, y, theta attributes."""
    if hasattr(pose, "theta"):
        return float(pose.x), float(pose.y), float(pose.theta)
    x, y, th = pose[0], pose[1], pose[2]
    return float(x), float(y), float(th)


def tracking_error(pose, ref: Sequence[float]) -> tuple[float, float, float]:
    """Tracking error (3.4) in the chair frame.

    Parameters
    ----------
    pose
        (x [m], y [m], theta [rad]) of the chair (a 3-sequence or an object with ``x``, ``y``,
        ``theta``, e.g. an odometry state).
    ref
        The reference: at least (x_r [m], y_r [m], theta_r [rad]) (a
        :class:`runtime.trajectory.Reference` works).

    Returns
    -------
    (x_e [m], y_e [m], theta_e [rad]) with theta_e wrapped to (-pi, pi].
    """
    x, y, th = _pose(pose)
    dx, dy = float(ref[0]) - x, float(ref[1]) - y
    c, s = math.cos(th), math.sin(th)
    return c * dx + s * dy, -s * dx + c * dy, wrap_angle(float(ref[2]) - th)


def tracker_step(gains: TrackerGains, pose, ref: Sequence[float]) -> tuple[float, float]:
    """Target velocities (3.5) for the drive loops.

    Parameters
    ----------
    gains
        K_x [1/s], K_y [1/m^2], K_theta [1/m].
    pose
        Pose estimate (x [m], y [m], theta [rad]) (see :func:`tracking_error`).
    ref
        (x_r, y_r, theta_r, v_r [m/s], omega_r [rad/s]).

    Returns
    -------
    (v_t [m/s], omega_t [rad/s]). Not limited: the supervisor's limits apply afterwards.
    """
    xe, ye, the = tracking_error(pose, ref)
    vr, wr = float(ref[3]), float(ref[4])
    return (vr * math.cos(the) + gains.kx * xe,
            wr + vr * (gains.ky * ye + gains.ktheta * math.sin(the)))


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
