"""``chairpilot excite`` and ``chairpilot identify``: where a model file comes from.

``excite`` drives the chair's two inputs open loop with a designed signal (the work is in
:mod:`chairpilot.runtime.excite` and :mod:`chairpilot.runtime.excitation`) and writes one log per experiment into
``--out DIR`` (``excite_01.csv``, ...) and a summary ``excite.json``. It runs on the chair, so
it imports the runtime, hw_io and the simulation only -- never the design stage. The backends
are a table (:data:`EXCITE_BACKENDS`): each is one function that opens the backend for
experiment r and names its clock; the device backends (the registry's) take their settings
from ``--model``'s ``[backend.NAME]`` section.

``identify`` fits the chair's 2x2 model to the logs (:mod:`chairpilot.design.identification.identifier`) and writes a model
file that ``chairpilot design`` accepts as it is; ``--report DIR`` adds figures and an HTML page
(:mod:`chairpilot.design.report.identification`).
"""

from __future__ import annotations

import math
import re
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chairpilot.hw_io.backends import device_backends, port_backends, simulated_backends
from chairpilot.runtime.errors import ChairpilotError

from . import add_command

__all__ = ["EXCITE_BACKENDS", "command_excite", "command_identify", "register"]

@dataclass(frozen=True)
class Opened:
    """One experiment's backend, the clock that paces it, and what the summary records of it
    (the simulated chair's true plant)."""

    backend: Any
    clock: Any
    info: dict


Opener = Callable[[int], Opened]


def _sim_backend(args, base, true) -> Opener:
    """The simulated chair: ``--plant`` (default: the base model), its load varying between
    experiments by ``--load-variation`` (a member of that family per experiment, drawn with
    the seed), with encoder quantisation and ``--noise``: the relative error of each wheel's
    measured increment per period (the encoder sees it, the chair does not)."""
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.model import Uncertainty
    from chairpilot.simulation.family import PlantFamily
    from chairpilot.simulation.sim_chair import SimChair

    spread = float(args.load_variation)
    fam = PlantFamily(true.plant, Uncertainty(spread, spread))
    xs = fam.sample_parameters(int(args.repeats), seed=int(args.seed))

    def open_(r: int) -> Opened:
        plant = fam.plant_at(xs[r]) if spread > 0 else true.plant
        chair = SimChair(plant=plant, geometry=true.geometry, ts=base.ts, limits=true.limits,
                         seed=int(args.seed) + r, slip=float(args.noise))
        info = {"chair": {n: getattr(plant, n).to_dict() for n in ("g11", "g12", "g21", "g22")},
                "geometry": {"d_right": true.geometry.d_right, "d_left": true.geometry.d_left,
                             "wheelbase": true.geometry.wheelbase}}
        return Opened(chair, SimClock(base.ts), info)
    return open_


def _physics_backend(args, base, true) -> Opener:
    """The physics chair (a rigid body in MuJoCo, the physics extra): ``--plant``'s plant (its
    DC gain), physical sections and encoder (default: the base model), in ``--world``."""
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.world import load_world
    from chairpilot.simulation.physics.chair import PhysicsChair

    world = load_world(args.world) if getattr(args, "world", None) else None

    def open_(r: int) -> Opened:
        chair = PhysicsChair.from_model(true, world=world, ts=base.ts, seed=int(args.seed) + r)
        return Opened(chair, SimClock(base.ts), {"world": None if world is None
                                                 else world.source})
    return open_


def _device_backend(args, base, true) -> Opener:
    """A device backend of the registry (serial, whill, odrive) in real time, configured by
    ``--model``'s ``[backend.NAME]`` section (chairpilot.hw_io.backend_sections)."""
    from chairpilot.hw_io.backend_sections import backend_settings, check_backend_geometry, open_backend
    from chairpilot.runtime.clock import RealClock

    backend_settings(base, args.backend)  # a bad section is refused before anything moves
    check_backend_geometry(base, args.backend, base.geometry,
                           geometry_source=f"{base.source} [geometry]", ts=base.ts)

    def open_(r: int) -> Opened:
        chair = open_backend(args.backend, model=base, ts=base.ts, geometry=base.geometry,
                             port=args.port, geometry_source=f"{base.source} [geometry]")
        where = args.port if args.port else f"[backend.{args.backend}] of {base.source}"
        return Opened(chair, RealClock(base.ts), {"port": where})
    return open_


#: backend name -> function(args, base model, true model) -> opener of experiment r
#: (the simulated chairs have their own; every device backend of the registry opens alike)
EXCITE_BACKENDS: dict[str, Callable[..., Opener]] = {
    "sim": _sim_backend, "physics": _physics_backend,
    **{name: _device_backend for name in device_backends()}}
_SIM_ONLY = ("plant", "noise", "load_variation")
_PORT_BACKENDS = port_backends()  # the others take no --port


