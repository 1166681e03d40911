"""Calibration from driving logs (chairpilot.design.calibration.driving): the log reader, the model file, the
segments, the odometry model and its Jacobian, the fit on simulated chairs (noise-free, robust
to outliers and gaps, at the Cramer-Rao bound), and its agreement with the square calibration."""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.calibration.square import Run, SquareCalibration
from chairpilot.design.calibration.driving import (DriveCalibration, DriveLog, _covariance, _dsinc,
                                      _inverse_and_det, _predict, _Predictor, _steps,
                                      load_log_model, parse_drive_log, read_drive_log,
                                      segment_end_errors, segment_rows)
from chairpilot.design.errors import CalibrationError
from chairpilot.runtime.errors import ModelError
from chairpilot.runtime.model import Geometry
from chairpilot.runtime.odometry import odometry_init, odometry_step
from chairpilot.simulation.sim_chair import SimChair

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
TRUE = Geometry(0.3482, 0.3491, 0.5290, 4096, 16)  # mean diameter 0.5 % below the nominal's
NOMINAL = Geometry(0.35, 0.35, 0.55, 4096, 16)
NAMES = ("d_right", "d_left", "wheelbase")


def values(g: Geometry) -> np.ndarray:
    return np.array([g.d_right, g.d_left, g.wheelbase])


# --------------------------------------------------------------------------- a test chair

def wheel_distances(true: Geometry, duration: float, ts: float):
    """A smooth drive with both turn directions, straights and stops: wheel-contact distances
    per step [m] (right, left) from (v, w)."""
    tm = ts * (np.arange(int(round(duration / ts))) + 0.5)
    v = 0.35 * (1 + 0.4 * np.sin(2 * np.pi * tm / 19.0)) * (np.cos(2 * np.pi * tm / 37.0) > -0.7)
    w = 0.7 * np.sin(2 * np.pi * tm / 13.0) * np.sin(2 * np.pi * tm / 47.0 + 0.3)
    return (v + 0.5 * true.wheelbase * w) * ts, (v - 0.5 * true.wheelbase * w) * ts


def true_poses(true: Geometry, s_r: np.ndarray, s_l: np.ndarray) -> np.ndarray:
    """Exact-arc poses (n + 1, 3) of the axle midpoint from the true wheel distances."""
    ds, dth = 0.5 * (s_r + s_l), (s_r - s_l) / true.wheelbase
    th = np.concatenate([[0.0], np.cumsum(dth)])
    h = 0.5 * dth
    c = ds * np.where(h == 0, 1.0, np.sin(h) / np.where(h == 0, 1.0, h))
    a = th[:-1] + h
    return np.column_stack([np.concatenate([[0.0], np.cumsum(c * np.cos(a))]),
                            np.concatenate([[0.0], np.cumsum(c * np.sin(a))]), th])


def chair_log(true: Geometry = TRUE, *, duration: float = 60.0, ts: float = 0.05,
              seed: int = 0, slip: float = 0.0, gt_position: float = 0.0,
              gt_heading: float = 0.0) -> DriveLog:
    """The drive as a log: wrapping integer counters of the wheel angles (random phase and
    offset), the slip (variance slip^2 |s| per step) seen by the encoders but not the body, and
    white ground-truth noise."""
    rng = np.random.default_rng(seed)
    s_r, s_l = wheel_distances(true, duration, ts)
    pose = true_poses(true, s_r, s_l)
    m = 1 << true.counter_bits
    ticks = []
    for s, d in ((s_r, true.d_right), (s_l, true.d_left)):
        rolled = s + slip * np.sqrt(np.abs(s)) * rng.standard_normal(len(s))
        angle = np.concatenate([[0.0], np.cumsum(2.0 * rolled / d)])
        ticks.append((np.floor(angle * true.ticks_per_rev / (2 * math.pi) + rng.random())
                      .astype(np.int64) + int(rng.integers(0, m))) % m)
    pose = pose + rng.standard_normal(pose.shape) * [gt_position, gt_position, gt_heading]
    return DriveLog(f"chair{seed}", ts * np.arange(len(pose)), ticks[1], ticks[0], pose)


# --------------------------------------------------------------------------- the log file

GOOD = "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n0.5,10,12,,,\n1.0,20,24,0.1,0,0.01\n"

