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

__all__ = ["obstacle_clearance", "contact_count", "shared_metrics"]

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


def _starts(flags: np.ndarray) -> int:
    return int(np.count_nonzero(flags[1:] & ~flags[:-1]) + (1 if flags.size and flags[0] else 0))


def shared_metrics(records: Sequence[Any], poses: np.ndarray, world: World | None, *,
                   mode: str, footprint: Footprint = Footprint()) -> dict:
    """The metrics document's shared-control keys from the loop's records (StepRecord: mode,
    monitor, monitor_scale, v_user, w_user) and the true poses (N, 3)."""
    out: dict[str, Any] = {"drive_mode": mode}
    if world is not None:
        clr = obstacle_clearance(poses, world, footprint)
        n = contact_count(clr)
        out.update(collisions=n, collision=n > 0,
                   min_obstacle_clearance_m=float(np.min(clr)) if clr.size and np.isfinite(
                       np.min(clr)) else None)
    running = np.array([r.mode == "running" for r in records], dtype=bool)
    action = np.array([r.monitor for r in records])
    out["monitor_stops"] = _starts(running & (action == "stop"))
    out["monitor_slowdowns"] = _starts(running & (action == "slowdown"))
    if mode == "assist":
        asked = running & np.array([abs(r.v_user) > 1e-3 or abs(r.w_user) > 1e-3
                                    for r in records], dtype=bool)
        scale = np.array([r.monitor_scale for r in records], dtype=float)
        out["user_command_scale_mean"] = float(np.mean(scale[asked])) if asked.any() else None
    return out
