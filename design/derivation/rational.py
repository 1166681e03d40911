"""Exact rational-function algebra on :class:`chairpilot.runtime.lti.TransferFunction`.

Sums, products and quotients of SISO transfer functions are formed on their coefficient
polynomials (``numpy.convolve`` / ``numpy.polyadd``) and then cleared of common pole-zero
factors. Plain polynomial arithmetic is the natural tool here: the entries of a 2x2 chair model
are low-order polynomials with real coefficients, the results must be exported as coefficient
lists, and a symbolic engine (CasADi SX) cannot factor or cancel polynomials. CasADi is used in
:mod:`chairpilot.design.derivation.decoupling` as an independent symbolic-numeric cross-check of the same algebra.

Two kinds of cancellation are offered:

* :func:`cancel_common` removes factors that are common up to round-off (``rtol`` ~ 1e-6); it
  does not change the function, only its representation.
* :func:`cancel_pair` replaces one *nearly* coinciding pole-zero pair (s - z)/(s - p) by its
  value at s = 0, z/p, which changes the function slightly but keeps its DC gain. The
  reduction stage (:mod:`chairpilot.design.derivation.reduction`) decides which pairs to cancel and reports the error.

Example
-------
>>> from chairpilot.runtime.lti import TransferFunction as TF
>>> g = TF.from_coeffs([1.0], [1.0, 1.0])
>>> h = mul(g, div(TF.from_coeffs([1.0, 1.0], [1.0]), g))   # (s+1) g / g ... = s+1 over 1
>>> [round(x, 9) for x in h.num], h.den
([1.0, 1.0], (1.0,))
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chairpilot.runtime.lti import TransferFunction

__all__ = [
    "ROOT_RTOL",
    "tf",
    "from_zpk",
    "zpk",
    "add",
    "sub",
    "mul",
    "div",
    "neg",
    "inv",
    "is_identically_zero",
    "cancel_common",
    "cancel_pair",
    "PoleZeroPair",
    "near_pairs",
    "freqresp",
    "bode_gain",
]

#: relative distance under which a pole and a zero count as the same root (round-off level)
ROOT_RTOL = 1e-6
#: a numerator coefficient below this fraction of the largest one is treated as zero
_COEF_RTOL = 1e-12


def tf(num, den) -> TransferFunction:
    """A transfer function from coefficient lists in descending powers of s."""
    return TransferFunction.from_coeffs(num, den)


def _clean(num: np.ndarray, den: np.ndarray) -> TransferFunction:
    """Drop leading numerator coefficients that are round-off relative to the rest."""
    num = np.atleast_1d(np.asarray(num, dtype=float))
    scale = np.max(np.abs(num)) if num.size else 0.0
    if scale > 0:
        num = np.where(np.abs(num) < _COEF_RTOL * scale, 0.0, num)
    return TransferFunction.from_coeffs(num, den)


def is_identically_zero(g: TransferFunction) -> bool:
    """True when the numerator is the zero polynomial."""
    return bool(np.all(g.num_array == 0.0))


def neg(g: TransferFunction) -> TransferFunction:
    """-g."""
    return TransferFunction.from_coeffs(-g.num_array, g.den_array)


def mul(f: TransferFunction, g: TransferFunction, *, cancel: bool = True) -> TransferFunction:
    """f * g, with common factors cleared when ``cancel``."""
    h = TransferFunction.from_coeffs(np.convolve(f.num_array, g.num_array),
                                     np.convolve(f.den_array, g.den_array))
    return cancel_common(h) if cancel else h


def inv(g: TransferFunction) -> TransferFunction:
    """1 / g (raises ``ZeroDivisionError`` for g identically zero)."""
    if is_identically_zero(g):
        raise ZeroDivisionError("inverse of the zero transfer function")
    return TransferFunction.from_coeffs(g.den_array, g.num_array)


def div(f: TransferFunction, g: TransferFunction, *, cancel: bool = True) -> TransferFunction:
    """f / g, with common factors cleared when ``cancel``."""
    return mul(f, inv(g), cancel=cancel)


def add(f: TransferFunction, g: TransferFunction, *, cancel: bool = True) -> TransferFunction:
    """f + g over the least common denominator, common factors cleared when ``cancel``.

    Denominator roots shared by f and g (e.g. the (1 + 0.2 s) of g21 and g22) are found on the
    separate denominators, where they are simple and accurate, and enter the common
    denominator once; cancelling them afterwards on a double root would be less precise.
    """
    if is_identically_zero(f):
        return g
    if is_identically_zero(g):
        return f
    pf, pg = f.poles(), g.poles()
    shared = []
    if pf.size and pg.size:
        iz, ip = _match(pf, pg, ROOT_RTOL)
        shared = [pf[i] for i in iz]
    common = _real_poly(shared)
    df = np.polydiv(f.den_array, common)[0]  # f.den / common (exact up to round-off)
    dg = np.polydiv(g.den_array, common)[0]
    num = np.polyadd(np.convolve(f.num_array, dg), np.convolve(g.num_array, df))
    h = _clean(num, np.convolve(np.convolve(df, dg), common))
    return cancel_common(h) if cancel else h


def sub(f: TransferFunction, g: TransferFunction, *, cancel: bool = True) -> TransferFunction:
    """f - g."""
    return add(f, neg(g), cancel=cancel)


# --------------------------------------------------------------------------- zpk form

def zpk(g: TransferFunction) -> tuple[np.ndarray, np.ndarray, float]:
    """(zeros, poles, k) with g = k prod(s - z) / prod(s - p) (k: ratio of leading coefficients)."""
    return g.zeros(), g.poles(), float(g.num_array[0] / g.den_array[0])


def _real_poly(roots) -> np.ndarray:
    roots = np.asarray(roots, dtype=complex)
    return np.real(np.poly(roots)) if roots.size else np.array([1.0])


def from_zpk(zeros, poles, k: float) -> TransferFunction:
    """k prod(s - z) / prod(s - p); complex roots must come in conjugate pairs."""
    return TransferFunction.from_coeffs(k * _real_poly(zeros), _real_poly(poles))


def _match(zeros: np.ndarray, poles: np.ndarray, rtol: float) -> tuple[list[int], list[int]]:
    """Greedy closest-first matching of zeros to poles within ``rtol`` (relative distance)."""
    pairs = []
    for i, z in enumerate(zeros):
        for j, p in enumerate(poles):
            d = abs(z - p) / max(abs(p), abs(z), 1e-12)
            if d <= rtol:
                pairs.append((d, i, j))
    pairs.sort()
    used_z, used_p = [], []
    for _, i, j in pairs:
        if i not in used_z and j not in used_p:
            used_z.append(i)
            used_p.append(j)
    return used_z, used_p


def _reference_point(g: TransferFunction) -> complex:
    """A point away from every pole and zero, to pin the gain after cancelling roots."""
    roots = np.concatenate([g.zeros(), g.poles(), [1.0]])
    scale = float(np.exp(np.mean(np.log(np.abs(roots[np.abs(roots) > 0]) + 1e-300))))
    return complex(0.37 * scale, 1.13 * scale)


def cancel_common(g: TransferFunction, *, rtol: float = ROOT_RTOL) -> TransferFunction:
    """Remove pole-zero factors common up to ``rtol``; the function itself is unchanged.

    The gain is pinned at a reference point away from every root, so the result agrees with
    ``g`` there to round-off.
    """
    if is_identically_zero(g):
        return TransferFunction.from_coeffs([0.0], [1.0])
    zeros, poles = g.zeros(), g.poles()
    if zeros.size == 0 or poles.size == 0:
        return g
    iz, ip = _match(zeros, poles, rtol)
    if not iz:
        return g
    keep_z = np.delete(zeros, iz)
    keep_p = np.delete(poles, ip)
    s0 = _reference_point(g)
    h = from_zpk(keep_z, keep_p, 1.0)
    k = g(s0) / h(s0)
    return TransferFunction.from_coeffs(float(np.real(k)) * h.num_array, h.den_array)


@dataclass(frozen=True)
class PoleZeroPair:
    """A nearly coinciding zero z and pole p; ``distance`` = |z - p| / max(|z|, |p|)."""

    zero: complex
    pole: complex
    distance: float

    def to_dict(self) -> dict:
        return {"zero": [self.zero.real, self.zero.imag], "pole": [self.pole.real, self.pole.imag],
                "distance": self.distance}


def near_pairs(g: TransferFunction, *, rtol: float) -> list[PoleZeroPair]:
    """Zero-pole pairs of ``g`` closer than ``rtol`` (closest first; one root in one pair).

    Complex roots are only paired with complex roots of the upper half-plane (their conjugates
    follow), real with real.
    """
    zeros, poles = g.zeros(), g.poles()
    out = []
    for kind in ("real", "complex"):
        def sel(r):
            if kind == "real":
                return r[np.abs(r.imag) <= 1e-9 * np.maximum(1.0, np.abs(r))].real + 0j
            return r[r.imag > 1e-9 * np.maximum(1.0, np.abs(r))]
        zs, ps = sel(zeros), sel(poles)
        iz, ip = _match(zs, ps, rtol)
        for i, j in zip(iz, ip):
            out.append(PoleZeroPair(complex(zs[i]), complex(ps[j]),
                                    float(abs(zs[i] - ps[j]) / max(abs(zs[i]), abs(ps[j])))))
    return sorted(out, key=lambda q: q.distance)


def cancel_pair(g: TransferFunction, pair: PoleZeroPair) -> TransferFunction:
    """Replace (s - z)/(s - p) (and its conjugate for a complex pair) by its DC value.

    The DC gain of ``g`` is kept exactly; a zero or pole at s = 0 is never cancelled this way.
    """
    if abs(pair.zero) == 0 or abs(pair.pole) == 0:
        raise ValueError("cannot cancel a root at s = 0 by its DC value")
    zeros, poles, k = zpk(g)
    rz = [pair.zero] + ([pair.zero.conjugate()] if abs(pair.zero.imag) > 0 else [])
    rp = [pair.pole] + ([pair.pole.conjugate()] if abs(pair.pole.imag) > 0 else [])
    for r in rz:
        zeros = np.delete(zeros, int(np.argmin(np.abs(zeros - r))))
    for r in rp:
        poles = np.delete(poles, int(np.argmin(np.abs(poles - r))))
    factor = np.real(np.prod(rz) / np.prod(rp))  # value of prod(s - z)/prod(s - p) at s = 0
    return from_zpk(zeros, poles, k * float(factor))


# --------------------------------------------------------------------------- evaluation

def freqresp(g: TransferFunction, w) -> np.ndarray:
    """Complex frequency response g(j w) on the grid ``w`` [rad/s]."""
    return g(1j * np.asarray(w, dtype=float))


def bode_gain(g: TransferFunction) -> float:
    """Low-frequency (Bode) gain: DC gain, or lim s^n g(s) when g has n zeros at s = 0."""
    num = g.num_array
    nz = 0
    while nz < len(num) - 1 and num[len(num) - 1 - nz] == 0.0:
        nz += 1
    return float(num[len(num) - 1 - nz] / g.den_array[-1])
