"""Exceptions of the design stage (each subclasses a built-in)."""

from chairpilot.runtime.errors import ChairpilotError, ModelError

__all__ = ["ModelError", "DesignError", "CalibrationError", "TrainingError"]


class DesignError(ChairpilotError, ValueError):
    """The model cannot be decoupled, reduced or stabilised; the message gives the reason."""


class CalibrationError(ChairpilotError, ValueError):
    """Calibration runs are malformed, too few or inconsistent."""


class TrainingError(ChairpilotError, RuntimeError):
    """Training did not converge or produced a controller that does not verify."""
