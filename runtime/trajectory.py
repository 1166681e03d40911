"""Reference trajectories: the square, the door passage and user waypoint paths.

A :class:`Trajectory` is frozen data on a uniform time grid: the reference pose (x, y, theta)
and velocities (v, omega) the tracker follows, plus ``path_xy``, the dense polyline of the
reference *path* against which the cross-track error is measured.

Every generator builds the same way:

1. a geometric path sampled densely in arc length s with heading theta(s) and curvature
   kappa(s), curvature-continuous everywhere (corners are rounded with smooth curvature ramps
   -- a septic smoothstep from 0 to 1/R, an optional arc of radius R (``RAMP_FRACTION`` < 1),
   the ramp back -- so that omega = v kappa never steps and its derivative is continuous);
2. a speed cap along s from the limits (with margins, see :data:`MARGIN`): v <= v_max,
   |omega| = v |kappa| <= w_max, |kappa'| v^2 <= alpha_max, the wheel rim speeds
   v (1 + |kappa| b/2) <= wheel_speed_max when a wheelbase b is given;
3. a forward/backward pass on v^2 with a comfortable acceleration (a fraction of a_max), the
   time parametrisation, and a box average of v(t) over ``window`` seconds (it keeps the
   acceleration bound and bounds the jerk by 2 a / window; zero padding gives the smooth start
   and stop and preserves the distance);
4. a final check of every limit on the sampled trajectory; if the smoothing pushed a value over
   a limit the caps are tightened and the profile rebuilt (a :class:`PathError` if that fails).

Stop-and-turn squares concatenate straight legs (each starting and ending at rest) with
on-the-spot turns profiled the same way in the heading.

Decisions: the square starts at the corner (0, 0) heading +x, runs
counter-clockwise (left turns) by default and closes at its start vertex, so its first and
last legs are full sides and three corners are rounded; ``corner_radius`` is the smallest
radius of curvature of a corner, reached at its apex (by default, ``RAMP_FRACTION = 1``, the
whole turn is made in the two ramps: the smoothest corner with that minimum radius, which
halves the lateral error of a lagging drive compared with a circular arc). The reference
accelerates at a quarter of a_max, averaged over ``WINDOW`` = 1 s (gentle starts and stops:
the along-track overshoot of the lagging drive loops at the end scales with them). The door
task is :class:`Door` below, with the chair's :class:`chairpilot.runtime.model.Footprint` (the model
file's ``[footprint]``).

Frames and bounds: every trajectory is in a world frame and starts at rest at its
``start_pose`` (a waypoint path: its first waypoint, heading towards the second). A run starts
the chair, its odometry and its metrics at that pose, or at a given start pose within
:data:`START_TOLERANCE_M` / :data:`START_TOLERANCE_RAD` of it (:func:`check_start_pose`); a
run never swerves to reach its path. One run follows at most :data:`MAX_PATH_LENGTH_M` and
lasts at most :data:`MAX_DURATION_S`; a longer path is refused before any work is done.

numpy only.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> tr = square_trajectory(limits=load_model().limits)
>>> ref = reference_at(tr, 10.0)
>>> round(ref.v, 2)
0.5
"""

from __future__ import annotations

import csv
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from .errors import ChairpilotError, ChairpilotWarning
from .model import Footprint, Limits
from .numerics import BATCH, sinc
from .spline import fit_path

__all__ = [
    "PathError",
    "PathWarning",
    "Reference",
    "Door",
    "Footprint",
    "Trajectory",
    "speed_at",
    "reference_at",
    "square_trajectory",
    "door_trajectory",
    "read_waypoints",
    "waypoint_lines",
    "check_waypoint_speeds",
    "waypoint_trajectory",
    "load_path",
    "check_limits",
    "parse_start_pose",
    "check_start_pose",
    "task_speed",
    "MARGIN",
    "TASK_SPEED_FRACTION",
    "WAYPOINT_TOLERANCE",
    "MAX_PATH_LENGTH_M",
    "MAX_DURATION_S",
    "START_TOLERANCE_M",
    "START_TOLERANCE_RAD",
]

#: fractions of each limit the generated reference may use (the rest is for the feedback)
MARGIN = MappingProxyType({"v": 0.9, "w": 0.8, "a": 0.25, "alpha": 0.5, "jerk": 0.8,
                           "wheel": 0.9, "turn_w": 0.5})

DT = 0.01  # [s] time grid of generated trajectories
DS = 0.005  # [m] arc-length grid of the geometric path
TURN_STEP = 0.002  # [rad] largest turn between samples of a waypoint path
WINDOW = 1.0  # [s] box average of the speed profile
BUILD_ATTEMPTS = 30  # profiles tried, each 0.9 x the speeds and acceleration of the last
RAMP_FRACTION = 1.0  # share of a rounded corner's turn made in its two curvature ramps

#: [m] longest path of one run: generating the reference costs memory in proportion to its
#: duration (~75 MB per 1000 s, measured), so a longer task is split into several paths
MAX_PATH_LENGTH_M = 5000.0
#: [s] longest reference of one run (3 h; checked against a lower bound before any work)
MAX_DURATION_S = 3.0 * 3600.0
#: how far the chair may stand from a path's start pose: beyond it the run is refused rather
#: than letting the tracker swerve to reach the path ([m] and [rad])
START_TOLERANCE_M = 0.10
START_TOLERANCE_RAD = math.radians(10.0)
#: [m] the smooth reference of a waypoint path passes within this of every waypoint
WAYPOINT_TOLERANCE = 0.05
#: a task's cruising speed as a fraction of the chair's v_max: the paper's chair's 0.5 m/s
#: (square) and 0.4 m/s (door) at its v_max of 1.2 m/s
TASK_SPEED_FRACTION = MappingProxyType({"square": 0.5 / 1.2, "door": 0.4 / 1.2,
                                         "path": 0.5 / 1.2})


class PathError(ChairpilotError, ValueError):
    """A path specification or waypoint file is malformed or cannot be made feasible."""


class PathWarning(ChairpilotWarning):
    """A path asks for more than the chair can do (a requested speed above its limits)."""


class Reference(NamedTuple):
    """The reference at one instant: pose (x [m], y [m], theta [rad]), v [m/s], w [rad/s]."""

    x: float
    y: float
    theta: float
    v: float
    w: float


