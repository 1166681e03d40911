"""The chairpilot toolbox from Python: the workflow of the command line as functions.

Every step of the workflow is one function that takes and returns typed, frozen records: the
artefact records of :mod:`chairpilot.runtime.artefact` (:class:`~chairpilot.runtime.artefact.DriveDesign`,
:class:`~chairpilot.runtime.artefact.CalibrationResult`) and the model of :mod:`chairpilot.runtime.model`
(:class:`~chairpilot.runtime.model.ChairModel`); nothing here prints, nothing writes unless a path is
given. The names follow python-control (plain functions that return new objects) and
scikit-learn (the fitters :class:`SquareCalibration`, :class:`DriveCalibration`,
:class:`ChairIdentifier` and :class:`NeuralTrainer` learn in ``fit(data) -> self``, expose
``geometry_`` / ``plant_`` / ... and predict with ``predict``).

=====================  ====================================================================
step                   functions
=====================  ====================================================================
model                  :func:`load_model`, :func:`parse_model`, :func:`model_from_control`,
                       :func:`model_text`
artefacts              :func:`load_design`, :func:`load_calibration`, :func:`load_artefact`,
                       :func:`check`, :func:`save`
design                 :func:`derive_design`, :func:`paper_design`, :func:`to_control`
calibration            :func:`calibrate_runs`, :func:`calibrate_logs`,
                       :func:`apply_calibration`, :func:`simulate_square`
identification         :func:`excite` (simulated chair), :func:`identify`,
                       :func:`read_experiment`
training               :func:`train`
simulation             :func:`simulate` (one run through the runtime loop),
                       :func:`simulate_batch` (N chairs at once), :func:`family_plants`
Monte Carlo            :func:`monte_carlo`
report                 :func:`report`
=====================  ====================================================================

The steps the command line shares with these functions live in :mod:`chairpilot.workflow`
(one module per task; the handlers of :mod:`chairpilot.commands` only parse, call and print);
the shared ones are re-exported here on first use: :func:`provenance` (the one provenance
builder), :func:`nominal_for_logs` and :func:`check_design_encoder` (the nominal geometry and its
encoder check), :func:`fit_square`, :func:`fit_logs` (the fitters with their documents) and
:func:`train_document`.

Every error a caller can cause is a :class:`chairpilot.runtime.errors.ChairpilotError` (a
``ValueError`` for bad files and values) whose one-line message names the file, key and value.
Importing this module is light (the standard library, numpy and the runtime): the design stage
and its libraries (casadi, cvxpy, scipy, python-control) load when a function needs them.

Examples
--------
The workflow of the README in Python (the design is the paper's chair's):

>>> from chairpilot import api
>>> design = api.paper_design()                   # derive + verify (cached per process)
>>> design.verification.passed, design.compensator.method
(True, 'tustin')
>>> runs = api.simulate_square(design, runs=2)    # the bidirectional square, simulated
>>> cal = api.calibrate_runs(runs, design=design)  # the true wheelbase is 0.528661 m
>>> round(cal.wheelbase.value, 5)                 # the fitted wheelbase [m]
0.52866
>>> run = api.simulate(api.with_reference_pi(design), "square", controller="pid")
>>> run.completed, run.max_cross_track_m < 0.05   # [m]
(True, True)
"""

from __future__ import annotations

import functools
import json
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from chairpilot.runtime.artefact import (CALIBRATION_KIND, DESIGN_KIND, CalibrationLink, CalibrationResult,
                              DriveDesign, canonical_json, dump_artefact, load_artefact,
                              load_calibration, load_design, seal, validate)
from chairpilot.runtime.errors import ChairpilotError, ChairpilotWarning
from chairpilot.runtime.model import (ChairModel, Geometry, Plant, load_model, nominal_plant,
                                      parse_model)

if TYPE_CHECKING:  # the design stage is imported when a function or a name needs it
    from chairpilot.design.calibration.square import RunsFile, SquareCalibration, read_runs_file  # noqa: F401
    from chairpilot.design.derivation.control_objects import model_from_control, model_text, to_control  # noqa: F401
    from chairpilot.design.calibration.driving import DriveCalibration, read_drive_log  # noqa: F401
    from chairpilot.design.identification.identifier import ChairIdentifier, read_experiment  # noqa: F401
    from chairpilot.design.control.training import NeuralTrainer  # noqa: F401
    from chairpilot.simulation.batch import BatchResult
    from chairpilot.simulation.harness import SimulationRun

__all__ = [
    # model and artefacts
    "load_model", "parse_model", "model_from_control", "model_text", "load_design",
    "load_calibration", "load_artefact", "check", "save",
    # design
    "derive_design", "paper_design", "to_control", "with_reference_pi",
    # calibration
    "calibrate_runs", "calibrate_logs", "apply_calibration", "simulate_square",
    "SquareCalibration", "DriveCalibration", "read_runs_file", "read_drive_log",
    # identification
    "excite", "identify", "ChairIdentifier", "read_experiment",
    # training
    "train", "NeuralTrainer",
    # simulation, Monte Carlo
    "simulate", "SimulationResult", "simulate_batch", "family_plants", "monte_carlo",
    "MonteCarloResult",
    # report
    "report",
]

