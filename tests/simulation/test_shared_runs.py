"""Shared control on the simulated chair through the real loop: modes, the monitor, inputs."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.trajectory import waypoint_trajectory
from chairpilot.runtime.userinput import CsvInput, EvdevJoystick
from chairpilot.runtime.world import load_world, parse_world
from chairpilot.simulation.harness import simulate_run, task_failure

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "runtime"))
from loop_fixtures import write_design  # noqa: E402

WORLDS = Path(__file__).resolve().parents[1] / "data" / "worlds"
WALL = parse_world("[[obstacle]]\npolygon = [[3.0, -2.0], [3.1, -2.0], [3.1, 2.0], [3.0, 2.0]]")


@pytest.fixture(scope="module")
def design(paper_model, tmp_path_factory):
    return write_design(paper_model, tmp_path_factory.mktemp("design") / "design.json")


@pytest.fixture(scope="module")
def line(design):
    return waypoint_trajectory([(0.0, 0.0), (5.0, 0.0)], limits=design.limits, speed=0.8,
                               wheelbase=design.geometry.wheelbase, name="line")


def _stream(tmp_path, rows):
    p = tmp_path / "input.csv"
    p.write_text("t,x,y\n" + "".join(f"{t:g},{x:g},{y:g}\n" for t, x, y in rows))
    return CsvInput(p)


def _held(t0, t1, x, y=0.0, dt=0.05):
    return [(t, x, y) for t in np.arange(t0, t1, dt)]


@pytest.mark.parametrize("name", ["door", "corridor"])
def test_the_door_and_a_corridor_pass_without_a_false_stop(design, name):
    world = load_world(WORLDS / f"{name}.toml")
    path = "door" if name == "door" else waypoint_trajectory(
        [(0.0, 0.0), (10.0, 0.0)], limits=design.limits, speed=0.8,
        wheelbase=design.geometry.wheelbase)
    m = simulate_run(design, path, controller="pid", world=world, keep_records=True).metrics
    assert m["completed"] and m["collisions"] == 0 and m["monitor_stops"] == 0
    assert m["min_obstacle_clearance_m"] > 0.08
    if name == "door":  # the world's wall is the door task's: both metrics agree
        assert m["min_obstacle_clearance_m"] == pytest.approx(m["min_door_clearance_m"])


def test_a_wall_across_the_path_stops_the_chair_before_it(design, line):
    run = simulate_run(design, line, controller="pid", world=WALL, keep_records=True)
    m = run.metrics
    assert m["collisions"] == 0 and m["min_obstacle_clearance_m"] > 0.0
    assert not m["completed"] and m["monitor_stops"] >= 1
    assert any("an obstacle blocks the path" in r for r in m["reasons"])
    assert task_failure(m) is not None
    front = run.truth[:, 0] + 0.75
    assert front.max() < 3.0  # the front edge never reached the wall


def test_auto_without_the_monitor_drives_into_the_wall(design, line):
    """The same wall and path without a scan: ground truth sees the collision."""
    from chairpilot.runtime.shared_control import shared_config
    m = simulate_run(design, line, controller="pid", world=WALL,
                     shared=shared_config(design.limits, mode="auto", monitor=False)).metrics
    assert m["collisions"] >= 1 and m["collision"]


def test_a_deflection_pauses_the_path_and_neutral_for_1_s_resumes(design, line, tmp_path):
    src = _stream(tmp_path, _held(0.0, 3.0, 0.0) + _held(3.0, 3.5, -0.8) + _held(3.5, 30, 0.0))
    run = simulate_run(design, line, controller="pid", user_input=src, keep_records=True)
    recs = run.result.records
    m = run.metrics
    assert m["completed"] and any(r.startswith("paused") for r in m["reasons"])
    t = run.t
    paused = np.array([r.paused for r in recs])
    assert paused.any()
    first = int(np.argmax(paused))
    assert 3.0 <= t[first] <= 3.1
    v = run.truth[:, 3]
    # a controlled stop: at rest within v0/a_dec + 0.5 s, never reversing
    stop_by = t[first] + 0.8 / 0.8 + 0.5
    assert np.all(np.abs(v[(t > stop_by) & paused]) < 0.02)
    assert v[paused].min() > -0.005  # the stop never reverses
    # resumed about 1 s after the stick went neutral at 3.5 s, not before
    resumed = t[(~paused) & (t > t[first])][0]
    assert 4.45 <= resumed <= 4.7
    assert np.all(np.abs(v[(t > stop_by) & (t < resumed)]) < 0.02)


def test_a_deflected_joystick_never_arms_the_chair(design, line, tmp_path):
    src = _stream(tmp_path, _held(0.0, 30.0, 0.6))
    m = simulate_run(design, line, controller="pid", user_input=src).metrics
    assert not m["completed"] and m["final_position_error_m"] > 4.9
    assert any("not armed: the user's joystick is not neutral" in r for r in m["reasons"])


def test_a_vanished_joystick_stops_the_chair_and_names_it(design, line, tmp_path):
    r, w = os.pipe()
    joy = EvdevJoystick(f"/proc/self/fd/{r}")

    class Unplug:
        closed = False

        def poll(self, t):
            if t >= 3.0 and not self.closed:
                os.close(w)
                self.closed = True
            return joy.poll(t)
    unplug = Unplug()
    try:
        run = simulate_run(design, line, controller="pid", user_input=unplug)
    finally:
        if not unplug.closed:
            os.close(w)
        joy.close()
    m = run.metrics
    assert not m["completed"] and any("disappeared" in x for x in m["reasons"])
    v, t = run.truth[:, 3], run.t
    assert v[t > 3.0].min() > -0.005 and np.all(np.abs(v[t > 3.0 + 1.0 + 0.5]) < 0.02)


def test_manual_is_the_joystick_through_the_limits(design, line, tmp_path):
    # (released over 1 s: the test design's drive lags a step of the limits by more than the
    # S10 band allows)
    release = [(4.0 + k * 0.05, 0.5 * (1 - k / 20), 0.0) for k in range(21)]
    src = _stream(tmp_path, _held(0.0, 1.0, 0.0) + _held(1.0, 4.0, 0.5) + release
                  + _held(5.1, 30, 0.0))
    run = simulate_run(design, line, controller="pid", mode="manual", user_input=src,
                       keep_records=True)
    v = run.truth[:, 3]
    expect = (0.5 - 0.1) / 0.9 * design.limits.v_max  # after the deadzone
    assert abs(v[(run.t > 3.0) & (run.t < 4.0)].mean() - expect) < 0.05
    assert run.metrics["final_state"] != "fault", run.metrics["reasons"]
    recs = run.result.records
    assert max(abs(r.v_c) for r in recs) <= design.limits.v_max + 1e-9


def test_assist_stops_a_careless_user_before_the_wall(design, line, tmp_path):
    src = _stream(tmp_path, _held(0.0, 1.0, 0.0) + _held(1.0, 12.0, 1.0))
    run = simulate_run(design, line, controller="pid", mode="assist", user_input=src,
                       world=WALL, keep_records=True)
    m = run.metrics
    assert m["collisions"] == 0 and m["monitor_stops"] >= 1
    assert 0.0 < m["user_command_scale_mean"] < 1.0
    for r in run.result.records:  # the command is never more than the user asked
        assert abs(r.v_t) <= abs(r.v_user) + 1e-12 and abs(r.w_t) <= abs(r.w_user) + 1e-12
    assert (run.truth[:, 0] + 0.75).max() < 3.0


def test_manual_drives_the_careless_user_into_the_wall(design, line, tmp_path):
    # full deflection: the small test design's PID accelerates at its limit towards v_max,
    # which the speed governor (S17) caps without stopping the run before the wall
    src = _stream(tmp_path, _held(0.0, 1.0, 0.0) + _held(1.0, 12.0, 1.0))
    m = simulate_run(design, line, controller="pid", mode="manual", user_input=src,
                     world=WALL).metrics
    assert m["collisions"] >= 1, m["reasons"]
