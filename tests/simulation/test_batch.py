"""The batched closed loop (chairpilot.simulation.batch): the chair's own kernels on a batch axis.

A chair alone, stepped with the float kernels the chair runs, and the same chair inside a batch
of 100 (1,000 under ``-m slow``) give the same bits along a whole square; batch metrics are the
runtime's metrics; the numpy transcriptions ("adapters") of the runtime functions are gone.
"""

from __future__ import annotations

import importlib
from pathlib import Path

import numpy as np
import pytest

from conftest import paper_design_document, with_stand_in_controllers
from chairpilot.runtime.drive import drive_coeffs, drive_init, drive_step
from chairpilot.runtime.limits import limit_velocity, limiter_init, motion_limits
from chairpilot.runtime.odometry import pose_update
from chairpilot.runtime.tracker import tracker_step
from chairpilot.runtime.trajectory import reference_at
from chairpilot.simulation import batch as sb
from chairpilot.simulation.family import PlantFamily, family_plants
from chairpilot.simulation.plant import SampledPlant, plant_init, plant_output, plant_step


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    """The paper's verified design (stored, tests/conftest.py) with the design stage's reference
    PI pair as ``pid`` and small seeded random weights as ``nn`` (no design stage, no training:
    fast and independent of it)."""
    from chairpilot.runtime.artefact import dump_artefact

    doc = with_stand_in_controllers(paper_design_document(), seed=0)
    return dump_artefact(tmp_path_factory.mktemp("batch") / "design.json", doc)


@pytest.fixture(scope="module")
def square(paper_model):
    from chairpilot.runtime.trajectory import square_trajectory

    return square_trajectory(limits=paper_model.limits, wheelbase=paper_model.geometry.wheelbase)


@pytest.fixture(scope="module")
def short_path(paper_model):
    from chairpilot.runtime.trajectory import square_trajectory

    return square_trajectory(side=2.0, speed=0.4, corner_radius=0.5, limits=paper_model.limits,
                             wheelbase=paper_model.geometry.wheelbase)


def _bits(x) -> np.ndarray:
    return np.ascontiguousarray(x, dtype=np.float64).view(np.int64)


def assert_same_bits(got, want, what: str) -> None:
    """Equal bit for bit (also the sign of zero), not just within a tolerance."""
    got, want = np.asarray(got, dtype=float), np.asarray(want, dtype=float)
    assert got.shape == want.shape, what
    bad = np.flatnonzero(_bits(got).ravel() != _bits(want).ravel())
    assert bad.size == 0, f"{what}: {bad.size} values differ, first {got.ravel()[bad[0]]!r} " \
                          f"vs {want.ravel()[bad[0]]!r}"


# --------------------------------------------------------------------------- one chair vs batch