@dataclass(frozen=True)
class Door:
    """The door task's wall: the line x = ``wall_x`` except an opening ``width`` wide at
    ``center_y`` (a decision where the paper is silent). Units [m]."""

    wall_x: float = 6.0
    center_y: float = 1.5
    width: float = 0.90

    @property
    def posts(self) -> tuple[float, float]:
        """y of the lower and upper door posts (the edges of the opening) [m]."""
        return self.center_y - self.width / 2, self.center_y + self.width / 2


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A reference trajectory on a uniform time grid ``t = k dt``.

    Attributes
    ----------
    t, x, y, theta, v, w : ndarray (K,)
        time [s], reference pose [m, m, rad] (theta continuous, not wrapped), velocities
        [m/s, rad/s]; starts and ends at rest.
    path_xy : ndarray (M, 2)
        dense polyline of the reference path [m] (for the cross-track error).
    name : str
        "square", "door", or the waypoint file.
    door : Door or None
        the door of the door task.
    footprint : Footprint
    params : dict
        the generator's parameters (for the metrics file).
    """

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    w: np.ndarray
    path_xy: np.ndarray
    name: str = "path"
    door: Door | None = None
    footprint: Footprint = field(default_factory=Footprint)
    params: dict = field(default_factory=dict)

    @cached_property
    def dt(self) -> float:
        """The grid's step [s] (read every period: computed once)."""
        return float(self.t[1] - self.t[0]) if len(self.t) > 1 else DT

    @cached_property
    def duration(self) -> float:
        """[s]"""
        return float(self.t[-1])

    @property
    def start_pose(self) -> tuple[float, float, float]:
        return float(self.x[0]), float(self.y[0]), float(self.theta[0])

    @property
    def end_pose(self) -> tuple[float, float, float]:
        return float(self.x[-1]), float(self.y[-1]), float(self.theta[-1])

    @property
    def length(self) -> float:
        """Length of the reference path [m]."""
        return float(np.sum(np.hypot(*np.diff(self.path_xy, axis=0).T)))


def reference_at(traj: Trajectory, t: float) -> Reference:
    """The reference at time ``t`` [s], linearly interpolated on the grid.

    Before the start it is the start pose at rest; after the end, the end pose at rest.
    """
    n = len(traj.t)
    if not t > 0.0:  # also catches NaN: hold the start
        return Reference(float(traj.x[0]), float(traj.y[0]), float(traj.theta[0]), 0.0, 0.0)
    f = t / traj.dt
    i = int(f)
    if i >= n - 1:
        return Reference(float(traj.x[-1]), float(traj.y[-1]), float(traj.theta[-1]), 0.0, 0.0)
    a = f - i
    b = 1.0 - a
    j = i + 1
    x, y, th, v, w = traj.x, traj.y, traj.theta, traj.v, traj.w
    return Reference(b * x.item(i) + a * x.item(j), b * y.item(i) + a * y.item(j),
                     b * th.item(i) + a * th.item(j), b * v.item(i) + a * v.item(j),
                     b * w.item(i) + a * w.item(j))


def speed_at(traj: Trajectory, t: float) -> float:
    """The reference speed v_r at time ``t`` [s]: ``reference_at(traj, t).v`` without the
    pose (zero before the start and from the end on)."""
    if not t > 0.0:
        return 0.0
    f = t / traj.dt
    i = int(f)
    if i >= len(traj.t) - 1:
        return 0.0
    a = f - i
    return (1.0 - a) * traj.v.item(i) + a * traj.v.item(i + 1)


# --------------------------------------------------------------------------- geometric paths

@dataclass(frozen=True)
class _Path:
    """A dense path: arc length s, position, heading, curvature (and its s-derivative)."""

    s: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    kappa: np.ndarray

    @property
    def dkappa(self) -> np.ndarray:
        return np.gradient(self.kappa, self.s) if len(self.s) > 2 else np.zeros_like(self.s)

    @property
    def length(self) -> float:
        return float(self.s[-1])


def _smoothstep(u: np.ndarray) -> np.ndarray:
    """Septic smoothstep: 0 -> 1 with zero 1st..3rd derivatives at both ends; integral 1/2."""
    u = np.clip(u, 0.0, 1.0)
    return u**4 * (35.0 - 84.0 * u + 70.0 * u**2 - 20.0 * u**3)


def _integrate(kappa: np.ndarray, ds: float, x0: float, y0: float, th0: float) -> _Path:
    """Integrate a curvature profile sampled every ``ds`` (midpoint rule for the heading)."""
    n = len(kappa)
    s = np.arange(n) * ds
    th = th0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    thm = 0.5 * (th[1:] + th[:-1])
    # exact chord of each small constant-curvature step
    dth = np.diff(th)
    chord = ds * sinc(0.5 * dth, BATCH)
    x = x0 + np.concatenate([[0.0], np.cumsum(chord * np.cos(thm))])
    y = y0 + np.concatenate([[0.0], np.cumsum(chord * np.sin(thm))])
    return _Path(s, x, y, th, kappa)


def _corner_kappa(turn: float, radius: float) -> np.ndarray:
    """Curvature samples of a rounded corner turning by ``turn`` [rad] with minimum radius."""
    k = math.copysign(1.0 / radius, turn)
    total = radius * abs(turn)  # kappa_max * (ramp + arc) = turn
    ramp = RAMP_FRACTION * total
    arc = total - ramp
    n_r = max(4, int(round(ramp / DS)))  # each ramp is ramp long and turns k ramp / 2
    n_a = max(1, int(round(arc / DS)))
    # ramp shape integral must be exactly ramp/2 for the turn to close: rescale numerically
    up = k * _smoothstep((np.arange(n_r) + 0.5) / n_r)
    prof = np.concatenate([up, np.full(n_a, k), up[::-1]])
    prof *= turn / (prof.sum() * DS)
    return np.concatenate([[0.0], prof, [0.0]])


def _corner_setback(turn: float, radius: float = 1.0) -> float:
    """Distance from the vertex to the start (= end) of a rounded corner [m]."""
    p = _integrate(_corner_kappa(turn, radius), DS, 0.0, 0.0, 0.0)
    px, py = p.x[-1], p.y[-1]
    return float(px - py / math.tan(turn))


def _straight(length: float, x0: float, y0: float, th: float) -> _Path:
    n = max(2, int(math.ceil(length / DS)) + 1)
    s = np.linspace(0.0, length, n)
    return _Path(s, x0 + s * math.cos(th), y0 + s * math.sin(th), np.full(n, th), np.zeros(n))


