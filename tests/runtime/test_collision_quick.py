"""The collision monitor's quick test of the common case (no point near the command's region nor
the limiter's way): the same decisions as the monitor before it, on thousands of seeded cases."""

import math

import numpy as np
import pytest

from chairpilot.runtime import collision as C
from chairpilot.runtime.model import load_model

import collision_reference as ref  # the monitor before the quick test

CFG = C.monitor_config(load_model().limits)
REF = ref.monitor_config(load_model().limits)


def _scene(rng):
    """Chair-frame points of one seeded scene: walls (a room's, a corridor's, a door's), a box,
    scattered points, points close around the footprint, or nothing near."""
    kind = rng.integers(0, 6)
    if kind == 0:  # two parallel walls (a corridor, a door), at some angle
        gap, ang = rng.uniform(0.35, 1.2), rng.uniform(-0.4, 0.4)
        s = np.linspace(-4.0, 6.0, rng.integers(40, 200))
        z = np.concatenate((s + 1j * gap, s - 1j * rng.uniform(0.35, 1.2))) * np.exp(1j * ang)
    elif kind == 1:  # a room: four walls about a random centre
        cx, cy = rng.uniform(-1.5, 1.5, 2)
        hx, hy = rng.uniform(1.0, 4.0, 2)
        s = np.linspace(-1.0, 1.0, 90)
        z = np.concatenate((cx + hx + 1j * (cy + hy * s), cx - hx + 1j * (cy + hy * s),
                            cx + hx * s + 1j * (cy + hy), cx + hx * s + 1j * (cy - hy)))
    elif kind == 2:  # a box somewhere ahead or beside
        c = complex(rng.uniform(-1.5, 3.0), rng.uniform(-2.0, 2.0))
        s = np.linspace(-1.0, 1.0, 20) * rng.uniform(0.1, 0.5)
        h = rng.uniform(0.1, 0.5)
        z = c + np.concatenate((s + 1j * h, s - 1j * h, h + 1j * s, -h + 1j * s))
    elif kind == 3:  # scattered
        k = rng.integers(1, 360)
        z = rng.uniform(-4.0, 4.0, k) + 1j * rng.uniform(-4.0, 4.0, k)
    elif kind == 4:  # close around the footprint
        k = rng.integers(1, 80)
        z = rng.uniform(-0.8, 1.3, k) + 1j * rng.uniform(-0.8, 0.8, k)
    else:  # only far points
        k = rng.integers(1, 360)
        z = rng.uniform(3.0, 7.0, k) * np.exp(1j * rng.uniform(-math.pi, math.pi, k))
    return z + 0.01 * (rng.normal(size=z.size) + 1j * rng.normal(size=z.size))


def _case(rng, case):
    """(points, the scan's pose, the pose now, v, w, the limiter's state, t) of one case."""
    z = _scene(rng)
    at = (rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-math.pi, math.pi))
    mv = rng.uniform(-0.15, 0.15, 3) * (rng.random() < 0.7)
    pose = (at[0] + mv[0], at[1] + mv[1], at[2] + mv[2])
    v, w = rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5)
    kind = case % 8
    if kind in (0, 1):
        w = 0.0  # straight
    elif kind == 2:
        v = 0.0  # on the spot
    elif kind == 3:
        w = math.copysign(rng.choice([1e-5, 1e-3, 0.02]), w)  # nearly straight
    elif kind == 4:
        v, w = rng.uniform(0.3, 1.2), rng.uniform(-0.6, 0.6)  # a forward arc
    if rng.random() < 0.6:  # on the command's way, at rest or still changing
        now = (v, w, 0.0, 0.0)
        if rng.random() < 0.4:
            now = (rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5), 0.0, 0.0)
    else:
        now = (rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5), rng.uniform(-0.8, 0.8),
               rng.uniform(-2.0, 2.0))
    return z, at, pose, v, w, now, rng.uniform(0.0, 0.25)


