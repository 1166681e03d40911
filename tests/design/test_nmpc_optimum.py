"""The NMPC tracker's design: the lag fit, the numpy scheme against the converged optimum
(CasADi + Ipopt), the generated C against the numpy scheme, and the closed loop."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("casadi")
pytest.importorskip("scipy")

from chairpilot.design.control.nmpc import nmpc_params, optimal_plan, plan_cost, sampled_lag  # noqa: E402
from chairpilot.runtime.artefact import load_design  # noqa: E402
from chairpilot.runtime.nmpc import (feasible_previous, initial_state, nmpc_cold, nmpc_solve,  # noqa: E402
                          reference_horizon, unwrap_to)
from chairpilot.runtime.trajectory import load_path  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
TRAINED = ROOT / "tests" / "data" / "drive" / "trained_design.json"
CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


@pytest.fixture(scope="module")
def design():
    return load_design(TRAINED)


@pytest.fixture(scope="module")
def params(design):
    return nmpc_params(design, controller="nn")


def test_the_lag_fits_the_drive_loops(design, params):
    """The fitted second-order lags follow the loops' closed-loop responses within a few
    percent of the step, have unit gain and are stable."""
    for lag in (params.lag_v, params.lag_w):
        assert lag.fit_rms < 0.08
        a, b = lag.a, lag.b
        assert np.max(np.abs(np.linalg.eigvals(a))) < 1.0
        gain = np.linalg.solve(np.eye(2) - a, b)[0]
        assert gain == pytest.approx(1.0, abs=1e-9)
    a, b = sampled_lag(params.lag_v.wn, params.lag_v.zeta, design.ts)
    assert np.allclose(a, params.lag_v.a) and np.allclose(b, params.lag_v.b)


def _problem(design, params, name: str):
    """(s0, ref, plan): sample problems -- on a straight with an offset, in a corner, from
    rest, and far off the path (30 cm, 0.3 rad) where 16 hard constraints are active."""
    traj = load_path("square", limits=design.limits)
    p = params
    if name == "offset":
        t, d, v = 12.0, (0.0, 0.05, 0.0), None
    elif name == "corner":
        t, d, v = 21.5, (0.02, -0.03, 0.05), None
    elif name == "start":  # at rest at the start of the path
        t, d, v = 0.5, (0.0, 0.0, 0.0), 0.0
    else:  # far off the path, slow: the rate and turn limits are active
        t, d, v = 12.0, (0.0, 0.3, 0.3), 0.2
    ref = reference_horizon(traj, t, p.horizon, p.ts)
    pose = ref[0, :3] + np.array(d)
    vr = ref[0, 3] if v is None else v
    wr = ref[0, 4] if v is None else 0.0
    plan = nmpc_cold(p, pose, u0=(vr, wr), v0=vr, w0=wr)
    plan, ref = unwrap_to(plan, ref, float(pose[2]))
    return initial_state(plan, pose, vr, wr), ref, plan


@pytest.mark.parametrize("name", ["offset", "corner", "start", "limits"])
def test_a_few_periods_reach_the_converged_optimum(design, params, name):
    """On a fixed problem, the real-time iterations (one Gauss-Newton step of 12 interior-point
    iterations each) reach Ipopt's converged optimum after a few periods: the cost within
    1e-6 relative, the commands within 1e-4 (and the constraints the optimum holds active
    are active)."""
    p = params
    s0, ref, plan = _problem(design, p, name)
    u_prev = feasible_previous(p, plan.u_prev)
    u_opt, s_opt = optimal_plan(p, s0, ref, u_prev)
    best = plan_cost(p, s_opt, u_opt, ref, u_prev)
    first = None
    for _ in range(4):
        res = nmpc_solve(p, s0, ref, plan)
        assert res.ok
        plan = res.plan._replace(u_prev=u_prev, u_prev2=u_prev)
        cost = plan_cost(p, res.plan.s, res.plan.u, ref, u_prev)
        first = cost if first is None else first
    assert cost == pytest.approx(best, rel=1e-6)
    assert np.max(np.abs(res.plan.u - u_opt)) < 1e-4
    if name == "limits":
        from chairpilot.runtime.nmpc import _a_mul, constraint_bounds

        lo, hi = constraint_bounds(p, u_prev)
        ax = _a_mul(p.limits.half_track, u_opt).reshape(-1)
        active = (np.abs(ax - hi) < 1e-6) | (np.abs(ax - lo) < 1e-6)
        assert active.sum() >= 10
    assert first <= plan_cost(p, _problem(design, p, name)[2].s, _problem(design, p, name)[2].u,
                              ref, u_prev)


@pytest.fixture(scope="module")
def short_horizon():
    """The stored trained design and its NMPC's parameters at N = 20 (the lags fitted once
    for the four problems)."""
    d = load_design(ROOT / "tests" / "data" / "designs" / "trained.json")
    return d, nmpc_params(d, controller="nn", horizon=20)


@pytest.mark.parametrize("name", ["offset", "corner", "start", "limits"])
def test_at_a_horizon_shorter_than_the_designs_the_first_command_reaches_the_optimum(
        short_horizon, name):
    """The stored trained design at N = 20 instead of its 25 (the last node weighing 50): after
    a few periods the first command, the one issued, is within 1e-4 of Ipopt's converged
    optimum and the cost within 1e-5 relative (measured: 1.7e-5 and 6.4e-6 on the problem with
    16 active limits, where the last commands stay up to 1.4e-2 from the optimum after 12
    interior-point iterations; 1.2e-5 with 16 iterations)."""
    d, p = short_horizon
    s0, ref, plan = _problem(d, p, name)
    u_prev = feasible_previous(p, plan.u_prev)
    u_opt, s_opt = optimal_plan(p, s0, ref, u_prev)
    best = plan_cost(p, s_opt, u_opt, ref, u_prev)
    for _ in range(4):
        res = nmpc_solve(p, s0, ref, plan)
        assert res.ok
        plan = res.plan._replace(u_prev=u_prev, u_prev2=u_prev)
    assert plan_cost(p, res.plan.s, res.plan.u, ref, u_prev) == pytest.approx(best, rel=1e-5)
    assert np.max(np.abs(res.plan.u[0] - u_opt[0])) < 1e-4


def test_with_obstacles_a_few_periods_reach_the_converged_optimum(design, params):
    """The soft clearance with fixed half-planes (a wall 5 cm beside the footprint on the
    "offset" problem, closer than the margin): the real-time iterations reach Ipopt's optimum
    of the same cost (the smoothed slack penalty as a residual) after a few periods, and the
    wall moves the optimum's plan away from it (less shortfall than the optimum without
    it)."""
    from chairpilot.runtime.nmpc import circle_centres

    p = params
    s0, ref, plan = _problem(design, p, "offset")
    u_prev = feasible_previous(p, plan.u_prev)
    # a wall parallel to the reference's heading, 5 cm left of the footprint at the start
    th = float(ref[0, 2])
    nrm = np.array([np.sin(th), -np.cos(th)])  # pointing from the wall to the chair
    o = s0[:2] - nrm * (float(np.max(p.obstacles.corners[:, 1])) + 0.05)
    nodes = p.obstacles.nodes(p.horizon)
    hp = np.zeros((len(nodes), p.obstacles.circles * p.obstacles.halfplanes, 3))
    hp[:, :, 0:2] = nrm
    hp[:, :, 2] = float(nrm @ o)
    hp[:, 1::2] = [1.0, 0.0, -1e6]  # the second slot unused
    u_opt, s_opt = optimal_plan(p, s0, ref, u_prev, halfplanes=hp)
    best = plan_cost(p, s_opt, u_opt, ref, u_prev, halfplanes=hp)
    for _ in range(6):
        res = nmpc_solve(p, s0, ref, plan, hp)
        assert res.ok
        plan = res.plan._replace(u_prev=u_prev, u_prev2=u_prev)
    cost = plan_cost(p, res.plan.s, res.plan.u, ref, u_prev, halfplanes=hp)
    assert cost == pytest.approx(best, rel=1e-6)
    assert np.max(np.abs(res.plan.u - u_opt)) < 1e-4
    u_free, s_free = optimal_plan(p, s0, ref, u_prev)
    centres, radius = p.obstacles.cover()

    def shortfall(s):  # the circles' summed shortfall from the margin over the horizon
        c = circle_centres(p, s[nodes]) @ nrm - nrm @ o - radius
        return float(np.sum(np.maximum(0.0, p.obstacles.margin_m - c)))
    # (within 0.4 s the lags let the chair move a little only: about 2 % less shortfall)
    assert shortfall(s_opt) < 0.99 * shortfall(s_free)


@pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc, clang) on the PATH")
def test_generated_c_replays_the_numpy_scheme(params, tmp_path, monkeypatch):
    """chairpilot codegen --tracker nmpc's C gives the numpy scheme's plan on its recorded
    vectors (a closed loop with limits active) to 1e-9."""
    from chairpilot.design.codegen.nmpc_step import generate_nmpc
    from chairpilot.runtime.nmpc_engine import load_nmpc_engine

    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    m = generate_nmpc(params, tmp_path / "c", n_vectors=60)
    assert m["n_vectors"] == 60
    eng = load_nmpc_engine(tmp_path / "c", params)
    vec = np.load(tmp_path / "c" / "nmpc_vectors.npz")
    worst = max(float(np.max(np.abs(eng.eval(i) - o))) for i, o in zip(vec["ins"], vec["outs"]))
    assert worst < 1e-9
    # the limits were active along the recorded run (the vectors test them)
    n = params.horizon
    v0 = vec["outs"][:, 0]
    assert np.max(np.abs(np.diff(v0))) == pytest.approx(params.limits.a_max * params.ts,
                                                        rel=1e-3)
    # the obstacle's clearance acted along the run: with its half-planes unused the C's plan
    # differs (and then equals the numpy scheme's without obstacles)
    from chairpilot.runtime.nmpc_engine import halfplane_size

    nh = halfplane_size(params)
    assert nh == 5 * params.obstacles.circles * params.obstacles.halfplanes * 3
    moved = 0
    for i, o in zip(vec["ins"], vec["outs"]):
        j = i.copy()
        j[-nh:].reshape(-1, 3)[:] = [1.0, 0.0, -1e6]
        moved += float(np.max(np.abs(eng.eval(j)[:2 * n] - o[:2 * n]))) > 1e-4
    assert moved >= 10
    # a changed parameter is refused
    other = params.__class__(**{**params.__dict__, "horizon": n + 1})
    from chairpilot.runtime.cengine import CEngineError

    with pytest.raises(CEngineError, match="fingerprint"):
        load_nmpc_engine(tmp_path / "c", other)


@pytest.mark.slow  # one more C library generated and compiled
@pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc, clang) on the PATH")
def test_generated_c_replays_the_numpy_scheme_at_a_horizon_shorter_than_the_designs(
        tmp_path, monkeypatch):
    """At a horizon shorter than the design's (the stored trained design at N = 20 instead
    of 25: the last node weighing 50) the C gives the numpy scheme's plan to 1e-9 too."""
    from chairpilot.design.codegen.nmpc_step import generate_nmpc
    from chairpilot.runtime.nmpc_engine import load_nmpc_engine

    stored = load_design(ROOT / "tests" / "data" / "designs" / "trained.json")
    short = nmpc_params(stored, controller="nn", horizon=20)
    assert short.weights.terminal == 50.0
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    generate_nmpc(short, tmp_path / "c", n_vectors=30)
    eng = load_nmpc_engine(tmp_path / "c", short)
    vec = np.load(tmp_path / "c" / "nmpc_vectors.npz")
    worst = max(float(np.max(np.abs(eng.eval(i) - o))) for i, o in zip(vec["ins"], vec["outs"]))
    assert worst < 1e-9


