"""``simulate --log run.mcap`` writes the run log as MCAP and ``plot`` reads it: the same
columns as the CSV log of the same run, the same plot summary."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chairpilot.cli import main
from chairpilot.design.report.log_plots import load_run_log

pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"


def run_cli(argv, capsys):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_an_mcap_run_log_holds_the_csv_logs_columns_and_plots_alike(tmp_path, capsys):
    for name in ("run.csv", "run.mcap"):
        rc, _, err = run_cli(["simulate", "--design", DESIGN, "--path", "door",
                              "--controller", "pid", "--log", tmp_path / name, "--out",
                              tmp_path / f"{name}.json"], capsys)
        assert rc == 0, err
    a, b = load_run_log(tmp_path / "run.csv"), load_run_log(tmp_path / "run.mcap")
    assert a.rows == b.rows > 100 and set(a.columns) == set(b.columns)
    for k in a.columns:
        np.testing.assert_array_equal(b.columns[k], a.columns[k], err_msg=k)
    assert list(a.state) == list(b.state) and list(a.flags) == list(b.flags)
    lines = []
    for name in ("run.csv", "run.mcap"):
        rc, out, err = run_cli(["plot", tmp_path / name, "--out", tmp_path / f"{name}.png"],
                               capsys)
        assert rc == 0, err
        lines.append(out.split(": ", 1)[1].split(" -> ")[0])
    assert lines[0] == lines[1] and "periods" in lines[0]


def test_a_truncated_mcap_log_is_one_line_for_plot(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"\x89MCAP0\r\n\x01\xff")
    rc, _, err = run_cli(["plot", bad, "--out", tmp_path / "p.png"], capsys)
    assert rc == 2 and "truncated record" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "p.png").exists()