def _decide(mod, cfg, z, at, pose, v, w, now, t):
    """One monitor's decision: the points seen from ``at`` (a scan of the chair-frame points
    z), the step at ``pose``."""
    scan = mod.Scan(t=0.0, ranges=np.abs(z), angles=np.angle(z))
    st = mod.monitor_observe(cfg, mod.monitor_init(), scan, at)
    vo, wo, out = mod.monitor_step(cfg, st, pose, v, w, t=t, v_now=now[0], w_now=now[1],
                                   a_now=now[2], alpha_now=now[3])
    return vo, wo, out.action.value, out.scale, out.clearance, out.ttc


def _same(a, b):
    return all(x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))
               for x, y in zip(a, b))


def _differences(cases, seed=2027):
    rng = np.random.default_rng(seed)
    diff, actions = [], {}
    for case in range(cases):
        args = _case(rng, case)
        new, old = _decide(C, CFG, *args), _decide(ref, REF, *args)
        actions[old[2]] = actions.get(old[2], 0) + 1
        if not _same(new, old):
            diff.append((case, new, old))
    return diff, actions


def test_the_decisions_are_those_of_the_monitor_before_on_4000_cases():
    """4000 seeded cases (corridors, rooms, boxes, scattered points, points around the
    footprint, far ones; straight, arcs, turns on the spot, nearly straight; the chair moved
    since the scan, the limiter at the command or elsewhere, still accelerating): v, w, the
    action, the factor, the clearance and the time to collision are exactly those of the
    monitor before the quick test; the cases cover every action."""
    diff, actions = _differences(4000)
    assert not diff, diff[:5]
    assert all(actions.get(a, 0) >= 20 for a in ("none", "slowdown", "approach", "stop")), actions


def test_the_comparison_can_fail(monkeypatch):
    """A quick test whose box left out the region's far end would be caught."""
    box = C._region_box

    def short(region):
        x0, x1, y0, y1 = box(region)
        return x0, x0 + 0.5 * (x1 - x0), y0, y1

    monkeypatch.setattr(C, "_region_box", short)
    diff, _ = _differences(400)
    assert diff


def test_the_regions_box_holds_its_points():
    """Every point the region test keeps (band, ring, sector; with and without the lane) lies
    in the region's box, on 300 seeded commands with 2000 points each."""
    rng = np.random.default_rng(5)
    for case in range(300):
        v, w = rng.uniform(-1.2, 1.2), rng.uniform(-1.5, 1.5) * (case % 5 != 0)
        if case % 7 == 0:
            v = 0.0
        if v == 0.0 and w == 0.0:
            continue
        region = C._region(CFG, v, w, rng.uniform(1.2, 3.0), bool(case % 2) and v != 0.0)
        pz = rng.uniform(-5.0, 5.0, 2000) + 1j * rng.uniform(-5.0, 5.0, 2000)
        pz = pz[C._in_region(region, pz)]
        x0, x1, y0, y1 = C._region_box(region)
        assert np.all((pz.real >= x0) & (pz.real <= x1) & (pz.imag >= y0) & (pz.imag <= y1)), (
            region)


def test_the_regions_numbers_are_those_of_the_monitor_before():
    """The region of a command (band, ring, sector; with and without the lane, nearly
    straight arcs too), from the footprint's numbers made once and with no remainder of the
    sector's corner directions by 2 pi, is that of the monitor before, bit for bit, on 20 000
    seeded commands."""
    rng = np.random.default_rng(12)
    kinds = set()
    for _ in range(20000):
        v = rng.uniform(-1.5, 1.5) * (rng.random() < 0.9)
        w = rng.uniform(-2.0, 2.0) * 10.0 ** rng.integers(-6, 1)
        if v == 0.0 and w == 0.0:
            continue
        horizon, lane = rng.uniform(0.5, 5.0), bool(rng.random() < 0.5) and v != 0.0
        new, old = C._region(CFG, v, w, horizon, lane), ref._region(REF, v, w, horizon, lane)
        kinds.add(new[0])
        assert new == old, (v, w, horizon, lane)
    assert kinds == {"band", "ring", "sector"}


