"""The experiments of the main job (``chairpilot report``): each a function returning plain data.

* :func:`decoupling_analysis` -- coupling vs frequency of G0, P0 = G0 D and P_D = G0 D V, and the
  step responses of G0 alone vs G0 behind the exported discrete compensator K = D V.
* :func:`tracking_run` -- one path-following run (square or door) through the real runtime loop
  over the simulated chair (the code of ``chairpilot simulate``), measured on the true pose.
* :func:`tracking_experiments` -- the square and the door task with the neural and the PID
  controllers on the nominal plant.
* :func:`calibration_experiment` -- a simulated chair whose true geometry differs from the
  model's nominal one (for the paper's chair: (3.7) against (3.6)) driven with nominal
  odometry, the bidirectional-square runs, the least-squares fit, and the square before and
  after calibration; :func:`calibration_from_runs` the same from runs measured on a real chair.
* :func:`tracker_comparison` -- Kanayama's law (the design's gains) and the NMPC tracker on the
  reference tasks (the square, the door, an S-route): tracking, comfort and solve times.
* :func:`montecarlo_experiment` -- a seeded Monte Carlo over the uncertainty family (corners and
  samples) for both tasks and both controllers, with the batched simulation of
  :mod:`chairpilot.simulation.batch` (the runtime's own kernels on a batch axis).

Every closed loop here runs the project's engines, never a loop of its own: the velocity loops
:func:`chairpilot.simulation.drive_loop.simulate_drive`, the path following :func:`chairpilot.simulation.harness.
simulate_run` (one chair, the full runtime loop) and :func:`chairpilot.simulation.batch.simulate_batch`
(a batch of chairs); cross-track errors are :func:`chairpilot.runtime.metrics.point_to_polyline`.

Everything is computed here from the design artefact and the model; nothing is typed in.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from chairpilot.runtime.artefact import DriveDesign, dump_artefact
from chairpilot.runtime.model import ChairModel, Geometry

if TYPE_CHECKING:
    from chairpilot.design.calibration.square import SquareCalibration
    from chairpilot.runtime.artefact import CalibrationResult
    from chairpilot.simulation.bsp import BspResult

__all__ = [
    "DecouplingAnalysis",
    "decoupling_analysis",
    "coupling_index",
    "design_stage",
    "training_stage",
    "CalibrationExperiment",
    "calibration_experiment",
    "calibration_from_runs",
    "DriveExperiment",
    "drive_experiment",
    "drive_targets",
    "TrackingRun",
    "tracking_run",
    "tracking_experiments",
    "s_route",
    "tracker_comparison",
    "CpuTimedSolve",
    "TRACKER_TASKS",
    "montecarlo_experiment",
    "MC_FULL",
    "MC_QUICK",
]

#: Monte Carlo sizes (corners, samples) of the full and the quick report
MC_FULL = (200, 800)
MC_QUICK = (24, 76)
#: plants of the drive-level robustness envelope (corners, samples)
ENVELOPE_FULL = (64, 136)
ENVELOPE_QUICK = (16, 24)


# --------------------------------------------------------------------------- decoupling

@dataclass(frozen=True)
class DecouplingAnalysis:
    """Frequency-domain coupling and time-domain step responses of the drive-level design.

    ``coupling[label]`` is (n_freq, 2): |P12|/|P11| (output v) and |P21|/|P22| (output omega).
    ``steps[label]`` is (n_t, 2 inputs, 2 outputs): unit-step responses.
    """

    freq: np.ndarray  # [rad/s]
    coupling: dict
    t: np.ndarray  # [s]
    steps: dict
    peak_coupling: dict  # label -> max over frequency of the two coupling indices
    step_interaction: dict  # label -> max |off-diagonal| / max |diagonal| of the step responses


def _freq_response(g, s: np.ndarray) -> np.ndarray:
    return np.asarray(g(s), dtype=complex)


def coupling_index(P: np.ndarray) -> np.ndarray:
    """Relative coupling of a frequency response P (n, 2, 2): columns |P12|/|P11|, |P21|/|P22|."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.stack([np.abs(P[:, 0, 1]) / np.abs(P[:, 0, 0]),
                         np.abs(P[:, 1, 0]) / np.abs(P[:, 1, 1])], axis=1)


