"""The collision monitor (S14): zones around the footprint, only ever a reduction."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chairpilot.runtime.collision import (Action, MonitorConfig, Scan, footprint_clearance, monitor_config,
                               monitor_init, monitor_observe, monitor_step)
from chairpilot.runtime.model import load_model

import collision_dense as dense  # dense samplings of the limiter's way
import collision_oracle as oracle  # the monitor before its per-step cost was cut

ANGLES = np.radians(np.arange(360.0))
ORIGIN = (0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def cfg():
    return monitor_config(load_model().limits)


def _points_scan(points, t=0.0):
    """A scan whose beams hit exactly the given chair-frame points."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return Scan(t=t, ranges=np.hypot(p[:, 0], p[:, 1]), angles=np.arctan2(p[:, 1], p[:, 0]))


def _wall_scan(x_wall, t=0.0):
    """A wall across the chair's way at x = x_wall (beams that reach it)."""
    c = np.cos(ANGLES)
    r = np.where(c > 0.05, x_wall / np.where(c > 0.05, c, 1.0), np.inf)
    return Scan(t=t, ranges=r, angles=ANGLES)


def _step(cfg, scan, v, w, pose=ORIGIN, t=0.0):
    st_ = monitor_observe(cfg, monitor_init(), scan, pose)
    return monitor_step(cfg, st_, pose, v, w, t=t)


def test_clearance_of_the_rectangle(cfg):
    # footprint: x in [-0.35, 0.75], y in [-0.325, 0.325]
    c = footprint_clearance(cfg, np.array([1.0, 0.0, 1.0, 0.0]), np.array([0.0, 0.5, 0.5, 0.0]))
    np.testing.assert_allclose(c, [0.25, 0.175, math.hypot(0.25, 0.175), -0.325])


def test_a_wall_ahead_slows_more_the_nearer_it_is(cfg):
    scales = [_step(cfg, _wall_scan(x), 1.0, 0.0)[2].scale for x in (3.5, 2.0, 1.5, 1.0, 0.85)]
    assert scales[0] == 1.0
    assert all(a > b for a, b in zip(scales, scales[1:]))
    assert 0.0 < scales[-1] < 0.2


def test_the_stop_zone_stops_motion_towards_it_but_not_away(cfg):
    scan = _wall_scan(0.75 + 0.03)  # 3 cm from the front edge: inside the 5 cm stop zone
    v, w, out = _step(cfg, scan, 0.5, 0.0)
    assert (v, w, out.action) == (0.0, 0.0, Action.STOP)
    v, w, out = _step(cfg, scan, -0.3, 0.0)  # backing away is never stopped
    assert v == -0.3 and out.action == Action.NONE


def test_the_command_keeps_its_arc(cfg):
    v, w, out = _step(cfg, _wall_scan(1.4), 0.8, 0.3)
    assert 0.0 < out.scale < 1.0
    assert v == pytest.approx(0.8 * out.scale) and w == pytest.approx(0.3 * out.scale)


def test_a_corridor_and_a_door_do_not_slow_a_straight_chair(cfg):
    # walls 0.1 m beside the chair: driving straight along them approaches nothing
    xs = np.linspace(-3.0, 6.0, 200)
    walls = np.concatenate([np.c_[xs, np.full_like(xs, 0.425)], np.c_[xs, np.full_like(xs, -0.425)]])
    v, w, out = _step(cfg, _points_scan(walls), 0.8, 0.0)
    assert (v, out.action) == (0.8, Action.NONE)


def test_turning_on_the_spot_near_a_wall_is_stopped_by_the_swinging_corner(cfg):
    # a wall 3 cm beyond the front edge: a turn swings the front corners into it
    xs = np.linspace(-1.0, 1.0, 100)
    side = np.c_[np.full_like(xs, 0.78), xs]
    _, w, out = _step(cfg, _points_scan(side), 0.0, 1.0)
    assert w == 0.0 and out.action == Action.STOP


def test_points_inside_the_footprint_are_the_chair_itself(cfg):
    v, w, out = _step(cfg, _points_scan([[0.2, 0.1], [-0.2, -0.2]]), 1.0, 0.0)
    assert (v, out.action) == (1.0, Action.NONE)