def test_the_ways_box_holds_that_of_the_exact_ranges():
    """The way's box from the ends of its headings holds the box of the exact ranges
    (:func:`ref._reach`) within 1e-9 m, on 2000 seeded ranges (wider than pi: the same)."""
    rng = np.random.default_rng(6)
    for _ in range(2000):
        v_lo, v_hi = sorted(rng.uniform(-1.2, 1.2, 2) * (rng.random() < 0.8))
        if rng.random() < 0.5:
            v_lo = max(v_lo, 0.0)
        lo = rng.uniform(-4.0, 4.0)
        hi = lo + rng.choice([0.0, rng.uniform(0.0, 0.3), rng.uniform(0.0, 4.0)])
        travel = rng.uniform(0.0, 3.0)
        new = C._reach(CFG, v_lo, v_hi, travel, lo, hi)
        old = ref._reach(REF, v_lo, v_hi, travel, lo, hi)
        assert new[0] <= old[0] + 1e-9 and new[2] <= old[2] + 1e-9, (new, old)
        assert new[1] >= old[1] - 1e-9 and new[3] >= old[3] - 1e-9, (new, old)


@pytest.mark.parametrize("seed", [0, 1, 200])
def test_a_shorter_prefix_is_the_same_numbers(seed):
    """The step's points for a shorter bound are a slice of those of a longer one: the same
    numbers as moving the shorter prefix alone."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(-4, 4, 360) + 1j * rng.uniform(-4, 4, 360)
    scan = C.Scan(t=0.0, ranges=np.abs(z), angles=np.angle(z))
    st = C.monitor_observe(CFG, C.monitor_init(), scan, (0.3, -0.2, 0.4))
    local = C._Local(st, (0.4, -0.1, 0.5))
    local.within(6.0)
    for bound in (0.5, 1.0, 2.5, 4.0, 6.0):
        short = C._Local(st, (0.4, -0.1, 0.5)).within(bound)
        assert np.array_equal(local.within(bound), short)


def _limiter_states(rng, count, v_top, w_top):
    """(v, w, the limiter's state) of seeded commands and states up to +-v_top, +-w_top, the
    rates up to the deceleration; every third at rest on the command (or on its v)."""
    for case in range(count):
        now = (rng.uniform(-v_top, v_top), rng.uniform(-w_top, w_top),
               rng.uniform(-1, 1) * CFG.a_dec, rng.uniform(-1, 1) * CFG.alpha_dec)
        v, w = rng.uniform(-v_top, v_top), rng.uniform(-w_top, w_top)
        if case % 3 == 0:
            now = (v, w * (case % 2), 0.0, 0.0)
        yield v, w, now


def test_the_ways_cheap_bounds_hold_the_exact_ones():
    """On 3000 seeded limiter states and commands (rates up to the deceleration): the distance
    bound from the state alone (:func:`C._way_reach`) is at least the way's own
    (:func:`C._way_bound`), and the hull from the channels' ends (:func:`C._way_hull`) and
    the box from the spans alone (:func:`C._spans_hull`) each hold the box of the
    footprint's corners at the way's coarse samples grown as the check grows it (the points
    outside are never kept), and the fine samples' too."""
    rng = np.random.default_rng(8)
    x0, x1, y0, y1 = CFG._box
    corners = np.array([complex(x0, y0), complex(x0, y1), complex(x1, y0), complex(x1, y1)])
    for v, w, now in _limiter_states(rng, 3000, 1.2, 1.5):
        way = C._way(CFG, v, w, now)
        assert C._way_reach(CFG, v, w, now) >= C._way_bound(CFG, way), (v, w, now)
        hull = C._way_hull(CFG, v, w, now)
        cheap = C._spans_hull(CFG, C._spans(CFG, v, w, now))
        assert hull is not None and cheap is not None, (v, w, now)
        for step in (C._COARSE * CFG.step_m, 0.5 * CFG.step_m):
            z, th, moved = C._poses(CFG, way, C._knots(way), step)
            cz = (z[:, None] + np.exp(1j * th)[:, None] * corners).ravel()
            grow = CFG.stop_margin + 0.5 * moved
            for hx0, hx1, hy0, hy1 in (hull, cheap):
                assert hx0 <= cz.real.min() - grow and hx1 >= cz.real.max() + grow, (v, w, now)
                assert hy0 <= cz.imag.min() - grow and hy1 >= cz.imag.max() + grow, (v, w, now)


def test_the_run_bound_holds_each_channels_travel():
    """On 3000 seeded limiter states and commands (rates up to the deceleration, values up to
    and beyond the chair's limits), the integral of |v| and of |w| over the way (its channels'
    knots, sampled every 0.1 ms, the absolute value's integral by the trapezoid rule: 1 um of
    slack) stays within :func:`C._run_bound` of the channel's largest |value|, and the values
    within the spans (:func:`C._spans`) at the samples."""
    import collision_dense as dense

    rng = np.random.default_rng(10)
    for v, w, now in _limiter_states(rng, 3000, 1.5, 2.0):
        v_lo, v_hi, w_lo, w_hi = C._spans(CFG, v, w, now)
        vm, wm, _ = C._spans_end(CFG, (v_lo, v_hi, w_lo, w_hi))
        for (x0, a0, target, amax, jerk, lo, hi, top) in (
                (now[0], now[2], v, CFG.a_dec, CFG.jerk, v_lo, v_hi, vm),
                (now[1], now[3], w, CFG.alpha_dec, CFG.angular_jerk, w_lo, w_hi, wm)):
            rows = C._channel(x0, a0, target, amax, jerk, CFG.latency_s)
            t = np.arange(0.0, rows[-1][0] + 1e-4, 1e-4)
            x, _ = dense._at(rows, t)
            assert x.min() >= lo - 1e-9 and x.max() <= hi + 1e-9, (v, w, now)
            run = float(np.sum(0.5 * (np.abs(x[1:]) + np.abs(x[:-1])) * np.diff(t)))
            assert run <= C._run_bound(top, amax, jerk, CFG.latency_s) + 1e-6, (v, w, now)


def test_no_box_from_the_spans_where_the_hull_is_none():
    """Where the way would need more than 1024 samples (no hull: the quick test does not pass
    a command by its boxes), the box from the spans is None too; seeded chairs of other
    limits, up to 40 m/s."""
    rng = np.random.default_rng(9)
    nones = 0
    for case in range(2000):
        cfg = C.monitor_config(load_model().limits, v_max=40.0, a_dec=rng.uniform(0.5, 3.0))
        v, w = rng.uniform(-40.0, 40.0), rng.uniform(-1.5, 1.5)
        now = (rng.uniform(-40.0, 40.0), w, 0.0, 0.0)
        hull = C._way_hull(cfg, v, w, now)
        nones += hull is None
        if hull is None:
            assert C._spans_hull(cfg, C._spans(cfg, v, w, now)) is None, (v, w, now)
    assert nones > 100, nones


def _scans(rng, count):
    """Seeded scans: a lidar's beams (the same angles again and again, as a sensor sends them),
    beams at other angles (some not finite), ranges with no returns (inf, NaN), the scan's
    origin at the axle or off it, every 7th with no return within 8 m; with the chair's pose
    at each."""
    beams = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
    for case in range(count):
        kind = case % 4
        if kind < 2:  # (the lidar's own array, or a copy of it)
            ang = beams if kind == 0 else beams.copy()
        else:
            ang = rng.uniform(-7.0, 7.0, int(rng.integers(1, 720)))
            if kind == 3:
                ang[rng.integers(0, ang.size, 3)] = np.nan
        r = rng.uniform(0.0, 9.0, ang.size)
        r[rng.random(ang.size) < 0.1] = np.inf
        r[rng.random(ang.size) < 0.05] = np.nan
        if case % 7 == 0:
            r += 8.0
        origin = (0.0, 0.0) if case % 3 else (rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3))
        pose = (rng.uniform(-50, 50), rng.uniform(-50, 50), rng.uniform(-7, 7))
        yield C.Scan(t=float(case), ranges=r, angles=ang, origin=origin), pose


