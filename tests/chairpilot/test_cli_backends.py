"""``chairpilot run|excite --backend whill|odrive``: the wiring of the device backends.

The ODrive emulator runs on python-can's in-process virtual bus, so these runs are in-process
(``cli.main``); the WHILL's CLI runs against ``emulate --device whill`` are in
tests/test_end_to_end_whill.py."""

from __future__ import annotations

import uuid
import warnings
from pathlib import Path

import pytest

from chairpilot import cli

ROOT = Path(__file__).resolve().parents[2]
PATH_CSV = ROOT / "tests" / "data" / "hw_io" / "short_path.csv"
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"


def _odrive_section(channel: str) -> str:
    return ("[backend.odrive]\ninterface = \"virtual\"\nchannel = \"" + channel + "\"\n"
            "right_node = 0\nleft_node = 1\nright_direction = 1\nleft_direction = -1\n"
            "firmware = \"0.6\"\nvel_per_u = 1.0\nwatchdog_timeout = 0.1\n")


@pytest.fixture
def odrive(paper_model):
    """``odrive(**emulator kwargs)`` -> (emulator, channel); stopped at the end."""
    pytest.importorskip("can")
    try:
        from chairpilot.simulation.emulators.odrive import OdriveEmulator
    except ImportError as exc:
        pytest.skip(f"the ODrive emulator is missing: {exc}")
    started = []

    def make(**kw):
        ch = "cli-" + uuid.uuid4().hex
        m = paper_model
        kw.setdefault("watchdog_timeout", 1.0)
        emu = OdriveEmulator(ch, ts=m.ts, plant=m.plant, geometry=m.geometry, limits=m.limits,
                             **kw)
        emu.start()
        started.append(emu)
        return emu, ch
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield make
    for emu in started:
        emu.stop()


def test_lockstep_odrive_run_through_the_wiring_completes_like_the_simulation(odrive):
    from chairpilot.hw_io.backend_sections import open_backend
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.model import parse_model
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.simulation.harness import simulate_run

    design = load_design(DESIGN)
    emu, ch = odrive(lockstep=True)
    model = parse_model(_odrive_section(ch), source="od.toml", require_plant=False)
    backend = open_backend("odrive", model=model, ts=design.ts, geometry=design.geometry)
    run = device_run(design, str(PATH_CSV), port="odrive", backend=backend, controller="pid",
                     clock=SimClock(design.ts))
    sim = simulate_run(design, str(PATH_CSV), controller="pid").metrics
    m = run.metrics
    assert m["completed"] and m["device_trips"] == 0 and m["stopped_by"] == "runtime"
    assert m["odometry_max_cross_track_m"] == pytest.approx(sim["odometry_max_cross_track_m"],
                                                            abs=0.01)


@pytest.mark.parametrize("command", ["run", "excite"])
def test_an_odrive_axis_error_at_connection_is_refused_in_one_line(tmp_path, capsys, odrive,
                                                                   command):
    emu, ch = odrive(leftover_errors={"right": 0x20})  # a drive fault (not a watchdog)
    model = tmp_path / "od.toml"
    model.write_text(_odrive_section(ch))
    if command == "run":
        argv = ["run", "--backend", "odrive", "--model", str(model), "--design", str(DESIGN),
                "--path", str(PATH_CSV), "--out", str(tmp_path / "m.json")]
    else:
        argv = ["excite", "--backend", "odrive", "--model", str(model), "--duration", "20",
                "--repeats", "1", "--out", str(tmp_path / "exc")]
    assert cli.main(argv) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "warning" not in ln]
    assert len(err) == 1 and err[0].startswith(f"chairpilot {command}: error:"), err
    assert "right axis" in err[0] and "DRV_FAULT" in err[0]
    assert not (tmp_path / "m.json").exists()


@pytest.mark.parametrize("argv,expect", [
    (["run", "--backend", "whill"], "--backend whill needs --port"),
    (["run", "--backend", "odrive", "--port", "/dev/ttyUSB0"], "--port is not used with"),
    (["run", "--backend", "odrive"], "no [backend.odrive] section"),
    (["run", "--backend", "whill", "--port", "/dev/x", "--plant", "m.toml"],
     "--plant cannot be used with --backend whill"),
    (["run", "--backend", "sim", "--model", "m.toml"], "--model configures a device backend"),
    (["excite", "--backend", "whill", "--out", "X"], "--backend whill needs --port"),
    (["excite", "--backend", "odrive", "--port", "/dev/x", "--out", "X"],
     "--port is only used with --backend serial|whill"),
    (["excite", "--backend", "whill", "--port", "/dev/x", "--noise", "0.1", "--out", "X"],
     "--noise describes the simulated chair"),
])
def test_backend_options_are_checked_in_one_line(tmp_path, capsys, argv, expect):
    argv = [a.replace("X", str(tmp_path / "out")) for a in argv]
    if argv[0] == "run":
        argv += ["--design", str(DESIGN), "--path", str(PATH_CSV), "--out",
                 str(tmp_path / "m.json")]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert expect in err and "\n" not in err, err
