"""Exceptions and warnings of the runtime; each subclasses a built-in so callers can catch broadly.

Messages say what was wrong, where (file and key) and what was expected, on one line.

Errors refuse: the command line prints one line and exits 2. Warnings do not: a value that is
possible but unusual (a sampling period of 80 ms, a speed limit the wheel limit never lets the
chair reach) is accepted and reported through Python's :mod:`warnings` with a
:class:`ChairpilotWarning` category, which the command line prints as one
``chairpilot COMMAND: warning: ...`` line each; the library also keeps them on the object they
concern (e.g. :attr:`chairpilot.runtime.model.ChairModel.warnings`).
"""

import sys

__all__ = ["too_long_integer", "ChairpilotError", "ModelError", "ArtefactError", "MismatchError", "SafetyError",
           "ChairpilotWarning", "ModelWarning", "AcceptanceWarning"]


class ChairpilotError(Exception):
    """Base of every error the command line reports as one line and a non-zero exit."""


class ModelError(ChairpilotError, ValueError):
    """A model file (TOML) is malformed or describes an impossible chair."""


class ArtefactError(ChairpilotError, ValueError):
    """A design, calibration or weights artefact is malformed, tampered with or out of bounds."""


class MismatchError(ChairpilotError, ValueError):
    """Two valid files that must describe the same chair do not (SAFETY D6): the message names
    both files and what differs."""


class SafetyError(ChairpilotError, RuntimeError):
    """The runtime refused to move the chair (a precondition of docs/safety.md is not met)."""


class ChairpilotWarning(UserWarning):
    """Base of the warnings meant for the user (one line each, naming the file, key and value)."""


class ModelWarning(ChairpilotWarning):
    """A model file is valid but a value in it is unusual for a wheelchair."""


class AcceptanceWarning(ChairpilotWarning):
    """A design that was not accepted on the tasks is simulated (it is refused on a real chair,
    SAFETY S16)."""


def too_long_integer() -> str:
    """What to say of a file with an integer longer than Python reads (its ``int()`` refuses
    more than ``sys.get_int_max_str_digits()`` digits with a ValueError): one line, no advice
    about the interpreter."""
    return (f"an integer with more than {sys.get_int_max_str_digits()} digits (no value of a "
            "chairpilot file is that long)")
