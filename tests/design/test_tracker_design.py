"""The tracker designed for the chair: which gains, why, and the closed-loop optimisation."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from chairpilot.design.control.tracker import optimise_tracker, tracker_choice
from chairpilot.runtime.artefact import load_design

REFERENCE = Path(__file__).resolve().parents[2] / "reports" / "reference" / "design.json"


def _reference():
    """The reference report's trained design from the start of a tracker design: the paper's
    gains (the model's) and the tasks at their full speed, not the gains and the share that
    its own tracker design chose."""
    d = load_design(REFERENCE)
    return replace(d, limits=replace(d.limits, task_speed_scale=None),
                   tracker=replace(d.tracker, kx=1.0, ky=3.0, ktheta=2.0))

# the square of the searches: a 3 m one in the default suite (the properties checked hold on
# any square), the tasks' 10 m one in the slow tests
SQUARE_SIDES = [3.0, pytest.param(10.0, marks=pytest.mark.slow)]


@pytest.fixture
def square_side(request, monkeypatch):
    """The side [m] of the square ``load_path("square")`` gives (the parameter)."""
    import functools

    import chairpilot.runtime.trajectory as rt

    monkeypatch.setattr(rt, "square_trajectory",
                        functools.partial(rt.square_trajectory, side=request.param))
    return request.param


def test_which_gains_and_why():
    assert tracker_choice((), requested="paper", model_source="m.toml")["method"] == "paper"
    assert tracker_choice((), requested=None, model_source="m.toml")["method"] == "model file"
    assert tracker_choice(("tracker",), requested=None,
                          model_source="m.toml")["method"] == "to be optimised"
    # the shipped model's [tracker] are the paper's gains: designed unless asked for
    assert tracker_choice((), requested=None,
                          model_source="paper.toml")["method"] == "to be optimised"
    assert tracker_choice((), requested="design",
                          model_source="m.toml")["method"] == "to be optimised"


def test_design_records_the_tracker_choice(paper_model, tmp_path):
    from chairpilot.design.derivation.export import build_design

    doc = build_design(paper_model, n_corners=4, n_samples=2, tracker="paper")
    assert doc["tracker_design"]["method"] == "paper"
    assert doc["tracker"] == {"kx": 1.0, "ky": 3.0, "ktheta": 2.0}
    from chairpilot.runtime.model import PAPER_MODEL_PATH, load_model

    f = tmp_path / "m.toml"
    f.write_text(PAPER_MODEL_PATH.read_text().replace("kx = 1.0 ", "kx = 1.5 "))
    m = load_model(f)
    doc = build_design(m, n_corners=4, n_samples=2)
    assert doc["tracker_design"]["method"] == "model file" and doc["tracker"]["kx"] == 1.5


def _search_at_the_papers_share(side: float) -> tuple:
    """The search at the paper's share on the square of ``side`` [m], run even where the
    starting gains miss by so much that the design skips it (HOPELESS_FACTOR = inf), its
    ``_cross_track`` calls recorded (gains, duration, cross-track, controllers):
    ``(design, gains, record, calls)``."""
    import functools

    import chairpilot.design.control.tracker as tr
    import chairpilot.runtime.trajectory as rt

    calls: list = []
    real = tr._cross_track

    def recorded(design, plants, traj, gains, *, controllers, duration_s=None):
        out = real(design, plants, traj, gains, controllers=controllers, duration_s=duration_s)
        calls.append((np.atleast_2d(gains).copy(), duration_s, out, controllers))
        return out

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(rt, "square_trajectory", functools.partial(rt.square_trajectory, side=side))
        mp.setattr(tr, "HOPELESS_FACTOR", math.inf)
        mp.setattr(tr, "_cross_track", recorded)
        d = _reference()
        gains, rec = optimise_tracker(d, n_corners=4, n_samples=4, max_evaluations=12)
    return d, gains, rec, calls


@pytest.fixture(scope="module")
def search_on_the_3m_square():
    """The search of :func:`_search_at_the_papers_share` on the 3 m square, run once for the
    two tests that read it (its objective and its first generation)."""
    return _search_at_the_papers_share(3.0)


def _check_the_search_beats_its_start(d, gains, rec) -> None:
    assert rec["objective_m"] <= rec["objective_start_m"]
    assert rec["evaluations"] >= 12 and rec["plants"]["in_objective"] == 1 + 8
    start = np.array([d.tracker.kx, d.tracker.ky, d.tracker.ktheta])
    if rec["method"] == "optimised":
        assert not np.allclose(gains, start) and rec["objective_m"] < rec["objective_start_m"]
    assert np.all(gains >= 0.3 * start - 1e-12) and np.all(gains <= 5.0 * start + 1e-12)


def test_the_optimised_gains_beat_the_starting_ones_on_the_closed_loop(search_on_the_3m_square):
    """The search at the paper's share never ends worse than its start on its objective (run
    even where the starting gains miss by so much that the design skips it: with the
    comfort-bounded omega loops the paper's gains miss the square by far at full speed)."""
    d, gains, rec, _ = search_on_the_3m_square
    _check_the_search_beats_its_start(d, gains, rec)


@pytest.mark.slow
def test_the_optimised_gains_beat_the_starting_ones_on_the_tasks_square():
    """The same on the tasks' 10 m square."""
    d, gains, rec, _ = _search_at_the_papers_share(10.0)
    _check_the_search_beats_its_start(d, gains, rec)


def test_the_starting_gains_objective_is_the_first_generations_first_member(
        search_on_the_3m_square):
    """J of the starting gains is read off the search's first generation (the initial
    population, the starting gains its first member): no batch run of its own."""
    import chairpilot.design.control.tracker as tr

    d, _, rec, calls = search_on_the_3m_square
    search = [c for c in calls if c[1] is not None]  # the runs on the searched part
    assert search and all(len(g) == 12 for g, _, _, _ in search)  # one generation each
    assert all(c == ("pid", "nn") for *_, c in search)  # both controllers in each run
    first = search[0][2]  # (S, P): the larger over both controllers
    start = np.array([d.tracker.kx, d.tracker.ky, d.tracker.ktheta])
    np.testing.assert_allclose(search[0][0][0], start, rtol=1e-12)
    assert rec["objective_start_m"] == float(tr._objective(first)[0])
    assert rec["evaluations"] == 12


@pytest.mark.parametrize("square_side", SQUARE_SIDES, indirect=True)
def test_the_chosen_gains_are_never_worse_on_the_whole_square(square_side):
    """From other starting gains: what is kept is never worse than the start on the whole
    square, whatever the part searched says."""
    from chairpilot.runtime.model import TrackerGains

    d = replace(_reference(), tracker=TrackerGains(1.0, 1.0, 0.8))
    gains, rec = optimise_tracker(d, n_corners=2, n_samples=2, max_evaluations=15)
    whole = rec["whole_square_m"]
    assert whole["chosen"] <= whole["start"]
    # nor do they lose the door; every speed tried is measured on the square and the door
    from chairpilot.design.control.tracker import DOOR_TARGET_M, _miss

    door = rec["door_clearance_m"]
    assert door["chosen"] >= min(door["start"], DOOR_TARGET_M)
    c0 = rec["door"]["clearance_on_reference_m"]
    assert 0.10 < c0 < 0.13 and rec["door"]["counts"]
    for p in rec["speed_search"]:
        assert p["miss"] == _miss(p["square_worst_m"], p["door_worst_clearance_m"], c0)
        assert 0.0 <= p["door_worst_clearance_m"] <= c0 + 1e-9
    # the search at the paper's speed share is skipped when these gains miss by far
    assert rec["objective_start_m"] is None or rec["objective_m"] <= rec["objective_start_m"]
    from chairpilot.design.control.tracker import MIN_SPEED_SCALE

    assert MIN_SPEED_SCALE <= rec["speed_scale"] <= 1.0
    # the gains kept (or found) at the paper's speed share, before the heading ladder's rung
    f = rec["heading_factor"]
    kept = gains / np.array([1.0, np.sqrt(f), f])
    if rec["method"] == "optimised":
        assert not np.allclose(kept, [1.0, 1.0, 0.8])
    else:
        assert np.allclose(kept, [1.0, 1.0, 0.8])


def test_the_speed_is_the_largest_that_holds_the_target():
    """The secant on the power law finds the largest scale within the target, from above;
    1 when the paper's share holds; the floor when nothing does."""
    from chairpilot.design.control.tracker import MIN_SPEED_SCALE, SPEED_TARGET_M, _speed

    calls = []

    def lag(s):  # a lagging chair: cross-track ~ speed^2.4
        calls.append(s)
        return {"miss": 0.12 * s ** 2.4 / SPEED_TARGET_M}

    pts = [{"scale": 1.0, **lag(1.0), "gains": "start"}]
    s = _speed(lag, pts, "start")
    root = (SPEED_TARGET_M / 0.12) ** (1 / 2.4)
    assert lag(s)["miss"] <= 1.0 and s > 0.9 * root and len(calls) <= 1 + 3 + 1
    assert _speed(lag, [{"scale": 1.0, "miss": 0.5, "gains": "g"}], "g") == 1.0
    hopeless = [{"scale": 1.0, "miss": 250.0, "gains": "g"}]
    assert _speed(lambda s: {"miss": 50.0}, hopeless, "g") == MIN_SPEED_SCALE


@pytest.mark.parametrize("fails_above, miss_low, exponent", [(0.5, 0.85, 2.4), (2.0, 0.2, 2.4),
                                                            (2.0, 0.5, 1.2), (0.5, 3.0, 2.0)])
def test_the_speed_search_with_its_next_scales_run_ahead(fails_above, miss_low, exponent):
    """Told its next scales ahead (prefetch), the search measures the same scales in the same
    order and chooses the same speed; on its climb from the floor below runs that failed
    (the slow chairs' usual search), its first step up comes with every scale it measures
    after it."""
    from chairpilot.design.control.tracker import MIN_SPEED_SCALE, _least_steps, _speed

    def chair(s):  # miss ~ speed^p, miss_low at the floor; runs above fails_above fail
        return {"miss": 50.0 if s > fails_above else
                miss_low * (s / MIN_SPEED_SCALE) ** exponent}

    def search(prefetch=None):
        calls = []

        def measure(s):
            calls.append(s)
            return chair(s)

        return _speed(measure, [{"scale": 1.0, **chair(1.0), "gains": "g"}], "g",
                      prefetch), calls

    ahead: list[list[float]] = []
    plain, calls = search()
    assert search(ahead.append) == (plain, calls)
    assert all(a[0] in calls for a in ahead) and (not ahead or ahead[0][0] != calls[0])
    if fails_above < 1.0 and miss_low < 1.0:  # the climb: 0.3, 0.312, 0.32448
        assert calls == [0.3, 0.3 * 1.04, 0.3 * 1.04 * 1.04] and MIN_SPEED_SCALE == 0.3
        assert ahead[0] == [0.3 * 1.04, 0.3 * 1.04 * 1.04]
        assert plain == max(s for s in calls if chair(s)["miss"] <= 1.0)
    assert _least_steps(0.3, 1.0, 2) == [0.3 * 1.04, 0.3 * 1.04 * 1.04]
    assert _least_steps(0.3, 0.32, 2) == [] and _least_steps(1.0, None, 2) == []
    assert _least_steps(0.97, None, 3) == [1.0]


def test_the_door_counts_in_what_the_speed_must_hold():
    """A speed whose square holds but whose door clearance is short misses; a door the
    footprint cannot clear even on the reference is not the speed's to meet."""
    from chairpilot.design.control.tracker import (DOOR_TARGET_M, SPEED_TARGET_M, _miss,
                                                   door_allowance)
    from chairpilot.runtime.model import Footprint
    from chairpilot.runtime.trajectory import load_path

    d = _reference()
    c0, allowance = door_allowance(load_path("door", limits=d.limits, footprint=d.footprint))
    assert np.isclose(c0, (0.90 - d.footprint.width) / 2, atol=2e-3)
    assert np.isclose(allowance, c0 - DOOR_TARGET_M)
    assert _miss(0.5 * SPEED_TARGET_M, c0 - 0.5 * allowance, c0) == 0.5
    short = _miss(0.5 * SPEED_TARGET_M, DOOR_TARGET_M - 0.01, c0)
    assert short > 1.0 and np.isclose(short, (c0 - DOOR_TARGET_M + 0.01) / allowance)
    wide = load_path("door", limits=d.limits, footprint=Footprint(0.76, 1.1, 0.35))
    c_wide, a_wide = door_allowance(wide)
    assert a_wide < 0 and _miss(0.5 * SPEED_TARGET_M, 0.0, c_wide) == 0.5


def test_the_tasks_speed_follows_the_designed_scale():
    from chairpilot.runtime.trajectory import load_path

    d = _reference()
    full = load_path("square", limits=d.limits)
    slow = load_path("square", limits=replace(d.limits, task_speed_scale=0.5))
    assert np.isclose(np.max(slow.v), 0.5 * np.max(full.v))
    door = load_path("door", limits=replace(d.limits, task_speed_scale=0.5))
    assert np.max(door.v) < np.max(load_path("door", limits=d.limits).v)


def test_candidates_on_the_batch_axis_run_as_the_batch_engine_runs_each():
    """The gains riding on the batch axis give each candidate what simulate_batch gives it."""
    from chairpilot.design.control.tracker import _cross_track
    from chairpilot.runtime.trajectory import load_path
    from chairpilot.simulation.batch import simulate_batch
    from chairpilot.simulation.family import design_family, family_plants

    d = _reference()
    plants = family_plants(design_family(d), n_corners=2, n_samples=0, seed=0,
                           include_nominal=True)
    traj = load_path("square", limits=d.limits, wheelbase=d.geometry.wheelbase)
    g = np.array([[1.0, 3.0, 2.0], [2.0, 6.0, 3.0]])
    xt = _cross_track(d, plants, traj, g, controllers=("pid",), duration_s=12.0)
    from chairpilot.design.control.tracker import _truncated

    for i, (kx, ky, kt) in enumerate(g):
        di = replace(d, tracker=replace(d.tracker, kx=kx, ky=ky, ktheta=kt))
        m = simulate_batch(di, plants, _truncated(traj, 12.0), controller="pid", adapt=False,
                           tail_s=0.5).metrics
        assert np.allclose(xt[i], m["max_cross_track_m"], rtol=1e-9, atol=1e-12)


def test_the_heading_ladder_stiffens_ktheta_and_ky_from_the_chosen_gains():
    from chairpilot.design.control.tracker import HEADING_FACTORS, heading_ladder

    lad = heading_ladder(np.array([1.5, 3.0, 2.0]))
    f = np.asarray(HEADING_FACTORS)
    assert lad.shape == (len(f), 3) and np.allclose(lad[0], [1.5, 3.0, 2.0])
    assert np.allclose(lad[:, 0], 1.5) and np.allclose(lad[:, 2], 2.0 * f)
    assert np.allclose(lad[:, 1], 3.0 * np.sqrt(f)) and np.all(np.diff(lad[:, 2]) > 0)


@pytest.mark.parametrize("square_side", SQUARE_SIDES, indirect=True)
def test_soft_omega_loops_get_a_stiffer_heading_before_a_slower_task(square_side, monkeypatch):
    """A comfort-bounded (soft) omega loop lags the corners: at the paper's gains the square
    misses and the speed would come down far; the heading ladder holds the tasks at a higher
    speed, with the least stiff rung that holds and a stiffer one that still keeps every
    chair."""
    import chairpilot.design.control.tracker as tr
    from chairpilot.runtime.artefact import PidGains

    d = _reference()
    soft = replace(d.pid, w=PidGains(kp=0.76, ki=0.24, kd=0.0))
    d = replace(d, nn=None, pid=soft)
    gains, rec = optimise_tracker(d, n_corners=4, n_samples=4, max_evaluations=12)
    assert rec["heading_factor"] > 1.0
    picked = [p for p in rec["speed_search"] if "tracker_gains" in p
              and abs(p["scale"] - rec["speed_scale"]) < 1e-12]
    assert picked and np.allclose(picked[0]["tracker_gains"], gains)
    p = picked[0]
    i = tr.HEADING_FACTORS.index(p["heading_factor"])
    assert p["miss"] <= 1.0 and p["ladder_miss"][i] == p["miss"]
    assert all(m > 1.0 for m in p["ladder_miss"][:i])  # the least stiff rung that holds
    monkeypatch.setattr(tr, "_least_steps", lambda *a: [])  # each speed run when measured
    g_one, one = optimise_tracker(d, n_corners=4, n_samples=4, max_evaluations=12)
    assert np.array_equal(g_one, gains) and one["batch_runs"] >= rec["batch_runs"]
    assert {k: v for k, v in one.items() if k not in ("cpu_s", "batch_runs")} == \
        {k: v for k, v in rec.items() if k not in ("cpu_s", "batch_runs")}
    monkeypatch.setattr(tr, "HEADING_FACTORS", (1.0,))  # without the ladder: the speed alone
    g_old, old = optimise_tracker(d, n_corners=4, n_samples=4, max_evaluations=12)
    assert rec["speed_scale"] > old["speed_scale"]
