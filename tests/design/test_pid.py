"""design/control/pid.py: root-locus and robust (cvxpy) PID baselines on the real decoupled design."""

from __future__ import annotations

import numpy as np
import pytest

from chairpilot.design.errors import TrainingError
from chairpilot.design.control.pid import (MS_MAX, ZETA_MIN, pid_basis, channel_responses, closed_loop_poles,
                        design_pids, pid_tf, robust_pid, root_locus_pid)
from chairpilot.simulation.family import design_family, family_plants


@pytest.fixture(scope="module")
def design(paper_design):
    """The paper's design at 16 corners and 8 samples (stored: tests/conftest.py)."""
    return paper_design


@pytest.fixture(scope="module")
def pids(design):
    return design_pids(design, n_corners=16, n_samples=8)


@pytest.fixture(scope="module")
def free_pids(design):
    """The robust synthesis without the comfort bounds."""
    return design_pids(design, n_corners=16, n_samples=8, comfort=False)


def _zetas(poles, ts):
    poles = poles[np.abs(poles) > 1e-12]  # poles at z = 0 (pure delays) have no damping ratio
    s = np.log(poles.astype(complex)) / ts
    return -s.real / np.abs(s)


def test_pid_tf_is_the_incremental_law():
    ts = 0.02
    num, den = pid_tf(1.0, 2.0, 0.1, ts)
    # C(z) = du/e with du = kp (1 - z^-1) + ki ts + kd/ts (1 - z^-1)^2, over (1 - z^-1)
    z = np.exp(1j * 0.7)
    q = 1 - 1 / z
    expected = (1.0 * q + 2.0 * ts + 0.1 / ts * q * q) / q
    assert np.polyval(num, z) / np.polyval(den, z) == pytest.approx(expected)


def test_root_locus_meets_the_damping_spec_at_the_largest_gain(design):
    ts = design.ts
    for f in (design.discrete_v, design.discrete_w):
        d = root_locus_pid(f.b, f.a, ts)
        poles = closed_loop_poles(f.b, f.a, d.kp, d.ki, d.kd, ts)
        assert np.max(np.abs(poles)) < 1.0
        assert np.min(_zetas(poles, ts)) >= ZETA_MIN - 1e-9
        # 5 % more gain along the same locus leaves the zeta cone
        p2 = closed_loop_poles(f.b, f.a, 1.05 * d.kp, 1.05 * d.ki, 0.0, ts)
        assert np.min(_zetas(p2, ts)) < ZETA_MIN
        # the PI zero cancels the slow plant pole
        assert d.kp / (d.kp + d.ki * ts) == pytest.approx(d.notes["cancelled_pole_z"])


def test_root_locus_refuses_an_unstable_channel():
    with pytest.raises(TrainingError, match="unstable"):
        root_locus_pid([0.0, 0.01], [1.0, -1.2], 0.02)


def test_robust_design_bounds_the_sensitivity_on_every_family_plant(design, pids):
    plants = family_plants(design_family(design), n_corners=16, n_samples=8, seed=0,
                           include_nominal=True)
    w = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 300)
    P = channel_responses(design, plants, w)
    basis = pid_basis(w, design.ts)
    for j, k in enumerate(("v", "w")):
        g = pids["designs"]["robust_cvxpy"][k]
        C = basis @ np.array([g["kp"], g["ki"], g["kd"]])
        ms = np.max(1 / np.abs(1 + P[:, j] * C[None, :]))
        assert ms <= MS_MAX * 1.03  # designed on an 80-point grid, checked on 300 points
        assert min(g["kp"], g["ki"], g["kd"]) >= 0.0


def test_robust_design_raises_the_integral_gain_over_its_start(free_pids):
    pids = free_pids
    for k in ("v", "w"):
        rl = pids["designs"]["root_locus"][k]
        rb = pids["designs"]["robust_cvxpy"][k]
        start_scale = 1.0 if rl["ms_family"] <= MS_MAX else None
        if start_scale is not None:
            assert rb["ki"] >= rl["ki"] * (1 - 1e-6)
        assert rb["ms_achieved"] <= MS_MAX + 1e-6


