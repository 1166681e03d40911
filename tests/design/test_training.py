"""design/control/training.py: the episode method (default) and the online method of NNC_v / NNC_w."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from pathlib import Path

from chairpilot.design.errors import TrainingError
from chairpilot.design.control.training import (HIDDEN_SIZES, NeuralTrainer, as_design, episode_function,
                             excitation, hf_gain_bound, local_hf_gain, training_references)
from chairpilot.design.control.bounds import MS_MAX, MS_TOLERANCE
from chairpilot.runtime.artefact import seal, validate

CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")


@pytest.fixture(scope="module")
def design(paper_design):
    """The paper's design at 16 corners and 8 samples (stored: tests/conftest.py)."""
    return paper_design


def _short(**kw) -> NeuralTrainer:
    """The online method, short settings."""
    base = dict(seed=0, method="online", epoch_s=15.0, max_epochs=5, tol=0.05, patience=2,
                progress=False)
    base.update(kw)
    return NeuralTrainer(**base)


@pytest.mark.slow  # trains (the default suite's one training: the episode smoke test)
def test_seeded_training_is_reproducible(design):
    a = _short(max_epochs=2).fit(design)
    b = _short(max_epochs=2).fit(design)
    c = _short(max_epochs=2, seed=4).fit(design)
    for k in ("v", "w"):
        for i in range(2):
            np.testing.assert_array_equal(a.weights_[k][i], b.weights_[k][i])
        assert not np.array_equal(a.weights_[k][0], c.weights_[k][0])


@pytest.mark.slow  # trains (the default suite's one training: the episode smoke test)
def test_short_online_training_learns_and_reports_its_convergence(design):
    tr = _short().fit(design)
    # the weights moved far from the small random start, and the closed loop got better
    h0, o0 = NeuralTrainer(seed=3, init_std=0.1).initial_weights()
    assert np.linalg.norm(tr.weights_["v"][1] - o0[0]) > 0.1
    assert min(tr.costs_) < 0.9 * tr.costs_[0]
    assert [h["cost"] for h in tr.history_] == tr.costs_[1:]
    # converged exactly when the last costs reached the plateau (the criterion, not a guess)
    plateau, _ = tr._plateau(tr.costs_, [h["rate"] for h in tr.history_],
                             [bool(h["accepted"]) for h in tr.history_])
    assert tr.converged_ == plateau
    assert ("not converged" in tr.status_) is (not tr.converged_)
    prov = tr.provenance()
    assert prov["cost_start"] == tr.costs_[0] and "closed-loop cost" in prov["criterion"]


def test_plateau_criterion_of_the_online_method():
    tr = NeuralTrainer(method="online", tol=0.01, patience=3, learning_rate=0.015)
    live = [0.015] * 6
    assert tr._plateau([4.0, 3.0, 2.0, 2.005, 2.01, 2.0], live)[0]  # flat for 3 epochs
    assert not tr._plateau([4.0, 3.0, 2.0, 2.005, 2.01], live)[0]  # too few epochs
    # a steady drift is no plateau, whichever way it goes (the paper's rule rises)
    rising = list(4.0 * 1.007 ** np.arange(6))
    assert not tr._plateau(rising, live)[0]
    assert tr._plateau(rising, live)[1] == pytest.approx(1.007 ** 3 - 1)
    # a plateau made by a vanished learning rate, or by epochs the stability guard discarded
    # (the weights stayed put), is not convergence
    assert not tr._plateau([4.0, 3.0, 2.0, 2.0, 2.0, 2.0], [0.015, 0.01, 0.001, 0.001, 0.001,
                                                               0.001])[0]
    flat = [4.0, 3.0, 2.0, 2.0, 2.0, 2.0]
    assert tr._plateau(flat, live, [True] * 6)[0]
    assert not tr._plateau(flat, live, [True, True, True, False, True, True])[0]


@pytest.mark.slow  # trains (the default suite's one training: the episode smoke test)
def test_the_papers_rule_does_not_converge_when_its_cost_keeps_moving(design):
    """The paper's rule (constant rate 0.015): the criterion sees the closed-loop cost drift
    and reports the cap; the previous weight-change test passed after 2 epochs."""
    from chairpilot.design.control.acceptance import TRAINING_METHODS

    tr = NeuralTrainer(seed=0, progress=False, **{**TRAINING_METHODS["paper"], "epoch_s": 8.0,
                                                  "max_epochs": 4, "patience": 2,
                                                  "tol": 1e-4}).fit(design)
    assert not tr.converged_ and tr.epochs_ == 4
    assert "epoch cap (4)" in tr.status_ and "closed-loop cost" in tr.status_
    assert max(h["weight_change"] for h in tr.history_) < 0.02  # the old test: "converged"
    assert tr.provenance()["converged"] is False


@pytest.mark.slow  # trains (the default suite's one training: the episode smoke test)
def test_not_converged_is_reported(design):
    tr = _short(max_epochs=1, tol=1e-12).fit(design)
    assert not tr.converged_ and tr.epochs_ == 1
    assert tr.provenance()["converged"] is False


@pytest.mark.slow  # trains (the default suite's one training: the episode smoke test)
def test_to_artefact_shapes_and_it_validates(design):
    tr = _short(max_epochs=2).fit(design)
    nn = tr.to_artefact()
    assert nn["learning_rate"] == 0.015
    for k, h in zip(("v", "w"), HIDDEN_SIZES):
        assert np.shape(nn[k]["hidden"]) == (h, 3) and np.shape(nn[k]["output"]) == (h,)
        assert len(nn[k]["input_scale"]) == 3
    doc = design.to_dict()
    doc.pop("sha256")
    doc["nn"] = nn
    doc["pid"] = {"method": "x", "v": {"kp": 1, "ki": 1, "kd": 0},
                  "w": {"kp": 1, "ki": 1, "kd": 0}}
    d = validate(seal(doc), source="t")
    np.testing.assert_array_equal(d.nn.v.hidden, tr.weights_["v"][0])
    # the exported bound leaves room above the trained weights
    for k in ("v", "w"):
        h, o = tr.weights_[k]
        assert np.sqrt(np.sum(h ** 2) + np.sum(o ** 2)) < nn["weight_bound"]


