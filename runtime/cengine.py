"""The compiled control step: the generated C of ``chairpilot codegen``, loaded through ctypes.

The design stage (:mod:`chairpilot.design.codegen.drive_step`) builds the control step symbolically in CasADi from the
runtime's own kernels and writes C99 sources (no heap: every function has one flat input and
one flat output array, the work arrays are static), a manifest and test vectors into a
directory. This module -- standard library and numpy only, like the whole runtime -- turns such
a directory into something the loop can call:

1. :func:`read_manifest` validates ``chairpilot_codegen.json`` (kind, version, the sha256 of
   every source file, the state layout);
2. :func:`build_library` compiles the sources into a shared library in a cache directory keyed
   by the sha256 of the sources and the compile command (``$XDG_CACHE_HOME/chairpilot/cengine``,
   default ``~/.cache/chairpilot/cengine``), once: later loads reuse it. The compiler is ``$CC``
   or the first of ``cc``, ``gcc``, ``clang`` on the ``PATH``; none gives one line saying so;
3. :class:`CEngine` loads it with ctypes and offers the two pieces the loop runs between the
   Python supervisor's decisions -- :meth:`CEngine.track` (the tracking law) and
   :meth:`CEngine.drive_step` (drive loops, anti-windup, the PID fallback, the compensator),
   with the signatures of :func:`chairpilot.runtime.tracker.tracker_step` and
   :func:`chairpilot.runtime.drive.drive_step` -- and the whole step :meth:`CEngine.step_flat` (tracker,
   S4 limits, drive, compensator) for benchmarks and the equality tests.

Where the sources come from: the runtime never generates them (that needs CasADi, the design
stage). ``chairpilot codegen --design D --controller C --out DIR`` writes them once, on any
machine with the design extra; ``simulate|run --engine c --c-sources DIR`` then needs only a C
compiler, the standard library and numpy. Without ``--c-sources``, the command asks the design
stage to generate them into ``$XDG_CACHE_HOME/chairpilot/cengine/sources/<key>``
(:func:`chairpilot.design.codegen.drive_step.engine_for`), which needs casadi.

The C coefficients are baked in. :func:`coefficients_fingerprint` (a sha256 over every number
the C step folds in) is written into the manifest by the generator and compared with the
loop's own coefficients by :meth:`CEngine.check`: a compiled step never runs with a design,
controller or option it was not generated for.

Flat layouts (``[...]`` = number of values):

* drive state (:class:`DriveLayout`): e1[2] e2[2] u[2] u_chair[2] xk[nk] weights[2 H 4]
  gradients[2 H 4] t_lag[2] env[2] grow_count[2] fallback[1] reason[1] (packed weights as in
  :mod:`chairpilot.runtime.drive`, H = the larger hidden layer, 0 without a neural pair);
* ``track``: in x y theta x_r y_r theta_r v_r w_r, out v_t w_t;
* ``limit``: in v w a alpha (the limiter state) v_t w_t scale, out v_c w_c and the new state[4];
* ``drive``: in state, target[2], measured[2], learn (0 or 1); out u_chair[2] u[2] new state;
* ``step``: in pose[3] ref[5] scale measured[2] learn, then the step's state = limiter[4] and
  the drive state; out v_t w_t v_c w_c u_chair[2] u[2], then the new step state.

Example
-------
>>> eng = load_engine("build/codegen")                       # doctest: +SKIP
>>> v_t, w_t = eng.track(design.tracker, (0.0, 0.0, 0.0), ref)  # doctest: +SKIP
"""

from __future__ import annotations

import ctypes
import hashlib
import json
import os
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .artefact import DriveDesign
from .drive import DriveCoeffs, DriveState, _packed_fields, _state_packed, _view_index
from .errors import ChairpilotError, too_long_integer
from .limits import MotionLimits, motion_limits
from .model import TrackerGains

