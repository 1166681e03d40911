"""The user's input: evdev records, CSV streams, the WHILL's joystick; deadzone, silence, loss."""

import os
import pty
import struct

import pytest

from chairpilot.runtime.errors import ChairpilotError, ModelError
from chairpilot.runtime import userinput
from chairpilot.runtime.userinput import (EV_ABS, EVENT, SYN_DROPPED, CsvInput, EvdevJoystick,
                                          InputConfig, InputSample, WhillJoystick, eviocgabs,
                                          input_config, open_input, shape)

CFG = InputConfig()


def _ev(code, value, typ=EV_ABS):
    return EVENT.pack(0, 0, typ, code, value)


def _syn():
    return EVENT.pack(0, 0, 0, 0, 0)


def test_event_record_is_the_kernels_input_event():
    assert EVENT.size == struct.calcsize("llHHi") == 24


def test_deadzone_rescales_and_is_neutral_inside():
    assert shape(CFG, InputSample(0.0, 0.08, 0.05), t=0.0, present=True).neutral
    u = shape(CFG, InputSample(0.0, 0.55, 0.0), t=0.0, present=True)
    assert not u.neutral and u.x == pytest.approx(0.5)
    u = shape(CFG, InputSample(0.0, 1.0, 1.0), t=0.0, present=True)
    assert u.x ** 2 + u.y ** 2 == pytest.approx(1.0)  # clipped to the unit circle


def test_silence_beyond_0_2_s_is_neutral_and_a_lost_device_is_not():
    s = InputSample(0.0, 1.0, 0.0)
    assert not shape(CFG, s, t=0.19, present=True).neutral
    assert shape(CFG, s, t=0.21, present=True).neutral
    gone = shape(CFG, s, t=0.0, present=False, gone="unplugged")
    assert (gone.present, gone.neutral, gone.x, gone.gone) == (False, False, 0.0, "unplugged")


def test_evdev_from_a_pipe_maps_the_axes_and_notices_the_device_going(tmp_path):
    r, w = os.pipe()
    path = f"/proc/self/fd/{r}"
    joy = EvdevJoystick(path, CFG)
    assert joy.poll(0.0).neutral  # nothing yet
    os.write(w, _ev(1, -32767) + _ev(0, 16000) + _syn() + _ev(5, 999))  # ABS_Y up, ABS_X right
    u = joy.poll(0.02)
    assert u.x > 0.85 and u.y < -0.3 and not u.neutral
    assert u.x ** 2 + u.y ** 2 == pytest.approx(1.0)  # clipped to the unit circle
    os.write(w, _ev(1, -32767)[:10])  # half a record: kept for the next read
    assert joy.poll(0.04).x == pytest.approx(u.x)
    os.write(w, _ev(1, -32767)[10:] + _ev(1, 0) + _ev(0, 0))
    assert joy.poll(0.06).neutral  # released
    assert joy.poll(1.0).present  # a held (silent) device is still there
    os.close(w)
    u = joy.poll(1.02)
    assert not u.present and "disappeared" in u.gone
    os.close(r)


def test_evdev_on_a_pty_and_mapped_axes(tmp_path):
    cfg = input_config({"x_axis": "ABS_RY", "y_axis": "-ABS_RX", "scale": 127, "deadzone": 0.2})
    master, slave = pty.openpty()
    import tty
    tty.setraw(slave)
    joy = EvdevJoystick(os.ttyname(slave), cfg)
    os.write(master, _ev(4, 127) + _ev(3, -127))
    import time
    for _ in range(50):  # the pty delivers asynchronously
        u = joy.poll(0.0)
        if not u.neutral:
            break
        time.sleep(0.01)
    assert u.x == pytest.approx(1.0 / 2 ** 0.5) and u.y == pytest.approx(1.0 / 2 ** 0.5)
    joy.close()
    os.close(master)
    os.close(slave)


def test_evdev_from_a_file_of_records(tmp_path):
    f = tmp_path / "events.bin"
    f.write_bytes(_ev(1, -16384) + _syn())
    joy = EvdevJoystick(f, CFG)
    u = joy.poll(0.0)
    assert u.x == pytest.approx((0.5 - 0.1) / 0.9, rel=1e-3) and u.present
    assert joy.poll(5.0).present  # a file's end is not a lost device


