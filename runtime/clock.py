"""Clocks for the loop: the real monotonic clock and a deterministic simulated one.

Both pace a loop at a fixed period T and share one policy (S5: "the loop never catches
up by bursting commands"):

* the next cycle is due one period after the start of the current one;
* if the current cycle ran late (the work took longer than T), the next cycle starts **at once**
  and the schedule is re-anchored there; the deadlines that went by are *skipped* and counted
  (``missed``), never made up by a burst of short cycles. So two cycle starts are never closer
  than T, and a cycle's length (start to start) is max(T, work time).

Times are loop times [s] from :meth:`start` (0.0). :class:`SimClock` only moves when told:
:meth:`SimClock.wait_next` jumps to the next due time, :meth:`SimClock.inject_delay` simulates
work that takes time (overruns, fault injection), and an optional ``delay_fn(k, t)`` adds work
time to cycle k automatically.

Example
-------
>>> c = SimClock(0.02)
>>> c.start().t
0.0
>>> c.inject_delay(0.05)          # this cycle's work takes 2.5 T
>>> tick = c.wait_next()
>>> round(tick.t, 6), tick.missed, round(tick.cycle, 6)
(0.05, 1, 0.05)

The device backends keep their own time on a :class:`DeviceClock` (``now``, ``sleep``,
``wait``): their time-outs, stale-data ages and silence judgements. :data:`WALL_TIME` is the
monotonic wall clock (a real chair); :meth:`SimClock.device_time` is the lock-step view of a
simulated clock, for a device emulator that answers every request at once: a wait then never
ends on wall time while an answer is on its way, and it costs its full time-out in simulated
time only when the emulator says no answer is coming (:class:`LockstepTime`). So what a
backend judges in lock-step does not depend on how busy the machine is.

>>> sim = SimClock(0.02)
>>> dev = sim.device_time(silence=lambda: True)   # an emulator that says "no answer"
>>> dev.wait(lambda seconds: None, 0.01) is None, round(dev.now(), 6)
(True, 0.01)
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol, TypeVar

_R = TypeVar("_R")

__all__ = ["Tick", "RealClock", "SimClock", "DeviceClock", "WallTime", "WALL_TIME",
           "LockstepTime"]

_SLEEP_RESOLUTION = 1e-6  # [s] closer than this to the due time counts as due
# a wake-up later than this fraction of T after the due time is reported as a late start
# (smaller oversleeps are the sleep's ordinary jitter and keep the schedule anchored)
_OVERSLEEP_FRACTION = 0.25


@dataclass(frozen=True, slots=True)
class Tick:
    """The start of one cycle.

    Attributes
    ----------
    t : loop time of the cycle start [s]
    k : cycle index (0 for the first)
    missed : whole periods skipped before this cycle (0 when on time or late by less than T)
    cycle : time since the previous cycle start [s] (0.0 for the first)
    late : how much later than due this cycle started [s] (0.0 when on time)
    """

    t: float
    k: int
    missed: int
    cycle: float
    late: float


class _Schedule:
    """The shared pacing policy over an abstract time source."""

    def __init__(self, period: float):
        period = float(period)
        if not (math.isfinite(period) and period > 0.0):
            raise ValueError(f"clock period must be a positive number of seconds, got {period!r}")
        self.period = period
        self._start: float | None = None  # loop time of the current cycle's start
        self._due = 0.0
        self._k = 0
        self.missed_total = 0
        self.late_cycles = 0

    def _overslept(self, tick: Tick, actual: float) -> Tick:
        """Move the current cycle's start from ``tick.t`` to the later ``actual`` loop time."""
        late = tick.late + (actual - tick.t)
        missed = int(math.floor(late / self.period + 1e-9))
        self.missed_total += missed - tick.missed
        if tick.late == 0.0:
            self.late_cycles += 1
        previous = tick.t - tick.cycle
        self._start, self._due = actual, actual + self.period
        return Tick(actual, tick.k, missed, actual - previous, late)

    def _first(self) -> Tick:
        self._start, self._due, self._k = 0.0, self.period, 0
        return Tick(0.0, 0, 0, 0.0, 0.0)

    def _next(self, now: float) -> tuple[float, Tick]:
        """(time to wait until, tick) for a call at loop time ``now``."""
        if self._start is None:
            raise RuntimeError("clock not started: call start() first")
        due = self._due
        if now <= due:
            t, missed, late = due, 0, 0.0
        else:  # late: start now, skip (and count) the deadlines that went by
            t, late = now, now - due
            missed = int(math.floor(late / self.period + 1e-9))
            self.missed_total += missed
            self.late_cycles += 1
        tick = Tick(t, self._k + 1, missed, t - self._start, late)
        self._start, self._due, self._k = t, t + self.period, self._k + 1
        return t, tick


