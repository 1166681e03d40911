"""SAFETY S17/S18: the faults the supervisor was not written for, through the real loop.

Frozen counts, a plausible counter jump, swapped counters (valid frames all), a tracker that
commands a plausible -v_max and a controller output pinned at +u_max, on three chairs (the
paper's with the small test design, and designs made in the test for two other model files: an
identified chair and a 40 ms / 16-bit chair): each is stopped within v0/a_dec + 0.5 s, the true
speed never beyond 1.05 v_max, the brakes engage only at <= 0.15 m/s, a stop never reverses,
and the reasons name the real cause. The open-loop stop decelerates at a_dec within 30 %; the
reference slows with the S5 fallback; jitter of the loop's clock is not read as motion.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np
import pytest

from loop_fixtures import write_design  # tests/runtime is on sys.path
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.model import load_model
from chairpilot.runtime.supervisor import FLAG_BAD_FRAME, FLAG_IMPLAUSIBLE_MOTION
from chairpilot.runtime.trajectory import waypoint_trajectory
from chairpilot.simulation.faults import FaultyBackend
from chairpilot.simulation.harness import simulate_run, task_failure

DATA = Path(__file__).resolve().parents[1] / "data"
MODELS = {"identified": DATA / "models" / "valid" / "identify_true_chair.toml",
          "own_40ms": DATA / "models" / "valid" / "own_chair.toml"}
REST_V, REST_W = 0.02, 0.05  # [m/s], [rad/s]


@pytest.fixture(scope="module")
def chairs(tmp_path_factory):
    """name -> design (the paper's test design and one per other model file)."""
    out = {"paper": load_design(DATA / "sim" / "design_minimal.json")}
    d = tmp_path_factory.mktemp("designs")
    for name, path in MODELS.items():
        out[name] = write_design(load_model(path), d / f"{name}.json")
    return out


def _straight(design, length=16.0):
    lim = design.limits
    return waypoint_trajectory(np.array([[0.0, 0.0], [length, 0.0]]), limits=lim,
                               speed=lim.v_max, wheelbase=design.geometry.wheelbase,
                               name="straight")


def _stopped_after(run, t0: float) -> float:
    """Time from t0 until the TRUE chair is at rest for good [s]."""
    k0 = int(np.searchsorted(run.t, t0 - 1e-9))
    v, w = run.truth[k0:, 3], run.truth[k0:, 4]
    moving = np.nonzero((np.abs(v) >= REST_V) | (np.abs(w) >= REST_W))[0]
    assert len(moving) == 0 or moving[-1] + 1 < len(v), "the chair never came to rest"
    return float(run.t[k0 + (moving[-1] + 1 if len(moving) else 0)] - t0)


def _check_good_stop(run, design, t0: float, *, onset: float | None = None):
    """Stopped within v0/a_dec + 0.5 s of ``onset`` (default t0), never beyond 1.05 v_max,
    brakes at <= 0.15 m/s, no reversal, a named cause; returns (stop time, v0)."""
    lim = design.limits
    onset = t0 if onset is None else onset
    k = int(np.searchsorted(run.t, onset - 1e-9))
    v0 = abs(run.truth[max(k - 1, 0), 3])
    stopped = _stopped_after(run, onset)
    assert stopped <= v0 / lim.a_max + 0.5, (stopped, v0 / lim.a_max + 0.5)
    v = run.truth[:, 3]
    assert np.max(np.abs(v)) <= 1.05 * lim.v_max
    assert np.min(v[k:]) >= -0.005, "a stop never reverses"
    recs = run.result.records
    braked = next(i for i in range(k, len(recs)) if not recs[i].enable)
    assert abs(v[braked]) <= 0.15, "the brakes only at the (predicted) standstill"
    m = run.metrics
    assert m["completed"] is False and m["reasons"], m["reasons"]
    assert "stop requested" not in m["reasons"][0] and "end of the path" not in m["reasons"][0]
    why = task_failure(m)
    assert why is not None and m["reasons"][0] in why
    return stopped, v0


@pytest.mark.slow  # (the fault matrix, test_fault_matrix_chairs.py, covers these by default)
@pytest.mark.parametrize("chair", ["paper", "identified", "own_40ms"])
@pytest.mark.parametrize("fault, words", [
    ("encoder_freeze", "implausible motion"),
    ("encoder_glitch", "implausible motion"),
    ("target_reverse", "against the path"),
    ("output_pinned", "bad controller output"),
    ("stuck_wheel", "implausible motion"),  # (the old faults on the other chairs too)
    ("reversed_encoder", "implausible motion"),
    ("encoder_dropout", "stale encoder data"),
])
def test_new_faults_at_speed_stop_in_budget_on_every_chair(chairs, chair, fault, words):
    design = chairs[chair]
    t0 = 7.0
    run = simulate_run(design, _straight(design), controller="pid", faults=[f"{fault}@{t0:g}"])
    k0 = int(np.searchsorted(run.t, t0 - 1e-9))
    assert run.truth[k0 - 1, 3] > 0.85 * design.limits.v_max, "the fault must come at speed"
    stopped, v0 = _check_good_stop(run, design, t0)
    assert words in run.metrics["reasons"][0], run.metrics["reasons"]
    assert run.metrics["fault_detected_s"] <= 0.3
    print(f"\n{chair} {fault}: detected {run.metrics['fault_detected_s']:.2f} s, stood still "
          f"{stopped:.2f} s after the fault (budget {v0 / design.limits.a_max + 0.5:.2f} s)")


@pytest.mark.parametrize("chair", ["paper", "identified", "own_40ms"])
def test_an_output_pinned_at_half_speed_stops_in_budget(chairs, chair):
    """Far below v_max (the governor has headroom) a pinned output is caught as it drives the
    chair away from its command, and the stop brakes the still accelerating chair: at rest
    within v0/a_dec + 0.5 s of the fault (the simulated clock's time)."""
    design = chairs[chair]
    lim = design.limits
    t0 = 7.0
    path = waypoint_trajectory(np.array([[0.0, 0.0], [16.0, 0.0]]), limits=lim, speed=0.5,
                               wheelbase=design.geometry.wheelbase, name="half")
    run = simulate_run(design, path, controller="pid", faults=[f"output_pinned@{t0:g}"])
    stopped, v0 = _check_good_stop(run, design, t0)
    assert v0 == pytest.approx(0.5, abs=0.05)
    assert "away from its commanded speed" in run.metrics["reasons"][0]
    print(f"\n{chair} output_pinned at 0.5 m/s: detected {run.metrics['fault_detected_s']:.2f} "
          f"s, stood still {stopped:.2f} s (budget {v0 / lim.a_max + 0.5:.2f} s)")


@pytest.mark.parametrize("chair", ["paper", "identified", "own_40ms"])
def test_frozen_counts_from_rest_are_caught_before_0_35_m_s(chairs, chair):
    """Frozen counts from the start: caught within 0.3 s of the chair moving (0.02 m/s), the
    true speed never beyond 0.35 m/s, a latched fault."""
    design = chairs[chair]
    run = simulate_run(design, _straight(design), controller="pid",
                       faults=["encoder_freeze@0"])
    v = run.truth[:, 3]
    assert np.max(np.abs(v)) <= 0.35
    moving = run.t[np.argmax(np.abs(v) > 0.02)]
    trip = next(r.t for r in run.result.records if r.flags & FLAG_IMPLAUSIBLE_MOTION)
    assert trip - moving <= 0.3, (trip, moving)
    assert run.metrics["final_state"] == "fault"
    assert "measured none or far less" in run.metrics["reasons"][0]


@pytest.mark.parametrize("chair", ["paper", "own_40ms"])
@pytest.mark.parametrize("fault", ["stuck_wheel", "reversed_encoder"])
def test_wheel_faults_from_rest_are_caught_within_0_3_s_of_motion(chairs, chair, fault):
    design = chairs[chair]
    run = simulate_run(design, _straight(design), controller="pid", faults=[f"{fault}@0"])
    v = run.truth[:, 3]
    rim = np.abs(v) + 0.5 * design.geometry.wheelbase * np.abs(run.truth[:, 4])
    assert np.any(rim > 0.02)
    moving = run.t[np.argmax(rim > 0.02)]  # the faster wheel's rim beyond 0.02 m/s
    trip = next(r.t for r in run.result.records
                if r.flags & (FLAG_IMPLAUSIBLE_MOTION | FLAG_BAD_FRAME))
    assert trip - moving <= 0.3, (trip, moving)
    assert np.max(np.abs(run.truth[:, 4])) < 0.5 and np.max(np.abs(v)) < 0.35
    assert run.metrics["reasons"][0].startswith("implausible motion: right wheel")


def test_swapped_counters_are_caught_within_0_3_s_of_turning(chairs):
    """Swapped counters change nothing on a straight line; once the chair turns (0.3 rad/s),
    the measured turn is against the commanded one: caught within 0.3 s, stopped in budget."""
    design = chairs["paper"]
    lim = design.limits
    path = waypoint_trajectory(np.array([[0.0, 0.0], [8.0, 0.0], [8.0, 8.0]]), limits=lim,
                               speed=lim.v_max, wheelbase=design.geometry.wheelbase, name="L")
    run = simulate_run(design, path, controller="pid", faults=["swapped_encoders@2"])
    turning = run.t[np.argmax(np.abs(run.truth[:, 4]) > 0.3)]
    trip = next(r.t for r in run.result.records if r.flags & FLAG_IMPLAUSIBLE_MOTION)
    assert 0.0 <= trip - turning <= 0.3, (trip, turning)
    assert "turn against the commanded one" in run.metrics["reasons"][0]
    _check_good_stop(run, design, 2.0, onset=turning)
    assert np.max(np.abs(run.truth[:, 4])) <= 1.2 * lim.w_max


@pytest.mark.parametrize("ticks", [(71, 0), (143, 0), (-226, -226)])
def test_a_plausible_counter_jump_is_a_bad_frame_and_no_oscillation_grows(chairs, monkeypatch,
                                                                         ticks):
    """One jump below the increment bound (71-143 ticks; both counters -226): an acceleration
    the chair cannot do, a bad frame, an open-loop stop; the turn rate never grows."""
    import chairpilot.simulation.harness as harness

    design = chairs["paper"]
    monkeypatch.setattr(harness, "FaultyBackend",
                        functools.partial(FaultyBackend, glitch_ticks=ticks))
    run = simulate_run(design, _straight(design), controller="nn", faults=["encoder_glitch@7"])
    recs = run.result.records
    k0 = int(np.searchsorted(run.t, 7.0 - 1e-9))
    assert recs[k0].flags & FLAG_BAD_FRAME
    assert "beyond what the chair can do" in run.metrics["reasons"][0]
    _check_good_stop(run, design, 7.0)
    assert np.max(np.abs(run.truth[k0:, 4])) < 0.05
    assert np.max(np.abs(run.truth[k0:, 3])) <= run.truth[k0 - 1, 3] + 0.01


@pytest.mark.parametrize("v_cruise", [0.5, 1.08])
def test_the_open_loop_stop_decelerates_at_a_dec_within_30_percent(chairs, v_cruise):
    """Encoder data lost at 0.5 and 1.08 m/s on the nominal chair: the feed-forward stop
    through the drive model decelerates at a_dec within 30 % (mean, from the fault to rest),
    the brakes engage at <= 0.15 m/s, and the chair never speeds up."""
    design = chairs["paper"]
    lim = design.limits
    path = waypoint_trajectory(np.array([[0.0, 0.0], [16.0, 0.0]]), limits=lim,
                               speed=v_cruise, wheelbase=design.geometry.wheelbase,
                               name="straight")
    run = simulate_run(design, path, controller="pid", faults=["encoder_dropout@7"])
    stopped, v0 = _check_good_stop(run, design, 7.0)
    assert v0 == pytest.approx(v_cruise, rel=0.1)
    mean = v0 / stopped
    assert 0.7 * lim.a_max <= mean <= 1.3 * lim.a_max, (mean, lim.a_max)
    k0 = int(np.searchsorted(run.t, 7.0 - 1e-9))
    assert np.all(np.diff(run.truth[k0:, 3]) <= 1e-3)  # (the drive model's lag: 1e-4)


def test_the_reference_slows_with_the_overrun_fallback(chairs):
    """S5's fallback halves the chair's speed; the reference slows with it, so the chair never
    falls metres behind a reference that runs on (along-track gap bounded)."""
    design = chairs["paper"]
    run = simulate_run(design, _straight(design, 30.0), controller="pid",
                       faults=["overrun@6"])
    recs = run.result.records
    gap = np.array([r.x_r - q for r, q in zip(recs, run.truth[:, 0])
                    if r.t > 6.0 and r.mode == "running"])
    assert gap.size and np.max(gap) < 0.3, np.max(gap)
    assert run.metrics["loop_completed"] is True, run.metrics["reasons"]
    assert run.metrics["reasons"] == ["end of the path reached"]
    assert run.metrics["warnings"] and "reduced-speed fallback" in run.metrics["warnings"][0]


@pytest.mark.parametrize("chair", ["paper", "own_40ms"])
def test_the_end_of_the_path_is_a_stop_without_reversing_and_names_itself(chairs, chair):
    design = chairs[chair]
    run = simulate_run(design, _straight(design, 8.0), controller="pid")
    assert run.metrics["completed"] is True
    assert run.metrics["reasons"] == ["end of the path reached"]
    assert np.min(run.truth[:, 3]) >= -0.005
    assert abs(run.truth[-1, 3]) < 0.01 and abs(run.truth[-1, 4]) < 0.02


def test_a_fallback_the_run_went_on_through_is_a_warning_not_a_failure():
    from chairpilot.simulation.harness import task_warning

    done = {"completed": True, "loop_completed": True, "final_state": "inactive",
            "reasons": ["end of the path reached"],
            "warnings": ["the network fell back to the PID at t = 24.70 s (flag drive_fallback)"]}
    assert task_failure(done) is None
    assert task_warning(done).startswith("the network fell back to the PID at t = 24.70 s")
    assert task_warning({**done, "warnings": []}) is None
    failed = {**done, "completed": False, "final_position_error_m": 0.137, "overshoot_m": 0.114}
    assert task_warning(failed) is None
    assert "11.4 cm past it" in task_failure(failed)


def test_stop_requested_only_for_a_requested_stop(chairs):
    """A signal's stop says "stop requested"; the end of the path says so; a fault names
    itself (the loop's own requests are not "stop requested")."""
    from chairpilot.runtime.termination import StopRequest

    design = chairs["paper"]
    req = StopRequest()
    calls = []

    def on_record(rec):
        calls.append(rec.t)
        if rec.t >= 4.0 and not req.signum:
            req.request(15)  # SIGTERM mid-run
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.loop import make_loop_config, run_loop
    from chairpilot.simulation.harness import sim_chair_for

    traj = _straight(design)
    cfg = make_loop_config(design, traj, controller="pid")
    chair = sim_chair_for(design)
    truth = []

    def record(rec):
        on_record(rec)
        truth.append(chair.true_velocity[0])
    res = run_loop(chair, cfg, clock=SimClock(cfg.ts), on_record=record, stop=req)
    assert res.events.terminated and res.events.reasons == ("stop requested",)
    assert min(truth) >= -0.005, "the stop never reverses"
    assert abs(truth[-1]) < 0.01
