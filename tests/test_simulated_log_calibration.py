"""A simulated run's log is a driving log with ground truth: ``calibrate --logs`` reads it as is.

``chairpilot simulate --plant TRUE.toml --log run.csv`` writes the raw encoder counters the loop
read (``ticks_left, ticks_right``) and the chair's true pose as ``x_gt, y_gt, theta_gt``; on a
chair whose true geometry differs from the nominal one (the paper's (3.7) against (3.6)),
``calibrate --logs run.csv`` finds the true geometry again, and agrees with the bidirectional
square of the same chair (``bsp --plant TRUE.toml`` + ``calibrate --runs``). Measured (seed 0,
the PID pair on the 10 m square, 8 segments of 10 s; the square: 5 + 5 runs of 8 m, noise 1):

* logs: d_right 0.349737 +- 5.2e-6, d_left 0.350266 +- 4.8e-6, wheelbase 0.528686 +- 5.7e-5
  m (0.6, 0.0, 0.4 std from the truth); held-out end error nominal 103 mm, calibrated 1.0 mm;
* square: d_right 0.349722 +- 5.6e-6, d_left 0.350278 +- 5.6e-6, wheelbase 0.528746 +- 1.6e-4
  m; the two fits differ by 2.0, 1.6 and 0.4 combined standard deviations.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.log import read_log
from chairpilot.runtime.model import PAPER_MODEL_PATH

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "tests" / "data" / "drive" / "trained_design.json"
SHORT_PATH = ROOT / "tests" / "data" / "hw_io" / "short_path.csv"
MINIMAL_DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
TRUE_GEOMETRY = {"d_right": 0.349734, "d_left": 0.350266, "wheelbase": 0.528661}
K_STD = 3.0  # recovered / in agreement: within this many standard deviations


def _true_chair(path: Path) -> Path:
    """The paper's model file with the TRUE geometry (3.7) in place of the nominal (3.6)."""
    lines = []
    for line in PAPER_MODEL_PATH.read_text().splitlines():
        key = line.split("=")[0].strip()
        lines.append(f"{key} = {TRUE_GEOMETRY[key]!r}" if key in TRUE_GEOMETRY else line)
    path.write_text("\n".join(lines) + "\n")
    return path


def _cli(*argv) -> int:
    from chairpilot.cli import main

    return main([str(a) for a in argv])


def _fit(path: Path) -> dict:
    doc = json.loads(path.read_text())
    return {k: (doc[k]["value"], doc[k]["std"]) for k in TRUE_GEOMETRY}


@pytest.fixture(scope="module")
def chair_runs(tmp_path_factory):
    """simulate --log on the true chair, calibrate --logs on its log; bsp + calibrate --runs."""
    d = tmp_path_factory.mktemp("true_chair")
    true = _true_chair(d / "true.toml")
    log, cal_logs = d / "run.csv", d / "cal_logs.json"
    runs, cal_runs = d / "runs.csv", d / "cal_runs.json"
    # the run itself fails (exit 1): nominal odometry on this chair ends ~1 m from the goal;
    # its log is written all the same
    assert _cli("simulate", "--design", DESIGN, "--path", "square", "--controller", "pid",
                "--plant", true, "--log", log, "--out", d / "m.json") == 1
    assert _cli("calibrate", "--logs", log, "--model", PAPER_MODEL_PATH, "--out",
                cal_logs) == 0
    assert _cli("bsp", "--plant", true, "--noise", "1", "--out", runs) == 0
    assert _cli("calibrate", "--runs", runs, "--out", cal_runs) == 0
    return {"log": log, "logs": _fit(cal_logs), "runs": _fit(cal_runs),
            "doc": json.loads(cal_logs.read_text())}


def test_the_simulated_log_has_the_counters_and_the_true_pose(chair_runs):
    from chairpilot.simulation.harness import SIMULATED_LOG_FIELDS, TRUTH_FIELDS

    path = chair_runs["log"]
    header = path.read_text().splitlines()[0].split(",")
    assert tuple(header) == SIMULATED_LOG_FIELDS
    cols = read_log(path)
    for gt, true in zip(("x_gt", "y_gt", "theta_gt"), TRUTH_FIELDS):
        np.testing.assert_array_equal(cols[gt], cols[true])
    for side in ("ticks_left", "ticks_right"):
        assert np.all(cols[side] == np.round(cols[side])) and cols[side][-1] > 1e5
    # the counters are this period's frame: the logged speed is their increment through the
    # nominal geometry (arc odometry: v = D/4 (dphi_r + dphi_l) / ts)
    k = 2 * math.pi / 4096
    dr, dl = np.diff(cols["ticks_right"]) * k, np.diff(cols["ticks_left"]) * k
    v = 0.35 / 4 * (dr + dl) / 0.02
    good = cols["frame"][1:] == 0
    np.testing.assert_allclose(v[good], cols["v"][1:][good], atol=1e-9)


