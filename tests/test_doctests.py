"""Every module's docstring examples run, each module imported by its installed name.

The repository keeps its top-level folders (runtime/, design/, ...) while the package is
``chairpilot.*``, so pytest's ``--doctest-modules`` (which names a module by its path) would import
``runtime.loop`` beside ``chairpilot.runtime.loop``: two copies of every class. This runs the
examples of ``chairpilot.runtime.loop`` itself, with pytest's default option flags (ELLIPSIS).
"""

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
    spec = importlib.util.find_spec(name)
    return bool(spec and spec.origin and ">>>" in Path(spec.origin).read_text(encoding="utf-8"))


MODULES = _modules()
WITH_EXAMPLES = [m for m in MODULES if _has_examples(m)]


def test_every_package_is_walked():
    for name in ("chairpilot.api", "chairpilot.cli", "chairpilot.commands.simulate",
                 "chairpilot.runtime.loop", "chairpilot.hw_io.base",
                 "chairpilot.simulation.physics.chair", "chairpilot.design.control.pid"):
        assert name in MODULES, name
    assert all(m.startswith("chairpilot") for m in MODULES)
    assert len(WITH_EXAMPLES) > 20


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_module_examples(name):
    module = importlib.import_module(name)
    finder = doctest.DocTestFinder(exclude_empty=True)
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    out = io.StringIO()
    tests = [t for t in finder.find(module, name) if t.examples]
    ran = 0
    for test in sorted(tests, key=lambda t: t.name):
        runner.run(test, out=out.write, clear_globs=True)
        ran += sum(not ex.options.get(doctest.SKIP) for ex in test.examples)
    failed = runner.failures
    assert failed == 0, out.getvalue()
    assert tests, f"{name}: '>>>' in the source but no example found"
    if ran == 0:
        pytest.skip("every example marked SKIP")
