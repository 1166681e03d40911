"""Checking artefacts and model files, plotting a run log, the report's inputs.

The workflow of ``chairpilot check``, ``chairpilot plot`` and the checks ``chairpilot report``
makes before its long work. Checking loads the runtime and hw_io only; the plot and the report
import the design stage (matplotlib) when they run.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from chairpilot.runtime.errors import ChairpilotError

__all__ = ["check_model_file", "plot_log", "check_report_inputs"]


def check_model_file(path: str | Path) -> tuple[Any, list[str]]:
    """Validate a model file, its ``[backend.NAME]`` sections included; returns the model and
    the names of its backend sections."""
    from chairpilot.hw_io.backend_sections import check_backend_sections
    from chairpilot.runtime.model import load_model

    model = load_model(path, require_plant=False)
    return model, list(check_backend_sections(model))


def plot_log(log: str | Path, out: str | Path | None, *, door: bool = False,
             world: str | Path | None = None) -> Any:
    """A run log as one PNG or a self-contained HTML page (``--door``: the door task's wall
    and the footprint; ``world``: the world file's obstacles); returns the plot's summary."""
    from chairpilot.design.report.log_plots import write_log_plot
    from chairpilot.runtime.trajectory import Door

    w = None
    if world:
        from chairpilot.runtime.world import load_world
        w = load_world(world)
    return write_log_plot(log, out, door=Door() if door else None, world=w)


def check_report_inputs(out: str | Path, *, model: str | None, runs: str | None,
                        side: float | None, seed: int) -> None:
    """Refuse what ``chairpilot report`` would fail on before its long work starts (one line):
    an ``out`` that is not a report directory, a bad seed or side, an invalid model or runs
    file."""
    from chairpilot.design.report.document import check_report_dir

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ChairpilotError(f"--out {out}: exists and is not a directory")
    check_report_dir(out)  # new, empty or a previous report: it is replaced whole
    if seed < 0:
        raise ChairpilotError(f"--seed {seed}: must be a non-negative whole number")
    if side is not None and not (math.isfinite(side) and side > 0):
        raise ChairpilotError(f"--side {side!r}: must be a positive finite number")
    if side is not None and runs is None:
        raise ChairpilotError("--side: applies to --runs only (the simulated square is 8 m)")
    if model is not None:
        from chairpilot.runtime.model import load_model

        load_model(model)
    if runs is not None:
        from chairpilot.design.calibration.square import read_runs_file

        read_runs_file(runs)
