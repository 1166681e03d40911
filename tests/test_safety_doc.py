"""docs/safety.md against the code and the test tree: every requirement is listed, every
function it names exists, and every test file it names exists and speaks of the requirement."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "safety.md"
REQUIRED = ([f"S{i}" for i in range(1, 19)] + [f"H{i}" for i in range(1, 8)]
            + [f"D{i}" for i in range(1, 7)])
ID = re.compile(r"[SHD]\d+")
CELLS = re.compile(r"(?<!\\)\|")  # cell borders (an escaped \| is inside a cell)


def _rows() -> dict[str, dict[str, str]]:
    rows = {}
    for line in DOC.read_text(encoding="utf-8").splitlines():
        cells = [c.strip() for c in CELLS.split(line)]
        if len(cells) == 7 and ID.fullmatch(cells[1]):
            rid = cells[1]
            assert rid not in rows, f"{rid} is listed twice"
            rows[rid] = dict(zip(("text", "params", "impl", "tests"), cells[2:6]))
    return rows


ROWS = _rows()


def _ticked(cell: str) -> list[str]:
    return re.findall(r"`([^`]+)`", cell)


def _resolve(dotted: str):
    parts = dotted.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:cut]))
        except ModuleNotFoundError:
            continue
        for name in parts[cut:]:
            obj = getattr(obj, name)
        return obj
    raise ImportError(dotted)


def test_every_requirement_is_listed_once():
    assert sorted(ROWS) == sorted(REQUIRED)


@pytest.mark.parametrize("rid", REQUIRED)
def test_each_row_names_code_that_exists_and_tests_that_speak_of_it(rid):
    row = ROWS[rid]
    impl = _ticked(row["impl"])
    tests = _ticked(row["tests"])
    assert impl and tests, f"{rid}: no implementation or no test named"
    names = []
    for dotted in impl:
        obj = _resolve(dotted)
        assert callable(obj), dotted
        names.append(dotted.rsplit(".", 1)[1])
    for path in tests:
        p = ROOT / path
        assert p.is_file() and p.name.startswith("test_"), path
        text = p.read_text(encoding="utf-8")
        assert re.search(rf"\b{rid}\b", text) or any(n in text for n in names), (
            f"{path} says nothing of {rid} or of {', '.join(names)}")