def test_training_mirrors_the_runtime_online_rule(design):
    """With gradient="paper", one training epoch equals the runtime's own learning (numpy)."""
    from dataclasses import replace

    from chairpilot.simulation.drive_loop import DriveLoop, simulate_drive
    from chairpilot.simulation.plant import SampledPlant

    tr = NeuralTrainer(seed=1, gradient="paper", learning_rate=0.5, progress=False)
    from chairpilot.design.control.training import gradient_function

    scales = tr.input_scales(design)
    plant = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    h, o = tr.initial_weights()
    lim = design.limits
    tg = excitation(300, ts=design.ts, v_max=lim.v_max, w_max=lim.w_max, a_max=lim.a_max,
                    alpha_max=lim.alpha_max, seed=2)
    funcs = [gradient_function(n) for n in HIDDEN_SIZES]
    h_tr, o_tr, _, _ = tr.run_epoch(design, plant, h, o, scales, tg, funcs)
    coeffs = replace(tr.training_coeffs(design, h, o, scales), adapt=True, learning_rate=0.5)
    st = simulate_drive(DriveLoop(coeffs, plant), tg).state.drive
    for j in range(2):
        np.testing.assert_allclose(st.hidden[j], h_tr[j], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(st.output[j], o_tr[j], rtol=1e-9, atol=1e-12)
    assert not np.allclose(h_tr[0], h[0])


def test_excitation_moves_both_loops_within_limits(design):
    lim = design.limits
    tg = excitation(3000, ts=design.ts, v_max=lim.v_max, w_max=lim.w_max, a_max=lim.a_max,
                    alpha_max=lim.alpha_max, seed=0)
    assert np.all(np.abs(tg[:, 0]) <= lim.v_max) and np.all(np.abs(tg[:, 1]) <= lim.w_max)
    for j in range(2):
        assert len(np.unique(np.round(tg[:, j], 9))) > 20  # many levels and ramps
    assert abs(np.corrcoef(tg[:, 0], tg[:, 1])[0, 1]) < 0.3  # independent loops


def test_bad_parameters_are_refused(design):
    for kw in (dict(learning_rate=0.0), dict(input_gain=(1, -1, 1)), dict(gradient="adam"),
               dict(method="adam"), dict(ms_max=1.0), dict(n_restarts=-1),
               dict(integral_weight=(0.0, -1.0)), dict(integral_weight=(1.0,)),
               dict(operating_rounds=-1)):
        with pytest.raises(TrainingError):
            NeuralTrainer(**kw).fit(design)
    with pytest.raises(TrainingError, match="before fit"):
        NeuralTrainer().to_artefact()


def test_as_design_accepts_a_document(design):
    assert as_design(design) is design
    with pytest.raises(TypeError):
        as_design(42)


@pytest.mark.slow
def test_full_online_training_learns(design):
    """The online method with the closed-loop gradient at its defaults: the closed-loop cost
    falls (measured seed 0: 4.11 -> 1.69 in 11 epochs); its learning rate decays (0.85 per
    epoch) below a tenth of its start before the cost reaches a plateau: not converged."""
    tr = NeuralTrainer(seed=0, method="online", progress=False).fit(design)
    assert tr.costs_[-1] < 0.6 * tr.costs_[0]
    assert ("not converged" in tr.status_) is (not tr.converged_)
    print(f"online training: {tr.epochs_} epochs in {tr.time_s_:.1f} s: {tr.status_}")


# ---------------------------------------------------------------------------- episode method

def _episode(**kw) -> NeuralTrainer:
    """The episode method, short settings (2 corners, 2 s episodes)."""
    base = dict(seed=0, n_train_corners=6, n_train_samples=0, episode_s=2.0, max_iter=120,
                min_attempts=1, progress=False)
    base.update(kw)
    return NeuralTrainer(**base)


def _family_check(design, tr):
    from chairpilot.design.control.evaluation import nn_equivalent_gains, stability_report
    from chairpilot.simulation.family import design_family, family_plants

    gains = tuple(nn_equivalent_gains(*tr.weights_[k], tr.input_scale_[k], design.ts)
                  for k in ("v", "w"))
    plants = family_plants(design_family(design), n_corners=16, n_samples=8, seed=0,
                           include_nominal=True)
    return stability_report(design, {"nn": gains}, plants)["nn"]


@pytest.mark.slow  # trains
@pytest.mark.parametrize("seed", [0, 2])
def test_episode_training_is_stable_on_the_family_for_two_seeds(design, seed):
    tr = _episode(seed=seed).fit(design)
    assert tr.converged_, tr.status_
    rep = _family_check(design, tr)
    assert rep["stable_all"] and rep["margins_ok"], rep
    # short settings: |S| <= 1.8 x 0.97 on 7 plants (nominal + 6 corners) at zero error,
    # constant errors and the met points, checked here on 25 others (default settings: the
    # gate's 97 plants, the slow test below)
    assert max(rep["max_ms"]) < 2.0
    for h in tr.history_:
        if h["accepted"]:  # the accepted loops met the comfort bounds of the guard
            assert h["comfort"] and h["ms"] <= (1 + MS_TOLERANCE) * MS_MAX
    for k in ("v", "w"):
        assert local_hf_gain(*tr.weights_[k], tr.input_scale_[k]) <= tr.hf_bound_[k] * 1.01
    assert tr.time_s_ > 0 and tr.cpu_s_ > 0


def test_episode_training_is_seeded_and_learns(design):
    """The default suite's one training (a smoke test of the trainer: one corner, 1 s
    episodes, 15 iterations); every other training test is slow, and the other tests load the
    trained designs of tests/data/designs."""
    short = dict(seed=1, max_iter=15, n_train_corners=1, episode_s=1.0)
    a = _episode(**short).fit(design)
    b = _episode(**short).fit(design)
    for k in ("v", "w"):
        np.testing.assert_array_equal(a.weights_[k][0], b.weights_[k][0])
    for h in a.history_:  # every accepted step decreased the objective (Armijo, feasible path)
        trace = np.array(h["objective_trace"])
        assert np.all(np.diff(trace) <= 0)
        # a seeded start learns; a heavier retry starts where its round ended and may find no
        # step at all (a failed line search: a trace of one value)
        assert trace[-1] < trace[0] if h["round"] == 0 else len(trace) >= 1
    prov = a.provenance()
    assert prov["method"] == "episode" and prov["history"] and prov["cpu_s"] > 0
    nn = a.to_artefact()
    assert nn["training_method"] == "episode" and nn["training_constraints"]["ms_max"] == MS_MAX


def test_episode_loss_equals_the_runtime_simulation(design):
    """The CasADi episode (the training's model of the loop, anti-windup hold included) is the
    runtime's drive step on the chair (chairpilot.simulation.drive_loop), for a stack of plants."""
    from chairpilot.design.control.training import (LOOPS, _plant_values, _row_structure, episode_losses,
                                 loop_feedforward)
    from chairpilot.simulation.drive_loop import DriveLoop, drive_loop_init, drive_loop_step
    from chairpilot.simulation.family import design_family, family_plants
    from chairpilot.simulation.plant import SampledPlant

    tr = NeuralTrainer(seed=5)
    scales = tr.input_scales(design)
    rng = np.random.default_rng(0)
    hidden = [rng.normal(0, 1.5, (h, 3)) for h in HIDDEN_SIZES]
    output = [rng.normal(0, 1.5, h) for h in HIDDEN_SIZES]
    plants = family_plants(design_family(design), n_corners=2, n_samples=0, seed=3,
                           include_nominal=True)
    sps = [SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max) for p in plants]
    stack = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    n = 120
    for j in range(2):
        refs = training_references(design, j, n_steps=n)
        st_ = _row_structure(sps, j)
        E = episode_function(design, j, st_, n_hidden=HIDDEN_SIZES[j], scale=scales[LOOPS[j]],
                             n_steps=n, overshoot_weight=0.7,
                             feedforward=loop_feedforward(design, j), integral_weight=0.6)
        w = np.concatenate([hidden[j].ravel(order="F"), output[j]])
        h2 = [np.zeros_like(h) for h in hidden]
        o2 = [np.zeros_like(o) for o in output]
        h2[j], o2[j] = hidden[j], output[j]  # the other loop's network outputs zero
        ff = (loop_feedforward(design, 0), loop_feedforward(design, 1))
        assert ff[j] != 0.0  # the comparison covers the runtime's feed-forward path too
        coeffs = tr.training_coeffs(design, h2, o2, scales, feedforward=ff)
        for r in refs[[2, 5]]:  # the large step (saturates) and the reversal
            ref = episode_losses(design, coeffs, stack, j, r, overshoot_weight=0.7,
                                 integral_weight=0.6)
            loss = [float(E(w, *_plant_values(sp, j, st_), r)) for sp in sps]
            np.testing.assert_allclose(loss, ref, rtol=1e-12)
            # the integrated-error term is in it (and is not small)
            plain = episode_losses(design, coeffs, stack, j, r, overshoot_weight=0.7)
            assert np.all(ref > 1.05 * plain)
        # the large step saturated the chair's inputs and kept the anti-windup hold busy
        loop = DriveLoop(coeffs, stack)
        ls, held, saturated = drive_loop_init(loop), 0, False
        for rk in refs[2]:
            tg = np.zeros(2)
            tg[j] = rk
            at_output, at_chair = _hold_flags(coeffs, ls.drive, tg, ls.measured)
            held += int(np.count_nonzero((at_output | at_chair)[:, j]))
            u_chair, ls = drive_loop_step(loop, ls, tg, learn=False)
            saturated |= bool(np.any(np.abs(u_chair) >= design.limits.u_max))
        assert saturated and held > 0, (saturated, held)


