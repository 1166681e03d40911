"""runtime/drive.py: neural and PID loops, compensator, anti-windup and the S7 guards.

These unit tests use a small hand-made coefficient set (a decoupled diagonal chair, a one-state
compensator); the design-stage tests run the same step on the real exported design.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chairpilot.simulation.plant import SampledPlant, plant_init, plant_output, plant_step
from chairpilot.runtime.artefact import load_design, seal, validate
from chairpilot.runtime.drive import (FALLBACK_ERROR_GROWTH, FALLBACK_NONFINITE, FALLBACK_WEIGHT_BOUND,
                           DriveCoeffs, drive_coeffs, drive_init, drive_reset, drive_step,
                           nn_forward, nn_inputs)
from chairpilot.runtime.errors import ArtefactError
from chairpilot.runtime.lti import TransferFunction
from chairpilot.runtime.model import Plant

#: a design exported by ``chairpilot design`` and trained by ``chairpilot train --seed 0``
#: (regenerate with those two commands when the artefact schema changes)
TRAINED = Path(__file__).resolve().parents[1] / "data" / "drive" / "trained_design.json"

TS = 0.02
U_MAX = np.array([1.5, 1.5])
A_MAX = 0.8  # [m/s^2]


def _plant() -> Plant:
    z = TransferFunction.from_coeffs([0.0], [1.0])
    return Plant(TransferFunction.from_coeffs([280.0], np.polymul([4, 5], [9, 40])), z, z,
                 TransferFunction.from_coeffs([123.32], np.polymul([1, 5], [1, 2])))


@pytest.fixture(scope="module")
def chair():
    return SampledPlant.from_plant(_plant(), TS, u_max=U_MAX)


def _coeffs(chair, controller="nn", **kw) -> DriveCoeffs:
    jac = np.array([chair.C[0] @ chair.B[:, 0], chair.C[1] @ chair.B[:, 1]])
    kp, ki, kd = np.array([1.0, 0.08]), np.array([3.0, 0.4]), np.array([0.0, 0.0])
    # neural weights that equal the PID in their linear region (scale 1): unit i sees input i
    hv = np.zeros((4, 3))
    hv[[0, 1, 2], [0, 1, 2]] = 1.0
    hv[3] = [0.01, -0.02, 0.005]
    hw = np.zeros((5, 3))
    hw[[0, 1, 2], [0, 1, 2]] = 1.0
    hw[3:] = [[0.01, 0.02, -0.01], [-0.02, 0.01, 0.0]]
    ov = np.array([kp[0], ki[0] * TS, kd[0] / TS, 0.0])
    ow = np.array([kp[1], ki[1] * TS, kd[1] / TS, 0.0, 0.0])
    base = dict(controller=controller, adapt=True, ts=TS, u_max=U_MAX, kp=kp, ki=ki, kd=kd,
                jacobian=jac, hidden=(hv, hw), output=(ov, ow),
                input_scale=(np.ones(3), np.ones(3)), learning_rate=0.015, weight_bound=10.0,
                # a stable one-state compensator close to the identity (exercises the state)
                comp_A=np.array([[0.9]]), comp_B=np.array([[0.1, 0.0]]),
                comp_C=np.array([[0.0], [0.05]]), comp_D=np.eye(2),
                comp_sign=np.ones(2))
    base.update(kw)
    return DriveCoeffs(**base)


def _targets(n, rng, batch=()):
    """Piecewise-constant targets within the chair's range, changing every 0.6 s."""
    t = np.zeros((n,) + batch + (2,))
    for k0 in range(0, n, 30):
        t[k0:] = rng.uniform([-0.8, -1.0], [0.8, 1.0], size=batch + (2,))
    return t


