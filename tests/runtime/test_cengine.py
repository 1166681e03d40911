"""chairpilot.runtime.cengine: the compiled step's manifest, build cache, state layout and the loop with
``engine=`` (the generated C) against the Python kernels."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from loop_fixtures import minimal_design_doc  # tests/runtime is on sys.path
from chairpilot.runtime import cengine
from chairpilot.runtime.artefact import dump_artefact
from chairpilot.runtime.drive import drive_coeffs, drive_init, drive_step

CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler (cc, gcc, clang) on the PATH")


def _doc(model) -> dict:
    doc = minimal_design_doc(model)
    K = np.array(doc["compensator"]["D"])
    doc["compensator"] = {"method": "tustin", "A": [[0.9, 0.05], [0.0, 0.8]],
                          "B": [[0.1, 0.0], [0.02, 0.1]], "C": [[0.3, 0.1], [0.05, 0.2]],
                          "D": K.tolist()}
    return doc


@pytest.fixture(scope="module")
def design(paper_model, tmp_path_factory):
    return dump_artefact(tmp_path_factory.mktemp("ce") / "design.json", _doc(paper_model))


@pytest.fixture(scope="module")
def sources(design, tmp_path_factory):
    codegen = pytest.importorskip("chairpilot.design.codegen.drive_step")
    d = tmp_path_factory.mktemp("src")
    codegen.generate(design, "nn", d, n_vectors=20)
    return d


def test_drive_state_round_trips_through_the_flat_layout(design):
    coeffs = drive_coeffs(design, "nn")
    lay = cengine.drive_layout(coeffs)
    st = drive_init(coeffs)
    for k in range(30):  # a state with non-trivial weights, gradients and filters
        _, st = drive_step(coeffs, st, np.array([0.5, 0.2 * np.sin(k)]),
                           np.array([0.1 * k / 30, 0.0]))
    x = cengine.drive_state_vector(lay, st)
    assert x.shape == (lay.size,)
    back = cengine.drive_state_from_vector(lay, x)
    np.testing.assert_array_equal(cengine.drive_state_vector(lay, back), x)
    u1, s1 = drive_step(coeffs, st, np.array([0.3, 0.1]), np.array([0.2, 0.0]))
    u2, s2 = drive_step(coeffs, back, np.array([0.3, 0.1]), np.array([0.2, 0.0]))
    np.testing.assert_array_equal(u1, u2)
    np.testing.assert_array_equal(cengine.drive_state_vector(lay, s1),
                                  cengine.drive_state_vector(lay, s2))


def test_manifest_refuses_an_edited_source_and_other_files(sources, tmp_path):
    d = tmp_path / "s"
    shutil.copytree(sources, d)
    cengine.read_manifest(d)  # the generated directory validates
    with (d / "chairpilot_step.c").open("a") as f:
        f.write("/* edited */\n")
    with pytest.raises(cengine.CEngineError, match="chairpilot_step.c: sha256"):
        cengine.read_manifest(d)
    with pytest.raises(cengine.CEngineError, match="no chairpilot_codegen.json"):
        cengine.read_manifest(tmp_path)
    m = json.loads((sources / cengine.MANIFEST_NAME).read_text())
    (tmp_path / cengine.MANIFEST_NAME).write_text(json.dumps({**m, "kind": "other"}))
    with pytest.raises(cengine.CEngineError, match="kind"):
        cengine.read_manifest(tmp_path)


def test_no_compiler_is_one_clear_line(sources, tmp_path, monkeypatch):
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(cengine.CEngineError, match="no C compiler found") as e:
        cengine.load_engine(sources, cache=tmp_path / "cache")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "cache").exists()


@needs_cc
def test_build_is_cached_by_the_sources(sources, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    lib = cengine.build_library(cengine.read_manifest(sources))
    assert lib.is_file() and str(lib).startswith(str(tmp_path / "chairpilot" / "cengine"))
    mtime = lib.stat().st_mtime_ns
    assert cengine.build_library(cengine.read_manifest(sources)) == lib
    assert lib.stat().st_mtime_ns == mtime
    assert not [p for p in lib.parent.iterdir() if p.name.startswith(".build-")]


@needs_cc
def test_engine_refuses_another_controller_or_options(design, sources, tmp_path):
    eng = cengine.load_engine(sources, cache=tmp_path)
    eng.check(design, drive_coeffs(design, "nn"))
    with pytest.raises(cengine.CEngineError, match="controller"):
        eng.check(design, drive_coeffs(design, "pid"))
    with pytest.raises(cengine.CEngineError, match="fingerprint"):
        eng.check(design, drive_coeffs(design, "nn", learning_rate=0.5))


@needs_cc
def test_loop_with_the_c_engine_follows_the_python_loop(paper_model, design, sources, tmp_path):
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.loop import make_loop_config, run_loop
    from chairpilot.runtime.trajectory import waypoint_trajectory
    from chairpilot.simulation.sim_chair import SimChair

    traj = waypoint_trajectory([(0.0, 0.0), (3.0, 0.0), (3.0, 2.0)], limits=paper_model.limits,
                               speed=0.6, wheelbase=paper_model.geometry.wheelbase,
                               name="bend")
    eng = cengine.load_engine(sources, cache=tmp_path)
    res = {}
    for name, engine in (("python", None), ("c", eng)):
        cfg = make_loop_config(design, traj, controller="nn", engine=engine)
        chair = SimChair.from_model(paper_model, seed=0)
        res[name] = run_loop(chair, cfg, clock=SimClock(cfg.ts))
    a, b = res["python"], res["c"]
    assert a.events.completed and b.events.completed and a.steps == b.steps
    ua = np.array([[r.u1, r.u2, r.x, r.y] for r in a.records])
    ub = np.array([[r.u1, r.u2, r.x, r.y] for r in b.records])
    scale = np.max(np.abs(ua), axis=0)
    assert np.max(np.abs(ua - ub) / scale) < 1e-9


def test_cengine_imports_no_heavy_library():
    code = ("import sys, chairpilot.runtime.cengine; bad = [m for m in ('casadi', 'scipy', 'control', "
            "'cvxpy', 'matplotlib', 'serial', 'chairpilot.design') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]"
