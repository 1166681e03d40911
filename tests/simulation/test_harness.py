"""``chairpilot simulate`` / ``chairpilot run``: results, one-line errors, nothing half-written."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from chairpilot.cli import main
from chairpilot.runtime.artefact import dump_artefact
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.log import read_log

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
PY = sys.executable


def _cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture
def short_csv(tmp_path):
    f = tmp_path / "short.csv"
    f.write_text("x,y\n0,0\n2,0\n2,1\n")
    return f


def test_simulate_writes_metrics_and_log(capsys, tmp_path, short_csv):
    out, log = tmp_path / "m.json", tmp_path / "log.csv"
    rc, stdout, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", short_csv,
                           "--controller", "pid", "--out", out, "--log", log)
    assert rc == 0, err
    m = json.loads(out.read_text())
    for key in ("completed", "rms_cross_track_m", "max_cross_track_m", "final_position_error_m"):
        assert key in m
    assert m["completed"] is True and m["controller"] == "pid"
    assert "min_door_clearance_m" not in m and "fault_time_s" not in m
    assert "completed" in stdout and str(out) in stdout and len(stdout.splitlines()) == 1
    cols = read_log(log)
    assert {"t", "x", "v_t", "u1", "x_true", "y_true", "v_true"} <= set(cols)
    assert len(cols["t"]) == m["steps"]
    final = (cols["x_true"][-1], cols["y_true"][-1])
    assert m["final_position_error_m"] == pytest.approx(math.hypot(final[0] - 2, final[1] - 1))


def test_simulate_door_and_fault_keys(capsys, tmp_path):
    out = tmp_path / "m.json"
    rc, stdout, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", "door",
                           "--fault", "encoder_nan@6", "--out", out, "--seed", "3")
    # the task ran but failed (a fault latched): exit 1, one line saying why, metrics written
    assert rc == 1, err
    assert err.strip().splitlines() == [err.strip()] and "Traceback" not in err
    assert err.startswith("chairpilot simulate: failed: a fault latched 0.00 s after the "
                          "injected fault: implausible encoder frame")
    m = json.loads(out.read_text())
    assert {"min_door_clearance_m", "fault_detected_s", "stopped_s",
            "max_speed_after_fault_mps", "collision"} <= set(m)
    assert m["completed"] is False and m["faults"] == ["encoder_nan@6"] and m["seed"] == 3
    assert m["collision"] is False and m["final_state"] == "fault"
    # stopped before the door: its clearance is the closest approach, finite (strict JSON)
    assert m["door_passed"] is False and 1.0 < m["min_door_clearance_m"] < 10.0
    assert "fault detected after" in stdout


def test_simulate_with_a_true_plant_file(capsys, tmp_path, short_csv):
    plant = tmp_path / "true.toml"
    text = (ROOT / "runtime" / "data" / "paper.toml").read_text()
    for old, new in (("d_right = 0.35 ", "d_right = 0.349734 "),
                     ("d_left = 0.35 ", "d_left = 0.350266 "),
                     ("wheelbase = 0.55 ", "wheelbase = 0.528661 ")):
        assert old in text
        text = text.replace(old, new)
    plant.write_text(text)
    out = tmp_path / "m.json"
    rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", short_csv,
                      "--plant", plant, "--out", out)
    # the nominal odometry misreads the true chair: it may end outside the goal tolerance, a
    # failed task (exit 1, one line) whose metrics are written all the same
    completed = json.loads(out.read_text())["completed"]
    assert rc == (0 if completed else 1), err
    assert completed or (len(err.strip().splitlines()) == 1 and "did not come to rest" in err)
    rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", short_csv,
                      "--out", tmp_path / "nominal.json")
    assert rc == 0, err
    true_err = json.loads(out.read_text())["final_position_error_m"]
    nominal_err = json.loads((tmp_path / "nominal.json").read_text())["final_position_error_m"]
    assert true_err > nominal_err  # odometry with the nominal geometry misreads the true chair


def _design_without(tmp_path, section):
    doc = json.loads(DESIGN.read_text())
    del doc[section]
    p = tmp_path / f"no_{section}.json"
    dump_artefact(p, doc)
    return p


@pytest.mark.parametrize("argv, pattern", [
    (["--path", "circle"], "unknown path 'circle'"),
    (["--path", "{tmp}/nope.csv"], "nope.csv: path file not found"),
    (["--fault", "brake_fail@3"], "unknown name 'brake_fail'"),
    (["--fault", "encoder_nan@x"], "time 'x' is not a number"),
    (["--plant", "{tmp}/missing.toml"], "missing.toml: model file not found"),
    (["--calibration", "{tmp}/cal.json"], "cal.json: file not found"),
    (["--design", "{tmp}/d.json"], "d.json: file not found"),
])
def test_bad_inputs_give_one_line_errors_and_write_nothing(capsys, tmp_path, argv, pattern):
    out = tmp_path / "m.json"
    out.write_text("previous")
    args = ["simulate", "--design", DESIGN, "--path", "square", "--out", out]
    args += [a.replace("{tmp}", str(tmp_path)) for a in argv]
    rc, stdout, err = _cli(capsys, *args)
    assert rc == 2
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert pattern in err
    assert out.read_text() == "previous"
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


@pytest.mark.parametrize("controller, section", [("nn", "nn"), ("pid", "pid")])
def test_controller_without_trained_section_is_refused(capsys, tmp_path, controller, section):
    design = _design_without(tmp_path, section)
    rc, _, err = _cli(capsys, "simulate", "--design", design, "--path", "square",
                      "--controller", controller, "--out", tmp_path / "m.json")
    assert rc == 2 and f"no '{section}' section" in err and "chairpilot train" in err
    assert not (tmp_path / "m.json").exists()


def test_unknown_option_is_one_line(tmp_path):
    p = subprocess.run([PY, "-m", "chairpilot.cli", "simulate", "--design", str(DESIGN), "--path",
                        "square", "--speed", "3"], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "--speed" in p.stderr


def test_simulate_does_not_import_the_design_libraries(tmp_path, short_csv):
    code = (
        "import sys\n"
        "from chairpilot.cli import main\n"
        f"rc = main(['simulate', '--design', {str(DESIGN)!r}, '--path', {str(short_csv)!r},"
        f" '--out', {str(tmp_path / 'm.json')!r}])\n"
        "heavy = [m for m in ('casadi', 'cvxpy', 'scipy', 'control', 'matplotlib', 'serial')"
        " if m in sys.modules]\n"
        "print(rc, heavy)\n")
    p = subprocess.run([PY, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout.strip().splitlines()[-1] == "0 []"


def test_run_serial_needs_a_port_and_refuses_a_missing_device(capsys, tmp_path):
    out = tmp_path / "m.json"
    rc, _, err = _cli(capsys, "run", "--design", DESIGN, "--path", "square", "--backend",
                      "serial", "--out", out)
    assert rc == 2 and "needs --port" in err
    rc, _, err = _cli(capsys, "run", "--design", DESIGN, "--path", "square", "--backend",
                      "serial", "--port", tmp_path / "ttyNOPE", "--out", out)
    assert rc == 2 and len(err.strip().splitlines()) == 1 and "ttyNOPE" in err
    assert not out.exists()


def test_run_sim_in_real_time(capsys, tmp_path):
    f = tmp_path / "tiny.csv"
    f.write_text("x,y\n0,0\n0.4,0\n")
    out = tmp_path / "m.json"
    rc, stdout, err = _cli(capsys, "run", "--design", DESIGN, "--path", f, "--backend", "sim",
                           "--controller", "pid", "--out", out)
    assert rc == 0, err
    m = json.loads(out.read_text())
    # wall-clock pacing on a shared machine may overrun: only the outcome is asserted here
    assert m["ground_truth"] is True and m["final_state"] == "inactive"
    assert m["final_position_error_m"] < 0.10 and m["steps"] > 100


@pytest.mark.skipif(os.environ.get("CHAIRPILOT_DEBUG") is not None,
                    reason="debug mode re-raises internal errors")
def test_internal_errors_do_not_leave_a_log_behind(capsys, tmp_path, monkeypatch, short_csv):
    import chairpilot.simulation.harness as cli_sim

    def boom(*a, **k):
        raise RuntimeError("simulated crash")
    monkeypatch.setattr(cli_sim, "run_loop", boom)
    log, out = tmp_path / "log.csv", tmp_path / "m.json"
    rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", short_csv,
                      "--log", log, "--out", out)
    assert rc == 70 and "simulated crash" in err
    assert not log.exists() and not out.exists()
    assert list(tmp_path.glob(".*")) == []


def test_run_serial_refuses_a_device_with_another_encoder(capsys, tmp_path, paper_model):
    """The odometry geometry's encoder (ticks_per_rev, counter_bits) is passed to the serial
    backend: a device reporting another encoder is refused at start-up, one line, exit 2."""
    pytest.importorskip("serial")
    from chairpilot.simulation.emulators.serial import ChairDevice, Emulator
    from chairpilot.simulation.sim_chair import SimChair

    dev = ChairDevice(SimChair.from_model(paper_model), ts=paper_model.ts, ticks_per_rev=1024)
    out = tmp_path / "m.json"
    with Emulator(dev) as emu:
        rc, _, err = _cli(capsys, "run", "--design", DESIGN, "--path", "square", "--backend",
                          "serial", "--port", emu.path, "--controller", "pid", "--out", out)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert f"serial device {emu.path} reports an encoder with ticks_per_rev = 1024" in err
    assert "odometry geometry expects 4096" in err
    assert not out.exists() and not dev.command.enable


def test_no_feedforward_runs_the_papers_structure(tmp_path):
    """``--no-feedforward`` leaves the design's reference feed-forward out, and says so."""
    from chairpilot.cli import main

    design = Path(__file__).resolve().parents[1] / "data" / "drive" / "trained_design.json"
    out = {}
    for flag in ([], ["--no-feedforward"]):
        p = tmp_path / f"m{len(flag)}.json"
        assert main(["simulate", "--design", str(design), "--path", "door", "--controller",
                     "pid", "--out", str(p), *flag]) == 0
        out[bool(flag)] = json.loads(p.read_text())
    assert out[False]["feedforward"] is True and out[True]["feedforward"] is False
    assert out[False]["completed"] and out[True]["completed"]
    # the feed-forward is what brings the PID within 2 cm of the door's lane change
    assert out[False]["max_cross_track_m"] < out[True]["max_cross_track_m"]


