"""The serial motor-controller backend: the chair behind the binary protocol (chairpilot.hw_io.protocol).

:class:`SerialChair` implements :class:`chairpilot.hw_io.base.Backend` over pyserial (imported lazily, in
:meth:`SerialChair.configure`; the runtime never imports it).

States::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE
         any state --(port error, device gone)--> DISCONNECTED --configure()--> INACTIVE

* ``configure()`` opens the port, flushes stale input, asks for the DeviceInfo (refused: an
  encoder other than the odometry's, a frame period longer than the loop period T, H7), sets
  the device's command watchdog and reads it back (H5): a watchdog reported as 0 (disabled), longer than
  ``watchdog_max_s`` (at most 5 periods) or shorter than two periods is refused, the device is
  braked and the port closed. It is also the only way back after a disconnect, and it always
  lands in INACTIVE: a reconnect never resumes motion (H4, S6).
* ``read(t, dt)`` never blocks longer than ``read_timeout_s`` (default T/2 <= T): it returns the
  newest valid encoder frame received since the previous read, or the last one with
  ``valid=False`` when none arrived or the port is closed or failed (INACTIVE reads are valid:
  the device keeps streaming, so a stop can be watched to rest).
* ``write(t, dt, command)`` sends a SetPoint. Only an ACTIVE backend sends the command as given;
  otherwise (and for a non-finite command) it sends the neutral set-point (0, 0, enable=False).
  Only SetPoints feed the device's watchdog: the host sends no keep-alive of its own, so a
  stalled loop lets the device brake.
* ``deactivate()`` sends Brake and never raises; leaving ``with`` deactivates and closes the port.

A failing port (pyserial error, device hang-up, three consecutive write time-outs) moves to
DISCONNECTED without raising: later reads are invalid, so the loop performs its controlled stop.

Example
-------
>>> chair = SerialChair("/dev/ttyUSB0", ts=0.02)     # nothing is opened yet
>>> chair.state.value
'unconfigured'
"""

from __future__ import annotations

import enum
import math
import select
from dataclasses import dataclass
from typing import Any

from chairpilot.runtime.clock import WALL_TIME, DeviceClock, WallTime

from .base import Command, DeviceContext, Measurement
from .errors import HardwareError, ProtocolError
from .serial_port import import_pyserial, io_reason
from .protocol import (PROTOCOL_VERSION, STATUS_FAULT, STATUS_WATCHDOG_TRIPPED, Brake, DeviceInfo, Encoder, FrameParser, Hello,
                       ParserStats, SetPoint, WatchdogConfig, WatchdogQuery, WatchdogStatus,
                       encode_frame, seq_delta)

__all__ = ["SerialChair", "SerialState", "SerialStats", "DEFAULT_BAUDRATE"]

DEFAULT_BAUDRATE = 115200
_NEUTRAL = SetPoint(0.0, 0.0, enable=False)
_MAX_WRITE_TIMEOUTS = 3


class SerialState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    DISCONNECTED = "disconnected"


@dataclass(frozen=True)
class SerialStats:
    """Counters of a :class:`SerialChair` (a snapshot; the parser counters included)."""

    parser: ParserStats
    encoder_frames: int = 0  # valid encoder frames decoded
    lost_frames: int = 0  # gaps in the device's sequence numbers
    stale_frames: int = 0  # repeated or out-of-order sequence numbers (dropped)
    unexpected: int = 0  # valid frames of a host-to-device type (ignored)
    write_timeouts: int = 0
    refused_commands: int = 0  # non-finite commands replaced by the neutral set-point
    disconnects: int = 0
    device_trips: int = 0  # ACTIVE frames whose status reported a watchdog trip or device fault
    # (the first one's loop time and status: ``SerialChair.trip_t``, ``trip_status``)

    @property
    def bad_frames(self) -> int:
        return self.parser.bad_frames


