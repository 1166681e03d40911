"""The uncertainty family of chair plants around the nominal model, and its sampling.

Default family: every entry g_ij = K * prod(1 + tau_z s) / prod(1 + tau_p s) has its Bode gain K
scaled by (1 +- gain) and each time constant (real root, or 1/omega_n of a complex pair) scaled
by (1 +- time_constant), independently. A point of the family is a vector ``x`` in [-1, 1]^n;
the corners are the sign vectors. With explicit bounds G1 (lower) and G2 (upper) in the model
file, each entry interpolates its coefficients between the two (one parameter per entry,
``x = -1`` is G1, ``x = +1`` is G2).

:func:`family_plants` is the one way plants are drawn from a family (seeded corners, then seeded
samples, optionally after the nominal plant), and :func:`design_family` the family of a design
artefact (its typed ``uncertainty``).

numpy only: the simulated chair samples plants from here, and so does the design stage.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> m = load_model()
>>> fam = PlantFamily(m.plant, m.uncertainty)
>>> plants = family_plants(fam, n_corners=3, n_samples=2, seed=0, include_nominal=True)
>>> len(plants), plants[0] == m.plant
(6, True)
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from chairpilot.runtime.lti import TransferFunction
from chairpilot.runtime.model import ENTRY_NAMES, Plant, Uncertainty

if TYPE_CHECKING:
    from chairpilot.runtime.artefact import DriveDesign

__all__ = ["PlantFamily", "family_plants", "design_family"]

_ROOT_TOL = 1e-9


def _group_roots(roots: np.ndarray) -> list[np.ndarray]:
    """Split roots into real singletons and conjugate pairs (each group scaled together)."""
    groups, used = [], np.zeros(len(roots), bool)
    for i, r in enumerate(roots):
        if used[i]:
            continue
        used[i] = True
        if abs(r.imag) > _ROOT_TOL * max(1.0, abs(r)):
            j = next(k for k in range(len(roots)) if not used[k] and abs(roots[k] - r.conj())
                     <= 1e-6 * max(1.0, abs(r)))
            used[j] = True
            groups.append(np.array([r, roots[j]]))
        else:
            groups.append(np.array([r.real + 0j]))
    return groups


@dataclass(frozen=True)
class _BodeForm:
    gain: float  # Bode gain K (DC gain, or leading low-frequency gain when zeros sit at s = 0)
    zero_groups: tuple[np.ndarray, ...]
    pole_groups: tuple[np.ndarray, ...]
    n_origin_zeros: int

    @classmethod
    def of(cls, g: TransferFunction) -> "_BodeForm":
        zeros, poles = g.zeros(), g.poles()
        origin = np.abs(zeros) < _ROOT_TOL
        nz = int(origin.sum())
        zeros = zeros[~origin]
        # K = lim s->0 G(s) / s^nz = (num coefficient of s^nz) / (den constant)
        num, den = g.num_array, g.den_array
        gain = num[len(num) - 1 - nz] / den[-1]
        return cls(float(gain), tuple(_group_roots(zeros)), tuple(_group_roots(poles)), nz)

    @property
    def n_params(self) -> int:
        return 1 + len(self.pole_groups) + len(self.zero_groups)

    def build(self, gain_scale: float, pole_scales, zero_scales) -> TransferFunction:
        """Scale K, and every time constant (tau -> tau * scale, so the root -> root / scale)."""
        def poly(groups, scales):
            p = np.array([1.0])
            for grp, sc in zip(groups, scales):
                for r in grp:
                    p = np.convolve(p, [-sc / r, 1.0])  # (1 + tau*sc*s), root r' = r / sc
            return np.real(p)
        num = poly(self.zero_groups, zero_scales)
        num = np.concatenate([num, np.zeros(self.n_origin_zeros)])
        den = poly(self.pole_groups, pole_scales)
        return TransferFunction.from_coeffs(self.gain * gain_scale * num, den)


class PlantFamily:
    """The plant family of a model: corners, seeded samples, any point by its parameters."""

    def __init__(self, nominal: Plant, uncertainty: Uncertainty):
        self.nominal = nominal
        self.uncertainty = uncertainty
        self.explicit = uncertainty.lower is not None and uncertainty.upper is not None
        if self.explicit:
            self._sizes = [1, 1, 1, 1]
        else:
            self._forms = [_BodeForm.of(getattr(nominal, n)) for n in ENTRY_NAMES]
            self._sizes = [f.n_params for f in self._forms]

    @property
    def n_params(self) -> int:
        return int(sum(self._sizes))

    def plant_at(self, x) -> Plant:
        """The plant at parameter vector ``x`` in [-1, 1]^n_params (0 is nominal)."""
        x = np.clip(np.asarray(x, dtype=float), -1.0, 1.0)
        if x.shape != (self.n_params,):
            raise ValueError(f"expected {self.n_params} family parameters, got {x.shape}")
        if self.explicit:
            lo, hi = self.uncertainty.lower, self.uncertainty.upper
            out = []
            for k, name in enumerate(ENTRY_NAMES):
                a, b = getattr(lo, name), getattr(hi, name)
                t = 0.5 * (x[k] + 1.0)
                out.append(TransferFunction.from_coeffs(
                    *_mix(a.num_array, b.num_array, t, a.den_array, b.den_array)))
            return Plant(*out)
        entries, k = [], 0
        ug, ut = self.uncertainty.gain, self.uncertainty.time_constant
        for form in self._forms:
            xs = x[k:k + form.n_params]
            k += form.n_params
            npol = len(form.pole_groups)
            entries.append(form.build(1.0 + ug * xs[0], 1.0 + ut * xs[1:1 + npol],
                                      1.0 + ut * xs[1 + npol:]))
        return Plant(*entries)

    def corner_parameters(self) -> np.ndarray:
        """All 2^n sign vectors (n_corners, n_params)."""
        return np.array(list(itertools.product((-1.0, 1.0), repeat=self.n_params)))

    def sample_parameters(self, n: int, *, seed: int = 0) -> np.ndarray:
        """``n`` seeded uniform samples of the parameter box (n, n_params)."""
        return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n, self.n_params))

    def corners(self, *, limit: int | None = None, seed: int = 0) -> Iterator[Plant]:
        """Corner plants; with ``limit``, a seeded subset of that many (all if fewer)."""
        xs = self.corner_parameters()
        if limit is not None and limit < len(xs):
            xs = xs[np.random.default_rng(seed).choice(len(xs), size=limit, replace=False)]
        return (self.plant_at(x) for x in xs)

    def samples(self, n: int, *, seed: int = 0) -> Iterator[Plant]:
        return (self.plant_at(x) for x in self.sample_parameters(n, seed=seed))


def family_plants(family: PlantFamily, *, n_corners: int, n_samples: int, seed: int,
                  include_nominal: bool = False) -> list[Plant]:
    """Plants of ``family``: [nominal,] ``n_corners`` corners, ``n_samples`` uniform samples.

    Parameters
    ----------
    family : PlantFamily
    n_corners : int
        a seeded subset of the corners (drawn with ``seed``; all of them if there are fewer).
    n_samples : int
        seeded uniform samples of the parameter box (drawn with ``seed + 1``).
    seed : int
    include_nominal : bool
        put the nominal plant first (evaluations report it as "nominal").

    Returns
    -------
    list of Plant, in that order (the same plants for the same arguments).
    """
    out = [family.nominal] if include_nominal else []
    if n_corners:
        out += list(family.corners(limit=n_corners, seed=seed))
    if n_samples:
        out += list(family.samples(n_samples, seed=seed + 1))
    return out


def design_family(design: "DriveDesign") -> PlantFamily:
    """The uncertainty family around a design's nominal plant (its ``uncertainty`` section; the
    default family when the artefact has none)."""
    unc = design.uncertainty if design.uncertainty is not None else Uncertainty()
    return PlantFamily(design.plant, unc)


def _mix(na, nb, t, da, db):
    """Coefficient-wise interpolation of two rational functions (padded to equal length)."""
    def pad(a, n):
        return np.concatenate([np.zeros(n - len(a)), a])
    nn, nd = max(len(na), len(nb)), max(len(da), len(db))
    # bring both to the same normalisation (constant denominator term = 1)
    sa, sb = da[-1], db[-1]
    num = (1 - t) * pad(na / sa, nn) + t * pad(nb / sb, nn)
    den = (1 - t) * pad(da / sa, nd) + t * pad(db / sb, nd)
    return num, den
