"""End to end over a real pseudo-terminal, the emulated chair in ANOTHER PROCESS.

Three runs of the short path (tests/data/hw_io/short_path.csv, design_minimal.json, PID, the
nominal chair), each evaluated on the emulated chair's TRUE pose, recorded in the emulator
process:

1. **Lock-step** (deterministic): the emulator advances its chair one period per received
   set-point (``--lockstep``, a test mode) and the host runs the loop on a simulated clock
   (:func:`chairpilot.hw_io.device_run.device_run` with ``SimClock``). This is the call sequence of
   ``chairpilot simulate`` (read(t_k), write(t_k), read(t_k+1) on the same SimChair), only
   through the protocol, so the metrics must agree with the in-process simulation to within
   float32 set-point quantisation (and a rare frame missed under load): measured 0-6 µm apart;
   tolerance 1 mm.
2. **Free-running real time** (``chairpilot run --backend serial`` against the real-time
   emulator): the device applies each set-point at the start of its next period, one period
   after the measurement it was computed from (the protocol's transport delay; the simulation
   has none), and wall-clock stalls of either process perturb the timing. Measured on this
   2-core machine under load (load average ~3): rms 1.32-1.36 cm vs 1.40 cm, max 3.75-4.07 cm
   vs 3.91 cm, final 1.55-1.65 cm vs 1.59 cm. Stated tolerance: 1.5 / 2.5 / 2.5 cm.
3. **Disconnect**: the emulator process is killed mid-run: the loop's controlled stop, one
   line on stderr saying truthfully who stops the chair (the device's own watchdog: nothing the
   host sends arrives any more), exit status 1 (the task ran and failed), metrics written,
   prompt exit.
"""

from __future__ import annotations

import json
import os
import select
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

# The emulator process: the nominal simulated chair behind the protocol on a pty (argv[3]:
# "lockstep" or "free"); it records the chair's true pose after every period and dumps it as
# JSON when it is told to stop (SIGTERM). It prints "moving" once its chair is MOVING_X along
# the path's first leg (at the path's speed by then): the disconnect test waits for that line,
# not for a wall-clock time that a loaded machine stretches.
MOVING_X = 0.4  # [m] of the first leg's 1.2 m, driven at 0.6 m/s (reached after 0.23 m at 0.8 m/s²)
EMULATOR = r"""
import json, signal, sys
from chairpilot.runtime.model import load_model
from chairpilot.simulation.emulators.serial import ChairDevice, Emulator

link, out, mode = sys.argv[1], sys.argv[2], sys.argv[3]
dev = ChairDevice.from_model(load_model(), lockstep=mode == "lockstep")
truth, moving = [], []
def recording(step):
    def wrapped(**kw):
        frame = step(**kw)
        x, y, th = dev.chair.true_pose
        truth.append((dev.chair.t, x, y, th, dev.chair.true_velocity[0]))
        if not moving and x >= MOVING_X:
            moving.append(dev.chair.t)
            print("moving", flush=True)
        return frame
    return wrapped
dev.tick, dev.advance = recording(dev.tick), recording(dev.advance)
emu = Emulator(dev, link=link)
signal.signal(signal.SIGTERM, lambda *_: emu.stop())
emu.start()
print(emu.path, flush=True)
emu.wait(60)
emu.stop()
with open(out, "w") as f:
    json.dump(truth, f)
""".replace("MOVING_X", repr(MOVING_X))

TOL_LOCKSTEP_M = 1e-3  # float32 set-points, a rare missed frame (measured 0-6 µm)
TOL_RMS_M = 0.015  # free-running, see the module docstring
TOL_MAX_M = 0.025
TOL_FINAL_M = 0.025
EXIT_BOUND_S = 3.0  # disconnect -> exit; measured 0.6-0.9 s (stale 3T, latch 25T, +0.3 s)


def _realtime_priority() -> None:
    """In the child: raise the scheduling priority when allowed (as a real-time process on the
    chair would run); without the privilege, run as is."""
    try:
        os.nice(-10)
    except OSError:
        pass


def _chairpilot(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "chairpilot.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_realtime_priority)


def _start_emulator(work: Path, mode: str):
    link, truth = work / "chair-tty", work / "truth.json"
    proc = subprocess.Popen([sys.executable, "-c", EMULATOR, str(link), str(truth), mode],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_realtime_priority)
    first = proc.stdout.readline().strip()
    assert first.startswith("/dev/"), proc.stderr.read()
    return proc, link, truth


def _wait_until_moving(emu: subprocess.Popen, run: subprocess.Popen) -> bool:
    """True once the emulator says its chair is MOVING_X into the path; False when the run
    ended before that (it stopped for timing: the caller retries)."""
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        if run.poll() is not None:
            return False
        ready, _, _ = select.select([emu.stdout], [], [], 0.2)
        if ready:
            line = emu.stdout.readline().strip()
            assert line == "moving", (line, emu.stderr.read() if not line else "")
            return True
    pytest.fail("the emulated chair was not moving 60 s after the run started")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=10)


