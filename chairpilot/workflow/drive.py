"""Simulate and run: the chair, the path, the start, the engine, the tracker, the metrics.

The workflow of ``chairpilot simulate`` and ``chairpilot run`` (the handlers in
:mod:`chairpilot.commands.simulate` parse the options and print): :func:`simulate` and
:func:`run` take the command's parsed options (an :class:`argparse.Namespace` with the options
of ``chairpilot simulate --help`` / ``run --help``) and return the run's metrics document. The
work is in :mod:`chairpilot.simulation.harness` (the simulated chairs) and
:mod:`chairpilot.hw_io.device_run` (a device backend, chosen from the backend registry
:mod:`chairpilot.hw_io.backends`).
Only the runtime, hw_io and the simulation are imported -- never the design stage or its
libraries, with one exception the user asks for: ``--engine c`` without ``--c-sources``
generates the C sources through the design stage (casadi).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from chairpilot.hw_io.backends import (backend_names, backend_spec, baud_backends,
                                      device_backends, port_backends, simulated_backends)
from chairpilot.hw_io.device_run import device_run, require_accepted
from chairpilot.hw_io.serial_chair import DEFAULT_BAUDRATE
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.shared_control import DRIVE_MODES, shared_config
from chairpilot.runtime.trajectory import (START_TOLERANCE_M, START_TOLERANCE_RAD, check_start_pose,
                                load_path, parse_start_pose)
from chairpilot.runtime.userinput import input_config_from_file, open_input
from chairpilot.runtime.world import load_world
from chairpilot.simulation.faults import parse_faults
from chairpilot.simulation.harness import (calibrated_geometry, check_controller, physics_chair_for,
                                sim_chair_for, simulate_run, task_failure, task_warning)

__all__ = ["simulate", "run", "outcome", "DEFAULT_BAUDRATE", "DRIVE_MODES",
           "START_TOLERANCE_M", "START_TOLERANCE_RAD", "backend_names", "device_backends",
           "port_backends", "simulated_backends"]

#: a progress callback: (fraction of the path, reference time [s], duration [s])
Progress = Callable[[float, float, float], None]


def outcome(metrics: dict) -> tuple[str | None, str | None]:
    """Why the task failed (None: it succeeded) and, for a success, a fallback the run went on
    through (None: none)."""
    why = task_failure(metrics)
    return why, (task_warning(metrics) if why is None else None)


def simulate(args: Any, *, progress: Progress | None = None) -> dict:
    """``chairpilot simulate``: the loop in lock-step on the simulated (or physics) chair;
    returns the metrics (streamed: no records kept, memory flat, D3)."""
    faults = parse_faults(args.fault or ())
    design, odo, traj = _prepare(args)
    pose = check_start_pose(traj, _start(args))
    chair = _simulated_chair(args, design, pose, seed=args.seed)
    shared = _shared_sim(args, design)
    run = simulate_run(design, traj, controller=args.controller, chair=chair, faults=faults,
                       odometry_geometry=odo, log=args.log, feedforward=_feedforward(args),
                       start=pose, progress=progress, engine=_engine(args, design),
                       tracker_strategy=_tracker(args, design, realtime=False),
                       **shared, keep_records=False)  # D3: metrics streamed, memory flat
    return dict(run.metrics)


def run(args: Any, *, progress: Progress | None = None,
        note: Callable[[str], None] | None = None) -> dict:
    """``chairpilot run``: the loop in real time on the simulated chair or a device backend
    (serial, whill, odrive; configured by ``--model``'s ``[backend.NAME]`` section); returns
    the metrics. ``note``: receives what a backend says when it opens (one line)."""
    design, odo, traj = _prepare(args)
    pose = check_start_pose(traj, _start(args))
    spec = backend_spec(args.backend)
    if args.backend != "sim":  # S16, before any device is opened
        require_accepted(design)
    if not spec.simulated:
        run_one = _device_run(args, design, odo, traj, pose, note=note)
    else:
        if args.port:
            raise ChairpilotError(f"--port is only used with --backend "
                                  f"{'|'.join(port_backends())}")
        if args.baud is not None:
            raise ChairpilotError(f"--baud is only used with --backend "
                                  f"{'|'.join(baud_backends())}")
        if getattr(args, "model", None):
            raise ChairpilotError("--model configures a device backend ([backend.NAME]); "
                                  "the simulated chair takes --plant")
        chair = _simulated_chair(args, design, pose)
        run_one = functools.partial(
            simulate_run, design, traj, controller=args.controller, chair=chair,
            odometry_geometry=odo, log=args.log, realtime=True, feedforward=_feedforward(args),
            start=pose, keep_records=False, **_shared_sim(args, design))
    return dict(run_one(progress=progress, engine=_engine(args, design),
                        tracker_strategy=_tracker(args, design, realtime=True)).metrics)


def _prepare(args):
    design = load_design(args.design)
    check_controller(design, args.controller)
    odo = calibrated_geometry(design, getattr(args, "calibration", None))
    traj = load_path(args.path, limits=design.limits, wheelbase=design.geometry.wheelbase,
                     footprint=design.footprint,
                     clip_speeds=getattr(args, "clip_speeds", False))
    return design, odo, traj


def _start(args) -> tuple[float, float, float] | None:
    """``--start X,Y,THETA`` [m, m, rad], or None (the path's own start pose)."""
    text = getattr(args, "start", None)
    return None if text is None else parse_start_pose(text)


def _feedforward(args) -> bool:
    """``--no-feedforward``: the paper's structure of Fig. 1 (no reference feed-forward)."""
    return not getattr(args, "no_feedforward", False)


def _simulated_chair(args, design, pose, *, seed: int = 0):
    """``--backend sim`` (the linear chair) or ``physics`` (the rigid-body chair in MuJoCo,
    in the world of ``--world``), standing at ``pose``."""
    world = getattr(args, "world", None)
    if getattr(args, "backend", "sim") == "physics":
        return physics_chair_for(design, plant_file=args.plant, world_file=world, seed=seed,
                                 pose=pose)
    return sim_chair_for(design, plant_file=args.plant, seed=seed, pose=pose)


def _device_run(args, design, odo, traj, pose, *, note=None):
    """The run over a device backend of the registry (serial, whill, odrive; their settings
    from ``--model``'s ``[backend.NAME]`` section, ``--baud`` overriding a serial line's)."""
    from chairpilot.hw_io.backend_sections import open_backend
    from chairpilot.runtime.model import load_model

    takes_baud = backend_spec(args.backend).baudrate
    for opt, given in (("--plant", args.plant), ("--world", getattr(args, "world", None)),
                       ("--baud", None if takes_baud else args.baud)):
        if given is not None:
            raise ChairpilotError(f"{opt} cannot be used with --backend {args.backend}"
                                  + ("" if opt == "--baud" else
                                     " (it describes a simulated chair)"))
    model = load_model(getattr(args, "model", None), require_plant=False)
    backend = open_backend(args.backend, model=model, ts=design.ts, geometry=odo,
                           port=args.port, baudrate=args.baud,
                           geometry_source=f"{design.source} geometry")
    said = getattr(backend, "note", None)
    if said and note is not None:
        note(said)
    name = args.port or f"{args.backend} ({model.source})"
    return functools.partial(
        device_run, design, traj, port=name, backend=backend, controller=args.controller,
        odometry_geometry=odo, log=args.log, feedforward=_feedforward(args), start=pose,
        **_shared_device(args, design, backend))


def _input_file(args) -> str | None:
    """The model file whose ``[input]`` maps the joystick: ``--model``, else ``--plant``."""
    return getattr(args, "model", None) or getattr(args, "plant", None)


def _shared_sim(args, design) -> dict:
    """Shared control on the simulated chair: ``--mode``, ``--input``, ``--world`` (the lidar's
    world)."""
    world = load_world(args.world) if args.world else None
    if args.mode == "assist" and world is None:
        raise ChairpilotError("--mode assist needs a range scan: give the simulated chair a "
                              "--world W.toml (its lidar sees the obstacles)")
    if args.mode in ("manual", "assist") and not args.input:
        raise ChairpilotError(f"--mode {args.mode} needs --input (joystick:DEV or csv:FILE)")
    source = None
    if args.input:
        if args.input == "whill":
            raise ChairpilotError("--input whill needs --backend whill")
        source = open_input(args.input, config=input_config_from_file(_input_file(args)))
    if world is None and source is None and args.mode == "auto":
        return {}
    return {"world": world, "mode": args.mode, "user_input": source}


def _shared_device(args, design, backend=None) -> dict:
    """Shared control on a real chair: ``--mode``, ``--input``; the collision monitor needs a
    backend with ``scan()`` (none of the shipped ones has a range sensor)."""
    if args.world:
        raise ChairpilotError(f"--world describes the simulated chair's world; --backend "
                              f"{args.backend} sees the real one")
    if args.mode == "assist":
        raise ChairpilotError(f"--mode assist needs a range scan: --backend {args.backend} "
                              "has none (a backend offers scan(), see the README)")
    if args.mode == "manual" and not args.input:
        raise ChairpilotError("--mode manual needs --input (joystick:DEV, csv:FILE or whill)")
    if not args.input and args.mode == "auto":
        return {}
    cfg = input_config_from_file(_input_file(args))
    if args.input == "whill" and args.backend != "whill":
        raise ChairpilotError("--input whill needs --backend whill")
    if args.input and args.input != "whill":  # a device or file that is not there: now
        getattr(open_input(args.input, config=cfg), "close", lambda: None)()
    spec = args.input
    return {"shared": shared_config(design.limits, mode=args.mode),
            "user_input": (lambda be: open_input(spec, config=cfg, backend=be))
            if spec else None}


def _engine(args, design):
    """``--engine c``: the generated C step (from ``--c-sources`` or generated now, cached);
    None for the Python kernels."""
    sources = getattr(args, "c_sources", None)
    if getattr(args, "engine", "python") != "c":
        if sources:
            raise ChairpilotError("--c-sources is only used with --engine c")
        return None
    if sources:
        from chairpilot.runtime.cengine import load_engine

        return load_engine(sources)
    from chairpilot.design.codegen.drive_step import engine_for  # the design stage generates the sources

    return engine_for(design, args.controller, feedforward=_feedforward(args))


def _tracker(args, design, *, realtime: bool):
    """``--tracker nmpc``: the NMPC strategy (numpy, or the generated C with ``--engine c``);
    None for Kanayama's law. ``realtime``: a solve over its time budget uses Kanayama (run);
    the lock-step simulation measures the solve times only."""
    if getattr(args, "tracker", "kanayama") != "nmpc":
        return None
    from chairpilot.runtime.nmpc import NmpcTracker

    params = design.tracker.nmpc
    if params is None:
        raise ChairpilotError(f"{design.source}: tracker.nmpc: missing (make the design with "
                              "chairpilot design --tracker nmpc)")
    if abs(params.ts - design.ts) > 1e-12:
        raise ChairpilotError(f"{design.source}: tracker.nmpc.ts: {params.ts:g} s is not the "
                              f"design's ts {design.ts:g} s")
    from chairpilot.runtime.nmpc import obstacle_map

    world = getattr(args, "world", None)  # the plan keeps its clearance from the obstacles
    obstacles = obstacle_map(load_world(world)) if world else None
    if getattr(args, "engine", "python") != "c":
        return NmpcTracker(params, enforce_budget=realtime, obstacles=obstacles)
    sources = getattr(args, "nmpc_sources", None)
    if sources:
        from chairpilot.runtime.nmpc_engine import load_nmpc_engine

        engine = load_nmpc_engine(sources, params)
    else:
        from chairpilot.design.codegen.nmpc_step import nmpc_engine_for  # the design stage generates them

        engine = nmpc_engine_for(params)
    return NmpcTracker(params, solve=engine.solve, enforce_budget=realtime, obstacles=obstacles)
