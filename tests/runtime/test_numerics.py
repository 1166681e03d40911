"""chairpilot.runtime.numerics: the one wrap_angle, the one sinc, and the ops namespaces (one chair, batch)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chairpilot.runtime.numerics import (BATCH, OPS_FUNCTIONS, SCALAR, SINC_CUTOFF, TWO_PI, ops_namespace,
                              sinc, wrap_angle)


def bits(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64)


def scalar_map(f, xs):
    return np.array([f(float(x)) for x in np.ravel(xs)]).reshape(np.shape(xs))


# angles around the wrap and the integer multiples of pi, far ones, zeros of both signs
EDGES = np.array([0.0, -0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, TWO_PI, -TWO_PI,
                  np.nextafter(math.pi, 4), np.nextafter(-math.pi, -4), 1e3 * math.pi,
                  -7.0 * math.pi, 1e300, -1e300, 5e-324])


def test_wrap_convention_is_minus_pi_excluded_pi_included_for_both_systems():
    for a in (math.pi, -math.pi, 3 * math.pi, -3 * math.pi):
        assert wrap_angle(a) == math.pi
        assert wrap_angle(np.array([a]), BATCH)[0] == math.pi
    w = wrap_angle(EDGES, BATCH)
    assert np.all((w > -math.pi) & (w <= math.pi))


def test_wrap_of_a_batch_is_the_wrap_of_each_float_bit_for_bit():
    rng = np.random.default_rng(0)
    a = np.concatenate([EDGES, rng.normal(0, 5, 3000), rng.normal(0, 1e4, 500),
                        np.round(rng.normal(0, 20, 500)) * math.pi])
    assert np.array_equal(bits(wrap_angle(a, BATCH)), bits(scalar_map(wrap_angle, a)))


def test_wrap_is_exact():
    """a - wrap(a) is exactly an integer multiple of the float 2 pi: no rounding at all."""
    from fractions import Fraction

    a = np.random.default_rng(1).normal(0, 30, 300)
    for x, w in zip(a, wrap_angle(a, BATCH)):
        n = (Fraction(float(x)) - Fraction(float(w))) / Fraction(TWO_PI)
        assert n.denominator == 1, x


def test_sinc_batch_equals_floats_bit_for_bit_also_around_the_cut_off():
    rng = np.random.default_rng(2)
    c = SINC_CUTOFF
    a = np.concatenate([[0.0, -0.0, c, -c, np.nextafter(c, 0), np.nextafter(-c, 0), 1e-300],
                        rng.normal(0, 1e-4, 1000), rng.normal(0, 3, 1000)])
    assert np.array_equal(bits(sinc(a, BATCH)), bits(scalar_map(sinc, a)))
    # all small, none small: the guarded branches give the same bits as the mixed batch
    small, large = a[np.abs(a) < c], a[np.abs(a) >= c]
    assert np.array_equal(bits(sinc(small, BATCH)), bits(sinc(a, BATCH)[np.abs(a) < c]))
    assert np.array_equal(bits(sinc(large, BATCH)), bits(sinc(a, BATCH)[np.abs(a) >= c]))


def test_sinc_values():
    assert sinc(0.0) == 1.0
    assert sinc(math.pi) == pytest.approx(0.0, abs=1e-16)
    assert sinc(0.5) == math.sin(0.5) / 0.5
    # the Taylor branch joins sin(a)/a to round-off at the cut-off
    c = SINC_CUTOFF
    assert sinc(np.nextafter(c, 0)) == pytest.approx(math.sin(c) / c, rel=2e-16)
    assert sinc(1e-5) == pytest.approx(math.sin(1e-5) / 1e-5, rel=2e-16)


def test_numpy_sin_and_cos_give_the_bits_of_math():
    """The premise of the bit-for-bit batch: numpy's float64 sin/cos are libm's on this
    platform (strided arrays too, as the kernels see them)."""
    a = np.random.default_rng(3).normal(0, 10, (4000, 3))
    for f, g in ((np.sin, math.sin), (np.cos, math.cos), (np.sqrt, math.sqrt)):
        col = np.abs(a[:, 1]) if f is np.sqrt else a[:, 1]
        assert np.array_equal(bits(f(col)), bits(scalar_map(g, col))), f.__name__


@pytest.mark.parametrize("name", sorted(OPS_FUNCTIONS))
def test_both_namespaces_agree_elementwise(name):
    rng = np.random.default_rng(4)
    x, y, z = rng.normal(0, 2, (3, 200))
    x[:3] = (0.0, -0.0, 2.5)
    s_ops, b_ops = getattr(SCALAR, name), getattr(BATCH, name)
    if name in ("any", "all", "not_"):
        c = x > 0
        want = [s_ops(bool(v)) for v in c]
        got = [b_ops(np.array([v]))[0] if name == "not_" else b_ops(np.array([v])) for v in c]
        assert [bool(v) for v in got] == [bool(v) for v in want]
        return
    if name == "where":
        got, want = b_ops(x > y, x, y), [s_ops(a > b, a, b) for a, b in zip(x, y)]
    elif name == "clip":
        lo, hi = np.minimum(y, z), np.maximum(y, z)
        got, want = b_ops(x, lo, hi), [s_ops(a, b, c) for a, b, c in zip(x, lo, hi)]
    elif name in ("copysign", "remainder"):
        b = np.abs(y) + 0.5 if name == "remainder" else y
        got, want = b_ops(x, b), [s_ops(a, c) for a, c in zip(x, b)]
    elif name in ("sqrt", "floor"):  # (the kernels take them of values >= +0 only;
        # math.floor gives an int, so floor(-0.0) loses the sign of zero)
        got, want = b_ops(np.abs(x)), [s_ops(a) for a in np.abs(x)]
    else:
        got, want = b_ops(x), [s_ops(a) for a in x]
    assert np.array_equal(bits(np.asarray(got, float)), bits(np.asarray(want, float)))


def test_real_or_zero_turns_nan_and_non_numbers_into_zero():
    assert SCALAR.real_or_zero(float("nan")) == 0.0
    assert SCALAR.real_or_zero(None) == 0.0 and SCALAR.real_or_zero("x") == 0.0
    assert SCALAR.real_or_zero(np.float32(1.5)) == 1.5
    assert SCALAR.real_or_zero(math.inf) == math.inf
    assert BATCH.real_or_zero([np.nan, 1.0, -np.inf]).tolist() == [0.0, 1.0, -np.inf]


def test_ops_namespace_refuses_missing_and_unknown_functions():
    fns = {k: getattr(SCALAR, k) for k in OPS_FUNCTIONS}
    assert ops_namespace("copy", "a copy", **fns).where(True, 1, 2) == 1
    with pytest.raises(TypeError, match="missing \\['where'\\]"):
        ops_namespace("bad", "", **{k: f for k, f in fns.items() if k != "where"})
    with pytest.raises(TypeError, match="unknown \\['tanh'\\]"):
        ops_namespace("bad", "", tanh=math.tanh, **fns)
