"""The ODrive backend (chairpilot.hw_io.odrive) against the ODrive emulator on python-can's virtual bus.

Every refusal (H5, H7) and stop condition (H4) of both firmware generations, the order of the
frames the vendor's firmware needs (velocity mode before set-points, zero set-points before
IDLE), the bus shut down on every exit path, and a closed-loop square through the runtime loop
(lock-step, simulated clock) that meets the in-process simulation's result.
"""

from __future__ import annotations

import math
import struct
import time
import uuid
import warnings

import numpy as np
import pytest

can = pytest.importorskip("can")

from chairpilot.hw_io.base import Backend, Command  # noqa: E402
from chairpilot.hw_io.errors import HardwareError  # noqa: E402
from chairpilot.hw_io.odrive import OdriveChair, OdriveNotice, OdriveSettings, OdriveState  # noqa: E402
from chairpilot.simulation.emulators.odrive import OdriveEmulator  # noqa: E402
from chairpilot.runtime.errors import ChairpilotError, ModelError  # noqa: E402
from chairpilot.runtime.clock import SimClock  # noqa: E402

TS = 0.02
WD = {"0.5": 0x800, "0.6": 0x01000000}  # WATCHDOG_TIMER_EXPIRED (vendor tables)
DRV_FAULT_06, MOTOR_FAILED_05 = 0x20, 0x40
SET_AXIS_STATE, SET_CONTROLLER_MODE, SET_INPUT_VEL, CLEAR_ERRORS = 0x07, 0x0B, 0x0D, 0x18


def _section(fw: str = "0.6", **over) -> dict:
    sec = {"interface": "virtual", "channel": "unused", "right_node": 0, "left_node": 1,
           "right_direction": 1, "left_direction": -1, "firmware": fw, "vel_per_u": 1.0,
           "watchdog_timeout": 0.1}
    sec.update(over)
    return {k: v for k, v in sec.items() if v is not None}


class SpyBus:
    """A virtual bus that counts shutdown() and can fail its sends after ``fail_after``."""

    def __init__(self, channel: str, fail_after: int | None = None):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.shutdowns = 0
        self.sends = 0
        self.fail_after = fail_after

    def send(self, msg, timeout=None):
        self.sends += 1
        if self.fail_after is not None and self.sends > self.fail_after:
            raise can.CanOperationError("adapter unplugged")
        self.bus.send(msg, timeout)

    def recv(self, timeout=None):
        return self.bus.recv(timeout)

    def shutdown(self):
        self.shutdowns += 1
        self.bus.shutdown()


@pytest.fixture
def rig(paper_model):
    """make(fw, emulator kwargs, section overrides, chair kwargs) -> (emulator, chair, spy)."""
    started: list = []

    def make(fw="0.6", emu=None, sec=None, spy=True, lockstep=False, **chair_kw):
        ch = "odrive-" + uuid.uuid4().hex
        m = paper_model
        emu_kw = {"watchdog_timeout": 1.0, **(emu or {})}  # the declared 0.1 s is not verified:
        # a real 0.1 s device watchdog would trip whenever this loaded machine stalls the test
        e = OdriveEmulator(ch, ts=m.ts, plant=m.plant, geometry=m.geometry, limits=m.limits,
                           firmware=fw, lockstep=lockstep, **emu_kw)
        e.start()
        if lockstep:  # the chair on the emulator's lock-step clock: load-independent
            chair_kw["clock"] = e.device_time(SimClock(m.ts))
        started.append(e)
        settings = OdriveSettings.from_section(_section(fw, channel=ch, **(sec or {})),
                                               source="chair.toml")
        bus = SpyBus(ch) if spy else None
        chair_kw.setdefault("handshake_timeout_s", 1.0)
        chair_kw.setdefault("stop_timeout_s", 0.3)
        chair = OdriveChair(settings, ts=m.ts, ticks_per_rev=m.geometry.ticks_per_rev,
                            counter_bits=m.geometry.counter_bits, bus=bus, **chair_kw)
        started.append(chair)
        return e, chair, bus

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OdriveNotice)
        yield make
    for obj in reversed(started):
        (obj.close if isinstance(obj, OdriveChair) else obj.stop)()
    assert all(obj.error is None for obj in started if isinstance(obj, OdriveEmulator))


def _drive(chair, u1, u2, seconds, t0=0.0):
    """Read/write for ``seconds``, one period each on the chair's clock (real time on the
    wall clock); the measurements."""
    out = []
    t = t0
    for _ in range(int(round(seconds / TS))):
        start = chair.clock.now()
        out.append(chair.read(t, TS))
        chair.write(t, TS, Command(u1, u2, True))
        chair.clock.sleep(start + TS - chair.clock.now())
        t += TS
    return out