# the PI pair and the batch of 1,000 under -m slow (the longest simulation test); the PI pair's
# batch is checked against single runs below in the default suite too
@pytest.mark.parametrize("first, last", [(600, 700), pytest.param(0, 1000, marks=pytest.mark.slow)])
@pytest.mark.parametrize("controller", [pytest.param("pid", marks=pytest.mark.slow), "nn"])
def test_a_chair_alone_and_inside_a_batch_agree_bit_for_bit(design, paper_model, square,
                                                             controller, first, last):
    """The batch engine (kernels with ops=BATCH, 100 or 1,000 different plants of a family of
    1,000) against a loop of the float kernels the chair runs, for one of those plants (the
    same one in both batches): the reference the tracker is fed
    (the runtime loop's lead of the reference speed, the loop's own lag), tracker targets,
    limited targets, drive-step outputs and poses, every period of a whole 10 m square and
    the 3 s after its end, where the chair comes to rest at its goal."""
    from chairpilot.runtime.drive_lag import lead_reference
    from chairpilot.runtime.loop import make_loop_config
    from chairpilot.runtime.metrics import path_metrics

    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = family_plants(fam, n_corners=200, n_samples=800, seed=11)[first:last]
    i = 617 - first
    loop = sb.batch_loop(design, plants, controller=controller)
    state = sb.batch_init(loop, square.start_pose)
    assert loop.n_plants == last - first
    cfg = make_loop_config(design, square, controller=controller)  # the chair's loop
    assert loop.lead_s == cfg.lead_s > 0.05

    # the chair alone: Python floats through the runtime's own step functions
    ts, gains = design.ts, design.tracker
    lim = motion_limits(design.limits, design.geometry)
    coeffs = drive_coeffs(design, controller)
    one = SampledPlant.from_plant(plants[i], ts, u_max=design.limits.u_max)
    pose, lstate, dstate = tuple(float(c) for c in square.start_pose), limiter_init(), \
        drive_init(coeffs)
    x = plant_init(one)
    y = plant_output(one, x)
    measured = y
    steps = int(np.ceil((square.duration + 3.0) / ts))
    moved, led, poses, speeds = 0.0, 0, [], []
    path_dir, held, held_at, governed = 0.0, False, None, 0
    assert loop.governor is not None
    for k in range(steps):
        fed = sb.batch_reference(loop, square, k * ts)
        ended = k * ts >= square.duration
        step, state = sb.batch_step(loop, state, fed, ended=ended)

        # what the loop feeds
        ref = lead_reference(cfg.trajectory, cfg.lead_s, reference_at(square, k * ts), k * ts)
        assert_same_bits(fed, ref, f"reference fed at k={k}")
        led += ref.v < reference_at(square, k * ts).v
        v_t, w_t = tracker_step(gains, pose, ref)
        path_dir = sb.path_direction(path_dir, ref.v)  # the supervisor's rules
        v, w, lstate = limit_velocity(lim, lstate, float(sb.path_target(v_t, path_dir)), w_t,
                                      ts)
        u, dstate = drive_step(coeffs, dstate, np.array([v, w]), measured)
        g = sb.govern_inputs(loop.governor, u, np.asarray(measured[0]), path_dir)
        governed += g is not u
        u = np.zeros(2) if held else g
        _, x = plant_step(one, x, u)
        if held:
            x = np.zeros_like(x)
        y_next = plant_output(one, x)
        if ended and not held and abs(measured[0]) < sb.REST_V and abs(v) < sb.REST_V:
            held, held_at = True, k
        measured, y = 0.5 * (y + y_next), y_next
        pose = pose_update(pose, ts * float(measured[0]), ts * float(measured[1]))

        assert_same_bits(step.target[i], (v_t, w_t), f"tracker targets at k={k}")
        assert_same_bits(step.limited[i], (v, w), f"limited targets at k={k}")
        assert_same_bits([state.limiter.a[i], state.limiter.alpha[i]], [lstate.a, lstate.alpha],
                         f"limiter rates at k={k}")
        assert_same_bits(step.u_chair[i], u, f"drive step at k={k}")
        assert_same_bits([c[i] for c in state.pose], pose, f"pose at k={k}")
        moved = max(moved, pose[0])
        poses.append(pose)
        speeds.append(float(measured[0]))
    assert moved > 9.0  # it drove the square, not a few centimetres
    assert governed and held_at is not None and steps - held_at > 50  # braked at its end
    assert bool(state.held[i]) and np.all(state.drive.measured[i] == 0.0)
    assert led > 10  # the lead was in play (every slow-down, the end of the path)
    # the end of the path: the chair alone stops at its goal, not past it (measured: 6.6 mm
    # past the end with the lead, the governor braking it no harder than half its speed from
    # 7 cm/s; 0.04 mm with that bound from 5 cm/s, which let corner chairs roll back; 18 mm
    # without the lead)
    m = path_metrics(square, np.array(poses)[None], np.array(speeds)[None])
    assert m["reached"][0] and m["final_position_error_m"][0] < 0.02, m
    assert m["end_overshoot_m"][0] < 0.01, m
    # and the others really are other chairs
    assert np.unique(np.round(state.pose[0], 9)).size > loop.n_plants // 2


