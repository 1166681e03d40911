"""Two emulated ODrive axes on python-can's ``virtual`` bus, driving the simulated chair.

:class:`OdriveEmulator` plays the two ODrive axes of a chair (one per wheel) in a thread on a
python-can virtual bus channel (in-process; these machines have no vcan). It is independent of
the client (:mod:`chairpilot.hw_io.odrive`, :mod:`chairpilot.hw_io.odrive_protocol`): it packs and unpacks the
CANSimple frames itself, from the vendor's tables.

The axes drive :class:`chairpilot.simulation.sim_chair.SimChair` (the 2x2 drive model from u to (v, w)):
each axis' Input_Vel [motor turn/s] becomes a wheel speed (``direction``, ``gear_ratio``), the
pair becomes u = ((n_r + n_l) / 2, (n_r - n_l) / 2) / ``vel_per_u``, and the chair's wheel
angles come back as Pos_Estimate [motor turn].

Firmware behaviour emulated (``firmware`` "0.5" or "0.6"):

* heartbeat every ``heartbeat_period`` (and at once after a state change), in the generation's
  layout; encoder estimates every ``encoder_period``;
* boot in IDLE and POSITION_CONTROL (Input_Vel is ignored until Set_Controller_Mode selects
  VELOCITY_CONTROL); Set_Axis_State CLOSED_LOOP_CONTROL is refused while an error is set;
  in IDLE the drive is disabled (the simulated chair slows at its brake limits; a real idle
  wheel coasts, which is why the client stops with zero set-points before IDLE);
* the velocity loop holds a zero set-point: an axis in VELOCITY_CONTROL turns the error
  between Input_Vel and its measured speed into torque (the firmware's PI on the velocity
  error, ``vel_gain`` and ``vel_integrator_gain``) up to its current limit, so with both
  set-points at zero the pair brakes the chair towards rest at the deceleration that current
  limit gives -- emulated as that deceleration (``torque_decel`` [m/s^2], ``torque_alpha``
  [rad/s^2]) down to rest, then held -- and a moving chair does not coast on zero
  set-points. Non-zero set-points drive the chair through its drive model (the identified
  response of the chair with its velocity loops), so a run follows the simulated chair;
* its own command watchdog: an axis in closed loop that is not fed for ``watchdog_timeout``
  sets WATCHDOG_TIMER_EXPIRED (0x800 on 0.5, 0x01000000 on 0.6) and drops to IDLE. On 0.5 any
  frame to the axis feeds it, on 0.6 only set-points do; ``watchdog_enabled=False`` emulates a
  disabled watchdog;
* 0.6 SDO reads (RxSdo/TxSdo) of ``axis.config.watchdog_timeout`` and
  ``axis.config.enable_watchdog`` at the endpoint ids given;
* Clear_Errors clears an axis' error (0.5: empty frame, 0.6: Identify byte).

Error injection: :meth:`inject_error`, :meth:`silence_heartbeat`, :meth:`silence` (the bus goes
quiet), ``leftover_errors`` (errors present at connection, e.g. a watchdog left from before),
``persistent_errors`` (errors Clear_Errors cannot clear),
``boot_state``.

Lock-step (``lockstep=True``, a test mode): once both axes are in closed loop, the chair
advances exactly one period ``ts`` per received pair of set-points and the estimates of the end
of that period are sent at once, the heartbeats every ``heartbeat_period`` of that time (and of
the wall clock, for a host on the wall clock); the
watchdog is then not emulated (time only moves with set-points). An axis that leaves closed
loop (an error) does not stop that time; the host's IDLE of both axes does. Before and after,
the estimates and heartbeats stream on the wall clock as usual. A pair answered with nothing (a silent bus)
ends the host's wait at once on its lock-step clock (:meth:`OdriveEmulator.device_time`).
Before a late read (a host whose cycles overrun) :meth:`OdriveEmulator.hold_to` has the axes
hold their set-points up to the host's time and sends the estimates of every period's end on
the way; a pair then holds to the end of the period that time is in.

Every frame carries the emulator's time stamp (python-can's ``timestamp``, on the device's
grid: a late thread does not stretch the stream period the host measures from them).

Every frame received is kept in :attr:`OdriveEmulator.received` as ``(node, cmd, data)``; the
chair's true pose after every step in :attr:`OdriveEmulator.truth` as ``(t, x, y, theta, v)``.
"""