def _eventually(predicate, timeout_s: float = 2.0) -> bool:
    """True once ``predicate()`` is (the emulator handles what the chair sent last, without
    an answer the chair waits for, in its own thread)."""
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def _frames(emu, node, cmd):
    return [(i, d) for i, (n, c, d) in enumerate(list(emu.received)) if n == node and c == cmd]


# ---------------------------------------------------------------------------- settings


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_settings_from_a_section(fw):
    s = OdriveSettings.from_section(_section(fw, gear_ratio=10, channel="can0",
                                             interface="socketcan"), source="chair.toml")
    assert (s.interface, s.channel, s.bitrate, s.gear_ratio, s.firmware) == (
        "socketcan", "can0", 250000, 10.0, fw)
    assert (s.right_node, s.left_node, s.right_direction, s.left_direction) == (0, 1, 1, -1)
    assert s.watchdog_timeout == 0.1 and s.heartbeat_timeout == 0.35
    assert not s.can_read_watchdog
    s6 = OdriveSettings.from_section(_section("0.6", watchdog_timeout=None, watchdog_endpoint=417,
                                              enable_watchdog_endpoint=416), source="x")
    assert s6.can_read_watchdog and s6.watchdog_timeout is None


@pytest.mark.parametrize("key,value,why", [
    ("interface", "", "non-empty string"), ("interface", 3, "non-empty string"),
    ("channel", None, "is missing"), ("bitrate", 0, "integer"), ("bitrate", 250000.0, "integer"),
    ("bitrate", True, "integer"), ("right_node", 64, "0..63"), ("left_node", -1, "0..63"),
    ("left_node", 0, "differ from right_node"), ("right_node", "0", "integer"),
    ("gear_ratio", 0, "positive"), ("gear_ratio", math.nan, "finite"),
    ("gear_ratio", "10", "number"), ("right_direction", 0, "+1 or -1"),
    ("left_direction", True, "+1 or -1"), ("left_direction", 2, "+1 or -1"),
    ("firmware", 0.6, '"0.5" or "0.6"'), ("firmware", "0.4", '"0.5" or "0.6"'),
    ("vel_per_u", -1.0, "positive"), ("vel_per_u", math.inf, "finite"),
    ("watchdog_timeout", 0, "disabled watchdog"), ("watchdog_timeout", -0.1, "disabled"),
    ("heartbeat_timeout", 2.0, "at most 1"), ("heartbeat_timeout", 0, "positive"),
])
def test_every_bad_value_is_refused_naming_source_key_and_value(key, value, why):
    sec = _section("0.6", **{key: value}) if value is not None else {
        k: v for k, v in _section("0.6").items() if k != key}
    with pytest.raises(ModelError) as exc:
        OdriveSettings.from_section(sec, source="chair.toml")
    msg = str(exc.value)
    assert msg.startswith("chair.toml: [backend.odrive] ") and key in msg and why in msg, msg
    if value is not None:
        assert repr(value) in msg
    assert "\n" not in msg


@pytest.mark.parametrize("over,why", [
    ({"brake": 1}, "unknown key 'brake'"),
    ({"firmware": "0.5", "watchdog_timeout": None}, "watchdog_timeout is missing"),
    ({"watchdog_timeout": None}, "watchdog_timeout is missing"),
    ({"firmware": "0.5", "watchdog_endpoint": 3, "enable_watchdog_endpoint": 4},
     "only on firmware 0.6"),
    ({"watchdog_endpoint": 3}, "must be given together"),
    ({"watchdog_endpoint": 70000, "enable_watchdog_endpoint": 4}, "1..65535"),
])
def test_section_level_refusals(over, why):
    with pytest.raises(ModelError, match="chair.toml") as exc:
        OdriveSettings.from_section(_section(**over), source="chair.toml")
    assert why in str(exc.value)
    with pytest.raises(ModelError, match="must be a table"):
        OdriveSettings.from_section([1, 2], source="chair.toml")  # type: ignore[arg-type]


