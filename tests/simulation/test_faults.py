"""Fault injection: parsing NAME@SECONDS and what each fault does to the backend."""

from __future__ import annotations

import math

import pytest

from chairpilot.hw_io.base import Command
from chairpilot.hw_io.errors import HardwareError
from chairpilot.simulation.faults import (FAULT_NAMES, JUMP_FACTOR, Fault, FaultSpecError, FaultyBackend,
                          overrun_delay_fn, parse_fault, parse_faults)
from chairpilot.simulation.sim_chair import SimChair
from chairpilot.runtime.clock import SimClock
from chairpilot.runtime.errors import ChairpilotError
from chairpilot.runtime.model import load_model

M = load_model()
TS = M.ts


@pytest.mark.parametrize("name", FAULT_NAMES)
def test_parse_every_name(name):
    assert parse_fault(f"{name}@12.5") == Fault(name, 12.5)


@pytest.mark.parametrize("spec, pattern", [
    ("encoder_dropout", "expected NAME@SECONDS"),
    ("brake_fail@3", "unknown name 'brake_fail'"),
    ("encoder_nan@soon", "time 'soon' is not a number"),
    ("encoder_nan@-1", "time must be a finite number >= 0"),
    ("overrun@inf", "time must be a finite number >= 0"),
    ("overrun@nan", "time must be a finite number >= 0"),
])
def test_bad_specs_give_one_line_errors(spec, pattern):
    with pytest.raises(FaultSpecError, match=pattern) as info:
        parse_fault(spec)
    assert "\n" not in str(info.value) and spec in str(info.value)
    assert isinstance(info.value, ChairpilotError)  # the CLI reports it as one line, exit 2


def test_parse_faults_sorts_by_onset():
    fs = parse_faults(["disconnect@9", "encoder_nan@2"])
    assert [f.name for f in fs] == ["encoder_nan", "disconnect"]


def _rig(*faults):
    chair = SimChair.from_model(M)
    fb = FaultyBackend(chair, faults, ts=TS)
    fb.configure()
    fb.activate()
    return chair, fb


def _cycle(fb, t0, seconds, u=(1.0, 0.0)):
    frames = []
    for k in range(int(round(seconds / TS))):
        t = t0 + k * TS
        frames.append(fb.read(t, TS))
        fb.write(t, TS, Command(u[0], u[1], True))
    return frames


def test_no_fault_before_the_onset_and_attributes_are_forwarded():
    chair, fb = _rig("encoder_dropout@1.0")
    frames = _cycle(fb, 0.0, 0.98)
    assert all(f.valid for f in frames)
    assert fb.true_pose == chair.true_pose and fb.geometry is chair.geometry
    assert fb.fault_time_s == 1.0 and fb.injected == {}


def test_encoder_dropout_repeats_the_last_frame_as_invalid():
    chair, fb = _rig("encoder_dropout@1.0")
    before = _cycle(fb, 0.0, 1.0)
    after = _cycle(fb, 1.0, 1.0)
    assert not any(f.valid for f in after)
    assert all((f.ticks_right, f.seq) == (before[-1].ticks_right, before[-1].seq) for f in after)
    assert chair.true_pose[0] > 0.1  # the chair itself kept moving
    assert fb.injected == {"encoder_dropout": 1.0}


def test_encoder_nan_gives_non_finite_values():
    _, fb = _rig("encoder_nan@0.5")
    after = _cycle(fb, 0.0, 1.0)[25:]
    assert all(math.isnan(f.ticks_right) and math.isinf(f.ticks_left) and f.valid for f in after)


def test_encoder_jump_is_beyond_the_physical_maximum_per_period():
    chair, fb = _rig("encoder_jump@1.0")
    frames = _cycle(fb, 0.0, 2.0)
    g, lim = chair.geometry, chair.limits
    per_period = lim.wheel_speed_max / (math.pi * g.d_right) * g.ticks_per_rev * TS
    steps = [b.ticks_right - a.ticks_right for a, b in zip(frames, frames[1:])]
    jump = steps[49]  # the frame at t = 1.0 s
    assert jump >= JUMP_FACTOR * per_period
    assert all(abs(s) <= per_period for i, s in enumerate(steps) if i != 49)
    assert frames[-1].ticks_left == chair.read(2.0 - TS, TS).ticks_left  # left untouched


