"""Smoothing splines through waypoints: a curvature-continuous path near a polyline.

:func:`fit_path` turns a polyline (waypoints) into a smooth planar curve: a uniform quintic
B-spline in the polyline's arc length u, fitted by penalised least squares to the polyline
sampled densely (a P-spline: Eilers & Marx 1996, with a third-difference penalty on the
coefficients, which approximates the integral of the squared change of curvature, so the
smoothest candidates approach clothoid-like turns). A quintic spline has four continuous
derivatives, so its curvature and the curvature's rate are continuous everywhere: omega =
v kappa never steps and its derivative does not either.

The smoothing weight is the largest of a logarithmic grid (:func:`lambdas`, solved all at
once; at most a smoothing over :data:`SMOOTHING_LENGTH`) for which every waypoint lies within ``tolerance`` of the curve (the distance to the
curve point at the waypoint's own parameter, an upper bound of the distance to the curve);
the waypoints weigh more than the samples of the legs between them (which keep long legs
straight), so dense waypoints along an arc give that arc, not its polygon; the ends are
pinned by straight extensions of the first and last legs weighted heavily, so
the curve starts at the first waypoint heading towards the second and ends at the last
waypoint along the last leg. When even the least-smoothed fit misses the tolerance the knots
are halved (down to :data:`MIN_KNOT_SPACING`); then a :class:`ValueError` names the worst
waypoint.

numpy only; the band solver is a batched Cholesky factorisation over the grid of weights.

Example
-------
>>> import numpy as np
>>> u, xy, d1, d2, err = fit_path(np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]]),
...                               tolerance=0.05)
>>> bool(err.max() <= 0.05)
True
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fit_path", "bspline_basis", "lambdas", "DEGREE", "KNOT_SPACING",
           "MIN_KNOT_SPACING", "SMOOTHING_LENGTH"]

DEGREE = 5  # quintic: kappa and d kappa / ds continuous
KNOT_SPACING = 0.2  # [m] of polyline arc length between knots (first try)
MIN_KNOT_SPACING = 0.025  # [m] the finest knots tried
SAMPLES_PER_KNOT = 4  # polyline samples per knot interval in the least squares
SAMPLE_WEIGHT = 0.05  # weight of a leg sample against a waypoint's 1
END_WEIGHT = 1e4  # weight of the straight end extensions (pins the start and end poses)
END_KNOTS = 3  # length of each end extension, in knot intervals
#: [m] the longest smoothing length: the smoothest weight tried is (this / knot spacing)^6
#: (a third-difference penalty smooths over about knot spacing x weight^(1/6)); longer
#: smoothing flattens arcs given as waypoints (measured on a 2 m arc: curvature within
#: -2/+1 % of 1/R at 0.3 m, -7/+11 % at 0.6 m)
SMOOTHING_LENGTH = 0.3
N_LAMBDAS = 25  # smoothing weights tried, log-spaced from 1e-6 to the smoothest


def lambdas(h: float) -> np.ndarray:
    """The smoothing weights tried with knots every ``h`` [m] (dimensionless, ascending)."""
    return np.logspace(-6.0, 6.0 * math.log10(SMOOTHING_LENGTH / h), N_LAMBDAS)


def bspline_basis(x: np.ndarray, *, degree: int = DEGREE, derivative: int = 0
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Uniform B-spline basis at knot coordinates ``x`` (>= 0, in knot intervals).

    Returns (first index k (P,), values (P, degree + 1)): the basis functions k .. k + degree
    are the non-zero ones at each x; ``derivative`` r gives d^r / dx^r. Basis j is the
    cardinal B-spline N(x - j + degree) (support [0, degree + 1]), from its truncated-power
    form.
    """
    x = np.asarray(x, dtype=float)
    k = np.floor(x).astype(int)
    j = np.arange(degree + 1)
    t = x[:, None] - j[None, :] + degree  # argument of N for bases k + j: in [degree - j, ...)
    t = t - k[:, None] + 0.0  # x - (k + j) + degree
    d, r = degree, derivative
    out = np.zeros_like(t)
    if r > d:
        return k, out
    coef = math.factorial(d) / math.factorial(d - r) / math.factorial(d)
    if r == d:  # the steps (t - i >= 0) of the last derivative: every term
        for i in range(d + 2):
            out += (-1) ** i * math.comb(d + 1, i) * coef * (t - i >= 0).astype(float)
        return k, out
    for col in range(d + 1):
        out[:, col] = _truncated_powers(t[:, col], d + 1 - col, d, r, coef)
    return k, out


