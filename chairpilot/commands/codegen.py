"""``chairpilot codegen``: the control step as C99 sources, a build file and test vectors.

    chairpilot codegen --design design.json [--controller nn|pid] [--no-feedforward]
                       [--vectors N] [--tracker nmpc] --out DIR

The work is in :mod:`chairpilot.workflow.design` (the design stage's code generation, imported
when the command runs, never at module level).
``--out`` is a directory (created when missing; an existing entry that is not a directory, or
a file in it that is not a regular file, is refused and never replaced). The generated
directory is what ``chairpilot simulate|run --engine c --c-sources DIR`` loads.
"""

from __future__ import annotations

import argparse

from . import add_command

__all__ = ["command", "register"]


def command(args) -> int:
    """Handler of ``chairpilot codegen``."""
    from chairpilot.api import load_design
    from chairpilot.workflow.design import generate_step

    design = load_design(args.design)
    if getattr(args, "tracker", "kanayama") == "nmpc":
        return _nmpc(args, design)
    res = generate_step(design, args.controller, args.out,
                        feedforward=not args.no_feedforward, n_vectors=args.vectors)
    step = res.manifest["functions"]["chairpilot_step"]
    ins = res.manifest["instructions"]
    ops = ins["track"] + ins["limit_front"] + ins["drive"]
    print(f"{res.directory}: C step of {args.design} ({args.controller}): "
          f"{len(res.files)} files, chairpilot_step {step['n_in']} inputs -> {step['n_out']} "
          f"outputs ({ops} operations, {ins['limit_bisect']} more in a limiter bisection), "
          f"{res.n_vectors} test vectors; build with: make -C {res.directory} check")
    return 0


def _nmpc(args, design) -> int:
    """``--tracker nmpc``: the NMPC iteration of the design's tracker.nmpc as C."""
    from chairpilot.workflow.design import generate_nmpc_step

    out, m = generate_nmpc_step(design, args.out, n_vectors=args.vectors,
                                source=str(args.design))
    print(f"{out}: NMPC iteration of {args.design} in C: horizon {m['horizon']}, "
          f"{m['qp_iterations']} interior-point iterations, chairpilot_nmpc_solve "
          f"{m['n_in']} inputs -> {m['n_out']} outputs, {m['n_vectors']} test vectors; used by "
          "simulate|run --tracker nmpc --engine c --nmpc-sources DIR")
    return 0


def _vectors(text: str) -> int:
    """``--vectors``: a whole number of steps in [1, 10^6]."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 1_000_000:
        raise argparse.ArgumentTypeError(f"expected a whole number in [1, 1000000], got {text!r}")
    return value


def register(sub) -> None:
    s = add_command(sub, "codegen", command,
                    help="generate the control step as C99 sources with test vectors")
    s.add_argument("--design", required=True, help="design artefact (JSON)")
    s.add_argument("--controller", choices=("nn", "pid"), default="nn",
                   help="drive-level controller")
    s.add_argument("--no-feedforward", action="store_true",
                   help="leave out the design's static reference feed-forward (as simulate "
                   "--no-feedforward)")
    s.add_argument("--vectors", type=_vectors, default=4000, metavar="N",
                   help="steps of test vectors from the Python runtime")
    s.add_argument("--tracker", choices=("kanayama", "nmpc"), default="kanayama",
                   help="nmpc: generate the NMPC tracker's real-time iteration (the design's "
                   "tracker.nmpc) instead of the control step")
    s.add_argument("--out", required=True, help="output directory")
