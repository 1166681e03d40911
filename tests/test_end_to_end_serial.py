"""End to end over a real pseudo-terminal, the emulated chair in ANOTHER PROCESS.

``chairpilot run --backend serial --port PTY`` against the emulator, versus the in-process
``chairpilot simulate`` on the same short path, design and (nominal) chair: the path-following
metrics, computed on the emulated chair's TRUE pose, agree within a stated tolerance. Then the
emulator process is killed mid-run: the run performs its controlled stop and exits cleanly.

Each run takes about 8 s of real time (a 6 s path plus arming and settling).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("serial")

ROOT = Path(__file__).resolve().parents[1]
PATH_CSV = ROOT / "tests" / "data" / "hw_io" / "short_path.csv"
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"  # a valid design, PID section

# The emulator process: the nominal simulated chair behind the protocol on a pty; it records the
# chair's true pose every period and dumps it as JSON when it is told to stop (SIGTERM).
EMULATOR = r"""
import json, signal, sys
from runtime.model import load_model
from hw_io.emulator import ChairDevice, Emulator

link, out = sys.argv[1], sys.argv[2]
dev = ChairDevice.from_model(load_model())
truth = []
tick = dev.tick
def recording_tick(*, now):
    frame = tick(now=now)
    x, y, th = dev.chair.true_pose
    truth.append((dev.chair.t, x, y, th, dev.chair.true_velocity[0]))
    return frame
dev.tick = recording_tick
emu = Emulator(dev, link=link)
signal.signal(signal.SIGTERM, lambda *_: emu.stop())
emu.start()
print(emu.path, flush=True)
emu.wait(60)
emu.stop()
with open(out, "w") as f:
    json.dump(truth, f)
