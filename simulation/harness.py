"""The runtime loop wired to a backend, with metrics: the work behind ``chairpilot simulate``
and ``chairpilot run``.

:func:`simulate_run` runs the loop of :mod:`chairpilot.runtime.loop` over the simulated chair
(:class:`chairpilot.simulation.sim_chair.SimChair`) on a simulated clock (as fast as the machine allows),
or in real time with ``realtime=True``, optionally with injected faults (:mod:`chairpilot.simulation.faults`),
and computes the metrics from the chair's TRUE pose (:func:`chairpilot.runtime.metrics.evaluate`); on
request it streams a CSV log of every signal with the true pose appended (``x_true, y_true,
theta_true, v_true, w_true``), the raw encoder counters as the loop read them (``ticks_left,
ticks_right``) and the true pose once more under the names of a calibration log (``x_gt, y_gt,
theta_gt``): the log is a driving log that ``chairpilot calibrate --logs`` reads as it is
(:data:`SIMULATED_LOG_FIELDS`).

:func:`serial_run` runs the same loop in real time over the serial backend
(:class:`chairpilot.hw_io.serial_chair.SerialChair`). There is no ground truth there: the tracking metrics
are the odometry's (``metrics_source: "odometry"``, keys ``odometry_*``), with the loop's
events, timing and link counters (``ground_truth: false``); its log has the loop's columns and
the raw encoder counters (:data:`RUN_LOG_FIELDS`). The serial backend is told the
odometry geometry's encoder (``counter_bits``, ``ticks_per_rev``) and the loop period, so a
device reporting another encoder or streaming slower than T is refused at start-up. When the
device disconnects mid-run (H4) the loop performs its controlled stop (S2) -- which no longer
reaches the device: its own command watchdog brakes the chair -- and the run ends promptly once
the drive is inhibited (``post_fault_s`` = :data:`SERIAL_POST_FAULT_S` instead of the
simulation's 3 s: with the device gone there is nothing left to watch); the metrics say
``completed: false``, ``disconnected: true``, ``stopped_by`` with the fault times.

Frames: a run starts the chair (the simulated one), its odometry and the metrics at the path's
start pose, or at ``start`` within the start tolerance of it
(:func:`chairpilot.runtime.trajectory.check_start_pose`); on a real chair the path is thereby expressed
relative to where the chair stands when it is armed.

:func:`task_failure` says in one line why a run that ran did not succeed (not completed, a
collision with the door frame, a fault scheduled after the run ended, a latched fault, a
disconnect, a device that braked by itself), or None: the commands exit 1 with it.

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
from array import array
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from chairpilot.runtime.artefact import DriveDesign, load_calibration
from chairpilot.runtime.clock import RealClock, SimClock
from chairpilot.runtime.crosscheck import calibration_for_design, check_plant_for_design
from chairpilot.runtime.errors import (AcceptanceWarning, ArtefactError, ChairpilotError,
                             ChairpilotWarning, SafetyError)
from chairpilot.runtime.log import LogWarning
from chairpilot.runtime.mcaplog import open_log
from chairpilot.runtime.loop import LoopResult, StepRecord, make_loop_config, run_loop
from chairpilot.runtime.metrics import (GOAL_TOLERANCE, STOP_SPEED, MetricsStream, evaluate, json_safe,
                             odometry_metrics)
from chairpilot.runtime.nmpc import tracker_metrics
from chairpilot.runtime.model import Geometry, load_model
from chairpilot.runtime.obstacle_metrics import SharedMetricsStream
from chairpilot.runtime.shared_control import shared_config
from chairpilot.runtime.trajectory import Trajectory, check_start_pose, load_path
from chairpilot.runtime.userinput import InputSource
from chairpilot.runtime.world import World

from .family import design_family
from .faults import Fault, FaultyBackend, controller_engine, overrun_delay_fn, parse_faults
from .lidar import Lidar, LidarChair
from .sim_chair import SimChair

__all__ = ["require_accepted", "SimulationRun", "SerialRun", "TRUTH_FIELDS", "TICK_FIELDS", "GROUND_TRUTH_FIELDS",
           "SIMULATED_LOG_FIELDS", "RUN_LOG_FIELDS", "SERIAL_POST_FAULT_S", "Progress",
           "check_controller", "calibrated_geometry", "sim_chair_for", "physics_chair_for",
           "simulate_run", "serial_run",
           "disconnect_message", "device_trip_message", "task_failure", "task_warning",
           "faults_after_the_end"]

#: ``progress(fraction, ref_time_s, duration_s)``: how far along the path a run is, called
#: about once per simulated second (fraction in [0, 1] of the trajectory's duration)
Progress = Callable[[float, float, float], None]
_PROGRESS_EVERY = 50  # periods between progress calls
_TAIL = 1024  # periods a long run keeps of the loop's belief (the last ~20 s)

TRUTH_FIELDS = ("x_true", "y_true", "theta_true", "v_true", "w_true")
#: the raw encoder counters of the period, as the loop read them (they wrap per counter_bits)
TICK_FIELDS = ("ticks_left", "ticks_right")
#: the true pose under the names of a driving log with ground truth (``calibrate --logs``)
GROUND_TRUTH_FIELDS = ("x_gt", "y_gt", "theta_gt")
#: the columns of a simulated run's log (``simulate --log``, ``run --backend sim --log``)
SIMULATED_LOG_FIELDS = StepRecord._fields + TRUTH_FIELDS + TICK_FIELDS + GROUND_TRUTH_FIELDS
#: the columns of a real chair's log (``run --backend serial --log``): no ground truth
RUN_LOG_FIELDS = StepRecord._fields + TICK_FIELDS

#: [s] how long a serial run keeps running (braked) once a stop or fault has settled (FAULT
#: latched or the chair stopped): longer than the device's command watchdog (<= 5 T = 0.1 s,
#: H5), so a log shows the device's own brake; far shorter than the simulation's 3 s
SERIAL_POST_FAULT_S = 0.3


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


def check_controller(design: DriveDesign, controller: str) -> None:
    """Refuse a controller the design has no trained coefficients for (one line)."""
    if controller not in ("nn", "pid"):
        raise ChairpilotError(f"unknown controller {controller!r} (expected nn or pid)")
    if getattr(design, controller) is None:
        raise ArtefactError(f"{design.source}: has no '{controller}' section; run "
                            f"`chairpilot train --design {design.source}` first")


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
    return SimChair(plant=model.plant, geometry=model.geometry, ts=design.ts,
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
                        plant=model.plant, geometry=model.geometry, ts=design.ts,
                        limits=model.limits, world=world, seed=seed, **kwargs)


def calibrated_geometry(design: DriveDesign, calibration: str | None) -> Geometry:
    """The odometry geometry: the design's, or a calibration artefact's (``--calibration``),
    refused when the calibration was fitted for another chair
    (:func:`chairpilot.runtime.crosscheck.calibration_for_design`)."""
    if calibration is None:
        return design.geometry
    return calibration_for_design(load_calibration(calibration), design)


def simulate_run(design: DriveDesign, path: str | Trajectory, *, controller: str = "nn",
                 chair: SimChair | None = None, faults: tuple[Fault, ...] | list = (),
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
        (:class:`chairpilot.simulation.lidar.Lidar`, keyword arguments ``lidar``; seeded with the
        chair's seed) feeds the collision monitor, and the metrics count collisions on the
        true pose.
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
    tap = _CounterTap(faulty if faulty is not None else chair)
    if faulty is not None:  # the control faults act in the loop's step (S17)
        loop_kwargs["engine"] = controller_engine(faults, faulty, design.limits,
                                                  loop_kwargs.get("engine"))
    backend = tap if world is None else LidarChair(tap, Lidar(world, **{
        "seed": int(getattr(chair, "seed", 0)), **(lidar or {})}))
    if world is not None or mode != "auto" or user_input is not None:
        loop_kwargs.setdefault("shared", shared_config(design.limits, mode=mode,
                                                       monitor=world is not None))
    cfg = make_loop_config(design, traj, controller=controller, geometry=odometry_geometry,
                           start_pose=pose, **loop_kwargs)
    if realtime:
        clock = RealClock(cfg.ts)
    else:
        clock = SimClock(cfg.ts, delay_fn=overrun_delay_fn(faults, cfg.ts))
    truth: list[tuple[float, float, float, float, float]] = []
    belief = _Belief(traj, progress, keep=keep_records)
    fault_t = faults[0].t if faults else None
    stream = None if keep_records else MetricsStream(traj, fault_time_s=fault_t)
    shared_stream = (SharedMetricsStream(world, mode=mode) if cfg.shared is not None else None)
    sink = open_log(log, SIMULATED_LOG_FIELDS, scene=traj, live=True) if log else None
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
    metrics.update(_loop_summary(res, controller, design, chair))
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


class _CounterTap:
    """The backend as the loop sees it, remembering the raw counters of the last frame read
    (the log's ``ticks_left, ticks_right``: what the loop measured, faults included -- an
    injected non-finite counter is logged as it came). A read that raises leaves the previous
    counters, as the loop repeats them (H4)."""

    def __init__(self, backend):
        self.backend = backend
        self.counters: tuple = (0, 0)  # (left, right) [counts]

    def configure(self) -> None:
        self.backend.configure()

    def activate(self) -> None:
        self.backend.activate()

    def read(self, t: float, dt: float):
        m = self.backend.read(t, dt)
        self.counters = (m.ticks_left, m.ticks_right)
        return m

    def write(self, t: float, dt: float, command) -> None:
        self.backend.write(t, dt, command)

    def deactivate(self) -> None:
        self.backend.deactivate()

    def __getattr__(self, name: str):  # everything else is the backend's (stats, close, ...)
        return getattr(self.backend, name)


class _TickLog:
    """The serial run's log: each StepRecord with the counters of its frame (:data:`RUN_LOG_FIELDS`),
    a :class:`chairpilot.runtime.log.CsvLog` or :class:`chairpilot.runtime.mcaplog.McapLog` the caller closes (or
    finishes after a failure, S11)."""

    def __init__(self, path: str, tap: _CounterTap, scene: Trajectory | None = None):
        # CSV (live: in place from its first row, S18), or MCAP for .mcap
        self.log = open_log(path, RUN_LOG_FIELDS, scene=scene, live=True)
        self.tap = tap

    def write(self, rec: StepRecord) -> None:
        self.log.write(tuple(rec) + self.tap.counters)


class _Belief:
    """What the loop believed during a run (per period: loop and trajectory times, the odometry
    pose, the measured speed, the enable flag), and the progress calls.

    ``keep=False`` (long runs, D3): the odometry metrics are streamed
    (:class:`chairpilot.runtime.metrics.MetricsStream`) and only the last :data:`_TAIL` periods are kept,
    so memory does not grow with the run's length."""

    def __init__(self, traj: Trajectory, progress: Progress | None, *, keep: bool = True):
        self.traj = traj
        self.progress = progress
        self.keep = keep
        self.periods = 0
        self.rows: list[tuple[float, float, float, float, float, float, bool]] | deque = (
            [] if keep else deque(maxlen=_TAIL))
        self.stream = None if keep else MetricsStream(traj, odometry=True)
        self.solve_ms = array("d")  # the periods that solved (8 bytes each: 4 MB for 3 h, D3)
        self.tracker_fallbacks = 0

    def add(self, rec: StepRecord) -> None:
        self.rows.append((rec.t, rec.ref_time, rec.x, rec.y, rec.theta, rec.v, rec.enable))
        self.periods += 1
        self.last_ref_time = rec.ref_time
        if rec.tracker_solve_ms > 0.0:
            self.solve_ms.append(rec.tracker_solve_ms)
        self.tracker_fallbacks += bool(rec.tracker_fallback)
        if self.stream is not None:
            self.stream.add(rec.t, rec.ref_time, rec.x, rec.y, rec.theta, rec.v)
        if self.progress is not None and self.periods % _PROGRESS_EVERY == 0:
            self._report(rec.ref_time)

    def _report(self, ref_time: float) -> None:
        d = self.traj.duration
        assert self.progress is not None
        self.progress(min(ref_time / d, 1.0) if d > 0 else 1.0, ref_time, d)

    def finish(self) -> None:
        """The last progress call: where the run ended (when not just reported)."""
        if self.progress is not None and self.periods % _PROGRESS_EVERY:
            self._report(self.last_ref_time)

    def array(self) -> np.ndarray:
        """(n, 7): t, ref_time, x, y, theta, v, enable."""
        return np.array(self.rows, dtype=float).reshape(-1, 7)

    def times(self) -> np.ndarray:
        """(n, 2): loop and trajectory times [s]."""
        return self.array()[:, :2]

    def metrics(self) -> dict:
        """The ``odometry_*`` metrics of the run."""
        if self.stream is not None:
            return self.stream.result()
        a = self.array()
        return odometry_metrics(self.traj, t=a[:, 0], ref_time=a[:, 1], x=a[:, 2], y=a[:, 3],
                                theta=a[:, 4], v=a[:, 5])

    def tracker(self, cfg) -> dict:
        """The tracker metrics (:func:`chairpilot.runtime.nmpc.tracker_metrics`)."""
        strategy = cfg.tracker_strategy
        if strategy is None:
            return tracker_metrics("kanayama", self.solve_ms, self.tracker_fallbacks)
        budget = getattr(getattr(strategy, "params", None), "solver", None)
        return tracker_metrics("nmpc", self.solve_ms, self.tracker_fallbacks,
                               budget.budget_ms if budget is not None else None)

    def at_rest_and_braked_before(self, t: float | None) -> bool:
        """The last period before loop time ``t`` [s] wrote brakes on, at rest (odometry)."""
        if t is None:
            return False
        before = [r for r in self.rows if r[0] < t]
        if not before:
            return True  # nothing was ever commanded
        last = before[-1]
        return (not last[6]) and math.isfinite(last[5]) and abs(last[5]) < STOP_SPEED


