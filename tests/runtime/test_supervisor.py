"""runtime/supervisor.py: S1 (state machine), S2 (stale data), S3 (bad values),
S5 (deadlines), S6 (re-arm); S4 limits in the loop of the supervisor.

The harness runs the supervisor's two pure steps around a stand-in for the drive loops (the
chair inputs are given by the test), with an ideal chair whose measured velocity is the limited
target of the previous period.
"""

from __future__ import annotations

import json
import math
from typing import NamedTuple

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, rule

from chairpilot.runtime.records import keyword_only
from chairpilot.runtime.supervisor import (ACTIVE, ARMING, FAULT, FLAG_BAD_FRAME, FLAG_BAD_OUTPUT,
                                FLAG_FALLBACK, FLAG_HOLD, FLAG_LATCHED, FLAG_OPEN_LOOP, FLAG_STALE,
                                FRAME_BAD, FRAME_MISSING, FRAME_OK, INACTIVE, MODES, REQUESTS,
                                RUNNING, STATES, STOPPED, STOPPING, UNCONFIGURED, Arming, Deadline,
                                Decision, PendingStop, Plausibility, Request, StopRamp,
                                SupervisorInputs,
                                SupervisorState, check_frame, reference_plausible,
                                supervisor_config, supervisor_gate, supervisor_init,
                                supervisor_step)

TS = 0.02


@pytest.fixture(scope="module")
def cfg(paper_model):
    return supervisor_config(paper_model.limits, paper_model.geometry, paper_model.ts)


