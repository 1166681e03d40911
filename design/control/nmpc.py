"""The NMPC tracker's design: the drive-level lag, the parameters, the optimum (CasADi + Ipopt).

* :func:`fit_lag` fits each drive loop's closed-loop response (target -> measured, the design's
  controller on the nominal sampled chair, :mod:`chairpilot.simulation.drive_loop`) with a second-order lag
  ``y'' = wn^2 (u - y) - 2 zeta wn y'`` sampled with a zero-order hold (scipy least squares);
* :func:`nmpc_params` gives the frozen :class:`chairpilot.runtime.nmpc.NmpcParams` of a design (horizon,
  tolerances, the chair's limits, the solver's fixed iteration count) and :func:`with_nmpc`
  the design with them as ``tracker.nmpc``;
* :func:`optimal_plan` solves the same optimal-control problem to convergence (Opti, multiple
  shooting, Ipopt): the reference against which the runtime's fixed-iteration scheme is
  checked (tests).

The runtime scheme itself (numpy) is :mod:`chairpilot.runtime.nmpc`; its generated C is built in
:mod:`chairpilot.design.codegen.nmpc_step`. casadi and scipy are imported inside the functions that need them.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from chairpilot.runtime.artefact import DriveDesign, PidPair
from chairpilot.runtime.drive import drive_coeffs
from chairpilot.runtime.nmpc import (NU, NX, LagModel, NmpcLimits, NmpcObstacles, NmpcParams,
                          NmpcSolver, NmpcWeights, feasible_previous, progress_tolerance,
                          reference_rates)

from chairpilot.design.errors import DesignError

__all__ = ["DEFAULT_HORIZON", "MAX_HORIZON", "HORIZON_TIME_CONSTANTS", "design_horizon",
           "TERMINAL_FACTORS", "fit_lag", "sampled_lag", "nmpc_params", "progress_tolerances",
           "with_nmpc",
           "optimal_plan", "plan_cost"]

DEFAULT_HORIZON = 20  # the fewest shooting intervals (0.4 s at 20 ms)
#: the most shooting intervals: the QP's 2N unknowns stay at most 100 (numpy's dense solves
#: per period measured single-threaded on the 2-core host: about 4.6 ms CPU at N = 40, 6.1 ms
#: at 50, 12.7 ms at 60)
MAX_HORIZON = 50
#: the horizon spans at least this many time constants 1/wn of the slower drive loop: a plan
#: shorter than the loop's own response cannot see where its commands lead (measured on the
#: chair set: the chairs whose NMPC diverged or stalled had N ts wn of about 1, those that
#: tracked 2 to 2.5)
HORIZON_TIME_CONSTANTS = 2.0
DEFAULT_MARGIN_M = 0.06  # clearance of the circles covering the footprint from the obstacles


def sampled_lag(wn: float, zeta: float, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(A (2, 2), b (2,)) of ``y'' = wn^2 (u - y) - 2 zeta wn y'`` behind a zero-order hold."""
    from scipy.linalg import expm

    ac = np.array([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]])
    bc = np.array([[0.0], [wn * wn]])
    m = np.zeros((3, 3))
    m[:2, :2], m[:2, 2:] = ac, bc
    e = expm(m * ts)
    return e[:2, :2], e[:2, 2]


def _lag_response(wn: float, zeta: float, ts: float, u: np.ndarray) -> np.ndarray:
    a, b = sampled_lag(wn, zeta, ts)
    x = np.zeros(2)
    y = np.empty(len(u))
    for k in range(len(u)):
        y[k] = x[0]
        x = a @ x + b * u[k]
    return y


def _design_with_pid(design: DriveDesign) -> DriveDesign:
    """The design's drive loops: its PID pair, or the design stage's reference PI pair."""
    if design.pid is not None:
        return design
    ref = design.verification.extras.get("reference_pi")
    if ref is None:
        raise DesignError(f"{design.source}: neither pid nor verification.reference_pi: no "
                          "drive loop to fit the NMPC's lag to")
    pid = {"method": "reference_pi", **{k: {"kp": ref[k]["kp"], "ki": ref[k]["ki"], "kd": 0.0}
                                        for k in ("v", "w")}}
    return replace(design, pid=PidPair.from_dict(pid, source=design.source, key="pid"))


