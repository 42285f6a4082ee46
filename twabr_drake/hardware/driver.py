"""``HardwareDriver``: the real robot behind the plant's ports.

It stands in for ``TwabrPlant`` in a diagram: input ``torque`` [T_r, T_l];
outputs ``measurement`` [x, alpha, theta], ``state`` [x, v, alpha, alpha_dot,
theta, theta_dot] (rates from encoder differences and the gyro), and
``status`` (see ``STATUS_NAMES``). It talks the protocol of
``docs/protocol.md`` over any pyserial URL (``/dev/ttyUSB0``,
``socket://HOST:PORT``, ``loop://``).

Timing, with Ts the controllers' period: the driver reads the link shortly
before each control sample (offset Ts - ``read_lead``), draining all buffered
input and acting on the newest frame, and sends the command shortly after it
(offset ``send_lag``).

Safety is judged in time, not in ticks (``LinkSettings``): the host clock
(``clock``, monotonic seconds) says how long ago the newest valid sensor frame
arrived, and its robot time stamp how old it is (its sampling instant on the
host clock is estimated from the smallest arrival-minus-stamp seen, less the
round trip measured when the robot acknowledges ARM). Ticks that Drake runs
back to back after a host stall find no new frame but a young one: they are
not missing data. Faults (each a message saying why): no valid frame for
``sensor_timeout``, a newest frame older than that, the host loop behind real
time by more than ``max_lag``, a CRC burst, |theta| beyond ``tilt_limit``, an
implausible reading, the robot's FELL or WATCHDOG flag, a non-finite command,
a lost link. On a fault the driver sends zero torque and DISARM and stays
disarmed until :meth:`arm` is called again.

In ``lockstep`` mode (tests, with ``twabr robot-emulator --lockstep``) nothing
is timed: every HEARTBEAT or TORQUE advances the robot one period, the driver
waits for the robot's SYNC before each read, and the host clock counts periods.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import collections
import math
import socket
import time

import numpy as np
import serial
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.hardware import protocol
from twabr_drake.hardware.sensing import ComplementaryFilter, accel_tilt, encoders_to_pose
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, MEASURED, NUM_INPUTS, NUM_STATES, THETA, THETA_DOT, V, X
from twabr_drake.model.settings import LinkSettings

STATUS_NAMES = ("armed", "fault", "frames", "crc_errors", "malformed", "replayed", "missed_samples",
                "sent_T_r", "sent_T_l", "sensor_age", "wall_time", "lag", "frames_tick")
(ARMED, FAULT, FRAMES, CRC_ERRORS, MALFORMED, REPLAYED, MISSED, SENT_T_R, SENT_T_L, SENSOR_AGE, WALL_TIME, LAG,
 FRAMES_TICK) = range(len(STATUS_NAMES))

# Fault codes on status[FAULT].
NO_FAULT = 0
FAULT_SENSOR_TIMEOUT = 1
FAULT_CRC_BURST = 2
FAULT_TILT = 3
FAULT_LINK_LOST = 4
FAULT_BAD_COMMAND = 5
FAULT_OVERRUN = 6
FAULT_ROBOT_FLAG = 7
FAULT_IMPLAUSIBLE = 8
FAULT_STALE = 9

READ_CHUNK = 65536
MAX_READ_PER_TICK = 1 << 20  # bytes; more in one period is a flood, not a robot
LOCKSTEP_WAIT = 10.0  # s of wall time for the robot's SYNC before the link counts as lost
OFFSET_WINDOW = 10.0  # s; the clock offset is the smallest one seen in the last 10-20 s (robot clock drift)


class ArmRefused(ConnectionError):
    """The robot was not armed (too tilted, no fresh sensor frames)."""


class TickTiming:
    """The loop's timing in constant memory (a run may last a day): counters and
    maxima, and the period jitter |period - Ts| in a histogram of JITTER_DECADES x
    BINS_PER_DECADE log-spaced bins from 1 us (below it: 0) for its percentiles,
    each reported as its bin's upper edge (at most 2.3 % high)."""

    BINS_PER_DECADE = 100
    JITTER_FLOOR = 1e-6  # s
    JITTER_DECADES = 7  # up to 10 s; beyond, the last bin

    def __init__(self, Ts: float):
        self.Ts = Ts
        self.ticks = self.late = self.overruns = self.frames_sum = self.frames_max = 0
        self.max_lag = self.jitter_max = 0.0
        self.max_age = None
        self._last_wall = None
        self._hist = np.zeros(1 + self.JITTER_DECADES * self.BINS_PER_DECADE, dtype=np.int64)

    def add(self, wall: float, lag: float, age: float, frames: int) -> None:
        if self._last_wall is not None:
            jitter = abs(wall - self._last_wall - self.Ts)
            self.jitter_max = max(self.jitter_max, jitter)
            b = 0 if jitter < self.JITTER_FLOOR else \
                1 + int(math.log10(jitter / self.JITTER_FLOOR) * self.BINS_PER_DECADE)
            self._hist[min(b, self._hist.size - 1)] += 1
        self._last_wall = wall
        self.ticks += 1
        self.late += lag > self.Ts / 2
        self.overruns += lag > self.Ts
        self.max_lag = max(self.max_lag, lag)
        if math.isfinite(age):
            self.max_age = age if self.max_age is None else max(self.max_age, age)
        self.frames_sum += frames
        self.frames_max = max(self.frames_max, frames)

    def jitter_percentile(self, q: float) -> float:
        n = int(self._hist.sum())
        if n == 0:
            return 0.0
        b = int(np.searchsorted(np.cumsum(self._hist), math.ceil(q / 100 * n)))
        edge = 0.0 if b == 0 else self.JITTER_FLOOR * 10 ** (b / self.BINS_PER_DECADE)
        return min(edge, self.jitter_max)


