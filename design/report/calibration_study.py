"""The calibration-from-driving study of the design report (``chairpilot report``).

What :class:`chairpilot.design.calibration.driving.DriveCalibration` is worth, measured on held-out data: each
dataset's segments (re-anchored at the ground truth at their start, :data:`SEGMENT_S` long) are
predicted by a geometry fitted WITHOUT them, and their end-position errors are compared with
those of the nominal geometry -- the residuals per segment before and after.

* When the real recordings are on this machine (:data:`RECORDINGS`, the optiodom motion-capture
  logs of a small differential-drive robot: 21 datasets of squares and circles, June and
  December 2020; see their README), each dataset is predicted by the geometry fitted on the
  other datasets of its group (same day and path type: the geometry drifts between sessions
  and differs between path types), and compared with the parameters the recordings' workbooks
  publish for that very dataset (UMBmark, Jung & Chung for the squares, OptiOdom: fitted on
  the runs they are tested on). ``quick`` holds out the datasets of :data:`QUICK_GROUPS` only.
  ``benchmarks/bench_drive_calibration.py`` prints the same comparison and more.
* Otherwise the logs come from the simulated chair: the report's design drives the square and
  the door (PID pair) on a chair whose TRUE geometry differs from the nominal one
  (:func:`chairpilot.simulation.bsp.simulated_true_geometry`, with wheel slip), ``simulate --log`` style
  (:func:`chairpilot.simulation.harness.simulate_run`, the log read back by ``calibrate --logs``'s
  reader); each log is predicted by the geometry fitted on the others, and the fit on all of
  them is checked against the truth.

Example
-------
>>> study = recordings_study(quick=True)          # doctest: +SKIP
>>> study.rms_m("nominal") > study.rms_m("calibrated")   # doctest: +SKIP
True
"""

from __future__ import annotations

import csv
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chairpilot.runtime.model import Geometry

from chairpilot.design.calibration.driving import (DriveCalibration, DriveLog, load_log_model, read_drive_log,
                                segment_end_errors)

__all__ = ["RECORDINGS", "PUBLISHED", "QUICK_GROUPS", "SEGMENT_S", "HeldOut", "DrivingStudy",
           "published_parameters",
           "recordings_present", "recordings_study", "simulated_study", "driving_study"]

#: the optiodom motion-capture recordings, shipped with the tests (MIT; see their README); an
#: installed package without the tests falls back to simulated logs
RECORDINGS = Path(__file__).resolve().parents[2] / "tests" / "data" / "optiodom-logs"
#: (key in published_parameters.csv, label) of the published calibrations
PUBLISHED = (("umbmark", "UMBmark"), ("jung-chung", "Jung & Chung"), ("optiodom", "OptiOdom"))
#: the groups of datasets held out by a quick study of the recordings
QUICK_GROUPS = ("2020-12-23 square",)
#: [s] segment length (the ``calibrate --logs`` default)
SEGMENT_S = 10.0
#: the start of the fit on the recordings (the robot's design values)
_RECORDINGS_START = (0.084, 0.084, 0.2)
#: simulated logs: (square runs, door runs) and the wheel slip of the simulated chair
SIMULATED_RUNS = {False: (3, 3), True: (1, 1)}
SIMULATED_SLIP = 0.002


@dataclass(frozen=True)
class HeldOut:
    """One held-out dataset (or log): its segments' end-position errors [m] per method and the
    geometry each method used."""

    name: str
    group: str
    errors: dict[str, np.ndarray]
    geometries: dict[str, Geometry]

    @property
    def n_segments(self) -> int:
        return int(len(self.errors["nominal"]))


