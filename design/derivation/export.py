"""The drive-level design stage end to end: derive, reduce, sample, verify, audit, export.

:func:`build_design` builds the design as the artefact's typed records
(:class:`chairpilot.runtime.artefact.DriveDesign` and its sections) and returns its unsealed document;
:func:`export_design` seals, validates (runtime loader) and writes it atomically, and returns the
loaded :class:`chairpilot.runtime.artefact.DriveDesign`. Nothing is written for a model that is refused or a
design that does not verify (S9, D2).

Example
-------
>>> from chairpilot.runtime.model import load_model
>>> doc = build_design(load_model())                  # doctest: +SKIP
>>> doc["verification"]["passed"], doc["compensator"]["method"]   # doctest: +SKIP
(True, 'tustin')
"""

from __future__ import annotations

import datetime as _dt
from pathlib import Path

import numpy as np

from chairpilot.runtime.artefact import (AuditRow, Compensator, CompensatorCandidate, Decoupled,
                              Decoupler, Discrete, DiscreteFilter, DriveDesign, Feedforward,
                              Jacobian, Precompensator, Provenance, Reduction, Verification,
                              dump_artefact)
from chairpilot.runtime.model import ChairModel
from chairpilot.runtime.schema import freeze_json

from chairpilot.design.derivation import discretise as dz
from chairpilot.design.derivation.audit import is_paper_plant, paper_audit
from chairpilot.design.derivation.decoupling import decouple, frequency_grid, symbolic_check
from chairpilot.design.derivation.family_pi import family_members, family_stable_pi, sampled_family
from chairpilot.design.errors import DesignError
from chairpilot.design.derivation.reduction import DEFAULT_MAX_ERROR, DEFAULT_RTOL, reduce
from chairpilot.design.control.tracker import tracker_choice
from chairpilot.design.derivation.verify import DEFAULT_CORNERS, DEFAULT_SAMPLES, is_stable, require_passed, verify

__all__ = ["STEPS", "toolbox_version", "build_design", "design_record", "export_design",
           "reference_feedforward"]

#: progress steps of :func:`build_design`
STEPS = ("decouple", "reduce", "discretise", "verify", "audit")


def toolbox_version() -> str:
    """The toolbox version recorded in every artefact's provenance."""
    from chairpilot.runtime.version import __version__

    return __version__


def _roots(r) -> tuple[tuple[float, float], ...]:
    return tuple((float(np.real(x)), float(np.imag(x))) for x in np.asarray(r, dtype=complex))


def _filter(d: dz.DiscreteTF, key: str, source: str) -> DiscreteFilter:
    return DiscreteFilter.from_dict(d.to_dict(), source=source, key=key)


def _step(progress, note: str) -> None:
    if progress is not None:
        progress.update(1, note=note)


def build_design(model: ChairModel, *, progress=None, rtol: float = DEFAULT_RTOL,
                 max_error: float = DEFAULT_MAX_ERROR, n_corners: int = DEFAULT_CORNERS,
                 n_samples: int = DEFAULT_SAMPLES, seed: int = 0,
                 tracker: str | None = None) -> dict:
    """Derive and verify the drive-level design of ``model``; the unsealed artefact document.

    The document of :func:`design_record` (same parameters).
    """
    return design_record(model, progress=progress, rtol=rtol, max_error=max_error,
                         n_corners=n_corners, n_samples=n_samples, seed=seed,
                         tracker=tracker).to_dict()