def _mimo_response(design: DriveDesign, s: np.ndarray) -> dict[str, np.ndarray]:
    p = design.plant
    G = np.empty((len(s), 2, 2), complex)
    G[:, 0, 0], G[:, 0, 1] = _freq_response(p.g11, s), _freq_response(p.g12, s)
    G[:, 1, 0], G[:, 1, 1] = _freq_response(p.g21, s), _freq_response(p.g22, s)
    D = np.zeros_like(G)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 0, 1] = _freq_response(design.d12, s)
    V = np.zeros_like(G)
    V[:, 0, 0] = V[:, 1, 1] = 1.0
    V[:, 1, 0] = _freq_response(design.c, s)
    P0 = G @ D
    return {"G0": G, "P0": P0, "P_D": P0 @ V}


def _simulate_compensated(design: DriveDesign, n: int, *, with_compensator: bool) -> np.ndarray:
    """Unit steps on each loop input through (optionally) K and the exactly sampled G0: the
    responses (n, input, output) of python-control's discrete series K G0 (a linear analysis:
    no saturation)."""
    import control

    from chairpilot.simulation.plant import SampledPlant

    p = SampledPlant.from_plant(design.plant, design.ts, u_max=(1e9, 1e9))
    sys = control.ss(p.A, p.B, p.C, p.D, design.ts)
    if with_compensator:
        K = design.compensator
        sys = control.series(control.ss(K.A, K.B, K.C, K.D, design.ts), sys)
    t = design.ts * np.arange(n)
    out = np.empty((n, 2, 2))
    for j in range(2):
        u = np.zeros((2, n))
        u[j] = 1.0
        out[:, j] = control.forced_response(sys, t, u).outputs.T
    return out


def _simulate_filter(b: np.ndarray, a: np.ndarray, n: int) -> np.ndarray:
    """Step response of y(k) = sum b_i u(k-i) - sum_{i>=1} a_i y(k-i) for u = 1 (k >= 0)."""
    from scipy.signal import lfilter

    return lfilter(np.asarray(b, float), np.asarray(a, float), np.ones(n))


def decoupling_analysis(design: DriveDesign, *, n_freq: int = 300, w_min: float = 1e-2,
                        w_max: float | None = None, t_end: float = 4.0) -> DecouplingAnalysis:
    """Coupling of G0, P0, P_D over frequency and step responses of G0 vs G0 K.

    Parameters
    ----------
    design : DriveDesign
        The loaded design artefact (plant, d12, c, compensator, discrete decoupled loops).
    n_freq : int
        Frequency points, log-spaced from ``w_min`` to ``w_max`` [rad/s] (default: the Nyquist
        frequency pi / ts).
    t_end : float
        Length of the step responses [s].
    """
    w_max = w_max or np.pi / design.ts
    freq = np.logspace(np.log10(w_min), np.log10(w_max), n_freq)
    resp = _mimo_response(design, 1j * freq)
    coupling = {k: coupling_index(v) for k, v in resp.items()}
    n = int(round(t_end / design.ts)) + 1
    t = design.ts * np.arange(n)
    steps = {"G0": _simulate_compensated(design, n, with_compensator=False),
             "G0 K": _simulate_compensated(design, n, with_compensator=True)}
    model = np.zeros((n, 2, 2))
    model[:, 0, 0] = _simulate_filter(design.discrete_v.b, design.discrete_v.a, n)
    model[:, 1, 1] = _simulate_filter(design.discrete_w.b, design.discrete_w.a, n)
    steps["P_D model"] = model

    def interaction(y):
        diag = max(np.max(np.abs(y[:, 0, 0])), np.max(np.abs(y[:, 1, 1])))
        off = max(np.max(np.abs(y[:, 0, 1])), np.max(np.abs(y[:, 1, 0])))
        return float(off / diag)

    return DecouplingAnalysis(
        freq=freq, coupling=coupling, t=t, steps=steps,
        peak_coupling={k: float(np.nanmax(v)) for k, v in coupling.items()},
        step_interaction={k: interaction(v) for k, v in steps.items() if k != "P_D model"})


# --------------------------------------------------------------------------- design, training

def design_stage(model: ChairModel, out_dir: Path) -> DriveDesign:
    """Derive, verify and export the (untrained) design of ``model`` to ``out_dir/design.json``."""
    from chairpilot.design.derivation.export import export_design

    return export_design(model, Path(out_dir) / "design.json")


