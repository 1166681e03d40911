"""Path-following metrics from the TRUE pose of the (simulated) chair, never from odometry.

SPEC sections 8 and 11. :func:`evaluate` returns the metrics document (a dict of JSON numbers):

* ``completed`` (bool): the chair came to rest within ``goal_tolerance_m`` of the end of the
  reference, did not touch the door frame (door task) and no fault stopped it;
* ``rms_cross_track_m``, ``max_cross_track_m``: distance of the true axle midpoint to the
  reference *path* polyline (the lateral error, whatever the timing). The path's first and last
  segments are extended by :data:`END_EXTENSION` so that running past the end point (an
  along-track error) is not counted as lateral error; it is reported as ``end_overshoot_m``,
  the largest distance travelled beyond the end point along the final direction;
* ``rms_heading_error_rad``, ``max_heading_error_rad``: |theta - theta_r(t)|, wrapped;
* ``final_position_error_m``, ``final_heading_error_rad``: the last true pose against the
  reference's end pose;
* door task: ``min_door_clearance_m``, the smallest distance between the chair's footprint
  rectangle and the door frame (the wall x = wall_x outside the opening, as two segments ending
  at the door posts); 0 on contact, and ``door_contact`` is then true;
* faults (when a fault time is given): ``fault_time_s`` (when it was injected), and, measured
  from that instant, ``fault_detected_s`` (until the supervisor flagged it; None if never),
  ``stopped_s`` (until the true speed fell below ``stop_speed_mps`` for good; None if never),
  ``max_speed_after_fault_mps``.

numpy only.
"""

from __future__ import annotations

import math

import numpy as np

from .trajectory import Door, Footprint, Trajectory

__all__ = ["point_to_polyline", "footprint_corners", "door_segments", "door_clearance",
           "extended_path", "evaluate", "STOP_SPEED", "GOAL_TOLERANCE", "WALL_HALF_LENGTH",
           "END_EXTENSION"]

STOP_SPEED = 0.02  # [m/s] "stopped" (SAFETY.md S2)
GOAL_TOLERANCE = 0.10  # [m]
WALL_HALF_LENGTH = 100.0  # [m] the wall's extent either side of the door (long enough)
END_EXTENSION = 2.0  # [m] straight extension of the path's ends for the lateral error


def _end_direction(poly: np.ndarray, end: int) -> np.ndarray | None:
    """Unit direction of the path at its start (end=0) or end (end=-1); None if degenerate."""
    pts = poly if end == -1 else poly[::-1]
    for k in range(len(pts) - 2, -1, -1):
        d = pts[-1] - pts[k]
        n = float(np.hypot(*d))
        if n > 1e-9:
            return d / n if end == -1 else -d / n
    return None


def extended_path(polyline: np.ndarray, extension: float = END_EXTENSION) -> np.ndarray:
    """The polyline with its first and last segments extended by ``extension`` [m]."""
    poly = np.asarray(polyline, dtype=float).reshape(-1, 2)
    if len(poly) < 2 or extension <= 0:
        return poly
    u0, u1 = _end_direction(poly, 0), _end_direction(poly, -1)
    head = [poly[0] - extension * u0] if u0 is not None else []
    tail = [poly[-1] + extension * u1] if u1 is not None else []
    return np.concatenate([np.array(head).reshape(-1, 2), poly, np.array(tail).reshape(-1, 2)])


