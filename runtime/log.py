"""CSV log of every signal of the paper's Fig. 1, one row per period, streamed to a file.

The writer streams rows (header first) to a temporary file beside the target and moves it into
place on :meth:`CsvLog.close` (:class:`chairpilot.runtime.atomicfile.AtomicFile`), so the target path holds
either nothing new or a whole log (nothing half-written). A run ended by a signal or an
exception keeps the rows written so far: :meth:`CsvLog.finish` moves them into place (whole
rows only) and leaves no temporary file (S11). A run's log is ``live``: it is in place under its
own name from its first row and every row reaches the OS in its period, so even a killed run
leaves a readable log; a failed write (a full disk) never stops the run: the log keeps the rows
written so far and says why in one warning line (S18). Records are any named tuples
(``chairpilot.runtime.loop.StepRecord``); the header is their field names. Floats are written with full precision (``repr``), booleans as 0/1.

:func:`read_log` reads a log back into columns (numpy arrays; numeric columns as float, the
others as str) for tests and reports.

Example
-------
>>> from collections import namedtuple
>>> R = namedtuple("R", "t v state")
>>> import tempfile, os
>>> path = os.path.join(tempfile.mkdtemp(), "log.csv")
>>> with CsvLog(path, R._fields) as log:
...     log.write(R(0.0, 0.5, "active"))
>>> cols = read_log(path)
>>> cols["v"].tolist(), cols["state"].tolist()
([0.5], ['active'])
"""

from __future__ import annotations

import csv
import errno
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

import numpy as np

from .atomicfile import AtomicFile, OutputError
from .errors import ChairpilotError, ChairpilotWarning

__all__ = ["LogError", "LogWarning", "CsvLog", "read_log"]


class LogError(ChairpilotError, ValueError):
    """A log file cannot be written or read (names the file and the line)."""


def _cell(x: Any) -> str:
    if isinstance(x, bool):
        return "1" if x else "0"
    if isinstance(x, float):
        return repr(x)
    if x is None:
        return ""
    return str(x)


class LogWarning(ChairpilotWarning):
    """A log could not be written further (one line); the run goes on (S18)."""


class _LogLifecycle:
    """What every run log does around its own ``close`` and ``abort`` (and its ``rows`` count):
    :meth:`finish` after a failure, and the context manager."""

    rows: int

    def close(self) -> None:
        raise NotImplementedError

    def abort(self) -> None:
        raise NotImplementedError

    def finish(self) -> bool:
        """Keep what was written so far, after a signal or an exception (S11).

        With at least one row the log is completed and moved into place like :meth:`close`;
        without rows it is dropped. Never raises (the caller is already handling a failure): a
        log that cannot be moved into place is dropped, its temporary file removed. Returns
        True when the log was kept.
        """
        if self.rows == 0:
            self.abort()
            return False
        try:
            self.close()
        except LogError:  # the temporary file is already removed
            return False
        return True

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Literal[False]:
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


