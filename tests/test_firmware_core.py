"""The C firmware core (``firmware/``) built for this computer and driven in virtual time.

References: the Python protocol module (``protocol.encode``, ``FrameDecoder``) for frames
and stream decoding, published check values (CRC-16/CCITT-FALSE of "123456789" is 0x29B1;
the COBS examples of Cheshire and Baker's paper as tabulated on Wikipedia), and the rules of
``docs/protocol.md`` for the robot's behaviour.
"""

import binascii
import math
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from twabr_drake.hardware import firmware_core, protocol

if firmware_core.compiler_missing():
    pytest.skip(f"firmware core not tested: {firmware_core.compiler_missing()}", allow_module_level=True)

TEST_DOUBLE = Path(__file__).parent / "firmware_test_double"  # a stand-in for `twabr codegen` output
LIMIT = 0.25  # N m
UPRIGHT = ((0, 0, 8192), (0, 0, 0))  # 1 g along z, no rotation
HOST_TYPES = (protocol.TORQUE, protocol.ARM, protocol.DISARM, protocol.HEARTBEAT, protocol.REFERENCE)


@pytest.fixture
def fw():
    core = firmware_core.FirmwareCore(torque_limit=LIMIT)
    core.set_sensors(0, 0, *UPRIGHT)
    return core


def robot_frames(data, versions=protocol.VERSIONS):
    return protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY, protocol.SYNC),
                                 versions=versions).feed(data)


class Host:
    """Host frames with one seq counter, as the driver sends them."""

    def __init__(self, fw, version=protocol.V1):
        self.fw, self.version, self.seq = fw, version, 0

    def send(self, msg, payload=(), now_us=0, version=None):
        frame = protocol.encode(msg, self.seq, payload, version or self.version)
        self.seq += 1
        return self.fw.receive(frame, now_us)


# ---------------------------------------------------------------- framing
def test_crc_check_value_and_random_data(fw):
    assert fw.link.crc16(b"123456789") == 0x29B1
    rng = np.random.default_rng(1)
    for n in (0, 1, 7, 58, 300):
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        assert fw.link.crc16(data) == binascii.crc_hqx(data, 0xFFFF)


def _run(a, b):
    return bytes(range(a, b + 1))


# (input, encoded) from the COBS examples (Wikipedia, "Consistent Overhead Byte Stuffing").
COBS_VECTORS = [
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (_run(0x01, 0xFF), b"\xff" + _run(0x01, 0xFE) + b"\x02\xff"),  # 255 non-zero bytes
    (_run(0x02, 0xFF) + b"\x00", b"\xff" + _run(0x02, 0xFF) + b"\x01\x01"),  # 254 non-zero, then a zero
    (_run(0x03, 0xFF) + b"\x00\x01", b"\xfe" + _run(0x03, 0xFF) + b"\x02\x01"),  # 253 non-zero
]
# A run ending exactly on a full 254-byte block: the published form stops after the block; the
# protocol's encoder (protocol.cobs_encode, and the C core) always ends with a code byte, an
# extra 0x01 that decodes to nothing. Both forms must decode.
COBS_FULL_BLOCK = [
    (_run(0x01, 0xFE), b"\xff" + _run(0x01, 0xFE)),
    (b"\x00" + _run(0x01, 0xFE), b"\x01\xff" + _run(0x01, 0xFE)),
]


@pytest.mark.parametrize("raw, encoded", COBS_VECTORS)
def test_cobs_known_answers(fw, raw, encoded):
    assert fw.link.cobs_encode(raw) == encoded
    assert fw.link.cobs_decode(encoded) == raw
    assert protocol.cobs_encode(raw) == encoded  # the Python reference agrees with the published table


@pytest.mark.parametrize("raw, published", COBS_FULL_BLOCK)
def test_cobs_full_block(fw, raw, published):
    assert fw.link.cobs_encode(raw) == published + b"\x01" == protocol.cobs_encode(raw)
    assert fw.link.cobs_decode(published) == raw and fw.link.cobs_decode(published + b"\x01") == raw


@pytest.mark.parametrize("bad", [b"", b"\x00", b"\x03\x11", b"\x02\x00\x01", b"\x05\x11\x22"])
def test_cobs_malformed_is_refused(fw, bad):
    if bad:
        assert fw.link.cobs_decode(bad) is None and protocol.cobs_decode(bad) is None