class SerialChair(DeviceContext):
    """The chair's motor controller on a serial port, spoken to in the chairpilot protocol.

    Parameters
    ----------
    port : str
        Serial device path (``/dev/ttyUSB0``, a pseudo-terminal from ``chairpilot emulate``).
    ts : float
        Loop period T [s].
    baudrate : int
        [bit/s].
    watchdog_max_s : float, optional
        Longest device command watchdog accepted [s]; default and maximum 5 T (H5). The device is
        asked for this value and must read back 2 T <= watchdog <= watchdog_max_s.
    read_timeout_s : float, optional
        Longest wait in :meth:`read` for a frame [s]; default T/2, at most T.
    handshake_timeout_s : float
        Longest wait for each answer during :meth:`configure` [s].
    counter_bits, ticks_per_rev : int, optional
        When given, the DeviceInfo must report these (the odometry geometry's encoder).
    clock : DeviceClock, optional
        the time every time-out is kept on (default the monotonic wall clock; a lock-step
        emulator's: :meth:`chairpilot.runtime.clock.SimClock.device_time`).
    """

    def __init__(self, port: str, *, ts: float, baudrate: int = DEFAULT_BAUDRATE,
                 watchdog_max_s: float | None = None, read_timeout_s: float | None = None,
                 handshake_timeout_s: float = 1.0, counter_bits: int | None = None,
                 ticks_per_rev: int | None = None, clock: DeviceClock = WALL_TIME) -> None:
        if not isinstance(port, str) or not port:
            raise HardwareError(f"serial port must be a device path, got {port!r}")
        if not (isinstance(ts, (int, float)) and math.isfinite(ts) and 0 < ts <= 1):
            raise HardwareError(f"{port}: ts must be in (0, 1] s, got {ts!r}")
        wd = 5 * ts if watchdog_max_s is None else watchdog_max_s
        if not (isinstance(wd, (int, float)) and 2 * ts <= wd <= 5 * ts + 1e-12):
            raise HardwareError(f"{port}: watchdog_max_s must be in [2T, 5T] = [{2 * ts:g}, "
                                f"{5 * ts:g}] s (SAFETY H5), got {wd!r}")
        rt = 0.5 * ts if read_timeout_s is None else read_timeout_s
        if not (isinstance(rt, (int, float)) and 0 <= rt <= ts):
            raise HardwareError(f"{port}: read_timeout_s must be in [0, T = {ts:g}] s, "
                                f"got {rt!r}")
        if not (isinstance(baudrate, int) and baudrate > 0):
            raise HardwareError(f"{port}: baudrate must be a positive integer, got {baudrate!r}")
        self.port = port
        self.clock = clock
        self.ts = float(ts)
        self.baudrate = baudrate
        self.watchdog_max_s = float(wd)
        self.read_timeout_s = float(rt)
        self.handshake_timeout_s = float(handshake_timeout_s)
        self.expected_counter_bits = counter_bits
        self.expected_ticks_per_rev = ticks_per_rev
        self.state = SerialState.UNCONFIGURED
        self.device_info: DeviceInfo | None = None
        self.watchdog_ms: int | None = None
        self.device_status = 0
        self.disconnect_reason: str | None = None
        self.disconnect_t: float | None = None  # loop time [s] of the read/write that lost it
        self.trip_t: float | None = None  # loop time [s] of the first device trip while ACTIVE
        self.trip_status = 0  # the status flags of that frame (STATUS_WATCHDOG_TRIPPED, ...)
        self._io_t: float | None = None
        self._serial: Any = None  # a pyserial Serial once configured (imported lazily)
        self._parser = FrameParser()
        self._tx_seq = 0
        self._counts = {k: 0 for k in SerialStats.__dataclass_fields__ if k != "parser"}
        self._consecutive_timeouts = 0
        self._reset_frames()

    # ---------------------------------------------------------------- public API

    @property
    def stats(self) -> SerialStats:
        return SerialStats(self._parser.stats, **self._counts)

    @property
    def connected(self) -> bool:
        return self._serial is not None

    def configure(self) -> None:
        """Open the port, handshake, set and read back the watchdog; end in INACTIVE.

        Raises
        ------
        HardwareError
            naming the port: pyserial missing, port cannot be opened, no or wrong answer,
            another encoder or a frame period longer than T (H7), watchdog disabled or out of
            range (H5).
        """
        self._close_port()
        serial = import_pyserial(self.port, "serial")
        try:
            ser = serial.Serial(self.port, self.baudrate, timeout=0,
                                write_timeout=self._write_timeout())
        except (serial.SerialException, OSError, ValueError) as exc:
            if self.state is not SerialState.DISCONNECTED:
                self.state = SerialState.UNCONFIGURED
            raise HardwareError(f"cannot open serial port {self.port}: {io_reason(exc)}") from None
        self._serial = ser
        self._parser.reset()
        self._reset_frames()
        try:
            ser.reset_input_buffer()
            self._handshake()
        except HardwareError:
            self._send_quiet(Brake(1))
            self._close_port()
            self.state = SerialState.UNCONFIGURED
            raise
        if self._serial is None:  # the port failed during the handshake
            raise HardwareError(f"serial port {self.port} failed during configure: "
                                f"{self.disconnect_reason}")
        self._send_quiet(Brake(0))
        self.state = SerialState.INACTIVE

    def activate(self) -> None:
        """INACTIVE -> ACTIVE. The neutral set-point sent here re-arms a tripped device."""
        if self.state is SerialState.ACTIVE:
            return
        if self.state is SerialState.DISCONNECTED:
            raise HardwareError(f"{self.port}: device disconnected ({self.disconnect_reason}); "
                                "configure() reconnects into INACTIVE")
        if self.state is not SerialState.INACTIVE:
            raise HardwareError(f"{self.port}: activate() before configure()")
        self._reset_frames()
        self._send(_NEUTRAL)
        if self._serial is None:
            raise HardwareError(f"{self.port}: device disconnected during activate "
                                f"({self.disconnect_reason})")
        self.state = SerialState.ACTIVE

    def read(self, t: float, dt: float) -> Measurement:
        """Newest encoder frame since the previous read (``valid=False`` when none).

        Every frame that arrived since the previous read (during the whole previous period) is
        decoded and the newest one returned; the wait for a first new frame ends at
        ``read_timeout_s``. A device sending two frames in one burst and none the next period
        therefore gives one valid and one invalid read: the loop's S2 rule counts the time since
        the last valid frame, so such bursts never add up to a stale stop.
        """
        self._io_t = t
        if self._serial is not None:
            deadline = self.clock.now() + self.read_timeout_s
            new = self._pump(deadline)
        else:
            new = False
        last = self._last
        valid = new and self.state in (SerialState.INACTIVE, SerialState.ACTIVE)
        return Measurement(last.t, last.ticks_right, last.ticks_left, last.seq, valid)

    def write(self, t: float, dt: float, command: Command) -> None:
        """Send one SetPoint (the command when ACTIVE, else the neutral one)."""
        self._io_t = t
        if self._serial is None:
            return
        msg = _NEUTRAL
        if self.state is SerialState.ACTIVE:
            try:
                msg = SetPoint(float(command.u1), float(command.u2), enable=bool(command.enable))
                msg.pack()
            except (ProtocolError, TypeError, ValueError):
                self._counts["refused_commands"] += 1
                msg = _NEUTRAL
        self._send(msg)

    def deactivate(self) -> None:
        """Brakes on; ACTIVE -> INACTIVE. Never raises."""
        if self._serial is not None:
            self._send_quiet(Brake(0))
        if self.state is SerialState.ACTIVE:
            self.state = SerialState.INACTIVE

    def close(self) -> None:
        """Deactivate and close the port (-> UNCONFIGURED). Never raises."""
        self.deactivate()
        self._close_port()
        if self.state is not SerialState.DISCONNECTED:
            self.state = SerialState.UNCONFIGURED

    # ---------------------------------------------------------------- internals

    def _write_timeout(self) -> float:
        """pyserial's write time-out [s]: half a period on the wall clock; on a lock-step
        clock the handshake time-out (pyserial counts it on the wall clock, and a loaded
        machine must not turn a slow write into a lost device there)."""
        return 0.5 * self.ts if isinstance(self.clock, WallTime) else self.handshake_timeout_s

    def _reset_frames(self) -> None:
        self._io_t = None
        self._last = Measurement(0.0, 0, 0, 0, valid=False)
        self._last_dev_seq: int | None = None
        self._seq_count = 0

    def _handshake(self) -> None:
        info = self._request(Hello(PROTOCOL_VERSION), DeviceInfo, "device info (hello)")
        if info.protocol_version != PROTOCOL_VERSION:
            raise HardwareError(f"{self.port}: device speaks protocol version "
                                f"{info.protocol_version}, expected {PROTOCOL_VERSION}")
        for name, want, got in (("counter_bits", self.expected_counter_bits, info.counter_bits),
                                ("ticks_per_rev", self.expected_ticks_per_rev,
                                 info.ticks_per_rev)):
            if want is not None and want != got:
                raise HardwareError(f"serial device {self.port} reports an encoder with {name} = "
                                    f"{got}, but the odometry geometry expects {want}; refusing "
                                    "to start (check the model/design geometry or the device)")
        self._check_frame_period(info.frame_period_us)
        self.device_info = info
        want_ms = int(math.floor(self.watchdog_max_s * 1000 + 1e-9))
        self._request(WatchdogConfig(want_ms), WatchdogStatus, "watchdog configuration")
        status = self._request(WatchdogQuery(), WatchdogStatus, "watchdog read-back")
        self.watchdog_ms = status.timeout_ms
        max_ms = self.watchdog_max_s * 1000
        if status.timeout_ms == 0:
            raise HardwareError(f"{self.port}: the motor controller reports its command watchdog "
                                "disabled (0 ms); refusing to drive without it (SAFETY H5)")
        if status.timeout_ms > max_ms + 1e-6:
            raise HardwareError(f"{self.port}: the motor controller's command watchdog reads back "
                                f"{status.timeout_ms} ms, more than the allowed {max_ms:g} ms "
                                "(5 periods, SAFETY H5)")
        if status.timeout_ms < 2000 * self.ts - 1e-6:
            raise HardwareError(f"{self.port}: the motor controller's command watchdog reads back "
                                f"{status.timeout_ms} ms, shorter than two periods "
                                f"({2000 * self.ts:g} ms); it would trip between set-points")

    def _check_frame_period(self, period_us: int) -> None:
        """H7: the device must stream an encoder frame at least once per loop period T."""
        ts_us = self.ts * 1e6
        if period_us <= 0 or period_us > ts_us * (1.0 + 1e-6):
            raise HardwareError(f"serial device {self.port} streams an encoder frame every "
                                f"{period_us / 1000:g} ms, but the design's period is "
                                f"{ts_us / 1000:g} ms; refusing to start (a device streaming "
                                "slower than the loop leaves it without measurements; SAFETY "
                                "H7)")

    def _request(self, msg, reply_type: type, what: str):
        """Send ``msg`` (resend every 100 ms) until a ``reply_type`` frame arrives."""
        end = self.clock.now() + self.handshake_timeout_s
        while True:
            self._send(msg)
            resend = min(end, self.clock.now() + 0.1)
            while True:
                if self._serial is None:
                    raise HardwareError(f"serial port {self.port} failed while waiting for the "
                                        f"{what}: {self.disconnect_reason}")
                for frame in self._receive(resend):
                    if isinstance(frame.message, reply_type):
                        return frame.message
                if self.clock.now() >= resend:
                    break
            if self.clock.now() >= end:
                raise HardwareError(f"{self.port}: no {what} from the motor controller within "
                                    f"{self.handshake_timeout_s:g} s (is it powered and on this "
                                    "port?)")

    def _receive(self, deadline: float) -> list:
        """Frames available now, or waiting at most until ``deadline`` for some bytes."""
        data = self._read_available()
        if not data and self._serial is not None:
            self._wait_readable(deadline - self.clock.now())
            data = self._read_available()
        return self._parser.feed(data) if data else []

    def _pump(self, deadline: float) -> bool:
        """Read and handle frames until an encoder frame arrived or the deadline; True when a
        new usable one did (a stale or tripped device's frame arrives but is not)."""
        new = arrived = False
        while True:
            for frame in self._receive(deadline):
                if isinstance(frame.message, Encoder):
                    arrived = True
                    new = self._accept_encoder(frame) or new
                elif isinstance(frame.message, (DeviceInfo, WatchdogStatus)):
                    pass  # late answers of the handshake
                else:
                    self._counts["unexpected"] += 1
            if arrived or self._serial is None or self.clock.now() >= deadline:
                return new

    def _accept_encoder(self, frame) -> bool:
        if self._last_dev_seq is not None:
            d = seq_delta(frame.seq, self._last_dev_seq)
            if d <= 0:
                self._counts["stale_frames"] += 1
                return False
            self._counts["lost_frames"] += d - 1
            self._seq_count += d
        self._last_dev_seq = frame.seq
        m = frame.message
        self._counts["encoder_frames"] += 1
        self.device_status = m.status
        if self.state is SerialState.ACTIVE and m.status & (STATUS_WATCHDOG_TRIPPED
                                                            | STATUS_FAULT):
            # the device braked by itself: its frames are not fit to drive on, so the loop sees
            # missing data and performs its stop (S2) instead of "tracking" a braked chair
            self._counts["device_trips"] += 1
            if self.trip_t is None:
                self.trip_t, self.trip_status = self._io_t, m.status
            return False
        self._last = Measurement(m.device_time_us * 1e-6, m.ticks_right, m.ticks_left,
                                 self._seq_count, valid=True)
        return True

    def _read_available(self) -> bytes:
        ser = self._serial
        if ser is None:
            return b""
        try:
            return ser.read(max(1, ser.in_waiting))
        except Exception as exc:  # pyserial raises SerialException / OSError / TypeError on loss
            self._lost(f"read failed: {io_reason(exc)}")
            return b""

    def _wait_readable(self, timeout: float) -> None:
        if timeout <= 0:
            return
        try:
            fd = self._serial.fileno()
        except Exception:
            self.clock.sleep(min(timeout, 0.001))
            return

        def readable(seconds: float) -> bool | None:
            return True if select.select([fd], [], [], seconds)[0] else None
        try:
            self.clock.wait(readable, timeout)
        except (OSError, ValueError) as exc:
            self._lost(f"select failed: {io_reason(exc)}")

    def _send(self, msg) -> None:
        ser = self._serial
        if ser is None:
            return
        frame = encode_frame(msg, seq=self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        try:
            ser.write(frame)
        except Exception as exc:
            if type(exc).__name__ == "SerialTimeoutException":
                self._counts["write_timeouts"] += 1
                self._consecutive_timeouts += 1
                if self._consecutive_timeouts >= _MAX_WRITE_TIMEOUTS:
                    self._lost(f"{_MAX_WRITE_TIMEOUTS} consecutive write time-outs")
                return
            self._lost(f"write failed: {io_reason(exc)}")
            return
        self._consecutive_timeouts = 0

    def _send_quiet(self, msg) -> None:
        try:
            self._send(msg)
        except Exception:  # never raise from a brake path
            pass

    def _lost(self, reason: str) -> None:
        self.disconnect_reason = reason
        self.disconnect_t = self._io_t
        self._counts["disconnects"] += 1
        self._close_port()
        self.state = SerialState.DISCONNECTED

    def _close_port(self) -> None:
        ser, self._serial = self._serial, None
        if ser is not None:
            try:
                ser.close()
            except Exception:
                pass