def test_the_simulated_chair_is_drawn_from_the_designs_family(tmp_path):
    from dataclasses import replace

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.model import Uncertainty
    from chairpilot.simulation.family import design_family
    from chairpilot.simulation.harness import calibrated_geometry, sim_chair_for

    d = load_design(Path(__file__).resolve().parents[1] / "data" / "drive" /
                    "trained_design.json")
    assert sim_chair_for(d).plant == d.plant
    fam = design_family(d)
    chair = sim_chair_for(d, family="sample", seed=3)
    assert chair.plant == fam.plant_at(fam.sample_parameters(1, seed=3)[0]) != d.plant
    corner = np.ones(fam.n_params)
    assert sim_chair_for(d, family=corner).plant == fam.plant_at(corner)
    # the family comes from the artefact's typed uncertainty: a zero-width one is the nominal
    still = replace(d, uncertainty=Uncertainty(0.0, 0.0))
    assert sim_chair_for(still, family="sample", seed=3).plant.g11.dcgain() == pytest.approx(
        d.plant.g11.dcgain(), rel=1e-12)
    assert calibrated_geometry(d, None) == d.geometry


# --------------------------------------------------------------------------- frames and start


def _metrics(path):
    return json.loads(Path(path).read_text())


def test_a_path_starting_at_10_10_heading_y_follows_like_the_same_path_at_the_origin(
        capsys, tmp_path):
    """The waypoints are in a world frame: the chair, its odometry and the metrics start at
    the first waypoint heading towards the second, so the moved and turned path gives the
    origin path's errors (to float rounding), not metres."""
    here, there = tmp_path / "here.csv", tmp_path / "there.csv"
    here.write_text("x,y\n0,0\n3,0\n3,2\n")
    there.write_text("x,y\n10,10\n10,13\n8,13\n")  # rotated by +90 deg about the origin, moved
    logs = {}
    for f in (here, there):
        out, log = tmp_path / f"{f.stem}.json", tmp_path / f"{f.stem}.csv.log"
        rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", f, "--controller",
                          "pid", "--out", out, "--log", log)
        assert rc == 0, err
        logs[f.stem] = read_log(log)
    a, b = _metrics(tmp_path / "here.json"), _metrics(tmp_path / "there.json")
    assert b["start_pose"] == pytest.approx([10.0, 10.0, math.pi / 2])
    for key in ("rms_cross_track_m", "max_cross_track_m", "final_position_error_m",
                "max_heading_error_rad", "odometry_max_cross_track_m"):
        assert b[key] == pytest.approx(a[key], abs=1e-6), key
    assert a["max_cross_track_m"] < 0.10 and b["completed"] is True
    lt = logs["there"]
    assert (lt["x_true"][0], lt["y_true"][0], lt["theta_true"][0]) == pytest.approx(
        (10.0, 10.0, math.pi / 2))
    assert (lt["x"][0], lt["y"][0], lt["theta"][0]) == pytest.approx((10.0, 10.0, math.pi / 2))
    assert lt["y_true"][-1] == pytest.approx(13.0, abs=0.1)


