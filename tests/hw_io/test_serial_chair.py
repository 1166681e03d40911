"""SerialChair over a real pseudo-terminal, the emulator serving in a thread (H2, H4, H5).

Each test runs a second or less of real time. What is not about real time (motion, noise on
the line) runs in lock-step: the emulator advances one period per set-point and the backend
keeps its time on the emulator's lock-step clock, so a loaded machine changes nothing.
"""

from __future__ import annotations

import os
import random
import sys
import time

import pytest

pytest.importorskip("serial")

from chairpilot.hw_io.base import Command  # noqa: E402
from chairpilot.simulation.emulators.serial import Emulator  # noqa: E402
from chairpilot.hw_io.errors import HardwareError  # noqa: E402
from chairpilot.hw_io.protocol import STATUS_WATCHDOG_TRIPPED, Hello, encode_frame  # noqa: E402
from chairpilot.hw_io.serial_chair import SerialChair, SerialState  # noqa: E402
from chairpilot.runtime.clock import SimClock  # noqa: E402

TS = 0.02


@pytest.fixture
def emulator(paper_model):
    emu = Emulator.from_model(paper_model).start()
    yield emu
    emu.stop()
    assert emu.error is None


@pytest.fixture
def chair(emulator):
    c = SerialChair(emulator.path, ts=TS)
    c.configure()
    yield c
    c.close()


@pytest.fixture
def stepped(paper_model):
    """(emulator, chair, clock): a lock-step emulator and a configured chair on its clock."""
    emu = Emulator.from_model(paper_model, lockstep=True).start()
    clock = SimClock(TS)
    c = SerialChair(emu.path, ts=TS, clock=emu.device_time(clock))
    try:
        c.configure()
        yield emu, c, clock
    finally:
        c.close()
        emu.stop()
    assert emu.error is None


def step(chair, clock, command, n):
    """Read and write ``n`` periods on the simulated clock; return the measurements."""
    out = []
    for _ in range(n):
        out.append(chair.read(clock.now(), TS))
        chair.write(clock.now(), TS, command)
        clock.wait_next()
    return out


def run(chair, command, n, *, t0=0.0):
    """Read and write ``n`` periods in real time; return the measurements."""
    out = []
    nxt = time.monotonic()
    for k in range(n):
        out.append(chair.read(t0 + k * TS, TS))
        chair.write(t0 + k * TS, TS, command)
        nxt += TS
        time.sleep(max(0.0, nxt - time.monotonic()))
    return out


def test_configure_reads_device_info_and_watchdog(chair):
    assert chair.state is SerialState.INACTIVE
    assert chair.device_info.counter_bits == 32 and chair.device_info.ticks_per_rev == 4096
    assert chair.device_info.frame_period_us == 20_000
    assert 2 * TS * 1000 <= chair.watchdog_ms <= 5 * TS * 1000


def test_motion_over_the_pty(stepped):
    emulator, chair, clock = stepped
    chair.activate()
    clock.start()
    ms = step(chair, clock, Command(1.0, 0.0, True), 40)
    valid = [m for m in ms if m.valid]
    assert len(valid) == 40  # lock-step: every period's frame, whatever the load
    assert valid[-1].ticks_right > valid[0].ticks_right
    assert emulator.device.chair.true_pose[0] > 0.05
    assert [m.seq for m in valid] == sorted({m.seq for m in valid})  # strictly increasing


def test_noise_on_the_pty_every_later_frame_decodes(stepped):
    """H2: bursts of garbage (flags and escapes included) in both directions; afterwards every
    frame still decodes: no sequence gap on the host, every set-point reaches the device."""
    emulator, chair, clock = stepped
    chair.activate()
    clock.start()
    run = lambda chair, command, n: step(chair, clock, command, n)  # noqa: E731
    run(chair, Command(0.5, 0.0, True), 10)
    rng = random.Random(4)
    bursts = 8
    before = chair.stats.encoder_frames
    other = os.open(emulator.path, os.O_WRONLY | os.O_NOCTTY)  # a second writer on the line
    try:
        for k in range(bursts):
            garbage = bytes(rng.randrange(256) for _ in range(rng.randint(1, 60)))
            garbage += bytes([0x7D, 0x7E, 0x55])[: k % 4]
            emulator.inject(garbage)
            os.write(other, garbage)
            run(chair, Command(0.5, 0.0, True), 5)
        sent_before = emulator.device.setpoints
        ms = run(chair, Command(0.7, 0.1, True), 15)
    finally:
        os.close(other)
    s = chair.stats
    assert s.lost_frames == 0  # no frame after any burst was lost
    assert s.bad_frames >= bursts  # each burst was seen and rejected
    assert s.encoder_frames - before >= 0.8 * (bursts * 5 + 15)
    assert ms[-1].valid
    dev = emulator.device
    assert dev.stats.bad_frames >= bursts
    assert dev.setpoints - sent_before >= 14  # the set-points after the noise all decoded
    assert dev.last_setpoint.u1 == pytest.approx(0.7) and dev.last_setpoint.enable