def _check_backend_options(args) -> None:
    if getattr(args, "world", None) and args.backend != "physics":
        raise ChairpilotError("--world describes the physics world; it needs --backend physics")
    if args.backend != "sim":
        if args.backend in _PORT_BACKENDS and not args.port:
            raise ChairpilotError(f"--backend {args.backend} needs --port DEV (the chair's "
                                  "serial device)")
        for name in _SIM_ONLY:
            if name == "plant" and args.backend == "physics":
                continue  # the physics chair is built from the TRUE model file too
            if getattr(args, name) is not None:
                raise ChairpilotError(f"--{name.replace('_', '-')} describes the simulated "
                                      f"chair; it cannot be used with --backend {args.backend}")
    if args.port and args.backend not in _PORT_BACKENDS:
        raise ChairpilotError(f"--port is only used with --backend "
                              f"{'|'.join(_PORT_BACKENDS)}")
    if args.backend == "sim":
        args.noise = 0.0 if args.noise is None else args.noise
        args.load_variation = 0.05 if args.load_variation is None else args.load_variation
        if not (math.isfinite(args.noise) and 0.0 <= args.noise <= 0.5):
            raise ChairpilotError(f"--noise {args.noise!r}: must be in [0, 0.5] (a fraction "
                                  "of each wheel's increment)")
        if not (math.isfinite(args.load_variation) and 0.0 <= args.load_variation <= 0.5):
            raise ChairpilotError(f"--load-variation {args.load_variation!r}: must be in "
                                  "[0, 0.5]")


