"""Odometry calibration: the nominal geometry and its encoder, the fits, the square.

* :func:`nominal_for_logs` and :func:`check_design_encoder`: where the nominal geometry of a
  calibration from driving comes from, and the one check that a design's encoder is the
  nominal's (the calibrated diameters are in the nominal's ticks);
* :func:`fit_square` and :func:`fit_logs`: the fitters and the calibration documents (with
  :func:`chairpilot.workflow.provenance.provenance`);
* :func:`write_into_design`: the calibrated geometry written into a design artefact;
* :func:`drive_square`: the bidirectional square on the simulated or the physics chair.

The design stage is imported inside the functions (the square needs only the simulation).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chairpilot.runtime.artefact import CalibrationLink, DriveDesign, dump_artefact
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.model import ChairModel, Geometry, load_model

from .provenance import file_sha256, now_utc, provenance

__all__ = ["encoder_text", "logs_report", "check_design_encoder", "nominal_for_logs", "SquareFit", "fit_square", "LogsFit",
           "fit_logs", "write_into_design", "SquarePlan", "plan_square", "drive_square",
           "positive"]


def positive(name: str, v: Any, source: str = "option") -> float:
    """``v`` as a positive finite float, else one line naming ``--name``."""
    if v is None or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
        raise ChairpilotError(f"{source} --{name}: {v!r} must be a positive finite number")
    return float(v)


# --------------------------------------------------------------------------- the nominal

def encoder_text(g: Geometry) -> str:
    """The encoder of ``g`` in words (``"4096 counts per revolution, 16-bit counters"``)."""
    from chairpilot.design.calibration.driving import _encoder_text

    return _encoder_text(g)


def logs_report(fitter: Any) -> str:
    """The text report of a fitted calibration from driving (fit, held-out errors)."""
    from chairpilot.design.calibration.driving import format_report

    return str(format_report(fitter))


def check_design_encoder(design: DriveDesign, nominal: Geometry, nominal_source: str) -> None:
    """The design's encoder (ticks per revolution, counter bits) is the nominal's, else one
    line: the calibrated diameters would not fit the design's encoder."""
    enc = (design.geometry.ticks_per_rev, design.geometry.counter_bits)
    if enc != (nominal.ticks_per_rev, nominal.counter_bits):
        raise ChairpilotError(
            f"{design.source}: geometry.ticks_per_rev = {enc[0]}, counter_bits = {enc[1]}, "
            f"but {nominal_source} gives {encoder_text(nominal)}: the calibrated diameters "
            "would not fit this design's encoder")


def nominal_for_logs(model_path: str | Path | None, design: DriveDesign | None
                     ) -> tuple[Geometry, str]:
    """The nominal geometry and encoder of a calibration from driving, and where it comes
    from: the model file's, else the design's nominal geometry, else the paper's chair.

    With both, their encoders must agree (:func:`check_design_encoder`).
    """
    from chairpilot.design.calibration.driving import load_log_model
    from chairpilot.design.calibration.square import design_nominal_geometry

    if model_path is None:
        if design is not None:
            return design_nominal_geometry(design), str(design.source)
        return load_log_model(None), "paper.toml"
    nominal = load_log_model(model_path)
    if design is not None:
        check_design_encoder(design, nominal, str(model_path))
    return nominal, str(model_path)


# --------------------------------------------------------------------------- the fits

@dataclass(frozen=True)
class SquareFit:
    """A calibration from bidirectional-square runs (:func:`fit_square`).

    Attributes
    ----------
    fitter : SquareCalibration
        the fitted calibration (``geometry_``, ``std_``, ``closed_form_``, ...).
    document : dict
        the calibration artefact's document (unsealed), provenance included.
    side : float
        the square side [m].
    n_runs : int
    nominal_source : str
        where the nominal geometry came from.
    """

    fitter: Any
    document: dict
    side: float
    n_runs: int
    nominal_source: str


def _runs(runs: Any) -> tuple[Any, Sequence[Any], str]:
    from chairpilot.design.calibration.square import RunsFile, read_runs_file

    if isinstance(runs, (str, Path)):
        rf = read_runs_file(runs)
        return rf, rf.runs, str(runs)
    if isinstance(runs, RunsFile):
        return runs, runs.runs, "<runs>"
    return None, tuple(runs), "<runs>"


