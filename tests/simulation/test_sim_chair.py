"""The simulated chair: exact drive dynamics, true vs nominal geometry, encoders, brakes."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from chairpilot.hw_io.base import Backend, Command
from chairpilot.hw_io.errors import HardwareError
from chairpilot.simulation.plant import SampledPlant, plant_init, plant_step
from chairpilot.simulation.sim_chair import SimChair
from chairpilot.simulation.family import PlantFamily
from chairpilot.runtime.lti import mimo_tf_to_ss
from chairpilot.runtime.model import Geometry, load_model
from chairpilot.runtime.odometry import odometry_init, odometry_step, tick_delta

M = load_model()
TS = M.ts
PAPER_TRUE = Geometry(0.349734, 0.350266, 0.528661)  # the paper's calibrated geometry (3.7)


def _drive(chair, u, seconds, *, t0=0.0, enable=True):
    """Read/write at TS for ``seconds`` with constant inputs; returns the frames."""
    frames = []
    n = int(round(seconds / TS))
    for k in range(n):
        t = t0 + k * TS
        frames.append(chair.read(t, TS))
        chair.write(t, TS, Command(u[0], u[1], enable))
    frames.append(chair.read(t0 + n * TS, TS))
    return frames


def test_is_a_backend():
    chair = SimChair.from_model(M)
    assert isinstance(chair, Backend)


def test_velocity_matches_the_exact_sampled_plant():
    chair = SimChair.from_model(M)
    p = SampledPlant.from_plant(M.plant, TS, u_max=M.limits.u_max)
    x = plant_init(p)
    rng = np.random.default_rng(1)
    with chair:
        chair.read(0.0, TS)
        for k in range(200):
            u = rng.uniform(-1.0, 1.0, 2)
            chair.write(k * TS, TS, Command(u[0], u[1], True))
            chair.read((k + 1) * TS, TS)
            y, x = plant_step(p, x, u)
            y_next = (p.C @ x)
            if k > 0:  # the first period is spent releasing the brakes
                assert chair.true_velocity == pytest.approx(tuple(y_next), abs=1e-12)
            else:
                x = plant_init(p)


def test_steady_state_is_the_dc_gain_and_inputs_saturate():
    chair = SimChair.from_model(M)
    with chair:
        _drive(chair, (0.5, 0.2), 8.0)
        g = M.plant
        v = g.g11.dcgain() * 0.5 + g.g12.dcgain() * 0.2
        w = g.g21.dcgain() * 0.5 + g.g22.dcgain() * 0.2
        assert chair.true_velocity == pytest.approx((v, w), rel=1e-4)
        _drive(chair, (5.0, 0.0), 8.0, t0=8.0)  # saturates at u_max = 1.5
        assert chair.true_velocity[0] == pytest.approx(g.g11.dcgain() * 1.5, rel=1e-4)


def _fine_reference(u, seconds, h=1e-4):
    """Independent integration: continuous state space + unicycle, tiny RK4 steps."""
    ss = mimo_tf_to_ss(M.plant.entries)
    A, B, C = ss.A, ss.B, ss.C
    x = np.zeros(A.shape[0])
    pose = np.zeros(3)
    ub = np.asarray(u, float)

    def f(state):
        xx, q = state[:-3], state[-3:]
        y = C @ xx
        return np.concatenate([A @ xx + B @ ub, [y[0] * math.cos(q[2]), y[0] * math.sin(q[2]),
                                                  y[1]]])
    s = np.concatenate([x, pose])
    for _ in range(int(round(seconds / h))):
        k1 = f(s)
        k2 = f(s + 0.5 * h * k1)
        k3 = f(s + 0.5 * h * k2)
        k4 = f(s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return s[-3:]


def test_true_pose_matches_a_fine_independent_integration():
    chair = SimChair.from_model(M, watchdog_s=100.0)  # one command held for 4 s
    with chair:
        chair.read(0.0, TS)
        chair._brake_vel = None  # start released so the comparison starts at t = 0
        chair.write(0.0, TS, Command(0.6, 0.5, True))
        chair.read(4.0, TS)
    ref = _fine_reference((0.6, 0.5), 4.0)
    # exact ZOH + arc per period vs RK4: only the arc's constant-curvature step differs
    assert np.hypot(*(np.array(chair.true_pose[:2]) - ref[:2])) < 2e-4
    assert chair.true_pose[2] == pytest.approx(ref[2], abs=1e-5)


def test_ticks_follow_the_true_geometry_and_odometry_with_it_reproduces_the_pose():
    chair = SimChair.from_model(M, geometry=PAPER_TRUE)
    with chair:
        frames = _drive(chair, (0.5, 0.3), 20.0)
    good, nominal = odometry_init(), odometry_init()
    for f in frames:
        good, _, _ = odometry_step(PAPER_TRUE, good, f.ticks_right, f.ticks_left, TS)
        nominal, _, _ = odometry_step(M.geometry, nominal, f.ticks_right, f.ticks_left, TS)
    x, y, th = chair.true_pose
    # quantisation only: 1 tick = pi * 0.35 / 4096 = 0.27 mm of rim
    assert math.hypot(good.x - x, good.y - y) < 0.01
    assert good.theta == pytest.approx(th, abs=2e-3)
    # the nominal geometry (3.6) misreads the same ticks: b 4 % too large -> heading too small
    assert abs(nominal.theta - th) > 0.03 * abs(th)


def test_ticks_are_quantised_floor_of_wheel_angle():
    chair = SimChair.from_model(M)
    with chair:
        frames = _drive(chair, (0.3, 0.0), 2.0)
    phi_r, phi_l = chair.wheel_angles
    g = M.geometry
    assert frames[-1].ticks_right == math.floor(phi_r * g.ticks_per_rev / (2 * math.pi))
    assert frames[-1].ticks_left == math.floor(phi_l * g.ticks_per_rev / (2 * math.pi))
    assert all(isinstance(f.ticks_right, int) for f in frames)
    assert [f.seq for f in frames] == list(range(1, len(frames) + 1))


@pytest.mark.parametrize("bits, direction", [(16, 1.0), (16, -1.0), (32, 1.0), (32, -1.0)])
def test_counters_wrap_in_both_directions(bits, direction):
    g = replace(M.geometry, counter_bits=bits)
    start = (1 << bits) - 300 if direction > 0 else 300
    chair = SimChair.from_model(M, geometry=g, initial_ticks=(start, start))
    with chair:
        frames = _drive(chair, (direction * 1.0, 0.0), 3.0)
    raw = [f.ticks_right for f in frames]
    assert all(0 <= r < (1 << bits) for r in raw)
    assert any(abs(b - a) > (1 << (bits - 1)) for a, b in zip(raw, raw[1:])), "no wrap seen"
    total = sum(tick_delta(b, a, bits) for a, b in zip(raw, raw[1:]))
    expect = math.floor(chair.wheel_angles[0] * g.ticks_per_rev / (2 * math.pi))
    assert total == expect


def test_disable_brakes_at_the_physical_limit_without_a_jump():
    chair = SimChair.from_model(M)
    with chair:
        _drive(chair, (1.0, 0.0), 6.0)
        v0 = chair.true_velocity[0]
        speeds = []
        for k in range(150):
            t = 6.0 + k * TS
            chair.write(t, TS, Command(1.0, 0.0, False))
            chair.read(t + TS, TS)
            speeds.append(chair.true_velocity[0])
    dv = np.diff([v0] + speeds)
    assert np.all(dv <= 1e-12), "braking never speeds up"
    assert np.min(dv) >= -chair.brake_decel * TS - 1e-9, "no jump to rest"
    t_stop = TS * (np.argmax(np.array(speeds) < 1e-9) + 1)
    assert t_stop == pytest.approx(v0 / chair.brake_decel, abs=TS)
    assert speeds[-1] == 0.0 and chair.braking


def test_command_watchdog_brakes_a_silent_link():
    chair = SimChair.from_model(M)
    with chair:
        _drive(chair, (1.0, 0.0), 4.0)
        v0 = chair.true_velocity[0]
        chair.read(4.0 + 4 * TS, TS)  # 4 T without a command: still driving
        assert not chair.braking and chair.watchdog_trips == 0
        chair.read(4.0 + 8 * TS, TS)  # beyond 5 T: the watchdog tripped
        assert chair.braking and chair.watchdog_trips == 1
        assert chair.true_velocity[0] < v0


def test_non_finite_command_is_rejected_counted_and_brakes():
    chair = SimChair.from_model(M)
    with chair:
        _drive(chair, (1.0, 0.0), 3.0)
        chair.write(3.0, TS, Command(float("nan"), 0.0, True))
        chair.read(3.0 + TS, TS)
    assert chair.rejected_commands == 1 and chair.braking


def test_brakes_release_only_at_rest():
    chair = SimChair.from_model(M)
    with chair:
        _drive(chair, (1.0, 0.0), 4.0)
        chair.write(4.0, TS, Command(0.0, 0.0, False))
        chair.read(4.0 + TS, TS)
        _drive(chair, (1.0, 0.0), 0.2, t0=4.0 + TS)  # re-enabled while still rolling
        assert chair.braking
        _drive(chair, (1.0, 0.0), 3.0, t0=4.3)
        assert not chair.braking and chair.true_velocity[0] > 0.5


def test_exit_deactivates_and_brakes():
    chair = SimChair.from_model(M)
    with chair:
        _drive(chair, (1.0, 0.0), 3.0)
    assert not chair.active and chair.braking
    chair.write(10.0, TS, Command(1.0, 0.0, True))  # not active: ignored, still braked
    chair.read(10.0 + TS, TS)
    assert chair.braking


def test_noise_and_slip_are_seeded():
    def ticks(seed):
        chair = SimChair.from_model(M, seed=seed, encoder_noise_ticks=2.0, slip=0.02)
        with chair:
            return [(f.ticks_right, f.ticks_left) for f in _drive(chair, (0.5, 0.1), 2.0)]
    clean = SimChair.from_model(M)
    with clean:
        ref = [(f.ticks_right, f.ticks_left) for f in _drive(clean, (0.5, 0.1), 2.0)]
    assert ticks(3) == ticks(3)
    assert ticks(3) != ticks(4)
    assert ticks(3) != ref


def test_family_members():
    nominal = SimChair.from_model(M)
    zero = SimChair.from_model(M, family=np.zeros(PlantFamily(M.plant, M.uncertainty).n_params))
    sample = SimChair.from_model(M, family="sample", seed=5)
    for ch in (nominal, zero, sample):
        with ch:
            _drive(ch, (0.5, 0.0), 6.0)
    assert zero.true_velocity == pytest.approx(nominal.true_velocity, abs=1e-9)
    assert abs(sample.true_velocity[0] - nominal.true_velocity[0]) > 1e-3


def test_stuck_right_wheel_pivots_about_it():
    chair = SimChair.from_model(M)
    with chair:
        _drive(chair, (0.5, 0.0), 3.0)
        r0 = chair.read(3.0, TS).ticks_right
        chair.stick_wheel("right")
        frames = _drive(chair, (0.5, 0.0), 3.0, t0=3.0)
    assert all(f.ticks_right == r0 for f in frames)
    # left wheel forward, right blocked: the chair turns right (clockwise)
    assert chair.true_velocity[1] < 0
    with pytest.raises(HardwareError, match="right or left"):
        chair.stick_wheel("middle")


def test_bad_parameters_and_order_are_refused():
    with pytest.raises(HardwareError, match="slip must be a non-negative"):
        SimChair.from_model(M, slip=-1.0)
    with pytest.raises(HardwareError, match="family must be None"):
        SimChair.from_model(M, family="corner")
    chair = SimChair.from_model(M)
    with pytest.raises(HardwareError, match="before configure"):
        chair.read(0.0, TS)
    with pytest.raises(HardwareError, match="must be finite"):
        with chair:
            chair.read(float("nan"), TS)


@pytest.mark.parametrize("seed", [-1, 1.5, "3", True])
def test_a_seed_that_is_not_a_non_negative_integer_is_one_clear_error(seed):
    with pytest.raises(HardwareError, match=f"seed must be a non-negative integer, got {seed!r}"):
        SimChair.from_model(M, seed=seed)
    assert SimChair.from_model(M, seed=np.int64(3)).seed == 3


def test_the_chair_starts_at_its_pose_heading_anywhere():
    """Placed at (10, 10) heading +y, the chair drives along +y from there: the same motion as
    from the origin heading +x, rotated; the encoders do not depend on the pose."""
    a = SimChair.from_model(M)
    b = SimChair.from_model(M, pose=(10.0, 10.0, math.pi / 2))
    assert b.initial_pose == (10.0, 10.0, math.pi / 2)
    with a, b:
        fa = _drive(a, (1.0, 0.3), 2.0)
        fb = _drive(b, (1.0, 0.3), 2.0)
    xa, ya, tha = a.true_pose
    xb, yb, thb = b.true_pose
    assert (xb, yb) == pytest.approx((10.0 - ya, 10.0 + xa), abs=1e-12)
    assert thb - tha == pytest.approx(math.pi / 2, abs=1e-12)
    assert [f.ticks_right for f in fa] == [f.ticks_right for f in fb]
    with pytest.raises(HardwareError, match="pose must be three finite numbers"):
        SimChair.from_model(M, pose=(0.0, float("nan"), 0.0))
    with pytest.raises(HardwareError, match="pose must be three finite numbers"):
        SimChair.from_model(M, pose=(0.0, 0.0))
