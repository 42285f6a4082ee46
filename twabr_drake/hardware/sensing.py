"""From raw encoder counts and IMU readings to [x, alpha, theta].

Body axes: x forward, y along the axle to the left, z up. Leaning forward is a
positive pitch theta about y. At rest the accelerometer reads the reaction to
gravity, a = (-g sin(theta), 0, g cos(theta)), and the gyro's y axis reads
theta_dot.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import math

import numpy as np

from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import odometry


def encoders_to_pose(counts_r: int, counts_l: int, counts_per_rev: int, params: RobotParams):
    """x = r (beta_r + beta_l) / 2 and alpha = r (beta_r - beta_l) / (2 b), in m and rad."""
    return odometry(2 * math.pi * counts_r / counts_per_rev, 2 * math.pi * counts_l / counts_per_rev, params)


def accel_tilt(a_x: float, a_z: float) -> float:
    """Tilt from the gravity direction: theta = atan2(-a_x, a_z)."""
    return math.atan2(-a_x, a_z)


class ComplementaryFilter:
    """theta <- k (theta + omega_y dt) + (1 - k) atan2(-a_x, a_z),  k = tau / (tau + dt).

    The gyro is trusted at high frequency, the accelerometer (which also sees
    the robot's own acceleration) at low frequency; ``tau`` (s) is the
    crossover time constant. The first reading initializes theta from the
    accelerometer alone.
    """

    def __init__(self, tau: float = 0.5):
        if not tau > 0:
            raise InputError(f"filter time constant tau must be > 0 s, got {tau!r}")
        self.tau = tau
        self.theta = None

    def update(self, a_x: float, a_z: float, omega_y: float, dt: float) -> float:
        measured = accel_tilt(a_x, a_z)
        if self.theta is None or not np.isfinite(self.theta):
            self.theta = measured
        else:
            k = self.tau / (self.tau + max(dt, 0.0))
            self.theta = k * (self.theta + omega_y * dt) + (1 - k) * measured
        return self.theta
