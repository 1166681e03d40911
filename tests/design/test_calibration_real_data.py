"""Calibration on the real optiodom UMBmark recordings (tests/data/optiodom-umbmark).

Each dataset is read in place (never copied). The ``*_runs.csv`` files reproduce the closed form
of ``datasets.csv``; the ``*_runs_odo.csv`` variant (with the odometry's own end point, which
the README says a calibration should fit) is calibrated with the least-squares fit.
"""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from chairpilot.design.calibration.square import SquareCalibration, closed_form, predict_return, read_runs
from chairpilot.design.errors import CalibrationError
from chairpilot.runtime.model import Geometry


def datasets(umbmark_dir):
    with open(umbmark_dir / "datasets.csv", newline="") as f:
        return list(csv.DictReader(f))


def published_umbmark(umbmark_dir):
    with open(umbmark_dir / "reference_values.csv", newline="") as f:
        return {r["id"]: r for r in csv.DictReader(f)
                if r["method"] == "umbmark" and "data.xlsx" in r["source"]}


def nominal_of(row) -> Geometry:
    return Geometry(float(row["dR0"]), float(row["dL0"]), float(row["b0"]))


def test_closed_form_reproduces_datasets_csv(umbmark_dir):
    pairs = (("wheelbase", "b_actual"), ("d_left", "dL"), ("d_right", "dR"), ("Ed", "Ed"),
             ("R", "R"), ("x_cw", "x_cw"), ("y_ccw", "y_ccw"))
    rows = datasets(umbmark_dir)
    assert len(rows) == 8
    for row in rows:
        cf = closed_form(read_runs(umbmark_dir / f"{row['id']}_runs.csv"), nominal_of(row),
                         side=float(row["L"]))
        for ours, theirs in pairs:
            assert cf[ours] == pytest.approx(float(row[theirs]), rel=2e-9), (row["id"], ours)
        for ours, theirs in (("alpha", "alpha_deg"), ("beta", "beta_deg"),
                             ("alpha_y", "alpha_y_deg"), ("beta_y", "beta_y_deg")):
            assert math.degrees(cf[ours]) == pytest.approx(float(row[theirs]), rel=2e-9)


def test_every_dataset_calibrates_close_to_the_published_wheelbase(umbmark_dir):
    pub = published_umbmark(umbmark_dir)
    worst = 0.0
    for row in datasets(umbmark_dir):
        runs = read_runs(umbmark_dir / f"{row['id']}_runs_odo.csv")
        cal = SquareCalibration(side=float(row["L"]), nominal=nominal_of(row),
                                source=row["id"]).fit(runs)
        g = cal.geometry_
        diff = abs(g.wheelbase - float(pub[row["id"]]["b_final"]))
        worst = max(worst, diff)
        assert diff < 0.4e-3, row["id"]
        # mean diameter kept at nominal; the fitted asymmetry has the published sign
        assert g.d_right + g.d_left == pytest.approx(float(row["dR0"]) + float(row["dL0"]))
        assert (g.d_right < g.d_left) == (float(pub[row["id"]]["dR_final"]) <
                                           float(pub[row["id"]]["dL_final"]))
        assert 0 < cal.std_["wheelbase"] < 1e-3
    assert worst > 0.0  # the fit is not a copy of the published values


def test_without_the_odometry_end_single_run_datasets_are_refused(umbmark_dir):
    """231220200045 has one run per direction and its robot stopped ~22 mm short: without
    x_odo, y_odo the x- and y-based estimates disagree by ~0.56 deg, far beyond the noise."""
    row = next(r for r in datasets(umbmark_dir) if r["id"] == "231220200045")
    with pytest.raises(CalibrationError, match="inconsistent"):
        SquareCalibration(side=float(row["L"]), nominal=nominal_of(row)).fit(
            read_runs(umbmark_dir / "231220200045_runs.csv"))


def test_leave_one_out_prediction(umbmark_dir):
    """Predict each held-out run's return from the others: ours <= closed form on average."""
    errs = {"ls": [], "cf": [], "uncal": []}
    for row in datasets(umbmark_dir):
        if int(row["n_cw"]) < 2 or int(row["n_ccw"]) < 2:
            continue  # nothing left to fit in one direction
        L, nom = float(row["L"]), nominal_of(row)
        runs = read_runs(umbmark_dir / f"{row['id']}_runs_odo.csv")
        for i, held in enumerate(runs):
            rest = runs[:i] + runs[i + 1:]
            cal = SquareCalibration(side=L, nominal=nom).fit(rest)
            cf = cal.closed_form_
            g_cf = Geometry(cf["d_right"], cf["d_left"], cf["wheelbase"])
            for key, g in (("ls", cal.geometry_), ("cf", g_cf), ("uncal", nom)):
                px, py = predict_return(g, nom, side=L, direction=held.direction,
                                        x_odo=held.x_odo, y_odo=held.y_odo)
                errs[key].append(math.hypot(px - held.x, py - held.y))
    mean = {k: float(np.mean(v)) for k, v in errs.items()}
    print("leave-one-out mean return-prediction error [mm]:",
          {k: round(1e3 * v, 2) for k, v in mean.items()})
    assert len(errs["ls"]) == 40  # 44 runs minus the two 1+1 datasets
    assert mean["ls"] <= mean["cf"]
    assert mean["ls"] < 0.5 * mean["uncal"]
