"""Design regeneration time: ``chairpilot.design.derivation.export.build_design`` on the paper's model.

Prints the wall-clock time of each repetition and the median; no assertion (a benchmark).
Run: ``.venv/bin/python benchmarks/bench_design.py [--repeat N]``.
"""

from __future__ import annotations

import argparse
import statistics
import time


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    from chairpilot.design.derivation.export import build_design
    from chairpilot.runtime.model import load_model

    model = load_model()
    print(f"import chairpilot.design.derivation.export + load model: {time.perf_counter() - t0:.2f} s")
    times = []
    for i in range(args.repeat):
        t = time.perf_counter()
        doc = build_design(model)
        times.append(time.perf_counter() - t)
        print(f"build_design run {i + 1}: {times[-1]:.2f} s "
              f"(verification passed: {doc['verification']['passed']})")
    print(f"build_design median: {statistics.median(times):.2f} s over {len(times)} runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
