"""The model file's ``[backend.NAME]`` sections, validated, and the device backends they open.

The runtime keeps each section as written (:attr:`chairpilot.runtime.model.ChairModel.backends`); the
hardware layer knows the devices, so it validates them here: :func:`check_backend_sections`
(every section of a model file: ``chairpilot check --model``) and :func:`backend_settings`
(one backend's settings, its defaults when the section is absent). :func:`open_backend` builds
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

from chairpilot.runtime.model import BACKEND_NAMES, ChairModel, Geometry

from .errors import HardwareError

__all__ = ["SerialSettings", "DEVICE_BACKENDS", "DIMENSION_RTOL", "WHILL_TS_MIN",
           "backend_settings", "check_backend_sections", "check_backend_geometry",
           "open_backend"]

#: backends that drive a device (each takes ``--port`` or a bus from its section)
DEVICE_BACKENDS = ("serial", "whill", "odrive")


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
    if name == "serial":
        return SerialSettings
    if name == "whill":
        from .whill import WhillSettings

        return WhillSettings
    if name == "odrive":
        try:
            from .odrive import OdriveSettings
        except ImportError as exc:
            raise HardwareError(f"[backend.odrive] cannot be checked: the ODrive backend is not "
                                f"available ({exc}; pip install 'chairpilot[hw]')") from None
        return OdriveSettings
    raise HardwareError(f"unknown backend {name!r} (expected one of {', '.join(BACKEND_NAMES)})")


def backend_settings(model: ChairModel, name: str) -> Any:
    """The validated settings of backend ``name`` from ``model`` (defaults when absent).

    Raises
    ------
    HardwareError (a ChairpilotError)
        naming the model file, the section, the key and the value.
    """
    section = getattr(model, "backends", {}).get(name)
    if name == "odrive" and section is None:
        raise HardwareError(f"{model.source}: no [backend.odrive] section: the ODrive backend "
                            "needs interface, channel, right_node, left_node, ... (see the "
                            "README, 'Driving an ODrive chair')")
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
    ``geometry`` (of ``geometry_source``) or the loop period ``ts`` [s]: for the WHILL, its
    encoder scale (``ticks_per_rev``, default 4096) must be the geometry's, a
    ``wheel_diameter`` or ``tread`` it gives must be within :data:`DIMENSION_RTOL` of the
    geometry's diameters and wheelbase, and ts at least :data:`WHILL_TS_MIN`. ``run`` and
    ``excite`` apply it with the design's geometry, ``check --model`` with the file's own.

    Raises
    ------
    HardwareError
        one line naming the file, the key, both values.
    """
    if name != "whill":
        return
    settings = backend_settings(model, name)
    section = dict(getattr(model, "backends", {}).get(name) or {})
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
                 geometry_source: str = "the odometry geometry") -> Any:
    """The (unopened) device backend ``name`` configured from ``model``'s section.

    Parameters
    ----------
    name : "serial", "whill" or "odrive"
    model : the model file holding the ``[backend.NAME]`` section (defaults when absent;
        the ODrive needs its section)
    ts : the loop period [s]
    geometry : the odometry geometry: its encoder (``ticks_per_rev``, ``counter_bits``) is
        what the backend must report (refused otherwise, H7)
    port : the serial device (serial, whill)
    baudrate : overrides ``[backend.serial] baudrate``
    geometry_source : where ``geometry`` comes from (named when the section disagrees with it:
        :func:`check_backend_geometry`)
    """
    if name in ("serial", "whill") and not port:
        raise HardwareError(f"--backend {name} needs --port DEV (the chair's serial device)")
    if name == "odrive" and port:
        raise HardwareError("--port is not used with --backend odrive: the CAN interface and "
                            "channel come from [backend.odrive] in --model")
    settings = backend_settings(model, name)
    check_backend_geometry(model, name, geometry, geometry_source=geometry_source, ts=ts)
    if name == "serial":
        from .serial_chair import SerialChair

        return SerialChair(str(port), ts=ts, baudrate=baudrate or settings.baudrate,
                           counter_bits=geometry.counter_bits,
                           ticks_per_rev=geometry.ticks_per_rev)
    if name == "whill":
        from .whill import WhillChair

        return WhillChair(str(port), ts=ts, settings=settings,
                          ticks_per_rev=geometry.ticks_per_rev,
                          counter_bits=geometry.counter_bits)
    from .odrive import OdriveChair

    return _DeviceView(OdriveChair(settings, ts=ts, ticks_per_rev=geometry.ticks_per_rev,
                                   counter_bits=geometry.counter_bits))


@dataclass(frozen=True)
class _NoStats:
    encoder_frames: int = 0
    bad_frames: int = 0
    lost_frames: int = 0
    disconnects: int = 0
    device_trips: int = 0


class _DeviceView:
    """A backend seen with the run's reporting attributes (``stats``, ``disconnect_*``,
    ``trip_*``, ``fault_reason``, ``close``): those it lacks read as "nothing happened"."""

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

    def __enter__(self):
        self.configure()
        self.activate()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
