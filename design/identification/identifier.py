"""Identifying the chair's 2x2 drive model from experiments (``chairpilot identify``).

The data
--------
One log per experiment (``chairpilot excite`` writes them): CSV with the columns ``t,u1,u2,v,w``
[s, input units, m/s, rad/s] (further columns are ignored), uniformly sampled, starting at rest.
``u(k)`` is held over [t(k), t(k+1)); ``v(k)``, ``w(k)`` are what the wheel encoders measure, the
MEAN speed over the period ending at t(k) (the change of the wheel angles over Ts).
:func:`read_experiment` refuses, with one line naming the file and line: a malformed CSV (no
header, a missing column, a row of the wrong length, a cell that is not a number), non-finite
values, time that does not advance uniformly, and fewer than :data:`MIN_DURATION_S` of data;
the fit refuses an estimation log with an input that is not excited (:func:`check_excitation`:
rank-deficient regressors).

The model
---------
Each entry g_ij (input j -> output i) is a continuous transfer function with ``order`` real
poles and no finite zeros, written like the paper's (4.1)::

    g(s) = K / ((1 + tau_1 s) ... (1 + tau_n s)),      tau_k = exp(theta_k) > 0

Real time constants are what the model file's family scales (``[uncertainty]
time_constant``), and they keep every entry stable; a chair whose response overshoots needs
complex poles, which this model does not have (its validation fit shows it). An entry that
does not settle -- an unstable or integrating response -- drives a time constant to the slow
bound (the length of the longest log) and is refused.

For a log each entry is simulated EXACTLY: the input held over each period (zero-order hold)
and the output averaged over the period ending at each sample, as the encoders measure it.
With the augmented matrix exponential of [[0, C, 0], [0, A, B], [0, 0, 0]] ts, the state x(k)
and the integral of the output over a period are exact, so::

    ybar(k) = (Qx x(k-1) + Qu u(k-1)) / ts,        x(k) = Ad x(k-1) + Bd u(k-1)

a discrete filter (:func:`period_mean_filter`) run by ``scipy.signal.lfilter`` from rest.
Predicting y(t_k) instead of the period mean would bias the fast entries (about 5 % on g22 at
10 rad/s; :func:`sample_filter` is that wrong model, kept for the comparison in the tests).

The fit
-------
Output error, least squares, all logs jointly: for each output i (v, then w) the log time
constants theta of g_i1 and g_i2 are found by ``scipy.optimize.least_squares`` (trust-region
reflective within bounds, finite-difference Jacobian) on the residual y_i - yhat_i over every
log; for given time constants the gains K_i1, K_i2 enter linearly and are solved for (variable
projection). The two outputs separate (v depends on g11, g12 only). The time constants are
held within [tau_min, the longest log]: tau_min is the fastest a model file sampled at the
base model's period accepts (ts <= :data:`chairpilot.runtime.model.TS_PER_TIME_CONSTANT` tau); an entry
held there is reported.

Initialisation does not depend on luck:

1. a finite impulse response (FIR) of :data:`FIR_S` seconds from each input to each output by
   linear least squares (unbiased whatever the noise's colour, since the inputs are known);
2. each entry's continuous model fitted to its FIR on a grid of time constants (every
   combination of ``order`` values from :data:`TAU_GRID_S`), then refined;
3. the output-error fit from that start, from the base model's entries (``--model``) when they
   have the same order, and from :data:`RESTARTS` seeded perturbations of the first start; the
   best is kept and the number of starts that reached it is reported.

Parameter standard deviations come from the Jacobian at the optimum with respect to (K, a_1,
..., a_n), the denominator's coefficients (well conditioned where two time constants nearly
coincide), and the residual's own autocorrelation (:func:`_sandwich`: the encoder's noise is
far from white). They describe ONE fit: across experiments (load, floor) the chair varies far
more (e.g. +-0.002 against +-0.1), which is what the family is for.

The family
----------
With two or more estimation logs, each log is also fitted alone (from the joint optimum), and
``[uncertainty]`` is written: the smallest gain and time-constant ranges whose Bode band around
the joint model (:func:`family_band`: every gain scaled by 1 +- gain, every time constant by
1 +- time_constant, independently) holds the magnitude and phase of every per-experiment fit
over the excited band, widened by :data:`MARGIN_SIGMA` standard deviations of each fit's
response (:func:`family_spread`) -- never narrower than the spread seen, and wide enough to
hold the experiments' chairs, not only their noisy fits. Entries whose gain is not
significantly different from zero (|K| < 3 std) have no meaningful relative spread and are
left out of it (and reported).

The result is a model file (:meth:`ChairIdentifier.model_text`) that ``chairpilot design``
accepts as it is: ``[plant]`` identified, ``[uncertainty]`` from the spread, and
``[sampling]``, ``[geometry]``, ``[limits]`` from the base model, ``[tracker]`` only when the
base model gave its own (without ``--model`` the design chooses the tracker); the standard
deviations and fits as comments, and it is checked by the runtime's loader before it is
returned.

Example
-------
>>> exps = [read_experiment(p) for p in ("a.csv", "b.csv")]     # doctest: +SKIP
>>> ident = ChairIdentifier(order=2).fit(exps)                   # doctest: +SKIP
>>> ident.plant_.g11, ident.fit_percent([read_experiment("c.csv")])  # doctest: +SKIP
"""

from __future__ import annotations

import csv
import hashlib
import io
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from chairpilot.runtime.errors import ChairpilotError, ModelError
from chairpilot.runtime.lti import TransferFunction, expm, tf_to_ss
from chairpilot.runtime.model import (ENTRY_NAMES, TS_PER_TIME_CONSTANT, TS_RANGE, UNCERTAINTY_MAX, ChairModel,
                           Plant, Uncertainty, load_model, parse_model)

__all__ = [
    "IdentificationError",
    "COLUMNS",
    "MIN_DURATION_S",
    "Experiment",
    "read_experiment",
    "parse_experiment",
    "check_excitation",
    "period_mean_filter",
    "sample_filter",
    "tf_period_mean_filter",
    "simulate",
    "fit_percent",
    "EntryFit",
    "ChairIdentifier",
    "time_constants",
    "family_spread",
    "family_band",
    "family_covers",
    "BAND_GRID",
    "format_model",
    "format_summary",
]

