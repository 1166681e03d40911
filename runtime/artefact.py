"""The one validating loader for chairpilot's artefacts (SAFETY.md S8).

Artefacts are JSON data, never code: a design (``kind = "chairpilot.design"``), a calibration
(``"chairpilot.calibration"``) and learned weights (``"chairpilot.weights"``). Each carries
``schema_version``, ``kind``, ``provenance`` and ``sha256``, the SHA-256 of the canonical JSON of
everything else (keys sorted, no white space, no NaN). The loader refuses a file whose schema,
hash, shapes or values are wrong, naming the file and the key; writers go through
:func:`dump_artefact`, which seals, validates and writes atomically (temporary file + rename).

Example
-------
>>> d = load_design("build/design.json")          # doctest: +SKIP
>>> d.jacobian_v, d.tracker.kx                      # doctest: +SKIP
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ArtefactError
from .lti import TransferFunction
from .model import ENTRY_NAMES, Geometry, Limits, Plant, TrackerGains

__all__ = [
    "SCHEMA_VERSION",
    "DESIGN_KIND",
    "CALIBRATION_KIND",
    "WEIGHTS_KIND",
    "canonical_json",
    "content_hash",
    "seal",
    "write_text_atomic",
    "write_json_atomic",
    "dump_artefact",
    "DiscreteFilter",
    "Compensator",
    "NeuralLoop",
    "NeuralWeights",
    "PidGains",
    "PidPair",
    "DriveDesign",
    "CalibrationResult",
    "validate",
    "load_artefact",
    "load_design",
    "load_calibration",
    "load_weights",
]

SCHEMA_VERSION = 1
DESIGN_KIND = "chairpilot.design"
CALIBRATION_KIND = "chairpilot.calibration"
WEIGHTS_KIND = "chairpilot.weights"
KINDS = (DESIGN_KIND, CALIBRATION_KIND, WEIGHTS_KIND)

MAX_WEIGHT_BOUND = 1e3
MAX_STATES = 64


# --------------------------------------------------------------------------- serialisation

def canonical_json(obj: Any) -> bytes:
    """The canonical byte form that the hash covers (sorted keys, compact, finite numbers)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")


def content_hash(doc: dict) -> str:
    """SHA-256 over the canonical JSON of ``doc`` without its ``sha256`` key."""
    return hashlib.sha256(canonical_json({k: v for k, v in doc.items() if k != "sha256"})
                          ).hexdigest()


