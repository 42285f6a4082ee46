"""HardwareDriver safety rules pinned by the driver's surviving mutants (issue 24), in
virtual time: each test asserts what docs/protocol.md (Host) and the driver's docstrings
state, with the numbers worked out by hand, never the code's own earlier output.
"""

from twabr_drake.hardware.driver import LatencyLimits
from twabr_drake.model.settings import LinkSettings


def test_latency_limits_from_the_link_settings_alone():
    """Without a design (the driver alone, docs/protocol.md): sensor_timeout for the age,
    at once (no hold, no hard limit), no loop-delay limit, ARM acknowledged within
    sensor_timeout."""
    link = LinkSettings(sensor_timeout=0.37)
    limits = LatencyLimits.from_link(link)
    assert limits == LatencyLimits(max_sensor_age=0.37, max_command_latency=None, arm_ack_timeout=0.37,
                                   source="link settings", hold=0.0, hard_limit=None)


# ---------------------------------------------------------------- a lockstep robot, in process

import math  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import serial  # noqa: E402

from twabr_drake.hardware import driver as driver_module  # noqa: E402
from twabr_drake.hardware import protocol  # noqa: E402
from twabr_drake.hardware.driver import (FAULT_LINK_LOST, FAULT_LOG, NO_FAULT, ArmRefused,  # noqa: E402
                                         HardwareDriver)

# docs/protocol.md, the SENSOR payload: accelerometer 8192 LSB/g, gyro 32.8 LSB/(deg/s)
STANDARD_G = 9.80665  # m/s^2 per g
ACCEL_LSB_PER_MS2 = 8192 / STANDARD_G
GYRO_LSB_PER_RADS = 32.8 * 180 / math.pi
ADVANCING = (protocol.TORQUE, protocol.HEARTBEAT, protocol.REFERENCE)  # host frames that advance a lockstep robot


def host_frames(data: bytes) -> list:
    return protocol.FrameDecoder(accept=protocol.MESSAGE_TYPES).feed(data)


class LockstepRobot:
    """A robot behind a driver's loop:// port, in lockstep (docs/protocol.md, Lockstep test
    mode): each TORQUE, HEARTBEAT or REFERENCE the host writes advances it one period, and
    it answers with that period's SENSOR frame (``reading(k)``: the raw acc[3], gyro[3],
    flags of period k, or None for no frame) and then one SYNC. The host's own bytes are
    recorded in ``host``, not echoed."""

    def __init__(self, driver, reading, sync=True, version=protocol.V1, stamp=None):
        self.driver, self.reading, self.sync, self.version = driver, reading, sync, version
        self.stamp = stamp or (lambda k: int(round(k * self.Ts * 1e6)))  # t_us of period k
        self.port = driver.port
        self._write = self.port.write
        self.port.write = self.write
        self.host = []
        self.k = 0
        self.seq = 0
        self.Ts = driver.Ts
        self.acked = 0

    def ack(self, frame):
        """The ack_seq of period k's frame (v2): the host frame that advanced it."""
        self.acked = frame.seq
        return frame.seq

    def write(self, data):
        frames = host_frames(data)
        self.host += frames
        for frame in frames:
            if frame.type in ADVANCING:
                self.k += 1
                t_us = self.stamp(self.k)
                answer = self.reading(self.k)
                if answer is not None:
                    acc, gyro, flags = answer
                    self.seq += 1
                    payload = (t_us, 0, 0, *acc, *gyro, flags)
                    if self.version >= protocol.V2:  # acknowledges the frame it acted on: this one
                        payload = (*payload[:-1], flags | protocol.FLAG_ACK_VALID, self.ack(frame))
                    self._write(protocol.encode(protocol.SENSOR, self.seq, payload, self.version))
                if self.sync:
                    self.seq += 1
                    self._write(protocol.encode(protocol.SYNC, self.seq, (t_us,)))
        return len(data)

    def types(self):
        return [f.type for f in self.host]


def raw_acc(theta, a_y=0.0):
    """The accelerometer at rest tilted by theta (sensing: theta = atan2(-a_x, a_z))."""
    return [int(round(v * ACCEL_LSB_PER_MS2)) for v in (-STANDARD_G * math.sin(theta), a_y, STANDARD_G * math.cos(theta))]


@pytest.fixture
def lockstep(params):
    driver = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1)
    yield driver
    driver.port.close()


def test_calibration_in_lockstep_is_the_mean_of_its_readings(lockstep):
    """0.5 s at rest, one HEARTBEAT per period (each advances the lockstep robot one
    period): the gyro bias is the mean pitch-rate reading (gyro_y), the tilt
    atan2(-mean a_x, mean a_z), from every reading; computed here from the raw values."""
    tilts = (0.05, 0.15, 0.35)
    gyro_y = (100, 250, -50, 700)

    def reading(k):
        return raw_acc(tilts[k % 3], a_y=3.0), (900, gyro_y[k % 4], -900), 0

    robot = LockstepRobot(lockstep, reading)
    periods = int(round(0.5 / lockstep.Ts))  # 50: 0.5 s at rest by default (docs/protocol.md)
    assert lockstep.calibrate() == periods
    assert robot.types() == [protocol.HEARTBEAT] * periods
    samples = [reading(k) for k in range(1, periods + 1)]
    bias = np.mean([g[1] for _, g, _ in samples]) / GYRO_LSB_PER_RADS
    assert lockstep.gyro_bias == pytest.approx(bias, rel=1e-12)
    tilt = math.atan2(-np.mean([a[0] for a, _, _ in samples]), np.mean([a[2] for a, _, _ in samples]))
    assert lockstep.filter.theta == pytest.approx(tilt, rel=1e-12)


