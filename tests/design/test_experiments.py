"""Experiments of the main job (chairpilot.design.report.experiments), short versions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from conftest import with_stand_in_controllers
from chairpilot.design.report import experiments as ex
from chairpilot.runtime.model import Geometry, load_model


@pytest.fixture(scope="module")
def model():
    return load_model()


@pytest.fixture(scope="module")
def untrained(tmp_path_factory, model):
    return ex.design_stage(model, tmp_path_factory.mktemp("exp"))


@pytest.fixture(scope="module")
def design(tmp_path_factory, untrained):
    """The verified design with the design stage's reference PI pair as ``pid`` and small seeded
    random weights as ``nn`` (no training: fast, independent of it)."""
    from chairpilot.runtime.artefact import dump_artefact

    doc = untrained.to_dict()
    doc = with_stand_in_controllers(doc, seed=0)
    return dump_artefact(tmp_path_factory.mktemp("exp") / "design.json", doc)


def test_coupling_index_of_a_diagonal_system_is_zero():
    P = np.zeros((3, 2, 2), complex)
    P[:, 0, 0], P[:, 1, 1] = 1.0, 2.0
    assert np.all(ex.coupling_index(P) == 0.0)
    P[:, 0, 1] = 0.5
    np.testing.assert_allclose(ex.coupling_index(P)[:, 0], 0.5)


def test_decoupling_analysis_shows_the_compensator_decouples(untrained):
    a = ex.decoupling_analysis(untrained, n_freq=60, t_end=2.0)
    assert a.coupling["G0"].shape == (60, 2)
    # G0 is coupled by several per cent; the triangular P0 has no P12 at all
    assert a.peak_coupling["G0"] > 0.05
    assert np.max(a.coupling["P0"][:, 0]) < 1e-9
    # G0 D V is diagonal up to the reduction of c, G0 behind the discrete K nearly so
    assert a.peak_coupling["P_D"] < 1e-2
    assert a.step_interaction["G0"] > 0.03
    assert a.step_interaction["G0 K"] < 0.2 * a.step_interaction["G0"]
    # the discrete decoupled model reproduces the diagonal step responses of G0 K
    np.testing.assert_allclose(a.steps["P_D model"][:, 0, 0], a.steps["G0 K"][:, 0, 0],
                               atol=0.02 * np.max(a.steps["G0 K"][:, 0, 0]))


def test_calibration_experiment_recovers_the_true_geometry(tmp_path, model):
    from chairpilot.runtime.artefact import load_calibration

    cal = ex.calibration_experiment(model, tmp_path, side=4.0, runs=2, noise=0.0, speed=0.4)
    assert (tmp_path / "runs.csv").read_text().startswith("direction,x,y")
    art = load_calibration(tmp_path / "calibration.json")
    assert art.wheelbase.value == pytest.approx(cal.true.wheelbase, abs=2e-4)
    assert abs(cal.true.wheelbase - cal.nominal.wheelbase) > 0.02  # it had to move
    assert cal.calibrated.d_right - cal.calibrated.d_left == pytest.approx(
        cal.true.d_right - cal.true.d_left, abs=2e-5)
    before, after = cal.return_error_stats("before"), cal.return_error_stats("after")
    for d in ("cw", "ccw"):
        assert after[d]["mean_m"] < 0.2 * before[d]["mean_m"]


def test_drive_experiment_scores_and_envelope(design, model, monkeypatch):
    monkeypatch.setattr(ex, "ENVELOPE_QUICK", (2, 2))
    monkeypatch.setattr(ex, "_c_evaluation", lambda *a, **k: {})
    de = ex.drive_experiment(design, model, quick=True)
    assert de.n_plants == 4
    for c in ("nn", "pid"):
        env = de.envelope[c]
        assert np.all(env["min"] <= env["median"] + 1e-12)
        assert np.all(env["median"] <= env["max"] + 1e-12)
        assert all(math.isfinite(v) for v in de.scores[c]["nominal"].values())
        assert de.scores[c]["family_worst"]["iae_v"] >= de.scores[c]["nominal"]["iae_v"] - 1e-9
    # the PID loop settles on the nominal chair: small error at the end of each step
    y = de.nominal["pid"]
    k_v = int(6.9 / design.ts)
    assert y[k_v, 0] == pytest.approx(de.target[k_v, 0], abs=0.02)


@pytest.fixture(scope="module")
def short_square(model):
    from chairpilot.runtime.trajectory import square_trajectory

    return square_trajectory(side=2.0, speed=0.4, corner_radius=0.5, limits=model.limits,
                             wheelbase=model.geometry.wheelbase)


def test_tracking_run_measures_on_the_true_pose(design, model, short_square):
    r = ex.tracking_run(design, model, short_square, controller="pid")
    assert r.metrics["completed"]
    assert r.pose.shape == r.odometry.shape == (len(r.t), 3)
    assert r.cross_track.shape == r.t.shape
    assert np.all(np.abs(r.signed_cross_track) == r.cross_track)
    assert r.metrics["max_cross_track_m"] == pytest.approx(np.max(r.cross_track), abs=1e-12)
    assert r.metrics["max_cross_track_moving_m"] <= r.metrics["max_cross_track_m"] + 1e-12
    assert r.clearance is None
    # nominal geometry everywhere: odometry and truth agree to encoder resolution
    assert np.max(np.abs(r.pose[:, :2] - r.odometry[:, :2])) < 5e-3


def test_tracking_run_with_a_wrong_geometry_drifts_and_calibration_fixes_it(design, model,
                                                                             short_square):
    from chairpilot.simulation.bsp import PAPER_TRUE_GEOMETRY

    true = Geometry(*PAPER_TRUE_GEOMETRY)
    bad = ex.tracking_run(design, model, short_square, controller="pid", true_geometry=true)
    good = ex.tracking_run(design, model, short_square, controller="pid", true_geometry=true,
                           odometry_geometry=true)
    assert bad.metrics["final_position_error_m"] > 0.05
    assert good.metrics["final_position_error_m"] < 0.3 * bad.metrics["final_position_error_m"]
    # the odometry believes it followed the path in both cases
    assert np.max(np.abs(bad.pose[-1, :2] - bad.odometry[-1, :2])) > 0.05


def test_tracking_run_door_reports_clearance(design, model):
    from chairpilot.runtime.trajectory import door_trajectory

    tr = door_trajectory(limits=model.limits, wheelbase=model.geometry.wheelbase)
    r = ex.tracking_run(design, model, tr, controller="pid")
    assert r.clearance is not None and np.any(np.isfinite(r.clearance))
    assert np.nanmin(r.clearance) == pytest.approx(r.metrics["min_door_clearance_m"], abs=1e-9)
    assert 0.0 < r.metrics["min_door_clearance_m"] <= 0.125 + 1e-9


def test_montecarlo_experiment_structure(design, model, short_square):
    from chairpilot.runtime.trajectory import Door, door_trajectory

    door = door_trajectory(limits=model.limits, door=Door(wall_x=3.0), lane_start=0.5,
                           lane_end=2.5, stop_x=4.0)
    mc = ex.montecarlo_experiment(design, model, seed=3, sizes=(1, 2),
                                  trajectories={"square": short_square, "door": door})
    assert mc["n_plants"] == 3
    for task in ("square", "door"):
        for c in ("nn", "pid"):
            m = mc[task][c]
            assert m["max_cross_track_m"].shape == (3,)
            assert np.all(np.isfinite(m["max_cross_track_m"]))
    assert "min_door_clearance_m" in mc["door"]["pid"]
    assert "min_door_clearance_m" not in mc["square"]["pid"]
    s = ex.summarise(mc["door"]["pid"]["min_door_clearance_m"])
    assert s["min"] <= s["median"] <= s["max"]


def test_experiments_run_the_engines_not_loops_of_their_own():
    """The closed loops of the experiments are the project's engines (chairpilot.simulation.drive_loop,
    chairpilot.simulation.harness, chairpilot.simulation.batch) and the cross-track is chairpilot.runtime.metrics'."""
    import inspect

    src = inspect.getsource(ex)
    for call in ("drive_step(", "plant_step(", "tracker_step(", "limit_velocity(",
                 "pose_update(", "cKDTree", "def _signed_cross_track"):
        assert call not in src, call


