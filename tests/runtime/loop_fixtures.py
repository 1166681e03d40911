"""A small, valid design artefact for the runtime's loop tests (no design-stage libraries).

The drive design is deliberately simple -- the static (DC) decoupler K = D(0) V(0) of the model
and a PID pair tuned by pole-zero cancellation (PI zero on the slow pole, zeta = 0.7),
with neural weights equal to that PID in their linear region -- so
the loop tests exercise the real runtime modules (artefact loader, drive, odometry, tracker,
supervisor) without the heavy design stage. The design-stage tests run the real export.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from chairpilot.runtime.artefact import DESIGN_KIND, SCHEMA_VERSION, DriveDesign, dump_artefact
from chairpilot.runtime.lti import c2d_zoh, tf_to_ss
from chairpilot.runtime.model import ChairModel

KP = (1.6, 1.4)
KI = (2.0, 2.8)
KD = (0.0, 0.0)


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


def minimal_design_doc(model: ChairModel) -> dict:
    """An unsealed design document that the runtime loader accepts."""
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
    ov = [KP[0], KI[0] * ts, KD[0] / ts, 0.0]
    ow = [KP[1], KI[1] * ts, KD[1] / ts, 0.0, 0.0]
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
        "pid": {"method": "hand-tuned (test)",
                "v": {"kp": KP[0], "ki": KI[0], "kd": KD[0]},
                "w": {"kp": KP[1], "ki": KI[1], "kd": KD[1]}},
        "nn": {"learning_rate": 0.015, "weight_bound": 20.0,
               "v": {"hidden": hv.tolist(), "output": ov, "input_scale": [1.0, 1.0, 1.0]},
               "w": {"hidden": hw.tolist(), "output": ow, "input_scale": [1.0, 1.0, 1.0]}},
    }


def write_design(model: ChairModel, path: str | Path) -> DriveDesign:
    """Seal, validate and write :func:`minimal_design_doc`; returns the loaded design."""
    return dump_artefact(path, minimal_design_doc(model))
