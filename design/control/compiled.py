"""CasADi functions compiled to C when a C compiler is there; CasADi's virtual machine otherwise.

:func:`compiled_functions` writes the C that CasADi generates for some functions into two
files -- the ``kernels`` (the arithmetic, optimised with :attr:`CompileConfig.flags`) and the
``calls`` (functions that only call the kernels, such as an episode unrolled as a chain of calls
of one period and its reverse sweep: compiled without optimisation, ``#pragma GCC optimize
("O0")``, since optimising thousands of call sites costs more compile time than it saves) --
builds one shared library from them in the cache of
:func:`chairpilot.runtime.cengine.compile_cached` (keyed by the sha256 of both sources and the
compile command; written to a temporary name and renamed, so several processes may build it at
once), and loads the functions from it (:func:`casadi.external`; the reverse derivative of a
``calls`` function generated beside it under CasADi's name, ``adj1_<name>``, is found by
CasADi). ``-ffp-contract=off`` keeps the arithmetic the virtual machine's: no fused
multiply-add, every operation rounded as CasADi's interpreter rounds it (tested to the bit).

Without a compiler (``$CC``, cc, gcc, clang: :func:`chairpilot.runtime.cengine.find_compiler`),
with ``CompileConfig(enabled=False)``, or when the compiler fails, :func:`compiled_functions`
returns None and the caller keeps its CasADi functions (the virtual machine).

Example
-------
>>> fs = compiled_functions("demo", kernels=[f, f.reverse(1)], calls=[F])  # doctest: +SKIP
>>> F_c = fs["F"] if fs is not None else F                                 # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["CompileConfig", "COMPILE", "compiled_functions", "cache_root"]


@dataclass(frozen=True)
class CompileConfig:
    """How :func:`compiled_functions` compiles.

    Parameters
    ----------
    enabled : bool
        False: never compile (the virtual machine).
    flags : tuple of str
        the compiler's flags for the kernels (the calls file lowers its own optimisation);
        ``-ffp-contract=off`` keeps the virtual machine's rounding.
    timeout_s : float
        the compiler's time limit [s].
    min_periods : int
        for the caller: compile only what runs at least this many periods of an episode per
        evaluation (episodes x steps; the training's objective). The compiler takes about
        1-5 s per loop (125-500 steps); a short training (the tests': 14 episodes of 50
        steps, 15 iterations) saves less than that. The production trainings run 9625
        (11 plants x 7 episodes x 125 steps) to 38500.
    """

    enabled: bool = True
    flags: tuple[str, ...] = ("-O1", "-ffp-contract=off")
    timeout_s: float = 300.0
    min_periods: int = 4000

    def __post_init__(self):
        if not isinstance(self.enabled, bool):
            raise TypeError(f"enabled must be a bool, got {self.enabled!r}")
        if not (isinstance(self.flags, tuple) and all(isinstance(f, str) for f in self.flags)):
            raise TypeError(f"flags must be a tuple of strings, got {self.flags!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {self.timeout_s!r}")
        if not (isinstance(self.min_periods, int) and self.min_periods >= 0):
            raise ValueError(f"min_periods must be an int >= 0, got {self.min_periods!r}")


COMPILE = CompileConfig()

_CALLS_PRAGMA = '#ifdef __GNUC__\n#ifndef __clang__\n#pragma GCC optimize ("O0")\n#endif\n#endif\n'


def cache_root() -> Path:
    """The libraries' cache: ``training`` beside the compiled control step's
    (:func:`chairpilot.runtime.cengine.cache_dir`)."""
    from chairpilot.runtime.cengine import cache_dir

    return cache_dir().parent / "training"


def _source(functions: Sequence[Any], name: str) -> str:
    import casadi as ca

    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
    for f in functions:
        gen.add(f)
    return gen.dump()


def compiled_functions(name: str, *, kernels: Sequence[Any], calls: Sequence[Any] = (),
                       config: CompileConfig = COMPILE,
                       cache: Path | None = None) -> dict[str, Any] | None:
    """``kernels`` and ``calls`` (CasADi functions) compiled into one shared library and loaded
    from it: {name: the compiled function} for each, or None (no compiler, compiling disabled,
    or the compiler failed: keep the virtual machine's).

    A function of ``calls`` may call a function of ``kernels`` only as a
    :func:`casadi.external` of the same name (so that the call is a call of the kernel's C,
    not a copy of it); ``cache``: the cache directory (default :func:`cache_root`).
    """
    from chairpilot.runtime.cengine import CEngineError, compile_cached, find_compiler

    if not config.enabled:
        return None
    try:
        compiler = find_compiler()
    except CEngineError:
        return None
    srcs = {f"{name}_kernels.c": _source(kernels, f"{name}_kernels")}
    if calls:
        srcs[f"{name}_calls.c"] = _CALLS_PRAGMA + _source(calls, f"{name}_calls")

    def command(directory: Path, out: Path) -> list[str]:
        return [*compiler, *config.flags, "-fPIC", "-shared", "-Wl,-Bsymbolic",
                *(str(directory / s) for s in srcs), "-o", str(out), "-lm"]

    key = hashlib.sha256(" ".join(command(Path("."), Path("lib.so"))).encode())
    for file, text in srcs.items():
        key.update(b"\0" + file.encode() + b"\0" + text.encode())
    target = (cache if cache is not None else cache_root()) / key.hexdigest()[:32] / f"{name}.so"
    try:
        with tempfile.TemporaryDirectory(prefix="chairpilot-cc-") as tmp:
            for file, text in srcs.items():
                (Path(tmp) / file).write_text(text, encoding="utf-8")
            lib = compile_cached(target, lambda out: command(Path(tmp), out),
                                 sources=Path(tmp), timeout_s=config.timeout_s)
    except (CEngineError, OSError, subprocess.SubprocessError):
        return None
    import casadi as ca

    try:
        return {f.name(): ca.external(f.name(), str(lib)) for f in [*kernels, *calls]}
    except RuntimeError:  # a library CasADi cannot load: dropped, built again next time
        lib.unlink(missing_ok=True)
        return None
