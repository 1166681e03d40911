"""``chairpilot montecarlo`` and ``chairpilot sweep``: the documents, schedulers that agree, a
partial run flagged (never complete), bad input as one line with exit 2, a tiny sweep."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from chairpilot.cli import main

pytest.importorskip("distributed")

# a design trained under the design bounds (networks and the robust PID pair)
TRAINED = Path(__file__).resolve().parents[1] / "data" / "designs" / "trained.json"


def _mc(tmp_path, *extra, plants=12, name="mc", path="door"):
    """``chairpilot montecarlo`` in this process (the door task: a short path, quick)."""
    out = tmp_path / f"{name}.json"
    argv = ["montecarlo", "--design", str(TRAINED), "--controller", "pid", "--plants",
            str(plants), "--chunk", "5", "--seed", "3", "--path", path, "--out", str(out),
            *extra]
    return main(argv), out


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert "Traceback" not in err[0]
    return err[0]


@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    """``chairpilot montecarlo`` of :func:`_mc` on the local scheduler, with the figure and the
    per-plant table, run once: (exit status, its stdout, the directory); the document and
    the table are checked below, the table again against the cluster's."""
    import contextlib
    import io

    d = tmp_path_factory.mktemp("local")
    text = io.StringIO()
    with contextlib.redirect_stdout(text):
        rc, _ = _mc(d, "--figure", str(d / "mc.png"), "--plants-csv", str(d / "plants.csv"))
    return rc, text.getvalue(), d


def test_montecarlo_writes_the_document_the_figure_and_the_per_plant_table(local_run):
    rc, stdout, d = local_run
    out, fig, table = d / "mc.json", d / "mc.png", d / "plants.csv"
    assert rc == 0
    line = stdout.strip()
    assert line.startswith("12 of 12 plants (pid, door) on local (1 worker)"), line
    doc = json.loads(out.read_text())
    assert doc["kind"] == "chairpilot.montecarlo" and doc["complete"] is True
    assert doc["stopped"] is None and doc["missing"] == []
    assert doc["counts"] == {"plants_requested": 12, "plants_done": 12, "plants_missing": 0,
                             "chunks": {"total": 3, "done": 3, "failed": 0, "cancelled": 0}}
    assert doc["setup"]["corners"] == 2 and doc["setup"]["controller"] == "pid"
    s = doc["summary"]["max_cross_track_m"]
    assert 0 < s["min"] <= s["median"] <= s["p95"] <= s["max"] < 0.5
    assert 0.0 <= doc["summary"]["completed_fraction"] <= 1.0
    dist = doc["distributions"]["max_cross_track_m"]
    assert sum(dist["counts"]) == 12 and len(dist["edges"]) == len(dist["counts"]) + 1
    assert doc["summary"]["min_door_clearance_m"]["min"] is not None
    assert fig.is_file() and fig.stat().st_size > 1000
    assert (d / "mc.csv").is_file() or (d / "mc.json").is_file()  # data beside
    rows = list(csv.DictReader(table.open()))
    assert [int(r["plant"]) for r in rows] == list(range(12))
    assert max(float(r["max_cross_track_m"]) for r in rows) == pytest.approx(s["max"])


def test_local_and_a_2_worker_cluster_give_the_same_plants(local_run, tmp_path, capsys):
    rc1, _, d = local_run
    a, b = d / "plants.csv", tmp_path / "b.csv"
    rc2, out = _mc(tmp_path, "--plants-csv", str(b), "--scheduler", "processes", "--workers",
                   "2", "--chunk", "4", name="b")
    assert rc1 == rc2 == 0
    assert json.loads(out.read_text())["scheduler"] == {"name": "processes", "workers": 2}
    assert a.read_text() == b.read_text()
    assert "min_door_clearance_m" in a.read_text().splitlines()[0]


