"""Odometry calibration from ordinary driving: wheel ticks against a ground truth of the pose.

With the pose observed at some instants (motion capture, a laser tracker, marks on the floor) the
geometry (D_r, D_l, b) can be fitted from any trajectory, not only from a square: the ground truth
fixes the scale, so the mean diameter is a fitted parameter too.

Log files
---------
CSV with the header ``t,ticks_left,ticks_right,x_gt,y_gt,theta_gt`` [s, counts, counts, m, m,
rad]; other columns are ignored. ``t`` increases strictly; the tick columns are raw counter
values (integers; they wrap per the model file's ``counter_bits`` and are differenced modulo
2**counter_bits); a ground-truth cell may be empty where nothing was observed (a row holds a
ground-truth pose when all three cells are filled, or none). ``theta_gt`` may be continuous or
wrapped to (-pi, pi]. A log of the simulated chair (``chairpilot simulate --log``) names its true
pose ``x_true, y_true, theta_true``: :data:`COLUMN_ALIASES` maps those names onto the ground-truth
columns (a column with the name above takes precedence). Ticks per revolution (which may be
fractional: a gear ratio of 43.7 gives 2796.8 counts per wheel turn) and the counter width come
from the model file's ``[geometry]`` (:func:`load_log_model`).

Segments
--------
Each log is cut into consecutive segments of ``segment`` seconds (:func:`segment_rows`): the first
starts at the first row with ground truth, each ends at the first row with ground truth at least
``segment`` seconds after its start, and the next starts there. A segment whose end lies beyond
1.5 ``segment`` (a gap in the ground truth) is dropped and the next starts after the gap; the tail
shorter than ``segment`` is not used. Every segment is re-anchored at the ground-truth pose of its
start; the odometry (exact constant-curvature arcs, as :func:`chairpilot.runtime.odometry.pose_update`)
integrates its tick increments with a candidate geometry, and the residual is the predicted end
minus the ground truth at its end: the position (``residual="position"``, the default) or the
whole pose (``residual="pose"``, the heading difference wrapped to (-pi, pi]).

The fit
-------
The end pose error of segment s is modelled as Gaussian with covariance

    Sigma_s = sigma_p^2 diag(2, 2, 0) + sigma_th^2 (a_s a_s^T + e_3 e_3^T) + kappa^2 S_s

* ground-truth noise (sigma_p [m] per coordinate, sigma_th [rad]) at both ends; the start
  heading error swings the predicted end by the lever arm a_s = (-dy_s, dx_s, 1) (dx_s, dy_s: the
  segment's displacement);
* wheel slip and floor: each wheel's rolled distance has a random error of variance
  kappa^2 |s| per step (s: the distance that wheel rolled [m]; kappa [sqrt m]), carried to the
  segment end by the odometry's first-order error propagation (S_s).

The residual's covariance is the block of Sigma_s of the components compared. The geometry
minimises sum_s rho(d_s), with the Mahalanobis distance d_s^2 = r_s^T Sigma_s^-1 r_s and a robust
loss rho (Huber by default, scale ``loss_scale``), by iteratively reweighted Gauss-Newton steps on
the analytic Jacobian; a segment whose d_s exceeds the scale gets the weight psi(d_s)/d_s < 1
and is reported as down-weighted. The loss acts on whole segments (a per-component loss, as
``scipy.optimize.least_squares(loss=...)`` offers, would keep the other components of an outlier
segment at full weight). The noise levels are estimated from the residuals by maximum
likelihood (Fisher scoring), each squared distance capped at the loss scale (Huber's proposal 2),
alternated with the geometry (``noise_rounds``). Outlier segments could still inflate the noise
levels until none of them stands out, so the robust fit is an MM-estimate: that fit, then
concentration steps (the same fit on the 75 % of segments closest to the current geometry, until
that set no longer changes), the noise levels' scale set by the median distance over all
segments, and the reweighted Gauss-Newton steps on every segment with those noise levels.
Parameter standard deviations: cov = s^2 (sum_s w_s J_s^T Sigma_s^-1 J_s)^-1 with the reduced
chi-square s^2. Consecutive segments share a ground-truth row; the fit neglects the correlation
that brings (on simulated logs the spread of the fit is checked against the Cramer-Rao bound
that includes it: within 10 % of it).

Why the position is the default: the held-out error measures positions, and a fit to the whole
pose trusts the ground-truth heading at the segment ends as much as its noise level says. On the
optiodom motion-capture recordings the two disagree (fitted to the headings alone, the turn per
tick D/b comes out 0.5 % off the positions' on the December circles and the June squares) and
the pose fit's held-out error is 8 % higher (benchmarks/bench_drive_calibration.py prints
both). On data whose heading is as good as its noise level the pose fit is the efficient one.

:meth:`DriveCalibration.cross_validate` measures what the calibration is worth: each log (or
group of logs) is held out in turn, the geometry fitted on the others, and the end-position error
of the held-out segments compared between the nominal and the calibrated geometry.

Example
-------
>>> import numpy as np
>>> from chairpilot.runtime.model import Geometry
>>> true, nominal = Geometry(0.3497, 0.3503, 0.53), Geometry(0.35, 0.35, 0.55)
>>> log = simulate_drive_log(true, duration=60.0, ts=0.05)   # noise-free, exact ground truth
>>> cal = DriveCalibration(nominal=nominal).fit([log])
>>> [round(v, 4) for v in (cal.geometry_.d_right, cal.geometry_.d_left, cal.geometry_.wheelbase)]
[0.3497, 0.3503, 0.53]
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
import warnings
from dataclasses import dataclass, field, replace
from functools import cached_property
from pathlib import Path
from typing import Any, Iterable, NamedTuple, Sequence

import numpy as np

from chairpilot.runtime.errors import ChairpilotWarning, ModelError
from chairpilot.runtime.model import Geometry, load_model, parse_model
from chairpilot.runtime.numerics import BATCH, sinc, wrap_angle

from chairpilot.design.errors import CalibrationError

__all__ = [
    "LOG_COLUMNS",
    "COLUMN_ALIASES",
    "LOSSES",
    "DriveLog",
    "read_drive_log",
    "parse_drive_log",
    "load_log_model",
    "segment_rows",
    "Segment",
    "segment_end_errors",
    "DriveCalibration",
    "simulate_drive_log",
    "format_report",
]

CALIBRATION_KIND = "chairpilot.calibration"
#: the log's columns [s, counts, counts, m, m, rad]
LOG_COLUMNS = ("t", "ticks_left", "ticks_right", "x_gt", "y_gt", "theta_gt")
#: other names accepted for a column: the simulated chair's log names its true pose so
COLUMN_ALIASES = {"x_gt": "x_true", "y_gt": "y_true", "theta_gt": "theta_true"}
#: robust losses on a segment's Mahalanobis distance d: the weight psi(d)/d at scale c
LOSSES = ("huber", "cauchy", "linear")
#: a segment may stretch to this multiple of the segment length over a gap in the ground truth
MAX_SPAN = 1.5
#: a calibrated value further than this (relative) from the nominal one is refused
MAX_RELATIVE_CHANGE = 0.25
#: the robust fit starts from the geometry that fits this fraction of the segments best
TRIM = 0.75
MAX_CONCENTRATION_STEPS = 5
_GT = slice(3, 6)
_SINC_SERIES = 1e-2  # below this |h| the derivative of sinc uses its series


# --------------------------------------------------------------------------- log files

@dataclass(frozen=True, eq=False)
class DriveLog:
    """One driving log.

    Attributes
    ----------
    source : str
        The file it was read from (used in messages).
    t : ndarray (n,)
        Time [s], strictly increasing.
    ticks_left, ticks_right : ndarray (n,) of int64, or of float
        Raw encoder counter values [counts] (they may wrap); float: counts from wheel angles
        (a ROS 2 bag's joint states in radians, :mod:`chairpilot.design.bags`), which do not wrap.
    pose_gt : ndarray (n, 3)
        Ground-truth pose (x [m], y [m], theta [rad]) of the axle midpoint; NaN rows where
        nothing was observed.
    columns : tuple of (str, str)
        (log column, column of the file) for each column read: where an alias was used.
    """

    source: str
    t: np.ndarray
    ticks_left: np.ndarray
    ticks_right: np.ndarray
    pose_gt: np.ndarray
    columns: tuple[tuple[str, str], ...] = ()

    @property
    def has_gt(self) -> np.ndarray:
        """(n,) True where the row holds a ground-truth pose."""
        return np.isfinite(self.pose_gt).all(axis=1)

    def increments(self, counter_bits: int) -> tuple[np.ndarray, np.ndarray]:
        """Signed modular tick increments (right, left) between consecutive rows, (n-1,) each
        (float counts from wheel angles do not wrap: their plain differences)."""
        if self.ticks_right.dtype.kind == "f" or self.ticks_left.dtype.kind == "f":
            return np.diff(self.ticks_right), np.diff(self.ticks_left)
        m = 1 << int(counter_bits)
        half = m >> 1

        def delta(c: np.ndarray) -> np.ndarray:
            return (np.diff(c) + half) % m - half

        return delta(self.ticks_right), delta(self.ticks_left)


def read_drive_log(path: str | Path) -> DriveLog:
    """Read a driving log (see the module docstring for the format).

    Raises
    ------
    CalibrationError
        one line naming the file, the line and the column, for any malformed content.
    """
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise CalibrationError(f"{p}: log file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read log file ({exc.__class__.__name__})") from None
    return parse_drive_log(text, source=str(p))


def _header_columns(header: list[str], line: int, source: str) -> dict[str, int]:
    """Index of each log column in the header (through :data:`COLUMN_ALIASES`)."""
    expected = ",".join(LOG_COLUMNS)
    idx = {}
    for col in LOG_COLUMNS:
        name = col if col in header else COLUMN_ALIASES.get(col)
        if name is None or name not in header:
            alias = f" (or {COLUMN_ALIASES[col]!r})" if col in COLUMN_ALIASES else ""
            raise CalibrationError(f"{source}: line {line}: missing column {col!r}{alias} "
                                   f"(expected header {expected})")
        if header.count(name) > 1:
            raise CalibrationError(f"{source}: line {line}: duplicate column {name!r}")
        idx[col] = header.index(name)
    return idx


def _bad_cell(source: str, line: int, col: str, raw: str, why: str) -> CalibrationError:
    return CalibrationError(f"{source}: line {line}: column {col!r}: {raw!r} {why}")


def _numbers(cells: list[str], lines: list[int], col: str, source: str, *,
             empty_ok: bool) -> np.ndarray:
    """The cells as floats (NaN where empty, if allowed); non-finite text is refused."""
    arr = np.asarray(cells, dtype=str)
    empty = arr == ""
    if empty.any() and not empty_ok:
        i = int(np.argmax(empty))
        raise _bad_cell(source, lines[i], col, "", "is empty")
    try:
        vals = np.where(empty, "nan", arr).astype(float)
    except ValueError:
        for i, c in enumerate(cells):
            try:
                float(c)
            except ValueError:
                raise _bad_cell(source, lines[i], col, c, "is not a number") from None
        raise
    bad = ~np.isfinite(vals) & ~empty
    if bad.any():
        i = int(np.argmax(bad))
        raise _bad_cell(source, lines[i], col, cells[i],
                        "is not finite" + (" (leave the cell empty where nothing was observed)"
                                           if empty_ok else ""))
    return vals


def _counts(cells: list[str], lines: list[int], col: str, source: str) -> np.ndarray:
    """The cells as integer counter values (an integral float such as ``12.0`` is accepted)."""
    try:
        return np.asarray(cells, dtype=str).astype(np.int64)
    except (ValueError, OverflowError):
        pass
    vals = _numbers(cells, lines, col, source, empty_ok=False)
    bad = (vals != np.round(vals)) | (np.abs(vals) >= 2.0 ** 53)
    if bad.any():
        i = int(np.argmax(bad))
        raise _bad_cell(source, lines[i], col, cells[i], "is not an integer counter value")
    return vals.astype(np.int64)


def parse_drive_log(text: str, *, source: str = "<log>") -> DriveLog:
    """Parse the text of a driving log; see :func:`read_drive_log`."""
    try:
        rows = list(csv.reader(text.splitlines()))
    except csv.Error as exc:
        raise CalibrationError(f"{source}: malformed CSV ({exc})") from None
    numbered = [(i + 1, r) for i, r in enumerate(rows) if "".join(r).strip()]
    if not numbered:
        raise CalibrationError(f"{source}: empty file (expected header {','.join(LOG_COLUMNS)})")
    hline, header = numbered[0]
    idx = _header_columns([h.strip().lower() for h in header], hline, source)
    width = len(header)
    body = numbered[1:]
    for line, row in body:
        if len(row) != width:
            raise CalibrationError(f"{source}: line {line}: {len(row)} fields, expected {width}")
    lines = [line for line, _ in body]
    cols = {c: [row[i].strip() for _, row in body] for c, i in idx.items()}
    if len(lines) < 2:
        raise CalibrationError(f"{source}: {len(lines)} rows after the header (a log needs at "
                               "least 2)")
    t = _numbers(cols["t"], lines, "t", source, empty_ok=False)
    back = np.flatnonzero(np.diff(t) <= 0.0)
    if back.size:
        i = int(back[0]) + 1
        raise _bad_cell(source, lines[i], "t", cols["t"][i],
                        f"is not after the previous row's {cols['t'][i - 1]} (time must increase)")
    ticks = {c: _counts(cols[c], lines, c, source) for c in ("ticks_left", "ticks_right")}
    gt = np.column_stack([_numbers(cols[c], lines, c, source, empty_ok=True)
                          for c in LOG_COLUMNS[_GT]])
    partial = np.isnan(gt).any(axis=1) & ~np.isnan(gt).all(axis=1)
    if partial.any():
        i = int(np.argmax(partial))
        missing = [c for c, v in zip(LOG_COLUMNS[_GT], gt[i]) if np.isnan(v)]
        raise CalibrationError(f"{source}: line {lines[i]}: column {missing[0]!r} is empty but "
                               "the row has other ground-truth values (a pose needs x_gt, y_gt "
                               "and theta_gt, or none)")
    used = tuple((c, header[i].strip()) for c, i in idx.items())
    return DriveLog(source, t, ticks["ticks_left"], ticks["ticks_right"], gt, used)


# --------------------------------------------------------------------------- the model file

def _toml_value(v: Any) -> str:
    """A TOML literal of a value as tomllib returns it (numbers, strings, lists, tables)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return json.dumps(str(v))


def load_log_model(path: str | Path | None) -> Geometry:
    """The nominal geometry and encoder of a model file (``None``: the paper's chair).

    The file is validated by the runtime's loader (:func:`chairpilot.runtime.model.load_model`); a model
    file needs only ``[geometry]``. Unlike the runtime, the calibration from driving accepts a
    fractional ``ticks_per_rev`` (a gear ratio such as 43.7 x 64 counts): such a file is validated
    without that key, and the returned geometry carries the exact value.

    Returns
    -------
    Geometry
        d_right, d_left, wheelbase [m], ticks_per_rev [counts per wheel turn, int or float],
        counter_bits.

    Raises
    ------
    chairpilot.runtime.errors.ModelError
        naming the file and key.
    """
    if path is None:
        return load_model(None).geometry
    p = Path(path)
    try:
        text = p.read_text()
        doc = tomllib.loads(text)
    except (OSError, ValueError):  # unreadable, not UTF-8, not TOML, a too long integer
        return load_model(p, require_plant=False).geometry  # its one-line error
    geo = doc.get("geometry")
    tpr = geo.get("ticks_per_rev") if isinstance(geo, dict) else None
    if not (isinstance(geo, dict) and isinstance(tpr, float) and math.isfinite(tpr)
            and not tpr.is_integer()):
        return load_model(p, require_plant=False).geometry
    if not 1.0 <= tpr <= 1e7:
        raise ModelError(f"{p}: [geometry] ticks_per_rev: {tpr!r} is outside [1, 1e7]")
    rest = dict(doc, geometry={k: v for k, v in geo.items() if k != "ticks_per_rev"})
    text_without = "\n".join(f"{json.dumps(k)} = {_toml_value(v)}" for k, v in rest.items())
    model = parse_model(text_without, source=str(p), require_plant=False)
    # the runtime's Geometry declares a whole ticks_per_rev; this geometry carries the exact
    # fractional one (see above), which the odometry of the calibration accepts
    return replace(model.geometry, ticks_per_rev=tpr)  # type: ignore[arg-type]


def _encoder_text(g: Geometry) -> str:
    return f"{g.ticks_per_rev:g} counts per revolution, {g.counter_bits}-bit counters"


# --------------------------------------------------------------------------- segments

@dataclass(frozen=True)
class Segment:
    """A segment of a log: rows ``start`` .. ``end`` (ground truth at both), times [s]."""

    log: int
    start: int
    end: int
    t_start: float
    t_end: float


def segment_rows(t: np.ndarray, has_gt: np.ndarray, length: float) -> list[tuple[int, int]]:
    """Consecutive segments (start row, end row) of ``length`` seconds; see the module docstring.

    >>> segment_rows(np.arange(0.0, 5.01, 0.5), np.ones(11, bool), 2.0)
    [(0, 4), (4, 8)]
    """
    ok = np.flatnonzero(has_gt)
    t_ok = np.asarray(t, dtype=float)[ok]
    out: list[tuple[int, int]] = []
    pos = 0
    while pos < ok.size:
        q = int(np.searchsorted(t_ok, t_ok[pos] + length * (1.0 - 1e-9), side="left"))
        if q >= ok.size:
            break
        if t_ok[q] - t_ok[pos] <= MAX_SPAN * length:
            out.append((int(ok[pos]), int(ok[q])))
        pos = q
    return out


@dataclass(frozen=True, eq=False)
class _Steps:
    """Segments of a set of logs as flat per-step arrays (internal).

    ``u``, ``w`` (n,): pi * tick increment / ticks_per_rev of the right and left wheel, so that
    a wheel rolls D * u [m]; ``start``, ``length`` (N,): each segment's first step and number of
    steps; ``z0``, ``z1`` (N, 3): ground truth at its start and end.
    """

    u: np.ndarray
    w: np.ndarray
    start: np.ndarray
    length: np.ndarray
    z0: np.ndarray
    z1: np.ndarray
    segments: tuple[Segment, ...]

    @cached_property
    def fixed(self) -> "_FixedSums":
        """What every prediction with these steps shares (made once)."""
        excl_u, excl_w = self.excl(self.u), self.excl(self.w)
        return _FixedSums(self.each(self.z0[:, 2]), self.each(self.z0[:, 0]),
                          self.each(self.z0[:, 1]), excl_u, excl_w, excl_u + 0.5 * self.u,
                          excl_w + 0.5 * self.w, self.total(self.u), self.total(self.w))

    def excl(self, v: np.ndarray) -> np.ndarray:
        """Sum of ``v`` over the earlier steps of the same segment (axis 0)."""
        cs = np.cumsum(v, axis=0)
        ex = cs - v
        return ex - np.repeat(ex[self.start], self.length, axis=0)

    def total(self, v: np.ndarray) -> np.ndarray:
        """Sum of ``v`` over each segment's steps (axis 0)."""
        return np.add.reduceat(v, self.start, axis=0)

    def each(self, v: np.ndarray) -> np.ndarray:
        """A per-segment value for each of its steps."""
        return np.repeat(v, self.length, axis=0)

    def take(self, mask: np.ndarray) -> "_Steps":
        """The segments where ``mask`` is True."""
        keep = np.flatnonzero(mask)
        idx = np.concatenate([np.arange(self.start[k], self.start[k] + self.length[k])
                              for k in keep])
        length = self.length[keep]
        return _Steps(self.u[idx], self.w[idx], _starts(length), length, self.z0[keep],
                      self.z1[keep], tuple(self.segments[k] for k in keep))


class _FixedSums(NamedTuple):
    """What does not depend on the geometry, per step: each segment's start heading and
    position; the sums of the wheels' rolls per unit diameter over the earlier steps, and up to
    the middle of the step (``roll_*``); per segment: their totals."""

    heading0: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    excl_u: np.ndarray
    excl_w: np.ndarray
    roll_u: np.ndarray
    roll_w: np.ndarray
    total_u: np.ndarray
    total_w: np.ndarray


def _starts(length: np.ndarray) -> np.ndarray:
    return np.concatenate([[0], np.cumsum(length)[:-1]]).astype(int)


def _steps(logs: Sequence[DriveLog], encoder: Geometry, length: float) -> _Steps:
    """Every segment of ``logs``; the encoder gives ticks_per_rev and counter_bits."""
    us, ws, z0, z1, segs = [], [], [], [], []
    for li, log in enumerate(logs):
        d_right, d_left = log.increments(encoder.counter_bits)
        for i0, i1 in segment_rows(log.t, log.has_gt, length):
            us.append(d_right[i0:i1])
            ws.append(d_left[i0:i1])
            z0.append(log.pose_gt[i0])
            z1.append(log.pose_gt[i1])
            segs.append(Segment(li, i0, i1, float(log.t[i0]), float(log.t[i1])))
    if not segs:
        empty = np.zeros(0)
        return _Steps(empty, empty, np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)),
                      np.zeros((0, 3)), ())
    k = math.pi / float(encoder.ticks_per_rev)
    length_ = np.array([len(x) for x in us], dtype=int)
    return _Steps(k * np.concatenate(us).astype(float), k * np.concatenate(ws).astype(float),
                  _starts(length_), length_, np.array(z0), np.array(z1), tuple(segs))


