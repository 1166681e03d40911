"""chairpilot.design.report.log_plots: a run log read, validated, summarised and drawn; docs/log.md covers every
column, flag, state and mode the runtime writes."""

from __future__ import annotations

import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

from chairpilot.cli import main
from chairpilot.design.report.log_plots import (CHORD_SPACING, CHORD_TOLERANCE, REQUIRED_COLUMNS, cross_track,
                              flag_label, load_run_log, log_figure, log_page_html, path_figure,
                              png_bytes, reference_polyline, signals_figure, summarise,
                              write_log_plot)
from chairpilot.runtime import supervisor
from chairpilot.runtime.log import LogError, read_log
from chairpilot.runtime.loop import FAULT_FLAGS, StepRecord
from chairpilot.runtime.metrics import point_to_polyline
from chairpilot.runtime.supervisor import Lifecycle, Mode
from chairpilot.runtime.trajectory import Door
from chairpilot.simulation.harness import TRUTH_FIELDS

ROOT = Path(__file__).resolve().parents[2]
DESIGN = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
DOC = ROOT / "docs" / "log.md"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _simulate(tmp: Path, name: str, *extra: str, path: str | None = None) -> tuple[Path, dict]:
    """A log of `chairpilot simulate --log`, by default on a shortened square (waypoints)."""
    if path is None:
        square = tmp / "short_square.csv"
        square.write_text("x,y\n0,0\n2,0\n2,1.5\n0.5,1.5\n")
        path = str(square)
    log, out = tmp / f"{name}.csv", tmp / f"{name}.json"
    rc = main(["simulate", "--design", str(DESIGN), "--path", path, "--controller", "pid",
               "--log", str(log), "--out", str(out), *extra])
    # a run that a fault stopped failed its task: exit 1 (0 where that rule is not in force),
    # with the log and the metrics written all the same
    assert rc == (0 if not extra else rc) and rc in (0, 1)
    return log, json.loads(out.read_text())


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("logs")
    return {"clean": _simulate(tmp, "clean"),
            "fault": _simulate(tmp, "fault", "--fault", "encoder_nan@3"),
            "door": _simulate(tmp, "door", path="door")}