def design_record(model: ChairModel, *, progress=None, rtol: float = DEFAULT_RTOL,
                  max_error: float = DEFAULT_MAX_ERROR, n_corners: int = DEFAULT_CORNERS,
                  n_samples: int = DEFAULT_SAMPLES, seed: int = 0,
                  tracker: str | None = None) -> DriveDesign:
    """Derive and verify the drive-level design of ``model`` as the artefact's records.

    Parameters
    ----------
    model : ChairModel
        from :func:`chairpilot.runtime.model.load_model` (needs ``plant``).
    progress : object with ``update(n, note=)``, optional
        advanced once per step of :data:`STEPS`.
    rtol, max_error : float
        pole-zero cancellation distance and largest relative H-infinity error of the reduction.
    n_corners, n_samples, seed : int
        how much of the uncertainty family the verification checks.
    tracker : {None, "design", "paper"}
        ``"paper"``: the paper's tracking gains as given; otherwise a model file's
        ``[tracker]`` is used as given and, without one, the gains are optimised for the chair
        when it is trained (:func:`chairpilot.design.control.tracker.tracker_choice`).

    Returns
    -------
    DriveDesign
        unsealed (``sha256`` None), ``source`` the model file.

    Raises
    ------
    DesignError
        the model cannot be decoupled (reason and entry named) or the design does not verify.
    """
    src = model.source
    if model.plant is None:
        raise DesignError(f"{src}: [plant] is missing; a design needs g11, g12, g21, g22")
    g = model.plant
    ts = model.ts
    # 1. exact decoupling
    dec = decouple(g, source=src)
    sym = symbolic_check(g, dec.d12, dec.c)
    _step(progress, "decoupled")
    # 2. reduction of every entry that goes into the design
    red_d12 = reduce(dec.d12, rtol=rtol, max_error=max_error, name="d12", source=src)
    red_p22 = reduce(dec.p22, rtol=rtol, max_error=max_error, name="P0_22 = det G0/g11",
                     source=src)
    red_c = reduce(dec.c, rtol=rtol, max_error=max_error, name="c", source=src)
    d12, c, p11, p22 = red_d12.reduced, red_c.reduced, dec.p11, red_p22.reduced
    for name, tf in (("d12", d12), ("c", c)):
        if not is_stable(tf) or not tf.is_proper:
            raise DesignError(f"the reduced {name} of {src} is unstable or improper")
    if not is_stable(p11):
        raise DesignError(f"g11 in {src} is unstable; the decoupled loop p11 = g11 would be "
                          "unstable")
    _step(progress, "reduced")
    # 3. sampling: plant channels by ZOH (exact behind the hold), compensator by measurement
    dv = dz.discretise(p11, ts, method="zoh")
    dw = dz.discretise(p22, ts, method="zoh")
    pis = (dz.reference_pi(p11, ts), dz.reference_pi(p22, ts))
    w_half = frequency_grid(ts=ts, n=300, w_max=0.5 * np.pi / ts)
    best, kd, reports = dz.compare_methods(g, d12, c, ts, pis, w=w_half)
    # the reference pair stable on the whole family (detuned only when it is not), and the
    # compensator's method chosen again with the pair that is verified
    members = family_members(model, n_corners=n_corners, n_samples=n_samples, seed=seed)
    sampled = sampled_family(members, ts)
    pis, detuning = family_stable_pi(members, sampled, kd, pis, source=src)
    if detuning["factor"] < 1.0:
        best, kd, reports = dz.compare_methods(g, d12, c, ts, pis, w=w_half)
    _step(progress, f"compensator {best.method}")
    # 4. verification (S9)
    ver = verify(model, d12=d12, c=c, p11=p11, p22_exact=dec.p22, p22=p22,
                 reductions={"d12": red_d12, "p22": red_p22, "c": red_c}, k_d=kd, pis=pis,
                 sampled_coupling=best.plant_coupling, n_corners=n_corners,
                 n_samples=n_samples, seed=seed, detuning=detuning,
                 sampled=sampled)
    ver["symbolic_check"] = sym
    require_passed(ver, source=src)
    _step(progress, "verified")
    # 5. audit (the paper's printed numbers apply to the paper's model only)
    audit = (paper_audit(g, p22_reduced=p22, discrete_v=dv, discrete_w=dw, ts=ts)
             if is_paper_plant(g) else [])
    _step(progress, "audited")

    def reduction(r, key: str) -> Reduction:
        return Reduction.from_dict(r.to_dict(), source=src, key=key)

    return DriveDesign(
        source=src,
        provenance=Provenance(
            toolbox_version=toolbox_version(), model_source=src, model_sha256=model.sha256,
            created_utc=_dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
            stage="design", defaults_used=tuple(model.defaults_used)),
        ts=ts,
        plant=g,
        uncertainty=model.uncertainty,
        decoupler=Decoupler(d12=d12, d12_exact=dec.d12,
                            reduction=reduction(red_d12, "decoupler.reduction")),
        precompensator=Precompensator(c=c, c_exact=dec.c,
                                      reduction=reduction(red_c, "precompensator.reduction")),
        decoupled=Decoupled(
            p11=p11, p22=p22, p22_exact=dec.p22, p0_21=dec.p0_21,
            reduction=reduction(red_p22, "decoupled.reduction"), poles_p22=_roots(p22.poles()),
            dc_gain=freeze_json({"p11": p11.dcgain(), "p22": p22.dcgain(),
                                 "p22_exact": dec.p22.dcgain()})),
        discrete=Discrete(v=_filter(dv, "discrete.v", src), w=_filter(dw, "discrete.w", src),
                          method="zoh",
                          form="y(k) = sum_i b_i u(k-i) - sum_{i>=1} a_i y(k-i)"),
        jacobian=Jacobian(v=dz.jacobian(dv), w=dz.jacobian(dw),
                          definition="dy(k)/du(k-1) = b1 of the discrete decoupled plant"),
        compensator=Compensator(
            method=best.method, A=np.asarray(kd.A, float), B=np.asarray(kd.B, float),
            C=np.asarray(kd.C, float), D=np.asarray(kd.D, float),
            input=("u_v", "u_w"), output=("u1", "u2"),
            candidates=tuple(CompensatorCandidate.from_dict(
                r.to_dict(), source=src, key=f"compensator.candidates[{i}]")
                for i, r in enumerate(reports)),
            selection="least closed-loop coupling of the sampled loop with the reference "
                      "PI pair; ties to the least sampled compensated-plant coupling "
                      "(grid to half Nyquist)"),
        feedforward=reference_feedforward(p11, p22, source=src),
        geometry=model.geometry,
        tracker=(_paper_tracker() if tracker == "paper" else model.tracker),
        tracker_design=freeze_json(tracker_choice(tuple(model.defaults_used), requested=tracker,
                                                  model_source=src)),
        limits=model.limits,
        footprint=model.footprint,
        audit=tuple(AuditRow.from_dict(row, source=src, key=f"audit[{i}]")
                    for i, row in enumerate(audit)),
        verification=Verification.from_dict(ver, source=src, key="verification"),
    )


