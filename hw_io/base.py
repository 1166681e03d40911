"""The hardware-backend Protocol (after ros2_control's hardware_interface).

A backend is configured, activated, then read and written once per period by the loop, which owns
time. ``deactivate()`` always puts the brakes on; a backend is a context manager whose exit
deactivates. Controllers never see devices: they see :class:`Measurement` and emit
:class:`Command`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from chairpilot.runtime.loop import Command  # the one definition (re-exported here)

__all__ = ["Measurement", "Command", "Backend", "BackendContext", "DeviceContext"]


@dataclass(frozen=True)
class Measurement:
    """One encoder frame.

    ``ticks_right`` / ``ticks_left`` are the raw counters, modulo 2**counter_bits (they wrap);
    ``valid`` is False when no fresh frame arrived this period (the values then repeat the last
    frame and must not be used). ``seq`` counts frames from the device.
    """

    t: float  # [s] device time stamp
    ticks_right: int
    ticks_left: int
    seq: int
    valid: bool = True


@runtime_checkable
class Backend(Protocol):
    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def read(self, t: float, dt: float) -> Measurement: ...

    def write(self, t: float, dt: float, command: Command) -> None: ...

    def deactivate(self) -> None: ...


class BackendContext:
    """Mixin: ``with backend:`` configures and activates; leaving always deactivates."""

    def __enter__(self):
        self.configure()
        self.activate()
        return self

    def __exit__(self, *exc: object) -> None:
        self.deactivate()  # type: ignore[attr-defined]  # the Backend the mixin is part of


class DeviceContext(BackendContext):
    """Mixin of a backend on a device connection (a port, a bus): leaving the ``with`` block
    deactivates (brakes on) and then always closes the connection (``close()``)."""

    def __exit__(self, *exc: object) -> None:
        try:
            super().__exit__(*exc)
        finally:
            self.close()  # type: ignore[attr-defined]  # the backend the mixin is part of