@pytest.mark.slow  # two door runs (numpy NMPC): the default suite runs NMPC on the door in
# tests/chairpilot/test_cli_nmpc.py
def test_nmpc_tracks_the_door_closer_than_kanayama(design, params):
    """The closed loop on the simulated chair (lock-step, the budget not enforced): the door
    passes with at most 0.6 x Kanayama's max cross-track and no smaller clearance, no
    fallback, no larger jerk of the true speed or turn rate while the path is followed, and
    no larger final position error."""
    from chairpilot.runtime.nmpc import NmpcTracker
    from chairpilot.simulation.harness import simulate_run

    def jerks(run):
        on = (run.ref_time > 0.0) & (run.ref_time < run.trajectory.duration)
        j = np.diff(run.truth[:, 3:5], 2, axis=0) / design.ts ** 2
        return np.max(np.abs(j[on[1:-1]]), axis=0)

    kan_run = simulate_run(design, "door", controller="nn")
    nm_run = simulate_run(design, "door", controller="nn",
                          tracker_strategy=NmpcTracker(params, enforce_budget=False))
    kan, nm = kan_run.metrics, nm_run.metrics
    assert np.all(jerks(nm_run) <= jerks(kan_run))
    assert nm["final_position_error_m"] <= kan["final_position_error_m"]
    assert nm["completed"] and kan["completed"]
    assert nm["max_cross_track_m"] <= 0.6 * kan["max_cross_track_m"]
    assert nm["min_door_clearance_m"] >= kan["min_door_clearance_m"]
    assert nm["tracker"] == "nmpc" and nm["tracker_fallbacks"] == 0
    assert nm["tracker_solve_ms_max"] > 0 and kan["tracker"] == "kanayama"


