"""Shared fixtures. The real recordings the tests use ship in tests/data (MIT, with their licence).

Trained designs come from tests/data/designs (made by its make.py): the default suite never
trains except in one smoke test of the trainer; training runs in the slow tests. Session
fixtures are per process (per worker under ``pytest -n``): each worker loads its own copy.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEST_DATA = ROOT / "tests" / "data"
UMBMARK_DIR = TEST_DATA / "optiodom-umbmark"
STORED_DESIGNS = TEST_DATA / "designs"
REGENERATE = "python tests/data/designs/make.py"


# The longest modules of the default suite, longest first (CPU seconds of the module's tests,
# their subprocesses included, measured under `make test`'s two workers on the 2-core machine at
# load ~10; the whole suite summed 621 s of CPU there). `make test` runs the suite on three
# workers (two cores) with `--dist loadscope --no-loadscope-reorder`: a module's tests stay on
# one worker, and the workers take the modules in collection order, so these go first and the
# many short modules fill the end (one long module started last would keep one worker busy while
# the others idle).
LONGEST_FIRST = (
    "tests/design/test_tracker_design.py",  # ~30 s, its closed-loop searches
    "tests/design/test_nmpc_acceptance.py",  # ~22 s
    "tests/design/test_drive_calibration.py",  # ~21 s
    "tests/design/test_report.py",  # ~19 s, most of it its report fixture
    "tests/design/test_drive_calibration_real_data.py",  # ~17 s
    "tests/runtime/test_fault_matrix_chairs.py",  # ~17 s
    "tests/design/test_identify.py",  # ~17 s
    "tests/chairpilot/test_cli_train.py",  # ~16 s
    "tests/test_docs_build.py",  # ~16 s, in subprocesses
    "tests/design/test_report_own_chair.py",  # ~16 s
    "tests/design/test_training.py",  # ~15 s
    "tests/runtime/test_soak.py",  # ~15 s, most of it the 20-minute learning soak
    "tests/simulation/test_batch.py",  # ~14 s
    "tests/test_examples.py",  # ~14 s, in subprocesses
    "tests/runtime/test_collision_quick.py",  # ~14 s
    "tests/runtime/test_collision_contact.py",  # ~13 s
    "tests/test_end_to_end.py",  # ~12 s, most of it in subprocesses
    "tests/chairpilot/test_cli_identify.py",  # ~12 s, almost half of it in subprocesses
    "tests/simulation/test_distributed.py",  # ~10 s, a third of it in its cluster's processes
    "tests/chairpilot/test_cli_montecarlo.py",  # ~10 s
    "tests/design/test_nmpc_optimum.py",  # ~10 s
    "tests/design/test_evaluation.py",  # ~9 s
    "tests/hw_io/test_protocol.py",  # ~8 s
    "tests/chairpilot/test_cli_nmpc.py",  # ~7 s
    "tests/runtime/test_drive_lag.py",  # ~7 s
    "tests/test_end_to_end_whill.py",  # ~6.5 s, most of it in subprocesses
    "tests/test_api.py",  # ~6 s
    "tests/runtime/test_termination.py",  # ~5 s, in subprocesses
    "tests/runtime/test_metrics.py",  # ~5 s; the others: the collection order
)


def pytest_collection_modifyitems(config, items):
    """The modules of LONGEST_FIRST first, in its order; the others and the tests inside every
    module keep their collection order."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    order = sorted(range(len(items)),
                   key=lambda k: (rank.get(items[k].nodeid.split("::")[0], len(rank)), k))
    items[:] = [items[k] for k in order]


def stored_design_path(name: str) -> Path:
    """tests/data/designs/<name>.json, failing (not skipping) with the command that makes it."""
    path = STORED_DESIGNS / f"{name}.json"
    if not path.is_file():
        pytest.fail(f"tests/data/designs/{name}.json is missing: regenerate it with "
                    f"`{REGENERATE} {name}`", pytrace=False)
    return path


def load_stored_design(name: str):
    """The stored design ``name``, loaded and validated by the runtime's loader; a stored
    design the loader no longer reads fails loudly with the command that regenerates it."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.errors import ChairpilotError

    path = stored_design_path(name)
    try:
        return load_design(path)
    except ChairpilotError as e:
        pytest.fail(f"tests/data/designs/{name}.json is stale ({e}): regenerate it with "
                    f"`{REGENERATE} {name}`", pytrace=False)


@pytest.fixture(scope="session")
def stored_trained_design_path() -> Path:
    """``chairpilot design`` + ``chairpilot train`` at their defaults (stored: not retrained)."""
    load_stored_design("trained")
    return stored_design_path("trained")


@pytest.fixture(scope="session")
def stored_evaluation_design():
    """The paper's design with a short episode training and the PID pair (stored)."""
    return load_stored_design("evaluation")


