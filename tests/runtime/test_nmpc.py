"""The NMPC tracker's numpy scheme (chairpilot.runtime.nmpc): hard limits on the command, a fixed amount of
work per period, the Kanayama fallback on a failed or late solve, and the artefact section."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from chairpilot.runtime.artefact import ArtefactError
from chairpilot.runtime.model import TrackerGains
from chairpilot.runtime.nmpc import (NU, LagModel, NmpcLimits, NmpcParams, NmpcSolver, NmpcTracker,
                          NmpcWeights, _a_mul, constraint_bounds, constraint_matrix,
                          initial_state, nmpc_cold, nmpc_shift, nmpc_solve, nmpc_step,
                          reference_horizon, tracker_metrics)
from chairpilot.runtime.nmpc import PROGRESS_REACH_M, _within_reach  # the reach of the plan
from chairpilot.runtime.schema import Reader
from chairpilot.runtime.tracker import tracker_step
from chairpilot.runtime.trajectory import Trajectory

TS = 0.02
# sampled second-order lags close to what the design stage fits on the paper's chair
LAG_V = LagModel(a=np.array([[0.9949, 0.01934], [-0.5033, 0.9332]]),
                 b=np.array([0.0051, 0.5033]), wn=5.1, zeta=0.31, fit_rms=0.05)
LAG_W = LagModel(a=np.array([[0.9926, 0.01922], [-0.7269, 0.9208]]),
                 b=np.array([0.0074, 0.7269]), wn=6.1, zeta=0.30, fit_rms=0.05)


def params(**solver) -> NmpcParams:
    s = {"qp_iterations": 15, "violation_tol": 1e-3, "budget_ms": 10.0, **solver}
    return NmpcParams(
        horizon=20, ts=TS, lag_v=LAG_V, lag_w=LAG_W,
        weights=NmpcWeights(cross_track_m=0.005, progress_m=0.05, heading_rad=0.05,
                            speed_mps=0.2, turn_rate_radps=0.3, accel_mps2=0.8,
                            angular_accel_radps2=2.0, jerk_mps3=4.0, angular_jerk_radps3=10.0,
                            terminal=5.0),
        limits=NmpcLimits(v_max=1.2, w_max=1.5, a_max=0.8, alpha_max=2.0, wheel_speed_max=1.3,
                          half_track=0.275),
        solver=NmpcSolver(**s))


def line(speed: float = 0.5, duration: float = 10.0) -> Trajectory:
    t = np.arange(0.0, duration + TS / 2, TS)
    x = speed * t
    z = np.zeros_like(t)
    return Trajectory(t=t, x=x, y=z, theta=z, v=np.full_like(t, speed), w=z,
                      path_xy=np.stack([x, z], axis=1), name="line")


def test_constraint_matrix_products_use_its_band_structure():
    p = params()
    rng = np.random.default_rng(1)
    u = rng.normal(size=(p.horizon, NU))
    dense = constraint_matrix(p) @ u.reshape(-1)
    assert np.allclose(_a_mul(p.limits.half_track, u).reshape(-1), dense, rtol=0, atol=1e-15)


@pytest.mark.parametrize("offset", [0.0, 0.05, 0.5])
def test_the_first_command_keeps_every_hard_limit(offset):
    """A large lateral offset from rest asks for more than the chair may do: the command stays
    within v, w, rim-speed and acceleration limits (to the tolerance) all the same."""
    p = params()
    traj = line(speed=1.0)
    plan = nmpc_cold(p, (0.0, offset, 0.4))
    pose = (0.0, offset, 0.4)
    u_prev = np.zeros(2)
    for k in range(30):
        ref = reference_horizon(traj, k * TS, p.horizon, TS)
        res = nmpc_step(p, plan, pose, float(plan.s[1, 3]) if k else 0.0,
                        float(plan.s[1, 5]) if k else 0.0, ref)
        assert res.ok
        v, w = res.plan.u[0]
        lim = p.limits
        tol = p.solver.violation_tol
        assert abs(v) <= lim.v_max + tol and abs(w) <= lim.w_max + tol
        assert abs(v) + lim.half_track * abs(w) <= lim.wheel_speed_max + tol
        assert abs(v - u_prev[0]) <= lim.a_max * TS + tol
        assert abs(w - u_prev[1]) <= lim.alpha_max * TS + tol
        u_prev = res.plan.u[0].copy()
        plan = res.plan
        pose = tuple(plan.s[1, :3])


def test_work_per_period_is_fixed(monkeypatch):
    """Two linear solves per interior-point iteration, whatever the problem (a fixed worst
    case): an easy and a hard problem cost the same number of solves."""
    import chairpilot.runtime.nmpc as nmpc

    p = params(qp_iterations=7)
    calls = []
    real = np.linalg.solve

    def counting(a, b):
        calls.append(1)
        return real(a, b)
    monkeypatch.setattr(nmpc.np.linalg, "solve", counting)
    traj = line()
    for pose in ((0.0, 0.0, 0.0), (0.0, 1.0, 1.0)):
        calls.clear()
        plan = nmpc_cold(p, pose)
        nmpc_step(p, plan, pose, 0.0, 0.0, reference_horizon(traj, 1.0, p.horizon, TS))
        assert len(calls) == 2 * 7


def test_shift_keeps_the_plan_and_repeats_the_last_command():
    p = params()
    plan = nmpc_cold(p, (0.0, 0.0, 0.0), u0=(0.3, 0.1))
    u = plan.u.copy()
    u[:, 0] = np.arange(p.horizon)
    plan = plan._replace(u=u)
    sh = nmpc_shift(p, plan)
    assert np.array_equal(sh.u[:-1], u[1:]) and np.array_equal(sh.u[-1], u[-1])
    assert np.array_equal(sh.s[:-1], plan.s[1:])


def test_reference_horizon_holds_the_ends_and_pauses():
    traj = line(duration=1.0)
    ref = reference_horizon(traj, 0.9, 20, TS)
    assert ref[0, 0] == pytest.approx(0.45) and ref[-1, 0] == pytest.approx(0.5)
    paused = reference_horizon(traj, 0.5, 20, TS, advancing=False)
    assert np.all(paused[:, 0] == paused[0, 0])


def test_previous_command_out_of_limits_keeps_the_problem_feasible():
    """Kanayama may have issued a command beyond the limits: it is moved into them first, so
    the interior-point method always has a feasible problem and the result is usable."""
    p = params()
    plan = nmpc_cold(p, (0.0, 0.0, 0.0))._replace(u_prev=np.array([3.0, -4.0]))
    s0 = initial_state(plan, (0.0, 0.0, 0.0), 0.0, 0.0)
    res = nmpc_solve(p, s0, reference_horizon(line(), 0.0, p.horizon, TS), plan)
    assert res.ok and np.all(np.isfinite(res.plan.u))
    lo, hi = constraint_bounds(p, res.plan.u_prev2)
    assert np.all(res.plan.u_prev2 <= [1.2, 1.5]) and np.all(hi >= lo)


GAINS = TrackerGains(kx=1.0, ky=3.0, ktheta=2.0)


def still() -> float:
    """A timer that never advances (no test depends on the host's speed)."""
    return 0.0


def _step(tracker, state, pose=(0.0, 0.02, 0.0)):
    traj = line()
    ref = (0.5, 0.0, 0.0, 0.5, 0.0)
    return tracker.step(state, traj, 1.0, True, pose, 0.5, 0.0,
                        lambda: tracker_step(GAINS, pose, ref))


def test_a_non_finite_solve_uses_kanayama_and_restarts_cold():
    p = params()

    def broken(p, s0, ref, plan):
        res = nmpc_solve(p, s0, ref, plan)
        return res._replace(plan=res.plan._replace(u=res.plan.u * math.nan), ok=False)
    tracker = NmpcTracker(p, solve=broken, timer=still)
    out = _step(tracker, tracker.init((0.0, 0.02, 0.0)))
    kan = tracker_step(GAINS, (0.0, 0.02, 0.0), (0.5, 0.0, 0.0, 0.5, 0.0))
    assert out.fallback and (out.v, out.w) == pytest.approx(kan)
    assert np.all(np.isfinite(out.state.u)) and np.allclose(out.state.u_prev, kan)
    good = _step(NmpcTracker(p, timer=still), out.state)
    assert not good.fallback and math.isfinite(good.v)


def test_a_late_solve_uses_kanayama_only_when_the_budget_is_enforced():
    p = params(budget_ms=5.0)
    clock = iter(np.arange(0.0, 10.0, 0.006))  # every solve appears to take 6 ms

    def timer():
        return float(next(clock))
    late = _step(NmpcTracker(p, timer=timer), None)
    assert late.fallback and late.solve_ms == pytest.approx(6.0)
    kept = _step(NmpcTracker(p, timer=timer, enforce_budget=False), None)
    assert not kept.fallback and kept.solve_ms == pytest.approx(6.0)


def test_a_raising_solve_falls_back():
    def raises(p, s0, ref, plan):
        raise np.linalg.LinAlgError("singular")
    out = _step(NmpcTracker(params(), solve=raises, timer=still), None)
    assert out.fallback


def test_the_first_solve_does_not_build_the_constant_matrices(monkeypatch):
    """The tracker builds the scheme's constant matrices when it is made: its first solve
    does the same work as every other (no constraint matrix, no cost matrices built)."""
    import chairpilot.runtime.nmpc as nmpc

    p = params()
    tracker = NmpcTracker(p, timer=still)

    def built(*args):
        raise AssertionError("a constant matrix built within the solve")
    monkeypatch.setattr(nmpc, "constraint_matrix", built)
    monkeypatch.setattr(nmpc, "_control_cost", built)
    out = _step(tracker, None)
    assert not out.fallback and math.isfinite(out.v)
    # (a parameter set the tracker was not made for builds them in its first solve)
    with pytest.raises(AssertionError, match="constant matrix"):
        other = params(qp_iterations=9)
        nmpc_step(other, nmpc_cold(other, (0.0, 0.02, 0.0)), (0.0, 0.02, 0.0), 0.5, 0.0,
                  reference_horizon(line(), 1.0, other.horizon, TS))


def test_tracker_metrics():
    m = tracker_metrics("nmpc", [0.0, 1.0, 3.0, 2.0, 12.0], 2, 10.0)
    assert m == {"tracker": "nmpc", "tracker_solve_ms_median": 2.5,
                 "tracker_solve_ms_max": 12.0, "tracker_fallbacks": 2,
                 "tracker_over_budget": 1}
    k = tracker_metrics("kanayama", [0.0, 0.0], 0)
    assert k["tracker_solve_ms_median"] is None and "tracker_over_budget" not in k


def test_parameters_round_trip_and_bad_values_are_named():
    p = params()
    doc = p.to_dict()
    assert NmpcParams.parse(Reader("x.json"), doc, "tracker.nmpc").to_dict() == doc
    bad = copy.deepcopy(doc)
    bad["horizon"] = 10
    with pytest.raises(ArtefactError, match=r"x.json: tracker.nmpc.horizon: 10 is out of bounds"):
        NmpcParams.parse(Reader("x.json"), bad, "tracker.nmpc")
    bad = copy.deepcopy(doc)
    bad["lag_v"]["a"] = [[1.0, 0.0]]
    with pytest.raises(ArtefactError, match=r"tracker.nmpc.lag_v.a: must have shape"):
        NmpcParams.parse(Reader("x.json"), bad, "tracker.nmpc")
    bad = copy.deepcopy(doc)
    bad["lag_w"]["a"] = [[1.0, 0.02], [0.0, 1.0]]
    with pytest.raises(ArtefactError, match=r"tracker.nmpc.lag_w.a: is not stable"):
        NmpcParams.parse(Reader("x.json"), bad, "tracker.nmpc")
    bad = copy.deepcopy(doc)
    bad["lag_v"]["b"] = [0.01, 1.0]
    with pytest.raises(ArtefactError, match=r"tracker.nmpc.lag_v.b: gives a steady-state gain"):
        NmpcParams.parse(Reader("x.json"), bad, "tracker.nmpc")
    gains = TrackerGains.parse(Reader("x.json"), {"kx": 1.0, "ky": 3.0, "ktheta": 2.0,
                                                  "nmpc": doc}, "tracker")
    assert gains.nmpc is not None and gains.to_dict()["nmpc"] == doc
    assert "nmpc" not in GAINS.to_dict()


def test_rate_and_jerk_are_measured_against_the_reference():
    """Commands that follow the reference's own speed profile (a jerk-limited start) cost
    nothing in the rate and jerk terms: the gradient of the commands' quadratic vanishes
    there, and does not for commands held at the previous one."""
    from chairpilot.runtime.nmpc import _control_cost, reference_rates

    p = params()
    n = p.horizon
    k = np.arange(n + 1)
    ref = np.zeros((n + 1, 5))
    ref[:, 3] = 0.002 * k ** 2  # speeding up
    ref[:, 4] = 0.3 - 0.01 * k  # turning less
    big, l1, l2, lr = _control_cost(p)
    r = ref[:, 3:5]
    u_prev, u_prev2 = r[0], 2.0 * r[0] - r[1]  # no jerk at the first interval
    follow = r[1:].reshape(-1)
    grad = big @ follow - l1 @ u_prev - l2 @ u_prev2 - lr @ r.reshape(-1)
    assert np.max(np.abs(grad)) < 1e-6 * np.max(np.abs(lr @ r.reshape(-1)))
    held = np.tile(u_prev, n)
    grad_held = big @ held - l1 @ u_prev - l2 @ u_prev2 - lr @ r.reshape(-1)
    assert np.max(np.abs(grad_held)) > 1.0
    rate, jerk = reference_rates(p, ref)
    assert rate[:, 0] == pytest.approx(np.diff(ref[:, 3]))
    assert jerk[0] == pytest.approx([0.0, 0.0]) and jerk[1:, 0] == pytest.approx(0.004)


def test_progress_tolerance_closes_on_a_standing_reference():
    """Where the reference stands still (the end of the path) the along-track tolerance is
    progress_stop_m, from progress_speed_mps on progress_m, linear in between; without the
    pair progress_m everywhere. One key of the pair alone is refused, by name."""
    from dataclasses import replace

    from chairpilot.runtime.nmpc import progress_tolerance

    p = params()
    speeds = np.array([0.0, 0.15, -0.15, 0.3, 1.0])
    assert progress_tolerance(p, speeds) == pytest.approx(np.full(5, 0.05))
    q = replace(p, weights=replace(p.weights, progress_stop_m=0.01, progress_speed_mps=0.3))
    assert progress_tolerance(q, speeds) == pytest.approx([0.01, 0.03, 0.03, 0.05, 0.05])
    doc = q.to_dict()
    assert NmpcParams.parse(Reader("x.json"), doc, "tracker.nmpc").to_dict() == doc
    del doc["weights"]["progress_speed_mps"]
    with pytest.raises(ArtefactError, match=r"tracker.nmpc.weights.progress_speed_mps: is "
                                            "missing"):
        NmpcParams.parse(Reader("x.json"), doc, "tracker.nmpc")
    # the standing reference pulls the plan closer: a chair 3 cm short of the end of a path
    pose = (0.97, 0.0, 0.0)
    ref = np.zeros((p.horizon + 1, 5))
    ref[:, 0] = 1.0  # standing at x = 1 m
    gaps = []
    for r in (p, q):
        res = nmpc_step(r, nmpc_cold(r, pose), pose, 0.0, 0.0, ref)
        gaps.append(1.0 - res.plan.s[-1, 0])
    assert gaps[1] < 0.8 * gaps[0]


def _with_limiter_jerk(p: NmpcParams) -> NmpcParams:
    from dataclasses import replace
    return replace(p, limits=replace(p.limits, jerk_max=4.0, angular_jerk_max=10.0))


@pytest.mark.parametrize("u, u_prev, rate", [
    ((0.303, 0.02), (0.3, 0.0), (0.1, 0.9)),  # rates within the jerk window of the last
    ((0.285, -0.1), (0.3, -0.09), (-0.7, -0.4)),
    ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0))])
