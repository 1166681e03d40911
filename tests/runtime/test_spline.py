"""The uniform B-spline basis: the truncated-power form over its non-zero terms only."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chairpilot.runtime.spline import DEGREE, bspline_basis, fit_path


def _every_term(x, degree, derivative):
    """The truncated-power form summed over every term (zero ones included): the definition."""
    x = np.asarray(x, dtype=float)
    k = np.floor(x).astype(int)
    t = x[:, None] - np.arange(degree + 1)[None, :] + degree
    t = t - k[:, None] + 0.0
    d, r = degree, derivative
    out = np.zeros_like(t)
    coef = math.factorial(d) / math.factorial(d - r) / math.factorial(d)
    for i in range(d + 2):
        z = np.maximum(t - i, 0.0)
        term = z ** (d - r) if d - r > 0 else (t - i >= 0).astype(float)
        out += (-1) ** i * math.comb(d + 1, i) * coef * term
    return k, out


def _seeded_x(seed):
    """Knot coordinates: uniform, whole numbers, just below and above them, large ones."""
    rng = np.random.default_rng(seed)
    whole = rng.integers(0, 5000, 300).astype(float)
    return np.concatenate([rng.uniform(0, 50, 2000), whole, np.nextafter(whole + 1, 0),
                           np.nextafter(whole, 1e9), rng.uniform(1e3, 4e6, 500), [0.0]])


@pytest.mark.parametrize("degree", [1, 3, DEGREE])
@pytest.mark.parametrize("seed", range(2))
def test_the_basis_has_the_bits_of_the_sum_over_every_term(seed, degree):
    x = _seeded_x(seed)
    for r in range(degree + 2):
        k, got = bspline_basis(x, degree=degree, derivative=r)
        if r > degree:
            assert not got.any()
            continue
        k0, want = _every_term(x, degree, r)
        assert np.array_equal(k, k0)
        assert np.array_equal(got.view(np.int64), want.view(np.int64)), r


def test_the_basis_is_a_partition_of_unity_and_its_derivatives_sum_to_zero():
    x = _seeded_x(3)[:2000]
    assert np.allclose(bspline_basis(x)[1].sum(axis=1), 1.0, rtol=0, atol=1e-12)
    for r in (1, 2, 3):
        assert np.allclose(bspline_basis(x, derivative=r)[1].sum(axis=1), 0.0, atol=1e-9)


def test_the_quintic_at_a_knot_is_the_cardinal_spline_values():
    _, v = bspline_basis(np.array([7.0]))
    assert v[0] == pytest.approx(np.array([1, 26, 66, 26, 1, 0]) / 120.0, abs=1e-12)


def test_a_fitted_path_passes_within_its_tolerance():
    pts = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0], [0.0, 4.0]])
    u, xy, _, _, err = fit_path(pts, tolerance=0.05)
    assert err.max() <= 0.05 and u[0] == 0.0 and u[-1] == pytest.approx(12.0)
    assert np.allclose(xy[[0, -1]], pts[[0, -1]], atol=0.05)  # from the first to the last