__all__ = ["CEngineError", "DriveLayout", "Manifest", "CEngine", "MANIFEST_NAME",
           "MANIFEST_KIND", "MANIFEST_VERSION", "SOURCES", "TRACK_IN", "TRACK_OUT", "LIMIT_IN",
           "LIMIT_OUT", "DRIVE_IN_EXTRA", "DRIVE_OUT_EXTRA", "STEP_IN_EXTRA", "STEP_OUT_EXTRA",
           "STEP_STATE_EXTRA",
           "drive_layout", "drive_state_vector", "drive_state_from_vector",
           "coefficients_fingerprint", "read_manifest", "find_compiler", "compile_command",
           "cache_dir", "build_library", "load_engine"]

MANIFEST_NAME = "chairpilot_codegen.json"
MANIFEST_KIND = "chairpilot.codegen"
MANIFEST_VERSION = 1
#: the C sources of a codegen directory, in compile order
SOURCES = ("chairpilot_step.c", "chairpilot_api.c")
#: the headers they include
HEADERS = ("chairpilot_step.h", "chairpilot_api.h")
TRACK_IN, TRACK_OUT = 8, 2
LIMIT_IN, LIMIT_OUT = 7, 6
DRIVE_IN_EXTRA, DRIVE_OUT_EXTRA = 5, 4  # besides the drive state
STEP_IN_EXTRA, STEP_OUT_EXTRA = 12, 8  # besides the step's state
STEP_STATE_EXTRA = 4  # the step's state: the limiter's (v, w, a, alpha), then the drive state
#: the C flags of the cached build (the generated file must also pass -Wall -Wextra -Werror)
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fPIC", "-shared")


class CEngineError(ChairpilotError, RuntimeError):
    """The compiled step cannot be built or loaded, or does not belong to this design."""


# --------------------------------------------------------------------------- state layout

@dataclass(frozen=True)
class DriveLayout:
    """Where each part of :class:`chairpilot.runtime.drive.DriveState` lies in the flat C state.

    Attributes
    ----------
    nk : compensator states
    n_hidden : (H_v, H_w) hidden units of the neural pair ((0, 0) without one)
    """

    nk: int
    n_hidden: tuple[int, int]

    @property
    def h(self) -> int:
        """Units per loop in the packed weights (the larger hidden layer)."""
        return max(self.n_hidden)

    @property
    def n_weights(self) -> int:
        """Packed weights of both loops, 2 H 4."""
        return 8 * self.h

    @property
    def size(self) -> int:
        """Length of the flat drive state."""
        return 8 + self.nk + 2 * self.n_weights + 8

    def offsets(self) -> dict[str, tuple[int, int]]:
        """(start, stop) of each part, in the order of the flat state."""
        parts = (("e1", 2), ("e2", 2), ("u", 2), ("u_chair", 2), ("xk", self.nk),
                 ("weights", self.n_weights), ("gradients", self.n_weights), ("t_lag", 2),
                 ("env", 2), ("grow_count", 2), ("fallback", 1), ("reason", 1))
        out, i = {}, 0
        for name, n in parts:
            out[name] = (i, i + n)
            i += n
        return out


def drive_layout(coeffs: DriveCoeffs) -> DriveLayout:
    """The flat layout of the drive state of ``coeffs``."""
    return DriveLayout(int(coeffs.comp_A.shape[0]),
                       (int(coeffs.hidden[0].shape[-2]), int(coeffs.hidden[1].shape[-2])))


def drive_state_vector(layout: DriveLayout, state: DriveState) -> np.ndarray:
    """The flat C drive state of one chair's :class:`chairpilot.runtime.drive.DriveState`."""
    p, g = _state_packed(state)
    return np.concatenate([
        state.e1, state.e2, state.u, state.u_chair, np.reshape(state.xk, -1),
        np.reshape(p, -1), np.reshape(g, -1), state.t_lag, state.env,
        np.asarray(state.grow_count, dtype=float),
        [float(state.fallback), float(state.reason)]]).astype(float)