#: names re-exported from the design stage, imported on first use: name -> module
_LAZY = {"SquareCalibration": "chairpilot.design.calibration.square", "read_runs_file": "chairpilot.design.calibration.square",
         "DriveCalibration": "chairpilot.design.calibration.driving",
         "read_drive_log": "chairpilot.design.calibration.driving",
         "ChairIdentifier": "chairpilot.design.identification.identifier", "read_experiment": "chairpilot.design.identification.identifier",
         "NeuralTrainer": "chairpilot.design.control.training", "to_control": "chairpilot.design.derivation.control_objects",
         "model_from_control": "chairpilot.design.derivation.control_objects",
         "model_text": "chairpilot.design.derivation.control_objects",
         # the workflow the command line shares (light modules; the design stage loads inside)
         "provenance": "chairpilot.workflow.provenance",
         "nominal_for_logs": "chairpilot.workflow.calibration",
         "check_design_encoder": "chairpilot.workflow.calibration",
         "fit_square": "chairpilot.workflow.calibration",
         "fit_logs": "chairpilot.workflow.calibration",
         "train_document": "chairpilot.workflow.design"}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


def _record(doc: Mapping[str, Any], *, source: str, kind: str) -> Any:
    """Seal ``doc`` and validate it with the runtime's loader, through JSON (as a file is)."""
    return validate(json.loads(canonical_json(seal(doc))), source=source, kind=kind)


def _as_design(design: DriveDesign | str | Path) -> DriveDesign:
    return design if isinstance(design, DriveDesign) else load_design(design)


def _as_model(model: ChairModel | str | Path | None, *, require_plant: bool = True
              ) -> ChairModel:
    if isinstance(model, ChairModel):
        return model
    return load_model(model, require_plant=require_plant)


# --------------------------------------------------------------------------- artefacts

def check(artefact: Any, *, kind: str | None = None) -> Any:
    """Validate an artefact with the runtime's own loader (``chairpilot check``).

    Parameters
    ----------
    artefact : path, document (dict) or record
        a file, a parsed document or a record (:class:`~chairpilot.runtime.artefact.DriveDesign`, ...);
        a record or document without a seal is sealed first.
    kind : {"chairpilot.design", "chairpilot.calibration", "chairpilot.weights"}, optional
        the kind it must be.

    Returns
    -------
    DriveDesign, CalibrationResult or NeuralWeights
        the validated, frozen record.

    Raises
    ------
    ArtefactError
        naming the file (or ``<artefact>``) and the key.

    Examples
    --------
    >>> d = check(paper_design())
    >>> d.verification.passed
    True
    """
    if isinstance(artefact, (str, Path)):
        return load_artefact(artefact, kind=kind)
    doc = artefact.to_dict() if hasattr(artefact, "to_dict") else dict(artefact)
    if doc.get("sha256") is None:
        doc = seal(doc)
    source = str(getattr(artefact, "source", "<artefact>"))
    return validate(json.loads(canonical_json(doc)), source=source, kind=kind)


def save(artefact: Any, path: str | Path) -> Any:
    """Seal, validate and write an artefact atomically; returns the record as read back.

    Parameters
    ----------
    artefact : record or document
        e.g. the :class:`~chairpilot.runtime.artefact.DriveDesign` of :func:`derive_design`.
    path : path
        the JSON file to write [nothing is written when validation fails].

    Examples
    --------
    >>> import tempfile, pathlib
    >>> out = pathlib.Path(tempfile.mkdtemp()) / "design.json"
    >>> save(paper_design(), out).sha256 == load_design(out).sha256
    True
    """
    return dump_artefact(path, artefact)


# --------------------------------------------------------------------------- design

def derive_design(model: ChairModel | str | Path | None = None, *, seed: int = 0,
                  n_corners: int | None = None, n_samples: int | None = None,
                  rtol: float | None = None, max_error: float | None = None) -> DriveDesign:
    """Derive, verify and seal the drive-level design of a chair (``chairpilot design``).

    Decoupler d12 = -g12/g11, P0 = G0 D, precompensator c = -P0_21/P0_22, P_D = P0 V; reduction
    with a stated tolerance; ZOH sampling of the loops; the compensator's discretisation chosen
    by measured decoupling; verification over the uncertainty family (S9); the paper audit.

    Parameters
    ----------
    model : ChairModel, path or None
        the chair (None: the paper's chair).
    seed, n_corners, n_samples : int, optional
        how much of the uncertainty family the verification checks (defaults: the CLI's).
    rtol, max_error : float, optional
        pole-zero cancellation distance and largest relative H-infinity error of the reduction
        (defaults: the CLI's).

    Returns
    -------
    DriveDesign
        validated by the runtime's loader and sealed (``sha256`` set), ``source`` the model.

    Raises
    ------
    DesignError
        the model cannot be decoupled (the entry and reason named) or does not verify.

    Examples
    --------
    >>> d = derive_design(n_corners=4, n_samples=2)     # the paper's chair, a smaller check
    >>> d.compensator.method, d.ts, d.verification.family.n_samples
    ('tustin', 0.02, 2)
    """
    from chairpilot.design.derivation import export

    m = _as_model(model)
    kw: dict[str, Any] = {"seed": seed}
    for name, value in (("n_corners", n_corners), ("n_samples", n_samples), ("rtol", rtol),
                        ("max_error", max_error)):
        if value is not None:
            kw[name] = value
    rec = export.design_record(m, **kw)
    return _record(rec.to_dict(), source=f"design of {m.source}", kind=DESIGN_KIND)


