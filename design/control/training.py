"""Training of the neural velocity controllers NNC_v {3, 4, 1} and NNC_w {3, 5, 1}.

Two trainers share the network (no biases, inputs ``input_scale * [e - e1, e, e - 2 e1 + e2]``,
tanh hidden layer, linear output = the increment du) and the artefact schema; each takes a
frozen, validated configuration record. :class:`NeuralTrainer` builds either from the
keywords of one call (``method=``). Why the methods are built as they are, and the figures
measured on the way: docs/design-notes.md (Training the neural pair).

:class:`EpisodeTrainer` (:class:`EpisodeConfig`; ``method="episode"``, the default)
    Offline on the design's model: the paper's Steps 1-5 with a better optimiser. Step 1:
    small seeded random weights (the output sign is chosen so that the network starts as
    negative feedback; the network is odd, so this only picks one of two mirror images).
    Steps 2-4: each loop is simulated in closed loop as the runtime runs it (the runtime's
    drive step written in CasADi, :func:`symbolic_drive_step`: incremental structure,
    anti-windup hold, loop-output and chair-input saturation, the design's static reference
    feed-forward, the nominal discrete compensator K = D V; the exact ZOH chair of
    :mod:`chairpilot.simulation.plant`) over a curriculum of reference episodes
    (:func:`training_references`: steps of three sizes, a ramp within the acceleration limit,
    the commanded comfort step through the runtime's motion limiter, a step reversal to the
    other sign; network and saturations are odd, so mirrored episodes would add nothing) and
    over a batch of plants: the nominal chair, weighted ``nominal_weight`` times, plus seeded
    corners and samples of the uncertainty family drawn with ``plant_seed``, distinct from the
    evaluation's seed (the evaluation plants are not the training plants; the sensitivity
    bound below is imposed on them with a headroom, ``ms_headroom``, so that it holds on the
    gate's plants). Episode loss: the loop's IAE with errors past the target (overshoot)
    counted ``1 + overshoot_weight`` times, plus ``integral_weight`` x the integral of the
    absolute integrated error (for the omega loop: the heading the chair lost against its
    target, which the path tracker sees as cross-track error), divided by the reference PID's
    loss on the same episode and plant (``reference_weights``; by the episode's amplitude
    without it); for the loops whose step overshoot is bounded (both,
    :mod:`chairpilot.design.control.bounds`) plus ``comfort_weight`` x how far the nominal
    chair's raw steps (0.5 and 1 x the range, the small one) and commanded step went past
    ``comfort_margin`` x the overshoot bound; for both loops plus ``comfort_weight`` x how far the nominal chair's realised jerk
    on the commanded step went past ``comfort_margin`` x the jerk bound (the guard checks
    both loops' jerk: without this term a loop missing it only, as the omega loop of a chair
    with a fast drive can, had no gradient towards it and its heavier retries changed
    nothing). Each episode is a chain of calls of one period's CasADi function (exact
    reverse-mode gradient of the mean loss), compiled to C when a compiler is there
    (:mod:`chairpilot.design.control.compiled`; CasADi's virtual machine otherwise, the same
    bits); a feasible-path L-BFGS (:meth:`EpisodeTrainer._solve_loop`) minimises it plus a
    small log barrier, and accepts only iterates that satisfy, on every training plant, the
    bounds the PID pair is designed to (:mod:`chairpilot.design.control.bounds`):

    * the sensitivity peak ``|S| <= ms_max`` (= :data:`chairpilot.design.control.bounds.MS_MAX`,
      1.8) of the network's local linearisation at zero error AND at the constant errors of
      :meth:`EpisodeTrainer.operating_errors` (0.25 to 1 x ``ms_error_range`` of the loop's
      range): the network's local gains change with the error (tanh' < 1), so the bound at
      zero error alone does not hold where the loop operates;
    * integral action: the zero-error linearisation's integral time kp / ki at most
      ``integral_time_max`` (with the feed-forward the nominal chair needs no integral, and
      without this floor the optimiser drives ki to 1e-10: a marginally stable loop);
    * the same sensitivity bound at the network inputs the pair met in the gate's nonlinear
      runs (error differences included, not only constant errors): after both loops are
      trained, the pair runs them on the training plants
      (:meth:`EpisodeTrainer._met_refinement`) and a loop whose local peak there exceeds the
      bound (by more than ``met_tolerance``) is trained again with its ``n_operating_points``
      worst inputs added to the constraints, at most ``operating_rounds`` times;
    * a stable sampled closed loop (spectral radius < 1; the other loop: its root-locus PI);
    * the noise gain: the Nyquist-frequency gain of EVERY local linearisation of the network,
      bounded by ``sum_i |o_i (H_i . scale * [1, 1/2, 2])|``, at most ``hf_factor`` times the
      root-locus PI's -- the bound the robust PID synthesis has
      (:func:`chairpilot.design.control.pid.robust_pid`).

    After the optimiser stops, the loop's guard simulates the comfort tests exactly (the
    runtime's drive step on the nominal chair:
    :func:`chairpilot.design.control.evaluation.loop_comfort`); a loop that misses them is
    optimised again from where it stopped with a 4x heavier comfort weight (``comfort_rounds``
    times), and a loop much worse than the reference PID on some training plants (step or ramp
    IAE above ``iae_ratio_max`` x the PID's) again with those plants weighted 4x heavier
    (``iae_rounds`` times), then retrained from the next seeded start; a round the optimiser
    ended at ``max_iter``, still descending, goes on from where it stopped with the same
    weights (``max_iter_rounds`` times) before the start counts as not converged.

    Each loop is trained on its own channel (the other loop's output held at zero; the residual
    coupling of family plants is left to the evaluation). The training model of the loop is the
    runtime's step, anti-windup hold included: :func:`symbolic_drive_step` mirrors
    :func:`chairpilot.runtime.drive.drive_step` operation by operation and equals it to rounding
    (tested, with saturated states where the hold acts), and :func:`episode_function` equals the
    runtime simulation :func:`episode_losses` of :mod:`chairpilot.simulation.drive_loop`. The
    hold makes the loss piecewise smooth in the weights (a held increment has no gradient; the
    loss jumps where a chair input reaches ``u_max`` and the hold switches); the Armijo line
    search of the feasible-path L-BFGS only accepts steps that decrease it, so an iterate next
    to an upward jump ends the search ("line search failed", a local minimum of the loss the
    runtime has). A solution is kept only if the guard passes on the training plants (sampled
    closed loop of the pair with spectral radius < ``max_radius``, |S| <= 1.05 ms_max on a fine
    grid at zero error and at the operating errors, noise gain within the bound, the comfort
    tests); otherwise the loop is retrained from the next seeded start (``n_restarts``).
    ``converged_``: for both loops the objective improved by less than ``plateau_tol``
    (relative) over the last ``plateau_iter`` iterations (or no feasible descent step was
    left), and the guard passed. ``benchmarks/bench_training.py`` prints the figures (ratios to
    the best PID under the same bounds, overshoot, jerk, Ms, tracking, training time).

:class:`OnlineTrainer` (:class:`OnlineConfig`; ``method="online"``)
    The paper's procedure, Steps 1-5, on the NOMINAL model, with ``gradient="closed_loop"`` or
    the paper's own rule ``gradient="paper"`` (which equals the runtime's online update
    exactly):

    1. small random weights (seeded, normal with standard deviation ``init_std``);
    2. drive the FULL 2x2 chair G0 through the compensator K = D V (exact ZOH sampling), in
       the closed drive loop of :mod:`chairpilot.simulation.drive_loop` (the same runtime step
       as the chair, :func:`chairpilot.runtime.drive.drive_step`, with its own learning
       switched off), following a rich excitation of velocity targets for both loops at once
       (:func:`excitation`: piecewise-constant levels, reached by steps or by ramps within the
       acceleration limits, held for a random time);
    3. update the weights online after every period by gradient descent on
       ``E(k) = (e(k)^2 + rho du(k-1)^2) / 2``. ``du/dw`` comes from CasADi
       (:func:`gradient_function`: the forward pass ``du = output . tanh(hidden @ x)``
       differentiated with respect to the weights and to the inputs; the runtime's numpy
       gradient is tested equal to it). As on the chair, e(k) answers the increments applied
       up to step k-1, and a gradient whose increment was held by the anti-windup or clipped
       by the chair's input saturation is dropped;
    4. repeat over epochs (each a fresh excitation of ``epoch_s`` seconds from rest, the
       learning rate multiplied by ``decay`` after each epoch) until the closed loop
       converges: after every epoch the frozen networks run the evaluation's four tests on the
       nominal chair (the same runs every epoch, :meth:`OnlineTrainer.closed_loop_cost`), and
       the training has converged when that cost changed by at most ``tol`` (relative) over
       the last ``patience`` epochs while the learning rate was still at least
       ``min_rate_fraction`` of its start. ``max_epochs`` caps it; at the cap, or when the
       decayed rate falls below that fraction first, ``converged_`` is False, ``status_`` says
       why (with the cost at the start and the end), and ``chairpilot train`` refuses. An
       epoch whose weights would make the linearised loop unstable, or its sensitivity peak
       exceed ``max_ms``, on the nominal chair or a few family corners is discarded and the
       rate halved (stability guard, see ``max_radius``);
    5. freeze: :meth:`_Trainer.to_artefact` exports the weights (the ``nn`` section).

    The gradient. The paper's rule takes ``dy(k)/dw = J du(k-1)/dw`` (J = b1, the one-step
    plant Jacobian, ``gradient="paper"``). The default ``gradient="closed_loop"`` (a documented
    deviation: docs/design-notes.md) keeps the paper's chain rule but computes the full
    sensitivity ``dy(k)/dw`` through the nominal discrete decoupled plant (b, a) and the
    controller's own inputs (real-time recurrent learning: ``S_u(k) = S_u(k-1) + d du(k)/dw``,
    ``d du/dw = d du/dw|_x - d du/dx . scale * [dS_y, S_y, d2S_y]``, ``S_y(k) = sum b_i
    S_u(k-i) - sum a_i S_y(k-i)``), normalised as in NLMS (``dw = alpha (e S_y - rho du G) /
    (eps + |S_y|^2 + rho |G|^2)``), and the increment penalty ``rho`` (without it the optimum
    for step targets is a bang-bang relay). J = b1 is the first term of that recursion. The
    learning rate is the paper's 0.015. The on-chair online adaptation in
    :mod:`chairpilot.runtime.drive` keeps the paper's one-step rule, with the S7 guards.

Input scaling (the paper gives none): each loop's inputs are divided by the loop's range
(``input_scale = input_gain / v_max`` or ``/ w_max``, ``input_gain = (1, 1, 1)``), so that a
full-range error is an input of order one for the tanh layer in both loops.

Example
-------
>>> tr = NeuralTrainer(seed=0).fit(design)                          # doctest: +SKIP
>>> tr = EpisodeTrainer(EpisodeConfig(seed=0, n_restarts=1)).fit(design)  # doctest: +SKIP
>>> nn_section = tr.to_artefact()                                   # doctest: +SKIP
"""


from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from typing import Any, NamedTuple

import numpy as np

from chairpilot.runtime.artefact import DriveDesign, seal, validate
from chairpilot.runtime.drive import DriveCoeffs, compensator_dc_sign, nn_inputs
from chairpilot.simulation.drive_loop import DriveLoop, drive_loop_init, drive_loop_step, simulate_drive
from chairpilot.simulation.family import design_family, family_plants
from chairpilot.simulation.plant import SampledPlant

from chairpilot.design.control.bounds import (COMFORT_STEP, INTEGRAL_TIME_MAX_S, MS_MAX, MS_TOLERANCE,
                     NN_ERROR_RANGE, OVERSHOOT_BOUNDED, OVERSHOOT_MAX_PCT)
from chairpilot.design.control.compiled import COMPILE, CompileConfig, compiled_functions
from chairpilot.design.errors import TrainingError
from chairpilot.design.progress import Progress

__all__ = ["NeuralTrainer", "EpisodeTrainer", "OnlineTrainer", "EpisodeConfig", "OnlineConfig",
           "TRAINERS", "training_coeffs", "excitation", "gradient_function", "as_design",
           "HIDDEN_SIZES", "training_references", "episode_function", "episode_losses",
           "jerk_values", "hf_gain_bound",
           "local_hf_gain", "SymbolicDriveState", "symbolic_drive_init", "symbolic_drive_step"]

HIDDEN_SIZES = (4, 5)  # NNC_v {3, 4, 1}, NNC_w {3, 5, 1}


def as_design(design) -> DriveDesign:
    """A :class:`DriveDesign` from a loaded design or an (unsealed) design document."""
    if isinstance(design, DriveDesign):
        return design
    if isinstance(design, dict):
        doc = validate(seal(design), source="<design>")
        if isinstance(doc, DriveDesign):
            return doc
        raise TypeError(f"expected a design document, got a {type(doc).__name__} document")
    raise TypeError(f"expected a DriveDesign or a design document, got {type(design).__name__}")


def gradient_function(n_hidden: int):
    """CasADi function ``(hidden (H x 3), output (H), x (3)) -> (du, d du/dw, d du/dx)``.

    ``w = [vec(hidden); output]``.
    ``vec`` is column-major (CasADi's convention): hidden[:, 0], hidden[:, 1], hidden[:, 2].
    """
    import casadi as ca

    H = ca.SX.sym("hidden", n_hidden, 3)
    o = ca.SX.sym("output", n_hidden)
    x = ca.SX.sym("x", 3)
    du = ca.dot(o, ca.tanh(ca.mtimes(H, x)))
    w = ca.veccat(H, o)
    return ca.Function(f"nnc_grad_{n_hidden}", [H, o, x],
                       [du, ca.jacobian(du, w), ca.jacobian(du, x)],
                       ["hidden", "output", "x"], ["du", "grad", "grad_x"])


def excitation(n_steps: int, *, ts: float, v_max: float, w_max: float, a_max: float,
               alpha_max: float, seed: int, level: float = 0.7, hold_s: tuple = (0.6, 2.5)
               ) -> np.ndarray:
    """Velocity targets (n_steps, 2) [m/s, rad/s] that excite both loops independently.

    Each loop moves between random levels in ``[-level, level] * max`` (a zero level one time in
    five), by a step (half of the moves) or by a ramp at a random rate up to the acceleration
    limit, then holds for a random time in ``hold_s`` [s].
    """
    rng = np.random.default_rng(seed)
    out = np.zeros((n_steps, 2))
    for j, (vmax, amax) in enumerate(((v_max, a_max), (w_max, alpha_max))):
        k, cur = 0, 0.0
        while k < n_steps:
            new = 0.0 if rng.random() < 0.2 else rng.uniform(-level, level) * vmax
            if rng.random() < 0.5:
                n_ramp = 0
            else:
                rate = rng.uniform(0.3, 1.0) * amax
                n_ramp = int(np.ceil(abs(new - cur) / (rate * ts)))
            for i in range(n_ramp):
                if k >= n_steps:
                    break
                out[k, j] = cur + (new - cur) * (i + 1) / n_ramp
                k += 1
            n_hold = int(rng.uniform(*hold_s) / ts)
            out[k:k + n_hold, j] = new
            k += n_hold
            cur = new
    return out


# ---------------------------------------------------------------------------- the drive step in CasADi

class SymbolicDriveState(NamedTuple):
    """The signals of :class:`chairpilot.runtime.drive.DriveState` that the chair's inputs depend on, as
    CasADi column vectors (SX, or DM for numbers).

    Attributes
    ----------
    e1, e2 : (2, 1)
        errors e(k-1), e(k-2) of the loops (v, w) [m/s, rad/s].
    u : (2, 1)
        loop outputs u(k-1) [chair input units].
    u_chair : (2, 1)
        last (saturated) chair inputs [chair input units].
    xk : (nk, 1)
        compensator state.
    """

    e1: Any
    e2: Any
    u: Any
    u_chair: Any
    xk: Any


