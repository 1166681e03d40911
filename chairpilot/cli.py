"""The ``chairpilot`` command line: one entry point, one subcommand per task.

Importing this module costs only argparse: each subcommand's handler is imported when it runs,
so ``chairpilot run`` and ``chairpilot emulate`` on the chair load the runtime, hw_io and the
simulation, never the design stage or its libraries. A missing optional library is one line
naming the extra to install (``pip install 'chairpilot[design]'``), exit status 2.

What the user sees on stderr:

* every error a user can cause: one line ``chairpilot COMMAND: error: ...`` and exit status 2;
  anything unexpected: one line and status 70 (``CHAIRPILOT_DEBUG=1`` for the traceback);
* before any work, the options are checked centrally (:func:`check_options`): every output
  path (:data:`OUTPUT_DESTS`; docs/safety.md D4) and every seed (:data:`INTEGER_RANGES`);
* chairpilot's own warnings (:class:`chairpilot.runtime.errors.ChairpilotWarning`, e.g. an unusual value
  in a model file): one line each, ``chairpilot COMMAND: warning: ...``, once per message;
* warnings of the libraries underneath (scipy, numpy, casadi, cvxpy: Python warnings and log
  records) are not the user's business and are not shown; ``CHAIRPILOT_DEBUG=1`` shows them.
"""

from __future__ import annotations

import argparse
import errno
import importlib
import logging
import os
import stat
import sys
import warnings
from types import TracebackType
from typing import Any

from chairpilot.runtime.atomicfile import OutputError, abort_open_files, check_output_dir, check_output_path
from chairpilot.runtime.errors import ChairpilotError, ChairpilotWarning
from chairpilot.runtime.termination import Terminated
from chairpilot.runtime.version import __version__

__all__ = ["main", "build_parser", "check_options", "output_options", "OUTPUT_DESTS",
           "DIRECTORY_OUT", "REWRITTEN_INPUTS", "INTEGER_RANGES"]

#: the modules of :mod:`chairpilot.commands`, in the order ``--help`` lists their subcommands
COMMAND_MODULES = ("design", "check", "calibrate", "train", "simulate", "plot", "emulate", "report",
                   "identify", "montecarlo", "codegen", "sweep")

# --------------------------------------------------------------------------- declared outputs
#: The options that name what a command writes, by argparse ``dest``: ``"file"`` (one file,
#: written atomically) or ``"dir"`` (a directory the command writes files into). Checked before
#: the command runs. Every ``--out`` and ``--log`` is a file and every ``--report`` a directory,
#: except the ``--out`` of the commands in :data:`DIRECTORY_OUT`. A command module can declare
#: its own outputs instead: ``parser.set_defaults(output_options={"out": "dir", ...})``.
OUTPUT_DESTS: dict[str, str] = {"out": "file", "log": "file", "report": "dir"}
#: the commands whose ``--out`` is a directory
DIRECTORY_OUT = frozenset({"report", "excite", "codegen"})
#: inputs that a command also rewrites in place: (command, dest) -> the option whose absence
#: makes it so (None: always). ``calibrate --design`` receives the calibrated geometry;
#: ``train`` overwrites ``--design`` unless ``--out`` is given.
REWRITTEN_INPUTS: dict[tuple[str, str], str | None] = {("calibrate", "design"): None,
                                                        ("train", "design"): "out"}
#: whole-number options checked for every command that has them: dest -> [lo, hi]
INTEGER_RANGES: dict[str, tuple[int, int]] = {"seed": (0, 2**32 - 1)}


