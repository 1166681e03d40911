"""``chairpilot simulate`` and ``chairpilot run``: parse, call the workflow, write the metrics.

The work is in :mod:`chairpilot.workflow.drive` (the chair, the path, the engine, the tracker;
the loop of :mod:`chairpilot.simulation.harness`, a device backend of the registry
:mod:`chairpilot.hw_io.backends`); these handlers load the runtime, hw_io and the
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

from chairpilot.runtime.atomicfile import write_json_atomic
from chairpilot.runtime.termination import handle_termination
from chairpilot.workflow import drive
from chairpilot.workflow.drive import (DEFAULT_BAUDRATE, DRIVE_MODES, START_TOLERANCE_M,
                                       START_TOLERANCE_RAD, backend_names, device_backends,
                                       port_backends, simulated_backends)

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
    why, warning = drive.outcome(metrics)
    if why is None:
        if warning is not None:  # a fallback the run went on through: said, not failed
            print(f"chairpilot {command}: warning: {warning}", file=sys.stderr)
        return 0
    if not metrics.get("terminated"):  # after a signal, its own line and exit status follow
        print(f"chairpilot {command}: failed: {why}", file=sys.stderr)
    return 1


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
    progress = _progress("simulate")
    try:
        metrics = drive.simulate(args, progress=progress)
    finally:
        if progress is not None:
            progress.close()
    return _finish("simulate", metrics, args.out)


@_stops_on_signals
def command_run(args) -> int:
    """``chairpilot run``: the loop in real time on the simulated chair or a device backend
    (serial, whill, odrive; configured by ``--model``'s ``[backend.NAME]`` section)."""
    progress = _progress("run")
    try:
        metrics = drive.run(args, progress=progress, note=_note)
    finally:
        if progress is not None:
            progress.close()
    return _finish("run", metrics, args.out)


def _note(text: str) -> None:
    print(f"chairpilot run: note: {text}", file=sys.stderr)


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
