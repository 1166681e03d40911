"""Every module's docstring examples run, each module imported by its installed name.

The repository keeps its top-level folders (runtime/, design/, ...) while the package is
``chairpilot.*``, so pytest's ``--doctest-modules`` (which names a module by its path) would import
``runtime.loop`` beside ``chairpilot.runtime.loop``: two copies of every class. This runs the
examples of ``chairpilot.runtime.loop`` itself, with pytest's default option flags (ELLIPSIS).
"""

import ast
import builtins
import doctest
import importlib
import importlib.util
import io
import pkgutil
from pathlib import Path

import pytest


SUBPACKAGES = ("chairpilot", "chairpilot.runtime", "chairpilot.hw_io", "chairpilot.simulation",
               "chairpilot.design")


def _modules() -> list[str]:
    names = set(SUBPACKAGES)
    for package in SUBPACKAGES:
        path = importlib.import_module(package).__path__
        names.update(info.name for info in pkgutil.walk_packages(path, package + "."))
    return sorted(names)


def _has_examples(name: str) -> bool:
    return ">>>" in _source(name)


def _source(name: str) -> str:
    spec = importlib.util.find_spec(name)
    return Path(spec.origin).read_text(encoding="utf-8") if spec and spec.origin else ""


def _every_example_skipped(name: str) -> bool:
    """Every '>>>' line carries ``doctest: +SKIP`` (an example of use that needs files or time)."""
    lines = [ln for ln in _source(name).splitlines() if ln.lstrip().startswith(">>>")]
    return all("+SKIP" in ln for ln in lines)


MODULES = _modules()
WITH_EXAMPLES = [m for m in MODULES if _has_examples(m)]
RUNNABLE = [m for m in WITH_EXAMPLES if not _every_example_skipped(m)]
ONLY_SKIPPED = [m for m in WITH_EXAMPLES if _every_example_skipped(m)]


def test_every_package_is_walked():
    for name in ("chairpilot.api", "chairpilot.cli", "chairpilot.commands.simulate",
                 "chairpilot.runtime.loop", "chairpilot.hw_io.base",
                 "chairpilot.simulation.physics.chair", "chairpilot.design.control.pid"):
        assert name in MODULES, name
    assert all(m.startswith("chairpilot") for m in MODULES)
    assert len(RUNNABLE) > 20


def _doctests(name: str):
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    tests = [t for t in finder.find(module, name) if t.examples]
    assert tests, f"{name}: '>>>' in the source but no example found"
    return module, sorted(tests, key=lambda t: t.name)


@pytest.mark.parametrize("name", RUNNABLE)
def test_module_examples(name):
    _, tests = _doctests(name)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    out = io.StringIO()
    ran = 0
    for test in tests:
        runner.run(test, out=out.write, clear_globs=True)
        ran += sum(not ex.options.get(doctest.SKIP) for ex in test.examples)
    assert runner.failures == 0, out.getvalue()
    assert ran > 0


@pytest.mark.parametrize("name", ONLY_SKIPPED)
def test_skipped_examples_call_what_exists(name):
    """Examples that cannot run here (they need a chair's files or minutes of work) still parse,
    their imports import, and every function or class they call by name exists where the
    example finds it: in the module, in an import of the example, or assigned before."""
    module, tests = _doctests(name)
    for test in tests:
        known = set(vars(module)) | set(dir(builtins))
        for ex in test.examples:
            tree = ast.parse(ex.source)
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and node.module:
                    imported = importlib.import_module(node.module)
                    for alias in node.names:
                        assert hasattr(imported, alias.name), f"{test.name}: {ex.source}"
                        known.add(alias.asname or alias.name)
                elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
                    known.add(node.id)
            called = {n.func.id for n in ast.walk(tree)
                      if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
            missing = called - known
            assert not missing, f"{test.name}: {sorted(missing)} not defined for: {ex.source}"