#: the columns a log must have: time [s], the two inputs [input units], v [m/s], w [rad/s]
COLUMNS = ("t", "u1", "u2", "v", "w")
#: a log shorter than this is refused [s]
MIN_DURATION_S = 2.0
#: a time step may differ from the log's period by this fraction
UNIFORM_RTOL = 1e-3
#: regressors whose condition number exceeds this are rank-deficient
RANK_COND = 1e8
#: length of the FIR of the initialisation [s]
FIR_S = 4.0
#: the time-constant grid of the initialisation [s]
TAU_GRID_S = tuple(float(x) for x in np.geomspace(0.05, 4.0, 14))
#: seeded perturbations of the first start
RESTARTS = 3
#: the family's margin: this many of a per-experiment fit's standard deviations
MARGIN_SIGMA = 2.0
#: an entry whose |gain| is below this many standard deviations is left out of the family
SIGNIFICANT_SIGMA = 3.0
#: the residual autocovariance enters the standard deviations up to this lag [s]
HAC_S = 0.5
#: relative cost difference under which two starts reached the same optimum
SAME_COST_RTOL = 1e-6
#: the largest order accepted
MAX_ORDER = 6

_OUTPUTS = ("v", "w")


class IdentificationError(ChairpilotError, ValueError):
    """Logs that cannot be identified from, or a model that cannot be written (one line)."""


def _scipy():
    from scipy import linalg, optimize, signal

    return linalg, optimize, signal


# --------------------------------------------------------------------------- the data

