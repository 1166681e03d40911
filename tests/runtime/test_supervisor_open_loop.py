"""SAFETY S10, S17, S18 in the supervisor's open-loop mode (an identification experiment: the
chair inputs are the command): the wheel checks against the drive model's prediction, the
speed bounds and the geofence as its checks, every stop the S18 feed-forward stop."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from drive_model_chair import DriveModelChair  # tests/runtime is on sys.path

from chairpilot.runtime.supervisor import (FAULT, FLAG_IMPLAUSIBLE_MOTION, FLAG_OPEN_LOOP,
                                           RUNNING, STOPPED, STOPPING, Drive,
                                           supervisor_config)


def _cfg(model, **kw):
    return supervisor_config(model.limits, model.geometry, model.ts, plant=model.plant,
                             open_loop=True, **kw)


class Chair(DriveModelChair):
    """The drive-model chair in an experiment: the inputs are the command, the position goes
    to the supervisor (the geofence)."""

    def step(self, u=(0.0, 0.0), *, request=None, meas=None):
        return super().step(request=request, meas=meas, u=u, x=self.x, y=0.0)

    def start(self):
        d = super().start()
        assert d.mode == RUNNING and self.st.origin == (self.x, 0.0)


def test_the_inputs_are_the_command_and_the_checks_follow_the_prediction(paper_model):
    ch = Chair(_cfg(paper_model))
    ch.start()
    peak = 0.0
    for k in range(150):  # a sign-alternating input: no velocity target, nothing trips
        u = (0.3 if (k // 40) % 2 == 0 else -0.3, 0.2)
        pred = ch.st.pred
        d, cmd, flags = ch.step(u)
        assert d.mode == RUNNING and d.drive == Drive.CLOSED
        assert not flags & FLAG_IMPLAUSIBLE_MOTION
        if k:  # the "command" the wheel checks see is the drive model's prediction
            assert (ch.st.limiter.v, ch.st.limiter.w) == (pred[1], pred[3]) == (d.v_target,
                                                                                d.w_target)
            peak = max(peak, abs(pred[1]))
    assert cmd[:2] == u and cmd[2] and peak > 0.2  # written as given


def test_the_closed_loop_supervisor_knows_no_geofence(paper_model):
    cfg = supervisor_config(paper_model.limits, paper_model.geometry, paper_model.ts,
                            plant=paper_model.plant, radius_m=0.1)
    ch = Chair(cfg)
    ch.step(request="configure")
    ch.step(request="activate")
    for _ in range(27):
        ch.step(request="arm")
    assert ch.st.origin is None


def test_the_geofence_stops_before_the_radius_with_the_s18_stop(paper_model):
    cfg = _cfg(paper_model, radius_m=1.0)
    ch = Chair(cfg)
    ch.start()
    x0 = ch.x
    reached = 0.0
    for _ in range(600):
        d, cmd, flags = ch.step((0.3, 0.0))
        reached = max(reached, ch.x - x0)
        if d.mode != RUNNING:
            break
    assert d.mode == STOPPING and "radius" in d.reason and d.drive == Drive.OPEN
    assert flags & FLAG_OPEN_LOOP and ch.st.stop.open_loop
    v0 = ch.v
    while d.mode == STOPPING:
        d, cmd, flags = ch.step((0.3, 0.0))  # the caller's inputs are ignored in the stop
        reached = max(reached, ch.x - x0)
    assert d.mode == STOPPED and d.state != FAULT  # a stop, not a fault
    for _ in range(50):
        ch.step()
        reached = max(reached, ch.x - x0)
    assert reached < 1.0 and v0 > 0.2 and abs(ch.v) < 0.01


def test_a_measured_speed_beyond_its_limit_stops_the_chair(paper_model):
    """A chair faster than its drive model (by half: within the wheel band) passes v_max."""
    slow = replace(paper_model, limits=replace(paper_model.limits, v_max=0.15))
    ch = Chair(_cfg(slow))
    ch.start()
    for _ in range(300):
        d, *_ = ch.step((0.3, 0.0), meas=lambda v, w: (1.5 * v, w))
        if d.mode != RUNNING:
            break
    assert d.mode == STOPPING and "v_max" in d.reason and d.state != FAULT


def test_a_chair_that_does_not_follow_the_prediction_is_implausible_motion(paper_model):
    """Frozen encoders (measured at rest) while the inputs drive the chair: S17's stall check
    against the prediction trips; the S18 stop ends in a latched fault."""
    ch = Chair(_cfg(paper_model))
    ch.start()
    tripped = None
    for k in range(200):
        d, _, flags = ch.step((0.5, 0.0), meas=lambda v, w: (0.0, 0.0))
        if flags & FLAG_IMPLAUSIBLE_MOTION:
            tripped = k
            break
    assert tripped is not None and "implausible motion" in d.reason
    for _ in range(100):
        d, *_ = ch.step(meas=lambda v, w: (0.0, 0.0))
    assert d.state == FAULT


def test_a_requested_stop_is_the_feed_forward_stop_at_the_deceleration_limit(paper_model):
    cfg = _cfg(paper_model)
    ch = Chair(cfg)
    ch.start()
    for _ in range(150):
        ch.step((0.4, 0.0))
    v = [ch.v]
    d, *_ = ch.step(request="stop")
    assert d.mode == STOPPING and d.drive == Drive.OPEN
    while d.mode == STOPPING:
        d, *_ = ch.step(request="stop")
        v.append(ch.v)
    decel = -np.diff(v) / cfg.ts
    assert d.mode == STOPPED and v[0] > 0.3
    assert np.max(decel) <= 1.3 * cfg.a_dec and math.fabs(v[-1]) < cfg.brake_speed
