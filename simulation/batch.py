"""Batched closed-loop path following over many plants at once (the Monte Carlo engine).

One call simulates N chairs -- N plants of the uncertainty family, stacked by
:meth:`chairpilot.simulation.plant.SampledPlant.stack` -- following the same reference trajectory with the
SAME step code as the chair. Every runtime kernel is the chair's own function, run on a leading
batch axis (``ops=BATCH``, see :mod:`chairpilot.runtime.numerics`); nothing is transcribed. Per period k
(:func:`batch_reference`, :func:`batch_step`):

1. the reference r(t_k) (:func:`chairpilot.runtime.trajectory.reference_at`, one for all chairs),
   its speed read the drive loops' lag ahead as the chair's loop reads it
   (:func:`chairpilot.runtime.drive_lag.lead_reference` with the lag
   :func:`chairpilot.runtime.drive_lag.drive_lag` of the design and controller): the chairs come
   to rest at the end of the path as the chair does, not past it;
2. the tracking law (3.4)-(3.5) on the true pose: :func:`chairpilot.runtime.tracker.tracker_step`;
   a speed target against the path's direction of travel (the sign of the last reference
   speed beyond 1 mm/s) is held at zero, as the chair's supervisor holds it (S13: past the
   end of a path it overshot the chair stops, it does not back up);
3. the final motion limits (speed, wheel rim speed with the curvature kept, acceleration,
   jerk): :func:`chairpilot.runtime.limits.limit_velocity`;
4. the drive loops, the compensator K and the exact ZOH step of every plant, measured as the
   mean over the period (what encoder odometry measures): :func:`chairpilot.simulation.drive_loop.
   drive_loop_step` (:func:`chairpilot.runtime.drive.drive_step` on :func:`chairpilot.simulation.plant.plant_step`);
5. the pose advances along the exact constant-curvature arc of the measured motion:
   :func:`chairpilot.runtime.odometry.pose_update`;
6. the end of the path as the chair's loop ends it (``ended``: the reference is at its end): a
   chair measured below the supervisor's ``neutral_v`` with its limited speed target below it
   too is held from the next period on -- zero command, brakes on (the chair stands: its plant
   state at rest, measured zero, its pose kept) -- as the loop's stop and hold at the end of
   the path do (:data:`REST_V`).

A chair alone and the same chair inside a batch get the same bits (tested against a loop of
the float kernels).

Simplifications against the full loop of ``chairpilot simulate`` (stated in the report): the
batched chairs have exact odometry (true geometry = nominal geometry, no encoder quantisation)
and no supervisor state machine (they are ACTIVE from the first period; nothing faults); of
the supervisor they have the path-direction rule and the end of path's hold (steps 2 and 6),
not the governor's bounds on the chair inputs nor the settle timeout (a chair still moving
``settle_s`` after the end is not stopped: the batch runs ``tail_s`` past the end and ends).

Example
-------
>>> from chairpilot.runtime.artefact import load_design                        # doctest: +SKIP
>>> res = simulate_batch(design, plants, traj, controller="nn")      # doctest: +SKIP
>>> res.metrics["max_cross_track_m"].shape                           # doctest: +SKIP
(1000,)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.drive import drive_coeffs
from chairpilot.runtime.drive_lag import drive_lag, lead_reference
from chairpilot.runtime.limits import LimiterState, MotionLimits, limit_velocity, limiter_init, motion_limits
from chairpilot.runtime.metrics import extended_path, path_metrics, point_to_polyline
from chairpilot.runtime.model import Plant, TrackerGains
from chairpilot.runtime.numerics import BATCH
from chairpilot.runtime.odometry import pose_update
from chairpilot.runtime.drive import drive_step
from chairpilot.runtime.supervisor import SupervisorConfig, drive_model_of
from chairpilot.runtime.tracker import tracker_step
from chairpilot.runtime.trajectory import Reference, Trajectory, reference_at

from .drive_loop import DriveLoop, DriveLoopState, drive_loop_init
from .plant import SampledPlant, plant_next, plant_output

__all__ = ["BatchLoop", "BatchState", "BatchStep", "BatchResult", "batch_loop", "batch_init",
           "batch_reference", "batch_step", "path_direction", "path_target", "Governor",
           "governor_of", "govern_inputs", "simulate_batch", "REST_V", "BatchGains", "BatchGroup",
           "simulate_groups", "repeat_stack"]

#: [m/s] the end of the path's "at rest": the supervisor's ``neutral_v`` (the loop's stop at
#: the end of the path begins once the measured speed and the limited target are below it)
REST_V = float(SupervisorConfig.neutral_v)

#: [m/s] a reference speed beyond this sets the path's direction of travel (the supervisor's)
_PATH_MOVES = 1e-3

#: the metrics that are NaN for a chair whose simulation diverged
_DIVERGED_NAN = ("rms_cross_track_m", "max_cross_track_m", "end_overshoot_m",
                 "final_position_error_m")


@dataclass(frozen=True)
class BatchLoop:
    """The closed path-following loop of N simulated chairs (the constants of a batch).

    Attributes
    ----------
    tracker : TrackerGains
        K_x [1/s], K_y [1/m^2], K_theta [1/m].
    limits : MotionLimits
        the final motion limits (S4).
    drive : DriveLoop
        the drive loops on the stacked plants, measured as the period mean.
    ts : float
        sampling period [s].
    lead_s : float
        the tracker's look-ahead of the reference speed [s] (the chair loop's ``lead_s``:
        :func:`chairpilot.runtime.drive_lag.drive_lag` of the design's drive loops; 0 none).
    governor : Governor or None
        the supervisor's no-reverse bound on the chair inputs when slow (:func:`govern_inputs`);
        None: not applied.
    """

    tracker: TrackerGains
    limits: MotionLimits
    drive: DriveLoop
    ts: float
    lead_s: float = 0.0
    governor: "Governor | None" = None

    @property
    def n_plants(self) -> int:
        n = self.drive.plant.n_plants
        if n is None:
            raise ValueError("a batch loop runs a stack of plants (SampledPlant.stack)")
        return int(n)


class Governor(NamedTuple):
    """The supervisor's S13 bound on the chair inputs (its governor's slow branch): the
    steady-state gain G(0) of the design's drive model (v, w from u1, u2, row-major) and its
    inverse, ``reverse_brake`` and the speed below which it applies [m/s] (the supervisor's
    ``reverse_speed_path``: the bound while RUNNING), the chair inputs' ``u_max``."""

    gain: tuple[float, float, float, float]
    inverse: tuple[float, float, float, float]
    reverse_brake: float
    reverse_speed_slow: float
    u_max: np.ndarray


