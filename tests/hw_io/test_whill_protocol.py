"""The WHILL frames against the vendor's SDK (``whill``, MIT), the oracle of the byte layout.

* our command frames equal the SDK's for the same command, byte for byte (the SDK writes into
  a real pseudo-terminal, read back here);
* the SDK's own parser reads the emulator's data set 1 and finds what the emulated chair did;
* StopSendingData, which the SDK cannot send, equals the vendor's ROS 2 driver's frame.
"""

from __future__ import annotations

import math
import os
import select
import tty

import pytest

from chairpilot.hw_io.errors import ProtocolError
from chairpilot.hw_io.whill_protocol import (DataSet1, WhillParser, frame, parse_data_set_1, set_joystick,
                                  set_power, set_velocity, start_sending_data,
                                  stop_sending_data, timestamp_diff_ms)

whill = pytest.importorskip("whill")
pytest.importorskip("serial")


class _Sdk:
    """The vendor's ComWHILL on one end of a pty; ``sent()`` returns what it wrote."""

    def __init__(self) -> None:
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.slave = slave
        self.com = whill.ComWHILL(os.ttyname(slave), timeout=0.5)

    def sent(self) -> bytes:
        out = b""
        while select.select([self.master], [], [], 0.05)[0]:
            out += os.read(self.master, 4096)
        return out

    def feed(self, data: bytes) -> None:
        """Write ``data`` to the SDK's end and wait until all of it is readable there (a pty
        hands bytes over to the other end asynchronously: on a loaded machine ``in_waiting``
        right after the write can still be 0)."""
        import time

        before = self.com.com.in_waiting
        os.write(self.master, data)
        end = time.monotonic() + 2.0
        while self.com.com.in_waiting < before + len(data) and time.monotonic() < end:
            time.sleep(0.001)

    def close(self) -> None:
        self.com.com.close()
        os.close(self.master)
        os.close(self.slave)


@pytest.fixture
def sdk(monkeypatch):
    import whill.whill as sdk_module

    monkeypatch.setattr(sdk_module.time, "sleep", lambda s: None)  # SetPower's 200 ms pause
    s = _Sdk()
    yield s
    s.close()


FRONT_SIDE = [(0, 0), (1, -1), (-1, 1), (100, -100), (-100, 100), (37, 5), (-64, -12)]
VELOCITY = [(0, 0), (1, -1), (-1, 1), (1500, 750), (-500, -750), (900, -446), (255, 256),
            (-256, -255)]


@pytest.mark.parametrize("front,side", FRONT_SIDE)
def test_set_joystick_equals_the_sdk(sdk, front, side):
    sdk.com.send_joystick(front=front, side=side)
    assert set_joystick(front, side) == sdk.sent()


def test_release_joystick_equals_the_sdk(sdk):
    sdk.com.release_joystick()
    assert set_joystick(0, 0, user_control=True) == sdk.sent()


@pytest.mark.parametrize("front,side", VELOCITY)
def test_set_velocity_equals_the_sdk(sdk, front, side):
    sdk.com.send_velocity(front=front, side=side)
    assert set_velocity(front, side) == sdk.sent()


@pytest.mark.parametrize("interval,data_set,mode", [(10, 1, 0), (20, 1, 5), (1000, 0, 3),
                                                    (65535, 1, 4), (256, 1, 0)])
def test_start_sending_data_equals_the_sdk(sdk, interval, data_set, mode):
    sdk.com.start_data_stream(interval, data_set_number=data_set, speed_mode=mode)
    assert start_sending_data(interval, data_set=data_set, speed_mode=mode) == sdk.sent()


def test_set_power_equals_the_sdk_which_sends_it_twice(sdk):
    sdk.com.send_power_on()
    assert sdk.sent() == set_power(True) * 2
    sdk.com.send_power_off()
    assert sdk.sent() == set_power(False)


def test_stop_sending_data_is_the_vendor_drivers_frame_the_sdk_cannot_send(sdk):
    # the vendor's ROS 2 driver: sendWHILLCmd({STOP = 1}, 1) -> af 02 01 (af ^ 02 ^ 01)
    assert stop_sending_data() == bytes.fromhex("af0201ac")
    with pytest.raises(KeyError):  # missing from the SDK's length table
        sdk.com.stop_data_stream()


