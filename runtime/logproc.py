"""A run log written by a logger process: the loop only copies each period's numbers into a
shared-memory ring (standard library and numpy only).

Encoding a period's log message costs tens of microseconds in Python (the MCAP log's JSON row,
poses and scene). :class:`ProcessLog` takes that off the control loop: :meth:`ProcessLog.write`
copies the record's numbers into the next slot of a preallocated ring (a numpy view of an
anonymous shared memory file, ``os.memfd_create``: it has no name, so no exit path can leak it)
and bumps a counter; a logger process, started with the log, reads the slots, rebuilds each
record and hands it to the in-process writer (``writer``, e.g.
:class:`chairpilot.runtime.mcaplog.McapLog`), which writes the file. The file is byte for byte
the one the in-process writer writes for the same records: numbers cross the ring as float64
(every float, bool and integer up to 2**53 exactly: they format alike), text through a table
of the strings seen (sent once each over a pipe), the first record and any record that does
not fit the ring (a value that is no number) whole over the pipe, in order.

What holds on every path (S11, S18):

* The loop never blocks (``when_full="drop"``, a real-time run): when the ring is full (the
  logger fell behind) the record is dropped and counted (:attr:`ProcessLog.dropped`), the
  first drop is one warning line (:class:`chairpilot.runtime.log.LogWarning`); nothing is lost
  silently. A message over the pipe is sent only when the pipe surely takes it without
  blocking (the logger counts the bytes it took in the shared memory), else its record is
  dropped the same way. A simulated run (``when_full="wait"``) waits for room instead: its log
  is whole.
* A write failure of the logger (ENOSPC, EIO) comes back as one warning line and
  :attr:`ProcessLog.error` (the run's ``log_error``); the run goes on, the loop stops copying.
* The logger ends the file when it is told to (:meth:`ProcessLog.close`, :meth:`finish`) and
  also on the end of its pipe: a parent that dies (an exception, SIGKILL) leaves a whole file
  with every record the ring got. The logger ignores SIGINT, SIGTERM and SIGHUP (a Ctrl-C or a
  closed terminal reaches the whole process group: the loop's own handler stops the chair and
  then closes the log); it also ends when its parent is gone (its parent id changes).
* The logger process is waited for on every exit path (close, abort, finish, a failed start);
  one that does not end within ``timeout_s`` is killed.

The logger is a fresh interpreter (``sys.executable``, the parent's ``sys.path``): nothing is
forked from the loop's process (fork-safe), and the parent's ``__main__`` is not run again.
:func:`process_log_available` says whether this platform has what it needs (Linux:
``os.memfd_create``); :func:`chairpilot.runtime.mcaplog.open_log` falls back to the in-process
writer otherwise.
"""

from __future__ import annotations

import fcntl
import importlib
import json
import mmap
import operator
import os
import pickle
import signal
import subprocess
import sys
import time
import warnings
import weakref
from collections.abc import Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .log import LogError, LogWarning, _LogLifecycle

__all__ = ["ProcessLog", "process_log_available", "DEFAULT_CAPACITY"]

#: ring slots: 4096 periods, 41 s at 100 Hz (1.6 MB for the 47 columns of a simulated run)
DEFAULT_CAPACITY = 4096
_HEAD = 256  # bytes before the slots: the counters, each on its own cache line
# int64 indexes: written by the loop / by the logger (records read, bytes taken from the pipe)
_WRITTEN, _CONSUMED, _FAILED, _RECEIVED = 0, 8, 16, 24
_POLL_S = 0.01  # the logger's wait for new slots (it wakes at once on a message or EOF)
_CHILD = ("import sys, json; sys.path[:] = json.loads(sys.argv[1]); "
          "from chairpilot.runtime.logproc import _logger_main; "
          "_logger_main(*map(int, sys.argv[2:5]))")


def process_log_available() -> bool:
    """True where a :class:`ProcessLog` can run (anonymous shared memory: Linux; an
    interpreter to start)."""
    return hasattr(os, "memfd_create") and bool(sys.executable)


class _NoRoom(Exception):
    """The pipe to the logger has no room for a message now (writing would block)."""


class _Codes(dict):
    """text -> its code in the ring; a new text is registered (sent to the logger) on its
    first use."""

    def __init__(self, send):
        super().__init__()
        self._send = send

    def __missing__(self, key):
        code = float(len(self))
        if not self._send(("text", code, key)):
            raise _NoRoom
        self[key] = code
        return code


