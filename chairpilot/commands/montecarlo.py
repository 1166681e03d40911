"""``chairpilot montecarlo``: the Monte Carlo over the plant family in chunks on Dask.

The work is in :mod:`chairpilot.workflow.montecarlo` (over :mod:`chairpilot.simulation.distributed`:
chunks of the one batched engine, seeded per plant); this handler has it load the design and the
path and run, writes the JSON document (how it ran, the summary, the distributions), with
``--plants-csv`` the per-plant metrics, and with ``--figure`` the distributions as the report's
Monte Carlo figure (which also writes the data beside it).
A progress bar shows on a terminal.

Exit status: 0 when every plant ran; 1 when the run is partial (a chunk failed, a worker was
lost: the document is written with ``complete: false``); 130/143 after SIGINT/SIGTERM (the
partial document is written first); 2 for bad input or a missing ``dask`` extra.
"""

from __future__ import annotations

import argparse
import sys

from chairpilot.workflow.montecarlo import check_figure_path, check_workers, figure_values

from . import add_command

__all__ = ["command", "register", "figure_values", "summary_line", "check_figure_path",
           "check_workers"]


def summary_line(doc: dict, out: str) -> str:
    """One line: what ran where, the completed fraction and the cross-track distribution."""
    c, s, sch = doc["counts"], doc["summary"], doc["scheduler"]
    setup = doc["setup"]
    head = (f"{c['plants_done']} of {c['plants_requested']} plants ({setup['controller']}, "
            f"{setup['path']}) on {sch['name']} ({sch['workers']} worker"
            f"{'s' if sch['workers'] != 1 else ''}) in {doc['timing']['wall_s']:.1f} s")
    parts = [head]
    if "completed_fraction" in s:
        parts.append(f"completed {100 * s['completed_fraction']:.1f} %")
    ct = s.get("max_cross_track_m")
    if ct and ct["median"] is not None:
        parts.append(f"max cross-track median {100 * ct['median']:.2f} cm, p95 "
                     f"{100 * ct['p95']:.2f} cm, max {100 * ct['max']:.2f} cm")
    return ", ".join(parts) + f" -> {out}"


def command(args: argparse.Namespace) -> int:
    """Handler of ``chairpilot montecarlo`` (module docstring)."""
    from chairpilot.design.progress import Progress
    from chairpilot.runtime.atomicfile import write_json_atomic, write_text_atomic
    from chairpilot.runtime.termination import handle_termination
    from chairpilot.workflow import montecarlo as workflow

    setup = workflow.setup_montecarlo(
        design=args.design, path=args.path, plants=args.plants, seed=args.seed,
        corners=args.corners, controller=args.controller, chunk=args.chunk,
        scheduler=args.scheduler, workers=args.workers, figure=args.figure)
    n_plants = setup.spec.n_plants
    # the progress bar outermost: after a signal it sees the Terminated and prints no "done"
    with Progress(n_plants, "montecarlo") as bar, handle_termination() as stop:
        def progress(done: int, total: int) -> None:
            bar.update(done - bar.done, note=f"{done}/{total} plants")

        res, doc = workflow.run_montecarlo(
            setup, workers=args.workers, design_file=str(args.design), path_option=args.path,
            progress=progress, stop=lambda: stop.requested,
            stopped=lambda: f"interrupted ({stop.name})" if stop.requested else None)
        write_json_atomic(args.out, doc)
        if args.plants_csv:
            write_text_atomic(args.plants_csv, workflow.plants_table(res))
        if args.figure and res.n_done:
            workflow.montecarlo_figure(res, args.figure)
    print(summary_line(doc, str(args.out)))
    if not res.complete:
        print(f"chairpilot montecarlo: NOT complete: {res.n_done} of {n_plants} plants "
              f"ran ({res.stopped})", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    s = add_command(sub, "montecarlo", command,
                    help="Monte Carlo over the plant family on Dask (chunked, seeded per plant)")
    s.add_argument("--design", default="build/design.json", help="trained design artefact")
    s.add_argument("--path", default="square", help="square, door or a waypoint CSV file")
    s.add_argument("--plants", type=int, default=1000, help="plants of the family")
    s.add_argument("--corners", type=int, default=None,
                   help="plants 0..N-1 are random corners of the family (default: a fifth)")
    s.add_argument("--controller", choices=("nn", "pid"), default="nn", help="drive controller")
    s.add_argument("--scheduler", default="local",
                   help="local (in-process), processes (a local cluster) or tcp://HOST:PORT")
    s.add_argument("--workers", type=int, default=None,
                   help="worker processes of --scheduler processes (default: the CPU count)")
    s.add_argument("--chunk", type=int, default=1000, help="plants per chunk")
    s.add_argument("--seed", type=int, default=0, help="seed; plant i from (seed, i)")
    s.add_argument("--out", default="build/montecarlo.json", help="JSON document to write")
    s.add_argument("--figure", default=None,
                   help="distributions as a PNG figure (its data beside it)")
    s.add_argument("--plants-csv", default=None,
                   help="the per-plant metrics as CSV (plant index, one column per metric)")
    s.set_defaults(output_options={"out": "file", "figure": "file", "plants_csv": "file"})
