"""design/control/evaluation.py: closed-loop matrices, NN linearisation, batched tests, table."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from chairpilot.design.control.evaluation import (_metrics, closed_loop_matrix, evaluate, format_table,
                               nn_equivalent_gains, reference_signals, simulate_tests,
                               stability_report, target_check)
from chairpilot.runtime.drive import drive_coeffs, nn_forward
from chairpilot.simulation.drive_loop import DriveLoop, simulate_drive
from chairpilot.simulation.family import design_family, family_plants
from chairpilot.simulation.plant import SampledPlant


@pytest.fixture(scope="module")
def trained(stored_evaluation_design):
    """The paper's design with a short episode training and the PID pair (stored: made by
    tests/data/designs/make.py, not retrained here)."""
    return stored_evaluation_design


@pytest.fixture(scope="module")
def evaluation(trained):
    """``evaluate`` of the stored design (4 corners, 2 samples, 2 s tests), run once for the
    tests that read its table, its target, its bounds and its operating points."""
    return evaluate(trained, n_corners=4, n_samples=2, duration_s=2.0)


def _family(design, *, n_corners, n_samples, seed=0):
    """The nominal plant, then seeded corners and samples of the design's family."""
    return family_plants(design_family(design), n_corners=n_corners, n_samples=n_samples,
                         seed=seed, include_nominal=True)


def test_nn_equivalent_gains_is_the_slope_at_zero(trained):
    nn = trained.nn.v
    g = nn_equivalent_gains(nn.hidden, nn.output, nn.input_scale, trained.ts)
    eps = 1e-6
    slopes = []
    for j in range(3):
        x = np.zeros(3)
        x[j] = eps * nn.input_scale[j]
        slopes.append(nn_forward(nn.hidden, nn.output, x)[0] / eps)
    assert slopes[0] == pytest.approx(g["kp"], rel=1e-6)
    assert slopes[1] == pytest.approx(g["ki"] * trained.ts, rel=1e-6)
    assert slopes[2] == pytest.approx(g["kd"] / trained.ts, rel=1e-6, abs=1e-9)


def test_closed_loop_matrix_agrees_with_the_runtime_simulation(trained):
    """Spectral radius < 1 iff the runtime loop (small signals, no saturation) decays."""
    d = trained
    sp = SampledPlant.from_plant(d.plant, d.ts, u_max=(1e9, 1e9))
    base = drive_coeffs(d, "pid")
    big = replace(base, u_max=np.array([1e9, 1e9]))
    # the comfort-bounded pair is mild: still stable at 40x (radius 0.995), unstable from ~75x
    for scale, stable in ((1.0, True), (150.0, False)):
        gains = tuple({"kp": scale * base.kp[j], "ki": scale * base.ki[j], "kd": base.kd[j]}
                      for j in range(2))
        rad = np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(sp, d, gains))))
        assert bool(rad < 1.0) is stable
        c = replace(big, kp=np.array([g["kp"] for g in gains]),
                    ki=np.array([g["ki"] for g in gains]))
        targets = np.zeros((1500, 2))
        targets[:5] = 0.01
        ys = simulate_drive(DriveLoop(c, sp), targets).measured
        late = np.max(np.abs(ys[-100:]))
        assert bool(late < 1e-4) is stable


def test_metrics_on_a_known_response():
    ts = 0.1
    n = 40
    tg = np.zeros((n, 2))
    tg[:, 0] = 1.0
    y = np.zeros((n, 1, 2))
    y[:, 0, 0] = np.concatenate([np.linspace(0, 1.2, 10), np.ones(30)])  # 20 % overshoot
    y[5, 0, 1] = 0.1
    u = np.zeros((n, 1, 2))
    u[3:, 0, 0] = 1.0
    m = _metrics(y, u, tg, 0, ts)
    assert m["overshoot_pct"][0] == pytest.approx(20.0)
    assert m["settling_s"][0] == pytest.approx(1.0)  # inside 2 % from sample 10 on
    assert m["coupling"][0] == pytest.approx(0.1)
    assert m["effort"][0] == pytest.approx(1.0)
    assert m["iae"][0] == pytest.approx(np.sum(np.abs(1 - y[:, 0, 0])) * ts)


