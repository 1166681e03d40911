"""The artefact schema and the one validating loader for chairpilot's artefacts (S8).

Artefacts are JSON data, never code: a design (``kind = "chairpilot.design"``), a calibration
(``"chairpilot.calibration"``) and learned weights (``"chairpilot.weights"``). Each carries
``schema_version``, ``kind``, ``provenance`` and ``sha256``, the SHA-256 of the canonical JSON of
everything else (keys sorted, no white space, no NaN).

Every section of an artefact is a typed frozen record (:mod:`chairpilot.runtime.schema`): the writers
(``design/derivation/export.py``, ``design/control/acceptance.py``, ``chairpilot calibrate --design``) build the
records and call ``to_dict``; the loader validates a file into the same records, refusing a file
whose schema, hash, keys, shapes or values are wrong and naming the file and the key. Consumers
read typed fields. Writers go through :func:`dump_artefact`, which seals, validates (a round trip
through JSON) and writes atomically (:mod:`chairpilot.runtime.atomicfile`).

:func:`artefact_schema` lists every key of an artefact; docs/architecture.md's table of the
design artefact is generated from it (a test keeps the two equal).

Example
-------
>>> d = load_design("build/design.json")          # doctest: +SKIP
>>> d.jacobian_v, d.tracker.kx, d.verification.passed   # doctest: +SKIP
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import numpy as np

from .atomicfile import write_json_atomic, write_text_atomic
from .errors import ArtefactError, too_long_integer
from .lti import TransferFunction
from .model import Footprint, Geometry, Limits, Plant, TrackerGains, Uncertainty
from .schema import (JsonMap, Reader, Record, SchemaRow, free_form, key, schema_markdown,
                     schema_rows)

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
    "CalibrationLink",
    "Provenance",
    "ReductionError",
    "Reduction",
    "Decoupler",
    "Precompensator",
    "Decoupled",
    "DiscreteFilter",
    "Discrete",
    "Jacobian",
    "CompensatorCandidate",
    "Compensator",
    "Feedforward",
    "AuditRow",
    "VerificationCheck",
    "FamilyCheck",
    "Verification",
    "NeuralLoop",
    "NeuralWeights",
    "PidGains",
    "PidLoopDesign",
    "PidDesign",
    "PidPair",
    "StabilitySummary",
    "EvaluationRow",
    "IaeRatio",
    "TargetCheck",
    "PlantCounts",
    "Evaluation",
    "TaskCheck",
    "Acceptance",
    "DriveDesign",
    "Parameter",
    "Residual",
    "HeldOutError",
    "CalibrationResult",
    "WeightsArtefact",
    "artefact_schema",
    "artefact_schema_markdown",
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
#: the keys every artefact carries besides its content
HEADER_KEYS = ("schema_version", "kind", "sha256")

MAX_WEIGHT_BOUND = 1e3
MAX_STATES = 64
#: hidden units of the two neural controllers (NNC_v {3, 4, 1}, NNC_w {3, 5, 1})
HIDDEN_SIZES = {"v": 4, "w": 5}
VERDICTS = ("agrees", "rounding", "inconsistent")
COMPENSATOR_METHODS = ("zoh", "tustin", "foh", "matched")


# --------------------------------------------------------------------------- serialisation

def canonical_json(obj: Any) -> bytes:
    """The canonical byte form that the hash covers (sorted keys, compact, finite numbers)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")


def content_hash(doc: Mapping[str, Any]) -> str:
    """SHA-256 over the canonical JSON of ``doc`` without its ``sha256`` key."""
    return hashlib.sha256(canonical_json({k: v for k, v in doc.items() if k != "sha256"})
                          ).hexdigest()


def seal(doc: Mapping[str, Any]) -> dict[str, Any]:
    """A copy of ``doc`` with ``sha256`` set to its content hash."""
    out = {k: v for k, v in doc.items() if k != "sha256"}
    out["sha256"] = content_hash(out)
    return out


def dump_artefact(path: str | Path, doc: Mapping[str, Any] | Record) -> Any:
    """Seal ``doc`` (a document or a record), validate it with the loader, write it atomically.

    Returns the loaded (validated) record, whose ``source`` is ``path``. Nothing is written if
    validation fails.
    """
    plain = doc.to_dict() if isinstance(doc, Record) else doc
    sealed = seal(plain)
    # round-trip through JSON so that what is validated is exactly what is stored
    loaded = validate(json.loads(canonical_json(sealed)), source=str(path))
    write_json_atomic(path, sealed)
    return loaded


def _header(kind: str, content: Mapping[str, Any], sha256: str | None) -> dict[str, Any]:
    """The document of a record: header keys, content, and the seal when ``sha256`` is set."""
    doc = {"schema_version": SCHEMA_VERSION, "kind": kind, **content}
    return seal(doc) if sha256 is not None else doc