# --------------------------------------------------------------------------- the odometry model

def _dsinc(h: np.ndarray) -> np.ndarray:
    """d/dh of sin(h)/h: its series below |h| = ``_SINC_SERIES`` (where the closed form
    cancels), the closed form, with its sine and cosine, only where |h| is above."""
    h2 = h * h
    out = h * (-1.0 / 3.0 + h2 * (1.0 / 30.0 - h2 / 840.0))
    big = np.flatnonzero(np.abs(h) >= _SINC_SERIES)
    hb = h[big]
    out[big] = (hb * np.cos(hb) - np.sin(hb)) / (hb * hb)
    return out


@dataclass(frozen=True, eq=False)
class _Prediction:
    """End poses (N, 3); with derivatives the Jacobian d end / d (D_r, D_l, b) (N, 3, 3); with
    the noise model its components (3, N, 3, 3): the covariance per unit of each variance."""

    end: np.ndarray
    jac: np.ndarray | None = None
    comps: np.ndarray | None = None

    @property
    def jacobian(self) -> np.ndarray:
        """``jac``, of a prediction made with ``derivatives=True``."""
        if self.jac is None:
            raise ValueError("the prediction was made without derivatives")
        return self.jac

    @property
    def covariances(self) -> np.ndarray:
        """``comps``, of a prediction made with ``noise=True``."""
        if self.comps is None:
            raise ValueError("the prediction was made without the noise model")
        return self.comps


