"""The same closed loop simulated with python-control vs our batched runtime loop.

The path-following loop of the Monte Carlo (tracking law, motion limits, PID drive loops with
the compensator K, exactly sampled chair, arc pose update) is written once as a discrete-time
``control.nlsys`` whose update function calls the runtime's OWN step functions
(chairpilot.runtime.tracker.tracker_step, chairpilot.runtime.limits.limit_velocity, chairpilot.runtime.drive.drive_step,
chairpilot.runtime.odometry.pose_update) for one plant, and simulated plant by plant with
``control.input_output_response``; our engine (chairpilot.simulation.batch.simulate_batch) runs the same
loop for all plants at once. Both give the same trajectories (checked: final poses printed).
python-control is timed on ``--pc-plants`` plants and scaled linearly (its per-plant runs are
independent and sequential); prints the ratio (target >= 50x). No assertion.
Run: ``.venv/bin/python benchmarks/bench_python_control.py [--plants 1000] [--pc-plants 5]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def nlsys_for(design, sampled, traj):
    """A discrete-time control.nlsys of the closed loop around one sampled plant."""
    import control

    from chairpilot.runtime.drive import DriveState, drive_coeffs, drive_init, drive_step
    from chairpilot.runtime.limits import LimiterState, limit_velocity, motion_limits
    from chairpilot.runtime.odometry import pose_update
    from chairpilot.runtime.tracker import tracker_step
    from chairpilot.runtime.trajectory import reference_at

    coeffs = drive_coeffs(design, "pid")
    lim = motion_limits(design.limits, design.geometry)
    d0 = drive_init(coeffs)
    A, B, C = sampled.A, sampled.B, sampled.C
    umax = sampled.u_max
    n, nk, ts = A.shape[0], coeffs.comp_A.shape[0], design.ts
    sl = {}
    k = 0
    for name, size in (("x", n), ("pose", 3), ("lim", 4), ("e1", 2), ("e2", 2), ("u", 2),
                       ("uc", 2), ("xk", nk), ("tlag", 2), ("env", 2), ("meas", 2), ("y", 2)):
        sl[name] = slice(k, k + size)
        k += size
    nstates = k

    def update(t, z, _u, params):
        g = {name: z[s] for name, s in sl.items()}
        ref = reference_at(traj, float(t))
        vt, wt = tracker_step(design.tracker, tuple(g["pose"]), ref)
        ls = LimiterState(*g["lim"])
        vc, wc, ls = limit_velocity(lim, ls, vt, wt, ts)
        st = DriveState(e1=g["e1"], e2=g["e2"], u=g["u"], u_chair=g["uc"], xk=g["xk"],
                        hidden=d0.hidden, output=d0.output, grad_hidden=d0.grad_hidden,
                        grad_output=d0.grad_output, t_lag=g["tlag"], env=g["env"],
                        grow_count=d0.grow_count, fallback=d0.fallback, reason=d0.reason)
        u, st = drive_step(coeffs, st, np.array([vc, wc]), g["meas"])
        x = A @ g["x"] + B @ np.clip(u, -umax, umax)
        y = C @ x
        meas = 0.5 * (g["y"] + y)
        pose = pose_update(tuple(g["pose"]), ts * meas[0], ts * meas[1])
        return np.concatenate([x, pose, [ls.v, ls.w, ls.a, ls.alpha], st.e1, st.e2, st.u,
                               st.u_chair, st.xk, st.t_lag, st.env, meas, y])

    def output(t, z, _u, params):
        return z[sl["pose"]]

    z0 = np.zeros(nstates)
    z0[sl["pose"]] = traj.start_pose
    sys = control.nlsys(update, output, inputs=1, outputs=3, states=nstates, dt=ts,
                        name="chair_loop")
    return sys, z0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--design", default=None)
    ap.add_argument("--plants", type=int, default=1000)
    ap.add_argument("--pc-plants", type=int, default=5)
    args = ap.parse_args(argv)
    import control
    from bench_montecarlo import trained_design

    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import family_plants
    from chairpilot.simulation.plant import SampledPlant
    from chairpilot.simulation.family import PlantFamily
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import door_trajectory

    design = trained_design(args.design)
    model = load_model()
    traj = door_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    fam = PlantFamily(design.plant, model.uncertainty)
    plants = family_plants(fam, n_corners=0, n_samples=args.plants, seed=3)
    sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    t = time.perf_counter()
    res = simulate_batch(design, sp, traj, controller="pid", tail_s=3.0, metrics=False)
    t_ours = time.perf_counter() - t
    steps = res.steps
    T = design.ts * np.arange(steps + 1)
    t_pc, finals = 0.0, []
    for i in range(min(args.pc_plants, args.plants)):
        one = SampledPlant.from_plant(plants[i], design.ts, u_max=design.limits.u_max)
        sys, z0 = nlsys_for(design, one, traj)
        t = time.perf_counter()
        r = control.input_output_response(sys, T, np.zeros((1, len(T))), X0=z0)
        t_pc += time.perf_counter() - t
        finals.append(np.asarray(r.outputs)[:, -1])
    m = len(finals)
    ours_final = res.pose[:m, -1]
    diff = float(np.max(np.abs(np.array(finals) - ours_final)))
    per_plant_pc = t_pc / m
    t_pc_all = per_plant_pc * args.plants
    print(f"closed loop: door path, PID drive, {steps} periods per plant, "
          f"{args.plants} plants")
    print(f"python-control input_output_response (nlsys, dt = {design.ts}): "
          f"{per_plant_pc:.2f} s per plant (timed on {m}) -> {t_pc_all:.1f} s for "
          f"{args.plants} plants")
    print(f"chairpilot batched runtime loop: {t_ours:.2f} s for {args.plants} plants "
          "(trajectories only, like python-control; metrics excluded on both sides)")
    print(f"speed-up: {t_pc_all / t_ours:.0f}x (target >= 50x); max |final pose difference| "
          f"over the {m} compared plants: {diff:.2e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