# --------------------------------------------------------------------------- provenance

@dataclass(frozen=True)
class CalibrationLink(Record):
    """Where a design's geometry (or its odometry geometry) was calibrated."""

    file: str = key("the calibration artefact")
    sha256: str = key("its sha256")
    time: str | None = key("when the calibrated geometry was written in (UTC)", optional=True)
    note: str | None = key("how the calibration is applied", optional=True)
    extras: JsonMap = free_form("further details")


@dataclass(frozen=True)
class Provenance(Record):
    """Who made an artefact, from what and when (every key optional; free-form additions)."""

    toolbox_version: str | None = key("chairpilot version that wrote it", optional=True)
    model_source: str | None = key("the model file", optional=True)
    model_sha256: str | None = key("sha256 of the model file's text", optional=True)
    created_utc: str | None = key("time of writing (UTC, ISO 8601)", optional=True)
    stage: str | None = key("the stage that wrote it (design)", optional=True)
    defaults_used: tuple[str, ...] | None = key(
        "model-file sections that took the paper's defaults", optional=True)
    calibration: CalibrationLink | None = key("the calibration applied", optional=True)
    training: Any = key("the training record (chairpilot.design.control.training: method, seed, convergence, "
                        "timing, history, measured ratios); free-form", optional=True)
    extras: JsonMap = free_form("further details (e.g. the runs file of a calibration)")


# --------------------------------------------------------------------------- decoupling

@dataclass(frozen=True)
class ReductionError(Record):
    """Relative errors a model reduction introduces."""

    hinf_rel: float = key("relative H-infinity error", lo=0.0)
    max_pointwise_rel: float = key("largest relative error on the frequency grid", lo=0.0)
    dc_rel: float = key("relative error of the DC gain", lo=0.0)


@dataclass(frozen=True)
class Reduction(Record):
    """How an exact entry was reduced and the error that introduced (chairpilot.design.derivation.reduction)."""

    method: str = key("reduction method")
    rtol: float = key("pole-zero cancellation distance (relative)", lo=0.0)
    max_error: float = key("largest accepted relative H-infinity error", lo=0.0)
    exact_order: int = key("order of the exact model", lo=0)
    reduced_order: int = key("order of the reduced model", lo=0)
    cancelled: tuple[Any, ...] = key("the cancelled pole-zero pairs")
    error: ReductionError = key("errors of the reduced model")
    alternatives: tuple[Any, ...] = key("the reductions considered, with their errors")


@dataclass(frozen=True)
class Decoupler(Record):
    """D(s) = [[1, d12], [0, 1]] makes P0 = G0 D lower triangular (paper 4.2)."""

    d12: TransferFunction = key("d12 = -g12/g11, reduced (the exported entry)")
    d12_exact: TransferFunction | None = key("d12 before reduction", optional=True)
    reduction: Reduction | None = key("reduction of d12", optional=True)
    extras: JsonMap = free_form("further details")


@dataclass(frozen=True)
class Precompensator(Record):
    """V(s) = [[1, 0], [c, 1]] makes P_D = P0 V diagonal (paper 4.4)."""

    c: TransferFunction = key("c = -P0_21/P0_22, reduced (the exported entry)")
    c_exact: TransferFunction | None = key("c before reduction", optional=True)
    reduction: Reduction | None = key("reduction of c", optional=True)
    extras: JsonMap = free_form("further details")


@dataclass(frozen=True)
class Decoupled(Record):
    """The decoupled loops P_D = diag(p11, p22) (paper 4.3, 4.5)."""

    p11: TransferFunction = key("v loop: P_D11 = g11")
    p22: TransferFunction = key("omega loop: P_D22 = det G0 / g11, reduced")
    p22_exact: TransferFunction | None = key("P_D22 before reduction", optional=True)
    p0_21: TransferFunction | None = key("P0_21 = g21 of the triangular P0", optional=True)
    reduction: Reduction | None = key("reduction of P_D22", optional=True)
    poles_p22: tuple[tuple[float, float], ...] | None = key(
        "poles of the reduced p22 as [re, im] [rad/s]", optional=True)
    dc_gain: Mapping[str, float] | None = key("DC gains of p11, p22, p22_exact",
                                              optional=True, entry="loop")
    extras: JsonMap = free_form("further details")


@dataclass(frozen=True)
class DiscreteFilter(Record):
    """y(k) = sum_i b_i u(k-i) - sum_{i>=1} a_i y(k-i), a_0 = 1 (the paper's form)."""

    b: np.ndarray = key("b_0, b_1, ... (b_0 = 0 behind a zero-order hold)", ndim=1)
    a: np.ndarray = key("1, a_1, a_2, ... (stable)", ndim=1)

    def check(self, r: Reader, key: str) -> None:
        if self.a.size < 1 or self.a[0] != 1.0:
            raise r.fail(key + ".a[0]", "must be 1 (the paper's difference-equation form)")
        if self.b.size < 1 or not np.any(self.b != 0):
            raise r.fail(key + ".b", "must have a non-zero coefficient")
        if self.a.size > 1 and np.max(np.abs(np.roots(self.a))) >= 1.0:
            raise r.fail(key + ".a", "describes an unstable discrete plant")


