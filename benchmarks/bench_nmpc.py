"""NMPC tracker against Kanayama's law: tracking, comfort and solve times on the reference tasks.

For each task -- the square, the door, an S-route (a sine from a waypoint CSV), the same
S-route far from the origin, a 10 m straight whose footprint passes 4.5 cm from a box (``box``,
in a world with that box: the NMPC keeps its obstacle margin) and the door in its world
(``doorw``, tests/data/worlds/door.toml) -- the same design and limits run the closed loop on
the simulated chair (lock-step) three times: Kanayama (the design's gains), the NMPC in numpy
and the NMPC in the generated C (``chairpilot codegen --tracker nmpc``, compiled once into a
temporary cache); with a world, the simulated chair has its lidar and collision monitor and
the NMPC the world's obstacles.
Printed per run: max cross-track [cm] (and the ratio to Kanayama's), the clearance [cm] (the
door's, or with a world the obstacles'),
comfort (max |jerk| of the true speed [m/s^3] and of the true turn rate [rad/s^3] while the
path is followed), final position error [cm], solve time median / max [ms] as wall clock
(this host, as the loop measures it) and as the thread's CPU time (``time.thread_time``: what
the solve itself costs, without the periods the shared host gave to other processes), solves
over the budget, fallbacks; the load average before and after; per NMPC run the CPU time's
percentiles (50, 90, 99, 99.9 %, max) of the solve and, for the C, of the ctypes call alone
(the solve less the Python around it: packing the vectors, the result), and the same
percentiles of the solve's wall-clock time (the solve alone, without the reference horizon
and the shift the loop's figure includes); where the largest
solve was (its index, 0 the first) and the garbage collections that ran within solves (per
generation; the largest solve without one and without the first solve).

The lock-step simulation does not let the host's load change the run (the budget is not
enforced, :class:`chairpilot.runtime.nmpc.NmpcTracker`); ``over budget`` says how often a real-time run
on this host would have used Kanayama's command instead.

Prints the table; no assertion. Run:
``.venv/bin/python benchmarks/bench_nmpc.py [--design D] [--tasks square,door,s,far,box,doorw]
[--horizon N] [--controller nn|pid] [--no-c]``
(``--design`` any trained design: the NMPC's parameters are designed for it,
:func:`chairpilot.design.control.nmpc.nmpc_params`, its horizon and tolerances printed first;
``--horizon`` another N than the design's, e.g. 20 for the solve-time targets;
``--controller pid`` the drive loops of the design's PID pair, or of its reference PI pair
before training: a design of ``chairpilot design`` alone runs).
"""

from __future__ import annotations

import argparse
import gc
import os
import tempfile
import time
from pathlib import Path

# one BLAS thread, as on the chair: numpy's dense solves of N >= 50 otherwise spread over
# threads that the loaded 2-core host preempts (measured: 85 ms median per solve at N = 50
# instead of 6 ms)
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# the stored trained design (tests/data/designs/make.py): the tracker tuned for the chair
TRAINED = ROOT / "tests" / "data" / "designs" / "trained.json"


def _s_route(directory: Path, origin=(0.0, 0.0), name: str = "s_route") -> str:
    """A sine S-route (two bends of 1.5 m over 16 m) as a waypoint CSV; returns its path."""
    x = np.linspace(0.0, 16.0, 9)  # waypoints 2 m apart (denser ones slow the profile down)
    y = 1.5 * np.sin(2.0 * np.pi * x / 16.0)
    path = directory / f"{name}.csv"
    rows = ["x,y"] + [f"{origin[0] + a:.4f},{origin[1] + b:.4f}" for a, b in zip(x, y)]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")
    return str(path)


def _timed_call(fn, out: list):
    """``fn`` that appends its own CPU time [ms] (this thread's) to ``out``."""
    def call(*args):
        t = time.thread_time()
        try:
            return fn(*args)
        finally:
            out.append(1e3 * (time.thread_time() - t))
    return call