def _random_payload(rng, version, msg_type):
    layout = protocol.LAYOUTS[version][msg_type]
    values = []
    codes = "".join(code * int(count or 1) for count, code in re.findall(r"(\d*)([a-zA-Z])", layout.format))
    for code in codes:
        if code == "f":
            values.append(float(np.float32(rng.normal() * 10.0 ** rng.integers(-3, 4))))
        else:
            bits = struct.calcsize(code) * 8
            lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if code.islower() else (0, (1 << bits) - 1)
            values.append(int(rng.integers(lo, hi, endpoint=True)))
    return tuple(values), layout.pack(*values)


def test_frames_are_byte_identical_to_the_python_protocol(fw):
    rng = np.random.default_rng(7)
    cases = 0
    for version, layouts in protocol.LAYOUTS.items():
        for msg_type in layouts:
            for _ in range(50):
                seq = int(rng.integers(0, 65536))
                values, raw = _random_payload(rng, version, msg_type)
                assert fw.link.encode(version, msg_type, seq, raw) == protocol.encode(msg_type, seq, values, version)
                cases += 1
    assert cases == 50 * (len(protocol.PAYLOADS_V1) + len(protocol.PAYLOADS_V2))
    assert fw.link.encode(1, protocol.TELEMETRY, 0, bytes(52)) is None  # no TELEMETRY in v1
    assert fw.link.encode(2, protocol.ARM, 0, b"") is None  # v2 ARM carries its mode


def _garbage_stream(rng, n_frames):
    """Valid host frames of both versions mixed with corrupted, replayed, foreign and oversized ones."""
    out, seq = bytearray(), 0
    for _ in range(n_frames):
        kind = rng.random()
        version = int(rng.choice(protocol.VERSIONS))
        msg_type = int(rng.choice([t for t in HOST_TYPES if t in protocol.LAYOUTS[version]]))
        values, _ = _random_payload(rng, version, msg_type)
        frame = bytearray(protocol.encode(msg_type, seq, values, version))
        if kind < 0.55:
            seq += 1
        elif kind < 0.7:  # one byte changed
            frame[int(rng.integers(0, len(frame) - 1))] ^= int(rng.integers(1, 256))
            seq += 1
        elif kind < 0.8:  # replay of an older seq
            frame = bytearray(protocol.encode(msg_type, max(0, seq - int(rng.integers(1, 5))), values, version))
        elif kind < 0.85:  # a robot's frame sent to the robot
            frame = bytearray(protocol.encode(protocol.SYNC, seq, (1,), version))
        elif kind < 0.9:  # a run longer than any frame
            frame = bytearray(rng.integers(1, 256, int(rng.integers(60, 200)), dtype=np.uint8).tobytes()) + b"\x00"
        elif kind < 0.95:  # bytes lost in the middle
            del frame[int(rng.integers(0, len(frame) - 2))]
        else:  # a bad version byte
            frame = bytearray(protocol.cobs_encode(struct.pack("<BBH", 3, msg_type, seq) + b"\x00\x00")) + b"\x00"
        out += frame
    return bytes(out)


def test_stream_decoding_matches_the_python_decoder(fw):
    """The same stream, split at random places, gives the same accepted frames and the same counts."""
    rng = np.random.default_rng(11)
    stream = _garbage_stream(rng, 3000)
    reference = protocol.FrameDecoder(accept=HOST_TYPES)
    expected = [(f.type, f.seq, f.version) for f in reference.feed(stream)]
    got, i = [], 0
    while i < len(stream):
        n = int(rng.integers(1, 100))
        got += [(f.type, f.seq, f.version) for f in fw.receive(stream[i:i + n], 0)]
        i += n
    assert got == expected and len(expected) > 1000
    assert fw.stats == reference.stats
    s = reference.stats
    assert min(s.crc_errors, s.malformed, s.oversized, s.replayed) > 50


# ---------------------------------------------------------------- the robot's rules
def sensor_payloads(data):
    return [f.payload for f in robot_frames(data) if f.type == protocol.SENSOR]