def test_a_signal_mid_run_writes_a_partial_document_and_exits_130(tmp_path, monkeypatch,
                                                                  capsys):
    """SIGINT after the first chunk: the chunks still pending are cancelled, the document says
    complete: false with the counts, and the exit status is 130."""
    from chairpilot.design.progress import Progress

    real = Progress.update

    def update(self, n=1, *, note=""):
        real(self, n, note=note)
        os.kill(os.getpid(), signal.SIGINT)

    monkeypatch.setattr(Progress, "update", update)
    rc, out = _mc(tmp_path, plants=40)
    assert rc == 130
    assert "interrupted" in capsys.readouterr().err
    doc = json.loads(out.read_text())
    assert doc["complete"] is False and doc["stopped"] == "interrupted (SIGINT)"
    c = doc["counts"]
    assert 5 <= c["plants_done"] < 40 and c["plants_missing"] == 40 - c["plants_done"]
    assert sum(b - a for a, b in doc["missing"]) == c["plants_missing"]


def test_a_failed_chunk_gives_exit_1_and_an_incomplete_document(tmp_path, monkeypatch, capsys):
    from chairpilot.simulation import distributed as sd

    real = sd.run_chunk

    def flaky(design, traj, spec, start, stop):
        if start == 5:
            raise RuntimeError("worker lost")
        return real(design, traj, spec, start, stop)

    monkeypatch.setattr(sd, "run_chunk", flaky)
    rc, out = _mc(tmp_path)
    assert rc == 1
    err = capsys.readouterr().err
    assert "NOT complete: 7 of 12 plants" in err
    doc = json.loads(out.read_text())
    assert doc["complete"] is False and doc["missing"] == [[5, 10]]
    assert doc["counts"]["chunks"]["failed"] == 1 and doc["counts"]["plants_done"] == 7