def training_stage(design: DriveDesign, out_dir: Path, *, seed: int = 0,
                   calibration: "CalibrationExperiment | None" = None
                   ) -> tuple[DriveDesign, Path]:
    """Train NNC_v, NNC_w and design the PID pair (the training stage); write design.json.

    Returns the loaded trained design and its path.
    """
    path = Path(out_dir) / "design.json"
    doc = _train_document(design, seed=seed)
    if calibration is not None:
        prov = dict(doc.get("provenance", {}))
        prov["calibration"] = {"file": "calibration.json", "sha256": calibration.artefact.sha256,
                               "note": "the design keeps the nominal geometry; the calibrated "
                                       "geometry is applied to odometry with --calibration"}
        doc["provenance"] = prov
    return dump_artefact(path, doc), path


def _train_document(design: DriveDesign, *, seed: int) -> dict:
    """The trained design document: :func:`chairpilot.design.control.acceptance.train_design` (NN
    training, both PID designs, S9 verification and the evaluation over the family)."""
    from chairpilot.design.control.acceptance import train_design
    from chairpilot.design.control.training import NeuralTrainer

    doc, _ = train_design(design, seed=seed, trainer=NeuralTrainer(seed=seed, progress=False))
    return doc


# --------------------------------------------------------------------------- calibration

@dataclass(frozen=True)
class CalibrationExperiment:
    """The bidirectional-square calibration of the report.

    ``nominal`` is the odometry geometry (the model's), ``fit`` the fitted
    :class:`chairpilot.design.calibration.square.SquareCalibration`, ``calibrated`` its geometry. ``truth`` says
    what ``true`` is: ``"simulated"`` -- the simulated chair's true geometry, the ground truth
    the runs were simulated with (:func:`chairpilot.simulation.bsp.simulated_true_geometry`; for the
    paper's chair its result (3.7)); ``"fitted"`` -- the runs were measured on a real chair
    (``measured``), whose true geometry is unknown, and the simulations take the fitted geometry
    as the chair's. ``before``/``after`` are the bidirectional-square runs
    (chairpilot.simulation.bsp.BspResult) on the chair with ``true`` with nominal and with calibrated
    odometry.
    """

    true: Geometry
    nominal: Geometry
    calibrated: Geometry
    fit: SquareCalibration
    artefact: CalibrationResult
    before: BspResult
    after: BspResult
    side: float
    speed: float
    noise: float
    runs_path: Path
    artefact_path: Path
    truth: str = "simulated"
    measured: tuple = ()  # chairpilot.design.calibration.square.Run of a real chair (truth == "fitted")

    @property
    def simulated(self) -> bool:
        """True when ``true`` is the simulated ground truth (a recovery check is possible)."""
        return self.truth == "simulated"

    def return_error_stats(self, which: str) -> dict:
        """Mean and largest return error [m] per direction of ``which``: "before", "after"
        (simulated) or "measured" (the real chair's runs)."""
        runs = self.measured if which == "measured" else getattr(self, which).runs
        out = {}
        for d in ("cw", "ccw"):
            err = np.array([math.hypot(r.x - r.x_odo, r.y - r.y_odo) for r in runs
                            if r.direction == d])
            out[d] = {"mean_m": float(err.mean()), "max_m": float(err.max()), "n": len(err)}
        return out


