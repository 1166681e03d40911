"""Acceptance of the NMPC tracker on the tasks: the runtime loop, nominal chair and worst corners.

A design whose tracker is the NMPC (``tracker.nmpc``) is accepted (SAFETY S16) only when, besides
Kanayama's checks of :mod:`chairpilot.design.control.task_acceptance`, the NMPC itself holds the
tasks: the batch engine runs Kanayama's law only, so the NMPC runs in the runtime loop
(:func:`chairpilot.simulation.harness.simulate_run`, lock-step, the solve's budget not
enforced: :class:`chairpilot.runtime.nmpc.NmpcTracker`, the numpy scheme) with the exported
neural drive loops, on the nominal chair and on the :data:`NMPC_CORNERS` family corners where
Kanayama's law did worst on the same task (:func:`worst_corners` of the batch run), and every
run must

* complete the task (at rest at the goal; no fault);
* keep the task's figure within Kanayama's bound (the square's max cross-track, the door's
  clearance: :data:`chairpilot.design.control.bounds.TASKS`);
* on the nominal chair, use no Kanayama command (no NMPC fallback) and no PID (no NN fallback).

Each failed check is one line of ``reasons`` naming the task, the chair and the figure
(:func:`nmpc_checks`); the checks are entries ``square/nmpc`` and ``door/nmpc`` of the
acceptance's ``tasks``.
"""

from __future__ import annotations

import math

import numpy as np

from .loop_runs import loop_metrics, nn_fell_back

__all__ = ["NMPC_CORNERS", "worst_corners", "nmpc_checks"]

NMPC_CORNERS = 2  # family corners per task on which the NMPC runs (Kanayama's worst)


def worst_corners(values, n_corners: int, upper: bool, k: int = NMPC_CORNERS) -> list[int]:
    """The plant indices (1..n_corners: the corners after the nominal chair at 0) of the ``k``
    corners with the worst ``values`` (the largest when ``upper``, else the smallest; a
    non-finite value is the worst).

    >>> worst_corners([0.01, 0.02, 0.05, 0.03, 9.0], 3, True)
    [2, 3]
    >>> worst_corners([0.2, 0.1, float("nan"), 0.15], 3, False)
    [2, 1]
    """
    v = np.asarray(values, float)[1:1 + n_corners]
    bad = np.where(np.isfinite(v), v if upper else -v, np.inf)
    order = np.argsort(-bad, kind="stable")[:max(0, int(k))]
    return [int(i) + 1 for i in order]


def _run(design, traj, plant, controller: str) -> dict:
    """The metrics of one NMPC run along ``traj`` on ``plant`` (None: the nominal chair)."""
    from chairpilot.runtime.nmpc import NmpcTracker

    return loop_metrics(design, traj, controller=controller, plant=plant,
                        tracker_strategy=NmpcTracker(design.tracker.nmpc, enforce_budget=False))


def nmpc_checks(design, plants, worst: dict, *, controller: str = "nn",
                tasks: tuple[str, ...] | None = None, progress=None
                ) -> tuple[dict, list[str]]:
    """The NMPC's checks (module docstring): ``({"square/nmpc": TaskCheck doc, ...},
    reasons)``.

    Parameters
    ----------
    design : a design with ``tracker.nmpc`` (fitted to ``controller``'s loops)
    plants : the plants of the acceptance (index 0 the nominal chair)
    worst : task -> the indices into ``plants`` of the corners to run besides the nominal
        chair (:func:`worst_corners`); the tasks run are its keys unless ``tasks`` is given
    progress : object with ``update(n, note=)``, advanced once per task
    """
    from chairpilot.runtime.runs import task_failure
    from chairpilot.runtime.trajectory import load_path

    from .bounds import METRIC_NAMES, TASKS

    checks: dict = {}
    reasons: list[str] = []
    for task in (tuple(worst) if tasks is None else tasks):
        metric, bound, upper = TASKS[task]
        traj = load_path(task, limits=design.limits, wheelbase=design.geometry.wheelbase,
                         footprint=design.footprint)
        idx = [0] + [int(i) for i in worst.get(task, ())]
        n_all = len(plants) - 1
        label = f"{task} with the NMPC"
        vals, done, why = [], [], []
        for i in idx:
            m = _run(design, traj, None if i == 0 else plants[i], controller)
            x = m.get(metric)
            vals.append(math.nan if x is None else float(x))
            fail = task_failure(m)
            done.append(bool(m.get("completed")) and fail is None)
            where = "the nominal chair" if i == 0 else f"family plant {i} of {n_all}"
            if not done[-1]:
                reasons.append(f"{label}: did not complete on {where} ("
                               f"{fail or 'not completed'}; final position error "
                               f"{100 * float(m.get('final_position_error_m') or math.nan):.1f}"
                               " cm)")
            if i == 0:
                nfb = int(m.get("tracker_fallbacks") or 0)
                if nfb:
                    reasons.append(f"{label}: {nfb} periods used Kanayama's command on the "
                                   "nominal chair (the solve failed)")
                nn_fb = nn_fell_back(m)
                if nn_fb and controller == "nn":
                    reasons.append(f"{label}: the neural controller fell back to the PID on "
                                   "the nominal chair")
                why.append(nn_fb and controller == "nn")
        v = np.asarray(vals)
        within = np.isfinite(v) & ((v <= bound) if upper else (v >= bound))
        if not np.all(within):
            k = int(np.argmax(np.where(np.isfinite(v), v if upper else -v, np.inf)))
            where = "the nominal chair" if idx[k] == 0 else f"family plant {idx[k]} of {n_all}"
            reasons.append(f"{label}: {METRIC_NAMES[metric]} {100 * v[k]:.1f} cm on {where}, needed "
                           f"{'<=' if upper else '>='} {100 * bound:g} cm (nominal "
                           f"{100 * v[0]:.1f} cm)")
        worst_v = (float(np.max(v)) if upper else float(np.min(v))) if np.all(np.isfinite(v)) \
            else None
        passed = bool(np.all(within) and np.all(done)) and not any(
            r.startswith(label) for r in reasons)
        checks[f"{task}/nmpc"] = {
            "task": task, "controller": controller, "metric": metric, "bound": bound,
            "nominal": float(v[0]) if math.isfinite(v[0]) else None, "family_worst": worst_v,
            "completed_fraction": float(np.mean(done)), "fallback_nominal": bool(why[0]),
            "n_plants": len(idx), "passed": passed}
        if progress is not None:
            progress.update(1, note=f"{task}/nmpc")
    return checks, reasons
