"""How a robot is wired, at its boundary: the emulator's wiring faults and the driver's fixes.

One :class:`Wiring` describes a robot's wiring relative to what the protocol says
(docs/protocol.md: SENSOR field ``enc_r`` counts up when the right wheel turns forward,
TORQUE ``T_r`` drives the right wheel forward, the IMU's axes are the body's). The
emulator (``twabr robot-emulator --swap-wheels --invert-encoder r ...``) applies it in the
*fault* direction, the host driver (the robot file's ``sensors:`` and ``actuator:`` keys) in
the *fix* direction, its exact inverse, so a robot file whose keys say how the robot is
wired undoes the wiring. Nothing here touches the physics: it transforms the raw readings
leaving the robot and the torques reaching it.

Wheels are named by the physical wheel. With ``S`` the swap (identity or the exchange of
the two fields), ``D_e`` and ``D_m`` the sign flips of the inverted encoders and motors:

* encoders: raw = S D_e counts of the wheels; fixed = D_e S raw,
* motors:   wheel torque = D_m S sent; sent = S D_m host torque (the fix),
* IMU turned by phi about the body's z axis: reading = R_z(phi)^T body vector (both the
  accelerometer and the gyro); fixed = R_z(phi) reading,
* gyro bias (fix only): subtracted from the fixed pitch rate, rad/s,
* deadband (fix only; the robot file's ``actuator.deadband`` of a ``type: torque`` robot): the exact inverse of the dead zone D(u) = u - d sign(u)
  (:mod:`twabr_drake.model.actuators.nonideal`), u + d sign(u) for u != 0, then clipped to the
  torque limit.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twabr_drake.errors import InputError
from twabr_drake.model.sensors import WHEELS

RIGHT, LEFT = 0, 1  # index of a wheel in [right, left] pairs (the protocol's order)
PITCH = 1  # the gyro's y axis (body axes: x forward, y left, z up)


def _sides(wheels) -> tuple:
    if isinstance(wheels, str) or any(w not in WHEELS for w in wheels) or len(set(wheels)) != len(wheels):
        raise InputError(f"wheels must be distinct ones of {list(WHEELS)}, got {wheels!r}")
    return tuple(w for w in WHEELS if w in wheels)  # canonical order


def signs(wheels) -> np.ndarray:
    """[+-1, +-1]: -1 for each wheel in ``wheels``."""
    return np.array([-1.0 if w in wheels else 1.0 for w in WHEELS])


def rotation_z(deg: float) -> np.ndarray:
    """R_z(deg): a vector turned by ``deg`` about z, counter-clockwise seen from above."""
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap_degrees(deg: float) -> float:
    """An angle in (-180, 180] deg."""
    wrapped = math.fmod(deg, 360.0)
    if wrapped <= -180.0:
        wrapped += 360.0
    elif wrapped > 180.0:
        wrapped -= 360.0
    return wrapped


@dataclasses.dataclass(frozen=True)
class Wiring:
    """A robot's wiring (see the module docstring). All default to the protocol's wiring.

    swap_encoders, swap_motors : the right and left fields exchanged.
    invert_encoder, invert_motor : wheels (``"r"``, ``"l"``) whose encoder counts, or whose
        motor turns, backwards.
    imu_rotation : deg about the body's z axis, in (-180, 180].
    gyro_bias : rad/s, the fix subtracts it from the pitch rate.
    deadband : N m, the fix compensates it.
    """

    swap_encoders: bool = False
    invert_encoder: tuple = ()
    swap_motors: bool = False
    invert_motor: tuple = ()
    imu_rotation: float = 0.0
    gyro_bias: float = 0.0
    deadband: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "invert_encoder", _sides(self.invert_encoder))
        object.__setattr__(self, "invert_motor", _sides(self.invert_motor))
        if not -180.0 < self.imu_rotation <= 180.0:
            raise InputError(f"imu_rotation must be in (-180, 180] deg, got {self.imu_rotation!r}")
        if not self.deadband >= 0:
            raise InputError(f"deadband must be >= 0 N m, got {self.deadband!r}")

    @classmethod
    def from_robot(cls, robot) -> Wiring:
        """The wiring a robot file states (``sensors:`` SensorWiring and ``actuator:`` keys)."""
        s, a = robot.sensor_wiring, robot.actuator
        # the compensation adds N m to the command: only where the command is a torque
        deadband = a.deadband if a.is_ideal_torque else 0.0
        return cls(s.swap_encoders, s.invert_encoder, a.swap_motors, a.invert_motor, s.imu_rotation, s.gyro_bias,
                   deadband)

    @property
    def is_identity(self) -> bool:
        return self == Wiring()

    # ------------------------------------------------------------ matrices
    def encoder_matrix(self) -> np.ndarray:
        """raw counts = this @ wheel counts (2x2 signed permutation)."""
        return _swap(self.swap_encoders) @ np.diag(signs(self.invert_encoder))

    def motor_matrix(self) -> np.ndarray:
        """wheel torque = this @ sent torque (2x2 signed permutation)."""
        return np.diag(signs(self.invert_motor)) @ _swap(self.swap_motors)

    # ------------------------------------------------------------ fault direction (the robot)
    def raw_counts(self, counts) -> list:
        """The encoder fields the robot sends for the wheels' ``counts`` [right, left]."""
        out = self.encoder_matrix() @ np.asarray(counts, dtype=float)
        return [int(round(c)) for c in out]

    def imu_reading(self, body_vector) -> np.ndarray:
        """What the turned IMU reads of a vector given in body axes."""
        return rotation_z(self.imu_rotation).T @ np.asarray(body_vector, dtype=float)

    def wheel_torques(self, sent) -> np.ndarray:
        """The torque reaching the wheels [right, left] for the TORQUE fields ``sent``, N m."""
        return self.motor_matrix() @ np.asarray(sent, dtype=float)

    # ------------------------------------------------------------ fix direction (the host)
    def fixed_counts(self, raw) -> tuple:
        """The wheels' counts [right, left] from the encoder fields of a SENSOR frame."""
        out = np.linalg.inv(self.encoder_matrix()) @ np.asarray(raw, dtype=float)
        return tuple(int(round(c)) for c in out)

    def fixed_imu(self, reading) -> np.ndarray:
        """A vector in body axes from the turned IMU's reading."""
        return rotation_z(self.imu_rotation) @ np.asarray(reading, dtype=float)

    def sent_torques(self, torque, limit: float) -> tuple:
        """The TORQUE fields to send for the wheel torques ``torque`` [right, left] (N m):
        deadband compensated, clipped to +-``limit``, then through the inverse motor wiring.
        A zero torque stays exactly zero."""
        u = np.asarray(torque, dtype=float)
        u = np.where(u != 0, u + self.deadband * np.sign(u), 0.0)
        u = np.clip(u, -limit, limit)
        return tuple(float(v) for v in np.linalg.inv(self.motor_matrix()) @ u)

    def fix_sensor_fields(self, fields: tuple, gyro_lsb_per_rads: float) -> tuple:
        """A SENSOR frame's v1 fields (t_us, enc_r, enc_l, ax, ay, az, gx, gy, gz, flags) as the
        wheels and the body see them: encoders fixed, IMU axes turned back (floats, in LSB),
        the known gyro bias taken off the pitch rate."""
        t_us, enc_r, enc_l, ax, ay, az, gx, gy, gz, flags = fields
        counts = self.fixed_counts((enc_r, enc_l))
        acc = self.fixed_imu((ax, ay, az))
        gyro = self.fixed_imu((gx, gy, gz))
        gyro[PITCH] -= self.gyro_bias * gyro_lsb_per_rads
        return (t_us, *counts, *(float(v) for v in acc), *(float(v) for v in gyro), flags)


def _swap(swapped: bool) -> np.ndarray:
    return np.array([[0.0, 1.0], [1.0, 0.0]]) if swapped else np.eye(2)


def encoder_keys(matrix) -> tuple[bool, tuple]:
    """(swap_encoders, invert_encoder) of an encoder matrix S D_e (a 2x2 signed permutation)."""
    m = np.asarray(matrix, dtype=float)
    swapped = bool(abs(m[0, 0]) < 0.5)
    d = (_swap(swapped) @ m).diagonal()  # D_e = S^-1 (S D_e)
    return swapped, tuple(w for w, s in zip(WHEELS, d) if s < 0)


def motor_keys(matrix) -> tuple[bool, tuple]:
    """(swap_motors, invert_motor) of a motor matrix D_m S (a 2x2 signed permutation)."""
    m = np.asarray(matrix, dtype=float)
    swapped = bool(abs(m[0, 0]) < 0.5)
    d = (m @ _swap(swapped)).diagonal()  # D_m = (D_m S) S^-1
    return swapped, tuple(w for w, s in zip(WHEELS, d) if s < 0)