def calibration_experiment(model: ChairModel, out_dir: Path, *, seed: int = 0,
                           quick: bool = False, side: float = 8.0, speed: float = 0.3,
                           runs: int = 5, noise: float = 1.0) -> CalibrationExperiment:
    """Simulate the paper's procedure on the model's chair: 5 CW + 5 CCW runs of an 8 m square
    at 0.3 m/s.

    The simulated chair's TRUE geometry is the model's nominal geometry with the paper's
    deviations (:func:`chairpilot.simulation.bsp.simulated_true_geometry`: for the paper's chair its
    calibrated geometry (3.7)); it drives by odometry with the nominal geometry, with typical
    non-systematic errors (``noise``, seeded). The runs are written to ``runs.csv`` (with their
    side and nominal geometry), fitted by the least squares
    (:class:`chairpilot.design.calibration.square.SquareCalibration`) and the result written to
    ``calibration.json``; the square is then driven again with the calibrated odometry.
    """
    from chairpilot.simulation.bsp import (bidirectional_square, check_plan, simulated_true_geometry,
                                write_runs_csv)

    from chairpilot.design.calibration.square import SquareCalibration, read_runs

    out = Path(out_dir)
    g0 = model.geometry
    check_plan(side=side, speed=speed, runs=runs, ts=model.ts, nominal=g0,
               v_max=model.limits.v_max, source=model.source)
    true = simulated_true_geometry(g0)
    before = bidirectional_square(true, g0, side=side, speed=speed, runs=runs, noise=noise,
                                  seed=seed, ts=model.ts)
    runs_path = out / "runs.csv"
    write_runs_csv(runs_path, before.runs, side=side, nominal=g0)
    fit = SquareCalibration(side=side, nominal=g0, source=str(runs_path)).fit(
        read_runs(runs_path))
    doc = fit.to_artefact(provenance={"runs": "runs.csv", "simulated_true_geometry":
                                      true.to_dict(), "noise": noise, "seed": seed})
    art_path = out / "calibration.json"
    art = dump_artefact(art_path, doc)
    calibrated = art.geometry(g0)
    after = bidirectional_square(true, calibrated, side=side, speed=speed, runs=runs,
                                 noise=noise, seed=seed + 1, ts=model.ts)
    return CalibrationExperiment(true, g0, calibrated, fit, art, before, after, side, speed,
                                 noise, runs_path, art_path)


def calibration_from_runs(model: ChairModel, out_dir: Path, runs_file: str | Path, *,
                          side: float | None = None, seed: int = 0, speed: float = 0.3,
                          max_runs: int = 5) -> CalibrationExperiment:
    """The calibration of a real chair from its measured runs (a runs CSV).

    The runs must have been driven with the model's nominal geometry and, when the file records
    them, on the square side ``side`` (:func:`chairpilot.design.calibration.square.runs_side`,
    :func:`chairpilot.design.calibration.square.check_runs_nominal`). The file is copied to ``runs.csv``, the fit
    written to ``calibration.json``. The true geometry of a real chair is unknown: the figures'
    squares are simulated (noise-free, up to ``max_runs`` per direction) on a chair with the
    fitted geometry, with nominal and with calibrated odometry -- a prediction, not a
    measurement.
    """
    from chairpilot.runtime.atomicfile import write_text_atomic
    from chairpilot.simulation.bsp import bidirectional_square

    from chairpilot.design.calibration.square import SquareCalibration, check_runs_nominal, read_runs_file, runs_side

    out = Path(out_dir)
    g0 = model.geometry
    rf = read_runs_file(runs_file)
    side = runs_side(rf, side)
    check_runs_nominal(rf, g0, nominal_source=model.source)
    fit = SquareCalibration(side=side, nominal=g0, source=str(runs_file)).fit(rf.runs)
    runs_path = out / "runs.csv"
    if Path(runs_file).resolve() != runs_path.resolve():
        write_text_atomic(runs_path, Path(runs_file).read_text())
    art_path = out / "calibration.json"
    art = dump_artefact(art_path, fit.to_artefact(provenance={
        "runs": "runs.csv", "runs_file": str(runs_file), "model_source": model.source,
        "model_sha256": model.sha256}))
    calibrated = art.geometry(g0)
    n = max(1, min(max_runs, *(sum(r.direction == d for r in rf.runs) for d in ("cw", "ccw"))))
    speed = min(speed, model.limits.v_max)
    before = bidirectional_square(calibrated, g0, side=side, speed=speed, runs=n, seed=seed,
                                  ts=model.ts)
    after = bidirectional_square(calibrated, calibrated, side=side, speed=speed, runs=n,
                                 seed=seed + 1, ts=model.ts)
    return CalibrationExperiment(calibrated, g0, calibrated, fit, art, before, after, side,
                                 speed, 0.0, runs_path, art_path, truth="fitted",
                                 measured=rf.runs)


# --------------------------------------------------------------------------- drive level

@dataclass(frozen=True)
class DriveExperiment:
    """Velocity-loop responses: nominal (``nominal[ctrl]`` (n, 2)) and the family envelope
    (``envelope[ctrl]`` = {min, median, max} (n, 2)), with per-controller scores."""

    t: np.ndarray
    target: np.ndarray
    nominal: dict
    envelope: dict
    scores: dict
    n_plants: int
    evaluation: dict = field(default_factory=dict)  # the training stage's evaluation tables, if any


