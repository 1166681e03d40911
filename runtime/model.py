"""The chair model file (TOML): one validating loader for the design stage and the simulator.

Sections: ``[plant]`` with g11, g12, g21, g22 as ``{num = [...], den = [...]}``
(descending powers of s); optional ``[plant.lower]`` / ``[plant.upper]`` (explicit bounds G1, G2)
or ``[uncertainty]`` ranges; ``[sampling] ts``; ``[geometry]``; ``[tracker]``; ``[limits]``; ``[footprint]`` (the chair's
outline, used by the door task and its clearance);
``[backend.NAME]`` sections configure a hardware backend (kept here as written, validated by
the hardware layer: ``chairpilot.hw_io.backend_sections``); ``[bag]`` names the wheel joints of a ROS 2
bag's sensor_msgs/JointState (:class:`BagJoints`, read by ``chairpilot.design.bags``); the optional
``[body]``, ``[wheels]``, ``[casters]`` and ``[motors]`` sections describe the chair's rigid body
for the physics world (:mod:`chairpilot.runtime.physical`, with documented defaults; the drive-level design
never reads them).
A section that is absent takes the paper's default (see :data:`PAPER_MODEL_PATH`), except
``[plant]`` when the caller requires it; so does a key missing from ``[limits]``.

Plausibility (docs/safety.md D5): values no wheelchair can have are refused with the range
(:data:`TS_RANGE`, ts at most a fifth of the plant's fastest time constant, and
:data:`PHYSICAL_BOUNDS`, the one table of the chair's physical bounds that the artefact loader
applies too: wheel diameters 0.1 to 0.8 m, wheelbase 0.3 to 1.2 m, ``v_max`` at most 4.2 m/s,
the 15 km/h class limit of ISO 7176, ``a_max`` at most 3 m/s^2); values that are possible but
unusual are accepted with a warning (:attr:`ChairModel.warnings`, also issued as a
:class:`chairpilot.runtime.errors.ModelWarning`, which the command line prints as one line each).

Example
-------
>>> m = load_model()             # the paper's chair
>>> round(m.plant.g11.dcgain(), 3)
1.4
"""

from __future__ import annotations

import hashlib
import math
import tomllib
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .errors import ModelError, ModelWarning, too_long_integer
from .lti import TransferFunction
from .nmpc import NmpcParams
from .physical import PHYSICAL_SECTIONS, PhysicalChair, parse_physical
from .schema import Reader, Record, key
from .userinput import input_config

__all__ = [
    "PAPER_MODEL_PATH",
    "Plant",
    "Geometry",
    "TrackerGains",
    "Limits",
    "Footprint",
    "FOOTPRINT_RANGES",
    "Uncertainty",
    "UNCERTAINTY_MAX",
    "Plausible",
    "TS_RANGE",
    "TS_USUAL",
    "TS_PER_TIME_CONSTANT",
    "LIMIT_RANGES",
    "Bound",
    "PHYSICAL_BOUNDS",
    "GEOMETRY_ONLY_BOUNDS",
    "BACKEND_NAMES",
    "BagJoints",
    "BAG_UNITS",
    "ChairModel",
    "fastest_time_constant",
    "unusual_values",
    "load_model",
    "nominal_plant",
    "bag_joints",
    "parse_model",
]

PAPER_MODEL_PATH = Path(__file__).with_name("data") / "paper.toml"
ENTRY_NAMES = ("g11", "g12", "g21", "g22")


@dataclass(frozen=True)
class Plausible:
    """Where a value of the model file may lie: refused outside ``(0, hi]``, warned outside
    ``usual`` (a wheelchair could have it, but it is more often a typo or a unit slip).

    Attributes
    ----------
    hi : float
        the largest value accepted [unit].
    usual : (float, float)
        the range that gives no warning [unit].
    unit : str
        the unit, as printed.
    why : str
        where ``hi`` comes from (printed with a refusal).
    """

    hi: float
    usual: tuple[float, float]
    unit: str
    why: str = ""


#: the sampling period [s] the runtime loop accepts: 1 ms to 100 ms
TS_RANGE = (0.001, 0.1)
#: a sampling period outside this range [s] gives a warning
TS_USUAL = (0.005, 0.05)
#: ts must be at most this fraction of the fastest time constant of the nominal plant
TS_PER_TIME_CONSTANT = 0.2

