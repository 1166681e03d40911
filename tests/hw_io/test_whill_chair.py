"""WhillChair against the WHILL emulator on a real pseudo-terminal: settings, readiness checks
(H7), every stop condition while driving (H4, H7), the set-point flow, the encoder counts.

Most tests use the emulator's lock-step mode (each set-point advances the chair one stream
interval and is answered at once): deterministic and fast whatever the machine's load."""

from __future__ import annotations

import math

import pytest

from chairpilot.hw_io.base import Command
from chairpilot.hw_io.errors import HardwareError
from chairpilot.hw_io.whill import COMMAND_TIMEOUT_NOTE, WhillChair, WhillSettings, WhillState
from chairpilot.simulation.emulators.whill import WhillEmulator
from chairpilot.runtime.errors import ChairpilotError, ModelError
from chairpilot.runtime.clock import WALL_TIME, SimClock
from chairpilot.runtime.model import load_model, parse_model

pytest.importorskip("serial")
TS = 0.02
TWO_PI = 2 * math.pi


# ---------------------------------------------------------------- settings and model file


def test_settings_defaults_by_mode():
    j = WhillSettings.from_section({}, source="m.toml")
    assert (j.mode, j.front_per_u, j.side_per_u, j.ticks_per_rev) == ("joystick", 60, 60, 4096)
    assert (j.wheel_diameter, j.tread) == (0.265, 0.496)
    v = WhillSettings.from_section({"mode": "velocity", "tread": 0.5}, source="m.toml")
    assert (v.front_per_u, v.side_per_u) == (900.0, 450.0)


def test_native_map_rounds_clips_and_turns_counter_clockwise_for_positive_u2():
    s = WhillSettings.from_section({}, source="m.toml")
    assert s.native(1.0, 0.5) == (60, -30)  # WHILL side > 0 is clockwise
    assert s.native(5.0, -5.0) == (100, 100)
    v = WhillSettings.from_section({"mode": "velocity"}, source="m.toml")
    assert v.native(2.0, 1.0) == (1500, -446)
    assert v.native(-1.0, -10.0) == (-500, 750)


@pytest.mark.parametrize("section,key", [
    ({"speed": 1}, "speed"), ({"mode": "joy"}, "mode"), ({"front_per_u": -1}, "front_per_u"),
    ({"side_per_u": "60"}, "side_per_u"), ({"ticks_per_rev": 0}, "ticks_per_rev"),
    ({"ticks_per_rev": True}, "ticks_per_rev"), ({"tread": math.inf}, "tread"),
    ({"wheel_diameter": 0}, "wheel_diameter")])
def test_bad_settings_name_file_section_key_and_value(section, key):
    with pytest.raises(HardwareError) as e:
        WhillSettings.from_section(section, source="chair.toml")
    msg = str(e.value)
    assert msg.startswith("chair.toml: [backend.whill] " + key) and "\n" not in msg


def test_model_keeps_backend_sections_and_refuses_unknown_ones():
    m = parse_model('[backend.whill]\nmode = "velocity"\n', source="m.toml",
                    require_plant=False)
    assert m.backends == {"whill": {"mode": "velocity"}}
    assert load_model().backends == {}
    with pytest.raises(ModelError, match=r"m.toml: \[backend.rnet\]: unknown backend"):
        parse_model("[backend.rnet]\nx = 1\n", source="m.toml", require_plant=False)
    with pytest.raises(ModelError, match=r"\[backend.whill\] mode: must be a string"):
        parse_model("[backend.whill]\nmode = [1]\n", source="m.toml", require_plant=False)


@pytest.mark.parametrize("text,expect", [
    ('[backend.whill]\nmode = "joy"\n', "[backend.whill] mode = 'joy'"),
    ("[backend.whill]\nticks_per_rev = 1.5\n", "[backend.whill] ticks_per_rev = 1.5"),
    ("[backend.whill]\nbogus = 1\n", "[backend.whill] bogus: unknown key"),
    ('[backend.serial]\nbaudrate = "fast"\n', "[backend.serial] baudrate = 'fast'"),
    ("[backend.odrive]\nright_node = 0\n", "[backend.odrive]")])
