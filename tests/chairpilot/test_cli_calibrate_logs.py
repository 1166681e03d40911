"""``chairpilot calibrate --logs``: the artefact with the held-out error, the design update, and
one-line refusals (D1, D4) with nothing written."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from chairpilot.cli import main
from chairpilot.design.calibration.driving import DriveLog, simulate_drive_log
from chairpilot.runtime.artefact import load_calibration, load_design
from chairpilot.runtime.model import Geometry

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"  # geometry 0.35/0.35/0.55
TRUE = Geometry(0.3482, 0.3491, 0.5290, 4096, 32)
HEADER = "t,ticks_left,ticks_right,x_gt,y_gt,theta_gt"


def run_cli(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def write_log(path: Path, log: DriveLog) -> Path:
    rows = [HEADER]
    for t, tl, tr, (x, y, th) in zip(log.t, log.ticks_left, log.ticks_right, log.pose_gt):
        rows.append(",".join([repr(float(t)), str(int(tl)), str(int(tr)),
                              *(repr(float(v)) for v in (x, y, th))]))
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.fixture
def logs(tmp_path):
    d = tmp_path / "logs"
    d.mkdir()
    return [write_log(d / f"run{s}.csv", simulate_drive_log(
        TRUE, duration=60.0, seed=s, slip=1e-3, gt_position=5e-4, gt_heading=2e-3))
        for s in range(3)]


@pytest.fixture
def model(tmp_path):
    p = tmp_path / "chair.toml"
    p.write_text("[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 0.55\n"
                 "ticks_per_rev = 4096\ncounter_bits = 32\n")
    return p


def test_logs_calibrate_with_the_held_out_error(logs, model, tmp_path, capsys):
    out = tmp_path / "cal.json"
    rc, stdout, err = run_cli(["calibrate", "--logs", *logs, "--model", model, "--out", out],
                              capsys)
    assert rc == 0, err
    cal = load_calibration(out)
    for key in ("d_right", "d_left", "wheelbase"):
        p = getattr(cal, key)
        assert abs(p.value - getattr(TRUE, key)) < 4 * p.std + 2e-5, key
    h = cal.held_out
    assert h is not None and h.segment_s == 10.0 and h.n_segments == 18
    assert h.calibrated_rms_m < 0.2 * h.nominal_rms_m
    assert h.extras["split"] == "leave one log out"
    assert list(cal.provenance.extras["logs"]) == [str(p) for p in logs]
    assert "held-out end-position error (leave one log out, 18 segments): nominal" in stdout
    assert f"wrote {out}" in stdout and "d_right [m]" in stdout
    rc, stdout, _ = run_cli(["check", out], capsys)
    assert rc == 0 and "valid" in stdout


def test_a_shorter_segment_gives_more_segments(logs, model, tmp_path, capsys):
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--logs", *logs, "--model", model, "--segment", "5",
                          "--out", out], capsys)
    assert rc == 0, err
    doc = json.loads(out.read_text())
    assert doc["segment_s"] == 5.0 and doc["n_segments"] == 36


def test_the_design_takes_the_calibrated_geometry(logs, tmp_path, capsys):
    design = tmp_path / "design.json"
    shutil.copy(DESIGN, design)
    out = tmp_path / "cal.json"
    rc, stdout, err = run_cli(["calibrate", "--logs", *logs, "--design", design, "--out", out],
                              capsys)
    assert rc == 0, err
    d, cal = load_design(design), load_calibration(out)
    assert d.geometry.wheelbase == cal.wheelbase.value and d.geometry.d_left == cal.d_left.value
    assert d.geometry.ticks_per_rev == 4096
    assert d.nominal_geometry is not None and d.nominal_geometry.wheelbase == 0.55
    assert d.provenance.calibration.sha256 == cal.sha256
    assert cal.provenance.extras["nominal_geometry_from"] == str(design)
    assert f"updated the geometry of {design}" in stdout


def test_a_design_with_another_encoder_is_refused_before_anything_is_written(logs, tmp_path,
                                                                             capsys):
    design = tmp_path / "design.json"
    shutil.copy(DESIGN, design)
    before = design.read_bytes()
    other = tmp_path / "other.toml"
    other.write_text("[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 0.55\n"
                     "ticks_per_rev = 2048.5\n")
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--logs", *logs, "--model", other, "--design", design,
                          "--out", out], capsys)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert "ticks_per_rev = 4096" in err and "2048.5 counts per revolution" in err
    assert not out.exists() and design.read_bytes() == before


@pytest.mark.parametrize("argv, fragment", [
    (["--runs", "r.csv", "--logs", "a.csv"], "exactly one of --runs runs.csv or --logs"),
    ([], "exactly one of --runs runs.csv or --logs"),
    (["--logs", "LOG", "--segment", "0"], "--segment: 0.0 must be a positive number"),
    (["--logs", "LOG", "--segment", "nan"], "--segment: nan"),
    (["--logs", "missing.csv"], "missing.csv: log file not found"),
    (["--logs", "LOG", "--side", "4"], "option --side: belongs to --runs"),
])
def test_bad_options_are_refused_in_one_line(argv, fragment, logs, model, tmp_path, capsys):
    out = tmp_path / "cal.json"
    argv = [str(logs[0]) if a == "LOG" else a for a in argv]
    rc, _, err = run_cli(["calibrate", *argv, "--model", model, "--out", out], capsys)
    assert rc == 2 and err.count("\n") == 1 and fragment in err, err
    assert not out.exists()


@pytest.mark.parametrize("text, fragment", [
    (HEADER + "\n0,0,0,0,0,0\n1,0,x,0,0,0\n", "line 3: column 'ticks_right': 'x'"),
    ("t,ticks_left,x_gt,y_gt,theta_gt\n0,0,0,0,0\n", "line 1: missing column 'ticks_right'"),
])
def test_a_bad_log_is_refused_in_one_line(text, fragment, logs, model, tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--logs", logs[0], bad, "--model", model, "--out", out],
                         capsys)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
    assert fragment in err and str(bad) in err
    assert not out.exists()


def test_a_log_without_a_whole_segment_is_left_out_with_a_warning(logs, model, tmp_path,
                                                                    capsys):
    short = tmp_path / "short.csv"
    short.write_text(HEADER + "\n0,0,0,0,0,0\n1,5,5,0,0,0\n")
    out = tmp_path / "cal.json"
    rc, _, err = run_cli(["calibrate", "--logs", *logs, short, "--model", model, "--out", out],
                         capsys)
    assert rc == 0, err
    assert err.count("\n") == 1 and "warning" in err and str(short) in err
    assert "no segment of 10 s" in err
    assert load_calibration(out).held_out.n_segments == 18


def test_a_fractional_encoder_scale_from_the_model_file(tmp_path, capsys):
    """A gear ratio of 43.7 on a 64-count encoder: 2796.8 counts per wheel turn."""
    robot = Geometry(0.0838, 0.0839, 0.2031, 2796.8, 32)
    logs = [write_log(tmp_path / f"r{s}.csv", simulate_drive_log(
        robot, duration=60.0, ts=0.05, speed=0.1, turn=0.8, seed=s, slip=3e-4,
        gt_position=2e-4, gt_heading=2e-3)) for s in range(2)]
    m = tmp_path / "robot.toml"
    m.write_text("[geometry]\nd_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\n"
                 "ticks_per_rev = 2796.8\ncounter_bits = 32\n")
    out = tmp_path / "cal.json"
    rc, stdout, err = run_cli(["calibrate", "--logs", *logs, "--model", m, "--out", out], capsys)
    assert rc == 0, err
    cal = load_calibration(out)
    assert math.isclose(cal.wheelbase.value, 0.2031, abs_tol=4 * cal.wheelbase.std + 1e-5)
    assert "2796.8 counts per revolution" in stdout
