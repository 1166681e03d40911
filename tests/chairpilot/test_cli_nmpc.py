"""``--tracker nmpc`` on the command line: design writes tracker.nmpc, simulate runs it (metrics
and log columns), codegen writes its C; a design without it is refused in one line."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from chairpilot.cli import main
from chairpilot.runtime.artefact import dump_artefact, load_design

pytest.importorskip("casadi")

ROOT = Path(__file__).resolve().parents[2]
TRAINED = ROOT / "tests" / "data" / "drive" / "trained_design.json"


@pytest.fixture(scope="module")
def nmpc_design():
    """The stored trained design with its NMPC parameters (fitted once for the module)."""
    from chairpilot.design.control.nmpc import nmpc_params, with_nmpc

    d = load_design(TRAINED)
    return with_nmpc(d, nmpc_params(d, controller="nn"))


@pytest.fixture
def nmpc_design_file(tmp_path, nmpc_design) -> Path:
    design = tmp_path / "d.json"
    dump_artefact(design, nmpc_design.to_dict())
    return design


def test_design_tracker_nmpc_writes_the_section(tmp_path, monkeypatch):
    """The two commands derive the same record (one call, the same arguments): it is derived
    once, and only ``--tracker nmpc`` adds the section to it."""
    from chairpilot.design.derivation import export

    derive, calls, records = export.design_record, [], {}

    def derive_once(model, **kw):
        key = (model.sha256, tuple(sorted(kw.items())))
        calls.append(key)
        if key not in records:
            records[key] = derive(model, **kw)
        return records[key]

    monkeypatch.setattr(export, "design_record", derive_once)
    out = tmp_path / "d.json"
    assert main(["design", "--quiet", "--tracker", "nmpc", "--out", str(out)]) == 0
    d = load_design(out)
    p = d.tracker.nmpc
    assert p is not None and p.horizon >= 20 and p.ts == d.ts
    assert p.limits.v_max == d.limits.v_max and p.lag_v.fit_rms < 0.1
    assert d.tracker.kx > 0  # Kanayama's gains stay: the fallback
    plain = tmp_path / "plain.json"
    assert main(["design", "--quiet", "--out", str(plain)]) == 0
    assert load_design(plain).tracker.nmpc is None
    assert len(calls) == 2 and len(records) == 1


@pytest.mark.parametrize("command", [
    ["simulate", "--path", "door", "--tracker", "nmpc"],
    ["codegen", "--tracker", "nmpc"]])
def test_a_design_without_nmpc_is_refused_in_one_line(tmp_path, capsys, command):
    out = tmp_path / ("c" if command[0] == "codegen" else "m.json")
    rc = main([command[0], "--design", str(TRAINED), *command[1:], "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "tracker.nmpc: missing" in err[0] and "design --tracker nmpc" in err[0]
    assert not (tmp_path / "m.json").exists()


def test_simulate_with_nmpc_reports_its_metrics_and_logs_its_columns(tmp_path, capsys,
                                                                    nmpc_design_file):
    design = nmpc_design_file
    out, log = tmp_path / "m.json", tmp_path / "log.csv"
    assert main(["simulate", "--design", str(design), "--path", "door", "--tracker", "nmpc",
                 "--log", str(log), "--out", str(out)]) == 0
    m = json.loads(out.read_text())
    assert m["tracker"] == "nmpc" and m["tracker_fallbacks"] == 0
    assert m["tracker_solve_ms_median"] > 0 and m["tracker_solve_ms_max"] >= \
        m["tracker_solve_ms_median"] and m["tracker_over_budget"] >= 0
    with log.open() as f:
        rows = list(csv.DictReader(f))
    assert {"tracker_fallback", "tracker_solve_ms"} <= set(rows[0])
    assert any(float(r["tracker_solve_ms"]) > 0 for r in rows)
    assert all(r["tracker_fallback"] in ("0", "False", "false") for r in rows)
    # Kanayama (the default) reports no solves
    k_out = tmp_path / "k.json"
    assert main(["simulate", "--design", str(design), "--path", "door",
                 "--out", str(k_out)]) == 0
    k = json.loads(k_out.read_text())
    assert k["tracker"] == "kanayama" and k["tracker_solve_ms_median"] is None
    assert m["max_cross_track_m"] < k["max_cross_track_m"]


@pytest.mark.skipif(shutil.which("cc") is None and shutil.which("gcc") is None,
                    reason="no C compiler")
def test_codegen_tracker_nmpc_writes_sources_manifest_and_vectors(tmp_path, capsys,
                                                                 nmpc_design_file):
    design = nmpc_design_file
    out = tmp_path / "nmpc"
    assert main(["codegen", "--design", str(design), "--tracker", "nmpc", "--vectors", "5",
                 "--out", str(out)]) == 0
    assert "horizon 20" in capsys.readouterr().out
    names = {p.name for p in out.iterdir()}
    assert {"chairpilot_nmpc.c", "chairpilot_nmpc.h", "nmpc_api.c", "chairpilot_nmpc.json",
            "nmpc_vectors.npz"} <= names
    manifest = json.loads((out / "chairpilot_nmpc.json").read_text())
    assert manifest["n_vectors"] == 5 and manifest["horizon"] == 20


def test_the_world_file_gives_the_nmpc_its_obstacles(nmpc_design):
    """``--world W.toml`` with ``--tracker nmpc``: the tracker gets the world's obstacles (the
    numpy engine here; the C engine is given the same); without it, none."""
    from argparse import Namespace

    from chairpilot.workflow.drive import _tracker

    design = nmpc_design
    world = ROOT / "tests" / "data" / "worlds" / "door.toml"
    args = Namespace(tracker="nmpc", engine="python", world=str(world))
    tracker = _tracker(args, design, realtime=False)
    assert tracker.obstacles is not None and tracker.obstacles.vertices.shape[0] == 2
    assert tracker.obstacles.vertices[0, 0] == pytest.approx([6.0, -4.0])
    args = Namespace(tracker="nmpc", engine="python", world=None)
    assert _tracker(args, design, realtime=False).obstacles is None