def governor_of(design: DriveDesign) -> Governor | None:
    """The :class:`Governor` of ``design`` (the supervisor's defaults and drive model), None
    when its G(0) is singular."""
    (g11, g12, g21, g22), _ = drive_model_of(design.plant)
    det = g11 * g22 - g12 * g21
    if not (math.isfinite(det) and abs(det) > 1e-9):
        return None
    return Governor((g11, g12, g21, g22), (g22 / det, -g12 / det, -g21 / det, g11 / det),
                    float(SupervisorConfig.reverse_brake),
                    float(SupervisorConfig.reverse_speed_path),
                    np.asarray(design.limits.u_max, dtype=float))


def govern_inputs(gov: Governor, u: np.ndarray, v: np.ndarray, path_dir: float) -> np.ndarray:
    """The chair inputs ``u`` (..., 2) bounded as the supervisor's governor bounds them when
    slow: a chair slower than ``reverse_speed_slow`` (the supervisor's ``reverse_speed_path``)
    in the path's direction (measured speed
    ``v`` (...,) [m/s]) is braked no harder than ``reverse_brake`` times its speed -- the
    steady-state speed G(0) u of the inputs is kept at or above that floor, the turn's kept --
    so it comes to rest without reversing (S13). (The supervisor's allowance for a slope that
    keeps a chair rolling faster than its model predicts, in a stop and in a turn on the spot,
    is left out: the batch has no drive-model prediction; its runs are followed paths.)
    Element-wise: a batch gives each chair the numbers of its single run."""
    d = path_dir
    if not d:
        return u
    g, inv = gov.gain, gov.inverse
    dv = d * v
    slow = dv < gov.reverse_speed_slow
    if not np.count_nonzero(slow):  # (every chair faster: nothing is bounded)
        return u
    u1, u2 = u[..., 0], u[..., 1]
    zv = g[0] * u1 + g[1] * u2
    floor = -gov.reverse_brake * np.maximum(dv, 0.0)
    cut = slow & (d * zv < floor)
    if not np.count_nonzero(cut):
        return u
    zw = g[2] * u1 + g[3] * u2
    zv = d * floor
    out = np.stack((inv[0] * zv + inv[1] * zw, inv[2] * zv + inv[3] * zw), axis=-1)
    out = np.minimum(np.maximum(out, -gov.u_max), gov.u_max)
    return np.where(cut[..., None], out, u)


class BatchStep(NamedTuple):
    """What the N chairs did in one period: the tracker's targets (v_t, w_t), the limited
    targets (v, w) the drive loops followed and the chair inputs u, each (N, 2)."""

    target: np.ndarray
    limited: np.ndarray
    u_chair: np.ndarray