def symbolic_drive_init(coeffs: DriveCoeffs) -> SymbolicDriveState:
    """The rest state (zeros), as :func:`chairpilot.runtime.drive.drive_init` gives it."""
    import casadi as ca

    z2 = ca.SX.zeros(2, 1)
    return SymbolicDriveState(z2, z2, z2, z2, ca.SX.zeros(coeffs.comp_A.shape[0], 1))


def symbolic_drive_step(coeffs: DriveCoeffs, state: SymbolicDriveState, target, measured, *,
                        weights=None) -> tuple[Any, SymbolicDriveState]:
    """:func:`chairpilot.runtime.drive.drive_step` as CasADi expressions (the model of the loop that
    training differentiates).

    The same operations in the same order as the runtime step, with the step's own constants
    (``coeffs.consts``): the error ``e = target - measured``; the increment (neural: ``du =
    output . tanh(hidden @ (scale * [e - e1, e, e - 2 e1 + e2]))``; PID: ``du = (kp + ki ts +
    kd/ts) e - (kp + 2 kd/ts) e1 + (kd/ts) e2``); the rest bleed (the v loop's output times
    exp(-ts / rest_tau) while the chair is measured at rest -- v error below ``rest_speed``
    this period and the two before -- and its v target is zero, or below ``rest_speed`` with
    the v output pushing against it); the anti-windup hold (no increment while the
    loop output plus its feed-forward, or the chair input the loop drives, is at ``u_max`` in
    the direction the increment pushes); the loop output clipped at ``u_max``; the static
    reference feed-forward ``u_ff = feedforward * target`` added and clipped; the compensator
    ``[u_raw; xk(k+1)] = [D; B] u_in + [C; A] xk``; the chair inputs clipped at ``u_max``.
    Equal to the runtime step to rounding (tested, 1e-12 relative).

    What it leaves out, by design: online learning and the S7 guards (the runtime runs with
    ``adapt=False`` and no fallback, as :meth:`NeuralTrainer.training_coeffs` sets it up;
    the error-growth envelope only feeds the fallback), and the replacement of non-finite
    values (a symbolic model has none).

    Parameters
    ----------
    coeffs : DriveCoeffs
        the drive coefficients (controller, gains, limits, compensator, feed-forward).
    state : SymbolicDriveState
    target, measured : CasADi (2, 1)
        (v [m/s], omega [rad/s]) targets and measurements.
    weights : sequence of two (hidden (H_j, 3), output (H_j, 1)) pairs, optional
        the neural weights per loop as CasADi expressions (the training's decision
        variables); default: the coefficients' own (numbers).

    Returns
    -------
    u_chair : CasADi (2, 1)
        the chair's two inputs [input units].
    state : SymbolicDriveState
    """
    import casadi as ca

    k = coeffs.consts
    umax = ca.DM(k.u_max)
    e1, e2, u0, uc0, xk = state
    e = target - measured
    if coeffs.controller == "nn":
        if weights is None:
            weights = [(ca.DM(np.asarray(coeffs.hidden[j], float)),
                        ca.DM(np.asarray(coeffs.output[j], float))) for j in range(2)]
        du = ca.vertcat(*(_symbolic_nn_increment(weights[j], k.scale[j], e[j], e1[j], e2[j])
                          for j in range(2)))
    else:
        du = ca.DM(k.pid_e) * e + ca.DM(k.pid_e1) * e1 + ca.DM(k.pid_e2) * e2
    push = ca.sign(du)
    u0 = _symbolic_bleed_at_rest(k, u0, target, e, e1, e2)
    u_ff = ca.DM(coeffs.feedforward) * target
    free = ca.logic_not(ca.logic_or((u0 + u_ff) * push >= umax,
                                    uc0 * (ca.DM(k.sign) * push) >= umax))
    u = ca.fmin(ca.fmax(u0 + ca.if_else(free, du, 0.0), -umax), umax)
    u_in = ca.fmin(ca.fmax(u + u_ff, -umax), umax)
    nk = coeffs.comp_A.shape[0]
    zk = ca.mtimes(ca.DM(k.comp_u), u_in)
    if nk:
        zk = zk + ca.mtimes(ca.DM(k.comp_x), xk)
    u_chair = ca.fmin(ca.fmax(zk[:2], -umax), umax)
    return u_chair, SymbolicDriveState(e, e1, u, u_chair, zk[2:])


def _symbolic_bleed_at_rest(k, u0, target, e, e1, e2):
    """The loop outputs ``u0`` with the v output bled at rest, as the runtime's
    ``_bleed_at_rest``: times ``k.rest[0]`` (exp(-ts / rest_tau)) where the v error is below
    ``k.rest_speed`` this period and the two before, and the v target is zero, or below
    ``rest_speed`` with the v output pushing against it; the w output never bleeds."""
    import casadi as ca

    if not k.bleeds:
        return u0
    rs = float(k.rest_speed)
    tv, uv = target[0], u0[0]
    still = ca.logic_and(
        ca.logic_and(ca.logic_and(ca.fabs(tv) < rs, ca.fabs(e[0]) < rs),
                     ca.logic_and(ca.fabs(e1[0]) < rs, ca.fabs(e2[0]) < rs)),
        ca.logic_or(tv == 0.0, uv * tv < 0.0))
    return ca.vertcat(ca.if_else(still, uv * float(k.rest[0]), uv), u0[1])


def _symbolic_nn_increment(weights, scale, e, e1, e2):
    """One loop's neural increment ``output . tanh(hidden @ (scale * x))``, x the incremental
    inputs [e - e1, e, e - 2 e1 + e2] (as the runtime forms them)."""
    import casadi as ca

    hidden, output = weights
    x = ca.vertcat(float(scale[0]) * (e - e1), float(scale[1]) * e,
                   float(scale[2]) * (e - 2.0 * e1 + e2))
    return ca.dot(output, ca.tanh(ca.mtimes(hidden, x)))


# ---------------------------------------------------------------------------- episode method

LOOPS = ("v", "w")
#: the raw steps to 0.5 and to the whole range, the commanded comfort step and the small raw
#: step (the comfort bounds hold at every amplitude: chairpilot.design.control.comfort; the
#: full-range step saturates the inputs, and the overshoot after it is the hold's, which the
#: smaller steps do not show: measured on the light research chair, the omega loop's networks
#: passed 0.5 and missed 1 x the range at 10.5-11.5 % when that step was at 0.85 and not
#: bounded in training)
COMFORT_EPISODES = (1, 2, 4, 6)
#: the commanded comfort step: the chair's jerk is bounded on commanded steps (the motion
#: limiter's output), in both loops
JERK_EPISODES = (4,)


