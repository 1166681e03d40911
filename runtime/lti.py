"""Small linear-time-invariant toolkit in numpy only (the runtime may not import scipy/control).

Transfer functions are stored as coefficient tuples in descending powers of s. The realisations
here serve the simulated chair (exact sampling between periods) and the runtime's discrete
filters; the design stage does its heavier algebra in :mod:`design`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "TransferFunction",
    "StateSpace",
    "tf_to_ss",
    "mimo_tf_to_ss",
    "expm",
    "c2d_zoh",
]


def _trim(c: np.ndarray) -> np.ndarray:
    c = np.atleast_1d(np.asarray(c, dtype=float))
    nz = np.flatnonzero(c != 0.0)
    return c[nz[0]:] if nz.size else np.zeros(1)


@dataclass(frozen=True)
class TransferFunction:
    """A SISO rational function num(s)/den(s), coefficients in descending powers of s."""

    num: tuple[float, ...]
    den: tuple[float, ...]

    @classmethod
    def from_coeffs(cls, num, den) -> "TransferFunction":
        n, d = _trim(num), _trim(den)
        if not np.all(np.isfinite(n)) or not np.all(np.isfinite(d)):
            raise ValueError("coefficients must be finite")
        if d.size == 1 and d[0] == 0.0:
            raise ValueError("denominator is identically zero")
        # normalise so that the leading denominator coefficient is 1
        lead = d[0]
        return cls(tuple((n / lead).tolist()), tuple((d / lead).tolist()))

    @property
    def num_array(self) -> np.ndarray:
        return np.asarray(self.num, dtype=float)

    @property
    def den_array(self) -> np.ndarray:
        return np.asarray(self.den, dtype=float)

    @property
    def is_zero(self) -> bool:
        return bool(np.all(self.num_array == 0.0))

    @property
    def relative_degree(self) -> int:
        if self.is_zero:
            return 10**6
        return (len(self.den) - 1) - (len(self.num) - 1)

    @property
    def is_proper(self) -> bool:
        return self.relative_degree >= 0

    def __call__(self, s):
        s = np.asarray(s)
        return np.polyval(self.num_array, s) / np.polyval(self.den_array, s)

    def poles(self) -> np.ndarray:
        return np.roots(self.den_array) if len(self.den) > 1 else np.zeros(0, complex)

    def zeros(self) -> np.ndarray:
        return np.roots(self.num_array) if len(self.num) > 1 else np.zeros(0, complex)

    def dcgain(self) -> float:
        return float(np.real(self(0.0)))

    def to_dict(self) -> dict:
        return {"num": list(self.num), "den": list(self.den)}


@dataclass(frozen=True)
class StateSpace:
    """x' = A x + B u, y = C x + D u (continuous) or x(k+1) = A x(k) + B u(k) (discrete)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    dt: float | None = None  # None: continuous

    @property
    def n_states(self) -> int:
        return self.A.shape[0]


def tf_to_ss(g: TransferFunction) -> StateSpace:
    """Controllable canonical realisation of a proper SISO transfer function."""
    if not g.is_proper:
        raise ValueError("transfer function is improper")
    den = g.den_array / g.den_array[0]
    n = len(den) - 1
    num = np.zeros(n + 1)
    gnum = g.num_array / g.den_array[0]
    if not g.is_zero:
        num[n + 1 - len(gnum):] = gnum
    d = num[0]
    if n == 0:
        return StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[d]]))
    c = num[1:] - d * den[1:]
    A = np.zeros((n, n))
    A[0, :] = -den[1:]
    A[1:, :-1] = np.eye(n - 1)
    B = np.zeros((n, 1))
    B[0, 0] = 1.0
    return StateSpace(A, B, c.reshape(1, n), np.array([[d]]))


def mimo_tf_to_ss(entries: list[list[TransferFunction]]) -> StateSpace:
    """Realise a p x m matrix of transfer functions (one block per entry, not minimal)."""
    p, m = len(entries), len(entries[0])
    blocks = [[tf_to_ss(entries[i][j]) for j in range(m)] for i in range(p)]
    n = sum(b.n_states for row in blocks for b in row)
    A = np.zeros((n, n))
    B = np.zeros((n, m))
    C = np.zeros((p, n))
    D = np.zeros((p, m))
    k = 0
    for i in range(p):
        for j in range(m):
            b = blocks[i][j]
            r = b.n_states
            A[k:k + r, k:k + r] = b.A
            B[k:k + r, j] = b.B[:, 0]
            C[i, k:k + r] = b.C[0]
            D[i, j] = b.D[0, 0]
            k += r
    return StateSpace(A, B, C, D)


def expm(M: np.ndarray) -> np.ndarray:
    """Matrix exponential by scaling and squaring with a degree-12 Taylor series."""
    M = np.asarray(M, dtype=float)
    if M.size == 0:
        return np.zeros_like(M)
    norm = np.linalg.norm(M, 1)
    s = max(0, int(np.ceil(np.log2(norm))) + 1) if norm > 0.5 else 0
    X = M / (2.0**s)
    E = np.eye(M.shape[0])
    term = np.eye(M.shape[0])
    for k in range(1, 13):
        term = term @ X / k
        E = E + term
    for _ in range(s):
        E = E @ E
    return E


def c2d_zoh(sys: StateSpace, ts: float) -> StateSpace:
    """Exact zero-order-hold sampling of a continuous state-space model."""
    n, m = sys.B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = sys.A * ts
    M[:n, n:] = sys.B * ts
    E = expm(M)
    return StateSpace(E[:n, :n], E[:n, n:], sys.C.copy(), sys.D.copy(), dt=ts)
