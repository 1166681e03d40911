"""Odometry calibration from bidirectional-square runs (UMBmark) as a least-squares fit.

The procedure model
-------------------
The chair drives an L x L square by its *own* odometry, which uses the nominal geometry
G0 = (D_r0, D_l0, b0): four odometry-straight legs and four on-the-spot 90 degree turns, right
turns for ``cw`` and left turns for ``ccw``. During a segment the controller keeps the odometric
wheel distances in a fixed ratio (equal on a leg, opposite on a turn), so the *true* wheel
distances are in a fixed ratio too and each segment is an exact constant-curvature arc of the
true chair G = (D_r, D_l, b). With the wheel-distance factors k_r = D_r/D_r0, k_l = D_l/D_l0::

    leg of odometric length l:   s_r = k_r l,             s_l = k_l l
    turn by odometric angle phi: s_r = k_r phi b0 / 2,    s_l = -k_l phi b0 / 2
    ds = (s_r + s_l)/2,  dth = (s_r - s_l)/b,  chord = ds sinc(dth/2) at heading th + dth/2

Composing the eight arcs gives, in closed form, the true return position (x, y) in the start
frame (x forward, y left) -- :func:`predict_return`. Real controllers stop a little short: when a
run gives the odometry's own end point (x_odo, y_odo), the last leg is shortened to the
odometric along-track end and the small odometric cross-track offset is carried into the true
frame by the true-minus-odometric heading at that point (first order in an offset of a few mm).

The fit
-------
:class:`SquareCalibration` minimises sum_i |predict_return(G; run_i) - (x_i, y_i)|^2 over the
runs (this is the squared mismatch of the return errors relative to the odometry end point).
The mean diameter D = (D_r + D_l)/2 is not observable from closed squares (it scales every
return error by ~1 + dD/D): it stays at the nominal mean unless ``straight=`` -- the measured
true length of an odometry-straight run of L metres -- is supplied, which adds one residual.
Unknowns: D_r = D + delta, D_l = D - delta, b. The residuals and their exact Jacobian are
built with CasADi (algorithmic differentiation of the arc composition, written once for floats
and for CasADi expressions against the runtime's ops namespaces, :mod:`chairpilot.runtime.numerics`); a
damped Gauss-Newton iteration (Levenberg-Marquardt) starts from Borenstein's closed form.
Parameter standard deviations: cov = s^2 (J^T J)^-1 with s^2 = RSS / (m - n).

Borenstein's closed form is computed exactly as printed, on the return errors relative
to the odometry end (to (0, 0) when x_odo, y_odo are absent). With an asymmetric nominal
(iterative re-calibration) the ratio E_d it estimates multiplies the nominal ratio D_r0/D_l0.

Consistency test (SAFETY D2)
----------------------------
To first order x_cw = y_cw and x_ccw = -y_ccw, which is why the x- and y-based closed-form
estimates agree. The test statistic compares them *after* removing what the exact model
explains: with the fitted geometry, d_alpha = (alpha_x - alpha_y)_measured - (alpha_x -
alpha_y)_model and likewise d_beta. Both are linear in the run returns; their standard
deviations follow from the per-coordinate run-to-run scatter s (pooled within-direction scatter
of the returns, floored at ``noise_floor`` [m], which alone is used when there is no
within-direction degree of freedom). z = max(|d_alpha|/sd_alpha, |d_beta|/sd_beta); the data are
refused as inconsistent when z > ``max_z`` (default 8: a gross mismatch, such as runs labelled
with the wrong direction or a wrong square side, not a subtle one).

Outlier test (SAFETY D5)
------------------------
One impossible run (35 m on an 8 m square) would drag the fit and inflate the scatter it is
judged against. Each run's residual is compared with its direction's median residual, against
the others' scatter by a robust measure (1.4826 x the median absolute deviation); a run beyond
``max_outlier_z`` (8) of it is refused, naming its line (:meth:`SquareCalibration._outliers`).

Residual test (SAFETY D5)
-------------------------
A fit whose residual is far beyond the run-to-run scatter is refused too: the lack-of-fit
chi-square of the per-direction mean residuals against the same scatter s (2 degrees of
freedom), at the tail probability of ``max_z`` normal standard deviations (chi2 > 68.6). At the
least-squares optimum it tests what z tests; it also catches a fit that stopped away from the
data. Neither test can see every wrong side (the fit absorbs part of it into the geometry):
runs files written by ``chairpilot bsp`` record the side and the nominal geometry
(:data:`METADATA_COLUMNS`), and :func:`runs_side` / :func:`check_runs_nominal` refuse a
calibration that contradicts them.

Example
-------
>>> from chairpilot.runtime.model import Geometry
>>> nominal = Geometry(0.35, 0.35, 0.55)
>>> truth = Geometry(0.3495, 0.3505, 0.53)
>>> runs = [Run(d, *predict_return(truth, nominal, side=4.0, direction=d)) for d in ("cw", "ccw")]
>>> cal = SquareCalibration(side=4.0, nominal=nominal).fit(runs)
>>> round(cal.geometry_.wheelbase, 6), round(cal.geometry_.d_right, 6)
(0.53, 0.3495)
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from chairpilot.runtime.crosscheck import check_same_geometry
from chairpilot.runtime.errors import MismatchError
from chairpilot.runtime.crosscheck import design_nominal_geometry as _design_nominal
from chairpilot.runtime.model import Geometry
from chairpilot.runtime.numerics import SCALAR, Ops, ops_namespace, sinc

from chairpilot.design.errors import CalibrationError

__all__ = [
    "DIRECTIONS",
    "METADATA_COLUMNS",
    "Run",
    "RunsFile",
    "read_runs",
    "read_runs_file",
    "parse_runs",
    "parse_runs_file",
    "runs_side",
    "check_runs_nominal",
    "design_nominal_geometry",
    "nominal_geometry",
    "calibrated_design",
    "square_segments",
    "predict_return",
    "predict_straight",
    "closed_form",
    "corrected_geometry",
    "SquareCalibration",
]

DIRECTIONS = ("cw", "ccw")
CALIBRATION_KIND = "chairpilot.calibration"
#: optional columns of a runs file that record how the runs were driven: the square side [m]
#: and the nominal geometry the odometry used [m] (one value per file, repeated on every row)
METADATA_COLUMNS = ("side", "d_right_nominal", "d_left_nominal", "wheelbase_nominal")
_NOMINAL_COLUMNS = METADATA_COLUMNS[1:]
_RUN_COLUMNS = ("direction", "x", "y", "x_odo", "y_odo")
#: relative tolerance of "the same" side or nominal geometry (files write them exactly)
MATCH_RTOL = 1e-6
#: the square side when neither --side nor the runs file gives one [m]
DEFAULT_SIDE = 8.0
#: runs a direction needs before one of them can be singled out as an outlier
OUTLIER_MIN_RUNS = 3
#: the others' scatter needs at least this many non-zero deviations (two runs' coordinates)
OUTLIER_MIN_DEVIATIONS = 4
#: the median absolute deviation of a normal law times this is its standard deviation
MAD_TO_SIGMA = 1.4826


# --------------------------------------------------------------------------- data

@dataclass(frozen=True)
class Run:
    """One run: direction, true return position (x, y) [m] in the start frame and, optionally,
    where the odometry believed it ended (x_odo, y_odo) [m]."""

    direction: str
    x: float
    y: float
    x_odo: float = 0.0
    y_odo: float = 0.0
    line: int | None = field(default=None, compare=False)  # its line in the runs file

    @property
    def error(self) -> tuple[float, float]:
        """Return error relative to the odometry end point [m]."""
        return (self.x - self.x_odo, self.y - self.y_odo)


@dataclass(frozen=True)
class RunsFile:
    """The content of a runs file: the runs and, when the file records them, how they were
    driven.

    side : float or None
        square side [m] (column ``side``)
    nominal : (d_right, d_left, wheelbase) or None
        nominal geometry the odometry used [m] (columns ``d_right_nominal, d_left_nominal,
        wheelbase_nominal``)
    """

    runs: tuple[Run, ...]
    side: float | None = None
    nominal: tuple[float, float, float] | None = None
    source: str = "<runs>"


def read_runs(path: str | Path) -> tuple[Run, ...]:
    """Read a runs CSV: header ``direction,x,y`` (+ optional ``x_odo,y_odo`` and the optional
    columns of :data:`METADATA_COLUMNS`), metres.

    Raises
    ------
    CalibrationError
        one line naming the file, row (line number) and column, for any malformed content.
    """
    return read_runs_file(path).runs


def read_runs_file(path: str | Path) -> RunsFile:
    """Read a runs CSV with its side and nominal geometry columns; see :func:`read_runs`."""
    p = Path(path)
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise CalibrationError(f"{p}: runs file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{p}: cannot read runs file ({exc.__class__.__name__})") from None
    return parse_runs_file(text, source=str(p))


def parse_runs(text: str, *, source: str = "<runs>") -> tuple[Run, ...]:
    """Parse the text of a runs CSV; see :func:`read_runs`."""
    return parse_runs_file(text, source=source).runs


def _metadata_value(raw: str, col: str, source: str, line: int) -> float:
    """One value of a side or nominal-geometry column [m]: a plausible positive length."""
    try:
        v = float(raw)
    except ValueError:
        raise CalibrationError(f"{source}: line {line}: column {col!r}: {raw!r} is not a "
                               "number") from None
    hi = 1e3 if col == "side" else 10.0
    if not (math.isfinite(v) and 0.0 < v <= hi):
        raise CalibrationError(f"{source}: line {line}: column {col!r}: {raw!r} m is not a "
                               f"plausible length (expected (0, {hi:g}] m)")
    return v


def _file_constant(values: list[tuple[int, float]], col: str, source: str) -> float | None:
    """The one value of a per-file column (the same on every row), or None without it."""
    if not values:
        return None
    first_line, first = values[0]
    for line, v in values[1:]:
        if not math.isclose(v, first, rel_tol=MATCH_RTOL):
            raise CalibrationError(f"{source}: line {line}: column {col!r}: {v!r} differs from "
                                   f"{first!r} on line {first_line} (one square and one nominal "
                                   "geometry per file)")
    return first


def parse_runs_file(text: str, *, source: str = "<runs>") -> RunsFile:
    """Parse the text of a runs CSV with its metadata columns; see :func:`read_runs`."""
    lines = text.splitlines()
    try:
        rows = list(csv.reader(lines))
    except csv.Error as exc:
        raise CalibrationError(f"{source}: malformed CSV ({exc})") from None
    numbered = [(i + 1, r) for i, r in enumerate(rows) if r and any(c.strip() for c in r)]
    if not numbered:
        raise CalibrationError(f"{source}: empty file (expected header direction,x,y)")
    hline, header = numbered[0]
    header = [h.strip().lower() for h in header]
    for col in ("direction", "x", "y"):
        if col not in header:
            raise CalibrationError(f"{source}: line {hline}: missing column {col!r} "
                                   "(expected header direction,x,y[,x_odo,y_odo])")
    known = set(_RUN_COLUMNS) | set(METADATA_COLUMNS)
    for col in header:
        if col not in known:
            raise CalibrationError(f"{source}: line {hline}: unknown column {col!r} "
                                   "(expected direction,x,y[,x_odo,y_odo][,side]"
                                   "[,d_right_nominal,d_left_nominal,wheelbase_nominal])")
    if len(set(header)) != len(header):
        raise CalibrationError(f"{source}: line {hline}: duplicate column in header")
    has_odo = ("x_odo" in header, "y_odo" in header)
    if has_odo[0] != has_odo[1]:
        missing = "y_odo" if has_odo[0] else "x_odo"
        raise CalibrationError(f"{source}: line {hline}: missing column {missing!r} "
                               "(x_odo and y_odo come together)")
    nominal_given = [c in header for c in _NOMINAL_COLUMNS]
    if any(nominal_given) and not all(nominal_given):
        missing = _NOMINAL_COLUMNS[nominal_given.index(False)]
        raise CalibrationError(f"{source}: line {hline}: missing column {missing!r} "
                               "(d_right_nominal, d_left_nominal and wheelbase_nominal come "
                               "together)")
    idx = {c: header.index(c) for c in header}
    meta: dict[str, list[tuple[int, float]]] = {c: [] for c in METADATA_COLUMNS}
    runs = []
    for line, row in numbered[1:]:
        if len(row) != len(header):
            raise CalibrationError(f"{source}: line {line}: {len(row)} fields, expected "
                                   f"{len(header)} ({','.join(header)})")
        d = row[idx["direction"]].strip().lower()
        if d not in DIRECTIONS:
            raise CalibrationError(f"{source}: line {line}: column 'direction': unknown "
                                   f"direction {row[idx['direction']]!r} (expected cw or ccw)")
        vals = {}
        for col in ("x", "y", "x_odo", "y_odo"):
            if col not in idx:
                continue
            raw = row[idx[col]].strip()
            try:
                v = float(raw)
            except ValueError:
                raise CalibrationError(f"{source}: line {line}: column {col!r}: {raw!r} is not "
                                       "a number") from None
            if not math.isfinite(v):
                raise CalibrationError(f"{source}: line {line}: column {col!r}: {raw!r} is not "
                                       "finite")
            if abs(v) > 1e3:
                raise CalibrationError(f"{source}: line {line}: column {col!r}: {v!r} m is "
                                       "implausible for a return position (|value| > 1000 m)")
            vals[col] = v
        for col in METADATA_COLUMNS:
            if col in idx:
                meta[col].append((line, _metadata_value(row[idx[col]].strip(), col, source,
                                                        line)))
        runs.append(Run(d, **vals, line=line))
    if not runs:
        raise CalibrationError(f"{source}: no runs after the header")
    consts = {c: _file_constant(meta[c], c, source) for c in METADATA_COLUMNS}
    d_right, d_left, wheelbase = (consts[c] for c in _NOMINAL_COLUMNS)
    nominal = None
    if d_right is not None and d_left is not None and wheelbase is not None:  # all or none
        nominal = (float(d_right), float(d_left), float(wheelbase))
    return RunsFile(tuple(runs), consts["side"], nominal, source)


# --------------------------------------------------------------------------- what the runs need

def runs_side(runs_file: RunsFile, side: float | None = None) -> float:
    """The square side [m] of a calibration: ``side`` (the user's) and the file's ``side``
    column must agree; either alone is used; neither gives :data:`DEFAULT_SIDE`.

    Raises
    ------
    CalibrationError
        the two differ (SAFETY D5: a calibration side that does not match the data).
    """
    fs = runs_file.side
    if side is None:
        return DEFAULT_SIDE if fs is None else fs
    if fs is not None and not math.isclose(side, fs, rel_tol=MATCH_RTOL):
        raise CalibrationError(f"{runs_file.source}: column 'side': the runs were driven on a "
                               f"{fs:g} m square, not --side {side:g} m (leave out --side to "
                               "take the file's)")
    return float(side)


def _same_geometry(a: Sequence[float], b: Sequence[float]) -> bool:
    return all(math.isclose(x, y, rel_tol=MATCH_RTOL) for x, y in zip(a, b))


def _dims(g: Geometry) -> tuple[float, float, float]:
    return (g.d_right, g.d_left, g.wheelbase)


def _dims_text(d: Sequence[float]) -> str:
    return f"d_right {d[0]:g}, d_left {d[1]:g}, wheelbase {d[2]:g} m"


def check_runs_nominal(runs_file: RunsFile, nominal: Geometry, *, nominal_source: str) -> None:
    """Refuse runs recorded with another nominal geometry than the one the fit assumes.

    Parameters
    ----------
    runs_file : RunsFile
    nominal : Geometry
        the nominal geometry of the calibration [m].
    nominal_source : str
        where it comes from (a model file or a design artefact), for the message.
    """
    if runs_file.nominal is None or _same_geometry(runs_file.nominal, _dims(nominal)):
        return
    raise CalibrationError(
        f"{runs_file.source}: columns d_right_nominal, d_left_nominal, wheelbase_nominal: the "
        f"runs were driven with the nominal geometry {_dims_text(runs_file.nominal)}, not "
        f"{_dims_text(_dims(nominal))} of {nominal_source}; calibrate with the model or design "
        "the runs were driven with")


def design_nominal_geometry(design) -> Geometry:
    """The nominal geometry of a design artefact (:class:`chairpilot.runtime.artefact.DriveDesign`): its
    ``nominal_geometry`` once a calibration has been written in, else its ``geometry``
    (:func:`chairpilot.runtime.crosscheck.design_nominal_geometry`)."""
    return _design_nominal(design)


def nominal_geometry(model=None, design=None) -> tuple[Geometry, str]:
    """The nominal geometry of a calibration and where it comes from.

    From ``design`` (:func:`design_nominal_geometry`) when given, from ``model``
    (:class:`chairpilot.runtime.model.ChairModel`) otherwise; the paper's model when neither is given.

    Raises
    ------
    CalibrationError
        ``model`` and ``design`` are both given and their nominal geometries differ (the one
        check of :func:`chairpilot.runtime.crosscheck.check_same_geometry`, which ``simulate`` and ``run``
        apply to a calibration artefact too).
    """
    from chairpilot.runtime.model import load_model

    if design is None:
        m = model if model is not None else load_model()
        return m.geometry, m.source
    g = design_nominal_geometry(design)
    if model is not None:
        try:
            check_same_geometry(model.geometry, model.source, g, str(design.source),
                                hint="leave out --model to calibrate the design's chair")
        except MismatchError as exc:
            raise CalibrationError(str(exc)) from None
    return g, design.source


def calibrated_design(design, geometry: Geometry, link):
    """``design`` (:class:`chairpilot.runtime.artefact.DriveDesign`) with the calibrated diameters and
    wheelbase of ``geometry`` [m] (its own encoder kept), its nominal geometry remembered in
    ``nominal_geometry`` and ``link`` (:class:`chairpilot.runtime.artefact.CalibrationLink`) in its
    provenance; unsealed (write it with :func:`chairpilot.runtime.artefact.dump_artefact`)."""
    from dataclasses import replace

    enc = design.geometry
    return replace(design, sha256=None,
                   geometry=Geometry(geometry.d_right, geometry.d_left, geometry.wheelbase,
                                     enc.ticks_per_rev, enc.counter_bits),
                   nominal_geometry=design_nominal_geometry(design),
                   provenance=replace(design.provenance, calibration=link))


def _check_runs(runs: Sequence[Run], source: str) -> tuple[Run, ...]:
    runs = tuple(runs)
    for i, r in enumerate(runs):
        if not isinstance(r, Run):
            raise CalibrationError(f"{source}: run {i}: expected a Run, got {type(r).__name__}")
        if r.direction not in DIRECTIONS:
            raise CalibrationError(f"{source}: run {i}: unknown direction {r.direction!r} "
                                   "(expected cw or ccw)")
        for name in ("x", "y", "x_odo", "y_odo"):
            v = getattr(r, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise CalibrationError(f"{source}: run {i}: {name} = {v!r} is not a finite "
                                       "number")
    for d in DIRECTIONS:
        n = sum(r.direction == d for r in runs)
        if n < 1:
            raise CalibrationError(f"{source}: no {d} run (the bidirectional square needs at "
                                   "least one run in each direction)")
    return runs


# --------------------------------------------------------------------------- procedure model

def square_segments(side: float, direction: str, *, last_leg: float | None = None):
    """The odometric segments of one run: [("leg", l), ("turn", phi), ...] x 4.

    ``phi`` = -pi/2 for ``cw`` (right turns), +pi/2 for ``ccw``; ``last_leg`` shortens the
    fourth leg (default ``side``).
    """
    if direction not in DIRECTIONS:
        raise CalibrationError(f"unknown direction {direction!r} (expected cw or ccw)")
    phi = -0.5 * math.pi if direction == "cw" else 0.5 * math.pi
    legs = [side, side, side, side if last_leg is None else last_leg]
    out = []
    for leg in legs:
        out += [("leg", leg), ("turn", phi)]
    return out


def _casadi_ops() -> Ops:
    """The runtime's ops namespace (:mod:`chairpilot.runtime.numerics`) for CasADi expressions: the same
    formulas (the arc composition, the shared sinc) give exact Jacobians of the residuals."""
    import casadi as ca

    def clip(x, lo, hi):
        return ca.if_else(x < lo, lo, ca.if_else(x > hi, hi, x))

    def identity(x):
        return x

    def undecided(cond) -> bool:
        return True  # a symbolic condition is not known: a guard must keep the general branch

    def never(cond) -> bool:
        return False

    return ops_namespace(
        "casadi", "CasADi expressions (SX or MX), for gradients.",
        real=identity, real_or_zero=identity, abs=ca.fabs, sqrt=ca.sqrt, floor=ca.floor,
        sin=ca.sin, cos=ca.cos, copysign=ca.copysign, remainder=ca.remainder, where=ca.if_else,
        clip=clip, not_=ca.logic_not, any=undecided, all=never)


def _propagate(d_right, d_left, wheelbase, nominal: Geometry, side: float, direction: str,
               x_odo: float, y_odo: float, ops: Ops):
    """True (x, y) at the end of a run; works on floats or CasADi expressions."""
    kr, kl = d_right / nominal.d_right, d_left / nominal.d_left
    b0 = nominal.wheelbase
    phi = -0.5 * math.pi if direction == "cw" else 0.5 * math.pi
    # odometric geometry of the last leg: corner 3 and direction of travel
    psi3 = 3.0 * phi
    ux, uy = math.cos(psi3), math.sin(psi3)
    c3x, c3y = 0.0, (-side if direction == "cw" else side)
    ex, ey = x_odo - c3x, y_odo - c3y
    along = ex * ux + ey * uy
    crossx, crossy = ex - along * ux, ey - along * uy
    x = y = th = 0.0
    for i, (kind, amount) in enumerate(square_segments(side, direction, last_leg=along)):
        if kind == "leg":
            sr, sl = kr * amount, kl * amount
        else:
            sr, sl = kr * amount * b0 / 2.0, -kl * amount * b0 / 2.0
        ds = 0.5 * (sr + sl)
        dth = (sr - sl) / wheelbase
        chord = ds * sinc(0.5 * dth, ops)
        a = th + 0.5 * dth
        x = x + chord * ops.cos(a)
        y = y + chord * ops.sin(a)
        th = th + dth
        if i == 6:  # end of the last leg: carry the odometric cross-track offset
            rot = th - psi3
            c, s = ops.cos(rot), ops.sin(rot)
            x = x + c * crossx - s * crossy
            y = y + s * crossx + c * crossy
    return x, y


def predict_return(true: Geometry, nominal: Geometry, *, side: float, direction: str,
                   x_odo: float = 0.0, y_odo: float = 0.0) -> tuple[float, float]:
    """Where a chair of geometry ``true`` ends [m] when its odometry (``nominal``) drives the
    ``side`` x ``side`` square in ``direction`` and believes it ended at (x_odo, y_odo)."""
    return _propagate(true.d_right, true.d_left, true.wheelbase, nominal, side, direction,
                      x_odo, y_odo, SCALAR)


def _straight_expr(d_right, d_left, wheelbase, nominal: Geometry, side: float, ops: Ops):
    kr, kl = d_right / nominal.d_right, d_left / nominal.d_left
    ds = 0.5 * (kr + kl) * side
    dth = (kr - kl) * side / wheelbase
    return ds * sinc(0.5 * dth, ops)


def predict_straight(true: Geometry, nominal: Geometry, *, side: float) -> float:
    """True chord length [m] of an odometry-straight run of ``side`` metres."""
    return _straight_expr(true.d_right, true.d_left, true.wheelbase, nominal, side, SCALAR)


# --------------------------------------------------------------------------- closed form

def closed_form(runs: Sequence[Run], nominal: Geometry, *, side: float) -> dict:
    """Borenstein & Feng's UMBmark correction (formulas exactly as printed).

    Uses the mean return errors relative to the odometry end. Returns a dict with the means
    ``x_cw, y_cw, x_ccw, y_ccw`` [m], ``alpha, beta, alpha_y, beta_y`` [rad], ``R`` [m], ``Ed``,
    and the corrected ``d_right, d_left, wheelbase`` [m] (mean diameter kept).
    """
    runs = _check_runs(runs, "runs")
    L = float(side)
    m = {}
    for d in DIRECTIONS:
        e = np.array([r.error for r in runs if r.direction == d])
        m[f"x_{d}"], m[f"y_{d}"] = float(e[:, 0].mean()), float(e[:, 1].mean())
    alpha = (m["x_cw"] + m["x_ccw"]) / (-4.0 * L)
    beta = (m["x_cw"] - m["x_ccw"]) / (-4.0 * L)
    alpha_y = (m["y_cw"] - m["y_ccw"]) / (-4.0 * L)
    beta_y = (m["y_cw"] + m["y_ccw"]) / (-4.0 * L)
    out = dict(m, alpha=alpha, beta=beta, alpha_y=alpha_y, beta_y=beta_y)
    out.update(corrected_geometry(alpha, beta, nominal, side=L))
    return out


def corrected_geometry(alpha: float, beta: float, nominal: Geometry, *, side: float) -> dict:
    """Borenstein's correction for given (alpha, beta) [rad]: R, Ed, d_right, d_left, wheelbase."""
    b0 = nominal.wheelbase
    if beta == 0.0:
        R, ed = math.inf, 1.0
    else:
        R = (side / 2.0) / math.sin(beta / 2.0)
        ed = (R + b0 / 2.0) / (R - b0 / 2.0)
    if not (math.isfinite(ed) and ed > 0.0) or not abs(alpha) < 0.5 * math.pi:
        raise CalibrationError(f"closed form: the return errors are too large for the first-"
                               f"order formulas (alpha = {alpha:.4g} rad, beta = {beta:.4g} rad)")
    D = 0.5 * (nominal.d_right + nominal.d_left)
    e_total = ed * nominal.d_right / nominal.d_left  # == ed for a symmetric nominal
    return dict(R=R, Ed=ed,
                wheelbase=b0 * (0.5 * math.pi) / (0.5 * math.pi - alpha),
                d_left=D * 2.0 / (e_total + 1.0),
                d_right=D * 2.0 / (1.0 / e_total + 1.0))


# --------------------------------------------------------------------------- the fitter

@dataclass
class SquareCalibration:
    """Least-squares odometry calibration from bidirectional-square runs.

    Parameters
    ----------
    side : float
        Square side L [m].
    nominal : Geometry
        The geometry the odometry used while driving the runs.
    straight : float, optional
        Measured true length [m] of an odometry-straight run of ``side`` metres; makes the
        mean diameter a fitted parameter. Without it the mean diameter stays at nominal.
    max_z : float
        Refuse the data as inconsistent when the consistency statistic exceeds this.
    max_outlier_z : float
        Refuse a run whose residual is further than this many robust standard deviations
        (1.4826 x the median absolute deviation) from its direction's median.
    noise_floor : float
        Lower bound [m] on the per-coordinate run-to-run scatter used by the consistency test.
    max_iter, tol : int, float
        Gauss-Newton iteration limit and relative step tolerance.
    source : str
        Name used in error messages (the runs file).

    Attributes (after :meth:`fit`)
    ------------------------------
    geometry_ : Geometry            the calibrated geometry
    std_ : dict                     d_right, d_left, wheelbase standard deviations [m]
    residual_ : dict                rms_m, max_m, per_run (dx, dy [m] model - measured), dof
    closed_form_ : dict             Borenstein's values (see :func:`closed_form`)
    covariance_ : ndarray           covariance of (d_right, d_left, wheelbase) [m^2]
    consistency_ : dict             d_alpha, d_beta [rad], their sd, z, scatter_m
    lack_of_fit_ : dict             chi2, dof, limit, scatter_m [m] (without the suspect run),
                                    scatter_all_m, suspect_run of the residual test
    outliers_ : dict                scale_m, max_z, worst (run, line, z) of the
                                    outlier test
    jacobian_ : ndarray             d residuals / d (D, delta, b) at the solution
    n_iter_ : int
    """

    side: float = 8.0
    nominal: Geometry = field(default_factory=lambda: Geometry(0.35, 0.35, 0.55))
    straight: float | None = None
    max_z: float = 8.0
    noise_floor: float = 0.002
    max_outlier_z: float = 8.0
    max_iter: int = 50
    tol: float = 1e-12
    source: str = "runs"

    # ---------------------------------------------------------------- public
    def fit(self, runs: Iterable[Run]) -> "SquareCalibration":
        """Fit the geometry to ``runs`` (at least one per direction); returns ``self``."""
        self._check_params()
        runs = _check_runs(list(runs), self.source)
        self.runs_ = runs
        try:
            cf = closed_form(runs, self.nominal, side=self.side)
        except CalibrationError as exc:
            raise CalibrationError(f"{self.source}: {exc}") from None
        self.closed_form_ = cf
        free_mean = self.straight is not None
        fun, jac = self._build(runs, free_mean)
        D0 = 0.5 * (self.nominal.d_right + self.nominal.d_left)
        p = np.array([D0, 0.5 * (cf["d_right"] - cf["d_left"]), cf["wheelbase"]])
        p, n_iter = self._gauss_newton(fun, jac, p, free_mean)
        r = np.asarray(fun(p)).ravel()
        J = np.asarray(jac(p))
        if not free_mean:
            J = J[:, 1:]
        self.n_iter_ = n_iter
        self.jacobian_ = J
        self._finish(runs, p, r, J, free_mean)
        self._outliers(runs, r)
        self._consistency(runs)
        self._lack_of_fit(runs, r, n_params=J.shape[1], free_mean=free_mean)
        return self

    def predict(self, run: Run, geometry: Geometry | None = None) -> tuple[float, float]:
        """Predicted true return position [m] of ``run`` (default: the fitted geometry)."""
        g = self.geometry_ if geometry is None else geometry
        return predict_return(g, self.nominal, side=self.side, direction=run.direction,
                              x_odo=run.x_odo, y_odo=run.y_odo)

    def to_artefact(self, *, provenance: dict | None = None) -> dict:
        """The calibration artefact document (kind ``chairpilot.calibration``), unsealed;
        write it with :func:`chairpilot.runtime.artefact.dump_artefact`."""
        g, s = self.geometry_, self.std_
        cf = self.closed_form_
        return {
            "schema_version": 1,
            "kind": CALIBRATION_KIND,
            "provenance": dict(provenance or {}),
            "d_right": {"value": g.d_right, "std": s["d_right"]},
            "d_left": {"value": g.d_left, "std": s["d_left"]},
            "wheelbase": {"value": g.wheelbase, "std": s["wheelbase"]},
            "residual": self.residual_,
            "nominal": self.nominal.to_dict(),
            "closed_form": {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                            for k, v in cf.items()},
            "consistency": self.consistency_,
            "lack_of_fit": self.lack_of_fit_,
            "side": self.side,
            "straight": self.straight,
            "mean_diameter": "fitted" if self.straight is not None else "nominal",
            "n_runs": len(self.runs_),
            "n_cw": sum(r.direction == "cw" for r in self.runs_),
            "n_ccw": sum(r.direction == "ccw" for r in self.runs_),
            "method": "least squares over the exact arc-composition model of the procedure "
                      "(CasADi exact Jacobian, Gauss-Newton/Levenberg-Marquardt); initial guess "
                      "Borenstein's closed form",
        }

    # ---------------------------------------------------------------- internals
    def _check_params(self) -> None:
        for name in ("side", "max_z", "noise_floor"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise CalibrationError(f"{self.source}: {name} = {v!r} must be a positive "
                                       "finite number")
        if self.straight is not None:
            v = self.straight
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and 0.5 * self.side < v < 2.0 * self.side):
                raise CalibrationError(f"{self.source}: straight = {v!r} m is implausible for "
                                       f"an odometry-straight run of {self.side} m")

    def _build(self, runs, free_mean: bool):
        import casadi as ca

        ops = _casadi_ops()
        p = ca.SX.sym("p", 3)  # D, delta, b
        dr, dl, b = p[0] + p[1], p[0] - p[1], p[2]
        res = []
        for r in runs:
            x, y = _propagate(dr, dl, b, self.nominal, self.side, r.direction, r.x_odo,
                              r.y_odo, ops)
            res += [x - r.x, y - r.y]
        if free_mean:
            res.append(_straight_expr(dr, dl, b, self.nominal, self.side, ops) - self.straight)
        rv = ca.vertcat(*res)
        fun = ca.Function("residual", [p], [rv])
        jac = ca.Function("jacobian", [p], [ca.jacobian(rv, p)])
        return fun, jac

    def _gauss_newton(self, fun, jac, p, free_mean: bool):
        cols = slice(0, 3) if free_mean else slice(1, 3)
        lam = 0.0
        r = np.asarray(fun(p)).ravel()
        cost = float(r @ r)
        n_iter = 0
        for n_iter in range(1, self.max_iter + 1):
            J = np.asarray(jac(p))[:, cols]
            # Levenberg-Marquardt step, scaled by the column norms
            scale = np.linalg.norm(J, axis=0)
            scale[scale == 0] = 1.0
            Js = J / scale
            A = Js.T @ Js + lam * np.eye(Js.shape[1])
            step_s = -np.linalg.solve(A, Js.T @ r)
            step = np.zeros(3)
            step[cols] = step_s / scale
            p_new = p + step
            if p_new[0] - abs(p_new[1]) <= 0 or p_new[2] <= 0:
                lam = max(10 * lam, 1e-6)
                continue
            r_new = np.asarray(fun(p_new)).ravel()
            cost_new = float(r_new @ r_new)
            if cost_new <= cost or lam == 0.0 and cost_new <= cost * (1 + 1e-12):
                p, r, cost = p_new, r_new, cost_new
                lam = lam / 10 if lam > 1e-9 else 0.0
                if np.all(np.abs(step) <= self.tol * np.maximum(np.abs(p), 1e-3)):
                    break
            else:
                lam = max(10 * lam, 1e-6)
                if lam > 1e8:
                    break
        if not np.all(np.isfinite(p)):
            raise CalibrationError(f"{self.source}: the least-squares fit diverged")
        return p, n_iter

    def _finish(self, runs, p, r, J, free_mean: bool) -> None:
        D, delta, b = (float(v) for v in p)
        self.params_ = p
        nom = self.nominal
        self.geometry_ = Geometry(D + delta, D - delta, b, nom.ticks_per_rev, nom.counter_bits)
        m, n = J.shape
        rss = float(r @ r)
        dof = m - n
        s2 = rss / dof if dof > 0 else 0.0
        try:
            cov_p = s2 * np.linalg.inv(J.T @ J)
        except np.linalg.LinAlgError:
            raise CalibrationError(f"{self.source}: the geometry is not identifiable from "
                                   "these runs (singular Jacobian)") from None
        # map (D, delta, b) or (delta, b) to (d_right, d_left, wheelbase)
        T = (np.array([[1.0, 1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 0.0, 1.0]]) if free_mean
             else np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]))
        cov = T @ cov_p @ T.T
        self.covariance_ = cov
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
        self.std_ = dict(d_right=float(sd[0]), d_left=float(sd[1]), wheelbase=float(sd[2]))
        per_run = []
        for i, run in enumerate(runs):
            dx, dy = float(r[2 * i]), float(r[2 * i + 1])
            per_run.append(dict(direction=run.direction, dx_m=dx, dy_m=dy,
                                norm_m=math.hypot(dx, dy)))
        norms = [q["norm_m"] for q in per_run]
        self.residual_ = dict(rms_m=math.sqrt(sum(v * v for v in norms) / len(norms)),
                              max_m=max(norms), dof=dof, sigma_m=math.sqrt(s2),
                              per_run=per_run)
        if free_mean:
            self.residual_["straight_m"] = float(r[-1])

    def _consistency(self, runs) -> None:
        cf = self.closed_form_
        L = self.side
        model = [Run(r.direction, *self.predict(r), r.x_odo, r.y_odo) for r in runs]
        cm = closed_form(model, self.nominal, side=L)
        d_alpha = (cf["alpha"] - cf["alpha_y"]) - (cm["alpha"] - cm["alpha_y"])
        d_beta = (cf["beta"] - cf["beta_y"]) - (cm["beta"] - cm["beta_y"])
        # pooled within-direction scatter per coordinate
        ss, dof = 0.0, 0
        n = {}
        for d in DIRECTIONS:
            e = np.array([r.error for r in runs if r.direction == d])
            n[d] = len(e)
            ss += float(((e - e.mean(axis=0)) ** 2).sum())
            dof += 2 * (len(e) - 1)
        scatter = math.sqrt(ss / dof) if dof > 0 else 0.0
        s = max(scatter, self.noise_floor)
        # d_alpha = -(mean(x-y)_cw + mean(x+y)_ccw)/(4L) (minus the model's value), likewise
        # d_beta with a minus sign between the two: both have the same variance.
        sd = math.sqrt(2 * s * s / n["cw"] + 2 * s * s / n["ccw"]) / (4.0 * L)
        z = max(abs(d_alpha), abs(d_beta)) / sd
        self.consistency_ = dict(d_alpha=d_alpha, d_beta=d_beta, sd=sd, z=z, scatter_m=scatter,
                                 noise_floor_m=self.noise_floor, max_z=self.max_z)
        if z > self.max_z:
            raise CalibrationError(
                f"{self.source}: inconsistent data: the x- and y-based closed-form estimates "
                f"disagree by d_alpha = {math.degrees(d_alpha):.3f} deg, d_beta = "
                f"{math.degrees(d_beta):.3f} deg beyond what the model explains (z = {z:.1f} > "
                f"{self.max_z:g}; run-to-run scatter {1e3 * scatter:.1f} mm); check the run "
                "directions, the square side, and add x_odo,y_odo if the chair stops short")

    def _outliers(self, runs, r: np.ndarray) -> None:
        """Refuse a run whose residual lies beyond the others' scatter (SAFETY D5).

        Each run's residual is compared with the median residual of its direction; the scale
        is the median absolute deviation of the OTHER runs' deviations (both coordinates,
        every direction with at least :data:`OUTLIER_MIN_RUNS` runs; the exactly zero
        deviation of a direction's median run left out), times 1.4826 (a normal law's
        standard deviation), floored at ``noise_floor``: the run judged cannot inflate it; a
        run is judged when the others give at least :data:`OUTLIER_MIN_DEVIATIONS` deviations.
        A run further than ``max_outlier_z`` of those from its direction's median is refused,
        naming it. Directions with fewer runs cannot single one out (the lack-of-fit test
        still judges them, against a scatter without the suspect run).
        """
        res = np.asarray(r[:2 * len(runs)], float).reshape(-1, 2)
        dev = np.full_like(res, np.nan)
        for d in DIRECTIONS:
            idx = [i for i, q in enumerate(runs) if q.direction == d]
            if len(idx) >= OUTLIER_MIN_RUNS:
                dev[idx] = res[idx] - np.median(res[idx], axis=0)
        judged = np.flatnonzero(np.isfinite(dev[:, 0]))
        self.outliers_: dict[str, Any] = dict(scale_m=None, max_z=self.max_outlier_z,
                                              worst=None)
        self._robust_scale = None
        everyone = np.abs(dev[judged]).ravel()
        everyone = everyone[everyone > 0.0]
        if everyone.size >= OUTLIER_MIN_DEVIATIONS:  # the runs' scatter, robustly
            self._robust_scale = MAD_TO_SIGMA * float(np.median(everyone))
        if judged.size == 0:
            return
        z, scales = np.zeros(len(runs)), np.zeros(len(runs))
        for j in judged:
            # the others' deviations; a median run's own (exactly zero) carries no scatter
            others = np.abs(dev[[i for i in judged if i != j]]).ravel()
            others = others[others > 0.0]
            if others.size < OUTLIER_MIN_DEVIATIONS:
                continue  # too few others to know their scatter
            scales[j] = max(MAD_TO_SIGMA * float(np.median(others)), self.noise_floor)
            z[j] = float(np.max(np.abs(dev[j]))) / scales[j]
        k = int(np.argmax(z))
        worst, scale = float(z[k]), float(scales[k])
        if scale == 0.0:
            return
        self.outliers_ = dict(scale_m=scale, max_z=self.max_outlier_z,
                              worst=dict(run=k + 1, line=runs[k].line, z=worst))
        if worst > self.max_outlier_z:
            q = runs[k]
            where = f"line {q.line}: " if q.line is not None else ""
            dx, dy = (float(v) for v in dev[k])
            floored = ", floored" if scale <= self.noise_floor else ""
            raise CalibrationError(
                f"{self.source}: {where}run {k + 1} ({q.direction}, x = {q.x:g} m, y = "
                f"{q.y:g} m) is {1e3 * math.hypot(dx, dy):.1f} mm from the median of the "
                f"{q.direction} runs, {worst:.1f} times the others' scatter ({1e3 * scale:.1f} "
                f"mm: 1.4826 x the median absolute deviation{floored}; limit "
                f"{self.max_outlier_z:g}); check that run's measurement and units, or "
                "leave it out")

    def _lack_of_fit(self, runs, r: np.ndarray, *, n_params: int, free_mean: bool) -> None:
        """Refuse a fit whose residual is far beyond the run-to-run scatter (SAFETY D5).

        The lack-of-fit test of a regression with replicated runs: the residuals split into
        their per-direction means (what the model fails to explain, ``ss_lof``) and the scatter
        around those means (pure error). With a per-coordinate scatter s that the suspect run
        (the largest residual) cannot inflate -- the robust scale of :meth:`_outliers` when the
        directions have the runs for it, else the pure error of the other runs, and never more
        than the pure error of all runs -- floored at
        ``noise_floor`` as in the consistency test, chi2 = ss_lof / s^2 follows a chi-square
        law with dof = (4 direction-mean coordinates [+ the straight run]) - fitted parameters
        = 2. Refused beyond the quantile of the same tail probability as ``max_z`` standard
        deviations of a normal law (max_z = 8: chi2 > 68.6), a gross mismatch.
        """
        from scipy.stats import chi2 as chi2_law

        res = np.asarray(r[:2 * len(runs)], float).reshape(-1, 2)
        suspect = int(np.argmax(np.hypot(res[:, 0], res[:, 1])))
        ss_lof, ss_pe, df_pe, ss_o, df_o = 0.0, 0.0, 0, 0.0, 0
        for d in DIRECTIONS:
            idx = [i for i, q in enumerate(runs) if q.direction == d]
            e = res[idx]
            mean = e.mean(axis=0)
            ss_lof += len(e) * float(mean @ mean)
            ss_pe += float(((e - mean) ** 2).sum())
            df_pe += 2 * (len(e) - 1)
            others = res[[i for i in idx if i != suspect]]
            if len(others) > 1:  # the pure error of the runs other than the suspect
                ss_o += float(((others - others.mean(axis=0)) ** 2).sum())
                df_o += 2 * (len(others) - 1)
        if free_mean:
            ss_lof += float(r[-1]) ** 2
        dof = 2 * len(DIRECTIONS) + (1 if free_mean else 0) - n_params
        scatter_all = math.sqrt(ss_pe / df_pe) if df_pe > 0 else 0.0
        # a scatter the suspect run (the largest residual) does not inflate: the robust one
        # of the outlier test (1.4826 x the median absolute deviation) where the directions
        # have enough runs, else the pure error of the runs other than the suspect
        # (never more than every run's pure error: clean data keep the classical test)
        robust = getattr(self, "_robust_scale", None)
        scatter = min(scatter_all, robust if robust is not None else
                      math.sqrt(ss_o / df_o) if df_o > 0 else scatter_all)
        s = max(scatter, self.noise_floor)
        chi2 = ss_lof / (s * s)
        limit = float(chi2_law.isf(math.erfc(self.max_z / math.sqrt(2.0)), dof))
        self.lack_of_fit_ = dict(chi2=chi2, dof=dof, limit=limit, scatter_m=scatter,
                                 scatter_all_m=scatter_all, suspect_run=suspect + 1,
                                 noise_floor_m=self.noise_floor)
        if chi2 > limit:
            floor = (f", taken as the {1e3 * self.noise_floor:.1f} mm measurement floor"
                     if scatter < self.noise_floor else "")
            raise CalibrationError(
                f"{self.source}: the fit does not explain the runs: residual rms "
                f"{1e3 * self.residual_['rms_m']:.1f} mm against a run-to-run scatter of "
                f"{1e3 * scatter:.1f} mm{floor} (lack-of-fit chi-square {chi2:.3g} > "
                f"{limit:.1f} with {dof} degrees of freedom); check the square side, the "
                "nominal geometry and the run directions")