def test_far_points_are_dropped_at_once(cfg):
    # 3.74 m: what the chair could reach at v_max before the scan is stale, with its zones
    assert 3.0 < cfg.keep_radius < 4.5
    st_ = monitor_observe(cfg, monitor_init(), _points_scan([[2.0, 0.0], [6.0, 0.0]]), ORIGIN)
    assert st_.X.tolist() == [2.0]


def test_no_scan_or_an_old_scan_stops(cfg):
    assert monitor_step(cfg, monitor_init(), ORIGIN, 0.5, 0.0, t=0.0)[2].action == Action.STOP
    st_ = monitor_observe(cfg, monitor_init(), _wall_scan(5.0, t=0.0), ORIGIN)
    assert monitor_step(cfg, st_, ORIGIN, 0.5, 0.0, t=0.2)[0] == 0.5
    assert monitor_step(cfg, st_, ORIGIN, 0.5, 0.0, t=0.5)[2].action == Action.STOP


def test_the_chairs_motion_between_scans_is_accounted_for(cfg):
    st_ = monitor_observe(cfg, monitor_init(), _wall_scan(3.0), ORIGIN)
    far = monitor_step(cfg, st_, ORIGIN, 1.0, 0.0, t=0.0)[2]
    near = monitor_step(cfg, st_, (1.8, 0.0, 0.0), 1.0, 0.0, t=0.1)[2]  # 1.8 m further on
    assert far.scale == 1.0 and near.scale < 0.7
    assert near.clearance == pytest.approx(3.0 - 1.8 - 0.75, abs=1e-9)


def test_the_stop_comes_in_time_for_the_brakes():
    """A 1-D chair that brakes at a_dec after the latency never reaches the stop zone."""
    cfg = MonitorConfig(a_dec=0.8, alpha_dec=2.0, latency_s=0.3)
    dt, wall = 0.02, 4.0
    x, v, cmd_hist = 0.0, 1.2, [1.2] * 15  # 0.3 s of latency
    for k in range(600):
        st_ = monitor_observe(cfg, monitor_init(), _wall_scan(wall - x, t=k * dt), ORIGIN)
        vc, _, _ = monitor_step(cfg, st_, ORIGIN, 1.2, 0.0, t=k * dt)
        cmd_hist.append(vc)
        target = cmd_hist.pop(0)
        v = max(target, v - 0.8 * dt) if target < v else min(target, v + 0.8 * dt)
        x += v * dt
    assert wall - x - 0.75 > 0.0  # the front edge never touched the wall
    assert wall - x - 0.75 < 0.3  # and the chair came close (no false stop far away)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(-4, 4), st.floats(-4, 4)), min_size=1, max_size=40),
       st.floats(-1.2, 1.2), st.floats(-1.5, 1.5), st.floats(-math.pi, math.pi))
def test_the_command_is_never_increased(points, v, w, theta):
    cfg = MonitorConfig()
    pose = (0.3, -0.2, theta)
    c, s = math.cos(theta), math.sin(theta)
    world = [(pose[0] + c * x - s * y, pose[1] + s * x + c * y) for x, y in points]
    scan = _points_scan(points)
    st_ = monitor_observe(cfg, monitor_init(), scan, pose)
    kept = [p for p, (x, y) in zip(world, points)
            if 0.05 <= math.hypot(x, y) <= min(8.0, cfg.keep_radius)]
    # (stored nearest first: compare as sets of points)
    got, want = np.c_[st_.X, st_.Y], np.reshape(kept, (-1, 2))
    assert np.allclose(got[np.lexsort(got.round(6).T)], want[np.lexsort(want.round(6).T)])
    assert np.all(np.diff(st_.R) >= 0.0)
    vo, wo, out = monitor_step(cfg, st_, pose, v, w, t=0.0)
    assert 0.0 <= out.scale <= 1.0
    assert abs(vo) <= abs(v) and abs(wo) <= abs(w)
    assert vo * v >= 0.0 and wo * w >= 0.0
    assert vo == v * out.scale and wo == w * out.scale