def fit_square(runs: Any, *, model: ChairModel | None = None, design: DriveDesign | None = None,
               nominal: Geometry | None = None, side: float | None = None,
               straight: float | None = None) -> SquareFit:
    """Fit the odometry geometry to bidirectional-square runs (a runs file, its parsed form or
    runs). The nominal geometry: ``nominal``, else the design's, else the model's, else the
    paper's chair (design and model both: they must agree)."""
    from chairpilot.design.calibration.square import (SquareCalibration, check_runs_nominal,
                                                      nominal_geometry, runs_side)

    given = nominal is not None
    if nominal is not None:
        if design is not None or model is not None:
            raise ChairpilotError("calibrate_runs: give the nominal geometry once (nominal, "
                                  "or design / model)")
        nominal_source = "nominal"
    else:
        nominal, nominal_source = nominal_geometry(model, design)
    rf, items, source = _runs(runs)
    if rf is not None:
        side = runs_side(rf, side)
        check_runs_nominal(rf, nominal, nominal_source=nominal_source)
    side = 8.0 if side is None else float(side)
    cal = SquareCalibration(side=side, nominal=nominal, straight=straight,
                            source=source).fit(items)
    extra: dict[str, Any] = {"runs_file": source}
    if isinstance(runs, (str, Path)):
        extra["runs_sha256"] = file_sha256(runs)
    extra["nominal_geometry_from"] = nominal_source
    of: ChairModel | DriveDesign | None = model if model is not None else design
    if of is None and not given:
        of = load_model()  # the paper's chair gave the nominal geometry
    doc = cal.to_artefact(provenance=provenance(of, **extra))
    return SquareFit(cal, doc, side, len(items), nominal_source)


@dataclass(frozen=True)
class LogsFit:
    """A calibration from driving logs with ground truth (:func:`fit_logs`).

    Attributes
    ----------
    fitter : DriveCalibration
    document : dict
        the calibration artefact's document (unsealed), provenance included.
    nominal : Geometry
        the nominal geometry and encoder.
    nominal_source : str
    n_logs : int
    """

    fitter: Any
    document: dict
    nominal: Geometry
    nominal_source: str
    n_logs: int


def fit_logs(logs: Sequence[Any], *, model: str | Path | None = None,
             design: DriveDesign | None = None, nominal: Geometry | None = None,
             segment: float = 10.0, topics: Sequence[str] | None = None,
             held_out: bool = True) -> LogsFit:
    """Fit the odometry geometry to driving logs (CSV logs, ROS 2 bags or DriveLogs).

    The nominal geometry and encoder: ``nominal`` (a design's encoder must be its), else
    :func:`nominal_for_logs` of ``model`` and ``design``.
    """
    from chairpilot.design.bags import log_sha256, read_drive_logs
    from chairpilot.design.calibration.driving import DriveCalibration

    if nominal is not None:
        if model is not None:
            raise ChairpilotError("calibrate_logs: give the nominal geometry once (nominal, "
                                  "or model)")
        if design is not None:
            check_design_encoder(design, nominal, "the nominal geometry")
        nominal_source = "nominal"
    else:
        nominal, nominal_source = nominal_for_logs(model, design)
    paths = [p for p in logs if isinstance(p, (str, Path))]
    read = iter(read_drive_logs(paths, topics=topics, model=model, geometry=nominal)
                if paths else [])
    items = [next(read) if isinstance(p, (str, Path)) else p for p in logs]
    names = ", ".join(str(p) for p in paths[:3]) + (" ..." if len(paths) > 3 else "")
    cal = DriveCalibration(nominal=nominal, segment=float(segment),
                           source=names or "logs").fit(items)
    if held_out:
        cal.cross_validate()
    # the model the nominal geometry belongs to: the model file's, else the design's
    of = model if model is not None else design if nominal_source == str(
        getattr(design, "source", None)) else None
    prov = provenance(of, logs=[str(p) for p in paths],
                      logs_sha256=[log_sha256(p) for p in paths],
                      nominal_geometry_from=nominal_source)
    return LogsFit(cal, cal.to_artefact(provenance=prov), nominal, nominal_source, len(items))