class HardwareDriver(LeafSystem):
    """Discrete driver of the robot link, period Ts (the robot's sample time).

    Parameters
    ----------
    url : pyserial URL of the robot link.
    params : RobotParams (wheel radius, half track, torque limit, sample time).
    link : LinkSettings (timeouts, limits, encoder resolution).
    lockstep : advance one period per exchanged frame, with no wall clock.
    clock : host clock, monotonic seconds (default ``time.monotonic``).
    """

    def __init__(self, url: str, params: RobotParams, link: LinkSettings = LinkSettings(),
                 lockstep: bool = False, clock=time.monotonic, baudrate: int = 115200):
        super().__init__()
        self.params = params
        self.link = link
        self.Ts = check_sample_time(params.sample_time)
        if not link.read_lead < self.Ts or not link.send_lag < self.Ts - link.read_lead:
            raise InputError(f"link.read_lead and link.send_lag must fit in the period Ts = {self.Ts} s")
        try:
            # No write timeout: pyserial raises it after the bytes went out.
            self.port = serial.serial_for_url(url, baudrate=baudrate, timeout=0, write_timeout=None)
        except (serial.SerialException, OSError, ValueError) as err:
            raise InputError(f"cannot open robot link {url!r}: {err}") from None
        self.url = url
        self.lockstep = lockstep
        self._steps = 0  # lockstep: periods the robot was asked to advance
        self._synced = 0  # lockstep: periods it reported done
        self.clock = (lambda: self._steps * self.Ts) if lockstep else clock
        self.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.SYNC))
        self.filter = ComplementaryFilter(link.filter_tau)
        self._seq = 0
        self.armed = False
        self.fault = NO_FAULT
        self.fault_time = None
        self.fault_wall_time = None
        self._fault_text = "none"
        self.sent = np.zeros(NUM_INPUTS)
        self._missed = 0
        self._crc_history = collections.deque(maxlen=link.crc_window)
        self._last = None  # (robot time, x, alpha) of the previous sample's frame
        self._counts = None  # encoder counts of the previous frame
        self._stamp = None  # t_us of the newest frame
        self._robot_time = 0.0  # s, unwrapped robot clock of the newest frame
        self._robot_seq = None
        self.dropped = 0  # robot frames missing from the sequence numbers (lost or corrupted)
        self.sensor_frames = 0  # valid sensor frames received
        self._arrival = None  # host time the newest frame arrived
        self._offset = [math.inf, math.inf]  # min(arrival - robot time): this window, last window
        self._offset_window_end = None
        self._round_trip = 0.0  # s, host-to-robot-to-host margin measured at ARM
        self._arm_time = None
        self._robot_armed_seen = False
        self._flags = 0
        self._anchor = math.inf  # min(host time - simulated time): real time's origin
        self.timing = TickTiming(self.Ts)
        self.gyro_bias = 0.0  # rad/s, from calibrate()

        self._torque_port = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self._state = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_STATES)))
        self._status = self.DeclareDiscreteState(BasicVector(np.zeros(len(STATUS_NAMES))))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.Ts, self.Ts - link.read_lead, self.ReadSensors)
        self.DeclarePeriodicPublishEvent(self.Ts, link.send_lag, self.SendCommand)
        self.DeclareStateOutputPort("state", self._state)
        self.DeclareVectorOutputPort("measurement", len(MEASURED), self.CalcMeasurement,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareStateOutputPort("status", self._status)

    # ------------------------------------------------------------ link
    def _write(self, msg_type, payload=(), time=None):
        seq, self._seq = self._seq, (self._seq + 1) & 0xFFFF  # used once, whatever the write does
        try:
            self.port.write(protocol.encode(msg_type, seq, payload))
        except (serial.SerialException, OSError) as err:
            self._set_fault(FAULT_LINK_LOST, time, f"link lost ({err})")
            return False
        if self.lockstep and msg_type in (protocol.TORQUE, protocol.HEARTBEAT):
            self._steps += 1
        return True

    def _set_fault(self, code, time, text):
        if self.fault == NO_FAULT:
            self.fault, self.fault_time, self._fault_text = code, time, text
            self.fault_wall_time = self.clock()
        self.armed = False

    def _receive(self) -> list:
        """The valid sensor frames of everything buffered on the link (at most
        MAX_READ_PER_TICK bytes: the rest of a flood waits, and ages); in lockstep,
        first wait until the robot has reported (SYNC) every period asked of it."""
        frames, total = [], 0
        while total < MAX_READ_PER_TICK:
            data = self.port.read(READ_CHUNK)
            if not data:
                if not self.lockstep or self._synced >= self._steps:
                    break
                self.port.timeout = LOCKSTEP_WAIT
                try:
                    data = self.port.read(1)
                finally:
                    self.port.timeout = 0
                if not data:
                    raise serial.SerialException(f"no SYNC from the robot in {LOCKSTEP_WAIT} s")
            total += len(data)
            for frame in self.decoder.feed(data):
                if self._robot_seq is not None:  # one sequence for all the robot's frames
                    self.dropped += (frame.seq - self._robot_seq - 1) % 65536
                self._robot_seq = frame.seq
                if frame.type == protocol.SYNC:
                    self._synced += 1
                else:
                    frames.append(frame)
        return frames

    def arm(self):
        """Clear a fault and arm the robot (sends ARM), if it is upright and its
        sensor frames are fresh; else raise :class:`ArmRefused`."""
        now = self.clock()
        age = math.inf if self._arrival is None else now - self._arrival
        if age > self.link.sensor_timeout:
            raise ArmRefused(f"no fresh sensor frame (newest {age:.3f} s old, limit {self.link.sensor_timeout} s)")
        theta = self.filter.theta
        if theta is None:
            raise ArmRefused("no tilt estimate yet")
        if not abs(theta) <= self.link.arm_tilt:
            raise ArmRefused(f"tilt {theta:.3f} rad is beyond the arming limit of {self.link.arm_tilt} rad: "
                             "hold the robot upright")
        self.fault, self.fault_time, self.fault_wall_time, self._fault_text = NO_FAULT, None, None, "none"
        self._missed = 0
        self._crc_history.clear()
        self._robot_armed_seen = False
        self._arm_time = now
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
        readings = []
        end = self.clock() + duration
        while self.clock() < end:
            if self.lockstep:
                self._write(protocol.HEARTBEAT)
            try:
                frames = self._receive()
            except (serial.SerialException, OSError) as err:
                raise ConnectionError(f"robot link {self.url} failed during calibration: {err}") from None
            for frame in frames:
                self._accept_sensor(frame)
                readings.append(frame.payload)
            if not self.lockstep:
                time.sleep(0.002)
        if not readings:
            raise ConnectionError(f"no valid sensor frame from {self.url} in {duration} s: is the robot on?")
        p = np.array(readings, dtype=float)
        self.gyro_bias = float(np.mean(p[:, 7])) / protocol.GYRO_LSB_PER_RADS
        self.filter.theta = accel_tilt(np.mean(p[:, 3]), np.mean(p[:, 5]))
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
                    sock.settimeout(0.5)
                    while sock.recv(READ_CHUNK):
                        pass
                except OSError:
                    pass
                sock.close()
                self.port._socket = None
                self.port.is_open = False
            self.port.close()

    def fault_message(self) -> str:
        return self._fault_text

    # ------------------------------------------------------------ sensing
    def _accept_sensor(self, frame):
        """Book-keeping of one valid sensor frame: clocks, drops, the tilt filter.
        Returns what is implausible about it, or None."""
        t_us, *_, flags = frame.payload
        dt = 0.0 if self._stamp is None else ((t_us - self._stamp) % 2**32) * 1e-6
        self._stamp = t_us
        self._robot_time += dt
        self.sensor_frames += 1
        now = self.clock()
        self._arrival = now
        if self._offset_window_end is None or now > self._offset_window_end:
            self._offset = [math.inf, self._offset[0]]
            self._offset_window_end = now + OFFSET_WINDOW
        self._offset[0] = min(self._offset[0], now - self._robot_time)
        if self._arm_time is not None and flags & protocol.FLAG_ARMED and not self._robot_armed_seen:
            # This frame was sampled after the robot got ARM, so at least at _arm_time.
            self._robot_armed_seen = True
            self._round_trip = max(0.0, min(self._offset) - (self._arm_time - self._robot_time))
        self._flags = flags
        _, _, _, ax, _, az, _, gy, _, _ = frame.payload
        omega_y = gy / protocol.GYRO_LSB_PER_RADS - self.gyro_bias
        self.filter.update(ax / protocol.ACCEL_LSB_PER_MS2, az / protocol.ACCEL_LSB_PER_MS2, omega_y, dt)
        implausible = self._implausible(frame, dt)
        self._counts = frame.payload[1:3]
        return implausible

    def _sampled(self) -> float:
        """When the newest frame was sampled, on the host clock (at the earliest the
        round trip allows: ages are upper bounds)."""
        return self._robot_time + min(self._offset) - self._round_trip

    def sensor_age(self, now: float) -> float:
        """s since the newest frame was sampled (host clock), inf before any frame."""
        return math.inf if self._arrival is None else max(now - self._sampled(), now - self._arrival)

    def _implausible(self, frame, dt):
        _, enc_r, enc_l, *_ = frame.payload
        gy = frame.payload[7]
        if abs(gy) >= protocol.GYRO_RAW_LIMIT:
            return f"pitch rate reading {gy} at the end of the gyro's range (+-1000 deg/s)"
        if self._counts is not None:
            link = self.link
            allowed = link.max_wheel_speed * max(dt, self.Ts) * link.counts_per_rev / (2 * math.pi) + 2
            for side, new, old in (("right", enc_r, self._counts[0]), ("left", enc_l, self._counts[1])):
                if abs(new - old) > allowed:
                    return (f"{side} encoder step of {new - old} counts in {dt:.4f} s "
                            f"(the wheels make at most {allowed:.0f} at {link.max_wheel_speed} rad/s)")
        return None

    # ------------------------------------------------------------ events
    def ReadSensors(self, context, state):
        t = context.get_time()
        before = self.decoder.stats.crc_errors
        try:
            frames = self._receive() if self.port.is_open else []
        except (serial.SerialException, OSError) as err:
            frames = []
            self._set_fault(FAULT_LINK_LOST, t, f"link lost ({err})")
        self._crc_history.append(self.decoder.stats.crc_errors - before)
        now = self.clock()
        self._anchor = min(self._anchor, now - t)
        lag = now - (self._anchor + t)
        discrete = state.get_mutable_discrete_state()
        sensed = discrete.get_vector(self._state).CopyToVector()
        implausible = None
        for frame in frames:
            implausible = self._accept_sensor(frame) or implausible
        sensors = len(frames)
        if sensors:
            self._missed = 0
            x, alpha = encoders_to_pose(*self._counts, self.link.counts_per_rev, self.params)
            if self._last is not None:
                span = self._robot_time - self._last[0]
                if span > 0:
                    sensed[V] = (x - self._last[1]) / span
                    sensed[ALPHA_DOT] = (alpha - self._last[2]) / span
            self._last = (self._robot_time, x, alpha)
            sensed[X], sensed[ALPHA], sensed[THETA] = x, alpha, self.filter.theta
            sensed[THETA_DOT] = frames[-1].payload[7] / protocol.GYRO_LSB_PER_RADS - self.gyro_bias
        else:
            self._missed += 1
        age = self.sensor_age(now)
        if self.armed:
            self._check_safety(t, now, lag, sensed[THETA], implausible)
        self.timing.add(now, lag, age, sensors)
        discrete.set_value(self._state, sensed)
        stats = self.decoder.stats
        discrete.set_value(self._status, [
            float(self.armed), self.fault, stats.frames, stats.crc_errors, stats.malformed + stats.oversized,
            stats.replayed, self._missed, self.sent[0], self.sent[1], age, now, lag, sensors])

    def _check_safety(self, t, now, lag, theta, implausible):
        link = self.link
        since = math.inf if self._arrival is None else now - self._arrival
        flags = self._flags
        if since > link.sensor_timeout:
            self._set_fault(FAULT_SENSOR_TIMEOUT, t, f"no valid sensor frame for {since:.3f} s "
                            f"(limit {link.sensor_timeout} s)")
        elif self._arrival - self._sampled() > link.sensor_timeout:
            self._set_fault(FAULT_STALE, t, f"the newest sensor frame was {self._arrival - self._sampled():.3f} s "
                            f"old when it arrived (limit {link.sensor_timeout} s): link latency or a flood")
        elif lag > link.max_lag:
            self._set_fault(FAULT_OVERRUN, t, f"this computer could not keep up: the control loop fell {lag:.3f} s "
                            f"behind real time (limit {link.max_lag} s)")
        elif sum(self._crc_history) >= link.crc_burst:
            self._set_fault(FAULT_CRC_BURST, t, f"CRC error burst ({link.crc_burst} or more in {link.crc_window} "
                            "samples)")
        elif implausible:
            self._set_fault(FAULT_IMPLAUSIBLE, t, f"implausible sensor value: {implausible}")
        elif flags & (protocol.FLAG_FELL | protocol.FLAG_WATCHDOG):
            names = [name for bit, name in protocol.FLAG_NAMES.items() if flags & bit]
            self._set_fault(FAULT_ROBOT_FLAG, t, f"the robot reports {' and '.join(names)}")
        elif self._robot_armed_seen and not flags & protocol.FLAG_ARMED:
            self._set_fault(FAULT_ROBOT_FLAG, t, "the robot reports it is disarmed")
        elif abs(theta) > link.tilt_limit:
            self._set_fault(FAULT_TILT, t, f"tilt {theta:.3f} rad beyond the limit of {link.tilt_limit} rad")

    def SendCommand(self, context):
        u = np.asarray(self._torque_port.Eval(context), dtype=float)
        now = context.get_time()
        if self.armed and not np.all(np.isfinite(u)):
            self._set_fault(FAULT_BAD_COMMAND, now, "non-finite torque command")
        if self.armed:
            limit = self.params.torque_limit
            self.sent = np.clip(u, -limit, limit)
            if not self._write(protocol.TORQUE, tuple(self.sent), now):
                self.sent = np.zeros(NUM_INPUTS)
        elif not self.port.is_open or self.fault == FAULT_LINK_LOST:
            self.sent = np.zeros(NUM_INPUTS)
        elif np.any(self.sent != 0) or self.fault != NO_FAULT:
            self.sent = np.zeros(NUM_INPUTS)
            self._write(protocol.TORQUE, (0.0, 0.0), now)
            self._write(protocol.DISARM, (), now)
        else:
            self._write(protocol.HEARTBEAT, (), now)

    def CalcMeasurement(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state).value()[list(MEASURED)])

    # ------------------------------------------------------------ report
    def timing_report(self) -> dict:
        """The loop's timing: period jitter |period - Ts|, ticks late by more than
        Ts/2, overruns (late by more than Ts: run back to back), sensor age, frames."""
        t = self.timing
        stats = self.decoder.stats
        return {
            "ticks": t.ticks,
            "jitter_p50_s": t.jitter_percentile(50), "jitter_p99_s": t.jitter_percentile(99),
            "jitter_max_s": t.jitter_max,
            "late_ticks": t.late, "overruns": t.overruns, "max_lag_s": t.max_lag, "max_sensor_age_s": t.max_age,
            "frames": self.sensor_frames, "frames_per_tick_mean": t.frames_sum / t.ticks if t.ticks else 0.0,
            "frames_per_tick_max": t.frames_max,
            "dropped_frames": self.dropped, "crc_errors": stats.crc_errors,
            "malformed": stats.malformed + stats.oversized, "replayed": stats.replayed,
            "round_trip_s": self._round_trip,
        }
