"""The NMPC tracker's real-time iteration as generated C (CasADi), with test vectors.

``chairpilot codegen --tracker nmpc`` writes, for the design's ``tracker.nmpc``:

* ``chairpilot_nmpc.c`` / ``.h``: CasADi's C99 code of the linearisation (:func:`symbolic_qp`):
  the Gauss-Newton step about the shifted plan (multiple shooting) condensed to the 2N
  commands (the residuals' Jacobian and values), the interior point's feasible start and the
  states' affine map -- the same steps as :func:`chairpilot.runtime.nmpc.nmpc_solve`;
* ``nmpc_api.c``: ``int chairpilot_nmpc_solve(const double *in, double *out)`` (the layout in
  :mod:`chairpilot.runtime.nmpc_engine`), written here from the parameters: the dense QP
  from them (its Hessian's lower triangle), then
  exactly ``qp_iterations`` iterations of the same interior-point method as
  :func:`chairpilot.runtime.nmpc._ipm` (one Cholesky factorisation of the (2N, 2N) KKT
  matrix per iteration for both of its solves; the products with the constraint matrix by
  its band structure), the plan's states and the constraint check; static work arrays only
  (no heap, no BLAS), the constants folded in;
* ``chairpilot_nmpc.json``: the manifest (the parameters' fingerprint, the sizes, the sha256 of
  every source);
* ``nmpc_vectors.npz``: recorded inputs of the numpy scheme along a closed-loop run and its
  outputs (the equality test of :mod:`chairpilot.runtime.nmpc_engine` replays them).
"""

from __future__ import annotations

import hashlib
import io
import json
from pathlib import Path

import numpy as np

from chairpilot.runtime.atomicfile import write_bytes_atomic, write_text_atomic
from chairpilot.runtime.nmpc import (NC, NU, NX, NmpcParams, _constants, _D_MAX, _SLACK0, _STEP, _TINY, nmpc_solve)
from chairpilot.runtime.nmpc_engine import (API_SOURCE, KIND, MANIFEST, SOURCES, VERSION, fingerprint,
                                 in_size, out_size)

__all__ = ["residual_rows", "symbolic_qp", "generate_nmpc", "nmpc_engine_for", "record_vectors"]


def _model(ca, p: NmpcParams, s, u):
    ts = p.ts
    lv = ca.mtimes(ca.DM(p.lag_v.a), s[3:5]) + ca.DM(p.lag_v.b) * u[0]
    lw = ca.mtimes(ca.DM(p.lag_w.a), s[5:7]) + ca.DM(p.lag_w.b) * u[1]
    return ca.vertcat(s[0] + ts * s[3] * ca.cos(s[2]), s[1] + ts * s[3] * ca.sin(s[2]),
                      s[2] + ts * s[5], lv, lw)


def _feasible_start(ca, p: NmpcParams, u_prev, uk):
    """:func:`chairpilot.runtime.nmpc.feasible_start` in CasADi (the same operations)."""
    lim = p.limits
    rv, rw = lim.a_max * p.ts, lim.alpha_max * p.ts
    pv, pw = u_prev[0], u_prev[1]
    out = []
    for k in range(p.horizon):
        v = ca.fmin(ca.fmax(uk[k][0], -lim.v_max), lim.v_max)
        w = ca.fmin(ca.fmax(uk[k][1], -lim.w_max), lim.w_max)
        rim = ca.fabs(v) + lim.half_track * ca.fabs(w)
        scale = ca.if_else(rim > lim.wheel_speed_max, lim.wheel_speed_max / rim, 1.0)
        v = ca.if_else(rim > lim.wheel_speed_max, v * scale, v)
        w = ca.if_else(rim > lim.wheel_speed_max, w * scale, w)
        dv, dw = v - pv, w - pw
        frac = ca.fmin(1.0, ca.fmin(rv / ca.fmax(ca.fabs(dv), _TINY),
                                    rw / ca.fmax(ca.fabs(dw), _TINY)))
        pv, pw = pv + frac * dv, pw + frac * dw
        out += [pv, pw]
    return ca.vertcat(*out)


def _softplus(ca, z):
    """log(1 + exp(z)) as numpy's logaddexp(0, z) computes it."""
    return ca.fmax(z, 0.0) + ca.log1p(ca.exp(-ca.fabs(z)))


