"""Detection and stand-still times of every injected fault, through the real loop.

For each fault of ``chairpilot simulate --fault`` (the S2/S3/S5/S10 ones and the S17 ones) at a
cruising speed of 0.5 and 1.08 m/s on a straight path (the small test design on the paper's
chair, PID): the time from the fault to its detection, the time until the TRUE chair stands
still (|v| < 0.02 m/s and |w| < 0.05 rad/s for good), the budget v0/a_dec + 0.5 s, the largest
true speed after the fault, the lowest signed speed (a stop never reverses) and the true speed
when the brakes engaged. ``swapped_encoders`` is latent on a straight line: it runs on an L path
and its times count from the moment the chair turns at 0.3 rad/s.

Prints a Markdown table; no assertion. Run: ``.venv/bin/python benchmarks/bench_safety.py``.

``--matrix`` prints the fault matrix instead (tests/runtime/test_fault_matrix_chairs.py: every
backend x every chair of tests/data/chairs x every fault, each chair with its own test design,
the device backends on their lock-step emulators): per case the detection, the time to rest
against its budget, the lowest speed and the speed at the brakes (or IDLE) and whether the
matrix's checker passes it; then per backend x chair the worst stop margin (budget - time to
rest) and per backend its worst (the pairs a backend cannot host are named, not run; the
cases the matrix knows failing show as FAIL). ``--backends`` and ``--chairs`` narrow it.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
FAULTS = ("encoder_dropout", "encoder_nan", "encoder_jump", "stuck_wheel", "reversed_encoder",
          "disconnect", "overrun", "encoder_freeze", "encoder_glitch", "swapped_encoders",
          "target_reverse", "output_pinned")
T_FAULT = 12.0


def _row(design, fault: str, speed: float, controller: str) -> str:
    from chairpilot.runtime.trajectory import waypoint_trajectory
    from chairpilot.simulation.harness import simulate_run

    lim = design.limits
    if fault == "swapped_encoders":
        pts, t0 = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]), 2.0
    else:
        pts, t0 = np.array([[0.0, 0.0], [40.0, 0.0]]), T_FAULT
    path = waypoint_trajectory(pts, limits=lim, speed=min(speed, lim.v_max),
                               wheelbase=design.geometry.wheelbase, name="bench")
    run = simulate_run(design, path, controller=controller, faults=[f"{fault}@{t0:g}"])
    t, v, w = run.t, run.truth[:, 3], run.truth[:, 4]
    onset = t0
    if fault == "swapped_encoders":
        onset = float(t[np.argmax((t >= t0) & (np.abs(w) > 0.3))])
    k0 = int(np.searchsorted(t, onset - 1e-9))
    v0 = abs(v[k0 - 1])
    det = run.metrics["fault_detected_s"]
    det = None if det is None else det + t0 - onset
    moving = np.nonzero((np.abs(v[k0:]) >= 0.02) | (np.abs(w[k0:]) >= 0.05))[0]
    still = (t[k0 + moving[-1] + 1] - onset if len(moving) and k0 + moving[-1] + 1 < len(t)
             else (0.0 if not len(moving) else None))
    recs = run.result.records
    off = next((i for i in range(k0, len(recs)) if not recs[i].enable), None)
    brake = "-" if off is None else f"{abs(v[off]):.2f}"
    budget = v0 / lim.a_max + 0.5
    det_s = "never" if det is None else f"{max(det, 0.0):.2f}"  # (no "-0.00")
    still_s = "moving" if still is None else f"{still:.2f}"
    if fault == "overrun":  # not a stop: the reduced-speed fallback goes on to the end
        still_s, budget_s = "(runs on)", "-"
    else:
        budget_s = f"{budget:.2f}"
    why = (run.metrics["reasons"] or ["-"])[0]
    return (f"| {fault} | {v0:.2f} | {det_s} | {still_s} | {budget_s} | "
            f"{np.max(np.abs(v[k0:])):.2f} | {np.min(v[k0:]):+.3f} | {brake} | {why} |")


def _matrix(backends: list[str], chairs: list[str]) -> int:
    """The fault matrix's figures (see the module docstring)."""
    import sys
    import tempfile
    import time

    sys.path.insert(0, str(ROOT / "tests" / "runtime"))
    import test_fault_matrix_chairs as fm

    folder = tempfile.mkdtemp(prefix="bench_matrix_")
    print("| backend | chair | fault | v0 [m/s] | detected [s] | at rest [s] | budget [s] | "
          "lowest [mm/s] | at brake [m/s] | checker | reason |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    worst: dict[tuple[str, str], tuple[float, str, int, int]] = {}
    cpu = time.process_time()
    for b in backends:
        for c in chairs:
            if (b, c) in fm.NOT_HOSTED:
                print(f"| {b} | {c} | (not hosted: {fm.NOT_HOSTED[b, c]}) |", flush=True)
                continue
            ok = n = 0
            margin, which = float("inf"), "-"
            for f in fm.FAULTS[b]:
                trace = fm.run_trace(b, c, f, folder)
                design = fm.chair_design(c, folder)[1]
                x = fm.figures(trace, b, design, f)
                try:
                    fm.check(trace, b, design, f)
                    verdict = "pass"
                except AssertionError as exc:
                    verdict = "FAIL " + " ".join(str(exc).split())[:60]
                ok, n = ok + verdict.startswith("pass"), n + 1
                if f != "overrun":
                    m = -math.inf if x.stopped is None else x.budget - x.stopped
                    if m < margin:
                        margin, which = m, f
                det = "never" if x.detected is None else f"{max(x.detected, 0.0):.2f}"
                rest = ("(runs on)" if f == "overrun" else
                        "moving" if x.stopped is None else f"{x.stopped:.2f}")
                brake = "-" if x.brake_v is None else f"{x.brake_v:.2f}"
                print(f"| {b} | {c} | {f} | {x.v0:.2f} | {det} | {rest} | {x.budget:.2f} | "
                      f"{x.lowest * 1000:+.1f} | {brake} | {verdict} | {x.reason[:60]} |",
                      flush=True)
            worst[b, c] = (margin, which, ok, n)
    print(f"\n(CPU {time.process_time() - cpu:.1f} s)\n")
    print("| backend | chair | cases passed | worst stop margin [s] (fault) |")
    print("|---|---|---|---|")
    for (b, c), (m, f, ok, n) in worst.items():
        print(f"| {b} | {c} | {ok}/{n} | {m:+.2f} ({f}) |")
    print("\n| backend | cases passed | worst stop margin [s] (chair, fault) |")
    print("|---|---|---|")
    for b in backends:
        rows = [(m, c, f, ok, n) for (bb, c), (m, f, ok, n) in worst.items() if bb == b]
        m, c, f, _, _ = min(rows)
        print(f"| {b} | {sum(r[3] for r in rows)}/{sum(r[4] for r in rows)} | "
              f"{m:+.2f} ({c}, {f}) |")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=str(ROOT / "tests" / "data" / "sim" /
                                            "design_minimal.json"))
    ap.add_argument("--controller", choices=("pid", "nn"), default="pid")
    ap.add_argument("--speeds", default="0.5,1.08", help="cruising speeds [m/s]")
    ap.add_argument("--faults", default=",".join(FAULTS))
    ap.add_argument("--matrix", action="store_true",
                    help="the fault matrix per backend x chair (see the module docstring)")
    ap.add_argument("--backends", default="sim,physics,serial,whill,odrive")
    ap.add_argument("--chairs", default="", help="model stems of tests/data/chairs (all)")
    args = ap.parse_args(argv)
    if args.matrix:
        chairs = (args.chairs.split(",") if args.chairs else
                  sorted(p.stem for p in (ROOT / "tests" / "data" / "chairs").glob("*.toml")))
        return _matrix(args.backends.split(","), chairs)
    from chairpilot.runtime.artefact import load_design

    design = load_design(args.design)
    print(f"design {args.design} ({args.controller}), a_dec {design.limits.a_max:g} m/s^2, "
          f"v_max {design.limits.v_max:g} m/s; times in s from the fault\n")
    print("| fault | v0 [m/s] | detected [s] | stood still [s] | budget [s] | max speed after "
          "[m/s] | min speed [m/s] | speed at brake [m/s] | reason |")
    print("|---|---|---|---|---|---|---|---|---|")
    for speed in (float(s) for s in args.speeds.split(",")):
        for fault in args.faults.split(","):
            print(_row(design, fault, speed, args.controller), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
