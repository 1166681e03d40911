"""The open-loop command source of the run loop (chairpilot.runtime.loop: OpenLoopConfig,
open_loop_step, run_loop) and excite's log on it (chairpilot.runtime.excite: ExciteSource,
ExciteLog): one real-time shell for ``run`` and ``excite``."""

from __future__ import annotations

import math
from dataclasses import replace
import numpy as np
import pytest

from chairpilot.hw_io.base import Measurement
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.excitation import excitation_signal
from chairpilot.runtime.excite import ExciteLog, ExciteSource, excite_config
from chairpilot.runtime.loop import (OpenLoopConfig, StepRecord, late_by, open_loop_init,
                                     open_loop_step, run_loop)
from chairpilot.runtime.supervisor import FLAG_BAD_FRAME, supervisor_config
from chairpilot.simulation.sim_chair import SimChair

TS = 0.02


def _open(model, source, **kw):
    c = excite_config(model)
    return OpenLoopConfig(source=source, geometry=c.geometry, limits=c.limits,
                          supervisor=c.supervisor, ts=c.ts, **kw)


def _source(model, duration=20.0):
    return ExciteSource(excitation_signal("prbs", duration=duration, ts=model.ts,
                                          amplitude=(0.3, 0.3), seed=0))


def _to_running(cfg):
    """configure, activate, the neutral re-arm: the chair standing still (frames every period)
    until the supervisor runs; returns (state, t, records)."""
    st, t, recs = open_loop_init(cfg), 0.0, []
    for k in range(200):
        t = k * TS
        req = "configure" if k == 0 else "activate" if k == 1 else "arm"
        _, st, rec = open_loop_step(cfg, st, Measurement(t, 0, 0, k, True), t, request=req)
        recs.append(rec)
        if rec.mode == "running":
            return st, t, recs
    raise AssertionError("never armed")


def test_the_source_plays_one_sample_per_running_period_and_none_before(paper_model):
    cfg = _open(paper_model, _source(paper_model))
    st, t, recs = _to_running(cfg)
    assert all(r.ref_time == 0.0 and not r.enable for r in recs[:-1])  # nothing before
    assert st.played == 1 and recs[-1].enable and recs[-1].u1 == recs[-1].u2 == 0.0  # S1
    for k in range(1, 50):
        t += TS
        cmd, st, rec = open_loop_step(cfg, st, Measurement(t, 0, 0, 0, True), t)
        if rec.mode != "running":
            break
        assert st.played == k + 1 and rec.ref_time == pytest.approx((k + 1) * TS)
        assert (rec.u_v, rec.u_w) == cfg.source.at(k)  # the source's sample, before the gate
        assert (cmd.u1, cmd.u2, cmd.enable) == (rec.u1, rec.u2, True)


@pytest.mark.parametrize("frame, cycle, words", [
    (Measurement(0.0, 0, 0, 0, False), TS, "encoder frame missing"),
    (Measurement(0.0, 0, 0, 0, True), 2.5 * TS, "30.0 ms late"),
])
def test_the_sources_own_stop_starts_in_the_same_period(paper_model, frame, cycle, words):
    cfg = _open(paper_model, _source(paper_model))
    st, t, _ = _to_running(cfg)
    for _ in range(20):
        t += TS
        _, st, rec = open_loop_step(cfg, st, Measurement(t, 0, 0, 0, True), t)
    played = st.played
    t += cycle
    _, st, rec = open_loop_step(cfg, st, replace(frame, t=t), t, cycle_time=cycle)
    assert rec.mode in ("stopping", "stopped") and words in st.reason and st.played == played
    t += TS  # the reason is kept; the stop goes on
    _, st2, _ = open_loop_step(cfg, st, Measurement(t, 0, 0, 0, True), t)
    assert st2.reason == st.reason


def test_an_open_loop_run_needs_the_open_loop_supervisor(paper_model):
    c = excite_config(paper_model)
    closed = supervisor_config(paper_model.limits, paper_model.geometry, TS,
                               plant=paper_model.plant)
    with pytest.raises(ChairpilotError, match="open-loop mode"):
        OpenLoopConfig(source=_source(paper_model), geometry=c.geometry, limits=c.limits,
                       supervisor=closed, ts=TS)
    with pytest.raises(ChairpilotError, match="odometry method 'x'"):
        OpenLoopConfig(source=_source(paper_model), geometry=c.geometry, limits=c.limits,
                       supervisor=c.supervisor, ts=TS, odometry_method="x")


class _StopsAt:
    """A command source (not excite's): a constant input that asks to stop at sample ``k``."""

    def __init__(self, n, k, u=(0.3, 0.0)):
        self.n, self.k, self.u = n, k, u

    def at(self, k):
        return self.u

    def stop_cause(self, k, frame, late):
        return "the source had enough" if k >= self.k else ""