def _run(coeffs, chair, targets, *, state=None, learn=True):
    batch = targets.shape[1:-1]
    st = drive_init(coeffs, batch) if state is None else state
    x = plant_init(chair, () if chair.n_plants else batch)  # a stack carries its own axis
    out = []
    for t in targets:
        y = (chair.C @ x[..., None])[..., 0]
        u, st = drive_step(coeffs, st, t, y, learn=learn)
        _, x = plant_step(chair, x, u)
        out.append((u, y, st))
    return out


def test_zero_error_gives_zero_increment(chair):
    for ctl in ("nn", "pid"):
        c = _coeffs(chair, ctl)
        st = drive_init(c)
        _, st = drive_step(c, st, [0.4, 0.3], [0.0, 0.0])
        u_before = st.u.copy()
        for _ in range(5):
            _, st = drive_step(c, st, [0.2, 0.1], [0.2, 0.1])
        # the first zero-error step still sees e - e1 != 0; afterwards three zero errors
        _, st2 = drive_step(c, st, [0.2, 0.1], [0.2, 0.1])
        np.testing.assert_array_equal(st2.u, st.u)
        assert np.any(u_before != 0)


@pytest.mark.parametrize("ctl", ["nn", "pid"])
def test_measured_at_rest_with_a_zero_v_target_the_v_output_bleeds(chair, ctl):
    """The v loop's output bleeds toward zero (time constant ``rest_tau``) only while the chair
    is measured at rest -- the v error below ``rest_speed`` this period and the two before --
    and the v target is zero (or small and the output pushes against it): a braking input
    wound up by a stop does not drive the stopped chair backwards. A chair still rolling
    (3 cm/s) keeps its braking input; the w output never bleeds."""
    c = _coeffs(chair, ctl)
    f = np.exp(-TS / c.rest_tau)
    st = drive_init(c)._replace(u=np.array([-0.1, 0.1]))  # zero errors: zero increments
    _, rest = drive_step(c, st, [0.0, 0.3], [0.0, 0.3])
    assert rest.u[0] == -0.1 * f and rest.u[1] == 0.1
    for v in (0.03, -0.03):  # rolling: the loop brakes, no bleed (its increment is -kp e ...)
        rolling = st._replace(e1=np.array([-v, 0.0]), e2=np.array([-v, 0.0]))
        _, out = drive_step(c, rolling, [0.0, 0.0], [v, 0.0])
        _, kept = drive_step(replace(c, rest_tau=float("inf")), rolling, [0.0, 0.0], [v, 0.0])
        np.testing.assert_array_equal(out.u, kept.u)
    # at rest now, but not for three periods: no bleed yet
    moved = st._replace(e2=np.array([-0.02, 0.0]))
    _, out = drive_step(c, moved, [0.0, 0.0], [0.0, 0.0])
    _, kept = drive_step(replace(c, rest_tau=float("inf")), moved, [0.0, 0.0], [0.0, 0.0])
    np.testing.assert_array_equal(out.u, kept.u)
    # a small forward target: a backward output bleeds, a forward one (driving toward it) not
    small = st._replace(e1=np.array([0.004, 0.0]), e2=np.array([0.004, 0.0]))
    _, back = drive_step(c, small, [0.004, 0.0], [0.0, 0.0])
    _, back0 = drive_step(replace(c, rest_tau=float("inf")), small, [0.004, 0.0], [0.0, 0.0])
    assert back.u[0] - back0.u[0] == pytest.approx(0.1 * (1.0 - f), rel=1e-9)
    fwd = small._replace(u=np.array([0.1, 0.1]))
    _, out = drive_step(c, fwd, [0.004, 0.0], [0.0, 0.0])
    _, kept = drive_step(replace(c, rest_tau=float("inf")), fwd, [0.004, 0.0], [0.0, 0.0])
    np.testing.assert_array_equal(out.u, kept.u)
    # n periods at rest: bled by exp(-n ts / tau); a batch mixing resting and rolling chairs
    # gives each the numbers of its single run
    b = drive_init(c, (2,))._replace(u=np.array([[-0.1, 0.1], [-0.1, 0.1]]))
    tg, ms = np.array([[0.0, 0.0], [0.0, 0.0]]), np.array([[0.0, 0.0], [0.03, 0.0]])
    one = st._replace(u=np.array([-0.1, 0.1]))
    for _ in range(25):
        _, b = drive_step(c, b, tg, ms)
        _, one = drive_step(c, one, tg[0], ms[0])
    np.testing.assert_array_equal(b.u[0], one.u)
    assert one.u[0] == pytest.approx(-0.1 * f ** 25, rel=1e-12) and one.u[1] == 0.1
    assert b.u[1, 0] < -0.1  # the rolling chair's loop brakes harder, it does not let go


