"""Encoder faults that keep every frame valid, for the simulated chair and the emulators
(``--fault NAME@SECONDS``; SAFETY S17).

Each acts on the two counters a device reports, from its onset on (time of the device, or the
loop's ``t`` in the simulation):

* ``encoder_freeze`` -- both counters keep the values of the last frame before the onset (a
  broken encoder or cable behind a controller that keeps streaming valid frames);
* ``encoder_glitch`` -- at the onset the counters jump once by ``glitch_ticks`` (default: the
  right one by :data:`GLITCH_TICKS`, a jump below the per-period plausibility limit) and keep
  counting from there;
* ``swapped_encoders`` -- the right counter reports the left wheel and the left counter the
  right one (a swapped connector after a repair); the chair itself is unchanged.

and, at the device boundary of the emulators (the faults of :mod:`chairpilot.simulation.faults`
as a device shows them):

* ``encoder_jump`` -- at the onset the right counter jumps once by ``jump`` (a bit-flip-sized
  jump, beyond the per-period plausibility limit) and keeps counting from there;
* ``reversed_encoder`` -- the right counter counts the other way from the last value reported
  before the onset (modulo the counter's wrap).

The device faults that are no counter arithmetic (``stuck_wheel``, ``encoder_dropout``,
``encoder_nan``, ``disconnect``; :data:`DEVICE_FAULTS`) are only scheduled here: an emulator
asks :meth:`EncoderFaults.on` and shows them in its own protocol.

:class:`EncoderFaults` is pure bookkeeping: ``apply(t, right, left)`` returns the counters to
report. The counters wrap at ``counter_bits``; an ODrive reports positions as floats and
passes ``counter_bits=None`` (no wrap).

Example
-------
>>> f = EncoderFaults([("encoder_freeze", 1.0)], counter_bits=32)
>>> f.apply(0.98, 10, 20), f.apply(1.0, 15, 25), f.apply(1.02, 30, 40)
((10, 20), (10, 20), (10, 20))
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

from chairpilot.hw_io.errors import HardwareError

__all__ = ["ENCODER_FAULTS", "COUNTER_FAULTS", "DEVICE_FAULTS", "GLITCH_TICKS", "JUMP_FACTOR",
           "EncoderFaults", "jump_ticks", "parse_encoder_faults"]

ENCODER_FAULTS = ("encoder_freeze", "encoder_glitch", "swapped_encoders")
#: the counter faults of :mod:`chairpilot.simulation.faults` applied at a device's boundary
COUNTER_FAULTS = ("encoder_jump", "reversed_encoder")
#: the other faults an emulator shows in its protocol (scheduled here: :meth:`EncoderFaults.on`)
DEVICE_FAULTS = ("stuck_wheel", "encoder_dropout", "encoder_nan", "disconnect")
#: the default glitch: the right counter jumps by this many ticks once (on the paper's chair
#: 1.4 m/s of rim speed in one period -- ~70 m/s^2 -- yet below the increment bound of S3)
GLITCH_TICKS = (107, 0)
#: the ``encoder_jump``: this many times the counts of the physical maximum per period
JUMP_FACTOR = 25.0


def jump_ticks(geometry, limits, ts: float) -> int:
    """The ``encoder_jump`` [ticks]: :data:`JUMP_FACTOR` times the counts of one period of the
    right wheel's rim at ``limits.wheel_speed_max`` (beyond the plausibility limit of S3)."""
    per = limits.wheel_speed_max / (math.pi * geometry.d_right) * geometry.ticks_per_rev * ts
    return int(math.ceil(JUMP_FACTOR * per))


def parse_encoder_faults(specs: Sequence[str]) -> list[tuple[str, float]]:
    """``NAME@SECONDS`` specs of :data:`ENCODER_FAULTS` (``chairpilot emulate --fault``) as
    (name, t) pairs; a malformed one is refused in one line."""
    out = []
    for spec in specs:
        name, _, when = str(spec).partition("@")
        try:
            t = float(when)
        except ValueError:
            t = math.nan
        if name.strip() not in ENCODER_FAULTS or not (math.isfinite(t) and t >= 0):
            raise HardwareError(f"--fault {spec!r}: expected NAME@SECONDS with NAME one of "
                                f"{', '.join(ENCODER_FAULTS)} and SECONDS >= 0")
        out.append((name.strip(), t))
    return out


class EncoderFaults:
    """Apply the encoder faults ``faults`` ((name, onset [s]) pairs; other names are ignored)
    to the counters a device reports."""

    def __init__(self, faults: Iterable[tuple[str, float]], *, counter_bits: int | None = 32,
                 glitch_ticks: tuple[float, float] = GLITCH_TICKS, jump: float = 1 << 20):
        self.onset: dict[str, float] = {}
        for name, t in faults:
            if name in ENCODER_FAULTS + COUNTER_FAULTS + DEVICE_FAULTS:
                self.onset[name] = min(float(t), self.onset.get(name, float("inf")))
        self.span = None if counter_bits is None else 1 << int(counter_bits)
        self.glitch = (glitch_ticks[0], glitch_ticks[1])
        self._last: tuple[float, float] | None = None  # the last counters reported
        self._frozen: tuple[float, float] | None = None
        self.jump = jump  # the right counter's encoder_jump (counts of the device)
        self._origin: float | None = None  # the right counter the reversal mirrors about
        self.injected: dict[str, float] = {}

    def __bool__(self) -> bool:
        return bool(self.onset)

    def on(self, name: str, t: float) -> bool:
        """Whether fault ``name`` acts at time ``t`` [s] (noted as injected from then on)."""
        return self._on(name, t)

    def _on(self, name: str, t: float) -> bool:
        t0 = self.onset.get(name)
        on = t0 is not None and t >= t0 - 1e-9
        if on and name not in self.injected:
            self.injected[name] = t
        return on

    def _wrap(self, x):
        return x % self.span if self.span is not None else x

    def apply(self, t: float, right, left):
        """The counters to report at time ``t`` [s] for the true counters (right, left)."""
        if self._on("swapped_encoders", t):
            right, left = left, right
        if self._on("reversed_encoder", t):
            if self._origin is None:
                self._origin = self._last[0] if self._last is not None else right
            right = self._wrap(2 * self._origin - right)
        if self._on("encoder_jump", t):
            right = self._wrap(right + self.jump)
        if self._on("encoder_glitch", t):
            right = self._wrap(right + self.glitch[0])
            left = self._wrap(left + self.glitch[1])
        if self._on("encoder_freeze", t):
            if self._frozen is None:
                self._frozen = self._last if self._last is not None else (right, left)
            return self._frozen
        self._last = (right, left)
        return right, left
