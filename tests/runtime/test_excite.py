"""chairpilot.runtime.excite: the open-loop experiment under the supervisor, on the simulated chair.

The experiment runs in the loop of ``run`` (:func:`chairpilot.runtime.loop.run_loop` with the
signal as its open-loop command source). The log holds what the encoders measured (the period
mean) against the inputs held over each period, uniformly sampled; every stop is the
supervisor's open-loop one (S18: the radius and a measured speed beyond its limit are its
open-loop mode's S10 checks, a request asks for it), stale or bad data, late cycles and
interrupts end the log where they happen while the chair is stopped, and the chair is held
braked until at rest before the deactivation (S13).
"""

from __future__ import annotations

import csv
import math
from dataclasses import replace

import numpy as np
import pytest

from chairpilot.hw_io.base import Command
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.supervisor import FLAG_IMPLAUSIBLE_MOTION
from chairpilot.runtime.excitation import ExcitationError, excitation_signal
from chairpilot.runtime.excite import (LOG_FIELDS, excite_config, plan_excitation, predict_motion,
                                       run_excitation)
from chairpilot.runtime.termination import StopRequest
from chairpilot.simulation.faults import FaultyBackend
from chairpilot.simulation.sim_chair import SimChair

TS = 0.02


def _signal(model, *, duration=20.0, amplitude=0.3, kind="prbs", seed=0):
    return excitation_signal(kind, duration=duration, ts=model.ts,
                             amplitude=(amplitude, amplitude), seed=seed)


class _Recorder:
    """Per period: the record, and the chair's ground truth after it (wheel angles, pose,
    speed) -- and every command the chair received."""

    def __init__(self, chair):
        self.chair, self.records, self.truth = chair, [], []

    def __call__(self, rec):
        c = self.chair
        self.records.append(rec)
        self.truth.append((*c.wheel_angles, *c.true_pose, *c.true_velocity))


class _Spy:
    """A backend wrapper recording what was written and when."""

    def __init__(self, backend):
        self.backend, self.written = backend, []

    def __getattr__(self, name):
        return getattr(self.backend, name)

    def configure(self):
        self.backend.configure()

    def activate(self):
        self.backend.activate()

    def deactivate(self):
        self.backend.deactivate()

    def read(self, t, dt):
        return self.backend.read(t, dt)

    def write(self, t, dt, cmd):
        self.written.append((t, cmd))
        self.backend.write(t, dt, cmd)


