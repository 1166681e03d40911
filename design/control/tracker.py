"""The tracker designed for the chair: Kanayama's gains and the tasks' speed, on the closed loop.

The paper's gains (kx = 1, ky = 3, ktheta = 2) and the paper's task speeds (a share of v_max)
are one chair's. :func:`optimise_tracker` chooses both for the chair at hand on the whole
closed loop -- the tracking law, the motion limits, the designed drive loops and the chair,
through the batch engine's kernels (:mod:`chairpilot.simulation.batch`) -- on the square over
the family, with every exported controller (the PID pair and the network):

1. the plants: the nominal chair and the :data:`N_WORST` family plants where the starting gains
   do worst on the whole square (of ``n_corners`` corners and ``n_samples`` Monte Carlo plants);
2. the gains at the paper's speed share: scipy's differential evolution in the logarithms of
   the gains, within :data:`GAIN_RANGE` of the starting gains (the stability of (3.5) needs
   positive gains), from the starting gains, on the first :data:`SQUARE_PART` of the square.
   Each generation is ONE batch run of every candidate on every plant (the gains ride on the
   batch axis), so the search costs a few runs, not one per candidate. The objective is the
   worst max cross-track over the plants and both controllers plus :data:`NOMINAL_SHARE` of
   the nominal chair's; a run that does not complete or diverges costs 1 m. The whole square
   decides between the starting and the found gains (a gain good on the first corner may let
   a later one grow); the found ones are kept only when they beat them. Skipped when the
   starting gains' worst is above :data:`HOPELESS_FACTOR` x :data:`SPEED_TRIGGER_M`: no gains
   take that back (measured on the slow LUCI chair: 12.2 cm -> 7.4 cm);
3. the speed: a chair whose drive loops lag more than the paper's cannot hold the square at
   the paper's share of v_max whatever its gains (the cross-track error of a lagging chair
   grows with about the square of the speed: 2.4 measured on the slow LUCI chair of
   tests/data/chairs). When the whole square's worst is above :data:`SPEED_TRIGGER_M`, the
   tasks' speed is scaled by ``s < 1`` (``limits.task_speed_scale``) with those gains (a
   lower speed for gains that hold the faster square: the safe direction): the largest ``s``
   at which the worst is within :data:`SPEED_TARGET_M` (a margin under the acceptance's 3 cm,
   which runs more plants), by secant steps on the measured power law
   (:data:`SPEED_ITERATIONS` at most, not below :data:`MIN_SPEED_SCALE`: a chair that would
   need slower is left to the acceptance's "no"; the speeds of its usual climb by the least
   step from a point that holds, :func:`_least_steps`, run in one batch with the first step's,
   each chair with the figures of its own run). The gains are not searched again at that
   speed: measured on the light research chair, gains searched at the lower speed overfit the
   plants of the objective (the network fell back to the PID on 15 of 264 family plants and
   the chair was lost at the paper's speed share), while gains that hold the faster square
   stay robust when the speed comes down. They are only stiffened in heading, one direction:
   at every speed measured (the paper's share first), the :func:`heading_ladder` of those
   gains (ktheta x f, ky x sqrt(f), f in :data:`HEADING_FACTORS`) runs in the same batch and
   the least stiff rung that holds both tasks is taken, a rung counting only when the next
   stiffer one still keeps every chair (a margin to the gain at which the tracker with the
   chair's lag diverges; past the top rung, one more step of :data:`HEADING_MARGIN`). The
   drive loops bounded for comfort (omega overshoot <= 10 %) do not catch up the heading a
   corner loses while omega lags; the heading terms do (measured on the paper's chair with
   its comfort-bounded omega PID: the paper's gains miss the square by 11.2 cm at the
   paper's share and 3.1 cm at x0.4; with the ladder (f 3.4) it holds at 0.67 x the share:
   1.1 / 2.0 cm nominal / family worst of 264 plants, PID; docs/design-notes.md).

Where the model file gives ``[tracker]`` (or ``chairpilot design --tracker paper``), the gains
and the speed are used as given and nothing is optimised; the artefact's ``tracker_design``
records which and why.
"""

from __future__ import annotations

import math
import time
from dataclasses import replace
from typing import Any

import numpy as np

