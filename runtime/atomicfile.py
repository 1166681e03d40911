"""Atomic file output: a file appears under its name whole, or not at all (docs/safety.md D4, S8, S11).

Every file chairpilot writes (artefacts, metrics, logs, runs, report pages) goes through
:class:`AtomicFile`: the content is written to a temporary file with a unique name in the
target's own directory (so the final rename never crosses a file system), flushed and
``fsync``-ed, given the permissions a plain ``open`` would give under the user's umask, and
moved over the target with :func:`os.replace`. On any failure the temporary file is removed and
the target is left as it was. An existing target that is not a regular file (a directory, a
FIFO, a device, a symbolic link) is never replaced, and every error names the user's path, not
the temporary one. A directory of files that belong together (a report) is built whole too:
:class:`AtomicDir` stages it beside its target and swaps it in when it is complete.

Example
-------
>>> import os, tempfile
>>> path = os.path.join(tempfile.mkdtemp(), "out.txt")
>>> write_text_atomic(path, "hello\\n")
>>> open(path).read()
'hello\\n'
>>> with AtomicFile(path) as f:          # streaming: the old file stays until the block ends
...     _ = f.file.write("new\\n")
>>> open(path).read()
'new\\n'
"""

from __future__ import annotations

import atexit
import io
import json
import os
import shutil
import stat
import tempfile
import weakref
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Literal, cast

from .errors import ChairpilotError

__all__ = ["OutputError", "AtomicFile", "AtomicDir", "check_output_path", "check_output_dir",
           "abort_open_files", "write_text_atomic", "write_bytes_atomic", "write_json_atomic"]


class OutputError(ChairpilotError, OSError):
    """An output file cannot be written; names the user's path (and the option) and the reason."""

    def __init__(self, path: str | Path, reason: str, *, option: str | None = None):
        super().__init__(f"{path}: {reason}")
        self.path = str(path)
        self.reason = reason
        self.option = option

    def __str__(self) -> str:
        where = f"{self.option} {self.path}" if self.option else self.path
        return f"{where}: {self.reason}"


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    if stat.S_ISDIR(mode):
        return "is a directory"
    if stat.S_ISFIFO(mode):
        return "is a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "is a device"
    if stat.S_ISSOCK(mode):
        return "is a socket"
    return "exists"


def _check_target(p: Path, option: str | None) -> None:
    """Refuse an existing ``p`` that is not a regular file (a symbolic link is never followed)."""
    try:
        mode = os.lstat(p).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return  # nothing there (the directory check reports a bad directory)
    except OSError as exc:
        raise OutputError(p, f"cannot be inspected ({exc.strerror})", option=option) from None
    if stat.S_ISLNK(mode):
        raise OutputError(p, "is a symbolic link; refusing to replace it", option=option)
    if not stat.S_ISREG(mode):
        raise OutputError(p, f"{_kind(mode)}, not a regular file; refusing to replace it",
                          option=option)


def _directory_refusal(d: Path) -> str | None:
    """Why files cannot be created in the existing directory ``d`` (None: they can).

    ``os.access`` answers for the user (and says no on a read-only file system). Root passes
    every permission check, so for root a directory whose mode has no write bit at all is
    refused as well: it was made read-only on purpose, and the toolbox honours that.
    """
    try:
        st = os.stat(d)
    except OSError as exc:
        return f"{d} cannot be inspected ({exc.strerror})"
    if not stat.S_ISDIR(st.st_mode):
        return f"{d} is not a directory"
    if not os.access(d, os.W_OK | os.X_OK):
        try:
            read_only_fs = bool(os.statvfs(d).f_flag & os.ST_RDONLY)
        except (OSError, AttributeError):
            read_only_fs = False
        return f"{d} is {'on a read-only file system' if read_only_fs else 'not writable'}"
    geteuid = getattr(os, "geteuid", None)
    if geteuid is not None and geteuid() == 0 and not st.st_mode & 0o222:
        return f"{d} is read-only, mode {stat.S_IMODE(st.st_mode):o}"
    return None


def _nearest_existing(p: Path) -> Path:
    """``p`` or its closest ancestor that exists (``.`` for a relative path with none)."""
    q = p
    while not os.path.lexists(q):
        parent = q.parent
        if parent == q:
            break
        q = parent
    return q


def _check_parent(p: Path, option: str | None, what: str = "file") -> None:
    """The directory of ``p`` exists and is writable, or can be created (its closest existing
    ancestor is a writable directory)."""
    ancestor = _nearest_existing(p.parent)
    reason = _directory_refusal(ancestor)
    if reason is not None:
        raise OutputError(p, f"cannot create the {what} ({reason})", option=option)


