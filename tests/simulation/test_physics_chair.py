"""The physics chair (MuJoCo): it stands, drives, turns, climbs, holds on slopes and latches a
wheel lifting off; every figure comes from the physics, checked against geometry and limits."""

from __future__ import annotations

import dataclasses
import math
import signal
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from chairpilot.hw_io.base import Command  # noqa: E402
from chairpilot.hw_io.errors import HardwareError  # noqa: E402
from chairpilot.runtime.artefact import load_design  # noqa: E402
from chairpilot.runtime.clock import SimClock  # noqa: E402
from chairpilot.runtime.loop import make_loop_config, run_loop  # noqa: E402
from chairpilot.runtime.model import load_model, parse_model  # noqa: E402
from chairpilot.runtime.termination import StopRequest  # noqa: E402
from chairpilot.runtime.trajectory import waypoint_trajectory  # noqa: E402
from chairpilot.runtime.world import parse_world  # noqa: E402
from chairpilot.simulation.physics.chair import PhysicsChair, dc_gain  # noqa: E402

TS = 0.02
PAPER = load_model()
G0 = dc_gain(PAPER.plant)
DESIGN = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")


#: [N] the load on each drive wheel of the paper's chair at rest (its weight's share, measured)
PAPER_WHEEL_LOAD = 500.0


def _inputs(v: float, w: float) -> Command:
    """The inputs whose steady state is (v, w) by the plant's DC gain."""
    u = np.linalg.solve(G0, [v, w])
    return Command(float(u[0]), float(u[1]), True)


def _drive(chair: PhysicsChair, command: Command, seconds: float, t: float = 0.0,
           every=None, ts: float = TS) -> float:
    for _ in range(int(round(seconds / ts))):
        chair.read(t, ts)
        chair.write(t, ts, command)
        if every is not None:
            every(chair)
        t += ts
    return t


def _ramp(slope: float, x1: float = 12.0) -> str:
    return f"[[ramp]]\nx0 = 0\ny0 = 0\nx1 = {x1}\ny1 = 0\nwidth = 3\nslope_deg = {slope}\n"


