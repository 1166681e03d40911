"""Triangular decoupling and diagonalising precompensation of the 2x2 chair.

Hung & Anderson (1979): with D(s) = [[1, d12], [0, 1]], d12 = -g12/g11, the product
P0 = G0 D is lower triangular, P0 = [[g11, 0], [g21, det G0 / g11]]; with V(s) = [[1, 0], [c, 1]],
c = -P0_21 / P0_22, the compensated plant P_D = P0 V = diag(g11, P0_22) is diagonal, and the
compensator that goes in front of the chair is K = D V = [[1 + d12 c, d12], [c, 1]].

The algebra is exact rational arithmetic (:mod:`chairpilot.design.derivation.rational`); P0_22 is formed as
g22 + g21 d12 (which is det G0 / g11 without the extra common factors). An independent
symbolic derivation in CasADi SX (:func:`symbolic_check`) re-derives D, V, P0 and P_D from the
model entries and evaluates them, together with the exported rational d12 and c, on a frequency
grid; triangularity and diagonality are then measured, not assumed.

Refusals (docs/safety.md D2) raise :class:`chairpilot.design.errors.DesignError` naming the model file and the
entry: g11 identically zero or with a zero in the closed right half-plane (d12 unstable), an
improper d12 or c, a singular model (det G0 identically zero), P0_22 with a right-half-plane zero
(c unstable).

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> dec = decouple(load_model().plant, source="paper.toml")
>>> round(dec.d12.dcgain(), 4)
-0.0893
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chairpilot.runtime.lti import TransferFunction
from chairpilot.runtime.model import Plant

from chairpilot.design.derivation import rational as ra
from chairpilot.design.errors import DesignError

__all__ = [
    "Decoupling",
    "StructureCheck",
    "triangular_decoupler",
    "lower_triangular",
    "precompensator",
    "decouple",
    "compensator_entries",
    "frequency_grid",
    "plant_response",
    "structure_check",
    "symbolic_check",
]

#: a root with real part above -_RHP_TOL * max(1, |root|) counts as right-half-plane
_RHP_TOL = 1e-9


@dataclass(frozen=True)
class Decoupling:
    """The exact decoupling of one plant: d12, P0 = G0 D, c and P_D = diag(p11, p22)."""

    d12: TransferFunction
    p0_11: TransferFunction
    p0_21: TransferFunction
    p0_22: TransferFunction  # = det G0 / g11 (exact, possibly of high order)
    c: TransferFunction  # exact precompensator -P0_21 / P0_22

    @property
    def p11(self) -> TransferFunction:
        return self.p0_11

    @property
    def p22(self) -> TransferFunction:
        return self.p0_22


def _fmt_root(r: complex) -> str:
    if abs(r.imag) <= 1e-9 * max(1.0, abs(r)):
        return f"s = {r.real:.4g}"
    return f"s = {r.real:.4g} +- {abs(r.imag):.4g}j"


def _rhp(roots: np.ndarray) -> np.ndarray:
    roots = np.asarray(roots, dtype=complex)
    return roots[roots.real > -_RHP_TOL * np.maximum(1.0, np.abs(roots))]


def frequency_grid(*, ts: float | None = None, n: int = 400, w_min: float = 1e-2,
                   w_max: float = 1e3) -> np.ndarray:
    """A logarithmic frequency grid [rad/s]; with ``ts`` it ends just below Nyquist pi/ts."""
    if ts is not None:
        w_max = min(w_max, 0.999 * np.pi / ts)
    return np.logspace(np.log10(w_min), np.log10(w_max), n)


def triangular_decoupler(g: Plant, *, source: str = "<model>") -> TransferFunction:
    """d12 = -g12 / g11, which makes G D lower triangular.

    Parameters
    ----------
    g : Plant
        the 2x2 chair model (v [m/s], omega [rad/s] from the two inputs).
    source : str
        the model file's name, for error messages.

    Raises
    ------
    DesignError
        g11 identically zero, g11 with a closed-right-half-plane zero (d12 would be unstable),
        or d12 improper.
    """
    if ra.is_identically_zero(g.g11):
        raise DesignError(f"g11 in {source} is identically zero; the triangular decoupler "
                          "d12 = -g12/g11 does not exist")
    bad = _rhp(g.g11.zeros())
    if bad.size:
        raise DesignError(f"g11 in {source} has a right-half-plane zero at "
                          f"{_fmt_root(complex(bad[np.argmax(bad.real)]))}; the triangular "
                          "decoupler would be unstable")
    d12 = ra.neg(ra.div(g.g12, g.g11))
    if not d12.is_proper:
        raise DesignError(f"g12 and g11 in {source}: d12 = -g12/g11 is improper (relative degree "
                          f"{g.g12.relative_degree} of g12 < {g.g11.relative_degree} of g11)")
    return d12


def lower_triangular(g: Plant, d12: TransferFunction) -> tuple[TransferFunction, ...]:
    """P0 = G D as (P0_11, P0_21, P0_22); P0_12 = g11 d12 + g12 is zero by construction."""
    return g.g11, g.g21, ra.add(g.g22, ra.mul(g.g21, d12))


def precompensator(p0_21: TransferFunction, p0_22: TransferFunction, *,
                   source: str = "<model>") -> TransferFunction:
    """c = -P0_21 / P0_22, which makes P0 V diagonal.

    Raises
    ------
    DesignError
        P0_22 identically zero (singular model), P0_22 with a right-half-plane zero (c unstable)
        or c improper.
    """
    bad = _rhp(p0_22.zeros())
    if bad.size:
        raise DesignError(f"P0_22 = det G0/g11 of {source} has a right-half-plane zero at "
                          f"{_fmt_root(complex(bad[np.argmax(bad.real)]))}; the precompensator "
                          "c = -P0_21/P0_22 would be unstable")
    c = ra.neg(ra.div(p0_21, p0_22))
    if not c.is_proper:
        raise DesignError(f"g21 in {source}: the precompensator c = -P0_21/P0_22 is improper "
                          f"(relative degree {p0_21.relative_degree} of g21 < "
                          f"{p0_22.relative_degree} of det G0/g11)")
    return c


def _is_singular(g: Plant, p0_22: TransferFunction) -> bool:
    """det G0 / g11 vanishes (relative to g22 and g12 g21 / g11) on a frequency grid."""
    if ra.is_identically_zero(p0_22):
        return True
    w = frequency_grid(n=60)
    s = 1j * w
    scale = np.abs(g.g22(s)) + np.abs(g.g12(s) * g.g21(s) / g.g11(s))
    return bool(np.max(np.abs(p0_22(s)) / np.maximum(scale, 1e-300)) < 1e-9)


def decouple(g: Plant, *, source: str = "<model>") -> Decoupling:
    """Derive d12, P0 and c of a 2x2 plant (exact; no reduction). See the module docstring."""
    d12 = triangular_decoupler(g, source=source)
    p11, p21, p22 = lower_triangular(g, d12)
    if _is_singular(g, p22):
        raise DesignError(f"[plant] in {source} is singular (det G0 = g11 g22 - g12 g21 is "
                          "identically zero); the two velocities cannot be controlled "
                          "independently")
    c = precompensator(p21, p22, source=source)
    return Decoupling(d12=d12, p0_11=p11, p0_21=p21, p0_22=p22, c=c)


def compensator_entries(d12: TransferFunction, c: TransferFunction
                        ) -> list[list[TransferFunction]]:
    """K = D V = [[1 + d12 c, d12], [c, 1]] as a 2x2 list of transfer functions."""
    one = TransferFunction.from_coeffs([1.0], [1.0])
    return [[ra.add(one, ra.mul(d12, c)), d12], [c, one]]


def plant_response(g: Plant, w: np.ndarray) -> np.ndarray:
    """G(j w) as an array (len(w), 2, 2)."""
    s = 1j * np.asarray(w, dtype=float)
    out = np.empty((len(s), 2, 2), complex)
    for i, row in enumerate(g.entries):
        for j, e in enumerate(row):
            out[:, i, j] = e(s)
    return out


def _kv(d12: TransferFunction, c: TransferFunction, s: np.ndarray):
    n = len(s)
    D = np.zeros((n, 2, 2), complex)
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    V = D.copy()
    D[:, 0, 1] = d12(s)
    V[:, 1, 0] = c(s)
    return D, V


@dataclass(frozen=True)
class StructureCheck:
    """Measured structure of G D and G D V on a grid (relative off-diagonal magnitudes).

    ``upper`` = max |(G D)_12| / |(G D)_11|; ``coupling_12``, ``coupling_21`` = max over the
    grid of |P_ij| / |P_ii| for P = G D V (row ratios: the other channel's share at output i).
    """

    upper: float
    coupling_12: float
    coupling_21: float
    w_min: float
    w_max: float

    @property
    def coupling(self) -> float:
        return max(self.coupling_12, self.coupling_21)

    def to_dict(self) -> dict:
        return {"p0_12_rel": self.upper, "coupling_12": self.coupling_12,
                "coupling_21": self.coupling_21, "coupling": self.coupling,
                "w_range_rad_s": [self.w_min, self.w_max]}


def structure_check(g: Plant, d12: TransferFunction, c: TransferFunction, *,
                    w: np.ndarray | None = None) -> StructureCheck:
    """Measure how triangular G D and how diagonal G D V are over the frequency grid ``w``."""
    w = frequency_grid() if w is None else np.asarray(w, dtype=float)
    s = 1j * w
    G = plant_response(g, w)
    D, V = _kv(d12, c, s)
    P0 = G @ D
    P = P0 @ V
    tiny = 1e-300
    return StructureCheck(
        upper=float(np.max(np.abs(P0[:, 0, 1]) / np.maximum(np.abs(P0[:, 0, 0]), tiny))),
        coupling_12=float(np.max(np.abs(P[:, 0, 1]) / np.maximum(np.abs(P[:, 0, 0]), tiny))),
        coupling_21=float(np.max(np.abs(P[:, 1, 0]) / np.maximum(np.abs(P[:, 1, 1]), tiny))),
        w_min=float(w[0]), w_max=float(w[-1]))


def symbolic_check(g: Plant, d12: TransferFunction, c: TransferFunction, *,
                   w: np.ndarray | None = None) -> dict:
    """Independent CasADi derivation of D, V, P0, P_D, evaluated on the frequency grid.

    CasADi SX is real-valued, so a complex number a + jb is represented by the real 2x2 matrix
    [[a, -b], [b, a]] (an exact field isomorphism); s = j w becomes [[0, -w], [w, 0]], a
    polynomial in s becomes a matrix polynomial and a quotient n/d the product n d^-1 (these
    commute). From the model's coefficient lists the function derives symbolically
    d12 = -g12/g11, P0 = G D, c = -P0_21/P0_22 and P_D = P0 V, and, separately, the same
    products with the exported rational ``d12`` and ``c``. Returns the largest relative
    residuals over the grid:

    * ``sym_p0_12``, ``sym_pd_offdiag``: structure of the symbolic derivation (round-off level);
    * ``num_p0_12``, ``num_pd_offdiag``: structure obtained with the exported d12, c;
    * ``d12_mismatch``, ``c_mismatch``, ``p22_mismatch``: exported rational results against
      the symbolic ones.
    """
    import casadi as ca

    w = frequency_grid(n=200) if w is None else np.asarray(w, dtype=float)
    wsym = ca.SX.sym("w")
    S = ca.SX(2, 2)
    S[0, 1] = -wsym
    S[1, 0] = wsym
    eye = ca.SX.eye(2)

    def poly(coeffs):
        acc = ca.SX.zeros(2, 2)
        for a in coeffs:  # Horner in the matrix S
            acc = ca.mtimes(acc, S) + float(a) * eye
        return acc

    def rat(t: TransferFunction):
        return ca.mtimes(poly(t.num), ca.inv(poly(t.den)))

    def abs2(M):  # |a + jb|^2 of the representation [[a, -b], [b, a]]
        return M[0, 0] ** 2 + M[1, 0] ** 2

    g11, g12, g21, g22 = (rat(e) for e in (g.g11, g.g12, g.g21, g.g22))
    inv = ca.inv
    mm = ca.mtimes
    # symbolic derivation from the model entries
    d12s = -mm(g12, inv(g11))
    p0_11, p0_12 = g11, mm(g11, d12s) + g12
    p0_21, p0_22 = g21, mm(g21, d12s) + g22
    cs = -mm(p0_21, inv(p0_22))
    pd_21 = p0_21 + mm(p0_22, cs)
    # with the exported rational results
    d12n, cn = rat(d12), rat(c)
    n0_12 = mm(g11, d12n) + g12
    n0_22 = mm(g21, d12n) + g22
    npd_21 = g21 + mm(n0_22, cn)
    small = 1e-300
    outs = ca.vertcat(
        ca.sqrt(abs2(p0_12) / (abs2(p0_11) + small)),
        ca.sqrt(abs2(pd_21) / (abs2(p0_22) + small)),
        ca.sqrt(abs2(n0_12) / (abs2(g11) + small)),
        ca.sqrt(ca.fmax(abs2(n0_12) / (abs2(g11) + small), abs2(npd_21) / (abs2(n0_22) + small))),
        ca.sqrt(abs2(d12n - d12s) / (abs2(d12s) + small)),
        ca.sqrt(abs2(cn - cs) / (abs2(cs) + small)),
        ca.sqrt(abs2(n0_22 - p0_22) / (abs2(p0_22) + small)),
    )
    f = ca.Function("decoupling_residuals", [wsym], [outs])
    vals = np.asarray(f.map(len(w))(w.reshape(1, -1)))  # (7, len(w))
    names = ("sym_p0_12", "sym_pd_offdiag", "num_p0_12", "num_pd_offdiag", "d12_mismatch",
             "c_mismatch", "p22_mismatch")
    return {k: float(np.max(v)) for k, v in zip(names, vals)}
