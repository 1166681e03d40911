"""The command handlers parse, call the API and print: read from their imports.

Every module of chairpilot/commands/ may import the standard library, argparse helpers, each
other, ``chairpilot.api`` and ``chairpilot.workflow`` (the workflow the API re-exports), and of
the layers underneath only what every command line needs: the errors, the version, the signal
handling, the atomic writer and the progress bar. Any other import of chairpilot.runtime,
chairpilot.hw_io, chairpilot.simulation or chairpilot.design -- at the top of the file or inside
a function, ``import x``, ``from x import y`` or ``importlib.import_module("x")`` -- means a
handler does workflow of its own, and fails here.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COMMANDS = sorted((ROOT / "chairpilot" / "commands").glob("*.py"))
#: the layers a handler must reach through the API
LAYERS = ("chairpilot.runtime", "chairpilot.hw_io", "chairpilot.simulation", "chairpilot.design")
#: what a handler may still import from them
ALLOWED = frozenset({
    "chairpilot.runtime.errors", "chairpilot.hw_io.errors", "chairpilot.design.errors",
    "chairpilot.runtime.version",
    "chairpilot.runtime.termination",
    "chairpilot.runtime.atomicfile",
    "chairpilot.design.progress",
})


def imported_modules(source: str, package: str = "chairpilot.commands") -> list[tuple[int, str]]:
    """``(line, module)`` of every import in ``source`` (a module of ``package``): for
    ``from M import N`` it is ``M.N`` (``from chairpilot.runtime import errors`` is
    ``chairpilot.runtime.errors``; a name inside an allowed module is allowed)."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                found.append((node.lineno, f"{base}.{a.name}"))
        elif (isinstance(node, ast.Call) and isinstance(node.func, (ast.Attribute, ast.Name))
              and (node.func.attr if isinstance(node.func, ast.Attribute)
                   else node.func.id) in ("import_module", "__import__")
              and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            found.append((node.lineno, node.args[0].value))
    return found


def _in_layers(module: str) -> bool:
    return any(module == layer or module.startswith(layer + ".") for layer in LAYERS)


def _allowed(module: str) -> bool:
    return not _in_layers(module) or any(module == a or module.startswith(a + ".")
                                         for a in ALLOWED)


def violations(source: str) -> list[str]:
    """The imports of ``source`` past the API, as ``line N: module``."""
    return [f"line {line}: {m}" for line, m in imported_modules(source) if not _allowed(m)]


def test_every_command_module_is_read():
    names = {p.stem for p in COMMANDS}
    assert {"calibrate", "simulate", "identify", "emulate", "check", "train"} <= names


@pytest.mark.parametrize("path", COMMANDS, ids=lambda p: p.stem)
def test_the_handler_reaches_the_layers_only_through_the_api(path):
    bad = violations(path.read_text(encoding="utf-8"))
    assert bad == [], (f"{path.relative_to(ROOT)} imports past chairpilot.api (move the work "
                       "into the API): " + "; ".join(bad))


def test_the_checker_sees_every_form_of_import():
    source = ("import chairpilot.runtime.model\n"
              "from chairpilot.simulation import harness\n"
              "def f():\n"
              "    from chairpilot.design.control.training import NeuralTrainer\n"
              "    import importlib\n"
              "    importlib.import_module('chairpilot.hw_io.serial_chair')\n"
              "from chairpilot.runtime import errors\n"
              "from chairpilot.runtime.atomicfile import write_json_atomic\n"
              "from chairpilot.design.progress import Progress\n"
              "from chairpilot.api import simulate\n"
              "from . import add_command\n")
    assert violations(source) == ["line 1: chairpilot.runtime.model",
                                  "line 2: chairpilot.simulation.harness",
                                  "line 4: chairpilot.design.control.training.NeuralTrainer",
                                  "line 6: chairpilot.hw_io.serial_chair"]