class Harness:
    """supervisor_step -> (u from the test) -> supervisor_gate, with an ideal chair."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.st = supervisor_init(cfg)
        self.t = 0.0
        self.v = self.w = 0.0  # ideal chair: follows the last limited target
        self.log: list[tuple] = []

    def step(self, *, request=None, frame=FRAME_OK, target=(0.0, 0.0), u=None, ref_ok=True,
             cycle=TS, meas=None, neutral=True):
        vm, wm = (self.v, self.w) if meas is None else meas
        d, self.st = supervisor_step(self.cfg, self.st, SupervisorInputs(
            t=self.t, request=request, frame=frame, v_meas=vm, w_meas=wm, reference_ok=ref_ok,
            v_target=target[0], w_target=target[1], cycle_time=cycle, neutral=neutral))
        if u is None:  # a proportional stand-in for the drive loops
            u = (d.v_target / 1.2 * 1.4, d.w_target / 1.5 * 1.4)
        u1, u2, en, flags, self.st = supervisor_gate(self.cfg, self.st, d, u)
        if d.drive != "off":
            self.v, self.w = d.v_target, d.w_target
        else:
            self.v = self.w = 0.0
        self.log.append((self.t, d, (u1, u2, en), flags))
        self.t = round(self.t + cycle, 9)
        return d, (u1, u2, en), flags

    def arm(self, seconds=0.5):
        self.step(request="configure")
        self.step(request="activate")
        n = int(round(seconds / TS)) + 1
        for _ in range(n):
            d, cmd, _ = self.step(request="arm")
        return d

    def cruise(self, v=1.2, w=0.0, n=150):
        for _ in range(n):
            d, cmd, f = self.step(target=(v, w))
        return d


# --------------------------------------------------------------------------- S1

def test_lifecycle_and_first_command_zero(cfg):
    h = Harness(cfg)
    d, cmd, _ = h.step(target=(1.0, 0.0), request="arm")
    assert d.state == UNCONFIGURED and cmd == (0.0, 0.0, False)
    d, cmd, _ = h.step(request="configure", target=(1.0, 0.0))
    assert d.state == INACTIVE and cmd == (0.0, 0.0, False)
    d, cmd, _ = h.step(request="activate", target=(1.0, 0.0))
    assert (d.state, d.mode) == (ACTIVE, ARMING) and d.reset_drive and cmd == (0.0, 0.0, False)
    for _ in range(25):
        d, cmd, _ = h.step(request="arm", target=(1.0, 0.0), u=(1.0, 1.0))
        assert d.mode == ARMING and cmd == (0.0, 0.0, False)
    d, cmd, _ = h.step(request="arm", target=(1.0, 0.0), u=(1.0, 1.0))
    assert d.mode == RUNNING and d.reset_drive
    assert cmd == (0.0, 0.0, True)  # the first command after activation is zero
    d, cmd, _ = h.step(target=(1.0, 0.0), u=(0.3, 0.2))
    assert cmd == (0.3, 0.2, True)
    assert 0.0 < d.v_target < 0.01  # jerk-limited start
    # deactivate while moving: controlled stop first, then INACTIVE with the drive reset
    h.cruise(1.0, n=100)
    d, cmd, _ = h.step(request="deactivate", target=(1.0, 0.0))
    assert d.mode == STOPPING and cmd[2]
    for _ in range(200):
        d, cmd, _ = h.step(target=(1.0, 0.0))
        if d.state == INACTIVE:
            break
    assert d.state == INACTIVE and d.reset_drive and cmd == (0.0, 0.0, False)


REQ = st.sampled_from([None, None, None, "configure", "activate", "arm", "stop", "deactivate",
                       "reset"])
VAL = st.one_of(st.floats(-3, 3), st.sampled_from([math.nan, math.inf, -math.inf, 1e300]))


class SupervisorMachine(RuleBasedStateMachine):
    """S1/S3/S6 as properties over random request, data and fault sequences."""

    def __init__(self):
        super().__init__()
        from chairpilot.runtime.model import load_model

        m = load_model()
        self.cfg = supervisor_config(m.limits, m.geometry, m.ts)
        self.umax = m.limits.u_max
        self.h = Harness(self.cfg)
        self.prev = (UNCONFIGURED, None)
        self.neutral_run = 0  # consecutive periods of "arm" with neutral input
        self.last = None

    def _do(self, **kw):
        was_state, was_mode = self.prev
        d, cmd, flags = self.h.step(**kw)
        neutral = (kw.get("request") == "arm" and kw.get("frame", FRAME_OK) == FRAME_OK
                   and kw.get("meas") is None)
        self.neutral_run = self.neutral_run + 1 if neutral else 0
        u1, u2, en = cmd
        # no non-zero output (and no enable) outside ACTIVE / outside running-stopping
        if d.state != ACTIVE or d.mode not in (RUNNING, STOPPING):
            assert cmd == (0.0, 0.0, False)
        # nothing non-finite or beyond u_max ever reaches the motors
        assert math.isfinite(u1) and math.isfinite(u2)
        assert abs(u1) <= self.umax[0] and abs(u2) <= self.umax[1]
        # S6 / S1: motion starts only after >= 0.5 s of neutral re-arm, with a zero command
        if d.mode == RUNNING and was_mode != RUNNING:
            assert was_mode in (ARMING, STOPPED)
            assert self.neutral_run >= round(self.cfg.rearm_s / TS) + 1
            assert cmd == (0.0, 0.0, True)
            assert d.reset_drive
        # leaving ACTIVE or a motion mode resets the drive
        if (was_state == ACTIVE and d.state != ACTIVE) or (
                was_mode == STOPPING and d.mode == STOPPED):
            assert d.reset_drive
        if d.state == FAULT:
            assert was_state in (ACTIVE, FAULT)
        self.prev = (d.state, d.mode)
        self.last = (d, cmd, flags)

    @rule(req=REQ, v=VAL, w=VAL, u1=VAL, u2=VAL)
    def normal(self, req, v, w, u1, u2):
        self._do(request=req, target=(v, w), u=(u1, u2))

    @rule(v=st.floats(-1.2, 1.2), w=st.floats(-1.5, 1.5))
    def track(self, v, w):
        for _ in range(10):
            self._do(target=(v, w))

    @rule()
    def arm_half_second(self):
        for req in ("configure", "activate"):
            self._do(request=req)
        for _ in range(27):
            self._do(request="arm")

    @rule(frame=st.sampled_from([FRAME_MISSING, FRAME_BAD]), n=st.integers(1, 30))
    def bad_frames(self, frame, n):
        for _ in range(n):
            self._do(frame=frame, target=(1.0, 0.5))

    @rule(ok=st.booleans())
    def bad_reference(self, ok):
        self._do(ref_ok=ok, target=(0.5, 0.0))

    @rule(n=st.integers(1, 10))
    def overruns(self, n):
        for _ in range(n):
            self._do(cycle=2.5 * TS, target=(1.0, 0.0))

    @rule(v=st.floats(0.1, 1.0))
    def moving_while_arming(self, v):
        self._do(request="arm", meas=(v, 0.0))

    @invariant()
    def limited_targets(self):
        if self.last is not None:
            d = self.last[0]
            lim = self.cfg.limits
            assert abs(d.v_target) <= lim.v_max * (1 + 1e-9)
            assert abs(d.w_target) <= lim.w_max * (1 + 1e-9)


SupervisorMachine.TestCase.settings = settings(max_examples=60, stateful_step_count=40,
                                               deadline=None,
                                               suppress_health_check=[HealthCheck.too_slow])
test_state_machine_properties = SupervisorMachine.TestCase


# --------------------------------------------------------------------------- S2

def test_dropout_at_full_speed_stops_within_budget_never_increasing(cfg):
    h = Harness(cfg)
    h.arm()
    d = h.cruise(1.2, n=200)
    v0 = d.v_target
    assert v0 == pytest.approx(1.2)
    t_last = h.log[-1][0]  # last valid frame
    vs, us = [], []
    for k in range(12):  # 12 missing frames, then data returns
        d, cmd, flags = h.step(frame=FRAME_MISSING, target=(1.2, 0.0))
        vs.append(d.v_target)
        us.append(cmd[0])
        assert (d.mode == STOPPING) == (k >= 3)  # stale when more than 3T without a frame
        assert bool(flags & FLAG_STALE) == (k >= 3)
    for _ in range(150):
        d, cmd, flags = h.step(target=(1.2, 0.0))
        vs.append(d.v_target)
        us.append(cmd[0])
        if d.mode == STOPPED:
            break
    t = np.array([e[0] for e in h.log[-len(vs):]])
    vs = np.array(vs)
    assert np.all(np.diff(vs) <= 1e-12)  # speed target never increasing
    assert np.all(np.diff(np.abs(us)) <= 1e-12)  # open-loop inputs never increasing
    assert np.max(-np.diff(vs)) / TS <= cfg.a_dec * (1 + 1e-9)  # reached at a_dec
    t_slow = t[np.argmax(vs < 0.02)]
    assert t_slow - t_last <= v0 / cfg.a_dec + 4 * TS + 1e-9
    assert d.mode == STOPPED
    # no restart without re-arm, even though data and targets are back
    for _ in range(50):
        d, cmd, _ = h.step(target=(1.2, 0.0))
        assert cmd == (0.0, 0.0, False)


def test_dropout_latches_at_25T_and_drive_stays_inhibited(cfg):
    h = Harness(cfg)
    h.arm()
    h.cruise(1.2, n=200)
    t_last = h.log[-1][0]
    for k in range(1, 40):
        d, cmd, flags = h.step(frame=FRAME_MISSING, target=(1.2, 0.0))
        if k < 25:
            assert d.state == ACTIVE and cmd[2]
        else:
            assert d.state == FAULT and flags & FLAG_LATCHED and cmd == (0.0, 0.0, False)
            if k == 25:
                assert d.t - t_last == pytest.approx(25 * TS) and d.reset_drive
    for _ in range(30):  # data back: still latched
        d, cmd, _ = h.step(request="arm", target=(1.2, 0.0))
        assert d.state == FAULT and cmd == (0.0, 0.0, False)
    d, *_ = h.step(request="activate")
    assert d.state == FAULT  # no way back to motion but through reset
    d, *_ = h.step(request="reset")
    assert d.state == INACTIVE
    d, *_ = h.step(request="activate")
    assert d.mode == ARMING


# --------------------------------------------------------------------------- S3

BAD = st.sampled_from([math.nan, math.inf, -math.inf, 1e300, -1e12])


@settings(max_examples=40, deadline=None)
@given(where=st.sampled_from(["frame", "reference", "target", "output"]), bad=BAD,
       w=st.floats(-1.0, 1.0))
def test_bad_values_never_reach_the_motors_hold_one_period_then_stop(cfg, where, bad, w):
    h = Harness(cfg)
    h.arm()
    h.cruise(0.8, w, n=100)
    good = h.log[-1][2]
    kw = {"frame": dict(frame=FRAME_BAD), "reference": dict(ref_ok=False),
          "target": dict(target=(bad, bad)), "output": dict(u=(bad, 0.1))}[where]
    kw.setdefault("target", (0.8, w))
    d, cmd, flags = h.step(**kw)
    assert all(math.isfinite(x) for x in cmd[:2])
    assert flags & FLAG_HOLD
    if where == "output":
        assert flags & FLAG_BAD_OUTPUT
        assert cmd == good  # the last good command, held for this one period
    assert d.mode == RUNNING
    for k in range(200):  # the bad value persists
        d, cmd, flags = h.step(**kw)
        assert all(math.isfinite(x) for x in cmd[:2])
        assert abs(cmd[0]) <= cfg.limits.u_max[0] and abs(cmd[1]) <= cfg.limits.u_max[1]
        if k == 0:
            assert d.mode == STOPPING  # controlled stop from the next period
        if d.mode == STOPPED or d.state == FAULT:
            break
    assert d.mode == STOPPED or d.state == FAULT


def test_implausible_frame_untrusts_the_encoders_until_reset(cfg):
    """S3: after one implausible frame, plausible-looking frames are not used (a jumped counter
    may be offset or jump again): open-loop stop, S2 latch 25T after the last trusted frame;
    a reset with a plausible frame trusts them again (a missing frame does not untrust)."""
    h = Harness(cfg)
    h.arm()
    h.cruise(1.0, n=100)
    t_last = h.log[-1][0]
    d, cmd, flags = h.step(frame=FRAME_BAD, target=(1.0, 0.0))
    assert flags & FLAG_HOLD and flags & FLAG_BAD_FRAME and d.mode == RUNNING
    for k in range(1, 40):
        d, cmd, flags = h.step(target=(1.0, 0.0))  # FRAME_OK, finite: still not trusted
        assert flags & FLAG_BAD_FRAME
        if k == 1:
            assert d.mode == STOPPING and d.drive == "open" and flags & FLAG_OPEN_LOOP
        if d.state == FAULT:
            break
    assert d.state == FAULT and d.t - t_last == pytest.approx(25 * TS)
    assert cmd == (0.0, 0.0, False)
    d, _, flags = h.step(request="reset")
    assert d.state == INACTIVE and not flags & FLAG_BAD_FRAME
    d = h.arm()
    assert d.mode == RUNNING
    d, _, flags = h.step(target=(0.5, 0.0))
    assert d.mode == RUNNING and not flags & FLAG_BAD_FRAME
    # a missing frame is S2 (stale), not S3: it does not untrust the encoders
    h.step(frame=FRAME_MISSING, target=(0.5, 0.0))
    d, _, flags = h.step(target=(0.5, 0.0))
    assert d.mode == RUNNING and not flags & FLAG_BAD_FRAME


def test_check_frame_plausibility(cfg, paper_model):
    g = paper_model.geometry
    # physical maximum per period from the limits and geometry
    per_period = cfg.max_ticks_per_s[0] * TS
    rim = paper_model.limits.wheel_speed_max
    assert per_period == pytest.approx(2.0 * rim * TS / (math.pi * g.d_right) * g.ticks_per_rev)
    ok = int(per_period)
    assert check_frame(cfg, True, 1000 + ok, 1000, 1000, 1000, TS) == FRAME_OK
    assert check_frame(cfg, True, 1000 + ok + 3, 1000, 1000, 1000, TS) == FRAME_BAD
    assert check_frame(cfg, True, 1000 + 3 * ok, 1000, 1000, 1000, 3 * TS) == FRAME_OK
    assert check_frame(cfg, True, 5, 2**32 - 5, 2**32 - 5, 5, TS) == FRAME_OK  # wrap
    for bad in (math.nan, math.inf, -math.inf, 1.5, 2**40, "x", None, True):
        assert check_frame(cfg, True, bad, 0, 0, 0, TS) == FRAME_BAD
    assert check_frame(cfg, False, 0, 0, 0, 0, TS) == FRAME_MISSING
    assert check_frame(cfg, True, 12345, 678, None, None, TS) == FRAME_OK  # first frame


def test_reference_plausibility(cfg):
    assert reference_plausible(cfg, (1.0, 2.0, 0.3, 0.5, 0.1))
    for bad in ((math.nan, 0, 0, 0.5, 0), (0, 0, 0, math.inf, 0), (0, 0, 0, 10.0, 0),
                (1e9, 0, 0, 0.5, 0), (0, 0, 0, 0.5, -9.0), (0, 0)):
        assert not reference_plausible(cfg, bad)


# --------------------------------------------------------------------------- S5

def test_overruns_counted_fallback_after_more_than_5_in_1s(cfg):
    h = Harness(cfg)
    h.arm()
    h.cruise(1.2, n=150)
    for i in range(5):  # five overruns within a second: counted, no fallback
        d, _, flags = h.step(cycle=1.6 * TS, target=(1.2, 0.0))
        assert not flags & FLAG_FALLBACK
        h.cruise(1.2, n=5)
    assert h.st.deadline.overruns == 5
    d, _, flags = h.step(cycle=2.0 * TS, target=(1.2, 0.0))
    assert flags & FLAG_FALLBACK and h.st.deadline.overruns == 6
    d = h.cruise(1.2, n=200)
    assert d.v_target == pytest.approx(cfg.fallback_scale * cfg.limits.v_max)
    assert not d.learn
    # not an overrun: 1.5 T exactly
    n0 = h.st.deadline.overruns
    h.step(cycle=1.5 * TS, target=(1.2, 0.0))
    assert h.st.deadline.overruns == n0


def test_spread_overruns_do_not_trigger_fallback(cfg):
    h = Harness(cfg)
    h.arm()
    for _ in range(12):  # one overrun every 0.3 s: at most 4 in any second
        h.step(cycle=2.0 * TS, target=(1.0, 0.0))
        d = h.cruise(1.0, n=14)
    assert h.st.deadline.overruns == 12
    assert not d.flags & FLAG_FALLBACK and d.v_target == pytest.approx(1.0)


def test_late_cycles_advance_ramps_by_one_period_only(cfg):
    # no catch-up: a stop ramp falls by a_dec * T per cycle however late the cycle is
    h = Harness(cfg)
    h.arm()
    h.cruise(1.0, n=150)
    d0, *_ = h.step(request="stop", target=(1.0, 0.0))
    d1, *_ = h.step(cycle=5 * TS, target=(1.0, 0.0))
    assert d0.v_target - d1.v_target == pytest.approx(cfg.a_dec * TS, rel=1e-9)


# --------------------------------------------------------------------------- S6

def test_rearm_needs_half_a_second_of_neutral_input(cfg):
    h = Harness(cfg)
    h.arm()
    h.cruise(0.5, n=50)
    h.step(request="stop", target=(0.5, 0.0))
    for _ in range(200):
        d, *_ = h.step(target=(0.5, 0.0))
        if d.mode == STOPPED:
            break
    assert d.mode == STOPPED
    for _ in range(20):  # 0.4 s of re-arm ...
        d, cmd, _ = h.step(request="arm", target=(0.5, 0.0))
    d, cmd, _ = h.step(request="arm", meas=(0.1, 0.0))  # ... interrupted: chair not at rest
    for _ in range(20):
        d, cmd, _ = h.step(request="arm", target=(0.5, 0.0))
    assert d.mode == STOPPED and cmd == (0.0, 0.0, False)
    for _ in range(6):
        d, cmd, _ = h.step(request="arm", target=(0.5, 0.0))
    assert d.mode == RUNNING and cmd == (0.0, 0.0, True)
    # a non-neutral user input also restarts the timer
    h2 = Harness(cfg)
    h2.step(request="configure")
    h2.step(request="activate")
    for k in range(60):
        d, *_ = h2.step(request="arm", neutral=(k % 20 != 0))
        assert d.mode == ARMING


def test_stop_keeps_curvature_and_drive_state(cfg):
    h = Harness(cfg)
    h.arm()
    h.cruise(0.6, 0.8, n=200)
    d, *_ = h.step(request="stop", target=(0.6, 0.8))
    assert d.mode == STOPPING and not d.reset_drive and d.drive == "closed"
    ratios = []
    while d.mode == STOPPING:
        if d.v_target > 1e-6:
            ratios.append(d.w_target / d.v_target)
        d, *_ = h.step(target=(0.6, 0.8))
    np.testing.assert_allclose(ratios, 0.8 / 0.6, rtol=1e-9)


def test_stop_starts_from_the_target_unless_the_chair_really_lags(cfg):
    """Measurement noise below one period of deceleration does not step the target (S4); a
    chair that lags by more is never asked to speed up (the stop starts from its speed)."""
    step = cfg.a_dec * TS
    for lag, first_drop in ((0.5 * step, step), (10 * step, 11 * step)):
        h = Harness(cfg)
        h.arm()
        d0 = h.cruise(1.0, n=150)
        d, *_ = h.step(request="stop", target=(1.0, 0.0), meas=(d0.v_target - lag, 0.0))
        assert d.mode == STOPPING
        assert d0.v_target - d.v_target == pytest.approx(first_drop, rel=1e-9)


def test_supervisor_step_is_pure(cfg):
    h = Harness(cfg)
    h.arm()
    h.cruise(0.5, n=20)
    x = SupervisorInputs(t=h.t, request=None, frame=FRAME_OK, v_meas=0.5, w_meas=0.0,
                         reference_ok=True, v_target=0.5, w_target=0.0, cycle_time=TS)
    a = supervisor_step(cfg, h.st, x)
    b = supervisor_step(cfg, h.st, x)
    assert a == b
    assert h.st._replace() == h.st


# --------------------------------------------------------------------------- records

RECORDS = (SupervisorInputs, Decision, SupervisorState, StopRamp, Arming, PendingStop, Deadline,
           Plausibility)


@pytest.mark.parametrize("record", RECORDS, ids=lambda r: r.__name__)
def test_records_are_built_by_name_only_so_no_field_can_misalign(record):
    names = record._fields
    values = {n: f"<{n}>" for n in names}  # a distinct value per field
    rec = record(**values)
    assert all(getattr(rec, n) == f"<{n}>" for n in names)
    with pytest.raises(TypeError):
        record(*values.values())  # positional filling is refused
    with pytest.raises(TypeError):
        rec._replace(no_such_field=1.0)  # so is an unknown name
    other = rec._replace(**{names[0]: "new"})
    assert getattr(other, names[0]) == "new"
    assert all(getattr(other, n) == f"<{n}>" for n in names[1:])


def test_a_field_added_in_the_middle_shifts_nothing():
    """A Decision with a new field inserted after ``mode``: the code that builds a Decision by
    name either fails loudly (the new field is missing) or puts every value where it belongs;
    with positional filling the new field would have silently taken the drive mode."""
    fields = [(n, object) for n in Decision._fields]
    fields.insert(2, ("new_field", object))
    Grown = keyword_only(NamedTuple("Grown", fields))
    values = {n: f"<{n}>" for n in Decision._fields}
    with pytest.raises(TypeError, match="new_field"):
        Grown(**values)
    grown = Grown(**values, new_field="<new>")
    assert grown.new_field == "<new>"
    assert all(getattr(grown, n) == f"<{n}>" for n in Decision._fields)


def test_states_and_modes_keep_their_logged_values():
    assert [s.value for s in STATES] == ["unconfigured", "inactive", "active", "fault"]
    assert [m.value for m in MODES] == ["arming", "running", "stopping", "stopped"]
    assert FAULT == "fault" and STOPPED == "stopped" and str(STOPPED) == "stopped"
    assert json.dumps({"final_state": FAULT, "final_mode": STOPPED}) == \
        '{"final_state": "fault", "final_mode": "stopped"}'
    assert [r.value for r in Request] == [r for r in REQUESTS if r is not None]


def test_a_new_activation_forgets_the_previous_runs_stop(cfg):
    """Activation starts a fresh run: the previous run's reason and any stop it had scheduled
    are forgotten. (1) An activation that latches at once (no data while INACTIVE) records
    "no encoder data" even after a run that ended with a reason. (2) A bad controller output
    held in the period before an S2 latch leaves a scheduled open-loop stop; after reset and a
    new activation, a requested stop is closed-loop (valid data, healthy controller)."""
    h = Harness(cfg)
    h.arm()
    h.cruise(0.5, n=20)
    h.step(request="stop", target=(0.5, 0.0))
    for _ in range(200):
        d, *_ = h.step()
        if d.mode == STOPPED:
            break
    d, *_ = h.step(request="deactivate")
    assert d.state == INACTIVE and h.st.reason == "stop requested"
    for _ in range(30):
        h.step(frame=FRAME_MISSING)
    d, *_ = h.step(request="activate", frame=FRAME_MISSING)
    assert d.state == FAULT and h.st.reason == "no encoder data" == d.reason

    h = Harness(cfg)
    h.arm()
    h.cruise(0.5, n=20)
    # a stop scheduled by a bad output, then a 0.6 s stall of the process: the S2 latch first
    d, _, flags = h.step(target=(0.5, 0.0), u=(math.nan, 0.0), cycle=30 * TS)
    assert flags & FLAG_BAD_OUTPUT and h.st.pending is not None
    d, *_ = h.step(frame=FRAME_MISSING)
    assert d.state == FAULT
    assert h.step(request="reset")[0].state == INACTIVE
    d = h.arm()
    assert d.mode == RUNNING and h.st.pending is None and h.st.reason == ""
    h.cruise(0.5, n=20)
    d, _, flags = h.step(request="stop", target=(0.5, 0.0))
    assert d.mode == STOPPING and d.drive == "closed" and not flags & FLAG_OPEN_LOOP
