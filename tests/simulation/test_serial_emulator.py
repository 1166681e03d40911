"""The emulated motor controller's logic (ChairDevice), deterministic: no pty, times passed in."""

from __future__ import annotations

import math
import struct

import pytest

from chairpilot.simulation.emulators.serial import ChairDevice
from chairpilot.hw_io.errors import HardwareError
from chairpilot.hw_io.protocol import (FLAG, STATUS_BRAKE, STATUS_ENABLED, STATUS_WATCHDOG_TRIPPED, Brake,
                            DeviceInfo, Encoder, FrameParser, Hello, SetPoint, WatchdogConfig,
                            WatchdogQuery, WatchdogStatus, encode_body, encode_frame, stuff)

TS = 0.02


@pytest.fixture
def device(paper_model):
    dev = ChairDevice.from_model(paper_model, watchdog_ms=100)
    dev.start()
    return dev


class Host:
    """Talks to a device: sends messages, decodes what comes back."""

    def __init__(self, device):
        self.device, self.parser, self.seq = device, FrameParser(), 0

    def send(self, msg, now):
        self.seq += 1
        return [f.message for f in self.parser.feed(
            self.device.receive(encode_frame(msg, seq=self.seq), now=now))]

    def tick(self, now):
        return [f.message for f in self.parser.feed(self.device.tick(now=now))]


def test_hello_and_watchdog_read_back(device):
    h = Host(device)
    (info,) = h.send(Hello(), 0.0)
    assert isinstance(info, DeviceInfo) and info.frame_period_us == 20_000
    assert h.send(WatchdogConfig(80), 0.0) == [WatchdogStatus(80, False)]
    assert h.send(WatchdogQuery(), 0.0) == [WatchdogStatus(80, False)]


def test_disabled_watchdog_ignores_configuration(paper_model):
    dev = ChairDevice.from_model(paper_model, watchdog_ms=0)
    dev.start()
    assert Host(dev).send(WatchdogConfig(100), 0.0) == [WatchdogStatus(0, False)]


def test_motion_needs_a_neutral_set_point_first(device):
    """Power-up is latched (brakes on): an enabled set-point moves only after a neutral one."""
    h = Host(device)
    h.send(SetPoint(1.0, 0.0, enable=True), 0.0)
    assert not device.command.enable
    h.send(SetPoint(0.0, 0.0, enable=False), 0.0)
    h.send(SetPoint(1.0, 0.0, enable=True), 0.0)
    assert device.command.enable and device.command.u1 == 1.0


def drive(h, device, n, t0, msg=None):
    frames = []
    for k in range(n):
        now = t0 + k * TS
        if msg is not None:
            h.send(msg, now)
        frames += h.tick(now)
    return frames


def test_watchdog_only_motion_set_points_feed_it(device):
    """H5: with the drive enabled, Hello / queries / config do not feed the watchdog; it trips
    after watchdog_ms, brakes, reports the trip and stays latched until a neutral set-point."""
    h = Host(device)
    h.send(SetPoint(0.0, 0.0, enable=False), 0.0)
    fed = drive(h, device, 20, 0.0, SetPoint(1.0, 0.0, enable=True))
    assert all(f.status & STATUS_ENABLED for f in fed[1:])
    t = 20 * TS
    trips_at = None
    for k in range(20):  # only non-motion traffic from now on
        now = t + k * TS
        h.send(Hello(), now)
        h.send(WatchdogQuery(), now)
        (f,) = h.tick(now)
        if f.status & STATUS_WATCHDOG_TRIPPED and trips_at is None:
            trips_at = now
            assert f.status & STATUS_BRAKE and not f.status & STATUS_ENABLED
    last_feed = t - TS
    assert trips_at is not None and 0.1 < trips_at - last_feed <= 0.1 + TS + 1e-9
    assert device.watchdog_trips == 1
    h.send(SetPoint(1.0, 0.0, enable=True), t + 1.0)
    assert not device.command.enable  # latched
    h.send(SetPoint(0.0, 0.0, enable=False), t + 1.0)
    assert not device.tripped
    h.send(SetPoint(1.0, 0.0, enable=True), t + 1.0)
    assert device.command.enable


