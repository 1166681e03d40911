"""Acceptance on the tasks: the whole closed loop on the reference tasks, nominal chair and family.

A design is *accepted* (SAFETY S16: only an accepted design drives a real chair) only when,
with each exported controller (the neural pair and the PID pair), on the nominal chair and on
the family (a seeded subset of its corners and a seeded Monte Carlo sample of at least
:data:`MC_SAMPLES` plants, :func:`chairpilot.simulation.family.family_plants`):

* the 10 m square keeps the max cross-track error <= :data:`SQUARE_MAX_CROSS_TRACK_M`;
* the door keeps >= :data:`DOOR_MIN_CLEARANCE_M` between the chair's own footprint
  (``[footprint]`` of the model) and the door frame;
* every run completes (at rest at the goal within :data:`TAIL_S` after the reference ends);
* the neural controller never falls back to the PID on the nominal chair;
* on the nominal chair the same holds through the runtime loop on the simulated chair (its
  encoder counts, odometry and supervisor, which the batch engine leaves out): ``runtime_loop``
  of the section holds each run's figure;
* with the NMPC as the design's tracker (``tracker.nmpc``): the NMPC holds the same tasks in
  the runtime loop, on the nominal chair and on the family corners where Kanayama's law did
  worst (:mod:`chairpilot.design.control.nmpc_acceptance`).

Every run is the batch engine (:func:`chairpilot.simulation.batch.simulate_batch`: the chair's own
kernels on a batch axis, online adaptation as on the chair; all tasks and controllers in one
batch, :func:`chairpilot.simulation.batch.simulate_groups`) along the reference the chair
itself follows (:func:`chairpilot.runtime.trajectory.load_path`: the task's speed for this chair, its
wheelbase and footprint). :func:`task_acceptance` returns the ``acceptance`` section of the
artefact (:class:`chairpilot.runtime.artefact.Acceptance`); each failed check is one line of
``reasons`` naming the task, the controller and the figure against its bound.
"""

from __future__ import annotations

import math
import time

import numpy as np

from .bounds import DOOR_MIN_CLEARANCE_M, METRIC_NAMES, SQUARE_MAX_CROSS_TRACK_M, TASKS

__all__ = ["task_acceptance", "SQUARE_MAX_CROSS_TRACK_M", "DOOR_MIN_CLEARANCE_M",
           "MC_SAMPLES", "MC_CORNERS", "TASKS", "TAIL_S"]

MC_SAMPLES = 200  # seeded Monte Carlo plants of the family
MC_CORNERS = 64  # seeded corners of the family (all of them when it has fewer)
#: [s] simulated after the end of the reference for the chair to come to rest: a chair with
#: slow loops on a slow family corner stops later (measured, slow LUCI chair: PID runs 2-5 mm
#: from the goal still creeping at 2.1-2.8 cm/s 3 s after the end, at rest within 6 s)
TAIL_S = 6.0


