"""runtime/drive_lag.py and the loop's lead of the reference speed: the chair comes to rest at
the end of its path, not past it, and never reverses to get there (S13)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from runtime.artefact import load_design
from runtime.drive import drive_coeffs
from runtime.drive_lag import LAG_MAX_S, drive_lag
from runtime.errors import ChairpilotError
from runtime.loop import _led, make_loop_config
from runtime.trajectory import square_trajectory, waypoint_trajectory

ROOT = Path(__file__).resolve().parents[2]
MINIMAL = ROOT / "tests" / "data" / "sim" / "design_minimal.json"
TRAINED = ROOT / "tests" / "data" / "drive" / "trained_design.json"


@pytest.fixture(scope="module")
def minimal():
    return load_design(MINIMAL)


def test_the_lag_is_measured_on_the_design_and_remembered(minimal):
    lags = {}
    for c in ("nn", "pid"):
        coeffs = drive_coeffs(minimal, c, adapt=False)
        lags[c] = drive_lag(minimal, coeffs)
        assert drive_lag(minimal, coeffs) == lags[c]  # the same measurement, remembered
    # the small test design's loops lag by about a third of a second; a fast trained pair
    # by a few periods
    assert all(0.25 < v < 0.45 for v in lags.values()), lags
    fast = load_design(TRAINED)
    assert 0.0 <= drive_lag(fast, drive_coeffs(fast, "pid", adapt=False)) < 0.15
    assert all(v <= LAG_MAX_S for v in lags.values())


def test_make_loop_config_takes_the_measured_lag_or_a_given_lead(minimal):
    tr = square_trajectory(limits=minimal.limits, side=2.0)
    cfg = make_loop_config(minimal, tr, controller="pid")
    assert cfg.lead_s == drive_lag(minimal, cfg.coeffs)
    assert make_loop_config(minimal, tr, controller="pid", lead=0.0).lead_s == 0.0
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ChairpilotError, match="lead"):
            make_loop_config(minimal, tr, controller="pid", lead=bad)


def test_the_lead_only_lowers_the_speed_fed_forward(minimal):
    tr = waypoint_trajectory([(0.0, 0.0), (3.0, 0.0)], limits=minimal.limits, speed=0.5)
    cfg = make_loop_config(minimal, tr, controller="pid", lead=0.4)
    from runtime.trajectory import reference_at
    t = tr.t
    acc = int(np.argmax(tr.v > 0.25))  # speeding up: the speed as it comes
    dec = len(t) - 1 - int(np.argmax(tr.v[::-1] > 0.25))  # slowing down: 0.4 s ahead
    r = reference_at(tr, t[acc])
    assert _led(cfg, r, t[acc]) == r
    r = reference_at(tr, t[dec])
    led = _led(cfg, r, t[dec])
    assert led.v == pytest.approx(reference_at(tr, t[dec] + 0.4).v) and led.v < r.v - 0.05
    assert led[:3] == r[:3] and led.w == r.w  # the pose and the turn rate are not moved
    end = reference_at(tr, tr.duration)
    assert _led(cfg, end, tr.duration) == end


@pytest.mark.parametrize("controller", ["nn", "pid"])
def test_the_square_ends_at_its_goal_without_overshoot_or_reversing(minimal, controller):
    """The lagging drive loops of the small design: without the lead the chair runs ~6.7 cm
    past the end of the square (and, never reversing, stays there); with it, within 1 cm."""
    from simulation.harness import simulate_run

    tr = square_trajectory(limits=minimal.limits, wheelbase=minimal.geometry.wheelbase)
    out = {}
    for lead in (None, 0.0):
        run = simulate_run(minimal, tr, controller=controller, lead=lead)
        end = run.ref_time >= tr.duration - 1e-9
        out[lead] = (run.metrics, float(np.min(run.truth[end, 3])))
    led, min_v = out[None]
    assert led["completed"] and led["end_overshoot_m"] <= 0.01
    assert led["final_position_error_m"] <= 0.01
    assert min_v >= 0.0  # the stop never reverses
    plain = out[0.0][0]
    assert plain["end_overshoot_m"] > 0.04  # what the lead removes


def test_corner_chairs_of_the_family_stop_within_the_goal_tolerance(minimal):
    """Chairs at corners of the design's family lag more or less than the nominal one: the
    lead is the nominal chair's, the overshoot is what is left of the difference (measured:
    up to 3 cm on these corners, 5-10 cm without the lead), within the goal tolerance."""
    from runtime.metrics import GOAL_TOLERANCE
    from simulation.family import design_family
    from simulation.harness import sim_chair_for, simulate_run

    tr = square_trajectory(limits=minimal.limits, wheelbase=minimal.geometry.wheelbase)
    xs = design_family(minimal).corner_parameters()
    for i in (167, 1104):
        run = simulate_run(minimal, tr, controller="pid",
                           chair=sim_chair_for(minimal, family=xs[i]))
        m = run.metrics
        end = run.ref_time >= tr.duration - 1e-9
        assert m["completed"] and m["final_position_error_m"] < 0.4 * GOAL_TOLERANCE, (i, m)
        assert np.min(run.truth[end, 3]) >= 0.0, i
