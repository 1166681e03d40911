"""design/training.py: seeded, converging online training of NNC_v / NNC_w on the real design."""

from __future__ import annotations

import numpy as np
import pytest

from design.errors import TrainingError
from design.training import HIDDEN_SIZES, NeuralTrainer, as_design, excitation
from runtime.artefact import seal, validate


@pytest.fixture(scope="module")
def design(paper_model):
    from design.export import build_design

    return as_design(build_design(paper_model, n_corners=16, n_samples=8))


def _short(**kw) -> NeuralTrainer:
    base = dict(seed=3, epoch_s=8.0, max_epochs=8, decay=0.5, tol=0.05, progress=False)
    base.update(kw)
    return NeuralTrainer(**base)


def test_seeded_training_is_reproducible(design):
    a = _short(max_epochs=2).fit(design)
    b = _short(max_epochs=2).fit(design)
    c = _short(max_epochs=2, seed=4).fit(design)
    for k in ("v", "w"):
        for i in range(2):
            np.testing.assert_array_equal(a.weights_[k][i], b.weights_[k][i])
        assert not np.array_equal(a.weights_[k][0], c.weights_[k][0])


def test_short_training_converges_and_learns(design):
    tr = _short().fit(design)
    assert tr.converged_
    assert tr.history_[-1]["weight_change"] < tr.tol
    # the weights moved far from the small random start, and the epochs got better
    h0, o0 = NeuralTrainer(seed=3, init_std=0.1).initial_weights()
    assert np.linalg.norm(tr.weights_["v"][1] - o0[0]) > 0.1
    first, last = tr.history_[0], tr.history_[-1]
    assert last["iae_v"] + last["iae_w"] < first["iae_v"] + first["iae_w"]


def test_not_converged_is_reported(design):
    tr = _short(max_epochs=1, tol=1e-12).fit(design)
    assert not tr.converged_ and tr.epochs_ == 1
    assert tr.provenance()["converged"] is False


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

    from hw_io.plant import SampledPlant, plant_init, plant_output, plant_step
    from runtime.drive import drive_init, drive_step

    tr = NeuralTrainer(seed=1, gradient="paper", learning_rate=0.5, progress=False)
    from design.training import gradient_function

    scales = tr.input_scales(design)
    plant = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    h, o = tr.initial_weights()
    lim = design.limits
    tg = excitation(300, ts=design.ts, v_max=lim.v_max, w_max=lim.w_max, a_max=lim.a_max,
                    alpha_max=lim.alpha_max, seed=2)
    funcs = [gradient_function(n) for n in HIDDEN_SIZES]
    h_tr, o_tr, _, _ = tr.run_epoch(design, plant, h, o, scales, tg, funcs)
    coeffs = replace(tr.training_coeffs(design, h, o, scales), adapt=True, learning_rate=0.5)
    st, x = drive_init(coeffs), plant_init(plant)
    for t in tg:
        y = plant_output(plant, x)
        u, st = drive_step(coeffs, st, t, y)
        _, x = plant_step(plant, x, u)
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
    for kw in (dict(learning_rate=0.0), dict(input_gain=(1, -1, 1)), dict(gradient="adam")):
        with pytest.raises(TrainingError):
            NeuralTrainer(**kw).fit(design)
    with pytest.raises(TrainingError, match="before fit"):
        NeuralTrainer().to_artefact()


def test_as_design_accepts_a_document(design):
    assert as_design(design) is design
    with pytest.raises(TypeError):
        as_design(42)


@pytest.mark.slow
def test_full_default_training_converges(design):
    tr = NeuralTrainer(seed=0, progress=False).fit(design)
    assert tr.converged_
    print(f"default training: {tr.epochs_} epochs in {tr.time_s_:.1f} s")
