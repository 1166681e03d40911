"""The NMPC's soft obstacle clearance (chairpilot.runtime.nmpc): the circles covering the
footprint, the half-planes of the nearest obstacles, the penalty's effect on the plan, and a
QP unchanged without a world."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest

from chairpilot.runtime.artefact import ArtefactError
from chairpilot.runtime.model import Footprint
from chairpilot.runtime.nmpc import (NmpcObstacles, NmpcParams, NmpcTracker, ObstacleMap,
                                     circle_centres, nmpc_cold, nmpc_shift, nmpc_solve,
                                     nmpc_step, obstacle_halfplanes, obstacle_map,
                                     reference_horizon)
from chairpilot.runtime.nmpc import _f  # the model the plan predicts with
from chairpilot.runtime.schema import Reader
from chairpilot.runtime.world import parse_world

from test_nmpc import TS, line, params

OBST = NmpcObstacles(margin_m=0.06, slack_m=0.003, smoothing_m=0.01, halfplanes=2, circles=3,
                     node_stride=4, corners=Footprint().corners_body())


def with_obstacles(**changes) -> NmpcParams:
    return replace(params(), obstacles=replace(OBST, **changes))


def box(x0, y0, x1, y1) -> str:
    return f"[[obstacle]]\npolygon = [[{x0}, {y0}], [{x1}, {y0}], [{x1}, {y1}], [{x0}, {y1}]]\n"


def test_the_circles_cover_the_footprint():
    centres, radius = OBST.cover()
    rng = np.random.default_rng(0)
    fp = Footprint()
    pts = np.stack([rng.uniform(-fp.axle_from_rear, fp.length - fp.axle_from_rear, 2000),
                    rng.uniform(-fp.width / 2, fp.width / 2, 2000)], axis=1)
    d = np.min(np.linalg.norm(pts[:, None, :] - centres[None], axis=-1), axis=1)
    assert np.all(d <= radius + 1e-12)
    # and at the corners exactly (no circle larger than it must be)
    dc = np.min(np.linalg.norm(fp.corners_body()[:, None] - centres[None], axis=-1), axis=1)
    assert np.max(dc) == pytest.approx(radius)


def test_halfplanes_of_the_nearest_obstacles_face_the_circles():
    """A box to the left of a chair at the origin and a farther one to the right: per node
    and circle the two half-planes pass through each box's point nearest to the centre,
    normal towards it, nearest first; a world of one box leaves its second slot unused
    (never active)."""
    p = with_obstacles()
    assert list(p.obstacles.nodes(p.horizon)) == [4, 8, 12, 16, 20]
    world = parse_world(box(-1.0, 0.5, 2.0, 1.0) + box(-1.0, -3.0, 2.0, -0.9))
    s = np.zeros((p.horizon, 7))
    hp = obstacle_halfplanes(p, obstacle_map(world), s).reshape(5, 3, 2, 3)
    assert hp[:, :, 0] == pytest.approx(np.broadcast_to([0.0, -1.0, -0.5], (5, 3, 3)))
    assert hp[:, :, 1] == pytest.approx(np.broadcast_to([0.0, 1.0, -0.9], (5, 3, 3)))
    one = obstacle_halfplanes(p, obstacle_map(parse_world(box(-1.0, 0.5, 2.0, 1.0))), s)
    unused = one.reshape(5, 3, 2, 3)[:, :, 1]
    c = circle_centres(p, s[:5])
    assert np.all(np.sum(unused[..., :2] * c, axis=-1) - unused[..., 2] > 1e5)
    # each node's own state: a node moved 1 m along x keeps its half-planes' normals
    s[7, 0] = 1.0  # node 8
    moved = obstacle_halfplanes(p, obstacle_map(world), s).reshape(5, 3, 2, 3)
    assert moved[1] == pytest.approx(hp[1]) and moved[0] == pytest.approx(hp[0])
    assert obstacle_map(parse_world("")) is None


def test_without_a_world_the_qp_is_unchanged():
    """Unused half-planes, no half-planes, and parameters without the obstacle section give
    the same plan."""
    p = with_obstacles()
    traj = line()
    pose = (0.0, 0.03, 0.1)
    plan = nmpc_cold(p, pose)
    ref = reference_horizon(traj, 1.0, p.horizon, TS)
    far = ObstacleMap(vertices=np.array([[[50.0, 50.0], [51.0, 50.0], [51.0, 51.0]]]))
    a = nmpc_step(p, plan, pose, 0.3, 0.0, ref)
    b = nmpc_step(p, plan, pose, 0.3, 0.0, ref, far)
    c = nmpc_step(params(), plan, pose, 0.3, 0.0, ref, far)
    assert np.array_equal(a.plan.u, c.plan.u)
    assert np.max(np.abs(a.plan.u - b.plan.u)) < 1e-12


def _closed_loop(p, obstacles, seconds):
    """The plan's own model driven along a 0.6 m/s straight; the poses (n, 3)."""
    traj = line(speed=0.6, duration=12.0)
    state = np.zeros(7)
    plan = nmpc_cold(p, state[:3])
    poses = []
    for k in range(int(seconds / TS)):
        ref = reference_horizon(traj, k * TS, p.horizon, TS)
        res = nmpc_step(p, plan, state[:3], float(state[3]), float(state[5]), ref, obstacles)
        assert res.ok
        plan = res.plan
        state = _f(p, state[None], plan.u[:1])[0]
        poses.append(state[:3].copy())
    return np.array(poses)