def drive_targets(ts: float, *, v_step: float = 0.5, w_step: float = 0.5) -> np.ndarray:
    """A target sequence for both loops (n, 2): v and w steps up and down, overlapping."""
    t = ts * np.arange(int(round(12.0 / ts)))
    v = np.where((t >= 1.0) & (t < 7.0), v_step, 0.0)
    w = np.where((t >= 4.0) & (t < 10.0), w_step, 0.0)
    return np.column_stack([v, w])


def _drive_run(design: DriveDesign, plants, target: np.ndarray, controller: str) -> np.ndarray:
    """Closed velocity loops of a stack of plants (:func:`chairpilot.simulation.drive_loop.simulate_drive`,
    the sampled output measured), (N, n, 2)."""
    from chairpilot.runtime.drive import drive_coeffs
    from chairpilot.simulation.drive_loop import DriveLoop, simulate_drive
    from chairpilot.simulation.plant import SampledPlant

    sp = SampledPlant.stack(list(plants), design.ts, u_max=design.limits.u_max)
    run = simulate_drive(DriveLoop(drive_coeffs(design, controller), sp), target)
    return run.measured.transpose(1, 0, 2)


def _loop_scores(t: np.ndarray, target: np.ndarray, y: np.ndarray) -> dict:
    """IAE [unit s] per loop and the largest overshoot over the step [-], per loop
    (:func:`chairpilot.design.control.comfort.overshoot_pct`)."""
    from chairpilot.design.control.comfort import overshoot_pct

    dt = t[1] - t[0]
    iae = np.sum(np.abs(target - y), axis=-2) * dt  # (..., 2)
    over = []
    for j, (t_on, t_off) in enumerate(((1.0, 7.0), (4.0, 10.0))):
        m = (t >= t_on) & (t < t_off)
        lvl = target[m, j].max()
        # the one definition of overshoot (chairpilot.design.control.comfort), as a fraction
        over.append(overshoot_pct(y[..., m, j], lvl, axis=-1) / 100.0)
    return {"iae_v": iae[..., 0], "iae_w": iae[..., 1], "overshoot_v": over[0],
            "overshoot_w": over[1]}


def drive_experiment(design: DriveDesign, model: ChairModel, *, seed: int = 0,
                     quick: bool = False) -> DriveExperiment:
    """NN vs PID velocity loops on the nominal chair and over the uncertainty family."""
    from chairpilot.simulation.family import PlantFamily, family_plants

    target = drive_targets(design.ts)
    t = design.ts * np.arange(len(target))
    fam = PlantFamily(design.plant, model.uncertainty)
    nc, ns = ENVELOPE_QUICK if quick else ENVELOPE_FULL
    plants = family_plants(fam, n_corners=nc, n_samples=ns, seed=seed + 7)
    nominal, envelope, scores = {}, {}, {}
    for ctrl in ("nn", "pid"):
        nominal[ctrl] = _drive_run(design, [design.plant], target, ctrl)[0]
        fam_y = _drive_run(design, plants, target, ctrl)
        envelope[ctrl] = {"min": fam_y.min(axis=0), "median": np.median(fam_y, axis=0),
                          "max": fam_y.max(axis=0)}
        s_nom = _loop_scores(t, target, nominal[ctrl])
        s_fam = _loop_scores(t, target, fam_y)
        scores[ctrl] = {"nominal": {k: float(v) for k, v in s_nom.items()},
                        "family_worst": {k: float(np.max(v)) for k, v in s_fam.items()},
                        "family_median": {k: float(np.median(v)) for k, v in s_fam.items()}}
    return DriveExperiment(t, target, nominal, envelope, scores, len(plants),
                           _c_evaluation(design, model, seed=seed, quick=quick))


def _c_evaluation(design: DriveDesign, model: ChairModel, *, seed: int, quick: bool) -> dict:
    """The NN-vs-PID evaluation (:func:`chairpilot.design.control.evaluation.evaluate`: time-domain tests
    and stability margins over the family); an empty dict when unavailable."""
    if design.evaluation is not None:  # computed by the training stage of this run
        return design.evaluation.to_dict()
    try:
        from chairpilot.design.control.evaluation import evaluate
    except ImportError:
        return {}
    nc, ns = (16, 8) if quick else (64, 32)
    return evaluate(design, seed=seed, n_corners=nc, n_samples=ns)


