"""Detection and stand-still times of every injected fault, through the real loop.

For each fault of ``chairpilot simulate --fault`` (the S2/S3/S5/S10 ones and the S17 ones) at a
cruising speed of 0.5 and 1.08 m/s on a straight path (the small test design on the paper's
chair, PID): the time from the fault to its detection, the time until the TRUE chair stands
still (|v| < 0.02 m/s and |w| < 0.05 rad/s for good), the budget v0/a_dec + 0.5 s, the largest
true speed after the fault, the lowest signed speed (a stop never reverses) and the true speed
when the brakes engaged. ``swapped_encoders`` is latent on a straight line: it runs on an L path
and its times count from the moment the chair turns at 0.3 rad/s.

Prints a Markdown table; no assertion. Run: ``.venv/bin/python benchmarks/bench_safety.py``.
"""

from __future__ import annotations

import argparse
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=str(ROOT / "tests" / "data" / "sim" /
                                            "design_minimal.json"))
    ap.add_argument("--controller", choices=("pid", "nn"), default="pid")
    ap.add_argument("--speeds", default="0.5,1.08", help="cruising speeds [m/s]")
    ap.add_argument("--faults", default=",".join(FAULTS))
    args = ap.parse_args(argv)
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