#: the plausible range of every ``[limits]`` entry except ``u_max`` (input units, any positive)
LIMIT_RANGES: dict[str, Plausible] = {
    "v_max": Plausible(4.2, (0.3, 2.0), "m/s", "15 km/h, the ISO 7176 class limit of powered "
                       "wheelchairs"),
    "w_max": Plausible(2 * math.pi, (0.3, 3.0), "rad/s", "one turn per second"),
    "a_max": Plausible(3.0, (0.2, 2.0), "m/s^2", "0.3 g: more than a powered chair's drive "
                       "and brakes give, and more than an occupant stays seated through"),
    "alpha_max": Plausible(20.0, (0.5, 8.0), "rad/s^2", "a turn on the spot of the narrowest "
                           "chair (0.3 m) at the 3 m/s^2 rim acceleration"),
    "jerk_max": Plausible(100.0, (0.5, 20.0), "m/s^3", "beyond any powered chair"),
    "angular_jerk_max": Plausible(200.0, (1.0, 50.0), "rad/s^3", "beyond any powered chair"),
    "wheel_speed_max": Plausible(6.3, (0.3, 3.0), "m/s", "1.5 x the 4.2 m/s class limit: the "
                                 "outer wheel of a turn"),
}


@dataclass(frozen=True)
class Bound:
    """Where a physical quantity of a chair may lie: ``[lo, hi]`` (``(lo, hi]`` with
    ``lo_open``) in ``unit``; ``why`` says where the range comes from (printed with a refusal)."""

    lo: float
    hi: float
    unit: str
    why: str
    lo_open: bool = False

    def text(self) -> str:
        """The range as printed: ``[0.1, 0.8] m``."""
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}] {self.unit}"


#: The physical bounds of a chair: one table for the model file (:func:`parse_model`) and the
#: artefact loader (the ``Geometry`` and ``Limits`` records of :mod:`chairpilot.runtime.artefact` declare
#: their keys with these bounds). A value outside is refused, naming the range and its reason.
PHYSICAL_BOUNDS: dict[str, Bound] = {
    "geometry.d_right": Bound(0.1, 0.8, "m", "the drive wheels of powered wheelchairs"),
    "geometry.d_left": Bound(0.1, 0.8, "m", "the drive wheels of powered wheelchairs"),
    "geometry.wheelbase": Bound(0.3, 1.2, "m", "the track of a wheelchair: a seat between "
                                "the wheels, and through a door"),
    **{f"limits.{k}": Bound(0.0, rng.hi, rng.unit, rng.why, lo_open=True)
       for k, rng in LIMIT_RANGES.items()},
}
#: A model file with only ``[geometry]`` (no ``[plant]``: the nominal geometry of a
#: calibration, read with ``require_plant=False``) may describe any differential-drive robot
#: (the public odometry data sets are small robots): its geometry is held to these wider bounds.
GEOMETRY_ONLY_BOUNDS: dict[str, Bound] = {
    "geometry.d_right": Bound(0.02, 2.0, "m", "the wheels of a differential-drive robot"),
    "geometry.d_left": Bound(0.02, 2.0, "m", "the wheels of a differential-drive robot"),
    "geometry.wheelbase": Bound(0.05, 3.0, "m", "the track of a differential-drive robot"),
}


def _b(name: str) -> dict:
    """The ``key()`` bounds of ``name`` in :data:`PHYSICAL_BOUNDS`."""
    b = PHYSICAL_BOUNDS[name]
    return dict(lo=b.lo, hi=b.hi, lo_open=b.lo_open)


@dataclass(frozen=True)
class Plant(Record):
    """A 2x2 transfer matrix from the chair's two inputs to (v [m/s], omega [rad/s])."""

    g11: TransferFunction = key("input 1 -> v [m/s per input unit]")
    g12: TransferFunction = key("input 2 -> v [m/s per input unit]")
    g21: TransferFunction = key("input 1 -> omega [rad/s per input unit]")
    g22: TransferFunction = key("input 2 -> omega [rad/s per input unit]")

    @property
    def entries(self) -> list[list[TransferFunction]]:
        return [[self.g11, self.g12], [self.g21, self.g22]]


@dataclass(frozen=True)
class Geometry(Record):
    """Odometry geometry of the chair (paper 3.6) and its wheel encoders."""

    d_right: float = key("right wheel diameter [m]", **_b("geometry.d_right"))
    d_left: float = key("left wheel diameter [m]", **_b("geometry.d_left"))
    wheelbase: float = key("distance between the wheel contact points [m]",
                           **_b("geometry.wheelbase"))
    ticks_per_rev: int = key("encoder ticks per wheel revolution", default=4096, lo=1,
                             hi=10**7)
    counter_bits: int = key("encoder counter width (it wraps)", default=32, choices=(16, 32))


