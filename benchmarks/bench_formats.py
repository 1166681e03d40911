"""Robotics formats: reading a ROS 2 bag for calibrate/identify, and the cost of the MCAP run log.

1. A bag of ``--minutes`` of driving at ``--rate`` Hz (sensor_msgs/JointState of the two wheels,
   geometry_msgs/PoseStamped ground truth and geometry_msgs/Twist commands, one of each per
   period), written with rosbags in each storage (MCAP, sqlite3); the time to read it as
   ``calibrate --logs`` does (:func:`chairpilot.design.bags.read_drive_bag`: joint states + ground truth)
   and as ``identify --logs`` does (:func:`chairpilot.design.bags.read_experiment_bag`: joint states +
   commands). Target: a 10-minute bag at 100 Hz in <= 5 s.
2. The cost per period of writing the simulated run's log rows (every column of
   ``simulate --log``) as MCAP (:class:`chairpilot.runtime.mcaplog.McapLog`) and, for comparison, as CSV
   (:class:`chairpilot.runtime.log.CsvLog`), in alternating blocks (machine load affects both alike),
   the closing of the file included. Target: <= 10 us per period for MCAP.

Prints the figures; asserts nothing.

    .venv/bin/python benchmarks/bench_formats.py [--minutes 10] [--rate 100] [--steps 20000]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import statistics
import tempfile
import time
from pathlib import Path

from chairpilot.design.bags import read_drive_bag, read_experiment_bag
from chairpilot.design.calibration.driving import simulate_drive_log
from chairpilot.runtime.log import CsvLog
from chairpilot.runtime.mcaplog import McapLog
from chairpilot.runtime.model import BagJoints, Geometry, load_model

ROOT = Path(__file__).resolve().parents[1]
BLOCK = 2000  # rows per timed block


def _bag_writer():
    """The tests' bag writer (tests/rosbag_logs.py: rosbags, independent of chairpilot.design.bags)."""
    spec = importlib.util.spec_from_file_location("rosbag_logs", ROOT / "tests" / "rosbag_logs.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def write_bag(path: Path, storage: str, minutes: float, rate: float, geometry: Geometry) -> int:
    mod = _bag_writer()
    log = simulate_drive_log(geometry, duration=60.0 * minutes, ts=1.0 / rate, seed=0)
    k = 2.0 * math.pi / geometry.ticks_per_rev
    period = int(round(1e9 / rate))
    with mod.BagWriter(path, storage=storage) as w:
        for i in range(log.t.size):
            ns = mod.EPOCH_NS + i * period
            w.joint_state("/joint_states", ns, ("left_wheel_joint", "right_wheel_joint"),
                          (log.ticks_left[i] * k, log.ticks_right[i] * k))
            w.pose_stamped("/mocap", ns, *log.pose_gt[i])
            w.twist("/cmd_vel", ns + 1000, 0.5, 0.1 * math.sin(1e-9 * ns))
    return int(log.t.size)


def bench_bags(minutes: float, rate: float) -> None:
    geo = load_model().geometry
    joints = BagJoints()
    for storage in ("mcap", "sqlite3"):
        with tempfile.TemporaryDirectory() as d:
            bag = Path(d) / "bag"
            t0 = time.perf_counter()
            n = write_bag(bag, storage, minutes, rate, geo)
            t_write = time.perf_counter() - t0
            c0, t0 = time.process_time(), time.perf_counter()
            log = read_drive_bag(bag, {"joint_states": "/joint_states",
                                       "ground_truth": "/mocap"}, joints=joints, geometry=geo)
            t_cal = (time.process_time() - c0, time.perf_counter() - t0)
            c0, t0 = time.process_time(), time.perf_counter()
            exp = read_experiment_bag(bag, {"joint_states": "/joint_states", "cmd": "/cmd_vel"},
                                      joints=joints, geometry=geo)
            t_id = (time.process_time() - c0, time.perf_counter() - t0)
            size = sum(p.stat().st_size for p in bag.iterdir()) / 1e6
        print(f"bag {storage:<7} {minutes:g} min at {rate:g} Hz: {n} periods x 3 topics, "
              f"{size:.1f} MB (written in {t_write:.1f} s)")
        print(f"  calibrate read (joint states + ground truth): {t_cal[0]:.2f} s CPU "
              f"({t_cal[1]:.2f} s wall; {log.t.size} rows, {int(log.has_gt.sum())} with "
              "ground truth)")
        print(f"  identify read (joint states + commands):      {t_id[0]:.2f} s CPU "
              f"({t_id[1]:.2f} s wall; {exp.n} rows)")
    print("  target: <= 5 s")


def _rows(n: int) -> tuple[tuple, tuple]:
    """``n`` rows with the columns of ``simulate --log`` (values of a simulated door run)."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.simulation.harness import SIMULATED_LOG_FIELDS, simulate_run

    design = load_design(ROOT / "tests" / "data" / "sim" / "design_minimal.json")
    run = simulate_run(design, "door", controller="pid")
    recs = run.result.records
    truth = run.truth
    out = []
    for i in range(n):
        j = i % len(recs)
        q = tuple(float(v) for v in truth[j])
        out.append(tuple(recs[j]) + q + (1000 + i, 2000 + 2 * i) + q[:3])
    return tuple(SIMULATED_LOG_FIELDS), tuple(out)


def bench_log(steps: int) -> None:
    from chairpilot.runtime.trajectory import load_path

    fields, rows = _rows(steps)
    m = load_model()
    door = load_path("door", limits=m.limits, wheelbase=m.geometry.wheelbase)
    costs: dict[str, list[float]] = {"mcap": [], "csv": []}  # CPU time per period [us]
    walls: dict[str, list[float]] = {"mcap": [], "csv": []}  # wall time per period [us]
    with tempfile.TemporaryDirectory() as d:
        for rep in range(3):
            for kind in (("mcap", "csv") if rep % 2 == 0 else ("csv", "mcap")):
                path = Path(d) / f"run.{kind}"
                log = McapLog(path, fields, scene=door) if kind == "mcap" else CsvLog(path,
                                                                                        fields)
                c0, t0 = time.process_time(), time.perf_counter()
                for r in rows:
                    log.write(r)
                log.close()
                costs[kind].append((time.process_time() - c0) / len(rows) * 1e6)
                walls[kind].append((time.perf_counter() - t0) / len(rows) * 1e6)
            size = {k: (Path(d) / f"run.{k}").stat().st_size / len(rows) for k in costs}
    print(f"run log, {len(fields)} columns, {steps} periods (3 runs each, file closed "
          "included; CPU time of this process, wall time in brackets):")
    for kind, c in costs.items():
        print(f"  {kind:<5} {statistics.median(c):6.2f} us per period (runs: "
              f"{', '.join(f'{x:.2f}' for x in c)}; wall {statistics.median(walls[kind]):.2f})"
              f", {size[kind]:.0f} bytes per period")
    print(f"  MCAP / CSV: {statistics.median(costs['mcap']) / statistics.median(costs['csv']):.2f}")
    print("  target: MCAP <= 10 us per period")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--steps", type=int, default=20000)
    args = ap.parse_args()
    bench_log(args.steps)
    bench_bags(args.minutes, args.rate)


if __name__ == "__main__":
    main()
