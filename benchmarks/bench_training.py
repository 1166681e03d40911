"""Training figures, regenerated: the paper's online rule and the default episode training vs PID.

For each seed, on the paper's model (``chairpilot design``'s export, built in memory):

* ``paper``: the paper's online rule (``chairpilot train --method paper``: gradient through the
  plant Jacobian, constant learning rate 0.015) run to its epoch cap; its closed-loop cost at
  the start and the end, whether it converged (the plateau criterion of
  :class:`chairpilot.design.control.training.NeuralTrainer`), and -- evaluated WITHOUT the acceptance gate, which
  refuses it -- its IAE ratio to the best PID per test (nominal chair and the family's worst);
* ``episode``: the default training through the acceptance gate (:func:`chairpilot.design.control.acceptance.
  train_design`), the same ratios, the comfort figures (v step overshoot raw / commanded,
  realised jerk v / omega on the nominal chair), Ms, GM, PM of NN and PID, the training time,
  and the 10 m square's max cross-track and the door's min clearance (nominal chair, the whole
  runtime loop, batched engine).

Prints the figures; no assertion. Run:
``.venv/bin/python benchmarks/bench_training.py [--seeds 0 1 2] [--method paper|episode|both]``.
"""

from __future__ import annotations

import argparse
import time


def _design():
    from chairpilot.design.derivation.export import build_design
    from chairpilot.design.control.training import as_design
    from chairpilot.runtime.model import load_model

    return as_design(build_design(load_model()))


def _ratios(res: dict) -> str:
    return "  ".join(f"{t} {r['nominal']:.2f}/{r['family_max']:.2f}"
                     for t, r in res["nn_vs_best_pid"].items())


def paper_rule(design, seed: int) -> None:
    """The paper's rule to its cap, evaluated without the gate."""
    from dataclasses import replace

    from chairpilot.design.control.acceptance import TRAINING_METHODS
    from chairpilot.design.control.evaluation import evaluate
    from chairpilot.design.control.pid import design_pids
    from chairpilot.design.control.training import NeuralTrainer
    from chairpilot.runtime.artefact import NeuralWeights, PidPair

    tr = NeuralTrainer(seed=seed, progress=False, **TRAINING_METHODS["paper"]).fit(design)
    trained = replace(design, sha256=None,
                      nn=NeuralWeights.from_dict(tr.to_artefact(), source="bench", key="nn"),
                      pid=PidPair.from_dict(design_pids(design, seed=seed), source="bench",
                                            key="pid"))
    res = evaluate(trained, seed=seed)
    print(f"paper   seed {seed}: {'converged' if tr.converged_ else 'NOT converged'} after "
          f"{tr.epochs_} epochs ({tr.time_s_:.1f} s); {tr.status_}")
    print(f"paper   seed {seed}: NN IAE / best PID (nominal/family max): {_ratios(res)}")


def episode(design, seed: int) -> None:
    """The default training through the acceptance gate, with comfort and tracking."""
    from chairpilot.design.control.acceptance import train_design
    from chairpilot.design.control.training import NeuralTrainer
    from chairpilot.runtime.artefact import DriveDesign, seal, validate
    from chairpilot.runtime.trajectory import door_trajectory, square_trajectory
    from chairpilot.simulation.batch import simulate_batch

    from chairpilot.design.errors import TrainingError

    try:
        doc, res = train_design(design, seed=seed,
                                trainer=NeuralTrainer(seed=seed, progress=False))
    except TrainingError as exc:  # refused by the gate: say so, go on with the next seed
        print(f"episode seed {seed}: REFUSED by the acceptance gate: {exc}")
        return
    trained: DriveDesign = validate(seal(doc), source="bench")
    t = doc["provenance"]["training"]
    print(f"episode seed {seed}: trained in {t['time_s']:.1f} s wall, {t['cpu_s']:.1f} s CPU "
          f"({t['epochs']} iterations, converged {t['converged']})")
    print(f"episode seed {seed}: NN IAE / best PID (nominal/family max): {_ratios(res)}")
    for name in ("nn", f"pid_{trained.pid.method}"):
        s, b, c = res["stability"][name], res["bounds"][name], res["comfort"][name]["tests"]
        gm = "inf" if s["min_gm_db"] is None else f"{s['min_gm_db']:.1f}"
        v, w = c["step_v"], c["step_w"]
        extra = ""
        if name == "nn":
            op = res["nn_operating_points"]
            extra = (f"; operating points: Ms {op['v']['max_ms']:.2f}/{op['w']['max_ms']:.2f} "
                     f"(|e| <= {op['v']['e_max']:.2f} m/s, {op['w']['e_max']:.2f} rad/s)")
        print(f"episode seed {seed}: {name:<18} Ms {s['max_ms'][0]:.2f}/{s['max_ms'][1]:.2f} "
              f"GM {gm} dB PM {s['min_pm_deg']:.1f} deg; v overshoot "
              f"{v['overshoot_raw_pct_nominal']:.1f} % raw / "
              f"{v['overshoot_commanded_pct_nominal']:.1f} % commanded (family "
              f"{v['overshoot_raw_pct_family_max']:.1f} / "
              f"{v['overshoot_commanded_pct_family_max']:.1f}); omega overshoot "
              f"{w['overshoot_raw_pct_nominal']:.1f} / {w['overshoot_commanded_pct_nominal']:.1f}"
              f" %; jerk {v['jerk_nominal']:.2f} m/s^3, {w['jerk_nominal']:.2f} rad/s^3; bounds "
              f"{'met' if b['passed'] else 'NOT met'}{extra}")
    wb = trained.geometry.wheelbase
    for ctrl in ("nn", "pid"):
        sq = simulate_batch(trained, [trained.plant],
                            square_trajectory(limits=trained.limits, wheelbase=wb),
                            controller=ctrl, adapt=False).metrics
        door = simulate_batch(trained, [trained.plant],
                              door_trajectory(limits=trained.limits, wheelbase=wb),
                              controller=ctrl, adapt=False).metrics
        print(f"episode seed {seed}: {ctrl:<4} square max cross-track "
              f"{100 * float(sq['max_cross_track_m'][0]):.2f} cm, door min clearance "
              f"{100 * float(door['min_door_clearance_m'][0]):.1f} cm (batched engine, nominal)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--method", choices=("paper", "episode", "both"), default="both")
    args = ap.parse_args(argv)
    design = _design()
    t0 = time.perf_counter()
    for seed in args.seeds:
        if args.method in ("paper", "both"):
            paper_rule(design, seed)
        if args.method in ("episode", "both"):
            episode(design, seed)
    print(f"(total {time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