class RealClock(_Schedule):
    """Monotonic wall-clock pacing (``time.monotonic``), sleeping until each cycle is due.

    Parameters
    ----------
    period : T [s]
    time_fn, sleep_fn : the time source [s] and the sleep (for tests; defaults are the real ones)
    """

    def __init__(self, period: float, *, time_fn: Callable[[], float] = time.monotonic,
                 sleep_fn: Callable[[float], None] = time.sleep):
        super().__init__(period)
        self._time, self._sleep = time_fn, sleep_fn
        self._t0 = 0.0

    def device_time(self) -> "WallTime":
        """The backends' time on this clock's time source (:class:`WallTime`)."""
        return WallTime(self._time, self._sleep)

    def start(self) -> Tick:
        """Start the schedule now; returns the first tick (t = 0)."""
        self._t0 = self._time()
        return self._first()

    def now(self) -> float:
        """Loop time [s] since :meth:`start`."""
        return self._time() - self._t0

    def wait_next(self) -> Tick:
        """Sleep until the next cycle is due (or return at once if it is overdue)."""
        target, tick = self._next(self.now())
        for _ in range(1000):  # sleep may return early (signals); never spin forever
            remaining = target - self.now()
            if remaining <= _SLEEP_RESOLUTION:
                break
            self._sleep(remaining)
        actual = self.now()
        if actual - target > _OVERSLEEP_FRACTION * self.period:
            # the process was not scheduled in time: the cycle really starts now. Report the
            # actual start (stale-data and speed estimates use it) and re-anchor there.
            tick = self._overslept(tick, actual)
        return tick


class SimClock(_Schedule):
    """Simulated, deterministic time: it moves only in :meth:`wait_next` and :meth:`inject_delay`.

    Parameters
    ----------
    period : T [s]
    delay_fn : optional ``delay_fn(k, t) -> seconds`` of simulated work added to cycle k (called
        in :meth:`wait_next` for the cycle that is ending)
    """

    def __init__(self, period: float, *,
                 delay_fn: Callable[[int, float], float] | None = None):
        super().__init__(period)
        self._now = 0.0
        self._base = 0.0
        self._delay_fn = delay_fn

    def start(self) -> Tick:
        self._base += self._now  # device time (:meth:`device_time`) never goes back
        self._now = 0.0
        return self._first()

    def elapsed(self) -> float:
        """Simulated time [s] since the clock was made (monotone across :meth:`start`)."""
        return self._base + self._now

    def device_time(self, *, silence: Callable[[], bool] | None = None,
                    grace_s: float = 5.0) -> "LockstepTime":
        """The backends' time in lock-step with this clock (:class:`LockstepTime`)."""
        return LockstepTime(self, silence=silence, grace_s=grace_s)

    def now(self) -> float:
        return self._now

    def inject_delay(self, seconds: float) -> None:
        """Simulate ``seconds`` of work in the current cycle (time moves on by that much)."""
        seconds = float(seconds)
        if not (math.isfinite(seconds) and seconds >= 0.0):
            raise ValueError(f"inject_delay needs a non-negative number of seconds, "
                             f"got {seconds!r}")
        self._now += seconds

    def wait_next(self) -> Tick:
        if self._delay_fn is not None and self._start is not None:
            self.inject_delay(self._delay_fn(self._k, self._start))
        target, tick = self._next(self._now)
        self._now = max(self._now, target)
        return tick


