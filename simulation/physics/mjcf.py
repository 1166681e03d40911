"""The chair and its world as MJCF text (MuJoCo's XML): pure, no mujoco import.

The chair (:class:`chairpilot.runtime.physical.PhysicalChair`):

* ``chassis``: a free body whose frame is the drive axle centre (x forward, y left, z up),
  carrying the chair's mass at (com_forward, 0, com_height) above the floor with its yaw
  inertia about the axle centre, and a rigidly attached ``passenger`` body; a collision box over
  the footprint (from 0.12 m above the floor) touches obstacles, never the floor (it is what
  hits an obstacle: the tyres and casters touch only the ground);
* two driven wheels ``wheel_right``, ``wheel_left`` on hinges about the axle at +-track/2 (torque
  actuators ``motor_right``, ``motor_left``: the drive law is the backend's), tyres as spheres of
  the wheel radius (one contact point on the tread line, so the track is exact);
* ``count`` casters: a swivel hinge about the vertical at each position (damped by
  ``swivel_damping``) and a free-spinning caster wheel ``trail`` behind it.

The world (:class:`chairpilot.runtime.world.World`): the floor plane; each ramp a wedge (a convex mesh)
rising from (x0, y0) to (x1, y1); each threshold a box of its height, :data:`THRESHOLD_DEPTH`
deep across the segment; each obstacle a prism over its polygon (triangulated, so concave
polygons are exact; geom group :data:`OBSTACLE_GROUP`, the one the rangefinder sees).
Friction patches have no geometry: the backend sets the tyres' friction from
:meth:`chairpilot.runtime.world.World.friction_at` under each wheel.

Chair geoms collide with the world only, never with each other: the tyres and casters with the
ground (floor, ramps, thresholds: contype 1, conaffinity 1), the chassis box also with the
obstacles (contype 4, conaffinity 4). A tyre is a sphere of the wheel's radius, as wide as it is
tall, so it must not touch an obstacle: beside a door post it would stand out 0.175 m past the
footprint, where the real tyre does not.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> from chairpilot.runtime.world import World
>>> xml = chair_mjcf(load_model().physical, World(), pose=(0.0, 0.0, 0.0))
>>> xml.count('type="hinge"'), 'name="motor_right"' in xml   # 2 wheels, 2 casters x 2
(6, True)
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from chairpilot.runtime.physical import PASSENGER_COM_HEIGHT, FOOTPRINT, PhysicalChair
from chairpilot.runtime.world import Ramp, World

__all__ = ["chair_mjcf", "ground_at", "triangulate", "TIMESTEP", "THRESHOLD_DEPTH",
           "WHEEL_MASS", "CASTER_MASS", "CHASSIS_CLEARANCE", "OBSTACLE_GROUP"]

#: [s] the physics step (5 steps per 20 ms period)
TIMESTEP = 0.004
#: [m] a threshold's depth along the direction of travel
THRESHOLD_DEPTH = 0.05
#: [kg] each driven wheel (tyre, rim, hub)
WHEEL_MASS = 4.0
#: [kg] each caster: fork and wheel
CASTER_MASS = 0.8
#: the tyres' contact impedance (MuJoCo's solimp): near-rigid, so that a braked chair on a
#: slope does not creep through the soft contact's friction
SOLIMP = "0.99 0.999 0.001"
#: [m] the chassis box's underside above the floor
CHASSIS_CLEARANCE = 0.12
#: the obstacles' geom group: what the rangefinder sees (the floor, ramps, thresholds and the
#: chair itself are in group 0)
OBSTACLE_GROUP = 1


def _f(*xs: float) -> str:
    return " ".join(f"{x:.9g}" for x in xs)


def ground_at(world: World, x: float, y: float) -> tuple[float, tuple[float, float, float]]:
    """Height [m] and unit normal of the ground under (x, y): a ramp's surface or the floor."""
    for r in world.ramps:
        s, lat = _ramp_coords(r, x, y)
        if 0.0 <= s <= r.length and abs(lat) <= 0.5 * r.width:
            k = math.tan(math.radians(r.slope_deg))
            ux, uy = (r.x1 - r.x0) / r.length, (r.y1 - r.y0) / r.length
            n = (-k * ux, -k * uy, 1.0)
            norm = math.sqrt(1.0 + k * k)
            return s * k, (n[0] / norm, n[1] / norm, n[2] / norm)
    return 0.0, (0.0, 0.0, 1.0)


