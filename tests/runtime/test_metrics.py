"""Metrics from the true pose: cross-track, door clearance (hand-computed cases), fault keys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chairpilot.runtime.metrics import (ODOMETRY_KEYS, door_clearance, door_segments, evaluate,
                             extended_path, footprint_corners, json_safe, odometry_metrics,
                             point_to_polyline)
from chairpilot.runtime.model import load_model
from chairpilot.runtime.trajectory import Door, Footprint, door_trajectory, square_trajectory

DOOR = Door()
FP = Footprint()
LIM = load_model().limits

PUBLIC_KEYS = {"completed", "rms_cross_track_m", "max_cross_track_m", "final_position_error_m"}


def _brute_clearance(pose, n=2001):
    """Sample the rectangle's edges densely; nearest distance to the two wall segments."""
    c = footprint_corners(np.array([pose]))[0]
    pts = np.concatenate([c[i] + np.linspace(0, 1, n)[:, None] * (c[(i + 1) % 4] - c[i])
                          for i in range(4)])
    best = math.inf
    for a, b in door_segments(DOOR):
        ab = b - a
        t = np.clip((pts - a) @ ab / (ab @ ab), 0, 1)
        d = np.hypot(*(pts - (a + t[:, None] * ab)).T)
        best = min(best, float(d.min()))
    return best


def test_footprint_corners_in_the_world():
    c = footprint_corners(np.array([[1.0, 2.0, math.pi / 2]]))[0]
    # heading +y: the front (0.75 m ahead) is at y = 2.75, the left side at x = 1 - 0.325
    assert c[:, 1].max() == pytest.approx(2.75) and c[:, 1].min() == pytest.approx(1.65)
    assert c[:, 0].min() == pytest.approx(0.675) and c[:, 0].max() == pytest.approx(1.325)


@pytest.mark.parametrize("pose, expected", [
    ((6.0, 1.5, 0.0), 0.125),                       # centred: (0.90 - 0.65) / 2
    ((6.0, 1.6, 0.0), 0.025),                       # 10 cm to the left
    ((6.3, 1.45, 0.0), 0.075),                      # 5 cm to the right, rear part in the door
    ((5.0, 1.5, 0.0), math.hypot(0.25, 0.125)),     # front edge 0.25 m before the wall
    ((6.0, 1.2, 0.0), 0.0),                         # right side crosses the wall: contact
    ((6.0, 1.5, math.pi / 2), 0.0),                 # across the door: 1.1 m > 0.90 m
    ((9.0, 1.5, 0.0), math.hypot(9.0 - 0.35 - 6.0, 0.125)),  # through and beyond
])
def test_door_clearance_hand_computed_cases(pose, expected):
    got = door_clearance(np.array([pose]), DOOR, FP)[0]
    assert got == pytest.approx(expected, abs=1e-9)


def test_rotated_case_by_hand():
    # heading 0.1 rad centred at the wall: the left edge passes the upper post at a
    # perpendicular distance (1.95 - y_edge(x=6)) cos(0.1), y_edge(6) = 1.5 + 0.325/cos(0.1)
    y_edge = 1.5 + 0.325 / math.cos(0.1)
    expected = (1.95 - y_edge) * math.cos(0.1)
    got = door_clearance(np.array([[6.0, 1.5, 0.1]]), DOOR, FP)[0]
    assert got == pytest.approx(expected, abs=1e-9)


@pytest.mark.parametrize("seed", range(5))
def test_door_clearance_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.uniform(4.5, 7.5, 12), rng.uniform(1.2, 1.8, 12),
                             rng.uniform(-0.4, 0.4, 12)])
    got = door_clearance(poses, DOOR, FP)
    for p, g in zip(poses, got):
        assert g == pytest.approx(_brute_clearance(p), abs=6e-4)  # sampling step


def test_point_to_polyline():
    poly = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts = np.array([[5.0, 0.03], [5.0, -0.2], [12.0, 5.0], [-3.0, 4.0], [11.0, 11.0]])
    assert point_to_polyline(pts, poly) == pytest.approx([0.03, 0.2, 2.0, 5.0, math.sqrt(2)])
    assert point_to_polyline(pts[:1], poly[:1]) == pytest.approx([math.hypot(5.0, 0.03)])