def test_disconnect_mid_run_no_crash_no_hang(chair, emulator):
    """H4: the device goes away while moving: reads turn invalid at once and return quickly,
    writes and deactivate do not raise, activate and configure fail with the port named."""
    chair.activate()
    run(chair, Command(1.0, 0.0, True), 15)
    emulator.stop()
    durations, valid = [], []
    for k in range(10):
        t = time.monotonic()
        m = chair.read(k * TS, TS)
        durations.append(time.monotonic() - t)
        valid.append(m.valid)
        chair.write(k * TS, TS, Command(1.0, 0.0, True))
    assert valid[1:] == [False] * 9 and not any(valid[2:])
    assert not valid[0] or chair.state is SerialState.DISCONNECTED
    assert max(durations) < 5 * TS  # bounded by the read time-out (T/2), never a hang
    assert chair.state is SerialState.DISCONNECTED
    assert "read failed" in chair.disconnect_reason or "write failed" in chair.disconnect_reason
    chair.deactivate()
    with pytest.raises(HardwareError, match="disconnected"):
        chair.activate()
    with pytest.raises(HardwareError, match=emulator.path):
        chair.configure()
    assert chair.state is SerialState.DISCONNECTED
    assert chair.stats.disconnects == 1


def test_reconnect_lands_in_inactive(paper_model, tmp_path):
    """H4/S6: after the device comes back, configure() reconnects into INACTIVE: commands are
    sent as the neutral set-point until an explicit activate()."""
    link = tmp_path / "chair-tty"
    first = Emulator.from_model(paper_model, link=link).start()
    chair = SerialChair(str(link), ts=TS)
    try:
        chair.configure()
        chair.activate()
        run(chair, Command(1.0, 0.0, True), 5)
        first.stop()
        run(chair, Command(1.0, 0.0, True), 3)
        assert chair.state is SerialState.DISCONNECTED
        with Emulator.from_model(paper_model, link=link) as second:
            chair.configure()
            assert chair.state is SerialState.INACTIVE
            run(chair, Command(1.0, 0.0, True), 10)
            assert second.device.last_setpoint.enable is False
            assert second.device.chair.true_pose[0] == 0.0
            chair.activate()
            run(chair, Command(1.0, 0.0, True), 10)
            assert second.device.last_setpoint.enable is True
    finally:
        chair.close()
        first.stop()


@pytest.mark.parametrize("watchdog_ms, match", [(0, "disabled"), (300, "more than the allowed")])
def test_watchdog_disabled_or_too_long_is_refused(paper_model, watchdog_ms, match):
    """H5: a device whose watchdog reads back 0 (disabled) or > 5T cannot be started."""
    with Emulator.from_model(paper_model, watchdog_ms=watchdog_ms, watchdog_fixed=True) as emu:
        chair = SerialChair(emu.path, ts=TS)
        with pytest.raises(HardwareError, match=match) as err:
            chair.configure()
        assert emu.path in str(err.value) and "H5" in str(err.value)
        assert chair.state is SerialState.UNCONFIGURED and not chair.connected
        with pytest.raises(HardwareError):
            chair.activate()
        assert not emu.device.command.enable


def test_host_watchdog_bounds_are_checked():
    with pytest.raises(HardwareError, match="H5"):
        SerialChair("/dev/null", ts=TS, watchdog_max_s=6 * TS)
    with pytest.raises(HardwareError, match="read_timeout_s"):
        SerialChair("/dev/null", ts=TS, read_timeout_s=2 * TS)


def test_device_watchdog_trips_when_set_points_stop(chair, emulator):
    """The device brakes by itself when the host stops sending set-points (a stalled loop), and
    stays latched: enabled set-points alone do not restart it."""
    chair.activate()
    run(chair, Command(1.0, 0.0, True), 20)
    assert emulator.device.command.enable
    t = time.monotonic()
    while time.monotonic() - t < 0.25:  # reads only: the watchdog is not fed
        chair.read(0.0, TS)
    assert emulator.device.tripped and emulator.device.watchdog_trips == 1
    assert chair.device_status & STATUS_WATCHDOG_TRIPPED
    run(chair, Command(1.0, 0.0, True), 5)
    assert not emulator.device.command.enable  # latched until a neutral set-point


def test_non_finite_command_becomes_the_neutral_set_point(chair, emulator):
    chair.activate()
    run(chair, Command(float("nan"), 0.0, True), 3)
    assert chair.stats.refused_commands == 3
    assert emulator.device.last_setpoint.enable is False


def test_missing_port_and_missing_pyserial(tmp_path, monkeypatch):
    missing = str(tmp_path / "ttyNOPE")
    with pytest.raises(HardwareError, match="ttyNOPE"):
        SerialChair(missing, ts=TS).configure()
    monkeypatch.setitem(sys.modules, "serial", None)
    with pytest.raises(HardwareError, match="pyserial is not installed") as err:
        SerialChair(missing, ts=TS).configure()
    assert missing in str(err.value)