def test_a_chair_faster_than_its_new_command_is_braked_at_once(cfg):
    """The braking is judged from the current motion: a low new command near the wall is
    not enough when the chair still moves fast (it brakes from its speed, not the command's)."""
    scan = _wall_scan(0.75 + 0.6)  # 60 cm ahead of the front edge
    v, _, out = _step(cfg, scan, 0.3, 0.0)
    assert v > 0.0  # slow and near: allowed, scaled
    st_ = monitor_observe(cfg, monitor_init(), scan, ORIGIN)
    v, _, out = monitor_step(cfg, st_, ORIGIN, 0.3, 0.0, t=0.0, v_now=1.0)
    assert (v, out.action) == (0.0, Action.STOP)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(-3, 3)), min_size=1, max_size=60),
       st.floats(-1.2, 1.2), st.floats(-1.5, 1.5))
def test_pruning_never_drops_a_point_that_matters(points, v, w):
    """The cheap preselection (band, annulus, swept sector) gives the answer of all points."""
    from chairpilot.runtime import collision as C

    cfg = MonitorConfig()
    p = np.asarray(points, dtype=float)
    px, py = p[:, 0], p[:, 1]
    c0 = footprint_clearance(cfg, px, py)
    keep = c0 >= 0.0
    if not keep.any() or (v == 0.0 and w == 0.0):
        return
    px, py, c0 = px[keep], py[keep], c0[keep]
    horizon = cfg.ttc_s + 1.0
    full = C._time_to_contact(cfg, px, py, c0, v, w, horizon, np.zeros(px.shape, bool))[0]
    near = C._reachable(cfg, px, py, v, w, horizon)
    if near.any():
        pruned = C._time_to_contact(cfg, px[near], py[near], c0[near], v, w, horizon,
                                    np.zeros(int(near.sum()), bool))[0]
    else:
        pruned = horizon
    assert pruned == full


def test_the_current_motion_counts_when_the_command_swings_away(cfg):
    """A trembling command turns away from the wall while the chair still goes straight at it
    fast: the chair cannot brake on its own arc in time, so the monitor stops it."""
    scan = _wall_scan(0.75 + 0.35)  # 35 cm ahead of the front edge
    st_ = monitor_observe(cfg, monitor_init(), scan, ORIGIN)
    # the command alone (a tight turn away) would pass
    v, w, out = monitor_step(cfg, st_, ORIGIN, 0.1, 1.5, t=0.0)
    assert v > 0.0
    # moving straight at 0.8 m/s, with only 35 cm to go: brake
    v, w, out = monitor_step(cfg, st_, ORIGIN, 0.1, 1.5, t=0.0, v_now=0.8, w_now=0.0)
    assert (v, w, out.action) == (0.0, 0.0, Action.STOP)
    # slowly on the same straight line, far enough to brake: the command passes
    v, w, out = monitor_step(cfg, st_, ORIGIN, 0.1, 1.5, t=0.0, v_now=0.2, w_now=0.0)
    assert v > 0.0


def test_a_clear_arc_that_steers_away_passes_when_the_limiters_way_brakes_clear(cfg):
    """A turn on the spot sweeps nothing while the chair still drives at 0.5 m/s at a wall 35 cm
    ahead (its stop zone 30 cm ahead): going on straight it could not brake clear, but the
    limiter's way to the turn (v falls to 0 at the jerk limit while w rises) and then the stop
    stays clear, so the command passes. The rule, densely: the real limiter's way, period by
    period, stays out of the stop zone; the straight way would not have."""
    st_ = monitor_observe(cfg, monitor_init(), _wall_scan(0.75 + 0.35), ORIGIN)
    v, w, out = monitor_step(cfg, st_, ORIGIN, 0.0, 1.0, t=0.0, v_now=0.5)
    assert (v, w, out.action) == (0.0, 1.0, Action.NONE)
    turn = dense.clearances(cfg, st_.Z, *dense.limiter_poses(0.0, 1.0, (0.5, 0.0, 0.0, 0.0),
                                                             cfg.latency_s))
    on = dense.clearances(cfg, st_.Z, *dense.limiter_poses(0.5, 0.0, (0.5, 0.0, 0.0, 0.0),
                                                           cfg.latency_s))
    assert turn.min() > cfg.stop_margin > on.min()