__all__ = ["optimise_tracker", "tracker_choice", "GAIN_RANGE", "N_WORST", "SQUARE_PART",
           "MAX_EVALUATIONS", "POPULATION", "NOMINAL_SHARE", "SPEED_TARGET_M",
           "MIN_SPEED_SCALE", "SPEED_ITERATIONS",
           "SPEED_TRIGGER_M", "HOPELESS_FACTOR", "DOOR_TARGET_M", "DOOR_TRIGGER_M",
           "HEADING_FACTORS", "HEADING_MARGIN", "heading_ladder", "door_allowance"]

GAIN_RANGE = (0.3, 5.0)  # each gain within these factors of the starting gain
N_WORST = 12  # family plants in the objective: where the starting gains do worst
SQUARE_PART = 0.3  # share of the square run in the objective (start, first corner, side two)
POPULATION = 12  # candidate gains per generation of the search (one batch run each)
MAX_EVALUATIONS = 48  # candidate gains evaluated by the search (POPULATION per generation)
NOMINAL_SHARE = 0.25  # weight of the nominal chair's cross-track next to the worst plant's
FAILED_RUN_M = 1.0  # [m] cost of a run that did not complete or diverged
SPEED_TARGET_M = 0.02  # [m] worst whole-square cross-track the chosen speed aims at
#: the tasks' speed is not scaled below this share (measured, Quantum 6000: with the margin of
#: the heading ladder's top rung nothing holds at x0.35; at x0.3 f 3.4 does, 1.66 cm worst)
MIN_SPEED_SCALE = 0.3
SPEED_ITERATIONS = 3  # secant steps of the speed at most
SPEED_TRIGGER_M = 0.027  # [m] above this worst at the paper's speed share, slower tasks
HOPELESS_FACTOR = 2.0  # starting gains worse than this x the trigger: no search at full speed
DOOR_TARGET_M = 0.09  # [m] worst door clearance the chosen speed and gains aim at (bound: 8 cm)
DOOR_TRIGGER_M = 0.085  # [m] below this worst at the paper's speed share, slower tasks
#: the heading ladder of the speed step: ktheta x f and ky x sqrt(f) of the gains chosen at the
#: paper's speed share (kx kept), tried at every speed the speed search measures
HEADING_FACTORS = (1.0, 1.5, 2.25, 3.4, 5.0)
#: the top rung counts only when the heading stiffened once more by this factor still keeps
#: every chair (as every other rung counts only when the next one does)
HEADING_MARGIN = 1.5


def heading_ladder(gains: np.ndarray) -> np.ndarray:
    """(len(HEADING_FACTORS), 3) tracker gains: ``gains`` with the heading stiffened by each
    factor f of :data:`HEADING_FACTORS` (ktheta x f, ky x sqrt(f), kx kept), least stiff
    first. The drive loops bounded for comfort (omega overshoot <= 10 %) do not catch up the
    heading a corner loses while omega lags its target; the tracker's heading terms do, and
    the stiffer they are the smaller the corner's error, up to a gain at which the loop with
    the chair's lag becomes unstable (higher the slower the tasks: Kanayama's turn-rate
    correction scales with the reference speed)."""
    g = np.asarray(gains, float)
    f = np.asarray(HEADING_FACTORS, float)
    return np.column_stack([np.full_like(f, g[0]), g[1] * np.sqrt(f), g[2] * f])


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
    return {"method": "to be optimised", "why": "no [tracker] given: the gains and the tasks' "
            "speed are chosen for this chair by optimising the closed loop on the square over "
            "the family when the design is trained (the paper's until then)"}


