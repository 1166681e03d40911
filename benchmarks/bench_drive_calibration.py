"""Benchmark: calibration from driving logs on the optiodom motion-capture recordings.

The recordings (tests/data/optiodom-logs, see its README) are 98 runs in 21 datasets of one
small differential-drive robot: UMBmark squares and circles, in June and December 2020. Each
held-out dataset is predicted by a geometry fitted on the OTHER datasets of its group, in
segments of 10 s re-anchored at the ground truth (:class:`chairpilot.design.calibration.driving
.DriveCalibration`, default settings), and compared by the RMS end-position error of its
segments with

* nominal: the dataset's own model file (four datasets were driven with deliberately wrong
  values, 0.205 m / 0.085 m);
* UMBmark, Jung & Chung (squares only) and OptiOdom: the parameters the recordings' own
  workbooks publish FOR THAT DATASET, i.e. fitted on the very runs they are tested on here.

The grouping (printed second): the geometry drifts between sessions and differs between the path
types of one session (on 23 December the squares give b = 0.2013 m and the circles 0.2036 m:
turning on the spot and driving a 0.85 m circle load the tyres differently), so a dataset is
predicted from the other datasets of its own day and path type. The comparison with grouping by
day only and with no grouping measures that choice; the last table compares the position
residual (the default) with the whole-pose residual.

    .venv/bin/python benchmarks/bench_drive_calibration.py [--data DIR] [--segment 10] [--quick]
"""

from __future__ import annotations

import argparse
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from chairpilot.design.calibration.driving import (DriveCalibration, DriveLog, load_log_model, read_drive_log,
                                      segment_end_errors)
from chairpilot.design.report.calibration_study import published_parameters
from chairpilot.runtime.model import Geometry

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "optiodom-logs"
METHODS = (("umbmark", "UMBmark"), ("jung-chung", "Jung&Chung"), ("optiodom", "OptiOdom"))


@dataclass(frozen=True)
class Dataset:
    """One dataset: path type, id, its model file's geometry and its runs."""

    kind: str
    id: str
    nominal: Geometry
    logs: tuple[DriveLog, ...]

    @property
    def name(self) -> str:
        return f"{self.kind}/{self.id}"

    @property
    def day(self) -> str:
        """The recording day (ISO date) from the id ddmmyyyyHHMM."""
        return f"{self.id[4:8]}-{self.id[2:4]}-{self.id[0:2]}"


def load_datasets(root: Path) -> list[Dataset]:
    out = []
    for kind in ("square", "circular"):
        for d in sorted(p for p in (root / kind).iterdir() if p.is_dir()):
            logs = tuple(read_drive_log(f) for f in sorted(d.glob(f"{d.name}_run-*.csv")))
            out.append(Dataset(kind, d.name, load_log_model(d / f"{d.name}.toml"), logs))
    return out


def leave_one_dataset_out(datasets: list[Dataset], group_of, *, segment: float,
                          residual: str = "position") -> dict[str, tuple[np.ndarray, Geometry]]:
    """Per dataset: the end-position errors [m] of its segments with the geometry fitted on the
    other datasets of its group, and that geometry."""
    base = datasets[0].nominal
    nominal = Geometry(0.084, 0.084, 0.2, base.ticks_per_rev, base.counter_bits)
    groups: dict[str, list[Dataset]] = {}
    for ds in datasets:
        groups.setdefault(group_of(ds), []).append(ds)
    out = {}
    for members in groups.values():
        logs = [log for ds in members for log in ds.logs]
        labels = [ds.name for ds in members for _ in ds.logs]
        cal = DriveCalibration(nominal=nominal, segment=segment, residual=residual)
        held = cal.cross_validate(logs, groups=labels)
        for fold in held["folds"]:
            ds = next(d for d in members if d.name == fold["group"])
            g = Geometry(fold["d_right"], fold["d_left"], fold["wheelbase"], base.ticks_per_rev,
                         base.counter_bits)
            out[ds.name] = (segment_end_errors(g, ds.logs, segment=segment), g)
    return out


def rms_mm(e: np.ndarray) -> float:
    return 1e3 * math.sqrt(float(np.mean(np.square(e)))) if len(e) else math.nan


