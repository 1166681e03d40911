"""simulation/plant.py: exact ZOH sampling of the chair, saturation, batching."""

from __future__ import annotations

import numpy as np
import pytest

from chairpilot.simulation.plant import SampledPlant, plant_init, plant_output, plant_step
from chairpilot.simulation.family import PlantFamily
from chairpilot.runtime.lti import mimo_tf_to_ss


@pytest.fixture(scope="module")
def sampled(paper_model):
    m = paper_model
    return SampledPlant.from_plant(m.plant, m.ts, u_max=m.limits.u_max)


def _simulate(p, u_seq, x0=None):
    x = plant_init(p) if x0 is None else x0
    ys = []
    for u in u_seq:
        y, x = plant_step(p, x, u)
        ys.append(y)
    return np.array(ys)


def test_step_response_matches_python_control(paper_model, sampled):
    control = pytest.importorskip("control")
    m = paper_model
    n = 100
    t = np.arange(n) * m.ts
    for j in range(2):
        u = np.zeros((n, 2))
        u[:, j] = 1.0
        y = _simulate(sampled, u)
        for i in range(2):
            g = m.plant.entries[i][j]
            _, yc = control.step_response(control.tf(list(g.num), list(g.den)), T=t)
            np.testing.assert_allclose(y[:, i], yc, atol=1e-10)


def test_exact_between_samples_vs_fine_rk4(paper_model, sampled):
    """Random piecewise-constant inputs: ZOH sampling equals a fine RK4 integration."""
    m = paper_model
    ss = mimo_tf_to_ss(m.plant.entries)
    rng = np.random.default_rng(3)
    u_seq = rng.uniform(-1.0, 1.0, size=(60, 2))
    y = _simulate(sampled, u_seq)
    x = np.zeros(ss.A.shape[0])
    sub = 200
    h = m.ts / sub
    ref = []
    for u in u_seq:
        ref.append(ss.C @ x)
        f = lambda z: ss.A @ z + ss.B @ u  # noqa: E731
        for _ in range(sub):
            k1 = f(x)
            k2 = f(x + h / 2 * k1)
            k3 = f(x + h / 2 * k2)
            k4 = f(x + h * k3)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(y, np.array(ref), atol=1e-9)


def test_output_is_measured_before_the_input_acts(sampled):
    x = plant_init(sampled)
    y0, x1 = plant_step(sampled, x, np.array([1.0, 1.0]))
    assert np.all(y0 == 0.0)
    assert np.any(plant_output(sampled, x1) != 0.0)


def test_input_saturates_at_u_max(paper_model, sampled):
    umax = np.array(paper_model.limits.u_max)
    x = plant_init(sampled)
    _, xa = plant_step(sampled, x, np.array([100.0, -100.0]))
    _, xb = plant_step(sampled, x, umax * np.array([1.0, -1.0]))
    np.testing.assert_array_equal(xa, xb)


def test_non_finite_input_is_refused(sampled):
    with pytest.raises(ValueError, match="NaN"):
        plant_step(sampled, plant_init(sampled), np.array([np.nan, 0.0]))


def test_batch_equals_loop_of_singles(paper_model):
    m = paper_model
    fam = PlantFamily(m.plant, m.uncertainty)
    plants = [m.plant] + list(fam.samples(4, seed=1))
    stack = SampledPlant.stack(plants, m.ts, u_max=m.limits.u_max)
    assert stack.n_plants == 5 and stack.A.shape == (5, 8, 8)
    rng = np.random.default_rng(0)
    u_seq = rng.uniform(-2.0, 2.0, size=(40, 5, 2))
    yb = _simulate(stack, u_seq)
    for i, pl in enumerate(plants):
        single = SampledPlant.from_plant(pl, m.ts, u_max=m.limits.u_max)
        np.testing.assert_allclose(yb[:, i], _simulate(single, u_seq[:, i]), rtol=0, atol=1e-13)


def test_extra_batch_axis_on_a_stack(paper_model):
    m = paper_model
    stack = SampledPlant.stack([m.plant, m.plant], m.ts, u_max=m.limits.u_max)
    x = plant_init(stack, (3,))
    assert x.shape == (3, 2, 8)
    y, x = plant_step(stack, x, np.ones((3, 2, 2)))
    assert y.shape == (3, 2, 2) and x.shape == (3, 2, 8)


def test_bad_arguments(paper_model):
    m = paper_model
    with pytest.raises(ValueError, match="ts"):
        SampledPlant.from_plant(m.plant, 0.0, u_max=(1.0, 1.0))
    with pytest.raises(ValueError, match="u_max"):
        SampledPlant.from_plant(m.plant, 0.02, u_max=(1.0, -1.0))
    with pytest.raises(ValueError, match="at least one"):
        SampledPlant.stack([], 0.02, u_max=(1.0, 1.0))