def _rewrite(src: Path, dst: Path, *, drop=(), edit=None) -> Path:
    """Copy a log, leaving out columns ``drop`` and passing each row dict through ``edit``."""
    with open(src, newline="") as f:
        rows = list(csv.DictReader(f))
    fields = [c for c in rows[0] if c not in drop]
    with open(dst, "w", newline="") as f:
        w = csv.DictWriter(f, fields, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for i, row in enumerate(rows):
            w.writerow(edit(i, row) if edit else row)
    return dst


# --------------------------------------------------------------------------- reading

def test_a_simulated_log_reads_with_its_ground_truth(logs):
    path, metrics = logs["clean"]
    log = load_run_log(path)
    assert log.rows == metrics["steps"] and log.ground_truth
    assert set(REQUIRED_COLUMNS) - {"state", "mode", "flags"} <= set(log.columns)
    assert set(log.state) <= {s.value for s in Lifecycle}
    assert set(log.mode) <= {m.value for m in Mode} | {""}
    assert "running" in set(log.mode) and log.flags.dtype.kind == "i"
    np.testing.assert_array_equal(log.t, read_log(path)["t"])


def test_cross_track_of_the_true_pose_agrees_with_the_metrics(logs):
    path, metrics = logs["clean"]
    log = load_run_log(path)
    ct = cross_track(log)
    assert set(ct) == {"odometry", "true"}
    s = summarise(log)
    # the same distance (to the reference path, ends extended) as the simulate metrics
    assert s.max_cross_track_m == pytest.approx(metrics["max_cross_track_m"], abs=5e-4)
    assert s.rms_cross_track_m == pytest.approx(metrics["rms_cross_track_m"], abs=5e-4)
    assert s.max_cross_track_m == pytest.approx(float(np.nanmax(ct["true"])))
    assert s.max_cross_track_m > 1e-3  # the shortened square has corners: the error is real


def test_the_reference_polyline_is_simplified_within_its_tolerance(logs):
    log = load_run_log(logs["door"][0])
    samples = log.reference_xy()
    poly = reference_polyline(log)
    assert len(poly) < len(samples) / 5  # the loop logs the reference every period
    assert np.array_equal(poly[0], samples[0]) and np.array_equal(poly[-1], samples[-1])
    assert point_to_polyline(samples, poly).max() <= 1.5 * CHORD_TOLERANCE
    assert np.max(np.hypot(*np.diff(poly, axis=0).T)) <= CHORD_SPACING + 0.02


def test_summary_of_a_clean_run(logs):
    s = summarise(load_run_log(logs["clean"][0]))
    assert s.faults == () and s.first_fault_s is None
    assert s.final_state == "inactive" and s.final_mode == ""
    assert "first_zero" in s.flags  # the first command of every run is forced to zero (S1)
    assert s.duration_s == pytest.approx(load_run_log(logs["clean"][0]).t[-1])
    table = dict(s.table())
    assert table["faults seen"] == "none" and table["final state"] == "inactive"
    assert "max cross-track (true pose)" in table and "duration" in table


def test_summary_of_a_fault_names_the_fault_flags(logs):
    path, metrics = logs["fault"]
    log = load_run_log(path)
    s = summarise(log)
    assert s.final_state == metrics["final_state"] == "fault"
    assert "bad_frame" in s.faults and "latched" in s.faults
    assert "first_zero" not in s.faults and "first_zero" in s.flags
    assert s.bad_frames > 0
    first = log.t[np.flatnonzero(log.flags & FAULT_FLAGS)[0]]
    assert s.first_fault_s == first and 3.0 <= first < 3.1


def test_a_real_log_without_ground_truth_uses_the_odometry(logs, tmp_path):
    path = _rewrite(logs["clean"][0], tmp_path / "real.csv", drop=TRUTH_FIELDS)
    log = load_run_log(path)
    assert not log.ground_truth and set(cross_track(log)) == {"odometry"}
    s = summarise(log)
    assert s.max_cross_track_m == s.max_cross_track_odometry_m
    assert dict(s.table())["ground truth"].startswith("no")
    labels = [ln.get_label() for ln in log_figure(log).axes[0].lines]
    assert not any("true" in lb for lb in labels) and any("odometry" in lb for lb in labels)


@pytest.mark.parametrize("case, message", [
    ("missing", "log file not found"),
    ("runs_csv", "not a chairpilot run log"),
    ("no_u1", "missing column u1"),
    ("no_state_flags", "missing columns state, flags"),
    ("header_only", "no rows"),
    ("bad_state", "line 3: column state: 'flying' is not a supervisor state"),
    ("bad_mode", "line 4: column mode: 'cruising'"),
    ("text_in_v", "line 5: column v: 'fast' is not a number"),
    ("bad_flags", "line 2: column flags: -1 is not a set of flag bits"),
    ("ragged", "line 3:"),
    ("binary", "cannot read the log"),
    ("directory", "is a directory"),
])
def test_bad_logs_are_refused_naming_the_file(logs, tmp_path, case, message):
    src = logs["clean"][0]

    def cell(col, value, at):
        return lambda i, row: {**row, col: value} if i == at else row
    p = tmp_path / f"{case}.csv"
    if case == "runs_csv":
        p.write_text("direction,x,y\ncw,0.1,0.2\n")
    elif case == "no_u1":
        _rewrite(src, p, drop=("u1",))
    elif case == "no_state_flags":
        _rewrite(src, p, drop=("state", "flags"))
    elif case == "header_only":
        p.write_text(src.read_text().splitlines()[0] + "\n")
    elif case == "bad_state":
        _rewrite(src, p, edit=cell("state", "flying", 1))
    elif case == "bad_mode":
        _rewrite(src, p, edit=cell("mode", "cruising", 2))
    elif case == "text_in_v":
        blank, text = cell("v", "", 1), cell("v", "fast", 3)  # an empty cell is NaN, no error
        _rewrite(src, p, edit=lambda i, row: text(i, blank(i, row)))
    elif case == "bad_flags":
        _rewrite(src, p, edit=cell("flags", "-1", 0))
    elif case == "ragged":
        lines = src.read_text().splitlines()
        p.write_text("\n".join(lines[:2] + [lines[2] + ",1"] + lines[3:]) + "\n")
    elif case == "binary":
        p.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00garbage")
    elif case == "directory":
        p.mkdir()
    with pytest.raises(LogError) as err:
        load_run_log(p)
    text = str(err.value)
    assert message in text and str(p) in text and "\n" not in text


# --------------------------------------------------------------------------- flags, states

def test_every_supervisor_flag_has_its_name_and_unknown_bits_are_shown():
    flags = {n: getattr(supervisor, n) for n in dir(supervisor) if n.startswith("FLAG_")}
    assert flags  # the supervisor's FLAG_* constants, whatever checks are added
    for name, value in flags.items():
        bit = value.bit_length() - 1
        assert value == 1 << bit
        assert flag_label(bit) == name[len("FLAG_"):].lower()
    assert flag_label(30) == "bit 30"


def test_an_unknown_flag_bit_gets_its_own_row(logs, tmp_path):
    def edit(i, row):
        return {**row, "flags": str(int(row["flags"]) | 1 << 20)} if 40 <= i < 45 else row
    log = load_run_log(_rewrite(logs["clean"][0], tmp_path / "future.csv", edit=edit))
    flags_ax = log_figure(log).axes[-1]
    labels = [t.get_text() for t in flags_ax.get_yticklabels()]
    assert "bit 20 (1048576)" in labels and "first_zero (1024)" in labels
    assert "bit 20" in summarise(log).flags


def test_state_and_mode_step_plot_shows_every_state_and_mode(logs):
    log = load_run_log(logs["fault"][0])
    ax = log_figure(log).axes[-2]
    labels = [t.get_text() for t in ax.get_yticklabels()]
    assert labels == ["unconfigured", "inactive", "active: arming", "active: running",
                      "active: stopping", "active: stopped", "fault"]
    y = ax.lines[0].get_ydata()
    assert y[-1] == labels.index("fault")  # the run ends latched
    running = labels.index("active: running")
    assert np.any(y == running)


# --------------------------------------------------------------------------- figures

def test_the_figure_has_every_panel_with_units_and_a_titled_log_name(logs):
    path, _ = logs["fault"]
    log = load_run_log(path)
    fig = log_figure(log)
    axes = fig.axes
    assert len(axes) == 7
    assert axes[0].get_xlabel() == "x [m]" and axes[0].get_ylabel() == "y [m]"
    ylabels = [ax.get_ylabel() for ax in axes[1:]]
    assert ylabels == ["cross-track [cm]", "v [m/s]", "w [rad/s]", "drive input [input units]",
                       "state / mode", "flags (bit value)"]
    assert axes[-1].get_xlabel() == "t [s]"
    assert path.name in fig.get_suptitle()
    for ax in axes:
        assert ax.get_legend() is not None
    path_labels = [ln.get_label() for ln in axes[0].lines]
    assert {"reference (x_r, y_r)", "odometry (x, y)", "true pose (x_true, y_true)"} <= set(
        path_labels)
    v_labels = {ln.get_label().split(":")[0] for ln in axes[2].lines}
    assert {"v_r", "v_t", "v_c", "v", "v_true"} <= v_labels
    u_labels = {ln.get_label().split(":")[0] for ln in axes[4].lines}
    assert {"u1", "u2", "u_v", "u_w"} <= u_labels
    flag_rows = [t.get_text() for t in axes[-1].get_yticklabels()]
    assert "bad_frame (2)" in flag_rows and "latched (256)" in flag_rows
    assert "frame = 2 (bad)" in flag_rows
    np.testing.assert_allclose(axes[2].lines[3].get_ydata(), log.columns["v"])


def test_door_draws_the_frame_the_footprint_and_the_clearance(logs):
    path, metrics = logs["door"]
    log = load_run_log(path)
    ax = log_figure(log, door=Door()).axes[0]
    labels = [ln.get_label() for ln in ax.lines]
    assert "door frame" in labels and "footprint" in labels
    widths = [ln.get_linewidth() for ln in ax.lines if ln.get_color() == "#d9541e"
              and len(ln.get_xdata()) == 5]
    assert len(widths) > 5 and max(widths) == 1.0  # footprints, the one at the door in bold
    s = summarise(log, door=Door())
    assert s.min_door_clearance_m == pytest.approx(metrics["min_door_clearance_m"], abs=1e-9)
    assert 0.0 < s.min_door_clearance_m < (Door().width - 0.65) / 2
    assert "min door clearance" in dict(s.table())
    assert summarise(log).min_door_clearance_m is None
    assert s.max_cross_track_m == pytest.approx(metrics["max_cross_track_m"], abs=5e-4)


def test_png_and_html_outputs(logs, tmp_path):
    path, _ = logs["clean"]
    log = load_run_log(path)
    png = png_bytes(signals_figure(log))
    assert png.startswith(PNG_MAGIC) and len(png) > 10_000
    assert png_bytes(path_figure(log)).startswith(PNG_MAGIC)
    page = log_page_html(log, summarise(log), [(png, "signals & <more>")])
    assert page.count("data:image/png;base64,") == 1 and "signals &amp; &lt;more&gt;" in page
    assert not re.search(r"(src|href)=\"(?!data:)", page)  # self-contained

    out = write_log_plot(path, tmp_path / "page.html")
    text = (tmp_path / "page.html").read_text()
    assert out.out == str(tmp_path / "page.html")
    assert text.count("data:image/png;base64,") == 2
    for label in ("duration", "max cross-track", "final mode", "faults seen"):
        assert f"<th>{label}" in text
    assert write_log_plot(path, tmp_path / "one.png").out == str(tmp_path / "one.png")
    assert (tmp_path / "one.png").read_bytes().startswith(PNG_MAGIC)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["one.png", "page.html"]


# --------------------------------------------------------------------------- docs/log.md

def _doc_rows() -> dict[str, str]:
    """`name` -> the rest of its table row, for every table row of docs/log.md."""
    rows = {}
    for line in DOC.read_text().splitlines():
        m = re.match(r"\|\s*`([^`]+)`\s*\|(.*)\|\s*$", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def test_docs_describe_every_column_with_a_unit():
    rows = _doc_rows()
    for name in (*StepRecord._fields, *TRUTH_FIELDS):
        assert name in rows, f"docs/log.md does not describe column {name}"
        cells = [c.strip() for c in rows[name].split("|")]
        assert len(cells) >= 2 and cells[0] and cells[1], name  # unit and meaning


def test_docs_give_every_flag_state_and_mode():
    rows = _doc_rows()
    for name in dir(supervisor):
        if name.startswith("FLAG_"):
            value = getattr(supervisor, name)
            assert name in rows, f"docs/log.md does not describe {name}"
            value_cell, name_cell, fault_cell = (c.strip() for c in rows[name].split("|")[:3])
            label = flag_label(value.bit_length() - 1)
            assert value_cell == str(value) and name_cell == f"`{label}`", name
            assert fault_cell == ("fault" if value & FAULT_FLAGS else ""), name
    for value in [s.value for s in Lifecycle] + [m.value for m in Mode]:
        assert value in rows, f"docs/log.md does not list the value {value!r}"