def _circle_clearance(p, poses, y_face, x0, x1):
    """The circles' clearance from the lower face of a box (x0..x1, above y_face) [m]."""
    centres, radius = p.obstacles.cover()
    s = np.zeros((len(poses), 7))
    s[:, :3] = poses
    c = circle_centres(p, s).reshape(-1, 2)
    near = np.stack([np.clip(c[:, 0], x0, x1), np.full(len(c), y_face)], axis=1)
    return float(np.min(np.linalg.norm(c - near, axis=1) - radius))


def test_the_plan_keeps_its_margin_from_a_box_beside_the_path():
    """A box whose face is 4.5 cm from the footprint on the straight: on the model itself the
    circles keep the margin (within the slack's tolerance, 0.5 mm here) where the path's own
    clearance is below it, and the chair is back on the path after the box."""
    p = with_obstacles(slack_m=0.0005)
    world = obstacle_map(parse_world(box(3.0, 0.37, 4.0, 1.0)))
    poses = _closed_loop(p, world, seconds=12.0)
    free = _circle_clearance(p, np.zeros((1, 3)) + [3.5, 0.0, 0.0], 0.37, 3.0, 4.0)
    assert free < p.obstacles.margin_m - 0.03
    kept = _circle_clearance(p, poses, 0.37, 3.0, 4.0)
    assert kept >= p.obstacles.margin_m - p.obstacles.slack_m
    assert abs(poses[-1, 1]) < 0.005 and poses[-1, 0] > 6.5
    assert np.max(np.abs(poses[:, 2])) < 0.35


def test_the_tracker_passes_the_halfplanes_to_its_solve():
    p = with_obstacles()
    world = obstacle_map(parse_world(box(0.2, 0.34, 1.0, 1.0)))
    seen = []

    def solve(p, s0, ref, plan, *hp):
        seen.append(hp)
        return nmpc_solve(p, s0, ref, plan, *hp)
    pose = (0.0, 0.0, 0.0)
    NmpcTracker(p, solve=solve, timer=lambda: 0.0, obstacles=world).step(
        None, line(), 1.0, True, pose, 0.5, 0.0, lambda: (0.5, 0.0))
    NmpcTracker(p, solve=solve, timer=lambda: 0.0).step(
        None, line(), 1.0, True, pose, 0.5, 0.0, lambda: (0.5, 0.0))
    assert len(seen[0]) == 1 and seen[0][0].shape == (5, 6, 3) and seen[1] == ()
    expect = obstacle_halfplanes(p, world, nmpc_shift(p, nmpc_cold(p, pose)).s[1:])
    assert np.array_equal(seen[0][0], expect)


def test_the_obstacle_section_round_trips_and_bad_values_are_named():
    p = with_obstacles()
    doc = p.to_dict()
    assert NmpcParams.parse(Reader("x.json"), doc, "tracker.nmpc").to_dict() == doc
    assert "obstacles" not in params().to_dict()
    bad = copy.deepcopy(doc)
    bad["obstacles"]["slack_m"] = 0.0
    with pytest.raises(ArtefactError, match=r"tracker.nmpc.obstacles.slack_m: 0"):
        NmpcParams.parse(Reader("x.json"), bad, "tracker.nmpc")
