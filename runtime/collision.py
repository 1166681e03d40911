"""The collision monitor: a 2D range scan around the chair's footprint, every period (S14).

Whatever the controller or the user asks, the monitor only ever **reduces** the motion command
(v, w) -- it scales both by one factor s in [0, 1], so the chair keeps the commanded arc (the
same curvature) and only goes slower along it. Three zones, all around the footprint rectangle
(:class:`chairpilot.runtime.trajectory.Footprint`, in the chair frame: x forward, y left, origin at the
drive axle's centre):

* **stop**: the footprint grown by ``stop_margin``. The command is stopped (s = 0) when it
  would bring a point the scan saw into that zone at once -- or, for a point already inside,
  any closer than it is now (a chair in the stop zone can always drive away);
* **slowdown**: the chair's lane ``slowdown_margin`` ahead of its front edge when driving
  forward (behind its rear edge when reversing), as wide as the stop zone: a point there that the
  command brings closer limits s to ``slowdown_scale``. It is no wider than the stop zone, so
  a door with 12.5 cm per side, or a 1.5 m corridor, does not slow a chair that passes straight;
* **approach**: the footprint is propagated along the commanded arc for ``ttc_s``; the first
  time t_c (at the full command) at which it would reach the stop zone of any point gives
  s <= t_c / ttc_s (the time to collision at the scaled command stays ``ttc_s``) and
  s <= what the chair can still brake from within t_c: ``s latency_s + s^2 / (2 a_r) <= t_c``
  with a_r the command's deceleration rate (a_dec / |v| or alpha_dec / |w|, the slower).

Points inside the bare footprint are the chair itself (its own frame, the user's legs) and are
ignored; ranges that are not finite or beyond ``range_max`` are no return. The braking is judged
from the chair's current motion too: a chair that moves faster than the scaled command along
the arc, and could not brake from that speed before the contact, gets s = 0 at once.

The scan arrives at its own rate (10-40 Hz) while the loop runs at 1/T: :func:`monitor_observe`
stores each new scan's points in the odometry frame (at the pose of that period), and every
:func:`monitor_step` moves them into the chair's current frame, so the chair's own motion between
scans is accounted for. A scan older than ``scan_timeout_s`` stops the chair (a blind monitor is
a stop, S14). The stored points are sorted by their distance from where the axle was, so a step
takes, with one search, only the prefix its sweep can reach (the region's farthest point from the
axle, plus the axle's travel since the scan); it works on them as complex numbers x + iy (a
rotation and a shift are one product and one difference).

Where it acts (:func:`chairpilot.runtime.loop.loop_step`): on the motion command the controller produced
(the tracker's targets in ``auto``, the joystick's in ``assist``), every period, before the S4
limiter shapes it: the final limits, the controlled stop and the S10 plausibility check then all
see the command the chair really gets, and a monitor stop decelerates at the chair's a_dec (the
braking term above accounts for it).

The scan interface of a backend (optional): ``scan() -> Scan | None``, the newest scan (ranges
[m] and angles [rad] in the chair frame, about the axle centre, or about ``origin`` there), or
None when there is none yet.

stdlib + numpy; pure functions and frozen records.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> cfg = monitor_config(load_model().limits)
>>> ang = np.radians(np.arange(360.0))
>>> scan = Scan(t=0.0, ranges=np.where(np.cos(ang) > 0.99, 1.5, np.inf), angles=ang)
>>> st = monitor_observe(cfg, monitor_init(), scan, (0.0, 0.0, 0.0))
>>> v, w, out = monitor_step(cfg, st, (0.0, 0.0, 0.0), 1.0, 0.0, t=0.0)
>>> 0.0 < v < 1.0, out.action.value
(True, 'approach')
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from .model import Limits
from .trajectory import Footprint

__all__ = ["Action", "MonitorConfig", "Scan", "MonitorState", "MonitorOutput",
           "monitor_config", "monitor_init", "monitor_observe", "monitor_step",
           "footprint_clearance"]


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
    # (half length, half width) x 1024, the footprint's centre: the sweep's constants
    _half: np.ndarray = field(init=False, repr=False, compare=False)
    _centre: complex = field(init=False, repr=False, compare=False)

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
        half = np.tile([0.5 * (box[1] - box[0]), 0.5 * (box[3] - box[2])], 1024)
        half.flags.writeable = False
        object.__setattr__(self, "_half", half)
        object.__setattr__(self, "_centre", complex(0.5 * (box[0] + box[1]),
                                                    0.5 * (box[2] + box[3])))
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
    scan yet); ``R``: each point's distance [m] from ``at``, the axle's position (odometry) when
    the scan was stored, ascending (the points are stored in that order: a step takes the
    prefix it can reach with one search)."""

    t: float | None = None
    X: np.ndarray = np.zeros(0)
    Y: np.ndarray = np.zeros(0)
    R: np.ndarray = np.zeros(0)
    at: tuple[float, float] = (0.0, 0.0)
    Z: np.ndarray = np.zeros(0, dtype=complex)  # X + iY (a step works on complex numbers)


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
    X, Y = x + c * px - s * py, y + s * px + c * py
    d = np.hypot(X - x, Y - y)
    order = np.argsort(d, kind="stable")
    Z = np.empty(order.size, dtype=complex)
    Z.real, Z.imag = X[order], Y[order]
    return MonitorState(t=float(scan.t), X=Z.real, Y=Z.imag, R=d[order],
                        at=(float(x), float(y)), Z=Z)