def training_references(design: DriveDesign, loop: int, *, n_steps: int, delay: int = 3
                        ) -> np.ndarray:
    """The episode curriculum of one loop (0 = v, 1 = w): (7, n_steps) targets [m/s or rad/s].

    Steps to 0.25, 0.5 and 1 x the loop's range (the largest step of the comfort sweep); a ramp at 0.4 of its acceleration limit up
    to 0.5 of the range; the commanded comfort step (a request of
    :data:`chairpilot.design.control.bounds.COMFORT_STEP` of the range through the runtime's motion limiter, as the
    loops receive it on the chair: acceleration and jerk limited); a step to 0.5 reversed to
    -0.3 halfway; a small step, to the smallest amplitude of
    :data:`chairpilot.design.control.comfort.COMFORT_AMPLITUDES` (where no input saturates: the loop's own
    overshoot). Every episode starts at rest and moves at sample ``delay``.
    """
    from chairpilot.design.control.comfort import COMFORT_AMPLITUDES

    from chairpilot.runtime.limits import limit_velocity, limiter_init, motion_limits

    lim = design.limits
    vmax, amax = ((lim.v_max, lim.a_max), (lim.w_max, lim.alpha_max))[loop]
    k = np.arange(n_steps)
    on = k >= delay
    t = (k - delay) * design.ts
    eps = [np.where(on, a * vmax, 0.0) for a in (0.25, 0.5, 1.0)]
    eps.append(np.clip(t * 0.4 * amax, 0.0, 0.5 * vmax))
    mlim, state = motion_limits(lim, design.geometry), limiter_init()
    cmd = np.zeros(n_steps)
    for i in range(n_steps):
        req = [0.0, 0.0]
        if i >= delay:
            req[loop] = COMFORT_STEP * vmax
        v, w, state = limit_velocity(mlim, state, req[0], req[1], design.ts)
        cmd[i] = (v, w)[loop]
    eps.append(cmd)
    rev = np.where(on, 0.5 * vmax, 0.0)
    rev[k >= n_steps // 2] = -0.3 * vmax
    eps.append(rev)
    eps.append(np.where(on, COMFORT_AMPLITUDES[0] * vmax, 0.0))
    return np.array(eps)


def _row_structure(sps: list[SampledPlant], loop: int):
    """States of the sampled chairs that reach output ``loop`` and the sparsity of that block.

    Returns (states, a_nz, b_nz, c_nz): index arrays into the full (A, B, C); a state outside
    ``states`` never influences one inside (so the reduced block is exact).
    """
    A = np.sum([np.abs(p.A) for p in sps], axis=0) > 0
    B = np.sum([np.abs(p.B) for p in sps], axis=0) > 0
    C = np.sum([np.abs(p.C) for p in sps], axis=0) > 0
    keep = set(np.flatnonzero(C[loop]).tolist())
    while True:
        more = {int(i) for s in keep for i in np.flatnonzero(A[s])} - keep
        if not more:
            break
        keep |= more
    st = np.array(sorted(keep))
    a_nz = [(r, c) for r in range(len(st)) for c in range(len(st)) if A[st[r], st[c]]]
    b_nz = [(r, c) for r in range(len(st)) for c in range(B.shape[1]) if B[st[r], c]]
    c_nz = [r for r in range(len(st)) if C[loop, st[r]]]
    return st, a_nz, b_nz, c_nz


def _structure_key(structure) -> tuple:
    """A hashable form of a :func:`_row_structure` (to key the episode functions built)."""
    st, a_nz, b_nz, c_nz = structure
    return (tuple(int(i) for i in st), tuple(a_nz), tuple(b_nz), tuple(c_nz))


def _plant_values(sp: SampledPlant, loop: int, structure) -> tuple[np.ndarray, ...]:
    st, a_nz, b_nz, c_nz = structure
    A, B, C = sp.A[np.ix_(st, st)], sp.B[st], sp.C[loop, st]
    return (np.array([A[r, c] for r, c in a_nz]), np.array([B[r, c] for r, c in b_nz]),
            np.array([C[r] for r in c_nz]))


def episode_function(design: DriveDesign, loop: int, structure, *, n_hidden: int,
                     scale: np.ndarray, n_steps: int, overshoot_weight: float,
                     feedforward: float = 0.0, overshoot_max: float | None = None,
                     integral_weight: float = 0.0, jerk_max: float | None = None,
                     plain_too: bool = False):
    """CasADi function ``(w, a, b, c, r) -> loss`` of one closed-loop episode of one loop.

    ``w = [vec(hidden); output]`` (column-major vec); ``a, b, c`` the nonzeros of the plant
    block of :func:`_row_structure`; ``r`` (n_steps) the loop's targets. Every period is the
    runtime's drive step (:func:`symbolic_drive_step`: NN increment, anti-windup hold,
    loop-output clip, feed-forward, compensator, chair-input clip) on the training
    coefficients (:meth:`NeuralTrainer.training_coeffs`) followed by the ZOH chair; the other
    loop is off (zero weights and target: its output stays exactly zero, so its measurement,
    which it alone would see, is not modelled). It equals the runtime simulation of
    :func:`episode_losses` (tested).
    ``feedforward`` is the loop's static reference feed-forward gain (``u_ff = gain * r`` added
    to the loop output before the compensator, as the runtime does; 0 = the paper's Fig. 1).
    ``loss = ts * sum(|e|_smooth + overshoot_weight * max(0, sign(r) (y - r))
    + integral_weight * |E|_smooth)`` with ``E(k) = ts * sum_{i <= k} e(i)`` the integrated
    error [m or rad] (for the omega loop the heading the chair lost against its target, which
    the path tracker sees as cross-track error; ``integral_weight`` in 1/s).
    With ``overshoot_max`` (a fraction, e.g. 0.1) the function has a second output ``excess =
    ts * sum(max(0, sign(r) (y - r) - overshoot_max |r|))``: how far the response went past
    the comfort bound on overshoot (zero when it stays within it).
    With ``jerk_max`` [m/s^3 or rad/s^3] the function takes two more inputs, ``jx`` (the
    structure's states) and ``ju`` (2): the output row of ``C A^2`` and ``C A B`` of the
    continuous chair in the sampled model's coordinates (:func:`jerk_values`), so that the
    chair's jerk is ``jx . x + ju . u`` (exact, as in
    :func:`chairpilot.design.control.evaluation.chair_jerk`, at both ends of every period); and
    it has one more output, ``jerk_excess = range x ts x sum(max(0, |jerk| / jerk_max - 1))``
    over both ends of every period: how far the chair's jerk went past ``jerk_max``, in the
    loop's units like ``excess`` (``range``: v_max or w_max). With ``jerk_max`` and
    ``plain_too``: (the function without the jerk inputs and output, the function with them).

    The episode is a chain of ``n_steps`` calls of one period's function
    (:func:`_episode_periods`) in an MX graph: CasADi's virtual machine runs it as it is; the
    training compiles the period once and the chain as calls of it (:func:`_episode_functions`).
    """
    plain, with_jerk = _episode_periods(
        design, loop, structure, n_hidden=n_hidden, scale=scale,
        overshoot_weight=overshoot_weight, feedforward=feedforward,
        overshoot_max=overshoot_max, integral_weight=integral_weight, jerk_max=jerk_max)
    E, EJ = _episode_chains(plain, with_jerk, loop, n_steps, excess=overshoot_max is not None)
    if EJ is None:
        return E
    return (E, EJ) if plain_too else EJ


def _episode_periods(design: DriveDesign, loop: int, structure, *, n_hidden: int, scale,
                     overshoot_weight: float, feedforward: float, overshoot_max: float | None,
                     integral_weight: float, jerk_max: float | None):
    """One period of :func:`episode_function`'s episode: the SX functions ``(s, w, a, b, c,
    jx, ju, r_k) -> s(k+1)`` without the jerk terms (the jerk excess passed on unchanged) and
    with them (None without ``jerk_max``). ``s = [x; e1; e2; u; u_chair; xk; loss, excess,
    integrated error, jerk excess]``: the chair's states of the structure, the drive state
    (:class:`SymbolicDriveState`), the sums; zero at rest."""
    import casadi as ca

    j = loop
    st, a_nz, b_nz, c_nz = structure
    ns = len(st)
    delta = 1e-3 * (design.limits.v_max, design.limits.w_max)[j]  # smoothing of |e| at zero
    coeffs = _episode_coeffs(design, j, n_hidden=n_hidden, scale=scale, feedforward=feedforward)

    w = ca.SX.sym("w", 4 * n_hidden)
    weights = [(ca.SX.zeros(h, 3), ca.SX.zeros(h, 1)) for h in HIDDEN_SIZES]
    weights[j] = (ca.reshape(w[:3 * n_hidden], n_hidden, 3), w[3 * n_hidden:])
    av, bv, cv = (ca.SX.sym(n, len(nz)) for n, nz in (("a", a_nz), ("b", b_nz), ("c", c_nz)))
    jxv, juv = ca.SX.sym("jx", ns), ca.SX.sym("ju", 2)
    rng = (design.limits.v_max, design.limits.w_max)[j]

    def step(r, xp, drive, acc):
        """One period: the drive step, the loss terms, the chair (lists of SX scalars)."""
        total, excess, integ, jerk_excess = acc
        y = sum(cv[m] * xp[q] for m, q in enumerate(c_nz))
        tg, meas = ca.SX.zeros(2, 1), ca.SX.zeros(2, 1)
        tg[j], meas[j] = r, y
        u_chair, drive = symbolic_drive_step(coeffs, drive, tg, meas, weights=weights)
        e = drive.e1[j]
        over = ca.fmax(0.0, ca.sign(r) * (y - r))
        total = total + (ca.sqrt(e * e + delta ** 2) - delta + overshoot_weight * over) * design.ts
        if integral_weight:
            integ = integ + e * design.ts
            total = total + integral_weight * (ca.sqrt(integ * integ + (delta * design.ts) ** 2)
                                               - delta * design.ts) * design.ts
        if overshoot_max is not None:
            excess = excess + ca.fmax(0.0, over - overshoot_max * ca.fabs(r)) * design.ts
        xn = [ca.SX(0.0)] * ns
        for m, (row, col) in enumerate(a_nz):
            xn[row] = xn[row] + av[m] * xp[col]
        for m, (row, col) in enumerate(b_nz):
            xn[row] = xn[row] + bv[m] * u_chair[col]
        if jerk_max is not None:
            held = juv[0] * u_chair[0] + juv[1] * u_chair[1]
            for xs in (xp, xn):  # the jerk at both ends of the period (the input held)
                jerk = held + sum(jxv[q] * xs[q] for q in range(ns))
                jerk_excess = jerk_excess + rng * design.ts * ca.fmax(
                    0.0, ca.fabs(jerk) / jerk_max - 1.0)
        return xn, drive, [total, excess, integ, jerk_excess]

    nk = coeffs.comp_A.shape[0]
    r_s, x_s, acc_s = ca.SX.sym("r_k"), ca.SX.sym("x", ns), ca.SX.sym("acc", 4)
    d_s = SymbolicDriveState(ca.SX.sym("e1", 2), ca.SX.sym("e2", 2), ca.SX.sym("u", 2),
                             ca.SX.sym("uc", 2), ca.SX.sym("xk", nk))
    xn_s, dn_s, accn_s = step(r_s, [x_s[q] for q in range(ns)], d_s,
                              [acc_s[m] for m in range(4)])
    s_s, s_n = ca.vertcat(x_s, *d_s, acc_s), ca.vertcat(*xn_s, *dn_s, *accn_s)
    ins = [s_s, w, av, bv, cv, jxv, juv, r_s]
    name = f"period_{LOOPS[j]}"
    plain = ca.Function(name, ins, [ca.vertcat(s_n[:-1], s_s[-1])])  # the jerk terms pruned
    return plain, (None if jerk_max is None else ca.Function(f"{name}_jerk", ins, [s_n]))


def _episode_chain(period, n_steps: int, *, name: str, excess: bool, jerk: bool = False):
    """The episode from rest: ``period`` (:func:`_episode_periods`, or its compiled form)
    called ``n_steps`` times in an MX graph, ``(w, a, b, c, r[, jx, ju]) -> (loss[, excess][,
    jerk_excess])`` (:func:`episode_function`)."""
    import casadi as ca

    s0, w, av, bv, cv, jxv, juv, _ = period.mx_in()
    R = ca.MX.sym("r", n_steps)
    jx, ju = (jxv, juv) if jerk else (ca.MX.zeros(jxv.shape), ca.MX.zeros(juv.shape))
    s = ca.MX.zeros(s0.shape)
    for i in range(n_steps):
        s = period(s, w, av, bv, cv, jx, ju, R[i])
    ins, names = [w, av, bv, cv, R], ["w", "a", "b", "c", "r"]
    outs, onames = [s[-4]], ["loss"]
    if excess:
        outs, onames = outs + [s[-3]], onames + ["excess"]
    if jerk:
        ins, names = ins + [jxv, juv], names + ["jx", "ju"]
        outs, onames = outs + [s[-1]], onames + ["jerk_excess"]
    return ca.Function(name, ins, outs, names, onames)


def _episode_chains(plain, with_jerk, loop: int, n_steps: int, *, excess: bool):
    """The loop's episode without and with the jerk terms (None without ``with_jerk``): the
    chains of :func:`_episode_chain` over the two periods of :func:`_episode_periods`."""
    name = f"episode_{LOOPS[loop]}"
    E = _episode_chain(plain, n_steps, name=name, excess=excess)
    if with_jerk is None:
        return E, None
    return E, _episode_chain(with_jerk, n_steps, name=f"{name}_jerk", excess=excess, jerk=True)


def _episode_adjoint(E):
    """``E`` (:func:`episode_function`: ``(w, a, b, c, r[, jx, ju]) -> (loss, excess[,
    jerk_excess])``) with the gradient of a weighted sum of its outputs: ``(..., one weight
    per output) -> (the outputs, d(weighted sum)/dw)``, one reverse sweep of the episode."""
    import casadi as ca

    mx = E.mx_in()
    outs = E(*mx)
    seeds = [ca.MX.sym(f"weight_{E.name_out(i)}") for i in range(E.n_out())]
    total = sum(s * o for s, o in zip(seeds, outs))
    return ca.Function(f"{E.name()}_adjoint", [*mx, *seeds], [*outs, ca.gradient(total, mx[0])])


class _Episodes(NamedTuple):
    """One loop's episode functions as the training evaluates them (:func:`_episode_functions`).

    ``value``: (w, a, b, c, r) -> (loss, excess); ``adjoint``: (w, a, b, c, r, wl, we) ->
    (loss, excess, d(wl loss + we excess)/dw); ``jerk``: (w, a, b, c, r, jx, ju) -> (loss,
    excess, jerk_excess); ``jerk_adjoint``: (w, a, b, c, r, jx, ju, wl, we, wj) -> (loss,
    excess, jerk_excess, d(wl loss + we excess + wj jerk_excess)/dw) (:func:`_episode_adjoint`);
    ``compiled``: C (True) or CasADi's virtual machine.
    """

    value: Any
    adjoint: Any
    jerk: Any
    jerk_adjoint: Any
    compiled: bool


def _episode_functions(design: DriveDesign, loop: int, structure, *, n_steps: int,
                       compile_config: CompileConfig = COMPILE, expand: bool = False,
                       **period) -> _Episodes:
    """:func:`episode_function`'s episodes (with ``jerk_max``) and their adjoint, compiled when
    a compiler is there (:func:`chairpilot.design.control.compiled.compiled_functions`: the
    period and its reverse sweep optimised, the chains of calls of them not), else as they
    are, for CasADi's virtual machine: the same arithmetic, to the bit (tested; expanding the
    chains into SX would make the machine faster but changes the rounding of a few gradient
    entries). ``expand``: the virtual machine's functions expanded into SX (faster on the
    machine, another rounding than the compiled ones: for a training that is never compiled).
    ``period``: the keywords of :func:`_episode_periods`."""
    plain, with_jerk = _episode_periods(design, loop, structure, **period)
    excess = period["overshoot_max"] is not None

    def build(p, pj) -> tuple:
        E, EJ = _episode_chains(p, pj, loop, n_steps, excess=excess)
        return E, _episode_adjoint(E), EJ, _episode_adjoint(EJ)

    kernels = [plain, plain.reverse(1), with_jerk, with_jerk.reverse(1)]
    loaded = compiled_functions(f"period_{LOOPS[loop]}", kernels=kernels, config=compile_config)
    if loaded is not None:  # the chains are built on the compiled periods, then compiled
        chains = build(loaded[plain.name()], loaded[with_jerk.name()])
        done = compiled_functions(f"episode_{LOOPS[loop]}", kernels=kernels, calls=chains,
                                  config=compile_config)
        if done is not None:
            E, A, EJ, EJA = (done[f.name()] for f in chains)
            return _Episodes(E, A, EJ, EJA, True)
    E, A, EJ, EJA = build(plain, with_jerk)
    if expand:
        E, A, EJ, EJA = E.expand(), A.expand(), EJ.expand(), EJA.expand()
    return _Episodes(E, A, EJ, EJA, False)


def jerk_values(plant, loop: int, structure) -> tuple[np.ndarray, np.ndarray]:
    """The ``jx``, ``ju`` inputs of :func:`episode_function` for one continuous chair: the
    output ``loop``'s row of ``C A^2`` on the structure's states and of ``C A B`` (2), in the
    coordinates of the sampled model (:class:`chairpilot.simulation.plant.SampledPlant`).

    Raises
    ------
    ValueError
        if the jerk depends on a state outside the structure (it cannot for a chair whose
        sampled and continuous models share their sparsity).
    """
    from chairpilot.design.control.evaluation import jerk_maps

    jx_all, ju_all = jerk_maps([plant])
    jx = jx_all[0, loop]
    st = structure[0]
    if np.any(np.delete(jx, st) != 0.0):
        raise ValueError("the chair's jerk depends on a state outside the loop's structure")
    return np.asarray(jx[st], float), np.asarray(ju_all[0, loop], float)


def _episode_coeffs(design: DriveDesign, loop: int, *, n_hidden: int, scale,
                    feedforward: float = 0.0) -> DriveCoeffs:
    """The training coefficients of one loop's episode: ``loop``'s input scale and
    feed-forward gain, the other loop off (zero weights, no feed-forward)."""
    hidden = [np.zeros((h, 3)) for h in HIDDEN_SIZES]
    output = [np.zeros(h) for h in HIDDEN_SIZES]
    if n_hidden != HIDDEN_SIZES[loop]:
        hidden[loop], output[loop] = np.zeros((n_hidden, 3)), np.zeros(n_hidden)
    scales = {"v": np.ones(3), "w": np.ones(3)}
    scales[LOOPS[loop]] = np.asarray(scale, float)
    ff = np.zeros(2)
    ff[loop] = feedforward
    return NeuralTrainer.training_coeffs(design, hidden, output, scales, feedforward=ff)


def episode_losses(design: DriveDesign, coeffs: DriveCoeffs, plant: SampledPlant, loop: int,
                   r: np.ndarray, *, overshoot_weight: float,
                   integral_weight: float = 0.0) -> np.ndarray:
    """The episode loss of :func:`episode_function` computed by the runtime simulation.

    Parameters
    ----------
    design : DriveDesign
    coeffs : DriveCoeffs
        the drive level (e.g. :meth:`NeuralTrainer.training_coeffs`).
    plant : SampledPlant
        a stack of N chairs, or one.
    loop : int
        the episode's loop (0 = v, 1 = w); the other loop's target is zero.
    r : ndarray, (n_steps,)
        the loop's targets [m/s or rad/s].
    overshoot_weight, integral_weight : float
        the weights of :func:`episode_function`.

    Returns
    -------
    ndarray, (N,) or ()
        the loss of :func:`episode_function` per chair.
    """
    delta = 1e-3 * (design.limits.v_max, design.limits.w_max)[loop]
    targets = np.zeros((len(r), 2))
    targets[:, loop] = r
    y = simulate_drive(DriveLoop(coeffs, plant), targets, learn=False).measured[..., loop]
    rr = np.reshape(r, (-1,) + (1,) * (y.ndim - 1))
    e = rr - y
    terms = np.sqrt(e * e + delta ** 2) - delta + overshoot_weight * np.maximum(
        0.0, np.sign(rr) * (y - rr))
    if integral_weight:
        integ = np.cumsum(e, axis=0) * design.ts
        d2 = delta * design.ts
        terms = terms + integral_weight * (np.sqrt(integ * integ + d2 ** 2) - d2)
    return np.sum(terms, axis=0) * design.ts


def loop_feedforward(design: DriveDesign, loop: int) -> float:
    """The design's static reference feed-forward gain of ``loop`` (0 when it has none)."""
    return 0.0 if design.feedforward is None else float(design.feedforward[loop])


def other_ki_reference(design: DriveDesign, loop: int) -> float:
    """The root-locus PI's integral gain of ``loop`` (the scale of the integral constraint)."""
    from chairpilot.design.control.pid import root_locus_pid

    f = (design.discrete_v, design.discrete_w)[loop]
    return float(root_locus_pid(f.b, f.a, design.ts).ki)


def hf_gain_bound(design: DriveDesign, loop: int, *, factor: float) -> float:
    """``factor`` x the Nyquist-frequency gain C(-1) of the loop's root-locus PI (the robust PID's
    noise bound, :func:`chairpilot.design.control.pid.robust_pid`)."""
    from chairpilot.design.control.pid import root_locus_pid

    f = (design.discrete_v, design.discrete_w)[loop]
    rl = root_locus_pid(f.b, f.a, design.ts)
    return float(factor * (rl.kp + rl.ki * design.ts / 2.0 + 2.0 * rl.kd / design.ts))


def local_hf_gain(hidden, output, scale) -> float:
    """Upper bound of the Nyquist-frequency gain of every local linearisation of a network.

    Local linearisation at x: ``K(x) = sum_i o_i tanh'(z_i) H_i * scale`` with tanh' in (0, 1];
    at z = -1 the incremental controller's gain is ``K_0 + K_1 / 2 + 2 K_2``, so
    ``|C(-1)| <= sum_i |o_i H_i . (scale * [1, 1/2, 2])|``.
    """
    v = np.asarray(scale, float) * np.array([1.0, 0.5, 2.0])
    return float(np.sum(np.abs(np.asarray(output) * (np.asarray(hidden) @ v))))


# --------------------------------------------------------------------------- configuration

def _coerce(record: Any) -> None:
    """Each field of the frozen ``record`` as its declared type (the keywords may be given as
    ints, lists, numpy scalars)."""
    for f in fields(record):
        convert = _CONVERTERS.get(str(f.type))
        if convert is not None:
            object.__setattr__(record, f.name, convert(getattr(record, f.name)))


_CONVERTERS: dict[str, Callable[[Any], Any]] = {
    "int": int, "float": float, "bool": bool,
    "tuple[float, ...]": lambda v: tuple(float(x) for x in v)}


@dataclass(frozen=True)
class _SharedConfig:
    """The fields both trainers have (see :class:`EpisodeConfig` and :class:`OnlineConfig`)."""

    seed: int = 0
    learning_rate: float = 0.015
    input_gain: tuple[float, ...] = (1.0, 1.0, 1.0)
    init_std: float = 0.1
    weight_bound_factor: float = 3.0
    max_radius: float = 0.9995
    progress: bool = True

    def __post_init__(self) -> None:
        _coerce(self)
        if not (0.0 < self.learning_rate <= 1.0):
            raise TrainingError(f"learning_rate {self.learning_rate!r} must be in (0, 1]")
        if len(self.input_gain) != 3 or min(self.input_gain) <= 0:
            raise TrainingError(f"input_gain {self.input_gain!r} must be three positive numbers")
        if self.init_std <= 0:
            raise TrainingError(f"init_std {self.init_std!r} must be positive")


@dataclass(frozen=True)
class EpisodeConfig(_SharedConfig):
    """The episode trainer's settings (:class:`EpisodeTrainer`), validated.

    Parameters
    ----------
    seed : int
        seed of the initial weights (and of the restarts).
    learning_rate : float
        alpha of the on-chair online rule written to the artefact (the paper's 0.015; the
        episode method itself has no learning rate).
    input_gain : 3 floats
        per-input gain g; the loop's ``input_scale = g / range`` (module docstring).
    init_std : float
        standard deviation of the initial weights (Step 1).
    weight_bound_factor : float
        the exported ``weight_bound`` (norm bound of each loop's weights, SAFETY S7) is this
        factor times the larger trained weight norm.
    max_radius : float
        the guard's bound on the sampled closed loop's spectral radius.
    ms_max : float
        bound of the sensitivity peak of the linearised loops on the training plants.
    ms_headroom : float
        the optimiser bounds the sensitivity peak at ``ms_max x (1 - ms_headroom)`` on the
        training plants, so that it holds at ``ms_max`` on the gate's family plants, which
        the network was not trained on (docs/design-notes.md).
    hf_factor : float
        noise-gain bound: this factor times the root-locus PI's Nyquist-frequency gain.
    n_train_corners, n_train_samples, plant_seed
        training plants (besides the nominal chair), drawn with ``plant_seed``.
    episode_s : float
        length of each training episode [s].
    overshoot_weight, nominal_weight
        extra weight of errors past the target; weight of the nominal chair's episodes.
    integral_weight : (float, float)
        weight [1/s] of the integrated-error term of the v and omega loops' episode loss. The
        v loop's (the distance the chair lost along its path) is 1 as the omega loop's:
        without it the network met the nominal chair's steps with a fast start and weak
        integral action, and on a family plant whose gain is 20 % below nominal removed the
        feed-forward's error in seconds (measured, ts 10 ms chair: step IAE 1.94 x the
        reference PID's on that training plant, bound 1.5, on all four seeded starts; with
        the term 1.24 and 1.19 on the first two accepted, 21 s of CPU instead of 51 s; the
        light research chair 1.75 -> 1.35).
    max_iter, plateau_iter, plateau_tol
        iteration limit and convergence test of the feasible-path L-BFGS.
    barrier : float
        weight of the log barrier on the constraints.
    n_restarts : int
        retrainings from new seeded starts when a loop fails the guard (at most
        ``1 + n_restarts`` starts per loop).
    min_attempts : int
        seeded starts tried per loop even when the first passes the guard; the accepted one
        with the lowest objective is kept (the loss has local minima: docs/design-notes.md),
        unless one is clearly good first (``good_ratio``).
    iae_ratio_max : float
        a start is refused when its loop's step or ramp IAE (the evaluation's 0.5-range step
        and ramp, the loop alone) exceeds this times the reference PID's, on the nominal chair
        or on any training plant (the reference: the PID pair of the design
        (:meth:`EpisodeTrainer.use_reference`), else the root-locus PI).
    good_ratio : (float, float)
        an accepted start whose IAE ratios to the reference PID are at most these (nominal
        chair, every training plant) ends the loop's search at once; (0, 0), the default: off.
        Measured with (1.0, 1.5): the paper's chair's neural training 58.9 -> 31.6 s CPU with
        the same networks (its v loop's three starts were within 1.3 % in objective), but on
        the LUCI chair it kept a first omega start that the gate then refused (Ms 1.914 at an
        operating point on the family, > 1.854), where the best of three was accepted.
        Measured again with this the only change (no other setting moved): paper's chair
        design + train 96.6 -> 85.2 s CPU (neural training 41.5 -> 29.6 s, the same
        networks), LUCI refused in the same way (Ms 1.914): the early end is the cause.
    n_freq : int
        frequencies of the sensitivity constraint grid.
    ms_error_range : float
        the constant errors at which the sensitivity peak is bounded too, as a fraction of
        the loop's range (:meth:`EpisodeTrainer.operating_errors`).
    integral_time_max : float
        the zero-error linearisation's integral time kp / ki at most this [s].
    feedforward : bool
        train the episodes with the design's static reference feed-forward (as the runtime).
    comfort, comfort_weight, comfort_rounds, comfort_margin
        the v loop's overshoot term (module docstring): on/off, its weight, the heavier
        retries when the exact comfort check fails, and the fraction of the bound aimed at.
    operating_rounds, n_operating_points, met_tolerance
        the retraining rounds at the operating points met in the nonlinear runs, how many of
        the worst are added per round, and the tolerance on the peak there (module docstring).
    reference_weights : bool
        each plant's episodes weighted by 1 / the reference PID's loss on them (the same
        episode run with the PID, :func:`episode_losses`) instead of 1 / the episode's
        amplitude: the objective is then the network's loss relative to the PID's, plant by
        plant, as the restart test (``iae_ratio_max``) judges it. Measured on the light
        research chair's v loop: the first two starts accepted at 1.32 and 1.35 x the PID's
        IAE at most, 11.9 s of CPU (24.6 s by amplitude, 1.51 on its first start).
    iae_rounds : int
        when a start misses ``iae_ratio_max`` only, it is optimised again from where it
        stopped with the plants where it missed weighted 4 x heavier, at most this many
        times, before the next seeded start.
    max_iter_rounds : int
        a round the optimiser ended at ``max_iter`` (still descending) is continued from
        where it stopped, with the same weights, at most this many times per start, instead
        of refusing the start as not converged (docs/design-notes.md: the light research
        chair's best omega start).
    progress : bool
        show a progress bar on stderr.
    compiled : CompileConfig
        how the episode functions are compiled to C (without a compiler, or with
        ``CompileConfig(enabled=False)``, CasADi's virtual machine runs them: the same
        arithmetic, to the bit, slower; :mod:`chairpilot.design.control.compiled`).

    Raises
    ------
    TrainingError
        naming the first value out of its range.
    """

    ms_max: float = MS_MAX
    ms_headroom: float = 0.03
    hf_factor: float = 3.0
    n_train_corners: int = 8
    n_train_samples: int = 2
    plant_seed: int = 1001
    episode_s: float = 5.0
    overshoot_weight: float = 1.0
    nominal_weight: float = 3.0
    integral_weight: tuple[float, ...] = (1.0, 1.0)
    max_iter: int = 300
    plateau_iter: int = 25
    plateau_tol: float = 1e-3
    barrier: float = 1e-3
    n_restarts: int = 3
    min_attempts: int = 3
    iae_ratio_max: float = 1.5
    good_ratio: tuple[float, ...] = (0.0, 0.0)
    n_freq: int = 60
    ms_error_range: float = NN_ERROR_RANGE
    integral_time_max: float = INTEGRAL_TIME_MAX_S
    feedforward: bool = True
    comfort: bool = True
    comfort_weight: float = 40.0
    comfort_rounds: int = 2
    comfort_margin: float = 0.9
    operating_rounds: int = 2
    n_operating_points: int = 12
    met_tolerance: float = 0.0
    reference_weights: bool = True
    iae_rounds: int = 2
    max_iter_rounds: int = 1
    compiled: CompileConfig = COMPILE

    def __post_init__(self) -> None:
        super().__post_init__()
        if not isinstance(self.compiled, CompileConfig):
            raise TrainingError(f"compiled {self.compiled!r} must be a CompileConfig")
        if self.max_iter_rounds < 0 or self.iae_rounds < 0:
            raise TrainingError(f"max_iter_rounds {self.max_iter_rounds!r} and iae_rounds "
                                f"{self.iae_rounds!r} must be >= 0")
        if not self.ms_max > 1.0 or self.hf_factor <= 0 or self.episode_s <= 0:
            raise TrainingError(f"ms_max {self.ms_max!r} must be > 1, hf_factor and episode_s "
                                "positive")
        if not 0.0 <= self.ms_headroom < 0.5:
            raise TrainingError(f"ms_headroom {self.ms_headroom!r} must be in [0, 0.5)")
        if len(self.integral_weight) != 2 or min(self.integral_weight) < 0 \
                or self.operating_rounds < 0 or self.n_operating_points < 1 \
                or self.met_tolerance < 0:
            raise TrainingError("integral_weight must be two weights >= 0, operating_rounds "
                                ">= 0, n_operating_points >= 1 and met_tolerance >= 0")
        if not (0.0 < self.comfort_margin <= 1.0) or self.comfort_weight < 0 \
                or self.comfort_rounds < 0 or self.integral_time_max <= 0 \
                or self.ms_error_range < 0:
            raise TrainingError("comfort_margin must be in (0, 1], comfort_weight, "
                                "comfort_rounds and ms_error_range >= 0, and "
                                "integral_time_max > 0")
        if not self.iae_ratio_max > 0 or len(self.good_ratio) != 2 \
                or min(self.good_ratio) < 0:
            raise TrainingError(f"iae_ratio_max {self.iae_ratio_max!r} must be > 0 and "
                                f"good_ratio {self.good_ratio!r} two numbers >= 0")
        if min(self.n_train_corners, self.n_train_samples, self.n_restarts) < 0 \
                or self.max_iter < 1 or self.nominal_weight < 0 or self.overshoot_weight < 0:
            raise TrainingError("n_train_corners, n_train_samples, n_restarts, nominal_weight and "
                                "overshoot_weight must be >= 0 and max_iter >= 1")


@dataclass(frozen=True)
class OnlineConfig(_SharedConfig):
    """The online trainer's settings (:class:`OnlineTrainer`), validated.

    Parameters
    ----------
    seed : int
        seed of the initial weights and of the excitation.
    learning_rate : float
        alpha of the update rule (the paper's 0.015).
    input_gain : 3 floats
        per-input gain g; the loop's ``input_scale = g / range`` (module docstring).
    init_std : float
        standard deviation of the initial weights (Step 1).
    weight_bound_factor : float
        the exported ``weight_bound`` (norm bound of each loop's weights, SAFETY S7) is this
        factor times the larger trained weight norm.
    epoch_s : float
        length of one excitation epoch [s].
    max_epochs, tol, patience, min_rate_fraction
        convergence test of Step 4: the closed-loop cost changes by at most ``tol``
        (relative) over ``patience`` epochs, at a learning rate of at least
        ``min_rate_fraction`` of its start; at most ``max_epochs`` epochs.
    gradient : {"closed_loop", "paper"}
        sensitivity used in Step 3 (module docstring).
    rho : float
        weight of the increment penalty in E (closed_loop only) [1/input unit^2 * unit^2].
    nlms_eps : float
        regularisation of the NLMS normalisation.
    decay : float
        learning-rate factor per epoch.
    batch : int
        number of nominal chairs driven in parallel by independent excitations; their online
        updates are averaged every period (mini-batch; 1 = the paper's single chair).
    max_radius, max_ms, n_check_corners
        stability guard of Step 4: an epoch is kept only if, for the networks' linearisation
        on the nominal chair and ``n_check_corners`` seeded family corners, the closed-loop
        spectral radius stays below ``max_radius`` and each loop's sensitivity peak below
        ``max_ms`` (or the violation decreases); otherwise it is discarded and the rate
        halved. Convergence also needs the final weights to pass it. ``max_ms`` is off by
        default (docs/design-notes.md); the sensitivity peaks are reported by the evaluation.
    progress : bool
        show a progress bar on stderr.

    Raises
    ------
    TrainingError
        naming the first value out of its range.
    """

    epoch_s: float = 40.0
    max_epochs: int = 30
    tol: float = 0.005
    patience: int = 5
    min_rate_fraction: float = 0.1
    gradient: str = "closed_loop"
    rho: float = 3.0
    nlms_eps: float = 1e-3
    decay: float = 0.85
    batch: int = 8
    max_ms: float = float("inf")
    n_check_corners: int = 8

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.gradient not in ("closed_loop", "paper"):
            raise TrainingError(f"gradient {self.gradient!r} is unknown (closed_loop or paper)")
        if self.max_epochs < 1 or self.epoch_s <= 0 or self.batch < 1:
            raise TrainingError("max_epochs, epoch_s and batch must be positive")
        if self.patience < 1 or self.tol < 0:
            raise TrainingError("tol must be >= 0 and patience >= 1")


# --------------------------------------------------------------------------- the trainers

def training_coeffs(design: DriveDesign, hidden, output, scales, *,
                    feedforward=(0.0, 0.0)) -> DriveCoeffs:
    """Runtime coefficients for training: no own learning, no fallback (no PID yet).

    ``feedforward``: the static reference feed-forward gains the episodes run with (the
    episode method uses the design's, as the runtime runs the chair: the comfort bounds are
    about the response the passenger gets; trained with it, a loop learns to leave the work
    to it and drops its integral action, which the integral-time floor of
    :mod:`chairpilot.design.control.bounds` prevents).
    """
    k, lim = design.compensator, design.limits
    z2 = np.zeros(2)
    return DriveCoeffs(
        controller="nn", adapt=False, ts=design.ts, u_max=np.array(lim.u_max), kp=z2,
        ki=z2, kd=z2, jacobian=np.array([design.jacobian_v, design.jacobian_w]),
        hidden=tuple(hidden), output=tuple(output),
        input_scale=(scales["v"], scales["w"]), learning_rate=0.0, weight_bound=1e300,
        comp_A=np.asarray(k.A), comp_B=np.asarray(k.B), comp_C=np.asarray(k.C),
        comp_D=np.asarray(k.D), comp_sign=compensator_dc_sign(k.A, k.B, k.C, k.D),
        feedforward=np.asarray(feedforward, dtype=float),
        growth_steps=2**62)


class _Trainer:
    """What both trainers share: the inputs' scaling, Step 1's weights, the runtime
    coefficients for training, and the artefact's ``nn`` section and training provenance.

    Attributes (after ``fit``)
    --------------------------
    weights_ : dict
        ``{"v": (hidden, output), "w": (hidden, output)}``
    input_scale_ : dict
        ``{"v": (3,), "w": (3,)}``
    history_ : list of dict
        per iteration record (episode: per loop and start; online: per epoch).
    converged_ : bool
    epochs_ : int
    time_s_, cpu_s_ : float
        wall-clock and CPU training time [s].
    status_ : str
        one-line convergence status.
    design_ : DriveDesign
        the design trained.
    """

    method: str = ""
    training_coeffs = staticmethod(training_coeffs)
    # the results of fit (declared for the readers of a fitted trainer)
    weights_: dict
    input_scale_: dict
    history_: list
    converged_: bool
    epochs_: int
    time_s_: float
    cpu_s_: float
    status_: str
    design_: DriveDesign

    def __init__(self, config: _SharedConfig):
        self.config = config
        self.reference_pid_: dict | None = None

    def use_reference(self, pid: dict | None) -> "_Trainer":
        """Compare the trained loops with this PID pair (``{"v": {"kp", "ki", "kd"}, "w":
        {...}}``, e.g. the artefact's ``pid`` section, its ``method`` naming it); None: the
        root-locus PI. The episode method refuses a start whose loop is much worse than it
        (``iae_ratio_max``); the online method does not use it."""
        self.reference_pid_ = None if pid is None else {
            "name": str(pid.get("method", "pid")),
            **{k: {g: float(pid[k][g]) for g in ("kp", "ki", "kd")} for k in LOOPS}}
        return self

    @property
    def seed(self) -> int:
        """The seed of the configuration."""
        return self.config.seed

    def fit(self, design) -> "_Trainer":
        raise NotImplementedError

    def input_scales(self, design: DriveDesign) -> dict[str, np.ndarray]:
        """``input_scale`` per loop: ``input_gain / range`` (range = v_max or w_max)."""
        g = np.array(self.config.input_gain)
        lim = design.limits
        return {"v": g / lim.v_max, "w": g / lim.w_max}

    def initial_weights(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Step 1: small seeded random weights."""
        rng = np.random.default_rng(self.config.seed)
        hidden = [rng.normal(0.0, self.config.init_std, (h, 3)) for h in HIDDEN_SIZES]
        output = [rng.normal(0.0, self.config.init_std, h) for h in HIDDEN_SIZES]
        return hidden, output

    def to_artefact(self) -> dict:
        """The ``nn`` section of the design artefact (docs/architecture.md)."""
        if not hasattr(self, "weights_"):
            raise TrainingError("NeuralTrainer.to_artefact() called before fit()")
        norms = [_norm(*self.weights_[k]) for k in ("v", "w")]
        bound = float(np.ceil(self.config.weight_bound_factor * max(norms) * 100.0) / 100.0)
        out = {"learning_rate": self.config.learning_rate, "weight_bound": bound,
               "structure": {"v": [3, HIDDEN_SIZES[0], 1], "w": [3, HIDDEN_SIZES[1], 1]},
               "inputs": "input_scale * [e(k)-e(k-1), e(k), e(k)-2e(k-1)+e(k-2)]",
               "activation": {"hidden": "tanh", "output": "linear", "output_is": "increment"},
               "input_gain": list(self.config.input_gain), "training_method": self.method,
               "online_rule": "paper: dw = alpha e(k) J du(k-1)/dw"}
        out.update(self._artefact_method())
        for k in ("v", "w"):
            h, o = self.weights_[k]
            out[k] = {"hidden": np.asarray(h).tolist(), "output": np.asarray(o).tolist(),
                      "input_scale": np.asarray(self.input_scale_[k]).tolist()}
        return out

    def provenance(self) -> dict:
        """``provenance.training``: seed, method, iterations/epochs, CPU and wall time,
        convergence, and the per-loop (episode) or per-epoch (online) history."""
        common = {"seed": self.config.seed, "method": self.method, "epochs": self.epochs_,
                  "time_s": round(self.time_s_, 3),
                  "cpu_s": round(getattr(self, "cpu_s_", float("nan")), 3),
                  "converged": bool(self.converged_), "status": getattr(self, "status_", ""),
                  "learning_rate": self.config.learning_rate}
        return {**common, **self._provenance_method()}

    def _artefact_method(self) -> dict:
        """The method's own keys of the ``nn`` section."""
        return {}

    def _provenance_method(self) -> dict:
        """The method's own keys of ``provenance.training``."""
        return {}


class OnlineTrainer(_Trainer):
    """The online method (module docstring) with an :class:`OnlineConfig`.

    Attributes (after :meth:`fit`), besides those of every trainer: ``costs_`` (the
    closed-loop cost before training and after each epoch).

    Example
    -------
    >>> tr = OnlineTrainer(OnlineConfig(seed=0, gradient="paper")).fit(design)  # doctest: +SKIP
    """

    method = "online"
    config: OnlineConfig
    costs_: list[float]

    def __init__(self, config: OnlineConfig | None = None):
        super().__init__(OnlineConfig() if config is None else config)

    def fit(self, design) -> "OnlineTrainer":
        """Train both controllers (Steps 1-4) on the nominal chair of ``design``."""
        return self._fit(as_design(design))

    def _artefact_method(self) -> dict:
        return {"training_gradient": self.config.gradient}

    def _provenance_method(self) -> dict:
        c = self.config
        last = self.history_[-1] if self.history_ else {}
        return {"epoch_s": c.epoch_s,
                "criterion": f"closed-loop cost (sum of IAE / step over the four "
                             f"evaluation tests, nominal chair, frozen weights) changes by "
                             f"<= {c.tol:.2%} over {c.patience} epochs, at a learning "
                             f"rate >= {c.min_rate_fraction:g} x its start; at most "
                             f"{c.max_epochs} epochs",
                "cost_start": self.costs_[0], "cost_end": self.costs_[-1],
                "final_weight_change": last.get("weight_change"),
                "gradient": c.gradient, "rho": c.rho, "decay": c.decay,
                "history": [{k: round(v, 6) for k, v in h.items()} for h in self.history_]}

    # ------------------------------------------------------------------ the online method
    def _check_plants(self, design: DriveDesign):
        """Nominal chair and a seeded subset of family corners for the stability guard:
        their sampled models and the frequency responses of the compensated channels."""
        from chairpilot.design.control.frequency import channel_responses

        plants = family_plants(design_family(design), n_corners=self.config.n_check_corners,
                               n_samples=0, seed=self.config.seed, include_nominal=True)
        w = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 120)
        return ([SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max)
                 for p in plants], w, channel_responses(design, plants, w))

    def _violation(self, design: DriveDesign, check, hidden, output, scales) -> tuple:
        """(violation, radius, ms) of the NN linearisation over the check plants.

        violation = max(radius - max_radius, 0) + max(ms - max_ms, 0); 0 means the guard passes.
        """
        from chairpilot.design.control.evaluation import nn_equivalent_gains, spectral_radii
        from chairpilot.design.control.frequency import pid_basis

        sps, w, P = check
        gains = (nn_equivalent_gains(hidden[0], output[0], scales["v"], design.ts),
                 nn_equivalent_gains(hidden[1], output[1], scales["w"], design.ts))
        radius = float(np.max(spectral_radii(sps, design, gains)))
        basis = pid_basis(w, design.ts)
        ms = 0.0
        for j in range(2):
            C = basis @ np.array([gains[j]["kp"], gains[j]["ki"], gains[j]["kd"]])
            ms = max(ms, float(np.max(1.0 / np.abs(1.0 + P[:, j] * C[None, :]))))
        if radius >= 1.0:
            ms = max(ms, 1e3)  # the sensitivity peak means nothing for an unstable loop
        viol = max(radius - self.config.max_radius, 0.0) + max(ms - self.config.max_ms, 0.0)
        return viol, radius, ms

    def run_epoch(self, design: DriveDesign, plant: SampledPlant, hidden, output, scales,
                  targets: np.ndarray, funcs, *, learn: bool = True,
                  rate: float | None = None):
        """One closed-loop run; returns (hidden, output, iae (2,), outputs).

        ``targets`` is (n, 2) for one chair, or (n, B, 2) for B chairs driven in parallel (a
        stack of B plants in ``plant``) with SHARED weights: each period the B updates are
        averaged (a mini-batch of the online rule, less noisy at the same wall-clock cost).
        """
        single = targets.ndim == 2
        tgs = targets[:, None, :] if single else targets
        B = tgs.shape[1]
        hidden = [np.array(h, float) for h in hidden]
        output = [np.array(o, float) for o in output]
        coeffs = self.training_coeffs(design, hidden, output, scales)
        jac = coeffs.jacobian
        alpha = self.config.learning_rate if rate is None else float(rate)
        if plant.n_plants not in (None, B) or (plant.n_plants is None and B != 1):
            raise ValueError("plant stack and targets disagree on the batch size")
        loop = DriveLoop(coeffs, plant)
        ls = drive_loop_init(loop, (B,))
        nwt = [hidden[j].size + output[j].size for j in range(2)]
        g_prev = [np.zeros((B, nwt[j])) for j in range(2)]  # total d du(k-1)/dw, 0 if held
        du_prev = np.zeros((B, 2))
        rho = self.config.rho
        sc = (scales["v"], scales["w"])
        closed = self.config.gradient == "closed_loop"
        fmap = [f.map(B) for f in funcs] if B > 1 else funcs
        filt = [(np.asarray(f.b, float), np.asarray(f.a, float))
                for f in (design.discrete_v, design.discrete_w)]
        # sensitivities through each loop's discrete decoupled plant: rows k-1, k-2, ...
        s_u = [np.zeros((len(filt[j][0]), B, nwt[j])) for j in range(2)]
        s_y = [np.zeros((len(filt[j][1]), B, nwt[j])) for j in range(2)]
        iae = np.zeros(2)
        ys = np.empty(tgs.shape)
        umax = coeffs.u_max
        for k, tgt in enumerate(tgs):
            st, y = ls.drive, ls.measured
            ys[k] = y
            e = tgt - y  # (B, 2)
            iae += np.mean(np.abs(e), axis=0) * design.ts
            grads = []
            for j in range(2):
                nh = hidden[j].shape[0]
                step = None
                if closed:
                    b, a = filt[j]
                    sy = np.zeros((B, nwt[j]))
                    for i in range(1, len(b)):
                        sy = sy + b[i] * s_u[j][i - 1]
                    for i in range(1, len(a)):
                        sy = sy - a[i] * s_y[j][i - 1]
                    s_y[j][1:] = s_y[j][:-1].copy()  # shift the history in place
                    s_y[j][0] = sy
                    if learn:  # -dE/dw of E = (e^2 + rho du(k-1)^2) / 2, normalised (NLMS)
                        G = g_prev[j]
                        num = e[:, j, None] * sy - rho * du_prev[:, j, None] * G
                        norm = self.config.nlms_eps + np.sum(sy * sy, axis=1) + rho * np.sum(G * G,
                                                                                      axis=1)
                        step = alpha * np.mean(num / norm[:, None], axis=0)
                elif learn:  # the paper's rule: dy(k)/dw = J du(k-1)/dw
                    step = alpha * jac[j] * np.mean(e[:, j, None] * g_prev[j], axis=0)
                if step is not None:  # Step 3
                    hidden[j] = hidden[j] + step[:3 * nh].reshape(3, nh).T
                    output[j] = output[j] + step[3 * nh:]
                xin = nn_inputs(sc[j], e[:, j], st.e1[:, j], st.e2[:, j])  # (B, 3)
                if B > 1:
                    du, gr, gx = fmap[j](np.tile(hidden[j], (1, B)), np.tile(output[j][:, None],
                                                                               (1, B)), xin.T)
                    du = np.asarray(du).reshape(B)
                    gr = np.asarray(gr).reshape(B, nwt[j])  # map concatenates horizontally
                    gx = np.asarray(gx).reshape(B, 3)
                else:
                    du, gr, gx = fmap[j](hidden[j], output[j], xin[0])
                    du = np.asarray(du).reshape(1)
                    gr = np.asarray(gr).reshape(1, nwt[j])
                    gx = np.asarray(gx).reshape(1, 3)
                if closed:  # total d du(k)/dw: direct + through the inputs x(k) = x(y(w))
                    sy0, sy1, sy2 = s_y[j][0], s_y[j][1], s_y[j][2]
                    gr = gr - (gx[:, 0, None] * sc[j][0] * (sy0 - sy1)
                               + gx[:, 1, None] * sc[j][1] * sy0
                               + gx[:, 2, None] * sc[j][2] * (sy0 - 2 * sy1 + sy2))
                grads.append((du, gr))
            h_v, h_w = (np.broadcast_to(h, (B,) + h.shape).copy() for h in hidden)
            o_v, o_w = (np.broadcast_to(o, (B,) + o.shape).copy() for o in output)
            st = st._replace(hidden=(h_v, h_w), output=(o_v, o_w))
            u_old = st.u
            u, ls = drive_loop_step(loop, ls._replace(drive=st), tgt)
            st = ls.drive
            for j in range(2):
                du = grads[j][0]
                applied = ((np.abs(st.u[:, j] - (u_old[:, j] + du))
                            <= 1e-12 * (1.0 + np.abs(st.u[:, j])))
                           & (np.abs(u[:, j]) < umax[j]))
                g_prev[j] = np.where(applied[:, None], grads[j][1], 0.0)
                du_prev[:, j] = st.u[:, j] - u_old[:, j]
                if closed:
                    s_u[j][1:] = s_u[j][:-1].copy()
                    s_u[j][0] = s_u[j][1] + g_prev[j]
        if not all(np.all(np.isfinite(a)) for a in hidden + output):
            raise TrainingError("training diverged (non-finite weights); lower the learning "
                                "rate or the input gain")
        return hidden, output, iae, (ys[:, 0] if single else ys)

    def closed_loop_cost(self, design: DriveDesign, hidden, output, scales) -> float:
        """The online method's convergence measure: the frozen networks' closed-loop cost.

        The sum over the evaluation's four tests (:func:`chairpilot.design.control.evaluation.reference_signals`:
        a step and a ramp per loop) of IAE / step size [s], on the nominal chair, as the runtime
        runs it (the design's feed-forward, no learning). The same fixed runs every epoch, so a
        change is the networks' doing, not the excitation's.
        """
        from chairpilot.design.control.evaluation import simulate_tests

        ff = design.feedforward if design.feedforward is not None else (0.0, 0.0)
        coeffs = self.training_coeffs(design, hidden, output, scales, feedforward=ff)
        sims = simulate_tests(design, {"nn": coeffs}, [design.plant])["nn"]
        size = {"v": 0.5 * design.limits.v_max, "w": 0.5 * design.limits.w_max}
        return float(sum(m["iae"][0] / size[t[-1]] for t, m in sims.items()))

    def _plateau(self, costs: list[float], rates: list[float],
                 accepted: list[bool] | None = None) -> tuple[bool, float]:
        """(plateau, relative change): the cost's spread over the last ``patience`` epochs
        (``patience + 1`` values) is <= ``tol`` x its smallest value, at a learning rate of at
        least ``min_rate_fraction`` of the initial one, every one of those epochs kept by the
        stability guard (a plateau made by a vanished step size, or by discarded epochs that
        left the weights where they were, is not convergence)."""
        n = self.config.patience
        if len(costs) < n + 1:
            return False, float("nan")
        last = costs[-(n + 1):]
        change = (max(last) - min(last)) / max(min(last), 1e-300)
        live = min(rates[-n:]) >= self.config.min_rate_fraction * self.config.learning_rate
        kept = accepted is None or all(accepted[-n:])
        return bool(change <= self.config.tol and live and kept), float(change)

    def _fit(self, design: DriveDesign) -> "OnlineTrainer":
        """The online method on the nominal chair of ``design``.

        Convergence (Step 4): the closed-loop cost (:meth:`closed_loop_cost`) reaches a plateau
        (:meth:`_plateau`) with the final weights passing the stability guard; ``max_epochs``
        caps the training; when the cap is hit, or the decayed learning rate falls below
        ``min_rate_fraction`` of its start before a plateau, ``converged_`` is False and
        ``status_`` says so (with the cost at the start and at the end).
        """
        c0 = time.process_time()
        t0 = time.monotonic()
        scales = self.input_scales(design)
        if self.config.batch > 1:
            plant = SampledPlant.stack([design.plant] * self.config.batch, design.ts,
                                       u_max=design.limits.u_max)
        else:
            plant = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
        funcs = [gradient_function(h) for h in HIDDEN_SIZES]
        hidden, output = self.initial_weights()
        lim = design.limits
        n = int(round(self.config.epoch_s / design.ts))
        history: list[dict] = []
        w_old = _flat(hidden, output)
        costs = [self.closed_loop_cost(design, hidden, output, scales)]
        rates: list[float] = []
        self.converged_ = False
        why = f"the epoch cap ({self.config.max_epochs}) was reached"
        change = float("nan")
        with Progress(self.config.max_epochs, "training NNC", force=False) if self.config.progress \
                else _Null() as bar:
            check = self._check_plants(design)
            viol, _, _ = self._violation(design, check, hidden, output, scales)
            factor = 1.0
            for epoch in range(1, self.config.max_epochs + 1):
                tg = np.stack([excitation(n, ts=design.ts, v_max=lim.v_max, w_max=lim.w_max,
                                          a_max=lim.a_max, alpha_max=lim.alpha_max,
                                          seed=(self.config.seed * 100003 + epoch) * 64 + b)
                               for b in range(self.config.batch)], axis=1)
                if self.config.batch == 1:
                    tg = tg[:, 0]
                rate = self.config.learning_rate * self.config.decay ** (epoch - 1) * factor
                h_new, o_new, iae, _ = self.run_epoch(design, plant, hidden, output, scales,
                                                      tg, funcs, rate=rate)
                v_new, r_new, ms_new = self._violation(design, check, h_new, o_new, scales)
                # stability guard: keep an epoch only if the linearised loops stay stable,
                # with a bounded sensitivity peak, on the check plants (or get closer to it);
                # otherwise discard it and halve the rate
                accepted = v_new == 0.0 or v_new <= viol
                if accepted:
                    hidden, output, viol = h_new, o_new, v_new
                else:
                    factor *= 0.5
                w_new = _flat(hidden, output)
                wchange = float(np.linalg.norm(w_new - w_old)
                                / max(float(np.linalg.norm(w_new)), 1e-300))
                w_old = w_new
                costs.append(self.closed_loop_cost(design, hidden, output, scales))
                rates.append(rate)
                history.append(dict(epoch=epoch, iae_v=float(iae[0]), iae_w=float(iae[1]),
                                    cost=costs[-1], rate=rate,
                                    weight_change=wchange, radius=float(r_new),
                                    ms=float(ms_new),
                                    accepted=float(accepted),
                                    weight_norm_v=float(_norm(hidden[0], output[0])),
                                    weight_norm_w=float(_norm(hidden[1], output[1]))))
                plateau, change = self._plateau(costs, rates,
                                                [bool(h["accepted"]) for h in history])
                bar.update(1, note=f"cost {costs[-1]:.4f}")
                if plateau and viol == 0.0:
                    self.converged_ = True
                    break
                if rate < self.config.min_rate_fraction * self.config.learning_rate:
                    why = (f"the learning rate decayed to {rate / self.config.learning_rate:.1%} of its "
                           "start before a plateau")
                    break
        self.weights_ = {"v": (hidden[0], output[0]), "w": (hidden[1], output[1])}
        self.input_scale_ = scales
        self.history_ = history
        self.epochs_ = len(history)
        self.costs_ = costs
        self.time_s_ = time.monotonic() - t0
        self.cpu_s_ = time.process_time() - c0
        rel = (costs[-1] - costs[0]) / costs[0]
        head = (f"closed-loop cost {costs[0]:.4g} -> {costs[-1]:.4g} ({rel:+.1%}) over "
                f"{len(history)} epochs; change over the last {self.config.patience} epochs "
                f"{change:.2%} (plateau: <= {self.config.tol:.2%})")
        self.status_ = head + (": converged" if self.converged_ else f": not converged, {why}")
        self.design_ = design
        return self


