"""The runtime loop wired to a simulated chair, with metrics: the work behind ``chairpilot
simulate`` and ``chairpilot run --backend sim|physics``.

:func:`simulate_run` runs the loop of :mod:`chairpilot.runtime.loop` over the simulated chair
(:class:`chairpilot.simulation.sim_chair.SimChair`) on a simulated clock (as fast as the machine allows),
or in real time with ``realtime=True``, optionally with injected faults (:mod:`chairpilot.simulation.faults`),
and computes the metrics from the chair's TRUE pose (:func:`chairpilot.runtime.metrics.evaluate`); on
request it streams a CSV log of every signal with the true pose appended (``x_true, y_true,
theta_true, v_true, w_true``), the raw encoder counters as the loop read them (``ticks_left,
ticks_right``) and the true pose once more under the names of a calibration log (``x_gt, y_gt,
theta_gt``): the log is a driving log that ``chairpilot calibrate --logs`` reads as it is
(:data:`SIMULATED_LOG_FIELDS`).

Simulated runs only: a run on a device backend (``chairpilot run --backend
serial|whill|odrive``) is :func:`chairpilot.hw_io.device_run.device_run`. Both are built of
the pieces in :mod:`chairpilot.runtime.runs` (the loop's belief, the loop summary, and
:func:`task_failure`: in one line why a run that ran did not succeed, or None -- the commands
exit 1 with it).

Frames: a run starts the simulated chair, its odometry and the metrics at the path's start
pose, or at ``start`` within the start tolerance of it
(:func:`chairpilot.runtime.trajectory.check_start_pose`).

This module imports the runtime, hw_io and the simulation only -- never the design stage or its
libraries.

Example
-------
>>> run = simulate_run(load_design("build/design.json"), "square")   # doctest: +SKIP
>>> run.metrics["max_cross_track_m"]                                 # doctest: +SKIP
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from chairpilot.runtime.artefact import DriveDesign, load_calibration
from chairpilot.runtime.clock import RealClock, SimClock
from chairpilot.runtime.crosscheck import calibration_for_design, check_plant_for_design
from chairpilot.runtime.errors import AcceptanceWarning, ChairpilotError, ChairpilotWarning
from chairpilot.runtime.log import LogWarning
from chairpilot.runtime.loop import LoopResult, StepRecord, make_loop_config, run_loop
from chairpilot.runtime.mcaplog import open_log
from chairpilot.runtime.metrics import MetricsStream, evaluate, json_safe
from chairpilot.runtime.model import Geometry, load_model, nominal_plant
from chairpilot.runtime.obstacle_metrics import SharedMetricsStream
from chairpilot.runtime.runs import (TICK_FIELDS, Belief, CounterTap, Progress, check_controller,
                                     device_trip_message, disconnect_message, loop_summary,
                                     task_failure, task_warning)
from chairpilot.runtime.shared_control import shared_config
from chairpilot.runtime.trajectory import Trajectory, check_start_pose, load_path
from chairpilot.runtime.userinput import InputSource
from chairpilot.runtime.world import World

from .family import design_family
from .faults import Fault, FaultyBackend, controller_engine, overrun_delay_fn, parse_faults
from .lidar import Lidar, LidarChair
from .sim_chair import SimChair

if TYPE_CHECKING:
    from .physics.chair import PhysicsChair

# check_controller, task_failure, task_warning and the two device messages are the runtime's
# (chairpilot.runtime.runs), named here too: a simulated run's commands use them
__all__ = ["SimulationRun", "TRUTH_FIELDS", "TICK_FIELDS", "GROUND_TRUTH_FIELDS",
           "SIMULATED_LOG_FIELDS", "Progress",
           "check_controller", "calibrated_geometry", "lidar_for", "sim_chair_for", "physics_chair_for",
           "simulate_run", "disconnect_message", "device_trip_message", "task_failure",
           "task_warning", "faults_after_the_end"]

TRUTH_FIELDS = ("x_true", "y_true", "theta_true", "v_true", "w_true")
#: the true pose under the names of a driving log with ground truth (``calibrate --logs``)
GROUND_TRUTH_FIELDS = ("x_gt", "y_gt", "theta_gt")
#: the columns of a simulated run's log (``simulate --log``, ``run --backend sim --log``)
SIMULATED_LOG_FIELDS = StepRecord._fields + TRUTH_FIELDS + TICK_FIELDS + GROUND_TRUTH_FIELDS


@dataclass(frozen=True)
class SimulationRun:
    """One simulated run: the metrics document, the loop result and the true trajectory.

    ``truth`` is (n, 5): x, y, theta [m, m, rad], v [m/s], w [rad/s] of the chair after each
    period; ``t`` and ``ref_time`` (n,) are loop and trajectory times [s].
    """

    metrics: dict
    result: LoopResult
    trajectory: Trajectory
    t: np.ndarray
    ref_time: np.ndarray
    truth: np.ndarray

    def path_jerk(self) -> tuple[float, float]:
        """Comfort while the path is followed: max |d^2 v/dt^2| [m/s^3] and max |d^2 w/dt^2|
        [rad/s^3] of the true speeds, from the start of the reference to its end (the stop
        after the end is left out); NaN for a run without records (``keep_records=False``)
        or shorter than three periods.

        >>> import numpy as np
        >>> t = np.arange(6) * 0.1
        >>> run = SimulationRun({}, None, type("T", (), {"duration": 1.0})(), t, t,
        ...                     np.column_stack([t, 0 * t, 0 * t, t ** 2, 0 * t]))
        >>> [round(j, 6) for j in run.path_jerk()]
        [2.0, 0.0]
        """
        on = (self.ref_time > 0.0) & (self.ref_time < self.trajectory.duration)
        if len(self.t) < 3 or not on[1:-1].any():
            return math.nan, math.nan
        dt = float(np.median(np.diff(self.t)))
        sel = on[1:-1]
        jv = np.diff(self.truth[:, 3], 2)[sel] / dt ** 2
        jw = np.diff(self.truth[:, 4], 2)[sel] / dt ** 2
        return float(np.max(np.abs(jv))), float(np.max(np.abs(jw)))


def sim_chair_for(design: DriveDesign, *, plant_file: str | None = None, seed: int = 0,
                  family=None, **kwargs) -> SimChair:
    """The simulated chair: the design's nominal plant and geometry, or a TRUE model file's.

    The chair is sampled at the design's period; its input range and brake limits come from
    the model file when given (else the design's limits); a model file whose encoder, or
    whose ``[sampling] ts``, differs from the design's is refused
    (:func:`chairpilot.runtime.crosscheck.check_plant_for_design`). ``family`` (without ``plant_file``)
    picks a member of the design's uncertainty family: parameters in [-1, 1]^n (see
    :class:`chairpilot.simulation.family.PlantFamily`) or ``"sample"`` (uniform, drawn with ``seed``).
    """
    if plant_file is None:
        plant = design.plant
        if family is not None:
            fam = design_family(design)
            x = (fam.sample_parameters(1, seed=seed)[0] if isinstance(family, str)
                 and family == "sample" else np.asarray(family, dtype=float))
            plant = fam.plant_at(x)
        return SimChair(plant=plant, geometry=design.geometry, ts=design.ts,
                        limits=design.limits, seed=seed, **kwargs)
    model = load_model(plant_file)
    check_plant_for_design(model, design)
    return SimChair(plant=nominal_plant(model), geometry=model.geometry, ts=design.ts,
                    limits=model.limits, seed=seed, **kwargs)


def physics_chair_for(design: DriveDesign, *, plant_file: str | None = None,
                      world_file: str | None = None, seed: int = 0, world=None, **kwargs):
    """The physics chair (:class:`chairpilot.simulation.physics.chair.PhysicsChair`, the ``physics``
    extra): a TRUE model file's plant (DC gain), physical sections and encoder, or the
    design's plant and geometry with the default physical sections; in the world of
    ``world_file`` or ``world`` (a :class:`chairpilot.runtime.world.World`; default: a flat floor).
    ``kwargs`` go to the chair (``pose``, ...)."""
    from chairpilot.runtime.physical import default_physical
    from chairpilot.runtime.world import load_world

    from .physics.chair import PhysicsChair

    if world_file is not None:
        world = load_world(world_file)
    if plant_file is None:
        return PhysicsChair(physical=default_physical(design.geometry), plant=design.plant,
                            geometry=design.geometry, ts=design.ts, limits=design.limits,
                            world=world, seed=seed, **kwargs)
    model = load_model(plant_file)
    check_plant_for_design(model, design)
    return PhysicsChair(physical=model.physical or default_physical(model.geometry),
                        plant=nominal_plant(model), geometry=model.geometry, ts=design.ts,
                        limits=model.limits, world=world, seed=seed, **kwargs)


def lidar_for(chair, world, **kwargs):
    """The chair's simulated 2D lidar: the physics chair's own (its ``rangefinder``:
    MuJoCo's ray casting, :class:`chairpilot.simulation.physics.rangefinder.Rangefinder`), else
    a ray cast over ``world``'s obstacle map (:class:`chairpilot.simulation.lidar.Lidar`);
    ``kwargs``: beams, range_max, rate_hz, noise_m, seed."""
    own = getattr(chair, "rangefinder", None)
    return own(**kwargs) if callable(own) else Lidar(world, **kwargs)


def calibrated_geometry(design: DriveDesign, calibration: str | None) -> Geometry:
    """The odometry geometry: the design's, or a calibration artefact's (``--calibration``),
    refused when the calibration was fitted for another chair
    (:func:`chairpilot.runtime.crosscheck.calibration_for_design`)."""
    if calibration is None:
        return design.geometry
    return calibration_for_design(load_calibration(calibration), design)


def simulate_run(design: DriveDesign, path: str | Trajectory, *, controller: str = "nn",
                 chair: SimChair | PhysicsChair | None = None, faults: tuple[Fault, ...] | list = (),
                 odometry_geometry: Geometry | None = None, log: str | None = None,
                 realtime: bool = False, keep_records: bool = True,
                 start: Sequence[float] | None = None, progress: Progress | None = None,
                 world: World | None = None, mode: str = "auto",
                 user_input: InputSource | None = None, lidar: dict | None = None,
                 **loop_kwargs) -> SimulationRun:
    """Run the loop over the simulated chair and evaluate the run on its true pose.

    Parameters
    ----------
    design : DriveDesign
        a loaded design with the controller's section.
    path : "square", "door", a waypoint CSV, or a Trajectory.
    controller : "nn" or "pid"
    chair : SimChair, optional
        the simulated chair (default: the design's nominal chair, seed 0, standing at the start
        pose); a given chair must stand at the start pose (``SimChair(pose=...)``).
    faults : Fault objects or NAME@SECONDS strings.
    odometry_geometry : Geometry, optional
        the geometry the odometry uses (default: the design's).
    log : str, optional
        CSV log path (:data:`SIMULATED_LOG_FIELDS`: the loop's StepRecord columns, the true
        pose and speeds, the raw encoder counters read, the true pose as x_gt, y_gt,
        theta_gt); written atomically; a run ended by a signal or an exception keeps the rows
        written so far (S11).
    realtime : bool
        pace with the wall clock instead of the simulated clock.
    keep_records : bool
        keep every period (the loop's records, ``SimulationRun.t``, ``ref_time`` and
        ``truth``); False for long runs (D3): the metrics are then streamed
        (:class:`chairpilot.runtime.metrics.MetricsStream`, equal up to rounding) and those arrays are
        empty, so memory does not grow with the run's length.
    start : (x, y, theta), optional
        where the chair starts [m, m, rad] in the path's world frame (default: the path's start
        pose); the chair, its odometry and the metrics start there. Refused
        (:class:`chairpilot.runtime.trajectory.PathError`) beyond the start tolerance of the path.
    progress : callable, optional
        ``progress(fraction, ref_time_s, duration_s)``, about once per simulated second.
    world : World, optional
        obstacles around the chair (:mod:`chairpilot.runtime.world`): a simulated lidar
        (:func:`lidar_for`: MuJoCo's rays on the physics chair, a ray cast over the world's
        map otherwise; keyword arguments ``lidar``; seeded with the chair's seed) feeds the
        collision monitor, and the metrics count collisions on the true pose.
    mode : "auto", "manual" or "assist" (:mod:`chairpilot.runtime.shared_control`)
    user_input : the user's input (:mod:`chairpilot.runtime.userinput`), polled once per period
    **loop_kwargs
        passed to :func:`chairpilot.runtime.loop.make_loop_config` (e.g. ``odometry_method``,
        ``supervisor``, ``settle_s``).

    The metrics are those of :func:`chairpilot.runtime.metrics.evaluate` on the chair's TRUE pose
    (``metrics_source: "ground_truth"``), the same of the odometry's belief
    (:func:`chairpilot.runtime.metrics.odometry_metrics`, keys ``odometry_*``) and the loop's summary;
    never a non-finite number (:func:`chairpilot.runtime.metrics.json_safe`).
    """
    check_controller(design, controller)
    refused = design.acceptance_failure()
    if refused is not None:  # simulation is allowed, with a warning (S16)
        warnings.warn(f"{refused}; simulated only: it is refused on a real chair",
                      AcceptanceWarning, stacklevel=2)
    traj = path if isinstance(path, Trajectory) else load_path(
        path, limits=design.limits, wheelbase=design.geometry.wheelbase,
        footprint=design.footprint)
    pose = check_start_pose(traj, start)
    chair = chair if chair is not None else sim_chair_for(design, pose=pose)
    _check_chair_pose(chair, pose)
    faults = tuple(sorted(parse_faults(f for f in faults if isinstance(f, str)) + tuple(
        f for f in faults if isinstance(f, Fault)), key=lambda f: f.t))
    faulty = FaultyBackend(chair, faults, ts=design.ts) if faults else None
    tap = CounterTap(faulty if faulty is not None else chair)
    if faulty is not None:  # the control faults act in the loop's step (S17)
        loop_kwargs["engine"] = controller_engine(faults, faulty, design.limits,
                                                  loop_kwargs.get("engine"))
    backend = tap if world is None else LidarChair(tap, lidar_for(chair, world, **{
        "seed": int(getattr(chair, "seed", 0)), **(lidar or {})}))
    if world is not None or mode != "auto" or user_input is not None:
        loop_kwargs.setdefault("shared", shared_config(design.limits, mode=mode,
                                                       monitor=world is not None))
    cfg = make_loop_config(design, traj, controller=controller, geometry=odometry_geometry,
                           start_pose=pose, **loop_kwargs)
    clock: RealClock | SimClock
    if realtime:
        clock = RealClock(cfg.ts)
    else:
        clock = SimClock(cfg.ts, delay_fn=overrun_delay_fn(faults, cfg.ts))
    truth: list[tuple[float, float, float, float, float]] = []
    belief = Belief(traj, progress, keep=keep_records)
    fault_t = faults[0].t if faults else None
    stream = None if keep_records else MetricsStream(traj, fault_time_s=fault_t)
    shared_stream = (SharedMetricsStream(world, mode=mode) if cfg.shared is not None else None)
    sink = open_log(log, SIMULATED_LOG_FIELDS, scene=traj, live=True,
                    when_full="drop" if realtime else "wait") if log else None
    log_failure: list[str] = []  # S18: a log that raised (a CSV log keeps its own error)

    def on_record(rec: StepRecord) -> None:
        q = chair.true_pose
        vel = chair.true_velocity
        row = (q[0], q[1], q[2], vel[0], vel[1])
        if stream is None:
            truth.append(row)
        else:
            stream.add(rec.t, rec.ref_time, q[0], q[1], q[2], vel[0])
        belief.add(rec)
        if shared_stream is not None:
            shared_stream.add(rec, q)
        if sink is not None and not log_failure:
            try:
                sink.write(tuple(rec) + row + tap.counters + (q[0], q[1], q[2]))
            except OSError as exc:  # logging never stops the chair (S18)
                reason = getattr(exc, "reason", None) or exc.strerror or type(exc).__name__
                log_failure.append(f"{log}: the log could not be written at t = {rec.t:.2f} s "
                                   f"({reason}); the run goes on without it")
                warnings.warn(log_failure[0], LogWarning, stacklevel=2)

    try:
        res = run_loop(backend, cfg, clock=clock, on_record=on_record,
                       keep_records=keep_records, user_input=user_input)
    except BaseException:
        if sink is not None:
            sink.finish()  # S11: the rows written so far are kept (none: nothing is left)
        raise
    belief.finish()
    q = np.array(truth, dtype=float).reshape(-1, 5)
    detected = res.events.fault_detected_s if faults else None
    if stream is None:
        tt = belief.times()
        metrics = evaluate(traj, t=tt[:, 0], ref_time=tt[:, 1], x=q[:, 0], y=q[:, 1],
                           theta=q[:, 2], v=q[:, 3], fault_time_s=fault_t,
                           fault_detected_t=detected, aborted=not res.events.completed)
    else:  # D3: streamed, in memory independent of the run's length
        tt = np.zeros((0, 2))
        metrics = stream.result(fault_detected_t=detected, aborted=not res.events.completed)
    metrics.update(ground_truth=True, metrics_source="ground_truth",
                   start_pose=list(pose), **belief.metrics())
    end = chair.true_pose  # where the chair stopped (a streamed run keeps no trajectory)
    metrics["overshoot_m"] = _overshoot(traj, end[0], end[1])
    metrics.update(loop_summary(res, controller, design, chair))
    metrics.update(belief.tracker(cfg))
    metrics["feedforward"] = bool(cfg.coeffs.feedforward.any())
    if shared_stream is not None:
        metrics.update(shared_stream.result())
    physics = getattr(chair, "run_metrics", None)
    if physics is not None:  # the physics chair: slip, pitch, wheel load, its device fault
        metrics.update(physics())
    if faults:
        metrics["faults"] = [f"{f.name}@{f.t:g}" for f in faults]
        # (the loop time of the last period: the belief keeps at least its tail, D3)
        late = faults_after_the_end(faults, float(belief.rows[-1][0]) if belief.rows else 0.0)
        if late:
            metrics["faults_never_injected"] = late
    if sink is not None:
        if log_failure:
            sink.finish()  # keeps what it holds, never raises
        else:
            sink.close()
        error = getattr(sink, "error", None) or (log_failure[0] if log_failure else None)
        if error:  # S18: the run went on; the metrics say what the log lacks
            metrics["log_error"] = error
        if getattr(sink, "dropped", 0):  # the MCAP logger fell behind
            metrics["log_dropped_rows"] = int(getattr(sink, "dropped"))
    return SimulationRun(json_safe(metrics), res, traj, tt[:, 0], tt[:, 1], q)


def faults_after_the_end(faults: Sequence[Fault], end_s: float) -> list[str]:
    """The faults (``NAME@SECONDS``) scheduled after a run that ended at loop time ``end_s``
    [s]: they were never injected, so the run tested nothing of them; each is also issued as
    a :class:`chairpilot.runtime.errors.ChairpilotWarning` (the commands print it and exit 1)."""
    late = [f"{f.name}@{f.t:g}" for f in faults if f.t > end_s]
    for spec in late:
        warnings.warn(f"fault {spec} is scheduled after the run ended (t = {end_s:.2f} s): it "
                      "was never injected", ChairpilotWarning, stacklevel=2)
    return late


def _check_chair_pose(chair, pose: tuple[float, float, float]) -> None:
    """A run starts where the chair stands: a given chair elsewhere is refused."""
    here = getattr(chair, "initial_pose", None)
    if here is None:
        return
    dth = math.remainder(here[2] - pose[2], 2.0 * math.pi)
    if math.hypot(here[0] - pose[0], here[1] - pose[1]) > 1e-9 or abs(dth) > 1e-9:
        raise ChairpilotError(f"the simulated chair stands at ({here[0]:g}, {here[1]:g}, "
                              f"{here[2]:.4g} rad), but the run starts at ({pose[0]:g}, "
                              f"{pose[1]:g}, {pose[2]:.4g} rad); place the chair at the start "
                              "pose (SimChair(pose=...)) or pass start=")


def _overshoot(traj: Trajectory, x: float, y: float) -> float:
    """How far (x, y) lies past the end of the path, along its final heading [m]."""
    xe, ye, the = traj.end_pose
    return (x - xe) * math.cos(the) + (y - ye) * math.sin(the)