@dataclass(frozen=True)
class DrivingStudy:
    """The held-out comparison (see the module docstring).

    Attributes
    ----------
    source : ``"recordings"`` or ``"simulated"``
    where : the data, in words (HTML-safe text)
    methods : (key, label) of each compared geometry, in column order; ``nominal`` first and
        ``calibrated`` (ours, fitted without the held-out data) last
    held_out : the held-out datasets (or logs)
    true : the simulated chair's true geometry (None for the recordings)
    fit : the fit on every log (simulated: geometry_ and std_ against the truth), or None
    segment_s : segment length [s]
    time_s : wall-clock time of the study [s]
    """

    source: str
    where: str
    methods: tuple[tuple[str, str], ...]
    held_out: tuple[HeldOut, ...]
    true: Geometry | None
    fit: DriveCalibration | None
    segment_s: float
    time_s: float

    def errors(self, method: str, names: list[str] | None = None) -> np.ndarray:
        """End-position errors [m] of ``method`` over the held-out datasets ``names`` (all)."""
        parts = [h.errors[method] for h in self.held_out
                 if (names is None or h.name in names) and method in h.errors]
        return np.concatenate(parts) if parts else np.zeros(0)

    def rms_m(self, method: str, names: list[str] | None = None) -> float:
        """RMS end-position error [m] of ``method``; NaN unless every dataset has it."""
        have = [h for h in self.held_out if names is None or h.name in names]
        if not have or any(method not in h.errors for h in have):
            return math.nan
        e = self.errors(method, names)
        return math.sqrt(float(np.mean(np.square(e)))) if len(e) else math.nan

    def groups(self) -> dict[str, list[str]]:
        """Group label -> the names of its held-out datasets, in order."""
        out: dict[str, list[str]] = {}
        for h in self.held_out:
            out.setdefault(h.group, []).append(h.name)
        return out


def recordings_present(root: Path | None = None) -> bool:
    """The recordings (with their published parameters) are on this machine."""
    root = RECORDINGS if root is None else Path(root)
    return (root / "published_parameters.csv").is_file() and (root / "square").is_dir()


def _day(dataset_id: str) -> str:
    """The recording day (ISO date) of a dataset id ddmmyyyyHHMM."""
    return f"{dataset_id[4:8]}-{dataset_id[2:4]}-{dataset_id[0:2]}"


def _datasets(root: Path, groups: tuple[str, ...] | None
              ) -> list[tuple[str, str, Geometry, tuple[DriveLog, ...]]]:
    """(name, group, nominal geometry, runs) of every dataset (of ``groups`` only, if given)."""
    out = []
    for kind in ("square", "circular"):
        for d in sorted(p for p in (root / kind).iterdir() if p.is_dir()):
            group = f"{_day(d.name)} {kind}"
            if groups is not None and group not in groups:
                continue
            logs = tuple(read_drive_log(f) for f in sorted(d.glob(f"{d.name}_run-*.csv")))
            out.append((f"{kind}/{d.name}", group, load_log_model(d / f"{d.name}.toml"), logs))
    return out


def published_parameters(root: Path, encoder: Geometry) -> dict[tuple[str, str], Geometry]:
    """(method, dataset name) -> the published geometry (the workbooks' main results)."""
    out = {}
    with open(root / "published_parameters.csv", newline="") as f:
        for r in csv.DictReader(f):
            if r["variant"] == "main":
                out[(r["method"], f"{r['type']}/{r['id']}")] = Geometry(
                    float(r["dR"]), float(r["dL"]), float(r["b"]), encoder.ticks_per_rev,
                    encoder.counter_bits)
    return out


def _fold_geometry(fold: dict, encoder: Geometry) -> Geometry:
    return Geometry(fold["d_right"], fold["d_left"], fold["wheelbase"], encoder.ticks_per_rev,
                    encoder.counter_bits)


