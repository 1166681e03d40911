"""runtime/drive_lag.py and the loop's lead of the reference speed: the chair comes to rest at
the end of its path, not past it, and never reverses to get there (S13)."""

from __future__ import annotations

import math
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


@pytest.fixture(scope="module")
def square(minimal):
    """A 3 m square: the chair ends it as it ends the 10 m task, with the lead and without."""
    return square_trajectory(side=3.0, limits=minimal.limits,
                             wheelbase=minimal.geometry.wheelbase)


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
def test_the_square_ends_at_its_goal_without_overshoot_or_reversing(minimal, square,
                                                                   controller):
    """The lagging drive loops of the small design: without the lead the chair runs ~7.2 cm
    past the end of the square (and, never reversing, stays there); with it, within 1 cm."""
    from chairpilot.simulation.harness import simulate_run

    tr = square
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


def test_corner_chairs_of_the_family_stop_within_the_goal_tolerance(minimal, square):
    """Chairs at corners of the design's family lag more or less than the nominal one: the
    lead is the nominal chair's, the overshoot is what is left of the difference (measured:
    up to 3 cm on these corners, 5-10 cm without the lead), within the goal tolerance."""
    from chairpilot.runtime.metrics import GOAL_TOLERANCE
    from chairpilot.simulation.family import design_family
    from chairpilot.simulation.harness import sim_chair_for, simulate_run

    tr = square
    xs = design_family(minimal).corner_parameters()
    for i in (167, 1104):
        run = simulate_run(minimal, tr, controller="pid",
                           chair=sim_chair_for(minimal, family=xs[i]))
        m = run.metrics
        end = run.ref_time >= tr.duration - 1e-9
        assert m["completed"] and m["final_position_error_m"] < 0.4 * GOAL_TOLERANCE, (i, m)
        assert np.min(run.truth[end, 3]) >= 0.0, i


def _drive_only(design, controller, v_target, w_target, **coeffs):
    """The drive loops on the design's nominal plant without tracker or supervisor: the true
    speed for the given target sequences (learning frozen; ``coeffs`` replace drive
    coefficients, e.g. ``rest_tau``)."""
    import dataclasses

    from chairpilot.runtime.drive import drive_init, drive_step
    from chairpilot.runtime.lti import c2d_zoh, mimo_tf_to_ss

    coeffs = dataclasses.replace(drive_coeffs(design, controller, adapt=False), **coeffs)
    plant = c2d_zoh(mimo_tf_to_ss(design.plant.entries), design.ts)
    x = np.zeros(plant.A.shape[0])
    state, measured, v = drive_init(coeffs), np.zeros(2), []
    for r in zip(v_target, w_target):
        u, state = drive_step(coeffs, state, np.array(r), measured, learn=False)
        x = plant.A @ x + plant.B @ np.asarray(u)
        measured = plant.C @ x
        v.append(measured[0])
    return np.array(v)


def _turn_creep(design, controller="pid"):
    """Stop-and-turn square: (the lowest true speed [m/s] while turning on the spot, the
    largest distance [m] covered backwards in one turn, the run's metrics); the command in a
    turn never reverses."""
    from chairpilot.simulation.harness import simulate_run

    tr = square_trajectory(side=3.0, limits=design.limits,
                           wheelbase=design.geometry.wheelbase, stop_and_turn=True)
    run = simulate_run(design, tr, controller=controller)
    recs = run.result.records
    v_r = np.array([r.v_r for r in recs])
    w_r = np.array([r.w_r for r in recs])
    v_c = np.array([r.v_c for r in recs])
    running = np.array([r.mode == "running" for r in recs])
    turn = running & (np.abs(v_r) < 1e-9) & (np.abs(w_r) > 1e-3)
    v = run.truth[:, 3]
    assert turn.sum() > 100
    assert np.min(v_c[turn]) >= -1e-12  # the command never reverses in a turn (to rounding)
    idx = np.flatnonzero(turn)
    back = max(-np.sum(np.minimum(v[seg], 0.0)) * design.ts
               for seg in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1))
    return float(np.min(v[turn])), float(back), run.metrics


