"""Termination: SIGINT, SIGTERM and SIGHUP become a stop request the loop sees (SAFETY S11).

A signal must never cut the loop off mid-period: the chair would keep its last set-point until
the device's watchdog fires, the log would be lost and a temporary file left behind. Inside
:func:`handle_termination` the three signals only *record* themselves in a :class:`StopRequest`
(the handler does nothing else: no I/O, no allocation); :func:`chairpilot.runtime.loop.run_loop` reads that
request once per period (one attribute) and turns it into a controlled stop through the backend
followed by a deactivation, then returns normally, so the caller writes its log and metrics as
after any other run. Leaving the block after a signal raises :class:`Terminated`, which carries
the conventional exit status 128 + signal number: 130 (SIGINT, Ctrl-C), 143 (SIGTERM), 129
(SIGHUP, the terminal was closed).

* The handlers are installed only in the main thread (Python delivers signals there); the
  previous handlers are restored when the block ends, whatever happens.
* The first signal is the one reported; later ones are counted and otherwise ignored (the
  stop is already under way, and it is bounded: the stop ramp plus the settle time).
* :func:`current_stop` is the request of the innermost active block (None outside): the loop
  uses it when it is not given one explicitly, so a command only wraps its work in the block.
* An exception leaving the block after a signal is chained to :class:`Terminated` (the signal's
  exit status wins: after SIGHUP, writing to the closed terminal fails, for instance).

Example
-------
>>> import os, signal
>>> try:
...     with handle_termination() as stop:
...         os.kill(os.getpid(), signal.SIGTERM)   # delivered at once: only recorded
...         stop.signum == signal.SIGTERM
... except Terminated as exc:
...     print(exc.exit_code, exc)
True
143 terminated by SIGTERM
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

__all__ = ["SIGNALS", "EXIT_STATUS", "StopRequest", "Terminated", "handle_termination",
           "current_stop", "exit_status"]

#: the signals turned into a stop request (SIGHUP where the platform has it)
SIGNALS: tuple[signal.Signals, ...] = tuple(
    s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)) if s is not None)


def exit_status(signum: int) -> int:
    """The conventional exit status of a process ended by signal ``signum``: 128 + signum."""
    return 128 + int(signum)


#: exit status per signal: SIGINT 130, SIGTERM 143, SIGHUP 129
EXIT_STATUS = {int(s): exit_status(s) for s in SIGNALS}

_WHAT = {"SIGINT": "interrupted (SIGINT)", "SIGTERM": "terminated by SIGTERM",
         "SIGHUP": "terminal closed (SIGHUP)"}


def _name(signum: int) -> str:
    try:
        return signal.Signals(signum).name
    except ValueError:
        return f"signal {signum}"


class StopRequest:
    """A stop asked for from outside the loop (a signal); read by the loop once per period.

    Attributes
    ----------
    signum : the first signal received (0: none)
    count : signals received in all
    """

    __slots__ = ("signum", "count")

    def __init__(self) -> None:
        self.signum = 0
        self.count = 0

    def request(self, signum: int) -> None:
        """Record ``signum`` (the first one is kept). Safe in a signal handler: no I/O."""
        if not self.signum:
            self.signum = int(signum)
        self.count += 1

    @property
    def requested(self) -> bool:
        """A stop was asked for."""
        return self.signum != 0

    @property
    def name(self) -> str:
        """The first signal's name ("SIGTERM"), "" when none."""
        return _name(self.signum) if self.signum else ""


class Terminated(SystemExit):
    """The work was ended by a signal after a controlled stop; its log and metrics are kept.

    A :class:`SystemExit` whose ``code`` is the exit status (130 SIGINT, 143 SIGTERM, 129
    SIGHUP), so the process ends with that status even where nothing maps it; the command-line
    dispatcher prints ``str(exc)`` as its one line and returns ``exit_code``.

    Attributes
    ----------
    signum : the signal
    exit_code : 128 + signum
    """

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.exit_code = exit_status(signum)
        super().__init__(self.exit_code)

    def __str__(self) -> str:
        name = _name(self.signum)
        return _WHAT.get(name, f"terminated by {name}")


_ACTIVE: list[StopRequest] = []  # the requests of the active blocks, innermost last


def current_stop() -> StopRequest | None:
    """The stop request of the innermost active :func:`handle_termination` block (None)."""
    return _ACTIVE[-1] if _ACTIVE else None


@contextmanager
def handle_termination(signals: tuple[int, ...] = SIGNALS) -> Iterator[StopRequest]:
    """Context manager: the signals in ``signals`` (default :data:`SIGNALS`) request a stop.

    ``with handle_termination() as stop:`` gives the :class:`StopRequest` (also
    :func:`current_stop` inside the block). On leaving the block the previous handlers are
    restored; if a signal arrived, :class:`Terminated` is raised (chained to the exception
    leaving the block, if any).
    """
    stop = StopRequest()
    previous: dict[int, Any] = {}

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.request(signum)  # only recorded: the loop acts on it within one period

    if threading.current_thread() is threading.main_thread():
        for s in signals:
            previous[int(s)] = signal.signal(s, on_signal)
    _ACTIVE.append(stop)
    try:
        yield stop
    except Terminated:
        raise
    except BaseException as exc:
        if stop.signum:
            raise Terminated(stop.signum) from exc
        raise
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
        _ACTIVE.remove(stop)
    if stop.signum:
        raise Terminated(stop.signum)
