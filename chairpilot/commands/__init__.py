"""The subcommands of ``chairpilot``: one module per group, each a thin layer over the API.

Every module defines ``register(sub)``, which adds its subcommand parsers to the ``chairpilot``
parser and sets each one's ``handler`` (``handler(args) -> int``). A handler parses its
options, calls :mod:`chairpilot.api` or the workflow behind it (:mod:`chairpilot.workflow`)
and prints; of the layers underneath it uses only the errors, the version, the signal handling,
the atomic writer and the progress bar (tests/chairpilot/test_handlers_use_the_api.py). Modules
import nothing from the design stage at module level, so building the parser (and running the
chair-side commands) never loads it.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable

__all__ = ["add_command", "Handler"]

Handler = Callable[[argparse.Namespace], int]


class _DefaultsFormatter(argparse.HelpFormatter):
    """Help that shows each option's default, unless it has none or the help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (default is not None and default is not False and default is not argparse.SUPPRESS
                and "(default" not in text and action.option_strings):
            text += " (default: %(default)s)"
        return text


def add_command(sub, name: str, handler: Handler, *, help: str,
                description: str | None = None) -> argparse.ArgumentParser:
    """Add subcommand ``name``; its ``--help`` shows every option's default."""
    parser = sub.add_parser(name, help=help, description=description or help,
                            formatter_class=_DefaultsFormatter)
    parser.set_defaults(handler=handler)
    return parser
