"""Wheel odometry: the pose of the drive-axle midpoint from encoder increments.

Kinematics (3.1), wheel diameters D_r, D_l [m], wheelbase b [m], wheel rates w_r, w_l [rad/s]::

    v = (D_r w_r + D_l w_l) / 4            w = (D_r w_r - D_l w_l) / (2 b)

Per period the encoders give tick increments; through the geometry they become the distances the
two wheel contact points travelled, ``s_r = D_r/2 * dphi_r`` and ``s_l = D_l/2 * dphi_l``, hence
the distance of the midpoint ``ds = (s_r + s_l)/2`` and the heading change ``dth = (s_r - s_l)/b``.

Two pose updates are offered:

* ``method="euler"`` -- the paper's forward-Euler update (3.3): the chair moves ``ds`` along the
  heading it had at the *start* of the period, then turns by ``dth``.
* ``method="arc"`` (**the default**) -- the exact constant-curvature update: if the wheel rates
  are constant over the period the midpoint moves along a circular arc, and the chord is
  ``ds * sinc(dth/2)`` long at heading ``theta + dth/2`` (:func:`chairpilot.runtime.numerics.sinc`). It
  is exact for constant wheel rates (hence for every straight line, on-the-spot turn and
  circle) and reduces to Euler as dth -> 0.

:func:`pose_update` is written once for one chair (floats) and for a batch of chairs (arrays,
``ops=BATCH``, :mod:`chairpilot.runtime.numerics`); the encoder side (:func:`odometry_step`) is the chair's.

The heading ``theta`` is kept continuous (not wrapped), so that whole turns can be counted;
the tracker wraps the heading *error* to (-pi, pi].

Encoder counters wrap (16- or 32-bit, H3): :func:`tick_delta` takes the signed modular
difference, correct in both directions as long as a wheel turns less than half the counter range
per period. Plausibility of the increment (S3) is the supervisor's job; a frame whose increment
it refuses is not integrated: :func:`odometry_rebase` re-references the counters to it (the pose
is kept), so that a counter jump never enters the pose, not even later.

Example
-------
>>> from chairpilot.runtime.model import Geometry
>>> g = Geometry(0.35, 0.35, 0.55, ticks_per_rev=4096, counter_bits=32)
>>> s = odometry_init()
>>> s, v, w = odometry_step(g, s, 0, 0, 0.02)           # first frame: only remembers the counters
>>> s, v, w = odometry_step(g, s, 4096, 4096, 1.0)      # one revolution of both wheels in 1 s
>>> round(s.x, 6), round(v, 6), w
(1.099557, 1.099557, 0.0)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .model import Geometry
from .numerics import SCALAR, Ops, Real, sinc

__all__ = [
    "METHODS",
    "OdometryState",
    "odometry_init",
    "odometry_step",
    "odometry_rebase",
    "tick_delta",
    "increment_to_motion",
    "pose_update",
    "wheel_rates_to_body",
    "body_to_wheel_rates",
]

METHODS = ("arc", "euler")
_MODULUS = {16: 1 << 16, 32: 1 << 32}  # counter width [bits] -> modulus


class OdometryState(NamedTuple):
    """Pose estimate and the last raw encoder counters.

    ``ticks_right`` / ``ticks_left`` are None until the first frame has been seen. Immutable
    (a NamedTuple: built every period, in a third of a frozen dataclass's time).
    """

    x: float = 0.0  # [m]
    y: float = 0.0  # [m]
    theta: float = 0.0  # [rad], continuous (not wrapped)
    ticks_right: int | None = None
    ticks_left: int | None = None

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.theta)


def odometry_init(pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> OdometryState:
    """A fresh state at ``pose`` = (x [m], y [m], theta [rad]) with no counters seen yet."""
    x, y, th = (float(p) for p in pose)
    return OdometryState(x, y, th, None, None)


def tick_delta(now: int, prev: int, bits: int) -> int:
    """Signed modular difference ``now - prev`` of a ``bits``-wide wrapping counter.

    Parameters
    ----------
    now, prev : int
        Raw counter readings (any integers; they are taken modulo 2**bits).
    bits : int
        Counter width, 16 or 32.

    Returns
    -------
    int
        The increment in [-2**(bits-1), 2**(bits-1)), e.g. ``tick_delta(2, 65534, 16) == 4``
        and ``tick_delta(65534, 2, 16) == -4``.
    """
    return _tick_delta(int(now), int(prev), _modulus(bits))


def _modulus(bits: int) -> int:
    m = _MODULUS.get(bits)
    if m is None:
        raise ValueError(f"counter bits must be 16 or 32, got {bits!r}")
    return m


def _tick_delta(now: int, prev: int, m: int) -> int:
    d = (now - prev) % m
    return d - m if d >= (m >> 1) else d


def increment_to_motion(geometry: Geometry, d_ticks_right: float,
                        d_ticks_left: float) -> tuple[float, float]:
    """Distance of the axle midpoint ds [m] and heading change dth [rad] for tick increments."""
    k = math.pi / geometry.ticks_per_rev  # (2 pi / tpr) * (1/2): ticks -> radius-free distance
    s_r = geometry.d_right * k * d_ticks_right
    s_l = geometry.d_left * k * d_ticks_left
    return 0.5 * (s_r + s_l), (s_r - s_l) / geometry.wheelbase


def pose_update(pose: tuple[Real, Real, Real], ds: Real, dth: Real, *, method: str = "arc",
                ops: Ops = SCALAR) -> tuple[Real, Real, Real]:
    """Advance (x, y, theta) by a midpoint distance ds [m] and heading change dth [rad].

    ``method="arc"`` (default) is exact for a constant-curvature motion; ``"euler"`` is (3.3).
    One chair: floats (``ops=SCALAR``, the default); a batch: ``pose`` is three arrays of the
    batch shape and ``ops=BATCH`` (:mod:`chairpilot.runtime.numerics`), with the same bits per chair.
    """
    x, y, th = pose
    if method == "arc":
        half = 0.5 * dth
        c = ds * sinc(half, ops)
        a = th + half
        return (x + c * ops.cos(a), y + c * ops.sin(a), th + dth)
    if method == "euler":
        return (x + ds * ops.cos(th), y + ds * ops.sin(th), th + dth)
    raise ValueError(f"odometry method must be one of {METHODS}, got {method!r}")


def odometry_step(geometry: Geometry, state: OdometryState, ticks_right: int, ticks_left: int,
                  dt: float, *, method: str = "arc") -> tuple[OdometryState, float, float]:
    """Integrate one encoder frame.

    Parameters
    ----------
    geometry : Geometry
        d_right, d_left, wheelbase [m], ticks_per_rev, counter_bits.
    state : OdometryState
        The previous state (from :func:`odometry_init` or an earlier step).
    ticks_right, ticks_left : int
        Raw (wrapping) encoder counters of this frame.
    dt : float
        Time since the previous frame [s], > 0.
    method : {"arc", "euler"}
        Pose update; "arc" (exact constant curvature) is the default, "euler" is the paper's (3.3).

    Returns
    -------
    (OdometryState, v, w)
        The new state and the measured body velocities over the period, v [m/s] and w [rad/s].
        On the first frame (no previous counters) the pose is unchanged and v = w = 0.
    """
    if not dt > 0.0:
        raise ValueError(f"odometry dt must be > 0 s, got {dt!r}")
    x, y, th, prev_right, prev_left = state
    now_right, now_left = int(ticks_right), int(ticks_left)
    if prev_right is None or prev_left is None:
        return OdometryState(x, y, th, now_right, now_left), 0.0, 0.0
    m = _modulus(geometry.counter_bits)
    ds, dth = increment_to_motion(geometry, _tick_delta(now_right, prev_right, m),
                                  _tick_delta(now_left, prev_left, m))
    x, y, th = pose_update((x, y, th), ds, dth, method=method)
    return OdometryState(x, y, th, now_right, now_left), ds / dt, dth / dt


def odometry_rebase(state: OdometryState, ticks_right: int, ticks_left: int) -> OdometryState:
    """The same pose with new reference counters: the increment up to this frame is discarded.

    Used for a frame whose increment is implausible (S3: an encoder jump, a bit flip): the next
    increment is measured from this frame's counters, so the jump is never integrated.
    """
    return OdometryState(state.x, state.y, state.theta, int(ticks_right), int(ticks_left))


def wheel_rates_to_body(geometry: Geometry, w_right, w_left):
    """(3.1): wheel angular rates [rad/s] -> (v [m/s], w [rad/s]); scalars or numpy arrays."""
    ur = geometry.d_right * np.asarray(w_right, dtype=float)
    ul = geometry.d_left * np.asarray(w_left, dtype=float)
    v = (ur + ul) / 4.0
    w = (ur - ul) / (2.0 * geometry.wheelbase)
    if v.ndim == 0:
        return float(v), float(w)
    return v, w


def body_to_wheel_rates(geometry: Geometry, v, w):
    """Inverse of (3.1): (v [m/s], w [rad/s]) -> wheel angular rates (w_right, w_left) [rad/s]."""
    v = np.asarray(v, dtype=float)
    w = np.asarray(w, dtype=float)
    half_b = 0.5 * geometry.wheelbase
    wr = 2.0 * (v + half_b * w) / geometry.d_right
    wl = 2.0 * (v - half_b * w) / geometry.d_left
    if wr.ndim == 0:
        return float(wr), float(wl)
    return wr, wl
