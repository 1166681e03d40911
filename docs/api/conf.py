"""Sphinx configuration of chairpilot's reference documentation (docs/api).

Build (warnings are errors)::

    .venv/bin/python -m sphinx -W --keep-going -b html docs/api build/docs/html

and run the tutorial's examples with ``-b doctest`` (same arguments, another output dir).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # the packages, when the project is not installed
os.environ.setdefault("MPLBACKEND", "Agg")

from chairpilot.runtime.version import __version__  # noqa: E402

project = "chairpilot"
author = "the chairpilot authors"
copyright = "the chairpilot authors"
version = release = __version__

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.napoleon",
    "sphinx.ext.doctest",
]

# numpydoc-style docstrings, read by napoleon (no numpydoc validation of the older internals)
napoleon_google_docstring = False
napoleon_numpy_docstring = True
napoleon_use_rtype = False
napoleon_use_ivar = True
napoleon_preprocess_types = False
autodoc_member_order = "bysource"
autodoc_typehints = "signature"
autodoc_default_options = {"show-inheritance": False}
autodoc_class_signature = "separated"

# the doctest builder runs the tutorial's ``.. doctest::`` blocks; the docstrings' examples
# run under pytest (--doctest-modules), in their modules' namespaces
doctest_test_doctest_blocks = ""
doctest_global_setup = """
import warnings
warnings.simplefilter("ignore")
"""

exclude_patterns = ["_build"]
html_theme = "alabaster"
html_static_path: list[str] = []
html_show_sourcelink = False


# --------------------------------------------------------------------------- docstrings
# Two shapes of the older docstrings that reST reads otherwise, fixed before napoleon reads
# them (the source files are not changed):
# * scikit-learn-style learned attributes end in an underscore (``geometry_``); in reST a word
#   ending in "_" is a hyperlink reference: such words are escaped outside literals/examples;
# * an "Attributes (after fit)" heading that is not a numpydoc section, followed by an aligned
#   table (name : type   meaning): read as numpydoc's Attributes section.
import re  # noqa: E402

_TRAILING_UNDERSCORE = re.compile(r"(?<![\w`\\])([A-Za-z][A-Za-z0-9_]*[A-Za-z0-9])_(?![\w`])")
_ROLE = re.compile(r":\w+:`~?([^`]+)`")
_FREE_HEADING = re.compile(r"^(\s*)([A-Z][\w ]*\(.+\))\s*$")


def _escape_line(line: str) -> str:
    if line.lstrip().startswith((">>>", "...")):
        return line
    parts = line.split("``")
    for i in range(0, len(parts), 2):  # outside ``literals``
        parts[i] = _TRAILING_UNDERSCORE.sub(r"\1\\_", parts[i])
    return "``".join(parts)


def _is_underline(line: str) -> bool:
    text = line.strip()
    return len(text) >= 3 and set(text) == {"-"}


def _table_row(line: str, indent: str) -> list[str]:
    """``name : type      meaning`` -> numpydoc's ``name : type`` and an indented meaning."""
    body = line[len(indent):] if line.startswith(indent) else line.lstrip()
    if body.startswith(" "):  # a continuation of the meaning
        return [f"{indent}    {_escape_line(body.strip())}"]
    parts = re.split(r"\s{2,}", body.strip(), maxsplit=1)
    out = [f"{indent}{parts[0]}"]
    if len(parts) > 1:
        out.append(f"{indent}    {_escape_line(parts[1])}")
    return out


def _fix_lines(lines: list[str]) -> list[str]:
    out: list[str] = []
    i = 0
    while i < len(lines):
        m = _FREE_HEADING.match(lines[i])
        if m and i + 1 < len(lines) and _is_underline(lines[i + 1]):
            indent, title = m.group(1), m.group(2)
            if title.startswith("Attributes"):  # numpydoc's section; the rest as a note
                out += [f"{indent}Attributes", f"{indent}----------"]
                i += 2
                while i < len(lines) and lines[i].strip():
                    out += _table_row(lines[i], indent)
                    i += 1
                continue
        out.append(_escape_line(lines[i]))
        i += 1
    return out


def _process_docstring(app, what, name, obj, options, lines) -> None:
    lines[:] = _fix_lines(lines)


def setup(app) -> None:
    app.connect("autodoc-process-docstring", _process_docstring, priority=100)
