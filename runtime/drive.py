"""Drive-level velocity loops: neural (NNC_v, NNC_w) or incremental PID, and the compensator K.

One pure step, :func:`drive_step`, serves one chair or a whole batch of simulated chairs: every
array in :class:`DriveState` carries the caller's ``batch_shape`` in front, and every operation is
element-wise along it (the reductions are written out term by term, so a batch of N gives
bit-for-bit the same numbers as N single runs).

Per period k (docs/architecture.md):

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
   pushes; loop outputs are clipped at ``u_max``. At rest -- the chair measured at rest (the v
   error below ``rest_speed`` this period and the two before) and the v target zero, or below
   ``rest_speed`` with the v output pushing against it -- the v loop's output bleeds toward
   zero with time constant ``rest_tau`` before the increment is added: an integrator wound up
   braking the chair to rest would otherwise hold its braking input and drive the stopped
   chair backwards (after a stop, while it turns on the spot). A chair still rolling keeps its
   loop's full braking; the w loop never bleeds.
6. The discrete compensator K = D V maps the loop outputs (u_v, u_w) to the chair's two inputs,
   which are saturated at ``limits.u_max``.

Guards of S7 (neural controller only): the weights of each loop are projected onto the
Euclidean ball of radius ``weight_bound``; learning is frozen while saturated or when
``learn=False`` (stopped); divergence -- a non-finite weight or increment, weights reaching the
bound, or error growth (|e| above ``growth_factor`` times an envelope of the recent target motion
plus a floor, for ``growth_steps`` periods) -- switches both loops to the PID fallback in the same
period (the PID increment replaces the neural one before anything is output), latched until
:func:`drive_init` (:func:`drive_reset` keeps the latch and the adapted weights).

Bounded over hours (D3): :func:`drive_anchor`, which the loop applies every
:data:`ANCHOR_EVERY` periods, keeps the adapted weights of each loop near the trained ones --
a leak toward them with time constant ``anchor_tau`` [s] and a projection onto the ball of
radius ``max_deviation`` times the trained weights' norm around them -- so a slow drift of the
online learning (noise, a plant unlike the design's) cannot accumulate over a long run into
growing outputs or the weight bound. It is a separate step: :func:`drive_step` (and the
generated C of it) is unchanged.

Implementation (speed, SAFETY/STYLE "no hidden state"). The step stays a pure function of
(coeffs, state, inputs) that returns a new state; it never writes into the arrays of the state it
was given (callers keep old states: training compares ``st.u`` before and after a step). To keep
the single-chair step cheap, the per-loop work is done once for both loops: the weights of
NNC_v and NNC_w live in one packed array ``(..., 2, H, 4)`` (columns 0-2 the hidden weights,
column 3 the output weight, the smaller network zero-padded to H = max(H_v, H_w) units; a zero
unit has zero output, zero gradient and stays exactly zero), and the tuple fields ``hidden``,
``output``, ``grad_hidden`` and ``grad_output`` of :class:`DriveState` are views into it. The
constants of the step (PID gains as a (2, 3) matrix, the compensator as one stacked matrix,
``learning_rate * jacobian``, ...) are computed once in :class:`DriveCoeffs`. Every sum of
products is one ``np.vecdot`` over the last axis: numpy evaluates it row by row, with the same
inner loop for every row whatever the batch, so a batch is bit-for-bit equal to single runs
(tested), and one call replaces a chain of tiny-array operations. One chair (batch shape
``()``) steps on floats where numpy would cost more than the arithmetic (:func:`_pid_one`: a
PID's whole step; the network's inputs, PID shadow and outputs around its forward pass): the
array step's operations element by element, in its order and with its rules, so the same bits
(tested against a batch row).

Only the standard library and numpy are used.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple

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
    "drive_anchor",
    "ANCHOR_EVERY",
    "nn_forward",
    "nn_inputs",
]

FALLBACK_NONE = 0
FALLBACK_NONFINITE = 1
FALLBACK_WEIGHT_BOUND = 2
FALLBACK_ERROR_GROWTH = 3

#: periods between two applications of :func:`drive_anchor` in the loop
ANCHOR_EVERY = 50

def _vecdot_sum(a, b):
    """``np.vecdot`` for numpy < 2 (a reduction along the last axis: also row by row)."""
    return np.multiply(a, b).sum(axis=-1)


#: sum of products over the last axis, one numpy call (numpy >= 2; see the module docstring)
_vecdot = getattr(np, "vecdot", _vecdot_sum)

#: the incremental inputs [e - e1, e, e - 2 e1 + e2] = e * _IN_E + e1 * _IN_E1 + e2 * _IN_E2
_IN_E = np.array([1.0, 1.0, 1.0])
_IN_E1 = np.array([-1.0, 0.0, -2.0])
_IN_E2 = np.array([0.0, 0.0, 1.0])
for _a in (_IN_E, _IN_E1, _IN_E2):
    _a.setflags(write=False)


def _where(c: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.where(c, a, b)``; ``a`` itself when ``c`` holds everywhere and the select would
    only copy it (``c`` of ``a``'s shape, ``b`` of it or 0-d): the common case."""
    if np.count_nonzero(c) == c.size and c.shape == a.shape and (b.shape == a.shape
                                                                   or not b.shape):
        return a
    return np.where(c, a, b)


#: above this many products, :func:`_outer` repeats its operands into contiguous arrays first
_OUTER_REPEAT = 1024