def test_drive_experiment_is_the_velocity_loop_of_the_chair(design, model, monkeypatch):
    """The nominal responses equal, bit for bit, the runtime's drive step closed around the
    sampled nominal plant, period by period."""
    from chairpilot.runtime.drive import drive_coeffs, drive_init, drive_step
    from chairpilot.simulation.plant import SampledPlant, plant_init, plant_output, plant_step

    monkeypatch.setattr(ex, "ENVELOPE_QUICK", (1, 1))
    monkeypatch.setattr(ex, "_c_evaluation", lambda *a, **k: {})
    de = ex.drive_experiment(design, model, quick=True)
    for ctrl in ("nn", "pid"):
        coeffs = drive_coeffs(design, ctrl)
        sp = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
        st, x = drive_init(coeffs), plant_init(sp)
        want = np.empty_like(de.nominal[ctrl])
        for k, tg in enumerate(de.target):
            want[k] = plant_output(sp, x)
            u, st = drive_step(coeffs, st, tg, want[k])
            _, x = plant_step(sp, x, u)
        np.testing.assert_array_equal(de.nominal[ctrl], want)


def test_signed_cross_track_is_the_runtime_metric(design, model, short_square):
    from chairpilot.runtime.metrics import extended_path, point_to_polyline

    r = ex.tracking_run(design, model, short_square, controller="pid")
    want = point_to_polyline(r.pose[:, :2], extended_path(short_square.path_xy), signed=True)
    np.testing.assert_array_equal(r.signed_cross_track, want)
    assert np.any(r.signed_cross_track > 0) and np.any(r.signed_cross_track < 0)
