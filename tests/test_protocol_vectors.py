"""Known-answer vectors for the robot link's framing, derived by hand, not from the code.

COBS (S. Cheshire and M. Baker, "Consistent Overhead Byte Stuffing", IEEE/ACM
Trans. Networking 7(2), 1999): the data, with a zero logically appended, is cut
after each zero and after each run of 254 non-zero bytes; each piece is sent as
a code byte and its non-zero bytes, the code being 1 + the number of non-zero
bytes, except that a run of 254 non-zero bytes *not* followed by a zero is code
0xFF (no zero follows it when decoding). The paper's reference encoder
(StuffData) ends every packet with a code byte, so 254 non-zero bytes encode
as FF, the 254 bytes, 01. The phantom zero is dropped on decoding.

CRC-16/CCITT-FALSE: width 16, polynomial 0x1021, init 0xFFFF, no reflection,
no final xor; its published check value (the CRC of the ASCII string
"123456789", e.g. in Greg Cook's catalogue of parametrised CRC algorithms, and
``crc16_ccitt_false`` in every CRC catalogue) is 0x29B1. It is computed here bit
by bit, with no library, and compared with the CRC in the project's own frames.
"""

import struct

import pytest

from twabr_drake.hardware import protocol
from twabr_drake.hardware.protocol import FrameDecoder, cobs_decode, cobs_encode, encode

CHECK_INPUT = b"123456789"
CHECK_VALUE = 0x29B1  # CRC-16/CCITT-FALSE, published


