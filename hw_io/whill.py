"""The WHILL Model CR / CR2 backend: the research wheelchair over its serial interface.

:class:`WhillChair` implements :class:`chairpilot.hw_io.base.Backend` over pyserial (38400 bit/s 8N1,
imported lazily in :meth:`WhillChair.configure`) with the frames of :mod:`chairpilot.hw_io.whill_protocol`.

* ``configure()`` opens the port, sends StopSendingData, SetPower(on) twice 200 ms apart (as
  the vendor's SDK does), then StartSendingData for data set 1 every ``floor(1000 ts)`` ms (at
  least 10 ms), and reads the stream back: refused (port closed again) when no data set 1
  arrives, the chair reports power off or an error code, or the stream comes slower than the
  loop period ts (H7). It ends in INACTIVE with a neutral set-point sent.
* ``activate()`` re-checks the newest frame (powered, no error, fresh) and moves to ACTIVE.
* ``read(t, dt)`` returns the newest data set 1 as a :class:`Measurement` (``valid=False`` when
  none arrived within ``read_timeout_s`` <= T).
* ``write(t, dt, command)`` sends one set-point EVERY period (SetJoystick by default, or
  SetVelocity): only an ACTIVE, unfaulted backend sends the command as given, otherwise the
  neutral set-point (0, 0). The WHILL has no command to set or read its command timeout
  (:data:`COMMAND_TIMEOUT_NOTE`): the host keeps set-points flowing, and the runtime's own
  stale-data stop (S2) is what stops the chair when they cannot.
* ``deactivate()`` sends the neutral set-point and StopSendingData; it never raises.

Encoder counts. Each data set 1 carries the motor angles in 0.001 rad wrapped at +-pi. The
backend unwraps each angle (the change between two frames taken modulo 2 pi, so one frame may
move a wheel by less than half a turn), flips the right one (its angle DEcreases when the chair
drives forward, the motors are mirrored), and reports the turned angle as counts
``round(phi * ticks_per_rev / (2 pi))`` modulo ``2**counter_bits``, where ``ticks_per_rev``
is the ``[backend.whill]`` encoder scale; it must equal the odometry geometry's (refused
otherwise). The counts are rounded from the accumulated angle, not per frame: no drift.

Watched on every frame while ACTIVE (each a fault: the frame and every later one is invalid,
so the loop performs its controlled stop (S2); :attr:`WhillChair.fault_reason` names it in one
line, H4/H7): power status off, a non-zero error code, the stream slower than 1.5 T for three
frames, the reported motor speeds disagreeing with the angle differences (speed cross-check),
and a chair silent for more than 3 T.

Example
-------
>>> s = WhillSettings.from_section({"mode": "velocity"}, source="chair.toml")
>>> s.front_per_u, round(s.side_per_u, 1)
(900.0, 446.4)
"""

from __future__ import annotations

import enum
import math
import select
import statistics
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from chairpilot.runtime.clock import WALL_TIME, DeviceClock, WallTime

from .base import Command, DeviceContext, Measurement
from .errors import HardwareError, ProtocolError
from .serial_port import import_pyserial, io_reason
from .whill_protocol import (BAUDRATE, INTERVAL_MIN_MS, JOYSTICK_RANGE, SPEED_UNIT_KMH,
                             VELOCITY_FRONT_RANGE, VELOCITY_SIDE_RANGE, DataSet1, WhillParser,
                             parse_data_set_1, set_joystick, set_power, set_velocity,
                             start_sending_data, stop_sending_data, timestamp_diff_ms)

__all__ = ["WhillSettings", "WhillChair", "WhillState", "WhillStats", "COMMAND_TIMEOUT_NOTE",
           "VENDOR_WHEEL_DIAMETER", "VENDOR_TREAD", "VELOCITY_UNITS_PER_MPS"]

VENDOR_WHEEL_DIAMETER = 0.265  # [m] the vendor's odometry
VENDOR_TREAD = 0.496  # [m]
VELOCITY_UNITS_PER_MPS = 3.6 / SPEED_UNIT_KMH  # 900 SetVelocity units per m/s
COMMAND_TIMEOUT_NOTE = ("the WHILL has no command to set or read its own command timeout: "
                        "chairpilot sends a set-point every period and stops the chair itself "
                        "when data goes stale (S2); the chair's own timeout cannot be verified")