def _bits(z):
    """Complex numbers as their bits, in one order (the same numbers: the same array)."""
    return np.sort_complex(z).view(np.int64)


def test_a_scan_is_stored_as_the_monitor_before_stored_it():
    """On 3000 seeded scans, each stored over the state the last one left (so the cosines and
    sines of a lidar's repeated beams are reused, and those of other angles are not), the
    stored points are those of the monitor before, bit for bit (in the order of their ranges,
    not of the distances computed from them), their distances from the axle ascending and
    within 1e-12 m of those, the nearest at hand, the axle's position and the time the
    same."""
    rng = np.random.default_rng(11)
    st = C.monitor_init()
    reused = 0
    for scan, pose in _scans(rng, 3000):
        last = st.trig
        st = C.monitor_observe(CFG, st, scan, pose)
        reused += st.trig is last
        old = ref.monitor_observe(REF, ref.monitor_init(), ref.Scan(*scan), pose)
        assert st.t == old.t and st.at == old.at, (st.t, old.t)
        assert np.array_equal(_bits(st.Z), _bits(old.Z)), scan.t
        assert np.array_equal(st.X, st.Z.real) and np.array_equal(st.Y, st.Z.imag)
        assert np.all(np.diff(st.R) >= 0.0), scan.t
        far = np.hypot(st.X - pose[0], st.Y - pose[1])
        assert np.all(np.abs(st.R - far) <= 1e-12), scan.t
        assert st.nearest == (st.R[0] if st.R.size else math.inf), scan.t
    assert reused == 750, reused  # (every scan at the beams after one at the beams)


