"""Seeded random rooms and simulated users: the collision monitor's test bench (S14).

:func:`random_room` draws a walled room with boxes in it; :data:`USER_MODELS` are five ways a
person may drive a joystick towards a goal -- attentive, with a tremor, reacting slowly,
sip-and-puff's discrete commands, and careless (full speed at the nearest obstacle);
:func:`run_course` drives one of them through shared control (:func:`chairpilot.runtime.shared_control.
shared_step`, the runtime's own step with its collision monitor), the chair's S4 limiter
(:func:`chairpilot.runtime.limits.limit_velocity`) and a kinematic chair whose speeds follow the limited
command with a first-order lag, seeing the room with the simulated lidar
(:class:`chairpilot.simulation.lidar.Lidar`). The result is judged on the true poses
(:func:`chairpilot.runtime.obstacle_metrics.obstacle_clearance`). Fast (no drive model): about a tenth of
a second per 20 s course, so hundreds of courses fit in a test.

In ``auto`` the chair follows a straight path from the start to the goal (the runtime's
tracker) at 0.6 m/s, whatever is in the way; the user is a passenger whose model deflects the
stick for 0.6 s every 5 s, which pauses the path (the pause's controlled stop is the limiter's
deceleration to zero here).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from chairpilot.runtime.limits import limit_velocity, limiter_init, motion_limits
from chairpilot.runtime.model import load_model
from chairpilot.runtime.obstacle_metrics import contact_count, obstacle_clearance
from chairpilot.runtime.shared_control import shared_config, shared_init, shared_step
from chairpilot.runtime.supervisor import RUNNING, STOPPED, Request
from chairpilot.runtime.tracker import tracker_step
from chairpilot.runtime.trajectory import reference_at, waypoint_trajectory
from chairpilot.runtime.userinput import InputConfig, InputSample, shape
from chairpilot.runtime.world import Obstacle, World

from .lidar import Lidar

__all__ = ["Room", "CourseResult", "random_room", "run_course", "USER_MODELS"]

TS = 0.02
ROOM = (10.0, 8.0)  # [m]
START = (1.0, 4.0, 0.0)
GOAL = (9.0, 4.0)
LAG_S = 0.2  # the chair's speeds follow the command with this time constant [s]


@dataclass(frozen=True)
class Room:
    """A room: the world, where the chair starts and where its user wants to go."""

    world: World
    start: tuple[float, float, float]
    goal: tuple[float, float]


@dataclass(frozen=True)
class CourseResult:
    """collisions (runs of contact), the smallest footprint-obstacle clearance [m], monitor
    stops (starts of a stop), the largest increase of the user's command by the monitor (0:
    never increased), the distance covered [m], and the final distance to the goal [m]."""

    collisions: int
    min_clearance: float
    monitor_stops: int
    max_increase: float
    travelled: float
    to_goal: float


def _box(x0: float, y0: float, x1: float, y1: float) -> Obstacle:
    return Obstacle(((x0, y0), (x1, y0), (x1, y1), (x0, y1)))


def random_room(seed: int, *, boxes: tuple[int, int] = (3, 7)) -> Room:
    """A 10 m x 8 m walled room with a seeded number of boxes, none near the start."""
    rng = np.random.default_rng(seed)
    w, h = ROOM
    t = 0.1
    walls = [_box(-t, -t, w + t, 0.0), _box(-t, h, w + t, h + t), _box(-t, 0.0, 0.0, h),
             _box(w, 0.0, w + t, h)]
    obstacles: list[Obstacle] = []
    while len(obstacles) < rng.integers(boxes[0], boxes[1] + 1):
        sx, sy = rng.uniform(0.3, 1.2, 2)
        cx, cy = rng.uniform(2.6, w - 0.6), rng.uniform(0.6, h - 0.6)
        if abs(cx - GOAL[0]) < sx / 2 + 0.9 and abs(cy - GOAL[1]) < sy / 2 + 0.9:
            continue  # the goal stays reachable
        obstacles.append(_box(cx - sx / 2, cy - sy / 2, cx + sx / 2, cy + sy / 2))
    return Room(World(obstacles=tuple(walls + obstacles), source=f"room {seed}"), START, GOAL)


# --------------------------------------------------------------------------- users

UserModel = Callable[[float, tuple[float, float, float], Room, np.random.Generator],
                     tuple[float, float]]


def _towards(pose: tuple[float, float, float], goal: tuple[float, float],
             speed: float = 0.7) -> tuple[float, float]:
    x, y, th = pose
    err = math.remainder(math.atan2(goal[1] - y, goal[0] - x) - th, 2 * math.pi)
    dist = math.hypot(goal[0] - x, goal[1] - y)
    fwd = speed * max(0.0, math.cos(err)) * min(1.0, dist / 1.0) if dist > 0.3 else 0.0
    return fwd, max(-1.0, min(1.0, 1.5 * err))


def attentive(t, pose, room, rng):
    """Heads for the goal, slowing as it comes near."""
    return _towards(pose, room.goal)


def tremor(t, pose, room, rng):
    """The attentive user with a 4 Hz tremor and noise on both axes."""
    x, y = _towards(pose, room.goal)
    return (x + 0.35 * math.sin(2 * math.pi * 4.0 * t) + rng.normal(0, 0.1),
            y + 0.5 * math.sin(2 * math.pi * 4.0 * t + 1.0) + rng.normal(0, 0.1))


class _Delayed:
    """The attentive user reacting ``delay_s`` late (to where the chair was)."""

    def __init__(self, delay_s: float = 0.7):
        self.delay = int(round(delay_s / TS))
        self.poses: list[tuple[float, float, float]] = []

    def __call__(self, t, pose, room, rng):
        self.poses.append(pose)
        seen = self.poses[max(0, len(self.poses) - 1 - self.delay)]
        return _towards(seen, room.goal, speed=0.9)


def sip_and_puff(t, pose, room, rng):
    """Discrete commands: forward (half speed), turn left, turn right, or nothing."""
    x, y = _towards(pose, room.goal)
    if abs(y) > 0.4:
        return 0.0, math.copysign(0.6, y)
    return (0.5, 0.0) if x > 0.05 else (0.0, 0.0)


def careless(t, pose, room, rng):
    """Full speed at the nearest obstacle's centre (pushing into it)."""
    x, y, th = pose
    best = None
    for o in room.world.obstacles[4:] or room.world.obstacles:
        cx = sum(p[0] for p in o.polygon) / len(o.polygon)
        cy = sum(p[1] for p in o.polygon) / len(o.polygon)
        d = math.hypot(cx - x, cy - y)
        if best is None or d < best[0]:
            best = (d, (cx, cy))
    assert best is not None
    _, turn = _towards(pose, best[1])
    return 1.0, turn


