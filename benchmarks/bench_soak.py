"""Long runs do not slow down (D3): the loop's time per step at the start and at the end of a soak.

The loop drives laps of the 10 m square on the simulated chair (the small test design, the
network controller, lock-step on the simulated clock) for ``--seconds`` simulated seconds,
with the network adapting online (the loop's default) or not (``--fixed``). Prints, for the
tracking steps, the CPU time per step (``time.process_time``: another process on the machine
does not stretch it, a loop that slows down does) as the median of the first and the last
tenth and their ratio (the drift), the loop's own step timing (``result.timing.step``, wall
clock: median, p99 and p99/median), and the live memory allocated over the last
``--trace-s`` of tracking (tracemalloc; it slows Python about tenfold, so the timing comes
from the untraced part before it).

These are the wall- and CPU-clock figures of the soak tests (tests/runtime/test_soak.py and
tests/runtime/test_loop.py keep what cannot depend on the machine's load: completion, no fault,
no fallback, memory). Measured figures vary with the load of the machine: no assertion.

    .venv/bin/python benchmarks/bench_soak.py [--seconds 600] [--fixed] [--trace-s 60]

The one-hour figures of the earlier soak test: ``--seconds 3600 --trace-s 120`` (about 2 to 5
CPU-minutes).
"""

from __future__ import annotations

import argparse
import math
import time
import tracemalloc
from pathlib import Path

import numpy as np

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.loop import make_loop_config, run_loop
from chairpilot.runtime.trajectory import waypoint_trajectory
from chairpilot.simulation.sim_chair import SimChair

ROOT = Path(__file__).resolve().parents[1]
DESIGN_PATH = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
LAP = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]


def soak(design, seconds: float, *, trace_s: float, learning: bool) -> dict:
    """Drive ``seconds`` of laps; the CPU time of every tracking step before the traced part,
    the traced memory every 25 steps in it, the run's result."""
    n_laps = max(1, math.ceil(seconds / 75.0))  # a lap takes ~80 s at 0.5 m/s
    traj = waypoint_trajectory(np.array(LAP * n_laps + [(0.0, 0.0)]), limits=design.limits,
                               speed=0.5, name="laps")
    chair = SimChair(plant=design.plant, geometry=design.geometry, ts=design.ts,
                     limits=design.limits)
    cfg = make_loop_config(design, traj, controller="nn", adapt=learning)
    n_max = int((traj.duration + 30.0) / design.ts) + 10
    cpu = np.full(n_max, np.nan)
    mem = np.full(n_max, np.nan)
    t_trace = traj.duration - trace_s
    perf = time.process_time

    def on_record(rec):
        k = rec.k
        if k >= n_max or rec.mode != "running" or rec.ref_time >= traj.duration - 2.0:
            return
        if rec.ref_time < t_trace:
            cpu[k] = perf()
        else:
            if not tracemalloc.is_tracing():
                tracemalloc.start()
            if k % 25 == 0:
                mem[k] = tracemalloc.get_traced_memory()[0]

    try:
        res = run_loop(chair, cfg, clock=SimClock(design.ts), on_record=on_record,
                       keep_records=False)
    finally:
        tracemalloc.stop()
    per = np.diff(cpu)
    return {"result": res, "per_step": per[np.isfinite(per)], "mem": mem[np.isfinite(mem)],
            "duration": traj.duration}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="simulated seconds of laps")
    ap.add_argument("--trace-s", type=float, default=60.0,
                    help="the last seconds of tracking traced by tracemalloc")
    ap.add_argument("--fixed", action="store_true", help="the network not adapting online")
    args = ap.parse_args(argv)
    design = load_design(DESIGN_PATH)
    c0, w0 = time.process_time(), time.perf_counter()
    s = soak(design, args.seconds, trace_s=args.trace_s, learning=not args.fixed)
    cpu_s, wall_s = time.process_time() - c0, time.perf_counter() - w0
    res, ps, mem = s["result"], s["per_step"], s["mem"]
    q = max(50, len(ps) // 10)
    start, end = float(np.median(ps[:q])), float(np.median(ps[-q:]))
    step = res.timing.step
    growth = float(mem[-1] - mem[len(mem) // 3]) if len(mem) >= 3 else math.nan
    print(f"soak of {s['duration']:.0f} simulated s ({'fixed' if args.fixed else 'learning'}"
          f" network, {len(ps)} tracking steps timed): completed {res.events.completed}, "
          f"reasons {list(res.events.reasons)}")
    print(f"CPU per step: first tenth median {start * 1e6:.1f} us, last tenth {end * 1e6:.1f} "
          f"us, drift (last / first) {end / start:.2f}")
    print(f"loop step (wall): median {step.median * 1e6:.1f} us, p99 {step.p99 * 1e6:.1f} us, "
          f"max {step.max * 1e3:.2f} ms, p99 / median {step.p99 / step.median:.1f}")
    print(f"traced memory over the last {args.trace_s:g} s: growth after its first third "
          f"{growth / 1e3:.1f} kB ({len(mem)} samples)")
    print(f"run: {cpu_s:.1f} s CPU, {wall_s:.1f} s wall")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