def test_pid_increment_formula(chair):
    c = _coeffs(chair, "pid")
    st = drive_init(c)
    es = [np.array([0.3, -0.2]), np.array([0.25, -0.1]), np.array([0.1, 0.05])]
    u = np.zeros(2)
    e1 = e2 = np.zeros(2)
    for e in es:
        _, st = drive_step(c, st, e, np.zeros(2))
        u = u + c.kp * (e - e1) + c.ki * TS * e + c.kd / TS * (e - 2 * e1 + e2)
        e2, e1 = e1, e
        np.testing.assert_allclose(st.u, u, rtol=1e-12)


def test_batch_is_bit_identical_to_single_runs(chair):
    c = _coeffs(chair, "nn", learning_rate=0.5)
    rng = np.random.default_rng(7)
    n, N = 120, 4
    tg = _targets(n, rng, (N,))
    stack = SampledPlant.stack([_plant()] * N, TS, u_max=U_MAX)
    batch = _run(c, stack, tg)
    for i in range(N):
        single = _run(c, chair, tg[:, i])
        for (ub, _, sb), (us, _, ss) in zip(batch, single):
            np.testing.assert_array_equal(ub[i], us)
        for j in range(2):
            np.testing.assert_array_equal(sb.hidden[j][i], ss.hidden[j])
            np.testing.assert_array_equal(sb.output[j][i], ss.output[j])
    # the learning really changed the weights (otherwise the comparison is weak)
    assert not np.allclose(batch[-1][2].hidden[0][0], c.hidden[0])


def test_online_update_uses_the_gradient_of_the_previous_step(chair):
    c = _coeffs(chair, "nn")
    st0 = drive_init(c)
    _, st1 = drive_step(c, st0, [0.3, 0.2], [0.0, 0.0])
    # step 1: nothing stored yet, weights unchanged, gradient of du(0) stored
    np.testing.assert_array_equal(st1.hidden[0], c.hidden[0])
    x0 = nn_inputs(c.input_scale[0], 0.3, 0.0, 0.0)
    _, gh0, go0 = nn_forward(c.hidden[0], c.output[0], x0)
    np.testing.assert_array_equal(st1.grad_hidden[0], gh0)
    e1 = 0.3 - 0.01
    _, st2 = drive_step(c, st1, [0.3, 0.2], [0.01, 0.0])
    step = c.learning_rate * c.jacobian[0] * e1
    np.testing.assert_allclose(st2.hidden[0], c.hidden[0] + step * gh0, rtol=1e-14)
    np.testing.assert_allclose(st2.output[0], c.output[0] + step * go0, rtol=1e-14)


def test_numpy_gradient_equals_casadi_gradient_used_in_training():
    pytest.importorskip("casadi")
    from chairpilot.design.control.training import gradient_function

    rng = np.random.default_rng(1)
    for nh in (4, 5):
        f = gradient_function(nh)
        for _ in range(5):
            Hn, on, xn = rng.normal(size=(nh, 3)), rng.normal(size=nh), rng.normal(size=3)
            du_ca, g_ca, _ = (np.array(v) for v in f(Hn, on, xn))
            du_np, gh, go = nn_forward(Hn, on, xn)
            # casadi vectorises column-major: H[:, 0], H[:, 1], H[:, 2], then o
            g_np = np.concatenate([gh.T.ravel(), go])
            np.testing.assert_allclose(du_np, du_ca.item(), rtol=1e-13)
            np.testing.assert_allclose(g_np, g_ca.ravel(), rtol=1e-12, atol=1e-15)