class _Parser(argparse.ArgumentParser):
    """argparse that reports a usage error as one line (and exit status 2)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    """The ``chairpilot`` parser: every subcommand registered by its module."""
    p = _Parser(prog="chairpilot", description="Path-following control of a smart powered "
                "wheelchair: design, calibrate, train, simulate, run, report.")
    p.add_argument("--version", action="version", version=f"chairpilot {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in COMMAND_MODULES:
        importlib.import_module(f"chairpilot.commands.{name}").register(sub)
    return p


def _flag(dest: str) -> str:
    return "--" + dest.replace("_", "-")


def output_options(args: argparse.Namespace) -> list[tuple[str, str, str]]:
    """The outputs of the parsed command: ``(dest, path, "file" | "dir")``, given ones only."""
    declared = getattr(args, "output_options", None)
    command = getattr(args, "command", "")
    if declared is None:
        declared = {dest: ("dir" if dest == "out" and command in DIRECTORY_OUT else kind)
                    for dest, kind in OUTPUT_DESTS.items()}
    out = [(dest, getattr(args, dest), kind) for dest, kind in declared.items()
           if isinstance(getattr(args, dest, None), str)]
    for (cmd, dest), unless in REWRITTEN_INPUTS.items():
        value = getattr(args, dest, None)
        if cmd == command and isinstance(value, str) and (
                unless is None or getattr(args, unless, None) is None):
            out.append((dest, value, "file"))
    return out


def _same_file(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.abspath(a) == os.path.abspath(b)


def _input_files(args: argparse.Namespace, skip: set[str]) -> list[tuple[str, str]]:
    """``(dest, path)`` of every other option naming an existing file (lists included)."""
    found = []
    for dest, value in vars(args).items():
        if dest in skip or dest in ("command", "handler"):
            continue
        for v in (value if isinstance(value, (list, tuple)) else [value]):
            if isinstance(v, str) and v and os.path.isfile(v):
                found.append((dest, v))
    return found


def _check_outputs(args: argparse.Namespace) -> None:
    """Every output path can be written; none names another output or an input file."""
    outputs = output_options(args)
    command = getattr(args, "command", "")
    for dest, path, kind in outputs:
        try:
            (check_output_dir if kind == "dir" else check_output_path)(path, option=_flag(dest))
        except OutputError as exc:
            if (command, dest) not in REWRITTEN_INPUTS:
                raise
            unless = REWRITTEN_INPUTS[(command, dest)]
            raise OutputError(path, f"{exc.reason} ({command} rewrites {_flag(dest)}"
                              + (f" unless {_flag(unless)} is given)" if unless else ")"),
                              option=_flag(dest)) from None
    for i, (dest_a, a, _) in enumerate(outputs):
        for dest_b, b, _ in outputs[i + 1:]:
            if _same_file(a, b):
                raise OutputError(b, f"is also {_flag(dest_a)}; give each output its own file",
                                  option=_flag(dest_b))
    skip = {d for d, _, _ in outputs} | {d for (c, d) in REWRITTEN_INPUTS if c == command}
    for dest, value in _input_files(args, skip):
        for out_dest, path, kind in outputs:
            if kind == "file" and _same_file(path, value):
                raise OutputError(path, f"is the input {_flag(dest)}; refusing to overwrite it",
                                  option=_flag(out_dest))


def _check_integers(args: argparse.Namespace) -> None:
    for dest, (lo, hi) in INTEGER_RANGES.items():
        v = getattr(args, dest, None)
        if isinstance(v, int) and not isinstance(v, bool) and not lo <= v <= hi:
            raise ChairpilotError(f"option {_flag(dest)}: {v} must be a whole number in "
                                  f"[{lo}, {hi}]")


#: options that name a device on purpose (a serial port, the pty an emulator serves)
DEVICE_OPTIONS = frozenset({"port"})
#: positional arguments, as their usage names them: (command, dest) -> name
_POSITIONAL = {("check", "file"): "FILE.json", ("plot", "log"): "LOG.csv"}


def _check_inputs(args: argparse.Namespace) -> None:
    """An input that is a FIFO, a device or a socket is refused before anything reads it (a
    FIFO nobody writes would hang the command; a device never ends)."""
    skip = {d for d, _, _ in output_options(args)} | DEVICE_OPTIONS | {"command", "handler"}
    for dest, value in vars(args).items():
        if dest in skip:
            continue
        for v in (value if isinstance(value, (list, tuple)) else [value]):
            if not isinstance(v, str) or not v:
                continue
            try:
                mode = os.stat(v).st_mode
            except (OSError, ValueError):
                continue  # absent (or not a path): the command's own reader says so
            if stat.S_ISFIFO(mode) or stat.S_ISCHR(mode) or stat.S_ISBLK(mode) \
                    or stat.S_ISSOCK(mode):
                what = ("a FIFO (named pipe)" if stat.S_ISFIFO(mode) else
                        "a socket" if stat.S_ISSOCK(mode) else "a device")
                name = _POSITIONAL.get((getattr(args, "command", ""), dest), _flag(dest))
                raise ChairpilotError(f"{name} {v}: is {what}, not a regular file (inputs are "
                                      "read from files)")


def check_options(args: argparse.Namespace) -> None:
    """The checks every command gets before its handler runs (and before any work).

    Raises
    ------
    ChairpilotError
        a seed out of range, or (:class:`chairpilot.runtime.atomicfile.OutputError`) an output path that
        cannot be written: an existing symbolic link, directory, FIFO or device (never
        replaced), a missing or read-only directory, a path under a regular file, two outputs
        or an output and an input naming the same file; an input that is a FIFO, a device or
        a socket (:data:`DEVICE_OPTIONS` name devices on purpose).
    """
    _check_integers(args)
    _check_outputs(args)
    _check_inputs(args)


# --------------------------------------------------------------------------- what reaches stderr
class _Stderr:
    """Routes warnings while a command runs: chairpilot's own as one line each, the libraries'
    away from the user (shown as Python shows them with ``CHAIRPILOT_DEBUG``)."""

    def __init__(self, debug: bool):
        self.debug = debug
        self.prog = "chairpilot"
        self.seen: set[str] = set()
        self._catch = warnings.catch_warnings()
        self._handler: logging.Handler | None = None
        self._disabled = logging.NOTSET

    def __enter__(self) -> "_Stderr":
        self._catch.__enter__()
        warnings.simplefilter("always", ChairpilotWarning)
        warnings.showwarning = self._route
        self._handler = _DebugHandler() if self.debug else _QuietHandler()
        logging.getLogger().addHandler(self._handler)
        self._disabled = logging.root.manager.disable
        if not self.debug:  # (also a library's logger with its own handler, cvxpy's among them)
            logging.disable(logging.CRITICAL)
        return self

    def _route(self, message: Warning | str, category: type[Warning], filename: str,
               lineno: int, file: Any = None, line: str | None = None) -> None:
        if issubclass(category, ChairpilotWarning):
            text = " ".join(str(message).split())
            if text not in self.seen:
                self.seen.add(text)
                print(f"{self.prog}: warning: {text}", file=sys.stderr, flush=True)
        elif self.debug:
            sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._handler is not None:
            logging.getLogger().removeHandler(self._handler)
            logging.disable(self._disabled)
        self._catch.__exit__(exc_type, exc, tb)


class _QuietHandler(logging.Handler):
    """Takes the libraries' log records, which Python would otherwise print to stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        pass


