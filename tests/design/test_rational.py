"""Exact rational algebra: identities checked by evaluation at points away from the roots."""

import numpy as np
import pytest

from chairpilot.design.derivation import rational as ra

PTS = np.array([0.3 + 0.7j, 1.9 - 0.2j, -0.4 + 2.5j, 5.0 + 0.0j])


def _tf(num, den):
    return ra.tf(num, den)


F = _tf([1.0, 2.0], [1.0, 3.0, 2.5])
G = _tf([0.5], [2.0, 1.0])


@pytest.mark.parametrize("op,ref", [
    (ra.add, lambda a, b: a + b), (ra.sub, lambda a, b: a - b),
    (ra.mul, lambda a, b: a * b), (ra.div, lambda a, b: a / b)])
def test_operations_match_pointwise_arithmetic(op, ref):
    h = op(F, G)
    np.testing.assert_allclose(h(PTS), ref(F(PTS), G(PTS)), rtol=1e-12)


def test_neg_and_inv():
    np.testing.assert_allclose(ra.neg(F)(PTS), -F(PTS), rtol=1e-14)
    np.testing.assert_allclose(ra.inv(F)(PTS), 1 / F(PTS), rtol=1e-14)
    with pytest.raises(ZeroDivisionError):
        ra.inv(_tf([0.0], [1.0]))


def test_shared_denominator_root_enters_once():
    a = _tf([1.0], np.convolve([1, 5.0], [1, 2.0]))
    b = _tf([3.0], np.convolve([1, 5.0], [1, 7.0]))
    h = ra.add(a, b)
    assert len(h.den) - 1 == 3  # lcm (s+5)(s+2)(s+7), not degree 4
    np.testing.assert_allclose(h(PTS), a(PTS) + b(PTS), rtol=1e-12)


def test_cancel_common_removes_exact_factor_only():
    g = _tf(np.convolve([1.0, 4.0], [1.0, 1.0]), np.convolve([1.0, 4.0], [1.0, 3.0, 9.0]))
    h = ra.cancel_common(g)
    assert len(h.den) - 1 == 2 and len(h.num) - 1 == 1
    np.testing.assert_allclose(h(PTS), g(PTS), rtol=1e-10)
    near = _tf([1.0, 4.01], np.convolve([1.0, 4.0], [1.0, 1.0]))
    assert len(ra.cancel_common(near).den) == 3  # 0.25 % apart: not cancelled


def test_cancel_pair_keeps_dc_gain_and_lowers_order():
    g = _tf([2.0, 2.0 * 2.9], np.convolve([1.0, 2.857], [1.0, 5.0]))
    pairs = ra.near_pairs(g, rtol=0.02)
    assert len(pairs) == 1 and pairs[0].distance == pytest.approx(0.043 / 2.9, rel=1e-6)
    h = ra.cancel_pair(g, pairs[0])
    assert len(h.den) - 1 == 1 and len(h.num) == 1
    assert h.dcgain() == pytest.approx(g.dcgain(), rel=1e-12)


def test_near_pairs_respects_tolerance_and_complex_pairs():
    zc = np.poly([-1 + 2j, -1 - 2j]).real
    pc = np.poly([-1.01 + 2j, -1.01 - 2j, -10.0]).real
    g = _tf(zc, pc)
    pairs = ra.near_pairs(g, rtol=0.01)
    assert len(pairs) == 1 and pairs[0].zero.imag > 0
    h = ra.cancel_pair(g, pairs[0])
    assert len(h.den) - 1 == 1 and h.dcgain() == pytest.approx(g.dcgain(), rel=1e-12)
    assert ra.near_pairs(g, rtol=1e-3) == []


def test_bode_gain_with_zero_at_origin():
    assert ra.bode_gain(_tf([3.0, 0.0], [1.0, 2.0])) == pytest.approx(1.5)
    assert ra.bode_gain(F) == pytest.approx(2.0 / 2.5)
