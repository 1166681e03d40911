"""The runtime never pulls in the design libraries (STYLE.md, docs/architecture.md).

Every probe runs in a fresh process: one Python process imports numpy (not a design library)
and forks a child per probe, which imports what the probe names and reports the heavy modules
it then holds; a Python start and a numpy import per probe are what this saves.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("casadi", "cvxpy", "scipy", "control", "matplotlib", "serial")
RUNTIME_MODULES = sorted(p.stem for p in (ROOT / "runtime").glob("*.py") if p.stem != "__init__")

# the probes' codes on stdin (JSON); one line "PROBES:" + JSON on stdout: per probe the heavy
# modules loaded after it, or "ERROR: ..." when it raised
FORK_PROBES = r"""
import json, os, sys
import numpy
heavy = %r
found = []
for code in json.loads(sys.stdin.read()):
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.close(r)
        try:
            exec(compile(code, "<probe>", "exec"), {"__name__": "__probe__"})
            msg = "HEAVY:" + ",".join(m for m in heavy if m in sys.modules)
        except BaseException as exc:
            msg = "ERROR: " + repr(exc)
        os.write(w, msg.encode())
        os._exit(0)
    os.close(w)
    with os.fdopen(r) as f:
        found.append(f.read())
    os.waitpid(pid, 0)
print("PROBES:" + json.dumps(found), flush=True)
""" % (HEAVY,)

PROBES = {
    "package": "import chairpilot.runtime\n" + "\n".join(f"import chairpilot.runtime.{m}"
                                                        for m in RUNTIME_MODULES),
    **{m: f"import chairpilot.runtime.{m}" for m in RUNTIME_MODULES},
    "cli": ("import chairpilot.cli\np = chairpilot.cli.build_parser()\n"
            "try:\n    p.parse_args(['run', '--help'])\nexcept SystemExit:\n    pass\n"),
    "scipy": "import scipy",
}


def _loaded_heavy(codes: list[str]) -> list[list[str]]:
    """The heavy modules each of ``codes`` loads, each in a process of its own."""
    r = subprocess.run([sys.executable, "-c", FORK_PROBES], input=json.dumps(codes),
                       capture_output=True, text=True, cwd=ROOT, timeout=300,
                       env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if x.startswith("PROBES:"))
    found = json.loads(line[len("PROBES:"):])
    assert len(found) == len(codes), found
    for code, msg in zip(codes, found):
        assert msg.startswith("HEAVY:"), f"{code}: {msg}"
    return [[m for m in msg[len("HEAVY:"):].split(",") if m] for msg in found]


@pytest.fixture(scope="module")
def heavy() -> dict[str, list[str]]:
    """Probe name -> the heavy modules loaded after it (all probes run once for the module)."""
    return dict(zip(PROBES, _loaded_heavy(list(PROBES.values()))))


def test_runtime_package_and_every_module_are_light(heavy):
    assert RUNTIME_MODULES, "no runtime modules found"
    assert len(PROBES) == len(RUNTIME_MODULES) + 3  # no module named like another probe
    assert heavy["package"] == []


@pytest.mark.parametrize("module", RUNTIME_MODULES)
def test_each_runtime_module_alone_is_light(heavy, module):
    assert heavy[module] == []


def test_cli_import_and_run_help_parser_are_light(heavy):
    assert heavy["cli"] == []


def test_probe_detects_a_heavy_import(heavy):
    assert "scipy" in heavy["scipy"]


def test_each_probe_starts_without_the_others_imports():
    """A child forked after another probe holds none of its imports: the second probe sees
    no scipy, and a failing probe is named."""
    assert _loaded_heavy(["import scipy", "pass"]) == [["scipy"], []]
    with pytest.raises(AssertionError, match="import no_such_module: ERROR"):
        _loaded_heavy(["import no_such_module"])
