"""Kanayama's tracking law: error frame, law, linearisation, Lyapunov."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chairpilot.runtime.model import TrackerGains
from chairpilot.runtime.tracker import (error_dynamics, linearised_poles, lyapunov, tracker_step,
                             tracking_error, wrap_angle)

PAPER = TrackerGains(kx=1.0, ky=3.0, ktheta=2.0)


@pytest.mark.parametrize("a, expected", [
    (0.0, 0.0), (math.pi, math.pi), (-math.pi, math.pi), (3 * math.pi, math.pi),
    (-3 * math.pi, math.pi), (2 * math.pi + 0.3, 0.3), (-2 * math.pi - 0.3, -0.3),
    (math.pi + 1e-9, -math.pi + 1e-9),
])
def test_wrap_angle_range_is_half_open(a, expected):
    w = wrap_angle(a)
    assert -math.pi < w <= math.pi
    assert w == pytest.approx(expected, abs=1e-12)


def test_error_is_expressed_in_the_chair_frame():
    # chair at (1, 2) heading +y; the reference 1 m further along +y is straight ahead
    assert tracking_error((1.0, 2.0, math.pi / 2), (1.0, 3.0, math.pi / 2)) == \
        pytest.approx((1.0, 0.0, 0.0), abs=1e-12)
    # a reference at -x of a chair heading +y lies to its left (y_e > 0)
    xe, ye, the = tracking_error((0.0, 0.0, math.pi / 2), (-0.5, 0.0, math.pi / 2))
    assert (xe, ye, the) == pytest.approx((0.0, 0.5, 0.0), abs=1e-12)


def test_heading_error_is_wrapped():
    _, _, the = tracking_error((0.0, 0.0, 2 * math.pi - 0.1), (0.0, 0.0, 0.1))
    assert the == pytest.approx(0.2, abs=1e-12)
    _, _, the = tracking_error((0.0, 0.0, 0.0), (0.0, 0.0, -math.pi))
    assert the == pytest.approx(math.pi)


def test_pose_may_be_an_object_with_attributes():
    class P:
        x, y, theta = 1.0, 1.0, 0.0
    assert tracking_error(P(), (2.0, 1.0, 0.0)) == pytest.approx((1.0, 0.0, 0.0))


def test_law_at_zero_error_is_the_feedforward():
    assert tracker_step(PAPER, (3.0, 4.0, 1.0), (3.0, 4.0, 1.0, 0.7, -0.2)) == \
        pytest.approx((0.7, -0.2))


def test_law_formula_against_hand_values():
    # x_e = 0.1, y_e = 0.05, theta_e = 0.2 with the chair at the origin heading +x
    v, w = tracker_step(PAPER, (0.0, 0.0, 0.0), (0.1, 0.05, 0.2, 0.5, 0.1))
    assert v == pytest.approx(0.5 * math.cos(0.2) + 1.0 * 0.1)
    assert w == pytest.approx(0.1 + 0.5 * (3.0 * 0.05 + 2.0 * math.sin(0.2)))


def _chair_from_error(e, ref_pose):
    """The chair pose whose tracking error to ref_pose is e (inverse of (3.4))."""
    xr, yr, thr = ref_pose
    th = thr - e[2]
    c, s = math.cos(th), math.sin(th)
    return (xr - (c * e[0] - s * e[1]), yr - (s * e[0] + c * e[1]), th)


def _unicycle(pose, v, w, h):
    """Exact constant-(v, w) motion over h (chord form, no cancellation for small w)."""
    x, y, th = pose
    a = 0.5 * w * h
    chord = v * h * (math.sin(a) / a if abs(a) > 1e-8 else 1.0 - a * a / 6.0)
    return (x + chord * math.cos(th + a), y + chord * math.sin(th + a), th + w * h)


def _error_rate_from_kinematics(gains, e, v_r, w_r, h=1e-6):
    """d/dt of the error when chair and reference both move as unicycles (no error model)."""
    ref = (0.3, -0.2, 0.4)
    chair = _chair_from_error(e, ref)
    v, w = tracker_step(gains, chair, (*ref, v_r, w_r))
    plus = tracking_error(_unicycle(chair, v, w, h), _unicycle(ref, v_r, w_r, h))
    minus = tracking_error(_unicycle(chair, v, w, -h), _unicycle(ref, v_r, w_r, -h))
    return np.array([(p - m) / (2 * h) for p, m in zip(plus, minus)])


@pytest.mark.parametrize("gains", [PAPER, TrackerGains(2.0, 5.0, 1.0), TrackerGains(0.5, 1.0, 3.0)])
@pytest.mark.parametrize("v_r", [0.3, 0.5, 1.2])
def test_linearisation_matches_numerical_jacobian_of_the_closed_loop(gains, v_r):
    d = 1e-4
    J = np.zeros((3, 3))
    for j in range(3):
        ep, em = np.zeros(3), np.zeros(3)
        ep[j], em[j] = d, -d
        J[:, j] = (_error_rate_from_kinematics(gains, ep, v_r, 0.0)
                   - _error_rate_from_kinematics(gains, em, v_r, 0.0)) / (2 * d)
    eig = np.sort_complex(np.linalg.eigvals(J))
    expected = np.sort_complex(np.array(linearised_poles(gains, v_r)))
    assert np.allclose(eig, expected, atol=1e-4)
    # the claims of the tracking law's linearisation, read off the numerical eigenvalues
    real = [e for e in eig if abs(e.imag) < 1e-6 and abs(e.real + gains.kx) < 1e-4]
    assert real, f"no pole at -K_x among {eig}"
    pair = [e for e in eig if not (abs(e.imag) < 1e-6 and abs(e.real + gains.kx) < 1e-4)]
    wn = math.sqrt(abs(pair[0] * pair[1]))
    zeta = -(pair[0] + pair[1]).real / (2 * wn)
    assert wn == pytest.approx(v_r * math.sqrt(gains.ky), rel=1e-4)
    assert zeta == pytest.approx(gains.ktheta / (2 * math.sqrt(gains.ky)), rel=1e-4)


def test_paper_gains_give_damping_058():
    p = linearised_poles(PAPER, 0.5)
    pair = p[1:]
    wn = abs(pair[0])
    assert -pair[0].real / wn == pytest.approx(0.58, abs=0.005)
    assert p[0] == -PAPER.kx


def test_error_model_agrees_with_kinematics_away_from_zero():
    e = (0.3, -0.4, 0.9)
    assert np.allclose(error_dynamics(PAPER, e, 0.5, 0.3),
                       _error_rate_from_kinematics(PAPER, e, 0.5, 0.3), atol=1e-6)


def _simulate_lyapunov(gains, e0, ref_w, *, v_r=0.5, T=20.0, h=0.005):
    """Chair (ideal drive: v = v_t, w = w_t) following a reference unicycle; V at each step."""
    ref = (0.0, 0.0, 0.0)
    chair = _chair_from_error(e0, ref)
    values = []
    for k in range(int(T / h)):
        w_r = ref_w(k * h)
        e = tracking_error(chair, ref)
        values.append(lyapunov(gains, e))
        v, w = tracker_step(gains, chair, (*ref, v_r, w_r))
        chair, ref = _unicycle(chair, v, w, h), _unicycle(ref, v_r, w_r, h)
    return np.array(values)


@pytest.mark.parametrize("seed", range(6))
def test_lyapunov_function_decreases_along_simulated_trajectories(seed):
    rng = np.random.default_rng(seed)
    e0 = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-2.5, 2.5))
    amp = rng.uniform(0.0, 0.6)
    V = _simulate_lyapunov(PAPER, e0, lambda t: amp * math.sin(0.7 * t))
    dV = np.diff(V)
    # small steps of an exact unicycle: V never increases beyond the discretisation error
    assert np.max(dV) <= 1e-6 * max(V[0], 1e-3)
    assert V[-1] < 0.05 * V[0]


def test_lyapunov_rate_has_the_closed_form():
    # dV/dt = -K_x x_e^2 - v_r K_theta sin^2(theta_e) / K_y
    for e in [(0.2, -0.1, 0.5), (-0.5, 0.4, -1.2), (0.0, 0.3, 2.0)]:
        de = error_dynamics(PAPER, e, 0.6, 0.25)
        dV = e[0] * de[0] + e[1] * de[1] + math.sin(e[2]) * de[2] / PAPER.ky
        assert dV == pytest.approx(-PAPER.kx * e[0] ** 2
                                   - 0.6 * PAPER.ktheta * math.sin(e[2]) ** 2 / PAPER.ky)


# --------------------------------------------------------------------------- one chair or a batch

def _bits(x):
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64)


@pytest.mark.parametrize("gains", [PAPER, TrackerGains(0.7, 9.0, 0.4)])
def test_batched_tracker_equals_the_float_tracker_bit_for_bit(gains):
    """ops=BATCH on (N,) arrays gives, per chair, the bits of the chair's float step -- also
    where the heading error is exactly +-pi (the wrap convention) or a multiple of 2 pi."""
    from chairpilot.runtime.numerics import BATCH

    rng = np.random.default_rng(5)
    n = 4000
    x, y = rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)
    th = np.concatenate([rng.normal(0, 8, n - 8), [0.0, -0.0, math.pi, -math.pi, 3 * math.pi,
                                                    -math.pi, 2 * math.pi, 1e4]])
    ref = (1.5, -2.5, 0.25, 0.6, -0.3)
    ref_pi = (1.5, -2.5, math.pi, 0.6, -0.3)  # theta_r - theta = +-pi exactly for theta = 0, 2pi
    for r in (ref, ref_pi):
        got = tracker_step(gains, (x, y, th), r, ops=BATCH)
        err = tracking_error((x, y, th), r, ops=BATCH)
        want = np.array([tracker_step(gains, (a, b, c), r) for a, b, c in zip(x, y, th)]).T
        want_err = np.array([tracking_error((a, b, c), r) for a, b, c in zip(x, y, th)]).T
        assert np.array_equal(_bits(got), _bits(want))
        assert np.array_equal(_bits(err), _bits(want_err))
    # references per chair broadcast too
    refs = rng.normal(0, 3, (5, n))
    got = tracker_step(gains, (x, y, th), tuple(refs), ops=BATCH)
    want = np.array([tracker_step(gains, (a, b, c), tuple(refs[:, i]))
                     for i, (a, b, c) in enumerate(zip(x, y, th))]).T
    assert np.array_equal(_bits(got), _bits(want))


def test_heading_error_of_exactly_pi_is_pi_in_a_batch_too():
    from chairpilot.runtime.numerics import BATCH

    th = np.array([0.0, 2 * math.pi, -2 * math.pi])
    _, _, the = tracking_error((np.zeros(3), np.zeros(3), th), (0.0, 0.0, math.pi), ops=BATCH)
    assert np.all(the == math.pi)
    _, _, the = tracking_error((np.zeros(3), np.zeros(3), th), (0.0, 0.0, -math.pi), ops=BATCH)
    assert np.all(the == math.pi)
