"""``chairpilot excite`` and ``chairpilot identify``: logs from the simulated chair, a model file
that ``chairpilot design`` accepts as it is, one line and exit 2 for every bad input, and a
controlled stop on SIGINT/SIGTERM/SIGHUP that keeps the logs."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from chairpilot import cli
from chairpilot.runtime.model import load_model

ROOT = Path(__file__).resolve().parents[2]
TRUE_CHAIR = ROOT / "tests" / "data" / "models" / "valid" / "identify_true_chair.toml"


def _main(capsys, *args):
    try:
        code = cli.main(list(args))
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """2 + 1 experiments of 20 s on the chair that is not the paper's (load +-5 %, 1 % noise)."""
    d = tmp_path_factory.mktemp("excite")
    for sub, seed, n in (("est", 0, 2), ("val", 10, 1)):
        assert cli.main(["excite", "--backend", "sim", "--plant", str(TRUE_CHAIR), "--duration",
                         "20", "--repeats", str(n), "--seed", str(seed), "--noise", "0.01",
                         "--out", str(d / sub)]) == 0
    return d


def test_both_commands_exist_with_their_defaults():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name in ("excite", "identify"):
        assert callable(sub.choices[name].get_default("handler"))
    text = sub.choices["excite"].format_help()
    assert "(default: prbs)" in text and "(default: 60.0)" in text and "(default: 4)" in text
    assert "--load-variation" in text and "--plant" in text and "multisine" in text
    text = sub.choices["identify"].format_help()
    assert "(default: 2)" in text and "--validate" in text and "--report" in text