@dataclass(frozen=True)
class SerialRun:
    """One run over the serial backend: the metrics document (no ground truth), the loop
    result, the trajectory and the (closed) backend, whose ``stats``, ``disconnect_reason``
    and ``disconnect_t`` tell what the link did."""

    metrics: dict
    result: LoopResult
    trajectory: Trajectory
    backend: object


def require_accepted(design: DriveDesign) -> None:
    """Refuse (:class:`chairpilot.runtime.errors.SafetyError`, one line naming the failed task) a design
    whose acceptance on the tasks failed: only an accepted design drives a real chair (S16).
    A design never checked (trained before the acceptance existed) is not refused."""
    refused = design.acceptance_failure()
    if refused is not None:
        raise SafetyError(f"{refused}; it is refused on a real chair (SAFETY S16): improve the "
                          "design, or study it with chairpilot simulate")


def serial_run(design: DriveDesign, path: str | Trajectory, *, port: str,
               controller: str = "nn", odometry_geometry: Geometry | None = None,
               log: str | None = None, clock=None, read_timeout_s: float | None = None,
               baudrate: int | None = None, start: Sequence[float] | None = None,
               progress: Progress | None = None, backend=None,
               user_input: Callable[[object], InputSource] | None = None,
               **loop_kwargs) -> SerialRun:
    """Run the loop over the motor controller on serial ``port`` (the path of ``run --backend
    serial``), or over another device backend given as ``backend`` (WHILL, ODrive: built by
    ``chairpilot.hw_io.backend_sections.open_backend``; ``port`` then names it in the messages).

    Parameters
    ----------
    design : DriveDesign
        a loaded design with the controller's section.
    path : "square", "door", a waypoint CSV, or a Trajectory.
    port : str
        the serial device (or the pty of ``chairpilot emulate``).
    controller : "nn" or "pid"
    odometry_geometry : Geometry, optional
        the odometry's geometry (default: the design's); its ``counter_bits`` and
        ``ticks_per_rev`` must be what the device reports, else start-up is refused.
    log : str, optional
        CSV log (:data:`RUN_LOG_FIELDS`: every StepRecord and the raw encoder counters read;
        written atomically; kept when the device disconnects or a signal ends the run).
    clock : RealClock or SimClock, optional
        default: the wall clock (``RealClock``). A ``SimClock`` with a lock-step device
        (``chairpilot emulate --lockstep``) makes the run deterministic: exactly the call
        sequence of :func:`simulate_run`, through the protocol.
    read_timeout_s : float, optional
        the backend's read time-out [s] (default T/2, at most T).
    baudrate : int, optional
        [bit/s] (default :data:`chairpilot.hw_io.serial_chair.DEFAULT_BAUDRATE`).
    start : (x, y, theta), optional
        where the chair stands when armed, in the path's frame [m, m, rad] (default: the path's
        start pose, i.e. the path is expressed relative to where the chair stands); refused
        beyond the start tolerance of the path.
    progress : callable, optional
        ``progress(fraction, ref_time_s, duration_s)``, about once per second.
    user_input : callable, optional
        ``user_input(backend) -> InputSource``: the user's input device
        (:mod:`chairpilot.runtime.userinput`; the WHILL's own joystick needs the backend)
    **loop_kwargs
        passed to :func:`chairpilot.runtime.loop.make_loop_config` (``shared``: shared control);
        ``post_fault_s`` defaults to
        :data:`SERIAL_POST_FAULT_S`.

    There is no ground truth on a real chair: the tracking metrics are the odometry's
    (``metrics_source: "odometry"``, keys ``odometry_*``; ``collision`` of the door task is the
    odometry's estimate). ``stopped_by`` says who stopped the chair: ``"runtime"`` (its
    controlled stop or the end of the path reached the device), ``"device_watchdog"`` (the
    link was lost while moving: only the device's own command watchdog can brake it, which the
    host cannot confirm, or the device reported its watchdog tripped) or ``"device_fault"``.

    Raises
    ------
    HardwareError
        the port cannot be opened, the device does not answer, its watchdog (H5), encoder or
        frame period (H7) is refused. A disconnect DURING the run does not raise: see
        ``metrics["disconnected"]``.
    """
    from chairpilot.hw_io.serial_chair import DEFAULT_BAUDRATE, SerialChair

    check_controller(design, controller)
    require_accepted(design)
    traj = path if isinstance(path, Trajectory) else load_path(
        path, limits=design.limits, wheelbase=design.geometry.wheelbase,
        footprint=design.footprint)
    pose = check_start_pose(traj, start)
    geo = odometry_geometry if odometry_geometry is not None else design.geometry
    if backend is None:
        backend = SerialChair(port, ts=design.ts, read_timeout_s=read_timeout_s,
                              baudrate=DEFAULT_BAUDRATE if baudrate is None else baudrate,
                              counter_bits=geo.counter_bits, ticks_per_rev=geo.ticks_per_rev)
    loop_kwargs.setdefault("post_fault_s", SERIAL_POST_FAULT_S)
    cfg = make_loop_config(design, traj, controller=controller, geometry=geo, start_pose=pose,
                           **loop_kwargs)
    belief = _Belief(traj, progress, keep=False)  # a real run may last hours (D3)
    tap = _CounterTap(backend)
    sink: _TickLog | None = None
    metrics_log_error = ""
    try:
        sink = _TickLog(log, tap, traj) if log else None
        res = run_loop(tap, cfg, clock=clock if clock is not None else RealClock(cfg.ts),
                       log=sink, keep_records=False, on_record=belief.add,
                       user_input=user_input(backend if backend is not None else tap)
                       if user_input is not None else None)
    except BaseException:
        if sink is not None:
            sink.log.finish()  # S11: the rows written so far are kept (none: nothing is left)
        raise
    else:
        if sink is not None:
            sink.log.close()
            if getattr(sink.log, "error", None):
                metrics_log_error = sink.log.error
    finally:
        backend.close()
    ev, st = res.events, backend.stats
    odo = belief.metrics()
    contact = bool(odo.get("odometry_door_contact", False))
    metrics = {"path": traj.name, "ground_truth": False, "metrics_source": "odometry",
               "port": port, "baudrate": backend.baudrate, "start_pose": list(pose),
               "completed": bool(ev.completed and st.disconnects == 0 and not contact),
               "fault_detected_s": ev.fault_detected_s,
               "stopped_s": (None if ev.stop_completed_s is None or ev.fault_detected_s is None
                             else ev.stop_completed_s - ev.fault_detected_s),
               "disconnected": st.disconnects > 0,
               "disconnect_t_s": backend.disconnect_t if st.disconnects else None,
               "disconnect_reason": backend.disconnect_reason if st.disconnects else None,
               "device_watchdog_ms": backend.watchdog_ms,
               "device_trips": st.device_trips,
               "device_trip_t_s": backend.trip_t,
               "device_fault": getattr(backend, "fault_reason", None),
               "stopped_by": _stopped_by(backend, belief),
               "encoder_frames": st.encoder_frames, "lost_frames": st.lost_frames,
               "bad_frames": st.bad_frames, **odo}
    if traj.door is not None:
        metrics["collision"] = contact
    metrics.update(_loop_summary(res, controller, design, None))
    log_error = metrics_log_error or res.events.log_error
    if log_error:  # S18: the run went on; the metrics say what the log lacks
        metrics["log_error"] = log_error
    metrics.update(belief.tracker(cfg))
    metrics["feedforward"] = bool(cfg.coeffs.feedforward.any())
    return SerialRun(json_safe(metrics), res, traj, backend)


