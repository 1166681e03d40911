"""``chairpilot calibrate`` and ``chairpilot bsp``: odometry calibration (bidirectional square).

``calibrate --runs`` fits the odometry geometry to bidirectional-square runs and writes the
calibration artefact (kind ``chairpilot.calibration``); with ``--design`` it also writes the
calibrated geometry into that design artefact (re-sealed, atomically), starting from the
design's own nominal geometry, which the design keeps. ``bsp`` drives the square on the
simulated chair and writes a runs file that records its side and nominal geometry.
"""

from __future__ import annotations

import hashlib
import math
import sys
from datetime import datetime, timezone
from pathlib import Path

from chairpilot.runtime.errors import ChairpilotError

from . import add_command

__all__ = ["command", "command_runs", "command_bsp", "format_comparison"]


def _positive(name: str, v, source: str = "option") -> float:
    if v is None or isinstance(v, bool) or not math.isfinite(v) or v <= 0:
        raise ChairpilotError(f"{source} --{name}: {v!r} must be a positive finite number")
    return float(v)


def _sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def format_comparison(cal) -> str:
    """Fit and closed form side by side (a few lines of text)."""
    g, s, cf, nom = cal.geometry_, cal.std_, cal.closed_form_, cal.nominal
    lines = [f"{'parameter':<14}{'nominal':>12}{'least squares':>16}{'± std':>12}"
             f"{'closed form':>14}{'LS - CF':>12}"]
    for key, label in (("d_right", "d_right [m]"), ("d_left", "d_left [m]"),
                       ("wheelbase", "wheelbase [m]")):
        v = getattr(g, key)
        lines.append(f"{label:<14}{getattr(nom, key):>12.6f}{v:>16.6f}{s[key]:>12.2e}"
                     f"{cf[key]:>14.6f}{v - cf[key]:>12.2e}")
    r = cal.residual_
    c = cal.consistency_
    lof = cal.lack_of_fit_
    lines.append(f"residual: rms {1e3 * r['rms_m']:.2f} mm, max {1e3 * r['max_m']:.2f} mm over "
                 f"{len(cal.runs_)} runs; closed form alpha = {math.degrees(cf['alpha']):+.4f} "
                 f"deg, beta = {math.degrees(cf['beta']):+.4f} deg; consistency z = "
                 f"{c['z']:.2f}; lack of fit chi2 = {lof['chi2']:.2f} (limit {lof['limit']:.1f})")
    return "\n".join(lines)


def command(args) -> int:
    """Handler of ``chairpilot calibrate``: from bidirectional-square runs (``--runs``) or from
    driving logs with ground truth (``--logs``: :func:`command_logs`)."""
    if (args.runs is None) == (args.logs is None):
        raise ChairpilotError("calibrate: give exactly one of --runs runs.csv or --logs LOG.csv")
    if args.logs is not None:
        return command_logs(args)
    return command_runs(args)


def command_runs(args) -> int:
    """``calibrate --runs``: fit, write the calibration and, with ``--design``, the design."""
    from chairpilot.runtime.artefact import dump_artefact, load_design
    from chairpilot.runtime.atomicfile import check_output_path
    from chairpilot.runtime.model import load_model

    from chairpilot.design.calibration.square import (SquareCalibration, check_runs_nominal,
                                    nominal_geometry, read_runs_file, runs_side)

    side = None if args.side is None else _positive("side", args.side)
    straight = None if args.straight is None else _positive("straight", args.straight)
    for path in (args.out, args.design):
        if path:
            check_output_path(path)
    model = load_model(args.model, require_plant=False) if args.model else None
    design = load_design(args.design) if args.design else None
    nominal, nominal_source = nominal_geometry(model, design)
    runs_file = read_runs_file(args.runs)
    side = runs_side(runs_file, side)
    check_runs_nominal(runs_file, nominal, nominal_source=nominal_source)
    cal = SquareCalibration(side=side, nominal=nominal, straight=straight,
                            source=str(args.runs)).fit(runs_file.runs)
    result = dump_artefact(args.out, cal.to_artefact(provenance=_provenance(
        args.runs, model, design, nominal_source)))
    print(f"calibration of {args.runs} (L = {side:g} m, {len(runs_file.runs)} runs; nominal "
          f"geometry of {nominal_source}; mean diameter "
          f"{'fitted from --straight' if straight is not None else 'kept at nominal'}):")
    print(format_comparison(cal))
    print(f"wrote {args.out}")
    if design is not None:
        _write_into_design(args.design, design, cal.geometry_, args.out, result.sha256)
    return 0


