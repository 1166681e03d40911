"""chairpilot.simulation.family: the uncertainty family around the nominal model, and its sampling."""

import numpy as np
import pytest

from chairpilot.runtime.lti import TransferFunction
from chairpilot.runtime.model import parse_model
from chairpilot.simulation.family import PlantFamily, design_family, family_plants


def _taus(g):
    return np.sort(-1.0 / g.poles().real)


def test_nominal_point_is_the_nominal_plant(paper_model):
    fam = PlantFamily(paper_model.plant, paper_model.uncertainty)
    p = fam.plant_at(np.zeros(fam.n_params))
    for a, b in zip((p.g11, p.g12, p.g21, p.g22), (paper_model.plant.g11, paper_model.plant.g12,
                                                    paper_model.plant.g21, paper_model.plant.g22)):
        assert np.allclose(a.den, b.den) and np.allclose(a.num, b.num)


def test_default_ranges_scale_gains_and_time_constants_independently(paper_model):
    fam = PlantFamily(paper_model.plant, paper_model.uncertainty)
    assert fam.n_params == 12  # 4 entries x (gain + 2 time constants)
    x = np.zeros(12)
    x[0], x[1], x[2] = 1.0, 1.0, -1.0  # g11: gain +20 %, first tau +30 %, second -30 %
    g = fam.plant_at(x).g11
    assert g.dcgain() == pytest.approx(1.4 * 1.2)
    nominal = _taus(paper_model.plant.g11)  # [0.225, 0.8]
    got = _taus(g)
    # the first pole group of the factored entry gets +30 %, the second -30 %
    group_taus = -1.0 / np.array([grp[0].real for grp in fam._forms[0].pole_groups])
    expected = sorted(group_taus * np.array([1.3, 0.7]))
    assert np.allclose(got, expected)
    assert not np.allclose(got, nominal)


def test_corners_and_samples_are_seeded_and_in_range(paper_model):
    fam = PlantFamily(paper_model.plant, paper_model.uncertainty)
    c = fam.corner_parameters()
    assert c.shape == (4096, 12) and set(np.unique(c)) == {-1.0, 1.0}
    a = fam.sample_parameters(50, seed=3)
    assert np.array_equal(a, fam.sample_parameters(50, seed=3))
    assert np.all(np.abs(a) <= 1.0)
    gains = [p.g22.dcgain() for p in fam.samples(200, seed=1)]
    assert min(gains) >= 1.8 * 0.8 - 1e-12 and max(gains) <= 1.8 * 1.2 + 1e-12
    assert len(list(fam.corners(limit=10, seed=0))) == 10


def test_explicit_bounds_interpolate_between_g1_and_g2():
    text = """
[plant]
g11 = { num = [1.4], den = [0.18, 1.025, 1.0] }
g12 = { num = [0.1], den = [0.5, 1.0] }
g21 = { num = [0.1], den = [0.5, 1.0] }
g22 = { num = [1.8], den = [0.1, 0.7, 1.0] }
[plant.lower]
g11 = { num = [1.0], den = [0.18, 1.025, 1.0] }
g12 = { num = [0.1], den = [0.5, 1.0] }
g21 = { num = [0.1], den = [0.5, 1.0] }
g22 = { num = [1.5], den = [0.1, 0.7, 1.0] }
[plant.upper]
g11 = { num = [2.0], den = [0.18, 1.025, 1.0] }
g12 = { num = [0.1], den = [0.5, 1.0] }
g21 = { num = [0.1], den = [0.5, 1.0] }
g22 = { num = [2.1], den = [0.1, 0.7, 1.0] }
"""
    m = parse_model(text, source="bounds.toml")
    fam = PlantFamily(m.plant, m.uncertainty)
    assert fam.explicit and fam.n_params == 4
    assert fam.plant_at([-1, 0, 0, 1]).g11.dcgain() == pytest.approx(1.0)
    assert fam.plant_at([1, 0, 0, 1]).g11.dcgain() == pytest.approx(2.0)
    assert fam.plant_at([0, 0, 0, 1]).g22.dcgain() == pytest.approx(2.1)


def test_family_plants_one_convention(paper_model):
    fam = PlantFamily(paper_model.plant, paper_model.uncertainty)
    plants = family_plants(fam, n_corners=5, n_samples=3, seed=7)
    corners = list(fam.corners(limit=5, seed=7))
    samples = list(fam.samples(3, seed=8))  # samples are drawn with seed + 1
    assert len(plants) == 8 and plants == corners + samples
    with_nominal = family_plants(fam, n_corners=5, n_samples=3, seed=7, include_nominal=True)
    assert with_nominal[0] == paper_model.plant and with_nominal[1:] == plants
    assert family_plants(fam, n_corners=0, n_samples=0, seed=1) == []
    assert family_plants(fam, n_corners=0, n_samples=0, seed=1,
                         include_nominal=True) == [paper_model.plant]
    # the same arguments give the same plants
    assert family_plants(fam, n_corners=5, n_samples=3, seed=7) == plants
    assert family_plants(fam, n_corners=5, n_samples=3, seed=8) != plants


def test_design_family_is_the_artefacts_uncertainty(paper_model, tmp_path):
    from dataclasses import replace

    from chairpilot.runtime.artefact import dump_artefact, load_design
    from chairpilot.runtime.model import Uncertainty
    from tests.runtime.loop_fixtures import minimal_design_doc

    d = dump_artefact(tmp_path / "d.json", minimal_design_doc(paper_model))
    fam = design_family(d)
    assert fam.nominal == d.plant and fam.uncertainty == d.uncertainty
    narrow = replace(d, uncertainty=Uncertainty(0.05, 0.1))
    g = design_family(narrow).plant_at(np.ones(12)).g11
    assert g.dcgain() == pytest.approx(1.4 * 1.05)
    # an artefact without the section: the default family (+-20 % gains, +-30 % time constants)
    doc = d.to_dict()
    del doc["uncertainty"]
    bare = load_design(_write(tmp_path / "bare.json", doc))
    assert bare.uncertainty is None and design_family(bare).uncertainty == Uncertainty()
    # explicit bounds G1, G2 travel with the design
    lo = replace(d.plant, g11=TransferFunction.from_coeffs([1.0], [0.18, 1.025, 1.0]))
    bounded = replace(d, uncertainty=Uncertainty(0.2, 0.3, lo, d.plant))
    again = load_design(_write(tmp_path / "bounded.json", bounded.to_dict()))
    fam = design_family(again)
    assert fam.explicit and fam.plant_at([-1, 0, 0, 0]).g11.dcgain() == pytest.approx(1.0)


def _write(path, doc):
    from chairpilot.runtime.artefact import dump_artefact

    dump_artefact(path, doc)
    return path