# what tests/data/designs/make.py's recipe of evaluation.json adds to the design stage's document
EVALUATION_TRAINING = ("nn", "pid", "sha256")
_PAPER_DESIGN_DOCUMENT: list[dict] = []


def paper_design_document() -> dict:
    """The design stage's document of the paper's chair at 16 corners and 8 samples (what
    ``build_design(load_model(), n_corners=16, n_samples=8)`` returns): the stored
    evaluation.json without what its recipe adds (nn, pid, the seal), read once per test
    process, a fresh copy per call. tests/test_stored_designs.py checks it against the design
    stage (its creation time and the tracker's ``why`` aside)."""
    if not _PAPER_DESIGN_DOCUMENT:
        load_stored_design("evaluation")  # it loads, or the failure names the command
        doc = json.loads(stored_design_path("evaluation").read_text())
        _PAPER_DESIGN_DOCUMENT.append({k: v for k, v in doc.items()
                                       if k not in EVALUATION_TRAINING})
    return copy.deepcopy(_PAPER_DESIGN_DOCUMENT[0])


@pytest.fixture(scope="session")
def paper_design():
    """:func:`paper_design_document` as the design stage's frozen design (``as_design``)."""
    from chairpilot.design.control.training import as_design

    return as_design(paper_design_document())


@pytest.fixture
def umbmark_dir() -> Path:
    assert (UMBMARK_DIR / "datasets.csv").is_file(), "tests/data/optiodom-umbmark is missing"
    return UMBMARK_DIR


@pytest.fixture(scope="session")
def paper_model():
    from chairpilot.runtime.model import load_model

    return load_model()


def with_stand_in_controllers(doc: dict, *, seed: int = 0) -> dict:
    """A design document with the design stage's reference PI pair as ``pid`` and small seeded
    random weights as ``nn``: no training (fast, independent of it). The "NN" is not a
    controller: tests that need one use a trained design."""
    import numpy as np

    doc = dict(doc)
    ref = doc["verification"]["reference_pi"]
    doc["pid"] = {"method": "reference_pi (test)",
                  "v": {"kp": ref["v"]["kp"], "ki": ref["v"]["ki"], "kd": 0.0},
                  "w": {"kp": ref["w"]["kp"], "ki": ref["w"]["ki"], "kd": 0.0}}
    rng = np.random.default_rng(seed)
    doc["nn"] = {"learning_rate": 0.015, "weight_bound": 10.0,
                 **{k: {"hidden": (0.3 * rng.normal(size=(h, 3))).tolist(),
                        "output": (0.01 * rng.normal(size=h)).tolist(),
                        "input_scale": [1.0, 1.0, 1.0]} for k, h in (("v", 4), ("w", 5))}}
    return doc


def quick_report_stand_ins(mp: pytest.MonkeyPatch) -> None:
    """Make a quick report quicker, on the MonkeyPatch ``mp``: stand-in controllers (the
    reference PI pair and seeded random NN weights) instead of training, a 2 x 2 Monte Carlo
    and envelope, no C evaluation, a 3 m square; the physics check drives the PID pair only
    (the stand-in "NN" is no controller). The slow tests build the report unpatched."""
    import functools

    import chairpilot.runtime.trajectory as rt
    import chairpilot.simulation.physics.check as pc
    from chairpilot.design.report import experiments as ex

    def stand_in_training(design, *, seed):
        return with_stand_in_controllers(design.to_dict(), seed=seed)

    mp.setattr(ex, "_train_document", stand_in_training)
    mp.setattr(ex, "MC_QUICK", (2, 2))
    mp.setattr(ex, "ENVELOPE_QUICK", (2, 2))
    mp.setattr(ex, "_c_evaluation", lambda *a, **k: {})
    mp.setattr(rt, "square_trajectory", functools.partial(rt.square_trajectory, side=3.0))
    mp.setattr(pc, "physics_check", functools.partial(pc.physics_check, controllers=("pid",)))


def stored_paper_design_stage(mp: pytest.MonkeyPatch) -> None:
    """The report's design stage of the paper's chair from the stored design (on the
    MonkeyPatch ``mp``): :func:`paper_design_document` written as the report's design.json
    instead of deriving it again; tests/test_stored_designs.py checks the stored document
    against the design stage. Any other chair's model is refused (its design is not stored)."""
    from chairpilot.design.report import experiments as ex
    from chairpilot.runtime.artefact import dump_artefact
    from chairpilot.runtime.model import load_model

    paper = load_model()

    def design_stage(model, out_dir):
        assert model.plant == paper.plant and model.geometry == paper.geometry, \
            "the stored design stage is the paper's chair's"
        return dump_artefact(Path(out_dir) / "design.json", paper_design_document())

    mp.setattr(ex, "design_stage", design_stage)