def test_sensor_frames_carry_the_readings_and_are_v1_until_the_host_speaks_v2(fw):
    fw.set_sensors(123, -456, (-700, 3, 8100), (11, -22, 33))
    out = fw.sample(5000)
    assert out == protocol.encode(protocol.SENSOR, 0, (5000, 123, -456, -700, 3, 8100, 11, -22, 33, 0))
    host = Host(fw, protocol.V1)
    host.send(protocol.ARM)
    assert fw.version == 1
    assert fw.sample(10000) == protocol.encode(protocol.SENSOR, 1, (10000, 123, -456, -700, 3, 8100, 11, -22, 33,
                                                                     protocol.FLAG_ARMED))
    host.send(protocol.HEARTBEAT, version=protocol.V2)  # seq 1
    assert fw.version == 2
    flags = protocol.FLAG_ARMED | protocol.FLAG_ACK_VALID
    assert fw.sample(15000) == protocol.encode(protocol.SENSOR, 2, (15000, 123, -456, -700, 3, 8100, 11, -22, 33,
                                                                     flags, 1), protocol.V2)
    fw.new_connection()  # a new host: v1 again, no acknowledgement yet
    assert fw.sample(20000) == protocol.encode(protocol.SENSOR, 3, (20000, 123, -456, -700, 3, 8100, 11, -22, 33,
                                                                     protocol.FLAG_ARMED))


def test_torque_while_disarmed_is_ignored_and_never_applied_later(fw):
    host = Host(fw)
    host.send(protocol.TORQUE, (0.2, 0.2))
    assert fw.poll(0) == b"" and fw.torque.tolist() == [0.0, 0.0] and not fw.armed
    host.send(protocol.ARM)
    fw.poll(0)
    assert fw.armed and fw.torque.tolist() == [0.0, 0.0]
    host.send(protocol.TORQUE, (0.1, -0.05), now_us=1000)
    fw.poll(1000)
    assert fw.torque.tolist() == pytest.approx([0.1, -0.05])
    host.send(protocol.DISARM, now_us=2000)
    fw.poll(2000)
    assert not fw.armed and fw.torque.tolist() == [0.0, 0.0]


def test_torque_is_clipped_and_non_finite_is_zero(fw):
    host = Host(fw)
    host.send(protocol.ARM)
    for command, applied in [((1.0, -1.0), (LIMIT, -LIMIT)), ((math.nan, 0.1), (0.0, 0.1)),
                             ((math.inf, -math.inf), (0.0, 0.0)), ((0.24, -0.2), (0.24, -0.2))]:
        host.send(protocol.TORQUE, command)
        fw.poll(0)
        assert fw.torque.tolist() == pytest.approx(applied)


def test_watchdog_zeroes_the_torque_flags_and_disarms(fw):
    host = Host(fw)
    host.send(protocol.ARM, now_us=0)
    host.send(protocol.TORQUE, (0.1, 0.1), now_us=50_000)
    fw.poll(150_000)  # exactly 100 ms after the last command: still fine
    assert fw.armed and fw.torque.tolist() == pytest.approx([0.1, 0.1])
    fw.poll(150_001)
    assert not fw.armed and fw.watchdog_tripped and fw.torque.tolist() == [0.0, 0.0]
    flags = sensor_payloads(fw.sample(155_000))[0][-1]
    assert flags == protocol.FLAG_WATCHDOG
    host.send(protocol.TORQUE, (0.1, 0.1), now_us=160_000)  # too late: the robot is disarmed
    fw.poll(160_000)
    assert fw.torque.tolist() == [0.0, 0.0] and not fw.armed
    host.send(protocol.DISARM, now_us=170_000)  # the host's acknowledgement clears the flag
    assert fw.flags == 0


def test_watchdog_across_the_clock_wrap(fw):
    host = Host(fw)
    start = 2**32 - 30_000
    host.send(protocol.ARM, now_us=start)
    host.send(protocol.TORQUE, (0.1, 0.1), now_us=start)
    fw.poll(60_000)  # 90 ms later, after the wrap
    assert fw.armed
    fw.poll(80_000)
    assert not fw.armed and fw.watchdog_tripped


def test_replays_are_dropped_on_the_same_connection(fw):
    def send(msg, seq, payload=()):
        return fw.receive(protocol.encode(msg, seq, payload), 0)

    send(protocol.ARM, 5)
    send(protocol.TORQUE, 6, (0.1, 0.1))
    fw.poll(0)
    assert fw.armed and fw.torque.tolist() == pytest.approx([0.1, 0.1])
    send(protocol.DISARM, 7)
    assert send(protocol.ARM, 5) == [] and send(protocol.TORQUE, 6, (0.1, 0.1)) == []  # replayed
    fw.poll(0)
    assert not fw.armed and fw.torque.tolist() == [0.0, 0.0] and fw.stats.replayed == 2
    send(protocol.ARM, 8)
    assert fw.armed


