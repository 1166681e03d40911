"""Frequency responses on the unit circle: a state-space block, the compensated chair's loops and
the discrete PID's gain basis, shared by the PID synthesis, the evaluation and the training.

Examples
--------
>>> import numpy as np
>>> b = pid_basis(np.array([1.0]), 0.02)      # C(e^{jwT}) = b @ [kp, ki, kd]
>>> b.shape
(1, 3)
>>> complex(b[0, 0])
(1+0j)
"""

from __future__ import annotations

import numpy as np

from chairpilot.runtime.artefact import DriveDesign
from chairpilot.runtime.model import Plant
from chairpilot.simulation.plant import SampledPlant


def state_space_response(A, B, C, D, z: np.ndarray) -> np.ndarray:
    """``C (zI - A)^-1 B + D`` at every z: (len(z),) + D.shape (one batched solve)."""
    n = A.shape[-1]
    D = np.asarray(D, float)
    if not n:
        return np.broadcast_to(D.astype(complex), (len(z),) + D.shape).copy()
    M = z[:, None, None] * np.eye(n)[None] - np.asarray(A, float)[None]
    X = np.linalg.solve(M, np.broadcast_to(np.asarray(B, complex), (len(z),) + B.shape))
    return np.asarray(C, float)[None] @ X + D[None]


def channel_responses(design: DriveDesign, plants: list[Plant], w: np.ndarray) -> np.ndarray:
    """Diagonal entries of the sampled compensated chair ``G_i(z) K(z)``: (n_plants, 2, len(w))."""
    z = np.exp(1j * w * design.ts)
    k = design.compensator
    Kz = state_space_response(np.asarray(k.A), np.asarray(k.B), np.asarray(k.C), np.asarray(k.D), z)
    out = np.empty((len(plants), 2, len(w)), complex)
    for i, p in enumerate(plants):
        sp = SampledPlant.from_plant(p, design.ts, u_max=design.limits.u_max)
        Gz = state_space_response(sp.A, sp.B, sp.C, sp.D, z)
        P = Gz @ Kz
        out[i, 0], out[i, 1] = P[:, 0, 0], P[:, 1, 1]
    return out


def pid_basis(w: np.ndarray, ts: float) -> np.ndarray:
    """C(e^{jwT}) = basis @ [kp, ki, kd]: (len(w), 3)."""
    q = 1.0 - np.exp(-1j * w * ts)  # 1 - z^-1
    return np.stack([np.ones_like(q), ts / q, q / ts], axis=-1)