def _hold_flags(coeffs, st, target, measured):
    """Which loops' increments the runtime's anti-windup hold drops in this period:
    (loop output at its limit, chair input alone at its limit), each (..., 2) bool."""
    from chairpilot.runtime.drive import nn_forward, nn_inputs

    e = target - measured
    if coeffs.controller == "nn":
        du = np.stack([nn_forward(st.hidden[j], st.output[j],
                                  nn_inputs(coeffs.input_scale[j], e[..., j], st.e1[..., j],
                                            st.e2[..., j]))[0] for j in range(2)], axis=-1)
    else:
        du = (coeffs.kp * (e - st.e1) + coeffs.ki * coeffs.ts * e
              + coeffs.kd / coeffs.ts * (e - 2 * st.e1 + st.e2))
    push = np.sign(du)
    at_output = (st.u + coeffs.feedforward * target) * push >= coeffs.u_max
    at_chair = st.u_chair * coeffs.comp_sign * push >= coeffs.u_max
    return at_output, at_chair & ~at_output


@pytest.mark.parametrize("controller", ["nn", "pid"])
def test_symbolic_drive_step_equals_the_runtime_step(design, controller):
    """The CasADi drive step (training's model of the loop) and chairpilot.runtime.drive.drive_step agree
    to 1e-12 over a multi-step episode from random and saturated states, with random inputs
    that keep the anti-windup hold busy (both of its conditions)."""
    import casadi as ca
    from dataclasses import replace

    from chairpilot.design.control.training import SymbolicDriveState, symbolic_drive_step
    from chairpilot.runtime.drive import drive_init, drive_step

    rng = np.random.default_rng(11 if controller == "nn" else 12)
    hidden = [rng.normal(0, 1.5, (h, 3)) for h in HIDDEN_SIZES]
    output = [rng.normal(0, 0.5, h) for h in HIDDEN_SIZES]
    scales = NeuralTrainer().input_scales(design)
    coeffs = NeuralTrainer.training_coeffs(design, hidden, output, scales,
                                           feedforward=(0.6, -0.9))
    if controller == "pid":
        coeffs = replace(coeffs, controller="pid", kp=np.array([1.3, 0.4]),
                         ki=np.array([6.0, 2.5]), kd=np.array([0.02, 0.01]))
    umax = coeffs.u_max
    nk = coeffs.comp_A.shape[0]
    st = drive_init(coeffs)._replace(
        e1=rng.normal(0, 0.5, 2), e2=rng.normal(0, 0.5, 2), u=np.array([umax[0], -0.3]),
        u_chair=np.array([0.2, -umax[1]]), xk=rng.normal(0, 0.3, nk))
    n = 200
    targets = rng.uniform(-1.2, 1.2, (n, 2)) * [design.limits.v_max, design.limits.w_max]
    measured = targets + rng.normal(0, 0.6, (n, 2))
    measured[n // 2:n // 2 + 8] = targets[n // 2:n // 2 + 8]  # zero errors: du = 0 exactly
    # the chair measured at rest (v error below rest_speed for three periods and more): with a
    # zero v target, and with a small v target of either sign (the bleed acts where the v
    # output pushes against it)
    rs = coeffs.rest_speed
    for a, tv in ((n // 4, 0.0), (3 * n // 4, 0.4 * rs), (3 * n // 4 + 12, -0.4 * rs)):
        targets[a:a + 12, 0] = tv
        measured[a:a + 12, 0] = tv + rng.uniform(-0.5 * rs, 0.5 * rs, 12)

    sym = SymbolicDriveState(*(ca.SX.sym(name, m) for name, m in
                               (("e1", 2), ("e2", 2), ("u", 2), ("u_chair", 2), ("xk", nk))))
    T, M = ca.SX.sym("target", 2, n), ca.SX.sym("measured", 2, n)
    s, outs = sym, []
    for k in range(n):
        u_chair, s = symbolic_drive_step(coeffs, s, T[:, k], M[:, k])
        outs.append(ca.vertcat(u_chair, s.e1, s.e2, s.u, s.u_chair, s.xk))
    f = ca.Function("episode", [*sym, T, M], [ca.horzcat(*outs)])
    got = np.array(f(*(np.reshape(a, (-1, 1)) for a in (st.e1, st.e2, st.u, st.u_chair, st.xk)),
                     targets.T, measured.T)).T

    held = np.zeros(2, int)
    bled = 0
    ref = []
    for k in range(n):
        at_output, at_chair = _hold_flags(coeffs, st, targets[k], measured[k])
        held += [int(np.sum(at_output)), int(np.sum(at_chair))]
        bled += int(_at_rest(coeffs, st, targets[k], measured[k]) and abs(st.u[0]) > 1e-6)
        u_chair, st = drive_step(coeffs, st, targets[k], measured[k])
        ref.append(np.concatenate([u_chair, st.e1, st.e2, st.u, st.u_chair, st.xk]))
    ref = np.array(ref)
    assert not st.fallback
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)
    # the episode exercised the hold by the loop output and by the chair input alone, and
    # the saturation of both
    assert held[0] >= 3 and held[1] >= 3, held
    assert np.any(np.abs(ref[:, 6:8]) == umax) and np.any(np.abs(ref[:, :2]) == umax)
    # and the rest bleed of the v output, on a non-zero output
    assert bled >= 10, bled


def _at_rest(coeffs, st, target, measured) -> bool:
    """Whether the runtime bleeds the v output in this period: the v error below rest_speed
    this period and the two before, the v target zero or small and pushed against."""
    rs, tv = coeffs.rest_speed, target[0]
    e = target[0] - measured[0]
    return bool(abs(tv) < rs and max(abs(e), abs(st.e1[0]), abs(st.e2[0])) < rs
                and (tv == 0.0 or st.u[0] * tv < 0.0))


def test_local_hf_gain_bounds_every_local_linearisation():
    rng = np.random.default_rng(3)
    H, o, sc = rng.normal(0, 2, (5, 3)), rng.normal(0, 2, 5), np.array([0.7, 0.7, 0.7])
    bound = local_hf_gain(H, o, sc)
    worst = 0.0
    for _ in range(2000):
        x = rng.normal(0, 2, 3)
        g = (o * (1 - np.tanh(H @ x) ** 2)) @ H * sc  # d du / d(raw inputs) at x
        worst = max(worst, abs(g[0] + g[1] / 2 + 2 * g[2]))
    assert worst <= bound and worst > 0.3 * bound


def test_hf_bound_is_the_robust_pid_one(design):
    from chairpilot.design.control.pid import root_locus_pid

    f = design.discrete_v
    rl = root_locus_pid(f.b, f.a, design.ts)
    assert hf_gain_bound(design, 0, factor=3.0) == pytest.approx(
        3.0 * (rl.kp + rl.ki * design.ts / 2 + 2 * rl.kd / design.ts))


def test_references_cover_steps_ramps_and_both_signs(design):
    from chairpilot.design.control.evaluation import commanded_steps

    r = training_references(design, 0, n_steps=150)
    lim = design.limits
    assert r.shape == (7, 150) and np.all(np.abs(r) <= lim.v_max)
    # episode 6 is the small step of the comfort sweep (no input saturates there)
    assert r[6, -1] == pytest.approx(0.02 * lim.v_max) and np.all(r[6, :3] == 0)
    assert r.min() < 0 < r.max() and np.all(r[:, 0] == 0)
    slopes = np.max(np.abs(np.diff(r[3:5], axis=1)), axis=1) / design.ts
    assert np.all(slopes <= lim.a_max * (1 + 1e-9))
    # episode 4 is the gate's commanded comfort step (through the runtime's limiter), with the
    # limiter's jerk bound; it starts 2 samples earlier than the evaluation's
    cmd = commanded_steps(design)["step_v"][:, 0]
    np.testing.assert_allclose(r[4, 3:], cmd[5:5 + 147], rtol=0, atol=1e-12)
    jerk = np.max(np.abs(np.diff(r[4], 2))) / design.ts ** 2
    assert jerk <= lim.jerk_max * (1 + 1e-6)


@pytest.mark.slow  # trains (the default suite's one training: the episode smoke test)
def test_guard_failure_is_not_converged(design):
    """An impossible sensitivity bound leaves no feasible start: reported, not exported."""
    tr = _episode(ms_max=1.0001, n_restarts=0, max_iter=5, n_train_corners=1,
                  episode_s=1.0).fit(design)
    assert not tr.converged_ and "guard failed" in tr.status_


@pytest.mark.slow
@pytest.mark.parametrize("seed", range(5))
def test_default_episode_training_meets_the_target_for_five_seeds(design, seed):
    """The target with the default settings: stable with margins on the family, NN / best PID
    IAE ratios within the target -- for ``chairpilot train --seed N``, N = 0..4 (the seed draws
    the network's starts AND the family plants the PID is synthesised and both are checked on,
    as benchmarks/bench_training.py runs it; with the plants of seed 0 for every network seed,
    step v measured 1.06-1.12)."""
    from chairpilot.design.control.acceptance import train_design

    doc, res = train_design(design, seed=seed, trainer=NeuralTrainer(seed=seed, progress=False),
                            n_corners=64, n_samples=32)
    s = res["stability"]["nn"]
    assert s["stable_all"] and s["margins_ok"] and max(s["max_ms"]) <= 1.854
    assert res["bounds"]["nn"]["passed"] and res["bounds"]["pid_robust_cvxpy"]["passed"]
    print(f"seed {seed}: {res['nn_vs_best_pid']}, PM {s['min_pm_deg']:.1f}, "
          f"Ms {s['max_ms']}, {doc['provenance']['training']['time_s']} s")
    # like for like (the same Ms and comfort bounds for both, on the same plants): the NN is
    # within 10 % of the best PID on the v loop and better on the omega loop (measured seeds
    # 0-4: step v 0.79-1.08, ramp v 0.80-1.02, omega 0.78-0.88; with the NN bounded at Ms 1.9
    # against the PID's 1.8, as before, it was <= 1 everywhere: that comparison was not fair)
    for test, r in res["nn_vs_best_pid"].items():
        assert r["nominal"] <= (1.0 if test.endswith("_w") else 1.1), (test, r)
        assert r["family_max"] <= 1.2, (test, r)
    # and the tracking targets still hold with the comfort-bounded loops (nominal chair)
    from chairpilot.runtime.artefact import seal, validate
    from chairpilot.runtime.trajectory import door_trajectory, square_trajectory
    from chairpilot.simulation.batch import simulate_batch

    trained = validate(seal(doc), source="test")
    wb = trained.geometry.wheelbase
    for ctrl in ("nn", "pid"):
        sq = simulate_batch(trained, [trained.plant],
                            square_trajectory(limits=trained.limits, wheelbase=wb),
                            controller=ctrl, adapt=False).metrics
        door = simulate_batch(trained, [trained.plant],
                              door_trajectory(limits=trained.limits, wheelbase=wb),
                              controller=ctrl, adapt=False).metrics
        assert float(sq["max_cross_track_m"][0]) <= 0.02, (ctrl, sq)
        assert float(door["min_door_clearance_m"][0]) >= 0.08, (ctrl, door)


def test_met_operating_points_become_constraints(design):
    """The operating points the pair meets in the nonlinear runs: the largest local sensitivity
    peak there is found, and once the worst points are added to a loop's constraints, a network
    whose peak there exceeds the bound is infeasible (while it is feasible without them)."""
    from chairpilot.design.control.frequency import channel_responses
    from chairpilot.design.control.pid import root_locus_pid
    from chairpilot.design.control.training import LOOPS, hf_gain_bound
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.plant import SampledPlant

    trained = load_design(Path(__file__).resolve().parents[1] / "data" / "designs"
                          / "trained.json")
    tr = NeuralTrainer(seed=0, n_train_corners=2, n_train_samples=0, episode_s=0.5,
                       progress=False)
    plants = tr.training_plants(design)
    sps = [SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max) for p in plants]
    w_grid = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 60)
    w_fine = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 400)
    rl = [root_locus_pid(f.b, f.a, design.ts).gains()
          for f in (design.discrete_v, design.discrete_w)]
    scales = {k: np.array(getattr(trained.nn, k).input_scale) for k in LOOPS}
    ctx = {"plants": plants, "robust": plants, "sps": sps, "w_grid": w_grid, "w_fine": w_fine,
           "P": channel_responses(design, plants, w_grid),
           "P_fine": channel_responses(design, plants, w_fine), "rl": rl, "scales": scales}
    weights = {k: (np.array(getattr(trained.nn, k).hidden),
                   np.array(getattr(trained.nn, k).output)) for k in LOOPS}
    found = tr._met_refinement(design, ctx, weights)
    j, name = 1, "w"
    f = found[name]
    assert f["n_points"] > 1000 and f["worst"].shape == (tr.n_operating_points, 3)
    assert 1.0 < f["max_ms"] < 2.0
    h, o = weights[name]
    wv = np.concatenate([h.ravel(order="F"), o])
    # the peak reported is the peak at the worst point returned (training plants, fine grid)
    from chairpilot.design.control.evaluation import nn_local_gains
    from chairpilot.design.control.frequency import pid_basis

    def peak(points, P, grid):
        g = nn_local_gains(h, o, scales[name], points, design.ts) @ pid_basis(grid, design.ts).T
        return np.max(1.0 / np.abs(1.0 + P[None, :, j] * g[:, None, :]), axis=(1, 2))

    assert peak(f["worst"][:1], ctx["P_fine"], w_fine)[0] == pytest.approx(f["max_ms"])
    # an input where the local peak is above the constrained points' (a large error
    # difference saturates some neurons): with a bound between the two, the network is
    # feasible when only the constant errors are constrained, infeasible with that point added
    base = tr.operating_points(design, j, scales[name])
    ms_base = float(np.max(peak(base, ctx["P"], w_grid)))
    cands = np.random.default_rng(0).uniform(-3.0, 3.0, (400, 3))
    ms_c = peak(cands, ctx["P"], w_grid)
    x_star = cands[int(np.argmax(ms_c))][None]
    assert ms_c.max() > 1.02 * ms_base
    tr.ms_max, tr.ms_headroom = 0.5 * (ms_base + float(ms_c.max())), 0.0
    hf = 10.0 * hf_gain_bound(design, j, factor=tr.hf_factor)
    _, feasible = tr._episode_problem(design, j, plants, sps, ctx["P"], w_grid, scales[name],
                                      hf, rl[0])
    _, feasible_met = tr._episode_problem(design, j, plants, sps, ctx["P"], w_grid,
                                          scales[name], hf, rl[0], extra=x_star)
    assert feasible(wv) and not feasible_met(wv)