def test_mujoco_is_imported_by_the_physics_package_alone():
    """The physics world is its own extra: no module outside simulation/physics imports
    ``mujoco`` (at the top of a file or inside a function)."""
    import ast

    root = Path(__file__).resolve().parents[2]
    physics = root / "simulation" / "physics"
    found = []
    for folder in ("runtime", "hw_io", "simulation", "design", "chairpilot"):
        for path in sorted((root / folder).rglob("*.py")):
            if physics in path.parents:
                continue
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                         [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
                if any(n.split(".")[0] == "mujoco" for n in names):
                    found.append(f"{path.relative_to(root)}:{node.lineno}")
    assert (physics / "chair.py").is_file() and not found, found


def test_braked_chair_on_a_6_degree_ramp_stays_put():
    chair = PhysicsChair.from_model(PAPER, world=parse_world(_ramp(6.0)), pose=(5.0, 0.0, 0.0))
    chair.configure()
    x0, y0, _ = chair.true_pose
    assert chair.height == pytest.approx(5.0 * math.tan(math.radians(6)) + 0.175, abs=0.01)
    t = _drive(chair, Command(0.0, 0.0, False), 3.0)  # brakes on, never activated
    x, y, _ = chair.true_pose
    assert math.hypot(x - x0, y - y0) < 1e-3
    assert abs(chair.true_velocity[0]) < 1e-3 and chair.braking
    chair.activate()  # activated, zero set-point: the speed loop and brakes hold it there
    _drive(chair, Command(0.0, 0.0, True), 2.0, t)
    assert math.hypot(chair.true_pose[0] - x0, chair.true_pose[1] - y0) < 5e-3


def test_without_brakes_the_chair_rolls_down_the_ramp():
    """The check above can fail: a chair that neither brakes nor holds rolls away."""
    chair = PhysicsChair.from_model(PAPER, world=parse_world(_ramp(6.0)), pose=(5.0, 0.0, 0.0))
    chair.configure()
    chair._set_brakes(False)
    x0 = chair.true_pose[0]
    for _ in range(100):
        chair._mj.mj_step(chair._m, chair._d)  # no drive torque, no brakes
    chair.read(0.0, TS)
    assert chair.true_pose[0] < x0 - 0.01


def test_drives_a_straight_line_at_the_dc_gain_speed():
    chair = PhysicsChair.from_model(PAPER)
    chair.configure()
    chair.activate()
    _drive(chair, _inputs(0.6, 0.0), 8.0)
    x, y, th = chair.true_pose
    v, w = chair.true_velocity
    assert v == pytest.approx(0.6, rel=0.03)
    assert abs(w) < 0.01 and abs(th) < 0.02 and abs(y) < 0.05
    assert x > 3.5
    m = chair.run_metrics()
    assert m["max_slip_mps"] < 0.05 and m["max_pitch_deg"] < 2.0
    assert m["min_wheel_load_n"] > 200.0  # the chair and passenger on two wheels and casters


def test_drives_a_circle_of_radius_v_over_omega():
    chair = PhysicsChair.from_model(PAPER)
    chair.configure()
    chair.activate()
    t = _drive(chair, _inputs(0.5, 0.5), 6.0)  # into the steady turn
    pts = []
    _drive(chair, _inputs(0.5, 0.5), 2 * math.pi / 0.5, t,
           every=lambda c: pts.append(c.true_pose[:2]))
    p = np.array(pts)
    # least-squares circle: x^2 + y^2 + a x + b y + c = 0
    A = np.column_stack([p[:, 0], p[:, 1], np.ones(len(p))])
    a, b, c = np.linalg.lstsq(A, -(p ** 2).sum(axis=1), rcond=None)[0]
    radius = math.sqrt(a * a / 4 + b * b / 4 - c)
    assert radius == pytest.approx(1.0, rel=0.05)
    assert chair.true_velocity[1] == pytest.approx(0.5, rel=0.05)


def test_speed_and_torque_limits_hold():
    text = "[motors]\nvelocity_max = 3.0\ntorque_max = 8.0\n"
    model = parse_model(PAPER_TEXT + text, source="limited.toml")
    chair = PhysicsChair.from_model(model)
    chair.configure()
    chair.activate()
    speeds, torques, vs = [], [], []

    def watch(c):
        speeds.append([c._d.qvel[a] for a in c._vadr])
        torques.append(list(c._d.ctrl))
        vs.append(c.true_velocity[0])
    _drive(chair, Command(1.5, 0.0, True), 6.0, every=watch)
    assert np.max(np.abs(torques)) <= 8.0 + 1e-9
    assert np.max(np.abs(speeds)) <= 3.0 * 1.01  # the set-point limit, at the wheel
    assert max(vs) == pytest.approx(3.0 * 0.175, rel=0.03)  # reached, not exceeded
    # torque-limited acceleration: two wheels of 8 N m move the chair and its passenger
    mass = model.physical.body.total_mass
    acc = np.diff(vs) / TS
    assert np.max(acc) <= 2 * 8.0 / 0.175 / mass * 1.15


def test_energy_up_a_ramp_comes_from_the_motors():
    """Driving up 6 degrees: the drives' work covers the potential and kinetic energy gained,
    with losses (rolling, casters, tyres) that are positive and small."""
    chair = PhysicsChair.from_model(PAPER, world=parse_world(_ramp(6.0, x1=30.0)),
                                    pose=(1.0, 0.0, 0.0))
    chair.configure()
    chair.activate()
    z0, w0 = chair.height, chair.motor_work_j
    _drive(chair, _inputs(0.5, 0.0), 8.0)
    p = PAPER.physical
    mass = p.body.total_mass + 2 * 4.0 + p.casters.count * 0.8  # chassis, wheels, casters
    gained = mass * 9.81 * (chair.height - z0) + 0.5 * mass * chair.true_velocity[0] ** 2
    work = chair.motor_work_j - w0
    assert chair.height - z0 > 0.3  # it climbed
    print(f"\nwork {work:.1f} J, gained {gained:.1f} J")
    assert gained < work < 1.2 * gained


def test_climbs_a_1_5_cm_threshold():
    world = parse_world("[[threshold]]\nx0 = 1.5\ny0 = -1\nx1 = 1.5\ny1 = 1\nheight = 0.015\n")
    chair = PhysicsChair.from_model(PAPER, world=world)
    chair.configure()
    chair.activate()
    heights = []
    _drive(chair, _inputs(0.5, 0.0), 9.0, every=lambda c: heights.append(c.height))
    assert chair.true_pose[0] > 3.0  # past it with the casters too
    assert max(heights) > 0.175 + 0.01  # the drive wheels went over the bump
    assert chair.fault_reason is None
    m = chair.run_metrics()
    assert m["max_pitch_deg"] > 0.5


def test_a_wheel_lifting_off_is_a_latched_device_fault():
    """Off the high end of a wedge: the wheels lose the floor; the frames turn invalid, the
    chair holds, and it cannot be activated again without configure()."""
    chair = PhysicsChair.from_model(PAPER, world=parse_world(_ramp(10.0, x1=3.0)),
                                    pose=(2.2, 0.0, 0.0))
    chair.configure()
    chair.activate()
    frames = []
    t = 0.0
    for _ in range(150):
        frames.append(chair.read(t, TS))
        chair.write(t, TS, _inputs(0.5, 0.0))
        t += TS
    assert chair.fault_reason is not None and "lifted off" in chair.fault_reason
    assert chair.device_trips == 1 and chair.trip_t is not None
    k = int(round(chair.trip_t / TS))
    assert all(f.valid for f in frames[:k]) and not any(f.valid for f in frames[k:])
    m = chair.run_metrics()
    assert m["min_wheel_load_n"] < 1.0 and "lifted off" in m["device_fault"]
    chair.deactivate()
    with pytest.raises(HardwareError, match="lifted off"):
        chair.activate()


PHYSICS_DESIGN = load_design(Path(__file__).resolve().parents[1] / "data" / "physics"
                             / "design.json")


def _downhill_stop(controller: str = "pid", design=DESIGN, supervisor=None, *, model=PAPER,
                   slope: float = 10.0):
    """The loop drives down a ``slope`` degree ramp (0: a flat floor) on the physics chair of
    ``model``; a stop is requested at speed (t = 6 s); after the loop has deactivated the
    backend, the chair is read on for 2 s (the backend holds). ``supervisor``: fields of the
    loop's supervisor configuration to replace.
    Returns (rows of t, v, w, x, y; index of the request)."""
    world = parse_world(_ramp(slope)) if slope > 0.0 else None
    start = (10.0, 0.0, math.pi)  # heading down the slope
    traj = waypoint_trajectory(np.array([[10.0, 0.0], [2.0, 0.0]]), limits=design.limits,
                               speed=0.8, name="downhill")
    chair = PhysicsChair.from_model(model, world=world, pose=start)
    cfg = make_loop_config(design, traj, controller=controller, start_pose=start)
    if supervisor:
        cfg = dataclasses.replace(cfg, supervisor=dataclasses.replace(cfg.supervisor,
                                                                      **supervisor))
    stop = StopRequest()
    t_stop = 6.0
    rows = []

    def on_record(rec):
        rows.append((rec.t, *chair.true_velocity, *chair.true_pose[:2]))
        if rec.t >= t_stop and not stop.requested:
            stop.request(signal.SIGTERM)
    res = run_loop(chair, cfg, clock=SimClock(TS), on_record=on_record, stop=stop)
    assert res.events.terminated == "SIGTERM" and chair.braking
    t = rows[-1][0]
    for _ in range(int(2.0 / TS)):
        t += TS
        chair.read(t, TS)
        rows.append((t, *chair.true_velocity, *chair.true_pose[:2]))
    q = np.array(rows)
    return q, int(np.searchsorted(q[:, 0], t_stop - 1e-9)), chair


def _rest_index(q, k0):
    at_rest = np.nonzero((np.abs(q[k0:, 1]) < 0.01) & (np.abs(q[k0:, 2]) < 0.02))[0]
    assert at_rest.size, "the chair never came to rest"
    return k0 + at_rest[0]


def test_controlled_stop_on_a_10_degree_downhill_never_reverses_and_holds():
    """S13: a stop requested at speed on a 10 degree downhill: the true speed never reverses,
    and from standstill on, the chair held by the backend moves <= 5 mm in a second."""
    q, k0, chair = _downhill_stop()
    assert q[k0, 1] > 0.6, "the stop must come at speed"
    assert np.min(q[k0:, 1]) >= -0.005, "the stop never reverses"
    kr = _rest_index(q, k0)
    k1 = int(np.searchsorted(q[:, 0], q[kr, 0] + 1.0 - 1e-9))
    assert k1 < len(q)
    assert math.hypot(q[k1, 3] - q[kr, 3], q[k1, 4] - q[kr, 4]) <= 5e-3
    assert chair._braked  # the parking brakes engaged


def test_controlled_stop_on_a_10_degree_downhill_is_within_the_budget():
    """S13 with the small test design (made for the paper's linear chair, whose drive model
    is slower than this chair): the stop's feed-forward leads its loops onto the ramp, the
    brakes take over below ``stop_brake_v`` or, at the ramp's end, below ``stop_end_v``.
    Measured: at rest 1.22 s after the request (budget 1.54 s; 1.46 s without the brake at
    the ramp's end, 2.22 s before the feed-forward); with neither that brake nor the
    feed-forward 1.82 s, with neither that brake nor ``stop_brake_v`` (waiting for the
    measured rest) 1.88 s (test below). Without only the feed-forward or only
    ``stop_brake_v``: 1.46 / 1.22 s, in the budget."""
    q, k0, _ = _downhill_stop()
    t_rest = q[_rest_index(q, k0), 0] - q[k0, 0]
    assert t_rest <= q[k0, 1] / DESIGN.limits.a_max + 0.5, t_rest
    assert np.min(q[k0:, 1]) >= -0.005


@pytest.mark.parametrize("without", [{"stop_feedforward": 0.0, "stop_end_v": 0.0},
                                     {"stop_brake_v": 0.01, "stop_end_v": 0.0}])
def test_without_the_stops_feed_forward_or_its_brake_speed_the_downhill_stop_is_late(without):
    """The check above can fail: drive loops lagging the ramp (no feed-forward), or a stop
    that waits for the measured rest while the loops let the chair creep below 5 cm/s, each
    without the brake at the ramp's end."""
    q, k0, _ = _downhill_stop(supervisor=without)
    t_rest = q[_rest_index(q, k0), 0] - q[k0, 0]
    assert t_rest > q[k0, 1] / DESIGN.limits.a_max + 0.5, t_rest


@pytest.mark.parametrize("controller", ["pid", "nn"])
def test_with_a_design_identified_on_physics_the_downhill_stop_is_within_the_budget(controller):
    """S13 with the chair's own design (excite -> identify -> design -> train on the physics
    chair, tests/data/physics): at rest within v0/a_dec + 0.5 s, never reversing, held
    (measured: 1.10 / 1.12 s, budget 1.49 / 1.50 s)."""
    q, k0, chair = _downhill_stop(controller, PHYSICS_DESIGN)
    v0 = q[k0, 1]
    assert v0 > 0.6
    kr = _rest_index(q, k0)
    assert q[kr, 0] - q[k0, 0] <= v0 / PHYSICS_DESIGN.limits.a_max + 0.5
    assert np.min(q[k0:, 1]) >= -0.005
    k1 = int(np.searchsorted(q[:, 0], q[kr, 0] + 1.0 - 1e-9))
    assert math.hypot(q[k1, 3] - q[kr, 3], q[k1, 4] - q[kr, 4]) <= 5e-3


@pytest.mark.parametrize("seed", range(6))
def test_stops_at_random_times_on_slopes_never_reverse(seed):
    """S13 on the physics chair: a stop requested at a random time, on a random slope (up to
    10 degrees, up or down): the true speed from the request on, the hold included, never
    falls below -0.005 m/s."""
    rng = np.random.default_rng(seed)
    slope = float(rng.uniform(0.0, 10.0))
    downhill = bool(rng.integers(2))
    t_stop = float(rng.uniform(2.0, 9.0))
    start = (10.0, 0.0, math.pi) if downhill else (1.0, 0.0, 0.0)
    end = [2.0, 0.0] if downhill else [9.0, 0.0]
    world = parse_world(_ramp(slope)) if slope > 0.5 else None
    traj = waypoint_trajectory(np.array([start[:2], end]), limits=PHYSICS_DESIGN.limits,
                               speed=0.8, name="slope")
    chair = PhysicsChair.from_model(PAPER, world=world, pose=start)
    cfg = make_loop_config(PHYSICS_DESIGN, traj, controller="pid", start_pose=start)
    stop = StopRequest()
    v = []

    def on_record(rec):
        if stop.requested:
            v.append(chair.true_velocity[0])
        elif rec.t >= t_stop:
            stop.request(signal.SIGTERM)
    run_loop(chair, cfg, clock=SimClock(TS), on_record=on_record, stop=stop)
    t = t_stop + len(v) * TS
    for _ in range(int(1.5 / TS)):
        t += TS
        chair.read(t, TS)
        v.append(chair.true_velocity[0])
    assert min(v) >= -0.005, (slope, downhill, t_stop, min(v))
    assert abs(v[-1]) < 0.01


def test_the_backend_alone_stops_and_holds_on_a_10_degree_downhill():
    """The backend's side of S13: deactivated at speed downhill, it comes to rest within
    v0/brake_decel + 0.5 s without reversing and then moves <= 5 mm in a second."""
    chair = PhysicsChair.from_model(PAPER, world=parse_world(_ramp(10.0)),
                                    pose=(10.0, 0.0, math.pi))
    chair.configure()
    chair.activate()
    t = _drive(chair, _inputs(0.8, 0.0), 4.0)
    v0 = chair.true_velocity[0]
    assert v0 > 0.7
    chair.deactivate()
    rows = []
    for _ in range(int(3.0 / TS)):
        chair.read(t, TS)
        rows.append((t, *chair.true_velocity, *chair.true_pose[:2]))
        t += TS
    q = np.array(rows)
    assert np.min(q[:, 1]) >= -0.005
    kr = _rest_index(q, 0)
    assert q[kr, 0] - q[0, 0] <= v0 / chair.brake_decel + 0.5
    k1 = int(np.searchsorted(q[:, 0], q[kr, 0] + 1.0 - 1e-9))
    assert math.hypot(q[k1, 3] - q[kr, 3], q[k1, 4] - q[kr, 4]) <= 5e-3
    assert chair._braked


def test_a_stuck_wheel_is_held_by_the_physics_and_the_chair_pivots_about_it():
    chair = PhysicsChair.from_model(PAPER)
    chair.configure()
    chair.activate()
    t = _drive(chair, _inputs(0.5, 0.0), 3.0)
    chair.stick_wheel("right")
    phi_r = chair.wheel_angles[0]
    th0 = chair.true_pose[2]
    _drive(chair, _inputs(0.5, 0.0), 1.0, t)
    assert abs(chair.wheel_angles[0] - phi_r) < 0.01  # locked
    assert chair.true_pose[2] < th0 - 0.1  # the left wheel drives on: it turns right
    with pytest.raises(HardwareError):
        chair.stick_wheel("front")


def test_a_wheel_locking_at_1_08_m_s_chatters_on_the_floor_but_is_no_lift_off():
    """A wheel that locks at 1.08 m/s skids and hops (its load jumps between 0 and ~3 kN at
    about 25 Hz, here with zero inputs from the lock on) but touches the floor every few
    physics steps: never off it for LIFT_OFF_S, so no device fault -- a load read once a
    period would alias that chatter into a lift-off (measured: "under 1 N for 160 ms")."""
    from chairpilot.simulation.physics.chair import LIFT_OFF_N, LIFT_OFF_S

    chair = PhysicsChair.from_model(PAPER)
    chair.configure()
    chair.activate()
    t = _drive(chair, _inputs(1.08, 0.0), 8.0)
    assert chair.true_velocity[0] > 1.05
    loads = []
    drive = chair._drive

    def probe():
        drive()
        loads.append(chair._tyre_loads()[0])
    chair._drive = probe
    chair.stick_wheel("right")
    _drive(chair, Command(0.0, 0.0, True), 1.0, t)
    off = np.array(loads) < LIFT_OFF_N
    assert 0.05 < off.mean() < 0.5 and max(loads) > 4.0 * PAPER_WHEEL_LOAD  # it chatters
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, off.astype(int), 0])))[::2]
    assert runs.max() * chair.h < 0.5 * LIFT_OFF_S  # but it is never off the floor for long
    assert chair.fault_reason is None and chair.device_trips == 0


