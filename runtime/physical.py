"""The chair's physical description: the model file's optional ``[body]``, ``[wheels]``,
``[casters]`` and ``[motors]`` sections (all SI units), from which the physics world builds a
rigid-body chair (``chairpilot.simulation.physics``). The drive-level design never reads them.

Every key is optional; a missing key takes the documented default below, and a model file
without these sections loads as before (a default is never refused). The defaults describe
the paper's chair as far as the paper lets one: its wheel diameters and wheelbase come from
``[geometry]`` (radius = d / 2, track = wheelbase), its footprint from the door task (0.65 m wide,
1.1 m long, drive axle 0.35 m from the rear: the footprint's centre 0.2 m ahead of the axle), and
the rest are the values of a typical rear-wheel-drive powered chair with an adult passenger.

``[body]`` (chair without passenger; x forward from the drive axle centre, heights from the floor)

==========================  ===========  ===================================================
key                         default      meaning
==========================  ===========  ===================================================
mass                        60           chair mass [kg] (frame, batteries, motors)
com_height                  0.35         its centre of mass above the floor [m]
com_forward                 0.15         its centre of mass ahead of the drive axle [m]
yaw_inertia                 (derived)    about the axle centre [kg m^2]; default
                                         mass ((1.1^2 + 0.65^2) / 12 + 0.2^2), the footprint
passenger_mass              75           [kg] (0: an empty chair)
passenger_com_forward       0.15         the passenger's centre of mass ahead of the axle [m]
                                         (at :data:`PASSENGER_COM_HEIGHT` above the floor)
==========================  ===========  ===================================================

``[wheels]`` (the two driven wheels): ``radius_right``, ``radius_left`` [m] (default
``[geometry] d_right / 2``, ``d_left / 2``), ``track`` [m] (default ``[geometry] wheelbase``),
``width`` 0.05 [m], ``friction`` 0.8 (tyre-floor Coulomb; the floor's own friction, from the
world file, also applies: the smaller of the two).

``[casters]``: ``count`` 2, ``wheel_radius`` 0.1 [m] (at most 0.57 times the drive wheels'),
``trail`` 0.05 [m] (the caster wheel's
axle behind its swivel axis), ``positions`` [[0.55, 0.25], [0.55, -0.25]] (swivel axes from the
axle centre [m]; one per caster), ``swivel_damping`` 0.05 [N m s/rad].

``[motors]`` (one per driven wheel, torques and speeds at the wheel): ``torque_max`` 40 [N m],
``velocity_max`` 10 [rad/s], ``drive`` = ``"velocity"`` (default: the chair's own controller is
a velocity loop, as on a WHILL or an ODrive: a first-order set-point loop of ``bandwidth``
1.16 rad/s -- the inverse of the mean of the paper's g11 and g22 mean delays, 1.025 s and
0.7 s -- around a stiff inner PI loop that holds the speed against load and slope, within
``torque_max``) or ``"voltage"`` (a DC motor: ``kt`` 0.07 [N m/A], ``resistance`` 0.3 [ohm],
``gear`` 20 [motor turns per wheel turn], ``voltage_per_u`` 16 [V per input unit]: the supply
is ``voltage_per_u`` times the larger input range ``[limits] u_max``).

Wheel encoders are ``[geometry] ticks_per_rev`` and ``counter_bits`` as on the chair.

Example
-------
>>> from chairpilot.runtime.model import Geometry
>>> p = parse_physical({"body": {"passenger_mass": 0}}, source="chair.toml",
...                    geometry=Geometry(0.35, 0.35, 0.55))
>>> p.body.passenger_mass, p.wheels.radius_right, p.motors.drive
(0.0, 0.175, 'velocity')
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from .errors import ModelError

__all__ = ["Body", "Wheels", "Casters", "Motors", "PhysicalChair", "PHYSICAL_SECTIONS",
           "PASSENGER_COM_HEIGHT", "FOOTPRINT", "parse_physical", "default_physical"]

#: the passenger's centre of mass above the floor [m] (seated adult)
PASSENGER_COM_HEIGHT = 0.6
#: the default caster wheel radius is at most this fraction of the drive wheels' (0.1 / 0.175)
CASTER_PER_WHEEL = 0.57
#: the footprint: (length [m], width [m], the axle's distance from the rear [m]) of the door task
FOOTPRINT = (1.1, 0.65, 0.35)


@dataclass(frozen=True)
class Body:
    """The chair's rigid body and its passenger (see the module docstring)."""

    mass: float = 60.0
    com_height: float = 0.35
    com_forward: float = 0.15
    yaw_inertia: float = 0.0  # [kg m^2] about the axle centre, chair only (derived when 0)
    passenger_mass: float = 75.0
    passenger_com_forward: float = 0.15

    @property
    def total_mass(self) -> float:
        return self.mass + self.passenger_mass