def _stopped_by(backend, belief: _Belief) -> str:
    """Who stopped the chair at the end of a serial run (see :func:`serial_run`)."""
    from chairpilot.hw_io.protocol import STATUS_WATCHDOG_TRIPPED

    if backend.stats.disconnects:
        # after the loss nothing the runtime sends reaches the device
        return ("runtime" if belief.at_rest_and_braked_before(backend.disconnect_t)
                else "device_watchdog")
    if backend.stats.device_trips:
        return ("device_watchdog" if backend.trip_status & STATUS_WATCHDOG_TRIPPED
                else "device_fault")
    return "runtime"


def disconnect_message(metrics: dict) -> str:
    """The one line of a run whose device disconnected (from its metrics): when, why, and who
    stopped the chair -- the runtime only when its stop had reached the device before the link
    was lost; otherwise nothing the runtime sent after the loss could arrive, and the chair is
    braked by the device's own command watchdog (which the host cannot confirm)."""
    t = metrics.get("disconnect_t_s")
    when = "" if t is None else f" at t = {t:.2f} s"
    reason = metrics.get("disconnect_reason") or "device gone"
    head = f"serial device {metrics.get('port')} disconnected{when} ({reason})"
    if metrics.get("stopped_by") == "runtime":
        how = ("the chair had already been stopped and braked by the runtime before the link "
               "was lost")
    else:
        wd = metrics.get("device_watchdog_ms")
        watchdog = "its command watchdog" if wd is None else f"its {wd} ms command watchdog"
        how = ("the chair was moving and the runtime could no longer reach it: only the "
               f"device's own brake on {watchdog} stops it, which this host cannot confirm")
    tail = ("the path had been completed before" if metrics.get("loop_completed")
            else "the path was not completed")
    return f"{head}; {how}; {tail}"