@dataclass(frozen=True)
class Experiment:
    """One log: ``u`` (n, 2) the inputs held over each period, ``y`` (n, 2) the measured
    period-mean (v [m/s], w [rad/s]), ``t`` (n,) [s], its period ``ts`` [s]."""

    source: str
    t: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ts: float
    sha256: str = ""

    @property
    def n(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration(self) -> float:
        """Length of the data [s] (n periods)."""
        return self.n * self.ts


def read_experiment(path: str | Path) -> Experiment:
    """Read and check one log (see the module docstring for what is refused).

    Raises
    ------
    IdentificationError
        naming the file (and line, column, value).
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise IdentificationError(f"{p}: log file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise IdentificationError(f"{p}: cannot read the log ({exc.__class__.__name__})") \
            from None
    return parse_experiment(text, source=str(p))


def _header(rows: list[list[str]], source: str) -> dict[str, int]:
    if not rows or not any(c.strip() for c in rows[0]):
        raise IdentificationError(f"{source}: line 1: missing header (expected "
                                  f"{','.join(COLUMNS)})")
    names = [c.strip() for c in rows[0]]
    for name in COLUMNS:
        if name not in names:
            raise IdentificationError(f"{source}: line 1: missing column {name!r} (the header "
                                      f"must have {','.join(COLUMNS)})")
        if names.count(name) > 1:
            raise IdentificationError(f"{source}: line 1: column {name!r} appears twice")
    return {name: names.index(name) for name in COLUMNS}


def _cell(text: str, source: str, line: int, name: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise IdentificationError(f"{source}: line {line}: column {name!r}: {text.strip()!r} "
                                  "is not a number") from None
    if not math.isfinite(x):
        raise IdentificationError(f"{source}: line {line}: column {name!r}: {text.strip()} is "
                                  "not finite")
    return x


def parse_experiment(text: str, *, source: str = "<log>") -> Experiment:
    """Parse and check the text of a log. See :func:`read_experiment`."""
    rows = list(csv.reader(io.StringIO(text)))
    cols = _header(rows, source)
    width = len(rows[0])
    data: list[list[float]] = []
    lines: list[int] = []
    for line, row in enumerate(rows[1:], start=2):
        if not row:
            continue  # a blank line
        if len(row) != width:
            raise IdentificationError(f"{source}: line {line}: {len(row)} cells, expected "
                                      f"{width}")
        data.append([_cell(row[cols[name]], source, line, name) for name in COLUMNS])
        lines.append(line)
    a = np.array(data, dtype=float).reshape(-1, len(COLUMNS))
    ts = _uniform_period(a[:, 0], lines, source)
    exp = Experiment(source=source, t=a[:, 0], u=a[:, 1:3], y=a[:, 3:5], ts=ts,
                     sha256=hashlib.sha256(text.encode()).hexdigest())
    if exp.duration < MIN_DURATION_S:
        raise IdentificationError(f"{source}: {exp.duration:.2f} s of data ({exp.n} samples); "
                                  f"at least {MIN_DURATION_S:g} s are needed")
    return exp


def _uniform_period(t: np.ndarray, lines: Sequence[int], source: str) -> float:
    """The log's period [s]; refuses time that does not advance uniformly (line numbers)."""
    if t.size < 2:
        raise IdentificationError(f"{source}: {t.size} samples; at least {MIN_DURATION_S:g} s "
                                  "of data are needed")
    dt = np.diff(t)
    ts = float(np.median(dt))
    if not ts > 0.0:
        raise IdentificationError(f"{source}: time does not increase (median step {ts:g} s)")
    check_log_period(ts, source)
    bad = np.flatnonzero(np.abs(dt - ts) > UNIFORM_RTOL * ts)
    if bad.size:
        k = int(bad[0])
        raise IdentificationError(f"{source}: line {lines[k + 1]}: time step {dt[k]:.6g} s from "
                                  f"t = {t[k]:.6g} s differs from the log's period {ts:.6g} s "
                                  "(non-uniform sampling)")
    return ts


def check_log_period(ts: float, source: str) -> None:
    """Refuse a log period the runtime loop cannot run at (:data:`chairpilot.runtime.model.TS_RANGE`),
    and say so when the time column looks like milliseconds (SAFETY D6)."""
    lo, hi = TS_RANGE
    if lo <= ts * (1 + 1e-9) and ts <= hi * (1 + 1e-9):
        return
    if lo <= 1e-3 * ts <= hi:
        raise IdentificationError(f"{source}: column 't' looks like milliseconds: the log's "
                                  f"period would be {ts:g} s; give t in seconds (a {ts:g} ms "
                                  f"log has t = 0, {1e-3 * ts:g}, {2e-3 * ts:g}, ...)")
    raise IdentificationError(f"{source}: column 't': the log's period {ts:g} s is outside "
                              f"[{lo:g}, {hi:g}] s (the runtime loop runs at 1 to 100 ms)")


def _lags(x: np.ndarray, n_lags: int) -> np.ndarray:
    """Columns x(k-1), ..., x(k-n_lags), zero before the start: (n, n_lags)."""
    n = x.shape[0]
    out = np.zeros((n, n_lags))
    for i in range(1, n_lags + 1):
        out[i:, i - 1] = x[:n - i]
    return out


def _cond(m: np.ndarray) -> float:
    s = np.linalg.svd(m - 0.0, compute_uv=False)
    return math.inf if s[-1] <= 0.0 else float(s[0] / s[-1])


def check_excitation(exp: Experiment, *, order: int) -> None:
    """Refuse a log whose inputs cannot identify the model (rank-deficient regressors).

    The regressors of each input are its values delayed by 1 .. order + 1 periods (what a
    model with ``order`` poles and a gain needs); each input's own block, then both together,
    must have a condition number below :data:`RANK_COND`.

    Raises
    ------
    IdentificationError
        naming the file and the input (or both, when they move together).
    """
    blocks = []
    for j in range(2):
        x = exp.u[:, j]
        scale = float(np.abs(x).max())
        if scale == 0.0 or float(np.ptp(x)) <= 1e-12 * scale:
            raise IdentificationError(f"{exp.source}: input u{j + 1} is not excited (constant "
                                      f"{x[0]:g}): rank-deficient regressors; every experiment "
                                      "must excite both inputs")
        b = _lags(x / scale, order + 1)[order + 1:]  # full rows only (no zero padding)
        if _cond(b) > RANK_COND:
            raise IdentificationError(f"{exp.source}: input u{j + 1} does not excite a model "
                                      f"with {order} poles: rank-deficient regressors")
        blocks.append(b)
    if _cond(np.hstack(blocks)) > RANK_COND:
        raise IdentificationError(f"{exp.source}: inputs u1 and u2 move together: "
                                  "rank-deficient regressors (excite them independently)")


# --------------------------------------------------------------------------- the model

def _zoh_integral(a: np.ndarray, b: np.ndarray, c: np.ndarray, ts: float
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Exact ZOH over ts of x' = a x + b u, y = c x: Ad, Bd, Qx, Qu, where Qx x + Qu u is the
    integral of y over the period (augmented matrix exponential)."""
    n = a.shape[0]
    m = np.zeros((n + 2, n + 2))
    m[0, 1:n + 1] = c
    m[1:n + 1, 1:n + 1] = a
    m[1:n + 1, n + 1] = b
    # the runtime's expm (numpy, scaling and squaring): scipy's is as exact here, but its
    # LAPACK calls on a busy machine cost milliseconds each, and the fit makes thousands
    e = expm(m * ts)
    return e[1:n + 1, 1:n + 1], e[1:n + 1, n + 1], e[0, 1:n + 1], e[0, n + 1]


def _canonical(den_asc: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Controllable canonical (a, b, c) of 1/den(s), den ascending with den[0] = 1."""
    n = den_asc.size - 1
    lead = den_asc[-1]
    a = np.zeros((n, n))
    a[0, :] = -den_asc[::-1][1:] / lead
    if n > 1:
        a[1:, :-1] = np.eye(n - 1)
    b = np.zeros(n)
    b[0] = 1.0
    c = np.zeros(n)
    c[-1] = 1.0 / lead
    return a, b, c


def _filter(ad: np.ndarray, bd: np.ndarray, cx: np.ndarray, du: float, delay: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) in powers of z^-1 of z^-delay (cx (zI - ad)^-1 bd + du)."""
    n = ad.shape[0]
    a = np.real(np.poly(ad))
    markov = [du]
    x = bd.copy()
    for _ in range(n):
        markov.append(float(cx @ x))
        x = ad @ x
    b = np.convolve(a, markov)[:n + 1]
    return np.concatenate((np.zeros(delay), b)), a


def period_mean_filter(den_asc: ArrayLike, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The discrete filter (b, a) from an input held over each period to the MEAN of the
    output of 1/den(s) over the period ending at each sample (unit gain).

    ``den_asc`` = (1, a_1, ..., a_n) in ascending powers of s. ``scipy.signal.lfilter(b, a,
    u)`` from rest is then the exact period-mean response; ``b.sum() / a.sum()`` = 1.
    """
    ad, bd, qx, qu = _zoh_integral(*_canonical(np.asarray(den_asc, dtype=float)), ts)
    return _filter(ad, bd, qx / ts, qu / ts, 1)


def sample_filter(den_asc: ArrayLike, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """The filter to the output AT the samples, y(t_k) (the wrong model for encoder data:
    kept to show the bias of ignoring the period mean)."""
    a, b, c = _canonical(np.asarray(den_asc, dtype=float))
    ad, bd, _, _ = _zoh_integral(a, b, c, ts)
    return _filter(ad, bd, c, 0.0, 0)


def tf_period_mean_filter(g: TransferFunction, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`period_mean_filter` of any strictly proper transfer function (zeros allowed)."""
    ss = tf_to_ss(g)
    ad, bd, qx, qu = _zoh_integral(ss.A, ss.B[:, 0], ss.C[0], ts)
    return _filter(ad, bd, qx / ts, qu / ts, 1)


# --------------------------------------------------------------------------- fitting one output

@dataclass(frozen=True)
class EntryFit:
    """One identified entry g = K / prod(1 + tau_i s): the gain ``gain`` K and the time
    constants ``taus`` (longest first) [s], the covariance ``cov`` of (K, a_1, ..., a_n) (the
    denominator's coefficients, ascending: well conditioned where two time constants nearly
    coincide and the time constants themselves are not), and whether a time constant was held
    at the fastest bound a model file accepts."""

    gain: float
    taus: tuple[float, ...]
    cov: np.ndarray = field(repr=False, compare=False)
    at_bound: bool = False

    @property
    def den(self) -> tuple[float, ...]:
        """(1, a_1, ..., a_n): the denominator in ascending powers of s."""
        return tuple(float(x) for x in _den(np.log(self.taus)))

    @property
    def gain_std(self) -> float:
        return float(math.sqrt(max(self.cov[0, 0], 0.0)))

    @property
    def den_std(self) -> tuple[float, ...]:
        """Standard deviations of :attr:`den` (0 for the constant 1)."""
        return (0.0,) + tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(self.cov)[1:])

    @property
    def tau_std(self) -> tuple[float, ...]:
        """Standard deviations of the time constants (first order; large where two nearly
        coincide: then only their sum and product are determined)."""
        den = np.asarray(self.den)
        tau = np.asarray(self.taus)
        jac = np.empty((tau.size, den.size - 1))
        for k in range(1, den.size):
            d = den.copy()
            h = 1e-7 * den[k]
            d[k] += h
            jac[:, k - 1] = (time_constants(d) - tau) / h
        var = np.einsum("ik,kl,il->i", jac, self.cov[1:, 1:], jac)
        return tuple(float(x) for x in np.sqrt(np.maximum(var, 0.0)))

    @property
    def tf(self) -> TransferFunction:
        return TransferFunction.from_coeffs([self.gain], list(self.den[::-1]))

    @property
    def time_constants(self) -> np.ndarray:
        return np.asarray(self.taus)

    @property
    def time_constant_rel_std(self) -> np.ndarray:
        return np.asarray(self.tau_std) / np.asarray(self.taus)


def _den(theta: np.ndarray) -> np.ndarray:
    """(1, a_1, ..., a_n) of prod(1 + tau_i s), tau = exp(theta), ascending powers of s."""
    d = np.array([1.0])
    for tau in np.exp(np.asarray(theta, dtype=float)):
        d = np.convolve(d, [1.0, tau])
    return d


def time_constants(den_asc: ArrayLike) -> np.ndarray:
    """The time constants of a denominator, longest first [s]: -1/p for a real pole p, 1/|p|
    for each pole of a complex pair."""
    poles = np.roots(np.asarray(den_asc, dtype=float)[::-1])
    return np.sort(1.0 / np.abs(poles))[::-1]


def _fastest_bound(ts: float) -> float:
    """The shortest time constant a model file sampled at ``ts`` accepts [s] (with 1 %)."""
    return 1.01 * ts / TS_PER_TIME_CONSTANT


def simulate(plant: Plant, u: np.ndarray, ts: float) -> np.ndarray:
    """The period-mean (v, w) of ``plant`` for the inputs ``u`` (n, 2), from rest: (n, 2)."""
    _, _, signal = _scipy()
    out = np.zeros((u.shape[0], 2))
    for i, row in enumerate(plant.entries):
        for j, g in enumerate(row):
            if not g.is_zero:
                b, a = tf_period_mean_filter(g, ts)
                out[:, i] += signal.lfilter(b, a, u[:, j])
    return out


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> np.ndarray:
    """100 (1 - |y - yhat| / |y - mean y|) per column (MATLAB's ``compare``)."""
    y, yhat = np.atleast_2d(y.T).T, np.atleast_2d(yhat.T).T
    num = np.linalg.norm(y - yhat, axis=0)
    den = np.linalg.norm(y - y.mean(axis=0), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, 100.0 * (1.0 - num / den), np.nan)


@dataclass(frozen=True)
class _OutputFit:
    """The fit of one output: both entries' log time constants, the gains, the cost."""

    theta: np.ndarray  # (2, n)
    gains: np.ndarray  # (2,)
    cost: float
    residual: np.ndarray
    starts: int = 1
    agree: int = 1


class _Output:
    """The output-error problem of output ``i`` over some logs (variable projection).

    The unknowns are theta = log tau of g_i1 and g_i2, within [log tau_min, log tau_max]:
    tau_min the fastest time constant a model file sampled at the base period accepts,
    tau_max the length of the longest log (a slower one is not identifiable from it).
    """

    def __init__(self, exps: Sequence[Experiment], i: int, order: int, tau_min: float):
        self.exps, self.i, self.order = list(exps), i, order
        self.y = np.concatenate([e.y[:, i] for e in self.exps])
        self.ts = self.exps[0].ts
        self.tau_min = tau_min
        self.tau_max = max(max(e.duration for e in self.exps), 4.0 * tau_min)
        self.lo = np.full(2 * order, math.log(tau_min))
        self.hi = np.full(2 * order, math.log(self.tau_max))

    def columns(self, theta: np.ndarray) -> np.ndarray:
        """The unit-gain period-mean responses to u1 and u2 over every log: (N, 2)."""
        _, _, signal = _scipy()
        th = np.asarray(theta).reshape(2, self.order)
        cols = []
        for j in range(2):
            b, a = period_mean_filter(_den(th[j]), self.ts)
            cols.append(np.concatenate([signal.lfilter(b, a, e.u[:, j]) for e in self.exps]))
        return np.column_stack(cols)

    def gains(self, phi: np.ndarray) -> np.ndarray:
        """The gains for given responses: linear least squares (the 2 x 2 normal equations)."""
        g = phi.T @ phi
        rhs = phi.T @ self.y
        det = g[0, 0] * g[1, 1] - g[0, 1] * g[1, 0]
        if not abs(det) > 1e-12 * abs(g[0, 0] * g[1, 1]):
            return np.linalg.lstsq(phi, self.y, rcond=None)[0]
        return np.array([g[1, 1] * rhs[0] - g[0, 1] * rhs[1],
                         g[0, 0] * rhs[1] - g[1, 0] * rhs[0]]) / det

    def residual(self, theta: np.ndarray) -> np.ndarray:
        phi = self.columns(theta)
        return self.y - phi @ self.gains(phi)

    def solve(self, theta0: np.ndarray) -> _OutputFit:
        _, optimize, _ = _scipy()
        span = self.hi - self.lo
        x0 = np.clip(np.asarray(theta0, dtype=float).ravel(), self.lo + 1e-6 * span,
                     self.hi - 1e-6 * span)
        sol = optimize.least_squares(self.residual, x0, bounds=(self.lo, self.hi),
                                     method="trf", xtol=1e-10, ftol=1e-12, gtol=1e-10,
                                     max_nfev=400)
        phi = self.columns(sol.x)
        g = self.gains(phi)
        res = self.y - phi @ g
        return _OutputFit(theta=sol.x.reshape(2, self.order), gains=g, cost=float(res @ res),
                          residual=res)

    def covariance(self, fit: _OutputFit) -> np.ndarray:
        """cov of (K_1, a_1.., K_2, a_2..) at the optimum, a the denominators' coefficients
        (see :func:`_sandwich`)."""
        _, _, signal = _scipy()
        n = self.order
        dens = [_den(fit.theta[j]) for j in range(2)]
        params = np.concatenate(([fit.gains[0]], dens[0][1:], [fit.gains[1]], dens[1][1:]))

        def pred(p: np.ndarray) -> np.ndarray:
            out = np.zeros(self.y.size)
            for j in range(2):
                q = p[j * (n + 1):(j + 1) * (n + 1)]
                b, a = period_mean_filter(np.concatenate(([1.0], q[1:])), self.ts)
                out += q[0] * np.concatenate([signal.lfilter(b, a, e.u[:, j])
                                              for e in self.exps])
            return out
        jac = np.empty((self.y.size, params.size))
        for k in range(params.size):
            h = 1e-6 * max(1e-3, abs(params[k]))
            pp, pm = params.copy(), params.copy()
            pp[k] += h
            pm[k] -= h
            jac[:, k] = (pred(pp) - pred(pm)) / (2.0 * h)
        return _sandwich(jac, fit.residual, int(math.ceil(HAC_S / self.ts)))


def _sandwich(jac: np.ndarray, res: np.ndarray, max_lag: int) -> np.ndarray:
    """The parameter covariance (J^T J)^-1 S (J^T J)^-1 with S = J^T Sigma J estimated from the
    residual's own autocovariance up to ``max_lag`` (Bartlett weights; Newey-West).

    The encoder's noise is not white: a period's speed is a difference of two counter
    readings, so the quantisation and counter noise sit at high frequencies. The white-noise
    formula s^2 (J^T J)^-1 puts that variance at every frequency and overstates, fivefold here,
    the spread of what the low frequencies determine (gains, the slow time constants).
    """
    n, p = jac.shape
    r0 = float(res @ res) / n
    s = r0 * (jac.T @ jac)
    for lag in range(1, min(max_lag, n - 1) + 1):
        w = 1.0 - lag / (max_lag + 1.0)
        r = float(res[lag:] @ res[:-lag]) / n
        c = jac[lag:].T @ jac[:-lag]
        s += w * r * (c + c.T)
    inv = np.linalg.pinv(jac.T @ jac)
    return (n / max(1, n - p)) * inv @ s @ inv


def _fir(exps: Sequence[Experiment], n_lags: int) -> np.ndarray:
    """FIR from both inputs to both outputs by least squares: (2 outputs, 2 inputs, n_lags)."""
    gram = np.zeros((2 * n_lags, 2 * n_lags))
    rhs = np.zeros((2 * n_lags, 2))
    for e in exps:  # the normal equations (the regressors' SVD would take seconds)
        phi = np.hstack([_lags(e.u[:, j], n_lags) for j in range(2)])
        gram += phi.T @ phi
        rhs += phi.T @ e.y
    h = np.linalg.lstsq(gram, rhs, rcond=None)[0]  # (2 n_lags, 2)
    return h.T.reshape(2, 2, n_lags)


def _entry_from_fir(h: np.ndarray, ts: float, order: int, lo: float, hi: float) -> np.ndarray:
    """log tau of one entry from its FIR ``h`` (lags 1..L): the best start on the grid of
    :data:`TAU_GRID_S` (within [lo, hi] in log tau), refined on the FIR."""
    _, optimize, signal = _scipy()
    impulse = np.zeros(h.size + 1)
    impulse[0] = 1.0

    def misfit(theta: np.ndarray) -> np.ndarray:
        b, a = period_mean_filter(_den(theta), ts)
        m = signal.lfilter(b, a, impulse)[1:]
        k = float(m @ h) / max(float(m @ m), 1e-300)
        return h - k * m

    grid = [math.log(t) for t in TAU_GRID_S if lo <= math.log(t) <= hi] or [lo]
    best, best_cost = np.full(order, grid[0]), math.inf
    for theta in itertools.combinations_with_replacement(grid, order):
        r = misfit(np.array(theta))
        if float(r @ r) < best_cost:
            best, best_cost = np.array(theta), float(r @ r)
    span = hi - lo
    x0 = np.clip(best, lo + 1e-6 * span, hi - 1e-6 * span)
    return optimize.least_squares(misfit, x0, bounds=(lo, hi), method="trf", max_nfev=60).x


def _base_theta(g: TransferFunction, order: int) -> np.ndarray | None:
    """log tau of a base-model entry with ``order`` poles (1/|p| for a complex pair), or
    None when its order differs."""
    if g.is_zero or len(g.den) - 1 != order:
        return None
    return np.log(np.sort(1.0 / np.abs(g.poles()))[::-1])


def _starts(fir_theta: np.ndarray, base: Plant | None, i: int, order: int, seed: int
            ) -> list[np.ndarray]:
    """The starts of output ``i``: the FIR start, the base model's entries (same order), and
    seeded perturbations of the FIR start."""
    out = [fir_theta]
    if base is not None:
        rows = [_base_theta(g, order) for g in base.entries[i]]
        if all(r is not None for r in rows):
            out.append(np.array(rows))
    rng = np.random.default_rng(seed + i)
    for _ in range(RESTARTS):
        out.append(fir_theta + np.log(rng.uniform(0.5, 2.0, size=fir_theta.shape)))
    return out


def _best(problem: _Output, starts: Sequence[np.ndarray]) -> _OutputFit:
    fits = [problem.solve(s) for s in starts]
    best = min(fits, key=lambda f: f.cost)
    agree = sum(1 for f in fits if f.cost <= best.cost * (1 + SAME_COST_RTOL) + 1e-300)
    return _OutputFit(theta=best.theta, gains=best.gains, cost=best.cost,
                      residual=best.residual, starts=len(fits), agree=agree)


def _entries(problem: _Output, fit: _OutputFit) -> tuple[EntryFit, EntryFit]:
    """The two entries of an output fit with their covariances."""
    n = problem.order
    cov = problem.covariance(fit)
    out = []
    for j in range(2):
        block = np.arange(j * (n + 1), (j + 1) * (n + 1))
        taus = np.sort(np.exp(fit.theta[j]))[::-1]
        out.append(EntryFit(gain=float(fit.gains[j]), taus=tuple(float(t) for t in taus),
                            cov=cov[np.ix_(block, block)].copy(),
                            at_bound=float(taus[-1]) <= problem.tau_min * (1 + 1e-3)))
    return out[0], out[1]


def _at_upper(problem: _Output, fit: _OutputFit) -> list[int]:
    """The inputs j whose entry has a time constant at the slow bound (it did not settle)."""
    return [j for j in range(2)
            if float(np.max(fit.theta[j])) >= math.log(problem.tau_max) - 1e-3]


# --------------------------------------------------------------------------- the identifier

@dataclass(frozen=True)
class FamilySpread:
    """The spread of the per-experiment fits around the joint model.

    Attributes
    ----------
    gain, time_constant : the ranges written (relative, +-): their Bode band holds every fit's
        response +- MARGIN_SIGMA standard deviations
    gain_seen, time_constant_seen : the ranges that hold the fits themselves
    excluded : entries left out (gain not significantly non-zero)
    worst : per range, the entry and experiment that set it
    """

    gain: float
    time_constant: float
    gain_seen: float
    time_constant_seen: float
    excluded: tuple[str, ...]
    worst: dict = field(default_factory=dict)


class ChairIdentifier:
    """Output-error identification of the chair's 2x2 model (see the module docstring).

    Parameters
    ----------
    order : poles per entry (no finite zeros)
    base : the base model (``--model``): a start of the fit, and the sampling period whose
        fastest time constant the model file accepts; default the paper's
    seed : seed of the restarts
    ts_from_logs : take the sampling period from the logs (and write it); default: when no
        base is given or the base states no ``[sampling]``. Otherwise the logs' period must
        be the base's (a log recorded at another period belongs to another setup).
    """

    def __init__(self, *, order: int = 2, base: ChairModel | None = None, seed: int = 0,
                 ts_from_logs: bool | None = None):
        if isinstance(order, bool) or not isinstance(order, int) or not 1 <= order <= MAX_ORDER:
            raise IdentificationError(f"--order {order!r}: must be a whole number in "
                                      f"[1, {MAX_ORDER}]")
        self.order = order
        if ts_from_logs is None:
            ts_from_logs = base is None or "sampling" in base.defaults_used
        self.ts_from_logs = bool(ts_from_logs)
        self.base = base if base is not None else load_model()
        self.seed = int(seed)

    # ------------------------------------------------------------------ fit

    def fit(self, experiments: Sequence[Experiment]) -> "ChairIdentifier":
        """Fit the joint model and, with two or more logs, the per-experiment models and the
        family. Sets ``plant_``, ``entries_``, ``per_experiment_``, ``spread_``,
        ``uncertainty_``, ``starts_``, ``experiments_``."""
        exps = self._check(experiments)
        tau_min = _fastest_bound(self.base.ts)
        ts = exps[0].ts
        n_lags = max(self.order + 2, int(round(min(FIR_S, min(e.duration for e in exps) / 4)
                                               / ts)))
        fir = _fir(exps, n_lags)
        entries: list[EntryFit] = []
        self.starts_: dict[str, tuple[int, int]] = {}
        fits = []
        for i in range(2):
            problem = _Output(exps, i, self.order, tau_min)
            fir_theta = np.array([_entry_from_fir(fir[i, j], ts, self.order, problem.lo[0],
                                                  problem.hi[0]) for j in range(2)])
            fit = _best(problem, _starts(fir_theta, self.base.plant, i, self.order, self.seed))
            self.starts_[_OUTPUTS[i]] = (fit.agree, fit.starts)
            pair = _entries(problem, fit)
            _require_settling(problem, fit, pair, i)
            entries.extend(pair)
            fits.append(fit)
        self.entries_ = dict(zip(ENTRY_NAMES, entries))
        self.plant_ = Plant(*(e.tf for e in entries))
        self.experiments_ = tuple(exps)
        self._family(exps, fits, tau_min)
        return self

    def _check(self, experiments: Sequence[Experiment]) -> list[Experiment]:
        exps = list(experiments)
        if not exps:
            raise IdentificationError("no logs to identify from (--logs)")
        periods = {round(e.ts, 9) for e in exps}
        if len(periods) > 1:
            raise IdentificationError("the logs have different sampling periods ("
                                      + ", ".join(f"{e.source} {e.ts:g} s" for e in exps)
                                      + "); identify them separately")
        ts = exps[0].ts
        if self.ts_from_logs:  # the period as written (the median step carries rounding)
            self.base = replace(self.base, ts=float(f"{ts:.9g}"))
        elif not math.isclose(ts, self.base.ts, rel_tol=UNIFORM_RTOL):
            raise IdentificationError(
                f"{exps[0].source}: sampled every {ts:g} s, but {self.base.source} has "
                f"[sampling] ts = {self.base.ts:g} s: the logs and the model belong to "
                "different setups (record at the model's period, or leave out --model to take "
                "ts from the logs)")
        for e in exps:
            check_excitation(e, order=self.order)
        return exps

    def _family(self, exps: Sequence[Experiment], joint: Sequence[_OutputFit],
                tau_min: float) -> None:
        self.per_experiment_: tuple[dict[str, EntryFit], ...] = ()
        self.spread_: FamilySpread | None = None
        self.uncertainty_: Uncertainty | None = None
        if len(exps) < 2:
            return
        per = []
        for e in exps:
            entries: list[EntryFit] = []
            for i in range(2):
                problem = _Output([e], i, self.order, tau_min)
                fit = problem.solve(joint[i].theta)
                entries.extend(_entries(problem, fit))
            per.append(dict(zip(ENTRY_NAMES, entries)))
        self.per_experiment_ = tuple(per)
        self.spread_ = family_spread(self.entries_, per, [e.source for e in exps])
        if max(self.spread_.gain, self.spread_.time_constant) > UNCERTAINTY_MAX:
            s = self.spread_
            raise IdentificationError(
                f"the experiments disagree by +-{100 * max(s.gain, s.time_constant):.0f} % "
                f"({s.worst.get('gain' if s.gain >= s.time_constant else 'time_constant')}); a "
                f"model file's family allows at most +-{100 * UNCERTAINTY_MAX:.0f} %: check the "
                "logs, or identify them separately")
        self.uncertainty_ = Uncertainty(self.spread_.gain, self.spread_.time_constant)

    # ------------------------------------------------------------------ use

    def predict(self, exp: Experiment) -> np.ndarray:
        """The joint model's period-mean (v, w) for a log's inputs, from rest: (n, 2)."""
        return simulate(self.plant_, exp.u, exp.ts)

    def fit_percent(self, experiments: Sequence[Experiment]) -> dict:
        """Fit per output on each log and on all of them together [%]."""
        per = {}
        ys, yh = [], []
        for e in experiments:
            yhat = self.predict(e)
            f = fit_percent(e.y, yhat)
            per[e.source] = {"v": float(f[0]), "w": float(f[1])}
            ys.append(e.y)
            yh.append(yhat)
        pooled = fit_percent(np.vstack(ys), np.vstack(yh)) if ys else np.full(2, np.nan)
        return {"logs": per, "all": {"v": float(pooled[0]), "w": float(pooled[1])}}

    def model_text(self, *, validation: dict | None = None, out: str = "chair.toml") -> str:
        """The model file (see the module docstring); checked by the runtime's loader.

        Raises
        ------
        IdentificationError
            the runtime's loader refuses it (the reason named).
        """
        text = format_model(self, validation=validation)
        try:
            parse_model(text, source=out)
        except ModelError as exc:
            raise IdentificationError(f"the identified model cannot be written: {exc}") \
                from None
        return text


def _significant(e: EntryFit) -> bool:
    """The entry's gain differs from zero by more than SIGNIFICANT_SIGMA standard deviations
    (else its time constants are not identified by the data)."""
    return abs(e.gain) > SIGNIFICANT_SIGMA * e.gain_std


def _require_settling(problem: _Output, fit: _OutputFit, pair: Sequence[EntryFit], i: int
                      ) -> None:
    """Refuse an entry that comes out unstable or integrating: with stable real poles only,
    such a response drives a (significant) entry's time constant to the slow bound."""
    for j in _at_upper(problem, fit):
        if _significant(pair[j]):
            raise IdentificationError(
                f"{ENTRY_NAMES[2 * i + j]} comes out unstable or integrating: a time constant "
                f"reached {problem.tau_max:.3g} s, the length of the longest log (the response "
                f"of {_OUTPUTS[i]} to u{j + 1} does not settle within the experiment); the "
                "model needs a stable response from each input")


# --------------------------------------------------------------------------- the family

def _response_sd(e: EntryFit, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Standard deviations of log|g(jw)| and of the phase of g(jw) [rad] of a fitted entry, to
    first order in the covariance of (K, a_1, ..., a_n): d log g = dK / K - sum_k (jw)^k da_k /
    den(jw)."""
    den = np.asarray(e.den)
    jw = 1j * np.asarray(w, dtype=float)
    powers = jw[:, None] ** np.arange(1, den.size)[None, :]
    dlog = np.column_stack([np.full(w.size, 1.0 / e.gain),
                            -powers / np.polyval(den[::-1], jw)[:, None]])
    var_m = np.einsum("ik,kl,il->i", dlog.real, e.cov, dlog.real)
    var_p = np.einsum("ik,kl,il->i", dlog.imag, e.cov, dlog.imag)
    return np.sqrt(np.maximum(var_m, 0.0)), np.sqrt(np.maximum(var_p, 0.0))


def _lag(taus: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """|1 / prod(1 + j w tau)| and its phase [rad] at the frequencies ``w``."""
    wt = np.outer(w, taus)
    return 1.0 / np.prod(np.sqrt(1.0 + wt * wt), axis=1), -np.sum(np.arctan(wt), axis=1)


def family_band(gain: float, taus: ArrayLike, unc: Uncertainty, w: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The band of K / prod(1 + tau_i s) over an ``[uncertainty]`` family: (lowest, highest
    magnitude, lowest, highest phase [rad]) at ``w`` [rad/s].

    Every gain scaled by (1 +- gain), every time constant by (1 +- time_constant)
    independently: the magnitude falls and the phase lag grows with each time constant, so
    the extremes are at the corners and the band is exact.
    """
    t = np.asarray(taus, dtype=float)
    slow_m, slow_p = _lag(t * (1.0 + unc.time_constant), w)
    fast_m, fast_p = _lag(t * (1.0 - unc.time_constant), w)
    k = abs(gain)
    return k * (1.0 - unc.gain) * slow_m, k * (1.0 + unc.gain) * fast_m, slow_p, fast_p


def _tc_needed(e0: EntryFit, e: EntryFit, w: np.ndarray, z: float) -> float:
    """The smallest time-constant range whose phase band holds ``e``'s phase +- z std."""
    _, ph = _lag(np.asarray(e.taus), w)
    sd = z * _response_sd(e, w)[1]
    t0 = np.asarray(e0.taus)

    def covers(t: float) -> bool:
        lo = _lag(t0 * (1.0 + t), w)[1]
        hi = _lag(t0 * (1.0 - t), w)[1]
        return bool(np.all(ph - sd >= lo - 1e-12) and np.all(ph + sd <= hi + 1e-12))
    if covers(0.0):
        return 0.0
    lo, hi = 0.0, 0.999
    if not covers(hi):
        return math.inf
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if covers(mid) else (mid, hi)
    return hi


def _gain_needed(e0: EntryFit, e: EntryFit, tc: float, w: np.ndarray, z: float) -> float:
    """The smallest gain range whose magnitude band (time constants +- ``tc``) holds ``e``'s
    magnitude times exp(+- z std of log|g|)."""
    if e.gain * e0.gain <= 0.0:
        return math.inf
    m = abs(e.gain) * _lag(np.asarray(e.taus), w)[0]
    sd = z * _response_sd(e, w)[0]
    t0 = np.asarray(e0.taus)
    top = abs(e0.gain) * _lag(t0 * (1.0 - tc), w)[0]
    bottom = abs(e0.gain) * _lag(t0 * (1.0 + tc), w)[0]
    return float(max(np.max(m * np.exp(sd) / top) - 1.0,
                     np.max(1.0 - m * np.exp(-sd) / bottom), 0.0))


#: the frequencies the family must hold the per-experiment fits at [rad/s]: the excited band
BAND_GRID = np.concatenate(([0.0], np.geomspace(0.1, 10.0, 61)))


def family_spread(nominal: dict[str, EntryFit], fits: Sequence[dict[str, EntryFit]],
                  sources: Sequence[str]) -> FamilySpread:
    """The ``[uncertainty]`` ranges whose Bode band holds every per-experiment fit.

    The band (:func:`family_band`) around each nominal entry must hold each fit's magnitude
    and phase over :data:`BAND_GRID`: the time-constant range is the smallest that holds
    every phase (bisection), the gain range then the smallest that holds every magnitude.
    Written with :data:`MARGIN_SIGMA` standard deviations of each fit's response; the spread
    seen is the same without them. Measured on the responses, not on the time constants
    themselves: two nearly equal time constants are ill-conditioned (their sum and product
    are not), while the responses they give are what the family has to hold.
    """
    excluded = tuple(n for n, e in nominal.items() if not _significant(e))
    names = [n for n in nominal if n not in excluded]
    w = BAND_GRID
    worst: dict = {}
    ranges = {}
    for z in (0.0, MARGIN_SIGMA):
        tc = 0.0
        for name, (src, fit) in itertools.product(names, zip(sources, fits)):
            t = _tc_needed(nominal[name], fit[name], w, z)
            if t > tc:
                tc, worst["time_constant"] = t, f"{name} in {src}"
        g = 0.0
        for name, (src, fit) in itertools.product(names, zip(sources, fits)):
            k = _gain_needed(nominal[name], fit[name], tc, w, z)
            if k > g:
                g, worst["gain"] = k, f"{name} in {src}"
        ranges[z] = (g, tc)
    g, tc = ranges[MARGIN_SIGMA]
    return FamilySpread(gain=_round_up(g), time_constant=_round_up(tc),
                        gain_seen=ranges[0.0][0], time_constant_seen=ranges[0.0][1],
                        excluded=excluded, worst=worst)


def family_covers(nominal: Plant, unc: Uncertainty, plant: Plant, *,
                  w: np.ndarray = BAND_GRID, rtol: float = 1e-9) -> bool:
    """Every entry of ``plant`` lies, in magnitude and phase, within the band of the
    ``[uncertainty]`` family around ``nominal`` (:func:`family_band`; nominal entries with
    real poles, as every identified one) over the frequencies ``w``."""
    for name in ENTRY_NAMES:
        g0, g = getattr(nominal, name), getattr(plant, name)
        if g0.is_zero:
            continue
        lo_m, hi_m, lo_p, hi_p = family_band(g0.dcgain(), time_constants(g0.den_array[::-1]),
                                             unc, w)
        h = g(1j * w) * np.sign(g0.dcgain())
        mag, ph = np.abs(h), np.unwrap(np.angle(h))
        if not (np.all(mag >= lo_m * (1 - rtol)) and np.all(mag <= hi_m * (1 + rtol))
                and np.all(ph >= lo_p - rtol) and np.all(ph <= hi_p + rtol)):
            return False
    return True


def _round_up(x: float) -> float:
    """Up to 3 significant digits (never below ``x``)."""
    if not math.isfinite(x) or x <= 0.0:
        return x if math.isfinite(x) else math.inf
    q = 10.0 ** (math.floor(math.log10(x)) - 2)
    return float(f"{math.ceil(x / q - 1e-9) * q:.3g}")  # (the format drops float noise only)


# --------------------------------------------------------------------------- the model file

def _num(x: float) -> str:
    return repr(float(x))


def _tf_line(name: str, e: EntryFit) -> str:
    den = ", ".join(_num(x) for x in e.den[::-1])
    return f"{name} = {{ num = [{_num(e.gain)}], den = [{den}] }}"


def _std_line(name: str, e: EntryFit) -> str:
    taus = ", ".join(f"{t:.4g}" for t in e.time_constants)
    den = ", ".join(f"{x:.6g} +- {s:.2g}" for x, s in zip(e.den[::-1], e.den_std[::-1]))
    note = "  (fastest time constant held at the bound)" if e.at_bound else ""
    if not _significant(e):
        note += "  (gain not significantly non-zero: its time constants are not identified)"
    return (f"#   {name}: K = {e.gain:.6g} +- {e.gain_std:.2g}; den = [{den}]; time constants "
            f"{taus} s{note}")


def _section(name: str, items: dict) -> list[str]:
    lines = [f"[{name}]"]
    for k, v in items.items():
        if isinstance(v, tuple):
            lines.append(f"{k} = [{', '.join(_num(x) for x in v)}]")
        elif isinstance(v, int) and not isinstance(v, bool):
            lines.append(f"{k} = {v}")
        else:
            lines.append(f"{k} = {_num(v)}")
    return lines


def format_model(ident: ChairIdentifier, *, validation: dict | None = None) -> str:
    """The model file of an identification (comments: data, standard deviations, fits)."""
    base = ident.base
    lines = ["# The chair's 2x2 drive model, identified by chairpilot identify: output-error "
             "least squares",
             f"# on the exact ZOH period-mean simulation, {ident.order} poles and no finite "
             "zeros per entry.",
             "# estimation logs:"]
    lines += [f"#   {e.source} ({e.duration:.1f} s, sha256 {e.sha256[:16]})"
              for e in ident.experiments_]
    lines.append("# standard deviations of this fit (from its residuals; the family below is "
                 "the spread across experiments):")
    lines += [_std_line(n, e) for n, e in ident.entries_.items()]
    if validation is not None:
        a = validation["all"]
        lines.append(f"# fit on the {validation.get('kind', 'validation')} logs: v "
                     f"{a['v']:.1f} %, w {a['w']:.1f} %")
    lines += ["", "[plant]"] + [_tf_line(n, e) for n, e in ident.entries_.items()]
    if ident.spread_ is not None:
        s = ident.spread_
        lines += ["", f"# the spread of the {len(ident.experiments_)} per-experiment fits: "
                  f"gain +-{100 * s.gain_seen:.2f} %, time constants "
                  f"+-{100 * s.time_constant_seen:.2f} % (written with "
                  f"{MARGIN_SIGMA:g} std of each fit)"]
        if s.excluded:
            lines.append(f"# left out of the spread (gain not significantly non-zero): "
                         f"{', '.join(s.excluded)}")
        lines += _section("uncertainty", {"gain": s.gain, "time_constant": s.time_constant})
    else:
        lines += ["", "# one experiment: no family identified (the default family applies)"]
    g, lim = base.geometry, base.limits
    lines += [""] + _section("sampling", {"ts": base.ts})
    lines += [""] + _section("geometry", {"d_right": g.d_right, "d_left": g.d_left,
                                          "wheelbase": g.wheelbase,
                                          "ticks_per_rev": int(g.ticks_per_rev),
                                          "counter_bits": int(g.counter_bits)})
    if base.source != "paper.toml" and "tracker" not in base.defaults_used:
        # the base's own tracker gains; the default model's are the paper's, which a design
        # given them would use as they are (tracker_choice) instead of choosing its own
        tr = base.tracker
        lines += [""] + _section("tracker", {"kx": tr.kx, "ky": tr.ky, "ktheta": tr.ktheta})
    lines += [""] + _section("limits", {
        "v_max": lim.v_max, "w_max": lim.w_max, "a_max": lim.a_max,
        "alpha_max": lim.alpha_max, "jerk_max": lim.jerk_max,
        "angular_jerk_max": lim.angular_jerk_max, "wheel_speed_max": lim.wheel_speed_max,
        "u_max": tuple(lim.u_max)})
    fp = base.footprint
    lines += [""] + _section("footprint", {"width": fp.width, "length": fp.length,
                                           "axle_from_rear": fp.axle_from_rear})
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- the summary

def format_summary(ident: ChairIdentifier, fits: dict | None = None) -> str:
    """The identification as a few lines of text: the fit table, the fits, the family, the
    starts."""
    lines = [f"{'entry':<6}{'K':>22}{'den (a_n .. a_1, 1)':>44}{'time constants [s]':>24}"]
    for name, e in ident.entries_.items():
        den = ", ".join(f"{x:.4g}±{s:.1g}" for x, s in zip(e.den[:0:-1], e.den_std[:0:-1]))
        taus = ", ".join(f"{t:.4g}" for t in e.time_constants)
        mark = " (held at the fastest bound)" if e.at_bound else ""
        lines.append(f"{name:<6}{f'{e.gain:.5g} ± {e.gain_std:.2g}':>22}{den + ', 1':>44}"
                     f"{taus:>24}{mark}")
    if fits is not None:
        per = "; ".join(f"{Path(src).name} v {f['v']:.1f} %, w {f['w']:.1f} %"
                        for src, f in fits["logs"].items())
        a = fits["all"]
        lines.append(f"fit on the {fits.get('kind', 'validation')} logs: v {a['v']:.1f} %, "
                     f"w {a['w']:.1f} % ({per})")
    s = ident.spread_
    if s is not None:
        lines.append(f"family: gain ±{100 * s.gain:.2f} %, time constants "
                     f"±{100 * s.time_constant:.2f} % (the {len(ident.experiments_)} "
                     f"per-experiment fits spread ±{100 * s.gain_seen:.2f} %, "
                     f"±{100 * s.time_constant_seen:.2f} %)"
                     + (f"; left out: {', '.join(s.excluded)}" if s.excluded else ""))
    else:
        lines.append("family: one experiment, none identified (the default family applies)")
    starts = ", ".join(f"{k} {a}/{n}" for k, (a, n) in ident.starts_.items())
    lines.append(f"starts that reached the best fit: {starts}")
    return "\n".join(lines)
