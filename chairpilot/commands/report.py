"""``chairpilot report``: the main job -- design, calibration, training, experiments, report.

Writes under ``--out`` (default ``reports/latest``): ``index.html`` with its figures and data,
``design.json``, ``runs.csv``, ``calibration.json``, ``metrics.json``, the identification's
excitation logs and identified model (``identify/``) and the driving logs of the calibration from
driving (``drive_logs/``, when the real recordings are absent). For one's own chair,
``--model`` gives its model file and ``--runs`` its measured bidirectional-square runs. See
:func:`chairpilot.api.report` and :func:`chairpilot.design.report.document.build_report`.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from . import add_command

__all__ = ["command"]


def command(args) -> int:
    """Handler of ``chairpilot report [--model M.toml] [--runs R.csv [--side L]] [--out DIR]
    [--quick] [--seed N]``; returns 0."""
    from chairpilot.api import report
    from chairpilot.workflow.artefacts import check_report_inputs

    seed = int(args.seed)
    check_report_inputs(args.out, model=args.model, runs=args.runs, side=args.side, seed=seed)
    t0 = time.monotonic()
    index = report(Path(args.out), seed=seed, quick=bool(args.quick), progress=True,
                   model=args.model, runs=args.runs, side=args.side)
    print(f"report written to {index} in {time.monotonic() - t0:.1f} s", file=sys.stderr)
    print(index)
    return 0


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