def point_to_polyline(points: np.ndarray, polyline: np.ndarray, *, chunk: int = 256
                      ) -> np.ndarray:
    """Distance [m] from each point (N, 2) to a polyline (M, 2), M >= 1.

    Exact. Points are processed in chunks; for each chunk, only the segments whose bounding box
    comes within an upper bound of the chunk's distances (from a coarse subset of vertices) can
    hold a nearest point, so only those are searched.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    poly = np.asarray(polyline, dtype=float).reshape(-1, 2)
    if len(poly) == 1:
        return np.hypot(*(pts - poly[0]).T)
    ax, ay = poly[:-1, 0], poly[:-1, 1]
    bx, by = poly[1:, 0], poly[1:, 1]
    abx, aby = bx - ax, by - ay
    l2 = np.maximum(abx * abx + aby * aby, 1e-300)
    lo_x, hi_x = np.minimum(ax, bx), np.maximum(ax, bx)
    lo_y, hi_y = np.minimum(ay, by), np.maximum(ay, by)
    coarse = poly[:: max(1, len(poly) // 64)]
    out = np.empty(len(pts))
    for k in range(0, len(pts), chunk):
        p = pts[k:k + chunk]
        ub = np.sqrt(np.min((p[:, None, 0] - coarse[None, :, 0]) ** 2
                            + (p[:, None, 1] - coarse[None, :, 1]) ** 2, axis=1)).max()
        x0, x1 = p[:, 0].min() - ub, p[:, 0].max() + ub
        y0, y1 = p[:, 1].min() - ub, p[:, 1].max() + ub
        sel = np.nonzero((hi_x >= x0) & (lo_x <= x1) & (hi_y >= y0) & (lo_y <= y1))[0]
        px, py = p[:, 0:1], p[:, 1:2]
        sx, sy, sbx, sby = ax[sel], ay[sel], abx[sel], aby[sel]
        t = np.clip(((px - sx) * sbx + (py - sy) * sby) / l2[sel], 0.0, 1.0)
        dx, dy = px - sx - t * sbx, py - sy - t * sby
        out[k:k + chunk] = np.sqrt(np.min(dx * dx + dy * dy, axis=1))
    return out


def footprint_corners(poses: np.ndarray, footprint: Footprint = Footprint()) -> np.ndarray:
    """World corners (N, 4, 2) of the footprint at poses (N, 3) = (x, y, theta)."""
    q = np.asarray(poses, dtype=float).reshape(-1, 3)
    c, s = np.cos(q[:, 2]), np.sin(q[:, 2])
    body = footprint.corners_body()
    x = q[:, None, 0] + c[:, None] * body[None, :, 0] - s[:, None] * body[None, :, 1]
    y = q[:, None, 1] + s[:, None] * body[None, :, 0] + c[:, None] * body[None, :, 1]
    return np.stack([x, y], axis=-1)


def door_segments(door: Door) -> np.ndarray:
    """The door frame as two wall segments (2, 2, 2): [[lower end, post], [post, upper end]]."""
    lo, hi = door.posts
    X = door.wall_x
    return np.array([[[X, lo - WALL_HALF_LENGTH], [X, lo]],
                     [[X, hi], [X, hi + WALL_HALF_LENGTH]]])


def _point_seg(p, a, b):
    """Distance from points p (..., 2) to segments a-b (..., 2)."""
    ab = b - a
    l2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    t = np.clip(np.sum((p - a) * ab, axis=-1) / l2, 0.0, 1.0)
    d = p - (a + t[..., None] * ab)
    return np.sqrt(np.sum(d * d, axis=-1))


def _cross(o, a, b):
    return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - \
        (a[..., 1] - o[..., 1]) * (b[..., 0] - o[..., 0])


def _seg_seg(a, b, c, d):
    """Distance between segments a-b and c-d (broadcast over leading axes); 0 if they meet."""
    d1, d2 = _cross(c, d, a), _cross(c, d, b)
    d3, d4 = _cross(a, b, c), _cross(a, b, d)
    crossing = (d1 * d2 <= 0) & (d3 * d4 <= 0) & ~((d1 == 0) & (d2 == 0) & (d3 == 0) & (d4 == 0))
    dist = np.minimum(np.minimum(_point_seg(a, c, d), _point_seg(b, c, d)),
                      np.minimum(_point_seg(c, a, b), _point_seg(d, a, b)))
    return np.where(crossing, 0.0, dist)


def door_clearance(poses: np.ndarray, door: Door, footprint: Footprint = Footprint()
                   ) -> np.ndarray:
    """Distance [m] between the footprint at each pose (N, 3) and the door frame; 0 on contact.

    A wall segment meeting the rectangle (crossing an edge or lying inside it) counts as contact.
    """
    corners = footprint_corners(poses, footprint)  # (N, 4, 2)
    a = corners[:, :, None, :]
    b = np.roll(corners, -1, axis=1)[:, :, None, :]
    seg = door_segments(door)
    c, d = seg[None, None, :, 0, :], seg[None, None, :, 1, :]
    dist = _seg_seg(a, b, c, d).min(axis=(1, 2))  # (N,)
    # a post strictly inside the rectangle (cannot happen with long walls, kept for safety)
    for post in (seg[0, 1], seg[1, 0]):
        inside = np.all(_cross(corners, np.roll(corners, -1, axis=1), post[None, None, :]) > 0,
                        axis=1)
        dist = np.where(inside, 0.0, dist)
    return dist


def _wrap(a):
    return np.remainder(np.asarray(a) + np.pi, 2 * np.pi) - np.pi


def _reference_theta(traj: Trajectory, t: np.ndarray) -> np.ndarray:
    return np.interp(t, traj.t, traj.theta)


def evaluate(traj: Trajectory, *, t, x, y, theta, v=None, ref_time=None,
             fault_time_s: float | None = None,
             fault_detected_t: float | None = None, aborted: bool = False,
             stop_speed_mps: float = STOP_SPEED, goal_tolerance_m: float = GOAL_TOLERANCE
             ) -> dict:
    """Metrics of one run from the TRUE trajectory of the chair.

    Parameters
    ----------
    traj : Trajectory
        the reference that was followed.
    t, x, y, theta : array_like (N,)
        time [s] and the chair's TRUE pose [m, m, rad] at each step.
    v : array_like (N,), optional
        the chair's TRUE speed [m/s]; needed for ``stopped_s`` and the speed after a fault
        (if omitted it is differentiated from the positions).
    ref_time : array_like (N,), optional
        the trajectory time [s] of each step, when it differs from ``t`` (the loop pauses the
        path while arming or stopping); the heading error compares with theta_r(ref_time).
    fault_time_s : float, optional
        when a fault was injected [s]; adds the fault keys.
    fault_detected_t : float, optional
        absolute time [s] at which the runtime flagged the fault (None: never).
    aborted : bool
        the runtime stopped the run (fault, overrun fallback to stop, disconnect).

    Returns
    -------
    dict with the keys listed in the module docstring.
    """
    t = np.asarray(t, dtype=float)
    q = np.column_stack([np.asarray(x, float), np.asarray(y, float), np.asarray(theta, float)])
    if v is None:
        v = np.zeros(len(t))
        if len(t) > 1:
            v[1:] = np.hypot(np.diff(q[:, 0]), np.diff(q[:, 1])) / np.maximum(np.diff(t), 1e-12)
    v = np.abs(np.asarray(v, dtype=float))
    if len(t) == 0 or not (len(q) == len(t) == len(v)):
        raise ValueError(f"evaluate needs equally long, non-empty t, x, y, theta, v; got "
                         f"{len(t)}, {len(q)}, {len(v)} samples")
    finite = np.all(np.isfinite(q), axis=1)
    if not np.all(finite):
        raise ValueError("true pose contains NaN or Inf (the simulation diverged)")
    ct = point_to_polyline(q[:, :2], extended_path(traj.path_xy))
    u_end = _end_direction(np.asarray(traj.path_xy, float), -1)
    overshoot = 0.0
    if u_end is not None:
        along = (q[:, :2] - np.asarray(traj.path_xy[-1], float)) @ u_end
        near_end = point_to_polyline(q[:, :2], traj.path_xy[-1:]) <= END_EXTENSION
        overshoot = float(np.max(np.where(near_end, along, 0.0), initial=0.0))
    rt = t if ref_time is None else np.asarray(ref_time, dtype=float)
    he = np.abs(_wrap(q[:, 2] - _reference_theta(traj, rt)))
    xe, ye, the = traj.end_pose
    final_err = float(math.hypot(q[-1, 0] - xe, q[-1, 1] - ye))
    out: dict = {
        "path": traj.name,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "rms_cross_track_m": float(np.sqrt(np.mean(ct**2))),
        "max_cross_track_m": float(np.max(ct)),
        "rms_heading_error_rad": float(np.sqrt(np.mean(he**2))),
        "max_heading_error_rad": float(np.max(he)),
        "final_position_error_m": final_err,
        "end_overshoot_m": max(overshoot, 0.0),
        "final_heading_error_rad": float(abs(_wrap(q[-1, 2] - the))),
        "final_speed_mps": float(v[-1]),
    }
    contact = False
    if traj.door is not None:
        near = np.abs(q[:, 0] - traj.door.wall_x) <= traj.footprint.length + 0.5
        if np.any(near):
            clr = door_clearance(q[near], traj.door, traj.footprint)
            out["min_door_clearance_m"] = float(np.min(clr))
            contact = bool(np.min(clr) <= 0.0)
        else:  # never reached the wall
            out["min_door_clearance_m"] = float(np.min(door_clearance(q, traj.door,
                                                                      traj.footprint)))
        out["door_contact"] = contact
    if fault_time_s is not None:
        after = t >= fault_time_s
        out["fault_time_s"] = float(fault_time_s)
        out["fault_detected_s"] = (None if fault_detected_t is None
                                   else float(fault_detected_t - fault_time_s))
        out["max_speed_after_fault_mps"] = float(np.max(v[after])) if np.any(after) else 0.0
        moving = np.nonzero(after & (v >= stop_speed_mps))[0]
        if not np.any(after):
            out["stopped_s"] = None
        elif len(moving) == 0:
            out["stopped_s"] = 0.0
        elif moving[-1] + 1 < len(t):
            out["stopped_s"] = float(t[moving[-1] + 1] - fault_time_s)
        else:
            out["stopped_s"] = None
    out["completed"] = bool(not aborted and not contact and final_err <= goal_tolerance_m
                            and v[-1] < stop_speed_mps)
    return out
