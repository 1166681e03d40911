"""A simulated 2D lidar: rays cast from the chair's true pose against the world's obstacles.

:func:`cast` intersects every beam with every obstacle edge of a world
(:meth:`chairpilot.runtime.world.World.segments`) at once (numpy, (beams x edges)) and returns the nearest
hit per beam (inf: nothing within range). :class:`Lidar` adds the sensor: 360 beams at 1 deg by
default, range 8 m, a scan every 1/rate_hz s (10-40 Hz), seeded Gaussian range noise.
:class:`LidarChair` puts one on a backend (the simulated chair): the backend's ``scan()`` -- the
interface the loop reads (:class:`chairpilot.runtime.collision.Scan`, in the chair frame) -- returns the
newest scan, taken at the chair's true pose when ``read`` reached its time.

Example
-------
>>> from chairpilot.runtime.world import parse_world
>>> w = parse_world('[[obstacle]]\\npolygon = [[2, -1], [3, -1], [3, 1], [2, 1]]')
>>> r = cast(w.segments(), (0.0, 0.0, 0.0), np.radians([0.0, 90.0]), range_max=8.0)
>>> float(r[0]), bool(np.isinf(r[1]))
(2.0, True)
"""

from __future__ import annotations

import math

import numpy as np

from chairpilot.runtime.collision import Scan
from chairpilot.runtime.world import World

__all__ = ["cast", "ScanSensor", "Lidar", "LidarChair", "RATE_RANGE_HZ"]

RATE_RANGE_HZ = (10.0, 40.0)


def cast(segments: np.ndarray, pose: tuple[float, float, float], angles: np.ndarray, *,
         range_max: float) -> np.ndarray:
    """The distance [m] along each beam (``angles`` [rad] in the chair frame) from the chair at
    ``pose`` (x, y, theta) to the nearest of ``segments`` (M, 2, 2); inf beyond ``range_max``."""
    x, y, th = pose
    a = np.asarray(angles, dtype=float) + th
    dx, dy = np.cos(a)[:, None], np.sin(a)[:, None]  # (N, 1)
    seg = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
    if seg.size == 0:
        return np.full(a.shape, np.inf)
    ax, ay = seg[None, :, 0, 0] - x, seg[None, :, 0, 1] - y  # (1, M)
    ex, ey = seg[None, :, 1, 0] - seg[None, :, 0, 0], seg[None, :, 1, 1] - seg[None, :, 0, 1]
    den = dx * ey - dy * ex  # (N, M)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ax * ey - ay * ex) / den  # along the beam
        u = (ax * dy - ay * dx) / den  # along the segment
    hit = (np.abs(den) > 1e-12) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0) & (t <= range_max)
    return np.where(hit, t, np.inf).min(axis=1)


class ScanSensor:
    """What every simulated 2D lidar shares: ``beams`` over 360 deg, ``range_max`` [m], one scan
    every 1 / ``rate_hz`` s (10-40 Hz), Gaussian range noise of ``noise_m`` [m] (seeded); a
    sensor casts its beams in ``measure``."""

    def __init__(self, *, beams: int = 360, range_max: float = 8.0, rate_hz: float = 20.0,
                 noise_m: float = 0.01, seed: int = 0):
        lo, hi = RATE_RANGE_HZ
        if not lo <= rate_hz <= hi:
            raise ValueError(f"lidar rate {rate_hz!r} Hz is outside [{lo:g}, {hi:g}]")
        self.angles = np.linspace(0.0, 2.0 * math.pi, beams, endpoint=False)
        self.angles.setflags(write=False)
        self.range_max = float(range_max)
        self.period = 1.0 / float(rate_hz)
        self.noise_m = float(noise_m)
        self.rng = np.random.default_rng(seed)

    def scan(self, t: float, ranges: np.ndarray) -> Scan:
        """The scan of the cast ``ranges`` [m] at time ``t`` [s], the noise added."""
        if self.noise_m > 0.0:
            ranges = ranges + self.rng.normal(0.0, self.noise_m, ranges.shape)
        return Scan(t=float(t), ranges=ranges, angles=self.angles)


class Lidar(ScanSensor):
    """A 2D lidar at the axle centre over the world's 2D map (see :class:`ScanSensor`)."""

    def __init__(self, world: World, **sensor):
        super().__init__(**sensor)
        self.segments = world.segments()

    def measure(self, t: float, pose: tuple[float, float, float]) -> Scan:
        """One scan at time ``t`` [s] from ``pose`` (ground truth)."""
        return self.scan(t, cast(self.segments, pose, self.angles, range_max=self.range_max))


class LidarChair:
    """A backend with a :class:`Lidar` on it: ``scan()`` returns the newest scan, taken at the
    true pose (``backend.true_pose``) when ``read`` reached a multiple of the lidar's period.
    Everything else is the backend's."""

    def __init__(self, backend, lidar: Lidar):
        self._backend = backend
        self.lidar = lidar
        self._next = 0.0
        self._scan: Scan | None = None

    def configure(self) -> None:
        self._backend.configure()

    def activate(self) -> None:
        self._backend.activate()

    def read(self, t: float, dt: float):
        m = self._backend.read(t, dt)
        if t >= self._next - 1e-9:
            self._scan = self.lidar.measure(t, self._backend.true_pose)
            self._next = t + self.lidar.period
        return m

    def write(self, t: float, dt: float, command) -> None:
        self._backend.write(t, dt, command)

    def deactivate(self) -> None:
        self._backend.deactivate()

    def scan(self) -> Scan | None:
        """The newest scan (None before the first read)."""
        return self._scan

    def __getattr__(self, name: str):  # true_pose, stats, close, ...
        return getattr(self._backend, name)