def test_voltage_drive_slows_under_load_where_the_velocity_loop_does_not():
    """The DC motor's speed drops uphill (its set-point is the no-load speed); the velocity
    loop holds it: the physics adds what the linear model lacks."""
    world = parse_world(_ramp(6.0, x1=30.0))
    speeds = {}
    for drive in ("velocity", "voltage"):
        model = parse_model(PAPER_TEXT + f'[motors]\ndrive = "{drive}"\n', source=f"{drive}.toml")
        chair = PhysicsChair.from_model(model, world=world, pose=(2.0, 0.0, 0.0))
        chair.configure()
        chair.activate()
        _drive(chair, _inputs(0.5, 0.0), 6.0)
        speeds[drive] = chair.true_velocity[0]
    assert speeds["velocity"] == pytest.approx(0.5, rel=0.03)
    assert speeds["voltage"] < 0.45


def _voltage_model():
    return parse_model(PAPER_TEXT + '[motors]\ndrive = "voltage"\n', source="voltage.toml")


def _stop_figures(q, k0):
    """(v0, time to rest [s], lowest speed from the request on [m/s], metres moved in the
    second from rest on) of a :func:`_downhill_stop`."""
    kr = _rest_index(q, k0)
    k1 = int(np.searchsorted(q[:, 0], q[kr, 0] + 1.0 - 1e-9))
    assert k1 < len(q)
    return (q[k0, 1], q[kr, 0] - q[k0, 0], float(np.min(q[k0:, 1])),
            math.hypot(q[k1, 3] - q[kr, 3], q[k1, 4] - q[kr, 4]))