def test_the_episode_functions_are_built_once_per_loop(design, monkeypatch):
    """The rounds at the met operating points change only the constraints: given the same
    ``episodes`` dict, a loop's episode functions are built once, and the objective built from the
    kept functions is the one built afresh (its value and its gradient)."""
    import chairpilot.design.control.training as training
    from chairpilot.design.control.training import LOOPS, hf_gain_bound

    builds = []
    real = training._episode_functions
    monkeypatch.setattr(training, "_episode_functions",
                        lambda *a, **k: builds.append(a[1]) or real(*a, **k))
    tr = NeuralTrainer(seed=0, n_train_corners=1, n_train_samples=0, episode_s=0.4,
                       progress=False)
    plants, sps, w_grid, P, rl, scales = _problem_parts(design, tr)
    kept: dict = {}
    rng = np.random.default_rng(2)
    for j in (0, 1, 0, 1):
        hf = hf_gain_bound(design, j, factor=tr.hf_factor)
        extra = rng.normal(0, 0.1, (2, 3))
        F, feasible = tr._episode_problem(design, j, plants, sps, P, w_grid,
                                          scales[LOOPS[j]], hf, rl[1 - j], extra=extra,
                                          episodes=kept)
        F0, _ = tr._episode_problem(design, j, plants, sps, P, w_grid, scales[LOOPS[j]], hf,
                                    rl[1 - j], extra=extra)
        wv = tr._episode_start(j, 0, float(np.sign(np.real(P[0, j, 0]))), feasible)
        assert feasible(wv) and np.isfinite(float(np.asarray(F0(wv, 40.0)[0]).ravel()[0]))
        for a, b in zip(F(wv, 40.0), F0(wv, 40.0)):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
        value, full = (float(np.asarray(x).ravel()[0]) for x in (F.value(wv, 40.0),
                                                                  F(wv, 40.0)[0]))
        assert value == pytest.approx(full, rel=1e-12)
    assert builds == [0, 0, 1, 1, 0, 1]  # kept v, fresh v, kept w, fresh w; then fresh only