def _nearby(state: MonitorState, pose: tuple[float, float, float], bound: float) -> np.ndarray:
    """The stored points that can be within ``bound`` [m] of the axle, in the chair's frame at
    ``pose`` (complex, x + iy): a point farther than bound + the axle's travel since the scan
    from where the axle was then is farther than bound now (the triangle inequality; 1 um of
    slack for the rounding)."""
    x, y, th = pose
    ax, ay = state.at
    n = int(np.searchsorted(state.R, bound + math.hypot(x - ax, y - ay) + 1e-6, side="right"))
    if n == 0:
        return state.Z[:0]
    return (state.Z[:n] - complex(x, y)) * complex(math.cos(th), -math.sin(th))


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
    # the horizon (in seconds of the full command) covers the time to collision, and the
    # braking at the full command or from the chair's current motion along this arc
    rate = min(config.a_dec / abs(v) if v else math.inf,
               config.alpha_dec / abs(w) if w else math.inf)  # deceleration of the factor
    lat = config.latency_s
    r = config._radius  # the chair's speed along the arc: the corner's, now and commanded
    now = (max(math.copysign(v_now, v) if v else abs(v_now), 0.0) + r * abs(w_now)) / (
        abs(v) + r * abs(w))
    horizon = max(config.ttc_s, lat + 1.0 / rate, now * lat + now * now / (2.0 * rate))
    if not math.isfinite(horizon):  # a vanishing command on a moving chair (w ~ 1e-300)
        return 0.0, 0.0, MonitorOutput(Action.STOP, 0.0, math.nan, 0.0)
    found = _candidates(config, state, pose, v, _region(config, v, w, horizon))
    if found is None:
        return v, w, _PASS
    pz, c0, lane = found
    t_c, closer = _contact(config, pz, c0, v, w, horizon, lane)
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
    out = MonitorOutput(action, scale, float(c0.min()), t_c if t_c < horizon else math.inf)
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
    pz = _nearby(state, pose, (region := _region(config, v_now, w_now, brake))[-1])
    if pz.size == 0:
        return False
    pz = pz[_in_region(region, pz)]
    if pz.size == 0:
        return False
    c0 = _clearance(config, pz)
    keep = c0 >= 0.0
    if not keep.any():
        return False
    t_now, _ = _contact(config, pz[keep], c0[keep], v_now, w_now, brake, None)
    return t_now < brake