def drive_state_from_vector(layout: DriveLayout, x: np.ndarray) -> DriveState:
    """The :class:`chairpilot.runtime.drive.DriveState` of a flat C drive state (one chair)."""
    o = layout.offsets()

    def part(name: str) -> np.ndarray:
        a, b = o[name]
        return x[a:b].copy()

    h = layout.h
    p, g = part("weights").reshape(2, h, 4), part("gradients").reshape(2, h, 4)
    hid, out, ghid, gout, packed = _packed_fields(p, g, _view_index(layout.n_hidden))
    return DriveState(e1=part("e1"), e2=part("e2"), u=part("u"), u_chair=part("u_chair"),
                      xk=part("xk"), hidden=hid, output=out, grad_hidden=ghid, grad_output=gout,
                      t_lag=part("t_lag"), env=part("env"),
                      grow_count=part("grow_count").astype(np.int64),
                      fallback=np.array(x[o["fallback"][0]] != 0.0),
                      reason=np.array(int(x[o["reason"][0]]), dtype=np.int64), packed=packed)


def coefficients_fingerprint(coeffs: DriveCoeffs, gains: TrackerGains,
                             limits: MotionLimits) -> str:
    """sha256 over every number and option the generated step folds in (hex)."""
    def num(a: Any) -> Any:
        return np.asarray(a, dtype=float).tolist()

    doc = {
        "controller": coeffs.controller, "adapt": bool(coeffs.adapt), "ts": float(coeffs.ts),
        "u_max": num(coeffs.u_max), "kp": num(coeffs.kp), "ki": num(coeffs.ki),
        "kd": num(coeffs.kd), "jacobian": num(coeffs.jacobian),
        "hidden": [num(h) for h in coeffs.hidden], "output": [num(o) for o in coeffs.output],
        "input_scale": [num(s) for s in coeffs.input_scale],
        "learning_rate": float(coeffs.learning_rate), "weight_bound": float(coeffs.weight_bound),
        "comp": [num(coeffs.comp_A), num(coeffs.comp_B), num(coeffs.comp_C),
                 num(coeffs.comp_D), num(coeffs.comp_sign)],
        "feedforward": num(coeffs.feedforward), "growth_factor": float(coeffs.growth_factor),
        "growth_floor": num(coeffs.growth_floor), "growth_steps": int(coeffs.growth_steps),
        "tau_ref": float(coeffs.tau_ref), "tau_env": float(coeffs.tau_env),
        "rest": [float(coeffs.consts.rest[0]), float(coeffs.rest_speed)],
        "tracker": [float(gains.kx), float(gains.ky), float(gains.ktheta)],
        "limits": [float(limits.v_max), float(limits.w_max), float(limits.a_max),
                   float(limits.alpha_max), float(limits.jerk_max),
                   float(limits.angular_jerk_max), float(limits.wheel_speed_max),
                   float(limits.half_track)],
    }
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


# --------------------------------------------------------------------------- the manifest

@dataclass(frozen=True)
class Manifest:
    """A validated ``chairpilot_codegen.json`` (see :mod:`chairpilot.design.codegen.drive_step`)."""

    directory: Path
    design_sha256: str
    controller: str
    fingerprint: str
    layout: DriveLayout
    sources: dict[str, str]  # file name -> sha256


