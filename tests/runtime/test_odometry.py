"""Odometry (H3): analytic lines and arcs, both updates, counter wrap."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chairpilot.runtime.model import Geometry
from chairpilot.runtime.odometry import (
    METHODS,
    OdometryState,
    body_to_wheel_rates,
    odometry_init,
    odometry_rebase,
    odometry_step,
    pose_update,
    tick_delta,
    wheel_rates_to_body,
)

G = Geometry(0.35, 0.35, 0.55, ticks_per_rev=4096, counter_bits=32)
G_ASYM = Geometry(0.3497, 0.3503, 0.5287, ticks_per_rev=10000, counter_bits=16)


def drive(geometry, per_step_r, per_step_l, n, *, dt=0.02, method="arc", start=(0, 0),
          pose=(0.0, 0.0, 0.0)):
    """Feed n frames of constant tick increments; returns the final state and last (v, w)."""
    m = 1 << geometry.counter_bits
    s = odometry_init(pose)
    right, left = start
    s, v, w = odometry_step(geometry, s, right % m, left % m, dt, method=method)
    for _ in range(n):
        right += per_step_r
        left += per_step_l
        s, v, w = odometry_step(geometry, s, right % m, left % m, dt, method=method)
    return s, v, w


def test_first_frame_only_remembers_counters():
    s, v, w = odometry_step(G, odometry_init((1.0, 2.0, 0.5)), 123, 456, 0.02)
    assert s == OdometryState(1.0, 2.0, 0.5, 123, 456)
    assert (v, w) == (0.0, 0.0)


@pytest.mark.parametrize("method", ["arc", "euler"])
def test_straight_line_is_exact(method):
    th0 = 0.7
    s, v, w = drive(G, 37, 37, 500, method=method, pose=(0.0, 0.0, th0))
    dist = 500 * 37 * math.pi * 0.35 / 4096
    assert s.x == pytest.approx(dist * math.cos(th0), abs=1e-12)
    assert s.y == pytest.approx(dist * math.sin(th0), abs=1e-12)
    assert s.theta == pytest.approx(th0, abs=1e-15)
    assert v == pytest.approx(37 * math.pi * 0.35 / 4096 / 0.02, rel=1e-12)
    assert w == 0.0


@pytest.mark.parametrize("method", ["arc", "euler"])
def test_turn_on_the_spot_keeps_position(method):
    n, k = 300, 25
    s, v, w = drive(Geometry(0.35, 0.35, 0.55), k, -k, n, method=method)
    assert math.hypot(s.x, s.y) < 1e-12
    assert s.theta == pytest.approx(n * 2 * k * math.pi * 0.35 / 4096 / 0.55, rel=1e-12)
    assert v == 0.0


def analytic_arc(geometry, kr, kl, n):
    """Closed-form pose after n periods of constant increments (a circle of radius R)."""
    c = math.pi / geometry.ticks_per_rev
    sr, sl = geometry.d_right * c * kr * n, geometry.d_left * c * kl * n
    s, th = (sr + sl) / 2, (sr - sl) / geometry.wheelbase
    radius = s / th
    return radius * math.sin(th), radius * (1 - math.cos(th)), th


def test_arc_update_is_exact_for_constant_wheel_rates():
    for geom, kr, kl in ((G, 60, 40), (G_ASYM, 91, -30), (G, 13, 57)):
        n = 2000  # several full turns for some cases
        s, _, _ = drive(geom, kr, kl, n, method="arc")
        ax, ay, ath = analytic_arc(geom, kr, kl, n)
        assert s.theta == pytest.approx(ath, rel=1e-12)
        assert math.hypot(s.x - ax, s.y - ay) < 1e-9


def test_euler_update_converges_to_the_arc_at_first_order():
    # same motion, the increments split over 1x, 4x and 16x more periods
    errs = []
    for split in (1, 4, 16):
        s, _, _ = drive(G, 64 * 16 // split, 32 * 16 // split, 50 * split, method="euler")
        ax, ay, _ = analytic_arc(G, 64 * 16, 32 * 16, 50)
        errs.append(math.hypot(s.x - ax, s.y - ay))
    assert errs[0] > 1e-3  # Euler is visibly wrong for large steps ...
    assert errs[1] / errs[0] == pytest.approx(0.25, rel=0.1)  # ... and first-order accurate
    assert errs[2] / errs[1] == pytest.approx(0.25, rel=0.1)


def test_euler_matches_paper_equation_3_3():
    x, y, th = pose_update((1.0, 2.0, 0.3), 0.01, 0.002, method="euler")
    assert (x, y, th) == (1.0 + 0.01 * math.cos(0.3), 2.0 + 0.01 * math.sin(0.3), 0.302)


def test_velocities_follow_equation_3_1():
    geom = G_ASYM
    kr, kl, dt = 120, 80, 0.02
    _, v, w = drive(geom, kr, kl, 3, dt=dt)
    wr, wl = 2 * math.pi * kr / geom.ticks_per_rev / dt, 2 * math.pi * kl / geom.ticks_per_rev / dt
    assert v == pytest.approx((geom.d_right * wr + geom.d_left * wl) / 4, rel=1e-12)
    assert w == pytest.approx((geom.d_right * wr - geom.d_left * wl) / (2 * geom.wheelbase),
                              rel=1e-12)


@given(st.floats(-2, 2), st.floats(-1.5, 1.5))
def test_wheel_rates_round_trip(v, w):
    wr, wl = body_to_wheel_rates(G_ASYM, v, w)
    v2, w2 = wheel_rates_to_body(G_ASYM, wr, wl)
    assert v2 == pytest.approx(v, abs=1e-12) and w2 == pytest.approx(w, abs=1e-12)


def test_wheel_rate_helpers_take_arrays():
    v, w = np.array([0.1, 0.5]), np.array([0.0, -1.0])
    wr, wl = body_to_wheel_rates(G, v, w)
    assert wr.shape == (2,) and wr[0] == wl[0]
    v2, w2 = wheel_rates_to_body(G, wr, wl)
    np.testing.assert_allclose(v2, v, atol=1e-12)
    np.testing.assert_allclose(w2, w, atol=1e-12)


@settings(max_examples=500)
@given(bits=st.sampled_from([16, 32]), data=st.data())
def test_tick_delta_across_the_wrap(bits, data):
    m = 1 << bits
    prev = data.draw(st.integers(0, m - 1))
    delta = data.draw(st.integers(-(m >> 1), (m >> 1) - 1))
    now = (prev + delta) % m
    assert tick_delta(now, prev, bits) == delta
    assert tick_delta(prev, now, bits) == (-delta if delta != -(m >> 1) else delta)


@pytest.mark.parametrize("bits", [16, 32])
def test_tick_delta_edges(bits):
    m = 1 << bits
    assert tick_delta(0, m - 1, bits) == 1
    assert tick_delta(m - 1, 0, bits) == -1
    assert tick_delta(5, m - 5, bits) == 10
    assert tick_delta(m - 5, 5, bits) == -10


def test_tick_delta_refuses_other_widths():
    with pytest.raises(ValueError, match="16 or 32"):
        tick_delta(1, 0, 24)


@settings(max_examples=200, deadline=None)
@given(bits=st.sampled_from([16, 32]), start_offset=st.integers(-3000, 3000),
       kr=st.integers(-400, 400), kl=st.integers(-400, 400))
def test_odometry_identical_across_the_wrap(bits, start_offset, kr, kl):
    """Driving across the counter wrap (forwards or backwards) gives the same pose as without."""
    geom = Geometry(0.35, 0.35, 0.55, ticks_per_rev=4096, counter_bits=bits)
    m = 1 << bits
    near_wrap = (m + start_offset, m - start_offset)
    a, _, _ = drive(geom, kr, kl, 20, start=near_wrap)
    b, _, _ = drive(geom, kr, kl, 20, start=(m // 4, m // 4))
    assert (a.x, a.y, a.theta) == pytest.approx((b.x, b.y, b.theta), abs=1e-12)


def test_bad_arguments_are_refused():
    s = odometry_step(G, odometry_init(), 0, 0, 0.02)[0]
    with pytest.raises(ValueError, match="method"):
        odometry_step(G, s, 1, 1, 0.02, method="rk4")
    with pytest.raises(ValueError, match="dt"):
        odometry_step(G, s, 1, 1, 0.0)


def test_rebase_discards_the_jump_keeps_the_pose():
    s, _, _ = drive(G, 100, 100, 10)
    jump = 1 << 24  # a bit flip in the right counter
    r = s.ticks_right + jump
    rebased = odometry_rebase(s, r, s.ticks_left)
    assert rebased.pose == s.pose and (rebased.ticks_right, rebased.ticks_left) == (
        r, s.ticks_left)
    # the next increment is measured from the jumped counter: exactly a normal step
    a, v_a, w_a = odometry_step(G, rebased, r + 100, s.ticks_left + 100, 0.02)
    b, v_b, w_b = odometry_step(G, s, s.ticks_right + 100, s.ticks_left + 100, 0.02)
    assert a.pose == b.pose and (v_a, w_a) == (v_b, w_b) and w_a == 0.0


# --------------------------------------------------------------------------- one chair or a batch

def _bits(x):
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("method", METHODS)
def test_batched_pose_update_equals_the_float_update_bit_for_bit(method):
    """ops=BATCH on (N,) arrays gives each chair the bits of its float update: turns, straight
    runs (dth exactly 0), tiny turns on either side of the sinc cut-off, batches that are all
    straight or all turning."""
    from chairpilot.runtime.numerics import BATCH, SINC_CUTOFF

    rng = np.random.default_rng(8)
    n = 3000
    pose = tuple(rng.normal(0, 5, (3, n)))
    ds = rng.normal(0, 0.03, n)
    dth = np.concatenate([rng.normal(0, 0.05, n // 3), np.zeros(n // 3),
                          rng.uniform(-4, 4, n - 2 * (n // 3)) * SINC_CUTOFF])
    for sel in (slice(None), slice(n // 3, 2 * (n // 3)), slice(0, n // 3)):
        p = tuple(c[sel] for c in pose)
        got = pose_update(p, ds[sel], dth[sel], method=method, ops=BATCH)
        want = np.array([pose_update((a, b, c), d, e, method=method)
                         for a, b, c, d, e in zip(*p, ds[sel], dth[sel])]).T
        assert np.array_equal(_bits(got), _bits(want))


def test_pose_update_straight_run_is_exact_in_a_batch():
    from chairpilot.runtime.numerics import BATCH

    x, y, th = pose_update((np.zeros(2), np.zeros(2), np.array([0.0, math.pi / 2])),
                           np.array([1.0, 2.0]), np.zeros(2), ops=BATCH)
    assert x[0] == 1.0 and y[0] == 0.0 and th.tolist() == [0.0, math.pi / 2]
    assert y[1] == 2.0