def _read_log(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == LOG_FIELDS
    return np.array([[float(x) for x in r] for r in rows[1:]])


def _run(model, signal, tmp_path, *, backend=None, config=None, clock=None, **kw):
    chair = SimChair.from_model(model)
    rec = _Recorder(chair)
    res = run_excitation(backend if backend is not None else chair, signal,
                         config or excite_config(model), clock=clock or SimClock(model.ts),
                         log=tmp_path / "log.csv", on_record=rec, **kw)
    return res, rec, chair


def test_a_whole_experiment_logs_the_period_mean_against_the_held_inputs(paper_model, tmp_path):
    sig = _signal(paper_model)
    chair = SimChair.from_model(paper_model)
    spy = _Spy(chair)
    rec = _Recorder(chair)
    res = run_excitation(spy, sig, excite_config(paper_model), clock=SimClock(TS),
                         log=tmp_path / "log.csv", on_record=rec)
    assert res.completed and res.reason == "" and res.final_state == "inactive"
    log = _read_log(tmp_path / "log.csv")
    assert res.samples == log.shape[0] == sig.n
    assert np.allclose(np.diff(log[:, 0]), TS, rtol=0, atol=1e-9)  # uniform
    assert np.array_equal(log[:, 1:3], sig.u)  # the signal, sample for sample
    # u(k) is what was written at t(k) and held until t(k+1)
    written = {round(t, 9): c for t, c in spy.written}
    for row in log[::97]:
        c = written[round(row[0], 9)]
        assert (c.u1, c.u2, c.enable) == (row[1], row[2], True)
    # v(k), w(k): the change of the wheel angles over the period ending at t(k) (mean speed),
    # not the speed at t(k); equal up to the encoder's quantisation
    logged = {round(t, 9) for t in log[:, 0]}
    truth = np.array([tr for r, tr in zip(rec.records, rec.truth) if round(r.t, 9) in logged])
    g = paper_model.geometry
    dphi = np.diff(truth[:, :2], axis=0)
    v_mean = (g.d_right * dphi[:, 0] + g.d_left * dphi[:, 1]) / 4.0 / TS
    w_mean = (g.d_right * dphi[:, 0] - g.d_left * dphi[:, 1]) / (2.0 * g.wheelbase) / TS
    tick_v = math.pi * g.d_right / g.ticks_per_rev / TS  # one tick of one wheel, in v
    assert np.max(np.abs(log[1:, 3] - v_mean)) <= tick_v
    assert np.max(np.abs(log[1:, 4] - w_mean)) <= 2 * tick_v / g.wheelbase
    v_inst = truth[1:, 5]  # the speed at t(k) is the wrong quantity: further off
    assert np.std(log[1:, 3] - v_mean) < 0.8 * np.std(log[1:, 3] - v_inst)
    # no motion command outside the experiment, and the chair ends at rest near its start
    first = next(i for i, r in enumerate(rec.records) if r.mode == "running")
    assert not any(r.enable for r in rec.records[:first])
    assert res.max_radius_m < 1.5
    assert math.hypot(*chair.true_pose[:2]) < 0.5 and abs(chair.true_velocity[0]) < 0.02


def test_leaving_the_radius_stops_at_the_deceleration_limit(paper_model, tmp_path):
    """A 0.9 m radius: the stop starts early enough that the chair stays inside it; the inputs
    ramp down (no jump), and the chair comes to rest."""
    cfg = excite_config(paper_model, radius_m=0.9)
    sig = _signal(paper_model, amplitude=0.3, duration=30.0)
    res, rec, chair = _run(paper_model, sig, tmp_path, config=cfg)
    assert not res.completed and "radius" in res.reason
    truth = np.array(rec.truth)
    assert np.max(np.hypot(truth[:, 2], truth[:, 3])) <= 0.9
    stop = [r for r in rec.records if r.mode == "stopping" and r.enable]
    assert len(stop) > 3
    u = np.array([(r.u1, r.u2) for r in stop])
    assert np.all(np.abs(np.diff(u, axis=0)) <= np.abs(u[0]) * TS / cfg.ts / 0.1 + 1e-12)
    # the supervisor's S18 stop: within u_max, and the chair slows down from where it began
    # (up to one encoder tick of the measured speed)
    assert np.all(np.abs(u) <= np.asarray(paper_model.limits.u_max) + 1e-12)
    vm = np.abs([r.v for r in stop])
    g = paper_model.geometry
    assert np.all(np.diff(vm) <= math.pi * g.d_right / g.ticks_per_rev / TS + 1e-9)
    v = truth[:, 5]
    k0 = next(i for i, r in enumerate(rec.records) if r.mode == "stopping")
    k1 = next(i for i, r in enumerate(rec.records) if i > k0 and not r.enable)  # the brakes
    decel = np.diff(np.abs(v[k0:k1])) / TS
    assert np.max(-decel) <= paper_model.limits.a_max * 1.25  # within the limit (+ lag)
    after = rec.records[k1 + 1:]  # braked, stopped, until at rest (S13), then deactivated
    assert not any(r.enable for r in after) and after[-1].state == "inactive"
    assert all(r.mode == "stopped" for r in after[:-1])
    assert after[-1].t - rec.records[k1].t >= excite_config(paper_model).post_fault_s - 1e-9
    assert abs(chair.true_velocity[0]) < 0.02
    log = _read_log(tmp_path / "log.csv")
    assert np.allclose(np.diff(log[:, 0]), TS, atol=1e-9)
    assert res.samples == log.shape[0] and log.shape[0] < sig.n


def test_a_measured_speed_beyond_its_limit_stops_the_experiment(paper_model, tmp_path):
    slow = replace(paper_model, limits=replace(paper_model.limits, v_max=0.15))
    res, rec, chair = _run(slow, _signal(slow, amplitude=0.5), tmp_path)
    assert not res.completed and "v_max" in res.reason
    assert abs(chair.true_velocity[0]) < 0.02 and res.final_state == "inactive"


@pytest.mark.parametrize("fault, words", [("encoder_dropout@6", "missing"),
                                          ("encoder_nan@6", "implausible")])
def test_stale_or_bad_data_end_the_log_there_and_stop_the_chair(paper_model, tmp_path, fault,
                                                                words):
    chair = SimChair.from_model(paper_model)
    backend = FaultyBackend(chair, [fault], ts=TS)
    rec = _Recorder(chair)
    res = run_excitation(backend, _signal(paper_model), excite_config(paper_model),
                         clock=SimClock(TS), log=tmp_path / "log.csv", on_record=rec)
    assert not res.completed and words in res.reason
    log = _read_log(tmp_path / "log.csv")
    assert log[-1, 0] < 6.0 and np.allclose(np.diff(log[:, 0]), TS, atol=1e-9)
    assert np.all(np.isfinite(log))
    assert all(not r.enable for r in rec.records[-2:])
    # S2: below 0.02 m/s within v0 / a_dec + 4 T of the fault (the chair, braked once the
    # run has ended, is followed on)
    v0 = max(abs(tr[5]) for r, tr in zip(rec.records, rec.truth) if r.t <= 6.0 + 1e-9)
    deadline = 6.0 + v0 / paper_model.limits.a_max + 4 * TS
    t = rec.records[-1].t
    while t < deadline - 1e-9:
        t += TS
        chair.read(t, TS)
    assert abs(chair.true_velocity[0]) < 0.02


def test_a_late_cycle_ends_the_log_before_it(paper_model, tmp_path):
    clock = SimClock(TS, delay_fn=lambda k, t: 0.05 if k == 400 else 0.0)
    res, rec, chair = _run(paper_model, _signal(paper_model), tmp_path, clock=clock)
    assert not res.completed and "late" in res.reason
    log = _read_log(tmp_path / "log.csv")
    assert np.allclose(np.diff(log[:, 0]), TS, atol=1e-9)
    assert abs(chair.true_velocity[0]) < 0.02


def test_a_stop_request_stops_the_chair_and_keeps_the_log(paper_model, tmp_path):
    """S11 through the loop's termination: a signal mid-experiment is a controlled stop, the
    log so far is kept and the run returns normally, naming the signal."""
    stop = StopRequest()
    chair = SimChair.from_model(paper_model)
    rec = _Recorder(chair)

    def on_record(r):
        rec(r)
        if len(rec.records) == 300:
            stop.request(2)  # SIGINT
    res = run_excitation(chair, _signal(paper_model), excite_config(paper_model),
                         clock=SimClock(TS), log=tmp_path / "log.csv", on_record=on_record,
                         stop=stop)
    assert not res.completed and res.reason == "interrupted (SIGINT)"
    log = _read_log(tmp_path / "log.csv")
    assert 200 < log.shape[0] < 400 and res.log == str(tmp_path / "log.csv")
    assert np.allclose(np.diff(log[:, 0]), TS, atol=1e-9)
    # the stop began the next period, as a requested one (S18 through the drive model)
    assert rec.records[300].mode == "stopping" and rec.records[299].mode == "running"
    assert abs(chair.true_velocity[0]) < 0.02 and res.final_state == "inactive"


def test_an_exception_brakes_and_keeps_what_was_logged(paper_model, tmp_path):
    chair = SimChair.from_model(paper_model)

    class Boom(_Spy):
        def read(self, t, dt):
            if t > 5.0:
                raise KeyboardInterrupt
            return self.backend.read(t, dt)
    spy = Boom(chair)
    with pytest.raises(KeyboardInterrupt):
        run_excitation(spy, _signal(paper_model), excite_config(paper_model),
                       clock=SimClock(TS), log=tmp_path / "log.csv")
    assert chair.braking and not chair.active
    log = _read_log(tmp_path / "log.csv")
    assert log.shape[0] > 100 and np.allclose(np.diff(log[:, 0]), TS, atol=1e-9)
    assert not list(tmp_path.glob(".*tmp*")) and len(list(tmp_path.iterdir())) == 1


def test_nothing_moves_before_the_re_arm_and_the_first_command_is_zero(paper_model, tmp_path):
    res, rec, _ = _run(paper_model, _signal(paper_model), tmp_path)
    first = next(i for i, r in enumerate(rec.records) if r.enable)
    assert rec.records[first].u1 == rec.records[first].u2 == 0.0
    assert rec.records[first].t >= 0.5 - 1e-9  # the neutral re-arm (S6)
    assert [r.state for r in rec.records[:2]] == ["inactive", "active"]  # configure, activate


def test_the_prediction_is_the_nominal_chair(paper_model):
    sig = _signal(paper_model)
    pred = predict_motion(paper_model.plant, paper_model.geometry, np.asarray(sig.u), TS)
    chair = SimChair.from_model(paper_model)
    v = []
    with chair:
        for k in range(sig.n):
            chair.read(k * TS, TS)
            v.append(chair.true_velocity)
            chair.write(k * TS, TS, Command(*sig.at(k), True))
    v = np.abs(np.array(v))
    assert pred.v_peak == pytest.approx(v[:, 0].max(), rel=1e-6)
    assert pred.w_peak == pytest.approx(v[:, 1].max(), rel=1e-6)


def test_the_plan_keeps_the_nominal_chair_within_its_limits(paper_model):
    plan = plan_excitation(paper_model, kind="prbs", duration=30.0, repeats=2)
    lim, p = paper_model.limits, plan.prediction
    assert 0 < plan.amplitude[0] <= lim.u_max[0] / 3 + 1e-12 and plan.chosen_by
    assert p.v_peak <= 0.8 * lim.v_max and p.a_peak <= 0.8 * lim.a_max + 1e-9
    assert p.alpha_peak <= 0.8 * lim.alpha_max + 1e-9 and p.radius_m <= 0.8 * 3.0
    assert [s.seed for s in plan.signals] == [0, 1] and plan.warnings == ()
    loud = plan_excitation(paper_model, kind="prbs", duration=30.0, repeats=1, amplitude=0.6)
    assert loud.amplitude == (0.6, 0.6) and any("a_max" in w for w in loud.warnings)


@pytest.mark.parametrize("amplitude, words", [(2.0, r"\(0, 1.5\]"), (1.5, "use at most")])
def test_the_plan_refuses_an_amplitude_the_chair_cannot_take(paper_model, amplitude, words):
    with pytest.raises(ExcitationError, match=words):
        plan_excitation(paper_model, kind="steps", duration=30.0, repeats=1,
                        amplitude=amplitude)


def test_the_signal_must_have_the_chairs_period(paper_model, tmp_path):
    sig = excitation_signal("prbs", duration=20.0, ts=0.01, amplitude=(0.3, 0.3))
    with pytest.raises(ExcitationError, match="period"):
        run_excitation(SimChair.from_model(paper_model), sig, excite_config(paper_model),
                       clock=SimClock(TS))


def test_the_same_experiment_over_the_serial_protocol(paper_model, tmp_path):
    """The serial backend against the emulated chair in lock-step (one period per set-point)
    on a simulated clock, the backend's time-outs on the emulator's time (no read depends on
    the machine's load): the call sequence of the simulation, through the protocol -- the
    same log to float32 set-point precision."""
    pytest.importorskip("serial")
    from chairpilot.simulation.emulators.serial import Emulator
    from chairpilot.hw_io.serial_chair import SerialChair

    sig = _signal(paper_model, duration=16.0)
    ref, _, _ = _run(paper_model, sig, tmp_path)
    ref_log = _read_log(tmp_path / "log.csv")
    clock = SimClock(TS)
    with Emulator.from_model(paper_model, lockstep=True) as emu:
        chair = SerialChair(emu.path, ts=TS, read_timeout_s=TS, clock=emu.device_time(clock))
        try:
            res = run_excitation(chair, sig, excite_config(paper_model), clock=clock,
                                 log=tmp_path / "serial.csv")
        finally:
            chair.close()
    log = _read_log(tmp_path / "serial.csv")
    assert res.completed, res
    n = min(len(log), len(ref_log))
    assert n > 300 and np.allclose(np.diff(log[:, 0]), TS, atol=1e-9)
    assert np.allclose(log[:n, 1:3], ref_log[:n, 1:3], atol=1e-6)  # float32 set-points
    assert np.max(np.abs(log[:n, 3] - ref_log[:n, 3])) < 0.02  # a tick, at most


@pytest.mark.parametrize("fault", ["encoder_freeze@6", "stuck_wheel@6"])
def test_frozen_encoders_or_a_stuck_wheel_are_caught_in_an_experiment_too(paper_model, tmp_path,
                                                                         fault):
    """S17 in the open-loop mode (the wheel checks against the drive model's prediction, with
    the experiment's wider stall ratio): valid frames that stop counting, or a wheel that stops
    turning, while the signal drives the chair -> a stop that ends in a latched fault."""
    chair = SimChair.from_model(paper_model)
    backend = FaultyBackend(chair, [fault], ts=TS)
    rec = _Recorder(chair)
    res = run_excitation(backend, _signal(paper_model), excite_config(paper_model),
                         clock=SimClock(TS), log=tmp_path / "log.csv", on_record=rec)
    assert not res.completed and "implausible motion" in res.reason
    assert res.final_state == "fault"
    trip = next(r.t for r in rec.records if r.flags & FLAG_IMPLAUSIBLE_MOTION)
    assert 6.0 < trip < 6.0 + 1.0, trip