def _targets(limits, ts: float, channel: int) -> np.ndarray:
    """Test targets for one loop: a rate-limited ramp to 40 % of the limit, hold, back to
    zero, then a small step (what the supervisor's limiter passes on, and a hard case); each
    hold at least 1.2 s, so that the loop settles in it at every period."""
    vmax, amax = (limits.v_max, limits.a_max) if channel == 0 else (limits.w_max,
                                                                   limits.alpha_max)
    peak = 0.4 * vmax
    up = np.arange(0.0, peak, amax * ts)
    hold = max(60, math.ceil(1.2 / ts - 1e-9))  # 1.2 s at least (60 periods at 20 ms)
    seg = np.concatenate([np.zeros(5), up, np.full(hold, peak), up[::-1], np.zeros(hold),
                          np.full(hold, 0.1 * vmax), np.zeros(hold)])
    t = np.zeros((len(seg), 2))
    t[:, channel] = seg
    return t


def fit_lag(design: DriveDesign, controller: str = "pid", *, feedforward: bool = True
            ) -> tuple[LagModel, LagModel]:
    """The second-order lags of the v and w loops (see the module docstring).

    Parameters
    ----------
    design : a loaded design (``controller`` "nn" needs the trained pair; "pid" uses the
        design's PID pair, or its reference PI pair before training)
    feedforward : as the loop runs (:func:`chairpilot.runtime.drive.drive_coeffs`)
    """
    from scipy.optimize import least_squares

    from chairpilot.simulation.drive_loop import DriveLoop, simulate_drive
    from chairpilot.simulation.plant import SampledPlant

    d = _design_with_pid(design) if controller == "pid" else design
    coeffs = drive_coeffs(d, controller, adapt=False, feedforward=feedforward)
    plant = SampledPlant.from_plant(d.plant, d.ts, u_max=d.limits.u_max)
    out = []
    for ch in (0, 1):
        tg = _targets(d.limits, d.ts, ch)
        y = simulate_drive(DriveLoop(coeffs, plant), tg).measured[:, ch]
        u = tg[:, ch]
        scale = float(np.max(np.abs(u)))

        def resid(p, u=u, y=y, scale=scale):
            return (_lag_response(p[0], p[1], d.ts, u) - y) / scale
        sol = least_squares(resid, x0=[8.0, 0.7], bounds=([0.1, 0.05], [0.5 * math.pi / d.ts,
                                                                         5.0]))
        wn, zeta = (float(v) for v in sol.x)
        a, b = sampled_lag(wn, zeta, d.ts)
        rms = float(np.sqrt(np.mean(resid(sol.x) ** 2)))
        out.append(LagModel(a=a, b=b, wn=wn, zeta=zeta, fit_rms=rms))
    return out[0], out[1]


def design_horizon(ts: float, lags, *, spans: float = HORIZON_TIME_CONSTANTS,
                   lo: int = DEFAULT_HORIZON, hi: int = MAX_HORIZON) -> int:
    """The shooting intervals N of a chair: the horizon N ts spans ``spans`` time constants
    1/wn of the slower of ``lags`` (:class:`chairpilot.runtime.nmpc.LagModel`), between
    ``lo`` and ``hi`` intervals.

    >>> from types import SimpleNamespace as L
    >>> design_horizon(0.02, [L(wn=5.1), L(wn=6.2)]), design_horizon(0.02, [L(wn=2.6), L(wn=3.1)])
    (20, 39)
    >>> design_horizon(0.01, [L(wn=1.0), L(wn=3.0)])
    50
    """
    wn = min(float(lag.wn) for lag in lags)
    return int(min(hi, max(lo, math.ceil(spans / (wn * ts) - 1e-9))))


