"""Least-squares bidirectional-square calibration (chairpilot.design.calibration.square) against the simulated chair."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chairpilot.design.calibration.square import (
    Run,
    SquareCalibration,
    closed_form,
    corrected_geometry,
    parse_runs_file,
    predict_return,
    predict_straight,
)
from chairpilot.design.errors import CalibrationError
from chairpilot.simulation.bsp import bidirectional_square
from chairpilot.runtime.artefact import dump_artefact, load_calibration
from chairpilot.runtime.model import Geometry

NOMINAL = Geometry(0.35, 0.35, 0.55)  # (3.6)
TRUE = Geometry(0.349734, 0.350266, 0.528661)  # (3.7), used here as the simulated truth


def as_runs(result):
    return [Run(r.direction, r.x, r.y, r.x_odo, r.y_odo) for r in result.runs]


def mean_return_error(result):
    return float(np.mean([math.hypot(r.x - r.x_odo, r.y - r.y_odo) for r in result.runs]))


@pytest.fixture(scope="module")
def paper_experiment():
    """The paper's experiment, noise-free: 8 m square at 0.3 m/s, 5 CW + 5 CCW."""
    res = bidirectional_square(TRUE, NOMINAL, side=8.0, speed=0.3, runs=5, seed=0,
                               record=False)
    return res, SquareCalibration(side=8.0, nominal=NOMINAL).fit(as_runs(res))


def test_noise_free_fit_recovers_the_true_geometry(paper_experiment):
    _, cal = paper_experiment
    g = cal.geometry_
    assert abs(g.wheelbase - TRUE.wheelbase) < 0.1e-3
    assert abs(g.d_right - TRUE.d_right) < 0.01e-3
    assert abs(g.d_left - TRUE.d_left) < 0.01e-3
    assert cal.residual_["rms_m"] < 2e-3  # encoder quantisation and stopping only


def test_closed_form_misses_the_wheelbase_by_more_than_a_millimetre(paper_experiment):
    _, cal = paper_experiment
    miss = cal.closed_form_["wheelbase"] - TRUE.wheelbase
    print(f"closed form wheelbase error {1e3 * miss:+.3f} mm, least squares "
          f"{1e3 * (cal.geometry_.wheelbase - TRUE.wheelbase):+.4f} mm")
    assert abs(miss) > 1e-3
    assert abs(cal.geometry_.wheelbase - TRUE.wheelbase) < 0.1 * abs(miss)


def test_return_error_after_calibration_is_20_times_smaller(paper_experiment):
    before, cal = paper_experiment
    after = bidirectional_square(TRUE, cal.geometry_, side=8.0, runs=1, seed=1, record=False)
    ratio = mean_return_error(before) / mean_return_error(after)
    print(f"mean return error before {1e3 * mean_return_error(before):.1f} mm, after "
          f"{1e3 * mean_return_error(after):.2f} mm (x{ratio:.0f})")
    assert ratio >= 20


def test_iterative_recalibration_from_a_calibrated_start(paper_experiment):
    """The odometry of the second round uses the first round's (closed-form) calibration."""
    _, cal = paper_experiment
    cf = cal.closed_form_
    start = Geometry(cf["d_right"], cf["d_left"], cf["wheelbase"])
    res = bidirectional_square(TRUE, start, side=8.0, runs=2, seed=2, record=False)
    cal2 = SquareCalibration(side=8.0, nominal=start).fit(as_runs(res))
    assert abs(cal2.geometry_.wheelbase - TRUE.wheelbase) < 0.1e-3
    assert abs(cal2.geometry_.d_right - TRUE.d_right) < 0.01e-3
    # the closed form, iterated, also gets closer: its second round error is much smaller
    assert abs(cal2.closed_form_["wheelbase"] - TRUE.wheelbase) < 0.2 * abs(
        cf["wheelbase"] - TRUE.wheelbase)


@pytest.fixture(scope="module")
def noisy_squares():
    """Five noisy 8 m bidirectional squares per seed 0, 1, 2 (simulated once for the module)."""
    return [bidirectional_square(TRUE, NOMINAL, side=8.0, runs=5, noise=1.0, seed=seed,
                                 record=False) for seed in range(3)]