_P_COMP = np.diag([2.0, 2.0, 0.0])  # ground-truth position noise at both ends


class _Arcs(NamedTuple):
    """Every step's arc at one geometry (internal): the wheelbase b [m]; per step the wheels'
    rolls s_r, s_l [m], the advance ds [m] and turn dth [rad], the turn over the segment's
    earlier steps, half the step's turn, its sinc, the chord's direction (cos, sin) and its
    components cx, cy [m]; per segment its turn and end pose (N, 3)."""

    b: float
    s_r: np.ndarray
    s_l: np.ndarray
    ds: np.ndarray
    dth: np.ndarray
    excl_dth: np.ndarray
    half: np.ndarray
    sc: np.ndarray
    ca: np.ndarray
    sa: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    turn: np.ndarray
    end: np.ndarray


def _arcs(p: np.ndarray, st: _Steps) -> _Arcs:
    """Integrate every segment from its ground-truth start with geometry p = (D_r, D_l, b).

    The sums over a segment's earlier steps are linear in the geometry: they come from the
    steps' own sums (:attr:`_Steps.fixed`), made once."""
    d_r, d_l, b = (float(v) for v in p)
    fx = st.fixed
    s_r, s_l = d_r * st.u, d_l * st.w
    ds, dth = 0.5 * (s_r + s_l), (s_r - s_l) / b
    excl_dth = (d_r * fx.excl_u - d_l * fx.excl_w) / b
    half = 0.5 * dth
    sc = sinc(half, BATCH)
    c = ds * sc
    a = fx.heading0 + excl_dth + half
    ca, sa = np.cos(a), np.sin(a)
    cx, cy = c * ca, c * sa
    turn = st.total(dth)
    end = st.z0 + np.column_stack([st.total(cx), st.total(cy), turn])
    return _Arcs(b, s_r, s_l, ds, dth, excl_dth, half, sc, ca, sa, cx, cy, turn, end)


