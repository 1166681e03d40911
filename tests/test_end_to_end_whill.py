"""End to end through the WHILL backend, the emulated WHILL in ANOTHER PROCESS on a pty.

1. **Lock-step** (deterministic, default): the emulated WHILL advances its chair one stream
   interval per received set-point and the host runs the loop on a simulated clock
   (:func:`chairpilot.hw_io.device_run.device_run` with a WhillChair and ``SimClock``): a 4 m
   square and the door task, evaluated on the emulated chair's TRUE pose, agree with the same
   run on the simulated chair within 1 cm of max cross-track (measured 0.015-0.017 cm; the
   joystick's integer steps of 1/60 of an input unit are the difference: final error 0.74 /
   0.81 cm vs 0.87 / 0.83 cm on the simulated chair). A centred stick on the way (a set-point rounding to
   zero) no longer latches the emulated brakes while the chair rolls: that stopped the chair
   under a moving command, and S17's stall check tripped early in the run.
2. ``chairpilot run --backend whill`` refuses a chair that is not ready (error code, silent)
   with one line and exit status 2, and ``chairpilot excite --backend whill`` likewise.
3. **Real time** (slow): ``chairpilot run --backend whill`` against ``chairpilot emulate --device
   whill`` completes the short path; power lost mid-run: one line naming it, exit status 1.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("serial")

ROOT = Path(__file__).resolve().parents[1]
PATH_CSV = ROOT / "tests" / "data" / "hw_io" / "short_path.csv"
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"  # a valid design, PID section

# The emulated WHILL, its true pose recorded after every step, dumped as JSON on SIGTERM.
EMULATOR = r"""
import json, signal, sys
from chairpilot.runtime.model import load_model
from chairpilot.simulation.emulators.whill import WhillDevice, WhillEmulator

link, out, mode = sys.argv[1], sys.argv[2], sys.argv[3]
dev = WhillDevice.from_model(load_model(), lockstep=mode == "lockstep")
truth = []
def recording(step, clock):
    def wrapped(**kw):
        frame = step(**kw)
        x, y, th = dev.chair.true_pose
        truth.append((clock(), x, y, th, dev.chair.true_velocity[0]))
        return frame
    return wrapped
dev.advance = recording(dev.advance, lambda: dev._lock_t)
dev.tick = recording(dev.tick, lambda: dev.chair.t)
emu = WhillEmulator(dev, link=link)
signal.signal(signal.SIGTERM, lambda *_: emu.stop())
emu.start()
print(emu.path, flush=True)
emu.wait(120)
emu.stop()
with open(out, "w") as f:
    json.dump(truth, f)
"""

TOL_MAX_M = 0.01  # max cross-track vs the simulated chair (the target)
TOL_RMS_M = 0.005
FINAL_MAX_M = 0.01  # final position error on the emulated WHILL (measured 0.74-0.81 cm)


def _start_emulator(work: Path, mode: str):
    link, truth = work / "whill-tty", work / "truth.json"
    proc = subprocess.Popen([sys.executable, "-c", EMULATOR, str(link), str(truth), mode],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline().strip()
    assert first.startswith("/dev/"), proc.stderr.read()
    return proc, link, truth


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=10)


def _truth_metrics(truth_file: Path, traj) -> dict:
    from chairpilot.runtime.metrics import evaluate

    q = np.array(json.loads(truth_file.read_text()))
    return evaluate(traj, t=q[:, 0], x=q[:, 1], y=q[:, 2], theta=q[:, 3], v=q[:, 4])


@pytest.mark.parametrize("path,controller", [("square", "pid"), ("door", "nn")])
def test_lockstep_whill_run_matches_the_simulation(tmp_path, path, controller):
    """A 4 m square: its corners and end are the 10 m task's; a latching neutral fails it too."""
    from chairpilot.hw_io.whill import WhillChair
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.trajectory import square_trajectory
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.simulation.harness import simulate_run

    design = load_design(DESIGN)
    name = path
    if path == "square":
        path = square_trajectory(side=4.0, limits=design.limits,
                                 wheelbase=design.geometry.wheelbase)
    sim = simulate_run(design, path, controller=controller).metrics
    failures = []
    for attempt in range(3):  # a reply later than T under load costs a stale-data stop
        work = tmp_path / f"attempt{attempt}"
        work.mkdir()
        emu, link, truth_file = _start_emulator(work, "lockstep")
        try:
            chair = WhillChair(str(link), ts=design.ts, read_timeout_s=design.ts,
                               ticks_per_rev=design.geometry.ticks_per_rev,
                               counter_bits=design.geometry.counter_bits)
            run = device_run(design, path, port=str(link), backend=chair,
                             controller=controller, clock=SimClock(design.ts))
        finally:
            _stop(emu)
        m = run.metrics
        if not m["completed"]:
            assert "stale encoder data" in m["reasons"], m  # timing only; anything else fails
            failures.append(m["reasons"])
            continue
        break
    else:
        pytest.fail(f"3 attempts stopped by timing (machine overloaded?): {failures}")
    assert m["device_trips"] == 0 and m["lost_frames"] == 0 and m["bad_frames"] == 0
    assert m["stopped_by"] == "runtime" and m["device_fault"] is None
    got = _truth_metrics(truth_file, run.trajectory)
    print(f"\n{name}/{controller}: WHILL max {100 * got['max_cross_track_m']:.3f} cm, rms "
          f"{100 * got['rms_cross_track_m']:.3f} cm, final "
          f"{100 * got['final_position_error_m']:.2f} cm; sim max "
          f"{100 * sim['max_cross_track_m']:.3f}, rms {100 * sim['rms_cross_track_m']:.3f}, "
          f"final {100 * sim['final_position_error_m']:.2f} cm")
    assert got["max_cross_track_m"] == pytest.approx(sim["max_cross_track_m"], abs=TOL_MAX_M)
    assert got["rms_cross_track_m"] == pytest.approx(sim["rms_cross_track_m"], abs=TOL_RMS_M)
    assert got["final_position_error_m"] <= FINAL_MAX_M
    if name == "door":
        assert not got["collision"] and got["min_door_clearance_m"] == pytest.approx(
            sim["min_door_clearance_m"], abs=TOL_MAX_M)