def test_anti_windup_no_integration_while_saturated(chair):
    c = _coeffs(chair, "pid")
    st = drive_init(c)
    for _ in range(200):  # a huge error drives the loop output into saturation
        _, st = drive_step(c, st, [5.0, 0.0], [0.0, 0.0])
    assert st.u[0] == U_MAX[0]
    # error reverses sign: the output leaves the limit in the very next period (no wound-up
    # integral to unwind) by exactly one PID increment
    _, st2 = drive_step(c, st, [0.0, 0.0], [0.5, 0.0])
    e, e1 = -0.5, 5.0
    expected = U_MAX[0] + c.kp[0] * (e - e1) + c.ki[0] * TS * e
    assert st2.u[0] == pytest.approx(max(-U_MAX[0], expected))
    assert st2.u[0] < U_MAX[0]


def test_learning_frozen_while_saturated_or_stopped(chair):
    c = _coeffs(chair, "nn")
    st = drive_init(c)
    for _ in range(300):
        _, st = drive_step(c, st, [5.0, 0.0], [0.0, 0.0])
    assert st.u[0] == U_MAX[0]
    h_sat = st.hidden[0].copy()
    for _ in range(20):
        _, st = drive_step(c, st, [5.0, 0.0], [0.0, 0.0])
    np.testing.assert_array_equal(st.hidden[0], h_sat)
    # stopped: learn=False
    st = drive_init(c)
    for k in range(50):
        _, st = drive_step(c, st, [0.3, 0.2], [0.01 * k, 0.0], learn=False)
    np.testing.assert_array_equal(st.hidden[0], c.hidden[0])
    np.testing.assert_array_equal(st.output[1], c.output[1])


def test_weights_never_leave_the_ball(chair):
    c = _coeffs(chair, "nn", learning_rate=50.0, weight_bound=2.5)
    rng = np.random.default_rng(3)
    out = _run(c, chair, _targets(300, rng))
    for _, _, st in out:
        for j in range(2):
            n = np.sqrt(np.sum(st.hidden[j] ** 2) + np.sum(st.output[j] ** 2))
            assert n <= 2.5 * (1 + 1e-12)


def test_nan_weights_switch_to_pid_in_the_same_period_bumpless(chair):
    c = _coeffs(chair, "nn")
    rng = np.random.default_rng(5)
    tg = np.full((100, 2), [0.5, 0.3])
    out = _run(c, chair, tg[:60])
    u_prev, y, st = out[-1]
    assert not st.fallback
    bad = st._replace(hidden=(np.full_like(st.hidden[0], np.nan), st.hidden[1]))
    # measure the chair and step once with corrupted weights
    x_meas = y + 0.001 * rng.normal(size=2)
    u, st2 = drive_step(c, bad, tg[60], x_meas)
    assert st2.fallback and st2.reason == FALLBACK_NONFINITE
    assert np.all(np.isfinite(u))
    # bumpless: the PID continued from the current loop outputs with one increment
    e = tg[60] - x_meas
    du = c.kp * (e - st.e1) + c.ki * TS * e + c.kd / TS * (e - 2 * st.e1 + st.e2)
    np.testing.assert_allclose(st2.u, st.u + du, rtol=1e-12)
    # latched: stays on the PID with zero error, and across a reset
    for _ in range(10):
        _, st2 = drive_step(c, st2, tg[60], tg[60])
    assert st2.fallback
    assert drive_reset(c, st2).fallback


def _trained():
    return load_design(TRAINED)


