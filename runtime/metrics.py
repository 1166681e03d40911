"""Path-following metrics from the TRUE pose of the (simulated) chair, never from odometry.

:func:`evaluate` returns the metrics document (a dict of JSON numbers):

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
  at the door posts); 0 on contact, and ``door_contact`` and ``collision`` (the same fact under
  the name every task with obstacles uses) are then true; ``door_passed``: the axle midpoint
  went through the wall's line (a chair stopped before the door has a finite clearance, its
  closest approach, and ``door_passed: false``);
* faults (when a fault time is given): ``fault_time_s`` (when it was injected), and, measured
  from that instant, ``fault_detected_s`` (until the supervisor flagged it; None if never),
  ``stopped_s`` (until the true speed fell below ``stop_speed_mps`` for good; None if never),
  ``max_speed_after_fault_mps``.

The same metrics of the pose the runtime's ODOMETRY believed (a real chair has no other):
:func:`odometry_metrics`, every key prefixed ``odometry_``. A metrics document never holds a
non-finite number: :func:`json_safe` writes null instead and names the reason in
``null_reasons``.

The path-following part is batched: :func:`path_metrics` takes one run (K, 3) or a batch of
runs (N, K, 3) -- :func:`evaluate` for ``chairpilot simulate`` and the Monte Carlo engine
(:mod:`chairpilot.simulation.batch`) both use it -- on :func:`point_to_polyline` (the one cross-track
implementation: exact, spatially pruned, optionally signed), :func:`end_overshoot` and
:func:`min_door_clearance`.

numpy only.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from .numerics import BATCH, wrap_angle
from .trajectory import Door, Footprint, Trajectory

__all__ = ["point_to_polyline", "end_overshoot", "footprint_corners", "door_segments",
           "door_clearance", "min_door_clearance", "extended_path", "path_metrics", "evaluate",
           "odometry_metrics", "json_safe", "ODOMETRY_KEYS", "MetricsStream",
           "STOP_SPEED", "GOAL_TOLERANCE", "WALL_HALF_LENGTH", "END_EXTENSION"]

STOP_SPEED = 0.02  # [m/s] "stopped" (S2)
GOAL_TOLERANCE = 0.10  # [m]
WALL_HALF_LENGTH = 100.0  # [m] the wall's extent either side of the door (long enough)
END_EXTENSION = 2.0  # [m] straight extension of the path's ends for the lateral error
_SEGMENTS_AT_ONCE = 4096  # candidate segments compared with a chunk of points at once
_PAIRS_AT_ONCE = 32768  # points x candidate segments above which points are halved
_MIN_POINTS = 4  # points of the smallest halves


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


def _morton(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """Z-order (Morton) keys of 16-bit cell indices: sorting by them keeps neighbours together."""
    def spread(v):
        v = v.astype(np.uint32) & 0xFFFF
        v = (v | (v << 8)) & 0x00FF00FF
        v = (v | (v << 4)) & 0x0F0F0F0F
        v = (v | (v << 2)) & 0x33333333
        return (v | (v << 1)) & 0x55555555
    return spread(ix) | (spread(iy) << 1)


class _Segments(NamedTuple):
    """A polyline as its segments a -> a + ab, with squared lengths and bounding boxes."""

    ax: np.ndarray
    ay: np.ndarray
    abx: np.ndarray
    aby: np.ndarray
    l2: np.ndarray
    lo_x: np.ndarray
    hi_x: np.ndarray
    lo_y: np.ndarray
    hi_y: np.ndarray

    @classmethod
    def of(cls, poly: np.ndarray) -> "_Segments":
        a, b = poly[:-1], poly[1:]
        ab = b - a
        return cls(a[:, 0], a[:, 1], ab[:, 0], ab[:, 1],
                   np.maximum(ab[:, 0] * ab[:, 0] + ab[:, 1] * ab[:, 1], 1e-300),
                   np.minimum(a[:, 0], b[:, 0]), np.maximum(a[:, 0], b[:, 0]),
                   np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1]))

    def squared(self, px: np.ndarray, py: np.ndarray, sel=slice(None)) -> np.ndarray:
        """Squared distances (S, P) from points (P,) to the segments ``sel`` (a row per
        segment: element-wise work runs along the points, contiguous)."""
        sx, sy, sbx, sby = (c[sel][:, None] for c in (self.ax, self.ay, self.abx, self.aby))
        # t = clip(((px - sx) sbx + (py - sy) sby) / l2, 0, 1), dx = px - sx - t sbx (and dy):
        # the same operations in the same order, on four (S, P) buffers
        dx, dy = px - sx, py - sy
        t = dx * sbx
        tmp = np.multiply(dy, sby)
        t += tmp
        t /= self.l2[sel][:, None]
        np.clip(t, 0.0, 1.0, out=t)
        dx -= np.multiply(t, sbx, out=tmp)
        dy -= np.multiply(t, sby, out=tmp)
        dx *= dx
        dy *= dy
        dx += dy
        return dx


def _candidates(seg: _Segments, c: np.ndarray, sel: np.ndarray) -> np.ndarray:
    """The segments of ``sel`` (ascending indices, a superset of every nearest segment of the
    points c (P, 2)) that can still be nearest to one of them: those whose bounding box comes
    within an upper bound of the points' distances (the exact distance of their middle point
    to ``sel`` plus the points' radius around it)."""
    p0 = c[len(c) // 2]
    d0 = seg.squared(p0[0:1], p0[1:2], sel).min()
    ub = math.sqrt(float(d0)) + math.sqrt(float(np.max((c[:, 0] - p0[0]) ** 2
                                                       + (c[:, 1] - p0[1]) ** 2)))
    ub = ub * (1.0 + 1e-9) + 1e-9  # a margin for the round-off of the bound itself
    x0, x1 = c[:, 0].min() - ub, c[:, 0].max() + ub
    y0, y1 = c[:, 1].min() - ub, c[:, 1].max() + ub
    return sel[(seg.hi_x[sel] >= x0) & (seg.lo_x[sel] <= x1) & (seg.hi_y[sel] >= y0)
               & (seg.lo_y[sel] <= y1)]


def _nearest(seg: _Segments, c: np.ndarray, sel: np.ndarray,
             first: bool) -> tuple[np.ndarray, np.ndarray]:
    """Smallest squared distance (P,) from the points c (P, 2) to the candidate segments
    ``sel`` and, with ``first``, the index of the first segment at that distance (else empty).

    While many points meet many candidates (a path that passes the same place many times:
    laps), the points are halved across their wider extent (a k-d split) and each half keeps
    only its own candidates; every candidate set still holds every nearest segment, so the
    minimum (and the first segment reaching it) is that of the exhaustive search."""
    if len(c) >= 2 * _MIN_POINTS and len(c) * len(sel) > _PAIRS_AT_ONCE:
        # halves across the wider extent of the points (their order does not matter)
        h = len(c) // 2
        perm = np.argpartition(c[:, int(np.ptp(c[:, 1]) > np.ptp(c[:, 0]))], h)
        d2, j = np.empty(len(c)), np.empty(len(c) if first else 0, dtype=sel.dtype)
        for half in (perm[:h], perm[h:]):
            d2[half], jh = _nearest(seg, c[half], _candidates(seg, c[half], sel), first)
            if first:
                j[half] = jh
        return d2, j
    if len(sel) > _SEGMENTS_AT_ONCE and not first:
        # the candidate segments in slices, so memory stays P x _SEGMENTS_AT_ONCE
        best = np.full(len(c), np.inf)
        for i in range(0, len(sel), _SEGMENTS_AT_ONCE):
            np.minimum(best, seg.squared(c[:, 0], c[:, 1],
                                         sel[i:i + _SEGMENTS_AT_ONCE]).min(axis=0), out=best)
        return best, sel[:0]
    d2 = seg.squared(c[:, 0], c[:, 1], sel)
    if not first:
        return d2.min(axis=0), sel[:0]
    j = np.argmin(d2, axis=0)  # (the first nearest, as along the segments)
    return d2[j, np.arange(len(c))], sel[j]


def point_to_polyline(points: np.ndarray, polyline: np.ndarray, *, signed: bool = False,
                      chunk: int | None = None) -> np.ndarray:
    """Distance [m] from points (..., 2) to a polyline (M, 2), M >= 1: the cross-track error.

    The one cross-track implementation of the project: one run (K, 2) or a whole batch of runs
    (N, K, 2) at once. Exact: the points are halved into spatially compact parts (a k-d
    split); for each part an upper bound of its distances (the exact distance of one of
    its points plus the part's radius around it) leaves only the segments whose bounding box
    comes that close, until few points meet few segments; those are searched exhaustively.

    Parameters
    ----------
    points : array_like, (..., 2)
        [m]; a point with a NaN or Inf coordinate gets NaN.
    polyline : array_like, (M, 2)
        the path [m] (consecutive duplicates allowed).
    signed : bool
        give the distance the sign of the side: + left of the path's direction (at the nearest
        segment), - right; 0 counts as left.
    chunk : int, optional
        points taken at a time (the same distances for any value); default: all of them.

    Returns
    -------
    ndarray, shape (...)
    """
    pts = np.asarray(points, dtype=float)
    shape = pts.shape[:-1]
    p = pts.reshape(-1, 2)
    poly = np.asarray(polyline, dtype=float).reshape(-1, 2)
    out = np.full(len(p), np.nan)
    ok = np.isfinite(p[:, 0]) & np.isfinite(p[:, 1])
    if len(poly) == 1:
        out[ok] = np.sqrt((p[ok, 0] - poly[0, 0]) ** 2 + (p[ok, 1] - poly[0, 1]) ** 2)
        return out.reshape(shape)
    seg = _Segments.of(poly)
    idx = np.flatnonzero(ok)
    q = p[idx]
    if chunk is None:
        chunk = max(len(q), 1)
    if len(q) > chunk:  # spatial order: chunks of neighbouring points
        lo, span = q.min(axis=0), np.ptp(q, axis=0).max()
        cell = np.floor((q - lo) * (65535.0 / max(span, 1e-300)))
        order = np.argsort(_morton(cell[:, 0], cell[:, 1]), kind="stable")
        idx, q = idx[order], q[order]
    everything = np.arange(len(seg.ax))
    for k in range(0, len(q), chunk):
        c = q[k:k + chunk]
        d2, j = _nearest(seg, c, _candidates(seg, c, everything), signed)
        d = np.sqrt(d2)
        if signed:
            side = seg.abx[j] * (c[:, 1] - seg.ay[j]) - seg.aby[j] * (c[:, 0] - seg.ax[j])
            d = np.where(side < 0.0, -d, d)
        out[idx[k:k + chunk]] = d
    return out.reshape(shape)


def end_overshoot(points: np.ndarray, polyline: np.ndarray, *,
                  extension: float = END_EXTENSION) -> np.ndarray:
    """How far [m] a run went beyond the end of the path, along the path's final direction.

    The largest distance past the end point over the points (..., K, 2) of each run that lie
    within ``extension`` of the end point (0 when none is beyond it); shape (...). A point with
    NaN does not count.
    """
    pts = np.asarray(points, dtype=float)
    poly = np.asarray(polyline, dtype=float).reshape(-1, 2)
    u = _end_direction(poly, -1)
    if u is None:
        return np.zeros(pts.shape[:-2])
    rel = pts - poly[-1]
    along = rel[..., 0] * u[0] + rel[..., 1] * u[1]
    near = rel[..., 0] ** 2 + rel[..., 1] ** 2 <= extension * extension
    return np.max(np.where(near, along, 0.0), axis=-1, initial=0.0)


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


def min_door_clearance(poses: np.ndarray, door: Door, footprint: Footprint = Footprint()
                       ) -> np.ndarray:
    """The smallest footprint-to-door-frame distance [m] of each run: poses (..., K, 3) -> (...).

    Exact, with little work: no footprint point is farther than r (the footprint's largest
    corner distance) from the axle, so a pose farther than r + c from the wall cannot beat a
    clearance c already found; the poses are taken nearest to the wall first. A pose with NaN
    does not count (a run of them only gets inf).
    """
    q = np.asarray(poses, dtype=float)
    lead, k = q.shape[:-2], q.shape[-2]
    q = q.reshape(-1, k, 3)
    r = float(np.max(np.hypot(*footprint.corners_body().T)))
    dx = np.abs(q[..., 0] - door.wall_x)
    clr = np.full(len(q), np.inf)
    done = np.zeros(dx.shape, dtype=bool)
    todo = dx <= r  # every pose that can touch the frame
    while True:
        if np.any(todo):
            i, j = np.nonzero(todo)
            np.minimum.at(clr, i, door_clearance(q[i, j], door, footprint))
            done |= todo
        todo = (dx <= r + clr[:, None]) & ~done  # (a run with no clearance yet: all its poses)
        if not np.any(todo):
            return clr.reshape(lead)


def path_metrics(traj: Trajectory, poses: np.ndarray, speed: np.ndarray, *,
                 stop_speed_mps: float = STOP_SPEED,
                 goal_tolerance_m: float = GOAL_TOLERANCE) -> dict[str, np.ndarray]:
    """The path-following metrics of runs from their TRUE poses: one run or a batch of runs.

    Parameters
    ----------
    traj : Trajectory
        the reference that was followed.
    poses : array_like, (..., K, 3)
        the TRUE poses (x [m], y [m], theta [rad]) of each run, finite.
    speed : array_like, (..., K)
        the TRUE speed [m/s] (its sign is ignored).

    Returns
    -------
    dict of arrays of shape (...): ``rms_cross_track_m``, ``max_cross_track_m`` (to the path
    with its ends extended by :data:`END_EXTENSION`), ``end_overshoot_m``,
    ``final_position_error_m``, ``final_speed_mps``, ``reached`` (at rest within
    ``goal_tolerance_m`` of the end, without door contact) and, for the door task,
    ``min_door_clearance_m`` and ``door_contact``.
    """
    q = np.asarray(poses, dtype=float)
    v = np.abs(np.asarray(speed, dtype=float))
    xy = q[..., :2]
    ct = point_to_polyline(xy, extended_path(traj.path_xy))
    xe, ye, _ = traj.end_pose
    final = np.hypot(q[..., -1, 0] - xe, q[..., -1, 1] - ye)
    out = {"rms_cross_track_m": np.sqrt(np.mean(ct * ct, axis=-1)),
           "max_cross_track_m": np.max(ct, axis=-1),
           "end_overshoot_m": end_overshoot(xy, traj.path_xy),
           "final_position_error_m": final,
           "final_speed_mps": v[..., -1]}
    reached = (final <= goal_tolerance_m) & (v[..., -1] < stop_speed_mps)
    if traj.door is not None:
        clr = min_door_clearance(q, traj.door, traj.footprint)
        out["min_door_clearance_m"] = clr
        out["door_contact"] = clr <= 0.0
        reached &= ~out["door_contact"]
    out["reached"] = reached
    return out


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
    if not np.all(np.isfinite(q)):
        raise ValueError("true pose contains NaN or Inf (the simulation diverged)")
    m = path_metrics(traj, q, v, stop_speed_mps=stop_speed_mps,
                     goal_tolerance_m=goal_tolerance_m)
    rt = t if ref_time is None else np.asarray(ref_time, dtype=float)
    he = np.abs(wrap_angle(q[:, 2] - _reference_theta(traj, rt), BATCH))
    out: dict = {
        "path": traj.name,
        "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "rms_cross_track_m": float(m["rms_cross_track_m"]),
        "max_cross_track_m": float(m["max_cross_track_m"]),
        "rms_heading_error_rad": float(np.sqrt(np.mean(he**2))),
        "max_heading_error_rad": float(np.max(he)),
        "final_position_error_m": float(m["final_position_error_m"]),
        "end_overshoot_m": float(m["end_overshoot_m"]),
        "final_heading_error_rad": float(abs(wrap_angle(float(q[-1, 2]) - traj.end_pose[2]))),
        "final_speed_mps": float(m["final_speed_mps"]),
    }
    if traj.door is not None:
        out.update(_door_keys(traj.door, q, float(m["min_door_clearance_m"]),
                              bool(m["door_contact"])))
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
    out["completed"] = bool(not aborted and m["reached"])
    return out


def _door_keys(door: Door, q: np.ndarray, clearance: float, contact: bool) -> dict:
    """The door task's keys; a clearance that could not be measured is null with a reason."""
    out: dict = {"door_contact": contact, "collision": contact,
                 "door_passed": bool(np.any(q[:, 0] >= door.wall_x))}
    if math.isfinite(clearance):
        out["min_door_clearance_m"] = clearance
    else:
        out["min_door_clearance_m"] = None
        out["null_reasons"] = {"min_door_clearance_m": "no pose of the chair could be measured "
                               "against the door frame"}
    return out


#: the metrics :func:`odometry_metrics` computes (each prefixed ``odometry_``)
ODOMETRY_KEYS = ("rms_cross_track_m", "max_cross_track_m", "rms_heading_error_rad",
                 "max_heading_error_rad", "final_position_error_m", "end_overshoot_m",
                 "final_heading_error_rad", "final_speed_mps", "min_door_clearance_m",
                 "door_contact", "door_passed")


def odometry_metrics(traj: Trajectory, *, t, x, y, theta, v, ref_time=None) -> dict:
    """The path-following metrics of the pose the ODOMETRY estimated, keys ``odometry_*``.

    On a real chair this is all there is (no ground truth): it tells how well the loop followed
    the path by its own account, not where the chair really went (odometry drifts). Same
    definitions as :func:`evaluate`; a measured speed that is not finite (no good encoder frame
    yet) counts as 0.

    Parameters
    ----------
    traj : Trajectory
    t, x, y, theta, v : array_like (N,)
        loop time [s], the odometry pose [m, m, rad] and measured speed [m/s] of each period.
    ref_time : array_like (N,), optional
        trajectory time of each period [s].

    Returns
    -------
    dict: ``odometry_<key>`` for each of :data:`ODOMETRY_KEYS` that applies (the door keys for
    the door task only); ``{"odometry_null_reason": ...}`` when there is nothing to evaluate.
    """
    t = np.asarray(t, dtype=float)
    q = np.column_stack([np.asarray(x, float), np.asarray(y, float), np.asarray(theta, float)])
    if len(t) == 0 or not np.all(np.isfinite(q)):
        return {"odometry_null_reason": "no finite odometry pose was recorded"}
    speed = np.nan_to_num(np.asarray(v, dtype=float), nan=0.0, posinf=0.0, neginf=0.0)
    m = evaluate(traj, t=t, x=q[:, 0], y=q[:, 1], theta=q[:, 2], v=speed, ref_time=ref_time)
    out = {f"odometry_{k}": m[k] for k in ODOMETRY_KEYS if k in m}
    if "null_reasons" in m:
        out["odometry_null_reason"] = "; ".join(m["null_reasons"].values())
    return out


def _finite(value: Any, key: str, reasons: dict) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        reasons.setdefault(key, f"not a finite number ({value!r})")
        return None
    if isinstance(value, dict):
        return {k: _finite(v, f"{key}.{k}" if key else str(k), reasons)
                for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v, f"{key}[{i}]", reasons) for i, v in enumerate(value)]
    return value


