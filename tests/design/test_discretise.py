"""Sampling: analytic ZOH, the paper's v coefficients, the compensator, the method choice."""

import numpy as np
import pytest

from chairpilot.design.derivation import discretise as dz
from chairpilot.design.derivation.decoupling import compensator_entries, decouple, frequency_grid
from chairpilot.design.errors import DesignError
from chairpilot.design.derivation.rational import tf
from chairpilot.design.derivation.reduction import reduce


def test_zoh_first_order_is_analytic():
    a, ts = 2.0, 0.05
    d = dz.discretise(tf([3.0], [1.0, a]), ts)
    p = np.exp(-a * ts)
    assert d.a == pytest.approx((1.0, -p))
    assert d.b == pytest.approx((0.0, 3.0 / a * (1 - p)))
    assert dz.jacobian(d) == d.b[1]


def test_paper_v_channel_matches_printed_coefficients(paper_model):
    d = dz.discretise(paper_model.plant.g11, paper_model.ts)
    assert d.b[0] == 0.0
    # printed 0.0015, 0.0014, 1.89, -0.89: within half a unit of the last printed digit
    assert d.b[1] == pytest.approx(0.0015, abs=5e-5)
    assert d.b[2] == pytest.approx(0.0014, abs=5e-5)
    assert -d.a[1] == pytest.approx(1.89, abs=5e-3)
    assert -d.a[2] == pytest.approx(-0.89, abs=5e-3)
    assert d.dcgain() == pytest.approx(1.4, rel=1e-9)


def test_unknown_method_is_refused():
    with pytest.raises(DesignError, match="unknown discretisation method 'euler'"):
        dz.discretise(tf([1.0], [1.0, 1.0]), 0.1, method="euler")


@pytest.fixture(scope="module")
def paper_parts(paper_model):
    dec = decouple(paper_model.plant)
    return paper_model, dec.d12, reduce(dec.c).reduced, reduce(dec.p22).reduced


def test_compensator_realisation_equals_dv(paper_parts):
    m, d12, c, _ = paper_parts
    k = dz.compensator_ss(d12, c)
    assert k.A.shape == (3, 3)  # deg c + deg d12: minimal
    w = frequency_grid(n=40)
    K = dz.ss_response(k, w)
    ref = compensator_entries(d12, c)
    for i in range(2):
        for j in range(2):
            np.testing.assert_allclose(K[:, i, j], ref[i][j](1j * w), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("method", dz.METHODS)
def test_discrete_compensator_tracks_continuous_at_low_frequency(paper_parts, method):
    m, d12, c, _ = paper_parts
    kd = dz.discretise_compensator(d12, c, m.ts, method=method)
    assert np.max(np.abs(np.linalg.eigvals(kd.A))) < 1.0
    w = np.array([0.01, 0.1, 1.0])
    err = np.abs(dz.ss_response(kd, w) - dz.ss_response(dz.compensator_ss(d12, c), w))
    assert np.max(err) < 5e-3


def test_method_choice_is_measured_and_recorded(paper_parts):
    m, d12, c, p22 = paper_parts
    pis = (dz.reference_pi(m.plant.g11, m.ts), dz.reference_pi(p22, m.ts))
    w = frequency_grid(ts=m.ts, n=150, w_max=0.5 * np.pi / m.ts)
    best, kd, reports = dz.compare_methods(m.plant, d12, c, m.ts, pis, w=w)
    assert [r.method for r in reports] == list(dz.METHODS)
    assert all(r.stable for r in reports)
    assert best.closed_loop_coupling == min(r.closed_loop_coupling for r in reports) or \
        best.closed_loop_coupling <= 1.01 * min(r.closed_loop_coupling for r in reports)
    # ZOH of the compensator couples the sampled loop measurably more than Tustin
    by = {r.method: r for r in reports}
    assert by["zoh"].closed_loop_coupling > 2 * by["tustin"].closed_loop_coupling
    assert best.plant_coupling < 0.05


def test_reference_pi_reaches_its_phase_margin(paper_model):
    m = paper_model
    pi = dz.reference_pi(m.plant.g11, m.ts)
    w = np.logspace(-3, np.log10(0.999 * np.pi / m.ts), 4000)
    gd = dz.discretise(m.plant.g11, m.ts)
    z = np.exp(1j * w * m.ts)
    L = dz.dtf_response(gd, w) * (pi.kp + pi.ki * m.ts * z / (z - 1))
    mg = dz.loop_margins(L, w)
    assert 50.0 < mg["phase_margin_deg"] < 70.0
    assert mg["gain_margin_db"] > 6.0