class EpisodeTrainer(_Trainer):
    """The episode method (module docstring) with an :class:`EpisodeConfig`.

    Attributes (after :meth:`fit`), besides those of every trainer: ``guard_`` and
    ``hf_bound_`` (the accepted loops' guard figures and noise-gain bounds),
    ``refinements_`` (the rounds at the operating points met), ``extra_points_``,
    ``operating_errors_``, ``n_train_plants_``.

    Example
    -------
    >>> tr = EpisodeTrainer(EpisodeConfig(seed=0)).fit(design)      # doctest: +SKIP
    >>> nn_section = tr.to_artefact()                               # doctest: +SKIP
    """

    method = "episode"
    config: EpisodeConfig
    guard_: dict
    hf_bound_: dict
    refinements_: list
    extra_points_: dict
    operating_errors_: dict
    n_train_plants_: int

    def __init__(self, config: EpisodeConfig | None = None):
        super().__init__(EpisodeConfig() if config is None else config)

    def fit(self, design) -> "EpisodeTrainer":
        """Train both controllers (Steps 1-4) on the training plants of ``design``."""
        return self._fit(as_design(design))

    def _artefact_method(self) -> dict:
        c = self.config
        return {"training_constraints": {
            "ms_max": c.ms_max, "hf_gain_max": dict(getattr(self, "hf_bound_", {})),
            "hf_factor": c.hf_factor}}

    def _provenance_method(self) -> dict:
        c = self.config
        per = "the reference PID's loss" if c.reference_weights else "amplitude"
        return {
            "optimiser": "feasible-path L-BFGS on CasADi reverse-mode gradients",
            "objective": f"mean over plants x episodes of IAE / {per}, overshoot x "
                         f"{1 + c.overshoot_weight:g}, integrated error x "
                         f"{c.integral_weight[0]:g} (v) / {c.integral_weight[1]:g} "
                         f"(omega) per s, nominal weight {c.nominal_weight:g}",
            "criterion": f"relative objective change < {c.plateau_tol:g} over "
                         f"{c.plateau_iter} iterations; stability guard passed",
            "constraints": {"ms_max": c.ms_max, "ms_headroom": c.ms_headroom,
                            "hf_factor": c.hf_factor,
                            "hf_gain_max": dict(getattr(self, "hf_bound_", {})),
                            "ms_operating_errors": dict(getattr(self, "operating_errors_",
                                                                {})),
                            "ms_met_points": {
                                "rounds": [_jsonable_tree(r) for r in
                                           getattr(self, "refinements_", [])],
                                "points_added": dict(getattr(self, "extra_points_", {})),
                                "what": "local linearisations at the network inputs met in "
                                        "the nonlinear runs of the acceptance gate "
                                        "(training plants); the worst added to the "
                                        "constraints and the loop retrained"},
                            "integral_time_max_s": c.integral_time_max,
                            "feedforward": c.feedforward,
                            "comfort": {"overshoot_max_pct": OVERSHOOT_MAX_PCT,
                                        "loops": [k for j, k in enumerate(LOOPS)
                                                  if OVERSHOOT_BOUNDED[j]],
                                        "training_margin": c.comfort_margin,
                                        "weight": c.comfort_weight}},
            "training_plants": {"nominal": 1, "corners": c.n_train_corners,
                                "samples": c.n_train_samples,
                                "plant_seed": c.plant_seed},
            "episodes": {"per_loop": 7, "episode_s": c.episode_s,
                         "curriculum": "steps 0.25/0.5/1, ramp 0.4 a_max, commanded "
                                       "comfort step, reversal"},
            "reference_pid": dict(getattr(self, "reference_", {})),
            "restarts": {"iae_ratio_max": c.iae_ratio_max, "good_ratio": list(c.good_ratio),
                         "n_restarts": c.n_restarts, "min_attempts": c.min_attempts,
                         "max_iter_rounds": c.max_iter_rounds,
                         "what": "a seeded start is refused when it misses the guard or its "
                                 "loop's step or ramp IAE exceeds iae_ratio_max x the "
                                 "reference PID's on a training plant; the first start "
                                 "within good_ratio (nominal, every training plant) is kept"},
            "attempts": [_jsonable_tree(a) for a in getattr(self, "attempts_", [])],
            "history": [_jsonable(h) for h in self.history_]}

    # ------------------------------------------------------------------ the episode method
    def training_plants(self, design: DriveDesign) -> list:
        """Nominal chair + ``n_train_corners`` corners + ``n_train_samples`` samples of the
        family, drawn with ``plant_seed`` (not the evaluation's seed)."""
        return family_plants(design_family(design), n_corners=self.config.n_train_corners,
                             n_samples=self.config.n_train_samples, seed=self.config.plant_seed,
                             include_nominal=True)

    def _episode_start(self, loop: int, attempt: int, dc_sign: float, feasible,
                       n_draws: int = 200) -> np.ndarray:
        """Step 1: small seeded random weights, output sign chosen for negative feedback,
        redrawn until the loop is feasible (stable, within the bounds) on the training plants:
        the feasible-path optimiser needs a stable start."""
        rng = np.random.default_rng((self.config.seed, loop, attempt))
        nh = HIDDEN_SIZES[loop]
        for _ in range(n_draws):
            hidden = rng.normal(0.0, self.config.init_std, (nh, 3))
            output = rng.normal(0.0, self.config.init_std, nh)
            if dc_sign * float(output @ hidden @ np.array([1.0, 1.0, 0.0])) < 0:
                output = -output
            w = np.concatenate([hidden.ravel(order="F"), output])
            if feasible(w):
                return w
        return w

    def _solve_loop(self, problem, w0):
        """Feasible-path L-BFGS on one loop's barrier objective from ``w0``: (w, info).

        Every accepted iterate is feasible (sensitivity peak and noise gain within bounds on
        the training plants, sampled closed loop stable: ``problem.feasible``); a trial step
        that is not, or that does not decrease the objective enough (Armijo), is halved. The
        path from the (stable) start therefore never jumps into an unstable region, which an
        interior-point solver's infeasible iterates did (docs/design-notes.md).
        Stops when the objective improved by less than ``plateau_tol`` (relative) over the
        last ``plateau_iter`` iterations (converged) or after ``max_iter`` iterations.
        ``problem``: (fg: w -> (J, dJ/dw), feasible: w -> bool[, value: w -> J]); with
        ``value`` the line search's trial points are evaluated without their gradient (the
        reverse sweep), which only the accepted step needs.
        """
        fg, feasible = problem[:2]
        value = problem[2] if len(problem) > 2 else (lambda wv: fg(wv)[0])
        w = np.asarray(w0, float)
        if not feasible(w):
            return w, {"status": "infeasible start", "iterations": 0, "objective": np.inf,
                       "solved": False, "plateau": False, "objective_trace": []}
        f, g = (np.asarray(a, float).ravel() for a in fg(w))
        f = float(f[0])
        S, Y = [], []
        obj = [f]
        status, it = "max_iter", 0
        for it in range(1, self.config.max_iter + 1):
            d = _lbfgs_direction(g, S, Y)
            if not float(d @ g) < 0:
                S, Y = [], []
                d = -g
            step = 1.0 if S else min(1.0, 0.1 * (np.linalg.norm(w) + 0.1)
                                     / max(np.linalg.norm(d), 1e-300))
            accepted = False
            for _ in range(30):
                wt = w + step * d
                if feasible(wt):  # the objective alone; its gradient where a step is taken
                    ft = float(np.asarray(value(wt), float).ravel()[0])
                    if np.isfinite(ft) and ft <= f + 1e-4 * step * float(d @ g):
                        accepted = True
                        break
                step *= 0.5
            if not accepted:
                if S:
                    S, Y = [], []  # retry once along the steepest descent
                    continue
                status = "line search failed"
                break
            gt = np.asarray(fg(wt)[1], float).ravel()
            s_, y_ = wt - w, gt - g
            if float(s_ @ y_) > 1e-12 * float(y_ @ y_):
                S.append(s_)
                Y.append(y_)
                if len(S) > 10:
                    S.pop(0)
                    Y.pop(0)
            w, f, g = wt, ft, gt
            obj.append(f)
            n = self.config.plateau_iter
            if len(obj) > n and obj[-1 - n] - f <= self.config.plateau_tol * abs(f):
                status = "plateau"
                break
        plateau = status in ("plateau", "line search failed")
        return w, {"status": status, "iterations": it, "objective": f, "solved": plateau,
                   "plateau": plateau,
                   "objective_trace": obj}

    def operating_errors(self, design: DriveDesign, loop: int) -> np.ndarray:
        """The constant errors at which the loop's local linearisation is bounded in training
        (besides zero): ``(0.25, 0.5, 0.75, 1) x ms_error_range x`` the loop's range [m/s or
        rad/s]; four, since the peak between two of them can exceed the bound
        (docs/design-notes.md)."""
        rng = (design.limits.v_max, design.limits.w_max)[loop]
        return np.array([0.25, 0.5, 0.75, 1.0]) * self.config.ms_error_range * rng

    def operating_points(self, design: DriveDesign, loop: int, scale,
                         extra: np.ndarray | None = None) -> np.ndarray:
        """The scaled network inputs (n, 3) at which the loop's local linearisation is bounded:
        zero error first, then the constant errors of :meth:`operating_errors`, then ``extra``
        (operating points met in the nonlinear runs of an earlier round, with their error
        differences: :meth:`_met_refinement`)."""
        errors = self.operating_errors(design, loop)
        x = np.zeros((1 + len(errors), 3))
        x[1:, 1] = errors * np.asarray(scale, float)[1]
        if extra is not None and len(extra):
            x = np.vstack([x, np.asarray(extra, float).reshape(-1, 3)])
        return x

    def _episode_problem(self, design, loop, plants, sps, P, w_grid, scale, hf_max, other,
                         extra=None, episodes: dict | None = None, reference=None):
        """One loop's objective and feasibility test: (fg: (w, comfort weight) -> (J, dJ/dw),
        feasible: w -> bool).

        ``J`` = weighted mean episode loss + ``comfort weight`` x the nominal chair's overshoot
        excess over the comfort bound (v loop) and its jerk excess on the commanded comfort
        step (both loops: :data:`JERK_EPISODES`) + a small log barrier on the constraints (so that the
        optimiser keeps a distance to them; :meth:`_solve_loop` keeps every iterate feasible).
        The constraints: the sensitivity peak of the network's local linearisation at zero
        error and at the operating points of :meth:`operating_points` (constant errors, and
        ``extra`` met points) on every training plant and frequency, the noise gain, and
        (feasibility only) a stable sampled closed loop. ``episodes``: a dict in which the
        loop's episode functions are kept once built (the rounds at the met operating points
        reuse them: only the constraints change).
        """
        import casadi as ca

        from chairpilot.design.control.evaluation import (jerk_bounds, nn_local_gains,
                                                          spectral_radii)
        from chairpilot.design.control.frequency import pid_basis

        nh = HIDDEN_SIZES[loop]
        n_steps = int(round(self.config.episode_s / design.ts))
        structure = _row_structure(sps, loop)
        ff = loop_feedforward(design, loop) if self.config.feedforward else 0.0
        # the jerk excess: the nominal chair's commanded comfort step, one more run of the
        # episode (its own function, so that the other scenarios' runs carry no jerk terms);
        # both built once per loop and kept for the later rounds (``episodes``)
        key = (loop, n_steps, tuple(np.asarray(scale, float)), ff, _structure_key(structure))
        refs = training_references(design, loop, n_steps=n_steps)
        cc = self.config.compiled  # compiled when one evaluation runs enough periods to pay
        short = len(sps) * len(refs) * n_steps < cc.min_periods
        if short:  # never compiled: the virtual machine's fastest form
            cc = replace(cc, enabled=False)
        if episodes is None or key not in episodes:
            built = _episode_functions(
                design, loop, structure, n_steps=n_steps, compile_config=cc, expand=short,
                n_hidden=nh, scale=scale, overshoot_weight=self.config.overshoot_weight,
                integral_weight=self.config.integral_weight[loop], feedforward=ff,
                overshoot_max=self.config.comfort_margin * OVERSHOOT_MAX_PCT / 100.0,
                jerk_max=self.config.comfort_margin * jerk_bounds(design)[loop])
            if episodes is None:
                episodes = {}
            episodes[key] = built
        E, A, EJ, EJA = episodes[key][:4]
        amps = np.max(np.abs(refs), axis=1)
        vals = [_plant_values(sp, loop, structure) for sp in sps]
        scen = [(i, q) for i in range(len(sps)) for q in range(len(refs))]
        # each episode of each plant against the reference PID's loss on it (when given: a
        # network as good as the PID on every plant, not better on the nominal chair and
        # worse on a few), else against the episode's amplitude
        per = np.array([[amps[q] for q in range(len(refs))] for _ in sps]) \
            if reference is None else np.asarray(reference, float)
        wts = np.array([(self.config.nominal_weight if i == 0 else 1.0) / per[i, q]
                        for i, q in scen])
        wts = wts / np.sum(wts) * len(refs)
        # the comfort excess: the nominal chair's raw and commanded comfort steps (the ones the
        # gate checks), in the loop whose overshoot is bounded
        cwts = np.array([1.0 / amps[q] if i == 0 and q in COMFORT_EPISODES
                         and OVERSHOOT_BOUNDED[loop] else 0.0 for i, q in scen])
        w = ca.MX.sym("w", 4 * nh)
        cw = ca.MX.sym("comfort_weight")
        # the plants' extra weights (1 each; the rounds of :meth:`_train_loop` raise those of
        # the plants where the loop is much worse than the reference PID), normalised so that
        # the episodes' weights keep their sum
        pw = ca.MX.sym("plant_weights", len(sps))
        sel = np.zeros((len(scen), len(sps)))
        sel[np.arange(len(scen)), [i for i, _ in scen]] = 1.0
        ew = ca.DM(wts) * ca.mtimes(ca.DM(sel), pw)
        ew = ew / ca.sum1(ew) * len(refs)
        args = [np.stack([vals[i][m] for i, _ in scen], axis=1) for m in range(3)]
        R = np.stack([refs[q] for _, q in scen], axis=1)
        losses, excess = E.map(len(scen), "serial")(w, *args, R)
        J = ca.mtimes(losses, ew) + cw * ca.mtimes(excess, ca.DM(cwts))
        # the same sum with its gradient: each episode's reverse sweep, weighted by its own
        # coefficients (the reverse mode of the map in MX costs half as much again)
        ce = cw * ca.DM(cwts)
        losses_g, excess_g, grads = A.map(len(scen), "serial")(w, *args, R, ew.T, ce.T)
        J_g = ca.mtimes(losses_g, ew) + cw * ca.mtimes(excess_g, ca.DM(cwts))
        jerk_g = ca.MX.zeros(w.shape)  # the jerk terms' gradient (their own reverse sweeps)
        if self.config.comfort:
            jx, ju = jerk_values(plants[0], loop, structure)
            for q in JERK_EPISODES:
                jerk_excess = EJ(w, *vals[0], refs[q], jx, ju)[2]  # loss, excess, jerk excess
                J = J + cw * jerk_excess / amps[q]
                *_, jerk_excess, g = EJA(w, *vals[0], refs[q], jx, ju, 0.0, 0.0, cw / amps[q])
                J_g = J_g + cw * jerk_excess / amps[q]
                jerk_g = jerk_g + g
        H = ca.reshape(w[:3 * nh], nh, 3)
        o = w[3 * nh:]
        basis = pid_basis(w_grid, design.ts)
        pr = ca.DM(P[:, loop].real.reshape(-1))
        pi = ca.DM(P[:, loop].imag.reshape(-1))
        x_op = self.operating_points(design, loop, scale, extra)
        ms_opt = self.config.ms_max * (1.0 - self.config.ms_headroom)
        ki_ref = max(abs(other_ki_reference(design, loop)), 1e-9)
        g_ms_rows = []
        for x in x_op:  # local linearisation at the scaled network input x
            d = 1.0 - ca.tanh(ca.mtimes(H, ca.DM(x))) ** 2
            K = ca.mtimes(H.T, o * d) * ca.DM(scale)
            kvec = ca.vertcat(K[0], K[1] / design.ts, K[2] * design.ts)
            cr = ca.mtimes(ca.DM(basis.real), kvec)
            ci = ca.mtimes(ca.DM(basis.imag), kvec)
            crr, cii = ca.repmat(cr, len(plants), 1), ca.repmat(ci, len(plants), 1)
            re, im = 1 + pr * crr - pi * cii, pr * cii + pi * crr
            g_ms_rows.append((re * re + im * im) * ms_opt ** 2 - 1.0)  # >= 0: |S| <= ms_opt
        g_ms = ca.vertcat(*g_ms_rows)
        v = ca.DM(np.asarray(scale) * np.array([1.0, 0.5, 2.0]))
        g_hf = 1.0 - ca.sum1(ca.fabs(o * ca.mtimes(H, v))) / hf_max  # >= 0
        K0 = ca.mtimes(H.T, o) * ca.DM(scale)  # zero-error gains: kp = K0[0], ki = K0[1] / ts
        g_int = (K0[1] / design.ts - K0[0] / self.config.integral_time_max) / ki_ref  # >= 0
        barrier = -self.config.barrier * (ca.sum1(ca.log(g_ms)) / g_ms.shape[0] + ca.log(g_hf)
                                   + ca.log(g_int))
        total = J + barrier
        gradient = ca.sum2(grads) + jerk_g + ca.gradient(barrier, w)
        F = _Objective(ca.Function(f"train_{LOOPS[loop]}", [w, cw, pw],
                                   [J_g + barrier, gradient]),
                       ca.Function(f"train_{LOOPS[loop]}_value", [w, cw, pw], [total]),
                       len(sps))

        def feasible(wv: np.ndarray) -> bool:
            if not np.all(np.isfinite(wv)):
                return False
            hidden, output = wv[:3 * nh].reshape(3, nh).T, wv[3 * nh:]
            if local_hf_gain(hidden, output, scale) >= hf_max:
                return False
            gains = nn_local_gains(hidden, output, scale, x_op, design.ts)  # (n_errors, 3)
            if gains[0, 1] - gains[0, 0] / self.config.integral_time_max <= 0.0:
                return False
            C = gains @ basis.T
            if np.max(1.0 / np.abs(1.0 + P[None, :, loop] * C[:, None, :])) >= ms_opt:
                return False
            g0 = dict(zip(("kp", "ki", "kd"), gains[0]))
            pair = (g0, other) if loop == 0 else (other, g0)
            return bool(np.all(spectral_radii(sps, design, pair) < 1.0))

        return F, feasible

    def _loop_guard(self, design, loop, sps, P_fine, w_fine, gains, other, *,
                    weights=None, scale=None, extra=None) -> dict:
        """Stability guard of one loop on the training plants (the other loop: ``other``);
        with ``weights`` (hidden, output) also the sensitivity peaks at the operating errors
        and the comfort bounds on the nominal chair (exact runtime step, with the design's
        feed-forward when the training uses it: :func:`chairpilot.design.control.evaluation.loop_comfort`)."""
        from chairpilot.design.control.evaluation import loop_comfort, nn_local_gains, spectral_radii
        from chairpilot.design.control.frequency import pid_basis

        pair = (gains, other) if loop == 0 else (other, gains)
        radius = float(np.max(spectral_radii(sps, design, pair)))
        basis = pid_basis(w_fine, design.ts)
        ks = [np.array([gains["kp"], gains["ki"], gains["kd"]])]
        if weights is not None:
            x_op = self.operating_points(design, loop, scale, extra)[1:]
            ks += list(nn_local_gains(weights[0], weights[1], scale, x_op, design.ts))
        ms = max(float(np.max(1.0 / np.abs(1.0 + P_fine[:, loop] * (basis @ k)[None, :])))
                 for k in ks)
        if radius >= 1.0:
            ms = float("inf")
        ok = radius < self.config.max_radius and ms <= (1.0 + MS_TOLERANCE) * self.config.ms_max
        out: dict[str, Any] = {"radius": radius, "ms": ms, "passed": bool(ok)}
        if weights is not None and self.config.comfort:
            coeffs = self._loop_coeffs(design, loop, weights, scale)
            c = loop_comfort(design, coeffs, [design.plant], loop)
            out.update({"comfort": bool(c["passed"]),
                        "overshoot_raw_pct": c["overshoot_raw_pct_nominal"],
                        "overshoot_commanded_pct": c["overshoot_commanded_pct_nominal"],
                        "jerk": c["jerk_nominal"]})
            if not c["passed"]:
                out["comfort_why"] = _comfort_why(c)
            out["passed"] = bool(ok and c["passed"])
        return out

    def _loop_coeffs(self, design: DriveDesign, loop: int, weights, scale) -> DriveCoeffs:
        """The runtime coefficients of one trained loop alone (the other loop off), with the
        feed-forward the training uses."""
        nh = HIDDEN_SIZES[loop]
        ff = loop_feedforward(design, loop) if self.config.feedforward else 0.0
        coeffs = _episode_coeffs(design, loop, n_hidden=nh, scale=scale, feedforward=ff)
        hidden, output = list(coeffs.hidden), list(coeffs.output)
        hidden[loop], output[loop] = weights
        scales = {"v": coeffs.input_scale[0], "w": coeffs.input_scale[1]}
        return self.training_coeffs(design, hidden, output, scales,
                                    feedforward=coeffs.feedforward)

    def _reference_coeffs(self, design: DriveDesign, loop: int, gains: dict) -> DriveCoeffs:
        """The runtime coefficients of the reference PID's loop ``loop`` alone (the other
        loop's gains zero), with the feed-forward the training uses."""
        from dataclasses import replace

        nh = HIDDEN_SIZES[loop]
        ff = loop_feedforward(design, loop) if self.config.feedforward else 0.0
        base = _episode_coeffs(design, loop, n_hidden=nh, scale=np.ones(3), feedforward=ff)
        g = {k: np.zeros(2) for k in ("kp", "ki", "kd")}
        for k in g:
            g[k][loop] = float(gains[k])
        return replace(base, controller="pid", kp=g["kp"], ki=g["ki"], kd=g["kd"])

    def _loop_iae(self, design: DriveDesign, stack: SampledPlant, loop: int,
                  coeffs: DriveCoeffs) -> np.ndarray:
        """(2, n_plants) IAE of the loop alone on the evaluation's step and ramp of the loop
        (:func:`chairpilot.design.control.evaluation.reference_signals`), per plant of
        ``stack`` [m or rad]."""
        from chairpilot.design.control.evaluation import reference_signals

        sig = reference_signals(design)
        out = []
        for test in (f"step_{LOOPS[loop]}", f"ramp_{LOOPS[loop]}"):
            tg = sig[test]
            y = simulate_drive(DriveLoop(coeffs, stack), tg, learn=False).measured[..., loop]
            out.append(np.sum(np.abs(tg[:, loop, None] - y), axis=0) * design.ts)
        return np.array(out)

    def _reference_losses(self, design: DriveDesign, loop: int, ctx: dict) -> np.ndarray:
        """(n_plants, n_episodes) the reference PID's episode losses (:func:`episode_losses`,
        the loop alone, the training's feed-forward) on the training plants."""
        n_steps = int(round(self.config.episode_s / design.ts))
        refs = training_references(design, loop, n_steps=n_steps)
        coeffs = self._reference_coeffs(design, loop, ctx["reference"][1][loop])
        out = np.array([episode_losses(design, coeffs, ctx["stack"], loop, r,
                                       overshoot_weight=self.config.overshoot_weight,
                                       integral_weight=self.config.integral_weight[loop])
                        for r in refs]).T
        return np.maximum(out, 1e-9 * np.max(out))

    def _refusal(self, info: dict, guard: dict, hf_max: float, finite: bool) -> str | None:
        """Why a trained start is refused (the first bound it fails, with its value), or
        None when it is accepted."""
        c = self.config
        if not finite:
            return "non-finite weights"
        if info["status"] == "infeasible start":
            return ("no feasible seeded start (Ms, noise gain, integral time or stability "
                    "bound already missed at the start)")
        if not (info["solved"] or info["plateau"]):
            return f"the optimiser stopped at {info['status']} ({info['iterations']} iterations)"
        if guard["radius"] >= c.max_radius:
            return f"closed-loop spectral radius {guard['radius']:.4f} >= {c.max_radius:g}"
        lim = (1.0 + MS_TOLERANCE) * c.ms_max
        if guard["ms"] > lim:
            return f"sensitivity peak Ms {guard['ms']:.3f} > {lim:.3f}"
        if guard.get("hf_gain", 0.0) > 1.01 * hf_max:
            return f"noise gain {guard['hf_gain']:.3g} > {1.01 * hf_max:.3g}"
        if not guard.get("comfort", True):
            return guard.get("comfort_why", "comfort bounds missed")
        r = guard.get("iae_ratio_max")
        if r is not None and r > c.iae_ratio_max:
            where = ("the nominal chair" if guard["iae_ratio_nominal"] >= r
                     else "a training plant")
            return (f"IAE {r:.2f} x the reference PID's on {where} (bound "
                    f"{c.iae_ratio_max:g})")
        return None

    def _fit(self, design: DriveDesign) -> "EpisodeTrainer":
        """The episode method (module docstring).

        Each loop is trained (:meth:`_train_loop`); then the pair runs the nonlinear
        simulations the acceptance gate checks (:meth:`_met_refinement`), and a loop whose
        local linearisation at an operating point it met there exceeds the sensitivity bound
        is trained again with the worst of those points added to its constraints
        (``operating_rounds`` times at most).
        """
        from chairpilot.design.control.frequency import channel_responses
        from chairpilot.design.control.pid import root_locus_pid

        c0, t0 = time.process_time(), time.monotonic()
        scales = self.input_scales(design)
        plants = self.training_plants(design)
        sps = [SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max)
               for p in plants]
        w_grid = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), self.config.n_freq)
        w_fine = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 400)
        robust = plants
        ctx: dict[str, Any] = {"plants": plants, "sps": sps, "w_grid": w_grid, "w_fine": w_fine,
               "robust": robust,
               "P": channel_responses(design, robust, w_grid),
               "P_fine": channel_responses(design, robust, w_fine),
               "rl": [root_locus_pid(f.b, f.a, design.ts).gains()
                      for f in (design.discrete_v, design.discrete_w)],
               "scales": scales}
        # the PID the loops are compared with (a start much worse than it is refused), and
        # its IAE on the step and ramp of each loop, per training plant
        ref = self.reference_pid_
        ctx["reference"] = (ref["name"] if ref else "root_locus",
                            [ref[k] if ref else ctx["rl"][j] for j, k in enumerate(LOOPS)])
        ctx["stack"] = SampledPlant.stack(plants, design.ts, u_max=design.limits.u_max)
        ctx["reference_iae"] = [
            self._loop_iae(design, ctx["stack"], j,
                           self._reference_coeffs(design, j, ctx["reference"][1][j]))
            for j in range(len(LOOPS))]
        history: list[dict] = []
        attempts: list[dict] = []
        weights, guards, hf, ok_loop = {}, {}, {}, {}
        extra: dict[str, np.ndarray] = {k: np.zeros((0, 3)) for k in LOOPS}
        refinements: list[dict] = []
        total = 2 * (1 + self.config.n_restarts)
        with Progress(total, "training NNC", force=False) if self.config.progress else _Null() as bar:
            todo, met_ok = list(range(len(LOOPS))), False
            for rnd in range(1 + self.config.operating_rounds):
                for j in todo:
                    name = LOOPS[j]
                    hf[name] = hf_gain_bound(design, j, factor=self.config.hf_factor)
                    best, hist, tried = self._train_loop(design, j, ctx, hf[name],
                                                         extra[name], bar, refinement=rnd)
                    history += hist
                    attempts += tried
                    hidden, output, info, ok_loop[name], guards[name] = best
                    weights[name] = (hidden, output)
                if not all(ok_loop.values()):
                    break
                found = self._met_refinement(design, ctx, weights)
                refinements.append({"round": rnd, **{k: {"max_ms": f["max_ms"],
                                                          "n_points": f["n_points"]}
                                                      for k, f in found.items()}})
                limit = self.config.ms_max * (1.0 + self.config.met_tolerance)
                todo = [j for j, k in enumerate(LOOPS) if found[k]["max_ms"] > limit]
                if not todo:
                    met_ok = True
                    break
                if rnd == self.config.operating_rounds:
                    break
                for j in todo:
                    extra[LOOPS[j]] = np.vstack([extra[LOOPS[j]], found[LOOPS[j]]["worst"]])
        self.weights_ = weights
        self.input_scale_ = scales
        self.history_ = history
        self.guard_ = guards
        self.hf_bound_ = hf
        self.refinements_ = refinements
        self.extra_points_ = {k: int(len(v)) for k, v in extra.items()}
        self.converged_ = bool(all(ok_loop.values()) and met_ok)
        self.epochs_ = int(sum(h["iterations"] for h in history))
        self.time_s_ = time.monotonic() - t0
        self.cpu_s_ = time.process_time() - c0
        self.n_train_plants_ = len(plants)
        self.operating_errors_ = {k: self.operating_errors(design, j).tolist()
                                  for j, k in enumerate(LOOPS)}
        self.attempts_ = attempts
        self.reference_ = {"name": ctx["reference"][0],
                           **{k: dict(ctx["reference"][1][j]) for j, k in enumerate(LOOPS)}}
        self.status_ = "; ".join(_loop_status(name, [a for a in attempts if a["loop"] == name],
                                              self.config)
                                 for name in LOOPS if name in ok_loop)
        if all(ok_loop.values()) and not met_ok:
            last = refinements[-1]
            self.status_ += ("; guard failed at the operating points met in the nonlinear runs "
                             f"after {len(refinements)} rounds (Ms v {last['v']['max_ms']:.2f}, "
                             f"w {last['w']['max_ms']:.2f} > {self.config.ms_max:g})")
        self.design_ = design
        return self

    def _train_loop(self, design, j: int, ctx: dict, hf_max: float, extra, bar, *,
                    refinement: int = 0):
        """Train one loop from seeded starts: ((hidden, output, info, accepted, guard), the
        history records, one record per start tried). A start is accepted when it passes the
        guard (:meth:`_loop_guard`, the noise gain) and its IAE on the loop's step and ramp is
        within ``iae_ratio_max`` x the reference PID's on every training plant; otherwise the
        next seeded start is trained (at most ``1 + n_restarts``). The first accepted start
        within ``good_ratio`` of the reference ends the search, else the best accepted of the
        first ``min_attempts`` starts is kept."""
        from chairpilot.design.control.evaluation import nn_equivalent_gains

        name, nh = LOOPS[j], HIDDEN_SIZES[j]
        scale, rl = ctx["scales"][name], ctx["rl"]
        reference = None
        if self.config.reference_weights:
            reference = ctx.get(("reference_losses", j))
            if reference is None:
                reference = ctx[("reference_losses", j)] = self._reference_losses(design, j, ctx)
        F, feasible = self._episode_problem(design, j, ctx["robust"], ctx["sps"], ctx["P"],
                                            ctx["w_grid"], scale, hf_max, rl[1 - j],
                                            extra=extra, episodes=ctx.setdefault("episodes", {}),
                                            reference=reference)
        dc_sign = float(np.sign(np.real(ctx["P"][0, j, 0])) or 1.0)
        best, history, tried = None, [], []
        best_key: tuple = (False, False, -np.inf)
        c = self.config
        for attempt in range(1 + self.config.n_restarts):
            w = self._episode_start(j, attempt, dc_sign, feasible)
            cw = self.config.comfort_weight if self.config.comfort else 0.0
            pw = np.ones(len(ctx["sps"]))
            n_comfort = n_iae = n_more = 0
            for rnd in range(1 + (self.config.comfort_rounds if self.config.comfort else 0)
                             + self.config.iae_rounds + self.config.max_iter_rounds):
                w, info = self._solve_loop((lambda wv, c=cw, p=pw: F(wv, c, p), feasible,
                                            lambda wv, c=cw, p=pw: F.value(wv, c, p)), w)
                hidden, output = w[:3 * nh].reshape(3, nh).T.copy(), w[3 * nh:].copy()
                gains = nn_equivalent_gains(hidden, output, scale, design.ts)
                guard = self._loop_guard(design, j, ctx["sps"], ctx["P_fine"], ctx["w_fine"],
                                         gains, rl[1 - j], weights=(hidden, output),
                                         scale=scale, extra=extra)
                lhf = local_hf_gain(hidden, output, scale)
                guard["hf_gain"] = lhf
                guard["passed"] = guard["passed"] and lhf <= 1.01 * hf_max
                finite = bool(np.all(np.isfinite(w)))
                ratio = None
                if finite:  # the loop against the reference PID, on the same runs
                    ratio = self._loop_iae(design, ctx["stack"], j, self._loop_coeffs(
                        design, j, (hidden, output), scale)) / ctx["reference_iae"][j]
                    guard["iae_ratio_nominal"] = float(np.max(ratio[:, 0]))
                    guard["iae_ratio_max"] = float(np.max(ratio))
                why = self._refusal(info, guard, hf_max, finite)
                ok = why is None
                guard["passed"] = guard["passed"] and ok
                history.append({"loop": name, "refinement": refinement, "attempt": attempt,
                                "round": rnd, "comfort_weight": cw,
                                "plant_weights": [float(x) for x in pw],
                                "operating_points": int(len(extra)) if extra is not None else 0,
                                **{k: v for k, v in info.items()}, **guard, "accepted": ok,
                                "refused": why})
                if ok or not info["iterations"]:
                    break
                if not guard.get("comfort", True):
                    if n_comfort >= self.config.comfort_rounds:
                        break
                    n_comfort += 1
                    cw = 4.0 * cw  # comfort missed: continue with a heavier penalty
                    continue
                if info["status"] == "max_iter" and n_more < self.config.max_iter_rounds:
                    n_more += 1  # still descending at the iteration limit: go on from there
                    continue
                if ratio is None or not str(why).startswith("IAE") \
                        or n_iae >= self.config.iae_rounds:
                    break
                # much worse than the reference PID on some plants: continue with those
                # plants weighted 4 x heavier
                n_iae += 1
                pw = np.where(np.max(ratio, axis=0) > c.iae_ratio_max, 4.0 * pw, pw)
            good = ok and guard["iae_ratio_nominal"] <= c.good_ratio[0] \
                and guard["iae_ratio_max"] <= c.good_ratio[1]
            tried.append({"loop": name, "refinement": refinement, "attempt": attempt,
                          "start_seed": [int(c.seed), j, attempt], "accepted": ok,
                          "good": bool(good), "refused": why,
                          "objective": info["objective"], "iterations": info["iterations"],
                          "iae_ratio_nominal": guard.get("iae_ratio_nominal"),
                          "iae_ratio_max": guard.get("iae_ratio_max")})
            if refinement == 0:
                bar.update(1, note=f"{name}#{attempt} J {info['objective']:.4f}")
            key = (ok, good, -info["objective"])
            if best is None or key > best_key:
                best, best_key = (hidden, output, info, ok, guard), key
            if best[3] and (best_key[1] or attempt + 1 >= c.min_attempts):
                break  # clearly good, or the best accepted of the first min_attempts starts
        if refinement == 0 and self.config.n_restarts - attempt > 0:
            bar.update(self.config.n_restarts - attempt)
        return best, history, tried

    def _met_refinement(self, design, ctx: dict, weights: dict) -> dict:
        """The operating points the trained pair meets in the gate's nonlinear runs
        (:func:`chairpilot.design.control.evaluation.met_nn_inputs`, on the training plants), and per loop the
        largest sensitivity peak of the local linearisations there (training plants, fine
        grid) with the ``n_operating_points`` worst points: ``{loop: {"max_ms", "n_points",
        "worst"}}``."""
        from chairpilot.design.control.evaluation import met_nn_inputs, nn_local_gains
        from chairpilot.design.control.frequency import pid_basis

        scales = ctx["scales"]
        ff = design.feedforward if (self.config.feedforward and design.feedforward is not None) \
            else (0.0, 0.0)
        coeffs = self.training_coeffs(design, [weights[k][0] for k in LOOPS],
                                      [weights[k][1] for k in LOOPS], scales, feedforward=ff)
        probe = _with_weights(design, weights, scales, ctx["rl"])
        met = met_nn_inputs(probe, coeffs, ctx["robust"])
        basis = pid_basis(ctx["w_fine"], design.ts)
        out = {}
        for j, name in enumerate(LOOPS):
            X = np.asarray(met[j], float)
            hidden, output = weights[name]
            gains = nn_local_gains(hidden, output, scales[name], X, design.ts)
            ms = _peak_sensitivity(gains, ctx["P_fine"][:, j, :], basis)
            order = np.argsort(ms)[::-1][:self.config.n_operating_points]
            out[name] = {"max_ms": float(ms[order[0]]) if len(X) else 0.0,
                         "n_points": int(len(X)), "worst": X[order]}
        return out


