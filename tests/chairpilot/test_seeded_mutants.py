"""Seeded mutants of every file type chairpilot reads (SAFETY D1, D5): each one is accepted, or
refused with one line and exit status 2 (a library reader: its one-line ChairpilotError) --
never a traceback, an internal error (exit 70) or a hang, and a refusal writes nothing.

Mutations (seeded, so a failure is reproducible by its id): a character deleted, inserted or
replaced, a line deleted, duplicated or swapped, the file cut at a random byte, a number
replaced by another chair's or an impossible one (0, negative, NaN, 1e308, 100,000 digits), a
stray non-UTF-8 byte.
"""

from __future__ import annotations

import random
import signal
from pathlib import Path

import numpy as np
import pytest

from test_bad_inputs import _main, _snapshot  # tests/chairpilot on sys.path
from chairpilot.runtime.errors import ChairpilotError

DATA = Path(__file__).resolve().parents[1] / "data"
N = 60  # mutants per file type
NUMBERS = ("0", "-1", "nan", "1e308", "-0.0", "4096", "0.02", "35", "1" * 100_000, "1e-9")


def mutate(text: str, rng: random.Random) -> bytes:
    """One seeded mutant of ``text``."""
    lines = text.splitlines(keepends=True)
    kind = rng.randrange(9)
    if kind == 0 and text:
        i = rng.randrange(len(text))
        return (text[:i] + text[i + 1:]).encode()
    if kind == 1:
        i = rng.randrange(len(text) + 1)
        return (text[:i] + rng.choice(",.-e=[]{}\"#\n 0123456789x") + text[i:]).encode()
    if kind == 2 and len(lines) > 1:
        del lines[rng.randrange(len(lines))]
        return "".join(lines).encode()
    if kind == 3 and lines:
        i = rng.randrange(len(lines))
        lines.insert(i, lines[i])
        return "".join(lines).encode()
    if kind == 4 and len(lines) > 2:
        i, j = rng.sample(range(len(lines)), 2)
        lines[i], lines[j] = lines[j], lines[i]
        return "".join(lines).encode()
    if kind == 5 and text:
        return text.encode()[:rng.randrange(len(text.encode()))]
    if kind == 6:
        b = bytearray(text.encode())
        b.insert(rng.randrange(len(b) + 1), rng.choice((0xff, 0xfe, 0x80, 0x00)))
        return bytes(b)
    # kinds 7, 8: a number replaced by another chair's or an impossible one
    import re
    spans = [m.span() for m in re.finditer(r"-?\d+(\.\d+)?(e-?\d+)?", text)]
    if not spans:
        return text.encode()
    a, b = rng.choice(spans)
    return (text[:a] + rng.choice(NUMBERS) + text[b:]).encode()


class _Hang(Exception):
    pass


def _alarm(signum, frame):
    raise _Hang()


@pytest.fixture
def no_hang():
    """Each mutant gets 60 s of wall time (a hang fails the test instead of the suite)."""
    old = signal.signal(signal.SIGALRM, _alarm)
    yield lambda: signal.alarm(60)
    signal.alarm(0)
    signal.signal(signal.SIGALRM, old)


def _base_files(tmp: Path) -> dict[str, tuple[str, list[str]]]:
    """file type -> (valid text, argv with {f} for the mutant); {tmp} for outputs."""
    robot = tmp / "robot.toml"
    robot.write_text("[geometry]\nd_right = 0.084\nd_left = 0.084\nwheelbase = 0.2\n")
    rng = np.random.default_rng(0)
    u = rng.choice([-0.3, 0.3], size=(300, 2))
    ident = "t,u1,u2,v,w\n" + "".join(f"{0.01 * k:.2f},{u[k, 0]},{u[k, 1]},{0.1 * u[k, 0]:.4f},"
                                      f"{0.1 * u[k, 1]:.4f}\n" for k in range(300))
    return {
        "model": ((DATA / "models" / "valid" / "own_chair.toml").read_text(),
                  ["check", "--model", "{f}"]),
        "runs": ((DATA / "runs" / "good.csv").read_text(),
                 ["calibrate", "--runs", "{f}", "--model", str(robot), "--side", "0.75",
                  "--out", "{tmp}/cal.json"]),
        "artefact": ((DATA / "sim" / "design_minimal.json").read_text(), ["check", "{f}"]),
        "waypoints": ("x,y,v\n0,0,0.5\n2,0,0.5\n2,1.5,0.4\n", None),
        "identify_log": (ident, None),
        "drive_log": ("".join(DRIVE_LOG.read_text().splitlines(keepends=True)[:200]), None),
        "run_log": (_run_log(tmp), None),
    }


