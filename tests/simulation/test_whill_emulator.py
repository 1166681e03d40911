"""The WHILL emulator on its own: independent of the client, power, streaming, the chair's
response, its command timeout and every injected fault (device logic, deterministic time)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from chairpilot.hw_io.errors import HardwareError
from chairpilot.simulation.emulators.whill import WhillDevice, parse_device_faults
from chairpilot.runtime.model import load_model, parse_model

SRC = Path(__file__).resolve().parents[2] / "simulation" / "emulators" / "whill.py"


# the host side, written out by hand (not the client's builders: the emulator's test must not
# lean on the code it tests against)
def _frame(*payload: int) -> bytes:
    head = bytes((0xAF, len(payload) + 1, *[(b & 0xFF) for b in payload]))
    c = 0
    for b in head:
        c ^= b
    return head + bytes((c,))


POWER_ON = _frame(2, 1)
POWER_OFF = _frame(2, 0)
START_20MS = _frame(0, 1, 0, 20, 0)
STOP = bytes.fromhex("af0201ac")


def joystick(front: int, side: int) -> bytes:
    return _frame(3, 0, front, side)


def velocity(front: int, side: int) -> bytes:
    return _frame(8, 0, (front >> 8) & 0xFF, front & 0xFF, (side >> 8) & 0xFF, side & 0xFF)


def _frames(data: bytes) -> list[bytes]:
    out, i = [], 0
    while i < len(data):
        assert data[i] == 0xAF
        n = data[i + 1]
        out.append(data[i + 2:i + 1 + n])
        i += 2 + n
    return out


def _angles(payload: bytes) -> tuple[int, int, int, int]:
    s16 = lambda i: int.from_bytes(payload[i:i + 2], "big", signed=True)  # noqa: E731
    return s16(18), s16(20), s16(22), s16(24)


def _device(**kw) -> WhillDevice:
    dev = WhillDevice.from_model(load_model(), **kw)
    dev.start()
    return dev


def _drive(dev, cmd: bytes, seconds: float, t0: float = 0.0) -> list[bytes]:
    """Send ``cmd`` every 20 ms and tick every 10 ms; the data set 1 payloads sent."""
    out = []
    for k in range(int(round(seconds / 0.01))):
        t = t0 + 0.01 * k
        if k % 2 == 0:
            dev.receive(cmd, now=t)
        out += _frames(dev.tick(now=t))
    return out


def test_the_emulator_does_not_import_the_client():
    tree = ast.parse(SRC.read_text())
    names = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    names |= {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    assert not {m for m in names if m and ("whill" in m)}, names


def test_off_until_set_power_then_notice_and_streaming_at_the_interval():
    dev = _device()
    dev.receive(START_20MS, now=0.0)
    frames = _drive(dev, joystick(50, 0), 0.2)
    assert len(frames) == 10 and all(p[26] == 0 for p in frames)  # power status off
    assert dev.chair.true_pose == (0.0, 0.0, 0.0)  # an off chair does not move
    assert dev.receive(POWER_ON, now=0.2) == _frame(0x52)  # the power-on notice
    assert dev.receive(POWER_ON, now=0.2) == b""  # the SDK's second SetPower: already on
    frames = _drive(dev, joystick(50, 0), 1.0, t0=0.2)
    assert len(frames) == 50 and all(p[26] == 1 and len(p) == 30 for p in frames)
    stamps = [p[29] for p in frames]
    assert {(b - a) % 201 for a, b in zip(stamps, stamps[1:])} == {20}
    assert dev.chair.true_pose[0] > 0.1
    dev.receive(STOP, now=1.2)
    assert _drive(dev, joystick(50, 0), 0.2, t0=1.2) == []


def test_forward_right_angle_decreases_and_side_positive_turns_clockwise():
    dev = _device(powered=True)
    dev.receive(START_20MS, now=0.0)
    frames = _drive(dev, joystick(60, 0), 1.0)
    (r0, l0, _, _), (r1, l1, sr, sl) = _angles(frames[5]), _angles(frames[-1])
    assert r1 < r0 and l1 > l0 and sr < 0 < sl
    assert dev.chair.true_velocity[0] > 0.3
    frames = _drive(dev, joystick(0, 60), 1.5, t0=1.0)
    assert dev.chair.true_velocity[1] < -0.3  # clockwise
    # u = native / map: joystick 60 is u1 = 1.0 on the default map (60 per unit)
    assert dev.command.u2 == pytest.approx(-1.0) and dev.command.u1 == 0.0


def test_velocity_mode_maps_front_and_side_in_0p004_kmh():
    dev = _device(powered=True)
    dev.receive(START_20MS + velocity(900, -446), now=0.0)
    assert dev.command.u1 == pytest.approx(1.0)  # 900 units = 1 m/s
    assert dev.command.u2 == pytest.approx(446 / (900 * 0.496))  # side < 0: counter-clockwise


def test_maps_come_from_the_models_backend_section():
    model = parse_model("[backend.whill]\nfront_per_u = 40.0\nside_per_u = 20.0\n",
                        source="m.toml", require_plant=False)
    dev = WhillDevice.from_model(model, powered=True)
    dev.start()
    dev.receive(joystick(40, -20), now=0.0)
    assert (dev.command.u1, dev.command.u2) == (pytest.approx(1.0), pytest.approx(1.0))


def test_neutral_and_the_command_timeout_stop_the_chair():
    dev = _device(powered=True, command_timeout_s=0.2)
    dev.receive(START_20MS, now=0.0)
    _drive(dev, joystick(80, 0), 1.5)
    assert dev.chair.true_velocity[0] > 0.5
    for k in range(150, 160):  # no more set-points: 0.2 s later the chair stops itself
        dev.tick(now=0.01 * k)
    assert dev.command.enable
    for k in range(160, 400):
        dev.tick(now=0.01 * k)
    assert dev.timeouts == 1 and dev.chair.braking and dev.chair.true_velocity == (0.0, 0.0)
    dev.receive(joystick(80, 0), now=4.0)
    assert dev.command.enable
    dev.receive(joystick(0, 0), now=4.0)
    assert not dev.command.enable  # a centred stick stops the chair at its brake limits


def test_a_neutral_on_the_way_down_does_not_latch_the_brakes_and_rest_is_held():
    """A real WHILL brakes at a centred stick and holds with its brakes at rest, but follows
    the next command at once. Before, one neutral frame at speed latched the emulated brakes
    down to rest, the commands meanwhile ignored; at rest they released into the stop ramp's
    reverse set-points and the chair rolled back (7.4 mm/s measured in the fault matrix)."""
    dev = _device(powered=True)
    dev.receive(START_20MS, now=0.0)
    _drive(dev, joystick(60, 0), 2.0)
    v0 = dev.chair.true_velocity[0]
    assert v0 > 0.5
    _drive(dev, joystick(0, 0), 0.02, t0=2.0)  # one neutral frame: braking
    assert dev.chair.braking
    v1 = dev.chair.true_velocity[0]
    assert 0.0 < v1 < v0
    _drive(dev, joystick(30, 0), 0.02, t0=2.02)  # the next command takes over from there
    assert not dev.chair.braking
    assert abs(dev.chair.true_velocity[0] - v1) < 0.05  # no jump in speed
    # slowing down with a reverse stick, the way a stop ramp through zero does, then neutral
    _drive(dev, joystick(-20, 0), 0.6, t0=2.04)
    _drive(dev, joystick(0, 0), 3.0, t0=2.64)
    v = []
    for k in range(300):  # neutral at rest: the brakes hold, nothing rolls
        dev.receive(joystick(0, 0), now=5.64 + 0.01 * k)
        dev.tick(now=5.64 + 0.01 * k)
        v.append(dev.chair.true_velocity[0])
    assert dev.chair.braking and max(abs(x) for x in v) == 0.0


@pytest.mark.parametrize("kind", ["error", "power_off", "silence", "slow", "speed"])
def test_injected_faults(kind):
    dev = _device(powered=True, faults=[(kind, 1.0)], error_code=0x22)
    dev.receive(START_20MS, now=0.0)
    before = _drive(dev, joystick(60, 0), 1.0)
    after = _drive(dev, joystick(60, 0), 1.0, t0=1.0)
    assert len(before) == 50
    if kind == "silence":
        assert after == []
    elif kind == "slow":
        assert 15 <= len(after) <= 18  # every 60 ms
    elif kind == "error":
        assert {p[28] for p in after} == {0x22} and not dev.command.enable
    elif kind == "power_off":
        assert {p[26] for p in after} == {0} and not dev.command.enable
    else:  # speed: the reported speed no longer matches the angles (twice the rim speed)
        r0, l0, _, _ = _angles(after[-2])
        r1, l1, _, sl = _angles(after[-1])
        rim = (l1 - l0) * 1e-3 / 0.02 * (0.35 / 2)  # the chair's own wheel
        firmware = rim * 0.265 / 0.35
        assert sl * 0.004 / 3.6 == pytest.approx(2 * firmware, rel=0.1)


def test_bad_frames_are_counted_and_skipped():
    dev = _device(powered=True)
    bad = bytearray(joystick(50, 0))
    bad[-1] ^= 1
    dev.receive(b"\x01\x02" + bytes(bad) + joystick(30, 0), now=0.0)
    assert dev.bad_frames >= 2 and dev.native == (30, 0)


def test_fault_specs_are_checked():
    assert parse_device_faults(["error@2.5", "slow@0"]) == [("error", 2.5), ("slow", 0.0)]
    for bad in ("boom@1", "error@", "error@-1", "error@nan"):
        with pytest.raises(HardwareError, match="--fault"):
            parse_device_faults([bad])


def test_lockstep_answers_each_set_point_with_one_interval():
    dev = _device(powered=True, lockstep=True)
    first = _frames(dev.receive(START_20MS, now=0.0))  # the stream starts with the data set of now
    assert len(first) == 1 and first[0][29] == 0 and dev.chair.t == 0.0
    frames = [_frames(dev.receive(joystick(60, 0), now=0.0)) for _ in range(50)]
    assert all(len(f) == 1 for f in frames)
    assert dev.chair.t == pytest.approx(1.0)
    stamps = [f[0][29] for f in frames]
    assert {(b - a) % 201 for a, b in zip(stamps, stamps[1:])} == {20}
    assert dev.chair.true_pose[0] > 0.2  # one second of u1 = 1 (g21 bends it slightly)


def test_lockstep_hold_to_streams_every_interval_end_on_the_way():
    """A host that reads late (``hold_to``): the chair follows the last command up to the
    host's time with the data set 1 of every interval's end on the way (the real chair
    streams on), and the next set-point holds to the end of the interval that time is in."""
    dev = _device(powered=True, lockstep=True)
    dev.receive(START_20MS, now=0.0)
    assert len(_frames(dev.receive(joystick(60, 0), now=0.0))) == 1  # at 20 ms
    late = _frames(dev.hold_to(0.056))
    assert [f[29] for f in late] == [40] and dev.chair.t == pytest.approx(0.056)
    assert dev.hold_to(0.056) == dev.hold_to(0.03) == b""
    (answer,) = _frames(dev.receive(joystick(60, 0), now=0.0))
    assert answer[29] == 60 and dev.chair.t == pytest.approx(0.06)
    assert [f[29] for f in _frames(dev.hold_to(0.1))] == [80, 100]


def test_lockstep_tells_the_host_clock_of_each_unanswered_set_point():
    """A silent (or slow) lock-step WHILL answers set-points with nothing and says so, once
    per set-point: the host's lock-step clock then ends that wait at once."""
    dev = _device(powered=True, lockstep=True, faults=[("slow", 0.0)])
    dev.receive(START_20MS, now=0.0)
    answers = [dev.receive(joystick(60, 0), now=0.0) for _ in range(6)]
    assert [bool(a) for a in answers] == [False, False, True, False, False, True]
    assert len(dev.unanswered) == 4
    assert [dev.unanswered.take() for _ in range(5)] == [True] * 4 + [False]
    dev.inject("silence")
    assert dev.receive(joystick(60, 0), now=0.0) == b"" and dev.unanswered.take()
    dev.receive(joystick(60, 0), now=0.0)
    dev.receive(STOP, now=0.0)  # a stream stopped: what went unanswered before is forgotten
    assert not dev.unanswered.take()