def test_a_new_connection_and_a_long_silence_start_afresh(fw):
    for seq in range(100):
        fw.receive(protocol.encode(protocol.ARM if seq % 2 else protocol.DISARM, seq), 0)
    assert fw.receive(protocol.encode(protocol.ARM, 0), 0) == []  # seq 0 is old on this connection
    assert fw.receive(protocol.encode(protocol.DISARM, 0), 0) == [] and fw.armed
    fw.new_connection()
    assert len(fw.receive(protocol.encode(protocol.ARM, 0), 0)) == 1 and fw.armed
    fw.receive(protocol.encode(protocol.DISARM, 1), 0)
    fw.poll(1_000_000)  # disarmed and 1 s without a host frame: the session is over ...
    assert len(fw.receive(protocol.encode(protocol.ARM, 0), 1_000_001)) == 0  # (not yet: 1 s is the limit)
    fw.poll(1_000_002)
    assert len(fw.receive(protocol.encode(protocol.ARM, 0), 1_000_002)) == 1  # ... now a new host may start at 0


def test_acknowledgement_names_frames_acted_on(fw):
    host = Host(fw, protocol.V2)

    def ack():
        payload = sensor_payloads(fw.sample(0))[-1]
        return payload[-1] if payload[-2] & protocol.FLAG_ACK_VALID else None

    host.send(protocol.TORQUE, (0.1, 0.1))  # seq 0, disarmed: ignored, so not acknowledged
    assert ack() is None
    host.send(protocol.ARM, (protocol.MODE_HOST,))  # seq 1
    assert ack() == 1
    host.send(protocol.TORQUE, (0.1, 0.1))  # seq 2, applied
    assert ack() == 2
    host.send(protocol.ARM, (protocol.MODE_ONBOARD,))  # seq 3: a mode change while armed is refused
    assert ack() == 2 and not fw.onboard
    host.send(protocol.DISARM)  # seq 4
    host.send(protocol.ARM, (protocol.MODE_ONBOARD,))  # seq 5: no controller in this build
    assert ack() == 4 and not fw.armed
    host.send(protocol.REFERENCE, (math.nan, 0.0))  # seq 6: not a number, not acted on
    assert ack() == 4
    host.send(protocol.ARM, (7,))  # seq 7: an unknown mode
    assert ack() == 4 and not fw.armed


def test_fell_from_the_accelerometer_and_from_the_hal(fw):
    host = Host(fw)
    host.send(protocol.ARM)
    host.send(protocol.TORQUE, (0.1, 0.1))
    lying = (-8000, 0, 1500)  # atan2(8000, 1500) = 1.39 rad > 1.2
    fw.set_sensors(0, 0, lying, (0, 0, 0))
    for i in range(19):
        fw.sample(1000 * i)
    assert fw.armed and not fw.fell  # 19 samples: could be a bump
    flags = sensor_payloads(fw.sample(19_000))[0][-1]
    assert flags == protocol.FLAG_FELL and fw.torque.tolist() == [0.0, 0.0]
    host.send(protocol.ARM, now_us=20_000)  # still lying: not armed
    assert not fw.armed and fw.fell
    fw.set_sensors(0, 0, *UPRIGHT)
    fw.sample(21_000)
    host.send(protocol.ARM, now_us=22_000)  # picked up: armed again, FELL cleared
    assert fw.armed and not fw.fell
    fw.set_hal_flags(fell=True)
    fw.poll(23_000)
    assert not fw.armed and fw.fell and fw.torque.tolist() == [0.0, 0.0]


def test_a_hardware_watchdog_disarms(fw):
    host = Host(fw)
    host.send(protocol.ARM)
    host.send(protocol.TORQUE, (0.1, 0.1))
    fw.set_hal_flags(watchdog=True)
    fw.poll(1000)
    assert not fw.armed and fw.torque.tolist() == [0.0, 0.0] and fw.flags == protocol.FLAG_WATCHDOG


