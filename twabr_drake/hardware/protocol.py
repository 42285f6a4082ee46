"""The robot link's wire protocol (documented in ``docs/protocol.md``).

A frame is ``version | type | seq | payload | crc`` (little-endian), CRC-16/CCITT
(poly 0x1021, init 0xFFFF, ``binascii.crc_hqx``) over everything before it,
COBS-encoded and ended by a zero byte. Every message type has a fixed payload
size; anything else is dropped and counted, never decoded into numbers.

The version byte selects the payload layouts: version 1 (``PAYLOADS_V1``) and
version 2 (``PAYLOADS_V2``: SENSOR carries ``ack_seq``, ARM a mode byte, and the
onboard mode's TELEMETRY and REFERENCE). A decoder accepts both by default; each
frame says which it was (``Frame.version``).
"""

from __future__ import annotations

import binascii
import dataclasses
import struct

V1 = 1
V2 = 2
VERSION = V1  # the version :func:`encode` writes unless told (v1 callers stay byte-identical)
VERSIONS = (V1, V2)
DELIMITER = b"\x00"

# Message types.
SENSOR = 0x01  # robot -> host
SYNC = 0x02  # robot -> host, lockstep test mode only: "step done, robot time t_us"
TELEMETRY = 0x03  # robot -> host, v2 onboard mode: the robot's own estimate and torques, once per period
INFO = 0x04  # robot -> host, v2: the robot's actuator type, command unit and limit (at a session's start)
TORQUE = 0x10  # host -> robot
ARM = 0x11
DISARM = 0x12
HEARTBEAT = 0x13
REFERENCE = 0x14  # host -> robot, v2 onboard mode: the setpoint (also feeds the watchdog)

# ARM's mode byte (v2).
MODE_HOST = 0  # the host computes the torque and sends TORQUE
MODE_ONBOARD = 1  # the robot runs the generated controller itself

HEADER = struct.Struct("<BBH")  # version, type, seq
CRC = struct.Struct("<H")
_SENSOR_V1 = "<IiihhhhhhH"  # t_us, enc_r, enc_l, acc_x, acc_y, acc_z, gyro_x, gyro_y, gyro_z, flags
PAYLOADS_V1 = {
    SENSOR: struct.Struct(_SENSOR_V1),
    TORQUE: struct.Struct("<ff"),  # T_r, T_l in N m
    ARM: struct.Struct("<"),
    DISARM: struct.Struct("<"),
    HEARTBEAT: struct.Struct("<"),
    SYNC: struct.Struct("<I"),  # t_us
}
PAYLOADS_V2 = {
    **PAYLOADS_V1,
    SENSOR: struct.Struct(_SENSOR_V1 + "H"),  # the v1 26 bytes, then ack_seq
    # t_us, x_hat[6], T_r, T_l, x_r, alpha_r, step_cycles, flags, ack_seq
    TELEMETRY: struct.Struct("<I6f4fIHH"),
    ARM: struct.Struct("<B"),  # mode
    REFERENCE: struct.Struct("<ff"),  # x_r (m), alpha_r (rad)
    INFO: struct.Struct("<BBHf"),  # actuator (ACTUATOR_CODES), unit (UNIT_CODES), reserved 0, command limit
}
LAYOUTS = {V1: PAYLOADS_V1, V2: PAYLOADS_V2}
PAYLOADS = PAYLOADS_V1  # the v1 layouts, by their old name
MESSAGE_TYPES = frozenset(PAYLOADS_V2)  # every type of either version
MAX_FRAME = HEADER.size + max(p.size for layouts in LAYOUTS.values() for p in layouts.values()) + CRC.size  # 58
MAX_ENCODED = MAX_FRAME + MAX_FRAME // 254 + 1  # COBS overhead: 60

# The robot's actuator (v2 INFO): the type of the robot file's actuator: section, and the unit of
# the command a TORQUE frame (and TELEMETRY's T_r, T_l) carries. The firmware's TWABR_ACTUATOR_*.
ACTUATOR_CODES = {"torque": 0, "dc_motor": 1, "stepper": 2}
ACTUATOR_NAMES = {code: name for name, code in ACTUATOR_CODES.items()}
UNIT_CODES = {"N m": 0, "V": 1, "rad/s^2": 2}
UNIT_NAMES = {code: name for name, code in UNIT_CODES.items()}
ACTUATOR_UNITS = {"torque": "N m", "dc_motor": "V", "stepper": "rad/s^2"}  # the command unit of each type
INFO_EVERY = 10  # a robot re-sends INFO before every 10th SENSOR frame while disarmed (firmware TWABR_INFO_EVERY)


