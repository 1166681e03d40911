"""S9 verification: the paper's design verifies; failing checks are named."""

import pytest

from chairpilot.design.derivation import discretise as dz
from chairpilot.design.derivation.decoupling import decouple
from chairpilot.design.errors import DesignError
from chairpilot.design.derivation.reduction import reduce
from chairpilot.design.derivation.verify import family_report, is_minimum_phase, is_stable, require_passed, verify


@pytest.fixture(scope="module")
def parts(paper_model):
    m = paper_model
    dec = decouple(m.plant)
    reds = {"d12": reduce(dec.d12), "p22": reduce(dec.p22), "c": reduce(dec.c)}
    d12, c, p22 = reds["d12"].reduced, reds["c"].reduced, reds["p22"].reduced
    pis = (dz.reference_pi(dec.p11, m.ts), dz.reference_pi(p22, m.ts))
    kd = dz.discretise_compensator(d12, c, m.ts, method="tustin")
    return m, dec, reds, d12, c, p22, pis, kd


def test_paper_design_verifies(parts):
    m, dec, reds, d12, c, p22, pis, kd = parts
    v = verify(m, d12=d12, c=c, p11=dec.p11, p22_exact=dec.p22, p22=p22, reductions=reds,
               k_d=kd, pis=pis, sampled_coupling=0.003, n_corners=16, n_samples=8)
    assert v["passed"] is True and v["failed"] == []
    names = {ch["name"] for ch in v["checks"]}
    assert {"g11_minimum_phase", "c_stable_proper", "p22_stable", "coupling_continuous",
            "nominal_closed_loop", "family_closed_loop"} <= names
    assert v["margins"]["v"]["phase_margin_deg"] > 30
    require_passed(v, source="paper.toml")


def test_family_is_stable_but_keeps_residual_coupling(parts):
    m, dec, reds, d12, c, p22, pis, kd = parts
    fam = family_report(m, d12, c, kd, pis, n_corners=32, n_samples=16)
    assert fam["n_unstable"] == 0 and fam["worst_spectral_radius"] < 1.0
    assert fam["n_corners_total"] == 2 ** 12 and fam["n_corners_checked"] == 32
    # the nominal D, V do not decouple the off-nominal plants: coupling is measured and > 0
    assert fam["coupling_max"] > 0.01


def test_a_failing_check_blocks_export(parts):
    m, dec, reds, d12, c, p22, pis, kd = parts
    v = verify(m, d12=d12, c=c, p11=dec.p11, p22_exact=dec.p22, p22=p22, reductions=reds,
               k_d=kd, pis=pis, sampled_coupling=0.2, n_corners=4, n_samples=2)
    assert v["passed"] is False and v["failed"] == ["coupling_sampled"]
    with pytest.raises(DesignError, match="coupling_sampled failed"):
        require_passed(v, source="m.toml")


def test_destabilising_loop_gain_fails_family_and_nominal(parts):
    m, dec, reds, d12, c, p22, pis, kd = parts
    hot = tuple(dz.PiGains(kp=40 * p.kp, ki=40 * p.ki, wc=p.wc) for p in pis)
    v = verify(m, d12=d12, c=c, p11=dec.p11, p22_exact=dec.p22, p22=p22, reductions=reds,
               k_d=kd, pis=hot, sampled_coupling=0.0, n_corners=4, n_samples=2)
    assert "nominal_closed_loop" in v["failed"] and "family_closed_loop" in v["failed"]


def test_stability_predicates():
    from chairpilot.design.derivation.rational import tf
    assert is_stable(tf([1.0], [1.0, 2.0])) and not is_stable(tf([1.0], [1.0, -2.0]))
    assert is_minimum_phase(tf([1.0, 1.0], [1.0, 2.0]))
    assert not is_minimum_phase(tf([1.0, -1.0], [1.0, 2.0]))
