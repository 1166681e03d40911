"""PID baselines for the two decoupled velocity loops, designed by the toolbox.

Both designs are for the runtime's incremental PID (docs/architecture.md),
``du = kp (e - e1) + ki ts e + (kd / ts)(e - 2 e1 + e2)``, i.e. the discrete controller

    C(z) = [(kp + ki ts + kd/ts) z^2 - (kp + 2 kd/ts) z + kd/ts] / (z (z - 1)),

acting on the SAMPLED channel (the ZOH-discretised decoupled plant, which carries the hold's
delay).

(a) Root locus (:func:`root_locus_pid`). Specification: every closed-loop pole with damping
    ratio ``zeta >= 0.7`` (overshoot below ~5 %), and the largest loop gain that keeps them
    there (the classic intersection of the locus with the zeta = 0.7 line: the fastest
    response at that damping); the 2 % settling time ``4 / (zeta w_n)`` of the slowest pole
    is reported. Structure: a PI whose zero
    cancels the slow pole of the channel's discrete plant, so ``L(z) = K (b1 z + b2) /
    ((z - 1)(z - z2))``; the gain K is swept along the locus and the closed-loop roots are
    computed directly (``numpy.roots``), which is the root locus without plotting it.

(b) Robust convex synthesis (:func:`robust_pid`, cvxpy). For every plant of the uncertainty
    family (corners, a seeded subset when there are many, seeded samples, and the nominal),
    compensated by the NOMINAL discrete D V, each channel's loop ``L_i = C P_i`` (P_i the
    diagonal entry of the sampled ``G_i K``) is linear in (kp, ki, kd). Goal: maximise the
    integral gain ki subject to the sensitivity bound ``|S_i(e^{jwT})| = 1 / |1 + L_i| <= Ms``
    for every plant and every frequency of a grid, and a bound on the controller's gain at the
    Nyquist frequency (noise). The non-convex ``|1 + L| >= 1/Ms`` is replaced by its standard
    linearisation around a feasible controller C0 (``Re[conj(1 + L0) (1 + L)] / |1 + L0| >=
    1/Ms``, an inner approximation: any solution is feasible, and the Nyquist curves move along
    a segment that never crosses the -1 disc, so closed-loop stability is kept); the problem is
    re-solved around the new controller a few times.

:func:`design_pids` runs both, checks both against the family, and chooses the artefact's pair.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.simulation.family import design_family, family_plants

from chairpilot.design.control.bounds import INTEGRAL_TIME_MAX_S, MS_MAX
from chairpilot.design.control.frequency import channel_responses, pid_basis
from chairpilot.design.errors import TrainingError

__all__ = [
    "PidDesign",
    "pid_tf",
    "closed_loop_poles",
    "root_locus_pid",
    "channel_responses",
    "robust_pid",
    "design_pids",
    "comfort_pid",
    "pid_pair_coeffs",
    "ZETA_MIN",
    "MS_MAX",
    "COMFORT_DESIGN_MARGIN",
]

ZETA_MIN = 0.7
#: the comfort search designs each loop to this share of the comfort bounds: it checks one loop
#: with the other loop's free robust gains, the gate the pair with both loops' chosen ones, and
#: the other loop's residual coupling moves the figures (measured on the strong-coupling chair:
#: the v loop's raw overshoot 9.9991 % in the search, 10.0007 % in the gate)
COMFORT_DESIGN_MARGIN = 0.97
# MS_MAX: the sensitivity-peak bound of the robust synthesis over the family, the one constant of
# chairpilot.design.control.bounds that the neural pair is trained with too. Measured on the 10 m square (nominal
# plant, with the design's reference feed-forward, before the comfort bound): Ms 1.6 -> max
# cross-track 2.29 cm, 1.7 -> 2.03 cm, 1.8 -> 1.85 cm.


@dataclass(frozen=True)
class PidDesign:
    """One channel's PID: gains and the design's own figures."""

    kp: float
    ki: float  # [1/s]
    kd: float  # [s]
    method: str
    notes: dict

    def gains(self) -> dict:
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd}


def pid_tf(kp: float, ki: float, kd: float, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Numerator and denominator of C(z) in descending powers of z."""
    return (np.array([kp + ki * ts + kd / ts, -(kp + 2.0 * kd / ts), kd / ts]),
            np.array([1.0, -1.0, 0.0]))


