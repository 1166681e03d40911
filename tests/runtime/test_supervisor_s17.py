"""SAFETY S17/S18 on the supervisor's own step: each new check alone, with the drive model of
the paper's plant (no loop, no simulated chair), and the loop's device time stamps."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drive_model_chair import DriveModelChair  # tests/runtime is on sys.path

from chairpilot.runtime.supervisor import (FLAG_BAD_FRAME, FLAG_BAD_OUTPUT, FLAG_IMPLAUSIBLE_MOTION,
                                RUNNING, STOPPING, drive_model_of,
                                supervisor_config)


@pytest.fixture(scope="module")
def cfg(paper_model):
    """The S17 checks with the paper's drive model; S10's band (made for a chair its drive
    loops hurry along, which this open-loop test chair is not) out of the way."""
    return supervisor_config(paper_model.limits, paper_model.geometry, paper_model.ts,
                             plant=paper_model.plant, wheel_band=10.0)


class Chair(DriveModelChair):
    def start(self):
        d = super().start()
        assert d.mode == RUNNING

    def cruise(self, v=1.0, n=200, **kw):
        for _ in range(n):
            d, cmd, flags = self.step(target=(v, 0.0), v_ref=v, **kw)
        assert d.mode == RUNNING and not flags & FLAG_IMPLAUSIBLE_MOTION, d.reason
        return cmd


def test_the_drive_model_is_the_plants_steady_state_and_its_slow_lags(paper_model):
    gain, lags = drive_model_of(paper_model.plant)
    assert gain == pytest.approx((1.4, 0.125, 0.1, 1.8))
    assert lags == pytest.approx((0.8, 0.225, 0.5, 0.2))


def test_a_counter_jump_below_the_increment_bound_is_an_implausible_acceleration(cfg):
    ch = Chair(cfg)
    ch.start()
    ch.cruise(1.0)
    jump = 107 * math.pi * 0.35 / 4096 / cfg.ts  # 107 ticks in one period [m/s of rim speed]
    d, _, flags = ch.step(target=(1.0, 0.0), v_ref=1.0,
                          meas=lambda v, w: (v + 0.5 * jump, w + jump / cfg.wheelbase))
    assert flags & FLAG_BAD_FRAME and "jumped beyond what the chair can do" in d.reason
    d, _, flags = ch.step(target=(1.0, 0.0), v_ref=1.0)
    assert d.mode == STOPPING and d.drive == "open"


@pytest.mark.parametrize("speed", [0.0, 0.3, 1.0])
def test_frozen_counts_are_caught_within_0_3_s_at_any_speed(cfg, speed):
    """Counts that freeze (measured 0) while motion is commanded: from rest (the command
    ramps up) and at speed; the chair never speeds up meanwhile."""
    ch = Chair(cfg)
    ch.start()
    if speed:
        ch.cruise(speed)
    frozen = (0.0, 0.0)  # the counters stop: the measured speed is zero
    v_before = ch.v
    moving = ch.t if speed else None  # from rest: once the true chair moves (0.02 m/s)
    for _ in range(100):
        d, cmd, flags = ch.step(target=(1.0 if not speed else speed, 0.0), v_ref=1.0,
                                meas=lambda v, w: frozen)
        if moving is None and ch.v > 0.02:
            moving = ch.t
        if flags & (FLAG_IMPLAUSIBLE_MOTION | FLAG_BAD_FRAME):
            break
    assert flags & (FLAG_IMPLAUSIBLE_MOTION | FLAG_BAD_FRAME), "never caught"
    assert moving is not None and ch.t - moving <= 0.3
    assert ch.v <= v_before + (0.35 if not speed else 0.02)


def test_swapped_counters_are_a_turn_against_the_prediction(cfg):
    ch = Chair(cfg)
    ch.start()
    ch.cruise(0.5)
    turning = None
    for _ in range(150):
        d, _, flags = ch.step(target=(0.5, 0.8), v_ref=0.5, meas=lambda v, w: (v, -w))
        if turning is None and abs(ch.w) > 0.3:
            turning = ch.t
        if flags & FLAG_IMPLAUSIBLE_MOTION:
            break
    assert flags & FLAG_IMPLAUSIBLE_MOTION and "turn against" in d.reason
    assert turning is not None and ch.t - turning <= 0.3  # of turning at 0.3 rad/s


def test_an_oscillating_tracking_error_cannot_reset_the_check(cfg):
    """A cross-track error swinging +-0.7 m (beyond its 0.5 m bound at each crest, within it
    in between) trips; one that decays does not."""
    period = 1.6  # [s]
    for decay, trips in ((0.0, True), (0.6, False)):
        ch = Chair(cfg)
        ch.start()
        ch.cruise(0.5, n=20)
        tripped = False
        for k in range(400):
            t = k * cfg.ts
            e = 0.7 * math.exp(-decay * t) * math.sin(2 * math.pi * t / period)
            d, _, flags = ch.step(target=(0.5, 0.0), v_ref=0.5, cross_track=e)
            if flags & FLAG_IMPLAUSIBLE_MOTION:
                tripped = True
                assert "tracking error" in d.reason
                break
        assert tripped is trips, decay


def test_the_along_track_error_counts_while_the_path_moves(cfg):
    ch = Chair(cfg)
    ch.start()
    ch.cruise(0.5, n=20)
    for k in range(100):  # the reference runs away: 1.0 m behind it and more
        d, _, flags = ch.step(target=(0.5, 0.0), v_ref=0.5, along_track=-1.0 - 0.01 * k)
        if flags & FLAG_IMPLAUSIBLE_MOTION:
            break
    assert flags & FLAG_IMPLAUSIBLE_MOTION and "tracking error" in d.reason
    ch = Chair(cfg)
    ch.start()
    ch.cruise(0.5, n=20)
    for _ in range(100):  # at the end of the path (reference at rest): not judged
        d, _, flags = ch.step(target=(0.0, 0.0), v_ref=0.0, along_track=0.3 + 1.0)
        assert not flags & FLAG_IMPLAUSIBLE_MOTION


def test_a_target_against_the_path_is_clamped_and_held_is_a_fault(cfg):
    ch = Chair(cfg)
    ch.start()
    ch.cruise(1.0)
    for k in range(30):
        d, _, flags = ch.step(target=(-cfg.limits.v_max, 0.0), v_ref=1.0)
        assert d.v_target >= -1e-12  # never commanded backwards
        if flags & FLAG_IMPLAUSIBLE_MOTION:
            break
    assert "against the path" in d.reason and d.mode == STOPPING and d.drive == "closed"
    assert (k + 1) * cfg.ts == pytest.approx(cfg.against_s, abs=1.01 * cfg.ts)
    # at the end of the path (reference at rest) a negative target is only clamped
    ch = Chair(cfg)
    ch.start()
    ch.cruise(0.5, n=50)
    for _ in range(50):
        d, _, flags = ch.step(target=(-0.05, 0.0), v_ref=0.0)
        assert d.v_target >= -1e-12 and not flags & FLAG_IMPLAUSIBLE_MOTION


def test_the_governor_keeps_the_speed_within_1_05_v_max_whatever_the_output(cfg):
    """A controller output pinned at +u_max: the governor cuts the inputs on the measured
    (and predicted) speed; driving the chair away from its command, it is a bad output and an
    open-loop stop."""
    ch = Chair(cfg)
    ch.start()
    ch.cruise(1.0)
    peak = 0.0
    for _ in range(100):
        d, cmd, flags = ch.step(target=(1.0, 0.0), v_ref=1.0, u=(1.5, 0.0))
        peak = max(peak, ch.v)
        if d.mode == STOPPING:
            break
    assert peak <= 1.05 * cfg.limits.v_max
    assert d.mode == STOPPING and "away from its commanded speed" in d.reason


def test_a_saturated_acceleration_towards_v_max_is_governed_not_a_fault(cfg):
    """Full deflection: a healthy loop accelerates at +u_max while the chair is below its
    (limited) command (the governor caps the speed) and comes off the limit near it:
    no trip, the speed within 1.05 v_max."""
    ch = Chair(cfg)
    ch.start()
    v_max = cfg.limits.v_max
    peak, cut, vc = 0.0, 0, 0.0
    for _ in range(600):
        # a P loop on the steady state, saturated at +u_max far below the command
        u = np.clip(np.linalg.solve(ch.g, [vc + 4.0 * (vc - ch.v), 0.0]), -1.5, 1.5)
        d, cmd, flags = ch.step(target=(v_max, 0.0), u=u)
        vc = d.v_target
        cut += cmd[0] < 1.5 - 1e-9 and ch.v < v_max
        peak = max(peak, ch.v)
        assert d.mode == RUNNING and not flags & FLAG_BAD_OUTPUT, d.reason
    assert cut > 0  # the governor did act
    assert ch.v > 0.95 * v_max and peak <= 1.05 * v_max


@pytest.mark.parametrize("speed", [0.5, 1.0])
def test_an_output_pinned_below_v_max_is_caught_at_once(cfg, speed):
    """Far below v_max the governor has headroom: the pinned output is caught as it drives
    the chair away from its command (measured: 0.18 s at 0.5 m/s and 0.22 s at 1 m/s on this
    chair that is the drive model), and the open-loop stop brakes at once (the chair is
    still accelerating: the feed-forward starts from the model's states)."""
    ch = Chair(cfg)
    ch.start()
    ch.cruise(speed)
    t0 = ch.t
    for _ in range(50):
        d, cmd, flags = ch.step(target=(speed, 0.0), v_ref=speed, u=(1.5, 0.0))
        if d.mode == STOPPING:
            break
    assert d.mode == STOPPING and "away from its commanded speed" in d.reason
    assert ch.t - t0 <= 0.25
    d, cmd, flags = ch.step(target=(speed, 0.0), v_ref=speed, u=(1.5, 0.0))
    assert cmd[0] < 0.0  # braking from the first period of the stop


@pytest.fixture(scope="module")
def sluggish_cfg():
    """The drive model of a sluggish chair (tests/data: the identification's true chair,
    lags 1.0 + 0.3 s in v)."""
    from pathlib import Path

    from chairpilot.runtime.model import load_model

    m = load_model(Path(__file__).resolve().parents[1] / "data" / "models" / "valid"
                   / "identify_true_chair.toml")
    return supervisor_config(m.limits, m.geometry, m.ts, plant=m.plant, wheel_band=10.0)


def _pinned_stop(cfg, meas=None):
    """Cruise at 0.5 m/s, pin the output at +u_max until the stop; the stop's inputs and the
    chair's speeds (``meas``: the measurement during the stop)."""
    ch = Chair(cfg)
    ch.start()
    ch.cruise(0.5)
    t0, v0 = ch.t, ch.v
    for _ in range(50):
        d, cmd, flags = ch.step(target=(0.5, 0.0), v_ref=0.5, u=(1.5, 0.0))
        if d.mode == STOPPING:
            break
    assert d.mode == STOPPING and "away from its commanded speed" in d.reason
    start = ch.t - t0
    inputs, speeds = [], []
    for _ in range(150):
        d, cmd, flags = ch.step(target=(0.5, 0.0), v_ref=0.5, u=(1.5, 0.0), meas=meas)
        inputs.append(cmd)
        speeds.append(ch.v)
    return np.array(inputs), np.array(speeds), start, v0


def test_a_sluggish_chairs_runaway_stop_brakes_with_the_full_input_range(sluggish_cfg):
    """A pinned output on a sluggish chair: while the drive model and the measurement both say
    forward, the stop brakes with the full input range (beyond the input that would hold the
    starting speed reversed), and the chair is at rest within v0/a_dec + 0.5 s of the fault,
    never reversing, the brakes at the predicted standstill."""
    cfg = sluggish_cfg
    inputs, speeds, start, v0 = _pinned_stop(cfg)
    hold = cfg._model[4] * 0.6  # the input of the steady state -0.6 m/s, a bit beyond v0
    assert np.min(inputs[:, 0]) <= -0.95 * cfg.limits.u_max[0] < -hold
    assert np.min(speeds) >= 0.0
    braked = int(np.argmin(inputs[:, 2]))  # the first period without enable
    assert not inputs[braked, 2] and not np.any(inputs[braked:, 2])
    assert abs(speeds[braked - 1]) <= 0.15  # the brakes only at standstill
    rest = start + cfg.ts * (1 + np.argmax(np.abs(speeds) < 0.02))
    assert np.any(np.abs(speeds) < 0.02) and rest <= v0 / cfg.a_dec + 0.5, rest


def test_the_full_range_needs_the_measurement_to_say_forward(sluggish_cfg):
    """The same stop with a measurement that says the chair stands (a jump to zero: an
    untrusted frame): the drive model alone is not enough to brake beyond the starting speed
    reversed."""
    cfg = sluggish_cfg
    inputs, *_ = _pinned_stop(cfg, meas=lambda v, w: (0.0, w))
    assert np.min(inputs[:, 0]) >= -cfg._model[4] * 0.6


def test_the_open_loop_stop_is_a_feed_forward_through_the_model(cfg):
    """Data lost at 1 m/s: the inputs written decelerate the model (not a scaled copy of the
    last inputs), the brakes wait for the predicted standstill."""
    ch = Chair(cfg)
    ch.start()
    ch.cruise(1.0)
    u_before = ch.st.u_good
    inputs, speeds = [], []
    for _ in range(200):
        d, cmd, flags = ch.step(target=(1.0, 0.0), v_ref=1.0, frame=1)  # FRAME_MISSING
        inputs.append(cmd)
        speeds.append(ch.v)
        if not cmd[2]:
            break
    u = np.array([c[0] for c in inputs])
    assert np.min(u) < 0.0 < u_before[0]  # it brakes: no copy of the last (positive) inputs
    assert abs(speeds[-2]) <= 0.15  # the brakes at standstill, not at 25T
    assert len(inputs) * cfg.ts > 25 * cfg.ts


def test_a_bad_output_flag_marks_the_governors_stop(cfg):
    ch = Chair(cfg)
    ch.start()
    ch.cruise(1.0)
    seen = 0
    for _ in range(100):
        _, _, flags = ch.step(target=(1.0, 0.0), v_ref=1.0, u=(1.5, 0.0))
        seen |= flags
    assert seen & FLAG_BAD_OUTPUT


def test_odometry_judges_motion_on_the_devices_time_stamps(paper_model):
    """A late loop cycle (jitter: the loop's clock runs 10 ms late, then 10 ms early) reading
    frames stamped on the device's 20 ms grid: the measured speed stays the chair's."""
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.loop import loop_init, loop_step, make_loop_config
    from chairpilot.runtime.trajectory import waypoint_trajectory

    design = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" /
                         "design_minimal.json")
    traj = waypoint_trajectory(np.array([[0.0, 0.0], [4.0, 0.0]]), limits=design.limits,
                               speed=0.5, wheelbase=design.geometry.wheelbase)
    cfg = make_loop_config(design, traj, controller="pid")

    class Frame:
        def __init__(self, t, ticks):
            self.t, self.ticks_right, self.ticks_left, self.seq, self.valid = t, ticks, ticks, 0, True
    per = 0.5 / (math.pi * 0.35) * 4096 * 0.02  # ticks per period at 0.5 m/s
    st = loop_init(cfg)
    speeds = []
    for k in range(40):
        jitter = 0.01 if k % 2 else -0.005  # loop time off the device's grid
        _, st, rec = loop_step(cfg, st, Frame(0.02 * k, int(round(per * k))),
                               0.02 * k + jitter)
        speeds.append(rec.v)
    assert np.allclose(speeds[2:], 0.5, atol=0.02)