@pytest.mark.parametrize("slope", [0.0, 6.0, 10.0])
def test_a_voltage_drive_stop_never_reverses_is_within_the_budget_and_holds(slope):
    """S13 on the DC-motor chair (its set-point is the no-load speed: downhill the chair rolls
    faster than it) with the small test design, which is not this chair's: a stop requested at
    speed, on a flat floor and down 6 and 10 degrees, never reverses (the true speed from the
    request on, the brake and the hold included, >= -5 mm/s), is at rest within
    v0/a_dec + 0.5 s and then moves <= 5 mm in a second, braked. Measured (flat / 6 / 10
    degrees): at rest 1.24 / 1.20 / 1.20 s (budget 1.54 / 1.53 / 1.52 s), lowest speed
    -2.0 / -3.3 / -1.2 mm/s, 0.0 / 0.1 / 0.3 mm in the second; before, the hold ramped from
    the filtered voltage set-point and the loop let the chair creep until the brake speed: at
    rest 2.20 / 2.02 / 2.40 s, and down 10 degrees it reversed to -0.19 m/s after the brake."""
    q, k0, chair = _downhill_stop(model=_voltage_model(), slope=slope)
    v0, t_rest, v_min, moved = _stop_figures(q, k0)
    print(f"\nslope {slope}: v0 {v0:.3f} m/s, at rest {t_rest:.2f} s, lowest {v_min:.4f} m/s, "
          f"{1e3 * moved:.1f} mm")
    assert v0 > 0.6, "the stop must come at speed"
    assert v_min >= -0.005, "the stop never reverses"
    assert t_rest <= v0 / DESIGN.limits.a_max + 0.5
    assert moved <= 5e-3 and chair._braked


