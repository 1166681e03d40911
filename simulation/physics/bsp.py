"""The bidirectional square (UMBmark) on the physics chair: ``chairpilot bsp --backend physics``.

The procedure of :mod:`chairpilot.simulation.bsp` -- legs between odometric waypoints, quarter turns on the
spot, the odometry with the NOMINAL geometry -- driven through the :class:`PhysicsChair`
backend: each period the controller's (v, omega) become the chair's inputs through the inverse
of the plant's DC gain, the chair's own velocity loop and the physics move it, and the encoders
it reports feed the odometry. A real chair lags its commands (here the first-order set-point
loop of ``[motors] bandwidth``), so every leg and turn ends with a settling phase, as a careful
operator does: a slow proportional approach (:data:`CREEP_GAIN`, at most :data:`CREEP_SPEED`),
forwards or backwards, until the odometry is within the tolerance of the waypoint (heading) and
the chair has stood still for :data:`REST_S`. The odometric path is then the square the
calibration models (:func:`chairpilot.design.calibration.square.predict_return`), and the TRUE geometry -- the
physics chair's wheel radii and track -- shows in where the chair really returns.

Each run starts from rest at the origin on a flat floor (a fresh chair per run); the return
position is the chair's true axle midpoint in the start frame.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from chairpilot.hw_io.base import Command
from chairpilot.hw_io.errors import HardwareError
from chairpilot.runtime.model import ChairModel, Geometry
from chairpilot.runtime.numerics import wrap_angle
from chairpilot.runtime.odometry import odometry_init, odometry_step

from ..bsp import BspResult, BspRun
from .chair import PhysicsChair, dc_gain

__all__ = ["bidirectional_square_physics", "drive_square_physics", "physical_true_geometry",
           "CREEP_GAIN", "CREEP_SPEED", "REST_S"]

#: [1/s] the settling phase's speed per metre (or rate per radian) still to go
CREEP_GAIN = 0.5
#: [m/s] the settling phase's largest speed (its turn rate: this over half the track)
CREEP_SPEED = 0.05
#: [s] the chair must stand still this long before the next leg or turn
REST_S = 0.4
_REST_TICKS = 1  # a wheel that moved at most this many ticks in a period stands still


def physical_true_geometry(model: ChairModel) -> Geometry:
    """The physics chair's TRUE odometry geometry: its wheels' diameters and track."""
    w = model.physical.wheels if model.physical is not None else None
    if w is None:
        return model.geometry
    g = model.geometry
    return Geometry(2 * w.radius_right, 2 * w.radius_left, w.track, g.ticks_per_rev,
                    g.counter_bits)


class _Drive:
    """The chair, its clock and the nominal odometry, one period per :meth:`step`."""

    def __init__(self, chair: PhysicsChair, nominal: Geometry, ts: float, max_steps: int):
        self.chair, self.nominal, self.ts = chair, nominal, ts
        self.inverse = np.linalg.inv(dc_gain(chair.plant))
        self.t = 0.0
        self.steps, self.max_steps = 0, max_steps
        chair.configure()
        chair.activate()
        m = chair.read(self.t, ts)
        self.odo = odometry_step(nominal, odometry_init(), m.ticks_right, m.ticks_left, ts)[0]
        self.last = (m.ticks_right, m.ticks_left)
        self.still = 0.0

    def step(self, v: float, w: float) -> None:
        u = self.inverse @ np.array([v, w])
        self.chair.write(self.t, self.ts, Command(float(u[0]), float(u[1]), True))
        self.t += self.ts
        m = self.chair.read(self.t, self.ts)
        if not m.valid:
            raise HardwareError(f"bsp: the physics chair stopped: {self.chair.fault_reason}")
        self.odo = odometry_step(self.nominal, self.odo, m.ticks_right, m.ticks_left,
                                 self.ts)[0]
        mod = 1 << self.nominal.counter_bits
        moved = max(abs(((a - b + mod // 2) % mod) - mod // 2)
                    for a, b in zip((m.ticks_right, m.ticks_left), self.last))
        self.last = (m.ticks_right, m.ticks_left)
        self.still = self.still + self.ts if moved <= _REST_TICKS else 0.0
        self.steps += 1
        if self.steps > self.max_steps:
            raise HardwareError("bsp: the physics run did not finish (the chair did not settle)")


def drive_square_physics(chair: PhysicsChair, nominal: Geometry, *, direction: str,
                         side: float = 8.0, speed: float = 0.3, ts: float = 0.02,
                         accel: float = 0.3, turn_rate: float = 0.5,
                         angular_accel: float = 1.0, stop_tolerance: float = 0.003,
                         angle_tolerance: float = 0.001) -> BspRun:
    """One square on the physics chair (see the module docstring); a fresh chair per run."""
    if direction not in ("cw", "ccw"):
        raise HardwareError(f"bsp: unknown direction {direction!r} (expected cw or ccw)")
    max_steps = int(20.0 * (4 * side / speed + 4 * math.pi / turn_rate + 40.0) / ts)
    d = _Drive(chair, nominal, ts, max_steps)
    turn = -0.5 * math.pi if direction == "cw" else 0.5 * math.pi
    half_track = 0.5 * nominal.wheelbase
    corner = np.zeros(2)
    heading = 0.0

    def steer(v: float, rel: np.ndarray, n: np.ndarray) -> float:
        lat = float(rel @ n)
        w = -2.0 * wrap_angle(d.odo.theta - heading) - 1.0 * lat * max(abs(v), 0.05)
        return max(-turn_rate, min(turn_rate, w))

    for _ in range(4):
        u = np.array([math.cos(heading), math.sin(heading)])
        n = np.array([-u[1], u[0]])
        v = 0.0
        while True:  # the leg's speed profile, as on the kinematic chair
            rel = np.array([d.odo.x, d.odo.y]) - corner
            rem = side - float(rel @ u)
            if rem <= stop_tolerance:
                break
            v = min(speed, v + accel * ts, math.sqrt(2.0 * accel * rem))
            d.step(v, steer(v, rel, n))
        while True:  # settle onto the waypoint
            rel = np.array([d.odo.x, d.odo.y]) - corner
            rem = side - float(rel @ u)
            if abs(rem) <= stop_tolerance and d.still >= REST_S:
                break
            v = max(-CREEP_SPEED, min(CREEP_SPEED, CREEP_GAIN * rem))
            if abs(rem) <= stop_tolerance:
                v = 0.0
            d.step(v, steer(v, rel, n))
        corner = corner + side * u
        heading += turn
        w = 0.0
        while True:  # the quarter turn's rate profile
            rem = heading - d.odo.theta
            if abs(rem) <= angle_tolerance:
                break
            mag = min(turn_rate, abs(w) + angular_accel * ts,
                      math.sqrt(2.0 * angular_accel * abs(rem)))
            w = math.copysign(mag, rem)
            d.step(0.0, w)
        while True:  # settle onto the heading
            rem = heading - d.odo.theta
            if abs(rem) <= angle_tolerance and d.still >= REST_S:
                break
            w = max(-CREEP_SPEED / half_track, min(CREEP_SPEED / half_track, CREEP_GAIN * rem))
            if abs(rem) <= angle_tolerance:
                w = 0.0
            d.step(0.0, w)
    x, y, th = chair.true_pose
    x0, y0, th0 = chair.initial_pose
    c, s = math.cos(th0), math.sin(th0)
    xs, ys = c * (x - x0) + s * (y - y0), -s * (x - x0) + c * (y - y0)
    chair.deactivate()
    return BspRun(direction, float(xs), float(ys), float(d.odo.x), float(d.odo.y),
                  float(th - th0), float(d.odo.theta), d.steps, None, None)


def bidirectional_square_physics(model: ChairModel, nominal: Geometry, *, side: float = 8.0,
                                 speed: float = 0.3, runs: int = 5, ts: float = 0.02,
                                 seed: int = 0,
                                 progress: Callable[[int, int], None] | None = None
                                 ) -> BspResult:
    """``runs`` CW then ``runs`` CCW squares on the physics chair of ``model`` (the physics
    is deterministic: the runs differ only as the chair settles differently)."""
    if isinstance(runs, bool) or not isinstance(runs, int) or not 1 <= runs <= 1000:
        raise HardwareError(f"bsp: runs = {runs!r} must be a whole number in [1, 1000]")
    out = []
    for i, direction in enumerate(["cw"] * runs + ["ccw"] * runs):
        chair = PhysicsChair.from_model(model, ts=ts, seed=seed + i)
        out.append(drive_square_physics(chair, nominal, direction=direction, side=side,
                                        speed=speed, ts=ts))
        if progress is not None:
            progress(i + 1, 2 * runs)
    return BspResult(tuple(out), physical_true_geometry(model), nominal, float(side),
                     float(speed), 0.0, int(seed))
