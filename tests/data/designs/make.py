"""Regenerate the stored trained designs the default tests load instead of training.

    python tests/data/designs/make.py            # every design
    python tests/data/designs/make.py trained    # one of them

Run it from a checkout (its own code is imported: the script puts the checkout first on the
path) whenever tests/test_stored_designs.py says a stored design is stale, and commit the
files it writes. Training runs here and in the slow tests only; the default suite loads these.

* ``trained.json``: ``chairpilot design --quiet`` then ``chairpilot train`` (the defaults), as a
  user makes one: the end-to-end tests of the trained design run on it.
* ``evaluation.json``: the paper's design (16 corners, 8 samples) with a short episode
  training (4 corners, 2 s episodes, 80 iterations) and the PID pair: the evaluation tests use
  it as a trained NN and PID pair (not as a design that meets the targets).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Callable

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
COMMAND = "python tests/data/designs/make.py"

# the sections training writes (or rewrites) on top of the design stage's document; every
# other section of a stored design must equal what the design stage makes today
TRAINING_SECTIONS = frozenset({"nn", "pid", "evaluation", "acceptance", "tracker",
                               "tracker_design", "provenance", "sha256"})
# and the fields training writes inside a section the design stage makes (the tasks' speed the
# tracker design chose)
TRAINING_FIELDS = {"limits": frozenset({"task_speed_scale"})}


def _cli(*args: str | Path) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.run([sys.executable, "-m", "chairpilot.cli", *map(str, args)], cwd=ROOT,
                       env=env, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"make.py: chairpilot {args[0]} failed: {p.stderr.strip()[-2000:]}")


def trained_base(out: Path) -> dict:
    """The untrained design ``trained.json`` starts from (``chairpilot design --quiet``)."""
    _cli("design", "--quiet", "--out", out)
    return json.loads(out.read_text())


def make_trained(out: Path) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "design.json"
        trained_base(base)
        _cli("train", "--design", base, "--out", out)


def evaluation_base() -> dict:
    """The untrained design ``evaluation.json`` starts from."""
    from chairpilot.design.derivation.export import build_design
    from chairpilot.runtime.model import load_model

    return build_design(load_model(), n_corners=16, n_samples=8)


def make_evaluation(out: Path) -> None:
    from chairpilot.design.control.pid import design_pids
    from chairpilot.design.control.training import NeuralTrainer, as_design
    from chairpilot.runtime.artefact import dump_artefact

    doc = evaluation_base()
    d = as_design(doc)
    tr = NeuralTrainer(seed=0, n_train_corners=4, n_train_samples=0, episode_s=2.0,
                       max_iter=80, progress=False).fit(d)
    doc["nn"] = tr.to_artefact()
    doc["pid"] = design_pids(d, n_corners=8, n_samples=4)
    dump_artefact(out, doc)


DESIGNS: dict[str, Callable[[Path], None]] = {"trained": make_trained,
                                               "evaluation": make_evaluation}


def main(argv: list[str]) -> int:
    names = argv or list(DESIGNS)
    unknown = [n for n in names if n not in DESIGNS]
    if unknown:
        print(f"make.py: unknown design {unknown[0]!r} (known: {', '.join(DESIGNS)})",
              file=sys.stderr)
        return 2
    for name in names:
        out = HERE / f"{name}.json"
        DESIGNS[name](out)
        print(f"wrote {out.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    raise SystemExit(main(sys.argv[1:]))