class BatchState(NamedTuple):
    """The N chairs at sample k: true pose (three (N,) arrays x [m], y [m], theta [rad]), the
    limiter, the drive loops (with the plants), the path's direction of travel (+1, -1; 0
    before the reference moved) and which chairs are held at the end of the path ((N,) bool:
    zero command, brakes on)."""

    pose: tuple[np.ndarray, np.ndarray, np.ndarray]
    limiter: LimiterState
    drive: DriveLoopState
    path_dir: float = 0.0
    held: np.ndarray | None = None


def batch_loop(design: DriveDesign, plants: Sequence[Plant] | SampledPlant, *,
               controller: str = "nn", adapt: bool = True, lead: float | None = None
               ) -> BatchLoop:
    """The batch loop of ``design`` around ``plants`` (a list, or a stack already sampled).

    ``lead`` [s]: the tracker's look-ahead of the reference speed; None (default) the drive
    loops' lag measured on the design's nominal plant, as the chair's loop takes it
    (:func:`chairpilot.runtime.drive_lag.drive_lag` of these drive coefficients), 0 none.

    Raises
    ------
    ValueError
        if ``plants`` is a single sampled plant rather than a stack, or ``lead`` is not a
        non-negative number of seconds.
    """
    if isinstance(plants, SampledPlant):
        sp = plants
    else:
        sp = SampledPlant.stack(list(plants), design.ts, u_max=design.limits.u_max)
    if sp.n_plants is None:
        raise ValueError("simulate_batch needs a stack of plants (SampledPlant.stack)")
    coeffs = drive_coeffs(design, controller, adapt=adapt)
    lead_s = drive_lag(design, coeffs) if lead is None else float(lead)
    if not (math.isfinite(lead_s) and lead_s >= 0.0):
        raise ValueError(f"lead {lead!r} must be a non-negative number of seconds")
    return BatchLoop(design.tracker, motion_limits(design.limits, design.geometry),
                     DriveLoop(coeffs, sp, period_mean=True), float(design.ts), lead_s,
                     governor_of(design))


def batch_reference(loop: BatchLoop, traj: Trajectory, t: float) -> Reference:
    """The reference the N chairs' tracker follows at time ``t`` [s] of ``traj``: r(t) with
    its speed read ``loop.lead_s`` ahead (:func:`chairpilot.runtime.drive_lag.lead_reference`,
    the chair loop's own)."""
    return lead_reference(traj, loop.lead_s, reference_at(traj, t), t)


def batch_init(loop: BatchLoop, start_pose: Sequence[float]) -> BatchState:
    """Every chair at rest at ``start_pose`` (x [m], y [m], theta [rad])."""
    n = (loop.n_plants,)
    x, y, theta = (np.full(n, float(c)) for c in start_pose)
    return BatchState((x, y, theta), limiter_init(batch_shape=n), drive_loop_init(loop.drive),
                      0.0, np.zeros(n, dtype=bool))


def path_direction(path_dir: float, v_ref: float) -> float:
    """The path's direction of travel after a reference speed ``v_ref`` [m/s]: its sign when
    beyond 1 mm/s, else ``path_dir`` (the supervisor's rule)."""
    if v_ref > _PATH_MOVES or v_ref < -_PATH_MOVES:
        return 1.0 if v_ref > 0.0 else -1.0
    return path_dir


def path_target(v_t, path_dir: float):
    """The tracker's speed target ``v_t`` [m/s] held at zero where it runs against the
    path's direction of travel (the supervisor's rule, S13)."""
    return np.where(v_t * path_dir < 0.0, 0.0, v_t)


def batch_step(loop: BatchLoop, state: BatchState, ref: Reference, *, ended: bool = False
               ) -> tuple[BatchStep, BatchState]:
    """One period of the N chairs (module docstring): tracker, the path-direction rule,
    limits, drive loops and plants, pose update, the end of the path's hold (``ended``: the
    reference is at the end of its path). Returns what they did and the new state; ``state``
    is not modified. ``BatchStep.target`` is the tracker's (before the path-direction rule)."""
    v_t, w_t, limited, u, new = _advance(loop, state, ref, ended)
    return BatchStep(_columns(v_t, w_t), limited, u), new


