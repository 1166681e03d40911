"""The physics check: the same tasks on the linear and on the physics chair, side by side."""

from __future__ import annotations

from pathlib import Path

import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.model import load_model
from chairpilot.runtime.world import load_world, parse_world
from chairpilot.simulation.physics.check import COURSE, course_trajectories, physics_check

ROOT = Path(__file__).resolve().parents[2]
DESIGN = load_design(ROOT / "tests" / "data" / "sim" / "design_minimal.json")


def test_the_course_is_the_test_data_course():
    a = parse_world(COURSE, source="x")
    b = load_world(ROOT / "tests" / "data" / "worlds" / "ramp_course.toml")
    assert (a.floor, a.ramps, a.thresholds, a.obstacles, a.friction_patches) == (
        b.floor, b.ramps, b.thresholds, b.obstacles, b.friction_patches)


def test_the_ramp_leg_stops_on_the_slope_with_the_casters_on_it():
    w = parse_world(COURSE)
    end = course_trajectories(DESIGN)["ramp"].path_xy[-1]
    ramp = w.ramps[0]
    assert ramp.x0 < end[0] and end[0] + 0.55 + 0.1 < ramp.x1  # casters 0.55 m ahead


def test_physics_check_of_the_course_legs():
    pytest.importorskip("mujoco")
    res = physics_check(DESIGN, load_model(), controllers=("pid",), tasks=("ramp", "threshold"))
    ramp = res["ramp"]["pid"]["physics"]
    assert ramp["completed"] is True and ramp["device_fault"] is None
    assert ramp["max_pitch_deg"] == pytest.approx(6.0, abs=0.5)  # it stood on the slope
    assert ramp["held_mm"] < 5.0  # and stayed there once the run ended
    thr = res["threshold"]["pid"]["physics"]
    assert thr["completed"] is True and thr["max_pitch_deg"] > 1.0
    assert thr["max_slip_mps"] > ramp["max_slip_mps"]  # the low-friction patch and the bump
    lin = res["threshold"]["pid"]["linear"]
    assert lin["completed"] is True and "max_slip_mps" not in lin
