"""Benchmark: least-squares vs closed-form bidirectional-square calibration on noisy runs.

Many seeded trials of the paper's experiment on the simulated chair (true geometry (3.7),
nominal (3.6), 8 m square at 0.3 m/s, 5 CW + 5 CCW, non-systematic errors at ``--noise``).
Prints, per parameter, the RMS error of the least-squares fit and of Borenstein's closed form,
the mean reported std, and the Cramer-Rao bound of the measurement model: the Fisher
information sum_i J_i^T S_d^-1 J_i with J_i the Jacobian of run i's predicted return position
with respect to (delta, b) (mean diameter fixed at nominal) and S_d the covariance of the return
positions about the model, estimated per direction from all trials (the truth is known here).
Also the mean return error before and after calibration (one more CW + CCW pair driven with the
calibrated odometry per trial).

    .venv/bin/python benchmarks/bench_calibration.py [--trials 40] [--noise 1] [--seed 0]
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from chairpilot.design.calibration.square import Run, SquareCalibration, predict_return
from chairpilot.simulation.bsp import bidirectional_square
from chairpilot.runtime.model import Geometry

NOMINAL = Geometry(0.35, 0.35, 0.55)
TRUE = Geometry(0.349734, 0.350266, 0.528661)  # the simulated truth (paper (3.7))


def prediction_jacobian(run: Run, *, side: float, h: float = 1e-7) -> np.ndarray:
    """d(x, y)/d(delta, b) at the truth, central differences [m/m]."""
    D = 0.5 * (TRUE.d_right + TRUE.d_left)
    delta, b = 0.5 * (TRUE.d_right - TRUE.d_left), TRUE.wheelbase

    def f(dl, bb):
        g = Geometry(D + dl, D - dl, bb)
        return np.array(predict_return(g, NOMINAL, side=side, direction=run.direction,
                                       x_odo=run.x_odo, y_odo=run.y_odo))

    return np.column_stack([(f(delta + h, b) - f(delta - h, b)) / (2 * h),
                            (f(delta, b + h) - f(delta, b - h)) / (2 * h)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=40)
    ap.add_argument("--noise", type=float, default=1.0)
    ap.add_argument("--side", type=float, default=8.0)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    trials = []
    for k in range(a.trials):
        res = bidirectional_square(TRUE, NOMINAL, side=a.side, runs=a.runs, noise=a.noise,
                                   seed=a.seed + k, record=False)
        runs = [Run(r.direction, r.x, r.y, r.x_odo, r.y_odo) for r in res.runs]
        cal = SquareCalibration(side=a.side, nominal=NOMINAL).fit(runs)
        after = bidirectional_square(TRUE, cal.geometry_, side=a.side, runs=1, noise=a.noise,
                                     seed=10_000 + a.seed + k, record=False)
        trials.append((runs, cal, after))
    t_sim = time.perf_counter() - t0

    # noise covariance of the return positions about the exact model, per direction
    dev = {"cw": [], "ccw": []}
    for runs, _, _ in trials:
        for r in runs:
            px, py = predict_return(TRUE, NOMINAL, side=a.side, direction=r.direction,
                                    x_odo=r.x_odo, y_odo=r.y_odo)
            dev[r.direction].append((r.x - px, r.y - py))
    cov = {d: np.cov(np.array(v).T) for d, v in dev.items()}
    bias = {d: np.mean(np.array(v), axis=0) for d, v in dev.items()}

    # Cramer-Rao bound for one trial's runs (the runs differ only by their odometry end)
    fisher = np.zeros((2, 2))
    runs0 = trials[0][0]
    for r in runs0:
        J = prediction_jacobian(r, side=a.side)
        fisher += J.T @ np.linalg.inv(cov[r.direction]) @ J
    crb = np.linalg.inv(fisher)
    crb_sd = {"d_right": math.sqrt(crb[0, 0]), "d_left": math.sqrt(crb[0, 0]),
              "wheelbase": math.sqrt(crb[1, 1])}

    print(f"bidirectional square {a.side:g} m, {a.runs} cw + {a.runs} ccw, noise {a.noise:g}, "
          f"{a.trials} trials ({t_sim:.1f} s)")
    for d in ("cw", "ccw"):
        sd = np.sqrt(np.diag(cov[d]))
        rho = cov[d][0, 1] / (sd[0] * sd[1])
        print(f"  return scatter {d:<3}: sd x {1e3 * sd[0]:.1f} mm, sd y {1e3 * sd[1]:.1f} mm, "
              f"corr {rho:+.2f}, mean offset from model ({1e3 * bias[d][0]:+.2f}, "
              f"{1e3 * bias[d][1]:+.2f}) mm")
    print()
    print(f"{'parameter':<11}{'LS rms err':>12}{'LS bias':>11}{'mean std':>11}{'CRB sd':>11}"
          f"{'LS/CRB':>8}{'CF rms err':>12}{'CF bias':>11}   [mm]")
    ok = True
    for key in ("d_right", "d_left", "wheelbase"):
        t = getattr(TRUE, key)
        ls = np.array([getattr(c.geometry_, key) - t for _, c, _ in trials])
        cf = np.array([c.closed_form_[key] - t for _, c, _ in trials])
        std = np.mean([c.std_[key] for _, c, _ in trials])
        ls_rms, cf_rms = math.sqrt(np.mean(ls ** 2)), math.sqrt(np.mean(cf ** 2))
        ratio = ls_rms / crb_sd[key]
        ok &= ratio <= 1.2 and ls_rms < cf_rms
        print(f"{key:<11}{1e3 * ls_rms:>12.4f}{1e3 * ls.mean():>11.4f}{1e3 * std:>11.4f}"
              f"{1e3 * crb_sd[key]:>11.4f}{ratio:>8.2f}{1e3 * cf_rms:>12.4f}"
              f"{1e3 * cf.mean():>11.4f}")
    before = np.mean([math.hypot(r.x - r.x_odo, r.y - r.y_odo) for runs, _, _ in trials
                      for r in runs])
    after = np.mean([math.hypot(r.x - r.x_odo, r.y - r.y_odo) for _, _, af in trials
                     for r in af.runs])
    print()
    print(f"mean return error: before {1e3 * before:.1f} mm, after calibration "
          f"{1e3 * after:.1f} mm (x{before / after:.1f} smaller)")
    print(f"targets (LS within 1.2x CRB and below the closed form; return error >= 20x "
          f"smaller): {'met' if ok and before / after >= 20 else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
