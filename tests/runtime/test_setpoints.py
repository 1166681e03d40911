"""S12: set-points within the chair (chairpilot.runtime.setpoints and the loop's last guard)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from chairpilot.runtime.artefact import load_design
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.loop import loop_init, loop_step, make_loop_config
from chairpilot.runtime.setpoints import SetpointMap, clamp_setpoints, plant_setpoint_map, rim_speeds
from chairpilot.runtime.trajectory import square_trajectory

DESIGN = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" / "design_minimal.json")


def test_the_plant_map_is_where_the_simulated_chair_settles():
    from chairpilot.hw_io.base import Command
    from chairpilot.simulation.sim_chair import SimChair

    m = plant_setpoint_map(DESIGN.plant, DESIGN.geometry, DESIGN.limits)
    chair = SimChair(plant=DESIGN.plant, geometry=DESIGN.geometry, ts=DESIGN.ts,
                     limits=DESIGN.limits)
    u = (0.4, 0.1)
    with chair:
        for k in range(1500):  # 30 s: settled
            chair.read(DESIGN.ts * k, DESIGN.ts)
            chair.write(DESIGN.ts * k, DESIGN.ts, Command(*u, True))
    v, w = chair.true_velocity
    b = DESIGN.geometry.wheelbase
    right, left = rim_speeds(m, *u)
    assert right == pytest.approx(v + 0.5 * b * w, rel=1e-3)
    assert left == pytest.approx(v - 0.5 * b * w, rel=1e-3)
    assert m.limit_mps == DESIGN.limits.wheel_speed_max


@pytest.mark.parametrize("u1,u2", [(3.0, 0.0), (2.0, 1.5), (-2.5, 0.4), (0.1, -4.0)])
def test_a_command_beyond_the_limit_is_scaled_as_a_whole(u1, u2):
    m = SetpointMap(rim=((0.9, 0.4), (0.9, -0.4)), limit_mps=1.6, source="test")
    c1, c2, clamped = clamp_setpoints(m, u1, u2)
    assert clamped
    r, left = rim_speeds(m, c1, c2)
    assert max(abs(r), abs(left)) == pytest.approx(1.6)
    assert c1 * u2 == pytest.approx(c2 * u1)  # same direction: the curvature is kept
    assert clamp_setpoints(m, 0.1 * c1, 0.1 * c2) == (0.1 * c1, 0.1 * c2, False)


@pytest.mark.parametrize("rim,limit", [(((1.0, math.nan), (1.0, 1.0)), 1.0),
                                       (((1.0, 1.0), (1.0, 1.0)), 0.0),
                                       (((1.0, 1.0), (1.0, 1.0)), math.inf)])
def test_a_bad_map_is_refused(rim, limit):
    with pytest.raises(ChairpilotError, match="set-point map"):
        SetpointMap(rim=rim, limit_mps=limit, source="x")


def _running(cfg, n=200):
    """Arm and track for n periods on frames of a chair at rest."""
    from chairpilot.hw_io.base import Measurement

    s = loop_init(cfg)
    out = []
    for k in range(n):
        req = "configure" if k == 0 else "activate" if k == 1 else "arm" if k < 40 else None
        cmd, s, rec = loop_step(cfg, s, Measurement(0.02 * k, 0, 0, k), 0.02 * k, request=req)
        out.append((cmd, rec))
    return s, out


def test_the_loop_clamps_every_command_and_flags_it():
    traj = square_trajectory(side=4.0, corner_radius=1.0, limits=DESIGN.limits,
                             wheelbase=DESIGN.geometry.wheelbase)
    tight = SetpointMap(rim=((1.0, 1.0), (1.0, -1.0)), limit_mps=0.05, source="test")
    cfg = make_loop_config(DESIGN, traj, controller="pid", setpoints=tight)
    _, out = _running(cfg)
    moving = [(c, r) for c, r in out if c.enable and (c.u1 or c.u2)]
    assert moving, "the chair was never commanded"
    for c, _ in moving:
        right, left = rim_speeds(tight, c.u1, c.u2)
        assert max(abs(right), abs(left)) <= 0.05 + 1e-12
    assert any(r.setpoint_clamped for _, r in moving)
    free = make_loop_config(DESIGN, traj, controller="pid", setpoints=None)
    _, out2 = _running(free)
    assert max(abs(c.u1) for c, _ in out2) > 0.05  # without the clamp the command is larger
    assert not any(r.setpoint_clamped for _, r in out2)


def test_a_disarmed_device_gets_zero_with_the_brakes_on():
    from chairpilot.hw_io.base import Measurement

    traj = square_trajectory(side=4.0, corner_radius=1.0, limits=DESIGN.limits,
                             wheelbase=DESIGN.geometry.wheelbase)
    cfg = make_loop_config(DESIGN, traj, controller="pid")
    s, out = _running(cfg, n=50)
    assert out[-1][0].enable and abs(out[-1][0].u1) > 0
    for k in range(50, 70):
        cmd, s, rec = loop_step(cfg, s, Measurement(0.02 * k, 0, 0, k), 0.02 * k,
                                disarmed=True)
        assert (cmd.u1, cmd.u2, cmd.enable) == (0.0, 0.0, False)
        assert (rec.u1, rec.u2, rec.enable) == (0.0, 0.0, False)
    assert np.isfinite(rec.v_c)