def _truncated_powers(tc: np.ndarray, terms: int, d: int, r: int, coef: float) -> np.ndarray:
    """The truncated-power sum of one basis column, sum_i (-1)^i C(d+1, i) coef
    max(tc - i, 0)^(d - r), over its ``terms`` non-zero terms only.

    Column j's argument t lies in [d - j, d + 1 - j] (rounding is monotone), so
    max(t - i, 0) is t - i for i <= d - j and 0 beyond, where the term is +-0 and adding it
    changes no bit: the same sum as over every i, the same additions in the same order."""
    acc = np.zeros(len(tc))
    for i in range(terms):
        acc += (-1) ** i * math.comb(d + 1, i) * coef * (tc - i) ** (d - r)
    return acc


def _banded_solve(diag_bands: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Solve symmetric positive definite banded systems, batched over a leading axis.

    ``diag_bands`` (L, p + 1, n): band b holds A[i, i - b] at column i; ``rhs`` (L, n, m).
    Cholesky A = G G^T with G lower banded, then the two triangular solves.
    """
    nl, p1, n = diag_bands.shape
    p = p1 - 1
    g = np.zeros((nl, n, p1))  # g[:, i, b] = G[i, i - b]
    for i in range(n):
        for b in range(min(p, i), -1, -1):
            jj = i - b
            s = diag_bands[:, b, i].copy()
            for m in range(1, p + 1 - b):  # sum over columns c = jj - m of G[i, c] G[jj, c]
                c = jj - m
                if c < 0:
                    break
                s -= g[:, i, b + m] * g[:, jj, m]
            if b == 0:
                g[:, i, 0] = np.sqrt(np.maximum(s, 1e-300))
            else:
                g[:, i, b] = s / g[:, jj, 0]
    y = np.zeros_like(rhs)
    for i in range(n):
        s = rhs[:, i, :].copy()
        for b in range(1, min(p, i) + 1):
            s -= g[:, i, b, None] * y[:, i - b, :]
        y[:, i, :] = s / g[:, i, 0, None]
    x = np.zeros_like(rhs)
    for i in range(n - 1, -1, -1):
        s = y[:, i, :].copy()
        for b in range(1, min(p, n - 1 - i) + 1):
            s -= g[:, i + b, b, None] * x[:, i + b, :]
        x[:, i, :] = s / g[:, i, 0, None]
    return x


def _fit(points: np.ndarray, u_pts: np.ndarray, h: float):
    """P-spline coefficients (L, n, 2) for every weight of :func:`lambdas`, knots every h."""
    d = DEGREE
    total = u_pts[-1]
    ext = END_KNOTS * h
    d0 = (points[1] - points[0]) / np.hypot(*(points[1] - points[0]))
    d1 = (points[-1] - points[-2]) / np.hypot(*(points[-1] - points[-2]))
    step = h / SAMPLES_PER_KNOT
    u = np.arange(-ext, total + ext + 0.5 * step, step)
    xy = np.empty((len(u), 2))
    inside = (u >= 0) & (u <= total)
    xy[inside, 0] = np.interp(u[inside], u_pts, points[:, 0])
    xy[inside, 1] = np.interp(u[inside], u_pts, points[:, 1])
    before, after = u < 0, u > total
    xy[before] = points[0] + u[before, None] * d0
    xy[after] = points[-1] + (u[after, None] - total) * d1
    w = np.where(inside, SAMPLE_WEIGHT, END_WEIGHT)
    # the waypoints themselves: the ends pinned, the interior ones weighted above the samples
    # of the legs (which only keep long legs straight)
    wp = np.full(len(points), 1.0)
    wp[[0, -1]] = END_WEIGHT
    u = np.concatenate([u, u_pts])
    xy = np.concatenate([xy, points])
    w = np.concatenate([w, wp])
    u0 = -ext
    m = int(math.ceil((total + 2 * ext) / h - 1e-9))
    n = m + d
    x = np.clip((u - u0) / h, 0.0, m - 1e-9)
    k, vals = bspline_basis(x)
    bands = np.zeros((d + 1, n))
    rhs = np.zeros((n, 2))
    for a in range(d + 1):
        np.add.at(rhs, k + a, (w * vals[:, a])[:, None] * xy)
        for b in range(a + 1):  # A[k + a, k + b] with a >= b: band a - b at column k + a
            np.add.at(bands[a - b], k + a, w * vals[:, a] * vals[:, b])
    # third-difference penalty D^T D (bands 0..3), per unit of data (samples per knot)
    pen = np.zeros((4, n))
    coeffs = np.array([-1.0, 3.0, -3.0, 1.0])
    for r in range(n - 3):
        for a in range(4):
            for b in range(a + 1):
                pen[a - b, r + a] += coeffs[a] * coeffs[b]
    lam = lambdas(h)[:, None, None] * SAMPLES_PER_KNOT
    full = np.broadcast_to(bands, (N_LAMBDAS,) + bands.shape).copy()
    full[:, :4, :] += lam * pen[None]
    c = _banded_solve(full, np.broadcast_to(rhs, (N_LAMBDAS, n, 2)).copy())
    return c, u0, m


def _evaluate(c: np.ndarray, u0: float, m: int, h: float, u: np.ndarray, derivative: int = 0
              ) -> np.ndarray:
    """The spline(s) of coefficients c (..., n, 2) at u: (..., P, 2) (d^r/du^r)."""
    x = np.clip((np.asarray(u, float) - u0) / h, 0.0, m - 1e-9)
    k, vals = bspline_basis(x, derivative=derivative)
    idx = k[:, None] + np.arange(DEGREE + 1)[None, :]
    return np.einsum("pj,...pjc->...pc", vals, c[..., idx, :]) / h ** derivative


def fit_path(points: np.ndarray, *, tolerance: float, spacing: float = 0.005,
             knot_spacing: float = KNOT_SPACING):
    """A smooth curve near the polyline ``points`` (N, 2), N >= 2 (see the module docstring).

    Parameters
    ----------
    points : (N, 2) [m], consecutive points distinct.
    tolerance : float
        largest distance [m] of any waypoint from the curve.
    spacing : float
        parameter step of the returned samples [m of polyline arc length].

    Returns
    -------
    u (P,), xy (P, 2), first and second derivatives d xy / du and d^2 xy / du^2 (P, 2) at
    the samples from the first waypoint (u = 0) to the last, and the waypoints' distances
    (N,) [m].
    """
    pts = np.asarray(points, dtype=float)
    legs = np.hypot(*np.diff(pts, axis=0).T)
    u_pts = np.concatenate([[0.0], np.cumsum(legs)])
    h = min(knot_spacing, max(float(u_pts[-1]) / 4.0, MIN_KNOT_SPACING))
    while True:
        c, u0, m = _fit(pts, u_pts, h)
        err = np.hypot(*(_evaluate(c, u0, m, h, u_pts) - pts[None]).transpose(2, 0, 1))
        ok = np.flatnonzero(err.max(axis=1) <= tolerance)
        if len(ok) or h <= MIN_KNOT_SPACING * (1 + 1e-9):
            break
        h = max(h / 2.0, MIN_KNOT_SPACING)
    if not len(ok):
        worst = int(np.argmax(err[0]))
        raise ValueError(f"no smooth curve passes within {tolerance:g} m of waypoint "
                         f"{worst + 1} (closest {err[0, worst]:.3g} m)")
    best = int(ok[-1])
    cb = c[best]
    u = np.linspace(0.0, u_pts[-1], max(3, int(math.ceil(u_pts[-1] / spacing)) + 1))
    return (u, _evaluate(cb, u0, m, h, u), _evaluate(cb, u0, m, h, u, 1),
            _evaluate(cb, u0, m, h, u, 2), err[best])