def _concat(parts: Sequence[_Path]) -> _Path:
    s, x, y, th, k = [], [], [], [], []
    s0 = 0.0
    for i, p in enumerate(parts):
        sl = slice(0 if i == 0 else 1, None)
        s.append(p.s[sl] + s0)
        x.append(p.x[sl])
        y.append(p.y[sl])
        th.append(p.theta[sl])
        k.append(p.kappa[sl])
        s0 += p.length
    return _Path(*(np.concatenate(a) for a in (s, x, y, th, k)))


def _unwrap_to(a: float, ref: float) -> float:
    return ref + math.remainder(a - ref, 2 * math.pi)


def _polyline_geometry(points: np.ndarray, radius: float, *, source: str = "path"
                       ) -> tuple[_Path, np.ndarray]:
    """A curvature-continuous path through a polyline: rounded corners at the interior points.

    Each corner gets radius ``radius``, reduced where the legs are too short (its setback may
    use at most half of each adjacent leg). Returns the path and the corner radii used.
    """
    d = np.diff(points, axis=0)
    legs = np.hypot(d[:, 0], d[:, 1])
    heads = np.arctan2(d[:, 1], d[:, 0])
    turns = np.array([math.remainder(heads[i + 1] - heads[i], 2 * math.pi)
                      for i in range(len(heads) - 1)])
    setbacks = np.zeros(len(points))
    radii = np.zeros(len(turns))
    for i, turn in enumerate(turns):
        if abs(turn) < 1e-6:
            continue
        if abs(turn) > math.radians(170.0):
            raise PathError(f"{source}: the path turns by {math.degrees(turn):.0f} deg at "
                            f"point {i + 2}; at most 170 deg per point is supported")
        unit = _corner_setback(turn)
        r = min(radius, 0.5 * legs[i] / unit, 0.5 * legs[i + 1] / unit)
        radii[i] = r
        setbacks[i + 1] = _corner_setback(turn, r)  # exact for the sampled corner
    parts: list[_Path] = []
    th = float(heads[0])
    for i in range(len(legs)):
        th = _unwrap_to(float(heads[i]), th)
        start = points[i] + setbacks[i] * np.array([math.cos(th), math.sin(th)])
        if parts:  # continue exactly from the previous piece
            start = np.array([parts[-1].x[-1], parts[-1].y[-1]])
        straight = legs[i] - setbacks[i] - setbacks[i + 1]
        if straight > 1e-9:
            parts.append(_straight(straight, float(start[0]), float(start[1]), th))
        if i < len(turns) and radii[i] > 0:
            prev = parts[-1] if parts else None
            x0, y0 = ((prev.x[-1], prev.y[-1]) if prev is not None else
                      (float(start[0]), float(start[1])))
            c = _integrate(_corner_kappa(turns[i], radii[i]), DS, float(x0), float(y0), th)
            parts.append(c)
            th = float(c.theta[-1])
    return _concat(parts), radii


def _check_turns(points: np.ndarray, source: str) -> None:
    """Refuse a waypoint that turns the path by more than 170 deg (it would be a cusp)."""
    heads = np.arctan2(*np.diff(points, axis=0)[:, ::-1].T)
    for i in range(len(heads) - 1):
        turn = math.remainder(heads[i + 1] - heads[i], 2 * math.pi)
        if abs(turn) > math.radians(170.0):
            raise PathError(f"{source}: the path turns by {math.degrees(turn):.0f} deg at "
                            f"point {i + 2}; at most 170 deg per point is supported")


def _spline_geometry(points: np.ndarray, tolerance: float, *, source: str
                     ) -> tuple[_Path, np.ndarray, np.ndarray]:
    """The smooth path near the waypoints (:func:`chairpilot.runtime.spline.fit_path`), sampled every DS
    in its own arc length; with the waypoints' polyline parameter at each sample and the
    waypoints' distances to the path [m]."""
    _check_turns(points, source)
    # fitted in the frame of the start pose (first waypoint, heading to the second): the
    # same waypoints anywhere in the plane give the same path, starting exactly there
    th0 = math.atan2(points[1, 1] - points[0, 1], points[1, 0] - points[0, 0])
    c0, s0 = math.cos(th0), math.sin(th0)
    rot = np.array([[c0, -s0], [s0, c0]])
    local = (points - points[0]) @ rot
    try:
        u, xy, d1, d2, err = fit_path(local, tolerance=tolerance, spacing=0.25 * DS)
    except ValueError as exc:
        raise PathError(f"{source}: {exc}") from None
    # the fit pins its ends to within ~1e-5 m; the last waypoint exactly: the residual is
    # blended in over the last metre (a smoothstep: changes the curvature by < 1e-4 1/m)
    blend = _smoothstep((u - (u[-1] - 1.0)) / 1.0)[:, None]
    xy = xy - xy[0] + blend * (local[-1] - (xy[-1] - xy[0]))
    xy = xy @ rot.T + points[0]
    d1, d2 = d1 @ rot.T, d2 @ rot.T
    speed = np.hypot(d1[:, 0], d1[:, 1])
    s_u = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(u))])
    kappa = (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / np.maximum(speed, 1e-12) ** 3
    # the heading as the integral of the curvature from the start heading:
    # consistent with omega = v kappa however fast a tight corner turns
    theta = th0 + np.concatenate(
        [[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * np.diff(s_u))])
    # keep a sample per DS of length and per TURN_STEP of heading (a tight corner is sampled
    # finely enough for its curvature peak), and the ends
    turned = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(theta)))])
    b1, b2 = np.floor(s_u / DS), np.floor(turned / TURN_STEP)
    keep = np.concatenate([[True], (b1[1:] != b1[:-1]) | (b2[1:] != b2[:-1])])
    keep[-1] = True
    path = _Path(s_u[keep], xy[keep, 0], xy[keep, 1], theta[keep], kappa[keep])
    return path, u[keep], err


def _warn_speed(source: str, requested: float, limits: Limits) -> None:
    """A :class:`PathWarning` when ``requested`` [m/s] is above what the reference may use."""
    cap = MARGIN["v"] * limits.v_max
    if requested > cap * (1.0 + 1e-9):
        warnings.warn(f"{source}: requested speed {requested:g} m/s is more than the chair can "
                      f"hold: the reference uses at most {cap:.3g} m/s ({MARGIN['v']:g} x v_max "
                      f"= {limits.v_max:g} m/s); it runs slower", PathWarning, stacklevel=3)