def _box_straight(tmp_path):
    """A 10 m straight and a world whose box the chair's footprint passes 4.5 cm from."""
    from chairpilot.runtime.world import parse_world

    path = tmp_path / "line.csv"
    path.write_text("x,y\n0,0\n5,0\n10,0\n", encoding="utf-8")
    world = parse_world("[[obstacle]]\npolygon = [[2.5, 0.37], [3.5, 0.37], [3.5, 1.0], "
                        "[2.5, 1.0]]")
    return path, world


def _nmpc_box_run(design, params, tmp_path) -> dict:
    """The metrics of the NMPC with the world on :func:`_box_straight` (the monitor on)."""
    from chairpilot.runtime.nmpc import NmpcTracker, obstacle_map
    from chairpilot.simulation.harness import simulate_run

    path, world = _box_straight(tmp_path)
    return simulate_run(design, str(path), controller="nn", world=world, keep_records=False,
                        tracker_strategy=NmpcTracker(params, enforce_budget=False,
                                                     obstacles=obstacle_map(world))).metrics


def _assert_passes_the_box(nm: dict, params) -> None:
    assert nm["min_obstacle_clearance_m"] >= params.obstacles.margin_m
    assert nm["completed"] and nm["tracker_fallbacks"] == 0 and nm["collisions"] == 0
    assert nm["monitor_stops"] == 0


