"""Sampling of the decoupled channels and of the compensator K = D V.

* :func:`discretise` turns a SISO transfer function into the paper's difference-equation form
  y(k) = sum_i b_i u(k-i) - sum_{i>=1} a_i y(k-i), a_0 = 1 (python-control's ``sample_system``).
  For a strictly proper plant behind a zero-order hold b_0 = 0, and the plant Jacobian the
  neural controllers use is dy(k)/du(k-1) = b_1 (:func:`jacobian`).
* :func:`compensator_ss` realises K = [[1 + d12 c, d12], [c, 1]] as the series connection of
  V and D with deg(c) + deg(d12) states (minimal unless d12 and c share roots), and
  :func:`discretise_compensator` samples it by ``zoh``, ``foh``, ``tustin`` (whole-system
  state-space sampling, scipy) or ``matched`` (pole-zero matching of d12 and c, then the same
  series connection in discrete time).
* :func:`compare_methods` chooses the method by MEASURING decoupling: the chair sampled exactly
  behind its ZOH, G_d(z), in series with each candidate K_d(z), and the sampled closed loop with
  a reference PI pair on the decoupled channels (:func:`reference_pi`; the trained controllers
  come later and are verified by the training stage). The measurements of every candidate are
  returned for the artefact.

Example
-------
>>> from chairpilot.design.derivation.rational import tf
>>> d = discretise(tf([7.7778], [1.0, 5.6944, 5.5556]), 0.02)
>>> round(d.b[1], 5), round(-d.a[1], 3)
(0.0015, 1.89)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chairpilot.runtime.lti import StateSpace, TransferFunction, c2d_zoh, mimo_tf_to_ss, tf_to_ss
from chairpilot.runtime.model import Plant

from chairpilot.design.errors import DesignError

__all__ = [
    "METHODS",
    "DiscreteTF",
    "discretise",
    "jacobian",
    "dtf_response",
    "ss_response",
    "compensator_ss",
    "discretise_compensator",
    "plant_zoh",
    "PiGains",
    "reference_pi",
    "closed_loop",
    "loop_margins",
    "MethodReport",
    "measure_method",
    "compare_methods",
]

METHODS = ("zoh", "foh", "tustin", "matched")
_CONTROL_METHOD = {"zoh": "zoh", "foh": "foh", "tustin": "tustin", "matched": "matched"}
_SCIPY_METHOD = {"zoh": "zoh", "foh": "foh", "tustin": "bilinear"}


@dataclass(frozen=True)
class DiscreteTF:
    """y(k) = sum_i b[i] u(k-i) - sum_{i>=1} a[i] y(k-i); ``len(b) == len(a)``, a[0] = 1."""

    b: tuple[float, ...]
    a: tuple[float, ...]
    ts: float  # [s]
    method: str

    def __call__(self, z):
        z = np.asarray(z)
        return np.polyval(np.asarray(self.b), z) / np.polyval(np.asarray(self.a), z)

    def dcgain(self) -> float:
        return float(np.real(self(1.0)))

    def poles(self) -> np.ndarray:
        return np.roots(self.a) if len(self.a) > 1 else np.zeros(0, complex)

    def to_dict(self) -> dict:
        return {"b": list(self.b), "a": list(self.a)}


def discretise(g: TransferFunction, ts: float, *, method: str = "zoh") -> DiscreteTF:
    """Sample ``g`` at period ``ts`` [s] into the paper's difference-equation form.

    Parameters
    ----------
    g : TransferFunction
        continuous, proper.
    ts : float
        sampling period [s].
    method : {"zoh", "foh", "tustin", "matched"}

    Examples
    --------
    >>> from chairpilot.design.derivation.rational import tf
    >>> discretise(tf([1.0], [1.0, 1.0]), 0.1).a
    (1.0, -0.9048374180359595)
    """
    import control

    if method not in METHODS:
        raise DesignError(f"unknown discretisation method {method!r} (expected one of "
                          f"{', '.join(METHODS)})")
    if not g.is_proper:
        raise DesignError("cannot discretise an improper transfer function")
    if len(g.den) == 1:  # a static gain samples to itself
        return DiscreteTF((g.num[-1] / g.den[0],), (1.0,), ts, method)
    gd = control.sample_system(control.tf(list(g.num), list(g.den)), ts,
                               method=_CONTROL_METHOD[method])
    num = np.atleast_1d(np.squeeze(np.asarray(gd.num[0][0], dtype=float)))
    den = np.atleast_1d(np.squeeze(np.asarray(gd.den[0][0], dtype=float)))
    num, den = num / den[0], den / den[0]
    b = np.concatenate([np.zeros(len(den) - len(num)), num])
    b = np.where(np.abs(b) < 1e-14 * max(1.0, float(np.max(np.abs(b)))), 0.0, b)
    return DiscreteTF(tuple(float(x) for x in b), tuple(float(x) for x in den), ts, method)


def jacobian(d: DiscreteTF) -> float:
    """dy(k)/du(k-1) = b_1 of the difference equation (the plant Jacobian of the NN update)."""
    return float(d.b[1]) if len(d.b) > 1 else float(d.b[0])


def dtf_response(d: DiscreteTF, w: np.ndarray) -> np.ndarray:
    """d(e^{j w ts}) on the grid ``w`` [rad/s]."""
    return d(np.exp(1j * np.asarray(w, dtype=float) * d.ts))


def ss_response(sys: StateSpace, w: np.ndarray) -> np.ndarray:
    """Frequency response (len(w), p, m) of a continuous (``dt`` None) or discrete system."""
    w = np.asarray(w, dtype=float)
    pts = np.exp(1j * w * sys.dt) if sys.dt else 1j * w
    n = sys.A.shape[0]
    out = np.empty((len(w), sys.C.shape[0], sys.B.shape[1]), complex)
    for k, z in enumerate(pts):
        if n:
            out[k] = sys.C @ np.linalg.solve(z * np.eye(n) - sys.A, sys.B) + sys.D
        else:
            out[k] = sys.D
    return out


def _series_kv(cs: StateSpace, ds: StateSpace, dt: float | None) -> StateSpace:
    """K = D V from realisations of c (input u_v) and d12 (input V's second output)."""
    nc, nd = cs.A.shape[0], ds.A.shape[0]
    Ac, Bc, Cc, Dc = cs.A, cs.B, cs.C, float(cs.D[0, 0])
    Ad, Bd, Cd, Dd = ds.A, ds.B, ds.C, float(ds.D[0, 0])
    A = np.zeros((nc + nd, nc + nd))
    A[:nc, :nc] = Ac
    A[nc:, :nc] = Bd @ Cc
    A[nc:, nc:] = Ad
    B = np.zeros((nc + nd, 2))
    B[:nc, 0] = Bc[:, 0]
    B[nc:, 0] = Bd[:, 0] * Dc
    B[nc:, 1] = Bd[:, 0]
    C = np.zeros((2, nc + nd))
    C[0, :nc] = Dd * Cc[0]
    C[0, nc:] = Cd[0]
    C[1, :nc] = Cc[0]
    D = np.array([[1.0 + Dd * Dc, Dd], [Dc, 1.0]])
    return StateSpace(A, B, C, D, dt=dt)


def compensator_ss(d12: TransferFunction, c: TransferFunction) -> StateSpace:
    """Continuous K = D V with deg(c) + deg(d12) states; input (u_v, u_w), output chair inputs."""
    return _series_kv(tf_to_ss(c), tf_to_ss(d12), None)


def _dtf_ss(d: DiscreteTF) -> StateSpace:
    s = tf_to_ss(TransferFunction.from_coeffs(d.b, d.a))  # same algebra in z
    return StateSpace(s.A, s.B, s.C, s.D, dt=d.ts)


def discretise_compensator(d12: TransferFunction, c: TransferFunction, ts: float, *,
                           method: str = "zoh") -> StateSpace:
    """Discrete K = D V (``dt = ts``) sampled by ``method`` (see the module docstring)."""
    if method not in METHODS:
        raise DesignError(f"unknown discretisation method {method!r} (expected one of "
                          f"{', '.join(METHODS)})")
    if method == "matched":
        return _series_kv(_dtf_ss(discretise(c, ts, method="matched")),
                          _dtf_ss(discretise(d12, ts, method="matched")), ts)
    from scipy import signal

    k = compensator_ss(d12, c)
    if k.A.shape[0] == 0:
        return StateSpace(k.A, k.B, k.C, k.D, dt=ts)
    A, B, C, D, _ = signal.cont2discrete((k.A, k.B, k.C, k.D), ts, method=_SCIPY_METHOD[method])
    return StateSpace(np.asarray(A), np.asarray(B), np.asarray(C), np.asarray(D), dt=ts)


def plant_zoh(g: Plant, ts: float) -> StateSpace:
    """The chair behind its zero-order hold, sampled exactly (2 inputs, 2 outputs)."""
    return c2d_zoh(mimo_tf_to_ss(g.entries), ts)


# --------------------------------------------------------------------------- reference loops

@dataclass(frozen=True)
class PiGains:
    """Incremental PI of one channel: du = kp (e - e1) + ki ts e."""

    kp: float
    ki: float  # [1/s]
    wc: float  # design crossover [rad/s]

    def to_dict(self) -> dict:
        return {"kp": self.kp, "ki": self.ki, "wc_rad_s": self.wc}


def reference_pi(p: TransferFunction, ts: float, *, phase_margin_deg: float = 60.0
                 ) -> PiGains:
    """A PI for the decoupled channel ``p`` aiming at ``phase_margin_deg`` (loop-shaping rule).

    Ti = 5 / wc (the PI lags atan(0.2) = 11.3 deg at wc); wc is where the phase of p(j w),
    with the half-period lag of the hold, reaches -180 + PM + 11.3 deg, capped at a tenth of
    the Nyquist frequency; kp makes |L(j wc)| = 1. It serves design-time verification and the
    choice of the discretisation method, not the final controllers.
    """
    if p.dcgain() == 0.0:
        raise DesignError("a decoupled channel has zero DC gain; integral control is impossible")
    w = np.logspace(-3, np.log10(0.1 * np.pi / ts), 2000)
    ph = np.unwrap(np.angle(p(1j * w))) - w * ts / 2
    if p.dcgain() < 0:
        ph = ph - np.pi
        ph = ph - 2 * np.pi * np.round(ph[0] / (2 * np.pi))
    target = np.deg2rad(-180.0 + phase_margin_deg + np.rad2deg(np.arctan(0.2)))
    below = np.flatnonzero(ph <= target)
    wc = float(w[below[0]]) if below.size else float(w[-1])
    ti = 5.0 / wc
    kp = float(np.sign(p.dcgain()) / (abs(p(1j * wc)) * np.sqrt(1.04)))
    return PiGains(kp=kp, ki=kp / ti, wc=wc)


def closed_loop(plant_d: StateSpace, k_d: StateSpace, pis: tuple[PiGains, PiGains]
                ) -> StateSpace:
    """Sampled closed loop r -> y: e = r - y, incremental PI pair, compensator, chair (ZOH).

    The PI state q(k+1) = q(k) + e(k) gives u = ki ts q + (kp + ki ts) e (the incremental law).
    """
    ts = plant_d.dt
    if ts is None:
        raise DesignError("the chair must be sampled (a discrete state space)")
    Ap, Bp, Cp = plant_d.A, plant_d.B, plant_d.C
    if np.any(plant_d.D != 0):
        raise DesignError("the sampled chair must be strictly proper")
    Ak, Bk, Ck, Dk = k_d.A, k_d.B, k_d.C, k_d.D
    Cq = np.diag([g.ki * ts for g in pis])
    Dq = np.diag([g.kp + g.ki * ts for g in pis])
    n_p, n_k = Ap.shape[0], Ak.shape[0]
    n = n_p + n_k + 2
    A = np.zeros((n, n))
    A[:n_p, :n_p] = Ap - Bp @ Dk @ Dq @ Cp
    A[:n_p, n_p:n_p + n_k] = Bp @ Ck
    A[:n_p, n_p + n_k:] = Bp @ Dk @ Cq
    A[n_p:n_p + n_k, :n_p] = -Bk @ Dq @ Cp
    A[n_p:n_p + n_k, n_p:n_p + n_k] = Ak
    A[n_p:n_p + n_k, n_p + n_k:] = Bk @ Cq
    A[n_p + n_k:, :n_p] = -Cp
    A[n_p + n_k:, n_p + n_k:] = np.eye(2)
    B = np.vstack([Bp @ Dk @ Dq, Bk @ Dq, np.eye(2)])
    C = np.hstack([Cp, np.zeros((2, n_k + 2))])
    return StateSpace(A, B, C, np.zeros((2, 2)), dt=ts)


def spectral_radius(sys: StateSpace) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(sys.A)))) if sys.A.size else 0.0