def _cap_to_designed(pts: np.ndarray, speed: float, limits: Limits, source: str
                     ) -> tuple[np.ndarray, float]:
    """Waypoint speeds ``pts[:, 2]`` and the cruising ``speed`` capped to the speed the
    design holds on this chair, when its design chose a slower one
    (``limits.task_speed_scale``: :func:`task_speed` of ``"path"``), with one
    :class:`PathWarning` naming the speed requested and the speed held."""
    if limits.task_speed_scale is None:
        return pts, speed
    held = task_speed("path", limits)
    v = pts[:-1, 2]
    asked = np.concatenate([v[np.isfinite(v)], [speed] if np.any(~np.isfinite(v)) else []])
    if not len(asked) or float(np.max(asked)) <= held * (1.0 + 1e-9):
        return pts, speed
    warnings.warn(f"{source}: requested speed {float(np.max(asked)):g} m/s is more than this "
                  f"chair's design holds: capped to {held:.3g} m/s (the tasks' speed scale "
                  f"{limits.task_speed_scale:.3g} chosen by train for this chair)", PathWarning,
                  stacklevel=3)
    out = pts.copy()
    out[:, 2] = np.where(np.isfinite(out[:, 2]), np.minimum(out[:, 2], held), np.nan)
    return out, min(speed, held)


def task_speed(task: str, limits: Limits) -> float:
    """The cruising speed [m/s] of a reference task on a chair with ``limits``.

    The task's speed on the paper's chair (square 0.5 m/s, door 0.4 m/s, a waypoint path
    without speeds 0.5 m/s) as the same fraction
    of the chair's v_max (:data:`TASK_SPEED_FRACTION`): the tasks ask of every chair what
    they ask of the paper's; times ``limits.task_speed_scale`` when the design chose a slower
    speed for a chair whose drive loops cannot hold the tasks at that share.

    >>> from chairpilot.runtime.model import load_model
    >>> task_speed("square", load_model().limits), task_speed("door", load_model().limits)
    (0.5, 0.4)
    """
    scale = 1.0 if limits.task_speed_scale is None else limits.task_speed_scale
    return round(TASK_SPEED_FRACTION[task] * limits.v_max * scale, 12)


# --------------------------------------------------------------------------- speed profiles

