"""Any chair, measured: design -> train -> simulate on every chair of tests/data/chairs/.

For each chair model file (or the files given): ``chairpilot design``'s export and ``train``'s
work (:func:`chairpilot.design.control.acceptance.train_design`: the network, the PID pair, the tracker designed for
the chair, the S9 gate, the acceptance on the tasks) in memory, then the whole runtime loop on
the simulated nominal chair (:func:`chairpilot.simulation.harness.simulate_run`, the NN) along the square,
the door and an S-route starting at (10, 10). Printed per chair: the tracker gains chosen (and
how, with the heading ladder's factor), the tasks' speed scale chosen for the chair (and the
square's speed), the square's max cross-track and the door's clearance with the NN and the PID
(nominal, and the family's worst from the acceptance), the S-route's max cross-track (NN, PID),
the v- and omega-step overshoot of the NN and the exported PID at 2, 10, 50 and 100 % of v_max
and omega_max (nominal chair; raw / through the motion limiter), the Monte Carlo completion of
the acceptance, whether the design is accepted (or why not), and the CPU time of design +
train with its parts (as benchmarks/bench_training.py --chairs splits them). A chair the training refuses is printed with the one-line reason.

Prints the figures; no assertion. Long (1.5-2.5 min of CPU per chair): run it niced,
``nice -n 5 .venv/bin/python benchmarks/bench_chairs.py [tests/data/chairs/whill_cr.toml ...]``.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

CHAIRS = Path(__file__).resolve().parents[1] / "tests" / "data" / "chairs"


def s_route(limits, wheelbase):
    """An S-shaped waypoint path starting at (10, 10) heading +x (12 m, +-1.5 m)."""
    from chairpilot.runtime.trajectory import waypoint_trajectory

    x = np.arange(0.0, 12.0 + 1e-9, 0.5)
    pts = np.column_stack([10.0 + x, 10.0 + 1.5 * np.sin(2 * np.pi * x / 12.0)])
    return waypoint_trajectory(pts, limits=limits, wheelbase=wheelbase, name="s-route")


def _overshoot(comfort: dict, test: str) -> str:
    """``2%:raw/commanded ...`` of one loop's step sweep (nominal chair)."""
    c = comfort["tests"][test]["by_amplitude"]
    return " ".join(f"{float(a) * 100:g}%:{r['overshoot_raw_pct_nominal']:.1f}/"
                    f"{r['overshoot_commanded_pct_nominal']:.1f}" for a, r in c.items())


def one_chair(path: Path, keep: Path | None = None) -> str:
    """The figures of one chair (a few lines), or the one-line reason it was refused."""
    import sys

    from chairpilot.design.control.acceptance import train_design
    from chairpilot.runtime.errors import ChairpilotError
    from chairpilot.design.derivation.export import build_design
    from chairpilot.runtime.artefact import dump_artefact
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.harness import simulate_run

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_training import _PARTS, _Clock  # the CPU of each part, as that benchmark does

    clock = _Clock(_PARTS)
    t0 = time.process_time()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = load_model(path)
            with tempfile.TemporaryDirectory() as tmp:
                design = dump_artefact(Path(tmp) / "design.json", build_design(model))
                clock.cpu["design export"] = time.process_time() - t0
                doc, res = train_design(design)
                trained = dump_artefact(Path(tmp) / "trained.json", doc)
                if keep is not None:
                    keep.mkdir(parents=True, exist_ok=True)
                    trained = dump_artefact(keep / f"{path.stem}.json", doc)
    except ChairpilotError as exc:
        return f"{path.stem:<18} REFUSED after {time.process_time() - t0:.0f} s CPU: {exc}"
    finally:
        clock.close()
    cpu = time.process_time() - t0
    tr, how = trained.tracker, trained.tracker_design or {}
    acc = trained.acceptance

    def cm(x):
        return "-" if x is None or not math.isfinite(x) else f"{100 * x:.2f}"

    runs = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for task in ("square", "door"):
            traj = load_path(task, limits=trained.limits, wheelbase=trained.geometry.wheelbase,
                             footprint=trained.footprint)
            runs[f"{task}_speed"] = float(np.max(traj.v))
            for ctrl in ("nn", "pid"):
                runs[task, ctrl] = simulate_run(trained, traj, controller=ctrl,
                                                keep_records=False).metrics
        route = s_route(trained.limits, trained.geometry.wheelbase)
        for ctrl in ("nn", "pid"):
            runs["s", ctrl] = simulate_run(trained, route, controller=ctrl,
                                           keep_records=False).metrics
    tasks = []
    for task, key in (("square", "max_cross_track_m"), ("door", "min_door_clearance_m")):
        tasks.append(f"{task} " + ", ".join(
            f"{c.upper()} {cm(runs[task, c].get(key))} / {cm(acc.tasks[f'{task}/{c}'].family_worst)}"
            for c in ("nn", "pid")) + " cm")
    s_fig = ", ".join(f"{c.upper()} {cm(runs['s', c]['max_cross_track_m'])}"
                      + ("" if runs["s", c]["completed"] else " NOT completed")
                      for c in ("nn", "pid"))
    mc = min(t.completed_fraction for t in acc.tasks.values())
    verdict = "accepted" if acc.accepted else f"NOT accepted ({acc.reasons[0]})"
    scale = trained.limits.task_speed_scale or 1.0
    pid_name = f"pid_{trained.pid.method}"
    over = [f"  overshoot raw/commanded % (nominal) {who} {test[-1]}: "
            f"{_overshoot(res['comfort'][name], test)}"
            for who, name in (("NN", "nn"), ("PID", pid_name))
            for test in ("step_v", "step_w")]
    parts = ", ".join(f"{k} {v:.1f}" for k, v in clock.cpu.items())
    return "\n".join([
        f"{path.stem:<18} ts {trained.ts * 1000:.0f} ms | gains {tr.kx:.2f} {tr.ky:.2f} "
        f"{tr.ktheta:.2f} ({how.get('method', '?')}, heading factor "
        f"{how.get('heading_factor', 1.0):g}) | tasks' speed x{scale:.3f} (square "
        f"{runs['square_speed']:.2f} m/s) | {verdict} | MC {100 * mc:.1f} % complete",
        f"  {tasks[0]} | {tasks[1]} (nominal / family worst) | S-route {s_fig} cm",
        *over,
        f"  design + train {cpu:.1f} s CPU ({parts})"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("chairs", nargs="*", type=Path, help="model files (default: every chair of "
                   "tests/data/chairs)")
    p.add_argument("--keep", type=Path, default=None,
                   help="directory to keep each chair's trained design in")
    args = p.parse_args()
    for path in args.chairs or sorted(CHAIRS.glob("*.toml")):
        print(one_chair(path, args.keep), flush=True)


if __name__ == "__main__":
    main()