def test_the_limiter_passes_the_planned_command_on(u, u_prev, rate):
    """The tracker's target is the command's stop point: the supervisor's jerk-limited
    limiter, heading for the stop point, outputs the command itself (where the command's
    rate changes by at most the jerk limit); the command as the target is not passed on
    (the limiter stops short of it whenever the rate exceeds one jerk step)."""
    from chairpilot.runtime.limits import LimiterState, MotionLimits, limit_velocity
    from chairpilot.runtime.nmpc import limiter_target

    p = _with_limiter_jerk(params())
    lim = p.limits
    motion = MotionLimits(lim.v_max, lim.w_max, lim.a_max, lim.alpha_max, lim.jerk_max,
                          lim.angular_jerk_max, lim.wheel_speed_max, lim.half_track,
                          (1.0, 1.0))
    state = LimiterState(u_prev[0], u_prev[1], rate[0], rate[1])
    v, w, _ = limit_velocity(motion, state, *limiter_target(p, u, u_prev), TS)
    assert (v, w) == pytest.approx(u, abs=1e-12)
    if any(abs(a - b) > TS * TS * j for a, b, j in zip(u, u_prev, (4.0, 10.0))):
        v, w, _ = limit_velocity(motion, state, u[0], u[1], TS)
        assert max(abs(v - u[0]), abs(w - u[1])) > 1e-5
    assert limiter_target(params(), u, u_prev) == tuple(u)  # no limiter jerk: the command