class DeviceClock(Protocol):
    """The time a device backend keeps: every time-out, age and silence judgement of it.

    ``now()`` [s] (any origin, monotone), ``sleep(seconds)``, and ``wait(poll, timeout)``:
    wait at most ``timeout`` [s] for input, where ``poll(seconds)`` waits at most that long
    on wall time and returns what is ready (None: nothing); ``wait`` returns it, or None.
    """

    def now(self) -> float: ...

    def sleep(self, seconds: float) -> None: ...

    def wait(self, poll: Callable[[float], _R | None], timeout: float) -> _R | None: ...


class WallTime:
    """A device's time on the monotonic wall clock (a real chair; free-running emulators).

    Parameters
    ----------
    time_fn, sleep_fn : the time source [s] and the sleep (defaults: the real ones)
    """

    def __init__(self, time_fn: Callable[[], float] = time.monotonic,
                 sleep_fn: Callable[[float], None] = time.sleep):
        self._time, self._sleep = time_fn, sleep_fn

    def now(self) -> float:
        return self._time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self._sleep(seconds)

    def wait(self, poll: Callable[[float], _R | None], timeout: float) -> _R | None:
        return poll(max(0.0, timeout))


#: the wall clock every backend keeps by default
WALL_TIME = WallTime()

_POLL_SLICE_S = 0.002  # [s of wall time] between two looks at the emulator's "no answer"


class LockstepTime:
    """A device's time in lock-step with a :class:`SimClock` (made by
    :meth:`SimClock.device_time`), for an emulator that answers each request at once.

    ``now()`` is the simulated clock's time (monotone across its ``start``); ``sleep`` moves it
    on (simulated work). ``wait(poll, timeout)`` returns what ``poll`` finds as soon as it is
    there, however long that takes on the wall clock (a busy machine delays the emulator's
    answer, it does not lose it), and costs no simulated time. Only when ``silence()`` says
    the emulator will not answer (a silent device, a skipped frame), or after ``grace_s`` of
    wall time with nothing (an emulator that is not lock-stepped, or hung), does it return None,
    the whole ``timeout`` spent in simulated time, as a real device's silent wait would.

    Parameters
    ----------
    clock : the simulated clock
    silence : ``silence() -> bool``, True (once per unanswered request) when the emulator
        answered a request with nothing; None: only the grace ends a wait with nothing
    grace_s : [s of wall time] the longest wait for an answer that may still come
    """

    def __init__(self, clock: SimClock, *, silence: Callable[[], bool] | None = None,
                 grace_s: float = 5.0):
        grace_s = float(grace_s)
        if not (math.isfinite(grace_s) and grace_s >= 0.0):
            raise ValueError(f"grace_s must be a non-negative number of seconds, "
                             f"got {grace_s!r}")
        self.clock = clock
        self._silence = silence
        self.grace_s = grace_s
        self.graces = 0  # waits that ended on the wall-clock grace (not on the emulator's word)

    def now(self) -> float:
        return self.clock.elapsed()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            self.clock.inject_delay(seconds)

    def wait(self, poll: Callable[[float], _R | None], timeout: float) -> _R | None:
        got = poll(0.0)
        if got is not None or timeout <= 0:  # a zero time-out takes what is there
            return got
        end = time.monotonic() + self.grace_s
        while True:
            if self._silence is not None and self._silence():
                got = poll(0.0)  # what was sent before the emulator said so
                if got is not None:
                    return got
                break
            if time.monotonic() >= end:
                self.graces += 1
                break
            got = poll(_POLL_SLICE_S)
            if got is not None:
                return got
        self.sleep(max(0.0, float(timeout)))
        return None
