"""chairpilot.design.derivation.control_objects: a design's blocks as python-control objects, and back.

Each block is checked against an independent computation from the artefact (the algebra of
the decoupling, the difference equations, the runtime's compensator matrices, the design's own
margins), not against python-control itself.
"""

from __future__ import annotations

import control
import numpy as np
import pytest

from chairpilot.runtime.errors import ChairpilotError, ModelError
from chairpilot.runtime.model import load_model, parse_model

from chairpilot import api
from chairpilot.design.derivation.control_objects import (BLOCKS, blocks, controller_gains, model_from_control,
                                    model_text, plant_from_control, to_control)

S = 1j * np.geomspace(0.05, 20.0, 40)  # [rad/s]


@pytest.fixture(scope="module")
def design():
    return api.paper_design()


@pytest.fixture(scope="module")
def trained():
    return api.with_reference_pi(api.paper_design())


def _resp(sys, s) -> np.ndarray:
    """(n_out, n_in, len(s)) frequency response at the complex points ``s``."""
    return np.stack([np.asarray(sys(x), dtype=complex).reshape(sys.noutputs, sys.ninputs)
                     for x in s], axis=-1)


def test_every_block_has_its_shape_and_sampling(design):
    got = blocks(design)
    assert set(got) == set(BLOCKS)
    for name, sys in got.items():
        mimo = name in ("G0", "D", "P0", "V", "P_D", "K_s", "K", "G0_z", "P_D_z")
        assert (sys.ninputs, sys.noutputs) == ((2, 2) if mimo else (1, 1)), name
        discrete = name in ("K", "G0_z", "P_v", "P_w", "P_D_z", "C_v", "C_w", "L_v", "L_w")
        assert sys.dt == (design.ts if discrete else 0), name
    assert isinstance(got["K"], control.StateSpace)
    assert isinstance(got["G0"], control.TransferFunction)