def _truth_metrics(truth_file: Path) -> dict:
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.metrics import evaluate
    from chairpilot.runtime.trajectory import load_path

    design = load_design(DESIGN)
    traj = load_path(str(PATH_CSV), limits=design.limits, wheelbase=design.geometry.wheelbase)
    q = np.array(json.loads(truth_file.read_text()))
    m = evaluate(traj, t=q[:, 0], x=q[:, 1], y=q[:, 2], theta=q[:, 3], v=q[:, 4])
    m["final_speed"] = float(q[-1, 4])
    return m


@pytest.fixture(scope="module")
def sim_metrics():
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.harness import simulate_run

    return simulate_run(load_design(DESIGN), str(PATH_CSV), controller="pid").metrics


def _compare(got: dict, ref: dict, label: str) -> str:
    keys = ("rms_cross_track_m", "max_cross_track_m", "final_position_error_m")
    return f"{label} vs sim: " + ", ".join(f"{k.split('_')[0]} {100 * got[k]:.4f} / "
                                            f"{100 * ref[k]:.4f} cm" for k in keys)


def test_lockstep_serial_run_matches_the_simulation(tmp_path, sim_metrics):
    """Deterministic: the same loop on a simulated clock, through the protocol, gives the
    simulation's metrics (float32 set-points are the only difference)."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.clock import SimClock
    from chairpilot.hw_io.device_run import device_run

    design = load_design(DESIGN)
    emu, link, truth_file = _start_emulator(tmp_path, "lockstep")
    try:
        run = device_run(design, str(PATH_CSV), port=str(link), controller="pid",
                         clock=SimClock(design.ts), read_timeout_s=design.ts)
    finally:
        _stop(emu)
    m = run.metrics
    assert m["completed"] and m["fault_detected_s"] is None, m
    assert m["lost_frames"] == 0 and m["bad_frames"] == 0 and not m["disconnected"]
    got = _truth_metrics(truth_file)
    print("\n" + _compare(got, sim_metrics, "lock-step serial"))
    for key in ("rms_cross_track_m", "max_cross_track_m", "final_position_error_m"):
        assert got[key] == pytest.approx(sim_metrics[key], abs=TOL_LOCKSTEP_M), key
    assert got["final_speed"] == 0.0
    # no ground truth over the line: the run's own tracking metrics are the odometry's, and
    # they equal the simulation's odometry metrics (same loop, same frames)
    assert m["metrics_source"] == "odometry" and m["ground_truth"] is False
    assert not {"rms_cross_track_m", "max_cross_track_m", "final_position_error_m"} & set(m)
    assert sim_metrics["metrics_source"] == "ground_truth"
    for key in ("odometry_rms_cross_track_m", "odometry_max_cross_track_m",
                "odometry_final_position_error_m"):
        assert m[key] == pytest.approx(sim_metrics[key], abs=TOL_LOCKSTEP_M), key
    assert m["stopped_by"] == "runtime" and m["baudrate"] == 115200
    # the same sequence of periods, up to a few: on a loaded machine a reply that comes later
    # than the host's read timeout costs the host a period (measured once: 463 vs 466), while
    # the lock-stepped chair does not move on without a set-point (metrics above still agree)
    assert abs(m["steps"] - sim_metrics["steps"]) <= 5


@pytest.mark.slow  # wall-clock real time on both sides: on a loaded 2-core machine the OS can
# starve either process for > 3T (measured: up to 134 ms), and the supervisor then correctly stops
# the chair. The deterministic lock-step comparison above runs by default; this one with -m slow.
def test_free_running_serial_run_completes_the_path(tmp_path, sim_metrics):
    """Real time, both processes free-running: the path is completed and the metrics stay
    within the stated (looser) tolerance of the simulation."""
    # On a shared machine, a process starved for more than 3T correctly triggers the loop's
    # stale-data stop (S2) or its overrun fallback (S5), and a host starved for more than 5T
    # lets the device's watchdog brake (H5); such a run failed (exit status 1) and the attempt
    # is retried (at most 3 in all); any other failure fails at once.
    failures = []
    for attempt in range(3):
        work = tmp_path / f"attempt{attempt}"
        work.mkdir()
        emu, link, truth_file = _start_emulator(work, "free")
        try:
            run = _chairpilot("run", "--backend", "serial", "--port", str(link), "--design",
                              str(DESIGN), "--path", str(PATH_CSV), "--controller", "pid",
                              "--out", str(work / "run.json"))
            _, err = run.communicate(timeout=60)
        finally:
            _stop(emu)
        loop = json.loads((work / "run.json").read_text())
        assert run.returncode == (0 if loop["completed"] else 1), err
        if not (loop["completed"] and loop["fault_detected_s"] is None):
            failures.append(_timing_failure(loop))
            continue
        got = _truth_metrics(truth_file)
        print("\n" + _compare(got, sim_metrics, f"free-running serial (attempt {attempt})"))
        errors = {k: got[k] - sim_metrics[k] for k, tol in (
            ("rms_cross_track_m", TOL_RMS_M), ("max_cross_track_m", TOL_MAX_M),
            ("final_position_error_m", TOL_FINAL_M)) if abs(got[k] - sim_metrics[k]) > tol}
        if not errors:
            break
        # a completed run outside the tolerance is retried only when the host loop itself was
        # starved (overruns / skipped deadlines: its loop time then misreads the period of the
        # frames it receives); a run without any host stall must be within the tolerance
        assert loop["overruns"] > 0 or loop["missed_deadlines"] > 0, (errors, loop)
        failures.append({"outside tolerance": errors, "overruns": loop["overruns"]})
    else:
        pytest.fail(f"3 attempts perturbed by timing (machine overloaded?): {failures}")
    assert loop["device_trips"] == 0 and loop["lost_frames"] <= 0.05 * loop["encoder_frames"]
    assert got["final_speed"] == 0.0  # the emulated chair ended at rest


def _timing_failure(loop: dict) -> dict:
    """The summary of a run that stopped for a timing cause (else the assertion fails)."""
    summary = {k: loop.get(k) for k in ("fault_detected_s", "reasons", "overruns",
                                        "missed_deadlines", "device_trips", "final_state")}
    assert ("stale encoder data" in loop["reasons"] or loop["overruns"] > 0
            or loop["device_trips"] > 0), summary
    return summary


def test_disconnect_mid_run_controlled_stop_and_clear_exit(tmp_path):
    """The device process dies while the chair is moving: no hang, no crash; the loop stops,
    the metrics and log are written, ONE line on stderr names the device and the time and says
    that the device's own watchdog (not the runtime) stops the chair, exit status 1 (the task
    ran and failed), promptly."""
    failures = []
    for attempt in range(3):  # a run that stopped for timing before the kill is retried
        work = tmp_path / f"attempt{attempt}"
        work.mkdir()
        emu, link, _ = _start_emulator(work, "free")
        out, log = work / "run.json", work / "run.csv"
        run = _chairpilot("run", "--backend", "serial", "--port", str(link), "--design",
                          str(DESIGN), "--path", str(PATH_CSV), "--controller", "pid",
                          "--out", str(out), "--log", str(log))
        try:
            # well into the path, at speed (however long the CLI takes to start on a loaded
            # machine), so the stale-data stop lasts past the 25T latch (S2) and the fault latches
            if not _wait_until_moving(emu, run) or run.poll() is not None:
                run.communicate(timeout=10)
                failures.append(_timing_failure(json.loads(out.read_text())))
                continue
            emu.kill()  # the device is gone, without a goodbye
            emu.communicate(timeout=10)
            t_kill = time.monotonic()
            stdout, err = run.communicate(timeout=15)
            exited_after = time.monotonic() - t_kill
            break
        finally:
            if run.poll() is None:
                run.kill()
            if emu.poll() is None:
                emu.kill()
            emu.communicate(timeout=10)
    else:
        pytest.fail(f"3 attempts stopped for timing before the disconnect: {failures}")
    print(f"\nrun exited {exited_after:.2f} s after the device died: {err.strip()}")
    assert run.returncode == 1
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("chairpilot run: failed: serial device ")
    assert str(link) in lines[0] and "disconnected at t = " in lines[0]
    # the runtime's stop cannot reach a device that is gone: the line says who stops the chair
    assert "the chair was stopped" not in lines[0]
    assert "device's own brake on its 100 ms command watchdog" in lines[0]
    assert "cannot confirm" in lines[0]
    assert exited_after < EXIT_BOUND_S
    m = json.loads(out.read_text())
    assert m["completed"] is False and m["disconnected"] is True
    assert m["stopped_by"] == "device_watchdog" and m["metrics_source"] == "odometry"
    # odometry metrics up to the disconnect (no ground truth on this side of the line)
    assert m["odometry_max_cross_track_m"] < 0.05 and "max_cross_track_m" not in m
    assert m["final_state"] == "fault" and "stale encoder data" in m["reasons"]
    t_disc, t_fault = m["disconnect_t_s"], m["fault_detected_s"]
    assert 0.5 < t_disc < 5.0
    assert 0.0 < t_fault - t_disc <= 0.2  # stale after 3T (S2), plus scheduling slack
    from chairpilot.runtime.log import read_log

    cols = read_log(log)
    assert cols["t"][-1] >= t_fault and not cols["enable"][-1]
    # the device is gone (its pty closed with it; the link's /dev/pts number may already be
    # another process's: the suite's other worker opens ptys too)
    assert emu.poll() is not None
