"""The collision monitor as it was before its per-step cost was cut: the oracle of the property
test in test_collision.py (the new monitor must decide exactly as this one on any scan and
command). A verbatim copy of its decision code; not imported by the project.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from chairpilot.runtime.model import Limits
from chairpilot.runtime.trajectory import Footprint



class Action(StrEnum):
    """What the monitor did to the command this period (the log's ``monitor`` column)."""

    NONE = "none"  # the command passed unchanged
    SLOWDOWN = "slowdown"  # a point in the slowdown zone, approached
    APPROACH = "approach"  # the time to collision (or the braking distance) scaled it
    STOP = "stop"  # stopped: the stop zone, or no recent scan


@dataclass(frozen=True, kw_only=True)
class MonitorConfig:
    """The monitor's zones and the chair's braking (build with :func:`monitor_config`).

    Attributes
    ----------
    footprint : the chair's rectangle (axle at the origin)
    stop_margin [m] : growth of the footprint for the stop zone
    slowdown_margin [m] : length of the slowdown zone ahead of (behind) the footprint
    slowdown_scale : the command's factor in the slowdown zone
    ttc_s [s] : the approach zone's time to collision
    a_dec [m/s^2], alpha_dec [rad/s^2] : the chair's deceleration (the S4 limits)
    latency_s [s] : from the command to the start of braking (drive lag, jerk onset)
    step_m [m], step_rad [rad] : resolution of the propagation along the arc
    range_min [m], range_max [m] : returns outside are none
    scan_timeout_s [s] : an older scan stops the chair
    v_max [m/s], w_max [rad/s] : the chair's limits: a scan keeps only the points the footprint
        can reach before the next scan is due (the monitor's farthest concern)
    """

    footprint: Footprint = Footprint()
    stop_margin: float = 0.05
    slowdown_margin: float = 0.4
    slowdown_scale: float = 0.5
    ttc_s: float = 1.2
    a_dec: float = 0.8
    alpha_dec: float = 2.0
    latency_s: float = 0.3
    step_m: float = 0.04
    step_rad: float = 0.04
    range_min: float = 0.05
    range_max: float = 8.0
    scan_timeout_s: float = 0.3
    v_max: float = 1.2
    w_max: float = 1.5
    # derived: the footprint's box (x0, x1, y0, y1) and its largest corner distance
    _box: tuple[float, float, float, float] = field(init=False, repr=False, compare=False)
    _radius: float = field(init=False, repr=False, compare=False)
    _keep: float = field(init=False, repr=False, compare=False)

    @property
    def keep_radius(self) -> float:
        """[m] how far from the chair a scan's point can matter before the next scan is due."""
        return self._keep

    def __post_init__(self) -> None:
        for name in ("stop_margin", "slowdown_margin", "ttc_s", "a_dec", "alpha_dec",
                     "step_m", "step_rad", "range_max", "scan_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"collision monitor: {name} = {value!r} must be positive")
        if not 0.0 <= self.slowdown_scale <= 1.0:
            raise ValueError(f"collision monitor: slowdown_scale = {self.slowdown_scale!r} "
                             "is outside [0, 1]")
        if self.slowdown_margin < self.stop_margin:
            raise ValueError("collision monitor: slowdown_margin must be at least stop_margin")
        fp = self.footprint
        box = (-fp.axle_from_rear, fp.length - fp.axle_from_rear, -fp.width / 2, fp.width / 2)
        object.__setattr__(self, "_box", box)
        radius = math.hypot(max(-box[0], box[1]), box[3])
        object.__setattr__(self, "_radius", radius)
        # the longest horizon at full speed (braking from v_max after the latency, or the
        # time to collision), the travel until the scan is stale, the footprint and its zones
        horizon = max(self.ttc_s, self.latency_s + max(self.v_max / self.a_dec,
                                                       self.w_max / self.alpha_dec))
        # (a point of the footprint never gets farther from where the axle was than v t + r)
        object.__setattr__(self, "_keep", self.v_max * (horizon + self.scan_timeout_s)
                           + radius + self.slowdown_margin)


def monitor_config(limits: Limits | None = None, *, footprint: Footprint = Footprint(),
                   **overrides: float) -> MonitorConfig:
    """The monitor for a chair: its deceleration from ``limits`` (the model's ``[limits]``)."""
    base = {} if limits is None else {"a_dec": float(limits.a_max),
                                      "alpha_dec": float(limits.alpha_max),
                                      "v_max": float(limits.v_max),
                                      "w_max": float(limits.w_max)}
    base.update(overrides)
    return MonitorConfig(footprint=footprint, **base)


class Scan(NamedTuple):
    """One 2D range scan: ``ranges`` [m] (inf or NaN: no return) at ``angles`` [rad] in the
    chair frame, measured at time ``t`` [s] about ``origin`` (x, y) [m] in the chair frame."""

    t: float
    ranges: np.ndarray
    angles: np.ndarray
    origin: tuple[float, float] = (0.0, 0.0)


class MonitorState(NamedTuple):
    """The last scan's points in the odometry frame (X, Y arrays) and its time [s] (None: no
    scan yet)."""

    t: float | None = None
    X: np.ndarray = np.zeros(0)
    Y: np.ndarray = np.zeros(0)


class MonitorOutput(NamedTuple):
    """What :func:`monitor_step` did: the ``action``, the ``scale`` applied to the command, the
    smallest clearance [m] between the footprint and a point of the scan (inf: none), and the
    time to collision at the full command [s] (inf: none within the horizon)."""

    action: Action
    scale: float
    clearance: float
    ttc: float


def monitor_init() -> MonitorState:
    """No scan yet."""
    return MonitorState()


def monitor_observe(config: MonitorConfig, state: MonitorState, scan: Scan | None,
                    pose: tuple[float, float, float]) -> MonitorState:
    """Store a new scan's points in the odometry frame (the chair at ``pose`` = (x, y, theta));
    the same scan again (same ``t``) or None keeps the state. Points farther than the chair can
    come at full speed before the scan is stale are dropped."""
    if scan is None or (state.t is not None and scan.t == state.t):
        return state
    r = np.asarray(scan.ranges, dtype=float)
    a = np.asarray(scan.angles, dtype=float)
    keep = (np.isfinite(r) & np.isfinite(a) & (r >= config.range_min)
            & (r <= min(config.range_max, config._keep)))
    r, a = r[keep], a[keep]
    px = scan.origin[0] + r * np.cos(a)
    py = scan.origin[1] + r * np.sin(a)
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    return MonitorState(t=float(scan.t), X=x + c * px - s * py, Y=y + s * px + c * py)


def footprint_clearance(config: MonitorConfig, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Distance [m] from points in the chair frame to the footprint rectangle (negative inside)."""
    x0, x1, y0, y1 = config._box
    dx = np.maximum(x0 - px, px - x1)
    dy = np.maximum(y0 - py, py - y1)
    out = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    return out + np.minimum(np.maximum(dx, dy), 0.0)


_PASS = MonitorOutput(Action.NONE, 1.0, math.inf, math.inf)


def monitor_step(config: MonitorConfig, state: MonitorState, pose: tuple[float, float, float],
                 v: float, w: float, *, t: float, v_now: float = 0.0, w_now: float = 0.0
                 ) -> tuple[float, float, MonitorOutput]:
    """The command (v [m/s], w [rad/s]) through the monitor at loop time ``t`` [s], the chair at
    ``pose`` (odometry), moving now at (v_now, w_now) (the current command: the chair brakes
    from there, whatever the new command). Returns (v, w, :class:`MonitorOutput`); v and w are
    the inputs times one factor in [0, 1]."""
    if state.t is None or t - state.t > config.scan_timeout_s:
        return 0.0, 0.0, MonitorOutput(Action.STOP, 0.0, math.nan, 0.0)
    if not (math.isfinite(v) and math.isfinite(w)):
        return 0.0, 0.0, MonitorOutput(Action.STOP, 0.0, math.nan, 0.0)
    if v == 0.0 and w == 0.0 or state.X.size == 0:
        return v, w, _PASS
    v_now = v_now if math.isfinite(v_now) else 0.0
    w_now = w_now if math.isfinite(w_now) else 0.0
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    dx, dy = state.X - x, state.Y - y
    px, py = c * dx + s * dy, c * dy - s * dx
    # the horizon (in seconds of the full command) covers the time to collision, and the
    # braking at the full command or from the chair's current motion along this arc
    rate = min(config.a_dec / abs(v) if v else math.inf,
               config.alpha_dec / abs(w) if w else math.inf)  # deceleration of the factor
    lat = config.latency_s
    r = config._radius  # the chair's speed along the arc: the corner's, now and commanded
    now = (max(math.copysign(v_now, v) if v else abs(v_now), 0.0) + r * abs(w_now)) / (
        abs(v) + r * abs(w))
    horizon = max(config.ttc_s, lat + 1.0 / rate, now * lat + now * now / (2.0 * rate))
    lane = _in_lane(config, px, py, v)
    near = _reachable(config, px, py, v, w, horizon) | lane
    if not near.any():
        return v, w, _PASS
    px, py, lane = px[near], py[near], lane[near]
    c0 = footprint_clearance(config, px, py)
    own = c0 < 0.0  # the chair itself
    if own.all():
        return v, w, _PASS
    if own.any():
        px, py, c0, lane = px[~own], py[~own], c0[~own], lane[~own]
    t_c, closer = _time_to_contact(config, px, py, c0, v, w, horizon, lane)
    scale = 1.0
    action = Action.NONE
    if closer:
        scale, action = config.slowdown_scale, Action.SLOWDOWN
    if t_c < horizon:
        brake = rate * (math.sqrt(lat * lat + 2.0 * t_c / rate) - lat)
        approach = min(t_c / config.ttc_s, brake)
        # the chair moves now at `now` times the command along this arc: if it cannot brake
        # from there before the contact, brake at once
        if now > approach and now * lat + now * now / (2.0 * rate) >= t_c:
            approach = 0.0
        if approach < scale:
            scale, action = approach, Action.STOP if approach <= 0.0 else Action.APPROACH
    if scale > 0.0 and _cannot_brake(config, state, pose, v, w, v_now, w_now):
        scale, action = 0.0, Action.STOP
    out = MonitorOutput(action, scale, float(np.min(c0)), t_c if t_c < horizon else math.inf)
    return v * scale, w * scale, out


def _cannot_brake(config: MonitorConfig, state: MonitorState, pose: tuple[float, float, float],
                  v: float, w: float, v_now: float, w_now: float) -> bool:
    """The chair's current motion (v_now, w_now), on another arc than the command's (a
    trembling hand's command swings while the chair still goes straight): would the footprint
    reach the stop zone of a point along that arc before the chair could brake from it?"""
    if v_now == 0.0 and w_now == 0.0:
        return False
    r = config._radius
    if abs(v * w_now - w * v_now) <= 0.05 * (abs(v) + r * abs(w)) * (abs(v_now) + r * abs(w_now)):
        return False  # (nearly) the command's arc: judged above
    rate = min(config.a_dec / abs(v_now) if v_now else math.inf,
               config.alpha_dec / abs(w_now) if w_now else math.inf)
    lat = config.latency_s
    brake = lat + 0.5 / rate  # seconds of the current motion until at rest
    x, y, th = pose
    c, s = math.cos(th), math.sin(th)
    dx, dy = state.X - x, state.Y - y
    px, py = c * dx + s * dy, c * dy - s * dx
    near = _reachable(config, px, py, v_now, w_now, brake)
    if not near.any():
        return False
    px, py = px[near], py[near]
    c0 = footprint_clearance(config, px, py)
    keep = c0 >= 0.0
    if not keep.any():
        return False
    t_now, _ = _time_to_contact(config, px[keep], py[keep], c0[keep], v_now, w_now, brake,
                                np.zeros(int(keep.sum()), dtype=bool))
    return t_now < brake


def _reachable(config: MonitorConfig, px: np.ndarray, py: np.ndarray, v: float, w: float,
               horizon: float) -> np.ndarray:
    """The points the footprint grown by the stop margin can come near within the horizon (a
    cheap superset: a band for a straight line, an annulus about the turning centre)."""
    m = config.stop_margin
    x0, x1, y0, y1 = config._box
    reach = abs(v) * horizon
    if abs(v) > 1e3 * abs(w):  # (nearly) straight
        lo, hi = (x0 - m, x1 + m + reach) if v > 0 else (x0 - m - reach, x1 + m)
        return (np.abs(py) <= y1 + config.stop_margin) & (px >= lo) & (px <= hi)
    R = v / w  # the turning centre (0, R)
    corners = ((x0, y0), (x1, y0), (x1, y1), (x0, y1))
    r_out = max(math.hypot(cx, cy - R) for cx, cy in corners) + m
    r_in = 0.0 if y0 <= R <= y1 else max(min(abs(R - y0), abs(R - y1)) - m, 0.0)
    d2 = px * px + (py - R) * (py - R)
    ring = (d2 <= r_out * r_out) & (d2 >= r_in * r_in)
    if abs(R) <= y1 + m:
        return ring  # the turning centre is in the grown footprint: it sweeps every angle
    # the sector the grown footprint sweeps about the turning centre: its own angular extent
    # (from its corners, relative to the chair's origin), widened by the turn w * horizon
    a0 = math.atan2(-R, 0.0)
    rel = [math.remainder(math.atan2(cy - R, cx) - a0, 2 * math.pi)
           for cx in (x0 - m, x1 + m) for cy in (y0 - m, y1 + m)]
    lo, hi = min(rel), max(rel)
    if w > 0:
        hi += w * horizon
    else:
        lo += w * horizon
    if hi - lo >= 2 * math.pi:
        return ring
    d = np.mod(np.arctan2(py - R, px) - (a0 + lo), 2 * math.pi)
    return ring & (d <= hi - lo)


def _in_lane(config: MonitorConfig, px: np.ndarray, py: np.ndarray, v: float) -> np.ndarray:
    """The points in the slowdown zone: the lane ahead when v > 0, behind when v < 0."""
    x0, x1, _, y1 = config._box
    lane = np.abs(py) <= y1 + config.stop_margin
    if v > 0.0:
        return lane & (px > x1) & (px <= x1 + config.slowdown_margin)
    if v < 0.0:
        return lane & (px < x0) & (px >= x0 - config.slowdown_margin)
    return np.zeros(px.shape, dtype=bool)


def _time_to_contact(config: MonitorConfig, px: np.ndarray, py: np.ndarray, c0: np.ndarray,
                     v: float, w: float, horizon: float, slow: np.ndarray
                     ) -> tuple[float, bool]:
    """(t_c, closer): the last sampled time [s] before the footprint, moving along the arc of
    (v, w), brings a point into the stop zone (or, for a point already in it, closer than now);
    the horizon when none. ``closer``: some point of ``slow`` (the slowdown zone) gets
    closer."""
    n = max(1, math.ceil(max(abs(v) * horizon / config.step_m,
                             abs(w) * horizon / config.step_rad)))
    tk = np.linspace(horizon / n, horizon, n)[:, None]  # (K, 1)
    th = w * tk
    if abs(w) > 1e-9:
        xk, yk = v / w * np.sin(th), v / w * (1.0 - np.cos(th))
    else:
        xk, yk = v * tk, np.zeros_like(tk)
    ck, sk = np.cos(th), np.sin(th)
    ox, oy = ck * xk + sk * yk, ck * yk - sk * xk  # the chair's origin in its later frames
    x0, x1, y0, y1 = config._box
    # the points in the chair's frame at each sampled time; their squared distance outside
    # the footprint (0 inside), compared with the squared threshold
    qx = ck * px + sk * py - ox
    qy = ck * py - sk * px - oy
    dx = np.maximum(np.maximum(x0 - qx, qx - x1), 0.0)
    dy = np.maximum(np.maximum(y0 - qy, qy - y1), 0.0)
    d2 = dx * dx + dy * dy
    threshold = np.maximum(np.minimum(config.stop_margin, c0 - 1e-3), 1e-4)
    contact = (d2 < threshold * threshold).any(axis=1)
    closer = False
    if slow.any():
        c = c0[slow] - 1e-3
        closer = bool((d2[:, slow] < c * c).any())
    if not contact.any():
        return horizon, closer
    k = int(np.argmax(contact))
    return (0.0 if k == 0 else float(tk[k - 1, 0])), closer