def _follow(tr, *, dy=0.0, dth=0.0, stop_at=None):
    t = tr.t.copy()
    x, y, th, v = tr.x.copy(), tr.y.copy() + dy, tr.theta.copy() + dth, tr.v.copy()
    if stop_at is not None:
        k = int(stop_at / tr.dt)
        x[k:], y[k:], th[k:], v[k:] = x[k], y[k], th[k], 0.0
    return dict(t=t, x=x, y=y, theta=th, v=v)


def test_perfect_tracking_is_completed_with_zero_errors():
    tr = square_trajectory(limits=LIM)
    m = evaluate(tr, **_follow(tr))
    assert PUBLIC_KEYS <= set(m)
    assert m["completed"] is True
    assert m["max_cross_track_m"] < 1e-3 and m["final_position_error_m"] < 1e-9
    assert "min_door_clearance_m" not in m and "fault_time_s" not in m


def test_lateral_offset_is_the_cross_track_error():
    tr = door_trajectory(limits=LIM)
    m = evaluate(tr, **_follow(tr, dy=0.03))
    # a 3 cm shift of the whole run: lateral distance 3 cm along straights, less on the slope
    assert m["max_cross_track_m"] == pytest.approx(0.03, abs=2e-4)  # chord error of path_xy
    assert 0.02 < m["rms_cross_track_m"] <= 0.03
    assert m["min_door_clearance_m"] == pytest.approx(0.125 - 0.03, abs=1e-6)
    assert m["completed"] is True and m["door_contact"] is False


def test_door_contact_fails_the_task():
    tr = door_trajectory(limits=LIM)
    m = evaluate(tr, **_follow(tr, dy=-0.2))
    assert m["min_door_clearance_m"] == 0.0 and m["door_contact"] is True
    assert m["collision"] is True and m["door_passed"] is True
    assert m["completed"] is False
    clear = evaluate(tr, **_follow(tr))
    assert clear["collision"] is False and clear["door_passed"] is True


def test_stopping_short_or_aborting_is_not_completed():
    tr = square_trajectory(limits=LIM)
    assert evaluate(tr, **_follow(tr, stop_at=40.0))["completed"] is False
    assert evaluate(tr, **_follow(tr), aborted=True)["completed"] is False


def test_heading_error_is_wrapped():
    tr = square_trajectory(limits=LIM)
    m = evaluate(tr, **_follow(tr, dth=2 * math.pi + 0.05))
    assert m["max_heading_error_rad"] == pytest.approx(0.05, abs=1e-9)


def test_fault_keys():
    tr = square_trajectory(limits=LIM)
    t = np.arange(0.0, 5.0, 0.02)
    v = np.where(t < 1.0, 0.5, np.maximum(0.5 - 0.8 * (t - 1.0), 0.0))
    x = np.cumsum(v) * 0.02
    m = evaluate(tr, t=t, x=x, y=0 * t, theta=0 * t, v=v, fault_time_s=1.0,
                 fault_detected_t=1.06, aborted=True)
    assert m["fault_time_s"] == 1.0
    assert m["fault_detected_s"] == pytest.approx(0.06)
    # v < 0.02 once 0.8 (t - 1) > 0.48: t > 1.6 -> the first grid point after 1.6
    assert m["stopped_s"] == pytest.approx(0.62, abs=0.021)
    assert m["max_speed_after_fault_mps"] == pytest.approx(0.5)
    assert m["completed"] is False
    never = evaluate(tr, t=t, x=x, y=0 * t, theta=0 * t, v=0 * t + 0.5, fault_time_s=1.0)
    assert never["stopped_s"] is None and never["fault_detected_s"] is None


def test_speed_may_be_derived_from_positions():
    tr = square_trajectory(limits=LIM)
    t = np.arange(0.0, 2.0, 0.02)
    m = evaluate(tr, t=t, x=0.3 * t, y=0 * t, theta=0 * t, fault_time_s=0.5)
    assert m["max_speed_after_fault_mps"] == pytest.approx(0.3)


def test_non_finite_true_pose_is_refused():
    tr = square_trajectory(limits=LIM)
    with pytest.raises(ValueError, match="NaN"):
        evaluate(tr, t=[0, 1], x=[0, np.nan], y=[0, 0], theta=[0, 0])


