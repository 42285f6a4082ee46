"""The wire protocol: framing, CRC, and a decoder that never turns garbage into numbers."""

import binascii
import struct

from hypothesis import given, settings
from hypothesis import strategies as st

from twabr_drake.hardware import protocol
from twabr_drake.hardware.protocol import FrameDecoder, cobs_decode, cobs_encode, encode

SENSOR_PAYLOAD = (123456, 1000, -999, -120, 3, 8000, 5, -7, 2, protocol.FLAG_ARMED)


def test_crc_is_ccitt_false():
    # the standard check value of CRC-16/CCITT-FALSE
    assert binascii.crc_hqx(b"123456789", 0xFFFF) == 0x29B1


def test_frame_layout_is_as_documented():
    frame = encode(protocol.SENSOR, 0x0102, SENSOR_PAYLOAD)
    assert frame.endswith(b"\x00") and b"\x00" not in frame[:-1]
    raw = cobs_decode(frame[:-1])
    assert raw[0] == protocol.VERSION and raw[1] == protocol.SENSOR
    assert struct.unpack("<H", raw[2:4])[0] == 0x0102
    assert len(raw) == 4 + 26 + 2 == protocol.MAX_FRAME
    assert struct.unpack("<H", raw[-2:])[0] == binascii.crc_hqx(raw[:-2], 0xFFFF)
    assert struct.unpack("<IiihhhhhhH", raw[4:-2]) == SENSOR_PAYLOAD
    assert len(encode(protocol.TORQUE, 1, (0.1, -0.2))) == 1 + 4 + 8 + 2 + 1
    assert len(encode(protocol.ARM, 2)) == 1 + 4 + 2 + 1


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
    body = struct.pack("<BBH", protocol.VERSION, protocol.SENSOR, 3) + bytes(40)
    oversized = cobs_encode(body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF))) + b"\x00"
    bad_version = bytearray(cobs_decode(encode(protocol.SENSOR, 4, SENSOR_PAYLOAD)[:-1]))
    bad_version[0] = 2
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