def test_stability_report_flags_an_unstable_controller(trained):
    plants = _family(trained, n_corners=4, n_samples=2)
    good = tuple({"kp": trained.pid.v.kp, "ki": trained.pid.v.ki, "kd": trained.pid.v.kd}
                 for _ in range(1)) + ({"kp": trained.pid.w.kp, "ki": trained.pid.w.ki,
                                        "kd": trained.pid.w.kd},)
    bad = tuple({"kp": 40 * g["kp"], "ki": 40 * g["ki"], "kd": 0.0} for g in good)
    rep = stability_report(trained, {"good": good, "bad": bad}, plants)
    assert rep["good"]["stable_all"] and not rep["bad"]["stable_all"]
    assert rep["good"]["margins_ok"]
    assert rep["bad"]["max_radius"] > 1.0


def test_batched_family_simulation_equals_single_runs(trained):
    plants = _family(trained, n_corners=2, n_samples=1)
    c = {"pid": drive_coeffs(trained, "pid")}
    batch = simulate_tests(trained, c, plants, duration_s=1.0)
    for i, p in enumerate(plants):
        single = simulate_tests(trained, c, [p], duration_s=1.0)
        for test in batch["pid"]:
            # the drive step is bit-identical; the stacked plant's matmul may differ in the ulp
            assert batch["pid"][test]["iae"][i] == pytest.approx(single["pid"][test]["iae"][0],
                                                                 rel=1e-12)


def test_evaluate_table_has_every_controller_and_test(trained, evaluation):
    res = evaluation
    names = {r["controller"] for r in res["table"]}
    assert names == {"nn", "pid_root_locus", "pid_robust_cvxpy"}
    assert {r["test"] for r in res["table"]} == set(reference_signals(trained))
    assert res["n_plants"] == 7
    for name in ("pid_root_locus", "pid_robust_cvxpy"):
        assert res["stability"][name]["stable_all"], name
    assert set(res["stability"]) == names
    # the decoupled nominal chair: the other loop barely moves in every test (family plants,
    # decoupled by the nominal D V, keep a residual coupling: reported, not required small)
    assert max(r["coupling_nominal"] for r in res["table"]) < 0.01
    assert max(r["coupling_family_max"] for r in res["table"]) > max(
        r["coupling_nominal"] for r in res["table"])
    txt = format_table(res)
    assert "pid_robust_cvxpy" in txt and "NN IAE / best PID IAE" in txt


def test_target_check_names_the_failing_tests():
    ok = {"step_v": {"nominal": 0.9, "family_max": 1.1}, "ramp_w": {"nominal": 1.0,
                                                                    "family_max": 1.2}}
    assert target_check(ok) == {"nominal": 1.0, "family": 1.2, "met": True, "failing": []}
    bad = dict(ok, step_w={"nominal": 0.8, "family_max": 1.25},
               ramp_v={"nominal": 1.01, "family_max": 1.0})
    t = target_check(bad)
    assert not t["met"] and t["failing"] == ["ramp_v", "step_w"]
    assert not target_check({})["met"]


def test_evaluate_reports_the_target(evaluation):
    res = evaluation
    assert res["target"] == target_check(res["nn_vs_best_pid"])
    assert "target: nominal <= 1.00 and family <= 1.20: " in format_table(res)


# ---------------------------------------------------------------------------- comfort, operating points

