"""Benchmark: the physics chair (MuJoCo) in simulated seconds per wall second (target >= 50x).

One chair of the paper's model (default physical sections), driven in lock-step by the loop's
period as the runtime does (read -> write every ts), on a flat floor and on the physics-check
course (a 6 degree ramp, a 1.5 cm threshold, an obstacle and a friction patch); then the whole
``simulate --backend physics`` run of the square with the small test design (the loop, the
supervisor and the metrics included). Prints the figures.

    .venv/bin/python benchmarks/bench_physics.py [--seconds 60]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from chairpilot.hw_io.base import Command
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.model import load_model
from chairpilot.runtime.world import World, load_world
from chairpilot.simulation.harness import simulate_run
from chairpilot.simulation.physics.chair import PhysicsChair, dc_gain

ROOT = Path(__file__).resolve().parents[1]


def backend_speed(world: World, seconds: float) -> tuple[float, float]:
    """Simulated seconds per wall second and per CPU second of this process, of the backend
    alone (reads and writes every ts). On a shared machine the CPU figure is the one that says
    what the code costs; the wall figure is what this run got."""
    model = load_model()
    u = np.linalg.solve(dc_gain(model.plant), [0.5, 0.2])
    chair = PhysicsChair.from_model(model, world=world)
    chair.configure()
    chair.activate()
    ts, t = model.ts, 0.0
    n = int(seconds / ts)
    cmd = Command(float(u[0]), float(u[1]), True)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(n):
        chair.read(t, ts)
        chair.write(t, ts, cmd)
        t += ts
    return n * ts / (time.perf_counter() - t0), n * ts / (time.process_time() - c0)


def loop_speed() -> tuple[float, float, dict]:
    """The square through the loop on the physics chair: (simulated s, x real time, metrics)."""
    design = load_design(ROOT / "tests" / "data" / "sim" / "design_minimal.json")
    chair = PhysicsChair.from_model(load_model(), ts=design.ts)
    t0 = time.perf_counter()
    run = simulate_run(design, "square", controller="pid", chair=chair)
    wall = time.perf_counter() - t0
    return float(run.t[-1]), float(run.t[-1]) / wall, run.metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="simulated seconds per case")
    args = ap.parse_args()
    course = load_world(ROOT / "tests" / "data" / "worlds" / "ramp_course.toml")
    for name, world in (("flat floor", World()), ("ramp course", course)):
        wall, cpu = backend_speed(world, args.seconds)
        print(f"physics backend, {name}: {wall:.0f}x real time on the wall clock, {cpu:.0f}x "
              "per CPU second (target >= 50x)")
    sim_s, speed, m = loop_speed()
    print(f"simulate --backend physics, square ({sim_s:.0f} s simulated, loop + supervisor + "
          f"metrics): {speed:.0f}x real time; max cross-track {100 * m['max_cross_track_m']:.2f} "
          f"cm, max slip {1e3 * m['max_slip_mps']:.1f} mm/s, min wheel load "
          f"{m['min_wheel_load_n']:.0f} N")


if __name__ == "__main__":
    main()