def test_a_state_made_by_hand_has_its_points_searched():
    """A state made without its nearest point (not by :func:`C.monitor_observe`) is not taken
    for one with no point: its points are searched, the same decision as the stored scan's."""
    z = np.array([1.2 + 0.0j, 2.0 + 1.0j])
    st = C.monitor_observe(CFG, C.monitor_init(),
                           C.Scan(t=0.0, ranges=np.abs(z), angles=np.angle(z)), (0.0, 0.0, 0.0))
    by_hand = C.MonitorState(*st[:-1])
    assert by_hand.nearest == -math.inf
    for state in (st, by_hand):
        v, w, out = C.monitor_step(CFG, state, (0.0, 0.0, 0.0), 1.0, 0.0, t=0.0, v_now=1.0)
        assert out.action.value == "stop" and v == 0.0, out


@pytest.mark.parametrize("ranges", [300, 400])
def test_a_scan_of_more_or_fewer_ranges_than_angles_is_refused(ranges):
    """Ranges and angles in different numbers: one clear error, not points at other angles."""
    beams = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
    scan = C.Scan(t=0.0, ranges=np.full(ranges, 2.0), angles=beams)
    with pytest.raises(ValueError, match=f"a scan of {ranges} ranges at 360 angles"):
        C.monitor_observe(CFG, C.monitor_init(), scan, (0.0, 0.0, 0.0))


def test_the_scan_comparison_can_fail(monkeypatch):
    """Cosines kept from the last scan when its angles are as many, whatever they are (a
    sensor that turned its beams by a degree), would be caught."""
    trig = C._trig
    monkeypatch.setattr(C, "_trig", lambda last, angles: (
        last if last is not None and last[1].size == np.size(angles) else trig(last, angles)))
    beams = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
    st = C.monitor_init()
    for k in range(2):
        scan = C.Scan(t=float(k), ranges=np.full(360, 2.0), angles=beams + math.radians(k))
        st = C.monitor_observe(CFG, st, scan, (0.0, 0.0, 0.0))
    old = ref.monitor_observe(REF, ref.monitor_init(), ref.Scan(*scan), (0.0, 0.0, 0.0))
    assert not np.array_equal(_bits(st.Z), _bits(old.Z))


@pytest.mark.parametrize("few", [0, 10**6])
def test_the_quick_test_one_by_one_and_in_arrays_decides_as_before(monkeypatch, few):
    """The quick test with every step's points judged one by one in Python's numbers (``few``
    large), and with all of them in arrays (0): the decisions of the monitor before on 2000
    seeded cases."""
    monkeypatch.setattr(C, "_FEW", few)
    diff, _ = _differences(2000, seed=2031)
    assert not diff, diff[:5]


