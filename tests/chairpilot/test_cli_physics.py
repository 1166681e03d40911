"""``--backend physics`` on the command line: simulate (with a world), run, excite -> identify ->
design on the physics chair, one line for bad input, and the missing extra named."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from chairpilot import cli

pytest.importorskip("mujoco")

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
COURSE = ROOT / "tests" / "data" / "worlds" / "ramp_course.toml"


def _main(capsys, *args):
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _line(tmp_path, rows: str) -> Path:
    p = tmp_path / "path.csv"
    p.write_text("x,y\n" + rows)
    return p


def test_simulate_on_the_physics_chair_reports_its_physics(tmp_path, capsys):
    out = tmp_path / "m.json"
    code, stdout, err = _main(capsys, "simulate", "--design", DESIGN, "--controller", "pid",
                              "--path", _line(tmp_path, "0,0\n3,0\n"), "--backend", "physics",
                              "--out", out)
    assert code == 0, err
    m = json.loads(out.read_text())
    assert m["backend"] == "physics" and m["completed"] is True
    assert m["ground_truth"] is True and m["max_cross_track_m"] < 0.05
    assert 0 <= m["max_slip_mps"] < 0.05 and m["max_pitch_deg"] < 1.0
    assert m["min_wheel_load_n"] > 100 and m["device_trips"] == 0


def test_simulate_over_a_threshold_in_a_world_file(tmp_path, capsys):
    """The ramp course's 1.5 cm threshold at x = 6 m, taken beside the ramp (y = -1.5 m)."""
    world = tmp_path / "w.toml"
    world.write_text(COURSE.read_text().replace("y0 = -0.6", "y0 = -2.0"))
    out = tmp_path / "m.json"
    code, _, err = _main(capsys, "simulate", "--design", DESIGN, "--controller", "pid",
                         "--path", _line(tmp_path, "4.5,-1.5\n7.5,-1.5\n"), "--backend",
                         "physics", "--world", world, "--out", out)
    assert code == 0, err
    m = json.loads(out.read_text())
    assert m["completed"] is True and m["world"] == str(world)
    assert m["max_pitch_deg"] > 0.5  # it went over the bump


@pytest.mark.slow  # wall-clock real time (a loaded machine may overrun: the S5 fallback, a warning)
def test_run_on_the_physics_chair_in_real_time(tmp_path, capsys):
    """``run --backend physics``: the loop at real time against the physics chair, ground
    truth from the physics (measured at load 18: the 4 s short path in 16 s of wall time, the
    reduced-speed fallback after 117 overruns, completed)."""
    import time

    out = tmp_path / "m.json"
    t0 = time.monotonic()
    code, _, err = _main(capsys, "run", "--design", DESIGN, "--backend", "physics",
                         "--controller", "pid", "--path",
                         ROOT / "tests" / "data" / "hw_io" / "short_path.csv", "--out", out)
    wall = time.monotonic() - t0
    assert code == 0, err
    m = json.loads(out.read_text())
    assert m["backend"] == "physics" and m["completed"] and m["ground_truth"] is True
    assert wall >= 0.9 * m["duration_s"]  # real time: the loop waited for its periods