def _profile(s: np.ndarray, cap: np.ndarray, acc: float, window: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time-parametrise a rest-to-rest motion over arc length ``s`` under speed ``cap``.

    Returns (t, s(t), v(t)) on the grid ``t = k DT``: v starts and ends at 0 and is the box
    average over ``window`` of the acceleration-limited v^2 profile.
    """
    ds = np.diff(s)
    u = np.minimum(cap, np.inf) ** 2
    u[0] = u[-1] = 0.0
    v = np.sqrt(np.maximum(np.array(_accel_limited(u.tolist(), ds.tolist(), 2.0 * acc)), 0.0))
    vm = 0.5 * (v[1:] + v[:-1])
    dt = np.where(vm > 0, ds / np.maximum(vm, 1e-12), 0.0)
    tt = np.concatenate([[0.0], np.cumsum(dt)])
    fine = 0.1 * DT
    tf = np.arange(0.0, tt[-1] + fine, fine)
    vf = np.interp(tf, tt, v)
    n_w = max(1, int(round(window / fine)))
    vp = np.concatenate([np.zeros(n_w), vf, np.zeros(n_w)])
    c = np.concatenate([[0.0], np.cumsum(vp)])
    va = (c[n_w:] - c[:-n_w]) / n_w  # average of the n_w samples ending at each index
    sa = np.concatenate([[0.0], np.cumsum(0.5 * (va[1:] + va[:-1]) * fine)])
    sa *= s[-1] / sa[-1] if sa[-1] > 0 else 1.0  # remove the quadrature's tiny distance error
    tg = np.arange(len(va)) * fine
    k = int(math.ceil(tg[-1] / DT - 1e-9))
    t = np.arange(k + 1) * DT
    return t, np.interp(t, tg, sa), np.interp(t, tg, va)


def _accel_limited(u: list[float], ds: list[float], two_acc: float) -> list[float]:
    """The squared speeds ``u`` (a list, changed in place and returned) lowered so that they
    rise and fall along the steps ``ds`` by at most ``two_acc`` ds: a forward pass (accelerate
    at most at acc), then a backward one (decelerate at most at acc). On floats: the same
    operations as on numpy's scalars, without their indexing; ``c if c < a else a`` is
    ``min(a, c)`` (the first unless the second is smaller)."""
    prev = u[0]
    for i in range(len(u) - 1):
        a, c = u[i + 1], prev + two_acc * ds[i]
        prev = u[i + 1] = c if c < a else a
    prev = u[-1]
    for i in range(len(u) - 2, -1, -1):
        a, c = u[i], prev + two_acc * ds[i]
        prev = u[i] = c if c < a else a
    return u


@dataclass(frozen=True)
class _Piece:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray
    w: np.ndarray


def _moving_piece(path: _Path, v_nominal: np.ndarray | float, limits: Limits, scale: float,
                  wheelbase: float | None) -> _Piece:
    m = MARGIN
    k, dk = np.abs(path.kappa), np.abs(path.dkappa)
    cap = np.minimum(np.broadcast_to(v_nominal, path.s.shape).astype(float),
                     m["v"] * limits.v_max)
    with np.errstate(divide="ignore"):
        cap = np.minimum(cap, np.where(k > 0, m["w"] * limits.w_max / k, np.inf))
        cap = np.minimum(cap, np.where(dk > 0, np.sqrt(m["alpha"] * limits.alpha_max / dk),
                                       np.inf))
        # the angular jerk of a constant speed along the path: v^3 |kappa''|
        ddk = np.abs(np.gradient(path.dkappa, path.s)) if len(path.s) > 2 else 0.0 * k
        cap = np.minimum(cap, np.where(ddk > 0, np.cbrt(m["jerk"] * limits.angular_jerk_max
                                                        / np.maximum(ddk, 1e-300)), np.inf))
    if wheelbase is not None:
        cap = np.minimum(cap, m["wheel"] * limits.wheel_speed_max / (1.0 + 0.5 * wheelbase * k))
    cap = cap * scale
    acc = m["a"] * limits.a_max * scale
    window = max(WINDOW, 2.0 * acc / (m["jerk"] * limits.jerk_max))
    t, s_t, v_t = _profile(path.s, cap, acc, window)
    th = np.interp(s_t, path.s, path.theta)
    return _Piece(t, np.interp(s_t, path.s, path.x), np.interp(s_t, path.s, path.y), th,
                  v_t, np.interp(s_t, path.s, path.kappa) * v_t)


def _turn_piece(x: float, y: float, th0: float, turn: float, limits: Limits,
                scale: float) -> _Piece:
    m = MARGIN
    ang = np.linspace(0.0, abs(turn), max(3, int(abs(turn) / 0.002)))
    acc = m["alpha"] * limits.alpha_max * scale
    window = max(WINDOW, 2.0 * acc / (m["jerk"] * limits.angular_jerk_max))
    t, a_t, w_t = _profile(ang, np.full(ang.shape, m["turn_w"] * limits.w_max * scale), acc,
                           window)
    sg = math.copysign(1.0, turn)
    n = len(t)
    return _Piece(t, np.full(n, x), np.full(n, y), th0 + sg * a_t, np.zeros(n), sg * w_t)


def _join(pieces: Sequence[_Piece]) -> _Piece:
    cols: dict[str, list[np.ndarray]] = {k: [] for k in ("t", "x", "y", "theta", "v", "w")}
    t0 = 0.0
    for i, p in enumerate(pieces):
        sl = slice(0 if i == 0 else 1, None)
        cols["t"].append(p.t[sl] + t0)
        for k in ("x", "y", "theta", "v", "w"):
            cols[k].append(getattr(p, k)[sl])
        t0 += float(p.t[-1])
    out = {k: np.concatenate(v) for k, v in cols.items()}
    out["t"] = np.arange(len(out["t"])) * DT  # exact uniform grid
    return _Piece(**out)


def check_limits(traj: Trajectory, limits: Limits, *, wheelbase: float | None = None,
                 tol: float = 1e-6) -> dict[str, float]:
    """Largest |v|, |w|, |dv/dt|, |dw/dt|, |jerk| (and wheel rim speed) along ``traj``,
    as fractions of the limits (finite differences on the grid); <= 1 means feasible."""
    dt = traj.dt
    a = np.diff(traj.v) / dt
    al = np.diff(traj.w) / dt
    out = {
        "v": float(np.max(np.abs(traj.v))) / limits.v_max,
        "w": float(np.max(np.abs(traj.w))) / limits.w_max,
        "a": float(np.max(np.abs(a))) / limits.a_max,
        "alpha": float(np.max(np.abs(al))) / limits.alpha_max,
        "jerk": float(np.max(np.abs(np.diff(a)) / dt)) / limits.jerk_max if len(a) > 1 else 0.0,
        "angular_jerk": (float(np.max(np.abs(np.diff(al)) / dt)) / limits.angular_jerk_max
                         if len(al) > 1 else 0.0),
    }
    if wheelbase is not None:
        rim = np.abs(traj.v) + 0.5 * wheelbase * np.abs(traj.w)
        out["wheel"] = float(np.max(rim)) / limits.wheel_speed_max
    return {k: v - tol if v > 1.0 and v - tol <= 1.0 else v for k, v in out.items()}


def _build(make_pieces, path_xy: np.ndarray, limits: Limits, *, name: str,
           wheelbase: float | None, door: Door | None = None, params: dict | None = None,
           footprint: Footprint | None = None) -> Trajectory:
    """Build pieces at decreasing scale until every limit holds on the sampled trajectory."""
    worst: dict[str, float] = {}
    for attempt in range(BUILD_ATTEMPTS):
        scale = 0.9 ** attempt
        p = _join(make_pieces(scale))
        tr = Trajectory(_ro(p.t), _ro(p.x), _ro(p.y), _ro(p.theta), _ro(p.v), _ro(p.w),
                        _ro(path_xy), name=name, door=door, params=dict(params or {}),
                        footprint=footprint if footprint is not None else Footprint())
        worst = check_limits(tr, limits, wheelbase=wheelbase)
        if all(v <= 1.0 for v in worst.values()):
            return tr
    key = max(worst, key=lambda k: worst[k])
    raise PathError(f"{name}: cannot make the reference feasible ({key} reaches "
                    f"{worst[key]:.2f} x its limit)")


def _simplify(path: _Path, *, dtheta: float = 0.004, spacing: float = 0.2) -> np.ndarray:
    """The path polyline keeping a vertex per ``dtheta`` [rad] of turning or ``spacing`` [m]
    of length (and the ends).

    The chord error of a segment of length L turning by at most dtheta is <= L dtheta / 8
    (1e-4 m) and <= R dtheta^2 / 8 on an arc of radius R (2e-6 m for R = 1 m): exact enough
    for the cross-track error, and far fewer segments to search than the dense path.
    """
    turned = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(path.theta)))])
    b1, b2 = np.floor(turned / dtheta), np.floor(path.s / spacing)
    keep = np.concatenate([[True], (b1[1:] != b1[:-1]) | (b2[1:] != b2[:-1])])
    keep[-1] = True
    return np.column_stack([path.x[keep], path.y[keep]])


def _check_positive(name: str, value: float, what: str) -> float:
    v = float(value)
    if not math.isfinite(v) or v <= 0:
        raise PathError(f"{name}: {what} must be a positive number, got {value!r}")
    return v


def _check_extent(name: str, length: float, min_duration: float) -> None:
    """Refuse a path longer than :data:`MAX_PATH_LENGTH_M` or whose reference would last
    longer than :data:`MAX_DURATION_S` (``min_duration`` [s] is a lower bound of it), before
    any sampling is done."""
    if not length <= MAX_PATH_LENGTH_M:
        raise PathError(f"{name}: the path is {length:.6g} m long; one run follows at most "
                        f"{MAX_PATH_LENGTH_M:g} m (split a longer task into several paths)")
    if not min_duration <= MAX_DURATION_S:
        raise PathError(f"{name}: following the path would take at least "
                        f"{min_duration / 3600.0:.3g} h; one run lasts at most "
                        f"{MAX_DURATION_S / 3600.0:g} h (raise the speeds or split the path)")


def _check_duration(tr: Trajectory) -> Trajectory:
    """The built reference, refused when it lasts longer than :data:`MAX_DURATION_S`."""
    if tr.duration > MAX_DURATION_S:
        raise PathError(f"{tr.name}: the reference lasts {tr.duration / 3600.0:.3g} h; one run "
                        f"lasts at most {MAX_DURATION_S / 3600.0:g} h (split the path)")
    return tr


def parse_start_pose(text: str, *, what: str = "--start") -> tuple[float, float, float]:
    """``"X,Y,THETA"`` -> (x [m], y [m], theta [rad]), all finite.

    >>> parse_start_pose("10, 10, 1.5708")
    (10.0, 10.0, 1.5708)
    """
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise PathError(f"{what} {text!r}: expected X,Y,THETA (x and y in metres, the heading "
                        "theta in radians from the x axis)")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise PathError(f"{what} {text!r}: X, Y and THETA must be numbers [m, m, rad]") from None
    if not all(math.isfinite(v) for v in vals):
        raise PathError(f"{what} {text!r}: X, Y and THETA must be finite")
    return vals[0], vals[1], vals[2]


def check_start_pose(traj: Trajectory, start: Sequence[float] | None = None, *,
                     what: str = "--start") -> tuple[float, float, float]:
    """The pose the chair starts a run of ``traj`` from: ``start`` when given, else the path's
    own start pose (the first waypoint, heading towards the second).

    A run never swerves to reach its path: a ``start`` farther than
    :data:`START_TOLERANCE_M` or :data:`START_TOLERANCE_RAD` from the path's start pose is
    refused (:class:`PathError`, one line naming both poses).
    """
    ref = traj.start_pose
    if start is None:
        return ref
    x, y, th = (float(c) for c in start)
    if not all(math.isfinite(c) for c in (x, y, th)):
        raise PathError(f"{what} ({x}, {y}, {th}): the start pose must be finite")
    dist = math.hypot(x - ref[0], y - ref[1])
    dth = abs(math.remainder(th - ref[2], 2.0 * math.pi))
    if dist > START_TOLERANCE_M or dth > START_TOLERANCE_RAD:
        raise PathError(
            f"{what} ({x:g}, {y:g}, {th:.4g} rad) is {dist:.3g} m and {math.degrees(dth):.3g} "
            f"deg from the start of {traj.name} ({ref[0]:.4g}, {ref[1]:.4g}, {ref[2]:.4g} rad); "
            f"the chair must stand within {START_TOLERANCE_M:g} m and "
            f"{math.degrees(START_TOLERANCE_RAD):g} deg of it (a run does not swerve to reach "
            "its path)")
    return x, y, th


# --------------------------------------------------------------------------- generators

def square_trajectory(*, side: float = 10.0, speed: float | None = None,
                      corner_radius: float = 1.0,
                      ccw: bool = True, stop_and_turn: bool = False, limits: Limits,
                      wheelbase: float | None = None) -> Trajectory:
    """The square task: ``side`` x ``side`` [m] from the corner (0, 0) heading +x.

    Parameters
    ----------
    side : float
        [m]
    speed : float, optional
        cruising speed [m/s] (lowered where a limit demands; a :class:`PathWarning` when it is
        above what the chair may use); default :func:`task_speed` (0.5 m/s on the paper's
        chair, the same fraction of v_max on another).
    corner_radius : float
        smallest radius of curvature of the rounded corners [m]; ignored with ``stop_and_turn``.
    ccw : bool
        counter-clockwise (left turns, y > 0) or clockwise.
    stop_and_turn : bool
        stop at each corner and turn on the spot instead of rounding it.
    limits : Limits
    wheelbase : float, optional
        [m]; when given the rim speed of either wheel is kept within ``wheel_speed_max``.
    """
    side = _check_positive("square", side, "side")
    speed = _check_positive("square", task_speed("square", limits) if speed is None else speed,
                            "speed")
    _warn_speed("square", speed, limits)
    corner_radius = _check_positive("square", corner_radius, "corner_radius")
    _check_extent("square", 4.0 * side, 4.0 * side / min(speed, MARGIN["v"] * limits.v_max))
    sg = 1.0 if ccw else -1.0
    pts = np.array([[0.0, 0.0], [side, 0.0], [side, sg * side], [0.0, sg * side], [0.0, 0.0]])
    params = dict(side=side, speed=speed, corner_radius=corner_radius, ccw=ccw,
                  stop_and_turn=stop_and_turn)
    if not stop_and_turn:
        geo, radii = _polyline_geometry(pts, corner_radius, source="square")
        params["corner_radii"] = radii.tolist()
        xy = _simplify(geo)
        return _check_duration(_build(
            lambda sc: [_moving_piece(geo, speed, limits, sc, wheelbase)], xy, limits,
            name="square", wheelbase=wheelbase, params=params))
    legs = [_straight(side, float(pts[i, 0]), float(pts[i, 1]), i * sg * math.pi / 2)
            for i in range(4)]

    def pieces(sc):
        out = []
        for i, leg in enumerate(legs):
            out.append(_moving_piece(leg, speed, limits, sc, wheelbase))
            if i < 3:
                out.append(_turn_piece(*pts[i + 1], i * sg * math.pi / 2, sg * math.pi / 2,
                                       limits, sc))
        return out
    return _check_duration(_build(pieces, pts.copy(), limits, name="square",
                                  wheelbase=wheelbase, params=params))


def door_trajectory(*, limits: Limits, door: Door = Door(), start_x: float = 0.0,
                    lane_start: float = 1.5, lane_end: float = 4.5, stop_x: float = 8.0,
                    speed: float | None = None, wheelbase: float | None = None,
                    footprint: Footprint | None = None) -> Trajectory:
    """The door-passing task (a decision where the paper is silent).

    The chair starts at (``start_x``, 0) heading +x, moves across to y = ``door.center_y`` by a
    smooth lane change between x = ``lane_start`` and ``lane_end`` (y follows a septic
    smoothstep in x: curvature and its derivative are continuous), passes the door in the wall
    x = ``door.wall_x`` and stops at x = ``stop_x``. Lengths [m], speed [m/s] (default
    :func:`task_speed`: 0.4 m/s on the paper's chair). ``footprint``
    is the chair's outline whose clearance to the door frame is measured (default: the
    paper's chair).
    """
    speed = _check_positive("door", task_speed("door", limits) if speed is None else speed,
                            "speed")
    _warn_speed("door", speed, limits)
    if not start_x < lane_start < lane_end <= door.wall_x < stop_x:
        raise PathError("door: need start_x < lane_start < lane_end <= wall_x < stop_x, got "
                        f"{start_x}, {lane_start}, {lane_end}, {door.wall_x}, {stop_x}")
    h = door.center_y
    _check_extent("door", stop_x - start_x,
                  (stop_x - start_x) / min(speed, MARGIN["v"] * limits.v_max))
    xs = np.arange(start_x, stop_x + 1e-4 * DS, 0.2 * DS)
    u = np.clip((xs - lane_start) / (lane_end - lane_start), 0.0, 1.0)
    span = lane_end - lane_start
    y = h * _smoothstep(u)
    y1 = h / span * 140.0 * u**3 * (1 - u) ** 3
    y2 = h / span**2 * 420.0 * u**2 * (1 - u) ** 2 * (1 - 2 * u)
    ds = np.hypot(np.diff(xs), np.diff(y))
    s = np.concatenate([[0.0], np.cumsum(ds)])
    geo = _Path(s, xs, y, np.arctan(y1), y2 / (1.0 + y1**2) ** 1.5)
    params = dict(speed=speed, lane_start=lane_start, lane_end=lane_end, stop_x=stop_x,
                  wall_x=door.wall_x, door_center_y=door.center_y, door_width=door.width)
    return _check_duration(_build(
        lambda sc: [_moving_piece(geo, speed, limits, sc, wheelbase)], _simplify(geo), limits,
        name="door", wheelbase=wheelbase, door=door, params=params, footprint=footprint))


def read_waypoints(path: str | Path) -> np.ndarray:
    """Read a waypoint CSV: header ``x,y`` and optional ``v``; one row per waypoint.
    (:func:`waypoint_lines` gives each waypoint's line.)

    Returns an (N, 3) array (x [m], y [m], v [m/s] or NaN when the column is absent).
    Blank lines and lines starting with ``#`` are skipped.

    Raises
    ------
    PathError
        naming the file and line: unreadable file, missing/unknown columns, non-numeric,
        non-finite or non-positive speeds, repeated consecutive points, fewer than 2 points.
    """
    return _read_waypoint_rows(path)[0]


def waypoint_lines(path: str | Path) -> tuple[int, ...]:
    """The line of each waypoint of a waypoint CSV (see :func:`read_waypoints`)."""
    return _read_waypoint_rows(path)[1]


def _read_waypoint_rows(path: str | Path) -> tuple[np.ndarray, tuple[int, ...]]:
    p = Path(path)
    rows = _content_lines(p)
    cols = _waypoint_columns(p, *rows[0])
    lines: list[int] = []
    out: list[tuple[float, float, float]] = []
    for lineno, line in rows[1:]:
        vals = _waypoint_values(p, lineno, line, cols)
        if out and math.hypot(vals["x"] - out[-1][0], vals["y"] - out[-1][1]) < 1e-6:
            raise PathError(f"{p}: line {lineno}: repeats the previous waypoint")
        out.append((vals["x"], vals["y"], vals.get("v", math.nan)))
        lines.append(lineno)
    if len(out) < 2:
        raise PathError(f"{p}: needs at least 2 waypoints, got {len(out)}")
    return np.array(out), tuple(lines)


def check_waypoint_speeds(pts: np.ndarray, *, limits: Limits, source: str,
                          lines: Sequence[int] | None = None, clip: bool = False) -> np.ndarray:
    """Waypoint speeds ``pts[:, 2]`` [m/s] above the chair's ``v_max``: refused (one line
    naming the waypoint's line), or with ``clip`` limited to ``v_max`` with one
    :class:`chairpilot.runtime.errors.ChairpilotWarning` each. Returns the points (clipped)."""
    v = pts[:, 2]
    above = np.flatnonzero(np.isfinite(v) & (v > limits.v_max))
    if above.size == 0:
        return pts
    where = [f"line {lines[int(i)]}" if lines is not None else f"waypoint {int(i) + 1}"
             for i in above]
    if not clip:
        first = int(above[0])
        more = f" (and {above.size - 1} more)" if above.size > 1 else ""
        raise PathError(f"{source}: {where[0]}: v = {v[first]:g} m/s is above the chair's v_max = "
                        f"{limits.v_max:g} m/s{more}; lower it, or give --clip-speeds to limit "
                        "the waypoint speeds to v_max")
    for w, k in zip(where, above):
        warnings.warn(f"{source}: {w}: v = {v[k]:g} m/s is above the chair's v_max = "
                      f"{limits.v_max:g} m/s: limited to {limits.v_max:g} m/s (--clip-speeds)",
                      ChairpilotWarning, stacklevel=2)
    out = pts.copy()
    out[above, 2] = limits.v_max
    return out


def _content_lines(p: Path) -> list[tuple[int, str]]:
    """(line number, text) of the non-blank, non-comment lines; at least one."""
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise PathError(f"{p}: path file not found (expected square, door or a CSV)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise PathError(f"{p}: cannot read path file ({exc.__class__.__name__})") from None
    rows = [(i + 1, line) for i, line in enumerate(text.splitlines())
            if line.strip() and not line.lstrip().startswith("#")]
    if not rows:
        raise PathError(f"{p}: empty waypoint file (expected a header x,y[,v])")
    return rows


def _waypoint_columns(p: Path, hline: int, header: str) -> list[str]:
    cols = [c.strip().lower() for c in next(csv.reader([header]))]
    for c in cols:
        if c not in ("x", "y", "v"):
            raise PathError(f"{p}: line {hline}: unknown column {c!r} (expected x, y and "
                            "optionally v)")
    if "x" not in cols or "y" not in cols or len(set(cols)) != len(cols):
        raise PathError(f"{p}: line {hline}: header must name columns x and y once each "
                        f"(optionally v), got {header.strip()!r}")
    return cols


def _waypoint_values(p: Path, lineno: int, line: str, cols: list[str]) -> dict[str, float]:
    cells = [c.strip() for c in next(csv.reader([line]))]
    if len(cells) != len(cols):
        raise PathError(f"{p}: line {lineno}: expected {len(cols)} values "
                        f"({','.join(cols)}), got {len(cells)}")
    vals = {}
    for c, cell in zip(cols, cells):
        try:
            val = float(cell)
        except ValueError:
            raise PathError(f"{p}: line {lineno}: {c} = {cell!r} is not a number") from None
        if not math.isfinite(val):
            raise PathError(f"{p}: line {lineno}: {c} = {cell!r} is not finite")
        vals[c] = val
    if "v" in vals and vals["v"] <= 0:
        raise PathError(f"{p}: line {lineno}: v = {vals['v']!r} must be positive [m/s]")
    return vals


def waypoint_trajectory(points, *, limits: Limits, speed: float | None = None,
                        tolerance: float = WAYPOINT_TOLERANCE, wheelbase: float | None = None,
                        name: str | None = None, clip_speeds: bool = False) -> Trajectory:
    """A smooth, feasible reference near user waypoints.

    Parameters
    ----------
    points : str, Path or array_like (N, 2) or (N, 3)
        a waypoint CSV (see :func:`read_waypoints`) or the points (x, y[, v]) [m, m, m/s].
    limits : Limits
    speed : float, optional
        cruising speed where no ``v`` is given [m/s] (default :func:`task_speed` of
        ``"path"``: 0.5 m/s on the paper's chair); speeds above the limits are lowered, with
        a :class:`PathWarning` naming the speed the chair cannot hold. On a design that chose
        a slower tasks' speed for the chair (``limits.task_speed_scale``), this speed and the
        waypoint speeds are capped to :func:`task_speed` of ``"path"`` (a
        :class:`PathWarning` naming the requested and the held speed).
    tolerance : float
        the path passes within this of every waypoint [m] (:data:`WAYPOINT_TOLERANCE`).
    clip_speeds : bool
        a waypoint speed ``v`` above ``limits.v_max`` is limited to it with a warning
        (default: refused, :func:`check_waypoint_speeds`).

    The path is a smoothing quintic spline near the waypoints (:mod:`chairpilot.runtime.spline`):
    curvature and its rate are continuous, dense waypoints along an arc give that arc, and a
    sharp corner is rounded as tightly as the tolerance asks (the speed profile slows for
    it). The waypoints are in a world frame: the reference starts at the first waypoint
    heading towards the second (where the chair must stand, see :func:`check_start_pose`) and
    stops at the last. The speed ``v`` of waypoint i applies on the leg from i to i + 1 (the
    profile smooths the changes).
    """
    source = name
    lines: tuple[int, ...] | None = None
    if isinstance(points, (str, Path)):
        source = source or str(points)
        pts, lines = _read_waypoint_rows(points)
    else:
        source = source or "waypoints"
        pts = np.asarray(points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] not in (2, 3) or len(pts) < 2:
            raise PathError(f"{source}: waypoints must be an (N, 2) or (N, 3) array, N >= 2")
        if not np.all(np.isfinite(pts[:, :2])):
            raise PathError(f"{source}: waypoints contain NaN or Inf")
        if pts.shape[1] == 2:
            pts = np.column_stack([pts, np.full(len(pts), np.nan)])
        legs = np.hypot(*np.diff(pts[:, :2], axis=0).T)
        if np.any(legs < 1e-6):
            raise PathError(f"{source}: point {int(np.argmin(legs)) + 2} repeats the previous one")
    speed = _check_positive(source, task_speed("path", limits) if speed is None else speed,
                            "speed")
    tolerance = _check_positive(source, tolerance, "tolerance")
    # speeds above v_max are refused or clipped (with their own warning) by
    # check_waypoint_speeds; the others above what the reference may use are reported here
    col = pts[:-1, 2]
    asked = np.concatenate([col[np.isfinite(col) & (col <= limits.v_max)],
                            [speed] if np.any(~np.isfinite(col)) else []])
    pts = check_waypoint_speeds(pts, limits=limits, source=source, lines=lines,
                                clip=clip_speeds)
    pts, speed = _cap_to_designed(pts, speed, limits, source)
    if len(asked):  # (what is left after the design's cap: that one warning is enough)
        _warn_speed(source, min(float(np.max(asked)), float(np.nanmax(
            np.concatenate([pts[:-1, 2], [speed]])))), limits)
    xy = pts[:, :2]
    vs = np.where(np.isfinite(pts[:, 2]), pts[:, 2], speed)
    legs = np.hypot(*np.diff(xy, axis=0).T)
    _check_extent(source, float(legs.sum()),
                  float(np.sum(legs / np.minimum(vs[:-1], MARGIN["v"] * limits.v_max))))
    geo, u, err = _spline_geometry(xy, tolerance, source=source)
    # speed of the leg each path sample belongs to (by the waypoints' polyline parameter)
    bounds = np.concatenate([[0.0], np.cumsum(legs)])
    leg_of = np.clip(np.searchsorted(bounds, u, side="right") - 1, 0, len(legs) - 1)
    v_nom = vs[:-1][leg_of]
    params = dict(speed=speed, tolerance=tolerance, n_waypoints=len(pts),
                  max_waypoint_distance=float(np.max(err)), smoothing="quintic P-spline")
    return _check_duration(_build(
        lambda sc: [_moving_piece(geo, v_nom, limits, sc, wheelbase)], _simplify(geo), limits,
        name=source, wheelbase=wheelbase, params=params))


def load_path(spec: str, *, limits: Limits, wheelbase: float | None = None,
              footprint: Footprint | None = None, clip_speeds: bool = False) -> Trajectory:
    """The reference for ``--path``: ``"square"``, ``"door"`` or a waypoint CSV file (its
    speeds above ``v_max`` refused, or limited with ``clip_speeds``).

    ``footprint``: the chair's outline (the design's), carried by the trajectory for the door
    clearance and the collision checks; default the paper's chair.
    """
    if spec == "square":
        return replace(square_trajectory(limits=limits, wheelbase=wheelbase),
                       footprint=footprint or Footprint())
    if spec == "door":
        return door_trajectory(limits=limits, wheelbase=wheelbase, footprint=footprint)
    p = Path(spec)
    if p.suffix.lower() != ".csv" and not p.exists():
        raise PathError(f"unknown path {spec!r} (expected square, door or a waypoint CSV file)")
    return replace(waypoint_trajectory(p, limits=limits, wheelbase=wheelbase,
                                       clip_speeds=clip_speeds),
                   footprint=footprint or Footprint())
