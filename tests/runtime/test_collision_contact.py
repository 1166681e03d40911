"""The collision monitor's exact time to contact (about the turning centre, or straight) against
a dense sampling of the motion, and its decisions against the monitor that sampled the motion
(tests/runtime/collision_oracle.py)."""

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from chairpilot.runtime import collision as C
from chairpilot.runtime.collision import Scan, footprint_clearance, monitor_config
from chairpilot.runtime.model import load_model

import collision_dense as dense
import collision_oracle as oracle

CFG = monitor_config(load_model().limits)
CORNERS = np.array([-0.35 - 0.325j, -0.35 + 0.325j, 0.75 - 0.325j, 0.75 + 0.325j])


def _dense(pz, v, w, horizon, dt=5e-4):
    """The points (chair frame now, complex) in the chair's frame at t = 0, dt, ..., horizon
    along the arc of (v, w): (times, (K, N) complex)."""
    t = np.arange(0.0, horizon + dt, dt)
    e = np.exp(-1j * w * t)
    o = (e - 1.0) * (1j * v / w) if w != 0.0 else e * (v * t)
    return t, np.multiply.outer(e, pz) - o[:, None]


def _first_within(pz, thr, v, w, horizon, dt=5e-4):
    """Per point, the first dense instant at which it is nearer the footprint than thr."""
    t, q = _dense(pz, v, w, horizon, dt)
    hit = footprint_clearance(CFG, q.real, q.imag) < thr
    return np.where(hit.any(axis=0), t[hit.argmax(axis=0)], np.inf)


def _random_points(rng, n):
    """Points around the chair, a third of them near its corners; outside the touching band."""
    p = rng.uniform(-1.6, 2.2, n) + 1j * rng.uniform(-1.6, 1.6, n)
    k = n // 3
    p[:k] = CORNERS[rng.integers(0, 4, k)] + rng.normal(0, 0.07, k) + 1j * rng.normal(0, 0.07, k)
    c0 = footprint_clearance(CFG, p.real, p.imag)
    keep = c0 > C._TOUCH
    return p[keep], c0[keep]


def _arc(pz, thr, v, w):
    u = pz - 1j * (v / w)
    travel, ok = C._arc_times(CFG, u, np.abs(u), thr, v, w)
    return np.where(ok, travel, np.inf).min(axis=0) / abs(w)


@pytest.mark.parametrize("seed", range(3))
def test_the_arc_contact_is_that_of_a_dense_sampling(seed):
    """On arcs, turns on the spot, left and right, forward and back, with points near the
    corners: the exact time is never after the first sampled instant within the zone (every
    0.5 ms), nor more than one sampling step before it."""
    rng = np.random.default_rng(seed)
    checked = 0
    for case in range(40):
        v = 0.0 if case % 4 == 0 else rng.uniform(-1.2, 1.2)
        w = rng.choice([-1, 1]) * rng.uniform(0.05, 1.5)
        pz, c0 = _random_points(rng, 120)
        thr = np.minimum(c0 - 1e-3, CFG.stop_margin)
        horizon = min(2 * math.pi / abs(w), 6.0)  # (a whole turn: every crossing)
        exact = _arc(pz, thr, v, w)
        exact = np.where(exact <= horizon, exact, np.inf)
        dense = _first_within(pz, thr, v, w, horizon)
        assert np.all(exact <= dense + 1e-9), (v, w)
        assert np.all(exact >= dense - 5e-4 - 1e-9), (v, w)  # (the same contacts)
        checked += int(np.isfinite(dense).sum())
    assert checked > 500  # (many points were really reached)


@pytest.mark.parametrize("w", [0.0, 1e-5, -3e-5])
def test_the_straight_contact_is_that_of_a_dense_sampling(w):
    """Straight (exact), and on arcs longer than 10^4 times the speed (a zone grown by how far
    the arc strays: never later, at most a few millimetres' travel earlier)."""
    rng = np.random.default_rng(7)
    for case in range(30):
        v = rng.choice([-1, 1]) * rng.uniform(0.1, 1.2)
        pz, c0 = _random_points(rng, 150)
        thr = np.minimum(c0 - 1e-3, CFG.stop_margin)
        horizon = 3.0
        exact = C._straight_times(CFG, pz, c0, thr, v, w * abs(v), horizon)
        exact = np.where(exact <= horizon, exact, np.inf)
        dense = _first_within(pz, thr, v, w * abs(v), horizon)
        assert np.all(exact <= dense + 1e-9)
        if w != 0.0:  # (not before the point comes within the growth, 5 mm at most here)
            dense = _first_within(pz, thr + 0.005, v, w * abs(v), horizon, dt=5e-4)
        early = exact < dense - 5e-4 - 1e-9
        assert not early.any(), (v, pz[early], exact[early], dense[early])


