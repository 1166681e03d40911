"""Fault injection for the simulated chair: ``NAME@SECONDS`` (``chairpilot simulate --fault``).

Faults act from loop time SECONDS on (the ``t`` the loop passes to ``read``/``write``):

* ``encoder_dropout`` -- no valid frame from then on: every frame has ``valid=False`` and repeats
  the last good counters (S2: controlled stop after 3T, latch at 25T).
* ``encoder_nan`` -- the frames decode to non-finite values: from then on ``ticks_right`` is
  ``float("nan")`` and ``ticks_left`` ``float("inf")`` (a corrupt decode modelled by giving the
  frame's values as floats; ``valid`` stays True, so only the runtime's value checks catch it:
  S3).
* ``encoder_jump`` -- the right counter jumps once by :data:`JUMP_FACTOR` times the physical
  maximum per period (a wheel whose rim runs at ``wheel_speed_max``) and keeps counting from
  there (S3: implausible increment).
* ``stuck_wheel`` -- the right wheel stops turning (the simulated chair then pivots about it:
  :meth:`chairpilot.simulation.sim_chair.SimChair.stick_wheel`; a backend without that method gets a frozen
  right counter instead).
* ``reversed_encoder`` -- the right wheel's encoder counts the wrong way from the onset (a
  swapped encoder channel after a repair, a wrongly set direction bit): each increment after
  the last frame before the onset is reported negated, modulo the counter width; the wheel
  itself keeps turning as commanded (S10: a wheel turning the wrong way).
* ``overrun`` -- from then on every cycle's work takes :data:`OVERRUN_CYCLE` T in total, i.e.
  longer than 1.5 T (S5). The loop's clock owns time, so this fault is delivered to the
  simulated clock: pass :meth:`FaultyBackend.delay_fn` (or :func:`overrun_delay_fn`) as
  ``chairpilot.runtime.clock.SimClock(ts, delay_fn=...)``.
* ``disconnect`` -- the device is gone: ``read`` and ``write`` raise
  :class:`chairpilot.hw_io.errors.HardwareError` as a closed port would (H4). The chair behind it keeps
  moving physically and is braked by its own command watchdog.
* ``encoder_freeze``, ``encoder_glitch``, ``swapped_encoders`` -- valid frames with frozen
  counters, one plausible counter jump (:data:`chairpilot.simulation.encoder_faults.GLITCH_TICKS`), the two
  counters swapped (:mod:`chairpilot.simulation.encoder_faults`, the same faults the emulators inject; S17).
* ``target_reverse`` -- the tracker commands a plausible -v_max (its turn rate unchanged);
* ``output_pinned`` -- the drive's first chair input is pinned at +u_max.
  These two act in the control step, on any backend: :class:`FaultyEngine` is the loop's
  ``engine`` (:func:`controller_engine`), told the time by the backend's reads.

:class:`FaultyBackend` wraps any backend and forwards everything else (``true_pose``, ...) to it.

Example
-------
>>> parse_fault("encoder_nan@12.5")
Fault(name='encoder_nan', t=12.5)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from chairpilot.hw_io.base import BackendContext, Command, Measurement
from chairpilot.simulation.encoder_faults import (COUNTER_FAULTS, ENCODER_FAULTS, GLITCH_TICKS,
                                                  JUMP_FACTOR, EncoderFaults, jump_ticks)
from chairpilot.hw_io.errors import HardwareError
from chairpilot.runtime.drive import drive_step
from chairpilot.runtime.tracker import tracker_step

__all__ = ["FAULT_NAMES", "CONTROL_FAULTS", "Fault", "FaultSpecError", "parse_fault",
           "parse_faults", "FaultyBackend", "FaultyEngine", "controller_engine",
           "overrun_delay_fn", "JUMP_FACTOR", "OVERRUN_CYCLE"]

#: the faults that act in the control step (:class:`FaultyEngine`), on any backend
CONTROL_FAULTS = ("target_reverse", "output_pinned")
FAULT_NAMES = ("encoder_dropout", "encoder_nan", "encoder_jump", "stuck_wheel",
               "reversed_encoder", "overrun", "disconnect", *ENCODER_FAULTS, *CONTROL_FAULTS)
OVERRUN_CYCLE = 1.8  # [T]


class FaultSpecError(HardwareError, ValueError):
    """A ``--fault`` specification is malformed."""


@dataclass(frozen=True)
class Fault:
    """One fault: its name (see :data:`FAULT_NAMES`) and onset ``t`` [s] of loop time."""

    name: str
    t: float


def parse_fault(spec: str) -> Fault:
    """Parse ``NAME@SECONDS``.

    Raises
    ------
    FaultSpecError
        one line naming the spec: missing ``@``, unknown name, or a time that is not a finite
        number >= 0.
    """
    if not isinstance(spec, str) or "@" not in spec:
        raise FaultSpecError(f"fault {spec!r}: expected NAME@SECONDS, e.g. encoder_dropout@10")
    name, _, when = spec.partition("@")
    name = name.strip()
    if name not in FAULT_NAMES:
        raise FaultSpecError(f"fault {spec!r}: unknown name {name!r} (expected one of "
                             f"{', '.join(FAULT_NAMES)})")
    try:
        t = float(when)
    except ValueError:
        raise FaultSpecError(f"fault {spec!r}: time {when.strip()!r} is not a number of "
                             "seconds") from None
    if not math.isfinite(t) or t < 0:
        raise FaultSpecError(f"fault {spec!r}: time must be a finite number >= 0 s, got {when!r}")
    return Fault(name, t)


def parse_faults(specs: Iterable[str]) -> tuple[Fault, ...]:
    """Parse several specs (e.g. repeated ``--fault``), sorted by onset."""
    return tuple(sorted((parse_fault(s) for s in specs), key=lambda f: f.t))


def overrun_delay_fn(faults: Sequence[Fault], ts: float, *, cycle: float = OVERRUN_CYCLE
                     ) -> Callable[[int, float], float] | None:
    """``delay_fn(k, t)`` for :class:`chairpilot.runtime.clock.SimClock`: each cycle's work takes
    ``cycle`` T from the onset of an ``overrun`` fault (the clock then starts the next cycle
    late, at once); None when there is no overrun fault."""
    onsets = [f.t for f in faults if f.name == "overrun"]
    if not onsets:
        return None
    t0, work = min(onsets), cycle * ts

    def delay(k: int, t: float) -> float:
        return work if t >= t0 - 1e-9 else 0.0
    return delay


_jump = jump_ticks  # (the parameter of FaultyBackend has its name)


class FaultyBackend(BackendContext):
    """Wrap ``backend`` and inject ``faults`` (see the module docstring).

    Parameters
    ----------
    backend : a Backend (the simulated chair, or any other)
    faults : Fault objects or ``NAME@SECONDS`` strings
    ts : period [s] (for the overrun delay)
    jump_ticks : size of the encoder jump [ticks]; default from the backend's geometry and
        limits when it has them (:data:`JUMP_FACTOR` x the physical maximum per period), else
        2**20.
    glitch_ticks : the ``encoder_glitch`` jump of the (right, left) counters [ticks]
    """

    def __init__(self, backend, faults: Iterable[Fault | str], *, ts: float = 0.02,
                 jump_ticks: int | None = None,
                 glitch_ticks: tuple[int, int] = GLITCH_TICKS):
        self.backend = backend
        self.faults = tuple(sorted((f if isinstance(f, Fault) else parse_fault(f)
                                    for f in faults), key=lambda f: f.t))
        self.ts = float(ts)
        if jump_ticks is None:
            g, lim = getattr(backend, "geometry", None), getattr(backend, "limits", None)
            if g is not None and lim is not None:
                jump_ticks = _jump(g, lim, self.ts)
            else:
                jump_ticks = 1 << 20
        self.jump_ticks = int(jump_ticks)
        self._onset = {f.name: f.t for f in reversed(self.faults)}  # earliest per name
        self._last: Measurement | None = None
        self._frozen_right: int | None = None
        self._stuck_applied = False
        self.injected: dict[str, float] = {}
        # the counter arithmetic as the emulators apply it at their device boundary (the
        # other faults: here)
        bits = getattr(getattr(backend, "geometry", None), "counter_bits", 32)
        self._encoder = EncoderFaults(((f.name, f.t) for f in self.faults
                                       if f.name in ENCODER_FAULTS + COUNTER_FAULTS),
                                      counter_bits=bits, glitch_ticks=glitch_ticks,
                                      jump=self.jump_ticks)
        self.t_now = 0.0  # the loop time of the last read (for FaultyEngine)

    def __getattr__(self, name):  # forward true_pose, true_velocity, t, geometry, ...
        if name == "backend":
            raise AttributeError(name)
        return getattr(self.backend, name)

    @property
    def fault_time_s(self) -> float | None:
        """Onset of the first fault [s] (None without faults)."""
        return self.faults[0].t if self.faults else None

    def delay_fn(self, k: int, t: float) -> float:
        """The overrun fault for ``chairpilot.runtime.clock.SimClock(delay_fn=...)``."""
        fn = overrun_delay_fn(self.faults, self.ts)
        return fn(k, t) if fn is not None else 0.0

    def _on(self, name: str, t: float) -> bool:
        t0 = self._onset.get(name)
        on = t0 is not None and t >= t0 - 1e-9
        if on and name not in self.injected:
            self.injected[name] = t
        return on

    # ------------------------------------------------------------------ Backend Protocol

    def configure(self) -> None:
        self.backend.configure()

    def activate(self) -> None:
        self.backend.activate()

    def deactivate(self) -> None:
        self.backend.deactivate()

    def read(self, t: float, dt: float) -> Measurement:
        self.t_now = t
        if self._on("stuck_wheel", t) and not self._stuck_applied:
            self._stuck_applied = True
            if hasattr(self.backend, "stick_wheel"):
                self.backend.stick_wheel("right")
            elif self._last is not None:
                self._frozen_right = self._last.ticks_right
        m = self.backend.read(t, dt)  # physics keeps going whatever the link does
        self._link(t)
        if self._frozen_right is not None:
            m = Measurement(m.t, self._frozen_right, m.ticks_left, m.seq, m.valid)
        if self._encoder:
            right, left = self._encoder.apply(t, m.ticks_right, m.ticks_left)
            m = Measurement(m.t, right, left, m.seq, m.valid)
            for name, t0 in self._encoder.injected.items():
                self.injected.setdefault(name, t0)
        if self._on("encoder_dropout", t):
            last = self._last
            if last is None:
                return Measurement(m.t, m.ticks_right, m.ticks_left, m.seq, False)
            return Measurement(last.t, last.ticks_right, last.ticks_left, last.seq, False)
        if self._on("encoder_nan", t):
            return Measurement(m.t, math.nan, math.inf, m.seq, True)  # type: ignore[arg-type]
        self._last = m
        return m

    def _link(self, t: float) -> None:
        """The ``disconnect`` fault: the link is gone from its onset on (reads and writes)."""
        if self._on("disconnect", t):
            raise HardwareError("simulated chair: device disconnected (fault injection)")

    def write(self, t: float, dt: float, command: Command) -> None:
        self._link(t)
        self.backend.write(t, dt, command)


class FaultyEngine:
    """The loop's control step (``chairpilot.runtime.loop.LoopConfig.engine``) with the control faults
    of :data:`CONTROL_FAULTS` from their onsets on: ``target_reverse`` (the tracker's speed
    target -v_max, a plausible value) and ``output_pinned`` (the first chair input +u_max).

    Parameters
    ----------
    faults : Fault objects (others than the control faults are ignored)
    v_max [m/s], u_max : the chair's limits
    now : the loop time [s] of the current period (the backend's last read)
    engine : the engine to wrap (None: the Python kernels)
    """

    def __init__(self, faults: Iterable[Fault], *, v_max: float, u_max: Sequence[float],
                 now: Callable[[], float], engine=None):
        self.onset = {f.name: f.t for f in sorted(faults, key=lambda f: -f.t)
                      if f.name in CONTROL_FAULTS}
        self.v_max = float(v_max)
        self.u_max = float(u_max[0])
        self.now = now
        self.engine = engine

    def _on(self, name: str) -> bool:
        t0 = self.onset.get(name)
        return t0 is not None and self.now() >= t0 - 1e-9

    def check(self, design, coeffs) -> None:
        if self.engine is not None:
            self.engine.check(design, coeffs)

    def track(self, gains, pose, ref):
        track = tracker_step if self.engine is None else self.engine.track
        v, w = track(gains, pose, ref)
        return (-self.v_max, w) if self._on("target_reverse") else (v, w)

    def drive_step(self, coeffs, state, target, measured, *, learn: bool = True):
        step = drive_step if self.engine is None else self.engine.drive_step
        u, state = step(coeffs, state, target, measured, learn=learn)
        if self._on("output_pinned"):
            u = np.array([self.u_max, float(u[1])])
        return u, state


def controller_engine(faults: Sequence[Fault], backend: FaultyBackend, limits, engine=None):
    """The loop's engine for ``faults``: a :class:`FaultyEngine` told the time by
    ``backend``'s reads when a control fault is among them, else ``engine`` unchanged."""
    if not any(f.name in CONTROL_FAULTS for f in faults):
        return engine
    return FaultyEngine(faults, v_max=limits.v_max, u_max=limits.u_max,
                        now=lambda: backend.t_now, engine=engine)
