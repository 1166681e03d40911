"""Benchmark: ``chairpilot identify`` on 4 logs of 60 s (target: <= 60 s).

``chairpilot excite`` writes the logs on the simulated chair that is not the paper's
(tests/data/models/valid/identify_true_chair.toml) with its defaults -- the load varying +-5 %
between experiments, encoder quantisation -- and 1 % noise on each wheel's increment; two more
experiments (other loads, other signals) validate. Prints the wall-clock time of the
``identify`` command (the whole process: imports, reading, the joint fit, the per-experiment
fits, the family, the model file) and the CPU time of the fit alone, the largest
frequency-response errors over 0.1-10 rad/s against the mean of the experiments' chairs and
against the chair's nominal model, the validation fit per output, and the family and whether
it holds every experiment's chair.

    .venv/bin/python benchmarks/bench_identify.py [--duration 60] [--repeats 4] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from chairpilot.design.identification.identifier import ChairIdentifier, family_covers, read_experiment
from chairpilot.runtime.lti import TransferFunction
from chairpilot.runtime.model import ENTRY_NAMES, Plant, load_model

ROOT = Path(__file__).resolve().parents[1]
TRUE_CHAIR = ROOT / "tests" / "data" / "models" / "valid" / "identify_true_chair.toml"
W = np.geomspace(0.1, 10.0, 200)


def excite(out: Path, *, repeats: int, duration: float, seed: int) -> tuple[list[Path], list]:
    """Run ``chairpilot excite --backend sim``; the logs and each experiment's true plant."""
    subprocess.run([sys.executable, "-m", "chairpilot.cli", "excite", "--backend", "sim",
                    "--plant", str(TRUE_CHAIR), "--noise", "0.01", "--repeats", str(repeats),
                    "--duration", str(duration), "--seed", str(seed), "--out", str(out)],
                   check=True, capture_output=True, cwd=ROOT)
    doc = json.loads((out / "excite.json").read_text())
    plants = [Plant(*(TransferFunction.from_coeffs(r["chair"][n]["num"], r["chair"][n]["den"])
                      for n in ENTRY_NAMES)) for r in doc["runs"]]
    return [out / r["log"] for r in doc["runs"]], plants


def errors(plant: Plant, truths: list[Plant]) -> dict[str, float]:
    """Largest error over 0.1-10 rad/s against the mean response of ``truths`` (g11, g22
    relative; g12, g21 relative to the diagonal entry of the same output)."""
    out = {}
    for name in ENTRY_NAMES:
        h0 = np.mean([getattr(q, name)(1j * W) for q in truths], axis=0)
        diag = "g11" if name[1] == "1" else "g22"
        scale = np.abs(np.mean([getattr(q, diag)(1j * W) for q in truths], axis=0))
        err = np.abs(getattr(plant, name)(1j * W) - h0)
        out[name] = float(np.max(err / (np.abs(h0) if name in ("g11", "g22") else scale)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    true = load_model(TRUE_CHAIR)
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        t0 = time.perf_counter()
        logs, plants = excite(d / "est", repeats=a.repeats, duration=a.duration, seed=a.seed)
        val, _ = excite(d / "val", repeats=2, duration=a.duration, seed=a.seed + 100)
        t_excite = time.perf_counter() - t0
        w0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "chairpilot.cli", "identify", "--logs",
                        *map(str, logs), "--validate", *map(str, val), "--out",
                        str(d / "chair.toml")], check=True, capture_output=True, cwd=ROOT)
        wall = time.perf_counter() - w0
        exps = [read_experiment(p) for p in logs]
        vals = [read_experiment(p) for p in val]
    c0 = time.process_time()
    ident = ChairIdentifier().fit(exps)
    cpu = time.process_time() - c0
    fits = ident.fit_percent(vals)
    unc = ident.uncertainty_
    covered = sum(family_covers(ident.plant_, unc, p) for p in plants)
    print(f"chairpilot identify: {a.repeats} logs of {a.duration:g} s in {wall:.1f} s wall "
          f"(target <= 60 s); the fit alone {cpu:.1f} s CPU; starts reaching the best fit: "
          f"{ident.starts_}")
    print(f"chairpilot excite (simulated chair, as fast as possible): {t_excite:.1f} s for "
          f"{a.repeats + 2} experiments")
    print("largest error over 0.1-10 rad/s (g11, g22 relative; g12, g21 of the diagonal):")
    for label, truths in (("the mean of the experiments' chairs", plants),
                          ("the chair's nominal model", [true.plant])):
        print(f"  vs {label}: " + ", ".join(f"{k} {100 * v:.2f} %"
                                            for k, v in errors(ident.plant_, truths).items()))
    per = "; ".join(f"{Path(k).name} v {f['v']:.1f} %, w {f['w']:.1f} %"
                    for k, f in fits["logs"].items())
    print(f"validation fit (other loads): v {fits['all']['v']:.1f} %, w {fits['all']['w']:.1f} "
          f"% ({per})")
    s = ident.spread_
    print(f"family: gain +-{100 * unc.gain:.2f} %, time constants +-{100 * unc.time_constant:.2f}"
          f" % (spread seen {100 * s.gain_seen:.2f} %, {100 * s.time_constant_seen:.2f} %); "
          f"holds {covered} of {len(plants)} experiments' chairs")
    for name, e in ident.entries_.items():
        print(f"  {name}: K {e.gain:.5f} +- {e.gain_std:.1e}, tau "
              + ", ".join(f"{t:.4f}" for t in e.taus) + " s; per experiment K "
              + ", ".join(f"{pe[name].gain:.4f}" for pe in ident.per_experiment_))
    return 0 if wall <= 60.0 and covered == len(plants) else 1


if __name__ == "__main__":
    sys.exit(main())