def test_running_past_the_end_is_overshoot_not_cross_track():
    from chairpilot.runtime.trajectory import waypoint_trajectory
    tr = waypoint_trajectory(np.array([[0.0, 0.0], [5.0, 0.0]]), limits=LIM)
    f = _follow(tr)
    # the chair runs 5 cm past the end, 2 cm to the left, then comes back to the end point
    n = 100
    f["t"] = np.concatenate([f["t"], f["t"][-1] + 0.02 * np.arange(1, n + 1)])
    bump = np.sin(np.linspace(0, np.pi, n))
    f["x"] = np.concatenate([f["x"], 5.0 + 0.05 * bump])
    f["y"] = np.concatenate([f["y"], 0.02 * bump])
    f["theta"] = np.concatenate([f["theta"], np.zeros(n)])
    f["v"] = np.concatenate([f["v"], np.zeros(n)])
    m = evaluate(tr, **f)
    assert m["end_overshoot_m"] == pytest.approx(0.05, abs=1e-4)
    assert m["max_cross_track_m"] == pytest.approx(0.02, abs=1e-4)
    assert m["final_position_error_m"] < 1e-9


def test_extended_path():
    from chairpilot.runtime.metrics import extended_path
    p = extended_path(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), 2.0)
    assert p.tolist() == [[-2.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [1.0, 3.0]]


def test_empty_or_ragged_runs_are_refused():
    tr = square_trajectory(limits=LIM)
    with pytest.raises(ValueError, match="non-empty"):
        evaluate(tr, t=[], x=[], y=[], theta=[])
    with pytest.raises(ValueError, match="equally long"):
        evaluate(tr, t=[0, 1], x=[0, 1], y=[0, 0], theta=[0, 0], v=[0])


# --------------------------------------------------------------------------- batched metrics

def _brute_cross_track(points, poly):
    """Distance to every segment, the smallest: the definition, with no pruning (500 points
    at a time: the same values, without (N * K, segments) temporaries)."""
    flat = points.reshape(-1, 2)
    parts = [_brute_nearest(flat[i:i + 50], poly) for i in range(0, len(flat), 50)]
    d, side = (np.concatenate(x) for x in zip(*parts))
    return d.reshape(points.shape[:-1]), np.where(side < 0, -d, d).reshape(points.shape[:-1])


def _brute_nearest(points, poly):
    """(distance, side) of each of the (M, 2) ``points`` to its nearest segment of ``poly``."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    l2 = np.maximum(np.sum(ab * ab, axis=1), 1e-300)
    p = points.reshape(-1, 1, 2)
    t = np.clip(((p[..., 0] - a[:, 0]) * ab[:, 0] + (p[..., 1] - a[:, 1]) * ab[:, 1]) / l2,
                0.0, 1.0)
    dx, dy = p[..., 0] - a[:, 0] - t * ab[:, 0], p[..., 1] - a[:, 1] - t * ab[:, 1]
    d2 = dx * dx + dy * dy
    j = np.argmin(d2, axis=1)
    side = ab[j, 0] * (p[:, 0, 1] - a[j, 1]) - ab[j, 1] * (p[:, 0, 0] - a[j, 0])
    return np.sqrt(d2.min(axis=1)), side


@pytest.mark.parametrize("seed", range(3))
def test_cross_track_of_a_batch_of_runs_is_exactly_the_brute_force_minimum(seed):
    """The pruned, chunked search finds the same nearest segment as trying them all: equal
    values (not within a tolerance), for runs (N, K, 2) following a closed extended square
    and points far off it."""
    rng = np.random.default_rng(seed)
    tr = square_trajectory(side=3.0, limits=LIM)
    ext = extended_path(tr.path_xy)
    k = np.linspace(0, len(tr.x) - 1, 400).astype(int)
    runs = np.column_stack([tr.x[k], tr.y[k]])[None] + rng.normal(0, 0.05, (30, 400, 2))
    runs[0] = rng.uniform(-6, 9, (400, 2))  # anywhere, also far away
    runs[1, :50] = rng.normal(0, 0.01, (50, 2))  # at the closing vertex (start = end)
    got = point_to_polyline(runs, ext)
    signed = point_to_polyline(runs, ext, signed=True)
    want, want_signed = _brute_cross_track(runs, ext)
    assert got.shape == (30, 400)
    assert np.array_equal(got, want)
    assert np.array_equal(signed, want_signed)  # the side of the first nearest segment
    assert np.mean(signed < 0) > 0.2 and np.mean(signed > 0) > 0.2



@pytest.mark.parametrize("seed", range(2))
def test_cross_track_along_laps_of_one_path_is_exactly_the_brute_force_minimum(seed):
    """Laps of a square that nearly coincide (every place passed six times, 1e-9 m apart):
    the search halves the points until few meet few segments, and still gives the bits of
    trying every segment (distances and sides), also for points listed in no spatial order."""
    rng = np.random.default_rng(seed)
    tr = square_trajectory(side=3.0, limits=LIM)
    lap = np.column_stack([tr.x, tr.y])[::4]
    laps = np.concatenate([lap + rng.normal(0, 1e-9, lap.shape) for _ in range(6)])
    k = rng.integers(0, len(lap), 700)
    pts = lap[k] + rng.normal(0, 0.02, (700, 2))
    pts[:40] = rng.uniform(-2.0, 5.0, (40, 2))  # some far off the path
    want, want_signed = _brute_cross_track(pts, laps)
    got = point_to_polyline(pts, laps)
    signed = point_to_polyline(pts, laps, signed=True)
    assert np.array_equal(got.view(np.int64), want.view(np.int64))
    assert np.array_equal(signed.view(np.int64), want_signed.view(np.int64))


def test_cross_track_sign_is_the_side_of_the_path():
    poly = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])  # +x, then a left turn to +y
    pts = np.array([[5.0, 0.2], [5.0, -0.3], [9.0, 5.0], [11.0, 5.0], [5.0, 0.0]])
    assert point_to_polyline(pts, poly, signed=True).tolist() == pytest.approx(
        [0.2, -0.3, 1.0, -1.0, 0.0])
    assert point_to_polyline(pts[-1:], poly, signed=True)[0] == 0.0  # on the path: +0


def test_cross_track_leaves_non_finite_points_as_nan():
    poly = np.array([[0.0, 0.0], [10.0, 0.0]])
    pts = np.array([[1.0, 2.0], [np.nan, 0.0], [np.inf, 1.0], [3.0, -1.0]])
    d = point_to_polyline(pts, poly)
    assert d[0] == 2.0 and d[3] == 1.0 and np.isnan(d[1]) and np.isnan(d[2])


def test_min_door_clearance_is_the_minimum_over_every_pose():
    from chairpilot.runtime.metrics import min_door_clearance

    tr = door_trajectory(limits=LIM)
    rng = np.random.default_rng(5)
    runs = np.stack([np.column_stack([tr.x, tr.y + rng.normal(0, 0.03), tr.theta])
                     for _ in range(6)])
    runs[5, :, 0] = tr.x * 0.5  # never reaches the wall
    got = min_door_clearance(runs, tr.door, tr.footprint)
    want = [np.min(door_clearance(r, tr.door, tr.footprint)) for r in runs]
    assert got.shape == (6,)
    assert got.tolist() == want


def test_end_overshoot_of_a_batch():
    from chairpilot.runtime.metrics import end_overshoot

    poly = np.array([[0.0, 0.0], [4.0, 0.0]])
    runs = np.zeros((3, 5, 2))
    runs[0, :, 0] = [0.0, 2.0, 4.0, 4.3, 4.1]  # 0.3 m past the end
    runs[1, :, 0] = [0.0, 1.0, 2.0, 3.0, 3.9]  # stopped short
    runs[2, :, 0] = [0.0, 2.0, 4.0, 7.0, 4.0]  # far past it (not near the end any more)
    assert end_overshoot(runs, poly) == pytest.approx([0.3, 0.0, 0.0])


def test_path_metrics_of_a_batch_are_the_metrics_of_each_run():
    from chairpilot.runtime.metrics import path_metrics

    tr = door_trajectory(limits=LIM)
    runs = [_follow(tr, dy=dy, stop_at=s) for dy, s in ((0.0, None), (0.05, None),
                                                          (-0.02, 10.0))]
    poses = np.stack([np.column_stack([r["x"], r["y"], r["theta"]]) for r in runs])
    speed = np.stack([r["v"] for r in runs])
    m = path_metrics(tr, poses, speed)
    for i, r in enumerate(runs):
        one = evaluate(tr, **r)
        for k in ("rms_cross_track_m", "max_cross_track_m", "end_overshoot_m",
                  "final_position_error_m", "final_speed_mps", "min_door_clearance_m"):
            assert m[k][i] == one[k], (i, k)
        assert bool(m["door_contact"][i]) == one["door_contact"]
        assert bool(m["reached"][i]) == one["completed"]
    assert m["reached"].tolist() == [True, True, False]


def _strict_json(doc) -> dict:
    """Round trip through JSON that refuses NaN and Infinity (as every strict reader does)."""
    import json

    def refuse(name):
        raise AssertionError(f"non-finite number {name} in the metrics")
    return json.loads(json.dumps(doc, allow_nan=True), parse_constant=refuse)


def test_a_chair_stopped_before_the_door_has_a_finite_clearance_and_strict_json():
    """Stopped 4 m before the wall: the clearance is its closest approach (finite), the door
    was not passed, and the document is strict JSON."""
    tr = door_trajectory(limits=LIM)
    m = evaluate(tr, **_follow(tr, stop_at=5.0), aborted=True)
    x_stop = float(np.interp(5.0, tr.t, tr.x))
    assert x_stop < DOOR.wall_x - 1.0
    assert math.isfinite(m["min_door_clearance_m"]) and m["min_door_clearance_m"] > 1.0
    assert m["min_door_clearance_m"] == pytest.approx(
        DOOR.wall_x - x_stop - (FP.length - FP.axle_from_rear), abs=0.05)
    assert m["door_passed"] is False and m["collision"] is False and m["completed"] is False
    assert _strict_json(json_safe(m)) == json_safe(m)


def test_json_safe_writes_null_and_names_the_reason():
    doc = {"a": 1.0, "min_door_clearance_m": math.inf, "nested": {"x": [0.5, math.nan]},
           "n": 3, "s": "text", "none": None, "flag": True}
    out = json_safe(doc)
    assert out["a"] == 1.0 and out["n"] == 3 and out["s"] == "text" and out["flag"] is True
    assert out["min_door_clearance_m"] is None and out["nested"] == {"x": [0.5, None]}
    assert out["null_reasons"] == {"min_door_clearance_m": "not a finite number (inf)",
                                   "nested.x[1]": "not a finite number (nan)"}
    assert _strict_json(out) == out
    assert doc["min_door_clearance_m"] == math.inf  # a copy: the input is unchanged
    # reasons given before are kept, and a clean document gets no reasons key
    assert json_safe({"b": None, "null_reasons": {"b": "never measured"}})["null_reasons"] == {
        "b": "never measured"}
    assert "null_reasons" not in json_safe({"a": 1.0})


def test_odometry_metrics_are_the_same_metrics_under_their_own_names():
    tr = door_trajectory(limits=LIM)
    run = _follow(tr, dy=0.03)
    truth = evaluate(tr, **run)
    odo = odometry_metrics(tr, **run)
    assert set(odo) == {f"odometry_{k}" for k in ODOMETRY_KEYS}
    for k in ODOMETRY_KEYS:
        assert odo[f"odometry_{k}"] == truth[k], k
    # no measured speed yet (NaN) counts as 0; a square has no door keys
    sq = square_trajectory(limits=LIM)
    r = _follow(sq)
    r["v"] = np.where(np.arange(len(r["v"])) < 3, np.nan, r["v"])
    o = odometry_metrics(sq, **r)
    assert "odometry_min_door_clearance_m" not in o and o["odometry_final_speed_mps"] == 0.0
    assert odometry_metrics(sq, t=[], x=[], y=[], theta=[], v=[]) == {
        "odometry_null_reason": "no finite odometry pose was recorded"}


def test_the_door_clearance_is_that_of_the_chairs_own_footprint():
    wide = Footprint(width=0.75, length=1.1, axle_from_rear=0.35)
    tr = door_trajectory(limits=LIM, footprint=wide)
    assert tr.footprint == wide
    m = evaluate(tr, **_follow(tr))
    assert m["min_door_clearance_m"] == pytest.approx(0.075, abs=1e-6)  # (0.90 - 0.75) / 2
    paper = evaluate(door_trajectory(limits=LIM), **_follow(tr))
    assert paper["min_door_clearance_m"] == pytest.approx(0.125, abs=1e-6)


# ---------------------------------------------------------------------------- streaming (D3)


@pytest.mark.parametrize("path,fault", [("door", None), ("square", "stuck_wheel@20"),
                                        ("door", "encoder_dropout@5")])
def test_streamed_metrics_equal_the_whole_run_evaluation(path, fault):
    """MetricsStream folds blocks (here of 97 periods, to cross many block edges) into the
    same document :func:`evaluate` computes from the whole run, and the same for the
    odometry's metrics."""
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.metrics import MetricsStream, evaluate, odometry_metrics
    from chairpilot.simulation.harness import simulate_run

    d = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")
    run = simulate_run(d, path, controller="pid", faults=[fault] if fault else [])
    recs = run.result.records
    ft = float(fault.split("@")[1]) if fault else None
    truth = MetricsStream(run.trajectory, fault_time_s=ft, block=97)
    odo = MetricsStream(run.trajectory, odometry=True, block=97)
    for r, q in zip(recs, run.truth):
        truth.add(r.t, r.ref_time, q[0], q[1], q[2], q[3])
        odo.add(r.t, r.ref_time, r.x, r.y, r.theta, r.v)
    det = run.result.events.fault_detected_s if fault else None
    got = truth.result(fault_detected_t=det, aborted=not run.result.events.completed)
    want = evaluate(run.trajectory, t=run.t, ref_time=run.ref_time, x=run.truth[:, 0],
                    y=run.truth[:, 1], theta=run.truth[:, 2], v=run.truth[:, 3],
                    fault_time_s=ft, fault_detected_t=det,
                    aborted=not run.result.events.completed)
    assert set(got) == set(want)
    for k, v in want.items():
        if isinstance(v, float):
            assert got[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k
        else:
            assert got[k] == v, k
    if fault:
        assert want["stopped_s"] is not None
    o_want = odometry_metrics(run.trajectory, t=run.t, ref_time=run.ref_time,
                              x=[r.x for r in recs], y=[r.y for r in recs],
                              theta=[r.theta for r in recs], v=[r.v for r in recs])
    o_got = odo.result()
    assert set(o_got) == set(o_want)
    for k, v in o_want.items():
        assert o_got[k] == (pytest.approx(v, rel=1e-12, abs=1e-15) if isinstance(v, float)
                            else v), k


def test_a_simulated_run_without_records_streams_its_metrics():
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.harness import simulate_run

    d = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")
    kept = simulate_run(d, "door", controller="pid").metrics
    streamed = simulate_run(d, "door", controller="pid", keep_records=False)
    assert streamed.result.records == () and streamed.truth.shape == (0, 5)
    for k, v in kept.items():
        if isinstance(v, float) and not k.startswith("step_us"):
            assert streamed.metrics[k] == pytest.approx(v, rel=1e-12, abs=1e-15), k


@pytest.mark.parametrize("chunk", [1, 7, 64, 512, 5000])
def test_cross_track_does_not_depend_on_the_chunk_size(chunk):
    """Any chunk size gives the brute-force minimum's bits (the chunks only prune)."""
    rng = np.random.default_rng(21)
    tr = square_trajectory(side=3.0, limits=LIM)
    ext = extended_path(tr.path_xy)
    k = np.linspace(0, len(tr.x) - 1, 300).astype(int)
    runs = np.column_stack([tr.x[k], tr.y[k]])[None] + rng.normal(0, 0.3, (8, 300, 2))
    want, want_signed = _brute_cross_track(runs, ext)
    got = point_to_polyline(runs, ext, chunk=chunk)
    signed = point_to_polyline(runs, ext, signed=True, chunk=chunk)
    assert np.array_equal(got.view(np.int64), want.view(np.int64))
    assert np.array_equal(signed.view(np.int64), want_signed.view(np.int64))