def _paper_tracker():
    from chairpilot.runtime.model import load_model

    return load_model().tracker


def reference_feedforward(p11, p22, *, source: str) -> Feedforward:
    """Static reference feed-forward of the two decoupled loops: u_ff = target / p_ii(0).

    An extension of the paper's Fig. 1 (a standard two-degree-of-freedom structure): the loop
    controllers see the same error, but the bulk of the input a target needs is supplied at once,
    so ramps of the target are followed without the integrator's lag. It acts outside the
    feedback loops, so stability and margins are unchanged. The runtime adds it before the
    compensator; ``drive_coeffs(..., feedforward=False)`` gives the paper's structure.
    """
    gains = {}
    for name, p in (("v", p11), ("w", p22)):
        dc = p.dcgain()
        if not np.isfinite(dc) or abs(dc) < 1e-6:
            raise DesignError(f"{source}: the decoupled loop {name} has DC gain {dc!r}; a static "
                              "feed-forward (and integral action) needs a finite non-zero gain")
        gains[name] = 1.0 / dc
    return Feedforward(v=gains["v"], w=gains["w"],
                       kind="static inverse of the decoupled loops' DC gains",
                       definition="u_ff = target / p_ii(0), added to the loop output before "
                                  "K = D V")


def export_design(model: ChairModel, out: str | Path, *, progress=None, **kwargs
                  ) -> DriveDesign:
    """Build, seal, validate and atomically write the design to ``out``; the loaded design."""
    return dump_artefact(out, design_record(model, progress=progress, **kwargs))