#: the NMPC's speed tolerances as fractions of the tasks' cruising speed (the square's,
#: :func:`chairpilot.runtime.trajectory.task_speed`; 0.5 m/s on the paper's chair): the speed
#: error's, the turn rate error's [rad/s per m/s] and the reference speed from which the
#: progress tolerance is progress_m; the paper's chair: 0.2 m/s, 0.3 rad/s, 0.3 m/s
SPEED_TOLERANCE_SHARE = 0.4
TURN_RATE_TOLERANCE_SHARE = 0.6
PROGRESS_SPEED_SHARE = 0.6
#: the along-track tolerance [m] of a chair whose drive loops are damped (both fitted lags'
#: zeta at least :data:`DAMPED_ZETA`), the same at every speed
PROGRESS_TOLERANCE_M = 0.01
#: the tolerances of the speed command's and the turn-rate command's jerks (against the
#: reference's) as multiples of the motion limiter's jerk limits: a tighter tolerance made
#: the chair's measured jerk larger, not smaller (the speed's on the door of
#: ``tests/data/drive/trained_design.json``, Kanayama's 0.49 m/s^3: the NMPC's 2.2 at 0.5,
#: 0.51 at 1, 0.48 at 1.5, 0.46 at 2; at 2 the 12 interior-point iterations of a period left
#: the commands of a problem with 16 active limits 2.7e-4 from the converged optimum, at 1.5
#: 2e-6; the turn rate's on the paper's chair: ``benchmarks/bench_nmpc.py``)
JERK_TOLERANCE_FACTORS = (1.5, 2.0)
#: the least damping of the fitted lags for :data:`PROGRESS_TOLERANCE_M`; the loops `train`
#: accepts (step overshoot at most 10 %) have about 0.6 or more
DAMPED_ZETA = 0.5
#: the factor on the squared state residuals of the horizon's last node, which stands for the
#: tracking cost beyond the horizon: (at the design's horizon, :func:`design_horizon`; at a
#: shorter one, which leaves more of the slower loop's response beyond it) (the paper's chair
#: at N = 20 instead of 25 with 5: ahead of the reference by up to 1.4 cm while braking, the
#: lead braked away at the end of the path, the speed's jerk 0.79-0.98 against Kanayama's
#: 0.47-0.51 m/s^3; with 50 at most 0.07 cm ahead, 0.40-0.45 m/s^3; 50 at the design's
#: horizon made a lightly damped design's door jerk more than Kanayama's and its box run
#: stop for the collision monitor; design notes)
TERMINAL_FACTORS = (5.0, 50.0)


def progress_tolerances(lags, speed: float, *, short: bool = False) -> dict:
    """The along-track tolerance's keys of :class:`chairpilot.runtime.nmpc.NmpcWeights` for
    drive loops with the fitted ``lags`` at the tasks' cruising speed ``speed`` [m/s]
    (``short``: a horizon shorter than :func:`design_horizon`'s, as for lightly damped loops:
    the paper's chair at N = 20 instead of 26 with 1 cm diverged on the square, 5.2x
    Kanayama's cross-track).

    Damped loops (every lag's zeta >= :data:`DAMPED_ZETA`): 1 cm everywhere, so the chair keeps
    up with the reference along the whole path instead of closing a lead at its end (with 5
    cm at speed the chair ran 1 cm ahead in the final deceleration and braked it away where
    the supervisor's slow-speed brake bound cuts in: the paper's chair's speed jerk 0.85
    against Kanayama's 0.47 m/s^3 on the door, 0.43 with 1 cm: ``benchmarks/bench_nmpc.py``).
    Lightly damped loops: 5 cm at speed, 1 cm where the reference stands still, linear up to
    0.6 x the tasks' speed (measured on ``tests/data/drive/trained_design.json``, zeta 0.31:
    with 1, 1.5 or 2 cm the speed's jerk grew to 2.6-56 m/s^3, the square diverged at 1 cm).

    >>> from types import SimpleNamespace as L
    >>> progress_tolerances([L(zeta=0.61), L(zeta=0.60)], 0.31)
    {'progress_m': 0.01, 'progress_stop_m': None, 'progress_speed_mps': None}
    >>> progress_tolerances([L(zeta=0.31), L(zeta=0.60)], 0.5)
    {'progress_m': 0.05, 'progress_stop_m': 0.01, 'progress_speed_mps': 0.3}
    >>> progress_tolerances([L(zeta=0.61), L(zeta=0.60)], 0.5, short=True)['progress_m']
    0.05
    """
    if not short and min(float(lag.zeta) for lag in lags) >= DAMPED_ZETA:
        return {"progress_m": PROGRESS_TOLERANCE_M, "progress_stop_m": None,
                "progress_speed_mps": None}
    return {"progress_m": 0.05, "progress_stop_m": 0.01,
            "progress_speed_mps": round(PROGRESS_SPEED_SHARE * float(speed), 12)}


