"""Robotics formats: reading a ROS 2 bag for calibrate/identify, and the cost of the MCAP run log.

1. A bag of ``--minutes`` of driving at ``--rate`` Hz (sensor_msgs/JointState of the two wheels,
   geometry_msgs/PoseStamped ground truth and geometry_msgs/Twist commands, one of each per
   period), written with rosbags in each storage (MCAP, sqlite3); the time to read it as
   ``calibrate --logs`` does (:func:`chairpilot.design.bags.read_drive_bag`: joint states + ground truth)
   and as ``identify --logs`` does (:func:`chairpilot.design.bags.read_experiment_bag`: joint states +
   commands). Target: a 10-minute bag at 100 Hz in <= 5 s.
2. The loop's cost per period of logging the simulated run's rows (every column of
   ``simulate --log``) in one run, in alternating order (machine load affects all alike): MCAP
   through the logger process (:class:`chairpilot.runtime.logproc.ProcessLog`: the loop copies
   the numbers into shared memory), MCAP written in the loop's process
   (:class:`chairpilot.runtime.mcaplog.McapLog`) and CSV (:class:`chairpilot.runtime.log.CsvLog`),
   with their ratios; the open and close of each file (once per run) apart; and the logger
   process's own CPU per row (the encoding moved off the loop: it still costs a core). Checks
   that the logger process wrote the same bytes as the in-process writer. Target: <= 10 us per
   period on the loop for MCAP.

Prints the figures; asserts nothing.

    .venv/bin/python benchmarks/bench_formats.py [--minutes 10] [--rate 100] [--steps 20000]
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import resource
import statistics
import tempfile
import time
from pathlib import Path

from chairpilot.design.bags import read_drive_bag, read_experiment_bag
from chairpilot.design.calibration.driving import simulate_drive_log
from chairpilot.runtime.log import CsvLog
from chairpilot.runtime.logproc import ProcessLog, process_log_available
from chairpilot.runtime.mcaplog import McapLog
from chairpilot.runtime.model import BagJoints, Geometry, load_model

ROOT = Path(__file__).resolve().parents[1]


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


def _child_cpu() -> float:
    """CPU time [s] of this process's ended (waited-for) children: the logger processes."""
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _open(kind: str, path: Path, fields: tuple, door, capacity: int):
    if kind == "process":
        return ProcessLog(path, fields, writer="chairpilot.runtime.mcaplog:McapLog",
                          options={"scene": door}, capacity=capacity)
    if kind == "mcap":
        return McapLog(path, fields, scene=door)
    return CsvLog(path, fields)


def bench_log(steps: int) -> None:
    from chairpilot.runtime.trajectory import load_path

    fields, rows = _rows(steps)
    m = load_model()
    door = load_path("door", limits=m.limits, wheelbase=m.geometry.wheelbase)
    kinds = ("process", "mcap", "csv") if process_log_available() else ("mcap", "csv")
    loop: dict[str, list[float]] = {k: [] for k in kinds}  # this process's CPU per period [us]
    wall: dict[str, list[float]] = {k: [] for k in kinds}  # its wall time per period [us]
    end: dict[str, list[float]] = {k: [] for k in kinds}  # open + close, CPU of this process [ms]
    opened: dict[str, list[float]] = {k: [] for k in kinds}  # open, wall time [ms]
    child: list[float] = []  # the logger's CPU per row [us] (its start-up taken off)
    start: list[float] = []  # the logger's CPU to start and end with no row [ms]
    same = True
    with tempfile.TemporaryDirectory() as d:
        for rep in range(3):
            order = kinds if rep % 2 == 0 else kinds[::-1]
            for kind in order:
                path = Path(d) / f"run.{kind}"
                k0, c0, t0 = _child_cpu(), time.process_time(), time.perf_counter()
                log = _open(kind, path, fields, door, capacity=len(rows) + 1)
                c1, t1 = time.process_time(), time.perf_counter()
                for r in rows:
                    log.write(r)
                c2, t2 = time.process_time(), time.perf_counter()
                log.close()
                c3, k3 = time.process_time(), _child_cpu()
                loop[kind].append((c2 - c1) / len(rows) * 1e6)
                wall[kind].append((t2 - t1) / len(rows) * 1e6)
                end[kind].append((c1 - c0 + c3 - c2) * 1e3)
                opened[kind].append((t1 - t0) * 1e3)
                if kind == "process":
                    assert log.dropped == 0 and log.error is None
                    k4 = _child_cpu()
                    _open(kind, Path(d) / "empty.mcap", fields, door, capacity=2).close()
                    idle = _child_cpu() - k4
                    start.append(idle * 1e3)
                    child.append((k3 - k0 - idle) / len(rows) * 1e6)
            if "process" in kinds:
                same = same and ((Path(d) / "run.process").read_bytes()
                                 == (Path(d) / "run.mcap").read_bytes())
        size = {k: (Path(d) / f"run.{k}").stat().st_size / len(rows) for k in kinds}
    label = {"process": "MCAP, logger process", "mcap": "MCAP, in this process",
             "csv": "CSV, in this process"}
    med = {k: statistics.median(v) for k, v in loop.items()}
    print(f"run log, {len(fields)} columns, {steps} periods, 3 runs each in alternating order; "
          "the loop's cost per period = CPU time of this process in write() (wall in brackets);")
    print("  open + close (once per run) apart:")
    for kind in kinds:
        print(f"  {label[kind]:<22} {med[kind]:6.2f} us per period (runs: "
              f"{', '.join(f'{x:.2f}' for x in loop[kind])}; wall "
              f"{statistics.median(wall[kind]):.2f}); open + close "
              f"{statistics.median(end[kind]):.1f} ms CPU (open {statistics.median(opened[kind]):.0f}"
              f" ms wall); {size[kind]:.0f} bytes per period")
    for kind in kinds:
        if kind != "csv":
            print(f"  {label[kind]} / CSV: {med[kind] / med['csv']:.2f}")
    if "process" in kinds:
        print(f"  in-process MCAP / logger process: {med['mcap'] / med['process']:.1f}")
        print(f"  the logger process's own CPU: {statistics.median(child):.2f} us per row "
              f"(runs: {', '.join(f'{x:.2f}' for x in child)}), plus "
              f"{statistics.median(start):.0f} ms to start and end; the encoding moved off the "
              "loop, it did not vanish")
        print(f"  same bytes as the in-process writer: {'yes' if same else 'NO'}")
    print("  target: MCAP <= 10 us per period on the loop")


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