@functools.lru_cache(maxsize=1)
def paper_design() -> DriveDesign:
    """The design of the paper's chair, derived once per process (for examples and notebooks).

    Returns
    -------
    DriveDesign
        as :func:`derive_design` ``()``; untrained (no ``nn``, ``pid``).

    Examples
    --------
    >>> paper_design().provenance.model_source
    'paper.toml'
    """
    return derive_design()


def with_reference_pi(design: DriveDesign) -> DriveDesign:
    """``design`` with the design stage's reference PI pair as its ``pid`` section (no training).

    A quick stand-in for :func:`train` in examples: the PI pair (kd = 0) that the design stage
    uses to choose the compensator's discretisation, tuned for a 60 deg phase margin on each
    decoupled loop. It is not verified over the family as :func:`train`'s controllers are.

    Parameters
    ----------
    design : DriveDesign
        a verified design (its ``verification`` holds the reference PI pair).

    Returns
    -------
    DriveDesign
        sealed, with ``pid`` (method ``reference_pi``; kp [input units per m/s or rad/s], ki
        [per s], kd = 0).

    Examples
    --------
    >>> with_reference_pi(paper_design()).pid.method
    'reference_pi'
    """
    from chairpilot.design.derivation.control_objects import controller_gains

    gv, gw = controller_gains(design, "reference_pi")
    doc = design.to_dict()
    doc["pid"] = {"method": "reference_pi", "v": gv, "w": gw}
    return _record(doc, source=design.source, kind=DESIGN_KIND)


# --------------------------------------------------------------------------- calibration

def calibrate_runs(runs: Any, *, design: DriveDesign | str | Path | None = None,
                   model: ChairModel | str | Path | None = None,
                   nominal: Geometry | None = None, side: float | None = None,
                   straight: float | None = None) -> CalibrationResult:
    """Fit the odometry geometry to bidirectional-square runs (``chairpilot calibrate --runs``).

    Parameters
    ----------
    runs : path, RunsFile or sequence of Run
        the runs CSV (``direction,x,y[,x_odo,y_odo][,side,...]``), its parsed form, or runs.
    design, model : optional
        where the nominal geometry comes from: the design's nominal geometry, else the model's,
        else the paper's chair (both given: they must agree).
    nominal : Geometry, optional
        the nominal geometry itself [m] (instead of ``design`` and ``model``), e.g. of a robot
        that has no model file.
    side : float, optional
        the square side L [m] (default: the runs file's side column, else 8).
    straight : float, optional
        measured true length [m] of an odometry-straight run of ``side`` metres (makes the mean
        diameter observable).

    Returns
    -------
    CalibrationResult
        sealed; ``d_right``, ``d_left``, ``wheelbase`` [m] each with ``value`` and ``std``.

    Raises
    ------
    CalibrationError
        too few runs, an unknown direction, inconsistent data, a side or nominal geometry that
        contradicts the runs file (file, row and value named).

    Examples
    --------
    >>> cal = calibrate_runs(simulate_square(paper_design(), runs=2))
    >>> round(cal.wheelbase.value, 4), cal.wheelbase.std < 1e-4   # [m]
    (0.5287, True)
    """
    from chairpilot.workflow.calibration import fit_square

    d = _as_design(design) if design is not None else None
    m = _as_model(model, require_plant=False) if model is not None else None
    fit = fit_square(runs, model=m, design=d, nominal=nominal, side=side, straight=straight)
    source = str(runs) if isinstance(runs, (str, Path)) else "<runs>"
    return _record(fit.document, source=f"calibration of {source}", kind=CALIBRATION_KIND)


def calibrate_logs(logs: Sequence[Any], *, design: DriveDesign | str | Path | None = None,
                   nominal: Geometry | None = None, segment: float = 10.0,
                   held_out: bool = True) -> CalibrationResult:
    """Fit the odometry geometry to driving logs with ground truth (``calibrate --logs``).

    Parameters
    ----------
    logs : sequence of path or DriveLog
        CSV logs ``t,ticks_left,ticks_right,x_gt,y_gt,theta_gt`` [s, counts, counts, m, m,
        rad] (:func:`read_drive_log`).
    design : DriveDesign or path, optional
        its nominal geometry and encoder are the nominal (default: ``nominal``).
    nominal : Geometry, optional
        the nominal geometry and encoder (default: the design's, else the paper's chair's);
        with ``design`` its encoder must be the design's.
    segment : float
        segment length [s]; each segment is re-anchored at the ground truth at its start.
    held_out : bool
        also measure the leave-one-log-out error (``held_out`` of the result; a single log:
        its first half against its second).

    Returns
    -------
    CalibrationResult
        sealed.

    Examples
    --------
    >>> from chairpilot.design.calibration.driving import simulate_drive_log
    >>> true = Geometry(0.351, 0.349, 0.552)            # [m]
    >>> logs = [simulate_drive_log(true, duration=30.0, seed=s) for s in (0, 1)]
    >>> cal = calibrate_logs(logs)
    >>> round(cal.wheelbase.value, 3), cal.held_out.n_segments > 0
    (0.552, True)
    """
    from chairpilot.workflow.calibration import fit_logs

    d = _as_design(design) if design is not None else None
    fit = fit_logs(logs, design=d, nominal=nominal, segment=segment, held_out=held_out)
    return _record(fit.document, source="calibration of driving logs", kind=CALIBRATION_KIND)


