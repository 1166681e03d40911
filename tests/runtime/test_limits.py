"""runtime/limits.py: SAFETY.md S4 -- final limits on speed, acceleration, jerk and wheel speed."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.limits import (LimiterState, limit_chair_inputs, limit_velocity, limiter_init,
                            motion_limits, stop_distance, wheel_saturate)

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
