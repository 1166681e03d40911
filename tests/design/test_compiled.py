"""design/control/compiled.py: CasADi functions compiled to C, else CasADi's virtual machine."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

import chairpilot.runtime.cengine as cengine
from chairpilot.design.control.compiled import CompileConfig, compiled_functions

CC = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
needs_cc = pytest.mark.skipif(CC is None, reason="no C compiler")


def _kernel_and_chain(period=None, n=40):
    """A small nonlinear period (tanh, sqrt, fmax, sign) and a chain of ``n`` calls of it with
    its gradient: (period, chain builder). ``period``: the period to chain (default its own)."""
    import casadi as ca

    x, p, r = ca.SX.sym("x", 3), ca.SX.sym("p", 4), ca.SX.sym("r")
    e = r - x[0]
    du = p[3] * ca.tanh(p[0] * e + p[1] * x[1])
    xn = ca.vertcat(0.9 * x[0] + 0.1 * ca.fmax(-1.0, ca.fmin(1.0, x[1] + du)), x[1] + du,
                    x[2] + ca.sqrt(e * e + 1e-6) + ca.fmax(0.0, ca.sign(r) * (x[0] - r)))
    f = ca.Function("demo_period", [x, p, r], [xn])

    def chain(step):
        X, P, R = ca.MX.sym("x", 3), ca.MX.sym("p", 4), ca.MX.sym("r", n)
        s = X
        for i in range(n):
            s = step(s, P, R[i])
        return ca.Function("demo_chain", [X, P, R], [s[2], ca.gradient(s[2], P)])

    return f, chain


def _values(F, rng):
    out = []
    for _ in range(4):
        args = [rng.normal(0, 1, 3), rng.normal(0, 2, 4), rng.normal(0, 1, 40)]
        out += [np.asarray(v) for v in F(*args)]
    return out


@needs_cc
def test_compiled_functions_are_the_virtual_machines_to_the_bit(tmp_path):
    f, chain = _kernel_and_chain()
    kernels = [f, f.reverse(1)]
    loaded = compiled_functions("demo", kernels=kernels, cache=tmp_path)
    assert loaded is not None and loaded["demo_period"].class_name() != f.class_name()
    F = chain(loaded["demo_period"])  # the chain calls the compiled period (and its reverse)
    done = compiled_functions("demo", kernels=kernels, calls=[F], cache=tmp_path)
    assert done is not None
    vm, cc = _values(chain(f), np.random.default_rng(0)), _values(done["demo_chain"],
                                                                  np.random.default_rng(0))
    assert len(vm) == 8 and any(np.any(v != 0) for v in vm[1::2])
    for a, b in zip(vm, cc):
        np.testing.assert_array_equal(a, b)


@needs_cc
def test_a_library_is_built_once_and_keyed_by_its_source(tmp_path, monkeypatch):
    f, _ = _kernel_and_chain()
    assert compiled_functions("demo", kernels=[f], cache=tmp_path) is not None
    built = sorted(tmp_path.glob("*/demo.so"))
    assert len(built) == 1
    runs = []
    real = cengine.subprocess.run
    monkeypatch.setattr(cengine.subprocess, "run", lambda *a, **k: runs.append(a) or real(*a, **k))
    assert compiled_functions("demo", kernels=[f], cache=tmp_path) is not None
    assert runs == []  # the cache's
    import casadi as ca

    x = ca.SX.sym("x")
    h = ca.Function("demo_period", [x], [2.0 * x])  # another source under the same name
    assert compiled_functions("demo", kernels=[h], cache=tmp_path) is not None
    assert len(runs) == 1 and len(sorted(tmp_path.glob("*/demo.so"))) == 2


def test_without_a_compiler_or_when_disabled_there_is_none(tmp_path, monkeypatch):
    f, _ = _kernel_and_chain()
    assert compiled_functions("demo", kernels=[f], cache=tmp_path,
                              config=CompileConfig(enabled=False)) is None

    def none():
        raise cengine.CEngineError("no C compiler found")

    monkeypatch.setattr(cengine, "find_compiler", none)
    assert compiled_functions("demo", kernels=[f], cache=tmp_path) is None
    assert not list(tmp_path.iterdir())


def test_a_compiler_that_fails_gives_none(tmp_path, monkeypatch):
    f, _ = _kernel_and_chain()
    monkeypatch.setenv("CC", "false")  # exits 1 without output
    assert compiled_functions("demo", kernels=[f], cache=tmp_path) is None
    assert not list(tmp_path.glob("*/demo.so"))


@pytest.mark.parametrize("kw", [{"enabled": 1}, {"flags": ["-O1"]}, {"timeout_s": 0.0},
                                {"min_periods": -1}, {"min_periods": 1.5}])
def test_bad_settings_are_refused(kw):
    with pytest.raises((TypeError, ValueError)):
        CompileConfig(**kw)


@needs_cc
def test_a_cached_library_that_does_not_load_gives_none_and_is_built_again(tmp_path):
    f, _ = _kernel_and_chain()
    assert compiled_functions("demo", kernels=[f], cache=tmp_path) is not None
    (lib,) = tmp_path.glob("*/demo.so")
    lib.write_bytes(b"not a library")
    assert compiled_functions("demo", kernels=[f], cache=tmp_path) is None
    assert not lib.exists()  # dropped: the next call builds it again
    assert compiled_functions("demo", kernels=[f], cache=tmp_path) is not None
