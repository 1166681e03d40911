"""Acceptance of trained controllers: train, design the PID pair and verify them on the family.

The gate of SAFETY S9 for trained controllers: :func:`train_design` trains the neural pair on the
nominal chair (:class:`chairpilot.design.control.training.NeuralTrainer`), designs both PID baselines
(:func:`chairpilot.design.control.pid.design_pids`), evaluates every controller on the full 2x2 chair over the
uncertainty family (:func:`chairpilot.design.control.evaluation.evaluate`) and refuses (``TrainingError``) unless
training converged and every controller is stable on every checked plant, with the margins
(GM >= 6 dB, PM >= 30 deg) and bounded responses, and unless both exported pairs -- the neural
pair and the chosen PID pair -- meet the same design bounds of :mod:`chairpilot.design.control.bounds`: the
sensitivity peak Ms <= 1.8 (3 % allowance for the evaluation's finer grid; for the network at
every operating point it met, :func:`chairpilot.design.control.evaluation.nn_operating_margins`) and the
passenger-comfort bounds (v step overshoot <= 10 %, realised jerk within the model's limits, on
the nominal chair). The root-locus PID is the paper's method, kept as a reference: it must be
stable with the margins, and its comfort is reported (it is not exported as the pair).
"""

from __future__ import annotations

import time
from typing import Any

__all__ = ["train_design", "TRAINING_METHODS"]

# ``chairpilot train --method``: the default is the constrained episode optimisation; ``paper`` is
# the paper's online rule (gradient through the plant Jacobian only, learning rate 0.015), whose
# closed-loop cost does not reach a plateau on this chair (it rises epoch after epoch: measured by
# benchmarks/bench_training.py), so it is refused as not converged, with the costs; ``online`` is
# the online rule with the closed-loop gradient.
# ``paper`` runs the paper's rule as the paper states it: a constant learning rate (no decay),
# 20 epochs of 20 s at most.
TRAINING_METHODS: dict[str, dict[str, Any]] = {
    "episode": {"method": "episode"},
    "online": {"method": "online", "gradient": "closed_loop"},
    "paper": {"method": "online", "gradient": "paper", "decay": 1.0, "epoch_s": 20.0,
              "max_epochs": 20},
}


