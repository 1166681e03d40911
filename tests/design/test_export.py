"""build_design / export_design: the artefact keys, the round trip, and nothing on refusal."""

import json
from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.errors import DesignError
from chairpilot.design.derivation.export import build_design, export_design
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.model import load_model

DATA = Path(__file__).resolve().parents[1] / "data" / "design"
SMALL = dict(n_corners=8, n_samples=4)


@pytest.fixture(scope="module")
def paper_doc(paper_model):
    return build_design(paper_model, **SMALL)


def test_document_has_the_contract_keys(paper_doc):
    for k in ("schema_version", "kind", "provenance", "ts", "plant", "uncertainty", "decoupler",
              "precompensator", "decoupled", "discrete", "jacobian", "compensator", "geometry",
              "tracker", "limits", "audit", "verification"):
        assert k in paper_doc
    assert "sha256" not in paper_doc  # unsealed
    assert paper_doc["verification"]["passed"] is True
    assert paper_doc["jacobian"]["v"] == paper_doc["discrete"]["v"]["b"][1]
    assert paper_doc["discrete"]["w"]["a"][0] == 1.0 and paper_doc["discrete"]["w"]["b"][0] == 0
    assert len(paper_doc["compensator"]["candidates"]) == 4


def test_export_round_trips_through_the_runtime_loader(paper_model, tmp_path):
    out = tmp_path / "d.json"
    d = export_design(paper_model, out, **SMALL)
    loaded = load_design(out)
    assert loaded.sha256 == d.sha256
    assert loaded.jacobian_w == pytest.approx(0.00342, abs=1e-5)
    assert loaded.p22.dcgain() == pytest.approx(1.791, abs=1e-3)
    assert loaded.compensator.A.shape == (3, 3)


def test_progress_is_advanced_once_per_step(paper_model):
    class P:
        n = 0

        def update(self, n=1, *, note=""):
            self.n += n
    p = P()
    build_design(paper_model, progress=p, n_corners=2, n_samples=1)
    assert p.n == 5


def test_other_model_is_decoupled_just_as_well(tmp_path):
    m = load_model(DATA / "other.toml")
    d = export_design(m, tmp_path / "o.json", **SMALL)
    doc = d.to_dict()
    checks = {c["name"]: c for c in doc["verification"]["checks"]}
    assert checks["coupling_continuous"]["value"] < 1e-3
    assert checks["coupling_sampled"]["value"] < 0.05
    assert doc["audit"] == []
    assert d.p22.dcgain() == pytest.approx(
        (m.plant.g11.dcgain() * m.plant.g22.dcgain() - m.plant.g12.dcgain() *
         m.plant.g21.dcgain()) / m.plant.g11.dcgain(), rel=1e-9)


@pytest.mark.parametrize("name", ["g11_zero.toml", "g11_rhp_zero.toml", "d12_improper.toml",
                                  "singular.toml", "p22_rhp_zero.toml"])
def test_refused_model_writes_nothing(name, tmp_path):
    out = tmp_path / "x.json"
    with pytest.raises(DesignError):
        export_design(load_model(DATA / name), out, **SMALL)
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_document_is_plain_json(paper_doc):
    text = json.dumps(paper_doc, allow_nan=False)
    assert np.isfinite(json.loads(text)["ts"])


def test_the_writer_builds_the_records_the_loader_reads(paper_model, tmp_path):
    from chairpilot.runtime.artefact import DriveDesign, Feedforward, seal, validate
    from chairpilot.runtime.schema import thaw_json

    from chairpilot.design.derivation.export import design_record

    record = design_record(paper_model, **SMALL)
    assert isinstance(record, DriveDesign) and record.sha256 is None
    assert isinstance(record.feedforward, Feedforward)
    doc = record.to_dict()
    assert "sha256" not in doc and doc["kind"] == "chairpilot.design"
    loaded = validate(seal(doc), source="d.json")
    assert loaded.to_dict() == seal(doc)
    for name in ("provenance", "plant", "uncertainty", "decoupler", "precompensator",
                 "decoupled", "jacobian", "feedforward", "geometry", "tracker", "limits",
                 "audit", "verification"):
        assert getattr(loaded, name) == getattr(record, name), name
    assert thaw_json(loaded.discrete) == thaw_json(record.discrete)
    assert thaw_json(loaded.compensator) == thaw_json(record.compensator)
    written = export_design(paper_model, tmp_path / "d.json", **SMALL)
    assert written.source == str(tmp_path / "d.json")
    assert json.loads((tmp_path / "d.json").read_text())["sha256"] == written.sha256


def test_the_models_footprint_is_carried_into_the_design(paper_model, paper_doc, tmp_path):
    from dataclasses import replace

    from chairpilot.runtime.model import Footprint

    assert paper_doc["footprint"] == {"width": 0.65, "length": 1.1, "axle_from_rear": 0.35}
    chair = replace(paper_model, footprint=Footprint(0.7, 1.25, 0.4))
    loaded = export_design(chair, tmp_path / "d.json", **SMALL)
    assert load_design(tmp_path / "d.json").footprint == Footprint(0.7, 1.25, 0.4)
    old = {k: v for k, v in paper_doc.items() if k != "footprint"}  # a design written before
    from chairpilot.runtime.artefact import seal, validate

    assert validate(seal(old)).footprint is None  # the paper's, where it is used
    assert loaded.footprint.width == 0.7