def write_into_design(path: str | Path, design: DriveDesign, geometry: Geometry,
                      calibration_file: str | Path, calibration_sha256: str) -> DriveDesign:
    """Write the calibrated ``geometry`` into the design artefact at ``path`` (atomically; the
    design's nominal geometry is kept in ``nominal_geometry``, the calibration linked)."""
    from chairpilot.design.calibration.square import calibrated_design

    link = CalibrationLink(file=str(calibration_file), sha256=calibration_sha256,
                           time=now_utc())
    return dump_artefact(path, calibrated_design(design, geometry, link))


# --------------------------------------------------------------------------- the square

@dataclass(frozen=True)
class SquarePlan:
    """A bidirectional square to drive (:func:`plan_square`), checked.

    Attributes
    ----------
    nominal_model : ChairModel
        the model whose geometry the odometry uses, its ts and v_max.
    true_geometry : Geometry
        the chair's true geometry [m].
    true_model : ChairModel or None
        the physics chair's model (``backend == "physics"``), else None.
    side, speed : float
        [m], [m/s].
    runs : int
        runs per direction.
    noise : float
        non-systematic error level (the simulated chair).
    seed : int
    warnings : tuple of str
        what the plan's check found unusual (one line each).
    """

    nominal_model: ChairModel
    true_geometry: Geometry
    true_model: ChairModel | None
    side: float
    speed: float
    runs: int
    noise: float
    seed: int
    warnings: tuple[str, ...]

    @property
    def nominal(self) -> Geometry:
        """The geometry the odometry uses [m]."""
        return self.nominal_model.geometry

    @property
    def physics(self) -> bool:
        """The square is driven by the physics chair."""
        return self.true_model is not None


def plan_square(*, model: str | None, plant: str | None, backend: str = "sim",
                side: float = 8.0, speed: float = 0.3, runs: int = 5, noise: float = 0.0,
                seed: int = 0) -> SquarePlan:
    """Check a bidirectional square of ``chairpilot bsp`` (one line naming the option)."""
    from chairpilot.simulation.bsp import check_plan, simulated_true_geometry

    nominal_model = load_model(model, require_plant=False)
    nominal = nominal_model.geometry
    true_model = None
    if backend == "physics":
        if noise:
            raise ChairpilotError("option --noise: the physics chair has its own slip and "
                                  "floor; --noise is for --backend sim")
        from chairpilot.simulation.physics.bsp import physical_true_geometry

        true_model = load_model(plant) if plant else nominal_model
        if true_model.plant is None:
            raise ChairpilotError(f"{true_model.source}: [plant] is needed for the physics "
                                  "chair (its DC gain maps the inputs to the wheels)")
        true = physical_true_geometry(true_model)
    else:
        true = (load_model(plant, require_plant=False).geometry if plant
                else simulated_true_geometry(nominal))
    side = positive("side", side)
    speed = positive("speed", speed)
    if isinstance(runs, bool) or runs < 1 or runs > 1000:
        raise ChairpilotError(f"option --runs: {runs!r} must be in [1, 1000]")
    if not (math.isfinite(noise) and noise >= 0):
        raise ChairpilotError(f"option --noise: {noise!r} must be >= 0")
    lines = check_plan(side=side, speed=speed, runs=runs, ts=nominal_model.ts, nominal=nominal,
                       v_max=nominal_model.limits.v_max, source=nominal_model.source)
    return SquarePlan(nominal_model, true, true_model, side, speed, int(runs), float(noise),
                      int(seed), tuple(line.removeprefix("bsp: ") for line in lines))


def drive_square(plan: SquarePlan, out: str | Path, *,
                 progress: Callable[[int, int], None] | None = None) -> Any:
    """Drive the planned square and write the runs file ``out`` (its side and nominal
    geometry recorded); returns the result (``runs``: each run's end and odometry end)."""
    from chairpilot.simulation.bsp import bidirectional_square, write_runs_csv

    ts = plan.nominal_model.ts
    if plan.true_model is not None:
        from chairpilot.simulation.physics.bsp import bidirectional_square_physics

        res = bidirectional_square_physics(plan.true_model, plan.nominal, side=plan.side,
                                           speed=plan.speed, runs=plan.runs, ts=ts,
                                           seed=plan.seed, progress=progress)
    else:
        res = bidirectional_square(plan.true_geometry, plan.nominal, side=plan.side,
                                   speed=plan.speed, runs=plan.runs, noise=plan.noise,
                                   seed=plan.seed, ts=ts, record=False, progress=progress)
    write_runs_csv(out, res.runs, side=plan.side, nominal=plan.nominal)
    return res
