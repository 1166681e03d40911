"""The reference PI pair made stable on the whole uncertainty family, or a clear no.

The loop-shaping rule (:func:`chairpilot.design.derivation.discretise.reference_pi`) is designed
on the nominal decoupled loops. A chair whose inputs are strongly coupled keeps a residual
coupling on the family plants (they are decoupled by the NOMINAL compensator), and the rule's
crossover can then leave a lightly damped mode near crossover that grows on a few family
plants (measured on the strong-coupling chair of tests/data/chairs: 3 of 1224 plants, spectral
radius 1.007, an oscillation at 3.3 rad/s against the rule's 3.0-3.1 rad/s crossovers).

:func:`family_stable_pi` keeps the rule's pair when it is stable on every checked family
plant, and otherwise detunes both loops by a common factor (kp and ki scaled together: the
same integral time, a lower crossover, more phase margin left for the coupling) on the grid
:data:`DETUNE_STEP` ** k down to :data:`MIN_DETUNE`: the largest factor at which every
checked plant is stable. When even :data:`MIN_DETUNE` does not stabilise the family, or when
integral action in both loops cannot be stable on some family plant whatever the gains (the
Niederlinski index of the compensated chair's DC gain is <= 0 there: the loops' integrators
then fight each other), it says so in one line naming the cause (:class:`DesignError`).

numpy only.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from chairpilot.runtime.lti import StateSpace
from chairpilot.runtime.model import ChairModel, nominal_plant
from chairpilot.simulation.family import PlantFamily, family_plants

from chairpilot.design.derivation import discretise as dz
from chairpilot.design.errors import DesignError

__all__ = ["DETUNE_STEP", "MIN_DETUNE", "family_members", "sampled_family", "family_radii",
           "niederlinski", "detuned", "family_stable_pi"]

DETUNE_STEP = 0.9  # factor of one detuning step of the reference PI pair
MIN_DETUNE = 0.3  # the pair is not detuned below this share of the rule's gains


def family_members(model: ChairModel, *, n_corners: int, n_samples: int, seed: int) -> list:
    """The checked plants of the family: ``n_corners`` corners (a seeded subset when there are
    more) then ``n_samples`` seeded samples, in the order of the verification's family check."""
    return family_plants(PlantFamily(nominal_plant(model), model.uncertainty),
                         n_corners=n_corners, n_samples=n_samples, seed=seed)


def sampled_family(plants: list, ts: float) -> list[StateSpace]:
    """The ZOH-sampled chair of every plant."""
    return [dz.plant_zoh(g, ts) for g in plants]


def family_radii(sampled: list[StateSpace], k_d: StateSpace, pis) -> np.ndarray:
    """Spectral radius of the sampled closed loop (chair, compensator ``k_d``, PI pair ``pis``)
    on every sampled plant."""
    return np.array([dz.spectral_radius(dz.closed_loop(g, k_d, pis)) for g in sampled])


def niederlinski(plants: list, k_d: StateSpace) -> np.ndarray:
    """Niederlinski index ``det P(0) / (P11(0) P22(0))`` of the compensated chair ``P = G K`` at
    DC on every plant: <= 0 means that integral action in both decoupled loops is unstable
    whatever the PI gains (a necessary condition of decentralised integral control)."""
    k0 = dz.ss_response(k_d, np.array([0.0]))[0].real
    out = []
    for g in plants:
        g0 = np.array([[g.g11.dcgain(), g.g12.dcgain()], [g.g21.dcgain(), g.g22.dcgain()]])
        p0 = g0 @ k0
        out.append(float(np.linalg.det(p0) / (p0[0, 0] * p0[1, 1])))
    return np.array(out)


def detuned(pis, factor: float):
    """The PI pair with kp and ki of both loops scaled by ``factor`` (same integral time)."""
    return tuple(replace(p, kp=p.kp * factor, ki=p.ki * factor, wc=p.wc) for p in pis)


def family_stable_pi(plants: list, sampled: list[StateSpace], k_d: StateSpace, pis, *,
                     source: str) -> tuple[tuple, dict]:
    """The reference PI pair, detuned only as far as the family's stability needs (module
    docstring): (pair, record). ``plants`` the checked family plants
    (:func:`family_members`), ``sampled`` the same sampled (:func:`sampled_family`).
    ``record``: ``factor`` (1: the rule's pair as designed), the worst spectral radius before
    and after, the unstable plants before, and ``why``.

    Raises
    ------
    DesignError
        when no PI pair with integral action can be stable on the family (Niederlinski), or
        when :data:`MIN_DETUNE` x the rule's pair still leaves unstable family plants.
    """
    r0 = family_radii(sampled, k_d, pis)
    record = {"factor": 1.0, "radius_before": float(np.max(r0)),
              "unstable_before": int(np.sum(r0 >= 1.0)), "n_plants": len(plants)}
    if not np.any(r0 >= 1.0):
        return pis, {**record, "radius_after": float(np.max(r0)),
                     "why": "the rule's pair is stable on every checked family plant"}
    ni = niederlinski(plants, k_d)
    if np.any(ni <= 0.0):
        k = int(np.argmin(ni))
        raise DesignError(f"the design for {source} does not verify: no PI pair can hold the "
                          f"family: with the nominal compensator the chair's DC gain on family "
                          f"plant {k} of {len(plants)} has Niederlinski index {ni[k]:.3f} (<= 0: "
                          "integral action in both loops is unstable whatever the gains; the "
                          "inputs are too strongly coupled for decoupled loops)")
    factor = 1.0
    radii = r0
    while factor * DETUNE_STEP >= MIN_DETUNE - 1e-12:
        factor *= DETUNE_STEP
        radii = family_radii(sampled, k_d, detuned(pis, factor))
        if not np.any(radii >= 1.0):
            return detuned(pis, factor), {
                **record, "factor": factor, "radius_after": float(np.max(radii)),
                "why": (f"the rule's pair is unstable on {record['unstable_before']} of "
                        f"{len(plants)} family plants (spectral radius "
                        f"{record['radius_before']:.4f}); both loops' kp and ki scaled by "
                        f"{factor:.3g}, the largest factor {DETUNE_STEP:g}^k stable on every "
                        "checked plant")}
    k = int(np.argmax(radii))
    raise DesignError(f"the design for {source} does not verify: no reference PI pair down to "
                      f"{MIN_DETUNE:g} x the loop-shaping rule's gains is stable on the whole "
                      f"family: {int(np.sum(radii >= 1.0))} of {len(plants)} family plants "
                      f"unstable there (spectral radius up to {radii[k]:.4f}, plant {k}; "
                      f"{record['unstable_before']} at the rule's gains, radius "
                      f"{record['radius_before']:.4f}): the family's residual coupling under "
                      "the nominal compensator is too strong")
