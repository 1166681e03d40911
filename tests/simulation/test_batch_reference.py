"""The batched engine against its own stored numbers (tests/data/sim/batch_reference.npz).

Thirteen plants of the stored trained design's family, the neural controllers and the PI pair,
the 10 m square and the door: every metric, the recorded poses and speeds (every 40th record,
and a digest of every recorded value) equal bit for bit those stored. The engine's kernels may
be made cheaper; their numbers may not move. Regenerate (only when a change of the numbers is
intended) with ``python tests/simulation/test_batch_reference.py --write``.
"""

from __future__ import annotations

import hashlib
import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parents[1] / "data"
DESIGN = DATA / "drive" / "trained_design.json"
REFERENCE = DATA / "sim" / "batch_reference.npz"
CASES = [(c, t) for c in ("nn", "pid") for t in ("square", "door")]
EVERY = 40  # the stored share of the recorded traces


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def _run(controller: str, task: str) -> dict:
    """The batch's figures of one case, as named arrays."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.trajectory import door_trajectory, square_trajectory
    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import PlantFamily, family_plants

    design = load_design(DESIGN)
    fam = PlantFamily(design.plant, load_model().uncertainty)
    plants = family_plants(fam, n_corners=3, n_samples=10, seed=3)
    make = square_trajectory if task == "square" else door_trajectory
    traj = make(limits=design.limits, wheelbase=design.geometry.wheelbase)
    res = simulate_batch(design, plants, traj, controller=controller)
    out = {f"metric.{k}": np.asarray(v, dtype=float) for k, v in sorted(res.metrics.items())}
    out["pose"] = res.pose[:, ::EVERY]
    out["speed"] = res.speed[:, ::EVERY]
    out["t"] = res.t[::EVERY]
    out["digest"] = np.array(_digest(res.pose) + _digest(res.speed) + _digest(res.t))
    return out


def _bits(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("controller, task", CASES)
def test_batch_gives_the_stored_numbers_bit_for_bit(controller, task):
    stored = np.load(REFERENCE)
    got = _run(controller, task)
    prefix = f"{controller}.{task}."
    names = sorted(k[len(prefix):] for k in stored.files if k.startswith(prefix))
    assert names == sorted(got), "the stored and the computed figures differ in their names"
    for name in names:
        want = stored[prefix + name]
        if name == "digest":
            continue
        assert got[name].shape == want.shape, name
        bad = np.flatnonzero(_bits(got[name]).ravel() != _bits(want).ravel())
        assert bad.size == 0, f"{prefix}{name}: {bad.size} values differ"
    assert str(got["digest"]) == str(stored[prefix + "digest"]), \
        f"{prefix}: a recorded pose, speed or time differs from the stored one"


def _write() -> None:
    arrays = {f"{c}.{t}.{k}": v for c, t in CASES for k, v in _run(c, t).items()}
    REFERENCE.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(REFERENCE, **arrays)
    print(f"{REFERENCE}: {REFERENCE.stat().st_size} bytes")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: test_batch_reference.py --write")
    _write()
