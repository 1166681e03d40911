"""Closed-loop simulation throughput in chair-steps per second.

* single: the full runtime loop (chairpilot.runtime.loop.run_loop: odometry, tracker, supervisor, limits,
  drive, gate) over the simulated chair (chairpilot.simulation.sim_chair), as ``chairpilot simulate`` runs it;
* batched: chairpilot.simulation.batch.simulate_batch -- the runtime's drive step broadcast over N plants
  of the family -- for several N.

Prints the figures; no assertion. Run: ``.venv/bin/python benchmarks/bench_closed_loop.py``.
"""

from __future__ import annotations

import argparse
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=None)
    ap.add_argument("--batches", default="1,10,100,1000")
    args = ap.parse_args(argv)
    from bench_montecarlo import trained_design

    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import family_plants
    from chairpilot.simulation.harness import simulate_run
    from chairpilot.simulation.plant import SampledPlant
    from chairpilot.simulation.family import PlantFamily
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import door_trajectory

    design = trained_design(args.design)
    model = load_model()
    traj = door_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    print(f"path: door ({traj.duration:.1f} s of reference)")
    for ctrl in ("pid", "nn"):
        t = time.perf_counter()
        run = simulate_run(design, traj, controller=ctrl)
        el = time.perf_counter() - t
        steps = run.metrics["steps"]
        print(f"single, full runtime loop + sim chair, {ctrl}: {steps} steps in {el:.2f} s = "
              f"{steps / el:,.0f} chair-steps/s (step median "
              f"{run.metrics['step_us_median']:.0f} us)")
    fam = PlantFamily(design.plant, model.uncertainty)
    for n in (int(x) for x in args.batches.split(",")):
        plants = family_plants(fam, n_corners=0, n_samples=n, seed=1)
        sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
        for ctrl in ("pid", "nn"):
            t = time.perf_counter()
            res = simulate_batch(design, sp, traj, controller=ctrl)
            el = time.perf_counter() - t
            print(f"batched N={n:5d}, {ctrl}: {res.steps} periods in {el:.2f} s = "
                  f"{n * res.steps / el:,.0f} chair-steps/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
