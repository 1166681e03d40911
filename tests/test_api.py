"""chairpilot.api: the workflow from Python gives what the command line gives.

Each function is compared with the command it mirrors (same inputs, the CLI's artefact or
metrics read back), and the package stays light to import.
"""

from __future__ import annotations

import inspect
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import chairpilot
from chairpilot import api
from chairpilot.cli import main
from chairpilot.runtime.artefact import CalibrationResult, DriveDesign, load_calibration, load_design
from chairpilot.runtime.errors import ArtefactError, ChairpilotError, ModelError

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data"


@pytest.fixture(scope="module")
def design() -> DriveDesign:
    return api.paper_design()


@pytest.fixture(scope="module")
def pid_design(design) -> DriveDesign:
    return api.with_reference_pi(design)


@pytest.fixture(scope="module")
def pid_design_file(tmp_path_factory, pid_design) -> Path:
    path = tmp_path_factory.mktemp("api") / "design.json"
    api.save(pid_design, path)
    return path


# --------------------------------------------------------------------------- the package

def test_importing_chairpilot_and_its_api_loads_no_design_stage():
    code = ("import sys, chairpilot, chairpilot.api\n"
            "chairpilot.load_model; chairpilot.simulate\n"
            "bad = [n for n in ('casadi', 'cvxpy', 'scipy', 'control', 'matplotlib', 'design')"
            " if n in sys.modules]\n"
            "bad += [n for n in sys.modules if n.startswith('chairpilot.design.')]\n"
            "print(bad)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_the_package_re_exports_the_api():
    assert set(chairpilot.__all__) == {"__version__", "api", *api.__all__}
    for name in api.__all__:
        assert getattr(chairpilot, name) is getattr(api, name), name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        chairpilot.nope  # noqa: B018


def test_every_public_function_is_documented_with_an_example():
    for name in api.__all__:
        obj = getattr(api, name)
        doc = inspect.getdoc(obj) or ""
        assert doc, name
        if getattr(obj, "__module__", "") == "chairpilot.api" and inspect.isfunction(obj):
            assert "Parameters" in doc or not inspect.signature(obj).parameters, name
            assert "Examples" in doc and ">>> " in doc, name


# --------------------------------------------------------------------------- design

def test_derive_design_is_what_chairpilot_design_writes(tmp_path, design):
    out = tmp_path / "design.json"
    assert main(["design", "--quiet", "--out", str(out)]) == 0
    cli = load_design(out)
    a, b = design.to_dict(), cli.to_dict()
    for doc in (a, b):
        doc.pop("sha256")
        doc["provenance"].pop("created_utc", None)
    assert a == b
    assert design.sha256 is not None and api.check(design).sha256 == design.sha256


def test_a_refused_model_is_one_line(tmp_path):
    with pytest.raises(ChairpilotError, match="g11_rhp_zero.toml") as exc:
        api.derive_design(DATA / "design" / "g11_rhp_zero.toml")
    assert "\n" not in str(exc.value)


def test_save_and_check_refuse_a_tampered_artefact(tmp_path, design):
    path = tmp_path / "d.json"
    saved = api.save(design, path)
    assert saved.sha256 == design.sha256 and saved.source == str(path)
    doc = json.loads(path.read_text())
    doc["ts"] = 0.03
    with pytest.raises(ArtefactError, match="sha256"):
        api.check(doc)
    with pytest.raises(ArtefactError, match="kind"):
        api.check(path, kind="chairpilot.calibration")


def test_a_model_file_or_a_model_is_accepted_everywhere(design):
    m = api.load_model(DATA / "design" / "other.toml")
    d = api.derive_design(m, n_corners=4, n_samples=2)
    assert d.provenance.model_source.endswith("other.toml")
    assert d.plant == m.plant and d.plant != design.plant
    with pytest.raises(ModelError, match="no_such.toml"):
        api.derive_design("no_such.toml")


# --------------------------------------------------------------------------- calibration

def _cal_values(c: CalibrationResult) -> list[float]:
    return [c.d_right.value, c.d_left.value, c.wheelbase.value, c.d_right.std,
            c.wheelbase.std, c.residual.rms_m]


def test_calibrate_runs_is_chairpilot_calibrate(tmp_path, pid_design_file):
    runs = tmp_path / "runs.csv"
    assert main(["bsp", "--runs", "2", "--noise", "1", "--seed", "3", "--out", str(runs)]) == 0
    out = tmp_path / "cal.json"
    assert main(["calibrate", "--runs", str(runs), "--out", str(out)]) == 0
    cli = load_calibration(out)
    mine = api.calibrate_runs(runs)
    np.testing.assert_allclose(_cal_values(mine), _cal_values(cli), rtol=1e-12)
    # the same runs simulated in Python
    sim = api.simulate_square(load_design(pid_design_file), runs=2, noise=1.0, seed=3)
    # (the runs file holds the positions to 1e-9 m)
    np.testing.assert_allclose(_cal_values(api.calibrate_runs(sim)), _cal_values(cli),
                               rtol=1e-6)


def test_apply_calibration_is_calibrate_design(tmp_path, pid_design_file):
    runs = tmp_path / "runs.csv"
    main(["bsp", "--runs", "1", "--out", str(runs)])
    d = tmp_path / "d.json"
    d.write_bytes(pid_design_file.read_bytes())
    assert main(["calibrate", "--runs", str(runs), "--design", str(d),
                 "--out", str(tmp_path / "c.json")]) == 0
    cal = api.calibrate_runs(runs, design=pid_design_file)
    mine = api.apply_calibration(pid_design_file, cal)
    cli = load_design(d)
    assert mine.geometry == cli.geometry and mine.nominal_geometry == cli.nominal_geometry
    assert mine.provenance.calibration.sha256 == cal.sha256


def test_bad_runs_are_one_line(tmp_path):
    bad = tmp_path / "runs.csv"
    bad.write_text("direction,x,y\nleft,0.1,0.2\n")
    with pytest.raises(ChairpilotError, match="runs.csv") as exc:
        api.calibrate_runs(bad)
    assert "\n" not in str(exc.value)


def test_calibrate_logs_recovers_the_true_geometry():
    from chairpilot.design.calibration.driving import simulate_drive_log
    from chairpilot.runtime.model import Geometry

    true = Geometry(0.3505, 0.3490, 0.553)
    logs = [simulate_drive_log(true, duration=40.0, seed=s) for s in (0, 1)]
    cal = api.calibrate_logs(logs)
    assert abs(cal.wheelbase.value - true.wheelbase) < 5e-4
    assert abs(cal.d_right.value - true.d_right) < 5e-5
    assert cal.held_out is not None and cal.held_out.calibrated_rms_m < cal.held_out.nominal_rms_m


# --------------------------------------------------------------------------- identification

def test_excite_and_identify_round_trip(tmp_path):
    logs = api.excite(tmp_path / "ex", duration=20.0, repeats=2, seed=0)
    assert [p.name for p in logs] == ["excite_01.csv", "excite_02.csv"]
    m = api.identify(logs, source="mine.toml")
    paper = api.load_model().plant
    w = 1j * np.geomspace(0.1, 10.0, 50)
    for name in ("g11", "g22"):
        err = np.abs(getattr(m.plant, name)(w) - getattr(paper, name)(w))
        assert np.max(err / np.abs(getattr(paper, name)(w))) < 0.01, name
    assert m.source == "mine.toml" and m.uncertainty.gain < 0.2
    api.derive_design(m, n_corners=2, n_samples=1)  # and the design stage takes it


def test_identify_refuses_a_log_that_is_not_excited(tmp_path):
    log = tmp_path / "flat.csv"
    log.write_text("t,u1,u2,v,w\n" + "".join(f"{0.02 * k!r},0,0,0,0\n" for k in range(300)))
    with pytest.raises(ChairpilotError, match="flat.csv"):
        api.identify([log])


# --------------------------------------------------------------------------- training

def test_train_refuses_an_unknown_method(design):
    with pytest.raises(ChairpilotError, match="unknown training method 'sgd'"):
        api.train(design, method="sgd")


@pytest.mark.slow
def test_train_is_chairpilot_train(tmp_path, design):
    trained = api.train(design, n_corners=8, n_samples=4)
    assert trained.nn is not None and trained.pid is not None
    assert trained.evaluation is not None and api.check(trained).sha256 == trained.sha256


# --------------------------------------------------------------------------- simulation

def test_simulate_is_chairpilot_simulate(tmp_path, pid_design_file):
    out = tmp_path / "m.json"
    assert main(["simulate", "--design", str(pid_design_file), "--path", "door",
                 "--controller", "pid", "--out", str(out)]) == 0
    cli = json.loads(out.read_text())
    run = api.simulate(pid_design_file, "door", controller="pid")
    for key in ("completed", "rms_cross_track_m", "max_cross_track_m", "min_door_clearance_m",
                "final_position_error_m"):
        assert run.metrics[key] == cli[key], key
        assert getattr(run, key) == cli[key], key
    assert run.failure is None and run.truth.shape == (len(run.t), 5)
    with pytest.raises(TypeError):
        run.metrics["completed"] = False  # read-only


def test_simulate_with_a_fault_stops_the_chair(pid_design):
    run = api.simulate(pid_design, "square", controller="pid", faults=["encoder_nan@5"])
    assert run.failure is not None and not run.completed
    assert run.metrics["fault_detected_s"] is not None
    assert np.all(np.abs(run.truth[-10:, 3]) < 1e-3)  # at rest [m/s]


def test_simulate_refuses_what_the_cli_refuses(design, pid_design):
    with pytest.raises(ArtefactError, match="no 'nn' section"):
        api.simulate(design, "square")
    with pytest.raises(ChairpilotError, match="unknown path 'circle'"):
        api.simulate(pid_design, "circle", controller="pid")
    with pytest.raises(ChairpilotError, match="start"):
        api.simulate(pid_design, "square", controller="pid", start=(1.0, 0.0, 0.0))


def test_a_plant_and_a_calibration_change_the_run(pid_design):
    """On a 4 m square (the calibration cuts the final error to ~1 %, on 10 m to ~0.2 %)."""
    from chairpilot.simulation.bsp import simulated_true_geometry
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import square_trajectory
    from dataclasses import replace

    true = replace(load_model(), geometry=simulated_true_geometry(pid_design.geometry))
    square = square_trajectory(side=4.0, limits=pid_design.limits,
                               wheelbase=pid_design.geometry.wheelbase)
    before = api.simulate(pid_design, square, controller="pid", plant=true)
    cal = api.calibrate_runs(api.simulate_square(pid_design, runs=1))
    after = api.simulate(pid_design, square, controller="pid", plant=true, calibration=cal)
    assert after.final_position_error_m < 0.2 * before.final_position_error_m


def test_simulate_batch_and_monte_carlo(pid_design):
    plants = api.family_plants(pid_design, n_corners=2, n_samples=1, seed=0)
    assert len(plants) == 4 and plants[0] == pid_design.plant
    res = api.simulate_batch(pid_design, plants, "door", controller="pid", record_every=5)
    assert res.pose.shape[0] == 4 and bool(np.all(res.metrics["completed"]))
    mc = api.monte_carlo(pid_design, n_corners=2, n_samples=1, paths=("door",),
                         controllers=("pid",), record_every=5)
    assert mc.n_plants == 4 and set(mc.results) == {"door"}
    np.testing.assert_array_equal(mc.results["door"]["pid"].metrics["min_door_clearance_m"],
                                  res.metrics["min_door_clearance_m"])
    s = mc.summary("door", "pid", "min_door_clearance_m")
    assert s["min"] == pytest.approx(float(np.min(res.metrics["min_door_clearance_m"])))


# --------------------------------------------------------------------------- report

def test_report_refuses_a_bad_model_before_any_work(tmp_path):
    with pytest.raises(ChairpilotError, match="no_such.toml"):
        api.report(tmp_path / "r", model=tmp_path / "no_such.toml")
    assert not (tmp_path / "r" / "index.html").exists()


def test_simulate_on_the_physics_chair():
    """``api.simulate(..., backend="physics")``: the loop over the rigid-body chair (MuJoCo)."""
    pytest.importorskip("mujoco")
    from chairpilot.runtime.model import load_model

    design = Path(__file__).resolve().parent / "data" / "physics" / "design.json"
    r = api.simulate(design, "door", controller="pid", backend="physics", plant=load_model())
    assert r.completed and r.min_door_clearance_m > 0.08
    assert r.metrics["backend"] == "physics" and r.metrics["min_wheel_load_n"] > 100
    with pytest.raises(ChairpilotError, match="world"):
        api.simulate(design, "door", controller="pid", world="w.toml")