"""

# tolerances of the serial run against the in-process simulation (same chair, same design): the
# serial path adds up to one period of transport delay, and real-time jitter (late cycles on a
# loaded machine) shifts the timing of the corner; measured on this 2-core machine under load:
# rms 3.2-5.4 cm vs 5.3 cm, max 11.6-16.6 cm vs 15.7 cm, final 0.4-1.4 cm vs 0.4 cm
TOL_RMS_M = 0.03
TOL_MAX_M = 0.06
TOL_FINAL_M = 0.05


def _require_pieces():
    for mod in ("hw_io.cli_sim", "runtime.loop", "runtime.metrics"):
        try:
            __import__(mod)
        except ImportError as exc:
            pytest.skip(f"{mod} is not available yet ({exc})")
    if not DESIGN.is_file():
        pytest.skip(f"{DESIGN} is missing")


def _realtime_priority() -> None:
    """In the child: raise the scheduling priority when allowed (as a real-time process on the
    chair would run); without the privilege, run as is."""
    try:
        os.nice(-10)
    except OSError:
        pass


def _chairpilot(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "design.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_realtime_priority, **kw)


def _start_emulator(tmp_path: Path):
    link, truth = tmp_path / "chair-tty", tmp_path / "truth.json"
    proc = subprocess.Popen([sys.executable, "-c", EMULATOR, str(link), str(truth)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=_realtime_priority)
    first = proc.stdout.readline().strip()
    assert first.startswith("/dev/"), proc.stderr.read()
    return proc, link, truth


def _run_serial(link: Path, out: Path) -> subprocess.Popen:
    return _chairpilot("run", "--backend", "serial", "--port", str(link), "--design",
                       str(DESIGN), "--path", str(PATH_CSV), "--controller", "pid",
                       "--out", str(out))


def test_serial_run_matches_the_simulation(tmp_path):
    _require_pieces()
    from runtime.artefact import load_design
    from runtime.metrics import evaluate
    from runtime.trajectory import load_path
    import numpy as np

    sim_out = tmp_path / "sim.json"
    sim = _chairpilot("simulate", "--design", str(DESIGN), "--path", str(PATH_CSV),
                      "--controller", "pid", "--out", str(sim_out))
    _, err = sim.communicate(timeout=120)
    assert sim.returncode == 0, err
    ref = json.loads(sim_out.read_text())

    # Real time on a shared machine: when the emulator or the loop process is starved for more
    # than 3T, the loop correctly performs its stale-data stop (S2) or its overrun fallback (S5)
    # and the run does not complete. Such an attempt is retried (at most 3 in all); any other
    # failure fails at once.
    failures = []
    for attempt in range(3):
        work = tmp_path / f"attempt{attempt}"
        work.mkdir()
        emu, link, truth_file = _start_emulator(work)
        try:
            run = _run_serial(link, work / "run.json")
            _, err = run.communicate(timeout=60)
        finally:
            emu.send_signal(signal.SIGTERM)
            emu.communicate(timeout=10)
        assert run.returncode == 0, err
        loop = json.loads((work / "run.json").read_text())
        if loop["completed"] and loop["fault_detected_s"] is None:
            break
        summary = {k: loop.get(k) for k in ("fault_detected_s", "reasons", "overruns",
                                            "missed_deadlines", "io_errors", "final_state")}
        # only a timing cause is retried: stale data or the deadline monitor's overruns (S5)
        assert "stale encoder data" in loop["reasons"] or loop["overruns"] > 0, summary
        failures.append(summary)
    else:
        pytest.fail(f"3 attempts stopped for timing (machine overloaded?): {failures}")

    design = load_design(DESIGN)
    traj = load_path(str(PATH_CSV), limits=design.limits, wheelbase=design.geometry.wheelbase)
    q = np.array(json.loads(truth_file.read_text()))
    got = evaluate(traj, t=q[:, 0], x=q[:, 1], y=q[:, 2], theta=q[:, 3], v=q[:, 4])
    print(f"\nserial vs sim: rms {got['rms_cross_track_m']:.4f} / {ref['rms_cross_track_m']:.4f}"
          f" m, max {got['max_cross_track_m']:.4f} / {ref['max_cross_track_m']:.4f} m, final "
          f"{got['final_position_error_m']:.4f} / {ref['final_position_error_m']:.4f} m")
    assert got["rms_cross_track_m"] == pytest.approx(ref["rms_cross_track_m"], abs=TOL_RMS_M)
    assert got["max_cross_track_m"] == pytest.approx(ref["max_cross_track_m"], abs=TOL_MAX_M)
    assert got["final_position_error_m"] == pytest.approx(ref["final_position_error_m"],
                                                          abs=TOL_FINAL_M)
    assert q[-1, 4] == 0.0  # the emulated chair ended at rest


def test_disconnect_mid_run_controlled_stop_and_clear_exit(tmp_path):
    """The device process dies while the chair is moving: the run does not hang or crash; it
    detects the stale data, stops, and exits with its metrics saying the run did not complete."""
    _require_pieces()
    emu, link, _ = _start_emulator(tmp_path)
    out = tmp_path / "run.json"
    run = _run_serial(link, out)
    try:
        time.sleep(2.5)  # arming (0.5 s) and well into the path
        assert run.poll() is None
        emu.kill()  # the device is gone, without a goodbye
        emu.communicate(timeout=10)
        t_kill = time.monotonic()
        stdout, err = run.communicate(timeout=15)
        exited_after = time.monotonic() - t_kill
    finally:
        if run.poll() is None:
            run.kill()
        if emu.poll() is None:
            emu.kill()
    print(f"\nrun exited {exited_after:.2f} s after the device died: {err.strip() or stdout}")
    assert exited_after < 10.0
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) <= 1
    if run.returncode == 0:
        m = json.loads(out.read_text())
        assert not m["completed"]
        assert m["fault_detected_s"] is not None
    else:
        assert run.returncode == 2 and err.strip()
        assert not out.exists() or not json.loads(out.read_text())["completed"]
    assert not os.path.exists(link) or not os.path.realpath(link).startswith("/dev/pts")
