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
import dataclasses
import math
import socket
import time

import numpy as np
import serial
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.hardware import protocol
from twabr_drake.hardware.clock import OffsetFit, RobotClock
from twabr_drake.hardware.sensing import ComplementaryFilter, accel_tilt, encoders_to_pose
from twabr_drake.hardware.wiring_faults import Wiring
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
FAULT_CLOCK = 10  # the robot's time stamps: a run of rejected ones, or a clock drifting beyond tolerance
FAULT_LATENCY = 11  # the loop's delay (sensor sampled -> command applied) beyond what the design tolerates
FAULT_ARM = 12  # the robot did not acknowledge ARM in time
FAULT_LOG = 13  # the --log file could not be written
FAULT_PROTOCOL = 14  # the robot broke the protocol: an ack of a seq never sent, a version change mid-session
FAULT_DISARM = 15  # the robot still reports ARMED after DISARM_TRIES DISARMs (see confirm_disarm)

READ_CHUNK = 65536
MAX_READ_PER_TICK = 1 << 20  # bytes; more in one period is a flood, not a robot
LOCKSTEP_WAIT = 4.0  # s of wall time for the robot's SYNC before the link counts as lost
LOCKSTEP_STREAMING = 2.0  # s of wall time of sensor frames with no SYNC: the robot runs in real time
TIME_REJECT_RUN = 3  # rejected time stamps in a row: a fault while armed (a new time base before ARM)
CLOCK_SLACK = 0.01  # s, a forward step may exceed what the host clock and the latencies explain by this + Ts
LATENCY_HOLD = 0.5  # s, LatencyLimits.hold of a run: a stall is ridden through, a sustained latency is not
VERSION_FALLBACK_FRAMES = 10  # v1 sensor frames, and VERSION_FALLBACK_TIME s, after the host's first frame and
VERSION_FALLBACK_TIME = 0.25  # no v2 one: a v1 robot (a v2 frame later switches back to v2)
PENDING = 256  # host frames remembered until the robot acknowledges them (v2)
# Faults of the link or of this computer's timing. A robot that can hold (CAN_HOLD: a controller
# built into its firmware) is then left to hold its position, not disarmed: the host stops sending,
# the robot's watchdog hands it to its own controller (HOLD), and it balances in place. Every other
# fault (a fall, the tilt, the robot's flags, a bad command, a protocol breach) disarms it.
HOLD_ON_FAULTS = frozenset({FAULT_SENSOR_TIMEOUT, FAULT_LINK_LOST, FAULT_OVERRUN, FAULT_STALE, FAULT_CLOCK,
                            FAULT_LATENCY, FAULT_CRC_BURST, FAULT_LOG})
HOLD_CONFIRM_WAIT = 0.5  # s beyond the robot's watchdog for a SENSOR frame that says HOLD
DISARM_TRIES = 3  # DISARMs sent at the end of a run until a sensor frame sampled after one says disarmed
DISARM_CONFIRM_WAIT = 0.25  # s of wall time per try (lockstep: DISARM_CONFIRM_PERIODS periods)
DISARM_CONFIRM_PERIODS = 20


@dataclasses.dataclass(frozen=True)
class LatencyLimits:
    """What the run accepts of the link's timing.

    max_sensor_age : s; the newest frame older than this when it arrived is a fault
        (with a v2 robot and a loop-delay limit, which holds the sensor age: only
        beyond ``hard_limit``).
    max_command_latency : s or None; the loop's delay, from the sampling of the
        measurement a command is computed from to the robot applying it (v2:
        robot time of the first frame acknowledging the command minus that of the
        measurement, at most one sensor period high; v1: the sensor age at the
        send, with the ARM round trip). Beyond it for ``hold`` s is a fault, and a
        link measured beyond it before ARM is refused.
        None: not checked.
    arm_ack_timeout : s; no ARMED flag (v2: and ack of the ARM) this long after
        ARM is a fault.
    hold : s the sensor age or the loop's delay may stay beyond its limit before
        it is a fault (0: at once).
    hard_limit : s or None; a sensor age or loop delay beyond this is a fault at
        once, whatever ``hold`` (a stall longer than the robot's own watchdog).
    source : how the limits were set, for the messages.
    """

    max_sensor_age: float
    max_command_latency: float | None = None
    arm_ack_timeout: float = 0.1
    source: str = "link settings"
    hold: float = 0.0
    hard_limit: float | None = None

    @classmethod
    def from_link(cls, link: LinkSettings) -> LatencyLimits:
        return cls(link.sensor_timeout, None, link.sensor_timeout, "link settings")