def closed_loop_poles(b, a, kp: float, ki: float, kd: float, ts: float) -> np.ndarray:
    """Poles of the unity-feedback loop of C(z) with the discrete plant (b, a) (z^-1 form)."""
    nc, dc = pid_tf(kp, ki, kd, ts)
    bz = np.asarray(b, float)  # b0 + b1 z^-1 + ... == (b0 z^n + ...)/z^n
    az = np.asarray(a, float)
    n = max(len(bz), len(az))
    bz = np.concatenate([bz, np.zeros(n - len(bz))])
    az = np.concatenate([az, np.zeros(n - len(az))])
    char = np.polyadd(np.polymul(dc, az), np.polymul(nc, bz))
    return np.roots(np.trim_zeros(char, "f"))


def _locus_poles(b, a, kp: np.ndarray, ki: np.ndarray, ts: float) -> np.ndarray:
    """Closed-loop poles of :func:`closed_loop_poles` (kd = 0) for many gain pairs at once:
    (len(kp), order), from the eigenvalues of the characteristic polynomials' companion
    matrices (monic: the plant is strictly proper)."""
    n = max(len(b), len(a))
    bz = np.concatenate([np.asarray(b, float), np.zeros(n - len(b))])
    az = np.concatenate([np.asarray(a, float), np.zeros(n - len(a))])
    base = np.convolve([1.0, -1.0, 0.0], az)
    c_kp = np.convolve([1.0, -1.0, 0.0], bz)  # kp (z^2 - z) b(z)
    c_ki = np.convolve([ts, 0.0, 0.0], bz)  # ki ts z^2 b(z)
    char = base[None, :] + kp[:, None] * c_kp[None, :] + ki[:, None] * c_ki[None, :]
    char = char / char[:, :1]
    m = char.shape[1] - 1
    comp = np.zeros((len(kp), m, m))
    comp[:, 0, :] = -char[:, 1:]
    comp[:, 1:, :-1] = np.eye(m - 1)
    return np.linalg.eigvals(comp)


def _zeta_settle(poles: np.ndarray, ts: float) -> tuple[float, float]:
    """Smallest damping ratio and the slowest 2 % settling time [s] of discrete poles."""
    zs = []
    settle = 0.0
    for p in poles:
        if abs(p) < 1e-12:
            continue
        s = np.log(complex(p)) / ts
        wn = abs(s)
        zs.append(-s.real / wn if wn > 0 else 1.0)
        settle = max(settle, 4.0 / max(-s.real, 1e-12))
    return (min(zs) if zs else 1.0), settle


def root_locus_pid(b, a, ts: float, *, zeta_min: float = ZETA_MIN, n_gains: int = 4000
                   ) -> PidDesign:
    """Root-locus PI on one sampled channel (module docstring, design (a))."""
    b = np.asarray(b, float)
    a = np.asarray(a, float)
    poles = np.roots(a)
    if np.any(np.abs(poles) >= 1.0):
        raise TrainingError("a decoupled discrete channel is unstable; no root-locus PID")
    real = poles[np.abs(poles.imag) < 1e-9].real
    z1 = float(np.max(real)) if real.size else float(np.max(np.abs(poles)))  # slow pole
    dc = b.sum() / a.sum()
    k_hi = 50.0 / abs(dc)
    gains = np.linspace(k_hi / n_gains, k_hi, n_gains) * np.sign(dc)
    poles = _locus_poles(b, a, gains * z1, gains * (1.0 - z1) / ts, ts)  # (n_gains, m)
    unstable = np.flatnonzero(np.max(np.abs(poles), axis=1) >= 1.0)
    n_ok = int(unstable[0]) if unstable.size else n_gains  # the locus up to instability
    zetas = np.array([_zeta_settle(pl, ts)[0] for pl in poles[:n_ok]])
    inside = np.flatnonzero(zetas >= zeta_min)
    if not inside.size:
        raise TrainingError(f"no root-locus gain reaches damping {zeta_min} on a channel")
    i = int(inside[-1])  # the largest gain whose poles all stay inside the zeta cone
    K = float(gains[i])
    kp, ki = K * z1, K * (1.0 - z1) / ts
    zeta, settle = _zeta_settle(poles[i], ts)
    return PidDesign(kp=abs(kp), ki=abs(ki), kd=0.0, method="root_locus",
                     notes={"spec": f"all closed-loop poles zeta >= {zeta_min} (largest gain)",
                            "cancelled_pole_z": z1, "loop_gain": K, "zeta": zeta,
                            "settling_time_s": settle})