from __future__ import annotations

import math
import struct
import threading
import time
from collections.abc import Mapping, Sequence
from typing import Any

from chairpilot.runtime.model import Geometry, Limits, Plant

from chairpilot.hw_io.base import Command
from chairpilot.simulation.encoder_faults import GLITCH_TICKS, EncoderFaults, jump_ticks
from chairpilot.simulation.emulators.lockstep import period_end
from chairpilot.hw_io.errors import HardwareError

__all__ = ["OdriveEmulator"]

# the vendor's CANSimple command ids and enumerations (restated here, independent of the client)
HEARTBEAT, RX_SDO, TX_SDO, SET_AXIS_STATE = 0x01, 0x04, 0x05, 0x07
ENCODER_ESTIMATES, SET_CONTROLLER_MODE = 0x09, 0x0B
SET_INPUT_POS, SET_INPUT_VEL, SET_INPUT_TORQUE, CLEAR_ERRORS = 0x0C, 0x0D, 0x0E, 0x18
IDLE, CLOSED_LOOP = 1, 8
VELOCITY_CONTROL, POSITION_CONTROL = 2, 3
WATCHDOG_BIT = {"0.5": 0x00000800, "0.6": 0x01000000}
_SETPOINTS = (SET_INPUT_POS, SET_INPUT_VEL, SET_INPUT_TORQUE)


class _EmuAxis:
    def __init__(self, name: str, node: int, direction: int, state: int, error: int):
        self.name, self.node, self.direction = name, node, direction
        self.state, self.error = state, error
        self.control_mode = POSITION_CONTROL
        self.input_vel = 0.0  # [motor turn/s]
        self.fed = 0.0  # [s, monotonic] last watchdog feed
        self.heartbeat_silent = False
        self.motor_flag = False  # 0.5: Motor_Error_Flag
        self.pos = 0.0  # [motor turn]
        self.vel = 0.0  # [motor turn/s]
        self.fresh_pair = False  # lock-step: a set-point arrived since the last step

    def wheel_target(self, gear: float) -> float:
        """[wheel turn/s] this axis drives, or 0 (idle, or not in velocity control)."""
        if self.state != CLOSED_LOOP or self.control_mode != VELOCITY_CONTROL:
            return 0.0
        return self.direction * self.input_vel / gear


