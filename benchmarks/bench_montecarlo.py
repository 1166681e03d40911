"""Monte Carlo throughput: N plants of the uncertainty family over the 10 m square, batched.

Target: 1,000 plants in under 60 s on a 2-core machine. Prints the time (and chair-steps/s);
no assertion. Needs a trained design: ``--design build/design.json`` (default: train one with
the main job's training stage into a temporary directory first).
Run: ``.venv/bin/python benchmarks/bench_montecarlo.py [--plants 1000] [--controller nn]``.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def trained_design(path: str | None):
    """Load ``path`` or produce a trained design with the main job's stages."""
    from chairpilot.runtime.artefact import load_design

    if path:
        return load_design(path)
    from chairpilot.design.report import experiments as ex
    from chairpilot.runtime.model import load_model

    out = Path(tempfile.mkdtemp(prefix="chairpilot-bench-"))
    t = time.perf_counter()
    design, _ = ex.training_stage(ex.design_stage(load_model(), out), out, seed=0)
    print(f"(design + training for the benchmark: {time.perf_counter() - t:.1f} s)")
    return design


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=None)
    ap.add_argument("--plants", type=int, default=1000)
    ap.add_argument("--controller", choices=("nn", "pid"), default="nn")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import family_plants
    from chairpilot.simulation.plant import SampledPlant
    from chairpilot.simulation.family import PlantFamily
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import square_trajectory

    design = trained_design(args.design)
    model = load_model()
    t0 = time.perf_counter()
    fam = PlantFamily(design.plant, model.uncertainty)
    nc = args.plants // 5
    plants = family_plants(fam, n_corners=nc, n_samples=args.plants - nc, seed=args.seed)
    sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    traj = square_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    t1 = time.perf_counter()
    res = simulate_batch(design, sp, traj, controller=args.controller, record_every=2)
    t2 = time.perf_counter()
    n = res.n_plants
    print(f"plants: {n} ({nc} corners + {n - nc} samples), controller {args.controller}, "
          f"10 m square, {res.steps} periods of {design.ts * 1e3:.0f} ms "
          f"({res.steps * design.ts:.0f} s simulated each)")
    print(f"family sampling + ZOH stacking: {t1 - t0:.2f} s")
    print(f"batched closed-loop simulation + metrics: {t2 - t1:.2f} s "
          f"({n * res.steps / (t2 - t1):,.0f} chair-steps/s)")
    print(f"total for {n} plants: {t2 - t0:.2f} s (target < 60 s)")
    m = res.metrics
    print(f"completed: {m['completed'].mean() * 100:.1f} %, max cross-track median "
          f"{100 * float(sorted(m['max_cross_track_m'])[n // 2]):.1f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