def _jacobian(arc: _Arcs, st: _Steps) -> np.ndarray:
    """d end / d (D_r, D_l, b) of every segment (N, 3, 3)."""
    fx, b = st.fixed, arc.b
    # d/d(D_r, D_l, b) of each step's chord c, direction a and turn dth, one column each
    k = 0.5 * arc.ds * _dsinc(arc.half) / b
    hs = 0.5 * arc.sc
    d_c = (st.u * (hs + k), st.w * (hs - k), -k * arc.dth)
    d_a = (fx.roll_u / b, -fx.roll_w / b, -(arc.excl_dth + arc.half) / b)
    jac = np.empty((len(arc.end), 3, 3))
    for j in range(3):
        jac[:, 0, j] = st.total(d_c[j] * arc.ca - arc.cy * d_a[j])
        jac[:, 1, j] = st.total(d_c[j] * arc.sa + arc.cx * d_a[j])
    jac[:, 2, 0], jac[:, 2, 1] = fx.total_u / b, -fx.total_w / b
    jac[:, 2, 2] = -arc.turn / b
    return jac


def _noise_components(arc: _Arcs, st: _Steps) -> np.ndarray:
    """The covariance of every segment's end pose per unit of each noise variance
    (3, N, 3, 3): ground-truth position, ground-truth heading, slip."""
    fx, b, end, ca, sa, cx, cy = st.fixed, arc.b, arc.end, arc.ca, arc.sa, arc.cx, arc.cy
    # ground-truth heading at the start: the lever arm of the whole displacement; at the end
    lever = np.column_stack([-(end[:, 1] - st.z0[:, 1]), end[:, 0] - st.z0[:, 0],
                             np.ones(len(end))])
    t_comp = lever[:, :, None] * lever[:, None, :]
    t_comp[:, 2, 2] += 1.0
    # slip: first-order propagation of each wheel's rolled distance to the segment end
    ex = st.each(end[:, 0]) - (fx.x0 + st.excl(cx) + cx)
    ey = st.each(end[:, 1]) - (fx.y0 + st.excl(cy) + cy)
    g_r = (0.5 * ca - ey / b, 0.5 * sa + ex / b)
    g_l = (0.5 * ca + ey / b, 0.5 * sa - ex / b)
    a_r, a_l = np.abs(arc.s_r), np.abs(arc.s_l)
    s_comp = np.empty((len(end), 3, 3))
    for i in range(2):
        w_r, w_l = a_r * g_r[i], a_l * g_l[i]
        for j in range(i, 2):
            s_comp[:, i, j] = s_comp[:, j, i] = st.total(w_r * g_r[j] + w_l * g_l[j])
        s_comp[:, i, 2] = s_comp[:, 2, i] = st.total(w_r - w_l) / b
    s_comp[:, 2, 2] = st.total(a_r + a_l) / (b * b)
    return np.stack([np.broadcast_to(_P_COMP, t_comp.shape), t_comp, s_comp])


def _predict(p: np.ndarray, st: _Steps, *, derivatives: bool = False,
             noise: bool = False) -> _Prediction:
    """The end pose of every segment with geometry p = (D_r, D_l, b) (:func:`_arcs`); with
    ``derivatives`` its Jacobian, with ``noise`` the noise model's components."""
    arc = _arcs(p, st)
    return _Prediction(arc.end, _jacobian(arc, st) if derivatives else None,
                       _noise_components(arc, st) if noise else None)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


class _Predictor:
    """:func:`_predict` on one set of segments, remembering the last geometry's arcs, Jacobian
    and noise components (internal, one per fit).

    The fit asks for one geometry several times: a Gauss-Newton trial step's end, then its
    Jacobian once the step is taken, then the noise components for the next noise levels and
    the segments' distances. Each is made once for that geometry (the same arrays as
    :func:`_predict`'s, read-only since they are shared)."""

    def __init__(self, st: _Steps) -> None:
        self.st = st
        self._key = b""
        self._arc: _Arcs | None = None
        self._jac: np.ndarray | None = None
        self._comps: np.ndarray | None = None

    def __call__(self, p: np.ndarray, *, derivatives: bool = False,
                 noise: bool = False) -> _Prediction:
        key = np.asarray(p, dtype=float).tobytes()
        if self._arc is None or key != self._key:
            arc = _arcs(p, self.st)
            _read_only(arc.end)
            self._key, self._arc, self._jac, self._comps = key, arc, None, None
        arc = self._arc
        if derivatives and self._jac is None:
            self._jac = _read_only(_jacobian(arc, self.st))
        if noise and self._comps is None:
            self._comps = _read_only(_noise_components(arc, self.st))
        return _Prediction(arc.end, self._jac if derivatives else None,
                           self._comps if noise else None)


def _residual(end: np.ndarray, st: _Steps) -> np.ndarray:
    r = end - st.z1
    r[:, 2] = wrap_angle(r[:, 2], BATCH)
    return r


def _robust_weights(d: np.ndarray, loss: str, c: float) -> np.ndarray:
    if loss == "huber":
        return np.where(d <= c, 1.0, c / np.maximum(d, 1e-300))
    if loss == "cauchy":
        return 1.0 / (1.0 + (d / c) ** 2)
    return np.ones_like(d)


# bounds of the noise log-variances: 1e-7 .. 1 in standard deviation [m, rad, sqrt m]
_LOG_VAR_BOUNDS = (2.0 * math.log(1e-7), 0.0)


