"""The backend registry: one table, every place that chooses a backend reads it."""

from __future__ import annotations

import dataclasses
import importlib.util
from dataclasses import dataclass

import pytest

from chairpilot.hw_io import backends
from chairpilot.hw_io.backends import BACKENDS, BackendSpec, backend_spec, resolve
from chairpilot.hw_io.errors import HardwareError

#: the package an optional extra's modules need (skip when it is not installed)
_EXTRA_PACKAGE = {"hw": "can", "physics": "mujoco"}


def _paths(spec: BackendSpec) -> dict[str, str]:
    return {f: getattr(spec, f) for f in ("chair", "settings", "opener", "section_check",
                                          "emulator") if getattr(spec, f) is not None}


@pytest.mark.parametrize("name", list(BACKENDS))
def test_every_import_path_resolves_within_its_layer(name):
    """Devices (class, settings, opener, rules) are hw_io's; simulated chairs and emulators
    the simulation's: hw_io names the simulation only as text, resolved above it."""
    spec = BACKENDS[name]
    if spec.extra and importlib.util.find_spec(_EXTRA_PACKAGE[spec.extra]) is None:
        pytest.skip(f"the {spec.extra} extra is not installed")
    for field, path in _paths(spec).items():
        layer = ("chairpilot.simulation." if spec.simulated or field == "emulator"
                 else "chairpilot.hw_io.")
        assert path.startswith(layer), (name, field, path)
        assert callable(resolve(path, spec=spec)), (name, field, path)


def test_the_device_sections_are_the_runtimes():
    """The runtime's model parser accepts exactly the registry's device sections."""
    from chairpilot.runtime.model import BACKEND_NAMES

    assert backends.device_backends() == BACKEND_NAMES == ("serial", "whill", "odrive")
    assert backends.simulated_backends() == ("sim", "physics")
    assert backends.port_backends() == ("serial", "whill")
    assert backends.baud_backends() == ("serial",)
    assert backends.pty_emulated() == ("serial", "whill")


def test_the_commands_choose_from_the_registry():
    from chairpilot.commands.emulate import EMULATORS
    from chairpilot.commands.identify import EXCITE_BACKENDS

    assert tuple(EXCITE_BACKENDS) == backends.backend_names()
    assert tuple(EMULATORS) == backends.pty_emulated()


def test_an_unknown_backend_and_an_inconsistent_entry_are_refused():
    with pytest.raises(HardwareError, match=r"unknown backend 'rnet' \(expected one of sim, "
                       r"physics, serial, whill, odrive\)"):
        backend_spec("rnet")
    with pytest.raises(ValueError, match="settings and an opener"):
        BackendSpec("x", "X", simulated=False, chair="m:C")
    with pytest.raises(ValueError, match="transport"):
        dataclasses.replace(BACKENDS["whill"], transport="usb")


def test_a_missing_module_names_the_extra():
    spec = dataclasses.replace(BACKENDS["odrive"], settings="chairpilot_no_such_module:X")
    with pytest.raises(HardwareError) as err:
        resolve(spec.settings, spec=spec)
    msg = str(err.value)
    assert msg.startswith("the ODrive backend is not available (No module named")
    assert msg.endswith("pip install 'chairpilot[hw]')")


# ---- adding a backend: one entry (its class, settings and opener live in its own module)

@dataclass(frozen=True)
class FakeSettings:
    speed: float = 1.0

    @classmethod
    def from_section(cls, section, *, source):
        extra = sorted(set(section) - {"speed"})
        if extra:
            raise HardwareError(f"{source}: [backend.fake] {extra[0]}: unknown key")
        return cls(**section)


class FakeChair:
    def __init__(self, settings, port, ts):
        self.settings, self.port, self.ts = settings, port, ts


def open_fake(settings, *, port, ts, geometry, baudrate, clock):
    return FakeChair(settings, port, ts)


@pytest.fixture
def with_fake(monkeypatch):
    spec = BackendSpec("fake", "fake", simulated=False,
                       chair=f"{__name__}:FakeChair", settings=f"{__name__}:FakeSettings",
                       opener=f"{__name__}:open_fake", port="the fake's port")
    monkeypatch.setattr(backends, "BACKENDS", {**BACKENDS, "fake": spec})
    return spec


def test_a_new_entry_is_opened_and_offered_by_the_command_line(with_fake, paper_model):
    from chairpilot.cli import build_parser
    from chairpilot.hw_io.backend_sections import backend_settings, open_backend

    model = dataclasses.replace(paper_model, backends={"fake": {"speed": 2.0}})
    assert backend_settings(model, "fake") == FakeSettings(2.0)
    chair = open_backend("fake", model=model, ts=0.02, geometry=model.geometry, port="/dev/f")
    assert isinstance(chair, FakeChair) and chair.settings.speed == 2.0
    assert chair.port == "/dev/f" and chair.ts == 0.02
    with pytest.raises(HardwareError, match=r"--backend fake needs --port DEV \(the fake's "
                       r"port\)"):
        open_backend("fake", model=model, ts=0.02, geometry=model.geometry)
    bad = dataclasses.replace(paper_model, backends={"fake": {"sped": 2.0}})
    with pytest.raises(HardwareError, match=r"\[backend.fake\] sped: unknown key"):
        open_backend("fake", model=bad, ts=0.02, geometry=model.geometry, port="/dev/f")

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for command in ("run",):
        backend = next(a for a in sub.choices[command]._actions if a.dest == "backend")
        assert "fake" in backend.choices
    for command, dest in (("simulate", "backend"), ("emulate", "device")):
        action = next(a for a in sub.choices[command]._actions if a.dest == dest)
        assert "fake" not in action.choices  # not simulated, no pty emulator


def test_the_registry_and_the_device_run_load_no_driver_and_no_simulation():
    """Importing the registry imports no backend (pyserial, python-can, MuJoCo stay
    unloaded); the run on a device needs neither the simulation nor the design stage."""
    import subprocess
    import sys

    code = ("import sys\n"
            "import chairpilot.hw_io.backends, chairpilot.hw_io.device_run\n"
            "bad = [n for n in ('serial', 'can', 'mujoco', 'scipy', 'casadi')\n"
            "       if n in sys.modules]\n"
            "bad += [n for n in sys.modules if n.startswith(('chairpilot.simulation',\n"
            "                                                'chairpilot.design'))]\n"
            "print(','.join(sorted(bad)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == ""
