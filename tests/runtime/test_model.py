"""The model loader: the paper's model loads; every malformed file names the file and key."""

from pathlib import Path

import pytest

from runtime.errors import ModelError
from runtime.model import load_model, parse_model

CORPUS = sorted((Path(__file__).resolve().parents[1] / "data" / "models").glob("*.toml"))


def _expected(path: Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expected: ")
    return first[len("# expected: "):]


def test_corpus_is_not_empty():
    assert len(CORPUS) >= 20


@pytest.mark.parametrize("path", CORPUS, ids=[p.name for p in CORPUS])
def test_malformed_model_is_refused_naming_file_and_key(path):
    with pytest.raises(ModelError) as exc:
        load_model(path)
    msg = str(exc.value)
    assert str(path) in msg and _expected(path) in msg, msg
    assert "\n" not in msg


def test_paper_model_loads_with_printed_entries():
    m = load_model()
    assert m.plant.g11.dcgain() == pytest.approx(1.4)
    assert m.plant.g22.dcgain() == pytest.approx(1.8)
    assert m.ts == 0.02 and m.defaults_used == ()


def test_missing_file_and_sections_taking_defaults(tmp_path):
    with pytest.raises(ModelError, match="nope.toml: model file not found"):
        load_model(tmp_path / "nope.toml")
    f = tmp_path / "geo.toml"
    f.write_text("[geometry]\nd_right = 0.35\nd_left = 0.34\nwheelbase = 0.5\n")
    m = load_model(f, require_plant=False)
    assert m.geometry.d_left == 0.34 and "sampling" in m.defaults_used
    with pytest.raises(ModelError, match=r"geo.toml: \[plant\]: missing section"):
        load_model(f)


def test_parse_model_names_given_source():
    with pytest.raises(ModelError, match="^mem.toml: invalid TOML"):
        parse_model("[plant", source="mem.toml")
