"""A corpus of cross-chair and impossible inputs (SAFETY D6, D5, D4): files that are valid one at a
time but belong to another chair, and values no chair can have.

Each case: exit status 2, exactly one line on stderr naming both files (or the file and the
value) and the mismatch, no traceback, nothing written. The cases run in-process through
``chairpilot.cli.main``, as the corpus of ``test_bad_inputs.py`` does.
"""

from __future__ import annotations

import copy
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import dump_artefact, seal
from test_bad_inputs import _assert_one_line_exit_2, _main, _snapshot  # tests/chairpilot on sys.path

DATA = Path(__file__).resolve().parents[1] / "data"
DESIGN = DATA / "sim" / "design_minimal.json"  # the paper's chair: 0.35/0.35/0.55 m, 4096, 32 bit
PLANT = """[plant]
g11 = { num = [1.4],   den = [0.18, 1.025, 1.0] }
g12 = { num = [0.125], den = [0.06, 0.55, 1.0] }
g21 = { num = [0.1],   den = [0.07, 0.55, 1.0] }
g22 = { num = [1.8],   den = [0.1, 0.7, 1.0] }
"""
OWN_GEOMETRY = {"d_right": 0.32, "d_left": 0.32, "wheelbase": 0.6, "ticks_per_rev": 4096,
                "counter_bits": 32}


def _design_doc(**changes) -> dict:
    doc = copy.deepcopy(json.loads(DESIGN.read_text()))
    doc.update(changes)
    return seal(doc)


def _calibration(path: Path, nominal: dict, value=(0.3502, 0.3498, 0.552)) -> None:
    """A calibration artefact fitted with the nominal geometry ``nominal``."""
    doc = {"schema_version": 1, "kind": "chairpilot.calibration",
           "provenance": {"toolbox_version": "test"},
           **{k: {"value": v, "std": 1e-4} for k, v in zip(("d_right", "d_left", "wheelbase"),
                                                            value)},
           "residual": {"rms_m": 0.001}, "nominal": nominal}
    dump_artefact(path, doc)


