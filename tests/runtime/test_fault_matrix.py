"""Every injected fault at speed, through the real loop over the simulated chair (S2, S3, S5, H4).

The chair cruises at its reference top speed (0.9 v_max) on a straight 30 m path; the fault
comes at t = 12 s. Budget of S2/S3: true speed below 0.02 m/s within v0/a_dec + 4T of the fault.
The design is the small test design in tests/data/sim (static decoupler, hand-tuned PID and an
equivalent NN), so these tests need no design-stage libraries.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chairpilot.simulation.harness import simulate_run
from chairpilot.simulation.faults import Fault, FaultyBackend
from chairpilot.simulation.sim_chair import SimChair
from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.supervisor import FAULT as FAULT_STATE
from chairpilot.runtime.supervisor import FLAG_FALLBACK, FLAG_HOLD
from chairpilot.runtime.trajectory import waypoint_trajectory

DESIGN = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")
T = DESIGN.ts
A_DEC = DESIGN.limits.a_max
T_FAULT = 12.0
STRAIGHT = waypoint_trajectory(np.array([[0.0, 0.0], [30.0, 0.0]]), limits=DESIGN.limits,
                               speed=DESIGN.limits.v_max, name="straight")


def _run(fault: str, controller: str = "pid", chair: SimChair | None = None, **kw):
    run = simulate_run(DESIGN, STRAIGHT, controller=controller, chair=chair,
                       faults=[fault], **kw)
    k0 = int(np.searchsorted(run.t, T_FAULT - 1e-9))
    return run, k0


def _budget(v0: float) -> float:
    return v0 / A_DEC + 4 * T


def _check_stop(run, k0):
    m = run.metrics
    v0 = run.truth[k0, 3]
    assert v0 > 0.95 * 0.9 * DESIGN.limits.v_max, "the fault must come at speed"
    assert m["stopped_s"] is not None
    assert m["stopped_s"] <= _budget(v0), (m["stopped_s"], _budget(v0))
    # once the stop starts, the loops' speed target never increases (controlled stop)
    recs = run.result.records
    ks = next(i for i in range(k0, len(recs)) if recs[i].mode != "running")
    assert recs[ks].t - T_FAULT <= 4 * T
    vc = np.array([r.v_c for r in recs[ks:]])
    assert np.all(np.diff(vc) <= 1e-9)
    # nothing non-finite ever reached the motors
    u = np.array([(r.u1, r.u2) for r in run.result.records])
    assert np.all(np.isfinite(u)) and m["rejected_commands"] == 0
    assert m["completed"] is False and m["fault_detected_s"] is not None
    assert m["fault_detected_s"] <= 4 * T


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_s2_dropout_at_speed_stops_in_budget_and_latches_at_25T(controller):
    run, k0 = _run(f"encoder_dropout@{T_FAULT}", controller)
    _check_stop(run, k0)
    # no valid frame for more than 3T -> stop: detection within 4T
    assert run.metrics["fault_detected_s"] == pytest.approx(3 * T, abs=1.01 * T)
    # after 25T without data the fault latches -- the brakes only at the predicted standstill
    # (S18): latched FAULT, drive inhibited to the end
    _check_latch(run, k0)
    v = run.truth[k0:, 3]
    assert np.all(np.diff(v) <= 1e-6), "the true speed never increases during the stop"


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_s3_non_finite_frames_never_reach_the_motors_and_stop_in_budget(controller):
    run, k0 = _run(f"encoder_nan@{T_FAULT}", controller)
    _check_stop(run, k0)
    recs = run.result.records
    assert recs[k0 + 1].mode == "stopping" or recs[k0 + 1].state == FAULT_STATE


def test_s3_bit_flip_jump_stops_in_budget():
    chair = SimChair(plant=DESIGN.plant, geometry=DESIGN.geometry, ts=T, limits=DESIGN.limits)
    backend_jump = 1 << 24  # a high bit of the counter flips
    run = _run_with_backend(chair, Fault("encoder_jump", T_FAULT), jump_ticks=backend_jump)
    _check_stop(*run)
    _check_pose_not_corrupted(*run)


def _check_pose_not_corrupted(run, k0):
    """The odometry never integrates the jump: its pose stays with the true pose."""
    recs = run.result.records
    odo = np.array([(r.x, r.y, r.theta) for r in recs[k0:]])
    true = run.truth[k0:, :3]
    assert np.max(np.hypot(odo[:, 0] - true[:, 0], odo[:, 1] - true[:, 1])) < 0.1
    assert np.max(np.abs(odo[:, 2] - true[:, 2])) < 0.05  # a 25x jump would be ~1.4 rad


def test_s3_moderate_jump_stops_in_budget():
    """A jump of 25x the per-period maximum: held one period, then a controlled stop within
    the S3 budget (the encoders stay untrusted, so the S2 latch brakes), pose intact."""
    run, k0 = _run(f"encoder_jump@{T_FAULT}")
    _check_stop(run, k0)
    recs = run.result.records
    assert recs[k0].flags & FLAG_HOLD and recs[k0].mode == "running"
    assert recs[k0 + 1].mode == "stopping"
    # the later, plausible-looking frames are not trusted: latched 25T after the last good one
    # or, when later, at the predicted standstill
    _check_latch(run, k0)
    _check_pose_not_corrupted(run, k0)


def _check_latch(run, k0):
    """The S2 latch: not before 25T after the last good frame, and not before the drive model
    predicts the chair below the brake speed (S18: the true speed then <= 0.15 m/s); the drive
    inhibited from then to the end."""
    recs = run.result.records
    first = next(i for i in range(k0, len(recs)) if recs[i].state == FAULT_STATE)
    assert recs[first].t - T_FAULT >= 25 * T - 1.01 * T
    assert abs(run.truth[first, 3]) <= 0.15
    assert all(r.state == FAULT_STATE and not r.enable for r in recs[first:])


def _run_with_backend(chair, fault, **kw):
    """Like _run, but with an explicit FaultyBackend configuration (jump size)."""
    import chairpilot.simulation.harness as cli_sim

    orig = cli_sim.FaultyBackend

    class Sized(FaultyBackend):
        def __init__(self, backend, faults, *, ts):
            super().__init__(backend, faults, ts=ts, **kw)
    cli_sim.FaultyBackend = Sized
    try:
        run = simulate_run(DESIGN, STRAIGHT, controller="pid", chair=chair, faults=[fault])
    finally:
        cli_sim.FaultyBackend = orig
    return run, int(np.searchsorted(run.t, T_FAULT - 1e-9))


def test_h4_disconnect_at_speed_no_crash_no_hang_controlled_stop():
    run, k0 = _run(f"disconnect@{T_FAULT}")
    m = run.metrics
    assert m["io_errors"] > 0
    assert m["stopped_s"] is not None and m["stopped_s"] <= _budget(run.truth[k0, 3])
    assert m["final_state"] in ("fault", "inactive")
    assert abs(run.truth[-1, 3]) < 1e-6
    assert run.t[-1] < T_FAULT + 10.0, "the loop ended (no hang)"


def test_s5_overrun_counts_and_falls_back_to_reduced_speed_without_bursts():
    run, k0 = _run(f"overrun@{T_FAULT}")
    recs = run.result.records
    cycles = np.array([r.cycle_time for r in recs[1:]])
    assert np.all(cycles >= T - 1e-9), "never a burst of short cycles"
    assert np.all(cycles[k0:] > 1.5 * T)
    fb = next(i for i in range(k0, len(recs)) if recs[i].flags & FLAG_FALLBACK)
    assert recs[fb].t - T_FAULT <= 1.0  # > 5 overruns within 1 s
    assert recs[fb].t - T_FAULT >= 5 * 1.5 * T
    scale = 0.5  # SupervisorConfig.fallback_scale (default)
    vc = np.array([r.v_c for r in recs[fb:]])
    assert np.max(np.abs(vc)) <= max(scale * DESIGN.limits.v_max, abs(recs[fb].v_c)) + 1e-9
    assert np.max(np.abs(vc[150:])) <= scale * DESIGN.limits.v_max + 1e-9
    later = run.t > recs[fb].t + 3.0  # the chair follows within its loops' tracking error
    assert np.max(np.abs(run.truth[later, 3])) <= scale * DESIGN.limits.v_max + 0.05
    assert run.metrics["overruns"] > 5


@pytest.mark.parametrize("fault", ["stuck_wheel", "reversed_encoder"])
@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_s10_wheel_faults_stop_in_budget_and_latch(fault, controller):
    """A blocked wheel or a reversed encoder at speed: S10 (tests/runtime/test_plausibility.py
    holds the full set): a controlled stop within v0/a_dec + 0.5 s and a latched FAULT."""
    run, k0 = _run(f"{fault}@{T_FAULT}", controller)
    u = np.array([(r.u1, r.u2) for r in run.result.records])
    assert np.all(np.isfinite(u)) and run.metrics["rejected_commands"] == 0
    assert np.all(np.abs(u) <= np.array(DESIGN.limits.u_max) + 1e-12)
    assert abs(run.truth[-1, 3]) < 0.02 and abs(run.truth[-1, 4]) < 0.05
    assert run.metrics["completed"] is False and run.metrics["final_state"] == "fault"
    assert run.metrics["reasons"][0].startswith("implausible motion")
    v0 = run.truth[k0 - 1, 3]
    assert run.metrics["stopped_s"] is not None
    assert run.metrics["stopped_s"] <= v0 / A_DEC + 0.5
    assert run.metrics["fault_detected_s"] <= 3 * T


def test_faults_before_the_run_starts_are_safe():
    """A fault present from t = 0: the chair never moves."""
    for f in ("encoder_dropout@0", "encoder_nan@0", "disconnect@0"):
        run = simulate_run(DESIGN, STRAIGHT, controller="pid", faults=[f])
        assert np.max(np.abs(run.truth[:, 3])) < 1e-9, f
        assert not math.isnan(run.metrics["max_cross_track_m"])


# ---------------------------------------------------------------------------------------------
# The WHILL backend on its emulator (lock-step: deterministic), each device fault at speed.
# The emulated chair's true speed must fall below 0.02 m/s within the S2 budget plus the time
# the backend needs to see the fault (a slow stream: three 60 ms frames; a speed cross-check:
# three frames), and the run's one line names the cause. The backend keeps its time on the
# emulator's lock-step clock, as the loop does: a starved emulator thread on a loaded machine
# is no silence (on the wall clock it read as "no data for 64 ms", a different case each run).

WHILL_FAULTS = {  # kind: (words of the cause, detection allowance [s])
    "error": ("error code 17", 0.0),
    "power_off": ("power status 0", 0.0),
    "silence": ("went silent", 0.0),
    "slow": ("stream slowed", 9 * T),
    "speed": ("speed cross-check failed", 3 * T),
}


@pytest.mark.parametrize("kind", sorted(WHILL_FAULTS))
def test_whill_device_faults_at_speed_stop_in_budget_with_the_cause(kind):
    pytest.importorskip("serial")
    from chairpilot.hw_io.whill import WhillChair
    from chairpilot.simulation.emulators.whill import WhillEmulator
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.model import load_model
    from chairpilot.hw_io.device_run import device_run
    from chairpilot.simulation.harness import task_failure

    t_fault = 8.0
    emu = WhillEmulator.from_model(load_model(), lockstep=True, faults=[(kind, t_fault)],
                                   error_code=17)
    dev, truth = emu.device, []
    advance = dev.advance

    def recording():
        frame = advance()
        truth.append((dev._lock_t, dev.chair.true_velocity[0]))
        return frame
    dev.advance = recording
    emu.start()
    clock = SimClock(T)
    try:
        chair = WhillChair(emu.path, ts=T, read_timeout_s=T, power_on_wait_s=0.01,
                           clock=emu.device_time(clock))
        run = device_run(DESIGN, STRAIGHT, port=emu.path, backend=chair, controller="pid",
                         clock=clock)
    finally:
        emu.stop()
    for _ in range(150):  # the chair goes on after the host let go (lock-step: step it here)
        dev.advance()
    words, allowance = WHILL_FAULTS[kind]
    m = run.metrics
    assert m["completed"] is False and words in (m["device_fault"] or ""), m["device_fault"]
    assert words in task_failure(m)
    q = np.array(truth)
    k0 = int(np.searchsorted(q[:, 0], t_fault - 1e-9))
    v0 = q[k0, 1]
    assert v0 > 0.95 * 0.9 * DESIGN.limits.v_max, "the fault must come at speed"
    slow = np.nonzero(np.abs(q[k0:, 1]) < 0.02)[0]
    assert slow.size, "the chair never stopped"
    stopped = q[k0 + slow[0], 0] - t_fault
    print(f"\n{kind}: stopped {stopped:.2f} s after the fault (budget {_budget(v0) + allowance:.2f} s)")
    assert stopped <= _budget(v0) + allowance, (stopped, _budget(v0) + allowance)
    assert np.all(np.abs(q[k0 + slow[0]:, 1]) < 0.02), "and it stays stopped"
    assert chair.clock.graces == 0, "every wait ended on the emulator's word, not the wall"


# ---------------------------------------------------------------------------------------------
# The physics chair (MuJoCo): the same faults at speed through the same loop; the true speed
# from the physics must fall below 0.02 m/s within v0/a_dec + 0.5 s and never reverse.

@pytest.mark.slow  # (the fault matrix, test_fault_matrix_chairs.py, covers these by default)
@pytest.mark.parametrize("fault", [
    "encoder_dropout", "encoder_nan", "encoder_jump", "disconnect", "reversed_encoder",
    "stuck_wheel", "encoder_freeze", "encoder_glitch", "target_reverse", "output_pinned"])
def test_physics_chair_faults_at_speed_stop_in_budget(fault):
    pytest.importorskip("mujoco")
    from chairpilot.simulation.physics.chair import PhysicsChair
    from chairpilot.runtime.model import load_model

    chair = PhysicsChair.from_model(load_model(), ts=T)
    run, k0 = _run(f"{fault}@{T_FAULT}", chair=chair)
    v0 = run.truth[k0 - 1, 3]  # the period before (a wheel sticks within the period of k0)
    assert v0 > 0.95 * 0.9 * DESIGN.limits.v_max, "the fault must come at speed"
    slow = np.nonzero(np.abs(run.truth[k0:, 3]) < 0.02)[0]
    assert slow.size, "the chair never stopped"
    stopped = run.t[k0 + slow[0]] - T_FAULT
    assert stopped <= v0 / A_DEC + 0.5, (stopped, v0 / A_DEC + 0.5)
    assert np.min(run.truth[k0:, 3]) >= -0.005, "a stop never reverses"
    assert run.metrics["completed"] is False
    assert run.metrics["final_state"] in ("fault", "inactive")
    assert run.metrics["backend"] == "physics" and run.metrics["device_trips"] == 0


def test_physics_chair_runaway_stop_at_half_speed_never_reverses():
    """S13 on the physics chair, whose drive answers faster than the small test design's drive
    model: the open-loop stop of an output pinned at +u_max brakes by that model, and the
    chair is measured at rest while the model says it still rolls. Near rest it brakes no
    harder than ``reverse_brake`` times the measured speed. Measured at 0.5 m/s: lowest speed
    -0.6 mm/s, still 0.74 s after the fault (budget 1.13 s); braked on to the predicted
    standstill, -31 mm/s (and -5.4 mm/s at 1.08 m/s)."""
    pytest.importorskip("mujoco")
    from chairpilot.simulation.physics.chair import PhysicsChair
    from chairpilot.runtime.model import load_model

    half = waypoint_trajectory(np.array([[0.0, 0.0], [30.0, 0.0]]), limits=DESIGN.limits,
                               speed=0.5, name="half")
    chair = PhysicsChair.from_model(load_model(), ts=T)
    run = simulate_run(DESIGN, half, controller="pid", chair=chair,
                       faults=[f"output_pinned@{T_FAULT}"])
    k0 = int(np.searchsorted(run.t, T_FAULT - 1e-9))
    v = run.truth[:, 3]
    assert 0.45 < v[k0 - 1] < 0.55
    assert "bad controller output" in run.metrics["reasons"][0]
    slow = np.nonzero(np.abs(v[k0:]) < 0.02)[0]
    assert slow.size and run.t[k0 + slow[0]] - T_FAULT <= v[k0 - 1] / A_DEC + 0.5
    assert np.min(v[k0:]) >= -0.005, "a stop never reverses"


def test_physics_chair_swapped_counters_are_caught_in_the_turn():
    """S17 on the physics chair: swapped counters (latent on a straight line) are caught once
    the chair turns, and the stop is within v0/a_dec + 0.5 s of that moment, never reversing.
    Measured at 1.08 m/s: caught 0.14 s after the turn passes 0.3 rad/s, still 1.32 s after
    it (budget 1.85 s), lowest speed -0.9 mm/s."""
    pytest.importorskip("mujoco")
    from chairpilot.simulation.physics.chair import PhysicsChair
    from chairpilot.runtime.model import load_model

    path = waypoint_trajectory(np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]),
                               limits=DESIGN.limits, speed=1.08,
                               wheelbase=DESIGN.geometry.wheelbase, name="L")
    chair = PhysicsChair.from_model(load_model(), ts=T)
    run = simulate_run(DESIGN, path, controller="pid", chair=chair,
                       faults=["swapped_encoders@2"])
    t, v, w = run.t, run.truth[:, 3], run.truth[:, 4]
    onset = float(t[np.argmax((t >= 2.0) & (np.abs(w) > 0.3))])
    k0 = int(np.searchsorted(t, onset - 1e-9))
    assert abs(v[k0 - 1]) > 0.9, "the turn must come at speed"
    assert "measured turn against the commanded one" in run.metrics["reasons"][0]
    assert run.metrics["fault_detected_s"] + 2.0 - onset <= 0.3
    moving = np.nonzero((np.abs(v[k0:]) >= 0.02) | (np.abs(w[k0:]) >= 0.05))[0]
    assert moving.size and k0 + moving[-1] + 1 < len(t)
    assert t[k0 + moving[-1] + 1] - onset <= abs(v[k0 - 1]) / A_DEC + 0.5
    assert np.min(v[k0:]) >= -0.005, "a stop never reverses"


def test_physics_chair_wheel_lift_off_is_a_named_latched_fault():
    """Off the high end of a wedge: the backend's device fault stops the run and names it."""
    pytest.importorskip("mujoco")
    from chairpilot.simulation.harness import task_failure
    from chairpilot.simulation.physics.chair import PhysicsChair
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.world import parse_world

    world = parse_world("[[ramp]]\nx0 = -1\ny0 = 0\nx1 = 4\ny1 = 0\nwidth = 3\nslope_deg = 8\n")
    chair = PhysicsChair.from_model(load_model(), ts=T, world=world)
    run = simulate_run(DESIGN, STRAIGHT, controller="pid", chair=chair)
    m = run.metrics
    assert m["device_trips"] == 1 and "lifted off" in m["device_fault"]
    assert m["completed"] is False and m["final_state"] == "fault"
    assert "lifted off" in task_failure(m)
    assert abs(run.truth[-1, 3]) < 0.02