def _episode_pair(design, j, n_steps, compiled):
    """A loop's episode functions (``_episode_functions``) on two family plants, compiled or
    not (``CompileConfig(enabled=...)``), with their inputs."""
    from chairpilot.design.control.compiled import CompileConfig
    from chairpilot.design.control.evaluation import jerk_bounds
    from chairpilot.design.control.training import (LOOPS, _episode_functions, _plant_values,
                                                    _row_structure, jerk_values, loop_feedforward)
    from chairpilot.simulation.family import design_family, family_plants
    from chairpilot.simulation.plant import SampledPlant

    plants = family_plants(design_family(design), n_corners=1, n_samples=0, seed=3,
                           include_nominal=True)
    sps = [SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max) for p in plants]
    st_ = _row_structure(sps, j)
    ep = _episode_functions(design, j, st_, n_steps=n_steps,
                            compile_config=CompileConfig(enabled=compiled),
                            n_hidden=HIDDEN_SIZES[j], scale=NeuralTrainer().input_scales(
                                design)[LOOPS[j]], overshoot_weight=1.0, integral_weight=1.0,
                            feedforward=loop_feedforward(design, j), overshoot_max=0.09,
                            jerk_max=0.5 * jerk_bounds(design)[j])
    vals = [np.stack(v, axis=1) for v in zip(*(_plant_values(sp, j, st_) for sp in sps))]
    return ep, vals, jerk_values(plants[0], j, st_)