# --------------------------------------------------------------------------- one call

#: the trainer of each ``method``
TRAINERS: dict[str, tuple[type[_Trainer], type[_SharedConfig]]] = {
    "episode": (EpisodeTrainer, EpisodeConfig), "online": (OnlineTrainer, OnlineConfig)}


class NeuralTrainer:
    """The trainer of NNC_v and NNC_w from the keywords of one call (the form
    ``chairpilot.api.train`` and ``chairpilot train`` use).

    ``method`` (``"episode"``, the default, or ``"online"``) picks :class:`EpisodeTrainer` or
    :class:`OnlineTrainer`; every other keyword is a field of :class:`EpisodeConfig` or
    :class:`OnlineConfig` (the fields both have go to both). Both records are built, so a
    keyword out of its range is refused whichever method runs. Attribute reads go to the
    chosen trainer, then to its configuration, then to the other trainer (whose helpers, such
    as :meth:`OnlineTrainer.run_epoch`, stay reachable); the results ``fit`` sets are the
    chosen trainer's.

    Raises
    ------
    TrainingError
        an unknown ``method``, or a keyword out of its range.
    TypeError
        a keyword that is neither trainer's.

    Example
    -------
    >>> tr = NeuralTrainer(seed=0).fit(design)          # doctest: +SKIP
    >>> nn_section = tr.to_artefact()                   # doctest: +SKIP
    """

    training_coeffs = staticmethod(training_coeffs)
    _OWN = ("method", "trainer", "other")

    def __init__(self, *, method: str = "episode", **keywords: Any):
        if method not in TRAINERS:
            raise TrainingError(f"method {method!r} is unknown (episode or online)")
        names = {f.name for _, config in TRAINERS.values() for f in fields(config)}
        unknown = sorted(set(keywords) - names)
        if unknown:
            raise TypeError(f"NeuralTrainer() got an unexpected keyword argument {unknown[0]!r}")
        built = {}
        for name, (trainer, config) in TRAINERS.items():
            own = {f.name for f in fields(config)}
            built[name] = trainer(config(**{k: v for k, v in keywords.items() if k in own}))
        object.__setattr__(self, "method", method)
        object.__setattr__(self, "trainer", built.pop(method))
        object.__setattr__(self, "other", next(iter(built.values())))

    def __getattr__(self, name: str) -> Any:
        trainer = self.__dict__.get("trainer")
        if trainer is None or name.startswith("__"):
            raise AttributeError(name)
        other = self.__dict__["other"]
        for obj in (trainer, trainer.config, other, other.config):
            try:
                return getattr(obj, name)
            except AttributeError:
                continue
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __setattr__(self, name: str, value: Any) -> None:
        if name in self._OWN:
            object.__setattr__(self, name, value)
        else:  # the results of fit (or of a subclass's own fit) are the chosen trainer's
            setattr(self.trainer, name, value)

    @property
    def config(self) -> _SharedConfig:
        """The chosen trainer's configuration record."""
        return self.trainer.config

    def fit(self, design) -> "NeuralTrainer":
        """Train both controllers (Steps 1-4) by ``method`` (module docstring)."""
        self.trainer.fit(design)
        return self

    def to_artefact(self) -> dict:
        """The ``nn`` section of the design artefact (docs/architecture.md)."""
        return self.trainer.to_artefact()

    def provenance(self) -> dict:
        """``provenance.training`` (:meth:`_Trainer.provenance`)."""
        return self.trainer.provenance()