def test_a_clear_arc_is_stopped_when_the_limiters_way_there_cannot_brake_clear(cfg):
    """The same turn at 0.6 m/s: the limiter's way towards it still carries the chair into the
    stop zone before it is at rest (densely: 1.7 cm from the wall, inside the 5 cm zone), so
    the command is stopped (the stop brakes at once, along the current way)."""
    st_ = monitor_observe(cfg, monitor_init(), _wall_scan(0.75 + 0.35), ORIGIN)
    v, w, out = monitor_step(cfg, st_, ORIGIN, 0.0, 1.0, t=0.0, v_now=0.6)
    assert (v, w, out.action) == (0.0, 0.0, Action.STOP)
    turn = dense.clearances(cfg, st_.Z, *dense.limiter_poses(0.0, 1.0, (0.6, 0.0, 0.0, 0.0),
                                                             cfg.latency_s))
    assert turn.min() < cfg.stop_margin


def test_the_limiters_acceleration_counts(cfg):
    """At 0.6 m/s, 45 cm from a wall, the turn passes while the limiter holds or brakes its
    speed, and is stopped while it still accelerates (+0.8 m/s^2: the speed rises for 0.2 s
    more before it can fall); densely, the real limiter's way from each state agrees."""
    st_ = monitor_observe(cfg, monitor_init(), _wall_scan(0.75 + 0.45), ORIGIN)
    for a_now, passes in ((-0.8, True), (0.0, True), (0.8, False)):
        v, w, out = monitor_step(cfg, st_, ORIGIN, 0.0, 1.0, t=0.0, v_now=0.6, a_now=a_now)
        assert (w == 1.0) == passes and (out.action == Action.NONE) == passes, a_now
        way = dense.clearances(cfg, st_.Z, *dense.limiter_poses(0.0, 1.0, (0.6, 0.0, a_now, 0.0),
                                                                cfg.latency_s))
        assert (way.min() > cfg.stop_margin) == passes, (a_now, way.min())


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.floats(-2.5, 2.5), st.floats(-2.5, 2.5)), min_size=1, max_size=40),
       st.floats(-1.2, 1.2), st.floats(-1.5, 1.5), st.floats(-1.2, 1.2), st.floats(-1.5, 1.5),
       st.floats(-0.8, 0.8), st.floats(-2.0, 2.0))
def test_the_way_check_is_never_later_than_its_model(points, v, w, v_now, w_now, a_now,
                                                     alpha_now):
    """The monitor's check of the limiter's way against a dense sampling of its own model of
    that way (every 1 ms): when it lets the command pass, no point comes into the stop zone
    (one already in it: within half its clearance), with 0.5 mm for the dense integration;
    when it stops it, a point does come within the zone or within the check's slack of it
    (half the bound of the footprint's travel between its samples, at most step_m / 4)."""
    from chairpilot.runtime import collision as C

    cfg = MonitorConfig()
    now = (v_now, w_now, a_now, alpha_now)
    st_ = monitor_observe(cfg, monitor_init(), _points_scan(points), ORIGIN)
    if st_.Z.size == 0 or v == 0.0 and w == 0.0:
        return
    hit = C._transition_hits(cfg, st_, ORIGIN, v, w, now)
    pz = st_.Z
    c0 = footprint_clearance(cfg, pz.real, pz.imag)
    pz, c0 = pz[c0 >= 0.0], c0[c0 >= 0.0]
    if pz.size == 0:
        assert hit is None
        return
    c = dense.clearances(cfg, pz, *dense.model_poses(cfg, v, w, now)).min(axis=0)
    if hit is None:
        assert np.all(c >= np.minimum(0.5 * c0, cfg.stop_margin) - 5e-4)
    else:
        assert np.any(c < np.minimum(c0 - 1e-3, cfg.stop_margin) + 0.25 * cfg.step_m + 5e-4)


def _oracle_config(cfg):
    return oracle.MonitorConfig(**{f: getattr(cfg, f) for f in (
        "footprint", "stop_margin", "slowdown_margin", "slowdown_scale", "ttc_s", "a_dec",
        "alpha_dec", "latency_s", "step_m", "step_rad", "range_min", "range_max",
        "scan_timeout_s", "v_max", "w_max")})