def device_trip_message(metrics: dict) -> str:
    """The one line of a run in which the device braked by itself (from its metrics)."""
    t = metrics.get("device_trip_t_s")
    when = "" if t is None else f" at t = {t:.2f} s"
    if metrics.get("device_fault"):  # a backend that names the cause (WHILL, ODrive)
        return (f"device {metrics.get('port')}{when}: {metrics['device_fault']}; the runtime "
                "stopped the chair (controlled stop) and inhibited the drive; the path was not "
                "completed")
    what = ("its command watchdog tripped: set-points came too late"
            if metrics.get("stopped_by") == "device_watchdog" else "it reported a device fault")
    return (f"serial device {metrics.get('port')} braked by itself{when} ({what}); the device "
            "stopped the chair, the runtime then inhibited the drive; the path was not "
            "completed")


def task_failure(metrics: dict) -> str | None:
    """Why a run that ran did not succeed (one line), or None when it did.

    A run succeeds when the path was completed, nothing touched the task's obstacles (the door
    frame) and no fault latched. The metrics document of :func:`simulate_run` or
    :func:`serial_run` is all it needs.
    """
    if metrics.get("terminated"):
        return f"ended by {metrics['terminated']} (controlled stop); the path was not completed"
    if metrics.get("disconnected"):
        return disconnect_message(metrics)
    if metrics.get("device_trips"):
        return device_trip_message(metrics)
    if metrics.get("collision"):
        src = " (by odometry)" if metrics.get("metrics_source") == "odometry" else ""
        what = "an obstacle" if metrics.get("collisions") else "the door frame"
        return f"the chair's footprint touched {what}{src}: collision"
    if metrics.get("faults_never_injected"):
        return (f"the fault {', '.join(metrics['faults_never_injected'])} was never injected "
                "(scheduled after the run ended): the run does not show its detection")
    reasons = ", ".join(metrics.get("reasons") or ()) or "no reason recorded"
    if metrics.get("final_state") == "fault":
        det = metrics.get("fault_detected_s")
        if det is None:
            at = ""
        elif "fault_time_s" in metrics:  # simulated faults: measured from the injection
            at = f" {round(det, 2) + 0.0:.2f} s after the injected fault"  # never "-0.00"
        else:
            at = f" at t = {det:.2f} s"
        return f"a fault latched{at}: {reasons}; the drive was inhibited"
    if metrics.get("completed"):
        return None
    if not metrics.get("loop_completed", True):
        return f"the run was stopped before the end of the path: {reasons}"
    err = metrics.get("final_position_error_m", metrics.get("odometry_final_position_error_m"))
    at = "" if err is None else f" {100 * err:.1f} cm from the end of the path"
    past = metrics.get("overshoot_m")
    if err is not None and past is not None and past > 0.5 * err:
        at += (f", {100 * past:.1f} cm past it (a stop does not reverse to come back: the "
               "chair overshot the end)")
    return (f"the chair did not come to rest within {100 * GOAL_TOLERANCE:g} cm of the end of "
            f"the path: it ended{at}")