@dataclass(frozen=True)
class Discrete(Record):
    """The sampled decoupled loops (paper's difference equations at Ts)."""

    v: DiscreteFilter = key("the v loop p11 sampled")
    w: DiscreteFilter = key("the omega loop p22 sampled")
    method: str | None = key("sampling method of the plant channels (zoh)", optional=True)
    form: str | None = key("the difference equation, in words", optional=True)


@dataclass(frozen=True)
class Jacobian(Record):
    """The plant Jacobians the online learning rule uses."""

    v: float = key("dv(k)/du_v(k-1) = b_1 of discrete.v", lo=-1e3, hi=1e3)
    w: float = key("domega(k)/du_w(k-1) = b_1 of discrete.w", lo=-1e3, hi=1e3)
    definition: str | None = key("the definition, in words", optional=True)

    def check(self, r: Reader, key: str) -> None:
        for name in ("v", "w"):
            if getattr(self, name) == 0.0:
                raise r.fail(f"{key}.{name}", "must be non-zero (the loop would not learn)")


@dataclass(frozen=True)
class CompensatorCandidate(Record):
    """One discretisation method of K = D V as measured on the sampled loop."""

    method: str = key("discretisation method")
    plant_coupling: float = key("peak relative coupling of the compensated sampled plant")
    closed_loop_coupling: float = key("peak coupling of the sampled closed loop")
    closed_loop_spectral_radius: float = key("spectral radius of that closed loop", lo=0.0)
    stable: bool = key("the closed loop is stable")
    n_states: int = key("states of the discrete compensator", lo=0)


@dataclass(frozen=True)
class Compensator(Record):
    """Discrete K = D V: x(k+1) = A x + B u, y = C x + D u; u = (u_v, u_w) -> chair inputs."""

    method: str = key("discretisation method of K", choices=COMPENSATOR_METHODS)
    A: np.ndarray = key("state matrix (stable, at most 64 states)", ndim=2, dims="(n, n)")
    B: np.ndarray = key("input matrix", dims="(n, 2)")
    C: np.ndarray = key("output matrix", dims="(2, n)")
    D: np.ndarray = key("feed-through matrix", shape=(2, 2))
    input: tuple[str, ...] | None = key("names of the inputs (u_v, u_w)", optional=True)
    output: tuple[str, ...] | None = key("names of the outputs (u1, u2)", optional=True)
    candidates: tuple[CompensatorCandidate, ...] | None = key(
        "every method considered", optional=True)
    selection: str | None = key("how the method was chosen", optional=True)
    extras: JsonMap = free_form("further details")

    def check(self, r: Reader, key: str) -> None:
        n = self.A.shape[0]
        if self.A.shape != (n, n) or n > MAX_STATES:
            raise r.fail(key + ".A", f"must be square with at most {MAX_STATES} states")
        for name, shape in (("B", (n, 2)), ("C", (2, n))):
            got = getattr(self, name).shape
            if got != shape:
                raise r.fail(f"{key}.{name}", f"must have shape {list(shape)}, got {list(got)}")
        if n and np.max(np.abs(np.linalg.eigvals(self.A))) >= 1.0:
            raise r.fail(key + ".A", "the discrete compensator is unstable")


@dataclass(frozen=True)
class Feedforward(Record):
    """Static reference feed-forward of the two loops, u_ff = target / p_ii(0).

    Iterates (and indexes) as the pair of gains ``(v, w)``, the form the drive step uses.
    """

    v: float = key("gain of the v loop, 1 / p11(0) [input units per m/s]", lo=-1e3, hi=1e3)
    w: float = key("gain of the omega loop, 1 / p22(0) [input units per rad/s]", lo=-1e3,
                   hi=1e3)
    kind: str | None = key("what it is, in words", optional=True)
    definition: str | None = key("where it acts, in words", optional=True)

    def __len__(self) -> int:
        return 2

    def __iter__(self) -> Iterator[float]:
        return iter((self.v, self.w))

    def __getitem__(self, i: int) -> float:
        return (self.v, self.w)[i]


# --------------------------------------------------------------------------- audit, checks

@dataclass(frozen=True)
class AuditRow(Record):
    """One quantity the paper prints next to the value the toolbox derives."""

    quantity: str = key("what is compared (with the paper's equation number)")
    paper: float = key("the paper's value")
    derived: float = key("the value derived from the nominal model")
    rel_diff: float = key("relative difference", lo=0.0)
    verdict: str = key("agreement", choices=VERDICTS)
    printed: str | None = key("the paper's value as printed", optional=True)
    note: str | None = key("why a value is inconsistent", optional=True)