def _ramp_coords(r: Ramp, x: float, y: float) -> tuple[float, float]:
    ux, uy = (r.x1 - r.x0) / r.length, (r.y1 - r.y0) / r.length
    dx, dy = x - r.x0, y - r.y0
    return dx * ux + dy * uy, -dx * uy + dy * ux


def _quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return (w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2)


def _start_frame(world: World, pose: Sequence[float], radius: float
                 ) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """The chassis position and quaternion at ``pose`` on the ground: the yaw, tilted onto
    the ground's normal (a chair on a ramp stands on it)."""
    x, y, th = (float(p) for p in pose)
    h, n = ground_at(world, x, y)
    yaw = (math.cos(0.5 * th), 0.0, 0.0, math.sin(0.5 * th))
    # the rotation taking z to n: about the axis z x n by the angle acos(n_z)
    ax, ay = -n[1], n[0]
    s = math.hypot(ax, ay)
    if s < 1e-12:
        tilt = (1.0, 0.0, 0.0, 0.0)
    else:
        ang = math.acos(max(-1.0, min(1.0, n[2])))
        tilt = (math.cos(0.5 * ang), math.sin(0.5 * ang) * ax / s,
                math.sin(0.5 * ang) * ay / s, 0.0)
    q = _quat_mul(tilt, yaw)
    # the axle stands above (x, y): a wheel of the radius touches the ground's plane
    return (x, y, h + radius / n[2] + 0.002), q


def triangulate(polygon: Sequence[tuple[float, float]]) -> list[tuple[int, int, int]]:
    """Ear-clipping triangulation of a simple polygon (either orientation).

    >>> triangulate([(0, 0), (2, 0), (2, 2), (1, 1), (0, 2)])   # a concave pentagon
    [(1, 2, 3), (0, 1, 3), (0, 3, 4)]
    """
    pts = [(float(x), float(y)) for x, y in polygon]
    area = 0.5 * sum(pts[i - 1][0] * pts[i][1] - pts[i][0] * pts[i - 1][1]
                     for i in range(len(pts)))
    idx = list(range(len(pts)))
    if area < 0:  # clockwise: walk it counter-clockwise
        idx.reverse()

    def cross(o: int, a: int, b: int) -> float:
        return ((pts[a][0] - pts[o][0]) * (pts[b][1] - pts[o][1])
                - (pts[a][1] - pts[o][1]) * (pts[b][0] - pts[o][0]))

    def inside(p: int, a: int, b: int, c: int) -> bool:
        return cross(a, b, p) >= 0 and cross(b, c, p) >= 0 and cross(c, a, p) >= 0

    out = []
    guard = 0
    while len(idx) > 3 and guard < 10000:
        guard += 1
        for k in range(len(idx)):
            a, b, c = idx[k - 1], idx[k], idx[(k + 1) % len(idx)]
            if cross(a, b, c) <= 1e-12:
                continue
            if any(inside(p, a, b, c) for p in idx if p not in (a, b, c)):
                continue
            out.append((a, b, c))
            idx.pop(k)
            break
        else:  # degenerate (collinear) rest: fan it
            break
    for k in range(1, len(idx) - 1):
        out.append((idx[0], idx[k], idx[k + 1]))
    return out


