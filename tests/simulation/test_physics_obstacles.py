"""Obstacles in the physics world: the chassis hits them, the tyres (spheres) never do."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from chairpilot.hw_io.base import Command  # noqa: E402
from chairpilot.runtime.model import load_model  # noqa: E402
from chairpilot.runtime.physical import FOOTPRINT  # noqa: E402
from chairpilot.runtime.world import load_world, parse_world  # noqa: E402
from chairpilot.simulation.physics.chair import PhysicsChair, dc_gain  # noqa: E402

PAPER = load_model()
WORLDS = Path(__file__).resolve().parents[1] / "data" / "worlds"


def _contacts(chair):
    """Names of the geom pairs in contact now, the floor's left out."""
    mj, m, d = chair._mj, chair._m, chair._d
    name = lambda g: mj.mj_id2name(m, mj.mjtObj.mjOBJ_GEOM, g)  # noqa: E731
    pairs = {(name(c.geom1), name(c.geom2)) for c in d.contact[:d.ncon]}
    return {p for p in pairs if "floor" not in p}


def _straight(chair, v, seconds):
    u = np.linalg.solve(dc_gain(PAPER.plant), [v, 0.0])
    touched, t = set(), 0.0
    chair.configure()
    chair.activate()
    for _ in range(int(round(seconds / 0.02))):
        chair.read(t, 0.02)
        chair.write(t, 0.02, Command(float(u[0]), float(u[1]), True))
        touched |= _contacts(chair)
        t += 0.02
    return touched


def test_a_chair_through_the_door_touches_nothing():
    # the door's posts are 12.5 cm from the footprint on each side; the tyres' spheres would
    # stand out 0.175 m past the wheels and hit them
    chair = PhysicsChair.from_model(PAPER, world=load_world(WORLDS / "door.toml"),
                                    pose=(4.0, 1.5, 0.0))
    assert _straight(chair, 0.4, 8.0) == set()
    assert chair.true_pose[0] > 6.5


def test_a_wall_stops_the_chassis_at_its_footprint():
    wall = parse_world("[[obstacle]]\npolygon = [[2.0, -2.0], [2.2, -2.0], [2.2, 2.0], [2.0, 2.0]]")
    chair = PhysicsChair.from_model(PAPER, world=wall)
    touched = _straight(chair, 0.3, 10.0)
    assert touched and all(a == "frame" or b == "frame" for a, b in touched)
    front = chair.true_pose[0] + FOOTPRINT[0] - FOOTPRINT[2]
    assert front == pytest.approx(2.0, abs=0.03)