# --------------------------------------------------------------------------- Monte Carlo

def montecarlo_experiment(design: DriveDesign, model: ChairModel, *, seed: int = 0,
                          quick: bool = False, sizes: tuple[int, int] | None = None,
                          trajectories: dict | None = None) -> dict:
    """Seeded Monte Carlo over the plant family: both tasks, both controllers (batched).

    ``sizes`` = (corners, samples) overrides the default sizes (:data:`MC_FULL`,
    :data:`MC_QUICK`); ``trajectories`` = {"square": ..., "door": ...} the default tasks.

    Returns ``{"n_plants", "n_corners", "n_samples", "time_s", "square": {ctrl: metrics},
    "door": {ctrl: metrics}}`` with (N,) arrays per metric (chairpilot.simulation.batch.BatchResult).
    """
    from chairpilot.simulation.family import PlantFamily, family_plants
    from chairpilot.runtime.trajectory import door_trajectory, square_trajectory

    from chairpilot.simulation.batch import simulate_batch

    nc, ns = sizes or (MC_QUICK if quick else MC_FULL)
    fam = PlantFamily(design.plant, model.uncertainty)
    plants = family_plants(fam, n_corners=nc, n_samples=ns, seed=seed)
    from chairpilot.simulation.plant import SampledPlant

    sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    wb = design.geometry.wheelbase
    trajs = trajectories or {"square": square_trajectory(limits=design.limits, wheelbase=wb),
                             "door": door_trajectory(limits=design.limits, wheelbase=wb,
                                         footprint=design.footprint)}
    out: dict = {"n_plants": len(plants), "n_corners": min(nc, 2 ** fam.n_params),
                 "n_samples": ns, "n_family_parameters": fam.n_params, "time_s": {}}
    for task, tr in trajs.items():
        out[task] = {}
        for ctrl in ("nn", "pid"):
            t0 = time.monotonic()
            res = simulate_batch(design, sp, tr, controller=ctrl, record_every=2)
            out["time_s"][f"{task}_{ctrl}"] = round(time.monotonic() - t0, 3)
            out[task][ctrl] = res.metrics
            out[task][ctrl + "_steps"] = res.steps
    return out


def summarise(values: np.ndarray) -> dict:
    """median, 95th percentile, max, mean of the finite values, and how many are not finite."""
    v = np.asarray(values, dtype=float)
    f = v[np.isfinite(v)]
    if f.size == 0:
        return {"median": None, "p95": None, "max": None, "mean": None, "n_nonfinite": int(v.size)}
    return {"median": float(np.median(f)), "p95": float(np.percentile(f, 95)),
            "max": float(f.max()), "min": float(f.min()), "mean": float(f.mean()),
            "n_nonfinite": int(v.size - f.size)}


# --------------------------------------------------------------------------- tracking

@dataclass(frozen=True)
class TrackingRun:
    """One path-following run through the runtime loop over the simulated chair.

    ``t`` (n,) loop time [s], ``ref_time`` (n,) trajectory time [s], ``pose`` (n, 3) the chair's
    TRUE pose, ``odometry`` (n, 3) what the odometry believed, ``cross_track`` (n,) distance of
    the true pose to the reference path [m] and ``signed_cross_track`` (n,) with the sign of the
    side (left positive), ``clearance`` (n,) footprint-to-door-frame distance near the wall
    (NaN elsewhere; door task only), ``metrics`` the chairpilot.runtime.metrics document and
    ``loop_stats`` the loop's counters and step timing.
    """

    path: str
    controller: str
    t: np.ndarray
    ref_time: np.ndarray
    pose: np.ndarray
    odometry: np.ndarray
    cross_track: np.ndarray
    signed_cross_track: np.ndarray
    clearance: np.ndarray | None
    metrics: dict
    loop_stats: dict