# ---------------------------------------------------------------------------- driving


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_drives_both_wheels_in_velocity_mode_and_stops_before_idle(rig, fw):
    emu, chair, spy = rig(fw, lockstep=True)
    assert isinstance(chair, Backend)
    assert emu.axis_state("right") == (1, 0, 3)  # booted IDLE, in POSITION_CONTROL
    with pytest.warns(OdriveNotice, match="cannot be read back.*not verified"):
        chair.configure()
    assert chair.state is OdriveState.INACTIVE and not chair.watchdog_verified
    assert "not verified" in chair.note and chair.watchdog_ms == pytest.approx(100.0)
    assert chair.watchdog_s == 0.1 and chair.stream_period_s == pytest.approx(0.01, rel=0.3)
    chair.activate()
    assert emu.axis_state("right") == (8, 0, 2) and emu.axis_state("left") == (8, 0, 2)
    ms = _drive(chair, 0.3, 0.0, 0.6)
    assert sum(m.valid for m in ms) >= 0.5 * len(ms)
    v = [m for m in ms if m.valid]
    assert v[-1].ticks_right > v[0].ticks_right and v[-1].ticks_left > v[0].ticks_left
    assert emu.chair.true_velocity[0] > 0.1  # forward: the mirrored left motor turns backwards
    assert emu.axes[1].pos < 0 < emu.axes[0].pos
    chair.deactivate()
    assert _eventually(lambda: emu.axis_state("right")[0] == 1
                       and emu.axis_state("left")[0] == 1)
    for node in (0, 1):
        modes = _frames(emu, node, SET_CONTROLLER_MODE)
        states = _frames(emu, node, SET_AXIS_STATE)
        vels = _frames(emu, node, SET_INPUT_VEL)
        closed = [i for i, d in states if struct.unpack_from("<I", d)[0] == 8]
        moving = [i for i, d in vels if struct.unpack_from("<f", d)[0] != 0.0]
        assert struct.unpack("<ii", modes[0][1]) == (2, 1)  # VELOCITY_CONTROL, PASSTHROUGH
        assert modes[0][0] < closed[0] < moving[0]
        idle = [i for i, d in states if struct.unpack_from("<I", d)[0] == 1]
        last_vel_before_idle = [d for i, d in vels if i < idle[-1]][-1]
        assert struct.unpack_from("<f", last_vel_before_idle)[0] == 0.0
        assert idle[-1] > moving[-1]
    chair.close()
    assert spy.shutdowns == 1 and not chair.connected


def test_gear_ratio_directions_and_counter_wrap(rig):
    emu, chair, _ = rig("0.6", emu={"gear_ratio": 4.0, "initial_turns": (63.99, -64.01)},
                        sec={"gear_ratio": 4.0}, lockstep=True)
    chair.counter_bits = 16  # wheel 16 turns x 4096 ticks = 65536: right at the 16-bit wrap
    chair.configure()
    chair.activate()
    m = chair.read(0.0, TS)
    assert m.valid
    assert m.ticks_right == math.floor(63.99 / 4.0 * 4096) % 65536
    assert m.ticks_left == math.floor(64.01 / 4.0 * 4096) % 65536
    ms = [x for x in _drive(chair, 0.4, 0.0, 0.4) if x.valid]
    d_r = (ms[-1].ticks_right - m.ticks_right + 32768) % 65536 - 32768
    d_l = (ms[-1].ticks_left - m.ticks_left + 32768) % 65536 - 32768
    assert d_r > 0 and d_l > 0  # forward on both wheels, across the wrap
    wheel_turns = (emu.axes[0].pos - 63.99) / 4.0
    assert d_r == pytest.approx(wheel_turns * 4096, abs=60)


def test_a_frame_is_timed_by_its_estimates_not_by_the_read(rig):
    """Reads 1.8 T apart take estimates one and two periods apart in turn: each frame's time
    is when its estimates came (the bus's stamps), so the loop measures the wheels over that.
    Stamped with the read's time, a chair at constant speed measured 0.55 and 1.1 times it."""
    emu, chair, _ = rig("0.6", lockstep=True)
    chair.configure()
    chair.activate()
    t0 = emu._t
    frames = [chair.read(0.0, TS)]
    for k in (1, 2, 3):
        chair.write(0.0, TS, Command(0.3, 0.0, True))  # held to the end of its period
        emu.hold_to(t0 + 1.8 * TS * k)  # the host reads 1.8 T after it read before
        frames.append(chair.read(1.8 * TS * k, 1.8 * TS))
    assert all(m.valid for m in frames)
    gaps = np.diff([m.t for m in frames]) / TS
    assert gaps == pytest.approx([1.0, 2.0, 2.0], abs=1e-3), gaps

def test_non_finite_commands_send_zero_set_points(rig):
    emu, chair, _ = rig("0.6")
    chair.configure()
    chair.write(0.0, TS, Command(1.0, 0.0, True))  # INACTIVE: zero set-points
    chair.activate()
    chair.write(0.0, TS, Command(math.nan, 0.0, True))
    chair.write(0.0, TS, Command(0.5, 0.0, False))  # disabled: zero
    time.sleep(0.03)
    vels = [struct.unpack_from("<f", d)[0] for _, d in _frames(emu, 0, SET_INPUT_VEL)]
    assert vels and all(v == 0.0 for v in vels)
    assert chair.stats.refused_commands == 1


# ---------------------------------------------------------------------------- refusals (H7)


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_a_watchdog_error_left_from_before_is_cleared_once(rig, fw):
    emu, chair, _ = rig(fw, emu={"leftover_errors": {"right": WD[fw], "left": WD[fw]}})
    chair.configure()
    assert chair.stats.clear_errors == 2
    for node in (0, 1):
        clears = _frames(emu, node, CLEAR_ERRORS)
        assert len(clears) == 1 and clears[0][1] == (b"" if fw == "0.5" else b"\x00")
    chair.activate()
    assert emu.axis_state("left") == (8, 0, 2)


