"""The NMPC tracker's generated C (``chairpilot codegen --tracker nmpc``), loaded through ctypes.

The design stage (:mod:`chairpilot.design.codegen.nmpc_step`) writes one real-time iteration of
:func:`chairpilot.runtime.nmpc.nmpc_solve` as C99 (CasADi) with a manifest ``chairpilot_nmpc.json``; this
module (standard library and numpy only) checks the manifest against the parameters it is
asked to run (:func:`fingerprint`), compiles the sources once into the cache of
:mod:`chairpilot.runtime.cengine` and calls ``chairpilot_nmpc_solve(in, out)``.

Flat layouts (``[...]`` = number of values, N the horizon): in = s0[7] ref[(N+1) 5]
plan.s[(N+1) 7] plan.u[N 2] u_prev[2] u_prev2[2]; out = u[N 2] s[(N+1) 7] violation[1]
max_violation[1] (the first command's and the plan's largest constraint violation).
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import math
from pathlib import Path

import numpy as np

from .cengine import CEngineError, cache_dir, compile_cached, find_compiler
from .nmpc import (NU, NX, NmpcParams, NmpcPlan, NmpcResult, feasible_previous)

__all__ = ["KIND", "VERSION", "MANIFEST", "SOURCES", "API_SOURCE", "fingerprint", "in_size",
           "out_size", "pack_input", "pack_output", "NmpcEngine", "load_nmpc_engine"]

KIND = "chairpilot.nmpc_codegen"
VERSION = 1
MANIFEST = "chairpilot_nmpc.json"
API_SOURCE = "nmpc_api.c"
SOURCES = ("chairpilot_nmpc.c", API_SOURCE)
HEADERS = ("chairpilot_nmpc.h",)
CFLAGS = ("-std=c99", "-O2", "-fPIC", "-shared")


def fingerprint(p: NmpcParams) -> str:
    """sha256 over the parameters' document (what the C folds in)."""
    return hashlib.sha256(json.dumps(p.to_dict(), sort_keys=True).encode()).hexdigest()


def in_size(p: NmpcParams) -> int:
    n = p.horizon
    return NX + (n + 1) * 5 + (n + 1) * NX + n * NU + 2 * NU


def out_size(p: NmpcParams) -> int:
    n = p.horizon
    return n * NU + (n + 1) * NX + 2


def pack_input(p: NmpcParams, s0: np.ndarray, ref: np.ndarray, plan: NmpcPlan) -> np.ndarray:
    """The flat input of the C iteration (``plan.u_prev`` already within the limits)."""
    return np.concatenate([np.asarray(s0, float), np.asarray(ref, float).reshape(-1),
                           plan.s.reshape(-1), plan.u.reshape(-1), plan.u_prev, plan.u_prev2])


def pack_output(p: NmpcParams, res: NmpcResult) -> np.ndarray:
    """The flat output of the C iteration, from a numpy result."""
    return np.concatenate([res.plan.u.reshape(-1), res.plan.s.reshape(-1),
                           [res.violation, res.max_violation]])


def _sha256_file(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _manifest(directory: Path) -> dict:
    path = directory / MANIFEST
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise CEngineError(f"{path}: cannot read the NMPC manifest ({e})") from None
    if not isinstance(doc, dict) or doc.get("kind") != KIND or doc.get("version") != VERSION:
        raise CEngineError(f"{path}: kind: not a {KIND} manifest of version {VERSION}")
    sources = doc.get("sources")
    if not isinstance(sources, dict):
        raise CEngineError(f"{path}: sources: missing")
    for name in SOURCES + HEADERS:
        f = directory / name
        if not f.is_file() or _sha256_file(f) != sources.get(name):
            raise CEngineError(f"{f}: missing or changed since generation (sha256)")
    return doc


def _build(directory: Path, doc: dict) -> Path:
    compiler = find_compiler()
    key = hashlib.sha256()
    for name in SOURCES + HEADERS:
        key.update(name.encode() + b"\0" + doc["sources"][name].encode() + b"\0")
    key.update(" ".join([*compiler, *CFLAGS]).encode())
    target = cache_dir() / ("nmpc-" + key.hexdigest()[:32]) / "libchairpilot_nmpc.so"
    return compile_cached(
        target, lambda out: [*compiler, *CFLAGS, f"-I{directory}",
                             *(str(directory / s) for s in SOURCES), "-o", str(out), "-lm"],
        sources=directory)


class NmpcEngine:
    """The compiled iteration: :meth:`solve` has the signature of
    :func:`chairpilot.runtime.nmpc.nmpc_solve` (for :class:`chairpilot.runtime.nmpc.NmpcTracker`)."""

    def __init__(self, params: NmpcParams, library: Path):
        self.params = params
        self.library = library
        self._lib = ctypes.CDLL(str(library))
        fn = self._lib.chairpilot_nmpc_solve
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        self._fn = fn
        self._in = np.zeros(in_size(params))
        self._out = np.zeros(out_size(params))

    def eval(self, x: np.ndarray) -> np.ndarray:
        """The flat output for the flat input ``x`` (a copy)."""
        self._in[:] = x
        rc = self._fn(self._in.ctypes.data, self._out.ctypes.data)
        if rc != 0:
            raise CEngineError(f"{self.library}: chairpilot_nmpc_solve returned {rc}")
        return self._out.copy()

    def solve(self, p: NmpcParams, s0: np.ndarray, ref: np.ndarray, plan: NmpcPlan
              ) -> NmpcResult:
        """One real-time iteration in C (see :func:`chairpilot.runtime.nmpc.nmpc_solve`)."""
        if p is not self.params and fingerprint(p) != fingerprint(self.params):
            raise CEngineError("the compiled NMPC was generated for other parameters")
        u_prev = feasible_previous(p, plan.u_prev)
        plan = plan._replace(u_prev=u_prev)
        out = self.eval(pack_input(p, s0, ref, plan))
        n = p.horizon
        u = out[:n * NU].reshape(n, NU)
        s = out[n * NU:n * NU + (n + 1) * NX].reshape(n + 1, NX)
        violation, worst = float(out[-2]), float(out[-1])
        finite = bool(np.isfinite(out).all())
        ok = finite and violation <= p.solver.violation_tol
        new = NmpcPlan(s=s, u=u, u_prev=u[0].copy(), u_prev2=u_prev)
        return NmpcResult(plan=new, ok=ok, violation=violation if finite else math.inf,
                          max_violation=worst if finite else math.inf)


def load_nmpc_engine(directory: str | Path, params: NmpcParams) -> NmpcEngine:
    """The engine of ``directory`` (``chairpilot codegen --tracker nmpc``), compiled once.

    Raises
    ------
    CEngineError
        a missing or changed source, a manifest for other parameters, no compiler.
    """
    d = Path(directory)
    doc = _manifest(d)
    if doc.get("fingerprint") != fingerprint(params):
        raise CEngineError(f"{d / MANIFEST}: fingerprint: generated for other NMPC parameters "
                           "than the design's tracker.nmpc (run chairpilot codegen --tracker "
                           "nmpc again)")
    return NmpcEngine(params, _build(d, doc))
