"""D3: long runs do not degrade -- no memory growth (tracemalloc), and online learning that
stays bounded (output peaks and tracking error do not grow). The loop time per step (no drift)
is a clock figure, which the machine's load moves: benchmarks/bench_soak.py prints it.

The loop drives laps of the 10 m square on the simulated chair. The default runs are one
simulated minute and twenty minutes of learning; the full hour and three hours of learning are
``-m slow``.
"""

from __future__ import annotations

import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from chairpilot.simulation.sim_chair import SimChair
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.loop import make_loop_config, run_loop
from chairpilot.runtime.trajectory import waypoint_trajectory

DESIGN = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")


def _laps_path(seconds: float, *, speed: float = 0.5, laps: int | None = None):
    """Laps of the 10 m square at 0.5 m/s lasting at least ``seconds`` (a lap takes ~80 s), or
    ``laps`` of them at ``speed``; the single square with its last leg cut short for a run under
    78 s."""
    lap = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
    n = laps if laps is not None else max(1, math.ceil(seconds / 75.0))
    pts = np.array(lap * n + [(0.0, 0.0)]) if seconds > 78.0 else np.array(
        [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0), (0.0, 8.0)])
    return waypoint_trajectory(pts, limits=DESIGN.limits, speed=speed, name="laps")


def _soak(seconds: float, *, trace_s: float) -> dict:
    """Drive ``seconds`` of laps; tracemalloc traces only the last ``trace_s`` of driving
    (tracing slows Python ~10x)."""
    traj = _laps_path(seconds)
    chair = SimChair(plant=DESIGN.plant, geometry=DESIGN.geometry, ts=DESIGN.ts,
                     limits=DESIGN.limits)
    cfg = make_loop_config(DESIGN, traj, controller="nn")
    n_max = int((traj.duration + 30.0) / DESIGN.ts) + 10
    mem = np.full(n_max, np.nan)
    t_trace = traj.duration - trace_s
    count = [0]

    def on_record(rec):
        k = count[0]
        if k < n_max:
            tracking = rec.mode == "running" and rec.ref_time < traj.duration - 2.0
            if tracking and rec.ref_time >= t_trace:
                if not tracemalloc.is_tracing():
                    tracemalloc.start()
                if k % 25 == 0:
                    mem[k] = tracemalloc.get_traced_memory()[0]
        count[0] = k + 1

    try:
        res = run_loop(chair, cfg, clock=SimClock(DESIGN.ts), on_record=on_record,
                       keep_records=False)
    finally:
        tracemalloc.stop()
    n = min(count[0], n_max)
    m = mem[:n][np.isfinite(mem[:n])]
    return {"result": res, "mem": m, "n": n, "duration": traj.duration}


