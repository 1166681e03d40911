"""The tracker designed for the chair: which gains, why, and the closed-loop optimisation."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from chairpilot.design.control.tracker import optimise_tracker, tracker_choice
from chairpilot.runtime.artefact import load_design

REFERENCE = Path(__file__).resolve().parents[2] / "reports" / "reference" / "design.json"


def test_which_gains_and_why():
    assert tracker_choice((), requested="paper", model_source="m.toml")["method"] == "paper"
    assert tracker_choice((), requested=None, model_source="m.toml")["method"] == "model file"
    assert tracker_choice(("tracker",), requested=None,
                          model_source="m.toml")["method"] == "to be optimised"
    # the shipped model's [tracker] are the paper's gains: designed unless asked for
    assert tracker_choice((), requested=None,
                          model_source="paper.toml")["method"] == "to be optimised"
    assert tracker_choice((), requested="design",
                          model_source="m.toml")["method"] == "to be optimised"


def test_design_records_the_tracker_choice(paper_model, tmp_path):
    from chairpilot.design.derivation.export import build_design

    doc = build_design(paper_model, n_corners=4, n_samples=2, tracker="paper")
    assert doc["tracker_design"]["method"] == "paper"
    assert doc["tracker"] == {"kx": 1.0, "ky": 3.0, "ktheta": 2.0}
    from chairpilot.runtime.model import PAPER_MODEL_PATH, load_model

    f = tmp_path / "m.toml"
    f.write_text(PAPER_MODEL_PATH.read_text().replace("kx = 1.0 ", "kx = 1.5 "))
    m = load_model(f)
    doc = build_design(m, n_corners=4, n_samples=2)
    assert doc["tracker_design"]["method"] == "model file" and doc["tracker"]["kx"] == 1.5


def test_the_optimised_gains_beat_the_starting_ones_on_the_closed_loop():
    d = load_design(REFERENCE)
    gains, rec = optimise_tracker(d, n_corners=4, n_samples=4, max_evaluations=12)
    assert rec["objective_m"] <= rec["objective_start_m"]
    assert rec["evaluations"] >= 12 and rec["plants"]["in_objective"] == 1 + 8
    start = np.array([d.tracker.kx, d.tracker.ky, d.tracker.ktheta])
    if rec["method"] == "optimised":
        assert not np.allclose(gains, start) and rec["objective_m"] < rec["objective_start_m"]
    assert np.all(gains >= 0.3 * start - 1e-12) and np.all(gains <= 5.0 * start + 1e-12)


def test_the_chosen_gains_are_never_worse_on_the_whole_square():
    """From other starting gains: what is kept is never worse than the start on the whole
    square, whatever the part searched says."""
    from chairpilot.runtime.model import TrackerGains

    d = replace(load_design(REFERENCE), tracker=TrackerGains(1.0, 1.0, 0.8))
    gains, rec = optimise_tracker(d, n_corners=2, n_samples=2, max_evaluations=15)
    whole = rec["whole_square_m"]
    assert whole["chosen"] <= whole["start"]
    if rec["method"] == "optimised":
        assert not np.allclose(gains, [1.0, 1.0, 0.8])
        assert rec["objective_m"] < rec["objective_start_m"]
    else:
        assert np.allclose(gains, [1.0, 1.0, 0.8])