@pytest.mark.parametrize("args, words", [
    (["simulate", "--world", "/no/such.toml"], "no such world file"),
    (["simulate", "--backend", "physics", "--world", "/no/such.toml"], "no such world file"),
    (["run", "--backend", "serial", "--port", "/dev/null", "--world", "W"], "--world"),
])
def test_bad_physics_options_are_one_line(tmp_path, capsys, args, words):
    code, _, err = _main(capsys, *args[:1], "--design", DESIGN, "--path", "square",
                         "--out", tmp_path / "m.json", *args[1:])
    assert code == 2
    assert words in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_excite_identify_design_on_the_physics_chair(tmp_path, capsys):
    """A chair identified on physics: a model file design accepts, with the DC gain of the
    physics chair's inputs within 15 % of the plant it was built from (measured: 13 % and 14 %
    low -- the two-pole fit of a chair that is not linear; its steady state in a straight line
    is the plant's, see test_drives_a_straight_line_at_the_dc_gain_speed)."""
    pytest.importorskip("casadi")
    logs = tmp_path / "logs"
    code, _, err = _main(capsys, "excite", "--backend", "physics", "--duration", "30",
                         "--repeats", "2", "--out", logs)
    assert code == 0, err
    summary = json.loads((logs / "excite.json").read_text())
    assert summary["backend"] == "physics"
    model = tmp_path / "phys.toml"
    code, _, err = _main(capsys, "identify", "--logs", logs / "excite_01.csv", "--validate",
                         logs / "excite_02.csv", "--out", model)
    assert code == 0, err
    from chairpilot.runtime.model import load_model

    m = load_model(model)
    assert m.plant.g11.dcgain() == pytest.approx(1.4, rel=0.15)
    assert m.plant.g22.dcgain() == pytest.approx(1.8, rel=0.15)
    code, _, err = _main(capsys, "design", "--model", model, "--quiet", "--out",
                         tmp_path / "design.json")
    assert code == 0, err


@pytest.mark.slow
def test_identify_design_train_and_track_the_square_on_physics(tmp_path, capsys):
    """The whole workflow on the physics chair: excite -> identify -> design -> train ->
    the square, tracked within 4 cm by both trained controllers on the physics chair it was
    identified on (the paper's model file's). ``train`` accepts the design from the default
    seed: its omega loop's realised jerk is bounded in training (before, every start missed
    the jerk guard at 10.0-11.2 > 10 rad/s^3 and train refused), and the identified model
    file has no [tracker] (identify without --model), so the tracker is designed for the
    chair's comfort-bounded loops (with the paper's gains, written into the file before, the
    family's square was 4.0 / 5.4 cm nn / pid > 3 cm and train refused). Measured: accepted
    (square 0.89 / 1.03 cm family worst, nn / pid); on physics square 1.29 cm (pid),
    1.19 cm (nn)."""
    pytest.importorskip("casadi")
    logs = tmp_path / "logs"
    assert _main(capsys, "excite", "--backend", "physics", "--duration", "60", "--repeats",
                 "2", "--out", logs)[0] == 0
    model = tmp_path / "phys.toml"
    assert _main(capsys, "identify", "--logs", logs / "excite_01.csv", "--validate",
                 logs / "excite_02.csv", "--out", model)[0] == 0
    design = tmp_path / "design.json"
    assert _main(capsys, "design", "--model", model, "--quiet", "--out", design)[0] == 0
    code, _, err = _main(capsys, "train", "--design", design, "--out", design)
    assert code == 0, err
    for controller in ("pid", "nn"):
        out = tmp_path / f"m_{controller}.json"
        code, _, err = _main(capsys, "simulate", "--design", design, "--controller",
                             controller, "--path", "square", "--backend", "physics", "--plant",
                             ROOT / "runtime" / "data" / "paper.toml", "--out", out)
        assert code == 0, err
        m = json.loads(out.read_text())
        print(f"\nsquare on physics ({controller}): max cross-track "
              f"{100 * m['max_cross_track_m']:.2f} cm")
        assert m["completed"] and m["max_cross_track_m"] <= 0.04, controller


