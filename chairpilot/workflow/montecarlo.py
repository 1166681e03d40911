"""The Monte Carlo over the plant family and the design sweep, in chunks on Dask.

The workflow of ``chairpilot montecarlo`` and ``chairpilot sweep`` (their handlers parse the
options, show the progress, write the files and print). The work is in
:mod:`chairpilot.simulation.distributed` (chunks of the one batched engine, seeded per plant)
and :mod:`chairpilot.design.control.sweep` (the points, the design and training of each point,
the Pareto front, the figure), imported when a function runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from chairpilot.runtime.errors import ChairpilotError

__all__ = ["check_figure_path", "check_workers", "MonteCarloSetup", "setup_montecarlo",
           "run_montecarlo", "plants_table", "montecarlo_figure", "figure_values",
           "POINTS_MAX", "sweep_points", "SweepSetup", "setup_sweep", "run_sweep",
           "sweep_output", "pareto_figure"]

_LABELS = {"max_cross_track_m": "max cross-track", "rms_cross_track_m": "rms cross-track",
           "min_door_clearance_m": "min door clearance"}
#: the largest number of points of one sweep (a bound on the work)
POINTS_MAX = 10_000


def check_figure_path(path: str | None) -> None:
    """``--figure`` must name a .png file (its data is written beside it)."""
    if path is not None and Path(path).suffix.lower() != ".png":
        raise ChairpilotError(f"option --figure: {path!r} must be a .png file")


def check_workers(workers: int | None) -> None:
    """``--workers`` is a whole number in [1, 1024]."""
    if workers is not None and not 1 <= workers <= 1024:
        raise ChairpilotError(f"option --workers: {workers} must be a whole number in [1, 1024]")


def figure_values(metrics: dict, done: Any, controller: str) -> dict:
    """``{label: {controller: values}}`` of the plants that ran, for the Monte Carlo figure."""
    return {label: {controller: metrics[k][done]} for k, label in _LABELS.items()
            if k in metrics}


# --------------------------------------------------------------------------- Monte Carlo

@dataclass(frozen=True)
class MonteCarloSetup:
    """A Monte Carlo checked and ready (:func:`setup_montecarlo`): the design, the path's
    trajectory, the spec of the plants and chunks, the scheduler."""

    design: Any
    traj: Any
    spec: Any
    scheduler: Any


def setup_montecarlo(*, design: str, path: str, plants: int, seed: int, corners: int | None,
                     controller: str, chunk: int, scheduler: str, workers: int | None,
                     figure: str | None = None) -> MonteCarloSetup:
    """Check every option (one line naming it), that Dask is there, the design and the path."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.distributed import MonteCarloSpec, parse_scheduler, require_dask
    from chairpilot.simulation.harness import check_controller

    check_figure_path(figure)
    sched = parse_scheduler(scheduler)
    spec = MonteCarloSpec(n_plants=plants, seed=seed, n_corners=corners,
                          controller=controller, chunk=chunk)
    check_workers(workers)
    require_dask()
    d = load_design(design)
    check_controller(d, controller)
    traj = load_path(path, limits=d.limits, wheelbase=d.geometry.wheelbase,
                     footprint=d.footprint)
    return MonteCarloSetup(d, traj, spec, sched)


def run_montecarlo(setup: MonteCarloSetup, *, workers: int | None, design_file: str,
                   path_option: str, progress: Callable[[int, int], None],
                   stop: Callable[[], bool], stopped: Callable[[], str | None]
                   ) -> tuple[Any, dict]:
    """Run the chunks; returns the result and its JSON document (its ``setup`` names
    ``design_file`` and ``path_option``). ``stop()``: end early (the partial result);
    ``stopped()``: why it was stopped (recorded on a partial result)."""
    from chairpilot.simulation.distributed import montecarlo_document
    from chairpilot.simulation.distributed import run_montecarlo as run

    res = run(setup.design, setup.traj, setup.spec, scheduler=setup.scheduler,
              workers=workers, progress=progress, stop=stop)
    why = stopped()
    if why is not None and not res.complete:
        res = replace(res, stopped=why)
    setup_doc = {"design": design_file, "design_sha256": setup.design.sha256,
                 "path": setup.traj.name, "path_option": path_option}
    return res, montecarlo_document(res, setup=setup_doc)