def task_warning(metrics: dict) -> str | None:
    """The fallbacks a run that succeeded went through (one line; the commands print it as
    a warning and exit 0), or None."""
    warnings = metrics.get("warnings") or ()
    if not warnings or task_failure(metrics) is not None:
        return None
    return "; ".join(warnings) + " -- the path was completed"


def _overshoot(traj: Trajectory, x: float, y: float) -> float:
    """How far (x, y) lies past the end of the path, along its final heading [m]."""
    xe, ye, the = traj.end_pose
    return (x - xe) * math.cos(the) + (y - ye) * math.sin(the)


def _loop_summary(res: LoopResult, controller: str, design: DriveDesign, chair) -> dict:
    tm, ev = res.timing, res.events

    def us(x: float) -> float | None:
        return None if not math.isfinite(x) else 1e6 * x
    out = {
        "controller": controller,
        "design_sha256": design.sha256,
        "loop_completed": bool(ev.completed),
        "steps": int(res.steps),
        "final_state": ev.final_state,
        "final_mode": ev.final_mode,
        "reasons": list(ev.reasons),
        "warnings": list(ev.warnings),
        "overruns": int(tm.overruns),
        "missed_deadlines": int(tm.missed),
        "io_errors": int(tm.io_errors),
        "step_us_median": us(tm.step.median),
        "step_us_p99": us(tm.step.p99),
        "step_us_max": us(tm.step.max),
    }
    if ev.terminated:  # S11: a signal ended the run (controlled stop, then deactivated)
        out["terminated"] = ev.terminated
    if chair is not None:
        out["seed"] = int(getattr(chair, "seed", 0))
        out["rejected_commands"] = int(getattr(chair, "rejected_commands", 0))
    return out