def test_the_pieces_left_out_are_never_entered_first():
    """An edge all beyond the turning centre and a corner moving outwards are left out: with all
    8 pieces the times are the same."""
    rng = np.random.default_rng(3)
    full = C._pieces
    try:
        for R in (-3.0, -0.5, -0.33, 0.0, 0.2, 0.325, 0.4, 1.0, 50.0):
            pz, c0 = _random_points(rng, 200)
            thr = np.minimum(c0 - 1e-3, CFG.stop_margin)
            pruned = _arc(pz, thr, R, 1.0)
            # (one threshold for all: held in the constants, the same times)
            np.testing.assert_allclose(_arc(pz, 0.05, R, 1.0), _arc(pz, np.full(pz.size, 0.05),
                                                                     R, 1.0), rtol=0, atol=1e-9)
            C._pieces = _all_pieces
            every = _arc(pz, thr, R, 1.0)
            C._pieces = full
            assert len(full(CFG, R, 1.0)[0][0]) < 8 or abs(R) < 1.0
            np.testing.assert_allclose(pruned, every, rtol=0, atol=1e-12)
    finally:
        C._pieces = full


def _all_pieces(config, R, sign, thr=0.0):
    """:func:`C._pieces` without leaving any piece out (an empty range where none)."""
    x0, x1, y0, y1 = config._box
    ya, yb = y0 - R, y1 - R
    rows = []
    for normal, off, lo, hi in ((0.0, x1, ya, yb), (math.pi, -x0, -yb, -ya),
                                (0.5 * math.pi, yb, -x1, -x0), (-0.5 * math.pi, -ya, x0, x1)):
        low = -hi if hi < 0.0 else 0.0
        lim = (low * low, lo * lo) if -lo >= low else (math.inf, -math.inf)
        rows.append((0.0, off + thr, sign * normal, *lim, 1.0))
    for cx, cy in ((x0, ya), (x0, yb), (x1, ya), (x1, yb)):
        rc = math.hypot(cx, cy)
        rows.append((0.5 / rc, 0.5 * (rc - thr * thr / rc), sign * math.atan2(cy, cx), 0.0,
                     math.inf, -1.0))
    return np.array(rows).T[:, :, None], 4


def test_the_grid_instant_before_a_contact():
    """The time to collision is the last instant of the old propagation's grid before the exact
    contact: never later than it, at most one step earlier."""
    h, n = 1.7, 34
    grid = C._samples(h, n)
    for t in np.random.default_rng(0).uniform(0, 2.0, 500):
        got = C._on_grid(float(t), h, n)
        if t >= h:
            assert got == h
        else:
            assert got <= t and (got in grid or got == 0.0)
            assert t - got <= h / n + 1e-12


# ---------------------------------------------------------------- against the old monitor

def _oracle_config(cfg):
    return oracle.MonitorConfig(**{f: getattr(cfg, f) for f in (
        "footprint", "stop_margin", "slowdown_margin", "slowdown_scale", "ttc_s", "a_dec",
        "alpha_dec", "latency_s", "step_m", "step_rad", "range_min", "range_max",
        "scan_timeout_s", "v_max", "w_max")})


OLD = _oracle_config(CFG)


def _horizons(v, w, v_now, w_now):
    """The command's horizon and grid step, and the current motion's braking time (as the
    monitor computes them)."""
    rate = min(CFG.a_dec / abs(v) if v else math.inf, CFG.alpha_dec / abs(w) if w else math.inf)
    r, lat = CFG._radius, CFG.latency_s
    now = (max(math.copysign(v_now, v) if v else abs(v_now), 0.0) + r * abs(w_now)) / (
        abs(v) + r * abs(w))
    h = max(CFG.ttc_s, lat + 1.0 / rate, now * lat + now * now / (2.0 * rate))
    n = max(1, math.ceil(max(abs(v) * h / CFG.step_m, abs(w) * h / CFG.step_rad)))
    brake = math.inf
    if v_now or w_now:
        rate_now = min(CFG.a_dec / abs(v_now) if v_now else math.inf,
                       CFG.alpha_dec / abs(w_now) if w_now else math.inf)
        brake = lat + 0.5 / rate_now
    return h, h / n, brake


