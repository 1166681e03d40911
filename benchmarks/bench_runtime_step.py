"""Latency of one runtime step (everything but the backend): odometry, reference, tracker,
supervisor + limits, drive loops + compensator, gate. Prints median / p99 [us].

Uses build/design.json when it exists (a trained export), else the loop tests' small design.
Target: median under 100 us on the project's 2-core machine.
"""

from __future__ import annotations

import importlib.util
import tempfile
import time
from pathlib import Path

import numpy as np

from hw_io.sim_chair import SimChair
from runtime.artefact import load_design
from runtime.loop import loop_init, loop_step, make_loop_config
from runtime.model import load_model
from runtime.trajectory import load_path

ROOT = Path(__file__).resolve().parents[1]


def _design(model):
    real = ROOT / "build" / "design.json"
    if real.is_file():
        try:
            d = load_design(real)
            if d.nn is not None and d.pid is not None:
                return d, str(real)
        except Exception:  # noqa: BLE001 - fall back to the test design
            pass
    spec = importlib.util.spec_from_file_location(
        "loop_fixtures", ROOT / "tests" / "runtime" / "loop_fixtures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.write_design(model, Path(tempfile.mkdtemp()) / "design.json"), "test design"


def main(n: int = 5000) -> None:
    model = load_model()
    design, src = _design(model)
    traj = load_path("square", limits=model.limits, wheelbase=model.geometry.wheelbase)
    for controller in ("pid", "nn"):
        cfg = make_loop_config(design, traj, controller=controller)
        chair = SimChair.from_model(model)
        chair.configure()
        chair.activate()
        state = loop_init(cfg)
        lat = np.empty(n)
        t = 0.0
        for k in range(n + 40):
            req = "configure" if k == 0 else "activate" if k == 1 else "arm" if k < 40 else None
            m = chair.read(t, cfg.ts)
            t0 = time.perf_counter()
            cmd, state, rec = loop_step(cfg, state, m, t, request=req)
            dt = time.perf_counter() - t0
            chair.write(t, cfg.ts, cmd)
            if k >= 40:
                lat[k - 40] = dt
            t = round(t + cfg.ts, 9)
        us = lat * 1e6
        print(f"runtime step ({controller}, {src}): median {np.median(us):.1f} us, "
              f"p99 {np.percentile(us, 99):.1f} us, max {us.max():.1f} us over {n} steps "
              f"(mode at end: {rec.mode})")


if __name__ == "__main__":
    main()