def _run_figures(design, plants: list, trajs: list, gains: np.ndarray, *,
                 controllers: tuple[str, ...], duration_s: float | None = None
                 ) -> dict[tuple[int, str], dict[str, np.ndarray]]:
    """Max cross-track [m] (and, on the door, the footprint's door clearance [m]) of every
    candidate on every plant, each (n_candidates, n_plants), per reference ``trajs[i]`` and
    controller: ``{(i, controller): figures}``.

    ``gains`` (S, 3) candidates; the S x P runs of every reference and controller are ONE
    batch (:func:`chairpilot.simulation.batch.simulate_groups`: the gains on its batch axis,
    a group per reference and controller), along each reference up to ``duration_s`` (default
    all of it, with 0.5 s to come to rest; no chair held at the end). A run that diverged or
    went 1 m off costs 1 m of cross-track and has no clearance (0 m); it leaves the batch
    when it is found so (its figures are known then)."""
    from chairpilot.simulation.batch import (BatchGains, BatchGroup, batch_loop, repeat_stack,
                                             simulate_groups)
    from chairpilot.simulation.plant import SampledPlant

    g = np.atleast_2d(np.asarray(gains, float))
    S, P = len(g), len(plants)
    parts = [t if duration_s is None else _truncated(t, duration_s) for t in trajs]
    sp = repeat_stack(SampledPlant.stack(list(plants), design.ts, u_max=design.limits.u_max), S)
    gains_axis = BatchGains(*(np.repeat(g[:, i], P) for i in range(3)))
    cases, groups = [], []
    for c in controllers:  # a controller's groups side by side: one drive step for them
        loop = replace(batch_loop(design, sp, controller=c, adapt=False),
                       tracker=gains_axis)  # type: ignore[arg-type]  # read as arrays
        for i, part in enumerate(parts):
            cases.append((i, c))
            groups.append(BatchGroup(loop, part))
    out = {}
    for case, res in zip(cases, simulate_groups(groups, tail_s=0.5, hold=False,
                                                give_up_m=FAILED_RUN_M)):
        m = res.metrics
        xt = m["max_cross_track_m"]  # (NaN where the run diverged)
        ok = np.isfinite(xt) & (xt < FAILED_RUN_M)
        fig = {"max_cross_track_m": np.where(ok, xt, FAILED_RUN_M).reshape(S, P)}
        if "min_door_clearance_m" in m:
            clr = np.asarray(m["min_door_clearance_m"], float)
            fig["min_door_clearance_m"] = np.where(ok & np.isfinite(clr), clr,
                                                   0.0).reshape(S, P)
        out[case] = fig
    return out


def _cross_track(design, plants: list, traj, gains: np.ndarray, *,
                 controllers: tuple[str, ...], duration_s: float | None = None) -> np.ndarray:
    """Max cross-track [m] of every candidate on every plant, the larger over the
    ``controllers``: (n_candidates, n_plants) (:func:`_run_figures`, one batch; a run that
    diverged or went 1 m off costs 1 m)."""
    f = _run_figures(design, plants, [traj], gains, controllers=controllers,
                     duration_s=duration_s)
    return np.max([f[(0, c)]["max_cross_track_m"] for c in controllers], axis=0)


def door_allowance(traj) -> tuple[float, float]:
    """(c0, allowance) [m] of the door task ``traj``: c0 the clearance of the chair's footprint
    on the reference itself (no tracking error), the allowance ``c0 - DOOR_TARGET_M`` the
    tracking error the door leaves the speed search (<= 0: no speed passes the door)."""
    from chairpilot.runtime.metrics import min_door_clearance

    ref = np.column_stack([traj.x, traj.y, traj.theta])
    c0 = float(min_door_clearance(ref, traj.door, traj.footprint))
    return c0, c0 - DOOR_TARGET_M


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


def _least_steps(scale: float, hi_scale: float | None, n: int) -> list[float]:
    """The next (at most ``n``) scales :func:`_speed` measures after ``scale`` when each
    measured one holds the tasks and the secant step from it is below the least step (x
    1.04): ``scale`` x 1.04, that x 1.04, ... (the same operations as the search), up to where
    the search stops (at 1, or within 8 % under ``hi_scale``, the nearest scale that
    missed). The search's usual climb from a point that holds: the secant aims at 0.97 of
    the target, so from there it steps up by less than 4 %, and the least step is taken."""
    out, s = [], scale
    for _ in range(n):
        if s >= 1.0 or (hi_scale is not None and hi_scale / s < 1.08):
            break
        s = min(1.0, max(MIN_SPEED_SCALE, s * 1.04))
        out.append(s)
    return out


