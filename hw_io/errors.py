"""Exceptions of the hardware layer."""

from chairpilot.runtime.errors import ChairpilotError

__all__ = ["HardwareError", "ProtocolError"]


class HardwareError(ChairpilotError, RuntimeError):
    """A device is missing, refused to configure, or went away."""


class ProtocolError(ChairpilotError, ValueError):
    """A frame of the serial protocol is malformed (bad length, CRC, framing)."""