@pytest.mark.skipif(CC is None, reason="no C compiler")
def test_the_compiled_episode_functions_are_the_virtual_machines_to_the_bit(design):
    """The training's episodes compiled to C (the period and its reverse sweep) give the same
    bits as CasADi's virtual machine running the same functions: the losses, the adjoint's
    gradient and the jerk episode's gradient, on random weights that saturate the chair."""
    n = 60
    rng = np.random.default_rng(4)
    for j in range(2):
        vm, vals, (jx, ju) = _episode_pair(design, j, n, compiled=False)
        cc, _, _ = _episode_pair(design, j, n, compiled=True)
        assert cc.compiled and not vm.compiled
        refs = training_references(design, j, n_steps=n)
        R = np.repeat(refs, vals[0].shape[1], axis=0).T  # every reference on every plant
        m = R.shape[1]
        args = [np.tile(v, len(refs)) for v in vals]
        for _ in range(3):
            w = rng.normal(0.0, 1.0, 4 * HIDDEN_SIZES[j])
            wl, we = rng.uniform(0.0, 1.0, (2, 1, m))
            out = [[np.asarray(x) for x in (*f.value.map(m, "serial")(w, *args, R),
                                           *f.adjoint.map(m, "serial")(w, *args, R, wl, we))]
                   for f in (vm, cc)]
            for f in (vm, cc):
                nominal = (w, *(v[:, 0] for v in vals), refs[4], jx, ju)
                out.append([np.asarray(x) for x in (*f.jerk(*nominal),
                                                    *f.jerk_adjoint(*nominal, 0.3, 0.2, 0.7))])
            assert np.all(out[0][0] > 0) and np.any(out[0][1] > 0)  # losses; past the bound
            assert out[2][2] > 0 and np.any(out[2][-1] != 0)  # the jerk excess, its gradient
            for a, b in zip(out[0] + out[2], out[1] + out[3]):
                np.testing.assert_array_equal(a, b)


def test_without_a_compiler_the_episodes_run_on_the_virtual_machine(design, monkeypatch):
    """No compiler found: the episode functions are CasADi's own (not compiled), and they are
    the runtime simulation's episode (test_episode_loss_equals_the_runtime_simulation)."""
    import chairpilot.runtime.cengine as cengine
    from chairpilot.runtime.cengine import CEngineError

    def none():
        raise CEngineError("no C compiler found")

    monkeypatch.setattr(cengine, "find_compiler", none)
    ep, vals, _ = _episode_pair(design, 0, 30, compiled=True)
    assert not ep.compiled
    assert ep.value.class_name() == "MXFunction" and ep.adjoint.class_name() == "MXFunction"


def test_only_an_objective_that_runs_enough_periods_is_compiled(design, monkeypatch):
    """A short training's episodes stay on the virtual machine (the compiler would cost more
    than they save: ``CompileConfig.min_periods``); with the threshold at zero they are
    compiled, and the objective is the same."""
    import chairpilot.design.control.training as training
    from chairpilot.design.control.compiled import CompileConfig

    seen = []
    real = training._episode_functions
    monkeypatch.setattr(training, "_episode_functions", lambda *a, **k: seen.append(
        k["compile_config"].enabled) or real(*a, **k))
    objectives = []
    for cc in (CompileConfig(), CompileConfig(min_periods=0)):
        tr = NeuralTrainer(seed=0, n_train_corners=1, n_train_samples=0, episode_s=0.4,
                           progress=False, compiled=cc)
        plants, sps, w_grid, P, rl, scales = _problem_parts(design, tr)
        F, feasible = tr._episode_problem(design, 0, plants, sps, P, w_grid, scales["v"],
                                          hf_gain_bound(design, 0, factor=tr.hf_factor), rl[1])
        wv = tr._episode_start(0, 0, float(np.sign(np.real(P[0, 0, 0]))), feasible)
        objectives.append([np.asarray(x) for x in (*F(wv, 40.0), F.value(wv, 40.0))])
    assert seen == [False, CC is not None]
    for a, b in zip(*objectives):
        np.testing.assert_array_equal(a, b)


def _problem_parts(design, tr):
    """What a loop's objective is built from (:meth:`EpisodeTrainer._episode_problem`): the
    training plants, sampled, a 20-point grid, the responses there, the root-locus pair and the
    input scales."""
    from chairpilot.design.control.frequency import channel_responses
    from chairpilot.design.control.pid import root_locus_pid
    from chairpilot.simulation.plant import SampledPlant

    plants = tr.training_plants(design)
    sps = [SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max) for p in plants]
    w_grid = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 20)
    P = channel_responses(design, plants, w_grid)
    rl = [root_locus_pid(f.b, f.a, design.ts).gains()
          for f in (design.discrete_v, design.discrete_w)]
    return plants, sps, w_grid, P, rl, tr.input_scales(design)


def test_the_objective_gradient_is_the_reverse_mode_of_its_value(design):
    """The objective's gradient (each episode's reverse sweep, weighted by its coefficients)
    is the reverse mode of the objective's value as a whole (taken on the virtual machine's
    functions: the compiled value has no reverse of its own), and the objective returned with
    it is its value, with comfort and plant weights that are not one."""
    import casadi as ca

    from chairpilot.design.control.compiled import CompileConfig
    from chairpilot.design.control.training import LOOPS

    tr = NeuralTrainer(seed=0, n_train_corners=2, n_train_samples=0, episode_s=0.4,
                       progress=False)
    vm = NeuralTrainer(seed=0, n_train_corners=2, n_train_samples=0, episode_s=0.4,
                       progress=False, compiled=CompileConfig(enabled=False))
    plants, sps, w_grid, P, rl, scales = _problem_parts(design, tr)
    rng = np.random.default_rng(5)
    for j in (0, 1):
        hf = hf_gain_bound(design, j, factor=tr.hf_factor)
        F, feasible = tr._episode_problem(design, j, plants, sps, P, w_grid, scales[LOOPS[j]],
                                          hf, rl[1 - j])
        F_vm, _ = vm._episode_problem(design, j, plants, sps, P, w_grid, scales[LOOPS[j]],
                                      hf, rl[1 - j])
        w, cw, pw = (ca.MX.sym("w", F._fg.size1_in(0)), ca.MX.sym("cw"),
                     ca.MX.sym("pw", len(sps)))
        value = F_vm._f(w, cw, pw)
        reverse = ca.Function("reverse", [w, cw, pw], [ca.gradient(value, w)])
        w0 = tr._episode_start(j, 0, float(np.sign(np.real(P[0, j, 0]))), feasible)
        for wv, c, p in ((w0, 40.0, np.ones(len(sps))),
                         (w0 * (1 + 0.2 * rng.normal(size=w0.shape)), 640.0,
                          np.array([1.0, 4.0, 16.0]))):
            J, g = F(wv, c, p)
            assert float(J) == float(F.value(wv, c, p))
            np.testing.assert_allclose(np.asarray(g).ravel(),
                                       np.asarray(reverse(wv, c, p)).ravel(), rtol=1e-12,
                                       atol=1e-12 * float(np.max(np.abs(np.asarray(g)))))


