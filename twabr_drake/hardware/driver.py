"""``HardwareDriver``: the real robot behind the plant's ports.

It stands in for ``TwabrPlant`` in a diagram: input ``torque`` [T_r, T_l];
outputs ``measurement`` [x, alpha, theta], ``state`` [x, v, alpha, alpha_dot,
theta, theta_dot] (rates from encoder differences and the gyro), and
``status`` (see ``STATUS_NAMES``). It talks the protocol of
``docs/protocol.md`` over any pyserial URL (``/dev/ttyUSB0``,
``socket://HOST:PORT``, ``loop://``).

Timing, with Ts the controllers' period: the driver reads the link shortly
before each control sample (offset Ts - ``read_lead``) and sends the command
shortly after it (offset ``send_lag``), so a command is computed from a
reading a few milliseconds old and sent in the same period.

Safety: no valid sensor frame for ``timeout_samples`` samples, a burst of CRC
errors, |theta| beyond ``tilt_limit``, a non-finite command or a lost link is
a fault: the driver sends zero torque and DISARM, reports the fault on
``status``, and stays disarmed until :meth:`arm` is called again.
"""

from __future__ import annotations

import collections
import math
import socket

import numpy as np
import serial
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.hardware import protocol
from twabr_drake.hardware.sensing import ComplementaryFilter, accel_tilt, encoders_to_pose
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, MEASURED, NUM_INPUTS, NUM_STATES, THETA, THETA_DOT, V, X

STATUS_NAMES = ("armed", "fault", "frames", "crc_errors", "malformed", "replayed", "missed_samples",
                "sent_T_r", "sent_T_l")
(ARMED, FAULT, FRAMES, CRC_ERRORS, MALFORMED, REPLAYED, MISSED, SENT_T_R, SENT_T_L) = range(len(STATUS_NAMES))

# Fault codes on status[FAULT].
NO_FAULT = 0
FAULT_SENSOR_TIMEOUT = 1
FAULT_CRC_BURST = 2
FAULT_TILT = 3
FAULT_LINK_LOST = 4
FAULT_BAD_COMMAND = 5
FAULT_MESSAGES = {
    NO_FAULT: "none",
    FAULT_SENSOR_TIMEOUT: "no valid sensor frame for {timeout} samples",
    FAULT_CRC_BURST: "CRC error burst ({burst} or more in {window} samples)",
    FAULT_TILT: "tilt beyond the limit of {tilt} rad",
    FAULT_LINK_LOST: "link lost",
    FAULT_BAD_COMMAND: "non-finite torque command",
}

READ_CHUNK = 4096