def _fin(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _causes(design, task: str, traj) -> str:
    """What the design knows of why ``task`` can miss on this chair ("" when nothing): the
    footprint that cannot clear the door even on the reference, or the tasks' speed already
    at the tracker design's floor without holding the tasks (the drive loops lag too much)."""
    from chairpilot.design.control.tracker import MIN_SPEED_SCALE, door_allowance

    out = ""
    if task == "door" and traj.door is not None:
        c0, _ = door_allowance(traj)
        if c0 < DOOR_MIN_CLEARANCE_M:
            out += (f"; the footprint ({design.footprint.width:g} m wide) clears the "
                    f"{traj.door.width:g} m door by only {100 * c0:.1f} cm on the reference "
                    "itself: no speed or gains take that back")
    td = design.tracker_design or {}
    search = td.get("speed_search") or []
    scale = td.get("speed_scale")
    if scale is not None and scale <= MIN_SPEED_SCALE + 1e-9 and search and \
            min(float(p.get("miss", math.inf)) for p in search) > 1.0:
        at = min(search, key=lambda p: float(p.get("scale", 1.0)))
        per = at.get("by_controller") or {}
        floor = (f"; the tasks' speed is at the tracker design's floor ({MIN_SPEED_SCALE:g} x "
                 "the usual share of v_max)")
        if "nn" in per and "pid" in per and per["pid"]["miss"] <= 1.0 < per["nn"]["miss"]:
            out += (f"{floor}, where the PID holds the tasks (square "
                    f"{100 * per['pid']['square_worst_m']:.1f} cm, door "
                    f"{100 * per['pid']['door_worst_clearance_m']:.1f} cm on the tracker "
                    "design's plants) and the network does not (square "
                    f"{100 * per['nn']['square_worst_m']:.1f} cm, door "
                    f"{100 * per['nn']['door_worst_clearance_m']:.1f} cm): the network's "
                    "training, not the speed")
        else:
            out += f"{floor} and still missed there: the chair's drive loops lag too much"
    return out


def _check(task: str, controller: str, m: dict, cause: str = "") -> tuple[dict, list[str]]:
    """The TaskCheck document of one batch run (index 0 = nominal) and its reasons (a failed
    figure followed by ``cause``, what the design knows of why)."""
    metric, bound, upper = TASKS[task]
    vals = np.asarray(m[metric], float)
    done = np.asarray(m["completed"], bool)
    finite = np.isfinite(vals)
    worst = (np.max(vals) if upper else np.min(vals)) if np.all(finite) else math.nan
    within = finite & ((vals <= bound) if upper else (vals >= bound))
    fallback = bool(np.asarray(m["fallback"], bool)[0]) and controller == "nn"
    reasons = []
    label = f"{task} with {controller}"
    fell = np.asarray(m["fallback"], bool)
    if not np.all(within):
        k = int(np.argmax(vals) if upper else np.argmin(np.where(finite, vals, -np.inf)))
        where = "the nominal chair" if k == 0 else f"family plant {k} of {len(vals) - 1}"
        # the cause when it is the drive loops: the network fell back to the PID there
        fell_back = (f"; the neural controller fell back to the PID on {int(np.sum(fell[1:]))}"
                     f" of {len(vals) - 1} family plants, that one among them"
                     if controller == "nn" and k > 0 and fell[k] else "")
        reasons.append(f"{label}: {METRIC_NAMES[metric]} {100 * vals[k]:.1f} cm on {where}, needed "
                       f"{'<=' if upper else '>='} {100 * bound:g} cm (nominal "
                       f"{100 * vals[0]:.1f} cm{fell_back}{cause})")
    if not np.all(done):
        reasons.append(f"{label}: {int(np.sum(~done))} of {len(done)} runs did not complete"
                       + (" (the nominal chair among them)" if not done[0] else ""))
    if fallback:
        reasons.append(f"{label}: the neural controller fell back to the PID on the nominal "
                       "chair")
    doc = {"task": task, "controller": controller, "metric": metric, "bound": bound,
           "nominal": _fin(vals[0]), "family_worst": _fin(worst),
           "completed_fraction": float(np.mean(done)), "fallback_nominal": fallback,
           "n_plants": len(vals), "passed": not reasons}
    return doc, reasons


def task_acceptance(design, *, seed: int = 0, n_corners: int = MC_CORNERS,
                    n_samples: int = MC_SAMPLES, controllers: tuple[str, ...] | None = None,
                    tasks: tuple[str, ...] = tuple(TASKS), progress=None) -> dict:
    """The ``acceptance`` section of ``design`` (a design with ``pid``, and ``nn`` to check it).

    Parameters
    ----------
    design : DriveDesign
    seed : int
        seed of the family's corners and Monte Carlo samples.
    n_corners, n_samples : int
        how much of the family is run (the nominal chair always is, first).
    controllers : tuple of str, optional
        default: ``("nn", "pid")``, or ``("pid",)`` for a design without a network.
    progress : object with ``update(n, note=)``, optional
        advanced once per task and controller.

    Returns
    -------
    dict
        ``{accepted, tasks: {"square/nn": {...}, ...}, reasons: [...], plants: {...}}``.
    """
    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.batch import BatchGroup, batch_loop, simulate_groups
    from chairpilot.simulation.family import design_family, family_plants
    from chairpilot.simulation.plant import SampledPlant

    from .nmpc_acceptance import nmpc_checks, worst_corners

    if controllers is None:
        controllers = ("nn", "pid") if design.nn is not None else ("pid",)
    family = design_family(design)
    plants = family_plants(family, n_corners=n_corners, n_samples=n_samples,
                           seed=seed, include_nominal=True)
    sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    n_corners_run = min(n_corners, len(family.corner_parameters()))  # the corners among plants
    t0 = time.process_time()
    checks, reasons, speeds = {}, [], {}
    worst = {}  # task -> the corners where Kanayama did worst (for the NMPC's checks)
    trajs = {task: load_path(task, limits=design.limits, wheelbase=design.geometry.wheelbase,
                             footprint=design.footprint) for task in tasks}
    # every task with every controller: one batch (simulate_batch's runs, the same bits)
    loops = {ctrl: batch_loop(design, sp, controller=ctrl) for ctrl in controllers}
    cases = [(task, ctrl) for ctrl in controllers for task in tasks]
    runs = dict(zip(cases, simulate_groups([BatchGroup(loops[c], trajs[t]) for t, c in cases],
                                           tail_s=TAIL_S)))
    for task in tasks:
        traj = trajs[task]
        speeds[task] = float(np.max(traj.v))
        cause = _causes(design, task, traj)
        for ctrl in controllers:
            res = runs[(task, ctrl)]
            doc, why = _check(task, ctrl, res.metrics, cause)
            checks[f"{task}/{ctrl}"] = doc
            reasons += why
            if ctrl == controllers[0]:
                worst[task] = worst_corners(res.metrics[TASKS[task][0]], n_corners_run,
                                            TASKS[task][2])
            if progress is not None:
                progress.update(1, note=f"{task}/{ctrl}")
    loop, why = _runtime_loop_checks(design, trajs, controllers, checks)
    reasons += why
    if getattr(design.tracker, "nmpc", None) is not None:
        more, why = nmpc_checks(design, plants, worst, controller=controllers[0],
                                progress=progress)
        checks.update(more)
        reasons += why
    return {"accepted": not reasons, "tasks": checks, "reasons": reasons,
            "plants": {"nominal": 1, "corners": n_corners, "samples": n_samples, "seed": seed},
            "reference_speed_mps": speeds, "runtime_loop": loop,
            "cpu_s": time.process_time() - t0}


def _runtime_loop_checks(design, trajs: dict, controllers, checks: dict
                         ) -> tuple[dict, list[str]]:
    """Every task with every controller once more on the nominal chair, through the runtime
    loop on the simulated chair (:func:`chairpilot.simulation.harness.simulate_run`): what the
    batch engine leaves out -- the encoder's counts, the odometry, the supervisor -- can make a
    network weave that the batch found good. Each check the batch passed is run: one that
    misses the task's bound, does not complete or falls back to the PID fails (``checks``
    updated in place) with one line each; returns ``({"square/nn": {"figure", "completed",
    "fallback"}, ...}, reasons)``."""
    from chairpilot.runtime.runs import task_failure

    from .loop_runs import loop_metrics, nn_fell_back

    loop: dict = {}
    reasons: list[str] = []
    for task, traj in trajs.items():
        metric, bound, upper = TASKS[task]
        for ctrl in controllers:
            if not checks[f"{task}/{ctrl}"]["passed"]:
                continue  # refused already, with its reason
            m = loop_metrics(design, traj, controller=ctrl)
            x = m.get(metric)
            v = math.nan if x is None else float(x)
            fail = task_failure(m)
            done = bool(m.get("completed")) and fail is None
            fell = ctrl == "nn" and nn_fell_back(m)
            loop[f"{task}/{ctrl}"] = {"figure": _fin(v), "completed": done, "fallback": fell}
            label = f"{task} with {ctrl} in the runtime loop"
            why = []
            if not (math.isfinite(v) and ((v <= bound) if upper else (v >= bound))):
                batch = checks[f"{task}/{ctrl}"]["nominal"]
                why.append(f"{label}: {METRIC_NAMES[metric]} {100 * v:.1f} cm on the nominal chair, "
                           f"needed {'<=' if upper else '>='} {100 * bound:g} cm (the batch "
                           "engine's nominal " + ("n/a" if batch is None else
                                                  f"{100 * batch:.1f} cm") + ")")
            if not done:
                why.append(f"{label}: did not complete on the nominal chair "
                           f"({fail or 'not completed'})")
            if fell:
                why.append(f"{label}: the neural controller fell back to the PID on the "
                           "nominal chair")
            if why:
                checks[f"{task}/{ctrl}"]["passed"] = False
                reasons += why
    return loop, reasons