def loop_margins(L: np.ndarray, w: np.ndarray) -> dict:
    """Gain margin [dB], phase margin [deg] and min |1 + L| of a SISO loop sampled on ``w``.

    ``None`` for a margin that does not exist on the grid (no crossover).
    """
    mag = np.abs(L)
    ph = np.unwrap(np.angle(L))
    ph = ph - 2 * np.pi * np.round(ph[0] / (2 * np.pi))  # low-frequency phase in (-pi, pi]
    pm = gm = None
    cross = np.flatnonzero((mag[:-1] >= 1.0) & (mag[1:] < 1.0))
    if cross.size:
        i = cross[0]
        pm = float(180.0 + np.rad2deg(ph[i]))
    pc = np.flatnonzero((ph[:-1] > -np.pi) & (ph[1:] <= -np.pi))
    if pc.size:
        gm = float(-20.0 * np.log10(mag[pc[0] + 1]))
    return {"gain_margin_db": gm, "phase_margin_deg": pm,
            "stability_margin": float(np.min(np.abs(1.0 + L)))}


@dataclass(frozen=True)
class MethodReport:
    """Measured decoupling of one discretisation candidate (see :func:`measure_method`)."""

    method: str
    plant_coupling: float  # max over w of |P_ij| / |P_ii|, P = G_d K_d (sampled compensated)
    closed_loop_coupling: float  # max over w, i != j of |T_ij|, T the sampled closed loop
    closed_loop_radius: float  # spectral radius of the closed loop (< 1: stable)
    n_states: int

    @property
    def stable(self) -> bool:
        return self.closed_loop_radius < 1.0

    def to_dict(self) -> dict:
        return {"method": self.method, "plant_coupling": self.plant_coupling,
                "closed_loop_coupling": self.closed_loop_coupling,
                "closed_loop_spectral_radius": self.closed_loop_radius,
                "stable": self.stable, "n_states": self.n_states}


