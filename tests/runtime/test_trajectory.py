"""Reference trajectories: limits along every generated trajectory, geometry, CSV errors."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from chairpilot.runtime.errors import ChairpilotWarning

from chairpilot.runtime.metrics import door_clearance, point_to_polyline
from chairpilot.runtime.model import load_model
from chairpilot.runtime.trajectory import (MAX_DURATION_S, MAX_PATH_LENGTH_M, START_TOLERANCE_M,
                                START_TOLERANCE_RAD, Door, PathError, Reference, check_limits,
                                check_start_pose, door_trajectory, load_path, parse_start_pose,
                                read_waypoints, reference_at, speed_at, square_trajectory,
                                waypoint_trajectory)

M = load_model()
LIM = M.limits
B = M.geometry.wheelbase


def _independent_limit_check(tr, lim, *, wheelbase=None):
    """Finite differences of the sampled reference (independent of check_limits)."""
    dt = np.diff(tr.t)
    assert np.allclose(dt, dt[0])
    a = np.diff(tr.v) / dt
    al = np.diff(tr.w) / dt
    tol = 1e-9
    assert np.all(np.abs(tr.v) <= lim.v_max + tol)
    assert np.all(np.abs(tr.w) <= lim.w_max + tol)
    assert np.all(np.abs(a) <= lim.a_max + tol)
    assert np.all(np.abs(al) <= lim.alpha_max + tol)
    assert np.all(np.abs(np.diff(a) / dt[1:]) <= lim.jerk_max + tol)
    assert np.all(np.abs(np.diff(al) / dt[1:]) <= lim.angular_jerk_max + tol)
    if wheelbase is not None:
        assert np.all(np.abs(tr.v) + 0.5 * wheelbase * np.abs(tr.w) <= lim.wheel_speed_max + tol)
    assert tr.v[0] == 0 and tr.v[-1] == 0 and tr.w[0] == 0 and tr.w[-1] == 0
    assert np.all(tr.v >= -tol), "the reference never reverses"


def _kinematically_consistent(tr, tol=0.01):
    """Integrating (v, w) from the start pose reproduces the reference pose."""
    dt = tr.dt
    th = tr.theta[0] + np.concatenate([[0], np.cumsum(0.5 * (tr.w[1:] + tr.w[:-1]) * dt)])
    thm = 0.5 * (th[1:] + th[:-1])
    vm = 0.5 * (tr.v[1:] + tr.v[:-1])
    x = tr.x[0] + np.concatenate([[0], np.cumsum(vm * np.cos(thm) * dt)])
    y = tr.y[0] + np.concatenate([[0], np.cumsum(vm * np.sin(thm) * dt)])
    assert np.max(np.abs(th - tr.theta)) < tol
    assert np.max(np.hypot(x - tr.x, y - tr.y)) < tol


TIGHT = replace(LIM, v_max=0.4, w_max=0.3, a_max=0.2, alpha_max=0.3, jerk_max=0.5,
                angular_jerk_max=1.0, wheel_speed_max=0.45)

GENERATORS = {
    "square": lambda lim: square_trajectory(limits=lim),
    "square-cw": lambda lim: square_trajectory(limits=lim, ccw=False),
    "square-fast": lambda lim: square_trajectory(limits=lim, speed=3.0, corner_radius=0.3),
    "square-stop": lambda lim: square_trajectory(limits=lim, stop_and_turn=True),
    "square-small": lambda lim: square_trajectory(limits=lim, side=1.5, corner_radius=2.0),
    "door": lambda lim: door_trajectory(limits=lim),
    "waypoints": lambda lim: waypoint_trajectory(
        [[0, 0], [3, 0], [3, 2], [5, 5], [0, 6], [-1, 6.2]], limits=lim, wheelbase=B),
    "waypoints-sharp": lambda lim: waypoint_trajectory(
        [[0, 0], [2, 0], [0.2, 0.5], [2, 1.0]], limits=lim, speed=0.3, tolerance=0.1),
}


@pytest.mark.parametrize("lim", [LIM, TIGHT], ids=["paper-limits", "tight-limits"])
@pytest.mark.parametrize("name", GENERATORS)
def test_every_generated_trajectory_respects_the_limits(name, lim):
    tr = GENERATORS[name](lim)
    _independent_limit_check(tr, lim, wheelbase=B if name == "waypoints" else None)
    assert all(v <= 1.0 for v in check_limits(tr, lim).values())
    _kinematically_consistent(tr)
    assert np.all(np.isfinite(tr.path_xy))
    # the reference pose lies on the reference path
    on_path = point_to_polyline(np.column_stack([tr.x, tr.y])[::5], tr.path_xy)
    assert np.max(on_path) < 0.005


def test_arrays_are_read_only():
    tr = square_trajectory(limits=LIM)
    with pytest.raises(ValueError):
        tr.v[3] = 1.0


def test_square_geometry_ccw():
    tr = square_trajectory(limits=LIM)
    assert tr.start_pose == pytest.approx((0, 0, 0))
    x, y, th = tr.end_pose
    assert (x, y) == pytest.approx((0, 0), abs=1e-6)
    assert th == pytest.approx(3 * math.pi / 2, abs=1e-6)  # three left turns
    # the path stays in the square and touches all four sides
    p = tr.path_xy
    assert p[:, 0].min() >= -1e-9 and p[:, 0].max() <= 10 + 1e-9
    assert p[:, 1].min() >= -1e-9 and p[:, 1].max() <= 10 + 1e-9
    for side in (tr.y < 1e-9, tr.x > 10 - 1e-9, tr.y > 10 - 1e-9, tr.x < 1e-9):
        assert side.sum() > 1000  # 10 s or more on each side
    # rounded corners: the smallest radius of curvature is the corner radius
    moving = tr.v > 0.2
    radius = np.min(tr.v[moving] / np.maximum(np.abs(tr.w[moving]), 1e-12))
    assert radius == pytest.approx(1.0, rel=0.02)
    assert np.max(tr.v) == pytest.approx(0.5, rel=1e-6)
    assert np.all(tr.w >= -1e-12), "counter-clockwise: left turns only"
    # distance from the vertex (10, 0) to the rounded path: a fillet, not a sharp corner
    gap = np.min(np.hypot(p[:, 0] - 10, p[:, 1]))
    assert 0.3 < gap < 0.8


def test_square_clockwise_is_the_mirror_image():
    ccw = square_trajectory(limits=LIM)
    cw = square_trajectory(limits=LIM, ccw=False)
    assert np.allclose(cw.x, ccw.x) and np.allclose(cw.y, -ccw.y)
    assert np.allclose(cw.w, -ccw.w)
    assert cw.path_xy[:, 1].max() <= 1e-9


def test_square_stop_and_turn_turns_on_the_spot():
    tr = square_trajectory(limits=LIM, stop_and_turn=True)
    turning = np.abs(tr.w) > 1e-6
    assert np.all(tr.v[turning] == 0)
    # each turn happens at a vertex
    for cx, cy in [(10, 0), (10, 10), (0, 10)]:
        at = turning & (np.hypot(tr.x - cx, tr.y - cy) < 1e-6)
        assert at.sum() > 50
    assert np.sum(tr.w) * tr.dt == pytest.approx(3 * math.pi / 2, abs=1e-3)
    assert tr.length == pytest.approx(40.0)


def test_door_geometry():
    tr = door_trajectory(limits=LIM)
    assert tr.door == Door() and tr.door.posts == pytest.approx((1.05, 1.95))
    assert tr.start_pose == pytest.approx((0, 0, 0))
    assert tr.end_pose == pytest.approx((8.0, 1.5, 0.0), abs=1e-9)
    assert np.max(tr.v) == pytest.approx(0.4, rel=1e-6)
    before, after = tr.x <= 1.5, tr.x >= 4.5
    assert np.all(np.abs(tr.y[before]) < 1e-12)
    assert np.allclose(tr.y[after], 1.5) and np.allclose(tr.theta[after], 0.0)
    mid = (tr.x > 1.5) & (tr.x < 4.5)
    assert np.all(np.diff(tr.y[mid]) >= 0)  # a monotone lane change
    # perfect tracking passes the door centred: 0.90 - 0.65 = 0.25 m, i.e. 0.125 m per side
    q = np.column_stack([tr.x, tr.y, tr.theta])
    assert np.min(door_clearance(q, tr.door, tr.footprint)) == pytest.approx(0.125, abs=1e-6)


def test_reference_at_interpolates_and_holds_at_the_ends():
    tr = square_trajectory(limits=LIM)
    k = 1234
    r = reference_at(tr, tr.t[k] + 0.25 * tr.dt)
    assert isinstance(r, Reference)
    assert r.x == pytest.approx(0.75 * tr.x[k] + 0.25 * tr.x[k + 1])
    assert r.v == pytest.approx(0.75 * tr.v[k] + 0.25 * tr.v[k + 1])
    assert reference_at(tr, -1.0) == (0.0, 0.0, 0.0, 0.0, 0.0)
    assert reference_at(tr, float("nan")).v == 0.0
    end = reference_at(tr, tr.duration + 100)
    assert (end.v, end.w) == (0.0, 0.0) and end.x == pytest.approx(tr.x[-1])


def test_waypoint_speed_column_is_respected(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("x,y,v\n0,0,0.3\n6,0,0.8\n6,6,0.8\n")
    tr = waypoint_trajectory(f, limits=LIM)
    first_leg = tr.x < 4.0
    assert np.max(tr.v[first_leg & (tr.y < 1e-9)]) <= 0.3 + 1e-9
    assert np.max(tr.v) > 0.6
    assert tr.name == str(f)
    # speeds beyond v_max are refused naming the line, or limited with clip_speeds (a
    # warning per waypoint), never exceeded
    f.write_text("x,y,v\n# a comment\n0,0,5\n20,0,1.0\n30,0,3\n")
    with pytest.raises(PathError, match=rf"{f}: line 3: v = 5 m/s is above the chair's "
                                        rf"v_max = {LIM.v_max:g} m/s \(and 1 more\)"):
        waypoint_trajectory(f, limits=LIM)
    with pytest.warns(ChairpilotWarning) as caught:
        tr = waypoint_trajectory(f, limits=LIM, clip_speeds=True)
    assert [str(w.message).split(": v =")[0] for w in caught] == [f"{f}: line 3", f"{f}: line 5"]
    assert np.max(tr.v) <= LIM.v_max


def test_load_path_dispatch(tmp_path):
    assert load_path("square", limits=LIM).name == "square"
    assert load_path("door", limits=LIM).door is not None
    f = tmp_path / "w.csv"
    f.write_text("# a comment\nx,y\n0,0\n\n4,1\n")
    tr = load_path(str(f), limits=LIM)
    assert tr.end_pose[:2] == pytest.approx((4, 1), abs=1e-6)
    with pytest.raises(PathError, match="unknown path 'circle'"):
        load_path("circle", limits=LIM)


@pytest.mark.parametrize("text, pattern", [
    ("", "empty waypoint file"),
    ("a,b\n0,0\n1,1\n", r"line 1: unknown column 'a'"),
    ("x,x\n0,0\n1,1\n", r"line 1: header must name columns x and y"),
    ("x\n0\n1\n", r"line 1: header must name columns x and y"),
    ("x,y\n0,0\n1,oops\n", r"line 3: y = 'oops' is not a number"),
    ("x,y\n0,0\nnan,1\n", r"line 3: x = 'nan' is not finite"),
    ("x,y\n0,0\n1\n", r"line 3: expected 2 values"),
    ("x,y,v\n0,0,0.5\n1,1,-0.2\n", r"line 3: v = -0.2 must be positive"),
    ("x,y\n0,0\n0,0\n", r"line 3: repeats the previous waypoint"),
    ("x,y\n0,0\n", "needs at least 2 waypoints"),
    ("x,y\n0,0\n5,0\n0,0.01\n", "turns by 180 deg at point 2"),
])
def test_malformed_csv_gives_one_line_errors_naming_file_and_line(tmp_path, text, pattern):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(PathError, match=pattern) as info:
        waypoint_trajectory(f, limits=LIM)
    msg = str(info.value)
    assert str(f) in msg and "\n" not in msg


def test_missing_csv(tmp_path):
    with pytest.raises(PathError, match="path file not found"):
        read_waypoints(tmp_path / "nope.csv")
    with pytest.raises(PathError, match="path file not found"):
        load_path(str(tmp_path / "nope.csv"), limits=LIM)


def test_bad_generator_parameters():
    with pytest.raises(PathError, match="side must be a positive number"):
        square_trajectory(limits=LIM, side=-1)
    with pytest.raises(PathError, match="speed must be a positive number"):
        door_trajectory(limits=LIM, speed=float("nan"))
    with pytest.raises(PathError, match="waypoints must be an"):
        waypoint_trajectory(np.zeros((1, 2)), limits=LIM)


# --------------------------------------------------------------------------- frames and bounds


def _rotated(points, angle, offset):
    c, s = math.cos(angle), math.sin(angle)
    p = np.asarray(points, dtype=float)
    return np.column_stack([offset[0] + c * p[:, 0] - s * p[:, 1],
                            offset[1] + s * p[:, 0] + c * p[:, 1]])


def test_a_waypoint_path_is_in_the_world_frame():
    """A path starting at (10, 10) heading +y is the origin path moved there: the reference
    starts at the first waypoint heading towards the second, and is the same motion."""
    pts = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 2.0]])
    a = waypoint_trajectory(pts, limits=LIM)
    b = waypoint_trajectory(_rotated(pts, math.pi / 2, (10.0, 10.0)), limits=LIM)
    assert a.start_pose == pytest.approx((0.0, 0.0, 0.0))
    assert b.start_pose == pytest.approx((10.0, 10.0, math.pi / 2))
    assert len(a.t) == len(b.t)
    assert np.allclose(_rotated(np.column_stack([a.x, a.y]), math.pi / 2, (10.0, 10.0)),
                       np.column_stack([b.x, b.y]), atol=1e-9)
    assert np.allclose(b.theta - a.theta, math.pi / 2, atol=1e-12)
    assert np.allclose(a.v, b.v, atol=1e-12) and np.allclose(a.w, b.w, atol=1e-12)


def test_start_pose_is_the_paths_unless_given_close_to_it():
    tr = waypoint_trajectory([(10.0, 10.0), (10.0, 12.0)], limits=LIM)
    assert check_start_pose(tr) == pytest.approx((10.0, 10.0, math.pi / 2))
    near = (10.0 + 0.9 * START_TOLERANCE_M, 10.0, math.pi / 2 + 0.9 * START_TOLERANCE_RAD)
    assert check_start_pose(tr, near) == near
    # the heading wraps: a full turn more is the same heading
    assert check_start_pose(tr, (10.0, 10.0, math.pi / 2 + 2 * math.pi))[2] == pytest.approx(
        math.pi / 2 + 2 * math.pi)
    for far, what in [((0.0, 0.0, 0.0), "14.1 m"),
                      ((10.0 + 1.1 * START_TOLERANCE_M, 10.0, math.pi / 2), "0.11 m"),
                      ((10.0, 10.0, 0.0), "90 deg")]:
        with pytest.raises(PathError, match="does not swerve") as info:
            check_start_pose(tr, far)
        msg = str(info.value)
        assert what in msg and "(10, 10, 1.571 rad)" in msg and "\n" not in msg


@pytest.mark.parametrize("text, pattern", [
    ("1,2", "expected X,Y,THETA"), ("1,2,3,4", "expected X,Y,THETA"),
    ("a,2,3", "must be numbers"), ("1,nan,0", "must be finite"), ("1,2,inf", "must be finite"),
])
def test_parse_start_pose_refuses_with_one_line(text, pattern):
    assert parse_start_pose(" 1.5, -2 ,0.25") == (1.5, -2.0, 0.25)
    with pytest.raises(PathError, match=pattern) as info:
        parse_start_pose(text)
    assert repr(text) in str(info.value)


def test_path_length_and_duration_are_bounded_before_any_work(tmp_path):
    """A 10^6 m path is refused at once (no minutes of silence), stating the bound."""
    import time

    f = tmp_path / "long.csv"
    f.write_text("x,y\n0,0\n1000000,0\n")
    t0 = time.perf_counter()
    with pytest.raises(PathError, match=f"at most {MAX_PATH_LENGTH_M:g} m") as info:
        load_path(str(f), limits=LIM)
    assert time.perf_counter() - t0 < 1.0
    assert str(f) in str(info.value) and "1e+06 m long" in str(info.value)
    with pytest.raises(PathError, match=f"at most {MAX_PATH_LENGTH_M:g} m"):
        square_trajectory(limits=LIM, side=MAX_PATH_LENGTH_M)
    with pytest.raises(PathError, match=f"at most {MAX_PATH_LENGTH_M:g} m"):
        door_trajectory(limits=LIM, stop_x=2 * MAX_PATH_LENGTH_M)
    # short but slow: 100 m at 1 cm/s would take 2.8 h, 200 m 5.6 h > the bound
    f.write_text("x,y,v\n0,0,0.01\n200,0,0.01\n")
    with pytest.raises(PathError, match=f"at most {MAX_DURATION_S / 3600:g} h") as info:
        load_path(str(f), limits=LIM)
    assert "at least 5.56 h" in str(info.value)
    # a path within the bounds is built (the hour soak test drives ~1.9 km)
    assert waypoint_trajectory([(0, 0), (50, 0)], limits=LIM).length == pytest.approx(50.0)


def test_load_path_carries_the_chairs_footprint():
    from chairpilot.runtime.model import Footprint, load_model
    from chairpilot.runtime.trajectory import load_path

    lim = load_model().limits
    fp = Footprint(0.6, 1.0, 0.3)
    assert load_path("door", limits=lim, footprint=fp).footprint == fp
    assert load_path("square", limits=lim, footprint=fp).footprint == fp
    assert load_path("door", limits=lim).footprint == Footprint()


# --------------------------------------------------------------------------- references fit for the chair

def _arc_waypoints(radius=2.0, spacing=0.26, turn=math.pi):
    ang = np.arange(0.0, turn + 1e-9, spacing / radius)
    return np.column_stack([radius * np.sin(ang), radius - radius * np.cos(ang)])


def test_an_arc_given_as_waypoints_is_followed_as_that_arc_at_the_requested_speed():
    pts = _arc_waypoints()
    tr = waypoint_trajectory(pts, limits=LIM, speed=0.45, wheelbase=B)
    kappa = tr.w[tr.v > 0.05] / tr.v[tr.v > 0.05]
    mid = (tr.t > 0.3 * tr.duration) & (tr.t < 0.7 * tr.duration)
    k_mid = tr.w[mid] / tr.v[mid]
    # a polyline with fillets jumps between 0 and 1/m at every waypoint; the smooth path does not
    assert np.all(np.abs(k_mid - 0.5) < 0.03), (k_mid.min(), k_mid.max())
    assert np.max(np.abs(np.diff(kappa))) < 0.01  # curvature-continuous along the run
    assert np.all(tr.v[mid] == pytest.approx(0.45, abs=1e-3))  # no slow-down along the arc
    assert np.max(point_to_polyline(pts, tr.path_xy)) <= 0.05 + 1e-9  # within the tolerance
    assert tr.params["max_waypoint_distance"] <= tr.params["tolerance"]


def test_a_sharp_corner_is_rounded_within_the_tolerance_and_slowed_for():
    pts = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 4.0]])
    for tol in (0.02, 0.1):
        tr = waypoint_trajectory(pts, limits=LIM, tolerance=tol)
        assert point_to_polyline(pts[1:2], tr.path_xy)[0] <= tol + 1e-9
        assert all(v <= 1.0 for v in check_limits(tr, LIM).values())
    tight = waypoint_trajectory(pts, limits=LIM, tolerance=0.02)
    loose = waypoint_trajectory(pts, limits=LIM, tolerance=0.1)
    assert tight.duration > loose.duration  # a tighter corner is taken slower


def test_task_speeds_scale_with_the_chair():
    from chairpilot.runtime.trajectory import task_speed

    assert square_trajectory(limits=LIM).v.max() == pytest.approx(0.5)
    assert door_trajectory(limits=LIM).v.max() == pytest.approx(0.4)
    slow = replace(LIM, v_max=0.6)
    assert task_speed("square", slow) == pytest.approx(0.25)
    assert square_trajectory(limits=slow).v.max() == pytest.approx(0.25)
    assert door_trajectory(limits=slow).v.max() == pytest.approx(0.2)
    assert waypoint_trajectory([(0, 0), (8, 0)], limits=slow).v.max() == pytest.approx(0.25)


def test_a_speed_the_chair_cannot_hold_is_reported():
    import warnings

    from chairpilot.runtime.trajectory import PathWarning

    with pytest.warns(PathWarning, match=r"requested speed 1\.5 m/s .* at most 1\.08 m/s"):
        tr = waypoint_trajectory([(0, 0), (20, 0)], limits=LIM, speed=1.5)
    assert tr.v.max() <= 0.9 * LIM.v_max + 1e-9
    with pytest.warns(PathWarning, match="square: requested speed 2 m/s"):
        square_trajectory(limits=LIM, speed=2.0)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PathWarning)
        square_trajectory(limits=LIM)  # the task's own speed: no warning
        waypoint_trajectory([(0, 0), (20, 0)], limits=LIM, speed=1.0)


def test_waypoint_speeds_above_the_designed_speed_are_capped_and_reported(tmp_path):
    """On a design that chose a slower tasks' speed for its chair, a waypoint speed above it
    runs at the held speed, with one warning naming both; below it nothing changes."""
    import warnings

    from chairpilot.runtime.trajectory import PathWarning, task_speed

    slow = replace(LIM, task_speed_scale=0.6)
    held = task_speed("path", slow)
    assert held == pytest.approx(0.3)
    f = tmp_path / "p.csv"
    f.write_text("x,y,v\n0,0,0.8\n10,0,0.2\n20,0,0.2\n")
    with pytest.warns(PathWarning) as caught:
        tr = waypoint_trajectory(f, limits=slow)
    assert [str(w.message) for w in caught] == [
        f"{f}: requested speed 0.8 m/s is more than this chair's design holds: capped to "
        "0.3 m/s (the tasks' speed scale 0.6 chosen by train for this chair)"]
    assert np.max(tr.v) <= held + 1e-9 and np.max(tr.v) > 0.9 * held
    assert np.max(tr.v[tr.x > 12.0]) <= 0.2 + 1e-9  # the slower leg keeps its own speed
    with pytest.warns(PathWarning, match=r"requested speed 0\.5 m/s .* capped to 0\.3 m/s"):
        tr = waypoint_trajectory([(0, 0), (20, 0)], limits=slow, speed=0.5)
    assert np.max(tr.v) <= held + 1e-9
    with warnings.catch_warnings():
        warnings.simplefilter("error", PathWarning)
        waypoint_trajectory([(0, 0), (20, 0)], limits=slow)  # the designed speed itself
        f.write_text("x,y,v\n0,0,0.25\n10,0,0.2\n")
        assert np.max(waypoint_trajectory(f, limits=slow).v) > 0.2  # below it: as asked
        tr = waypoint_trajectory([(0, 0, 0.8), (20, 0, 0.8)], limits=LIM)  # no designed cap
    assert np.max(tr.v) > 0.75


def test_speed_at_is_the_speed_of_reference_at_everywhere():
    """The speed lookup of the drive lag's lead gives reference_at's v exactly, on the grid,
    between it, before the start, at and after the end (and NaN: the start)."""
    m = load_model()
    tr = square_trajectory(limits=m.limits, wheelbase=m.geometry.wheelbase)
    ts = np.concatenate([[-1.0, 0.0, math.nan, tr.duration, tr.duration + 1.0],
                         np.random.default_rng(0).uniform(0.0, tr.duration, 500), tr.t[:50]])
    for t in ts:
        assert speed_at(tr, float(t)) == reference_at(tr, float(t)).v


def _accel_limited_on_arrays(u, ds, acc):
    """The forward and backward passes on numpy's arrays and scalars: the definition."""
    u = u.copy()
    for i in range(len(u) - 1):
        u[i + 1] = min(u[i + 1], u[i] + 2.0 * acc * ds[i])
    for i in range(len(u) - 2, -1, -1):
        u[i] = min(u[i], u[i + 1] + 2.0 * acc * ds[i])
    return u


@pytest.mark.parametrize("seed", range(3))
def test_the_acceleration_limited_speeds_on_floats_have_the_bits_of_the_array_passes(seed):
    from chairpilot.runtime.trajectory import _accel_limited

    rng = np.random.default_rng(seed)
    ds = rng.uniform(0.0, 0.02, 3000)
    ds[rng.integers(0, 3000, 50)] = 0.0  # repeated samples
    u = rng.uniform(0.0, 0.6, 3001) ** 2
    u[rng.integers(0, 3001, 30)] = np.inf  # no cap there
    u[0] = u[-1] = 0.0
    acc = float(rng.uniform(0.2, 1.5))
    want = _accel_limited_on_arrays(u, ds, acc)
    got = np.array(_accel_limited(u.tolist(), ds.tolist(), 2.0 * acc))
    assert np.array_equal(got.view(np.int64), want.view(np.int64))
    assert np.all(np.diff(got) <= 2.0 * acc * ds * (1 + 1e-12))  # at most acc up ...
    assert np.all(-np.diff(got) <= 2.0 * acc * ds * (1 + 1e-12))  # ... and down
