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
* **approach**: the footprint moves along the commanded arc; the first time t_c (at the full
  command) at which it would reach the stop zone of any point gives
  s <= t_c / ttc_s (the time to collision at the scaled command stays ``ttc_s``) and
  s <= what the chair can still brake from within t_c: ``s latency_s + s^2 / (2 a_r) <= t_c``
  with a_r the command's deceleration rate (a_dec / |v| or alpha_dec / |w|, the slower).

Points inside the bare footprint are the chair itself (its own frame, the user's legs) and are
ignored; ranges that are not finite or beyond ``range_max`` are no return. The braking is judged
from the chair's current motion too: a chair that moves faster than the scaled command along
the arc, and could not brake from that speed before the contact, gets s = 0 at once (when
something is near the command's own arc: a clear arc may steer the chair away, where a stop
would brake it along its current way).

**The limiter's way** (braking-safe over the transition): a command passes only if the chair
can still brake clear along the way the S4 limiter will really take to it. From the limiter's
state now (its speeds *and* accelerations, ``v_now, w_now, a_now, alpha_now``) each channel
goes towards the (scaled) command for ``latency_s`` -- the rate ramped at the jerk limit
towards the deceleration, held, ramped back so that it lands on the command, as the limiter's
stop point rule does -- then towards 0 the same way (the stop), until at rest (:func:`_way`,
in continuous time: within 0.03 m/s and 5 cm of the real limiter period by period, which the
stop zone's margin holds; the limiter's wheel-speed coupling is left out). The footprint is
moved along that way, sampled every 2 ``step_m`` of the travel of its farthest point, and
every half ``step_m`` where that leaves a point in doubt; between two samples a point's
clearance can fall by at most that travel, so it stays above (c_k + c_k+1 - travel) / 2: the
check is never later than the model's contact. A point that the way brings into the stop zone
(one already in it: 1 mm closer at a sample, or within half its clearance between samples)
stops the command (s = 0): a trembling hand's commands that swing between arcs, or a stop that
comes while the limiter still accelerates, no longer carry the chair into what it sees. A clear
arc that steers away still passes when the braking along the real way stays clear.

The time to contact is exact, in closed form: in the chair's frame a point of the scan goes round
the arc's turning centre on its circle, and the angle the chair turns before that circle first
meets the stop zone follows from where it crosses the zone's edges and rounded corners
(:func:`_arc_times`; straight on, :func:`_straight_times`; on the spot the centre is the axle's).
It is reported as the last instant before it of a grid of ``step_m`` / ``step_rad`` of the
motion (that of the earlier propagation), so never later than the contact, and the decisions on
it are those of the earlier, sampled monitor, except where its samples stepped over a contact.

The scan arrives at its own rate (10-40 Hz) while the loop runs at 1/T: :func:`monitor_observe`
stores each new scan's points in the odometry frame (at the pose of that period; the cosines and
sines of its angles are those of the last scan when its angles are the same numbers, a lidar's
beams), and every :func:`monitor_step` moves them into the chair's current frame, so the chair's
own motion between scans is accounted for. A scan older than ``scan_timeout_s`` stops the chair
(a blind monitor is a stop, S14). The stored points are sorted by their distance from where the
axle was (a sensor at the axle: its ranges, one sort of the kept returns alone; a scan with
none near enough is stored at once), so a step takes, with one search, only the
prefix its sweep can reach (the region's farthest point from the axle, plus the axle's travel
since the scan); it works on them as complex numbers x + iy (a rotation and a shift are one
product and one difference), and on an arc keeps those in the annulus and the sector the zone
sweeps about the turning centre. Most steps see nothing near: no point as near as the farthest
the command's region or the limiter's way can reach (a bound from the limiter's state alone,
against the nearest stored point; first a bound of both in a few float operations, no region
made, :func:`_quick_reach`), or none in the region nor in a box that holds the way (first
one from the way's spans alone, then one from its channels' ends, no samples) -- a few points
judged one by one, more in arrays in a box that holds both (a wide sector's points are tested as
such) -- lets the command pass unchanged at once (:func:`_screen`), as the full check would.
The knots of the limiter's way are made once per step, and a command that passes whole with no
point in that box needs no check of its way (the check would judge none).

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
    jerk [m/s^3], angular_jerk [rad/s^3] : the limiter's jerk limits (the S4 limits): its
        transition toward a command, and the onset of the stop's deceleration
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
    jerk: float = 4.0
    angular_jerk: float = 10.0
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
    _sides: tuple[float, float] = field(init=False, repr=False, compare=False)  # (halves)
    _zone: tuple = field(init=False, repr=False, compare=False)  # (:meth:`_zone_numbers`)

    @property
    def keep_radius(self) -> float:
        """[m] how far from the chair a scan's point can matter before the next scan is due."""
        return self._keep

    def __post_init__(self) -> None:
        for name in ("stop_margin", "slowdown_margin", "ttc_s", "a_dec", "alpha_dec", "jerk",
                     "angular_jerk", "step_m", "step_rad", "range_max", "scan_timeout_s"):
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
        object.__setattr__(self, "_sides", (0.5 * (box[1] - box[0]), 0.5 * (box[3] - box[2])))
        radius = math.hypot(max(-box[0], box[1]), box[3])
        object.__setattr__(self, "_radius", radius)
        object.__setattr__(self, "_zone", self._zone_numbers(box))
        # the longest horizon at full speed (braking from v_max after the latency, or the
        # time to collision), the travel until the scan is stale, the footprint and its zones
        horizon = max(self.ttc_s, self.latency_s + max(self.v_max / self.a_dec,
                                                       self.w_max / self.alpha_dec))
        # (a point of the footprint never gets farther from where the axle was than v t + r)
        object.__setattr__(self, "_keep", self.v_max * (horizon + self.scan_timeout_s)
                           + radius + self.slowdown_margin)


    def _zone_numbers(self, box: tuple[float, float, float, float]) -> tuple:
        """The zones' numbers for :func:`_region`: the stop margin, the box, the box grown by
        it (x0 - m, x1 + m, y0 - m, y1 + m), the footprint's farthest |x|, and for the lane
        ahead and behind (x0, x1 of the grown footprint with the lane, its farthest |x|, the
        farthest corner of the band)."""
        m, x0, x1, y0, y1 = self.stop_margin, *box
        xm0, xm1, ym1 = x0 - m, x1 + m, y1 + m
        lanes = []
        for xa, xb in ((xm0, x1 + self.slowdown_margin), (x0 - self.slowdown_margin, xm1)):
            lanes.append((xa, xb, max(-xa, xb), math.hypot(max(-xa, xb), ym1)))
        return (m, x0, x1, y0, y1, xm0, xm1, y0 - m, ym1, max(abs(x0), abs(x1)), *lanes)


def monitor_config(limits: Limits | None = None, *, footprint: Footprint = Footprint(),
                   **overrides: float) -> MonitorConfig:
    """The monitor for a chair: its deceleration from ``limits`` (the model's ``[limits]``)."""
    base = {} if limits is None else {"a_dec": float(limits.a_max),
                                      "alpha_dec": float(limits.alpha_max),
                                      "jerk": float(limits.jerk_max),
                                      "angular_jerk": float(limits.angular_jerk_max),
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
    prefix it can reach with one search); ``trig``: the last scan's angles, their cosines and
    sines (a scan at the same angles reuses them)."""

    t: float | None = None
    X: np.ndarray = np.zeros(0)
    Y: np.ndarray = np.zeros(0)
    R: np.ndarray = np.zeros(0)
    at: tuple[float, float] = (0.0, 0.0)
    Z: np.ndarray = np.zeros(0, dtype=complex)  # X + iY (a step works on complex numbers)
    trig: tuple[bytes, np.ndarray, np.ndarray | None] | None = None  # (:func:`_trig`)
    nearest: float = -math.inf  # R[0] (inf: no point; -inf: not known, R is searched)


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
    trig = _trig(state.trig, scan.angles)
    if r.shape != trig[1].shape:
        raise ValueError(f"collision monitor: a scan of {r.size} ranges at {trig[1].size} angles")
    if trig[2] is not None:  # (some angle is not finite: no return)
        r = np.where(trig[2], r, math.nan)
    far = min(config.range_max, config._keep)
    x, y, th = pose
    # (none near enough: no point; fmin passes over NaN, no return)
    if np.fmin.reduce(r, initial=math.inf) > far:
        return MonitorState(float(scan.t), _NO_POINT.real, _NO_POINT.imag, _NO_POINT.real,
                            (float(x), float(y)), _NO_POINT, trig, math.inf)
    # the kept returns (NaN and inf fail the comparisons: no return) by their range, ties in
    # the beams' order (one sort of those alone)
    keep = ((r >= config.range_min) & (r <= far)).nonzero()[0]
    d = r[keep]
    order = d.argsort(kind="stable")
    d = d[order]
    # (r cos, r sin: cos + i sin of the kept angles times a real, each part one product)
    p = trig[1][keep[order]] * d
    ox, oy = scan.origin
    if ox or oy:  # (the distances from the axle, and their order)
        p += complex(ox, oy)
        d = np.abs(p)
        order = np.argsort(d, kind="stable")
        p, d = p[order], d[order]
    c, s = math.cos(th), math.sin(th)
    # X = x + c px - s py, Y = y + s px + c py, each in that order: (c + i s) px + (x + i y)
    # is x + c px and y + s px (the products with the zero imaginary part are exact zeros),
    # then (-s + i c) py added
    Z = complex(c, s) * p.real
    Z += complex(x, y)
    Z += complex(-s, c) * p.imag
    return MonitorState(float(scan.t), Z.real, Z.imag, d, (float(x), float(y)), Z, trig,
                        float(d[0]) if d.size else math.inf)


_NO_POINT = np.zeros(0, dtype=complex)
_NO_POINT.flags.writeable = False


def _trig(last: tuple[bytes, np.ndarray, np.ndarray | None] | None, angles: np.ndarray
          ) -> tuple[bytes, np.ndarray, np.ndarray | None]:
    """(the angles' bytes, cos + i sin of each, which are finite (None: all)): the last scan's
    when its angles are the same numbers (a lidar's beams), else computed (elementwise: those
    of the kept angles are the same numbers as computed on them alone)."""
    a = np.asarray(angles, dtype=float)
    key = a.tobytes()
    if last is not None and last[0] == key:
        return last
    e = np.cos(a) + 1j * np.sin(a)
    e.flags.writeable = False
    finite = np.isfinite(a)
    return key, e, (None if finite.all() else finite)


class _Local:
    """The stored points in the chair's frame at ``pose``, for one step: :meth:`within` moves
    the prefix a bound asks for once, and a shorter prefix is a slice of it (the same numbers:
    elementwise)."""

    __slots__ = ("R", "Z", "nearest", "moved", "pose", "at", "rot", "pz", "channels", "hull",
                 "bound")

    def __init__(self, state: MonitorState, pose: tuple[float, float, float]) -> None:
        x, y, _ = self.pose = pose
        ax, ay = state.at
        self.R, self.Z, self.nearest = state.R, state.Z, state.nearest
        self.moved = math.hypot(x - ax, y - ay)  # (the axle's travel since the scan)
        # (the frame at the pose, and the points moved into it: made by the first
        # :meth:`within` or :meth:`clear`)
        self.at = self.rot = 0j
        self.pz: np.ndarray | None = None
        # the limiter's way's channels of a command (v, w) this step (:func:`_way_channels`),
        # the quick test's hull of the command's way (None: not made, or none) and the reach
        # of the region and the way
        self.channels: dict[tuple[float, float], tuple[list, list]] | None = None
        self.hull: tuple[float, float, float, float] | None = None
        self.bound = math.inf

    def count(self, bound: float) -> int:
        """How many stored points can be within ``bound`` [m] of the axle (the first ones): a
        point farther than bound + the axle's travel since the scan from where the axle was
        then is farther than bound now (the triangle inequality; 1 um of slack for the
        rounding)."""
        far = bound + self.moved + 1e-6
        if self.nearest > far:  # (none: the nearest is farther, or there is none)
            return 0
        return int(self.R.searchsorted(far, "right"))

    def _frame(self) -> np.ndarray:
        """The points moved so far (none at first), the frame at the pose made."""
        if self.pz is None:
            x, y, th = self.pose
            self.at = complex(x, y)
            self.rot = complex(math.cos(th), -math.sin(th))
            self.pz = self.Z[:0]
        return self.pz

    def within(self, bound: float) -> np.ndarray:
        """The stored points that can be within ``bound`` [m] of the axle (:meth:`count`), in
        the chair's frame (complex, x + iy)."""
        n = self.count(bound)
        pz = self._frame()
        if n > pz.size:
            pz = self.pz = (self.Z[:n] - self.at) * self.rot
        return pz[:n]

    def clear(self, n: int, region: _Region, hull: tuple[float, float, float, float]) -> bool:
        """None of the first ``n`` stored points is in the region (:func:`_in_region`) nor in
        the box ``hull`` (x0, x1, y0, y1), both grown by :data:`_SLACK` -- so none is in
        either by the arrays' own test (:func:`_candidates`, :func:`_any_in`): a few points
        judged one by one, in Python's complex numbers (the same formulas; the slack holds
        any difference of their rounding)."""
        e = _SLACK
        hx0, hx1, hy0, hy1 = hull[0] - e, hull[1] + e, hull[2] - e, hull[3] + e
        self._frame()
        at, rot = self.at, self.rot
        kind = region[0]
        if kind == "band":
            lo, hi, half = region[1] - e, region[2] + e, region[3] + e
            for z in self.Z[:n].tolist():
                p = (z - at) * rot
                x, y = p.real, p.imag
                if (hx0 <= x <= hx1 and hy0 <= y <= hy1) or (lo <= x <= hi and -half <= y <= half):
                    return False
            return True
        centre, mid, half = complex(0.0, region[1]), region[2], region[3] + e
        sector = kind == "sector"
        middle, cos_h = (region[4], region[5]) if sector else (1.0, -2.0)  # (a ring: any)
        for z in self.Z[:n].tolist():
            p = (z - at) * rot
            x, y = p.real, p.imag
            if hx0 <= x <= hx1 and hy0 <= y <= hy1:
                return False
            u = p - centre
            rho = abs(u)
            if abs(rho - mid) <= half and (u * middle).real + e >= rho * cos_h:
                return False
        return True


def footprint_clearance(config: MonitorConfig, px: np.ndarray, py: np.ndarray) -> np.ndarray:
    """Distance [m] from points in the chair frame to the footprint rectangle (negative inside)."""
    x0, x1, y0, y1 = config._box
    dx = np.maximum(x0 - px, px - x1)
    dy = np.maximum(y0 - py, py - y1)
    out = np.hypot(np.maximum(dx, 0.0), np.maximum(dy, 0.0))
    return out + np.minimum(np.maximum(dx, dy), 0.0)


_PASS = MonitorOutput(Action.NONE, 1.0, math.inf, math.inf)

# the quick test judges up to this many points one by one (:meth:`_Local.clear`), more in arrays
_FEW = 24
# [m] the growth of its region and box (far beyond the rounding of coordinates of a few metres)
_SLACK = 1e-9
# a sector whose half angle's cosine is at least this is narrow: its box is tested with the hull
_NARROW = math.cos(0.35)

# [m] a point nearer the footprint than this touches it: it is judged by sampling the motion
# (what "1 mm closer" means there, with its 0.1 mm floor, depends on the first sampled instant)
_TOUCH = 1.1e-3
# the straight motion's contact is that of arcs longer than this many times the speed [m]
# (exact on shorter ones, about their centre, where the rounding allows)
_STRAIGHT = 1e4


def monitor_step(config: MonitorConfig, state: MonitorState, pose: tuple[float, float, float],
                 v: float, w: float, *, t: float, v_now: float = 0.0, w_now: float = 0.0,
                 a_now: float = 0.0, alpha_now: float = 0.0
                 ) -> tuple[float, float, MonitorOutput]:
    """The command (v [m/s], w [rad/s]) through the monitor at loop time ``t`` [s], the chair at
    ``pose`` (odometry), moving now at (v_now, w_now) with the accelerations (a_now [m/s^2],
    alpha_now [rad/s^2]) (the limiter's state, :class:`chairpilot.runtime.limits.LimiterState`:
    the chair brakes from there, whatever the new command). Returns (v, w,
    :class:`MonitorOutput`); v and w are the inputs times one factor in [0, 1]."""
    if (state.t is None or t - state.t > config.scan_timeout_s
            or not (math.isfinite(v) and math.isfinite(w))):  # (blind, or no command)
        return 0.0, 0.0, MonitorOutput(Action.STOP, 0.0, math.nan, 0.0)
    if v == 0.0 and w == 0.0 or state.X.size == 0:
        return v, w, _PASS
    now_state = _finite(v_now, w_now, a_now, alpha_now)  # (the limiter's state)
    v_now, w_now = now_state[0], now_state[1]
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
    # (the common case in floats alone: no stored point as near as a bound of all the step
    # would look at; the same pass as the search of :meth:`_Local.count` under that bound)
    x, y, _ = pose
    reach, way = _quick_reach(config, v, w, horizon, now_state)
    if state.nearest > reach + math.hypot(x - state.at[0], y - state.at[1]) + 1e-6:
        return v, w, _PASS
    local = _Local(state, pose)
    near = _screen(config, state, pose, local, v, w, horizon, now_state, way)
    if near is _PASS:
        return v, w, _PASS
    if isinstance(near, MonitorOutput):  # (the limiter's way cannot brake clear)
        return 0.0, 0.0, near
    t_c, closer = _contact(config, near, v, w, horizon)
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
    # (and the limiter's way towards the command that passes must brake clear; the whole
    # command's, when no point is in the hull of its way, does: the check judges none)
    if scale > 0.0 and (_cannot_brake(config, local, v, w, v_now, w_now, near, horizon)
                        or (not (scale == 1.0 and local.hull is not None
                                 and not _any_in(local.within(local.bound), *local.hull))
                            and _transition_hits(config, state, pose, v * scale, w * scale,
                                                 now_state, local=local) is not None)):
        scale, action = 0.0, Action.STOP
    out = MonitorOutput(action, scale, near.clearance, t_c if t_c < horizon else math.inf)
    return v * scale, w * scale, out


def _quick_reach(config: MonitorConfig, v: float, w: float, horizon: float,
                 now: tuple[float, float, float, float]) -> tuple[float, float | None]:
    """([m] at least the distance from the axle within which the step looks at points, the
    way's bound): of the region's bound (:func:`_region`) and the way's (:func:`_way_reach`,
    the same number; :func:`_screen`), in a few float operations: the way's itself, the
    region's with the largest angle of its sector from the farthest |x| of the zone and the
    nearest edge of the footprint grown by the margin (each corner's angle about the turning
    centre is at most that, and the turn adds |w| horizon); 1 um and a billionth more. (inf,
    None) where a rate of the limiter is beyond the deceleration (where the step does not
    bound the way)."""
    v0, w0, a0, b0 = now
    if abs(a0) > config.a_dec or abs(b0) > config.alpha_dec:
        return math.inf, None
    # (the largest |value| of each channel over :func:`_spans`: now, the stop point, command)
    vm = max(abs(v0), abs(v0 + a0 * abs(a0) / (2.0 * config.jerk)), abs(v))
    wm = max(abs(w0), abs(w0 + b0 * abs(b0) / (2.0 * config.angular_jerk)), abs(w))
    way = _speeds_reach(config, vm, wm)
    m, _, _, _, y1, _, _, _, ym1, far_x, ahead, behind = config._zone
    _, _, lane_x, lane_far = ahead if v > 0 else behind
    if abs(v) > 1e3 * abs(w):  # (the band)
        region = max(config._radius + abs(v) * horizon + 2.0 * m, lane_far)
    else:  # (about the turning centre: the footprint is symmetric, y0 = -y1)
        R = v / w
        r = abs(R)
        r_out = max(math.hypot(far_x, r + y1) + m, math.hypot(lane_x, r + ym1))
        phi = math.pi if r <= ym1 else min(math.atan2(lane_x, r - ym1) + abs(w) * horizon,
                                             math.pi)
        region = _ring_bound(R, max(r - y1 - m, 0.0), r_out, phi)
    return max(region, way) * (1.0 + 1e-9) + 1e-6, way


def _screen(config: MonitorConfig, state: MonitorState, pose: tuple[float, float, float],
            local: _Local, v: float, w: float, horizon: float,
            now: tuple[float, float, float, float], way: float | None = None
            ) -> _Near | MonitorOutput:
    """The points near the command's region (:func:`_candidates`), or the decision when there
    is none: the command passes (:data:`_PASS`) -- it may steer the chair away -- unless the
    limiter's way there cannot brake clear (a stop). The common case at once: no point as near
    as the region's bound or the way's (:func:`_way_reach`; ``way``, when at hand), or none
    near the region nor a box of the way among them (:func:`_boxes_clear`)."""
    region = _region(config, v, w, horizon, v != 0.0)
    spans = _spans(config, v, w, now)
    hull = None
    if spans is not None:  # (the points the region or the way's check can look at)
        bound = max(region[-1], _way_reach(config, v, w, now, spans) if way is None else way)
        n = local.count(bound)
        if n == 0:
            return _PASS
        local.bound = bound
        if _boxes_clear(config, local, n, v, w, now, region, spans):
            return _PASS
        hull = local.hull
    near = _candidates(config, local, v, w, horizon, lane=True, region=region)
    if near is not None:
        return near
    if spans is not None:
        hull = local.hull = hull or _way_hull(config, v, w, now, spans)
        if hull is not None and not _any_in(local.within(local.bound), *hull):
            return _PASS
    hit = _transition_hits(config, state, pose, v, w, now, local=local)
    return _PASS if hit is None else MonitorOutput(Action.STOP, 0.0, hit, math.inf)


def _boxes_clear(config: MonitorConfig, local: _Local, n: int, v: float, w: float,
                 now: tuple[float, float, float, float], region: _Region,
                 spans: tuple[float, float, float, float]) -> bool:
    """None of the first ``n`` stored points is near the region nor in a box of the limiter's
    way: first the box from its spans alone (:func:`_spans_hull`, no channels), then its hull
    (:func:`_way_hull`, kept in ``local``). A few points one by one, none in the region nor
    the box (:meth:`_Local.clear`); more in arrays, none in the box that holds both -- on an
    arc only a narrow sector's: a wide one's box holds much more than the sector (the region
    is then tested as such)."""
    few = n <= _FEW
    if not (few or region[0] != "sector" or region[5] >= _NARROW):
        return False
    rx0, rx1, ry0, ry1 = _region_box(region) if not few else (0.0, 0.0, 0.0, 0.0)
    for cheap in (True, False):
        if cheap:
            box = _spans_hull(config, spans)
        else:
            box = local.hull = _way_hull(config, v, w, now, spans)
        if box is None:
            continue
        if few:
            if local.clear(n, region, box):
                return True
        elif not _any_in(local.within(local.bound), min(box[0], rx0), max(box[1], rx1),
                         min(box[2], ry0), max(box[3], ry1)):
            return True
    return False


def _spans(config: MonitorConfig, v: float, w: float, now: tuple[float, float, float, float]
           ) -> tuple[float, float, float, float] | None:
    """(v_lo, v_hi, w_lo, w_hi): each channel of the way (:func:`_channel`) stays between its
    value now, its stop point (the rate ramped to 0 now), the command and 0 -- the rate goes
    towards the command's side only once the stop point no longer moves, and lands the value
    on it; None when a rate now is beyond the deceleration (where that need not hold)."""
    v0, w0, a0, b0 = now
    if abs(a0) > config.a_dec or abs(b0) > config.alpha_dec:
        return None
    sv = v0 + a0 * abs(a0) / (2.0 * config.jerk)
    sw = w0 + b0 * abs(b0) / (2.0 * config.angular_jerk)
    return min(v0, sv, v, 0.0), max(v0, sv, v, 0.0), min(w0, sw, w, 0.0), max(w0, sw, w, 0.0)


def _way_reach(config: MonitorConfig, v: float, w: float,
               now: tuple[float, float, float, float],
               spans: tuple[float, float, float, float] | None = None) -> float | None:
    """[m] a bound, from the limiter's state and the command alone, of the distance within
    which the check of the limiter's way (:func:`_transition_hits`) looks at points (its
    bound of the footprint's speed times the way's duration, plus the footprint's radius and
    the stop margin): each channel's value stays within :func:`_spans`, and it is at rest
    after the latency plus 2 amax / J + (its largest |value|) / amax -- ramping the rate from
    any value to amax and back, and the rest at amax, bound the jerk-limited stop from any
    state on the way. None where that need not hold (a rate beyond the deceleration).
    ``spans``: :func:`_spans`, when already at hand."""
    spans = spans or _spans(config, v, w, now)
    if spans is None:
        return None
    return _speeds_reach(config, max(-spans[0], spans[1]), max(-spans[2], spans[3]))


def _speeds_reach(config: MonitorConfig, vm: float, wm: float) -> float:
    """[m] :func:`_way_reach` of a way whose channels' largest |v| and |w| are vm and wm."""
    fast = _spans_speed(config, vm, wm)
    return (fast * _rest(config, vm, wm) + config._radius + config.stop_margin) * (
        1.0 + 1e-9) + 1e-9


def _spans_end(config: MonitorConfig, spans: tuple[float, float, float, float]
               ) -> tuple[float, float, float]:
    """(vm, wm, end): the largest |v| and |w| of the way's channels within ``spans``
    (:func:`_spans`), and when both are at rest at the latest [s] (:func:`_rest`)."""
    vm, wm = max(-spans[0], spans[1]), max(-spans[2], spans[3])
    return vm, wm, _rest(config, vm, wm)


def _rest(config: MonitorConfig, vm: float, wm: float) -> float:
    """[s] when both channels of a way whose largest |v| and |w| are vm and wm are at rest at
    the latest (:func:`_way_reach`)."""
    am, jm, bm, km = config.a_dec, config.jerk, config.alpha_dec, config.angular_jerk
    return config.latency_s + max(2.0 * am / jm + vm / am, 2.0 * bm / km + wm / bm)


def _spans_hull(config: MonitorConfig, spans: tuple[float, float, float, float]
                ) -> tuple[float, float, float, float] | None:
    """A box like :func:`_way_hull`'s, from ``spans`` alone (no channels): :func:`_reach`
    of bounds of the whole way -- v within the spans, the axle's travel at most
    :func:`_run_bound` of v (and at most the largest |v| times the latest end of
    :func:`_spans_end`, 1 ns and a billionth later), the heading within the spans of w times
    that end and within +-:func:`_run_bound` of w --, grown as the hull is: no point outside
    is judged by the check of the way (it holds the box of the footprint's corners at the
    check's samples, grown as the check grows it). None where the hull could be None (more
    than 1024 samples)."""
    v_lo, v_hi, w_lo, w_hi = spans
    vm, wm, end = _spans_end(config, spans)
    end = end * (1.0 + 1e-9) + 1e-9
    if _spans_speed(config, vm, wm) * end > 1000.0 * _COARSE * config.step_m:
        return None
    lat = config.latency_s
    travel = min(vm * end, _run_bound(vm, config.a_dec, config.jerk, lat))
    turn = _run_bound(wm, config.alpha_dec, config.angular_jerk, lat)
    x0, x1, y0, y1 = _reach(config, v_lo, v_hi, travel, max(w_lo * end, -turn),
                            min(w_hi * end, turn))
    grow = config.stop_margin + 0.5 * _COARSE * config.step_m + 1e-6
    return x0 - grow, x1 + grow, y0 - grow, y1 + grow


def _run_bound(vm: float, amax: float, jerk: float, latency: float) -> float:
    """A bound of a channel's |integral| (the axle's travel, the heading's change) over the
    way when its |value| stays within ``vm``: vm (latency + amax / J) + vm (vm / amax +
    amax / J) / 2 -- at most vm for the latency; then the stop: the value rising for at most
    amax / J, and from its peak (at most vm) no slower to rest than a stop from vm at rate 0,
    whose mean value is half the peak's; 1 ns and a billionth more."""
    return (vm * (latency + amax / jerk) + 0.5 * vm * (vm / amax + amax / jerk)) * (
        1.0 + 1e-9) + 1e-9


def _spans_speed(config: MonitorConfig, vm: float, wm: float) -> float:
    """[m/s] a bound of the speed of any point of the footprint on a way whose channels stay
    within |v| <= vm, |w| <= wm at their knots (a rate ramped to 0 adds amax^2 / (2 J))."""
    am, jm, bm, km = config.a_dec, config.jerk, config.alpha_dec, config.angular_jerk
    return vm + am * am / (2.0 * jm) + config._radius * (wm + bm * bm / (2.0 * km))


def _any_in(pz: np.ndarray, x0: float, x1: float, y0: float, y1: float) -> bool:
    """Is a point (complex) in the box [x0, x1] x [y0, y1]?"""
    q = pz - complex(0.5 * (x0 + x1), 0.5 * (y0 + y1))
    return bool(((np.abs(q.real) <= 0.5 * (x1 - x0)) & (np.abs(q.imag) <= 0.5 * (y1 - y0))).any())


def _way_hull(config: MonitorConfig, v: float, w: float, now: tuple[float, float, float, float],
              spans: tuple[float, float, float, float] | None = None
              ) -> tuple[float, float, float, float] | None:
    """A box (x0, x1, y0, y1) [m] in the chair's frame now outside which no point is judged by
    the check of the limiter's way (:func:`_transition_hits`), from its channels' ends
    (:func:`_channel_run`) without their ranges: each channel's value stays within
    :func:`_spans`, so where that holds no sign change the travel (the heading) is the integral
    at rest, else at most the largest |value| times the time to rest. Those ranges give the box of :func:`_reach`, grown by the
    stop margin, half the coarse pass's interval (at most step_m) and 1 um. None where the
    bound of the value need not hold (a rate beyond the deceleration) or the coarse pass would
    need more than 1024 samples. ``spans``: :func:`_spans`, when already at hand."""
    spans = spans or _spans(config, v, w, now)
    if spans is None:
        return None
    v_lo, v_hi, w_lo, w_hi = spans
    lat = config.latency_s  # (the channels' ends: their knots are not needed here)
    tv, sv = _channel_run(now[0], now[2], v, config.a_dec, config.jerk, lat)
    tw, sw = _channel_run(now[1], now[3], w, config.alpha_dec, config.angular_jerk, lat)
    end = max(tv, tw)
    vm, wm = max(-v_lo, v_hi), max(-w_lo, w_hi)
    if _spans_speed(config, vm, wm) * end > 1000.0 * _COARSE * config.step_m:
        return None
    travel = abs(sv) if v_lo == 0.0 or v_hi == 0.0 else vm * end
    if w_lo == 0.0:
        th_lo, th_hi = 0.0, sw
    elif w_hi == 0.0:
        th_lo, th_hi = sw, 0.0
    else:
        th_lo, th_hi = w_lo * end, w_hi * end
    x0, x1, y0, y1 = _reach(config, v_lo, v_hi, travel, th_lo, th_hi)
    grow = config.stop_margin + 0.5 * _COARSE * config.step_m + 1e-6
    return x0 - grow, x1 + grow, y0 - grow, y1 + grow


def _finite(v: float, w: float, a: float, alpha: float) -> tuple[float, float, float, float]:
    """The limiter's state, a value that is not finite as 0."""
    fin = math.isfinite
    return (v if fin(v) else 0.0, w if fin(w) else 0.0, a if fin(a) else 0.0,
            alpha if fin(alpha) else 0.0)


def _cannot_brake(config: MonitorConfig, local: _Local, v: float, w: float, v_now: float,
                  w_now: float, near: _Near, horizon: float) -> bool:
    """The chair's current motion (v_now, w_now), on another arc than the command's (a
    trembling hand's command swings while the chair still goes straight): would the footprint
    reach the stop zone of a point along that arc before the chair could brake from it? Asked
    only when a point is near the command's arc (``near``: its region's points) or in its lane:
    a clear arc may steer the chair away, where a stop would brake it along its way."""
    if v_now == 0.0 and w_now == 0.0:
        return False
    r = config._radius
    if abs(v * w_now - w * v_now) <= 0.05 * (abs(v) + r * abs(w)) * (abs(v_now) + r * abs(w_now)):
        return False  # (nearly) the command's arc: judged above
    if not ((near.lane is not None and near.lane.any())
            or _in_region(_region(config, v, w, horizon), near.pz).any()):
        return False  # (the command's own region, without the lane's extent, is clear)
    rate = min(config.a_dec / abs(v_now) if v_now else math.inf,
               config.alpha_dec / abs(w_now) if w_now else math.inf)
    brake = config.latency_s + 0.5 / rate  # seconds of the current motion until at rest
    ahead = _candidates(config, local, v_now, w_now, brake, lane=False)
    if ahead is None:
        return False
    t_now, _ = _contact(config, ahead, v_now, w_now, brake)
    return t_now < brake


# ------------------------------------------------------------------ the limiter's transition
#
# A command that passes is followed by the limiter (S4): each channel (v, w) moves from its
# current value and rate towards the command, at most at the deceleration and the jerk limit,
# for the latency; then the stop brakes it to rest at the same limits. The chair sweeps that
# way, not the command's arc: the check below samples it (the pose exactly in time, every
# 2 ``step_m`` of a footprint point's travel, then every half step_m for the points still in
# doubt) and bounds the clearance between the samples.

_COARSE = 2.0  # the coarse pass: samples every 2 step_m of the travel (the fine: step_m / 2)


def _approach(x: float, a: float, target: float, amax: float, jerk: float
              ) -> list[tuple[float, float]]:
    """One channel's jerk-limited way from its value ``x`` and rate ``a`` (|a| <= amax) to
    ``target``, in continuous time: [(duration [s], jerk)], at rest at the target after them.
    The rate goes at ``jerk`` towards +-amax, holds there, and is ramped back to 0 so that the
    channel lands on the target (the limiter's stop point rule, :mod:`chairpilot.runtime.limits`)."""
    gap = target - (x + a * abs(a) / (2.0 * jerk))  # (from the stop point: a ramped to 0 now)
    if gap == 0.0:
        return [(abs(a) / jerk, -math.copysign(jerk, a))] if a else []
    sg = 1.0 if gap > 0.0 else -1.0
    a0, d = sg * a, sg * (target - x)
    peak = math.sqrt(max(jerk * d + 0.5 * a0 * a0, 0.0))  # (the rate's peak without a hold)
    if peak <= amax:
        return [(max(peak - a0, 0.0) / jerk, sg * jerk), (peak / jerk, -sg * jerk)]
    hold = (d - (amax * amax - 0.5 * a0 * a0) / jerk) / amax
    return [(max(amax - a0, 0.0) / jerk, sg * jerk), (max(hold, 0.0), 0.0),
            (amax / jerk, -sg * jerk)]


def _channel(x: float, a: float, target: float, amax: float, jerk: float, latency: float
             ) -> list[tuple[float, float, float, float, float]]:
    """One channel of the transition: towards ``target`` for ``latency`` [s], then towards 0
    (the stop) until at rest. The knots of its pieces of constant jerk: (start time [s],
    value, rate, jerk, the value's integral from 0); the last one at rest."""
    rows: list[tuple[float, float, float, float, float]] = []
    t, s = _channel_run(x, a, target, amax, jerk, latency, rows)
    rows.append((t, 0.0, 0.0, 0.0, s))
    return rows


def _channel_run(x: float, a: float, target: float, amax: float, jerk: float, latency: float,
                 rows: list | None = None) -> tuple[float, float]:
    """:func:`_channel`'s way to rest: (when at rest [s], the value's integral then), its
    knots but the last appended to ``rows`` (None: not made; the same numbers)."""
    t = s = 0.0
    for goal, end in ((target, latency), (0.0, math.inf)):
        for dur, j in _approach(x, a, goal, amax, jerk):
            dur = min(dur, end - t)
            if dur > 0.0:
                if rows is not None:
                    rows.append((t, x, a, j, s))
                s += dur * (x + dur * (0.5 * a + dur * j / 6.0))
                x += dur * (a + 0.5 * dur * j)
                a += dur * j
                t += dur
        if t < end < math.inf:  # (on the target before the latency is over: it holds there)
            x, a = goal, 0.0
            if rows is not None:
                rows.append((t, x, 0.0, 0.0, s))
            s += (end - t) * x
            t = end
    return t, s


class _Way(NamedTuple):
    """Both channels of the transition (:func:`_way`): their knots (:func:`_channel`'s rows,
    v's and w's), when both are at rest [s], a bound of the speed [m/s] of any point of the
    footprint (|v| + r |w|), and a box (x0, x1, y0, y1) [m] in the chair's frame now that holds
    the footprint all along the way."""

    kv: list[tuple[float, float, float, float, float]]
    kw: list[tuple[float, float, float, float, float]]
    end: float
    fast: float
    box: tuple[float, float, float, float]


def _cos_range(lo: float, hi: float) -> tuple[float, float]:
    """The smallest and largest cosine over the angles [lo, hi] [rad]."""
    if hi - lo >= 2.0 * math.pi:
        return -1.0, 1.0
    a, b = math.cos(lo), math.cos(hi)
    low, high = min(a, b), max(a, b)
    tau = 2.0 * math.pi
    if math.floor(hi / tau) * tau >= lo:  # (a multiple of 2 pi within)
        high = 1.0
    if math.floor((hi - math.pi) / tau) * tau + math.pi >= lo:
        low = -1.0
    return low, high


def _ranges(rows: list[tuple[float, float, float, float, float]]
            ) -> tuple[float, float, float, float]:
    """The smallest and largest value of a channel (:func:`_channel`'s knots) and of its
    integral over the whole way (at the knots, or inside a piece where the rate, or the
    value, is 0)."""
    lo = hi = rows[0][1]
    ilo = ihi = rows[0][4]
    for (t, x, a, j, s), nxt in zip(rows, rows[1:]):
        dur = nxt[0] - t
        lo, hi = min(lo, nxt[1]), max(hi, nxt[1])
        ilo, ihi = min(ilo, nxt[4]), max(ihi, nxt[4])
        if j != 0.0 and 0.0 < -a / j < dur:  # (the value's extreme inside)
            e = x - 0.5 * a * a / j
            lo, hi = min(lo, e), max(hi, e)
        # (the integral's extremes: where the value x + a tau + j tau^2 / 2 is 0)
        if j != 0.0:
            disc = a * a - 2.0 * j * x
            roots = [] if disc < 0.0 else [(-a + sg * math.sqrt(disc)) / j for sg in (1.0, -1.0)]
        else:
            roots = [-x / a] if a != 0.0 else []
        for tau in roots:
            if 0.0 < tau < dur:
                e = s + tau * (x + tau * (0.5 * a + tau * j / 6.0))
                ilo, ihi = min(ilo, e), max(ihi, e)
    return lo, hi, ilo, ihi


def _reach(config: MonitorConfig, v_lo: float, v_hi: float, travel: float, th_lo: float,
           th_hi: float) -> tuple[float, float, float, float]:
    """A box (x0, x1, y0, y1) [m] in the chair's frame now that holds the footprint all along a
    way on which the axle travels at most ``travel`` [m], its heading stays within [th_lo,
    th_hi] [rad] and v within [v_lo, v_hi], from the ends of the headings alone: an arc of
    angle 2h <= pi and radius r lies within r (1 - cos h) of its chord, so the axle's cone of
    headings (both ways when v changes sign) is within travel (1 - cos h) of the triangle of
    the axle and its two ends, and each corner within its distance times that of its chord.
    Wider ranges: :func:`_reach_wide`."""
    h = 0.5 * (th_hi - th_lo)
    if h > 0.5 * math.pi:
        return _reach_wide(config, v_lo, v_hi, travel, th_lo, th_hi)
    cos, sin = math.cos, math.sin
    lo, hi = complex(cos(th_lo), sin(th_lo)), complex(cos(th_hi), sin(th_hi))
    sag = 1.0 - cos(h)
    a, b = travel * lo, travel * hi
    if v_lo >= 0.0:  # (forwards: the cone from the axle)
        ax0, ax1 = min(0.0, a.real, b.real), max(0.0, a.real, b.real)
        ay0, ay1 = min(0.0, a.imag, b.imag), max(0.0, a.imag, b.imag)
    elif v_hi <= 0.0:
        ax0, ax1 = min(0.0, -a.real, -b.real), max(0.0, -a.real, -b.real)
        ay0, ay1 = min(0.0, -a.imag, -b.imag), max(0.0, -a.imag, -b.imag)
    else:  # (both ways: |x| and |y| within the cone's largest)
        ex, ey = max(abs(a.real), abs(b.real)), max(abs(a.imag), abs(b.imag))
        ax0, ax1, ay0, ay1 = -ex, ex, -ey, ey
    grow = (travel + config._radius) * sag + 1e-9
    # (the footprint's box at a heading: its centre turned, half its sides' projections)
    (hx, hy), mid = config._sides, config._centre
    c, d = mid * lo, mid * hi
    ex, ey = hx * abs(lo.real) + hy * abs(lo.imag), hx * abs(lo.imag) + hy * abs(lo.real)
    fx, fy = hx * abs(hi.real) + hy * abs(hi.imag), hx * abs(hi.imag) + hy * abs(hi.real)
    return (ax0 + min(c.real - ex, d.real - fx) - grow, ax1 + max(c.real + ex, d.real + fx) + grow,
            ay0 + min(c.imag - ey, d.imag - fy) - grow, ay1 + max(c.imag + ey, d.imag + fy) + grow)


def _reach_wide(config: MonitorConfig, v_lo: float, v_hi: float, travel: float, th_lo: float,
                th_hi: float) -> tuple[float, float, float, float]:
    """:func:`_reach` for any range of headings: the axle stays in the cone of its headings
    (both ways when v changes sign), each corner on its arc of headings."""
    cl, ch = _cos_range(th_lo, th_hi)
    sl, sh = _cos_range(th_lo - 0.5 * math.pi, th_hi - 0.5 * math.pi)
    if v_lo >= 0.0:  # (forwards: within the cone, up to the travel)
        ax = (travel * min(0.0, cl), travel * max(0.0, ch))
        ay = (travel * min(0.0, sl), travel * max(0.0, sh))
    elif v_hi <= 0.0:
        ax = (-travel * max(0.0, ch), -travel * min(0.0, cl))
        ay = (-travel * max(0.0, sh), -travel * min(0.0, sl))
    else:
        ex, ey = max(-cl, ch), max(-sl, sh)
        ax, ay = (-travel * ex, travel * ex), (-travel * ey, travel * ey)
    x0, x1, y0, y1 = config._box
    fx, fy = [math.inf, -math.inf], [math.inf, -math.inf]
    for cx, cy in ((x0, y0), (x0, y1), (x1, y0), (x1, y1)):
        rho, phi = math.hypot(cx, cy), math.atan2(cy, cx)
        lo, hi = _cos_range(phi + th_lo, phi + th_hi)
        fx = [min(fx[0], rho * lo), max(fx[1], rho * hi)]
        lo, hi = _cos_range(phi + th_lo - 0.5 * math.pi, phi + th_hi - 0.5 * math.pi)
        fy = [min(fy[0], rho * lo), max(fy[1], rho * hi)]
    return (ax[0] + fx[0] - 1e-9, ax[1] + fx[1] + 1e-9, ay[0] + fy[0] - 1e-9,
            ay[1] + fy[1] + 1e-9)


def _way_channels(config: MonitorConfig, v: float, w: float,
                  now: tuple[float, float, float, float], local: _Local | None = None
                  ) -> tuple[list, list]:
    """The knots (:func:`_channel`) of v and of w on the way towards the command (v, w) from
    the limiter at ``now``; once per command in a step (``local``: the step's)."""
    known = local.channels if local is not None else None
    if known is not None and (v, w) in known:
        return known[v, w]
    lat = config.latency_s
    out = (_channel(now[0], now[2], v, config.a_dec, config.jerk, lat),
           _channel(now[1], now[3], w, config.alpha_dec, config.angular_jerk, lat))
    if local is not None:
        local.channels = {**(known or {}), (v, w): out}
    return out


def _way(config: MonitorConfig, v: float, w: float, now: tuple[float, float, float, float],
         local: _Local | None = None) -> _Way:
    """The chair's way when the command (v, w) passes now, the limiter at ``now`` = (v, w, a,
    alpha): each channel towards the command for the latency, then the stop, until at rest
    (``local``: the step's, where its channels may be at hand)."""
    kv, kw = _way_channels(config, v, w, now, local)
    end = max(kv[-1][0], kw[-1][0])
    fast = _channel_bound(kv) + config._radius * _channel_bound(kw)
    # (and the box of its footprints, from the exact ranges of v and the heading)
    v_lo, v_hi, _, _ = _ranges(kv)
    _, _, th_lo, th_hi = _ranges(kw)
    travel = (kv[-1][4] if v_lo >= 0.0 else -kv[-1][4] if v_hi <= 0.0
              else max(-v_lo, v_hi) * end)
    return _Way(kv, kw, end, fast, _reach(config, v_lo, v_hi, travel, th_lo, th_hi))


def _channel_bound(knots: list) -> float:
    """A bound of a channel's |value| over its knots (t, value, rate, jerk, integral): a
    segment's value passes its knots' only where its rate runs down to 0 under a jerk of the
    other sign, by rate^2 / (2 |jerk|)."""
    over = max((a * a / (2.0 * abs(j)) for _, _, a, j, _ in knots if a * j < 0.0), default=0.0)
    return max(abs(row[1]) for row in knots) + over


def _knots(way: _Way) -> tuple[np.ndarray, float]:
    """The way's knots as one (5, P) array (start time, value, rate / 2, jerk / 6, the value's
    integral: the integral's Horner terms; w's after v's, its times shifted by the second
    number [s])."""
    shift = way.end + 1.0
    return np.array([(t, x, 0.5 * a, j / 6.0, s) for t, x, a, j, s in way.kv]
                    + [(t + shift, x, 0.5 * a, j / 6.0, s) for t, x, a, j, s in way.kw]).T, shift


def _poses(config: MonitorConfig, way: _Way, knots: tuple[np.ndarray, float], step: float
           ) -> tuple[np.ndarray, np.ndarray, float]:
    """The way's poses at K + 1 instants from now to its end, in the chair's frame now
    (complex positions z, headings th: exact in time, each interval's chord along its middle
    heading), and a bound [m] of how far any point of the footprint moves in one of the K
    intervals (at most ``step``: the bound of its speed times the interval); ``knots``:
    :func:`_knots`."""
    k = min(max(math.ceil(way.fast * way.end / step), 1), 1024)
    n = 2 * k + 1  # (the instants and the middles between them)
    t = _STEPS[:n] * (way.end / (2 * k)) if n <= _STEPS.size else (
        np.arange(n, dtype=float) * (way.end / (2 * k)))
    table, shift = knots
    both = np.concatenate((t, t + shift))
    g = table[:, np.searchsorted(table[0], both, side="right") - 1]
    tau = both - g[0]
    way_s = tau * g[3]  # (the integrals by Horner: the travel along the way, the heading)
    way_s += g[2]
    way_s *= tau
    way_s += g[1]
    way_s *= tau
    way_s += g[4]
    s, th = way_s[:n], way_s[n:]
    z = np.zeros(k + 1, dtype=complex)
    np.cumsum(np.diff(s[0::2]) * np.exp(1j * th[1::2]), out=z[1:])
    return z, th[0::2], way.fast * way.end / k


def _outside_at(config: MonitorConfig, z: np.ndarray, th: np.ndarray, pz: np.ndarray
                ) -> np.ndarray:
    """(K, N) [m] how far the points (complex, the chair's frame now) are outside the footprint
    at the poses (z, th) (0 inside)."""
    e = np.exp(-1j * th)
    q = np.multiply.outer(e, pz)
    q -= (z * e + config._centre)[:, None]
    a = np.abs(q.view(float))  # (K, 2N): |x|, |y| from the footprint's centre
    half = config._half
    a -= half[:a.shape[1]] if a.shape[1] <= half.size else np.resize(half, a.shape[1])
    np.maximum(a, 0.0, out=a)
    return np.hypot(a[:, 0::2], a[:, 1::2])


def _near_zone(c: np.ndarray, moved: float, at_samples: np.ndarray, between: np.ndarray
               ) -> np.ndarray:
    """Per point (the columns of its (K + 1, N) clearances ``c`` at the samples): below
    ``at_samples`` at a sample, or possibly below ``between`` between two (the clearance can
    fall by at most ``moved`` [m] over an interval: it stays above (c_k + c_k+1 - moved) / 2)."""
    low = c[:-1] + c[1:]
    low -= moved
    low *= 0.5
    return (c < at_samples).any(axis=0) | (low < between).any(axis=0)


def _way_bound(config: MonitorConfig, way: _Way) -> float:
    """[m] no point of the way's footprints gets farther from the axle now (its travel at the
    bound of its speed, the footprint's radius, the stop margin)."""
    return way.fast * way.end + config._radius + config.stop_margin


def _way_box(config: MonitorConfig, way: _Way) -> tuple[float, float, float, float]:
    """The way's box (x0, x1, y0, y1) grown by the stop margin and half the coarse pass's
    interval: a point strictly outside is never reached (:func:`_transition_hits`)."""
    k = min(max(math.ceil(way.fast * way.end / (_COARSE * config.step_m)), 1), 1024)
    grow = config.stop_margin + 0.5 * way.fast * way.end / k
    bx0, bx1, by0, by1 = way.box
    return bx0 - grow, bx1 + grow, by0 - grow, by1 + grow


def _transition_hits(config: MonitorConfig, state: MonitorState,
                     pose: tuple[float, float, float], v: float, w: float,
                     now: tuple[float, float, float, float], *, local: _Local | None = None
                     ) -> float | None:
    """Would the chair, following the limiter's transition towards the command (v, w) for the
    latency and then braking (:func:`_way`), bring a point of the scan into the stop zone -- a
    point already in it, 1 mm closer at a sample, or within half its clearance between
    samples? The smallest clearance [m] of the points it could reach when it would (a stop),
    else None.

    Never later than the model's contact: between two samples a point's clearance changes by
    at most how far the footprint moves (``moved``), so it stays above (c_k + c_k+1 - moved) / 2.
    A coarse pass (samples every 2 step_m of the travel) clears most points; the rest are
    judged on samples every step_m / 2. ``local``: the step's points (:class:`_Local`), when
    already at hand."""
    if v == 0.0 and w == 0.0 and now == (0.0, 0.0, 0.0, 0.0):
        return None
    local = local or _Local(state, pose)
    way = _way(config, v, w, now, local)
    m = config.stop_margin
    pz = local.within(_way_bound(config, way))
    if pz.size == 0:
        return None
    # (first the box that holds the way's footprints, from its bounds alone, grown as below)
    bx0, bx1, by0, by1 = _way_box(config, way)
    px, py = pz.real, pz.imag
    if not ((px > bx0) & (px < bx1) & (py > by0) & (py < by1)).any():
        return None
    knots = _knots(way)
    z, th, moved = _poses(config, way, knots, _COARSE * config.step_m)
    # the box of the footprint's corners at the samples holds every footprint of the way
    # grown by half an interval's travel (a point between two samples is within half of it of
    # one of them): the points outside it by more than that and the margin are never reached
    x0, x1, y0, y1 = config._box
    cz = np.multiply.outer(np.exp(1j * th), np.array([complex(x0, y0), complex(x0, y1),
                                                      complex(x1, y0), complex(x1, y1)]))
    cz += z[:, None]
    grow = m + 0.5 * moved
    keep = ((px > float(cz.real.min()) - grow) & (px < float(cz.real.max()) + grow)
            & (py > float(cz.imag.min()) - grow) & (py < float(cz.imag.max()) + grow))
    if not keep.any():
        return None
    pz = pz[keep]
    c0 = _outside(config, pz)
    if float(c0.min()) == 0.0:  # (inside: the chair itself)
        keep = _clearance(config, pz) >= 0.0
        if not keep.any():
            return None
        pz, c0 = pz[keep], c0[keep]
    at_samples = np.minimum(c0 - 1e-3, m)
    between = np.minimum(0.5 * c0, m)
    for fine in (False, True):  # (the coarse pass, then samples every half step_m)
        if fine:
            z, th, moved = _poses(config, way, knots, 0.5 * config.step_m)
        flag = _near_zone(_outside_at(config, z, th, pz), moved, at_samples, between)
        if not flag.any():
            return None
        pz, c0, at_samples, between = pz[flag], c0[flag], at_samples[flag], between[flag]
    # a point nearer than that pass's travel is in doubt by the travel alone: judged again on
    # samples at most half its clearance apart (a chair in the stop zone can still turn away)
    finest = max(0.5 * float(c0.min()), 0.5e-3)
    if finest < moved:
        z, th, moved = _poses(config, way, knots, finest)
        flag = _near_zone(_outside_at(config, z, th, pz), moved, at_samples, between)
        if not flag.any():
            return None
        c0 = c0[flag]
    return float(c0.min())


class _Near(NamedTuple):
    """The points that matter to a motion (v, w) over a horizon, outside the footprint: in the
    chair frame (complex x + iy), their clearance to the footprint [m] and its smallest value,
    which are in the slowdown lane (None: no lane), and on an arc their offset from the turning
    centre (0, v/w) and its length (None when (nearly) straight)."""

    pz: np.ndarray
    c0: np.ndarray
    clearance: float
    lane: np.ndarray | None
    u: np.ndarray | None
    rho: np.ndarray | None


def _candidates(config: MonitorConfig, local: _Local, v: float, w: float, horizon: float, *,
                lane: bool, region: _Region | None = None) -> _Near | None:
    """The points of the region (:func:`_region`, with the slowdown lane when ``lane``; given
    or computed) outside the footprint, of the step's points ``local``; None when there is
    none. On an arc the test is on the points' polar coordinates about the turning centre (the
    ring, then the sector), which the contact uses."""
    lane = lane and v != 0.0
    if region is None:
        region = _region(config, v, w, horizon, lane)
    pz = local.within(region[-1])
    if pz.size == 0:
        return None
    u = rho = None
    if region[0] == "band":
        pz = pz[_in_region(region, pz)]
        if w != 0.0 and abs(v) <= _STRAIGHT * abs(w):  # (a long arc: exact about its centre)
            u = pz - complex(0.0, v / w)
            rho = np.abs(u)
    else:
        u = pz - complex(0.0, region[1])
        rho = np.abs(u)
        near = np.abs(rho - region[2]) <= region[3]
        if region[0] == "sector":
            near &= (u * region[4]).real >= rho * region[5]
        if not near.any():
            return None
        pz, u, rho = pz[near], u[near], rho[near]
    if pz.size == 0:
        return None
    c0 = _outside(config, pz)
    low = float(c0.min())
    if low == 0.0:  # (inside: the chair itself)
        keep = _clearance(config, pz) >= 0.0
        if not keep.any():
            return None
        pz, c0 = pz[keep], c0[keep]
        if u is not None and rho is not None:
            u, rho = u[keep], rho[keep]
        low = float(c0.min())
    # (a point of the lane is at most hypot(slowdown margin, stop margin) from the footprint)
    if lane and low > math.hypot(config.slowdown_margin, config.stop_margin):
        lane = False
    return _Near(pz, c0, low, _in_lane(config, pz, v) if lane else None, u, rho)


def _reachable(config: MonitorConfig, px: np.ndarray, py: np.ndarray, v: float, w: float,
               horizon: float) -> np.ndarray:
    """The points the footprint grown by the stop margin can come near within the horizon (a
    cheap superset: a band for a straight line, an annulus about the turning centre)."""
    return _in_region(_region(config, v, w, horizon), px + 1j * py)


# the region of :func:`_reachable`, as numbers: ("band", lo, hi, half-width, bound), ("ring", R,
# middle radius, half its width, bound) or ("sector", R, middle radius, half its width,
# exp(-i middle direction), cos(half the sector's angle), bound); ``bound`` [m]: no point of
# the region is farther from the chair's origin
_Region = tuple


def _region(config: MonitorConfig, v: float, w: float, horizon: float,
            lane: bool = False) -> _Region:
    """What :func:`_reachable` keeps for the command (v, w) over the horizon (no arrays); with
    ``lane`` (v != 0) it also holds the slowdown lane."""
    m, x0, x1, y0, y1, xm0, xm1, ym0, ym1, far_x, ahead, behind = config._zone
    reach = abs(v) * horizon
    # the grown footprint, and with the lane, its length ahead (behind when reversing): its
    # x range, its farthest |x| and the band's farthest lane corner
    xa, xb, lane_x, lane_far = (ahead if v > 0 else behind) if lane else (xm0, xm1, 0.0, 0.0)
    if abs(v) > 1e3 * abs(w):  # (nearly) straight
        lo, hi = ((xm0, max(xb if lane else xm1, xm1 + reach)) if v > 0
                  else (min(xa if lane else xm0, xm0 - reach), xm1))
        # (the band's farthest corner, within the footprint's reach + the travel + 2 margins)
        bound = config._radius + reach + 2.0 * m
        if lane:  # (and the lane's farthest corner)
            bound = max(bound, lane_far)
        return ("band", lo, hi, ym1, bound)
    R = v / w  # the turning centre (0, R)
    # (the farthest corner: the larger |x|, the larger |y - R|; hypot grows with both)
    r_out = math.hypot(far_x, max(abs(y0 - R), abs(y1 - R))) + m
    if lane:
        r_out = max(r_out, math.hypot(lane_x, max(abs(ym0 - R), abs(ym1 - R))))
    r_in = 0.0 if y0 <= R <= y1 else max(min(abs(R - y0), abs(R - y1)) - m, 0.0)
    mid, half = 0.5 * (r_out + r_in), 0.5 * (r_out - r_in) + 1e-12
    if abs(R) <= ym1:
        # the turning centre is in the grown footprint: it sweeps every angle
        return ("ring", R, mid, half, _ring_bound(R, r_in, r_out, math.pi))
    # the sector the grown footprint (and lane) sweeps about the turning centre: its own
    # angular extent (from its corners, relative to the chair's origin, whose direction from
    # the centre is a0 = atan2(-R, 0)), widened by the turn
    # (the corners' y about the centre have the sign of -R: the footprint is symmetric and
    # |R| > y1 + m; so their directions are within pi / 2 of a0, and the remainder of their
    # difference by 2 pi is that difference itself, exactly)
    a0 = -0.5 * math.pi if R > 0.0 else 0.5 * math.pi
    atan2 = math.atan2
    ya, yb = ym0 - R, ym1 - R
    r1, r2 = atan2(ya, xa) - a0, atan2(yb, xa) - a0
    r3, r4 = atan2(ya, xb) - a0, atan2(yb, xb) - a0
    lo, hi = min(r1, r2, r3, r4), max(r1, r2, r3, r4)
    if w > 0:
        hi += w * horizon
    else:
        lo += w * horizon
    if hi - lo >= 2 * math.pi:
        return ("ring", R, mid, half, _ring_bound(R, r_in, r_out, math.pi))
    # (within the sector: at most half its width from its middle direction, i.e. the point
    # turned by minus that direction has x >= |u| cos(half the width): one product, no angle)
    centre = a0 + 0.5 * (lo + hi)
    return ("sector", R, mid, half, complex(math.cos(centre), -math.sin(centre)),
            math.cos(0.5 * (hi - lo)),
            _ring_bound(R, r_in, r_out, min(max(abs(lo), abs(hi)), math.pi)))


def _region_box(region: _Region) -> tuple[float, float, float, float]:
    """A box (x0, x1, y0, y1) [m] that holds the region of :func:`_region`: the band itself;
    the ring's square about the turning centre; the sector's ends at both radii and, where its
    angles hold one, the outer radius along an axis."""
    if region[0] == "band":
        return region[1], region[2], -region[3], region[3]
    R, ro = region[1], region[2] + region[3]
    if region[0] == "ring":
        return -ro, ro, R - ro, R + ro
    ri = max(region[2] - region[3], 0.0)
    back, cos_h = region[4].conjugate(), region[5]  # (the middle direction; the half angle)
    sin_h = math.sqrt(max(1.0 - cos_h * cos_h, 0.0))
    e, f = back * complex(cos_h, sin_h), back * complex(cos_h, -sin_h)  # (its two ends)
    xs = (ri * e.real, ro * e.real, ri * f.real, ro * f.real)
    ys = (ri * e.imag, ro * e.imag, ri * f.imag, ro * f.imag)
    x0, x1, y0, y1 = min(xs), max(xs), min(ys), max(ys)
    c = region[4]  # (an axis within the sector: its direction times c has real part >= cos h)
    if c.real >= cos_h:
        x1 = ro
    if -c.real >= cos_h:
        x0 = -ro
    if -c.imag >= cos_h:  # (i c = -imag(c) + i real(c))
        y1 = ro
    if c.imag >= cos_h:
        y0 = -ro
    slack = 1e-9 * (1.0 + ro)
    return x0 - slack, x1 + slack, R + y0 - slack, R + y1 + slack


def _ring_bound(R: float, r_in: float, r_out: float, phi: float) -> float:
    """[m] the farthest a point at r_in..r_out from the turning centre (0, R), at most ``phi``
    (<= pi) from the direction to the chair's origin, can be from the origin (the distance
    grows with the angle, and is convex in the radius: the largest at an end)."""
    c2 = 2.0 * abs(R) * math.cos(phi)
    R2 = R * R
    return math.sqrt(max(r_in * r_in + R2 - r_in * c2, r_out * r_out + R2 - r_out * c2, 0.0)
                     ) + 1e-9


def _in_region(region: _Region, pz: np.ndarray) -> np.ndarray:
    """The points of the chair frame (complex) in the region of :func:`_region`."""
    if region[0] == "band":
        _, lo, hi, half, _ = region
        px = pz.real
        return (np.abs(pz.imag) <= half) & (px >= lo) & (px <= hi)
    u = pz - complex(0.0, region[1])  # (about the turning centre)
    rho = np.abs(u)
    ring = np.abs(rho - region[2]) <= region[3]
    if region[0] == "ring":
        return ring
    return ring & ((u * region[4]).real >= rho * region[5])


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


def _outside(config: MonitorConfig, pz: np.ndarray) -> np.ndarray:
    """[m] how far complex points (chair frame) are outside the footprint (0 inside)."""
    a = np.abs((pz - config._centre).view(float))  # |x|, |y| from the centre, interleaved
    half = config._half
    a -= half[:a.size] if a.size <= half.size else np.resize(half, a.size)
    np.maximum(a, 0.0, out=a)
    return np.hypot(a[0::2], a[1::2])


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
    """:func:`_contact` of points given by their coordinates (outside the footprint), with
    ``slow`` marking those in the slowdown lane."""
    pz = px + 1j * py
    c0 = np.asarray(c0, dtype=float)
    u = rho = None
    if w != 0.0 and abs(v) <= _STRAIGHT * abs(w):
        u = pz - complex(0.0, v / w)
        rho = np.abs(u)
    low = float(c0.min()) if c0.size else math.inf
    return _contact(config, _Near(pz, c0, low, np.asarray(slow, dtype=bool), u, rho), v, w,
                    horizon)


def _contact(config: MonitorConfig, near: _Near, v: float, w: float, horizon: float
             ) -> tuple[float, bool]:
    """(t_c, closer): when the footprint, moving along the arc of (v, w), first brings a point
    into the stop zone (or, for a point already in it, 1 mm closer than now), as the last
    instant before it of the propagation grid (``horizon / n``, n from ``step_m`` and
    ``step_rad``), so never later than the contact; the horizon when none. ``closer``: some
    point of the slowdown lane gets 1 mm closer within the horizon.

    The contact is exact (:func:`_arc_times`, :func:`_straight_times`); points that touch the
    footprint already (nearer than 1.1 mm) are judged by sampling the motion at the grid's
    instants (:func:`_sampled_contact`)."""
    c0, lane = near.c0, near.lane
    n = max(1, math.ceil(max(abs(v) * horizon / config.step_m,
                             abs(w) * horizon / config.step_rad)))
    t_touch, closer = horizon, False
    pz, u, rho = near.pz, near.u, near.rho
    if near.clearance < _TOUCH:
        touch = c0 < _TOUCH
        t_touch, closer = _sampled_contact(config, pz[touch], c0[touch], v, w, horizon, n,
                                           None if lane is None else lane[touch])
        far = ~touch
        if not far.any():
            return t_touch, closer
        pz, c0 = pz[far], c0[far]
        lane = None if lane is None else lane[far]
        if u is not None and rho is not None:
            u, rho = u[far], rho[far]
    # the thresholds: the stop zone (1 mm closer for a point already in it), and for the lane's
    # points (a second column each) 1 mm closer
    m = config.stop_margin
    k = c0.size
    lane_any = lane is not None and bool(lane.any())
    low = near.clearance if c0.size == near.c0.size else float(c0.min())
    thr: np.ndarray | float = (m if not lane_any and low - 1e-3 >= m
                               else np.minimum(c0 - 1e-3, m))
    if lane is not None and lane_any:
        thr = np.broadcast_to(thr, c0.shape)
        thr = np.concatenate((thr, c0[lane] - 1e-3))
        pz = np.concatenate((pz, pz[lane]))
        c0 = np.concatenate((c0, c0[lane]))
        if u is not None and rho is not None:
            u, rho = np.concatenate((u, u[lane])), np.concatenate((rho, rho[lane]))
    if u is None or rho is None:
        times = _straight_times(config, pz, c0, thr, v, w, horizon)
        first = float(times[:k].min())
        if k < times.size:
            closer = closer or float(times[k:].min()) < horizon
    else:  # (the angle turned: the time is that over |w|)
        travel, ok = _arc_times(config, u, rho, thr, v, w)
        least = np.minimum.reduce
        if k == travel.shape[1]:
            first = float(least(travel, axis=None, where=ok, initial=math.inf)) / abs(w)
        else:
            first = float(least(travel[:, :k], axis=None, where=ok[:, :k],
                                initial=math.inf)) / abs(w)
            closer = closer or float(least(travel[:, k:], axis=None, where=ok[:, k:],
                                           initial=math.inf)) / abs(w) < horizon
    return min(_on_grid(first, horizon, n), t_touch), closer


def _on_grid(t: float, horizon: float, n: int) -> float:
    """The last instant of the grid :func:`_samples` (horizon, n) before a contact at ``t`` [s]
    (0 before the first; the horizon when t is not before it). A contact within 1 ns of an
    instant is taken as before it (the rounding of the exact time)."""
    t -= 1e-9
    if not t < horizon:
        return horizon
    start = horizon / n
    if n == 1 or t < start:
        return 0.0
    step = (horizon - start) / (n - 1)
    k = min(int((t - start) // step), n - 2)  # the instants k * step + start <= t
    while k > 0 and k * step + start > t:
        k -= 1
    while k + 1 < n - 1 and (k + 1) * step + start <= t:
        k += 1
    return k * step + start


# the footprint's boundary grown by a threshold, about the turning centre: 4 edges (front,
# rear, left, right: the directions of their outward normals) and 4 rounded corners. For each,
# the points' circles about the centre cross it where cos = num / rho, num = a (rho^2 - thr^2)
# + b (+ thr on an edge); the travel to there is the angle from the point (+ the arc cosine on
# an edge, - on a corner)
def _pieces(config: MonitorConfig, R: float, sign: float, thr: float = 0.0
            ) -> tuple[np.ndarray, int]:
    """The (6, P, 1) constants of the P <= 8 pieces a point can enter the zone through first,
    for the turning centre (0, R) of a motion turning left (the chair's frame mirrored for one
    turning right), and how many of them are edges (first): a, b, the direction (times
    ``sign``: negated in the mirrored frame), the range [low^2, high^2] of the crossing's height
    squared (on an edge the crossing must lie on the footprint's side; on a corner any counts),
    and +1 (edge) or -1 (corner). An edge whose side is all beyond the centre, and a corner
    whose rounded part only moves outwards, are never entered first: left out. With ``thr``
    [m], b holds the threshold (num = a rho^2 + b)."""
    x0, x1, y0, y1 = config._box
    ya, yb = y0 - R, y1 - R  # the box about the turning centre
    rows: list[tuple[float, float, float, float, float, float]] = []
    # (edge: offset of the line from the centre, the crossing's height range [lo, hi]; the
    # crossing is at height -sqrt(rho^2 - num^2), so sqrt(...) in [max(-hi, 0), -lo])
    for normal, off, lo, hi in ((0.0, x1, ya, yb), (math.pi, -x0, -yb, -ya),
                                (0.5 * math.pi, yb, -x1, -x0), (-0.5 * math.pi, -ya, x0, x1)):
        low = -hi if hi < 0.0 else 0.0
        if -lo >= low:
            rows.append((0.0, off + thr, sign * normal, low * low, lo * lo, 1.0))
    edges = len(rows)
    atan2, hypot, inf = math.atan2, math.hypot, math.inf
    # (corner (cx, cy) about the centre, its quadrant (sx, sy): the clockwise motion there is
    # (y, -x), outwards on all the rounded part when sx cy >= 0 and sy cx <= 0)
    for cx, cy, sx, sy in ((x0, ya, -1.0, -1.0), (x0, yb, -1.0, 1.0), (x1, ya, 1.0, -1.0),
                           (x1, yb, 1.0, 1.0)):
        if sx * cy >= 0.0 and sy * cx <= 0.0:
            continue
        rc = max(hypot(cx, cy), 1e-12)
        rows.append((0.5 / rc, 0.5 * (rc - thr * thr / rc), sign * atan2(cy, cx), 0.0, inf,
                     -1.0))
    return np.array(rows).T[:, :, None], edges


def _arc_times(config: MonitorConfig, u: np.ndarray, rho: np.ndarray, thr: np.ndarray | float,
               v: float, w: float) -> tuple[np.ndarray, np.ndarray]:
    """The angle [rad] the chair turns, moving with (v, w), before the footprint first comes
    within ``thr`` [m] of each point (u: its offset from the turning centre (0, v/w), rho = |u|)
    through each of the pieces of :func:`_pieces`, (P, N), and where that crossing exists (the
    contact's time is the smallest of those over |w|); the points are outside thr now.

    In the chair's frame a point goes round the turning centre on its circle, by -w t. The
    footprint grown by thr is 4 edges and 4 quarter circles: the circle crosses an edge's line
    where cos = d / rho (d: the line's distance from the centre), inwards on one side; it
    enters a corner's disc where cos = (rho^2 + r^2 - thr^2) / (2 rho r) from the corner's
    direction (r its distance). The first entry over the 8 pieces is the contact (the first
    instant within thr is on one of them); the angle to it over |w| is its time. For a right
    turn the frame is mirrored (the footprint is symmetric): the same, with the angles negated.
    """
    sign = 1.0 if w > 0 else -1.0
    R = v / abs(w)  # (the turning centre of the mirrored motion)
    rho2 = rho * rho
    if isinstance(thr, float):  # (one threshold: in the constants)
        (a, b, off, low2, high2, signs), edges = _pieces(config, R, sign, thr)
        num = a * rho2
    else:
        (a, b, off, low2, high2, signs), edges = _pieces(config, R, sign)
        num = a * (rho2 - thr * thr)
        num[:edges] += thr  # (the edges move out by thr)
    num += b
    q = np.subtract(rho2, num * num)  # (rho sin)^2 at the crossing
    ok = q >= low2
    ok &= q <= high2
    np.sqrt(q, out=q, where=ok)
    ang = np.arctan2(q, num)
    ang *= signs
    # the angle the point travels (clockwise in the mirrored frame) to each crossing
    alpha = np.arctan2(u.imag, u.real)  # (each point's direction from the centre)
    travel = np.subtract(alpha, off) if sign > 0 else np.subtract(off, alpha)
    travel += ang
    np.remainder(travel, 2 * math.pi, out=travel)
    return travel, ok


def _straight_times(config: MonitorConfig, pz: np.ndarray, c0: np.ndarray,
                    thr: np.ndarray | float, v: float, w: float, horizon: float) -> np.ndarray:
    """[s] when each point (chair frame, complex; c0 its clearance) first comes within ``thr``
    [m] of the footprint, moving straight at v (inf: never). On a nearly straight arc (w != 0,
    |v| > 10^4 |w|) the zone is grown by how far the arc can stray from the straight line near
    the footprint within the horizon (a point within that of the zone now: at once)."""
    x0, x1, _, y1 = config._box
    turn = abs(w) * horizon  # (at most 1/1000 of the travel over the reach)
    grow = 0.0
    if turn > 0.0:  # |z| phi + |R| phi^2 / 2, z within the zone: |z| <= r + s + grow
        grow = (turn * (config._radius + config.slowdown_margin) + 0.5 * abs(v) * horizon * turn
                ) / (1.0 - turn) + 1e-12
    side = np.abs(pz.imag)
    side -= y1
    np.maximum(side, 0.0, out=side)  # (beside the footprint's sides)
    e = thr + grow if grow else thr
    reach = e * e - side * side
    ok = reach > 0.0  # (within the zone's width)
    np.maximum(reach, 0.0, out=reach)
    np.sqrt(reach, out=reach)
    # the way the front (rear when reversing) of the zone still has to go to the point
    gap = np.subtract(pz.real, x1) if v > 0 else np.subtract(x0, pz.real)
    gap -= reach
    ahead = gap >= 0.0
    if grow:
        ahead |= c0 < e
        np.maximum(gap, 0.0, out=gap)
    ok &= ahead
    return np.where(ok, gap, np.inf) / abs(v)


def _sampled_contact(config: MonitorConfig, pz: np.ndarray, c0: np.ndarray, v: float, w: float,
                     horizon: float, n: int, slow: np.ndarray | None) -> tuple[float, bool]:
    """(t_c, closer) of :func:`_contact` by sampling the motion at the grid's n instants: the
    last instant before one at which a point (complex, chair frame) is in the stop zone (or, for
    a point already in it, closer than now); ``closer``: some point of ``slow`` gets closer."""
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