def test_robust_pid_scales_an_infeasible_start_down(design):
    plants = family_plants(design_family(design), n_corners=4, n_samples=2, seed=0,
                           include_nominal=True)
    w = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 60)
    P = channel_responses(design, plants, w)[:, 0]
    rl = root_locus_pid(design.discrete_v.b, design.discrete_v.a, design.ts)
    from dataclasses import replace

    big = replace(rl, kp=rl.kp * 20, ki=rl.ki * 20)
    d = robust_pid(P, w, design.ts, big, iterations=2)
    assert d.notes["ms_achieved"] <= MS_MAX + 1e-6


def test_design_pids_section_shape(pids):
    assert pids["method"] == "robust_cvxpy"
    for k in ("v", "w"):
        assert set(pids[k]) == {"kp", "ki", "kd"}
        assert pids[k] == {q: pids["designs"]["robust_cvxpy"][k][q] for q in ("kp", "ki", "kd")}
    assert set(pids["designs"]) == {"root_locus", "robust_cvxpy"}


def test_comfort_design_meets_the_comfort_bounds_on_the_runtime_loop(design, pids, free_pids):
    """The chosen pair, simulated by the runtime's drive step with the design's feed-forward,
    meets the comfort bounds of chairpilot.design.control.bounds; the free robust design does not (v overshoot),
    and the comfort one keeps the integral-action floor."""
    from chairpilot.design.control.bounds import INTEGRAL_TIME_MAX_S, OVERSHOOT_MAX_PCT
    from chairpilot.design.control.evaluation import loop_comfort
    from chairpilot.design.control.pid import pid_pair_coeffs

    chosen = pid_pair_coeffs(design, pids["v"], pids["w"])
    free = pid_pair_coeffs(design, free_pids["v"], free_pids["w"])
    for j, k in enumerate(("v", "w")):
        c = loop_comfort(design, chosen, [design.plant], j)
        assert c["passed"], (k, c)
        assert c["jerk_nominal"] <= c["jerk_bound"]
        g = pids[k]
        assert g["ki"] >= g["kp"] / INTEGRAL_TIME_MAX_S * (1 - 1e-9)
    v_free = loop_comfort(design, free, [design.plant], 0)
    assert v_free["overshoot_commanded_pct_nominal"] > OVERSHOOT_MAX_PCT
    rb = pids["designs"]["robust_cvxpy"]["v"]
    assert rb["comfort_constraint"] and rb["comfort"]["overshoot_commanded_pct"] <= 10.0
    # the omega loop too: the free robust design overshoots small turn-rate steps, the chosen
    # one stays within the bound at every amplitude, raw and commanded
    w_free = loop_comfort(design, free, [design.plant], 1)
    assert w_free["overshoot_raw_pct_nominal"] > OVERSHOOT_MAX_PCT
    w = loop_comfort(design, chosen, [design.plant], 1)
    assert w["overshoot_bound"] == OVERSHOOT_MAX_PCT
    assert all(r["overshoot_raw_pct_nominal"] <= OVERSHOOT_MAX_PCT
               and r["overshoot_commanded_pct_nominal"] <= OVERSHOOT_MAX_PCT
               for r in w["by_amplitude"].values())


def test_batched_root_locus_equals_the_polynomial_roots(design):
    """The vectorised locus (companion matrices) gives the poles of closed_loop_poles."""
    from chairpilot.design.control.pid import _locus_poles

    f = design.discrete_v
    kp, ki = np.array([0.3, 1.2, 2.5]), np.array([0.4, 1.5, 3.0])
    got = _locus_poles(f.b, f.a, kp, ki, design.ts)
    for i in range(3):
        ref = closed_loop_poles(f.b, f.a, kp[i], ki[i], 0.0, design.ts)
        assert np.sort_complex(np.round(got[i], 9)) == pytest.approx(
            np.sort_complex(np.round(ref, 9)), abs=1e-8)
