"""``chairpilot excite`` and ``chairpilot identify``: where a model file comes from.

``excite`` drives the chair's two inputs open loop with a designed signal and writes one log per
experiment into ``--out DIR`` (``excite_01.csv``, ...) and a summary ``excite.json``; the work is
in :mod:`chairpilot.workflow.excitation` (its backends table, the plan, the runs). It runs on the
chair, so it loads the runtime, hw_io and the simulation only -- never the design stage.

``identify`` fits the chair's 2x2 model to the logs and writes a model file that ``chairpilot
design`` accepts as it is; ``--report DIR`` adds figures and an HTML page
(:mod:`chairpilot.workflow.identification`).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from chairpilot.runtime.atomicfile import check_output_dir, check_output_path
from chairpilot.workflow import excitation
from chairpilot.workflow.excitation import EXCITE_BACKENDS, SIGNALS

from . import add_command

__all__ = ["EXCITE_BACKENDS", "command_excite", "command_identify", "register"]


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
        if rec.mode != "running":  # the signal plays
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
            return _excite(args, stop)
    except Terminated as exc:
        print(f"chairpilot excite: {exc}: the chair was stopped, the logs so far are kept",
              file=sys.stderr)
        return exc.exit_code


def _excite(args, stop) -> int:
    prepared = excitation.prepare(args)
    for w in prepared.warnings:
        print(f"chairpilot excite: warning: {w}", file=sys.stderr)
    plan, pred = prepared.plan, prepared.plan.prediction
    progress = _Progress(args.repeats, float(args.duration), prepared.base.ts)
    print(f"{args.signal} on both inputs, amplitude {plan.amplitude[0]:.3g} / "
          f"{plan.amplitude[1]:.3g}" + (f" (set by {plan.chosen_by})" if plan.chosen_by else "")
          + f"; nominal chair: |v| <= {pred.v_peak:.2f} m/s, |w| <= {pred.w_peak:.2f} rad/s, "
          f"within {pred.radius_m:.2f} m of its start", flush=True)

    def done(log: Path, res) -> None:
        print(f"{log}: {res.samples} samples ({res.log_span_s:.1f} s), at most "
              f"{res.max_radius_m:.2f} m from the start"
              + ("" if res.completed else f"; ended early: {res.reason}"), flush=True)

    runs = excitation.execute(args, prepared, stop=stop,
                              on_start=progress.start, on_record=progress,
                              on_end=progress.end, on_run=done)
    if runs and not runs[-1]["completed"] and not stop.requested:
        print(f"chairpilot excite: experiment {len(runs)} ended early ({runs[-1]['reason']}); "
              "its log holds the part before", file=sys.stderr)
        return 1
    return 0


def command_identify(args) -> int:
    """Handler of ``chairpilot identify``: see the module docstring."""
    from chairpilot.workflow.identification import identify_file

    out = check_output_path(args.out, option="--out")
    report = check_output_dir(args.report, option="--report") if args.report else None
    res = identify_file(args.logs, out, validate=args.validate or (), topics=args.topics,
                        model=args.model, order=args.order, report=report)
    print(res.summary)
    print(f"wrote {out}" + (f" and the report {Path(report) / 'index.html'}" if report else ""))
    if args.model is None:
        print(f"chairpilot identify: warning: without --model, {out}'s [geometry], [limits] and "
              "[footprint] are the defaults (the paper's chair): give your chair's model file "
              "with --model", file=sys.stderr)
    return 0


def register(sub) -> None:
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