def _write_into_design(path, design, geometry, calibration_file, calibration_sha256) -> None:
    """Write the calibrated ``geometry`` into the design at ``path`` (its nominal is kept)."""
    from chairpilot.runtime.artefact import CalibrationLink, dump_artefact

    from chairpilot.design.calibration.square import calibrated_design

    link = CalibrationLink(file=str(calibration_file), sha256=calibration_sha256, time=_now())
    dump_artefact(path, calibrated_design(design, geometry, link))
    print(f"updated the geometry of {path} (its nominal geometry is kept in nominal_geometry)")


def _check_segment(v) -> float:
    if v is None or isinstance(v, bool) or not math.isfinite(v) or not 0 < v <= 1e4:
        raise ChairpilotError(f"option --segment: {v!r} must be a positive number of seconds "
                              "(at most 1e4)")
    return float(v)


def _nominal_for_logs(model_path: str | None, design):
    """The nominal geometry and encoder: the model file's, else the design's, else the paper's.

    With both, their encoders must agree (the calibrated diameters are in the model's ticks).
    """
    from chairpilot.design.calibration.square import design_nominal_geometry
    from chairpilot.design.calibration.driving import _encoder_text, load_log_model

    if model_path is None:
        if design is not None:
            return design_nominal_geometry(design), str(design.source)
        return load_log_model(None), "paper.toml"
    nominal = load_log_model(model_path)
    if design is not None:
        enc = (design.geometry.ticks_per_rev, design.geometry.counter_bits)
        if enc != (nominal.ticks_per_rev, nominal.counter_bits):
            raise ChairpilotError(
                f"{design.source}: geometry.ticks_per_rev = {enc[0]}, counter_bits = {enc[1]}, "
                f"but {model_path} gives {_encoder_text(nominal)}: the calibrated diameters "
                "would not fit this design's encoder")
    return nominal, str(model_path)


def command_logs(args) -> int:
    """``chairpilot calibrate --logs``: fit, hold out, print, write the artefact (and the design).

    The nominal geometry and the encoder come from ``--model``, else from ``--design``'s
    nominal geometry, else from the paper's chair.
    """
    from chairpilot.runtime.artefact import dump_artefact, load_design
    from chairpilot.runtime.version import __version__

    from chairpilot.design.bags import log_sha256, read_drive_logs
    from chairpilot.design.calibration.driving import DriveCalibration, _encoder_text, format_report

    segment = _check_segment(args.segment)
    for option in ("side", "straight"):
        if getattr(args, option, None) is not None:
            raise ChairpilotError(f"option --{option}: belongs to --runs (the square), not to "
                                  "--logs")
    design = load_design(args.design) if args.design else None
    nominal, nominal_source = _nominal_for_logs(args.model, design)
    logs = read_drive_logs(args.logs, topics=args.topics, model=args.model, geometry=nominal)
    names = ", ".join(str(p) for p in args.logs[:3]) + (" ..." if len(args.logs) > 3 else "")
    cal = DriveCalibration(nominal=nominal, segment=segment, source=names).fit(logs)
    cal.cross_validate()
    prov = dict(toolbox_version=__version__, created_utc=_now(),
                logs=[str(p) for p in args.logs], logs_sha256=[log_sha256(p) for p in args.logs],
                nominal_geometry_from=nominal_source)
    if args.model:
        prov.update(model_source=str(args.model), model_sha256=_sha256(args.model))
    result = dump_artefact(args.out, cal.to_artefact(provenance=prov))
    print(f"calibration from {len(logs)} log(s), segments of {segment:g} s (nominal geometry "
          f"of {nominal_source}, {_encoder_text(nominal)}):")
    print(format_report(cal))
    print(f"wrote {args.out}")
    if design is not None:
        _write_into_design(args.design, design, cal.geometry_, args.out, result.sha256)
    return 0