def check_output_path(path: str | Path, *, option: str | None = None) -> Path:
    """``path`` as a Path, once it is known that a file can be written there.

    Checked before any work: an existing entry must be a regular file (a symbolic link, a
    directory, a FIFO, a device or a socket is refused, never replaced); the directory must
    exist and be writable, or be creatable (its closest existing ancestor is a writable
    directory; :class:`AtomicFile` creates the missing directories when it writes).

    Parameters
    ----------
    path : str or Path
        the file to write.
    option : str, optional
        the command-line option that named it (``--out``), for the message.

    Raises
    ------
    OutputError
        naming ``path`` (and ``option``) and the reason.
    """
    p = Path(path)
    _check_target(p, option)
    _check_parent(p, option)
    return p


def check_output_dir(path: str | Path, *, option: str | None = None) -> Path:
    """``path`` as a Path, once it is known that files can be written in that directory.

    An existing ``path`` must be a directory (a symbolic link to one is followed: nothing
    replaces it) that is writable; a missing one must be creatable. Nothing is created here.

    Raises
    ------
    OutputError
        naming ``path`` (and ``option``) and the reason.
    """
    p = Path(path)
    if os.path.lexists(p):
        if not os.path.isdir(p):
            try:
                kind = _kind(os.lstat(p).st_mode)
            except OSError:
                kind = "is not a directory"
            raise OutputError(p, f"{'is a regular file' if os.path.isfile(p) else kind}, not a "
                                 "directory", option=option)
        reason = _directory_refusal(p)
        if reason is not None:
            raise OutputError(p, f"cannot write in it ({reason})", option=option)
        return p
    _check_parent(p, option, "directory")
    return p


