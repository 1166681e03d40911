"""A corpus of bad inputs across the commands (docs/safety.md D1, D4, D5): malformed and implausible
model files, bad CSVs, bad options, bad output paths.

Each one: exit status 2, exactly one line on stderr (naming the file, key, option or value),
no traceback, nothing written (the working directory and every output are as before). The
cases run in-process through ``chairpilot.cli.main`` (fast); a handful run the installed console
script as a user would.
"""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from chairpilot import cli

DATA = Path(__file__).resolve().parents[1] / "data"
MODELS = sorted((DATA / "models").glob("*.toml"))
GOOD_RUNS = DATA / "runs" / "good.csv"


def _expected(model: Path) -> str:
    first = model.read_text().splitlines()[0]
    assert first.startswith("# expected: "), model
    return first[len("# expected: "):]


#: waypoint files written for the cases (name -> text)
PATHS = {
    "one_point.csv": "x,y\n0,0\n",
    "nan_point.csv": "x,y\n0,0\nnan,1\n",
    "no_header.csv": "0,0\n1,1\n",
    "words.csv": "x,y\n0,0\n1,abc\n",
    "repeated.csv": "x,y\n0,0\n0,0\n",
}

#: (id, argv, a text the one line must contain); {tmp}, {data}, {design} are filled in
CASES: list[tuple[str, list[str], str]] = [
    # model files in the other commands that read them
    ("bsp-model-ts-1s", ["bsp", "--model", "{data}/models/ts_one_second.toml"],
     "[sampling] ts: 1.0 s is outside [0.001, 0.1] s"),
    ("bsp-plant-geometry", ["bsp", "--plant", "{data}/models/missing_d_left.toml"],
     "missing_d_left.toml: [geometry] d_left: missing"),
    ("calibrate-model-bits", ["calibrate", "--runs", "{data}/runs/good.csv", "--model",
                              "{data}/models/bad_bits.toml"], "[geometry] counter_bits"),
    ("simulate-plant-vmax", ["simulate", "--design", "{design}", "--path", "square",
                             "--controller", "pid", "--plant",
                             "{data}/models/v_max_above_class_limit.toml"],
     "[limits] v_max: 5.0 m/s is outside (0, 4.2] m/s"),
    ("simulate-plant-ts", ["simulate", "--design", "{design}", "--path", "square", "--plant",
                           "{data}/models/ts_vs_time_constant.toml"],
     "fastest time constant (0.15 s, in [plant].g12)"),
    ("emulate-plant-unstable", ["emulate", "--plant", "{data}/models/unstable.toml",
                                "--duration", "0.1"], "unstable.toml: [plant].g11"),
    ("design-model-missing", ["design", "--model", "{tmp}/nope.toml"], "nope.toml: model file "
                                                                       "not found"),
    ("design-model-dir", ["design", "--model", "{data}/models"], "cannot read model file"),
    ("design-rhp-zero", ["design", "--model", "{data}/design/g11_rhp_zero.toml"],
     "right-half-plane zero"),
    ("design-singular", ["design", "--model", "{data}/design/singular.toml"], "is singular"),
    # calibration runs (CSV)
    *[(f"runs-{name}", ["calibrate", "--runs", f"{{data}}/runs/{name}.csv"], f"{name}.csv: "
       + text) for name, text in (
        ("bad_direction", "line 3: column 'direction': unknown direction 'left'"),
        ("binary", "cannot read runs file"),
        ("empty", "empty file"),
        ("header_only", "no runs after the header"),
        ("missing_column", "line 1: missing column 'y'"),
        ("nan", "line 3: column 'x': 'nan' is not finite"),
        ("inf", "line 2: column 'x': 'inf' is not finite"),
        ("not_a_number", "line 2: column 'y': 'abc' is not a number"),
        ("only_cw", "no ccw run"),
        ("short_row", "line 3: 2 fields"),
        ("unknown_column", "line 1: unknown column 'z'"),
        ("implausible", "line 3: column 'x': 5000.0 m is implausible"),
        ("inconsistent", "inconsistent data"),
    )],
    ("runs-missing", ["calibrate", "--runs", "{tmp}/nope.csv"], "nope.csv: runs file not found"),
    # waypoint paths (CSV)
    ("path-one-point", ["simulate", "--design", "{design}", "--path", "{tmp}/one_point.csv"],
     "one_point.csv: needs at least 2 waypoints"),
    ("path-nan", ["simulate", "--design", "{design}", "--path", "{tmp}/nan_point.csv"],
     "nan_point.csv: line 3"),
    ("path-no-header", ["simulate", "--design", "{design}", "--path", "{tmp}/no_header.csv"],
     "no_header.csv: line 1"),
    ("path-words", ["simulate", "--design", "{design}", "--path", "{tmp}/words.csv"],
     "'abc' is not a number"),
    ("path-repeated", ["simulate", "--design", "{design}", "--path", "{tmp}/repeated.csv"],
     "repeats the previous waypoint"),
    ("path-missing", ["simulate", "--design", "{design}", "--path", "{tmp}/nope.csv"],
     "nope.csv: path file not found"),
    ("path-unknown", ["simulate", "--design", "{design}", "--path", "circle"],
     "unknown path 'circle'"),
    # artefacts
    ("check-missing", ["check", "{tmp}/nope.json"], "nope.json: file not found"),
    ("check-toml", ["check", "{data}/models/bad_toml.toml"], "bad_toml.toml: invalid JSON"),
    ("train-not-a-design", ["train", "--design", "{data}/runs/good.csv", "--out",
                            "{tmp}/t.json"], "good.csv: invalid JSON"),
    ("simulate-calibration-kind", ["simulate", "--design", "{design}", "--path", "square",
                                   "--calibration", "{design}"],
     "expected 'chairpilot.calibration'"),
    ("calibrate-design-missing", ["calibrate", "--runs", "{data}/runs/good.csv", "--design",
                                  "{tmp}/nope.json", "--out", "{tmp}/c.json"],
     "nope.json: file not found"),
    # options
    ("bsp-seed-negative", ["bsp", "--seed", "-1"], "--seed"),
    ("train-seed-huge", ["train", "--design", "{design}", "--seed", "99999999999999999999999"],
     "--seed: 99999999999999999999999 must be a whole number in [0, 4294967295]"),
    ("simulate-seed-negative", ["simulate", "--design", "{design}", "--path", "square",
                                "--seed", "-7"], "--seed"),
    ("report-seed-negative", ["report", "--seed", "-1", "--out", "{tmp}/rep"], "--seed"),
    ("emulate-seed-huge", ["emulate", "--seed", str(2**32), "--duration", "0.1"], "--seed"),
    ("bsp-side-negative", ["bsp", "--side", "-8"], "--side: -8.0 must be a positive"),
    ("bsp-side-nan", ["bsp", "--side", "nan"], "--side: nan"),
    ("bsp-runs-zero", ["bsp", "--runs", "0"], "--runs: 0 must be in [1, 1000]"),
    ("bsp-noise-negative", ["bsp", "--noise", "-1"], "--noise"),
    ("calibrate-side-zero", ["calibrate", "--runs", "{data}/runs/good.csv", "--side", "0"],
     "--side: 0.0"),
    ("simulate-fault-name", ["simulate", "--design", "{design}", "--path", "square",
                             "--fault", "meteor@1"], "unknown name 'meteor'"),
    ("simulate-fault-time", ["simulate", "--design", "{design}", "--path", "square",
                             "--fault", "stuck_wheel@-1"], "fault 'stuck_wheel@-1'"),
    ("simulate-controller", ["simulate", "--design", "{design}", "--path", "square",
                             "--controller", "fuzzy"], "invalid choice: 'fuzzy'"),
    ("emulate-watchdog", ["emulate", "--watchdog-ms", "-5", "--duration", "0.1"],
     "--watchdog-ms -5.0"),
    ("emulate-duration", ["emulate", "--duration", "0"], "--duration 0.0"),
    ("run-serial-no-port", ["run", "--design", "{design}", "--path", "square", "--backend",
                            "serial"], "needs --port"),
    ("unknown-option", ["design", "--no-such-option"], "unrecognized arguments"),
    ("unknown-command", ["fly"], "invalid choice: 'fly'"),
    ("no-command", [], "required: COMMAND"),
    # output paths
    ("design-out-fifo", ["design", "--out", "{tmp}/fifo"], "--out {tmp}/fifo: is a FIFO"),
    ("design-out-dir", ["design", "--out", "{tmp}/dir"], "--out {tmp}/dir: is a directory"),
    ("train-out-symlink", ["train", "--design", "{design}", "--out", "{tmp}/link"],
     "--out {tmp}/link: is a symbolic link"),
    ("train-design-symlink", ["train", "--design", "{tmp}/link"],
     "--design {tmp}/link: is a symbolic link"),
    ("simulate-out-under-file", ["simulate", "--design", "{design}", "--path", "square",
                                 "--out", "{tmp}/file.txt/m.json"],
     "{tmp}/file.txt is not a directory"),
    ("simulate-log-dir", ["simulate", "--design", "{design}", "--path", "square", "--log",
                          "{tmp}/dir", "--out", "{tmp}/m.json"], "--log {tmp}/dir: is a "
                                                                 "directory"),
    ("simulate-log-is-out", ["simulate", "--design", "{design}", "--path", "square", "--log",
                             "{tmp}/m.json", "--out", "{tmp}/m.json"], "is also --out"),
    ("simulate-out-is-design", ["simulate", "--design", "{design}", "--path", "square",
                                "--out", "{design}"], "is the input --design"),
    ("bsp-out-read-only", ["bsp", "--out", "{tmp}/ro/runs.csv"], "{tmp}/ro is read-only"),
    ("calibrate-out-fifo", ["calibrate", "--runs", "{data}/runs/good.csv", "--out",
                            "{tmp}/fifo"], "--out {tmp}/fifo: is a FIFO"),
    ("calibrate-out-is-runs", ["calibrate", "--runs", "{tmp}/runs.csv", "--out",
                               "{tmp}/runs.csv"], "is the input --runs"),
    ("report-out-file", ["report", "--out", "{tmp}/file.txt"], "is a regular file, not a "
                                                               "directory"),
    ("report-out-read-only", ["report", "--out", "{tmp}/ro/rep"], "{tmp}/ro is read-only"),
]