def test_csv_stream_replays_on_loop_time_with_gaps_neutral(tmp_path):
    p = tmp_path / "in.csv"
    p.write_text("t,x,y\n0.0,0.0,0.0\n0.1,1.0,0.0\n0.2,1.0,0.0\n1.0,0.0,-1.0\n")
    src = CsvInput(p)
    assert src.poll(0.05).neutral
    assert src.poll(0.15).x == pytest.approx(1.0)
    assert not src.poll(0.39).neutral and src.poll(0.41).neutral  # a 0.8 s gap
    assert src.poll(1.0).y == pytest.approx(-1.0)
    assert src.poll(1.5).neutral and src.duration == 1.0


@pytest.mark.parametrize("text, match", [
    ("a,b\n", "header must be t,x,y"),
    ("t,x,y\n0,1\n", "line 2: expected 3 values"),
    ("t,x,y\n0,1.5,0\n", "line 2: x = 1.5 is outside"),
    ("t,x,y\n1,0,0\n0.5,0,0\n", "line 3: t = 0.5 goes back"),
    ("t,x,y\n0,nan,0\n", "line 2: t must be finite"),
    ("t,x,y\n", "no rows"),
])
def test_bad_streams_are_one_line(tmp_path, text, match):
    p = tmp_path / "in.csv"
    p.write_text(text)
    with pytest.raises(ModelError, match=match) as e:
        CsvInput(p)
    assert str(p) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("table, match", [
    ({"x_axis": "ABS_Q"}, "x_axis = 'ABS_Q' is not an axis"),
    ({"deadzone": 0.9}, "deadzone = 0.9 is outside"),
    ({"scale": True}, "scale = True"),
    ({"x_axis": "ABS_X", "y_axis": "-ABS_X"}, "same axis"),
    ({"gain": 1}, "unknown key"),
])
def test_bad_input_sections(table, match):
    with pytest.raises(ModelError, match=match):
        input_config(table, source="m.toml")


def test_whill_joystick_from_data_set_1():
    class Whill:
        fault_reason = None
        data = None

        def joystick(self):
            return self.data
    chair = Whill()
    src = WhillJoystick(chair)
    assert src.poll(0.0).neutral
    chair.data = (100, 50, 1)  # full forward, half right
    u = src.poll(0.02)
    assert u.x > 0.8 and u.y < -0.3
    assert not src.poll(0.2).neutral and src.poll(0.25).neutral  # no new data set: silent
    chair.fault_reason = "the chair went silent"
    assert not src.poll(0.3).present


def test_open_input_specs(tmp_path):
    with pytest.raises(ChairpilotError, match="expected joystick:DEV"):
        open_input("gamepad")
    with pytest.raises(ChairpilotError, match="--backend whill"):
        open_input("whill")
    with pytest.raises(ChairpilotError, match="cannot open the device"):
        open_input(f"joystick:{tmp_path}/none")


def test_the_model_file_checks_its_input_section(tmp_path):
    from chairpilot.runtime.model import load_model
    from chairpilot.runtime.userinput import input_config_from_file

    good = tmp_path / "good.toml"
    good.write_text('[input]\nx_axis = "ABS_RY"\ndeadzone = 0.15\n')
    assert load_model(good, require_plant=False).ts > 0
    assert input_config_from_file(good).deadzone == 0.15
    bad = tmp_path / "bad.toml"
    bad.write_text('[input]\ndeadzone = 2\n')
    with pytest.raises(ModelError, match=r"bad.toml: \[input\] deadzone = 2 is outside"):
        load_model(bad, require_plant=False)


def _pipe_joystick():
    r, w = os.pipe()
    return r, w, EvdevJoystick(f"/proc/self/fd/{r}", CFG)


def test_a_held_evdev_stick_stays_deflected_however_long_it_is_silent():
    """evdev reports changes only: the last reported position is the device's state."""
    r, w, joy = _pipe_joystick()
    os.write(w, _ev(1, -32767) + _syn())  # pushed fully forward, then held: nothing more
    assert joy.poll(0.02).x == pytest.approx(1.0)
    for t in (0.3, 1.0, 60.0):  # far beyond the 0.2 s of a stream's silence
        u = joy.poll(t)
        assert (u.x, u.neutral, u.present) == (pytest.approx(1.0), False, True)
    os.write(w, _ev(1, 0) + _syn())  # released
    assert joy.poll(60.02).neutral and joy.poll(120.0).neutral
    os.close(w)  # the device goes away (end of stream): not neutral, gone
    u = joy.poll(120.02)
    assert (u.present, u.neutral, u.x) == (False, False, 0.0) and "end of stream" in u.gone
    os.close(r)