def robust_pid(P: np.ndarray, w: np.ndarray, ts: float, start: PidDesign, *,
               ms: float = MS_MAX, hf_gain_factor: float = 3.0, iterations: int = 6,
               ki_per_kp: float | None = None, kp_max: float | None = None,
               hf_max: float | None = None) -> PidDesign:
    """Robust convex PID on one channel (module docstring, design (b)).

    Parameters
    ----------
    P : (n_plants, len(w)) complex
        the channel's frequency responses over the family.
    start : PidDesign
        a feasible (stabilising) controller to linearise around (scaled down until feasible).
    ki_per_kp : float, optional
        the comfort constraint ``ki <= ki_per_kp * kp`` [1/s] (a linear constraint: the
        integral action's corner frequency; :func:`design_pids` chooses it).
    kp_max : float, optional
        the comfort constraint ``kp <= kp_max``.
    hf_max : float, optional
        the Nyquist-frequency gain bound (default: ``hf_gain_factor`` x the start's).
    """
    import cvxpy as cp

    basis = pid_basis(w, ts)
    x0 = np.array([start.kp, start.ki, start.kd])
    hf = np.array([1.0, ts / 2.0, 2.0 / ts])  # C(-1) = kp + ki ts / 2 + 2 kd / ts
    if hf_max is None:
        hf_max = hf_gain_factor * float(hf @ x0)
    if ki_per_kp is not None and x0[1] > ki_per_kp * x0[0]:
        x0 = np.array([x0[0], ki_per_kp * x0[0], x0[2]])  # a start inside the constraint

    def peak(x):
        L = P * (basis @ x)[None, :]
        return float(np.max(1.0 / np.abs(1.0 + L)))

    scale = 1.0
    while peak(x0 * scale) > ms and scale > 1e-3:
        scale *= 0.8
    x0 = x0 * scale
    if peak(x0) > ms:
        raise TrainingError(f"no feasible start for the robust PID (|S| <= {ms})")
    history = []
    x = x0
    for _ in range(iterations):
        L0 = P * (basis @ x)[None, :]
        u0 = np.conj(1.0 + L0) / np.abs(1.0 + L0)  # unit phasors
        var = cp.Variable(3)
        # Re[u0 (1 + P basis var)] >= 1/ms for all plants and frequencies
        M = (u0[:, :, None] * P[:, :, None] * basis[None, :, :]).reshape(-1, 3)
        c0 = u0.reshape(-1)
        cons = [np.real(c0) + np.real(M) @ var >= 1.0 / ms, var >= 0, hf @ var <= hf_max]
        if ki_per_kp is not None:
            cons.append(var[1] <= ki_per_kp * var[0])
        if kp_max is not None:
            cons.append(var[0] <= kp_max)
        prob = cp.Problem(cp.Maximize(var[1]), cons)
        try:
            prob.solve()
        except cp.error.SolverError as exc:
            raise TrainingError(f"robust PID synthesis failed: {exc}") from None
        if var.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
            break
        xn = np.maximum(np.asarray(var.value, float), 0.0)
        if peak(xn) > ms * (1 + 1e-6):  # numerical safety: keep the last verified one
            break
        history.append({"kp": float(xn[0]), "ki": float(xn[1]), "kd": float(xn[2]),
                        "ms": peak(xn)})
        if np.linalg.norm(xn - x) <= 1e-6 * (1 + np.linalg.norm(x)):
            x = xn
            break
        x = xn
    spec = (f"max ki s.t. |S| <= {ms} on every family plant and frequency; |C(-1)| <= "
            f"{hf_max:.4g}")
    if ki_per_kp is not None:
        spec += f"; ki <= {ki_per_kp:.4g} kp (comfort)"
    if kp_max is not None:
        spec += f"; kp <= {kp_max:.4g} (comfort)"
    return PidDesign(kp=float(x[0]), ki=float(x[1]), kd=float(x[2]), method="robust_cvxpy",
                     notes={"spec": spec, "ms_achieved": peak(x), "iterations": history,
                            "n_plants": int(P.shape[0]), "n_frequencies": int(len(w)),
                            "ki_per_kp_max": ki_per_kp, "hf_max": float(hf_max)})


