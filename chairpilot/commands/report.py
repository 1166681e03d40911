"""``chairpilot report``: the main job -- design, calibration, training, experiments, report.

Writes under ``--out`` (default ``reports/latest``): ``index.html`` with its figures and data,
``design.json``, ``runs.csv``, ``calibration.json``, ``metrics.json``, the identification's
excitation logs and identified model (``identify/``) and the driving logs of the calibration from
driving (``drive_logs/``, when the real recordings are absent). For one's own chair,
``--model`` gives its model file and ``--runs`` its measured bidirectional-square runs. See
:func:`chairpilot.design.report.document.build_report`.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

from chairpilot.runtime.errors import ChairpilotError

from . import add_command

__all__ = ["command"]


def command(args) -> int:
    """Handler of ``chairpilot report [--model M.toml] [--runs R.csv [--side L]] [--out DIR]
    [--quick] [--seed N]``; returns 0."""
    from chairpilot.design.report.document import build_report, check_report_dir

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ChairpilotError(f"--out {out}: exists and is not a directory")
    check_report_dir(out)  # new, empty or a previous report: it is replaced whole
    seed = int(args.seed)
    if seed < 0:
        raise ChairpilotError(f"--seed {seed}: must be a non-negative whole number")
    side = args.side
    if side is not None and not (math.isfinite(side) and side > 0):
        raise ChairpilotError(f"--side {side!r}: must be a positive finite number")
    if side is not None and args.runs is None:
        raise ChairpilotError("--side: applies to --runs only (the simulated square is 8 m)")
    _check_inputs(args.model, args.runs)
    t0 = time.monotonic()
    index = build_report(out, seed=seed, quick=bool(args.quick), progress=True,
                         model=args.model, runs=args.runs, side=side)
    print(f"report written to {index} in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    print(index)
    return 0


def _check_inputs(model: str | None, runs: str | None) -> None:
    """Validate the model file and the runs file before the long work starts (one line)."""
    if model is not None:
        from chairpilot.runtime.model import load_model

        load_model(model)
    if runs is not None:
        from chairpilot.design.calibration.square import read_runs_file

        read_runs_file(runs)


def register(sub) -> None:
    s = add_command(sub, "report", command,
                    help="the main job: design, calibrate, train, experiments, report")
    s.add_argument("--model", help="the chair's model file (default: the paper's chair; the "
                   "paper audit applies to it only)")
    s.add_argument("--runs", help="bidirectional-square runs measured on that chair (default: "
                   "a simulated square on a simulated chair whose true geometry differs from "
                   "the nominal one)")
    s.add_argument("--side", type=float, default=None,
                   help="square side of --runs [m] (default: the file's side column, else 8)")
    s.add_argument("--out", default="reports/latest", help="report directory")
    s.add_argument("--quick", action="store_true", help="smaller: fewer Monte Carlo samples, 2 identification experiments of 20 s, "
                   "one group of recordings in the calibration from driving")
    s.add_argument("--seed", type=int, default=0, help="seed of every random choice")