class _Progress:
    """One line on stderr, only on a terminal: experiment r/N and the time into its signal."""

    def __init__(self, n: int, duration: float, ts: float, stream=None):
        self.n, self.duration, self.ts = n, duration, ts
        self.stream = stream or sys.stderr
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.r = 0
        self._k = 0
        self._last = 0.0

    def start(self, r: int) -> None:
        self.r, self._k = r, 0

    def __call__(self, rec) -> None:
        if rec.phase != "excite":
            return
        self._k += 1
        now = time.monotonic()
        if self.enabled and now - self._last > 0.1:
            self._last = now
            t = self._k * self.ts
            frac = min(1.0, t / self.duration)
            bar = "#" * int(30 * frac)
            self.stream.write(f"\rexcite {self.r + 1}/{self.n} [{bar:<30}] {t:5.1f}/"
                              f"{self.duration:.1f} s")
            self.stream.flush()

    def end(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


def command_excite(args) -> int:
    """Handler of ``chairpilot excite``: see the module docstring. SIGINT, SIGTERM and SIGHUP
    stop the chair in a controlled way (:mod:`chairpilot.runtime.termination`); the logs so far and the
    summary are kept, and the exit status is 130, 143 or 129."""
    from chairpilot.runtime.termination import Terminated, handle_termination

    try:
        with handle_termination() as stop:
            return _excite(args, lambda: f"interrupted ({stop.name})" if stop.requested
                           else None)
    except Terminated as exc:
        print(f"chairpilot excite: {exc}: the chair was stopped, the logs so far are kept",
              file=sys.stderr)
        return exc.exit_code


def _excite(args, stop_request: Callable[[], str | None]) -> int:
    from chairpilot.runtime.atomicfile import check_output_dir, check_output_path, write_json_atomic
    from chairpilot.runtime.excite import excite_config, plan_excitation, run_excitation
    from chairpilot.runtime.model import load_model

    _check_backend_options(args)
    base = load_model(args.model, require_plant=False)
    true = base
    if args.backend in simulated_backends() and args.plant:
        true = load_model(args.plant)
        base = _encoder_of_plant(base, true, model_given=bool(args.model))
    plan = plan_excitation(base, kind=args.signal, duration=float(args.duration),
                           repeats=args.repeats, seed=args.seed, amplitude=args.amplitude)
    out = check_output_dir(args.out, option="--out")
    own = _previous_output(out, force=bool(getattr(args, "force", False)))
    logs = [check_output_path(out / f"excite_{r + 1:02d}.csv", option="--out")
            for r in range(args.repeats)]
    summary_path = check_output_path(out / "excite.json", option="--out")
    for w in plan.warnings:
        print(f"chairpilot excite: warning: {w}", file=sys.stderr)
    if "plant" in base.defaults_used and args.model:
        print(f"chairpilot excite: warning: {base.source} has no [plant]: the amplitude is "
              "planned with the paper's chair", file=sys.stderr)
    opener = EXCITE_BACKENDS[args.backend](args, base, true)
    config = excite_config(base)
    progress = _Progress(args.repeats, float(args.duration), base.ts)
    pred = plan.prediction
    print(f"{args.signal} on both inputs, amplitude {plan.amplitude[0]:.3g} / "
          f"{plan.amplitude[1]:.3g}" + (f" (set by {plan.chosen_by})" if plan.chosen_by else "")
          + f"; nominal chair: |v| <= {pred.v_peak:.2f} m/s, |w| <= {pred.w_peak:.2f} rad/s, "
          f"within {pred.radius_m:.2f} m of its start", flush=True)
    for p in own:  # --force: the previous excite's own files, and nothing else
        p.unlink()
    out.mkdir(parents=True, exist_ok=True)
    runs: list[dict] = []
    try:
        for r, (signal_r, log) in enumerate(zip(plan.signals, logs)):
            opened = opener(r)
            progress.start(r)
            try:
                res = run_excitation(opened.backend, signal_r, config, clock=opened.clock,
                                     log=log, on_record=progress, stop_request=stop_request)
            finally:
                progress.end()
                close = getattr(opened.backend, "close", None)
                if callable(close):
                    close()
            runs.append(dict(log=log.name, completed=res.completed, reason=res.reason,
                             samples=res.samples, span_s=res.log_span_s,
                             max_radius_m=res.max_radius_m, seed=signal_r.seed, **opened.info))
            print(f"{log}: {res.samples} samples ({res.log_span_s:.1f} s), at most "
                  f"{res.max_radius_m:.2f} m from the start"
                  + ("" if res.completed else f"; ended early: {res.reason}"), flush=True)
            if not res.completed:
                break
    finally:
        write_json_atomic(summary_path, {
            "kind": "chairpilot.excite", "backend": args.backend, "signal": args.signal,
            "amplitude": list(plan.amplitude), "duration_s": float(args.duration),
            "ts": base.ts, "seed": args.seed, "model": base.source,
            "plant": true.source if args.backend in simulated_backends() else None,
            "load_variation": getattr(args, "load_variation", None),
            "noise": getattr(args, "noise", None), "runs": runs})
    if runs and not runs[-1]["completed"] and stop_request() is None:
        print(f"chairpilot excite: experiment {len(runs)} ended early ({runs[-1]['reason']}); "
              "its log holds the part before", file=sys.stderr)
        return 1
    return 0


#: the files an excite writes into its directory (what --force may remove)
_OWN_FILE = re.compile(r"excite_\d{2,}\.csv|excite\.json")


def _previous_output(out: Path, *, force: bool) -> list[Path]:
    """``excite`` writes into an empty or new directory only (SAFETY D6: older logs beside
    the new ones would be mixed by ``identify``); with ``force``, the files of a previous
    excite there (:data:`_OWN_FILE`) are to be removed, and anything else still refuses."""
    if not out.is_dir():
        return []
    entries = sorted(out.iterdir())
    foreign = [p for p in entries if not (_OWN_FILE.fullmatch(p.name) and p.is_file()
                                          and not p.is_symlink())]
    if foreign or (entries and not force):
        first = (foreign or entries)[0]
        more = len(foreign or entries) - 1
        kind = ("a symbolic link" if first.is_symlink() else "a directory" if first.is_dir()
                else "" if first.is_file() else "not a regular file")
        raise ChairpilotError(
            f"--out {out}: is not empty ({first.name}" + (f", {kind}" if kind else "")
            + (f" and {more} more" if more else "")
            + "): excite writes into an empty or new directory, so that identify never mixes "
            + ("older logs with the new ones (use --force to replace a previous excite's "
               "output)" if not foreign else "other files with its logs (--force removes only "
               "excite's own files)"))
    return entries


def _encoder_of_plant(base, true, *, model_given: bool):
    """The nominal model whose odometry reads the simulated chair ``true`` (``--plant``): the
    encoder is the plant's (a ``--model`` that states another is refused), and a plant file
    that states a sampling period must state the model's."""
    from dataclasses import replace

    from chairpilot.runtime.crosscheck import check_same_encoder
    from chairpilot.runtime.errors import MismatchError

    if model_given and "geometry" not in base.defaults_used:
        check_same_encoder(true.geometry, f"{true.source}: [geometry]", base.geometry,
                           f"{base.source} [geometry]",
                           hint="the odometry would read the simulated chair's ticks with "
                                "another chair's encoder")
    elif (base.geometry.ticks_per_rev, base.geometry.counter_bits) != (
            true.geometry.ticks_per_rev, true.geometry.counter_bits):
        base = replace(base, geometry=replace(base.geometry,
                                              ticks_per_rev=true.geometry.ticks_per_rev,
                                              counter_bits=true.geometry.counter_bits))
    if "sampling" not in true.defaults_used and abs(true.ts - base.ts) > 1e-9 * base.ts:
        raise MismatchError(f"{true.source}: [sampling] ts = {true.ts:g} s differs from "
                            f"{base.source}'s ts = {base.ts:g} s: the experiments run at the "
                            "model's period (leave [sampling] out of the plant file)")
    return base


def command_identify(args) -> int:
    """Handler of ``chairpilot identify``: see the module docstring."""
    from chairpilot.runtime.atomicfile import check_output_dir, check_output_path, write_text_atomic
    from chairpilot.runtime.model import load_model

    from chairpilot.design.bags import read_experiments
    from chairpilot.design.identification.identifier import ChairIdentifier, format_summary

    out = check_output_path(args.out, option="--out")
    report = check_output_dir(args.report, option="--report") if args.report else None
    base = load_model(args.model, require_plant=False)
    # without --model the identifier takes ts from the logs (never the paper's)
    ident = ChairIdentifier(order=args.order, base=base if args.model else None)
    read = read_experiments([*args.logs, *(args.validate or ())], topics=args.topics,
                            joints=base.bag, geometry=base.geometry)
    exps, val = read[:len(args.logs)], read[len(args.logs):]
    ident.fit(exps)
    fits = ident.fit_percent(val or exps)
    fits["kind"] = "validation" if val else "estimation"
    text = ident.model_text(validation=fits, out=str(out))
    write_text_atomic(out, text)
    if report is not None:
        from chairpilot.design.report.identification import write_report

        write_report(report, ident, val or exps, fits=fits, model_file=str(out))
    print(format_summary(ident, fits))
    print(f"wrote {out}" + (f" and the report {Path(report) / 'index.html'}" if report else ""))
    return 0


def register(sub) -> None:
    from chairpilot.runtime.excitation import SIGNALS

    s = add_command(sub, "excite", command_excite,
                    help="drive both chair inputs open loop with a designed signal and log the "
                    "response (the data for identify)")
    s.add_argument("--backend", required=True, choices=tuple(EXCITE_BACKENDS),
                   help="chair backend")
    s.add_argument("--port", help="serial device (backends serial, whill)")
    s.add_argument("--plant", default=None,
                   help="model file of the TRUE chair (backends sim, physics; default: --model)")
    s.add_argument("--world", metavar="W.toml",
                   help="backend physics: the world file (default: a flat floor)")
    s.add_argument("--model", help="model file of the nominal chair: odometry geometry, limits, "
                   "sampling, and the plant the amplitude is planned with (default: the "
                   "paper's chair)")
    s.add_argument("--signal", choices=SIGNALS, default="prbs", help="excitation signal")
    s.add_argument("--amplitude", type=float, default=None,
                   help="amplitude of both inputs [input units] (default: up to u_max/3, as "
                   "far as the nominal chair's predicted motion stays within 80 %% of the "
                   "limits)")
    s.add_argument("--duration", type=float, default=60.0, help="length of each experiment [s]")
    s.add_argument("--repeats", type=int, default=4, help="experiments (one log each)")
    s.add_argument("--seed", type=int, default=0,
                   help="seed of the signals (experiment r uses seed + r) and of the simulated "
                   "chairs")
    s.add_argument("--noise", type=float, default=None,
                   help="backend sim: measurement noise, the relative standard deviation of "
                   "each wheel's increment per period (0.01: 1 %%; default 0: quantisation "
                   "only)")
    s.add_argument("--load-variation", type=float, default=None,
                   help="backend sim: gains and time constants of the simulated chair vary by "
                   "up to +- this fraction between experiments (load, floor; default 0.05)")
    s.add_argument("--out", required=True, help="directory for the logs and excite.json: "
                   "new or empty")
    s.add_argument("--force", action="store_true",
                   help="replace a previous excite's output in --out (removes only its "
                   "excite_NN.csv and excite.json; any other file still refuses)")

    s = add_command(sub, "identify", command_identify,
                    help="fit the chair's 2x2 drive model to excite logs and write a model file")
    s.add_argument("--logs", nargs="+", required=True, metavar="LOG.csv",
                   help="estimation logs (t,u1,u2,v,w), or ROS 2 bags (a directory with "
                   "metadata.yaml, a .mcap or .db3 file)")
    s.add_argument("--validate", nargs="+", metavar="LOG.csv",
                   help="validation logs (fit per output is reported on them)")
    s.add_argument("--topics", nargs="+", metavar="ROLE=/topic", help="with bags among the "
                   "logs: joint_states=/topic (sensor_msgs/JointState, the wheels named in the "
                   "model's [bag]; v, w from the model's geometry) cmd=/topic "
                   "(geometry_msgs/Twist: u1 = linear.x, u2 = angular.z)")
    s.add_argument("--model", help="base model file: [sampling], [geometry], [tracker] and "
                   "[limits] of the output, and a start of the fit (default: the paper's chair)")
    s.add_argument("--order", type=int, default=2, help="poles per entry (no finite zeros)")
    s.add_argument("--report", help="directory for the report (figures and index.html)")
    s.add_argument("--out", required=True, help="model file (TOML) to write")
