"""The reference PI pair of the design stage is stable on the whole family, or the design says
plainly why no PI pair can be (the strong-coupling chair of tests/data/chairs)."""

from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.derivation import discretise as dz
from chairpilot.design.derivation import family_pi
from chairpilot.design.derivation.export import build_design
from chairpilot.design.errors import DesignError
from chairpilot.runtime.lti import StateSpace, TransferFunction
from chairpilot.runtime.model import Plant, load_model

CHAIRS = Path(__file__).resolve().parents[1] / "data" / "chairs"


@pytest.fixture(scope="module")
def strong():
    model = load_model(CHAIRS / "strong_coupling.toml")
    return model, build_design(model)


def _parts(model, design):
    k = design["compensator"]
    kd = StateSpace(*(np.asarray(k[m], float) for m in "ABCD"), dt=model.ts)
    ref = design["verification"]["reference_pi"]
    pis = tuple(dz.PiGains(kp=ref[n]["kp"], ki=ref[n]["ki"], wc=ref[n]["wc_rad_s"])
                for n in "vw")
    members = family_pi.family_members(model, n_corners=1024, n_samples=200, seed=0)
    return kd, pis, members, family_pi.sampled_family(members, model.ts)


def test_strong_coupling_chair_is_designed_with_a_detuned_pair_stable_on_the_family(strong):
    model, design = strong
    ref = design["verification"]["reference_pi"]
    det = ref["detuning"]
    assert det["unstable_before"] > 0 and det["radius_before"] >= 1.0
    assert family_pi.MIN_DETUNE <= det["factor"] < 1.0 and "detuned" in ref["rule"]
    assert design["verification"]["family"]["n_unstable"] == 0
    assert design["verification"]["family"]["worst_spectral_radius"] < 1.0
    kd, pis, members, sampled = _parts(model, design)
    # the largest factor of the grid: one step less detuning is unstable on the family
    less = family_pi.detuned(pis, 1.0 / family_pi.DETUNE_STEP)
    assert np.max(family_pi.family_radii(sampled, kd, less)) >= 1.0
    assert np.max(family_pi.family_radii(sampled, kd, pis)) < 1.0


def test_the_paper_chair_keeps_the_rule_s_pair(paper_design):
    ref = paper_design.verification.extras["reference_pi"]
    assert "detuning" not in ref and "detuned" not in ref["rule"]


def test_a_family_no_pair_holds_down_to_the_floor_is_refused_naming_the_coupling(
        strong, monkeypatch):
    model, design = strong
    kd, pis, members, sampled = _parts(model, design)
    rule = family_pi.detuned(pis, 1.0 / design["verification"]["reference_pi"]["detuning"][
        "factor"])
    monkeypatch.setattr(family_pi, "MIN_DETUNE", 0.95)
    with pytest.raises(DesignError, match=r"no reference PI pair down to 0.95 x .*unstable "
                                          r".*residual coupling"):
        family_pi.family_stable_pi(members, sampled, kd, rule, source="strong.toml")


def test_a_family_plant_that_no_integral_action_can_hold_is_named(strong):
    model, design = strong
    kd, pis, _, _ = _parts(model, design)
    g = model.plant
    tf = TransferFunction.from_coeffs

    def scaled(e, f):
        return tf(np.asarray(e.num) * f, e.den)
    # the off-diagonal entries dominate at DC: det P(0) changes sign under the nominal K
    swapped = Plant(g11=scaled(g.g11, 0.2), g12=scaled(g.g12, 4.0), g21=scaled(g.g21, 4.0),
                    g22=scaled(g.g22, 0.2))
    ni = family_pi.niederlinski([swapped], kd)
    assert ni[0] <= 0.0
    with pytest.raises(DesignError, match="Niederlinski index .* whatever the gains"):
        family_pi.family_stable_pi([swapped], family_pi.sampled_family([swapped], model.ts),
                                   kd, pis, source="strong.toml")