class CsvLog(_LogLifecycle):
    """Streaming CSV writer of step records.

    Parameters
    ----------
    path : target file
    fields : column names (the record's fields, in order)
    flush_every : rows between writes to the OS (the hot path only formats one line); 1 with
        ``live``
    live : a run's log (S11, S18): every row is handed to the OS in the period it is written,
        and the file is moved into place under its own name with its first row, so a run that
        is killed (SIGKILL, power loss) leaves its log readable up to its last period. Without
        ``live`` the log appears at :meth:`close` only (whole or not at all).

    A write that fails (a full disk, ENOSPC; an I/O error, EIO) never raises: the log keeps the
    whole rows written before (a partly written row is cut off), stops writing, warns once with
    one line (:class:`LogWarning`) and names the failure in :attr:`error`; :meth:`close` then
    keeps what the log holds. Logging never stops the chair.
    """

    def __init__(self, path: str | Path, fields: Sequence[str], *, flush_every: int = 500,
                 live: bool = False):
        self.path = Path(path)
        self.fields = tuple(fields)
        self.live = bool(live)
        self.rows = 0  # rows handed to write()
        self.rows_written = 0  # rows in the file (the OS has them)
        self.error: str | None = None  # the write failure, one line (None: none)
        self._flush_every = 1 if self.live else max(1, int(flush_every))
        try:
            self._out = AtomicFile(self.path, binary=True)
        except OutputError as exc:
            raise LogError(str(exc)) from None
        self._raw: Any = getattr(self._out.file, "raw")  # rows go to the descriptor whole
        self._pending: list[bytes] = [(",".join(self.fields) + "\n").encode()]
        self._pending_rows = 0
        self._good = 0  # bytes in the file, whole rows only
        self._published = False

    def write(self, record: Sequence) -> None:
        """Append one record (a sequence in the order of ``fields``) as one row."""
        self.rows += 1
        if self.error is not None:
            return
        self._pending.append((",".join(map(_cell, record)) + "\n").encode())
        self._pending_rows += 1
        if self._pending_rows >= self._flush_every:
            self._drain()

    def _drain(self) -> None:
        """Hand the pending rows to the OS (whole rows; a failure is kept in ``error``)."""
        if self.error is not None or not self._pending:
            return
        data = b"".join(self._pending)
        rows = self._pending_rows
        self._pending.clear()
        self._pending_rows = 0
        try:
            view = memoryview(data)
            while view:
                n = self._raw.write(view)
                if not n:
                    raise OSError(errno.EIO, "the file accepted no bytes")
                view = view[n:]
            self._good += len(data)
            self.rows_written += rows
            if self.live and not self._published:
                self._out.publish()
                self._published = True
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        reason = getattr(exc, "reason", None) or exc.strerror or exc.__class__.__name__
        self.error = (f"{self.path}: the log could not be written after {self.rows_written} "
                      f"rows ({reason}); the run goes on, the log keeps those rows")
        try:  # cut off a partly written row
            os.ftruncate(self._raw.fileno(), self._good)
        except (OSError, ValueError):
            pass
        warnings.warn(self.error, LogWarning, stacklevel=4)

    def close(self) -> None:
        """Finish the file (write, fsync) and move it into place (idempotent).

        After a write failure the rows written before are kept and nothing is raised.

        Raises
        ------
        LogError
            the log cannot be moved into place (the partial log is removed).
        """
        self._drain()
        try:
            self._out.commit()
        except OutputError as exc:
            if self.error is not None or self._published:
                self.error = self.error or f"{self.path}: {exc.reason}"
                return  # already reported, or in place already: keep what it holds
            raise LogError(str(exc)) from None

    def abort(self) -> None:
        """Drop the partial log (the target path is left untouched; a live log that is in
        place already keeps the rows written)."""
        self._out.abort()


def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """Read a log written by :class:`CsvLog` into columns.

    Returns
    -------
    dict column name -> ndarray: float for columns whose every cell parses as a number
    (empty cells become NaN), str otherwise.

    Raises
    ------
    LogError
        for a missing file, a missing header or a row of the wrong length (naming the line).
    """
    p = Path(path)
    try:
        with open(p, newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise LogError(f"{p}: log file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise LogError(f"{p}: cannot read the log ({exc.__class__.__name__})") from None
    if not rows or not rows[0]:
        raise LogError(f"{p}: line 1: missing header")
    header = rows[0]
    cols: list[list[str]] = [[] for _ in header]
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise LogError(f"{p}: line {i}: {len(row)} cells, expected {len(header)}")
        for c, x in zip(cols, row):
            c.append(x)
    out: dict[str, np.ndarray] = {}
    for name, c in zip(header, cols):
        try:
            out[name] = np.array([float(x) if x != "" else np.nan for x in c], dtype=float)
        except ValueError:
            out[name] = np.array(c, dtype=str)
    return out
