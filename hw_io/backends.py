"""The backend registry: every chair backend by name, in ONE table (:data:`BACKENDS`).

Each entry says what the backend is (:class:`BackendSpec`): the class that drives it, the
settings of its model-file section ``[backend.NAME]`` (devices only), how it is opened from
those settings, whether it takes ``--port`` / ``--baud``, and the emulator that stands in for
its device. The command line takes its ``--backend`` and ``--device`` choices from here, the
model-file sections are validated and the devices opened through here
(:mod:`chairpilot.hw_io.backend_sections`), and the conformance suite runs over every entry.

Where a thing lives is written as an import path, ``"package.module:name"``, resolved only
when it is used (:func:`resolve`): importing the registry imports no backend, so a run on
one chair loads that chair's driver only (pyserial, python-can and MuJoCo stay optional),
and the registry can name the simulated chairs and the emulators (the simulation layer,
above hw_io) without hw_io importing upwards: hw_io resolves only its own paths; the
simulation layer resolves the others (:func:`chairpilot.simulation.emulators.emulator_class`).

Adding a backend: its module (a class implementing :class:`chairpilot.hw_io.base.Backend`,
a settings class with ``from_section(section, *, source)``, an opener
``open(settings, *, port, ts, geometry, baudrate, clock)``, where ``clock`` is the backend's
time, :class:`chairpilot.runtime.clock.DeviceClock`), its emulator, one entry below, and its
section name in :data:`chairpilot.runtime.model.BACKEND_NAMES` (the runtime's parser lists the
sections it accepts; a test checks the two agree).

Example
-------
>>> [s.name for s in BACKENDS.values() if not s.simulated]
['serial', 'whill', 'odrive']
>>> backend_spec("whill").port
"the chair's serial device"
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from .errors import HardwareError

__all__ = ["BackendSpec", "BACKENDS", "backend_spec", "backend_names", "device_backends",
           "simulated_backends", "port_backends", "baud_backends", "pty_emulated", "resolve"]

#: how an emulator reaches its backend: a pseudo-terminal, or python-can's virtual CAN bus
TRANSPORTS = ("pty", "can")


@dataclass(frozen=True)
class BackendSpec:
    """One backend of the registry.

    Attributes
    ----------
    name : the name of ``--backend NAME`` and of the section ``[backend.NAME]``
    title : how messages name it ("the WHILL backend")
    simulated : a simulated chair in-process (no device, no section)
    chair : import path of the backend class
    settings : import path of the section's settings class (``from_section(section, *,
        source)``; None for simulated chairs)
    opener : import path of ``open(settings, *, port, ts, geometry, baudrate, clock)``, the
        unopened backend (devices) keeping its time on ``clock``
    section_check : import path of ``check(model, settings, section, geometry, *,
        geometry_source, ts)``: the section's rules against the odometry geometry and the loop
        period (None: none)
    port : what ``--port`` names ("the chair's serial device"); None: no ``--port``
    baudrate : it takes ``--baud`` (a serial line whose speed the host sets)
    needs_section : the line ``run`` says when the model file has no section (None: its
        defaults serve)
    emulator : import path of its device emulator (the simulation layer); None: simulated
    transport : how the emulator reaches the backend (:data:`TRANSPORTS`; ``"pty"``: served
        by ``chairpilot emulate --device NAME``)
    extra : the pip extra its modules need (named when they cannot be imported)
    """

    name: str
    title: str
    simulated: bool
    chair: str
    settings: str | None = None
    opener: str | None = None
    section_check: str | None = None
    port: str | None = None
    baudrate: bool = False
    needs_section: str | None = None
    emulator: str | None = None
    transport: str | None = None
    extra: str | None = None

    def __post_init__(self) -> None:
        if self.simulated == (self.settings is not None or self.opener is not None):
            raise ValueError(f"backend {self.name}: a device has settings and an opener, "
                             "a simulated chair neither")
        if self.transport is not None and self.transport not in TRANSPORTS:
            raise ValueError(f"backend {self.name}: transport {self.transport!r}")
        if (self.emulator is None) != (self.transport is None):
            raise ValueError(f"backend {self.name}: an emulator has a transport")


_HW = "chairpilot.hw_io"
_SIM = "chairpilot.simulation"

#: every backend, by name, in the order the command line lists them
BACKENDS: Mapping[str, BackendSpec] = MappingProxyType({s.name: s for s in (
    BackendSpec("sim", "sim", simulated=True,  # the linear 2x2 model, in-process
                chair=f"{_SIM}.sim_chair:SimChair"),
    BackendSpec("physics", "physics", simulated=True,  # a rigid-body chair in MuJoCo
                chair=f"{_SIM}.physics.chair:PhysicsChair", extra="physics"),
    BackendSpec("serial", "serial", simulated=False,  # chairpilot's serial protocol
                chair=f"{_HW}.serial_chair:SerialChair",
                settings=f"{_HW}.backend_sections:SerialSettings",
                opener=f"{_HW}.backend_sections:open_serial",
                port="the motor controller's serial device", baudrate=True,
                emulator=f"{_SIM}.emulators.serial:Emulator", transport="pty", extra="hw"),
    BackendSpec("whill", "WHILL", simulated=False,  # a WHILL Model CR, serial
                chair=f"{_HW}.whill:WhillChair",
                settings=f"{_HW}.whill:WhillSettings",
                opener=f"{_HW}.backend_sections:open_whill",
                section_check=f"{_HW}.backend_sections:check_whill_section",
                port="the chair's serial device",
                emulator=f"{_SIM}.emulators.whill:WhillEmulator", transport="pty", extra="hw"),
    BackendSpec("odrive", "ODrive", simulated=False,  # two ODrive axes over CAN
                chair=f"{_HW}.odrive:OdriveChair",
                settings=f"{_HW}.odrive:OdriveSettings",
                opener=f"{_HW}.backend_sections:open_odrive",
                needs_section="the ODrive backend needs interface, channel, right_node, "
                              "left_node, ... (see the README, 'Driving an ODrive chair')",
                emulator=f"{_SIM}.emulators.odrive:OdriveEmulator", transport="can",
                extra="hw"),
)})


def backend_spec(name: str) -> BackendSpec:
    """The entry of backend ``name``.

    Raises
    ------
    HardwareError
        an unknown name, with the names known.
    """
    spec = BACKENDS.get(name)
    if spec is None:
        raise HardwareError(f"unknown backend {name!r} (expected one of "
                            f"{', '.join(BACKENDS)})")
    return spec


def backend_names() -> tuple[str, ...]:
    """Every backend (``run --backend``, ``excite --backend``)."""
    return tuple(BACKENDS)


def simulated_backends() -> tuple[str, ...]:
    """The simulated chairs (``simulate --backend``)."""
    return tuple(n for n, s in BACKENDS.items() if s.simulated)


def device_backends() -> tuple[str, ...]:
    """The backends that drive a device (each with a ``[backend.NAME]`` section)."""
    return tuple(n for n, s in BACKENDS.items() if not s.simulated)


def port_backends() -> tuple[str, ...]:
    """The backends that take ``--port``."""
    return tuple(n for n, s in BACKENDS.items() if s.port is not None)


def baud_backends() -> tuple[str, ...]:
    """The backends that take ``--baud``."""
    return tuple(n for n, s in BACKENDS.items() if s.baudrate)


def pty_emulated() -> tuple[str, ...]:
    """The devices ``chairpilot emulate --device`` serves on a pseudo-terminal."""
    return tuple(n for n, s in BACKENDS.items() if s.transport == "pty")


def resolve(path: str, *, spec: BackendSpec | None = None) -> Any:
    """The object an import path ``"package.module:name"`` names, imported now.

    Raises
    ------
    HardwareError
        the module cannot be imported (an optional package missing): one line naming the
        backend and the extra to install, when ``spec`` is given.
    """
    module, _, attr = path.partition(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        if spec is None:
            raise
        hint = f"; pip install 'chairpilot[{spec.extra}]'" if spec.extra else ""
        raise HardwareError(f"the {spec.title} backend is not available ({exc}{hint})") from None