DRIVE_LOG = DATA / "optiodom-logs" / "circular" / "231220200146" / "231220200146_run-01.csv"
_RUN_LOG: list[str] = []


def _run_log(tmp: Path) -> str:
    """The first 120 rows of a run log of `chairpilot simulate --log` (made once)."""
    if not _RUN_LOG:
        from chairpilot import cli

        path = tmp / "short.csv"
        path.write_text("x,y\n0,0\n1.5,0\n")
        log = tmp / "run_log.csv"
        assert cli.main(["simulate", "--design", str(DATA / "sim" / "design_minimal.json"),
                         "--path", str(path), "--controller", "pid", "--log", str(log),
                         "--out", str(tmp / "m.json")]) in (0, 1)
        _RUN_LOG.append("".join(log.read_text().splitlines(keepends=True)[:121]))
        for f in (path, log, tmp / "m.json"):
            f.unlink()
    return _RUN_LOG[0]


def _library_read(kind: str, path: Path) -> None:
    """The readers whose valid inputs would start a long run: read (and plan) only."""
    from chairpilot.design.calibration.driving import read_drive_log
    from chairpilot.design.identification.identifier import read_experiment
    from chairpilot.design.report.log_plots import load_run_log, summarise
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import load_path

    if kind == "waypoints":
        load_path(str(path), limits=load_model().limits, wheelbase=0.55)
    elif kind == "drive_log":
        read_drive_log(path)
    elif kind == "run_log":
        summarise(load_run_log(path))
    else:
        read_experiment(path)


@pytest.mark.parametrize("kind", ["model", "runs", "artefact", "waypoints", "identify_log",
                                  "drive_log", "run_log"])
def test_seeded_mutants_are_accepted_or_one_line_exit_2(tmp_path, monkeypatch, capsys,
                                                        no_hang, kind):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("CHAIRPILOT_DEBUG", raising=False)
    text, argv = _base_files(tmp_path)[kind]
    rng = random.Random(f"{kind}-0")
    suffix = {"model": ".toml", "artefact": ".json"}.get(kind, ".csv")
    outcomes = {"accepted": 0, "refused": 0}
    for i in range(N):
        f = tmp_path / f"mutant{suffix}"
        f.write_bytes(mutate(text, rng))
        for out in ("cal.json",):
            (tmp_path / out).unlink(missing_ok=True)
        before = _snapshot(tmp_path)
        no_hang()
        if argv is None:
            try:
                _library_read(kind, f)
                outcomes["accepted"] += 1
            except ChairpilotError as exc:
                assert "\n" not in str(exc) and str(f) in str(exc), (i, str(exc))
                outcomes["refused"] += 1
            continue
        rc = _main([a.format(f=f, tmp=tmp_path) for a in argv])
        out, err = capsys.readouterr()
        assert rc in (0, 2), (i, rc, err)
        assert "Traceback" not in err and "internal error" not in err, (i, err)
        if rc == 2:
            assert err.count("\n") == 1 and err.startswith("chairpilot"), (i, err)
            assert _snapshot(tmp_path) == before, i
            outcomes["refused"] += 1
        else:
            outcomes["accepted"] += 1
    assert outcomes["refused"] > 0, outcomes  # the mutants do reach the checks
