"""The ODrive backend: two ODrive axes (one per drive wheel) over CAN, CANSimple, python-can.

:class:`OdriveSettings` is the model file's ``[backend.odrive]`` section;
:class:`OdriveChair` implements :class:`chairpilot.hw_io.base.Backend` on a python-can bus (any interface:
``socketcan``, ``slcan``, ``virtual``, ...; nothing here depends on which).

The map from the drive level's inputs u = (u1, u2) to the wheels (u1 drives both wheels alike,
u2 turns the chair; ``vel_per_u`` [wheel turn/s per unit of u]):

    wheel speed right = vel_per_u (u1 + u2)      wheel speed left = vel_per_u (u1 - u2)
    Input_Vel [motor turn/s] = direction * gear_ratio * wheel speed

and back from the encoders: wheel angle [turn] = direction * Pos_Estimate / gear_ratio,
ticks = floor(wheel angle * ticks_per_rev) modulo 2**counter_bits (the odometry's encoder).

States::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE
         any state --(bus error)--> DISCONNECTED --configure()--> INACTIVE

* ``configure()`` opens the bus (or takes the one given), waits for a heartbeat of both axes
  and for their encoder estimates, and refuses (H7) an axis that is silent, busy (calibrating,
  homing), or reports an error -- except a WATCHDOG_TIMER_EXPIRED left from a previous session,
  which it clears once with Clear_Errors; it refuses an encoder stream slower than the loop
  period T. The axes' command watchdog (H5) is read back through SDO where the firmware allows
  it (0.6 with the endpoint ids given), otherwise the declared ``watchdog_timeout`` is used and
  a one-line notice says it could not be verified; a watchdog disabled, longer than 5 T or
  shorter than 2 T is refused. Every refusal shuts the bus down.
* ``activate()`` sets VELOCITY_CONTROL (the axes boot in position control, where Input_Vel is
  ignored), sends zero set-points, requests CLOSED_LOOP_CONTROL and waits until both heartbeats
  report it without error.
* ``read(t, dt)`` returns the newest encoder estimates of both axes (waiting at most
  ``read_timeout_s`` <= T); ``valid`` only when both are fresh. The frame's time is when the
  newer of them came (the bus's time stamp): a loop whose cycles overran measures the wheels
  over the time between the estimates it took, not between its reads (with cycles of 1.8 T
  the newest estimates are one and two periods apart in turn). While ACTIVE, any axis error,
  an axis that left CLOSED_LOOP_CONTROL, no encoder estimate for 5 T (the device is gone, H4) or
  a heartbeat missing for ``heartbeat_timeout`` is a device fault: :attr:`OdriveChair.fault` names the axis and the code in one line, every later
  read is invalid (the loop performs its controlled stop, S2) and the set-points sent never
  grow again. Only :meth:`configure` (which checks the axes again) leads back to motion (S6).
* ``write(t, dt, command)`` sends Set_Input_Vel to both axes (the only frames sent while
  driving: on 0.6 only set-points feed the watchdog, on 0.5 any frame does). From the period an
  axis reports an error or leaves closed-loop control (:attr:`OdriveChair.disarmed`) every
  set-point is zero (S12: a drive keeps its input_vel and applies it when re-armed); after a
  silent axis or heartbeat the set-points never grow again (the loop's stop ramps them down).
* ``setpoint_map(geometry, limits)`` tells the loop the rim speeds a command asks for
  (``vel_per_u``, the wheel diameters) and the limit: the chair's ``wheel_speed_max`` and the
  axes' ``vel_limit`` when declared (S12, :mod:`chairpilot.runtime.setpoints`).
* ``deactivate()`` sends zero set-points first (the axes' velocity loops ramp the wheels
  down) and keeps sending them every T until the encoder estimates of BOTH axes say rest
  (|wheel speed| < :data:`REST_WHEEL_TURNS_S` in three consecutive fresh estimates of each),
  and only then requests IDLE (IDLE is not a brake: an idle wheel coasts). Should the wheels
  still turn after ``stop_timeout_s`` (default 5 s), IDLE is sent anyway and counted
  (``OdriveStats.idle_while_moving``, with a notice line); :attr:`OdriveChair.idle_wheel_speed`
  is the larger wheel speed [wheel turn/s] of the last estimates before the IDLE. It never
  raises. ``close()`` also shuts the bus down; leaving ``with`` does both.

Example
-------
>>> s = OdriveSettings.from_section({"interface": "virtual", "channel": "doc", "right_node": 0,
...     "left_node": 1, "right_direction": 1, "left_direction": -1, "firmware": "0.6",
...     "vel_per_u": 1.0, "watchdog_timeout": 0.1}, source="chair.toml")
>>> s.bitrate, s.gear_ratio
(250000, 1.0)
"""

from __future__ import annotations

import enum
import math
import statistics
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, TypeVar

from chairpilot.runtime.clock import WALL_TIME, DeviceClock
from chairpilot.runtime.errors import ChairpilotWarning, ModelError
from chairpilot.runtime.setpoints import SetpointMap

from .base import Command, DeviceContext, Measurement
from .errors import HardwareError, ProtocolError
from . import odrive_protocol as op

__all__ = ["OdriveSettings", "OdriveChair", "OdriveState", "OdriveStats", "OdriveNotice",
           "DEFAULT_BITRATE", "DEFAULT_HEARTBEAT_TIMEOUT"]

DEFAULT_BITRATE = 250000  # [bit/s] the ODrive's factory CAN bitrate
DEFAULT_HEARTBEAT_TIMEOUT = 0.35  # [s] 3.5 x the factory heartbeat period (100 ms)
#: [wheel turn/s] a wheel at rest: about 5 mm/s of rim for a 0.32 m wheel (deactivate waits for
#: it on both axes before IDLE, SAFETY S13/S18)
REST_WHEEL_TURNS_S = 0.005
_REST_ESTIMATES = 3  # consecutive fresh estimates of each axis at rest before IDLE
DEFAULT_STOP_TIMEOUT_S = 5.0  # [s] longest wait for rest before IDLE (a 2 m/s chair at 0.5 m/s^2)
_SECTION = "backend.odrive"
_SILENT_PERIODS = 5  # no encoder estimate from an axis for this many periods T: device gone