def _columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) arrays ``a`` and ``b`` as the columns of a new (N, 2) array."""
    out = np.empty(a.shape + (2,))
    out[:, 0] = a
    out[:, 1] = b
    return out


def _advance(loop: BatchLoop, state: BatchState, ref: Reference, ended: bool
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, BatchState]:
    """:func:`batch_step`: the tracker's targets v_t, w_t (N,), the limited targets and the
    chair inputs (N, 2), and the new state."""
    path_dir = path_direction(state.path_dir, float(ref.v))
    v_t, w_t, v_l, w_l, limiter = _targets(loop.tracker, loop.limits, loop.ts, state.pose,
                                           state.limiter, ref, path_dir)
    limited = _columns(v_l, w_l)
    dl = state.drive
    u, dstate = drive_step(loop.drive.coeffs, dl.drive, limited, dl.measured)
    if loop.governor is not None:
        u = govern_inputs(loop.governor, u, dl.measured[:, 0], path_dir)
    u, x, y, measured, held, pose = _move(loop.drive.plant, loop.ts, state.pose, dl,
                                          state.held, u, v_l, ended)
    return v_t, w_t, limited, u, BatchState(pose, limiter, DriveLoopState(dstate, x, y, measured),
                                            path_dir, held)


def _targets(gains, limits: MotionLimits, ts: float, pose, limiter: LimiterState,
             ref: Reference, path_dir) -> tuple:
    """Steps 2-3 of a period: the tracker's targets v_t, w_t on the true pose, the
    path-direction rule (``path_dir`` a float, or one per chair) and the motion limits: (v_t,
    w_t, v_l, w_l, the new limiter state)."""
    v_t, w_t = tracker_step(gains, pose, ref, ops=BATCH)
    v_p = path_target(v_t, path_dir)
    v_l, w_l, limiter = limit_velocity(limits, limiter, v_p, w_t, ts, ops=BATCH)
    return v_t, w_t, v_l, w_l, limiter


def _move(plant: SampledPlant, ts: float, pose, dl, held: np.ndarray | None, u: np.ndarray,
          v_l: np.ndarray, ended) -> tuple:
    """Steps 4-6 of a period after the drive loops' inputs ``u``: the chairs held at the end
    of the path braked, the plants' step and the period-mean measurement, the end of the
    path's hold (``ended`` a bool, or one per chair) and the pose: (u as applied, x, y,
    measured, held, pose). ``dl`` the drive loops' state (its plant state, output and measurement are read)."""
    braked = held if held is not None and np.count_nonzero(held) else None
    if braked is not None:  # zero command, brakes on: the chair stands
        u = np.where(braked[:, None], 0.0, u)
    x = plant_next(plant, dl.plant, u)  # (its output C x(k) is dl.output)
    if braked is not None:
        x = np.where(braked.reshape(braked.shape + (1,) * (x.ndim - 1)), 0.0, x)
    y = plant_output(plant, x)
    measured = 0.5 * (dl.output + y)
    if ended is True or (ended is not False and np.count_nonzero(ended)):
        # the loop's stop at the end of the path: at rest and targeted to rest
        rest = (np.abs(dl.measured[:, 0]) < REST_V) & (np.abs(v_l) < REST_V)
        if ended is not True:
            rest &= ended
        held = rest if held is None else held | rest
    pose = pose_update(pose, ts * measured[:, 0], ts * measured[:, 1], ops=BATCH)
    return u, x, y, measured, held, pose


@dataclass(frozen=True)
class BatchResult:
    """Result of :func:`simulate_batch` for N chairs.

    ``t`` (K,) are the recorded times [s], ``pose`` (N, K, 3) the true poses there (every
    ``record_every`` periods), ``metrics`` a dict of (N,) arrays: ``rms_cross_track_m``,
    ``max_cross_track_m``, ``end_overshoot_m``, ``final_position_error_m``,
    ``final_speed_mps`` (:func:`chairpilot.runtime.metrics.path_metrics`, the metrics of ``chairpilot
    simulate``), ``completed`` (bool), ``fallback`` (bool, the neural controller switched to
    PID), and for the door task ``min_door_clearance_m``. ``steps`` is the number of simulated
    periods per chair; ``speed`` (N, K) the measured speed [m/s] at the recorded times.
    """

    t: np.ndarray
    pose: np.ndarray
    metrics: dict
    steps: int
    n_plants: int
    speed: np.ndarray | None = None


