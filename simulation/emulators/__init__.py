"""The device emulators: simulated serial, WHILL and ODrive chairs behind a pty or a virtual CAN bus, byte for byte as the devices speak.

Which emulator stands in for which backend is the backend registry's
(:data:`chairpilot.hw_io.backends.BACKENDS`, its ``emulator``): :func:`emulator_class` resolves
it here, at the simulation layer, so hw_io never imports upwards.
"""

from __future__ import annotations

from typing import Any

__all__ = ["emulator_class"]


def emulator_class(name: str) -> Any:
    """The emulator class of backend ``name`` (imported now).

    Raises
    ------
    HardwareError
        an unknown backend, one without an emulator, or its module missing a package.
    """
    from chairpilot.hw_io.backends import backend_spec, resolve
    from chairpilot.hw_io.errors import HardwareError

    spec = backend_spec(name)
    if spec.emulator is None:
        raise HardwareError(f"backend {name} has no device emulator (a simulated chair)")
    return resolve(spec.emulator, spec=spec)
