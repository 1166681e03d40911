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
3. the final motion limits (speed, wheel rim speed with the curvature kept, acceleration,
   jerk): :func:`chairpilot.runtime.limits.limit_velocity`;
4. the drive loops, the compensator K and the exact ZOH step of every plant, measured as the
   mean over the period (what encoder odometry measures): :func:`chairpilot.simulation.drive_loop.
   drive_loop_step` (:func:`chairpilot.runtime.drive.drive_step` on :func:`chairpilot.simulation.plant.plant_step`);
5. the pose advances along the exact constant-curvature arc of the measured motion:
   :func:`chairpilot.runtime.odometry.pose_update`.

A chair alone and the same chair inside a batch get the same bits (tested against a loop of
the float kernels).

Simplifications against the full loop of ``chairpilot simulate`` (stated in the report): the
batched chairs have exact odometry (true geometry = nominal geometry, no encoder quantisation)
and no supervisor state machine (they are ACTIVE from the first period; nothing faults).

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
from typing import NamedTuple

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.drive import drive_coeffs
from chairpilot.runtime.drive_lag import drive_lag, lead_reference
from chairpilot.runtime.limits import LimiterState, MotionLimits, limit_velocity, limiter_init, motion_limits
from chairpilot.runtime.metrics import path_metrics
from chairpilot.runtime.model import Plant, TrackerGains
from chairpilot.runtime.numerics import BATCH
from chairpilot.runtime.odometry import pose_update
from chairpilot.runtime.tracker import tracker_step
from chairpilot.runtime.trajectory import Reference, Trajectory, reference_at

from .drive_loop import DriveLoop, DriveLoopState, drive_loop_init, drive_loop_step
from .plant import SampledPlant

__all__ = ["BatchLoop", "BatchState", "BatchStep", "BatchResult", "batch_loop", "batch_init",
           "batch_reference", "batch_step", "simulate_batch"]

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
    """

    tracker: TrackerGains
    limits: MotionLimits
    drive: DriveLoop
    ts: float
    lead_s: float = 0.0

    @property
    def n_plants(self) -> int:
        n = self.drive.plant.n_plants
        if n is None:
            raise ValueError("a batch loop runs a stack of plants (SampledPlant.stack)")
        return int(n)


class BatchStep(NamedTuple):
    """What the N chairs did in one period: the tracker's targets (v_t, w_t), the limited
    targets (v, w) the drive loops followed and the chair inputs u, each (N, 2)."""

    target: np.ndarray
    limited: np.ndarray
    u_chair: np.ndarray


class BatchState(NamedTuple):
    """The N chairs at sample k: true pose (three (N,) arrays x [m], y [m], theta [rad]), the
    limiter and the drive loops (with the plants)."""

    pose: tuple[np.ndarray, np.ndarray, np.ndarray]
    limiter: LimiterState
    drive: DriveLoopState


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
                     DriveLoop(coeffs, sp, period_mean=True), float(design.ts), lead_s)


def batch_reference(loop: BatchLoop, traj: Trajectory, t: float) -> Reference:
    """The reference the N chairs' tracker follows at time ``t`` [s] of ``traj``: r(t) with
    its speed read ``loop.lead_s`` ahead (:func:`chairpilot.runtime.drive_lag.lead_reference`,
    the chair loop's own)."""
    return lead_reference(traj, loop.lead_s, reference_at(traj, t), t)


def batch_init(loop: BatchLoop, start_pose: Sequence[float]) -> BatchState:
    """Every chair at rest at ``start_pose`` (x [m], y [m], theta [rad])."""
    n = (loop.n_plants,)
    x, y, theta = (np.full(n, float(c)) for c in start_pose)
    return BatchState((x, y, theta), limiter_init(batch_shape=n), drive_loop_init(loop.drive))


def batch_step(loop: BatchLoop, state: BatchState, ref: Reference
               ) -> tuple[BatchStep, BatchState]:
    """One period of the N chairs (module docstring): tracker, limits, drive loops and plants,
    pose update. Returns what they did and the new state; ``state`` is not modified."""
    v_t, w_t = tracker_step(loop.tracker, state.pose, ref, ops=BATCH)
    v_l, w_l, limiter = limit_velocity(loop.limits, state.limiter, v_t, w_t, loop.ts, ops=BATCH)
    limited = np.stack((v_l, w_l), axis=-1)
    u, drive = drive_loop_step(loop.drive, state.drive, limited)
    ts, measured = loop.ts, drive.measured
    pose = pose_update(state.pose, ts * measured[:, 0], ts * measured[:, 1], ops=BATCH)
    return (BatchStep(np.stack((v_t, w_t), axis=-1), limited, u),
            BatchState(pose, limiter, drive))


@dataclass(frozen=True)
class BatchResult:
    """Result of :func:`simulate_batch` for N chairs.

    ``t`` (K,) are the recorded times [s], ``pose`` (N, K, 3) the true poses there (every
    ``record_every`` periods), ``metrics`` a dict of (N,) arrays: ``rms_cross_track_m``,
    ``max_cross_track_m``, ``end_overshoot_m``, ``final_position_error_m``,
    ``final_speed_mps`` (:func:`chairpilot.runtime.metrics.path_metrics`, the metrics of ``chairpilot
    simulate``), ``completed`` (bool), ``fallback`` (bool, the neural controller switched to
    PID), and for the door task ``min_door_clearance_m``. ``steps`` is the number of simulated
    periods per chair.
    """

    t: np.ndarray
    pose: np.ndarray
    metrics: dict
    steps: int
    n_plants: int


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
        _, state = batch_step(loop, state, batch_reference(loop, traj, k * ts))
    _record(rec[r], state)
    rec_t[r] = steps * ts
    rec = rec[:r + 1].transpose(2, 0, 1)  # (N, K, 4)
    pose, speed = np.ascontiguousarray(rec[..., :3]), rec[..., 3]
    fallback = np.asarray(state.drive.drive.fallback, bool).copy()
    m = _batch_metrics(traj, pose, speed, fallback) if metrics else {"fallback": fallback}
    return BatchResult(rec_t[:r + 1], pose, m, steps, n)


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