def test_brake_message_stops_and_latches(device):
    h = Host(device)
    h.send(SetPoint(0.0, 0.0, enable=False), 0.0)
    drive(h, device, 30, 0.0, SetPoint(1.0, 0.0, enable=True))
    h.send(Brake(2), 0.6)
    assert not device.command.enable
    h.send(SetPoint(1.0, 0.0, enable=True), 0.6)
    assert not device.command.enable
    frames = drive(h, device, 100, 0.6)
    assert device.chair.true_velocity == (0.0, 0.0)
    assert frames[-1].ticks_right == frames[-2].ticks_right


def test_bad_set_point_changes_nothing(device):
    """A set-point with a valid CRC but a NaN value is rejected, counted, and ignored."""
    h = Host(device)
    h.send(SetPoint(0.0, 0.0, enable=False), 0.0)
    h.send(SetPoint(0.4, 0.1, enable=True), 0.0)
    nan = bytes([FLAG]) + stuff(encode_body(SetPoint.TYPE, struct.pack("<ffB", math.nan, 0, 1),
                                            seq=77)) + bytes([FLAG])
    device.receive(nan, now=0.01)
    device.receive(encode_frame(SetPoint(0.9, 0.0, enable=True), seq=78)[:-3], now=0.01)
    assert device.command.u1 == pytest.approx(0.4) and device.command.enable
    assert device.stats.bad_payload == 1


def test_encoder_frames_count_time_and_ticks(device):
    h = Host(device)
    frames = drive(h, device, 5, 0.0)
    assert all(isinstance(f, Encoder) for f in frames)
    assert [f.device_time_us for f in frames] == [0, 20_000, 40_000, 60_000, 80_000]
    assert len({(f.ticks_right, f.ticks_left) for f in frames}) == 1  # braked, at rest
    assert device.frames_sent == 5


def test_device_parameters_are_checked(paper_model):
    with pytest.raises(HardwareError, match="watchdog-ms"):
        ChairDevice.from_model(paper_model, watchdog_ms=-5)
    with pytest.raises(HardwareError, match="watchdog-ms"):
        ChairDevice.from_model(paper_model, watchdog_ms=math.nan)


def test_late_tick_keeps_real_time_and_sends_one_frame(device):
    """Free-running: a tick 3.5 periods late advances the chair by every period that went by
    (its time never falls behind the wall clock) and sends ONE frame, stamped on the grid."""
    h = Host(device)
    h.send(SetPoint(0.0, 0.0, enable=False), 0.0)
    h.send(SetPoint(1.0, 0.0, enable=True), 0.0)
    frames = h.tick(0.0) + h.tick(TS)
    late = h.tick(5.5 * TS)  # periods 2..5 went by while the process was not scheduled
    assert len(late) == 1 and late[0].device_time_us == 100_000
    assert device.chair.t == pytest.approx(5 * TS) and device.skipped_periods == 3
    assert h.tick(6 * TS)[0].device_time_us == 120_000  # back on the grid, no catch-up burst
    assert frames[1].device_time_us == 20_000


def _lockstep_pair(paper_model):
    """(a lock-step device, its host, the in-process simulated chair at t = 0 beside it)."""
    from chairpilot.simulation.sim_chair import SimChair

    dev = ChairDevice.from_model(paper_model, lockstep=True)
    dev.start()
    ref = SimChair.from_model(paper_model)
    ref.configure()
    ref.activate()
    ref.read(0.0, TS)
    return dev, Host(dev), ref