def test_the_one_by_one_comparison_can_fail(monkeypatch):
    """A one-by-one test whose region and hull were 5 cm too small would be caught."""
    monkeypatch.setattr(C, "_FEW", 10**6)
    monkeypatch.setattr(C, "_SLACK", -0.05)
    diff, _ = _differences(400)
    assert diff


def _lidar_differences(cases, seed=2041):
    """The decisions of this monitor and of the monitor before on seeded lidar scans: 360
    beams in a seeded random room (:func:`chairpilot.simulation.courses.random_room`), the
    scan stored over the last one (its beams' cosines reused), the step a little later and a
    few cm on, commands and limiter states as in :func:`_case`."""
    from chairpilot.simulation.courses import random_room
    from chairpilot.simulation.lidar import Lidar

    rng = np.random.default_rng(seed)
    diff, actions = [], {}
    st = C.monitor_init()
    for case in range(cases):
        if case % 50 == 0:
            lidar = Lidar(random_room(int(rng.integers(0, 1000))).world, noise_m=0.01,
                          seed=case)
        at = (rng.uniform(0.5, 9.5), rng.uniform(0.5, 7.5), rng.uniform(-math.pi, math.pi))
        scan = lidar.measure(float(case), at)
        st = C.monitor_observe(CFG, st, scan, at)
        old_st = ref.monitor_observe(REF, ref.monitor_init(), ref.Scan(*scan), at)
        _, _, pose, v, w, now, dt = _case(rng, case)
        mv = rng.uniform(-0.05, 0.05, 3) * (rng.random() < 0.7)
        pose = (at[0] + mv[0], at[1] + mv[1], at[2] + mv[2])
        kw = dict(t=case + dt, v_now=now[0], w_now=now[1], a_now=now[2], alpha_now=now[3])
        vo, wo, out = C.monitor_step(CFG, st, pose, v, w, **kw)
        new = (vo, wo, out.action.value, out.scale, out.clearance, out.ttc)
        vo, wo, out = ref.monitor_step(REF, old_st, pose, v, w, **kw)
        old = (vo, wo, out.action.value, out.scale, out.clearance, out.ttc)
        actions[old[2]] = actions.get(old[2], 0) + 1
        if not _same(new, old):
            diff.append((case, new, old))
    return diff, actions


def test_the_quick_test_decides_as_before_on_lidar_scans():
    """1500 seeded lidar scans of random rooms (most steps see nothing near and pass at once,
    by the nearest point, the boxes from the limiter's spans or the way's hull): v, w, the
    action, the factor, the clearance and the time to collision are exactly those of the
    monitor before the quick test, which judges every point."""
    diff, actions = _lidar_differences(1500)
    assert not diff, diff[:5]
    assert actions.get("none", 0) >= 500 and actions.get("stop", 0) >= 20, actions


def test_the_spans_box_comparison_can_fail(monkeypatch):
    """A box from the spans that held nothing (the check of the limiter's way left out when
    no point is near the command's region) would be caught."""
    monkeypatch.setattr(C, "_spans_hull", lambda config, spans: (1.0, 0.0, 1.0, 0.0))
    diff, _ = _differences(1000)
    assert diff


def test_the_nearest_point_comparison_can_fail(monkeypatch):
    """A nearest point stored 1 m farther than it is would be caught."""
    observe = C.monitor_observe

    def far(config, state, scan, pose):
        st = observe(config, state, scan, pose)
        return st._replace(nearest=st.nearest + 1.0)

    monkeypatch.setattr(C, "monitor_observe", far)
    diff, _ = _differences(1000)
    assert diff


