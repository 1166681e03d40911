"""The user's input: a joystick (Linux evdev), a recorded stream (CSV) or the WHILL's own stick.

Every source gives, once per period, a :class:`UserInput`: the deflection (x forward, y left,
both in [-1, 1], after the deadzone), whether it is **neutral** (within the deadzone: S6's
neutral input comes from here, S15) and whether the device is still **present** (a device that
disappears stops the chair). The pure part is :func:`shape`: the deadzone, and the rule that a
stream (CSV, the WHILL's data sets) silent for more than ``silence_s`` (0.2 s) is neutral -- not
an evdev device, which reports changes only (its silence is a stick held still). The sources are
the imperative shell (non-blocking reads, never waiting for the device):

* :class:`EvdevJoystick` -- ``--input joystick:/dev/input/eventN``: ``struct input_event``
  records (``llHHi``: time, type, code, value) read with ``os.read`` in non-blocking mode from
  the device (a USB HID gamepad, as the Wheelchair Digital Interface proposes); the axes come
  from the model file's ``[input]``: ``x_axis`` (default ``"-ABS_Y"``: the stick pushed away,
  which evdev reports as negative ABS_Y, is forward), ``y_axis`` (default ``"-ABS_X"``: left),
  ``scale`` (the raw value of a full deflection, default 32767), ``deadzone`` (default 0.1 of
  full deflection, radial). evdev reports changes only: a held stick sends nothing, so the
  last reported position (the device's state) holds while the device is there, however long
  it is silent; ``ENODEV`` (unplugged), any other read error, or an end of file (a pipe whose
  writer went away) is a device that disappeared. The state is read from the device
  (``EVIOCGABS``) at opening (a stick already held) and after ``SYN_DROPPED`` (the kernel's
  buffer overflowed: changes were lost); where it cannot be read (a pipe), a lost change makes
  the position neutral until the axis reports again -- a release that was dropped never leaves
  the chair driving.
* :class:`CsvInput` -- ``--input csv:FILE``: rows ``t,x,y`` (t [s] of loop time from the start
  of the run, non-decreasing; x, y in [-1, 1]); the newest row not later than the loop time is
  the input; the gaps between rows longer than 0.2 s, and the time after the last row, are
  neutral.
* :class:`WhillJoystick` -- ``--input whill`` on the WHILL backend: the joystick the chair
  reports in every data set 1 (``WhillChair.joystick()``: front and side in [-100, 100], side >
  0 to the right); silent (no data set) for more than 0.2 s is neutral, a backend that faulted
  is a device gone.

:func:`open_input` builds a source from the ``--input`` text. Bad input is one line naming the
file, the row or key and the value (:class:`chairpilot.runtime.errors.ModelError`).

Example
-------
>>> cfg = InputConfig(deadzone=0.1)
>>> shape(cfg, InputSample(t=0.0, x=0.05, y=0.0), t=0.1, present=True).neutral
True
>>> u = shape(cfg, InputSample(t=0.0, x=1.0, y=0.0), t=0.1, present=True)
>>> u.x, u.neutral
(1.0, False)
>>> shape(cfg, InputSample(t=0.0, x=1.0, y=0.0), t=0.3, present=True).neutral  # silent
True
>>> shape(cfg, InputSample(t=0.0, x=1.0, y=0.0), t=3.0, present=True, held=True).x  # evdev
1.0
"""

from __future__ import annotations

import errno
import fcntl
import math
import os
import stat
import struct
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, Protocol

from .errors import ChairpilotError, ModelError

__all__ = ["InputConfig", "InputSample", "UserInput", "InputSource", "ABS_CODES", "EVENT",
           "EV_ABS", "SYN_DROPPED", "eviocgabs", "shape", "input_config", "input_config_from_file", "EvdevJoystick",
           "CsvInput", "WhillJoystick", "open_input", "NO_INPUT"]

#: ``struct input_event`` on Linux: struct timeval (two longs), type, code (u16), value (s32)
EVENT = struct.Struct("llHHi")
EV_SYN, EV_KEY, EV_ABS = 0, 1, 3
SYN_REPORT, SYN_DROPPED = 0, 3
#: ``struct input_absinfo``: value, minimum, maximum, fuzz, flat, resolution (s32 each)
ABSINFO = struct.Struct("6i")


