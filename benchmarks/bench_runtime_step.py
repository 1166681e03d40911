"""Latency of one runtime step (everything but the backend): odometry, reference, tracker,
supervisor + limits, drive loops + compensator, gate. Prints median / p99 [us].

Uses build/design.json when it exists (a trained export), else the loop tests' small design.
Target: median under 100 us on the project's 2-core machine.

For comparison the same closed loop also runs on the *previous* runtime implementation, read
read-only from git (``--baseline``, default the commit before the speed work; ``--baseline ''``
skips it). Both are stepped in alternating blocks of the same run, so machine load affects
both alike; the ratio previous/current of the medians is printed, with the load average.

``--instructions`` counts instead the instructions of one step (load-independent), with
valgrind's callgrind: a child process records the square's frames of the simulated chair in
closed loop, then replays them through the step alone (the same numbers: the step is pure), once
for :data:`REPLAY` [0] and once for [1] steps; the difference over the steps between them is
the step's instruction count, the process's start-up and the recording cancelling out.

    .venv/bin/python benchmarks/bench_runtime_step.py [--steps N] [--baseline COMMIT]
    .venv/bin/python benchmarks/bench_runtime_step.py --instructions [--baseline COMMIT]
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from chairpilot.simulation.sim_chair import SimChair
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.model import load_model

ROOT = Path(__file__).resolve().parents[1]
BASELINE = "c8dada7"  # runtime/{drive,supervisor,loop,...}.py before the speed work
BLOCK = 250  # steps per block when alternating the implementations
#: steps replayed under callgrind (``--instructions``): the count per step is the difference
REPLAY = (200, 1200)


def _design_path(model) -> tuple[Path, str]:
    real = ROOT / "build" / "design.json"
    if real.is_file():
        try:
            d = load_design(real)
            if d.nn is not None and d.pid is not None:
                return real, str(real)
        except Exception:  # noqa: BLE001 - fall back to the test design
            pass
    spec = importlib.util.spec_from_file_location(
        "loop_fixtures", ROOT / "tests" / "runtime" / "loop_fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    path = Path(tempfile.mkdtemp()) / "design.json"
    mod.write_design(model, path)
    return path, "test design"


def _baseline_package(commit: str):
    """The runtime package at ``commit`` (``git show``, read-only) imported as a new package;
    None when git or the commit is unavailable."""
    try:
        names = subprocess.run(["git", "-C", str(ROOT), "ls-tree", "--name-only", commit,
                                "runtime/"], capture_output=True, text=True, check=True
                               ).stdout.split()
        pkg = Path(tempfile.mkdtemp()) / "runtime_baseline"
        (pkg / "data").mkdir(parents=True)
        for name in names:
            if name.endswith(".py"):
                src = subprocess.run(["git", "-C", str(ROOT), "show", f"{commit}:{name}"],
                                     capture_output=True, text=True, check=True).stdout
                (pkg / Path(name).name).write_text(src)
        (pkg / "data" / "paper.toml").write_text(
            (ROOT / "runtime" / "data" / "paper.toml").read_text())
    except (OSError, subprocess.CalledProcessError):
        return None
    sys.path.insert(0, str(pkg.parent))
    try:
        return {m: importlib.import_module(f"runtime_baseline.{m}")
                for m in ("artefact", "loop", "trajectory")}
    finally:
        sys.path.pop(0)


class _Runner:
    """One implementation's closed loop on its own simulated chair, stepped in blocks."""

    def __init__(self, mods, design_path, model, controller):
        design = mods["artefact"].load_design(design_path)
        traj = mods["trajectory"].load_path("square", limits=design.limits,
                                            wheelbase=design.geometry.wheelbase)
        self.loop = mods["loop"]
        self.cfg = self.loop.make_loop_config(design, traj, controller=controller)
        self.chair = SimChair.from_model(model)
        self.chair.configure()
        self.chair.activate()
        self.state = self.loop.loop_init(self.cfg)
        self.t = 0.0
        self.lat: list[float] = []
        self.mode = ""
        self.block(40, warmup=True)

    def block(self, n: int, *, warmup: bool = False) -> None:
        loop_step, cfg, chair = self.loop.loop_step, self.cfg, self.chair
        perf = time.perf_counter
        for k in range(n):
            req = None
            if warmup:
                req = "configure" if k == 0 else "activate" if k == 1 else "arm"
            m = chair.read(self.t, cfg.ts)
            t0 = perf()
            cmd, self.state, rec = loop_step(cfg, self.state, m, self.t, request=req)
            dt = perf() - t0
            chair.write(self.t, cfg.ts, cmd)
            if not warmup:
                self.lat.append(dt)
            self.t = round(self.t + cfg.ts, 9)
        self.mode = rec.mode