def test_lockstep_advances_one_period_per_set_point(paper_model):
    """Lock-step: each SetPoint is applied for exactly one period and answered by the frame at
    its end -- the call sequence of the in-process simulated chair."""
    from chairpilot.hw_io.base import Command

    dev, h, ref = _lockstep_pair(paper_model)
    cmds = [SetPoint(0.0, 0.0, enable=False)] + [SetPoint(0.8, 0.1, enable=True)] * 20
    for k, sp in enumerate(cmds):
        (frame,) = h.send(sp, 123.0)  # wall time is irrelevant in lock-step
        ref.write(k * TS, TS, Command(sp.u1, sp.u2, sp.enable))
        m = ref.read((k + 1) * TS, TS)
        assert frame.device_time_us == (k + 1) * 20_000
        assert (frame.ticks_right, frame.ticks_left) == (m.ticks_right, m.ticks_left)
    assert dev.chair.true_pose == pytest.approx(ref.true_pose, abs=1e-6)  # float32 set-points
    assert dev.chair.true_pose[0] > 0.01
    assert h.send(Hello(), 124.0)[0].counter_bits == 32  # queries do not advance the chair
    assert dev.chair.t == pytest.approx(len(cmds) * TS)


def test_hold_to_streams_every_period_end_and_holds_the_command_between(paper_model):
    """Lock-step with a host that reads late (``hold_to``): the device holds its command up to
    the host's time with the frame of every period's end on the way, and the next SetPoint
    holds to the end of the period that time is in. The chair moves as one holding the same
    commands over the same spans; a time not later than the device's adds nothing."""
    from chairpilot.hw_io.base import Command

    dev, h, ref = _lockstep_pair(paper_model)
    go, turn = SetPoint(0.8, 0.0, enable=True), SetPoint(0.6, 0.3, enable=True)

    def ticks(m):
        return (m.ticks_right, m.ticks_left)

    def held(t):
        return [f.message for f in h.parser.feed(dev.hold_to(t))]
    h.send(SetPoint(0.0, 0.0, enable=False), 0.0)  # (motion only after a neutral one)
    ref.write(0.0, TS, Command(0.0, 0.0, False))
    ref.read(TS, TS)
    for k in range(1, 10):  # up to speed
        (frame,) = h.send(go, 0.0)
        ref.write(k * TS, TS, Command(go.u1, go.u2, True))
        assert ticks(frame) == ticks(ref.read((k + 1) * TS, TS))
    (late,) = held(11.8 * TS)  # one period's end on the way, then held to 11.8 T
    assert late.device_time_us == 220_000 and ticks(late) == ticks(ref.read(11 * TS, TS))
    ref.read(11.8 * TS, TS)
    assert dev.chair.t == pytest.approx(11.8 * TS) and held(11.8 * TS) == held(11 * TS) == []
    (answer,) = h.send(turn, 0.0)  # to the end of the period 11.8 T is in
    ref.write(11.8 * TS, TS, Command(turn.u1, turn.u2, True))
    assert answer.device_time_us == 240_000 and ticks(answer) == ticks(ref.read(12 * TS, TS))
    assert [f.device_time_us for f in held(14.5 * TS)] == [260_000, 280_000]
    ref.read(14.5 * TS, TS)
    assert dev.chair.true_pose == pytest.approx(ref.true_pose, abs=1e-6)
    assert dev.chair.true_pose[0] > 0.01 and dev.chair.true_pose[2] > 1e-4  # it moved, turning


def test_the_counter_faults_at_the_device_boundary_mind_the_wrap():
    """``reversed_encoder`` mirrors the right counter about its last value before the onset,
    across the counter's wrap (16 bits here) and without one for an ODrive's floats;
    ``encoder_jump`` adds its jump once and counts on from there."""
    from chairpilot.simulation.encoder_faults import EncoderFaults

    f = EncoderFaults([("reversed_encoder", 1.0)], counter_bits=16)
    assert f.apply(0.98, 65530, 5) == (65530, 5)
    assert f.apply(1.0, 3, 9) == (65521, 9)  # 9 ticks forward across the wrap: 9 back
    floats = EncoderFaults([("reversed_encoder", 1.0)], counter_bits=None)
    floats.apply(0.98, 1.5, 0.0)
    assert floats.apply(1.0, 2.25, 0.5) == (0.75, 0.5)
    jump = EncoderFaults([("encoder_jump", 1.0)], counter_bits=32, jump=1000)
    assert jump.apply(0.98, 10, 20) == (10, 20)
    assert jump.apply(1.0, 15, 25) == (1015, 25) and jump.apply(1.02, 16, 26) == (1016, 26)
