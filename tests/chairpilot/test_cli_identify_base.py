"""``identify`` without its base model file: the defaults it writes are named in a warning."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from chairpilot import cli
from chairpilot.workflow import identification


@pytest.fixture
def calls(monkeypatch):
    """The workflow's identify_file, recorded (the fit itself is tested elsewhere)."""
    seen = []

    def fake(logs, out, **kwargs):
        seen.append(kwargs)
        return SimpleNamespace(summary="fit", fits={})
    monkeypatch.setattr(identification, "identify_file", fake)
    return seen


@pytest.mark.parametrize("model, warned", [(None, True), ("chair.toml", False)])
def test_a_warning_names_the_defaults_only_without_model(tmp_path, capsys, calls, model,
                                                         warned):
    args = ["identify", "--logs", "e.csv", "--out", str(tmp_path / "m.toml")]
    assert cli.main(args + (["--model", model] if model else [])) == 0
    err = capsys.readouterr().err
    assert calls[0]["model"] == model
    if warned:
        assert err.count("\n") == 1 and "warning: without --model" in err
        assert "[geometry], [limits] and [footprint]" in err
    else:
        assert err == ""