def test_nmpc_slowed_by_the_monitor_passes_a_box(design, params, tmp_path):
    """The collision monitor slows the NMPC's command to half before the box (its factor
    below 1): the NMPC keeps planning from its own command, not the one the monitor scaled
    down (taken for its own, the command shrank period after period to a standstill 1 m
    before the box and the tracking check faulted as the reference ran on). It swerves,
    keeps the circles' margin, completes with no fallback and no monitor stop."""
    _assert_passes_the_box(_nmpc_box_run(design, params, tmp_path), params)


@pytest.mark.slow  # four runs of about 20 s (numpy NMPC) each
def test_nmpc_keeps_its_margin_from_a_box_that_kanayama_passes_too_close(design, params,
                                                                         tmp_path):
    """A straight whose footprint passes 4.5 cm from a box (the world file's obstacle): the
    NMPC with the world keeps the circles' margin (the footprint at least as far), completes
    the path with no fallback; Kanayama passes closer than the margin (the collision monitor
    stops it). On the door (its world) the NMPC's clearance is no smaller than without the
    world's obstacles."""
    from chairpilot.runtime.nmpc import NmpcTracker, obstacle_map
    from chairpilot.runtime.world import load_world
    from chairpilot.simulation.harness import simulate_run

    path, world = _box_straight(tmp_path)
    kan = simulate_run(design, str(path), controller="nn", world=world).metrics
    assert kan["min_obstacle_clearance_m"] < params.obstacles.margin_m
    _assert_passes_the_box(_nmpc_box_run(design, params, tmp_path), params)
    door = load_world(ROOT / "tests" / "data" / "worlds" / "door.toml")
    with_world = simulate_run(design, "door", controller="nn", world=door,
                              tracker_strategy=NmpcTracker(params, enforce_budget=False,
                                                           obstacles=obstacle_map(door)))
    without = simulate_run(design, "door", controller="nn", world=door,
                           tracker_strategy=NmpcTracker(params, enforce_budget=False))
    a, b = with_world.metrics, without.metrics
    assert a["completed"] and a["tracker_fallbacks"] == 0
    assert a["min_obstacle_clearance_m"] >= b["min_obstacle_clearance_m"] - 1e-4
    assert a["min_door_clearance_m"] >= b["min_door_clearance_m"] - 1e-4