def apply_calibration(design: DriveDesign | str | Path,
                      calibration: CalibrationResult | str | Path) -> DriveDesign:
    """``design`` with the calibrated geometry (``calibrate --design``), sealed.

    The design's nominal geometry is kept in ``nominal_geometry`` and the calibration is linked
    in ``provenance.calibration``.

    Parameters
    ----------
    design : DriveDesign or path
    calibration : CalibrationResult or path
        its diameters and wheelbase [m] replace the design's (the design's encoder is kept).

    Returns
    -------
    DriveDesign

    Examples
    --------
    >>> cal = calibrate_runs(simulate_square(paper_design(), runs=2))
    >>> d = apply_calibration(paper_design(), cal)
    >>> d.nominal_geometry.wheelbase, d.geometry.wheelbase == cal.wheelbase.value
    (0.55, True)
    """
    from chairpilot.design.calibration.square import calibrated_design
    from chairpilot.workflow.provenance import now_utc

    d = _as_design(design)
    cal = (calibration if isinstance(calibration, CalibrationResult)
           else load_calibration(calibration))
    sha = cal.sha256 if cal.sha256 is not None else json.loads(
        canonical_json(seal(cal.to_dict())))["sha256"]
    link = CalibrationLink(file=str(cal.source), sha256=sha, time=now_utc())
    out = calibrated_design(d, cal.geometry(d.geometry), link)
    return _record(out.to_dict(), source=d.source, kind=DESIGN_KIND)


def simulate_square(design: DriveDesign | str | Path, *, true_geometry: Geometry | None = None,
                    side: float = 8.0, speed: float = 0.3, runs: int = 5, noise: float = 0.0,
                    seed: int = 0) -> "RunsFile":
    """Drive the bidirectional square on the simulated chair (``chairpilot bsp``).

    Parameters
    ----------
    design : DriveDesign or path
        its nominal geometry is what the odometry uses; its ts the period [s].
    true_geometry : Geometry, optional
        the chair's true geometry (default: the nominal with the paper's deviations).
    side, speed : float
        the square side [m] and the straight-leg speed [m/s].
    runs : int
        runs per direction.
    noise : float
        non-systematic error level (0 none, 1 typical); ``seed`` seeds it.

    Returns
    -------
    RunsFile
        the runs with the side and nominal geometry, as :func:`read_runs_file` gives them.

    Raises
    ------
    HardwareError
        a speed above the design's v_max, a side outside [2 wheelbases, 100 m], more than
        1000 runs or too long a simulation (as ``chairpilot bsp``); a short side is a
        :class:`chairpilot.runtime.errors.ChairpilotWarning`.

    Examples
    --------
    >>> rf = simulate_square(paper_design(), runs=1)
    >>> [r.direction for r in rf.runs], rf.side
    (['cw', 'ccw'], 8.0)
    """
    from chairpilot.design.calibration.square import RunsFile, design_nominal_geometry
    from chairpilot.simulation.bsp import bidirectional_square, check_plan, simulated_true_geometry

    d = _as_design(design)
    nominal = design_nominal_geometry(d)
    true = true_geometry if true_geometry is not None else simulated_true_geometry(nominal)
    for line in check_plan(side=side, speed=speed, runs=runs, ts=d.ts, nominal=nominal,
                           v_max=d.limits.v_max, source=d.source):
        warnings.warn(line, ChairpilotWarning, stacklevel=2)
    res = bidirectional_square(true, nominal, side=float(side), speed=float(speed),
                               runs=int(runs), noise=float(noise), seed=int(seed), ts=d.ts,
                               record=False)
    from chairpilot.design.calibration.square import Run

    items = tuple(Run(r.direction, r.x, r.y, r.x_odo, r.y_odo) for r in res.runs)
    return RunsFile(runs=items, side=float(side),
                    nominal=(nominal.d_right, nominal.d_left, nominal.wheelbase),
                    source="simulated square")


# --------------------------------------------------------------------------- identification

