"""The simulated chair behind the serial protocol, on a pseudo-terminal (``chairpilot emulate``).

Two pieces:

* :class:`ChairDevice` is the motor controller's logic without any I/O: it parses the host's
  frames, answers Hello / WatchdogConfig / WatchdogQuery, applies SetPoint and Brake, runs its
  own command watchdog, and once per period steps a backend (normally :class:`SimChair`) and
  emits an Encoder frame. Times are passed in, so it is tested deterministically.
* :class:`Emulator` serves a ChairDevice on a pseudo-terminal in real time, in a thread:
  ``start()`` opens the pty (optionally symlinked to a stable path), ``path`` is the device
  the host opens, ``stop()`` closes it (the host then sees the device disappear, H4).

Two timing modes (docs/protocol.md, "Timing"):

* **free-running** (default; what real firmware does): one Encoder frame per period of the wall
  clock. The chair's physics follow the wall clock on the period grid: a tick that comes late
  (the emulator process was not scheduled) advances the chair by every period that went by,
  with the set-point it held, and sends ONE frame stamped with the grid time -- the chair never
  falls behind real time and frames never come in catch-up bursts. The newest set-point is
  applied at the start of the next period, so the host's command acts one period after the
  measurement it was computed from (the protocol's transport delay).
* **lock-step** (``lockstep=True``, ``chairpilot emulate --lockstep``; a test/emulation mode, real
  firmware free-runs): no timer. Each received SetPoint is applied to the chair for exactly one
  period, and the Encoder frame at the end of that period is sent at once. A host that reads,
  steps and writes once per period on a simulated clock then sees exactly what it sees over the
  in-process :class:`SimChair` (same call sequence read(t_k), write(t_k), read(t_k+1)), whatever
  the load of the machine. A host whose cycles overrun calls :meth:`Emulator.hold_to` before
  it reads late: the device holds its command up to the host's time and sends the frame of
  every period's end on the way, as the free-running firmware streams on.

The device's command watchdog (H5): it trips when the drive is enabled and no enabled SetPoint
has arrived for ``watchdog_ms``; only SetPoints feed it (Hello, queries, Brake do not). A trip
brakes and latches (status flag WATCHDOG_TRIPPED) until a neutral SetPoint (enable=False)
re-arms the device; a Brake message latches the same way. ``watchdog_ms = 0`` emulates a
controller whose watchdog is disabled (it ignores WatchdogConfig and reports 0), which the host
must refuse.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> from chairpilot.hw_io.protocol import FrameParser, Hello, encode_frame
>>> dev = ChairDevice.from_model(load_model())
>>> dev.start()
>>> FrameParser().feed(dev.receive(encode_frame(Hello(), seq=0), now=0.0))[0].message.counter_bits
32
"""

from __future__ import annotations

import math
import os
import select
import threading
import time
import tty
from collections.abc import Sequence
from pathlib import Path

from chairpilot.hw_io.base import Backend, Command
from chairpilot.simulation.emulators.lockstep import Unanswered
from chairpilot.simulation.encoder_faults import EncoderFaults, jump_ticks
from chairpilot.hw_io.errors import HardwareError
from chairpilot.hw_io.protocol import (FLAG, PROTOCOL_VERSION, STATUS_BRAKE, STATUS_ENABLED, STATUS_WATCHDOG_TRIPPED,
                       Brake, DeviceInfo, Encoder, FrameParser, Hello, ParserStats, SetPoint,
                       WatchdogConfig, WatchdogQuery, WatchdogStatus, encode_body, encode_frame,
                       stuff)

__all__ = ["ChairDevice", "Emulator"]

_NEUTRAL = Command(0.0, 0.0, False)
_MAX_BACKLOG = 8192  # [bytes] queued for a host that does not read; dropped beyond


