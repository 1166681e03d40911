"""``chairpilot sweep``: a grid or a random sample over named design parameters, each point
through design -> train -> Monte Carlo, a table and a Pareto plot.

The work is in :mod:`chairpilot.workflow.montecarlo`, over :mod:`chairpilot.design.control.sweep`
(the points, the design and training of each point, the Pareto front, the figure) and
:mod:`chairpilot.simulation.distributed` (the Monte Carlo chunks on Dask; one client for the
whole sweep). ``--out`` ending in ``.json`` gives the JSON document, any
other name the CSV table.

Exit status: 0 when every point was evaluated (a point the design or the training refuses is a
row with its reason, not a failure); 1 when a Monte Carlo was partial; 130/143 after
SIGINT/SIGTERM (the rows so far are written first, ``complete: false``); 2 for bad input or a
missing ``dask`` extra.
"""

from __future__ import annotations

import argparse
import sys

from chairpilot.workflow.montecarlo import POINTS_MAX, sweep_points

from . import add_command

__all__ = ["command", "register", "points_of", "POINTS_MAX"]


def points_of(params: list[str], samples: int | None, seed: int) -> list[dict]:
    """The sweep's points from the ``--param`` options and ``--samples``."""
    return sweep_points(params, samples, seed)


def command(args: argparse.Namespace) -> int:
    """Handler of ``chairpilot sweep`` (module docstring)."""
    from chairpilot.design.progress import Progress
    from chairpilot.runtime.atomicfile import write_json_atomic, write_text_atomic
    from chairpilot.runtime.termination import handle_termination
    from chairpilot.workflow import montecarlo as workflow

    setup = workflow.setup_sweep(
        design=args.design, path=args.path, params=args.param or [], samples=args.samples,
        seed=args.seed, plants=args.plants, controller=args.controller, chunk=args.chunk,
        scheduler=args.scheduler, workers=args.workers, figure=args.figure)
    points, sched, traj = setup.points, setup.scheduler, setup.traj
    record = {"design": str(args.design), "design_sha256": setup.design.sha256,
              "path": traj.name, "controller": args.controller, "mc_plants": args.plants,
              "mc_seed": args.seed, "scheduler": sched.label, "params": list(args.param or []),
              "samples": args.samples, "points": len(points)}
    with Progress(len(points), "sweep") as bar, handle_termination() as stop:
        rows, complete = workflow.run_sweep(
            setup, controller=args.controller, workers=args.workers,
            progress=lambda k, n, row: bar.update(1, note=f"point {k}/{n} {row['status']}"),
            stop=lambda: stop.requested)
        output = workflow.sweep_output(rows, args.out, complete=complete, setup=record)
        if isinstance(output, str):
            write_text_atomic(args.out, output)
        else:
            write_json_atomic(args.out, output)
        if args.figure:
            workflow.pareto_figure(rows, args.figure)
    front = [r["point"] for r in rows if r.get("pareto")]
    refused = sum(1 for r in rows if r["status"] == "refused")
    print(f"{len(rows)} of {len(points)} points ({args.controller}, {traj.name}, "
          f"{args.plants} plants each on {sched.label}); {refused} refused; Pareto front: "
          f"points {', '.join(map(str, front)) or 'none'} -> {args.out}")
    if not complete:
        print("chairpilot sweep: NOT complete: a Monte Carlo was partial", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    s = add_command(sub, "sweep", command,
                    help="sweep design parameters: design -> train -> Monte Carlo, Pareto plot")
    s.add_argument("--design", default="build/design.json",
                   help="the design artefact every point starts from")
    s.add_argument("--param", action="append", metavar="NAME=V1,V2|NAME=LO:HI",
                   help="a swept parameter (repeat): ms (robustness bound), kx, ky, ktheta "
                   "(tracker gains), overshoot (comfort bound [%%]), seed (design seed)")
    s.add_argument("--samples", type=int, default=None,
                   help="N random points (seeded by --seed) instead of the grid")
    s.add_argument("--controller", choices=("pid", "nn"), default="pid",
                   help="pid: design the PID pair per point; nn: train the network per point")
    s.add_argument("--path", default="square", help="square, door or a waypoint CSV file")
    s.add_argument("--plants", type=int, default=200, help="Monte Carlo plants per point")
    s.add_argument("--chunk", type=int, default=1000, help="plants per chunk")
    s.add_argument("--scheduler", default="local",
                   help="local (in-process), processes (a local cluster) or tcp://HOST:PORT")
    s.add_argument("--workers", type=int, default=None,
                   help="worker processes of --scheduler processes (default: the CPU count)")
    s.add_argument("--seed", type=int, default=0,
                   help="seed of the Monte Carlo plants (the same for every point) and of "
                   "--samples")
    s.add_argument("--out", default="build/sweep.csv", help="the table (.csv, or .json)")
    s.add_argument("--figure", default=None, help="the Pareto plot as a PNG (data beside it)")
    s.set_defaults(output_options={"out": "file", "figure": "file"})