def nmpc_params(design: DriveDesign, *, controller: str = "pid", horizon: int | None = None,
                qp_iterations: int = 12, budget_ms: float | None = None,
                feedforward: bool = True, margin_m: float = DEFAULT_MARGIN_M) -> NmpcParams:
    """The frozen NMPC parameters of ``design`` (the lag fitted to its ``controller``'s loops).

    Horizon: ``horizon`` intervals, by default :func:`design_horizon` of the fitted lags (at
    least two time constants of the slower loop; 20 on the paper's chair).
    Tolerances: 5 mm cross-track, along-track (progress) by the loops' damping and the
    horizon (:func:`progress_tolerances`: 1 cm for damped loops; 5 cm at speed tapering to
    1 cm at rest for lightly damped ones or a horizon shorter than the design's), 0.05 rad
    heading; speed and turn-rate errors 0.4 x and 0.6 x the tasks' speed
    (:data:`SPEED_TOLERANCE_SHARE`, :data:`TURN_RATE_TOLERANCE_SHARE`: a chair whose design
    chose a slower tasks' speed, ``limits.task_speed_scale``, weighs its speed errors as the
    paper's chair does at its own); the command's rates (against the reference's) weighted
    at the chair's limits, its jerks at :data:`JERK_TOLERANCE_FACTORS` times the motion
    limiter's jerk limits (1.5 and 2); the last node's state residuals weighted
    :data:`TERMINAL_FACTORS` times the others' (5, or 50 for a horizon shorter than the
    design's); the hard limits are the chair's (``[limits]``, the
    wheelbase), with the motion limiter's jerk limits (the tracker's targets are the planned
    commands' stop points: :func:`chairpilot.runtime.nmpc.limiter_target`). ``budget_ms`` defaults to half the period. With a world file the plan keeps
    the footprint (three circles covering it) ``margin_m`` from the obstacles' edges, a soft
    constraint of 1.5 mm tolerance, its onset smoothed over 1 cm, the two nearest obstacles
    per circle at every fourth node (:class:`chairpilot.runtime.nmpc.NmpcObstacles`).
    """
    from chairpilot.runtime.trajectory import task_speed

    lim = design.limits
    lag_v, lag_w = fit_lag(design, controller, feedforward=feedforward)
    full = design_horizon(float(design.ts), (lag_v, lag_w))
    n = full if horizon is None else int(horizon)
    speed = task_speed("square", lim)
    weights = NmpcWeights(cross_track_m=0.005, heading_rad=0.05,
                          **progress_tolerances((lag_v, lag_w), speed, short=n < full),
                          speed_mps=SPEED_TOLERANCE_SHARE * speed,
                          turn_rate_radps=TURN_RATE_TOLERANCE_SHARE * speed,
                          accel_mps2=float(lim.a_max),
                          angular_accel_radps2=float(lim.alpha_max),
                          jerk_mps3=JERK_TOLERANCE_FACTORS[0] * float(lim.jerk_max),
                          angular_jerk_radps3=JERK_TOLERANCE_FACTORS[1]
                          * float(lim.angular_jerk_max),
                          terminal=TERMINAL_FACTORS[int(n < full)])
    limits = NmpcLimits(v_max=float(lim.v_max), w_max=float(lim.w_max), a_max=float(lim.a_max),
                        alpha_max=float(lim.alpha_max),
                        wheel_speed_max=float(lim.wheel_speed_max),
                        half_track=0.5 * float(design.geometry.wheelbase),
                        jerk_max=float(lim.jerk_max),
                        angular_jerk_max=float(lim.angular_jerk_max))
    solver = NmpcSolver(qp_iterations=int(qp_iterations), violation_tol=1e-3,
                        budget_ms=float(budget_ms) if budget_ms is not None
                        else 500.0 * float(design.ts))
    from chairpilot.runtime.model import Footprint

    footprint = design.footprint if design.footprint is not None else Footprint()
    obstacles = NmpcObstacles(margin_m=float(margin_m), slack_m=0.0015, smoothing_m=0.01,
                              halfplanes=2, circles=3, node_stride=4,
                              corners=footprint.corners_body())
    return NmpcParams(horizon=n, ts=float(design.ts), lag_v=lag_v, lag_w=lag_w,
                      weights=weights, limits=limits, solver=solver, obstacles=obstacles)