def simulate_batch(design: DriveDesign, plants: Sequence[Plant] | SampledPlant,
                   traj: Trajectory, *, controller: str = "nn", adapt: bool = True,
                   tail_s: float = 3.0, record_every: int = 1, metrics: bool = True,
                   lead: float | None = None) -> BatchResult:
    """Closed-loop path following of N chairs (one per plant) along ``traj``.

    Parameters
    ----------
    design : DriveDesign
        a trained design (``nn`` and ``pid``); tracker gains, limits and geometry come from it.
    plants : sequence of Plant, or a stacked SampledPlant
        the TRUE drive plants (equal order), e.g. from :func:`chairpilot.simulation.family.family_plants`.
    traj : Trajectory
        the reference (the same for every chair).
    controller : {"nn", "pid"}
    adapt : bool
        online learning of the neural controllers.
    tail_s : float
        simulated time after the end of the reference [s] (to come to rest).
    record_every : int
        record the true pose every this many periods (metrics use every recorded pose).
    metrics : bool
        compute the metrics (False: ``metrics`` holds only ``fallback``; for benchmarks).
    lead : float or None
        the tracker's look-ahead of the reference speed [s] (:func:`batch_loop`); None
        (default) the drive loops' lag, as the chair's loop takes it; 0 none.

    Returns
    -------
    BatchResult
    """
    loop = batch_loop(design, plants, controller=controller, adapt=adapt, lead=lead)
    n, ts = loop.n_plants, loop.ts
    steps = int(math.ceil((traj.duration + tail_s) / ts))
    state = batch_init(loop, traj.start_pose)
    n_rec = (steps - 1) // record_every + 2
    rec = np.empty((n_rec, 4, n))  # per record: x, y, theta, measured v (contiguous rows)
    rec_t = np.empty(n_rec)
    r = 0
    for k in range(steps):
        if k % record_every == 0:
            _record(rec[r], state)
            rec_t[r] = k * ts
            r += 1
        state = _advance(loop, state, batch_reference(loop, traj, k * ts),
                         k * ts >= traj.duration)[-1]
    _record(rec[r], state)
    rec_t[r] = steps * ts
    rec = rec[:r + 1].transpose(2, 0, 1)  # (N, K, 4)
    pose, speed = np.ascontiguousarray(rec[..., :3]), rec[..., 3]
    fallback = np.asarray(state.drive.drive.fallback, bool).copy()
    m = _batch_metrics(traj, pose, speed, fallback) if metrics else {"fallback": fallback}
    return BatchResult(rec_t[:r + 1], pose, m, steps, n, np.ascontiguousarray(speed))


def _record(row: np.ndarray, state: BatchState) -> None:
    """Write the true pose and the measured speed of every chair into ``row`` (4, N)."""
    row[0], row[1], row[2] = state.pose
    row[3] = state.drive.measured[:, 0]


def _batch_metrics(traj: Trajectory, pose: np.ndarray, speed: np.ndarray,
                   fallback: np.ndarray) -> dict:
    """The metrics of every chair (:func:`chairpilot.runtime.metrics.path_metrics`); a chair whose
    simulation diverged (a NaN or Inf pose) gets NaN and is not completed."""
    finite = np.all(np.isfinite(pose), axis=(1, 2))
    safe = np.where(np.isfinite(pose), pose, 0.0)
    m = path_metrics(traj, safe, speed)
    for k in _DIVERGED_NAN:
        m[k] = np.where(finite, m[k], np.nan)
    m.pop("door_contact", None)
    m["completed"] = finite & m.pop("reached")
    m["fallback"] = fallback
    return m


def repeat_stack(sp: SampledPlant, times: int) -> SampledPlant:
    """The stack ``sp`` of N chairs ``times`` times over: a stack of ``times`` x N (each
    plant sampled once, e.g. for every candidate of a search)."""
    if times == 1:
        return sp
    A, B, C, D = (np.concatenate([getattr(sp, k)] * times) for k in "ABCD")
    for m in (A, B, C, D):
        m.flags.writeable = False
    return SampledPlant(A, B, C, D, sp.ts, sp.u_max)


class BatchGains(NamedTuple):
    """Tracker gains with one value per batched chair ((N,) arrays; what
    :func:`chairpilot.runtime.tracker.tracker_step` reads): candidates side by side."""

    kx: np.ndarray
    ky: np.ndarray
    ktheta: np.ndarray


class BatchGroup(NamedTuple):
    """A group of chairs of :func:`simulate_groups`: their loop (:func:`batch_loop`: the
    controller and its drive lag, the tracker gains -- floats, or one per chair -- and the
    plants) and the reference they follow."""

    loop: BatchLoop
    traj: Trajectory