def test_start_far_from_the_path_is_refused_before_anything_moves(capsys, tmp_path):
    f = tmp_path / "there.csv"
    f.write_text("x,y\n10,10\n10,13\n")
    out = tmp_path / "m.json"
    for argv in (["simulate"], ["run", "--backend", "serial", "--port", tmp_path / "ttyNOPE"]):
        rc, _, err = _cli(capsys, *argv, "--design", DESIGN, "--path", f, "--start", "0,0,0",
                          "--controller", "pid", "--out", out)
        assert rc == 2 and len(err.strip().splitlines()) == 1, err
        assert "--start (0, 0, 0 rad) is 14.1 m and 90 deg from the start of" in err
        assert "does not swerve" in err and "ttyNOPE" not in err  # refused before the port
        assert not out.exists()
    rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", f, "--start", "10,10",
                      "--out", out)
    assert rc == 2 and "expected X,Y,THETA" in err and not out.exists()


def test_start_near_the_path_starts_the_chair_and_its_odometry_there(capsys, tmp_path):
    f = tmp_path / "there.csv"
    f.write_text("x,y\n10,10\n10,13\n")
    out, log = tmp_path / "m.json", tmp_path / "log.csv"
    rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", f, "--start",
                      "10.05,10,1.6", "--controller", "pid", "--out", out, "--log", log)
    assert rc == 0, err
    cols = read_log(log)
    assert (cols["x_true"][0], cols["y_true"][0], cols["theta_true"][0]) == (10.05, 10.0, 1.6)
    assert (cols["x"][0], cols["y"][0], cols["theta"][0]) == (10.05, 10.0, 1.6)
    m = _metrics(out)
    assert m["start_pose"] == [10.05, 10.0, 1.6] and m["completed"] is True
    assert m["max_cross_track_m"] == pytest.approx(0.05, abs=0.01)  # the start offset


