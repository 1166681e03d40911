"""runtime/loop.py: the closed loop of Fig. 1 on the simulated chair (real runtime modules)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tracemalloc

import numpy as np
import pytest

from chairpilot.hw_io.errors import HardwareError
from chairpilot.simulation.sim_chair import SimChair
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.log import read_log
from chairpilot.runtime.metrics import GOAL_TOLERANCE
from chairpilot.runtime.loop import (Command, LoopState, StepRecord, loop_init, loop_step,
                          make_loop_config, run_loop)
from chairpilot.runtime.supervisor import (ACTIVE, ARMING, FAULT, FLAG_FALLBACK, FLAG_OVERRUN, INACTIVE,
                                RUNNING, STOPPED, STOPPING)
from chairpilot.runtime.trajectory import Trajectory, waypoint_trajectory

from loop_fixtures import write_design  # tests/runtime is on sys.path (rootdir-less test dirs)

TS = 0.02


@pytest.fixture(scope="module")
def design(paper_model, tmp_path_factory):
    return write_design(paper_model, tmp_path_factory.mktemp("design") / "design.json")


@pytest.fixture(scope="module")
def line(paper_model):
    return waypoint_trajectory([(0.0, 0.0), (4.0, 0.0)], limits=paper_model.limits, speed=0.5,
                               wheelbase=paper_model.geometry.wheelbase, name="line")


class Recorder:
    """Wraps a backend: records every write and can drop or break frames (fault injection)."""

    def __init__(self, inner, *, drop_after=None, raise_after=None):
        self.inner = inner
        self.writes = []
        self.drop_after = drop_after
        self.raise_after = raise_after
        self.deactivated = 0

    def configure(self):
        self.inner.configure()

    def activate(self):
        self.inner.activate()

    def read(self, t, dt):
        m = self.inner.read(t, dt)
        if self.raise_after is not None and t >= self.raise_after:
            raise HardwareError("device gone")
        if self.drop_after is not None and t >= self.drop_after:
            return type(m)(m.t, m.ticks_right, m.ticks_left, m.seq, False)
        return m

    def write(self, t, dt, cmd):
        self.writes.append((t, cmd.u1, cmd.u2, cmd.enable))
        self.inner.write(t, dt, cmd)

    def deactivate(self):
        self.deactivated += 1
        self.inner.deactivate()


def _run(paper_model, design, traj, *, controller="pid", clock=None, **kw):
    cfg = make_loop_config(design, traj, controller=controller)
    chair = SimChair.from_model(paper_model)
    be = Recorder(chair, **{k: kw.pop(k) for k in ("drop_after", "raise_after") if k in kw})
    truth = []
    res = run_loop(be, cfg, clock=clock or SimClock(cfg.ts),
                   on_record=lambda r: truth.append(chair.true_pose + chair.true_velocity), **kw)
    return res, be, np.array(truth), cfg


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_closed_loop_follows_a_straight_line(paper_model, design, line, controller, tmp_path):
    log = tmp_path / "log.csv"
    res, be, truth, cfg = _run(paper_model, design, line, controller=controller, log=str(log))
    ev = res.events
    assert ev.completed and ev.final_state == INACTIVE and ev.fault_detected_s is None
    # ground truth: lateral error to the line y = 0 and the final position
    assert np.max(np.abs(truth[:, 1])) < 0.01
    # at rest near the end; a stop never reverses to come back (S13): within the goal tolerance
    assert math.hypot(truth[-1, 0] - 4.0, truth[-1, 1]) < GOAL_TOLERANCE
    assert np.min(truth[:, 3]) >= -0.005
    assert np.max(truth[:, 3]) > 0.45  # it really drove at the path's speed
    # the lifecycle, in order
    seq = []
    for r in res.records:
        key = (r.state, r.mode)
        if not seq or seq[-1] != key:
            seq.append(key)
    assert seq[:3] == [(INACTIVE, ""), (ACTIVE, ARMING), (ACTIVE, RUNNING)]  # configured at k=0
    # (a stop requested at rest completes within its first period: STOPPING may not show)
    assert seq[-2:] == [(ACTIVE, STOPPED), (INACTIVE, "")]
    assert set(seq[2:-2]) <= {(ACTIVE, RUNNING), (ACTIVE, STOPPING)}
    n_arm = sum(1 for r in res.records if r.mode == ARMING)
    assert n_arm * TS >= 0.5
    # every signal recorded and finite; zero commands outside running/stopping
    first_run = next(r for r in res.records if r.mode == RUNNING)
    assert (first_run.u1, first_run.u2) == (0.0, 0.0)
    for r in res.records:
        assert all(math.isfinite(getattr(r, f)) for f in StepRecord._fields
                   if isinstance(getattr(r, f), float))
        if r.mode not in (RUNNING, STOPPING):
            assert (r.u1, r.u2, r.enable) == (0.0, 0.0, False)
    # the write sequence equals the records (plus the final brake command)
    assert [(w[1], w[2], w[3]) for w in be.writes[:-1]] == [(r.u1, r.u2, r.enable)
                                                            for r in res.records]
    assert be.writes[-1][1:] == (0.0, 0.0, False) and be.deactivated == 1
    # timing statistics
    tm = res.timing
    for s in (tm.read, tm.step, tm.write):
        assert 0.0 < s.median <= s.p99 <= s.max
    assert tm.overruns == 0 and tm.missed == 0 and tm.cycle.median == pytest.approx(TS)
    # the CSV log holds the same signals
    cols = read_log(log)
    assert list(cols) == list(StepRecord._fields)
    np.testing.assert_array_equal(cols["u1"], [r.u1 for r in res.records])
    np.testing.assert_array_equal(cols["x"], [r.x for r in res.records])


def _ends_cruising(paper_model, speed=1.0):
    """A straight path cut in the middle: its reference ends at cruising speed (no deceleration
    to the end), so the end-of-path stop starts from speed."""
    full = waypoint_trajectory([(0.0, 0.0), (12.0, 0.0)], limits=paper_model.limits,
                               speed=speed, wheelbase=paper_model.geometry.wheelbase)
    k = int(np.searchsorted(full.t, 0.5 * full.duration))
    assert full.v[k] == pytest.approx(speed)
    arrays = (getattr(full, f)[:k + 1] for f in ("t", "x", "y", "theta", "v", "w"))
    return Trajectory(*arrays, path_xy=full.path_xy[full.path_xy[:, 0] <= full.x[k]],
                      name="ends-cruising")


@pytest.mark.parametrize("controller", ["pid", "nn"])
@pytest.mark.parametrize("settle_s", [0.0, 3.0])
def test_end_of_path_stop_from_cruising_speed(paper_model, design, controller, settle_s):
    """settle_s = 0: the stop is requested at the end of the path, at 1 m/s (the supervisor's
    controlled-stop ramp); 3 s: the tracker first brings the chair back to the end pose (the
    S4 limiter decelerates it), then the stop. Either way: within the limits, ends at rest,
    stopped, then INACTIVE."""
    traj = _ends_cruising(paper_model)
    cfg = make_loop_config(design, traj, controller=controller, settle_s=settle_s)
    chair = SimChair.from_model(paper_model)
    truth = []
    res = run_loop(chair, cfg, clock=SimClock(TS),
                   on_record=lambda r: truth.append(chair.true_pose + chair.true_velocity))
    truth = np.array(truth)
    recs = res.records
    ev = res.events
    assert ev.completed and ev.final_state == INACTIVE and ev.fault_detected_s is None
    k_end = next(i for i, r in enumerate(recs) if r.ref_time >= traj.duration)
    v_end = truth[k_end, 3]
    assert v_end > 0.95  # the chair really was cruising at the end of the path
    # the targets fed to the drive loops keep the S4 acceleration limits throughout the stop
    # (while they run: a chair measured at rest ahead of its ramp is braked there, S13)
    lim = paper_model.limits
    vc = np.array([r.v_c for r in recs[k_end:] if r.enable])
    wc = np.array([r.w_c for r in recs[k_end:] if r.enable])
    assert np.max(np.abs(np.diff(vc))) <= lim.a_max * TS * (1 + 1e-9)
    assert np.max(np.abs(np.diff(wc))) <= lim.alpha_max * TS * (1 + 1e-9)
    stopping = np.array([r.mode == STOPPING for r in recs[k_end:] if r.enable])
    # (with 3 s of settling the chair stops past the end by itself, without reversing: the
    # stop requested at rest then completes within its first period)
    assert stopping.any() or settle_s > 0.0
    assert np.all(np.diff(np.abs(vc[stopping])) <= 1e-12)  # the stop ramp never increases
    if settle_s == 0.0:
        assert recs[k_end + 1].mode == STOPPING  # the stop really started at speed
    # the chair itself: never faster than at the end of the path, its speed changing at most
    # at a_max plus the drive loops' tracking overshoot, and at rest at the end (with 3 s of
    # settling the chair stops past the end pose: a stop never reverses, S13)
    v = truth[k_end:, 3]
    assert np.max(np.abs(v)) <= v_end + 0.01 and np.min(v) >= -0.005
    driven = v[[r.enable for r in recs[k_end:]]]  # (the brakes, below 3 cm/s, are the chair's)
    assert np.max(np.abs(np.diff(driven))) / TS <= 1.25 * lim.a_max  # S4 acts on the targets
    assert abs(truth[-1, 3]) < 0.02 and abs(truth[-1, 4]) < 0.05
    modes = [(r.state, r.mode) for r in recs[k_end:]]
    i_stopped = modes.index((ACTIVE, STOPPED))
    assert all(m == (ACTIVE, STOPPED) or m[0] == INACTIVE for m in modes[i_stopped:])
    assert modes[-1] == (INACTIVE, "")
    assert all(not r.enable for r in recs[k_end + i_stopped:])


def test_dropout_at_speed_controlled_stop_then_latch(paper_model, design, line):
    t_f = 4.0
    res, be, truth, cfg = _run(paper_model, design, line, drop_after=t_f)
    ev = res.events
    assert not ev.completed and ev.final_state == FAULT
    recs = [r for r in res.records if r.t >= ev.fault_detected_s]
    assert ev.fault_detected_s == pytest.approx(t_f + 3 * TS)  # more than 3T without data
    # latched 25T after the last frame at the earliest, at the predicted standstill (S18)
    assert ev.stop_completed_s >= t_f + 24 * TS - 1e-9
    k_latch = next(i for i, r in enumerate(res.records) if r.t >= ev.stop_completed_s - 1e-9)
    assert abs(truth[k_latch, 3]) <= 0.15
    v_c = np.array([r.v_c for r in recs])
    assert np.all(np.diff(v_c) <= 1e-12)  # speed target never increasing
    after = [w for w in be.writes if w[0] >= ev.stop_completed_s]
    assert after and all(w[1:] == (0.0, 0.0, False) for w in after)  # drive inhibited
    assert np.max(truth[-10:, 3]) < 1e-3  # and the chair is at rest at the end


def test_overruns_are_counted_fallback_and_no_burst(paper_model, design, line):
    clock = SimClock(TS, delay_fn=lambda k, t: 2.0 * TS if 150 <= k < 200 and k % 4 == 0
                     else 0.0)
    res, be, truth, cfg = _run(paper_model, design, line, clock=clock)
    t_w = np.array([w[0] for w in be.writes[:-1]])
    assert np.min(np.diff(t_w)) >= TS - 1e-12  # never two commands within one period
    n_ovr = sum(1 for r in res.records if r.flags & FLAG_OVERRUN)
    expected = sum(1 for k in range(150, 200) if k % 4 == 0)
    assert n_ovr == res.timing.overruns == expected and res.timing.missed == expected
    # the 6th overrun within 1 s switches to the (latched) reduced-speed fallback
    fb = [r for r in res.records if r.flags & FLAG_FALLBACK]
    ovr_t = [r.t for r in res.records if r.flags & FLAG_OVERRUN]
    assert fb and fb[0].t == pytest.approx(ovr_t[5])
    assert all(r.flags & FLAG_FALLBACK for r in res.records if r.t >= fb[0].t and
               r.state == ACTIVE)


def test_read_errors_are_missing_frames_and_backend_always_deactivated(paper_model, design,
                                                                       line):
    res, be, truth, cfg = _run(paper_model, design, line, raise_after=3.0)
    assert res.timing.io_errors > 0 and res.events.final_state == FAULT
    assert be.deactivated == 1

    def boom(rec):
        if rec.t > 1.0:
            raise RuntimeError("callback failed")
    cfg2 = make_loop_config(design, line, controller="pid")
    be2 = Recorder(SimChair.from_model(paper_model))
    with pytest.raises(RuntimeError):
        run_loop(be2, cfg2, clock=SimClock(TS), on_record=boom)
    assert be2.deactivated == 1 and be2.writes[-1][1:] == (0.0, 0.0, False)


def test_loop_step_is_pure(paper_model, design, line):
    cfg = make_loop_config(design, line, controller="nn")
    s = loop_init(cfg)
    frame = type("F", (), dict(t=0.0, ticks_right=10, ticks_left=10, seq=1, valid=True))
    a = loop_step(cfg, s, frame, 0.0, request="configure")
    b = loop_step(cfg, s, frame, 0.0, request="configure")
    assert a[0] == b[0] and a[2] == b[2]


def _soak(paper_model, design, seconds):
    length = 0.5 * seconds
    traj = waypoint_trajectory([(0.0, 0.0), (length, 0.0)], limits=paper_model.limits,
                               speed=0.5, name="soak")
    cfg = make_loop_config(design, traj, controller="nn")
    chair = SimChair.from_model(paper_model)
    n_max = int(seconds / TS) + 100
    tracking = np.zeros(n_max, bool)  # the periods tracking (preallocated: the probe itself
    marks = []  # must not allocate per period)
    tracemalloc.start()

    def probe(rec):
        if rec.mode == RUNNING and rec.k < n_max:
            tracking[rec.k] = True
        if rec.k % 500 == 0:
            marks.append((rec.k, tracemalloc.get_traced_memory()[0]))
    try:
        res = run_loop(chair, cfg, clock=SimClock(TS), on_record=probe, keep_records=False,
                       duration=seconds)
    finally:
        tracemalloc.stop()
    return res, marks, tracking


def _check_soak(res, marks, tracking):
    """No fault, tracking, no memory growth (D3). The loop time per period
    (no drift, p99 against the median) is a clock figure the machine's load moves:
    benchmarks/bench_soak.py prints it."""
    assert res.events.fault_detected_s is None
    assert tracking.sum() >= 200  # periods tracking
    mem = np.array([m for _, m in marks[len(marks) // 4:]], dtype=float)
    assert mem.max() - mem.min() < 200e3  # no growth beyond noise (bytes)


def test_soak_short(paper_model, design):
    _check_soak(*_soak(paper_model, design, 40.0))


@pytest.mark.slow
def test_soak_one_hour(paper_model, design):
    _check_soak(*_soak(paper_model, design, 3600.0))


def test_runtime_modules_import_no_heavy_libraries():
    code = ("import sys, chairpilot.runtime.limits, chairpilot.runtime.supervisor, chairpilot.runtime.clock, chairpilot.runtime.loop, "
            "chairpilot.runtime.log; bad = [m for m in ('casadi', 'cvxpy', 'scipy', 'control', "
            "'matplotlib', 'serial', 'chairpilot.design', 'chairpilot.hw_io') if m in sys.modules]; print(bad)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "[]"


def test_command_has_one_definition():
    import chairpilot.hw_io.base

    assert chairpilot.hw_io.base.Command is Command
    assert Command(0.1, 0.2, True) == chairpilot.hw_io.base.Command(u1=0.1, u2=0.2, enable=True)


@pytest.mark.parametrize("record", [StepRecord, LoopState], ids=lambda r: r.__name__)
def test_loop_records_are_built_by_name_only(record):
    values = {n: f"<{n}>" for n in record._fields}
    rec = record(**values)
    assert all(getattr(rec, n) == f"<{n}>" for n in record._fields)
    with pytest.raises(TypeError):
        record(*values.values())


def test_logged_states_and_events_keep_their_plain_values(paper_model, design, line, tmp_path):
    """The log and the events carry the plain strings ("active", "running", "", ...): what the
    metrics file and the CSV log showed before the states became enums."""
    log = tmp_path / "log.csv"
    cfg = make_loop_config(design, line, controller="pid")
    res = run_loop(SimChair.from_model(paper_model), cfg, clock=SimClock(TS), duration=2.0,
                   log=str(log))
    cols = read_log(log)
    assert list(dict.fromkeys(cols["state"])) == ["inactive", "active"]
    assert list(dict.fromkeys(cols["mode"].tolist())) == ["", "arming", "running"]
    ev = res.events
    assert (ev.final_state, ev.final_mode, ev.phase) == ("active", "running", "track")
    assert all(type(x) is str for x in (ev.final_state, ev.final_mode, ev.phase))
    assert json.dumps([ev.final_state, ev.final_mode]) == '["active", "running"]'
    assert [r.state for r in res.records[:2]] == [INACTIVE, ACTIVE]


# ---------------------------------------------------------------------------- hold (S13)


def _hold_window(res, truth):
    """(index of the first STOPPED period, index of the deactivation period) of a run."""
    recs = res.records
    stopped = next(i for i, r in enumerate(recs) if r.mode == STOPPED)
    off = next(i for i, r in enumerate(recs) if i > stopped and r.state == INACTIVE)
    return stopped, off


def test_after_the_end_of_path_stop_the_loop_holds_at_rest_before_deactivating(
        paper_model, design, line, tmp_path):
    """S13: after the stop the loop keeps stepping and logging, braked, until the chair has
    been at rest for 1 s; it deactivates only then, at rest (before: the period after the stop
    completed, the chair measured below 0.02 m/s but not yet still)."""
    log = tmp_path / "log.csv"
    res, be, truth, cfg = _run(paper_model, design, line, log=str(log))
    assert res.events.completed
    stopped, off = _hold_window(res, truth)
    recs = res.records
    assert cfg.hold_s == 1.0
    # the log holds the hold: at least 1 s of rows after standstill, before the deactivation
    still = [i for i in range(stopped, off) if abs(truth[i, 3]) < 0.01 and abs(truth[i, 4]) < 0.02]
    # (the hold counts from the measured rest, which can precede the true one by a period)
    assert still and recs[off].t - recs[still[0]].t >= 1.0 - cfg.ts - 1e-9
    assert all(not recs[i].enable and recs[i].u1 == 0.0 for i in range(stopped, off))
    # at rest when deactivated (true speeds), and it stayed put during the hold
    assert abs(truth[off, 3]) < 0.01 and abs(truth[off, 4]) < 0.02
    moved = np.hypot(*(truth[off, :2] - truth[still[0], :2]))
    assert moved < 0.005
    cols = read_log(log)
    assert len(cols["t"]) == len(recs) and cols["t"][-1] >= recs[off].t


def test_a_signal_stop_holds_at_rest_before_deactivating(paper_model, design, line):
    from chairpilot.runtime.termination import StopRequest

    req = StopRequest()
    cfg = make_loop_config(design, line, controller="pid")
    chair = SimChair.from_model(paper_model)
    truth = []

    def on_record(r):
        truth.append(chair.true_pose + chair.true_velocity)
        if r.t >= 4.0 and not req.signum:
            req.request(15)
    res = run_loop(chair, cfg, clock=SimClock(cfg.ts), on_record=on_record, stop=req)
    truth = np.array(truth)
    assert res.events.terminated == "SIGTERM" and res.events.final_state == INACTIVE
    assert np.max(truth[:, 3][[r.t >= 3.9 and r.t <= 4.0 for r in res.records]]) > 0.3
    stopped, off = _hold_window(res, truth)
    assert abs(truth[off, 3]) < 0.01 and abs(truth[off, 4]) < 0.02
    assert res.records[off].t - res.records[stopped].t >= 1.0
    assert np.min(truth[stopped - 50:, 3]) > -0.005  # the stop did not reverse


# ---------------------------------------------------------------------------- logging (S18)


class _FullSink:
    """A record sink whose disk fills up after ``n`` records (OSError ENOSPC)."""

    def __init__(self, n):
        self.n, self.rows = n, []

    def write(self, rec):
        import errno

        if len(self.rows) >= self.n:
            raise OSError(errno.ENOSPC, "No space left on device")
        self.rows.append(rec)


def test_a_log_that_fails_mid_run_never_brakes_the_chair(paper_model, design, line):
    """S18: ENOSPC under the log while driving at speed: one warning line, the run goes on to
    the end of the path (no brake, no stop), the records and what the sink took are kept."""
    from chairpilot.runtime.log import LogWarning

    sink = _FullSink(250)  # 5 s: the chair drives at 0.5 m/s
    with pytest.warns(LogWarning) as caught:
        res, be, truth, cfg = _run(paper_model, design, line, log=sink)
    assert len(caught) == 1 and "No space left on device" in str(caught[0].message)
    ev = res.events
    assert ev.completed and ev.fault_detected_s is None
    assert "No space left on device" in ev.log_error and "t = 5.00 s" in ev.log_error
    k = len(sink.rows)
    assert k == 250 and truth[k, 3] > 0.4  # moving when the log failed
    # the commands after the failure: still driving, enabled, until the end-of-path stop
    after = [w for w in be.writes if w[0] > res.records[k].t][:100]
    assert all(enable for *_, enable in after) and max(abs(u1) for _, u1, _, _ in after) > 0.1
    assert len(res.records) > k + 100


def test_a_full_disk_under_a_simulated_run_keeps_the_log_and_the_metrics(tmp_path,
                                                                          monkeypatch):
    """``simulate --log`` on a disk that fills up mid-run: the run completes, the metrics come
    back (with ``log_error``), the log holds the whole rows written before."""
    from pathlib import Path

    import chairpilot.runtime.atomicfile as af
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.log import LogWarning
    from chairpilot.simulation.harness import simulate_run

    d = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")
    budget = [200_000]  # bytes: some 600 rows of the simulated log's columns
    real_write = af._RawFile.write

    def full(self, b):
        if budget[0] <= 0:
            raise af.OutputError(self.target, "cannot be written (No space left on device)")
        n = min(len(b), budget[0])
        budget[0] -= n
        return real_write(self, bytes(b[:n]))
    monkeypatch.setattr(af._RawFile, "write", full)
    p = tmp_path / "run.csv"
    with pytest.warns(LogWarning):
        run = simulate_run(d, "door", controller="pid", log=str(p))
    m = run.metrics
    assert m["completed"] and "No space left on device" in m["log_error"]
    cols = read_log(p)
    assert 100 < len(cols["t"]) < len(run.t)
    assert np.all(np.diff(cols["k"]) == 1)  # whole rows, in order, from the first period

