"""``chairpilot train``: train NNC_v / NNC_w, design the PID pair, verify S9, write the artefact.

The work is in :mod:`chairpilot.workflow.design`. Steps: load the design artefact (the
runtime's validating loader); train the neural pair on the
nominal chair (:class:`chairpilot.design.control.training.NeuralTrainer`, progress bar); design both PID baselines
(:func:`chairpilot.design.control.pid.design_pids`); evaluate every controller on the full 2x2 chair over the
uncertainty family (:func:`chairpilot.design.control.evaluation.evaluate`); refuse (TrainingError, nothing written)
unless training converged, every controller is stable on every checked plant, with the margins
(GM >= 6 dB, PM >= 30 deg) and bounded responses, and both exported pairs meet the same design
bounds (Ms <= 1.8, the network at every operating point it met; v step overshoot <= 10 % and
realised jerk within the model's limits: :mod:`chairpilot.design.control.bounds`); write ``nn``, ``pid``,
``evaluation`` and ``provenance.training`` (with the measured NN / best-PID IAE ratios and
whether the target -- nominal <= 1, family <= 1.2 -- is met) atomically; print the evaluation
table. Then the acceptance on the tasks (:mod:`chairpilot.design.control.task_acceptance`: square and door with
the NN and the PID, nominal chair and family; with ``tracker.nmpc`` the NMPC too, its parameters
fitted again to the trained network, :mod:`chairpilot.design.control.nmpc_acceptance`): written
as ``acceptance``; when the design is not
accepted the command exits 1 with one line naming the failed task and figure (the artefact is
written all the same: it can be simulated, never run on a real chair, S16).
"""

from __future__ import annotations

import sys

from . import add_command

__all__ = ["command", "register", "acceptance_table"]


def command(args) -> int:
    """Handler of ``chairpilot train [--design D] [--out D] [--seed N] [--method M]``."""
    from chairpilot.api import load_design
    from chairpilot.workflow.design import evaluation_table, write_trained

    design = load_design(args.design)
    out = args.out or args.design
    trained, res = write_trained(design, out, seed=int(args.seed),
                                 method=getattr(args, "method", "episode"))
    print(evaluation_table(res))
    t = trained.provenance.training
    pid = trained.pid.method if trained.pid is not None else "none"
    unit = "iterations" if t.get("method") == "episode" else "epochs"
    print(f"trained ({t.get('method', 'online')}, seed {t['seed']}) in {t['time_s']:.1f} s wall, "
          f"{t.get('cpu_s', float('nan')):.1f} s CPU ({t['epochs']} {unit}, converged: "
          f"{t['converged']}); PID pair: {pid}; wrote {out}")
    print(acceptance_table(res["acceptance"]))
    failure = trained.acceptance_failure()
    if failure is not None:
        print(f"chairpilot train: not accepted: {failure}", file=sys.stderr)
        return 1
    return 0


def acceptance_table(acc: dict) -> str:
    """The acceptance on the tasks as an aligned table, then the verdict."""
    lines = [f"acceptance on the tasks (nominal chair, {acc['plants']['corners']} corners and "
             f"{acc['plants']['samples']} Monte Carlo plants of the family, seed "
             f"{acc['plants']['seed']}):",
             f"{'task/controller':<16} {'figure':<22} {'nominal':>8} {'worst':>8} {'bound':>7} "
             f"{'complete':>9} {'fallback':>8} ok"]
    for name, c in acc["tasks"].items():
        def cm(x):
            return "-" if x is None else f"{100 * x:.2f}"
        rel = "<=" if c["metric"].startswith("max") else ">="
        lines.append(f"{name:<16} {c['metric']:<22} {cm(c['nominal']):>8} "
                     f"{cm(c['family_worst']):>8} {rel}{100 * c['bound']:>5g} "
                     f"{100 * c['completed_fraction']:>8.1f}% "
                     f"{'yes' if c['fallback_nominal'] else 'no':>8} "
                     f"{'yes' if c['passed'] else 'NO'}")
    lines.append("accepted" if acc["accepted"] else
                 f"NOT accepted: {'; '.join(acc['reasons'])}")
    return "\n".join(lines)


def register(sub) -> None:
    s = add_command(sub, "train", command,
                    help="train NNC_v, NNC_w and design the PID baselines")
    s.add_argument("--design", default="build/design.json", help="design artefact to train")
    s.add_argument("--out", default=None, help="artefact to write (default: overwrite --design)")
    s.add_argument("--seed", type=int, default=0, help="seed of the initial weights")
    s.add_argument("--method", choices=("episode", "online", "paper"), default="episode",
                   help="episode: constrained optimisation of closed-loop runs; "
                   "online: online gradient descent with the closed-loop gradient; paper: the "
                   "paper's online rule through the plant Jacobian (learning rate 0.015, "
                   "refused when its closed-loop cost does not reach a plateau)")