class _TimedSolve:
    """A solve that records its CPU time [ms] (this thread's), its wall-clock time [ms] and
    the generations of the garbage collections that ran within it."""

    def __init__(self, solve):
        self.solve, self.ms, self.wall, self.gcs = solve, [], [], []
        self._seen: list[int] = []
        self._worst: tuple = ()  # the arguments of the largest solve (never written to)
        gc.callbacks.append(self._collected)

    def _collected(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._seen.append(int(info["generation"]))

    def __call__(self, *args):
        self._seen.clear()
        w = time.perf_counter()
        t = time.thread_time()
        try:
            return self.solve(*args)
        finally:
            self.ms.append(1e3 * (time.thread_time() - t))
            self.wall.append(1e3 * (time.perf_counter() - w))
            self.gcs.append(tuple(self._seen))
            if self.ms[-1] >= max(self.ms):
                self._worst = args

    def close(self) -> None:
        gc.callbacks.remove(self._collected)

    def where(self) -> str:
        """The largest solve's index, the collections within solves, the largest solve
        without either, and the largest solve's problem solved again (20 times, the median:
        the same work, whether the host or the problem made it the largest)."""
        again = []
        for _ in range(20):
            t = time.thread_time()
            self.solve(*self._worst)
            again.append(1e3 * (time.thread_time() - t))
        a = np.asarray(self.ms)
        i = int(np.argmax(a))
        counts = [sum(g in c for c in self.gcs) for g in (0, 1, 2)]
        clean = [m for k, (m, c) in enumerate(zip(self.ms, self.gcs)) if k and not c]
        return (f"max at solve #{i} of {a.size}{' (a collection in it)' if self.gcs[i] else ''}"
                f"; solves with a collection of generation 0/1/2: "
                f"{counts[0]}/{counts[1]}/{counts[2]}; max without them and the first "
                f"{max(clean) if clean else float('nan'):.2f}; its problem again "
                f"{float(np.median(again)):.2f}")


def _percentiles(ms) -> str:
    a = np.asarray(ms, dtype=float)
    return "/".join(f"{v:.2f}" for v in (*np.percentile(a, [50, 90, 99, 99.9]), a.max()))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=str(TRAINED), help="a trained design artefact")
    ap.add_argument("--tasks", default="square,door,s,far,box,doorw")
    ap.add_argument("--no-c", action="store_true", help="leave out the generated C")
    ap.add_argument("--controller", choices=("nn", "pid"), default="nn",
                    help="the drive loops the NMPC runs on (pid: the design's PID pair or, "
                         "untrained, its reference PI pair)")
    ap.add_argument("--horizon", type=int, default=None,
                    help="shooting intervals N instead of the design's (the solve-time "
                         "targets are stated at N = 20)")
    args = ap.parse_args(argv)
    if args.horizon is not None and not 20 <= args.horizon <= 200:
        ap.error(f"--horizon: 20 to 200 shooting intervals, got {args.horizon}")

    from chairpilot.design.control.nmpc import _design_with_pid, nmpc_params
    from chairpilot.design.codegen.nmpc_step import generate_nmpc
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.nmpc import NmpcTracker, nmpc_solve, obstacle_map
    from chairpilot.runtime.world import load_world, parse_world
    from chairpilot.runtime.nmpc_engine import load_nmpc_engine
    from chairpilot.simulation.harness import simulate_run

    design = load_design(args.design)
    ctrl = args.controller
    if ctrl == "pid":
        design = _design_with_pid(design)
    elif design.nn is None:
        ap.error(f"--design: {args.design} is not trained (no nn); use --controller pid")
    t = time.perf_counter()
    params = nmpc_params(design, controller=ctrl, horizon=args.horizon)
    wn = min(params.lag_v.wn, params.lag_w.wn)
    print(f"NMPC parameters (lag fit on the {ctrl} loops): {time.perf_counter() - t:.1f} s; "
          f"horizon {params.horizon} x {params.ts * 1e3:g} ms = "
          f"{params.horizon * params.ts:.2f} s ({params.horizon * params.ts * wn:.2f} time "
          f"constants of the slower loop: wn v {params.lag_v.wn:.2f}, w {params.lag_w.wn:.2f} "
          f"rad/s), {params.solver.qp_iterations} interior-point iterations, budget "
          f"{params.solver.budget_ms:g} ms; tolerances: speed {params.weights.speed_mps:.3g} "
          f"m/s, turn rate {params.weights.turn_rate_radps:.3g} rad/s")
    work = Path(tempfile.mkdtemp(prefix="chairpilot-bench-nmpc-"))
    engine = None
    call_ms: list[float] = []
    if not args.no_c:
        os.environ.setdefault("XDG_CACHE_HOME", str(work / "cache"))
        t = time.perf_counter()
        generate_nmpc(params, work / "c", n_vectors=20)
        engine = load_nmpc_engine(work / "c", params)
        print(f"generated and compiled the C iteration: {time.perf_counter() - t:.1f} s")
        engine._fn = _timed_call(engine._fn, call_ms)  # the ctypes call alone, timed
    line = work / "line.csv"
    line.write_text("x,y\n0,0\n5,0\n10,0\n", encoding="utf-8")
    box = parse_world("[[obstacle]]\npolygon = [[2.5, 0.37], [3.5, 0.37], [3.5, 1.0], "
                      "[2.5, 1.0]]", source="box")
    tasks = {"square": ("square", None), "door": ("door", None), "s": (_s_route(work), None),
             "far": (_s_route(work, origin=(1250.0, -870.0), name="far_s_route"), None),
             "box": (str(line), box),
             "doorw": ("door", load_world(ROOT / "tests" / "data" / "worlds" / "door.toml"))}
    print("load average (1, 5, 15 min): " + ", ".join(f"{a:.1f}" for a in os.getloadavg()))
    head = (f"{'task':8} {'tracker':10} {'max xt cm':>9} {'ratio':>6} {'clear cm':>8} "
            f"{'jerk v':>7} {'jerk w':>7} {'final cm':>8} {'wall ms med/max':>16} "
            f"{'cpu ms med/max':>15} {'over':>5} {'fallb':>5}")
    print(head)
    print("-" * len(head))
    for name in args.tasks.split(","):
        path, world = tasks[name]
        obstacles = None if world is None else obstacle_map(world)
        kan = None
        runs = [("kanayama", None, None)]
        timed = _TimedSolve(nmpc_solve)
        runs.append(("nmpc py", NmpcTracker(params, solve=timed, enforce_budget=False,
                                            obstacles=obstacles), timed))
        if engine is not None:
            timed_c = _TimedSolve(engine.solve)
            runs.append(("nmpc C", NmpcTracker(params, solve=timed_c, enforce_budget=False,
                                               obstacles=obstacles), timed_c))
            call_ms.clear()
        for label, strategy, cpu in runs:
            run = simulate_run(design, path, controller=ctrl, tracker_strategy=strategy,
                               world=world)
            m = run.metrics
            xt = 100.0 * m["max_cross_track_m"]
            kan = xt if kan is None else kan
            door = m.get("min_obstacle_clearance_m") if world is not None else \
                m.get("min_door_clearance_m")
            jv, jw = run.path_jerk()
            med, mx = m["tracker_solve_ms_median"], m["tracker_solve_ms_max"]
            solve = "-" if med is None else f"{med:.2f}/{mx:.2f}"
            cpu_ms = "-" if cpu is None else (f"{np.median(cpu.ms):.2f}/"
                                              f"{np.max(cpu.ms):.2f}")
            final = 100.0 * m["final_position_error_m"]
            print(f"{name:8} {label:10} {xt:9.2f} {xt / kan:6.2f} "
                  f"{'-' if door is None else f'{100 * door:.1f}':>8} {jv:7.2f} {jw:7.2f} "
                  f"{final:8.2f} {solve:>16} {cpu_ms:>15} "
                  f"{m.get('tracker_over_budget', 0):5d} "
                  f"{m['tracker_fallbacks']:5d}{'' if m['completed'] else '  NOT COMPLETED'}",
                  flush=True)
            if cpu is not None:
                print(f"{'':8} {'':10} CPU ms percentiles 50/90/99/99.9/max: solve "
                      f"{_percentiles(cpu.ms)}" + (f"; the C call alone {_percentiles(call_ms)}"
                                                   if label == "nmpc C" else ""), flush=True)
                print(f"{'':8} {'':10} wall ms percentiles 50/90/99/99.9/max: solve "
                      f"{_percentiles(cpu.wall)}", flush=True)
                print(f"{'':8} {'':10} {cpu.where()}", flush=True)
                cpu.close()
    print("load average (1, 5, 15 min): " + ", ".join(f"{a:.1f}" for a in os.getloadavg()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