def train_design(design, *, seed: int = 0, trainer=None, n_corners: int = 64,
                 n_samples: int = 32, accept_corners: int | None = None,
                 accept_samples: int | None = None) -> tuple[dict, dict]:
    """Train, design PIDs, verify, check the tasks; return (the trained design's document,
    evaluation result with its ``acceptance``).

    After the S9 gate, the trained design is run on the reference tasks over the family
    (:func:`chairpilot.design.control.task_acceptance.task_acceptance`, ``accept_corners`` corners and
    ``accept_samples`` Monte Carlo plants, by default its :data:`MC_CORNERS` and
    :data:`MC_SAMPLES`): its ``acceptance`` section says whether it may drive a real chair
    (S16). A design that is not accepted is still returned (the command writes it, so that
    it can be simulated and studied, and exits 1).

    The new sections are built as the artefact's records (:class:`chairpilot.runtime.artefact.NeuralWeights`,
    ``PidPair``, ``Evaluation`` and ``provenance.training``), each validated as it is built;
    the document is unsealed (write it with :func:`chairpilot.runtime.artefact.dump_artefact`).

    Raises
    ------
    TrainingError
        when training did not converge, or a controller is not stable on every plant of the
        family (SAFETY S9), naming the controller.
    """
    from dataclasses import replace

    from chairpilot.runtime.artefact import Evaluation, NeuralWeights, PidPair
    from chairpilot.runtime.schema import freeze_json

    from chairpilot.design.errors import TrainingError
    from chairpilot.design.control.evaluation import evaluate
    from chairpilot.design.control.pid import design_pids
    from chairpilot.design.control.training import NeuralTrainer, as_design

    design = as_design(design)
    src = design.source
    # the PID pair first: the trainer refuses a network much worse than it (restarts inside)
    pid = design_pids(design, seed=seed, n_corners=n_corners, n_samples=n_samples)
    tr = trainer or NeuralTrainer(seed=seed)
    if callable(getattr(tr, "use_reference", None)):
        tr.use_reference(pid)
    tr = tr.fit(design)
    if not tr.converged_:
        raise TrainingError(f"{src}: the neural controllers did not converge "
                            f"(seed {tr.seed}: {_status(tr)}); nothing written")
    training = {**tr.provenance(),
                "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    trained = replace(
        design, sha256=None,
        nn=NeuralWeights.from_dict(tr.to_artefact(), source=src, key="nn"),
        pid=PidPair.from_dict(pid, source=src, key="pid"),
        provenance=replace(design.provenance, training=freeze_json(training)))
    trained = _designed_nmpc(_designed_tracker(trained, seed=seed))
    res = evaluate(trained, seed=seed, n_corners=n_corners, n_samples=n_samples)
    _require_accepted(res, source=src)
    _require_bounds(res, ("nn", f"pid_{trained.pid.method}"), source=src)
    evaluation = Evaluation.from_dict(
        {k: res[k] for k in ("stability", "nn_vs_best_pid", "target", "table", "plants",
                             "n_plants", "bounds", "comfort", "nn_operating_points",
                             "best_pid_among")}, source=src, key="evaluation")
    nn = res["stability"].get("nn", {})
    training["measured"] = {
        "nn_vs_best_pid": res["nn_vs_best_pid"], "target": res["target"],
        "nn_stability": {k: nn.get(k) for k in ("stable_all", "max_radius", "min_gm_db",
                                                "min_pm_deg", "max_ms")},
        "bounds": res["bounds"],
        "comfort": {name: {t: {k: r[k] for k in ("overshoot_raw_pct_nominal",
                                                 "overshoot_commanded_pct_nominal",
                                                 "jerk_nominal", "passed")}
                           for t, r in c["tests"].items()} for name, c in res["comfort"].items()},
        "nn_operating_points": {k: res["nn_operating_points"][k] for k in ("max_ms",
                                                                           "max_radius",
                                                                           "passed")},
        "n_plants": res["n_plants"], "plants": res["plants"]}
    accepted = replace(trained, evaluation=evaluation,
                       provenance=replace(design.provenance, training=freeze_json(training)))
    from chairpilot.runtime.artefact import Acceptance

    from chairpilot.design.control.task_acceptance import MC_CORNERS, MC_SAMPLES, task_acceptance

    acc = task_acceptance(accepted, seed=seed,
                          n_corners=MC_CORNERS if accept_corners is None else accept_corners,
                          n_samples=MC_SAMPLES if accept_samples is None else accept_samples)
    res["acceptance"] = acc
    accepted = replace(accepted, acceptance=Acceptance.from_dict(acc, source=src,
                                                                 key="acceptance"))
    return accepted.to_dict(), res


def _designed_tracker(design, *, seed: int):
    """``design`` with its tracking gains and its tasks' speed (``limits.task_speed_scale``)
    optimised for the chair when its ``tracker_design`` asks for it
    (:func:`chairpilot.design.control.tracker.optimise_tracker`), else unchanged."""
    from dataclasses import replace

    from chairpilot.runtime.schema import freeze_json

    from chairpilot.design.control.tracker import optimise_tracker

    td = design.tracker_design
    if td is None or td.get("method") != "to be optimised":
        return design
    gains, record = optimise_tracker(design, seed=seed)
    kx, ky, kt = (float(g) for g in gains)  # the NMPC's parameters, if any, are kept
    scale = float(record["speed_scale"])
    return replace(design, tracker=replace(design.tracker, kx=kx, ky=ky, ktheta=kt),
                   limits=replace(design.limits,
                                  task_speed_scale=None if scale >= 1.0 else scale),
                   tracker_design=freeze_json(record))


def _designed_nmpc(design):
    """``design`` with its NMPC's parameters (``tracker.nmpc``, when it has them) fitted again
    to the trained network's drive loops and the tasks' speed chosen for the chair
    (:func:`chairpilot.design.control.nmpc.nmpc_params`: the design stage fitted them to the
    reference PI loops), else unchanged."""
    if design.tracker.nmpc is None or design.nn is None:
        return design
    from chairpilot.design.control.nmpc import nmpc_params, with_nmpc

    return with_nmpc(design, nmpc_params(design, controller="nn"))


