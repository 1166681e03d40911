"""A simulated WHILL Model CR on a pseudo-terminal (``chairpilot emulate --device whill``).

Independent of the client (:mod:`chairpilot.hw_io.whill`, :mod:`chairpilot.hw_io.whill_protocol`): the frames are
built and parsed here from this module's own table of the vendor's layout, so a mistake in
the client is not mirrored by the emulator. The pty server is the one of the serial emulator
(:class:`chairpilot.simulation.emulators.serial.Emulator`), which serves any device with ``receive``/``tick``.

:class:`WhillDevice` is the chair's controller without I/O (times are passed in):

* power: off at start (``powered=True`` starts it on); SetPower(1) powers on and sends the
  power-on notice (payload 0x52); SetPower(0) powers off (the chair brakes; data set 1 keeps
  streaming with power status 0).
* StartSendingData (data set 1, interval >= 10 ms) streams data set 1 on a 10 ms device clock;
  StopSendingData stops it. Current firmware sends 30 payload bytes (length 31) with the time
  stamp (ms modulo 201); ``old_firmware=True`` sends 29 (length 30, no time stamp).
* SetJoystick / SetVelocity drive the simulated 2x2 chair (:class:`chairpilot.simulation.sim_chair.
  SimChair`): the native command is mapped back to the drive inputs (u1 = front / front_per_u,
  u2 = -side / side_per_u; side > 0 turns clockwise) with the maps of the model file's
  ``[backend.whill]`` section, read here with this module's own defaults. A neutral command
  (front = side = 0) stops the chair at its brake limits, as the WHILL's controller does with
  a centred stick, and its brakes hold it at rest; a command that moves again while it still
  rolls is followed at once from the speed it has (a zero on the way down is not a latch). Its own command timeout (``command_timeout_s``, default 0.2 s): without a
  set-point for that long the chair stops the same way.
* motor angles: the wheel angles wrapped at +-pi in 0.001 rad, the right one negated (it
  decreases forward); motor speeds: the rim speed of each wheel with the firmware's wheel
  diameter in 0.004 km/h, the right one negated.
* ``lockstep=True`` (a test mode; real chairs free-run): each set-point advances the chair by
  one stream interval and is answered at once by the data set 1 at its end, so a host on a
  simulated clock sees exactly the call sequence of the in-process simulation; before a late
  read (a host whose cycles overrun) :meth:`WhillDevice.hold_to` has the chair follow its
  command up to the host's time with the data set 1 of every interval's end on the way.
* fault injection (:meth:`WhillDevice.inject`, or scheduled ``faults``): ``error`` (a non-zero
  error code; the chair stops), ``power_off``, ``silence`` (no more frames), ``slow`` (the
  stream at 3x its interval), ``speed`` (reported speeds doubled: a bad speed sensor);
  ``encoder_freeze``, ``encoder_glitch``, ``swapped_encoders`` (S17: the motor angles freeze
  with zero speeds, jump once, or come swapped, in valid data sets; :mod:`chairpilot.simulation.encoder_faults`);
  scheduled only, the faults of the simulation at this device's boundary: ``encoder_jump``
  (the right angle jumps by :data:`JUMP_RAD`, bit 11 of its 0.001 rad word), ``reversed_encoder``
  (the right angle and speed count the other way), ``stuck_wheel`` (the chair's right wheel
  blocked), ``encoder_dropout`` (no more data sets; the chair otherwise alive),
  ``encoder_nan`` (the protocol carries integer angles only: data sets with a bad checksum)
  and ``disconnect`` (the chair goes away: :attr:`WhillDevice.gone`, the pty closes; the chair
  stops on its command timeout).

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> dev = WhillDevice.from_model(load_model(), powered=True)
>>> dev.start()
>>> _ = dev.receive(bytes([0xAF, 0x06, 0, 1, 0, 20, 0, 0xAF ^ 6 ^ 1 ^ 20]), now=0.0)
>>> frame = dev.tick(now=0.0)
>>> frame[:3].hex(" "), len(frame)
('af 1f 01', 33)
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

from chairpilot.hw_io.base import Backend, Command
from chairpilot.simulation.emulators.lockstep import Unanswered, period_end
from chairpilot.simulation.emulators.serial import Emulator
from chairpilot.simulation.encoder_faults import (COUNTER_FAULTS, ENCODER_FAULTS,
                                                  GLITCH_TICKS, EncoderFaults)
from chairpilot.hw_io.errors import HardwareError

__all__ = ["WhillDevice", "WhillEmulator", "FAULT_KINDS", "parse_device_faults"]

# the vendor's layout (from its documents), kept here on purpose: independent of the client
_SIGN = 0xAF
_START, _STOP, _POWER, _JOYSTICK, _VELOCITY = 0, 1, 2, 3, 8
_CMD_LEN = {_START: 5, _STOP: 1, _POWER: 2, _JOYSTICK: 4, _VELOCITY: 6, 4: 11, 5: 2, 6: 3}
_POWER_NOTICE = 0x52
_TICK_S = 0.01  # the device's clock: one tick every 10 ms (the shortest stream interval)
_KMH_UNIT = 0.004
_DEFAULTS = {"joystick": (60.0, 60.0), "velocity": (900.0, None)}  # None: 900 * tread
FAULT_KINDS = ("error", "power_off", "silence", "slow", "speed", *ENCODER_FAULTS)
_NEUTRAL = Command(0.0, 0.0, False)
#: [m/s], [rad/s] below these the chair stands: a neutral's brakes hold it there until a
#: command moves it again (a real WHILL holds with its brakes at neutral)
_REST_V, _REST_W = 0.005, 0.01


def _checksum(data: bytes | bytearray) -> int:
    c = 0
    for b in data:
        c ^= b
    return c


def _out(payload: bytes) -> bytes:
    head = bytes((_SIGN, len(payload) + 1)) + payload
    return head + bytes((_checksum(head),))


def _s16(v: int) -> bytes:
    return (int(v) & 0xFFFF).to_bytes(2, "big")


def parse_device_faults(specs: Sequence[str]) -> list[tuple[str, float]]:
    """``KIND@SECONDS`` (device time since power-up) for each of ``specs``."""
    out = []
    for spec in specs:
        kind, _, at = str(spec).partition("@")
        try:
            t = float(at)
        except ValueError:
            t = math.nan
        if kind not in FAULT_KINDS or not (math.isfinite(t) and t >= 0):
            raise HardwareError(f"--fault {spec!r}: expected KIND@SECONDS with KIND one of "
                                f"{', '.join(FAULT_KINDS)} and SECONDS >= 0")
        out.append((kind, t))
    return out


class WhillDevice:
    """The WHILL's controller: commands in, data set 1 out, a chair backend inside.

    Parameters
    ----------
    chair : Backend
        the chair it drives (a SimChair; configured and activated by :meth:`start`).
    maps : dict
        ``{"joystick": (front_per_u, side_per_u), "velocity": (...)}`` [native units per u].
    wheel_diameter : float
        the firmware's wheel diameter [m] (speed units).
    powered : bool
        start powered on.
    command_timeout_s : float
        stop without a set-point for this long [s].
    old_firmware : bool
        data set 1 without the time stamp (length 30).
    lockstep : bool
        test mode (real chairs free-run): no clock; each set-point received while streaming
        advances the chair by one stream interval and answers with the data set 1 at its end.
    error_code : int
        the code reported by an ``error`` fault.
    faults : list of (kind, t)
        scheduled faults [s of device time].
    """

    def __init__(self, chair: Backend, *, maps: Mapping[str, tuple[float, float]],
                 wheel_diameter: float = 0.265, wheelbase: float | None = None,
                 powered: bool = False, command_timeout_s: float = 0.2,
                 old_firmware: bool = False, error_code: int = 0x11,
                 faults: Sequence[tuple[str, float]] = (), lockstep: bool = False) -> None:
        self.chair = chair
        self.ts = _TICK_S
        self.lockstep = bool(lockstep)
        self.maps = dict(maps)
        self.wheel_diameter = float(wheel_diameter)
        geo = getattr(chair, "geometry", None)
        self.wheelbase = float(wheelbase if wheelbase is not None
                               else getattr(geo, "wheelbase", 0.496))
        self.powered = bool(powered)
        self.command_timeout_s = float(command_timeout_s)
        self.old_firmware = bool(old_firmware)
        if not 1 <= int(error_code) <= 255:
            raise HardwareError(f"WHILL emulator: error code must be in [1, 255], got "
                                f"{error_code!r}")
        self.fault_code = int(error_code)
        self.faults = sorted(faults, key=lambda f: f[1])
        rad = 2.0 * math.pi / getattr(geo, "ticks_per_rev", 4096)
        self.encoder_faults = EncoderFaults(  # S17: valid data sets from a broken encoder
            self.faults, counter_bits=None,
            glitch_ticks=(GLITCH_TICKS[0] * rad, GLITCH_TICKS[1] * rad), jump=JUMP_RAD)
        self.dropout = False  # no data sets (encoder_dropout)
        self.corrupt = False  # data sets with a bad checksum (encoder_nan)
        self.gone = False  # disconnected (the Emulator closes its pty)
        self._gone_t = 0.0
        self.error_code = 0
        self.user_joystick = (0, 0)  # the chair's own stick (front, side) in data set 1
        self.silent = False
        self.slow_factor = 1
        self.speed_factor = 1.0
        self.interval_ms: int | None = None  # streaming when set
        self.command = _NEUTRAL
        self.native = (0, 0)
        self.last_command_t: float | None = None
        self.received: dict[int, int] = {}  # command id -> count
        self.bad_frames = 0
        self.frames_sent = 0
        self.timeouts = 0
        self.skipped_periods = 0
        self._k = 0
        self._next_frame_t = 0.0
        self._buf = bytearray()
        self._now = 0.0
        self.unanswered = Unanswered()  # lock-step: set-points answered with no data set
        self._lock_t = 0.0  # lock-step device time [s]
        self._lock_k = 0  # lock-step intervals

    @classmethod
    def from_model(cls, model, *, seed: int = 0, **kwargs) -> "WhillDevice":
        """A device driving ``SimChair.from_model(model, seed=seed)``, with the maps of the
        model's ``[backend.whill]`` section (its own reading, with its own defaults)."""
        from chairpilot.simulation.sim_chair import SimChair

        section = dict(getattr(model, "backends", {}).get("whill", {}))
        tread = _positive(section, "tread", 0.496, model)
        maps = {}
        for mode, (f, s) in _DEFAULTS.items():
            mine = section.get("mode", "joystick") == mode
            front = _positive(section, "front_per_u", f, model) if mine else f
            side = (_positive(section, "side_per_u", s or 900.0 * tread, model) if mine
                    else (s if s is not None else 900.0 * tread))
            maps[mode] = (front, side)
        chair = SimChair.from_model(model, seed=seed)
        kwargs.setdefault("wheel_diameter", _positive(section, "wheel_diameter", 0.265, model))
        return cls(chair, maps=maps, **kwargs)

    # ------------------------------------------------------------------ host -> device

    def start(self) -> None:
        """Connect the simulated chair (braked)."""
        self.chair.configure()
        self.chair.activate()
        if self.lockstep:
            self.chair.read(0.0, _TICK_S)

    def inject(self, kind: str) -> None:
        """Apply a fault now (see the module docstring)."""
        if kind == "error":
            self.error_code = self.fault_code
            self._stop_chair()
        elif kind == "power_off":
            self.powered = False
            self._stop_chair()
        elif kind == "silence":
            self.silent = True
        elif kind == "slow":
            self.slow_factor = 3
        elif kind == "speed":
            self.speed_factor = 2.0
        elif kind == "stuck_wheel":
            getattr(self.chair, "stick_wheel")("right")  # a simulated chair's own fault
        elif kind == "encoder_dropout":
            self.dropout = True
        elif kind == "encoder_nan":
            self.corrupt = True
        elif kind == "disconnect":
            self.gone, self._gone_t = True, self._lock_t if self.lockstep else self._now
        elif kind not in ENCODER_FAULTS + COUNTER_FAULTS:  # those act on every data set
            raise HardwareError(f"WHILL emulator: unknown fault {kind!r} (expected one of "
                                f"{', '.join(FAULT_KINDS)})")

    def receive(self, data: bytes, *, now: float) -> bytes:
        """Handle the host's bytes at device time ``now`` [s]; return the answers."""
        self._now = now
        self._buf += data
        out = bytearray()
        buf = self._buf
        while buf:
            if buf[0] != _SIGN:
                i = buf.find(_SIGN)
                self.bad_frames += 1
                del buf[:len(buf) if i < 0 else i]
                continue
            if len(buf) < 2:
                break
            n = buf[1]
            if len(buf) < 2 + n:
                break
            raw = bytes(buf[:2 + n])
            cmd = raw[2] if n >= 2 else -1
            if n < 2 or _checksum(raw) != 0 or _CMD_LEN.get(cmd) != n - 1:
                self.bad_frames += 1
                del buf[:1]
                continue
            del buf[:2 + n]
            self.received[cmd] = self.received.get(cmd, 0) + 1
            out += self._command(cmd, raw[3:-1], now)
        return bytes(out)

    def _command(self, cmd: int, args: bytes, now: float) -> bytes:
        if cmd == _POWER:
            on = args[0] == 1
            was, self.powered = self.powered, on
            if not on:
                self._stop_chair()
            return _out(bytes((_POWER_NOTICE,))) if on and not was else b""
        if cmd == _START:
            if args[0] == 1:
                ms = (args[1] << 8) | args[2]
                self.interval_ms = max(10, ms)
                self._next_frame_t = now
                if self.lockstep:  # the stream starts with the data set of now
                    self.unanswered.clear()
                    return self._answer(self._lock_frame())
            return b""
        if cmd == _STOP:
            self.interval_ms = None
            self.unanswered.clear()
            return b""
        if cmd == _JOYSTICK:
            if args[0] == 1:  # the chair's own joystick takes over (centred: stop)
                self._set_native("joystick", 0, 0, now)
            else:
                self._set_native("joystick", _i8(args[1]), _i8(args[2]), now)
        elif cmd == _VELOCITY:
            front = int.from_bytes(args[1:3], "big", signed=True)
            side = int.from_bytes(args[3:5], "big", signed=True)
            self._set_native("velocity", front, side, now)
        if self.lockstep and self.interval_ms is not None:
            return self._answer(self.advance())
        return b""

    def _answer(self, frame: bytes) -> bytes:
        """Lock-step: an answer of nothing is told to the host's clock."""
        if (not frame and not self.gone) or self.corrupt:  # (gone: told when the pty closed)
            self.unanswered.add()
        return frame

    def advance(self) -> bytes:
        """Lock-step: hold the command to the end of the stream interval (one interval, or its
        rest after :meth:`hold_to`), return the frame at its end (none when silent; every third
        one when slow). Scheduled faults run on this time."""
        h = self.interval_ms * 1e-3 if self.interval_ms is not None else _TICK_S
        t = self._lock_t
        self.chair.write(t, h, self.command)
        self._lock_t = self._interval_end()
        self.chair.read(self._lock_t, h)
        self._faults_on_lock_time()
        self._lock_k += 1
        if self._lock_k % self.slow_factor:
            return b""  # a slow stream's skipped interval
        return self._lock_frame()

    def hold_to(self, t: float) -> bytes:
        """Lock-step, before the host reads at its time ``t`` [s]: hold the command up to
        ``t``, with the data set 1 of every interval's end on the way (returned; a host whose
        cycles overrun reads and sends late, and the chair follows the last command and
        streams on). The next set-point then holds its command to the end of the interval
        ``t`` is in."""
        if self.interval_ms is None:
            return b""
        frames = []
        while self._interval_end() <= float(t) + 1e-9:
            frames.append(self.advance())
        if float(t) > self._lock_t + 1e-9:
            self.chair.write(self._lock_t, self.interval_ms * 1e-3, self.command)
            self._lock_t = float(t)
            self.chair.read(self._lock_t, self.interval_ms * 1e-3)
            self._faults_on_lock_time()
        return b"".join(frames)

    def _interval_end(self) -> float:
        """Lock-step: the end of the stream interval the device's time is in (the intervals
        lie on the stream's grid from its start)."""
        h = self.interval_ms * 1e-3 if self.interval_ms is not None else _TICK_S
        return period_end(self._lock_t, h)

    def _faults_on_lock_time(self) -> None:
        """Lock-step: the scheduled faults due, and the command timeout of a chair nobody
        commands any more."""
        while self.faults and self.faults[0][1] <= self._lock_t:
            self.inject(self.faults.pop(0)[0])
        if (self.gone and self.command.enable
                and self._lock_t - self._gone_t > self.command_timeout_s):
            self.timeouts += 1  # nobody commands it now: its own timeout stops it
            self._stop_chair()

    def _lock_frame(self) -> bytes:
        """Lock-step: the data set 1 of now (none when silent)."""
        if self.silent or self.dropout or self.gone:
            return b""
        self.frames_sent += 1
        return self._checked(_out(self._data_set_1(self._lock_t)))

    def _checked(self, frame: bytes) -> bytes:
        """The frame as sent: with its checksum broken once ``encoder_nan`` acts."""
        return frame[:-1] + bytes((frame[-1] ^ 0x01,)) if self.corrupt else frame

    def _set_native(self, mode: str, front: int, side: int, now: float) -> None:
        self.last_command_t = now
        self.native = (front, side)
        if not self.powered or self.error_code or (front == 0 and side == 0):
            self.command = _NEUTRAL
            return
        fpu, spu = self.maps[mode]
        self.command = Command(front / fpu, -side / spu, True)
        # the WHILL's controller follows a new command at once: a neutral on the way (one
        # zero set-point of a stop ramp crossing zero) does not latch its brakes until rest
        release = getattr(self.chair, "release_brakes", None)
        v, w = getattr(self.chair, "true_velocity", (0.0, 0.0))
        if release is not None and (abs(v) >= _REST_V or abs(w) >= _REST_W):
            release()

    def _stop_chair(self) -> None:
        self.command = _NEUTRAL
        self.native = (0, 0)

    # ------------------------------------------------------------------ device -> host

    def tick(self, *, now: float) -> bytes:
        """One 10 ms tick at device time ``now`` [s]: faults, timeout, physics, maybe a frame."""
        while self.faults and self.faults[0][1] <= now:
            self.inject(self.faults.pop(0)[0])
        if (self.command.enable and self.last_command_t is not None
                and now - self.last_command_t > self.command_timeout_s):
            self.timeouts += 1
            self._stop_chair()
        k = max(self._k, int(math.floor(now / self.ts + 1e-6)))
        self.skipped_periods += k - self._k
        self._k = k + 1
        t = k * self.ts
        self.chair.read(t, self.ts)
        self.chair.write(t, self.ts, self.command)
        if (self.interval_ms is None or self.silent or self.dropout or self.gone
                or t + 1e-9 < self._next_frame_t):
            return b""
        period = self.interval_ms * self.slow_factor * 1e-3
        # the stream keeps its own grid, as the firmware does: a late tick sends the frame of
        # now and skips the ones that went by (no catch-up burst, no drift of the period)
        missed = math.floor((t - self._next_frame_t) / period + 1e-6)
        self._next_frame_t += (missed + 1) * period
        self.frames_sent += 1
        return self._checked(_out(self._data_set_1(t)))

    def _data_set_1(self, t: float) -> bytes:
        phi_r, phi_l = getattr(self.chair, "wheel_angles", (0.0, 0.0))
        v, w = getattr(self.chair, "true_velocity", (0.0, 0.0))
        half = 0.5 * self.wheelbase
        geo = getattr(self.chair, "geometry", None)
        d_r = getattr(geo, "d_right", self.wheel_diameter)
        d_l = getattr(geo, "d_left", self.wheel_diameter)
        # wheel rate [rad/s] -> rim speed with the firmware's diameter -> 0.004 km/h
        k = self.speed_factor * 0.5 * self.wheel_diameter * 3.6 / _KMH_UNIT
        speed_r = (v + w * half) / (0.5 * d_r) * k
        speed_l = (v - w * half) / (0.5 * d_l) * k
        ef = self.encoder_faults
        if ef:
            phi_r, phi_l = ef.apply(t, phi_r, phi_l)
            if "swapped_encoders" in ef.injected:
                speed_r, speed_l = speed_l, speed_r
            if "encoder_freeze" in ef.injected:
                speed_r = speed_l = 0.0
            if "reversed_encoder" in ef.injected:
                speed_r = -speed_r
        body = bytearray(12)  # accelerometer and gyroscope: not emulated
        front, side = self.user_joystick
        body += bytes((front & 0xFF, side & 0xFF, 80))  # joystick front, side; battery 80 %
        body += _s16(0)  # battery current
        body += _s16(_mrad(-phi_r)) + _s16(_mrad(phi_l))
        body += _s16(round(-speed_r)) + _s16(round(speed_l))
        body += bytes((1 if self.powered else 0, 4, self.error_code))
        if not self.old_firmware:
            body.append(int(round(t * 1000)) % 201)
        return bytes((1,)) + bytes(body)