def _provenance(runs, model, design, nominal_source: str) -> dict:
    from chairpilot.runtime.version import __version__

    prov = dict(toolbox_version=__version__, created_utc=_now(), runs_file=str(runs),
                runs_sha256=_sha256(runs), nominal_geometry_from=nominal_source)
    if model is not None:
        prov.update(model_source=model.source, model_sha256=model.sha256)
    elif design is not None:
        prov.update({k: v for k, v in (("model_source", design.provenance.model_source),
                                       ("model_sha256", design.provenance.model_sha256))
                     if v is not None})
    else:
        from chairpilot.runtime.model import load_model

        paper = load_model()
        prov.update(model_source=paper.source, model_sha256=paper.sha256)
    return prov


def command_bsp(args) -> int:
    """Handler of ``chairpilot bsp``: the bidirectional square on the simulated chair (or on
    the physics chair with ``--backend physics``)."""
    from chairpilot.runtime.atomicfile import check_output_path
    from chairpilot.runtime.model import load_model
    from chairpilot.simulation.bsp import (bidirectional_square, check_plan, simulated_true_geometry,
                                write_runs_csv)

    nominal_model = load_model(args.model, require_plant=False)
    nominal = nominal_model.geometry
    physics = getattr(args, "backend", "sim") == "physics"
    if physics:
        if args.noise:
            raise ChairpilotError("option --noise: the physics chair has its own slip and "
                                  "floor; --noise is for --backend sim")
        from chairpilot.simulation.physics.bsp import physical_true_geometry

        true_model = load_model(args.plant) if args.plant else nominal_model
        if true_model.plant is None:
            raise ChairpilotError(f"{true_model.source}: [plant] is needed for the physics "
                                  "chair (its DC gain maps the inputs to the wheels)")
        true = physical_true_geometry(true_model)
    else:
        true = (load_model(args.plant, require_plant=False).geometry if args.plant
                else simulated_true_geometry(nominal))
    side = _positive("side", args.side)
    speed = _positive("speed", args.speed)
    if isinstance(args.runs, bool) or args.runs < 1 or args.runs > 1000:
        raise ChairpilotError(f"option --runs: {args.runs!r} must be in [1, 1000]")
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise ChairpilotError(f"option --noise: {args.noise!r} must be >= 0")
    for line in check_plan(side=side, speed=speed, runs=args.runs, ts=nominal_model.ts,
                           nominal=nominal, v_max=nominal_model.limits.v_max,
                           source=nominal_model.source):
        print(f"chairpilot bsp: warning: {line.removeprefix('bsp: ')}", file=sys.stderr)
    check_output_path(args.out)
    with _progress(2 * args.runs) as bar:
        if physics:
            from chairpilot.simulation.physics.bsp import bidirectional_square_physics

            res = bidirectional_square_physics(true_model, nominal, side=side, speed=speed,
                                               runs=args.runs, ts=nominal_model.ts,
                                               seed=args.seed, progress=bar)
        else:
            res = bidirectional_square(true, nominal, side=side, speed=speed, runs=args.runs,
                                       noise=args.noise, seed=args.seed, ts=nominal_model.ts,
                                       record=False, progress=bar)
    write_runs_csv(args.out, res.runs, side=side, nominal=nominal)
    print(f"bidirectional square {side:g} m at {speed:g} m/s, {args.runs} cw + {args.runs} ccw, "
          + ("on the physics chair" if physics else f"noise {args.noise:g}")
          + f", seed {args.seed}")
    print(f"true geometry  d_right {true.d_right:.6f}  d_left {true.d_left:.6f}  "
          f"wheelbase {true.wheelbase:.6f} m")
    print(f"odometry uses  d_right {nominal.d_right:.6f}  d_left {nominal.d_left:.6f}  "
          f"wheelbase {nominal.wheelbase:.6f} m")
    for r in res.runs:
        print(f"  {r.direction:<4} x {r.x:+.4f} m  y {r.y:+.4f} m   (odometry end "
              f"{1e3 * r.x_odo:+.1f}, {1e3 * r.y_odo:+.1f} mm)")
    print(f"wrote {args.out}")
    return 0