def _max_slope(design, plant) -> np.ndarray:
    """Largest |dv/dt| per unit command step of each compensated channel [unit/s per unit]."""
    c = drive_coeffs(design, "pid")
    out = []
    for j in range(2):
        x = plant_init(plant)
        xk = np.zeros(c.comp_A.shape[0])
        ys = []
        for _ in range(300):
            u_loop = np.eye(2)[j]
            uc = c.comp_C @ xk + c.comp_D @ u_loop
            xk = c.comp_A @ xk + c.comp_B @ u_loop
            y, x = plant_step(plant, x, uc)
            ys.append(y[j])
        out.append(np.max(np.abs(np.diff(ys))) / design.ts)
    return np.array(out)


def test_hundredfold_learning_rate_switch_is_bumpless_and_latched():
    d = _trained()
    c = drive_coeffs(d, "nn", learning_rate=100 * d.nn.learning_rate)
    chair = SampledPlant.from_plant(d.plant, d.ts, u_max=d.limits.u_max)
    rng = np.random.default_rng(0)
    st, x = drive_init(c), plant_init(chair)
    goal = np.zeros(2)
    k_switch, prev = None, None
    for k in range(3500):  # 70 s of target steps every 2 s
        if k % 100 == 0:
            goal = rng.uniform([-0.6, -0.8], [0.6, 0.8])
        y = plant_output(chair, x)
        u, st_new = drive_step(c, st, goal, y)
        if st_new.fallback and k_switch is None:
            k_switch = k
            # the switch period already outputs the PID continuing from the current u
            e = goal - y
            du = c.kp * (e - st.e1) + c.ki * c.ts * e + c.kd / c.ts * (e - 2 * st.e1 + st.e2)
            np.testing.assert_allclose(st_new.u, np.clip(st.u + du, -c.u_max, c.u_max),
                                       rtol=1e-12, atol=1e-15)
            step = np.abs(u - prev)
            # the command step alone cannot accelerate the chair beyond its limits
            assert np.all(step * _max_slope(d, chair) <= [d.limits.a_max, d.limits.alpha_max])
        prev = u
        st = st_new
        _, x = plant_step(chair, x, u)
    assert k_switch is not None, "a 100x learning rate was never caught"
    assert st.fallback  # latched until the end
    assert st.reason in (FALLBACK_NONFINITE, FALLBACK_WEIGHT_BOUND, FALLBACK_ERROR_GROWTH)


def test_nominal_learning_rate_raises_no_false_alarm():
    d = _trained()
    c = drive_coeffs(d, "nn")
    chair = SampledPlant.from_plant(d.plant, d.ts, u_max=d.limits.u_max)
    rng = np.random.default_rng(0)
    st, x = drive_init(c), plant_init(chair)
    for k in range(2500):
        if k % 100 == 0:
            goal = rng.uniform([-0.6, -0.8], [0.6, 0.8])
        y = plant_output(chair, x)
        u, st = drive_step(c, st, goal, y)
        _, x = plant_step(chair, x, u)
    assert not st.fallback


def test_corrupted_artefact_weights_switch_in_the_first_period():
    d = _trained()
    c = drive_coeffs(d, "nn")
    bad = replace(c, hidden=(np.full_like(c.hidden[0], np.nan), c.hidden[1]))
    st = drive_init(bad)
    u, st = drive_step(bad, st, [0.3, 0.1], [0.0, 0.0])
    assert st.fallback and st.reason == FALLBACK_NONFINITE and np.all(np.isfinite(u))


def test_drive_coeffs_needs_the_trained_sections():
    doc = _trained().to_dict()
    for key in ("nn", "pid"):
        partial = {k: v for k, v in doc.items() if k not in (key, "sha256")}
        d = validate(seal(partial), source="partial.json")
        with pytest.raises(ArtefactError, match=key):
            drive_coeffs(d, "nn")
    with pytest.raises(ArtefactError, match="controller"):
        drive_coeffs(_trained(), "lqr")