def _obstacle_rows(ca, ob, centres, radius, node, gk, hp):
    """The clearance residuals of one node (its circles against their half-planes ``hp``,
    (K H 3,) flat) linearised about the plan's ``node`` moved by ``gk``: (J (K H, 7), r0)."""
    th = node[2]
    cs, sn = ca.cos(th), ca.sin(th)
    rows, res = [], []
    for ci in range(ob.circles):
        cx, cy = float(centres[ci, 0]), float(centres[ci, 1])
        cxw, cyw = cs * cx - sn * cy, sn * cx + cs * cy
        for j in range(ob.halfplanes):
            r = 3 * (ci * ob.halfplanes + j)
            nx, ny, b = hp[r], hp[r + 1], hp[r + 2]
            c0 = nx * (node[0] + cxw) + ny * (node[1] + cyw) - b - radius
            dth = ny * cxw - nx * cyw
            c_lin = c0 + nx * gk[0] + ny * gk[1] + dth * gk[2]
            z = (ob.margin_m - c_lin) / ob.smoothing_m
            sp = _softplus(ca, z)
            act = ca.exp(z - sp) / ob.slack_m
            zero = ca.MX(1, 1)
            rows.append(ca.horzcat(-act * nx, -act * ny, -act * dth, zero, zero, zero, zero))
            res.append((ob.smoothing_m / ob.slack_m) * sp)
    return ca.vertcat(*rows), ca.vertcat(*res)


def residual_rows(p: NmpcParams) -> tuple[list[int], int]:
    """(first, rows): the stacked residual rows of :func:`symbolic_qp`'s J, node by node (the
    five tracking residuals of node k + 1, then its clearance residuals when it carries
    them); ``first[k]`` is the first row of node k + 1, the first that command k enters (the
    rows before it do not depend on it: structural zeros of J's columns 2k and 2k + 1)."""
    ob = p.obstacles
    carry = set() if ob is None else {int(v) for v in ob.nodes(p.horizon)}
    per = 0 if ob is None else ob.circles * ob.halfplanes
    first, row = [], 0
    for k in range(p.horizon):
        first.append(row)
        row += 5 + (per if k + 1 in carry else 0)
    return first, row