def _fit_noise(r: np.ndarray, comps: np.ndarray, u: np.ndarray, q0: np.ndarray,
               *, max_iter: int = 50) -> np.ndarray:
    """Maximum-likelihood log-variances q of the noise model, each segment's squared distance
    weighted by ``u`` (1: Gaussian maximum likelihood).

    ``r`` (N, m) are the observed residual components and ``comps`` (K, N, m, m) the covariance
    per unit of each variance. Minimises sum_s (log det Sigma_s + u_s d_s^2) by Fisher scoring
    in the log-variances (the covariance is linear in the variances), each step halved until the
    objective decreases.
    """
    lo, hi = _LOG_VAR_BOUNDS

    def objective(q: np.ndarray) -> tuple[float, np.ndarray]:
        """The objective at q and the covariances' inverses there (for the step from q)."""
        inv, det = _inverse_and_det(_covariance(np.exp(q), comps))
        if np.any(det <= 0):
            return math.inf, inv
        return float(np.sum(np.log(det) + u * _distance2(r, inv))), inv

    q = np.clip(np.asarray(q0, dtype=float), lo, hi)
    value, inv = objective(q)
    for _ in range(max_iter):
        var = np.exp(q)
        ir = (inv @ r[..., None])[..., 0]
        im = inv[None] @ comps
        quad = np.sum((comps @ ir[None, :, :, None])[..., 0] * ir[None], axis=2) @ u
        grad = var * (np.trace(im, axis1=2, axis2=3).sum(axis=1) - quad)
        flat = im.reshape(len(var), -1)
        fisher = np.outer(var, var) * (flat @ np.swapaxes(im, 2, 3).reshape(len(var), -1).T)
        ridge = 1e-12 * max(float(np.trace(fisher)), 1e-300) * np.eye(len(q))
        step = -np.linalg.lstsq(fisher + ridge, grad, rcond=None)[0]
        for _ in range(30):
            trial = np.clip(q + step, lo, hi)
            v_trial, inv_trial = objective(trial)
            if v_trial <= value:
                break
            step = 0.5 * step
        else:
            break
        moved = float(np.max(np.abs(trial - q)))
        q, value, inv = trial, v_trial, inv_trial
        if moved < 1e-6:
            break
    return q


def _covariance(var: np.ndarray, comps: np.ndarray) -> np.ndarray:
    """Each segment's covariance (N, m, m): the components (K, N, m, m) weighted by the
    variances (K,) (the product ``np.tensordot(var, comps, axes=1)`` makes, without its
    set-up)."""
    k = len(var)
    return np.dot(np.reshape(var, (1, k)), np.reshape(comps, (k, -1))).reshape(comps.shape[1:])


def _cofactor_gathers() -> tuple[np.ndarray, ...]:
    """Flat indices of a 3 x 3 matrix such that the adjugate, row-major, is
    ``s[a] * s[b] - s[c] * s[d]``: entry (i, j) is the cofactor of (j, i)."""
    i, j = (v.ravel() for v in np.meshgrid(np.arange(3), np.arange(3), indexing="ij"))
    n1, n2 = (j + 1) % 3, (j + 2) % 3
    m1, m2 = (i + 1) % 3, (i + 2) % 3
    return 3 * n1 + m1, 3 * n2 + m2, 3 * n1 + m2, 3 * n2 + m1


_ADJ3 = _cofactor_gathers()
_SIGN2 = np.array([[1.0, -1.0], [-1.0, 1.0]])