class _DebugHandler(logging.StreamHandler):
    """With ``CHAIRPILOT_DEBUG``: the libraries' log records on stderr, with their logger."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)
        self.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))


# --------------------------------------------------------------------------- errors
#: optional libraries -> the extra that installs them
EXTRAS = {"casadi": "design", "scipy": "design", "control": "design", "cvxpy": "design",
          "matplotlib": "design", "serial": "hw",
          "can": "hw", "cantools": "hw", "dask": "dask", "distributed": "dask",
          "rosbags": "ros", "mcap": "ros"}

#: system errors that come from the user's environment (files, disks), not from a bug
_USER_ERRNOS = frozenset({errno.ENOENT, errno.EACCES, errno.EPERM, errno.EISDIR, errno.ENOTDIR,
                          errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EROFS, errno.ENAMETOOLONG,
                          errno.ELOOP})


def missing_extra(exc: ModuleNotFoundError) -> str | None:
    """The one-line message for a missing optional library, or None if it is not one of ours."""
    top = (exc.name or "").split(".")[0]
    extra = EXTRAS.get(top)
    if extra is None:
        return None
    return (f"this command needs the {top!r} package of the {extra!r} extra: "
            f"pip install 'chairpilot[{extra}]'")


def main(argv: list[str] | None = None) -> int:
    """Run one subcommand; returns its exit status (0 success, 1 task failed, 2 bad input or
    missing hardware, 70 internal error, 130/143 interrupted or terminated)."""
    debug = bool(os.environ.get("CHAIRPILOT_DEBUG"))
    with _Stderr(debug) as stderr:
        try:
            return _dispatch(argv, stderr)
        finally:
            abort_open_files()  # a writer left open by a failed command leaves no temporary


def _dispatch(argv: list[str] | None, stderr: _Stderr) -> int:
    prog = "chairpilot"
    try:
        args = build_parser().parse_args(argv)
        prog = stderr.prog = f"chairpilot {args.command}"
        check_options(args)
        return int(args.handler(args) or 0)
    except Terminated as exc:  # a signal ended a run after a controlled stop (S11)
        try:
            print(f"{prog}: {exc}", file=sys.stderr)
        except OSError:  # after SIGHUP the terminal may be gone
            pass
        return exc.exit_code
    except ChairpilotError as exc:
        print(f"{prog}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        if exc.errno not in _USER_ERRNOS:
            return _internal_error(prog, exc)
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"{prog}: error: {where}{exc.strerror}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:
        message = missing_extra(exc)
        if message is None:
            return _internal_error(prog, exc)
        print(f"{prog}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # never a traceback for the user; debug switch for developers
        return _internal_error(prog, exc)


def _one_line(exc: BaseException) -> str:
    """The message of ``exc`` on one line (a stray newline never breaks the promise)."""
    return " ".join(str(exc).split())


def _internal_error(prog: str, exc: Exception) -> int:
    """One line and exit status 70 (the traceback with ``CHAIRPILOT_DEBUG=1``)."""
    if os.environ.get("CHAIRPILOT_DEBUG"):
        raise exc
    print(f"{prog}: internal error: {exc.__class__.__name__}: {_one_line(exc)} "
          "(set CHAIRPILOT_DEBUG=1 for details)", file=sys.stderr)
    return 70


if __name__ == "__main__":
    sys.exit(main())