def excite(out: str | Path, *, chair: ChairModel | str | Path | None = None,
           base: ChairModel | str | Path | None = None, signal: str = "prbs",
           duration: float = 60.0, repeats: int = 4, seed: int = 0, noise: float = 0.0,
           load_variation: float = 0.0, amplitude: float | None = None) -> list[Path]:
    """The open-loop identification experiment on the simulated chair (``excite --backend sim``).

    Both inputs are driven with a designed signal under the safety supervisor; one log per
    experiment, ``out/excite_01.csv``, ... (``t,u1,u2,v,w,x,y,theta``).

    Parameters
    ----------
    out : path
        the directory for the logs (created).
    chair : ChairModel or path, optional
        the TRUE simulated chair (default: ``base``).
    base : ChairModel or path, optional
        the nominal chair the amplitude is planned with, its geometry and limits (default: the
        paper's chair).
    signal : {"prbs", "multisine", "steps"}
    duration : float
        length of each experiment [s].
    repeats : int
        experiments (one log each; experiment r uses seed + r).
    seed : int
    noise : float
        relative noise of each wheel's measured increment per period (0.01: 1 %).
    load_variation : float
        gains and time constants vary by up to +- this fraction between experiments.
    amplitude : float, optional
        amplitude of both inputs [input units] (default: planned within the limits).

    Returns
    -------
    list of Path
        the logs, for :func:`identify`.

    Raises
    ------
    ChairpilotError
        a bad option, or an experiment that ended early (the reason named).

    Examples
    --------
    >>> import tempfile
    >>> [p.name for p in excite(tempfile.mkdtemp(), duration=20.0, repeats=1)]
    ['excite_01.csv']
    """
    from chairpilot.runtime.excite import excite_config, plan_excitation, run_excitation
    from chairpilot.workflow.excitation import sim_opener

    b = _as_model(base, require_plant=False)
    true = _as_model(chair) if chair is not None else b
    plan = plan_excitation(b, kind=signal, duration=float(duration), repeats=int(repeats),
                           seed=int(seed), amplitude=amplitude)
    opener = sim_opener(b, true, load_variation=float(load_variation), repeats=int(repeats),
                        seed=int(seed), noise=float(noise))
    cfg = excite_config(b)
    d = Path(out)
    d.mkdir(parents=True, exist_ok=True)
    logs = []
    for r, sig in enumerate(plan.signals):
        opened = opener(r)
        log = d / f"excite_{r + 1:02d}.csv"
        res = run_excitation(opened.backend, sig, cfg, clock=opened.clock, log=log)
        if not res.completed:
            raise ChairpilotError(f"{log}: experiment {r + 1} ended early: {res.reason}")
        logs.append(log)
    return logs


def identify(logs: Sequence[Any], *, order: int = 2, base: ChairModel | str | Path | None = None,
             seed: int = 0, source: str = "<identified>") -> ChairModel:
    """Identify the chair's 2x2 model from excitation logs (``chairpilot identify``).

    Fits K/((1 + tau1 s)(1 + tau2 s)) (``order`` poles, no zeros) to each entry by output-error
    least squares on the exact ZOH simulation of the period-mean speeds, all logs jointly; with
    two or more logs the model's ``uncertainty`` covers every per-log fit.

    Parameters
    ----------
    logs : sequence of path or Experiment
        logs ``t,u1,u2,v,w`` [s, input units, m/s, rad/s] (``chairpilot excite``).
    order : int
        poles per entry.
    base : ChairModel or path, optional
        sampling, geometry, tracker and limits of the result (default: the paper's chair).
    seed : int
        seed of the fit's restarts.
    source : str
        the model's name.

    Returns
    -------
    ChairModel
        validated by the model-file loader; ``chairpilot design`` accepts its
        :func:`model_text` as it is. For the fit's details use :class:`ChairIdentifier`.

    Raises
    ------
    IdentificationError
        malformed logs, too little data, an input that is not excited, an unstable response.

    Examples
    --------
    >>> import tempfile
    >>> logs = excite(tempfile.mkdtemp(), duration=20.0, repeats=2)   # the paper's chair
    >>> m = identify(logs)
    >>> round(m.plant.g11.dcgain(), 2), round(m.plant.g22.dcgain(), 2)   # [m/s], [rad/s] per unit
    (1.4, 1.8)
    """
    from chairpilot.design.identification.identifier import ChairIdentifier, read_experiment

    exps = [read_experiment(p) if isinstance(p, (str, Path)) else p for p in logs]
    ident = ChairIdentifier(order=order, base=_as_model(base, require_plant=False),
                            seed=seed).fit(exps)
    return parse_model(ident.model_text(out=source), source=source)


# --------------------------------------------------------------------------- training

