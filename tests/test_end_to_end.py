"""End to end with the real command line: design -> (train) -> export -> runtime -> simulated
chair -> metrics; the calibration story; the door task over the plant family.

Default tests use ``chairpilot design`` (a few seconds) and, instead of the minute-long
``chairpilot train``, graft the small hand-tuned PID/NN sections of tests/data/sim onto the
exported design (so the runtime loads a real export). The ``slow`` tests run ``chairpilot
train`` and check the path-following targets on the trained design.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import dump_artefact, load_design

ROOT = Path(__file__).resolve().parents[1]
MINIMAL = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
PAPER_TOML = ROOT / "runtime" / "data" / "paper.toml"
GEOMETRY_37 = {"d_right": 0.349734, "d_left": 0.350266, "wheelbase": 0.528661}


def cli(*args, timeout: float = 600.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "chairpilot.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=ROOT, timeout=timeout)


def ok(p: subprocess.CompletedProcess) -> subprocess.CompletedProcess:
    assert p.returncode == 0, p.stderr[-2000:]
    return p


def simulate(design, path, controller, out, *extra) -> dict:
    ok(cli("simulate", "--design", design, "--path", path, "--controller", controller,
           "--out", out, *extra))
    return json.loads(Path(out).read_text())


def simulate_any(design, path, controller, out, *extra) -> dict:
    """A run that may fail: exit 0 exactly when it completed, else 1 with one line on stderr;
    the metrics are written either way."""
    p = cli("simulate", "--design", design, "--path", path, "--controller", controller,
            "--out", out, *extra)
    m = json.loads(Path(out).read_text())
    assert p.returncode == (0 if m["completed"] else 1), p.stderr[-2000:]
    if not m["completed"]:
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("chairpilot simulate: failed: "), lines
    return m


@pytest.fixture(scope="module")
def true_chair_37(tmp_path_factory) -> Path:
    """A model file of the true chair: the paper's plant with the calibrated geometry (3.7)."""
    text = PAPER_TOML.read_text()
    for key, val in GEOMETRY_37.items():
        lines = [ln for ln in text.splitlines() if ln.startswith(f"{key} =")]
        assert len(lines) == 1, key
        text = text.replace(lines[0], f"{key} = {val}")
    p = tmp_path_factory.mktemp("true") / "true37.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def exported(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("design")
    out = d / "design.json"
    ok(cli("design", "--out", out, "--quiet"))
    return out


def _with_test_gains(design: Path, out: Path) -> Path:
    doc = json.loads(design.read_text())
    test = json.loads(MINIMAL.read_text())
    doc["pid"], doc["nn"] = test["pid"], test["nn"]
    doc["provenance"] = dict(doc["provenance"], training="test gains of tests/data/sim")
    dump_artefact(out, doc)
    return out


def test_design_export_runtime_simulated_chair_metrics(exported, tmp_path):
    ok(cli("check", exported))
    # the exported design has no trained controllers yet: refused with the hint
    p = cli("simulate", "--design", exported, "--path", "square", "--controller", "pid",
            "--out", tmp_path / "m.json")
    assert p.returncode == 2 and "chairpilot train" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not (tmp_path / "m.json").exists()
    design = _with_test_gains(exported, tmp_path / "design_gains.json")
    assert load_design(design).compensator.A.shape[0] > 0  # the real dynamic compensator
    m = simulate(design, "square", "pid", tmp_path / "square.json")
    assert m["completed"] is True and m["max_cross_track_m"] < 0.08
    assert m["final_position_error_m"] < 0.05
    m = simulate(design, "door", "nn", tmp_path / "door.json")
    assert m["completed"] is True and m["min_door_clearance_m"] >= 0.08


def test_calibration_brings_the_true_chair_back_onto_the_square(true_chair_37, tmp_path):
    runs = tmp_path / "runs.csv"
    ok(cli("bsp", "--plant", true_chair_37, "--out", runs))
    design = tmp_path / "design.json"
    shutil.copy(MINIMAL, design)
    ok(cli("calibrate", "--runs", runs, "--design", design, "--out", tmp_path / "cal.json"))
    g = load_design(design).geometry
    assert g.wheelbase == pytest.approx(GEOMETRY_37["wheelbase"], abs=1e-3)
    before = simulate_any(MINIMAL, "square", "pid", tmp_path / "before.json", "--plant",
                          true_chair_37)
    after = simulate(design, "square", "pid", tmp_path / "after.json", "--plant",
                     true_chair_37)
    # the nominal geometry (3.6) misreads every turn by 4 %: far off the square
    assert before["max_cross_track_m"] > 0.3 and before["completed"] is False
    assert after["max_cross_track_m"] <= 0.05 and after["completed"] is True
    # the same through --calibration instead of the updated design
    flag = simulate(MINIMAL, "square", "pid", tmp_path / "flag.json", "--plant", true_chair_37,
                    "--calibration", tmp_path / "cal.json")
    assert flag["max_cross_track_m"] == pytest.approx(after["max_cross_track_m"], abs=1e-9)