@pytest.mark.parametrize("without", ["hold_from_the_wheel", "stop_end_v"])
def test_without_the_holds_start_or_the_brake_at_the_ramps_end_the_voltage_stop_fails(
        without, monkeypatch):
    """The checks above can fail: a hold that ramps down from the voltage drive's filtered
    set-point (below the wheel's speed downhill, and below zero) drives the chair backwards
    after the brake; a closed-loop stop that waits for ``stop_brake_v`` after its ramp lets
    the chair creep past the budget. Measured down 10 degrees: -0.070 m/s and 8.6 mm in the
    hold's second; at rest 2.40 s (budget 1.52 s)."""
    if without == "hold_from_the_wheel":
        monkeypatch.setattr(PhysicsChair, "_enter_hold", lambda self: None)
        q, k0, _ = _downhill_stop(model=_voltage_model(), slope=10.0)
        v0, t_rest, v_min, moved = _stop_figures(q, k0)
        print(f"\nlowest {v_min:.4f} m/s, {1e3 * moved:.1f} mm")
        assert v_min < -0.05
    else:
        q, k0, _ = _downhill_stop(model=_voltage_model(), slope=10.0,
                                  supervisor={"stop_end_v": 0.0})
        v0, t_rest, v_min, moved = _stop_figures(q, k0)
        print(f"\nat rest {t_rest:.2f} s")
        assert t_rest > v0 / DESIGN.limits.a_max + 0.5