def _check(s: dict, *, max_growth_bytes: float) -> None:
    res = s["result"]
    assert res.events.completed, res.events.reasons
    assert res.records == ()  # nothing kept per step
    mem = s["mem"]
    assert len(mem) >= 10
    # live memory allocated since tracing began: flat after the first third of the window
    growth = float(mem[-1] - mem[len(mem) // 3])
    assert growth < max_growth_bytes, f"memory grew by {growth / 1e3:.0f} kB"


def test_soak_one_simulated_minute():
    s = _soak(60.0, trace_s=10.0)
    assert s["duration"] > 55.0
    _check(s, max_growth_bytes=32e3)


@pytest.mark.slow
def test_soak_one_simulated_hour():
    s = _soak(3600.0, trace_s=120.0)
    assert s["duration"] >= 3600.0
    _check(s, max_growth_bytes=32e3)  # the loop time per step over the hour (no drift):
    # benchmarks/bench_soak.py --seconds 3600 --trace-s 120


# ---------------------------------------------------------------------------- learning (D3)


def _learning_soak(seconds: float, *, window_s: float = 120.0, trace_s: float = 30.0,
                   speed: float = 0.5, laps: int | None = None) -> dict:
    """Drive ``seconds`` of laps with the adapting network; per window of ``window_s``: the
    peak loop outputs |u_v|, |u_w| and the largest true cross-track error; the end-of-run
    metrics streamed (MetricsStream) as a long run computes them; tracemalloc over the last
    ``trace_s`` of tracking (the loop, the stream and this probe's fixed buffers)."""
    from chairpilot.runtime.metrics import MetricsStream, extended_path, point_to_polyline

    traj = _laps_path(seconds, speed=speed, laps=laps)
    chair = SimChair(plant=DESIGN.plant, geometry=DESIGN.geometry, ts=DESIGN.ts,
                     limits=DESIGN.limits)
    cfg = make_loop_config(DESIGN, traj, controller="nn")
    stream = MetricsStream(traj)
    path = extended_path(traj.path_xy)
    per = int(round(window_s / DESIGN.ts))
    buf = np.zeros((per, 2))
    windows: list[tuple[float, float, float]] = []
    state = {"k": 0, "uv": 0.0, "uw": 0.0}
    mem: list[tuple[float, int]] = []
    t_trace = traj.duration - trace_s

    def on_record(rec):
        q = chair.true_pose
        stream.add(rec.t, rec.ref_time, q[0], q[1], q[2], chair.true_velocity[0])
        if rec.mode != "running":
            return
        k = state["k"]
        buf[k] = q[0], q[1]
        state["uv"] = max(state["uv"], abs(rec.u_v))
        state["uw"] = max(state["uw"], abs(rec.u_w))
        state["k"] = k + 1
        if k + 1 == per:
            windows.append((state["uv"], state["uw"],
                            float(np.max(point_to_polyline(buf, path)))))
            state.update(k=0, uv=0.0, uw=0.0)
        if rec.ref_time >= t_trace and rec.ref_time < traj.duration - 2.0:
            if not tracemalloc.is_tracing():
                tracemalloc.start()
            if rec.k % 100 == 0:
                mem.append((rec.t, tracemalloc.get_traced_memory()[0]))

    try:
        res = run_loop(chair, cfg, clock=SimClock(DESIGN.ts), on_record=on_record,
                       keep_records=False)
    finally:
        tracemalloc.stop()
    return {"result": res, "windows": np.array(windows), "mem": np.array(mem, dtype=float),
            "metrics": stream.result(aborted=not res.events.completed)}


def _check_learning(s: dict) -> None:
    res, w = s["result"], s["windows"]
    assert res.events.completed and res.events.fault_detected_s is None
    assert not bool(res.state.drive.fallback)  # the network never fell back (S7)
    assert len(w) >= 8
    first, last = w[1], w[-1]  # (the first window holds the start-up)
    print(f"\nwindows of {len(w)}: peak |u_v| {first[0]:.3f} -> {last[0]:.3f}, |u_w| "
          f"{first[1]:.3f} -> {last[1]:.3f}, max cross-track {100 * first[2]:.2f} -> "
          f"{100 * last[2]:.2f} cm; metrics rms {100 * s['metrics']['rms_cross_track_m']:.2f} cm")
    # output peaks and tracking error do not grow (D3)
    assert np.all(w[1:, 0] <= 1.15 * first[0] + 0.02) and np.all(w[1:, 1] <= 1.15 * first[1] + 0.02)
    assert np.all(w[1:, 2] <= 1.25 * first[2] + 0.005)
    assert s["metrics"]["max_cross_track_m"] < 0.1
    # memory: flat; the growth over the traced window, per hour, far below 10 MB/h
    m = s["mem"]
    assert len(m) >= 8
    rate = np.polyfit(m[:, 0], m[:, 1], 1)[0] * 3600.0  # [bytes per hour]
    print(f"traced memory growth {rate / 1e6:.3f} MB/h over {m[-1, 0] - m[0, 0]:.0f} s")
    assert rate < 10e6


def test_soak_twenty_simulated_minutes_of_learning():
    # two-minute windows (six corners each), ten of them
    _check_learning(_learning_soak(1200.0))


@pytest.mark.slow
def test_soak_three_simulated_hours_of_learning():
    # the longest run a path may ask for lasts 3 h and is at most 5000 m long (3 h at 0.5 m/s
    # would need 5400 m): 104 laps at 0.4 m/s, 4160 m in 2 h 59 min
    _check_learning(_learning_soak(3 * 3600.0, window_s=600.0, trace_s=120.0, speed=0.4,
                                   laps=104))