def pid_pair_coeffs(design: DriveDesign, gains_v: dict, gains_w: dict):
    """The runtime's drive coefficients (:func:`chairpilot.runtime.drive.drive_coeffs`, PID, no learning,
    with the design's feed-forward) for a candidate PID pair."""
    from dataclasses import replace

    from chairpilot.runtime.artefact import PidPair
    from chairpilot.runtime.drive import drive_coeffs

    pair = PidPair.from_dict({"method": "candidate", "v": dict(gains_v), "w": dict(gains_w)},
                             source=design.source, key="pid")
    return drive_coeffs(replace(design, pid=pair, sha256=None), "pid", adapt=False)


def comfort_pid(design: DriveDesign, loop: int, P: np.ndarray, w: np.ndarray,
                free: PidDesign, other: dict, *, ms: float = MS_MAX, n_kp: int = 24,
                n_rho: int = 20) -> PidDesign:
    """The robust PID of one loop under the passenger-comfort bounds (:mod:`chairpilot.design.control.bounds`),
    designed to :data:`COMFORT_DESIGN_MARGIN` of them.

    The comfort bounds (overshoot of the raw and of the commanded step, realised jerk; nominal
    chair, the runtime's drive step with the design's feed-forward:
    :func:`chairpilot.design.control.evaluation.comfort_figures`) are not convex in the gains, so the search is in
    two steps:

    1. a grid over kp (up to twice ``free``'s) and the integral corner rho = ki / kp (from
       1 / :data:`chairpilot.design.control.bounds.INTEGRAL_TIME_MAX_S` up to ``free``'s), with kd = 0 or
       ``free``'s kd / kp ratio: every candidate's sensitivity peak
       on the family (``P``) and its Nyquist gain (the same noise bound as ``free``) are
       computed, and the comfort of those within them is simulated (all candidates in one
       batched run of the runtime's drive loop); the one with the largest ki that meets every
       bound is kept;
    2. the robust convex synthesis (:func:`robust_pid`, max ki, |S| <= ``ms``) with the added
       linear constraints ``ki <= rho* kp`` and ``kp <= kp*`` of that candidate, re-checked for
       comfort (the candidate is kept if the convex solution misses it).

    ``free``'s own gains are returned when they already meet the bounds. ``other``: the other
    loop's gains during the check.

    Raises
    ------
    TrainingError
        when no candidate meets the bounds (naming the loop and the closest figures).
    """
    from chairpilot.design.control.evaluation import comfort_passed

    ts = design.ts
    hf_max = free.notes["hf_max"]
    c_free = _comfort_of(design, loop, np.array([[free.kp, free.ki, free.kd]]), other)
    margin = COMFORT_DESIGN_MARGIN
    if bool(comfort_passed(design, c_free, loop, margin=margin)[0]):
        return replace_notes(free, comfort=_first(c_free), comfort_constraint=None)
    kps = np.geomspace(0.02, 2.0, n_kp) * free.kp
    rho_min = 1.0 / INTEGRAL_TIME_MAX_S  # the integral-action floor of chairpilot.design.control.bounds
    rhos = np.geomspace(rho_min, max(free.ki / free.kp, rho_min), n_rho)
    tau = free.kd / free.kp if free.kp > 0 else 0.0
    cand = np.array([[kp, r * kp, t * kp] for kp in kps for r in rhos for t in {0.0, tau}])
    basis = pid_basis(w, ts)
    hf = np.array([1.0, ts / 2.0, 2.0 / ts])
    ok = cand @ hf <= hf_max
    peak = np.full(len(cand), np.inf)
    for a in range(0, len(cand), 64):
        C = cand[a:a + 64] @ basis.T
        peak[a:a + 64] = np.max(1.0 / np.abs(1.0 + P[None] * C[:, None, :]), axis=(1, 2))
    ok &= peak <= ms
    if not np.any(ok):
        raise TrainingError(f"{design.source}: no PID of the {'vw'[loop]} loop meets "
                            f"|S| <= {ms} on the family in the comfort search")
    idx = np.flatnonzero(ok)
    figs = _comfort_of(design, loop, cand[idx], other)
    good = comfort_passed(design, figs, loop, margin=margin)
    if not np.any(good):
        i = int(np.argmin(np.maximum(figs["overshoot_raw_pct"], figs["overshoot_commanded_pct"])))
        raise TrainingError(
            f"{design.source}: no robust PID of the {'vw'[loop]} loop meets the comfort bounds "
            f"with Ms <= {ms} (closest: overshoot raw {figs['overshoot_raw_pct'][i]:.1f} %, "
            f"commanded {figs['overshoot_commanded_pct'][i]:.1f} %, jerk "
            f"{figs['jerk'][i]:.2f}, bound {jerk_bound(design, loop):g})")
    g = np.flatnonzero(good)
    best = g[np.lexsort((-cand[idx[g], 0], -cand[idx[g], 1]))[0]]  # max ki, then max kp
    x = cand[idx[best]]
    rho = float(x[1] / x[0]) if x[0] > 0 else 0.0
    grid = PidDesign(kp=float(x[0]), ki=float(x[1]), kd=float(x[2]), method="robust_cvxpy",
                     notes={**free.notes, "ms_achieved": float(peak[idx[best]])})
    d = robust_pid(P, w, ts, grid, ms=ms, ki_per_kp=rho, kp_max=float(x[0]), hf_max=hf_max)
    c_d = _comfort_of(design, loop, np.array([[d.kp, d.ki, d.kd]]), other)
    source = "convex synthesis within the comfort candidate's constraints"
    if not bool(comfort_passed(design, c_d, loop, margin=margin)[0]) or \
            d.ki < grid.ki * (1 - 1e-6):
        d, c_d, source = grid, {k: figs[k][best:best + 1] for k in COMFORT_KEYS}, "grid candidate"
    return replace_notes(d, comfort=_first(c_d), comfort_source=source,
                         comfort_constraint=f"ki <= {rho:.4g} kp, kp <= {x[0]:.4g}",
                         comfort_candidates={"checked": int(len(idx)), "passed": int(len(g)),
                                             "grid": [int(n_kp), int(n_rho)]})