#: the ``encoder_jump`` of the right motor angle [rad]: bit 11 of its 0.001 rad word (a jump
#: within +-pi, which the host's unwrapping sees whole)
JUMP_RAD = 2.048


def _positive(section: Mapping, key: str, default: float, model) -> float:
    """A positive number of the ``[backend.whill]`` section (the emulator's own reading)."""
    v = section.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
        raise HardwareError(f"{getattr(model, 'source', '<model>')}: [backend.whill] {key} = "
                            f"{v!r}: the emulator needs a positive number")
    return float(v)


def _i8(b: int) -> int:
    return b - 256 if b >= 128 else b


def _mrad(rad: float) -> int:
    """An angle in 0.001 rad, wrapped to [-pi, pi]."""
    return int(round(math.remainder(rad, 2.0 * math.pi) * 1000.0))


class WhillEmulator(Emulator):
    """Serve a :class:`WhillDevice` on a pseudo-terminal in real time (a background thread).

    Example
    -------
    ::

        with WhillEmulator.from_model(load_model(), powered=True) as emu:
            chair = WhillChair(emu.path, ts=0.02)
    """

    @classmethod
    def from_model(cls, model, *, seed: int = 0, link=None,
                   **device_kwargs) -> "WhillEmulator":
        return cls(WhillDevice.from_model(model, seed=seed, **device_kwargs),  # type: ignore[arg-type]
                   link=link)