def _candidates(config: MonitorConfig, state: MonitorState, pose: tuple[float, float, float],
                v: float, region: _Region) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The points that matter to the command (in the region or the slowdown lane, outside the
    footprint) in the chair frame (complex), their clearance [m], and which are in the lane;
    None when there is none."""
    m, s = config.stop_margin, config.slowdown_margin
    pz = _nearby(state, pose, max(region[-1], config._radius + s + m))  # (the lane's reach)
    if pz.size == 0:
        return None
    x0, x1, _, y1 = config._box
    if region[0] == "band":  # the lane joins the band: one test for both
        lo, hi = (region[1], max(region[2], x1 + s)) if v > 0 else (min(region[1], x0 - s),
                                                                   region[2])
        px, py = pz.real, pz.imag
        near = (np.abs(py) <= region[3]) & (px >= lo) & (px <= hi)
        lane = None
    elif v == 0.0:  # (no lane when turning on the spot)
        near = _in_region(region, pz)
        lane = None
    else:
        lane = _in_lane(config, pz, v)
        near = _in_region(region, pz)
        near |= lane
    pz = pz[near]
    if pz.size == 0:
        return None
    c0 = _clearance(config, pz)
    keep = c0 >= 0.0  # (inside: the chair itself)
    if not keep.all():
        if not keep.any():
            return None
        pz, c0 = pz[keep], c0[keep]
        near[near] = keep
    return pz, c0, _in_lane(config, pz, v) if lane is None else lane[near]


def _reachable(config: MonitorConfig, px: np.ndarray, py: np.ndarray, v: float, w: float,
               horizon: float) -> np.ndarray:
    """The points the footprint grown by the stop margin can come near within the horizon (a
    cheap superset: a band for a straight line, an annulus about the turning centre)."""
    return _in_region(_region(config, v, w, horizon), px + 1j * py)


# the region of :func:`_reachable`, as numbers: ("band", lo, hi, half-width, bound), ("ring", R,
# r_in^2, r_out^2, bound) or ("sector", R, r_in^2, r_out^2, middle, width, bound); ``bound``
# [m]: no point of the region is farther from the chair's origin
_Region = tuple


def _region(config: MonitorConfig, v: float, w: float, horizon: float) -> _Region:
    """What :func:`_reachable` keeps for the command (v, w) over the horizon (no arrays)."""
    m = config.stop_margin
    x0, x1, y0, y1 = config._box
    reach = abs(v) * horizon
    if abs(v) > 1e3 * abs(w):  # (nearly) straight
        lo, hi = (x0 - m, x1 + m + reach) if v > 0 else (x0 - m - reach, x1 + m)
        # (the band's farthest corner, within the footprint's reach + the travel + 2 margins)
        return ("band", lo, hi, y1 + config.stop_margin, config._radius + reach + 2.0 * m)
    R = v / w  # the turning centre (0, R)
    # (the farthest corner: the larger |x|, the larger |y - R|; hypot grows with both)
    r_out = math.hypot(max(abs(x0), abs(x1)), max(abs(y0 - R), abs(y1 - R))) + m
    r_in = 0.0 if y0 <= R <= y1 else max(min(abs(R - y0), abs(R - y1)) - m, 0.0)
    if abs(R) <= y1 + m:
        # the turning centre is in the grown footprint: it sweeps every angle
        return ("ring", R, r_in * r_in, r_out * r_out, _ring_bound(R, r_in, r_out, math.pi))
    # the sector the grown footprint sweeps about the turning centre: its own angular extent
    # (from its corners, relative to the chair's origin), widened by the turn w * horizon
    a0 = math.atan2(-R, 0.0)
    atan2, rem, tau = math.atan2, math.remainder, 2 * math.pi
    xa, xb, ya, yb = x0 - m, x1 + m, y0 - m - R, y1 + m - R
    r1, r2 = rem(atan2(ya, xa) - a0, tau), rem(atan2(yb, xa) - a0, tau)
    r3, r4 = rem(atan2(ya, xb) - a0, tau), rem(atan2(yb, xb) - a0, tau)
    lo, hi = min(r1, r2, r3, r4), max(r1, r2, r3, r4)
    if w > 0:
        hi += w * horizon
    else:
        lo += w * horizon
    if hi - lo >= 2 * math.pi:
        return ("ring", R, r_in * r_in, r_out * r_out, _ring_bound(R, r_in, r_out, math.pi))
    # (an angle in [lo, hi] from the origin's direction is at most max(|lo|, |hi|) from it)
    return ("sector", R, r_in * r_in, r_out * r_out, a0 + 0.5 * (lo + hi), hi - lo,
            _ring_bound(R, r_in, r_out, min(max(abs(lo), abs(hi)), math.pi)))


def _ring_bound(R: float, r_in: float, r_out: float, phi: float) -> float:
    """[m] the farthest a point at r_in..r_out from the turning centre (0, R), at most ``phi``
    (<= pi) from the direction to the chair's origin, can be from the origin (the distance
    grows with the angle, and is convex in the radius: the largest at an end)."""
    c = math.cos(phi)
    return max(math.sqrt(max(rho * rho + R * R - 2.0 * rho * abs(R) * c, 0.0))
               for rho in (r_in, r_out)) + 1e-9


def _in_region(region: _Region, pz: np.ndarray) -> np.ndarray:
    """The points of the chair frame (complex) in the region of :func:`_region`."""
    if region[0] == "band":
        _, lo, hi, half, _ = region
        px = pz.real
        return (np.abs(pz.imag) <= half) & (px >= lo) & (px <= hi)
    u = pz - complex(0.0, region[1])  # (about the turning centre)
    d2 = u.real * u.real
    d2 += u.imag * u.imag
    ring = (d2 <= region[3]) & (d2 >= region[2])
    if region[0] == "ring":
        return ring
    # within the sector: at most half its width from its middle direction, i.e. the point
    # turned by minus that direction has x >= |u| cos(half the width) (one product, no angle)
    mid, half = region[4], 0.5 * region[5]
    along = (u * complex(math.cos(mid), -math.sin(mid))).real
    np.sqrt(d2, out=d2)
    d2 *= math.cos(half)
    return ring & (along >= d2)


def _in_lane(config: MonitorConfig, pz: np.ndarray, v: float) -> np.ndarray:
    """The points (complex, chair frame) in the slowdown zone: the lane ahead when v > 0,
    behind when v < 0."""
    x0, x1, _, y1 = config._box
    if v == 0.0:
        return np.zeros(pz.shape, dtype=bool)
    px = pz.real
    lane = np.abs(pz.imag) <= y1 + config.stop_margin
    if v > 0.0:
        return lane & (px > x1) & (px <= x1 + config.slowdown_margin)
    return lane & (px < x0) & (px >= x0 - config.slowdown_margin)


def _clearance(config: MonitorConfig, pz: np.ndarray) -> np.ndarray:
    """:func:`footprint_clearance` of complex points (from their offsets to the centre)."""
    q = pz - config._centre
    a = np.abs(q.view(float))  # |x|, |y| interleaved
    half = config._half
    a -= half[:a.size] if a.size <= half.size else np.resize(half, a.size)
    dx, dy = a[0::2], a[1::2]  # (beyond the footprint's edges: negative inside)
    inside = np.maximum(dx, dy)
    np.minimum(inside, 0.0, out=inside)
    np.maximum(a, 0.0, out=a)
    return np.hypot(dx, dy) + inside


def _time_to_contact(config: MonitorConfig, px: np.ndarray, py: np.ndarray, c0: np.ndarray,
                     v: float, w: float, horizon: float, slow: np.ndarray
                     ) -> tuple[float, bool]:
    """:func:`_contact` of points given by their coordinates."""
    return _contact(config, px + 1j * py, c0, v, w, horizon, slow)


def _contact(config: MonitorConfig, pz: np.ndarray, c0: np.ndarray, v: float, w: float,
             horizon: float, slow: np.ndarray | None) -> tuple[float, bool]:
    """(t_c, closer): the last sampled time [s] before the footprint, moving along the arc of
    (v, w), brings a point (complex, chair frame) into the stop zone (or, for a point already
    in it, closer than now); the horizon when none. ``closer``: some point of ``slow`` (the
    slowdown zone) gets closer."""
    n = max(1, math.ceil(max(abs(v) * horizon / config.step_m,
                             abs(w) * horizon / config.step_rad)))
    tk = _samples(horizon, n)
    # the rotation into the chair's later frames (e = exp(-i w t)), and the chair's origin there
    # (o = i v/w (e - 1) on an arc, e v t straight) plus the footprint's centre: q = e p - o is
    # a point's offset from the footprint's centre in the later frames
    e: np.ndarray = np.exp(tk * complex(0.0, -w))
    o: np.ndarray = (e - 1.0) * complex(0.0, v / w) if abs(w) > 1e-9 else e * (v * tk)
    o = o + config._centre
    q = np.multiply.outer(e, pz)
    q -= o[:, None]
    # their squared distance outside the footprint (0 inside), against the squared threshold
    a = np.abs(q.view(float))  # (K, 2N): |x|, |y| of each point
    half = config._half  # (half length, half width) repeated
    a -= half[:a.shape[1]] if a.shape[1] <= half.size else np.resize(half, a.shape[1])
    np.maximum(a, 0.0, out=a)
    a *= a
    d2 = a[:, 0::2] + a[:, 1::2]  # (K, N)
    threshold = np.maximum(np.minimum(config.stop_margin, c0 - 1e-3), 1e-4)
    contact = (d2 < threshold * threshold).any(axis=1)
    closer = False
    if slow is not None and slow.any():
        c = c0[slow] - 1e-3
        closer = bool((d2[:, slow] < c * c).any())
    k = int(contact.argmax())  # (the first contact; 0 also when there is none)
    if not contact[k]:
        return horizon, closer
    return (0.0 if k == 0 else float(tk[k - 1])), closer


_STEPS = np.arange(4096.0)


def _samples(horizon: float, n: int) -> np.ndarray:
    """``np.linspace(horizon / n, horizon, n)``, the same numbers without its overhead."""
    start = horizon / n
    if n == 1:
        return np.array([start])
    y = _STEPS[:n] * ((horizon - start) / (n - 1)) if n <= _STEPS.size else (
        np.arange(n, dtype=float) * ((horizon - start) / (n - 1)))
    y += start
    y[-1] = horizon
    return y
