"""The bidirectional square on the simulated chair (chairpilot.simulation.bsp)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chairpilot.design.calibration.square import predict_return
from chairpilot.simulation.bsp import bidirectional_square, drive_square, write_runs_csv
from chairpilot.hw_io.errors import HardwareError
from chairpilot.runtime.model import Geometry

NOMINAL = Geometry(0.35, 0.35, 0.55)
TRUE = Geometry(0.349734, 0.350266, 0.528661)


@pytest.fixture(scope="module")
def paper_runs():
    return bidirectional_square(TRUE, NOMINAL, side=8.0, speed=0.3, runs=1, seed=4)


def test_odometry_believes_it_returned(paper_runs):
    for r in paper_runs.runs:
        assert math.hypot(r.x_odo, r.y_odo) < 0.004  # stops within the 3 mm tolerance
        assert r.theta_odo == pytest.approx(4 * (-0.5 if r.direction == "cw" else 0.5) * math.pi,
                                            abs=2e-3)


def test_true_return_matches_the_exact_procedure_model(paper_runs):
    for r in paper_runs.runs:
        assert math.hypot(r.x, r.y) > 0.5  # the paper's chair is far off after 32 m
        px, py = predict_return(TRUE, NOMINAL, side=8.0, direction=r.direction,
                                x_odo=r.x_odo, y_odo=r.y_odo)
        assert math.hypot(px - r.x, py - r.y) < 1.5e-3


def test_right_turns_for_cw_and_left_for_ccw(paper_runs):
    cw, ccw = paper_runs.runs
    assert cw.direction == "cw" and np.min(cw.trajectory[:, 1]) < -7.0
    assert ccw.direction == "ccw" and np.max(ccw.trajectory[:, 1]) > 7.0
    assert cw.theta < -5.5 and ccw.theta > 5.5


def test_trajectory_ends_at_the_reported_return(paper_runs):
    r = paper_runs.runs[0]
    assert tuple(r.trajectory[0]) == (0.0, 0.0, 0.0)
    assert tuple(r.trajectory[-1, :2]) == (r.x, r.y)
    assert r.trajectory.shape == r.odometry.shape == (r.steps + 1, 3)


def test_a_chair_with_the_nominal_geometry_returns_to_its_odometry_end():
    r = drive_square(NOMINAL, NOMINAL, direction="ccw", side=3.0, record=False)
    assert math.hypot(r.x - r.x_odo, r.y - r.y_odo) < 1e-3


def test_counters_wrap_without_changing_the_result():
    """16-bit counters wrap several times per leg; the odometry must not notice (H3)."""
    g16 = Geometry(0.35, 0.35, 0.55, ticks_per_rev=4096, counter_bits=16)
    g32 = Geometry(0.35, 0.35, 0.55, ticks_per_rev=4096, counter_bits=32)
    t16 = Geometry(0.3497, 0.3503, 0.53, ticks_per_rev=4096, counter_bits=16)
    t32 = Geometry(0.3497, 0.3503, 0.53, ticks_per_rev=4096, counter_bits=32)
    a = drive_square(t16, g16, direction="cw", side=8.0, rng=np.random.default_rng(1),
                     record=False)
    b = drive_square(t32, g32, direction="cw", side=8.0, rng=np.random.default_rng(1),
                     record=False)
    assert (a.x, a.y, a.x_odo, a.y_odo) == (b.x, b.y, b.x_odo, b.y_odo)


def test_noise_is_seeded_and_scatters_the_returns():
    kw = dict(side=4.0, runs=3, noise=1.0, record=False)
    a = bidirectional_square(TRUE, NOMINAL, seed=7, **kw)
    b = bidirectional_square(TRUE, NOMINAL, seed=7, **kw)
    c = bidirectional_square(TRUE, NOMINAL, seed=8, **kw)
    xa = [(r.x, r.y) for r in a.runs]
    assert xa == [(r.x, r.y) for r in b.runs]
    assert xa != [(r.x, r.y) for r in c.runs]
    cw = np.array(xa[:3])
    assert np.std(cw[:, 0]) > 1e-3  # run-to-run scatter of a few mm or more


def test_write_runs_csv(tmp_path, paper_runs):
    p = tmp_path / "runs.csv"
    write_runs_csv(p, paper_runs.runs)
    lines = p.read_text().splitlines()
    assert lines[0] == "direction,x,y,x_odo,y_odo"
    assert lines[1].startswith("cw,") and lines[2].startswith("ccw,")
    assert float(lines[1].split(",")[1]) == pytest.approx(paper_runs.runs[0].x, abs=1e-9)
    assert [x.name for x in tmp_path.iterdir()] == ["runs.csv"]  # no temporary left behind


@pytest.mark.parametrize("kw", [dict(direction="left"), dict(direction="cw", side=-1.0),
                                dict(direction="cw", speed=float("nan")),
                                dict(direction="cw", noise=-1.0)])
def test_bad_options_are_refused(kw):
    with pytest.raises(HardwareError):
        drive_square(TRUE, NOMINAL, **kw)


def test_the_heading_hold_wraps_with_the_runtime_convention():
    """The leg controller's heading error is chairpilot.runtime.numerics.wrap_angle (one wrap, (-pi, pi]):
    a ccw run whose odometric heading passes +pi and 2 pi holds its legs as well as a cw run
    passing -pi; the heading at the end is the fourth turn, not a wrapped copy of it."""
    import chairpilot.simulation.bsp as bsp
    from chairpilot.runtime.metrics import point_to_polyline
    from chairpilot.runtime.numerics import wrap_angle

    assert bsp.wrap_angle is wrap_angle and not hasattr(bsp, "_wrap")
    for d, sign in (("ccw", 1.0), ("cw", -1.0)):
        r = drive_square(NOMINAL, NOMINAL, direction=d, side=2.0, record=True)
        assert r.theta_odo == pytest.approx(sign * 2 * math.pi, abs=2e-3)
        # every leg, also those at headings +-pi and +-3pi/2, stays on its odometric line
        square = np.array([[0, 0], [2, 0], [2, 2 * sign], [0, 2 * sign], [0, 0]], float)
        assert np.max(point_to_polyline(r.odometry[:, :2], square)) < 5e-3
        assert math.hypot(r.x_odo, r.y_odo) < 4e-3


def test_simulated_truth_is_the_papers_deviation_of_any_nominal():
    from chairpilot.simulation.bsp import PAPER_TRUE_GEOMETRY, simulated_true_geometry

    t = simulated_true_geometry(NOMINAL)
    assert (t.d_right, t.d_left, t.wheelbase) == PAPER_TRUE_GEOMETRY  # exactly (3.7)
    own = Geometry(0.32, 0.32, 0.6, ticks_per_rev=2048, counter_bits=16)
    o = simulated_true_geometry(own)
    assert o.wheelbase / own.wheelbase == pytest.approx(0.528661 / 0.55, rel=1e-12)
    assert o.d_right / own.d_right == pytest.approx(0.349734 / 0.35, rel=1e-12)
    assert (o.ticks_per_rev, o.counter_bits) == (2048, 16)


def test_write_runs_csv_records_side_and_nominal(tmp_path, paper_runs):
    p = tmp_path / "runs.csv"
    write_runs_csv(p, paper_runs.runs, side=8.0, nominal=NOMINAL)
    lines = p.read_text().splitlines()
    assert lines[0] == ("direction,x,y,x_odo,y_odo,side,d_right_nominal,d_left_nominal,"
                        "wheelbase_nominal")
    assert all(line.endswith(",8.0,0.35,0.35,0.55") for line in lines[1:])


def test_progress_and_bound():
    from chairpilot.simulation.bsp import MAX_PERIODS, estimated_periods

    seen = []
    res = bidirectional_square(TRUE, NOMINAL, side=2.0, runs=2, record=False,
                               progress=lambda done, total: seen.append((done, total)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]
    n = estimated_periods(side=2.0, speed=0.3, runs=2, ts=0.02)
    assert 0.8 * n < sum(r.steps for r in res.runs) < 1.2 * n  # the estimate is the real cost
    assert estimated_periods(side=100.0, speed=0.01, runs=2, ts=0.02) > MAX_PERIODS
    with pytest.raises(HardwareError, match="the bound is"):
        bidirectional_square(TRUE, NOMINAL, side=100.0, speed=0.01, runs=2, record=False)


@pytest.mark.parametrize("kw, match", [
    (dict(speed=1.3), r"speed 1.3 m/s is not in \(0, 1.2\] m/s"),
    (dict(side=1.0), r"side 1.0 m is not in \[1.1, 100\] m"),
    (dict(side=101.0), r"side 101.0 m is not in \[1.1, 100\] m"),
    (dict(runs=0), r"runs 0 is not a whole number"),
    (dict(runs=1000, side=50.0), "the bound is"),
])
def test_check_plan_refuses_what_a_chair_cannot_drive(kw, match):
    from chairpilot.simulation.bsp import check_plan

    args = dict(side=8.0, speed=0.3, runs=5, ts=0.02, nominal=NOMINAL, v_max=1.2)
    assert check_plan(**args) == []
    with pytest.raises(HardwareError, match=match):
        check_plan(**{**args, **kw})


def test_check_plan_warns_of_a_short_side():
    from chairpilot.simulation.bsp import check_plan

    w = check_plan(side=1.5, speed=0.3, runs=5, ts=0.02, nominal=NOMINAL, v_max=1.2)
    assert len(w) == 1 and "short" in w[0]
