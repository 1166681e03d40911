"""Monte Carlo on Dask: 10^5 plants of the family over the 10 m square, and the scaling per worker.

Target: 10^5 plants within 10 minutes on this 2-core machine. Two measurements, each a fresh
LocalCluster of worker processes (cluster start-up timed apart):

1. scaling: ``--scaling-plants`` plants (default 4,000) on 1 worker and on 2 workers: the
   throughput per worker [plants/s] and the speed-up of the second worker;
2. the full run: ``--plants`` plants (default 10^5) on ``--workers`` workers (default 2), with
   its wall time against the 10-minute target (``--plants 10000`` for a short run; the printed
   extrapolation to 10^5 is labelled as one).

Prints figures; no assertion. The design: ``--design`` (default: the trained design of the test
data, ``tests/data/designs/trained.json``).
Run: ``.venv/bin/python benchmarks/bench_montecarlo_dask.py [--plants 100000] [--controller nn]
[--chunk 1000] [--workers 2] [--scaling-plants 4000] [--skip-scaling]``.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_DESIGN = ROOT / "tests" / "data" / "designs" / "trained.json"
TARGET_S = 600.0
TARGET_PLANTS = 100_000


def _run(design, traj, spec, workers: int) -> tuple[object, float]:
    """One Monte Carlo on a fresh LocalCluster of ``workers`` processes; (result, start-up s)."""
    from chairpilot.simulation.distributed import SchedulerSpec, open_client, run_montecarlo

    t0 = time.perf_counter()
    with open_client(SchedulerSpec("processes"), workers=workers) as client:
        startup = time.perf_counter() - t0
        res = run_montecarlo(design, traj, spec, client=client, scheduler="processes")
    return res, startup


def _line(label: str, res, startup: float) -> str:
    n, w = res.n_done, res.n_workers
    return (f"{label}: {n} plants on {w} worker{'s' if w > 1 else ''} in {res.time_s:.1f} s "
            f"(+{startup:.1f} s cluster start): {n / res.time_s:.1f} plants/s, "
            f"{n / res.time_s / w:.1f} plants/s per worker, "
            f"{1e3 * res.worker_time_s / max(n, 1):.2f} ms of worker time per plant"
            + ("" if res.complete else f"  [NOT complete: {res.stopped}]"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=str(DEFAULT_DESIGN))
    ap.add_argument("--plants", type=int, default=TARGET_PLANTS)
    ap.add_argument("--controller", choices=("nn", "pid"), default="nn")
    # as chairpilot montecarlo (measured: chunks of 2000 were 1.5x slower)
    ap.add_argument("--chunk", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scaling-plants", type=int, default=4000)
    ap.add_argument("--skip-scaling", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.trajectory import square_trajectory
    from chairpilot.simulation.distributed import MonteCarloSpec

    design = load_design(args.design)
    traj = square_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    print(f"design {args.design}, controller {args.controller}, 10 m square "
          f"({traj.duration:.0f} s + 3 s tail at {design.ts * 1e3:.0f} ms), chunks of "
          f"{args.chunk}, {os.cpu_count()} CPUs, load average "
          f"{', '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if not args.skip_scaling:
        n = args.scaling_plants
        chunk = min(args.chunk, max(1, n // 4))
        spec = MonteCarloSpec(n_plants=n, seed=args.seed, controller=args.controller,
                              chunk=chunk)
        rates = {}
        for w in (1, 2):
            res, startup = _run(design, traj, spec, w)
            rates[w] = res.n_done / res.time_s
            print(_line(f"scaling ({chunk} per chunk)", res, startup), flush=True)
        print(f"speed-up of 2 workers over 1: {rates[2] / rates[1]:.2f}x "
              f"(efficiency {50 * rates[2] / rates[1]:.0f} %)")
    spec = MonteCarloSpec(n_plants=args.plants, seed=args.seed, controller=args.controller,
                          chunk=args.chunk)
    res, startup = _run(design, traj, spec, args.workers)
    print(_line("full run", res, startup), flush=True)
    total = res.time_s + startup
    if args.plants >= TARGET_PLANTS:
        verdict = "met" if total <= TARGET_S and res.complete else "NOT met"
        print(f"{args.plants} plants in {total:.1f} s wall: target {TARGET_PLANTS} within "
              f"{TARGET_S:.0f} s {verdict}")
    else:
        est = startup + res.time_s * TARGET_PLANTS / max(res.n_done, 1)
        print(f"EXTRAPOLATED (not measured): {TARGET_PLANTS} plants at this rate would take "
              f"about {est:.0f} s on {res.n_workers} workers (target {TARGET_S:.0f} s)")
    import numpy as np

    s = res.metrics["max_cross_track_m"][res.done]
    c = res.metrics["completed"][res.done]
    print(f"completed {100 * c.mean():.1f} %, max cross-track median "
          f"{100 * float(np.nanmedian(s)):.2f} cm")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