@dataclasses.dataclass(frozen=True)
class RobotInfo:
    """What a v2 robot's INFO frame says: its actuator type (``torque``, ``dc_motor``, ``stepper``;
    ``unknown (n)`` for a code this host does not know), its command's unit and limit (in that unit)."""

    actuator: str
    unit: str
    command_limit: float

    @classmethod
    def from_frame(cls, frame) -> "RobotInfo":
        kind, unit, _, limit = frame.payload
        return cls(ACTUATOR_NAMES.get(kind, f"unknown ({kind})"), UNIT_NAMES.get(unit, f"unknown ({unit})"),
                   float(limit))

    def payload(self) -> tuple:
        return (ACTUATOR_CODES[self.actuator], UNIT_CODES[self.unit], 0, self.command_limit)

    def mismatch(self, actuator: str) -> str | None:
        """Why a host whose robot file has actuator type ``actuator`` must not arm this robot, or None."""
        unit = ACTUATOR_UNITS.get(actuator, "?")
        if self.actuator == actuator and self.unit == unit:
            return None
        return (f"the robot announces actuator type {self.actuator} (its command in {self.unit}, limit "
                f"{self.command_limit:g}), but the robot file says type {actuator} (in {unit}): the commands "
                "would be in the wrong unit; use the robot's own robot file (its actuator: section), or build the "
                "firmware for this actuator (TWABR_ACTUATOR)")


def unannounced_mismatch(actuator: str) -> str | None:
    """Why a host with a robot file of actuator type ``actuator`` must not arm a v2 robot that sent no
    INFO (a firmware from before INFO drives a torque, N m), or None."""
    if actuator == "torque":
        return None
    return (f"the robot has not announced its actuator (no v2 INFO frame: a firmware that drives torques, N m), "
            f"but the robot file says type {actuator} (its command in {ACTUATOR_UNITS.get(actuator, '?')}): "
            "update the firmware, or use a robot file of type torque")

# IMU scaling (MPU-6050 at +-4 g and +-1000 deg/s).
ACCEL_LSB_PER_MS2 = 8192 / 9.80665
GYRO_LSB_PER_RADS = 32.8 * 180 / 3.141592653589793
GYRO_RAW_LIMIT = 32767  # a reading at the end of the int16 range is out of the gyro's range
# Status flags of a sensor frame (u16, both versions).
FLAG_ARMED = 1 << 0
FLAG_FELL = 1 << 1
FLAG_WATCHDOG = 1 << 2
FLAG_ACK_VALID = 1 << 3  # v2: ack_seq holds the seq of a host frame the robot acted on
FLAG_ONBOARD = 1 << 4  # armed in onboard mode
FLAG_STEPS_LOST = 1 << 5  # reserved for stepper robots
FLAG_HOLD = 1 << 6  # v2: the host was lost; the robot's own controller holds it in place
FLAG_CAN_HOLD = 1 << 7  # v2: the robot has a controller built in: a lost host is a HOLD, not a stop
FLAG_NAMES = {FLAG_FELL: "FELL", FLAG_WATCHDOG: "WATCHDOG"}  # the robot's fault flags (each one ends a run)
SENSOR_FIELDS = ("t_us", "enc_r", "enc_l", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "flags")
TELEMETRY_FIELDS = ("t_us", "x_hat", "T_r", "T_l", "x_r", "alpha_r", "step_cycles", "flags", "ack_seq")


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result holds no zero byte."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of :func:`cobs_encode`; None for a malformed encoding."""
    out = bytearray()
    i, n = 0, len(data)
    while i < n:
        code = data[i]
        if code == 0 or i + code > n:
            return None
        block = data[i + 1:i + code]
        if 0 in block:
            return None
        out += block
        i += code
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