def jerk_bound(design: DriveDesign, loop: int) -> float:
    """The comfort jerk bound of ``loop`` (:func:`chairpilot.design.control.evaluation.jerk_bounds`)."""
    from chairpilot.design.control.evaluation import jerk_bounds

    return jerk_bounds(design)[loop]


def _comfort_of(design: DriveDesign, loop: int, gains: np.ndarray, other: dict) -> dict:
    """Comfort figures (:func:`chairpilot.design.control.evaluation.comfort_figures`) of candidate gains (M, 3)
    of ``loop`` on the nominal chair, all in one batched run."""
    from dataclasses import replace

    from chairpilot.design.control.evaluation import comfort_figures

    m = len(gains)
    base = pid_pair_coeffs(design, other, other)
    kp, ki, kd = (np.tile([other[k], other[k]], (m, 1)) for k in ("kp", "ki", "kd"))
    kp[:, loop], ki[:, loop], kd[:, loop] = gains[:, 0], gains[:, 1], gains[:, 2]
    coeffs = replace(base, kp=kp, ki=ki, kd=kd)
    return comfort_figures(design, coeffs, [design.plant], loop)


#: the per-candidate comfort figures of :func:`chairpilot.design.control.evaluation.comfort_figures` (the largest
#: over the amplitudes)
COMFORT_KEYS = ("overshoot_raw_pct", "overshoot_commanded_pct", "jerk")