def seal(doc: dict) -> dict:
    """A copy of ``doc`` with ``sha256`` set to its content hash."""
    out = {k: v for k, v in doc.items() if k != "sha256"}
    out["sha256"] = content_hash(out)
    return out


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` so that ``path`` holds either the old file or the whole new one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the file normal permissions
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def write_json_atomic(path: str | Path, obj: Any) -> None:
    """Write JSON (sorted keys, no NaN) atomically; see :func:`write_text_atomic`."""
    write_text_atomic(path, json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def dump_artefact(path: str | Path, doc: dict):
    """Seal ``doc``, validate it with the runtime loader, then write it atomically.

    Returns the loaded (validated) object. Nothing is written if validation fails.
    """
    sealed = seal(doc)
    # round-trip through JSON so that what is validated is exactly what is stored
    loaded = validate(json.loads(canonical_json(sealed)), source=str(path))
    write_json_atomic(path, sealed)
    return loaded


# --------------------------------------------------------------------------- checked reading

class _Check:
    """Typed accessors that raise :class:`ArtefactError` naming the file and the key path."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, key: str, msg: str) -> ArtefactError:
        return ArtefactError(f"{self.source}: {key}: {msg}")

    def obj(self, d: Any, key: str) -> dict:
        if not isinstance(d, dict):
            raise self.fail(key, f"must be an object, got {type(d).__name__}")
        return d

    def get(self, d: dict, key: str, path: str) -> Any:
        if key not in d:
            raise self.fail(f"{path}{key}", "missing")
        return d[key]

    def num(self, x: Any, key: str, *, lo: float = -math.inf, hi: float = math.inf,
            lo_open: bool = False) -> float:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise self.fail(key, f"must be a number, got {type(x).__name__}")
        x = float(x)
        if not math.isfinite(x):
            raise self.fail(key, f"must be finite, got {x!r}")
        if (x <= lo if lo_open else x < lo) or x > hi:
            raise self.fail(key, f"{x!r} is out of bounds [{lo}, {hi}]")
        return x

    def array(self, x: Any, key: str, shape: tuple | None = None, *, ndim: int | None = None,
              bound: float = 1e12) -> np.ndarray:
        try:
            a = np.array(x, dtype=float)
        except (TypeError, ValueError):
            raise self.fail(key, "must be a (nested) list of numbers") from None
        if a.dtype == object or (isinstance(x, list) and a.ndim == 0):
            raise self.fail(key, "must be a (nested) list of numbers")
        if ndim is not None and a.ndim != ndim:
            raise self.fail(key, f"must have {ndim} dimension(s), got shape {list(a.shape)}")
        if shape is not None and a.shape != shape:
            raise self.fail(key, f"must have shape {list(shape)}, got {list(a.shape)}")
        if not np.all(np.isfinite(a)):
            raise self.fail(key, "contains NaN or Inf")
        if a.size and np.max(np.abs(a)) > bound:
            raise self.fail(key, f"has a value beyond +-{bound:g}")
        a.setflags(write=False)
        return a

    def tf(self, x: Any, key: str) -> TransferFunction:
        self.obj(x, key)
        num = self.array(self.get(x, "num", key + "."), key + ".num", ndim=1)
        den = self.array(self.get(x, "den", key + "."), key + ".den", ndim=1)
        if num.size == 0 or den.size == 0 or not np.any(den != 0):
            raise self.fail(key, "needs a non-empty num and a non-zero den")
        g = TransferFunction.from_coeffs(num, den)
        if not g.is_proper:
            raise self.fail(key, "is improper")
        return g


# --------------------------------------------------------------------------- artefact types

@dataclass(frozen=True)
class DiscreteFilter:
    """y(k) = sum_i b_i u(k-i) - sum_{i>=1} a_i y(k-i), a_0 = 1 (the paper's form)."""

    b: np.ndarray
    a: np.ndarray


@dataclass(frozen=True)
class Compensator:
    """Discrete K = D V: x(k+1) = A x + B u, y = C x + D u; u = (u_v, u_w) -> chair inputs."""

    method: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


@dataclass(frozen=True)
class NeuralLoop:
    """One MLP controller: du = output . tanh(hidden @ (input_scale * x))."""

    hidden: np.ndarray  # (H, 3)
    output: np.ndarray  # (H,)
    input_scale: np.ndarray  # (3,)


@dataclass(frozen=True)
class NeuralWeights:
    v: NeuralLoop
    w: NeuralLoop
    learning_rate: float
    weight_bound: float


@dataclass(frozen=True)
class PidGains:
    """Incremental PID: du = kp (e - e1) + ki ts e + (kd / ts)(e - 2 e1 + e2)."""

    kp: float
    ki: float  # [1/s]
    kd: float  # [s]


@dataclass(frozen=True)
class PidPair:
    v: PidGains
    w: PidGains
    method: str


@dataclass(frozen=True)
class DriveDesign:
    """A verified drive-level design: everything the runtime needs, as frozen data."""

    source: str
    sha256: str
    ts: float
    plant: Plant
    d12: TransferFunction
    c: TransferFunction
    p11: TransferFunction
    p22: TransferFunction
    discrete_v: DiscreteFilter
    discrete_w: DiscreteFilter
    jacobian_v: float
    jacobian_w: float
    compensator: Compensator
    geometry: Geometry
    tracker: TrackerGains
    limits: Limits
    nn: NeuralWeights | None
    pid: PidPair | None
    raw: dict  # the validated document (a private copy), for tools that extend it
    # static reference feed-forward gains (v, w): u_ff = target / p_ii(0); None = paper's Fig. 1
    feedforward: tuple[float, float] | None = None

    def to_dict(self) -> dict:
        return copy.deepcopy(self.raw)


@dataclass(frozen=True)
class Parameter:
    value: float
    std: float


@dataclass(frozen=True)
class CalibrationResult:
    source: str
    sha256: str
    d_right: Parameter
    d_left: Parameter
    wheelbase: Parameter
    residual_rms_m: float
    raw: dict

    def geometry(self, base: Geometry) -> Geometry:
        return Geometry(self.d_right.value, self.d_left.value, self.wheelbase.value,
                        base.ticks_per_rev, base.counter_bits)


# --------------------------------------------------------------------------- validators

def _header(c: _Check, doc: Any, expected_kind: str | None) -> dict:
    if not isinstance(doc, dict):
        raise ArtefactError(f"{c.source}: top level must be a JSON object")
    v = c.get(doc, "schema_version", "")
    if v != SCHEMA_VERSION or isinstance(v, bool):
        raise c.fail("schema_version", f"unsupported {v!r} (this runtime reads {SCHEMA_VERSION})")
    kind = c.get(doc, "kind", "")
    if kind not in KINDS:
        raise c.fail("kind", f"unknown {kind!r} (expected one of {', '.join(KINDS)})")
    if expected_kind is not None and kind != expected_kind:
        raise c.fail("kind", f"is {kind!r}, expected {expected_kind!r}")
    h = c.get(doc, "sha256", "")
    if not isinstance(h, str) or len(h) != 64:
        raise c.fail("sha256", "must be a 64-character hex digest")
    try:
        actual = content_hash(doc)
    except ValueError:
        raise c.fail("sha256", "content is not canonical JSON (NaN or Inf?)") from None
    if actual != h:
        raise c.fail("sha256", "does not match the content (the file was modified after export)")
    c.obj(c.get(doc, "provenance", ""), "provenance")
    return doc


def _geometry(c: _Check, g: Any, key: str = "geometry") -> Geometry:
    c.obj(g, key)
    vals = [c.num(c.get(g, k, key + "."), f"{key}.{k}", lo=0.0, hi=10.0, lo_open=True)
            for k in ("d_right", "d_left", "wheelbase")]
    tpr = g.get("ticks_per_rev", 4096)
    bits = g.get("counter_bits", 32)
    if isinstance(tpr, bool) or not isinstance(tpr, int) or not 1 <= tpr <= 10**7:
        raise c.fail(f"{key}.ticks_per_rev", f"must be a whole number >= 1, got {tpr!r}")
    if bits not in (16, 32) or isinstance(bits, bool):
        raise c.fail(f"{key}.counter_bits", f"must be 16 or 32, got {bits!r}")
    return Geometry(*vals, tpr, bits)


def _neural(c: _Check, nn: Any, key: str) -> NeuralWeights:
    c.obj(nn, key)
    lr = c.num(c.get(nn, "learning_rate", key + "."), f"{key}.learning_rate", lo=0.0, hi=1.0,
               lo_open=True)
    bound = c.num(c.get(nn, "weight_bound", key + "."), f"{key}.weight_bound", lo=0.0,
                  hi=MAX_WEIGHT_BOUND, lo_open=True)
    loops = {}
    for name, hidden_size in (("v", 4), ("w", 5)):
        k = f"{key}.{name}"
        loop = c.obj(c.get(nn, name, key + "."), k)
        hid = c.array(c.get(loop, "hidden", k + "."), k + ".hidden", (hidden_size, 3),
                      bound=bound)
        out = c.array(c.get(loop, "output", k + "."), k + ".output", (hidden_size,), bound=bound)
        scale = c.array(loop.get("input_scale", [1.0, 1.0, 1.0]), k + ".input_scale", (3,),
                        bound=1e6)
        if np.any(scale <= 0):
            raise c.fail(k + ".input_scale", "must be positive")
        if np.linalg.norm(np.concatenate([hid.ravel(), out])) > bound * math.sqrt(hid.size + out.size):
            raise c.fail(k, "weight norm exceeds the bound")
        loops[name] = NeuralLoop(hid, out, scale)
    return NeuralWeights(loops["v"], loops["w"], lr, bound)


def _pid(c: _Check, pid: Any, key: str) -> PidPair:
    c.obj(pid, key)
    loops = {}
    for name in ("v", "w"):
        k = f"{key}.{name}"
        g = c.obj(c.get(pid, name, key + "."), k)
        loops[name] = PidGains(*(c.num(c.get(g, p, k + "."), f"{k}.{p}", lo=0.0, hi=1e6)
                                 for p in ("kp", "ki", "kd")))
    method = pid.get("method", "unspecified")
    if not isinstance(method, str):
        raise c.fail(f"{key}.method", "must be a string")
    return PidPair(loops["v"], loops["w"], method)


def _discrete(c: _Check, d: Any, key: str) -> DiscreteFilter:
    c.obj(d, key)
    b = c.array(c.get(d, "b", key + "."), key + ".b", ndim=1)
    a = c.array(c.get(d, "a", key + "."), key + ".a", ndim=1)
    if a.size < 1 or a[0] != 1.0:
        raise c.fail(key + ".a[0]", "must be 1 (the paper's difference-equation form)")
    if b.size < 1 or not np.any(b != 0):
        raise c.fail(key + ".b", "must have a non-zero coefficient")
    if a.size > 1 and np.max(np.abs(np.roots(a))) >= 1.0:
        raise c.fail(key + ".a", "describes an unstable discrete plant")
    return DiscreteFilter(b, a)


def _compensator(c: _Check, k: Any, key: str = "compensator") -> Compensator:
    c.obj(k, key)
    method = c.get(k, "method", key + ".")
    if method not in ("zoh", "tustin", "foh", "matched"):
        raise c.fail(key + ".method", f"unknown method {method!r}")
    A = c.array(c.get(k, "A", key + "."), key + ".A", ndim=2)
    n = A.shape[0]
    if A.shape != (n, n) or n > MAX_STATES:
        raise c.fail(key + ".A", f"must be square with at most {MAX_STATES} states")
    B = c.array(c.get(k, "B", key + "."), key + ".B", (n, 2) if n else None)
    C = c.array(c.get(k, "C", key + "."), key + ".C", (2, n) if n else None)
    D = c.array(c.get(k, "D", key + "."), key + ".D", (2, 2))
    if n and np.max(np.abs(np.linalg.eigvals(A))) >= 1.0:
        raise c.fail(key + ".A", "the discrete compensator is unstable")
    if n == 0:
        B, C = np.zeros((0, 2)), np.zeros((2, 0))
    return Compensator(method, A, B, C, D)


def _limits(c: _Check, lim: Any, key: str = "limits") -> Limits:
    c.obj(lim, key)
    names = [f for f in Limits.__dataclass_fields__ if f != "u_max"]
    vals = {n: c.num(c.get(lim, n, key + "."), f"{key}.{n}", lo=0.0, hi=1e3, lo_open=True)
            for n in names}
    u = c.array(c.get(lim, "u_max", key + "."), key + ".u_max", (2,), bound=1e6)
    if np.any(u <= 0):
        raise c.fail(key + ".u_max", "must be positive")
    return Limits(**vals, u_max=(float(u[0]), float(u[1])))


def _design(c: _Check, doc: dict) -> DriveDesign:
    g = c.get
    ts = c.num(g(doc, "ts", ""), "ts", lo=0.0, hi=1.0, lo_open=True)
    plant_d = c.obj(g(doc, "plant", ""), "plant")
    plant = Plant(*(c.tf(g(plant_d, n, "plant."), f"plant.{n}") for n in ENTRY_NAMES))
    d12 = c.tf(g(c.obj(g(doc, "decoupler", ""), "decoupler"), "d12", "decoupler."),
               "decoupler.d12")
    cc = c.tf(g(c.obj(g(doc, "precompensator", ""), "precompensator"), "c", "precompensator."),
              "precompensator.c")
    dec = c.obj(g(doc, "decoupled", ""), "decoupled")
    p11 = c.tf(g(dec, "p11", "decoupled."), "decoupled.p11")
    p22 = c.tf(g(dec, "p22", "decoupled."), "decoupled.p22")
    disc = c.obj(g(doc, "discrete", ""), "discrete")
    dv = _discrete(c, g(disc, "v", "discrete."), "discrete.v")
    dw = _discrete(c, g(disc, "w", "discrete."), "discrete.w")
    jac = c.obj(g(doc, "jacobian", ""), "jacobian")
    jv = c.num(g(jac, "v", "jacobian."), "jacobian.v", lo=-1e3, hi=1e3)
    jw = c.num(g(jac, "w", "jacobian."), "jacobian.w", lo=-1e3, hi=1e3)
    for name, j in (("v", jv), ("w", jw)):
        if j == 0.0:
            raise c.fail(f"jacobian.{name}", "must be non-zero (the loop would not learn)")
    comp = _compensator(c, g(doc, "compensator", ""))
    geometry = _geometry(c, g(doc, "geometry", ""))
    tr = c.obj(g(doc, "tracker", ""), "tracker")
    tracker = TrackerGains(*(c.num(g(tr, k, "tracker."), f"tracker.{k}", lo=0.0, hi=1e3,
                                   lo_open=True) for k in ("kx", "ky", "ktheta")))
    limits = _limits(c, g(doc, "limits", ""))
    audit = g(doc, "audit", "")
    if not isinstance(audit, list):
        raise c.fail("audit", "must be a list")
    for i, e in enumerate(audit):
        c.obj(e, f"audit[{i}]")
        for k in ("quantity", "paper", "derived", "rel_diff", "verdict"):
            g(e, k, f"audit[{i}].")
        if e["verdict"] not in ("agrees", "rounding", "inconsistent"):
            raise c.fail(f"audit[{i}].verdict", f"unknown verdict {e['verdict']!r}")
    ver = c.obj(g(doc, "verification", ""), "verification")
    if g(ver, "passed", "verification.") is not True:
        raise c.fail("verification.passed", "the design did not verify (SAFETY.md S9)")
    nn = _neural(c, doc["nn"], "nn") if "nn" in doc else None
    pid = _pid(c, doc["pid"], "pid") if "pid" in doc else None
    ff = None
    if "feedforward" in doc:
        f = c.obj(doc["feedforward"], "feedforward")
        ff = tuple(c.num(g(f, k, "feedforward."), f"feedforward.{k}", lo=-1e3, hi=1e3)
                   for k in ("v", "w"))
    return DriveDesign(c.source, doc["sha256"], ts, plant, d12, cc, p11, p22, dv, dw, jv, jw,
                       comp, geometry, tracker, limits, nn, pid, copy.deepcopy(doc), ff)


def _calibration(c: _Check, doc: dict) -> CalibrationResult:
    params = {}
    for k in ("d_right", "d_left", "wheelbase"):
        p = c.obj(c.get(doc, k, ""), k)
        params[k] = Parameter(c.num(c.get(p, "value", k + "."), k + ".value", lo=0.0, hi=10.0,
                                    lo_open=True),
                              c.num(c.get(p, "std", k + "."), k + ".std", lo=0.0, hi=10.0))
    res = c.obj(c.get(doc, "residual", ""), "residual")
    rms = c.num(c.get(res, "rms_m", "residual."), "residual.rms_m", lo=0.0, hi=1e3)
    return CalibrationResult(c.source, doc["sha256"], params["d_right"], params["d_left"],
                             params["wheelbase"], rms, copy.deepcopy(doc))


def _weights(c: _Check, doc: dict) -> NeuralWeights:
    return _neural(c, c.get(doc, "nn", ""), "nn")


_VALIDATORS = {DESIGN_KIND: _design, CALIBRATION_KIND: _calibration, WEIGHTS_KIND: _weights}


def validate(doc: Any, *, source: str = "<artefact>", kind: str | None = None):
    """Validate a parsed artefact document and return its typed, frozen form."""
    c = _Check(source)
    doc = _header(c, doc, kind)
    return _VALIDATORS[doc["kind"]](c, doc)


def _read_json(path: str | Path) -> Any:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ArtefactError(f"{p}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtefactError(f"{p}: cannot read ({exc.__class__.__name__})") from None

    class _NonFinite(str):
        """Marks a NaN/Infinity literal (or an overflowing number) so its key can be named."""

    def no_constants(name):
        return _NonFinite(name)

    def finite_float(s):
        x = float(s)
        return x if math.isfinite(x) else _NonFinite(s)

    def first_non_finite(obj, path=""):
        if isinstance(obj, _NonFinite):
            return path or "<top level>", str(obj)
        items = (obj.items() if isinstance(obj, dict) else
                 ((f"[{i}]", v) for i, v in enumerate(obj)) if isinstance(obj, list) else ())
        for k, v in items:
            sub = f"{path}{k}" if str(k).startswith("[") else (f"{path}.{k}" if path else str(k))
            hit = first_non_finite(v, sub)
            if hit:
                return hit
        return None
    try:
        doc = json.loads(text, parse_constant=no_constants, parse_float=finite_float)
        hit = first_non_finite(doc)
        if hit:
            raise ArtefactError(f"{p}: {hit[0]}: invalid JSON value {hit[1]} (values must be "
                                "finite numbers)")
        return doc
    except json.JSONDecodeError as exc:
        raise ArtefactError(f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: "
                            f"{exc.msg}") from None
    except RecursionError:
        raise ArtefactError(f"{p}: invalid JSON: nested too deeply") from None


def load_artefact(path: str | Path, *, kind: str | None = None):
    """Load and validate any artefact (or one of ``kind``); raises :class:`ArtefactError`."""
    return validate(_read_json(path), source=str(path), kind=kind)


def load_design(path: str | Path) -> DriveDesign:
    return load_artefact(path, kind=DESIGN_KIND)


def load_calibration(path: str | Path) -> CalibrationResult:
    return load_artefact(path, kind=CALIBRATION_KIND)


def load_weights(path: str | Path) -> NeuralWeights:
    return load_artefact(path, kind=WEIGHTS_KIND)
