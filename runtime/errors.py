"""Exceptions of the runtime; each subclasses a built-in so callers can catch broadly.

Messages say what was wrong, where (file and key) and what was expected, on one line.
"""

__all__ = ["ChairpilotError", "ModelError", "ArtefactError", "SafetyError"]


class ChairpilotError(Exception):
    """Base of every error the command line reports as one line and a non-zero exit."""


class ModelError(ChairpilotError, ValueError):
    """A model file (TOML) is malformed or describes an impossible chair."""


class ArtefactError(ChairpilotError, ValueError):
    """A design, calibration or weights artefact is malformed, tampered with or out of bounds."""


class SafetyError(ChairpilotError, RuntimeError):
    """The runtime refused to move the chair (a precondition of SAFETY.md is not met)."""