def test_a_given_chair_elsewhere_than_the_start_is_refused():
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.harness import sim_chair_for, simulate_run

    d = load_design(DESIGN)
    with pytest.raises(ChairpilotError, match=r"stands at \(0, 0, 0 rad\), but the run starts "
                       r"at \(10, 10, 1.571 rad\)"):
        simulate_run(d, _traj([(10, 10), (10, 12)]), controller="pid", chair=sim_chair_for(d))


def _traj(points):
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.trajectory import waypoint_trajectory

    return waypoint_trajectory(np.array(points, float), limits=load_design(DESIGN).limits)


# --------------------------------------------------------------------------- exit statuses


def _true_chair(tmp_path, *, d_left=None, ts=None, drop_sampling=False):
    text = (ROOT / "runtime" / "data" / "paper.toml").read_text()
    if d_left is not None:
        assert "d_left = 0.35 " in text
        text = text.replace("d_left = 0.35 ", f"d_left = {d_left} ")
    if ts is not None:
        assert "ts = 0.02 " in text
        text = text.replace("ts = 0.02 ", f"ts = {ts} ")
    if drop_sampling:
        assert "[sampling]\nts = 0.02          # [s]\n" in text
        text = text.replace("[sampling]\nts = 0.02          # [s]\n", "")
    p = tmp_path / "true.toml"
    p.write_text(text)
    return p


def test_door_collision_exits_1_and_writes_the_metrics(capsys, tmp_path):
    """A true chair whose left wheel is 0.6 % larger than the odometry believes drifts into the
    door frame: the task failed (exit 1, one line why), metrics with ``collision: true``."""
    out = tmp_path / "m.json"
    rc, stdout, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", "door",
                           "--controller", "pid", "--plant", _true_chair(tmp_path, d_left=0.352),
                           "--out", out)
    assert rc == 1
    assert err == ("chairpilot simulate: failed: the chair's footprint touched the door "
                   "frame: collision\n")
    m = _metrics(out)
    assert m["collision"] is True and m["door_contact"] is True and m["completed"] is False
    assert m["min_door_clearance_m"] == 0.0 and m["door_passed"] is True
    assert "collision with the door frame" in stdout