def _coeffs_replaced(monkeypatch, **kw):
    """The loop's drive coefficients with ``kw`` replaced (e.g. the bleed at rest off)."""
    import dataclasses

    import chairpilot.runtime.loop as loop

    plain = loop.drive_coeffs
    monkeypatch.setattr(loop, "drive_coeffs", lambda *a, **k: dataclasses.replace(
        plain(*a, **k), **kw))


def test_turning_on_the_spot_creeps_back_only_by_the_turns_coupling(minimal):
    """Turning on the spot in a stop-and-turn square this design crept backwards at 15.6 mm/s,
    15.1 mm per turn, although the tracker and the supervisor never ask for a negative speed
    there. The drive level did it: the v loop's braking input, wound up by the leg's stop,
    held, and the turn input leaks into v through the plant's coupling (the decoupler is
    static). With the v output bleeding while the chair is measured at rest the first part is
    gone (measured: 10.9 mm/s, 9.9 mm per turn left: this design's coupling)."""
    min_v, back, m = _turn_creep(minimal)
    assert m["completed"]
    assert -0.012 <= min_v and back <= 0.011, (min_v, back)
    # the drive loops alone reproduce both parts: the v loop's undershoot after a stop from
    # the leg's speed (with the v output held at rest), and the turn's coupling into v with a
    # zero v target, bleed or not (measured: 13.3 / 11.6 mm backwards, held / bled)
    ts, n = minimal.ts, int(6.0 / minimal.ts)
    t = np.arange(n) * ts
    stop = 0.5 * np.clip(1.0 - (t - 1.0) / 2.5, 0.0, 1.0)
    stop[t < 1.0] = 0.5
    assert np.min(_drive_only(minimal, "pid", stop, np.zeros(n), rest_tau=float("inf"))) < -0.005
    tr = square_trajectory(side=3.0, limits=minimal.limits,
                           wheelbase=minimal.geometry.wheelbase, stop_and_turn=True)
    k = int(np.argmax((np.abs(tr.v) < 1e-9) & (np.abs(tr.w) > 1e-3)))
    w_turn = np.interp(t + tr.t[k], tr.t, tr.w)
    coupled = _drive_only(minimal, "pid", np.zeros(n), w_turn)
    assert np.min(coupled) < -0.005 and -np.sum(np.minimum(coupled, 0.0)) * ts > 0.008
    # the trained chair's loops decouple the turn (no creep from it with a zero v target):
    # there the creep was all the held braking input, which the bleed removes (next test)
    fast = load_design(TRAINED)
    assert np.min(_drive_only(fast, "pid", np.zeros(n), w_turn)) > -1e-4


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_the_trained_chair_turns_on_the_spot_without_creeping_back(monkeypatch, controller):
    """The trained design (the paper's chair): measured 16.7 / 17.4 mm/s and 18.0 / 16.1 mm per
    turn backwards (pid / nn) with the v output held at rest, 1.2 / 2.4 mm/s and 0.4 / 0.7 mm
    with it bleeding; the path is followed better, not worse (rms cross-track 3.6 / 3.2 ->
    1.3 / 1.4 mm)."""
    fast = load_design(TRAINED)
    min_v, back, m = _turn_creep(fast, controller)
    assert m["completed"] and m["final_position_error_m"] < 0.01
    assert -0.004 <= min_v and back <= 0.002, (min_v, back)
    with monkeypatch.context() as mp:
        _coeffs_replaced(mp, rest_tau=float("inf"))
        min_v0, back0, m0 = _turn_creep(fast, controller)
    assert min_v0 < -0.012 and back0 > 0.012, (min_v0, back0)  # what the bleed removes
    # and the path is followed no worse (within 2 %: with the governor's path rule the two
    # measured 6.13 / 6.11 mm rms, nn)
    assert m["rms_cross_track_m"] <= 1.02 * m0["rms_cross_track_m"]
    assert m["max_cross_track_m"] <= 1.02 * m0["max_cross_track_m"]