def test_noisy_runs_seeded_short_version(noisy_squares):
    """LS beats the closed form, and its errors are in line with its reported std."""
    ls, cf, z = [], [], []
    for res in noisy_squares:
        cal = SquareCalibration(side=8.0, nominal=NOMINAL).fit(as_runs(res))
        ls.append(cal.geometry_.wheelbase - TRUE.wheelbase)
        cf.append(cal.closed_form_["wheelbase"] - TRUE.wheelbase)
        z.append(ls[-1] / cal.std_["wheelbase"])
        assert cal.std_["wheelbase"] > 1e-5  # scatter shows in the std
    assert np.sqrt(np.mean(np.square(ls))) < np.sqrt(np.mean(np.square(cf)))
    assert max(abs(v) for v in z) < 4.0


def synthetic_runs(true, nominal, side, n=1):
    return [Run(d, *predict_return(true, nominal, side=side, direction=d))
            for d in ["cw"] * n + ["ccw"] * n]


def test_model_exact_data_is_fitted_exactly():
    true = Geometry(0.3004, 0.2996, 0.612)
    nominal = Geometry(0.30, 0.30, 0.60)
    cal = SquareCalibration(side=5.0, nominal=nominal).fit(synthetic_runs(true, nominal, 5.0))
    g = cal.geometry_
    assert (g.d_right, g.d_left, g.wheelbase) == pytest.approx((0.3004, 0.2996, 0.612),
                                                                abs=1e-12)
    assert cal.residual_["rms_m"] < 1e-12
    assert cal.std_["wheelbase"] < 1e-10


def test_mean_diameter_stays_nominal_without_straight():
    true = Geometry(0.3492, 0.3498, 0.54)  # mean 0.3495, nominal mean 0.35
    cal = SquareCalibration(side=8.0, nominal=NOMINAL).fit(synthetic_runs(true, NOMINAL, 8.0))
    g = cal.geometry_
    assert g.d_right + g.d_left == pytest.approx(0.70, abs=1e-15)
    # what the square measures is the geometry up to scale: b/D is right
    assert g.wheelbase / (g.d_right + g.d_left) == pytest.approx(0.54 / 0.699, rel=1e-4)


def test_straight_makes_the_mean_diameter_observable():
    true = Geometry(0.3492, 0.3498, 0.54)
    straight = predict_straight(true, NOMINAL, side=8.0)
    cal = SquareCalibration(side=8.0, nominal=NOMINAL, straight=straight).fit(
        synthetic_runs(true, NOMINAL, 8.0, n=2))
    g = cal.geometry_
    assert (g.d_right, g.d_left, g.wheelbase) == pytest.approx((0.3492, 0.3498, 0.54),
                                                                abs=1e-10)
    assert cal.to_artefact()["mean_diameter"] == "fitted"


def test_closed_form_follows_the_spec_formulas():
    L, b0, D = 4.0, 0.55, 0.35
    runs = [Run("cw", -0.03, -0.01), Run("cw", -0.05, -0.02), Run("ccw", 0.02, -0.03)]
    cf = closed_form(runs, NOMINAL, side=L)
    x_cw, y_cw, x_ccw, y_ccw = -0.04, -0.015, 0.02, -0.03
    alpha, beta = (x_cw + x_ccw) / (-4 * L), (x_cw - x_ccw) / (-4 * L)
    R = (L / 2) / math.sin(beta / 2)
    ed = (R + b0 / 2) / (R - b0 / 2)
    assert cf["alpha"] == pytest.approx(alpha) and cf["beta"] == pytest.approx(beta)
    assert cf["alpha_y"] == pytest.approx((y_cw - y_ccw) / (-4 * L))
    assert cf["beta_y"] == pytest.approx((y_cw + y_ccw) / (-4 * L))
    assert cf["wheelbase"] == pytest.approx(b0 * (math.pi / 2) / (math.pi / 2 - alpha))
    assert cf["d_left"] == pytest.approx(D * 2 / (ed + 1))
    assert cf["d_right"] == pytest.approx(D * 2 / (1 / ed + 1))


def test_closed_form_uses_the_odometry_end_point():
    a = closed_form([Run("cw", 0.01, 0.02, 0.004, -0.003), Run("ccw", 0.0, 0.0)], NOMINAL,
                    side=8.0)
    b = closed_form([Run("cw", 0.006, 0.023), Run("ccw", 0.0, 0.0)], NOMINAL, side=8.0)
    assert a["x_cw"] == pytest.approx(b["x_cw"]) and a["y_cw"] == pytest.approx(b["y_cw"])


