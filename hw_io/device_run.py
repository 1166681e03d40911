"""The run on a device backend: the loop in real time over a chair, with its log and metrics
(the work behind ``chairpilot run --backend serial|whill|odrive``).

:func:`device_run` runs the loop of :mod:`chairpilot.runtime.loop` over a device backend
opened from the backend registry (:func:`chairpilot.hw_io.backend_sections.open_backend`), by
default the serial motor controller (:class:`chairpilot.hw_io.serial_chair.SerialChair`).
There is no ground truth there: the tracking metrics are the odometry's (``metrics_source:
"odometry"``, keys ``odometry_*``), with the loop's events, timing and link counters
(``ground_truth: false``); its log has the loop's columns and the raw encoder counters
(:data:`RUN_LOG_FIELDS`). The backend is told the odometry geometry's encoder
(``counter_bits``, ``ticks_per_rev``) and the loop period, so a device reporting another
encoder or streaming slower than T is refused at start-up. When the device disconnects
mid-run (H4) the loop performs its controlled stop (S2) -- which no longer reaches the device:
its own command watchdog brakes the chair -- and the run ends promptly once the drive is
inhibited (``post_fault_s`` = :data:`DEVICE_POST_FAULT_S` instead of the simulation's 3 s: with
the device gone there is nothing left to watch); the metrics say ``completed: false``,
``disconnected: true``, ``stopped_by`` with the fault times. A signal (SIGINT, SIGTERM,
SIGHUP) ends the run with the loop's controlled stop; the log keeps the rows written (S11).

Frames: the run starts the odometry and the metrics at the path's start pose, or at ``start``
within the start tolerance of it (:func:`chairpilot.runtime.trajectory.check_start_pose`): the
path is expressed relative to where the chair stands when it is armed.

Only an accepted design drives a real chair (:func:`require_accepted`, S16). This module
imports the runtime and hw_io only: never the simulation or the design stage.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.clock import WALL_TIME, DeviceClock, RealClock
from chairpilot.runtime.errors import SafetyError
from chairpilot.runtime.loop import LoopResult, StepRecord, make_loop_config, run_loop
from chairpilot.runtime.mcaplog import open_log
from chairpilot.runtime.metrics import json_safe
from chairpilot.runtime.model import Geometry
from chairpilot.runtime.runs import (TICK_FIELDS, Belief, CounterTap, Progress, check_controller,
                                     loop_summary)
from chairpilot.runtime.trajectory import Trajectory, check_start_pose, load_path
from chairpilot.runtime.userinput import InputSource

from .errors import HardwareError

__all__ = ["RUN_LOG_FIELDS", "DEVICE_POST_FAULT_S", "DeviceRun", "require_accepted",
           "device_run"]

#: the columns of a real chair's log (``run --backend serial|whill|odrive --log``): no ground truth
RUN_LOG_FIELDS = StepRecord._fields + TICK_FIELDS

#: [s] how long a run on a device keeps running (braked) once a stop or fault has settled
#: (FAULT latched or the chair stopped): longer than the device's command watchdog (<= 5 T =
#: 0.1 s, H5), so a log shows the device's own brake; far shorter than the simulation's 3 s
DEVICE_POST_FAULT_S = 0.3


@dataclass(frozen=True)
class DeviceRun:
    """One run over a device backend: the metrics document (no ground truth), the loop
    result, the trajectory and the (closed) backend, whose ``stats``, ``disconnect_reason``
    and ``disconnect_t`` tell what the link did."""

    metrics: dict
    result: LoopResult
    trajectory: Trajectory
    backend: object


def require_accepted(design: DriveDesign) -> None:
    """Refuse (:class:`chairpilot.runtime.errors.SafetyError`, one line naming the failed task)
    a design whose acceptance on the tasks failed: only an accepted design drives a real chair
    (S16). A design never checked (trained before the acceptance existed) is not refused."""
    refused = design.acceptance_failure()
    if refused is not None:
        raise SafetyError(f"{refused}; it is refused on a real chair (SAFETY S16): improve the "
                          "design, or study it with chairpilot simulate")


def _encoder_of(backend) -> tuple[int | None, int | None]:
    """(counter_bits, ticks_per_rev) a backend reports its counts in (None: not declared)."""
    bits = getattr(backend, "counter_bits", getattr(backend, "expected_counter_bits", None))
    tpr = getattr(backend, "ticks_per_rev", None)
    if tpr is None:
        tpr = getattr(getattr(backend, "settings", None), "ticks_per_rev",
                      getattr(backend, "expected_ticks_per_rev", None))
    return bits, tpr


def _check_encoder(backend, geo: Geometry, port: str) -> None:
    """A backend built by the caller counts what the odometry counts, else start-up is refused
    (a WHILL reporting 4096 counts per turn to an odometry of 2048 drove the chair at half
    the speed the loop measured, and the run ended "end of the path reached" half-way)."""
    for name, got, want in zip(("counter_bits", "ticks_per_rev"), _encoder_of(backend),
                               (geo.counter_bits, geo.ticks_per_rev)):
        if isinstance(got, int) and got != want:
            raise HardwareError(f"{port}: the backend reports its counts with {name} = {got} "
                                f"but the odometry geometry has {name} = {want}; refusing to "
                                "start")


def device_run(design: DriveDesign, path: str | Trajectory, *, port: str,
               controller: str = "nn", odometry_geometry: Geometry | None = None,
               log: str | None = None, clock=None, device_clock: DeviceClock = WALL_TIME,
               read_timeout_s: float | None = None,
               baudrate: int | None = None, start: Sequence[float] | None = None,
               progress: Progress | None = None, backend=None,
               user_input: Callable[[object], InputSource] | None = None,
               **loop_kwargs) -> DeviceRun:
    """Run the loop over a device backend: ``backend`` (built by
    :func:`chairpilot.hw_io.backend_sections.open_backend`; ``port`` then names it in the
    messages), or by default the motor controller on serial ``port``.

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
        sequence of :func:`chairpilot.simulation.harness.simulate_run`, through the protocol.
    device_clock : DeviceClock, optional
        the default serial backend's time (its time-outs): the wall clock, or with a lock-step
        emulator its ``device_time(clock)`` (then no judgement depends on the machine's load).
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
        :data:`DEVICE_POST_FAULT_S`.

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
    from .serial_chair import DEFAULT_BAUDRATE, SerialChair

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
                              counter_bits=geo.counter_bits, ticks_per_rev=geo.ticks_per_rev,
                              clock=device_clock)
    else:
        _check_encoder(backend, geo, port)
    loop_kwargs.setdefault("post_fault_s", DEVICE_POST_FAULT_S)
    cfg = make_loop_config(design, traj, controller=controller, geometry=geo, start_pose=pose,
                           **loop_kwargs)
    belief = Belief(traj, progress, keep=False)  # a real run may last hours (D3)
    tap = CounterTap(backend)
    sink: _TickLog | None = None
    metrics_log_error = ""
    log_dropped = 0  # rows the MCAP logger dropped (it fell behind)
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
            metrics_log_error = getattr(sink.log, "error", None) or ""
            log_dropped = int(getattr(sink.log, "dropped", 0))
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
    metrics.update(loop_summary(res, controller, design, None))
    lost = backend.disconnect_t if st.disconnects else None
    if lost is not None and (ev.fault_detected_s is None or lost <= ev.fault_detected_s + 1e-9):
        # the stop's cause first: the link went away (its stale data is the consequence)
        metrics["reasons"] = [f"the device disconnected: {backend.disconnect_reason}",
                              *metrics.get("reasons", [])]
    log_error = metrics_log_error or res.events.log_error
    if log_error:  # S18: the run went on; the metrics say what the log lacks
        metrics["log_error"] = log_error
    if log_dropped:
        metrics["log_dropped_rows"] = log_dropped
    metrics.update(belief.tracker(cfg))
    metrics["feedforward"] = bool(cfg.coeffs.feedforward.any())
    return DeviceRun(json_safe(metrics), res, traj, backend)