def test_silent_device_times_out_with_a_clear_error():
    master, slave = os.openpty()
    try:
        path = os.ttyname(slave)
        chair = SerialChair(path, ts=TS, handshake_timeout_s=0.2)
        t = time.monotonic()
        with pytest.raises(HardwareError, match="no device info"):
            chair.configure()
        assert time.monotonic() - t < 2.0
        # the hello was sent (and resent) on the line
        assert encode_frame(Hello(), seq=0) in os.read(master, 4096)
        assert chair.state is SerialState.UNCONFIGURED
    finally:
        os.close(master)
        os.close(slave)


def test_read_returns_the_newest_of_a_burst_then_invalid(paper_model):
    """Frames that arrived during the whole previous period are all decoded and the newest is
    returned (none counted lost); the next read, with nothing new, waits at most the read
    time-out and is invalid."""
    from chairpilot.simulation.emulators.serial import ChairDevice
    from chairpilot.simulation.sim_chair import SimChair

    master, slave = os.openpty()
    try:
        dev = ChairDevice(SimChair.from_model(paper_model), ts=TS)
        dev.start()
        chair = SerialChair(os.ttyname(slave), ts=TS)
        chair._serial = _pty_serial(os.ttyname(slave))  # connected, INACTIVE, no handshake
        chair.state = SerialState.INACTIVE
        os.write(master, dev.tick(now=0.0) + dev.tick(now=TS) + dev.tick(now=2 * TS))
        time.sleep(0.01)
        m = chair.read(0.0, TS)
        assert m.valid and m.t == pytest.approx(2 * TS) and m.seq == 2
        assert chair.stats.encoder_frames == 3 and chair.stats.lost_frames == 0
        t = time.monotonic()
        assert not chair.read(TS, TS).valid
        assert time.monotonic() - t < 0.5 * TS + 0.05  # bounded by read_timeout_s = T/2
    finally:
        os.close(master)
        os.close(slave)


def _pty_serial(path):
    import serial

    return serial.Serial(path, timeout=0)


def test_device_trip_makes_reads_invalid_while_active(chair, emulator):
    """A device that braked by itself (watchdog trip) reports it in its frames: while ACTIVE
    they are not used to drive on (the loop sees missing data and stops), and are counted."""
    chair.activate()
    run(chair, Command(1.0, 0.0, True), 10)
    t = time.monotonic()
    while time.monotonic() - t < 0.25:  # the host stalls: no set-points
        chair.read(0.0, TS)
    assert emulator.device.tripped
    ms = run(chair, Command(1.0, 0.0, True), 5)
    assert not any(m.valid for m in ms[1:])
    assert chair.stats.device_trips >= 4
    # the first trip is kept for the run's one-line report: when, and which flag
    assert chair.trip_t is not None and chair.trip_status & STATUS_WATCHDOG_TRIPPED


def test_encoder_mismatch_is_refused_at_start_up(emulator):
    chair = SerialChair(emulator.path, ts=TS, ticks_per_rev=2048, handshake_timeout_s=0.5)
    with pytest.raises(HardwareError, match="ticks_per_rev = 4096, but the odometry geometry "
                       "expects 2048") as err:
        chair.configure()
    assert emulator.path in str(err.value)
    assert chair.state is SerialState.UNCONFIGURED and not chair.connected
    with pytest.raises(HardwareError, match="counter_bits = 32"):
        SerialChair(emulator.path, ts=TS, counter_bits=16).configure()


@pytest.mark.parametrize("device_ts, refused", [(0.04, True), (0.021, True), (0.02, False),
                                                (0.01, False)])
def test_a_device_streaming_slower_than_the_loop_is_refused(paper_model, device_ts, refused):
    """H7: the DeviceInfo's frame period is checked against the design's period T: a device
    streaming slower than T would leave the loop without measurements; faster is fine (the
    backend returns the newest frame of each period)."""
    from chairpilot.simulation.emulators.serial import ChairDevice
    from chairpilot.simulation.sim_chair import SimChair

    dev = ChairDevice(SimChair.from_model(paper_model), ts=device_ts)
    with Emulator(dev) as emu:
        chair = SerialChair(emu.path, ts=TS, handshake_timeout_s=0.5)
        try:
            if refused:
                with pytest.raises(HardwareError, match=f"streams an encoder frame every "
                                   f"{1000 * device_ts:g} ms, but the design's period is 20 ms"
                                   ) as err:
                    chair.configure()
                assert emu.path in str(err.value) and "H7" in str(err.value)
                assert chair.state is SerialState.UNCONFIGURED and not chair.connected
                assert not dev.command.enable
            else:
                chair.configure()
                assert chair.device_info.frame_period_us == round(device_ts * 1e6)
        finally:
            chair.close()


def test_the_line_speed_is_configurable():
    chair = SerialChair("/dev/null", ts=TS, baudrate=57600)
    assert chair.baudrate == 57600
    for bad in (0, -9600, 9600.0):
        with pytest.raises(HardwareError, match="baudrate must be a positive integer"):
            SerialChair("/dev/null", ts=TS, baudrate=bad)