def _inverse_and_det(sig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverses (N, m, m) and determinants (N,) of 2 x 2 or 3 x 3 matrices from their
    cofactors (at these sizes LAPACK's per-matrix set-up costs more than the arithmetic);
    other sizes by numpy. A singular 2 x 2 or 3 x 3 matrix gives a zero determinant and an
    inverse of infinities or NaN."""
    n, m = len(sig), sig.shape[-1]
    if m == 2:
        det = sig[:, 0, 0] * sig[:, 1, 1] - sig[:, 0, 1] * sig[:, 1, 0]
        adj = np.swapaxes(sig[:, ::-1, ::-1] * _SIGN2, 1, 2)
    elif m == 3:
        s = sig.reshape(n, 9)
        ia, ib, ic, id_ = _ADJ3
        adj = (s[:, ia] * s[:, ib] - s[:, ic] * s[:, id_]).reshape(n, 3, 3)
        det = s[:, 0] * adj[:, 0, 0] + s[:, 1] * adj[:, 1, 0] + s[:, 2] * adj[:, 2, 0]
    else:
        return np.linalg.inv(sig), np.linalg.det(sig)
    with np.errstate(divide="ignore", invalid="ignore"):
        return adj / det[:, None, None], det


def _distance2(r: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """Squared Mahalanobis distances r_s^T Sigma_s^-1 r_s, (N,), from the inverses."""
    return np.maximum(np.einsum("ni,nij,nj->n", r, inv, r), 0.0)


#: median of the chi-square distribution with m degrees of freedom
_CHI2_MEDIAN = {2: 2.0 * math.log(2.0), 3: 2.365973884375338}


def _robust_noise(r: np.ndarray, comps: np.ndarray, c: float) -> np.ndarray:
    """Log-variances robust to outlier segments (Huber's proposal 2 for scale): a segment's
    squared distance counts as min(d^2, c^2) -- weights u = min(1, c^2/d^2), iterated to a fixed
    point from a start that outliers do not distort (:func:`_initial_noise`, rescaled so that
    the median distance is the Gaussian median)."""
    q = _initial_noise(r, comps.shape[0])
    d2 = _distance2(r, _inverse_and_det(_covariance(np.exp(q), comps))[0])
    q = q + math.log(max(float(np.median(d2)), 1e-300) / _CHI2_MEDIAN[r.shape[1]])
    for _ in range(50):
        d2 = _distance2(r, _inverse_and_det(_covariance(np.exp(q), comps))[0])
        u = np.minimum(1.0, c * c / np.maximum(d2, 1e-300))
        q_new = _fit_noise(r, comps, u, q)
        done = float(np.max(np.abs(q_new - q))) < 1e-6
        q = q_new
        if done:
            break
    return q


def _initial_noise(r: np.ndarray, k: int) -> np.ndarray:
    """Log-variances from the median residual size (a start for :func:`_fit_noise`): all of it
    ground-truth position noise, a little of the others."""
    vp = max(float(np.median(r[:, 0] ** 2 + r[:, 1] ** 2)) / 4.0, 1e-14)
    return np.log(np.array([vp, 1e-2 * vp, 1e-2 * vp][:k]))


# --------------------------------------------------------------------------- the fitter

#: what a segment's residual compares with the ground truth at its end
RESIDUALS = {"position": slice(0, 2), "pose": slice(0, 3)}
_NAMES = ("d_right", "d_left", "wheelbase")


def _geometry_tuple(g: Geometry) -> np.ndarray:
    return np.array([g.d_right, g.d_left, g.wheelbase], dtype=float)


def _rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(v)))) if len(v) else 0.0


def segment_end_errors(geometry: Geometry, logs: Sequence[DriveLog], *, segment: float = 10.0,
                       encoder: Geometry | None = None) -> np.ndarray:
    """End-position error [m] of every segment of ``logs`` with ``geometry``'s odometry.

    ``encoder`` gives ticks_per_rev and counter_bits (default: ``geometry``'s own).
    """
    st = _steps(logs, encoder if encoder is not None else geometry, segment)
    if not st.segments:
        return np.zeros(0)
    r = _residual(_predict(_geometry_tuple(geometry), st).end, st)
    return np.hypot(r[:, 0], r[:, 1])


@dataclass(frozen=True)
class _Solution:
    p: np.ndarray
    q: np.ndarray
    weights: np.ndarray
    d: np.ndarray
    residual: np.ndarray
    hessian: np.ndarray
    n_iter: int


@dataclass
class DriveCalibration:
    """Least-squares odometry calibration from driving logs with a ground truth of the pose.

    Parameters
    ----------
    nominal : Geometry
        The nominal geometry (the initial guess and the comparison) and the encoder
        (ticks_per_rev, counter_bits) of the logs.
    segment : float
        Segment length [s].
    residual : {"position", "pose"}
        What each segment's predicted end is compared with: the ground-truth position (the
        default: what the held-out error measures; the ground-truth heading is used for the
        re-anchoring only) or the whole pose (position and heading).
    loss : {"huber", "cauchy", "linear"}
        Robust loss on each segment's Mahalanobis distance.
    loss_scale : float
        Its scale c [-]: a segment farther than c is down-weighted (for Gaussian residuals,
        P(d > 3) is 1.1 % with two components and 2.9 % with three).
    noise_rounds : int
        Rounds of (noise levels, then geometry to convergence).
    max_iter, tol : int, float
        Iteration limit and relative step tolerance of the reweighted Gauss-Newton iteration.
    source : str
        Name used in error messages (the logs).

    Attributes (after :meth:`fit`)
    ------------------------------
    geometry_ : Geometry            the calibrated geometry (the nominal's encoder)
    std_ : dict                     d_right, d_left, wheelbase standard deviations [m]
    covariance_ : ndarray           covariance of (d_right, d_left, wheelbase) [m^2]
    noise_ : dict                   sigma_position_m, sigma_heading_rad, slip_sqrt_m
    segments_ : tuple of Segment    the segments used
    weights_ : ndarray              robust weight of each segment (1: full weight)
    mahalanobis_ : ndarray          d_s of each segment
    errors_, nominal_errors_ : ndarray
                                    end-position error of each segment, calibrated and nominal
    residual_ : dict                rms_m, max_m (end position), rms_heading_rad, n_segments, dof
    down_weighted_ : list of dict   the segments with weight < 1
    n_iter_ : int                   Gauss-Newton iterations
    held_out_ : dict or None        set by :meth:`cross_validate`
    """

    nominal: Geometry = field(default_factory=lambda: Geometry(0.35, 0.35, 0.55))
    segment: float = 10.0
    residual: str = "position"
    loss: str = "huber"
    loss_scale: float = 3.0
    noise_rounds: int = 3
    max_iter: int = 50
    tol: float = 1e-10
    source: str = "logs"

    # ---------------------------------------------------------------- public
    def fit(self, logs: Iterable[DriveLog]) -> "DriveCalibration":
        """Fit the geometry to the segments of ``logs``; returns ``self``."""
        self._check_params()
        logs = tuple(logs)
        if not logs:
            raise CalibrationError(f"{self.source}: no logs")
        st = self._segments(logs)
        for i in sorted(set(range(len(logs))) - {seg.log for seg in st.segments}):
            warnings.warn(f"{logs[i].source}: no segment of {self.segment:g} s with ground "
                          "truth at both ends; the log is not used", ChairpilotWarning,
                          stacklevel=2)
        self.logs_ = logs
        self.held_out_: dict | None = None
        self._finish(st, self._solve(st))
        return self

    def cross_validate(self, logs: Iterable[DriveLog] | None = None, *,
                       groups: Sequence[str] | None = None, max_folds: int = 10) -> dict:
        """Held-out segment error of the nominal and the calibrated geometry.

        Each fold is held out in turn, the geometry fitted on the other folds and the
        end-position error of the held-out segments measured. Folds: the distinct labels of
        ``groups`` (one per log, e.g. the dataset or session of each log); else each log (at
        most ``max_folds`` folds: logs ``i``, ``i + k``, ... form fold ``i``); a single log is
        split into the first and the second half of its segments. Sets and returns
        ``held_out_`` (errors in [m]; ``folds`` lists each fold's logs, errors and geometry).
        """
        logs = tuple(self.logs_ if logs is None else logs)
        st = self._segments(logs)
        log_of = np.array([s.log for s in st.segments])
        if groups is not None:
            if len(groups) != len(logs):
                raise CalibrationError(f"{self.source}: {len(groups)} group labels for "
                                       f"{len(logs)} logs")
            labels = list(dict.fromkeys(groups))
            k = len(labels)
            fold = np.array([labels.index(groups[j]) for j in log_of])
            split = "leave one group of logs out"
        elif len(logs) >= 2:
            k = min(len(logs), int(max_folds))
            fold = log_of % k
            split = "leave one log out" if k == len(logs) else f"{k} folds of logs"
        else:
            k = 2
            fold = (np.arange(len(st.segments)) >= len(st.segments) // 2).astype(int)
            split = "first and second half of the segments"
        nominal = _geometry_tuple(self.nominal)
        err_nom = np.full(len(st.segments), np.nan)
        err_cal = np.full(len(st.segments), np.nan)
        folds = []
        for i in range(k):
            test = fold == i
            if not test.any() or (~test).sum() < 2:
                continue
            sol = replace(self, source=f"{self.source} (fold {i + 1})")._solve(st.take(~test))
            held = st.take(test)
            for target, p in ((err_nom, nominal), (err_cal, sol.p)):
                r = _residual(_predict(p, held).end, held)
                target[test] = np.hypot(r[:, 0], r[:, 1])
            folds.append({**({"group": labels[i]} if groups is not None else {}),
                          "logs": sorted({logs[j].source for j in log_of[test]}),
                          "n_segments": int(test.sum()),
                          "nominal_rms_m": _rms(err_nom[test]),
                          "calibrated_rms_m": _rms(err_cal[test]),
                          **dict(zip(_NAMES, (float(v) for v in sol.p)))})
        done = np.isfinite(err_cal)
        if not done.any():
            raise CalibrationError(f"{self.source}: too few segments to hold any out")
        nom, cal = _rms(err_nom[done]), _rms(err_cal[done])
        self.held_out_ = {"segment_s": float(self.segment), "n_segments": int(done.sum()),
                          "nominal_rms_m": nom, "calibrated_rms_m": cal,
                          "ratio": cal / nom if nom > 0 else None, "split": split,
                          "folds": folds}
        return self.held_out_

    def to_artefact(self, *, provenance: dict | None = None) -> dict:
        """The calibration artefact document (kind ``chairpilot.calibration``), unsealed; write
        it with :func:`chairpilot.runtime.artefact.dump_artefact`."""
        g, s = self.geometry_, self.std_
        doc = {
            "schema_version": 1,
            "kind": CALIBRATION_KIND,
            "provenance": dict(provenance or {}),
            "d_right": {"value": g.d_right, "std": s["d_right"]},
            "d_left": {"value": g.d_left, "std": s["d_left"]},
            "wheelbase": {"value": g.wheelbase, "std": s["wheelbase"]},
            "residual": self.residual_,
            "nominal": self.nominal.to_dict(),
            "method": "least squares over segments of driving logs, each re-anchored at the "
                      f"ground truth at its start and compared in {self.residual} with the "
                      "ground truth at its end (exact-arc odometry, analytic Jacobian, "
                      f"{self.loss} loss on the segments' Mahalanobis distance, noise levels by "
                      "maximum likelihood)",
            "mean_diameter": "fitted",
            "segment_s": float(self.segment),
            "residual_kind": self.residual,
            "loss": {"kind": self.loss, "scale": float(self.loss_scale)},
            "noise": self.noise_,
            "covariance": self.covariance_.tolist(),
            "n_logs": len(self.logs_),
            "n_segments": len(self.segments_),
            "down_weighted": self.down_weighted_,
        }
        if self.held_out_ is not None:
            doc["held_out"] = self.held_out_
        return doc

    # ---------------------------------------------------------------- internals
    def _check_params(self) -> None:
        for name in ("segment", "loss_scale"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise CalibrationError(f"{self.source}: {name} = {v!r} must be a positive "
                                       "finite number")
        if self.loss not in LOSSES:
            raise CalibrationError(f"{self.source}: unknown loss {self.loss!r} (expected one of "
                                   f"{', '.join(LOSSES)})")
        if self.residual not in RESIDUALS:
            raise CalibrationError(f"{self.source}: unknown residual {self.residual!r} "
                                   f"(expected one of {', '.join(RESIDUALS)})")

    def _segments(self, logs: Sequence[DriveLog]) -> _Steps:
        st = _steps(logs, self.nominal, float(self.segment))
        if len(st.segments) < 2:
            span = "; ".join(f"{log.source}: {int(log.has_gt.sum())} rows with ground truth, "
                             f"{log.t[-1] - log.t[0]:.3g} s" for log in logs[:3])
            raise CalibrationError(f"{self.source}: {len(st.segments)} segment(s) of "
                                   f"{self.segment:g} s with ground truth at both ends; at least "
                                   f"2 are needed ({span})")
        if not (np.any(st.u != 0.0) or np.any(st.w != 0.0)):
            raise CalibrationError(f"{self.source}: the wheels never turn in the segments (the "
                                   "tick columns do not change)")
        self._check_turning(st)
        return st

    def _check_turning(self, st: _Steps) -> None:
        """The nominal odometry must turn like the ground truth: the least-squares ratio of the
        segments' heading changes in [0.5, 2] (swapped tick columns give about -1, a reversed
        counter or a wrong encoder scale something else)."""
        odo = _predict(_geometry_tuple(self.nominal), st).end[:, 2] - st.z0[:, 2]
        gt = wrap_angle(st.z1[:, 2] - st.z0[:, 2] - odo, BATCH) + odo
        scale = float(odo @ odo)
        if scale < (math.pi / 2) ** 2:
            return  # too little turning to judge (the fit says whether it identifies)
        ratio = float(gt @ odo) / scale
        if not 0.5 <= ratio <= 2.0:
            raise CalibrationError(
                f"{self.source}: the ground truth turns {ratio:.3g} x as much as the nominal "
                f"odometry (about 1 expected): check the encoder ({_encoder_text(self.nominal)}), "
                "which tick column is which wheel and the sign of each counter")

    def _weights(self, q: np.ndarray, comps: np.ndarray) -> np.ndarray:
        """Inverse covariance of each segment's observed components, (N, 3, 3), zero elsewhere."""
        obs = RESIDUALS[self.residual]
        sig = _covariance(np.exp(q), comps[:, :, obs, obs])
        out = np.zeros(comps.shape[1:])
        out[:, obs, obs] = np.linalg.inv(sig)
        return out

    def _solve(self, st: _Steps) -> _Solution:
        """The fit. With the linear loss: the Gaussian M-estimate (:meth:`_m_estimate`) from the
        nominal geometry. With a robust loss, an MM-estimate: the M-estimate from the nominal
        geometry; concentration steps (refit on the ``TRIM`` fraction of segments closest to the
        current fit, until that set is stable), which outlier segments cannot pull; the noise
        levels' scale set by the median distance over all segments; then reweighted Gauss-Newton
        steps on every segment with those noise levels fixed."""
        n = len(st.segments)
        model = _Predictor(st)
        p, q, n_iter = self._m_estimate(model, _geometry_tuple(self.nominal), np.ones(n, bool))
        if self.loss != "linear":
            h = max(2, int(math.ceil(TRIM * n)))
            keep = np.ones(n, bool)
            for _ in range(MAX_CONCENTRATION_STEPS):
                closest = np.zeros(n, bool)
                closest[np.argsort(self._distances(p, q, model), kind="stable")[:h]] = True
                if np.array_equal(closest, keep):
                    break
                keep = closest
                p, q, k = self._m_estimate(model, p, keep, rounds=1)
                n_iter += k
            d2 = self._distances(p, q, model) ** 2
            obs = RESIDUALS[self.residual]
            q = q + math.log(max(float(np.median(d2)), 1e-300) / _CHI2_MEDIAN[obs.stop])
            p, k = self._irls(model, p, q, np.ones(n, bool))
            n_iter += k
        pred = model(p, derivatives=True, noise=True)
        r = _residual(pred.end, st)
        wmat = self._weights(q, pred.covariances)
        d = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", r, wmat, r), 0.0))
        w = _robust_weights(d, self.loss, float(self.loss_scale))
        hess = np.einsum("nki,nkl,nlj->ij", pred.jacobian, w[:, None, None] * wmat, pred.jacobian)
        self._check_solution(p, hess)
        return _Solution(p, q, w, d, r, hess, n_iter)

    def _distances(self, p: np.ndarray, q: np.ndarray, model: _Predictor) -> np.ndarray:
        """Mahalanobis distance of every segment at geometry p and noise levels q."""
        pred = model(p, noise=True)
        r = _residual(pred.end, model.st)
        return np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", r, self._weights(q, pred.covariances),
                                            r), 0.0))

    def _m_estimate(self, model: _Predictor, p: np.ndarray, keep: np.ndarray, *,
                    rounds: int | None = None) -> tuple[np.ndarray, np.ndarray, int]:
        """``rounds`` (default ``noise_rounds``) rounds of: the noise levels (robust maximum
        likelihood, Gaussian for the linear loss), then :meth:`_irls`; over the segments where
        ``keep`` is True."""
        obs = RESIDUALS[self.residual]
        q = None
        n_iter = 0
        for _ in range(max(1, int(self.noise_rounds if rounds is None else rounds))):
            pred = model(p, noise=True)
            r = _residual(pred.end, model.st)[keep][:, obs]
            comps = pred.covariances[:, keep][:, :, obs, obs]
            if self.loss == "linear":
                q = _fit_noise(r, comps, np.ones(len(r)),
                               _initial_noise(r, len(comps)) if q is None else q)
            else:
                q = _robust_noise(r, comps, float(self.loss_scale))
            p, k = self._irls(model, p, q, keep)
            n_iter += k
        assert q is not None
        return p, q, n_iter

    def _irls(self, model: _Predictor, p: np.ndarray, q: np.ndarray, keep: np.ndarray
              ) -> tuple[np.ndarray, int]:
        """Reweighted Gauss-Newton steps of the geometry for fixed noise levels q (the segment
        covariances taken at the start) until the step is below ``tol``."""
        st = model.st
        pred = model(p, derivatives=True, noise=True)
        r = _residual(pred.end, st)
        wmat = self._weights(q, pred.covariances) * keep[:, None, None]
        k = 0
        for k in range(1, self.max_iter + 1):
            d = np.sqrt(np.maximum(np.einsum("ni,nij,nj->n", r, wmat, r), 0.0))
            w = _robust_weights(d, self.loss, float(self.loss_scale))
            step = self._gauss_newton_step(p, model, pred.jacobian, r, w[:, None, None] * wmat)
            p = p + step
            pred = model(p, derivatives=True)
            r = _residual(pred.end, st)
            if np.all(np.abs(step) <= self.tol * np.abs(p)):
                break
        return p, k

    def _gauss_newton_step(self, p: np.ndarray, model: _Predictor, jac: np.ndarray, r: np.ndarray,
                           wsig: np.ndarray) -> np.ndarray:
        """A Gauss-Newton step for fixed weights and covariances, halved until the weighted
        cost does not increase (zero when no step does)."""
        hess = np.einsum("nki,nkl,nlj->ij", jac, wsig, jac)
        grad = np.einsum("nki,nkl,nl->i", jac, wsig, r)
        scale = np.sqrt(np.maximum(np.diag(hess), 1e-300))
        try:
            step = -np.linalg.solve(hess / np.outer(scale, scale), grad / scale) / scale
        except np.linalg.LinAlgError:
            raise self._not_identifiable() from None
        cost = float(np.einsum("ni,nij,nj->", r, wsig, r))
        for _ in range(30):
            trial = p + step
            if trial.min() > 0.0:
                rt = _residual(model(trial).end, model.st)
                if float(np.einsum("ni,nij,nj->", rt, wsig, rt)) <= cost * (1.0 + 1e-12):
                    return step
            step = 0.5 * step
        return np.zeros(3)

    def _not_identifiable(self) -> CalibrationError:
        return CalibrationError(f"{self.source}: the geometry is not identifiable from these "
                                "segments (they need both driving and turning)")

    def _check_solution(self, p: np.ndarray, hess: np.ndarray) -> None:
        scale = np.sqrt(np.maximum(np.diag(hess), 1e-300))
        if not np.all(np.isfinite(hess)) or np.linalg.cond(hess / np.outer(scale, scale)) > 1e12:
            raise self._not_identifiable()
        nominal = _geometry_tuple(self.nominal)
        rel = np.abs(p / nominal - 1.0)
        if not np.all(np.isfinite(p)) or rel.max() > MAX_RELATIVE_CHANGE:
            i = int(np.nanargmax(rel)) if np.any(np.isfinite(rel)) else 0
            raise CalibrationError(
                f"{self.source}: implausible fit: {_NAMES[i]} = {p[i]:.6g} m is more than "
                f"{100 * MAX_RELATIVE_CHANGE:.0f} % from the nominal {nominal[i]:.6g} m; check "
                f"the encoder ({_encoder_text(self.nominal)}) and which tick column is which "
                "wheel")

    def _finish(self, st: _Steps, sol: _Solution) -> None:
        p, nom = sol.p, self.nominal
        self.geometry_ = Geometry(float(p[0]), float(p[1]), float(p[2]), nom.ticks_per_rev,
                                  nom.counter_bits)
        n_obs = RESIDUALS[self.residual].stop
        w, d = sol.weights, sol.d
        dof = max(int(round(n_obs * float(w.sum()))) - 3, 1)
        s2 = float(np.sum(w * d * d)) / dof
        self.covariance_ = s2 * np.linalg.inv(sol.hessian)
        sd = np.sqrt(np.maximum(np.diag(self.covariance_), 0.0))
        self.std_ = dict(zip(_NAMES, (float(v) for v in sd)))
        self.noise_ = dict(zip(("sigma_position_m", "sigma_heading_rad", "slip_sqrt_m"),
                               (float(v) for v in np.sqrt(np.exp(sol.q)))))
        self.segments_ = st.segments
        self.weights_, self.mahalanobis_, self.n_iter_ = w, d, sol.n_iter
        r = sol.residual
        self.errors_ = np.hypot(r[:, 0], r[:, 1])
        rn = _residual(_predict(_geometry_tuple(nom), st).end, st)
        self.nominal_errors_ = np.hypot(rn[:, 0], rn[:, 1])
        self.residual_ = dict(rms_m=_rms(self.errors_), max_m=float(self.errors_.max()),
                              rms_heading_rad=_rms(r[:, 2]), n_segments=len(st.segments),
                              dof=dof, reduced_chi2=s2, nominal_rms_m=_rms(self.nominal_errors_))
        self.down_weighted_: list[dict[str, Any]] = [
            {"log": self.logs_[s.log].source, "segment": i, "t_start": s.t_start,
             "t_end": s.t_end, "weight": float(w[i]), "mahalanobis": float(d[i]),
             "position_error_m": float(self.errors_[i])}
            for i, s in enumerate(st.segments) if w[i] < 1.0]


# --------------------------------------------------------------------------- simulated logs

def simulate_drive_log(true: Geometry, *, duration: float = 60.0, ts: float = 0.05,
                       speed: float = 0.3, turn: float = 0.6, seed: int | None = None,
                       slip: float = 0.0, gt_position: float = 0.0, gt_heading: float = 0.0,
                       source: str = "<simulated>") -> DriveLog:
    """A driving log of a kinematic chair of geometry ``true`` (for checks and examples).

    The chair drives a smooth figure (speed ``speed`` [m/s] +- 50 %, turn rate up to
    ``turn`` [rad/s] in both directions, a few on-the-spot turns); its encoders count
    ``floor`` of the wheel angle (wrapping per ``true.counter_bits``). Noise (seeded by
    ``seed``): each wheel's rolled distance per step has a random error of variance
    ``slip**2 * |s|`` [sqrt m] that the encoder sees but the body does not, and the ground
    truth has white noise of ``gt_position`` [m] per coordinate and ``gt_heading`` [rad].
    """
    rng = np.random.default_rng(seed)
    n = int(round(duration / ts))
    t = ts * np.arange(n + 1)
    tm = t[:-1] + 0.5 * ts
    v = speed * (1.0 + 0.5 * np.sin(2 * np.pi * tm / 23.0)) * (np.sin(2 * np.pi * tm / 41.0)
                                                                > -0.8)
    w = turn * np.sin(2 * np.pi * tm / 17.0) * np.cos(2 * np.pi * tm / 53.0)
    ds, dth = v * ts, w * ts
    s_r, s_l = ds + 0.5 * true.wheelbase * dth, ds - 0.5 * true.wheelbase * dth
    rolled_r = s_r + slip * np.sqrt(np.abs(s_r)) * rng.standard_normal(n)
    rolled_l = s_l + slip * np.sqrt(np.abs(s_l)) * rng.standard_normal(n)
    cpr = true.ticks_per_rev / (2.0 * math.pi)
    phase = rng.random(2)
    m = 1 << true.counter_bits
    ticks = [(np.floor(np.concatenate([[0.0], np.cumsum(2.0 * s / d)]) * cpr + ph)
              .astype(np.int64)) % m
             for s, d, ph in ((rolled_r, true.d_right, phase[0]),
                              (rolled_l, true.d_left, phase[1]))]
    half = 0.5 * dth
    th = np.concatenate([[0.0], np.cumsum(dth)])
    a = th[:-1] + half
    c = ds * sinc(half, BATCH)
    pose = np.column_stack([np.concatenate([[0.0], np.cumsum(c * np.cos(a))]),
                            np.concatenate([[0.0], np.cumsum(c * np.sin(a))]), th])
    pose = pose + rng.standard_normal(pose.shape) * np.array([gt_position, gt_position,
                                                             gt_heading])
    return DriveLog(source, t, ticks[1], ticks[0], pose)


# --------------------------------------------------------------------------- the command

def format_report(cal: DriveCalibration, *, max_listed: int = 8) -> str:
    """The fit, the noise levels, the held-out error and the down-weighted segments as text."""
    g, s, nom = cal.geometry_, cal.std_, cal.nominal
    lines = [f"{'parameter':<14}{'nominal':>12}{'calibrated':>14}{'± std':>12}"]
    for key_, label in (("d_right", "d_right [m]"), ("d_left", "d_left [m]"),
                        ("wheelbase", "wheelbase [m]")):
        lines.append(f"{label:<14}{getattr(nom, key_):>12.6f}{getattr(g, key_):>14.6f}"
                     f"{s[key_]:>12.2e}")
    nz, r = cal.noise_, cal.residual_
    lines.append(f"noise: ground truth {1e3 * nz['sigma_position_m']:.3g} mm, "
                 f"{math.degrees(nz['sigma_heading_rad']):.3g} deg; slip "
                 f"{1e3 * nz['slip_sqrt_m']:.3g} mm/sqrt(m)")
    lines.append(f"fit: end-position rms {1e3 * r['rms_m']:.2f} mm (nominal "
                 f"{1e3 * r['nominal_rms_m']:.2f} mm), max {1e3 * r['max_m']:.2f} mm, heading rms "
                 f"{math.degrees(r['rms_heading_rad']):.3f} deg over {r['n_segments']} segments")
    h = getattr(cal, "held_out_", None)
    if h is not None:
        ratio = f" ({h['ratio']:.2f}x)" if h["ratio"] is not None else ""
        lines.append(f"held-out end-position error ({h['split']}, {h['n_segments']} segments): "
                     f"nominal {1e3 * h['nominal_rms_m']:.2f} mm, calibrated "
                     f"{1e3 * h['calibrated_rms_m']:.2f} mm{ratio}")
    dw = cal.down_weighted_
    lines.append(f"down-weighted segments ({cal.loss} loss, scale {cal.loss_scale:g}): "
                 f"{len(dw)} of {r['n_segments']}")
    for item in sorted(dw, key=lambda q: q["weight"])[:max_listed]:
        lines.append(f"  {item['log']} t {item['t_start']:.2f}-{item['t_end']:.2f} s: weight "
                     f"{item['weight']:.2f} (d = {item['mahalanobis']:.1f}, end error "
                     f"{1e3 * item['position_error_m']:.1f} mm)")
    if len(dw) > max_listed:
        lines.append(f"  ... and {len(dw) - max_listed} more (all in the artefact)")
    return "\n".join(lines)