@dataclass(frozen=True)
class VerificationCheck(Record):
    """One check of the design's verification (S9)."""

    name: str = key("the check")
    passed: bool = key("it passed")
    value: float | None = key("the measured value")
    limit: float | None = key("the limit it is held to")
    detail: str = key("what was measured, in words")


@dataclass(frozen=True)
class FamilyCheck(Record):
    """Closed-loop stability of the design over the uncertainty family."""

    n_params: int = key("parameters of the family", lo=0)
    n_corners_total: int = key("corners of the parameter box", lo=0)
    n_corners_checked: int = key("corners checked (a seeded subset)", lo=0)
    n_samples: int = key("seeded uniform samples checked", lo=0)
    seed: int = key("seed of the subset and the samples")
    n_unstable: int = key("unstable plants found", lo=0)
    worst_spectral_radius: float = key("largest closed-loop spectral radius", lo=0.0)
    coupling_max: float = key("largest peak coupling over the family", lo=0.0)
    coupling_median: float = key("median peak coupling", lo=0.0)
    coupling_p95: float = key("95th percentile of the peak coupling", lo=0.0)
    extras: JsonMap = free_form("further details")


@dataclass(frozen=True)
class Verification(Record):
    """The design's verification (S9); a design is exported only when it passed."""

    passed: bool = key("true: the design verified (the loader refuses anything else)")
    checks: tuple[VerificationCheck, ...] | None = key("every check", optional=True)
    failed: tuple[str, ...] | None = key("names of failed checks (empty)", optional=True)
    family: FamilyCheck | None = key("the family check", optional=True)
    model_source: str | None = key("the model verified", optional=True)
    extras: JsonMap = free_form("details: nominal structure and margins, the reference PI "
                                "pair, the symbolic check")

    def check(self, r: Reader, key: str) -> None:
        if self.passed is not True:
            raise r.fail(f"{key}.passed", "the design did not verify (S9)")


# --------------------------------------------------------------------------- controllers

@dataclass(frozen=True)
class NeuralLoop(Record):
    """One MLP controller: du = output . tanh(hidden @ (input_scale * x)), no biases."""

    hidden: np.ndarray = key("hidden-layer weights", ndim=2, dims="(H, 3)")
    output: np.ndarray = key("output weights", ndim=1, dims="(H,)")
    input_scale: np.ndarray = key(
        "scales of the inputs [e(k)-e(k-1), e(k), e(k)-2e(k-1)+e(k-2)]",
        shape=(3,), bound=1e6, default_factory=lambda: _read_only(np.ones(3)))

    def check(self, r: Reader, key: str) -> None:
        if np.any(self.input_scale <= 0):
            raise r.fail(key + ".input_scale", "must be positive")


@dataclass(frozen=True)
class NeuralWeights(Record):
    """The neural pair NNC_v {3, 4, 1} and NNC_w {3, 5, 1} and its online-learning guards."""

    v: NeuralLoop = key("NNC_v (H = 4)")
    w: NeuralLoop = key("NNC_w (H = 5)")
    learning_rate: float = key("online learning rate", lo=0.0, hi=1.0, lo_open=True)
    weight_bound: float = key("bound of every weight and of each loop's weight norm / sqrt(n) "
                              "(projection ball)", lo=0.0, hi=MAX_WEIGHT_BOUND, lo_open=True)
    extras: JsonMap = free_form("details: structure, inputs, activation, training method")

    def check(self, r: Reader, key: str) -> None:
        for name, h in HIDDEN_SIZES.items():
            k = f"{key}.{name}"
            loop: NeuralLoop = getattr(self, name)
            for part, shape in (("hidden", (h, 3)), ("output", (h,))):
                a = getattr(loop, part)
                if a.shape != shape:
                    raise r.fail(f"{k}.{part}", f"must have shape {list(shape)}, got "
                                                f"{list(a.shape)}")
                if a.size and np.max(np.abs(a)) > self.weight_bound:
                    raise r.fail(f"{k}.{part}", f"has a value beyond +-{self.weight_bound:g}")
            w = np.concatenate([loop.hidden.ravel(), loop.output])
            if np.linalg.norm(w) > self.weight_bound * math.sqrt(w.size):
                raise r.fail(k, "weight norm exceeds the bound")


@dataclass(frozen=True)
class PidGains(Record):
    """Incremental PID: du = kp (e - e1) + ki ts e + (kd / ts)(e - 2 e1 + e2)."""

    kp: float = key("proportional gain", lo=0.0, hi=1e6)
    ki: float = key("integral gain [1/s]", lo=0.0, hi=1e6)
    kd: float = key("derivative gain [s]", lo=0.0, hi=1e6)