def _door_on_corners(design_path: Path, n: int, controllers=("nn", "pid"), seed: int = 0):
    from chairpilot.simulation.family import design_family
    from chairpilot.simulation.harness import sim_chair_for, simulate_run
    from chairpilot.runtime.trajectory import door_trajectory

    design = load_design(design_path)
    fam = design_family(design)
    xs = fam.corner_parameters()
    pick = np.random.default_rng(seed).choice(len(xs), size=n, replace=False)
    traj = door_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    out = {}
    for c in controllers:
        out[c] = [simulate_run(design, traj, controller=c,
                               chair=sim_chair_for(design, family=xs[i])).metrics for i in pick]
    return out


def test_door_clearance_on_seeded_corner_plants():
    res = _door_on_corners(MINIMAL, 3)
    for c, ms in res.items():
        assert all(m["completed"] for m in ms), c
        assert min(m["min_door_clearance_m"] for m in ms) >= 0.08, c


# --------------------------------------------------------------------------- slow: trained


@pytest.fixture(scope="module")
def trained(stored_trained_design_path, tmp_path_factory) -> Path:
    """``chairpilot design`` + ``chairpilot train`` at their defaults, stored (made by
    tests/data/designs/make.py; training itself runs in the slow tests of ``chairpilot train``)."""
    out = tmp_path_factory.mktemp("trained") / "trained.json"
    shutil.copy(stored_trained_design_path, out)
    return out


def test_trained_pipeline(trained, tmp_path):
    for c in ("nn", "pid"):
        sq = simulate(trained, "square", c, tmp_path / f"sq_{c}.json")
        door = simulate(trained, "door", c, tmp_path / f"door_{c}.json")
        assert sq["completed"] and door["completed"], c
        # a stop never reverses (S13) and the reference speed is led by the drive loops' lag:
        # the chair comes to rest at the end (measured 0.2-0.6 cm; 6.4-7.5 cm without the lead)
        assert sq["final_position_error_m"] < 0.02 and door["final_position_error_m"] < 0.02
        assert door["min_door_clearance_m"] >= 0.08, c


@pytest.mark.parametrize("controller", ["nn", "pid"])
def test_trained_square_within_2cm(trained, tmp_path, controller):
    m = simulate(trained, "square", controller, tmp_path / "sq.json")
    assert m["max_cross_track_m"] <= 0.02


@pytest.mark.slow
def test_trained_door_every_corner_plant(trained):
    """All 4096 corners with the batched engine (exact odometry, no supervisor); the tightest
    corners and a seeded subset again through the full loop over the simulated chair.

    Every corner chair comes to rest at its goal: within the goal tolerance, as ``completed``
    has it. A stop never reverses (S13), so a corner whose drive loops lag more than the
    nominal chair's (the tracker's lead is measured on the nominal plant) stops past the end
    of the path and stays there: measured on the stored trained design, the worst corners'
    PID loops lag 0.60 s against the nominal 0.34 s, and they stand 5.64 cm past the end
    (NN 3.93 cm) -- the full loop on the worst (1979) the same, 5.66 cm. (Before the batched
    engine ended a path as the loop does, those chairs backed up to their goal at up to
    34 mm/s, and the largest final error was 3.6 cm.)"""
    from chairpilot.runtime.metrics import GOAL_TOLERANCE
    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import design_family
    from chairpilot.simulation.harness import sim_chair_for, simulate_run
    from chairpilot.runtime.trajectory import door_trajectory

    design = load_design(trained)
    fam = design_family(design)
    xs = fam.corner_parameters()
    assert len(xs) == 4096
    plants = [fam.plant_at(x) for x in xs]
    traj = door_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    for c in ("nn", "pid"):
        m = simulate_batch(design, plants, traj, controller=c, record_every=2).metrics
        clearance = m["min_door_clearance_m"]
        assert np.min(clearance) >= 0.08, c
        # at rest at the goal (the batch has no supervisor stop, but the loop's end of a path)
        assert np.all(m["completed"]), c
        assert np.max(m["final_position_error_m"]) <= GOAL_TOLERANCE, c
        print(f"\n{c}: largest final position error "
              f"{100 * np.max(m['final_position_error_m']):.2f} cm")
        for i in np.argsort(clearance)[:3]:
            full = simulate_run(design, traj, controller=c,
                                chair=sim_chair_for(design, family=xs[i])).metrics
            assert full["completed"] and full["min_door_clearance_m"] >= 0.08, (c, i)
    res = _door_on_corners(trained, 8, seed=1)
    for c, ms in res.items():
        assert all(m["completed"] for m in ms), c
        assert min(m["min_door_clearance_m"] for m in ms) >= 0.08, c


@pytest.mark.slow
def test_trained_calibration_within_5cm(trained, true_chair_37, tmp_path):
    runs = tmp_path / "runs.csv"
    ok(cli("bsp", "--plant", true_chair_37, "--out", runs))
    design = tmp_path / "design.json"
    shutil.copy(trained, design)
    ok(cli("calibrate", "--runs", runs, "--design", design, "--out", tmp_path / "cal.json"))
    for c in ("nn", "pid"):
        before = simulate_any(trained, "square", c, tmp_path / "b.json", "--plant",
                              true_chair_37)
        after = simulate(design, "square", c, tmp_path / "a.json", "--plant", true_chair_37)
        assert before["max_cross_track_m"] > 0.3
        assert after["max_cross_track_m"] <= 0.05 and after["completed"], c
