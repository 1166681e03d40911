"""The world file (TOML): the floor, ramps, thresholds, static obstacles and friction patches.

One validating loader for everything that needs to know the world around the chair: the physics
world builds its floor, wedges and boxes from it, the simulated lidar casts rays against its
obstacles, and the collision monitor's tests draw their rooms with it. All lengths in metres,
angles in degrees, in the world frame of the path (x forward from the start, y to the left).

Sections (every one optional; an empty file is a flat floor with nothing on it)::

    [floor]
    friction = 0.8                  # tyre-floor Coulomb coefficient

    [[ramp]]                        # a wedge rising from (x0, y0) to (x1, y1)
    x0 = 2.0
    y0 = 0.0
    x1 = 4.0
    y1 = 0.0
    width = 1.2
    slope_deg = 6.0                 # up to 10 (ISO 7176-2 tests 3, 6 and 10 degrees)

    [[threshold]]                   # a bump of `height` along the segment (x0, y0)-(x1, y1)
    x0 = 5.0
    y0 = -0.6
    x1 = 5.0
    y1 = 0.6
    height = 0.015                  # up to 2 cm

    [[obstacle]]                    # a static box over a convex or concave polygon
    polygon = [[6.0, 1.0], [7.0, 1.0], [7.0, 2.0], [6.0, 2.0]]
    height = 1.0

    [[friction]]                    # a patch where the floor's friction differs
    polygon = [[0.0, -1.0], [1.0, -1.0], [1.0, 1.0], [0.0, 1.0]]
    friction = 0.3

Bad input is one line naming the file, the entry and the key (:class:`chairpilot.runtime.errors.ModelError`).

Example
-------
>>> w = parse_world('[[obstacle]]\\npolygon = [[0, 0], [1, 0], [1, 1]]')
>>> w.segments().shape
(3, 2, 2)
>>> w.friction_at(0.5, 0.5)
0.8
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from .errors import ModelError

__all__ = ["Floor", "Ramp", "Threshold", "Obstacle", "FrictionPatch", "World",
           "SLOPE_MAX_DEG", "THRESHOLD_MAX_M", "FRICTION_RANGE", "parse_world", "load_world"]

SLOPE_MAX_DEG = 10.0  # the steepest test slope of ISO 7176-2
THRESHOLD_MAX_M = 0.02  # a door threshold a powered chair is expected to climb
FRICTION_RANGE = (0.05, 2.0)  # from wet ice to rubber on grippy concrete
COORD_MAX_M = 1e4  # a world larger than 10 km is a typo
OBSTACLE_HEIGHT_DEFAULT = 1.0
DEFAULT_FRICTION = 0.8

Point = tuple[float, float]


@dataclass(frozen=True)
class Floor:
    """The floor everywhere no patch says otherwise."""

    friction: float = DEFAULT_FRICTION


@dataclass(frozen=True)
class Ramp:
    """A wedge of ``width`` rising at ``slope_deg`` from (x0, y0) to (x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float
    width: float
    slope_deg: float

    @property
    def length(self) -> float:
        return math.hypot(self.x1 - self.x0, self.y1 - self.y0)

    @property
    def rise(self) -> float:
        """The height at the top end [m]."""
        return self.length * math.tan(math.radians(self.slope_deg))


@dataclass(frozen=True)
class Threshold:
    """A bump of ``height`` along the segment (x0, y0)-(x1, y1)."""

    x0: float
    y0: float
    x1: float
    y1: float
    height: float


@dataclass(frozen=True)
class Obstacle:
    """A static box of ``height`` over ``polygon`` (counter-clockwise or not)."""

    polygon: tuple[Point, ...]
    height: float = OBSTACLE_HEIGHT_DEFAULT


@dataclass(frozen=True)
class FrictionPatch:
    """A region of the floor with its own tyre-floor friction."""

    polygon: tuple[Point, ...]
    friction: float


@dataclass(frozen=True)
class World:
    """Everything around the chair; ``source`` names the file it came from."""

    floor: Floor = Floor()
    ramps: tuple[Ramp, ...] = ()
    thresholds: tuple[Threshold, ...] = ()
    obstacles: tuple[Obstacle, ...] = ()
    friction_patches: tuple[FrictionPatch, ...] = ()
    source: str = "<world>"

    def segments(self) -> np.ndarray:
        """Every obstacle edge as an (M, 2, 2) array of segment end points (the 2D map)."""
        edges = [(p[i], p[(i + 1) % len(p)]) for o in self.obstacles
                 for p in (o.polygon,) for i in range(len(p))]
        return np.asarray(edges, dtype=float).reshape(-1, 2, 2)

    def friction_at(self, x: float, y: float) -> float:
        """The floor's friction at (x, y): the last patch that contains the point, else the floor's."""
        for patch in reversed(self.friction_patches):
            if point_in_polygon(x, y, patch.polygon):
                return patch.friction
        return self.floor.friction


def point_in_polygon(x: float, y: float, polygon: tuple[Point, ...]) -> bool:
    """Even-odd rule; points on an edge count as inside.

    >>> point_in_polygon(0.5, 0.5, ((0, 0), (1, 0), (1, 1), (0, 1)))
    True
    >>> point_in_polygon(1.5, 0.5, ((0, 0), (1, 0), (1, 1), (0, 1)))
    False
    """
    inside = False
    n = len(polygon)
    for i in range(n):
        (xa, ya), (xb, yb) = polygon[i], polygon[(i + 1) % n]
        cross = (xb - xa) * (y - ya) - (yb - ya) * (x - xa)
        if (cross == 0.0 and min(xa, xb) <= x <= max(xa, xb)
                and min(ya, yb) <= y <= max(ya, yb)):
            return True
        if (ya > y) != (yb > y) and x < xa + (y - ya) * (xb - xa) / (yb - ya):
            inside = not inside
    return inside


class _Reader:
    """Reads one table of the file, naming the file, the entry and the key in every error."""

    def __init__(self, source: str, where: str, table: Any) -> None:
        self.source, self.where = source, where
        if not isinstance(table, dict):
            self.fail("", "must be a table")
        self.table: dict[str, Any] = table

    def fail(self, key: str, why: str) -> NoReturn:
        name = f"{self.where}.{key}" if key else self.where
        raise ModelError(f"{self.source}: {name} {why}")

    def only(self, *keys: str) -> None:
        for k in self.table:
            if k not in keys:
                self.fail(k, f"is not a known key (expected one of: {', '.join(keys)})")

    def number(self, key: str, lo: float, hi: float, *, default: float | None = None,
               open_lo: bool = False) -> float:
        if key not in self.table:
            if default is None:
                self.fail(key, "is missing")
            return float(default)
        x = self.table[key]
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            self.fail(key, f"must be a number, not {type(x).__name__}")
        value = float(x)
        if not math.isfinite(value) or value < lo or value > hi or (open_lo and value <= lo):
            bracket = "(" if open_lo else "["
            self.fail(key, f"= {_short(x)} is outside {bracket}{lo:g}, {hi:g}]")
        return value

    def polygon(self, key: str) -> tuple[Point, ...]:
        raw = self.table.get(key)
        if raw is None:
            self.fail(key, "is missing")
        if not isinstance(raw, list) or len(raw) < 3:
            self.fail(key, "must be a list of at least three [x, y] points")
        points = []
        for i, p in enumerate(raw):
            if (not isinstance(p, list) or len(p) != 2
                    or any(isinstance(c, bool) or not isinstance(c, (int, float)) for c in p)):
                self.fail(key, f"point {i + 1} must be [x, y] with two numbers")
            x, y = float(p[0]), float(p[1])
            if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > COORD_MAX_M:
                self.fail(key, f"point {i + 1} is not a finite coordinate within {COORD_MAX_M:g} m")
            points.append((x, y))
        if abs(_area(points)) < 1e-9:
            self.fail(key, "encloses no area")
        return tuple(points)


def _short(x: object) -> str:
    text = repr(x)
    return text if len(text) <= 24 else text[:21] + "..."


def _area(points: list[Point]) -> float:
    n = len(points)
    return 0.5 * sum(points[i][0] * points[(i + 1) % n][1] - points[(i + 1) % n][0] * points[i][1]
                     for i in range(n))


def _coord(r: _Reader, key: str) -> float:
    return r.number(key, -COORD_MAX_M, COORD_MAX_M)


def _segment(r: _Reader) -> tuple[float, float, float, float]:
    x0, y0, x1, y1 = (_coord(r, k) for k in ("x0", "y0", "x1", "y1"))
    if math.hypot(x1 - x0, y1 - y0) < 1e-3:
        r.fail("x1", "and y1 must be at least 1 mm from (x0, y0)")
    return x0, y0, x1, y1


def _ramp(r: _Reader) -> Ramp:
    r.only("x0", "y0", "x1", "y1", "width", "slope_deg")
    x0, y0, x1, y1 = _segment(r)
    return Ramp(x0, y0, x1, y1, width=r.number("width", 0.0, 100.0, open_lo=True),
                slope_deg=r.number("slope_deg", 0.0, SLOPE_MAX_DEG, open_lo=True))


def _threshold(r: _Reader) -> Threshold:
    r.only("x0", "y0", "x1", "y1", "height")
    x0, y0, x1, y1 = _segment(r)
    return Threshold(x0, y0, x1, y1, height=r.number("height", 0.0, THRESHOLD_MAX_M, open_lo=True))


def _obstacle(r: _Reader) -> Obstacle:
    r.only("polygon", "height")
    return Obstacle(r.polygon("polygon"),
                    height=r.number("height", 0.0, 100.0, default=OBSTACLE_HEIGHT_DEFAULT,
                                    open_lo=True))


def _patch(r: _Reader) -> FrictionPatch:
    r.only("polygon", "friction")
    return FrictionPatch(r.polygon("polygon"), friction=r.number("friction", *FRICTION_RANGE))


_ARRAYS = {"ramp": _ramp, "threshold": _threshold, "obstacle": _obstacle, "friction": _patch}


def _entries(source: str, doc: dict, name: str) -> tuple:
    raw = doc.get(name, [])
    if not isinstance(raw, list):
        raise ModelError(f"{source}: [[{name}]] must be an array of tables ([[{name}]] entries)")
    return tuple(_ARRAYS[name](_Reader(source, f"{name}[{i + 1}]", t)) for i, t in enumerate(raw))


def parse_world(text: str, *, source: str = "<world>") -> World:
    """Validate a world file's text into a :class:`World`."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ModelError(f"{source}: not valid TOML ({e})") from None
    except ValueError as e:  # e.g. an integer too long to convert
        raise ModelError(f"{source}: not a readable TOML file ({e})") from None
    for k in doc:
        if k != "floor" and k not in _ARRAYS:
            raise ModelError(f"{source}: [{k}] is not a known section "
                             f"(expected floor, ramp, threshold, obstacle, friction)")
    floor = _Reader(source, "floor", doc.get("floor", {}))
    floor.only("friction")
    return World(floor=Floor(floor.number("friction", *FRICTION_RANGE, default=DEFAULT_FRICTION)),
                 ramps=_entries(source, doc, "ramp"),
                 thresholds=_entries(source, doc, "threshold"),
                 obstacles=_entries(source, doc, "obstacle"),
                 friction_patches=_entries(source, doc, "friction"),
                 source=source)


def load_world(path: str | Path) -> World:
    """Read and validate a world file; a missing, unreadable or non-regular file is one line."""
    p = Path(path)
    if not p.is_file():
        raise ModelError(f"{path}: no such world file (or not a regular file)")
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ModelError(f"{path}: cannot read the world file ({e})") from None
    return parse_world(text, source=str(path))
