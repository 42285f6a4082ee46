"""The wire protocol: framing, CRC, and a decoder that never turns garbage into numbers."""

import binascii
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twabr_drake.hardware import protocol
from twabr_drake.hardware.protocol import FrameDecoder, cobs_decode, cobs_encode, encode

SENSOR_PAYLOAD = (123456, 1000, -999, -120, 3, 8000, 5, -7, 2, protocol.FLAG_ARMED)


def test_crc_is_ccitt_false():
    """The CRC in the project's own frames is CRC-16/CCITT-FALSE: a bitwise reference
    with the published check value 0x29B1 (of b"123456789") gives the frame's CRC."""
    from test_protocol_vectors import CHECK_INPUT, CHECK_VALUE, crc16_ccitt_false

    assert crc16_ccitt_false(CHECK_INPUT) == CHECK_VALUE
    for msg_type, seq, payload in ((protocol.SENSOR, 0x0102, SENSOR_PAYLOAD), (protocol.TORQUE, 3, (0.5, -0.5)),
                                   (protocol.HEARTBEAT, 65535, ())):
        raw = cobs_decode(encode(msg_type, seq, payload)[:-1])
        assert raw[-2:] == struct.pack("<H", crc16_ccitt_false(raw[:-2]))


def test_frame_layout_is_as_documented():
    frame = encode(protocol.SENSOR, 0x0102, SENSOR_PAYLOAD)
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1]
    raw = cobs_decode(frame[:-1])
    assert raw[0] == protocol.VERSION and raw[1] == protocol.SENSOR
    assert struct.unpack("<H", raw[2:4])[0] == 0x0102
    assert len(raw) == 4 + 26 + 2
    assert struct.unpack("<H", raw[-2:])[0] == binascii.crc_hqx(raw[:-2], 0xFFFF)
    assert struct.unpack("<IiihhhhhhH", raw[4:-2]) == SENSOR_PAYLOAD
    assert len(encode(protocol.TORQUE, 1, (0.1, -0.2))) == 1 + 4 + 8 + 2 + 1
    assert len(encode(protocol.ARM, 2)) == 1 + 4 + 2 + 1


@settings(deadline=None)  # no wall-clock deadline: a busy machine is not a failure
@given(st.binary(max_size=600))
def test_cobs_round_trip(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert cobs_decode(encoded) == data


def test_round_trip_and_sequence():
    dec = FrameDecoder()
    stream = b"".join(encode(protocol.SENSOR, seq, SENSOR_PAYLOAD) for seq in (7, 8, 8, 6, 9))
    frames = dec.feed(stream)
    assert [f.seq for f in frames] == [7, 8, 9]
    assert all(f.payload == SENSOR_PAYLOAD for f in frames)
    assert dec.stats.replayed == 2 and dec.stats.frames == 3
    # sequence numbers wrap at 2^16
    dec = FrameDecoder()
    wrap = b"".join(encode(protocol.SENSOR, seq, SENSOR_PAYLOAD) for seq in (65534, 65535, 0, 1, 65535))
    assert [f.seq for f in dec.feed(wrap)] == [65534, 65535, 0, 1]
    assert dec.stats.replayed == 1


def test_split_across_reads():
    dec = FrameDecoder()
    frame = encode(protocol.SENSOR, 1, SENSOR_PAYLOAD)
    assert dec.feed(frame[:5]) == [] and dec.feed(frame[5:-1]) == []
    assert len(dec.feed(frame[-1:])) == 1


def test_wrong_type_truncated_oversized_are_dropped_and_counted():
    dec = FrameDecoder(accept=(protocol.SENSOR,))
    torque = encode(protocol.TORQUE, 1, (0.1, 0.2))
    truncated = encode(protocol.SENSOR, 2, SENSOR_PAYLOAD)[:-6] + b"\x00"
    body = struct.pack("<BBH", protocol.VERSION, protocol.SENSOR, 3) + bytes(60)  # beyond the longest (v2) frame
    oversized = cobs_encode(body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))) + b"\x00"
    bad_version = bytearray(cobs_decode(encode(protocol.SENSOR, 4, SENSOR_PAYLOAD)[:-1]))
    bad_version[0] = 3  # no such version
    bad_version[-2:] = struct.pack("<H", binascii.crc_hqx(bytes(bad_version[:-2]), 0xFFFF))
    junk = cobs_encode(bytes(bad_version)) + b"\x00"
    assert dec.feed(torque + truncated + oversized + junk + b"\x01" * 500 + b"\x00") == []
    s = dec.stats
    assert s.frames == 0 and s.malformed + s.crc_errors == 3 and s.oversized == 2
    # and it recovers at the next good frame
    assert len(dec.feed(encode(protocol.SENSOR, 5, SENSOR_PAYLOAD))) == 1


