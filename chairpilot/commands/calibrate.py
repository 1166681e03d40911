"""``chairpilot calibrate`` and ``chairpilot bsp``: odometry calibration (bidirectional square).

``calibrate --runs`` fits the odometry geometry to bidirectional-square runs and writes the
calibration artefact (kind ``chairpilot.calibration``); with ``--design`` it also writes the
calibrated geometry into that design artefact (re-sealed, atomically), starting from the
design's own nominal geometry, which the design keeps. ``bsp`` drives the square on the
simulated chair and writes a runs file that records its side and nominal geometry.
"""

from __future__ import annotations

import math
import sys

from chairpilot.runtime.atomicfile import check_output_path
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.workflow import calibration as workflow

from . import add_command

__all__ = ["command", "command_runs", "command_bsp", "format_comparison"]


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
    from chairpilot.api import load_design, load_model, save

    side = None if args.side is None else workflow.positive("side", args.side)
    straight = None if args.straight is None else workflow.positive("straight", args.straight)
    for path in (args.out, args.design):
        if path:
            check_output_path(path)
    model = load_model(args.model, require_plant=False) if args.model else None
    design = load_design(args.design) if args.design else None
    fit = workflow.fit_square(args.runs, model=model, design=design, side=side,
                              straight=straight)
    result = save(fit.document, args.out)
    print(f"calibration of {args.runs} (L = {fit.side:g} m, {fit.n_runs} runs; nominal "
          f"geometry of {fit.nominal_source}; mean diameter "
          f"{'fitted from --straight' if straight is not None else 'kept at nominal'}):")
    print(format_comparison(fit.fitter))
    print(f"wrote {args.out}")
    if design is not None:
        _write_into_design(args.design, design, fit.fitter.geometry_, args.out, result.sha256)
    return 0


def _write_into_design(path, design, geometry, calibration_file, calibration_sha256) -> None:
    """Write the calibrated ``geometry`` into the design at ``path`` (its nominal is kept)."""
    workflow.write_into_design(path, design, geometry, calibration_file, calibration_sha256)
    print(f"updated the geometry of {path} (its nominal geometry is kept in nominal_geometry)")


def _check_segment(v) -> float:
    if v is None or isinstance(v, bool) or not math.isfinite(v) or not 0 < v <= 1e4:
        raise ChairpilotError(f"option --segment: {v!r} must be a positive number of seconds "
                              "(at most 1e4)")
    return float(v)


def command_logs(args) -> int:
    """``chairpilot calibrate --logs``: fit, hold out, print, write the artefact (and the design).

    The nominal geometry and the encoder come from ``--model``, else from ``--design``'s
    nominal geometry, else from the paper's chair.
    """
    from chairpilot.api import load_design, save

    segment = _check_segment(args.segment)
    for option in ("side", "straight"):
        if getattr(args, option, None) is not None:
            raise ChairpilotError(f"option --{option}: belongs to --runs (the square), not to "
                                  "--logs")
    design = load_design(args.design) if args.design else None
    fit = workflow.fit_logs(args.logs, model=args.model, design=design, segment=segment,
                            topics=args.topics)
    result = save(fit.document, args.out)
    print(f"calibration from {fit.n_logs} log(s), segments of {segment:g} s (nominal geometry "
          f"of {fit.nominal_source}, {workflow.encoder_text(fit.nominal)}):")
    print(workflow.logs_report(fit.fitter))
    print(f"wrote {args.out}")
    if design is not None:
        _write_into_design(args.design, design, fit.fitter.geometry_, args.out, result.sha256)
    return 0


def command_bsp(args) -> int:
    """Handler of ``chairpilot bsp``: the bidirectional square on the simulated chair (or on
    the physics chair with ``--backend physics``)."""
    plan = workflow.plan_square(model=args.model, plant=args.plant,
                                backend=getattr(args, "backend", "sim"), side=args.side,
                                speed=args.speed, runs=args.runs, noise=args.noise,
                                seed=args.seed)
    for line in plan.warnings:
        print(f"chairpilot bsp: warning: {line}", file=sys.stderr)
    check_output_path(args.out)
    with _progress(2 * args.runs) as bar:
        res = workflow.drive_square(plan, args.out, progress=bar)
    side, speed, nominal, true = plan.side, plan.speed, plan.nominal, plan.true_geometry
    print(f"bidirectional square {side:g} m at {speed:g} m/s, {args.runs} cw + {args.runs} ccw, "
          + ("on the physics chair" if plan.physics else f"noise {args.noise:g}")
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

    def __exit__(self, *exc) -> None:
        if self._bar is not None:
            self._bar.__exit__(*exc)

    def __call__(self, done: int, total: int) -> None:
        if self._bar is not None:  # only entered (and called) with a bar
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