def recordings_study(root: Path | None = None, *, quick: bool = False,
                     segment: float = SEGMENT_S) -> DrivingStudy:
    """Leave one dataset out on the real recordings (see the module docstring)."""
    t0 = time.perf_counter()
    root = RECORDINGS if root is None else Path(root)
    data = _datasets(root, QUICK_GROUPS if quick else None)
    encoder = data[0][2]
    start = Geometry(*_RECORDINGS_START, encoder.ticks_per_rev, encoder.counter_bits)
    pub = published_parameters(root, encoder)
    by_group: dict[str, list[int]] = {}
    for i, (_, group, _, _) in enumerate(data):
        by_group.setdefault(group, []).append(i)
    fitted: dict[str, Geometry] = {}
    for members in by_group.values():
        logs = [log for i in members for log in data[i][3]]
        labels = [data[i][0] for i in members for _ in data[i][3]]
        held = DriveCalibration(nominal=start, segment=segment).cross_validate(logs,
                                                                             groups=labels)
        for fold in held["folds"]:
            fitted[fold["group"]] = _fold_geometry(fold, encoder)
    out = []
    for name, group, nominal, dataset_logs in data:
        geos = {"nominal": nominal}
        geos.update({key: pub[(key, name)] for key, _ in PUBLISHED if (key, name) in pub})
        if name in fitted:
            geos["calibrated"] = fitted[name]
        errs = {k: segment_end_errors(g, dataset_logs, segment=segment)
                for k, g in geos.items()}
        out.append(HeldOut(name, group, errs, geos))
    n_runs = sum(len(d[3]) for d in data)
    where = (f"the real recordings <code>{root.name}</code> ({len(data)} datasets, {n_runs} "
             "runs of a small differential-drive robot with raw wheel ticks and "
             "motion-capture ground truth; not this report's chair"
             + (f"; quick: the datasets of {', '.join(QUICK_GROUPS)} only" if quick else "")
             + ")")
    return DrivingStudy("recordings", where,
                        (("nominal", "nominal"), *PUBLISHED, ("calibrated", "chairpilot")),
                        tuple(out), None, None, float(segment),
                        round(time.perf_counter() - t0, 3))


def simulated_study(design, out_dir: str | Path, *, seed: int = 0, quick: bool = False,
                    segment: float = SEGMENT_S) -> DrivingStudy:
    """Leave one log out on logs of the simulated chair (see the module docstring); the logs
    are written under ``out_dir/drive_logs/``."""
    from chairpilot.simulation.bsp import simulated_true_geometry
    from chairpilot.simulation.harness import simulate_run
    from chairpilot.simulation.sim_chair import SimChair

    t0 = time.perf_counter()
    nominal = design.geometry if design.nominal_geometry is None else design.nominal_geometry
    true = simulated_true_geometry(nominal)
    d = Path(out_dir) / "drive_logs"
    d.mkdir(parents=True, exist_ok=True)
    n_square, n_door = SIMULATED_RUNS[bool(quick)]
    paths: list[Path] = []
    for k, task in enumerate(["square"] * n_square + ["door"] * n_door):
        chair = SimChair(plant=design.plant, geometry=true, ts=design.ts, limits=design.limits,
                         seed=seed + k, slip=SIMULATED_SLIP)  # at the origin, as both paths
        log = d / f"{task}_{k + 1:02d}.csv"
        simulate_run(design, task, controller="pid", chair=chair, log=str(log),
                     odometry_geometry=nominal, keep_records=False)
        paths.append(log)
    logs = [read_drive_log(p) for p in paths]
    cal = DriveCalibration(nominal=nominal, segment=segment, source="simulated logs")
    cal.fit(logs)
    names = [p.name for p in paths]
    held = cal.cross_validate(logs, groups=names)
    fold_geo = {f["group"]: _fold_geometry(f, nominal) for f in held["folds"]}
    out = []
    for name, drive_log in zip(names, logs):
        geos = {"nominal": nominal, "true": true}
        if name in fold_geo:
            geos["calibrated"] = fold_geo[name]
        errs = {k: segment_end_errors(g, [drive_log], segment=segment, encoder=nominal)
                for k, g in geos.items()}
        out.append(HeldOut(name, name.split("_")[0], errs, geos))
    where = (f"logs of the simulated chair ({n_square} squares and {n_door} door passes by the "
             "PID pair, <code>simulate --log</code>; its true geometry differs from the nominal "
             f"one, wheel slip {SIMULATED_SLIP:g}; the recordings <code>{RECORDINGS.name}</code> "
             "are not on this machine)")
    return DrivingStudy("simulated", where,
                        (("nominal", "nominal"), ("true", "simulated true"),
                         ("calibrated", "chairpilot")),
                        tuple(out), true, cal, float(segment),
                        round(time.perf_counter() - t0, 3))


def driving_study(design, out_dir: str | Path, *, seed: int = 0, quick: bool = False
                  ) -> DrivingStudy:
    """The recordings' study when they are present (:func:`recordings_present`), else the
    simulated chair's."""
    if recordings_present():
        return recordings_study(quick=quick)
    return simulated_study(design, out_dir, seed=seed, quick=quick)
