"""Any chair: design -> train -> simulate on every chair of tests/data/chairs (slow).

Each chair's model file is designed and trained as a user does (``build_design`` then
``train_design`` from the default seed) and the trained design must be accepted on the tasks
(the square, the door, every run of the family complete); the NN then drives the simulated
nominal chair along the square within the acceptance's bound. About 2 min of CPU per chair,
so it runs only when selected: ``pytest -m slow tests/design/test_chair_set.py``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import pytest

CHAIRS = sorted((Path(__file__).resolve().parents[1] / "data" / "chairs").glob("*.toml"))


def test_the_set_spans_the_chairs_the_method_claims():
    from chairpilot.runtime.model import load_model

    models = [load_model(p) for p in CHAIRS]
    ts = sorted(m.ts for m in models)
    assert len(models) >= 8 and ts[0] <= 0.01 and ts[-1] >= 0.04


@pytest.mark.slow
@pytest.mark.parametrize("path", CHAIRS, ids=[p.stem for p in CHAIRS])
def test_every_chair_is_accepted_from_the_default_seed(path, tmp_path, request):
    if "slow" not in (request.config.getoption("markexpr") or ""):
        pytest.skip("trains the chair (about 2 min of CPU): select with -m slow")
    from chairpilot.design.control.acceptance import train_design
    from chairpilot.design.control.task_acceptance import SQUARE_MAX_CROSS_TRACK_M
    from chairpilot.design.derivation.export import build_design
    from chairpilot.runtime.artefact import dump_artefact
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.harness import simulate_run

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        design = dump_artefact(tmp_path / "design.json", build_design(load_model(path)))
        doc, _ = train_design(design)
        trained = dump_artefact(tmp_path / "trained.json", doc)
    assert trained.acceptance.accepted, trained.acceptance.reasons
    traj = load_path("square", limits=trained.limits, wheelbase=trained.geometry.wheelbase,
                     footprint=trained.footprint)
    m = simulate_run(trained, traj, controller="nn", keep_records=False).metrics
    assert m["completed"] and m["max_cross_track_m"] <= SQUARE_MAX_CROSS_TRACK_M
