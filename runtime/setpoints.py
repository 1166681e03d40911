"""Set-points within the chair (SAFETY S12): the last guard between the drive level and a device.

Every command the loop writes passes :func:`clamp_setpoints` after the drive level and the
supervisor's gate: the rim speeds the command asks of the two wheels never exceed the chair's
``wheel_speed_max`` nor the device's own velocity limit. The map from the chair inputs
(u1, u2) to the rim speeds (right, left) is linear -- a :class:`SetpointMap`:

* a velocity device (ODrive, WHILL in velocity mode) declares it from its own wiring
  (``setpoint_map(geometry, limits)`` on the backend, e.g. ``vel_per_u``, gear and wheel
  diameters) together with its velocity limit;
* any other backend (the simulated chair, a serial motor controller) gets
  :func:`plant_setpoint_map`: the rim speeds the design's plant settles at for the command,
  ``G(0) u`` -> (v, w) -> v +- w b / 2.

A command beyond the limit is scaled down as a whole (both inputs by the same factor), so the
ratio of the wheel speeds -- the curvature the tracker asked for -- is kept; the loop logs the
period as ``setpoint_clamped`` (docs/log.md). A device that reports an axis error or leaves
closed-loop control (``disarmed`` on the backend) gets zero set-points from that period on
(:func:`chairpilot.runtime.loop.loop_step`'s ``disarmed``): a drive that keeps its last set-point must never
be handed a non-zero one while disarmed.

Only the standard library.

Example
-------
>>> m = SetpointMap(rim=((1.0, 1.0), (1.0, -1.0)), limit_mps=1.6, source="doc")
>>> u1, u2, clamped = clamp_setpoints(m, 1.0, 1.2)
>>> round(u1, 4), round(u2, 4), clamped
(0.7273, 0.8727, True)
>>> clamp_setpoints(m, 0.5, 0.1)
(0.5, 0.1, False)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .errors import ChairpilotError
from .model import Geometry, Limits, Plant

__all__ = ["SetpointMap", "clamp_setpoints", "rim_speeds", "plant_setpoint_map"]


@dataclass(frozen=True, slots=True)
class SetpointMap:
    """The rim speeds a command asks for, and their limit.

    Attributes
    ----------
    rim : ((a, b), (c, d))
        rim speed right = a u1 + b u2, left = c u1 + d u2 [m/s per unit of u]
    limit_mps : float
        the largest rim speed either wheel may be asked for [m/s]: the smaller of the chair's
        ``wheel_speed_max`` and the device's own velocity limit
    source : str
        where the map comes from (for messages: "plant DC gain", "ODrive vel_per_u", ...)
    """

    rim: tuple[tuple[float, float], tuple[float, float]]
    limit_mps: float
    source: str = ""

    def __post_init__(self) -> None:
        values = [x for row in self.rim for x in row]
        if len(self.rim) != 2 or len(values) != 4 or not all(math.isfinite(x) for x in values):
            raise ChairpilotError(f"set-point map ({self.source}): rim must be a finite 2x2 "
                                  f"matrix, got {self.rim!r}")
        if not (math.isfinite(self.limit_mps) and self.limit_mps > 0.0):
            raise ChairpilotError(f"set-point map ({self.source}): limit_mps = "
                                  f"{self.limit_mps!r} must be a positive number [m/s]")


def rim_speeds(m: SetpointMap, u1: float, u2: float) -> tuple[float, float]:
    """The rim speeds (right, left) [m/s] the command (u1, u2) asks for."""
    (a, b), (c, d) = m.rim
    return a * u1 + b * u2, c * u1 + d * u2


def clamp_setpoints(m: SetpointMap, u1: float, u2: float) -> tuple[float, float, bool]:
    """(u1, u2) scaled down as a whole so that neither rim speed exceeds ``m.limit_mps``.

    Returns ``(u1, u2, clamped)``; a non-finite command is returned unchanged (the gate before
    has already replaced it, S3).
    """
    right, left = rim_speeds(m, u1, u2)
    peak = max(abs(right), abs(left))
    if not peak > m.limit_mps:  # (NaN: not clamped here)
        return u1, u2, False
    s = m.limit_mps / peak
    return u1 * s, u2 * s, True


def plant_setpoint_map(plant: Plant, geometry: Geometry, limits: Limits) -> SetpointMap | None:
    """The rim speeds the plant settles at for a constant command: ``G(0)``, then v +- w b/2.

    None when the plant has no finite DC gain (an integrating input: no static map).
    """
    try:
        g = [[float(e.dcgain()) for e in row] for row in plant.entries]
    except (ZeroDivisionError, FloatingPointError, ValueError):
        return None
    if not all(math.isfinite(x) for row in g for x in row):
        return None
    h = 0.5 * geometry.wheelbase
    rim = ((g[0][0] + h * g[1][0], g[0][1] + h * g[1][1]),
           (g[0][0] - h * g[1][0], g[0][1] - h * g[1][1]))
    return SetpointMap(rim=rim, limit_mps=float(limits.wheel_speed_max),
                       source="the design's plant at rest (DC gain)")
