"""Shared fixtures. The real recordings the tests use ship in tests/data (MIT, with their licence)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEST_DATA = ROOT / "tests" / "data"
UMBMARK_DIR = TEST_DATA / "optiodom-umbmark"


@pytest.fixture
def umbmark_dir() -> Path:
    assert (UMBMARK_DIR / "datasets.csv").is_file(), "tests/data/optiodom-umbmark is missing"
    return UMBMARK_DIR


@pytest.fixture(scope="session")
def paper_model():
    from chairpilot.runtime.model import load_model

    return load_model()


def with_stand_in_controllers(doc: dict, *, seed: int = 0) -> dict:
    """A design document with the design stage's reference PI pair as ``pid`` and small seeded
    random weights as ``nn``: no training (fast, independent of it). The "NN" is not a
    controller: tests that need one use a trained design."""
    import numpy as np

    doc = dict(doc)
    ref = doc["verification"]["reference_pi"]
    doc["pid"] = {"method": "reference_pi (test)",
                  "v": {"kp": ref["v"]["kp"], "ki": ref["v"]["ki"], "kd": 0.0},
                  "w": {"kp": ref["w"]["kp"], "ki": ref["w"]["ki"], "kd": 0.0}}
    rng = np.random.default_rng(seed)
    doc["nn"] = {"learning_rate": 0.015, "weight_bound": 10.0,
                 **{k: {"hidden": (0.3 * rng.normal(size=(h, 3))).tolist(),
                        "output": (0.01 * rng.normal(size=h)).tolist(),
                        "input_scale": [1.0, 1.0, 1.0]} for k, h in (("v", 4), ("w", 5))}}
    return doc