def tracking_run(design: DriveDesign, model: ChairModel, traj, *, controller: str = "nn",
                 true_geometry: Geometry | None = None, odometry_geometry: Geometry | None = None,
                 seed: int = 0) -> TrackingRun:
    """One run of ``traj`` through the code of ``chairpilot simulate``
    (:func:`chairpilot.simulation.harness.simulate_run`: chairpilot.runtime.loop over chairpilot.simulation.sim_chair, metrics on the
    true pose).

    Parameters
    ----------
    design : DriveDesign
        trained design; the simulated chair has its (nominal) plant.
    model : ChairModel
        the chair model (limits of the simulated chair).
    traj : chairpilot.runtime.trajectory.Trajectory
    controller : {"nn", "pid"}
    true_geometry : Geometry, optional
        the simulated chair's TRUE geometry (default: the design's nominal geometry).
    odometry_geometry : Geometry, optional
        the geometry the odometry uses (default: the design's nominal geometry).
    seed : int
        seed of the simulated chair.
    """
    from chairpilot.simulation.harness import simulate_run
    from chairpilot.simulation.sim_chair import SimChair
    from chairpilot.runtime.metrics import door_clearance, extended_path, point_to_polyline

    chair = SimChair(plant=design.plant, geometry=true_geometry or design.geometry,
                     ts=design.ts, limits=design.limits, seed=seed)
    run = simulate_run(design, traj, controller=controller, chair=chair,
                       odometry_geometry=odometry_geometry)
    recs = run.result.records
    q = run.truth[:, :3]
    odo = np.array([(r.x, r.y, r.theta) for r in recs])
    # as chairpilot.runtime.metrics (+ left of the path's direction, - right)
    signed = point_to_polyline(q[:, :2], extended_path(traj.path_xy), signed=True)
    dist = np.abs(signed)
    clearance = None
    if traj.door is not None:
        clearance = np.full(len(q), np.nan)
        near = np.abs(q[:, 0] - traj.door.wall_x) <= traj.footprint.length + 0.5
        if np.any(near):
            clearance[near] = door_clearance(q[near], traj.door, traj.footprint)
    m = run.metrics
    # the largest error while the reference moves (the rest is at the start and the stop)
    v_ref = np.interp(run.ref_time, traj.t, traj.v)
    moving = v_ref > 0.05
    m["max_cross_track_moving_m"] = float(np.max(dist[moving])) if np.any(moving) else 0.0
    stats = {k: m.get(k) for k in ("steps", "overruns", "io_errors", "step_us_median",
                                   "step_us_p99", "reasons", "final_state")}
    stats["fallback"] = bool(any(r.drive_fallback for r in recs))
    return TrackingRun(traj.name, controller, run.t, run.ref_time, q, odo, dist, signed,
                       clearance, m, stats)


def tracking_experiments(design: DriveDesign, model: ChairModel, *, seed: int = 0,
                         calibration: CalibrationExperiment | None = None) -> dict:
    """Square and door with NN and PID on the nominal chair, and on the chair with the true
    geometry of ``calibration`` (for the paper's chair (3.7)) before (nominal odometry) and
    after calibration (calibrated odometry).

    Returns ``{"trajectories": {"square", "door"}, "square": {ctrl: TrackingRun},
    "door": {ctrl: TrackingRun}, "calibration": {"before"|"after": {task: {ctrl: TrackingRun}}}}``
    (``"calibration"`` only with ``calibration``).
    """
    from chairpilot.runtime.trajectory import door_trajectory, square_trajectory

    wb = design.geometry.wheelbase
    trajs = {"square": square_trajectory(limits=design.limits, wheelbase=wb),
             "door": door_trajectory(limits=design.limits, wheelbase=wb,
                                         footprint=design.footprint)}
    out: dict = {"trajectories": trajs}
    for task, tr in trajs.items():
        out[task] = {c: tracking_run(design, model, tr, controller=c, seed=seed)
                     for c in ("nn", "pid")}
    if calibration is not None:
        odo = {"before": None, "after": calibration.calibrated}
        out["calibration"] = {
            phase: {task: {c: tracking_run(design, model, tr, controller=c, seed=seed,
                                           true_geometry=calibration.true,
                                           odometry_geometry=g)
                           for c in ("nn", "pid")} for task, tr in trajs.items()}
            for phase, g in odo.items()}
    return out


# --------------------------------------------------------------------------- trackers

#: the reference tasks of the tracker comparison (the quick report: the door only)
TRACKER_TASKS = ("square", "door", "s_route")