def _tiny(**kw) -> NeuralTrainer:
    """The episode method on the nominal chair alone, 0.5 s episodes, a few iterations."""
    base = dict(seed=3, n_train_corners=0, n_train_samples=0, episode_s=0.5, max_iter=8,
                plateau_iter=2, plateau_tol=0.5,
                operating_rounds=0, comfort=False, progress=False)
    base.update(kw)
    return NeuralTrainer(**base)


def test_a_start_much_worse_than_the_pid_is_refused_and_the_next_seeded_start_trained(design):
    """Restarts inside: with an IAE bound no network meets, every seeded start is refused, the
    provenance lists each start's seed and why it was refused, and the status names the bound
    with its value in one short clause per loop."""
    # (no rounds with the plants reweighted: each start is the one the accepted run below trains)
    tr = _tiny(iae_ratio_max=0.01, n_restarts=1, min_attempts=1, iae_rounds=0).fit(design)
    assert not tr.converged_
    tried = tr.provenance()["attempts"]
    assert [(a["loop"], a["attempt"]) for a in tried] == [("v", 0), ("v", 1), ("w", 0),
                                                          ("w", 1)]
    assert len({tuple(a["start_seed"]) for a in tried}) == 4
    for a in tried:
        assert not a["accepted"] and a["iae_ratio_max"] > 0.01
        assert a["refused"].startswith(f"IAE {a['iae_ratio_max']:.2f} x the reference PID's")
        assert "(bound 0.01)" in a["refused"]
    assert "guard failed on all 2 seeded starts" in tr.status_ and "(bound 0.01)" in tr.status_
    assert len(tr.status_) < 400 and "\n" not in tr.status_
    # the same starts with a bound they meet: accepted, no restart needed
    ok = _tiny(iae_ratio_max=1e6, good_ratio=(1e6, 1e6), n_restarts=1, min_attempts=2).fit(
        design)
    tried_ok = ok.provenance()["attempts"]
    assert [a["loop"] for a in tried_ok] == ["v", "w"] and all(a["accepted"] for a in tried_ok)
    assert tried_ok[0]["iae_ratio_max"] == pytest.approx(tried[0]["iae_ratio_max"])


def test_a_round_ended_at_the_iteration_limit_goes_on_from_where_it_stopped(design):
    """``max_iter_rounds``: a round the optimiser ended at ``max_iter`` (still descending) is
    continued from where it stopped with the same weights, not refused as not converged at
    once; with no such round allowed the start is refused for it."""
    kw = dict(iae_ratio_max=1e6, n_restarts=0, min_attempts=1, max_iter=3, plateau_iter=50)
    on = _tiny(**kw).fit(design)
    hist = [h for h in on.history_ if h["loop"] == "v"]
    assert [h["round"] for h in hist] == [0, 1] and hist[0]["status"] == "max_iter"
    assert hist[0]["refused"] == "the optimiser stopped at max_iter (3 iterations)"
    assert hist[1]["comfort_weight"] == hist[0]["comfort_weight"]
    assert hist[1]["plant_weights"] == hist[0]["plant_weights"]
    assert hist[1]["objective_trace"][0] == hist[0]["objective_trace"][-1]
    assert hist[1]["objective"] <= hist[0]["objective"]
    off = _tiny(**kw, max_iter_rounds=0).fit(design)
    first = [h for h in off.history_ if h["loop"] == "v"]
    assert len(first) == 1 and first[0]["objective"] == hist[0]["objective"]
    assert not off.attempts_[0]["accepted"] and "max_iter" in off.attempts_[0]["refused"]
    with pytest.raises(TrainingError, match="max_iter_rounds"):
        NeuralTrainer(max_iter_rounds=-1)


def test_the_first_clearly_good_start_ends_the_search_else_min_attempts_are_tried(design):
    """``good_ratio``: a start within it is kept at once; otherwise ``min_attempts`` starts are
    trained and the best accepted kept."""
    every = _tiny(iae_ratio_max=1e6, good_ratio=(1e-9, 1e-9), n_restarts=2,
                  min_attempts=2).fit(design)
    assert [a["attempt"] for a in every.attempts_] == [0, 1, 0, 1]
    assert not any(a["good"] for a in every.attempts_)


def test_the_reference_pid_is_the_one_given(design):
    """``use_reference``: the loops are compared with the given PID pair (recorded)."""
    from chairpilot.design.control.pid import root_locus_pid

    rl = {k: root_locus_pid(f.b, f.a, design.ts).gains()
          for k, f in (("v", design.discrete_v), ("w", design.discrete_w))}
    a = _tiny(iae_ratio_max=1e6, n_restarts=0, reference_weights=False).fit(design)
    assert a.provenance()["reference_pid"]["name"] == "root_locus"
    sluggish = {"method": "sluggish", **{k: {"kp": 0.05 * g["kp"], "ki": 0.05 * g["ki"],
                                            "kd": 0.0} for k, g in rl.items()}}
    b = _tiny(iae_ratio_max=1e6, n_restarts=0, reference_weights=False)
    b.use_reference(sluggish)
    b.fit(design)
    ref = b.provenance()["reference_pid"]
    assert ref["name"] == "sluggish" and ref["v"]["kp"] == pytest.approx(0.05 * rl["v"]["kp"])
    # the same networks (with the episodes weighted by their amplitude, not by the reference's
    # losses, the reference does not change the training), compared with a
    # sluggish PID: better against it (measured 0.77 x the ratio to the root-locus PI; the
    # feed-forward does most of the work in both)
    for x, y in zip(a.attempts_, b.attempts_):
        assert x["objective"] == y["objective"]
        assert y["iae_ratio_max"] < 0.9 * x["iae_ratio_max"]


