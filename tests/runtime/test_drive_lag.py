"""runtime/drive_lag.py and the loop's lead of the reference speed: the chair comes to rest at
the end of its path, not past it, and never reverses to get there (S13)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.drive import drive_coeffs
from chairpilot.runtime.drive_lag import LAG_MAX_S, drive_lag, lead_reference
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.loop import make_loop_config
from chairpilot.runtime.trajectory import square_trajectory, waypoint_trajectory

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
    from chairpilot.runtime.trajectory import reference_at
    t = tr.t
    acc = int(np.argmax(tr.v > 0.25))  # speeding up: the speed as it comes
    dec = len(t) - 1 - int(np.argmax(tr.v[::-1] > 0.25))  # slowing down: 0.4 s ahead
    r = reference_at(tr, t[acc])
    assert lead_reference(cfg.trajectory, cfg.lead_s, r, t[acc]) == r
    r = reference_at(tr, t[dec])
    led = lead_reference(cfg.trajectory, cfg.lead_s, r, t[dec])
    assert led.v == pytest.approx(reference_at(tr, t[dec] + 0.4).v) and led.v < r.v - 0.05
    assert led[:3] == r[:3] and led.w == r.w  # the pose and the turn rate are not moved
    end = reference_at(tr, tr.duration)
    assert lead_reference(cfg.trajectory, cfg.lead_s, end, tr.duration) == end


@pytest.mark.parametrize("controller", ["nn", "pid"])
def test_the_square_ends_at_its_goal_without_overshoot_or_reversing(minimal, controller):
    """The lagging drive loops of the small design: without the lead the chair runs ~6.7 cm
    past the end of the square (and, never reversing, stays there); with it, within 1 cm."""
    from chairpilot.simulation.harness import simulate_run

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
    from chairpilot.runtime.metrics import GOAL_TOLERANCE
    from chairpilot.simulation.family import design_family
    from chairpilot.simulation.harness import sim_chair_for, simulate_run

    tr = square_trajectory(limits=minimal.limits, wheelbase=minimal.geometry.wheelbase)
    xs = design_family(minimal).corner_parameters()
    for i in (167, 1104):
        run = simulate_run(minimal, tr, controller="pid",
                           chair=sim_chair_for(minimal, family=xs[i]))
        m = run.metrics
        end = run.ref_time >= tr.duration - 1e-9
        assert m["completed"] and m["final_position_error_m"] < 0.4 * GOAL_TOLERANCE, (i, m)
        assert np.min(run.truth[end, 3]) >= 0.0, i


def _drive_only(design, controller, v_target, w_target):
    """The drive loops on the design's nominal plant without tracker or supervisor: the true
    speed for the given target sequences (learning frozen)."""
    from chairpilot.runtime.drive import drive_init, drive_step
    from chairpilot.runtime.lti import c2d_zoh, mimo_tf_to_ss

    coeffs = drive_coeffs(design, controller, adapt=False)
    plant = c2d_zoh(mimo_tf_to_ss(design.plant.entries), design.ts)
    x = np.zeros(plant.A.shape[0])
    state, measured, v = drive_init(coeffs), np.zeros(2), []
    for r in zip(v_target, w_target):
        u, state = drive_step(coeffs, state, np.array(r), measured, learn=False)
        x = plant.A @ x + plant.B @ np.asarray(u)
        measured = plant.C @ x
        v.append(measured[0])
    return np.array(v)


def test_turning_on_the_spot_creeps_back_through_the_drive_level_not_the_tracker(minimal):
    """Turning on the spot in a stop-and-turn square the chair creeps backwards (measured
    18 mm/s, 15 mm per turn on this design; 21 mm/s, 20 mm on a freshly trained one) although
    the tracker and the supervisor never ask for a negative speed there. The drive level does
    it: the v loop undershoots after the leg's stop and the turn input leaks into v through
    the plant's coupling. Bounded here; the cure is in the drive loops, not in the path."""
    from chairpilot.simulation.harness import simulate_run

    tr = square_trajectory(side=3.0, limits=minimal.limits,
                           wheelbase=minimal.geometry.wheelbase, stop_and_turn=True)
    run = simulate_run(minimal, tr, controller="pid")
    recs = run.result.records
    assert run.metrics["completed"]
    v_r = np.array([r.v_r for r in recs])
    w_r = np.array([r.w_r for r in recs])
    v_c = np.array([r.v_c for r in recs])
    running = np.array([r.mode == "running" for r in recs])
    turn = running & (np.abs(v_r) < 1e-9) & (np.abs(w_r) > 1e-3)
    v = run.truth[:, 3]
    assert turn.sum() > 100
    assert np.min(v_c[turn]) >= 0.0  # the command never reverses in a turn
    assert -0.025 <= np.min(v[turn]) < -0.005  # the creep, bounded
    idx = np.flatnonzero(turn)
    for seg in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
        assert -np.sum(np.minimum(v[seg], 0.0)) * minimal.ts <= 0.02  # [m] per turn
    # the drive loops alone reproduce both parts: the v loop's undershoot after a stop from
    # the leg's speed, and the turn's coupling into v with a zero v target
    ts, n = minimal.ts, int(6.0 / minimal.ts)
    t = np.arange(n) * ts
    stop = 0.5 * np.clip(1.0 - (t - 1.0) / 2.5, 0.0, 1.0)
    stop[t < 1.0] = 0.5
    assert np.min(_drive_only(minimal, "pid", stop, np.zeros(n))) < -0.005
    k = int(np.argmax((np.abs(tr.v) < 1e-9) & (np.abs(tr.w) > 1e-3)))
    w_turn = np.interp(t + tr.t[k], tr.t, tr.w)
    assert np.min(_drive_only(minimal, "pid", np.zeros(n), w_turn)) < -0.005
