"""SAFETY S10: motion plausibility -- the measured motion must follow the commanded one.

A stuck or slipping wheel, a wheel turning the wrong way, measured |v| or |w| more than 20 %
above its limit, or a tracking error that keeps growing beyond its bound -> a controlled stop
and a latched fault (switching controllers is not enough). Shown through the real loop over the
simulated chair with ``--fault stuck_wheel@S`` and ``--fault reversed_encoder@S`` at full speed
(stopped within v0/a_dec + 0.5 s of the onset, measured w never above 1.2 w_max), and on the
supervisor's own step for each check; clean runs over several plants of the family, with NN
and PID, never trip it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.supervisor import (ACTIVE, FAULT, FLAG_BAD_FRAME, FLAG_IMPLAUSIBLE_MOTION,
                                FLAG_LATCHED,
                                FLAG_OPEN_LOOP, INACTIVE, RUNNING, STOPPING, Plausibility,
                                SupervisorInputs,
                                supervisor_config, supervisor_gate, supervisor_init,
                                supervisor_step)
from chairpilot.runtime.trajectory import square_trajectory, waypoint_trajectory
from chairpilot.runtime.metrics import GOAL_TOLERANCE
from chairpilot.simulation.harness import sim_chair_for, simulate_run, task_failure

DATA = Path(__file__).resolve().parents[1] / "data"
DESIGN = load_design(DATA / "sim" / "design_minimal.json")
TRAINED = DATA / "drive" / "trained_design.json"
T = DESIGN.ts
LIM = DESIGN.limits
A_DEC = LIM.a_max
B = DESIGN.geometry.wheelbase
STRAIGHT = waypoint_trajectory(np.array([[0.0, 0.0], [30.0, 0.0]]), limits=LIM,
                               speed=LIM.v_max, wheelbase=B, name="straight")
STOP_V, STOP_W = 0.02, 0.05  # [m/s], [rad/s]: at rest


def _onset_index(run, t_fault: float) -> int:
    return int(np.searchsorted(run.t, t_fault - 1e-9))


def _stopped_after(run, t_fault: float) -> float:
    """Time from the fault until the TRUE chair is at rest for good (v and w) [s]."""
    k0 = _onset_index(run, t_fault)
    v, w = run.truth[k0:, 3], run.truth[k0:, 4]
    moving = np.nonzero((np.abs(v) >= STOP_V) | (np.abs(w) >= STOP_W))[0]
    assert len(moving) == 0 or moving[-1] + 1 < len(v), "the chair never came to rest"
    k = k0 + (moving[-1] + 1 if len(moving) else 0)
    return float(run.t[k] - t_fault)


def _check_s10(run, t_fault: float, *, reasons: tuple[str, ...], w_bound: float | None = None):
    """Stopped within v0/a_dec + 0.5 s of the onset, latched, the drive inhibited after."""
    k0 = _onset_index(run, t_fault)
    v0 = abs(run.truth[k0 - 1, 3])
    recs = run.result.records
    stopped = _stopped_after(run, t_fault)
    assert stopped <= v0 / A_DEC + 0.5, (stopped, v0 / A_DEC + 0.5)
    # the measured (odometry's) and the true turn rate after the onset
    bound = 1.2 * LIM.w_max if w_bound is None else w_bound
    assert np.max(np.abs(run.truth[k0:, 4])) <= bound
    # the trip: one period flagged (S10, or S17's implausible acceleration: a bad frame held
    # for one period), an open-loop stop, then FAULT latched to the end -- once the drive
    # model predicts the chair below the brake speed (S18)
    trip = next(i for i, r in enumerate(recs) if r.flags & (FLAG_IMPLAUSIBLE_MOTION
                                                             | FLAG_BAD_FRAME))
    assert recs[trip].t >= t_fault - 1e-9
    if recs[trip].flags & FLAG_BAD_FRAME:
        trip += 1
    assert recs[trip].mode == STOPPING and recs[trip].flags & FLAG_OPEN_LOOP
    first = next(i for i in range(trip, len(recs)) if recs[i].state == FAULT)
    assert abs(run.truth[first, 3]) <= 0.15
    assert all(r.state == FAULT and not r.enable and r.flags & FLAG_LATCHED
               for r in recs[first:])
    m = run.metrics
    assert m["final_state"] == "fault" and m["completed"] is False
    assert m["reasons"][0] in reasons, m["reasons"]
    assert m["rejected_commands"] == 0
    u = np.array([(r.u1, r.u2) for r in recs])
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= np.array(LIM.u_max) + 1e-12)
    return recs[trip].t - t_fault


WHEEL = ("implausible motion: right wheel stuck or slipping",
         "implausible motion: right wheel turning the wrong way",
         "implausible motion: measured speed above its limit",
         # S17: the wheel's speed changed in one period beyond what the chair can do
         "implausible motion: right wheel speed jumped beyond what the chair can do (a stuck "
         "wheel or an encoder fault)")
JUMPED = WHEEL[3:]


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_s10_stuck_wheel_on_the_square_at_full_speed(controller):
    """The right wheel blocks while the chair cruises the 10 m square: stopped within
    v0/a_dec + 0.5 s, never turning faster than 1.2 w_max, fault latched (today's S7 fallback
    alone kept it spinning at up to 2.2 rad/s for 27 s)."""
    run = simulate_run(DESIGN, "square", controller=controller, faults=["stuck_wheel@5"])
    k0 = _onset_index(run, 5.0)
    assert run.truth[k0 - 1, 3] > 0.95 * 0.5, "the fault must come at the square's speed"
    detected = _check_s10(run, 5.0, reasons=WHEEL[:1] + JUMPED)
    assert detected <= 0.25


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_s10_reversed_encoder_at_full_speed(controller):
    """The right encoder counts backwards from 12 s on, at 0.9 v_max on a straight line: the
    measured turn rate is far beyond its limit at once; the true chair never turns faster
    than 1.2 w_max (the stop starts from the inputs before the fault, not from the
    controller's reaction to the reversed counts)."""
    run = simulate_run(DESIGN, STRAIGHT, controller=controller,
                       faults=["reversed_encoder@12"])
    k0 = _onset_index(run, 12.0)
    assert run.truth[k0 - 1, 3] > 0.95 * 0.9 * LIM.v_max
    detected = _check_s10(run, 12.0, reasons=WHEEL[1:])
    assert detected <= 3 * T
    assert np.max(np.abs(run.truth[k0:, 4])) < 0.1 * LIM.w_max  # it never really turned


def test_s10_stuck_wheel_at_near_v_max():
    """At 0.9 v_max a blocked wheel makes the chair pivot about it at once at v/b (~2 rad/s in
    the simulated chair's physics, beyond any supervisor): S10 trips in the first periods and
    the turn rate never grows beyond that first pivot; stopped within the budget."""
    run = simulate_run(DESIGN, STRAIGHT, controller="pid", faults=["stuck_wheel@12"])
    k0 = _onset_index(run, 12.0)
    pivot = abs(run.truth[k0 - 1, 3]) / B  # the pivot rate the blocked wheel forces [rad/s]
    assert pivot > 1.2 * LIM.w_max
    detected = _check_s10(run, 12.0, reasons=WHEEL, w_bound=pivot * 1.02)
    assert detected <= 3 * T


def test_s10_reversed_encoder_at_low_speed_is_a_wheel_turning_the_wrong_way():
    """Below the overspeed margin the wrong-way check names the wheel."""
    slow = waypoint_trajectory(np.array([[0.0, 0.0], [12.0, 0.0]]), limits=LIM, speed=0.3,
                               wheelbase=B, name="slow")
    run = simulate_run(DESIGN, slow, controller="pid", faults=["reversed_encoder@8"])
    detected = _check_s10(run, 8.0, reasons=WHEEL[1:2] + JUMPED)
    assert detected <= 6 * T


# --------------------------------------------------------------------------- no false positive

def _clean(design, path, controller, family):
    chair = None if family is None else sim_chair_for(design, family=family, seed=3)
    run = simulate_run(design, path, controller=controller, chair=chair)
    recs = run.result.records
    flagged = [r.t for r in recs if r.flags & FLAG_IMPLAUSIBLE_MOTION]
    assert not flagged, (path, controller, family, flagged[:1], run.metrics["reasons"])
    m = run.metrics
    if not m["completed"]:  # a stop never reverses (S13): a chair of the family that overshot
        # the end stops past it, named as such, within twice the goal tolerance
        why = task_failure(m)
        assert m["loop_completed"] and "past it" in why, why
        assert m["final_position_error_m"] < 2 * GOAL_TOLERANCE, why
    return run


N_PARAMS = 12  # parameters of the default family (4 gains, 8 time constants)
PLANTS = {"nominal": None, "corner+": [1.0] * N_PARAMS, "corner-": [-1.0] * N_PARAMS,
          "mixed": [1.0, -1.0] * (N_PARAMS // 2), "sample": "sample"}
PATHS = ("square", "door", str(DATA / "hw_io" / "short_path.csv"))


@pytest.mark.parametrize("controller", ["pid", "nn"])
@pytest.mark.parametrize("path", PATHS, ids=("square", "door", "waypoints"))
@pytest.mark.parametrize("plant", ["nominal", "corner+"])
def test_s10_never_trips_in_clean_driving(path, controller, plant):
    _clean(DESIGN, path, controller, PLANTS[plant])


@pytest.mark.slow
@pytest.mark.parametrize("design", [DATA / "sim" / "design_minimal.json", TRAINED],
                         ids=("minimal", "trained"))
@pytest.mark.parametrize("controller", ["pid", "nn"])
@pytest.mark.parametrize("plant", list(PLANTS))
def test_s10_never_trips_in_clean_driving_over_the_family(design, controller, plant):
    d = load_design(design)
    stop_and_turn = square_trajectory(limits=d.limits, stop_and_turn=True,
                                      wheelbase=d.geometry.wheelbase)
    for path in (*PATHS, stop_and_turn):
        _clean(d, path, controller, PLANTS[plant])


def test_the_stand_in_family_has_the_parameters_the_test_assumes():
    from chairpilot.simulation.family import design_family

    assert design_family(DESIGN).n_params == N_PARAMS


# --------------------------------------------------------------------------- each check

@pytest.fixture(scope="module")
def cfg(paper_model):
    """The S10 band checks alone: no drive model, and the S17 acceleration check off (the
    measured motion these tests choose changes in steps)."""
    return supervisor_config(paper_model.limits, paper_model.geometry, paper_model.ts,
                             accel_max=math.inf)


class Chair:
    """supervisor_step -> supervisor_gate around a chair whose measured motion the test
    chooses: ``meas(v_c, w_c) -> (v, w)`` of last period's limited targets (ideal: equal)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.st = supervisor_init(cfg)
        self.t = 0.0
        self.last = (0.0, 0.0)

    def step(self, *, request=None, target=(0.0, 0.0), meas=None, cross=0.0, heading=0.0):
        v, w = self.last if meas is None else meas(*self.last)
        d, self.st = supervisor_step(self.cfg, self.st, SupervisorInputs(
            t=self.t, request=request, v_meas=v, w_meas=w, v_target=target[0],
            w_target=target[1], cycle_time=self.cfg.ts, cross_track=cross,
            heading_error=heading))
        u = (d.v_target / 1.2 * 1.4, d.w_target / 1.5 * 1.4)
        u1, u2, en, flags, self.st = supervisor_gate(self.cfg, self.st, d, u)
        self.last = (d.v_target, d.w_target) if d.drive != "off" else (0.0, 0.0)
        self.t = round(self.t + self.cfg.ts, 9)
        return d, (u1, u2, en), flags

    def cruise(self, v=1.0, w=0.0, n=150, **kw):
        self.step(request="configure")
        self.step(request="activate")
        for _ in range(27):
            self.step(request="arm")
        for _ in range(n):
            d, cmd, flags = self.step(target=(v, w), **kw)
        assert d.mode == RUNNING and not flags & FLAG_IMPLAUSIBLE_MOTION
        return cmd

    def until_trip(self, n=200, **kw):
        for k in range(n):
            d, cmd, flags = self.step(**kw)
            if flags & FLAG_IMPLAUSIBLE_MOTION:
                return k, d, cmd
        raise AssertionError("no S10 trip")


def _right_wheel(factor):
    """Measured motion with the right wheel's rim speed scaled by ``factor``."""
    def meas(v, w):
        r, left = (v + 0.5 * B * w) * factor, v - 0.5 * B * w
        return 0.5 * (r + left), (r - left) / B
    return meas


@pytest.mark.parametrize("factor, reason, periods", [
    (0.0, "right wheel stuck or slipping", "wheel_periods"),
    (2.0, "right wheel stuck or slipping", "wheel_periods"),  # spinning faster than commanded
    (-1.0, "right wheel turning the wrong way", "reverse_periods"),
])
def test_each_wheel_check_trips_after_its_window_and_latches(cfg, factor, reason, periods):
    """At 0.3 m/s (slow enough that the reversed wheel's turn rate is within its limit)."""
    ch = Chair(cfg)
    good = ch.cruise(0.3, 0.0)
    k, d, cmd = ch.until_trip(target=(0.3, 0.0), meas=_right_wheel(factor))
    assert k + 1 == getattr(cfg, periods)
    assert d.mode == STOPPING and d.drive == "open" and reason in d.reason
    assert ch.st.stop.u0 == pytest.approx(good[:2])  # the ramp scales the inputs before it
    assert 0.0 < cmd[0] < good[0]
    assert ch.st.fault_t == pytest.approx(d.t)
    for _ in range(200):  # the measurements come back: still a stop, then FAULT
        d, cmd, flags = ch.step(target=(0.3, 0.0))
        if d.state == FAULT:
            break
    assert d.state == FAULT and flags & FLAG_LATCHED and cmd == (0.0, 0.0, False)
    for req in ("arm", "activate", "arm"):  # latched: no way back but through reset
        d, cmd, _ = ch.step(request=req)
        assert d.state == FAULT and cmd == (0.0, 0.0, False)
    assert ch.step(request="reset")[0].state == INACTIVE
    assert ch.cruise(0.3, 0.0) is not None  # a fresh run after reset is clean


def test_a_measured_speed_20_percent_above_its_limit_trips(cfg):
    ch = Chair(cfg)
    ch.cruise(1.0, 0.0)
    k, d, _ = ch.until_trip(target=(1.0, 0.0), meas=lambda v, w: (v, 1.21 * cfg.limits.w_max))
    assert k + 1 == cfg.overspeed_periods and "measured speed above its limit" in d.reason
    # at v_max, a measured 1.19 v_max is inside the margin (and inside the wheel band)
    ch = Chair(cfg)
    ch.cruise(cfg.limits.v_max, 0.0)
    for _ in range(100):
        d, _, flags = ch.step(target=(cfg.limits.v_max, 0.0),
                              meas=lambda v, w: (1.19 * cfg.limits.v_max, 0.0))
        assert not flags & FLAG_IMPLAUSIBLE_MOTION and d.mode == RUNNING
    k, d, _ = ch.until_trip(target=(cfg.limits.v_max, 0.0),
                            meas=lambda v, w: (1.21 * cfg.limits.v_max, 0.0))
    assert k + 1 == cfg.overspeed_periods and "measured speed above its limit" in d.reason


def test_a_tracking_error_that_keeps_growing_trips_one_that_shrinks_does_not(cfg):
    window = round(cfg.track_window_s / cfg.ts)
    ch = Chair(cfg)
    ch.cruise(0.5, 0.0)
    # beyond the bound but shrinking (the controller recovers): no trip
    for k in range(3 * window):
        d, _, flags = ch.step(target=(0.5, 0.0), cross=0.9 - 0.002 * k)
        assert not flags & FLAG_IMPLAUSIBLE_MOTION
    for _ in range(round(cfg.track_clear_s / cfg.ts) + 1):  # back within the bound long
        ch.step(target=(0.5, 0.0))  # enough to end the watch (a dip does not, S17)
    for k in range(3 * window):  # heading beyond 45 deg, shrinking
        d, _, flags = ch.step(target=(0.5, 0.0), heading=-math.radians(80) + 0.001 * k)
        assert not flags & FLAG_IMPLAUSIBLE_MOTION
    # within the bound, then beyond it and growing: a trip one window after it went beyond
    start = ch.t
    for k in range(3 * window):
        d, _, flags = ch.step(target=(0.5, 0.0), cross=0.45 + 0.002 * k)
        if flags & FLAG_IMPLAUSIBLE_MOTION:
            break
    assert flags & FLAG_IMPLAUSIBLE_MOTION and "tracking error" in d.reason
    crossed = start + 26 * cfg.ts  # 0.45 + 0.002 k > 0.5 from k = 26 on
    assert d.t - crossed == pytest.approx(cfg.track_window_s, abs=1.01 * cfg.ts)


def test_s10_is_not_checked_outside_running_and_resets_with_each_run(cfg):
    """A requested stop with a chair that does not follow is the stop ramp's business, arming
    with a moving chair S6's; a new run starts with a fresh monitor."""
    ch = Chair(cfg)
    ch.cruise(0.8, 0.0)
    ch.step(target=(0.8, 0.0), cross=0.8)  # a tracking error beyond its bound: a window opens
    d, *_ = ch.step(request="stop", target=(0.8, 0.0), cross=0.8)
    assert d.mode == STOPPING and ch.st.motion.track_t is not None
    for _ in range(300):
        d, _, flags = ch.step(target=(0.8, 0.0), meas=lambda v, w: (0.0, 0.0), cross=0.9)
        assert not flags & FLAG_IMPLAUSIBLE_MOTION
        if d.mode != STOPPING:
            break
    assert d.state == ACTIVE and d.mode == "stopped"
    assert ch.st.motion.track_t is not None  # the monitor still holds the last run's window
    for _ in range(20):
        d, _, flags = ch.step(request="arm", meas=lambda v, w: (0.0, 2.0 * cfg.limits.w_max))
        assert not flags & FLAG_IMPLAUSIBLE_MOTION and d.mode == "stopped"
    for _ in range(27):
        d, *_ = ch.step(request="arm")
    assert d.mode == RUNNING and ch.st.motion == Plausibility()


def test_s10_defaults_are_the_documented_bounds(cfg, paper_model):
    assert cfg.cross_track_max == 0.5 and cfg.heading_error_max == pytest.approx(math.pi / 4)
    assert cfg.overspeed_factor == 1.2
    assert cfg.wheelbase == paper_model.geometry.wheelbase
    tighter = supervisor_config(paper_model.limits, paper_model.geometry, paper_model.ts,
                                cross_track_max=0.2)
    assert tighter.cross_track_max == 0.2