def crc16_ccitt_false(data: bytes) -> int:
    """Bitwise reference: MSB first, poly 0x1021, init 0xFFFF, no reflection, xorout 0."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def test_reference_crc_has_the_published_check_value():
    assert crc16_ccitt_false(CHECK_INPUT) == CHECK_VALUE
    assert crc16_ccitt_false(b"") == 0xFFFF  # the init value, unchanged by no data


def unstuff(encoded: bytes) -> bytes:
    """An independent COBS decoder written from the paper's rule (for checking the encoder's frames)."""
    out, i = bytearray(), 0
    while i < len(encoded):
        code = encoded[i]
        assert code != 0
        out += encoded[i + 1:i + code]
        i += code
        if code != 0xFF:
            out.append(0)
    assert out[-1:] == b"\x00"
    return bytes(out[:-1])  # the phantom zero


RUN_254 = bytes(range(1, 255))  # 01 02 ... FE: 254 non-zero bytes
RUN_255 = bytes(range(1, 256))  # 01 02 ... FF: 255 non-zero bytes

VECTORS = [
    # (data, its COBS encoding by the paper's rules)
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (RUN_254[:253], b"\xfe" + RUN_254[:253]),  # 253: the longest ordinary block
    (RUN_254, b"\xff" + RUN_254 + b"\x01"),  # a full block, then the end's empty block
    (RUN_254 + b"\x00", b"\xff" + RUN_254 + b"\x01\x01"),
    (b"\x00" + RUN_254, b"\x01\xff" + RUN_254 + b"\x01"),
    (RUN_255, b"\xff" + RUN_254 + b"\x02\xff"),  # 254 + 1: the 255th byte starts a new block
    (RUN_255[1:] + b"\x00", b"\xff" + RUN_255[1:] + b"\x01\x01"),  # 02 ... FF 00
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),  # 03 ... FF 00 01
    (b"\x07" * 508, b"\xff" + b"\x07" * 254 + b"\xff" + b"\x07" * 254 + b"\x01"),  # two full blocks
    (b"\x07" * 509, b"\xff" + b"\x07" * 254 + b"\xff" + b"\x07" * 254 + b"\x02\x07"),
]


@pytest.mark.parametrize("data, encoded", VECTORS, ids=[f"len{len(d)}" for d, _ in VECTORS])
def test_cobs_known_answers(data, encoded):
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data
    assert unstuff(encoded) == data  # the vector itself obeys the paper's rule


def test_cobs_decoder_accepts_a_final_full_block_without_its_empty_code():
    """Encoders that drop the final 01 after a full block (the common optimization:
    FF + 254 bytes at a packet's end) still decode to the same data."""
    assert cobs_decode(b"\xff" + RUN_254) == RUN_254
    assert cobs_decode(b"\x01\xff" + RUN_254) == b"\x00" + RUN_254


@pytest.mark.parametrize("bad", [
    b"\x00",  # a zero is never a code
    b"\x05\x11\x22",  # the code runs past the end
    b"\x03\x11\x00",  # a zero inside a block
    b"\x02\x11\x00\x01",  # a zero where a code should be
    b"\xff" + RUN_254[:200],  # a full block cut short
])
def test_cobs_malformed_is_none(bad):
    assert cobs_decode(bad) is None


def test_cobs_overhead_bound():
    """At most one code byte per 254 data bytes, plus one (the paper's bound)."""
    for n in (0, 1, 253, 254, 255, 508, 509, 1000):
        assert len(cobs_encode(b"\x01" * n)) == n + n // 254 + 1, n
    assert protocol.MAX_ENCODED >= len(cobs_encode(b"\x01" * protocol.MAX_FRAME))


# ------------------------------------------------------------------ the project's frames

FRAMES = [
    (protocol.HEARTBEAT, 0, ()),
    (protocol.ARM, 1, ()),
    (protocol.DISARM, 0xFFFF, ()),
    (protocol.TORQUE, 0x0102, (0.25, -0.5)),
    (protocol.TORQUE, 7, (0.0, 0.0)),  # zeros in the payload: COBS must stuff them
    (protocol.SYNC, 300, (123456,)),
]


@pytest.mark.parametrize("msg_type, seq, payload", FRAMES)
def test_the_project_frames_carry_ccitt_false_crc(msg_type, seq, payload):
    """Each frame from protocol.encode: delimiter, COBS, header, payload, and a
    little-endian CRC that equals the bitwise reference over everything before it."""
    frame = encode(msg_type, seq, payload)
    assert frame[-1:] == b"\x00" and b"\x00" not in frame[:-1]
    raw = unstuff(frame[:-1])
    body, crc = raw[:-2], raw[-2:]
    version, t, s = struct.unpack("<BBH", body[:4])
    assert version >= 1 and t == msg_type and s == seq
    assert crc == struct.pack("<H", crc16_ccitt_false(body))  # low byte first
    # and CRC-16/CCITT-FALSE has no reflection: the CRC of body + CRC (big-endian) is zero
    assert crc16_ccitt_false(body + crc16_ccitt_false(body).to_bytes(2, "big")) == 0


def test_a_known_heartbeat_frame_byte_for_byte():
    """HEARTBEAT, seq 0x0201, version v: body v 13 01 02; its CRC by the reference, then COBS
    (no zero in the body, so one block of 6 bytes: code 07), then the delimiter."""
    frame = encode(protocol.HEARTBEAT, 0x0201)
    v = frame[1]
    body = bytes([v, 0x13, 0x01, 0x02])
    crc = crc16_ccitt_false(body)
    lo, hi = crc & 0xFF, crc >> 8
    assert 0 not in (lo, hi)  # (true for v = 1 and 2: the frame has no zero to stuff)
    assert frame == bytes([0x07, *body, lo, hi, 0x00])


def hand_frame(msg_type, seq, payload_bytes, version=1, crc=None):
    """A frame built without the project's encoder: struct, reference CRC, a reference COBS encoder."""
    body = struct.pack("<BBH", version, msg_type, seq) + payload_bytes
    raw = body + struct.pack("<H", crc16_ccitt_false(body) if crc is None else crc)
    out, block = bytearray(), bytearray()
    for byte in raw + b"\x00":  # the phantom zero
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block.clear()
    return bytes(out) + b"\x00"


def test_the_decoder_accepts_a_hand_built_v1_frame():
    payload = struct.pack("<ff", 0.125, -0.25)
    frames = FrameDecoder(accept=(protocol.TORQUE,)).feed(hand_frame(protocol.TORQUE, 9, payload))
    assert [(f.type, f.seq, f.payload) for f in frames] == [(protocol.TORQUE, 9, (0.125, -0.25))]


@pytest.mark.parametrize("crc_change", ["swapped", "off_by_one", "init_zero", "zero"])
def test_the_decoder_rejects_a_frame_with_another_crc(crc_change):
    payload = struct.pack("<ff", 0.125, -0.25)
    body = struct.pack("<BBH", 1, protocol.TORQUE, 9) + payload
    good = crc16_ccitt_false(body)
    wrong = {
        "swapped": ((good & 0xFF) << 8) | (good >> 8),
        "off_by_one": good ^ 0x0001,
        "init_zero": _crc_init_zero(body),
        "zero": 0,
    }[crc_change]
    assert wrong != good
    dec = FrameDecoder(accept=(protocol.TORQUE,))
    assert dec.feed(hand_frame(protocol.TORQUE, 9, payload, crc=wrong)) == []
    assert dec.stats.crc_errors == 1 and dec.stats.frames == 0


def _crc_init_zero(data):
    crc = 0
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = (((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)) & 0xFFFF
    return crc


def test_a_frame_of_exactly_the_longest_encoded_size_passes_and_one_byte_more_is_dropped():
    """The decoder's size limit is where the spec puts it: the longest valid frame decodes."""
    longest = max(protocol.PAYLOADS, key=lambda t: protocol.PAYLOADS[t].size)
    layout = protocol.PAYLOADS[longest]
    values = tuple(1 for _ in layout.unpack(bytes(layout.size)))
    frame = encode(longest, 5, values)
    assert len(frame) - 1 <= protocol.MAX_ENCODED
    assert len(FrameDecoder(accept=(longest,)).feed(frame)) == 1
    dec = FrameDecoder(accept=(longest,))
    assert dec.feed(b"\x01" * (protocol.MAX_ENCODED + 1) + b"\x00") == [] and dec.stats.oversized == 1
    dec = FrameDecoder(accept=(longest,))
    assert dec.feed(b"\x01" * protocol.MAX_ENCODED + b"\x00") == [] and dec.stats.oversized == 0


# ------------------------------------------------------------------ v2 telemetry, by hand

def test_a_hand_built_v2_telemetry_frame_decodes_field_by_field():
    """TELEMETRY (v2): uint32 t_us, float32 x_hat[6], T_r, T_l, x_r, alpha_r, uint32 step_cycles,
    uint16 flags, uint16 ack_seq (52 bytes, RULES' table); x_hat comes back as one 6-tuple."""
    x_hat = (0.5, -0.25, 1.5, 2.0, -0.125, 4.0)  # exact in float32
    values = (123456789, *x_hat, 0.0625, -0.0625, 1.0, 1.5, 4242, 0x0019, 513)
    payload = struct.pack("<I6f4fIHH", *values)
    assert len(payload) == 52
    frame = hand_frame(protocol.TELEMETRY, 77, payload, version=2)
    (got,) = FrameDecoder(accept=(protocol.TELEMETRY,)).feed(frame)
    assert (got.type, got.seq, got.version) == (protocol.TELEMETRY, 77, 2)
    assert got.payload == (123456789, x_hat, 0.0625, -0.0625, 1.0, 1.5, 4242, 0x0019, 513)
    # and the encoder writes the same bytes, from the decoded (nested) and from the flat form
    assert encode(protocol.TELEMETRY, 77, got.payload, version=2) == frame
    assert encode(protocol.TELEMETRY, 77, values, version=2) == frame
    assert len(frame) - 1 == 4 + 52 + 2 + 1 <= protocol.MAX_ENCODED  # 58 bytes, one COBS code


# ------------------------------------------------------------------ the decoder's bookkeeping

def test_replay_window_edges():
    """A seq is newer when it is 1 .. 2^15 - 1 ahead of the last one (mod 2^16): exactly at
    the edges, 32767 ahead (wrapped) is accepted, 32768 ahead and 0 ahead are replays."""
    payload = struct.pack("<ff", 0.0, 0.0)
    for last, seq, newer in ((40000, 40000 - 32769, True), (100, 100 + 32767, True), (100, 100 + 32768, False),
                             (5, 5, False), (65535, 0, True), (0, 65535, False)):
        dec = FrameDecoder(accept=(protocol.TORQUE,))
        assert len(dec.feed(hand_frame(protocol.TORQUE, last, payload))) == 1
        assert len(dec.feed(hand_frame(protocol.TORQUE, seq % 65536, payload))) == int(newer), (last, seq)
        assert dec.stats.replayed == int(not newer)


def test_each_drop_is_counted_once_in_its_own_counter():
    ok = hand_frame(protocol.TORQUE, 1, struct.pack("<ff", 0.0, 0.0))
    short = cobs_encode(b"\xff\xff") + b"\x00"  # 2 bytes: the CRC of nothing (0xFFFF), no header
    tiny = hand_frame(protocol.TORQUE, 2, b"")[:-1]  # a header, a valid CRC, no payload: wrong size
    dec = FrameDecoder(accept=(protocol.TORQUE,))
    assert dec.feed(short + tiny + b"\x00" + short) == []  # never raises on a frame shorter than a header
    assert (dec.stats.malformed, dec.stats.crc_errors, dec.stats.oversized, dec.stats.frames) == (3, 0, 0, 0)
    assert len(dec.feed(ok)) == 1 and dec.stats.frames == 1 and dec.stats.malformed == 3


def test_an_oversized_run_is_skipped_to_its_delimiter_across_reads():
    """An undelimited run longer than any frame, arriving over several reads, is one oversized
    drop; the decoder skips to the run's delimiter and then decodes every following frame."""
    payload = struct.pack("<ff", 0.5, 0.5)
    frames = [hand_frame(protocol.TORQUE, seq, payload) for seq in (1, 2, 3)]
    dec = FrameDecoder(accept=(protocol.TORQUE,))
    assert dec.feed(b"\x01" * (protocol.MAX_ENCODED + 10)) == []  # pending beyond the limit: discarding
    assert dec.stats.oversized == 1
    assert dec.feed(b"\x01" * 10) == []  # still inside the run: not a frame, not another drop
    got = dec.feed(b"\x01" * 3 + b"\x00" + frames[0] + frames[1])  # the run ends; two frames follow
    assert [f.seq for f in got] == [1, 2]
    assert (dec.stats.oversized, dec.stats.malformed, dec.stats.crc_errors) == (1, 0, 0)
    assert [f.seq for f in dec.feed(frames[2])] == [3]  # and it is no longer discarding


def test_a_run_ending_at_the_start_of_a_read():
    frame = hand_frame(protocol.TORQUE, 1, struct.pack("<ff", 0.5, 0.5))
    dec = FrameDecoder(accept=(protocol.TORQUE,))
    dec.feed(b"\x02" * (protocol.MAX_ENCODED + 1))
    assert [f.seq for f in dec.feed(b"\x00" + frame)] == [1]  # its delimiter is this read's first byte
    assert (dec.stats.oversized, dec.stats.malformed, dec.stats.crc_errors) == (1, 0, 0)


def test_the_longest_frame_split_before_its_delimiter_is_kept():
    """A pending (undelimited) chunk of exactly MAX_ENCODED bytes may still be a valid frame."""
    x_hat = (0.5, -0.25, 1.5, 2.0, -0.125, 4.0)
    longest = encode(protocol.TELEMETRY, 9, (1, x_hat, 0.5, 0.5, 0.5, 0.5, 7, 1, 2), version=2)
    body = longest[:-1]
    dec = FrameDecoder(accept=(protocol.TELEMETRY,))
    assert len(body) == protocol.MAX_ENCODED  # COBS: one code byte for 58 bytes
    assert dec.feed(body) == [] and dec.stats.oversized == 0
    assert len(dec.feed(b"\x00")) == 1


def test_two_oversized_runs_are_two_drops():
    frame = hand_frame(protocol.TORQUE, 1, struct.pack("<ff", 0.5, 0.5))
    dec = FrameDecoder(accept=(protocol.TORQUE,))
    for n in range(1, 3):
        dec.feed(b"\x01" * (protocol.MAX_ENCODED + 5))  # undelimited: dropped while pending
        dec.feed(b"\x00")
        assert dec.stats.oversized == n
    assert len(dec.feed(frame)) == 1
