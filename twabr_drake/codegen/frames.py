"""SENSOR frames from the plant state, as the robot emulator builds them, and the
host's sensing of them, as the driver does: the two ends of the robot link
without the link, for software-in-the-loop runs.

:func:`sensor_values` is ``RobotEmulator.sensor_frame`` without the encoding
(the same formulas: quantized encoders, the accelerometer's reaction to gravity
and the robot's acceleration, the gyro with its bias, noise, int16 clipping).
:class:`SensorFrames` produces one frame per control period from the plant's
state; :class:`HostSensing` is ``HardwareDriver``'s per-frame processing
(``_accept_sensor`` and ``ReadSensors``: the complementary filter with the
calibrated gyro bias, ``encoders_to_pose``, rates from differences over the
robot clock) as a Drake system with the plant's ``state`` and ``measurement``
ports, so ``build_closed_loop`` runs the host's chain on it unchanged.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.hardware import protocol
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, THETA, THETA_DOT, V, X, wheel_angles
from twabr_drake.hardware.sensing import ComplementaryFilter, accel_tilt, encoders_to_pose

FRAME_FIELDS = ("t_us", "enc_r", "enc_l", "acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "flags")
NUM_FRAME = len(FRAME_FIELDS)
CALIBRATION_TIME = 0.5  # s at rest before arming, as twabr run (hardware/run.py)


@dataclasses.dataclass(frozen=True)
class FrameSettings:
    """The emulated robot's sensors (``EmulatorSettings``' defaults).

    counts_per_rev : encoder counts per wheel revolution. accel_noise (m/s^2),
    gyro_noise (rad/s): standard deviations per frame. gyro_bias : rad/s on the
    pitch axis. seed : of the noise. calibration_time : s at rest before arming.
    """

    counts_per_rev: int = 3200
    accel_noise: float = 0.04
    gyro_noise: float = 0.002
    gyro_bias: float = 0.005
    seed: int = 0
    calibration_time: float = CALIBRATION_TIME


def sensor_values(state, prev_v: float, span: float, ever_armed: bool, t: float, params, settings: FrameSettings,
                  noise, armed: bool = True) -> np.ndarray:
    """The raw values of one SENSOR frame (``FRAME_FIELDS``, integers) of the plant
    ``state`` [x, v, alpha, alpha_dot, theta, theta_dot] at robot time ``t`` (s),
    as ``RobotEmulator.sensor_frame``: ``prev_v`` the speed one physics step
    (``span`` s) earlier, ``noise`` six unit normal numbers."""
    s = np.asarray(state, dtype=float)
    beta_r, beta_l = wheel_angles(s[X], s[ALPHA], params)
    counts = [int(round(b / (2 * math.pi) * settings.counts_per_rev)) for b in (beta_r, beta_l)]
    v_dot = 0.0 if not ever_armed else (s[V] - prev_v) / span
    g, theta = params.g, s[THETA]
    noise = np.asarray(noise, dtype=float)
    accel = np.array([v_dot * math.cos(theta) - g * math.sin(theta), 0.0,
                      v_dot * math.sin(theta) + g * math.cos(theta)]) + settings.accel_noise * noise[:3]
    gyro = np.array([-s[ALPHA_DOT] * math.sin(theta), s[THETA_DOT] + settings.gyro_bias,
                     s[ALPHA_DOT] * math.cos(theta)]) + settings.gyro_noise * noise[3:]
    a_raw = np.clip(np.round(accel * protocol.ACCEL_LSB_PER_MS2), -32768, 32767).astype(int)
    g_raw = np.clip(np.round(gyro * protocol.GYRO_LSB_PER_RADS), -32768, 32767).astype(int)
    flags = protocol.FLAG_ARMED if armed else 0
    t_us = int(round(t * 1e6)) % 2**32
    return np.array([t_us, counts[0], counts[1], *a_raw, *g_raw, flags], dtype=np.int64)


class SensorFrames(LeafSystem):
    """One SENSOR frame per control period from the plant's state.

    Input ``state`` (the plant's six states); output ``frame`` (``FRAME_FIELDS``
    as numbers): at t_k = k Ts the frame of the state at t_k, stamped with the
    robot time ``calibration_time + t_k``. The accelerometer sees the speed's
    change over the last period. The noise is drawn once, for the calibration
    frames first (:meth:`calibration_frames`, the robot at rest at ``x0`` before
    arming) and then one row per sample, so two loops fed by equal states get
    equal frames.

    Parameters
    ----------
    params : RobotParams. settings : FrameSettings. Ts : s. duration : s (noise rows).
    x0 : (6,) the state at rest during calibration.
    """

    def __init__(self, params, settings: FrameSettings, Ts: float, duration: float, x0):
        super().__init__()
        self.params, self.settings, self.Ts = params, settings, float(Ts)
        self.x0 = np.asarray(x0, dtype=float)
        self.n_cal = int(round(settings.calibration_time / self.Ts))
        rows = self.n_cal + int(math.ceil(duration / self.Ts)) + 2
        self.noise = np.random.default_rng(settings.seed).normal(size=(rows, 6))
        self._state = self.DeclareVectorInputPort("state", 6)
        self._prev_v = self.DeclareDiscreteState(BasicVector([float(self.x0[1])]))
        self.DeclarePeriodicDiscreteUpdateEvent(self.Ts, 0.0, self._update)
        self.DeclareVectorOutputPort("frame", NUM_FRAME, self._calc)

    def robot_time(self, k: int) -> float:
        return (self.n_cal + k) * self.Ts

    def calibration_frames(self) -> np.ndarray:
        """(n_cal, 10) the frames at rest at ``x0`` before arming (robot times 0, Ts, ...)."""
        return np.array([sensor_values(self.x0, self.x0[1], self.Ts, False, k * self.Ts, self.params, self.settings,
                                       self.noise[k], armed=False) for k in range(self.n_cal)])

    def _calc(self, context, output):
        k = int(round(context.get_time() / self.Ts))
        prev_v = context.get_discrete_state(self._prev_v).GetAtIndex(0)
        output.SetFromVector(sensor_values(self._state.Eval(context), prev_v, self.Ts, True, self.robot_time(k),
                                           self.params, self.settings, self.noise[self.n_cal + k]).astype(float))

    def _update(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._prev_v).SetAtIndex(0, self._state.Eval(context)[1])


@dataclasses.dataclass(frozen=True)
class Calibration:
    """What ``HardwareDriver.calibrate`` leaves: gyro bias (rad/s), tilt (rad),
    the newest frame's stamp and counts, the robot clock (s) and the frames' count."""

    gyro_bias: float
    theta: float
    stamp: int
    counts: tuple
    robot_time: float
    frames: int


def calibrate(frames) -> Calibration:
    """``HardwareDriver.calibrate`` on recorded frames (``FRAME_FIELDS`` rows): the gyro
    bias is the mean pitch-rate reading, the tilt the mean accelerometer's."""
    p = np.asarray(frames, dtype=float)
    robot_time, stamp = 0.0, None
    for t_us in p[:, 0].astype(np.int64):
        robot_time += 0.0 if stamp is None else ((int(t_us) - stamp) % 2**32) * 1e-6
        stamp = int(t_us)
    return Calibration(float(np.mean(p[:, 7])) / protocol.GYRO_LSB_PER_RADS,
                       accel_tilt(np.mean(p[:, 3]), np.mean(p[:, 5])), stamp,
                       (int(p[-1, 1]), int(p[-1, 2])), robot_time, len(p))