def _require_accepted(res: dict, *, source: str) -> None:
    """Refuse (TrainingError) unless every controller is stable on every plant of the family,
    gave bounded responses and meets the margins (SAFETY S9)."""
    from chairpilot.design.errors import TrainingError
    from chairpilot.design.control.evaluation import MIN_GAIN_MARGIN_DB, MIN_PHASE_MARGIN_DEG

    bad = [n for n, s in res["stability"].items() if not s["stable_all"]]
    if bad:
        worst = max(res["stability"][n]["max_radius"] for n in bad)
        raise TrainingError(f"{source}: controller(s) {', '.join(bad)} not stable on "
                            f"every plant of the family (closed-loop spectral radius up to "
                            f"{worst:.4f}); nothing written (SAFETY S9)")
    unbounded = sorted({r["controller"] for r in res["table"] if not r["bounded_all"]})
    if unbounded:
        raise TrainingError(f"{source}: controller(s) {', '.join(unbounded)} gave "
                            "unbounded responses in the family simulation (SAFETY S9)")
    weak = [n for n, s in res["stability"].items() if not s["margins_ok"]]
    if weak:
        s = res["stability"][weak[0]]
        raise TrainingError(f"{source}: controller(s) {', '.join(weak)} below the margins "
                            f"(gain margin {s['min_gm_db']} dB, needed >= {MIN_GAIN_MARGIN_DB}; "
                            f"phase margin {s['min_pm_deg']:.1f} deg, needed >= "
                            f"{MIN_PHASE_MARGIN_DEG}) on the family; nothing written (SAFETY S9)")


def _require_bounds(res: dict, names: tuple[str, ...], *, source: str) -> None:
    """Refuse (TrainingError) unless every exported controller meets the design bounds of
    :mod:`chairpilot.design.control.bounds` (the same for the neural pair and the PID pair): the sensitivity peak
    (for the network, over its operating points), the margins, and the passenger-comfort
    bounds on the nominal chair (SAFETY S9)."""
    from chairpilot.design.errors import TrainingError

    bad: list[str] = []
    for name in names:
        b = res["bounds"].get(name)
        if b is None or b["passed"]:
            continue
        if not b["ms_ok"]:
            bad.append(f"{name}: sensitivity peak Ms {b['ms_max']:.3f} > {b['ms_allowed']:.3f}")
        if not b["margins_ok"]:
            bad.append(f"{name}: margins below 6 dB / 30 deg at an operating point")
        for test, r in res["comfort"].get(name, {}).get("tests", {}).items():
            if r["passed"]:
                continue
            bound = r.get("overshoot_bound")
            over = max(r["overshoot_raw_pct_nominal"], r["overshoot_commanded_pct_nominal"])
            if bound is not None and over > bound:
                kind = ("raw" if r["overshoot_raw_pct_nominal"] >= r[
                    "overshoot_commanded_pct_nominal"] else "commanded")
                at = _worst_amplitude(r, kind)
                bad.append(f"{name}: comfort: {test} overshoot {over:.1f} % > {bound:g} % "
                           f"({kind} step{at}, nominal chair)")
            if r["jerk_nominal"] > r["jerk_bound"]:
                bad.append(f"{name}: comfort: {test} jerk {r['jerk_nominal']:.2f} > "
                           f"{r['jerk_bound']:g} {r['jerk_unit']}")
        if not any(x.startswith(f"{name}:") for x in bad):
            bad.append(f"{name}: outside the design bounds")
    if bad:  # one short line: the first few bounds, each with its value
        more = f" (and {len(bad) - 3} more)" if len(bad) > 3 else ""
        raise TrainingError(f"{source}: outside the design bounds: {'; '.join(bad[:3])}{more}; "
                            "nothing written (SAFETY S9)")


def _worst_amplitude(r: dict, kind: str) -> str:
    """`` at 0.02 of the range``: the step amplitude of the largest overshoot, when swept."""
    sweep = r.get("by_amplitude") or {}
    if not sweep:
        return ""
    key = f"overshoot_{kind}_pct_nominal"
    a = max(sweep, key=lambda k: sweep[k][key])
    return f" of {a} x the range"


def _status(tr) -> str:
    """One-line training status (episode method: per loop; online: last weight change)."""
    st = getattr(tr, "status_", None)
    if st:
        return st
    last = tr.history_[-1] if tr.history_ else {}
    return (f"{tr.epochs_} epochs, last relative weight change "
            f"{last.get('weight_change', float('nan')):.3g}, needed < {tr.tol}")