def test_calibration_without_frames_or_with_an_armed_robot_is_refused(lockstep, params):
    LockstepRobot(lockstep, lambda k: None)  # SYNCs but no sensor frame
    with pytest.raises(ConnectionError, match="no valid sensor frame from loop:// in 0.2 s"):
        lockstep.calibrate(0.2)
    armed = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1)
    try:
        LockstepRobot(armed, lambda k: (raw_acc(0.0), (0, 0, 0), protocol.FLAG_ARMED))
        with pytest.raises(ArmRefused, match="reports ARMED before any ARM"):
            armed.calibrate(0.2)
    finally:
        armed.port.close()


def test_calibration_in_real_time_sends_a_heartbeat_each_period(params, monkeypatch):
    """Not lockstep: the host clock (here virtual: each 2 ms sleep of the loop advances it
    2 ms) decides; one HEARTBEAT per period Ts, the first right away."""
    now = [0.0]
    driver = HardwareDriver("loop://", params, clock=lambda: now[0], version=protocol.V1)
    monkeypatch.setattr(driver_module.time, "sleep", lambda s: now.__setitem__(0, now[0] + s))
    sent, times = [], []
    real_write = driver.port.write

    def write(data):
        sent.extend(host_frames(data))
        times.append(now[0])
        if not hasattr(write, "fed"):  # the robot's frames: 1 per 10 ms, all buffered at once for simplicity
            write.fed = True
            real_write(protocol.encode(protocol.SENSOR, 1, (0, 0, 0, *raw_acc(0.1), 0, 330, 0, 0)))
        return len(data)

    driver.port.write = write
    try:
        assert driver.calibrate(0.5) == 1
        assert [f.type for f in sent] == [protocol.HEARTBEAT] * int(round(0.5 / driver.Ts))
        assert [f.seq for f in sent] == list(range(len(sent)))
        # the first at once, then one per period (to the 2 ms of the loop's poll)
        assert times[0] == 0.0
        assert np.all(np.abs(np.array(times) - driver.Ts * np.arange(len(times))) < 0.002 + 1e-9)
        assert driver.gyro_bias == pytest.approx(330 / GYRO_LSB_PER_RADS, rel=1e-12)
        assert driver.filter.theta == pytest.approx(0.1, abs=2e-4)  # accelerometer resolution
    finally:
        driver.port.close()


def test_disarm_sends_zero_torque_then_disarm(lockstep):
    robot = LockstepRobot(lockstep, lambda k: (raw_acc(0.0), (0, 0, 0), protocol.FLAG_ARMED if k > 1 else 0))
    lockstep.sent = np.array([0.3, -0.2])
    lockstep.armed = True
    lockstep.disarm()
    assert lockstep.armed is False and lockstep.sent.tolist() == [0.0, 0.0]
    assert robot.types() == [protocol.TORQUE, protocol.DISARM]
    assert robot.host[0].payload == (0.0, 0.0) and robot.host[1].payload == ()
    assert [f.seq for f in robot.host] == [0, 1]


def test_close_disarms_first_and_closes_the_link(lockstep):
    robot = LockstepRobot(lockstep, lambda k: None)
    lockstep.close()
    assert robot.types() == [protocol.TORQUE, protocol.DISARM] and robot.host[0].payload == (0.0, 0.0)
    assert not lockstep.port.is_open
    lockstep.close()  # closed already: nothing more is written, no error
    assert len(robot.host) == 2