@dataclass(frozen=True)
class PidLoopDesign(Record):
    """One loop of one PID design method: its gains and the method's notes."""

    kp: float = key("proportional gain", lo=0.0, hi=1e6)
    ki: float = key("integral gain [1/s]", lo=0.0, hi=1e6)
    kd: float = key("derivative gain [s]", lo=0.0, hi=1e6)
    extras: JsonMap = free_form("the method's notes (specification, achieved values)")

    @property
    def gains(self) -> PidGains:
        return PidGains(self.kp, self.ki, self.kd)


@dataclass(frozen=True)
class PidDesign(Record):
    """Both loops of one PID design method."""

    v: PidLoopDesign = key("the v loop")
    w: PidLoopDesign = key("the omega loop")


@dataclass(frozen=True)
class PidPair(Record):
    """The PID baseline (and fallback of the neural pair): the chosen gains and every design."""

    v: PidGains = key("gains of the v loop")
    w: PidGains = key("gains of the omega loop")
    method: str = key("the design method chosen", default="unspecified")
    designs: Mapping[str, PidDesign] | None = key("every design (root_locus, robust_cvxpy)",
                                                  optional=True, entry="method")
    choice: str | None = key("why the method was chosen", optional=True)
    extras: JsonMap = free_form("further details")


# --------------------------------------------------------------------------- evaluation

@dataclass(frozen=True)
class StabilitySummary(Record):
    """One controller's closed-loop stability and margins over the evaluation plants."""

    stable_all: bool = key("stable on every plant")
    max_radius: float = key("largest closed-loop spectral radius", lo=0.0)
    min_gm_db: float | None = key("smallest gain margin [dB] (null: infinite)")
    min_pm_deg: float | None = key("smallest phase margin [deg]")
    max_ms: tuple[float, float] = key("largest sensitivity peak of the v and omega loops",
                                      lo=0.0)
    margins_ok: bool = key("the margins are met (GM >= 6 dB, PM >= 30 deg)")
    n_plants: int = key("plants checked", lo=0)


@dataclass(frozen=True)
class EvaluationRow(Record):
    """One controller on one test (step or ramp per loop) over the evaluation plants."""

    controller: str = key("the controller (nn, pid_root_locus, pid_robust_cvxpy)")
    test: str = key("the test (step_v, step_w, ramp_v, ramp_w)")
    iae_nominal: float = key("IAE on the nominal plant [unit s]", lo=0.0)
    iae_family_max: float = key("largest IAE over the plants [unit s]", lo=0.0)
    overshoot_pct_nominal: float = key("overshoot on the nominal plant [%]")
    overshoot_pct_family_max: float = key("largest overshoot [%]")
    settling_s_nominal: float | None = key("2 % settling time, nominal [s] (null: never)")
    settling_s_family_max: float | None = key("largest settling time [s] (null: never)")
    coupling_nominal: float = key("peak output of the other loop, nominal [unit]", lo=0.0)
    coupling_family_max: float = key("largest peak output of the other loop [unit]", lo=0.0)
    effort_nominal: float = key("total variation of the chair inputs, nominal", lo=0.0)
    bounded_all: bool = key("bounded on every plant")
    converged_all: bool = key("settled at the end on every plant")
    fallbacks: int = key("plants where the NN fell back to the PID pair", lo=0)


@dataclass(frozen=True)
class IaeRatio(Record):
    """NN IAE / best PID IAE on one test."""

    nominal: float = key("on the nominal plant", lo=0.0)
    family_max: float = key("largest over the plants", lo=0.0)


@dataclass(frozen=True)
class TargetCheck(Record):
    """The acceptance target on the NN / best-PID IAE ratios."""

    nominal: float = key("bound of the nominal ratios")
    family: float = key("bound of the family ratios")
    met: bool = key("every test meets both bounds")
    failing: tuple[str, ...] = key("tests that miss the target")


@dataclass(frozen=True)
class PlantCounts(Record):
    """Which plants an evaluation used."""

    nominal: int = key("the nominal plant (1)", lo=0)
    corners: int = key("seeded corners of the family", lo=0)
    samples: int = key("seeded uniform samples", lo=0)
    seed: int = key("seed of corners and samples")


@dataclass(frozen=True)
class Evaluation(Record):
    """NN vs both PID designs on the full 2x2 chair over the family (chairpilot.design.control.evaluation)."""

    stability: Mapping[str, StabilitySummary] = key("per controller", entry="controller")
    table: tuple[EvaluationRow, ...] = key("per controller and test")
    nn_vs_best_pid: Mapping[str, IaeRatio] = key("per test", entry="test")
    target: TargetCheck = key("the target on those ratios")
    plants: PlantCounts = key("the plants used")
    n_plants: int = key("number of plants", lo=0)
    extras: JsonMap = free_form("further details")


# --------------------------------------------------------------------------- acceptance on the tasks