class OdriveNotice(ChairpilotWarning):
    """Something about the ODrive that could not be verified (one line)."""


# ------------------------------------------------------------------------------ settings


def _bad(source: str, key: str, value: object, want: str) -> ModelError:
    return ModelError(f"{source}: [{_SECTION}] {key} = {value!r}: {want}")


def _number(sec: Mapping, key: str, source: str, *, default: float | None = None,
            positive: bool = True, maximum: float | None = None) -> float | None:
    if key not in sec:
        return default
    v = sec[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise _bad(source, key, v, "must be a finite number")
    if positive and v <= 0:
        raise _bad(source, key, v, "must be positive")
    if maximum is not None and v > maximum:
        raise _bad(source, key, v, f"must be at most {maximum:g}")
    return float(v)


def _integer(sec: Mapping, key: str, source: str, lo: int, hi: int, *,
             default: int | None = None) -> int | None:
    if key not in sec:
        return default
    v = sec[key]
    if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
        raise _bad(source, key, v, f"must be an integer in {lo}..{hi}")
    return v


def _text(sec: Mapping, key: str, source: str) -> str:
    v = sec.get(key)
    if isinstance(v, int) and not isinstance(v, bool) and key == "channel":
        return str(v)
    if not isinstance(v, str) or not v.strip():
        raise _bad(source, key, v, "must be a non-empty string (python-can's name)")
    return v


_T = TypeVar("_T")


def _present(value: _T | None) -> _T:
    """A required (or defaulted) value: presence was checked before."""
    assert value is not None
    return value


def _direction(sec: Mapping, key: str, source: str) -> int:
    v = sec.get(key)
    if isinstance(v, bool) or v not in (1, -1):
        raise _bad(source, key, v, "must be +1 or -1 (-1 for a mirrored motor)")
    return int(v)


_KEYS = ("interface", "channel", "bitrate", "right_node", "left_node", "gear_ratio",
         "right_direction", "left_direction", "firmware", "vel_per_u", "watchdog_timeout",
         "heartbeat_timeout", "watchdog_endpoint", "enable_watchdog_endpoint", "vel_limit")
_REQUIRED = ("interface", "channel", "right_node", "left_node", "right_direction",
             "left_direction", "firmware", "vel_per_u")


@dataclass(frozen=True)
class OdriveSettings:
    """The ``[backend.odrive]`` section of a model file.

    Attributes
    ----------
    interface, channel : str
        python-can's interface (``socketcan``, ``slcan``, ``virtual``, ...) and channel
        (``can0``, ``/dev/ttyACM0``, ...).
    bitrate : int
        [bit/s], default 250000 (the ODrive's factory setting).
    right_node, left_node : int
        CANSimple node ids (0..63) of the right and left wheel's axes.
    gear_ratio : float
        motor turns per wheel turn (1 for hub motors).
    right_direction, left_direction : int
        +1, or -1 where a positive motor turn drives that wheel backwards (mirrored motor).
    firmware : str
        "0.5" or "0.6" (heartbeat layout, error codes, what feeds the watchdog).
    vel_per_u : float
        [wheel turn/s per unit of u]: wheel speeds = vel_per_u (u1 + u2), vel_per_u (u1 - u2).
    watchdog_timeout : float or None
        [s] the axes' ``config.watchdog_timeout`` as configured on the ODrive, declared by the
        user where it cannot be read back over CAN (always on 0.5).
    heartbeat_timeout : float
        [s] a heartbeat missing this long stops the chair (default 0.35).
    watchdog_endpoint, enable_watchdog_endpoint : int or None
        0.6 only: the endpoint ids of ``axis0.config.watchdog_timeout`` and
        ``axis0.config.enable_watchdog`` in the firmware's ``flat_endpoints.json``; when given,
        the watchdog is read back through SDO instead of trusting the declaration.
    vel_limit : float or None
        [motor turn/s] the axes' ``controller.config.vel_limit`` as configured on the ODrive:
        no set-point asks for more (S12); None: only the chair's ``wheel_speed_max`` limits.
    source : str
        where the settings came from (for messages).
    """

    interface: str
    channel: str
    right_node: int
    left_node: int
    right_direction: int
    left_direction: int
    firmware: str
    vel_per_u: float
    bitrate: int = DEFAULT_BITRATE
    gear_ratio: float = 1.0
    watchdog_timeout: float | None = None
    heartbeat_timeout: float = DEFAULT_HEARTBEAT_TIMEOUT
    watchdog_endpoint: int | None = None
    enable_watchdog_endpoint: int | None = None
    vel_limit: float | None = None
    source: str = field(default="[backend.odrive]", compare=False)

    @property
    def can_read_watchdog(self) -> bool:
        return self.firmware == "0.6" and self.watchdog_endpoint is not None

    @classmethod
    def from_section(cls, section: Mapping, *, source: str) -> "OdriveSettings":
        """Validate a ``[backend.odrive]`` table; every bad or unknown key is refused.

        Raises
        ------
        chairpilot.runtime.errors.ModelError
            naming ``source``, the key and the value.
        """
        if not isinstance(section, Mapping):
            raise ModelError(f"{source}: [{_SECTION}] must be a table, got {section!r}")
        unknown = sorted(set(section) - set(_KEYS))
        if unknown:
            raise ModelError(f"{source}: [{_SECTION}] unknown key {unknown[0]!r} (known: "
                             f"{', '.join(_KEYS)})")
        missing = [k for k in _REQUIRED if k not in section]
        if missing:
            raise ModelError(f"{source}: [{_SECTION}] {missing[0]} is missing")
        fw = section["firmware"]
        if fw not in op.FIRMWARES:
            raise _bad(source, "firmware", fw, 'must be "0.5" or "0.6" (a string)')
        right = _present(_integer(section, "right_node", source, 0, op.MAX_NODE))
        left = _present(_integer(section, "left_node", source, 0, op.MAX_NODE))
        if right == left:
            raise _bad(source, "left_node", left, "must differ from right_node")
        s = cls(interface=_text(section, "interface", source),
                channel=_text(section, "channel", source),
                right_node=right, left_node=left,
                right_direction=_direction(section, "right_direction", source),
                left_direction=_direction(section, "left_direction", source),
                firmware=fw, vel_per_u=_present(_number(section, "vel_per_u", source)),
                bitrate=_present(_integer(section, "bitrate", source, 1000, 1_000_000,
                                          default=DEFAULT_BITRATE)),
                gear_ratio=_present(_number(section, "gear_ratio", source, default=1.0)),
                watchdog_timeout=_number(section, "watchdog_timeout", source, positive=False),
                heartbeat_timeout=_present(_number(section, "heartbeat_timeout", source,
                                                   default=DEFAULT_HEARTBEAT_TIMEOUT,
                                                   maximum=1.0)),
                watchdog_endpoint=_integer(section, "watchdog_endpoint", source, 1, 0xFFFF),
                enable_watchdog_endpoint=_integer(section, "enable_watchdog_endpoint", source,
                                                  1, 0xFFFF),
                vel_limit=_number(section, "vel_limit", source),
                source=source)
        return s._checked()

    def _checked(self) -> "OdriveSettings":
        src = self.source
        eps = (self.watchdog_endpoint, self.enable_watchdog_endpoint)
        if any(e is not None for e in eps) and self.firmware != "0.6":
            key = "watchdog_endpoint" if eps[0] is not None else "enable_watchdog_endpoint"
            raise _bad(src, key, eps[0] if eps[0] is not None else eps[1],
                       "the watchdog can be read back only on firmware 0.6")
        if (eps[0] is None) != (eps[1] is None):
            raise ModelError(f"{src}: [{_SECTION}] watchdog_endpoint and "
                             "enable_watchdog_endpoint must be given together")
        if self.watchdog_timeout is None and not self.can_read_watchdog:
            raise ModelError(f"{src}: [{_SECTION}] watchdog_timeout is missing: the ODrive's "
                             f"command watchdog cannot be read back over CAN on firmware "
                             f"{self.firmware} without the SDO endpoint ids; declare the "
                             "axes' config.watchdog_timeout [s]")
        if self.watchdog_timeout is not None and self.watchdog_timeout <= 0:
            raise _bad(src, "watchdog_timeout", self.watchdog_timeout,
                       "a disabled watchdog is refused (SAFETY H5): enable it on the ODrive "
                       "and declare its timeout [s]")
        return self


# ------------------------------------------------------------------------------ backend


class OdriveState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True)
class OdriveStats:
    """Counters of an :class:`OdriveChair` (a snapshot)."""

    frames: int = 0  # frames received from the bus
    heartbeats: int = 0
    estimates: int = 0
    bad_frames: int = 0  # frames of our nodes that could not be decoded (counted, ignored)
    sent: int = 0
    send_errors: int = 0
    refused_commands: int = 0  # non-finite commands replaced by zero set-points
    clear_errors: int = 0  # Clear_Errors sent (a watchdog error left from before)
    device_faults: int = 0  # axis errors, axes out of closed loop, silent axes while ACTIVE
    disconnects: int = 0  # bus failures (send/receive raised)
    idle_while_moving: int = 0  # IDLE sent after stop_timeout_s with a wheel still turning

    # the names the run's report reads for every backend
    @property
    def encoder_frames(self) -> int:
        return self.estimates

    @property
    def device_trips(self) -> int:
        return self.device_faults

    @property
    def lost_frames(self) -> int:
        return 0  # CANSimple frames carry no sequence number


@dataclass
class _Axis:
    name: str
    node: int
    direction: int
    heartbeat: op.Heartbeat | None = None
    heartbeat_t: float | None = None  # [s, on the clock] of the last heartbeat
    pos: float | None = None  # [motor turn]
    vel: float | None = None  # [motor turn/s]
    fresh: bool = False  # an estimate arrived since the last read
    estimate_t: float | None = None  # [s, on the clock] of the last estimate
    estimate_stamp: float = 0.0  # [s] the last estimate's time stamp (:meth:`OdriveChair._stamp`)
    stamps: list[float] = field(default_factory=list)  # estimate times during configure
    sent: float = 0.0  # the last Input_Vel sent [motor turn/s]


class OdriveChair(DeviceContext):
    """Two ODrive axes over CANSimple as a :class:`chairpilot.hw_io.base.Backend`.

    Parameters
    ----------
    settings : OdriveSettings
    ts : float
        loop period T [s].
    ticks_per_rev, counter_bits : int
        the odometry's encoder: ticks per WHEEL revolution and counter width.
    bus : python-can BusABC, optional
        a bus to use instead of opening ``can.Bus(interface, channel, bitrate)``; it is shut
        down like an own one (close, refusal).
    read_timeout_s : float, optional
        longest wait in :meth:`read` [s]; default T/2, at most T.
    handshake_timeout_s : float
        longest wait for heartbeats and state changes in configure/activate [s].
    stop_timeout_s : float
        longest wait in :meth:`deactivate` for both wheels to come to rest before IDLE [s].
    clock : DeviceClock, optional
        the time every time-out and heartbeat / estimate age is kept on (default the
        monotonic wall clock; a lock-step emulator's:
        :meth:`chairpilot.runtime.clock.SimClock.device_time`).
    """

    def __init__(self, settings: OdriveSettings, *, ts: float, ticks_per_rev: int,
                 counter_bits: int, bus: Any = None, read_timeout_s: float | None = None,
                 handshake_timeout_s: float = 1.0,
                 stop_timeout_s: float = DEFAULT_STOP_TIMEOUT_S,
                 clock: DeviceClock = WALL_TIME) -> None:
        if not isinstance(settings, OdriveSettings):
            raise HardwareError(f"OdriveChair needs OdriveSettings, got {settings!r}")
        if not (isinstance(ts, (int, float)) and math.isfinite(ts) and 0 < ts <= 1):
            raise HardwareError(f"ODrive: ts must be in (0, 1] s, got {ts!r}")
        rt = 0.5 * ts if read_timeout_s is None else read_timeout_s
        if not (isinstance(rt, (int, float)) and 0 <= rt <= ts):
            raise HardwareError(f"ODrive: read_timeout_s must be in [0, T = {ts:g}] s, "
                                f"got {rt!r}")
        if not (isinstance(ticks_per_rev, int) and ticks_per_rev > 0):
            raise HardwareError(f"ODrive: ticks_per_rev must be a positive integer, "
                                f"got {ticks_per_rev!r}")
        if counter_bits not in (16, 32):
            raise HardwareError(f"ODrive: counter_bits must be 16 or 32, got {counter_bits!r}")
        self.settings = settings
        self.clock = clock
        self.ts = float(ts)
        self.ticks_per_rev = ticks_per_rev
        self.counter_bits = counter_bits
        self.read_timeout_s = float(rt)
        self.handshake_timeout_s = float(handshake_timeout_s)
        self.stop_timeout_s = float(stop_timeout_s)
        self.state = OdriveState.UNCONFIGURED
        self.fault: str | None = None  # one line: the device fault that stopped the chair
        self.fault_t: float | None = None  # loop time [s] of the read that saw it
        self.fault_code = 0  # the axis error code of that fault (0: a silent axis, a state
        # change or a lost bus: no code)
        self.disconnect_reason: str | None = None
        self.disconnect_t: float | None = None  # loop time [s] of the I/O that lost the bus
        self.trip_t: float | None = None  # loop time [s] of the first device fault (not the bus)
        self.watchdog_s: float | None = None  # the watchdog timeout in force [s]
        self.watchdog_verified = False  # read back from the device (True) or declared
        self.notices: list[str] = []
        self.stream_period_s: float | None = None  # measured encoder-estimate period [s]
        self.idle_wheel_speed: float | None = None  # [wheel turn/s] when IDLE was last sent
        self.disarmed = False  # an axis reported an error or left closed loop (until configure)
        self._given_bus = bus
        self._bus: Any = None
        self._io_t: float | None = None
        self._counts = {k: 0 for k in OdriveStats.__dataclass_fields__}
        self._seq = 0
        self._last = Measurement(0.0, 0, 0, 0, valid=False)
        self._axes = (_Axis("right", settings.right_node, settings.right_direction),
                      _Axis("left", settings.left_node, settings.left_direction))
        self._by_node = {a.node: a for a in self._axes}
        self._sdo: dict[int, op.SdoReply] = {}

    # ------------------------------------------------------------------ public API

    @property
    def stats(self) -> OdriveStats:
        return OdriveStats(**self._counts)

    @property
    def connected(self) -> bool:
        return self._bus is not None

    @property
    def fault_reason(self) -> str | None:
        """The one line of the fault that stopped the chair (None: none)."""
        return self.fault

    @property
    def note(self) -> str | None:
        """What could not be verified at start-up (one line), or None."""
        return " ".join(self.notices) or None

    @property
    def watchdog_ms(self) -> float | None:
        return None if self.watchdog_s is None else 1000.0 * self.watchdog_s

    def axis_status(self) -> dict[str, tuple[int, int] | None]:
        """{"right"|"left": (axis_state, axis_error) of the last heartbeat, or None}."""
        return {a.name: None if a.heartbeat is None else
                (a.heartbeat.axis_state, a.heartbeat.axis_error) for a in self._axes}

    def configure(self) -> None:
        """Open the bus, check both axes are ready and the watchdog; end in INACTIVE.

        Raises
        ------
        HardwareError
            one line naming the axis/node and the reason (python-can missing, the bus cannot be
            opened, no heartbeat, an axis error or a busy axis (H7), an encoder stream slower
            than T, a watchdog disabled or out of range (H5)); the bus is shut down.
        """
        if self.state is OdriveState.ACTIVE:
            self.deactivate()  # never drop a driving chair: stop it first
        self._shutdown()
        self._bus = self._open_bus()
        self.fault = self.fault_t = self.disconnect_reason = None
        self.disconnect_t = self.trip_t = None
        self.disarmed = False
        self.fault_code = 0
        self.notices = []
        try:
            self._wait_ready()
            self._clear_leftover_watchdog()
            self._check_axes_ready()
            self._check_stream_period()
            self._check_watchdog()
            for a in self._axes:
                self._send(op.encode_set_input_vel(a.node, 0.0))
                if a.heartbeat is not None and a.heartbeat.axis_state != op.AxisState.IDLE:
                    self._send(op.encode_set_axis_state(a.node, op.AxisState.IDLE))
        except HardwareError:
            self._shutdown()
            self.state = OdriveState.UNCONFIGURED
            raise
        self._check_connected("configure")
        self.state = OdriveState.INACTIVE

    def activate(self) -> None:
        """VELOCITY_CONTROL, zero set-points, CLOSED_LOOP_CONTROL on both axes; -> ACTIVE.

        Raises
        ------
        HardwareError
            before configure(), after a device fault or a lost bus (configure() checks the
            axes again), or when an axis reports an error or does not enter closed-loop
            control within ``handshake_timeout_s`` (both axes are then set IDLE).
        """
        if self.state is OdriveState.ACTIVE and self.fault is None:
            return
        if self.state is OdriveState.DISCONNECTED:
            raise HardwareError(f"{self._where()}: bus lost ({self.disconnect_reason}); "
                                "configure() reconnects into INACTIVE")
        if self.state not in (OdriveState.INACTIVE, OdriveState.ACTIVE):
            raise HardwareError(f"{self._where()}: activate() before configure()")
        if self.fault is not None:  # no restart into motion (S6): the axes are checked again
            raise HardwareError(f"{self.fault.removesuffix('; stopping the chair')}; "
                                "configure() checks the axes again before a new activation")
        for a in self._axes:
            self._send(op.encode_set_controller_mode(a.node, op.ControlMode.VELOCITY_CONTROL,
                                                     op.InputMode.PASSTHROUGH))
            self._send(op.encode_set_input_vel(a.node, 0.0))
            a.sent = 0.0
        for a in self._axes:
            self._send(op.encode_set_axis_state(a.node, op.AxisState.CLOSED_LOOP_CONTROL))
        try:
            self._wait_closed_loop()
        except HardwareError:
            self._idle_now()
            raise
        self._check_connected("activate")
        for a in self._axes:
            a.fresh = a.pos is not None
        self.state = OdriveState.ACTIVE

    def read(self, t: float, dt: float) -> Measurement:
        """The newest encoder estimates of both axes (``valid=False`` unless both are fresh)."""
        self._io_t = t
        if self._bus is None:
            return self._invalid()
        deadline = self.clock.now() + self.read_timeout_s
        while True:
            self._pump(0.0)
            if all(a.fresh for a in self._axes) or self._bus is None:
                break
            left = deadline - self.clock.now()
            if left <= 0:
                break
            self._pump(left, first_only=True)
        if self.state is OdriveState.ACTIVE:
            self._watch_axes(t)
        ok = (all(a.fresh for a in self._axes) and self.fault is None and self._bus is not None
              and self.state in (OdriveState.INACTIVE, OdriveState.ACTIVE))
        if not ok:
            return self._invalid()
        for a in self._axes:
            a.fresh = False
        self._seq += 1
        r, left_ax = self._axes
        stamp = max(r.estimate_stamp, left_ax.estimate_stamp)  # the newest estimates' time
        self._last = Measurement(stamp, self._ticks(r), self._ticks(left_ax), self._seq)
        return self._last

    def write(self, t: float, dt: float, command: Command) -> None:
        """Send Set_Input_Vel to both axes (zero unless ACTIVE and enabled)."""
        self._io_t = t
        if self._bus is None:
            return
        n_r = n_l = 0.0
        if self.state is OdriveState.ACTIVE and bool(command.enable):
            try:
                u1, u2 = float(command.u1), float(command.u2)
            except (TypeError, ValueError):
                u1 = u2 = math.nan
            if math.isfinite(u1) and math.isfinite(u2):
                k = self.settings.vel_per_u
                n_r, n_l = k * (u1 + u2), k * (u1 - u2)
            else:
                self._counts["refused_commands"] += 1
        for a, n in zip(self._axes, (n_r, n_l)):
            vel = a.direction * self.settings.gear_ratio * n
            if self.disarmed:  # S12: an errored / disarmed axis keeps input_vel: only zeros
                vel = 0.0
            elif self.fault is not None:
                vel = _never_increasing(vel, a.sent)
            try:
                frame = op.encode_set_input_vel(a.node, vel)
            except ProtocolError:  # beyond float32: never sent
                self._counts["refused_commands"] += 1
                vel, frame = 0.0, op.encode_set_input_vel(a.node, 0.0)
            self._send(frame)
            a.sent = vel

    def setpoint_map(self, geometry: Any, limits: Any) -> SetpointMap:
        """The rim speeds a command (u1, u2) asks of the wheels and their limit (S12).

        ``geometry``: the wheel diameters [m]; ``limits``: the chair's ``wheel_speed_max``
        [m/s]; the axes' ``vel_limit`` [motor turn/s], when declared, limits as well.
        """
        s = self.settings
        k_r = math.pi * float(geometry.d_right) * s.vel_per_u  # [m/s per unit of u]
        k_l = math.pi * float(geometry.d_left) * s.vel_per_u
        limit = float(limits.wheel_speed_max)
        source = f"{s.source} [{_SECTION}] vel_per_u"
        if s.vel_limit is not None:
            wheel = s.vel_limit / s.gear_ratio  # [wheel turn/s]
            limit = min(limit, wheel * math.pi * min(float(geometry.d_right),
                                                     float(geometry.d_left)))
            source += " and vel_limit"
        return SetpointMap(rim=((k_r, k_r), (k_l, -k_l)), limit_mps=limit, source=source)

    def deactivate(self) -> None:
        """Zero set-points, wait for rest (at most ``stop_timeout_s``), then IDLE. Never raises."""
        try:
            if self._bus is not None:
                self._stop_then_idle()
        except Exception:  # never raise from a stop path
            pass
        if self.state is OdriveState.ACTIVE:
            self.state = OdriveState.INACTIVE

    def close(self) -> None:
        """Deactivate and shut the bus down (-> UNCONFIGURED). Never raises."""
        self.deactivate()
        self._shutdown()
        if self.state is not OdriveState.DISCONNECTED:
            self.state = OdriveState.UNCONFIGURED

    # ------------------------------------------------------------------ configure steps

    def _where(self) -> str:
        s = self.settings
        return f"ODrive on {s.interface} {s.channel}"

    def _ax(self, a: _Axis) -> str:
        return f"{a.name} axis (node {a.node})"

    def _open_bus(self) -> Any:
        if self._given_bus is not None:
            bus, self._given_bus = self._given_bus, None
            return bus
        s = self.settings
        try:
            import can  # python-can, only for this backend
        except ImportError:
            raise HardwareError(f"{self._where()}: python-can is not installed "
                                "(pip install 'chairpilot[hw]')") from None
        try:
            return can.Bus(interface=s.interface, channel=s.channel, bitrate=s.bitrate)
        except Exception as exc:  # python-can raises CanError, OSError, ValueError, ImportError
            raise HardwareError(f"cannot open CAN bus {s.interface} {s.channel} at "
                                f"{s.bitrate} bit/s: {_reason(exc)}") from None

    def _wait_ready(self) -> None:
        """Heartbeats of both axes and a few encoder estimates of each (the stream period)."""
        for a in self._axes:
            a.heartbeat = a.heartbeat_t = a.pos = None
            a.stamps = []
        end = self.clock.now() + self.handshake_timeout_s
        want = 6
        while self.clock.now() < end and self._bus is not None:
            self._pump(min(0.02, max(0.0, end - self.clock.now())), record=True)
            if all(a.heartbeat is not None and len(a.stamps) >= want for a in self._axes):
                return
        self._check_connected("configure")
        for a in self._axes:
            if a.heartbeat is None:
                raise HardwareError(f"{self._where()}: no heartbeat from the {self._ax(a)} "
                                    f"within {self.handshake_timeout_s:g} s (is it powered, on "
                                    f"this bus, at {self.settings.bitrate} bit/s?)")
        for a in self._axes:
            if len(a.stamps) < 2:
                raise HardwareError(f"{self._where()}: the {self._ax(a)} sends no encoder "
                                    f"estimates (set its config.can.encoder_rate_ms to at most "
                                    f"{1000 * self.ts:g} ms)")

    def _clear_leftover_watchdog(self) -> None:
        """A WATCHDOG_TIMER_EXPIRED alone, left from before: Clear_Errors once, then recheck."""
        fw = self.settings.firmware
        wd = op.WATCHDOG_EXPIRED[fw]
        stale = [a for a in self._axes if a.heartbeat is not None
                 and a.heartbeat.axis_error == wd]
        if not stale:
            return
        for a in stale:
            self._send(op.encode_clear_errors(a.node, fw))
            self._counts["clear_errors"] += 1
            a.heartbeat = None
        end = self.clock.now() + self.handshake_timeout_s
        while self.clock.now() < end and self._bus is not None:
            self._pump(0.02)
            # a heartbeat already on its way may still show the old error: wait for a newer one
            if all(a.heartbeat is not None and a.heartbeat.axis_error != wd for a in stale):
                return
        self._check_connected("configure")
        for a in stale:
            if a.heartbeat is None:
                raise HardwareError(f"{self._where()}: no heartbeat from the {self._ax(a)} "
                                    "after Clear_Errors")
            if a.heartbeat.axis_error == wd:
                raise HardwareError(f"{self._where()}: the {self._ax(a)} still reports error "
                                    f"{op.error_names(wd, fw)} after Clear_Errors; refusing "
                                    "to start (SAFETY H7)")

    def _check_axes_ready(self) -> None:
        fw = self.settings.firmware
        for a in self._axes:
            hb = a.heartbeat
            assert hb is not None
            problem = _heartbeat_problem(hb, fw)
            if problem:
                raise HardwareError(f"{self._where()}: the {self._ax(a)} reports {problem}; "
                                    "refusing to start (SAFETY H7; clear the cause with "
                                    "odrivetool)")
            if hb.axis_state not in (op.AxisState.IDLE, op.AxisState.CLOSED_LOOP_CONTROL):
                raise HardwareError(f"{self._where()}: the {self._ax(a)} is busy in state "
                                    f"{op.state_name(hb.axis_state)}; refusing to start until "
                                    "it is IDLE (SAFETY H7)")

    def _check_stream_period(self) -> None:
        periods = []
        for a in self._axes:
            st = a.stamps  # the median interval: one late frame does not make a stream slow
            p = statistics.median(y - x for x, y in zip(st, st[1:]))
            periods.append(p)
            if p > 1.2 * self.ts:
                raise HardwareError(f"{self._where()}: the {self._ax(a)} sends encoder "
                                    f"estimates every {1000 * p:.0f} ms, but the design's "
                                    f"period is {1000 * self.ts:g} ms; refusing to start (set "
                                    f"config.can.encoder_rate_ms to at most {1000 * self.ts:g};"
                                    " SAFETY H7)")
        self.stream_period_s = max(periods)

    def _check_watchdog(self) -> None:
        s = self.settings
        if s.can_read_watchdog:
            wd = self._read_watchdog()
            if s.watchdog_timeout is not None and abs(wd - s.watchdog_timeout) > 5e-4:
                raise HardwareError(f"{self._where()}: the axes' watchdog reads back "
                                    f"{wd:g} s, but {s.source} declares watchdog_timeout = "
                                    f"{s.watchdog_timeout:g} s; refusing to start")
            self.watchdog_verified = True
        else:
            wd = _present(s.watchdog_timeout)  # required by the settings when not readable
            note = (f"{self._where()}: the axes' command watchdog cannot be read back over CAN "
                    f"on firmware {s.firmware}; using the declared watchdog_timeout = {wd:g} s "
                    f"from {s.source} (not verified: check it with odrivetool)")
            self.notices.append(note)
            warnings.warn(note, OdriveNotice, stacklevel=3)
        self.watchdog_s = wd
        if wd > 5 * self.ts + 1e-9:
            raise HardwareError(f"{self._where()}: the axes' command watchdog is {wd:g} s, "
                                f"more than the allowed {5 * self.ts:g} s (5 periods, SAFETY "
                                "H5)")
        if wd < 2 * self.ts - 1e-9:
            raise HardwareError(f"{self._where()}: the axes' command watchdog is {wd:g} s, "
                                f"shorter than two periods ({2 * self.ts:g} s); it would trip "
                                "between set-points")

    def _read_watchdog(self) -> float:
        s = self.settings
        timeouts = []
        for a in self._axes:
            # the endpoint ids are axis0's; axis1's follow the firmware's own numbering, so
            # each ODrive answers for the axis its node is (one axis per node)
            enabled = self._sdo_read(a, _present(s.enable_watchdog_endpoint))
            timeout = self._sdo_read(a, _present(s.watchdog_endpoint))
            if not enabled.value[0] & 1:
                raise HardwareError(f"{self._where()}: the {self._ax(a)} reports its command "
                                    "watchdog disabled (config.enable_watchdog = False); "
                                    "refusing to drive without it (SAFETY H5)")
            value = timeout.as_float()
            if not math.isfinite(value) or value <= 0:
                raise HardwareError(f"{self._where()}: the {self._ax(a)} reports watchdog "
                                    f"timeout {value!r} s (disabled); refusing (SAFETY H5)")
            timeouts.append(value)
        return max(timeouts)

    def _sdo_read(self, a: _Axis, endpoint: int) -> op.SdoReply:
        self._sdo.pop(a.node, None)
        end = self.clock.now() + self.handshake_timeout_s
        while True:
            self._send(op.encode_sdo_read(a.node, endpoint))
            resend = min(end, self.clock.now() + 0.1)
            while self.clock.now() < resend and self._bus is not None:
                self._pump(0.01)
                reply = self._sdo.get(a.node)
                if reply is not None and reply.endpoint_id == endpoint:
                    return reply
            self._check_connected("configure")
            if self.clock.now() >= end:
                raise HardwareError(f"{self._where()}: no SDO answer from the {self._ax(a)} "
                                    f"for endpoint {endpoint} within "
                                    f"{self.handshake_timeout_s:g} s (check watchdog_endpoint "
                                    "/ enable_watchdog_endpoint against the firmware's "
                                    "flat_endpoints.json)")

    def _wait_closed_loop(self) -> None:
        fw = self.settings.firmware
        for a in self._axes:
            a.heartbeat = None
        end = self.clock.now() + self.handshake_timeout_s
        next_feed = self.clock.now() + self.ts
        while self._bus is not None:
            self._pump(0.005)
            for a in self._axes:
                hb = a.heartbeat
                problem = None if hb is None else _heartbeat_problem(hb, fw)
                if problem:
                    raise HardwareError(f"{self._where()}: the {self._ax(a)} reports {problem} "
                                        "on entering closed-loop control; refusing to start "
                                        "(SAFETY H7)")
            if all(a.heartbeat is not None
                   and a.heartbeat.axis_state == op.AxisState.CLOSED_LOOP_CONTROL
                   for a in self._axes):
                return
            now = self.clock.now()
            if now >= end:
                break
            if now >= next_feed:  # zero set-points keep the watchdog of an armed axis fed
                next_feed = now + self.ts
                for a in self._axes:
                    self._send(op.encode_set_input_vel(a.node, 0.0))
        self._check_connected("activate")
        for a in self._axes:
            st = "no heartbeat" if a.heartbeat is None else op.state_name(a.heartbeat.axis_state)
            if a.heartbeat is None or a.heartbeat.axis_state != op.AxisState.CLOSED_LOOP_CONTROL:
                raise HardwareError(f"{self._where()}: the {self._ax(a)} did not enter "
                                    f"CLOSED_LOOP_CONTROL within {self.handshake_timeout_s:g} s "
                                    f"(state: {st}); refusing to start")

    def _check_connected(self, what: str) -> None:
        if self._bus is None:
            raise HardwareError(f"{self._where()}: the bus failed during {what}: "
                                f"{self.disconnect_reason}")

    # ------------------------------------------------------------------ running

    def _watch_axes(self, t: float) -> None:
        """ACTIVE: any axis error, an axis out of closed loop, a heartbeat gone -> fault."""
        if self.fault is not None:
            return
        fw = self.settings.firmware
        now = self.clock.now()
        for a in self._axes:
            hb = a.heartbeat
            problem = None if hb is None else _heartbeat_problem(hb, fw)
            if hb is not None and problem:
                self.disarmed = True
                self._set_fault(t, hb.axis_error, f"the {self._ax(a)} reports {problem}")
            elif hb is not None and hb.axis_state != op.AxisState.CLOSED_LOOP_CONTROL:
                self.disarmed = True
                self._set_fault(t, 0, f"the {self._ax(a)} left closed-loop control (state "
                                f"{op.state_name(hb.axis_state)})")
            elif a.estimate_t is None or now - a.estimate_t > _SILENT_PERIODS * self.ts:
                age = math.inf if a.estimate_t is None else now - a.estimate_t
                self._set_fault(t, 0, f"no encoder estimates from the {self._ax(a)} for "
                                f"{age:.2f} s (more than {_SILENT_PERIODS} periods: device gone?)")
            elif a.heartbeat_t is None or now - a.heartbeat_t > self.settings.heartbeat_timeout:
                age = math.inf if a.heartbeat_t is None else now - a.heartbeat_t
                self._set_fault(t, 0, f"no heartbeat from the {self._ax(a)} for {age:.2f} s "
                                f"(more than {self.settings.heartbeat_timeout:g} s)")
            if self.fault is not None:
                return

    def _set_fault(self, t: float, code: int, what: str) -> None:
        self.fault = f"{self._where()}: {what}; stopping the chair"
        self.fault_t = self.trip_t = t
        self.fault_code = code
        self._counts["device_faults"] += 1

    def _invalid(self) -> Measurement:
        last = self._last
        return Measurement(last.t, last.ticks_right, last.ticks_left, last.seq, valid=False)

    def _ticks(self, a: _Axis) -> int:
        wheel_turns = a.direction * _present(a.pos) / self.settings.gear_ratio
        return math.floor(wheel_turns * self.ticks_per_rev) % (1 << self.counter_bits)

    def _stop_then_idle(self) -> None:
        """Zero set-points every T until both axes' fresh estimates say rest, then IDLE."""
        for a in self._axes:
            self._send(op.encode_set_input_vel(a.node, 0.0))
            a.sent = 0.0
        if self.state is OdriveState.ACTIVE:
            if not self._wait_rest():
                self._counts["idle_while_moving"] += 1
                speed = self.idle_wheel_speed
                note = (f"{self._where()}: the wheels still turned ({speed:.3f} wheel turn/s) "
                        f"after {self.stop_timeout_s:g} s of zero set-points; IDLE sent anyway"
                        if speed is not None and math.isfinite(speed) else
                        f"{self._where()}: no encoder estimates confirmed rest within "
                        f"{self.stop_timeout_s:g} s of zero set-points; IDLE sent anyway")
                self.notices.append(note)
        self._idle_now()

    def _wheel_speed(self, a: _Axis) -> float:
        """|wheel speed| [wheel turn/s] of an axis' last estimate (inf: none yet)."""
        return math.inf if a.vel is None else abs(a.vel) / self.settings.gear_ratio

    def _wait_rest(self) -> bool:
        """Keep feeding zero set-points (every T) until :data:`_REST_ESTIMATES` consecutive
        fresh estimates of each axis are at rest; False after ``stop_timeout_s``."""
        at_rest = {a.node: 0 for a in self._axes}
        for a in self._axes:
            a.fresh = False  # only estimates that arrive after the zero set-points count
        now = self.clock.now()
        end, next_feed = now + self.stop_timeout_s, now + self.ts
        while self._bus is not None:
            self._pump(max(0.0, min(next_feed, end) - self.clock.now()), first_only=True)
            for a in self._axes:
                if a.fresh:
                    a.fresh = False
                    rest = self._wheel_speed(a) < REST_WHEEL_TURNS_S
                    at_rest[a.node] = at_rest[a.node] + 1 if rest else 0
            self.idle_wheel_speed = max(self._wheel_speed(a) for a in self._axes)
            if all(n >= _REST_ESTIMATES for n in at_rest.values()):
                return True
            now = self.clock.now()
            if now >= end:
                return False
            if now >= next_feed:  # keep the watchdog fed while the wheels come to rest
                next_feed = now + self.ts
                for a in self._axes:
                    self._send(op.encode_set_input_vel(a.node, 0.0))
        return False

    def _idle_now(self) -> None:
        for a in self._axes:
            self._send(op.encode_set_input_vel(a.node, 0.0))
        for a in self._axes:
            self._send(op.encode_set_axis_state(a.node, op.AxisState.IDLE))

    # ------------------------------------------------------------------ bus I/O

    def _pump(self, timeout: float, *, record: bool = False, first_only: bool = False) -> None:
        """Receive and handle frames: all that are waiting, the first one waiting at most
        ``timeout`` [s] (``first_only``: return after one frame of our nodes)."""
        wait = max(0.0, timeout)
        while self._bus is not None:
            bus = self._bus
            try:
                msg = self.clock.wait(lambda seconds: bus.recv(timeout=seconds), wait)
            except Exception as exc:  # python-can raises CanOperationError etc. on loss
                self._lost(f"receive failed: {_reason(exc)}")
                return
            if msg is None:
                return
            wait = 0.0
            if self._handle(msg, record) and first_only:
                return

    def _handle(self, msg: Any, record: bool) -> bool:
        if getattr(msg, "is_extended_id", False) or getattr(msg, "is_error_frame", False):
            return False
        node, cmd = op.split_id(int(msg.arbitration_id))
        a = self._by_node.get(node)
        if a is None or getattr(msg, "is_remote_frame", False):
            return False
        self._counts["frames"] += 1
        try:
            if cmd == op.Cmd.HEARTBEAT:
                a.heartbeat = op.decode_heartbeat(bytes(msg.data), self.settings.firmware)
                a.heartbeat_t = self.clock.now()
                self._counts["heartbeats"] += 1
            elif cmd == op.Cmd.GET_ENCODER_ESTIMATES:
                self._estimate(a, op.decode_encoder_estimates(bytes(msg.data)), msg, record)
            elif cmd == op.Cmd.TX_SDO and self.settings.firmware == "0.6":
                self._sdo[a.node] = op.decode_sdo_reply(bytes(msg.data))
            else:
                return False
        except ProtocolError:
            self._counts["bad_frames"] += 1
            return False
        return True

    def _estimate(self, a: _Axis, est: op.EncoderEstimates, msg: Any, record: bool) -> None:
        if not (math.isfinite(est.pos_estimate) and math.isfinite(est.vel_estimate)):
            self._counts["bad_frames"] += 1
            return
        a.pos, a.vel, a.fresh = est.pos_estimate, est.vel_estimate, True
        a.estimate_t = self.clock.now()
        a.estimate_stamp = self._stamp(msg)
        self._counts["estimates"] += 1
        if record:
            a.stamps.append(a.estimate_stamp)

    def _stamp(self, msg: Any) -> float:
        """[s] when ``msg`` came: the bus's time stamp (the kernel's on SocketCAN), else the
        clock's now."""
        stamp = float(getattr(msg, "timestamp", 0.0) or 0.0)
        return stamp if stamp > 0 else self.clock.now()

    def _send(self, frame: op.CanFrame) -> None:
        bus = self._bus
        if bus is None:
            return
        import can

        msg = can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                          is_extended_id=False, is_remote_frame=frame.is_remote)
        try:
            bus.send(msg, timeout=0.5 * self.ts)
        except Exception as exc:  # CanOperationError, OSError on a gone adapter
            self._counts["send_errors"] += 1
            self._lost(f"send failed: {_reason(exc)}")
            return
        self._counts["sent"] += 1

    def _lost(self, reason: str) -> None:
        self.disconnect_reason = reason
        self.disconnect_t = self._io_t
        self._counts["disconnects"] += 1
        if self.fault is None:
            self.fault = f"{self._where()}: CAN bus lost ({reason}); stopping the chair"
            self.fault_t = self._io_t
        self._shutdown()
        self.state = OdriveState.DISCONNECTED

    def _shutdown(self) -> None:
        bus, self._bus = self._bus, None
        if bus is not None:
            try:
                bus.shutdown()
            except Exception:
                pass


def _heartbeat_problem(hb: op.Heartbeat, firmware: str) -> str | None:
    """What is wrong with an axis by its heartbeat: its error, or (0.5) an error flag."""
    if hb.axis_error:
        return f"error {op.error_names(hb.axis_error, firmware)}"
    flags = [name for name, flag in (("motor", hb.motor_error_flag),
                                     ("encoder", hb.encoder_error_flag),
                                     ("controller", hb.controller_error_flag)) if flag]
    if flags:
        return f"the {'/'.join(flags)} error flag set (axis error NONE)"
    return None


def _never_increasing(vel: float, prev: float) -> float:
    """After a fault: a set-point never grows in magnitude nor changes sign."""
    if prev == 0.0 or vel * prev <= 0.0:
        return 0.0
    return vel if abs(vel) <= abs(prev) else prev


def _reason(exc: BaseException) -> str:
    text = str(exc).strip() or exc.__class__.__name__
    return text.splitlines()[0]