def test_excite_loads_neither_the_design_stage_nor_its_libraries():
    code = (
        "import sys\n"
        "from chairpilot import cli\n"
        "from chairpilot.commands import identify\n"
        "from chairpilot.workflow import excitation\n"
        "p = cli.build_parser()\n"
        "sub = next(a for a in p._actions if a.dest == 'command')\n"
        "h = sub.choices['excite'].get_default('handler')\n"
        "import chairpilot.runtime.excite, chairpilot.runtime.excitation, chairpilot.simulation.sim_chair, chairpilot.hw_io.serial_chair\n"
        "identify.command_excite, excitation._sim_backend\n"
        "bad = [n for n in ('casadi', 'cvxpy', 'scipy', 'control', 'matplotlib', 'design')\n"
        "       if n in sys.modules]\n"
        "bad += [n for n in sys.modules if n.startswith('chairpilot.design.')]\n"
        "print(','.join(bad))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_a_whole_excite_run_on_the_simulated_chair(logs):
    doc = json.loads((logs / "est" / "excite.json").read_text())
    assert doc["kind"] == "chairpilot.excite" and doc["signal"] == "prbs"
    assert [r["log"] for r in doc["runs"]] == ["excite_01.csv", "excite_02.csv"]
    # 20 s at 20 ms, plus the periods of the ramp-down the experiment ends with
    assert all(r["completed"] and 1000 <= r["samples"] <= 1010 for r in doc["runs"])
    chairs = [r["chair"]["g11"]["num"][0] / r["chair"]["g11"]["den"][-1] for r in doc["runs"]]
    assert chairs[0] != chairs[1]  # the load varies between experiments
    assert doc["load_variation"] == 0.05 and doc["noise"] == 0.01
    head = (logs / "est" / "excite_01.csv").read_text().splitlines()[0]
    assert head.startswith("t,u1,u2,v,w")


def test_identify_writes_a_model_that_design_accepts(logs, tmp_path, capsys):
    est = sorted(str(p) for p in (logs / "est").glob("*.csv"))
    val = sorted(str(p) for p in (logs / "val").glob("*.csv"))
    out = tmp_path / "chair.toml"
    code, stdout, err = _main(capsys, "identify", "--logs", *est, "--validate", *val,
                              "--report", str(tmp_path / "report"), "--out", str(out))
    assert code == 0, err
    assert "fit on the validation logs" in stdout and "family: gain" in stdout
    m = load_model(out)
    assert m.plant is not None and m.uncertainty.gain > 0 and m.ts == 0.02
    for name in ("index.html", "outputs.png", "bode_magnitude.png", "bode_phase.png"):
        assert (tmp_path / "report" / name).is_file()
    html = (tmp_path / "report" / "index.html").read_text()
    assert "g22" in html and "validation" in html
    code, stdout, err = _main(capsys, "design", "--model", str(out), "--quiet", "--out",
                              str(tmp_path / "design.json"))
    assert code == 0, err
    assert (tmp_path / "design.json").is_file()


def _bad_log(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


@pytest.mark.parametrize("name, text, words", [
    ("short.csv", "t,u1,u2,v,w\n" + "".join(f"{0.02 * k!r},0,0,0,0\n" for k in range(20)),
     "short.csv: 0.40 s of data"),
    ("nan.csv", "t,u1,u2,v,w\n0,0,0,0,0\n0.02,0,0,nan,0\n", "nan.csv: line 3: column 'v'"),
    ("header.csv", "time,u1,u2,v,w\n0,0,0,0,0\n", "header.csv: line 1: missing column 't'"),
    ("jump.csv", "t,u1,u2,v,w\n" + "".join(f"{0.02 * k + (k > 120) * 0.5!r},0,0,0,0\n"
                                           for k in range(200)), "non-uniform sampling"),
    ("flat.csv", "t,u1,u2,v,w\n" + "".join(f"{0.02 * k!r},{k % 7 - 3},0,0,0\n"
                                           for k in range(200)), "u2 is not excited"),
])
def test_identify_refuses_bad_logs_in_one_line(tmp_path, capsys, name, text, words):
    path = _bad_log(tmp_path, name, text)
    code, _, err = _main(capsys, "identify", "--logs", path, "--out", str(tmp_path / "m.toml"))
    assert code == 2 and err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "m.toml").exists()


@pytest.mark.parametrize("args, words", [
    (["excite", "--backend", "serial"], "--backend serial needs --port"),
    (["excite", "--backend", "sim", "--port", "/dev/null"], "--port is only used"),
    (["excite", "--backend", "serial", "--port", "/dev/null", "--noise", "0.01"],
     "--noise describes the simulated chair"),
    (["excite", "--backend", "sim", "--amplitude", "2"], "--amplitude 2.0: must be in (0, 1.5]"),
    (["excite", "--backend", "sim", "--amplitude", "1.5"], "use at most"),
    (["excite", "--backend", "sim", "--repeats", "0"], "--repeats 0"),
    (["excite", "--backend", "sim", "--duration", "5"], "--duration 5.0 s: too short"),
    (["excite", "--backend", "sim", "--duration", "1e4"], "at most 600 s"),
    (["excite", "--backend", "sim", "--signal", "chirp"], "invalid choice"),
    (["excite", "--backend", "sim", "--load-variation", "0.9"], "--load-variation 0.9"),
    (["excite", "--backend", "sim", "--noise", "-1"], "--noise -1.0"),
    (["identify", "--logs", "x.csv", "--order", "0"], "--order 0"),
])
def test_bad_options_are_one_line_and_exit_2(tmp_path, capsys, args, words):
    args = args + (["--out", str(tmp_path / "out")] if "--out" not in args else [])
    code, _, err = _main(capsys, *args)
    assert code == 2 and err.count("\n") == 1 and words in err, err
    assert not (tmp_path / "out").exists()


def test_outputs_are_checked_before_any_work(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, _, err = _main(capsys, "excite", "--backend", "sim", "--out", str(tmp_path / "file"))
    assert code == 2 and f"--out {tmp_path / 'file'}: is a regular file, not a directory" in err
    assert (tmp_path / "file").read_text() == "x"
    code, _, err = _main(capsys, "identify", "--logs", str(tmp_path / "file"), "--out",
                         str(tmp_path))
    assert code == 2 and f"--out {tmp_path}: is a directory, not a regular file" in err
    (tmp_path / "logs").mkdir()
    os.symlink(tmp_path / "file", tmp_path / "logs" / "excite_01.csv")
    code, _, err = _main(capsys, "excite", "--backend", "sim", "--out", str(tmp_path / "logs"))
    assert code == 2 and "excite_01.csv" in err and "symbolic link" in err
    assert (tmp_path / "file").read_text() == "x"


def test_a_chair_that_cannot_be_opened_leaves_nothing_behind(tmp_path, capsys):
    """The device is opened for the first experiment: when that fails, no excite.json with no
    runs is left in --out (a next excite would refuse the directory as not empty)."""
    out = tmp_path / "new" / "excite"
    code, _, err = _main(capsys, "excite", "--backend", "serial", "--port",
                         str(tmp_path / "no-such-port"), "--out", str(out))
    assert code == 2 and err.count("\n") == 1 and "no-such-port" in err, err
    assert not out.exists()
    out.mkdir(parents=True)
    code, _, _ = _main(capsys, "excite", "--backend", "serial", "--port",
                       str(tmp_path / "no-such-port"), "--out", str(out))
    assert code == 2 and out.is_dir() and not any(out.iterdir())  # the user's directory stays


@pytest.mark.parametrize("sig, status", [(signal.SIGINT, 130), (signal.SIGTERM, 143),
                                         (signal.SIGHUP, 129)])
def test_a_signal_stops_the_chair_and_keeps_the_logs(tmp_path, sig, status):
    """Mid-experiment: a controlled stop (the inputs ramp down), the log so far kept and
    uniform, the summary written, one line on stderr, exit 130 / 143."""
    out = tmp_path / "logs"
    p = subprocess.Popen([sys.executable, "-m", "chairpilot.cli", "excite", "--backend", "sim",
                          "--duration", "600", "--repeats", "2", "--out", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
                         env={**os.environ, "PYTHONUNBUFFERED": "1"})
    first = p.stdout.readline()  # the plan: the experiment starts now
    assert "prbs on both inputs" in first
    time.sleep(0.5)  # (thousands of periods logged: the simulated chair runs unpaced)
    p.send_signal(sig)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == status, stderr
    assert stderr.strip().count("\n") == 0 and signal.Signals(sig).name in stderr
    assert "the chair was stopped" in stderr
    doc = json.loads((out / "excite.json").read_text())
    assert len(doc["runs"]) == 1
    assert doc["runs"][0]["reason"] == f"interrupted ({signal.Signals(sig).name})"
    rows = (out / "excite_01.csv").read_text().splitlines()
    assert 100 < len(rows) - 1 < 30000
    ts = [float(r.split(",")[0]) for r in rows[1:]]
    assert max(abs(b - a - 0.02) for a, b in zip(ts, ts[1:])) < 1e-9
    assert not (out / "excite_02.csv").exists()
    assert not [q for q in out.iterdir() if q.name.startswith(".")]
