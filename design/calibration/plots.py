"""Figures and tables of the odometry calibration for the design report.

* :func:`square_trajectories_figure` -- the paper's Fig. 3: true trajectories of the
  bidirectional square before calibration (odometry with the nominal geometry) and after
  (odometry with the calibrated geometry).
* :func:`parameter_table` / :func:`parameter_table_markdown` -- nominal, least squares (with
  std), closed form and, when known, the truth.

matplotlib is imported inside the functions (object-oriented API, no pyplot state).
"""

from __future__ import annotations

import math
from typing import Sequence

__all__ = ["square_trajectories_figure", "parameter_table", "parameter_table_markdown"]

_PARAMS = (("d_right", "D_r [m]"), ("d_left", "D_l [m]"), ("wheelbase", "b [m]"))


def square_trajectories_figure(before: Sequence, after: Sequence | None = None, *,
                               side: float, title: str | None = None):
    """Paper Fig. 3: true trajectories of the square runs before and after calibration.

    Parameters
    ----------
    before, after : sequences of :class:`chairpilot.simulation.bsp.BspRun` (recorded with ``record=True``)
        Runs driven with the nominal and with the calibrated odometry; ``after`` may be None.
    side : float
        Square side [m] (the reference square is drawn for both directions).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.figure import Figure

    panels = [("before calibration", before)] + ([("after calibration", after)] if after
                                                  else [])
    fig = Figure(figsize=(5.2 * len(panels), 5.0), layout="constrained")
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    colours = {"cw": "tab:red", "ccw": "tab:blue"}
    for ax, (name, runs) in zip(axes, panels):
        for sign in (-1, 1):
            ax.plot([0, side, side, 0, 0], [0, 0, sign * side, sign * side, 0], color="0.75",
                    lw=1.0, ls="--", zorder=1)
        labelled = set()
        for r in runs:
            if r.trajectory is None:
                raise ValueError("square_trajectories_figure needs runs recorded with "
                                 "record=True")
            label = None if r.direction in labelled else r.direction.upper()
            labelled.add(r.direction)
            ax.plot(r.trajectory[:, 0], r.trajectory[:, 1], color=colours[r.direction],
                    lw=0.8, label=label, zorder=2)
            ax.plot([r.x], [r.y], marker="x", color=colours[r.direction], ms=5, zorder=3)
        err = [math.hypot(r.x - r.x_odo, r.y - r.y_odo) for r in runs]
        ax.set_title(f"{name}: mean return error {1e3 * sum(err) / len(err):.1f} mm")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.grid(True, lw=0.3)
        ax.legend(loc="center")
    if title:
        fig.suptitle(title)
    return fig


def parameter_table(cal, *, truth=None) -> list[dict]:
    """Rows {parameter, nominal, least_squares, std, closed_form[, truth, ls_error,
    cf_error]} [m] from a fitted :class:`chairpilot.design.calibration.square.SquareCalibration`."""
    rows = []
    for key, label in _PARAMS:
        ls = getattr(cal.geometry_, key)
        row = dict(parameter=label, nominal=getattr(cal.nominal, key), least_squares=ls,
                   std=cal.std_[key], closed_form=cal.closed_form_[key])
        if truth is not None:
            t = getattr(truth, key)
            row.update(truth=t, ls_error=ls - t, cf_error=row["closed_form"] - t)
        rows.append(row)
    return rows


def parameter_table_markdown(cal, *, truth=None) -> str:
    """:func:`parameter_table` as a Markdown table (values in metres, errors in mm)."""
    rows = parameter_table(cal, truth=truth)
    head = "| parameter | nominal | least squares | std | closed form |"
    sep = "|---|---|---|---|---|"
    if truth is not None:
        head += " truth | LS error [mm] | CF error [mm] |"
        sep += "---|---|---|"
    lines = [head, sep]
    for r in rows:
        line = (f"| {r['parameter']} | {r['nominal']:.6f} | {r['least_squares']:.6f} | "
                f"{r['std']:.2e} | {r['closed_form']:.6f} |")
        if truth is not None:
            line += (f" {r['truth']:.6f} | {1e3 * r['ls_error']:+.4f} | "
                     f"{1e3 * r['cf_error']:+.4f} |")
        lines.append(line)
    return "\n".join(lines)