@dataclass(frozen=True)
class Wheels:
    """The two driven wheels."""

    radius_right: float
    radius_left: float
    track: float
    width: float = 0.05
    friction: float = 0.8


@dataclass(frozen=True)
class Casters:
    """The swivel casters."""

    count: int = 2
    wheel_radius: float = 0.1
    trail: float = 0.05
    positions: tuple[tuple[float, float], ...] = ((0.55, 0.25), (0.55, -0.25))
    swivel_damping: float = 0.05


@dataclass(frozen=True)
class Motors:
    """The wheel drives (torques and speeds at the wheel)."""

    torque_max: float = 40.0
    velocity_max: float = 10.0
    drive: str = "velocity"
    bandwidth: float = 1.16
    kt: float = 0.07
    resistance: float = 0.3
    gear: float = 20.0
    voltage_per_u: float = 16.0


@dataclass(frozen=True)
class PhysicalChair:
    """The four sections together; ``given`` names the sections the file wrote."""

    body: Body
    wheels: Wheels
    casters: Casters
    motors: Motors
    given: tuple[str, ...] = ()


#: section -> its keys
PHYSICAL_SECTIONS: dict[str, tuple[str, ...]] = {
    "body": ("mass", "com_height", "com_forward", "yaw_inertia", "passenger_mass",
             "passenger_com_forward"),
    "wheels": ("radius_right", "radius_left", "track", "width", "friction"),
    "casters": ("count", "wheel_radius", "trail", "positions", "swivel_damping"),
    "motors": ("torque_max", "velocity_max", "drive", "bandwidth", "kt", "resistance", "gear",
               "voltage_per_u"),
}

# (lo, hi, lo_open) of every number: values no wheelchair has are refused
_RANGES: dict[str, tuple[float, float, bool]] = {
    "mass": (0.0, 500.0, True), "com_height": (0.0, 2.0, True), "com_forward": (-1.0, 1.5, False),
    "yaw_inertia": (0.0, 500.0, True), "passenger_mass": (0.0, 300.0, False),
    "passenger_com_forward": (-1.0, 1.5, False),
    "radius_right": (0.02, 0.6, False), "radius_left": (0.02, 0.6, False),
    "track": (0.1, 2.0, False), "width": (0.005, 0.3, False), "friction": (0.05, 2.0, False),
    "wheel_radius": (0.01, 0.3, False), "trail": (0.0, 0.3, False),
    "swivel_damping": (0.0, 100.0, False),
    "torque_max": (0.0, 1000.0, True), "velocity_max": (0.0, 100.0, True),
    "bandwidth": (0.05, 200.0, False), "kt": (0.0, 10.0, True), "resistance": (0.0, 100.0, True),
    "gear": (0.0, 1000.0, True), "voltage_per_u": (0.0, 1000.0, True),
}
_DRIVES = ("velocity", "voltage")


def _fail(source: str, where: str, msg: str) -> ModelError:
    return ModelError(f"{source}: {where}: {msg}")


def _number(source: str, sec: str, t: dict, k: str, default: float) -> float:
    if k not in t:
        return float(default)
    v = t[k]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise _fail(source, f"[{sec}] {k}", f"must be a number, got {v!r}")
    lo, hi, lo_open = _RANGES[k]
    v = float(v)
    if not (math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi):
        raise _fail(source, f"[{sec}] {k}",
                    f"{v!r} is outside {'(' if lo_open else '['}{lo:g}, {hi:g}]")
    return v


def _table(source: str, doc: dict, sec: str) -> dict:
    t = doc.get(sec, {})
    if not isinstance(t, dict):
        raise _fail(source, f"[{sec}]", "must be a table")
    extra = sorted(set(t) - set(PHYSICAL_SECTIONS[sec]))
    if extra:
        raise _fail(source, f"[{sec}] {extra[0]}", "unknown key (expected one of "
                    f"{', '.join(PHYSICAL_SECTIONS[sec])})")
    return t


