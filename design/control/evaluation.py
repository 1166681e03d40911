"""Evaluation of the drive-level controllers on the FULL 2x2 chair with the compensator (S9).

Everything here runs the same code as the chair: the closed drive loop of
:mod:`chairpilot.simulation.drive_loop` (the runtime's :func:`chairpilot.runtime.drive.drive_step` on the exact sampled
chair of :mod:`chairpilot.simulation.plant`, batched over a stack of family plants), so that nominal and
family results come from one vectorised simulation per test.

* Time-domain tests (:func:`simulate_tests`): a velocity step and a ramp for each loop (the
  other loop's target stays at zero). Per plant: IAE of the excited loop [unit*s], overshoot
  [%], 2 % settling time [s], cross-coupling (peak |other output| [unit]), control effort
  (sum |du_chair| over the run, total variation of the chair's inputs).
* Stability and margins (:func:`stability_report`): for every plant of the family, the sampled
  closed loop (chair, compensator, incremental PID pair) is built as one state-space matrix and
  its spectral radius is computed; per loop, gain and phase margins and the sensitivity peak of
  ``L = C P_jj``. The neural controllers enter through their linearisation at zero error (an
  incremental PID with the gains of :func:`nn_equivalent_gains`); their nonlinear behaviour is
  checked by the simulations (bounded, converged at the end of each step).
* The neural loops away from zero error (:func:`nn_operating_margins`): the network's local
  linearisation ``K(x) = d du / d x`` at an input x is an incremental PID whose gains depend on
  x (tanh' < 1 where a neuron saturates). What is checked, exactly: the local linearisations at
  (a) every constant error ``|e| <= e_max`` of each loop on a grid (``x = scale * [0, e, 0]``,
  the operating points of a held error) and (b) the inputs x(k) the network actually met in the
  bounded nonlinear simulations of the evaluation (the commanded comfort steps, and the square
  and the door through the whole runtime loop on the nominal chair and seeded corners), the
  points whose local gains differ most from the zero-error ones; ``e_max`` is the largest error
  met in those runs. For each: the sensitivity peak on every evaluation plant, and the gain and
  phase margins at the worst point. It is a frozen-operating-point check (each local loop is
  linear time-invariant), not a proof of stability of the nonlinear loop; the nonlinear loop is
  checked by the simulations themselves (bounded, converged).
* Passenger comfort (:func:`comfort_report`, bounds in :mod:`chairpilot.design.control.bounds`): overshoot of a
  velocity step (the raw step of the tests and the commanded step through the runtime's motion
  limiter) and the chair's realised jerk on the commanded step, computed exactly from the
  continuous-time chair at both ends of every period (the jerk is continuous within a period,
  with time constants >= 0.1 s against Ts = 20 ms).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import NamedTuple

import numpy as np

from chairpilot.runtime.artefact import DriveDesign, NeuralWeights, PidPair
from chairpilot.runtime.drive import DriveCoeffs, drive_coeffs
from chairpilot.runtime.errors import ArtefactError
from chairpilot.runtime.limits import limit_velocity, limiter_init, motion_limits
from chairpilot.runtime.lti import mimo_tf_to_ss
from chairpilot.runtime.model import Plant
from chairpilot.simulation.drive_loop import DriveLoop, drive_loop_init, simulate_drive
from chairpilot.simulation.family import design_family, family_plants
from chairpilot.simulation.plant import SampledPlant, plant_init, plant_step

from chairpilot.design.control.comfort import COMFORT_AMPLITUDES, overshoot_pct
from chairpilot.design.control.bounds import (COMFORT_STEP, JERK_FACTOR, MS_MAX, MS_TOLERANCE, OVERSHOOT_BOUNDED,
                     OVERSHOOT_MAX_PCT)
from chairpilot.design.control.frequency import channel_responses, pid_basis

__all__ = [
    "nn_equivalent_gains",
    "closed_loop_matrix",
    "closed_loop_matrices",
    "spectral_radii",
    "stability_report",
    "reference_signals",
    "simulate_tests",
    "evaluate",
    "format_table",
    "target_check",
    "commanded_steps",
    "chair_jerk",
    "jerk_chairs",
    "JerkChairs",
    "jerk_maps",
    "comfort_report",
    "loop_comfort",
    "comfort_figures",
    "comfort_passed",
    "jerk_bounds",
    "bounds_check",
    "met_nn_inputs",
    "nn_local_gains",
    "nn_operating_margins",
    "TARGET_NOMINAL",
    "TARGET_FAMILY",
    "MIN_GAIN_MARGIN_DB",
    "MIN_PHASE_MARGIN_DEG",
]

MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 30.0
#                      than the evaluation's 400-point grid over its plants: 3 % allowance
SETTLE_BAND = 0.02
TARGET_NOMINAL = 1.0  # the target: NN IAE / best PID IAE on the nominal plant
TARGET_FAMILY = 1.2  # ... and on every plant of the family


def _trained_nn(design: DriveDesign) -> NeuralWeights:
    if design.nn is None:
        raise ArtefactError(f"{design.source}: nn: missing (run chairpilot train)")
    return design.nn


def _trained_pid(design: DriveDesign) -> PidPair:
    if design.pid is None:
        raise ArtefactError(f"{design.source}: pid: missing (run chairpilot train)")
    return design.pid


def nn_equivalent_gains(hidden, output, input_scale, ts: float) -> dict:
    """The incremental PID equal to the network's linearisation at zero error.

    ``du ~ sum_j (sum_i output_i hidden_ij) scale_j x_j`` (tanh'(0) = 1), so
    kp = K_0, ki = K_1 / ts, kd = K_2 ts with ``K = (output @ hidden) * scale``.
    """
    K = (np.asarray(output) @ np.asarray(hidden)) * np.asarray(input_scale)
    return {"kp": float(K[0]), "ki": float(K[1] / ts), "kd": float(K[2] * ts)}


def closed_loop_matrix(plant: SampledPlant, design: DriveDesign, gains: tuple[dict, dict]
                       ) -> np.ndarray:
    """State matrix of the sampled closed loop: chair, compensator K and the incremental PIDs.

    State ``[x_plant, x_comp, u(k-1), e(k-1), e(k-2)]``; the reference does not enter the
    state matrix (stability only).
    """
    return closed_loop_matrices([plant], design, gains)[0]


def closed_loop_matrices(plants: Sequence[SampledPlant], design: DriveDesign,
                         gains: tuple[dict, dict]) -> np.ndarray:
    """(N, n, n) the :func:`closed_loop_matrix` of each of the sampled ``plants`` (all of
    one state dimension), built as one stack."""
    ts = design.ts
    Ap = np.stack([p.A for p in plants])
    Bp = np.stack([p.B for p in plants])
    Cp = np.stack([p.C for p in plants])
    k = design.compensator
    Ak, Bk, Ck, Dk = (np.asarray(m, float) for m in (k.A, k.B, k.C, k.D))
    kp = np.array([g["kp"] for g in gains])
    ki = np.array([g["ki"] for g in gains])
    kd = np.array([g["kd"] for g in gains])
    a0 = np.diag(kp + ki * ts + kd / ts)  # on e(k)
    a1 = np.diag(-(kp + 2 * kd / ts))  # on e(k-1)
    a2 = np.diag(kd / ts)  # on e(k-2)
    N, n_p, n_k = len(plants), Ap.shape[1], Ak.shape[0]
    idx = np.cumsum([0, n_p, n_k, 2, 2, 2])
    n = idx[-1]
    # u(k) = up + a0 e + a1 e1 + a2 e2, e = -Cp xp (r = 0)
    U = np.zeros((N, 2, n))
    U[:, :, idx[0]:idx[1]] = -a0 @ Cp
    U[:, :, idx[2]:idx[3]] = np.eye(2)
    U[:, :, idx[3]:idx[4]] = a1
    U[:, :, idx[4]:idx[5]] = a2
    uc = Dk @ U
    uc[:, :, idx[1]:idx[2]] += Ck
    A = np.zeros((N, n, n))
    A[:, idx[0]:idx[1]] = Bp @ uc
    A[:, idx[0]:idx[1], idx[0]:idx[1]] += Ap
    A[:, idx[1]:idx[2]] = Bk @ U
    A[:, idx[1]:idx[2], idx[1]:idx[2]] += Ak
    A[:, idx[2]:idx[3]] = U
    A[:, idx[3]:idx[4], idx[0]:idx[1]] = -Cp
    A[:, idx[4]:idx[5], idx[3]:idx[4]] = np.eye(2)
    return A


def spectral_radii(plants: Sequence[SampledPlant], design: DriveDesign,
                   gains: tuple[dict, dict]) -> np.ndarray:
    """(N,) the spectral radius of the sampled closed loop (:func:`closed_loop_matrix`) on each
    of ``plants``: the plants of one state dimension as one stack, one eigenvalue call."""
    out = np.empty(len(plants))
    groups: dict[tuple, list[int]] = {}
    for i, p in enumerate(plants):
        groups.setdefault(p.A.shape, []).append(i)
    for idx in groups.values():
        A = closed_loop_matrices([plants[i] for i in idx], design, gains)
        out[idx] = np.max(np.abs(np.linalg.eigvals(A)), axis=-1)
    return out


def _margins(L: np.ndarray, w: np.ndarray) -> dict:
    from chairpilot.design.derivation.discretise import loop_margins

    m = loop_margins(L, w)
    m["ms"] = float(np.max(1.0 / np.abs(1.0 + L)))
    return m


def stability_report(design: DriveDesign, controllers: dict[str, tuple[dict, dict]],
                     plants: list[Plant]) -> dict:
    """Closed-loop stability and per-loop margins of every controller on every plant.

    Returns ``{name: {"stable_all": bool, "max_radius": float, "min_gm_db", "min_pm_deg",
    "max_ms": [v, w], "margins_ok": bool, "n_plants": int}}``.
    """
    ts = design.ts
    w = np.logspace(-2, np.log10(0.999 * np.pi / ts), 400)
    P = channel_responses(design, plants, w)
    basis = pid_basis(w, ts)
    sps = [SampledPlant.from_plant(p, ts, u_max=design.limits.u_max) for p in plants]
    out = {}
    for name, gains in controllers.items():
        radii = [float(r) for r in spectral_radii(sps, design, gains)]
        gms: list[float] = []
        pms: list[float] = []
        mss: list[list[float]] = [[], []]
        for j in range(2):
            x = np.array([gains[j]["kp"], gains[j]["ki"], gains[j]["kd"]])
            C = basis @ x
            for i in range(len(plants)):
                m = _margins(C * P[i, j], w)
                gms.append(m["gain_margin_db"] if m["gain_margin_db"] is not None else np.inf)
                pms.append(m["phase_margin_deg"] if m["phase_margin_deg"] is not None
                           else 180.0)
                mss[j].append(m["ms"])
        min_gm, min_pm = float(np.min(gms)), float(np.min(pms))
        out[name] = {"stable_all": bool(max(radii) < 1.0), "max_radius": float(max(radii)),
                     "min_gm_db": min_gm if np.isfinite(min_gm) else None,
                     "min_pm_deg": min_pm,
                     "max_ms": [float(max(mss[0])), float(max(mss[1]))],
                     "margins_ok": bool(min_gm >= MIN_GAIN_MARGIN_DB
                                        and min_pm >= MIN_PHASE_MARGIN_DEG),
                     "n_plants": len(plants)}
    return out


def reference_signals(design: DriveDesign, *, duration_s: float = 4.0) -> dict[str, np.ndarray]:
    """Targets (n, 2) of the four tests: step_v, step_w, ramp_v, ramp_w."""
    ts, lim = design.ts, design.limits
    n = int(round(duration_s / ts))
    t = np.arange(n) * ts
    out = {}
    for j, (name, size, rate) in enumerate((("v", 0.5 * lim.v_max, lim.a_max),
                                            ("w", 0.5 * lim.w_max, lim.alpha_max))):
        step = np.zeros((n, 2))
        step[5:, j] = size
        ramp = np.zeros((n, 2))
        ramp[:, j] = np.clip((t - 5 * ts) * 0.5 * rate, 0.0, size)
        out[f"step_{name}"] = step
        out[f"ramp_{name}"] = ramp
    return out


def _metrics(ys, us, targets, j: int, ts: float) -> dict[str, np.ndarray]:
    other = 1 - j
    e = targets[:, None, j] - ys[:, :, j]
    iae = np.sum(np.abs(e), axis=0) * ts
    final = targets[-1, j]
    over = overshoot_pct(ys[:, :, j], final)
    band = SETTLE_BAND * abs(final)
    outside = np.abs(ys[:, :, j] - final) > band
    last = np.where(outside.any(axis=0), len(ys) - np.argmax(outside[::-1], axis=0), 0)
    start = int(np.argmax(targets[:, j] != 0))
    settle = np.maximum(last - start, 0) * ts
    settled = ~outside[-1]
    settle = np.where(settled, settle, np.inf)
    coupling = np.max(np.abs(ys[:, :, other]), axis=0)
    effort = np.sum(np.abs(np.diff(us, axis=0)), axis=(0, 2))
    return {"iae": iae, "overshoot_pct": over, "settling_s": settle, "coupling": coupling,
            "effort": effort, "final_error": np.abs(e[-1])}


def simulate_tests(design: DriveDesign, controllers: dict, plants: list[Plant], *,
                   duration_s: float = 4.0) -> dict:
    """Run every test for every controller on every plant (index 0 = nominal).

    ``controllers``: name -> DriveCoeffs. Returns name -> test -> metric -> (n_plants,) array,
    plus ``fallback`` (number of plants whose neural loop fell back to the PID).
    """
    sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    sigs = reference_signals(design, duration_s=duration_s)
    out: dict = {}
    for name, coeffs in controllers.items():
        res = {}
        for test, tg in sigs.items():
            run = simulate_drive(DriveLoop(coeffs, sp), tg)
            ys = run.measured
            j = 0 if test.endswith("_v") else 1
            m = _metrics(ys, run.command, tg, j, design.ts)
            m["bounded"] = np.all(np.isfinite(ys), axis=(0, 2)) & (np.max(np.abs(ys), axis=(0, 2))
                                                               < 10.0)
            m["fallback"] = np.asarray(run.state.drive.fallback)
            res[test] = m
        out[name] = res
    return out


def commanded_steps(design: DriveDesign, *, duration_s: float = 5.0,
                    size: float = COMFORT_STEP, loops: tuple[int, ...] = (0, 1)
                    ) -> dict[str, np.ndarray]:
    """The commanded comfort steps: targets (n, 2) [m/s, rad/s] of ``step_v`` and ``step_w``
    (of the ``loops`` asked for: 0 = v, 1 = omega).

    A request of ``size`` x the loop's range (v_max, w_max) from sample 5 on, passed through the
    runtime's motion limiter (:func:`chairpilot.runtime.limits.limit_velocity` with the design's limits:
    acceleration and jerk limited), which is what the drive loops receive on the chair.
    """
    lim = motion_limits(design.limits, design.geometry)
    n = int(round(duration_s / design.ts))
    out = {}
    for j in loops:
        name = ("v", "w")[j]
        request = np.zeros(2)
        request[j] = size * (design.limits.v_max, design.limits.w_max)[j]
        state = limiter_init()
        targets = np.zeros((n, 2))
        for k in range(n):
            req = request if k >= 5 else np.zeros(2)
            v, w, state = limit_velocity(lim, state, float(req[0]), float(req[1]), design.ts)
            targets[k] = (v, w)
        out[f"step_{name}"] = targets
    return out


def jerk_maps(plants: list[Plant]) -> tuple[np.ndarray, np.ndarray]:
    """(C A^2, C A B) of each continuous chair, in the coordinates of its sampled model."""
    ss = [mimo_tf_to_ss(p.entries) for p in plants]
    return (np.stack([s.C @ s.A @ s.A for s in ss]), np.stack([s.C @ s.A @ s.B for s in ss]))


def chair_jerk(plants: list[Plant], command: np.ndarray, *, ts: float,
               u_max, chairs: "JerkChairs | None" = None) -> np.ndarray:
    """The largest realised jerk ``|d^2 y / dt^2|`` of each chair over a run: (N, 2).

    The continuous chairs ``plants`` (N, or one chair shared by the N runs of ``command``) are
    driven by the held inputs ``command`` (n, N, 2) (saturated at ``u_max`` as the chair does);
    the jerk of output y = (v, omega) is ``C A^2 x + C A B u`` (exact: the chair is strictly
    proper with relative degree 2, C B = 0), evaluated at both ends of every period
    [m/s^3, rad/s^3]. ``chairs``: :func:`jerk_chairs` of ``plants``, when made already.
    """
    command = np.asarray(command, float)
    n_runs = command.shape[1]
    sp, jx, ju = jerk_chairs(plants, ts=ts, u_max=u_max) if chairs is None else chairs
    if sp.n_plants is None:
        x = plant_init(sp, (n_runs,))
        jx, ju = np.broadcast_to(jx, (n_runs,) + jx.shape[1:]), np.broadcast_to(
            ju, (n_runs,) + ju.shape[1:])
    else:
        x = plant_init(sp)
    peak = np.zeros((n_runs, 2))
    for u in command:
        uu = np.clip(u, -sp.u_max, sp.u_max)
        held = np.einsum("nij,nj->ni", ju, uu)
        before = np.einsum("nij,nj->ni", jx, x) + held
        _, x = plant_step(sp, x, u)
        after = np.einsum("nij,nj->ni", jx, x) + held
        peak = np.maximum(peak, np.maximum(np.abs(before), np.abs(after)))
    return peak


class JerkChairs(NamedTuple):
    """The chairs of :func:`chair_jerk`: sampled (one plant alone, or a stack) and their
    :func:`jerk_maps`."""

    sampled: SampledPlant
    jx: np.ndarray
    ju: np.ndarray


def jerk_chairs(plants: list[Plant], *, ts: float, u_max, repeat: int = 1) -> JerkChairs:
    """``plants`` sampled for :func:`chair_jerk` with their :func:`jerk_maps` (one plant: that
    plant alone; more: their stack), the whole list ``repeat`` times over when > 1 (a stack
    of ``repeat`` x N chairs: several runs of each chair side by side)."""
    from chairpilot.simulation.batch import repeat_stack

    jx, ju = jerk_maps(plants)
    if len(plants) == 1 and repeat == 1:
        return JerkChairs(SampledPlant.from_plant(plants[0], ts, u_max=u_max), jx, ju)
    sp = repeat_stack(SampledPlant.stack(plants, ts, u_max=u_max), repeat)
    return JerkChairs(sp, np.concatenate([jx] * repeat), np.concatenate([ju] * repeat))


def jerk_bounds(design: DriveDesign) -> tuple[float, float]:
    """The comfort jerk bounds (v [m/s^3], omega [rad/s^3]): :data:`chairpilot.design.control.bounds.JERK_FACTOR`
    x the model's ``jerk_max`` and ``angular_jerk_max``."""
    lim = design.limits
    return (JERK_FACTOR * float(lim.jerk_max), JERK_FACTOR * float(lim.angular_jerk_max))