def test_streams_still_go_neutral_when_silent():
    """Only evdev holds: a stream's sample (held=False) older than 0.2 s is neutral."""
    s = InputSample(0.0, 1.0, 0.0)
    assert shape(CFG, s, t=5.0, present=True).neutral
    assert not shape(CFG, s, t=5.0, present=True, held=True).neutral
    assert not shape(CFG, s, t=5.0, present=False, held=True).present


def test_a_held_stick_on_a_pty_until_the_device_fails():
    """A pty of packed events: the deflection holds while silent; a read error (the other end
    closed: EIO) is a device that disappeared."""
    import time
    import tty

    master, slave = pty.openpty()
    tty.setraw(slave)
    joy = EvdevJoystick(os.ttyname(slave), CFG)
    os.write(master, _ev(0, -32767) + _syn())  # full right, held
    for _ in range(50):  # the pty delivers asynchronously
        u = joy.poll(0.0)
        if not u.neutral:
            break
        time.sleep(0.01)
    assert u.y == pytest.approx(1.0) or u.y == pytest.approx(-1.0)
    assert joy.poll(10.0).y == u.y and not joy.poll(10.0).neutral
    os.close(master)
    for _ in range(50):
        gone = joy.poll(10.02)
        if not gone.present:
            break
        time.sleep(0.01)
    assert not gone.present and "disappeared" in gone.gone and not gone.neutral
    joy.close()
    os.close(slave)


def test_lost_changes_make_the_position_neutral_until_the_axis_reports_again():
    """SYN_DROPPED (the kernel's buffer overflowed) where the state cannot be read back (a
    pipe): a release that was lost must not leave the chair driving."""
    r, w, joy = _pipe_joystick()
    os.write(w, _ev(1, -32767) + _syn())
    assert joy.poll(0.0).x == pytest.approx(1.0)
    os.write(w, EVENT.pack(0, 0, 0, SYN_DROPPED, 0) + _ev(1, -32767))
    assert joy.poll(0.02).neutral  # dropped, and the frame's rest is incomplete: ignored
    os.write(w, _syn())
    assert joy.poll(0.04).neutral  # still unknown: neutral
    os.write(w, _ev(1, -16384) + _syn())
    assert joy.poll(0.06).x > 0.4  # the axis reported again
    os.close(w)
    os.close(r)


def test_the_state_is_read_from_the_device_at_opening_and_after_a_drop(monkeypatch, tmp_path):
    """On an evdev device EVIOCGABS gives the axes' values: a stick already held when the run
    starts counts, and after SYN_DROPPED the position is read back."""
    assert eviocgabs(0) == 0x80184540  # linux/input.h: _IOR('E', 0x40 + abs, input_absinfo)
    state = {0: 0, 1: -32767}  # ABS_X, ABS_Y of the (fake) device

    def ioctl(fd, request, arg):
        code = request & 0xFF
        assert request == eviocgabs(code - 0x40) and len(arg) == userinput.ABSINFO.size
        return userinput.ABSINFO.pack(state[code - 0x40], -32768, 32767, 16, 128, 0)

    monkeypatch.setattr(userinput.fcntl, "ioctl", ioctl)
    r, w = os.pipe()
    joy = EvdevJoystick(f"/proc/self/fd/{r}", CFG)
    assert joy.poll(0.0).x == pytest.approx(1.0)  # held before the first event
    state[1] = 0  # released while the events were lost
    os.write(w, EVENT.pack(0, 0, 0, SYN_DROPPED, 0) + _syn())
    assert joy.poll(0.02).neutral
    state[0] = 32767  # pushed right while lost
    os.write(w, EVENT.pack(0, 0, 0, SYN_DROPPED, 0) + _syn())
    assert joy.poll(0.04).y == pytest.approx(-1.0)
    os.close(w)
    os.close(r)