def _bound_cases(rng, count):
    """(v, w, horizon, the limiter's state) of seeded commands: straight, nearly straight, on
    the spot, arcs about centres in and beside the footprint, beyond the chair's limits; the
    rates up to and beyond the deceleration."""
    for case in range(count):
        v = rng.uniform(-3.0, 3.0) * (case % 6 != 0)
        w = rng.uniform(-3.0, 3.0) * 10.0 ** rng.integers(-7, 1) * (case % 6 != 1)
        if case % 6 == 2:  # (a turning centre near the footprint's sides)
            w = v / rng.uniform(-0.5, 0.5)
        if v == 0.0 and w == 0.0:
            continue
        top = rng.choice([1.0, 1.0, 1.0, 1.3])
        now = (rng.uniform(-1.5, 1.5), rng.uniform(-2.0, 2.0),
               rng.uniform(-top, top) * CFG.a_dec, rng.uniform(-top, top) * CFG.alpha_dec)
        yield v, w, rng.uniform(0.3, 6.0), now


def test_the_float_bound_holds_all_the_step_looks_at():
    """On 20 000 seeded commands, horizons and limiter states, the bound of the quick pass in
    floats (:func:`C._quick_reach`) is at least the region's bound (:func:`C._region`, with
    the lane) and the way's (:func:`C._way_reach`), and inf where a rate is beyond the
    deceleration; within a billionth and 2 um of them where the region is a band or a ring;
    the way's bound it gives is that number itself."""
    rng = np.random.default_rng(13)
    kinds = {}
    for v, w, horizon, now in _bound_cases(rng, 20000):
        quick, same = C._quick_reach(CFG, v, w, horizon, now)
        way = C._way_reach(CFG, v, w, now)
        assert same == way, (v, w, now)
        if way is None:
            assert quick == math.inf, (v, w, now)
            continue
        region = C._region(CFG, v, w, horizon, v != 0.0)
        kinds[region[0]] = kinds.get(region[0], 0) + 1
        exact = max(region[-1], way)
        assert quick >= exact, (v, w, horizon, now)
        if region[0] != "sector":
            assert quick <= exact * (1.0 + 2e-9) + 2e-6, (v, w, horizon, now)
    assert min(kinds.values()) >= 1000, kinds


def _step_cases(rng, count):
    """Seeded cases of :func:`_case`, every other one with its points farther away (0 to 2 m
    more: near the float bound, where the quick pass may or may not hold)."""
    for case in range(count):
        z, *rest = _case(rng, case)
        if case % 2:
            z = z * (1.0 + rng.uniform(0.0, 2.0) / np.maximum(np.abs(z), 1e-3))
        yield (z, *rest)


def _quick_differences(monkeypatch, cases, seed=2053, shrink=0.0):
    """The decisions of the step with its quick pass in floats and without it (the full
    computation) on seeded cases: the differences, and how many passed by it (``shrink``
    [m]: the float bound made that much smaller)."""
    quick = C._quick_reach
    passed = [0]

    def full(config, v, w, horizon, now):  # (the way's bound computed again)
        return math.inf, None

    def counted(config, v, w, horizon, now):
        passed[0] += 1
        reach, way = quick(config, v, w, horizon, now)
        return reach - shrink, way

    rng = np.random.default_rng(seed)
    diff = []
    for args in _step_cases(rng, cases):
        monkeypatch.setattr(C, "_quick_reach", full)
        slow = _decide(C, CFG, *args)
        monkeypatch.setattr(C, "_quick_reach", counted)
        fast = _decide(C, CFG, *args)
        if not _same(fast, slow):
            diff.append((args[3:], fast, slow))
    return diff, passed[0]


def test_the_float_pass_decides_as_the_full_step(monkeypatch):
    """On 3000 seeded scans, commands and limiter states (half of them with their points moved
    out to near the float bound), the step with its quick pass in floats gives exactly the
    decision of the full computation (v, w, the action, the factor, the clearance, the time to
    collision), and the quick pass is tried in most of them."""
    diff, tried = _quick_differences(monkeypatch, 3000)
    assert not diff, diff[:5]
    assert tried >= 1500, tried


def test_the_float_pass_comparison_can_fail(monkeypatch):
    """A float bound 80 cm short of what the step looks at would be caught."""
    diff, _ = _quick_differences(monkeypatch, 1000, shrink=0.8)
    assert diff
