"""The tracker designed for the chair: Kanayama's gains kx, ky, ktheta chosen on the closed loop.

The paper's gains (kx = 1, ky = 3, ktheta = 2) are one chair's. :func:`optimise_tracker` chooses
them for the chair at hand by optimising the whole closed loop -- the tracking law, the motion
limits, the designed drive loops and the chair, through the batch engine
(:func:`chairpilot.simulation.batch.simulate_batch`) -- on the square over the family: the objective is
the WORST max cross-track error over the nominal chair and the family plants where the
starting gains do worst (the tail that decides acceptance, :mod:`chairpilot.design.control.task_acceptance`), plus
a small share of the nominal chair's, so that a robust and accurate design is preferred. The
search runs the first :data:`SQUARE_PART` of the square; the whole square then decides between
the starting and the found gains, with the PID pair and the network (gains that are best on the
first corner with one controller may not be with the other: docs/design-notes.md). A run
that does not complete or that diverges costs 1 m. The search is scipy's Nelder-Mead in the
logarithms of the gains, within :data:`GAIN_RANGE` of the starting gains (the stability of
(3.5) needs positive gains), from the starting gains; the result is kept only when it beats
them.

Where the model file gives ``[tracker]`` (or ``chairpilot design --tracker paper``), the gains
are used as given and nothing is optimised; the artefact's ``tracker_design`` records which
and why.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace

import numpy as np

__all__ = ["optimise_tracker", "tracker_choice", "GAIN_RANGE", "N_WORST", "SQUARE_PART",
           "MAX_EVALUATIONS", "NOMINAL_SHARE"]

GAIN_RANGE = (0.3, 5.0)  # each gain within these factors of the starting gain
N_WORST = 12  # family plants in the objective: where the starting gains do worst
SQUARE_PART = 0.4  # share of the square run in the objective (start, first corner, side two)
MAX_EVALUATIONS = 40  # closed-loop evaluations of the optimiser
NOMINAL_SHARE = 0.25  # weight of the nominal chair's cross-track next to the worst plant's
FAILED_RUN_M = 1.0  # [m] cost of a run that did not complete or diverged


def tracker_choice(model_defaults_used: tuple[str, ...], *, requested: str | None,
                   model_source: str) -> dict:
    """How the design's tracker is chosen: ``{"method", "why"}``.

    ``requested`` ``"paper"`` keeps the paper's gains; a model file that gives ``[tracker]``
    keeps its gains; otherwise they are optimised when the design is trained
    (``"method": "to be optimised"``).
    """
    if requested == "paper":
        return {"method": "paper", "why": "chairpilot design --tracker paper: the paper's gains "
                "kx = 1, ky = 3, ktheta = 2 as given"}
    if requested != "design" and "tracker" not in model_defaults_used and \
            model_source != "paper.toml":
        return {"method": "model file", "why": f"[tracker] of {model_source}, used as given"}
    return {"method": "to be optimised", "why": "no [tracker] given: the gains are chosen for "
            "this chair by optimising the closed loop on the square over the family when the "
            "design is trained (the paper's until then)"}


def _square_cost(design, plants, traj, gains: np.ndarray, steps_s: float, *,
                 controller: str = "pid") -> np.ndarray:
    """Max cross-track [m] of each plant on the first ``steps_s`` of the square."""
    from chairpilot.simulation.batch import simulate_batch

    kx, ky, kt = (float(g) for g in gains)
    d = replace(design, tracker=replace(design.tracker, kx=kx, ky=ky, ktheta=kt))
    part = _truncated(traj, steps_s)
    m = simulate_batch(d, plants, part, controller=controller, adapt=False,
                       tail_s=0.5).metrics
    xt = np.asarray(m["max_cross_track_m"], float)
    return np.where(np.isfinite(xt) & (xt < FAILED_RUN_M), xt, FAILED_RUN_M)


def _truncated(traj, duration_s: float):
    """The reference up to ``duration_s`` (its path up to where it is then): the tracking error
    along the start, the first corner and the next side, without the rest of the square."""
    from chairpilot.runtime.trajectory import Trajectory

    k = min(len(traj.t), int(round(duration_s / traj.dt)) + 1)
    end = np.array([traj.x[k - 1], traj.y[k - 1]])
    d = np.hypot(*(traj.path_xy - end).T)
    j = int(np.argmin(d)) + 1
    return Trajectory(traj.t[:k], traj.x[:k], traj.y[:k], traj.theta[:k], traj.v[:k],
                      traj.w[:k], traj.path_xy[:max(j, 2)], name=traj.name,
                      footprint=traj.footprint, params=dict(traj.params))


def optimise_tracker(design, *, seed: int = 0, n_corners: int = 64, n_samples: int = 64,
                     max_evaluations: int | None = None) -> tuple[np.ndarray, dict]:
    """Tracker gains (kx, ky, ktheta) for ``design`` (with ``pid``); (gains, record).

    ``record`` is the artefact's ``tracker_design``: method, why, the objective with the
    starting and the chosen gains, the plants and the evaluations.
    """
    from scipy.optimize import minimize

    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.family import design_family, family_plants
    from chairpilot.simulation.plant import SampledPlant

    t0 = time.process_time()
    if max_evaluations is None:
        max_evaluations = MAX_EVALUATIONS
    start = np.array([design.tracker.kx, design.tracker.ky, design.tracker.ktheta], float)
    plants = family_plants(design_family(design), n_corners=n_corners, n_samples=n_samples,
                           seed=seed, include_nominal=True)
    traj = load_path("square", limits=design.limits, wheelbase=design.geometry.wheelbase,
                     footprint=design.footprint)
    horizon = SQUARE_PART * traj.duration
    first = _square_cost(design, SampledPlant.stack(plants, design.ts,
                                                    u_max=design.limits.u_max),
                         traj, start, horizon)
    worst = np.argsort(first[1:])[::-1][:N_WORST] + 1
    sub = SampledPlant.stack([plants[0]] + [plants[i] for i in worst], design.ts,
                             u_max=design.limits.u_max)
    log_lo, log_hi = np.log(start * GAIN_RANGE[0]), np.log(start * GAIN_RANGE[1])
    history: list[float] = []

    def cost(z: np.ndarray) -> float:
        g = np.exp(np.clip(z, log_lo, log_hi))
        xt = _square_cost(design, sub, traj, g, horizon)
        j = float(np.max(xt) + NOMINAL_SHARE * xt[0])
        history.append(j)
        return j

    j0 = cost(np.log(start))
    res = minimize(cost, np.log(start), method="Nelder-Mead",
                   bounds=list(zip(log_lo, log_hi)),
                   options={"maxfev": max_evaluations, "xatol": 0.02, "fatol": 1e-4,
                            "initial_simplex": np.log(start) + np.vstack(
                                [np.zeros(3), 0.4 * np.eye(3)])})
    best = np.exp(np.clip(res.x, log_lo, log_hi))
    # the search saw part of the square: the whole square decides between the two (a gain
    # that is good on the first corner may let a later one grow)
    # with every exported controller (measured: gains tuned with the PID pair alone made
    # the network of a fast chair leave the square)
    ctrls = ("pid", "nn") if design.nn is not None else ("pid",)

    def whole(g: np.ndarray) -> float:
        return max(float(np.max(xt) + NOMINAL_SHARE * xt[0]) for xt in (
            _square_cost(design, sub, traj, g, traj.duration, controller=c) for c in ctrls))
    full = {"start": whole(start), "best": whole(best)}
    j1 = float(res.fun)
    keep = j1 < j0 and full["best"] < full["start"]
    gains = best if keep else start
    record = {"method": "optimised" if keep else "optimised (the starting gains kept)",
              "why": ("the closed loop on the square over the family: worst max cross-track "
                      f"+ {NOMINAL_SHARE:g} x the nominal chair's, over the nominal chair and "
                      f"the {len(worst)} of {len(plants) - 1} family plants where the starting "
                      f"gains do worst (first {100 * SQUARE_PART:g} % of the square, PID pair); "
                      "scipy Nelder-Mead in log gains"),
              "start": {"kx": start[0], "ky": start[1], "ktheta": start[2]},
              "objective_start_m": j0, "objective_m": j1 if keep else j0,
              "whole_square_m": {"start": full["start"], "chosen": full["best" if keep
                                                                     else "start"]},
              "evaluations": len(history), "cpu_s": time.process_time() - t0,
              "plants": {"corners": n_corners, "samples": n_samples, "seed": seed,
                         "in_objective": 1 + len(worst)}}
    if not math.isfinite(j1):
        record["method"] = "optimised (the starting gains kept)"
    return gains, record