def json_safe(doc: dict) -> dict:
    """A copy of the metrics document ``doc`` with every non-finite number replaced by null,
    each named in ``null_reasons`` (key path -> why); strict JSON (no NaN, no Infinity).

    >>> json_safe({"a": 1.0, "b": float("inf")})
    {'a': 1.0, 'b': None, 'null_reasons': {'b': 'not a finite number (inf)'}}
    """
    reasons = dict(doc.get("null_reasons") or {})
    out = {k: _finite(v, k, reasons) for k, v in doc.items() if k != "null_reasons"}
    if reasons:
        out["null_reasons"] = reasons
    return out


class MetricsStream:
    """:func:`evaluate` (or :func:`odometry_metrics`) of a run fed one period at a time, in
    memory independent of the run's length (D3: a 3-hour run must not hold its poses).

    The poses are buffered in one preallocated block of ``block`` periods; each full block is
    folded into running accumulators -- sums of squares for the rms values, maxima, the door
    clearance's minimum, the end overshoot, the fault keys' state -- with the same batched
    kernels as :func:`evaluate` (:func:`point_to_polyline`, :func:`min_door_clearance`,
    :func:`end_overshoot`). The result equals :func:`evaluate` of the whole run up to the
    rounding of the sums (tested to 1e-12).

    Parameters
    ----------
    traj : the reference followed
    fault_time_s : when a fault was injected [s] (adds the fault keys, as :func:`evaluate`)
    odometry : the poses are the odometry's: non-finite speeds count as 0 and
        :meth:`result` gives :func:`odometry_metrics`' keys
    block : periods per block
    """

    def __init__(self, traj: Trajectory, *, fault_time_s: float | None = None,
                 odometry: bool = False, stop_speed_mps: float = STOP_SPEED,
                 goal_tolerance_m: float = GOAL_TOLERANCE, block: int = 4096):
        self.traj = traj
        self.fault_time_s = fault_time_s
        self.odometry = bool(odometry)
        self.stop_speed = float(stop_speed_mps)
        self.goal_tolerance = float(goal_tolerance_m)
        self._buf = np.empty((max(1, int(block)), 6))  # t, ref_time, x, y, theta, v
        self._k = 0
        self._path = extended_path(traj.path_xy)
        self.n = 0
        self._finite = True
        self._t0 = math.nan
        self._last = np.full(6, np.nan)
        self._ct2 = self._he2 = 0.0
        self._ct_max = self._he_max = -math.inf
        self._overshoot = 0.0
        self._clearance = math.inf
        self._door_passed = False
        self._after = False  # a period at or after the fault time
        self._speed_after = 0.0
        self._moving_after = False
        self._stop_t: float | None = None  # the period after the last moving one (so far)

    def add(self, t: float, ref_time: float, x: float, y: float, theta: float,
            v: float) -> None:
        """One period: loop time and trajectory time [s], pose [m, m, rad], speed [m/s]."""
        b = self._buf[self._k]
        b[0], b[1], b[2], b[3], b[4], b[5] = t, ref_time, x, y, theta, v
        self._k += 1
        if self._k == len(self._buf):
            self._fold()

    def _fold(self) -> None:
        k = self._k
        if k == 0:
            return
        a = self._buf[:k]
        self._k = 0
        if self.n == 0:
            self._t0 = float(a[0, 0])
        self.n += k
        self._last = a[-1].copy()
        v = a[:, 5]
        if self.odometry:
            v = np.nan_to_num(v, nan=0.0, posinf=0.0, neginf=0.0)
        v = np.abs(v)
        self._last[5] = v[-1]
        q = a[:, 2:5]
        if not np.all(np.isfinite(q)):
            self._finite = False
            return
        ct = point_to_polyline(q[:, :2], self._path)
        self._ct2 += float(np.sum(ct * ct))
        self._ct_max = max(self._ct_max, float(np.max(ct)))
        he = np.abs(wrap_angle(q[:, 2] - _reference_theta(self.traj, a[:, 1]), BATCH))
        self._he2 += float(np.sum(he * he))
        self._he_max = max(self._he_max, float(np.max(he)))
        self._overshoot = max(self._overshoot, float(end_overshoot(q[:, :2],
                                                                   self.traj.path_xy)))
        door = self.traj.door
        if door is not None:
            self._clearance = min(self._clearance, float(min_door_clearance(
                q, door, self.traj.footprint)))
            self._door_passed = self._door_passed or bool(np.any(q[:, 0] >= door.wall_x))
        if self.fault_time_s is not None:
            t = a[:, 0]
            after = t >= self.fault_time_s
            if np.any(after):
                self._after = True
                self._speed_after = max(self._speed_after, float(np.max(v[after])))
                moving = np.nonzero(after & (v >= self.stop_speed))[0]
                if len(moving):
                    self._moving_after = True
                    last = moving[-1]
                    self._stop_t = float(t[last + 1]) if last + 1 < k else None
                elif self._moving_after and self._stop_t is None:
                    self._stop_t = float(t[np.nonzero(after)[0][0]])

    def result(self, *, fault_detected_t: float | None = None, aborted: bool = False) -> dict:
        """The metrics document of the run so far (:func:`evaluate`'s keys; with
        ``odometry``, :func:`odometry_metrics`')."""
        self._fold()
        if self.odometry and (self.n == 0 or not self._finite):
            return {"odometry_null_reason": "no finite odometry pose was recorded"}
        if self.n == 0:
            raise ValueError("evaluate needs equally long, non-empty t, x, y, theta, v; got 0 "
                             "samples")
        if not self._finite:
            raise ValueError("true pose contains NaN or Inf (the simulation diverged)")
        traj, last = self.traj, self._last
        xe, ye, the = traj.end_pose
        final = math.hypot(last[2] - xe, last[3] - ye)
        out: dict = {
            "path": traj.name,
            "duration_s": float(last[0] - self._t0),
            "rms_cross_track_m": math.sqrt(self._ct2 / self.n),
            "max_cross_track_m": self._ct_max,
            "rms_heading_error_rad": math.sqrt(self._he2 / self.n),
            "max_heading_error_rad": self._he_max,
            "final_position_error_m": final,
            "end_overshoot_m": self._overshoot,
            "final_heading_error_rad": float(abs(wrap_angle(float(last[4]) - the))),
            "final_speed_mps": float(last[5]),
        }
        reached = final <= self.goal_tolerance and last[5] < self.stop_speed
        if traj.door is not None:
            contact = self._clearance <= 0.0
            q = np.array([[last[2], last[3], last[4]]])
            out.update(_door_keys(traj.door, q, self._clearance, contact))
            out["door_passed"] = self._door_passed
            reached = reached and not contact
        if self.fault_time_s is not None:
            out["fault_time_s"] = float(self.fault_time_s)
            out["fault_detected_s"] = (None if fault_detected_t is None
                                       else float(fault_detected_t - self.fault_time_s))
            out["max_speed_after_fault_mps"] = self._speed_after if self._after else 0.0
            if not self._after:
                out["stopped_s"] = None
            elif not self._moving_after:
                out["stopped_s"] = 0.0
            else:
                out["stopped_s"] = (None if self._stop_t is None
                                    else self._stop_t - self.fault_time_s)
        out["completed"] = bool(not aborted and reached)
        if not self.odometry:
            return out
        odo = {f"odometry_{k}": out[k] for k in ODOMETRY_KEYS if k in out}
        if "null_reasons" in out:
            odo["odometry_null_reason"] = "; ".join(out["null_reasons"].values())
        return odo