def test_stuck_wheel_freezes_the_right_wheel_physically():
    chair, fb = _rig("stuck_wheel@1.0")
    frames = _cycle(fb, 0.0, 2.0)
    right = [f.ticks_right for f in frames[51:]]
    assert len(set(right)) == 1
    assert chair.true_velocity[1] < 0  # pivoting about the right wheel


def test_stuck_wheel_on_a_backend_without_physics_freezes_the_counter():
    class Plain:
        def __init__(self):
            self.chair = SimChair.from_model(M)
            self.configure, self.activate = self.chair.configure, self.chair.activate
            self.deactivate, self.write = self.chair.deactivate, self.chair.write

        def read(self, t, dt):
            return self.chair.read(t, dt)
    fb = FaultyBackend(Plain(), ["stuck_wheel@0.5"], ts=TS)
    fb.configure()
    fb.activate()
    frames = _cycle(fb, 0.0, 1.5)
    assert len({f.ticks_right for f in frames[26:]}) == 1
    assert len({f.ticks_left for f in frames[26:]}) > 10
    assert fb.jump_ticks == 1 << 20  # no geometry to derive the jump from


def test_reversed_encoder_counts_the_right_wheel_backwards_from_the_onset():
    chair, fb = _rig("reversed_encoder@1.0")
    frames = _cycle(fb, 0.0, 2.0)
    span = 1 << M.geometry.counter_bits

    def signed(d):  # a counter difference across the wrap
        d %= span
        return d - span if d >= span // 2 else d
    steps_r = [signed(b.ticks_right - a.ticks_right) for a, b in zip(frames, frames[1:])]
    steps_l = [signed(b.ticks_left - a.ticks_left) for a, b in zip(frames, frames[1:])]
    assert all(s > 0 for s in steps_r[10:49]) and all(s > 0 for s in steps_l[10:])
    assert all(s < 0 for s in steps_r[49:])  # from the frame at t = 1.0 s on
    # mirrored about the last frame before the onset: the wheel really turned forward
    truth = chair.read(2.0 - TS, TS).ticks_right
    assert frames[-1].ticks_right == (2 * frames[49].ticks_right - truth) % span
    assert chair.wheel_angles[0] > 0 and fb.injected == {"reversed_encoder": 1.0}


def test_reversed_encoder_wraps_with_the_counter_width():
    from dataclasses import replace

    g = replace(M.geometry, counter_bits=16)
    chair = SimChair(plant=M.plant, geometry=g, ts=TS, limits=M.limits, initial_ticks=(3, 3))
    fb = FaultyBackend(chair, ["reversed_encoder@0.1"], ts=TS)
    fb.configure()
    fb.activate()
    frames = _cycle(fb, 0.0, 1.0)
    assert all(0 <= f.ticks_right < 1 << 16 for f in frames)
    assert frames[-1].ticks_right > 1 << 15  # counted down through zero and wrapped


def test_disconnect_raises_like_a_closed_port_and_the_watchdog_brakes():
    chair, fb = _rig("disconnect@1.0")
    _cycle(fb, 0.0, 1.0)
    v0 = chair.true_velocity[0]
    for k in range(20):
        t = 1.0 + k * TS
        with pytest.raises(HardwareError, match="disconnected"):
            fb.read(t, TS)
        with pytest.raises(HardwareError, match="disconnected"):
            fb.write(t, TS, Command(1.0, 0.0, True))
    assert chair.braking and chair.true_velocity[0] < v0
    fb.deactivate()  # never raises


def test_overrun_delays_the_simulated_clock():
    fn = overrun_delay_fn(parse_faults(["overrun@0.1"]), TS)
    clock = SimClock(TS, delay_fn=fn)
    ticks = [clock.start()] + [clock.wait_next() for _ in range(20)]
    cycles = [t.cycle for t in ticks[1:]]
    assert cycles[:5] == pytest.approx([TS] * 5)
    assert all(c > 1.5 * TS for c in cycles[6:])
    assert overrun_delay_fn(parse_faults(["encoder_nan@1"]), TS) is None
    _, fb = _rig("overrun@1.0")
    assert fb.delay_fn(3, 0.5) == 0.0 and fb.delay_fn(60, 1.2) == pytest.approx(1.8 * TS)