def test_chair_jerk_is_the_continuous_chairs_second_derivative(trained):
    """The exact jerk at the sample instants agrees with a fine finite difference of the
    continuous chair's speed (the chair's inputs held constant over each period)."""
    from chairpilot.design.control.evaluation import chair_jerk
    from chairpilot.runtime.lti import mimo_tf_to_ss

    d = trained
    rng = np.random.default_rng(4)
    u = np.repeat(rng.uniform(-0.5, 0.5, (20, 1, 2)), 1, axis=0)
    peak = chair_jerk([d.plant], u, ts=d.ts, u_max=d.limits.u_max)
    ss = mimo_tf_to_ss(d.plant.entries)
    h = d.ts / 400  # integrate the continuous chair finely (exact enough) and differentiate
    from chairpilot.runtime.lti import c2d_zoh
    fine = c2d_zoh(ss, h)
    x = np.zeros(ss.A.shape[0])
    ys = []
    for uk in u[:, 0]:
        for _ in range(400):
            ys.append(ss.C @ x)
            x = fine.A @ x + fine.B @ uk
    ys = np.array(ys)
    jerk_fd = np.diff(ys, 2, axis=0) / h ** 2
    assert peak[0] == pytest.approx(np.max(np.abs(jerk_fd), axis=0), rel=2e-2)


def test_commanded_steps_keep_the_runtime_limits(trained):
    from chairpilot.design.control.evaluation import commanded_steps

    d = trained
    for j, (test, tg) in enumerate(commanded_steps(d).items()):
        lim = ((d.limits.a_max, d.limits.jerk_max), (d.limits.alpha_max,
                                                    d.limits.angular_jerk_max))[j]
        acc = np.diff(tg[:, j]) / d.ts
        jerk = np.diff(tg[:, j], 2) / d.ts ** 2
        assert np.max(np.abs(acc)) <= lim[0] * (1 + 1e-9)
        assert np.max(np.abs(jerk)) <= lim[1] * (1 + 1e-6)
        assert tg[-1, j] == pytest.approx(0.5 * (d.limits.v_max, d.limits.w_max)[j])
        assert np.all(tg[:, 1 - j] == 0.0)


def test_comfort_report_measures_the_overshoot_of_both_steps(trained):
    """A fast PI pair (large integral gain) overshoots a v step far beyond 10 %: the report
    says so for the raw and the commanded step; the jerk bounds are the model's limits."""
    from chairpilot.design.control.bounds import OVERSHOOT_MAX_PCT
    from chairpilot.design.control.evaluation import comfort_report, jerk_bounds

    d = trained
    base = drive_coeffs(d, "pid")
    fast = replace(base, kp=np.array([2.3, 1.3]), ki=np.array([3.7, 2.9]))
    rep = comfort_report(d, {"fast": fast}, _family(d, n_corners=2, n_samples=0))
    v = rep["fast"]["tests"]["step_v"]
    assert v["overshoot_raw_pct_nominal"] > 1.5 * OVERSHOOT_MAX_PCT
    assert v["overshoot_commanded_pct_nominal"] > 1.5 * OVERSHOOT_MAX_PCT
    assert v["overshoot_commanded_pct_family_max"] >= v["overshoot_commanded_pct_nominal"]
    assert not rep["fast"]["passed"] and not v["passed"]
    assert (v["jerk_bound"], rep["fast"]["tests"]["step_w"]["jerk_bound"]) == jerk_bounds(d) \
        == (d.limits.jerk_max, d.limits.angular_jerk_max)
    w = rep["fast"]["tests"]["step_w"]  # the omega loop is bounded like the v loop
    assert w["overshoot_bound"] == OVERSHOOT_MAX_PCT
    assert w["overshoot_raw_pct_nominal"] > OVERSHOOT_MAX_PCT and not w["passed"]