def _first(figs: dict) -> dict:
    """The first candidate's figures (the largest over the amplitudes), as floats."""
    return {k: float(np.asarray(figs[k]).reshape(-1)[0]) for k in COMFORT_KEYS}


def replace_notes(d: PidDesign, **notes) -> PidDesign:
    """``d`` with ``notes`` added to its notes."""
    from dataclasses import replace

    return replace(d, notes={**d.notes, **notes})


def design_pids(design: DriveDesign, *, seed: int = 0, n_corners: int = 64,
                n_samples: int = 32, ms: float = MS_MAX, choose: str = "robust_cvxpy",
                comfort: bool = True) -> dict:
    """Both PID designs for both loops and the chosen pair (the artefact's ``pid`` section).

    The robust design is chosen by default: it is the one with a guarantee over the whole
    family (sensitivity peak <= ``ms`` on every checked plant), which is what SAFETY S9 asks;
    with ``comfort`` (default) it is the comfort-bounded robust design of :func:`comfort_pid`
    (the bounds the neural pair is trained with). The root-locus design is the paper's method,
    kept as a reference (it is not bounded for comfort; the evaluation reports it).
    """
    ts = design.ts
    rl = {name: root_locus_pid(f.b, f.a, ts)
          for name, f in (("v", design.discrete_v), ("w", design.discrete_w))}
    plants = family_plants(design_family(design), n_corners=n_corners, n_samples=n_samples,
                           seed=seed, include_nominal=True)
    w = np.logspace(-2, np.log10(0.999 * np.pi / ts), 80)
    P = channel_responses(design, plants, w)
    free = {}
    for j, name in enumerate(("v", "w")):
        basis = pid_basis(w, ts)
        x = np.array([rl[name].kp, rl[name].ki, rl[name].kd])
        rl[name].notes["ms_family"] = float(np.max(1 / np.abs(1 + P[:, j] * (basis @ x))))
        free[name] = robust_pid(P[:, j], w, ts, rl[name], ms=ms)
    robust = dict(free)
    if comfort:
        for j, name in enumerate(("v", "w")):
            other = free["w" if j == 0 else "v"].gains()
            robust[name] = comfort_pid(design, j, P[:, j], w, free[name], other, ms=ms)
    chosen = robust if choose == "robust_cvxpy" else rl
    out = {"method": choose,
           "v": chosen["v"].gains(), "w": chosen["w"].gains(),
           "designs": {
               "root_locus": {n: {**rl[n].gains(), **_clean(rl[n].notes)} for n in ("v", "w")},
               "robust_cvxpy": {n: {**robust[n].gains(), **_clean(robust[n].notes)}
                                for n in ("v", "w")}},
           "choice": ("robust_cvxpy: guaranteed |S| <= Ms over the family"
                      + (", within the comfort bounds on the nominal chair" if comfort else ""))
           if choose == "robust_cvxpy" else "root_locus"}
    return out


def _clean(d: dict) -> dict:
    """JSON-friendly copy (floats, lists)."""
    out = {}
    for k, v in d.items():
        if isinstance(v, (np.floating, np.integer)):
            v = float(v)
        out[k] = v
    return out
