"""The control step as generated C: CasADi builds it symbolically, writes C99 and test vectors.

What is generated
-----------------
One C file ``chairpilot_step.c`` (and its header) holds four CasADi functions, each with one
flat input and one flat output vector (layouts in :mod:`chairpilot.runtime.cengine`):

* ``chairpilot_track``: the tracking law (3.4)-(3.5);
* ``chairpilot_limit``: the S4 motion limits of the targets (speed, wheel rim speed with the
  curvature kept, acceleration, jerk);
* ``chairpilot_drive``: both drive loops (the neural pair with its online learning, weight
  projection and divergence guards, or the PID pair), the v output's bleed at rest, the
  anti-windup hold, the latched PID fallback, the reference feed-forward, the compensator
  K = D V and the input saturation;
* ``chairpilot_step``: the three in sequence, as the loop chains them.

The tracker and the limiter are not transcribed: the runtime's own kernels
(:func:`chairpilot.runtime.tracker.tracker_step`, :func:`chairpilot.runtime.limits.limit_velocity`) are evaluated on
CasADi symbols through a CasADi ops namespace (:func:`casadi_ops`; the kernels' guards answer
"undecided", so every general branch is kept, and a select is ``casadi.if_else``). The drive step
is written here on symbols operation by operation in the order of
:func:`chairpilot.runtime.drive.drive_step` (its numpy form, with packed weights and shortcuts, has no ops
namespace); the test vectors -- produced by running the Python runtime itself -- and the
equality tests hold the two together.

A hand-written wrapper ``chairpilot_api.c`` gives every function the call
``int chairpilot_<name>_eval(const double *in, double *out)`` with the work arrays as static
arrays sized by the generated macros: no heap, no allocation at all (and so not re-entrant).
CasADi leaves some parameters of its generated functions unused; :func:`quiet_unused` adds a
``(void)`` use of each, so the sources compile with ``cc -std=c99 -Wall -Wextra -Werror -O2``.

Also written: ``Makefile`` (the shared library, the harness, ``make check``), ``harness.c`` (it
replays ``vectors.bin`` and reports the largest relative difference and the time per step),
``vectors.bin`` (test vectors, :func:`write_vectors`) and the manifest
``chairpilot_codegen.json`` (sha256 of every source, the design's sha256, the controller, the
coefficient fingerprint and the state layout) that :mod:`chairpilot.runtime.cengine` checks before it
builds and loads the library.

Floating point: the C step agrees with the Python step to about 1e-15 relative per step; the
only differences are the order of the sums of products (numpy's ``vecdot``) and ``tanh``
(numpy's may differ from libm's in the last bit). ``sin``, ``cos``, ``sqrt``, ``floor``,
``remainder`` and ``copysign`` are libm's on both sides. The C must be compiled without
``-ffast-math`` (NaN tests and the exact remainder depend on IEEE semantics).

Example
-------
>>> from chairpilot.runtime.artefact import load_design
>>> res = generate(load_design("build/design.json"), "nn", "build/codegen")  # doctest: +SKIP
>>> sorted(res.files)                                                        # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import re
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.atomicfile import check_output_path, write_bytes_atomic, write_text_atomic
from chairpilot.runtime.cengine import (DRIVE_IN_EXTRA, DRIVE_OUT_EXTRA, LIMIT_IN, LIMIT_OUT, MANIFEST_KIND,
                             MANIFEST_NAME, MANIFEST_VERSION, STEP_IN_EXTRA, STEP_OUT_EXTRA,
                             STEP_STATE_EXTRA,
                             TRACK_IN, TRACK_OUT, DriveLayout, coefficients_fingerprint,
                             drive_layout, drive_state_from_vector, drive_state_vector)
from chairpilot.runtime.drive import (FALLBACK_ERROR_GROWTH, FALLBACK_NONFINITE, FALLBACK_WEIGHT_BOUND,
                           DriveCoeffs, drive_coeffs, drive_init, drive_step)
from chairpilot.runtime.limits import LimiterState, MotionLimits, limit_velocity, motion_limits
from chairpilot.runtime.model import TrackerGains
from chairpilot.runtime.numerics import Ops, ops_namespace
from chairpilot.runtime.tracker import tracker_step

from chairpilot.design.errors import DesignError

__all__ = ["FUNCTIONS", "StepSpec", "CodegenResult", "casadi_ops", "step_spec",
           "symbolic_functions", "quiet_unused", "reference_eval", "scenario_inputs",
           "reference_vectors", "write_vectors", "read_vectors", "generate", "engine_for",
           "VECTORS_MAGIC"]

#: the generated functions, in the order of the C file
FUNCTIONS = ("track", "limit", "drive", "step")
VECTORS_MAGIC = b"CPVEC001"
DEFAULT_VECTORS = 4000


# --------------------------------------------------------------------------- CasADi namespace

def _casadi():
    try:
        import casadi as ca
    except ImportError:  # pragma: no cover - the design extra is installed with the tests
        raise DesignError("chairpilot codegen needs casadi: pip install 'chairpilot[design]'"
                          ) from None
    return ca


def casadi_ops() -> Ops:
    """The runtime's ops namespace (:mod:`chairpilot.runtime.numerics`) for CasADi SX expressions.

    ``real_or_zero`` maps NaN to 0 with ``|x| <= inf`` (CasADi folds ``x == x`` to true);
    the guards ``any``/``all`` answer "undecided" (True/False), so a kernel keeps its general
    branch, which gives the same values as the branch a guard skips.
    """
    ca = _casadi()

    def clip(x, lo, hi):
        return ca.if_else(x < lo, lo, ca.if_else(x > hi, hi, x))

    def real_or_zero(x):
        return ca.if_else(ca.fabs(x) <= ca.inf, x, 0.0)

    return ops_namespace(
        "casadi_codegen", "CasADi SX expressions, for code generation.",
        real=lambda x: x, real_or_zero=real_or_zero, abs=ca.fabs, sqrt=ca.sqrt,
        floor=ca.floor, sin=ca.sin, cos=ca.cos, copysign=ca.copysign, remainder=ca.remainder,
        where=ca.if_else, clip=clip, not_=ca.logic_not, any=lambda c: True,
        all=lambda c: False)


@contextlib.contextmanager
def _sx_logic() -> Iterator[None]:
    """``&`` and ``|`` on SX conditions while the kernels are evaluated on symbols (the
    kernels combine conditions with them; CasADi's SX spells them logic_and/logic_or)."""
    ca = _casadi()
    names = ("__and__", "__rand__", "__or__", "__ror__")
    saved = {n: ca.SX.__dict__.get(n) for n in names}
    ca.SX.__and__ = lambda a, b: ca.logic_and(a, b)
    ca.SX.__rand__ = lambda a, b: ca.logic_and(b, a)
    ca.SX.__or__ = lambda a, b: ca.logic_or(a, b)
    ca.SX.__ror__ = lambda a, b: ca.logic_or(b, a)
    try:
        yield
    finally:
        for n, f in saved.items():
            if f is None:
                delattr(ca.SX, n)
            else:
                setattr(ca.SX, n, f)


# --------------------------------------------------------------------------- what is generated

@dataclass(frozen=True)
class StepSpec:
    """Everything the generated step folds in (from one design and controller)."""

    design: DriveDesign
    coeffs: DriveCoeffs
    gains: TrackerGains
    limits: MotionLimits
    layout: DriveLayout

    @property
    def ts(self) -> float:
        return float(self.coeffs.ts)

    def sizes(self) -> dict[str, tuple[int, int]]:
        """(inputs, outputs) of each generated function."""
        n = self.layout.size
        return {"track": (TRACK_IN, TRACK_OUT), "limit": (LIMIT_IN, LIMIT_OUT),
                "drive": (n + DRIVE_IN_EXTRA, n + DRIVE_OUT_EXTRA),
                "step": (STEP_IN_EXTRA + STEP_STATE_EXTRA + n,
                         STEP_OUT_EXTRA + STEP_STATE_EXTRA + n)}

    def fingerprint(self) -> str:
        return coefficients_fingerprint(self.coeffs, self.gains, self.limits)


def step_spec(design: DriveDesign, controller: str = "nn", *, feedforward: bool = True
              ) -> StepSpec:
    """The :class:`StepSpec` of a loaded design (the loop's coefficients for ``controller``)."""
    coeffs = drive_coeffs(design, controller, feedforward=feedforward)
    return StepSpec(design=design, coeffs=coeffs, gains=design.tracker,
                    limits=motion_limits(design.limits, design.geometry),
                    layout=drive_layout(coeffs))


def _finite(ca, x):
    return ca.fabs(x) < ca.inf


def _dot(terms: Sequence[tuple[Any, Any]]):
    """a0 b0 + a1 b1 + ... summed left to right (as numpy's row-by-row ``vecdot``)."""
    acc = None
    for a, b in terms:
        acc = a * b if acc is None else acc + a * b
    return acc if acc is not None else 0.0


@dataclass(frozen=True)
class _Sym:
    """The drive state's parts as lists of SX scalars, and the step's constants."""

    spec: StepSpec
    parts: dict[str, list]

    def __getitem__(self, name: str) -> list:
        return self.parts[name]

    def w_ix(self, j: int, i: int, m: int) -> int:
        """Index of weight (loop j, unit i, column m) in the packed (2, H, 4) weights."""
        return (j * self.spec.layout.h + i) * 4 + m

    def units(self, j: int) -> range:
        """The units of loop j. The smaller network's padded units have zero weights and
        gradients, which stay exactly zero in drive_step (zero output, zero gradient): they
        are carried, not computed."""
        return range(self.spec.layout.n_hidden[j])


def _errors(sym: _Sym, target, measured, nn: bool) -> tuple[list, list, list, list]:
    """Loop errors (a non-finite one replaced by the last), their finiteness, the neural
    inputs [e - e1, e, e - 2 e1 + e2] and the incremental PID's increment, per loop."""
    ca = _casadi()
    k = sym.spec.coeffs.consts
    e1, e2 = sym["e1"], sym["e2"]
    e, finite_e, xin, du_pid = [], [], [], []
    for j in range(2):
        ej = target[j] - measured[j]
        fj = _finite(ca, ej)
        ej = ca.if_else(fj, ej, e1[j])
        e.append(ej)
        finite_e.append(fj)
        if nn:  # e * [1, 1, 1] + e1 * [-1, 0, -2] + e2 * [0, 0, 1], term by term (exact)
            xj = [ej - e1[j], ej, (ej - 2.0 * e1[j]) + e2[j]]
            xin.append(xj)
            du_pid.append(_dot([(float(k.gains[j, m]), xj[m]) for m in range(3)]))
        else:
            du_pid.append(float(k.pid_e[j]) * ej + float(k.pid_e1[j]) * e1[j]
                          + float(k.pid_e2[j]) * e2[j])
    return e, finite_e, xin, du_pid


def _envelope(sym: _Sym, target) -> tuple[list, list, list]:
    """(finite target, lagged target, envelope of the target motion) per loop."""
    ca = _casadi()
    k = sym.spec.coeffs.consts
    beta, decay = float(k.beta), float(k.decay)
    t_ok, t_lag, env = [], [], []
    for j in range(2):
        t0 = sym["t_lag"][j]
        tj = ca.if_else(_finite(ca, target[j]), target[j], t0)
        lj = t0 + beta * (tj - t0)
        a, b = sym["env"][j] * decay, ca.fabs(tj - lj)
        t_ok.append(tj)
        t_lag.append(lj)
        env.append(ca.if_else(a >= b, a, b))  # np.maximum (no NaN reaches it)
    return t_ok, t_lag, env


def _learn_and_project(sym: _Sym, e, finite_e, learn) -> tuple[list, list, list]:
    """The online update with the stored gradient, the weight norms and the projection onto
    the ball: (weights, norms, at the bound per loop)."""
    ca = _casadi()
    c = sym.spec.coeffs
    k = c.consts
    p, g = sym["weights"], sym["gradients"]
    p_new = list(p)
    active = ca.logic_not(sym["fallback"][0])
    if c.adapt:
        for j in range(2):
            ok = ca.logic_and(ca.logic_and(finite_e[j], active), learn)
            # where(ok, p + step g, p) as p + (ok ? step : 0) g: the same values, as the
            # stored gradient g is finite whenever the weights are
            step = ca.if_else(ok, float(k.lr_jac[j]) * e[j], 0.0)
            for i in sym.units(j):
                for m in range(4):
                    ix = sym.w_ix(j, i, m)
                    p_new[ix] = p[ix] + step * g[ix]
    bound = float(k.bound)
    norm, hit = [], []
    for j in range(2):
        ixs = [sym.w_ix(j, i, m) for i in sym.units(j) for m in range(4)]
        nj = ca.sqrt(_dot([(p_new[ix], p_new[ix]) for ix in ixs]))
        norm.append(nj)
        hit.append(nj > bound if c.adapt else None)
        if c.adapt:  # projection onto the ball: a factor exactly 1 inside it
            factor = bound / ca.fmax(nj, bound)
            for ix in ixs:
                p_new[ix] = p_new[ix] * factor
    return p_new, norm, hit


def _neural(sym: _Sym, e, finite_e, xin, du_pid, env, learn) -> dict[str, Any]:
    """The neural pair: forward pass, divergence guards (S7) and the latched PID fallback."""
    ca = _casadi()
    c = sym.spec.coeffs
    k = c.consts
    p_new, norm, hit = _learn_and_project(sym, e, finite_e, learn)
    fallback0, reason0 = sym["fallback"][0], sym["reason"][0]
    active = ca.logic_not(fallback0)
    xe, h, du_nn = [], [], []
    for j in range(2):
        xej = [float(k.scale[j, m]) * xin[j][m] for m in range(3)]
        hj = [ca.tanh(_dot([(p_new[sym.w_ix(j, i, m)], xej[m]) for m in range(3)]))
              for i in sym.units(j)]
        xe.append(xej)
        h.append(hj)
        du_nn.append(_dot([(p_new[sym.w_ix(j, i, 3)], hj[i]) for i in sym.units(j)]))
    bad, flag, grow = [], [], []
    for j in range(2):
        bj = ca.logic_not(_finite(ca, norm[j] + du_nn[j]))
        growing = ca.fabs(e[j]) > float(k.growth_factor) * env[j] + float(k.growth_floor[j])
        gj = (sym["grow_count"][j] + 1.0) * ca.if_else(ca.logic_and(growing, active), 1.0, 0.0)
        fj = ca.logic_or(bj, gj >= float(k.growth_steps))
        if c.adapt:
            fj = ca.logic_or(fj, hit[j])
        bad.append(bj)
        grow.append(gj)
        flag.append(ca.logic_and(fj, active))
    trig = ca.logic_or(flag[0], flag[1])
    at_bound = ca.logic_or(hit[0], hit[1]) if c.adapt else 0.0
    code = ca.if_else(ca.logic_or(bad[0], bad[1]), float(FALLBACK_NONFINITE),
                      ca.if_else(at_bound, float(FALLBACK_WEIGHT_BOUND),
                                 float(FALLBACK_ERROR_GROWTH)))
    fallback = ca.if_else(ca.logic_or(fallback0, trig), 1.0, 0.0)
    ok = [ca.logic_and(ca.logic_and(finite_e[j], ca.logic_not(fallback)), learn)
          for j in range(2)]
    return {"du": [ca.if_else(fallback, du_pid[j], du_nn[j]) for j in range(2)],
            "weights": p_new, "xe": xe, "h": h, "grow": grow, "ok": ok, "fallback": fallback,
            "reason": ca.if_else(trig, code, reason0)}


def _output_stage(sym: _Sym, du, t_ok, e) -> tuple[list, list, list, list]:
    """The v output's bleed at rest, anti-windup, loop-output saturation, feed-forward,
    compensator K and the chair's saturation: (u, free, compensator output
    z = [u_raw; xk(k+1)], u_chair)."""
    ca = _casadi()
    c = sym.spec.coeffs
    k = c.consts
    u, u_in, free = [], [], []
    for j in range(2):
        dj = ca.if_else(_finite(ca, du[j]), du[j], 0.0)
        push = ca.sign(dj)
        umax = float(k.u_max[j])
        uff = float(c.feedforward[j]) * t_ok[j]
        u0 = sym["u"][j]
        if k.bleeds and j == 0:  # measured at rest with a zero v target: the v output bleeds
            rs, tv = float(k.rest_speed), t_ok[0]
            still = ca.logic_and(
                ca.logic_and(ca.logic_and(ca.fabs(tv) < rs, ca.fabs(e[0]) < rs),
                             ca.logic_and(ca.fabs(sym["e1"][0]) < rs,
                                          ca.fabs(sym["e2"][0]) < rs)),
                ca.logic_or(tv == 0.0, u0 * tv < 0.0))
            u0 = ca.if_else(still, u0 * float(k.rest[0]), u0)
        fr = ca.logic_not(ca.logic_or((u0 + uff) * push >= umax,
                                      sym["u_chair"][j] * (float(k.sign[j]) * push) >= umax))
        uj = _clamp(ca, u0 + ca.if_else(fr, dj, 0.0), umax)
        free.append(fr)
        u.append(uj)
        u_in.append(_clamp(ca, uj + uff, umax))
    nk, xk = sym.spec.layout.nk, sym["xk"]
    zk = []
    for r in range(2 + nk):
        z = _dot([(float(k.comp_u[r, m]), u_in[m]) for m in range(2)])
        if nk:
            z = z + _dot([(float(k.comp_x[r, m]), xk[m]) for m in range(nk)])
        zk.append(z)
    u_chair = [_clamp(ca, zk[j], float(k.u_max[j])) for j in range(2)]
    return u, free, zk, u_chair


def _gradients(sym: _Sym, nn_out: dict[str, Any], free, zk) -> list:
    """du(k)/dw for the next step, zero where the increment did not reach the chair."""
    ca = _casadi()
    k = sym.spec.coeffs.consts
    g_new = list(sym["gradients"])
    p, xe, h = nn_out["weights"], nn_out["xe"], nn_out["h"]
    for j in range(2):
        applied = ca.logic_and(ca.logic_and(free[j], ca.fabs(zk[j]) <= float(k.u_max[j])),
                               nn_out["ok"][j])
        for i in sym.units(j):
            d = p[sym.w_ix(j, i, 3)] * (1.0 - h[j][i] * h[j][i])
            for m in range(3):
                g_new[sym.w_ix(j, i, m)] = ca.if_else(applied, d * xe[j][m], 0.0)
            g_new[sym.w_ix(j, i, 3)] = ca.if_else(applied, h[j][i], 0.0)
    return g_new


def _symbolic_drive(spec: StepSpec, x, target, measured, learn) -> tuple[list, list, list]:
    """The drive step on symbols, in the operations and order of chairpilot.runtime.drive.drive_step.

    Returns (u_chair[2], u[2], new state[n]) as lists of SX scalars.
    """
    c = spec.coeffs
    sym = _Sym(spec, {name: [x[i] for i in range(a, b)]
                      for name, (a, b) in spec.layout.offsets().items()})
    nn = c.controller == "nn"
    e, finite_e, xin, du_pid = _errors(sym, target, measured, nn)
    t_ok, t_lag, env = _envelope(sym, target)
    p_new, g_new = sym["weights"], sym["gradients"]
    grow, fallback, reason = sym["grow_count"], sym["fallback"][0], sym["reason"][0]
    du = du_pid
    if nn:
        nn_out = _neural(sym, e, finite_e, xin, du_pid, env, learn)
        du, p_new, grow = nn_out["du"], nn_out["weights"], nn_out["grow"]
        fallback, reason = nn_out["fallback"], nn_out["reason"]
    u, free, zk, u_chair = _output_stage(sym, du, t_ok, e)
    if nn and c.adapt:
        g_new = _gradients(sym, nn_out, free, zk)
    state = (e + sym["e1"] + u + u_chair + zk[2:] + p_new + g_new + t_lag + env + grow
             + [fallback, reason])
    return u_chair, u, state


def _clamp(ca, x, m: float):
    """np.minimum(np.maximum(x, -m), m) for a finite x."""
    lo = ca.if_else(x >= -m, x, -m)
    return ca.if_else(lo <= m, lo, m)


def _function(name: str, x, outputs: list):
    """A CasADi function of one flat input and one flat output, common subexpressions merged
    (``casadi.cse``: the same value computed twice by the kernels is computed once)."""
    ca = _casadi()
    return ca.Function(name, [x], [ca.cse(ca.vertcat(*outputs))])


def _limiter_pieces(spec: StepSpec, ops: Ops) -> tuple[Any, Any]:
    """The S4 limiter in two SX functions, so that C runs the bisection only when needed.

    ``front``: (v, w, a, alpha, v_t, w_t, scale) -> (pv, pw, feasible): the body of
    :func:`chairpilot.runtime.limits.limit_velocity` up to its feasibility guard, with the runtime's own
    pieces; ``bisect``: (v, w, a, alpha, scale, pv, pw) -> (pv, pw) after
    :func:`chairpilot.runtime.limits._bisect` (called where the preferred accelerations are infeasible).
    The new state is then (v + pv ts, w + pw ts, pv, pw). Python runs every branch of the
    limiter as selects; the generated C skips the bisection's twelve feasibility tests in the
    periods that do not need them (the equality tests cover both).
    """
    ca = _casadi()
    from chairpilot.runtime import limits as L

    lim, dt = spec.limits, spec.ts
    tol = 1.0 + L._EPS
    jv, jw = lim.jerk_max * dt, lim.angular_jerk_max * dt

    def box(scale):
        return (lim.v_max * scale * tol, lim.w_max * scale * tol,
                lim.wheel_speed_max * scale * tol)

    x = ca.SX.sym("in", 7)
    scale = x[6]
    vmax, wmax, wheel = lim.v_max * scale, lim.w_max * scale, lim.wheel_speed_max * scale
    vt, wt = ops.real_or_zero(x[4]), ops.real_or_zero(x[5])
    vt, wt = ops.clip(vt, -L._HUGE, L._HUGE), ops.clip(wt, -L._HUGE, L._HUGE)
    vt, wt = L._wheel_saturate(vt, wt, lim.half_track, wheel, vmax, wmax, ops)
    pv = L._preferred(x[0], x[2], vt, dt, lim.a_max, jv, ops)
    pw = L._preferred(x[1], x[3], wt, dt, lim.alpha_max, jw, ops)
    feasible = L._feasible(lim, box(scale), x[0], x[1], pv, pw, dt, ops)
    front = _function("chairpilot_limit_front", x, [pv, pw, feasible])

    y = ca.SX.sym("in", 7)
    state = LimiterState(y[0], y[1], y[2], y[3])
    bv, bw = L._bisect(lim, box(y[4]), state, ca.SX(0.0), y[5], y[6], jv, jw, dt, ops)
    bisect = _function("chairpilot_limit_bisect", y, [bv, bw])
    return front, bisect


def _mx_limit(spec: StepSpec, pieces, state, vt, wt, scale):
    """The limiter on MX: (v, w, new state[4]) with the bisection short-circuited."""
    ca = _casadi()
    front, bisect = pieces
    fr = front(ca.vertcat(state, vt, wt, scale))
    pv, pw, feasible = fr[0], fr[1], fr[2]
    acc = ca.if_else(feasible, ca.vertcat(pv, pw),
                     bisect(ca.vertcat(state, scale, pv, pw)), True)
    v = state[0] + acc[0] * spec.ts
    w = state[1] + acc[1] * spec.ts
    return v, w, [v, w, acc[0], acc[1]]


def symbolic_functions(spec: StepSpec) -> dict[str, Any]:
    """The four CasADi functions ``chairpilot_<name>`` of :data:`FUNCTIONS` (their arguments
    and results are consecutive parts of one flat input and one flat output), and the two SX
    pieces of the limiter they call (``limit_front``, ``limit_bisect``)."""
    ca = _casadi()
    ops = casadi_ops()
    n = spec.layout.size
    out = {}
    with _sx_logic():
        x = ca.SX.sym("in", TRACK_IN)
        vt, wt = tracker_step(spec.gains, (x[0], x[1], x[2]), [x[i] for i in range(3, 8)],
                              ops=ops)
        out["track"] = _function("chairpilot_track", x, [vt, wt])

        pieces = _limiter_pieces(spec, ops)
        out["limit_front"], out["limit_bisect"] = pieces
        x = ca.MX.sym("in", LIMIT_IN)
        v, w, st = _mx_limit(spec, pieces, x[0:4], x[4], x[5], x[6])
        out["limit"] = ca.Function("chairpilot_limit", [x], [ca.vertcat(v, w, *st)])

        # drive and step take the state as a second argument and give the new state as a
        # second result (parts of the same flat arrays, see :func:`_parts`): the step passes
        # the state by pointer instead of copying it
        xs, xe = ca.SX.sym("state", n), ca.SX.sym("in", DRIVE_IN_EXTRA)
        uc, u, st2 = _symbolic_drive(spec, xs, [xe[0], xe[1]], [xe[2], xe[3]], xe[4] != 0.0)
        out["drive"] = ca.Function("chairpilot_drive", [xs, xe],
                                   [ca.cse(ca.vertcat(*uc, *u)), ca.cse(ca.vertcat(*st2))])

        x = ca.MX.sym("in", STEP_IN_EXTRA)
        xl, xs = ca.MX.sym("limiter", STEP_STATE_EXTRA), ca.MX.sym("state", n)
        t = out["track"](x[0:8])
        vt, wt = t[0], t[1]
        vc, wc, st = _mx_limit(spec, pieces, xl, vt, wt, x[8])
        ucu, st2 = out["drive"](xs, ca.vertcat(vc, wc, x[9:12]))
        out["step"] = ca.Function("chairpilot_step", [x, xl, xs],
                                  [ca.vertcat(vt, wt, vc, wc, ucu), ca.vertcat(*st), st2])
    for name, (n_in, n_out) in spec.sizes().items():
        f = out[name]
        got = (sum(f.nnz_in(i) for i in range(f.n_in())),
               sum(f.nnz_out(i) for i in range(f.n_out())))
        assert got == (n_in, n_out), (name, got)
    return out


def _parts(f) -> tuple[list[int], list[int]]:
    """Offsets of a function's arguments in its flat input, and of its results in its flat
    output (the arguments and results follow each other)."""
    def offsets(sizes: list[int]) -> list[int]:
        out, i = [], 0
        for s in sizes:
            out.append(i)
            i += s
        return out
    return (offsets([f.nnz_in(i) for i in range(f.n_in())]),
            offsets([f.nnz_out(i) for i in range(f.n_out())]))


# --------------------------------------------------------------------------- C text

_FUNC_RE = re.compile(
    r"^(?P<head>(?:static |CASADI_SYMBOL_EXPORT )?[A-Za-z_][\w \*]*?\b\w+\((?P<params>[^()]*)\))"
    r"\s*\{", re.M)


def quiet_unused(code: str) -> str:
    """``code`` with a ``(void)name;`` for each parameter a function body does not use.

    CasADi's generated functions take (arg, res, iw, w, mem) whether they use them or not;
    ``-Wextra -Werror`` refuses an unused parameter.
    """
    out, pos = [], 0
    for m in _FUNC_RE.finditer(code):
        start = m.end()  # just after "{"
        depth, i = 1, start
        while depth and i < len(code):
            depth += {"{": 1, "}": -1}.get(code[i], 0)
            i += 1
        body = code[start:i - 1]
        names = []
        for par in m.group("params").split(","):
            par = par.strip()
            if not par or par == "void":
                continue
            name = re.findall(r"\w+", par)[-1]
            if not re.search(rf"\b{re.escape(name)}\b", body):
                names.append(name)
        out.append(code[pos:start])
        if names:
            out.append(" " + " ".join(f"(void){nm};" for nm in names))
        pos = start
    out.append(code[pos:])
    return "".join(out)


def _api_header(spec: StepSpec) -> str:
    lines = ["/* chairpilot: flat calls of the generated control step (see chairpilot_api.c). */",
             "#ifndef CHAIRPILOT_API_H", "#define CHAIRPILOT_API_H", "",
             f"#define CHAIRPILOT_DRIVE_STATE_SIZE {spec.layout.size}",
             "/* the step's state: the limiter's (v, w, a, alpha), then the drive state */",
             f"#define CHAIRPILOT_STEP_STATE_SIZE {STEP_STATE_EXTRA + spec.layout.size}",
             f"#define CHAIRPILOT_TS {spec.ts!r}"]
    for name, (n_in, n_out) in spec.sizes().items():
        up = name.upper()
        lines += [f"#define CHAIRPILOT_{up}_N_IN {n_in}", f"#define CHAIRPILOT_{up}_N_OUT {n_out}"]
    lines.append("")
    for name in FUNCTIONS:
        lines += [f"/* chairpilot_{name}: in[CHAIRPILOT_{name.upper()}_N_IN] -> "
                  f"out[CHAIRPILOT_{name.upper()}_N_OUT]; 0 on success */",
                  f"int chairpilot_{name}_eval(const double *in, double *out);",
                  *(["/* the same, with the drive state in and out as arrays of their own */",
                     "int chairpilot_step_eval_state(const double *in, const double *state, "
                     "double *out,", "                               double *state_out);"]
                    if name == "step" else []),
                  "/* which = 0: inputs, 1: outputs */",
                  f"int chairpilot_{name}_size(int which);"]
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def _state_variant(f: str, ins: list[int], outs: list[int]) -> list[str]:
    """``<f>_eval_state(in, state, out, state_out)``: the step with the drive state in its own
    arrays (a caller alternates two state arrays instead of copying the state back)."""
    # (the first argument and result are the step's own; the others are parts of the state)
    return [f"int {f}_eval_state(const double *in, const double *state, double *out,",
            "                               double *state_out) {",
            f"  {f}_arg[0] = in;",
            *(f"  {f}_arg[{i}] = state + {o - ins[1]};" for i, o in enumerate(ins) if i),
            f"  {f}_res[0] = out;",
            *(f"  {f}_res[{i}] = state_out + {o - outs[1]};" for i, o in enumerate(outs) if i),
            f"  return {f}({f}_arg, {f}_res, {f}_iw, {f}_w, 0);", "}", ""]


def _api_source(spec: StepSpec, functions: dict[str, Any]) -> str:
    parts = ["/* chairpilot: flat calls of the generated control step.",
             " * One flat input and one flat output array per function; the work arrays are",
             " * static (no heap, no allocation), so the calls are not re-entrant. */",
             '#include "chairpilot_step.h"', '#include "chairpilot_api.h"', ""]
    for name in FUNCTIONS:
        f = f"chairpilot_{name}"
        up = name.upper()
        ins, outs = _parts(functions[name])
        parts += [
            f"static const casadi_real *{f}_arg[{f}_SZ_ARG + 1];",
            f"static casadi_real *{f}_res[{f}_SZ_RES + 1];",
            f"static casadi_int {f}_iw[{f}_SZ_IW + 1];",
            f"static casadi_real {f}_w[{f}_SZ_W + 1];",
            "",
            f"int {f}_eval(const double *in, double *out) {{",
            *(f"  {f}_arg[{i}] = in + {o};" for i, o in enumerate(ins)),
            *(f"  {f}_res[{i}] = out + {o};" for i, o in enumerate(outs)),
            f"  return {f}({f}_arg, {f}_res, {f}_iw, {f}_w, 0);",
            "}", "",
            *(_state_variant(f, ins, outs) if name == "step" else ()),
            f"int {f}_size(int which) {{",
            f"  return which == 0 ? CHAIRPILOT_{up}_N_IN : CHAIRPILOT_{up}_N_OUT;",
            "}", ""]
    return "\n".join(parts)


_HARNESS = r"""/* chairpilot: replay the test vectors through the generated step.
 *
 *   chairpilot_harness vectors.bin [repeat]
 *
 * vectors.bin (little-endian): 8 bytes magic "CPVEC001", int64 n_steps, n_in, n_out, n_state,
 * n_state doubles (the initial state of the step: limiter, drive), then per step
 * n_in - n_state doubles of inputs and n_out doubles of the Python runtime's outputs (the new
 * state last).
 * Prints the largest relative difference over every output -- |C - Python| divided by the
 * largest |Python| value of that output over the run (an element-wise ratio is meaningless
 * where a signal crosses zero) -- and the time per step [ns] of the step in a C loop (repeat
 * passes; wall time and the process's CPU time, which leaves out the time a loaded machine
 * gives to others); exit 0 when every difference is within 1e-12 relative. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include "chairpilot_api.h"

#define RTOL 1e-12

#define N_STATE CHAIRPILOT_STEP_STATE_SIZE
#define N_EXT (CHAIRPILOT_STEP_N_IN - N_STATE)
#define N_Y (CHAIRPILOT_STEP_N_OUT - N_STATE)

static double ext_buf[N_EXT];
static double y_buf[N_Y];
static double state_buf[2][N_STATE];
static double scale[CHAIRPILOT_STEP_N_OUT];

/* one period: inputs rec[0..N_EXT), the state from state_buf[cur] into state_buf[1 - cur] */
static int step(const double *rec, int cur) {
  memcpy(ext_buf, rec, sizeof ext_buf);
  return chairpilot_step_eval_state(ext_buf, state_buf[cur], y_buf, state_buf[1 - cur]);
}

static double now_s(clockid_t clock) {
  struct timespec t;
  clock_gettime(clock, &t);
  return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

int main(int argc, char **argv) {
  FILE *f;
  char magic[8];
  int64_t hdr[4];
  long n, n_in, n_out, n_state, n_ext, k, i, r, repeat, worst_k = -1, worst_i = -1;
  double *data, *state0, worst = 0.0, t0, t1, c0, c1;
  if (argc < 2) { fprintf(stderr, "usage: %s vectors.bin [repeat]\n", argv[0]); return 2; }
  repeat = argc > 2 ? atol(argv[2]) : 1;
  if (repeat < 1) repeat = 1;
  f = fopen(argv[1], "rb");
  if (!f) { fprintf(stderr, "%s: cannot be opened\n", argv[1]); return 2; }
  if (fread(magic, 1, 8, f) != 8 || memcmp(magic, "CPVEC001", 8) != 0
      || fread(hdr, sizeof(int64_t), 4, f) != 4) {
    fprintf(stderr, "%s: not a chairpilot vectors file\n", argv[1]); fclose(f); return 2;
  }
  n = (long)hdr[0]; n_in = (long)hdr[1]; n_out = (long)hdr[2]; n_state = (long)hdr[3];
  if (n_in != CHAIRPILOT_STEP_N_IN || n_out != CHAIRPILOT_STEP_N_OUT
      || n_state != CHAIRPILOT_STEP_STATE_SIZE || n < 1) {
    fprintf(stderr, "%s: sizes %ld/%ld/%ld do not match the generated step %d/%d/%d\n",
            argv[1], n_in, n_out, n_state, CHAIRPILOT_STEP_N_IN, CHAIRPILOT_STEP_N_OUT,
            CHAIRPILOT_STEP_STATE_SIZE);
    fclose(f); return 2;
  }
  n_ext = n_in - n_state;
  data = (double *)malloc(sizeof(double) * (size_t)(n_state + n * (n_ext + n_out)));
  if (!data) { fclose(f); return 2; }
  if (fread(data, sizeof(double), (size_t)(n_state + n * (n_ext + n_out)), f)
      != (size_t)(n_state + n * (n_ext + n_out))) {
    fprintf(stderr, "%s: truncated\n", argv[1]); free(data); fclose(f); return 2;
  }
  fclose(f);
  state0 = data;
  for (i = 0; i < n_out; ++i) scale[i] = 0.0;
  for (k = 0; k < n; ++k) {
    const double *rec = data + n_state + k * (n_ext + n_out);
    for (i = 0; i < n_out; ++i) {
      double a = fabs(rec[n_ext + i]);
      if (a > scale[i]) scale[i] = a;
    }
  }
  /* replay: the state is carried by the C step itself */
  memcpy(state_buf[0], state0, sizeof state_buf[0]);
  for (k = 0; k < n; ++k) {
    const double *rec = data + n_state + k * (n_ext + n_out);
    int cur = (int)(k & 1);
    step(rec, cur);
    for (i = 0; i < n_out; ++i) {
      double want = rec[n_ext + i];
      double got = i < N_Y ? y_buf[i] : state_buf[1 - cur][i - N_Y];
      double d = fabs(want - got);
      double rel = d == 0.0 ? 0.0 : (scale[i] > 0.0 ? d / scale[i] : HUGE_VAL);
      if (!(rel <= worst)) { worst = rel; worst_k = k; worst_i = i; }
    }
  }
  /* timing: the same inputs, the step in a C loop */
  t0 = now_s(CLOCK_MONOTONIC);
  c0 = now_s(CLOCK_PROCESS_CPUTIME_ID);
  for (r = 0; r < repeat; ++r) {
    memcpy(state_buf[0], state0, sizeof state_buf[0]);
    for (k = 0; k < n; ++k) step(data + n_state + k * (n_ext + n_out), (int)(k & 1));
  }
  c1 = now_s(CLOCK_PROCESS_CPUTIME_ID);
  t1 = now_s(CLOCK_MONOTONIC);
  printf("steps %ld max_rel_diff %.3e at_step %ld output %ld ns_per_step %.1f "
         "cpu_ns_per_step %.1f\n", n, worst, worst_k, worst_i,
         1e9 * (t1 - t0) / (double)(n * repeat), 1e9 * (c1 - c0) / (double)(n * repeat));
  free(data);
  return worst <= RTOL ? 0 : 1;
}
"""

_MAKEFILE = """# chairpilot: the generated control step (see chairpilot_codegen.json)
CC ?= cc
CFLAGS ?= -std=c99 -Wall -Wextra -Werror -O2
SRC = chairpilot_step.c chairpilot_api.c
HDR = chairpilot_step.h chairpilot_api.h

all: libchairpilot_step.so chairpilot_harness

libchairpilot_step.so: $(SRC) $(HDR)
\t$(CC) $(CFLAGS) -fPIC -shared -o $@ $(SRC) -lm

chairpilot_harness: harness.c $(SRC) $(HDR)
\t$(CC) $(CFLAGS) -o $@ harness.c $(SRC) -lm

check: chairpilot_harness
\t./chairpilot_harness vectors.bin

clean:
\trm -f libchairpilot_step.so chairpilot_harness

.PHONY: all check clean
"""


def _generated_c(functions: dict[str, Any], workdir: Path) -> tuple[str, str]:
    """(chairpilot_step.c, chairpilot_step.h) of the four functions, warnings quieted."""
    ca = _casadi()
    cg = ca.CodeGenerator("chairpilot_step.c", {"with_header": True, "casadi_real": "double",
                                                "casadi_int": "long long int",
                                                "verbose": False, "indent": 2})
    for name in FUNCTIONS:
        cg.add(functions[name])
    with contextlib.chdir(workdir):
        cg.generate()
        code = Path("chairpilot_step.c").read_text()
        header = Path("chairpilot_step.h").read_text()
    return quiet_unused(code), header


# --------------------------------------------------------------------------- Python reference

def reference_eval(spec: StepSpec, name: str, x: np.ndarray) -> np.ndarray:
    """The Python runtime's answer to the flat input ``x`` of ``chairpilot_<name>``."""
    x = np.asarray(x, dtype=float)
    lay = spec.layout
    n = lay.size
    if name == "track":
        return np.array(tracker_step(spec.gains, (x[0], x[1], x[2]), x[3:8].tolist()))
    if name == "limit":
        v, w, lim = limit_velocity(spec.limits, LimiterState(*x[0:4].tolist()), float(x[4]),
                                   float(x[5]), spec.ts, scale=float(x[6]))
        return np.array([v, w, *lim], dtype=float)
    if name == "drive":
        st = drive_state_from_vector(lay, x[:n])
        uc, st = drive_step(spec.coeffs, st, x[n:n + 2], x[n + 2:n + 4], learn=bool(x[n + 4]))
        return np.concatenate([uc, st.u, drive_state_vector(lay, st)])
    if name == "step":
        v_t, w_t = tracker_step(spec.gains, (x[0], x[1], x[2]), x[3:8].tolist())
        i = STEP_IN_EXTRA
        v_c, w_c, lst = limit_velocity(spec.limits, LimiterState(*x[i:i + 4].tolist()), v_t,
                                       w_t, spec.ts, scale=float(x[8]))
        st = drive_state_from_vector(lay, x[i + STEP_STATE_EXTRA:])
        uc, st = drive_step(spec.coeffs, st, np.array([v_c, w_c]), x[9:11], learn=bool(x[11]))
        return np.concatenate([[v_t, w_t, v_c, w_c], uc, st.u, list(lst),
                               drive_state_vector(lay, st)])
    raise ValueError(f"unknown function {name!r} (expected one of {', '.join(FUNCTIONS)})")


def scenario_inputs(spec: StepSpec, n_steps: int, *, seed: int = 0) -> np.ndarray:
    """Per-step inputs of ``chairpilot_step`` besides its state, (n_steps, 12).

    A seeded drive that visits every branch: a reference faster than the limits (speed and
    wheel saturation), jumps of the reference (rate and jerk limits), a stuck and a reversed
    wheel (saturated chair inputs, the anti-windup hold, the error-growth fallback of the
    neural pair), non-finite measurements, learning off, the reduced-speed scale with a stop
    and a turn on the spot (a zero v reference, the chair measured at rest: the v output's
    bleed). The measurement follows the limited targets with a lag (the closed loop is not
    needed to exercise the step).
    """
    rng = np.random.default_rng(seed)
    lim = spec.limits
    ts = spec.ts
    out = np.zeros((n_steps, STEP_IN_EXTRA))
    x = y = th = 0.0
    xr = yr = thr = 0.0
    v_m = w_m = 0.0
    v_prev = w_prev = 0.0
    for k in range(n_steps):
        phase = (k // 250) % 8
        v_r = 0.6 * lim.v_max * (1.0 + np.sin(0.004 * k)) + (0.8 if phase == 1 else 0.0)
        w_r = 0.8 * lim.w_max * np.sin(0.003 * k + 0.5) * (2.0 if phase == 2 else 1.0)
        if phase == 3:  # a stop and a turn on the spot (below: the reference holds the pose)
            v_r = 0.0
        xr += ts * v_r * np.cos(thr)
        yr += ts * v_r * np.sin(thr)
        thr += ts * w_r
        if k % 600 == 300:  # a jump of the reference: large errors, saturated targets
            xr += rng.normal(0.0, 2.0)
            yr += rng.normal(0.0, 2.0)
            thr += rng.normal(0.0, 2.0)
        x += ts * v_m * np.cos(th) + rng.normal(0.0, 1e-3)
        y += ts * v_m * np.sin(th) + rng.normal(0.0, 1e-3)
        th += ts * w_m
        if phase == 3:
            xr, yr = x, y
        scale = 0.5 if phase == 3 else 1.0
        learn = 0.0 if phase == 4 else 1.0
        # the measurement follows the last limited targets, or a fault
        v_m += 0.15 * (v_prev - v_m) + rng.normal(0.0, 0.001 if phase == 3 else 0.01)
        w_m += 0.15 * (w_prev - w_m) + rng.normal(0.0, 0.01)
        meas_v, meas_w = v_m, w_m
        if phase == 5:  # stuck wheels
            meas_v = meas_w = 0.0
        elif phase == 6:  # reversed
            meas_v, meas_w = -v_m, -w_m
        if k % 97 == 13:
            meas_v = float("nan")
        if k % 211 == 7:
            meas_w = float("inf")
        out[k] = [x, y, th, xr, yr, thr, v_r, w_r, scale, meas_v, meas_w, learn]
        v_prev, w_prev = v_m + 0.5 * (v_r - v_m), w_m + 0.5 * (w_r - w_m)
    return out


def reference_vectors(spec: StepSpec, n_steps: int, *, seed: int = 0
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(initial step state, inputs (n, 12), outputs (n, n_out)) of the Python runtime's step.

    The step's state (the limiter's, then the drive's) is carried from step to step, at rest
    at the start.
    """
    lay = spec.layout
    x0 = np.concatenate([np.zeros(STEP_STATE_EXTRA),
                         drive_state_vector(lay, drive_init(spec.coeffs))])
    ext = scenario_inputs(spec, n_steps, seed=seed)
    outs = np.zeros((n_steps, STEP_OUT_EXTRA + x0.size))
    state = x0
    for k in range(n_steps):
        o = reference_eval(spec, "step", np.concatenate([ext[k], state]))
        outs[k] = o
        state = o[STEP_OUT_EXTRA:]
    return x0, ext, outs


def write_vectors(path: str | Path, x0: np.ndarray, ext: np.ndarray, outs: np.ndarray) -> None:
    """Write test vectors in the harness's binary format (see ``harness.c``), atomically."""
    n_state = int(x0.size)
    hdr = struct.pack("<8s4q", VECTORS_MAGIC, ext.shape[0], ext.shape[1] + n_state,
                      outs.shape[1], n_state)
    body = np.hstack([ext, outs]).astype("<f8").tobytes()
    write_bytes_atomic(path, hdr + np.asarray(x0, "<f8").tobytes() + body)


def read_vectors(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(initial step state, inputs, outputs) of a vectors file (:func:`write_vectors`)."""
    data = Path(path).read_bytes()
    magic, n, n_in, n_out, n_state = struct.unpack_from("<8s4q", data)
    if magic != VECTORS_MAGIC:
        raise DesignError(f"{path}: not a chairpilot vectors file")
    a = np.frombuffer(data, "<f8", offset=40)
    x0 = a[:n_state].copy()
    rows = a[n_state:].reshape(n, n_in - n_state + n_out)
    return x0, rows[:, :n_in - n_state].copy(), rows[:, n_in - n_state:].copy()


# --------------------------------------------------------------------------- the command's work

@dataclass(frozen=True)
class CodegenResult:
    """What :func:`generate` wrote: the directory, file names and the manifest."""

    directory: Path
    files: tuple[str, ...]
    manifest: dict
    n_vectors: int


def _sha(text: str | bytes) -> str:
    return hashlib.sha256(text.encode() if isinstance(text, str) else text).hexdigest()


def generate(design: DriveDesign, controller: str, out_dir: str | Path, *,
             feedforward: bool = True, n_vectors: int = DEFAULT_VECTORS,
             seed: int = 0) -> CodegenResult:
    """Generate the C step of ``design`` and ``controller`` into ``out_dir``.

    Parameters
    ----------
    design : DriveDesign
        a loaded design (with ``pid``, and ``nn`` for ``controller="nn"``).
    controller : {"nn", "pid"}
    out_dir : directory
        created when missing; every file is written atomically (an existing entry that is
        not a regular file is never replaced).
    feedforward : bool
        include the design's reference feed-forward (as ``simulate`` does by default).
    n_vectors : int
        steps of test vectors (``vectors.bin``) from the Python runtime.
    seed : int
        seed of the vectors' scenario.

    Raises
    ------
    ArtefactError, DesignError
        a design without the controller's section; casadi missing.
    """
    spec = step_spec(design, controller, feedforward=feedforward)
    functions = symbolic_functions(spec)
    import tempfile

    with tempfile.TemporaryDirectory(prefix="chairpilot-codegen-") as tmp:
        code, header = _generated_c(functions, Path(tmp))
    texts = {"chairpilot_step.c": code, "chairpilot_step.h": header,
             "chairpilot_api.c": _api_source(spec, functions),
             "chairpilot_api.h": _api_header(spec),
             "harness.c": _HARNESS, "Makefile": _MAKEFILE}
    x0, ext, outs = reference_vectors(spec, n_vectors, seed=seed)
    d = Path(out_dir)
    for name in (*texts, "vectors.bin", MANIFEST_NAME):  # refused before anything is written
        check_output_path(d / name, option="--out")
    d.mkdir(parents=True, exist_ok=True)
    for name, text in texts.items():
        write_text_atomic(d / name, text)
    write_vectors(d / "vectors.bin", x0, ext, outs)
    lay = spec.layout
    manifest = {
        "kind": MANIFEST_KIND, "schema_version": MANIFEST_VERSION,
        "design": str(design.source), "design_sha256": design.sha256 or "",
        "controller": controller, "feedforward": bool(feedforward),
        "adapt": bool(spec.coeffs.adapt), "ts": spec.ts, "fingerprint": spec.fingerprint(),
        "layout": {"nk": lay.nk, "n_hidden": list(lay.n_hidden), "size": lay.size,
                   "offsets": {k: list(v) for k, v in lay.offsets().items()}},
        "functions": {f"chairpilot_{k}": {"n_in": a, "n_out": b}
                      for k, (a, b) in spec.sizes().items()},
        # scalar operations of the SX pieces (the step runs track + limit_front + drive, and
        # limit_bisect in the periods whose preferred accelerations are infeasible)
        "instructions": {k: int(functions[k].n_instructions())
                         for k in ("track", "limit_front", "limit_bisect", "drive")},
        "sources": {name: _sha(texts[name]) for name in
                    ("chairpilot_step.c", "chairpilot_step.h", "chairpilot_api.c",
                     "chairpilot_api.h", "harness.c", "Makefile")},
        "vectors": {"file": "vectors.bin", "steps": int(n_vectors), "seed": int(seed)},
        "compile": "cc -std=c99 -Wall -Wextra -Werror -O2 (see Makefile)",
    }
    write_text_atomic(d / MANIFEST_NAME, json.dumps(manifest, indent=1, sort_keys=True) + "\n")
    files = tuple(sorted([*texts, "vectors.bin", MANIFEST_NAME]))
    return CodegenResult(directory=d, files=files, manifest=manifest, n_vectors=int(n_vectors))


def engine_for(design: DriveDesign, controller: str, *, feedforward: bool = True,
               cache: Path | None = None):
    """The compiled engine of ``design`` and ``controller``, the sources generated once.

    The sources go to ``<cache>/sources/<key>`` (default cache:
    :func:`chairpilot.runtime.cengine.cache_dir`), keyed by the design's sha256, the controller, the
    feed-forward option and the toolbox and CasADi versions; a directory that is already there
    and validates is reused.

    Returns
    -------
    chairpilot.runtime.cengine.CEngine
    """
    from chairpilot.runtime.cengine import CEngineError, cache_dir, load_engine, read_manifest
    from chairpilot.runtime.version import __version__

    ca = _casadi()
    root = cache if cache is not None else cache_dir()
    key = _sha(json.dumps([design.sha256 or _sha(json.dumps(design.to_dict(), sort_keys=True)),
                           controller, bool(feedforward), __version__, ca.__version__]))
    d = root / "sources" / key[:32]
    try:
        read_manifest(d)
    except CEngineError:
        generate(design, controller, d, feedforward=feedforward, n_vectors=200)
    return load_engine(d, cache=root)
