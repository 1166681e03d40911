"""Files that belong together, checked together (SAFETY D6): nothing from another chair gets in.

Each file is validated on its own by its loader (:mod:`chairpilot.runtime.model`, :mod:`chairpilot.runtime.artefact`);
these functions check that two valid files describe the same chair, and refuse one that was made
for another chair with one line naming both files and what differs
(:class:`chairpilot.runtime.errors.MismatchError`):

* :func:`check_same_geometry`: a nominal geometry against another file's (a calibration's
  model against the design it is written into: ``calibrate --design``);
* :func:`check_same_encoder`: the wheel encoders (ticks per revolution, counter bits);
* :func:`calibration_for_design`: a calibration artefact applied to a design (``simulate`` and
  ``run --calibration``): the nominal geometry and encoder the calibration was fitted with
  must be the design's, and the calibrated geometry must be a chair's
  (:data:`chairpilot.runtime.model.PHYSICAL_BOUNDS`);
* :func:`check_plant_for_design`: a TRUE model file (``--plant``) simulated under a design: the
  same encoder and, when it states one, the same sampling period.

Example
-------
>>> from chairpilot.runtime.model import Geometry
>>> check_same_encoder(Geometry(0.35, 0.35, 0.55, 4096, 32), "a.toml",
...                    Geometry(0.35, 0.35, 0.55, 2048, 32), "d.json")
Traceback (most recent call last):
    ...
chairpilot.runtime.errors.MismatchError: a.toml: encoder 4096 ticks per revolution, 32-bit counters differs from d.json (2048 ticks per revolution, 32-bit counters): the files belong to different chairs
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from .errors import MismatchError
from .model import PHYSICAL_BOUNDS, Geometry

__all__ = ["MATCH_RTOL", "design_nominal_geometry", "dims_text", "encoder_text",
           "same_dims", "check_same_geometry", "check_same_encoder", "calibration_for_design",
           "check_plant_for_design"]

#: relative tolerance of "the same" geometry or period (the toolbox writes them exactly)
MATCH_RTOL = 1e-6


def _dims(g: Geometry) -> tuple[float, float, float]:
    return (float(g.d_right), float(g.d_left), float(g.wheelbase))


def dims_text(g: Geometry | Sequence[float]) -> str:
    """``d_right 0.35, d_left 0.35, wheelbase 0.55 m``."""
    d = _dims(g) if isinstance(g, Geometry) else tuple(g)
    return f"d_right {d[0]:g}, d_left {d[1]:g}, wheelbase {d[2]:g} m"


def encoder_text(g: Geometry) -> str:
    """``4096 ticks per revolution, 32-bit counters``."""
    return f"{g.ticks_per_rev:g} ticks per revolution, {g.counter_bits}-bit counters"


def same_dims(a: Geometry | Sequence[float], b: Geometry | Sequence[float]) -> bool:
    """The diameters and wheelbase agree within :data:`MATCH_RTOL`."""
    da = _dims(a) if isinstance(a, Geometry) else tuple(a)
    db = _dims(b) if isinstance(b, Geometry) else tuple(b)
    return all(math.isclose(x, y, rel_tol=MATCH_RTOL) for x, y in zip(da, db))


def design_nominal_geometry(design) -> Geometry:
    """The nominal geometry of a design artefact (:class:`chairpilot.runtime.artefact.DriveDesign`): its
    ``nominal_geometry`` once a calibration has been written in, else its ``geometry``."""
    return design.nominal_geometry if design.nominal_geometry is not None else design.geometry


def check_same_geometry(geometry: Geometry, source: str, nominal: Geometry,
                        nominal_source: str, *, what: str = "[geometry]",
                        hint: str = "") -> None:
    """Refuse ``geometry`` (of ``source``) unless its dimensions are ``nominal``'s.

    Raises
    ------
    MismatchError
        one line naming both files and both geometries.
    """
    if same_dims(geometry, nominal):
        return
    raise MismatchError(f"{source}: {what} {dims_text(geometry)} differs from the nominal "
                        f"geometry of {nominal_source} ({dims_text(nominal)})"
                        + (f"; {hint}" if hint else ""))


def check_same_encoder(geometry: Geometry, source: str, other: Geometry, other_source: str,
                       *, hint: str = "the files belong to different chairs") -> None:
    """Refuse ``geometry``'s encoder (of ``source``) unless it is ``other``'s."""
    same = (math.isclose(float(geometry.ticks_per_rev), float(other.ticks_per_rev),
                         rel_tol=MATCH_RTOL) and geometry.counter_bits == other.counter_bits)
    if same:
        return
    raise MismatchError(f"{source}: encoder {encoder_text(geometry)} differs from "
                        f"{other_source} ({encoder_text(other)}): {hint}")


def _recorded_nominal(calibration) -> Geometry | None:
    """The nominal geometry a calibration artefact was fitted with (its ``nominal`` key)."""
    nom = calibration.extras.get("nominal")
    if nom is None:
        return None
    try:
        return Geometry(float(nom["d_right"]), float(nom["d_left"]), float(nom["wheelbase"]),
                        nom.get("ticks_per_rev", 4096), int(nom.get("counter_bits", 32)))
    except (KeyError, TypeError, ValueError):
        raise MismatchError(f"{calibration.source}: nominal: must hold d_right, d_left, "
                            "wheelbase, ticks_per_rev, counter_bits (the geometry the "
                            "calibration was fitted with)") from None


def calibration_for_design(calibration, design) -> Geometry:
    """The odometry geometry of ``design`` calibrated by ``calibration`` (an artefact).

    The calibration must have been fitted with the design's nominal geometry and encoder (its
    recorded ``nominal``), and its result must be a chair's geometry.

    Raises
    ------
    MismatchError
        naming both files and what differs.
    """
    nominal = design_nominal_geometry(design)
    recorded = _recorded_nominal(calibration)
    if recorded is not None:
        check_same_geometry(recorded, calibration.source, nominal, design.source,
                            what="was fitted with the nominal geometry",
                            hint="it calibrates another chair (calibrate with the design's "
                                 "model, or with --design)")
        check_same_encoder(recorded, f"{calibration.source}: nominal", design.geometry,
                           design.source, hint="the calibrated diameters are in another "
                                               "chair's ticks")
    geometry = calibration.geometry(design.geometry)
    for name in ("d_right", "d_left", "wheelbase"):
        b = PHYSICAL_BOUNDS[f"geometry.{name}"]
        v = getattr(geometry, name)
        if not (b.lo < v if b.lo_open else b.lo <= v) or v > b.hi:
            raise MismatchError(f"{calibration.source}: {name}.value: {v:g} m is outside "
                                f"{b.text()} ({b.why}); it cannot calibrate the chair of "
                                f"{design.source}")
    return geometry


def check_plant_for_design(model, design) -> None:
    """A TRUE model file (``--plant``) simulated under ``design``: the same encoder (the
    simulated chair reports its own ticks; the design's odometry reads them), and the same
    sampling period when the file states one (the loop runs at the design's)."""
    given = "geometry" not in model.defaults_used
    check_same_encoder(model.geometry, f"{model.source}: [geometry]"
                       + ("" if given else " (the paper's default)"), design.geometry,
                       design.source, hint="the simulated chair would report another chair's "
                                           "ticks (give the design's encoder in [geometry])")
    if "sampling" in model.defaults_used:
        return
    if not math.isclose(model.ts, design.ts, rel_tol=1e-9):
        raise MismatchError(f"{model.source}: [sampling] ts = {model.ts:g} s differs from the "
                            f"design's ts = {design.ts:g} s ({design.source}); the simulated "
                            "chair runs at the design's period (use the model file the design "
                            "was made from, or leave [sampling] out of the plant file)")