V1_TEXT = "the robot speaks protocol version 1"
V1_LATENCY_TEXT = ("its loop latency cannot be measured (v1 has no ack echo: a latency that creeps is taken for "
                   "clock drift), only bounded from the ARM round trip")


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
    limits : LatencyLimits (default: ``link.sensor_timeout`` for the sensor age
        and the ARM acknowledgement, no loop-delay limit).
    version : protocol version the host speaks first (2, falling back to 1 for a
        v1 robot; 1: v1 only).
    wiring : how the robot is wired (:class:`~twabr_drake.hardware.wiring_faults.Wiring`,
        from the robot file's ``sensors:`` and ``actuator:`` keys): undone on every SENSOR
        frame as it arrives and on every TORQUE sent (default: wired as the protocol says).
    allow_v1 : arm a robot that speaks protocol v1 only (no ack echo: the loop's latency
        cannot be measured, only bounded from the ARM round trip); default: only when the
        host was told to speak v1 (``version=1``). The CLI's ``--allow-v1``.
    """

    ARM_MODE = protocol.MODE_HOST  # the mode a v2 ARM asks for (onboard.OnboardDriver: MODE_ONBOARD)
    COMMAND = protocol.TORQUE  # the host frame whose acknowledgement measures the loop's delay while armed

    def __init__(self, url: str, params: RobotParams, link: LinkSettings = LinkSettings(),
                 lockstep: bool = False, clock=time.monotonic, baudrate: int = 115200,
                 limits: LatencyLimits | None = None, version: int = protocol.V2, wiring: Wiring = Wiring(),
                 command_limit: float | None = None, allow_v1: bool | None = None, actuator=None):
        super().__init__()
        # the robot file's actuator type: a v2 robot that announces another (INFO) is not armed
        self.actuator_type = getattr(actuator, "type", actuator) or "torque"
        self.robot_info = None  # protocol.RobotInfo of the robot's newest INFO frame (v2), or None
        self.allow_v1 = version == protocol.V1 if allow_v1 is None else bool(allow_v1)
        self.wiring = wiring
        self.params = params
        # the TORQUE frame's limit: the torque limit (N m), or a DC motor's V_max (V), a stepper's
        # max_acceleration (rad/s^2): the command's unit is the robot's actuator's
        self.command_limit = params.torque_limit if command_limit is None else float(command_limit)
        self.steps_lost_time = None  # robot time, s, of the first SENSOR frame with STEPS_LOST
        self.link = link
        self.limits = limits or LatencyLimits.from_link(link)
        if version not in protocol.VERSIONS:
            raise InputError(f"protocol version must be one of {protocol.VERSIONS}, got {version!r}")
        self.version = self._initial_version = version  # what the host sends
        self.peer_version = None  # 2 once a v2 frame arrived, 1 after the fallback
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
        self.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.SYNC, protocol.INFO))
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
        self.robot_clock = RobotClock(max_jump=CLOCK_SLACK + self.Ts)
        self.offset_fit = OffsetFit()
        self._robot_seq = None
        self.dropped = 0  # robot frames missing from the sequence numbers (lost or corrupted)
        self.sensor_frames = 0  # valid sensor frames received
        self._arrival = None  # host time the newest frame arrived
        self._round_trip = 0.0  # s, host-to-robot-to-host margin measured at ARM
        self._arm_time = None
        self._arm_seq = None
        self._robot_armed_seen = False
        self._flags = 0
        self._first_write = None  # host time of the host's first frame
        self._v1_frames = 0  # v1 sensor frames since the host's first frame
        self._pending = collections.deque(maxlen=PENDING)  # (seq, type, host time, robot time acted on) sent
        self._written = 0  # host frames sent (seqs used)
        self._ack_synced = False  # v2: the robot acknowledged a seq this host sent (older acks: a past session's)
        self._unsynced_ack = None  # v2: the newest ack of a seq never sent, before the robot acknowledged one of ours
        self._bad_ack = None  # why an acknowledgement cannot be this host's (a seq never sent), or None
        self._downgrade = None  # why the robot's newest frame is v1 after v2 ones (a version change), or None
        self.robot_disarmed = None  # after confirm_disarm: True, False (still ARMED), None (no frame said)
        self.robot_holding = None  # after confirm_hold: True (HOLD seen), False, None (no frame said)
        self.disarm_tries = 0  # DISARMs confirm_disarm sent
        self.arm_attempted = False  # an ARM was sent (the end of a run confirms the DISARM)
        self.loop_delays = []  # s, loop delays measured before ARM (calibration)
        self._steps_seen = collections.deque(maxlen=16)  # s, the latest robot-time steps between accepted frames
        self._delay_since = None  # host time the loop's delay went beyond the limit
        self._stale_since = None  # host time the sensor age went beyond the limit
        self._stall_lag = 0.0  # s, the host's largest lag while a limit is exceeded
        self.loop_delay = None  # s, the newest loop delay measured
        self.max_loop_delay = None  # s, largest while armed
        self.max_command_latency = None  # s, largest one-way command latency while armed (v2, upper bound)
        self._latency_min = math.inf  # s, smallest command latency acknowledged (v2): a bound of the round trip
        self._clock_fault = None  # a clock problem to raise at the next safety check
        self._arm_fault = None  # an ARM problem to raise at the next safety check
        self._lockstep_stream = None  # wall time sensor frames began arriving with no SYNC (lockstep)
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
        self._written += 1
        version = self.version
        if msg_type == protocol.ARM and version >= protocol.V2:
            payload = (self.ARM_MODE,)
        if msg_type == protocol.TORQUE:  # the wheels' torques, through the robot's motor wiring
            payload = self.wiring.sent_torques(payload, self.command_limit)
        if self._first_write is None:
            self._first_write = self.clock()
        robot_time = self.robot_clock.time if self._arrival is not None else None  # a frame at host time 0.0 counts
        self._pending.append((seq, msg_type, self.clock(), robot_time))
        try:
            self.port.write(protocol.encode(msg_type, seq, payload, version))
        except (serial.SerialException, OSError) as err:
            self._set_fault(FAULT_LINK_LOST, time, f"link lost ({err})")
            return False
        if self.lockstep and msg_type in (protocol.TORQUE, protocol.HEARTBEAT, protocol.REFERENCE):
            self._steps += 1
        return True

    def _set_fault(self, code, time, text):
        if self.fault == NO_FAULT:
            self.fault, self.fault_time, self._fault_text = code, time, text
            self.fault_wall_time = self.clock()
        self.armed = False

    def set_limits(self, limits: LatencyLimits) -> None:
        """New latency limits (before calibration)."""
        self.limits = limits

    def set_fault(self, code: int, text: str, time=None):
        """Raise a fault from outside the driver (the run's log, say): zero torque
        and DISARM at the next command."""
        self._set_fault(code, time, text)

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
                    raise serial.SerialException(f"no SYNC from the robot in {LOCKSTEP_WAIT} s (is it running "
                                                 "robot-emulator --lockstep?)")
            total += len(data)
            for frame in self.decoder.feed(data):
                if self._robot_seq is not None:  # one sequence for all the robot's frames
                    self.dropped += (frame.seq - self._robot_seq - 1) % 65536
                self._robot_seq = frame.seq
                if frame.type == protocol.INFO:  # the robot's actuator (v2): judged at ARM
                    self.robot_info = protocol.RobotInfo.from_frame(frame)
                    continue
                if frame.type == protocol.SYNC:
                    if not self.lockstep:
                        raise serial.SerialException("the robot sent a lockstep SYNC frame: it runs in lockstep "
                                                     "(robot-emulator --lockstep); run with --lockstep, or start "
                                                     "it without")
                    self._synced += 1
                    self._lockstep_stream = None
                else:
                    if frame.type == protocol.SENSOR and not self.wiring.is_identity:  # as the wheels and body see it
                        fixed = self.wiring.fix_sensor_fields(frame.sensor, protocol.GYRO_LSB_PER_RADS)
                        frame = dataclasses.replace(frame, payload=fixed + frame.payload[len(fixed):])
                    frames.append(frame)
                    if self.lockstep and self._synced < self._steps:
                        self._check_streaming()
        return frames

    def _check_streaming(self):
        """Lockstep: sensor frames keep coming with no SYNC for LOCKSTEP_STREAMING s
        of wall time: the robot streams in real time."""
        wall = time.monotonic()
        if self._lockstep_stream is None:
            self._lockstep_stream = wall
        elif wall - self._lockstep_stream > LOCKSTEP_STREAMING:
            raise serial.SerialException(f"sensor frames but no lockstep SYNC for {LOCKSTEP_STREAMING} s: the robot "
                                         "runs in real time; run without --lockstep, or start robot-emulator "
                                         "--lockstep")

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
        if self._flags & protocol.FLAG_ARMED:
            raise ArmRefused("the robot reports ARMED before any ARM: it is not obeying this host")
        if self._downgrade or self.ack_problem():
            raise ArmRefused(self._downgrade or self.ack_problem())
        if self.peer_version != protocol.V2 and not self.allow_v1:
            raise ArmRefused(f"{V1_TEXT} (no v2 frame from it): {V1_LATENCY_TEXT}; arm it only "
                             "if you accept that (twabr run --allow-v1)")
        if self.actuator_problem():
            raise ArmRefused(self.actuator_problem())
        self.fault, self.fault_time, self.fault_wall_time, self._fault_text = NO_FAULT, None, None, "none"
        self._missed = 0
        self._crc_history.clear()
        self._robot_armed_seen = False
        self._delay_since = self._stale_since = None
        self._clock_fault = self._arm_fault = None
        self._arm_time = now
        self.arm_attempted = True
        self._arm_seq = self._seq
        self.armed = self._write(protocol.ARM)

    def actuator_problem(self) -> str | None:
        """Why the robot's actuator is not the robot file's (its v2 INFO; none: a torque robot), or None
        (v1: a robot that cannot say)."""
        if self.peer_version != protocol.V2:
            return None
        if self.robot_info is None:
            return protocol.unannounced_mismatch(self.actuator_type)
        return self.robot_info.mismatch(self.actuator_type)

    @property
    def leaves_robot_holding(self) -> bool:
        """The run ended on a fault of the link or of this computer, and the robot can hold: it is
        left holding its position (HOLD_ON_FAULTS), not disarmed."""
        return self.fault in HOLD_ON_FAULTS and bool(self._flags & protocol.FLAG_CAN_HOLD)

    def confirm_hold(self, watchdog: float = 0.1) -> bool | None:
        """Silent (no frame sent: the robot's watchdog must run out), read until a SENSOR frame
        says HOLD: True, False (a frame without it after ``watchdog`` + HOLD_CONFIRM_WAIT s), None
        (no frame: the link is gone). Sets ``robot_holding``."""
        self.armed = False
        self.robot_holding = None
        if not self.port.is_open or self.fault == FAULT_LINK_LOST or self.lockstep:
            return None  # lockstep: the robot's time stands still without the host's frames
        end = time.monotonic() + watchdog + HOLD_CONFIRM_WAIT
        while time.monotonic() < end:
            try:
                frames = self._receive()
            except (serial.SerialException, OSError):
                return self.robot_holding
            for frame in frames:
                if frame.type == protocol.SENSOR:
                    self.robot_holding = bool(frame.sensor[-1] & protocol.FLAG_HOLD)
                    if self.robot_holding:
                        return True
            time.sleep(0.005)
        return self.robot_holding

    def disarm(self):
        """Zero torque, then DISARM (nothing, when the robot is left holding: ``leaves_robot_holding``)."""
        if self.leaves_robot_holding:
            self.armed = False
            return
        self.armed = False
        self.sent = np.zeros(NUM_INPUTS)
        self._write(protocol.TORQUE, (0.0, 0.0))
        self._write(protocol.DISARM)

    def confirm_disarm(self, tries: int = DISARM_TRIES) -> bool | None:
        """Zero torque and DISARM, then read until a SENSOR frame sampled after the robot got it
        (v2: acknowledging it; v1: arriving more than two periods and the ARM round trip after it)
        says whether it disarmed; DISARM again while it still reports ARMED, ``tries`` DISARMs in
        all, each given ``DISARM_CONFIRM_WAIT`` s (lockstep: up to ``DISARM_CONFIRM_PERIODS``
        periods, each asked for by a HEARTBEAT). Returns and sets ``robot_disarmed``: True, False
        (still ARMED after every try: the run makes it a fault), None (no such frame: the link is gone)."""
        self.armed = False
        self.robot_disarmed = None
        if not self.port.is_open or self.fault == FAULT_LINK_LOST or self.leaves_robot_holding:
            return None
        for _ in range(tries):
            self.sent = np.zeros(NUM_INPUTS)
            self._write(protocol.TORQUE, (0.0, 0.0))
            seq, sent = self._seq, time.monotonic()
            if not self._write(protocol.DISARM):
                return self.robot_disarmed
            self.disarm_tries += 1
            settle = 2 * self.Ts + self._round_trip
            end = sent + (LOCKSTEP_WAIT if self.lockstep else DISARM_CONFIRM_WAIT)
            periods, answer = 0, None
            while answer is None and time.monotonic() < end:
                if self.lockstep:
                    if periods >= DISARM_CONFIRM_PERIODS or not self._write(protocol.HEARTBEAT):
                        break
                    periods += 1
                try:
                    frames = self._receive()
                except (serial.SerialException, OSError):
                    return self.robot_disarmed
                for frame in frames:
                    if frame.type != protocol.SENSOR:
                        continue
                    if frame.version >= protocol.V2:
                        ack = frame.ack_seq  # acknowledges the DISARM or a later frame of this host
                        after = ack is not None and (ack - seq) % 65536 < 32768 and \
                            (self._seq - 1 - ack) % 65536 < 32768
                    else:
                        after = periods > 2 if self.lockstep else time.monotonic() - sent > settle
                    if after:
                        answer = not frame.sensor[-1] & (protocol.FLAG_ARMED | protocol.FLAG_ONBOARD)
                if answer is None and not self.lockstep:
                    time.sleep(0.002)
            if answer is not None:
                self.robot_disarmed = answer
            if answer:
                break
        return self.robot_disarmed

    def calibrate(self, duration: float = 0.5):
        """With the robot held still (before arming): the gyro's pitch bias is its
        mean reading, and the tilt starts from the mean accelerometer reading."""
        readings = []
        self.loop_delays = []
        end = self.clock() + duration
        next_heartbeat = self.clock()
        while self.clock() < end:
            if self.lockstep:
                self._write(protocol.HEARTBEAT)  # one period; v2: the robot's acks measure the link before ARM
            try:
                frames = self._receive()
            except (serial.SerialException, OSError) as err:
                raise ConnectionError(f"robot link {self.url} failed during calibration: {err}") from None
            for frame in frames:
                accepted, _ = self._accept_sensor(frame)
                if accepted:
                    readings.append(frame.sensor)
                if self._flags & protocol.FLAG_ARMED:
                    raise ArmRefused("the robot reports ARMED before any ARM: it is not obeying this host")
            if self.robot_clock.run >= TIME_REJECT_RUN:  # a new time base (the robot restarted, say)
                self.robot_clock.restart()
            if not self.lockstep:
                if self.clock() >= next_heartbeat:  # right after the read, as a command would go out
                    self._write(protocol.HEARTBEAT)
                    next_heartbeat = max(next_heartbeat + self.Ts, self.clock())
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
        """Book-keeping of one valid sensor frame: protocol version, acknowledgements,
        the checked robot clock, the tilt filter. Returns (accepted, what is
        implausible about it or None); a frame whose time stamp is rejected is not
        used at all."""
        now = self.clock()
        self._note_version(frame)
        t_us, *_, flags = frame.sensor
        previous = self.robot_clock.time if self.robot_clock.stamp is not None else None
        dt = self.robot_clock.check(t_us, now)
        if dt is None:
            if self.robot_clock.run >= TIME_REJECT_RUN:
                self._clock_fault = (f"{self.robot_clock.run} sensor frames in a row with a bad time stamp, the last: "
                                     f"{self.robot_clock.last_rejection}")
            return False, None
        self.sensor_frames += 1
        self._arrival = now
        self.offset_fit.add(now, self.robot_clock.time)
        self.robot_clock.excess = max(0.0, now - self.robot_clock.time - self.offset_fit.offset(now))
        self._clock_fault = self._clock_fault or self.offset_fit.drift_fault()
        self._flags = flags
        if flags & protocol.FLAG_STEPS_LOST and self.steps_lost_time is None:
            self.steps_lost_time = self.robot_clock.time  # a stepper lost steps: reported, not a fault
        if previous is not None:
            self._steps_seen.append(dt)
        self._acknowledged(frame, now, previous)
        if self._arm_time is not None and flags & protocol.FLAG_ARMED and not self._robot_armed_seen:
            ack = frame.ack_seq
            if frame.version >= protocol.V2 and (ack is None or (ack - self._arm_seq) % 65536 >= 32768):
                if self.armed:  # armed, but not by this ARM: a fault at the next safety check
                    self._arm_fault = (f"the robot reports ARMED without acknowledging the ARM (ack_seq {ack}, "
                                       f"ARM seq {self._arm_seq})")
            else:
                # This frame was sampled after the robot got ARM, so at least at _arm_time.
                self._robot_armed_seen = True
                self._round_trip = max(0.0, self.robot_clock.time + self.offset_fit.offset(now) - self._arm_time)
        _, _, _, ax, _, az, _, gy, _, _ = frame.sensor
        omega_y = gy / protocol.GYRO_LSB_PER_RADS - self.gyro_bias
        self.filter.update(ax / protocol.ACCEL_LSB_PER_MS2, az / protocol.ACCEL_LSB_PER_MS2, omega_y, dt)
        implausible = self._implausible(frame, dt)
        self._counts = frame.sensor[1:3]
        return True, implausible

    def _note_version(self, frame):
        if frame.version >= protocol.V2:
            self.peer_version = protocol.V2
            self.version = self._initial_version
            if not self.armed:  # before ARM, a robot back on v2 may be armed again; while armed it stays a fault
                self._downgrade = None
        elif self.peer_version == protocol.V2:
            self._downgrade = self._downgrade or (
                f"the robot changed protocol version mid-session: v2 frames, then a v1 frame at robot time "
                f"{self.robot_clock.time:.3f} s (another firmware answering, or a reset into an old one): "
                "a version change, not a latency")
        elif self.peer_version is None and self._first_write is not None and self.version >= protocol.V2:
            self._v1_frames += 1
            if self._v1_frames >= VERSION_FALLBACK_FRAMES and \
                    self.clock() - self._first_write >= VERSION_FALLBACK_TIME:
                self.peer_version = self.version = protocol.V1  # a v1 robot drops v2 frames: speak v1

    def _acknowledged(self, frame, now, previous):
        """v2: the host frames this one acknowledges. The loop delay of each is the
        robot time of the first frame acknowledging it minus that of the frame the
        host had acted on when it sent it (at most one sensor period high). When
        frames were lost just before this one (it is more than 1.5 sensor periods
        after the previous one, ``previous``), the robot acted somewhere between the
        two: only the lower bound, from ``previous``, is judged. The command
        latency: this frame's sampling instant on the host clock minus the send."""
        ack = frame.ack_seq
        if ack is None or not self._ack_is_ours(ack):
            return
        robot_now = self.robot_clock.time
        period = float(np.median(self._steps_seen)) if self._steps_seen else math.inf
        exact = previous is None or robot_now - previous <= 1.5 * period
        while self._pending and (ack - self._pending[0][0]) % 65536 < 32768:
            seq, msg_type, sent, acted_on = self._pending.popleft()
            if acted_on is None:
                continue
            delay = robot_now - acted_on if exact else previous - acted_on
            latency = robot_now + self.offset_fit.offset(now) - sent
            if exact:
                self._latency_min = min(self._latency_min, max(latency, 0.0))
            if self.armed and msg_type == self.COMMAND:
                if exact:
                    self.max_command_latency = latency if self.max_command_latency is None else \
                        max(self.max_command_latency, latency)
                self._judge_delay(delay, exact)
            elif not self.armed and msg_type == protocol.HEARTBEAT and exact:
                self.loop_delay = delay
                if len(self.loop_delays) < 10000:
                    self.loop_delays.append(delay)

    def _ack_is_ours(self, ack) -> bool:
        """v2: whether ``ack`` is a seq this host sent. Until the robot first acknowledges one
        (a seq still pending), its acks may be a past session's: ignored (so no delay is measured;
        :func:`run.check_link_delay` refuses ARM, naming the seq). After that, an ack of a seq
        never sent (ahead of the newest sent, or older than the first) is a protocol fault."""
        last = (self._seq - 1) % 65536
        behind = (last - ack) % 65536
        ours = self._written > 0 and behind < min(self._written, 32768)
        if not self._ack_synced:
            if ours and any(seq == ack for seq, *_ in self._pending):
                self._ack_synced = True
                self._bad_ack = None
                return True
            if self._written > 0 and not ours:
                self._unsynced_ack = ack
            return False
        if not ours:
            self._bad_ack = self._bad_ack or (
                f"the robot acknowledged host frame seq {ack}, which this host never sent (newest sent: seq {last}, "
                f"{(ack - last) % 65536 if (ack - last) % 65536 < 32768 else -behind:+d} from it): its "
                "acknowledgements cannot measure the loop's delay")
        return ours

    def ack_problem(self) -> str | None:
        """Why the robot's acknowledgements cannot be trusted, or None (before ARM: for the refusal)."""
        if self._bad_ack:
            return self._bad_ack
        ack = self._unsynced_ack
        if not self._ack_synced and ack is not None:
            last = (self._seq - 1) % 65536
            return (f"the robot acknowledges host frame seq {ack}, which this host never sent (newest sent: seq "
                    f"{last}): its acknowledgements cannot measure the loop's delay")
        return None

    def _judge_delay(self, delay, exact=True):
        """One loop delay (``exact``: an upper bound; else a lower bound, judged only when beyond the limit)."""
        limit = self.limits.max_command_latency
        if exact or (limit is not None and delay > limit):
            self.loop_delay = delay
            self.max_loop_delay = delay if self.max_loop_delay is None else max(self.max_loop_delay, delay)

    def _unacknowledged_delay(self) -> float:
        """v2: a lower bound of the loop delay of the oldest command the robot has
        not acknowledged (it acts on frames in order, so not before its newest frame)."""
        for seq, msg_type, sent, acted_on in self._pending:
            if msg_type == self.COMMAND and acted_on is not None:
                return self.robot_clock.time - acted_on
        return 0.0

    def link_delay(self) -> float | None:
        """The loop delay measured before ARM (median of the acknowledged HEARTBEATs), or None."""
        return float(np.median(self.loop_delays)) if self.loop_delays else None

    @property
    def _robot_time(self) -> float:
        return self.robot_clock.time

    def _sampled(self) -> float:
        """When the newest frame was sampled, on the host clock (at the earliest the
        round trip allows: ages are upper bounds). The round trip: the one measured at
        ARM, or (v2) the smallest command latency acknowledged, if smaller (one ARM
        acknowledged late, in a stall, would make every later age look old)."""
        return self.robot_clock.time + self.offset_fit.offset(self._arrival) - min(self._round_trip, self._latency_min)

    def sensor_age(self, now: float) -> float:
        """s since the newest frame was sampled (host clock), inf before any frame."""
        return math.inf if self._arrival is None else max(now - self._sampled(), now - self._arrival)

    def _implausible(self, frame, dt):
        _, enc_r, enc_l, *_ = frame.sensor
        gy = frame.sensor[7]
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
        sensors = 0
        newest = None
        for frame in frames:
            accepted, why = self._accept_sensor(frame)
            implausible = why or implausible
            if accepted:
                sensors += 1
                newest = frame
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
            sensed[THETA_DOT] = newest.sensor[7] / protocol.GYRO_LSB_PER_RADS - self.gyro_bias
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
        limits = self.limits
        since = math.inf if self._arrival is None else now - self._arrival
        flags = self._flags
        delay = self._command_delay(now, lag)
        if since > link.sensor_timeout:
            self._set_fault(FAULT_SENSOR_TIMEOUT, t, f"no valid sensor frame for {since:.3f} s "
                            f"(limit {link.sensor_timeout} s)")
        elif lag > link.max_lag:  # before the clock: a stall of this computer looks like a slow robot clock
            self._set_fault(FAULT_OVERRUN, t, f"this computer could not keep up: the control loop fell {lag:.3f} s "
                            f"behind real time (limit {link.max_lag} s)")
        elif self._clock_fault:
            self._set_fault(FAULT_CLOCK, t, self._clock_fault)
        elif self._arm_fault:
            self._set_fault(FAULT_ARM, t, self._arm_fault)
        elif self._bad_ack or self._downgrade:
            self._set_fault(FAULT_PROTOCOL, t, self._bad_ack or self._downgrade)
        elif self.ARM_MODE == protocol.MODE_HOST and self._robot_armed_seen and flags & protocol.FLAG_ONBOARD:
            self._set_fault(FAULT_ARM, t, "the robot reports ARMED and ONBOARD after a host-mode ARM: it runs its "
                            "own controller and ignores TORQUE")
        elif not self._robot_armed_seen and now - self._arm_time > limits.arm_ack_timeout:
            self._set_fault(FAULT_ARM, t, f"the robot did not acknowledge ARM (no ARMED flag) within "
                            f"{limits.arm_ack_timeout:.3f} s (limit from {limits.source})")
        elif self._held("_stale_since", self._arrival - self._sampled(), self._age_limit(), now, lag):
            self._set_fault(FAULT_STALE, t, f"the newest sensor frame was {self._arrival - self._sampled():.3f} s "
                            f"old when it arrived (limit {self._age_limit():.3g} s{self._held_for('_stale_since', now)})"
                            f": link latency or a flood{self._stall_text()} (limit from {limits.source})")
        elif delay is not None:
            self._set_fault(FAULT_LATENCY, t, delay)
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

    def _age_limit(self) -> float:
        """The sensor age judged: ``limits.max_sensor_age``; with a v2 robot whose
        acknowledgements measure the loop's delay (which holds the sensor age, on the
        robot's clock, without the round-trip bound an age on the host clock needs),
        only ``limits.hard_limit``."""
        limits = self.limits
        if self.peer_version == protocol.V2 and limits.max_command_latency is not None \
                and limits.hard_limit is not None:
            return max(limits.hard_limit, limits.max_sensor_age)
        return limits.max_sensor_age

    def _command_delay(self, now, lag) -> str | None:
        """Why the loop's delay has been beyond ``limits.max_command_latency`` for
        ``limits.hold`` s, or None. v2: the newest delay acknowledged, or the time the
        robot has gone on without acknowledging a command; v1: the sensor age at the
        send (with the ARM round trip)."""
        limit = self.limits.max_command_latency
        if limit is None or not self._robot_armed_seen:
            return None
        if self.peer_version == protocol.V2:
            pending = self._unacknowledged_delay()
            delay = max(self.loop_delay or 0.0, pending)
            how = "not acknowledged" if pending > (self.loop_delay or 0.0) else "acknowledged"
        else:
            delay = now - self._sampled() + self.link.read_lead + self.link.send_lag
            self._judge_delay(delay)
            how = "sensor age at the send, with the ARM round trip"
        if not self._held("_delay_since", delay, limit, now, lag):
            return None
        return (f"the loop's delay (sensor sampled to command applied; {how}) was {1e3 * delay:.1f} ms, beyond the "
                f"{1e3 * limit:.1f} ms the run accepts{self._held_for('_delay_since', now)}{self._stall_text()} "
                f"(limit from {self.limits.source})")

    def _held(self, since, value, limit, now, lag) -> bool:
        """Whether ``value`` has been beyond ``limit`` for ``limits.hold`` s (its start in
        attribute ``since``), or is beyond ``limits.hard_limit`` now; the host's largest
        lag meanwhile is kept for the message."""
        if not value > limit:
            setattr(self, since, None)
            return False
        if getattr(self, since) is None:
            setattr(self, since, now)
            self._stall_lag = 0.0
        self._stall_lag = max(self._stall_lag, lag)
        hard = self.limits.hard_limit
        return now - getattr(self, since) >= self.limits.hold - 1e-9 or (hard is not None and value > hard)

    def _held_for(self, since, now) -> str:
        held = now - getattr(self, since)
        return f", for {1e3 * held:.0f} ms" if held > 0 else ""

    def _stall_text(self) -> str:
        if self._stall_lag > self.Ts / 2:
            return (f"; meanwhile the host loop fell up to {1e3 * self._stall_lag:.0f} ms behind real time: this "
                    "computer stalled")
        return ""

    def SendCommand(self, context):
        u = np.asarray(self._torque_port.Eval(context), dtype=float)
        now = context.get_time()
        if self.armed and not np.all(np.isfinite(u)):
            self._set_fault(FAULT_BAD_COMMAND, now, "non-finite torque command")
        if self.armed:
            limit = self.command_limit
            self.sent = np.clip(u, -limit, limit)
            if not self._write(protocol.TORQUE, tuple(self.sent), now):
                self.sent = np.zeros(NUM_INPUTS)
        elif not self.port.is_open or self.fault == FAULT_LINK_LOST:
            self.sent = np.zeros(NUM_INPUTS)
        elif self.leaves_robot_holding:
            self.sent = np.zeros(NUM_INPUTS)  # silent: the robot's watchdog hands it to its own controller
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
            "protocol_version": self.peer_version or self.version,
            "max_loop_delay_s": self.max_loop_delay, "max_command_latency_s": self.max_command_latency,
            "link_delay_before_arm_s": self.link_delay(),
            "time_stamps_backwards": self.robot_clock.backwards, "time_stamps_jumped": self.robot_clock.jumps,
            "robot_clock_drift": self.offset_fit.slope,
            "robot_actuator": None if self.robot_info is None else dataclasses.asdict(self.robot_info),
            "robot_disarmed": self.robot_disarmed, "disarm_tries": self.disarm_tries,
            "robot_holding": self.robot_holding if self.leaves_robot_holding else None,
            "left_holding": bool(self.arm_attempted and self.leaves_robot_holding),
            "limits": {"max_sensor_age_s": self.limits.max_sensor_age,
                       "max_command_latency_s": self.limits.max_command_latency,
                       "arm_ack_timeout_s": self.limits.arm_ack_timeout, "source": self.limits.source},
        }