PAPER_TEXT = Path(PAPER.source if Path(PAPER.source).is_file() else
                  Path(__file__).resolve().parents[2] / "runtime" / "data" / "paper.toml"
                  ).read_text()


def _plant_step_response(plant, u, seconds: float) -> np.ndarray:
    """(v, w) of the linear plant after each period of the held inputs ``u``."""
    from chairpilot.runtime.lti import c2d_zoh, mimo_tf_to_ss

    ss = c2d_zoh(mimo_tf_to_ss(plant.entries), TS)
    x, out = np.zeros(ss.A.shape[0]), []
    for _ in range(int(round(seconds / TS))):
        x = ss.A @ x + ss.B @ np.asarray(u, dtype=float)
        out.append(ss.C @ x + ss.D @ np.asarray(u, dtype=float))
    return np.array(out)


@pytest.mark.parametrize("plant_dynamics", [True, False])
def test_a_chair_built_on_its_plant_follows_the_plants_dynamics_and_coupling(plant_dynamics):
    """``plant_dynamics``: the strongly coupled chair's wheels follow its plant G(s) u, the
    speed input 2 gives through g12 included; the default drive (G(0) u through one lag per
    wheel) does not: on a step of input 2 it was up to 0.077 m/s and 0.159 rad/s off the
    plant (0.45 m/s and 1.5 rad/s at steady state); the plant's chair 0.001 m/s and
    0.015 rad/s."""
    from dataclasses import replace

    from chairpilot.runtime.physical import default_physical

    model = load_model(Path(__file__).resolve().parents[1] / "data" / "chairs"
                       / "strong_coupling.toml")
    physical = default_physical(model.geometry)
    physical = replace(physical, motors=replace(physical.motors, bandwidth=1.0 / 1.065))
    chair = PhysicsChair(physical=physical, plant=model.plant, geometry=model.geometry, ts=TS,
                         limits=model.limits, plant_dynamics=plant_dynamics)
    chair.configure()
    chair.activate()
    got = []
    _drive(chair, Command(0.0, 1.0, True), 3.0, every=lambda c: got.append(c.true_velocity))
    want = _plant_step_response(model.plant, (0.0, 1.0), 3.0)
    off = np.max(np.abs(np.array(got)[1:] - want[:-1]), axis=0)  # (got: after each read)
    print(f"\nplant_dynamics={plant_dynamics}: off the plant by {off[0]:.3f} m/s, "
          f"{off[1]:.3f} rad/s")
    assert bool(np.all(off < [0.03, 0.05])) is plant_dynamics, off


