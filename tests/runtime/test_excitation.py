"""chairpilot.runtime.excitation: both inputs excited, uncorrelated, in band, within the amplitude, and
sign-alternating so that the chair comes back to where it started."""

from __future__ import annotations

import math

import numpy as np
import pytest

from chairpilot.runtime.excitation import (BAND, INTEGRAL_BOUND_S, SIGNALS, ExcitationError,
                                band_power_fraction, cross_correlation_peak, excitation_signal,
                                integral_peak)
from chairpilot.runtime.lti import c2d_zoh, mimo_tf_to_ss

TS = 0.02
AMP = (0.4, 0.3)
#: smallest share of each input's power inside 0.1-10 rad/s (a random binary signal spends the
#: rest just above 10 rad/s: its power is down 3 dB at 11 rad/s; measured 0.61, 0.88, 0.996)
BAND_SHARE = {"prbs": 0.5, "steps": 0.8, "multisine": 0.95}


def _signal(kind, seed=0, duration=60.0):
    return excitation_signal(kind, duration=duration, ts=TS, amplitude=AMP, seed=seed)


@pytest.mark.parametrize("kind", SIGNALS)
def test_within_the_amplitude_and_both_inputs_excited(kind):
    x = _signal(kind)
    assert x.u.shape == (3000, 2) and x.duration == pytest.approx(60.0)
    for j in range(2):
        assert np.abs(x.u[:, j]).max() <= AMP[j] + 1e-12
        assert np.abs(x.u[:, j]).max() >= 0.99 * AMP[j]  # uses its range
        assert x.u[:, j].std() > 0.25 * AMP[j]
    assert not x.u.flags.writeable


@pytest.mark.parametrize("kind", SIGNALS)
def test_inputs_are_uncorrelated(kind):
    x = _signal(kind)
    assert abs(float(x.u[:, 0] @ x.u[:, 1])) <= 1e-9 * float(np.abs(x.u).sum())
    # at lags up to 1 s (the drive's dynamics): measured 0.006-0.034
    assert cross_correlation_peak(x.u, 50) < 0.08


@pytest.mark.parametrize("kind", SIGNALS)
def test_power_in_the_band(kind):
    x = _signal(kind)
    share = band_power_fraction(x.u, TS, BAND)
    assert np.all(share >= BAND_SHARE[kind]), share
    low = band_power_fraction(x.u, TS, (BAND[0], 1.0))  # the low decade is excited too
    assert np.all(low >= 0.02), low
    mid = band_power_fraction(x.u, TS, (1.0, BAND[1]))
    assert np.all(mid >= 0.3), mid


@pytest.mark.parametrize("kind", SIGNALS)
def test_sign_alternation_brings_both_integrals_back_to_zero(kind):
    x = _signal(kind)
    assert np.abs(x.u.sum(axis=0)).max() * TS < 1e-9
    bound = INTEGRAL_BOUND_S if kind != "multisine" else 1.0
    assert np.all(integral_peak(x.u, TS) <= bound * np.asarray(AMP) + 1e-9)
    if kind != "multisine":  # each block of four: (s, -s~, s, -s~), the second backwards
        n = int(round(x.segments_s[0] / TS))
        k = int(round(x.lead_s / TS))
        s = x.u[k:k + n, 0]
        assert np.array_equal(x.u[k + n:k + 2 * n, 0], -s[::-1])
        assert np.array_equal(x.u[k + 2 * n:k + 3 * n, 0], s)


def _pose_radius(u):
    """The largest distance from the start of the paper's chair driven by ``u``."""
    from chairpilot.runtime.model import load_model

    d = c2d_zoh(mimo_tf_to_ss(load_model().plant.entries), TS)
    x = np.zeros(d.A.shape[0])
    px = py = th = r = 0.0
    for k in range(u.shape[0]):
        v, w = d.C @ x
        x = d.A @ x + d.B @ u[k]
        px += TS * v * math.cos(th)
        py += TS * v * math.sin(th)
        th += TS * w
        r = max(r, math.hypot(px, py))
    return r, math.hypot(px, py)


@pytest.mark.parametrize("kind", SIGNALS)
def test_the_chair_stays_near_where_it_started(kind):
    """The paper's chair at amplitude 0.4 / 0.3: within 1.5 m (measured 0.3-1.1 m) and back
    within 0.5 m of the start at the end, for a few seeds."""
    for seed in range(3):
        r, end = _pose_radius(_signal(kind, seed).u)
        assert r < 1.5 and end < 0.5, (seed, r, end)


def test_the_seed_decides():
    a, b, c = _signal("prbs", 1), _signal("prbs", 1), _signal("prbs", 2)
    assert np.array_equal(a.u, b.u) and not np.array_equal(a.u, c.u)


def test_zero_before_and_after_the_body():
    x = _signal("steps")
    k0 = int(round(x.lead_s / TS))
    k1 = k0 + int(round(x.body_s / TS))
    assert np.all(x.u[:k0] == 0) and np.all(x.u[k1:] == 0)
    assert x.duration - x.body_s - x.lead_s >= 3.0 - 1e-9
    assert x.at(-1) == (0.0, 0.0) and x.at(x.n) == (0.0, 0.0)


@pytest.mark.parametrize("kwargs, words", [
    ({"kind": "chirp"}, "--signal 'chirp'"),
    ({"duration": 10.0}, "--duration 10.0"),
    ({"amplitude": (0.0, 0.3)}, "--amplitude 0.0"),
    ({"amplitude": (0.3, math.nan)}, "--amplitude nan"),
    ({"band": (0.1, 200.0)}, "Nyquist"),
])
def test_refusals_name_the_option(kwargs, words):
    args = {"kind": "prbs", "duration": 60.0, "ts": TS, "amplitude": AMP} | kwargs
    kind = args.pop("kind")
    with pytest.raises(ExcitationError, match=words.replace("(", r"\(")):
        excitation_signal(kind, **args)
