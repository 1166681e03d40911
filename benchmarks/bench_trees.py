"""Batch throughput of this tree against an earlier commit, both measured in one run.

The batched path-following engine (every kernel + the sampled plants, N chairs on the 10 m
square, a stored trained design) runs in alternating rounds on this checkout and on a
checkout of ``--baseline`` (a temporary git worktree), each round in a fresh process, so machine
load falls on both alike. Prints chair-steps/s per round and the median ratio this / baseline.
The baseline's package layout is detected: before the one-package layout the libraries were
top-level (``simulation.batch``), now they are ``chairpilot.simulation.batch``.

    .venv/bin/python benchmarks/bench_trees.py [--baseline COMMIT] [--plants N] [--rounds R]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DESIGN = ROOT / "tests" / "data" / "drive" / "trained_design.json"

PROBE = r"""
import json, sys, time
flat = sys.argv[1] == "flat"
if flat:
    from runtime.artefact import load_design
    from runtime.model import load_model
    from runtime.trajectory import square_trajectory
    from simulation.batch import simulate_batch
    from simulation.family import PlantFamily, family_plants
    from simulation.plant import SampledPlant
else:
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import square_trajectory
    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import PlantFamily, family_plants
    from chairpilot.simulation.plant import SampledPlant
design = load_design(sys.argv[2])
n = int(sys.argv[3])
fam = PlantFamily(design.plant, load_model().uncertainty)
plants = family_plants(fam, n_corners=n // 5, n_samples=n - n // 5, seed=0)
sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
traj = square_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
c0 = time.process_time()
res = simulate_batch(design, sp, traj, controller="nn", record_every=2)
cpu = time.process_time() - c0
print(json.dumps({"steps_per_s": res.n_plants * res.steps / cpu,
                  "completed": float(res.metrics["completed"].mean()),
                  "module": simulate_batch.__module__, "file": sys.modules[simulate_batch.__module__].__file__}))
"""


def _measure(tree: Path, layout: str, plants: int) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree))
    r = subprocess.run([sys.executable, "-c", PROBE, layout, str(DESIGN), str(plants)], cwd=tree,
                       env=env, capture_output=True, text=True, check=True)
    out = json.loads(r.stdout.strip().splitlines()[-1])
    if not out["file"].startswith(str(tree)):  # the probe must run the tree it names
        raise SystemExit(f"{tree}: measured {out['file']} instead")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="6002808",
                    help="the commit to compare with (default: the last one before the "
                         "one-package layout)")
    ap.add_argument("--plants", type=int, default=200)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args(argv)
    base = Path(tempfile.mkdtemp(prefix="chairpilot-baseline-")) / "tree"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base),
                    args.baseline], check=True)
    try:
        layout = "package" if (base / "design" / "control").is_dir() or \
            "chairpilot.runtime" in (base / "pyproject.toml").read_text() else "flat"
        rows: dict[str, list[float]] = {"this": [], "baseline": []}
        for k in range(args.rounds):
            order = (("this", ROOT, "package"), ("baseline", base, layout))
            for name, tree, lay in (order if k % 2 == 0 else order[::-1]):
                m = _measure(tree, lay, args.plants)
                rows[name].append(m["steps_per_s"])
                print(f"round {k + 1} {name:8s}: {m['steps_per_s']:,.0f} chair-steps/s CPU "
                      f"(completed {100 * m['completed']:.0f} %)", flush=True)
        med = {k: statistics.median(v) for k, v in rows.items()}
        print(f"batched engine, {args.plants} plants, nn, 10 m square: this "
              f"{med['this']:,.0f} / baseline {args.baseline} ({layout}) "
              f"{med['baseline']:,.0f} chair-steps/s; ratio {med['this'] / med['baseline']:.3f}")
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                       check=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