# [m] how much nearer the stop zone the monitor's model of the limiter's way (continuous time,
# sampled with a slack of up to step_m / 4 between its samples) may judge a point than the real
# limiter's way (period by period) brings it: the stated tolerance of the comparison
WAY_TOLERANCE = 0.03


def _way_enters(pz, c0, v, w, now):
    """Does the real limiter's way (:mod:`collision_dense`) towards (v, w) for the latency and
    then to rest bring a point (complex, chair frame; c0 its clearance now) into the stop zone
    (one already in it: 1 mm closer), within WAY_TOLERANCE?"""
    if v == 0.0 and w == 0.0 or pz.size == 0:
        return False
    c = dense.clearances(CFG, pz, *dense.limiter_poses(v, w, now, CFG.latency_s)).min(axis=0)
    # (a point already in the zone: the way must really bring it closer, no tolerance)
    slack = np.where(c0 >= CFG.stop_margin, c - CFG.stop_margin, np.inf)
    slack = np.minimum(slack, np.where(c < c0 - 1e-3, -1.0, np.inf))
    return float(slack.min()) < WAY_TOLERANCE


def _compare(points, at, pose, v, w, v_now, w_now, t=0.0, a_now=0.0, alpha_now=0.0):
    """The new and the old monitor on one case: the same decision, or a more cautious one that
    the dense sampling explains (a contact the old one's samples stepped over, or the current
    motion's, which it did not look at with nothing near the command's arc, or the real
    limiter's way towards the old one's command and then the stop, which comes into the stop
    zone within WAY_TOLERANCE; the old monitor knows no accelerations). True: the same."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    scan = Scan(t=0.0, ranges=np.hypot(p[:, 0], p[:, 1]), angles=np.arctan2(p[:, 1], p[:, 0]))
    new_st = C.monitor_observe(CFG, C.monitor_init(), scan, at)
    old_st = oracle.monitor_observe(OLD, oracle.monitor_init(), scan, at)
    new = C.monitor_step(CFG, new_st, pose, v, w, t=t, v_now=v_now, w_now=w_now, a_now=a_now,
                         alpha_now=alpha_now)
    old = oracle.monitor_step(OLD, old_st, pose, v, w, t=t, v_now=v_now, w_now=w_now)
    same_ttc = new[2].ttc == old[2].ttc or (math.isnan(new[2].ttc) and math.isnan(old[2].ttc))
    if new[:2] == old[:2] and new[2].action == old[2].action and same_ttc:
        return True
    assert new[2].scale <= old[2].scale  # never less cautious
    assert abs(new[0]) <= abs(old[0]) and abs(new[1]) <= abs(old[1])
    # the points in the chair's frame now, outside the footprint, with their thresholds
    x, y, th = pose
    pz = (new_st.Z - complex(x, y)) * complex(math.cos(th), -math.sin(th))
    c0 = footprint_clearance(CFG, pz.real, pz.imag)
    pz, c0 = pz[c0 >= 0.0], c0[c0 >= 0.0]
    thr = np.maximum(np.minimum(c0 - 1e-3, CFG.stop_margin), 1e-4)
    h, step, brake = _horizons(v, w, v_now, w_now)
    if not same_ttc:  # an earlier contact: real, within one grid step before it
        assert new[2].ttc < old[2].ttc
        true = float(_first_within(pz, thr, v, w, h).min())
        assert new[2].ttc <= true + 1e-9 and true <= new[2].ttc + step + 1e-3, (new, old, true)
        return False
    # the same time to collision: stopped for the current motion or for the limiter's way to
    # the old command, or slowed for the lane
    if new[2].action.value == "stop" and math.isfinite(brake):
        if float(_first_within(pz, thr, v_now, w_now, brake).min()) < brake + 1e-3:
            return False
    if new[2].action.value == "stop":
        if _way_enters(pz, c0, old[0], old[1], (v_now, w_now, a_now, alpha_now)):
            return False
    lane = C._in_lane(CFG, pz, v)
    assert lane.any() and float(_first_within(pz[lane], c0[lane] - 1e-3, v, w, h).min()) < h, (
        new, old)
    return False


def test_the_decisions_are_those_of_the_old_monitor_on_600_cases():
    """600 seeded cases, most of them arcs (also nearly straight ones, turns on the spot and
    straight lines), scans around the chair and near its footprint, the chair moved since the
    scan, current motions on the command's arc or another, half of them with the limiter
    still accelerating or braking: the same action, factor, v, w and time to collision as the
    old monitor in nearly all; where not, more cautious and explained by a dense sampling
    (stated tolerances: the time to collision is never after the exact contact and at most one
    step of the old grid, horizon / n, before it; a stop for the limiter's way: the real
    limiter's way to the old monitor's command comes within WAY_TOLERANCE, 3 cm, of the stop
    zone, or brings a point already in it closer)."""
    rng = np.random.default_rng(2026)
    same = 0
    for case in range(600):
        k = rng.integers(1, 60)
        if case % 2:
            pts = np.c_[rng.uniform(-3, 3, k), rng.uniform(-3, 3, k)]
        else:  # (around the footprint)
            pts = np.c_[rng.uniform(-0.7, 1.3, k), rng.uniform(-0.7, 0.7, k)]
        at = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-math.pi, math.pi))
        mv = rng.uniform(-0.2, 0.2, 3)
        pose = (at[0] + mv[0], at[1] + mv[1], at[2] + 2 * mv[2])
        v, w = rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5)
        kind = case % 10
        if kind == 7:
            w = math.copysign(rng.choice([1e-4, 0.01]), w)  # (nearly straight)
        elif kind == 8:
            v = 0.0
        elif kind == 9:
            w = 0.0
        v_now, w_now = (v, w) if rng.random() < 0.6 else (rng.uniform(-1.2, 1.2),
                                                           rng.uniform(-1.5, 1.5))
        a_now, alpha_now = ((0.0, 0.0) if rng.random() < 0.5 else
                            (rng.uniform(-CFG.a_dec, CFG.a_dec),
                             rng.uniform(-CFG.alpha_dec, CFG.alpha_dec)))
        same += _compare(pts, at, pose, v, w, v_now, w_now, t=rng.uniform(0.0, 0.25),
                         a_now=a_now, alpha_now=alpha_now)
    assert same >= 0.9 * 600, same


_coord = st.floats(-3.0, 3.0)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(_coord, _coord), min_size=1, max_size=60),
       st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-math.pi, math.pi)),
       st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.5, 0.5)),
       st.floats(-1.2, 1.2), st.floats(-1.5, 1.5), st.floats(-1.2, 1.2), st.floats(-1.5, 1.5),
       st.sampled_from([0.0, 1e-4, 0.01, 0.3]),
       st.tuples(st.floats(-0.8, 0.8), st.floats(-2.0, 2.0)))
def test_the_decisions_are_those_of_the_old_monitor_or_explained(points, at, moved, v, w, v_now,
                                                                 w_now, w_small, rates):
    """The same comparison on generated cases (hypothesis also tries the simple numbers)."""
    w = math.copysign(w_small, w) if w_small else w
    assume(v == 0.0 and w == 0.0 or abs(v) + abs(w) > 1e-100)
    assume(v_now == 0.0 and w_now == 0.0 or abs(v_now) + abs(w_now) > 1e-6)
    pose = (at[0] + moved[0], at[1] + moved[1], at[2] + moved[2])
    _compare(points, at, pose, v, w, v_now, w_now, a_now=rates[0], alpha_now=rates[1])


def test_the_comparison_can_fail():
    """A monitor whose contact came 0.1 s late would be caught by the dense sampling."""
    pts = [(1.3, 0.1)]
    real = C._contact
    try:
        C._contact = lambda *a: ((lambda t, c: (min(t + 0.1, a[-1]), c))(*real(*a)))
        with pytest.raises(AssertionError):
            _compare(pts, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.8, 0.3, 0.8, 0.3)
    finally:
        C._contact = real
