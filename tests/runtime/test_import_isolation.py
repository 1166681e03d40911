"""The runtime never pulls in the design libraries (STYLE.md, docs/architecture.md)."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("casadi", "cvxpy", "scipy", "control", "matplotlib", "serial")
RUNTIME_MODULES = sorted(p.stem for p in (ROOT / "runtime").glob("*.py") if p.stem != "__init__")


def _loaded_heavy(code: str) -> list[str]:
    probe = (code + "\nimport sys\nheavy = %r\n"
             "print('HEAVY:' + ','.join(m for m in heavy if m in sys.modules))" % (HEAVY,))
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith("HEAVY:"))
    return [m for m in line[len("HEAVY:"):].split(",") if m]


def test_runtime_package_and_every_module_are_light():
    assert RUNTIME_MODULES, "no runtime modules found"
    code = "import chairpilot.runtime\n" + "\n".join(f"import chairpilot.runtime.{m}"
                                                   for m in RUNTIME_MODULES)
    assert _loaded_heavy(code) == []


@pytest.mark.parametrize("module", RUNTIME_MODULES)
def test_each_runtime_module_alone_is_light(module):
    assert _loaded_heavy(f"import chairpilot.runtime.{module}") == []


def test_cli_import_and_run_help_parser_are_light():
    code = ("import chairpilot.cli\np = chairpilot.cli.build_parser()\n"
            "try:\n    p.parse_args(['run', '--help'])\nexcept SystemExit:\n    pass\n")
    assert _loaded_heavy(code) == []


def test_probe_detects_a_heavy_import():
    assert "scipy" in _loaded_heavy("import scipy")