def _umask() -> int:
    """The process umask, read without changing it where the system allows."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # no way to read it otherwise: set and restore at once
    os.umask(mask)
    return mask


class _RawFile(io.FileIO):
    """The temporary file's descriptor: a failed write names the user's path, not ours."""

    target: Path

    def write(self, b: Any) -> int | None:  # type: ignore[override]
        try:
            return super().write(b)
        except OutputError:
            raise
        except OSError as exc:
            raise OutputError(self.target, f"cannot be written ({exc.strerror})") from None


#: the AtomicFiles not yet committed or aborted (see :func:`abort_open_files`)
_OPEN: "weakref.WeakSet[AtomicFile]" = weakref.WeakSet()


def abort_open_files() -> int:
    """Abort every :class:`AtomicFile` still open; returns how many.

    A safety net for code paths that leave a writer neither committed nor aborted (an
    exception between the work and the commit): the command line calls it when a command
    ends, and it runs at interpreter exit, so no temporary file is ever left behind.
    """
    pending = [f for f in _OPEN if f._pid == os.getpid()]  # a forked child leaves ours alone
    for f in pending:
        f.abort()
    return len(pending)


atexit.register(abort_open_files)


class AtomicFile:
    """A file written beside ``path`` and moved into place by :meth:`commit`.

    Parameters
    ----------
    path : str or Path
        the target; its directory is created if missing.
    newline : str, optional
        passed to :class:`io.TextIOWrapper` (``""`` for the csv module).
    binary : bool
        open the file for bytes (default: UTF-8 text).

    Attributes
    ----------
    path : Path
        the target.
    file : IO
        the open temporary file to write to (a write that fails raises :class:`OutputError`
        naming ``path``).

    Used as a context manager, the file is committed when the block ends normally and
    aborted (nothing changes at ``path``) when it raises. A writer that is dropped without
    either is aborted when it is garbage-collected, or by :func:`abort_open_files`.
    """

    def __init__(self, path: str | Path, *, newline: str | None = None, binary: bool = False):
        self.path = check_output_path(path)
        self._tmp: str | None = None
        self._pid = os.getpid()
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp",
                                       dir=self.path.parent)
        except OSError as exc:
            raise OutputError(self.path, f"cannot create the file ({exc.strerror})") from None
        self._tmp = tmp
        raw = _RawFile(fd, "w", closefd=True)
        raw.target = self.path
        buffered = io.BufferedWriter(raw)
        self.file: IO[Any] = cast(IO[Any], buffered if binary else io.TextIOWrapper(
            buffered, encoding="utf-8", newline=newline))
        _OPEN.add(self)

    def commit(self) -> None:
        """Flush, fsync and move the file into place (once; later calls do nothing)."""
        if self._tmp is None and getattr(self, "_published", False) and not self.file.closed:
            try:  # published before (:meth:`publish`): already in place
                self.file.flush()
                os.fsync(self.file.fileno())
            except OSError as exc:
                raise OutputError(self.path, f"cannot be written ({exc.strerror})") from None
            finally:
                _OPEN.discard(self)
                try:
                    self.file.close()
                except OSError:
                    pass
            return
        if self._tmp is None or self.file.closed:
            return
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            os.chmod(self._tmp, 0o666 & ~_umask())  # mkstemp creates 0600
            _check_target(self.path, None)  # it may have appeared while we were writing
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.abort()
            if isinstance(exc, OutputError):
                raise
            raise OutputError(self.path, f"cannot be written ({exc.strerror})") from None
        except BaseException:
            self.abort()
            raise
        self._tmp = None
        _OPEN.discard(self)

    def publish(self) -> None:
        """Move the file into place now and keep it open for writing (a streamed log that a
        killed process must leave readable under its own name). :meth:`commit` then only
        flushes, fsyncs and closes it, :meth:`abort` only closes it (what was published stays).
        Once; later calls do nothing."""
        if self._tmp is None or self.file.closed:
            return
        try:
            self.file.flush()
            os.chmod(self._tmp, 0o666 & ~_umask())  # mkstemp creates 0600
            _check_target(self.path, None)
            os.replace(self._tmp, self.path)
        except OSError as exc:
            self.abort()
            if isinstance(exc, OutputError):
                raise
            raise OutputError(self.path, f"cannot be written ({exc.strerror})") from None
        self._tmp = None
        self._published = True

    def abort(self) -> None:
        """Drop the temporary file; ``path`` is left untouched (idempotent)."""
        _OPEN.discard(self)
        if not self.file.closed:
            try:
                self.file.close()
            except OSError:
                pass  # the unwritten rest goes with the file
        if self._tmp is not None:
            try:
                os.unlink(self._tmp)
            except FileNotFoundError:
                pass
            self._tmp = None

    def __del__(self) -> None:
        if getattr(self, "_tmp", None) is not None and self._pid == os.getpid():
            self.abort()

    def __enter__(self) -> "AtomicFile":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> Literal[False]:
        if exc_type is None:
            self.commit()
        else:
            self.abort()
        return False


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) so that ``path`` holds either the old file or the whole new one."""
    with AtomicFile(path) as f:
        f.file.write(text)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` so that ``path`` holds either the old file or the whole new one."""
    with AtomicFile(path, binary=True) as f:
        f.file.write(data)


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write ``obj`` as JSON (sorted keys, indent 1, no NaN) atomically.

    Raises ``ValueError`` for a non-finite number before anything is created.
    """
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n")


class AtomicDir:
    """A directory that appears whole or not at all: its files are written into a hidden
    staging directory beside ``path`` (``.NAME.XXXX.partial``, the user's umask), and
    :meth:`commit` swaps it in for ``path`` (a previous directory there is removed once the new
    one is in place). Leaving the ``with`` block by an exception, or :meth:`abort`, removes
    the staging directory and leaves ``path`` as it was. A symbolic link at ``path`` is kept:
    the directory it points to is the one replaced.

    Example
    -------
    >>> import os, tempfile
    >>> target = os.path.join(tempfile.mkdtemp(), "report")
    >>> with AtomicDir(target) as d:
    ...     _ = (d.staging / "index.html").write_text("<p>done</p>")
    ...     _ = d.commit()
    >>> os.listdir(target)
    ['index.html']
    """

    def __init__(self, path: str | Path):
        given = Path(path)
        self.path = Path(os.path.realpath(given)) if given.is_symlink() else given
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.staging = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".partial",
                                             dir=self.path.parent))
        os.chmod(self.staging, 0o777 & ~_umask())
        self.committed = False

    def commit(self) -> Path:
        """Put the staged directory in place of ``path``; returns ``path``."""
        old = None
        if os.path.lexists(self.path):
            old = Path(tempfile.mkdtemp(prefix=f".{self.path.name}.", suffix=".old",
                                        dir=self.path.parent))
            os.rmdir(old)
            os.rename(self.path, old)
        try:
            os.rename(self.staging, self.path)
        except OSError:
            if old is not None:
                os.rename(old, self.path)  # put the previous one back
            raise
        self.committed = True
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Remove the staging directory (``path`` is left as it was)."""
        if not self.committed:
            shutil.rmtree(self.staging, ignore_errors=True)

    def __enter__(self) -> "AtomicDir":
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.abort()