def _outer(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The products ``a_i * b_j`` (..., H, W) of ``a`` (..., H) and rows ``b`` (..., 1, W).
    A large batch gets them from both operands repeated to the full shape (one contiguous
    product instead of a broadcast one along short rows): the same products."""
    h, w = a.shape[-1], b.shape[-1]
    if a.size * w < _OUTER_REPEAT:
        return np.multiply(a[..., None], b)
    return np.repeat(a, w, axis=-1).reshape(a.shape + (w,)) * np.repeat(b, h, axis=-2)


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _ro_int(a) -> np.ndarray:
    a = np.array(a, dtype=np.int64)
    a.setflags(write=False)
    return a


def _ro_bool(a) -> np.ndarray:
    a = np.array(a, dtype=bool)
    a.setflags(write=False)
    return a


def _view_index(n_hidden: tuple[int, int]) -> tuple:
    """Indices of (hidden_v, hidden_w, output_v, output_w) in a (..., 2, H, 4) packed array."""
    h0, h1 = n_hidden
    return ((Ellipsis, 0, slice(0, h0), slice(0, 3)), (Ellipsis, 1, slice(0, h1), slice(0, 3)),
            (Ellipsis, 0, slice(0, h0), 3), (Ellipsis, 1, slice(0, h1), 3))


@dataclass(frozen=True)
class _StepConstants:
    """Constants of :func:`drive_step`, derived once from the coefficients (internal).

    Scalars are kept as 0-d arrays: numpy combines an array with an array faster than with a
    Python float (the same IEEE operation, so the same result).
    """

    n_hidden: tuple[int, int]  # (H_v, H_w)
    packed: np.ndarray  # (2, H, 4) initial weights, see the module docstring
    scale: np.ndarray  # (2, 3) input scales
    gains: np.ndarray  # (2, 3) [kp, ki ts, kd / ts] per loop
    pid_e: np.ndarray  # (2,) kp + ki ts + kd / ts: the PID increment's factor of e(k)
    pid_e1: np.ndarray  # (2,) -kp - 2 kd / ts: of e(k-1)
    pid_e2: np.ndarray  # (2,) kd / ts: of e(k-2)
    lr_jac: np.ndarray  # (2,) learning_rate * jacobian
    beta: np.ndarray  # () lag factor of the target envelope
    decay: np.ndarray  # () per-period decay of the envelope
    growth_factor: np.ndarray  # ()
    growth_floor: np.ndarray  # (2,)
    growth_steps: np.ndarray  # () int
    bound: np.ndarray  # () weight_bound
    comp_x: np.ndarray  # (2 + nk, nk) [C; A]
    comp_u: np.ndarray  # (2 + nk, 2) [D; B]
    u_max: np.ndarray  # (2,)
    u_min: np.ndarray  # (2,) -u_max
    sign: np.ndarray  # (2,) comp_sign
    one: np.ndarray  # () 1.0
    zero: np.ndarray  # () 0.0
    one_int: np.ndarray  # () 1
    true2: np.ndarray  # (2,) True
    false2: np.ndarray  # (2,) False
    ix_weights: tuple  # index of the hidden weights in the packed array, (..., 2, H, 3)
    ix_output: tuple  # index of the output weights, (..., 2, H)
    ix_views: tuple  # per-loop indices (hidden_v, hidden_w, output_v, output_w)
    anchor_radius: np.ndarray  # (2,) largest distance of each loop's weights from the trained
    rest: np.ndarray  # (2,) per-period factor of the loop outputs at rest (w: 1, never bled)
    rest_speed: np.ndarray  # () the v error below which the chair counts as at rest
    bleeds: bool  # the v output bleeds at rest (rest[0] < 1)
    single: tuple | None  # the one-chair step's constants as floats (:func:`_one_constants`);
    # None for coefficients with a batch axis of their own (per-chair gains: the array step)


@dataclass(frozen=True)
class DriveCoeffs:
    """Frozen coefficients of the drive level (built by :func:`drive_coeffs`).

    Per-loop arrays have shape (2,) in the order (v, w). ``hidden``/``output``/``input_scale``
    are tuples (v, w) of the neural weights (empty arrays when no neural controller is given).
    The step's derived constants are computed once, on construction (``consts``).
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
    # (2,) static reference feed-forward gains: u_ff = feedforward * target is added to the loop
    # outputs before the compensator (zeros: the paper's Fig. 1 without feed-forward)
    feedforward: np.ndarray = field(default_factory=lambda: _ro([0.0, 0.0]))
    growth_factor: float = 2.0
    growth_floor: np.ndarray = field(default_factory=lambda: _ro([0.12, 0.15]))  # [m/s, rad/s]
    growth_steps: int = 5
    tau_ref: float = 0.5  # [s] lag of the target envelope
    tau_env: float = 2.0  # [s] decay of the target envelope
    # D3: the adapted weights leak toward the trained ones with this time constant [s]
    # (inf: no leak) and stay within max_deviation x |trained| of them (inf: no ball)
    anchor_tau: float = 600.0
    max_deviation: float = 0.5
    # at rest: while the v target is zero and the v error stays below rest_speed [m/s] for three
    # periods (e, e1, e2: the chair measured at rest), the v loop's output bleeds toward zero
    # with time constant rest_tau [s] (inf or <= 0: it holds, a plain integrator)
    rest_speed: float = 0.01
    rest_tau: float = 0.25
    consts: _StepConstants = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        hidden = tuple(np.asarray(h, dtype=float) for h in self.hidden)
        output = tuple(np.asarray(o, dtype=float) for o in self.output)
        ts = float(self.ts)
        A, B = np.asarray(self.comp_A, float), np.asarray(self.comp_B, float)
        C, D = np.asarray(self.comp_C, float), np.asarray(self.comp_D, float)
        nk = A.shape[0]
        u_max = np.asarray(self.u_max, dtype=float)
        kp, ki, kd = (np.asarray(g, dtype=float) for g in (self.kp, self.ki, self.kd))
        k = _StepConstants(
            n_hidden=(hidden[0].shape[-2], hidden[1].shape[-2]),
            packed=_ro(_pack(hidden, output, ())),
            scale=_ro([np.asarray(s, float) for s in self.input_scale]),
            gains=_ro(np.stack([kp, ki * ts, kd / ts], axis=-1)),
            pid_e=_ro(kp + ki * ts + kd / ts), pid_e1=_ro(-kp - 2.0 * kd / ts), pid_e2=_ro(kd / ts),
            lr_jac=_ro(self.learning_rate * np.asarray(self.jacobian, float)),
            beta=_ro(min(1.0, ts / self.tau_ref)), decay=_ro(np.exp(-ts / self.tau_env)),
            growth_factor=_ro(self.growth_factor), growth_floor=_ro(self.growth_floor),
            growth_steps=_ro_int(self.growth_steps), bound=_ro(self.weight_bound),
            comp_x=_ro(np.vstack([C.reshape(2, nk), A.reshape(nk, nk)])),
            comp_u=_ro(np.vstack([D.reshape(2, 2), B.reshape(nk, 2)])),
            u_max=_ro(u_max), u_min=_ro(-u_max), sign=_ro(self.comp_sign), one=_ro(1.0),
            zero=_ro(0.0), one_int=_ro_int(1), true2=_ro_bool([True, True]),
            false2=_ro_bool([False, False]),
            ix_weights=(Ellipsis, slice(0, 3)), ix_output=(Ellipsis, 3),
            ix_views=_view_index((hidden[0].shape[-2], hidden[1].shape[-2])),
            anchor_radius=_ro(_anchor_radius(hidden, output, self.max_deviation,
                                             self.weight_bound)),
            rest=_ro([_rest_factor(self.rest_tau, ts), 1.0]), rest_speed=_ro(self.rest_speed),
            bleeds=_rest_factor(self.rest_tau, ts) != 1.0, single=())
        single = _one_constants(self, k) if _per_chair(self, k) else None
        object.__setattr__(self, "consts", dataclasses.replace(k, single=single))


class DriveState(NamedTuple):
    """Explicit state of :func:`drive_step`; every array has ``batch_shape`` in front.

    An immutable record (a NamedTuple: :func:`drive_step` builds the next one with one
    constructor call, and ``state._replace(field=value)`` gives a modified copy).

    ``packed`` is an implementation detail (the packed weight and gradient arrays that the four
    tuple fields are views of, see the module docstring); a state built or ``_replace``-d by a
    caller is repacked from the tuple fields by the next step.
    """

    e1: np.ndarray  # (..., 2) e(k-1) [m/s, rad/s]
    e2: np.ndarray  # (..., 2) e(k-2) [m/s, rad/s]
    u: np.ndarray  # (..., 2) loop outputs u(k-1) [chair input units]
    u_chair: np.ndarray  # (..., 2) last (saturated) chair command [chair input units]
    xk: np.ndarray  # (..., nk) compensator state
    hidden: tuple[np.ndarray, np.ndarray]  # (..., H, 3) adapted weights per loop
    output: tuple[np.ndarray, np.ndarray]  # (..., H)
    grad_hidden: tuple[np.ndarray, np.ndarray]  # du(k-1)/d hidden, zero if not applied
    grad_output: tuple[np.ndarray, np.ndarray]
    t_lag: np.ndarray  # (..., 2) lagged target [m/s, rad/s]
    env: np.ndarray  # (..., 2) envelope of target motion [m/s, rad/s]
    grow_count: np.ndarray  # (..., 2) int, consecutive periods of error growth
    fallback: np.ndarray  # (...,) bool, latched
    reason: np.ndarray  # (...,) int, FALLBACK_* code of the first trigger
    packed: tuple | None = None

    @property
    def batch_shape(self) -> tuple[int, ...]:
        """The leading batch shape of every array (``()`` for one chair)."""
        return self.fallback.shape


def drive_coeffs(design: DriveDesign, controller: str = "nn", *, adapt: bool = True,
                 learning_rate: float | None = None, feedforward: bool = True) -> DriveCoeffs:
    """The drive-level coefficients of a loaded design.

    Parameters
    ----------
    design : DriveDesign
        from :func:`chairpilot.runtime.artefact.load_design`; must contain ``pid`` (the neural controller's
        fallback) and, for ``controller="nn"``, ``nn``.
    controller : {"nn", "pid"}
    adapt : bool
        online learning of the neural weights (the guards apply either way).
    learning_rate : float, optional
        override of ``nn.learning_rate`` (simulation studies; default: the artefact's).
    feedforward : bool
        use the design's static reference feed-forward (``feedforward`` section, u_ff =
        target / p_ii(0)) when it has one; False gives the paper's structure of Fig. 1.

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
        feedforward=_ro(design.feedforward if feedforward and design.feedforward is not None
                        else (0.0, 0.0)),
        growth_floor=_ro([0.1 * lim.v_max, 0.1 * lim.w_max]),
    )


def _rest_factor(tau: float, ts: float) -> float:
    """exp(-ts / tau): the per-period factor of a time constant ``tau`` [s] (1: none)."""
    tau = float(tau)
    return float(np.exp(-ts / tau)) if math.isfinite(tau) and tau > 0.0 else 1.0


def _anchor_radius(hidden, output, max_deviation: float, weight_bound: float) -> np.ndarray:
    """(2,) the radius of each loop's ball around its trained weights (D3)."""
    out = []
    for h, o in zip(hidden, output):
        norm = float(np.sqrt(np.sum(np.square(h)) + np.sum(np.square(o))))
        out.append(max_deviation * (norm if norm > 0.0 else weight_bound))
    return np.array(out)


def compensator_dc_sign(A, B, C, D) -> np.ndarray:
    """Sign of the diagonal of the compensator's DC gain ``K(1) = D + C (I - A)^-1 B``."""
    A = np.asarray(A, float)
    n = A.shape[0]
    kdc = np.asarray(D, float).copy()
    if n:
        kdc = kdc + np.asarray(C, float) @ np.linalg.solve(np.eye(n) - A, np.asarray(B, float))
    s = np.sign(np.diag(kdc))
    return np.where(s == 0, 1.0, s)


# --------------------------------------------------------------------------- packed weights

def _pack(hidden, output, batch_shape: tuple[int, ...]) -> np.ndarray:
    """The (..., 2, H, 4) packed array of per-loop hidden (..., H_j, 3) and output (..., H_j)."""
    n = max(hidden[0].shape[-2], hidden[1].shape[-2])
    p = np.zeros(tuple(batch_shape) + (2, n, 4))
    for j in range(2):
        h = hidden[j].shape[-2]
        p[..., j, :h, :3] = hidden[j]
        p[..., j, :h, 3] = output[j]
    return p


def _views(p: np.ndarray, ix: tuple):
    """The per-loop (hidden, output) views of a packed array (``ix`` from :func:`_view_index`)."""
    return (p[ix[0]], p[ix[1]]), (p[ix[2]], p[ix[3]])


def _state_packed(state: DriveState) -> tuple[np.ndarray, np.ndarray]:
    """(weights, gradients) packed; repacked when the tuple fields are not the packed views."""
    pk = state.packed
    if (pk is not None and pk[2] is state.hidden and pk[3] is state.output
            and pk[4] is state.grad_hidden and pk[5] is state.grad_output):
        return pk[0], pk[1]
    b = state.fallback.shape
    return (_pack(state.hidden, state.output, b),
            _pack(state.grad_hidden, state.grad_output, b))


def _packed_fields(p: np.ndarray, g: np.ndarray, ix: tuple) -> tuple:
    """The state's weight fields of packed weights ``p`` and gradients ``g``:
    ``(hidden, output, grad_hidden, grad_output, packed)`` (the tuple fields are views)."""
    hid, out = _views(p, ix)
    ghid, gout = _views(g, ix)
    return hid, out, ghid, gout, (p, g, hid, out, ghid, gout)


def _rest_state(coeffs: DriveCoeffs, p: np.ndarray, ix: tuple, fallback: np.ndarray,
                reason: np.ndarray) -> DriveState:
    """Zero signals and filters, weights ``p`` (packed), zero gradients, the given latch."""
    b = fallback.shape
    z2 = np.zeros(b + (2,))
    hid, out, ghid, gout, packed = _packed_fields(p, np.zeros(p.shape), ix)
    return DriveState(
        e1=z2, e2=z2.copy(), u=z2.copy(), u_chair=z2.copy(),
        xk=np.zeros(b + (coeffs.comp_A.shape[0],)), hidden=hid, output=out, grad_hidden=ghid,
        grad_output=gout, t_lag=z2.copy(), env=z2.copy(),
        grow_count=np.zeros(b + (2,), dtype=np.int64), fallback=fallback, reason=reason,
        packed=packed)


def drive_init(coeffs: DriveCoeffs, batch_shape: tuple[int, ...] = ()) -> DriveState:
    """Rest state (zero errors, outputs and filters) with the artefact's weights, no fallback.

    Parameters
    ----------
    coeffs : DriveCoeffs
    batch_shape : tuple of int
        leading shape of every array (``()``: one chair; ``(N,)``: N chairs).
    """
    b = tuple(batch_shape)
    k = coeffs.consts
    p = np.broadcast_to(k.packed, b + k.packed.shape).copy()
    return _rest_state(coeffs, p, k.ix_views, np.zeros(b, dtype=bool),
                       np.zeros(b, dtype=np.int64))


def drive_reset(coeffs: DriveCoeffs, state: DriveState) -> DriveState:
    """Zero errors, loop outputs (integrators), NN increments and filter states (S1).

    The adapted weights and the fallback latch are kept: a fallback is cleared only by a new
    :func:`drive_init` (reloading the design).
    """
    p, _ = _state_packed(state)
    ix = _view_index((state.hidden[0].shape[-2], state.hidden[1].shape[-2]))
    return _rest_state(coeffs, p.copy(), ix, state.fallback.copy(), state.reason.copy())


# --------------------------------------------------------------------------- neural pieces

def nn_inputs(scale: np.ndarray, e: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """The scaled incremental-PID inputs ``scale * [e - e1, e, e - 2 e1 + e2]``, shape (..., 3)."""
    return np.stack([scale[0] * (e - e1), scale[1] * e, scale[2] * (e - 2.0 * e1 + e2)],
                    axis=-1)


def nn_forward(hidden: np.ndarray, output: np.ndarray, x: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Forward pass and its exact gradient with respect to the weights.

    The same operations, in the same order, as the neural loops inside :func:`drive_step`.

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
    hidden = np.asarray(hidden, dtype=float)
    output = np.asarray(output, dtype=float)
    xe = np.asarray(x, dtype=float)[..., None, :]
    h = np.tanh(_vecdot(hidden, xe))
    du = _vecdot(output, h)
    d_hidden = (output * (1.0 - h * h))[..., None] * xe
    return du, d_hidden, h


# --------------------------------------------------------------------------- one chair on floats

def _per_chair(c: DriveCoeffs, k: _StepConstants) -> bool:
    """The coefficients are one chair's (no batch axis of their own, as a batch of candidate
    gains has): the one-chair step can read them as floats."""
    return (k.pid_e.shape == k.u_max.shape == k.sign.shape == np.shape(c.feedforward) == (2,)
            and k.gains.shape == k.scale.shape == (2, 3) and k.comp_u.ndim == k.comp_x.ndim == 2)


def _one_constants(c: DriveCoeffs, k: _StepConstants) -> tuple:
    """The constants the one-chair step reads, as floats: per loop (v, w) the PID factors of
    e, e1, e2, u_max, the compensator's sign and the feed-forward gain; the target envelope's
    two factors, the rest test's speed and factor (None: no bleed); the rows of [D; B] (the
    compensator's output and next state from the inputs) as pairs, and of [C; A] (from its
    state) when it has one state (empty without one; None with more: numpy's own sums); per
    loop the network's PID gains and input scales (lists of three)."""
    def pair(a) -> tuple[float, float]:
        return float(a[0]), float(a[1])
    nk = k.comp_x.shape[1]
    return (pair(k.pid_e), pair(k.pid_e1), pair(k.pid_e2), pair(k.u_max), pair(k.sign),
            pair(c.feedforward), float(k.beta), float(k.decay), float(k.rest_speed),
            float(k.rest[0]) if k.bleeds else None, tuple(pair(r) for r in k.comp_u),
            tuple(float(r[0]) for r in k.comp_x) if nk == 1 else () if nk == 0 else None,
            tuple(zip(k.gains.tolist(), k.scale.tolist())))


def _max(a: float, b: float) -> float:
    """``np.maximum`` of two finite floats (of equal ones, ``b``: the sign of a zero too)."""
    return a if a > b else b


def _min(a: float, b: float) -> float:
    """``np.minimum`` of two finite floats (of equal ones, ``b``)."""
    return a if a < b else b


def _pid_one(c: DriveCoeffs, s: DriveState, target: np.ndarray, measured: np.ndarray
             ) -> tuple[np.ndarray, DriveState] | None:
    """:func:`drive_step` of one chair's PID loops (batch shape ``()``) on floats: the numpy
    step's operations element by element, in its order and with its rules (``np.where``'s
    choice of a finite error, ``np.maximum``'s of equal values, a sum of products from +0),
    so the same IEEE results. None when the state holds a non-finite value (the numpy step
    handles it)."""
    f = _front_floats(c, s, target, measured)
    if f is None:
        return None
    (e0, e1), _, du, t, (g0, g1), (n0, n1), ev, _ = f
    out = _outputs_one(c, s, du, t, (e0, *ev))
    if out is None:
        return None
    u, z, _ = out
    buf = np.array([e0, e1, u[0], u[1], g0, g1, n0, n1, *z])
    u_chair = buf[8:10]
    return u_chair, DriveState(
        e1=buf[0:2], e2=s.e1, u=buf[2:4], u_chair=u_chair, xk=buf[10:], hidden=s.hidden,
        output=s.output, grad_hidden=s.grad_hidden, grad_output=s.grad_output,
        t_lag=buf[4:6], env=buf[6:8], grow_count=s.grow_count, fallback=s.fallback,
        reason=s.reason, packed=s.packed)


def _front_floats(c: DriveCoeffs, s: DriveState, target: np.ndarray, measured: np.ndarray
                  ) -> tuple | None:
    """The start of :func:`drive_step` for one chair on floats (the array step's operations
    and rules, see :func:`_pid_one`): the errors (a non-finite one replaced by the last),
    whether each was finite, the PID increments, the targets (a non-finite one replaced by
    the lagged target), the lagged targets and their envelope, and for the network its
    scaled inputs as two rows ``[[x0, x1, x2, 0]]``. None when the state holds a non-finite
    value."""
    k = c.consts
    if k.single is None:
        return None
    pe, pe1, pe2, _, _, _, beta, decay = k.single[:8]
    t0, t1 = target.tolist()
    m0, m1 = measured.tolist()
    a0, a1 = s.e1.tolist()
    b0, b1 = s.e2.tolist()
    l0, l1 = s.t_lag.tolist()
    n0, n1 = s.env.tolist()
    if not math.isfinite(a0 + a1 + b0 + b1 + l0 + l1 + n0 + n1):
        return None
    e0, e1 = t0 - m0, t1 - m1
    f0, f1 = math.isfinite(e0), math.isfinite(e1)
    if not f0:
        e0 = a0
    if not f1:
        e1 = a1
    rows = None
    if c.controller == "nn":  # [e - e1, e, e - 2 e1 + e2] as e _IN_E + e1 _IN_E1 + e2 _IN_E2
        rows, du = [], []
        (g_v, sc_v), (g_w, sc_w) = k.single[12]
        for e, a, b, g, sc in ((e0, a0, b0, g_v, sc_v), (e1, a1, b1, g_w, sc_w)):
            x = (e * 1.0 + a * -1.0 + b * 0.0, e * 1.0 + a * 0.0 + b * 0.0,
                 e * 1.0 + a * -2.0 + b * 1.0)
            du.append(0.0 + g[0] * x[0] + g[1] * x[1] + g[2] * x[2])
            rows.append([[sc[0] * x[0], sc[1] * x[1], sc[2] * x[2], 0.0]])
        d0, d1 = du
    else:
        d0 = pe[0] * e0 + pe1[0] * a0 + pe2[0] * b0
        d1 = pe[1] * e1 + pe1[1] * a1 + pe2[1] * b1
    if not math.isfinite(t0):
        t0 = l0
    if not math.isfinite(t1):
        t1 = l1
    g0, g1 = l0 + beta * (t0 - l0), l1 + beta * (t1 - l1)
    n0, n1 = _max(n0 * decay, abs(t0 - g0)), _max(n1 * decay, abs(t1 - g1))
    return (e0, e1), (f0, f1), (d0, d1), (t0, t1), (g0, g1), (n0, n1), (a0, b0), rows


def _front_one(c: DriveCoeffs, s: DriveState, target: np.ndarray, measured: np.ndarray
               ) -> tuple | None:
    """:func:`_front_floats` as the arrays the step goes on with (None: see there)."""
    f = _front_floats(c, s, target, measured)
    if f is None:
        return None
    e, fin, du, t, g, n, _, rows = f
    buf = np.array([*e, *du, *t, *g, *n])
    finite_e = c.consts.true2 if fin[0] and fin[1] else np.array(fin)
    xe4 = None if rows is None else np.array(rows)
    return buf[0:2], finite_e, buf[2:4], buf[4:6], buf[6:8], buf[8:10], xe4


def _front_arrays(c: DriveCoeffs, s: DriveState, target: np.ndarray, measured: np.ndarray
                  ) -> tuple:
    """The start of the array step: (e, finite_e, du_pid, t_ok, t_lag, env, xe4) as
    :func:`_front_one`'s (``xe4`` the network's scaled inputs, None for a PID)."""
    k = c.consts
    isfinite = np.isfinite
    e1, e2 = s.e1, s.e2
    e = target - measured
    finite_e = isfinite(e)
    e = _where(finite_e, e, e1)
    xe4 = None
    if c.controller == "nn":  # incremental inputs [e - e1, e, e - 2 e1 + e2], (..., 2, 3)
        xin = e[..., None] * _IN_E + e1[..., None] * _IN_E1 + e2[..., None] * _IN_E2
        du_pid = _vecdot(k.gains, xin)  # kp (e - e1) + ki ts e + kd / ts (e - 2 e1 + e2)
        # the scaled inputs (..., 2, 1, 3) as the first three columns of a (..., 2, 1, 4)
        # row: the gradient is then one product of contiguous rows
        xe4 = np.empty(xin.shape[:-1] + (1, 4))
        np.multiply(k.scale, xin, out=xe4[..., 0, :3])
        xe4[..., 3] = k.zero
    else:  # the same increment collected by e, e1, e2 (no neural inputs needed)
        du_pid = k.pid_e * e + k.pid_e1 * e1 + k.pid_e2 * e2
    # envelope of the target motion (for the error-growth detector)
    t_lag0 = s.t_lag
    t_ok = np.where(isfinite(target), target, t_lag0)
    t_lag = t_lag0 + k.beta * (t_ok - t_lag0)
    env = np.maximum(s.env * k.decay, np.abs(t_ok - t_lag))
    return e, finite_e, du_pid, t_ok, t_lag, env, xe4


def _outputs_one(c: DriveCoeffs, s: DriveState, du: tuple[float, float],
                 t: tuple[float, float], ev: tuple[float, float, float]
                 ) -> tuple[tuple[float, float], list[float], tuple[bool, bool]] | None:
    """The end of :func:`drive_step` for one chair on floats (the array step's operations and
    rules, see :func:`_pid_one`): from the increments ``du`` (non-finite: 0), the targets
    ``t`` (finite) and the v loop's errors ``ev`` = (e, e1, e2), the loop outputs bled at
    rest, the anti-windup, the limits and the compensator. Returns ((u_v, u_w), [u1, u2,
    xk...]: the chair inputs clamped to u_max and the compensator's next state, whether each
    increment was free of the anti-windup and its chair input within u_max); None when the
    state's outputs hold a non-finite value."""
    k = c.consts.single
    if k is None:
        return None
    umax, rest_speed, rest, comp_u, comp_x = k[3], k[8], k[9], k[10], k[11]
    u0, u1 = s.u.tolist()
    c0, c1 = s.u_chair.tolist()
    xk = s.xk.tolist()
    e0, a0, b0 = ev
    t0 = t[0]
    if not math.isfinite(u0 + u1 + c0 + c1 + t0 + t[1] + e0 + a0 + b0 + sum(xk)):
        return None
    d0, d1 = du
    if not math.isfinite(d0):
        d0 = 0.0
    if not math.isfinite(d1):
        d1 = 0.0
    if (rest is not None and abs(t0) < rest_speed and abs(e0) < rest_speed
            and abs(a0) < rest_speed and abs(b0) < rest_speed and (t0 == 0.0 or u0 * t0 < 0.0)):
        u0 = u0 * rest  # (the w loop's factor is 1: unchanged)
    u_in = _pid_outputs(k, (d0, d1), (u0, u1), t, (c0, c1))
    z = [0.0 + r0 * u_in[2] + r1 * u_in[3] for r0, r1 in comp_u]
    if comp_x is None:  # several states: numpy's sums of [C; A] xk
        z = [zi + xi for zi, xi in zip(z, _vecdot(c.consts.comp_x, s.xk[None, :]).tolist())]
    elif comp_x:
        x = xk[0]
        z = [zi + (0.0 + ri * x) for zi, ri in zip(z, comp_x)]
    r0, r1 = z[0], z[1]
    z[0] = _min(_max(r0, -umax[0]), umax[0])
    z[1] = _min(_max(r1, -umax[1]), umax[1])
    return ((u_in[0], u_in[1]), z, (u_in[4] and abs(r0) <= umax[0],
                                    u_in[5] and abs(r1) <= umax[1]))


def _pid_outputs(k: tuple, du: tuple[float, float], u: tuple[float, float],
                 t: tuple[float, float], u_chair: tuple[float, float]
                 ) -> tuple[float, float, float, float, bool, bool]:
    """:func:`_outputs_one`'s anti-windup and limits: from the increments ``du``, the loop
    outputs ``u`` (bled at rest), the targets ``t`` and the last chair command, the new loop
    outputs, the compensator's inputs (with the feed-forward) and whether each increment was
    free, (u_v, u_w, in_v, in_w, free_v, free_w)."""
    umax, sign, ff = k[3], k[4], k[5]
    out = []
    for j in (0, 1):
        d, f, top = du[j], ff[j] * t[j], umax[j]
        p = 1.0 if d > 0.0 else -1.0 if d < 0.0 else 0.0  # np.sign
        free = not ((u[j] + f) * p >= top or u_chair[j] * (sign[j] * p) >= top)
        v = _min(_max(u[j] + (d if free else 0.0), -top), top)  # (np.where's zero: +0)
        out.append((v, _min(_max(v + f, -top), top), free))
    return out[0][0], out[1][0], out[0][1], out[1][1], out[0][2], out[1][2]


# --------------------------------------------------------------------------- the step

def drive_step(coeffs: DriveCoeffs, state: DriveState, target, measured, *, learn: bool = True
               ) -> tuple[np.ndarray, DriveState]:
    """One period of both velocity loops and the compensator.

    Parameters
    ----------
    coeffs : DriveCoeffs
    state : DriveState
        not modified (a new state is returned; arrays that did not change may be shared).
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
    target = np.asarray(target, dtype=float)
    measured = np.asarray(measured, dtype=float)
    if c.controller == "pid" and not s.fallback.shape and target.shape == measured.shape == (2,):
        one = _pid_one(c, s, target, measured)
        if one is not None:
            return one
    return _step_arrays(c, s, target, measured, learn)


def _step_arrays(c: DriveCoeffs, s: DriveState, target: np.ndarray, measured: np.ndarray,
                 learn: bool) -> tuple[np.ndarray, DriveState]:
    """:func:`drive_step` on arrays: any batch, either controller."""
    k = c.consts
    where, isfinite, vecdot = np.where, np.isfinite, _vecdot
    e1 = s.e1
    nn = c.controller == "nn"
    with np.errstate(all="ignore"):  # absurd (finite) inputs may overflow: guarded below
        front = _front_one(c, s, target, measured) if not s.fallback.shape else None
        e, finite_e, du_pid, t_ok, t_lag, env, xe4 = (
            front if front is not None else _front_arrays(c, s, target, measured))

        fallback, reason, grow_count = s.fallback, s.reason, s.grow_count
        if nn:
            p, g = _state_packed(s)
            active = ~fallback[..., None] & k.true2  # (..., 2): per loop
            if c.adapt and learn:
                ok = finite_e & active
                stepped = p + (k.lr_jac * e)[..., None, None] * g
                # (the mask is nearly always all true: then the where would return ``stepped``)
                p = stepped if np.count_nonzero(ok) == ok.size else where(
                    ok[..., None, None], stepped, p)
            flat = p.reshape(p.shape[:-2] + (-1,))
            norm = np.sqrt(vecdot(flat, flat))  # (..., 2)
            hit = k.false2
            if c.adapt:  # projection onto the ball (skipped, exactly, when inside it)
                hit = norm > k.bound
                if np.count_nonzero(hit):
                    p = p * (k.bound / np.fmax(norm, k.bound))[..., None, None]
            xe = xe4[..., :3]
            h = np.tanh(vecdot(p[k.ix_weights], xe))  # (..., 2, H)
            o = p[k.ix_output]
            du_nn = vecdot(o, h)  # (..., 2)
            # per loop: non-finite weights or increment (|du_nn| <= sqrt(H) |o|, so the sum is
            # finite iff both are), weights at the bound, error growth
            bad = ~isfinite(norm + du_nn)
            growing = np.abs(e) > k.growth_factor * env + k.growth_floor
            grow_count = (s.grow_count + k.one_int) * (growing & active)
            flag = (bad | hit | (grow_count >= k.growth_steps)) & active
            if np.count_nonzero(flag):
                trig = flag[..., 0] | flag[..., 1]
                at_bound = hit[..., 0] | hit[..., 1]
                code = where(bad[..., 0] | bad[..., 1], FALLBACK_NONFINITE,
                             where(at_bound, FALLBACK_WEIGHT_BOUND, FALLBACK_ERROR_GROWTH))
                reason = where(trig, code, s.reason)
                fallback = fallback | trig
                active = ~fallback[..., None] & k.true2
                if c.adapt and learn:
                    ok = finite_e & active
            du = where(fallback[..., None], du_pid, du_nn) if np.count_nonzero(fallback) else du_nn
        else:
            du = du_pid

        u, u_chair, xk, reached = _outputs(c, s, du, t_ok, e, e1, s.e2)

        if nn:
            if c.adapt and learn:
                # du(k)/dw, kept for the next step only if this increment reached the chair
                applied = _applied(reached, ok)
                gn = _outer(o * (k.one - h * h), xe4)  # (..., 2, H, 4)
                gn[k.ix_output] = h  # (the last column: d du / d output)
                g = gn if applied is None else where(applied[..., None, None], gn, k.zero)
            elif c.adapt:
                g = np.zeros(p.shape)
            hid, out, ghid, gout, packed = _packed_fields(p, g, k.ix_views)
        else:
            hid, out, ghid, gout, packed = (s.hidden, s.output, s.grad_hidden, s.grad_output,
                                            s.packed)
    return u_chair, DriveState(
        e1=e, e2=e1, u=u, u_chair=u_chair, xk=xk, hidden=hid, output=out,
        grad_hidden=ghid, grad_output=gout, t_lag=t_lag, env=env, grow_count=grow_count,
        fallback=fallback, reason=reason, packed=packed)


def _outputs(c: DriveCoeffs, s: DriveState, du: np.ndarray, t_ok: np.ndarray, e: np.ndarray,
             e1: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, Any]:
    """The end of the array step: from the increments ``du``, the targets ``t_ok`` and the
    errors, the loop outputs (bled at rest, anti-windup, limits), the chair inputs and the
    compensator's next state, and where each increment reached the chair (free of the
    anti-windup, its chair input within u_max): for one chair on floats
    (:func:`_outputs_one`: a pair of bools), else as arrays."""
    if not s.fallback.shape:
        ev, t = e.tolist(), t_ok.tolist()
        one = _outputs_one(c, s, du.tolist(), t, (ev[0], e1.item(0), e2.item(0)))
        if one is not None:
            u, z, reached = one
            buf = np.array([u[0], u[1], *z])
            return buf[0:2], buf[2:4], buf[4:], reached
    k = c.consts
    du = _where(np.isfinite(du), du, k.zero)  # overflow of absurd (finite) errors
    # anti-windup: no increment while the loop output, or the chair input it drives, is
    # saturated in the direction the increment pushes (push in {-1, 0, 1}, u_max > 0)
    push = np.sign(du)
    u0 = _bleed_at_rest(k, s.u, t_ok, e, e1, e2)
    u_ff = c.feedforward * t_ok  # static reference feed-forward (zero without one)
    free = ~(((u0 + u_ff) * push >= k.u_max) | (s.u_chair * (k.sign * push) >= k.u_max))
    u = np.minimum(np.maximum(u0 + _where(free, du, k.zero), k.u_min), k.u_max)
    u_in = np.minimum(np.maximum(u + u_ff, k.u_min), k.u_max)
    # compensator K = D V: [u_raw; xk(k+1)] = [D; B] u_in + [C; A] xk, then the chair's limits
    zk = _vecdot(k.comp_u, u_in[..., None, :])
    if k.comp_x.shape[1]:
        zk = zk + _vecdot(k.comp_x, s.xk[..., None, :])
    u_raw = zk[..., :2]
    u_chair = np.minimum(np.maximum(u_raw, k.u_min), k.u_max)
    return u, u_chair, zk[..., 2:], free & (np.abs(u_raw) <= k.u_max)


def _applied(reached: Any, ok: np.ndarray) -> np.ndarray | None:
    """Where this period's increment reached the chair with a finite error in an active loop
    (its gradient is kept): None everywhere (the usual case), else the mask."""
    if isinstance(reached, tuple):
        mask = [r and o for r, o in zip(reached, ok.tolist())]
        return None if all(mask) else np.array(mask)
    applied = reached & ok
    return None if np.count_nonzero(applied) == applied.size else applied


def _bleed_at_rest(k: _StepConstants, u0: np.ndarray, t_ok: np.ndarray, e: np.ndarray,
                   e1: np.ndarray, e2: np.ndarray) -> np.ndarray:
    """The loop outputs ``u0`` with the v output bled where the chair is measured at rest
    (the v error below ``rest_speed`` this period and the two before) and the v target is zero,
    or below ``rest_speed`` with the v output pushing against it (module docstring, 5.)."""
    if not k.bleeds:
        return u0
    if t_ok.ndim == 1:  # one chair (the runtime's step): the same test on floats
        r, t = k.rest_speed.item(), t_ok.item(0)
        if (abs(t) < r and abs(e.item(0)) < r and abs(e1.item(0)) < r and abs(e2.item(0)) < r
                and (t == 0.0 or u0.item(0) * t < 0.0)):
            return u0 * k.rest
        return u0
    rs, tv, uv = k.rest_speed, t_ok[..., 0], u0[..., 0]
    near = np.abs(tv) < rs  # (the common case, every chair moving: one test)
    if not np.count_nonzero(near):
        return u0
    still = (near & (np.abs(e[..., 0]) < rs) & (np.abs(e1[..., 0]) < rs)
             & (np.abs(e2[..., 0]) < rs) & ((tv == k.zero) | (uv * tv < k.zero)))
    if not np.count_nonzero(still):
        return u0
    return np.where(still[..., None], u0 * k.rest, u0)


# --------------------------------------------------------------------------- bounded (D3)

def drive_anchor(coeffs: DriveCoeffs, state: DriveState, *, periods: int = 1) -> DriveState:
    """Pull the adapted weights back toward the trained ones (D3: bounded over hours).

    ``w <- w0 + (w - w0) exp(-periods ts / anchor_tau)``, then each loop's ``w - w0`` is
    projected onto the ball of radius ``max_deviation |w0|`` (:attr:`_StepConstants.anchor_radius`).
    The learning between two calls is untouched; the latch, signals and gradients are kept.
    A PID controller or a non-adaptive one is returned as it is.

    Parameters
    ----------
    coeffs, state : as for :func:`drive_step` (any batch shape)
    periods : periods since the last call (the leak's time step is ``periods * ts``)
    """
    c = coeffs
    if c.controller != "nn" or not c.adapt:
        return state
    k = c.consts
    p, g = _state_packed(state)
    d = p - k.packed
    if np.isfinite(c.anchor_tau) and c.anchor_tau > 0.0:
        d = d * np.exp(-periods * c.ts / c.anchor_tau)
    flat = d.reshape(d.shape[:-2] + (-1,))
    norm = np.sqrt(_vecdot(flat, flat))  # (..., 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(norm > k.anchor_radius, k.anchor_radius / norm, 1.0)
    p = k.packed + d * scale[..., None, None]
    hid, out, ghid, gout, packed = _packed_fields(p, g, k.ix_views)
    return state._replace(hidden=hid, output=out, grad_hidden=ghid, grad_output=gout,
                          packed=packed)