def test_nn_local_gains_at_zero_are_the_equivalent_pid(trained):
    from chairpilot.design.control.evaluation import nn_local_gains

    nn = trained.nn.v
    g = nn_local_gains(nn.hidden, nn.output, nn.input_scale, np.zeros((1, 3)), trained.ts)[0]
    ref = nn_equivalent_gains(nn.hidden, nn.output, nn.input_scale, trained.ts)
    assert g == pytest.approx([ref["kp"], ref["ki"], ref["kd"]])
    # and the slope of the network at an operating point
    x0 = np.array([0.0, 0.3, 0.0]) * nn.input_scale
    eps = 1e-7
    du = [(nn_forward(nn.hidden, nn.output, x0 + eps * np.eye(3)[i] * nn.input_scale)[0]
           - nn_forward(nn.hidden, nn.output, x0)[0]) / eps for i in range(3)]
    g1 = nn_local_gains(nn.hidden, nn.output, nn.input_scale, x0[None], trained.ts)[0]
    assert g1 == pytest.approx([du[0], du[1] / trained.ts, du[2] * trained.ts], rel=1e-4)


def test_operating_margins_see_a_gain_that_grows_with_the_error(trained):
    """Two neurons whose contributions cancel at zero error: the zero-error linearisation is a
    mild PI, but at |e| = 0.3 the cancelling neuron saturates and the local integral gain
    grows many times: the operating-point check finds the larger Ms there."""
    from dataclasses import replace as dc_replace

    from chairpilot.design.control.evaluation import nn_operating_margins
    from chairpilot.runtime.artefact import NeuralLoop

    d = trained
    sc = np.asarray(d.nn.v.input_scale)
    h1, h2, ki0 = 0.2, 8.0, 0.3  # ki0: the integral gain at zero error [1/s]
    o1 = 10.0 * ki0 * d.ts / (sc[1] * h1)
    o2 = -0.9 * o1 * h1 / h2  # cancels 90 % of the first neuron's slope at zero error
    hidden = np.array([[0.0, h1, 0.0], [0.0, h2, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    output = np.array([o1, o2, 0.0, 0.0])
    loop = NeuralLoop(hidden=hidden, output=output, input_scale=sc)
    nn = dc_replace(d.nn, v=loop)
    dd = dc_replace(d, nn=nn)
    plants = _family(d, n_corners=2, n_samples=0)
    x = np.zeros((3, 3))
    x[:, 1] = np.array([0.0, 0.15, 0.3]) * sc[1]
    rep = nn_operating_margins(dd, plants, (x, np.zeros((1, 3))))
    assert rep["v"]["e_max"] == pytest.approx(0.3)
    assert rep["v"]["worst"]["e"] != 0.0
    assert rep["v"]["ki_range"][1] > 3 * rep["v"]["ki_range"][0]
    assert "frozen operating points" in rep["checked"]


def test_evaluate_reports_bounds_comfort_and_operating_points(evaluation):
    res = evaluation
    assert set(res["bounds"]) == set(res["stability"])
    for name, b in res["bounds"].items():
        assert b["passed"] == (b["ms_ok"] and b["margins_ok"] and b["comfort_ok"]
                               and res["stability"][name]["stable_all"])
    assert res["bounds"]["nn"]["ms_max"] >= max(res["stability"]["nn"]["max_ms"])
    op = res["nn_operating_points"]
    assert op["v"]["e_max"] > 0.05 and op["w"]["e_max"] > 0.05 and op["v"]["n_points"] > 11
    # the ratios compare the NN with the PIDs that meet the same bounds (or all, if none does)
    assert res["best_pid_among"]
    txt = format_table(res)
    assert "comfort on velocity steps" in txt and "design bounds (Ms <= 1.8" in txt
    assert "frozen operating points" in txt


def test_the_path_runs_of_the_operating_points_are_fed_the_loops_led_reference(trained,
                                                                                monkeypatch):
    """The square and the door met by the neural pair run on the batch engine with the
    reference the chair's loop feeds its tracker (the speed led by the drive loops' lag), not
    the bare reference: the inputs met while slowing down are the chair's."""
    from chairpilot.design.control.evaluation import met_nn_inputs
    from chairpilot.runtime.trajectory import reference_at
    from chairpilot.simulation import batch as sb

    coeffs = drive_coeffs(trained, "nn", adapt=False)
    plants = [trained.plant]
    led = met_nn_inputs(trained, coeffs, plants, n_corners_paths=0)
    calls = []
    real = sb.batch_reference

    def counted(loop, traj, t):
        calls.append(loop.lead_s)
        return real(loop, traj, t)

    monkeypatch.setattr(sb, "batch_reference", counted)
    again = met_nn_inputs(trained, coeffs, plants, n_corners_paths=0)
    assert len(calls) > 100 and all(c > 0.0 for c in calls)
    np.testing.assert_array_equal(led[0], again[0])
    # the bare reference gives other inputs where the path slows down
    monkeypatch.setattr(sb, "batch_reference", lambda loop, traj, t: reference_at(traj, t))
    bare = met_nn_inputs(trained, coeffs, plants, n_corners_paths=0)
    assert led[0].shape == bare[0].shape and not np.array_equal(led[0], bare[0])


def test_spectral_radii_of_a_stack_are_each_plants_own(trained):
    """The closed loops' radii over a stack of plants are those of each plant's own matrix
    (one eigenvalue call for the stack; the same bits)."""
    from chairpilot.design.control.evaluation import closed_loop_matrices, spectral_radii

    d = trained
    sps = [SampledPlant.from_plant(p, d.ts, u_max=d.limits.u_max)
           for p in _family(d, n_corners=4, n_samples=3)]
    base = drive_coeffs(d, "pid")
    for scale in (1.0, 150.0):
        gains = tuple({"kp": scale * base.kp[j], "ki": base.ki[j], "kd": base.kd[j]}
                      for j in range(2))
        stack = closed_loop_matrices(sps, d, gains)
        radii = spectral_radii(sps, d, gains)
        for i, sp in enumerate(sps):
            alone = closed_loop_matrix(sp, d, gains)
            assert np.array_equal(stack[i], alone)
            assert radii[i] == np.max(np.abs(np.linalg.eigvals(alone)))
    assert np.all(spectral_radii(sps, d, tuple({"kp": 150.0 * base.kp[j], "ki": base.ki[j],
                                                  "kd": base.kd[j]} for j in range(2))) > 1.0)


def test_the_comfort_sweep_in_one_batch_is_one_run_per_step(trained):
    """The comfort figures of every amplitude, raw and commanded, run as one batch over the
    family are those of the runs of each step alone (the same bits), jerk included."""
    from chairpilot.design.control.comfort import overshoot_pct
    from chairpilot.design.control.evaluation import chair_jerk, commanded_steps, comfort_figures

    d = trained
    plants = _family(d, n_corners=3, n_samples=2)
    sp = SampledPlant.stack(plants, d.ts, u_max=d.limits.u_max)
    for ctrl in ("nn", "pid"):
        coeffs = drive_coeffs(d, ctrl, adapt=False)
        for loop, test in enumerate(("step_v", "step_w")):
            f = comfort_figures(d, coeffs, plants, loop, amplitudes=(0.1, 1.0))
            for i, a in enumerate((0.1, 1.0)):
                cmd = commanded_steps(d, size=a)[test]
                raw = np.zeros_like(cmd)
                raw[5:, loop] = a * (d.limits.v_max, d.limits.w_max)[loop]
                r_raw = simulate_drive(DriveLoop(coeffs, sp), raw, learn=False)
                r_cmd = simulate_drive(DriveLoop(coeffs, sp), cmd, learn=False)
                by = f["by_amplitude"]
                assert np.array_equal(by["overshoot_raw_pct"][i],
                                      overshoot_pct(r_raw.measured[..., loop], raw[-1, loop]))
                assert np.array_equal(by["overshoot_commanded_pct"][i],
                                      overshoot_pct(r_cmd.measured[..., loop], raw[-1, loop]))
                assert np.array_equal(by["jerk"][i], chair_jerk(
                    plants, r_cmd.command, ts=d.ts, u_max=d.limits.u_max)[:, loop])
