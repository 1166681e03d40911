"""``chairpilot design``: derive, verify and export the drive-level design.

Loads ``--model`` (default: the paper's chair), builds the design
(:func:`chairpilot.workflow.design.write_design`), writes ``--out`` atomically, then prints the paper audit as an aligned table and
a one-line summary (nothing with ``--quiet``). A refused model or a design that does not verify
raises a one-line error (exit 2) and writes nothing.
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

from . import add_command

if TYPE_CHECKING:
    from chairpilot.api import DriveDesign

__all__ = ["command", "summary"]


def summary(design: "DriveDesign", out: str) -> str:
    """One line: where the design went, the compensator, verification and audit counts."""
    ver = design.verification
    checks = len(ver.checks) if ver.checks is not None else 0
    fam = ver.family
    plants = fam.n_corners_checked + fam.n_samples if fam is not None else 0
    comp = design.compensator
    counts = Counter(r.verdict for r in design.audit)
    audit = (", ".join(f"{counts[k]} {k}" for k in ("agrees", "rounding", "inconsistent"))
             if design.audit else "no paper audit (not the paper's model)")
    return (f"{out}: design for {design.provenance.model_source} verified "
            f"({checks} checks, {plants} family plants stable); compensator {comp.method} "
            f"({comp.A.shape[0]} states); jacobian v {design.jacobian_v:.4g}, "
            f"w {design.jacobian_w:.4g}; audit: {audit}")


def command(args) -> int:
    """Handler of ``chairpilot design [--model M.toml] [--out design.json] [--quiet]``."""
    from chairpilot.api import load_model
    from chairpilot.design.progress import Progress
    from chairpilot.workflow.design import audit_table, design_steps, write_design

    model = load_model(getattr(args, "model", None))
    quiet = bool(getattr(args, "quiet", False))
    mode = getattr(args, "tracker", None) or "kanayama"
    if quiet:
        design = write_design(model, args.out, tracker=mode)
    else:
        with Progress(design_steps(), "design") as bar:
            design = write_design(model, args.out, tracker=mode,
                                  progress=bar)
    if not quiet:
        if design.audit:
            print("Paper audit: the value the paper prints next to the one derived from the "
                  "model")
            print(audit_table(design))
        print(summary(design, str(args.out)))
    return 0


def register(sub) -> None:
    s = add_command(sub, "design", command,
                    help="derive, verify and export the drive-level design")
    s.add_argument("--model", help="model file (TOML); default: the paper's chair")
    s.add_argument("--out", default="build/design.json", help="design artefact to write")
    s.add_argument("--quiet", action="store_true", help="do not print the audit")
    s.add_argument("--tracker", choices=("kanayama", "design", "paper", "nmpc"),
                   default="kanayama",
                   help="kanayama (or design): Kanayama's law, kx, ky, ktheta chosen for this "
                   "chair when it is trained (unless the model file gives [tracker]); paper: "
                   "the paper's gains as given; nmpc: also fit and write the NMPC tracker's "
                   "parameters (tracker.nmpc; Kanayama's gains stay, as its fallback)")