@pytest.mark.parametrize("extra, needle", [
    (["--plants", "0"], "--plants"),
    (["--chunk", "0"], "--chunk"),
    (["--corners", "99"], "--corners"),
    (["--scheduler", "threads"], "--scheduler"),
    (["--scheduler", "tcp://nowhere"], "--scheduler"),
    (["--workers", "0"], "--workers"),
    (["--figure", "mc.jpg"], "--figure"),
    (["--path", "missing.csv"], "missing.csv"),
    (["--seed", "-1"], "--seed"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, capsys, extra, needle):
    out = tmp_path / "mc.json"
    rc = main(["montecarlo", "--design", str(TRAINED), "--controller", "pid", "--plants", "4",
               "--out", str(out), *[e.replace("mc.jpg", str(tmp_path / "mc.jpg"))
                                    for e in extra]])
    assert rc == 2
    assert needle in _one_error_line(capsys)
    assert not out.exists()


def test_a_design_without_the_controller_is_refused(tmp_path, capsys):
    from chairpilot.runtime.artefact import dump_artefact
    from conftest import paper_design_document

    bare = tmp_path / "bare.json"  # the design stage's document (stored): no nn, no pid
    doc = paper_design_document()
    assert "nn" not in doc and "pid" not in doc
    dump_artefact(bare, doc)
    out = tmp_path / "mc.json"
    rc = main(["montecarlo", "--design", str(bare), "--controller", "nn", "--out", str(out)])
    assert rc == 2
    assert "has no 'nn' section" in _one_error_line(capsys)
    assert not out.exists()


def test_an_unreachable_scheduler_is_one_line(tmp_path, capsys, monkeypatch):
    import socket

    monkeypatch.setattr("chairpilot.simulation.distributed.CONNECT_TIMEOUT_S", 1.0)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    rc, out = _mc(tmp_path, "--scheduler", f"tcp://127.0.0.1:{port}")
    assert rc == 2
    assert "cannot reach the scheduler" in _one_error_line(capsys)
    assert not out.exists()


def test_without_the_dask_extra_montecarlo_names_the_extra(tmp_path):
    code = (
        "import importlib.abc, sys\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('dask', 'distributed'):\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "from chairpilot.cli import main\n"
        f"sys.exit(main(['montecarlo', '--design', {str(TRAINED)!r}, '--out', "
        f"{str(tmp_path / 'mc.json')!r}]))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert "'dask' extra" in lines[0] and "pip install 'chairpilot[dask]'" in lines[0]
    assert not (tmp_path / "mc.json").exists()


# --------------------------------------------------------------------------- sweep

@pytest.mark.parametrize("family", ["small", pytest.param("command", marks=pytest.mark.slow)])
def test_a_tiny_pid_sweep_gives_the_table_the_front_and_the_plot(tmp_path, capsys, monkeypatch,
                                                                 family):
    """Two robustness bounds x two along-track gains, PID designed per point (over 16 corners
    and 8 samples of the family by default, the command's 64 and 32 under -m slow), 8 plants
    each (the door task).
    A looser robustness bound gives a larger measured Ms and tighter tracking (the trade-off
    the sweep is for); the front holds exactly the non-dominated points. The tight bound is one
    that binds: with the comfort bounds on both loops the PID pair's measured Ms stays near 1.2
    under any looser bound (measured: 1.23 at a bound of 1.5, 1.19 at 2.1; 1.08 at 1.1, with
    2.2 cm tracking against 1.5 cm)."""
    import functools

    import chairpilot.design.control.pid as pid

    if family == "small":
        monkeypatch.setattr(pid, "design_pids", functools.partial(pid.design_pids,
                                                                  n_corners=16, n_samples=8))
    out, fig = tmp_path / "sweep.json", tmp_path / "pareto.png"
    rc = main(["sweep", "--design", str(TRAINED), "--param", "ms=1.1,2.1", "--param",
               "kx=0.5,1.5", "--plants", "8", "--path", "door", "--out", str(out),
               "--figure", str(fig)])
    assert rc == 0, capsys.readouterr().err
    assert "4 of 4 points" in capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["kind"] == "chairpilot.sweep" and doc["complete"] is True
    rows = doc["rows"]
    assert [(r["ms"], r["kx"]) for r in rows] == [(1.1, 0.5), (1.1, 1.5), (2.1, 0.5),
                                                  (2.1, 1.5)]
    assert all(r["status"] == "ok" and r["mc_plants"] == 8 for r in rows)
    tight, loose = rows[0], rows[2]
    assert tight["robustness_ms"] < loose["robustness_ms"]
    assert tight["robustness_ms"] <= 1.1 * 1.05
    assert loose["tracking_m"] < tight["tracking_m"]
    # the along-track gain changes the tracking, not the drive loops
    assert rows[0]["robustness_ms"] == rows[1]["robustness_ms"]
    assert rows[0]["tracking_m"] != rows[1]["tracking_m"]
    merits = ("tracking_m", "robustness_ms", "comfort_overshoot_pct")
    for r in rows:
        dominated = any(all(o[m] <= r[m] for m in merits) and any(o[m] < r[m] for m in merits)
                        for o in rows if o is not r)
        assert r["pareto"] is (not dominated)
    assert any(r["pareto"] for r in rows)
    assert fig.is_file() and fig.stat().st_size > 1000


@pytest.mark.parametrize("extra, needle", [
    (["--param", "gain=1,2"], "--param"),
    (["--param", "ms=0.5"], "ms"),
    (["--param", "kx=2:1", "--samples", "2"], "LO > HI"),
    (["--param", "kx=0.5:2"], "--samples"),
    (["--param", "kx=1,,2"], "kx"),
    (["--param", "ms=1.6", "--param", "ms=1.8"], "twice"),
    (["--param", "seed=1.5"], "whole number"),
    (["--param", "ms=1.6", "--samples", "0"], "--samples"),
    ([], "--param"),
])
def test_sweep_bad_input_is_one_line_exit_2(tmp_path, capsys, extra, needle):
    out = tmp_path / "sweep.csv"
    rc = main(["sweep", "--design", str(TRAINED), "--plants", "4", "--out", str(out), *extra])
    assert rc == 2
    assert needle in _one_error_line(capsys)
    assert not out.exists()