def simulate_groups(groups: Sequence[BatchGroup], *, tail_s: float = 3.0,
                    metrics: bool = True, hold: bool = True,
                    give_up_m: float | None = None) -> list[BatchResult]:
    """:func:`simulate_batch` of every group (``adapt`` as its loop was built), the groups run
    as ONE batch: per period, the reference and the path's direction of each group, then the
    tracker, the motion limits, the plants and the poses of all chairs at once, and the drive
    loops once per run of consecutive groups on the same drive coefficients (the same
    :class:`~chairpilot.runtime.drive.DriveCoeffs` object). A group leaves the batch after
    its own ``traj.duration + tail_s``, so a short reference costs no periods past its end.
    Every chair gets the bits of its group's own :func:`simulate_batch` run (tested).

    ``hold`` False: no chair is held at the end of its path (the loop's stop left out: every
    chair runs to the end of its group's periods as :func:`batch_step` without ``ended``).
    ``give_up_m`` [m]: a chair found at least this far from its group's path (the metrics'
    cross-track, looked at every :data:`GIVE_UP_EVERY_S`), or with a pose no longer finite,
    leaves the batch there: its max cross-track is then known to be at least that far,
    and its metrics are those of a diverged chair (NaN, not completed; its pose NaN from
    there on).

    Raises
    ------
    ValueError
        if there is no group, or the groups differ in the sampling period, the motion
        limits or the plants' order.
    """
    gs = list(groups)
    if not gs:
        raise ValueError("simulate_groups needs at least one group")
    ts, limits = gs[0].loop.ts, gs[0].loop.limits
    order = {g.loop.drive.plant.n_states for g in gs}
    if any(g.loop.ts != ts or g.loop.limits != limits for g in gs) or len(order) != 1:
        raise ValueError("the groups of one batch share the sampling period, the motion "
                         "limits and the plants' order")
    ends = [int(math.ceil((g.traj.duration + tail_s) / ts)) for g in gs]
    run = _GroupRun(gs)
    # every chair's records (a chair given up: NaN from there on; without give-ups all written)
    fill = np.empty if give_up_m is None else (lambda shape: np.full(shape, np.nan))
    recs = [fill((ends[i] + 1, 4, g.loop.n_plants)) for i, g in enumerate(gs)]
    fallback = [np.zeros(g.loop.n_plants, bool) for g in gs]
    gave_up = [np.zeros(g.loop.n_plants, bool) for g in gs]
    pdirs = [0.0] * len(gs)
    paths = [extended_path(g.traj.path_xy) for g in gs] if give_up_m is not None else []
    every = max(1, int(round(GIVE_UP_EVERY_S / ts)))
    epoch = _Epoch(run, 0, max(ends))
    refs: list[Reference] = []  # the running groups' references of the last period
    for k in range(max(ends) + 1):
        epoch.record(k, run)
        done = [i for i in run.alive if ends[i] == k]
        lost = (run.lost(paths, give_up_m, [(r.x, r.y) for r in refs])
                if give_up_m is not None and k % every == 0 and k else {})
        if done or lost:
            for i in run.alive:
                chairs = run.members[i] if i in done else lost.get(i)
                if chairs is not None and len(chairs):
                    fallback[i][chairs] = run.fallback(i, chairs)
                    gave_up[i][chairs] = i not in done
            epoch.close(k, recs)
            run.drop(done, lost)
            if not run.alive:
                break
            epoch = _Epoch(run, k + 1, max(ends[i] for i in run.alive))
        t = k * ts
        refs = [batch_reference(gs[i].loop, gs[i].traj, t) for i in run.alive]
        for j, i in enumerate(run.alive):
            pdirs[i] = path_direction(pdirs[i], float(refs[j].v))
        ended = [hold and t >= gs[i].traj.duration for i in run.alive]
        run.advance(refs, [pdirs[i] for i in run.alive], ended)
    out = []
    for i, g in enumerate(gs):
        rec = recs[i].transpose(2, 0, 1)
        pose, speed = np.ascontiguousarray(rec[..., :3]), rec[..., 3]
        m = (_batch_metrics(g.traj, pose, speed, fallback[i]) if metrics
             else {"fallback": fallback[i]})
        if metrics and "min_door_clearance_m" in m:  # (none for a chair given up)
            m["min_door_clearance_m"] = np.where(gave_up[i], np.nan, m["min_door_clearance_m"])
        out.append(BatchResult(np.arange(ends[i] + 1) * ts, pose, m, ends[i],
                               g.loop.n_plants, np.ascontiguousarray(speed)))
    return out


#: [s] how often :func:`simulate_groups` looks for chairs to give up (``give_up_m``)
GIVE_UP_EVERY_S = 1.0