#: the comfort sweep's runs side by side in one batch, at most this many chairs (or candidates)
#: at once (past it a larger batch is no faster: measured, 960 candidates)
_BATCH_RUNS = 1024


def comfort_figures(design: DriveDesign, coeffs: DriveCoeffs, plants: list[Plant],
                    loop: int, *, amplitudes: tuple[float, ...] = COMFORT_AMPLITUDES
                    ) -> dict[str, np.ndarray]:
    """The comfort figures of one loop (0 = v, 1 = omega) on each of ``plants``: (N,) arrays,
    the largest over the step ``amplitudes`` (fractions of the loop's range,
    :data:`chairpilot.design.control.comfort.COMFORT_AMPLITUDES`: small steps show the overshoot that the
    saturation of large ones hides).

    ``overshoot_raw_pct`` on the raw step of each amplitude (the target jumps),
    ``overshoot_commanded_pct`` on the commanded step (the same request through the runtime's
    motion limiter, :func:`commanded_steps`), both :func:`chairpilot.design.control.comfort.overshoot_pct`, and
    ``jerk``, the chair's largest realised jerk on the commanded steps (:func:`chair_jerk`)
    [m/s^3 or rad/s^3]; ``by_amplitude``: (A, N) arrays of the three. With one plant,
    ``coeffs`` may carry per-run PID gains ((M, 2) kp, ki, kd): M candidates on that chair, in
    one batched run.
    """
    from chairpilot.simulation.batch import repeat_stack

    test = ("step_v", "step_w")[loop]
    ts, u_max = design.ts, design.limits.u_max
    by: dict[str, list[np.ndarray]] = {"overshoot_raw_pct": [], "overshoot_commanded_pct": [],
                                       "jerk": []}
    steps = []
    for a in amplitudes:
        cmd = commanded_steps(design, size=a, loops=(loop,))[test]
        raw = np.zeros_like(cmd)
        raw[5:, loop] = a * (design.limits.v_max, design.limits.w_max)[loop]
        steps.append((raw, cmd, float(raw[-1, loop])))
    # the steps of every amplitude (raw, then commanded) side by side on the batch axis, as
    # many at once as keep a run within _BATCH_RUNS chairs (or candidates)
    na = len(steps)
    candidates = len(plants) == 1 and np.ndim(coeffs.kp) == 2
    n = int(np.shape(coeffs.kp)[0]) if candidates else len(plants)
    sp = (SampledPlant.from_plant(plants[0], ts, u_max=u_max) if candidates
          else SampledPlant.stack(plants, ts, u_max=u_max))
    per = max(1, _BATCH_RUNS // n)
    targets = [r for r, _, _ in steps] + [c for _, c, _ in steps]
    measured, commands = [], []
    for a in range(0, 2 * na, per):
        group = targets[a:a + per]
        m = len(group)
        if candidates:
            tiled = replace(coeffs, kp=np.tile(coeffs.kp, (m, 1)),
                            ki=np.tile(coeffs.ki, (m, 1)), kd=np.tile(coeffs.kd, (m, 1)))
            loop_ = DriveLoop(tiled, sp)
            start = drive_loop_init(loop_, (m * n,))
        else:
            loop_, start = DriveLoop(coeffs, repeat_stack(sp, m)), None
        tg = np.concatenate([np.broadcast_to(t[:, None, :], (len(t), n, 2)) for t in group],
                            axis=1)
        run = simulate_drive(loop_, tg, state=start, learn=False)
        for i in range(m):
            measured.append(run.measured[:, i * n:(i + 1) * n, loop])
            commands.append(run.command[:, i * n:(i + 1) * n])
    jerk = []
    for a in range(0, na, per):
        group = commands[na + a:na + a + per]
        chairs = jerk_chairs(plants, ts=ts, u_max=u_max,
                             repeat=1 if candidates else len(group))
        peak = chair_jerk(plants, np.concatenate(group, axis=1), ts=ts, u_max=u_max,
                          chairs=chairs)
        jerk += [peak[i * n:(i + 1) * n, loop] for i in range(len(group))]
    for i, (_, _, final) in enumerate(steps):
        by["overshoot_raw_pct"].append(overshoot_pct(measured[i], final))
        by["overshoot_commanded_pct"].append(overshoot_pct(measured[na + i], final))
        by["jerk"].append(jerk[i])
    out: dict = {k: np.max(np.array(v), axis=0) for k, v in by.items()}
    out["by_amplitude"] = {k: np.array(v) for k, v in by.items()}
    out["amplitudes"] = tuple(float(a) for a in amplitudes)
    return out


def comfort_passed(design: DriveDesign, figures: dict[str, np.ndarray], loop: int, *,
                   margin: float = 1.0) -> np.ndarray:
    """Which entries of :func:`comfort_figures` meet the comfort bounds (bool array): the jerk
    bound, and the overshoot bound where it applies (:data:`chairpilot.design.control.bounds.OVERSHOOT_BOUNDED`);
    ``margin`` (<= 1) scales both bounds (a design's margin: the gate checks at 1)."""
    ok = figures["jerk"] <= margin * jerk_bounds(design)[loop]
    if OVERSHOOT_BOUNDED[loop]:
        bound = margin * OVERSHOOT_MAX_PCT
        ok = ok & ((figures["overshoot_raw_pct"] <= bound)
                   & (figures["overshoot_commanded_pct"] <= bound))
    return ok


def loop_comfort(design: DriveDesign, coeffs: DriveCoeffs, plants: list[Plant], loop: int
                 ) -> dict:
    """Comfort record of one loop (0 = v, 1 = omega) on ``plants`` (index 0: nominal).

    The figures of :func:`comfort_figures` on the nominal chair and the largest over
    ``plants``; ``passed``: on the nominal chair the jerk <= the bound (:func:`jerk_bounds`)
    and, for the loops of :data:`chairpilot.design.control.bounds.OVERSHOOT_BOUNDED` (both), both
    overshoots <= :data:`chairpilot.design.control.bounds.OVERSHOOT_MAX_PCT` (``overshoot_bound``:
    None where it does not apply).
    """
    f = comfort_figures(design, coeffs, plants, loop)
    by = f["by_amplitude"]
    sweep = {f"{a:g}": {"overshoot_raw_pct_nominal": float(by["overshoot_raw_pct"][i, 0]),
                        "overshoot_commanded_pct_nominal":
                            float(by["overshoot_commanded_pct"][i, 0]),
                        "overshoot_pct_family_max":
                            float(max(np.max(by["overshoot_raw_pct"][i]),
                                      np.max(by["overshoot_commanded_pct"][i]))),
                        "jerk_nominal": float(by["jerk"][i, 0])}
             for i, a in enumerate(f["amplitudes"])}
    return {"overshoot_raw_pct_nominal": float(f["overshoot_raw_pct"][0]),
            "overshoot_raw_pct_family_max": float(np.max(f["overshoot_raw_pct"])),
            "overshoot_commanded_pct_nominal": float(f["overshoot_commanded_pct"][0]),
            "overshoot_commanded_pct_family_max": float(np.max(f["overshoot_commanded_pct"])),
            "jerk_nominal": float(f["jerk"][0]), "jerk_family_max": float(np.max(f["jerk"])),
            "jerk_bound": jerk_bounds(design)[loop], "jerk_unit": ("m/s^3", "rad/s^3")[loop],
            "overshoot_bound": OVERSHOOT_MAX_PCT if OVERSHOOT_BOUNDED[loop] else None,
            "amplitudes": list(f["amplitudes"]), "by_amplitude": sweep,
            "passed": bool(comfort_passed(design, f, loop)[0])}


def comfort_report(design: DriveDesign, controllers: dict[str, DriveCoeffs],
                   plants: list[Plant]) -> dict:
    """Passenger comfort of each controller on velocity steps (bounds in :mod:`chairpilot.design.control.bounds`):
    ``{name: {"tests": {"step_v": ..., "step_w": ...}, "passed"}}`` with the figures of
    :func:`loop_comfort` for each loop."""
    out: dict = {}
    for name, coeffs in controllers.items():
        tests = {t: loop_comfort(design, coeffs, plants, j)
                 for j, t in enumerate(("step_v", "step_w"))}
        out[name] = {"tests": tests, "passed": all(t["passed"] for t in tests.values())}
    return out


def nn_local_gains(hidden, output, input_scale, x: np.ndarray, ts: float) -> np.ndarray:
    """The incremental-PID gains (M, 3) = [kp, ki, kd] of the network's local linearisation
    at the (scaled) inputs ``x`` (M, 3): ``d du / d [e - e1, e, e - 2 e1 + e2] =
    sum_i output_i tanh'(hidden_i . x) hidden_i * input_scale``; at x = 0 these are
    :func:`nn_equivalent_gains`."""
    H, o, sc = (np.asarray(a, float) for a in (hidden, output, input_scale))
    d = 1.0 - np.tanh(np.atleast_2d(x) @ H.T) ** 2  # (M, H)
    K = (d * o) @ H * sc
    return np.stack([K[:, 0], K[:, 1] / ts, K[:, 2] * ts], axis=1)


def nn_operating_margins(design: DriveDesign, plants: list[Plant],
                         met_inputs: tuple[np.ndarray, np.ndarray], *, n_grid: int = 11,
                         n_met: int = 120, n_freq: int = 200) -> dict:
    """Margins of the neural loops' local linearisations over the operating points they met.

    Parameters
    ----------
    met_inputs : (X_v, X_w), each (M_j, 3)
        the scaled network inputs met in the nonlinear simulations (module docstring).

    Returns
    -------
    dict
        per loop ``{"e_max", "n_points", "max_ms", "worst", "min_gm_db", "min_pm_deg",
        "kp_range", "ki_range"}`` (``worst``: the operating point of the largest sensitivity
        peak, its error terms and gains), and ``max_radius``/``stable_all`` of the sampled
        closed loop of the two worst local linearisations together, ``max_ms`` (v, w),
        ``passed`` (every peak <= Ms bound x 1.03, margins >= 6 dB / 30 deg, stable) and
        ``checked`` (what was checked, in words).
    """
    ts = design.ts
    nn = _trained_nn(design)
    nets = ((nn.v.hidden, nn.v.output, nn.v.input_scale), (nn.w.hidden, nn.w.output,
                                                           nn.w.input_scale))
    w = np.logspace(-2, np.log10(0.999 * np.pi / ts), n_freq)
    P = channel_responses(design, plants, w)
    basis = pid_basis(w, ts)
    sps = [SampledPlant.from_plant(p, ts, u_max=design.limits.u_max) for p in plants]
    out: dict = {}
    worst_gains = []
    for j, name in enumerate(("v", "w")):
        H, o, sc = (np.asarray(a, float) for a in nets[j])
        X = np.atleast_2d(np.asarray(met_inputs[j], float))
        e_max = float(np.max(np.abs(X[:, 1])) / sc[1]) if X.size else 0.0
        grid = np.zeros((n_grid, 3))
        grid[:, 1] = np.linspace(0.0, e_max, n_grid) * sc[1]
        g0 = nn_local_gains(H, o, sc, np.zeros((1, 3)), ts)[0]
        if len(X) > n_met:  # the met points whose local gains differ most from zero error
            dev = np.max(np.abs(nn_local_gains(H, o, sc, X, ts) - g0) / (np.abs(g0) + 1e-9),
                         axis=1)
            X = X[np.argsort(dev)[-n_met:]]
        pts = np.vstack([grid, X])
        gains = nn_local_gains(H, o, sc, pts, ts)
        ms = np.empty(len(pts))
        for a in range(0, len(pts), 32):
            C = gains[a:a + 32] @ basis.T  # (m, F)
            ms[a:a + 32] = np.max(1.0 / np.abs(1.0 + P[None, :, j, :] * C[:, None, :]),
                                  axis=(1, 2))
        i = int(np.argmax(ms))
        Cw = basis @ gains[i]
        gms, pms = [], []
        for q in range(len(plants)):
            m = _margins(Cw * P[q, j], w)
            gms.append(m["gain_margin_db"] if m["gain_margin_db"] is not None else np.inf)
            pms.append(m["phase_margin_deg"] if m["phase_margin_deg"] is not None else 180.0)
        worst_gains.append({"kp": float(gains[i, 0]), "ki": float(gains[i, 1]),
                            "kd": float(gains[i, 2])})
        min_gm = float(np.min(gms))
        out[name] = {"e_max": e_max, "n_points": int(len(pts)), "max_ms": float(ms[i]),
                     "worst": {"e": float(pts[i, 1] / sc[1]), "de": float(pts[i, 0] / sc[0]),
                               "d2e": float(pts[i, 2] / sc[2]), **worst_gains[-1]},
                     "min_gm_db": min_gm if np.isfinite(min_gm) else None,
                     "min_pm_deg": float(np.min(pms)),
                     "kp_range": [float(gains[:, 0].min()), float(gains[:, 0].max())],
                     "ki_range": [float(gains[:, 1].min()), float(gains[:, 1].max())]}
    radius = float(np.max(spectral_radii(sps, design, (worst_gains[0], worst_gains[1]))))
    gm_ok = all(out[k]["min_gm_db"] is None or out[k]["min_gm_db"] >= MIN_GAIN_MARGIN_DB
                for k in ("v", "w"))
    pm_ok = all(out[k]["min_pm_deg"] >= MIN_PHASE_MARGIN_DEG for k in ("v", "w"))
    ms_ok = all(out[k]["max_ms"] <= MS_MAX * (1.0 + MS_TOLERANCE) for k in ("v", "w"))
    out.update({"max_radius": radius, "stable_all": bool(radius < 1.0),
                "max_ms": [out["v"]["max_ms"], out["w"]["max_ms"]],
                "passed": bool(radius < 1.0 and gm_ok and pm_ok and ms_ok),
                "checked": ("local linearisation d du/dx of each network at constant errors "
                            "|e| <= e_max (grid) and at the inputs it met in the nonlinear "
                            "runs (commanded steps on every plant; square and door, whole "
                            "runtime loop, nominal chair and seeded corners): sensitivity "
                            "peak on every plant, margins at the worst point; frozen "
                            "operating points, not a proof for the nonlinear loop")})
    return out


def met_nn_inputs(design: DriveDesign, coeffs: DriveCoeffs, plants: list[Plant], *,
                  n_corners_paths: int = 4, square_part: float = 0.35
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The scaled network inputs (X_v, X_w) met in nonlinear runs of the neural pair.

    The commanded comfort steps on every plant of ``plants``, and the square and the door
    (the whole runtime loop: tracker, limits, drive, measured as the period mean) on the
    nominal chair and the first ``n_corners_paths`` other plants. Of the square, the first
    ``square_part`` of its duration: the start, the first side and the first rounded corner
    (its four sides and corners are the same manoeuvre, so the loops meet the same errors).
    """
    from chairpilot.runtime.drive import nn_inputs
    from chairpilot.runtime.trajectory import door_trajectory, square_trajectory
    from chairpilot.simulation.batch import batch_init, batch_loop, batch_reference, batch_step

    sc = coeffs.input_scale
    pts: list[list[np.ndarray]] = [[], []]
    sp = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
    for test, tg in commanded_steps(design).items():
        run = simulate_drive(DriveLoop(coeffs, sp), tg, learn=False)
        e = tg[:, None, :] - run.measured  # (n, N, 2)
        e1 = np.concatenate([np.zeros_like(e[:1]), e[:-1]])
        e2 = np.concatenate([np.zeros_like(e[:2]), e[:-2]])
        for j in range(2):
            pts[j].append(nn_inputs(sc[j], e[..., j], e1[..., j], e2[..., j]).reshape(-1, 3))
    few = plants[:1 + n_corners_paths]
    wb = design.geometry.wheelbase
    for traj, part in ((square_trajectory(limits=design.limits, wheelbase=wb), square_part),
                       (door_trajectory(limits=design.limits, wheelbase=wb,
                                         footprint=design.footprint), 1.0)):
        loop = batch_loop(design, few, controller="nn", adapt=False)
        state = batch_init(loop, traj.start_pose)
        for k in range(int(np.ceil(part * traj.duration / design.ts))):
            drive = state.drive.drive
            # the reference as the chair's loop feeds it (its speed led by the drive's lag)
            step, nxt = batch_step(loop, state, batch_reference(loop, traj, k * design.ts))
            e = step.limited - state.drive.measured
            for j in range(2):
                pts[j].append(nn_inputs(sc[j], e[:, j], drive.e1[:, j], drive.e2[:, j]))
            state = nxt
    return tuple(np.vstack(p) for p in pts)  # type: ignore[return-value]


def evaluate(design: DriveDesign, *, seed: int = 0, n_corners: int = 64, n_samples: int = 32,
             duration_s: float = 4.0) -> dict:
    """Full evaluation: NN (frozen weights, linearised for S9) vs both PID designs.

    ``design`` must contain ``nn`` and ``pid`` (with ``pid.designs`` root_locus and
    robust_cvxpy). Returns a JSON-friendly dict: ``stability``, ``table`` (rows), ``plants``.
    """
    plants = family_plants(design_family(design), n_corners=n_corners, n_samples=n_samples,
                           seed=seed, include_nominal=True)
    ts = design.ts
    nn = _trained_nn(design)
    designs = _trained_pid(design).designs or {}
    base = drive_coeffs(design, "pid")
    coeffs = {"nn": drive_coeffs(design, "nn", adapt=False)}
    lin = {"nn": (nn_equivalent_gains(nn.v.hidden, nn.v.output, nn.v.input_scale, ts),
                  nn_equivalent_gains(nn.w.hidden, nn.w.output, nn.w.input_scale, ts))}
    for name in ("root_locus", "robust_cvxpy"):
        if name in designs:
            g = designs[name]
            gv = {k: float(getattr(g.v, k)) for k in ("kp", "ki", "kd")}
            gw = {k: float(getattr(g.w, k)) for k in ("kp", "ki", "kd")}
            lin[f"pid_{name}"] = (gv, gw)
            coeffs[f"pid_{name}"] = replace(base, kp=np.array([gv["kp"], gw["kp"]]),
                                            ki=np.array([gv["ki"], gw["ki"]]),
                                            kd=np.array([gv["kd"], gw["kd"]]))
    stab = stability_report(design, lin, plants)
    sims = simulate_tests(design, coeffs, plants, duration_s=duration_s)
    comfort = comfort_report(design, coeffs, plants)
    local = nn_operating_margins(design, plants, met_nn_inputs(design, coeffs["nn"], plants))
    bounds = bounds_check(design, stab, comfort, local)
    rows = []
    for name, res in sims.items():
        for test, m in res.items():
            rows.append({
                "controller": name, "test": test,
                "iae_nominal": float(m["iae"][0]), "iae_family_max": float(np.max(m["iae"])),
                "overshoot_pct_nominal": float(m["overshoot_pct"][0]),
                "overshoot_pct_family_max": float(np.max(m["overshoot_pct"])),
                "settling_s_nominal": _fin(m["settling_s"][0]),
                "settling_s_family_max": _fin(np.max(m["settling_s"])),
                "coupling_nominal": float(m["coupling"][0]),
                "coupling_family_max": float(np.max(m["coupling"])),
                "effort_nominal": float(m["effort"][0]),
                "bounded_all": bool(np.all(m["bounded"])),
                "converged_all": bool(np.all(m["final_error"] < 0.05 * (
                    design.limits.v_max if test.endswith("_v") else design.limits.w_max))),
                "fallbacks": int(np.sum(m["fallback"])),
                "_iae": m["iae"],
            })
    eligible = [n for n in coeffs if n.startswith("pid_") and bounds[n]["passed"]]
    ratios = _nn_ratios(rows, eligible or None)
    for r in rows:
        r.pop("_iae")
    return {"stability": stab, "table": rows, "nn_vs_best_pid": ratios,
            "target": target_check(ratios),
            "n_plants": len(plants), "plants": {"nominal": 1, "corners": n_corners,
                                                "samples": n_samples, "seed": seed},
            "bounds": bounds, "comfort": comfort, "nn_operating_points": local,
            "best_pid_among": eligible or sorted(n for n in coeffs if n.startswith("pid_"))}


def bounds_check(design: DriveDesign, stability: dict, comfort: dict, local: dict) -> dict:
    """Each controller against the design bounds (:mod:`chairpilot.design.control.bounds`), one record each.

    ``{name: {"ms_max", "ms_bound", "ms_ok", "margins_ok", "comfort_ok", "passed"}}``; for
    the neural pair the sensitivity peak is the largest over its operating points
    (:func:`nn_operating_margins`), not only at zero error.
    """
    out = {}
    bound = MS_MAX * (1.0 + MS_TOLERANCE)
    for name, s in stability.items():
        ms = max(s["max_ms"])
        margins = bool(s["margins_ok"])
        if name == "nn":
            ms = max(ms, max(local["max_ms"]))
            margins = margins and bool(local["passed"])
        c = comfort.get(name, {}).get("passed", False)
        out[name] = {"ms_max": float(ms), "ms_bound": MS_MAX, "ms_allowed": bound,
                     "ms_ok": bool(ms <= bound), "margins_ok": margins, "comfort_ok": bool(c),
                     "passed": bool(ms <= bound and margins and c and s["stable_all"])}
    return out


def _fin(x) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _nn_ratios(rows, among: list[str] | None = None) -> dict:
    """Per test: NN IAE / best PID IAE on the nominal plant and the worst ratio per plant.

    ``among``: the PID designs to compare with (default: every ``pid_*``; :func:`evaluate`
    passes those that meet the same bounds as the NN).
    """
    out = {}
    by: dict = {}
    for r in rows:
        by.setdefault(r["test"], {})[r["controller"]] = r["_iae"]
    for test, d in by.items():
        if "nn" not in d:
            continue
        pids = [v for k, v in d.items() if k.startswith("pid_") and (among is None
                                                                    or k in among)]
        if not pids:
            continue
        best = np.min(np.stack(pids), axis=0)  # best PID per plant
        ratio = d["nn"] / best
        out[test] = {"nominal": float(ratio[0]), "family_max": float(np.max(ratio))}
    return out


def target_check(ratios: dict, *, nominal: float = TARGET_NOMINAL,
                 family: float = TARGET_FAMILY) -> dict:
    """The target of the neural pair on the measured ratios: ``{"nominal", "family", "met",
    "failing"}``.

    ``met`` is True when every test's nominal ratio is <= ``nominal`` and its family maximum
    <= ``family``; ``failing`` lists the tests that miss it (empty ratios: not met).
    """
    failing = sorted(t for t, v in ratios.items()
                     if v["nominal"] > nominal or v["family_max"] > family)
    return {"nominal": nominal, "family": family, "met": bool(ratios) and not failing,
            "failing": failing}


def format_table(result: dict) -> str:
    """The evaluation as a fixed-width text table (one line per controller and test)."""
    hdr = (f"{'controller':<20} {'test':<7} {'IAE nom':>8} {'IAE max':>8} {'OS% nom':>8} "
           f"{'Ts nom':>7} {'Ts max':>7} {'coupl':>7} {'effort':>7} {'fb':>3}")
    lines = [hdr, "-" * len(hdr)]

    def f(x, p=3):
        return "   inf" if x is None else f"{x:.{p}f}"
    for r in result["table"]:
        lines.append(f"{r['controller']:<20} {r['test']:<7} {r['iae_nominal']:>8.4f} "
                     f"{r['iae_family_max']:>8.4f} {r['overshoot_pct_nominal']:>8.2f} "
                     f"{f(r['settling_s_nominal'], 2):>7} {f(r['settling_s_family_max'], 2):>7} "
                     f"{r['coupling_nominal']:>7.4f} {r['effort_nominal']:>7.3f} "
                     f"{r['fallbacks']:>3}")
    lines.append("")
    lines.append(f"{'controller':<20} {'stable':>6} {'radius':>7} {'GM dB':>7} {'PM deg':>7} "
                 f"{'Ms v':>6} {'Ms w':>6}   (over {result['n_plants']} plants)")
    for name, s in result["stability"].items():
        gm = "inf" if s["min_gm_db"] is None else f"{s['min_gm_db']:.1f}"
        lines.append(f"{name:<20} {str(s['stable_all']):>6} {s['max_radius']:>7.4f} {gm:>7} "
                     f"{s['min_pm_deg']:>7.1f} {s['max_ms'][0]:>6.2f} {s['max_ms'][1]:>6.2f}")
    lines.extend(_comfort_lines(result))
    if result.get("nn_vs_best_pid"):
        lines.append("")
        lines.append("NN IAE / best PID IAE: " + ", ".join(
            f"{t} {v['nominal']:.2f} (family max {v['family_max']:.2f})"
            for t, v in result["nn_vs_best_pid"].items()))
        if result.get("best_pid_among"):
            lines.append("(best PID among: " + ", ".join(result["best_pid_among"]) + ")")
        tg = result.get("target") or target_check(result["nn_vs_best_pid"])
        lines.append(f"target: nominal <= {tg['nominal']:.2f} and family <= "
                     f"{tg['family']:.2f}: " + ("met" if tg["met"] else
                                                 "NOT met (" + ", ".join(tg["failing"]) + ")"))
    return "\n".join(lines)


def _comfort_lines(result: dict) -> list[str]:
    """The comfort table, the NN's operating-point margins and the bounds (format_table)."""
    lines: list[str] = []
    comfort = result.get("comfort")
    if comfort:
        loops = " and ".join(k for j, k in enumerate(("v", "omega")) if OVERSHOOT_BOUNDED[j])
        lines += ["", f"comfort on velocity steps (bounds on the nominal chair at every step "
                      f"size: {loops} overshoot <= {OVERSHOOT_MAX_PCT:g} % raw and commanded, "
                      "realised jerk <= the model's jerk limits; the largest over the sizes)",
                  f"{'controller':<20} {'test':<7} {'OS raw':>7} {'OS cmd':>7} "
                  f"{'fam raw':>8} {'fam cmd':>8} {'jerk':>6} {'jerk max':>8} {'bound':>6} ok"]
        for name, c in comfort.items():
            for test, r in c["tests"].items():
                lines.append(
                    f"{name:<20} {test:<7} {r['overshoot_raw_pct_nominal']:>7.1f} "
                    f"{r['overshoot_commanded_pct_nominal']:>7.1f} "
                    f"{r['overshoot_raw_pct_family_max']:>8.1f} "
                    f"{r['overshoot_commanded_pct_family_max']:>8.1f} "
                    f"{r['jerk_nominal']:>6.2f} {r['jerk_family_max']:>8.2f} "
                    f"{r['jerk_bound']:>6.1f} {'yes' if r['passed'] else 'NO'}")
    local = result.get("nn_operating_points")
    if local:
        lines += ["", "NN margins away from zero error: " + local["checked"]]
        for k, unit in (("v", "m/s"), ("w", "rad/s")):
            r = local[k]
            gm = "inf" if r["min_gm_db"] is None else f"{r['min_gm_db']:.1f}"
            lines.append(f"  {k}: |e| up to {r['e_max']:.3f} {unit}, {r['n_points']} points: "
                         f"Ms max {r['max_ms']:.2f} (at e {r['worst']['e']:+.3f}, kp "
                         f"{r['worst']['kp']:.2f}, ki {r['worst']['ki']:.2f}), GM {gm} dB, "
                         f"PM {r['min_pm_deg']:.1f} deg; ki over the points "
                         f"{r['ki_range'][0]:.2f}..{r['ki_range'][1]:.2f}")
        lines.append(f"  worst points together: radius {local['max_radius']:.4f} "
                     f"({'stable' if local['stable_all'] else 'UNSTABLE'})")
    bounds = result.get("bounds")
    if bounds:
        lines += ["", f"design bounds (Ms <= {MS_MAX:g}, allowed {MS_MAX * (1 + MS_TOLERANCE):.3f} "
                      "on the evaluation grid; margins; comfort):"]
        for name, b in bounds.items():
            lines.append(f"  {name:<20} Ms {b['ms_max']:.3f} {'ok' if b['ms_ok'] else 'OVER'}, "
                         f"margins {'ok' if b['margins_ok'] else 'LOW'}, comfort "
                         f"{'ok' if b['comfort_ok'] else 'NOT met'}: "
                         f"{'passed' if b['passed'] else 'FAILED'}")
    return lines