def _positions(source: str, t: dict, count: int) -> tuple[tuple[float, float], ...]:
    raw = t.get("positions")
    if raw is None:
        if count != 2:
            raise _fail(source, "[casters] positions", f"missing: give one [x, y] per caster "
                        f"(count = {count})")
        return Casters.positions
    if not isinstance(raw, list) or len(raw) != count:
        raise _fail(source, "[casters] positions",
                    f"must be a list of {count} [x, y] points (one per caster), got {raw!r}")
    out = []
    for i, p in enumerate(raw):
        if (not isinstance(p, list) or len(p) != 2
                or any(isinstance(c, bool) or not isinstance(c, (int, float))
                       or not math.isfinite(c) or abs(c) > 2.0 for c in p)):
            raise _fail(source, f"[casters] positions[{i}]",
                        f"must be [x, y] within 2 m of the axle centre, got {p!r}")
        if abs(float(p[0])) < 0.1:
            raise _fail(source, f"[casters] positions[{i}]", "a caster on the drive axle "
                        "(|x| < 0.1 m) carries no load: the chair would tip over")
        out.append((float(p[0]), float(p[1])))
    return tuple(out)


def parse_physical(doc: dict[str, Any], *, source: str, geometry: Any) -> PhysicalChair:
    """Validate the four sections of a parsed model file (absent ones take the defaults).

    ``geometry`` is the file's :class:`chairpilot.runtime.model.Geometry` (wheel radii and track default
    to it). Bad values raise :class:`ModelError` naming the file, section and key.
    """
    t = _table(source, doc, "body")
    body = Body(**{k: _number(source, "body", t, k, getattr(Body, k))
                   for k in PHYSICAL_SECTIONS["body"]})
    if body.yaw_inertia == 0.0:
        length, width, behind = FOOTPRINT
        ahead = 0.5 * length - behind
        body = Body(**{**body.__dict__,
                       "yaw_inertia": body.mass * ((length ** 2 + width ** 2) / 12 + ahead ** 2)})
    if body.com_height <= 0.0:
        raise _fail(source, "[body] com_height", "must be above the floor")
    t = _table(source, doc, "wheels")
    wheels = Wheels(
        radius_right=_number(source, "wheels", t, "radius_right", 0.5 * geometry.d_right),
        radius_left=_number(source, "wheels", t, "radius_left", 0.5 * geometry.d_left),
        track=_number(source, "wheels", t, "track", geometry.wheelbase),
        width=_number(source, "wheels", t, "width", Wheels.width),
        friction=_number(source, "wheels", t, "friction", Wheels.friction))
    t = _table(source, doc, "casters")
    count = t.get("count", Casters.count)
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 6:
        raise _fail(source, "[casters] count", f"must be a whole number in [1, 6], got {count!r}")
    r_drive = 0.5 * (wheels.radius_right + wheels.radius_left)
    casters = Casters(count=count,
                      wheel_radius=_number(source, "casters", t, "wheel_radius",
                                           min(Casters.wheel_radius, CASTER_PER_WHEEL * r_drive)),
                      trail=_number(source, "casters", t, "trail", Casters.trail),
                      positions=_positions(source, t, count),
                      swivel_damping=_number(source, "casters", t, "swivel_damping",
                                             Casters.swivel_damping))
    if "wheel_radius" in t and casters.wheel_radius > r_drive + 0.05:
        raise _fail(source, "[casters] wheel_radius", f"{casters.wheel_radius:g} m is larger "
                    "than the drive wheels allow (the chassis would tilt backwards)")
    t = _table(source, doc, "motors")
    drive = t.get("drive", Motors.drive)
    if drive not in _DRIVES:
        raise _fail(source, "[motors] drive", f"must be \"velocity\" or \"voltage\", got {drive!r}")
    motors = Motors(drive=drive, **{k: _number(source, "motors", t, k, getattr(Motors, k))
                                    for k in PHYSICAL_SECTIONS["motors"] if k != "drive"})
    return PhysicalChair(body, wheels, casters, motors,
                         given=tuple(s for s in PHYSICAL_SECTIONS if s in doc))


def default_physical(geometry: Any) -> PhysicalChair:
    """The defaults for a chair of ``geometry`` (a file without any of the four sections)."""
    return parse_physical({}, source="<defaults>", geometry=geometry)