def symbolic_qp(p: NmpcParams):
    """The CasADi Function ``chairpilot_nmpc_qp``: the flat input (the layout of
    :mod:`chairpilot.runtime.nmpc_engine`) -> the condensed QP of the Gauss-Newton step, as
    :func:`chairpilot.runtime.nmpc._qp` builds it (after its move of the previous command into
    the limits, which the caller does), all dense: the Gauss-Newton residuals' stacked Jacobian J (R, 2N) (the rows of
    :func:`residual_rows`) and their values e (R,) at x = 0, so that H = J'J + P and
    q = J'e + q0 (the C forms J'J: the lower triangle, from the rows each command enters),
    q0 (2N,) of the commands' rate and jerk terms, b (12N,) of G x <= b with G = [A; -A], the
    interior point's start x0 (2N,) (the feasible start), and the states' affine map
    S_k = base_k + sens_k (x - plan.u): base (7N,), sens (7N, 2N) (column-major, like every
    CasADi output)."""
    import casadi as ca

    n, ts, lim = p.horizon, p.ts, p.limits
    c = _constants(p)
    z = ca.MX.sym("in", in_size(p))
    off = 0

    def take(k):
        nonlocal off
        out = z[off:off + k]
        off += k
        return out
    s0 = take(NX)
    ref = take((n + 1) * 5)
    sb = take((n + 1) * NX)
    ub = take(n * NU)
    u_prev = take(NU)
    u_prev2 = take(NU)
    ob = p.obstacles
    if ob is not None:
        nkh = ob.circles * ob.halfplanes
        carry = [int(v) for v in ob.nodes(n)]
        hps = take(len(carry) * nkh * 3)
        centres, radius = ob.cover()
    node = [sb[k * NX:(k + 1) * NX] for k in range(n + 1)]
    uk = [ub[k * NU:(k + 1) * NU] for k in range(n)]
    w, wt = c.wdiag, p.weights
    gm = ca.MX(NX, n * NU)
    gk = s0 - node[0]
    rows, res = [], []  # the residuals' rows J (of dU) and their values at dU = 0
    base, sens = [], []
    for k in range(n):
        th, v = node[k][2], node[k][3]
        jac = ca.MX(ca.DM.eye(NX))
        jac[3:5, 3:5] = ca.DM(p.lag_v.a)
        jac[5:7, 5:7] = ca.DM(p.lag_w.a)
        jac[2, 5] = ts
        jac[0, 2] = -ts * v * ca.sin(th)
        jac[0, 3] = ts * ca.cos(th)
        jac[1, 2] = ts * v * ca.cos(th)
        jac[1, 3] = ts * ca.sin(th)
        sel = np.zeros((NU, n * NU))
        sel[:, k * NU:(k + 1) * NU] = np.eye(NU)
        gm = ca.mtimes(jac, gm) + ca.sparsify(ca.DM(c.b_in @ sel))
        gk = ca.mtimes(jac, gk) + _model(ca, p, node[k], uk[k]) - node[k + 1]
        base.append(node[k + 1] + gk)
        sens.append(gm)
        r = ref[(k + 1) * 5:(k + 2) * 5]
        cr, sr = ca.cos(r[2]), ca.sin(r[2])
        zero = ca.MX(1, 1)
        w_lon = w[k, 1] if wt.progress_stop_m is None else (
            w[k, 1] * wt.progress_m / (wt.progress_stop_m + (wt.progress_m - wt.progress_stop_m)
                                       * ca.fmin(1.0, ca.fabs(r[3]) / wt.progress_speed_mps)))
        jr = ca.vertcat(
            ca.horzcat(-sr * w[k, 0], cr * w[k, 0], zero, zero, zero, zero, zero),
            ca.horzcat(cr * w_lon, sr * w_lon, zero, zero, zero, zero, zero),
            ca.horzcat(zero, zero, w[k, 2], zero, zero, zero, zero),
            ca.horzcat(zero, zero, zero, w[k, 3], zero, zero, zero),
            ca.horzcat(zero, zero, zero, zero, zero, w[k, 4], zero))
        rs = ca.vertcat(r[0], r[1], r[2], r[3], 0.0, r[4], 0.0)
        e = node[k + 1] + gk - rs
        rows.append(ca.mtimes(jr, gm))
        res.append(ca.mtimes(jr, e))
        if ob is not None and k + 1 in carry:  # the soft obstacle clearance
            # (chairpilot.runtime.nmpc._obstacle_terms)
            i = carry.index(k + 1)
            jo, ro = _obstacle_rows(ca, ob, centres, radius, node[k + 1], gk,
                                    hps[i * nkh * 3:(i + 1) * nkh * 3])
            rows.append(ca.mtimes(jo, gm))
            res.append(ro)
    jall = ca.vertcat(*rows)
    assert jall.size1() == residual_rows(p)[1]
    ref_vw = ca.vertcat(*[ref[k * 5 + 3:k * 5 + 5] for k in range(n + 1)])
    e_all = ca.vertcat(*res) - ca.mtimes(jall, ub)
    q0 = -(ca.mtimes(ca.sparsify(ca.DM(c.l1)), u_prev)
           + ca.mtimes(ca.sparsify(ca.DM(c.l2)), u_prev2)
           + ca.mtimes(ca.sparsify(ca.DM(c.lr)), ref_vw))
    hi_row = [lim.v_max, lim.w_max, lim.wheel_speed_max, lim.wheel_speed_max,
              lim.a_max * ts, lim.alpha_max * ts]
    shift = ca.vertcat(ca.MX(4, 1), u_prev, ca.MX(NC * (n - 1), 1))
    hi = ca.DM(np.tile(hi_row, n)) + shift
    lo = -ca.DM(np.tile(hi_row, n)) + shift
    x0 = _feasible_start(ca, p, u_prev, uk)
    outs = [jall, e_all, q0, ca.vertcat(hi, -lo), x0, ca.vertcat(*base), ca.vertcat(*sens)]
    return ca.Function("chairpilot_nmpc_qp", [z], [ca.densify(o) for o in outs])


