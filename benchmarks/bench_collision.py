"""Benchmark: the collision monitor's cost per period at 360 beams, and the random-room sweep.

1. Cost: :func:`chairpilot.runtime.collision.monitor_step` (every period) and
   :func:`chairpilot.runtime.collision.monitor_observe` (once per scan) on a 360-beam scan in a seeded
   random room, for typical commands (straight, an arc, a turn on the spot, a fast arc near a
   box), median and p99 over repeated calls, and the CPU time per call beside that of the
   previous implementation (tests/runtime/collision_reference.py, the monitor before its quick
   test of the common case, or ``--against REV``: a git revision's runtime/collision.py, or
   ``--against oracle``: tests/runtime/collision_oracle.py, the oldest), measured alternately so that a
   busy machine weighs on both alike; the one-numpy-operation cost on 360 floats is printed
   with them (the machine's yardstick). Then the loop's Python step
   (:func:`chairpilot.runtime.loop.loop_step` on the simulated chair) with and without the monitor, its
   median per period: the cost the monitor adds to the step; and door loops with this and the
   previous monitor in turn (its CPU per period).
2. Sweep: ``--rooms`` seeded rooms x the five user models (:mod:`chairpilot.simulation.courses`) in
   ``assist`` and ``auto``: collisions, courses with a monitor stop, the largest increase of a
   user's command, the smallest clearance, the mean distance covered and left to the goal (the
   users' progress); and the door and the 1.5 m corridor through the
   real loop (false stops).

    .venv/bin/python benchmarks/bench_collision.py [--rooms 20] [--calls 2000] [--first 0]
        [--mode assist|auto|both] [--sweep-only] [--against REV]
    (a long sweep in parts: --first 100 ...; --rooms 0: no sweep; --against: the cost beside a
    git revision's monitor; --instructions 2: and the instructions per loop period under
    valgrind's callgrind, load-independent, this monitor's and the previous one's)
"""

from __future__ import annotations

import argparse
import inspect
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from chairpilot.runtime.collision import MonitorConfig, monitor_init, monitor_observe, monitor_step
from chairpilot.simulation.courses import USER_MODELS, random_room, run_course
from chairpilot.simulation.lidar import Lidar

ROOT = Path(__file__).resolve().parents[1]


def _timed(fn, calls: int) -> tuple[float, float]:
    out = np.empty(calls)
    for i in range(calls):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return 1e6 * float(np.median(out)), 1e6 * float(np.percentile(out, 99))


def _cpu_us(fn, calls: int, rounds: int = 9) -> float:
    """CPU time [us] per call (this thread's: the time the machine gave to other work is not
    counted), the median of ``rounds`` batches."""
    per = max(1, calls // rounds)
    out = []
    for _ in range(rounds):
        t0 = time.thread_time_ns()
        for _ in range(per):
            fn()
        out.append((time.thread_time_ns() - t0) / per / 1e3)
    return float(np.median(out))


def _monitor_at(rev: str | None):
    """The collision monitor of a git revision (its runtime/collision.py, as a module), or with
    None the one before the quick test (tests/runtime/collision_reference.py), with "oracle"
    the oldest kept one (tests/runtime/collision_oracle.py)."""
    if rev is None or rev == "oracle":
        sys.path.insert(0, str(ROOT / "tests" / "runtime"))
        if rev is None:
            import collision_reference  # the monitor before its quick test of the common case

            return collision_reference
        import collision_oracle  # the monitor before its per-step cost was first cut

        return collision_oracle
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:runtime/collision.py"],
                             check=True, capture_output=True, text=True).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        sys.exit(f"bench_collision: --against {rev}: no runtime/collision.py there ({exc})")
    mod = types.ModuleType("chairpilot.runtime._collision_before")
    mod.__package__ = "chairpilot.runtime"
    sys.modules[mod.__name__] = mod  # (its dataclasses look their module up)
    exec(compile(src, f"{rev}:runtime/collision.py", "exec"), mod.__dict__)
    return mod


