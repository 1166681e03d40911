"""chairpilot.runtime.lti: realisations, exact sampling and the numpy matrix exponential."""

import numpy as np
import pytest

from chairpilot.runtime.lti import TransferFunction, c2d_zoh, expm, mimo_tf_to_ss, tf_to_ss


def test_from_coeffs_normalises_and_trims():
    g = TransferFunction.from_coeffs([0.0, 2.0], [2.0, 4.0])
    assert g.num == (1.0,) and g.den == (1.0, 2.0)
    assert g.dcgain() == pytest.approx(0.5)


@pytest.mark.parametrize("bad", [[np.nan], [np.inf]])
def test_from_coeffs_rejects_non_finite(bad):
    with pytest.raises(ValueError):
        TransferFunction.from_coeffs(bad, [1.0, 1.0])


def test_improper_is_detected_and_refused_by_realisation():
    g = TransferFunction.from_coeffs([1.0, 0.0, 0.0], [1.0, 1.0])
    assert not g.is_proper
    with pytest.raises(ValueError):
        tf_to_ss(g)


def test_realisation_matches_frequency_response():
    g = TransferFunction.from_coeffs([0.5, 3.0, 1.0], [1.0, 4.0, 6.0, 4.0])
    ss = tf_to_ss(g)
    for w in (0.0, 0.3, 2.0, 17.0):
        s = 1j * w
        h = (ss.C @ np.linalg.solve(s * np.eye(ss.n_states) - ss.A, ss.B) + ss.D)[0, 0]
        assert h == pytest.approx(g(s), rel=1e-10)


def test_expm_matches_eigen_decomposition():
    rng = np.random.default_rng(1)
    M = rng.normal(size=(5, 5)) * 3.0
    M = M + M.T  # symmetric: exp via eigh is exact to rounding
    w, V = np.linalg.eigh(M)
    ref = V @ np.diag(np.exp(w)) @ V.T
    assert np.allclose(expm(M), ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_zoh_sampling_first_order_is_exact():
    tau, k, ts = 0.8, 1.4, 0.02
    g = TransferFunction.from_coeffs([k], [tau, 1.0])
    d = c2d_zoh(tf_to_ss(g), ts)
    a = np.exp(-ts / tau)
    # one-step response of y(k+1) = a y + k (1 - a) u
    x = np.zeros((1, 1))
    x = d.A @ x + d.B * 1.0
    assert (d.C @ x)[0, 0] == pytest.approx(k * (1 - a), rel=1e-12)
    assert d.A[0, 0] == pytest.approx(a, rel=1e-12)


def test_mimo_realisation_entrywise():
    e = [[TransferFunction.from_coeffs([1.0], [1.0, 1.0]), TransferFunction.from_coeffs([2.0], [1.0, 3.0])],
         [TransferFunction.from_coeffs([0.0], [1.0]), TransferFunction.from_coeffs([1.0, 1.0], [1.0, 2.0, 2.0])]]
    ss = mimo_tf_to_ss(e)
    s = 0.7j
    H = ss.C @ np.linalg.solve(s * np.eye(ss.n_states) - ss.A, ss.B) + ss.D
    for i in range(2):
        for j in range(2):
            assert H[i, j] == pytest.approx(e[i][j](s), abs=1e-12)