@dataclass(frozen=True)
class TrackerGains(Record):
    """Kanayama's tracking-law gains (the paper's equation 3.5)."""

    kx: float = key("along-track gain K_x [1/s]", lo=0.0, hi=1e3, lo_open=True)
    ky: float = key("cross-track gain K_y [1/m^2]", lo=0.0, hi=1e3, lo_open=True)
    ktheta: float = key("heading gain K_theta [1/m]", lo=0.0, hi=1e3, lo_open=True)
    nmpc: NmpcParams | None = key("the NMPC tracker's frozen parameters (design --tracker "
                                  "nmpc; absent: Kanayama only)", optional=True)


@dataclass(frozen=True)
class Limits(Record):
    """The chair's motion limits (applied after every controller, S4) and input range."""

    v_max: float = key("largest abs(v) [m/s]", **_b("limits.v_max"))
    w_max: float = key("largest abs(omega) [rad/s]", **_b("limits.w_max"))
    a_max: float = key("largest abs(dv/dt) [m/s^2], also the controlled-stop deceleration",
                       **_b("limits.a_max"))
    alpha_max: float = key("largest abs(d omega/dt) [rad/s^2]", **_b("limits.alpha_max"))
    jerk_max: float = key("largest abs(d^2 v/dt^2) [m/s^3]", **_b("limits.jerk_max"))
    angular_jerk_max: float = key("largest abs(d^2 omega/dt^2) [rad/s^3]",
                                  **_b("limits.angular_jerk_max"))
    wheel_speed_max: float = key("largest rim speed of either wheel [m/s]",
                                 **_b("limits.wheel_speed_max"))
    u_max: tuple[float, float] = key("saturation of the chair's two inputs [input units]",
                                     lo=0.0, hi=1e6, lo_open=True)
    task_speed_scale: float | None = key(
        "the reference tasks' cruising speed as a fraction of their usual share of v_max "
        "(chosen by train for this chair so that it holds the tasks; absent: 1)",
        optional=True, lo=0.0, hi=1.0, lo_open=True)


#: where the ``[footprint]`` entries may lie [m]: refused above (no wheelchair is larger)
FOOTPRINT_RANGES = {"width": 2.0, "length": 3.0, "axle_from_rear": 3.0}


@dataclass(frozen=True)
class Footprint(Record):
    """The chair's footprint: a rectangle ``width`` x ``length``, the drive axle (the pose
    point) ``axle_from_rear`` ahead of the rear edge, centred laterally. Units [m]; the
    defaults are the paper's chair (0.65 m x 1.1 m, axle 0.35 m from the rear)."""

    width: float = key("overall width [m]", default=0.65, lo=0.0,
                        hi=FOOTPRINT_RANGES["width"], lo_open=True)
    length: float = key("overall length [m]", default=1.1, lo=0.0,
                         hi=FOOTPRINT_RANGES["length"], lo_open=True)
    axle_from_rear: float = key("drive axle (the pose point) ahead of the rear edge [m]",
                                default=0.35, lo=0.0, hi=FOOTPRINT_RANGES["axle_from_rear"])

    def check(self, r: Reader, key: str) -> None:
        if self.axle_from_rear > self.length:
            raise r.fail(f"{key}.axle_from_rear", f"{self.axle_from_rear:g} m is behind the "
                         f"front edge: the axle must lie within the length {self.length:g} m")

    def corners_body(self):
        """The four corners in the chair frame (x forward, y left), counter-clockwise (4, 2)."""
        r, f, h = -self.axle_from_rear, self.length - self.axle_from_rear, self.width / 2
        return np.array([[r, -h], [f, -h], [f, h], [r, h]])


#: largest relative range of the default uncertainty family (gain and time constants)
UNCERTAINTY_MAX = 0.9


@dataclass(frozen=True)
class Uncertainty(Record):
    """The plant family: relative ranges (gain, time_constant) or explicit lower/upper plants.

    The defaults are the default family (a model file without ``[uncertainty]`` or explicit
    bounds): every gain +-20 %, every time constant +-30 %, independently.
    """

    gain: float = key("relative range of every Bode gain (+-)", default=0.20, lo=0.0,
                      hi=UNCERTAINTY_MAX)
    time_constant: float = key("relative range of every time constant (+-)", default=0.30,
                               lo=0.0, hi=UNCERTAINTY_MAX)
    lower: Plant | None = key("explicit lower-bound plant G1 (with upper)", optional=True)
    upper: Plant | None = key("explicit upper-bound plant G2 (with lower)", optional=True)

    def check(self, r: Reader, key: str) -> None:
        if (self.lower is None) != (self.upper is None):
            raise r.fail(f"{key}.{'upper' if self.upper is None else 'lower'}",
                         "missing (give both explicit bounds or neither)")