def _world_xml(world: World) -> tuple[list[str], list[str]]:
    """(asset lines, worldbody lines) of the floor, ramps, thresholds and obstacles."""
    assets: list[str] = []
    body = [f'<geom name="floor" type="plane" size="0 0 1" friction="{world.floor.friction:g} '
            '0.005 0.0001" contype="1" conaffinity="1"/>']
    for i, r in enumerate(world.ramps):
        ux, uy = (r.x1 - r.x0) / r.length, (r.y1 - r.y0) / r.length
        wx, wy = -uy * 0.5 * r.width, ux * 0.5 * r.width
        v = []
        for (px, py) in ((r.x0 + wx, r.y0 + wy), (r.x0 - wx, r.y0 - wy)):
            v.append((px, py, 0.0))
        for (px, py) in ((r.x1 + wx, r.y1 + wy), (r.x1 - wx, r.y1 - wy)):
            v.append((px, py, -0.001))
            v.append((px, py, r.rise))
        assets.append(f'<mesh name="ramp{i}" vertex="{_f(*[c for p in v for c in p])}"/>')
        body.append(f'<geom name="ramp{i}" type="mesh" mesh="ramp{i}" contype="1" '
                    'conaffinity="1"/>')
    for i, t in enumerate(world.thresholds):
        length = math.hypot(t.x1 - t.x0, t.y1 - t.y0)
        yaw = math.atan2(t.y1 - t.y0, t.x1 - t.x0)
        body.append(f'<geom name="threshold{i}" type="box" size="{_f(0.5 * length, 0.5 * THRESHOLD_DEPTH, 0.5 * t.height)}" '
                    f'pos="{_f(0.5 * (t.x0 + t.x1), 0.5 * (t.y0 + t.y1), 0.5 * t.height)}" '
                    f'euler="0 0 {yaw:.9g}" contype="1" conaffinity="1"/>')
    for i, o in enumerate(world.obstacles):
        for j, (a, b, c) in enumerate(triangulate(o.polygon)):
            verts = [c2 for k in (a, b, c) for z in (0.0, o.height)
                     for c2 in (o.polygon[k][0], o.polygon[k][1], z)]
            assets.append(f'<mesh name="obstacle{i}_{j}" vertex="{_f(*verts)}"/>')
            body.append(f'<geom name="obstacle{i}_{j}" type="mesh" mesh="obstacle{i}_{j}" '
                        f'group="{OBSTACLE_GROUP}" contype="4" conaffinity="4"/>')
    return assets, body


def _chassis_inertia(p: PhysicalChair, r: float) -> str:
    b = p.body
    length, width, _ = FOOTPRINT
    izz = max(b.yaw_inertia - b.mass * b.com_forward ** 2, 1e-3 * b.mass)
    height = 2.0 * b.com_height
    ixx = max(b.mass * (width ** 2 + height ** 2) / 12, 0.5 * izz)
    iyy = max(b.mass * (length ** 2 + height ** 2) / 12, 0.5 * izz)
    return (f'<inertial pos="{_f(b.com_forward, 0.0, b.com_height - r)}" mass="{b.mass:.9g}" '
            f'diaginertia="{_f(ixx, iyy, izz)}"/>')


def _wheel_xml(side: str, y: float, radius: float, r_axle: float, p: PhysicalChair) -> str:
    w = p.wheels
    i_spin = 0.5 * WHEEL_MASS * radius ** 2
    i_other = 0.25 * WHEEL_MASS * radius ** 2 + WHEEL_MASS * w.width ** 2 / 12
    return (f'<body name="wheel_{side}" pos="{_f(0.0, y, radius - r_axle)}">'
            f'<joint name="wheel_{side}" type="hinge" axis="0 1 0" damping="0.01"/>'
            f'<inertial pos="0 0 0" mass="{WHEEL_MASS:g}" diaginertia="{_f(i_other, i_spin, i_other)}"/>'
            f'<geom name="tyre_{side}" type="sphere" size="{radius:.9g}" friction="{w.friction:g} '
            f'0.005 0.0001" priority="1" condim="3" solimp="{SOLIMP}" contype="2" conaffinity="1"/></body>')


