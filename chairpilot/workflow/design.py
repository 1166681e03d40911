"""Derive and write a design, train it, generate its C (``chairpilot design``, ``train``,
``codegen``).

Each function imports the design stage (casadi, cvxpy, scipy, python-control) when it runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

from chairpilot.runtime.artefact import DriveDesign, dump_artefact
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.model import ChairModel

__all__ = ["design_steps", "write_design", "audit_table", "training_methods",
           "train_document", "write_trained", "evaluation_table", "generate_step",
           "generate_nmpc_step"]


# --------------------------------------------------------------------------- design

def design_steps() -> int:
    """How many steps :func:`write_design` reports to its progress bar."""
    from chairpilot.design.derivation.export import STEPS

    return len(STEPS)


def write_design(model: ChairModel | str | Path | None, out: str | Path, *, tracker: str = "kanayama",
                 progress: Any = None) -> DriveDesign:
    """Derive and verify the design of the model (a model file; None: the paper's chair) and
    write it atomically; returns it as read back.

    ``tracker``: ``kanayama`` or ``design`` (Kanayama's law, its gains chosen for the chair
    when it is trained), ``paper`` (the paper's gains as given), ``nmpc`` (also the NMPC
    tracker's parameters; Kanayama's gains stay, as its fallback). ``progress``: the bar
    (``update``) the derivation's steps advance.
    """
    from chairpilot.design.derivation.export import design_record
    from chairpilot.runtime.model import load_model

    m = model if isinstance(model, ChairModel) else load_model(model)
    # Kanayama's gains: the paper's as given, or chosen for the chair (also under the NMPC,
    # whose fallback they are)
    gains = "paper" if tracker == "paper" else ("design" if tracker == "design" else None)
    record = (design_record(m, tracker=gains) if progress is None
              else design_record(m, progress=progress, tracker=gains))
    if tracker == "nmpc":
        from chairpilot.design.control.nmpc import nmpc_params, with_nmpc

        record = with_nmpc(record, nmpc_params(record))
    return dump_artefact(out, record.to_dict())


def audit_table(design: DriveDesign) -> str:
    """The paper audit as an aligned table: the value the paper prints next to the one
    derived from the model."""
    from chairpilot.design.derivation.audit import format_table

    return str(format_table([row.to_dict() for row in design.audit]))


# --------------------------------------------------------------------------- training

def training_methods() -> tuple[str, ...]:
    """The names of ``train --method``."""
    from chairpilot.design.control.acceptance import TRAINING_METHODS

    return tuple(TRAINING_METHODS)


def train_document(design: DriveDesign, *, seed: int = 0, method: str = "episode",
                   **family: int) -> tuple[dict, dict]:
    """Train the neural pair, design the PID pair, evaluate and accept (``family``: the
    ``n_corners``, ``n_samples`` they are verified on; default the command line's); returns
    the trained design's document and the evaluation."""
    from chairpilot.design.control.acceptance import TRAINING_METHODS, train_design
    from chairpilot.design.control.training import NeuralTrainer

    if method not in TRAINING_METHODS:
        raise ChairpilotError(f"unknown training method {method!r} (expected one of "
                              f"{', '.join(TRAINING_METHODS)})")
    settings = cast("dict[str, Any]", TRAINING_METHODS[method])
    trainer = NeuralTrainer(seed=int(seed), **settings)
    doc, res = train_design(design, seed=int(seed), trainer=trainer, **family)
    return doc, res


def write_trained(design: DriveDesign, out: str | Path, *, seed: int = 0,
                  method: str = "episode") -> tuple[DriveDesign, dict]:
    """:func:`train_document`, written atomically to ``out``; returns the trained design as
    read back and the evaluation (``res["acceptance"]``: the acceptance on the tasks)."""
    doc, res = train_document(design, seed=seed, method=method)
    return dump_artefact(out, doc), res


def evaluation_table(res: dict) -> str:
    """The evaluation of every controller over the family as an aligned table."""
    from chairpilot.design.control.evaluation import format_table

    return str(format_table(res))


# --------------------------------------------------------------------------- codegen

def generate_step(design: DriveDesign, controller: str, out: str | Path, *,
                  feedforward: bool = True, n_vectors: int = 4000) -> Any:
    """The control step as C99 sources, a build file and test vectors in ``out``."""
    from chairpilot.design.codegen.drive_step import generate

    return generate(design, controller, out, feedforward=feedforward, n_vectors=n_vectors)


def generate_nmpc_step(design: DriveDesign, out: str | Path, *, n_vectors: int = 2000,
                       source: str | None = None) -> tuple[Path, dict]:
    """The NMPC iteration of the design's ``tracker.nmpc`` as C in ``out`` (at most 2000 test
    vectors); returns the directory and the manifest."""
    from chairpilot.design.codegen.nmpc_step import generate_nmpc
    from chairpilot.runtime.atomicfile import check_output_dir

    params = design.tracker.nmpc
    if params is None:
        raise ChairpilotError(f"{source or design.source}: tracker.nmpc: missing (make the "
                              "design with chairpilot design --tracker nmpc)")
    d = check_output_dir(out, option="--out")
    return d, generate_nmpc(params, d, n_vectors=min(n_vectors, 2000))