def test_every_single_byte_error_is_caught():
    frame = encode(protocol.SENSOR, 11, SENSOR_PAYLOAD)
    for i in range(len(frame) - 1):
        for flip in (0x01, 0x80, 0xFF):
            bad = bytearray(frame)
            bad[i] ^= flip
            dec = FrameDecoder()
            assert dec.feed(bytes(bad)) == [], (i, flip)


@settings(max_examples=400, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=80), st.just(b"\x00"),
                          st.builds(lambda seq, cut: encode(protocol.SENSOR, seq, SENSOR_PAYLOAD)[:cut],
                                    st.integers(0, 65535), st.integers(0, 32))), max_size=40))
def test_fuzz_garbage_never_raises_and_never_yields_a_value(chunks):
    """Arbitrary bytes, delimiters and truncated frames: no exception, no frame."""
    dec = FrameDecoder()
    for chunk in chunks:
        assert dec.feed(chunk) == []


# ------------------------------------------------------------------ version 2
SENSOR_V2 = SENSOR_PAYLOAD[:-1] + (protocol.FLAG_ARMED | protocol.FLAG_ACK_VALID, 0xBEEF)
TELEMETRY_V2 = (4000000, (0.5, -0.25, 0.125, 1.0, -2.0, 4.0), 0.1, -0.2, 1.5, -0.75, 12345,
                protocol.FLAG_ARMED | protocol.FLAG_ONBOARD | protocol.FLAG_ACK_VALID, 77)


def _frame(version, msg_type, seq, payload_bytes):
    """A frame built by hand from the spec's table (RULES.md / docs/protocol.md)."""
    body = struct.pack("<BBH", version, msg_type, seq) + payload_bytes
    return body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))


@pytest.mark.parametrize("msg_type, payload, payload_bytes", [
    (protocol.SENSOR, SENSOR_V2, struct.pack("<IiihhhhhhHH", *SENSOR_V2)),
    (protocol.TELEMETRY, TELEMETRY_V2, struct.pack("<I", 4000000) + struct.pack("<6f", *TELEMETRY_V2[1])
     + struct.pack("<4f", 0.1, -0.2, 1.5, -0.75) + struct.pack("<IHH", 12345, TELEMETRY_V2[7], 77)),
    (protocol.TORQUE, (0.5, -0.5), struct.pack("<ff", 0.5, -0.5)),
    (protocol.ARM, (protocol.MODE_ONBOARD,), b"\x01"),
    (protocol.ARM, (protocol.MODE_HOST,), b"\x00"),
    (protocol.DISARM, (), b""),
    (protocol.HEARTBEAT, (), b""),
    (protocol.REFERENCE, (1.0, -0.5), struct.pack("<ff", 1.0, -0.5)),
    (protocol.SYNC, (123,), struct.pack("<I", 123)),
])
def test_v2_layouts_are_as_specified(msg_type, payload, payload_bytes):
    sizes = {protocol.SENSOR: 28, protocol.TELEMETRY: 52, protocol.TORQUE: 8, protocol.ARM: 1, protocol.DISARM: 0,
             protocol.HEARTBEAT: 0, protocol.REFERENCE: 8, protocol.SYNC: 4}
    assert len(payload_bytes) == sizes[msg_type]
    wire = encode(msg_type, 0x0304, payload, version=protocol.V2)
    assert wire.endswith(b"\x00") and b"\x00" not in wire[:-1]
    assert cobs_decode(wire[:-1]) == _frame(2, msg_type, 0x0304, payload_bytes)
    (frame,) = FrameDecoder(accept=protocol.MESSAGE_TYPES).feed(wire)
    assert frame.version == 2 and frame.type == msg_type and frame.seq == 0x0304
    if msg_type not in (protocol.TORQUE, protocol.REFERENCE, protocol.TELEMETRY):  # floats round to float32
        assert frame.payload == payload