#: a controlled stop from v_max at a_max longer than this [m] gives a warning
STOP_DISTANCE_USUAL = 2.0


#: what a JointState's position of a wheel is in: "rad" (wheel angle) or "ticks" (counter)
BAG_UNITS = ("rad", "ticks")


@dataclass(frozen=True)
class BagJoints:
    """The model file's ``[bag]``: which joints of a sensor_msgs/JointState are the wheels.

    ``left_joint``, ``right_joint``: joint names (default ``left_wheel_joint``,
    ``right_wheel_joint``, as ROS 2's diff_drive_controller names them); ``units``: their
    position is the wheel angle ``"rad"`` (ROS's convention, the default) or the raw encoder
    counter ``"ticks"`` (wrapping per ``[geometry] counter_bits``).
    """

    left_joint: str = "left_wheel_joint"
    right_joint: str = "right_wheel_joint"
    units: str = "rad"


@dataclass(frozen=True)
class ChairModel:
    """A validated model file.

    Attributes
    ----------
    source, sha256 : str
        the file (as given) and the sha256 of its text.
    plant : Plant or None
        the nominal chair G0 (None only for a geometry-only file without defaults).
    uncertainty : Uncertainty
        the plant family.
    ts : float
        sampling period [s].
    geometry, tracker, limits :
        the odometry geometry, the tracking gains and the motion limits.
    defaults_used : tuple of str
        sections (``"sampling"``) and keys (``"limits.a_max"``) that took the paper's values.
    physical : PhysicalChair or None
        the optional ``[body]``, ``[wheels]``, ``[casters]``, ``[motors]`` sections with their
        defaults (:mod:`chairpilot.runtime.physical`): the rigid-body chair of the physics world.
    footprint : Footprint
        the chair's outline (``[footprint]``; the paper's when absent).
    backends : mapping
        ``[backend.NAME]`` sections (NAME in :data:`BACKEND_NAMES`), each a table of plain
        values as written: the hardware layer validates their keys and values
        (``chairpilot.hw_io.backend_sections``), since the runtime does not know the devices.
    bag : BagJoints
        the ``[bag]`` section (its defaults when absent).
    warnings : tuple of str
        one line per unusual value (file, key, value, the usual range); empty for the paper.
    """

    source: str
    sha256: str
    plant: Plant | None
    uncertainty: Uncertainty
    ts: float
    geometry: Geometry
    tracker: TrackerGains
    limits: Limits
    defaults_used: tuple[str, ...] = field(default=())
    warnings: tuple[str, ...] = field(default=())
    backends: Mapping[str, Mapping[str, object]] = field(default_factory=dict)
    bag: BagJoints = field(default_factory=BagJoints)
    physical: PhysicalChair | None = None
    footprint: Footprint = field(default_factory=Footprint)


#: backends that take a ``[backend.NAME]`` section of the model file
BACKEND_NAMES = ("serial", "whill", "odrive")

_SECTION_KEYS = {
    "plant": set(ENTRY_NAMES) | {"lower", "upper"},
    "uncertainty": {"gain", "time_constant"},
    "sampling": {"ts"},
    "geometry": {"d_right", "d_left", "wheelbase", "ticks_per_rev", "counter_bits"},
    "tracker": {"kx", "ky", "ktheta"},
    "footprint": set(FOOTPRINT_RANGES),
    "limits": {"v_max", "w_max", "a_max", "alpha_max", "jerk_max", "angular_jerk_max",
               "wheel_speed_max", "u_max"},
}
_FREE_SECTIONS = ("backend", "bag", "input")  # checked by _backends, bag_joints and
# chairpilot.runtime.userinput
_PHYSICAL = tuple(PHYSICAL_SECTIONS)  # optional, validated by chairpilot.runtime.physical