def test_plant_file_with_another_sampling_period_is_refused(capsys, tmp_path):
    out = tmp_path / "m.json"
    plant = _true_chair(tmp_path, ts=0.01)
    rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", "square", "--plant",
                      plant, "--out", out)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert f"{plant}: [sampling] ts = 0.01 s differs from the design's ts = 0.02 s" in err
    assert not out.exists()
    # a plant file that states no period describes the continuous chair: accepted
    short = tmp_path / "short.csv"
    short.write_text("x,y\n0,0\n1,0\n")
    rc, _, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", short, "--plant",
                      _true_chair(tmp_path, drop_sampling=True), "--out", out)
    assert rc == 0, err


@pytest.mark.parametrize("argv, pattern", [
    (["simulate", "--seed", "-1"], "argument --seed: expected a non-negative integer, got '-1'"),
    (["simulate", "--seed", "x"], "argument --seed: expected a non-negative integer, got 'x'"),
    (["run", "--baud", "0"], "argument --baud: expected a positive integer [bit/s], got '0'"),
    (["run", "--baud", "9600"], "--baud is only used with --backend serial"),
])
def test_bad_seed_and_baud_are_one_line_errors(capsys, tmp_path, argv, pattern):
    out = tmp_path / "m.json"
    try:
        rc = main([str(a) for a in (*argv[:1], "--design", DESIGN, "--path", "square",
                                    *argv[1:], "--out", out)])
    except SystemExit as exc:  # argparse's one-line usage error
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and pattern in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not out.exists()


# --------------------------------------------------------------------------- progress, messages


def test_progress_is_reported_along_the_path_and_only_on_a_terminal(capsys, tmp_path,
                                                                    monkeypatch, short_csv):
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.harness import simulate_run

    calls = []
    run = simulate_run(load_design(DESIGN), str(short_csv), controller="pid",
                       progress=lambda *a: calls.append(a))
    fractions = [c[0] for c in calls]
    assert len(calls) >= run.metrics["steps"] // 50 - 1 and fractions == sorted(fractions)
    assert fractions[-1] == 1.0 and all(c[2] == run.trajectory.duration for c in calls)
    # through the command line, stderr is not a terminal here: nothing but the result
    rc, stdout, err = _cli(capsys, "simulate", "--design", DESIGN, "--path", short_csv,
                           "--controller", "pid", "--out", tmp_path / "m.json")
    assert rc == 0 and err == "" and len(stdout.splitlines()) == 1


def test_terminal_progress_waits_2_s_then_updates_twice_a_second_and_erases(monkeypatch):
    import io

    import chairpilot.commands.simulate as cmd

    now = [100.0]
    monkeypatch.setattr(cmd.time, "monotonic", lambda: now[0])
    stream = io.StringIO()
    p = cmd._TerminalProgress("simulate", stream)
    p(0.1, 10.0, 100.0)
    now[0] += 1.9
    p(0.2, 20.0, 100.0)
    assert stream.getvalue() == ""  # a short run shows nothing
    now[0] += 0.2
    p(0.3, 30.0, 100.0)
    now[0] += 0.3
    p(0.4, 40.0, 100.0)  # within 0.5 s of the last line: skipped
    assert stream.getvalue() == "\rsimulate:  30.0 % of the path (30 s of 100 s)"
    p.close()
    assert stream.getvalue().endswith("\r\033[K")
    monkeypatch.setattr(cmd.sys, "stderr", io.StringIO())
    assert cmd._progress("simulate") is None  # not a terminal


_SERIAL = {"port": "/dev/ttyX", "disconnected": True, "disconnect_t_s": 3.21,
           "disconnect_reason": "read failed: Input/output error (errno 5)",
           "device_watchdog_ms": 100, "device_trips": 0, "completed": False,
           "metrics_source": "odometry", "final_state": "fault",
           "reasons": ["stale encoder data"]}