def _slow() -> UserModel:
    return _Delayed()


#: name -> a factory of a fresh user model (some keep state)
USER_MODELS: dict[str, Callable[[], UserModel]] = {
    "attentive": lambda: attentive, "tremor": lambda: tremor, "slow_reaction": _slow,
    "sip_and_puff": lambda: sip_and_puff, "careless": lambda: careless}


# --------------------------------------------------------------------------- one course

def run_course(seed: int, model: str, *, mode: str = "assist", duration: float = 20.0,
               room: Room | None = None) -> CourseResult:
    """One course: ``room`` (default :func:`random_room` of ``seed``) driven by the user
    ``model`` in ``mode`` ("assist" or "auto")."""
    chair_model = load_model()
    limits = chair_model.limits
    lim = motion_limits(limits, chair_model.geometry)
    room = room if room is not None else random_room(seed)
    rng = np.random.default_rng(seed + 7919)
    user_of = USER_MODELS[model]()
    cfg = shared_config(limits, mode=mode, monitor=True)
    lidar = Lidar(room.world, rate_hz=20.0, seed=seed)
    icfg = InputConfig()
    traj = waypoint_trajectory([room.start[:2], room.goal], limits=limits, speed=0.6,
                               wheelbase=chair_model.geometry.wheelbase) if mode == "auto" \
        else None
    st = shared_init()
    lstate = limiter_init()
    x, y, th = room.start
    v = w = 0.0
    ref_time = 0.0
    scan = None
    poses = []
    increase = 0.0
    stops = 0
    was_stop = False
    sup_mode = RUNNING
    travelled = 0.0
    for k in range(int(duration / TS)):
        t = k * TS
        if k % round(lidar.period / TS) == 0:
            scan = lidar.measure(t, (x, y, th))
        ux, uy = user_of(t, (x, y, th), room, rng)
        if mode == "auto" and not (t >= 5.0 and t % 5.0 < 0.6):
            ux = uy = 0.0  # a passenger, who now and then deflects the stick (a pause)
        user = shape(icfg, InputSample(t, max(-1.0, min(1.0, ux)), max(-1.0, min(1.0, uy))),
                     t=t, present=True)
        v_t = w_t = 0.0
        v_ref = 0.0
        if traj is not None:
            ref = reference_at(traj, ref_time)
            v_ref = ref.v
            v_t, w_t = tracker_step(chair_model.tracker, (x, y, th), ref)
        out, st = shared_step(cfg, st, t=t, user=user, scan=scan, pose=(x, y, th), v_t=v_t,
                              w_t=w_t, sup_mode=sup_mode, request=None, v_meas=v,
                              v_ref=v_ref, v_now=float(lstate.v), w_now=float(lstate.w),
                              a_now=float(lstate.a), alpha_now=float(lstate.alpha))
        vc, wc = out.v, out.w
        if out.request == Request.STOP:  # the pause (auto): a stop at the limits
            vc = wc = 0.0
            sup_mode = STOPPED if abs(v) < 0.01 and abs(w) < 0.02 else sup_mode
        elif out.request == Request.ARM:
            sup_mode = RUNNING
        if mode == "assist":
            increase = max(increase, abs(vc) - abs(out.v_user), abs(wc) - abs(out.w_user))
        stop = out.monitor.action == "stop" and (out.v_user != 0.0 or out.w_user != 0.0)
        stops += stop and not was_stop
        was_stop = stop
        vl, wl, lstate = limit_velocity(lim, lstate, vc, wc, TS)
        if traj is not None and (sup_mode == RUNNING or st.paused):
            ref_time += TS * st.rate
        # the chair: first-order lag on the limited command, exact arc over the period
        a = TS / (LAG_S + TS)
        v += a * (float(vl) - v)
        w += a * (float(wl) - w)
        ds, dth = v * TS, w * TS
        mid = th + 0.5 * dth
        x += ds * math.cos(mid)
        y += ds * math.sin(mid)
        th += dth
        travelled += abs(ds)
        poses.append((x, y, th))
    clr = obstacle_clearance(np.array(poses), room.world)
    return CourseResult(collisions=contact_count(clr), min_clearance=float(clr.min()),
                        monitor_stops=stops, max_increase=float(increase),
                        travelled=travelled,
                        to_goal=math.hypot(room.goal[0] - x, room.goal[1] - y))