def _log(path: Path, *, ts: float, scale: float = 1.0, seconds: float = 4.0) -> None:
    """An excite-style log (t,u1,u2,v,w) sampled every ``ts`` [s]; ``t`` written times
    ``scale`` (1000: milliseconds)."""
    rng = np.random.default_rng(0)
    n = int(round(seconds / ts))
    u = rng.choice([-0.3, 0.3], size=(n, 2))
    lines = ["t,u1,u2,v,w"] + [f"{scale * k * ts:.6g},{u[k, 0]},{u[k, 1]},{0.1 * u[k, 0]},"
                               f"{0.1 * u[k, 1]}" for k in range(n)]
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    (tmp_path / "in").mkdir()
    inp = tmp_path / "in"
    shutil.copy(DESIGN, inp / "design.json")  # the paper's chair
    own = inp / "own_design.json"  # a user's chair: other wheels and wheelbase
    own.write_text(json.dumps(_design_doc(geometry=OWN_GEOMETRY)))
    paper_nominal = json.loads(DESIGN.read_text())["geometry"]
    _calibration(inp / "paper_cal.json", paper_nominal)
    _calibration(inp / "other_encoder_cal.json", dict(paper_nominal, ticks_per_rev=2048))
    _calibration(inp / "own_cal.json", OWN_GEOMETRY, value=(0.3201, 0.3199, 0.6))
    (inp / "plant_2048.toml").write_text(PLANT + "[geometry]\nd_right = 0.35\nd_left = 0.35\n"
                                         "wheelbase = 0.55\nticks_per_rev = 2048\n")
    (inp / "plant_16bit.toml").write_text(PLANT + "[geometry]\nd_right = 0.35\nd_left = 0.35\n"
                                          "wheelbase = 0.55\ncounter_bits = 16\n")
    (inp / "plant_ts.toml").write_text(PLANT + "[sampling]\nts = 0.01\n")
    (inp / "model_10ms.toml").write_text("[sampling]\nts = 0.01\n")
    (inp / "model_20ms.toml").write_text("[sampling]\nts = 0.02\n")
    _log(inp / "log_ms.csv", ts=0.01, scale=1000.0)
    _log(inp / "log_10ms.csv", ts=0.01)
    _log(inp / "log_us.csv", ts=0.0005)
    (tmp_path / "old").mkdir()
    (tmp_path / "old" / "excite_01.csv").write_text("t,u1,u2,v,w\n")
    (tmp_path / "old" / "excite.json").write_text("{}")
    (tmp_path / "mixed").mkdir()
    (tmp_path / "mixed" / "excite_01.csv").write_text("t,u1,u2,v,w\n")
    (tmp_path / "mixed" / "notes.txt").write_text("mine")
    (inp / "fast.csv").write_text("x,y,v\n0,0,3.0\n2,0,3.0\n")  # 3 m/s, v_max 1.2 m/s
    (inp / "short.csv").write_text("x,y\n0,0\n1.5,0\n")
    os.mkfifo(inp / "fifo")  # nobody writes it: reading it would hang
    digits = "1" * 100_000
    (inp / "huge.toml").write_text(f"[geometry]\nticks_per_rev = {digits}\n")
    (inp / "huge.json").write_text(f'{{"schema_version": {digits}}}')
    (inp / "huge_runs.csv").write_text(f"direction,x,y\ncw,{digits},0\nccw,0,0\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("CHAIRPILOT_DEBUG", raising=False)
    return tmp_path


def _fill(argv: list[str], tmp: Path) -> list[str]:
    return [a.format(tmp=tmp, data=DATA, inp=tmp / "in") for a in argv]


SIM = ["--path", "square", "--controller", "pid", "--out", "{tmp}/m.json"]

#: (id, argv, texts the one line must contain)
CASES: list[tuple[str, list[str], tuple[str, ...]]] = [
    # a calibration made for the paper's chair, applied to a user's design
    ("simulate-calibration-of-another-chair",
     ["simulate", "--design", "{inp}/own_design.json", "--calibration", "{inp}/paper_cal.json",
      *SIM], ("paper_cal.json: was fitted with the nominal geometry d_right 0.35",
              "differs from the nominal geometry of {inp}/own_design.json (d_right 0.32")),
    ("run-calibration-of-another-chair",
     ["run", "--design", "{inp}/own_design.json", "--calibration", "{inp}/paper_cal.json",
      *SIM], ("paper_cal.json", "own_design.json", "wheelbase 0.6 m")),
    ("simulate-calibration-other-encoder",
     ["simulate", "--design", "{inp}/design.json", "--calibration",
      "{inp}/other_encoder_cal.json", *SIM],
     ("other_encoder_cal.json: nominal: encoder 2048 ticks per revolution",
      "{inp}/design.json (4096 ticks per revolution")),
    # a TRUE plant with another encoder, or 16-bit counters under a 32-bit design
    ("simulate-plant-other-encoder",
     ["simulate", "--design", "{inp}/design.json", "--plant", "{inp}/plant_2048.toml", *SIM],
     ("plant_2048.toml: [geometry]: encoder 2048 ticks per revolution",
      "differs from {inp}/design.json (4096")),
    ("simulate-plant-16-bit",
     ["simulate", "--design", "{inp}/design.json", "--plant", "{inp}/plant_16bit.toml", *SIM],
     ("plant_16bit.toml", "16-bit counters", "design.json (4096 ticks per revolution, 32-bit")),
    ("run-plant-other-encoder",
     ["run", "--design", "{inp}/design.json", "--plant", "{inp}/plant_2048.toml", *SIM],
     ("plant_2048.toml", "design.json")),
    ("simulate-plant-ts",
     ["simulate", "--design", "{inp}/design.json", "--plant", "{inp}/plant_ts.toml", *SIM],
     ("plant_ts.toml: [sampling] ts = 0.01 s differs from the design's ts = 0.02 s",)),
    # identification logs against the model, and a time column in milliseconds
    ("identify-log-in-ms",
     ["identify", "--logs", "{inp}/log_ms.csv", "--out", "{tmp}/chair.toml"],
     ("log_ms.csv: column 't' looks like milliseconds", "give t in seconds")),
    ("identify-log-period-too-short",
     ["identify", "--logs", "{inp}/log_us.csv", "--out", "{tmp}/chair.toml"],
     ("log_us.csv: column 't': the log's period 0.0005 s is outside [0.001, 0.1] s",)),
    ("identify-log-vs-model-ts",
     ["identify", "--logs", "{inp}/log_10ms.csv", "--model", "{inp}/model_20ms.toml",
      "--out", "{tmp}/chair.toml"],
     ("log_10ms.csv: sampled every 0.01 s", "model_20ms.toml has [sampling] ts = 0.02 s")),
    # excite writes only into an empty or new directory
    ("excite-into-older-logs",
     ["excite", "--backend", "sim", "--duration", "20", "--repeats", "1", "--out", "{tmp}/old"],
     ("--out {tmp}/old: is not empty (excite.json and 1 more)", "--force")),
    ("excite-force-beside-other-files",
     ["excite", "--backend", "sim", "--duration", "20", "--repeats", "1", "--force", "--out",
      "{tmp}/mixed"], ("--out {tmp}/mixed: is not empty (notes.txt)",
                       "--force removes only excite's own files")),
    ("excite-plant-and-model-encoders",
     ["excite", "--backend", "sim", "--plant", "{inp}/plant_2048.toml", "--model",
      "{inp}/design_model.toml", "--duration", "20", "--repeats", "1", "--out", "{tmp}/new"],
     ("plant_2048.toml: [geometry]: encoder 2048", "design_model.toml [geometry] (4096")),
    # waypoint speeds above v_max
    ("simulate-waypoint-above-v-max",
     ["simulate", "--design", "{inp}/design.json", "--path", "{inp}/fast.csv", "--controller",
      "pid", "--out", "{tmp}/m.json"],
     ("fast.csv: line 2: v = 3 m/s is above the chair's v_max = 1.2 m/s (and 1 more)",
      "--clip-speeds")),
    # inputs that are FIFOs (no hang) and integers of 100,000 digits (bad input, not exit 70)
    ("simulate-path-fifo", ["simulate", "--design", "{inp}/design.json", "--path", "{inp}/fifo",
                            "--out", "{tmp}/m.json"], ("--path {inp}/fifo: is a FIFO (named pipe), not a regular "
                                    "file",)),
    ("check-fifo", ["check", "{inp}/fifo"], ("FILE.json {inp}/fifo: is a FIFO",)),
    ("plot-fifo", ["plot", "{inp}/fifo", "--out", "{tmp}/p.png"], ("LOG.csv {inp}/fifo: is a FIFO",)),
    ("design-model-fifo", ["design", "--model", "{inp}/fifo", "--out", "{tmp}/d.json"],
     ("--model {inp}/fifo: is a FIFO",)),
    ("identify-logs-fifo", ["identify", "--logs", "{inp}/log_10ms.csv", "{inp}/fifo", "--out",
                            "{tmp}/chair.toml"], ("--logs {inp}/fifo: is a FIFO",)),
    ("design-model-huge-integer", ["design", "--model", "{inp}/huge.toml", "--out",
                                   "{tmp}/d.json"],
     ("huge.toml: invalid TOML: an integer with more than 4300 digits",)),
    ("check-model-huge-integer", ["check", "--model", "{inp}/huge.toml"],
     ("huge.toml: invalid TOML: an integer with more than",)),
    ("check-huge-integer", ["check", "{inp}/huge.json"],
     ("huge.json: invalid JSON: an integer with more than 4300 digits",)),
    ("calibrate-runs-huge-number", ["calibrate", "--runs", "{inp}/huge_runs.csv", "--out",
                                    "{tmp}/c.json"], ("huge_runs.csv: line 2: column 'x'",)),
    ("excite-plant-ts",
     ["excite", "--backend", "sim", "--plant", "{inp}/plant_ts.toml", "--duration", "20",
      "--repeats", "1", "--out", "{tmp}/new"],
     ("plant_ts.toml: [sampling] ts = 0.01 s differs from paper.toml's ts = 0.02 s",)),
]


@pytest.fixture
def with_design_model(workdir):
    (workdir / "in" / "design_model.toml").write_text(
        "[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 0.55\nticks_per_rev = 4096\n")
    return workdir


@pytest.mark.parametrize("name, argv, expected", CASES, ids=[c[0] for c in CASES])
def test_a_file_of_another_chair_is_one_line_exit_2_and_writes_nothing(with_design_model,
                                                                       capsys, name, argv,
                                                                       expected):
    workdir = with_design_model
    before = _snapshot(workdir)
    rc = _main(_fill(argv, workdir))
    _, err = capsys.readouterr()
    for text in expected:
        _assert_one_line_exit_2(rc, err, _fill([text], workdir)[0])
    assert _snapshot(workdir) == before


def test_the_same_chair_is_accepted(workdir, capsys):
    """The controls of the corpus: the matching calibration and plant are used."""
    rc = _main(_fill(["simulate", "--design", "{inp}/own_design.json", "--calibration",
                      "{inp}/own_cal.json", "--path", "square", "--controller", "pid",
                      "--out", "{tmp}/m.json"], workdir))
    err = capsys.readouterr().err
    assert rc in (0, 1) and "error" not in err, err
    assert json.loads((workdir / "m.json").read_text())["controller"] == "pid"


def test_excite_takes_the_encoder_of_the_plant_and_force_replaces_only_its_files(workdir,
                                                                                 capsys):
    out = workdir / "old"
    rc = _main(_fill(["excite", "--backend", "sim", "--plant", "{inp}/plant_2048.toml",
                      "--duration", "20", "--repeats", "1", "--force", "--out", str(out)],
                     workdir))
    _, err = capsys.readouterr()
    assert rc == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["excite.json", "excite_01.csv"]
    summary = json.loads((out / "excite.json").read_text())
    assert summary["runs"][0]["completed"] and summary["runs"][0]["samples"] > 900
    assert len((out / "excite_01.csv").read_text().splitlines()) > 900  # the new log


def test_identify_without_a_model_takes_ts_from_the_logs(tmp_path):
    """10 ms logs without --model: the model file says ts = 0.01 (never the paper's 0.02)."""
    from chairpilot.design.identification.identifier import ChairIdentifier, read_experiment, simulate
    from chairpilot.runtime.excitation import excitation_signal
    from chairpilot.runtime.model import load_model, parse_model

    plant = parse_model(PLANT, source="p.toml").plant
    ts = 0.01
    logs = []
    for seed in (0, 1):
        u = np.asarray(excitation_signal("prbs", duration=20.0, ts=ts, amplitude=(0.4, 0.4),
                                         seed=seed).u)
        y = simulate(plant, u, ts)
        p = tmp_path / f"log{seed}.csv"
        p.write_text("t,u1,u2,v,w\n" + "".join(
            f"{k * ts:.4f},{float(u[k, 0])!r},{float(u[k, 1])!r},{float(y[k, 0])!r},"
            f"{float(y[k, 1])!r}\n"
            for k in range(len(u))))
        logs.append(read_experiment(p))
    ident = ChairIdentifier().fit(logs)
    out = tmp_path / "chair.toml"
    out.write_text(ident.model_text(out=str(out)))
    m = load_model(out)
    assert m.ts == 0.01 and "[sampling]" in out.read_text()
    assert os.path.getsize(out) > 0


def test_clip_speeds_limits_the_waypoint_speeds_with_a_warning_each(workdir, capsys):
    rc = _main(_fill(["simulate", "--design", "{inp}/design.json", "--path", "{inp}/fast.csv",
                      "--controller", "pid", "--clip-speeds", "--out", "{tmp}/m.json"],
                     workdir))
    err = capsys.readouterr().err
    warned = [ln for ln in err.splitlines() if ln.startswith("chairpilot simulate: warning: ")]
    assert [ln.split(": v =")[0].rsplit(": ", 1)[1] for ln in warned] == ["line 2", "line 3"]
    assert all("limited to 1.2 m/s" in ln for ln in warned) and rc in (0, 1), err
    assert (workdir / "m.json").is_file()


def test_a_fault_after_the_end_of_the_run_is_a_warning_and_exit_1(workdir, capsys):
    rc = _main(_fill(["simulate", "--design", "{inp}/design.json", "--path", "{inp}/short.csv",
                      "--controller", "pid", "--fault", "stuck_wheel@500", "--out",
                      "{tmp}/m.json"], workdir))
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert rc == 1, err
    assert lines[0].startswith("chairpilot simulate: warning: fault stuck_wheel@500 is "
                               "scheduled after the run ended (t = ")
    assert lines[-1].startswith("chairpilot simulate: failed: the fault stuck_wheel@500 was "
                                "never injected") and len(lines) == 2
    m = json.loads((workdir / "m.json").read_text())
    assert m["faults_never_injected"] == ["stuck_wheel@500"] and m["completed"]
    # a fault within the run is injected as before
    rc = _main(_fill(["simulate", "--design", "{inp}/design.json", "--path", "{inp}/short.csv",
                      "--controller", "pid", "--fault", "stuck_wheel@1", "--out",
                      "{tmp}/m.json"], workdir))
    err = capsys.readouterr().err
    assert "never injected" not in err
    assert "faults_never_injected" not in json.loads((workdir / "m.json").read_text())