def _peak_sensitivity(gains: np.ndarray, P: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """(M,) the largest ``|1 / (1 + P C)|`` over the plants and frequencies of ``P``
    (n_plants, n_freq) for each of the PID gains ``gains`` (M, 3) (``basis``: (n_freq, 3), the
    PID's frequency responses per gain)."""
    out = np.empty(len(gains))
    for a in range(0, len(gains), 128):
        C = gains[a:a + 128] @ basis.T
        out[a:a + 128] = 1.0 / np.min(np.abs(1.0 + P[None] * C[:, None, :]), axis=(1, 2))
    return out


def _loop_status(name: str, tried: list[dict], config) -> str:
    """One loop's training in one short clause: the start kept and its IAE ratio to the
    reference PID, or, when none was accepted, how many starts were refused and the bound the
    best of them failed, with its value."""
    if not tried:
        return f"{name}: not trained"
    last = max(a["refinement"] for a in tried)
    tried = [a for a in tried if a["refinement"] == last]
    ok = [a for a in tried if a["accepted"]]
    if ok:
        a = max(ok, key=lambda a: (a["good"], -a["objective"]))
        return (f"{name}: start {a['attempt']} accepted of {len(tried)} tried (IAE "
                f"{a['iae_ratio_max']:.2f} x the reference PID's at most, J "
                f"{a['objective']:.4g})")
    a = min(tried, key=lambda a: a["objective"] if np.isfinite(a["objective"]) else np.inf)
    return (f"{name}: guard failed on all {len(tried)} seeded starts (seed {config.seed}); "
            f"the best: {a['refused']}")


def _comfort_why(c: dict) -> str:
    """The comfort bound a loop missed, with its value (a record of
    :func:`chairpilot.design.control.evaluation.loop_comfort`)."""
    bound = c.get("overshoot_bound")
    if bound is not None:
        worst = max(((a, kind, r[f"overshoot_{kind}_pct_nominal"])
                     for a, r in c["by_amplitude"].items() for kind in ("raw", "commanded")),
                    key=lambda x: x[2])
        if worst[2] > bound:
            return (f"overshoot {worst[2]:.1f} % > {bound:g} % ({worst[1]} step of {worst[0]} "
                    "x the range, nominal chair)")
    return f"jerk {c['jerk_nominal']:.2f} > {c['jerk_bound']:g} {c['jerk_unit']}"


def _with_weights(design: DriveDesign, weights: dict, scales: dict,
                  fallback: list[dict]) -> DriveDesign:
    """``design`` with the neural pair ``weights`` (frozen; for simulations of the pair) and,
    when it has no PID pair yet, ``fallback`` (v, w gains) as the pair the runtime requires."""
    from dataclasses import replace

    from chairpilot.runtime.artefact import MAX_WEIGHT_BOUND, NeuralWeights, PidPair

    if design.pid is None:
        pid = {"v": dict(fallback[0]), "w": dict(fallback[1]), "method": "root_locus"}
        design = replace(design, pid=PidPair.from_dict(pid, source="training", key="pid"))

    doc = {"learning_rate": 1e-6, "weight_bound": MAX_WEIGHT_BOUND,
           "structure": {k: [3, HIDDEN_SIZES[j], 1] for j, k in enumerate(LOOPS)}}
    for k in LOOPS:
        doc[k] = {"hidden": np.asarray(weights[k][0]).tolist(),
                  "output": np.asarray(weights[k][1]).tolist(),
                  "input_scale": np.asarray(scales[k]).tolist()}
    return replace(design, sha256=None, nn=NeuralWeights.from_dict(doc, source="training",
                                                                  key="nn"))


def _jsonable_tree(x):
    """A nested dict/list of numbers as plain JSON values (floats rounded to 6 digits)."""
    if isinstance(x, dict):
        return {k: _jsonable_tree(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable_tree(v) for v in x]
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return round(float(x), 6) if np.isfinite(x) else None
    return x


def _jsonable(d: dict) -> dict:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, (bool, np.bool_)):
            out[k] = bool(v)
        elif isinstance(v, (int, np.integer)):
            out[k] = int(v)
        elif isinstance(v, (float, np.floating)):
            out[k] = round(float(v), 6) if np.isfinite(v) else None
        elif isinstance(v, list):
            out[k] = [round(float(x), 6) for x in v]
        else:
            out[k] = v
    return out


def _lbfgs_direction(g: np.ndarray, S: list, Y: list) -> np.ndarray:
    """The L-BFGS two-loop recursion: ``-H g`` from the stored pairs (steepest descent if none)."""
    q = np.array(g, float)
    alphas = []
    for s, y in zip(reversed(S), reversed(Y)):
        a = float(s @ q) / float(y @ s)
        alphas.append(a)
        q = q - a * y
    if S:
        q = q * float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1])
    for (s, y), a in zip(zip(S, Y), reversed(alphas)):
        b = float(y @ q) / float(y @ s)
        q = q + (a - b) * s
    return -q


def _flat(hidden, output) -> np.ndarray:
    return np.concatenate([np.ravel(a) for a in list(hidden) + list(output)])


def _norm(h, o) -> float:
    return float(np.sqrt(np.sum(np.square(h)) + np.sum(np.square(o))))


class _Objective:
    """One loop's training objective: ``(w, comfort weight[, plant weights]) -> (J, dJ/dw)``
    when called, and ``value(...) -> J`` alone (the same expression, without the reverse
    sweep); the plant weights are 1 when not given."""

    def __init__(self, fg, f, n_plants: int):
        self._fg, self._f, self._ones = fg, f, np.ones(n_plants)

    def __call__(self, w, cw, pw=None):
        return self._fg(w, cw, self._ones if pw is None else pw)

    def value(self, w, cw, pw=None):
        return self._f(w, cw, self._ones if pw is None else pw)


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, *a, **k):
        pass