def _replay(mods, design_path, model, controller: str, n: int) -> None:
    """Record ``REPLAY[1]`` periods of the closed loop, then step the loop alone through the
    first ``n`` recorded frames from the same state (what callgrind counts)."""
    run = _Runner(mods, design_path, model, controller)
    loop_step, cfg, chair = run.loop.loop_step, run.cfg, run.chair
    start, t, frames = run.state, run.t, []
    state = start
    for _ in range(REPLAY[1]):
        m = chair.read(t, cfg.ts)
        cmd, state, _ = loop_step(cfg, state, m, t)
        chair.write(t, cfg.ts, cmd)
        frames.append((m, t))
        t = round(t + cfg.ts, 9)
    state = start
    for m, t in frames[:n]:
        _, state, _ = loop_step(cfg, state, m, t)


def _instructions(tree: str, controller: str) -> float:
    """Instructions per step of the step of ``tree`` ("" the current one, else a commit)."""
    counts = []
    for n in REPLAY:
        cmd = ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable,
               __file__, "--replay", str(n), "--controller", controller, "--baseline", tree]
        out = subprocess.run(cmd, capture_output=True, text=True,
                             env={**os.environ, "PYTHONHASHSEED": "0"})
        found = re.search(r"Collected : (\d+)", out.stderr)
        if out.returncode or found is None:
            raise SystemExit(f"callgrind of {' '.join(cmd[4:])} failed: "
                             f"{(out.stderr.strip().splitlines() or ['?'])[-1]}")
        counts.append(int(found.group(1)))
    return (counts[1] - counts[0]) / (REPLAY[1] - REPLAY[0])


def _stats(lat) -> tuple[float, float, float]:
    us = np.asarray(lat) * 1e6
    return float(np.median(us)), float(np.percentile(us, 99)), float(us.max())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--baseline", default=BASELINE,
                    help="git commit of the previous implementation ('' to skip)")
    ap.add_argument("--instructions", action="store_true",
                    help="count the instructions of one step with callgrind (needs valgrind)")
    ap.add_argument("--replay", type=int, help=argparse.SUPPRESS)  # (the counted child)
    ap.add_argument("--controller", default="pid", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.instructions:
        if shutil.which("valgrind") is None:
            print("--instructions needs valgrind (callgrind) on the PATH", file=sys.stderr)
            return 1
        for controller in ("pid", "nn"):
            now = _instructions("", controller)
            line = f"runtime step ({controller}): {now:.0f} instructions per step"
            if args.baseline:
                old = _instructions(args.baseline, controller)
                line += f"; previous ({args.baseline}): {old:.0f} -> {old / now:.2f}x fewer"
            print(line)
        return 0
    model = load_model()
    path, src = _design_path(model)
    current = {m: importlib.import_module(f"chairpilot.runtime.{m}") for m in ("artefact", "loop",
                                                                    "trajectory")}
    base = _baseline_package(args.baseline) if args.baseline else None
    if args.replay is not None:
        if args.baseline and base is None:
            print(f"baseline {args.baseline} not available from git", file=sys.stderr)
            return 1
        _replay(base if args.baseline else current, path, model, args.controller, args.replay)
        return 0
    if args.baseline and base is None:
        print(f"(baseline {args.baseline} not available from git: current only)")
    print("load average (1, 5, 15 min): " + ", ".join(f"{x:.1f}" for x in os.getloadavg()))
    for controller in ("pid", "nn"):
        now = _Runner(current, path, model, controller)
        old = _Runner(base, path, model, controller) if base else None
        done = 0
        while done < args.steps:
            n = min(BLOCK, args.steps - done)
            now.block(n)
            if old is not None:
                old.block(n)
            done += n
        med, p99, mx = _stats(now.lat)
        line = (f"runtime step ({controller}, {src}): median {med:.1f} us, p99 {p99:.1f} us, "
                f"max {mx:.1f} us over {args.steps} steps (mode at end: {now.mode})")
        if old is not None:
            omed, op99, _ = _stats(old.lat)
            line += (f"; previous ({args.baseline}): median {omed:.1f} us, p99 {op99:.1f} us"
                     f" -> {omed / med:.2f}x faster")
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
