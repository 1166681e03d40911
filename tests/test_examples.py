"""examples/: every jupytext script runs (QUICK sizes), and reads as a notebook.

Each example runs with ``QUICK=1``: as a script in a fresh interpreter, except
:data:`AS_NOTEBOOK`, which runs as a notebook (jupytext -> nbclient), the way a user opens it
(the same code, so it is not run twice). The examples check their own results (assertions), so
a wrong number fails here too. All of it takes about 40 s.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

#: example -> lines its output must contain
EXPECTED = {
    "paper_design.py": ["{'agrees': 22, 'rounding': 5, 'inconsistent': 9}", "v loop: gain margin"],
    "calibrate_real_data.py": ["largest difference from the published wheelbase"],
    "nn_vs_pid.py": ["NN / best PID IAE", "door    pid"],
    "identification.py": ["g11: DC gain", "d12: relative difference"],
}


#: the example that runs as a notebook
AS_NOTEBOOK = "paper_design.py"


def test_every_example_is_listed():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(EXPECTED)


def _run(name: str, tmp_path: Path, **env: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(EXAMPLES / name)], capture_output=True,
                          text=True, cwd=tmp_path, timeout=300,
                          env={**os.environ, "QUICK": "1", "EXAMPLES_OUT": str(tmp_path),
                               "MPLBACKEND": "Agg", **env})


@pytest.mark.parametrize("name", sorted(set(EXPECTED) - {AS_NOTEBOOK}))
def test_the_example_runs(name, tmp_path):
    res = _run(name, tmp_path)
    assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
    for line in EXPECTED[name]:
        assert line in res.stdout, (line, res.stdout[-3000:])
    assert "Traceback" not in res.stderr


def test_the_real_data_example_skips_cleanly_without_the_data(tmp_path):
    res = _run("calibrate_real_data.py", tmp_path, CHAIRPILOT_DATA=str(tmp_path / "none"))
    assert res.returncode == 0 and res.stdout.startswith("skipped: the recordings are not")


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_the_example_is_a_jupytext_notebook(name):
    jupytext = pytest.importorskip("jupytext")
    nb = jupytext.read(EXAMPLES / name)
    kinds = [c.cell_type for c in nb.cells]
    assert kinds[0] == "markdown" and kinds.count("code") >= 3, kinds
    assert nb.cells[0].source.startswith("# ")  # a title


def test_an_example_runs_as_a_notebook(tmp_path, monkeypatch):
    jupytext = pytest.importorskip("jupytext")
    nbclient = pytest.importorskip("nbclient")
    pytest.importorskip("ipykernel")
    monkeypatch.setenv("QUICK", "1")
    monkeypatch.setenv("EXAMPLES_OUT", str(tmp_path))
    nb = jupytext.read(EXAMPLES / AS_NOTEBOOK)
    nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(EXAMPLES)}}).execute()
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                   for o in c.get("outputs", []))
    for line in EXPECTED[AS_NOTEBOOK]:
        assert line in text, (line, text[-3000:])
