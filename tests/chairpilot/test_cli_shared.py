"""chairpilot simulate with shared control: --mode, --input, --world."""

import json
import sys
from pathlib import Path

import pytest

from chairpilot import cli

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))
from loop_fixtures import write_design  # noqa: E402

WORLDS = Path(__file__).resolve().parents[1] / "data" / "worlds"


@pytest.fixture(scope="module")
def design(paper_model, tmp_path_factory):
    p = tmp_path_factory.mktemp("d") / "design.json"
    write_design(paper_model, p)
    return str(p)


def test_the_door_as_a_world_passes_with_the_monitor(design, tmp_path, capsys):
    out = tmp_path / "m.json"
    rc = cli.main(["simulate", "--design", design, "--controller", "pid", "--path", "door",
                   "--world", str(WORLDS / "door.toml"), "--out", str(out)])
    m = json.loads(out.read_text())
    assert rc == 0 and m["completed"] and m["collisions"] == 0 and m["monitor_stops"] == 0
    assert m["drive_mode"] == "auto" and m["min_obstacle_clearance_m"] > 0.08
    assert "0 collisions" in capsys.readouterr().out


def test_assist_with_a_csv_stream_writes_the_shared_metrics(design, tmp_path):
    stream = tmp_path / "in.csv"
    stream.write_text("t,x,y\n" + "".join(f"{0.05 * k:.2f},{0.6 if k > 20 else 0},0\n"
                                           for k in range(400)))
    out, log = tmp_path / "m.json", tmp_path / "log.csv"
    cli.main(["simulate", "--design", design, "--controller", "pid", "--path", "door",
              "--mode", "assist", "--input", f"csv:{stream}", "--world",
              str(WORLDS / "door.toml"), "--log", str(log), "--out", str(out)])
    m = json.loads(out.read_text())
    assert m["drive_mode"] == "assist" and m["collisions"] == 0
    assert 0.0 < m["user_command_scale_mean"] <= 1.0
    header = log.read_text().splitlines()[0].split(",")
    assert {"user_x", "v_user", "monitor", "monitor_scale", "clearance"} <= set(header)


@pytest.mark.parametrize("extra, match", [
    (["--mode", "assist"], "--mode assist needs a range scan"),
    (["--mode", "manual"], "--mode manual needs --input"),
    (["--input", "gamepad"], "expected joystick:DEV"),
    (["--input", "whill"], "--input whill needs --backend whill"),
    (["--input", "joystick:/nonexistent/event0"], "cannot open the device"),
    (["--world", "/nonexistent/w.toml"], "no such world file"),
])
def test_bad_shared_options_are_one_line(design, tmp_path, capsys, extra, match):
    out = tmp_path / "m.json"
    rc = cli.main(["simulate", "--design", design, "--path", "door", *extra,
                   "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and match in err and "\n" not in err and not out.exists()


def test_a_bad_stream_names_its_line(design, tmp_path, capsys):
    stream = tmp_path / "in.csv"
    stream.write_text("t,x,y\n0,2,0\n")
    rc = cli.main(["simulate", "--design", design, "--path", "door", "--mode", "manual",
                   "--input", f"csv:{stream}", "--out", str(tmp_path / "m.json")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and f"{stream}: line 2: x = 2 is outside" in err


def test_run_on_a_device_refuses_assist_without_a_scan(design, tmp_path, capsys):
    rc = cli.main(["run", "--design", design, "--path", "door", "--backend", "serial",
                   "--port", "/dev/nonexistent", "--mode", "assist", "--out",
                   str(tmp_path / "m.json")])
    assert rc == 2 and "--backend serial has none" in capsys.readouterr().err


def test_plot_draws_the_world_and_reads_the_monitor_column(design, tmp_path, capsys):
    pytest.importorskip("matplotlib")
    world = tmp_path / "wall.toml"
    world.write_text("[[obstacle]]\npolygon = [[4.0, -2.0], [4.1, -2.0], [4.1, 3.0], [4.0, 3.0]]\n")
    stream = tmp_path / "in.csv"
    # full deflection
    stream.write_text("t,x,y\n" + "".join(f"{0.05 * k:.2f},{1.0 if k > 20 else 0},0\n"
                                           for k in range(300)))
    log, png = tmp_path / "log.csv", tmp_path / "log.png"
    cli.main(["simulate", "--design", design, "--controller", "pid", "--path", "door",
              "--mode", "assist", "--input", f"csv:{stream}", "--world", str(world),
              "--log", str(log), "--out", str(tmp_path / "m.json")])
    from chairpilot.design.report.log_plots import load_run_log
    assert "stop" in set(load_run_log(log).monitor)
    assert cli.main(["plot", str(log), "--world", str(world), "--out", str(png)]) == 0
    assert png.stat().st_size > 10_000
    bad = tmp_path / "bad.csv"
    text = log.read_text().splitlines()
    col = text[0].split(",").index("monitor")
    row = text[1].split(",")
    row[col] = "brake"
    bad.write_text("\n".join([text[0], ",".join(row)]) + "\n")
    capsys.readouterr()
    assert cli.main(["plot", str(bad), "--out", str(tmp_path / "b.png")]) == 2
    assert "column monitor: 'brake' is not a collision monitor action" in capsys.readouterr().err