class _GroupRun:
    """The chairs of the groups still running in :func:`simulate_groups`: one batch (the
    groups' running chairs side by side, in order; ``members[i]`` group i's, by their index
    in the group) and the drive blocks (runs of consecutive groups on the same coefficients,
    each with its own drive state)."""

    def __init__(self, gs: list[BatchGroup]):
        self.gs = gs
        self.alive = list(range(len(gs)))
        self.members = [np.arange(g.loop.n_plants) for g in gs]
        starts = [batch_init(g.loop, g.traj.start_pose) for g in gs]
        cat = np.concatenate
        self.pose = tuple(cat([s.pose[c] for s in starts]) for c in range(3))
        self.limiter = LimiterState(*(cat([s.limiter[c] for s in starts]) for c in range(4)))
        self.x, self.y, self.measured = (cat([s.drive[c] for s in starts]) for c in (1, 2, 3))
        self.held = cat([s.held for s in starts])
        self.gains = BatchGains(*(cat([np.broadcast_to(np.asarray(getattr(g.loop.tracker, n),
                                                                       float), (len(m),))
                                         for g, m in zip(gs, self.members)])
                                    for n in ("kx", "ky", "ktheta")))
        pl = [g.loop.drive.plant for g in gs]
        self.plant = SampledPlant(cat([p.A for p in pl]), cat([p.B for p in pl]),
                                  cat([p.C for p in pl]), cat([p.D for p in pl]), pl[0].ts,
                                  pl[0].u_max)
        # the drive blocks: [coeffs, groups, drive state]
        self.blocks: list[list] = []
        for i, (g, s) in enumerate(zip(gs, starts)):
            b = self.blocks[-1] if self.blocks else None
            if b is not None and b[0] is g.loop.drive.coeffs:
                b[1].append(i)
                b[2].append(s.drive.drive)
            else:
                self.blocks.append([g.loop.drive.coeffs, [i], [s.drive.drive]])
        for b in self.blocks:
            b[2] = _drive_states(lambda *a: np.concatenate(a), *b[2])

    def size(self, i: int) -> int:
        return len(self.members[i])

    def columns(self, i: int) -> slice:
        """Group ``i``'s running chairs in the batch."""
        j = self.alive.index(i)
        a = sum(self.size(g) for g in self.alive[:j])
        return slice(a, a + self.size(i))

    def fallback(self, i: int, chairs: np.ndarray) -> np.ndarray:
        """The latched fallbacks now of group ``i``'s running ``chairs`` (their indices in
        the group)."""
        for _, groups, dstate in self.blocks:
            if i in groups:
                a = sum(self.size(g) for g in groups[:groups.index(i)])
                fb = np.asarray(dstate.fallback[a:a + self.size(i)], bool)
                return fb[np.searchsorted(self.members[i], chairs)].copy()
        raise ValueError(f"group {i} is not running")

    def lost(self, paths: list[np.ndarray], far: float, near: list) -> dict[int, np.ndarray]:
        """Per running group, its chairs at least ``far`` [m] from its path ``paths[i]`` or
        with a pose no longer finite (their indices in the group; only groups that have
        some). ``near[i]`` a point (x, y) on group i's path: a chair within ``far / 2`` of it
        is nearer than ``far`` to the path (only the others are measured)."""
        out = {}
        for i, (xr, yr) in zip(self.alive, near):
            sl = self.columns(i)
            x, y = self.pose[0][sl], self.pose[1][sl]
            maybe = ~(np.hypot(x - xr, y - yr) < 0.5 * far) | ~np.isfinite(self.pose[2][sl])
            if not np.count_nonzero(maybe):
                continue
            d = point_to_polyline(np.stack([x[maybe], y[maybe]], axis=-1), paths[i])
            bad = ~(d < far) | ~np.isfinite(self.pose[2][sl][maybe])
            if np.count_nonzero(bad):
                out[i] = self.members[i][maybe][bad]
        return out

    def drop(self, done: list[int], lost: dict[int, np.ndarray]) -> None:
        """Take the groups ``done`` and the chairs ``lost`` out of the batch (their arrays
        with them)."""
        keep_parts, block_keep = [], {}
        for i in self.alive:
            cols = self.columns(i)
            if i in done:
                mine = np.zeros(self.size(i), bool)
            else:
                mine = ~np.isin(self.members[i], lost.get(i, ()))
            keep_parts.append(np.arange(cols.start, cols.stop)[mine])
            block_keep[i] = mine
        keep = np.concatenate(keep_parts)
        self.pose = tuple(c[keep] for c in self.pose)
        self.limiter = LimiterState(*(c[keep] for c in self.limiter))
        self.x, self.y, self.measured, self.held = (a[keep] for a in (self.x, self.y,
                                                                      self.measured, self.held))
        self.gains = BatchGains(*(c[keep] for c in self.gains))
        p = self.plant
        self.plant = SampledPlant(p.A[keep], p.B[keep], p.C[keep], p.D[keep], p.ts, p.u_max)
        blocks = []
        for coeffs, groups, dstate in self.blocks:
            mask = np.concatenate([block_keep[i] for i in groups])
            if not np.all(mask):
                dstate = _drive_states(lambda a: a[mask], dstate)
            left = [i for i in groups if np.count_nonzero(block_keep[i])]
            if left:
                blocks.append([coeffs, left, dstate])
        self.blocks = blocks
        for i in self.alive:
            self.members[i] = self.members[i][block_keep[i]]
        self.alive = [i for i in self.alive if len(self.members[i])]

    def advance(self, refs: list[Reference], pdirs: list[float], ended: list[bool]) -> None:
        """One period of every running chair: group j of the running ones follows
        ``refs[j]`` in the path's direction ``pdirs[j]``, ``ended[j]`` its reference is at its
        end (:func:`batch_step`'s period, the same kernels on the whole batch)."""
        ref: Reference | Any
        pdir: float | np.ndarray
        end: bool | np.ndarray
        if len(refs) == 1:
            ref, pdir, end = refs[0], pdirs[0], ended[0]
        else:  # one value per chair
            n = [self.size(i) for i in self.alive]
            ref = Reference(*np.ascontiguousarray(
                np.repeat(np.array(refs, float), n, axis=0).T))
            pdir = np.repeat(np.array(pdirs, float), n)
            end = np.repeat(np.array(ended, bool), n) if any(ended) else False
        v_l, w_l, self.limiter = _targets(self.gains, self.gs[0].loop.limits,
                                          self.gs[0].loop.ts, self.pose, self.limiter, ref,
                                          pdir)[2:]
        limited = _columns(v_l, w_l)
        u = np.empty_like(limited)
        a = 0
        for b in self.blocks:
            coeffs, groups, dstate = b
            m = sum(self.size(i) for i in groups)
            ub, b[2] = drive_step(coeffs, dstate, limited[a:a + m], self.measured[a:a + m])
            v = self.measured[a:a + m, 0]
            govs = {(id(self.gs[i].loop.governor), pdirs[self.alive.index(i)]) for i in groups}
            if len(govs) == 1:  # (element-wise: the block at once, as each group alone)
                gov = self.gs[groups[0]].loop.governor
                if gov is not None:
                    ub = govern_inputs(gov, ub, v, pdirs[self.alive.index(groups[0])])
            else:
                c = 0
                for i in groups:
                    gov, sl = self.gs[i].loop.governor, slice(c, c + self.size(i))
                    if gov is not None:
                        ub[sl] = govern_inputs(gov, ub[sl], v[sl], pdirs[self.alive.index(i)])
                    c += self.size(i)
            u[a:a + m] = ub
            a += m
        dl = DriveLoopState(None, self.x, self.y, self.measured)  # type: ignore[arg-type]
        _, self.x, self.y, self.measured, self.held, self.pose = _move(
            self.plant, self.gs[0].loop.ts, self.pose, dl, self.held, u, v_l, end)


