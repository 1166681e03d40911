"""Calibration figures and tables (chairpilot.design.calibration.plots)."""

from __future__ import annotations

import pytest

from chairpilot.design.calibration.square import Run, SquareCalibration
from chairpilot.design.calibration.plots import (
    parameter_table,
    parameter_table_markdown,
    square_trajectories_figure,
)
from chairpilot.simulation.bsp import bidirectional_square
from chairpilot.runtime.model import Geometry

NOMINAL = Geometry(0.35, 0.35, 0.55)
TRUE = Geometry(0.3497, 0.3503, 0.53)


@pytest.fixture(scope="module")
def before_after():
    before = bidirectional_square(TRUE, NOMINAL, side=2.0, runs=1)
    cal = SquareCalibration(side=2.0, nominal=NOMINAL).fit(
        [Run(r.direction, r.x, r.y, r.x_odo, r.y_odo) for r in before.runs])
    after = bidirectional_square(TRUE, cal.geometry_, side=2.0, runs=1)
    return before, after, cal


def test_fig3_before_and_after(before_after, tmp_path):
    before, after, _ = before_after
    fig = square_trajectories_figure(before.runs, after.runs, side=2.0, title="Fig. 3")
    a, b = fig.axes
    assert "before" in a.get_title() and "after" in b.get_title()
    assert len(a.lines) == 2 + 2 * 2  # two reference squares, per run a path and an end marker
    fig.savefig(tmp_path / "fig3.png")
    assert (tmp_path / "fig3.png").stat().st_size > 1000


def test_figure_needs_recorded_runs():
    runs = bidirectional_square(TRUE, NOMINAL, side=1.0, runs=1, record=False).runs
    with pytest.raises(ValueError, match="record=True"):
        square_trajectories_figure(runs, side=1.0)


def test_parameter_table(before_after):
    _, _, cal = before_after
    rows = parameter_table(cal, truth=TRUE)
    assert [r["parameter"] for r in rows] == ["D_r [m]", "D_l [m]", "b [m]"]
    assert rows[2]["least_squares"] == cal.geometry_.wheelbase
    assert rows[2]["ls_error"] == pytest.approx(cal.geometry_.wheelbase - 0.53)
    md = parameter_table_markdown(cal, truth=TRUE)
    assert md.count("\n") == 4 and "closed form" in md and "LS error" in md
    assert "truth" not in parameter_table_markdown(cal)
