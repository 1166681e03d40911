"""Metrics of shared control and obstacle safety, from the TRUE pose (S14).

* ``collisions``: how many times the footprint came to touch an obstacle of the world (a run of
  periods in contact counts once); ``collision`` is true when there was any;
* ``min_obstacle_clearance_m``: the smallest distance between the footprint and an obstacle
  over the run (0 on contact; null without obstacles);
* ``monitor_stops``, ``monitor_slowdowns``: how many times the collision monitor started to stop
  or to slow the chair while it was running (from the log's ``monitor`` column);
* ``user_command_scale_mean``: the mean factor the monitor applied to the user's command while
  the user asked for motion (``assist``; null when the user never did).

numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .metrics import _seg_seg, footprint_corners
from .trajectory import Footprint
from .world import World, point_in_polygon

__all__ = ["obstacle_clearance", "contact_count", "SharedMetricsStream", "shared_metrics"]

_CHUNK = 512  # poses per block of the footprint-to-edge distances


def obstacle_clearance(poses: np.ndarray, world: World, footprint: Footprint = Footprint()
                       ) -> np.ndarray:
    """Distance [m] between the footprint at each pose (N, 3) and the nearest obstacle (0 on
    contact: an edge crossing, an obstacle inside the footprint, or the footprint inside an
    obstacle); inf without obstacles."""
    q = np.asarray(poses, dtype=float).reshape(-1, 3)
    seg = world.segments()
    out = np.full(len(q), np.inf)
    if seg.size == 0 or len(q) == 0:
        return out
    c, d = seg[None, None, :, 0, :], seg[None, None, :, 1, :]
    for i in range(0, len(q), _CHUNK):
        corners = footprint_corners(q[i:i + _CHUNK], footprint)  # (n, 4, 2)
        a = corners[:, :, None, :]
        b = np.roll(corners, -1, axis=1)[:, :, None, :]
        out[i:i + _CHUNK] = _seg_seg(a, b, c, d).min(axis=(1, 2))
    # containment, where no edge crosses: an obstacle vertex inside the footprint, or a
    # footprint corner inside an obstacle
    body = footprint.corners_body()
    x0, x1, y0, y1 = body[0, 0], body[1, 0], body[0, 1], body[2, 1]
    verts = seg[:, 0, :]
    for k in np.flatnonzero(out > 0.0):
        x, y, th = q[k]
        cs, sn = math.cos(th), math.sin(th)
        dx, dy = verts[:, 0] - x, verts[:, 1] - y
        bx, by = cs * dx + sn * dy, cs * dy - sn * dx
        if np.any((bx >= x0) & (bx <= x1) & (by >= y0) & (by <= y1)):
            out[k] = 0.0
            continue
        px, py = x + cs * x0 - sn * y0, y + sn * x0 + cs * y0  # one corner suffices
        if any(point_in_polygon(px, py, o.polygon) for o in world.obstacles):
            out[k] = 0.0
    return out


def contact_count(clearance: np.ndarray) -> int:
    """How many runs of contact (clearance 0) there are."""
    touch = np.asarray(clearance) <= 0.0
    return int(np.count_nonzero(touch[1:] & ~touch[:-1]) + (1 if touch.size and touch[0] else 0))


class SharedMetricsStream:
    """The shared-control keys of :func:`shared_metrics`, accumulated period by period (memory
    independent of the run's length, D3): :meth:`add` each loop record with the true pose, then
    :meth:`result`."""

    def __init__(self, world: World | None, *, mode: str,
                 footprint: Footprint = Footprint()) -> None:
        self.world, self.mode, self.footprint = world, mode, footprint
        self._poses: list[tuple[float, float, float]] = []
        self._min_clearance = math.inf
        self._contacts = 0
        self._touching = False
        self._stopping = self._slowing = False
        self._stops = self._slowdowns = 0
        self._scale_sum, self._scale_n = 0.0, 0

    def add(self, rec: Any, pose: Any) -> None:
        """One period: the loop's record (mode, monitor, monitor_scale, v_user, w_user) and the
        chair's true pose (x, y, theta)."""
        running = rec.mode == "running"
        stopping, slowing = running and rec.monitor == "stop", running and rec.monitor == "slowdown"
        self._stops += stopping and not self._stopping
        self._slowdowns += slowing and not self._slowing
        self._stopping, self._slowing = stopping, slowing
        if running and (abs(rec.v_user) > 1e-3 or abs(rec.w_user) > 1e-3):
            self._scale_sum += float(rec.monitor_scale)
            self._scale_n += 1
        if self.world is not None:
            self._poses.append((float(pose[0]), float(pose[1]), float(pose[2])))
            if len(self._poses) >= _CHUNK:
                self._flush()

    def _flush(self) -> None:
        if not self._poses or self.world is None:
            return
        clr = obstacle_clearance(np.asarray(self._poses), self.world, self.footprint)
        self._poses.clear()
        touch = clr <= 0.0
        self._contacts += int(np.count_nonzero(touch[1:] & ~touch[:-1])) + int(
            bool(touch[0]) and not self._touching)
        self._touching = bool(touch[-1])
        self._min_clearance = min(self._min_clearance, float(np.min(clr)))

    def result(self) -> dict:
        """The metrics' shared-control keys (see the module docstring)."""
        out: dict[str, Any] = {"drive_mode": self.mode}
        if self.world is not None:
            self._flush()
            out.update(collisions=self._contacts, collision=self._contacts > 0,
                       min_obstacle_clearance_m=(self._min_clearance
                                                 if math.isfinite(self._min_clearance) else None))
        out["monitor_stops"] = self._stops
        out["monitor_slowdowns"] = self._slowdowns
        if self.mode == "assist":
            out["user_command_scale_mean"] = (self._scale_sum / self._scale_n
                                              if self._scale_n else None)
        return out


def shared_metrics(records: Sequence[Any], poses: np.ndarray, world: World | None, *,
                   mode: str, footprint: Footprint = Footprint()) -> dict:
    """The metrics document's shared-control keys from the loop's records (StepRecord: mode,
    monitor, monitor_scale, v_user, w_user) and the true poses (N, 3)."""
    stream = SharedMetricsStream(world, mode=mode, footprint=footprint)
    for rec, pose in zip(records, np.asarray(poses, dtype=float).reshape(-1, 3)):
        stream.add(rec, pose)
    return stream.result()
