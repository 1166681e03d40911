"""The drive loops' lag: how far the chair's measured speed runs behind its target.

The drive loops (the velocity PIDs or the network, the compensator, the chair) follow a speed
target with a lag: a chair that decelerates with its reference reaches each speed later than
the reference does, so it covers more ground than the reference while the reference slows
down. At the end of a path that distance is an overshoot a chair that never reverses (S13)
cannot take back -- about ``v lag`` whatever the deceleration, minus what the tracker's
along-track gain recovers meanwhile.

:func:`drive_lag` measures that lag once, before a run, on the design's own drive loops and
nominal plant (learning frozen, exact zero-order-hold sampling, the measurement one period
old as the loop's odometry gives it): the target makes the reference's motion in v (a ramp
up, a long cruise so that slow modes settle, the ramp down to rest), and the lag is the
distance the chair covers beyond the target from the start of the ramp down until it first
stands, over the cruising speed -- for a linear loop whose response does not undershoot, its
ramp lag ``integral of (1 - step response) dt``. The loop feeds the tracker the reference
speed that far ahead (:func:`chairpilot.runtime.loop.loop_step`): the chair's speed then keeps up with
the reference's, and it comes to rest at the end of its path instead of past it.

numpy only.

Example
-------
>>> from chairpilot.runtime.artefact import load_design                             # doctest: +SKIP
>>> from chairpilot.runtime.drive import drive_coeffs                             # doctest: +SKIP
>>> design = load_design("tests/data/drive/trained_design.json")          # doctest: +SKIP
>>> round(drive_lag(design, drive_coeffs(design, "pid", adapt=False)), 2)  # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import math

import numpy as np

from .drive import DriveCoeffs, drive_init, drive_step
from .lti import c2d_zoh, mimo_tf_to_ss
from .trajectory import Reference, Trajectory, speed_at

__all__ = ["drive_lag", "lead_reference", "LAG_MAX_S"]

#: [s] the longest lag taken as the drive's (a longer one is not a lag but a loop that does
#: not follow; the lead is then limited to it)
LAG_MAX_S = 1.0


#: lags measured so far, by the digest of what they depend on (a run's configuration is built
#: often -- every run of a fault matrix --, the measurement costs ~0.1 s)
_MEASURED: dict[str, float] = {}
_MEASURED_MAX = 64


def _digest(design, coeffs: DriveCoeffs, args: tuple) -> str:
    """What the lag depends on: the plant, the period, the limits, the drive coefficients."""
    h = hashlib.sha256(repr((design.ts, design.plant.entries, design.limits, args,
                             coeffs.controller)).encode())
    for a in (coeffs.u_max, coeffs.kp, coeffs.ki, coeffs.kd, coeffs.jacobian, *coeffs.hidden,
              *coeffs.output, *coeffs.input_scale, coeffs.comp_A, coeffs.comp_B,
              coeffs.comp_C, coeffs.comp_D, coeffs.comp_sign, coeffs.feedforward,
              coeffs.consts.rest, coeffs.consts.rest_speed):
        h.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return h.hexdigest()


def drive_lag(design, coeffs: DriveCoeffs, *, speed: float = 0.5, accel: float = 0.2,
              cruise_s: float = 10.0, tail_s: float = 3.0) -> float:
    """The stopping lag [s] of the v loop of ``coeffs`` on ``design``'s nominal plant.

    The target ramps up to ``speed`` [m/s] at ``accel`` [m/s^2] (the paper's square: 0.5 m/s
    at a quarter of a_max; limited to the design's v_max and a_max), cruises ``cruise_s``
    (the loops settle, slow modes too) and ramps down to rest; the lag is the distance the
    chair covers beyond the target's from the start of the ramp down until it first stands
    (or ``tail_s`` after the target did), over ``speed``: the overshoot of a chair that never
    reverses, per m/s. Returns 0 when the response is not finite; within [0,
    :data:`LAG_MAX_S`]. (Measured once per design and coefficients, then remembered.)
    """
    key = _digest(design, coeffs, (speed, accel, cruise_s, tail_s))
    if key not in _MEASURED:
        if len(_MEASURED) >= _MEASURED_MAX:
            _MEASURED.clear()
        _MEASURED[key] = _measure(design, coeffs, speed, accel, cruise_s, tail_s)
    return _MEASURED[key]


def _measure(design, coeffs: DriveCoeffs, speed: float, accel: float, cruise_s: float,
             tail_s: float) -> float:
    ts = float(design.ts)
    lim = design.limits
    speed = min(float(speed), 0.9 * lim.v_max)
    accel = min(float(accel), lim.a_max)
    ramp = speed / accel
    t = np.arange(0.0, 2.0 * ramp + cruise_s + tail_s, ts)
    down_from = ramp + cruise_s
    target = speed * (np.clip(t / ramp, 0.0, 1.0) - np.clip((t - down_from) / ramp, 0.0, 1.0))
    sys = c2d_zoh(mimo_tf_to_ss(design.plant.entries), ts)
    x = np.zeros(sys.A.shape[0])
    u_max = np.asarray(lim.u_max, dtype=float)
    state = drive_init(coeffs)
    measured = np.zeros(2)
    ahead = 0.0  # [m] the chair's distance beyond the target's since the ramp down began
    for k, r in enumerate(target):
        u, state = drive_step(coeffs, state, np.array([r, 0.0]), measured, learn=False)
        u = np.clip(np.asarray(u, dtype=float), -u_max, u_max)
        x = sys.A @ x + sys.B @ u
        y = sys.C @ x + sys.D @ u
        measured = np.asarray(y, dtype=float)  # read at the start of the next period
        if t[k] < down_from:
            continue
        if t[k] > down_from + ramp and float(y[0]) <= 0.0:
            break  # the chair stands: a chair that never reverses stays here
        ahead += (float(y[0]) - r) * ts
    lag = ahead / speed
    if not math.isfinite(lag):
        return 0.0
    return min(max(lag, 0.0), LAG_MAX_S)


def lead_reference(trajectory: Trajectory, lead_s: float, ref: Reference, ref_time: float
                   ) -> Reference:
    """The reference the tracker follows with a lead of ``lead_s`` [s]: ``ref`` (the
    reference at ``ref_time`` [s]) with its speed v_r the lower of now and ``lead_s`` ahead
    (the drive loops' lag: where the reference slows down the chair's speed then keeps up
    with it, and the chair comes to rest at the end of the path, not past it). The lead only
    ever lowers the speed fed forward (a speed-up is followed as it comes), and it stops at
    the reference's last speed: it never adds a stop to a reference that ends moving. The
    pose and w_r are not moved. What the loop and the batched engine feed their trackers.
    """
    if lead_s <= 0.0 or ref_time >= trajectory.duration:
        return ref
    ahead = ref_time + lead_s
    v = speed_at(trajectory, ahead) if ahead < trajectory.duration else float(trajectory.v[-1])
    if ref.v < 0.0 or not v < ref.v:
        return ref
    return Reference(ref.x, ref.y, ref.theta, v, ref.w)  # (not _replace: slower)