def plants_table(res: Any) -> str:
    """The per-plant metrics as CSV (plant index, one column per metric)."""
    from chairpilot.simulation.distributed import plants_table as table

    return str(table(res))


def montecarlo_figure(res: Any, path: str | Path) -> None:
    """The distributions as the report's Monte Carlo figure (its data beside it)."""
    from chairpilot.design.report.figures import montecarlo_figure as figure

    p = Path(path)
    figure(figure_values(res.metrics, res.done, res.spec.controller), p.parent, name=p.stem,
           n_plants=res.n_done)


# --------------------------------------------------------------------------- sweep

def sweep_points(params: list[str], samples: int | None, seed: int) -> list[dict]:
    """The sweep's points from the ``--param`` options and ``--samples``."""
    from chairpilot.design.control.sweep import grid_points, parse_parameter, sample_points

    parsed: dict = {}
    for text in params:
        name, values = parse_parameter(text)
        if name in parsed:
            raise ChairpilotError(f"option --param: {name} is given twice")
        parsed[name] = values
    if not parsed:
        raise ChairpilotError("option --param: give at least one NAME=V1,V2,... or NAME=LO:HI")
    if samples is not None:
        if not 1 <= samples <= POINTS_MAX:
            raise ChairpilotError(f"option --samples: {samples} must be a whole number in "
                                  f"[1, {POINTS_MAX}]")
        return list(sample_points(parsed, samples, seed=seed))
    points = list(grid_points(parsed))
    if len(points) > POINTS_MAX:
        raise ChairpilotError(f"option --param: the grid has {len(points)} points, more than "
                              f"{POINTS_MAX}")
    return points


@dataclass(frozen=True)
class SweepSetup:
    """A sweep checked and ready (:func:`setup_sweep`)."""

    points: list[dict]
    scheduler: Any
    spec: Any
    design: Any
    traj: Any


def setup_sweep(*, design: str, path: str, params: list[str], samples: int | None, seed: int,
                plants: int, controller: str, chunk: int, scheduler: str,
                workers: int | None, figure: str | None = None) -> SweepSetup:
    """Check every option (one line naming it), that Dask is there, the design and the path."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.distributed import MonteCarloSpec, parse_scheduler, require_dask

    check_figure_path(figure)
    check_workers(workers)
    points = sweep_points(params, samples, seed)
    sched = parse_scheduler(scheduler)
    spec = MonteCarloSpec(n_plants=plants, seed=seed, controller=controller, chunk=chunk)
    require_dask()
    import chairpilot.design.control.sweep  # noqa: F401  (the design stage, before any work)

    d = load_design(design)
    traj = load_path(path, limits=d.limits, wheelbase=d.geometry.wheelbase,
                     footprint=d.footprint)
    return SweepSetup(points, sched, spec, d, traj)


def run_sweep(setup: SweepSetup, *, controller: str, workers: int | None,
              progress: Callable[[int, int, dict], None],
              stop: Callable[[], bool]) -> tuple[list[dict], bool]:
    """Every point through design -> train -> Monte Carlo on one Dask client; returns the rows
    and whether every Monte Carlo was complete."""
    from chairpilot.design.control.sweep import run_sweep as run
    from chairpilot.simulation.distributed import open_client

    with open_client(setup.scheduler, workers=workers) as client:
        rows, complete = run(setup.design.to_dict(), setup.points, controller=controller,
                             traj=setup.traj, mc_spec=setup.spec, client=client,
                             progress=progress, stop=stop)
    return rows, complete


def sweep_output(rows: list[dict], out: str, *, complete: bool, setup: dict) -> Any:
    """What ``--out`` holds: the JSON document (a name ending in ``.json``) or the CSV table
    (text)."""
    from chairpilot.design.control.sweep import sweep_document, table_csv

    if str(out).lower().endswith(".json"):
        return sweep_document(rows, complete=complete, setup=setup)
    return str(table_csv(rows))


def pareto_figure(rows: list[dict], path: str) -> None:
    """The Pareto plot as a PNG (its data beside it)."""
    from chairpilot.design.control.sweep import pareto_figure as figure

    figure(rows, path)