def with_nmpc(design: DriveDesign, params: NmpcParams) -> DriveDesign:
    """The design with ``tracker.nmpc`` set (unsealed: write it with ``dump_artefact``)."""
    return replace(design, sha256=None, tracker=replace(design.tracker, nmpc=params))


# --------------------------------------------------------------------------- the optimum

def _obstacle_terms(ca, p: NmpcParams, ob: NmpcObstacles, s, halfplanes):
    """The soft clearance's residuals (:class:`chairpilot.runtime.nmpc.NmpcObstacles`) of
    the nodes that carry it against ``halfplanes`` (n, K H, 3), as CasADi expressions of the
    states (the runtime linearises them)."""
    centres, radius = ob.cover()
    nodes = [int(v) for v in ob.nodes(p.horizon)]
    hp = np.asarray(halfplanes, float).reshape(len(nodes), ob.circles, ob.halfplanes, 3)
    terms = []
    for i, k in enumerate(nodes):
        cs, sn = ca.cos(s[2, k]), ca.sin(s[2, k])
        for ci in range(ob.circles):
            cx, cy = (float(v) for v in centres[ci])
            px, py = s[0, k] + cs * cx - sn * cy, s[1, k] + sn * cx + cs * cy
            for j in range(ob.halfplanes):
                nx, ny, b = (float(v) for v in hp[i, ci, j])
                z = (ob.margin_m - (nx * px + ny * py - b - radius)) / ob.smoothing_m
                sp = ca.fmax(z, 0.0) + ca.log1p(ca.exp(-ca.fabs(z)))
                terms.append((ob.smoothing_m / ob.slack_m) * sp)
    return terms


def _residual_terms(ca, p: NmpcParams, s, u, ref, u_prev, u_prev2, halfplanes=None):
    """The cost's residuals as CasADi expressions (the same as chairpilot.runtime.nmpc's;
    with ``halfplanes`` and ``p.obstacles`` the soft clearance's too)."""
    w, n, ts = p.weights, p.horizon, p.ts
    terms = []
    if halfplanes is not None and p.obstacles is not None:
        terms += _obstacle_terms(ca, p, p.obstacles, s, halfplanes)
    lon = progress_tolerance(p, np.asarray(ref, float)[:, 3])
    for k in range(1, n + 1):
        f = math.sqrt(w.terminal) if k == n else 1.0
        xr, yr, thr, vr, wr = (float(v) for v in ref[k])
        dx, dy = s[0, k] - xr, s[1, k] - yr
        terms += [f * (-math.sin(thr) * dx + math.cos(thr) * dy) / w.cross_track_m,
                  f * (math.cos(thr) * dx + math.sin(thr) * dy) / float(lon[k]),
                  f * (s[2, k] - thr) / w.heading_rad,
                  f * (s[3, k] - vr) / w.speed_mps,
                  f * (s[5, k] - wr) / w.turn_rate_radps]
    prev = [ca.DM(u_prev2), ca.DM(u_prev)]
    cols = prev + [u[:, k] for k in range(n)]
    scales = ((w.accel_mps2, w.jerk_mps3), (w.angular_accel_radps2, w.angular_jerk_radps3))
    rate, jerk = reference_rates(p, ref)  # rate and jerk relative to the reference's own
    for k in range(n):
        a = cols[k + 2] - cols[k + 1]
        j = cols[k + 2] - 2 * cols[k + 1] + cols[k]
        for ch in range(NU):
            terms += [(a[ch] - rate[k, ch]) / (ts * scales[ch][0]),
                      (j[ch] - jerk[k, ch]) / (ts * ts * scales[ch][1])]
    return ca.vertcat(*terms)