def _ipm_source(p: NmpcParams, f) -> str:
    """The C of the rest of one iteration, over static work arrays: the QP from
    ``chairpilot_nmpc_qp``'s J and e (H's lower triangle J'J + P and J'e, each column of J
    from the first row its command enters, :func:`residual_rows`), exactly ``qp_iterations`` interior-point iterations (the same
    as :func:`chairpilot.runtime.nmpc._ipm`: one Cholesky factorisation of the (2N, 2N)
    KKT matrix per iteration for both of its solves, the products with A by its band
    structure), the plan's states and the constraint check (as
    :func:`chairpilot.runtime.nmpc.nmpc_solve`)."""
    n = p.horizon
    nin = in_size(p)
    first, nr = residual_rows(p)
    p_u = _constants(p).p_u
    low = [(i, j) for j in range(n * NU) for i in range(j, n * NU) if p_u[i, j] != 0.0]
    starts = ", ".join(str(first[c // NU]) for c in range(n * NU))
    pu_index = ", ".join(str(j * n * NU + i) for i, j in low)
    pu_value = ", ".join(repr(float(p_u[i, j])) for i, j in low)
    return f"""/* chairpilot: the NMPC real-time iteration over static work arrays (generated). */
#include <math.h>
#include "chairpilot_nmpc.h"

#define NH {n}            /* horizon */
#define NV {NU * n}       /* commands */
#define NA {NC * n}       /* rows of A */
#define NB {2 * NC * n}   /* rows of G = [A; -A] */
#define NS {NX * n}       /* planned states after the first */
#define NITER {p.solver.qp_iterations}
#define NR {nr}           /* residual rows of J */
#define NPU {len(low)}    /* non-zeros of P's lower triangle */
#define OFF_S0 0
#define OFF_SB {NX + (n + 1) * 5}
#define OFF_UB {NX + (n + 1) * 5 + (n + 1) * NX}
#define N_IN {nin}

static const double HT = {p.limits.half_track!r};  /* b/2 */
static const double SLACK0 = {_SLACK0!r};
static const double STEP = {_STEP!r};
static const double DMAX = {_D_MAX!r};
/* the first row of J that command c's column enters (the rows above are zero) */
static const int FIRST[NV] = {{{starts}}};
/* P (the commands' rate and jerk costs), lower triangle: flat column-major index, value */
static const int PU_I[NPU] = {{{pu_index}}};
static const double PU_V[NPU] = {{{pu_value}}};

static const casadi_real *arg_[{max(1, f.sz_arg())}];
static casadi_real *res_[{max(1, f.sz_res())}];
static casadi_int iw_[{max(1, f.sz_iw())}];
static casadi_real w_[{max(1, f.sz_w())}];

static double J[NR * NV], EV[NR], H[NV * NV], Q[NV], B[NB], X[NV], BASE[NS], SENS[NS * NV];
static double L[NV * NV], LINV[NV], SL[NB], LAM[NB], RP[NB], RD[NV], D[NB], T[NB], E[NB],
    DS[NB], NDL[NB], R[NV], DXN[NV];

/* the sum of a[m] b[m], m = lo .. hi - 1, in four partial sums (independent multiply-adds:
   one sum is one chain) */
static inline double dot(const double *a, const double *b, int lo, int hi) {{
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int m;
    for (m = lo; m + 3 < hi; m += 4) {{
        s0 += a[m] * b[m];
        s1 += a[m + 1] * b[m + 1];
        s2 += a[m + 2] * b[m + 2];
        s3 += a[m + 3] * b[m + 3];
    }}
    for (; m < hi; ++m) s0 += a[m] * b[m];
    return (s0 + s1) + (s2 + s3);
}}

/* H's lower triangle = (J'J + P), q = J'e + q0 (Q holds q0), J column-major */
static void normal_equations(void) {{
    int i, j;
    for (j = 0; j < NV; ++j) {{
        const double *cj = J + j * NR;
        for (i = j; i < NV; ++i) H[j * NV + i] = dot(J + i * NR, cj, FIRST[i], NR);
        Q[j] += dot(cj, EV, FIRST[j], NR);
    }}
    for (i = 0; i < NPU; ++i) H[PU_I[i]] += PU_V[i];
}}

/* y (NB) = G x = [A x; -A x] */
static void g_mul(const double *x, double *y) {{
    int k, i;
    for (k = 0; k < NH; ++k) {{
        double v = x[2 * k], w = x[2 * k + 1];
        double pv = k ? x[2 * k - 2] : 0.0, pw = k ? x[2 * k - 1] : 0.0;
        double *a = y + 6 * k;
        a[0] = v; a[1] = w; a[2] = v + HT * w; a[3] = v - HT * w;
        a[4] = v - pv; a[5] = w - pw;
    }}
    for (i = 0; i < NA; ++i) y[NA + i] = -y[i];
}}

/* x (NV) = G' y = A' (y_hi - y_lo) */
static void gt_mul(const double *y, double *x) {{
    int k;
    for (k = 0; k < NH; ++k) {{
        const double *a = y + 6 * k, *b = y + NA + 6 * k;
        double z0 = a[0] - b[0], z1 = a[1] - b[1], z2 = a[2] - b[2], z3 = a[3] - b[3];
        double z4 = a[4] - b[4], z5 = a[5] - b[5];
        x[2 * k] = z0 + z2 + z3 + z4;
        x[2 * k + 1] = z1 + HT * (z2 - z3) + z5;
        if (k + 1 < NH) {{
            x[2 * k] -= a[10] - b[10];
            x[2 * k + 1] -= a[11] - b[11];
        }}
    }}
}}

/* L (lower, row-major) = chol(H + A' diag(D_hi + D_lo) A), LINV the reciprocals of its
   diagonal */
static void factor(void) {{
    int i, j, k, m;
    for (i = 0; i < NV; ++i)
        for (j = 0; j <= i; ++j) L[i * NV + j] = H[j * NV + i];
    for (k = 0; k < NH; ++k) {{
        double dd[6];
        for (m = 0; m < 6; ++m) dd[m] = D[6 * k + m] + D[NA + 6 * k + m];
        L[(2 * k) * NV + 2 * k] += dd[0] + dd[2] + dd[3] + dd[4];
        L[(2 * k + 1) * NV + 2 * k + 1] += dd[1] + HT * HT * (dd[2] + dd[3]) + dd[5];
        L[(2 * k + 1) * NV + 2 * k] += HT * (dd[2] - dd[3]);
        if (k) {{
            L[(2 * k - 2) * NV + 2 * k - 2] += dd[4];
            L[(2 * k - 1) * NV + 2 * k - 1] += dd[5];
            L[(2 * k) * NV + 2 * k - 2] -= dd[4];
            L[(2 * k + 1) * NV + 2 * k - 1] -= dd[5];
        }}
    }}
    for (i = 0; i < NV; ++i) {{
        double *li = L + i * NV;
        for (j = 0; j <= i; ++j) {{
            double s = li[j] - dot(li, L + j * NV, 0, j);
            if (i == j) {{
                li[j] = sqrt(s);
                LINV[j] = 1.0 / li[j];
            }} else {{
                li[j] = s * LINV[j];  /* a product, not a division, on the rows' chain */
            }}
        }}
    }}
}}

/* x = (L L')^-1 r */
static void backsolve(const double *r, double *x) {{
    int i, m;
    for (i = 0; i < NV; ++i) {{
        double s = r[i];
        for (m = 0; m < i; ++m) s -= L[i * NV + m] * x[m];
        x[i] = s * LINV[i];
    }}
    /* L' x = y by columns of L' (the rows of L, contiguous) */
    for (i = NV - 1; i >= 0; --i) {{
        const double *li = L + i * NV;
        double xi = x[i] * LINV[i];
        x[i] = xi;
        for (m = 0; m < i; ++m) x[m] -= li[m] * xi;
    }}
}}

/* 1 / max(1, -min(ds / sl), max(ndl / lam)): the step to the boundary */
static double boundary(void) {{
    double worst = 1.0;
    int i;
    for (i = 0; i < NB; ++i) {{
        double a = -DS[i] / SL[i], b = NDL[i] / LAM[i];
        if (a > worst) worst = a;
        if (b > worst) worst = b;
    }}
    return 1.0 / worst;
}}

/* the Newton direction of the system factored last, for the right-hand side T: DXN, the
   slacks' DS and the multipliers' -NDL (``shift``: E of the corrector, 0 for the predictor) */
static void direction(const double *shift) {{
    int i;
    gt_mul(T, R);
    for (i = 0; i < NV; ++i) R[i] += RD[i];
    backsolve(R, DXN);
    g_mul(DXN, DS);
    for (i = 0; i < NB; ++i) {{
        DS[i] -= RP[i];
        NDL[i] = D[i] * DS[i] + (shift ? LAM[i] - shift[i] : LAM[i]);
    }}
}}

static void ipm(void) {{
    int it, i;
    g_mul(X, RP);
    for (i = 0; i < NB; ++i) {{
        SL[i] = B[i] - RP[i];
        if (SL[i] < SLACK0) SL[i] = SLACK0;
        LAM[i] = 1.0;
        RP[i] = RP[i] + SL[i] - B[i];
    }}
    gt_mul(LAM, RD);
    for (i = 0; i < NV; ++i) {{  /* H x from H's lower triangle */
        double s = 0.0;
        int j;
        for (j = 0; j <= i; ++j) s += H[j * NV + i] * X[j];
        for (; j < NV; ++j) s += H[i * NV + j] * X[j];
        RD[i] += s + Q[i];
    }}
    for (it = 0; it < NITER; ++it) {{
        double mu = 0.0, mu_aff = 0.0, a_aff, centre, step;
        for (i = 0; i < NB; ++i) {{
            D[i] = fmin(LAM[i] / SL[i], DMAX);
            mu += SL[i] * LAM[i];
            T[i] = D[i] * RP[i] - LAM[i];
        }}
        mu /= NB;
        factor();
        direction(0);
        a_aff = boundary();
        for (i = 0; i < NB; ++i) mu_aff += (SL[i] + a_aff * DS[i]) * (LAM[i] - a_aff * NDL[i]);
        mu_aff /= NB;
        centre = mu_aff / mu;
        centre = centre * centre * centre;
        for (i = 0; i < NB; ++i) {{
            E[i] = (DS[i] * NDL[i] + centre * mu) / SL[i];
            T[i] += E[i];
        }}
        direction(E);
        step = STEP * boundary();
        for (i = 0; i < NV; ++i) {{
            X[i] -= step * DXN[i];
            RD[i] *= 1.0 - step;
        }}
        for (i = 0; i < NB; ++i) {{
            SL[i] += step * DS[i];
            LAM[i] -= step * NDL[i];
            RP[i] *= 1.0 - step;
        }}
    }}
}}

int chairpilot_nmpc_solve(const double *in, double *out) {{
    int i, j, rc;
    double violation = -INFINITY, worst = -INFINITY;
    double *du = DXN;
    arg_[0] = in;
    res_[0] = J; res_[1] = EV; res_[2] = Q; res_[3] = B; res_[4] = X; res_[5] = BASE;
    res_[6] = SENS;
    rc = chairpilot_nmpc_qp(arg_, res_, iw_, w_, 0);
    if (rc) return rc;
    normal_equations();
    ipm();
    for (i = 0; i < NV; ++i) {{
        out[i] = X[i];
        du[i] = X[i] - in[OFF_UB + i];
    }}
    for (i = 0; i < 7; ++i) out[NV + i] = in[OFF_S0 + i];
    for (i = 0; i < NS; ++i) {{
        double s = BASE[i];
        for (j = 0; j < NV; ++j) s += SENS[j * NS + i] * du[j];
        out[NV + 7 + i] = s;
    }}
    g_mul(X, D);
    for (i = 0; i < NA; ++i) {{
        double over = D[i] - B[i], under = -B[NA + i] - D[i];
        double v = over > under ? over : under;
        if (over != over || under != under) v = NAN;
        if (i < 6 && !(v <= violation)) violation = v;
        if (!(v <= worst)) worst = v;
    }}
    out[NV + 7 + NS] = violation;
    out[NV + 7 + NS + 1] = worst;
    return 0;
}}
"""


def record_vectors(p: NmpcParams, n_steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Inputs and outputs of the numpy scheme along a closed loop on the model itself (a
    curve with an initial offset, the commands through the limits; with ``p.obstacles`` a box
    beside the curve closer than the margin, so that the clearance terms act):
    (ins (n, in), outs)."""
    from chairpilot.runtime.nmpc import (ObstacleMap, feasible_previous, initial_state, nmpc_cold,
                                         nmpc_shift, obstacle_halfplanes, unwrap_to)
    from chairpilot.runtime.nmpc import _f  # the model the plan predicts with
    from chairpilot.runtime.nmpc_engine import pack_input, pack_output

    ts = p.ts
    k = np.arange(n_steps + p.horizon + 1)
    # a reference that speeds up, turns left then right (theta continuous)
    v = np.minimum(0.6, 0.3 * k * ts)
    w = 0.8 * np.sin(0.6 * k * ts)
    th = np.concatenate([[0.0], np.cumsum(w[:-1] * ts)])
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * np.cos(th[:-1]) * ts)])
    y = np.concatenate([[0.0], np.cumsum(v[:-1] * np.sin(th[:-1]) * ts)])
    refs = np.stack([x, y, th, v, w], axis=1)
    box = None
    if p.obstacles is not None:  # a 0.4 m box on the left of the curve, 2 cm off the footprint
        i = min(len(k) - 1, n_steps // 2 + p.horizon)
        side = float(np.max(p.obstacles.corners[:, 1])) + 0.02
        nrm = np.array([-np.sin(th[i]), np.cos(th[i])])
        tan = np.array([np.cos(th[i]), np.sin(th[i])])
        o = np.array([x[i], y[i]]) + side * nrm
        box = ObstacleMap(vertices=np.array([[o - 0.2 * tan, o + 0.2 * tan,
                                              o + 0.2 * tan + 0.4 * nrm,
                                              o - 0.2 * tan + 0.4 * nrm]]))
    state = np.array([0.0, 0.08, 0.1, 0.0, 0.0, 0.0, 0.0])
    plan = nmpc_cold(p, state[:3])
    ins, outs = [], []
    for i in range(n_steps):
        shifted, ref = unwrap_to(nmpc_shift(p, plan), refs[i:i + p.horizon + 1],
                                 float(state[2]))
        s0 = initial_state(shifted, state[:3], float(state[3]), float(state[5]))
        shifted = shifted._replace(u_prev=feasible_previous(p, shifted.u_prev))
        hp = None if box is None else obstacle_halfplanes(p, box, shifted.s[1:])
        res = nmpc_solve(p, s0, ref, shifted, hp)
        ins.append(pack_input(p, s0, ref, shifted, hp))
        outs.append(pack_output(p, res))
        plan = res.plan
        state = _f(p, state[None], res.plan.u[:1])[0]
    return np.array(ins), np.array(outs)


def _sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def generate_nmpc(p: NmpcParams, out_dir: str | Path, *, n_vectors: int = 200) -> dict:
    """Write the sources, the manifest and the test vectors into ``out_dir``; the manifest."""
    import casadi as ca

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    f = symbolic_qp(p)
    gen = ca.CodeGenerator("chairpilot_nmpc.c", {"with_header": True, "casadi_real": "double",
                                                 "casadi_int": "long long int"})
    gen.add(f)
    tmp = out / ".gen"
    tmp.mkdir(exist_ok=True)
    gen.generate(str(tmp) + "/")
    files = {"chairpilot_nmpc.c": (tmp / "chairpilot_nmpc.c").read_bytes(),
             "chairpilot_nmpc.h": (tmp / "chairpilot_nmpc.h").read_bytes(),
             API_SOURCE: _ipm_source(p, f).encode()}
    for name in ("chairpilot_nmpc.c", "chairpilot_nmpc.h"):
        (tmp / name).unlink()
    tmp.rmdir()
    for name, data in files.items():
        write_bytes_atomic(out / name, data)
    ins, outs = record_vectors(p, n_vectors)
    buf = io.BytesIO()
    np.savez(buf, ins=ins, outs=outs)
    write_bytes_atomic(out / "nmpc_vectors.npz", buf.getvalue())
    manifest = {"kind": KIND, "version": VERSION, "fingerprint": fingerprint(p),
                "horizon": p.horizon, "qp_iterations": p.solver.qp_iterations,
                "n_in": in_size(p), "n_out": out_size(p),
                "sources": {name: _sha(data) for name, data in files.items()},
                "files": sorted([*files, "nmpc_vectors.npz", MANIFEST]),
                "n_vectors": int(len(ins))}
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    assert set(SOURCES) <= set(files)
    return manifest


def nmpc_engine_for(p: NmpcParams):
    """The compiled engine of ``p``, generated once into the cache (needs casadi)."""
    from chairpilot.runtime.cengine import cache_dir
    from chairpilot.runtime.nmpc_engine import load_nmpc_engine

    key = fingerprint(p)[:32]
    directory = cache_dir() / "nmpc-sources" / key
    if not (directory / MANIFEST).is_file():
        generate_nmpc(p, directory, n_vectors=20)
    return load_nmpc_engine(directory, p)