def test_the_main_loop_samples_on_its_own_schedule_and_reads_the_uart():
    fw = firmware_core.FirmwareCore(torque_limit=LIMIT, sensor_period_s=0.005)
    fw.set_sensors(0, 0, *UPRIGHT)
    fw.push_uart(protocol.encode(protocol.ARM, 0) + protocol.encode(protocol.TORQUE, 1, (0.05, 0.05)))
    out = b""
    for t in range(0, 1_000_001, 700):  # a loop slower than 1 kHz, not a divisor of the period
        out += fw.step(t)
    stamps = [p[0] for p in sensor_payloads(out)]
    assert fw.armed is False and fw.watchdog_tripped  # nobody refreshed it after the TORQUE
    assert len(stamps) == 199  # the first one period after the first poll, then every 5 ms
    periods = np.diff(stamps)
    assert periods.min() >= 5000 - 700 and periods.max() <= 5000 + 700 and abs(periods.mean() - 5000) < 10


def test_lockstep_sync_shares_the_robots_sequence(fw):
    out = fw.sample(5000) + fw.sync(5000) + fw.sample(10000)
    frames = robot_frames(out)
    assert [(f.type, f.seq) for f in frames] == [(protocol.SENSOR, 0), (protocol.SYNC, 1), (protocol.SENSOR, 2)]
    assert frames[1].payload == (5000,)


# ---------------------------------------------------------------- onboard mode (with the test double)
@pytest.fixture
def onboard():
    core = firmware_core.FirmwareCore(torque_limit=LIMIT, controller_dir=TEST_DOUBLE, calib_samples=100)
    core.set_sensors(0, 0, *UPRIGHT)
    return core


GAIN, REF_GAIN = 0.001, 0.5  # the test double's closed form (tests/firmware_test_double/twabr_controller.h)


def test_onboard_calibrates_on_the_last_samples_before_arm_and_steps_every_period(onboard):
    fw = onboard
    assert fw.has_controller
    fw.set_cycles_per_call(1234)
    for i in range(150):  # 0.75 s at rest before ARM; the gyro's pitch reading i
        fw.set_sensors(0, 0, UPRIGHT[0], (0, i, 0))
        fw.sample(5000 * i)
    host = Host(fw, protocol.V2)
    host.send(protocol.REFERENCE, (0.1, -0.2), now_us=750_000)
    host.send(protocol.ARM, (protocol.MODE_ONBOARD,), now_us=750_000)
    bias = np.mean(np.arange(50, 150, dtype=np.float32))  # the last 100 samples
    assert fw.armed and fw.onboard
    out = b""
    for k in range(6):
        t = 755_000 + 5000 * k
        fw.set_sensors(0, 0, UPRIGHT[0], (0, 200 + k, 0))
        out += fw.sample(t)
        host.send(protocol.HEARTBEAT, now_us=t)
    frames = robot_frames(out)
    assert [f.type for f in frames] == [protocol.SENSOR, protocol.TELEMETRY, protocol.SENSOR] * 3
    telemetry = [f.payload for f in frames if f.type == protocol.TELEMETRY]
    for n, (k, tel) in enumerate(zip((0, 2, 4), telemetry)):
        t_us, x_hat, T_r, T_l, x_r, alpha_r, cycles, flags, ack = tel
        rate = np.float32(200 + k) - np.float32(bias)
        assert t_us == 755_000 + 5000 * k
        assert T_r == pytest.approx(float(np.clip(GAIN * rate + REF_GAIN * 0.1, -LIMIT, LIMIT)), rel=1e-6)
        assert T_l == pytest.approx(float(np.clip(GAIN * rate + REF_GAIN * 0.2, -LIMIT, LIMIT)), rel=1e-6)
        assert x_hat[:5] == pytest.approx((n + 1, 100, bias, 0.1, -0.2), rel=1e-6)
        assert (x_r, alpha_r) == pytest.approx((0.1, -0.2))
        assert cycles == 1234 and flags & protocol.FLAG_ONBOARD and flags & protocol.FLAG_ARMED
    assert fw.torque.tolist() == pytest.approx([telemetry[-1][2], telemetry[-1][3]])