def test_close_over_tcp_sends_disarm_and_ends_the_stream(params):
    """socket://: the DISARM reaches the robot before the host's end of stream (the
    driver half-closes, drains and closes, so no reset destroys the DISARM in flight)."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    received = bytearray()

    def robot():
        conn, _ = server.accept()
        conn.sendall(b"\x00" * 100)  # unread input at the host when it closes
        conn.settimeout(10)
        while chunk := conn.recv(4096):
            received.extend(chunk)
        conn.close()

    thread = threading.Thread(target=robot)
    thread.start()
    driver = HardwareDriver(f"socket://127.0.0.1:{server.getsockname()[1]}", params, version=protocol.V1)
    driver.close()
    thread.join(10)
    server.close()
    assert not thread.is_alive()  # the robot saw the end of the stream
    assert [f.type for f in host_frames(bytes(received))] == [protocol.TORQUE, protocol.DISARM]
    assert not driver.port.is_open


def test_a_fault_raised_from_outside_zeroes_the_torque_and_disarms(lockstep):
    """set_fault (the run's log, say): disarmed at once, the first fault kept, its time
    and text; the next command period sends TORQUE(0, 0) and DISARM."""
    robot = LockstepRobot(lockstep, lambda k: (raw_acc(0.0), (0, 0, 0), 0))
    lockstep.armed = True
    lockstep.sent = np.array([0.1, 0.1])
    lockstep.set_fault(FAULT_LOG, "the log could not be written", time=1.25)
    assert not lockstep.armed
    assert lockstep.fault == FAULT_LOG and lockstep.fault_time == 1.25
    assert lockstep.fault_message() == "the log could not be written"
    assert lockstep.fault_wall_time == lockstep.clock()
    lockstep.set_fault(FAULT_LINK_LOST, "a second one")
    assert lockstep.fault == FAULT_LOG and lockstep.fault_message() == "the log could not be written"
    assert lockstep.fault_time == 1.25
    robot.host.clear()
    context = lockstep.CreateDefaultContext()
    lockstep.get_input_port(0).FixValue(context, [0.2, 0.2])
    lockstep.SendCommand(context)
    assert robot.types() == [protocol.TORQUE, protocol.DISARM] and robot.host[0].payload == (0.0, 0.0)
    assert lockstep.sent.tolist() == [0.0, 0.0]


def test_set_limits_replaces_the_limits(lockstep):
    limits = driver_module.LatencyLimits(0.05, 0.02, 0.07, "a test", hold=0.3, hard_limit=0.09)
    lockstep.set_limits(limits)
    assert lockstep.limits is limits
    assert lockstep.timing_report()["limits"] == {"max_sensor_age_s": 0.05, "max_command_latency_s": 0.02,
                                                  "arm_ack_timeout_s": 0.07, "source": "a test"}


def test_lockstep_robot_without_sync_or_streaming_ends_the_run(lockstep, params, monkeypatch):
    """--lockstep: a robot that sends nothing for LOCKSTEP_WAIT s (here 0.05 s), or streams
    sensor frames with no SYNC for LOCKSTEP_STREAMING s of wall time (here a wall clock
    the test sets), is a lost link."""
    monkeypatch.setattr(driver_module, "LOCKSTEP_WAIT", 0.05)
    LockstepRobot(lockstep, lambda k: None, sync=False)
    lockstep._write(protocol.HEARTBEAT)
    with pytest.raises(serial.SerialException, match="no SYNC from the robot in 0.05 s"):
        lockstep._receive()
    assert lockstep.port.timeout == 0  # back to non-blocking reads

    streaming = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1)
    wall = [100.0]
    monkeypatch.setattr(driver_module.time, "monotonic", lambda: wall[0])
    reads = []

    def read(size=1):  # a robot streaming in real time: a frame every 0.5 s of wall time, no SYNC
        wall[0] += 0.5
        reads.append(size)
        return protocol.encode(protocol.SENSOR, len(reads), (5000 * len(reads), 0, 0, *raw_acc(0.0), 0, 0, 0, 0))

    streaming.port.read = read
    try:
        streaming._write(protocol.HEARTBEAT)
        with pytest.raises(serial.SerialException) as err:
            streaming._receive()
        assert str(err.value) == ("sensor frames but no lockstep SYNC for 2.0 s: the robot runs in real time; run "
                                  "without --lockstep, or start robot-emulator --lockstep")
        # the first frame starts the wall clock; 2.0 s after it is not yet too long, 2.5 s is
        assert len(reads) == 6
    finally:
        del streaming.port.read
        streaming.port.close()


def test_a_sync_frame_without_lockstep_is_a_lost_link(params):
    """Without --lockstep, a SYNC frame (a lockstep robot) ends the run at once."""
    driver = HardwareDriver("loop://", params, clock=lambda: 0.0, version=protocol.V1)
    try:
        driver.port.write(protocol.encode(protocol.SYNC, 1, (10000,)))
        with pytest.raises(serial.SerialException, match="lockstep SYNC frame"):
            driver._receive()
    finally:
        driver.port.close()


def test_a_limit_held_and_the_stall_in_the_message(lockstep):
    """A value beyond its limit is a fault once it has been beyond it for ``hold`` s (or at
    once beyond ``hard_limit``); the message says for how long, and names a host stall
    when the loop meanwhile lagged more than half a period (docs/protocol.md)."""
    Ts = lockstep.Ts
    lockstep.set_limits(driver_module.LatencyLimits(0.03, hold=0.05, hard_limit=0.2))
    held = [lockstep._held("_stale_since", 0.031, 0.03, 1.0 + k * Ts, 0.0) for k in range(6)]
    assert held == [False] * 5 + [True]  # from 1.00 s, held at 1.05 s
    assert lockstep._held_for("_stale_since", 1.05) == ", for 50 ms"
    assert lockstep._held_for("_stale_since", 1.0) == ""
    assert lockstep._stall_text() == ""
    assert not lockstep._held("_stale_since", 0.03, 0.03, 1.06, 0.0)  # at the limit: not beyond it
    assert lockstep._stale_since is None
    assert lockstep._held("_stale_since", 0.2001, 0.03, 2.0, 0.0)  # beyond the hard limit: at once
    lockstep._held("_delay_since", 0.05, 0.03, 3.0, Ts / 2)  # a new excursion: the lag meanwhile from 0
    assert lockstep._stall_text() == ""  # half a period behind is no stall
    lockstep._held("_delay_since", 0.05, 0.03, 3.01, 0.0123)
    lockstep._held("_delay_since", 0.05, 0.03, 3.02, 0.002)
    assert lockstep._stall_text() == ("; meanwhile the host loop fell up to 12 ms behind real time: this computer "
                                      "stalled")
    lockstep._held("_delay_since", 0.01, 0.03, 3.03, 0.0)
    lockstep._held("_delay_since", 0.05, 0.03, 3.04, 0.0)
    assert lockstep._stall_text() == ""


def test_the_timing_report_of_a_v2_link_before_arm(params):
    """A v2 robot in lockstep acknowledging each HEARTBEAT at its next frame: the loop's
    delay before ARM is one period (the frame the host acted on when it sent period k's
    HEARTBEAT is period k-1's); no command latency or loop delay while armed yet;
    version 2; an oversized run counts as malformed."""
    driver = HardwareDriver("loop://", params, lockstep=True)
    try:
        assert driver.timing_report()["protocol_version"] == protocol.V2  # what the host speaks first
        assert driver.timing_report()["frames_per_tick_mean"] == 0.0  # no tick yet
        robot = LockstepRobot(driver, lambda k: (raw_acc(0.0), (0, 0, 0), 0), version=protocol.V2)
        driver.calibrate(0.2)
        robot._write(b"\x01" * 70 + b"\x00")  # longer than any frame: dropped as malformed
        driver._receive()
        report = driver.timing_report()
        assert report["link_delay_before_arm_s"] == pytest.approx(driver.Ts, abs=1e-9)
        assert report["protocol_version"] == protocol.V2
        assert report["max_loop_delay_s"] is None and report["max_command_latency_s"] is None
        assert report["malformed"] == 1 and report["round_trip_s"] == 0.0
        assert report["time_stamps_backwards"] == 0 and report["time_stamps_jumped"] == 0
    finally:
        driver.port.close()


def test_a_v1_host_reports_version_1(lockstep):
    report = lockstep.timing_report()
    assert report["protocol_version"] == protocol.V1
    assert report["link_delay_before_arm_s"] is None  # nothing measured before ARM
    assert {"time_stamps_backwards", "time_stamps_jumped", "robot_clock_drift"} <= set(report)  # docs/protocol.md


def test_calibration_rides_through_a_robot_restart(lockstep):
    """Before ARM, 3 rejected time stamps in a row (the robot restarted: its clock from 0
    again after period 20) make the next stamp a new time base (docs/protocol.md): of 50
    periods, the 3 frames after the restart are dropped and the other 47 used."""
    restart = 20
    Ts_us = int(round(lockstep.Ts * 1e6))
    LockstepRobot(lockstep, lambda k: (raw_acc(0.0), (0, 0, 0), 0),
                  stamp=lambda k: k * Ts_us if k <= restart else (k - restart) * Ts_us)
    assert lockstep.calibrate(0.5) == 50 - 3
    assert lockstep.robot_clock.backwards == 3 and driver_module.TIME_REJECT_RUN == 3


def test_a_link_failing_during_calibration_says_so(lockstep, monkeypatch):
    def broken(size=1):
        raise serial.SerialException("device reports readiness to read but returned no data")

    monkeypatch.setattr(lockstep.port, "read", broken)
    with pytest.raises(ConnectionError) as err:
        lockstep.calibrate(0.5)
    assert str(err.value) == ("robot link loop:// failed during calibration: device reports readiness to read but "
                              "returned no data")


def test_close_over_tcp_skips_pyserials_reconnect_pause(params, monkeypatch):
    """The driver ends a TCP link itself (half-close, drain, close): pyserial's own close
    would sleep 0.3 s "for quick reconnects" and reset a link with unread input."""
    import socket
    import threading

    from serial.urlhandler import protocol_socket

    server = socket.create_server(("127.0.0.1", 0))
    received = bytearray()

    def robot():
        conn, _ = server.accept()
        conn.sendall(b"\x00" * 100)
        conn.settimeout(10)
        while chunk := conn.recv(4096):
            received.extend(chunk)
        conn.close()

    thread = threading.Thread(target=robot)
    thread.start()
    driver = HardwareDriver(f"socket://127.0.0.1:{server.getsockname()[1]}", params, version=protocol.V1)
    pauses = []
    monkeypatch.setattr(protocol_socket.time, "sleep", pauses.append)
    driver.close()
    thread.join(10)
    server.close()
    assert pauses == [] and not driver.port.is_open and driver.port._socket is None
    assert [f.type for f in host_frames(bytes(received))] == [protocol.TORQUE, protocol.DISARM]


# ---------------------------------------------------------------- v2: the loop's delay from ack_seq, armed

from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import ConstantVectorSource  # noqa: E402

from twabr_drake.hardware.driver import FAULT_LATENCY, LatencyLimits  # noqa: E402


class ArmedRobot(LockstepRobot):
    """A v2 lockstep robot that obeys ARM and DISARM (ARMED flag) and acknowledges the host
    frame that advanced each period, except in the periods ``frozen`` (it repeats its last
    ack_seq) and sends no frame in the periods ``dropped``."""

    def __init__(self, driver, frozen=(), dropped=()):
        self.armed = False
        self.frozen, self.dropped = set(frozen), set(dropped)
        super().__init__(driver, self.answer, version=protocol.V2)

    def answer(self, k):
        if k in self.dropped:
            return None
        return raw_acc(0.0), (0, 0, 0), protocol.FLAG_ARMED if self.armed else 0

    def write(self, data):
        for frame in host_frames(data):
            self.armed = {protocol.ARM: True, protocol.DISARM: False}.get(frame.type, self.armed)
        return super().write(data)

    def ack(self, frame):
        return self.acked if self.k in self.frozen else super().ack(frame)


def armed_v2_run(params, limits, periods, **robot):
    """Calibrate (10 periods), ARM (the robot is then at period 10), run ``periods``."""
    driver = HardwareDriver("loop://", params, lockstep=True, limits=limits)
    robot = ArmedRobot(driver, **robot)
    builder = DiagramBuilder()
    system = builder.AddSystem(driver)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(source.get_output_port(), system.get_input_port(0))
    sim = Simulator(builder.Build())
    driver.calibrate(10 * driver.Ts)
    driver.arm()
    assert robot.k == 10
    faults = []
    for k in range(periods):
        sim.AdvanceTo((k + 1) * driver.Ts)
        faults.append(driver.fault)
    driver.port.close()
    return driver, faults


def test_the_loop_delay_in_lockstep_is_one_period(params):
    """The robot acts on period k's TORQUE at period k + 1, whose frame acknowledges it: the
    loop's delay is one period, before ARM (HEARTBEATs) and armed (TORQUEs); within a limit
    of 15 ms nothing is at fault."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.1, 0.015, 0.1, "a test"), 20)
    assert faults == [0] * 20 and driver.armed
    assert driver.link_delay() == pytest.approx(driver.Ts, abs=1e-9)
    assert driver.loop_delay == pytest.approx(driver.Ts, abs=1e-9)
    assert driver.max_loop_delay == pytest.approx(driver.Ts, abs=1e-9)
    report = driver.timing_report()
    assert report["max_loop_delay_s"] == driver.max_loop_delay and report["protocol_version"] == protocol.V2


def test_a_robot_that_stops_acknowledging_is_a_latency_fault(params):
    """From period 14 on the robot repeats period 13's ack_seq: the TORQUE sent after frame
    13 has gone unacknowledged for 2 periods (20 ms > 15 ms) at frame 15, a fault at once
    (hold 0), saying it is not acknowledged."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.1, 0.015, 0.1, "a test"), 8, frozen=range(14, 30))
    assert faults[:4] == [0] * 4 and faults[4] == FAULT_LATENCY  # the read after period 15
    assert driver.fault_message() == ("the loop's delay (sensor sampled to command applied; not acknowledged) was "
                                      "20.0 ms, beyond the 15.0 ms the run accepts (limit from a test)")


def test_after_lost_frames_only_the_lower_bound_of_the_delay_is_judged(params):
    """Periods 14 to 17 repeat period 13's ack; frames 18 and 19 are lost; frame 20
    acknowledges everything. The robot acted somewhere between frame 17 and frame 20, so
    the delays known are lower bounds, 17 - 13 = 4 periods for the oldest command, then 3,
    2, 1: those beyond the 15 ms limit are judged (40 ms the largest, 20 ms the last);
    afterwards exact one-period delays again, the largest still 40 ms (hold 1 s: no fault)."""
    limits = LatencyLimits(0.1, 0.015, 0.1, "a test", hold=1.0)
    at_20, faults = armed_v2_run(params, limits, 10, frozen=range(14, 18), dropped=(18, 19))
    assert faults == [0] * 10  # the last read: frame 20's
    assert at_20.max_loop_delay == pytest.approx(4 * at_20.Ts, abs=1e-9)
    assert at_20.loop_delay == pytest.approx(2 * at_20.Ts, abs=1e-9)
    at_22, faults = armed_v2_run(params, limits, 12, frozen=range(14, 18), dropped=(18, 19))
    assert faults == [0] * 12
    assert at_22.max_loop_delay == pytest.approx(4 * at_22.Ts, abs=1e-9)
    assert at_22.loop_delay == pytest.approx(at_22.Ts, abs=1e-9)


def test_the_sensor_age_limit_with_a_v2_robot(lockstep):
    """With a v2 robot and a loop-delay limit the sensor age is judged only against the
    hard limit (or the age limit, if larger); otherwise against max_sensor_age."""
    lockstep.set_limits(LatencyLimits(0.02, 0.03, 0.1, hard_limit=0.1))
    assert lockstep._age_limit() == 0.02  # no peer yet
    lockstep.peer_version = protocol.V1
    assert lockstep._age_limit() == 0.02
    lockstep.peer_version = protocol.V2
    assert lockstep._age_limit() == 0.1
    lockstep.set_limits(LatencyLimits(0.2, 0.03, 0.1, hard_limit=0.1))
    assert lockstep._age_limit() == 0.2
    lockstep.set_limits(LatencyLimits(0.02, None, 0.1, hard_limit=0.1))
    assert lockstep._age_limit() == 0.02
    lockstep.set_limits(LatencyLimits(0.02, 0.03, 0.1, hard_limit=None))
    assert lockstep._age_limit() == 0.02


# ---------------------------------------------------------------- each fault: its time and its message

import re  # noqa: E402

from test_driver import Rig  # noqa: E402

from twabr_drake.hardware.driver import (FAULT, FAULT_ARM, FAULT_CRC_BURST, FAULT_IMPLAUSIBLE,  # noqa: E402
                                         FAULT_OVERRUN, FAULT_STALE)


def _overrun(rig):
    rig.lateness = 0.15
    return rig.frame()


def _crc(rig):
    raw = bytearray(protocol.cobs_decode(rig.frame()[:-1]))
    raw[10] ^= 0x55  # payload changed, CRC not
    return rig.frame() + protocol.cobs_encode(bytes(raw)) + b"\x00"


def _stale(rig):
    rig.stale_us = getattr(rig, "stale_us", rig.t_us) + 1000  # robot time advances 1 ms per 10 ms
    return rig.frame(t_us=rig.stale_us)


FAULTS = {
    "overrun": (_overrun, FAULT_OVERRUN, "this computer could not keep up: the control loop fell 0.150 s behind real "
                                         "time (limit 0.1 s)"),
    "crc burst": (_crc, FAULT_CRC_BURST, "CRC error burst (6 or more in 10 samples)"),
    "implausible": (lambda rig: rig.frame(raw_gyro=32767), FAULT_IMPLAUSIBLE,
                    "implausible sensor value: pitch rate reading 32767 at the end of the gyro's range (+-1000 deg/s)"),
    "stale": (_stale, FAULT_STALE, None),
    "fell": (lambda rig: rig.frame(flags=protocol.FLAG_ARMED | protocol.FLAG_FELL), driver_module.FAULT_ROBOT_FLAG,
             "the robot reports FELL"),
    "fell and watchdog": (lambda rig: rig.frame(flags=protocol.FLAG_ARMED | protocol.FLAG_FELL | protocol.FLAG_WATCHDOG),
                          driver_module.FAULT_ROBOT_FLAG, "the robot reports FELL and WATCHDOG"),
    "disarmed itself": (lambda rig: rig.frame(flags=0), driver_module.FAULT_ROBOT_FLAG,
                        "the robot reports it is disarmed"),
    "tilt": (lambda rig: rig.frame(theta=0.15, gyro=10.0), driver_module.FAULT_TILT, "tilt"),
    "arm not acknowledged": (lambda rig: rig.frame(flags=0), FAULT_ARM,
                             "the robot did not acknowledge ARM (no ARMED flag) within 0.100 s (limit from link "
                             "settings)"),
}


@pytest.mark.parametrize("name", FAULTS)
def test_each_fault_records_the_tick_it_was_raised_at(params, name):
    """The fault's time is the simulated time of the read that raised it: 2 ms
    (read_lead) before a control sample (docs/protocol.md); its message is the one the
    run prints."""
    make, code, message = FAULTS[name]
    rig = Rig(params)
    try:
        rig.sample(rig.frame())
        rig.driver.arm()
        if name != "arm not acknowledged":
            rig.sample(rig.frame(flags=protocol.FLAG_ARMED))
        for _ in range(40):
            _, status = rig.sample(make(rig))
            if status[FAULT] != NO_FAULT:
                break
        assert status[FAULT] == code, rig.driver.fault_message()
        assert rig.driver.fault_time == pytest.approx(rig.k * params.sample_time - rig.driver.link.read_lead,
                                                      abs=1e-12)
        if message == "tilt":  # the gyro carries the filtered tilt past 0.8 rad at 10 rad/s: by at most 0.1 rad
            theta = float(re.fullmatch(r"tilt ([0-9.]+) rad beyond the limit of 0.8 rad",
                                       rig.driver.fault_message()).group(1))
            assert 0.8 < theta < 0.9
        elif message is not None:
            assert rig.driver.fault_message() == message
        else:  # how old, as the sensor age at the fault (0.1 s limit, caught at the first tick past it)
            old = float(re.search(r"the newest sensor frame was ([0-9.]+) s old when it arrived \(limit 0.1 s\): "
                                  r"link latency or a flood \(limit from link settings\)$",
                                  rig.driver.fault_message()).group(1))
            assert 0.1 < old < 0.1 + 0.02
    finally:
        rig.driver.port.close()


# ---------------------------------------------------------------- boundaries, v1 delays, messages

def test_the_limits_are_beyond_not_at(params):
    """Each limit is a fault only beyond it (docs/protocol.md: 'for sensor_timeout',
    'beyond tilt_limit', 'more than max_lag behind'), checked at values exact in binary: no
    sensor frame for exactly 0.125 s, ARM unacknowledged for exactly 0.125 s, the loop
    exactly 0.25 s behind, |theta| exactly 0.75 rad are no fault; a hair beyond each is."""
    from twabr_drake.model.settings import LinkSettings

    link = LinkSettings(sensor_timeout=0.125, max_lag=0.25, tilt_limit=0.75)
    limits = LatencyLimits(0.5, None, 0.125)

    def judged(**change):
        driver = HardwareDriver("loop://", params, link=link, limits=limits, clock=lambda: 0.0, version=protocol.V1)
        try:
            driver.armed, driver._flags = True, protocol.FLAG_ARMED
            driver._arrival, driver._arm_time, driver._robot_armed_seen = 0.875, 0.0, True
            driver._sampled = lambda: 0.875  # a frame sampled as it arrived: no sensor age
            state = dict(now=1.0, lag=0.0, theta=0.0)
            for key in ("arrival", "arm_time"):
                if key in change:
                    setattr(driver, "_" + key, change.pop(key))
            if change.pop("unacknowledged", False):
                driver._robot_armed_seen, driver._flags = False, 0
            state.update(change)
            driver._check_safety(1.0, state["now"], state["lag"], state["theta"], None)
            return driver.fault
        finally:
            driver.port.close()

    hair = 1e-9
    assert judged() == NO_FAULT
    assert judged(arrival=0.875) == NO_FAULT and judged(arrival=0.875 - hair) == driver_module.FAULT_SENSOR_TIMEOUT
    assert judged(unacknowledged=True, arm_time=0.875) == NO_FAULT
    assert judged(unacknowledged=True, arm_time=0.875 - hair) == FAULT_ARM
    assert judged(lag=0.25) == NO_FAULT and judged(lag=0.25 + hair) == FAULT_OVERRUN
    assert judged(theta=-0.75) == NO_FAULT and judged(theta=-0.75 - hair) == driver_module.FAULT_TILT


def test_a_value_at_the_hard_limit_is_not_beyond_it(lockstep):
    lockstep.set_limits(LatencyLimits(0.03, hold=1.0, hard_limit=0.125))
    assert not lockstep._held("_stale_since", 0.125, 0.03, 1.0, 0.0)
    assert lockstep._held("_stale_since", 0.125 + 1e-9, 0.03, 1.0, 0.0)


def test_calibration_refuses_a_robot_armed_before_any_arm_with_the_reason(lockstep):
    LockstepRobot(lockstep, lambda k: (raw_acc(0.0), (0, 0, 0), protocol.FLAG_ARMED))
    with pytest.raises(ArmRefused) as err:
        lockstep.calibrate(0.2)
    assert str(err.value) == "the robot reports ARMED before any ARM: it is not obeying this host"


def test_close_returns_when_the_robot_keeps_the_link_open(params):
    """The drain after the half-close is bounded: a robot that never closes its end (nor
    sends) does not hang the host's close."""
    import socket
    import threading

    server = socket.create_server(("127.0.0.1", 0))
    accepted = []
    thread = threading.Thread(target=lambda: accepted.append(server.accept()[0]))
    thread.start()
    driver = HardwareDriver(f"socket://127.0.0.1:{server.getsockname()[1]}", params, version=protocol.V1)
    thread.join(10)
    closing = threading.Thread(target=driver.close, daemon=True)
    closing.start()
    closing.join(20)  # the drain's bound is 0.5 s; 20 s is a loaded machine's margin
    try:
        assert not closing.is_alive()
        assert not driver.port.is_open
    finally:
        for conn in accepted:
            conn.close()
        server.close()


class V1ArmedRobot(ArmedRobot):
    """ArmedRobot speaking version 1 (no ack_seq)."""

    def __init__(self, driver, **kw):
        super().__init__(driver, **kw)
        self.version = protocol.V1


def test_a_v1_robots_loop_delay_is_the_sensor_age_at_the_send(params):
    """v1 (no ack_seq): the loop's delay is the sensor age at the send, with the ARM round
    trip: judged every tick, recorded within the limit too; beyond it, the fault says how it
    was measured."""
    def run(limit, periods):
        driver = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1,
                                limits=LatencyLimits(0.1, limit, 0.1, "a test"))
        robot = V1ArmedRobot(driver)
        builder = DiagramBuilder()
        system = builder.AddSystem(driver)
        source = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
        builder.Connect(source.get_output_port(), system.get_input_port(0))
        sim = Simulator(builder.Build())
        driver.calibrate(10 * driver.Ts)
        driver.arm()
        for k in range(periods):
            sim.AdvanceTo((k + 1) * driver.Ts)
        driver.port.close()
        return driver, robot

    within, _ = run(0.05, 10)
    assert within.fault == NO_FAULT and within.peer_version is None
    assert within.max_loop_delay is not None and 0 < within.max_loop_delay <= 0.05
    assert within.loop_delay is not None
    beyond, _ = run(1e-4, 10)
    assert beyond.fault == FAULT_LATENCY
    assert re.fullmatch(r"the loop's delay \(sensor sampled to command applied; sensor age at the send, with the ARM "
                        r"round trip\) was [0-9.]+ ms, beyond the 0.1 ms the run accepts \(limit from a test\)",
                        beyond.fault_message()), beyond.fault_message()


def test_an_acknowledged_delay_beyond_the_limit_says_acknowledged(params):
    """v2 in lockstep: every command is acknowledged one period (10 ms) after it was
    computed; with a 5 ms limit that is a fault at once, and it was acknowledged."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.1, 0.005, 0.1, "a test"), 3)
    assert FAULT_LATENCY in faults
    assert driver.fault_message() == ("the loop's delay (sensor sampled to command applied; acknowledged) was 10.0 ms, "
                                      "beyond the 5.0 ms the run accepts (limit from a test)")


def test_held_and_stall_texts_in_whole_milliseconds(lockstep):
    """The texts' numbers are milliseconds: 1 s held is 1000 ms, a 1 s stall 1000 ms."""
    lockstep.set_limits(LatencyLimits(0.03, hold=5.0))
    lockstep._held("_stale_since", 0.05, 0.03, 1.0, 1.0)
    assert lockstep._held_for("_stale_since", 2.0) == ", for 1000 ms"
    assert lockstep._stall_text() == ("; meanwhile the host loop fell up to 1000 ms behind real time: this computer "
                                      "stalled")


def test_the_arming_refusals_say_why(lockstep, params):
    """ArmRefused's texts, whole: too tilted (hold it upright), a robot ARMED before any ARM."""
    LockstepRobot(lockstep, lambda k: (raw_acc(0.5), (0, 0, 0), 0))
    lockstep._write(protocol.HEARTBEAT)
    for frame in lockstep._receive():
        lockstep._accept_sensor(frame)
    lockstep.filter.theta = 0.5
    with pytest.raises(ArmRefused) as err:
        lockstep.arm()
    assert str(err.value) == "tilt 0.500 rad is beyond the arming limit of 0.2 rad: hold the robot upright"
    armed = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1)
    try:
        LockstepRobot(armed, lambda k: (raw_acc(0.0), (0, 0, 0), protocol.FLAG_ARMED))
        armed._write(protocol.HEARTBEAT)
        for frame in armed._receive():
            armed._accept_sensor(frame)
        with pytest.raises(ArmRefused) as err:
            armed.arm()
        assert str(err.value) == "the robot reports ARMED before any ARM: it is not obeying this host"
    finally:
        armed.port.close()