def train(design: DriveDesign | str | Path, *, seed: int = 0, method: str = "episode",
          n_corners: int = 64, n_samples: int = 32) -> DriveDesign:
    """Train NNC_v and NNC_omega, design the PID pair and verify both (``chairpilot train``).

    Parameters
    ----------
    design : DriveDesign or path
        a verified design.
    seed : int
        seed of the initial weights and of the family samples.
    method : {"episode", "online", "paper"}
        the neural training (see ``chairpilot train --help``).
    n_corners, n_samples : int
        the family the controllers are verified on.

    Returns
    -------
    DriveDesign
        sealed, with ``nn``, ``pid``, ``evaluation``, ``provenance.training``, the tracker
        designed for the chair (``tracker_design``; with ``tracker.nmpc`` the NMPC's
        parameters fitted again to the trained network, and its own checks in the
        acceptance) and the ``acceptance`` on the tasks (a
        design that is not accepted is returned too: ``acceptance_failure()`` says why; it is
        refused on a real chair).

    Raises
    ------
    TrainingError
        training did not converge, or a controller is not stable with the margins on every
        plant of the family (nothing is returned).

    Examples
    --------
    Training takes seconds to a minute, so the example is not run by the doctests (the
    examples/nn_vs_pid.py script runs it in full):

    >>> trained = train(paper_design())                # doctest: +SKIP
    >>> trained.evaluation.target.met                  # doctest: +SKIP
    True
    """
    from chairpilot.workflow.design import train_document

    d = _as_design(design)
    doc, _ = train_document(d, seed=seed, method=method, n_corners=n_corners,
                            n_samples=n_samples)
    return _record(doc, source=d.source, kind=DESIGN_KIND)


# --------------------------------------------------------------------------- simulation

@dataclass(frozen=True)
class SimulationResult:
    """One run of the runtime loop on the simulated chair (:func:`simulate`).

    Attributes
    ----------
    completed : bool
        the path was completed (no latched fault, the chair came to rest at the end).
    failure : str or None
        why the task failed (not completed, a collision, a latched fault), else None.
    rms_cross_track_m, max_cross_track_m, final_position_error_m : float or None
        tracking metrics of the chair's true pose [m].
    min_door_clearance_m : float or None
        door task: the smallest footprint-to-frame distance [m].
    t : ndarray (n,)
        loop time [s].
    truth : ndarray (n, 5)
        the chair's true x, y [m], theta [rad], v [m/s], omega [rad/s] after each period.
    metrics : Mapping
        the whole metrics document of ``chairpilot simulate`` (read-only).
    run : SimulationRun
        the loop result (records of every period) and the trajectory.
    """

    completed: bool
    failure: str | None
    rms_cross_track_m: float | None
    max_cross_track_m: float | None
    final_position_error_m: float | None
    min_door_clearance_m: float | None
    t: np.ndarray
    truth: np.ndarray
    metrics: Mapping[str, Any] = field(repr=False)
    run: "SimulationRun" = field(repr=False)


def _physics_chair(design: DriveDesign, plant: Any, seed: int,
                   pose: tuple[float, float, float], world: Any):
    """The physics chair (the physics extra) of a model file, a ChairModel or the design."""
    from chairpilot.runtime.world import World, load_world
    from chairpilot.simulation.harness import physics_chair_for
    from chairpilot.simulation.physics.chair import PhysicsChair

    w = world if isinstance(world, World) or world is None else load_world(world)
    if isinstance(plant, ChairModel):
        return PhysicsChair.from_model(plant, world=w, ts=design.ts, seed=seed, pose=pose)
    if plant is not None and not isinstance(plant, (str, Path)):
        raise ChairpilotError(f"plant: the physics chair needs a model file or a ChairModel, "
                              f"got {type(plant).__name__}")
    return physics_chair_for(design, plant_file=None if plant is None else str(plant),
                             world=w, seed=seed, pose=pose)


def _chair(design: DriveDesign, plant: Any, seed: int, pose: tuple[float, float, float]):
    from chairpilot.simulation.harness import sim_chair_for
    from chairpilot.simulation.sim_chair import SimChair

    if plant is None or isinstance(plant, (str, Path)):
        return sim_chair_for(design, plant_file=None if plant is None else str(plant),
                             seed=seed, pose=pose)
    if isinstance(plant, ChairModel):
        return SimChair(plant=nominal_plant(plant), geometry=plant.geometry, ts=design.ts,
                        limits=plant.limits, seed=seed, pose=pose)
    if isinstance(plant, Plant):
        return SimChair(plant=plant, geometry=design.geometry, ts=design.ts,
                        limits=design.limits, seed=seed, pose=pose)
    raise ChairpilotError(f"plant: expected a model file, a ChairModel or a Plant, got "
                          f"{type(plant).__name__}")


def _trajectory(design: DriveDesign, path: Any):
    from chairpilot.runtime.trajectory import Trajectory, load_path

    if isinstance(path, Trajectory):
        return path
    return load_path(str(path), limits=design.limits, wheelbase=design.geometry.wheelbase,
                     footprint=design.footprint)


