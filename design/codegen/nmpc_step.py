"""The NMPC tracker's real-time iteration as generated C (CasADi), with test vectors.

``chairpilot codegen --tracker nmpc`` writes, for the design's ``tracker.nmpc``:

* ``chairpilot_nmpc.c`` / ``.h``: CasADi's C99 code of one real-time iteration -- the same
  steps as :func:`chairpilot.runtime.nmpc.nmpc_solve`: the Gauss-Newton linearisation about the shifted
  plan (multiple shooting), the condensing, and exactly ``qp_iterations`` interior-point
  iterations (one CasADi function, called ``qp_iterations`` times: the loop is unrolled, the
  work per period fixed); linear systems by CasADi's own LDL' factorisation (no heap, no
  BLAS);
* ``nmpc_api.c``: ``int chairpilot_nmpc_solve(const double *in, double *out)`` over static work
  arrays (the layout in :mod:`chairpilot.runtime.nmpc_engine`);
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
from chairpilot.runtime.nmpc import (NC, NU, NX, NmpcParams, _constants, _SLACK0, _STEP, _TINY, constraint_matrix,
                          nmpc_solve)
from chairpilot.runtime.nmpc_engine import (API_SOURCE, KIND, MANIFEST, SOURCES, VERSION, fingerprint,
                                 in_size, out_size)

__all__ = ["symbolic_solve", "generate_nmpc", "nmpc_engine_for", "record_vectors"]


def _model(ca, p: NmpcParams, s, u):
    ts = p.ts
    lv = ca.mtimes(ca.DM(p.lag_v.a), s[3:5]) + ca.DM(p.lag_v.b) * u[0]
    lw = ca.mtimes(ca.DM(p.lag_w.a), s[5:7]) + ca.DM(p.lag_w.b) * u[1]
    return ca.vertcat(s[0] + ts * s[3] * ca.cos(s[2]), s[1] + ts * s[3] * ca.sin(s[2]),
                      s[2] + ts * s[5], lv, lw)


def _max_step(ca, v, dv):
    neg = dv < 0
    return ca.fmin(1.0, ca.mmin(ca.if_else(neg, -v / ca.if_else(neg, dv, -1.0), 1.0)))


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


def _ipm_iteration(ca, p: NmpcParams):
    """One interior-point iteration as a CasADi Function (x, sl, lam, H, q, b) -> (x, sl, lam)."""
    n = p.horizon * NU
    m = 2 * p.horizon * NC
    a = ca.sparsify(ca.DM(constraint_matrix(p)))
    g = ca.vertcat(a, -a)
    x = ca.MX.sym("x", n)
    sl = ca.MX.sym("sl", m)
    lam = ca.MX.sym("lam", m)
    h = ca.MX.sym("h", n, n)
    q = ca.MX.sym("q", n)
    b = ca.MX.sym("b", m)
    rd = ca.mtimes(h, x) + q + ca.mtimes(g.T, lam)
    rp = ca.mtimes(g, x) + sl - b
    mu = ca.dot(sl, lam) / m
    d = lam / sl
    kkt = h + ca.mtimes(g.T, ca.mtimes(ca.diag(d), g))
    rc = sl * lam
    t = (-rc + lam * rp) / sl
    dx = ca.solve(kkt, -rd - ca.mtimes(g.T, t), "ldl")
    ds = -rp - ca.mtimes(g, dx)
    dl = (-rc - lam * ds) / sl
    a_aff = ca.fmin(_max_step(ca, sl, ds), _max_step(ca, lam, dl))
    mu_aff = ca.dot(sl + a_aff * ds, lam + a_aff * dl) / m
    centre = (mu_aff / mu) ** 3
    rc = rc + ds * dl - centre * mu
    t = (-rc + lam * rp) / sl
    dx = ca.solve(kkt, -rd - ca.mtimes(g.T, t), "ldl")
    ds = -rp - ca.mtimes(g, dx)
    dl = (-rc - lam * ds) / sl
    step = _STEP * ca.fmin(_max_step(ca, sl, ds), _max_step(ca, lam, dl))
    return ca.Function("chairpilot_nmpc_ipm", [x, sl, lam, h, q, b],
                       [x + step * dx, sl + step * ds, lam + step * dl])


def symbolic_solve(p: NmpcParams):
    """The CasADi Function ``chairpilot_nmpc``: flat input -> flat output (see
    :mod:`chairpilot.runtime.nmpc_engine` for the layout), the same iteration as
    :func:`chairpilot.runtime.nmpc.nmpc_solve` (after its move of the previous command into the limits,
    which the caller does)."""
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
    node = [sb[k * NX:(k + 1) * NX] for k in range(n + 1)]
    uk = [ub[k * NU:(k + 1) * NU] for k in range(n)]
    b_in = ca.DM(c.b_in)
    w = c.wdiag
    gm = ca.MX(NX, n * NU)
    gk = s0 - node[0]
    h_s = ca.MX(n * NU, n * NU)
    q_s = ca.MX(n * NU, 1)
    sens = []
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
        sens.append((gm, gk))
        r = ref[(k + 1) * 5:(k + 2) * 5]
        cr, sr = ca.cos(r[2]), ca.sin(r[2])
        zero = ca.MX(1, 1)
        jr = ca.vertcat(
            ca.horzcat(-sr * w[k, 0], cr * w[k, 0], zero, zero, zero, zero, zero),
            ca.horzcat(cr * w[k, 1], sr * w[k, 1], zero, zero, zero, zero, zero),
            ca.horzcat(zero, zero, w[k, 2], zero, zero, zero, zero),
            ca.horzcat(zero, zero, zero, w[k, 3], zero, zero, zero),
            ca.horzcat(zero, zero, zero, zero, zero, w[k, 4], zero))
        rs = ca.vertcat(r[0], r[1], r[2], r[3], 0.0, r[4], 0.0)
        e = node[k + 1] + gk - rs
        jg = ca.mtimes(jr, gm)
        h_s = h_s + ca.mtimes(jg.T, jg)
        q_s = q_s + ca.mtimes(jg.T, ca.mtimes(jr, e))
    del b_in
    h = h_s + ca.sparsify(ca.DM(c.p_u))
    q = q_s - ca.mtimes(h_s, ub) - ca.mtimes(ca.sparsify(ca.DM(c.l1)), u_prev) - ca.mtimes(ca.sparsify(ca.DM(c.l2)),
                                                                              u_prev2)
    hi_row = [lim.v_max, lim.w_max, lim.wheel_speed_max, lim.wheel_speed_max,
              lim.a_max * ts, lim.alpha_max * ts]
    shift = ca.vertcat(ca.MX(4, 1), u_prev, ca.MX(NC * (n - 1), 1))
    hi = ca.DM(np.tile(hi_row, n)) + shift
    lo = -ca.DM(np.tile(hi_row, n)) + shift
    bb = ca.vertcat(hi, -lo)
    a = ca.sparsify(ca.DM(constraint_matrix(p)))
    g = ca.vertcat(a, -a)
    x = _feasible_start(ca, p, u_prev, uk)
    sl = ca.fmax(bb - ca.mtimes(g, x), _SLACK0)
    lam = ca.DM.ones(2 * n * NC)
    it = _ipm_iteration(ca, p)
    for _ in range(p.solver.qp_iterations):
        x, sl, lam = it(x, sl, lam, h, q, bb)
    du = x - ub
    states = [s0] + [node[k + 1] + sens[k][1] + ca.mtimes(sens[k][0], du) for k in range(n)]
    ax = ca.mtimes(a, x)
    over = ca.fmax(ax - hi, lo - ax)
    out = ca.vertcat(x, *states, ca.mmax(over[:NC]), ca.mmax(over))
    return ca.Function("chairpilot_nmpc", [z], [out])


def _api_source(f) -> str:
    return "\n".join([
        "/* chairpilot: the NMPC iteration over static work arrays (generated). */",
        '#include "chairpilot_nmpc.h"', "",
        f"static const casadi_real *arg_[{max(1, f.sz_arg())}];",
        f"static casadi_real *res_[{max(1, f.sz_res())}];",
        f"static casadi_int iw_[{max(1, f.sz_iw())}];",
        f"static casadi_real w_[{max(1, f.sz_w())}];", "",
        "int chairpilot_nmpc_solve(const double *in, double *out) {",
        "    arg_[0] = in;", "    res_[0] = out;",
        "    return chairpilot_nmpc(arg_, res_, iw_, w_, 0);", "}", ""])


def record_vectors(p: NmpcParams, n_steps: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """Inputs and outputs of the numpy scheme along a closed loop on the model itself (a
    curve with an initial offset, the commands through the limits): (ins (n, in), outs)."""
    from chairpilot.runtime.nmpc import feasible_previous, initial_state, nmpc_cold, nmpc_shift, unwrap_to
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
    state = np.array([0.0, 0.08, 0.1, 0.0, 0.0, 0.0, 0.0])
    plan = nmpc_cold(p, state[:3])
    ins, outs = [], []
    for i in range(n_steps):
        shifted, ref = unwrap_to(nmpc_shift(p, plan), refs[i:i + p.horizon + 1],
                                 float(state[2]))
        s0 = initial_state(shifted, state[:3], float(state[3]), float(state[5]))
        shifted = shifted._replace(u_prev=feasible_previous(p, shifted.u_prev))
        res = nmpc_solve(p, s0, ref, shifted)
        ins.append(pack_input(p, s0, ref, shifted))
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
    f = symbolic_solve(p)
    gen = ca.CodeGenerator("chairpilot_nmpc.c", {"with_header": True, "casadi_real": "double",
                                                 "casadi_int": "long long int"})
    gen.add(f)
    tmp = out / ".gen"
    tmp.mkdir(exist_ok=True)
    gen.generate(str(tmp) + "/")
    files = {"chairpilot_nmpc.c": (tmp / "chairpilot_nmpc.c").read_bytes(),
             "chairpilot_nmpc.h": (tmp / "chairpilot_nmpc.h").read_bytes(),
             API_SOURCE: _api_source(f).encode()}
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
