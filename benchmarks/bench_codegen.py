"""The generated C control step against the Python step, in one run.

The step is the whole control step of one period: tracker (3.4)-(3.5), S4 limits, drive loops
(neural with online learning, or PID) and the compensator. Measured here:

* the Python step: :func:`chairpilot.runtime.tracker.tracker_step`, :func:`chairpilot.runtime.limits.limit_velocity`
  and :func:`chairpilot.runtime.drive.drive_step` on one chair (floats, the chair's hot path);
* the C step through ctypes: fill the flat input, call, carry the state (as the loop would);
* the C step in a C loop: the generated ``harness.c`` replaying the vectors (no Python).

Both Python and ctypes steps replay the same inputs (the test vectors' scenario), in
alternating blocks so machine load affects both alike. Targets: ctypes <= 3 us median and
>= 20x faster than Python; the C loop <= 0.5 us per step.

Uses build/design.json when it has both controllers, else the loop tests' small design with a
two-state compensator.

    .venv/bin/python benchmarks/bench_codegen.py [--steps N] [--controller nn|pid]
"""

from __future__ import annotations

import argparse
import importlib.util
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from chairpilot.design.codegen import drive_step as codegen
from chairpilot.runtime.artefact import dump_artefact, load_design
from chairpilot.runtime.cengine import load_engine
from chairpilot.runtime.drive import drive_init, drive_step
from chairpilot.runtime.limits import LimiterState, limit_velocity
from chairpilot.runtime.model import load_model
from chairpilot.runtime.tracker import tracker_step

ROOT = Path(__file__).resolve().parents[1]
BLOCK = 200


def _design(tmp: Path):
    real = ROOT / "build" / "design.json"
    if real.is_file():
        try:
            d = load_design(real)
            if d.nn is not None and d.pid is not None:
                return d, str(real)
        except Exception:  # noqa: BLE001 - fall back to the test design
            pass
    spec = importlib.util.spec_from_file_location(
        "loop_fixtures", ROOT / "tests" / "runtime" / "loop_fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    doc = mod.minimal_design_doc(load_model())
    doc["compensator"] = {"method": "tustin", "A": [[0.9, 0.05], [0.0, 0.8]],
                          "B": [[0.1, 0.0], [0.02, 0.1]], "C": [[0.3, 0.1], [0.05, 0.2]],
                          "D": doc["compensator"]["D"]}
    return dump_artefact(tmp / "design.json", doc), "test design (2-state compensator)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--controller", choices=("nn", "pid"), default="nn")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-codegen-"))
    design, label = _design(tmp)
    t0 = time.perf_counter()
    res = codegen.generate(design, args.controller, tmp / "c", n_vectors=args.steps)
    t_gen = time.perf_counter() - t0
    t0 = time.perf_counter()
    eng = load_engine(res.directory, cache=tmp / "cache")
    t_build = time.perf_counter() - t0
    spec = codegen.step_spec(design, args.controller)
    x0, ext, _ = codegen.read_vectors(res.directory / "vectors.bin")
    n = ext.shape[0]

    # ---- Python step (floats for tracker and limiter, the drive kernel on one chair)
    coeffs, gains, lim, ts = spec.coeffs, spec.gains, spec.limits, spec.ts
    py_times = []
    c_times = []
    perf = time.perf_counter
    rows = [tuple(r) for r in ext.tolist()]
    targets = np.zeros(2)
    for start in range(0, n, BLOCK):
        block = rows[start:start + BLOCK]
        st, ls = drive_init(coeffs), LimiterState()
        for r in block:
            s0 = perf()
            v_t, w_t = tracker_step(gains, (r[0], r[1], r[2]), r[3:8])
            v_c, w_c, ls = limit_velocity(lim, ls, v_t, w_t, ts, scale=r[8])
            targets[0], targets[1] = v_c, w_c
            u, st = drive_step(coeffs, st, targets, np.array(r[9:11]), learn=bool(r[11]))
            py_times.append(perf() - s0)
        inp, out, step, _ = eng.stepper(x0)
        for k in range(start, min(start + BLOCK, n)):
            s0 = perf()
            inp[:] = ext[k]  # this period's inputs (pose, reference, scale, measured, learn)
            step()
            c_times.append(perf() - s0)
    py_med = float(np.median(py_times)) * 1e6
    c_med = float(np.median(c_times)) * 1e6

    # ---- the step in a C loop (the harness)
    c_loop = None
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is not None:
        exe = tmp / "harness"
        d = res.directory
        subprocess.run([cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-o", str(exe),
                        str(d / "harness.c"), str(d / "chairpilot_step.c"),
                        str(d / "chairpilot_api.c"), "-lm"], check=True)
        walls, cpus = [], []
        for _ in range(5):  # the best of 5 passes (machine load only ever adds time)
            out = subprocess.run([str(exe), str(d / "vectors.bin"), "20"], capture_output=True,
                                 text=True).stdout
            walls.append(float(out.split(" ns_per_step")[1].split()[0]) / 1000.0)
            cpus.append(float(out.split("cpu_ns_per_step")[1].split()[0]) / 1000.0)
            worst = float(out.split("max_rel_diff")[1].split()[0])
        c_loop, c_wall = min(cpus), min(walls)
    ins = res.manifest["instructions"]
    print(f"design: {label}; controller {args.controller}; {n} steps; generation "
          f"{t_gen:.2f} s, build {t_build:.2f} s; chairpilot_step "
          f"{ins['track'] + ins['limit_front'] + ins['drive']} operations "
          f"(+{ins['limit_bisect']} in a bisection)")
    print(f"Python step median      {py_med:8.2f} us")
    print(f"C step (ctypes) median  {c_med:8.2f} us   target <= 3 us: "
          f"{'met' if c_med <= 3.0 else 'MISSED'}")
    print(f"ratio Python / ctypes   {py_med / c_med:8.1f} x   target >= 20x: "
          f"{'met' if py_med / c_med >= 20.0 else 'MISSED'}")
    if c_loop is not None:
        print(f"C step in a C loop      {c_loop:8.3f} us   target <= 0.5 us: "
              f"{'met' if c_loop <= 0.5 else 'MISSED'}  (CPU time; wall {c_wall:.3f} us on "
              f"this machine's load; replay max rel. diff {worst:.1e})")
        print(f"ratio Python / C loop   {py_med / c_loop:8.0f} x")
    else:
        print("C step in a C loop: no C compiler")


if __name__ == "__main__":
    main()