@pytest.mark.parametrize("ts", [0.01, 0.03])
def test_the_physics_keeps_the_loops_clock_on_a_period_no_whole_number_of_steps(ts):
    """Each period is a whole number of physics steps (the longest step within the default
    that divides it): at 0.004 s a 10 ms period was 2 steps, and the chair covered 0.64 m in
    1 s at a true 0.80 m/s (the loop's clock 25 % ahead of the physics); a 30 ms period 8
    steps, 0.84 m in 0.99 s (the physics 7 % ahead)."""
    chair = PhysicsChair.from_model(PAPER, ts=ts)
    chair.configure()
    chair.activate()
    command = _inputs(0.8, 0.0)
    t = _drive(chair, command, 6.0, ts=ts)
    p0, m0, t0 = chair.true_pose, chair.read(t, ts), t
    t = _drive(chair, command, 1.0, t, ts=ts)
    p1, m1 = chair.true_pose, chair.read(t, ts)
    v = chair.true_velocity[0]  # (at steady state: 6 lags of the set-point loop on)
    dist = math.hypot(p1[0] - p0[0], p1[1] - p0[1])
    counted = (m1.ticks_right - m0.ticks_right) * math.pi * PAPER.geometry.d_right \
        / PAPER.geometry.ticks_per_rev
    assert v == pytest.approx(0.8, abs=0.02)
    assert dist == pytest.approx(v * (t - t0), rel=0.005), (dist, v)
    assert counted == pytest.approx(dist, rel=0.03), (counted, dist)

