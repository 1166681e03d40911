"""``chairpilot simulate`` and ``chairpilot run``: parse, call the harness, write the metrics.

The work is in :mod:`chairpilot.simulation.harness` (the simulated chairs) and
:mod:`chairpilot.hw_io.device_run` (a device backend, chosen from the backend registry
:mod:`chairpilot.hw_io.backends`); these handlers import the runtime, hw_io and the
simulation only -- never the design stage or its libraries, with one exception the user asks for:
``--engine c`` without ``--c-sources`` generates the C sources through the design stage (casadi).

Exit status: 0 when the task succeeded (path completed, no collision with the door frame, no
latched fault); 1 when it ran but failed (one line on stderr says why; the metrics are written
all the same); 2 for bad input or hardware refused at start-up; 70 for an internal error.
A long run shows its progress on stderr when stderr is a terminal.
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time

from chairpilot.hw_io.backends import (backend_names, backend_spec, baud_backends,
                                      device_backends, port_backends, simulated_backends)
from chairpilot.hw_io.device_run import device_run, require_accepted
from chairpilot.hw_io.serial_chair import DEFAULT_BAUDRATE
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.atomicfile import write_json_atomic
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.shared_control import DRIVE_MODES, shared_config
from chairpilot.runtime.termination import handle_termination
from chairpilot.runtime.trajectory import (START_TOLERANCE_M, START_TOLERANCE_RAD, check_start_pose,
                                load_path, parse_start_pose)
from chairpilot.runtime.userinput import input_config_from_file, open_input
from chairpilot.runtime.world import load_world
from chairpilot.simulation.faults import parse_faults
from chairpilot.simulation.harness import (calibrated_geometry, check_controller, physics_chair_for,
                                sim_chair_for, simulate_run, task_failure, task_warning)

from . import add_command

__all__ = ["command_simulate", "command_run", "register"]


def _summary_line(m: dict, out: str) -> str:
    parts = [f"{m.get('path', 'path')} with {m.get('controller', '?')}:",
             "completed" if m.get("completed") else "NOT completed"]
    pre, label = ("odometry_", "odometry: ") if m.get("metrics_source") == "odometry" else ("", "")
    if m.get(f"{pre}max_cross_track_m") is not None:
        parts.append(f"{label}cross-track rms {100 * m[pre + 'rms_cross_track_m']:.2f} cm, "
                     f"max {100 * m[pre + 'max_cross_track_m']:.2f} cm")
    if m.get(f"{pre}final_position_error_m") is not None:
        parts.append(f"final error {100 * m[pre + 'final_position_error_m']:.2f} cm")
    if m.get(f"{pre}min_door_clearance_m") is not None:
        parts.append(f"door clearance {100 * m[pre + 'min_door_clearance_m']:.1f} cm")
    if "collisions" in m:
        clr = m.get("min_obstacle_clearance_m")
        parts.append(f"{m['collisions']} collisions, obstacle clearance "
                     + ("-" if clr is None else f"{100 * clr:.1f} cm")
                     + f", monitor stops {m.get('monitor_stops', 0)}")
    elif m.get("collision"):
        parts.append("collision with the door frame")
    if "fault_time_s" in m:
        det, stop = m.get("fault_detected_s"), m.get("stopped_s")
        parts.append("fault detected after " + ("never" if det is None else f"{_s(det)} s")
                     + ", stopped after " + ("never" if stop is None else f"{_s(stop)} s"))
    return f"{parts[0]} {', '.join(parts[1:])} -> {out}"


def _s(x: float) -> str:
    """Seconds with two decimals, never "-0.00" (a detection in the fault's own period)."""
    return f"{round(x, 2) + 0.0:.2f}"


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


class _TerminalProgress:
    """How far along the path a long run is, on stderr: from 2 s of wall time on, at most
    twice a second, erased at the end."""

    def __init__(self, label: str, stream=None):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.t0 = self.last = time.monotonic()
        self.shown = False

    def __call__(self, fraction: float, ref_time: float, duration: float) -> None:
        now = time.monotonic()
        if now - self.t0 < 2.0 or now - self.last < 0.5:
            return
        self.last, self.shown = now, True
        self._write(f"\r{self.label}: {100 * fraction:5.1f} % of the path "
                    f"({ref_time:.0f} s of {duration:.0f} s)")

    def close(self) -> None:
        if self.shown:
            self._write("\r\033[K")

    def _write(self, text: str) -> None:
        """Progress is cosmetic: a terminal that has gone (SIGHUP) must not end the run."""
        try:
            self.stream.write(text)
            self.stream.flush()
        except OSError:
            self.shown = False


def _progress(label: str) -> _TerminalProgress | None:
    """A progress line for ``label`` when stderr is a terminal, else None (logs stay clean)."""
    isatty = getattr(sys.stderr, "isatty", None)
    return _TerminalProgress(label) if isatty is not None and isatty() else None


def _finish(command: str, metrics: dict, out: str) -> int:
    """Write the metrics, print the summary; 0 when the task succeeded, else 1 with one line on
    stderr saying why."""
    write_json_atomic(out, metrics)
    print(_summary_line(metrics, out))
    why = task_failure(metrics)
    if why is None:
        warning = task_warning(metrics)
        if warning is not None:  # a fallback the run went on through: said, not failed
            print(f"chairpilot {command}: warning: {warning}", file=sys.stderr)
        return 0
    if not metrics.get("terminated"):  # after a signal, its own line and exit status follow
        print(f"chairpilot {command}: failed: {why}", file=sys.stderr)
    return 1


def _feedforward(args) -> bool:
    """``--no-feedforward``: the paper's structure of Fig. 1 (no reference feed-forward)."""
    return not getattr(args, "no_feedforward", False)


def _stops_on_signals(handler):
    """SIGINT, SIGTERM, SIGHUP during the command: the loop stops the chair (controlled stop,
    then deactivate), the log and metrics are written, then the command ends with
    :class:`chairpilot.runtime.termination.Terminated` (exit status 130, 143, 129)."""
    @functools.wraps(handler)
    def handle(args) -> int:
        with handle_termination():
            return handler(args)
    return handle


@_stops_on_signals
def command_simulate(args) -> int:
    """``chairpilot simulate``: see the module docstring."""
    faults = parse_faults(args.fault or ())
    design, odo, traj = _prepare(args)
    pose = check_start_pose(traj, _start(args))
    chair = _simulated_chair(args, design, pose, seed=args.seed)
    shared = _shared_sim(args, design)
    progress = _progress("simulate")
    try:
        run = simulate_run(design, traj, controller=args.controller, chair=chair, faults=faults,
                           odometry_geometry=odo, log=args.log, feedforward=_feedforward(args),
                           start=pose, progress=progress, engine=_engine(args, design),
                           tracker_strategy=_tracker(args, design, realtime=False),
                           **shared, keep_records=False)  # D3: metrics streamed, memory flat
    finally:
        if progress is not None:
            progress.close()
    return _finish("simulate", run.metrics, args.out)


@_stops_on_signals
def command_run(args) -> int:
    """``chairpilot run``: the loop in real time on the simulated chair or a device backend
    (serial, whill, odrive; configured by ``--model``'s ``[backend.NAME]`` section)."""
    design, odo, traj = _prepare(args)
    pose = check_start_pose(traj, _start(args))
    spec = backend_spec(args.backend)
    if args.backend != "sim":  # S16, before any device is opened
        require_accepted(design)
    if not spec.simulated:
        run_one = _device_run(args, design, odo, traj, pose)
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
    progress = _progress("run")
    try:
        metrics = run_one(progress=progress, engine=_engine(args, design),
                          tracker_strategy=_tracker(args, design, realtime=True)).metrics
    finally:
        if progress is not None:
            progress.close()
    return _finish("run", metrics, args.out)


def _simulated_chair(args, design, pose, *, seed: int = 0):
    """``--backend sim`` (the linear chair) or ``physics`` (the rigid-body chair in MuJoCo,
    in the world of ``--world``), standing at ``pose``."""
    world = getattr(args, "world", None)
    if getattr(args, "backend", "sim") == "physics":
        return physics_chair_for(design, plant_file=args.plant, world_file=world, seed=seed,
                                 pose=pose)
    return sim_chair_for(design, plant_file=args.plant, seed=seed, pose=pose)


def _device_run(args, design, odo, traj, pose):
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
    note = getattr(backend, "note", None)
    if note:
        print(f"chairpilot run: note: {note}", file=sys.stderr)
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


def _add_run_options(s) -> None:
    s.add_argument("--design", required=True, help="design artefact (JSON)")
    s.add_argument("--path", required=True, help="square, door, or a waypoint CSV (x,y[,v])")
    s.add_argument("--controller", choices=("nn", "pid"), default="nn",
                   help="drive-level controller")
    s.add_argument("--no-feedforward", action="store_true",
                   help="leave out the design's static reference feed-forward (the paper's "
                   "structure of Fig. 1)")
    s.add_argument("--start", metavar="X,Y,THETA",
                   help="where the chair stands when armed, in the path's frame [m, m, rad] "
                   "(default: the path's start: the first waypoint, heading towards the "
                   f"second); refused when more than {START_TOLERANCE_M:g} m or "
                   f"{math.degrees(START_TOLERANCE_RAD):g} deg from it")
    s.add_argument("--calibration", help="calibration artefact to use for odometry")
    s.add_argument("--clip-speeds", action="store_true",
                   help="limit waypoint speeds (column v) above the design's v_max to v_max, "
                   "with a warning line each (default: refused)")
    s.add_argument("--engine", choices=("python", "c"), default="python",
                   help="where the control step runs: the Python kernels, or the generated C "
                   "(compiled on first use into $XDG_CACHE_HOME/chairpilot; the supervisor "
                   "stays in Python)")
    s.add_argument("--c-sources", metavar="DIR",
                   help="with --engine c: the output of chairpilot codegen for this design and "
                   "controller (default: generate it with the design stage, cached)")
    s.add_argument("--tracker", choices=("kanayama", "nmpc"), default="kanayama",
                   help="path tracker: Kanayama's law, or the NMPC of the design's "
                   "tracker.nmpc (chairpilot design --tracker nmpc), with Kanayama's command "
                   "for any period whose solve fails or is late")
    s.add_argument("--nmpc-sources", metavar="DIR",
                   help="with --tracker nmpc --engine c: the output of chairpilot codegen "
                   "--tracker nmpc (default: generate it with the design stage, cached)")
    s.add_argument("--mode", choices=DRIVE_MODES, default="auto",
                   help="who drives: auto (path following; a joystick deflection pauses it), "
                        "manual (the joystick through the limits) or assist (the joystick "
                        "through the collision monitor)")
    s.add_argument("--input", metavar="SOURCE",
                   help="the user's input: joystick:/dev/input/eventN (evdev; axes from the "
                        "model file's [input]), csv:FILE (t,x,y) or whill (the WHILL's own "
                        "joystick)")
    s.add_argument("--world", metavar="W.toml",
                   help="world file around the simulated chair (floor, ramps, thresholds, "
                        "obstacles, friction patches): its lidar feeds the collision monitor, "
                        "the metrics count collisions; with --backend physics the rigid-body "
                        "world too (default: a flat, empty floor)")
    s.add_argument("--log", help="write a CSV log of every signal per step")
    s.add_argument("--out", default="build/metrics.json", help="metrics JSON")


def register(sub) -> None:
    s = add_command(sub, "simulate", command_simulate,
                    help="run the closed loop on the simulated chair")
    _add_run_options(s)
    s.add_argument("--plant", help="model file of the TRUE chair (plant and geometry)")
    s.add_argument("--fault", action="append", default=[], metavar="NAME@SECONDS",
                   help="inject a fault (repeatable): encoder_dropout, encoder_nan, "
                   "encoder_jump, stuck_wheel, reversed_encoder, overrun, disconnect")
    s.add_argument("--seed", type=_seed, default=0,
                   help="seed of the simulated chair (a non-negative integer)")
    s.add_argument("--backend", choices=simulated_backends(), default="sim",
                   help="the simulated chair: sim (the linear model) or physics (a rigid-body "
                   "chair in MuJoCo; the physics extra)")

    s = add_command(sub, "run", command_run,
                    help="run the loop on a backend (the chair or the simulator)")
    _add_run_options(s)
    s.add_argument("--backend", choices=backend_names(), default="sim", help="chair backend")
    s.add_argument("--port", help=f"serial device (backends {', '.join(port_backends())})")
    s.add_argument("--model", help="model file whose [backend.NAME] section configures the "
                   f"device backend ({', '.join(device_backends())}; default: the section's "
                   "defaults)")
    s.add_argument("--baud", type=_baud, default=None, metavar="BIT/S",
                   help=f"serial line speed (backend serial; default {DEFAULT_BAUDRATE})")
    s.add_argument("--plant", help="model file of the TRUE chair (backends sim, physics)")


def _seed(text: str) -> int:
    """``--seed``: a non-negative integer (the simulated chair's random generator)."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text!r}")
    return value


def _baud(text: str) -> int:
    """``--baud``: a positive integer [bit/s]."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer [bit/s], got {text!r}")
    return value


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
    if getattr(args, "engine", "python") != "c":
        return NmpcTracker(params, enforce_budget=realtime)
    sources = getattr(args, "nmpc_sources", None)
    if sources:
        from chairpilot.runtime.nmpc_engine import load_nmpc_engine

        engine = load_nmpc_engine(sources, params)
    else:
        from chairpilot.design.codegen.nmpc_step import nmpc_engine_for  # the design stage generates them

        engine = nmpc_engine_for(params)
    return NmpcTracker(params, solve=engine.solve, enforce_budget=realtime)