class OdriveEmulator:
    """Two ODrive axes on python-can's virtual bus ``bus_channel`` (see the module doc).

    Parameters
    ----------
    bus_channel : str
        the virtual channel name (the client opens ``interface="virtual"`` with the same name).
    ts : float
        the chair's period [s] (the simulated chair's sampling; lock-step step).
    plant, geometry, limits
        the TRUE chair (:mod:`chairpilot.runtime.model`).
    firmware : "0.5" or "0.6"
    right_node, left_node, gear_ratio, right_direction, left_direction, vel_per_u
        the chair's wiring (as in ``[backend.odrive]``).
    heartbeat_period, encoder_period : float
        [s] the axes' ``heartbeat_rate_ms`` / ``encoder_rate_ms``.
    watchdog_timeout : float
        [s] the axes' ``config.watchdog_timeout``; ``watchdog_enabled`` its enable flag.
    watchdog_endpoint, enable_watchdog_endpoint : int, optional
        0.6: SDO endpoint ids answering those two values.
    leftover_errors : mapping, optional
        ``{"right"|"left": code}`` errors present at start.
    persistent_errors : mapping, optional
        ``{"right"|"left": code}`` errors whose cause persists: set at start, and set again by
        every Clear_Errors.
    boot_state : int
        the axes' state at start (1 IDLE; e.g. 3 for a calibration in progress).
    lockstep : bool
    pose : (x, y, theta)
        the chair's TRUE start pose [m, m, rad].
    initial_turns : (float, float)
        Pos_Estimate of each motor at start [turn].
    torque_decel, torque_alpha : float, optional
        [m/s^2], [rad/s^2] the deceleration the axes' current limit gives the chair when the
        velocity loops hold zero set-points (default: 1.5 a_max and 1.5 alpha_max of
        ``limits``, the simulated chair's brake limits)
    faults : (name, t) pairs of :data:`chairpilot.simulation.encoder_faults.ENCODER_FAULTS`: frozen, glitched
        (the right wheel's estimate jumps by the angle of
        :data:`chairpilot.simulation.encoder_faults.GLITCH_TICKS` ticks) or swapped wheel estimates from
        emulator time t [s] on (S17); the faults of the simulation at the bus: ``encoder_jump``
        (the right estimate jumps by the angle of
        :func:`chairpilot.simulation.encoder_faults.jump_ticks`), ``reversed_encoder`` (the
        right estimate counts the other way), ``stuck_wheel`` (the chair's right wheel
        blocked), ``encoder_dropout`` (no Encoder_Estimates frames; heartbeats go on),
        ``encoder_nan`` (the float32 estimates NaN on the right axis, +inf on the left) and
        ``disconnect`` (both nodes leave the bus: nothing sent, nothing received; lock-step:
        :meth:`run_alone` then runs the chair on, the axes' watchdogs dropping them to IDLE)
    """

    def __init__(self, bus_channel: str, *, ts: float, plant: Plant, geometry: Geometry,
                 limits: Limits, firmware: str = "0.6", right_node: int = 0, left_node: int = 1,
                 gear_ratio: float = 1.0, right_direction: int = 1, left_direction: int = -1,
                 vel_per_u: float = 1.0, heartbeat_period: float = 0.1,
                 encoder_period: float = 0.01, watchdog_timeout: float = 0.1,
                 watchdog_enabled: bool = True, watchdog_endpoint: int | None = None,
                 enable_watchdog_endpoint: int | None = None,
                 leftover_errors: Mapping[str, int] | None = None,
                 persistent_errors: Mapping[str, int] | None = None, boot_state: int = IDLE,
                 lockstep: bool = False, pose: Sequence[float] = (0.0, 0.0, 0.0),
                 initial_turns: Sequence[float] = (0.0, 0.0),
                 torque_decel: float | None = None, torque_alpha: float | None = None,
                 faults: Sequence[tuple[str, float]] = ()) -> None:
        if firmware not in WATCHDOG_BIT:
            raise HardwareError(f"OdriveEmulator: firmware must be '0.5' or '0.6', "
                                f"got {firmware!r}")
        self.channel = bus_channel
        self.ts = float(ts)
        self.firmware = firmware
        self.gear_ratio = float(gear_ratio)
        self.vel_per_u = float(vel_per_u)
        self.heartbeat_period = float(heartbeat_period)
        self.encoder_period = float(encoder_period)
        self.watchdog_timeout = float(watchdog_timeout)
        self.watchdog_enabled = bool(watchdog_enabled)
        self.endpoints = {e: k for e, k in ((watchdog_endpoint, "timeout"),
                                           (enable_watchdog_endpoint, "enable"))
                          if e is not None}
        self.lockstep = bool(lockstep)
        errs = dict(leftover_errors or {})
        self._persistent = dict(persistent_errors or {})
        for k, v in self._persistent.items():
            errs[k] = errs.get(k, 0) | v
        self.axes = (_EmuAxis("right", right_node, right_direction, boot_state,
                              errs.get("right", 0)),
                     _EmuAxis("left", left_node, left_direction, boot_state,
                              errs.get("left", 0)))
        self._by_node = {a.node: a for a in self.axes}
        decel = 1.5 * limits.a_max if torque_decel is None else float(torque_decel)
        alpha = 1.5 * limits.alpha_max if torque_alpha is None else float(torque_alpha)
        if not (math.isfinite(decel) and decel > 0 and math.isfinite(alpha) and alpha > 0):
            raise HardwareError(f"OdriveEmulator: torque_decel and torque_alpha must be "
                                f"positive, got {decel!r} and {alpha!r}")
        # the chair's brake limits are the axes' current-limited deceleration: the velocity
        # loops holding zero set-points (and, simplified, IDLE) slow it at those
        self._chair_args: dict[str, Any] = dict(plant=plant, geometry=geometry, ts=ts,
                                                limits=limits, pose=tuple(pose), watchdog_s=1e6,
                                                brake_decel=decel, brake_alpha=alpha)
        self._offsets = (float(initial_turns[0]), float(initial_turns[1]))
        rad = 2.0 * math.pi / geometry.ticks_per_rev
        self.encoder_faults = EncoderFaults(
            faults, counter_bits=None,
            glitch_ticks=(GLITCH_TICKS[0] * rad, GLITCH_TICKS[1] * rad),
            jump=jump_ticks(geometry, limits, ts) * rad)
        self.gone = False  # disconnected: off the bus
        self._gone_t = 0.0
        self.received: list[tuple[int, int, bytes]] = []
        self.truth: list[tuple[float, float, float, float, float]] = []
        self.watchdog_trips = 0
        self.error: str | None = None  # what stopped the emulator's thread, if anything
        self._silent = False
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._bus: Any = None
        self.chair: Any = None
        self._t = 0.0  # chair time [s]
        self._was_closed = False
        # lock-step: time moves with set-point pairs from both axes' first closed loop until
        # the host sets both IDLE (an axis that drops out on its own does not stop the clock)
        self._stepped = False
        self._epoch = 0.0  # [s, time.time()] of the emulator's t = 0 (the frames' stamps)
        self._stamp = 0.0  # [s] emulator time of the frames being sent
        self._next_hb_lock = 0.0  # lock-step: emulator time of the next heartbeat

    # ------------------------------------------------------------------ control

    def start(self) -> "OdriveEmulator":
        import can

        from chairpilot.simulation.sim_chair import SimChair  # lazily: the simulation imports hw_io

        self.chair = SimChair(**self._chair_args)
        self.chair.configure()
        self.chair.activate()
        self.chair.read(0.0, self.ts)
        self._t = 0.0
        self._update_estimates(0.0)
        self._epoch = time.time()
        self._bus = can.Bus(interface="virtual", channel=self.channel, preserve_timestamps=True)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="odrive-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        bus, self._bus = self._bus, None
        if bus is not None:
            bus.shutdown()

    def device_time(self, clock):
        """The host backend's clock in lock-step with this emulator and the simulated ``clock``
        (:meth:`chairpilot.runtime.clock.SimClock.device_time`): once lock-stepped, a wait
        ends with nothing when the emulator has handled every frame the host sent (the
        virtual bus delivers at once, so every answer is then already on the host's queue)."""
        return clock.device_time(silence=self.idle)

    def settle(self, grace_s: float = 5.0) -> None:
        """Wait, on the host's thread, until the emulator has handled every frame the host
        sent (the virtual bus queued them at once; at most ``grace_s`` of wall time)."""
        end = time.monotonic() + grace_s
        while (self._bus is not None and self._bus.queue.unfinished_tasks
               and time.monotonic() < end):
            time.sleep(0.0002)

    def idle(self) -> bool:
        """Lock-stepped, and every frame sent to the emulator handled (nothing more will come
        until the host sends again)."""
        bus = self._bus
        return (bus is None or self._silent
                or (self._stepped and bus.queue.unfinished_tasks == 0))

    def __enter__(self) -> "OdriveEmulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def inject_error(self, axis: str, code: int, *, motor_flag: bool = False) -> None:
        """Set ``code`` on the ``"right"`` or ``"left"`` axis; it disarms (IDLE).
        ``motor_flag``: also set 0.5's Motor_Error_Flag (a motor error behind the axis)."""
        with self._lock:
            a = self._axis(axis)
            a.error |= int(code)
            a.motor_flag = a.motor_flag or motor_flag
            a.state = IDLE
            self._send_heartbeat(a)

    def silence_heartbeat(self, axis: str, silent: bool = True) -> None:
        with self._lock:
            self._axis(axis).heartbeat_silent = silent

    def silence(self, silent: bool = True) -> None:
        """Send nothing at all (the bus looks unplugged from the host's side)."""
        with self._lock:
            self._silent = silent

    def axis_state(self, axis: str) -> tuple[int, int, int]:
        """(state, error, control_mode) of an axis."""
        with self._lock:
            a = self._axis(axis)
            return a.state, a.error, a.control_mode

    def _axis(self, name: str) -> _EmuAxis:
        for a in self.axes:
            if a.name == name:
                return a
        raise HardwareError(f"OdriveEmulator: axis must be 'right' or 'left', got {name!r}")

    # ------------------------------------------------------------------ thread

    def _run(self) -> None:
        try:
            self._serve()
        except Exception as exc:  # kept for the tests: an emulator bug must not pass silently
            self.error = f"{type(exc).__name__}: {exc}"

    def _serve(self) -> None:
        import can

        t0 = time.monotonic()
        next_hb = t0
        next_enc = t0
        for a in self.axes:
            a.fed = t0
        while not self._stop.is_set():
            now = time.monotonic()
            wait = max(0.0, min(next_hb, next_enc) - now)
            try:
                msg = self._bus.recv(timeout=min(wait, 0.005))
            except can.CanOperationError:  # the bus was shut down
                return
            with self._lock:
                if msg is not None:
                    self._receive(msg, time.monotonic())
                    self._bus.queue.task_done()  # handled: its answers are on the bus
                now = time.monotonic()
                self._stamp = now - t0
                if now >= next_hb:
                    next_hb = max(next_hb + self.heartbeat_period, now)
                    for a in self.axes:  # (lock-step: also on the emulator's time)
                        self._send_heartbeat(a)
                if now >= next_enc:
                    next_enc = max(next_enc + self.encoder_period, now)
                    self._tick(now - t0, now)

    def _streaming_on_clock(self) -> bool:
        return not self._stepped

    def _both_closed(self) -> bool:
        return all(a.state == CLOSED_LOOP for a in self.axes)

    def _tick(self, elapsed: float, now: float) -> None:
        if not self._streaming_on_clock():
            return
        grid = math.floor(elapsed / self.encoder_period + 1e-9) * self.encoder_period
        if not self.lockstep:
            self._watchdog(now)
            t = max(self._t, grid)
            if t > self._t:
                self.chair.read(t, t - self._t)
                self._update_estimates(t - self._t)
                self._t = t
                self._record_truth()
        self._stamp = grid  # the estimates of this tick of the device's grid
        self._device_faults()
        self._send_estimates()

    def _watchdog(self, now: float) -> None:
        if not self.watchdog_enabled:
            return
        for a in self.axes:
            if a.state == CLOSED_LOOP and now - a.fed > self.watchdog_timeout:
                a.error |= WATCHDOG_BIT[self.firmware]
                a.state = IDLE
                self.watchdog_trips += 1
                self._apply()
                self._send_heartbeat(a)

    # ------------------------------------------------------------------ frames in

    def _receive(self, msg: Any, now: float) -> None:
        if msg.is_extended_id or msg.is_error_frame or self.gone:
            return
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
        a = self._by_node.get(node)
        if a is None:
            return
        data = bytes(msg.data)
        self.received.append((node, cmd, data))
        if self.firmware == "0.5" or cmd in _SETPOINTS:
            a.fed = now
        handler = {SET_AXIS_STATE: self._on_state, SET_CONTROLLER_MODE: self._on_mode,
                   SET_INPUT_VEL: self._on_vel, CLEAR_ERRORS: self._on_clear,
                   RX_SDO: self._on_sdo}.get(cmd)
        if handler is not None and not (msg.is_remote_frame and cmd != RX_SDO):
            handler(a, data, now)

    def _on_state(self, a: _EmuAxis, data: bytes, now: float) -> None:
        if len(data) < 4:
            return
        (req,) = struct.unpack_from("<I", data)
        if req == CLOSED_LOOP and a.error == 0:
            a.state, a.fed = CLOSED_LOOP, now
        elif req == IDLE:
            a.state = IDLE
        self._apply()
        self._send_heartbeat(a)
        if self.lockstep and self._both_closed() and not self._was_closed:
            self._stepped = True
            self._next_hb_lock = self._t + self.heartbeat_period
            self._stamp = self._t  # (stamped on the emulator's time from now on)
            self._send_estimates()  # the host's first read of the lock-stepped run
        self._was_closed = self._both_closed()
        if all(x.state == IDLE for x in self.axes):
            self._stepped = False  # the host let go of both axes: the wall clock again

    def _on_mode(self, a: _EmuAxis, data: bytes, now: float) -> None:
        if len(data) >= 8:
            control, _input = struct.unpack_from("<ii", data)
            a.control_mode = control
            self._apply()

    def _on_vel(self, a: _EmuAxis, data: bytes, now: float) -> None:
        if len(data) < 8:
            return
        vel, _torque = struct.unpack_from("<ff", data)
        if not math.isfinite(vel):
            return
        a.input_vel = vel
        a.fresh_pair = True
        if self._stepped:
            if all(x.fresh_pair for x in self.axes):
                self._step()
        else:
            self._apply()

    def _on_clear(self, a: _EmuAxis, data: bytes, now: float) -> None:
        a.error = self._persistent.get(a.name, 0)
        a.motor_flag = False
        self._send_heartbeat(a)

    def _on_sdo(self, a: _EmuAxis, data: bytes, now: float) -> None:
        if self.firmware != "0.6" or len(data) < 8:
            return
        opcode, endpoint = struct.unpack_from("<BH", data)
        what = self.endpoints.get(endpoint)
        if opcode != 0 or what is None:
            return
        value = (struct.pack("<f", self.watchdog_timeout) if what == "timeout"
                 else struct.pack("<I", int(self.watchdog_enabled)))
        self._send(a.node, TX_SDO, struct.pack("<BHB", 0, endpoint, 0) + value)

    # ------------------------------------------------------------------ physics

    def _holding(self) -> bool:
        """Both velocity loops hold a zero set-point (they brake the chair to rest)."""
        return all(a.state == CLOSED_LOOP and a.control_mode == VELOCITY_CONTROL
                   and a.input_vel == 0.0 for a in self.axes)

    def _command(self) -> Command:
        n_r = self.axes[0].wheel_target(self.gear_ratio)
        n_l = self.axes[1].wheel_target(self.gear_ratio)
        enable = any(a.state == CLOSED_LOOP and a.control_mode == VELOCITY_CONTROL
                     for a in self.axes) and not self._holding()
        k = self.vel_per_u
        return Command(0.5 * (n_r + n_l) / k, 0.5 * (n_r - n_l) / k, enable)

    def _apply(self) -> None:
        self.chair.write(self._t, self.ts, self._command())

    def _device_faults(self) -> None:
        """The scheduled faults of the chair and the bus at emulator time ``_t``."""
        ef = self.encoder_faults
        if ef.on("stuck_wheel", self._t) and getattr(self.chair, "_stuck", None) is None:
            self.chair.stick_wheel("right")
        if ef.on("disconnect", self._t) and not self.gone:
            self.gone, self._gone_t, self._silent = True, self._t, True

    def run_alone(self, periods: int) -> None:
        """Lock-step, after a ``disconnect``: run the chair on for ``periods`` periods with
        nobody on the bus; each axis' watchdog drops it to IDLE ``watchdog_timeout`` after
        the bus went away."""
        with self._lock:
            for _ in range(int(periods)):
                for a in self.axes:
                    if (self.watchdog_enabled and a.state == CLOSED_LOOP
                            and self._t - self._gone_t > self.watchdog_timeout):
                        a.error |= WATCHDOG_BIT[self.firmware]
                        a.state = IDLE
                        self.watchdog_trips += 1
                self.chair.write(self._t, self.ts, self._command())
                self._t += self.ts
                self.chair.read(self._t, self.ts)
                self._record_truth()

    def hold_to(self, t: float) -> None:
        """Lock-step, called from the host's thread before it reads at its time ``t`` [s]: the
        axes hold the set-points they have from the emulator's time up to ``t``, and the
        estimates of every period's end on the way go out (a host whose cycles overrun reads
        and sends late; the drive keeps its own time, applies the last set-point until the
        next one, and streams on). Nothing when not lock-stepped, off the bus, or ``t`` not
        later than the emulator's time. The host's frames so far are handled first
        (:meth:`settle`)."""
        self.settle()
        with self._lock:
            if not self._stepped or self.gone:
                return
            while self._t + 1e-9 < float(t):
                end = period_end(self._t, self.ts)
                whole = end <= float(t) + 1e-9  # a period's end on the way: its estimates
                self._device_faults()
                if self.gone:
                    return
                self._hold(end if whole else float(t))
                if whole:
                    self._send_period_end()

    def _hold(self, t: float) -> None:
        """Hold the set-points from the emulator's time up to ``t`` [s] (the estimates of
        then updated, not sent)."""
        span = t - self._t
        span = self.ts if abs(span - self.ts) < 1e-12 else span
        self.chair.write(self._t, span, self._command())
        self._t = t
        self.chair.read(self._t, span)
        self._update_estimates(span)
        self._record_truth()

    def _step(self) -> None:
        """Lock-step: hold the set-points to the end of the period, then send the estimates."""
        for a in self.axes:
            a.fresh_pair = False
        self._device_faults()
        if self.gone:  # the pair was lost with the bus
            return
        self._hold(period_end(self._t, self.ts))
        self._send_period_end()

    def _send_period_end(self) -> None:
        """The frames of a lock-step period's end: its estimates, and the heartbeats when due."""
        self._stamp = self._t
        if self._t + 1e-9 >= self._next_hb_lock:
            self._next_hb_lock = self._t + self.heartbeat_period
            for a in self.axes:
                self._send_heartbeat(a)
        self._send_estimates()

    def _update_estimates(self, dt: float) -> None:
        phi = self.chair.wheel_angles
        if self.encoder_faults:  # S17: the estimates of a broken or swapped encoder
            phi = self.encoder_faults.apply(self._t, phi[0], phi[1])
        for a, p, off in zip(self.axes, phi, self._offsets):
            pos = off + a.direction * self.gear_ratio * p / (2.0 * math.pi)
            a.vel = (pos - a.pos) / dt if dt > 0 else 0.0
            a.pos = pos

    def _record_truth(self) -> None:
        x, y, th = self.chair.true_pose
        self.truth.append((self._t, x, y, th, self.chair.true_velocity[0]))

    # ------------------------------------------------------------------ frames out

    def _send_heartbeat(self, a: _EmuAxis) -> None:
        if a.heartbeat_silent:
            return
        if self.firmware == "0.5":
            # Axis_Error u32, Axis_State u8, Motor_Error_Flag (byte 5 bit 0), Encoder_Error_Flag
            # (byte 6 bit 0), Controller_Error_Flag (byte 7 bit 0), Trajectory_Done (byte 7 bit 7)
            data = struct.pack("<IBBBB", a.error, a.state, int(a.motor_flag), 0, 0x80)
        else:
            # Axis_Error u32, Axis_State u8, Procedure_Result u8 (0 SUCCESS), Trajectory_Done
            # (byte 6 bit 0), one spare byte
            data = struct.pack("<IBBBB", a.error, a.state, 0, 1, 0)
        self._send(a.node, HEARTBEAT, data)

    def _send_estimates(self) -> None:
        ef = self.encoder_faults
        if ef.on("encoder_dropout", self._t):
            return
        nan = ef.on("encoder_nan", self._t)
        for a, bad in zip(self.axes, (math.nan, math.inf)):
            pos, vel = (bad, bad) if nan else (a.pos, a.vel)
            self._send(a.node, ENCODER_ESTIMATES, struct.pack("<ff", pos, vel))

    def _send(self, node: int, cmd: int, data: bytes) -> None:
        if self._silent or self._bus is None:
            return
        import can

        try:
            self._bus.send(can.Message(timestamp=self._epoch + self._stamp,
                                       arbitration_id=node << 5 | cmd, data=data,
                                       is_extended_id=False))
        except Exception:
            pass