def test_closed_form_for_a_zero_beta_keeps_the_diameters():
    g = corrected_geometry(0.01, 0.0, NOMINAL, side=8.0)
    assert g["d_right"] == g["d_left"] == 0.35 and math.isinf(g["R"])


def test_artefact_round_trip(tmp_path, paper_experiment):
    _, cal = paper_experiment
    loaded = dump_artefact(tmp_path / "cal.json", cal.to_artefact(provenance={"test": 1}))
    again = load_calibration(tmp_path / "cal.json")
    assert again.sha256 == loaded.sha256
    assert again.wheelbase.value == cal.geometry_.wheelbase
    assert again.d_right.std == cal.std_["d_right"]
    assert again.extras["n_runs"] == 10 and again.extras["side"] == 8.0
    assert again.extras["closed_form"]["wheelbase"] == cal.closed_form_["wheelbase"]


@pytest.mark.parametrize("runs, match", [
    ([Run("cw", 0.1, 0.1)], "no ccw run"),
    ([Run("ccw", 0.1, 0.1), Run("ccw", 0.1, -0.1)], "no cw run"),
    ([Run("cw", 0.1, 0.1), Run("left", 0.1, 0.1)], "unknown direction"),
    ([Run("cw", 0.1, float("nan")), Run("ccw", 0.1, 0.1)], "not a finite"),
    ([Run("cw", 0.1, 0.1), Run("ccw", float("inf"), 0.1)], "not a finite"),
    ([], "no cw run"),
])
def test_refusals(runs, match):
    with pytest.raises(CalibrationError, match=match):
        SquareCalibration(side=8.0, nominal=NOMINAL).fit(runs)


@pytest.fixture(scope="module")
def noisy_runs():
    return as_runs(bidirectional_square(TRUE, NOMINAL, side=8.0, runs=3, noise=1.0, seed=2,
                                        record=False))


def test_consistent_noisy_data_is_accepted(noisy_runs):
    cal = SquareCalibration(side=8.0, nominal=NOMINAL).fit(noisy_runs)
    assert cal.consistency_["z"] < 3


@pytest.mark.parametrize("mutate", ["swap_directions", "flip_y", "wrong_side"])
def test_inconsistent_data_is_refused(noisy_runs, mutate):
    runs, side = noisy_runs, 8.0
    if mutate == "swap_directions":
        runs = [Run("ccw" if r.direction == "cw" else "cw", r.x, r.y, r.x_odo, r.y_odo)
                for r in runs]
    elif mutate == "flip_y":
        runs = [Run(r.direction, r.x, -r.y, r.x_odo, r.y_odo) for r in runs]
    else:
        side = 4.0
    with pytest.raises(CalibrationError, match="inconsistent"):
        SquareCalibration(side=side, nominal=NOMINAL).fit(runs)


@pytest.mark.parametrize("kw", [dict(side=0.0), dict(side=float("nan")), dict(straight=-1.0),
                                dict(straight=100.0)])
def test_bad_parameters_are_refused(noisy_runs, kw):
    with pytest.raises(CalibrationError):
        SquareCalibration(**{"side": 8.0, "nominal": NOMINAL, **kw}).fit(noisy_runs)


# ------------------------------------------------------------- one formula: floats and CasADi

def test_the_casadi_residuals_are_the_float_procedure_model():
    """The fit's CasADi residuals and predict_return are one formula on two number systems
    (chairpilot.runtime.numerics' ops): equal at any geometry, to round-off."""
    runs = [Run("cw", 0.1, -0.2, 0.002, -0.001), Run("ccw", -0.3, 0.05)]
    cal = SquareCalibration(side=4.0, nominal=NOMINAL, straight=4.01)
    fun, _ = cal._build(runs, free_mean=True)
    for g in (TRUE, NOMINAL, Geometry(0.3481, 0.3512, 0.57)):
        p = np.array([0.5 * (g.d_right + g.d_left), 0.5 * (g.d_right - g.d_left), g.wheelbase])
        got = np.asarray(fun(p)).ravel()
        want = []
        for r in runs:
            x, y = predict_return(g, NOMINAL, side=4.0, direction=r.direction, x_odo=r.x_odo,
                                  y_odo=r.y_odo)
            want += [x - r.x, y - r.y]
        want.append(predict_straight(g, NOMINAL, side=4.0) - 4.01)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-13)  # (CasADi reorders sums)