def _check_watchdog_ms(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not 0 <= value <= 65535:
        raise HardwareError(f"--watchdog-ms {value!r}: expected 0 (disabled) to 65535 ms")
    return int(round(value))


class ChairDevice:
    """The motor controller: protocol in, encoder frames out, a chair backend inside.

    Parameters
    ----------
    chair : Backend
        the chair it drives (configured and activated by :meth:`start`).
    ts : float
        frame period [s]: one Encoder frame per :meth:`tick`.
    watchdog_ms : float
        the command watchdog [ms] at power-up; 0 = disabled.
    watchdog_fixed : bool
        ignore WatchdogConfig (always true for a disabled watchdog).
    counter_bits, ticks_per_rev : int
        reported in DeviceInfo (the encoder of the chair backend).
    lockstep : bool
        test/emulation mode: every received SetPoint advances the chair one period and
        :meth:`receive` returns the Encoder frame at its end (no :meth:`tick` needed).
    faults : (name, t) pairs of :data:`chairpilot.simulation.encoder_faults.ENCODER_FAULTS` (frozen, glitched
        or swapped counters in valid frames from device time t [s] on; S17), ``encoder_jump``
        and ``reversed_encoder`` (the right counter jumps beyond the plausibility limit / counts
        backwards), ``stuck_wheel`` (the chair's right wheel blocked), ``encoder_dropout`` (no
        Encoder frames; the device answers everything else), ``encoder_nan`` (the protocol
        carries integer counters only: Encoder frames with a bad CRC) and ``disconnect`` (the
        device goes away: :attr:`gone`, the :class:`Emulator` closes its pty; the chair rolls
        on until its command watchdog brakes it)
    """

    def __init__(self, chair: Backend, *, ts: float, watchdog_ms: float = 100.0,
                 watchdog_fixed: bool = False, counter_bits: int = 32, ticks_per_rev: int = 4096,
                 serial_number: int = 0x00C4A1, lockstep: bool = False,
                 faults: Sequence[tuple[str, float]] = ()) -> None:
        if not (isinstance(ts, (int, float)) and math.isfinite(ts) and 0 < ts <= 1):
            raise HardwareError(f"emulator: ts must be in (0, 1] s, got {ts!r}")
        self.chair = chair
        self.ts = float(ts)
        self.watchdog_ms = _check_watchdog_ms(watchdog_ms)
        self.watchdog_fixed = bool(watchdog_fixed) or self.watchdog_ms == 0
        self.info = DeviceInfo(PROTOCOL_VERSION, counter_bits, ticks_per_rev,
                               int(round(self.ts * 1e6)), serial_number)
        self.info.pack()  # validates the fields
        self._parser = FrameParser()
        self.command = _NEUTRAL  # what the drive applies now
        self.tripped = False
        self.latched = True  # motion refused until a neutral set-point (power-up, trip, Brake)
        self.last_setpoint: SetPoint | None = None
        self.setpoints = 0
        self.unexpected = 0
        self.watchdog_trips = 0
        self.frames_sent = 0
        self._last_feed: float | None = None
        self._tx_seq = 0
        self._k = 0  # index of the next period (frame) on the device's grid
        self.lockstep = bool(lockstep)
        self.skipped_periods = 0  # periods a late tick advanced without sending their frame
        # lock-step: set-points answered with no frame (the host's clock ends its wait at once)
        self.unanswered = Unanswered()
        g, lim = getattr(chair, "geometry", None), getattr(chair, "limits", None)
        self.encoder_faults = EncoderFaults(
            faults, counter_bits=counter_bits,
            jump=float(1 << 20) if g is None or lim is None else float(jump_ticks(g, lim, self.ts)))
        self.gone = False  # disconnected (the Emulator closes its port)
        self._gone_t = 0.0  # [s] device time it went away

    @classmethod
    def from_model(cls, model, *, seed: int = 0, watchdog_ms: float = 100.0,
                   watchdog_fixed: bool = False, lockstep: bool = False,
                   faults: Sequence[tuple[str, float]] = (), **sim_kwargs) -> "ChairDevice":
        """A device driving ``SimChair.from_model(model, seed=seed, **sim_kwargs)``."""
        from chairpilot.simulation.sim_chair import SimChair

        chair = SimChair.from_model(model, seed=seed, **sim_kwargs)
        g = chair.geometry
        return cls(chair, ts=model.ts, watchdog_ms=watchdog_ms, watchdog_fixed=watchdog_fixed,
                   counter_bits=g.counter_bits, ticks_per_rev=g.ticks_per_rev,
                   lockstep=lockstep, faults=faults)

    @property
    def stats(self) -> ParserStats:
        return self._parser.stats

    def start(self) -> None:
        """Power up: the chair configured and active, brakes on, drive latched."""
        self.chair.configure()
        self.chair.activate()
        if self.lockstep:
            self.chair.read(0.0, self.ts)  # the chair's state at t = 0: stepped per set-point

    def _frame(self, msg, *, corrupt: bool = False) -> bytes:
        """The next frame's wire bytes; ``corrupt``: its CRC's last bit flipped (before the
        stuffing, so the framing stays intact)."""
        if corrupt:
            body = bytearray(encode_body(msg.TYPE, msg.pack(), seq=self._tx_seq))
            body[-1] ^= 0x01
            out = bytes([FLAG]) + stuff(bytes(body)) + bytes([FLAG])
        else:
            out = encode_frame(msg, seq=self._tx_seq)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        return out

    def receive(self, data: bytes, *, now: float) -> bytes:
        """Handle the host's bytes received at time ``now`` [s]; return the answers to send."""
        out = []
        for frame in self._parser.feed(data):
            msg = frame.message
            if isinstance(msg, SetPoint):
                self._setpoint(msg, now)
                if self.lockstep:
                    answer = self.advance()
                    out.append(answer)
                    if not answer and not self.gone:  # (gone: told once the port is closed)
                        self.unanswered.add()
            elif isinstance(msg, Hello):
                self.unanswered.clear()  # a new session
                out.append(self._frame(self.info))
            elif isinstance(msg, WatchdogConfig):
                if not self.watchdog_fixed and msg.timeout_ms > 0:
                    self.watchdog_ms = msg.timeout_ms
                out.append(self._frame(WatchdogStatus(self.watchdog_ms, self.tripped)))
            elif isinstance(msg, WatchdogQuery):
                out.append(self._frame(WatchdogStatus(self.watchdog_ms, self.tripped)))
            elif isinstance(msg, Brake):
                self.command = _NEUTRAL
                self.latched = True
                self._last_feed = None
            else:
                self.unexpected += 1
        return b"".join(out)

    def _setpoint(self, sp: SetPoint, now: float) -> None:
        self.setpoints += 1
        self.last_setpoint = sp
        if not sp.enable:
            self.command = _NEUTRAL
            self.latched = False
            self.tripped = False
            self._last_feed = None
            return
        if self.latched:
            self.command = _NEUTRAL  # motion only after a neutral set-point re-armed the drive
            return
        self.command = Command(sp.u1, sp.u2, True)
        self._last_feed = now  # only motion set-points feed the watchdog

    def check_watchdog(self, now: float) -> bool:
        """Trip (brake and latch) when enabled and unfed for longer than the watchdog."""
        if (self.command.enable and self.watchdog_ms > 0 and self._last_feed is not None
                and now - self._last_feed > self.watchdog_ms * 1e-3):
            self.command = _NEUTRAL
            self.tripped = True
            self.latched = True
            self.watchdog_trips += 1
            self._last_feed = None
        return self.tripped

    def tick(self, *, now: float) -> bytes:
        """One free-running period at device time ``now`` [s] (since power-up): watchdog, advance
        the chair to the latest period boundary not after ``now``, emit its Encoder frame (stamped
        with that boundary), then apply the newest command.

        A late tick (``now`` several periods after the previous one) advances the chair by all
        the periods that went by, with the command it held, and sends one frame: the physics
        keep real time, and the host never receives a catch-up burst.
        """
        self.check_watchdog(now)
        k = max(self._k, int(math.floor(now / self.ts + 1e-6)))
        self.skipped_periods += k - self._k
        t = k * self.ts
        self._device_faults(t)
        m = self.chair.read(t, self.ts)
        self.chair.write(t, self.ts, self.command)
        self._k = k + 1
        return self._encoder(m, t)

    def advance(self) -> bytes:
        """Lock-step: apply the current command to the end of the period (exactly one period,
        or its rest after :meth:`hold_to`), return the Encoder frame at its end (called by
        :meth:`receive` for every SetPoint when ``lockstep``).

        Device time advances only with set-points here, so the command watchdog (which runs on
        device time) cannot trip in lock-step: H5 is exercised in the free-running mode.
        """
        t = self._k * self.ts
        self._device_faults(t)
        self.chair.write(t, self.ts, self.command)
        self._k += 1
        t = self._k * self.ts
        return self._encoder(self.chair.read(t, self.ts), t)

    def hold_to(self, t: float) -> bytes:
        """Lock-step, before the host reads at its time ``t`` [s]: hold the command up to
        ``t``, with the Encoder frame of every period's end on the way (returned; a host whose
        cycles overrun reads and sends late, and the firmware keeps its own period and streams
        on). The next SetPoint then holds its command to the end of the period ``t`` is in."""
        frames = []
        while (self._k + 1) * self.ts <= float(t) + 1e-9:
            frames.append(self.advance())
        if float(t) > self._k * self.ts + 1e-9:
            self._device_faults(self._k * self.ts)
            self.chair.write(self._k * self.ts, self.ts, self.command)
            self.chair.read(float(t), self.ts)
        return b"".join(frames)

    def _device_faults(self, t: float) -> None:
        """The scheduled faults of the chair and the link at device time ``t`` [s]."""
        ef = self.encoder_faults
        if ef.on("stuck_wheel", t) and getattr(self.chair, "_stuck", None) is None:
            getattr(self.chair, "stick_wheel")("right")  # a simulated chair's own fault
        if ef.on("disconnect", t) and not self.gone:
            self.gone, self._gone_t = True, t
        if (self.gone and self.command.enable and self.watchdog_ms > 0
                and t - self._gone_t > self.watchdog_ms * 1e-3):  # nobody feeds it now
            self.command, self.tripped, self.latched = _NEUTRAL, True, True
            self.watchdog_trips += 1

    def _encoder(self, m, t: float) -> bytes:
        ef = self.encoder_faults
        if not m.valid or self.gone or ef.on("encoder_dropout", t):
            return b""
        status = (STATUS_ENABLED if self.command.enable else STATUS_BRAKE)
        if self.tripped:
            status |= STATUS_WATCHDOG_TRIPPED
        mask = 0xFFFFFFFF
        right, left = m.ticks_right, m.ticks_left
        if self.encoder_faults:
            right, left = self.encoder_faults.apply(t, right, left)
        msg = Encoder(int(round(t * 1e6)), int(right) & mask, int(left) & mask, status)
        self.frames_sent += 1
        if ef.on("encoder_nan", t):  # a corrupted frame: its CRC's last bit flipped
            if self.lockstep:  # an answer with nothing valid in it: the host waits no longer
                self.unanswered.add()
            return self._frame(msg, corrupt=True)
        return self._frame(msg)


class Emulator:
    """Serve a :class:`ChairDevice` on a pseudo-terminal in real time (a background thread).

    Parameters
    ----------
    device : ChairDevice
    link : path, optional
        create this symlink to the pty device (replacing a stale symlink, never a file).
    lockstep : bool, optional
        override the device's timing mode (see the module docstring); default: the device's.

    Example
    -------
    ::

        with Emulator.from_model(load_model(), link="/tmp/chair") as emu:
            chair = SerialChair(emu.path, ts=0.02)
    """

    def __init__(self, device: ChairDevice, *, link: str | os.PathLike | None = None,
                 lockstep: bool | None = None) -> None:
        if lockstep is not None:
            device.lockstep = bool(lockstep)
        self.device = device
        self.link = None if link is None else Path(link)
        self.path: str | None = None
        self.error: BaseException | None = None
        self.overruns = 0
        self.longest_tick_gap_s = 0.0  # [s, wall] the longest time between two free-running ticks
        self.dropped_bytes = 0
        self.sent_bytes = 0  # written to the host
        self._t0 = 0.0  # [s, time.monotonic()] of the device's power-up
        self._master: int | None = None
        self._slave: int | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._inject: list[bytes] = []
        self._out = bytearray()  # bytes for the host not yet written
        self._lock = threading.Lock()

    @classmethod
    def from_model(cls, model, *, seed: int = 0, watchdog_ms: float = 100.0,
                   watchdog_fixed: bool = False, link=None, lockstep: bool = False,
                   faults: Sequence[tuple[str, float]] = (), **sim_kwargs) -> "Emulator":
        return cls(ChairDevice.from_model(model, seed=seed, watchdog_ms=watchdog_ms,
                                          watchdog_fixed=watchdog_fixed, lockstep=lockstep,
                                          faults=faults, **sim_kwargs),
                   link=link)

    # ------------------------------------------------------------------ life cycle

    def start(self) -> "Emulator":
        """Open the pty, power the device up and serve it in a thread; returns self."""
        if self._thread is not None:
            raise HardwareError("emulator: already started")
        if self.link is not None and self.link.exists() and not self.link.is_symlink():
            raise HardwareError(f"--port {self.link}: exists and is not a symlink; refusing to "
                                "replace it")
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no newline translation: a binary line
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.path = os.ttyname(slave)
        if self.link is not None:
            tmp = self.link.with_name(self.link.name + ".tmp")
            try:
                if tmp.is_symlink():
                    tmp.unlink()
                tmp.symlink_to(self.path)
                os.replace(tmp, self.link)
            except OSError as exc:
                self._close()
                raise HardwareError(f"--port {self.link}: cannot create the symlink "
                                    f"({exc.strerror})") from None
        self.device.start()
        self._stop.clear()
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._serve, name="chair-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the pty (the device disappears for the host)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)
        self._close()

    def device_time(self, clock):
        """The host backend's clock in lock-step with this emulator and the simulated ``clock``
        (:meth:`chairpilot.runtime.clock.SimClock.device_time`, told of unanswered requests)."""
        return clock.device_time(silence=self.device.unanswered.take)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def wait(self, timeout: float | None = None) -> None:
        """Block until stopped (or ``timeout`` [s] passed)."""
        self._stop.wait(timeout)

    def settle(self) -> None:
        """Handle every byte the host wrote before this call, from the host's thread (a read
        of the pty waits for the bytes the kernel still passes on, so none is left behind;
        the serving thread reads and handles under the same lock)."""
        with self._lock:
            self._drain()

    def hold_to(self, t: float) -> None:
        """Lock-step, from the host's thread before it reads at its simulated time ``t`` [s]:
        the host's bytes so far are handled (:meth:`settle`), the device holds its command up
        to then and the frames it streams on the way go out at once (``device.hold_to``; a
        host whose cycles overrun). :attr:`sent_bytes` counts what went out."""
        with self._lock:
            self._drain()
            self._out += self.device.hold_to(t)
            if self._out and self._master is not None:
                self._out = self._write(self._master, self._out)

    def inject(self, data: bytes) -> None:
        """Send raw bytes (noise) to the host, between two frames."""
        with self._lock:
            self._inject.append(bytes(data))

    def __enter__(self) -> "Emulator":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _close(self) -> None:
        for name in ("_master", "_slave"):
            fd = getattr(self, name)
            setattr(self, name, None)
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        if self.link is not None and self.link.is_symlink():
            try:
                if os.readlink(self.link) == self.path:
                    self.link.unlink()
            except OSError:
                pass

    # ------------------------------------------------------------------ the serving thread

    def _serve(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # recorded for the owner; the thread must not die silently
            self.error = exc
            self._stop.set()

    def _loop(self) -> None:
        dev, ts, master = self.device, self.device.ts, self._master
        assert master is not None, "_serve runs only after start() opened the pty"
        t0 = self._t0
        next_tick = last_tick = t0
        out = self._out
        while not self._stop.is_set():
            # bytes that arrived while this process was not scheduled are handled BEFORE the
            # tick: real firmware receives them on time, so its watchdog must not trip on them
            while True:
                with self._lock:  # (:meth:`hold_to` steps the device from the host's thread)
                    more = self._take_input(master)
                if more is None:
                    time.sleep(0.001)
                if not more:
                    break
            if getattr(dev, "gone", False):  # the device went away: its port closes
                self._close()
                dev.unanswered.add()
                return
            now = time.monotonic()
            if dev.lockstep:  # no timer: frames answer set-points, noise follows the answer
                next_tick = now + ts
            elif now >= next_tick:
                if dev._k:
                    self.longest_tick_gap_s = max(self.longest_tick_gap_s, now - last_tick)
                last_tick = now
                skipped = dev.skipped_periods
                out += dev.tick(now=now - t0)
                if dev.skipped_periods > skipped:  # late: periods went by without a frame
                    self.overruns += 1
                next_tick = t0 + dev._k * ts  # the next boundary of the device's grid
            with self._lock:
                for chunk in self._inject:  # noise after the frames of now, between two frames
                    out += chunk
                self._inject.clear()
                if out:
                    out = self._write(master, out)
            try:
                readable, _, _ = select.select([master], [], [], max(0.0, next_tick - now))
            except (OSError, ValueError):
                return  # the pty was closed under us
            if readable:
                continue  # read at the top of the loop

    def _drain(self) -> None:
        """Handle the host's bytes until none is left (the caller holds the lock)."""
        while self._master is not None and self._take_input(self._master):
            pass

    def _take_input(self, master: int) -> bool | None:
        """Read the host's bytes there are and handle them (the caller holds the lock): True
        when some were, False when none, None when the pty failed."""
        try:
            data = os.read(master, 4096)
        except BlockingIOError:
            return False
        except OSError:
            return None
        if not data:
            return False
        self._out += self.device.receive(data, now=time.monotonic() - self._t0)
        return True

    def _write(self, master: int, out: bytearray) -> bytearray:
        try:
            n = os.write(master, out)
        except BlockingIOError:
            n = 0
        except OSError:
            n = len(out)  # nobody listening
            self.dropped_bytes += n
        else:
            self.sent_bytes += n
        del out[:n]
        if len(out) > _MAX_BACKLOG:
            self.dropped_bytes += len(out)
            out.clear()
        return out