def test_simulate_batch_records_the_steps_of_batch_step(design, paper_model, short_path):
    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = family_plants(fam, n_corners=2, n_samples=3, seed=2)
    res = sb.simulate_batch(design, plants, short_path, controller="pid", record_every=3,
                            metrics=False)
    loop = sb.batch_loop(design, plants, controller="pid")
    state = sb.batch_init(loop, short_path.start_pose)
    for k in range(res.steps):
        if k % 3 == 0:
            assert_same_bits(res.pose[:, k // 3], np.stack(state.pose, axis=-1), f"k={k}")
        _, state = sb.batch_step(loop, state, sb.batch_reference(loop, short_path, k * design.ts),
                                 ended=k * design.ts >= short_path.duration)
    assert_same_bits(res.pose[:, -1], np.stack(state.pose, axis=-1), "end")
    assert res.t[-1] == pytest.approx(res.steps * design.ts)


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_batch_equals_loop_of_single_runs(design, paper_model, short_path, controller):
    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = family_plants(fam, n_corners=2, n_samples=2, seed=5)
    batch = sb.simulate_batch(design, plants, short_path, controller=controller)
    for i, p in enumerate(plants):
        one = sb.simulate_batch(design, [p], short_path, controller=controller)
        assert_same_bits(batch.pose[i], one.pose[0], f"pose of chair {i}")
        for k, v in one.metrics.items():
            np.testing.assert_array_equal(np.asarray(batch.metrics[k][i], float),
                                          np.asarray(v[0], float), err_msg=k)


def test_groups_in_one_batch_get_the_bits_of_their_own_runs(design, paper_model, short_path):
    """Tasks and controllers side by side in one batch (the network's groups on one drive
    step, a short reference leaving the batch at its end, groups of other sizes and of one
    chair's gains per candidate): every group's figures are its own simulate_batch's."""
    from dataclasses import replace

    from chairpilot.runtime.trajectory import door_trajectory

    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = family_plants(fam, n_corners=2, n_samples=3, seed=4)
    door = door_trajectory(limits=paper_model.limits, wheelbase=paper_model.geometry.wheelbase)
    nn = sb.batch_loop(design, plants, controller="nn")
    few = sb.batch_loop(design, plants[:2], controller="pid")
    stiff = replace(few, tracker=sb.BatchGains(*(np.array([1.5, 2.0]) * g for g in (1, 3, 2))))
    cases = [(nn, short_path), (nn, door), (few, door), (stiff, short_path)]
    got = sb.simulate_groups([sb.BatchGroup(loop, traj) for loop, traj in cases])
    assert got[1].steps > got[0].steps  # the short square leaves the batch first
    for (loop, traj), res in zip(cases, got):
        if loop is stiff:  # each chair its own gains: its own design's run
            want = [sb.simulate_batch(replace(design, tracker=replace(
                design.tracker, kx=float(loop.tracker.kx[i]), ky=float(loop.tracker.ky[i]),
                ktheta=float(loop.tracker.ktheta[i]))), [p], traj, controller="pid")
                for i, p in enumerate(plants[:2])]
        else:
            n = loop.n_plants
            want = [sb.simulate_batch(design, plants[:n], traj,
                                      controller=loop.drive.coeffs.controller)]
        pose = np.concatenate([w.pose for w in want])
        assert res.steps == want[0].steps and res.n_plants == len(pose)
        assert_same_bits(res.pose, pose, f"pose of {traj.name}")
        assert_same_bits(res.speed, np.concatenate([w.speed for w in want]), "speed")
        assert_same_bits(res.t, want[0].t, "t")
        for k in want[0].metrics:
            assert_same_bits(res.metrics[k], np.concatenate([w.metrics[k] for w in want]), k)


def test_groups_without_the_hold_run_as_the_steps_without_ended(design, paper_model,
                                                               short_path):
    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = family_plants(fam, n_corners=1, n_samples=1, seed=1)
    loop = sb.batch_loop(design, plants, controller="pid")
    (res,) = sb.simulate_groups([sb.BatchGroup(loop, short_path)], tail_s=1.0, hold=False)
    state = sb.batch_init(loop, short_path.start_pose)
    for k in range(res.steps):
        _, state = sb.batch_step(loop, state, sb.batch_reference(loop, short_path, k * design.ts))
    assert_same_bits(res.pose[:, -1], np.stack(state.pose, axis=-1), "end")
    with pytest.raises(ValueError, match="at least one group"):
        sb.simulate_groups([])
    slow = sb.batch_loop(design, plants, controller="pid")
    other = sb.BatchGroup(type(slow)(slow.tracker, slow.limits, slow.drive, 2 * slow.ts), short_path)
    with pytest.raises(ValueError, match="sampling period"):
        sb.simulate_groups([sb.BatchGroup(loop, short_path), other])


def test_a_chair_given_up_is_one_that_went_that_far_and_the_others_keep_their_bits(
        design, paper_model, short_path):
    from dataclasses import replace

    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = family_plants(fam, n_corners=2, n_samples=4, seed=6)
    loop = sb.batch_loop(design, plants * 2, controller="pid")
    soft = np.repeat([1.0, 0.05], len(plants))  # the second copies barely steer: they drift
    loop = replace(loop, tracker=sb.BatchGains(soft, 3 * soft, 2 * soft))
    full, = sb.simulate_groups([sb.BatchGroup(loop, short_path)])
    far = float(np.median(full.metrics["max_cross_track_m"]))
    cut, = sb.simulate_groups([sb.BatchGroup(loop, short_path)], give_up_m=far)
    xt, lost = full.metrics["max_cross_track_m"], ~np.isfinite(cut.metrics["max_cross_track_m"])
    assert 0 < np.count_nonzero(lost) < len(lost)  # some given up, not all
    assert np.all(xt[lost] >= far) and not np.any(cut.metrics["completed"][lost])
    for k, v in full.metrics.items():
        assert_same_bits(cut.metrics[k][~lost], v[~lost], k)
    assert_same_bits(cut.pose[~lost], full.pose[~lost], "pose")
    assert np.all(np.isnan(cut.pose[lost, -1]))


# --------------------------------------------------------------------------- metrics

def test_batch_metrics_are_the_runtime_metrics(design, paper_model, short_path):
    """Each chair's metrics are chairpilot.runtime.metrics.evaluate's on its recorded true poses."""
    from chairpilot.runtime.metrics import evaluate

    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = [design.plant] + family_plants(fam, n_corners=2, n_samples=2, seed=1)
    res = sb.simulate_batch(design, plants, short_path, controller="pid", record_every=2)
    for i in range(len(plants)):
        q = res.pose[i]
        m = evaluate(short_path, t=res.t, x=q[:, 0], y=q[:, 1], theta=q[:, 2],
                     v=np.full(len(res.t), res.metrics["final_speed_mps"][i]))
        for k in ("rms_cross_track_m", "max_cross_track_m", "end_overshoot_m",
                  "final_position_error_m", "final_speed_mps"):
            assert res.metrics[k][i] == m[k], (i, k)
        assert res.metrics["completed"][i] == m["completed"], i
    assert res.metrics["completed"][0]


def test_results_are_finite_and_the_nominal_chair_completes(design, paper_model, short_path):
    fam = PlantFamily(design.plant, paper_model.uncertainty)
    plants = [design.plant] + family_plants(fam, n_corners=3, n_samples=3, seed=1)
    res = sb.simulate_batch(design, plants, short_path, controller="pid", record_every=3)
    assert res.pose.shape == (len(plants), len(res.t), 3)
    assert np.all(np.isfinite(res.pose))
    for k in ("rms_cross_track_m", "max_cross_track_m", "final_position_error_m"):
        assert np.all(np.isfinite(res.metrics[k])), k
    assert res.metrics["completed"][0]
    assert res.metrics["max_cross_track_m"][0] < 0.2
    # the chair moved along the path, it did not stay at the start
    assert np.max(res.pose[0, :, 0]) > 1.5


def test_a_diverged_chair_gets_nan_metrics_and_is_not_completed(design, short_path):
    pose = np.zeros((2, 5, 3))
    pose[0, :, 0] = np.linspace(0.0, 1.0, 5)
    pose[1, 3, 1] = np.nan
    m = sb._batch_metrics(short_path, pose, np.zeros((2, 5)), np.zeros(2, bool))
    assert np.isfinite(m["max_cross_track_m"][0]) and np.isnan(m["max_cross_track_m"][1])
    assert not m["completed"][1]


def test_batch_agrees_with_the_runtime_loop_on_the_nominal_chair(design, short_path):
    """The batched engine (exact odometry, no supervisor) and the full loop of chairpilot
    simulate (encoders, supervisor, arming) follow the path alike: cross-track within 1 cm;
    and both stop where the path ends, the same lead of the reference speed fed to their
    trackers (measured: 0.0 / 0.001 cm past the end, final position error 0.72 / 0.28 cm;
    without the batch engine's lead it ran 1.3 cm past)."""
    from chairpilot.simulation.harness import simulate_run

    res = sb.simulate_batch(design, [design.plant], short_path, controller="pid")
    run = simulate_run(design, short_path, controller="pid")
    assert abs(res.metrics["max_cross_track_m"][0] - run.metrics["max_cross_track_m"]) < 0.01
    assert abs(res.metrics["rms_cross_track_m"][0] - run.metrics["rms_cross_track_m"]) < 0.005
    for m in (run.metrics, {k: float(v[0]) for k, v in res.metrics.items()}):
        assert m["end_overshoot_m"] < 0.002, m
    assert abs(res.metrics["final_position_error_m"][0]
               - run.metrics["final_position_error_m"]) < 0.006


def test_door_clearance_matches_runtime_metric(design, paper_model):
    from chairpilot.runtime.metrics import door_clearance
    from chairpilot.runtime.trajectory import door_trajectory

    tr = door_trajectory(limits=paper_model.limits, wheelbase=paper_model.geometry.wheelbase)
    res = sb.simulate_batch(design, [design.plant], tr, controller="pid")
    want = np.min(door_clearance(res.pose[0], tr.door, tr.footprint))
    assert res.metrics["min_door_clearance_m"][0] == want
    assert 0.0 < want < 0.125 + 1e-9


def test_a_single_sampled_plant_is_refused(design, short_path):
    one = SampledPlant.from_plant(design.plant, design.ts, u_max=design.limits.u_max)
    with pytest.raises(ValueError, match="stack"):
        sb.simulate_batch(design, one, short_path)


# --------------------------------------------------------------------------- no adapters

ADAPTERS = ("batch_tracker_step", "batch_limit_velocity", "BatchLimiterState",
            "batch_pose_update", "cross_track", "_wrap", "_stop_distance", "_accel_to_reach",
            "_channel", "_extent", "_feasible", "_densify")


def test_the_numpy_transcriptions_of_the_runtime_are_gone():
    import chairpilot.runtime.limits
    import chairpilot.runtime.odometry
    import chairpilot.runtime.tracker

    for name in ADAPTERS:
        assert not hasattr(sb, name), f"chairpilot.simulation.batch still defines {name}"
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("design.montecarlo")
    # the engine steps with the chair's own functions
    assert sb.tracker_step is chairpilot.runtime.tracker.tracker_step
    assert sb.limit_velocity is chairpilot.runtime.limits.limit_velocity
    assert sb.pose_update is chairpilot.runtime.odometry.pose_update


# --------------------------------------------------------------------------- the end of a path

def _min_speed_after_end(design, plants, traj, controller, *, end_rules=True):
    """(N,) the lowest measured speed [m/s] of each chair from the end of ``traj`` on, the
    batch stepped 3 s past it; ``end_rules=False``: without the governor's no-reverse bound
    and the end of path's hold (the path-direction rule stays)."""
    import dataclasses

    loop = sb.batch_loop(design, plants, controller=controller)
    if not end_rules:
        loop = dataclasses.replace(loop, governor=None)
    state = sb.batch_init(loop, traj.start_pose)
    ts, lowest = design.ts, np.full(len(plants), np.inf)
    for k in range(int(np.ceil((traj.duration + 3.0) / ts))):
        ended = k * ts >= traj.duration
        if ended:
            lowest = np.minimum(lowest, state.drive.measured[:, 0])
        _, state = sb.batch_step(loop, state, sb.batch_reference(loop, traj, k * ts),
                                 ended=ended and end_rules)
    assert not end_rules or np.all(state.held)  # every chair braked at the end of its path
    return lowest


@pytest.mark.parametrize("which,controller", [("trained", "nn"), ("minimal", "pid")])
def test_past_the_end_of_the_path_the_corner_chairs_do_not_back_up(which, controller):
    """The batched engine ends a path as the chair's loop does: a speed target against the
    path's direction held at zero, the governor's bound braking a chair slower than 7 cm/s
    no harder than half its speed, and the hold once at rest past the end (zero command,
    brakes). Measured on every 64th corner of the family (64 chairs): lowest speed after the
    end -1.5 / -1.5 mm/s (trained nn / small design pid), none beyond -5 mm/s (with the bound
    from 5 cm/s -6.0 / -6.8 mm/s, 8 of 64 beyond -5 mm/s: the plant's own transient rolled
    them back with their inputs at zero before the path ended); without the bound and the
    hold -34.3 / -27.0 mm/s, 48 / 24 of 64 beyond -5 mm/s (-50 mm/s on the small design with
    no rule at all). A 4 m square ends as the 10 m one these figures are of (on it: -1.5 /
    -1.9 mm/s with the rules, -34.3 / -27.1 mm/s and 48 / 24 beyond -5 mm/s without)."""
    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.trajectory import square_trajectory
    from chairpilot.simulation.family import design_family

    root = Path(__file__).resolve().parents[1] / "data"
    design = load_design(root / ("drive/trained_design.json" if which == "trained"
                                 else "sim/design_minimal.json"))
    fam = design_family(design)
    plants = [fam.plant_at(x) for x in fam.corner_parameters()[::64]]
    tr = square_trajectory(side=4.0, limits=design.limits, wheelbase=design.geometry.wheelbase)
    ended = _min_speed_after_end(design, plants, tr, controller)
    assert np.min(ended) >= -0.005, np.sort(ended)[:10]
    plain = _min_speed_after_end(design, plants, tr, controller, end_rules=False)
    assert np.min(plain) < -0.02 and np.sum(plain < -0.005) >= 20, np.sort(plain)[:10]
