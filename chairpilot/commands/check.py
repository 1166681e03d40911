"""``chairpilot check FILE.json``: validate any artefact with the runtime's own loader."""

from __future__ import annotations

import argparse

from . import add_command

__all__ = ["command", "register"]


def command(args: argparse.Namespace) -> int:
    """Print ``FILE: valid (Kind, sha256 ...)``; a refused file raises a one-line error.
    ``--model M.toml`` checks a model file, its ``[backend.NAME]`` sections included."""
    if getattr(args, "model", None):
        return _check_model(args)
    from chairpilot.api import load_artefact
    from chairpilot.runtime.errors import ChairpilotError

    if args.file is None:
        raise ChairpilotError("give FILE.json (an artefact) or --model M.toml (a model file)")

    obj = load_artefact(args.file)
    sha = getattr(obj, "sha256", None)  # learned weights load as their nn section, unsealed
    print(f"{args.file}: valid ({type(obj).__name__}"
          + (f", sha256 {sha[:12]})" if sha else ")"))
    return 0


def _check_model(args: argparse.Namespace) -> int:
    from chairpilot.runtime.errors import ChairpilotError
    from chairpilot.workflow.artefacts import check_model_file

    if args.file is not None:
        raise ChairpilotError("give either FILE.json or --model M.toml, not both")
    model, sections = check_model_file(args.model)
    extra = f", backends: {', '.join(sections)}" if sections else ""
    print(f"{args.model}: valid model file (sha256 {model.sha256[:12]}{extra})")
    return 0


def register(sub) -> None:
    s = add_command(sub, "check", command,
                    help="validate any artefact with the runtime's loader")
    s.add_argument("file", metavar="FILE.json", nargs="?",
                   help="design, calibration or weights artefact")
    s.add_argument("--model", metavar="M.toml",
                   help="check a model file instead (its [backend.NAME] sections included)")