def test_the_oracle_comparison_can_fail(cfg):
    """The comparison above sees a change: a longer time to collision decides otherwise."""
    scan = _wall_scan(1.4)
    old_cfg = _oracle_config(monitor_config(load_model().limits, ttc_s=2.0))
    old = oracle.monitor_step(old_cfg, oracle.monitor_observe(old_cfg, oracle.monitor_init(),
                                                              scan, ORIGIN), ORIGIN, 0.8, 0.0,
                              t=0.0)
    new = _step(cfg, scan, 0.8, 0.0)
    assert new[2].scale != old[2].scale


def test_a_vanishing_command_on_a_moving_chair_stops(cfg):
    """A turn rate of 1e-278 while the chair turns: the horizon overflows; a stop, no error."""
    st_ = monitor_observe(cfg, monitor_init(), _points_scan([[0.0, 0.5]]), ORIGIN)
    v, w, out = monitor_step(cfg, st_, ORIGIN, 0.0, 8.9e-278, t=0.0, w_now=1.0)
    assert (v, w, out.action) == (0.0, 0.0, Action.STOP)


@pytest.mark.parametrize("channel", ["v", "w"])
def test_the_ways_model_follows_the_real_limiter(channel):
    """The monitor's model of one channel of the limiter's way (continuous time: the rate
    ramped at the jerk limit, held, ramped back) against the real limiter period by period,
    from 300 seeded states (speeds, accelerations) towards a command for the latency and then
    to rest: within 0.03 m/s and 5 cm (0.08 rad/s and 0.06 rad for w) all along the way (the
    stop zone's 5 cm margin holds that: what the model keeps out of the zone the real way does
    not touch)."""
    from chairpilot.runtime import collision as C

    cfg = monitor_config(load_model().limits)
    amax, jerk, top = ((cfg.a_dec, cfg.jerk, 1.2) if channel == "v"
                       else (cfg.alpha_dec, cfg.angular_jerk, 1.5))
    rng = np.random.default_rng(11)
    worst_x = worst_s = 0.0
    for _ in range(300):
        x0, a0, target = rng.uniform(-top, top), rng.uniform(-amax, amax), rng.uniform(-top, top)
        now = (x0, 0.0, a0, 0.0) if channel == "v" else (0.0, x0, 0.0, a0)
        cmd = (target, 0.0) if channel == "v" else (0.0, target)
        real = dense.limiter_speeds(*cmd, now, cfg.latency_s)[:, 0 if channel == "v" else 1]
        t = (np.arange(real.size) + 1) * dense.TS
        x, s = dense._at(C._channel(x0, a0, target, amax, jerk, cfg.latency_s), t)
        worst_x = max(worst_x, float(np.abs(x - real).max()))
        worst_s = max(worst_s, float(np.abs(s - np.cumsum(real) * dense.TS).max()))
    tol = (0.03, 0.05) if channel == "v" else (0.08, 0.06)
    assert worst_x < tol[0] and worst_s < tol[1], (worst_x, worst_s)


def test_the_box_of_the_way_holds_its_footprints():
    """The box the check first rejects points by (from the way's ranges of v and the heading
    alone) holds the footprint's corners at every instant of a dense sampling of the way, from
    300 seeded states and commands (a check that could leave a point out would not be one)."""
    from chairpilot.runtime import collision as C

    cfg = monitor_config(load_model().limits)
    x0, x1, y0, y1 = cfg._box
    corners = np.array([complex(x0, y0), complex(x0, y1), complex(x1, y0), complex(x1, y1)])
    rng = np.random.default_rng(4)
    for _ in range(300):
        now = (rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5), rng.uniform(-0.8, 0.8),
               rng.uniform(-2.0, 2.0))
        v, w = rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5) * (rng.random() < 0.7)
        z, th = dense.model_poses(cfg, v, w, now, dt=2e-3)
        cz = z[:, None] + np.exp(1j * th)[:, None] * corners
        bx0, bx1, by0, by1 = C._way(cfg, v, w, now).box
        assert cz.real.min() >= bx0 - 1e-6 and cz.real.max() <= bx1 + 1e-6, (v, w, now)
        assert cz.imag.min() >= by0 - 1e-6 and cz.imag.max() <= by1 + 1e-6, (v, w, now)