def test_the_plan_starts_from_the_issued_targets():
    """The previous command the period plans from is what the limiter passed on (``issued``),
    not the tracker's own last command (with the limiter's jerk limits: an older artefact
    without them plans from its own command)."""
    p = _with_limiter_jerk(params())
    seen = []

    def solve(p, s0, ref, plan):
        seen.append(plan.u_prev.copy())
        return nmpc_solve(p, s0, ref, plan)
    tracker = NmpcTracker(p, solve=solve, timer=still)
    first = _step(tracker, None)
    pose, ref = (0.0, 0.02, 0.0), (0.5, 0.0, 0.0, 0.5, 0.0)
    tracker.step(first.state, line(), 1.0, True, pose, 0.5, 0.0,
                 lambda: tracker_step(GAINS, pose, ref), issued=(0.123, -0.05))
    tracker.step(first.state, line(), 1.0, True, pose, 0.5, 0.0,
                 lambda: tracker_step(GAINS, pose, ref))
    assert np.allclose(seen[1], (0.123, -0.05)) and np.allclose(seen[2], first.state.u[0])
    old = NmpcTracker(params(), solve=solve, timer=still)
    old.step(first.state, line(), 1.0, True, pose, 0.5, 0.0,
             lambda: tracker_step(GAINS, pose, ref), issued=(0.123, -0.05))
    assert np.allclose(seen[3], first.state.u[0])


