"""``chairpilot plot LOG.csv [--out FILE.png|FILE.html]``: figures of a run log; every bad input
is one line, exit 2, and nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from chairpilot.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _cli(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.fixture(scope="module")
def log_csv(tmp_path_factory) -> Path:
    """A run log of `chairpilot simulate --log` on a shortened square (a waypoint CSV)."""
    tmp = tmp_path_factory.mktemp("plot")
    path = tmp / "short_square.csv"
    path.write_text("x,y\n0,0\n2,0\n2,1.5\n0.5,1.5\n")
    log = tmp / "run.csv"
    rc = main(["simulate", "--design", str(DESIGN), "--path", str(path), "--controller", "pid",
               "--fault", "encoder_dropout@4", "--log", str(log), "--out", str(tmp / "m.json")])
    assert rc in (0, 1) and log.is_file()  # the fault stops the task (exit 1), the log is kept
    return log


@pytest.fixture
def log_copy(log_csv, tmp_path) -> Path:
    p = tmp_path / "run.csv"
    p.write_bytes(log_csv.read_bytes())
    return p


def test_plot_is_a_registered_command():
    sub = next(a for a in build_parser()._actions if a.dest == "command")
    assert "plot" in sub.choices
    text = sub.choices["plot"].format_help()
    assert "--out" in text and "LOG.csv" in text and "docs/log.md" in text


def test_default_output_is_the_log_with_png(capsys, log_copy):
    rc, out, err = _cli(capsys, "plot", log_copy)
    png = log_copy.with_suffix(".png")
    assert rc == 0, err
    assert png.read_bytes().startswith(PNG_MAGIC) and png.stat().st_size > 20_000
    assert len(out.splitlines()) == 1 and str(png) in out and str(log_copy) in out
    assert "faults: stale" in out and "final fault" in out
    assert sorted(p.name for p in log_copy.parent.iterdir()) == ["run.csv", "run.png"]


def test_html_output_is_self_contained_with_the_summary(capsys, log_copy, tmp_path):
    out = tmp_path / "sub" / "run.html"
    rc, stdout, err = _cli(capsys, "plot", log_copy, "--out", out)
    assert rc == 0, err
    page = out.read_text()
    assert page.startswith("<!DOCTYPE html>") and page.count("data:image/png;base64,") == 2
    for label in ("duration", "max cross-track (true pose)", "final mode", "faults seen"):
        assert f"<th>{label}</th>" in page
    assert "<td>stale, latched</td>" in page or "<td>stale" in page
    assert "http" not in page.split("<body>")[0]  # nothing fetched from elsewhere


def test_door_option_draws_the_door(capsys, log_copy, tmp_path):
    rc, _, err = _cli(capsys, "plot", log_copy, "--door", "--out", tmp_path / "d.html")
    assert rc == 0, err
    assert "min door clearance" in (tmp_path / "d.html").read_text()


def _write_bad(case: str, d: Path, log: Path) -> Path:
    lines = log.read_text().splitlines()
    p = d / f"{case}.csv"
    if case == "missing":
        return p
    if case == "not_a_log":
        p.write_text("direction,x,y\ncw,0.1,0.2\n")
    elif case == "missing_column":
        head = lines[0].split(",")
        keep = [i for i, c in enumerate(head) if c != "flags"]
        p.write_text("\n".join(",".join(ln.split(",")[i] for i in keep) for ln in lines) + "\n")
    elif case == "empty":
        p.write_text(lines[0] + "\n")
    elif case == "zero_bytes":
        p.write_text("")
    return p


@pytest.mark.parametrize("case, message", [
    ("missing", "log file not found"),
    ("not_a_log", "not a chairpilot run log"),
    ("missing_column", "missing column flags"),
    ("empty", "no rows"),
    ("zero_bytes", "missing header"),
])
def test_bad_logs_are_one_line_exit_2_and_nothing_written(capsys, log_csv, tmp_path, case,
                                                         message):
    bad = _write_bad(case, tmp_path, log_csv)
    before = sorted(os.listdir(tmp_path))
    for out in (None, tmp_path / "out.html"):
        rc, stdout, err = _cli(capsys, "plot", bad, *(("--out", out) if out else ()))
        assert rc == 2 and stdout == ""
        assert err.count("\n") == 1 and message in err and str(bad) in err
        assert err.startswith("chairpilot plot: error: ")
        assert sorted(os.listdir(tmp_path)) == before  # no PNG, no HTML, no temporary file


def test_unknown_extension_is_refused_before_reading(capsys, log_copy, tmp_path):
    for name in ("run.jpg", "run", "run.pdf"):
        rc, _, err = _cli(capsys, "plot", log_copy, "--out", tmp_path / name)
        assert rc == 2 and err.count("\n") == 1
        assert "unknown output extension" in err and name in err and ".png or .html" in err
    assert sorted(os.listdir(tmp_path)) == ["run.csv"]


def test_output_that_is_not_a_regular_file_is_never_replaced(capsys, log_copy, tmp_path):
    target = tmp_path / "elsewhere.png"
    target.write_bytes(b"keep")
    link = tmp_path / "link.png"
    link.symlink_to(target)
    directory = tmp_path / "dir.png"
    directory.mkdir()
    for out, why in ((link, "symbolic link"), (directory, "not a regular file")):
        rc, _, err = _cli(capsys, "plot", log_copy, "--out", out)
        assert rc == 2 and why in err and str(out) in err and err.count("\n") == 1
    assert target.read_bytes() == b"keep" and link.is_symlink() and directory.is_dir()
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_log_named_png_is_not_overwritten(capsys, log_csv, tmp_path):
    log = tmp_path / "run.png"  # a CSV with a .png name: the default output is the log itself
    log.write_bytes(log_csv.read_bytes())
    rc, _, err = _cli(capsys, "plot", log)
    assert rc == 2 and "is the log itself" in err
    assert log.read_bytes() == log_csv.read_bytes()


def test_the_command_line_entry_point(log_copy, tmp_path):
    """The installed entry point: one line, no traceback, on the real process."""
    r = subprocess.run([sys.executable, "-m", "chairpilot.cli", "plot",
                        str(tmp_path / "nope.csv")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert "nope.csv" in r.stderr


def test_building_the_parser_loads_no_plotting_library():
    code = ("import sys\nimport chairpilot.commands.plot\nfrom chairpilot import cli\n"
            "cli.build_parser()\n"
            "print(','.join(n for n in sys.modules if n == 'matplotlib' or n == 'chairpilot.design'"
            " or n.startswith('chairpilot.design.')))\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == ""


def test_a_log_cut_off_mid_row_is_drawn_and_says_where_it_ends(capsys, log_csv, tmp_path):
    """A killed run leaves its last line half written: the rows before it are drawn, and the
    summary and one warning line say where the log ends."""
    data = log_csv.read_bytes()
    lines = data.splitlines(keepends=True)
    k = len(lines) // 2
    cut = tmp_path / "cut.csv"
    cut.write_bytes(b"".join(lines[:k]) + lines[k][:len(lines[k]) // 2])
    t_last = float(lines[k - 1].decode().split(",")[0])
    rc, out, err = _cli(capsys, "plot", cut, "--out", tmp_path / "cut.html")
    assert rc == 0, err
    where = f"the log ends mid-row at line {k + 1}"
    assert where in out and f"drawn up to t = {t_last:.2f} s" in out and f"{k - 1} periods" in out
    assert err.startswith("chairpilot plot: warning: ") and err.count("\n") == 1 and where in err
    assert where in (tmp_path / "cut.html").read_text()
    # a short row that ends with a line end is a damaged log, not a cut-off one
    bad = tmp_path / "bad.csv"
    bad.write_bytes(b"".join(lines[:k]) + lines[k][:len(lines[k]) // 2] + b"\n")
    rc, out, err = _cli(capsys, "plot", bad)
    assert rc == 2 and f"line {k + 1}:" in err and "cells, expected" in err
