"""The chair's 2x2 continuous drive model, sampled EXACTLY between periods (zero-order hold).

The chair's inputs are held constant over each period Ts (the motor controller's set-points), so
the exact discrete model of the continuous plant G(s) is its ZOH sampling: no integration error,
whatever Ts. ``y(k) = C x(k)`` is the measured (v [m/s], omega [rad/s]) at sample k, and
``x(k+1) = A x(k) + B sat(u(k))``: the input applied in period k shows up in the output of sample
k+1 (the plant is strictly proper).

A :class:`SampledPlant` holds one plant, or a stack of N plants of equal order (arrays with a
leading N axis), so that the evaluation can simulate the nominal chair and a whole family in one
vectorised call. numpy only; the simulated chair (``chairpilot.simulation.sim_chair``) and the design-stage
evaluation both use it.

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> m = load_model()
>>> p = SampledPlant.from_plant(m.plant, m.ts, u_max=m.limits.u_max)
>>> x = plant_init(p)
>>> y, x = plant_step(p, x, np.array([1.0, 0.0]))
>>> y.tolist()                      # nothing measured yet at sample 0
[0.0, 0.0]
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from chairpilot.runtime.lti import c2d_zoh, mimo_tf_to_ss
from chairpilot.runtime.model import Plant

__all__ = ["SampledPlant", "plant_init", "plant_step", "plant_output", "plant_next"]


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class SampledPlant:
    """Exact ZOH sampling of a 2-input 2-output chair plant (or a stack of N of them).

    Attributes
    ----------
    A : ndarray, (n, n) or (N, n, n)
    B : ndarray, (n, 2) or (N, n, 2)
    C : ndarray, (2, n) or (N, 2, n)
    D : ndarray, (2, 2) or (N, 2, 2); zero for the strictly proper chair (kept for completeness,
        the measured output does not feed through the input of the same sample)
    ts : float
        sampling period [s]
    u_max : ndarray, (2,)
        saturation of the chair's two inputs [input units]
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    ts: float
    u_max: np.ndarray

    @property
    def n_states(self) -> int:
        return int(self.A.shape[-1])

    @property
    def n_plants(self) -> int | None:
        """N for a stack, None for a single plant."""
        return int(self.A.shape[0]) if self.A.ndim == 3 else None

    @classmethod
    def from_plant(cls, plant: Plant, ts: float, *, u_max: Sequence[float]) -> "SampledPlant":
        """Sample one plant exactly at period ``ts`` [s].

        Raises
        ------
        ValueError
            if ``ts`` is not positive, ``u_max`` is not two positive numbers, or an entry is
            not strictly proper (a measured output cannot depend on the same sample's input).
        """
        ts, umax = _check_common(ts, u_max)
        for i, row in enumerate(plant.entries):
            for j, g in enumerate(row):
                if not g.is_zero and g.relative_degree < 1:
                    raise ValueError(f"plant entry g{i + 1}{j + 1} is not strictly proper; "
                                     "the sampled chair needs y(k) = C x(k)")
        d = c2d_zoh(mimo_tf_to_ss(plant.entries), ts)
        return cls(_frozen(d.A), _frozen(d.B), _frozen(d.C), _frozen(d.D), ts, umax)

    @classmethod
    def stack(cls, plants: Sequence[Plant], ts: float, *, u_max: Sequence[float]
              ) -> "SampledPlant":
        """Sample N plants of equal order and stack them (leading axis N).

        Raises
        ------
        ValueError
            if the list is empty or the plants' realisations differ in order.
        """
        plants = list(plants)
        if not plants:
            raise ValueError("SampledPlant.stack needs at least one plant")
        singles = [cls.from_plant(p, ts, u_max=u_max) for p in plants]
        orders = {s.n_states for s in singles}
        if len(orders) != 1:
            raise ValueError(f"cannot stack plants of different orders {sorted(orders)}")
        s0 = singles[0]
        A, B, C, D = (_frozen(np.stack([getattr(s, k) for s in singles])) for k in "ABCD")
        return cls(A, B, C, D, s0.ts, s0.u_max)


def _check_common(ts: float, u_max) -> tuple[float, np.ndarray]:
    ts = float(ts)
    if not np.isfinite(ts) or ts <= 0:
        raise ValueError(f"sampling period ts must be positive, got {ts!r}")
    umax = np.asarray(u_max, dtype=float)
    if umax.shape != (2,) or not np.all(np.isfinite(umax)) or np.any(umax <= 0):
        raise ValueError(f"u_max must be two positive numbers, got {u_max!r}")
    return ts, _frozen(umax)


def plant_init(p: SampledPlant, batch_shape: tuple[int, ...] = ()) -> np.ndarray:
    """Zero (rest) state, shape ``batch_shape + (n,)``, or ``batch_shape + (N, n)`` for a stack."""
    return np.zeros(tuple(batch_shape) + p.A.shape[:-1])


def plant_output(p: SampledPlant, x: np.ndarray) -> np.ndarray:
    """The measured (v, omega) of state ``x``: ``y = C x``, shape ``x.shape[:-1] + (2,)``."""
    return (p.C @ x[..., None])[..., 0]


def plant_step(p: SampledPlant, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One sampling period: measure, then apply the held input.

    Parameters
    ----------
    p : SampledPlant
    x : ndarray, (..., n) or (..., N, n) for a stack
        state at sample k
    u : ndarray, (..., 2) or (..., N, 2)
        the chair's two inputs held over period k; saturated at +-``p.u_max``

    Returns
    -------
    y : ndarray, (..., 2)
        measured (v [m/s], omega [rad/s]) at sample k, ``C x(k)`` (before ``u`` acts)
    x_next : ndarray
        state at sample k+1, ``A x + B sat(u)``

    Raises
    ------
    ValueError
        if ``u`` contains NaN or Inf (a motor controller rejects such a set-point; the runtime's
        guards must never let one through).
    """
    return plant_output(p, x), plant_next(p, x, u)


def plant_next(p: SampledPlant, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The state at sample k+1, ``A x + B sat(u)``, of :func:`plant_step` alone (for a caller
    that has the measurement ``C x`` already).

    Raises
    ------
    ValueError
        if ``u`` contains NaN or Inf (:func:`plant_step`).
    """
    u = np.asarray(u, dtype=float)
    if not np.isfinite(u).all():
        raise ValueError("plant input u contains NaN or Inf")
    us = np.clip(u, -p.u_max, p.u_max)
    return (p.A @ x[..., None])[..., 0] + (p.B @ us[..., None])[..., 0]