def test_a_watchdog_error_that_does_not_clear_is_refused(rig):
    emu, chair, spy = rig("0.5", emu={"persistent_errors": {"left": WD["0.5"]}},
                          handshake_timeout_s=0.4)
    with pytest.raises(HardwareError, match=r"left axis \(node 1\) still reports error "
                                            r"WATCHDOG_TIMER_EXPIRED \(0x00000800\) after "
                                            "Clear_Errors"):
        chair.configure()
    assert len(_frames(emu, 1, CLEAR_ERRORS)) == 1 and spy.shutdowns == 1  # cleared once only


@pytest.mark.parametrize("fw,errors,name", [
    ("0.6", {"left": DRV_FAULT_06}, "DRV_FAULT"),
    ("0.5", {"right": MOTOR_FAILED_05}, "MOTOR_FAILED"),
    ("0.6", {"right": 0x800}, "DC_BUS_OVER_REGEN_CURRENT"),  # 0.5's watchdog code, on 0.6
    ("0.5", {"left": 0x01000000}, "BIT24"),  # 0.6's watchdog code, on 0.5
    ("0.6", {"right": WD["0.6"] | DRV_FAULT_06}, "DRV_FAULT|WATCHDOG_TIMER_EXPIRED"),
])
def test_any_other_axis_error_refuses_and_shuts_the_bus(rig, fw, errors, name):
    emu, chair, spy = rig(fw, emu={"leftover_errors": errors})
    with pytest.raises(HardwareError) as exc:
        chair.configure()
    side = next(iter(errors))
    node = 0 if side == "right" else 1
    msg = str(exc.value)
    assert f"{side} axis (node {node}) reports error {name}" in msg and "\n" not in msg, msg
    assert chair.stats.clear_errors == 0 and not _frames(emu, node, CLEAR_ERRORS)
    assert spy.shutdowns == 1 and chair.state is OdriveState.UNCONFIGURED
    assert emu.axis_state(side)[0] == 1  # never armed


@pytest.mark.parametrize("emu_kw,why", [
    ({"boot_state": 3}, "busy in state FULL_CALIBRATION_SEQUENCE"),
    ({"encoder_period": 0.05}, r"every [4-9]\d ms, but the design's period is 20 ms"),
])
def test_not_ready_axes_are_refused(rig, emu_kw, why):
    _, chair, spy = rig("0.6", emu=emu_kw)
    with pytest.raises(HardwareError, match=why):
        chair.configure()
    assert spy.shutdowns == 1


def test_a_silent_axis_is_refused_naming_it(rig):
    emu, chair, spy = rig("0.5", handshake_timeout_s=0.3)
    emu.silence_heartbeat("left")
    with pytest.raises(HardwareError, match=r"no heartbeat from the left axis \(node 1\) "
                                            r"within 0.3 s .* 250000 bit/s"):
        chair.configure()
    assert spy.shutdowns == 1


def test_an_unknown_interface_is_one_line():
    s = OdriveSettings.from_section(_section(interface="no-such-interface"), source="x.toml")
    chair = OdriveChair(s, ts=TS, ticks_per_rev=4096, counter_bits=32)
    with pytest.raises(ChairpilotError, match="cannot open CAN bus no-such-interface unused"):
        chair.configure()


# ---------------------------------------------------------------------------- watchdog (H5)


@pytest.mark.parametrize("declared,why", [(0.2, "more than the allowed 0.1 s"),
                                          (0.03, "shorter than two periods")])
def test_a_declared_watchdog_out_of_range_is_refused(rig, declared, why):
    _, chair, spy = rig("0.5", sec={"watchdog_timeout": declared})
    with pytest.raises(HardwareError, match=why):
        chair.configure()
    assert spy.shutdowns == 1


EP = {"watchdog_endpoint": 417, "enable_watchdog_endpoint": 416, "watchdog_timeout": None}


def test_06_reads_the_watchdog_back_over_sdo(rig):
    _, chair, _ = rig("0.6", emu={"watchdog_timeout": 0.08, "watchdog_endpoint": 417,
                                  "enable_watchdog_endpoint": 416}, sec=EP)
    with warnings.catch_warnings():
        warnings.simplefilter("error", OdriveNotice)  # no "not verified" notice
        chair.configure()
    assert chair.watchdog_verified and chair.watchdog_s == pytest.approx(0.08, rel=1e-6)
    assert chair.notices == []


