"""The binary serial protocol: CRC, framing, round trips, rejection and counting, resync (H1-H3)."""

from __future__ import annotations

import math
import random
import struct

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from chairpilot.hw_io.errors import ProtocolError
from chairpilot.hw_io.protocol import (FLAG, MAX_BODY, MESSAGE_TYPES, Brake, DeviceInfo, Encoder, Frame,
                            FrameParser, Hello, ParserState, SetPoint, WatchdogConfig,
                            WatchdogQuery, WatchdogStatus, crc16_ccitt_false, decode_body,
                            encode_body, encode_frame, seq_delta, stuff, unstuff)
from chairpilot.runtime.odometry import tick_delta


def _crc_bitwise(data: bytes) -> int:
    """Textbook CRC-16/CCITT-FALSE, bit by bit (the reference the fast one is checked against)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert _crc_bitwise(b"123456789") == 0x29B1


@given(st.binary(max_size=64))
def test_crc_matches_bitwise_reference(data):
    assert crc16_ccitt_false(data) == _crc_bitwise(data)


# ------------------------------------------------------------------ strategies, one per type

u8, u16, u32 = (st.integers(0, (1 << b) - 1) for b in (8, 16, 32))
f32 = st.floats(width=32, allow_nan=False, allow_infinity=False)
STRATEGIES = {
    Hello: st.builds(Hello, u8),
    SetPoint: st.builds(SetPoint, f32, f32, enable=st.booleans()),
    WatchdogConfig: st.builds(WatchdogConfig, u16),
    WatchdogQuery: st.just(WatchdogQuery()),
    Brake: st.builds(Brake, u8),
    Encoder: st.builds(Encoder, st.integers(0, (1 << 64) - 1), u32, u32, st.integers(0, 15)),
    DeviceInfo: st.builds(DeviceInfo, u8, st.sampled_from([16, 32]), u32, u32, u32),
    WatchdogStatus: st.builds(WatchdogStatus, u16, st.booleans()),
}
messages = st.one_of(*STRATEGIES.values())


def test_every_message_type_has_a_strategy():
    assert set(STRATEGIES) == set(MESSAGE_TYPES.values())
    assert {type(_from_bytes(i, bytes(17))) for i in range(64)} == set(MESSAGE_TYPES.values())
    assert max(c.FORMAT.size for c in MESSAGE_TYPES.values()) == 17


@given(messages, u16)
def test_round_trip_from_field_strategies(msg, seq):
    assert FrameParser().feed(encode_frame(msg, seq=seq)) == [Frame(seq, msg)]


def _from_bytes(index: int, raw: bytes):
    """A message of type number ``index`` whose fields are drawn from the raw bytes: every bit
    pattern of every field occurs (float32 subnormals, 0x7E/0x7D bytes that need escaping, ...);
    only values the message cannot hold (non-finite floats, reserved bits) are mapped away."""
    cls = list(MESSAGE_TYPES.values())[index % len(MESSAGE_TYPES)]
    fields = list(cls.FORMAT.unpack(raw[:cls.FORMAT.size]))
    if cls is SetPoint:
        fields = [v if math.isfinite(v) else 0.0 for v in fields[:2]] + [bool(fields[2] & 1)]
        return SetPoint(fields[0], fields[1], enable=fields[2])
    if cls is Encoder:
        fields[3] &= 0x0F
    if cls is DeviceInfo:
        fields[1] = 16 if fields[1] & 1 else 32
    if cls is WatchdogStatus:
        fields[1] = bool(fields[1] & 1)
    return cls(*fields)


@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(min_size=40, max_size=40))
def test_round_trip_every_message_type(raw):
    """10^4 random frames of every type, each followed by another and the pair cut at a random
    byte (as a port delivers them): decoded exactly, nothing rejected. (Everything is drawn from
    one byte string: hypothesis' cost per example is then about 0.5 ms.)"""
    i, j, seq, cut = struct.unpack_from("<BBHH", raw)
    msg, follower = _from_bytes(i, raw[6:23]), _from_bytes(j, raw[23:40])
    wire = encode_frame(msg, seq=seq) + encode_frame(follower, seq=(seq + 1) & 0xFFFF)
    cut %= len(wire) + 1
    parser = FrameParser()
    out = parser.feed(wire[:cut]) + parser.feed(wire[cut:])
    assert out == [Frame(seq, msg), Frame((seq + 1) & 0xFFFF, follower)]
    assert parser.stats.bad_frames == 0 and parser.stats.frames == 2


@given(st.binary(max_size=80))
def test_stuffing_is_invertible_and_hides_the_flag(body):
    s = stuff(body)
    assert FLAG not in s
    assert unstuff(s) == body


def test_encoder_refuses_invalid_fields():
    for bad in (SetPoint(math.nan, 0.0, enable=True), SetPoint(0.0, math.inf, enable=True),
                SetPoint(1e39, 0.0, enable=True), SetPoint(0.0, 0.0, enable=1),
                Encoder(0, -1, 0), Encoder(0, 1 << 32, 0), Encoder(0, 0, 0, 256),
                WatchdogConfig(70000), DeviceInfo(1, 24, 4096, 20000)):
        with pytest.raises(ProtocolError):
            encode_frame(bad, seq=0)
    with pytest.raises(ProtocolError):
        encode_frame(Hello(), seq=65536)


# ------------------------------------------------------------------ H1: 10^5 corrupted frames

def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _good(rng: random.Random, seq: int) -> tuple[Frame, bytes]:
    kind = rng.randrange(3)
    if kind == 0:
        msg = Encoder(rng.getrandbits(40), rng.getrandbits(32), rng.getrandbits(32),
                      rng.getrandbits(4))
    elif kind == 1:  # values chosen so that escapes (0x7D, 0x7E bytes) are frequent
        msg = SetPoint(struct.unpack("<f", bytes([0x7E, 0x7D, rng.getrandbits(8), 0x3F]))[0],
                       _f32(rng.uniform(-2, 2)), enable=rng.random() < 0.5)
    else:
        msg = WatchdogStatus(rng.choice([0x7E7D, 0x7D7E, rng.getrandbits(16)]), rng.random() < .5)
    return Frame(seq, msg), encode_frame(msg, seq=seq)


def _not_flag(rng: random.Random, avoid: int | None = None) -> int:
    while True:
        v = rng.getrandbits(8)
        if v != FLAG and v != avoid:
            return v


def _corrupt(rng: random.Random, frame: bytes) -> tuple[bytes, str]:
    """One corrupted frame (opening and closing flag included) and its kind.

    Corruptions never create a flag byte: a new flag would legitimately cut one frame into two.
    """
    body = bytearray(frame[1:-1])  # stuffed body between the two flags
    kind = rng.randrange(9)
    if kind == 0:  # substitute one byte of the body
        i = rng.randrange(len(body))
        body[i] = _not_flag(rng, body[i])
    elif kind == 1:  # flip one bit of the body
        i = rng.randrange(len(body))
        bit = rng.randrange(8)
        if body[i] ^ (1 << bit) == FLAG:
            bit = (bit + 1) % 8 if body[i] ^ (1 << ((bit + 1) % 8)) != FLAG else (bit + 2) % 8
        body[i] ^= 1 << bit
    elif kind == 2:  # truncate the tail of the body
        del body[len(body) - rng.randint(1, len(body) - 1):]
    elif kind == 3:  # insert a byte
        body.insert(rng.randrange(len(body) + 1), _not_flag(rng))
    elif kind == 4:  # the opening flag itself is damaged
        return bytes([_not_flag(rng)]) + bytes(body) + bytes([FLAG]), "flag"
    elif kind == 5:  # valid CRC, unknown message type
        t = rng.choice([0x00, 0x06, 0x7F, 0x80, 0x84, 0xFF])
        return bytes([FLAG]) + stuff(encode_body(t, b"\x01\x02", seq=1)) + bytes([FLAG]), "type"
    elif kind == 6:  # valid CRC, wrong payload size for a known type
        t = rng.choice(list(MESSAGE_TYPES))
        size = MESSAGE_TYPES[t].FORMAT.size + rng.choice([-1, 1, 3])
        payload = rng.randbytes(max(size, 0))
        if MESSAGE_TYPES[t].FORMAT.size == 0:
            payload = b"\x00"
        return bytes([FLAG]) + stuff(encode_body(t, payload, seq=2)) + bytes([FLAG]), "length"
    elif kind == 7:  # valid CRC, values refused (NaN set-point, reserved flag bits)
        payload = rng.choice([struct.pack("<ffB", math.nan, 0.0, 1),
                              struct.pack("<ffB", 0.1, 0.2, 0x81)])
        return (bytes([FLAG]) + stuff(encode_body(SetPoint.TYPE, payload, seq=3)) +
                bytes([FLAG])), "payload"
    else:  # a run longer than any frame without a closing flag
        junk = rng.randbytes(2 * MAX_BODY + rng.randint(1, 20)).replace(bytes([FLAG]), b"\x00")
        return bytes([FLAG]) + junk + bytes([FLAG]), "overlong"
    return bytes([FLAG]) + bytes(body) + bytes([FLAG]), "random"


def _corrupted_stream(n_bad: int, seed: int):
    rng = random.Random(seed)
    parts, good, kinds = [], [], {}
    frame, wire = _good(rng, 0)  # starts with a good frame: the parser leaves HUNT on its flag
    parts.append(wire)
    good.append(frame)
    bad = 0
    while bad < n_bad:
        frame, wire = _good(rng, len(good) & 0xFFFF)
        if rng.random() < 0.4:  # runs of consecutive corrupted frames occur
            good.append(frame)
            parts.append(wire)
        else:
            wire, kind = _corrupt(rng, wire)
            kinds[kind] = kinds.get(kind, 0) + 1
            parts.append(wire)
            bad += 1
    return b"".join(parts), good, kinds


@pytest.mark.parametrize("n_bad", [100_000])
def test_corrupted_frames_are_counted_exactly_and_change_nothing(n_bad):
    wire, good, kinds = _corrupted_stream(n_bad, seed=1)
    parser = FrameParser()
    rng = random.Random(2)
    out, i = [], 0
    while i < len(wire):  # random chunking, as bytes arrive from a port
        j = i + rng.randint(1, 400)
        out += parser.feed(wire[i:j])
        i = j
    s = parser.stats
    assert s.bad_frames == n_bad
    assert out == good  # every valid frame decodes, in order, unchanged
    assert s.unknown_type == kinds["type"]
    assert s.bad_payload == kinds["payload"]
    assert s.bad_length >= kinds["length"] + kinds["overlong"]
    assert s.bad_crc > 0 and s.bad_escape > 0  # the random corruptions exercise both checks
    assert set(kinds) == {"random", "flag", "type", "length", "payload", "overlong"}


def test_bad_frame_between_good_frames_changes_nothing():
    a = encode_frame(SetPoint(0.5, 0.1, enable=True), seq=1)
    b = encode_frame(SetPoint(0.0, 0.0, enable=False), seq=2)
    nan = bytes([FLAG]) + stuff(encode_body(SetPoint.TYPE, struct.pack("<ffB", math.nan, 0, 1),
                                            seq=9)) + bytes([FLAG])
    p = FrameParser()
    assert [f.seq for f in p.feed(a)] == [1]
    assert p.feed(nan) == []
    assert p.state is ParserState.FRAME and p.pending == 0
    assert [f.seq for f in p.feed(b)] == [2]
    assert p.stats.bad_payload == 1 and p.stats.frames == 2


def test_decode_body_reports_reason():
    good = encode_body(Brake.TYPE, b"\x00", seq=5)
    assert decode_body(good) == Frame(5, Brake(0))
    bad = bytearray(good)
    bad[-1] ^= 0x01
    with pytest.raises(ProtocolError, match="CRC"):
        decode_body(bytes(bad))


# ------------------------------------------------------------------ H2: resynchronisation

@settings(max_examples=300, deadline=None)
@given(st.binary(min_size=1, max_size=300), st.lists(st.tuples(messages, u16), min_size=2,
                                                     max_size=4), st.booleans())
def test_resync_after_garbage(garbage, items, started):
    """Whatever the garbage (flags and escapes included), every frame after it decodes: the
    parser resynchronises at the very next frame (H2 asks for at most two)."""
    frames = [encode_frame(m, seq=s) for m, s in items]
    p = FrameParser()
    if started:  # garbage in the middle of a stream, after a good frame
        assert len(p.feed(frames[0])) == 1
    out = p.feed(garbage + b"".join(frames[1:]))
    assert out == [Frame(s, m) for m, s in items[1:]]


def test_garbage_before_first_flag_is_skipped_not_counted():
    p = FrameParser()
    p.feed(b"\x01\x02\x03")
    assert p.state is ParserState.HUNT
    assert p.stats.skipped_bytes == 3 and p.stats.bad_frames == 0


def test_overlong_run_is_counted_once():
    p = FrameParser()
    p.feed(bytes([FLAG]) + b"\x55" * (10 * MAX_BODY))
    p.feed(b"\x55" * 100)
    assert p.stats.bad_length == 1 and p.pending == 0
    assert p.feed(encode_frame(Hello(), seq=3)) == [Frame(3, Hello())]


# ------------------------------------------------------------------ H3: counters and sequences

@given(st.sampled_from([16, 32]), st.integers(0, (1 << 32) - 1), st.data())
def test_encoder_counters_wrap_in_both_directions(bits, start, data):
    """Raw counters travel unchanged in the 32-bit fields; the signed modular difference of two
    decoded frames is the true increment across the 16- or 32-bit wrap, forwards or backwards."""
    mod = 1 << bits
    half = mod >> 1
    d_r = data.draw(st.integers(-half, half - 1))
    d_l = data.draw(st.integers(-half, half - 1))
    c0 = start % mod
    f1 = encode_frame(Encoder(0, c0, c0), seq=0)
    f2 = encode_frame(Encoder(20_000, (c0 + d_r) % mod, (c0 + d_l) % mod), seq=1)
    m1, m2 = (f.message for f in FrameParser().feed(f1 + f2))
    assert m1.ticks_right == c0
    assert tick_delta(m2.ticks_right, m1.ticks_right, bits) == d_r
    assert tick_delta(m2.ticks_left, m1.ticks_left, bits) == d_l


def test_encoder_counters_at_the_wrap_edges():
    for value in (0, 1, 0xFFFF, 0x10000, 0xFFFFFFFE, 0xFFFFFFFF):
        (f,) = FrameParser().feed(encode_frame(Encoder(1, value, value), seq=0))
        assert f.message.ticks_right == value == f.message.ticks_left
    assert tick_delta(0x0000_0003, 0xFFFF_FFFD, 32) == 6
    assert tick_delta(0xFFFF_FFFD, 0x0000_0003, 32) == -6
    assert tick_delta(0x0003, 0xFFFD, 16) == 6


@given(u16, st.integers(-32768, 32767))
def test_sequence_delta_wraps(old, d):
    assert seq_delta((old + d) & 0xFFFF, old) == d