MALFORMED = {
    "": "empty file",
    "t,ticks_left,x_gt,y_gt,theta_gt\n0,0,0,0,0\n1,0,0,0,0\n": "line 1: missing column "
                                                               "'ticks_right'",
    "t,ticks_left,ticks_right,x_gt,y_gt\n0,0,0,0,0\n1,0,0,0,0\n": "missing column 'theta_gt' "
                                                                  "(or 'theta_true')",
    "t,t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n": "line 1: duplicate column 't'",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n": "1 rows after the header",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n1,0,0,0,0\n": "line 3: 5 fields",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\nabc,0,0,0,0,0\n":
        "line 3: column 't': 'abc' is not a number",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n0,1,1,0,0,0\n":
        "line 3: column 't': '0' is not after",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n1,1.5,1,0,0,0\n":
        "line 3: column 'ticks_left': '1.5' is not an integer",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n , \n1,1.5,1,0,0,0\n":
        "line 4: column 'ticks_left': '1.5' is not an integer",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n1,1,,0,0,0\n":
        "line 3: column 'ticks_right': '' is empty",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n1,1,1,nan,0,0\n":
        "line 3: column 'x_gt': 'nan' is not finite (leave the cell empty",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,inf\n1,1,1,0,0,0\n":
        "line 2: column 'theta_gt': 'inf' is not finite",
    "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt\n0,0,0,0,0,0\n1,1,1,0.1,0.2,\n":
        "line 3: column 'theta_gt' is empty but the row has other ground-truth values",
}


def test_a_log_is_read_with_gaps_and_extra_columns():
    log = parse_drive_log("note,t,ticks_left,ticks_right,x_gt,y_gt,theta_gt,v\n"
                          "a,0,0,0,0,0,0,1\n\nb,0.5,10,12,,,,2\n , ,\t\n"
                          "c,1.0,20,24,0.1,0,0.01,3\n", source="a.csv")
    assert log.t.tolist() == [0.0, 0.5, 1.0]
    assert log.ticks_right.tolist() == [0, 12, 24] and log.ticks_left.dtype == np.int64
    assert log.has_gt.tolist() == [True, False, True]
    assert np.isnan(log.pose_gt[1]).all() and log.pose_gt[2].tolist() == [0.1, 0.0, 0.01]


def test_the_simulated_chairs_column_names_are_accepted_and_the_log_names_win():
    sim = GOOD.replace("x_gt,y_gt,theta_gt", "x_true,y_true,theta_true")
    log = parse_drive_log(sim)
    assert log.pose_gt[2].tolist() == [0.1, 0.0, 0.01]
    assert dict(log.columns)["theta_gt"] == "theta_true"
    both = parse_drive_log("t,ticks_left,ticks_right,x_gt,y_gt,theta_gt,x_true,y_true,theta_true"
                           "\n0,0,0,1,2,3,7,8,9\n1,0,0,1,2,3,7,8,9\n")
    assert both.pose_gt[0].tolist() == [1.0, 2.0, 3.0]