def s_route(design: DriveDesign):
    """The S-route: a sine of two 1.5 m bends over 16 m, given as waypoints 2 m apart and
    followed as a curvature-continuous reference at the design's path speed."""
    from chairpilot.runtime.trajectory import waypoint_trajectory

    x = np.linspace(0.0, 16.0, 9)
    pts = np.column_stack([x, 1.5 * np.sin(2.0 * np.pi * x / 16.0)])
    return waypoint_trajectory(pts, limits=design.limits, wheelbase=design.geometry.wheelbase,
                               name="s_route")


class CpuTimedSolve:
    """A solve that also records its CPU time [ms] (this thread's: what the solve costs,
    whatever else the machine runs)."""

    def __init__(self, solve):
        self.solve, self.ms = solve, []

    def __call__(self, *args):
        t = time.thread_time()
        try:
            return self.solve(*args)
        finally:
            self.ms.append(1e3 * (time.thread_time() - t))


def tracker_comparison(design: DriveDesign, *, quick: bool = False) -> dict:
    """Kanayama's law (the design's gains) and the NMPC tracker (numpy, its drive-level lag
    fitted to the loops it runs on, :func:`chairpilot.design.control.nmpc.nmpc_params`) on the
    reference tasks (:data:`TRACKER_TASKS`) with the NN and the PID drive controllers (the quick
    report: the door with the PID), each through the runtime loop over the nominal simulated
    chair in lock-step (the solve's time budget is not enforced: the solve times are measured,
    not allowed to change the run).

    Returns ``{"horizon", "qp_iterations", "budget_ms", "tasks": {task: {controller:
    {"kanayama"|"nmpc": {max_cross_track_m, min_door_clearance_m, final_position_error_m,
    jerk_v_mps3, jerk_w_radps3, completed, tracker_fallbacks, solve_cpu_ms_median,
    solve_cpu_ms_max, tracker_solve_ms_median, tracker_solve_ms_max}}}}}`` (jerks: the largest
    of the true speeds' while the path is followed,
    :meth:`chairpilot.simulation.harness.SimulationRun.path_jerk`).
    """
    from chairpilot.design.control.nmpc import nmpc_params
    from chairpilot.runtime.nmpc import NmpcTracker, nmpc_solve
    from chairpilot.runtime.trajectory import door_trajectory, square_trajectory
    from chairpilot.simulation.harness import simulate_run

    controllers = ("pid",) if quick else ("nn", "pid")
    params = {c: nmpc_params(design, controller=c) for c in controllers}
    wb = design.geometry.wheelbase
    make = {"square": lambda: square_trajectory(limits=design.limits, wheelbase=wb),
            "door": lambda: door_trajectory(limits=design.limits, wheelbase=wb,
                                            footprint=design.footprint),
            "s_route": lambda: s_route(design)}
    tasks: dict = {}
    for task in (("door",) if quick else TRACKER_TASKS):
        traj = make[task]()
        tasks[task] = {}
        for ctrl in controllers:
            tasks[task][ctrl] = {}
            for tracker in ("kanayama", "nmpc"):
                timed = CpuTimedSolve(nmpc_solve)
                strategy = (NmpcTracker(params[ctrl], solve=timed, enforce_budget=False)
                            if tracker == "nmpc" else None)
                run = simulate_run(design, traj, controller=ctrl, tracker_strategy=strategy)
                tasks[task][ctrl][tracker] = _tracker_figures(run, timed.ms)
    p = params[controllers[0]]
    return {"horizon": p.horizon, "qp_iterations": p.solver.qp_iterations,
            "budget_ms": p.solver.budget_ms, "tasks": tasks}


def _tracker_figures(run, cpu_ms: list) -> dict:
    m = run.metrics
    jv, jw = run.path_jerk()
    cpu = np.asarray(cpu_ms, float)
    return {"max_cross_track_m": m["max_cross_track_m"],
            "min_door_clearance_m": m.get("min_door_clearance_m"),
            "final_position_error_m": m["final_position_error_m"],
            "jerk_v_mps3": jv, "jerk_w_radps3": jw, "completed": bool(m["completed"]),
            "tracker_fallbacks": m.get("tracker_fallbacks", 0),
            "solve_cpu_ms_median": float(np.median(cpu)) if cpu.size else None,
            "solve_cpu_ms_max": float(np.max(cpu)) if cpu.size else None,
            "tracker_solve_ms_median": m.get("tracker_solve_ms_median"),
            "tracker_solve_ms_max": m.get("tracker_solve_ms_max")}