def encode(msg_type: int, seq: int, payload: tuple = (), version: int = VERSION) -> bytes:
    """One complete frame on the wire, delimiter included, in protocol ``version``
    (1 or 2; the payload must have that version's fields; a TELEMETRY payload
    as decoded, x_hat one 6-tuple, or flat)."""
    if msg_type == TELEMETRY and len(payload) == len(TELEMETRY_FIELDS):
        payload = (payload[0], *payload[1], *payload[2:])
    body = HEADER.pack(version, msg_type, seq & 0xFFFF) + LAYOUTS[version][msg_type].pack(*payload)
    return cobs_encode(body + CRC.pack(binascii.crc_hqx(body, 0xFFFF))) + DELIMITER


@dataclasses.dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: tuple
    version: int = V1

    @property
    def sensor(self) -> tuple:
        """A SENSOR frame's v1 fields (``SENSOR_FIELDS``), whatever its version."""
        return self.payload[:len(SENSOR_FIELDS)]

    @property
    def ack_seq(self) -> int | None:
        """The host seq the robot acknowledges (v2 SENSOR or TELEMETRY with
        FLAG_ACK_VALID set), else None."""
        if self.version < V2 or self.type not in (SENSOR, TELEMETRY):
            return None
        flags, ack = self.payload[-2:]
        return ack if flags & FLAG_ACK_VALID else None


@dataclasses.dataclass
class DecoderStats:
    frames: int = 0  # valid frames decoded
    crc_errors: int = 0
    malformed: int = 0  # bad COBS, version, type or size
    oversized: int = 0  # longer than any valid frame
    replayed: int = 0  # sequence number not newer than the last one


class FrameDecoder:
    """Splits a byte stream into validated frames.

    Feed it any bytes; it returns the valid frames of the accepted types and
    counts everything it drops. It never raises on input data.

    Parameters
    ----------
    accept : message types to return (others are dropped as malformed).
    versions : protocol versions accepted (default both); a frame's size must be
        that of its type in its own version.

    Replay tracking lasts as long as the decoder: one per connection, so a new
    host (its seq from 0 again) starts with a new one, and an old frame replayed
    on the same connection (an ARM after DISARM, say) is dropped.
    """

    REPLAY_WINDOW = 1 << 15  # a newer seq is at most this far ahead (mod 2^16)

    def __init__(self, accept=(SENSOR,), versions=VERSIONS):
        self.accept = frozenset(accept)
        self.versions = frozenset(versions)
        self.stats = DecoderStats()
        self._pending = b""  # bytes after the last delimiter
        self._discarding = False  # inside an oversized run, until the next delimiter
        self._last_seq = {}

    def feed(self, data: bytes) -> list[Frame]:
        data = bytes(data)
        frames = []
        if self._discarding:  # inside an oversized run: skip to its delimiter
            end = data.find(DELIMITER)
            if end < 0:
                return frames
            self._discarding = False
            data = data[end + 1:]
        chunks = (self._pending + data).split(DELIMITER)
        self._pending = chunks.pop()
        if len(self._pending) > MAX_ENCODED:
            self.stats.oversized += 1
            self._pending = b""
            self._discarding = True
        for encoded in chunks:
            if len(encoded) > MAX_ENCODED:
                self.stats.oversized += 1
            elif encoded:
                frame = self._parse(encoded)
                if frame is not None:
                    frames.append(frame)
        return frames

    def _parse(self, encoded: bytes) -> Frame | None:
        raw = cobs_decode(encoded)
        if raw is None or len(raw) < HEADER.size + CRC.size:
            self.stats.malformed += 1
            return None
        body, (crc,) = raw[:-CRC.size], CRC.unpack(raw[-CRC.size:])
        if binascii.crc_hqx(body, 0xFFFF) != crc:
            self.stats.crc_errors += 1
            return None
        version, msg_type, seq = HEADER.unpack(body[:HEADER.size])
        layout = LAYOUTS[version].get(msg_type) if version in self.versions else None
        if msg_type not in self.accept or layout is None \
                or len(body) != HEADER.size + layout.size:
            self.stats.malformed += 1
            return None
        last = self._last_seq.get(msg_type)
        if last is not None and not 0 < (seq - last) % 65536 < self.REPLAY_WINDOW:
            self.stats.replayed += 1
            return None
        self._last_seq[msg_type] = seq
        self.stats.frames += 1
        payload = layout.unpack(body[HEADER.size:])
        if msg_type == TELEMETRY:  # x_hat as one tuple
            payload = (payload[0], payload[1:7], *payload[7:])
        return Frame(msg_type, seq, payload, version)