def _speed(measure, points: list[dict], gains: str, prefetch=None) -> float:
    """The largest tasks' speed scale in (0, 1] whose ``miss`` is within 1: ``measure(scale)``
    gives ``{"miss": ...}`` (and the figures behind it), the larger of the worst whole-square
    cross-track over :data:`SPEED_TARGET_M` and the door's lost clearance over what the door
    allows (:func:`_miss`). Secant steps on the power law ``miss = a scale^p`` through the
    nearest measured points above and below 1 (``points``: the measurements so far with these
    gains, appended to). Not below :data:`MIN_SPEED_SCALE`; when even that misses,
    :data:`MIN_SPEED_SCALE`.

    ``prefetch(scales)``, when given, is told before each measurement from a point that holds
    the scale to measure and the ones the search measures next if it climbs
    (:func:`_least_steps`), so that they can be run in one batch ahead of their ``measure``;
    what the search measures and decides is the same. (Not from the first point below a
    miss: whether the secant's first step from there is the least one is not known ahead.)"""
    mine = [p for p in points if p["gains"] == gains]
    for n in range(SPEED_ITERATIONS):
        ok = [p for p in mine if p["miss"] <= 1.0]
        bad = [p for p in mine if p["miss"] > 1.0]
        lo = max(ok, key=lambda p: p["scale"]) if ok else None
        hi = min(bad, key=lambda p: p["scale"]) if bad else None
        if lo is not None and (lo["scale"] >= 1.0 or (
                hi is not None and hi["scale"] / lo["scale"] < 1.08)):
            break
        if lo is None and (hi is None or hi["scale"] <= MIN_SPEED_SCALE):
            break
        if lo is not None and hi is not None:
            p = math.log(hi["miss"] / max(lo["miss"], 1e-6)) / math.log(
                hi["scale"] / lo["scale"])
        else:
            p = 2.0  # the lag's cross-track grows with the square of the speed
        p = min(max(p, 1.0), 4.0)
        ref = lo if lo is not None else hi
        assert ref is not None
        s = ref["scale"] * (0.97 / max(ref["miss"], 1e-6)) ** (1.0 / p)
        s = min(s, 1.0 if hi is None else hi["scale"] / 1.04)
        if lo is not None:
            s = max(s, lo["scale"] * 1.04)
        s = min(1.0, max(MIN_SPEED_SCALE, s))
        if prefetch is not None and lo is not None:  # (a step from a point that holds)
            prefetch([s, *_least_steps(s, None if hi is None else hi["scale"],
                                       SPEED_ITERATIONS - n - 1)])
        rec = {"scale": s, **measure(s), "gains": gains}
        points.append(rec)
        mine.append(rec)
    ok = [p for p in mine if p["miss"] <= 1.0]
    return max(p["scale"] for p in ok) if ok else MIN_SPEED_SCALE


def _miss(square_worst_m: float, door_worst_m: float | None, c0: float, *,
          square_target: float = SPEED_TARGET_M, door_target: float = DOOR_TARGET_M) -> float:
    """How far a speed misses the tasks (<= 1: holds them): the larger of the square's worst
    max cross-track over ``square_target`` and the door clearance the tracking lost (``c0``,
    the footprint's clearance on the reference, less the worst clearance) over what the door
    allows down to ``door_target``. Both grow with the speed like the tracking error; a door
    that leaves nothing at ``door_target`` even on the reference (``c0 <= door_target``) is
    not the speed's to meet and counts no more (the acceptance names it)."""
    m = square_worst_m / square_target
    if door_worst_m is not None and c0 > door_target:
        m = max(m, (c0 - door_worst_m) / (c0 - door_target))
    return float(m)


def _objective(xt: np.ndarray) -> np.ndarray:
    """Per candidate: worst max cross-track + NOMINAL_SHARE x the nominal chair's (plant 0)."""
    return np.max(xt, axis=-1) + NOMINAL_SHARE * xt[..., 0]


