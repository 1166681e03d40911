"""``chairpilot montecarlo``: the Monte Carlo over the plant family in chunks on Dask.

The work is in :mod:`chairpilot.simulation.distributed` (chunks of the one batched engine, seeded per
plant); this handler loads the design and the path, runs it, writes the JSON document (how it
ran, the summary, the distributions), with ``--plants-csv`` the per-plant metrics, and with
``--figure`` the distributions as the report's Monte Carlo figure
(:func:`chairpilot.design.report.figures.montecarlo_figure`, which also writes the data beside it).
A progress bar shows on a terminal.

Exit status: 0 when every plant ran; 1 when the run is partial (a chunk failed, a worker was
lost: the document is written with ``complete: false``); 130/143 after SIGINT/SIGTERM (the
partial document is written first); 2 for bad input or a missing ``dask`` extra.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from chairpilot.runtime.errors import ChairpilotError

from . import add_command

__all__ = ["command", "register", "figure_values", "summary_line", "check_figure_path",
           "check_workers"]

_LABELS = {"max_cross_track_m": "max cross-track", "rms_cross_track_m": "rms cross-track",
           "min_door_clearance_m": "min door clearance"}


def check_figure_path(path: str | None) -> None:
    """``--figure`` must name a .png file (its data is written beside it)."""
    if path is not None and Path(path).suffix.lower() != ".png":
        raise ChairpilotError(f"option --figure: {path!r} must be a .png file")


def figure_values(metrics: dict, done, controller: str) -> dict:
    """``{label: {controller: values}}`` of the plants that ran, for the Monte Carlo figure."""
    return {label: {controller: metrics[k][done]} for k, label in _LABELS.items()
            if k in metrics}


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
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.atomicfile import write_json_atomic, write_text_atomic
    from chairpilot.runtime.termination import handle_termination
    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.distributed import (MonteCarloSpec, montecarlo_document, parse_scheduler,
                                        plants_table, require_dask, run_montecarlo)
    from chairpilot.simulation.harness import check_controller

    check_figure_path(args.figure)
    sched = parse_scheduler(args.scheduler)
    spec = MonteCarloSpec(n_plants=args.plants, seed=args.seed, n_corners=args.corners,
                          controller=args.controller, chunk=args.chunk)
    check_workers(args.workers)
    require_dask()
    design = load_design(args.design)
    check_controller(design, args.controller)
    traj = load_path(args.path, limits=design.limits, wheelbase=design.geometry.wheelbase,
                     footprint=design.footprint)
    from chairpilot.design.progress import Progress

    # the progress bar outermost: after a signal it sees the Terminated and prints no "done"
    with Progress(spec.n_plants, "montecarlo") as bar, handle_termination() as stop:
        def progress(done: int, total: int) -> None:
            bar.update(done - bar.done, note=f"{done}/{total} plants")

        res = run_montecarlo(design, traj, spec, scheduler=sched, workers=args.workers,
                             progress=progress, stop=lambda: stop.requested)
        if stop.requested and not res.complete:
            res = replace(res, stopped=f"interrupted ({stop.name})")
        doc = montecarlo_document(res, setup={"design": str(args.design),
                                              "design_sha256": design.sha256,
                                              "path": traj.name, "path_option": args.path})
        write_json_atomic(args.out, doc)
        if args.plants_csv:
            write_text_atomic(args.plants_csv, plants_table(res))
        if args.figure and res.n_done:
            _figure(res, args.figure)
    print(summary_line(doc, str(args.out)))
    if not res.complete:
        print(f"chairpilot montecarlo: NOT complete: {res.n_done} of {spec.n_plants} plants "
              f"ran ({res.stopped})", file=sys.stderr)
        return 1
    return 0


def check_workers(workers: int | None) -> None:
    """``--workers`` is a whole number in [1, 1024]."""
    if workers is not None and not 1 <= workers <= 1024:
        raise ChairpilotError(f"option --workers: {workers} must be a whole number in [1, 1024]")


def _figure(res, path: str) -> None:
    from chairpilot.design.report.figures import montecarlo_figure

    p = Path(path)
    montecarlo_figure(figure_values(res.metrics, res.done, res.spec.controller), p.parent,
                      name=p.stem, n_plants=res.n_done)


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