@dataclass(frozen=True)
class TaskCheck(Record):
    """One reference task driven by one controller on the nominal chair and the family."""

    task: str = key("the reference task (square, door)")
    controller: str = key("the controller (nn, pid)")
    metric: str = key("the bounded figure (max_cross_track_m, min_door_clearance_m)")
    bound: float = key("its bound [m]: at most (cross-track) or at least (clearance)", lo=0.0)
    nominal: float | None = key("the figure on the nominal chair [m] (null: diverged)")
    family_worst: float | None = key("the worst over the plants [m] (null: a run diverged)")
    completed_fraction: float = key("runs that completed the task", lo=0.0, hi=1.0)
    fallback_nominal: bool = key("the NN fell back to the PID on the nominal chair")
    n_plants: int = key("plants run (nominal, corners, Monte Carlo samples)", lo=1)
    passed: bool = key("every run completed within the bound (and no NN fallback, nominal)")


@dataclass(frozen=True)
class Acceptance(Record):
    """Acceptance on the tasks (SAFETY S16): only an accepted design drives a real chair."""

    accepted: bool = key("every task passed with every controller")
    tasks: Mapping[str, TaskCheck] = key("per task and controller", entry="task/controller")
    reasons: tuple[str, ...] = key("one line per failed check (empty when accepted)")
    plants: PlantCounts = key("the plants used (seeded corners and Monte Carlo samples)")
    extras: JsonMap = free_form("further details (the references' speeds, time)")


# --------------------------------------------------------------------------- the design

def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True, kw_only=True)
class DriveDesign(Record):
    """A verified drive-level design (``kind = "chairpilot.design"``): every section typed.

    Writers build one (``source`` and ``sha256`` left at their defaults) and call
    :meth:`to_dict`; :func:`load_design` gives one read from a file (``source`` the file,
    ``sha256`` its seal). The flat accessors (``d12``, ``p22``, ``discrete_v``, ``jacobian_w``,
    ...) are the fields the runtime reads.
    """

    source: str = "<design>"  # the file it was read from (not part of the document)
    sha256: str | None = None  # the seal of the file it was read from; None: not sealed yet
    provenance: Provenance = key("toolbox version, model, time; later calibration, training")
    ts: float = key("sampling period [s]", lo=0.0, hi=1.0, lo_open=True)
    plant: Plant = key("the nominal chair G0 (paper 4.1)")
    uncertainty: Uncertainty | None = key("the plant family around G0 (absent: the default "
                                          "family)", optional=True)
    decoupler: Decoupler = key("the triangular decoupler D")
    precompensator: Precompensator = key("the precompensator V")
    decoupled: Decoupled = key("the decoupled loops P_D")
    discrete: Discrete = key("the decoupled loops sampled at ts")
    jacobian: Jacobian = key("the plant Jacobians of the learning rule")
    compensator: Compensator = key("the discrete compensator K = D V the runtime runs")
    feedforward: Feedforward | None = key("static reference feed-forward (absent: the paper's "
                                          "structure)", optional=True)
    geometry: Geometry = key("odometry geometry")
    nominal_geometry: Geometry | None = key("the model's nominal geometry, kept when a "
                                            "calibrated geometry is written into geometry",
                                            optional=True)
    tracker: TrackerGains = key("tracking-law gains")
    tracker_design: JsonMap | None = key("how the tracking-law gains were chosen (method: "
                                         "paper, model file, to be optimised, optimised; why; "
                                         "the objective)", optional=True)
    limits: Limits = key("motion limits and input range")
    footprint: Footprint | None = key("the chair's outline (door task, clearance, collision "
                                      "checks); absent: the paper's chair", optional=True)
    audit: tuple[AuditRow, ...] = key("the paper audit (empty for another model)")
    verification: Verification = key("the verification (S9)")
    nn: NeuralWeights | None = key("the trained neural pair", optional=True)
    pid: PidPair | None = key("the PID pair", optional=True)
    evaluation: Evaluation | None = key("the acceptance evaluation of the trained controllers",
                                        optional=True)
    acceptance: Acceptance | None = key("acceptance on the tasks (absent: never checked)",
                                        optional=True)

    @property
    def d12(self) -> TransferFunction:
        return self.decoupler.d12

    @property
    def c(self) -> TransferFunction:
        return self.precompensator.c

    @property
    def p11(self) -> TransferFunction:
        return self.decoupled.p11

    @property
    def p22(self) -> TransferFunction:
        return self.decoupled.p22

    @property
    def discrete_v(self) -> DiscreteFilter:
        return self.discrete.v

    @property
    def discrete_w(self) -> DiscreteFilter:
        return self.discrete.w

    @property
    def jacobian_v(self) -> float:
        return self.jacobian.v

    @property
    def jacobian_w(self) -> float:
        return self.jacobian.w

    def acceptance_failure(self) -> str | None:
        """One line naming the failed task and figure when the design's acceptance on the
        tasks failed (S16); None when it was accepted or never checked."""
        a = self.acceptance
        if a is None or a.accepted:
            return None
        return (f"{self.source}: the design is not accepted on the tasks: "
                f"{a.reasons[0] if a.reasons else 'a task failed'}"
                + (f" (and {len(a.reasons) - 1} more)" if len(a.reasons) > 1 else ""))

    def to_dict(self) -> dict[str, Any]:
        """The design document; sealed (``sha256`` over this content) when read from a file."""
        return _header(DESIGN_KIND, super().to_dict(), self.sha256)