def group_day_and_type(ds: Dataset) -> str:
    return f"{ds.day} {ds.kind}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--segment", type=float, default=10.0, help="segment length [s]")
    ap.add_argument("--quick", action="store_true", help="the main table only")
    a = ap.parse_args()
    if not (a.data / "published_parameters.csv").is_file():
        print(f"{a.data}: the optiodom-logs recordings are not on this machine; nothing to "
              "measure (--data DIR)")
        return
    t0, c0 = time.perf_counter(), time.process_time()
    datasets = load_datasets(a.data)
    pub = published_parameters(a.data, datasets[0].nominal)
    ours = leave_one_dataset_out(datasets, group_day_and_type, segment=a.segment)
    cols = ("nominal", *(label for _, label in METHODS), "ours")
    errs: dict[str, dict[str, np.ndarray]] = {c: {} for c in cols}
    for ds in datasets:
        errs["nominal"][ds.name] = segment_end_errors(ds.nominal, ds.logs, segment=a.segment)
        for key, label in METHODS:
            if (key, ds.name) in pub:
                errs[label][ds.name] = segment_end_errors(pub[(key, ds.name)], ds.logs,
                                                          segment=a.segment)
        errs["ours"][ds.name] = ours[ds.name][0]

    print(f"RMS end-position error [mm] of {a.segment:g} s segments re-anchored at the ground "
          "truth; ours: fitted on the other datasets of the same day and path type")
    head = f"{'held-out dataset':<24}{'segs':>6}" + "".join(f"{c:>12}" for c in cols)
    print(head + f"{'ours/nominal':>14}   fitted d_right, d_left, wheelbase [m]")

    def row(label: str, names: list[str]) -> str:
        n = sum(len(errs["nominal"][k]) for k in names)
        cells = []
        for c in cols:
            have = [k for k in names if k in errs[c]]
            cells.append(f"{rms_mm(np.concatenate([errs[c][k] for k in have])):>12.2f}"
                         if len(have) == len(names) else f"{'-':>12}")
        ratio = (rms_mm(np.concatenate([errs["ours"][k] for k in names]))
                 / rms_mm(np.concatenate([errs["nominal"][k] for k in names])))
        return f"{label:<24}{n:>6}" + "".join(cells) + f"{ratio:>14.2f}"

    groups: dict[str, list[str]] = {}
    for ds in datasets:
        g = ours[ds.name][1]
        print(row(ds.name, [ds.name]) + f"   {g.d_right:.5f} {g.d_left:.5f} {g.wheelbase:.5f}")
        groups.setdefault(group_day_and_type(ds), []).append(ds.name)
    for label, names in groups.items():
        print(row(label, names))
    every = [ds.name for ds in datasets]
    squares = [ds.name for ds in datasets if ds.kind == "square"]
    print(row("squares", squares))
    print(row("overall", every))
    total = {c: rms_mm(np.concatenate([errs[c][k] for k in every])) for c in
             ("nominal", "OptiOdom", "ours")}
    met = total["ours"] < total["OptiOdom"] and total["ours"] <= 0.5 * total["nominal"]
    print(f"target (overall: below OptiOdom's {total['OptiOdom']:.2f} mm and at most half the "
          f"nominal {total['nominal']:.2f} mm): ours {total['ours']:.2f} mm -> "
          f"{'met' if met else 'NOT met'}")
    better = [k for k in every if rms_mm(errs["ours"][k]) < rms_mm(errs["OptiOdom"][k])]
    half = [k for k in every if rms_mm(errs["ours"][k]) <= 0.5 * rms_mm(errs["nominal"][k])]
    print(f"per dataset: below OptiOdom in {len(better)} of {len(every)}, at most half the "
          f"nominal in {len(half)} of {len(every)}")
    if not a.quick:
        print("\ngrouping of the training datasets (overall RMS over all held-out datasets [mm])")
        for label, fn in (("same day and path type (used)", group_day_and_type),
                          ("same session (month)", lambda ds: ds.day[:7]),
                          ("all datasets", lambda ds: "all")):
            e = ours if fn is group_day_and_type else leave_one_dataset_out(
                datasets, fn, segment=a.segment)
            print(f"  {label:<32}{rms_mm(np.concatenate([e[k][0] for k in every])):>8.2f}")
        print("residual compared at the segment ends (same day and path type) [mm]")
        for residual in ("position", "pose"):
            e = ours if residual == "position" else leave_one_dataset_out(
                datasets, group_day_and_type, segment=a.segment, residual=residual)
            print(f"  {residual:<32}{rms_mm(np.concatenate([e[k][0] for k in every])):>8.2f}")
    print(f"({time.perf_counter() - t0:.1f} s, {time.process_time() - c0:.1f} s of CPU)")


if __name__ == "__main__":
    main()