def test_calibrate_logs_recovers_the_true_geometry_of_the_simulated_chair(chair_runs):
    nominal = {"d_right": 0.35, "d_left": 0.35, "wheelbase": 0.55}
    for key, true in TRUE_GEOMETRY.items():
        value, std = chair_runs["logs"][key]
        assert abs(value - true) <= K_STD * std, (key, value, true, std)
        assert abs(nominal[key] - true) > 20 * std, key  # far from where it started
    doc = chair_runs["doc"]
    assert doc["mean_diameter"] == "fitted" and doc["n_segments"] >= 8
    held = doc["held_out"]
    assert held["calibrated_rms_m"] < 0.05 * held["nominal_rms_m"], held


def test_the_square_and_the_logs_agree_on_that_chair(chair_runs):
    for key in TRUE_GEOMETRY:
        a, sa = chair_runs["logs"][key]
        b, sb = chair_runs["runs"][key]
        assert abs(a - b) <= K_STD * math.hypot(sa, sb), (key, a, sa, b, sb)
        # and the square's own fit finds the truth (the mean diameter stays nominal, as here)
        assert abs(b - TRUE_GEOMETRY[key]) <= K_STD * sb, key


def test_counters_wrap_and_the_fit_does_not_notice(tmp_path):
    """Counters that start just below 2**32 wrap during the run (H3); the log keeps the raw
    values, and the fit from it equals the fit from the same run without the wrap."""
    from chairpilot.design.calibration.driving import DriveCalibration, load_log_model, read_drive_log
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.model import load_model
    from chairpilot.simulation.harness import simulate_run
    from chairpilot.simulation.sim_chair import SimChair

    design = load_design(DESIGN)
    true = load_model(_true_chair(tmp_path / "true.toml"))
    fits = []
    for start in ((0, 0), (2**32 - 50_000, 2**32 - 70_000)):
        chair = SimChair(plant=true.plant, geometry=true.geometry, ts=design.ts,
                         limits=true.limits, initial_ticks=start)
        log = tmp_path / f"run_{start[0]}.csv"
        simulate_run(design, "square", controller="pid", chair=chair, log=str(log))
        cols = read_log(log)
        assert cols["ticks_right"].min() >= 0 and cols["ticks_right"].max() < 2**32
        if start[0]:
            assert np.any(np.diff(cols["ticks_right"]) < -2**31)  # it wrapped
        nominal = load_log_model(PAPER_MODEL_PATH)
        fits.append(DriveCalibration(nominal=nominal).fit([read_drive_log(log)]).geometry_)
    for key in TRUE_GEOMETRY:
        assert getattr(fits[0], key) == pytest.approx(getattr(fits[1], key), rel=1e-9), key


def test_a_serial_run_logs_the_counters_it_read(tmp_path):
    """``run --backend serial --log``: the loop's columns and the raw counters of each frame
    (no ground truth over the line); lock-step emulator in-process, simulated clock, and the
    backend's time-outs on the emulator's time (so that no read depends on the machine's load)."""
    pytest.importorskip("serial")
    from chairpilot.simulation.emulators.serial import ChairDevice, Emulator
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.model import load_model
    from chairpilot.hw_io.device_run import RUN_LOG_FIELDS, device_run
    from chairpilot.simulation.sim_chair import SimChair

    design = load_design(MINIMAL_DESIGN)
    dev = ChairDevice(SimChair.from_model(load_model()), ts=design.ts, lockstep=True)
    log = tmp_path / "run.csv"
    clock = SimClock(design.ts)
    with Emulator(dev) as emu:
        run = device_run(design, str(SHORT_PATH), port=emu.path, controller="pid", clock=clock,
                         device_clock=emu.device_time(clock), read_timeout_s=design.ts,
                         log=str(log))
    assert run.metrics["loop_completed"]
    assert tuple(log.read_text().splitlines()[0].split(",")) == RUN_LOG_FIELDS
    cols = read_log(log)
    assert "x_gt" not in cols and "x_true" not in cols
    k = 2 * math.pi / design.geometry.ticks_per_rev
    dr, dl = np.diff(cols["ticks_right"]) * k, np.diff(cols["ticks_left"]) * k
    g = design.geometry
    v = (g.d_right * dr + g.d_left * dl) / 4 / design.ts
    good = cols["frame"][1:] == 0
    assert good.sum() > 100 and np.abs(v[good]).max() > 0.1
    np.testing.assert_allclose(v[good], cols["v"][1:][good], atol=1e-9)
    assert not list(tmp_path.glob(".*"))
