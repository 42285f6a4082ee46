"""What the robot's sensors make of the true state: encoder quantization and noise; and
how a real robot's sensors are wired (:class:`SensorWiring`, the ``sensors:`` keys the
host driver applies)."""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.systems.framework import LeafSystem

from twabr_drake.errors import InputError, short_repr
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import ALPHA, MEASURED, NUM_STATES, X, odometry, wheel_angles
from twabr_drake.model.settings import DEFAULT_COUNTS_PER_REV, check_range

MAX_STD = 10.0  # the largest noise standard deviation accepted, in its unit (rad, m/s, rad/s)
WHEELS = ("r", "l")  # right, left (the actuator: section's names too)
MAX_GYRO_BIAS = 10.0  # rad/s, the largest known gyro bias accepted (the MPU-6050's range is 17.5 rad/s)


@dataclasses.dataclass(frozen=True)
class SensorNoise:
    """Sensor imperfections (SI units, standard deviations per sample).

    The defaults are those of the BalanceBug: wheel angle known to one
    microstep of a 200-step motor at 1/16 stepping (3200 counts per turn);
    a complementary-filtered MPU-6050 tilt with 2 mrad noise; and, for
    full-state feedback, rates differentiated from the same sensors.
    """

    counts_per_rev: int = DEFAULT_COUNTS_PER_REV
    theta_std: float = 0.002  # rad
    v_std: float = 0.005  # m/s
    alpha_dot_std: float = 0.01  # rad/s
    theta_dot_std: float = 0.01  # rad/s, gyro

    def __post_init__(self):
        check_range("sensors", "counts_per_rev", self.counts_per_rev, 1, 10**7, integer=True)
        for name in ("theta_std", "v_std", "alpha_dot_std", "theta_dot_std"):
            check_range("sensors", name, getattr(self, name), 0, MAX_STD)

    def state_std(self) -> np.ndarray:
        """Noise added to [x, v, alpha, alpha_dot, theta, theta_dot] (x, alpha: quantized instead)."""
        return np.array([0.0, self.v_std, 0.0, self.alpha_dot_std, self.theta_std, self.theta_dot_std])


@dataclasses.dataclass(frozen=True)
class SensorWiring:
    """How a real robot's sensors are wired, as ``twabr check-robot`` finds it: the
    ``sensors:`` keys beside the noise ones. The host driver undoes it on every
    SENSOR frame (:mod:`twabr_drake.hardware.wiring_faults`); all default to a
    robot wired as the protocol says (docs/protocol.md).

    invert_encoder : wheels (``"r"``, ``"l"``) whose encoder counts backwards when the
        wheel turns forward; named by the wheel the encoder is on.
    swap_encoders : the right wheel's encoder arrives in the left field of the SENSOR
        frame and back.
    imu_rotation : deg, the IMU mounted turned by this angle about the body's vertical
        (z, up) axis, counter-clockwise seen from above (180: facing backwards); its
        accelerometer and gyro axes are turned back by it. In (-180, 180].
    gyro_bias : rad/s, a known zero-rate offset of the pitch gyro (in body axes),
        subtracted from every reading. The run's at-rest estimate (0.5 s before ARM)
        still follows and removes what is left (the offset's drift since it was
        measured), so a stale value costs nothing; the key only takes out a large
        offset the check found, so that what the run estimates is small.
    """

    invert_encoder: tuple = ()
    swap_encoders: bool = False
    imu_rotation: float = 0.0
    gyro_bias: float = 0.0

    def __post_init__(self):
        wheels = self.invert_encoder
        if isinstance(wheels, str) or not isinstance(wheels, (list, tuple)) or \
                any(w not in WHEELS for w in wheels) or len(set(wheels)) != len(wheels):
            raise InputError(f"sensors.invert_encoder must be a list of distinct wheels out of {list(WHEELS)} "
                             f"(e.g. [r]), got {short_repr(wheels)}")
        object.__setattr__(self, "invert_encoder", tuple(wheels))
        if not isinstance(self.swap_encoders, bool):
            raise InputError(f"sensors.swap_encoders must be true or false, got {short_repr(self.swap_encoders)}")
        check_range("sensors", "imu_rotation", self.imu_rotation, -180, 180, lo_open=True)
        check_range("sensors", "gyro_bias", self.gyro_bias, -MAX_GYRO_BIAS, MAX_GYRO_BIAS)
        object.__setattr__(self, "imu_rotation", float(self.imu_rotation))
        object.__setattr__(self, "gyro_bias", float(self.gyro_bias))


WIRING_KEYS = tuple(f.name for f in dataclasses.fields(SensorWiring))  # sensors: keys of SensorWiring


class SensorModel(LeafSystem):
    """Quantized encoders and noisy IMU between the plant and the estimator.

    Inputs ``state`` (true state) and ``noise`` (6 unit-variance Gaussian
    samples, e.g. from a ``RandomSource``); outputs ``measurement``
    [x, alpha, theta] (x and alpha from quantized wheel angles, theta noisy)
    and ``state`` (the full state with the same x, alpha, theta and noisy rates,
    for full-state feedback).
    """

    def __init__(self, params: RobotParams, noise: SensorNoise = SensorNoise()):
        super().__init__()
        self.params = params
        self.noise = noise
        self._std = noise.state_std()
        self._count = 2 * np.pi / noise.counts_per_rev
        self._state_port = self.DeclareVectorInputPort("state", NUM_STATES)
        self._noise_port = self.DeclareVectorInputPort("noise", NUM_STATES)
        self.DeclareVectorOutputPort("measurement", len(MEASURED), self.CalcMeasurement)
        self.DeclareVectorOutputPort("state", NUM_STATES, self.CalcState)

    def _sensed_state(self, context):
        s = self._state_port.Eval(context)
        w = self._noise_port.Eval(context)
        beta_r, beta_l = wheel_angles(s[X], s[ALPHA], self.params)
        beta_r, beta_l = (np.round(beta / self._count) * self._count for beta in (beta_r, beta_l))
        sensed = s + self._std * w
        sensed[X], sensed[ALPHA] = odometry(beta_r, beta_l, self.params)
        return sensed

    def CalcMeasurement(self, context, output):
        output.SetFromVector(self._sensed_state(context)[list(MEASURED)])

    def CalcState(self, context, output):
        output.SetFromVector(self._sensed_state(context))