def _sha256_file(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def _field(doc: dict, key: str, kind: type, where: Path) -> Any:
    value = doc.get(key)
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise CEngineError(f"{where}: {key}: expected {kind.__name__}, got {value!r}")
    return value


def read_manifest(directory: str | Path) -> Manifest:
    """Validate the codegen directory ``directory``: manifest, file hashes, layout.

    Raises
    ------
    CEngineError
        naming the file and key (a missing or edited source, another kind of file, ...).
    """
    d = Path(directory)
    mp = d / MANIFEST_NAME
    try:
        doc = json.loads(mp.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise CEngineError(f"{d}: no {MANIFEST_NAME} (expected the output directory of "
                           "chairpilot codegen)") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CEngineError(f"{mp}: cannot be read as JSON ({e})") from None
    except ValueError:  # an integer beyond Python's digit limit
        raise CEngineError(f"{mp}: cannot be read as JSON ({too_long_integer()})") from None
    if not isinstance(doc, dict) or doc.get("kind") != MANIFEST_KIND:
        raise CEngineError(f"{mp}: kind: expected {MANIFEST_KIND!r}")
    if doc.get("schema_version") != MANIFEST_VERSION:
        raise CEngineError(f"{mp}: schema_version: expected {MANIFEST_VERSION}, got "
                           f"{doc.get('schema_version')!r}")
    files = _field(doc, "sources", dict, mp)
    for name in SOURCES + HEADERS:
        want = files.get(name)
        if not isinstance(want, str):
            raise CEngineError(f"{mp}: sources.{name}: missing")
        fp = d / name
        try:
            got = _sha256_file(fp)
        except OSError as e:
            raise CEngineError(f"{fp}: cannot be read ({e.strerror or e})") from None
        if got != want:
            raise CEngineError(f"{fp}: sha256 {got[:12]}... differs from the manifest's "
                               f"{want[:12]}... (edited after generation?)")
    lay = _field(doc, "layout", dict, mp)
    nh = lay.get("n_hidden")
    nk = lay.get("nk")
    if (not isinstance(nk, int) or nk < 0 or not isinstance(nh, list) or len(nh) != 2
            or not all(isinstance(h, int) and h >= 0 for h in nh)):
        raise CEngineError(f"{mp}: layout: expected nk >= 0 and n_hidden [H_v, H_w], got {lay!r}")
    layout = DriveLayout(nk, (nh[0], nh[1]))
    if lay.get("size") != layout.size:
        raise CEngineError(f"{mp}: layout.size: expected {layout.size}, got {lay.get('size')!r}")
    return Manifest(directory=d, design_sha256=_field(doc, "design_sha256", str, mp),
                    controller=_field(doc, "controller", str, mp),
                    fingerprint=_field(doc, "fingerprint", str, mp), layout=layout,
                    sources={k: str(v) for k, v in files.items()})


# --------------------------------------------------------------------------- building

def find_compiler() -> list[str]:
    """The C compiler command: ``$CC`` (split like a shell word list) or cc/gcc/clang.

    Raises
    ------
    CEngineError
        when there is none.
    """
    env = os.environ.get("CC", "").strip()
    if env:
        cmd = shlex.split(env)
        if shutil.which(cmd[0]) is None:
            raise CEngineError(f"CC={env!r}: no such compiler on the PATH")
        return cmd
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path is not None:
            return [path]
    raise CEngineError("no C compiler found (tried $CC, cc, gcc, clang): install one (e.g. "
                       "gcc) to use --engine c, or use --engine python")


def compile_command(compiler: Sequence[str], directory: Path, output: Path) -> list[str]:
    """The command that builds the shared library ``output`` from ``directory``'s sources."""
    return [*compiler, *CFLAGS, f"-I{directory}", *(str(directory / s) for s in SOURCES),
            "-o", str(output), "-lm"]


def cache_dir() -> Path:
    """``$XDG_CACHE_HOME/chairpilot/cengine`` (default ``~/.cache/chairpilot/cengine``)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "chairpilot" / "cengine"


def build_library(manifest: Manifest, *, cache: Path | None = None) -> Path:
    """The shared library of ``manifest``'s sources, compiled once into the cache.

    The cache entry is named by the sha256 of the sources and the compile command; it is
    written to a temporary name and renamed, so a concurrent or interrupted build never leaves
    a half-written library.

    Raises
    ------
    CEngineError
        no compiler, the cache is not writable, or the compiler failed (its first line).
    """
    compiler = find_compiler()
    root = cache if cache is not None else cache_dir()
    key = hashlib.sha256()
    for name in SOURCES + HEADERS:
        key.update(name.encode() + b"\0" + manifest.sources[name].encode() + b"\0")
    key.update(" ".join(compile_command(compiler, Path("."), Path("lib.so"))).encode())
    target = root / key.hexdigest()[:32] / "libchairpilot_step.so"
    return compile_cached(target, lambda out: compile_command(compiler, manifest.directory, out),
                          sources=manifest.directory, timeout_s=300.0)


def compile_cached(target: Path, command: Callable[[Path], list[str]], *, sources: Path,
                   timeout_s: float = 600.0) -> Path:
    """``target`` if the cache holds it, else compiled by ``command(output)`` to a temporary
    name beside it and renamed (a concurrent or interrupted build never leaves a half-written
    library). ``sources`` names the directory in the compiler's error line."""
    if target.is_file():
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".build-", suffix=".so", dir=target.parent)
        os.close(fd)
    except OSError as e:
        raise CEngineError(f"{target.parent}: cannot create the build cache "
                           f"({e.strerror or e}); set XDG_CACHE_HOME to a writable "
                           "directory") from None
    try:
        proc = subprocess.run(command(Path(tmp)), capture_output=True, text=True,
                              timeout=timeout_s)
        if proc.returncode != 0:
            first = (proc.stderr.strip().splitlines() or ["(no output)"])[0]
            raise CEngineError(f"{sources}: the C compiler failed: {first}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


# --------------------------------------------------------------------------- the engine

def _pointer(a: np.ndarray) -> ctypes.c_void_p:
    """The address of a float64 array's data as a ctypes argument (the functions are called
    without ``argtypes``: a prebuilt ``c_void_p`` is the cheapest argument ctypes passes)."""
    return ctypes.c_void_p(a.ctypes.data)


class CEngine:
    """The compiled control step of one design and controller (see the module docstring).

    Not thread-safe: the generated functions use static work arrays (no heap), so one engine
    serves one loop at a time.

    Parameters
    ----------
    manifest : Manifest
    library : Path
        the shared library built from the manifest's sources.
    """

    def __init__(self, manifest: Manifest, library: Path):
        self.manifest = manifest
        self.layout = manifest.layout
        self.library = library
        try:
            self._lib = ctypes.CDLL(str(library))
        except OSError as e:
            raise CEngineError(f"{library}: cannot be loaded ({e})") from None
        n = self.layout.size
        self.sizes = {"track": (TRACK_IN, TRACK_OUT), "limit": (LIMIT_IN, LIMIT_OUT),
                      "drive": (n + DRIVE_IN_EXTRA, n + DRIVE_OUT_EXTRA),
                      "step": (STEP_IN_EXTRA + STEP_STATE_EXTRA + n,
                               STEP_OUT_EXTRA + STEP_STATE_EXTRA + n)}
        self._fn = {}
        self._buf = {}
        for name, (n_in, n_out) in self.sizes.items():
            fn = getattr(self._lib, f"chairpilot_{name}_eval")
            fn.restype = ctypes.c_int
            size_fn = getattr(self._lib, f"chairpilot_{name}_size")
            size_fn.argtypes = (ctypes.c_int,)
            size_fn.restype = ctypes.c_int
            if (size_fn(0), size_fn(1)) != (n_in, n_out):
                raise CEngineError(f"{library}: chairpilot_{name} has {size_fn(0)} inputs and "
                                   f"{size_fn(1)} outputs; the manifest expects {n_in}, {n_out}")
            a_in, a_out = np.zeros(n_in), np.zeros(n_out)
            self._buf[name] = (a_in, a_out, _pointer(a_in), _pointer(a_out))
            self._fn[name] = fn
        self._ti, self._to, self._tpi, self._tpo = self._buf["track"]
        self._track = self._fn["track"]

    # ------------------------------------------------------------------ checks

    def check(self, design: DriveDesign, coeffs: DriveCoeffs) -> None:
        """Refuse to run with a design or coefficients the step was not generated for.

        Raises
        ------
        CEngineError
            naming the codegen directory and what differs.
        """
        m = self.manifest
        where = m.directory / MANIFEST_NAME
        if coeffs.controller != m.controller:
            raise CEngineError(f"{where}: controller: generated for {m.controller!r}, the run "
                               f"uses {coeffs.controller!r} (run chairpilot codegen "
                               f"--controller {coeffs.controller})")
        gains, limits = design.tracker, motion_limits(design.limits, design.geometry)
        design_sha256 = design.sha256
        if design_sha256 is not None and design_sha256 != m.design_sha256:
            raise CEngineError(f"{where}: design_sha256: generated for another design "
                               f"({m.design_sha256[:12]}..., this one is "
                               f"{design_sha256[:12]}...); run chairpilot codegen again")
        fp = coefficients_fingerprint(coeffs, gains, limits)
        if fp != m.fingerprint:
            raise CEngineError(f"{where}: fingerprint: the coefficients of this run (options "
                               "such as --no-feedforward, the learning rate) differ from those "
                               "the C step was generated with")

    # ------------------------------------------------------------------ the steps

    def eval(self, name: str, x: Sequence[float] | np.ndarray) -> np.ndarray:
        """Evaluate ``chairpilot_<name>`` (track, limit, drive, step) on the flat input ``x``;
        returns a copy of the flat output."""
        a_in, a_out, p_in, p_out = self._buf[name]
        a_in[:] = x
        self._fn[name](p_in, p_out)
        return a_out.copy()

    def step_flat(self) -> tuple[np.ndarray, np.ndarray, Any]:
        """(input array, output array, call) of the whole step, for hot loops: fill the input,
        ``call()``, read the output (the arrays are reused by every call)."""
        a_in, a_out, p_in, p_out = self._buf["step"]
        fn = self._fn["step"]

        def call() -> int:
            return fn(p_in, p_out)
        return a_in, a_out, call

    def stepper(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any, Any]:
        """The whole step for hot loops, the drive state alternating between two arrays.

        Returns (inputs[12], outputs[8], call, current): fill ``inputs``, ``call()``, read
        ``outputs``; ``current()`` is the step's state (limiter[4], drive state) after the
        last call (initially ``state``). No copy of the state is made between calls.
        """
        fn = self._lib.chairpilot_step_eval_state
        fn.restype = ctypes.c_int
        inp, out = np.zeros(STEP_IN_EXTRA), np.zeros(STEP_OUT_EXTRA)
        states = (np.array(state, dtype=float),
                  np.zeros(STEP_STATE_EXTRA + self.layout.size))
        pi, po = _pointer(inp), _pointer(out)
        ps = (_pointer(states[0]), _pointer(states[1]))
        cur = [0]

        def call() -> int:
            i = cur[0]
            cur[0] = 1 - i
            return fn(pi, ps[i], po, ps[1 - i])

        def current() -> np.ndarray:
            return states[cur[0]]
        return inp, out, call, current

    def track(self, gains: TrackerGains, pose, ref: Sequence[float]) -> tuple[float, float]:
        """The tracking law (3.5), as :func:`chairpilot.runtime.tracker.tracker_step` for one chair.

        ``gains`` are the generated ones (checked by :meth:`check`), accepted for the
        signature's sake.
        """
        a = self._ti
        if hasattr(pose, "theta"):
            a[0], a[1], a[2] = pose.x, pose.y, pose.theta
        else:
            a[0], a[1], a[2] = pose[0], pose[1], pose[2]
        a[3], a[4], a[5], a[6], a[7] = ref[0], ref[1], ref[2], ref[3], ref[4]
        self._track(self._tpi, self._tpo)
        o = self._to
        return float(o[0]), float(o[1])

    def drive_step(self, coeffs: DriveCoeffs, state: DriveState, target, measured, *,
                   learn: bool = True) -> tuple[np.ndarray, DriveState]:
        """One period of the drive loops and the compensator, as
        :func:`chairpilot.runtime.drive.drive_step` for one chair (the state is converted both ways)."""
        n = self.layout.size
        a_in, a_out, p_in, p_out = self._buf["drive"]
        a_in[:n] = drive_state_vector(self.layout, state)
        a_in[n], a_in[n + 1] = target[0], target[1]
        a_in[n + 2], a_in[n + 3] = measured[0], measured[1]
        a_in[n + 4] = 1.0 if learn else 0.0
        self._fn["drive"](p_in, p_out)
        new = drive_state_from_vector(self.layout, a_out[DRIVE_OUT_EXTRA:])
        return a_out[0:2].copy(), new


def load_engine(directory: str | Path, *, cache: Path | None = None) -> CEngine:
    """Validate a codegen directory, build (or reuse) its library and load it.

    Raises
    ------
    CEngineError
        a bad directory, no compiler, a failed build (one line each).
    """
    manifest = read_manifest(directory)
    return CEngine(manifest, build_library(manifest, cache=cache))
