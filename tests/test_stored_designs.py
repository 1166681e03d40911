"""The stored trained designs of tests/data/designs still load, verify and match the design stage.

The default tests load these instead of training. A stored design the loader refuses, or whose
design-stage sections differ from what the design stage makes today (the recipe in
tests/data/designs/make.py, without its training), is stale: the failure names the command that
regenerates it.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

from conftest import REGENERATE, STORED_DESIGNS, load_stored_design, paper_design_document


def _make_module():
    spec = importlib.util.spec_from_file_location("stored_designs_make", STORED_DESIGNS / "make.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


MAKE = _make_module()


def differences(stored, fresh, where: str = "", *, rtol: float = 1e-6, atol: float = 1e-9
                ) -> list[str]:
    """Where two JSON values differ (numbers within rtol/atol), as key paths."""
    if isinstance(stored, dict) and isinstance(fresh, dict):
        if set(stored) != set(fresh):
            return [f"{where or '/'}: keys {sorted(set(stored) ^ set(fresh))} differ"]
        return [d for k in sorted(stored)
                for d in differences(stored[k], fresh[k], f"{where}/{k}", rtol=rtol, atol=atol)]
    if isinstance(stored, list) and isinstance(fresh, list):
        if len(stored) != len(fresh):
            return [f"{where}: {len(stored)} items, the design stage makes {len(fresh)}"]
        return [d for i, (a, b) in enumerate(zip(stored, fresh))
                for d in differences(a, b, f"{where}/{i}", rtol=rtol, atol=atol)]
    numbers = (int, float)
    if (isinstance(stored, numbers) and isinstance(fresh, numbers)
            and not isinstance(stored, bool) and not isinstance(fresh, bool)):
        return [] if math.isclose(stored, fresh, rel_tol=rtol, abs_tol=atol) else [
            f"{where}: stored {stored!r}, the design stage makes {fresh!r}"]
    return [] if stored == fresh else [f"{where}: stored {stored!r}, the design stage makes "
                                       f"{fresh!r}"]


def design_stage_differences(stored: dict, fresh: dict) -> list[str]:
    """The differences of the sections the design stage writes (not those training writes)."""
    keys = (set(stored) | set(fresh)) - MAKE.TRAINING_SECTIONS

    def design_stage_part(doc: dict) -> dict:
        part = {k: doc.get(k) for k in keys}
        for section, fields in MAKE.TRAINING_FIELDS.items():
            if isinstance(part.get(section), dict):
                part[section] = {k: v for k, v in part[section].items() if k not in fields}
        return part

    return differences(design_stage_part(stored), design_stage_part(fresh))


def test_the_comparison_finds_a_changed_number_a_key_and_a_length():
    a = {"plant": {"k": [1.0, 2.0]}, "ts": 0.02, "nn": {"x": 1}}
    assert design_stage_differences(a, json.loads(json.dumps(a))) == []
    assert design_stage_differences(a, {**a, "nn": {"x": 2}}) == []  # a training section
    assert design_stage_differences(a, {**a, "ts": 0.02 * (1 + 1e-9)}) == []
    assert design_stage_differences(a, {**a, "ts": 0.021}) == [
        "/ts: stored 0.02, the design stage makes 0.021"]
    assert design_stage_differences(a, {**a, "plant": {"k": [1.0]}}) == [
        "/plant/k: 2 items, the design stage makes 1"]
    assert design_stage_differences(a, {**a, "plant": {"k": [1.0, 2.0], "j": 1}})[0].startswith(
        "/plant: keys ['j'] differ")
    assert design_stage_differences(a, {**a, "audit": {}}) != []
    b = {**a, "limits": {"v_max": 1.2}}
    assert design_stage_differences(b, {**b, "limits": {"v_max": 1.2, "task_speed_scale": 0.6}}
                                    ) == []  # training's field of the limits
    assert design_stage_differences(b, {**b, "limits": {"v_max": 1.3}}) != []


def _fail_if_stale(name: str, diffs: list[str]) -> None:
    if diffs:
        pytest.fail(f"tests/data/designs/{name}.json is stale ({len(diffs)} differences, first: "
                    f"{diffs[0]}): regenerate it with `{REGENERATE} {name}`", pytrace=False)


def test_every_stored_design_has_its_recipe():
    stored = {p.stem for p in STORED_DESIGNS.glob("*.json")}
    assert stored == set(MAKE.DESIGNS), f"run `{REGENERATE}`"


def test_the_stored_trained_design_is_the_design_stages_and_accepted(tmp_path):
    design = load_stored_design("trained")
    assert design.nn is not None and design.pid is not None
    assert design.provenance.training["converged"] is True
    assert design.acceptance is not None and design.acceptance.accepted, \
        design.acceptance.reasons
    stored = json.loads((STORED_DESIGNS / "trained.json").read_text())
    _fail_if_stale("trained", design_stage_differences(
        stored, MAKE.trained_base(tmp_path / "design.json")))


def test_the_stored_evaluation_design_is_the_design_stages():
    design = load_stored_design("evaluation")
    assert design.nn is not None and design.pid is not None
    stored = json.loads((STORED_DESIGNS / "evaluation.json").read_text())
    fresh = json.loads(json.dumps(MAKE.evaluation_base()))
    _fail_if_stale("evaluation", design_stage_differences(stored, fresh))
    # the paper's design the tests share (conftest.paper_design_document) is the design stage's
    # whole document, its tracker included (its creation time and the tracker's why aside)
    shared = paper_design_document()
    for doc in (shared, fresh):
        doc["provenance"].pop("created_utc")
        doc["tracker_design"].pop("why")
    _fail_if_stale("evaluation", differences(shared, fresh))


def test_a_stale_stored_design_fails_with_the_command(tmp_path, monkeypatch):
    """A design the loader refuses: the failure names the file and the command."""
    import conftest

    doc = json.loads((STORED_DESIGNS / "trained.json").read_text())
    doc["schema_version"] = 0
    (tmp_path / "trained.json").write_text(json.dumps(doc))
    monkeypatch.setattr(conftest, "STORED_DESIGNS", tmp_path)
    with pytest.raises(pytest.fail.Exception,
                       match=r"trained.json is stale .*`python tests/data/designs/make.py "
                             r"trained`"):
        load_stored_design("trained")
    with pytest.raises(pytest.fail.Exception, match=r"missing: regenerate it with `python "
                                                    r"tests/data/designs/make.py evaluation`"):
        load_stored_design("evaluation")
    with pytest.raises(pytest.fail.Exception, match=r"trained.json is stale \(1 differences, "
                                                    r"first: /ts: .*make.py trained`"):
        _fail_if_stale("trained", ["/ts: stored 0.02, the design stage makes 0.021"])


def test_the_script_refuses_an_unknown_name(capsys):
    assert MAKE.main(["nope"]) == 2
    assert "unknown design 'nope'" in capsys.readouterr().err


def test_the_stored_designs_are_in_the_data_folder():
    assert Path(MAKE.HERE) == STORED_DESIGNS and (Path(MAKE.ROOT) / "pyproject.toml").is_file()
