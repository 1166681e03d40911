"""The physics chair's lidar: MuJoCo's rays over the world's obstacles, against the 2D ray cast."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from chairpilot.hw_io.base import Command  # noqa: E402
from chairpilot.runtime.artefact import load_design  # noqa: E402
from chairpilot.runtime.model import load_model  # noqa: E402
from chairpilot.runtime.world import load_world, parse_world  # noqa: E402
from chairpilot.simulation.harness import lidar_for, simulate_run  # noqa: E402
from chairpilot.simulation.lidar import Lidar, cast  # noqa: E402
from chairpilot.simulation.physics.chair import PhysicsChair  # noqa: E402
from chairpilot.simulation.physics.rangefinder import Rangefinder  # noqa: E402

PAPER = load_model()
DATA = Path(__file__).resolve().parents[1] / "data"
# a box ahead, a concave L to the left (its inner corner faces the chair), a wall behind
ROOM = parse_world("""
[[obstacle]]
polygon = [[2.0, -0.6], [2.4, -0.6], [2.4, 0.4], [2.0, 0.4]]
[[obstacle]]
polygon = [[-1.0, 1.5], [1.5, 1.5], [1.5, 3.0], [1.2, 3.0], [1.2, 1.8], [-1.0, 1.8]]
[[obstacle]]
polygon = [[-3.0, -3.0], [-2.9, -3.0], [-2.9, 3.0], [-3.0, 3.0]]
""")


def _grazing(angles, pose, segments, tol_rad):
    """Beams within ``tol_rad`` of an obstacle corner (where two casts may disagree)."""
    x, y, th = pose
    corners = segments.reshape(-1, 2)
    bearing = np.arctan2(corners[:, 1] - y, corners[:, 0] - x) - th
    diff = np.abs(np.remainder(angles[:, None] - bearing[None, :] + math.pi, 2 * math.pi)
                  - math.pi)
    return (diff < tol_rad).any(axis=1)


@pytest.mark.parametrize("pose", [(0.0, 0.0, 0.0), (0.3, -0.2, 0.7)])
def test_mujoco_rays_agree_with_the_map_ray_cast(pose):
    chair = PhysicsChair.from_model(PAPER, world=ROOM, pose=pose)
    chair.configure()
    scan = chair.rangefinder(noise_m=0.0).measure(0.0)
    exact = cast(ROOM.segments(), chair.true_pose, scan.angles, range_max=8.0)
    keep = ~_grazing(scan.angles, chair.true_pose, ROOM.segments(), math.radians(1.0))
    hit = np.isfinite(exact[keep])
    assert hit.sum() > 150  # most beams see something in this room
    np.testing.assert_array_equal(np.isfinite(scan.ranges[keep]), hit)
    err = np.abs(scan.ranges[keep][hit] - exact[keep][hit])
    assert err.max() < 0.01  # the settled chassis is level: the plane is the map's


def test_an_obstacle_below_the_beam_plane_is_not_seen_and_the_beams_turn_with_the_chair():
    low = parse_world("[[obstacle]]\npolygon = [[2, -1], [3, -1], [3, 1], [2, 1]]\nheight = 0.2")
    tall = parse_world("[[obstacle]]\npolygon = [[2, -1], [3, -1], [3, 1], [2, 1]]\nheight = 0.5")
    for world, seen in ((low, False), (tall, True)):
        chair = PhysicsChair.from_model(PAPER, world=world)
        chair.configure()
        scan = chair.rangefinder(noise_m=0.0).measure(0.0)
        assert bool(np.isfinite(scan.ranges[0])) is seen
    chair = PhysicsChair.from_model(PAPER, world=tall, pose=(0.0, 0.0, math.pi / 2))
    chair.configure()
    r = chair.rangefinder(noise_m=0.0).measure(0.0).ranges
    assert np.isinf(r[0]) and r[270] == pytest.approx(2.0, abs=0.01)  # the box is to its right


def test_the_scan_follows_the_chair_as_it_drives_and_noise_is_seeded():
    chair = PhysicsChair.from_model(PAPER, world=ROOM)
    chair.configure()
    chair.activate()
    t = 0.0
    for _ in range(50):  # 1 s forward
        chair.read(t, 0.02)
        chair.write(t, 0.02, Command(0.3, 0.0, True))
        t += 0.02
    finder = chair.rangefinder(noise_m=0.0)
    ahead = finder.measure(t).ranges[0]
    x, y, th = chair.true_pose
    assert x > 0.1
    assert ahead == pytest.approx(cast(ROOM.segments(), (x, y, th), np.zeros(1),
                                       range_max=8.0)[0], abs=0.01)
    a = Rangefinder(chair, seed=4).measure(t).ranges
    b = Rangefinder(chair, seed=4).measure(t).ranges
    np.testing.assert_array_equal(a, b)
    assert 0.003 < np.nanstd(a[np.isfinite(a)] - finder.measure(t).ranges[np.isfinite(a)]) < 0.02


def test_the_physics_chair_gets_its_own_lidar_and_others_the_map_cast():
    chair = PhysicsChair.from_model(PAPER, world=ROOM)
    assert isinstance(lidar_for(chair, ROOM, seed=1), Rangefinder)

    class Plain:
        pass
    assert isinstance(lidar_for(Plain(), ROOM, seed=1), Lidar)
    with pytest.raises(ValueError, match="outside"):
        chair.rangefinder(rate_hz=100.0)


def test_the_door_on_the_physics_chair_passes_with_mujocos_scan():
    design = load_design(DATA / "sim" / "design_minimal.json")
    world = load_world(DATA / "worlds" / "door.toml")
    chair = PhysicsChair.from_model(PAPER, world=world)
    m = simulate_run(design, "door", controller="pid", world=world, chair=chair).metrics
    assert m["completed"] and m["collisions"] == 0 and m["monitor_stops"] == 0
    assert m["min_obstacle_clearance_m"] > 0.05