class ProcessLog(_LogLifecycle):
    """A run log (the interface of :class:`chairpilot.runtime.log.CsvLog`) written by a logger
    process.

    Parameters
    ----------
    path : target file
    fields : column names (the record's fields, in order)
    writer : the in-process writer the logger runs, ``"module:Class"`` (called as
        ``Class(path, fields, **options)``)
    options : its keyword arguments (picklable; sent once)
    capacity : ring slots (periods the logger may lag behind)
    when_full : ``"drop"`` (the loop never waits: the record is dropped and counted) or
        ``"wait"`` (a simulated run: wait for room)
    timeout_s : how long the start and the close may take before the logger is killed

    Raises
    ------
    LogError
        the logger cannot write the file (its message, one line), or it did not start.
    """

    def __init__(self, path: str | Path, fields: Sequence[str], *, writer: str,
                 options: dict[str, Any] | None = None, capacity: int = DEFAULT_CAPACITY,
                 when_full: Literal["drop", "wait"] = "drop", timeout_s: float = 60.0):
        self.path = Path(path)
        self.fields = tuple(fields)
        self.rows = 0  # records handed to write()
        self.dropped = 0  # records dropped: the ring was full (the logger fell behind)
        self.error: str | None = None  # the logger's write failure, one line (None: none)
        self._wait = when_full == "wait"
        self._timeout = float(timeout_s)
        self._cap = max(2, int(capacity))
        # a slot: the numbers, the codes of the texts (the columns that hold text in the
        # first record), the slot's stamp (its sequence number once it is whole)
        self._width = len(self.fields) + 1
        self._getnum = self._gettxt = _getter(())
        self._seq = 0  # records in the ring (or sent whole) so far
        self._limit = 0  # the ring has room below this sequence number (refreshed when hit)
        self._first = True
        self._off = False  # a reported failure: records are only counted
        self._done = False
        self._final: tuple | None = None
        self._codes = _Codes(self._send)
        self._sent = 0  # bytes sent to the logger after the open message
        # what the pipe surely takes without blocking: half its capacity (a write the last
        # page cannot take whole starts a new page, so at worst every page is half full)
        self._pipe_room = 65536 // 2
        size = _HEAD + 8 * self._width * self._cap
        ring_fd = os.memfd_create("chairpilot-log", os.MFD_CLOEXEC)
        c_r = c_w = s_r = s_w = -1
        self._proc: subprocess.Popen | None = None
        try:
            os.ftruncate(ring_fd, size)
            self._mm = mmap.mmap(ring_fd, size)
            c_r, c_w = os.pipe()
            s_r, s_w = os.pipe()
            try:
                self._pipe_room = fcntl.fcntl(c_w, getattr(fcntl, "F_GETPIPE_SZ", 1032)) // 2
            except OSError:
                pass
            self._ctrl = Connection(c_w, readable=False)
            self._status = Connection(s_r, writable=False)
            c_w = s_r = -1
            self._proc = subprocess.Popen(
                [sys.executable, "-c", _CHILD, json.dumps([str(p) for p in sys.path]), str(c_r), str(s_w),
                 str(ring_fd)], pass_fds=(c_r, s_w, ring_fd), stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, close_fds=True)
        except OSError as exc:
            self._cleanup()
            raise LogError(f"{self.path}: the logger process cannot start "
                           f"({exc.strerror or exc.__class__.__name__})") from None
        finally:
            for fd in (ring_fd, c_r, c_w, s_r, s_w):
                if fd >= 0:
                    os.close(fd)
        head = np.frombuffer(self._mm, dtype=np.int64, count=_HEAD // 8)
        self._written = head[_WRITTEN:_WRITTEN + 1]
        self._consumed = head[_CONSUMED:_CONSUMED + 1]
        self._failed = head[_FAILED:_FAILED + 1]
        self._received = head[_RECEIVED:_RECEIVED + 1]
        ring = np.frombuffer(self._mm, dtype=np.float64, offset=_HEAD).reshape(self._cap,
                                                                               self._width)
        self._slots = list(ring)  # one view per slot (no indexing in the hot path)
        _OPEN.add(self)
        try:
            self._ctrl.send(("open", str(self.path), self.fields, writer, options or {},
                             self._cap, self._width))
            reply = self._reply()
        except (OSError, EOFError):
            reply = ("error", f"{self.path}: the logger process did not start")
        if reply[0] != "ready":
            self._stop(kill=True)
            raise LogError(str(reply[1]))

    # ------------------------------------------------------------------ the hot path
    def write(self, record: Sequence) -> None:
        """Copy one record (a sequence in the order of ``fields``) into the ring; never
        blocks (``when_full="drop"``) and never raises."""
        self.rows += 1
        if self._off:
            return
        seq = self._seq
        if self._first:
            self._first_record(seq, record)
            return
        if seq >= self._limit:
            self._limit = int(self._consumed[0]) + self._cap
            if seq >= self._limit and not self._room(seq):
                return
        slot = self._slots[seq % self._cap]
        try:
            slot[:] = self._getnum(record) + tuple(map(self._codes.__getitem__,
                                                      self._gettxt(record))) + (seq,)
        except (TypeError, ValueError):  # a value that is no number: the record goes whole
            if not self._whole(("odd", seq, tuple(record)), seq):
                return
            slot[-1] = -1.0 - seq
        except _NoRoom:  # a new text the pipe has no room for now
            self._whole(None, seq)
            return
        self._seq = self._written[0] = seq + 1
        if not seq & 63 and self._failed[0]:
            self._take_failure()

    def _first_record(self, seq: int, record: Sequence) -> None:
        """The first record goes whole over the pipe: the writer sees its exact types (the
        columns that hold text in it are the text columns)."""
        txt = [i for i, x in enumerate(record) if isinstance(x, str)]
        num = [i for i in range(len(record)) if i not in txt]
        if self._whole(("first", tuple(record), num, txt), seq):
            self._first = False
            self._getnum, self._gettxt = _getter(num), _getter(txt)
            self._seq = seq + 1

    def _whole(self, msg: tuple | None, seq: int) -> bool:
        """Send a record whole (None: it could not be sent); a record the pipe has no room
        for is dropped and counted."""
        if msg is not None and self._send(msg):
            return True
        if not self._off:
            self._drop(seq)
        return False

    def _room(self, seq: int) -> bool:
        """Wait for room (``when_full="wait"``, ``timeout_s`` at most), or count the record as
        dropped."""
        deadline = time.monotonic() + self._timeout
        while self._wait and time.monotonic() < deadline:
            if self._failed[0] or self._proc is None or self._proc.poll() is not None:
                break
            time.sleep(0.0005)
            self._limit = int(self._consumed[0]) + self._cap
            if seq < self._limit:
                return True
        if self._failed[0]:
            self._take_failure()
            return False
        if self._proc is not None and self._proc.poll() is not None and self.error is None:
            self._fail(f"{self.path}: the logger process ended (status "
                       f"{self._proc.returncode}) after {seq} rows; the run goes on without "
                       "its log")
            return False
        self._drop(seq)
        return False

    def _drop(self, seq: int) -> None:
        """Count a record that found no room (the logger fell behind); warn at the first."""
        self.dropped += 1
        if self.dropped == 1:
            warnings.warn(f"{self.path}: the logger fell behind (its ring of {self._cap} "
                          f"periods was full after {seq} rows): rows are dropped and counted; "
                          "the run goes on", LogWarning, stacklevel=5)

    def _send(self, msg: tuple) -> bool:
        """Send a message to the logger if the pipe has room for it now (a write never
        blocks); False: no room, or the logger is gone (then reported, once)."""
        data = pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL)
        n = len(data) + 4  # (the connection's length header)
        if self._sent - int(self._received[0]) + n > self._pipe_room:
            return False
        try:
            self._ctrl.send_bytes(data)
        except (OSError, ValueError):  # the logger is gone: say so (once)
            if self.error is None:
                self._fail(f"{self.path}: the logger process ended after {self._seq} rows; "
                           "the run goes on without its log")
            self._off = True
            return False
        self._sent += n
        return True

    # ------------------------------------------------------------------ failures
    def _fail(self, message: str) -> None:
        self.error = message
        self._off = True
        warnings.warn(message, LogWarning, stacklevel=5)

    def _take_failure(self) -> None:
        """The logger reported a write failure: warn once, stop copying."""
        msg = None
        try:  # (the logger sends its message before it raises the flag)
            if self._status.poll(0):
                reply = self._status.recv()
                msg = str(reply[1]) if reply[0] == "error" else None
        except (OSError, EOFError):
            pass
        if self.error is None:
            self._fail(msg or f"{self.path}: the log could not be written; the run goes on "
                       "without it")

    def _reply(self) -> tuple:
        if not self._status.poll(self._timeout):
            return ("error", f"{self.path}: the logger process did not answer within "
                             f"{self._timeout:g} s")
        return self._status.recv()

    # ------------------------------------------------------------------ the end
    def _stop(self, *, kill: bool = False) -> None:
        """Wait for the logger to end (kill it past the timeout), free the ring."""
        proc = self._proc
        if proc is not None:
            if kill:
                proc.kill()
            try:
                proc.wait(self._timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        self._cleanup()

    def _cleanup(self) -> None:
        _OPEN.discard(self)
        for name in ("_ctrl", "_status"):
            conn = getattr(self, name, None)
            if conn is not None:
                conn.close()
        self._slots = []
        self._written = self._consumed = self._failed = self._received = np.zeros(
            1, dtype=np.int64)
        mm = getattr(self, "_mm", None)
        if mm is not None:
            try:
                mm.close()
            except BufferError:  # a view still held somewhere: freed with it
                pass

    def _end(self, how: str) -> tuple:
        """Tell the logger to end (``close`` or ``abort``), wait for its answer and its exit."""
        if self._done:
            return self._final or ("closed", 0, None)
        self._done = True
        reply = self._final
        try:
            if reply is None:
                self._ctrl.send((how,))
                while True:
                    reply = self._reply()
                    if reply[0] != "error":
                        break
                    if self.error is None:  # a failure the loop had not seen yet
                        self._fail(str(reply[1]))
        except (OSError, EOFError, ValueError):
            reply = ("closed", 0, f"{self.path}: the logger process ended before the log was "
                                  "finished")
        self._final = reply
        self._stop()
        return reply

    def close(self) -> None:
        """Finish the file (the logger writes what the ring holds, the summary, fsyncs, moves
        it into place) and wait for the logger to end (idempotent).

        Raises
        ------
        LogError
            the log cannot be written or moved into place and no failure was reported before.
        """
        _, _, err = self._end("close")
        if err and self.error is None:
            self.error = str(err)
            raise LogError(str(err))

    def abort(self) -> None:
        """Drop the partial log (the target path is left untouched); the logger ends."""
        self._end("abort")

    @property
    def logger_pid(self) -> int | None:
        """The logger process's id (None: it did not start)."""
        return None if self._proc is None else self._proc.pid


#: the logs whose logger runs: a process forked from the loop's closes its copy of their pipes,
#: so that the logger still sees the end of its pipe when the loop's process dies
_OPEN: "weakref.WeakSet[ProcessLog]" = weakref.WeakSet()


def _after_fork_in_child() -> None:
    for log in list(_OPEN):
        for name in ("_ctrl", "_status"):
            conn = getattr(log, name, None)
            if conn is not None:
                try:
                    conn.close()
                except OSError:
                    pass
        log._off = log._done = True
        log._proc = None
    _OPEN.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def _getter(idx: Sequence[int]):
    """A function record -> tuple of the values at ``idx`` (any number of them)."""
    if len(idx) > 1:
        return operator.itemgetter(*idx)
    if len(idx) == 1:
        i = idx[0]
        return lambda r: (r[i],)
    return lambda r: ()


# --------------------------------------------------------------------------- the logger


def _resolve(spec: str):
    module, _, name = spec.partition(":")
    return getattr(importlib.import_module(module), name)


def _logger_main(ctrl_fd: int, status_fd: int, ring_fd: int) -> None:
    """The logger process (see the module docstring): never raises, never prints."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    ctrl = Connection(ctrl_fd, writable=False)
    status = Connection(status_fd, readable=False)
    try:
        _serve(ctrl, status, ring_fd, os.getppid())
    except BaseException as exc:  # noqa: BLE001 - the parent gets one line, not a traceback
        try:
            status.send(("closed", 0, f"the logger process failed ({exc.__class__.__name__}: "
                                      f"{exc})"))
        except OSError:
            pass


class _Logger:
    """The logger's side: the slots back into records, handed to the writer in order."""

    def __init__(self, ctrl: Connection, status: Connection, ring_fd: int, parent: int):
        self.ctrl, self.status, self.parent = ctrl, status, parent
        _, self.path, fields, writer, options, cap, width = ctrl.recv()
        self.mm = mmap.mmap(ring_fd, _HEAD + 8 * width * cap)
        os.close(ring_fd)
        self.cap = cap
        self.head = np.frombuffer(self.mm, dtype=np.int64, count=_HEAD // 8)
        self.ring = np.frombuffer(self.mm, dtype=np.float64, offset=_HEAD).reshape(cap, width)
        self.texts: dict[float, Any] = {}
        self.odd: dict[int, tuple] = {}
        self.order: list[int] = []  # a slot's values back in the order of the fields
        self.n_num = 0
        self.failed: str | None = None
        self.done = 0  # records handed to the writer (or skipped after a failure)
        self.seq = 0  # the next sequence number to read
        self.end: str | None = None  # "close", "abort" or "finish" (the parent is gone)
        self.log = _resolve(writer)(self.path, fields, **options)

    def put(self, record: Sequence) -> None:
        self.done += 1
        if self.failed is not None:
            return
        try:
            self.log.write(record)
        except OSError as exc:
            reason = getattr(exc, "reason", None) or exc.strerror or exc.__class__.__name__
            self.failed = (f"{self.path}: the log could not be written after {self.done - 1} "
                           f"rows ({reason}); the run goes on without it")
            self.status.send(("error", self.failed))  # (before the flag: the loop reads it)
            self.head[_FAILED] = 1

    def messages(self) -> None:
        """Every message that is in the pipe now."""
        while self.end is None and self.ctrl.poll(0):
            try:
                data = self.ctrl.recv_bytes()
            except EOFError:  # the parent is gone: finish the file with what the ring holds
                self.end = "finish"
                return
            self.head[_RECEIVED] += len(data) + 4  # room in the pipe again
            msg = pickle.loads(data)
            kind = msg[0]
            if kind == "first":
                num, txt = msg[2], msg[3]
                self.order = [0] * len(msg[1])
                for pos, i in enumerate(num + txt):
                    self.order[i] = pos
                self.n_num = len(num)
                self.put(msg[1])
                self.seq = 1
            elif kind == "text":
                self.texts[msg[1]] = msg[2]
            elif kind == "odd":
                self.odd[msg[1]] = msg[2]
            else:
                self.end = kind

    def slots(self, written: int) -> None:
        """The records of the slots up to ``written``."""
        ring, head, texts, order, n_num = (self.ring, self.head, self.texts, self.order,
                                           self.n_num)
        seq = self.seq
        while seq < written:
            row = ring[seq % self.cap].tolist()
            stamp = row[-1]
            if stamp == seq:
                try:
                    vals = row[:n_num] + [texts[c] for c in row[n_num:len(order)]]
                except KeyError:  # its text's message not read yet: read the slot again later
                    break
                self.put([vals[j] for j in order])
            elif stamp == -1.0 - seq and seq in self.odd:
                self.put(self.odd.pop(seq))
            else:  # not visible yet (a torn slot): read it again later
                break
            seq += 1
            self.seq = seq
            head[_CONSUMED] = seq  # the loop may fill the slots up to seq + cap - 1

    def run(self) -> None:
        while self.end is None:
            written = int(self.head[_WRITTEN])
            self.messages()  # every message sent before the counter was read is here now
            if self.end is None and os.getppid() != self.parent:
                self.rest()  # the parent is gone: what it sent is all in the pipe and the ring
            if self.end is not None:
                written = int(self.head[_WRITTEN])  # the last counter: every record is in
            self.slots(written)
            if self.end is None:
                self.ctrl.poll(_POLL_S)  # wakes at once on a message or EOF

    def rest(self) -> None:
        """The parent is gone (its id changed, maybe before its pipe's end shows): the messages
        still in the pipe, then "finish" (or the parent's own last word, when it sent one)."""
        self.messages()
        if self.end is None:
            self.end = "finish"

    def finish(self) -> tuple:
        """End the file as told; the answer to the parent."""
        if self.end == "abort":
            self.log.abort()
            return ("closed", self.done, None)
        error = self.failed
        try:
            if self.failed is not None or self.end == "finish":
                self.log.finish()  # keeps what it can (never raises); without rows: nothing
            else:
                self.log.close()
        except LogError as exc:
            error = str(exc)
        return ("closed", self.done, error)


def _serve(ctrl: Connection, status: Connection, ring_fd: int, parent: int) -> None:
    try:
        logger = _Logger(ctrl, status, ring_fd, parent)
    except LogError as exc:
        status.send(("error", str(exc)))
        return
    status.send(("ready",))
    logger.run()
    reply = logger.finish()
    try:
        status.send(reply)
    except OSError:  # nobody listens any more (the parent is gone)
        pass