def optimise_tracker(design, *, seed: int = 0, n_corners: int = 64, n_samples: int = 64,
                     max_evaluations: int | None = None) -> tuple[np.ndarray, dict]:
    """Tracker gains (kx, ky, ktheta) and the tasks' speed for ``design`` (with ``pid``, and
    ``nn`` when trained); (gains, record).

    ``record`` is the artefact's ``tracker_design``: method, why, the speed scale chosen
    (``speed_scale``, 1 when the paper's share holds) with its measurements, the objective
    with the starting and the chosen gains, the plants and the evaluations.
    """
    from scipy.optimize import differential_evolution

    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.family import design_family, family_plants

    t0 = time.process_time()
    if max_evaluations is None:
        max_evaluations = MAX_EVALUATIONS
    ctrls = ("pid", "nn") if design.nn is not None else ("pid",)
    start = np.array([design.tracker.kx, design.tracker.ky, design.tracker.ktheta], float)
    plants = family_plants(design_family(design), n_corners=n_corners, n_samples=n_samples,
                           seed=seed, include_nominal=True)

    def task(name: str, scale: float):
        lim = replace(design.limits, task_speed_scale=None if scale >= 1.0 else scale)
        return load_path(name, limits=lim, wheelbase=design.geometry.wheelbase,
                         footprint=design.footprint)

    def square(scale: float):
        return task("square", scale)

    def worst(ps, traj, g, duration=None) -> np.ndarray:
        """(S, P): the larger of the controllers' max cross-track (one batch run)."""
        return _cross_track(design, ps, traj, g, controllers=ctrls, duration_s=duration)

    door_ref = task("door", 1.0)
    c0, allowance = door_allowance(door_ref)
    runs = 0
    # 1. the plants where the starting gains do worst (whole square, the paper's speed share)
    first = worst(plants, square(1.0), start[None])[0]
    runs += 1
    order = np.argsort(first[1:])[::-1][:N_WORST] + 1
    sub = [plants[0]] + [plants[i] for i in order]
    log_lo, log_hi = np.log(start * GAIN_RANGE[0]), np.log(start * GAIN_RANGE[1])
    history: list[float] = []
    generations = max(1, int(max_evaluations) // POPULATION)

    def search(scale: float, x0: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Differential evolution of the gains at ``scale`` from ``x0``: (best, J(x0), J)."""
        nonlocal runs
        traj = square(scale)
        part = SQUARE_PART * traj.duration
        generation: list[np.ndarray] = []  # the first generation's objective (x0's first)

        def cost(z: np.ndarray) -> np.ndarray:  # z (3, S): the candidates of a generation
            nonlocal runs
            g = np.exp(np.clip(np.asarray(z, float).T, log_lo, log_hi))
            j = _objective(worst(sub, traj, g, part))
            runs += 1
            history.extend(j.tolist())
            if not generation:
                generation.append(j)
            return j

        # the first generation is the initial population, x0 its first member: J(x0) is read
        # off it (no run of its own)
        res = differential_evolution(cost, list(zip(log_lo, log_hi)), x0=np.log(x0),
                                     popsize=max(1, POPULATION // 3), maxiter=generations - 1,
                                     init="latinhypercube", polish=False, tol=1e-3, seed=seed,
                                     vectorized=True, updating="deferred")
        return np.exp(np.clip(res.x, log_lo, log_hi)), float(generation[0][0]), float(res.fun)

    def figures_at(scales: list[float], candidates: list[np.ndarray], *,
                   tasks=("square", "door")) -> list[dict[str, np.ndarray]]:
        """Per scale, per task, (C, n, P): the whole square's max cross-track and the door's
        clearance of the candidates at that scale, with each controller (every scale, task
        and controller in one batch run: a chair's figures are those of its own run)."""
        nonlocal runs
        f = _run_figures(design, sub, [task(name, sc) for sc in scales for name in tasks],
                         np.vstack(candidates), controllers=ctrls)
        runs += 1
        key = {"square": "max_cross_track_m", "door": "min_door_clearance_m"}
        return [{name: np.array([f[(j * len(tasks) + i, c)][key[name]] for c in ctrls])
                 for i, name in enumerate(tasks)} for j in range(len(scales))]

    def figures(scale: float, candidates: list[np.ndarray]) -> dict[str, np.ndarray]:
        """:func:`figures_at` of one scale."""
        return figures_at([scale], candidates)[0]

    def decide(scale: float, candidates: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(n, P) whole-square cross-track (the larger over the controllers) and (n, P) door
        clearance (the smaller) of the candidates at ``scale``."""
        f = figures(scale, candidates)
        return np.max(f["square"], axis=0), np.min(f["door"], axis=0)

    def point(f: dict[str, np.ndarray]) -> dict:
        """A speed-search record of ONE candidate's figures: the miss, the worst figures,
        and the same per controller (which of them misses)."""
        per = {}
        for i, c in enumerate(ctrls):
            j, d = float(np.max(f["square"][i])), float(np.min(f["door"][i]))
            per[c] = {"miss": _miss(j, d, c0), "square_worst_m": j, "door_worst_clearance_m": d}
        j, d = float(np.max(f["square"])), float(np.min(f["door"]))
        return {"miss": _miss(j, d, c0), "square_worst_m": j, "door_worst_clearance_m": d,
                "by_controller": per}

    # 2. the gains at the paper's speed share; the whole square and the door decide (found
    # gains that lose the door are not kept). Skipped when the starting gains miss by more
    # than HOPELESS_FACTOR: no gains take that back (measured, slow LUCI chair: 12.2 cm ->
    # 7.4 cm), the speed has to come down
    j_first = float(np.max(first[np.r_[0, order]]))
    if j_first <= HOPELESS_FACTOR * SPEED_TRIGGER_M:
        best, j0, j1 = search(1.0, start)
        whole, doors = decide(1.0, [start, best])
        d_start, d_best = float(np.min(doors[0])), float(np.min(doors[1]))
        keep = bool(j1 < j0 and _objective(whole[1]) < _objective(whole[0])
                    and math.isfinite(j1) and d_best >= min(d_start, DOOR_TARGET_M))
        gains = best if keep else start
        j_whole = float(np.max(whole[1] if keep else whole[0]))
        d_whole = d_best if keep else d_start
        whole_m = {"start": float(_objective(whole[0])),
                   "chosen": float(_objective(whole[1] if keep else whole[0]))}
        door_m = {"start": d_start, "chosen": d_whole}
    else:
        gains, keep, j0 = start, False, math.nan
        j1, j_whole = j0, j_first
        # the door with the starting gains at the paper's share is the heading ladder's
        # first rung there (f = 1), run below: these gains miss the square by more than
        # HOPELESS_FACTOR x the trigger, so the speed has to come down whatever the door
        d_whole, door_m = None, None
        whole_m = {"start": float(_objective(first[np.r_[0, order]])),
                   "chosen": float(_objective(first[np.r_[0, order]]))}
    assert d_whole is not None or _miss(j_whole, None, c0, square_target=SPEED_TRIGGER_M) > 1.0
    scale = 1.0
    speeds: list[dict[str, Any]] = [{"scale": 1.0, "miss": _miss(j_whole, d_whole, c0),
                                     "square_worst_m": j_whole,
                                     "door_worst_clearance_m": d_whole, "gains": "chosen"}]
    objective: dict[str, Any] = {"start": j0 if math.isfinite(j0) else None,
                                 "chosen": (j1 if keep else j0) if math.isfinite(j0) else None}
    heading = 1.0
    if _miss(j_whole, d_whole, c0, square_target=SPEED_TRIGGER_M,
             door_target=DOOR_TRIGGER_M) > 1.0:
        # 3. too fast for the chair's loops: the heading ladder on those gains at every speed
        # measured (the least stiff rung that holds both tasks, else the one that misses
        # least), and the speed lowered until a rung holds. Searched freely at the lower speed
        # the gains overfit the objective's plants (measured on the light research chair: ky
        # 12, ktheta 9.1 held the 13 plants of the objective at 0.43 cm but made the network
        # fall back to the PID on 15 of 264 family plants); the ladder is one direction from
        # gains that hold the faster square, and its least stiff sufficient rung is kept
        ladder = heading_ladder(gains)
        # the rungs and one stiffer, run only as the top rung's margin (never chosen): without
        # it the top rung counts where a stiffer heading loses a chair, and the acceptance's
        # family then does (measured: Quantum 6000 at x0.416 with f 5, 442 cm on one of 264
        # family plants, where f 7.5 loses the nominal chair on the tracker's plants)
        runs_ladder = np.vstack([ladder, ladder[-1] * np.array(
            [1.0, math.sqrt(HEADING_MARGIN), HEADING_MARGIN])])
        first_rung: dict[float, dict] = {}  # the speed -> the f = 1 rung's record there
        ahead: dict[float, dict] = {}  # the speed -> the ladder's figures, run ahead of time

        def prefetch(scales: list[float]) -> None:
            """The ladder at those of ``scales`` not run yet, in one batch."""
            todo = [sc for sc in dict.fromkeys(scales) if sc not in ahead]
            if todo:
                ahead.update(zip(todo, figures_at(todo, list(runs_ladder))))

        def at(sc: float) -> dict:
            prefetch([sc])
            f = ahead[sc]
            recs = [point({k: v[:, i] for k, v in f.items()}) for i in range(len(runs_ladder))]
            first_rung[sc] = recs[0]
            # a rung counts only with a margin: the next stiffer rung does not lose a chair
            sound = [recs[i + 1]["square_worst_m"] < FAILED_RUN_M for i in range(len(ladder))]
            recs, margin = recs[:len(ladder)], recs[-1]
            ok = [i for i, r in enumerate(recs) if r["miss"] <= 1.0 and sound[i]]
            i = ok[0] if ok else int(np.argmin([r["miss"] if sound[i] else math.inf
                                                for i, r in enumerate(recs)]))
            return {**recs[i], "heading_factor": HEADING_FACTORS[i],
                    "tracker_gains": [float(x) for x in ladder[i]],
                    "ladder_miss": [float(r["miss"]) for r in recs],
                    "margin_rung_miss": float(margin["miss"])}

        speeds = [{"scale": 1.0, **at(1.0), "gains": "chosen"}]
        if d_whole is None:
            d_whole = float(first_rung[1.0]["door_worst_clearance_m"])
        scale = _speed(at, speeds, "chosen", prefetch)
        pick = [p for p in speeds if "tracker_gains" in p and abs(p["scale"] - scale) < 1e-12]
        if not pick:
            pick = [min((p for p in speeds if "tracker_gains" in p), key=lambda p: p["miss"])]
        gains = np.asarray(pick[0]["tracker_gains"], float)
        heading = float(pick[0]["heading_factor"])
    if door_m is None:  # the starting gains' door, read off the ladder's first rung
        assert d_whole is not None
        door_m = {"start": d_whole, "chosen": d_whole}
    record = {"method": "optimised" if keep else "optimised (the starting gains kept)",
              "why": ("the closed loop on the square over the family: worst max cross-track "
                      f"+ {NOMINAL_SHARE:g} x the nominal chair's, over the nominal chair and "
                      f"the {len(order)} of {len(plants) - 1} family plants where the starting "
                      f"gains do worst, with {' and '.join(ctrls)} (first "
                      f"{100 * SQUARE_PART:g} % of the square); scipy differential evolution "
                      "in log gains, one batch run per generation, at the paper's speed "
                      "share, kept when they beat the starting gains on the whole square "
                      f"without losing the door (clearance >= {100 * DOOR_TARGET_M:g} cm); "
                      f"when the whole square's worst there is above "
                      f"{100 * SPEED_TRIGGER_M:g} cm or the door's clearance below "
                      f"{100 * DOOR_TRIGGER_M:g} cm, the tasks' speed scaled with those "
                      f"gains, their heading stiffened (ktheta x f, ky x sqrt(f), f in "
                      f"{', '.join(f'{x:g}' for x in HEADING_FACTORS)}: the least f that holds), "
                      f"until the square is within {100 * SPEED_TARGET_M:g} cm and the "
                      f"door clears {100 * DOOR_TARGET_M:g} cm"),
              "start": {"kx": start[0], "ky": start[1], "ktheta": start[2]},
              "speed_scale": scale, "speed_search": speeds, "heading_factor": heading,
              "objective_start_m": objective["start"], "objective_m": objective["chosen"],
              "whole_square_m": whole_m, "door_clearance_m": door_m,
              "door": {"clearance_on_reference_m": c0, "target_m": DOOR_TARGET_M,
                       "allowance_m": allowance, "counts": bool(c0 > DOOR_TARGET_M)},
              "evaluations": len(history), "batch_runs": runs,
              "cpu_s": time.process_time() - t0,
              "plants": {"corners": n_corners, "samples": n_samples, "seed": seed,
                         "in_objective": 1 + len(order)}}
    return gains, record