def test_the_jacobian_is_exact_where_the_legs_are_almost_straight():
    """Near equal wheel diameters a leg's heading change is below the sinc cut-off: the CasADi
    Jacobian there (through the shared sinc's Taylor branch) matches central differences of
    the float model."""
    from chairpilot.runtime.numerics import SINC_CUTOFF

    runs = [Run("cw", 0.0, 0.0), Run("ccw", 0.0, 0.0)]
    cal = SquareCalibration(side=4.0, nominal=NOMINAL, straight=4.0)
    fun, jac = cal._build(runs, free_mean=True)
    for delta in (0.0, 1e-7, 3e-6, 1e-4):  # leg heading change 2 delta L / D b / 2 ...
        p = np.array([0.35, delta, 0.55])
        half_dth = 0.5 * (2 * delta / 0.35) * 4.0 / 0.55
        J = np.asarray(jac(p))
        h = 1e-7
        num = np.column_stack([(np.asarray(fun(p + h * e)).ravel()
                                - np.asarray(fun(p - h * e)).ravel()) / (2 * h)
                               for e in np.eye(3)])
        np.testing.assert_allclose(J, num, atol=2e-6, err_msg=f"delta={delta} "
                                   f"(|dth/2| {'<' if half_dth < SINC_CUTOFF else '>='} cut-off)")


def test_calibration_has_no_sinc_or_ops_of_its_own():
    import chairpilot.design.calibration.square as dc
    from chairpilot.runtime.numerics import sinc

    assert dc.sinc is sinc
    for name in ("_sinc_float", "_Ops", "_FLOAT_OPS"):
        assert not hasattr(dc, name), name


# --------------------------------------------------------------------------- the runs file records its square

def test_runs_file_metadata_round_trip(tmp_path):
    from chairpilot.design.calibration.square import read_runs, read_runs_file
    from chairpilot.simulation.bsp import write_runs_csv

    res = bidirectional_square(TRUE, NOMINAL, side=2.0, runs=1, record=False)
    p = tmp_path / "runs.csv"
    write_runs_csv(p, res.runs, side=2.0, nominal=NOMINAL)
    rf = read_runs_file(p)
    assert rf.side == 2.0 and rf.nominal == (0.35, 0.35, 0.55) and rf.source == str(p)
    assert rf.runs == read_runs(p) and len(rf.runs) == 2
    write_runs_csv(p, res.runs)  # the format without the columns stays valid
    assert read_runs_file(p).side is None and read_runs_file(p).nominal is None


def test_runs_side_and_nominal_checks():
    from chairpilot.design.calibration.square import RunsFile, check_runs_nominal, runs_side

    runs = (Run("cw", 0.0, 0.0), Run("ccw", 0.0, 0.0))
    assert runs_side(RunsFile(runs)) == 8.0
    assert runs_side(RunsFile(runs), 3.0) == 3.0
    assert runs_side(RunsFile(runs, side=0.75)) == 0.75
    assert runs_side(RunsFile(runs, side=0.75), 0.75) == 0.75
    with pytest.raises(CalibrationError, match="0.75 m square, not --side 8"):
        runs_side(RunsFile(runs, side=0.75, source="r.csv"), 8.0)
    check_runs_nominal(RunsFile(runs, nominal=(0.35, 0.35, 0.55)), NOMINAL, nominal_source="m")
    check_runs_nominal(RunsFile(runs), TRUE, nominal_source="m")
    with pytest.raises(CalibrationError, match="r.csv: columns d_right_nominal.*of m.toml"):
        check_runs_nominal(RunsFile(runs, nominal=(0.35, 0.35, 0.55), source="r.csv"), TRUE,
                           nominal_source="m.toml")


def test_lack_of_fit_is_small_for_the_paper_experiment_and_recorded(paper_experiment):
    _, cal = paper_experiment
    lof = cal.lack_of_fit_
    assert lof["dof"] == 2 and lof["limit"] == pytest.approx(68.64, abs=0.01)
    assert 0.0 <= lof["chi2"] < 2.0
    assert cal.to_artefact()["lack_of_fit"] == lof