def _chairpilot(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "chairpilot.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def _emulate_cli(work: Path, *extra: str) -> tuple[subprocess.Popen, Path]:
    link = work / "whill-tty"
    proc = subprocess.Popen([sys.executable, "-m", "chairpilot.cli", "emulate", "--device",
                             "whill", "--port", str(link), "--duration", "60", *extra], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    first = proc.stdout.readline().strip()
    assert first.startswith("/dev/"), proc.stderr.read()
    return proc, link


def _main(capsys, *argv: str) -> tuple[int, str]:
    """The command in this process (its exit status and stderr): the exit status of the
    process itself is tested by test_run_refuses_a_wrong_encoder_scale_in_one_line."""
    from chairpilot.cli import main

    rc = main(list(argv))
    return rc, capsys.readouterr().err


@pytest.mark.parametrize("fault,expect", [("error@0", "error code 17 (0x11)"),
                                          ("silence@0", "no data set 1 within")])
def test_run_and_excite_refuse_a_chair_that_is_not_ready(tmp_path, capsys, fault, expect):
    emu, link = _emulate_cli(tmp_path, "--fault", fault)
    try:
        run = _main(capsys, "run", "--backend", "whill", "--port", str(link), "--design",
                    str(DESIGN), "--path", str(PATH_CSV), "--controller", "pid",
                    "--out", str(tmp_path / "run.json"))
        exc = _main(capsys, "excite", "--backend", "whill", "--port", str(link), "--duration",
                    "20", "--repeats", "1", "--out", str(tmp_path / "exc"))
    finally:
        _stop(emu)
    for (rc, err), name in ((run, "run"), (exc, "excite")):
        lines = [ln for ln in err.splitlines() if "note:" not in ln]
        assert rc == 2, err
        assert len(lines) == 1 and expect in lines[0] and lines[0].startswith(
            f"chairpilot {name}: error:"), err
    assert not (tmp_path / "run.json").exists()


def test_run_refuses_a_wrong_encoder_scale_in_one_line(tmp_path):
    model = tmp_path / "whill.toml"
    model.write_text("[backend.whill]\nticks_per_rev = 6283\n")
    run = _chairpilot("run", "--backend", "whill", "--port", "/dev/nonexistent", "--model",
                      str(model), "--design", str(DESIGN), "--path", str(PATH_CSV),
                      "--out", str(tmp_path / "run.json"))
    assert run.returncode == 2
    assert "ticks_per_rev = 6283" in run.stderr and run.stderr.count("\n") == 1


@pytest.mark.slow  # wall-clock real time in two processes (a loaded machine can starve either)
def test_run_cli_free_running_completes_and_power_loss_stops_with_its_name(tmp_path):
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.harness import simulate_run

    sim = simulate_run(load_design(DESIGN), str(PATH_CSV), controller="pid").metrics
    for attempt in range(3):
        work = tmp_path / f"ok{attempt}"
        work.mkdir()
        emu, link = _emulate_cli(work)
        try:
            run = _chairpilot("run", "--backend", "whill", "--port", str(link), "--design",
                              str(DESIGN), "--path", str(PATH_CSV), "--controller", "pid",
                              "--out", str(work / "run.json"))
        finally:
            _stop(emu)
        m = json.loads((work / "run.json").read_text())
        if run.returncode == 0:
            break
        assert "stale encoder data" in m["reasons"] or m["overruns"] > 0, run.stderr
    else:
        pytest.fail("3 attempts perturbed by timing")
    assert m["completed"] and m["device_trips"] == 0
    assert m["odometry_max_cross_track_m"] == pytest.approx(sim["odometry_max_cross_track_m"],
                                                            abs=0.02)
    for attempt in range(3):
        work = tmp_path / f"off{attempt}"
        work.mkdir()
        emu, link = _emulate_cli(work, "--fault", "power_off@5")
        t0 = time.monotonic()
        try:
            run = _chairpilot("run", "--backend", "whill", "--port", str(link), "--design",
                              str(DESIGN), "--path", str(PATH_CSV), "--controller", "pid",
                              "--out", str(work / "run.json"))
        finally:
            _stop(emu)
        m = json.loads((work / "run.json").read_text())
        if m.get("device_fault") and "power status 0" in m["device_fault"]:
            break
    else:
        pytest.fail(f"power loss never seen as such: {m.get('device_fault')}")
    lines = [ln for ln in run.stderr.splitlines() if "note:" not in ln]
    assert run.returncode == 1 and len(lines) == 1 and "power status 0" in lines[0]
    assert not m["completed"] and time.monotonic() - t0 < 30