def test_g0_is_the_model_entry_by_entry(design):
    G = _resp(to_control(design, "G0"), S)
    for n, name in enumerate(("g11", "g12", "g21", "g22")):
        np.testing.assert_allclose(G[n // 2, n % 2], getattr(design.plant, name)(S), rtol=1e-12)


def test_d_makes_p0_triangular_and_v_makes_it_diagonal(design):
    G, D, V = (_resp(to_control(design, b), S) for b in ("G0", "D", "V"))
    P0 = np.einsum("ijk,jlk->ilk", G, D)
    # the decoupler is reduced (stated tolerance): P0_12 = g11 d12 + g12 is small, not zero
    assert np.max(np.abs(P0[0, 1]) / np.abs(G[0, 1])) < 0.01
    np.testing.assert_allclose(_resp(to_control(design, "P0"), S)[1, 1], P0[1, 1], rtol=0.01)
    PD = np.einsum("ijk,jlk->ilk", P0, V)
    assert np.max(np.abs(PD[1, 0]) / np.abs(PD[1, 1])) < 0.01
    # p22 is reduced too: the relative H-infinity error is small (the product uses reduced d12)
    p22 = _resp(to_control(design, "P_D"), S)[1, 1]
    assert np.max(np.abs(p22 - PD[1, 1])) / np.max(np.abs(PD[1, 1])) < 0.01
    K = _resp(to_control(design, "K_s"), S)
    np.testing.assert_allclose(K, np.einsum("ijk,jlk->ilk", D, V), rtol=1e-9, atol=1e-12)


def test_the_discrete_compensator_is_the_one_the_runtime_runs(design):
    K = to_control(design, "K")
    k = design.compensator
    for name in ("A", "B", "C", "D"):
        np.testing.assert_array_equal(getattr(K, name), np.asarray(getattr(k, name)))
    # and at low frequency it is the continuous K = D V
    w = np.geomspace(0.05, 2.0, 10)
    zd = _resp(K, np.exp(1j * w * design.ts))
    np.testing.assert_allclose(zd, _resp(to_control(design, "K_s"), 1j * w), rtol=5e-3,
                               atol=1e-4)


def _difference_equation(f, u: np.ndarray) -> np.ndarray:
    b, a = np.asarray(f.b), np.asarray(f.a)
    y = np.zeros_like(u)
    for k in range(len(u)):
        acc = sum(b[i] * u[k - i] for i in range(len(b)) if k - i >= 0)
        acc -= sum(a[i] * y[k - i] for i in range(1, len(a)) if k - i >= 0)
        y[k] = acc
    return y


@pytest.mark.parametrize("block, loop", [("P_v", "v"), ("P_w", "w")])
def test_the_discrete_loops_are_the_artefacts_difference_equations(design, block, loop):
    u = np.sin(0.3 * np.arange(120)) + (np.arange(120) > 10)
    _, y = control.forced_response(to_control(design, block), U=u)
    f = design.discrete_v if loop == "v" else design.discrete_w
    np.testing.assert_allclose(np.ravel(y), _difference_equation(f, u), rtol=1e-9, atol=1e-12)


def test_the_loop_margins_are_the_designs_own(design):
    """The design stage measured the reference PI loops' margins on a frequency grid; python-
    control's margin of L_v, L_w (exact crossings) must agree with them."""
    ref = design.verification.extras["margins"]
    for loop in ("v", "w"):
        gm, pm, _, _ = control.margin(to_control(design, f"L_{loop}",
                                                 controller="reference_pi"))
        assert 20 * np.log10(gm) == pytest.approx(ref[loop]["gain_margin_db"], abs=0.1)
        assert pm == pytest.approx(ref[loop]["phase_margin_deg"], abs=0.5)


def test_the_closed_loop_poles_are_those_of_the_pid_design(trained):
    from chairpilot.design.control.pid import closed_loop_poles

    for loop, f in (("v", trained.discrete_v), ("w", trained.discrete_w)):
        g = getattr(trained.pid, loop)
        T = control.feedback(to_control(trained, f"L_{loop}"), 1)
        want = np.sort_complex(closed_loop_poles(f.b, f.a, g.kp, g.ki, g.kd, trained.ts))
        got = np.sort_complex(np.asarray(T.poles()))
        got = got[np.abs(got) > 1e-9]
        want = want[np.abs(want) > 1e-9]
        np.testing.assert_allclose(got, want, atol=1e-7)
        assert np.all(np.abs(got) < 1.0)


def test_the_nn_controller_is_its_linearisation(design):
    from conftest import with_stand_in_controllers

    from chairpilot.design.control.evaluation import nn_equivalent_gains

    doc = with_stand_in_controllers(design.to_dict())
    doc.pop("sha256")  # changed: sealed again by check
    d = api.check(doc)
    gv, gw = controller_gains(d, "nn")
    assert gv == nn_equivalent_gains(d.nn.v.hidden, d.nn.v.output, d.nn.v.input_scale, d.ts)
    assert gw == nn_equivalent_gains(d.nn.w.hidden, d.nn.w.output, d.nn.w.input_scale, d.ts)
    C = to_control(d, "C_v", controller="nn")
    # du = kp (e - e1) + ki ts e + kd/ts (e - 2 e1 + e2): a unit step gives kp + ki ts + kd/ts
    _, y = control.step_response(C, T=np.arange(3) * d.ts)
    assert np.ravel(y)[0] == pytest.approx(gv["kp"] + gv["ki"] * d.ts + gv["kd"] / d.ts)


def test_the_default_controller_is_the_pid_pair_once_trained(design, trained):
    assert controller_gains(design) == controller_gains(design, "reference_pi")
    assert controller_gains(trained)[0]["kp"] == trained.pid.v.kp


@pytest.mark.parametrize("block, controller, words", [
    ("G9", None, "unknown block 'G9'"),
    ("L_v", "pid", "has no 'pid' section"),
    ("L_v", "nn", "has no 'nn' section"),
    ("L_v", "lqr", "unknown controller 'lqr'"),
])
def test_bad_requests_are_one_line_errors(design, block, controller, words):
    with pytest.raises(ChairpilotError, match=words) as exc:
        to_control(design, block, controller=controller)
    assert "\n" not in str(exc.value)


# --------------------------------------------------------------------------- model from control

def test_a_model_from_control_is_the_model_file(design):
    paper = load_model()
    m = model_from_control(to_control(design, "G0"))
    assert m.plant == paper.plant
    assert (m.geometry, m.tracker, m.limits, m.ts) == (paper.geometry, paper.tracker,
                                                        paper.limits, paper.ts)
    assert m.defaults_used == ()  # every section written, none defaulted


def test_a_state_space_model_is_accepted():
    from chairpilot.runtime.lti import mimo_tf_to_ss

    paper = load_model()
    r = mimo_tf_to_ss(paper.plant.entries)  # one shared realisation of the 2x2 chair
    m = model_from_control(control.ss(r.A, r.B, r.C, r.D))
    for name in ("g11", "g12", "g21", "g22"):
        g = getattr(m.plant, name)
        assert len(g.den) == 3 and len(g.num) == 1, name  # the other entries' poles cancelled
        np.testing.assert_allclose(g(S), getattr(paper.plant, name)(S), rtol=1e-5)


def test_base_sections_bounds_and_ranges_are_taken(design):
    other = load_model("tests/data/design/other.toml")
    G0 = to_control(design, "G0")
    m = model_from_control(G0, base=other, uncertainty=(0.1, 0.15), lower=0.9 * G0,
                           upper=1.1 * G0, source="mine")
    assert m.source == "mine" and m.geometry == other.geometry
    assert (m.uncertainty.gain, m.uncertainty.time_constant) == (0.1, 0.15)
    assert m.uncertainty.lower.g11.dcgain() == pytest.approx(0.9 * 1.4)
    assert m.uncertainty.upper.g22.dcgain() == pytest.approx(1.1 * 1.8)


@pytest.mark.parametrize("make, words", [
    (lambda G: control.tf(G.num, G.den, 0.02), "must be continuous"),
    (lambda G: G[0, :], "2x2"),
    (lambda G: "g11", "expected a control.TransferFunction"),
    # a time constant of 2 ms: the paper's 20 ms sampling is refused by the model loader
    (lambda G: control.tf([[[1.0], [0.1]], [[0.1], [1.0]]],
                          [[[0.002, 1.0], [0.5, 1.0]], [[0.5, 1.0], [0.5, 1.0]]]),
     "ts"),
])
def test_bad_systems_are_refused_in_one_line(design, make, words):
    with pytest.raises(ModelError, match=words) as exc:
        model_from_control(make(to_control(design, "G0")), source="mine")
    assert "\n" not in str(exc.value) and "mine" in str(exc.value)


def test_lower_without_upper_is_refused(design):
    G0 = to_control(design, "G0")
    with pytest.raises(ModelError, match="both explicit bounds"):
        model_from_control(G0, lower=G0)


def test_plant_from_control_keeps_every_entry():
    G = control.tf([[[1.0], [0.1]], [[0.2], [2.0]]],
                   [[[1.0, 1.0], [1.0, 2.0]], [[1.0, 3.0], [1.0, 4.0]]])
    P = plant_from_control(G)
    assert [P.g11.dcgain(), P.g12.dcgain(), P.g21.dcgain(), P.g22.dcgain()] == \
        pytest.approx([1.0, 0.05, 0.2 / 3, 0.5])


@pytest.mark.parametrize("path", [None, "tests/data/design/other.toml"])
def test_model_text_round_trips_every_section(path):
    m = load_model(path)
    back = parse_model(model_text(m), source=m.source)
    for name in ("plant", "uncertainty", "ts", "geometry", "tracker", "limits"):
        assert getattr(back, name) == getattr(m, name), name
