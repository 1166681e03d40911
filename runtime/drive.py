"""Drive-level velocity loops: neural (NNC_v, NNC_w) or incremental PID, and the compensator K.

One pure step, :func:`drive_step`, serves one chair or a whole batch of simulated chairs: every
array in :class:`DriveState` carries the caller's ``batch_shape`` in front, and every operation is
element-wise along it (the reductions are written out term by term, so a batch of N gives
bit-for-bit the same numbers as N single runs).

Per period k (SPEC sections 6-7, docs/architecture.md):

1. ``e(k) = target - measured`` per loop (v, w). A non-finite error is replaced by the last one
   (and learning stops for that step); the supervisor decides about the stop (S3).
2. Neural loop (``controller="nn"``): inputs ``x = input_scale * [e - e1, e, e - 2 e1 + e2]``,
   ``du = output . tanh(hidden @ x)``, ``u(k) = u(k-1) + du`` (no biases: zero error gives a
   zero increment).
3. Online learning, the paper's ``dw = -alpha dE/dy dy/du du/dw`` with ``E = e^2 / 2``. The
   measured y(k) is the plant's answer to u(k-1) (the chair is strictly proper, ``jacobian =
   dy(k)/du(k-1) = b1`` of the discrete decoupled plant), so the error e(k) is the consequence of
   the increment applied at step k-1. The gradient of E(k) therefore needs ``du(k-1)/dw``,
   evaluated at the inputs and weights of step k-1: it is stored in the state
   (``grad_hidden``, ``grad_output``) and used one step later,
   ``w <- w + alpha * e(k) * jacobian * du(k-1)/dw`` (``dE/dy = -e``), before the forward pass
   of step k. ``du/dw`` is the usual truncated gradient (``u(k-2)`` treated as constant).
   A stored gradient is zeroed when its increment did not reach the chair (anti-windup hold,
   chair input saturated, learning off), so the chair never learns from what it did not do.
4. Incremental PID: ``du = kp (e - e1) + ki ts e + (kd / ts)(e - 2 e1 + e2)``; it runs in the
   shadow of the neural loop every period, so a switch to it is bumpless (it continues from
   the current u).
5. Anti-windup for both controllers: the increment is dropped (no integration) while the loop
   output, or the chair input it mainly drives, is saturated in the direction the increment
   pushes; loop outputs are clipped at ``u_max``.
6. The discrete compensator K = D V maps the loop outputs (u_v, u_w) to the chair's two inputs,
   which are saturated at ``limits.u_max``.

Guards of SAFETY.md S7 (neural controller only): the weights of each loop are projected onto the
Euclidean ball of radius ``weight_bound``; learning is frozen while saturated or when
``learn=False`` (stopped); divergence -- a non-finite weight or increment, weights reaching the
bound, or error growth (|e| above ``growth_factor`` times an envelope of the recent target motion
plus a floor, for ``growth_steps`` periods) -- switches both loops to the PID fallback in the same
period (the PID increment replaces the neural one before anything is output), latched until
:func:`drive_init` (:func:`drive_reset` keeps the latch and the adapted weights).

Only the standard library and numpy are used.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from .artefact import DriveDesign
from .errors import ArtefactError

__all__ = [
    "DriveCoeffs",
    "DriveState",
    "FALLBACK_NONE",
    "FALLBACK_NONFINITE",
    "FALLBACK_WEIGHT_BOUND",
    "FALLBACK_ERROR_GROWTH",
    "drive_coeffs",
    "drive_init",
    "drive_reset",
    "drive_step",
    "nn_forward",
    "nn_inputs",
]

FALLBACK_NONE = 0
FALLBACK_NONFINITE = 1
FALLBACK_WEIGHT_BOUND = 2
FALLBACK_ERROR_GROWTH = 3


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class DriveCoeffs:
    """Frozen coefficients of the drive level (built by :func:`drive_coeffs`).

    Per-loop arrays have shape (2,) in the order (v, w). ``hidden``/``output``/``input_scale``
    are tuples (v, w) of the neural weights (empty arrays when no neural controller is given).
    """

    controller: str  # "nn" or "pid"
    adapt: bool
    ts: float  # [s]
    u_max: np.ndarray  # (2,) saturation of loop outputs and chair inputs
    kp: np.ndarray  # (2,)
    ki: np.ndarray  # (2,) [1/s]
    kd: np.ndarray  # (2,) [s]
    jacobian: np.ndarray  # (2,) dy(k)/du(k-1) of the decoupled channels
    hidden: tuple[np.ndarray, np.ndarray]
    output: tuple[np.ndarray, np.ndarray]
    input_scale: tuple[np.ndarray, np.ndarray]
    learning_rate: float
    weight_bound: float  # Euclidean norm bound of each loop's weights
    comp_A: np.ndarray  # (nk, nk)
    comp_B: np.ndarray  # (nk, 2)
    comp_C: np.ndarray  # (2, nk)
    comp_D: np.ndarray  # (2, 2)
    comp_sign: np.ndarray  # (2,) sign of diag K(1): which way loop j pushes chair input j
    growth_factor: float = 2.0
    growth_floor: np.ndarray = field(default_factory=lambda: _ro([0.12, 0.15]))  # [m/s, rad/s]
    growth_steps: int = 5
    tau_ref: float = 0.5  # [s] lag of the target envelope
    tau_env: float = 2.0  # [s] decay of the target envelope


@dataclass(frozen=True)
class DriveState:
    """Explicit state of :func:`drive_step`; every array has ``batch_shape`` in front."""

    e1: np.ndarray  # (..., 2) e(k-1)
    e2: np.ndarray  # (..., 2) e(k-2)
    u: np.ndarray  # (..., 2) loop outputs u(k-1)
    u_chair: np.ndarray  # (..., 2) last (saturated) chair command
    xk: np.ndarray  # (..., nk) compensator state
    hidden: tuple[np.ndarray, np.ndarray]  # (..., H, 3) adapted weights per loop
    output: tuple[np.ndarray, np.ndarray]  # (..., H)
    grad_hidden: tuple[np.ndarray, np.ndarray]  # du(k-1)/d hidden, zero if not applied
    grad_output: tuple[np.ndarray, np.ndarray]
    t_lag: np.ndarray  # (..., 2) lagged target
    env: np.ndarray  # (..., 2) envelope of target motion
    grow_count: np.ndarray  # (..., 2) int, consecutive periods of error growth
    fallback: np.ndarray  # (...,) bool, latched
    reason: np.ndarray  # (...,) int, FALLBACK_* code of the first trigger

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return self.fallback.shape


def drive_coeffs(design: DriveDesign, controller: str = "nn", *, adapt: bool = True,
                 learning_rate: float | None = None) -> DriveCoeffs:
    """The drive-level coefficients of a loaded design.

    Parameters
    ----------
    design : DriveDesign
        from :func:`runtime.artefact.load_design`; must contain ``pid`` (the neural controller's
        fallback) and, for ``controller="nn"``, ``nn``.
    controller : {"nn", "pid"}
    adapt : bool
        online learning of the neural weights (the guards apply either way).
    learning_rate : float, optional
        override of ``nn.learning_rate`` (simulation studies; default: the artefact's).

    Raises
    ------
    ArtefactError
        naming the missing key (``nn`` or ``pid``) or the unknown controller.
    """
    if controller not in ("nn", "pid"):
        raise ArtefactError(f"{design.source}: controller {controller!r} is unknown "
                            "(expected nn or pid)")
    if design.pid is None:
        raise ArtefactError(f"{design.source}: pid: missing (run chairpilot train); the PID "
                            "pair is needed as controller and as the neural fallback")
    if controller == "nn" and design.nn is None:
        raise ArtefactError(f"{design.source}: nn: missing (run chairpilot train)")
    pid = design.pid
    if design.nn is not None:
        nn = design.nn
        hidden = (_ro(nn.v.hidden), _ro(nn.w.hidden))
        output = (_ro(nn.v.output), _ro(nn.w.output))
        scale = (_ro(nn.v.input_scale), _ro(nn.w.input_scale))
        lr, bound = nn.learning_rate, nn.weight_bound
    else:
        hidden = (_ro(np.zeros((0, 3))), _ro(np.zeros((0, 3))))
        output = (_ro(np.zeros(0)), _ro(np.zeros(0)))
        scale = (_ro(np.ones(3)), _ro(np.ones(3)))
        lr, bound = 0.0, 1.0
    if learning_rate is not None:
        lr = float(learning_rate)
    k = design.compensator
    lim = design.limits
    return DriveCoeffs(
        controller=controller, adapt=bool(adapt), ts=float(design.ts),
        u_max=_ro(lim.u_max),
        kp=_ro([pid.v.kp, pid.w.kp]), ki=_ro([pid.v.ki, pid.w.ki]), kd=_ro([pid.v.kd, pid.w.kd]),
        jacobian=_ro([design.jacobian_v, design.jacobian_w]),
        hidden=hidden, output=output, input_scale=scale, learning_rate=float(lr),
        weight_bound=float(bound),
        comp_A=_ro(k.A), comp_B=_ro(k.B), comp_C=_ro(k.C), comp_D=_ro(k.D),
        comp_sign=_ro(compensator_dc_sign(k.A, k.B, k.C, k.D)),
        growth_floor=_ro([0.1 * lim.v_max, 0.1 * lim.w_max]),
    )


def compensator_dc_sign(A, B, C, D) -> np.ndarray:
    """Sign of the diagonal of the compensator's DC gain ``K(1) = D + C (I - A)^-1 B``."""
    A = np.asarray(A, float)
    n = A.shape[0]
    kdc = np.asarray(D, float).copy()
    if n:
        kdc = kdc + np.asarray(C, float) @ np.linalg.solve(np.eye(n) - A, np.asarray(B, float))
    s = np.sign(np.diag(kdc))
    return np.where(s == 0, 1.0, s)


def drive_init(coeffs: DriveCoeffs, batch_shape: tuple[int, ...] = ()) -> DriveState:
    """Rest state (zero errors, outputs and filters) with the artefact's weights, no fallback."""
    b = tuple(batch_shape)
    z2 = np.zeros(b + (2,))
    nk = coeffs.comp_A.shape[0]

    def rep(a):
        return np.broadcast_to(a, b + a.shape).copy()

    return DriveState(
        e1=z2, e2=z2.copy(), u=z2.copy(), u_chair=z2.copy(), xk=np.zeros(b + (nk,)),
        hidden=tuple(rep(h) for h in coeffs.hidden),
        output=tuple(rep(o) for o in coeffs.output),
        grad_hidden=tuple(np.zeros(b + h.shape) for h in coeffs.hidden),
        grad_output=tuple(np.zeros(b + o.shape) for o in coeffs.output),
        t_lag=z2.copy(), env=z2.copy(), grow_count=np.zeros(b + (2,), dtype=np.int64),
        fallback=np.zeros(b, dtype=bool), reason=np.zeros(b, dtype=np.int64),
    )


def drive_reset(coeffs: DriveCoeffs, state: DriveState) -> DriveState:
    """Zero errors, loop outputs (integrators), NN increments and filter states (S1).

    The adapted weights and the fallback latch are kept: a fallback is cleared only by a new
    :func:`drive_init` (reloading the design).
    """
    fresh = drive_init(coeffs, state.batch_shape)
    return replace(fresh, hidden=tuple(h.copy() for h in state.hidden),
                   output=tuple(o.copy() for o in state.output),
                   fallback=state.fallback.copy(), reason=state.reason.copy())


# --------------------------------------------------------------------------- neural pieces

def nn_inputs(scale: np.ndarray, e: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """The scaled incremental-PID inputs ``scale * [e - e1, e, e - 2 e1 + e2]``, shape (..., 3)."""
    return np.stack([scale[0] * (e - e1), scale[1] * e, scale[2] * (e - 2.0 * e1 + e2)],
                    axis=-1)


def nn_forward(hidden: np.ndarray, output: np.ndarray, x: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward pass and its exact gradient with respect to the weights.

    Parameters
    ----------
    hidden : (..., H, 3)
    output : (..., H)
    x : (..., 3) scaled inputs

    Returns
    -------
    du : (...,) the increment ``output . tanh(hidden @ x)``
    d_hidden : (..., H, 3) ``d du / d hidden = output_i (1 - h_i^2) x_j``
    d_output : (..., H) ``d du / d output = h``
    """
    xe = x[..., None, :]
    z = hidden[..., 0] * xe[..., 0] + hidden[..., 1] * xe[..., 1] + hidden[..., 2] * xe[..., 2]
    h = np.tanh(z)
    du = np.zeros(h.shape[:-1])
    for i in range(h.shape[-1]):
        du = du + output[..., i] * h[..., i]
    d_hidden = (output * (1.0 - h * h))[..., :, None] * xe
    return du, d_hidden, h


def _sumsq(*arrays: np.ndarray, nbatch: int) -> np.ndarray:
    """Sum of squares over the non-batch axes, term by term (bit-identical for any batch)."""
    tot = None
    for a in arrays:
        flat = a.reshape(a.shape[:nbatch] + (-1,))
        for i in range(flat.shape[-1]):
            sq = flat[..., i] * flat[..., i]
            tot = sq if tot is None else tot + sq
    return tot


def _project(hidden, output, bound: float, nbatch: int):
    """Project (hidden, output) onto the ball of radius ``bound``; return the hit flag too."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        norm = np.sqrt(_sumsq(hidden, output, nbatch=nbatch))
        hit = norm > bound
        scale = np.where(hit, bound / np.where(hit, norm, 1.0), 1.0)
    return hidden * scale[..., None, None], output * scale[..., None], hit, norm


def _matvec(M: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``M @ x`` along the last axis of x, term by term (M is (p, n), x is (..., n))."""
    out = np.zeros(x.shape[:-1] + (M.shape[0],))
    for j in range(M.shape[1]):
        out = out + M[:, j] * x[..., j, None]
    return out


# --------------------------------------------------------------------------- the step

def drive_step(coeffs: DriveCoeffs, state: DriveState, target, measured, *, learn: bool = True
               ) -> tuple[np.ndarray, DriveState]:
    """One period of both velocity loops and the compensator.

    Parameters
    ----------
    coeffs : DriveCoeffs
    state : DriveState
    target, measured : array_like, (..., 2)
        (v [m/s], omega [rad/s]) targets and measurements; ``...`` is the state's batch shape.
    learn : bool
        False freezes the online learning (stopped, or not ACTIVE).

    Returns
    -------
    u_chair : ndarray, (..., 2)
        the chair's two inputs after the compensator, saturated at ``u_max``; always finite.
    state : DriveState
    """
    c, s = coeffs, state
    nb = s.fallback.ndim
    target = np.asarray(target, dtype=float)
    measured = np.asarray(measured, dtype=float)
    e = target - measured
    finite_e = np.isfinite(e)
    e = np.where(finite_e, e, s.e1)
    d1 = e - s.e1
    d2 = e - 2.0 * s.e1 + s.e2
    du_pid = c.kp * d1 + c.ki * c.ts * e + (c.kd / c.ts) * d2

    # envelope of the target motion (for the error-growth detector)
    t_ok = np.where(np.isfinite(target), target, s.t_lag)
    beta = min(1.0, c.ts / c.tau_ref)
    t_lag = s.t_lag + beta * (t_ok - s.t_lag)
    env = np.maximum(s.env * np.exp(-c.ts / c.tau_env), np.abs(t_ok - t_lag))

    hidden, output = s.hidden, s.output
    grad_h, grad_o = s.grad_hidden, s.grad_output
    fallback, reason, grow_count = s.fallback, s.reason, s.grow_count
    if c.controller == "nn":
        active = ~s.fallback
        new_h, new_o, g_h, g_o, du_cols = [], [], [], [], []
        nonfinite = np.zeros(s.fallback.shape, bool)
        at_bound = np.zeros(s.fallback.shape, bool)
        for j in range(2):
            H, o = hidden[j], output[j]
            if c.adapt:
                ok = active & finite_e[..., j] & bool(learn)
                step = np.where(ok, c.learning_rate * c.jacobian[j] * e[..., j], 0.0)
                H = np.where(ok[..., None, None], H + step[..., None, None] * grad_h[j], H)
                o = np.where(ok[..., None], o + step[..., None] * grad_o[j], o)
                H, o, hit, norm = _project(H, o, c.weight_bound, nb)
                at_bound |= hit & active
                nonfinite |= ~np.isfinite(norm)
            else:
                with np.errstate(over="ignore", invalid="ignore"):
                    nonfinite |= ~np.isfinite(_sumsq(H, o, nbatch=nb))
            x = nn_inputs(c.input_scale[j], e[..., j], s.e1[..., j], s.e2[..., j])
            du_j, gh, go = nn_forward(H, o, x)
            nonfinite |= ~np.isfinite(du_j)
            new_h.append(H)
            new_o.append(o)
            g_h.append(gh)
            g_o.append(go)
            du_cols.append(du_j)
        du_nn = np.stack(du_cols, axis=-1)
        growing = np.abs(e) > c.growth_factor * env + c.growth_floor
        grow_count = np.where(growing & active[..., None], s.grow_count + 1, 0)
        grown = np.any(grow_count >= c.growth_steps, axis=-1)
        trig = active & (nonfinite | at_bound | grown)
        code = np.where(nonfinite, FALLBACK_NONFINITE,
                        np.where(at_bound, FALLBACK_WEIGHT_BOUND, FALLBACK_ERROR_GROWTH))
        reason = np.where(trig, code, s.reason)
        fallback = s.fallback | trig
        du = np.where(fallback[..., None], du_pid, np.where(np.isfinite(du_nn), du_nn, 0.0))
        hidden, output = tuple(new_h), tuple(new_o)
    else:
        du = du_pid

    du = np.where(np.isfinite(du), du, 0.0)  # overflow of absurd (finite) errors
    # anti-windup: no increment while saturated in the direction it pushes
    push = np.sign(du)
    loop_sat = (np.abs(s.u) >= c.u_max) & (np.sign(s.u) * push > 0)
    chair_sat = (np.abs(s.u_chair) >= c.u_max) & (np.sign(s.u_chair) * c.comp_sign * push > 0)
    hold = loop_sat | chair_sat
    du = np.where(hold, 0.0, du)
    u = np.clip(s.u + du, -c.u_max, c.u_max)

    # compensator K = D V, then the chair's input saturation
    u_raw = _matvec(c.comp_C, s.xk) + _matvec(c.comp_D, u)
    xk = _matvec(c.comp_A, s.xk) + _matvec(c.comp_B, u)
    u_chair = np.clip(u_raw, -c.u_max, c.u_max)

    if c.controller == "nn" and c.adapt:
        applied = ~hold & (np.abs(u_raw) <= c.u_max) & finite_e & ~fallback[..., None] \
            & bool(learn)
        grad_h = tuple(np.where(applied[..., j, None, None], g_h[j], 0.0) for j in range(2))
        grad_o = tuple(np.where(applied[..., j, None], g_o[j], 0.0) for j in range(2))

    new = DriveState(e1=e, e2=s.e1, u=u, u_chair=u_chair, xk=xk, hidden=hidden, output=output,
                     grad_hidden=grad_h, grad_output=grad_o, t_lag=t_lag, env=env,
                     grow_count=grow_count, fallback=fallback, reason=reason)
    return u_chair, new
