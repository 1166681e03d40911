"""Shared fixtures. Paths to the data beside the project skip cleanly when it is absent."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = ROOT.parent / "shared" / "data"
UMBMARK_DIR = SHARED_DATA / "optiodom-umbmark"


@pytest.fixture
def umbmark_dir() -> Path:
    if not (UMBMARK_DIR / "datasets.csv").is_file():
        pytest.skip("../shared/data/optiodom-umbmark is not present on this machine")
    return UMBMARK_DIR


@pytest.fixture(scope="session")
def paper_model():
    from runtime.model import load_model

    return load_model()