def _paused_run(design):
    """The stick deflected for 0.5 s at 3 s on a 0.8 m/s line: the path pauses, the chair
    brakes to rest. (the time the pause began [s], the stop's budget v0 / a_dec + 0.5 s [s],
    the run)."""
    from chairpilot.runtime.trajectory import waypoint_trajectory
    from chairpilot.runtime.userinput import CsvInput
    from chairpilot.simulation.harness import simulate_run

    line = waypoint_trajectory([(0.0, 0.0), (5.0, 0.0)], limits=design.limits, speed=0.8,
                               wheelbase=design.geometry.wheelbase, name="line")
    rows = [(t, -0.8 if 3.0 <= t < 3.5 else 0.0) for t in np.arange(0.0, 30.0, 0.05)]
    import tempfile
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "input.csv"
        p.write_text("t,x,y\n" + "".join(f"{t:g},{x:g},0\n" for t, x in rows))
        run = simulate_run(design, line, controller="pid", user_input=CsvInput(p),
                           keep_records=True)
    paused = np.array([r.paused for r in run.result.records])
    first = float(run.t[int(np.argmax(paused))])
    return first, first + 0.8 / design.limits.a_max + 0.5, run, paused


def test_a_paused_chair_still_rolling_brakes_within_the_stops_budget(monkeypatch, paper_model,
                                                                     tmp_path):
    """The bleed at rest waits for the chair to be measured at rest: a paused chair that still
    rolls when its target reaches zero (3 cm/s and more: the loops lag the stop ramp) is
    braked by its loop, at rest (below 2 cm/s) within v0 / a_dec + 0.5 s and never reversing.
    In the loop the supervisor's brakes now take over at the ramp's end (below 0.12 m/s) with
    either rule; the drive loops alone show what a bleed whenever the v target is zero did
    wrong: it lets the chair coast (measured on this design's loops, a stop ramp from 0.8 m/s
    at a_dec: 0.30 / 0.34 m/s at the ramp's end, then below 2 cm/s after 0.42 / 2.02 s,
    40 / 214 mm rolled, at rest / target zero)."""
    from loop_fixtures import write_design  # tests/runtime is on sys.path

    design = write_design(paper_model, tmp_path / "design.json")
    out = {}
    for name, kw in (("at rest", {}), ("target zero", {"rest_speed": float("inf")})):
        with monkeypatch.context() as mp:
            _coeffs_replaced(mp, **kw)
            first, budget, run, paused = _paused_run(design)
        t, v = run.t, run.truth[:, 3]
        ramp_end = t[int(np.argmax(paused & (np.array([r.v_c for r in run.result.records])
                                             == 0.0)))]
        rolling = float(np.interp(ramp_end, t, v))
        out[name] = (rolling, float(np.max(np.abs(v[(t > budget) & paused]), initial=0.0)),
                     float(np.min(v[paused])))
    rolling, late, lowest = out["at rest"]
    assert rolling > 0.03 and late < 0.02 and lowest > -0.005, out
    assert out["target zero"][0] > 0.03 and out["target zero"][1] < 0.02, out
    # the drive loops alone (no supervisor, no brakes) on the stop ramp from 0.8 m/s
    ts, a = design.ts, design.limits.a_max
    n = int(8.0 / ts)
    tt = np.arange(n) * ts
    ke = int(round((3.0 + 0.8 / a) / ts))  # the ramp's end
    target = np.where(tt < 3.0, 0.8, np.clip(0.8 - a * (tt - 3.0), 0.0, None))
    coast = {}
    for name, kw in (("at rest", {}), ("target zero", {"rest_speed": float("inf")})):
        vd = _drive_only(design, "pid", target, np.zeros(n), **kw)
        slow = np.flatnonzero(np.abs(vd[ke:]) < 0.02)
        coast[name] = (float(vd[ke]), float(slow[0] * ts) if slow.size else math.inf,
                       float(np.sum(vd[ke:]) * ts))
    print(f"\nrolling at the ramp's end, below 2 cm/s after [s], rolled after it [m]: {coast}")
    at_rest, target_zero = coast["at rest"], coast["target zero"]
    assert at_rest[0] > 0.2 and target_zero[0] > 0.2  # both lag the ramp
    assert at_rest[1] <= 0.5 and at_rest[2] < 0.06, coast  # braked to rest within the budget
    assert target_zero[1] > 1.5 and target_zero[2] > 0.15, coast  # the old rule coasts
