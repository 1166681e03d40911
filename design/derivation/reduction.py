"""Automatic model reduction of high-order entries (the drive-level model), with its error reported.

The exact P0_22 = det G0 / g11 and c = -P0_21 / P0_22 are of higher order than the paper's
printed forms; the paper reduces them by cancelling nearly coinciding poles and zeros. Two
reductions are computed here and the better one (smaller relative H-infinity error, ties to the
lower order) is kept:

* **pole-zero cancellation** (:func:`cancel_near_pairs`): every zero/pole pair closer than
  ``rtol`` (relative distance |z - p| / max(|z|, |p|)) is replaced by its DC value z/p, closest
  pair first, as long as the accumulated relative H-infinity error stays below ``max_error``.
  The DC gain is kept exactly (the paper's printed forms drop these factors; see the audit).
* **balanced truncation** (:func:`balanced_truncation`, square-root method with scipy's
  Lyapunov solver; python-control's ``balred`` needs slycot, which is not a dependency) to the
  same order, with the DC gain matched by a static correction.

The error is measured on a frequency grid: ``hinf_rel`` = max |G - Gr| / max |G| (relative
H-infinity norm of the error), ``max_pointwise_rel`` = max |G - Gr| / |G|, ``dc_rel`` = relative
DC-gain error.

Example
-------
>>> from chairpilot.design.derivation.rational import tf
>>> g = tf([1.0, 2.01], [1.0, 5.0, 6.0])          # (s + 2.01) / ((s + 2)(s + 3))
>>> r = reduce(g, rtol=0.02)
>>> len(r.reduced.den) - 1, r.method        # both reach order 1; truncation's error is smaller
(1, 'balanced truncation')
>>> [(a["method"], round(a["error"]["hinf_rel"], 4)) for a in r.alternatives]
[('pole-zero cancellation', 0.003), ('balanced truncation', 0.0009)]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from chairpilot.runtime.lti import TransferFunction, tf_to_ss

from chairpilot.design.derivation import rational as ra
from chairpilot.design.errors import DesignError

__all__ = [
    "DEFAULT_RTOL",
    "DEFAULT_MAX_ERROR",
    "ReductionError",
    "Reduction",
    "reduction_error",
    "cancel_near_pairs",
    "balanced_truncation",
    "reduce",
]

#: pole-zero pairs closer than this relative distance are candidates for cancellation
DEFAULT_RTOL = 0.02
#: largest accepted relative H-infinity error of a reduced model
DEFAULT_MAX_ERROR = 0.05

_GRID = np.logspace(-3, 3, 600)


@dataclass(frozen=True)
class ReductionError:
    """Error introduced by a reduction, measured on a frequency grid [rad/s]."""

    hinf_rel: float
    max_pointwise_rel: float
    dc_rel: float

    def to_dict(self) -> dict:
        return {"hinf_rel": self.hinf_rel, "max_pointwise_rel": self.max_pointwise_rel,
                "dc_rel": self.dc_rel}


def reduction_error(exact: TransferFunction, reduced: TransferFunction, *,
                    w: np.ndarray | None = None) -> ReductionError:
    """Relative H-infinity, pointwise and DC errors of ``reduced`` against ``exact``."""
    w = _GRID if w is None else np.asarray(w, dtype=float)
    s = 1j * w
    ge, gr = exact(s), reduced(s)
    err = np.abs(ge - gr)
    peak = float(np.max(np.abs(ge)))
    dce, dcr = ra.bode_gain(exact), ra.bode_gain(reduced)
    return ReductionError(
        hinf_rel=float(np.max(err) / peak) if peak > 0 else 0.0,
        max_pointwise_rel=float(np.max(err / np.maximum(np.abs(ge), 1e-300))),
        dc_rel=float(abs(dcr - dce) / abs(dce)) if dce != 0 else float(abs(dcr)))


@dataclass(frozen=True)
class Reduction:
    """A reduced model, the exact one it came from, how, and the error introduced."""

    exact: TransferFunction
    reduced: TransferFunction
    method: str
    error: ReductionError
    rtol: float
    max_error: float
    cancelled: tuple[ra.PoleZeroPair, ...] = ()
    alternatives: tuple[dict, ...] = field(default=())

    @property
    def order(self) -> int:
        return len(self.reduced.den) - 1

    def to_dict(self) -> dict:
        return {"method": self.method, "rtol": self.rtol, "max_error": self.max_error,
                "exact_order": len(self.exact.den) - 1, "reduced_order": self.order,
                "cancelled": [p.to_dict() for p in self.cancelled],
                "error": self.error.to_dict(), "alternatives": list(self.alternatives)}


def cancel_near_pairs(g: TransferFunction, *, rtol: float = DEFAULT_RTOL,
                      max_error: float = DEFAULT_MAX_ERROR
                      ) -> tuple[TransferFunction, tuple[ra.PoleZeroPair, ...]]:
    """Cancel nearly coinciding pole-zero pairs closest first (DC gain kept).

    A pair is cancelled only when the reduced model's relative H-infinity error against ``g``
    stays at most ``max_error``. Returns the reduced function and the pairs cancelled.
    """
    current, done = ra.cancel_common(g), []
    while True:
        candidates = [p for p in ra.near_pairs(current, rtol=rtol)
                      if abs(p.zero) > 0 and abs(p.pole) > 0]
        progressed = False
        for pair in candidates:
            trial = ra.cancel_pair(current, pair)
            if reduction_error(g, trial).hinf_rel <= max_error:
                current, progressed = trial, True
                done.append(pair)
                break
        if not progressed:
            return current, tuple(done)


def balanced_truncation(g: TransferFunction, order: int) -> TransferFunction:
    """Square-root balanced truncation of a stable SISO ``g`` to ``order`` states, DC matched.

    The truncated model is scaled to the exact DC gain (like :func:`cancel_near_pairs`); the
    feed-through is not touched, so a strictly proper model stays strictly proper (its relative
    degree may still drop, which :func:`reduce` counts against it).
    """
    from scipy import linalg

    n = len(g.den) - 1
    if order >= n:
        return g
    ss = tf_to_ss(g)
    A, B, C, D = ss.A, ss.B, ss.C, ss.D
    if np.any(np.linalg.eigvals(A).real >= 0):
        raise ValueError("balanced truncation needs a stable model")
    P = linalg.solve_continuous_lyapunov(A, -B @ B.T)
    Q = linalg.solve_continuous_lyapunov(A.T, -C.T @ C)
    Lp = linalg.cholesky((P + P.T) / 2 + 1e-300 * np.eye(n), lower=True)
    Lq = linalg.cholesky((Q + Q.T) / 2 + 1e-300 * np.eye(n), lower=True)
    U, hsv, Vt = linalg.svd(Lq.T @ Lp)
    S = np.diag(hsv[:order] ** -0.5)
    T = Lp @ Vt[:order].T @ S  # n x r
    Ti = S @ U[:, :order].T @ Lq.T  # r x n
    Ar, Br, Cr = Ti @ A @ T, Ti @ B, C @ T
    dc_exact = g.dcgain()
    if order == 0:
        return TransferFunction.from_coeffs([dc_exact], [1.0])
    red = TransferFunction.from_coeffs(_ss_numerator(Ar, Br, Cr, float(D[0, 0])),
                                       np.real(np.poly(Ar)))
    dc_red = red.dcgain()
    if dc_red == 0.0 or not np.isfinite(dc_red):
        return red
    return TransferFunction.from_coeffs(red.num_array * (dc_exact / dc_red), red.den_array)


def _ss_numerator(A, B, C, d: float) -> np.ndarray:
    """Numerator polynomial of C (sI - A)^-1 B + d (SISO), via det(sI - A + B C) identity."""
    n = A.shape[0]
    den = np.real(np.poly(A))
    # C (sI - A)^-1 B = det(sI - A + B C) / det(sI - A) - 1
    strictly = np.real(np.poly(A - B @ C)) - den
    num = strictly + d * den
    return num if n else np.array([d])


def reduce(g: TransferFunction, *, rtol: float = DEFAULT_RTOL,
           max_error: float = DEFAULT_MAX_ERROR, name: str = "model",
           source: str = "<model>") -> Reduction:
    """Reduce ``g`` automatically and report the error introduced (see the module docstring).

    Raises
    ------
    DesignError
        when the exact model is unstable or the reduced model would be unstable.
    """
    exact = ra.cancel_common(g)
    if len(exact.den) > 1 and np.any(exact.poles().real >= 0):
        raise DesignError(f"{name} of {source} is unstable (pole at s = "
                          f"{exact.poles()[np.argmax(exact.poles().real)].real:.4g}); "
                          "it cannot be reduced or used in a decoupled loop")
    pz, pairs = cancel_near_pairs(exact, rtol=rtol, max_error=max_error)
    pz_err = reduction_error(exact, pz)
    best = Reduction(exact, pz, "pole-zero cancellation" if pairs else "none (exact)", pz_err,
                     rtol, max_error, pairs)
    alternatives = [{"method": best.method, "order": best.order, "error": pz_err.to_dict()}]
    order = best.order
    n = len(exact.den) - 1
    # balanced truncation to the same order (skip when nothing was cancelled)
    if order < n:
        try:
            bt = balanced_truncation(exact, order)
            bt_err = reduction_error(exact, bt)
            alternatives.append({"method": "balanced truncation", "order": order,
                                 "error": bt_err.to_dict()})
            stable_bt = len(bt.den) == 1 or bool(np.all(bt.poles().real < 0))
            # the truncation must keep the high-frequency roll-off (relative degree) and win
            # clearly on both error measures to replace the structure-preserving cancellation
            if (stable_bt and bt.relative_degree == exact.relative_degree
                    and bt_err.hinf_rel < 0.5 * pz_err.hinf_rel
                    and bt_err.max_pointwise_rel <= pz_err.max_pointwise_rel):
                best = Reduction(exact, bt, "balanced truncation", bt_err, rtol, max_error, ())
        except (ValueError, np.linalg.LinAlgError) as exc:
            alternatives.append({"method": "balanced truncation", "order": order,
                                 "failed": f"{exc.__class__.__name__}: {exc}"})
    r = best.reduced
    if len(r.den) > 1 and np.any(r.poles().real >= 0):
        raise DesignError(f"the reduced {name} of {source} is unstable; refusing the design")
    return Reduction(exact, r, best.method, best.error, rtol, max_error, best.cancelled,
                     tuple(alternatives))