def test_a_v1_loop_delay_is_the_sensor_age_plus_the_read_to_send_time(params):
    """v1's loop delay, by its definition (docs/protocol.md): the sensor age at the send, i.e.
    the age at the read plus read_lead + send_lag (the read comes 2 ms before the sample,
    the command 1 ms after it), at every tick."""
    driver = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1,
                            limits=LatencyLimits(0.1, 0.05, 0.1, "a test"))
    V1ArmedRobot(driver)
    seen = []
    real = driver._command_delay

    def spy(now, lag):
        out = real(now, lag)
        seen.append((driver.loop_delay, driver.sensor_age(now)))
        return out

    driver._command_delay = spy
    builder = DiagramBuilder()
    system = builder.AddSystem(driver)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(source.get_output_port(), system.get_input_port(0))
    sim = Simulator(builder.Build())
    driver.calibrate(10 * driver.Ts)
    driver.arm()
    for k in range(8):
        sim.AdvanceTo((k + 1) * driver.Ts)
    driver.port.close()
    ticks = [(delay, age) for delay, age in seen if delay is not None]
    assert len(ticks) >= 6 and driver.fault == NO_FAULT
    for delay, age in ticks:
        assert delay == pytest.approx(age + 0.002 + 0.001, abs=1e-12)


def test_a_long_unacknowledged_delay_in_the_message_in_ms(params):
    """Unacknowledged from period 14 on, limit 105 ms: at frame 24 the TORQUE sent after frame
    13 has waited 11 periods, 110 ms: the message gives both in ms to 0.1 ms."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.2, 0.105, 0.1, "a test"), 20, frozen=range(14, 60))
    assert FAULT_LATENCY in faults
    assert driver.fault_message() == ("the loop's delay (sensor sampled to command applied; not acknowledged) was "
                                      "110.0 ms, beyond the 105.0 ms the run accepts (limit from a test)")


def test_arming_at_exactly_the_sensor_timeout_and_without_a_tilt(params):
    """Arming needs a sensor frame no older than sensor_timeout: exactly 0.125 s old (exact in
    binary) is fresh enough; and a tilt estimate ("no tilt estimate yet", whole)."""
    from twabr_drake.model.settings import LinkSettings

    driver = HardwareDriver("loop://", params, link=LinkSettings(sensor_timeout=0.125), clock=lambda: 1.0,
                            version=protocol.V1)
    try:
        driver._arrival = 0.875
        with pytest.raises(ArmRefused) as err:
            driver.arm()
        assert str(err.value) == "no tilt estimate yet"
        driver.filter.theta = 0.0
        driver.arm()
        assert driver.armed
    finally:
        driver.port.close()


# ---------------------------------------------------------------- the torque path after a fault, failed writes

from twabr_drake.hardware.driver import FAULT_BAD_COMMAND, MISSED  # noqa: E402


def _armed_lockstep(params, torque=(0.1, -0.1)):
    driver = HardwareDriver("loop://", params, lockstep=True, limits=LatencyLimits(0.1, None, 0.1))
    robot = ArmedRobot(driver)
    builder = DiagramBuilder()
    system = builder.AddSystem(driver)
    source = builder.AddSystem(ConstantVectorSource(np.asarray(torque, dtype=float)))
    builder.Connect(source.get_output_port(), system.get_input_port(0))
    sim = Simulator(builder.Build())
    driver.calibrate(10 * driver.Ts)
    driver.arm()
    return driver, robot, sim


def test_after_a_fault_every_command_period_sends_zero_torque_and_disarm(params):
    """Not one DISARM: every period after the fault, TORQUE(0, 0) then DISARM (never a
    HEARTBEAT), whether or not a torque was being sent when the fault came."""
    driver, robot, sim = _armed_lockstep(params, torque=(0.0, 0.0))
    sim.AdvanceTo(3 * driver.Ts)
    assert driver.armed and driver.sent.tolist() == [0.0, 0.0]
    driver.set_fault(FAULT_LOG, "the log could not be written")
    robot.host.clear()
    sim.AdvanceTo(6 * driver.Ts)
    driver.port.close()
    types = robot.types()
    assert types == [protocol.TORQUE, protocol.DISARM] * 3, types
    assert all(f.payload == (0.0, 0.0) for f in robot.host if f.type == protocol.TORQUE)


def test_a_failed_write_is_a_lost_link_at_the_send_with_zero_torque(params, monkeypatch):
    """The TORQUE write fails while armed: FAULT_LINK_LOST at the send's time (1 ms after the
    sample), the torque recorded as sent is zero, then and at every later period."""
    driver, robot, sim = _armed_lockstep(params)
    sim.AdvanceTo(3 * driver.Ts)
    assert driver.sent.tolist() == pytest.approx([0.1, -0.1])

    def broken(data):
        raise serial.SerialException("write failed")

    monkeypatch.setattr(driver.port, "write", broken)
    sim.AdvanceTo(4 * driver.Ts + 0.0015)
    assert driver.fault == FAULT_LINK_LOST and driver.fault_message() == "link lost (write failed)"
    assert driver.fault_time == pytest.approx(3 * driver.Ts + driver.link.send_lag, abs=1e-12)  # the first send after
    assert driver.sent.tolist() == [0.0, 0.0] and not driver.armed
    sim.AdvanceTo(6 * driver.Ts + 0.0015)
    assert driver.sent.tolist() == [0.0, 0.0]
    monkeypatch.undo()
    driver.port.close()


def test_a_failed_heartbeat_is_a_lost_link_at_its_send(params, monkeypatch):
    """Disarmed, the HEARTBEAT's write fails: FAULT_LINK_LOST at that send's time."""
    driver = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1)
    LockstepRobot(driver, lambda k: (raw_acc(0.0), (0, 0, 0), 0))
    builder = DiagramBuilder()
    system = builder.AddSystem(driver)
    source = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(source.get_output_port(), system.get_input_port(0))
    sim = Simulator(builder.Build())
    sim.AdvanceTo(2 * driver.Ts)

    def broken(data):
        raise serial.SerialException("gone")

    monkeypatch.setattr(driver.port, "write", broken)
    sim.AdvanceTo(3 * driver.Ts + 0.0015)
    assert driver.fault == FAULT_LINK_LOST and driver.fault_time == pytest.approx(2 * driver.Ts + 0.001, abs=1e-12)
    monkeypatch.undo()
    driver.port.close()


def test_a_non_finite_command_is_a_fault_at_its_send_with_its_reason(params):
    driver, robot, sim = _armed_lockstep(params, torque=(float("nan"), 0.0))
    sim.AdvanceTo(2 * driver.Ts + 0.0015)
    driver.port.close()
    assert driver.fault == FAULT_BAD_COMMAND and driver.fault_message() == "non-finite torque command"
    assert driver.fault_time == pytest.approx(driver.link.send_lag, abs=1e-12)  # the first send after ARM
    assert driver.sent.tolist() == [0.0, 0.0]


def test_rearming_clears_the_fault_text_and_the_missed_count(params):
    """ARM after a fault: no fault ("none", as before any) and the missed-sample count from 0:
    a period without a frame right after it counts one."""
    driver, robot, sim = _armed_lockstep(params)
    fresh = HardwareDriver("loop://", params)
    assert fresh.fault_message() == "none"
    fresh.port.close()
    driver.set_fault(FAULT_LOG, "a fault")
    sim.AdvanceTo(2 * driver.Ts)
    driver._missed = 5
    driver.filter.theta = 0.0
    driver.arm()
    assert driver.fault == NO_FAULT and driver.fault_message() == "none" and driver._missed == 0
    robot.dropped = {robot.k + 1}
    sim.AdvanceTo(3 * driver.Ts)
    status = driver.GetOutputPort("status").Eval(driver.GetMyContextFromRoot(sim.get_context()))
    driver.port.close()
    assert status[MISSED] == 1


@pytest.mark.parametrize("previous, step, side", [((2000, 0), (10, 0), None), ((0, 2000), (0, 10), None),
                                                  ((100, 0), (2000, 0), "right"), ((0, -100), (0, -2000), "left")])
def test_each_encoder_step_is_judged_against_its_own_wheel(params, previous, step, side):
    """The wheels' counts differ (2000 and 0): a 10-count step on either is plausible; a
    2000-count step in one period is not, and the message gives that wheel's own step."""
    from test_driver import Rig

    rig = Rig(params)
    try:
        rig.armed_sample(counts=previous)
        new = (previous[0] + step[0], previous[1] + step[1])
        _, status = rig.sample(rig.frame(counts=new))
        if side is None:
            assert status[driver_module.FAULT] == NO_FAULT, rig.driver.fault_message()
        else:
            assert status[driver_module.FAULT] == driver_module.FAULT_IMPLAUSIBLE
            moved = step[0] if side == "right" else step[1]
            assert rig.driver.fault_message().startswith(f"implausible sensor value: {side} encoder step of {moved} counts")
    finally:
        rig.driver.port.close()