class _Reader:
    """Walks the parsed TOML, raising :class:`ModelError` that name file and key."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, msg: str) -> ModelError:
        return ModelError(f"{self.source}: {key}: {msg}")

    def table(self, doc: dict, key: str) -> dict:
        t = doc[key]
        if not isinstance(t, dict):
            raise self.fail(f"[{key}]", "must be a table")
        return t

    def number(self, t: dict, section: str, key: str, *, lo: float, hi: float,
               lo_open: bool = True, unit: str = "", why: str = "") -> float:
        """``t[key]`` as a float in ``(lo, hi]`` (``[lo, hi]`` without ``lo_open``)."""
        if key not in t:
            raise self.fail(f"[{section}] {key}", "missing")
        v = t[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.fail(f"[{section}] {key}", f"must be a number, got {v!r}")
        v = float(v)
        ok = math.isfinite(v) and (v > lo if lo_open else v >= lo) and v <= hi
        if not ok:
            u = f" {unit}" if unit else ""
            raise self.fail(f"[{section}] {key}",
                            f"{v!r}{u} is outside {'(' if lo_open else '['}{lo:g}, {hi:g}]{u}"
                            + (f" ({why})" if why else ""))
        return v

    def coeffs(self, t, where: str, key: str) -> list[float]:
        if key not in t:
            raise self.fail(f"{where}.{key}", "missing")
        v = t[key]
        if not isinstance(v, list) or not v:
            raise self.fail(f"{where}.{key}", "must be a non-empty list of numbers")
        out = []
        for i, c in enumerate(v):
            if isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c):
                raise self.fail(f"{where}.{key}[{i}]", f"must be a finite number, got {c!r}")
            out.append(float(c))
        return out

    def tf(self, t: dict, where: str) -> TransferFunction:
        if not isinstance(t, dict):
            raise self.fail(where, "must be a table { num = [...], den = [...] }")
        extra = set(t) - {"num", "den"}
        if extra:
            raise self.fail(where, f"unknown key {sorted(extra)[0]!r} (expected num, den)")
        num, den = self.coeffs(t, where, "num"), self.coeffs(t, where, "den")
        if all(c == 0.0 for c in den):
            raise self.fail(f"{where}.den", "is identically zero")
        g = TransferFunction.from_coeffs(num, den)
        if not g.is_proper:
            raise self.fail(where, f"is improper (numerator degree {len(g.num) - 1} > "
                                   f"denominator degree {len(g.den) - 1})")
        if len(g.den) > 1 and any(p.real >= 0 for p in g.poles()):
            raise self.fail(where, "has a pole in the closed right half-plane; the chair model "
                                   "must be stable")
        return g

    def plant(self, t: dict, where: str) -> Plant:
        missing = [n for n in ENTRY_NAMES if n not in t]
        if missing:
            raise self.fail(f"{where}.{missing[0]}",
                            "missing (a 2x2 plant needs g11, g12, g21, g22)")
        return Plant(*(self.tf(t[n], f"{where}.{n}") for n in ENTRY_NAMES))


def parse_model(text: str, *, source: str = "<model>", require_plant: bool = True,
                _defaults: "ChairModel | None" = None, _bootstrap: bool = False) -> ChairModel:
    """Parse and validate the text of a model file. See :func:`load_model`.

    Each entry of the result's ``warnings`` is also issued as a
    :class:`chairpilot.runtime.errors.ModelWarning`.
    """
    r = _Reader(source)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError(f"{source}: invalid TOML: {exc}") from None
    except ValueError:  # an integer beyond Python's digit limit (tomllib's int())
        raise ModelError(f"{source}: invalid TOML: {too_long_integer()}") from None
    _check_keys(r, doc)
    d = _defaults if _defaults is not None else (None if _bootstrap else _paper())

    def default(name: str) -> ChairModel:
        if d is None:  # only the paper's own file is read without defaults, and it has them all
            raise r.fail(f"[{name}]", "missing section")
        return d

    if "plant" in doc:
        plant: Plant | None = r.plant(r.table(doc, "plant"), "[plant]")
    elif require_plant:
        raise r.fail("[plant]", "missing section (g11, g12, g21, g22 are needed for a design)")
    else:
        plant = d.plant if d is not None else None
    if "limits" in doc:
        limits, limits_defaulted = _limits(r, r.table(doc, "limits"),
                                           d.limits if d is not None else None)
    else:
        limits, limits_defaulted = default("limits").limits, ()
    ts = (_ts(r, r.table(doc, "sampling")) if "sampling" in doc
          else default("sampling").ts)
    _check_ts_against_plant(r, ts, plant, given="sampling" in doc)
    if "input" in doc:  # the user's input device (chairpilot.runtime.userinput), checked here too
        input_config(doc["input"], source=source)
    geometry = (_geometry(r, r.table(doc, "geometry"),
                          geometry_only=not require_plant and "plant" not in doc)
                if "geometry" in doc
                else default("geometry").geometry)
    model = ChairModel(
        source=source, sha256=hashlib.sha256(text.encode()).hexdigest(), plant=plant,
        uncertainty=_uncertainty(r, doc, d.uncertainty if d is not None else Uncertainty()),
        ts=ts,
        geometry=geometry,
        tracker=(_tracker(r, doc) if "tracker" in doc else default("tracker").tracker),
        limits=limits,
        defaults_used=tuple(name for name in _SECTION_KEYS if name not in doc)
        + limits_defaulted,
        backends=_backends(r, doc), bag=bag_joints(doc, source=source),
        physical=parse_physical(doc, source=source, geometry=geometry),
        footprint=(_footprint(r, r.table(doc, "footprint")) if "footprint" in doc
                   else (d.footprint if d is not None else Footprint())))
    notes = unusual_values(model)
    for note in notes:
        warnings.warn(note, ModelWarning, stacklevel=2)
    return replace(model, warnings=notes)


def fastest_time_constant(plant: Plant) -> tuple[float, str] | None:
    """The shortest time constant 1/abs(p) over the poles p of the plant's non-zero entries.

    Returns
    -------
    (tau [s], entry name) or None when no entry has a pole (static gains).
    """
    best: tuple[float, str] | None = None
    for name, g in zip(ENTRY_NAMES, (plant.g11, plant.g12, plant.g21, plant.g22)):
        if g.is_zero:
            continue
        for p in g.poles():
            tau = 1.0 / abs(complex(p))
            if best is None or tau < best[0]:
                best = (tau, name)
    return best


def _ts(r: _Reader, t: dict) -> float:
    """``[sampling] ts`` within :data:`TS_RANGE` [s]."""
    return r.number(t, "sampling", "ts", lo=TS_RANGE[0], hi=TS_RANGE[1], lo_open=False,
                    unit="s", why="the runtime loop runs at 1 to 100 ms")


#: relative slack of the ts-versus-time-constant comparison (poles come from a root finder)
_RTOL = 1e-9


def _check_ts_against_plant(r: _Reader, ts: float, plant: Plant | None, *, given: bool) -> None:
    """Refuse ts slower than :data:`TS_PER_TIME_CONSTANT` times the fastest time constant."""
    fastest = fastest_time_constant(plant) if plant is not None else None
    if fastest is None:
        return
    tau, entry = fastest
    hi = TS_PER_TIME_CONSTANT * tau
    if ts > hi * (1 + _RTOL):
        need = (f"ts must be in [{TS_RANGE[0]:g}, {hi:.3g}] s" if hi >= TS_RANGE[0] else
                f"it needs ts <= {hi:.3g} s, below the {TS_RANGE[0]:g} s the runtime loop allows")
        raise r.fail("[sampling] ts", f"{ts:g} s{'' if given else ' (the default)'} is slower "
                     f"than a fifth of the plant's fastest time constant ({tau:.3g} s, in "
                     f"[plant].{entry}): {need}")


def _unusual_limits(src: str, lim: Limits) -> list[str]:
    out = []
    for k, rng in LIMIT_RANGES.items():
        v = getattr(lim, k)
        lo, hi = rng.usual
        if not lo <= v <= hi:
            out.append(f"{src}: [limits] {k} = {v:g} {rng.unit} is unusual for a wheelchair "
                       f"(usually {lo:g} to {hi:g} {rng.unit}); check the value and its unit")
    if lim.wheel_speed_max < lim.v_max:
        out.append(f"{src}: [limits] v_max = {lim.v_max:g} m/s is never reached: wheel_speed_max "
                   f"= {lim.wheel_speed_max:g} m/s caps the speed")
    stop = lim.v_max ** 2 / (2 * lim.a_max)
    if stop > STOP_DISTANCE_USUAL:
        out.append(f"{src}: [limits] a controlled stop from v_max = {lim.v_max:g} m/s at a_max = "
                   f"{lim.a_max:g} m/s^2 takes {stop:.2g} m (usually at most "
                   f"{STOP_DISTANCE_USUAL:g} m)")
    return out


def unusual_values(m: ChairModel) -> tuple[str, ...]:
    """One line per value of ``m`` that a wheelchair may have but rarely does (D5 warnings).

    Examples
    --------
    >>> unusual_values(load_model())
    ()
    """
    out = []
    lo, hi = TS_USUAL
    if not lo <= m.ts <= hi:
        out.append(f"{m.source}: [sampling] ts = {m.ts:g} s is unusual (usually {lo:g} to "
                   f"{hi:g} s)")
    out += _unusual_limits(m.source, m.limits)
    wheel = m.limits.w_max * m.geometry.wheelbase / 2
    if wheel > m.limits.wheel_speed_max:
        out.append(f"{m.source}: [limits] w_max = {m.limits.w_max:g} rad/s is never reached: a "
                   f"turn on the spot at that rate needs a rim speed of {wheel:.3g} m/s, above "
                   f"wheel_speed_max = {m.limits.wheel_speed_max:g} m/s")
    return tuple(out)


def _check_keys(r: _Reader, doc: dict) -> None:
    """Refuse an unknown section or an unknown key of a section."""
    for name in doc:
        if name not in _SECTION_KEYS and name not in _FREE_SECTIONS and name not in _PHYSICAL:
            raise r.fail(f"[{name}]", "unknown section (expected one of "
                         f"{', '.join((*_SECTION_KEYS, *_FREE_SECTIONS, *_PHYSICAL))})")
    for sec, keys in _SECTION_KEYS.items():
        if sec in doc:
            extra = set(r.table(doc, sec)) - keys
            if extra:
                raise r.fail(f"[{sec}] {sorted(extra)[0]}",
                             f"unknown key (expected one of {', '.join(sorted(keys))})")


def _backends(r: _Reader, doc: dict) -> dict[str, dict[str, object]]:
    """``[backend.NAME]`` tables of plain values (strings, numbers, booleans), as written."""
    if "backend" not in doc:
        return {}
    out: dict[str, dict[str, object]] = {}
    for name, t in r.table(doc, "backend").items():
        if name not in BACKEND_NAMES:
            raise r.fail(f"[backend.{name}]", "unknown backend (expected one of "
                         f"{', '.join(BACKEND_NAMES)})")
        if not isinstance(t, dict):
            raise r.fail(f"[backend.{name}]", "must be a table")
        for k, v in t.items():
            if not isinstance(v, (str, int, float, bool)):
                raise r.fail(f"[backend.{name}] {k}",
                             f"must be a string, number or boolean, got {v!r}")
        out[name] = dict(t)
    return out


def bag_joints(doc: Mapping, *, source: str = "<model>") -> BagJoints:
    """The ``[bag]`` section of a parsed model file (:class:`BagJoints`; its defaults when the
    section is absent).

    Raises
    ------
    ModelError
        naming the file and the key: an unknown key, a name that is not a non-empty string,
        the same joint twice, units other than :data:`BAG_UNITS`.
    """
    r = _Reader(source)
    if "bag" not in doc:
        return BagJoints()
    t = r.table(dict(doc), "bag")
    keys = ("left_joint", "right_joint", "units")
    for k in t:
        if k not in keys:
            raise r.fail(f"[bag] {k}", f"unknown key (expected one of {', '.join(keys)})")
    out = BagJoints()
    for k in ("left_joint", "right_joint"):
        v = t.get(k, getattr(out, k))
        if not isinstance(v, str) or not v.strip():
            raise r.fail(f"[bag] {k}", f"must be a joint name (a non-empty string), got {v!r}")
    units = t.get("units", out.units)
    if units not in BAG_UNITS:
        raise r.fail("[bag] units", f"must be one of {', '.join(map(repr, BAG_UNITS))}, got "
                     f"{units!r}")
    out = BagJoints(t.get("left_joint", out.left_joint), t.get("right_joint", out.right_joint),
                    units)
    if out.left_joint == out.right_joint:
        raise r.fail("[bag] right_joint", f"{out.right_joint!r} is also the left_joint (the "
                     "wheels are two joints)")
    return out


def _uncertainty(r: _Reader, doc: dict, unc: Uncertainty) -> Uncertainty:
    """``[plant.lower]``/``[plant.upper]`` and ``[uncertainty]`` over the defaults ``unc``."""
    t = doc.get("plant")
    if isinstance(t, dict) and ("lower" in t or "upper" in t):
        if not ("lower" in t and "upper" in t):
            raise r.fail("[plant.lower]/[plant.upper]", "give both bounds or neither")
        unc = Uncertainty(unc.gain, unc.time_constant, r.plant(t["lower"], "[plant.lower]"),
                          r.plant(t["upper"], "[plant.upper]"))
    if "uncertainty" in doc:
        t = r.table(doc, "uncertainty")
        unc = Uncertainty(r.number(t, "uncertainty", "gain", lo=0.0, hi=UNCERTAINTY_MAX,
                                   lo_open=False),
                          r.number(t, "uncertainty", "time_constant", lo=0.0,
                                   hi=UNCERTAINTY_MAX, lo_open=False), unc.lower, unc.upper)
    return unc


def _tracker(r: _Reader, doc: dict) -> TrackerGains:
    kx, ky, ktheta = (r.number(r.table(doc, "tracker"), "tracker", k, lo=0.0, hi=1e3)
                      for k in ("kx", "ky", "ktheta"))
    return TrackerGains(kx, ky, ktheta)


def _geometry(r: _Reader, t: dict, *, geometry_only: bool = False) -> Geometry:
    """``[geometry]`` within :data:`PHYSICAL_BOUNDS` (:data:`GEOMETRY_ONLY_BOUNDS` for a file
    without ``[plant]`` read for its geometry alone)."""
    bits = t.get("counter_bits", 32)
    if bits not in (16, 32) or isinstance(bits, bool):
        raise r.fail("[geometry] counter_bits", f"must be 16 or 32, got {bits!r}")
    tpr = t.get("ticks_per_rev", 4096)
    if isinstance(tpr, bool) or not isinstance(tpr, int) or not 1 <= tpr <= 10**7:
        raise r.fail("[geometry] ticks_per_rev", f"must be a whole number >= 1, got {tpr!r}")
    table = GEOMETRY_ONLY_BOUNDS if geometry_only else PHYSICAL_BOUNDS

    def dim(name: str) -> float:
        b = table[f"geometry.{name}"]
        return r.number(t, "geometry", name, lo=b.lo, hi=b.hi, lo_open=b.lo_open, unit=b.unit,
                        why=b.why)
    return Geometry(dim("d_right"), dim("d_left"), dim("wheelbase"), tpr, bits)


def _footprint(r: _Reader, t: dict) -> Footprint:
    """``[footprint]``: each key optional (the paper's value), the axle within the length."""
    base = Footprint()
    vals = {k: (r.number(t, "footprint", k, lo=0.0, hi=hi, unit="m",
                         lo_open=k != "axle_from_rear") if k in t else getattr(base, k))
            for k, hi in FOOTPRINT_RANGES.items()}
    if vals["axle_from_rear"] > vals["length"]:
        raise r.fail("[footprint] axle_from_rear", f"{vals['axle_from_rear']:g} m is beyond the "
                     f"length {vals['length']:g} m (the axle lies within the footprint)")
    return Footprint(**vals)


def _limits(r: _Reader, t: dict, base: Limits | None) -> tuple[Limits, tuple[str, ...]]:
    """``[limits]`` over ``base`` (a missing key takes its value); the keys that did."""
    vals: dict = {}
    for k, rng in LIMIT_RANGES.items():
        if k in t or base is None:
            b = PHYSICAL_BOUNDS[f"limits.{k}"]
            vals[k] = r.number(t, "limits", k, lo=b.lo, hi=b.hi, lo_open=b.lo_open, unit=b.unit,
                               why=b.why)
    if "u_max" in t or base is None:
        vals["u_max"] = _u_max(r, t.get("u_max"))
    defaulted = tuple(f"limits.{k}" for k in (*LIMIT_RANGES, "u_max") if k not in vals)
    if base is not None:
        vals = {k: vals.get(k, getattr(base, k)) for k in (*LIMIT_RANGES, "u_max")}
    return Limits(**vals), defaulted


#: the largest input range [input units] (as the design artefact's schema)
U_MAX_HI = 1e6


def _u_max(r: _Reader, u: object) -> tuple[float, float]:
    if (not isinstance(u, list) or len(u) != 2 or
            not all(isinstance(x, (int, float)) and not isinstance(x, bool)
                    and math.isfinite(x) and 0 < x <= U_MAX_HI for x in u)):
        raise r.fail("[limits] u_max", f"must be a list of two numbers in (0, {U_MAX_HI:g}] "
                                       f"[input units], got {u!r}")
    return (float(u[0]), float(u[1]))


_PAPER: ChairModel | None = None


def _paper() -> ChairModel:
    global _PAPER
    if _PAPER is None:
        _PAPER = parse_model(PAPER_MODEL_PATH.read_text(), source="paper.toml", _bootstrap=True)
    return _PAPER


def nominal_plant(model: ChairModel) -> Plant:
    """The nominal chair G0 of ``model`` (``model.plant`` is None only for a geometry-only file
    read without defaults), for the steps that need its transfer functions.

    Raises
    ------
    ModelError
        naming the file, when it has no ``[plant]`` section.
    """
    if model.plant is None:
        raise ModelError(f"{model.source}: [plant]: missing section (g11, g12, g21, g22 are "
                         "needed here)")
    return model.plant


def load_model(path: str | Path | None = None, *, require_plant: bool = True) -> ChairModel:
    """Load and validate a chair model file; ``None`` gives the paper's chair.

    Missing sections other than ``[plant]``, and missing keys of ``[limits]``, take the
    paper's defaults (listed in ``defaults_used``). With ``require_plant=False``
    (calibration) a file with only ``[geometry]`` is valid. Unusual values are listed in
    ``warnings`` and issued as :class:`chairpilot.runtime.errors.ModelWarning`.

    Raises
    ------
    ModelError
        naming the file and key, for unreadable, malformed, impossible or implausible models
        (with the range accepted).
    """
    if path is None:
        return _paper()
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ModelError(f"{p}: model file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ModelError(f"{p}: cannot read model file ({exc.__class__.__name__})") from None
    return parse_model(text, source=str(p), require_plant=require_plant, _defaults=_paper())