def _model(ca, p: NmpcParams, s, u):
    ts = p.ts
    av, bv = ca.DM(p.lag_v.a), ca.DM(p.lag_v.b)
    aw, bw = ca.DM(p.lag_w.a), ca.DM(p.lag_w.b)
    lv = ca.mtimes(av, s[3:5]) + bv * u[0]
    lw = ca.mtimes(aw, s[5:7]) + bw * u[1]
    return ca.vertcat(s[0] + ts * s[3] * ca.cos(s[2]), s[1] + ts * s[3] * ca.sin(s[2]),
                      s[2] + ts * s[5], lv, lw)


def optimal_plan(p: NmpcParams, s0, ref, u_prev, u_prev2=None, *, tol: float = 1e-10,
                 halfplanes=None) -> tuple[np.ndarray, np.ndarray]:
    """The converged optimum of the NMPC problem (multiple shooting, Ipopt).

    Parameters
    ----------
    p, s0 (7,), ref (N+1, 5) (theta on s0's turn), u_prev, u_prev2 (2,), halfplanes
    (N, K H, 3) as in :func:`chairpilot.runtime.nmpc.nmpc_solve` (u_prev2 defaults to
    u_prev; halfplanes fixed: the obstacles' soft clearance from them).

    Returns
    -------
    (u (N, 2), s (N+1, 7)).
    """
    import casadi as ca

    n, lim = p.horizon, p.limits
    u_prev = feasible_previous(p, u_prev)
    u_prev2 = u_prev if u_prev2 is None else np.asarray(u_prev2, float)
    opti = ca.Opti()
    s = opti.variable(NX, n + 1)
    u = opti.variable(NU, n)
    opti.subject_to(s[:, 0] == ca.DM(np.asarray(s0, float)))
    for k in range(n):
        opti.subject_to(s[:, k + 1] == _model(ca, p, s[:, k], u[:, k]))
        opti.subject_to(opti.bounded(-lim.v_max, u[0, k], lim.v_max))
        opti.subject_to(opti.bounded(-lim.w_max, u[1, k], lim.w_max))
        for sign in (1.0, -1.0):
            opti.subject_to(opti.bounded(-lim.wheel_speed_max,
                                         u[0, k] + sign * lim.half_track * u[1, k],
                                         lim.wheel_speed_max))
        prev = ca.DM(u_prev) if k == 0 else u[:, k - 1]
        opti.subject_to(opti.bounded(-lim.a_max * p.ts, u[0, k] - prev[0], lim.a_max * p.ts))
        opti.subject_to(opti.bounded(-lim.alpha_max * p.ts, u[1, k] - prev[1],
                                     lim.alpha_max * p.ts))
    r = _residual_terms(ca, p, s, u, np.asarray(ref, float), u_prev, u_prev2, halfplanes)
    opti.minimize(0.5 * ca.sumsqr(r))
    opti.set_initial(u, np.tile(u_prev, (n, 1)).T)
    opti.solver("ipopt", {"print_time": False},
                {"print_level": 0, "tol": tol, "sb": "yes", "max_iter": 500})
    sol = opti.solve()
    return np.asarray(sol.value(u)).T.reshape(n, NU), np.asarray(sol.value(s)).T


def plan_cost(p: NmpcParams, s: np.ndarray, u: np.ndarray, ref, u_prev, u_prev2=None,
              halfplanes=None) -> float:
    """The cost of a plan (states s (N+1, 7), commands u (N, 2)) as the optimum measures it."""
    import casadi as ca

    u_prev = feasible_previous(p, u_prev)
    u_prev2 = u_prev if u_prev2 is None else np.asarray(u_prev2, float)
    r = _residual_terms(ca, p, ca.DM(s.T), ca.DM(u.T), np.asarray(ref, float), u_prev, u_prev2,
                        halfplanes)
    return 0.5 * float(ca.sumsqr(r))