def test_onboard_ignores_torque_tracks_reference_holds_on_silence_and_stops_on_disarm(onboard):
    fw = onboard
    host = Host(fw, protocol.V2)
    host.send(protocol.ARM, (protocol.MODE_ONBOARD,))
    fw.sample(0)
    before = fw.torque.tolist()
    host.send(protocol.TORQUE, (0.2, 0.2), now_us=1000)  # ignored in onboard mode
    fw.poll(1000)
    assert fw.torque.tolist() == before
    host.send(protocol.REFERENCE, (0.3, 0.0), now_us=2000)
    fw.sample(5_000)  # the controller runs every second sample: not this one ...
    assert fw.torque.tolist() == before
    fw.sample(10_000)  # ... this one
    assert fw.torque.tolist() == pytest.approx([REF_GAIN * 0.3 if REF_GAIN * 0.3 < LIMIT else LIMIT, 0.0])
    fw.poll(102_001)  # 100 ms since the REFERENCE: the watchdog, and a HOLD (issue 31), not a stop
    assert fw.armed and fw.onboard and fw.holding and not fw.watchdog_tripped
    host.send(protocol.ARM, (protocol.MODE_ONBOARD,), now_us=110_000)  # the host is back: a new ARM resumes
    fw.sample(110_000)
    assert fw.armed and fw.onboard and not fw.holding and fw.torque.tolist() != [0.0, 0.0]
    host.send(protocol.DISARM, now_us=111_000)
    fw.poll(111_000)
    assert not fw.armed and fw.torque.tolist() == [0.0, 0.0]


# ---------------------------------------------------------------- the BalanceBug sketch on host stubs
def test_the_balancebug_sketch_runs_on_host_stubs(tmp_path):
    """firmware/examples/balancebug_esp32 compiled for this computer against stub Arduino headers
    (tests/esp32_host_stubs: not an ESP32): its HAL streams the stub MPU-6050's readings, counts
    the steps it issues as encoder counts, and turns a held torque into steps at T / J."""
    import shutil
    import subprocess

    if shutil.which("g++") is None:
        pytest.skip("no C++ compiler (g++) for the sketch")
    fw_dir = firmware_core.firmware_dir()
    stubs = Path(__file__).parent / "esp32_host_stubs"
    sketch = fw_dir / "examples" / "balancebug_esp32" / "balancebug_esp32.ino"
    objects = []
    for src, lang, std in [(fw_dir / "twabr_link.c", "c", "c99"), (fw_dir / "twabr_robot.c", "c", "c99"),
                           (sketch, "c++", "c++17"), (stubs / "host_main.cpp", "c++", "c++17")]:
        obj = tmp_path / (src.stem + ".o")
        cc = "gcc" if lang == "c" else "g++"
        subprocess.run([cc, f"-std={std}", "-Wall", "-Wextra", "-Werror", "-x", lang, "-c", f"-I{fw_dir}",
                        f"-I{stubs}", str(src), "-o", str(obj)], check=True, capture_output=True)
        objects.append(str(obj))
    exe = tmp_path / "balancebug"
    subprocess.run(["g++", *objects, "-o", str(exe), "-lm"], check=True, capture_output=True)
    torque, n = 0.01, 100  # N m, TORQUE frames one every 10 ms from 0.11 s (after an ARM at 0.1 s)
    host = protocol.encode(protocol.ARM, 0) + b"".join(protocol.encode(protocol.TORQUE, i + 1, (torque, torque))
                                                         for i in range(n))
    (tmp_path / "in.bin").write_bytes(host)
    out = subprocess.run([str(exe), "1.5", str(tmp_path / "in.bin")], capture_output=True, check=True).stdout
    frames = robot_frames(out)
    assert len(frames) == 299  # 200 Hz for 1.5 s, the first one period in
    first, last = frames[0].payload, frames[-1].payload
    assert first[3:9] == (0, 0, 8192, 0, 100, 0)  # the stub MPU-6050: 1 g on z, 100 LSB of pitch rate
    assert any(f.payload[-1] & protocol.FLAG_ARMED for f in frames)
    assert last[-1] == protocol.FLAG_WATCHDOG  # the host stopped at 1.1 s: tripped 100 ms later, disarmed
    # a held torque T accelerates each wheel at T / J from its first TORQUE (0.11 s) to the watchdog (1.2 s)
    accel = torque / 7.7e-4  # rad/s^2, the sketch's WHEEL_INERTIA
    steps = 0.5 * accel * (1.2 - 0.11) ** 2 * 3200 / (2 * math.pi)
    assert last[1] == last[2] and last[1] == pytest.approx(steps, rel=0.01)


def test_torque_and_disarm_reach_the_motors_at_once(fw):
    """No wait for the next poll: a TORQUE is applied and a DISARM stops the motors as they arrive."""
    host = Host(fw)
    host.send(protocol.ARM)
    host.send(protocol.TORQUE, (0.1, -0.1))
    assert fw.torque.tolist() == pytest.approx([0.1, -0.1])
    host.send(protocol.DISARM)
    assert fw.torque.tolist() == [0.0, 0.0]