@pytest.mark.parametrize("emu_kw,sec,why", [
    ({"watchdog_enabled": False}, {}, "watchdog disabled"),
    ({"watchdog_timeout": 0.0}, {}, "disabled"),
    ({"watchdog_timeout": 0.5}, {}, "more than the allowed 0.1 s"),
    ({"watchdog_timeout": 0.08}, {"watchdog_timeout": 0.1}, "declares watchdog_timeout = 0.1"),
    ({"watchdog_endpoint": 999}, {}, "no SDO answer .* endpoint 416|no SDO answer .* 417"),
])
def test_06_watchdog_read_back_refusals(rig, emu_kw, sec, why):
    kw = {"watchdog_timeout": 0.08, "watchdog_endpoint": 417, "enable_watchdog_endpoint": 416}
    kw.update(emu_kw)
    if emu_kw.get("watchdog_endpoint") == 999:
        kw["enable_watchdog_endpoint"] = 998
    _, chair, spy = rig("0.6", emu=kw, sec={**EP, **sec}, handshake_timeout_s=0.3)
    with pytest.raises(HardwareError, match=why):
        chair.configure()
    assert spy.shutdowns == 1


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_emulator_watchdog_feeding_differs_by_generation(paper_model, fw):
    """0.5: any frame to the axis feeds its watchdog; 0.6: only set-points do."""
    m = paper_model
    ch = "odrive-" + uuid.uuid4().hex
    with OdriveEmulator(ch, ts=m.ts, plant=m.plant, geometry=m.geometry, limits=m.limits,
                        firmware=fw, watchdog_timeout=0.3) as emu:  # 0.3 s: a loaded machine
        bus = can.Bus(interface="virtual", channel=ch)
        try:
            def send(cmd, data):
                bus.send(can.Message(arbitration_id=cmd, data=data, is_extended_id=False))

            send(SET_CONTROLLER_MODE, struct.pack("<ii", 2, 1))
            send(SET_AXIS_STATE, struct.pack("<I4x", 8))
            for _ in range(40):  # 0.8 s of mode frames, no set-point
                send(SET_CONTROLLER_MODE, struct.pack("<ii", 2, 1))
                time.sleep(0.02)
            state, error, _ = emu.axis_state("right")
        finally:
            bus.shutdown()
    if fw == "0.5":
        assert (state, error) == (8, 0)
    else:
        assert (state, error) == (1, WD["0.6"]) and emu.watchdog_trips == 1


# ---------------------------------------------------------------------------- stops (H4)


@pytest.mark.parametrize("fw,code,name", [("0.6", DRV_FAULT_06, "DRV_FAULT"),
                                          ("0.5", MOTOR_FAILED_05, "MOTOR_FAILED")])
def test_an_axis_error_while_driving_stops_naming_axis_and_code(rig, fw, code, name):
    emu, chair, _ = rig(fw)
    chair.configure()
    chair.activate()
    _drive(chair, 0.5, 0.0, 0.3)
    emu.inject_error("left", code)
    seen, mark, t = [], None, 0.3
    for k in range(15):
        m = chair.read(t, TS)
        seen.append((m.valid, chair.fault is not None))
        if chair.fault is not None and mark is None:
            mark = len(emu.received)
        chair.write(t, TS, Command(0.5 + 0.05 * k, 0.0, True))  # asks for more and more
        time.sleep(TS)
        t += TS
    assert chair.fault is not None and "left axis (node 1) reports error " + name in chair.fault
    assert chair.fault_code == code and "\n" not in chair.fault
    assert chair.stats.device_trips == 1 and chair.trip_t is not None
    first = next(i for i, (_, f) in enumerate(seen) if f)
    assert first <= 5 and not any(valid for valid, f in seen if f)
    # S12: every set-point after the axis error is zero (a drive keeps its input_vel)
    time.sleep(0.05)
    assert chair.disarmed
    sent = [abs(struct.unpack_from("<f", d)[0]) for i, d in _frames(emu, 0, SET_INPUT_VEL)
            if i > mark]
    assert len(sent) >= 5 and all(v == 0.0 for v in sent)
    chair.deactivate()
    with pytest.raises(HardwareError, match="configure"):  # no re-arm past a fault (S6)
        chair.activate()


def test_a_05_motor_error_flag_alone_stops(rig):
    emu, chair, _ = rig("0.5")
    chair.configure()
    chair.activate()
    _drive(chair, 0.2, 0.0, 0.1)
    emu.inject_error("right", 0, motor_flag=True)
    _drive(chair, 0.2, 0.0, 0.1, t0=0.1)
    assert chair.fault is not None
    assert "right axis (node 0) reports the motor error flag set" in chair.fault


def test_a_missing_heartbeat_while_driving_stops(rig):
    emu, chair, _ = rig("0.6")
    chair.configure()
    chair.activate()
    _drive(chair, 0.2, 0.0, 0.2)
    emu.silence_heartbeat("right")
    ms = _drive(chair, 0.2, 0.0, 0.6, t0=0.2)
    assert chair.fault is not None and "no heartbeat from the right axis (node 0)" in chair.fault
    assert not ms[-1].valid and chair.fault_code == 0