@pytest.mark.slow
def test_a_chair_that_is_not_the_papers_is_identified_designed_and_driven_on_physics(
        tmp_path, capsys):
    """The workflow on a physics chair that is not the paper's (tests/data/physics/
    other_chair.toml: its own wheels, track, mass, drives and limits), the model file given to
    identify as the base: train accepts the design, both controllers track the square within
    4 cm and pass the door with 8 cm on the physics chair, and the ramp and threshold legs end
    without rolling back.
    The chair's file has no [tracker]: train designs the tracker and accepts the design
    (family worst square 0.69 / 0.76 cm nn / pid; with the paper's gains in the file, used as
    given, 3.4 / 3.8 cm > 3 cm and refused). Measured on these steps: square 0.98 / 1.05 cm
    (nn / pid), door 13.8 / 13.8 cm, lowest speed on the legs -0.0002 m/s, held 0.18 mm
    (with the paper's gains: 2.89 / 3.17 cm, door 12.9 / 12.8 cm)."""
    pytest.importorskip("casadi")
    chair = ROOT / "tests" / "data" / "physics" / "other_chair.toml"
    logs = tmp_path / "logs"
    assert _main(capsys, "excite", "--backend", "physics", "--plant", chair, "--model", chair,
                 "--duration", "60", "--repeats", "2", "--out", logs)[0] == 0
    model = tmp_path / "phys.toml"
    assert _main(capsys, "identify", "--logs", logs / "excite_01.csv", "--validate",
                 logs / "excite_02.csv", "--model", chair, "--out", model)[0] == 0
    design = tmp_path / "design.json"
    assert _main(capsys, "design", "--model", model, "--quiet", "--out", design)[0] == 0
    code, out, err = _main(capsys, "train", "--design", design, "--out", design)
    assert code == 0, err  # accepted on the tasks
    for c in ("nn", "pid"):
        for path, key, ok in (("square", "max_cross_track_m", lambda x: x <= 0.04),
                              ("door", "min_door_clearance_m", lambda x: x >= 0.08)):
            m_file = tmp_path / f"{c}_{path}.json"
            _main(capsys, "simulate", "--design", design, "--controller", c, "--path", path,
                  "--backend", "physics", "--plant", chair, "--out", m_file)
            m = json.loads(m_file.read_text())
            assert m["completed"] and ok(m[key]), (c, path, m[key])
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.model import load_model
    from chairpilot.simulation.physics.check import physics_check

    legs = physics_check(load_design(design), load_model(chair), tasks=("ramp", "threshold"))
    for task, per in legs.items():
        for c, r in per.items():
            p = r["physics"]
            assert p["completed"], (task, c, p["reasons"])
            assert p["min_speed_mps"] >= -0.005 and p["held_mm"] <= 5.0, (task, c)


def test_without_mujoco_the_physics_backend_names_the_extra(tmp_path):
    code = textwrap.dedent(f"""
        import importlib.abc, sys

        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "mujoco":
                    raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
                return None

        sys.meta_path.insert(0, Block())
        from chairpilot.cli import main
        sys.exit(main(["simulate", "--design", {str(DESIGN)!r}, "--path", "square",
                       "--backend", "physics", "--out", {str(tmp_path / "m.json")!r}]))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'chairpilot[physics]'" in lines[0], p.stderr
    assert not (tmp_path / "m.json").exists()


def test_bsp_on_the_physics_chair_calibrates_its_wheels(tmp_path, capsys):
    """The bidirectional square driven on the physics chair whose wheels are not the nominal
    ones: the calibration recovers the physics chair's wheel radii and track."""
    pytest.importorskip("casadi")
    chair = tmp_path / "chair.toml"
    chair.write_text((ROOT / "runtime" / "data" / "paper.toml").read_text()
                     + "\n[wheels]\nradius_right = 0.174867\nradius_left = 0.175133\n"
                     "track = 0.528661\n")
    runs = tmp_path / "runs.csv"
    code, out, err = _main(capsys, "bsp", "--backend", "physics", "--plant", chair, "--side",
                           "4", "--runs", "1", "--out", runs)
    assert code == 0, err
    assert "on the physics chair" in out and "wheelbase 0.528661" in out
    cal = tmp_path / "cal.json"
    code, _, err = _main(capsys, "calibrate", "--runs", runs, "--out", cal)
    assert code == 0, err
    doc = json.loads(cal.read_text())
    assert doc["wheelbase"]["value"] == pytest.approx(0.528661, abs=5e-4)
    assert doc["d_right"]["value"] - doc["d_left"]["value"] == pytest.approx(
        0.349734 - 0.350266, abs=5e-5)


def test_bsp_physics_refuses_noise(tmp_path, capsys):
    code, _, err = _main(capsys, "bsp", "--backend", "physics", "--noise", "1", "--out",
                         tmp_path / "r.csv")
    assert code == 2 and "--noise" in err and len(err.strip().splitlines()) == 1