class HardwareDriver(LeafSystem):
    """Discrete driver of the robot link, period Ts (default: the robot's sample time).

    Parameters
    ----------
    url : pyserial URL of the robot link.
    params : RobotParams (wheel radius, half track, torque limit, sample time).
    counts_per_rev : encoder counts per wheel turn.
    tilt_limit : rad; beyond it the driver disarms.
    timeout_samples : samples without a valid sensor frame before a fault.
    crc_burst, crc_window : that many CRC errors within the last crc_window samples is a fault.
    filter_tau : complementary filter time constant, s.
    read_lead, send_lag : s before / after each control sample the link is read / written.
    """

    def __init__(self, url: str, params: RobotParams, Ts: float | None = None, counts_per_rev: int = 3200,
                 tilt_limit: float = 0.8, timeout_samples: int = 3, crc_burst: int = 6, crc_window: int = 10,
                 filter_tau: float = 2.0, read_lead: float = 0.002, send_lag: float = 0.001, baudrate: int = 115200):
        super().__init__()
        self.params = params
        self.Ts = check_sample_time(params.sample_time if Ts is None else Ts)
        if not 0 <= read_lead < self.Ts or not 0 <= send_lag < self.Ts - read_lead:
            raise ValueError(f"read_lead and send_lag must fit in the period Ts = {self.Ts} s")
        if not isinstance(counts_per_rev, int) or counts_per_rev < 1:
            raise ValueError(f"counts_per_rev must be an integer >= 1, got {counts_per_rev!r}")
        if not 0 < tilt_limit < math.pi / 2:
            raise ValueError(f"tilt_limit must be in (0, pi/2) rad, got {tilt_limit!r}")
        self.counts_per_rev = counts_per_rev
        self.tilt_limit = tilt_limit
        self.timeout_samples = timeout_samples
        self.crc_burst, self.crc_window = crc_burst, crc_window
        try:
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=self.Ts)
        except (serial.SerialException, OSError, ValueError) as err:
            raise ValueError(f"cannot open robot link {url!r}: {err}") from None
        self.url = url
        self.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR,))
        self.filter = ComplementaryFilter(filter_tau)
        self._seq = 0
        self.armed = False
        self.fault = NO_FAULT
        self.fault_time = None
        self.sent = np.zeros(NUM_INPUTS)
        self._missed = 0
        self._crc_history = collections.deque(maxlen=crc_window)
        self._last = None  # (t_us, x, alpha) of the previous sample's frame
        self._robot_time = None
        self.gyro_bias = 0.0  # rad/s, from calibrate()

        self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self._state = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_STATES)))
        self._status = self.DeclareDiscreteState(BasicVector(np.zeros(len(STATUS_NAMES))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.Ts, self.Ts - read_lead, self.ReadSensors)
        self.DeclarePeriodicPublishEvent(self.Ts, send_lag, self.SendCommand)
        self.DeclareStateOutputPort("state", self._state)
        self.DeclareVectorOutputPort("measurement", len(MEASURED), self.CalcMeasurement,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareStateOutputPort("status", self._status)

    # ------------------------------------------------------------ link
    def _write(self, msg_type, payload=(), time=None):
        try:
            self.port.write(protocol.encode(msg_type, self._seq, payload))
            self._seq = (self._seq + 1) & 0xFFFF
            return True
        except (serial.SerialException, OSError):
            self._set_fault(FAULT_LINK_LOST, time)
            return False

    def _set_fault(self, code, time=None):
        if self.fault == NO_FAULT:
            self.fault, self.fault_time = code, time
        self.armed = False

    def arm(self):
        """Clear a fault and arm the robot (sends ARM)."""
        self.fault, self.fault_time = NO_FAULT, None
        self._missed = 0
        self._crc_history.clear()
        self.armed = self._write(protocol.ARM)

    def disarm(self):
        """Zero torque, then DISARM."""
        self.armed = False
        self.sent = np.zeros(NUM_INPUTS)
        self._write(protocol.TORQUE, (0.0, 0.0))
        self._write(protocol.DISARM)

    def calibrate(self, duration: float = 0.5):
        """With the robot held still (before arming): the gyro's pitch bias is its
        mean reading, and the tilt starts from the mean accelerometer reading."""
        import time

        readings = []
        end = time.monotonic() + duration
        while time.monotonic() < end:
            try:
                data = self.port.read(READ_CHUNK)
            except (serial.SerialException, OSError) as err:
                raise ConnectionError(f"robot link {self.url} failed during calibration: {err}") from None
            readings += [f.payload for f in self.decoder.feed(data)]
            time.sleep(0.002)
        if not readings:
            raise ConnectionError(f"no valid sensor frame from {self.url} in {duration} s: is the robot on?")
        p = np.array(readings, dtype=float)
        self.gyro_bias = float(np.mean(p[:, 7])) / protocol.GYRO_LSB_PER_RADS
        self.filter.theta = accel_tilt(np.mean(p[:, 3]), np.mean(p[:, 5]))
        self._robot_time = int(p[-1, 0])
        return len(readings)

    def close(self):
        """Disarm (zero torque first) and close the link."""
        try:
            if self.port.is_open:
                self.disarm()
        finally:
            sock = getattr(self.port, "_socket", None)
            if sock is not None:
                # pyserial's socket close() sleeps 0.3 s "for quick reconnects", and closing
                # with unread input sends a reset that can destroy the DISARM in flight:
                # end the stream after it, drain, then close.
                try:
                    sock.shutdown(socket.SHUT_WR)
                    sock.setblocking(False)
                    while sock.recv(READ_CHUNK):
                        pass
                except OSError:
                    pass
                sock.close()
                self.port._socket = None
                self.port.is_open = False
            self.port.close()

    def fault_message(self) -> str:
        return FAULT_MESSAGES[self.fault].format(timeout=self.timeout_samples, burst=self.crc_burst,
                                                 window=self.crc_window, tilt=self.tilt_limit)

    # ------------------------------------------------------------ events
    def ReadSensors(self, context, state):
        try:
            data = self.port.read(READ_CHUNK) if self.port.is_open else b""
        except (serial.SerialException, OSError):
            data = b""
            self._set_fault(FAULT_LINK_LOST, context.get_time())
        before = self.decoder.stats.crc_errors
        frames = self.decoder.feed(data)
        self._crc_history.append(self.decoder.stats.crc_errors - before)
        discrete = state.get_mutable_discrete_state()
        sensed = discrete.get_vector(self._state).CopyToVector()
        if frames:
            self._missed = 0
            for frame in frames:
                t_us, enc_r, enc_l, ax, _, az, _, gy, _, _ = frame.payload
                dt = 0.0 if self._robot_time is None else ((t_us - self._robot_time) % 2**32) * 1e-6
                self._robot_time = t_us
                omega_y = gy / protocol.GYRO_LSB_PER_RADS - self.gyro_bias
                theta = self.filter.update(ax / protocol.ACCEL_LSB_PER_MS2, az / protocol.ACCEL_LSB_PER_MS2,
                                           omega_y, dt)
            x, alpha = encoders_to_pose(enc_r, enc_l, self.counts_per_rev, self.params)
            if self._last is not None:
                span = ((t_us - self._last[0]) % 2**32) * 1e-6
                if span > 0:
                    sensed[V] = (x - self._last[1]) / span
                    sensed[ALPHA_DOT] = (alpha - self._last[2]) / span
            self._last = (t_us, x, alpha)
            sensed[X], sensed[ALPHA], sensed[THETA] = x, alpha, theta
            sensed[THETA_DOT] = omega_y
        else:
            self._missed += 1
        if self.armed:
            if self._missed >= self.timeout_samples:
                self._set_fault(FAULT_SENSOR_TIMEOUT, context.get_time())
            elif sum(self._crc_history) >= self.crc_burst:
                self._set_fault(FAULT_CRC_BURST, context.get_time())
            elif abs(sensed[THETA]) > self.tilt_limit:
                self._set_fault(FAULT_TILT, context.get_time())
        discrete.set_value(self._state, sensed)
        stats = self.decoder.stats
        discrete.set_value(self._status, [
            float(self.armed), self.fault, stats.frames, stats.crc_errors, stats.malformed + stats.oversized,
            stats.replayed, self._missed, self.sent[0], self.sent[1]])

    def SendCommand(self, context):
        u = np.asarray(self.get_input_port(0).Eval(context), dtype=float)
        if self.armed and not np.all(np.isfinite(u)):
            self._set_fault(FAULT_BAD_COMMAND, context.get_time())
        now = context.get_time()
        if self.armed:
            limit = self.params.torque_limit
            self.sent = np.clip(u, -limit, limit)
            if not self._write(protocol.TORQUE, tuple(self.sent), now):
                self.sent = np.zeros(NUM_INPUTS)
        else:
            if np.any(self.sent != 0) or self.fault != NO_FAULT:
                self.sent = np.zeros(NUM_INPUTS)
                if self.port.is_open and self.fault != FAULT_LINK_LOST:
                    self._write(protocol.TORQUE, (0.0, 0.0), now)
                    self._write(protocol.DISARM, (), now)
            elif self.port.is_open and self.fault != FAULT_LINK_LOST:
                self._write(protocol.HEARTBEAT, (), now)

    def CalcMeasurement(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state).value()[list(MEASURED)])