def test_a_silent_device_stops_and_cannot_be_reactivated(rig):
    emu, chair, _ = rig("0.5")
    chair.configure()
    chair.activate()
    _drive(chair, 0.2, 0.0, 0.2)
    emu.silence()  # unplugged: nothing arrives any more
    ms = _drive(chair, 0.2, 0.0, 0.3, t0=0.2)
    assert not any(m.valid for m in ms[2:])
    assert chair.fault is not None and "no encoder estimates from the right axis" in chair.fault
    with pytest.raises(HardwareError, match="configure"):
        chair.activate()


def test_the_device_watchdog_trips_when_the_host_stalls(rig):
    emu, chair, _ = rig("0.6", emu={"watchdog_timeout": 0.1})
    chair.configure()
    chair.activate()
    _drive(chair, 0.2, 0.0, 0.1)
    time.sleep(0.25)  # the host stalls: no set-points for more than the watchdog (0.1 s)
    chair.read(0.4, TS)
    assert emu.watchdog_trips >= 1
    assert chair.fault is not None and "WATCHDOG_TIMER_EXPIRED (0x01000000)" in chair.fault


def test_a_lost_bus_stops_without_raising(rig):
    emu, chair, spy = rig("0.6")
    chair.configure()
    chair.activate()
    spy.fail_after = spy.sends + 10
    ms = _drive(chair, 0.2, 0.0, 0.3)
    assert chair.state is OdriveState.DISCONNECTED and not ms[-1].valid
    assert "CAN bus lost (send failed: adapter unplugged)" in chair.fault
    assert spy.shutdowns == 1
    assert chair.stats.disconnects == 1 and chair.disconnect_t is not None
    assert chair.trip_t is None and chair.fault_reason == chair.fault
    chair.deactivate()  # never raises
    with pytest.raises(HardwareError, match="bus lost"):
        chair.activate()


# ---------------------------------------------------------------------------- exit paths


def test_the_bus_is_shut_down_on_every_exit_path(rig):
    _, chair, spy = rig("0.6")
    with pytest.raises(RuntimeError, match="boom"):
        with chair:
            raise RuntimeError("boom")
    assert spy.shutdowns == 1 and chair.state is OdriveState.UNCONFIGURED
    emu2, chair2, spy2 = rig("0.6")
    chair2.configure()
    emu2.inject_error("right", DRV_FAULT_06)  # activation refused
    time.sleep(0.02)
    with pytest.raises(HardwareError, match="right axis .*DRV_FAULT"):
        with chair2:
            pass
    assert spy2.shutdowns == 1
    _, chair3, spy3 = rig("0.6", emu={"boot_state": 7})
    with pytest.raises(HardwareError, match="ENCODER_OFFSET_CALIBRATION"):
        with chair3:
            pass
    assert spy3.shutdowns >= 1 and not chair3.connected


# ---------------------------------------------------------------------------- closed loop


@pytest.mark.parametrize("side", [10.0, 3.0, "door"])
def test_closed_loop_square_on_the_emulator_meets_the_simulation(side):
    """The runtime loop on a simulated clock through CAN to the lock-stepped emulator: the same
    call sequence as ``chairpilot simulate`` over the in-process simulated chair, so the true
    path agrees with the simulation's (differences: float32 set-points and Pos_Estimate, a gear
    ratio and an encoder offset in between). Measured apart: the 10 m square (the ``square``
    task) rms 0.2 mm, max 0.3 mm, final 2.1-2.8 mm; a 3 m square (tighter corners) rms 0.2 mm,
    max 1.1 mm, final 1.0 mm. The target is 1 cm of max cross-track."""
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.loop import make_loop_config, run_loop
    from chairpilot.runtime.metrics import evaluate
    from chairpilot.runtime.trajectory import check_start_pose, door_trajectory, square_trajectory
    from chairpilot.simulation.harness import sim_chair_for, simulate_run

    design = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" /
                         "design_minimal.json")
    if side == "door":  # the door task: the clearance must agree too
        traj = door_trajectory(limits=design.limits, wheelbase=design.geometry.wheelbase)
    else:
        traj = square_trajectory(side=side, corner_radius=min(1.0, side / 4),
                                 limits=design.limits, wheelbase=design.geometry.wheelbase)
    sim = simulate_run(design, traj, controller="pid").metrics
    pose = check_start_pose(traj, None)
    ref = sim_chair_for(design)
    ch = "odrive-" + uuid.uuid4().hex
    g = design.geometry
    with OdriveEmulator(ch, ts=design.ts, plant=ref.plant, geometry=ref.geometry,
                        limits=ref.limits, firmware="0.6", gear_ratio=2.0, lockstep=True,
                        pose=pose, initial_turns=(3.3, -7.1)) as emu:
        s = OdriveSettings.from_section(_section("0.6", channel=ch, gear_ratio=2.0),
                                        source="chair.toml")
        clock = SimClock(design.ts)
        chair = OdriveChair(s, ts=design.ts, ticks_per_rev=g.ticks_per_rev,
                            counter_bits=g.counter_bits, read_timeout_s=design.ts,
                            clock=emu.device_time(clock))
        cfg = make_loop_config(design, traj, controller="pid", geometry=g, start_pose=pose)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", OdriveNotice)
            try:
                res = run_loop(chair, cfg, clock=clock, keep_records=False)
            finally:
                chair.close()
        q = np.array(emu.truth)
    assert res.events.completed and res.events.fault_detected_s is None
    assert chair.fault is None and chair.stats.bad_frames == 0 and not chair.connected
    got = evaluate(traj, t=q[:, 0], x=q[:, 1], y=q[:, 2], theta=q[:, 3], v=q[:, 4])
    keys = ("rms_cross_track_m", "max_cross_track_m", "final_position_error_m")
    print(f"\nodrive lock-step {side} vs sim: " + ", ".join(
        f"{k.split('_')[0]} {1000 * got[k]:.3f} / {1000 * sim[k]:.3f} mm" for k in keys))
    assert sim["completed"]
    assert got["max_cross_track_m"] == pytest.approx(sim["max_cross_track_m"], abs=1e-2)
    # tighter than the target: what float32 and the encoder offset leave (measured <= 1.1 mm,
    # <= 0.3 mm, <= 2.8 mm)
    assert got["max_cross_track_m"] == pytest.approx(sim["max_cross_track_m"], abs=5e-3)
    assert got["rms_cross_track_m"] == pytest.approx(sim["rms_cross_track_m"], abs=3e-3)
    assert got["final_position_error_m"] == pytest.approx(sim["final_position_error_m"],
                                                          abs=1e-2)
    # the same run, period for period, up to the hold after the stop (S13): it ends once the
    # chair is measured at rest, which the ODrive's zero set-points (no brake) reach later than
    # the simulated chair's brakes (measured 78-153 periods more), never beyond its time-out
    assert -20 <= len(q) - sim["steps"] <= 20 + round(cfg.hold_timeout_s / design.ts)
    if side == "door":
        assert not got["collision"] and got["min_door_clearance_m"] == pytest.approx(
            sim["min_door_clearance_m"], abs=1e-2)


