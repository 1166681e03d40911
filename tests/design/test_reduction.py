"""Automatic reduction: order, DC gain kept, error reported and bounded."""

import numpy as np
import pytest

from chairpilot.design.derivation.decoupling import decouple
from chairpilot.design.errors import DesignError
from chairpilot.design.derivation.rational import tf
from chairpilot.design.derivation.reduction import balanced_truncation, reduce, reduction_error


def test_paper_p22_reduces_to_second_order_with_exact_dc(paper_model):
    dec = decouple(paper_model.plant)
    r = reduce(dec.p22)
    assert r.order == 2 and len(r.cancelled) == 3
    np.testing.assert_allclose(sorted(r.reduced.poles().real), [-5.0, -2.0], rtol=1e-6)
    assert r.reduced.dcgain() == pytest.approx(dec.p22.dcgain(), rel=1e-12)
    # the consistent reduced gain is ~17.9 (not the printed 123.32)
    assert r.reduced.num[-1] == pytest.approx(17.91, abs=0.01)
    assert r.error.hinf_rel < 0.01 and r.error.dc_rel < 1e-12


def test_paper_c_reduces_to_first_order(paper_model):
    r = reduce(decouple(paper_model.plant).c)
    assert r.order == 1
    assert r.reduced.zeros()[0].real == pytest.approx(-2.0, abs=1e-9)
    assert r.reduced.poles()[0].real == pytest.approx(-2.89, abs=5e-3)
    assert r.error.hinf_rel < 0.01


def test_tolerance_controls_cancellation(paper_model):
    p22 = decouple(paper_model.plant).p22
    assert reduce(p22, rtol=1e-4).order == 5
    assert reduce(p22, rtol=0.008).order == 4  # only the 0.64 % pair
    # the error bound stops cancellation even when pairs are close enough
    assert reduce(p22, max_error=1e-4).order > 2


def test_reduction_error_measures_difference():
    g = tf([1.0], [1.0, 1.0])
    e = reduction_error(g, tf([1.1], [1.0, 1.0]))
    assert e.dc_rel == pytest.approx(0.1) and e.hinf_rel == pytest.approx(0.1, rel=1e-6)


def test_balanced_truncation_keeps_dc_and_is_accurate_for_weak_mode():
    g = tf(np.convolve([1.0, 3.03], [1.0]), np.convolve([1.0, 3.0], [1.0, 1.0]))
    bt = balanced_truncation(g, 1)
    assert len(bt.den) == 2 and bt.dcgain() == pytest.approx(g.dcgain(), rel=1e-10)
    assert reduction_error(g, bt).hinf_rel < 0.02


def test_unstable_model_is_refused():
    with pytest.raises(DesignError, match="unstable"):
        reduce(tf([1.0], [1.0, -1.0]), name="p22", source="m.toml")
