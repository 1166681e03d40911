"""runtime/limits.py: S4 -- final limits on speed, acceleration, jerk and wheel speed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from chairpilot.runtime.limits import (LimiterState, limit_chair_inputs, limit_velocity, limiter_init,
                            limiter_track, motion_limits, stop_distance, wheel_saturate)

TS = 0.02
REL = 1e-9  # floating-point slack on every bound


@pytest.fixture(scope="module")
def lim(paper_model):
    return motion_limits(paper_model.limits, paper_model.geometry)


def _run(lim, targets, *, scales=None, state=None):
    s = state or limiter_init()
    v, w = [s.v], [s.w]
    for k, (vt, wt) in enumerate(targets):
        sc = 1.0 if scales is None else scales[k]
        a, b, s = limit_velocity(lim, s, vt, wt, TS, scale=sc)
        v.append(a)
        w.append(b)
    return np.array(v), np.array(w), s


def _assert_within(lim, v, w):
    a, al = np.diff(v) / TS, np.diff(w) / TS
    j, jw = np.diff(a) / TS, np.diff(al) / TS
    assert np.all(np.isfinite(v)) and np.all(np.isfinite(w))
    assert np.max(np.abs(v)) <= lim.v_max * (1 + REL)
    assert np.max(np.abs(w)) <= lim.w_max * (1 + REL)
    assert np.max(np.abs(v) + np.abs(w) * lim.half_track) <= lim.wheel_speed_max * (1 + REL)
    assert np.max(np.abs(a)) <= lim.a_max * (1 + 1e-7)
    assert np.max(np.abs(al)) <= lim.alpha_max * (1 + 1e-7)
    # the jerk of a finite difference of a finite difference: round-off is amplified by 1/T^2
    assert np.max(np.abs(j)) <= lim.jerk_max * (1 + 1e-6) + 1e-6
    assert np.max(np.abs(jw)) <= lim.angular_jerk_max * (1 + 1e-6) + 1e-6


def test_1e5_random_controller_outputs_all_commands_inside_every_limit(lim, paper_model):
    rng = np.random.default_rng(1)
    n = 100_000
    # piecewise-constant requests (so the limiter reaches its bounds), white noise, and
    # NaN / +-Inf / absurd values mixed in; the reduced-speed scale toggles too
    held = np.repeat(rng.normal(0.0, 2.0, size=(n // 25 + 1, 2)), 25, axis=0)[:n]
    noise = rng.normal(0.0, 3.0, size=(n, 2))
    tgt = np.where(rng.random((n, 1)) < 0.3, noise, held)
    special = rng.random((n, 2)) < 0.02
    tgt[special] = rng.choice([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e6], size=special.sum())
    scales = np.where((np.arange(n) // 2000) % 2 == 0, 1.0, 0.5)
    v, w, _ = _run(lim, tgt, scales=scales)
    _assert_within(lim, v, w)
    assert np.max(np.abs(v)) > 0.99 * lim.v_max  # the limits were actually reached
    assert np.max(np.abs(v) + np.abs(w) * lim.half_track) > 0.97 * lim.wheel_speed_max

    # and the chair inputs after the compensator: random, NaN, Inf, huge
    u = rng.normal(0.0, 5.0, size=(n, 2))
    bad = rng.random((n, 2)) < 0.02
    u[bad] = rng.choice([np.nan, np.inf, -np.inf, 1e300], size=bad.sum())
    umax = np.array(paper_model.limits.u_max)
    out = np.array([limit_chair_inputs(x, umax) for x in u])
    assert np.all(np.isfinite(out))
    assert np.all(np.abs(out) <= umax)
    ok = ~bad.any(axis=1) & np.all(np.abs(u) <= umax, axis=1)
    np.testing.assert_array_equal(out[ok], u[ok])  # inputs in range pass unchanged


@settings(max_examples=300, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50))
def test_wheel_saturation_keeps_curvature_and_uses_the_largest_factor(v, w):
    h, wmax = 0.275, 1.6
    vs, ws = wheel_saturate(v, w, half_track=h, wheel_speed_max=wmax, v_max=1.2, w_max=1.5)
    assert abs(vs * w - ws * v) <= 1e-9 * (1 + abs(v) + abs(w)) ** 2  # same direction (v, w)
    assert vs * v >= 0 and ws * w >= 0
    assert abs(vs) <= 1.2 * (1 + REL) and abs(ws) <= 1.5 * (1 + REL)
    assert abs(vs) + abs(ws) * h <= wmax * (1 + REL)
    if (vs, ws) != (v, w):  # scaled down: some limit is active (not scaled more than needed)
        active = max(abs(vs) / 1.2, abs(ws) / 1.5, (abs(vs) + abs(ws) * h) / wmax)
        assert active == pytest.approx(1.0, rel=1e-9)


def test_limiter_output_converges_to_the_curvature_preserving_target(lim):
    # a request far beyond the rim limit, turning: the chair gets the same curvature, slower
    v, w, s = _run(lim, [(3.0, 3.0)] * 400)
    vs, ws = wheel_saturate(3.0, 3.0, half_track=lim.half_track,
                            wheel_speed_max=lim.wheel_speed_max, v_max=lim.v_max,
                            w_max=lim.w_max)
    assert v[-1] == pytest.approx(vs, abs=1e-9) and w[-1] == pytest.approx(ws, abs=1e-9)
    assert w[-1] / v[-1] == pytest.approx(1.0, rel=1e-9)
    _assert_within(lim, v, w)


def test_step_request_is_reached_without_overshoot(lim):
    v, w, _ = _run(lim, [(0.7, -0.4)] * 300)
    assert v[-1] == pytest.approx(0.7, abs=1e-9) and w[-1] == pytest.approx(-0.4, abs=1e-9)
    assert np.max(v) <= 0.7 + 1e-9 and np.min(w) >= -0.4 - 1e-9
    assert np.all(np.diff(v) >= -1e-12)  # monotone approach


def test_nan_request_means_stop(lim):
    v, w, s = _run(lim, [(1.0, 1.0)] * 200)
    v2, w2, _ = _run(lim, [(math.nan, math.nan)] * 300, state=s)
    assert abs(v2[-1]) < 1e-9 and abs(w2[-1]) < 1e-9
    _assert_within(lim, np.concatenate([v, v2[1:]]), np.concatenate([w, w2[1:]]))


def test_reduced_speed_scale(lim):
    v, w, s = _run(lim, [(1.2, 0.0)] * 200)
    v2, _, _ = _run(lim, [(1.2, 0.0)] * 200, scales=[0.5] * 200, state=s)
    assert v2[-1] == pytest.approx(0.6, abs=1e-9)
    assert np.max(np.abs(np.diff(v2))) / TS <= lim.a_max * (1 + 1e-7)  # slowed at a_max


@pytest.mark.parametrize("a", [0.0, 0.05, 0.08, 0.3, 0.8, -0.55])
def test_stop_distance_equals_the_jerk_limited_ramp(a):
    jerk, x, acc = 4.0, 0.0, a
    while acc != 0.0:  # ramp |a| down by jerk*T per period, clipped at zero
        acc = max(acc - jerk * TS, 0.0) if acc > 0 else min(acc + jerk * TS, 0.0)
        x += acc * TS
    assert stop_distance(a, TS, jerk) == pytest.approx(x, abs=1e-12)


def test_limiter_state_is_explicit(lim):
    s0 = LimiterState(0.5, 0.2, 0.1, -0.3)
    first = limit_velocity(lim, s0, 1.0, 0.0, TS)
    again = limit_velocity(lim, s0, 1.0, 0.0, TS)
    assert first == again  # pure: same inputs, same outputs


# --------------------------------------------------------------------------- one chair or a batch

def _bits(x):
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64)


def _limit_both(lim, batch, states, target, scale):
    """One period for a batch (ops=BATCH) and for each of its chairs alone (floats); asserts
    the same bits for every output and state field. Returns the new (batch, states)."""
    from chairpilot.runtime.numerics import BATCH

    v, w, batch = limit_velocity(lim, batch, target[:, 0], target[:, 1], TS, scale=scale,
                                 ops=BATCH)
    out = []
    for i, s in enumerate(states):
        sc = float(scale[i]) if np.ndim(scale) else scale
        vi, wi, s = limit_velocity(lim, s, target[i, 0], target[i, 1], TS, scale=sc)
        assert _bits(v[i]) == _bits(vi) and _bits(w[i]) == _bits(wi), i
        out.append(s)
    for f in LimiterState._fields:
        assert np.array_equal(_bits(getattr(batch, f)), _bits([getattr(s, f) for s in out])), f
    return batch, out


def test_batched_limiter_equals_the_float_limiter_bit_for_bit(lim, monkeypatch):
    """ops=BATCH on (N,) arrays gives, per chair and period, the bits of the chair's float step:
    held targets in every direction beyond the wheel diamond, noise, NaN, Inf and huge targets
    (jerk, acceleration and wheel branches), a per-chair reduced-speed ``scale`` and a scalar
    one, states left by the stop ramp (limiter_track), and chairs at the corner of the reduced
    box where the preferred accelerations are infeasible (the bisection)."""
    import chairpilot.runtime.limits as limits
    from chairpilot.runtime.numerics import BATCH

    bisected = []
    bisect = limits._bisect

    def spy(*args):
        pv, pw = bisect(*args)
        if args[-1] is BATCH:
            bisected.append(int(np.sum((pv != args[4]) | (pw != args[5]))))
        return pv, pw

    monkeypatch.setattr(limits, "_bisect", spy)
    rng = np.random.default_rng(12)
    n = 128
    states = [limiter_init() for _ in range(n)]
    batch = limiter_init(batch_shape=(n,))
    scale_held = np.ones(n)
    for k in range(500):
        if k % 15 == 0:
            ang, r = rng.uniform(0, 2 * np.pi, n), rng.uniform(0.3, 3.0, n)
            held = np.column_stack([r * np.cos(ang), r * np.sin(ang) / lim.half_track])
        if k % 100 == 0:
            scale_held = rng.choice([1.0, 0.8, 0.5], n)
        target = np.where(rng.random((n, 1)) < 0.2, rng.normal(0, 2.0, (n, 2)), held)
        target[rng.random(n) < 0.02, 0] = np.nan
        target[rng.random(n) < 0.01, 1] = rng.choice([np.inf, -np.inf, 1e300, -1e7])
        if k % 97 == 96:  # a stop ramp overrides the output: the box may shrink under it
            v_set, w_set = batch.v * 0.9, batch.w * 0.9
            batch = limiter_track(batch, v_set, w_set, TS)
            states = [limiter_track(s, float(a), float(b), TS)
                      for s, a, b in zip(states, v_set, w_set)]
            continue
        batch, states = _limit_both(lim, batch, states, target, scale_held if k % 7 else 0.7)
    # at the corner of the half-speed box (v at its limit, w turning up into the wheel
    # diamond): the preferred accelerations leave the feasible set, the ramp-down does not
    m = 64
    corner = np.array([-0.6, -0.514, -0.114, -2.0]) + rng.normal(0, 1e-3, (m, 4))
    corner[:, 0] = np.maximum(corner[:, 0], -0.6)
    batch = LimiterState(*(corner[:, j].copy() for j in range(4)))
    states = [LimiterState(*map(float, row)) for row in corner]
    for _ in range(20):
        target = np.array([0.19, -8.9]) + rng.normal(0, 0.05, (m, 2))
        batch, states = _limit_both(lim, batch, states, target, 0.5)
    assert sum(bisected) >= 5  # the bisection moved those chairs' accelerations
    assert np.max(np.abs(batch.v)) <= 0.5 * lim.v_max * (1 + REL)


def test_batched_limiter_keeps_a_chair_in_step_however_the_others_behave(lim):
    """Chair 0 gets the same targets in two batches whose other chairs differ: its outputs
    are the same bits (no reduction or guard leaks across the batch)."""
    from chairpilot.runtime.numerics import BATCH

    rng = np.random.default_rng(3)
    a_state = b_state = limiter_init(batch_shape=(3,))
    for _ in range(300):
        t0 = rng.normal(0, 1.5, 2)
        ta = np.array([t0, [0.1, 0.0], [0.1, 0.0]])
        tb = np.array([t0, rng.normal(0, 5.0, 2), [np.nan, np.inf]])
        va, wa, a_state = limit_velocity(lim, a_state, ta[:, 0], ta[:, 1], TS, ops=BATCH)
        vb, wb, b_state = limit_velocity(lim, b_state, tb[:, 0], tb[:, 1], TS, ops=BATCH)
        assert _bits(va[0]) == _bits(vb[0]) and _bits(wa[0]) == _bits(wb[0])


def test_batched_wheel_saturation_and_stop_distance_equal_the_float_ones(lim):
    from chairpilot.runtime.numerics import BATCH

    rng = np.random.default_rng(4)
    v, w = rng.normal(0, 2, 500), rng.normal(0, 3, 500)
    v[:4], w[:4] = (0.0, -0.0, 5.0, 0.0), (0.0, 2.0, 0.0, -0.0)
    got = wheel_saturate(v, w, half_track=lim.half_track, wheel_speed_max=lim.wheel_speed_max,
                         v_max=lim.v_max, w_max=lim.w_max, ops=BATCH)
    want = np.array([wheel_saturate(a, b, half_track=lim.half_track,
                                    wheel_speed_max=lim.wheel_speed_max, v_max=lim.v_max,
                                    w_max=lim.w_max) for a, b in zip(v, w)]).T
    assert np.array_equal(_bits(got), _bits(want))
    a = rng.normal(0, 1, 500)
    assert np.array_equal(_bits(stop_distance(a, TS, 4.0, ops=BATCH)),
                          _bits([stop_distance(x, TS, 4.0) for x in a]))


def test_batch_limiter_init_and_state_shape():
    s = limiter_init(0.2, -0.1, batch_shape=(4,))
    assert s.v.shape == s.alpha.shape == (4,)
    assert s.v.tolist() == [0.2] * 4 and s.w.tolist() == [-0.1] * 4
    assert limiter_init() == LimiterState(0.0, 0.0, 0.0, 0.0)