def _to_rest(speed: float = 0.5, ramp: float = 1.0, cruise: float = 4.0) -> Trajectory:
    """A straight along x: from rest up to ``speed`` in ``ramp`` s, ``cruise`` s at it, down
    to rest in ``ramp`` s, then 2 s at rest at its end."""
    t = np.arange(0.0, 2 * ramp + cruise + 2.0 + TS / 2, TS)
    v = speed * np.clip(np.minimum(t, 2 * ramp + cruise - t) / ramp, 0.0, 1.0)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * TS)])
    z = np.zeros_like(t)
    return Trajectory(t=t, x=x, y=z, theta=z, v=v, w=z, path_xy=np.stack([x, z], axis=1),
                      name="to rest")


@pytest.mark.parametrize("ref_time, behind", [(3.0, 0.3), (5.5, 0.6), (7.0, 0.8)])
def test_a_chair_behind_plans_from_the_path_within_reach(ref_time, behind):
    """A pose more than PROGRESS_REACH_M behind the reference -- cruising, where the
    reference slows down, and with the reference at rest at the end of its path -- plans
    from the reference's point PROGRESS_REACH_M ahead of it along the path, not from the
    reference's own (the whole offset at the end raced the chair past the goal)."""
    p, traj = params(), _to_rest()
    ref = reference_horizon(traj, ref_time, p.horizon, p.ts)
    pose = (float(ref[0, 0]) - behind, 0.0, 0.0)
    near = _within_reach(traj, ref, ref_time, pose, p, True)
    assert near[0, 0] == pytest.approx(pose[0] + PROGRESS_REACH_M, abs=1e-9)
    assert np.all(np.diff(near[:, 0]) >= 0.0)
    assert np.array_equal(_within_reach(traj, ref, ref_time, pose, p, False), ref)


def test_a_chair_ahead_of_a_reference_at_rest_keeps_its_reference():
    """Ahead of a reference at rest (the end of the path, a turn on the spot) the reference
    is kept: the plan does not skip what the path does there; ahead of a moving one it
    plans from the point PROGRESS_REACH_M behind the pose."""
    p, traj = params(), _to_rest()
    at_rest = reference_horizon(traj, 7.5, p.horizon, p.ts)
    pose = (float(at_rest[0, 0]) + 0.3, 0.0, 0.0)
    assert np.array_equal(_within_reach(traj, at_rest, 7.5, pose, p, True), at_rest)
    moving = reference_horizon(traj, 3.0, p.horizon, p.ts)
    pose = (float(moving[0, 0]) + 0.3, 0.0, 0.0)
    near = _within_reach(traj, moving, 3.0, pose, p, True)
    assert near[0, 0] == pytest.approx(pose[0] - PROGRESS_REACH_M, abs=1e-9)