def eviocgabs(code: int) -> int:
    """The ioctl request ``EVIOCGABS(code)``: _IOR('E', 0x40 + code, struct input_absinfo)."""
    return (2 << 30) | (ABSINFO.size << 16) | (ord("E") << 8) | (0x40 + code)
ABS_CODES = {"ABS_X": 0, "ABS_Y": 1, "ABS_Z": 2, "ABS_RX": 3, "ABS_RY": 4, "ABS_RZ": 5,
             "ABS_THROTTLE": 6, "ABS_RUDDER": 7, "ABS_WHEEL": 8, "ABS_GAS": 9, "ABS_BRAKE": 10,
             "ABS_HAT0X": 16, "ABS_HAT0Y": 17}
SILENCE_S = 0.2


@dataclass(frozen=True, kw_only=True)
class InputConfig:
    """The ``[input]`` section: axes (an ABS_* name, a leading "-" inverts it), ``deadzone``
    (fraction of full deflection, radial), ``scale`` (raw value of a full deflection), and the
    silence after which a stream is neutral [s]."""

    x_axis: str = "-ABS_Y"
    y_axis: str = "-ABS_X"
    deadzone: float = 0.1
    scale: float = 32767.0
    silence_s: float = SILENCE_S

    def axis(self, which: str) -> tuple[int, float]:
        """(ABS code, sign) of ``x_axis`` or ``y_axis``."""
        name = self.x_axis if which == "x" else self.y_axis
        sign = -1.0 if name.startswith("-") else 1.0
        return ABS_CODES[name.lstrip("-+")], sign


class InputSample(NamedTuple):
    """A deflection (x forward, y left, in [-1, 1]) received at loop time ``t`` [s]."""

    t: float
    x: float
    y: float


class UserInput(NamedTuple):
    """The user's input this period: deflection after the deadzone, neutral, device present,
    and why it is gone ("" while present)."""

    x: float = 0.0
    y: float = 0.0
    neutral: bool = True
    present: bool = True
    gone: str = ""


NO_INPUT = UserInput()  # the loop without an input device: neutral, as before


def shape(config: InputConfig, sample: InputSample | None, *, t: float, present: bool,
          gone: str = "", held: bool = False) -> UserInput:
    """The :class:`UserInput` of the newest sample at loop time ``t`` [s] (pure).

    Absent device: zero, not neutral, not present. No sample, a non-finite one, or -- for a
    stream (``held`` False: every sample is a message, and messages stopped) -- a sample older
    than ``silence_s``: zero and neutral. ``held``: the sample is the device's state, which it
    reports only when it changes (evdev): its age does not matter, a stick held deflected stays
    deflected while the device is there. Otherwise the radial deadzone: within it zero and
    neutral; beyond, the deflection rescaled so that the deadzone's edge is 0 and full
    deflection is 1 (clipped to the unit circle).
    """
    if not present:
        return UserInput(0.0, 0.0, False, False, gone or "the input device disappeared")
    if sample is None or (not held and t - sample.t > config.silence_s):
        return NO_INPUT
    x, y = float(sample.x), float(sample.y)
    if not (math.isfinite(x) and math.isfinite(y)):
        return NO_INPUT
    r = math.hypot(x, y)
    dz = config.deadzone
    if r <= dz:
        return NO_INPUT
    k = min(1.0, (r - dz) / (1.0 - dz)) / r
    return UserInput(x * k, y * k, False, True, "")


class InputSource(Protocol):
    """What the loop reads once per period: ``poll(t)`` (non-blocking) -> UserInput."""

    def poll(self, t: float) -> UserInput: ...


# --------------------------------------------------------------------------- [input]

def input_config(table: Any, *, source: str = "<model>") -> InputConfig:
    """Validate an ``[input]`` table (a dict) into an :class:`InputConfig`."""
    if not isinstance(table, dict):
        raise ModelError(f"{source}: [input] must be a table")
    known = ("x_axis", "y_axis", "deadzone", "scale")
    for k in table:
        if k not in known:
            raise ModelError(f"{source}: [input] {k}: unknown key (expected one of "
                             f"{', '.join(known)})")
    out: dict[str, Any] = {}
    for k in ("x_axis", "y_axis"):
        if k in table:
            v = table[k]
            if not isinstance(v, str) or v.lstrip("-+") not in ABS_CODES:
                raise ModelError(f"{source}: [input] {k} = {v!r} is not an axis (expected one "
                                 f"of {', '.join(ABS_CODES)}, optionally with a leading -)")
            out[k] = v
    for k, lo, hi in (("deadzone", 0.0, 0.5), ("scale", 1.0, 1e9)):
        if k in table:
            v = table[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and lo <= v <= hi):
                raise ModelError(f"{source}: [input] {k} = {v!r} is outside [{lo:g}, {hi:g}]")
            out[k] = float(v)
    cfg = InputConfig(**out)
    if cfg.axis("x")[0] == cfg.axis("y")[0]:
        raise ModelError(f"{source}: [input] x_axis and y_axis are the same axis")
    return cfg


