"""Seeded random rooms x simulated users through the collision monitor (S14).

The default suite runs a few courses per user model; the full sweep (200 rooms x 5 models in
``assist``, 40 x 5 in ``auto``) is marked slow.
"""

import pytest

from chairpilot.simulation.courses import USER_MODELS, random_room, run_course

MODELS = sorted(USER_MODELS)


def _check(results):
    for (seed, model), r in results.items():
        assert r.collisions == 0, (seed, model, r)
        assert r.min_clearance > 0.0, (seed, model, r)
        assert r.max_increase <= 1e-12, (seed, model, r)  # never more than the user asked


def test_rooms_are_seeded_and_keep_the_start_clear():
    a, b = random_room(3), random_room(3)
    assert a.world == b.world and a.world != random_room(4).world
    from chairpilot.runtime.obstacle_metrics import obstacle_clearance
    assert obstacle_clearance([a.start], a.world)[0] > 0.5


@pytest.mark.parametrize("model", MODELS)
def test_assist_never_collides_nor_increases_the_command(model):
    results = {(seed, model): run_course(seed, model, mode="assist", duration=10.0)
               for seed in range(4)}
    _check(results)
    if model == "careless":  # it really pushed into obstacles: the monitor had to stop it
        assert all(r.monitor_stops > 0 for r in results.values())
    if model == "attentive":  # and an attentive user is not kept from driving
        assert all(r.travelled > 1.0 for r in results.values())


@pytest.mark.parametrize("model", MODELS)
def test_auto_never_collides_on_paths_through_the_boxes(model):
    _check({(seed, model): run_course(seed, model, mode="auto", duration=10.0)
            for seed in range(2)})


def test_without_the_monitor_the_careless_user_collides():
    """The bench can fail: the same courses in manual mode (no monitor) do collide."""
    hits = sum(run_course(seed, "careless", mode="manual", duration=10.0).collisions > 0
               for seed in range(3))
    assert hits >= 2


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_assist_200_rooms(model):
    _check({(seed, model): run_course(seed, model, mode="assist") for seed in range(200)})


@pytest.mark.slow
@pytest.mark.parametrize("model", MODELS)
def test_auto_40_rooms(model):
    _check({(seed, model): run_course(seed, model, mode="auto") for seed in range(40)})
