"""A small, valid design artefact for the runtime's loop tests (no design-stage libraries).

The drive design is deliberately simple -- the static (DC) decoupler K = D(0) V(0) of the model
and a PI pair with neural weights equal to it in their linear region -- so
the loop tests exercise the real runtime modules (artefact loader, drive, odometry, tracker,
supervisor) without the heavy design stage. The design-stage tests run the real export.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chairpilot.runtime.artefact import DESIGN_KIND, SCHEMA_VERSION, DriveDesign, dump_artefact
from chairpilot.runtime.lti import c2d_zoh, tf_to_ss
from chairpilot.runtime.model import ChairModel

#: the hand-tuned PI of the paper's chair (its zeros on the slow poles, a little faster than
#: zeta = 0.7): what every design of :func:`minimal_design_doc` has unless it is given gains
KP = (1.6, 1.4)
KI = (2.0, 2.8)
KD = (0.0, 0.0)


def derived_pi(model: ChairModel, zeta: float = 0.7) -> tuple[tuple[float, float],
                                                                 tuple[float, float]]:
    """((kp_v, kp_w), (ki_v, ki_w)) of a PI per loop by pole-zero cancellation (numpy only).

    Each decoupled loop is taken as its diagonal plant's two poles with the decoupled DC gain
    (v: g11(0); w: g22(0) - g21(0) g12(0) / g11(0)), the sampling's half-period lag added to
    the fast time constant. The PI zero cancels the slow pole (Ti = t_slow) and kp sets the
    damping of what is left, k kp / (Ti s (t_fast s + 1)): kp = Ti / (4 zeta^2 t_fast k).
    """
    kp, ki = [], []
    for k, slow, fast in decoupled_loops(model):
        kp.append(slow / (4.0 * zeta**2 * fast * k))
        ki.append(kp[-1] / slow)
    return (kp[0], kp[1]), (ki[0], ki[1])


def decoupled_loops(model: ChairModel) -> list[tuple[float, float, float]]:
    """(DC gain, slow time constant, fast time constant + ts/2) of the v and the w loop."""
    p = model.plant
    g11, g12, g21, g22 = (float(g.dcgain()) for g in (p.g11, p.g12, p.g21, p.g22))
    out = []
    for g, k in ((p.g11, g11), (p.g22, g22 - g21 * g12 / g11)):
        taus = sorted((-1.0 / float(np.real(r)) for r in np.roots(g.den)), reverse=True)
        out.append((k, taus[0], (taus[1] if len(taus) > 1 else 0.0) + 0.5 * model.ts))
    return out


#: the heading loop of the tracker at least this many times slower than the w loop
HEADING_MARGIN = 1.6


def chair_design_doc(model: ChairModel, zeta: float = 0.7) -> dict:
    """:func:`minimal_design_doc` for any chair of the test set: the PI of :func:`derived_pi`
    and the model's tracker slowed, when it must, to :data:`HEADING_MARGIN` below the w loop.

    With ``zeta`` the w loop closes at wn = 1 / (2 zeta t_fast) [rad/s]; the tracking law's
    heading loop at v_ref ktheta (v_ref = 0.9 v_max). Where that is not HEADING_MARGIN times
    slower, ktheta and ky are scaled by f and f^2 (both of its rates by f). (The fixed gains
    :data:`KP`, :data:`KI` with the model's tracker let the turn rate oscillate and grow on a
    straight on five chairs of the set: heavy_slow, quantum_6000, slow_omega, luci_quickie,
    strong_coupling.)
    """
    doc = minimal_design_doc(model, derived_pi(model, zeta))
    wn = 1.0 / (2.0 * zeta * decoupled_loops(model)[1][2])
    tr = model.tracker
    f = min(1.0, wn / (HEADING_MARGIN * 0.9 * model.limits.v_max * tr.ktheta))
    doc["tracker"] = {**doc["tracker"], "ky": tr.ky * f * f, "ktheta": tr.ktheta * f}
    return doc


def _tf(g) -> dict:
    return {"num": list(g.num), "den": list(g.den)}


def _discrete(g, ts) -> dict:
    """ZOH sampling of a SISO plant as {b, a} (numpy only)."""
    ss = c2d_zoh(tf_to_ss(g), ts)
    A, B, C = np.asarray(ss.A), np.asarray(ss.B), np.asarray(ss.C)
    a = np.poly(A)
    n = A.shape[0]
    # markov parameters -> numerator of C (zI - A)^-1 B
    h = [float((C @ np.linalg.matrix_power(A, k) @ B).ravel()[0]) for k in range(n)]
    b = [0.0]
    for i in range(1, n + 1):
        b.append(h[i - 1] + sum(a[j] * h[i - 1 - j] for j in range(1, i)))
    return {"b": b, "a": list(map(float, a))}


def minimal_design_doc(model: ChairModel, gains=None) -> dict:
    """An unsealed design document that the runtime loader accepts; ``gains`` ((kp_v, kp_w),
    (ki_v, ki_w)) of the PI pair, default :data:`KP`, :data:`KI` (e.g. :func:`derived_pi`)."""
    kp, ki = (KP, KI) if gains is None else gains
    p = model.plant
    g11, g12, g21, g22 = (float(g.dcgain()) for g in (p.g11, p.g12, p.g21, p.g22))
    d12 = -g12 / g11
    p21, p22 = g21, (g11 * g22 - g12 * g21) / g11
    c = -p21 / p22
    K = np.array([[1.0 + d12 * c, d12], [c, 1.0]])
    hv = np.zeros((4, 3))
    hv[[0, 1, 2], [0, 1, 2]] = 1.0
    hw = np.zeros((5, 3))
    hw[[0, 1, 2], [0, 1, 2]] = 1.0
    ts = model.ts
    ov = [kp[0], ki[0] * ts, KD[0] / ts, 0.0]
    ow = [kp[1], ki[1] * ts, KD[1] / ts, 0.0, 0.0]
    dv = _discrete(p.g11, ts)
    dw = _discrete(p.g22, ts)
    return {
        "schema_version": SCHEMA_VERSION,
        "kind": DESIGN_KIND,
        "provenance": {"toolbox_version": "test", "model_source": model.source,
                       "model_sha256": model.sha256, "created_utc": "1970-01-01T00:00:00Z"},
        "ts": ts,
        "plant": p.to_dict(),
        "uncertainty": model.uncertainty.to_dict(),
        "decoupler": {"d12": {"num": [d12], "den": [1.0]}},
        "precompensator": {"c": {"num": [c], "den": [1.0]}},
        "decoupled": {"p11": _tf(p.g11), "p22": _tf(p.g22)},
        "discrete": {"v": dv, "w": dw},
        "jacobian": {"v": dv["b"][1], "w": dw["b"][1]},
        "compensator": {"method": "zoh", "A": [[0.0]], "B": [[0.0, 0.0]],
                        "C": [[0.0], [0.0]], "D": K.tolist()},
        "geometry": model.geometry.to_dict(),
        "tracker": model.tracker.to_dict(),
        "limits": model.limits.to_dict(),
        "audit": [],
        "verification": {"passed": True, "note": "test double: static decoupler"},
        "pid": {"method": "hand-tuned (test)" if gains is None else "pole-zero cancellation (test)",
                "v": {"kp": kp[0], "ki": ki[0], "kd": KD[0]},
                "w": {"kp": kp[1], "ki": ki[1], "kd": KD[1]}},
        "nn": {"learning_rate": 0.015, "weight_bound": 20.0,
               "v": {"hidden": hv.tolist(), "output": ov, "input_scale": [1.0, 1.0, 1.0]},
               "w": {"hidden": hw.tolist(), "output": ow, "input_scale": [1.0, 1.0, 1.0]}},
    }


def write_design(model: ChairModel, path: str | Path, doc: dict | None = None) -> DriveDesign:
    """Seal, validate and write ``doc`` (default :func:`minimal_design_doc`); returns the
    loaded design."""
    return dump_artefact(path, minimal_design_doc(model) if doc is None else doc)