def test_trained_design_batch_over_plants_matches_singles():
    d = _trained()
    from chairpilot.simulation.family import design_family

    plants = [d.plant] + list(design_family(d).samples(2, seed=4))
    c = drive_coeffs(d, "nn")
    stack = SampledPlant.stack(plants, d.ts, u_max=d.limits.u_max)
    tg = np.zeros((150, 3, 2))
    tg[10:] = [0.5, -0.4]
    batch = _run(c, stack, tg)
    for i, p in enumerate(plants):
        single = _run(c, SampledPlant.from_plant(p, d.ts, u_max=d.limits.u_max), tg[:, i])
        for (ub, _, _), (us, _, _) in zip(batch, single):
            np.testing.assert_array_equal(ub[i], us)


def test_state_is_immutable_and_replace_gives_a_new_state(chair):
    c = _coeffs(chair, "nn")
    _, st = drive_step(c, drive_init(c), [0.3, 0.2], [0.0, 0.0])
    with pytest.raises(AttributeError):
        st.u = np.zeros(2)
    moved = st._replace(u=np.array([0.5, -0.5]))
    assert np.all(st.u != moved.u) and moved.hidden is st.hidden
    # the next step continues from the replaced loop outputs (one PID-like increment away)
    _, a = drive_step(c, st, [0.3, 0.2], [0.1, 0.1])
    _, b = drive_step(c, moved, [0.3, 0.2], [0.1, 0.1])
    np.testing.assert_allclose(b.u - a.u, moved.u - st.u, rtol=1e-12)


def test_reset_zeroes_signals_keeps_weights(chair):
    c = _coeffs(chair, "nn")
    out = _run(c, chair, np.full((50, 2), [0.4, 0.2]))
    st = out[-1][2]
    r = drive_reset(c, st)
    assert np.all(r.u == 0) and np.all(r.e1 == 0) and np.all(r.xk == 0)
    assert np.all(r.grad_hidden[0] == 0)
    np.testing.assert_array_equal(r.hidden[0], st.hidden[0])


def test_output_always_finite_and_saturated(chair):
    c = _coeffs(chair, "nn")
    st = drive_init(c, (3,))
    tg = np.array([[np.nan, 0.1], [np.inf, -np.inf], [1e300, -1e300]])
    for _ in range(5):
        u, st = drive_step(c, st, tg, np.zeros((3, 2)))
        assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= U_MAX)