class _Epoch:
    """The records of :func:`simulate_groups` while the same chairs run: from period ``k0``
    to ``k1`` at most, the true pose and the measured speed of every running chair."""

    def __init__(self, run: _GroupRun, k0: int, k1: int):
        self.k0, self.alive = k0, list(run.alive)
        self.cols = [(run.columns(i), run.members[i]) for i in self.alive]
        self.buf = np.empty((k1 - k0 + 1, 4, len(run.held)))

    def record(self, k: int, run: _GroupRun) -> None:
        row = self.buf[k - self.k0]
        row[0], row[1], row[2] = run.pose
        row[3] = run.measured[:, 0]

    def close(self, k: int, recs: list[np.ndarray]) -> None:
        """The rows up to period ``k`` into each group's records ``recs[i]`` (K, 4, n)."""
        rows = self.buf[:k - self.k0 + 1]
        for i, (cols, members) in zip(self.alive, self.cols):
            n = len(members)
            at = slice(members[0], members[0] + n) if n and members[-1] - members[0] == n - 1 \
                else members  # (the usual case, no chair given up: a slice, no gather)
            recs[i][self.k0:k + 1, :, at] = rows[:, :, cols]


def _drive_states(f, *states):
    """A drive state of ``f`` applied to the fields of ``states`` (tuples field by field; the
    packed arrays are rebuilt by the next step)."""
    from chairpilot.runtime.drive import DriveState

    fields = {}
    for name in DriveState._fields:
        if name == "packed":
            continue
        vals = [getattr(s, name) for s in states]
        if isinstance(vals[0], tuple):
            fields[name] = tuple(f(*(v[j] for v in vals)) for j in range(len(vals[0])))
        else:
            fields[name] = f(*vals)
    return DriveState(**fields, packed=None)