# --------------------------------------------------------------------------- calibration, weights

@dataclass(frozen=True)
class Parameter(Record):
    """A fitted value and its standard deviation."""

    value: float = key("fitted value [m]", lo=0.0, hi=10.0, lo_open=True)
    std: float = key("standard deviation [m]", lo=0.0, hi=10.0)


@dataclass(frozen=True)
class Residual(Record):
    """The fit residual."""

    rms_m: float = key("RMS of the position residuals (the runs' return positions, or the "
                       "segments' end positions) [m]", lo=0.0, hi=1e3)
    extras: JsonMap = free_form("further statistics (max, per run, dof)")


@dataclass(frozen=True)
class HeldOutError(Record):
    """End-position error of segments the fit did not see (calibration from driving logs)."""

    segment_s: float = key("segment length [s]", lo=0.0, hi=1e4, lo_open=True)
    n_segments: int = key("held-out segments", lo=1)
    nominal_rms_m: float = key("RMS end-position error with the nominal geometry [m]", lo=0.0,
                               hi=1e3)
    calibrated_rms_m: float = key("RMS end-position error with the calibrated geometry [m]",
                                  lo=0.0, hi=1e3)
    extras: JsonMap = free_form("the split (folds) and each fold's errors and geometry")


@dataclass(frozen=True, kw_only=True)
class CalibrationResult(Record):
    """A fitted odometry geometry (``kind = "chairpilot.calibration"``)."""

    source: str = "<calibration>"  # the file it was read from
    sha256: str | None = None  # its seal
    provenance: Provenance = key("toolbox version, runs file, model, time")
    d_right: Parameter = key("right wheel diameter")
    d_left: Parameter = key("left wheel diameter")
    wheelbase: Parameter = key("wheelbase")
    residual: Residual = key("the fit residual")
    held_out: HeldOutError | None = key("held-out segment error, nominal vs calibrated "
                                        "(calibration from driving logs)", optional=True)
    extras: JsonMap = free_form("details: nominal geometry, closed form, consistency, side, "
                                "runs, method")

    @property
    def residual_rms_m(self) -> float:
        """RMS of the fit residual [m]."""
        return self.residual.rms_m

    def geometry(self, base: Geometry) -> Geometry:
        """``base`` (its encoder) with the calibrated diameters and wheelbase."""
        return Geometry(self.d_right.value, self.d_left.value, self.wheelbase.value,
                        base.ticks_per_rev, base.counter_bits)

    def to_dict(self) -> dict[str, Any]:
        return _header(CALIBRATION_KIND, super().to_dict(), self.sha256)


@dataclass(frozen=True, kw_only=True)
class WeightsArtefact(Record):
    """Learned weights saved on their own (``kind = "chairpilot.weights"``)."""

    sha256: str | None = None
    provenance: Provenance = key("where the weights come from")
    nn: NeuralWeights = key("the weights")

    def to_dict(self) -> dict[str, Any]:
        return _header(WEIGHTS_KIND, super().to_dict(), self.sha256)


_RECORDS: dict[str, type[Record]] = {DESIGN_KIND: DriveDesign,
                                     CALIBRATION_KIND: CalibrationResult,
                                     WEIGHTS_KIND: WeightsArtefact}
_HEADER_ROWS = (SchemaRow("schema_version", f"integer ({SCHEMA_VERSION})", "yes",
                          "version of the schema"),
                SchemaRow("kind", "string", "yes", "the kind of artefact"),
                SchemaRow("sha256", "string (64 hex digits)", "yes",
                          "SHA-256 of the canonical JSON of every other key"))


def artefact_schema(kind: str = DESIGN_KIND) -> list[SchemaRow]:
    """Every key of an artefact of ``kind``: header keys, then the records' keys depth first."""
    return [*_HEADER_ROWS, *schema_rows(_RECORDS[kind])]


def artefact_schema_markdown(kind: str = DESIGN_KIND) -> str:
    """:func:`artefact_schema` as the Markdown table of docs/architecture.md."""
    return schema_markdown(artefact_schema(kind))


# --------------------------------------------------------------------------- validation