def simulate(design: DriveDesign | str | Path, path: Any = "square", *, controller: str = "nn",
             plant: Any = None, calibration: CalibrationResult | str | Path | None = None,
             faults: Sequence[Any] = (), seed: int = 0,
             start: Sequence[float] | None = None, log: str | Path | None = None,
             feedforward: bool = True, backend: str = "sim",
             world: Any = None) -> SimulationResult:
    """Run the real-time loop on the simulated chair (``chairpilot simulate``).

    Parameters
    ----------
    design : DriveDesign or path
        a design with the controller's section (:func:`train` or :func:`with_reference_pi`).
    path : {"square", "door"}, a waypoint CSV path or a Trajectory
        the reference.
    controller : {"nn", "pid"}
    plant : model file, ChairModel or Plant, optional
        the TRUE chair (default: the design's nominal plant and geometry).
    calibration : CalibrationResult or path, optional
        the odometry uses its geometry (default: the design's).
    faults : sequence of "NAME@SECONDS" or Fault
        injected faults (``encoder_dropout``, ``stuck_wheel``, ...).
    seed : int
        seed of the simulated chair.
    start : (x [m], y [m], theta [rad]), optional
        the start pose (default: the path's; refused when 0.1 m / 10 deg from it).
    log : path, optional
        the CSV run log to write.
    feedforward : bool
        the design's static reference feed-forward (False: the paper's structure).
    backend : {"sim", "physics"}
        the linear simulated chair, or the rigid-body chair in MuJoCo (``--backend physics``,
        the physics extra): built from ``plant`` (a model file or a ChairModel: its plant's DC
        gain and its physical sections; default the design's plant).
    world : world file or chairpilot.runtime.world.World, optional
        the physics chair's world (default: a flat floor).

    Returns
    -------
    SimulationResult

    Examples
    --------
    >>> r = simulate(with_reference_pi(paper_design()), "door", controller="pid")
    >>> r.completed, r.min_door_clearance_m > 0.08     # [m]
    (True, True)
    """
    from chairpilot.runtime.trajectory import check_start_pose
    from chairpilot.simulation.faults import Fault, parse_faults
    from chairpilot.simulation.harness import check_controller, simulate_run, task_failure

    d = _as_design(design)
    check_controller(d, controller)
    odo = None
    if calibration is not None:
        cal = (calibration if isinstance(calibration, CalibrationResult)
               else load_calibration(calibration))
        odo = cal.geometry(d.geometry)
    traj = _trajectory(d, path)
    pose = check_start_pose(traj, start)
    fs = tuple(f for f in faults if isinstance(f, Fault)) + parse_faults(
        [f for f in faults if not isinstance(f, Fault)])
    if backend not in ("sim", "physics"):
        raise ChairpilotError(f"backend: expected sim or physics, got {backend!r}")
    if world is not None and backend != "physics":
        raise ChairpilotError("world: the world is the physics chair's; use backend='physics'")
    chair = (_physics_chair(d, plant, int(seed), pose, world) if backend == "physics"
             else _chair(d, plant, int(seed), pose))
    run = simulate_run(d, traj, controller=controller, chair=chair,
                       faults=tuple(sorted(fs, key=lambda f: f.t)), odometry_geometry=odo,
                       log=None if log is None else str(log), feedforward=feedforward,
                       start=pose)
    m = run.metrics

    def num(k: str) -> float | None:
        v = m.get(k)
        return None if v is None else float(v)

    from types import MappingProxyType

    return SimulationResult(bool(m.get("completed")), task_failure(m), num("rms_cross_track_m"),
                            num("max_cross_track_m"), num("final_position_error_m"),
                            num("min_door_clearance_m"), run.t, run.truth,
                            MappingProxyType(dict(m)), run)


def family_plants(design: DriveDesign | str | Path, *, n_corners: int = 16,
                  n_samples: int = 16, seed: int = 0, include_nominal: bool = True
                  ) -> list[Plant]:
    """Plants of the design's uncertainty family: corners of the parameter box and samples.

    Parameters
    ----------
    design : DriveDesign or path
    n_corners : int
        corners of the parameter box (a seeded subset when there are more).
    n_samples : int
        seeded uniform samples inside the box.
    seed : int
    include_nominal : bool
        the nominal plant first.

    Examples
    --------
    >>> len(family_plants(paper_design(), n_corners=4, n_samples=3))
    8
    """
    from chairpilot.simulation.family import design_family
    from chairpilot.simulation.family import family_plants as fp

    d = _as_design(design)
    return list(fp(design_family(d), n_corners=n_corners, n_samples=n_samples, seed=seed,
                   include_nominal=include_nominal))


def simulate_batch(design: DriveDesign | str | Path, plants: Sequence[Plant],
                   path: Any = "square", *, controller: str = "nn", adapt: bool = True,
                   record_every: int = 1) -> "BatchResult":
    """Path following of N chairs at once, one per plant (the Monte Carlo engine).

    The runtime's kernels (tracker, limits, drive step, compensator, pose update) over a
    leading batch axis with numpy; a chair alone and the same chair in a batch give the same
    bits.

    Parameters
    ----------
    design : DriveDesign or path
        a design with ``nn`` and ``pid``.
    plants : sequence of Plant
        the TRUE drive plants (:func:`family_plants`).
    path : {"square", "door"}, waypoint CSV or Trajectory
    controller : {"nn", "pid"}
    adapt : bool
        online learning of the neural controllers.
    record_every : int
        record the true pose every this many periods.

    Returns
    -------
    BatchResult
        ``pose`` (N, K, 3) [m, m, rad], ``metrics`` of (N,) arrays (``max_cross_track_m``
        [m], ``completed``, ...).

    Examples
    --------
    >>> d = with_reference_pi(paper_design())
    >>> res = simulate_batch(d, family_plants(d, n_corners=2, n_samples=1), controller="pid",
    ...                      record_every=5)
    >>> res.pose.shape[0], bool(res.metrics["completed"].all())
    (4, True)
    """
    from chairpilot.simulation.batch import simulate_batch as sb
    from chairpilot.simulation.harness import check_controller

    d = _as_design(design)
    check_controller(d, controller)
    return sb(d, list(plants), _trajectory(d, path), controller=controller, adapt=adapt,
              record_every=record_every)