def monitor_cost(calls: int, against: str | None = None) -> None:
    old = _monitor_at(against)
    cfg = MonitorConfig()
    old_cfg = old.MonitorConfig()
    room = random_room(8)
    lidar = Lidar(room.world, noise_m=0.01)
    x = np.zeros(360)
    op, _ = _timed(lambda: x * 2.0, calls)
    print(f"one numpy operation on 360 floats: {op:.2f} us (median), "
          f"{_cpu_us(lambda: x * 2.0, calls):.2f} us CPU")
    print("monitor_step at 360 beams (us: wall median / p99; CPU per call, this and the previous "
          f"implementation ({against or 'tests/runtime/collision_reference.py'}), alternating; "
          "the decision):")
    # (name, pose, the command, the limiter's state: v, w, a, alpha; on the command's arc at
    # its speed, or still accelerating from a slower one)
    cases = [("straight 0.8 m/s", (1.0, 4.0, 0.0), 0.8, 0.0, (0.8, 0.0, 0.0, 0.0)),
             ("arc 0.8 m/s, 0.5 rad/s", (1.0, 4.0, 0.0), 0.8, 0.5, (0.8, 0.5, 0.0, 0.0)),
             ("turn on the spot 1.5 rad/s", (1.0, 4.0, 0.0), 0.0, 1.5, (0.0, 1.5, 0.0, 0.0)),
             ("fast arc near a box", (1.6, 4.0, 0.0), 1.2, -0.3, (1.2, -0.3, 0.0, 0.0)),
             ("accelerating, 0.6 -> 1.0 m/s", (1.0, 4.0, 0.0), 1.0, 0.2, (0.6, 0.1, 0.8, 0.5))]
    for name, pose, v, w, now in cases:
        scan = lidar.measure(0.0, pose)
        st = monitor_observe(cfg, monitor_init(), scan, pose)
        ost = old.monitor_observe(old_cfg, old.monitor_init(), old.Scan(*scan), pose)
        rates = dict(a_now=now[2], alpha_now=now[3])
        # (the limiter's rates where the previous monitor knows them: the oldest does not)
        old_rates = rates if "a_now" in inspect.signature(old.monitor_step).parameters else {}
        med, p99 = _timed(lambda: monitor_step(cfg, st, pose, v, w, t=0.0, v_now=now[0],
                                               w_now=now[1], **rates), calls)
        new_cpu, old_cpu = [], []
        for _ in range(5):
            new_cpu.append(_cpu_us(lambda: monitor_step(cfg, st, pose, v, w, t=0.0,
                                                         v_now=now[0], w_now=now[1], **rates),
                                   calls // 5))
            old_cpu.append(_cpu_us(lambda: old.monitor_step(old_cfg, ost, pose, v, w, t=0.0,
                                                            v_now=now[0], w_now=now[1],
                                                            **old_rates),
                                   calls // 5))
        act = monitor_step(cfg, st, pose, v, w, t=0.0, v_now=now[0], w_now=now[1],
                           **rates)[2].action.value
        same = (monitor_step(cfg, st, pose, v, w, t=0.0, v_now=now[0], w_now=now[1],
                             **rates)[2].scale
                == old.monitor_step(old_cfg, ost, pose, v, w, t=0.0, v_now=now[0],
                                    w_now=now[1], **old_rates)[2].scale)
        print(f"  {name:28s} {med:7.1f} / {p99:7.1f}   CPU {np.median(new_cpu):6.1f} "
              f"(previous {np.median(old_cpu):6.1f})   ({act}{'' if same else ', DIFFERS'})")
    pose = cases[0][1]
    scan = lidar.measure(0.0, pose)
    last = monitor_observe(cfg, monitor_init(), scan, pose)  # (a scan at the same beams before)
    again = scan._replace(t=1.0)
    # (the previous monitor's over its own state of that scan too, where it keeps one)
    old_last, old_again = old.monitor_observe(old_cfg, old.monitor_init(), old.Scan(*scan),
                                              pose), old.Scan(*again)
    med, p99 = _timed(lambda: monitor_observe(cfg, last, again, pose), calls)
    new_cpu, old_cpu = [], []
    for _ in range(5):
        new_cpu.append(_cpu_us(lambda: monitor_observe(cfg, last, again, pose), calls // 5))
        old_cpu.append(_cpu_us(lambda: old.monitor_observe(old_cfg, old_last, old_again, pose),
                               calls // 5))
    first = _cpu_us(lambda: monitor_observe(cfg, monitor_init(), scan, pose), calls // 5)
    print(f"monitor_observe (once per scan, the beams' angles as in the last): {med:.1f} / "
          f"{p99:.1f} us   CPU {np.median(new_cpu):.1f} (previous {np.median(old_cpu):.1f}); "
          f"the first scan (new angles) {first:.1f} us CPU")


def replay_cost(against: str | None, recorded: list) -> None:
    """The door run's own monitor_step calls replayed, this and the previous monitor alternately
    call by call: the median CPU time per call of each (the loop's real mix of cases)."""
    import dataclasses

    old = _monitor_at(against)
    olds: dict[int, object] = {}
    new_us, old_us = [], []
    for _ in range(3):
        for args, kw in recorded:
            cfg, st = args[0], args[1]
            if id(cfg) not in olds:
                olds[id(cfg)] = old.MonitorConfig(**{f.name: getattr(cfg, f.name)
                                                     for f in dataclasses.fields(cfg) if f.init})
            ost = old.MonitorState(*st[:len(old.MonitorState._fields)])  # (its own fields)
            if "a_now" not in inspect.signature(old.monitor_step).parameters:
                okw = {k: x for k, x in kw.items() if k not in ("a_now", "alpha_now")}
            else:
                okw = kw
            t0 = time.thread_time_ns()
            monitor_step(*args, **kw)
            t1 = time.thread_time_ns()
            old.monitor_step(olds[id(cfg)], ost, *args[2:], **okw)
            t2 = time.thread_time_ns()
            new_us.append((t1 - t0) / 1e3)
            old_us.append((t2 - t1) / 1e3)
    print(f"the door run's {len(recorded)} monitor_step calls replayed (x3, alternating; CPU per "
          f"call): median {np.median(new_us):.1f} us (previous {np.median(old_us):.1f}), p90 "
          f"{np.percentile(new_us, 90):.1f} us (previous {np.percentile(old_us, 90):.1f})")


def _door_design():
    """The runtime tests' small valid design and the door world."""
    sys.path.insert(0, str(ROOT / "tests" / "runtime"))
    from loop_fixtures import write_design  # the runtime tests' small valid design

    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.world import load_world
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        design = write_design(load_model(), Path(d) / "design.json")
    return design, load_world(ROOT / "tests" / "data" / "worlds" / "door.toml")


def door_calls() -> tuple[MonitorConfig, list]:
    """The door run's monitor and its calls, period by period: (the scan observed, the pose
    then, the pose of the step, v, w, the step's keywords)."""
    from chairpilot.simulation.harness import simulate_run
    import chairpilot.runtime.shared_control as shared

    design, world = _door_design()
    calls = (shared.monitor_step, shared.monitor_observe)
    seen: list = []
    periods: list = []

    def observe(config, state, scan, pose):
        seen[:] = [scan, pose, config]
        return calls[1](config, state, scan, pose)

    def step(config, state, pose, v, w, **kw):
        periods.append((*seen[:2], pose, v, w, kw))
        return calls[0](config, state, pose, v, w, **kw)

    shared.monitor_step, shared.monitor_observe = step, observe
    try:
        simulate_run(design, "door", controller="pid", world=world)
    finally:
        shared.monitor_step, shared.monitor_observe = calls
    return seen[2], periods


def replay(mod, config: MonitorConfig, periods: list, rounds: int) -> None:
    """The door run's periods through a monitor (this one or a previous one, with the same
    numbers as ``config``), ``rounds`` times: observe then step, each period."""
    import dataclasses

    known = {f.name for f in dataclasses.fields(mod.MonitorConfig) if f.init}
    cfg = mod.MonitorConfig(**{f.name: getattr(config, f.name)
                               for f in dataclasses.fields(config) if f.name in known})
    plain = "a_now" not in inspect.signature(mod.monitor_step).parameters
    for _ in range(rounds):
        st = mod.monitor_init()
        for scan, at, pose, v, w, kw in periods:
            st = mod.monitor_observe(cfg, st, None if scan is None else mod.Scan(*scan), at)
            if plain:  # (the oldest monitor knows no limiter rates)
                kw = {k: x for k, x in kw.items() if k not in ("a_now", "alpha_now")}
            mod.monitor_step(cfg, st, pose, v, w, **kw)


def instructions(rounds: int, against: str | None) -> None:
    """Instructions per loop period (valgrind's callgrind: load-independent) of the door run's
    monitor calls replayed ``rounds`` times, this monitor and the previous one: each run
    minus the same run replaying none (the recording, the imports)."""
    import os
    import re
    import shutil

    import pickle
    import tempfile

    if shutil.which("valgrind") is None:
        print("instructions: valgrind is not installed (apt-get install valgrind)")
        return
    recorded = door_calls()  # (recorded here: the runs under valgrind only replay it)
    periods = len(recorded[1])
    counts = {}
    with tempfile.TemporaryDirectory() as d:
        calls = Path(d) / "door_calls.pickle"
        calls.write_bytes(pickle.dumps(recorded))
        for who in ("this", "previous"):
            for n in (0, rounds):
                cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null",
                       sys.executable, __file__, "--replay", who, str(n), str(calls)]
                if against:
                    cmd += ["--against", against]
                out = subprocess.run(cmd, capture_output=True, text=True,
                                     env={**os.environ, "PYTHONHASHSEED": "0"})
                found = re.search(r"Collected : (\d+)", out.stderr)
                if out.returncode != 0 or found is None:
                    sys.exit(f"bench_collision: valgrind failed ({out.stderr.strip()[-200:]})")
                counts[who, n] = int(found.group(1))
    per = {who: (counts[who, rounds] - counts[who, 0]) / (rounds * periods)
           for who in ("this", "previous")}
    print(f"instructions per loop period (callgrind, the door run's {periods} periods x "
          f"{rounds}, observe + step): {per['this'] / 1e3:.1f} k, the previous "
          f"({against or 'tests/runtime/collision_reference.py'}) {per['previous'] / 1e3:.1f} k: "
          f"ratio {per['this'] / per['previous']:.3f}")


def step_cost(against: str | None = None, seconds: float = 8.0) -> None:
    from chairpilot.runtime.world import load_world
    from chairpilot.simulation.harness import simulate_run

    design, world = _door_design()
    plain = simulate_run(design, "door", controller="pid").metrics
    import chairpilot.runtime.shared_control as shared

    spent: list[int] = []  # CPU time [ns] of the monitor in each period (observe, step)
    new_scan: list[bool] = []  # (observe stored a new scan in that period)
    calls = (shared.monitor_step, shared.monitor_observe)
    recorded: list = []  # (the steps' arguments, to replay them)

    def timed(fn):
        def call(*args, **kw):
            if fn is calls[0]:
                recorded.append((args, kw))
            t0 = time.thread_time_ns()
            out = fn(*args, **kw)
            spent.append(time.thread_time_ns() - t0)
            if fn is calls[1]:
                new_scan.append(out is not args[1])
            return out
        return call

    shared.monitor_step, shared.monitor_observe = (timed(f) for f in calls)
    try:
        watched = simulate_run(design, "door", controller="pid", world=world).metrics
    finally:
        shared.monitor_step, shared.monitor_observe = calls
    seen, stepped = np.array(spent[0::2]) / 1e3, np.array(spent[1::2]) / 1e3
    per = seen + stepped  # (observe then step, every period)
    new = np.array(new_scan)
    corridor = simulate_run(design, _corridor(design), controller="pid",
                            world=load_world(ROOT / "tests" / "data" / "worlds" /
                                             "corridor.toml")).metrics
    print(f"loop step (door task, Python, median): {plain['step_us_median']:.0f} us without "
          f"the monitor, {watched['step_us_median']:.0f} us with it: "
          f"+{watched['step_us_median'] - plain['step_us_median']:.0f} us (the shared control "
          f"with it); the monitor itself (observe + step, CPU): median {np.median(per):.1f} us, "
          f"mean {per.mean():.1f} us, p90 {np.percentile(per, 90):.1f} us per period")
    print(f"  of which, over the {per.size} periods (a new scan in {new.sum()}: the lidar's rate "
          f"over the loop's): monitor_observe of a new scan median {np.median(seen[new]):.1f} "
          f"us (of the same scan {np.median(seen[~new]):.1f} us), monitor_step median "
          f"{np.median(stepped):.1f} us, mean {stepped.mean():.1f} us; per period with a new "
          f"scan median {np.median(per[new]):.1f} us, without {np.median(per[~new]):.1f} us")
    replay_cost(against, recorded)
    for name, m in (("door", watched), ("1.5 m corridor", corridor)):
        print(f"{name}: completed {m['completed']}, collisions {m['collisions']}, monitor stops "
              f"{m['monitor_stops']} (false stops), slowdowns {m['monitor_slowdowns']}, "
              f"min clearance {100 * m['min_obstacle_clearance_m']:.1f} cm")


def loop_alternating(against: str | None, runs: int = 3) -> None:
    """The door loop's monitor (observe + step, CPU per period: what it adds to the step), this
    monitor and the previous one in turn, ``runs`` times each: per period median and mean."""
    import dataclasses

    from chairpilot.simulation.harness import simulate_run
    import chairpilot.runtime.shared_control as shared

    old = _monitor_at(against)
    design, world = _door_design()
    calls = (shared.monitor_step, shared.monitor_observe)
    plain = "a_now" not in inspect.signature(old.monitor_step).parameters
    known = {f.name for f in dataclasses.fields(old.MonitorConfig) if f.init}
    olds: dict[int, object] = {}

    def old_config(cfg):
        if id(cfg) not in olds:
            olds[id(cfg)] = old.MonitorConfig(**{f.name: getattr(cfg, f.name)
                                                 for f in dataclasses.fields(cfg)
                                                 if f.name in known})
        return olds[id(cfg)]

    def old_step(cfg, state, pose, v, w, **kw):
        if plain:
            kw = {k: x for k, x in kw.items() if k not in ("a_now", "alpha_now")}
        return old.monitor_step(old_config(cfg), state, pose, v, w, **kw)

    def old_observe(cfg, state, scan, pose):
        return old.monitor_observe(old_config(cfg), state,
                                   None if scan is None else old.Scan(*scan), pose)

    def per_period(step, observe) -> np.ndarray:
        spent: list[int] = []

        def timed(fn):
            def call(*args, **kw):
                t0 = time.thread_time_ns()
                out = fn(*args, **kw)
                spent.append(time.thread_time_ns() - t0)
                return out
            return call

        shared.monitor_step, shared.monitor_observe = timed(step), timed(observe)
        try:
            simulate_run(design, "door", controller="pid", world=world)
        finally:
            shared.monitor_step, shared.monitor_observe = calls
        return (np.array(spent[0::2]) + np.array(spent[1::2])) / 1e3

    rows = {"this": [], "previous": []}
    for _ in range(runs):
        rows["this"].append(per_period(*calls))
        rows["previous"].append(per_period(old_step, old_observe))
    fmt = ", ".join
    print(f"door loops in turn ({runs} each; the monitor's CPU per period, observe + step): "
          f"median {fmt(f'{np.median(x):.1f}' for x in rows['this'])} us, mean "
          f"{fmt(f'{x.mean():.1f}' for x in rows['this'])} us; the previous "
          f"({against or 'tests/runtime/collision_reference.py'}) median "
          f"{fmt(f'{np.median(x):.1f}' for x in rows['previous'])} us, mean "
          f"{fmt(f'{x.mean():.1f}' for x in rows['previous'])} us")


def _corridor(design):
    from chairpilot.runtime.trajectory import waypoint_trajectory
    return waypoint_trajectory([(0.0, 0.0), (10.0, 0.0)], limits=design.limits, speed=0.8,
                               wheelbase=design.geometry.wheelbase)


def sweep(rooms: int, first: int = 0, modes: tuple[str, ...] = ("assist", "auto")) -> None:
    for mode in modes:
        t0 = time.perf_counter()
        rows = []
        for model in USER_MODELS:
            res = [run_course(seed, model, mode=mode) for seed in range(first, first + rooms)]
            rows.append((model, sum(r.collisions for r in res),
                         sum(r.monitor_stops > 0 for r in res),
                         max(r.max_increase for r in res), min(r.min_clearance for r in res),
                         float(np.mean([r.travelled for r in res])),
                         float(np.mean([r.to_goal for r in res]))))
        dt = time.perf_counter() - t0
        print(f"{mode}: {rooms} rooms (seeds {first}-{first + rooms - 1}) x {len(USER_MODELS)} "
              f"user models ({dt:.0f} s)")
        print(f"  {'model':14s} collisions  stopped  max increase  min clearance  travelled"
              "  left (to the goal, mean)")
        for model, col, stopped, inc, clr, trav, left in rows:
            print(f"  {model:14s} {col:10d} {stopped:8d} {inc:13.2g} {100 * clr:11.1f} cm "
                  f"{trav:7.1f} m {left:7.2f} m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rooms", type=int, default=20)
    ap.add_argument("--calls", type=int, default=2000)
    ap.add_argument("--first", type=int, default=0, help="the sweep's first seed")
    ap.add_argument("--mode", choices=("assist", "auto", "both"), default="both",
                    help="the sweep's modes")
    ap.add_argument("--sweep-only", action="store_true", help="no cost part")
    ap.add_argument("--against", metavar="REV", help="the cost beside the monitor of this git "
                    "revision, or 'oracle': tests/runtime/collision_oracle.py (default: "
                    "tests/runtime/collision_reference.py)")
    ap.add_argument("--instructions", type=int, metavar="ROUNDS", default=0,
                    help="and the instructions per period under valgrind's callgrind (the "
                    "door run's calls replayed ROUNDS times, both monitors; minutes)")
    ap.add_argument("--replay", nargs=3, metavar=("WHO", "ROUNDS", "CALLS"),
                    help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.replay:  # (one run under callgrind: --instructions)
        import pickle

        import chairpilot.runtime.collision as this

        config, periods = pickle.loads(Path(args.replay[2]).read_bytes())
        replay(this if args.replay[0] == "this" else _monitor_at(args.against), config, periods,
               int(args.replay[1]))
        return
    if not args.sweep_only:
        monitor_cost(args.calls, args.against)
        step_cost(args.against)
        loop_alternating(args.against)
        if args.instructions > 0:
            instructions(args.instructions, args.against)
    if args.rooms > 0:  # (--rooms 0: the cost part only)
        sweep(args.rooms, args.first, ("assist", "auto") if args.mode == "both" else (args.mode,))


if __name__ == "__main__":
    main()