def test_v2_longest_frame_and_oversize_limit():
    assert protocol.MAX_FRAME == 4 + 52 + 2 == 58
    wire = encode(protocol.TELEMETRY, 1, TELEMETRY_V2, version=protocol.V2)
    assert len(wire) == 60 and protocol.MAX_ENCODED == len(wire) - 1  # 59 COBS bytes + the delimiter
    dec = FrameDecoder(accept=(protocol.TELEMETRY,))
    assert dec.feed(b"\x01" * 60 + b"\x00") == [] and dec.stats.oversized == 1
    assert len(dec.feed(wire)) == 1


def test_ack_seq_only_when_flagged():
    dec = FrameDecoder()
    (f,) = dec.feed(encode(protocol.SENSOR, 1, SENSOR_V2, version=2))
    assert f.ack_seq == 0xBEEF and f.sensor == SENSOR_V2[:10]
    (f,) = dec.feed(encode(protocol.SENSOR, 2, SENSOR_PAYLOAD[:-1] + (protocol.FLAG_ARMED, 5), version=2))
    assert f.ack_seq is None  # ACK_VALID clear
    (f,) = dec.feed(encode(protocol.SENSOR, 3, SENSOR_PAYLOAD))
    assert f.version == 1 and f.ack_seq is None and f.sensor == SENSOR_PAYLOAD


def test_size_is_checked_against_the_frames_own_version():
    """A v1-sized SENSOR labelled v2 (and the reverse), a v2 ARM with no mode byte,
    a v1 ARM with one: all dropped as malformed."""
    frames = [_frame(2, protocol.SENSOR, 1, struct.pack("<IiihhhhhhH", *SENSOR_PAYLOAD)),
              _frame(1, protocol.SENSOR, 2, struct.pack("<IiihhhhhhHH", *SENSOR_V2)),
              _frame(2, protocol.ARM, 3, b""), _frame(1, protocol.ARM, 4, b"\x00"),
              _frame(1, protocol.REFERENCE, 5, struct.pack("<ff", 0, 0)),  # no REFERENCE in v1
              _frame(1, protocol.TELEMETRY, 6, bytes(52))]
    dec = FrameDecoder(accept=protocol.MESSAGE_TYPES)
    assert dec.feed(b"".join(cobs_encode(f) + b"\x00" for f in frames)) == []
    assert dec.stats.malformed == len(frames)
    v1_only = FrameDecoder(versions=(protocol.V1,))  # a v1 robot drops every v2 frame as a bad version
    assert v1_only.feed(encode(protocol.SENSOR, 1, SENSOR_V2, version=2)) == []
    assert v1_only.stats.malformed == 1


def test_v1_frames_unchanged():
    """Version 1 encodings are byte for byte what they were (the v1 table)."""
    assert cobs_decode(encode(protocol.SENSOR, 9, SENSOR_PAYLOAD)[:-1]) == \
        _frame(1, protocol.SENSOR, 9, struct.pack("<IiihhhhhhH", *SENSOR_PAYLOAD))
    assert cobs_decode(encode(protocol.ARM, 9)[:-1]) == _frame(1, protocol.ARM, 9, b"")