def _check_header(r: Reader, doc: Any, expected_kind: str | None) -> str:
    """Check the header keys and the seal; returns the kind."""
    if not isinstance(doc, dict):
        raise ArtefactError(f"{r.source}: top level must be a JSON object")
    for name in HEADER_KEYS:
        if name not in doc:
            raise r.fail(name, "missing")
    v = doc["schema_version"]
    if v != SCHEMA_VERSION or isinstance(v, bool):
        raise r.fail("schema_version", f"unsupported {v!r} (this runtime reads {SCHEMA_VERSION})")
    kind = doc["kind"]
    if kind not in KINDS:
        raise r.fail("kind", f"unknown {kind!r} (expected one of {', '.join(KINDS)})")
    if expected_kind is not None and kind != expected_kind:
        raise r.fail("kind", f"is {kind!r}, expected {expected_kind!r}")
    h = doc["sha256"]
    if not isinstance(h, str) or len(h) != 64:
        raise r.fail("sha256", "must be a 64-character hex digest")
    try:
        actual = content_hash(doc)
    except ValueError:
        raise r.fail("sha256", "content is not canonical JSON (NaN or Inf?)") from None
    if actual != h:
        raise r.fail("sha256", "does not match the content (the file was modified after export)")
    return kind


def validate(doc: Any, *, source: str = "<artefact>", kind: str | None = None
             ) -> DriveDesign | CalibrationResult | NeuralWeights:
    """Validate a parsed artefact document and return its typed, frozen form.

    A design gives a :class:`DriveDesign`, a calibration a :class:`CalibrationResult`, learned
    weights their :class:`NeuralWeights`.

    Raises
    ------
    ArtefactError
        naming ``source`` and the key, for any wrong header, seal, key, shape or value.
    """
    r = Reader(source)
    found = _check_header(r, doc, kind)
    content = {k: v for k, v in doc.items() if k not in HEADER_KEYS}
    if found == WEIGHTS_KIND:
        return WeightsArtefact.parse(r, content, "", sha256=doc["sha256"]).nn
    context = {"source": source, "sha256": doc["sha256"]}
    return cast(DriveDesign | CalibrationResult, _RECORDS[found].parse(r, content, "", **context))


class _NonFinite(str):
    """Marks a NaN/Infinity literal (or an overflowing number) so its key can be named."""


def _finite_float(s: str) -> float | _NonFinite:
    x = float(s)
    return x if math.isfinite(x) else _NonFinite(s)


def _first_non_finite(obj: Any, path: str = "") -> tuple[str, str] | None:
    if isinstance(obj, _NonFinite):
        return path or "<top level>", str(obj)
    items = (obj.items() if isinstance(obj, dict) else
             ((f"[{i}]", v) for i, v in enumerate(obj)) if isinstance(obj, list) else ())
    for k, v in items:
        sub = f"{path}{k}" if str(k).startswith("[") else (f"{path}.{k}" if path else str(k))
        hit = _first_non_finite(v, sub)
        if hit:
            return hit
    return None


def _loads(text: str, p: Path) -> Any:
    """The JSON document of ``text`` (of the file ``p``); every refusal one line."""
    try:
        doc = json.loads(text, parse_constant=_NonFinite, parse_float=_finite_float)
    except json.JSONDecodeError as exc:
        raise ArtefactError(f"{p}: invalid JSON at line {exc.lineno} column {exc.colno}: "
                            f"{exc.msg}") from None
    except RecursionError:
        raise ArtefactError(f"{p}: invalid JSON: nested too deeply") from None
    except ValueError:  # an integer beyond Python's digit limit (json's int())
        raise ArtefactError(f"{p}: invalid JSON: {too_long_integer()}") from None
    try:
        hit = _first_non_finite(doc)
    except RecursionError:
        raise ArtefactError(f"{p}: invalid JSON: nested too deeply") from None
    if hit:
        raise ArtefactError(f"{p}: {hit[0]}: invalid JSON value {hit[1]} (values must be "
                            "finite numbers)")
    return doc


def _read_json(path: str | Path) -> Any:
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise ArtefactError(f"{p}: file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ArtefactError(f"{p}: cannot read ({exc.__class__.__name__})") from None
    return _loads(text, p)


def load_artefact(path: str | Path, *, kind: str | None = None
                  ) -> DriveDesign | CalibrationResult | NeuralWeights:
    """Load and validate any artefact (or one of ``kind``); raises :class:`ArtefactError`."""
    return validate(_read_json(path), source=str(path), kind=kind)


def load_design(path: str | Path) -> DriveDesign:
    """Load and validate a design artefact."""
    return cast(DriveDesign, load_artefact(path, kind=DESIGN_KIND))


def load_calibration(path: str | Path) -> CalibrationResult:
    """Load and validate a calibration artefact."""
    return cast(CalibrationResult, load_artefact(path, kind=CALIBRATION_KIND))


def load_weights(path: str | Path) -> NeuralWeights:
    """Load and validate a learned-weights artefact."""
    return cast(NeuralWeights, load_artefact(path, kind=WEIGHTS_KIND))