def input_config_from_file(path: str | Path | None) -> InputConfig:
    """The ``[input]`` section of a model file (defaults when absent or no file)."""
    if path is None:
        return InputConfig()
    try:
        doc = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ModelError(f"{path}: cannot read the model file ({e})") from None
    return input_config(doc["input"], source=str(path)) if "input" in doc else InputConfig()


# --------------------------------------------------------------------------- sources

class EvdevJoystick:
    """A Linux evdev device (or a pipe / file of ``input_event`` records), read non-blocking."""

    def __init__(self, path: str | Path, config: InputConfig = InputConfig()):
        self.path = str(path)
        self.config = config
        try:
            self._fd: int | None = os.open(self.path, os.O_RDONLY | os.O_NONBLOCK)
        except OSError as e:
            raise ChairpilotError(f"--input joystick:{self.path}: cannot open the device "
                                  f"({e.strerror or e})") from None
        self._regular = stat.S_ISREG(os.fstat(self._fd).st_mode)
        self._codes = (config.axis("x"), config.axis("y"))
        self._raw = [0.0, 0.0]
        self._buf = b""
        self._t: float | None = None
        self._dropped = False  # after SYN_DROPPED, until the next SYN_REPORT
        self.gone = ""
        self.events = 0
        if self._state():
            self._t = 0.0  # the device's state at opening: a stick already held counts

    def poll(self, t: float) -> UserInput:
        """Read every record available now (never blocks) and shape the position."""
        if not self.gone:
            self._drain(t)
        if self.gone:
            return shape(self.config, None, t=t, present=False, gone=self.gone)
        (_, sx), (_, sy) = self._codes
        s = self.config.scale
        sample = None if self._t is None else InputSample(
            self._t, max(-1.0, min(1.0, sx * self._raw[0] / s)),
            max(-1.0, min(1.0, sy * self._raw[1] / s)))
        return shape(self.config, sample, t=t, present=True, held=True)

    def _drain(self, t: float) -> None:
        assert self._fd is not None
        while True:
            try:
                data = os.read(self._fd, EVENT.size * 64)
            except BlockingIOError:
                return
            except OSError as e:
                self._lost(f"the input device {self.path} disappeared ("
                           f"{errno.errorcode.get(e.errno or 0, e.strerror)})")
                return
            if not data:
                if not self._regular:
                    self._lost(f"the input device {self.path} disappeared (end of stream)")
                return
            self._buf += data
            n = len(self._buf) // EVENT.size * EVENT.size
            for _, _, typ, code, value in EVENT.iter_unpack(self._buf[:n]):
                self._event(typ, code, value, t)
            self._buf = self._buf[n:]

    def _event(self, typ: int, code: int, value: int, t: float) -> None:
        if typ == EV_SYN and code == SYN_DROPPED:
            # changes were lost: the position is unknown (neutral) until the state is read
            # again, and the events up to the next report are an incomplete frame
            self._dropped = True
            self._raw = [0.0, 0.0]
            return
        if typ == EV_SYN and code == SYN_REPORT and self._dropped:
            self._dropped = False
            self._state()
            return
        if typ != EV_ABS or self._dropped:
            return
        self.events += 1
        for i, (c, _) in enumerate(self._codes):
            if code == c:
                self._raw[i] = float(value)
                self._t = t

    def _state(self) -> bool:
        """Read the axes' current values from the device (EVIOCGABS); False where it cannot
        be (not an evdev device: a pipe, a pty, a file)."""
        assert self._fd is not None
        raw = []
        for code, _ in self._codes:
            try:
                info = fcntl.ioctl(self._fd, eviocgabs(code), bytes(ABSINFO.size))
            except OSError:
                return False
            raw.append(float(ABSINFO.unpack(info)[0]))
        self._raw = raw
        return True

    def _lost(self, why: str) -> None:
        self.gone = why
        self.close()

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class CsvInput:
    """A stream ``t,x,y`` read whole at start-up (validated) and replayed on the loop's time."""

    def __init__(self, path: str | Path, config: InputConfig = InputConfig()):
        self.path = str(path)
        self.config = config
        self.rows = _read_stream(Path(path))
        self._i = -1

    @property
    def duration(self) -> float:
        """Time of the last row [s]."""
        return self.rows[-1][0]

    def poll(self, t: float) -> UserInput:
        rows = self.rows
        while self._i + 1 < len(rows) and rows[self._i + 1][0] <= t + 1e-9:
            self._i += 1
        sample = None if self._i < 0 else InputSample(*rows[self._i])
        return shape(self.config, sample, t=t, present=True)