# HostSensing's discrete state.
(H_THETA, H_STAMP, H_ROBOT_TIME, H_HAS_LAST, H_LAST_TIME, H_LAST_X, H_LAST_ALPHA, H_V, H_ALPHA_DOT) = range(9)


class HostSensing(LeafSystem):
    """The driver's sensing of one frame per sample, as a plant stand-in.

    Input ``frame``; outputs ``state`` [x, v, alpha, alpha_dot, theta,
    theta_dot] and ``measurement`` [x, alpha, theta], at t_k those of the frame
    of t_k (the frame's processing is a function of it and of the previous
    samples' filter and pose, held in the discrete state and updated at t_k), as
    ``HardwareDriver.ReadSensors`` computes them after ``calibrate``.

    Parameters
    ----------
    params : RobotParams (r, b). link : LinkSettings (filter_tau, counts_per_rev).
    calibration : :class:`Calibration`. Ts : s.
    """

    def __init__(self, params, link, calibration: Calibration, Ts: float):
        super().__init__()
        self.params, self.link, self.cal = params, link, calibration
        held = np.zeros(9)
        held[H_THETA], held[H_STAMP], held[H_ROBOT_TIME] = calibration.theta, calibration.stamp, calibration.robot_time
        self._frame = self.DeclareVectorInputPort("frame", NUM_FRAME)
        self._held = self.DeclareDiscreteState(BasicVector(held))
        self.DeclarePeriodicDiscreteUpdateEvent(Ts, 0.0, self._update)
        self.DeclareVectorOutputPort("state", 6, lambda c, o: o.SetFromVector(self._sense(c)[1]))
        self.DeclareVectorOutputPort("measurement", 3, lambda c, o: o.SetFromVector(self._sense(c)[1][[0, 2, 4]]))

    def _sense(self, context):
        h = context.get_discrete_state(self._held).CopyToVector()
        t_us, enc_r, enc_l, ax, _, az, _, gy, _, _ = (int(round(v)) for v in self._frame.Eval(context))
        dt = ((t_us - int(h[H_STAMP])) % 2**32) * 1e-6  # _accept_sensor
        h[H_STAMP] = t_us
        h[H_ROBOT_TIME] += dt
        omega_y = gy / protocol.GYRO_LSB_PER_RADS - self.cal.gyro_bias
        f = ComplementaryFilter(self.link.filter_tau)
        f.theta = h[H_THETA]
        h[H_THETA] = f.update(ax / protocol.ACCEL_LSB_PER_MS2, az / protocol.ACCEL_LSB_PER_MS2, omega_y, dt)
        x, alpha = encoders_to_pose(enc_r, enc_l, self.link.counts_per_rev, self.params)  # ReadSensors
        if h[H_HAS_LAST]:
            span = h[H_ROBOT_TIME] - h[H_LAST_TIME]
            if span > 0:
                h[H_V] = (x - h[H_LAST_X]) / span
                h[H_ALPHA_DOT] = (alpha - h[H_LAST_ALPHA]) / span
        h[H_HAS_LAST], h[H_LAST_TIME], h[H_LAST_X], h[H_LAST_ALPHA] = 1.0, h[H_ROBOT_TIME], x, alpha
        sensed = np.array([x, h[H_V], alpha, h[H_ALPHA_DOT], h[H_THETA], gy / protocol.GYRO_LSB_PER_RADS
                           - self.cal.gyro_bias])
        return h, sensed

    def _update(self, context, discrete_state):
        discrete_state.set_value(self._held, self._sense(context)[0])


def initial_estimate(calibration: Calibration, params, counts_per_rev: int) -> np.ndarray:
    """The estimate at ARM from the sensors: [x, 0, alpha, 0, theta, 0] of the newest
    calibration frame and the calibrated tilt (the generated chain's ``arm``)."""
    x, alpha = encoders_to_pose(*calibration.counts, counts_per_rev, params)
    return np.array([x, 0.0, alpha, 0.0, calibration.theta, 0.0])
