"""The physics chair's 2D lidar: MuJoCo's own ray casting over the world's obstacles.

:class:`Rangefinder` is the sensor of :class:`chairpilot.simulation.lidar.Lidar` on the physics
chair (:class:`chairpilot.simulation.physics.chair.PhysicsChair`): the same beams, range, rate and
seeded range noise, but each beam is cast by MuJoCo (``mj_multiRay``) from a point
``height_m`` above the floor over the drive axle's centre, in the chassis' own plane -- it
pitches and rolls with the chassis, as a lidar bolted to the chair does on a ramp -- against
the geoms of the world's obstacles (:data:`chairpilot.simulation.physics.mjcf.OBSTACLE_GROUP`).
The floor, ramps, thresholds and the chair itself are not seen, and neither is an obstacle
lower than the beam plane: what a 2D lidar at that height sees.

``measure(t, pose)`` has :class:`chairpilot.simulation.lidar.Lidar`'s signature, so
:class:`chairpilot.simulation.lidar.LidarChair` puts it on the physics backend as the backend's
``scan()``; ``pose`` is ignored (the physics knows where the chair is).

``mujoco`` is imported by the chair (the ``physics`` extra), not here.
"""

from __future__ import annotations

import math

import numpy as np

from chairpilot.runtime.collision import Scan

from ..lidar import ScanSensor
from .mjcf import OBSTACLE_GROUP

__all__ = ["Rangefinder", "LIDAR_HEIGHT_M"]

#: [m] the beam plane above the floor (over the drive axle's centre)
LIDAR_HEIGHT_M = 0.3


class Rangefinder(ScanSensor):
    """A 2D lidar on ``chair`` (a :class:`~chairpilot.simulation.physics.chair.PhysicsChair`),
    its beam plane ``height_m`` above the floor (the sensor's other keywords: see
    :class:`chairpilot.simulation.lidar.ScanSensor`)."""

    def __init__(self, chair, *, height_m: float = LIDAR_HEIGHT_M, **sensor):
        super().__init__(**sensor)
        if not (math.isfinite(height_m) and height_m > 0.0):
            raise ValueError(f"lidar height {height_m!r} m must be positive")
        self.chair = chair
        beams = self.angles.size
        # the beams in the chassis frame (x forward, y left); the origin's height in that frame
        # (its origin is the drive axle's centre, a wheel radius above the floor)
        self._local = np.column_stack([np.cos(self.angles), np.sin(self.angles),
                                       np.zeros(beams)])
        wheels = chair.physical.wheels
        self._z = float(height_m) - 0.5 * (wheels.radius_right + wheels.radius_left)
        groups = np.zeros(6, dtype=np.uint8)
        groups[OBSTACLE_GROUP] = 1
        self._groups = groups
        self._dist = np.empty(beams)
        self._geom = np.empty(beams, dtype=np.int32)

    def measure(self, t: float, pose=None) -> Scan:
        """One scan at time ``t`` [s] from where the physics has the chair now."""
        mj, m, d = self.chair._mj, self.chair._m, self.chair._d
        body = self.chair._chassis
        R = np.asarray(d.xmat[body], dtype=float).reshape(3, 3)
        origin = np.asarray(d.xpos[body], dtype=float) + R[:, 2] * self._z
        vec = (self._local @ R.T).ravel()
        mj.mj_multiRay(m, d, origin, vec, self._groups, 1, -1, self._geom, self._dist, None,
                       self._local.shape[0], self.range_max)
        r = np.where((self._geom >= 0) & (self._dist >= 0.0) & (self._dist <= self.range_max),
                     self._dist, np.inf)
        return self.scan(t, r)