def _read_stream(p: Path) -> list[tuple[float, float, float]]:
    if not p.is_file():
        raise ModelError(f"{p}: no such input stream (or not a regular file)")
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise ModelError(f"{p}: cannot read the input stream ({e})") from None
    body = [(i + 1, ln.strip()) for i, ln in enumerate(lines)
            if ln.strip() and not ln.lstrip().startswith("#")]
    if not body or [c.strip() for c in body[0][1].split(",")] != ["t", "x", "y"]:
        raise ModelError(f"{p}: line {body[0][0] if body else 1}: the header must be t,x,y")
    rows: list[tuple[float, float, float]] = []
    for lineno, line in body[1:]:
        cells = line.split(",")
        if len(cells) != 3:
            raise ModelError(f"{p}: line {lineno}: expected 3 values (t,x,y), got {len(cells)}")
        try:
            t, x, y = (float(c) for c in cells)
        except ValueError:
            raise ModelError(f"{p}: line {lineno}: {line!r} is not three numbers") from None
        if not all(math.isfinite(v) for v in (t, x, y)) or t < 0.0:
            raise ModelError(f"{p}: line {lineno}: t must be finite and >= 0, x and y finite")
        for name, v in (("x", x), ("y", y)):
            if abs(v) > 1.0:
                raise ModelError(f"{p}: line {lineno}: {name} = {v:g} is outside [-1, 1]")
        if rows and t < rows[-1][0]:
            raise ModelError(f"{p}: line {lineno}: t = {t:g} goes back in time "
                             f"(previous {rows[-1][0]:g})")
        rows.append((t, x, y))
    if not rows:
        raise ModelError(f"{p}: no rows after the header t,x,y")
    return rows


class WhillJoystick:
    """The WHILL's own joystick (data set 1), from the backend's ``joystick()``: ``(front,
    side)`` in [-100, 100] of the newest data set and its sequence number, or None."""

    def __init__(self, backend, config: InputConfig = InputConfig()):
        self.backend = backend
        self.config = config
        self._seq: int | None = None
        self._sample: InputSample | None = None

    def poll(self, t: float) -> UserInput:
        fault = getattr(self.backend, "fault_reason", None)
        if fault:
            return shape(self.config, None, t=t, present=False,
                         gone=f"the WHILL's joystick is gone ({fault})")
        j = self.backend.joystick()
        if j is not None:
            front, side, seq = j
            if seq != self._seq:
                self._seq = seq
                self._sample = InputSample(t, max(-1.0, min(1.0, front / 100.0)),
                                           max(-1.0, min(1.0, -side / 100.0)))
        return shape(self.config, self._sample, t=t, present=True)


def open_input(spec: str, *, config: InputConfig = InputConfig(), backend=None
               ) -> InputSource:
    """The source of ``--input``: ``joystick:DEV``, ``csv:FILE`` or ``whill``."""
    kind, _, arg = spec.partition(":")
    if kind == "joystick" and arg:
        return EvdevJoystick(arg, config)
    if kind == "csv" and arg:
        return CsvInput(arg, config)
    if kind == "whill" and not arg:
        if backend is None or not hasattr(backend, "joystick"):
            raise ChairpilotError("--input whill needs --backend whill (the chair's own "
                                  "joystick comes in its data set 1)")
        return WhillJoystick(backend, config)
    raise ChairpilotError(f"--input {spec!r}: expected joystick:DEV, csv:FILE or whill")