@pytest.mark.parametrize("bad", [lambda: set_joystick(101, 0), lambda: set_joystick(0, -101),
                                 lambda: set_joystick(1.5, 0), lambda: set_velocity(1501, 0),
                                 lambda: set_velocity(0, 751), lambda: start_sending_data(9),
                                 lambda: start_sending_data(65536), lambda: frame(b"")])
def test_out_of_range_commands_are_refused(bad):
    with pytest.raises(ProtocolError):
        bad()


def _emulated_data_set_1(**device_kwargs) -> tuple[bytes, object]:
    """One data set 1 of the emulated chair after 1.5 s of SetJoystick(60, 30)."""
    from chairpilot.simulation.emulators.whill import WhillDevice
    from chairpilot.runtime.model import load_model

    dev = WhillDevice.from_model(load_model(), powered=True, **device_kwargs)
    dev.start()
    dev.receive(start_sending_data(10) + set_joystick(60, 30), now=0.0)
    last = b""
    for k in range(150):
        dev.receive(set_joystick(60, 30), now=0.01 * k)
        last = dev.tick(now=0.01 * k) or last
    return last, dev


def test_the_sdk_parses_the_emulators_data_set_1(sdk):
    data, dev = _emulated_data_set_1()
    sdk.feed(data)
    assert sdk.com.refresh()
    assert sdk.com.seq_data_set_1 == 1
    phi_r, phi_l = dev.chair.wheel_angles
    assert phi_r > 1.0 and phi_l > 1.0  # the chair drove forward
    wrap = lambda a: math.remainder(a, 2 * math.pi)  # noqa: E731
    # the right motor's angle DEcreases forward: the emulator reports -phi_r, wrapped
    assert sdk.com.right_motor["angle"] == pytest.approx(wrap(-phi_r), abs=6e-4)
    assert sdk.com.left_motor["angle"] == pytest.approx(wrap(phi_l), abs=6e-4)
    assert sdk.com.right_motor["speed"] < 0 < sdk.com.left_motor["speed"]  # [km/h]
    v, w = dev.chair.true_velocity
    assert w < 0  # side > 0 turned the chair clockwise
    geo = dev.chair.geometry
    rim_l = (v - 0.5 * geo.wheelbase * w) / (0.5 * geo.d_left) * 0.5 * 0.265  # firmware wheel
    assert sdk.com.left_motor["speed"] == pytest.approx(rim_l * 3.6, abs=0.004)
    assert sdk.com.power_status == 1 and sdk.com.error_code == 0
    # and our parser reads the same frame to the same values
    ours = parse_data_set_1(WhillParser().feed(data)[0])
    assert ours.right_angle * 1e-3 == pytest.approx(sdk.com.right_motor["angle"])
    assert ours.left_speed * 0.004 == pytest.approx(sdk.com.left_motor["speed"])
    assert ours.timestamp_ms == sdk.com.timestamp_current
    assert len(data) == 33 and data[1] == 31  # current firmware: length 31 (30 + checksum)


def test_old_firmware_data_set_1_has_length_30_and_no_time_stamp():
    data, _ = _emulated_data_set_1(old_firmware=True)
    assert data[1] == 30
    d = parse_data_set_1(WhillParser().feed(data)[0])
    assert isinstance(d, DataSet1) and d.timestamp_ms is None and d.powered


def test_power_on_notice_is_dispatched_by_the_sdk(sdk):
    from chairpilot.simulation.emulators.whill import WhillDevice
    from chairpilot.runtime.model import load_model

    dev = WhillDevice.from_model(load_model())
    dev.start()
    notice = dev.receive(set_power(True), now=0.0)
    seen = []
    sdk.com.register_callback("power_on", lambda: seen.append(1))
    sdk.feed(notice)
    assert sdk.com.refresh() and seen == [1]


def test_parser_resynchronises_and_counts_bad_frames():
    good = frame(bytes((1,)) + bytes(29))
    bad = bytearray(good)
    bad[10] ^= 0xFF
    p = WhillParser()
    out = p.feed(b"\x00\xaf\xff" + bytes(bad) + good + b"\x13" + good[:5])
    assert out == [good[2:-1]]
    assert p.bad_frames >= 2
    assert p.feed(good[5:]) == [good[2:-1]]


def test_timestamp_difference_counts_modulo_201_like_the_sdk():
    from whill.whill_packet import calc_time_diff

    for past, cur in ((0, 20), (190, 9), (200, 0), (100, 150), (180, 199)):
        assert timestamp_diff_ms(past, cur) == calc_time_diff(past, cur) % 201