def test_check_model_rejects_a_bad_backend_key_in_one_line(tmp_path, capsys, text, expect):
    from chairpilot import cli

    f = tmp_path / "chair.toml"
    f.write_text(text)
    assert cli.main(["check", "--model", str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(f) in err and expect in err and "\n" not in err


def test_check_model_accepts_a_good_file(tmp_path, capsys):
    from chairpilot import cli

    f = tmp_path / "chair.toml"
    f.write_text(WHILL_GEOMETRY + '[backend.whill]\nmode = "velocity"\nticks_per_rev = 6283\n'
                 "wheel_diameter = 0.265\ntread = 0.496\n")
    assert cli.main(["check", "--model", str(f)]) == 0
    assert "backends: whill" in capsys.readouterr().out


WHILL_GEOMETRY = ("[geometry]\nd_right = 0.265\nd_left = 0.265\nwheelbase = 0.496\n"
                  "ticks_per_rev = 6283\n")


@pytest.mark.parametrize("text, expect", [
    # what run --backend whill refuses: the encoder scale of the file's own [geometry]
    ('[backend.whill]\nmode = "velocity"\nticks_per_rev = 6283\n',
     "[backend.whill] ticks_per_rev = 6283 but {f} [geometry] (the paper's default) has "
     "ticks_per_rev = 4096"),
    ("[geometry]\nd_right = 0.35\nd_left = 0.35\nwheelbase = 0.55\nticks_per_rev = 6283\n"
     "[backend.whill]\n", "[backend.whill] ticks_per_rev = 4096 (the default) but"),
    (WHILL_GEOMETRY + "[backend.whill]\nticks_per_rev = 6283\nwheel_diameter = 0.35\n",
     "[backend.whill] wheel_diameter = 0.35 m disagrees with {f} [geometry] d_right = 0.265 m"),
    (WHILL_GEOMETRY + "[backend.whill]\nticks_per_rev = 6283\ntread = 0.62\n",
     "[backend.whill] tread = 0.62 m disagrees with {f} [geometry] wheelbase = 0.496 m"),
    (WHILL_GEOMETRY + "[sampling]\nts = 0.005\n[backend.whill]\nticks_per_rev = 6283\n",
     "ts = 0.005 s is faster than the WHILL's data stream"),
])
def test_check_model_applies_every_rule_run_applies(tmp_path, capsys, text, expect):
    from chairpilot import cli

    f = tmp_path / "chair.toml"
    f.write_text(text)
    assert cli.main(["check", "--model", str(f)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expect.format(f=f) in err, err


def test_run_refuses_a_section_that_disagrees_with_the_designs_geometry(tmp_path):
    from chairpilot.hw_io.backend_sections import open_backend
    from chairpilot.runtime.model import load_model, parse_model

    m = parse_model("[backend.whill]\nwheel_diameter = 0.265\n", source="w.toml",
                    require_plant=False)
    with pytest.raises(HardwareError, match=r"w.toml: \[backend.whill\] wheel_diameter = 0.265 m "
                       r"disagrees with d.json geometry d_right = 0.35 m"):
        open_backend("whill", model=m, ts=TS, geometry=load_model().geometry,
                     port="/dev/nonexistent", geometry_source="d.json geometry")


def test_wrong_encoder_scale_is_refused_before_anything_opens():
    with pytest.raises(HardwareError, match="ticks_per_rev = 4096.*ticks_per_rev = 2048.*H7"):
        WhillChair("/dev/nonexistent", ts=TS, ticks_per_rev=2048)


def test_missing_port_is_one_line():
    chair = WhillChair("/dev/nonexistent-whill", ts=TS)
    with pytest.raises(HardwareError, match="cannot open the WHILL's serial port"):
        chair.configure()
    assert chair.state is WhillState.UNCONFIGURED


# ---------------------------------------------------------------- on the emulator


@pytest.fixture
def emulated():
    """``emulated(**device_kwargs)`` -> (emulator, chair); both closed at the end."""
    opened = []

    def make(settings=None, **kw):
        kw.setdefault("lockstep", True)
        emu = WhillEmulator.from_model(load_model(), **kw).start()
        # lock-step: the chair keeps its time on the emulator's clock (nothing here depends
        # on the machine's load); free-running: the wall clock
        clock = emu.device_time(SimClock(TS)) if kw["lockstep"] else WALL_TIME
        chair = WhillChair(emu.path, ts=TS, settings=settings, read_timeout_s=TS,
                           power_on_wait_s=0.01, clock=clock)
        opened.append((emu, chair))
        return emu, chair
    yield make
    for emu, chair in opened:
        chair.close()
        emu.stop()
        assert emu.error is None


def _eventually(predicate, timeout_s: float = 2.0) -> bool:
    """True once ``predicate()`` is: the emulator handles a frame in its own thread, so a
    command the chair sent without waiting for an answer (StopSendingData) lands a little
    later on a loaded machine."""
    import time

    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.005)
    return True


def _cycle(chair, command: Command, n: int, t0: float = 0.0) -> list:
    """n periods of read -> write, each one period long on the chair's clock."""
    out = []
    for k in range(n):
        start = chair.clock.now()
        out.append(chair.read(t0 + k * TS, TS))
        chair.write(t0 + k * TS, TS, command)
        chair.clock.sleep(start + TS - chair.clock.now())
    return out


def test_configure_powers_on_streams_at_ts_and_keeps_set_points_flowing(emulated):
    emu, chair = emulated()
    dev = emu.device
    assert not dev.powered
    chair.configure()
    assert dev.powered and dev.received[2] == 2  # SetPower(on) twice, as the SDK sends it
    assert dev.received[1] == 1 and dev.interval_ms == 20  # StopSendingData, then Start
    assert chair.stream_period_s == pytest.approx(TS)
    assert chair.state is WhillState.INACTIVE and chair.note == COMMAND_TIMEOUT_NOTE
    chair.activate()
    sent = chair.stats.setpoints  # the neutral ones of configure() and activate()
    ms = _cycle(chair, Command(1.0, 0.0, True), 40)
    chair.read(0.8, TS)  # the answer to the last set-point: the device has handled it
    assert chair.stats.setpoints - sent == 40 and chair.fault_reason is None
    assert dev.received[3] == chair.stats.setpoints  # one SetJoystick every period, all seen
    assert sum(m.valid for m in ms) >= 38
    assert dev.native == (60, 0) and dev.chair.true_pose[0] > 0.15
    chair.deactivate()
    # neutral, then StopSendingData
    assert _eventually(lambda: dev.interval_ms is None) and dev.native == (0, 0)
    chair.activate()  # restarts the stream
    assert _eventually(lambda: dev.interval_ms == 20) and chair.state is WhillState.ACTIVE


def test_velocity_mode_sends_set_velocity(emulated):
    emu, chair = emulated(WhillSettings.from_section({"mode": "velocity"}, source="m"))
    chair.configure()
    chair.activate()
    _cycle(chair, Command(0.5, 0.2, True), 5)
    assert emu.device.received[8] >= 5 and emu.device.native == (450, -89)
    assert emu.device.command.u1 == pytest.approx(0.5)


def test_disabled_and_non_finite_commands_send_neutral(emulated):
    emu, chair = emulated()
    chair.configure()
    chair.activate()
    _cycle(chair, Command(1.0, 1.0, False), 3)
    assert emu.device.native == (0, 0)
    _cycle(chair, Command(math.nan, 0.0, True), 3)
    assert emu.device.native == (0, 0) and chair.stats.refused_commands == 3


def test_counts_follow_the_wheels_across_the_wrap_both_ways(emulated):
    """Several wheel turns forward then back: the unwrapped angles (counts, 4096 per turn)
    equal the true wheel angles to the angle resolution, with no drift."""
    emu, chair = emulated()
    chair.configure()
    chair.activate()
    start = 0.0
    for cmd, n in ((Command(1.2, 0.3, True), 200), (Command(-1.0, -0.5, True), 400)):
        if start:
            # the check below read the last set-point's answer, and a lock-step emulator
            # answers set-points only (a read with none outstanding waits out the clock's
            # grace): a neutral set-point first, as activate() sends
            chair.write(0.0, TS, Command(0.0, 0.0, True))
        _cycle(chair, cmd, n)
        # the answer to the last set-point (the emulator's thread may still be sending it on a
        # loaded machine): after it the chair does not move until the next set-point
        got = []
        assert _eventually(lambda: got.append(chair.read(n * TS, TS)) or got[-1].valid)
        m = got[-1]
        phi_r, phi_l = emu.device.chair.wheel_angles
        assert abs(phi_r - start) > 2 * TWO_PI  # turns each way: the angle wrapped
        start = phi_r
        for ticks, phi in ((m.ticks_right, phi_r), (m.ticks_left, phi_l)):
            signed = ticks - (1 << 32) if ticks >= 1 << 31 else ticks
            assert signed * TWO_PI / 4096 == pytest.approx(phi, abs=0.02)
    assert chair.stats.device_trips == 0


@pytest.mark.parametrize("setup,expect", [
    (dict(faults=[("error", 0.0)], error_code=0x11), "error code 17 (0x11)"),
    (dict(faults=[("slow", 0.0)]), "every 60 ms"),
    (dict(faults=[("silence", 0.0)]), "no data set 1 within"),
])
def test_configure_refuses_a_chair_that_is_not_ready(emulated, setup, expect):
    emu, chair = emulated(**setup)
    with pytest.raises(HardwareError) as e:
        chair.configure()
    assert expect in str(e.value) and "\n" not in str(e.value)
    assert chair.state is WhillState.UNCONFIGURED and chair._serial is None


def test_a_chair_that_stays_off_is_refused(emulated):
    emu, chair = emulated()
    emu.device._command = _ignoring_power(emu.device._command)
    with pytest.raises(HardwareError, match=r"power status 0 \(off\) after SetPower"):
        chair.configure()


def _ignoring_power(handle):
    def wrapped(cmd, args, now):
        return b"" if cmd == 2 else handle(cmd, args, now)
    return wrapped


def test_activate_refuses_a_chair_that_went_off_while_inactive(emulated):
    emu, chair = emulated()
    chair.configure()
    emu.device.inject("power_off")
    _cycle(chair, Command(0.0, 0.0, True), 3)
    with pytest.raises(HardwareError, match="power status 0"):
        chair.activate()


@pytest.mark.parametrize("kind,expect", [
    ("power_off", "power status 0"), ("error", "error code 17"),
    ("slow", "the stream slowed to one data set 1 every 60 ms"),
    ("speed", "speed cross-check failed"), ("silence", "the chair went silent")])
def test_faults_while_driving_invalidate_frames_and_name_the_cause(emulated, kind, expect):
    emu, chair = emulated(faults=[(kind, 1.5)], error_code=17)
    chair.configure()
    chair.activate()
    ms = _cycle(chair, Command(1.0, 0.0, True), 60)  # ~1.2 s, before the fault
    assert all(m.valid for m in ms[2:]) and chair.fault_reason is None
    after = _cycle(chair, Command(1.0, 0.0, True), 30, t0=1.2)
    assert expect in (chair.fault_reason or ""), chair.fault_reason
    assert not after[-1].valid and not any(m.valid for m in after[-10:])
    assert chair.stats.device_trips == 1 and chair.trip_t is not None
    assert emu.device.native == (0, 0)  # neutral from the fault on
    # S12: a chair that reports itself off or an error code is disarmed: the loop writes zero
    assert chair.disarmed is (kind in ("power_off", "error"))


def test_disconnect_gives_invalid_reads_and_no_reactivation(emulated):
    emu, chair = emulated()
    chair.configure()
    chair.activate()
    _cycle(chair, Command(0.5, 0.0, True), 10)
    emu.stop()
    ms = _cycle(chair, Command(0.5, 0.0, True), 5)
    assert not any(m.valid for m in ms[1:])
    assert chair.state is WhillState.DISCONNECTED and chair.stats.disconnects == 1
    with pytest.raises(ChairpilotError, match="disconnected"):
        chair.activate()


def test_old_firmware_without_time_stamps_is_accepted(emulated):
    emu, chair = emulated(old_firmware=True)
    chair.configure()
    chair.activate()
    ms = _cycle(chair, Command(1.0, 0.0, True), 20)
    assert sum(m.valid for m in ms) >= 18 and chair.last_data.timestamp_ms is None


def test_free_running_stream_is_read_in_real_time(emulated):
    """The real chair free-runs: the stream comes every 20 ms of the wall clock."""
    import time

    emu, chair = emulated(lockstep=False)
    chair.configure()
    assert chair.stream_period_s == pytest.approx(TS, rel=0.05)
    chair.activate()
    nxt = time.monotonic()
    valid = 0
    for k in range(25):
        valid += chair.read(k * TS, TS).valid
        chair.write(k * TS, TS, Command(0.8, 0.0, True))
        nxt += TS
        time.sleep(max(0.0, nxt - time.monotonic()))
    assert valid >= 15 and emu.device.chair.true_pose[0] > 0.05


def test_the_chairs_own_joystick_comes_with_data_set_1(emulated):
    from chairpilot.runtime.userinput import WhillJoystick

    emu, chair = emulated()
    src = WhillJoystick(chair)
    assert chair.joystick() is None
    chair.configure()
    emu.device.user_joystick = (80, -40)  # forward, to the left
    chair.activate()
    u = None
    for k in range(20):
        chair.read(k * TS, TS)
        chair.write(k * TS, TS, Command(0.0, 0.0, False))
        u = src.poll(k * TS)
    front, side, _ = chair.joystick()
    assert (front, side) == (80, -40)
    assert u is not None and not u.neutral and u.x > 0.6 and u.y > 0.3


def test_one_late_frame_does_not_make_the_stream_slow():
    """The start-up stream period is the median interval (measured on a loaded machine: one
    frame 50 ms late made a 20 ms stream read as 28 ms, and start-up was refused)."""
    chair = WhillChair("/dev/nonexistent", ts=TS)
    assert chair.last_data is None  # no time stamps: the arrivals
    late = [0.0, 0.02, 0.04, 0.09, 0.11, 0.13]
    assert chair._period(late, [0] * 6) == pytest.approx(0.02)
    slow = [0.0, 0.06, 0.12, 0.18, 0.24, 0.30]
    assert chair._period(slow, [0] * 6) == pytest.approx(0.06)