def test_the_disconnect_line_says_truthfully_who_stopped_the_chair():
    from chairpilot.simulation.harness import disconnect_message, task_failure

    moving = dict(_SERIAL, stopped_by="device_watchdog")
    line = task_failure(moving)
    assert line == disconnect_message(moving)
    assert line.startswith("serial device /dev/ttyX disconnected at t = 3.21 s (read failed: "
                           "Input/output error (errno 5)); the chair was moving")
    assert "device's own brake on its 100 ms command watchdog" in line
    assert "cannot confirm" in line and "the chair was stopped" not in line
    at_rest = task_failure(dict(_SERIAL, stopped_by="runtime"))
    assert "already been stopped and braked by the runtime" in at_rest
    assert "watchdog" not in at_rest and "\n" not in at_rest


def test_task_failure_names_the_reason_of_every_failed_run():
    from chairpilot.simulation.harness import task_failure

    ok = {"completed": True, "final_state": "inactive", "reasons": [], "loop_completed": True}
    assert task_failure(ok) is None
    assert task_failure(dict(ok, completed=False, collision=True)) == (
        "the chair's footprint touched the door frame: collision")
    assert task_failure(dict(ok, completed=False, collision=True, metrics_source="odometry")
                        ).endswith("door frame (by odometry): collision")
    assert task_failure(dict(ok, completed=False, final_state="fault", fault_detected_s=2.5,
                             reasons=["stale encoder data"])) == (
        "a fault latched at t = 2.50 s: stale encoder data; the drive was inhibited")
    assert task_failure(dict(ok, completed=False, loop_completed=False,
                             reasons=["tracking error"])) == (
        "the run was stopped before the end of the path: tracking error")
    assert task_failure(dict(ok, completed=False, final_position_error_m=0.123)) == (
        "the chair did not come to rest within 10 cm of the end of the path: it ended 12.3 cm "
        "from the end of the path")
    trip = dict(_SERIAL, disconnected=False, device_trips=3, device_trip_t_s=1.5,
                stopped_by="device_watchdog")
    assert task_failure(trip) == (
        "serial device /dev/ttyX braked by itself at t = 1.50 s (its command watchdog tripped: "
        "set-points came too late); the device stopped the chair, the runtime then inhibited "
        "the drive; the path was not completed")
    assert "reported a device fault" in task_failure(dict(trip, stopped_by="device_fault"))


def test_run_serial_refuses_a_device_streaming_slower_than_the_design(capsys, tmp_path,
                                                                      paper_model):
    """H7 through the command line: the device's frame period (40 ms) against the design's
    ts (20 ms): refused at start-up, one line, exit 2, nothing written, the chair never
    enabled; ``--baud`` reaches the backend."""
    pytest.importorskip("serial")
    from chairpilot.simulation.emulators.serial import ChairDevice, Emulator
    from chairpilot.simulation.sim_chair import SimChair

    dev = ChairDevice(SimChair.from_model(paper_model), ts=0.04)
    out = tmp_path / "m.json"
    with Emulator(dev) as emu:
        rc, _, err = _cli(capsys, "run", "--design", DESIGN, "--path", "square", "--backend",
                          "serial", "--port", emu.path, "--baud", "57600", "--controller",
                          "pid", "--out", out)
    assert rc == 2 and len(err.strip().splitlines()) == 1
    assert (f"serial device {emu.path} streams an encoder frame every 40 ms, but the design's "
            "period is 20 ms; refusing to start") in err
    assert not out.exists() and not dev.command.enable


def test_run_passes_baud_and_start_to_the_device_run(capsys, tmp_path, monkeypatch):
    from types import SimpleNamespace

    import chairpilot.workflow.drive as cmd

    seen = {}

    def fake_device_run(design, traj, **kw):
        seen.update(kw)
        return SimpleNamespace(metrics={"path": traj.name, "completed": True,
                                        "final_state": "inactive", "loop_completed": True})
    monkeypatch.setattr(cmd, "device_run", fake_device_run)
    out = tmp_path / "m.json"
    for extra, baud in (([], 115200), (["--baud", "57600"], 57600)):
        rc, _, err = _cli(capsys, "run", "--design", DESIGN, "--path", "square", "--backend",
                          "serial", "--port", "/dev/ttyX", "--start", "0.02,0,0.01", *extra,
                          "--controller", "pid", "--out", out)
        assert rc == 0, err
        assert seen["backend"].baudrate == baud and seen["start"] == (0.02, 0.0, 0.01)
        assert seen["port"] == "/dev/ttyX"