@dataclass(frozen=True)
class MonteCarloResult:
    """A Monte Carlo over the plant family (:func:`monte_carlo`).

    Attributes
    ----------
    n_plants : int
        plants simulated (the nominal, corners and samples).
    results : Mapping
        ``results[task][controller]`` is the :class:`~chairpilot.simulation.batch.BatchResult` of one
        task (``"square"``, ``"door"``) with one controller (``"nn"``, ``"pid"``).
    time_s : Mapping
        wall time of each ``"task/controller"`` [s].
    """

    n_plants: int
    results: Mapping[str, Mapping[str, "BatchResult"]]
    time_s: Mapping[str, float]

    def summary(self, task: str, controller: str, metric: str) -> dict:
        """median, p95, max, min, mean of one metric's finite values, and ``n_nonfinite``.

        Examples
        --------
        >>> d = with_reference_pi(paper_design())
        >>> mc = monte_carlo(d, n_corners=2, n_samples=1, paths=("door",), controllers=("pid",))
        >>> mc.summary("door", "pid", "min_door_clearance_m")["min"] > 0.05
        True
        """
        from chairpilot.design.report.experiments import summarise

        return summarise(np.asarray(self.results[task][controller].metrics[metric], float))


def monte_carlo(design: DriveDesign | str | Path, *, n_corners: int = 64, n_samples: int = 936,
                seed: int = 0, paths: Sequence[str] = ("square", "door"),
                controllers: Sequence[str] = ("nn", "pid"), record_every: int = 2
                ) -> MonteCarloResult:
    """Seeded Monte Carlo over the design's plant family: every task with every controller.

    Parameters
    ----------
    design : DriveDesign or path
        a trained design.
    n_corners, n_samples : int
        corners of the family's parameter box and uniform samples (with the nominal plant:
        ``1 + n_corners + n_samples`` plants; the defaults make 1001).
    seed : int
    paths : sequence of {"square", "door"} or waypoint CSV paths
    controllers : sequence of {"nn", "pid"}
    record_every : int
        record the poses every this many periods.

    Returns
    -------
    MonteCarloResult

    Examples
    --------
    >>> d = with_reference_pi(paper_design())
    >>> mc = monte_carlo(d, n_corners=2, n_samples=1, paths=("square",), controllers=("pid",))
    >>> mc.n_plants, bool(mc.results["square"]["pid"].metrics["completed"].all())
    (4, True)
    """
    from chairpilot.simulation.batch import simulate_batch as sb
    from chairpilot.simulation.harness import check_controller
    from chairpilot.simulation.plant import SampledPlant

    d = _as_design(design)
    for c in controllers:
        check_controller(d, c)
    plants = family_plants(d, n_corners=n_corners, n_samples=n_samples, seed=seed)
    sp = SampledPlant.stack(plants, d.ts, u_max=d.limits.u_max)
    results: dict[str, dict[str, Any]] = {}
    times: dict[str, float] = {}
    for p in paths:
        traj = _trajectory(d, p)
        results[str(p)] = {}
        for c in controllers:
            t0 = time.monotonic()
            results[str(p)][c] = sb(d, sp, traj, controller=c, record_every=record_every)
            times[f"{p}/{c}"] = round(time.monotonic() - t0, 3)
    return MonteCarloResult(len(plants), results, times)


# --------------------------------------------------------------------------- report

def report(out: str | Path, *, model: str | Path | None = None, runs: str | Path | None = None,
           side: float | None = None, quick: bool = False, seed: int = 0,
           progress: bool = False) -> Path:
    """The main job (``chairpilot report``): design, calibration, training, experiments, page.

    Parameters
    ----------
    out : path
        the report directory (created): ``index.html``, figures and their data,
        ``design.json``, ``runs.csv``, ``calibration.json``, ``metrics.json``.
    model : path, optional
        the chair's model file (default: the paper's chair).
    runs : path, optional
        bidirectional-square runs measured on that chair (default: simulated); ``side`` their
        square side [m].
    quick : bool
        fewer Monte Carlo plants and family evaluations.
    seed : int
        seed of every random choice.
    progress : bool
        progress on stderr.

    Returns
    -------
    Path
        ``out/index.html``.

    Examples
    --------
    A minute or two (``make report``), so not run by the doctests:

    >>> report("reports/mine", quick=True)             # doctest: +SKIP
    PosixPath('reports/mine/index.html')
    """
    from chairpilot.design.report.document import build_report

    return build_report(out, seed=seed, quick=quick, progress=progress,
                        model=None if model is None else str(model),
                        runs=None if runs is None else str(runs), side=side)