class _progress:
    """A progress bar on stderr while the runs are driven, only when stderr is a terminal;
    called as ``bar(done, total)``."""

    def __init__(self, total: int):
        self._bar = None
        if sys.stderr.isatty():
            from chairpilot.design.progress import Progress

            self._bar = Progress(total, "chairpilot bsp")

    def __enter__(self):
        return self if self._bar is not None else None

    def __exit__(self, *exc) -> bool:
        if self._bar is not None:
            self._bar.__exit__(*exc)
        return False

    def __call__(self, done: int, total: int) -> None:
        self._bar.update(done - self._bar.done, note=f"run {done}/{total}")


def register(sub) -> None:
    s = add_command(sub, "bsp", command_bsp, help="drive the bidirectional square on the "
                    "simulated chair and write a calibration runs file")
    s.add_argument("--plant", help="model file with the chair's TRUE geometry (default: the "
                   "nominal geometry with the paper's deviations of (3.7) from (3.6); for the "
                   "paper's chair exactly (3.7)); with --backend physics the TRUE chair whose "
                   "[wheels] radii and track are the truth (default: --model)")
    s.add_argument("--backend", choices=("sim", "physics"), default="sim", metavar="NAME",
                   help="the chair that drives the squares: sim (wheel-level kinematics) or "
                   "physics (the rigid-body chair in MuJoCo, through its backend)")
    s.add_argument("--model", help="model file with the NOMINAL geometry the odometry uses, "
                   "its ts and v_max (default: the paper's chair)")
    s.add_argument("--side", type=float, default=8.0,
                   help="square side L [m], at least 2 wheelbases")
    s.add_argument("--speed", type=float, default=0.3,
                   help="straight-leg speed [m/s], at most the model's v_max")
    s.add_argument("--runs", type=int, default=5, help="runs per direction")
    s.add_argument("--noise", type=float, default=0.0,
                   help="non-systematic error level (slip, floor); 0 = none, 1 = typical")
    s.add_argument("--seed", type=int, default=0, help="seed of the non-systematic errors")
    s.add_argument("--out", default="build/runs.csv", help="runs CSV to write")

    s = add_command(sub, "calibrate", command,
                    help="fit the odometry geometry to bidirectional-square runs (--runs) or "
                    "to driving logs with ground truth (--logs)")
    s.add_argument("--runs", help="runs CSV: direction,x,y[,x_odo,y_odo][,side,"
                   "d_right_nominal,d_left_nominal,wheelbase_nominal] (or --logs)")
    s.add_argument("--model", help="model file (only [geometry] is needed; default: the "
                   "design's nominal geometry with --design, else the paper's chair)")
    s.add_argument("--side", type=float, default=None,
                   help="square side L [m] (default: the runs file's side column, else 8)")
    s.add_argument("--straight", type=float, default=None,
                   help="measured true length [m] of an odometry-straight run of --side metres "
                   "(makes the mean diameter observable)")
    s.add_argument("--logs", nargs="+", metavar="LOG.csv", help="driving logs with ground "
                   "truth instead of --runs: t,ticks_left,ticks_right,x_gt,y_gt,theta_gt, or "
                   "ROS 2 bags (a directory with metadata.yaml, a .mcap or .db3 file)")
    s.add_argument("--topics", nargs="+", metavar="ROLE=/topic", help="with bags in --logs: "
                   "joint_states=/topic (sensor_msgs/JointState, the wheels named in the "
                   "model's [bag]) ground_truth=/topic (geometry_msgs/PoseStamped or "
                   "nav_msgs/Odometry)")
    s.add_argument("--segment", type=float, default=10.0,
                   help="with --logs: segment length [s]")
    s.add_argument("--design", help="design artefact to update with the calibrated geometry")
    s.add_argument("--out", default="build/calibration.json", help="calibration artefact")
