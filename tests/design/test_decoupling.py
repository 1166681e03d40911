"""Triangular decoupling and precompensation: structure measured, refusals named."""

from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.derivation.decoupling import (decouple, frequency_grid, structure_check, symbolic_check,
                               triangular_decoupler)
from chairpilot.design.errors import DesignError
from chairpilot.runtime.model import load_model

DATA = Path(__file__).resolve().parents[1] / "data" / "design"


def test_paper_d12_matches_4_2_within_printed_digits(paper_model):
    d12 = triangular_decoupler(paper_model.plant, source="paper.toml")
    assert d12.dcgain() == pytest.approx(-0.0893, abs=5e-5)
    np.testing.assert_allclose(sorted(d12.zeros().real), [-1 / 0.225, -1 / 0.8], rtol=1e-9)
    np.testing.assert_allclose(sorted(d12.poles().real), [-1 / 0.15, -1 / 0.4], rtol=1e-9)


def test_paper_p0_22_is_det_over_g11(paper_model):
    g = paper_model.plant
    dec = decouple(g, source="paper.toml")
    s = 1j * frequency_grid(n=50)
    det = g.g11(s) * g.g22(s) - g.g12(s) * g.g21(s)
    np.testing.assert_allclose(dec.p0_22(s), det / g.g11(s), rtol=1e-10)
    assert dec.p0_22.dcgain() == pytest.approx(1.791, abs=1e-3)
    assert len(dec.p0_22.den) - 1 == 5  # exact form is of higher order than the printed one


@pytest.mark.parametrize("path", [None, DATA / "other.toml"])
def test_exact_decoupling_is_triangular_and_diagonal(path):
    m = load_model(path)
    dec = decouple(m.plant, source=m.source)
    sc = structure_check(m.plant, dec.d12, dec.c)
    assert sc.upper < 1e-12
    assert sc.coupling < 1e-9


def test_casadi_symbolic_derivation_agrees(paper_model):
    dec = decouple(paper_model.plant)
    r = symbolic_check(paper_model.plant, dec.d12, dec.c)
    assert r["sym_p0_12"] < 1e-12 and r["sym_pd_offdiag"] < 1e-12
    assert r["d12_mismatch"] < 1e-10 and r["c_mismatch"] < 1e-9 and r["p22_mismatch"] < 1e-10
    # a wrong c is detected by the same check
    wrong = type(dec.c).from_coeffs(1.1 * dec.c.num_array, dec.c.den_array)
    bad = symbolic_check(paper_model.plant, dec.d12, wrong)
    assert bad["c_mismatch"] == pytest.approx(0.1, rel=1e-6)
    assert bad["num_pd_offdiag"] > 1e-3  # = max |c' - c| (row ratio), ~0.008 here


@pytest.mark.parametrize("name,fragment", [
    ("g11_zero.toml", "g11 in {p} is identically zero"),
    ("g11_rhp_zero.toml", "g11 in {p} has a right-half-plane zero at s = 0.8; the triangular "
                          "decoupler would be unstable"),
    ("d12_improper.toml", "d12 = -g12/g11 is improper"),
    ("singular.toml", "is singular"),
    ("p22_rhp_zero.toml", "right-half-plane zero at s = 1; the precompensator"),
])
def test_impossible_models_are_refused_with_the_reason(name, fragment):
    m = load_model(DATA / name)
    with pytest.raises(DesignError) as exc:
        decouple(m.plant, source=m.source)
    msg = str(exc.value)
    assert fragment.format(p=m.source) in msg and "\n" not in msg
