"""Training of the neural velocity controllers NNC_v {3, 4, 1} and NNC_w {3, 5, 1} (SPEC section 7).

The paper's procedure, Steps 1-5, on the NOMINAL model:

1. small random weights (seeded, normal with standard deviation ``init_std``);
2. drive the FULL 2x2 chair G0 through the compensator K = D V (exact ZOH sampling,
   :mod:`hw_io.plant`), with the same runtime step as the chair (:func:`runtime.drive.drive_step`,
   with its own learning switched off), following a rich excitation of velocity targets for both
   loops at once: piecewise-constant levels, reached by steps or by ramps within the
   acceleration limits, held for a random time;
3. update the weights online after every period by gradient descent on
   ``E(k) = (e(k)^2 + rho du(k-1)^2) / 2``. ``du/dw`` comes from CasADi: the forward pass
   ``du = output . tanh(hidden @ x)`` is an SX expression differentiated with
   ``casadi.jacobian`` with respect to the weights and to the inputs (no hand-written
   derivative here; the runtime's numpy gradient is tested equal to it). As on the chair, e(k)
   answers the increments applied up to step k-1, and a gradient whose increment was held by the
   anti-windup or clipped by the chair's input saturation is dropped;
4. repeat over epochs (each a fresh excitation of ``epoch_s`` seconds from rest, the learning
   rate multiplied by ``decay`` after each epoch) until the weights converge: the relative
   change of the weight vector over one epoch, ``||w_n - w_{n-1}|| / ||w_n||``, stays below
   ``tol`` for ``patience`` consecutive epochs (or ``max_epochs`` is reached: ``converged_`` is
   then False and ``chairpilot train`` refuses);
   An epoch whose weights would make the linearised loop unstable, or its sensitivity peak
   exceed ``max_ms``, on the nominal chair or a few family corners is discarded and the rate
   halved (stability guard, see ``max_radius``);
5. freeze: :meth:`NeuralTrainer.to_artefact` exports the weights (the ``nn`` section).

**Decision (documented deviation, measured better).** The paper's rule takes
``dy(k)/dw = J du(k-1)/dw`` (J = b1, the one-step plant Jacobian, ``gradient="paper"``). With
incremental inputs this is an MIT-rule: the integral weight only ever grows with e^2, and on our
chair the weights never converged (measured: the NN's equivalent ki rose by ~4/s per 40 s epoch
and the IAE stayed 2-3x the PID's). The default ``gradient="closed_loop"`` keeps the paper's
chain rule but computes the full sensitivity ``dy(k)/dw`` through the nominal discrete
decoupled plant (b, a) and the controller's own inputs (real-time recurrent learning:
``S_u(k) = S_u(k-1) + d du(k)/dw``, ``d du/dw = d du/dw|_x - d du/dx . scale * [dS_y, S_y,
d2S_y]``, ``S_y(k) = sum b_i S_u(k-i) - sum a_i S_y(k-i)``), normalised as in NLMS
(``dw = alpha (e S_y - rho du G) / (eps + |S_y|^2 + rho |G|^2)``), and the increment penalty
``rho`` (without it the optimum for step targets is a bang-bang relay). J = b1 is the first
term of that recursion. The learning rate is the paper's 0.015. The on-chair online adaptation
in :mod:`runtime.drive` keeps the paper's one-step rule, with the S7 guards.

Input scaling (the paper gives none): each loop's inputs are divided by the loop's range
(``input_scale = input_gain / v_max`` or ``/ w_max``, ``input_gain = (1, 1, 1)``), so that a
full-range error is an input of order one for the tanh layer in both loops.

Example
-------
>>> tr = NeuralTrainer(seed=0).fit(design)          # doctest: +SKIP
>>> nn_section = tr.to_artefact()                   # doctest: +SKIP
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from hw_io.plant import SampledPlant, plant_init, plant_output, plant_step
from runtime.artefact import DriveDesign, seal, validate
from runtime.drive import DriveCoeffs, compensator_dc_sign, drive_init, drive_step, nn_inputs

from .errors import TrainingError
from .progress import Progress

__all__ = ["NeuralTrainer", "excitation", "gradient_function", "as_design", "HIDDEN_SIZES"]

HIDDEN_SIZES = (4, 5)  # NNC_v {3, 4, 1}, NNC_w {3, 5, 1}


def as_design(design) -> DriveDesign:
    """A :class:`DriveDesign` from a loaded design or an (unsealed) design document."""
    if isinstance(design, DriveDesign):
        return design
    if isinstance(design, dict):
        return validate(seal(design), source="<design>")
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


class NeuralTrainer:
    """Online training of NNC_v and NNC_w through the plant Jacobian (paper Steps 1-5).

    Parameters
    ----------
    seed : int
        seed of the initial weights and of the excitation.
    learning_rate : float
        alpha of the update rule (the paper's 0.015).
    input_gain : sequence of 3 floats
        per-input gain g; the loop's ``input_scale = g / range`` (module docstring).
    init_std : float
        standard deviation of the initial weights (Step 1).
    epoch_s : float
        length of one excitation epoch [s].
    max_epochs, tol, patience
        convergence test of Step 4.
    weight_bound_factor : float
        the exported ``weight_bound`` (norm bound of each loop's weights, SAFETY S7) is this
        factor times the larger trained weight norm.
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
        default: measured, a bound of 2 strangles the learning from the small initial weights
        (NN IAE 3-4x the PID's); the sensitivity peaks are reported by the evaluation.
    progress : bool
        show a progress bar on stderr.

    Attributes (after :meth:`fit`)
    ------------------------------
    weights_ : dict
        ``{"v": (hidden, output), "w": (hidden, output)}``
    input_scale_ : dict
        ``{"v": (3,), "w": (3,)}``
    history_ : list of dict
        per epoch: epoch, iae_v, iae_w [unit*s], weight_change (relative), weight_norm_v/_w.
    converged_ : bool
    epochs_ : int
    time_s_ : float
        wall-clock training time [s].
    """

    def __init__(self, *, seed: int = 0, learning_rate: float = 0.015,
                 input_gain=(1.0, 1.0, 1.0), init_std: float = 0.1, epoch_s: float = 40.0,
                 max_epochs: int = 30, tol: float = 0.02, patience: int = 2,
                 weight_bound_factor: float = 3.0, gradient: str = "closed_loop",
                 rho: float = 3.0, nlms_eps: float = 1e-3, decay: float = 0.85,
                 max_radius: float = 0.9995, max_ms: float = float("inf"), n_check_corners: int = 8,
                 batch: int = 8,
                 progress: bool = True):
        self.seed = int(seed)
        self.learning_rate = float(learning_rate)
        self.input_gain = tuple(float(g) for g in input_gain)
        self.init_std = float(init_std)
        self.epoch_s = float(epoch_s)
        self.max_epochs = int(max_epochs)
        self.tol = float(tol)
        self.patience = int(patience)
        self.weight_bound_factor = float(weight_bound_factor)
        self.gradient = gradient
        self.rho = float(rho)
        self.nlms_eps = float(nlms_eps)
        self.decay = float(decay)
        self.max_radius = float(max_radius)
        self.max_ms = float(max_ms)
        self.n_check_corners = int(n_check_corners)
        self.batch = int(batch)
        self.progress = bool(progress)

    # ------------------------------------------------------------------ helpers
    def _check(self) -> None:
        if not (0.0 < self.learning_rate <= 1.0):
            raise TrainingError(f"learning_rate {self.learning_rate!r} must be in (0, 1]")
        if len(self.input_gain) != 3 or min(self.input_gain) <= 0:
            raise TrainingError(f"input_gain {self.input_gain!r} must be three positive numbers")
        if self.gradient not in ("closed_loop", "paper"):
            raise TrainingError(f"gradient {self.gradient!r} is unknown (closed_loop or paper)")
        if self.max_epochs < 1 or self.epoch_s <= 0 or self.init_std <= 0 or self.batch < 1:
            raise TrainingError("max_epochs, epoch_s and init_std must be positive")

    def input_scales(self, design: DriveDesign) -> dict[str, np.ndarray]:
        """``input_scale`` per loop: ``input_gain / range`` (range = v_max or w_max)."""
        g = np.array(self.input_gain)
        lim = design.limits
        return {"v": g / lim.v_max, "w": g / lim.w_max}

    @staticmethod
    def training_coeffs(design: DriveDesign, hidden, output, scales) -> DriveCoeffs:
        """Runtime coefficients for training: no own learning, no fallback (no PID yet)."""
        k, lim = design.compensator, design.limits
        z2 = np.zeros(2)
        return DriveCoeffs(
            controller="nn", adapt=False, ts=design.ts, u_max=np.array(lim.u_max), kp=z2,
            ki=z2, kd=z2, jacobian=np.array([design.jacobian_v, design.jacobian_w]),
            hidden=tuple(hidden), output=tuple(output),
            input_scale=(scales["v"], scales["w"]), learning_rate=0.0, weight_bound=1e300,
            comp_A=np.asarray(k.A), comp_B=np.asarray(k.B), comp_C=np.asarray(k.C),
            comp_D=np.asarray(k.D), comp_sign=compensator_dc_sign(k.A, k.B, k.C, k.D),
            growth_steps=2**62)

    def _check_plants(self, design: DriveDesign):
        """Nominal chair and a seeded subset of family corners for the stability guard:
        their sampled models and the frequency responses of the compensated channels."""
        from .pid import channel_responses, family_plants

        plants = family_plants(design, n_corners=self.n_check_corners, n_samples=0,
                               seed=self.seed)
        w = np.logspace(-2, np.log10(0.999 * np.pi / design.ts), 120)
        return ([SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max)
                 for p in plants], w, channel_responses(design, plants, w))

    def _violation(self, design: DriveDesign, check, hidden, output, scales) -> tuple:
        """(violation, radius, ms) of the NN linearisation over the check plants.

        violation = max(radius - max_radius, 0) + max(ms - max_ms, 0); 0 means the guard passes.
        """
        from .evaluation import closed_loop_matrix, nn_equivalent_gains
        from .pid import _c_basis

        sps, w, P = check
        gains = tuple(nn_equivalent_gains(hidden[j], output[j], scales[k], design.ts)
                      for j, k in enumerate(("v", "w")))
        radius = max(float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(p, design,
                                                                              gains)))))
                     for p in sps)
        basis = _c_basis(w, design.ts)
        ms = 0.0
        for j in range(2):
            C = basis @ np.array([gains[j]["kp"], gains[j]["ki"], gains[j]["kd"]])
            ms = max(ms, float(np.max(1.0 / np.abs(1.0 + P[:, j] * C[None, :]))))
        if radius >= 1.0:
            ms = max(ms, 1e3)  # the sensitivity peak means nothing for an unstable loop
        viol = max(radius - self.max_radius, 0.0) + max(ms - self.max_ms, 0.0)
        return viol, radius, ms

    def initial_weights(self) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """Step 1: small seeded random weights."""
        rng = np.random.default_rng(self.seed)
        hidden = [rng.normal(0.0, self.init_std, (h, 3)) for h in HIDDEN_SIZES]
        output = [rng.normal(0.0, self.init_std, h) for h in HIDDEN_SIZES]
        return hidden, output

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
        alpha = self.learning_rate if rate is None else float(rate)
        st = drive_init(coeffs, (B,))
        x = plant_init(plant) if plant.n_plants else plant_init(plant, (B,))
        if plant.n_plants not in (None, B) or (plant.n_plants is None and B != 1):
            raise ValueError("plant stack and targets disagree on the batch size")
        nwt = [hidden[j].size + output[j].size for j in range(2)]
        g_prev = [np.zeros((B, nwt[j])) for j in range(2)]  # total d du(k-1)/dw, 0 if held
        du_prev = np.zeros((B, 2))
        rho = self.rho
        sc = (scales["v"], scales["w"])
        closed = self.gradient == "closed_loop"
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
            y = plant_output(plant, x).reshape(B, 2)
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
                        norm = self.nlms_eps + np.sum(sy * sy, axis=1) + rho * np.sum(G * G,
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
            st = replace(st, hidden=tuple(np.broadcast_to(h, (B,) + h.shape).copy()
                                          for h in hidden),
                         output=tuple(np.broadcast_to(o, (B,) + o.shape).copy()
                                      for o in output))
            u_old = st.u
            u, st = drive_step(coeffs, st, tgt, y)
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
            _, x = plant_step(plant, x, u)
        if not all(np.all(np.isfinite(a)) for a in hidden + output):
            raise TrainingError("training diverged (non-finite weights); lower the learning "
                                "rate or the input gain")
        return hidden, output, iae, (ys[:, 0] if single else ys)

    # ------------------------------------------------------------------ fit
    def fit(self, design) -> "NeuralTrainer":
        """Train both controllers on the nominal chair of ``design`` (Steps 1-4)."""
        self._check()
        design = as_design(design)
        t0 = time.monotonic()
        scales = self.input_scales(design)
        if self.batch > 1:
            plant = SampledPlant.stack([design.plant] * self.batch, design.ts,
                                       u_max=design.limits.u_max)
        else:
            plant = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
        funcs = [gradient_function(h) for h in HIDDEN_SIZES]
        hidden, output = self.initial_weights()
        lim = design.limits
        n = int(round(self.epoch_s / design.ts))
        history: list[dict] = []
        w_old = _flat(hidden, output)
        calm = 0
        self.converged_ = False
        with Progress(self.max_epochs, "training NNC", force=False) if self.progress \
                else _Null() as bar:
            check = self._check_plants(design)
            viol, _, _ = self._violation(design, check, hidden, output, scales)
            factor = 1.0
            for epoch in range(1, self.max_epochs + 1):
                tg = np.stack([excitation(n, ts=design.ts, v_max=lim.v_max, w_max=lim.w_max,
                                          a_max=lim.a_max, alpha_max=lim.alpha_max,
                                          seed=(self.seed * 100003 + epoch) * 64 + b)
                               for b in range(self.batch)], axis=1)
                if self.batch == 1:
                    tg = tg[:, 0]
                rate = self.learning_rate * self.decay ** (epoch - 1) * factor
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
                change = float(np.linalg.norm(w_new - w_old) / max(np.linalg.norm(w_new),
                                                                    1e-300))
                w_old = w_new
                history.append(dict(epoch=epoch, iae_v=float(iae[0]), iae_w=float(iae[1]),
                                    weight_change=change, radius=float(r_new),
                                    ms=float(ms_new),
                                    accepted=float(accepted),
                                    weight_norm_v=float(_norm(hidden[0], output[0])),
                                    weight_norm_w=float(_norm(hidden[1], output[1]))))
                bar.update(1, note=f"dw {change:.3f}")
                calm = calm + 1 if (accepted and change < self.tol) else 0
                if calm >= self.patience and viol == 0.0:
                    self.converged_ = True
                    break
        self.weights_ = {"v": (hidden[0], output[0]), "w": (hidden[1], output[1])}
        self.input_scale_ = scales
        self.history_ = history
        self.epochs_ = len(history)
        self.time_s_ = time.monotonic() - t0
        self.design_ = design
        return self

    def to_artefact(self) -> dict:
        """The ``nn`` section of the design artefact (docs/architecture.md)."""
        if not hasattr(self, "weights_"):
            raise TrainingError("NeuralTrainer.to_artefact() called before fit()")
        norms = [_norm(*self.weights_[k]) for k in ("v", "w")]
        bound = float(np.ceil(self.weight_bound_factor * max(norms) * 100.0) / 100.0)
        out = {"learning_rate": self.learning_rate, "weight_bound": bound,
               "structure": {"v": [3, HIDDEN_SIZES[0], 1], "w": [3, HIDDEN_SIZES[1], 1]},
               "inputs": "input_scale * [e(k)-e(k-1), e(k), e(k)-2e(k-1)+e(k-2)]",
               "activation": {"hidden": "tanh", "output": "linear", "output_is": "increment"},
               "input_gain": list(self.input_gain), "training_gradient": self.gradient,
               "online_rule": "paper: dw = alpha e(k) J du(k-1)/dw"}
        for k in ("v", "w"):
            h, o = self.weights_[k]
            out[k] = {"hidden": np.asarray(h).tolist(), "output": np.asarray(o).tolist(),
                      "input_scale": np.asarray(self.input_scale_[k]).tolist()}
        return out

    def provenance(self) -> dict:
        """``provenance.training``: seed, epochs, time, convergence."""
        last = self.history_[-1] if self.history_ else {}
        return {"seed": self.seed, "epochs": self.epochs_, "epoch_s": self.epoch_s,
                "time_s": round(self.time_s_, 3), "converged": bool(self.converged_),
                "criterion": f"relative weight change per epoch < {self.tol} for "
                             f"{self.patience} consecutive epochs",
                "final_weight_change": last.get("weight_change"),
                "learning_rate": self.learning_rate, "gradient": self.gradient,
                "rho": self.rho, "decay": self.decay,
                "history": [{k: round(v, 6) for k, v in h.items()} for h in self.history_]}


def _flat(hidden, output) -> np.ndarray:
    return np.concatenate([np.ravel(a) for a in list(hidden) + list(output)])


def _norm(h, o) -> float:
    return float(np.sqrt(np.sum(np.square(h)) + np.sum(np.square(o))))


class _Null:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def update(self, *a, **k):
        pass