class _TickLog:
    """A device run's log: each StepRecord with the counters of its frame (:data:`RUN_LOG_FIELDS`),
    a :class:`chairpilot.runtime.log.CsvLog` or :class:`chairpilot.runtime.mcaplog.McapLog` the
    caller closes (or
    finishes after a failure, S11)."""

    def __init__(self, path: str, tap: CounterTap, scene: Trajectory | None = None):
        # CSV (live: in place from its first row, S18), or MCAP for .mcap
        self.log = open_log(path, RUN_LOG_FIELDS, scene=scene, live=True)
        self.tap = tap

    def write(self, rec: StepRecord) -> None:
        self.log.write(tuple(rec) + self.tap.counters)


def _stopped_by(backend, belief: Belief) -> str:
    """Who stopped the chair at the end of a device run (see :func:`device_run`)."""
    from .protocol import STATUS_WATCHDOG_TRIPPED

    if backend.stats.disconnects:
        # after the loss nothing the runtime sends reaches the device
        return ("runtime" if belief.at_rest_and_braked_before(backend.disconnect_t)
                else "device_watchdog")
    if backend.stats.device_trips:
        return ("device_watchdog" if backend.trip_status & STATUS_WATCHDOG_TRIPPED
                else "device_fault")
    return "runtime"