def test_train_design_refuses_in_one_line_naming_the_bound_when_no_start_passes(design,
                                                                                monkeypatch):
    """``train_design`` compares the loops with the PID pair it designs (recorded as the
    reference) and, when no seeded start passes, refuses in one line naming the loop, the
    bound and the value. The pair is the stored one ``design_pids`` made for this design
    (tests/data/designs/evaluation.json; tests/design/test_pid.py designs pairs)."""
    import json

    import chairpilot.design.control.pid as pid_module
    from chairpilot.design.control.acceptance import train_design
    from conftest import stored_design_path

    stored = json.loads(stored_design_path("evaluation").read_text())["pid"]
    asked = []

    def stored_pids(d, **kw):
        asked.append((d, kw))
        return stored

    monkeypatch.setattr(pid_module, "design_pids", stored_pids)
    tr = _tiny(iae_ratio_max=0.02, n_restarts=0)
    with pytest.raises(TrainingError) as exc:
        train_design(design, trainer=tr, n_corners=4, n_samples=0)
    assert asked == [(design, {"seed": 0, "n_corners": 4, "n_samples": 0})]
    msg = str(exc.value)
    assert "\n" not in msg and len(msg) < 600, msg
    assert "did not converge" in msg and "v: guard failed on all 1 seeded starts" in msg
    assert "x the reference PID's" in msg and "(bound 0.02)" in msg
    assert tr.reference_["name"] == "robust_cvxpy"


def test_the_episodes_jerk_excess_is_the_chairs_realised_jerk(design):
    """The jerk the training bounds (``jerk_max``: the commanded comfort step's jerk excess) is
    the chair's realised jerk of the evaluation (chair_jerk, the runtime's loop): the excess
    is zero just above the runtime run's peak and positive just below it, in both loops."""
    from chairpilot.design.control.evaluation import chair_jerk
    from chairpilot.design.control.training import (JERK_EPISODES, LOOPS, _plant_values,
                                                    _row_structure, jerk_values, loop_feedforward)
    from chairpilot.simulation.drive_loop import DriveLoop, simulate_drive
    from chairpilot.simulation.plant import SampledPlant

    tr = NeuralTrainer(seed=5)
    scales = tr.input_scales(design)
    rng = np.random.default_rng(1)
    hidden = [rng.normal(0, 1.0, (h, 3)) for h in HIDDEN_SIZES]
    output = [rng.normal(0, 1.0, h) for h in HIDDEN_SIZES]
    sp = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    n = 150
    for j in range(2):
        r = training_references(design, j, n_steps=n)[JERK_EPISODES[0]]
        st_ = _row_structure([sp], j)
        w = np.concatenate([hidden[j].ravel(order="F"), output[j]])
        h2 = [np.zeros_like(h) for h in hidden]
        o2 = [np.zeros_like(o) for o in output]
        h2[j], o2[j] = hidden[j], output[j]
        ff = [0.0, 0.0]
        ff[j] = loop_feedforward(design, j)
        coeffs = tr.training_coeffs(design, h2, o2, scales, feedforward=ff)
        targets = np.zeros((n, 2))
        targets[:, j] = r
        res = simulate_drive(DriveLoop(coeffs, sp), targets, learn=False)
        peak = float(chair_jerk([design.plant], res.command[:, None, :], ts=design.ts,
                                u_max=design.limits.u_max)[0, j])
        assert peak > 0.5, (LOOPS[j], peak)  # the network moves the chair
        for factor, zero in ((1.0 + 1e-6, True), (0.99, False)):
            E = episode_function(design, j, st_, n_hidden=HIDDEN_SIZES[j],
                                 scale=scales[LOOPS[j]], n_steps=n, overshoot_weight=1.0,
                                 feedforward=ff[j], jerk_max=factor * peak)
            excess = float(E(w, *_plant_values(sp, j, st_), r,
                             *jerk_values(design.plant, j, st_))[1])
            assert (excess == 0.0) == zero, (LOOPS[j], factor, excess)


def test_the_line_search_takes_gradients_only_where_it_steps():
    """The feasible-path L-BFGS evaluates its trial points by the objective alone (the reverse
    sweep is most of an evaluation's cost) and the gradient only at the steps it takes: the
    same iterates as with the gradient everywhere, one gradient per iteration."""
    from chairpilot.design.control.training import EpisodeConfig, EpisodeTrainer

    A = np.diag([1.0, 30.0, 300.0])
    calls = {"fg": 0, "value": 0}

    def fg(w):
        calls["fg"] += 1
        return np.array([0.5 * w @ A @ w + np.sum(w ** 4)]), A @ w + 4 * w ** 3

    def value(w):
        calls["value"] += 1
        return np.array([0.5 * w @ A @ w + np.sum(w ** 4)])

    def feasible(w):
        return bool(w[0] > -3.0)

    tr = EpisodeTrainer(EpisodeConfig(progress=False, max_iter=40, plateau_tol=1e-9))
    w0 = np.array([2.0, -1.0, 0.5])
    w_all, info_all = tr._solve_loop((fg, feasible), w0)
    n_all = calls["fg"]
    calls.update(fg=0, value=0)
    w_val, info_val = tr._solve_loop((fg, feasible, value), w0)
    np.testing.assert_array_equal(w_val, w_all)
    assert info_val["objective_trace"] == info_all["objective_trace"]
    assert info_val["iterations"] == info_all["iterations"] > 5
    assert calls["fg"] == 1 + len(info_val["objective_trace"]) - 1 < n_all
    assert calls["value"] >= len(info_val["objective_trace"]) - 1


def test_the_comfort_weight_acts_on_the_jerk_of_both_loops(design):
    """The guard checks the chair's jerk in both loops, so the objective has a jerk term in
    both: with a training jerk bound every start exceeds (comfort_margin 0.05), the objective
    grows with the comfort weight, in the omega loop (which has no overshoot term) as in the
    v loop; with comfort off it does not."""
    from chairpilot.design.control.frequency import channel_responses
    from chairpilot.design.control.pid import root_locus_pid
    from chairpilot.design.control.training import LOOPS, hf_gain_bound
    from chairpilot.simulation.plant import SampledPlant

    rl = [root_locus_pid(f.b, f.a, design.ts).gains()
          for f in (design.discrete_v, design.discrete_w)]
    for comfort in (True, False):
        tr = NeuralTrainer(seed=0, n_train_corners=1, n_train_samples=0, episode_s=1.0,
                           comfort_margin=0.05, comfort=comfort, progress=False)
        plants = tr.training_plants(design)
        sps = [SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max)
               for p in plants]
        w_grid = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 20)
        P = channel_responses(design, plants, w_grid)
        scales = tr.input_scales(design)
        for j in (0, 1):
            F, feasible = tr._episode_problem(design, j, plants, sps, P, w_grid,
                                              scales[LOOPS[j]],
                                              hf_gain_bound(design, j, factor=tr.hf_factor),
                                              rl[1 - j])
            wv = tr._episode_start(j, 0, float(np.sign(np.real(P[0, j, 0]))), feasible)
            f0, f1 = (float(np.asarray(F.value(wv, cw)).ravel()[0]) for cw in (0.0, 40.0))
            assert np.isfinite(f0)
            assert (f1 > f0 * (1 + 1e-6)) == comfort, (LOOPS[j], comfort, f0, f1)
