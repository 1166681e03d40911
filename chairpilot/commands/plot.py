"""``chairpilot plot LOG.csv [--out FILE.png|FILE.html] [--door] [--world W.toml]``: a run log
as figures.

The work is in :func:`chairpilot.workflow.artefacts.plot_log` (matplotlib, imported when the
command runs).
"""

from __future__ import annotations

import argparse
import sys

from . import add_command

__all__ = ["command", "register"]


def command(args: argparse.Namespace) -> int:
    """Plot the log; print one line with the summary and the file written."""
    from chairpilot.workflow.artefacts import plot_log

    summary = plot_log(args.log, args.out, door=bool(args.door), world=args.world)
    if summary.cut_line is not None:  # a killed run's log: drawn up to its last whole row
        print(f"chairpilot plot: warning: {args.log}: {summary.cut_text()}", file=sys.stderr)
    print(f"{args.log}: {summary.line()} -> {summary.out}")
    return 0


def register(sub) -> None:
    s = add_command(sub, "plot", command,
                    help="plot a run log (the CSV of simulate/run --log) as PNG or HTML",
                    description="Plot a run log: the path against the reference, cross-track "
                    "error, v and w against their targets, the drive inputs, the supervisor's "
                    "state, mode and flags. Columns: docs/log.md.")
    s.add_argument("log", metavar="LOG.csv", help="run log written by simulate/run --log")
    s.add_argument("--out", metavar="FILE.png|FILE.html",
                   help="one PNG with stacked panels, or a self-contained HTML page with a "
                   "summary table (default: LOG with .png)")
    # the positional LOG is read, not written: only --out is an output (checked before the work)
    s.set_defaults(output_options={"out": "file"})
    s.add_argument("--door", action="store_true",
                   help="draw the door task's wall and the chair's footprint (the log does not "
                   "record which path was driven)")
    s.add_argument("--world", metavar="W.toml",
                   help="draw the world's obstacles and, where the collision monitor stopped "
                   "the chair, its footprint, the stop zone and the scan there")