def test_a_fit_far_beyond_the_scatter_is_refused_where_the_consistency_test_passes(
        noisy_squares):
    """8 m runs fitted as a 16 m square: the consistency statistic stays below its limit, the
    residual (~0.1 m against ~34 mm of scatter) does not."""
    res = noisy_squares[0]
    loose = SquareCalibration(side=16.0, nominal=NOMINAL, max_z=1e9).fit(as_runs(res))
    assert loose.consistency_["z"] < 8.0 and loose.lack_of_fit_["chi2"] > 68.64
    with pytest.raises(CalibrationError, match=r"residual rms \d+\.\d mm against a run-to-run "
                                               r"scatter of \d+\.\d mm"):
        SquareCalibration(side=16.0, nominal=NOMINAL).fit(as_runs(res))


def test_nominal_geometry_of_a_design_and_a_model(tmp_path):
    from dataclasses import replace

    from chairpilot.design.calibration.square import design_nominal_geometry, nominal_geometry
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.model import load_model

    d = load_design(__import__("pathlib").Path(__file__).resolve().parents[1] / "data" /
                    "drive" / "trained_design.json")
    assert design_nominal_geometry(d) == d.geometry
    cal = replace(d, geometry=TRUE, nominal_geometry=d.geometry)
    assert design_nominal_geometry(cal) == d.geometry
    assert nominal_geometry(None, cal) == (d.geometry, d.source)
    assert nominal_geometry(load_model(), cal)[0] == d.geometry  # the paper's nominal (3.6)
    assert nominal_geometry()[0] == load_model().geometry
    with pytest.raises(CalibrationError, match="differs from the nominal geometry of"):
        nominal_geometry(load_model(), replace(d, geometry=TRUE, nominal_geometry=TRUE))


# ------------------------------------------------------------- one impossible run (SAFETY D5)

def _with_run_at(runs, i: int, x: float) -> list[Run]:
    r = runs[i]
    return [*runs[:i], Run(r.direction, x, r.y, r.x_odo, r.y_odo), *runs[i + 1:]]


def test_an_impossible_run_is_refused_by_the_others_scatter_naming_it(noisy_runs):
    cal = SquareCalibration(side=8.0, nominal=NOMINAL).fit(noisy_runs)
    assert cal.outliers_["worst"]["z"] < 8 and cal.outliers_["scale_m"] > 0
    for i in (0, len(noisy_runs) - 1):
        bad = _with_run_at(noisy_runs, i, 35.0)
        with pytest.raises(CalibrationError, match=rf"run {i + 1} \({bad[i].direction}, x = 35 "
                                                   r"m.*times the others' scatter"):
            SquareCalibration(side=8.0, nominal=NOMINAL).fit(bad)


def test_the_runs_file_line_of_the_impossible_run_is_named(noisy_runs):
    rows = [f"{r.direction},{r.x!r},{r.y!r},{r.x_odo!r},{r.y_odo!r}"
            for r in _with_run_at(noisy_runs, 4, 35.0)]
    runs = parse_runs_file("direction,x,y,x_odo,y_odo\n" + "\n".join(rows) + "\n",
                           source="r.csv").runs
    assert runs[4].line == 6 and runs[4] == _with_run_at(noisy_runs, 4, 35.0)[4]
    with pytest.raises(CalibrationError, match=r"^r.csv: line 6: run 5 \("):
        SquareCalibration(side=8.0, nominal=NOMINAL, source="r.csv").fit(runs)


def test_with_two_runs_a_direction_the_lack_of_fit_uses_the_others_scatter():
    """Two runs per direction cannot single the bad one out by its median; the lack-of-fit
    test judges the fit against the scatter of the runs other than the suspect, which the
    impossible run no longer inflates (with every run's scatter: chi2 0.02, accepted)."""
    runs = as_runs(bidirectional_square(TRUE, NOMINAL, side=8.0, runs=2, noise=1.0, seed=3,
                                        record=False))
    cal = SquareCalibration(side=8.0, nominal=NOMINAL).fit(runs)
    assert cal.lack_of_fit_["chi2"] < cal.lack_of_fit_["limit"]
    with pytest.raises(CalibrationError, match="the fit does not explain the runs"):
        SquareCalibration(side=8.0, nominal=NOMINAL).fit(_with_run_at(runs, 0, 35.0))
