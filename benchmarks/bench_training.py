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

With ``--chairs MODEL.toml ...`` (``paper`` for the paper's model), for each chair instead:
``design``'s export and ``train``'s whole work at the default seed, the CPU time of each part
(the export, the PID pair, the neural training, the tracker design, the evaluation, the
acceptance on the tasks -- of it the runs through the runtime loop -- and their total), the
seeded starts the training tried per loop (kept or refused, and why), and whether the design
was accepted.

Prints the figures; no assertion. Run:
``.venv/bin/python benchmarks/bench_training.py [--seeds 0 1 2] [--method paper|episode|both]``
or ``nice -n 5 .venv/bin/python benchmarks/bench_training.py --chairs paper
tests/data/chairs/luci_quickie.toml`` (1-3 CPU-minutes per chair).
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


def _cpu() -> float:
    """CPU seconds of this process and of its finished child processes (the C compiler of the
    episode functions: :mod:`chairpilot.design.control.compiled`)."""
    import os

    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


class _Clock:
    """CPU seconds spent in named functions of named modules (wrapped for one run)."""

    def __init__(self, parts):
        import importlib

        self.cpu: dict[str, float] = {}
        self._undo = []
        for label, (module, owner, name) in parts.items():
            mod = importlib.import_module(module)
            obj = getattr(mod, owner) if owner else mod
            f = getattr(obj, name)
            self._undo.append((obj, name, f))
            setattr(obj, name, self._wrap(label, f))

    def _wrap(self, label, f):
        def timed(*a, **k):
            t = _cpu()
            try:
                return f(*a, **k)
            finally:
                self.cpu[label] = self.cpu.get(label, 0.0) + _cpu() - t
        return timed

    def close(self) -> None:
        for obj, name, f in self._undo:
            setattr(obj, name, f)


_PARTS = {"pid pair": ("chairpilot.design.control.pid", None, "design_pids"),
          "nn training": ("chairpilot.design.control.training", "EpisodeTrainer", "fit"),
          "tracker": ("chairpilot.design.control.tracker", None, "optimise_tracker"),
          "evaluation": ("chairpilot.design.control.evaluation", None, "evaluate"),
          "task acceptance": ("chairpilot.design.control.task_acceptance", None,
                              "task_acceptance"),
          "of it the runtime loop": ("chairpilot.design.control.loop_runs", None,
                                     "loop_metrics")}


def _load() -> str:
    import os

    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _records(res: dict) -> list[str]:
    """The acceptance records of one chair, one line each: every task's metric (nominal /
    family worst, completed fraction) and the NN's comfort sweep (overshoot raw / commanded per
    amplitude, jerk) per loop."""
    lines = []
    for key, t in res["acceptance"]["tasks"].items():
        lines.append(f"task {key:<11} {t['metric']} {t['nominal']:.4f} / {t['family_worst']:.4f}"
                     f" (bound {t['bound']:g}), completed {t['completed_fraction']:.3f}"
                     f"{'' if t['passed'] else ' FAILED'}")
    for test, c in res["comfort"]["nn"]["tests"].items():
        sweep = "  ".join(f"{a}: {r['overshoot_raw_pct_nominal']:.1f}/"
                          f"{r['overshoot_commanded_pct_nominal']:.1f}"
                          for a, r in c["by_amplitude"].items())
        lines.append(f"comfort nn {test} overshoot % raw/commanded {sweep}; jerk "
                     f"{c['jerk_nominal']:.2f} (family {c['jerk_family_max']:.2f}) {c['jerk_unit']}")
    return lines


def chair(path: str) -> None:
    """``design`` + ``train`` of one chair at the default seed: CPU per part, starts tried."""
    import os
    import tempfile
    import warnings
    from pathlib import Path

    from chairpilot.design.control.acceptance import train_design
    from chairpilot.design.derivation.export import build_design
    from chairpilot.runtime.artefact import dump_artefact
    from chairpilot.runtime.errors import ChairpilotError
    from chairpilot.runtime.model import load_model

    name = "paper" if path == "paper" else Path(path).stem
    clock = _Clock(_PARTS)
    t0, k0 = _cpu(), os.times()
    try:
        with warnings.catch_warnings(), tempfile.TemporaryDirectory() as tmp:
            warnings.simplefilter("ignore")
            design = dump_artefact(Path(tmp) / "design.json",
                                   build_design(load_model(None if path == "paper" else path)))
            clock.cpu["design export"] = _cpu() - t0
            doc, res = train_design(design)
    except ChairpilotError as exc:
        print(f"{name}: REFUSED after {_cpu() - t0:.0f} s CPU: {exc}")
        return
    finally:
        clock.close()
    total, k1 = _cpu() - t0, os.times()
    kids = k1.children_user + k1.children_system - k0.children_user - k0.children_system
    parts = ", ".join(f"{k} {clock.cpu[k]:.1f}" for k in ("design export", *_PARTS)
                      if k in clock.cpu)  # (a part of a part after it)
    acc = res["acceptance"]
    print(f"{name}: design + train {total:.1f} s CPU ({parts}; child processes {kids:.1f}); "
          f"{'accepted' if acc['accepted'] else 'NOT accepted: ' + acc['reasons'][0]}")
    print(f"{name}: NN IAE / best PID (nominal/family max): {_ratios(res)}")
    for line in _records(res):
        print(f"{name}: {line}")
    t = doc["provenance"]["training"]
    print(f"{name}: training {t['cpu_s']:.1f} s CPU in this process (with the compiler: nn "
          f"training above), {t['epochs']} iterations ({_load()})")
    for a in t.get("attempts", []):
        verdict = "accepted" if a["accepted"] else f"refused: {a['refused']}"
        ratio = ("" if a["iae_ratio_max"] is None else
                 f", IAE {a['iae_ratio_nominal']:.2f}/{a['iae_ratio_max']:.2f} x the PID's")
        print(f"{name}:   {a['loop']} round {a['refinement']} start {a['attempt']}: "
              f"{a['iterations']} iterations, J {a['objective']}{ratio}; {verdict}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--method", choices=("paper", "episode", "both"), default="both")
    ap.add_argument("--chairs", nargs="+", metavar="MODEL",
                    help="design + train these model files (paper: the paper's) instead")
    args = ap.parse_args(argv)
    if args.chairs:
        for path in args.chairs:
            chair(path)
        return 0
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
