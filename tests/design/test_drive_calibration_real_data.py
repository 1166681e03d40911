"""Calibration from driving logs on the real optiodom recordings (tests/data/optiodom-logs).

98 runs of one small differential-drive robot with motion-capture ground truth, read in place.
The held-out test: each dataset is predicted by the geometry fitted on the other datasets of its
recording day and path type (the geometry drifts between sessions and differs between turning on
the spot and driving circles), in 10 s segments re-anchored at the ground truth, against the
nominal geometry and the parameters the recordings' workbooks publish for that very dataset
(benchmarks/bench_drive_calibration.py prints the whole table).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.calibration.driving import (DriveCalibration, load_log_model, read_drive_log,
                                      segment_end_errors)
from chairpilot.runtime.model import Geometry

ROOT = Path(__file__).resolve().parents[2]
LOGS_DIR = ROOT / "tests" / "data" / "optiodom-logs"


@pytest.fixture(scope="module")
def logs_dir() -> Path:
    assert (LOGS_DIR / "runs.csv").is_file(), "tests/data/optiodom-logs is missing"
    return LOGS_DIR


@pytest.fixture(scope="module")
def datasets(logs_dir):
    """name -> (model geometry, logs), name = type/id."""
    out = {}
    for kind in ("square", "circular"):
        for d in sorted(p for p in (logs_dir / kind).iterdir() if p.is_dir()):
            out[f"{kind}/{d.name}"] = (load_log_model(d / f"{d.name}.toml"),
                                       [read_drive_log(f) for f in
                                        sorted(d.glob(f"{d.name}_run-*.csv"))])
    return out


@pytest.fixture(scope="module")
def runs_table(logs_dir):
    with open(logs_dir / "runs.csv", newline="") as f:
        return {(f"{r['type']}/{r['id']}", int(r["run"])): r for r in csv.DictReader(f)}


def group(name: str) -> str:
    """Recording day and path type of a dataset (ids are ddmmyyyyHHMM)."""
    kind, ident = name.split("/")
    return f"{ident[:8]} {kind}"


def test_every_log_and_model_file_reads(datasets, runs_table):
    assert len(datasets) == 21 and sum(len(logs) for _, logs in datasets.values()) == 98
    for name, (nominal, logs) in datasets.items():
        assert nominal.ticks_per_rev == 2796.8 and nominal.counter_bits == 32
        for i, log in enumerate(logs, start=1):
            row = runs_table[(name, i)]
            assert len(log.t) == int(row["rows"]), (name, i)
            assert int(log.has_gt.sum()) == int(row["rows_with_gt"]), (name, i)


def test_the_nominal_end_errors_of_the_validation_table(datasets, runs_table):
    """Nominal odometry from the first to the last row with ground truth (one segment per run)
    reproduces the end errors of runs.csv (exact arcs), 0.01 mm."""
    for name, (nominal, logs) in datasets.items():
        for i, log in enumerate(logs, start=1):
            rows = np.flatnonzero(log.has_gt)
            span = float(log.t[rows[-1]] - log.t[rows[0]])
            err = segment_end_errors(nominal, [log], segment=span)
            assert len(err) == 1
            assert 1e3 * err[0] == pytest.approx(float(runs_table[(name, i)]
                                                       ["nominal_end_error_mm"]), abs=0.01)


def published(logs_dir) -> dict[tuple[str, str], Geometry]:
    with open(logs_dir / "published_parameters.csv", newline="") as f:
        return {(r["method"], f"{r['type']}/{r['id']}"): Geometry(
            float(r["dR"]), float(r["dL"]), float(r["b"]), 2796.8, 32)
            for r in csv.DictReader(f) if r["variant"] == "main"}


def rms_mm(errors) -> float:
    e = np.concatenate(list(errors))
    return 1e3 * math.sqrt(float(np.mean(e * e)))


def test_held_out_datasets_beat_the_published_parameters(datasets, logs_dir):
    """Leave one dataset out within its day and path type: over all 892 held-out segments the
    RMS end-position error is below the published OptiOdom parameters' (fitted on the held-out
    dataset itself) and at most half the nominal geometry's; below the nominal in every group
    and below OptiOdom in at least 19 of the 21 datasets (the benchmark measures 20: on the slow
    June squares every geometry is within the timing noise floor). Every fit finds the same
    robot (mean diameter 0.0836-0.0839 m, the straight-stretch scale of the ground truth)
    whatever nominal values its datasets were driven with."""
    pub = published(logs_dir)
    base = Geometry(0.084, 0.084, 0.2, 2796.8, 32)
    groups: dict[str, list[str]] = {}
    for name in datasets:
        groups.setdefault(group(name), []).append(name)
    ours, nominal, optiodom = {}, {}, {}
    for members in groups.values():
        logs = [log for n in members for log in datasets[n][1]]
        labels = [n for n in members for _ in datasets[n][1]]
        cal = DriveCalibration(nominal=base)
        held = cal.cross_validate(logs, groups=labels)
        assert [f["group"] for f in held["folds"]] == members
        for fold in held["folds"]:
            name = fold["group"]
            g = Geometry(fold["d_right"], fold["d_left"], fold["wheelbase"], 2796.8, 32)
            assert 0.0836 < 0.5 * (g.d_right + g.d_left) < 0.0839, name
            ours[name] = segment_end_errors(g, datasets[name][1])
            nominal[name] = segment_end_errors(datasets[name][0], datasets[name][1])
            optiodom[name] = segment_end_errors(pub[("optiodom", name)], datasets[name][1])
            assert len(ours[name]) == fold["n_segments"]
    assert sum(len(e) for e in ours.values()) == 892
    for members in groups.values():
        assert rms_mm(ours[n] for n in members) < rms_mm(nominal[n] for n in members)
    better = [n for n in ours if rms_mm([ours[n]]) < rms_mm([optiodom[n]])]
    assert len(better) >= 19, sorted(set(ours) - set(better))
    total = {k: rms_mm(v.values()) for k, v in
             (("ours", ours), ("nominal", nominal), ("optiodom", optiodom))}
    print({k: round(v, 2) for k, v in total.items()})
    assert total["ours"] < total["optiodom"]
    assert total["ours"] <= 0.5 * total["nominal"]


def test_a_session_calibrates_with_few_down_weighted_segments(datasets):
    """The December squares (four datasets, 112 segments): the fit reports the segments it
    down-weights -- a few, each named by its log and time -- and a held-out error of about half
    the nominal one."""
    logs = [log for name, (_, ls) in datasets.items() if group(name) == "23122020 square"
            for log in ls]
    cal = DriveCalibration(nominal=datasets["square/231220200040"][0]).fit(logs)
    assert len(cal.segments_) == 112
    assert 0 < len(cal.down_weighted_) < 0.1 * len(cal.segments_)
    for item in cal.down_weighted_:
        assert item["log"].endswith(".csv") and 0 < item["weight"] < 1
        assert item["t_end"] - item["t_start"] >= 10.0
    held = cal.cross_validate()
    assert held["split"] == "10 folds of logs" and held["n_segments"] == 112
    assert held["calibrated_rms_m"] < 0.65 * held["nominal_rms_m"]
    assert cal.std_["wheelbase"] < 3e-4 and cal.std_["d_right"] < 5e-5