def _row_coupling(P: np.ndarray) -> float:
    tiny = 1e-300
    r12 = np.abs(P[:, 0, 1]) / np.maximum(np.abs(P[:, 0, 0]), tiny)
    r21 = np.abs(P[:, 1, 0]) / np.maximum(np.abs(P[:, 1, 1]), tiny)
    return float(max(np.max(r12), np.max(r21)))


def measure_method(plant: Plant, d12: TransferFunction, c: TransferFunction, ts: float,
                   pis: tuple[PiGains, PiGains], *, method: str,
                   w: np.ndarray) -> tuple[MethodReport, StateSpace]:
    """Sample K by ``method`` and measure the decoupling it leaves (returns report, K_d)."""
    kd = discretise_compensator(d12, c, ts, method=method)
    gd = plant_zoh(plant, ts)
    P = ss_response(gd, w) @ ss_response(kd, w)
    cl = closed_loop(gd, kd, pis)
    T = ss_response(cl, w)
    clc = float(max(np.max(np.abs(T[:, 0, 1])), np.max(np.abs(T[:, 1, 0]))))
    rep = MethodReport(method, _row_coupling(P), clc, spectral_radius(cl), kd.A.shape[0])
    return rep, kd


def compare_methods(plant: Plant, d12: TransferFunction, c: TransferFunction, ts: float,
                    pis: tuple[PiGains, PiGains], *, methods=METHODS, w: np.ndarray
                    ) -> tuple[MethodReport, StateSpace, list[MethodReport]]:
    """Measure every method; choose the stable one with the least closed-loop coupling.

    Ties (within 1 %) go to the smaller sampled compensated-plant coupling. Returns the chosen
    report, its discrete compensator and all reports.
    """
    reports, systems = [], {}
    for m in methods:
        rep, kd = measure_method(plant, d12, c, ts, pis, method=m, w=w)
        reports.append(rep)
        systems[m] = kd
    stable = [r for r in reports if r.stable and np.all(np.abs(np.linalg.eigvals(
        systems[r.method].A)) < 1.0)]
    if not stable:
        raise DesignError("no discretisation of the compensator gives a stable sampled loop")
    best_cl = min(r.closed_loop_coupling for r in stable)
    near = [r for r in stable if r.closed_loop_coupling <= 1.01 * best_cl + 1e-12]
    best = min(near, key=lambda r: r.plant_coupling)
    return best, systems[best.method], reports
