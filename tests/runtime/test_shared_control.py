"""Shared control's step (pure): modes, the pause, a vanished device, the monitor's hook."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from chairpilot.runtime.collision import Scan
from chairpilot.runtime.model import load_model
from chairpilot.runtime.shared_control import shared_config, shared_init, shared_step
from chairpilot.runtime.supervisor import RUNNING, STOPPED, STOPPING, Request
from chairpilot.runtime.userinput import UserInput

LIMITS = load_model().limits
ANG = np.radians(np.arange(360.0))
WALL = Scan(t=0.0, ranges=np.where(np.cos(ANG) > 0.1, 1.2 / np.maximum(np.cos(ANG), 0.1),
                                   np.inf), angles=ANG)
POSE = (0.0, 0.0, 0.0)


def _step(cfg, state, *, t=0.0, user=UserInput(), scan=WALL, v_t=0.5, w_t=0.0, mode=RUNNING,
          request=None):
    return shared_step(cfg, state, t=t, user=user, scan=scan, pose=POSE, v_t=v_t, w_t=w_t,
                       sup_mode=mode, request=request, v_meas=v_t, v_ref=v_t)


def test_manual_maps_full_deflection_to_the_limits_and_ignores_the_scan():
    cfg = shared_config(LIMITS, mode="manual", monitor=True)
    out, _ = _step(cfg, shared_init(), user=UserInput(1.0, -1.0, False))
    assert (out.v, out.w) == (LIMITS.v_max, -LIMITS.w_max) and not out.tracking


def test_assist_reduces_the_users_command_near_a_wall():
    cfg = shared_config(LIMITS, mode="assist", monitor=True)
    out, st_ = _step(cfg, shared_init(), user=UserInput(1.0, 0.0, False))
    assert out.v_user == LIMITS.v_max and 0.0 < out.v < out.v_user
    assert st_.scale == out.monitor.scale < 1.0


def test_auto_pauses_on_a_deflection_and_resumes_after_a_neutral_second():
    cfg = shared_config(LIMITS, mode="auto")
    st_ = shared_init()
    out, st_ = _step(cfg, st_, t=1.0, user=UserInput(0.5, 0.0, False))
    assert out.request == Request.STOP and st_.paused
    out, st_ = _step(cfg, st_, t=1.02, user=UserInput(), mode=STOPPING)
    assert out.request == Request.STOP  # the stop runs to its end
    t = 1.04
    out, st_ = _step(cfg, st_, t=t, user=UserInput(), mode=STOPPED)
    assert out.request is None  # neutral for 0.02 s only
    while out.request != Request.ARM:
        t += 0.02
        out, st_ = _step(cfg, st_, t=t, user=UserInput(), mode=STOPPED)
    # the supervisor's re-arm takes its rearm_s after this: 1 s of neutral in all
    assert abs(t - 1.02 - (cfg.resume_s - cfg.rearm_s)) < 0.021
    out, st_ = _step(cfg, st_, t=t + 0.5, user=UserInput(), mode=RUNNING)
    assert not st_.paused and out.request is None


def test_a_vanished_device_stops_for_good_with_its_cause():
    cfg = shared_config(LIMITS, mode="auto")
    gone = UserInput(0.0, 0.0, False, False, "the input device /dev/x disappeared")
    out, st_ = _step(cfg, shared_init(), user=gone)
    assert out.request == Request.STOP and st_.ended and "disappeared" in st_.reason
    out, st_ = _step(cfg, st_, user=UserInput(), mode=STOPPED, request=Request.ARM)
    assert out.request == Request.STOP  # never re-armed


def test_a_non_finite_target_reaches_the_supervisor_unchanged():
    cfg = shared_config(LIMITS, mode="auto", monitor=True)
    out, _ = _step(cfg, shared_init(), v_t=math.nan)
    assert math.isnan(out.v)  # S3 judges it there


@settings(max_examples=200, deadline=None)
@given(st.floats(-1, 1), st.floats(-1, 1), st.floats(0.3, 8.0), st.floats(-math.pi, math.pi))
def test_assist_never_increases_the_users_command(x, y, dist, direction):
    cfg = shared_config(LIMITS, mode="assist", monitor=True)
    c = np.cos(ANG - direction)
    scan = Scan(t=0.0, ranges=np.where(c > 0.1, dist / np.maximum(c, 0.1), np.inf), angles=ANG)
    out, _ = _step(cfg, shared_init(), user=UserInput(x, y, False), scan=scan)
    assert abs(out.v) <= abs(out.v_user) and abs(out.w) <= abs(out.w_user)
    assert out.v * out.v_user >= 0.0 and out.w * out.w_user >= 0.0


def test_the_monitor_judges_the_limiters_way_from_its_rates():
    """assist: the user turns on the spot 45 cm before a wall while the chair still goes at
    0.6 m/s: the turn passes while the limiter holds its speed, and is stopped while it still
    accelerates (+0.8 m/s^2): the limiter's rates reach the monitor."""
    cfg = shared_config(LIMITS, mode="assist", monitor=True)
    user = UserInput(0.0, 1.0 / LIMITS.w_max, False)
    kw = dict(t=0.0, user=user, scan=WALL, pose=POSE, v_t=0.0, w_t=0.0, sup_mode=RUNNING,
              request=None, v_now=0.6)
    held, _ = shared_step(cfg, shared_init(), **kw)
    rising, _ = shared_step(cfg, shared_init(), a_now=0.8, **kw)
    assert held.w == held.w_user > 0.0 and held.monitor.action == "none"
    assert (rising.v, rising.w, rising.monitor.action) == (0.0, 0.0, "stop")
