"""S13 on the supervisor's own step: the closed-loop stop's feed-forward (the drive loops follow
the stop ramp instead of lagging it) and its end at ``stop_brake_v`` (the brakes take over from
a chair the drive loops would only let creep to rest), on the chair that is the drive model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from drive_model_chair import DriveModelChair  # tests/runtime is on sys.path

from chairpilot.runtime.supervisor import RUNNING, STOPPED, STOPPING, supervisor_config


@pytest.fixture(scope="module")
def cfg(paper_model):
    return supervisor_config(paper_model.limits, paper_model.geometry, paper_model.ts,
                             plant=paper_model.plant, wheel_band=10.0)


def _stop(cfg, *, v0=1.0, u=None, meas=None, limit_s=6.0):
    """Cruise at ``v0`` on the drive-model chair, request a stop; per period of the stop:
    (t, mode, ramp target, true speed, written inputs, enable). ``u``: the drive loops' chair
    inputs during the stop (None: the static inverse of the target, G(0)^-1 r); ``meas``: the
    measurement from the stop's second period on."""
    chair = DriveModelChair(cfg)
    assert chair.start().mode == RUNNING
    for _ in range(250):
        chair.step(target=(v0, 0.0), v_ref=v0)
    rows, t_end = [], chair.t + limit_s
    d, cmd, _ = chair.step(request="stop", target=(v0, 0.0), v_ref=v0, u=u)
    while d.mode in (STOPPING, STOPPED) and chair.t < t_end:
        rows.append((chair.t, d.mode, d.v_target, chair.v, cmd[:2], cmd[2]))
        if d.mode == STOPPED:
            break
        d, cmd, _ = chair.step(target=(v0, 0.0), v_ref=v0, u=u, meas=meas)
    return rows


def _end_of_ramp(rows):
    """The index of the first period whose ramp target is zero."""
    return next(i for i, r in enumerate(rows) if r[2] == 0.0)


@pytest.mark.parametrize("static", [True, False])
def test_the_closed_loop_stop_follows_its_ramp_with_the_feed_forward(cfg, static):
    """Drive loops that lag the ramp by its rate times the chair's lag (a static inverse of the
    target, or loops that hold their output from before the stop; no feedback here, so the
    full feed-forward, gain 1) are led onto it: at the
    ramp's end the chair is within 0.15 m/s of rest (the lead fades over the last 0.24 m/s;
    without it more than 0.5 m/s behind), and the stop is complete within v0/a_dec + 0.5 s
    (measured 1.50 s of 1.75 s; without 3.76 s, or never at rest), never reversing."""
    g = np.array(cfg.drive_gain).reshape(2, 2)
    hold = None if static else tuple(np.linalg.solve(g, [1.0, 0.0]))  # loops holding v0
    on = dataclasses.replace(cfg, loop_feedforward=static, stop_feedforward=1.0)
    off = dataclasses.replace(on, stop_feedforward=0.0)
    with_ff, without = _stop(on, u=hold), _stop(off, u=hold)
    k = _end_of_ramp(with_ff)
    assert with_ff[k][3] < 0.15, with_ff[k]
    assert without[_end_of_ramp(without)][3] > 0.5
    budget = 1.0 / cfg.a_dec + 0.5
    assert with_ff[-1][1] == STOPPED and with_ff[-1][0] - with_ff[0][0] <= budget
    assert without[-1][0] - without[0][0] > budget
    assert min(r[3] for r in with_ff) >= -0.005


def test_the_feed_forward_is_the_ramps_change_and_lead_through_the_drive_model(cfg):
    """While the governor's slow branch is not involved, the written inputs' steady-state
    speed is the loops' (holding v0) plus ``stop_feedforward`` times (r - r0) + (tau1 + tau2) r'
    (at gain 1 the open-loop stop's feed-forward r + (tau1 + tau2) r' in all); with the loops'
    own static feed-forward only the lead is added."""
    g = np.array(cfg.drive_gain).reshape(2, 2)
    lag = cfg.drive_lags[0] + cfg.drive_lags[1]
    u0 = tuple(np.linalg.solve(g, [1.0, 0.0]))
    for static in (False, True):
        rows = _stop(dataclasses.replace(cfg, loop_feedforward=static), u=u0)
        for prev, row in zip(rows, rows[1:]):
            r, rate = row[2], (row[2] - prev[2]) / cfg.ts
            if r < cfg.open_loop_fade + 0.05 or row[3] < 0.1:  # (the lead fades out there)
                continue
            z = (g @ np.array(row[4]))[0]
            k = cfg.stop_feedforward
            want = 1.0 + k * ((0.0 if static else r - 1.0) + lag * rate)
            assert z == pytest.approx(max(want, -1.0), abs=0.02), (static, row)


def test_a_closed_loop_stop_ends_with_the_brakes_once_slower_than_the_brake_speed(cfg):
    """The stop is complete (STOPPED, the drive off) the first period the chair is measured
    slower than ``stop_brake_v``; measured slower than ``stop_end_v`` (but not than
    ``stop_brake_v``), the period its ramp ends; faster, not until the settle time."""
    slow, end = cfg.stop_brake_v, cfg.stop_end_v
    assert 1.5 * slow < end
    for meas_v, done in ((0.5 * slow, "early"), (1.5 * slow, "ramp"), (1.2 * end, None)):
        # the chair measured as it goes, but never slower than meas_v
        rows = _stop(cfg, meas=lambda v, w, m=meas_v: (max(v, m), w), limit_s=2.0)
        assert all(r[1] == STOPPING and r[5] for r in rows[:-1])
        if done is None:
            assert rows[-1][1] == STOPPING and rows[-1][0] - rows[0][0] > 1.9
            continue
        assert rows[-1][1] == STOPPED and not rows[-1][5]
        ended = [r[2] == 0.0 for r in rows[:-1]]
        if done == "early":  # before the ramp's end
            assert not any(ended)
        else:  # STOPPING through the ramp, STOPPED the period it ends
            assert not any(ended) and rows[-2][2] > 0.0
            assert rows[-1][0] - rows[0][0] == pytest.approx(1.0 / cfg.a_dec, abs=0.1)


def test_the_end_of_the_paths_stop_does_not_brake_at_the_ramps_end(cfg):
    """At the end of the path the loops bring the chair to its goal: a chair measured slower
    than ``stop_end_v`` but not than ``stop_brake_v`` is not braked at the ramp's end."""
    meas_v = 1.5 * cfg.stop_brake_v
    chair = DriveModelChair(cfg)
    assert chair.start().mode == RUNNING
    for _ in range(250):
        chair.step(target=(1.0, 0.0), v_ref=1.0)
    d, *_ = chair.step(request="finish", target=(1.0, 0.0), v_ref=1.0)
    t0 = chair.t
    while d.mode == STOPPING and chair.t < t0 + 2.0:
        d, *_ = chair.step(target=(0.0, 0.0), v_ref=0.0,
                           meas=lambda v, w: (max(v, meas_v), w))
    assert d.mode == STOPPING and chair.t - t0 > 1.9
