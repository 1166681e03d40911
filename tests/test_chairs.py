"""Every chair of tests/data/chairs: design -> train -> simulate, accepted (slow: 1.5-2.5 min CPU
per chair; the figures are printed by benchmarks/bench_chairs.py)."""

from __future__ import annotations

from pathlib import Path

import pytest

CHAIRS = sorted((Path(__file__).resolve().parent / "data" / "chairs").glob("*.toml"))


def test_the_set_spans_the_chairs_it_should():
    from chairpilot.runtime.model import load_model

    models = [load_model(p) for p in CHAIRS]
    assert len(models) >= 8
    ts = [m.ts for m in models]
    assert min(ts) <= 0.01 and max(ts) >= 0.04  # 10 to 40 ms
    assert any(m.geometry.counter_bits == 16 for m in models)
    for m in models:  # every figure's source is stated
        assert Path(m.source).read_text().startswith("#")


@pytest.mark.slow
@pytest.mark.parametrize("path", CHAIRS, ids=[p.stem for p in CHAIRS])
def test_design_train_simulate_is_accepted(path, tmp_path):
    from chairpilot.design.control.acceptance import train_design
    from chairpilot.design.derivation.export import build_design
    from chairpilot.runtime.artefact import dump_artefact
    from chairpilot.runtime.model import load_model
    from chairpilot.simulation.harness import simulate_run

    design = dump_artefact(tmp_path / "design.json", build_design(load_model(path)))
    doc, _ = train_design(design)
    trained = dump_artefact(tmp_path / "trained.json", doc)
    assert trained.acceptance.accepted, trained.acceptance.reasons
    m = simulate_run(trained, "square", controller="nn", keep_records=False).metrics
    assert m["completed"] and m["max_cross_track_m"] <= 0.03