# ---------------------------------------------------------------------------- stops (S13, S18)


def _speeds_at_idle(emu) -> list[float]:
    """Record the emulated chair's TRUE speed [m/s] whenever an axis receives an IDLE request
    (a wrap of the emulator's handler: the emulator itself is not changed)."""
    seen: list[float] = []
    on_state = emu._on_state

    def spy(a, data, now):
        if len(data) >= 4 and struct.unpack_from("<I", data)[0] == 1:
            seen.append(abs(emu.chair.true_velocity[0]))
        on_state(a, data, now)
    emu._on_state = spy
    return seen


@pytest.mark.parametrize("fw", ["0.5", "0.6"])
def test_idle_only_once_both_estimates_say_rest(rig, fw):
    """Stopping from about 1 m/s: zero set-points until both wheels are at rest, then IDLE
    (an idle wheel coasts). Before, IDLE went out after a fixed wait, the chair still rolling."""
    emu, chair, _ = rig(fw, stop_timeout_s=8.0, lockstep=True)
    chair.configure()
    chair.activate()
    _drive(chair, 1.0, 0.0, 1.5)
    v0 = abs(emu.chair.true_velocity[0])
    assert v0 > 0.8
    seen = _speeds_at_idle(emu)
    chair.deactivate()
    assert _eventually(lambda: len(seen) >= 2), "no IDLE was sent"
    assert max(seen) < 0.01, f"IDLE sent at {max(seen):.3f} m/s (from {v0:.2f} m/s)"
    assert chair.stats.idle_while_moving == 0
    assert chair.idle_wheel_speed < 0.01
    for node in (0, 1):  # zero set-points only, from the stop to the IDLE
        states = _frames(emu, node, SET_AXIS_STATE)
        idle = [i for i, d in states if struct.unpack_from("<I", d)[0] == 1][-1]
        vels = [struct.unpack_from("<f", d)[0] for i, d in _frames(emu, node, SET_INPUT_VEL)]
        assert vels[-1] == 0.0 and len([i for i, _ in _frames(emu, node, SET_INPUT_VEL)
                                        if i < idle]) > 10


def test_idle_after_the_stop_timeout_is_counted_and_named(rig):
    emu, chair, _ = rig("0.6", stop_timeout_s=0.1)
    chair.configure()
    chair.activate()
    _drive(chair, 1.0, 0.0, 1.0)
    chair.deactivate()
    assert chair.stats.idle_while_moving == 1
    assert "still turned" in chair.note and "IDLE sent anyway" in chair.note


# ---------------------------------------------------------------------------- set-points (S12)


