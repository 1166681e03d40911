"""The model file's ``[backend.NAME]`` sections, validated, and the device backends they open.

The runtime keeps each section as written
(:attr:`chairpilot.runtime.model.ChairModel.backends`); the hardware layer knows the devices,
so it validates them here, each by its entry in the backend registry
(:mod:`chairpilot.hw_io.backends`: its settings class, its rules, its opener):
:func:`check_backend_sections` (every section of a model file: ``chairpilot check --model``)
and :func:`backend_settings` (one backend's settings, its defaults when the section is absent). :func:`open_backend` builds
the device backend of ``chairpilot run|excite --backend serial|whill|odrive`` (unopened: the
loop configures and activates it).

Sections:

* ``[backend.serial]``: ``baudrate`` [bit/s] (default 115200).
* ``[backend.whill]``: see :class:`chairpilot.hw_io.whill.WhillSettings`.
* ``[backend.odrive]``: see ``chairpilot.hw_io.odrive.OdriveSettings`` (two ODrive axes over CAN).

Example
-------
>>> from chairpilot.runtime.model import parse_model
>>> m = parse_model('[backend.whill]\\nmode = "velocity"\\n', source="chair.toml",
...                 require_plant=False)
>>> backend_settings(m, "whill").mode
'velocity'
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from chairpilot.runtime.clock import WALL_TIME, DeviceClock
from chairpilot.runtime.model import ChairModel, Geometry

from . import backends as registry
from .backends import device_backends, resolve
from .base import DeviceContext
from .errors import HardwareError

__all__ = ["SerialSettings", "DEVICE_BACKENDS", "DIMENSION_RTOL", "WHILL_TS_MIN",
           "backend_settings", "check_backend_sections", "check_backend_geometry",
           "check_whill_section", "open_backend", "open_serial", "open_whill", "open_odrive"]

#: backends that drive a device (each takes ``--port`` or a bus from its section): the
#: registry's (:func:`chairpilot.hw_io.backends.device_backends`)
DEVICE_BACKENDS = device_backends()


@dataclass(frozen=True)
class SerialSettings:
    """``[backend.serial]``: ``baudrate`` [bit/s]."""

    baudrate: int = 115200

    @classmethod
    def from_section(cls, section: Mapping | None, *, source: str) -> "SerialSettings":
        section = dict(section or {})
        extra = sorted(set(section) - {"baudrate"})
        if extra:
            raise HardwareError(f"{source}: [backend.serial] {extra[0]}: unknown key (expected "
                                "baudrate)")
        b = section.get("baudrate", 115200)
        if isinstance(b, bool) or not isinstance(b, int) or b <= 0:
            raise HardwareError(f"{source}: [backend.serial] baudrate = {b!r}: expected a "
                                "positive whole number [bit/s]")
        return cls(b)


def _settings_class(name: str) -> Any:
    """The settings class of device backend ``name`` (its registry entry's)."""
    spec = registry.BACKENDS.get(name)
    if spec is None or spec.settings is None:
        raise HardwareError(f"unknown backend {name!r} (expected one of "
                            f"{', '.join(device_backends())})")
    try:
        return resolve(spec.settings, spec=spec)
    except HardwareError as exc:
        raise HardwareError(f"[backend.{name}] cannot be checked: {exc}") from None


def backend_settings(model: ChairModel, name: str) -> Any:
    """The validated settings of backend ``name`` from ``model`` (defaults when absent).

    Raises
    ------
    HardwareError (a ChairpilotError)
        naming the model file, the section, the key and the value.
    """
    section = getattr(model, "backends", {}).get(name)
    needs = getattr(registry.BACKENDS.get(name), "needs_section", None)
    if needs is not None and section is None:
        raise HardwareError(f"{model.source}: no [backend.{name}] section: {needs}")
    return _settings_class(name).from_section(section or {}, source=model.source)


def check_backend_sections(model: ChairModel) -> dict[str, Any]:
    """Validate every ``[backend.NAME]`` section of ``model`` with every rule ``run`` applies
    (:func:`check_backend_geometry` against the file's own ``[geometry]`` and ts); the
    settings by name."""
    out = {name: backend_settings(model, name) for name in getattr(model, "backends", {})}
    where = f"{model.source} [geometry]" + (" (the paper's default)"
                                            if "geometry" in model.defaults_used else "")
    for name in out:
        check_backend_geometry(model, name, model.geometry, geometry_source=where, ts=model.ts)
    return out


#: a ``[backend.NAME]`` dimension further than this (relative) from ``[geometry]`` disagrees:
#: the wheels of another chair (a calibration moves them by a few per cent at most)
DIMENSION_RTOL = 0.10
#: the fastest loop a WHILL serves: its data set 1 streams at 10 ms or slower [s]
WHILL_TS_MIN = 0.01


def check_backend_geometry(model: ChairModel, name: str, geometry: Geometry, *,
                           geometry_source: str, ts: float) -> None:
    """Refuse a ``[backend.NAME]`` section of ``model`` that disagrees with the odometry
    ``geometry`` (of ``geometry_source``) or the loop period ``ts`` [s], by the backend's own
    rules (its registry entry's ``section_check``; the WHILL's: :func:`check_whill_section`).
    ``run`` and ``excite`` apply it with the design's geometry, ``check --model`` with the
    file's own.

    Raises
    ------
    HardwareError
        one line naming the file, the key, both values.
    """
    spec = registry.BACKENDS.get(name)
    if spec is None or spec.section_check is None:
        return
    check = resolve(spec.section_check, spec=spec)
    check(model, backend_settings(model, name), dict(getattr(model, "backends", {}).get(name)
                                                     or {}),
          geometry, geometry_source=geometry_source, ts=ts)


def check_whill_section(model: ChairModel, settings: Any, section: Mapping, geometry: Geometry,
                        *, geometry_source: str, ts: float) -> None:
    """The WHILL's rules: its encoder scale (``ticks_per_rev``, default 4096) must be the
    geometry's, a ``wheel_diameter`` or ``tread`` it gives must be within
    :data:`DIMENSION_RTOL` of the geometry's diameters and wheelbase, and ts at least
    :data:`WHILL_TS_MIN`."""
    if settings.ticks_per_rev != geometry.ticks_per_rev:
        raise HardwareError(f"{model.source}: [backend.whill] ticks_per_rev = "
                            f"{settings.ticks_per_rev}"
                            + ("" if "ticks_per_rev" in section else " (the default)")
                            + f" but {geometry_source} has ticks_per_rev = "
                            f"{geometry.ticks_per_rev}: refusing a wrong encoder scale "
                            "(SAFETY H7)")
    pairs = [("wheel_diameter", settings.wheel_diameter, "d_right", geometry.d_right),
             ("wheel_diameter", settings.wheel_diameter, "d_left", geometry.d_left),
             ("tread", settings.tread, "wheelbase", geometry.wheelbase)]
    for key, value, gkey, gvalue in pairs:
        if key in section and abs(value - gvalue) > DIMENSION_RTOL * gvalue:
            raise HardwareError(f"{model.source}: [backend.whill] {key} = {value:g} m "
                                f"disagrees with {geometry_source} {gkey} = {gvalue:g} m "
                                f"(more than {100 * DIMENSION_RTOL:g} % apart): the files "
                                "describe different chairs")
    if ts < WHILL_TS_MIN - 1e-12:
        raise HardwareError(f"{model.source}: [backend.whill]: ts = {ts:g} s is faster than "
                            f"the WHILL's data stream ({1e3 * WHILL_TS_MIN:g} ms or slower)")


def open_backend(name: str, *, model: ChairModel, ts: float, geometry: Geometry,
                 port: str | None = None, baudrate: int | None = None,
                 geometry_source: str = "the odometry geometry",
                 clock: DeviceClock = WALL_TIME) -> Any:
    """The (unopened) device backend ``name`` configured from ``model``'s section, by its
    registry entry (:data:`chairpilot.hw_io.backends.BACKENDS`: its opener).

    Parameters
    ----------
    name : a device backend: "serial", "whill" or "odrive"
    model : the model file holding the ``[backend.NAME]`` section (defaults when absent;
        the ODrive needs its section)
    ts : the loop period [s]
    geometry : the odometry geometry: its encoder (``ticks_per_rev``, ``counter_bits``) is
        what the backend must report (refused otherwise, H7)
    port : the serial device (serial, whill)
    baudrate : overrides ``[backend.serial] baudrate``
    geometry_source : where ``geometry`` comes from (named when the section disagrees with it:
        :func:`check_backend_geometry`)
    clock : the backend's time (:class:`chairpilot.runtime.clock.DeviceClock`): the wall clock,
        or a lock-step emulator's (:meth:`chairpilot.runtime.clock.SimClock.device_time`)
    """
    spec = registry.BACKENDS.get(name)
    if spec is None or spec.opener is None:
        raise HardwareError(f"unknown backend {name!r} (expected one of "
                            f"{', '.join(device_backends())})")
    if spec.port is not None and not port:
        raise HardwareError(f"--backend {name} needs --port DEV ({spec.port})")
    if spec.port is None and port:
        raise HardwareError(f"--port is not used with --backend {name}: the "
                            + ("CAN interface and channel" if spec.transport == "can"
                               else "device")
                            + f" come from [backend.{name}] in --model")
    settings = backend_settings(model, name)
    check_backend_geometry(model, name, geometry, geometry_source=geometry_source, ts=ts)
    opener = resolve(spec.opener, spec=spec)
    return opener(settings, port=port, ts=ts, geometry=geometry, baudrate=baudrate, clock=clock)


def open_serial(settings: SerialSettings, *, port: str | None, ts: float, geometry: Geometry,
                baudrate: int | None, clock: DeviceClock = WALL_TIME) -> Any:
    """The serial motor controller on ``port`` (``baudrate`` overrides the section's)."""
    from .serial_chair import SerialChair

    return SerialChair(str(port), ts=ts, baudrate=baudrate or settings.baudrate,
                       counter_bits=geometry.counter_bits, ticks_per_rev=geometry.ticks_per_rev,
                       clock=clock)


def open_whill(settings: Any, *, port: str | None, ts: float, geometry: Geometry,
               baudrate: int | None, clock: DeviceClock = WALL_TIME) -> Any:
    """The WHILL Model CR on ``port`` (its line speed is fixed: no ``baudrate``)."""
    from .whill import WhillChair

    return WhillChair(str(port), ts=ts, settings=settings, ticks_per_rev=geometry.ticks_per_rev,
                      counter_bits=geometry.counter_bits, clock=clock)


def open_odrive(settings: Any, *, port: str | None, ts: float, geometry: Geometry,
                baudrate: int | None, clock: DeviceClock = WALL_TIME) -> Any:
    """The two ODrive axes of the section's CAN bus, seen with the run's reporting
    attributes (:class:`_DeviceView`)."""
    from .odrive import OdriveChair

    return _DeviceView(OdriveChair(settings, ts=ts, ticks_per_rev=geometry.ticks_per_rev,
                                   counter_bits=geometry.counter_bits, clock=clock))


@dataclass(frozen=True)
class _NoStats:
    encoder_frames: int = 0
    bad_frames: int = 0
    lost_frames: int = 0
    disconnects: int = 0
    device_trips: int = 0


class _DeviceView(DeviceContext):
    """A backend seen with the run's reporting attributes (``stats``, ``disconnect_*``,
    ``trip_*``, ``fault_reason``, ``close``): those it lacks read as "nothing happened".
    ``with`` configures and activates; leaving deactivates and closes."""

    def __init__(self, backend: Any) -> None:
        self.backend = backend

    def configure(self) -> None:
        self.backend.configure()

    def activate(self) -> None:
        self.backend.activate()

    def read(self, t: float, dt: float):
        return self.backend.read(t, dt)

    def write(self, t: float, dt: float, command) -> None:
        self.backend.write(t, dt, command)

    def deactivate(self) -> None:
        self.backend.deactivate()

    def close(self) -> None:
        close = getattr(self.backend, "close", None)
        if callable(close):
            close()
        else:
            self.backend.deactivate()

    @property
    def stats(self) -> Any:
        s = getattr(self.backend, "stats", None)
        base = _NoStats()
        if s is None:
            return base
        return _NoStats(**{k: int(getattr(s, k, getattr(base, k)))
                           for k in _NoStats.__dataclass_fields__})

    def __getattr__(self, name: str) -> Any:
        if name in ("baudrate", "watchdog_ms", "trip_t", "disconnect_t", "disconnect_reason",
                    "fault_reason", "note"):
            return getattr(self.backend, name, None)
        if name == "trip_status":
            return getattr(self.backend, name, 0)
        return getattr(self.backend, name)