@pytest.mark.parametrize("text, fragment", list(MALFORMED.items()))
def test_a_malformed_log_is_refused_in_one_line(text, fragment, tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(CalibrationError) as exc:
        read_drive_log(p)
    msg = str(exc.value)
    assert msg.startswith(f"{p}: ") and fragment in msg and "\n" not in msg


def test_unreadable_logs_are_refused(tmp_path):
    with pytest.raises(CalibrationError, match="log file not found"):
        read_drive_log(tmp_path / "missing.csv")
    (tmp_path / "binary.csv").write_bytes(b"\xff\xfe\x00t,ticks")
    with pytest.raises(CalibrationError, match="cannot read log file"):
        read_drive_log(tmp_path / "binary.csv")


# --------------------------------------------------------------------------- the model file

def test_a_fractional_ticks_per_rev_is_accepted(tmp_path):
    p = tmp_path / "robot.toml"
    p.write_text("[geometry]\nd_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\n"
                 "ticks_per_rev = 2796.8\ncounter_bits = 32\n")
    g = load_log_model(p)
    assert (g.d_right, g.wheelbase, g.ticks_per_rev, g.counter_bits) == (0.084, 0.2, 2796.8, 32)
    p.write_text(p.read_text().replace("2796.8", "4096"))
    assert load_log_model(p).ticks_per_rev == 4096
    assert load_log_model(None).wheelbase == 0.55  # the paper's chair


@pytest.mark.parametrize("geometry, fragment", [
    ("d_right = -1\nd_left = 0.084\nwheelbase = 0.2\nticks_per_rev = 2796.8", "d_right"),
    ("d_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\nticks_per_rev = 0.5", "ticks_per_rev"),
    ("d_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\nticks_per_rev = 2796.8\nspeed = 1",
     "speed"),
    ("d_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\nticks_per_rev = 2796.8\n"
     "counter_bits = 24", "counter_bits"),
])
def test_the_rest_of_a_fractional_model_file_is_still_validated(geometry, fragment, tmp_path):
    p = tmp_path / "robot.toml"
    p.write_text(f"[geometry]\n{geometry}\n")
    with pytest.raises(ModelError) as exc:
        load_log_model(p)
    assert str(exc.value).startswith(str(p)) and fragment in str(exc.value)


# --------------------------------------------------------------------------- segments

def test_segments_skip_gaps_in_the_ground_truth():
    t = np.arange(0.0, 60.0, 0.5)
    gt = np.ones(len(t), bool)
    gt[(t > 21.0) & (t < 33.0)] = False  # no ground truth from 21.5 s to 32.5 s
    segs = [(t[i], t[j]) for i, j in segment_rows(t, gt, 10.0)]
    # the third segment stretches over the gap to the next ground truth (13 s <= 1.5 x 10 s)
    assert segs == [(0.0, 10.0), (10.0, 20.0), (20.0, 33.0), (33.0, 43.0), (43.0, 53.0)]
    gt[(t > 21.0) & (t < 40.0)] = False
    segs = [(t[i], t[j]) for i, j in segment_rows(t, gt, 10.0)]
    assert segs == [(0.0, 10.0), (10.0, 20.0), (40.0, 50.0)]  # [20, 40] dropped, restart at 40


def test_segment_prediction_is_the_runtime_odometry():
    """The vectorised segment integration equals chairpilot.runtime.odometry.odometry_step row by row
    (exact arcs, 16-bit counters that wrap) from the ground truth at each segment start."""
    log = chair_log(duration=80.0, seed=3, slip=1e-3, gt_position=1e-3, gt_heading=2e-3)
    assert np.any(np.abs(np.diff(log.ticks_right)) > 30000)  # the counters do wrap
    errors = segment_end_errors(NOMINAL, [log], segment=7.0)
    expected = []
    for i0, i1 in segment_rows(log.t, log.has_gt, 7.0):
        s = odometry_init(tuple(log.pose_gt[i0]))
        for i in range(i0, i1 + 1):
            s, _, _ = odometry_step(NOMINAL, s, int(log.ticks_right[i]), int(log.ticks_left[i]),
                                    0.05)
        expected.append(math.hypot(s.x - log.pose_gt[i1, 0], s.y - log.pose_gt[i1, 1]))
    assert len(errors) == 11
    np.testing.assert_allclose(errors, expected, rtol=1e-9, atol=1e-12)


def test_the_analytic_jacobian_matches_finite_differences():
    st = _steps([chair_log(duration=40.0, seed=1)], NOMINAL, 10.0)
    p = values(NOMINAL)
    jac = _predict(p, st, derivatives=True).jac
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1e-7
        fd = (_predict(p + e, st).end - _predict(p - e, st).end) / 2e-7
        np.testing.assert_allclose(jac[:, :, j], fd, rtol=1e-6, atol=1e-6)


def test_the_derivative_of_sinc_is_its_closed_form_or_series_elementwise():
    """Sine and cosine only where the closed form is used: the same values as taking both
    branches everywhere and choosing, on seeded angles across the switch (and 0, NaN)."""
    rng = np.random.default_rng(2)
    h = np.concatenate([rng.standard_normal(5000) * 10.0 ** rng.uniform(-6.0, 0.5, 5000),
                        [0.0, -0.0, 1e-2, -1e-2, np.nan]])
    small = np.abs(h) < 1e-2
    safe = np.where(small, 1.0, h)
    h2 = h * h
    both = np.where(small, h * (-1.0 / 3.0 + h2 * (1.0 / 30.0 - h2 / 840.0)),
                    (safe * np.cos(safe) - np.sin(safe)) / (safe * safe))
    got = _dsinc(h)
    assert 0 < small.sum() < len(h) - 1
    assert np.array_equal(got, both, equal_nan=True)
    fd = (np.sin(h + 1e-6) / (h + 1e-6) - np.sin(h - 1e-6) / (h - 1e-6)) / 2e-6
    ok = np.abs(h) > 1e-3
    np.testing.assert_allclose(got[ok], fd[ok], atol=1e-6)


@pytest.mark.parametrize("m", [2, 3, 4])
def test_small_inverses_and_determinants_are_numpys(m):
    """The cofactor inverses of the noise model's 2 x 2 and 3 x 3 covariances (numpy's beyond)
    against numpy's LU on seeded matrices, symmetric positive definite and general; a singular
    2 x 2 or 3 x 3 matrix has a zero determinant and no finite inverse."""
    rng = np.random.default_rng(m)
    a = rng.standard_normal((40, m, m))
    for x in (a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(m), a):
        inv, det = _inverse_and_det(x)
        np.testing.assert_allclose(inv, np.linalg.inv(x), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(det, np.linalg.det(x), rtol=1e-12)
    if m < 4:
        inv, det = _inverse_and_det(np.ones((1, m, m)))
        assert det[0] == 0.0 and not np.isfinite(inv).any()


def test_the_covariance_is_the_tensor_product_to_the_bit():
    rng = np.random.default_rng(4)
    comps = rng.standard_normal((3, 50, 3, 3))
    var = np.exp(rng.standard_normal(3))
    for c in (comps, comps[:, :, :2, :2]):
        assert np.array_equal(_covariance(var, c), np.tensordot(var, c, axes=1))


def test_the_predictor_gives_the_predictions_bits_and_makes_each_once():
    """The fit's memo of the last geometry: at every level and in any order of geometries the
    same arrays as _predict's, made once per geometry, read-only."""
    st = _steps([chair_log(duration=40.0, seed=1, slip=1e-3, gt_position=1e-3,
                           gt_heading=2e-3)], NOMINAL, 10.0)
    model = _Predictor(st)
    rng = np.random.default_rng(5)
    ps = values(NOMINAL) * (1.0 + 0.01 * rng.standard_normal((3, 3)))
    for p in (ps[0], ps[1], ps[0], ps[2], ps[2]):
        want = _predict(p, st, derivatives=True, noise=True)
        end = model(p).end
        jac = model(p, derivatives=True).jacobian
        got = model(p, derivatives=True, noise=True)
        assert got.end is end and got.jacobian is jac and model(p, noise=True).jac is None
        for a, b in ((end, want.end), (jac, want.jacobian), (got.covariances, want.covariances)):
            assert np.array_equal(a, b)
            with pytest.raises(ValueError):
                a[0] = 0.0


# --------------------------------------------------------------------------- the fit

@pytest.mark.parametrize("residual", ["position", "pose"])
def test_noise_free_logs_give_the_true_geometry(residual):
    """Exact ground truth, counters quantised to 0.27 mm of rim: all three parameters, the mean
    diameter (0.5 % off the nominal) included, to 2e-5 m (the nominal is 1e-3 m off or more)."""
    logs = [chair_log(seed=s) for s in range(2)]
    cal = DriveCalibration(nominal=NOMINAL, residual=residual).fit(logs)
    np.testing.assert_allclose(values(cal.geometry_), values(TRUE), atol=2e-5)
    assert cal.geometry_.counter_bits == 16
    assert cal.residual_["rms_m"] < 5e-4 < cal.residual_["nominal_rms_m"]


def test_a_wrapped_ground_truth_heading_gives_the_same_fit():
    """The ground truth in a frame turned by 2.5 rad, its heading continuous or wrapped to
    (-pi, pi] (as many trackers give it): the same fit."""
    log = chair_log(seed=4, slip=1e-3, gt_position=5e-4, gt_heading=2e-3)
    c, s = math.cos(2.5), math.sin(2.5)
    x, y, th = log.pose_gt.T
    turned = np.column_stack([c * x - s * y, s * x + c * y, th + 2.5])
    wrapped = turned.copy()
    wrapped[:, 2] = np.angle(np.exp(1j * turned[:, 2]))
    assert np.any(np.abs(np.diff(wrapped[:, 2])) > math.pi)  # the heading does jump
    a, b = (DriveCalibration(nominal=NOMINAL, residual="pose").fit(
        [DriveLog(log.source, log.t, log.ticks_left, log.ticks_right, g)])
        for g in (turned, wrapped))
    np.testing.assert_allclose(values(a.geometry_), values(b.geometry_), rtol=1e-9)


def glitched(log: DriveLog, rows, offset=(0.2, -0.15, 0.3)) -> DriveLog:
    pose = log.pose_gt.copy()
    pose[list(rows)] += offset
    return DriveLog(log.source, log.t, log.ticks_left, log.ticks_right, pose)


def test_outlier_segments_are_down_weighted_and_reported():
    """A motion-capture glitch at two segment boundaries (25 cm, 17 deg): the Huber fit stays
    within a few standard deviations of the truth and reports exactly the segments that end or
    start there; the plain least squares (linear loss) is pulled away."""
    logs = [chair_log(seed=s, slip=1e-3, gt_position=5e-4, gt_heading=2e-3) for s in range(3)]
    bad_rows = [200, 1000]  # 10 s and 50 s: segment boundaries at 20 Hz
    logs[0] = glitched(logs[0], bad_rows)
    clean = DriveCalibration(nominal=NOMINAL).fit([chair_log(seed=s, slip=1e-3,
                                                             gt_position=5e-4, gt_heading=2e-3)
                                                   for s in range(3)])
    huber = DriveCalibration(nominal=NOMINAL).fit(logs)
    linear = DriveCalibration(nominal=NOMINAL, loss="linear").fit(logs)
    sd = np.array([clean.std_[k] for k in NAMES])
    err_huber = np.abs(values(huber.geometry_) - values(TRUE)) / sd
    err_linear = np.abs(values(linear.geometry_) - values(TRUE)) / sd
    assert err_huber.max() < 4.0 and err_linear.max() > 2 * err_huber.max()
    flagged = {(d["log"], round(d["t_start"], 6)) for d in huber.down_weighted_ if
               d["weight"] < 0.5}
    expected = {("chair0", t) for t in (0.0, 10.0, 40.0, 50.0)}
    assert flagged == expected
    assert all(d["weight"] > 0.5 for d in huber.down_weighted_ if d["log"] != "chair0")
    assert not linear.down_weighted_


def test_gaps_in_the_ground_truth_are_skipped():
    log = chair_log(duration=120.0, seed=5, slip=1e-3, gt_position=5e-4, gt_heading=2e-3)
    pose = log.pose_gt.copy()
    pose[(log.t > 33.0) & (log.t < 57.0)] = np.nan  # 24 s without ground truth
    pose[::7] = np.nan  # and single missing rows
    gappy = DriveLog(log.source, log.t, log.ticks_left, log.ticks_right, pose)
    cal = DriveCalibration(nominal=NOMINAL).fit([gappy])
    assert all(not (s.t_start < 45.0 < s.t_end) for s in cal.segments_)
    assert all(10.0 <= s.t_end - s.t_start <= 15.0 for s in cal.segments_)
    sd = np.array([cal.std_[k] for k in NAMES])
    assert np.all(np.abs(values(cal.geometry_) - values(TRUE)) < 4 * sd)


def test_too_little_data_is_refused():
    log = chair_log(duration=15.0)
    with pytest.raises(CalibrationError, match="1 segment.* at least 2 are needed"):
        DriveCalibration(nominal=NOMINAL, source="short.csv").fit([log])
    t = np.arange(0.0, 60.0, 0.05)
    still = DriveLog("still", t, np.zeros(len(t), np.int64), np.full(len(t), 7, np.int64),
                     np.zeros((len(t), 3)))
    with pytest.raises(CalibrationError, match="the wheels never turn"):
        DriveCalibration(nominal=NOMINAL).fit([still])


@pytest.mark.parametrize("change", ["swapped", "reversed", "scale"])
def test_wrong_wheels_or_encoder_are_refused(change):
    """Swapped tick columns, a counter counting backwards, an encoder scale 3 x off: one line
    saying what to check."""
    log = chair_log(seed=6)
    left, right = log.ticks_left, log.ticks_right
    if change == "swapped":
        left, right = right, left
    elif change == "reversed":
        right = (-right) % (1 << 16)
    nominal = Geometry(0.35, 0.35, 0.55, 3 * 4096 if change == "scale" else 4096, 16)
    bad = DriveLog(change, log.t, left, right, log.pose_gt)
    with pytest.raises(CalibrationError, match="which tick column is which wheel") as exc:
        DriveCalibration(nominal=nominal, source="bad.csv").fit([bad])
    assert str(exc.value).startswith("bad.csv: ")


def test_cross_validation_holds_out_logs():
    logs = [chair_log(seed=s, slip=1e-3, gt_position=5e-4, gt_heading=2e-3) for s in range(3)]
    cal = DriveCalibration(nominal=NOMINAL).fit(logs)
    held = cal.cross_validate()
    assert held["split"] == "leave one log out" and len(held["folds"]) == 3
    assert held["n_segments"] == len(cal.segments_) == 18
    assert held["calibrated_rms_m"] < 0.2 * held["nominal_rms_m"]
    one = DriveCalibration(nominal=NOMINAL).fit(logs[:1]).cross_validate()
    assert one["split"] == "first and second half of the segments" and one["n_segments"] == 6
    grouped = cal.cross_validate(groups=["a", "a", "b"])
    assert [f["group"] for f in grouped["folds"]] == ["a", "b"]
    assert grouped["folds"][0]["logs"] == ["chair0", "chair1"]


# --------------------------------------------------------------------------- the Cramer-Rao bound

SLIP, GT_POSITION, GT_HEADING = 1e-3, 5e-4, 2e-3  # [sqrt m], [m], [rad]
CRB_LOGS, CRB_DURATION, CRB_TS = 3, 60.0, 0.05


def segment_residuals(p, u_r, u_l, gt, segs) -> np.ndarray:
    """(x, y, theta) end residual of each segment, a plain loop (independent of the library):
    wheel rotations u [rad/2, so that a wheel rolls D * u] per step, geometry p."""
    out = []
    for i0, i1 in segs:
        sr, sl = p[0] * u_r[i0:i1], p[1] * u_l[i0:i1]
        ds, dth = 0.5 * (sr + sl), (sr - sl) / p[2]
        h = 0.5 * dth
        c = ds * np.where(h == 0, 1.0, np.sin(h) / np.where(h == 0, 1.0, h))
        a = gt[i0, 2] + np.concatenate([[0.0], np.cumsum(dth)[:-1]]) + h
        out += [gt[i0, 0] + np.sum(c * np.cos(a)) - gt[i1, 0],
                gt[i0, 1] + np.sum(c * np.sin(a)) - gt[i1, 1], gt[i0, 2] + np.sum(dth) - gt[i1, 2]]
    return np.array(out)


@functools.lru_cache(maxsize=1)
def residual_sensitivities() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The segment residuals' derivatives (all three components of every segment) at the
    truth, by central differences: with respect to the geometry (J), and to every noise the
    logs inject -- slip on every step, ground-truth noise on every row, the rows shared by
    consecutive segments included -- (M), and those noises' variances. A step or a row moves
    only the residuals of the segments it is in (the others' columns are zero), so each
    difference re-evaluates those segments alone. Computed once for both residual kinds."""
    s_r, s_l = wheel_distances(TRUE, CRB_DURATION, CRB_TS)
    gt = true_poses(TRUE, s_r, s_l)
    t = CRB_TS * np.arange(len(gt))
    segs = segment_rows(t, np.ones(len(t), bool), 10.0)
    p0 = values(TRUE)
    u_r, u_l = s_r / TRUE.d_right, s_l / TRUE.d_left
    r0 = segment_residuals(p0, u_r, u_l, gt, segs)
    jac = np.column_stack([(segment_residuals(p0 + e, u_r, u_l, gt, segs)
                            - segment_residuals(p0 - e, u_r, u_l, gt, segs)) / 2e-8
                           for e in 1e-8 * np.eye(3)])
    h, cols, var = 1e-7, [], []

    def column(touched, residuals) -> np.ndarray:
        """(r - r0) / h, r the residuals of the segments ``touched`` (indices) by
        ``residuals(segments)`` and r0's elsewhere."""
        col = np.zeros(len(r0))
        for j in touched:
            rows = slice(3 * j, 3 * j + 3)
            col[rows] = (residuals([segs[j]]) - r0[rows]) / h
        return col

    for wheel, (u, s, d) in enumerate(((u_r, s_r, TRUE.d_right), (u_l, s_l, TRUE.d_left))):
        for k in range(len(u)):
            du = u.copy()
            du[k] += h / d
            touched = [j for j, (i0, i1) in enumerate(segs) if i0 <= k < i1]
            cols.append(column(touched, (lambda sg: segment_residuals(p0, du, u_l, gt, sg))
                               if wheel == 0 else
                               (lambda sg: segment_residuals(p0, u_r, du, gt, sg))))
            var.append(SLIP ** 2 * abs(s[k]))
    for i in sorted({i for seg in segs for i in seg}):
        for j, sd in enumerate((GT_POSITION, GT_POSITION, GT_HEADING)):
            g = gt.copy()
            g[i, j] += h
            touched = [n for n, seg in enumerate(segs) if i in seg]
            cols.append(column(touched, lambda sg: segment_residuals(p0, u_r, u_l, g, sg)))
            var.append(sd ** 2)
    return jac, np.column_stack(cols), np.array(var)


def cramer_rao_bound(residual: str) -> np.ndarray:
    """CRB of (D_r, D_l, b) from the segment residuals of CRB_LOGS logs of the drive: the
    Fisher information J^T C^-1 J with J = d residuals / d geometry at the truth and C the
    covariance of the residuals that the injected noise gives
    (:func:`residual_sensitivities`)."""
    jac, m, var = residual_sensitivities()
    keep = np.ones(len(jac), bool) if residual == "pose" else np.arange(len(jac)) % 3 != 2
    cov = (m[keep] * var) @ m[keep].T
    info = CRB_LOGS * jac[keep].T @ np.linalg.solve(cov, jac[keep])
    return np.linalg.inv(info)


def spread_over_trials(residual: str, trials: int) -> tuple[np.ndarray, np.ndarray]:
    """Fitted geometries (trials, 3) on seeded noisy logs, and the last fit's reported std."""
    est = []
    for trial in range(trials):
        logs = [chair_log(duration=CRB_DURATION, ts=CRB_TS, seed=100 * trial + j, slip=SLIP,
                          gt_position=GT_POSITION, gt_heading=GT_HEADING)
                for j in range(CRB_LOGS)]
        cal = DriveCalibration(nominal=NOMINAL, residual=residual).fit(logs)
        est.append(values(cal.geometry_))
    return np.array(est), np.array([cal.std_[k] for k in NAMES])


def check_against_the_bound(residual: str, trials: int, *, each: float) -> None:
    """The spread of the fits against the bound: pooled over the three parameters (the mean of
    d^T CRB^-1 d / 3 over the trials, d = fit - mean fit) within 1.2 x, each parameter's
    standard deviation within ``each`` x; no bias beyond the sampling noise; the reported
    standard deviations near the bound."""
    bound = cramer_rao_bound(residual)
    crb = np.sqrt(np.diag(bound))
    est, reported = spread_over_trials(residual, trials)
    dev = est - est.mean(axis=0)
    pooled = math.sqrt(np.einsum("ti,ij,tj->", dev, np.linalg.inv(bound), dev)
                       / (3 * (trials - 1)))
    ratio = est.std(axis=0, ddof=1) / crb
    bias = (est.mean(axis=0) - values(TRUE)) / crb
    print(f"{residual}: empirical std / CRB {np.round(ratio, 3)} (pooled {pooled:.3f}), bias / "
          f"CRB {np.round(bias, 2)}, reported std / CRB {np.round(reported / crb, 2)}")
    assert pooled <= 1.2 and np.all(ratio <= each), (pooled, ratio)
    assert np.all(np.abs(bias) < 3.0 / math.sqrt(trials) + 0.15), bias  # no bias beyond noise
    assert np.all((reported > 0.5 * crb) & (reported < 2.0 * crb))  # the reported std is sane


@pytest.mark.parametrize("residual", ["position", "pose"])
def test_the_fit_reaches_the_cramer_rao_bound(residual):
    """60 trials of three 60 s logs (slip 1 mm/sqrt(m), ground truth 0.5 mm and 0.11 deg). With
    60 trials one parameter's spread is known to +-9 %: the pooled spread (180 degrees of
    freedom, +-5 %) is held to 1.2 x the bound, each parameter to 1.4 x; the slow version holds
    each parameter to 1.2 x over 400 trials (+-3.5 %)."""
    check_against_the_bound(residual, 60, each=1.4)


@pytest.mark.slow
@pytest.mark.parametrize("residual", ["position", "pose"])
def test_the_fit_reaches_the_cramer_rao_bound_many_trials(residual):
    check_against_the_bound(residual, 400, each=1.2)


# --------------------------------------------------------------------------- simulated chairs

class RecordingChair(SimChair):
    """The simulated chair, keeping at every read the time, the encoder counters and its true
    pose: the rows of a log."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.rows: list[tuple] = []

    def read(self, t, dt):
        m = super().read(t, dt)
        self.rows.append((t, m.ticks_left, m.ticks_right, *self.true_pose))
        return m


def simulated_chair_logs(true: Geometry, paths=("square", "door"), *, slip: float = 0.002,
                         log_dir: Path | None = None):
    """Closed-loop runs of the runtime on the simulated chair of geometry ``true`` (odometry
    with the design's nominal geometry), as logs, and the design; with ``log_dir``, each run
    also writes the simulator's own log there (``simulate --log``), as ``<path>.csv``."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.harness import simulate_run

    design = load_design(DESIGN)
    logs = []
    for seed, path in enumerate(paths):
        chair = RecordingChair(plant=design.plant, geometry=true, ts=design.ts,
                               limits=design.limits, seed=seed, slip=slip)
        log = None if log_dir is None else str(log_dir / f"{path}.csv")
        simulate_run(design, path, controller="pid", chair=chair, log=log, keep_records=False)
        a = np.array(chair.rows, dtype=float)
        logs.append(DriveLog(path, a[:, 0], a[:, 1].astype(np.int64), a[:, 2].astype(np.int64),
                             a[:, 3:6]))
    return logs, design


#: the simulated chair of known geometry of the next two tests
KNOWN = Geometry(0.3482, 0.3491, 0.5290, 4096, 32)


@pytest.fixture(scope="module")
def known_chair_runs(tmp_path_factory):
    """The square and the door on the simulated chair of geometry KNOWN, run once for the two
    tests that read them: the chair's rows as logs, the design, and the folder of the
    simulator's own logs of the same runs (``<path>.csv``)."""
    log_dir = tmp_path_factory.mktemp("known_chair")
    logs, design = simulated_chair_logs(KNOWN, log_dir=log_dir)
    return logs, design, log_dir


def test_a_simulated_chair_of_known_geometry(known_chair_runs):
    """The runtime drives the square and the door on a simulated chair whose geometry differs
    from the design's (wheel slip, quantised counters, exact ground truth): the fit finds it
    within its standard deviations."""
    true = KNOWN
    logs, design, _ = known_chair_runs
    cal = DriveCalibration(nominal=design.geometry).fit(logs)
    z = (values(cal.geometry_) - values(true)) / np.array([cal.std_[k] for k in NAMES])
    assert np.all(np.abs(z) < 3.0), z
    assert max(cal.std_.values()) < 5e-4
    held = cal.cross_validate()
    assert held["calibrated_rms_m"] < 0.2 * held["nominal_rms_m"]


def test_the_simulators_own_log_calibrates(known_chair_runs, tmp_path):
    """A log as ``simulate --log`` writes it (every loop signal, the true pose as x_true,
    y_true, theta_true) with the encoder counters beside it is read through the column mapping
    and gives the same fit as the same data in the log format."""
    from chairpilot.runtime.log import read_log

    chair_logs, design, log_dir = known_chair_runs
    logs, fits = [], []
    for path, run in zip(("square", "door"), chair_logs):
        cols = read_log(log_dir / f"{path}.csv")
        names = list(cols)
        rows = np.column_stack([run.t, run.ticks_left, run.ticks_right,
                                run.pose_gt])
        assert len(rows) == len(cols["t"]) and np.allclose(rows[:, 0], cols["t"])
        extra = [] if "ticks_left" in cols else [("ticks_left", rows[:, 1]),
                                                 ("ticks_right", rows[:, 2])]
        lines = [",".join(names + [n for n, _ in extra])]
        for i in range(len(rows)):
            cells = [str(cols[n][i]) for n in names] + [str(int(v[i])) for _, v in extra]
            lines.append(",".join(cells))
        joined = tmp_path / f"{path}_with_ticks.csv"
        joined.write_text("\n".join(lines) + "\n")
        log = read_drive_log(joined)
        # the log names the true pose x_gt itself (and keeps x_true); an older one only x_true
        assert dict(log.columns)["x_gt"] == ("x_gt" if "x_gt" in cols else "x_true")
        logs.append(log)
        fits.append(DriveLog(path, rows[:, 0], rows[:, 1].astype(np.int64),
                             rows[:, 2].astype(np.int64), rows[:, 3:6]))
    a = DriveCalibration(nominal=design.geometry).fit(logs)
    b = DriveCalibration(nominal=design.geometry).fit(fits)
    np.testing.assert_allclose(values(a.geometry_), values(b.geometry_), rtol=1e-9)


def test_the_square_and_the_log_calibrations_agree():
    """One simulated chair (the paper's calibrated geometry (3.7), whose mean diameter is the
    nominal one, so that the square can see all of it), calibrated twice: bidirectional squares
    with slip and floor errors, and driving logs with ground truth. The two fits agree within
    their combined standard deviations (3 sigma), each with the truth."""
    from chairpilot.simulation.bsp import PAPER_TRUE_GEOMETRY, bidirectional_square

    true = Geometry(*PAPER_TRUE_GEOMETRY, 4096, 32)
    nominal = Geometry(0.35, 0.35, 0.55, 4096, 32)
    res = bidirectional_square(true, nominal, side=4.0, runs=3, noise=1.0, seed=7, record=False)
    square = SquareCalibration(side=4.0, nominal=nominal).fit(
        [Run(r.direction, r.x, r.y, r.x_odo, r.y_odo) for r in res.runs])
    logs, _ = simulated_chair_logs(true)
    drive = DriveCalibration(nominal=nominal).fit(logs)
    for k in NAMES:
        a, b = getattr(square.geometry_, k), getattr(drive.geometry_, k)
        sa, sb = square.std_[k], drive.std_[k]
        assert abs(a - b) <= 3.0 * math.hypot(sa, sb), (k, a, b, sa, sb)
        assert abs(b - getattr(true, k)) <= 3.0 * sb, k
        assert abs(a - getattr(true, k)) <= 3.0 * sa + 1e-12, k


def test_the_artefact_validates_with_the_held_out_error(tmp_path):
    from chairpilot.runtime.artefact import dump_artefact, load_calibration

    logs = [chair_log(seed=s, slip=1e-3, gt_position=5e-4, gt_heading=2e-3) for s in range(2)]
    cal = DriveCalibration(nominal=NOMINAL).fit(logs)
    cal.cross_validate()
    loaded = dump_artefact(tmp_path / "cal.json", cal.to_artefact(provenance={"logs": ["a"]}))
    again = load_calibration(tmp_path / "cal.json")
    assert again.held_out is not None and loaded.sha256 == again.sha256
    assert again.held_out.calibrated_rms_m == pytest.approx(cal.held_out_["calibrated_rms_m"])
    assert again.held_out.nominal_rms_m > again.held_out.calibrated_rms_m
    assert again.d_right.value == cal.geometry_.d_right and again.d_right.std > 0
    assert again.extras["residual_kind"] == "position"
    g = again.geometry(NOMINAL)
    assert (g.wheelbase, g.counter_bits) == (cal.geometry_.wheelbase, 16)