def test_runtime_drive_imports_no_heavy_library():
    code = ("import sys, chairpilot.runtime.drive; bad = {'casadi', 'scipy', 'control', 'cvxpy', "
            "'matplotlib', 'serial'} & set(sys.modules); print(sorted(bad))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("controller", ["nn", "pid"])
def test_reference_feedforward_reaches_the_compensator_and_can_be_switched_off(controller):
    """With zero error the loops add nothing; the design's feed-forward u_ff = target / p_ii(0)
    alone drives the compensator, and ``feedforward=False`` is the paper's Fig. 1 (no input)."""
    design = load_design(TRAINED)
    assert design.feedforward is not None
    target = np.array([0.4, 0.3])
    expected_in = np.array(design.feedforward) * target
    k = design.compensator
    on = drive_coeffs(design, controller)
    u_on, st = drive_step(on, drive_init(on), target, target)  # measured == target: e = 0
    assert np.allclose(st.u, 0.0)
    assert np.allclose(u_on, np.clip(k.D @ expected_in, -1.5, 1.5))
    off = drive_coeffs(design, controller, feedforward=False)
    u_off, _ = drive_step(off, drive_init(off), target, target)
    assert np.allclose(u_off, 0.0)
    assert np.allclose(design.feedforward, [1 / design.p11.dcgain(), 1 / design.p22.dcgain()])


# ---------------------------------------------------------------------------- bounded (D3)


def _deviation(coeffs, st):
    from chairpilot.runtime.drive import _state_packed

    p, _ = _state_packed(st)
    d = (p - coeffs.consts.packed).reshape(2, -1)
    return np.sqrt(np.sum(d * d, axis=1))


@pytest.mark.parametrize("anchored", [False, True])
def test_online_learning_stays_near_the_trained_weights_with_the_anchor(anchored):
    """Ten minutes of periods on a chair that answers 90 % of each target with noise, at a
    high learning rate: the weights drift steadily away from the trained ones (measured: 1.1
    per 10 min at rate 10, linearly; an hour reaches the weight bound and the fallback) unless
    the anchor holds them within max_deviation of the trained ones."""
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.drive import ANCHOR_EVERY, drive_anchor

    d = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")
    coeffs = drive_coeffs(d, "nn", learning_rate=20.0)
    st = drive_init(coeffs)
    rng = np.random.default_rng(2)
    n = 30000  # 10 min at 20 ms
    t = np.arange(n) * coeffs.ts
    target = np.stack([0.3 * np.sin(0.5 * t), 0.4 * np.sin(1.1 * t)], axis=1)
    meas = 0.9 * target + 0.05 * rng.standard_normal((n, 2))
    for k in range(n):
        _, st = drive_step(coeffs, st, target[k], meas[k])
        if anchored and k % ANCHOR_EVERY == 0:
            st = drive_anchor(coeffs, st, periods=ANCHOR_EVERY)
    dev = _deviation(coeffs, st)
    radius = coeffs.consts.anchor_radius
    print(f"anchored={anchored}: fallback {bool(st.fallback)}, deviation {dev.round(3)} / "
          f"radius {radius.round(3)}")
    if anchored:
        assert not bool(st.fallback) and np.all(dev <= radius * (1 + 1e-9))
    else:
        assert bool(st.fallback) or np.any(dev > 1.5 * radius)


def test_the_anchor_leaves_pid_and_frozen_controllers_alone():
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.drive import drive_anchor

    d = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")
    for coeffs in (drive_coeffs(d, "pid"), drive_coeffs(d, "nn", adapt=False)):
        st = drive_init(coeffs)
        assert drive_anchor(coeffs, st, periods=50) is st
    coeffs = drive_coeffs(d, "nn")
    st = drive_init(coeffs)
    assert np.all(_deviation(coeffs, drive_anchor(coeffs, st, periods=50)) == 0.0)


@pytest.mark.parametrize("ctl", ["nn", "pid"])
def test_one_chair_and_a_batch_of_one_bleed_alike_near_rest(chair, ctl):
    """The single chair's rest test (on floats) and the batch's (on arrays) agree on states
    drawn around the rest thresholds: every step gives the batch row's numbers exactly."""
    c = _coeffs(chair, ctl)
    rng = np.random.default_rng(3)
    r = c.rest_speed
    for _ in range(300):
        e1, e2 = rng.choice([-2 * r, -0.5 * r, 0.0, 0.5 * r, 2 * r], size=(2, 2))
        u = rng.uniform(-0.2, 0.2, 2)
        target = np.array([rng.choice([0.0, 0.5 * r, -0.5 * r, 3 * r]), 0.0])
        measured = target - rng.choice([0.0, 0.5 * r, -0.5 * r, 2 * r], size=2)
        one = drive_init(c)._replace(u=u, e1=e1, e2=e2)
        batch = drive_init(c, (1,))._replace(u=u[None], e1=e1[None], e2=e2[None])
        u1, s1 = drive_step(c, one, target, measured)
        ub, sb = drive_step(c, batch, target[None], measured[None])
        np.testing.assert_array_equal(s1.u, sb.u[0])
        np.testing.assert_array_equal(u1, ub[0])


def test_outer_products_are_the_same_bits_for_a_small_and_a_large_batch():
    """The gradient's products a_i * b_j: a broadcast product (small batches) and one of the
    operands repeated to the full shape (large ones) give the same bits."""
    from chairpilot.runtime import drive

    rng = np.random.default_rng(4)
    a, b = rng.standard_normal((300, 2, 4)), rng.standard_normal((300, 2, 1, 4))
    b[::7] = 0.0  # zeros of either sign
    b[::11] = -0.0
    assert a.size * 4 >= drive._OUTER_REPEAT > a[:10].size * 4
    big = drive._outer(a, b)
    want = a[..., None] * b
    assert big.shape == (300, 2, 4, 4)
    assert np.array_equal(big.view(np.int64), want.view(np.int64))
    assert np.array_equal(drive._outer(a[:10], b[:10]).view(np.int64), want[:10].view(np.int64))


@pytest.mark.parametrize("ctl", ["pid", "nn"])
@pytest.mark.parametrize("nk", [0, 1, 3])
def test_one_chair_on_floats_gives_the_batch_rows_bits(chair, nk, ctl):
    """A single chair steps on floats (a PID's whole step, the network's outputs after its
    increment): on states drawn at the saturation, rest and zero-sign edges, with non-finite
    targets and measurements, it gives a batch row's numbers bit for bit (every field of the
    state)."""
    from chairpilot.runtime import drive

    rng = np.random.default_rng(11 + nk)
    a = 0.5 * np.eye(nk) + 0.05 * rng.standard_normal((nk, nk))
    c = _coeffs(chair, ctl, comp_A=a, comp_B=rng.standard_normal((nk, 2)),
                comp_C=rng.standard_normal((2, nk)), comp_D=np.eye(2) + 0.1,
                feedforward=np.array([0.7, 0.4]))
    assert c.consts.bleeds
    edge = np.array([0.0, -0.0, 0.005, -0.005, 1.5, -1.5, 1.49, 0.3, -0.7, np.nan, np.inf])
    for k in range(3000):
        pool = edge[:-2] if k % 2 else edge[:2]  # every other draw: zeros of either sign
        draw = lambda *shape: rng.choice(pool, size=shape)  # noqa: E731 - finite states
        st = drive_init(c)._replace(e1=draw(2), e2=draw(2), u=draw(2), u_chair=draw(2),
                                    t_lag=draw(2), env=np.abs(draw(2)), xk=draw(nk))
        target = rng.choice(edge if k % 2 else edge[:2], size=2)
        measured = rng.choice(edge if k % 2 else edge[:2], size=2)
        if ctl == "pid":  # (what drive_step returns for it)
            assert drive._pid_one(c, st, target, measured) is not None
        u1, s1 = drive_step(c, st, target, measured)
        ub, sb = drive_step(c, _batch_of_one(st), target[None], measured[None])
        assert np.array_equal(u1.view(np.int64), ub[0].view(np.int64))
        for f in ("e1", "e2", "u", "u_chair", "xk", "t_lag", "env", "grow_count"):
            assert np.array_equal(getattr(s1, f).view(np.int64),
                                  getattr(sb, f)[0].view(np.int64)), f
        for f in ("hidden", "output", "grad_hidden", "grad_output") if ctl == "nn" else ():
            for j in range(2):
                assert np.array_equal(getattr(s1, f)[j].view(np.int64),
                                      getattr(sb, f)[j][0].view(np.int64)), f
    st = drive_init(c)._replace(u=np.array([np.nan, 0.0]))  # a non-finite state: numpy's step
    u1, _ = drive_step(c, st, np.zeros(2), np.zeros(2))
    ub, _ = drive_step(c, _batch_of_one(st), np.zeros((1, 2)), np.zeros((1, 2)))
    assert np.array_equal(u1, ub[0], equal_nan=True)


def _batch_of_one(st):
    """The one-chair state ``st`` as a batch of one."""
    return st._replace(**{f: getattr(st, f)[None] for f in
                          ("e1", "e2", "u", "u_chair", "xk", "t_lag", "env", "grow_count",
                           "fallback", "reason")}, packed=None)