@pytest.fixture
def workdir(tmp_path, monkeypatch):
    """A working directory with the inputs and the awkward output targets of the cases."""
    (tmp_path / "in").mkdir()
    design = tmp_path / "in" / "design.json"
    shutil.copy(DATA / "sim" / "design_minimal.json", design)
    shutil.copy(GOOD_RUNS, tmp_path / "runs.csv")
    for name, text in PATHS.items():
        (tmp_path / name).write_text(text)
    os.mkfifo(tmp_path / "fifo")
    (tmp_path / "dir").mkdir()
    (tmp_path / "file.txt").write_text("keep")
    (tmp_path / "link").symlink_to(design)
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o555)
    monkeypatch.chdir(tmp_path)  # default outputs (build/...) would land here
    monkeypatch.delenv("CHAIRPILOT_DEBUG", raising=False)
    yield tmp_path
    (tmp_path / "ro").chmod(0o755)


def _fill(argv: list[str], tmp: Path) -> list[str]:
    return [a.format(tmp=tmp, data=DATA, design=tmp / "in" / "design.json") for a in argv]


def _snapshot(root: Path) -> dict[str, tuple]:
    """Every entry under ``root``: its kind, and the content of regular files."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = os.lstat(p)
        out[str(p.relative_to(root))] = (stat.S_IFMT(st.st_mode), p.read_bytes()
                                         if stat.S_ISREG(st.st_mode) else os.path.islink(p))
    return out


def _main(argv: list[str]) -> int:
    try:
        return cli.main(argv)
    except SystemExit as exc:  # argparse refuses while parsing (after printing its one line)
        return int(exc.code or 0)


def _assert_one_line_exit_2(rc: int, err: str, expected: str) -> None:
    assert rc == 2, err
    assert err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err and expected in err, err
    assert err.startswith("chairpilot"), err


def test_the_corpus_is_large_and_spans_the_commands():
    assert len(CASES) + len(MODELS) >= 40
    commands = {argv[0] for _, argv, _ in CASES if argv}
    assert {"design", "train", "simulate", "bsp", "calibrate", "check", "emulate", "report",
            "run"} <= commands


@pytest.mark.parametrize("name, argv, expected", CASES, ids=[c[0] for c in CASES])
def test_a_bad_input_is_one_line_exit_2_and_writes_nothing(workdir, capsys, name, argv,
                                                           expected):
    before = _snapshot(workdir)
    rc = _main(_fill(argv, workdir))
    out, err = capsys.readouterr()
    _assert_one_line_exit_2(rc, err, expected.format(tmp=workdir))
    assert _snapshot(workdir) == before


@pytest.mark.parametrize("model", MODELS, ids=[m.name for m in MODELS])
def test_a_bad_model_file_is_one_line_exit_2_and_writes_nothing(workdir, capsys, model):
    before = _snapshot(workdir)
    rc = _main(["design", "--model", str(model)])
    out, err = capsys.readouterr()
    _assert_one_line_exit_2(rc, err, _expected(model))
    assert str(model) in err and out == ""
    assert _snapshot(workdir) == before


def _console_script() -> list[str]:
    script = Path(sys.executable).with_name("chairpilot")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "chairpilot.cli"]


SCRIPT_CASES = ["design-model-dir", "bsp-seed-negative", "runs-binary", "calibrate-out-fifo",
                "simulate-log-dir", "check-toml"]


@pytest.mark.parametrize("name", SCRIPT_CASES)
def test_the_console_script_keeps_the_promise(workdir, name):
    _, argv, expected = next(c for c in CASES if c[0] == name)
    before = _snapshot(workdir)
    env = {k: v for k, v in os.environ.items() if k != "CHAIRPILOT_DEBUG"}
    r = subprocess.run([*_console_script(), *_fill(argv, workdir)], capture_output=True,
                       text=True, timeout=120, cwd=workdir, env=env)
    _assert_one_line_exit_2(r.returncode, r.stderr, expected.format(tmp=workdir))
    assert r.stdout == "" and _snapshot(workdir) == before
