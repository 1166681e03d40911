"""The excite experiments: the backends, the checks, the plan, the open-loop runs, the summary.

The workflow of ``chairpilot excite`` (the handler in :mod:`chairpilot.commands.identify`
parses the options and prints): :func:`prepare` checks the options (the parsed options of
``chairpilot excite --help``), plans the signals (:mod:`chairpilot.runtime.excite`,
:mod:`chairpilot.runtime.excitation`) and checks every output before anything moves;
:func:`execute` drives the experiments and writes one log each into ``--out DIR``
(``excite_01.csv``, ...) and the summary ``excite.json``. It runs on the chair, so it imports
the runtime, hw_io and the simulation only -- never the design stage. The backends are a table
(:data:`EXCITE_BACKENDS`): each is one function that opens the backend for experiment r and
names its clock; the device backends (the registry's) take their settings from ``--model``'s
``[backend.NAME]`` section.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from chairpilot.hw_io.backends import device_backends, port_backends, simulated_backends
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.excitation import SIGNALS

__all__ = ["EXCITE_BACKENDS", "SIGNALS", "Opened", "sim_opener", "Prepared", "prepare",
           "execute"]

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
    experiments by ``--load-variation``, with ``--noise`` (:func:`sim_opener`)."""
    return sim_opener(base, true, load_variation=float(args.load_variation),
                      repeats=int(args.repeats), seed=int(args.seed), noise=float(args.noise))


def sim_opener(base: Any, true: Any, *, load_variation: float, repeats: int, seed: int,
               noise: float) -> Opener:
    """The simulated chair ``true`` (a model with a plant) at ``base``'s period, its load
    varying between experiments by up to +- ``load_variation`` (a member of that family per
    experiment, drawn with the seed), with encoder quantisation and ``noise``: the relative
    error of each wheel's measured increment per period (the encoder sees it, the chair does
    not). Experiment r's chair has the seed ``seed + r``."""
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.model import Uncertainty
    from chairpilot.simulation.family import PlantFamily
    from chairpilot.simulation.sim_chair import SimChair

    spread = float(load_variation)
    fam = PlantFamily(true.plant, Uncertainty(spread, spread))
    xs = fam.sample_parameters(int(repeats), seed=int(seed))

    def open_(r: int) -> Opened:
        plant = fam.plant_at(xs[r]) if spread > 0 else true.plant
        chair = SimChair(plant=plant, geometry=true.geometry, ts=base.ts, limits=true.limits,
                         seed=int(seed) + r, slip=float(noise))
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


@dataclass(frozen=True)
class Prepared:
    """An excite checked and planned, nothing moved yet (:func:`prepare`).

    Attributes
    ----------
    base, true : ChairModel
        the nominal model (odometry, limits, sampling; the amplitude's plan) and the TRUE
        simulated chair (``--plant``; else ``base``).
    plan : ExcitationPlan
        the signals, their amplitude and the nominal chair's predicted motion.
    out : Path
        the directory of the logs.
    logs : list of Path
        one log per experiment.
    summary : Path
        ``excite.json``.
    remove : list of Path
        a previous excite's own files to remove first (``--force``).
    warnings : tuple of str
        what to tell the user before the chair moves (one line each).
    opener : Opener
        opens the backend of experiment r (a bad backend section is refused in :func:`prepare`).
    config : ExciteConfig
        the supervisor's settings of the open-loop runs.
    """

    base: Any
    true: Any
    plan: Any
    out: Path
    logs: list[Path]
    summary: Path
    remove: list[Path]
    warnings: tuple[str, ...]
    opener: Opener
    config: Any


def prepare(args: Any) -> Prepared:
    """Check the options, plan the signals and check every output (one line on a refusal)."""
    from chairpilot.runtime.atomicfile import check_output_dir, check_output_path
    from chairpilot.runtime.excite import excite_config, plan_excitation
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
    warnings = list(plan.warnings)
    if "plant" in base.defaults_used and args.model:
        warnings.append(f"{base.source} has no [plant]: the amplitude is planned with the "
                        "paper's chair")
    opener = EXCITE_BACKENDS[args.backend](args, base, true)
    return Prepared(base, true, plan, out, logs, summary_path, own, tuple(warnings), opener,
                    excite_config(base))


def execute(args: Any, prepared: Prepared, *, stop: Any = None,
            on_start: Callable[[int], None] | None = None,
            on_record: Callable[[Any], None] | None = None,
            on_end: Callable[[], None] | None = None,
            on_run: Callable[[Path, Any], None] | None = None) -> list[dict]:
    """Drive the experiments one after the other, each under the supervisor, until one ends
    early; once the first experiment has begun (its log exists), write the summary whatever
    happens (the runs so far). A chair that cannot be opened or configured for the first one
    leaves nothing behind (no summary, no directory this call created). Returns the summary's runs.

    ``stop``: the stop request of the runs (S11; a
    :class:`chairpilot.runtime.termination.StopRequest`, default that of the active
    ``handle_termination`` block). ``on_start(r)`` / ``on_end()`` bracket experiment r;
    ``on_record`` sees every period's record (a :class:`chairpilot.runtime.loop.StepRecord`);
    ``on_run(log, result)`` each finished experiment.
    """
    from chairpilot.runtime.excite import run_excitation

    plan = prepared.plan
    opener, config = prepared.opener, prepared.config
    for p in prepared.remove:  # --force: the previous excite's own files, and nothing else
        p.unlink()
    created = not prepared.out.exists()
    prepared.out.mkdir(parents=True, exist_ok=True)
    runs: list[dict] = []
    try:
        for r, (signal_r, log) in enumerate(zip(plan.signals, prepared.logs)):
            opened = opener(r)
            if on_start is not None:
                on_start(r)
            try:
                res = run_excitation(opened.backend, signal_r, config, clock=opened.clock,
                                     log=log, on_record=on_record, stop=stop)
            finally:
                if on_end is not None:
                    on_end()
                close = getattr(opened.backend, "close", None)
                if callable(close):
                    close()
            runs.append(dict(log=log.name, completed=res.completed, reason=res.reason,
                             samples=res.samples, span_s=res.log_span_s,
                             max_radius_m=res.max_radius_m, seed=signal_r.seed, **opened.info))
            if on_run is not None:
                on_run(log, res)
            if not res.completed:
                break
    finally:
        if runs or any(log.exists() for log in prepared.logs):  # an experiment has begun
            _write_summary(args, prepared, runs)
        elif created and not any(prepared.out.iterdir()):
            prepared.out.rmdir()
    return runs


def _write_summary(args: Any, prepared: Prepared, runs: list[dict]) -> None:
    """``excite.json``: the experiments' settings and the runs so far."""
    from chairpilot.runtime.atomicfile import write_json_atomic

    base, true, plan = prepared.base, prepared.true, prepared.plan
    write_json_atomic(prepared.summary, {
        "kind": "chairpilot.excite", "backend": args.backend, "signal": args.signal,
        "amplitude": list(plan.amplitude), "duration_s": float(args.duration),
        "ts": base.ts, "seed": args.seed, "model": base.source,
        "plant": true.source if args.backend in simulated_backends() else None,
        "load_variation": getattr(args, "load_variation", None),
        "noise": getattr(args, "noise", None), "runs": runs})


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
