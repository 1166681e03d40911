"""Design-time verification (S9): only a design that verifies is exported.

Checks, each recorded with its measured value and limit:

* ``g11_minimum_phase``, ``d12_stable_proper``, ``c_stable_proper`` (exported, reduced c);
* ``p11_stable``, ``p22_stable`` (exact and reduced decoupled loops);
* ``reduction_error_*``: relative H-infinity error of each reduced entry <= its limit;
* ``coupling_continuous``: residual coupling of G0 D V with the reduced d12, c (row ratios
  |P_ij| / |P_ii| over the frequency grid) <= :data:`COUPLING_LIMIT`;
* ``coupling_sampled``: the same for the sampled compensated chair G_d K_d up to half the
  Nyquist frequency;
* ``nominal_closed_loop``: the sampled closed loop with the reference PI pair is stable, with
  gain margin >= :data:`MIN_GAIN_MARGIN_DB` and phase margin >= :data:`MIN_PHASE_MARGIN_DEG` in
  each decoupled loop;
* ``family_closed_loop``: the same sampled closed loop (nominal K, nominal PI pair) is stable for
  every checked plant of the uncertainty family (corners, a seeded subset when there are many,
  and seeded random samples). The family plants are decoupled by the *nominal* D, V and keep a
  residual coupling: it is measured and reported (``family_coupling``), not required to be small.

The trained controllers (NN, PID) are verified again by the training stage; the reference PI pair
here (:func:`chairpilot.design.derivation.discretise.reference_pi`) shows that the decoupled loops can be closed
robustly with the exported compensator.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chairpilot.simulation.family import PlantFamily
from chairpilot.runtime.lti import StateSpace, TransferFunction
from chairpilot.runtime.model import ChairModel, Plant, nominal_plant

from chairpilot.design.derivation import discretise as dz
from chairpilot.design.derivation.decoupling import frequency_grid, structure_check
from chairpilot.design.derivation.family_pi import sampled_family
from chairpilot.design.errors import DesignError

__all__ = [
    "COUPLING_LIMIT",
    "MIN_GAIN_MARGIN_DB",
    "MIN_PHASE_MARGIN_DEG",
    "Check",
    "is_stable",
    "is_minimum_phase",
    "family_report",
    "verify",
    "require_passed",
]

COUPLING_LIMIT = 0.05
MIN_GAIN_MARGIN_DB = 6.0
MIN_PHASE_MARGIN_DEG = 30.0
DEFAULT_CORNERS = 1024
DEFAULT_SAMPLES = 200


@dataclass(frozen=True)
class Check:
    """One verification check: measured ``value`` against ``limit`` (None when qualitative)."""

    name: str
    passed: bool
    value: float | None = None
    limit: float | None = None
    detail: str = ""

    def to_dict(self) -> dict:
        return {"name": self.name, "passed": self.passed, "value": self.value,
                "limit": self.limit, "detail": self.detail}


def is_stable(g: TransferFunction) -> bool:
    """All poles strictly in the open left half-plane."""
    return len(g.den) == 1 or bool(np.all(g.poles().real < 0))


def is_minimum_phase(g: TransferFunction) -> bool:
    """No zero in the closed right half-plane."""
    return len(g.num) == 1 or bool(np.all(g.zeros().real < 0))


def _max_pole(g: TransferFunction) -> float | None:
    return float(np.max(g.poles().real)) if len(g.den) > 1 else None


def family_report(model: ChairModel, d12: TransferFunction, c: TransferFunction,
                  k_d: StateSpace, pis, *, n_corners: int = DEFAULT_CORNERS,
                  n_samples: int = DEFAULT_SAMPLES, seed: int = 0,
                  sampled: list[StateSpace] | None = None) -> dict:
    """Closed-loop stability and residual coupling over the uncertainty family.

    Returns counts, the worst closed-loop spectral radius and the coupling statistics.
    ``sampled``: the ZOH-sampled family plants when already computed (in the same order,
    :func:`chairpilot.design.derivation.family_pi.family_members`).
    """
    fam = PlantFamily(nominal_plant(model), model.uncertainty)
    corners = list(fam.corners(limit=n_corners, seed=seed))
    samples = list(fam.samples(n_samples, seed=seed + 1))
    members = corners + samples
    if sampled is None or len(sampled) != len(members):
        sampled = sampled_family(members, model.ts)
    w = frequency_grid(ts=model.ts, n=120)
    radii, coupling, unstable = [], [], []
    for k, g in enumerate(members):
        cl = dz.closed_loop(sampled[k], k_d, pis)
        r = dz.spectral_radius(cl)
        radii.append(r)
        if r >= 1.0:
            unstable.append(k)
        coupling.append(structure_check(g, d12, c, w=w).coupling)
    couplings = np.asarray(coupling)
    n_total = 2 ** fam.n_params
    return {
        "n_params": fam.n_params,
        "n_corners_total": int(n_total),
        "n_corners_checked": len(corners),
        "n_samples": len(samples),
        "seed": seed,
        "n_unstable": len(unstable),
        "worst_spectral_radius": float(max(radii)),
        "coupling_max": float(couplings.max()),
        "coupling_median": float(np.median(couplings)),
        "coupling_p95": float(np.percentile(couplings, 95)),
    }


def _nominal_margins(model: ChairModel, k_d: StateSpace, pis) -> list[dict]:
    w = np.logspace(-3, np.log10(0.999 * np.pi / model.ts), 3000)
    P = dz.ss_response(dz.plant_zoh(nominal_plant(model), model.ts), w) @ dz.ss_response(k_d, w)
    z = np.exp(1j * w * model.ts)
    out = []
    for i, pi in enumerate(pis):
        C = pi.kp + pi.ki * model.ts * z / (z - 1.0)
        out.append(dz.loop_margins(P[:, i, i] * C, w))
    return out


def verify(model: ChairModel, *, d12: TransferFunction, c: TransferFunction,
           p11: TransferFunction, p22_exact: TransferFunction, p22: TransferFunction,
           reductions: dict, k_d: StateSpace, pis, sampled_coupling: float,
           n_corners: int = DEFAULT_CORNERS, n_samples: int = DEFAULT_SAMPLES,
           seed: int = 0, detuning: dict | None = None,
           sampled: list[StateSpace] | None = None) -> dict:
    """Run every S9 check; returns the ``verification`` object (``passed`` and details).

    ``detuning``: the record of :func:`chairpilot.design.derivation.family_pi.family_stable_pi`
    when ``pis`` is the reference pair detuned for the family (kept in ``reference_pi`` when
    the pair was detuned);
    ``sampled``: the sampled family plants, when already computed."""
    src = model.source
    g: Plant = nominal_plant(model)
    checks: list[Check] = []
    checks.append(Check("g11_minimum_phase", is_minimum_phase(g.g11),
                        detail=f"zeros of g11: {np.round(g.g11.zeros(), 6).tolist()}"))
    checks.append(Check("d12_stable_proper", is_stable(d12) and d12.is_proper,
                        value=_max_pole(d12), limit=0.0, detail="max real part of the poles"))
    checks.append(Check("c_stable_proper", is_stable(c) and c.is_proper,
                        value=_max_pole(c), limit=0.0, detail="max real part of the poles"))
    checks.append(Check("p11_stable", is_stable(p11), value=_max_pole(p11), limit=0.0))
    checks.append(Check("p22_exact_stable", is_stable(p22_exact), value=_max_pole(p22_exact),
                        limit=0.0))
    checks.append(Check("p22_stable", is_stable(p22), value=_max_pole(p22), limit=0.0,
                        detail="reduced p22"))
    for name, red in reductions.items():
        checks.append(Check(f"reduction_error_{name}", red.error.hinf_rel <= red.max_error,
                            value=red.error.hinf_rel, limit=red.max_error,
                            detail="relative H-infinity error of the reduced model"))
    sc = structure_check(g, d12, c)
    checks.append(Check("coupling_continuous", sc.coupling <= COUPLING_LIMIT, value=sc.coupling,
                        limit=COUPLING_LIMIT, detail="max |P_ij|/|P_ii|, P = G0 D V (reduced)"))
    checks.append(Check("coupling_sampled", sampled_coupling <= COUPLING_LIMIT,
                        value=sampled_coupling, limit=COUPLING_LIMIT,
                        detail="max |P_ij|/|P_ii|, P = G_d K_d, up to half Nyquist"))
    cl = dz.closed_loop(dz.plant_zoh(g, model.ts), k_d, pis)
    radius = dz.spectral_radius(cl)
    margins = _nominal_margins(model, k_d, pis)
    gm = [m["gain_margin_db"] for m in margins]
    pm = [m["phase_margin_deg"] for m in margins]
    gm_ok = all(x is None or x >= MIN_GAIN_MARGIN_DB for x in gm)
    pm_ok = all(x is not None and x >= MIN_PHASE_MARGIN_DEG for x in pm)
    checks.append(Check("nominal_closed_loop", radius < 1.0 and gm_ok and pm_ok, value=radius,
                        limit=1.0, detail=f"spectral radius; gain margins {gm} dB (>= "
                        f"{MIN_GAIN_MARGIN_DB}), phase margins {pm} deg (>= "
                        f"{MIN_PHASE_MARGIN_DEG})"))
    fam = family_report(model, d12, c, k_d, pis, n_corners=n_corners, n_samples=n_samples,
                        seed=seed, sampled=sampled)
    checks.append(Check("family_closed_loop", fam["n_unstable"] == 0,
                        value=fam["worst_spectral_radius"], limit=1.0,
                        detail=f"{fam['n_unstable']} unstable of "
                        f"{fam['n_corners_checked'] + fam['n_samples']} family plants"))
    passed = all(ch.passed for ch in checks)
    return {
        "passed": passed,
        "checks": [ch.to_dict() for ch in checks],
        "failed": [ch.name for ch in checks if not ch.passed],
        "structure_nominal": sc.to_dict(),
        "reference_pi": {"v": pis[0].to_dict(), "w": pis[1].to_dict(),
                         "rule": "PM 60 deg loop shaping, Ti = 5/wc (design-time reference)"
                                 + ("" if not detuning or detuning.get("factor", 1.0) >= 1.0
                                    else f", detuned x {detuning['factor']:.3g} for the "
                                         "family's stability"),
                         **({"detuning": detuning} if detuning and detuning.get(
                             "factor", 1.0) < 1.0 else {})},
        "margins": {"v": margins[0], "w": margins[1]},
        "family": fam,
        "model_source": src,
    }


def require_passed(verification: dict, *, source: str) -> None:
    """Raise :class:`DesignError` naming the first failed check (nothing is exported then)."""
    if verification["passed"]:
        return
    first = next(c for c in verification["checks"] if not c["passed"])
    raise DesignError(f"the design for {source} does not verify: {first['name']} failed "
                      f"(value {first['value']!r}, limit {first['limit']!r}; {first['detail']})")