def _loop_on_emulator(section: dict, *, inject_at: float | None = None, code: int = DRV_FAULT_06):
    """The runtime loop (simulated clock) over the lock-stepped emulator on the 10 m square;
    ``inject_at`` [s of loop time]: an axis error on the left axis then. Returns (result,
    emulator frames, loop time of the injection's detection)."""
    from pathlib import Path

    from chairpilot.runtime.artefact import load_design
    from chairpilot.runtime.clock import SimClock
    from chairpilot.runtime.loop import make_loop_config, run_loop
    from chairpilot.runtime.trajectory import check_start_pose, square_trajectory

    design = load_design(Path(__file__).resolve().parents[1] / "data" / "sim" /
                         "design_minimal.json")
    traj = square_trajectory(side=4.0, corner_radius=1.0, limits=design.limits,
                             wheelbase=design.geometry.wheelbase)
    pose = check_start_pose(traj, None)
    ch = "odrive-" + uuid.uuid4().hex
    g = design.geometry
    seen: dict = {}
    with OdriveEmulator(ch, ts=design.ts, plant=design.plant, geometry=g, limits=design.limits,
                        firmware="0.6", lockstep=True, pose=pose) as emu:
        s = OdriveSettings.from_section(_section("0.6", channel=ch, **section),
                                        source="chair.toml")
        clock = SimClock(design.ts)
        chair = OdriveChair(s, ts=design.ts, ticks_per_rev=g.ticks_per_rev,
                            counter_bits=g.counter_bits, read_timeout_s=design.ts,
                            clock=emu.device_time(clock))
        cfg = make_loop_config(design, traj, controller="pid", geometry=g, start_pose=pose)

        def on_record(rec):
            if inject_at is not None and rec.t >= inject_at and "inject" not in seen:
                seen["inject"] = len(emu.received)
                emu.inject_error("left", code)
            if chair.disarmed and "disarmed" not in seen:
                seen["disarmed"] = (rec.t, rec.u1, rec.u2, rec.enable)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", OdriveNotice)
            try:
                res = run_loop(chair, cfg, clock=clock, on_record=on_record,
                               duration=None if inject_at is None else inject_at + 3.0)
            finally:
                chair.close()
        frames = list(emu.received)
    return res, frames, seen


def _input_vels(frames, node, start=0):
    return [struct.unpack_from("<f", d)[0] for n, c, d in frames[start:]
            if n == node and c == SET_INPUT_VEL]


def test_no_set_point_beyond_the_device_velocity_limit():
    """A vel_limit below what the path asks for: every Set_Input_Vel stays within it (the
    commands are scaled down as a whole, flagged in the records); before, the loop sent what
    the drive level asked."""
    vel_limit = 0.5  # [motor turn/s]: rim ~0.5 m/s for the paper's wheels, the path asks 1.0
    res, frames, _ = _loop_on_emulator({"vel_limit": vel_limit})
    sent = [abs(v) for node in (0, 1) for v in _input_vels(frames, node)]
    assert max(sent) <= vel_limit * (1 + 1e-6), f"sent {max(sent):.3f} > {vel_limit}"
    assert max(sent) > 0.9 * vel_limit  # the limit was reached, not just never approached
    assert res.steps > 100


def test_zero_set_points_from_the_period_an_axis_reports_an_error():
    """An axis error mid-run: the loop writes zero (brakes) from the period the backend saw
    it, and the bus carries not one non-zero Set_Input_Vel after it (the drive would apply a
    kept input_vel when re-armed)."""
    res, frames, seen = _loop_on_emulator({}, inject_at=3.0)
    assert "disarmed" in seen, "the axis error was not seen"
    _t, u1, u2, enable = seen["disarmed"]
    assert (u1, u2, enable) == (0.0, 0.0, False)
    # frames after the injection: (the detection comes with the next heartbeat, within a
    # period or two of lock-step; everything after the first zero pair must be zero)
    for node in (0, 1):
        after = _input_vels(frames, node, seen["inject"])
        first_zero = next(i for i, v in enumerate(after) if v == 0.0)
        assert first_zero <= 3  # within the period or two the heartbeat takes to arrive
        nonzero = [v for v in after[first_zero:] if v != 0.0]
        assert nonzero == [], f"{len(nonzero)} non-zero Set_Input_Vel after the axis error"


def test_one_late_estimate_does_not_make_the_stream_slow(paper_model):
    """The encoder stream's period at start-up is the median interval of its time stamps: one
    late estimate (a stalled host or thread) does not refuse a 10 ms stream; a slow one is."""
    s = OdriveSettings.from_section(_section("0.6", channel="unused"), source="chair.toml")
    chair = OdriveChair(s, ts=0.02, ticks_per_rev=4096, counter_bits=32)
    for a in chair._axes:
        a.stamps = [0.0, 0.01, 0.02, 0.08, 0.09, 0.10]  # one 60 ms gap
    chair._check_stream_period()
    assert chair.stream_period_s == pytest.approx(0.01)
    for a in chair._axes:
        a.stamps = [0.03 * k for k in range(6)]
    with pytest.raises(HardwareError, match="every 30 ms"):
        chair._check_stream_period()
