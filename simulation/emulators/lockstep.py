"""What a lock-step emulator tells the host's clock: that a request will get no answer.

In lock-step an emulator answers each request at once (the frame at the end of the period it
advanced). When it answers with nothing -- a silent device, a slow stream's skipped frame, a
chair with no valid measurement -- it says so here, and the host's
:class:`chairpilot.runtime.clock.LockstepTime` ends its wait for that answer at once (the whole
time-out spent in simulated time) instead of waiting on the wall clock for bytes that are not
coming. Nothing of this goes over the wire: the bytes on the pty or the bus are the device's.

Example
-------
>>> from chairpilot.runtime.clock import SimClock
>>> u = Unanswered()
>>> dev = SimClock(0.02).device_time(silence=u.take)
>>> u.add()                                  # the emulator answered one request with nothing
>>> dev.wait(lambda seconds: None, 0.01), round(dev.now(), 6)
(None, 0.01)
"""

from __future__ import annotations

import math
import threading

__all__ = ["Unanswered", "period_end"]


def period_end(t: float, h: float) -> float:
    """The end of the period of length ``h`` [s] that time ``t`` [s] is in, periods lying on
    the grid of ``h`` from 0: one whole period on from a point of the grid (a device's own
    step), else the grid's next point (the rest of a period after a late host's hold).

    >>> period_end(0.04, 0.02), period_end(0.05, 0.02)
    (0.06, 0.06)
    """
    k = t / h
    if abs(k - round(k)) < 1e-6:
        return t + h
    return math.ceil(k) * h


class Unanswered:
    """A thread-safe count of requests a lock-step emulator answered with nothing."""

    def __init__(self) -> None:
        self._n = 0
        self._lock = threading.Lock()

    def add(self) -> None:
        """One more request answered with nothing (called by the emulator)."""
        with self._lock:
            self._n += 1

    def take(self) -> bool:
        """True (and one fewer) when a request went unanswered: the ``silence`` of
        :meth:`chairpilot.runtime.clock.SimClock.device_time`."""
        with self._lock:
            if self._n <= 0:
                return False
            self._n -= 1
            return True

    def clear(self) -> None:
        """Forget the count (the host starts a new exchange: a handshake, a new stream)."""
        with self._lock:
            self._n = 0

    def __len__(self) -> int:
        return self._n
