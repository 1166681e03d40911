"""The NMPC tracker: a real-time iteration of a nonlinear MPC with a fixed worst case.

The optimal alternative to Kanayama's law (:mod:`chairpilot.runtime.tracker`): every period it plans the
next ``horizon`` periods of the target velocities (v_t, w_t) under the chair's limits, and
returns the first. The design stage (:mod:`chairpilot.design.control.nmpc`, CasADi) fits the model and writes the
frozen parameters (:class:`NmpcParams`, the artefact's ``tracker.nmpc``); this module runs
the scheme with numpy only.

Model (multiple shooting, N = ``horizon`` intervals of ts). State
s = (x, y, theta, v, v', w, w') [m, m, rad, m/s, m/s^2, rad/s, rad/s^2], input u = (v_t, w_t):

    x+ = x + ts v cos(theta)    y+ = y + ts v sin(theta)    theta+ = theta + ts w
    (v, v')+ = A_v (v, v') + b_v v_t        (w, w')+ = A_w (w, w') + b_w w_t

where (A_v, b_v), (A_w, b_w) are the sampled second-order lags fitted by the design stage to
the drive level's closed-loop response (``lag_v``, ``lag_w``).

Cost (Gauss-Newton: a sum of squared residuals, each an error divided by its tolerance):
cross-track and along-track (progress) errors in the reference's frame, heading error, speed
errors against the reference at every node k = 1..N (node N times ``terminal``), and the rate
(acceleration) and second difference (jerk, the soft comfort term) of the commands.
Hard constraints on every command u_k: |v| <= v_max, |w| <= w_max, rim speeds
|v +- w b/2| <= wheel_speed_max, |v_k - v_(k-1)| <= a_max ts, |w_k - w_(k-1)| <= alpha_max ts.

One period (:func:`nmpc_step`) is one real-time iteration, with a fixed worst case:

1. warm start: last period's plan shifted by one period (:func:`nmpc_shift`);
2. one Gauss-Newton linearisation about it (multiple shooting: the gaps between the shooting
   nodes enter as defects), condensed to a dense QP in the N commands (2N unknowns);
3. that QP solved by exactly ``qp_iterations`` iterations of a primal-dual interior point
   method (Mehrotra's predictor-corrector, started from the shifted plan moved into the hard
   constraints, :func:`feasible_start`; one 2N x 2N
   linear system per iteration, factorised once for both of its solves);
4. a check: every value finite and the first command within the hard constraints (to
   ``violation_tol``); otherwise the solve has *failed* and the caller uses Kanayama's command
   for this period (:class:`NmpcTracker` in the loop; flag ``tracker_fallback``).

No loop in this module depends on the data: the work per period is the same every period.

The generated C (``chairpilot codegen --tracker nmpc``, :mod:`chairpilot.design.codegen.drive_step`) is the same
iteration, built by CasADi from the same steps; :func:`nmpc_solve` is its reference.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from .schema import Reader, Record, key

__all__ = ["LagModel", "NmpcWeights", "NmpcLimits", "NmpcSolver", "NmpcParams", "NmpcPlan",
           "NX", "NU", "NC", "reference_horizon", "feasible_start", "nmpc_cold", "nmpc_shift", "nmpc_solve",
           "nmpc_step", "NmpcResult", "constraint_matrix", "constraint_bounds", "NmpcTracker",
           "TrackerOutput", "tracker_metrics"]

NX = 7  # state: x, y, theta, v, v', w, w'
NU = 2  # input: v_t, w_t
NC = 6  # constraint rows per command: v, w, rim right, rim left, dv, dw
_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class LagModel(Record):
    """One drive loop's closed-loop response, target -> measured, as a sampled second-order lag
    (state (y, y'); y(k) the first state)."""

    a: np.ndarray = key("state matrix of the sampled lag", shape=(2, 2), bound=1e6)
    b: np.ndarray = key("input column of the sampled lag (unit gain: y follows the target)",
                        shape=(2,), bound=1e6)
    wn: float = key("natural frequency of the fitted lag [rad/s]", lo=0.0, hi=1e4, lo_open=True)
    zeta: float = key("damping ratio of the fitted lag", lo=0.0, hi=100.0, lo_open=True)
    fit_rms: float = key("RMS error of the fit on the design's closed-loop responses "
                         "[fraction of the step]", lo=0.0, hi=10.0)

    def check(self, r: Reader, key: str) -> None:
        """The lag is stable and follows its target (unit gain): else the plan would run away
        from the chair."""
        radius = float(np.max(np.abs(np.linalg.eigvals(self.a))))
        if not radius < 1.0:
            raise r.fail(f"{key}.a", f"is not stable (spectral radius {radius:.6g})")
        try:
            gain = float(np.linalg.solve(np.eye(2) - self.a, self.b)[0])
        except np.linalg.LinAlgError:
            gain = math.nan
        if not abs(gain - 1.0) <= 1e-6:
            raise r.fail(f"{key}.b", f"gives a steady-state gain of {gain:.6g}, not 1")


@dataclass(frozen=True)
class NmpcWeights(Record):
    """Tolerances of the cost's residuals (each error is divided by its tolerance)."""

    cross_track_m: float = key("cross-track error [m]", lo=0.0, hi=100.0, lo_open=True)
    progress_m: float = key("along-track (progress) error [m]", lo=0.0, hi=100.0, lo_open=True)
    heading_rad: float = key("heading error [rad]", lo=0.0, hi=100.0, lo_open=True)
    speed_mps: float = key("speed error against the reference [m/s]", lo=0.0, hi=100.0,
                           lo_open=True)
    turn_rate_radps: float = key("turn-rate error against the reference [rad/s]", lo=0.0,
                                 hi=100.0, lo_open=True)
    accel_mps2: float = key("rate of the speed command [m/s^2]", lo=0.0, hi=1e4, lo_open=True)
    angular_accel_radps2: float = key("rate of the turn-rate command [rad/s^2]", lo=0.0,
                                      hi=1e4, lo_open=True)
    jerk_mps3: float = key("jerk of the speed command (soft comfort) [m/s^3]", lo=0.0,
                           hi=1e5, lo_open=True)
    angular_jerk_radps3: float = key("jerk of the turn-rate command (soft comfort) "
                                     "[rad/s^3]", lo=0.0, hi=1e5, lo_open=True)
    terminal: float = key("factor on the squared state residuals at the last node", lo=0.0,
                          hi=1e4, lo_open=True)


@dataclass(frozen=True)
class NmpcLimits(Record):
    """The hard constraints on every planned command (the chair's limits)."""

    v_max: float = key("largest abs(v_t) [m/s]", lo=0.0, hi=1e3, lo_open=True)
    w_max: float = key("largest abs(w_t) [rad/s]", lo=0.0, hi=1e3, lo_open=True)
    a_max: float = key("largest abs(dv_t/dt) [m/s^2]", lo=0.0, hi=1e3, lo_open=True)
    alpha_max: float = key("largest abs(dw_t/dt) [rad/s^2]", lo=0.0, hi=1e3, lo_open=True)
    wheel_speed_max: float = key("largest rim speed abs(v_t +- w_t b/2) [m/s]", lo=0.0,
                                 hi=1e3, lo_open=True)
    half_track: float = key("b/2 [m]", lo=0.0, hi=10.0, lo_open=True)


@dataclass(frozen=True)
class NmpcSolver(Record):
    """The fixed-iteration QP solver (interior point) and the real-time checks."""

    qp_iterations: int = key("interior-point iterations per period (fixed)", lo=1, hi=1000)
    violation_tol: float = key("largest constraint violation of the first command accepted "
                               "[m/s, rad/s]", lo=0.0, hi=1.0, lo_open=True)
    budget_ms: float = key("time budget of one solve [ms]; beyond it the period uses Kanayama",
                           lo=0.0, hi=1e4, lo_open=True)


@dataclass(frozen=True)
class NmpcParams(Record):
    """The frozen parameters of the NMPC tracker (the artefact's ``tracker.nmpc``)."""

    horizon: int = key("shooting intervals N (of ts each)", lo=20, hi=200)
    ts: float = key("sampling period [s] (the design's)", lo=0.0, hi=1.0, lo_open=True)
    lag_v: LagModel = key("closed-loop response of the v loop")
    lag_w: LagModel = key("closed-loop response of the w loop")
    weights: NmpcWeights = key("cost tolerances")
    limits: NmpcLimits = key("hard constraints")
    solver: NmpcSolver = key("QP solver and real-time checks")


# --------------------------------------------------------------------------- the plan

class NmpcPlan(NamedTuple):
    """The warm start carried from one period to the next (arrays are never written to).

    s : (N+1, 7) shooting states; u : (N, 2) commands; u_prev, u_prev2 : (2,) the last two
    commands issued.
    """

    s: np.ndarray
    u: np.ndarray
    u_prev: np.ndarray
    u_prev2: np.ndarray


def _f(p: NmpcParams, s: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The model over one period, for (n, 7) states and (n, 2) inputs."""
    ts = p.ts
    out = np.empty_like(s)
    th, v, w = s[:, 2], s[:, 3], s[:, 5]
    out[:, 0] = s[:, 0] + ts * v * np.cos(th)
    out[:, 1] = s[:, 1] + ts * v * np.sin(th)
    out[:, 2] = th + ts * w
    out[:, 3:5] = s[:, 3:5] @ p.lag_v.a.T + u[:, 0:1] * p.lag_v.b
    out[:, 5:7] = s[:, 5:7] @ p.lag_w.a.T + u[:, 1:2] * p.lag_w.b
    return out


def _rollout(p: NmpcParams, s0: np.ndarray, u: np.ndarray) -> np.ndarray:
    s = np.empty((u.shape[0] + 1, NX))
    s[0] = s0
    for k in range(u.shape[0]):
        s[k + 1] = _f(p, s[k:k + 1], u[k:k + 1])[0]
    return s


def nmpc_cold(p: NmpcParams, pose, u0=(0.0, 0.0), v0: float = 0.0, w0: float = 0.0
              ) -> NmpcPlan:
    """A cold start: the command ``u0`` held over the horizon from ``pose`` moving at (v0, w0)."""
    n = p.horizon
    u = np.tile(np.asarray(u0, dtype=float), (n, 1))
    s0 = np.array([pose[0], pose[1], pose[2], v0, 0.0, w0, 0.0], dtype=float)
    s = _rollout(p, s0, u)
    prev = np.asarray(u0, dtype=float)
    return NmpcPlan(s=s, u=u, u_prev=prev.copy(), u_prev2=prev.copy())


def nmpc_shift(p: NmpcParams, plan: NmpcPlan) -> NmpcPlan:
    """The plan one period later: drop the first interval, repeat the last command."""
    u = np.vstack([plan.u[1:], plan.u[-1:]])
    s_end = _f(p, plan.s[-1:], plan.u[-1:])
    return NmpcPlan(s=np.vstack([plan.s[1:], s_end]), u=u, u_prev=plan.u_prev,
                    u_prev2=plan.u_prev2)


# --------------------------------------------------------------------------- references

def reference_horizon(traj, t0: float, n: int, ts: float, *, advancing: bool = True
                      ) -> np.ndarray:
    """(n+1, 5) references (x, y, theta, v, w) at t0 + k ts, k = 0..n (``advancing=False``:
    all at t0, the path paused), held at the start and the end like
    :func:`chairpilot.runtime.trajectory.reference_at`."""
    t = t0 + ts * np.arange(n + 1) if advancing else np.full(n + 1, float(t0))
    t = np.clip(t, 0.0, traj.duration)
    return np.stack([np.interp(t, traj.t, a) for a in (traj.x, traj.y, traj.theta, traj.v,
                                                       traj.w)], axis=1)


# --------------------------------------------------------------------------- constraints

def constraint_matrix(p: NmpcParams) -> np.ndarray:
    """(6N, 2N) rows per command k: v, w, v + w b/2, v - w b/2, v_k - v_(k-1), w_k - w_(k-1)."""
    n, h = p.horizon, p.limits.half_track
    a = np.zeros((n * NC, n * NU))
    for k in range(n):
        r, c = k * NC, k * NU
        a[r, c] = 1.0
        a[r + 1, c + 1] = 1.0
        a[r + 2, c], a[r + 2, c + 1] = 1.0, h
        a[r + 3, c], a[r + 3, c + 1] = 1.0, -h
        a[r + 4, c], a[r + 5, c + 1] = 1.0, 1.0
        if k:
            a[r + 4, c - 2], a[r + 5, c - 1] = -1.0, -1.0
    return a


def feasible_previous(p: NmpcParams, u_prev) -> np.ndarray:
    """The previous command moved into the box and the rim-speed limits (so that holding it
    is feasible: the QP always has a solution)."""
    lim = p.limits
    v = min(max(float(u_prev[0]), -lim.v_max), lim.v_max)
    w = min(max(float(u_prev[1]), -lim.w_max), lim.w_max)
    rim = abs(v) + abs(w) * lim.half_track
    if rim > lim.wheel_speed_max:
        scale = lim.wheel_speed_max / rim
        v, w = v * scale, w * scale
    return np.array([v, w])


def feasible_start(p: NmpcParams, u_prev: np.ndarray, warm: np.ndarray) -> np.ndarray:
    """A plan that keeps every hard constraint, close to ``warm`` (N, 2): each command moved
    into the box and rim-speed limits, then towards it from the one before by at most the
    rate limits (a point of the segment between two feasible commands: feasible). The
    interior-point iterations start here, so a few suffice whatever the warm start was."""
    lim = p.limits
    rv, rw = lim.a_max * p.ts, lim.alpha_max * p.ts
    out = np.empty_like(warm)
    pv, pw = float(u_prev[0]), float(u_prev[1])
    for k in range(warm.shape[0]):
        v = min(max(float(warm[k, 0]), -lim.v_max), lim.v_max)
        w = min(max(float(warm[k, 1]), -lim.w_max), lim.w_max)
        rim = abs(v) + lim.half_track * abs(w)
        if rim > lim.wheel_speed_max:
            scale = lim.wheel_speed_max / rim
            v, w = v * scale, w * scale
        dv, dw = v - pv, w - pw
        frac = min(1.0, rv / max(abs(dv), _TINY), rw / max(abs(dw), _TINY))
        pv, pw = pv + frac * dv, pw + frac * dw
        out[k, 0], out[k, 1] = pv, pw
    return out


def constraint_bounds(p: NmpcParams, u_prev: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi), (6N,) each, of :func:`constraint_matrix` given the previous command."""
    lim = p.limits
    hi = np.tile([lim.v_max, lim.w_max, lim.wheel_speed_max, lim.wheel_speed_max,
                  lim.a_max * p.ts, lim.alpha_max * p.ts], (p.horizon, 1))
    lo = -hi
    lo[0, 4:6] += u_prev
    hi[0, 4:6] += u_prev
    return lo.reshape(-1), hi.reshape(-1)


# --------------------------------------------------------------------------- the solve

class NmpcResult(NamedTuple):
    """One real-time iteration: the plan (its first command is u[0]), whether it is usable,
    its largest constraint violation of the first command, and that of the whole plan."""

    plan: NmpcPlan
    ok: bool
    violation: float
    max_violation: float


def _control_cost(p: NmpcParams) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(P, Lp, Lp2): the commands' quadratic ``1/2 U' P U - (Lp u_prev + Lp2 u_prev2)' U``
    from the rate and jerk residuals; and the per-channel scales."""
    n, ts, wt = p.horizon, p.ts, p.weights
    d1 = np.eye(n) - np.eye(n, k=-1)
    d2 = np.eye(n) - 2.0 * np.eye(n, k=-1) + np.eye(n, k=-2)
    big = np.zeros((n * NU, n * NU))
    lin1 = np.zeros((n * NU, NU))
    lin2 = np.zeros((n * NU, NU))
    e1 = np.zeros(n)
    e1[0] = 1.0
    e2 = np.zeros(n)
    e2[1] = 1.0
    for ch, (ra, rj) in enumerate(((wt.accel_mps2, wt.jerk_mps3),
                                   (wt.angular_accel_radps2, wt.angular_jerk_radps3))):
        sa, sj = 1.0 / (ts * ra), 1.0 / (ts * ts * rj)
        # residuals: sa (D1 U - e1 u_prev), sj (D2 U - (2 e1 - e2) u_prev - e1 u_prev2)
        pc = sa * sa * d1.T @ d1 + sj * sj * d2.T @ d2
        l1 = sa * sa * d1.T @ e1 + sj * sj * d2.T @ (2.0 * e1 - e2)
        l2 = -sj * sj * d2.T @ e1
        big[ch::NU, ch::NU] = pc
        lin1[ch::NU, ch] = l1
        lin2[ch::NU, ch] = l2
    return big, lin1, lin2, np.array([1.0])


_SLACK0 = 1e-2  # smallest initial slack of the interior point method
_TINY = 1e-300  # guards a division by a zero step
_STEP = 0.99  # fraction of the step to the boundary


class _Constants(NamedTuple):
    a: np.ndarray  # (6N, 2N)
    g: np.ndarray  # (12N, 2N) [A; -A]
    gt: np.ndarray  # (2N, 12N) its transpose (contiguous)
    kkt_index: np.ndarray  # see _kkt_scatter
    kkt_map: np.ndarray  # see _kkt_scatter
    p_u: np.ndarray  # (2N, 2N)
    l1: np.ndarray  # (2N, 2)
    l2: np.ndarray  # (2N, 2)
    b_in: np.ndarray  # (7, 2)
    wdiag: np.ndarray  # (N, 5) residual scales per node (lat, lon, theta, v, w)
    jac: np.ndarray  # (N, 7, 7) the model's Jacobian without its pose terms
    lift: np.ndarray  # (N, 7, 2N+1) B in the columns of command k (the condensing)


_CACHE: dict[int, tuple[NmpcParams, _Constants]] = {}


def _constants(p: NmpcParams) -> _Constants:
    hit = _CACHE.get(id(p))
    if hit is not None and hit[0] is p:
        return hit[1]
    a = constraint_matrix(p)
    p_u, l1, l2, _ = _control_cost(p)
    b_in = np.zeros((NX, NU))
    b_in[3:5, 0] = p.lag_v.b
    b_in[5:7, 1] = p.lag_w.b
    wt = p.weights
    w = np.tile([1.0 / wt.cross_track_m, 1.0 / wt.progress_m, 1.0 / wt.heading_rad,
                 1.0 / wt.speed_mps, 1.0 / wt.turn_rate_radps], (p.horizon, 1))
    w[-1] *= math.sqrt(wt.terminal)
    base = np.eye(NX)
    base[3:5, 3:5] = p.lag_v.a
    base[5:7, 5:7] = p.lag_w.a
    base[2, 5] = p.ts
    jac = np.broadcast_to(base, (p.horizon, NX, NX)).copy()
    lift = np.zeros((p.horizon, NX, p.horizon * NU + 1))
    for k in range(p.horizon):
        lift[k, :, k * NU:(k + 1) * NU] = b_in
    g = np.vstack([a, -a])
    index, scatter = _kkt_scatter(a)
    c = _Constants(a=a, g=g, gt=np.ascontiguousarray(g.T), kkt_index=index, kkt_map=scatter,
                   p_u=p_u, l1=l1, l2=l2, b_in=b_in,
                   wdiag=w, jac=jac, lift=lift)
    for arr in (a, c.g, c.gt, index, scatter, p_u, l1, l2, b_in, w, jac, lift):
        arr.setflags(write=False)
    _CACHE[id(p)] = (p, c)
    return c


def qp_matrices(p: NmpcParams, s0: np.ndarray, ref: np.ndarray, plan: NmpcPlan
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The condensed QP of one Gauss-Newton step: (H, q, G) with the cost
    ``1/2 U' H U + q' U`` in the commands U (2N,), and G (N, 7, 2N), g (N, 7) the state
    sensitivities: S_k = plan.s[k] + g_(k-1) + G_(k-1) (U - plan.u) for k = 1..N."""
    return _qp(p, _constants(p), s0, ref, plan)[:3]


def _qp(p: NmpcParams, c: _Constants, s0: np.ndarray, ref: np.ndarray, plan: NmpcPlan):
    n, ts = p.horizon, p.ts
    sb, ub = plan.s, plan.u
    th, v = sb[:n, 2], sb[:n, 3]
    defect = _f(p, sb[:n], ub) - sb[1:]
    # dynamics Jacobian A_k (pose rows: the only part that changes), lag blocks constant
    cs, sn = np.cos(th), np.sin(th)
    jac = c.jac.copy()
    jac[:, 0, 2] = -ts * v * sn
    jac[:, 0, 3] = ts * cs
    jac[:, 1, 2] = ts * v * cs
    jac[:, 1, 3] = ts * sn
    # condensing: dS_(k+1) = A_k dS_k + B dU_k + defect_k, dS_0 = s0 - sb_0; the columns of
    # [G_k | g_k] (the commands' and the constant's) propagate together
    m = n * NU
    aug = np.empty((n + 1, NX, m + 1))
    aug[0, :, :m] = 0.0
    aug[0, :, m] = s0 - sb[0]
    lift = c.lift.copy()
    lift[:, :, m] = defect
    for k in range(n):
        np.matmul(jac[k], aug[k], out=aug[k + 1])
        aug[k + 1] += lift[k]
    big_g = aug[1:, :, :m]
    small_g = aug[1:, :, m]
    # residual Jacobians per node k = 1..N: rows (lat, lon, theta, v, w) of (S - R)
    rth = ref[1:, 2]
    cr, sr = np.cos(rth), np.sin(rth)
    jr = np.zeros((n, 5, NX))
    jr[:, 0, 0], jr[:, 0, 1] = -sr, cr
    jr[:, 1, 0], jr[:, 1, 1] = cr, sr
    jr[:, 2, 2] = 1.0
    jr[:, 3, 3] = 1.0
    jr[:, 4, 5] = 1.0
    jr *= c.wdiag[:, :, None]
    rs = np.zeros((n, NX))
    rs[:, 0:3] = ref[1:, 0:3]
    rs[:, 3] = ref[1:, 3]
    rs[:, 5] = ref[1:, 4]
    e = sb[1:] + small_g - rs  # state error at dU = 0
    jg = np.matmul(jr, big_g)  # (N, 5, 2N)
    re = np.einsum("kij,kj->ki", jr, e)  # (N, 5)
    jg2 = jg.reshape(n * 5, n * NU)
    h_s = jg2.T @ jg2
    q_s = jg2.T @ re.reshape(-1)
    uflat = ub.reshape(-1)
    h = h_s + c.p_u
    q = q_s - h_s @ uflat - c.l1 @ plan.u_prev - c.l2 @ plan.u_prev2
    return h, q, big_g, small_g


def _a_mul(h: float, x: np.ndarray) -> np.ndarray:
    """A x of :func:`constraint_matrix` for x (N, 2): (N, 6), without the dense matrix."""
    v, w = x[:, 0], x[:, 1]
    out = np.empty((x.shape[0], NC))
    out[:, 0], out[:, 1] = v, w
    out[:, 2], out[:, 3] = v + h * w, v - h * w
    out[:, 4:6] = x
    out[1:, 4:6] -= x[:-1]
    return out


def _kkt_scatter(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(index, map): A' diag(d) A = the (2N, 2N) zero matrix with ``map @ d`` at the flat
    ``index`` (the few entries A's band structure lets be non-zero)."""
    outer = np.einsum("ri,rj->rij", a, a).reshape(a.shape[0], -1)  # row r: A_r' A_r
    index = np.flatnonzero(np.any(outer != 0.0, axis=0))
    return index, np.ascontiguousarray(outer[:, index].T)


def _ipm(p: NmpcParams, c: _Constants, h: np.ndarray, q: np.ndarray, x: np.ndarray,
         b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``qp_iterations`` Mehrotra predictor-corrector iterations of a primal-dual interior
    point method on min 1/2 x'Hx + q'x s.t. G x <= b with G = [A; -A] (both sides of every
    row of :func:`constraint_matrix`: slacks and multipliers (12N,)); infeasible start at
    ``x``. One (2N, 2N) system per iteration, built from H and the few entries of
    A' diag(d) A (:func:`_kkt_scatter`), solved twice (predictor, corrector). Returns
    (x (2N,), slacks)."""
    g, gt, index, scatter = c.g, c.gt, c.kkt_index, c.kkt_map
    half = b.size // 2
    m = float(b.size)
    solve, minimum, maximum = np.linalg.solve, np.minimum.reduce, np.maximum.reduce
    sl = np.maximum(b - g @ x, _SLACK0)
    lam = np.ones_like(b)
    # residuals of the KKT conditions; a Newton step of length a scales both by (1 - a)
    rp = g @ x + sl - b  # primal: G x + sl - b
    rd = h @ x + q + gt @ lam  # dual: H x + q + G' lam
    for _ in range(p.solver.qp_iterations):
        d = lam / sl
        kkt = h.copy()
        kkt.reshape(-1)[index] += scatter @ (d[:half] + d[half:])
        mu = float(np.dot(sl, lam)) / m
        # predictor (affine scaling): dx = -dxn, ds, dl = -ndl
        t = d * rp - lam
        dxn = solve(kkt, gt @ t + rd)
        ds = g @ dxn - rp
        ndl = d * ds + lam
        a_aff = 1.0 / max(1.0, -float(minimum(ds / sl)), float(maximum(ndl / lam)))
        mu_aff = float(np.dot(sl + a_aff * ds, lam - a_aff * ndl)) / m
        centre = (mu_aff / mu) ** 3
        # corrector: complementarity target sl lam + ds dl - centre mu
        e = (ds * ndl + centre * mu) / sl
        t += e
        dxn = solve(kkt, gt @ t + rd)
        ds = g @ dxn - rp
        ndl = d * ds + (lam - e)
        step = _STEP / max(1.0, -float(minimum(ds / sl)), float(maximum(ndl / lam)))
        x = x - step * dxn
        sl = sl + step * ds
        lam = lam - step * ndl
        rp *= 1.0 - step
        rd *= 1.0 - step
    return x, sl


def nmpc_solve(p: NmpcParams, s0: np.ndarray, ref: np.ndarray, plan: NmpcPlan) -> NmpcResult:
    """One real-time iteration from the (already shifted) warm start ``plan``.

    Parameters
    ----------
    p : the parameters
    s0 : (7,) the state now (pose from odometry, velocities measured, their rates predicted)
    ref : (N+1, 5) :func:`reference_horizon` (theta continuous; unwrapped here to s0's turn)
    plan : the warm start (theta of its nodes on s0's turn: :func:`nmpc_step` does both)

    Returns
    -------
    :class:`NmpcResult`; ``plan.u[0]`` is the command. ``u_prev`` of the new plan is that
    command (the caller replaces it when it issues another).
    """
    c = _constants(p)
    n = p.horizon
    u_prev = feasible_previous(p, plan.u_prev)
    plan = plan._replace(u_prev=u_prev)
    h, q, big_g, small_g = _qp(p, c, s0, ref, plan)
    lo, hi = constraint_bounds(p, u_prev)
    start = feasible_start(p, u_prev, plan.u)
    x, _slack = _ipm(p, c, h, q, start.reshape(-1), np.concatenate([hi, -lo]))
    du = x - plan.u.reshape(-1)
    s = np.empty((n + 1, NX))
    s[0] = s0
    s[1:] = plan.s[1:] + small_g + big_g @ du
    u = x.reshape(n, NU)
    ax = _a_mul(p.limits.half_track, u).reshape(-1)
    violation = float(np.max(np.maximum(ax[:NC] - hi[:NC], lo[:NC] - ax[:NC])))
    residual = float(max(np.max(ax - hi), np.max(lo - ax)))
    finite = bool(np.isfinite(x).all() and np.isfinite(s).all())
    ok = finite and violation <= p.solver.violation_tol
    new = NmpcPlan(s=s, u=u, u_prev=u[0].copy(), u_prev2=u_prev)
    return NmpcResult(plan=new, ok=ok, violation=violation if finite else math.inf,
                      max_violation=residual if finite else math.inf)


def initial_state(plan: NmpcPlan, pose, v_meas: float, w_meas: float) -> np.ndarray:
    """s0: the pose, the measured (v, w) (the plan's prediction where not finite), the rates
    predicted by the plan."""
    pred = plan.s[0]
    v = v_meas if math.isfinite(v_meas) else pred[3]
    w = w_meas if math.isfinite(w_meas) else pred[5]
    return np.array([pose[0], pose[1], pose[2], v, pred[4], w, pred[6]], dtype=float)


def unwrap_to(plan: NmpcPlan, ref: np.ndarray, theta: float) -> tuple[NmpcPlan, np.ndarray]:
    """The plan's and the references' headings moved by whole turns next to ``theta``."""
    ref = ref.copy()
    ref[:, 2] += _TWO_PI * round((theta - ref[0, 2]) / _TWO_PI)
    turns = round((theta - plan.s[0, 2]) / _TWO_PI)
    if turns:
        s = plan.s.copy()
        s[:, 2] += _TWO_PI * turns
        plan = plan._replace(s=s)
    return plan, ref


def nmpc_step(p: NmpcParams, plan: NmpcPlan, pose, v_meas: float, w_meas: float,
              ref: np.ndarray) -> NmpcResult:
    """Shift the previous plan, take the state now and solve (one period, numpy)."""
    plan = nmpc_shift(p, plan)
    plan, ref = unwrap_to(plan, ref, float(pose[2]))
    return nmpc_solve(p, initial_state(plan, pose, v_meas, w_meas), ref, plan)


# --------------------------------------------------------------------------- in the loop

class TrackerOutput(NamedTuple):
    """What a tracker strategy gives the loop for one period."""

    v: float  # [m/s]
    w: float  # [rad/s]
    state: Any  # the strategy's state for the next period
    fallback: bool  # this period's command is Kanayama's (the solve failed or was late)
    solve_ms: float  # [ms] wall-clock time of the solve (NaN: none)


class Solver(NamedTuple):
    """Where a solve runs: ``solve(params, s0, ref, plan) -> NmpcResult`` (numpy, or the
    generated C through :class:`chairpilot.runtime.cengine.NmpcEngine`)."""

    solve: Callable[[NmpcParams, np.ndarray, np.ndarray, NmpcPlan], NmpcResult]


@dataclass(frozen=True)
class NmpcTracker:
    """The NMPC as the loop's tracker strategy (``LoopConfig.tracker_strategy``).

    Every period: the reference horizon from the trajectory, one real-time iteration, and
    Kanayama's command (``fallback(pose, ref)``) instead when the solve failed (not finite, a
    violated hard constraint) or took longer than ``budget_ms`` (when ``enforce_budget``: on
    the chair, in real time; a lock-step simulation measures the solve times but does not let
    the host's load change the run). A failed solve restarts the plan cold from Kanayama's
    command. ``timer`` [s] is injectable (tests).
    """

    params: NmpcParams
    solve: Callable[[NmpcParams, np.ndarray, np.ndarray, NmpcPlan], NmpcResult] = nmpc_solve
    timer: Callable[[], float] = time.perf_counter
    enforce_budget: bool = True

    def init(self, pose) -> NmpcPlan:
        """The plan before the first period: at rest at ``pose``."""
        return nmpc_cold(self.params, pose)

    def step(self, plan: NmpcPlan | None, traj, ref_time: float, advancing: bool, pose,
             v_meas: float, w_meas: float, fallback: Callable[[], tuple[float, float]]
             ) -> TrackerOutput:
        """One period (see the class docstring)."""
        p = self.params
        if plan is None:
            plan = self.init(pose)
        t0 = self.timer()
        try:
            ref = reference_horizon(traj, ref_time, p.horizon, p.ts, advancing=advancing)
            shifted = nmpc_shift(p, plan)
            shifted, ref = unwrap_to(shifted, ref, float(pose[2]))
            res = self.solve(p, initial_state(shifted, pose, v_meas, w_meas), ref, shifted)
            ok = res.ok
        except (FloatingPointError, ValueError, np.linalg.LinAlgError):
            ok = False
        ms = 1e3 * (self.timer() - t0)
        if ok and (ms <= p.solver.budget_ms or not self.enforce_budget):
            u = res.plan.u[0]
            return TrackerOutput(float(u[0]), float(u[1]), res.plan, False, ms)
        v, w = fallback()
        v, w = float(v), float(w)
        vm = v_meas if math.isfinite(v_meas) else 0.0
        wm = w_meas if math.isfinite(w_meas) else 0.0
        cold = nmpc_cold(p, pose, feasible_previous(p, (v, w)), vm, wm)
        return TrackerOutput(v, w, cold, True, ms)


def tracker_metrics(name: str, solve_ms, fallbacks: int, budget_ms: float | None = None
                    ) -> dict:
    """The run's tracker metrics: ``tracker`` ("kanayama" or "nmpc"),
    ``tracker_solve_ms_median`` and ``tracker_solve_ms_max`` [ms] over the periods that solved
    (None for Kanayama), ``tracker_fallbacks`` (periods that used Kanayama's command instead)
    and, for the NMPC, ``tracker_over_budget`` (solves longer than ``budget_ms``)."""
    a = np.asarray(solve_ms, dtype=float)
    a = a[a > 0.0]
    out = {"tracker": name,
           "tracker_solve_ms_median": float(np.median(a)) if a.size else None,
           "tracker_solve_ms_max": float(np.max(a)) if a.size else None,
           "tracker_fallbacks": int(fallbacks)}
    if budget_ms is not None:
        out["tracker_over_budget"] = int(np.sum(a > budget_ms))
    return out