def _caster_xml(i: int, x: float, y: float, r_axle: float, p: PhysicalChair) -> str:
    c = p.casters
    rc = c.wheel_radius
    m_w, m_f = 0.5 * CASTER_MASS, 0.5 * CASTER_MASS
    i_w = 0.5 * m_w * rc ** 2
    return (f'<body name="caster{i}" pos="{_f(x, y, 0.0)}">'
            f'<joint name="swivel{i}" type="hinge" axis="0 0 1" damping="{c.swivel_damping:.9g}" '
            'armature="0.0005"/>'
            f'<inertial pos="{_f(-0.5 * c.trail, 0.0, 0.5 * (rc - r_axle))}" mass="{m_f:g}" '
            'diaginertia="0.001 0.001 0.001"/>'
            f'<body name="caster{i}_wheel" pos="{_f(-c.trail, 0.0, rc - r_axle)}">'
            f'<joint name="caster{i}_axle" type="hinge" axis="0 1 0" damping="0.002" '
            'armature="0.0002"/>'
            f'<inertial pos="0 0 0" mass="{m_w:g}" diaginertia="{_f(0.5 * i_w, i_w, 0.5 * i_w)}"/>'
            f'<geom name="caster{i}_tyre" type="sphere" size="{rc:.9g}" friction="'
            f'{p.wheels.friction:g} 0.005 0.0001" priority="1" condim="3" solimp="{SOLIMP}" contype="2" '
            'conaffinity="1"/></body></body>')


def chair_mjcf(p: PhysicalChair, world: World, *, pose: Sequence[float] = (0.0, 0.0, 0.0),
               timestep: float = TIMESTEP) -> str:
    """The MJCF of the chair ``p`` standing at ``pose`` (x, y, theta) in ``world``."""
    w = p.wheels
    r = 0.5 * (w.radius_right + w.radius_left)
    pos, quat = _start_frame(world, pose, r)
    length, width, behind = FOOTPRINT
    box_h = max(p.body.com_height * 2 - CHASSIS_CLEARANCE, 0.1)
    assets, ground = _world_xml(world)
    passenger = ""
    if p.body.passenger_mass > 0:
        m = p.body.passenger_mass
        passenger = (f'<body name="passenger" pos="{_f(p.body.passenger_com_forward, 0.0, PASSENGER_COM_HEIGHT - r)}">'
                     f'<inertial pos="0 0 0" mass="{m:.9g}" diaginertia="{_f(0.08 * m, 0.07 * m, 0.04 * m)}"/>'
                     '</body>')
    casters = "".join(_caster_xml(i, x, y, r, p) for i, (x, y) in enumerate(p.casters.positions))
    chassis = (f'<body name="chassis" pos="{_f(*pos)}" quat="{_f(*quat)}"><freejoint name="chassis"/>'
               + _chassis_inertia(p, r)
               + f'<geom name="frame" type="box" size="{_f(0.5 * length, 0.5 * width, 0.5 * box_h)}" '
               f'pos="{_f(0.5 * length - behind, 0.0, CHASSIS_CLEARANCE + 0.5 * box_h - r)}" '
               'mass="0" contype="2" conaffinity="5"/>'
               + passenger
               + _wheel_xml("right", -0.5 * w.track, w.radius_right, r, p)
               + _wheel_xml("left", 0.5 * w.track, w.radius_left, r, p)
               + casters + '</body>')
    return "\n".join([
        '<mujoco model="chairpilot">',
        '<compiler angle="radian" inertiafromgeom="false"/>',
        f'<option timestep="{timestep:.9g}" integrator="implicitfast" cone="pyramidal" iterations="10" ls_iterations="10"/>',
        '<asset>', *assets, '</asset>',
        '<worldbody>', *ground, chassis, '</worldbody>',
        '<equality>',
        '<joint name="brake_right" joint1="wheel_right" polycoef="0 0 0 0 0" active="false" '
        'solref="0.005 1"/>',
        '<joint name="brake_left" joint1="wheel_left" polycoef="0 0 0 0 0" active="false" '
        'solref="0.005 1"/>',
        '</equality>',
        '<actuator>',
        '<motor name="motor_right" joint="wheel_right" gear="1"/>',
        '<motor name="motor_left" joint="wheel_left" gear="1"/>',
        '</actuator>',
        '</mujoco>'])