def test_the_run_loop_plays_any_source_and_holds_the_chair_after_its_stop(paper_model):
    """The shell with an open-loop source: its stop starts in the period it asks for it, the
    supervisor's S18 stop brings the chair to rest, it is held braked for post_fault_s and
    until at rest (S13), then deactivated."""
    cfg = _open(paper_model, _StopsAt(1000, 150), post_fault_s=1.0)  # (default 3 s)
    chair = SimChair.from_model(paper_model)
    res = run_loop(chair, cfg, clock=SimClock(TS))
    recs = res.records
    k0 = next(i for i, r in enumerate(recs) if r.mode == "stopping")
    assert recs[k0 - 1].ref_time == pytest.approx(150 * TS)  # sample 150 never played
    assert res.state.reason == "the source had enough" and not res.events.completed
    assert res.events.reasons[0] == "the source had enough"
    k1 = next(i for i, r in enumerate(recs) if i > k0 and not r.enable)  # the brakes
    assert recs[-1].t - recs[k1].t >= 1.0 - 1e-9 and res.events.final_state == "inactive"
    assert not any(r.enable for r in recs[k1:]) and abs(chair.true_velocity[0]) < 0.02
    assert max(abs(r.u1) for r in recs) <= 0.3 + 1e-12


def test_a_source_played_to_its_end_completes(paper_model):
    cfg = _open(paper_model, _StopsAt(200, 10 ** 9, u=(0.0, 0.0)))
    res = run_loop(SimChair.from_model(paper_model), cfg, clock=SimClock(TS))
    assert res.events.completed and res.state.played == 200 and res.state.reason == ""
    assert res.events.phase == "done" and res.events.final_state == "inactive"


def _rec(t, *, mode="running", enable=True, frame=0, flags=0, cycle=TS, x=0.0):
    return StepRecord(t=t, k=0, x_r=0.0, y_r=0.0, theta_r=0.0, v_r=0.0, w_r=0.0, x=x, y=0.0,
                      theta=0.0, v_t=0.0, w_t=0.0, v_c=0.0, w_c=0.0, e_v=0.0, e_w=0.0,
                      u_v=0.0, u_w=0.0, u1=0.1, u2=0.2, enable=enable, v=0.3, w=0.4,
                      state="active", mode=mode, flags=flags, frame=frame, ref_time=0.0,
                      cycle_time=cycle, drive_fallback=False)


@pytest.mark.parametrize("bad", [dict(cycle=1.5 * TS), dict(frame=1), dict(frame=2),
                                 dict(flags=FLAG_BAD_FRAME), dict(enable=False)])
def test_the_log_holds_uniform_measured_rows_and_ends_at_the_first_other(tmp_path, bad):
    log = ExciteLog(tmp_path / "log.csv", TS)
    log.write(_rec(0.0, mode="arming", enable=False))  # before the signal: nothing
    for k in range(1, 6):
        log.write(_rec(k * TS, x=0.1 * k))
    log.write(_rec(6 * TS, x=0.6, **bad))
    for k in range(7, 10):  # good again: the log does not go on
        log.write(_rec(k * TS, x=0.1 * k))
    log.close()
    rows = (tmp_path / "log.csv").read_text().splitlines()
    assert rows[0] == "t,u1,u2,v,w,x,y,theta" and len(rows) == 1 + 5
    assert log.rows == 5 and log.last - log.first == pytest.approx(4 * TS)
    assert log.max_radius == pytest.approx(0.8)  # the distance is followed on


def test_a_log_with_no_row_is_dropped(tmp_path):
    log = ExciteLog(tmp_path / "log.csv", TS)
    log.write(_rec(0.0, mode="arming", enable=False))
    log.close()
    assert not (tmp_path / "log.csv").exists() and list(tmp_path.iterdir()) == []


def test_late_by():
    assert late_by(TS, TS) == 0.0 and late_by(TS + 1e-12, TS) == 0.0
    assert late_by(0.05, TS) == pytest.approx(0.03)
    assert math.isclose(late_by(3 * TS, TS), 2 * TS)


def test_the_same_log_through_the_loop_as_a_sink(paper_model, tmp_path):
    """run_loop with excite's source and log gives excite's log (run_excitation is the
    loop): bit for bit."""
    from chairpilot.runtime.excite import run_excitation

    src = _source(paper_model)
    res = run_excitation(SimChair.from_model(paper_model), src.signal,
                         excite_config(paper_model), clock=SimClock(TS),
                         log=tmp_path / "a.csv")
    sink = ExciteLog(tmp_path / "b.csv", TS)
    run_loop(SimChair.from_model(paper_model), _open(paper_model, src),
             clock=SimClock(TS), log=sink)
    sink.close()
    assert res.completed and res.samples == src.n
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    a = np.loadtxt(tmp_path / "a.csv", delimiter=",", skiprows=1)
    assert np.array_equal(a[:, 1:3], np.asarray(src.signal.u))