_TWO_PI = 2.0 * math.pi
_SLOW_FRAMES = 3  # consecutive slow frames that make a fault
_SPEED_FRAMES = 3  # consecutive speed cross-check failures that make a fault
_SPEED_TOL_MPS = 0.15  # [m/s] + 25 % of the speed: reported vs angle-derived rim speed
_SPEED_TOL_REL = 0.25
_MODES = ("joystick", "velocity")
_CLOCK_TOL_S = 1e-6  # [s] a sum of periods on a simulated clock is exact to this


# ---------------------------------------------------------------------- settings


def _number(section: Mapping, key: str, default: float, source: str, *, lo: float,
            hi: float, unit: str) -> float:
    v = section.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
            or not lo < v <= hi:
        raise HardwareError(f"{source}: [backend.whill] {key} = {v!r}: expected a number in "
                            f"({lo:g}, {hi:g}] {unit}")
    return float(v)


@dataclass(frozen=True)
class WhillSettings:
    """The ``[backend.whill]`` section of a model file.

    Attributes
    ----------
    mode : "joystick" or "velocity"
        SetJoystick (front, side in -100..100) or SetVelocity (front, side in 0.004 km/h).
    front_per_u : float
        front = round(front_per_u * u1) [native units per input unit]; default 60 (joystick)
        or 900 (velocity: u1 in m/s).
    side_per_u : float
        side = round(-side_per_u * u2): the WHILL's side > 0 turns clockwise, so u2 > 0 turns
        counter-clockwise (omega > 0); default 60 (joystick) or 900 * tread (velocity: u2 in
        rad/s, the vendor driver's side = -omega * tread * 900).
    ticks_per_rev : int
        encoder scale: counts per wheel revolution the backend reports (default 4096); must
        equal the odometry geometry's ``ticks_per_rev``.
    wheel_diameter, tread : float
        [m] the chair's own values (vendor: 0.265, 0.496): the firmware's speed units and the
        velocity mode's default side map; the odometry uses ``[geometry]``.
    """

    mode: str = "joystick"
    front_per_u: float = 60.0
    side_per_u: float = 60.0
    ticks_per_rev: int = 4096
    wheel_diameter: float = VENDOR_WHEEL_DIAMETER
    tread: float = VENDOR_TREAD
    source: str = field(default="<defaults>", compare=False)

    KEYS = ("mode", "front_per_u", "side_per_u", "ticks_per_rev", "wheel_diameter", "tread")

    @classmethod
    def from_section(cls, section: Mapping | None, *, source: str) -> "WhillSettings":
        """Validate a ``[backend.whill]`` table (None or empty: the defaults).

        Raises
        ------
        HardwareError
            naming the source, the key and the value: an unknown key, a bad mode, a map that
            is not a positive number, an encoder scale that is not a whole number >= 1.
        """
        section = dict(section or {})
        extra = sorted(set(section) - set(cls.KEYS))
        if extra:
            raise HardwareError(f"{source}: [backend.whill] {extra[0]}: unknown key (expected "
                                f"one of {', '.join(cls.KEYS)})")
        mode = section.get("mode", "joystick")
        if mode not in _MODES:
            raise HardwareError(f"{source}: [backend.whill] mode = {mode!r}: expected "
                                "\"joystick\" or \"velocity\"")
        tread = _number(section, "tread", VENDOR_TREAD, source, lo=0.0, hi=2.0, unit="m")
        diam = _number(section, "wheel_diameter", VENDOR_WHEEL_DIAMETER, source, lo=0.0,
                       hi=1.0, unit="m")
        joy = mode == "joystick"
        front = _number(section, "front_per_u", 60.0 if joy else VELOCITY_UNITS_PER_MPS, source,
                        lo=0.0, hi=1e4, unit="native units per input unit")
        side = _number(section, "side_per_u", 60.0 if joy else VELOCITY_UNITS_PER_MPS * tread,
                       source, lo=0.0, hi=1e4, unit="native units per input unit")
        tpr = section.get("ticks_per_rev", 4096)
        if isinstance(tpr, bool) or not isinstance(tpr, int) or not 1 <= tpr <= 10 ** 7:
            raise HardwareError(f"{source}: [backend.whill] ticks_per_rev = {tpr!r}: expected "
                                "a whole number in [1, 1e7] (counts per wheel revolution)")
        return cls(mode, front, side, tpr, diam, tread, source)

    def native(self, u1: float, u2: float) -> tuple[int, int]:
        """(front, side) for the inputs (u1, u2), rounded and clipped to the command's range."""
        f_rng, s_rng = ((JOYSTICK_RANGE, JOYSTICK_RANGE) if self.mode == "joystick"
                        else (VELOCITY_FRONT_RANGE, VELOCITY_SIDE_RANGE))
        front = min(max(int(round(self.front_per_u * u1)), f_rng[0]), f_rng[1])
        side = min(max(int(round(-self.side_per_u * u2)), s_rng[0]), s_rng[1])
        return front, side

    def frame(self, front: int, side: int) -> bytes:
        """The set-point frame of the configured mode."""
        return (set_joystick(front, side) if self.mode == "joystick"
                else set_velocity(front, side))


# ---------------------------------------------------------------------- the backend


class WhillState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True)
class WhillStats:
    """Counters of a :class:`WhillChair` (a snapshot)."""

    encoder_frames: int = 0  # data set 1 frames decoded
    bad_frames: int = 0  # checksum or length errors (skipped)
    lost_frames: int = 0  # frames missing by the time stamps
    unexpected: int = 0  # other valid frames (power-on notices, other data sets)
    setpoints: int = 0  # set-point frames sent (neutral ones included)
    clipped_setpoints: int = 0  # commands beyond the native range (clipped)
    refused_commands: int = 0  # non-finite commands replaced by the neutral set-point
    disconnects: int = 0
    device_trips: int = 0  # faults while ACTIVE (power off, error code, slow, silent, speeds)


@dataclass
class _Wheels:
    """Unwrapped motor angles [rad] (forward positive for both)."""

    right: float = 0.0
    left: float = 0.0
    last: DataSet1 | None = None


class WhillChair(DeviceContext):
    """The WHILL Model CR / CR2 on a serial port.

    Parameters
    ----------
    port : str
        serial device (a USB-serial adapter, or the pty of ``chairpilot emulate --device
        whill``).
    ts : float
        loop period T [s]; the stream is asked for every ``floor(1000 T)`` ms.
    settings : WhillSettings, optional
        the ``[backend.whill]`` section (default: its defaults).
    ticks_per_rev, counter_bits : int
        the odometry geometry's encoder: ``ticks_per_rev`` must equal the settings' scale.
    read_timeout_s : float, optional
        longest wait in :meth:`read` [s]; default T/2, at most T.
    handshake_timeout_s : float
        longest wait for the stream during :meth:`configure` [s].
    power_on_wait_s : float
        the pause between the two SetPower frames [s] (the SDK's 200 ms).
    clock : DeviceClock, optional
        the time every time-out, frame gap and silence is judged on (default the monotonic
        wall clock; a lock-step emulator's: :meth:`chairpilot.runtime.clock.SimClock.device_time`).
    """

    def __init__(self, port: str, *, ts: float, settings: WhillSettings | None = None,
                 ticks_per_rev: int | None = None, counter_bits: int = 32,
                 read_timeout_s: float | None = None, handshake_timeout_s: float = 1.5,
                 power_on_wait_s: float = 0.2, clock: DeviceClock = WALL_TIME) -> None:
        if not isinstance(port, str) or not port:
            raise HardwareError(f"WHILL serial port must be a device path, got {port!r}")
        if not (isinstance(ts, (int, float)) and math.isfinite(ts) and 0.01 <= ts <= 1):
            raise HardwareError(f"{port}: ts must be in [0.01, 1] s for a WHILL (its stream "
                                f"runs at 10 ms or slower), got {ts!r}")
        self.settings = settings if settings is not None else WhillSettings()
        tpr = self.settings.ticks_per_rev if ticks_per_rev is None else ticks_per_rev
        if tpr != self.settings.ticks_per_rev:
            raise HardwareError(f"{port}: [backend.whill] ticks_per_rev = "
                                f"{self.settings.ticks_per_rev} (in {self.settings.source}) but "
                                f"the odometry geometry has ticks_per_rev = {tpr}; refusing to "
                                "start with a wrong encoder scale (SAFETY H7)")
        if counter_bits not in (16, 32):
            raise HardwareError(f"{port}: counter_bits must be 16 or 32, got {counter_bits!r}")
        rt = 0.5 * ts if read_timeout_s is None else read_timeout_s
        if not (isinstance(rt, (int, float)) and 0 <= rt <= ts):
            raise HardwareError(f"{port}: read_timeout_s must be in [0, T = {ts:g}] s, got "
                                f"{rt!r}")
        self.port = port
        self.clock = clock
        self.ts = float(ts)
        self.baudrate = BAUDRATE
        self.interval_ms = max(INTERVAL_MIN_MS, int(math.floor(ts * 1000 + 1e-9)))
        self.counter_bits = counter_bits
        self.read_timeout_s = float(rt)
        self.handshake_timeout_s = float(handshake_timeout_s)
        self.power_on_wait_s = float(power_on_wait_s)
        self.state = WhillState.UNCONFIGURED
        self.watchdog_ms: int | None = None  # the WHILL's timeout cannot be read (see NOTE)
        self.note = COMMAND_TIMEOUT_NOTE
        self.stream_period_s: float | None = None  # measured at configure (read back)
        self.fault_reason: str | None = None
        # the chair reported itself off or an error code while ACTIVE (S12: the loop writes
        # zero with the brakes on from then; configure() clears it)
        self.disarmed = False
        self.trip_t: float | None = None  # loop time [s] of the first fault while ACTIVE
        self.trip_status = 0
        self.disconnect_reason: str | None = None
        self.disconnect_t: float | None = None
        self.last_data: DataSet1 | None = None
        self._serial: Any = None
        self._parser = WhillParser()
        self._counts = {k: 0 for k in WhillStats.__dataclass_fields__}
        self._io_t: float | None = None
        self._reset_stream()

    # ------------------------------------------------------------------ public API

    @property
    def stats(self) -> WhillStats:
        c = dict(self._counts, bad_frames=self._parser.bad_frames)
        return WhillStats(**c)

    def joystick(self) -> tuple[int, int, int] | None:
        """The chair's own joystick in the newest data set 1: (front, side, sequence number);
        front and side in [-100, 100], side > 0 to the right; None before the first data set
        (``chairpilot.runtime.userinput.WhillJoystick`` reads it as the user's input)."""
        d = self.last_data
        return None if d is None else (d.joy_front, d.joy_side, self._seq)

    def configure(self) -> None:
        """Open, power on, start the stream and check it (H7); end in INACTIVE.

        Raises
        ------
        HardwareError
            naming the port: pyserial missing, the port cannot be opened, no data set 1, the
            chair is off or reports an error code, or it streams slower than T.
        """
        self._close_port()
        serial = import_pyserial(self.port, "WHILL")
        try:
            ser = serial.Serial(self.port, BAUDRATE, bytesize=8, parity="N", stopbits=1,
                                timeout=0, write_timeout=self._write_timeout())
        except (serial.SerialException, OSError, ValueError) as exc:
            if self.state is not WhillState.DISCONNECTED:
                self.state = WhillState.UNCONFIGURED
            raise HardwareError(f"cannot open the WHILL's serial port {self.port}: "
                                f"{io_reason(exc)}") from None
        self._serial = ser
        self.fault_reason = None
        self.disarmed = False
        try:
            ser.reset_input_buffer()
            self._send(stop_sending_data())
            self._send(set_power(True))
            self.clock.sleep(self.power_on_wait_s)
            self._send(set_power(True))
            self._start_stream()
        except HardwareError:
            self._send_quiet(stop_sending_data())
            self._close_port()
            self.state = WhillState.UNCONFIGURED
            raise
        self._setpoint(0, 0, quiet=True)
        self.state = WhillState.INACTIVE

    def activate(self) -> None:
        """INACTIVE -> ACTIVE, after checking the newest frame (restarting a stopped stream).
        A backend that faulted (:attr:`fault_reason`) is refused: configure() again."""
        if self.fault_reason is not None and self.state is not WhillState.DISCONNECTED:
            raise HardwareError(f"WHILL on {self.port}: {self.fault_reason}; configure() again "
                                "before driving (no restart into motion after a fault)")
        if self.state is WhillState.ACTIVE:
            return
        if self.state is WhillState.DISCONNECTED:
            raise HardwareError(f"{self.port}: the WHILL disconnected ({self.disconnect_reason});"
                                " configure() reconnects into INACTIVE")
        if self.state is not WhillState.INACTIVE:
            raise HardwareError(f"{self.port}: activate() before configure()")
        if not self._streaming:
            self._start_stream()
        problem = self._not_ready(self.last_data)
        if problem is not None:
            raise HardwareError(f"WHILL on {self.port}: {problem}; refusing to activate "
                                "(SAFETY H7)")
        self.fault_reason = None
        self._slow = self._speed_bad = 0
        self._setpoint(0, 0)
        self.state = WhillState.ACTIVE

    def read(self, t: float, dt: float) -> Measurement:
        """Newest data set 1 since the previous read (``valid=False`` when none or faulted).
        With the stream stopped (after :meth:`deactivate`) no data set is waited for: what
        already arrived is read, and the read returns at once."""
        self._io_t = t
        wait = self.read_timeout_s if self._streaming else 0.0
        new = self._pump(self.clock.now() + wait) if self._serial else False
        if self.state is WhillState.ACTIVE and not new and self.fault_reason is None:
            silent = self.clock.now() - self._last_arrival
            if silent > 3 * self.ts + _CLOCK_TOL_S:
                self._fault(f"the chair went silent: no data set 1 for {1e3 * silent:.0f} ms "
                            f"(more than 3 periods of {1e3 * self.ts:g} ms)")
        ok = new and self.fault_reason is None and self.state in (WhillState.INACTIVE,
                                                                  WhillState.ACTIVE)
        last = self._last
        return Measurement(last.t, last.ticks_right, last.ticks_left, last.seq, ok)

    def write(self, t: float, dt: float, command: Command) -> None:
        """Send one set-point: the command when ACTIVE and unfaulted, else neutral (0, 0)."""
        self._io_t = t
        if self._serial is None:
            return
        front = side = 0
        if (self.state is WhillState.ACTIVE and self.fault_reason is None
                and bool(command.enable)):
            try:
                u1, u2 = float(command.u1), float(command.u2)
                if not (math.isfinite(u1) and math.isfinite(u2)):
                    raise ValueError
                front, side = self.settings.native(u1, u2)
                want = (self.settings.front_per_u * u1, -self.settings.side_per_u * u2)
                if abs(want[0] - front) > 0.5 or abs(want[1] - side) > 0.5:
                    self._counts["clipped_setpoints"] += 1
            except (TypeError, ValueError):
                self._counts["refused_commands"] += 1
                front = side = 0
        self._setpoint(front, side)

    def deactivate(self) -> None:
        """Neutral set-point, StopSendingData; ACTIVE -> INACTIVE. Never raises."""
        if self._serial is not None:
            self._setpoint(0, 0, quiet=True)
            self._send_quiet(stop_sending_data())
            self._streaming = False
        if self.state is WhillState.ACTIVE:
            self.state = WhillState.INACTIVE

    def close(self) -> None:
        """Deactivate and close the port (-> UNCONFIGURED). Never raises."""
        self.deactivate()
        self._close_port()
        if self.state is not WhillState.DISCONNECTED:
            self.state = WhillState.UNCONFIGURED

    # ------------------------------------------------------------------ stream

    def _write_timeout(self) -> float:
        """pyserial's write time-out [s]: half a period on the wall clock; on a lock-step
        clock the handshake time-out (pyserial counts it on the wall clock, and a loaded
        machine must not turn a slow write into a lost device there)."""
        return 0.5 * self.ts if isinstance(self.clock, WallTime) else self.handshake_timeout_s

    def _reset_stream(self) -> None:
        self._wheels = _Wheels()
        self._last = Measurement(0.0, 0, 0, 0, valid=False)
        self._seq = 0
        self._device_ms = 0
        self._last_arrival = self.clock.now()
        self._streaming = False
        self._slow = self._speed_bad = 0

    def _start_stream(self) -> None:
        """StartSendingData, then read the stream back: at least 6 frames, powered, no error,
        a period of at most T (H7)."""
        self._parser.reset()
        self._reset_stream()
        self._send(start_sending_data(self.interval_ms, data_set=1))
        self._streaming = True
        end = self.clock.now() + self.handshake_timeout_s
        arrivals: list[float] = []
        stamps: list[int] = []
        while len(arrivals) < 6 and self.clock.now() < end:
            if self._serial is None:
                raise HardwareError(f"WHILL port {self.port} failed while starting the stream: "
                                    f"{self.disconnect_reason}")
            if self._pump(min(end, self.clock.now() + self.ts)):
                arrivals.append(self._last_arrival)
                stamps.append(self._device_ms)
            self._setpoint(0, 0)  # neutral set-points flow from the start
        if len(arrivals) < 2:
            raise HardwareError(f"WHILL on {self.port}: no data set 1 within "
                                f"{self.handshake_timeout_s:g} s after StartSendingData (is it "
                                "connected to this port, and is the serial cable the chair's?)")
        problem = self._not_ready(self.last_data)
        if problem is not None:
            raise HardwareError(f"WHILL on {self.port}: {problem}; refusing to start (SAFETY H7)")
        period = self._period(arrivals, stamps)
        self.stream_period_s = period
        if period > self.ts * 1.25:
            raise HardwareError(f"WHILL on {self.port} streams data set 1 every "
                                f"{1e3 * period:.0f} ms after StartSendingData "
                                f"({self.interval_ms} ms), slower than the design's period "
                                f"{1e3 * self.ts:g} ms; refusing to start (SAFETY H7)")

    def _period(self, arrivals: list[float], stamps: list[int]) -> float:
        """The stream period [s]: the median interval of the chair's time stamps when present,
        else of the arrivals (one late frame -- the host or the link stalled -- does not make
        a stream slow; a stream that is slow throughout is)."""
        if self.last_data is not None and self.last_data.timestamp_ms is not None:
            return 1e-3 * statistics.median(b - a for a, b in zip(stamps, stamps[1:]))
        return statistics.median(b - a for a, b in zip(arrivals, arrivals[1:]))

    @staticmethod
    def _not_ready(d: DataSet1 | None) -> str | None:
        if d is None:
            return "no data set 1 received"
        if not d.powered:
            return f"the chair reports power status {d.power_status} (off) after SetPower(on)"
        if d.error_code != 0:
            return f"the chair reports error code {d.error_code} (0x{d.error_code:02x})"
        return None

    def _pump(self, deadline: float) -> bool:
        """Read and decode frames until a data set 1 arrived or ``deadline``; True when a
        usable one did (a faulted chair's frames arrive but are not)."""
        new = arrived = False
        while True:
            for payload in self._receive(deadline):
                if payload[:1] == b"\x01":
                    arrived = True
                    new = self._accept(payload) or new
                else:
                    self._counts["unexpected"] += 1
            if arrived or self._serial is None or self.clock.now() >= deadline:
                return new

    def _accept(self, payload: bytes) -> bool:
        try:
            d = parse_data_set_1(payload)
        except ProtocolError:
            self._counts["unexpected"] += 1
            return False
        now = self.clock.now()
        gap_s = self._gap(d, now)
        self._last_arrival = now
        self._counts["encoder_frames"] += 1
        w = self._wheels
        prev = w.last
        if prev is not None:
            dr = -math.remainder((d.right_angle - prev.right_angle) * 1e-3, _TWO_PI)
            dl = math.remainder((d.left_angle - prev.left_angle) * 1e-3, _TWO_PI)
            w.right += dr
            w.left += dl
            if self.state is WhillState.ACTIVE:
                self._watch(d, prev, dr, dl, gap_s)
        w.last = d
        self.last_data = d
        self._seq += 1
        k = self.settings.ticks_per_rev / _TWO_PI
        mask = (1 << self.counter_bits) - 1
        self._last = Measurement(self._device_ms * 1e-3, int(round(w.right * k)) & mask,
                                 int(round(w.left * k)) & mask, self._seq, valid=True)
        if self.state is WhillState.ACTIVE:
            problem = self._not_ready(d)
            if problem is not None:
                self.disarmed = True
            if problem is not None and self.fault_reason is None:
                self._fault(problem)
        return self.fault_reason is None

    def _gap(self, d: DataSet1, now: float) -> float:
        """Time since the previous frame [s] (the chair's time stamps when it sends them)."""
        prev = self._wheels.last
        if prev is not None and prev.timestamp_ms is not None and d.timestamp_ms is not None:
            ms = timestamp_diff_ms(prev.timestamp_ms, d.timestamp_ms)
            lost = max(0, int(round(ms / self.interval_ms)) - 1)
            self._counts["lost_frames"] += lost
        else:
            ms = int(round((now - self._last_arrival) * 1e3)) if prev is not None else 0
        self._device_ms += ms
        return ms * 1e-3

    def _watch(self, d: DataSet1, prev: DataSet1, dr: float, dl: float, gap: float) -> None:
        """Faults seen between two frames while ACTIVE: slow stream, speeds vs angles."""
        if self.fault_reason is not None:
            return
        self._slow = self._slow + 1 if gap > 1.5 * self.ts else 0
        if self._slow >= _SLOW_FRAMES:
            self._fault(f"the stream slowed to one data set 1 every {1e3 * gap:.0f} ms (the "
                        f"design's period is {1e3 * self.ts:g} ms)")
            return
        if gap <= 0:
            return
        r = 0.5 * self.settings.wheel_diameter
        k = SPEED_UNIT_KMH / 3.6
        checks = (("right", dr, -0.5 * (d.right_speed + prev.right_speed) * k),
                  ("left", dl, 0.5 * (d.left_speed + prev.left_speed) * k))
        bad = None
        for name, dphi, reported in checks:
            moved = dphi * r / gap
            if abs(moved - reported) > _SPEED_TOL_MPS + _SPEED_TOL_REL * abs(reported):
                bad = (f"speed cross-check failed: the {name} motor reports {reported:.2f} m/s "
                       f"but its angle moved at {moved:.2f} m/s")
        self._speed_bad = self._speed_bad + 1 if bad else 0
        if bad and self._speed_bad >= _SPEED_FRAMES:
            self._fault(bad)

    def _fault(self, reason: str) -> None:
        self.fault_reason = reason
        self._counts["device_trips"] += 1
        if self.trip_t is None:
            self.trip_t = self._io_t
        self._setpoint(0, 0, quiet=True)

    # ------------------------------------------------------------------ port

    def _receive(self, deadline: float) -> list[bytes]:
        data = self._read_available()
        if not data and self._serial is not None:
            timeout = deadline - self.clock.now()
            if timeout > 0:
                try:
                    fd = self._serial.fileno()

                    def readable(seconds: float) -> bool | None:
                        return True if select.select([fd], [], [], seconds)[0] else None
                    self.clock.wait(readable, timeout)
                except (OSError, ValueError, TypeError) as exc:
                    self._lost(f"select failed: {io_reason(exc)}")
                    return []
            data = self._read_available()
        return self._parser.feed(data) if data else []

    def _read_available(self) -> bytes:
        ser = self._serial
        if ser is None:
            return b""
        try:
            return ser.read(max(1, ser.in_waiting))
        except Exception as exc:  # pyserial raises SerialException / OSError on loss
            self._lost(f"read failed: {io_reason(exc)}")
            return b""

    def _send(self, data: bytes) -> None:
        ser = self._serial
        if ser is None:
            return
        try:
            ser.write(data)
        except Exception as exc:
            if type(exc).__name__ == "SerialTimeoutException":
                return  # one late set-point: the next period sends another
            self._lost(f"write failed: {io_reason(exc)}")

    def _setpoint(self, front: int, side: int, *, quiet: bool = False) -> None:
        """Send one set-point frame of the configured mode (counted)."""
        self._counts["setpoints"] += 1
        frame = self.settings.frame(front, side)
        (self._send_quiet if quiet else self._send)(frame)

    def _send_quiet(self, data: bytes) -> None:
        try:
            self._send(data)
        except Exception:  # never raise from a stop path
            pass

    def _lost(self, reason: str) -> None:
        self.disconnect_reason = reason
        self.disconnect_t = self._io_t
        self._counts["disconnects"] += 1
        self._close_port()
        self.state = WhillState.DISCONNECTED

    def _close_port(self) -> None:
        ser, self._serial = self._serial, None
        self._streaming = False
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass
