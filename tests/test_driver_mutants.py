"""HardwareDriver behaviours pinned by the mutants of driver.py that survived the suite
(issue 24, docs/testing.md "Mutation testing"): the state output's rates, the status
vector's counts, the protocol-version fallback, v2 acknowledgements, the robot clock's
checks. Virtual time or lockstep only; every expected number is worked out here from
docs/protocol.md and the driver's documented rules, never taken from the code's output.
"""

import math
import re

import pytest
import serial

from test_driver import Rig
from test_driver_safety import GYRO_LSB_PER_RADS, ArmedRobot, LockstepRobot, armed_v2_run, host_frames, raw_acc

from twabr_drake.errors import InputError
from twabr_drake.hardware import driver as driver_module
from twabr_drake.hardware import protocol
from twabr_drake.hardware.driver import (FAULT_CLOCK, FAULT_LATENCY, FAULT_LINK_LOST, MALFORMED, MISSED, NO_FAULT,
                                         HardwareDriver, LatencyLimits, TickTiming)
from twabr_drake.hardware.firmware_core import firmware_dir
from twabr_drake.hardware.wiring_faults import Wiring
from twabr_drake.model.plant import ALPHA_DOT, THETA, THETA_DOT, V
from twabr_drake.model.settings import LinkSettings


@pytest.fixture
def rig(params):
    r = Rig(params)
    yield r
    r.driver.port.close()


def state_of(rig):
    return rig.driver.GetOutputPort("state").Eval(rig.driver.GetMyContextFromRoot(rig.ctx))


def pose(counts, params, counts_per_rev):
    """x = r (beta_r + beta_l) / 2, alpha = r (beta_r - beta_l) / (2 b), beta = 2 pi counts / counts_per_rev."""
    beta_r, beta_l = (2 * math.pi * c / counts_per_rev for c in counts)
    return params.r * (beta_r + beta_l) / 2, params.r * (beta_r - beta_l) / (2 * params.b)


# ---------------------------------------------------------------- the state output (ReadSensors)

def test_rates_are_encoder_differences_over_the_robot_time_span(rig, params):
    """v and alpha_dot are the pose differences of two frames over their robot-time span
    (8 ms here, not the 10 ms period); the pitch rate is the newest frame's gyro_y less the
    calibrated bias; the tilt's filter gets the same bias-corrected rate."""
    cpr = rig.driver.link.counts_per_rev
    rig.driver.gyro_bias = 0.1  # rad/s, as calibrate() would set it
    c1, c2 = (200, 120), (236, 102)
    rig.sample(rig.frame(counts=c1, t_us=2_000_000))
    rig.sample(rig.frame(counts=c1, t_us=2_010_000, raw_gyro=0))
    theta_2 = rig.driver.filter.theta
    _, status = rig.sample(rig.frame(counts=c2, t_us=2_018_000, raw_gyro=1234))
    state = state_of(rig)
    (x1, a1), (x2, a2) = pose(c1, params, cpr), pose(c2, params, cpr)
    assert state[V] == pytest.approx((x2 - x1) / 0.008, rel=1e-9)
    assert state[ALPHA_DOT] == pytest.approx((a2 - a1) / 0.008, rel=1e-9)
    assert state[THETA_DOT] == pytest.approx(1234 / GYRO_LSB_PER_RADS - 0.1, rel=1e-12)
    # the filter (tau = 2 s): frame 2 (level, gyro 0, dt 10 ms): theta = k (0 + (0 - 0.1) 0.01), k = tau / (tau + dt)
    tau = rig.driver.link.filter_tau
    assert theta_2 == pytest.approx(tau / (tau + 0.01) * (-0.1 * 0.01), rel=1e-12)
    k3 = tau / (tau + 0.008)
    assert state[THETA] == pytest.approx(k3 * (theta_2 + (1234 / GYRO_LSB_PER_RADS - 0.1) * 0.008), rel=1e-12)
    assert status[MISSED] == 0


def test_the_missed_count_counts_ticks_without_a_frame(rig):
    """status[missed_samples]: 0 on a tick with a frame, then 1, 2, 3 for each tick without."""
    _, status = rig.sample(rig.frame())
    assert status[MISSED] == 0
    assert [rig.sample()[1][MISSED] for _ in range(3)] == [1, 2, 3]
    assert rig.sample(rig.frame())[1][MISSED] == 0


def test_the_malformed_count_includes_oversized_runs(rig):
    """status[malformed] = malformed + oversized frames (STATUS_NAMES): one run of 100
    non-zero bytes (beyond the 60 of the longest frame), then a frame of a type the robot
    does not send (a HEARTBEAT: malformed). (The host's own frames are not echoed here.)"""
    inject = rig.driver.port.write
    rig.driver.port.write = len
    inject(b"\x11" * 100 + b"\x00")
    _, status = rig.sample()
    assert status[MALFORMED] == 1
    inject(protocol.encode(protocol.HEARTBEAT, 3, ()))  # a host frame: not accepted from the robot
    _, status = rig.sample()
    assert status[MALFORMED] == 2


def test_one_crc_error_is_no_burst(rig):
    """crc_burst (6) CRC errors within crc_window (10) samples is a fault; one corrupted
    frame followed by 12 good samples is not."""
    rig.armed_sample()
    good = rig.frame()
    corrupted = good[:5] + bytes([good[5] ^ 0x40]) + good[6:]
    rig.sample(corrupted + rig.frame())
    assert rig.driver.decoder.stats.crc_errors == 1
    for _ in range(12):
        rig.sample(rig.frame())
    assert rig.driver.fault == NO_FAULT and rig.driver.armed


def test_a_link_failing_at_a_read_is_a_lost_link_at_that_read(rig, monkeypatch):
    """A SerialException from the port at a read: FAULT_LINK_LOST at that read's time
    (period k's read at k Ts + Ts - read_lead), the error in the message, zero torque sent."""
    rig.armed_sample(counts=(0, 0))
    assert rig.driver.armed
    Ts, lead = rig.params.sample_time, rig.driver.link.read_lead

    def gone(*_):
        raise serial.SerialException("the cable is out")

    monkeypatch.setattr(rig.driver.port, "read", gone)
    k = rig.k
    _, status = rig.sample()
    assert rig.driver.fault == FAULT_LINK_LOST
    assert rig.driver.fault_time == pytest.approx(k * Ts + Ts - lead, abs=1e-12)
    assert rig.driver.fault_message() == "link lost (the cable is out)"
    assert list(rig.driver.sent) == [0.0, 0.0]


def test_the_period_jitter_of_a_late_tick(rig):
    """The host clock 4 ms late at one read (virtual time): that period is 14 ms and the
    next 6 ms, so the jitter |period - Ts| is 4 ms at most; the others 0."""
    for _ in range(3):
        rig.sample(rig.frame())
    rig.lateness = 0.004
    rig.sample(rig.frame())
    rig.lateness = 0.0
    for _ in range(3):
        rig.sample(rig.frame())
    report = rig.driver.timing_report()
    assert report["jitter_max_s"] == pytest.approx(0.004, abs=1e-9)
    assert report["ticks"] == 7


# ---------------------------------------------------------------- the robot clock (_accept_sensor)

def test_three_bad_time_stamps_in_a_row_are_a_clock_fault(rig):
    """TIME_REJECT_RUN = 3 rejected stamps in a row while armed is FAULT_CLOCK; two are not."""
    rig.armed_sample()
    good = rig.driver.robot_clock.stamp
    for n in (1, 2):
        rig.sample(rig.frame(t_us=good - 1000 * n))
        assert rig.driver.fault == NO_FAULT, n
    rig.sample(rig.frame(t_us=good - 3000))
    assert rig.driver.fault == FAULT_CLOCK
    assert rig.driver.fault_message().startswith("3 sensor frames in a row with a bad time stamp, the last: the "
                                                 "robot's time stamp ran back")


def test_a_forward_jump_beyond_the_host_time_is_rejected_late_in_a_run(params):
    """After 30 regular frames (host clock 100 s ahead of the simulation, the robot's
    from 100 s too), a stamp 0.2 s ahead after 10 ms of host time is beyond what the host
    clock allows (10 ms x 1.05 + CLOCK_SLACK 10 ms + Ts, no excess latency): rejected and
    counted; the next regular frame is accepted."""
    rig = Rig(params)
    rig.lateness = 100.0
    try:
        for _ in range(30):
            rig.sample(rig.frame())
        assert rig.driver.robot_clock.jumps == 0
        regular = rig.t_us
        rig.sample(rig.frame(t_us=regular + 10_000 + 200_000))
        assert rig.driver.timing_report()["time_stamps_jumped"] == 1
        rig.sample(rig.frame(t_us=regular + 20_000))
        assert rig.driver.sensor_frames == 31
        assert rig.driver.robot_clock.time == pytest.approx(0.29 + 0.02, abs=1e-9)
    finally:
        rig.driver.port.close()


def test_steps_lost_is_the_robot_time_of_the_first_frame_that_says_so(rig):
    """steps_lost_time: the robot time (s since the first frame) of the first SENSOR frame
    with STEPS_LOST (flag bit 5); None before; later flagged frames do not move it."""
    for k in range(3):
        rig.sample(rig.frame(flags=0, t_us=1_000_000 + 10_000 * k))
    assert rig.driver.steps_lost_time is None
    rig.sample(rig.frame(flags=protocol.FLAG_STEPS_LOST, t_us=1_030_000))
    assert rig.driver.steps_lost_time == pytest.approx(0.03, abs=1e-12)
    rig.sample(rig.frame(flags=protocol.FLAG_STEPS_LOST, t_us=1_040_000))
    assert rig.driver.steps_lost_time == pytest.approx(0.03, abs=1e-12)


# ---------------------------------------------------------------- a v2 host on a hand-fed link

class Host:
    """A driver (v2 host) on loop:// with a host clock the test sets; its writes are
    recorded, not echoed; the test hands it robot frames (``feed``)."""

    def __init__(self, params, **kw):
        self.now = 0.0
        self.driver = HardwareDriver("loop://", params, clock=lambda: self.now, **kw)
        self._inject = self.driver.port.write
        self.written = []
        self.driver.port.write = lambda data: self.written.append(data) or len(data)
        self.seq = 0
        self.t_us = 1_000_000

    def feed(self, version=protocol.V1, ack=None, at=None, dt_us=10_000, flags=0):
        """One SENSOR frame (level, at rest) stamped dt_us after the last, arriving at host time ``at``."""
        if at is not None:
            self.now = at
        self.seq = (self.seq + 1) % 65536
        self.t_us += dt_us
        payload = (self.t_us, 0, 0, 0, 0, 8192, 0, 0, 0, flags)
        if version >= protocol.V2:
            flags |= protocol.FLAG_ACK_VALID if ack is not None else 0
            payload = (*payload[:-1], flags, 0 if ack is None else ack)
        self._inject(protocol.encode(protocol.SENSOR, self.seq, payload, version))
        for frame in self.driver._receive():
            self.driver._accept_sensor(frame)

    def send(self, msg_type=protocol.HEARTBEAT, at=None):
        if at is not None:
            self.now = at
        seq = self.driver._seq
        self.driver._write(msg_type)
        return seq

    def versions(self):
        return [f.version for data in self.written for f in host_frames(data)]

    def close(self):
        self.driver.port.close()


@pytest.fixture
def host(params):
    h = Host(params)
    yield h
    h.close()


def test_a_v1_robot_falls_back_after_10_frames_and_a_quarter_second(host):
    """docs/protocol.md: a v2 host falls back to v1 after 10 v1 SENSOR frames and
    VERSION_FALLBACK_TIME (0.25 s) since its first frame, with no v2 frame: at 10 ms a
    frame from the first write at 1.0 s, not before the frame at 1.25 s (the 25th)."""
    host.send(at=1.0)
    for k in range(1, 25):
        host.feed(at=1.0 + 0.01 * k)
    assert host.driver.version == protocol.V2 and host.driver.peer_version is None
    host.feed(at=1.25)
    assert host.driver.version == protocol.V1 and host.driver.peer_version == protocol.V1
    host.send()
    assert host.versions() == [protocol.V2, protocol.V1]


def test_the_fallback_needs_10_v1_frames(host):
    """Long after the first write (0.5 s), the 10th v1 frame, not the 9th, makes the fallback."""
    host.send(at=1.0)
    for k in range(9):
        host.feed(at=1.5 + 0.001 * k)
    assert host.driver.version == protocol.V2
    host.feed(at=1.6)
    assert host.driver.version == protocol.V1


def test_v1_frames_before_the_hosts_first_frame_do_not_count(host):
    """The 10 frames are counted from the host's first frame: 20 v1 frames before it do
    not count, so one more 0.3 s after it is no fallback."""
    for k in range(20):
        host.feed(at=0.01 * k)
    host.send(at=1.0)
    host.feed(at=1.3)
    assert host.driver.version == protocol.V2 and host.driver.peer_version is None


def test_an_ack_covering_frames_sent_before_any_sensor_frame(host, params):
    """Two HEARTBEATs go out before any sensor frame (no measurement acted on: no delay);
    the robot's first frame acknowledges both; the third, sent after that frame, is
    acknowledged by the next frame 10 ms later: one loop delay, 10 ms."""
    host.send(at=0.0)
    second = host.send(at=0.005)
    host.feed(version=protocol.V2, ack=second, at=0.008)
    third = host.send(at=0.009)
    host.feed(version=protocol.V2, ack=third, at=0.018)
    assert host.driver.peer_version == protocol.V2
    assert host.driver.loop_delays == [pytest.approx(0.01, abs=1e-12)]
    assert host.driver.link_delay() == pytest.approx(0.01, abs=1e-12)


def test_acks_compare_seqs_modulo_65536_as_the_protocol_says(host):
    """An ack is at or after a host frame when (ack - seq) mod 65536 < 32768, across the
    wrap: HEARTBEATs 65534, 65535 and 0 are acknowledged by ack 65535 (the first two) and
    ack 0 (the third); ack 65533, one before the first sent, acknowledges none. An ack of a
    seq never sent (issue 31: 32767 after the newest, which the modulo rule alone would take
    for a later frame) acknowledges nothing and is named."""
    host.feed(version=protocol.V2, at=0.5)  # a measurement to act on
    host.driver._seq = 65534
    assert [host.send(at=0.501) for _ in range(3)] == [65534, 65535, 0]
    host.feed(version=protocol.V2, ack=65533, at=0.51)
    assert host.driver.loop_delays == []
    host.feed(version=protocol.V2, ack=65535, at=0.52)
    assert host.driver.loop_delays == [pytest.approx(0.02, abs=1e-12)] * 2
    host.feed(version=protocol.V2, ack=0, at=0.53)
    assert host.driver.loop_delays[2:] == [pytest.approx(0.03, abs=1e-12)]
    assert host.driver.ack_problem() is None
    host.feed(version=protocol.V2, ack=32767, at=0.54)
    assert len(host.driver.loop_delays) == 3
    assert "seq 32767, which this host never sent (newest sent: seq 0" in host.driver.ack_problem()


# ---------------------------------------------------------------- v2 acknowledgements in lockstep

def test_calibration_measures_one_delay_per_heartbeat_after_the_first_frame(params):
    """Calibration over 10 periods (one HEARTBEAT each; the first goes out before any
    frame, so no measurement was acted on): 9 loop delays, each one period, the newest
    one period; armed, the command latency is one period too (sent at the read of frame
    k, applied at k + 1, whose frame arrives one period later on the host clock)."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.1, 0.015, 0.1, "a test"), 5)
    assert driver.loop_delays == [pytest.approx(driver.Ts, abs=1e-9)] * 9
    assert driver.max_command_latency == pytest.approx(driver.Ts, abs=1e-9)
    assert driver.timing_report()["max_command_latency_s"] == driver.max_command_latency


def test_the_loop_delay_before_arm_is_the_newest_heartbeats(params):
    """Calibration in lockstep (v2): each HEARTBEAT is acknowledged by the next period's
    frame, so the newest loop delay measured before ARM is one period."""
    driver = HardwareDriver("loop://", params, lockstep=True)
    ArmedRobot(driver)
    try:
        driver.calibrate(10 * driver.Ts)
        assert not driver.armed
        assert driver.loop_delay == pytest.approx(driver.Ts, abs=1e-9)
    finally:
        driver.port.close()


def test_a_late_ack_gives_the_largest_command_latency(params):
    """Periods 14 to 17 repeat period 13's ack_seq; frame 18 acknowledges the rest. The
    TORQUE sent at frame 13's read was applied by period 18 at the latest: latency and
    loop delay 5 periods, the largest; the newer ones 1 period (hold 1 s: no fault)."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.1, 0.015, 0.1, "a test", hold=1.0), 12,
                                  frozen=range(14, 18))
    assert faults == [NO_FAULT] * 12
    assert driver.max_command_latency == pytest.approx(5 * driver.Ts, abs=1e-9)
    assert driver.max_loop_delay == pytest.approx(5 * driver.Ts, abs=1e-9)
    assert driver.loop_delay == pytest.approx(driver.Ts, abs=1e-9)


def test_one_lost_frame_is_only_a_lower_bound(params):
    """Frame 15 is lost: frame 16 (two periods after 14) acknowledges the commands sent at
    the reads of 14 and of the missing 15, both acting on frame 14's measurement. The
    robot applied them somewhere between frames 14 and 16: the lower bound, 0, is not
    beyond the 15 ms limit, so no fault (an exact 20 ms would be), and the largest delay
    stays one period."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.1, 0.015, 0.1, "a test"), 10, dropped=(15,))
    assert faults == [NO_FAULT] * 10 and driver.armed
    assert driver.max_loop_delay == pytest.approx(driver.Ts, abs=1e-9)


def test_acks_after_a_fault_are_not_the_runs_delays(params):
    """The robot stops acknowledging at period 14 (a latency fault at frame 15); from
    period 30 it acknowledges again, the commands of the armed run and the zero torques
    and DISARMs sent since. Those are not the armed run's delays nor calibration's: the
    largest loop delay and command latency stay one period, the link delay before ARM
    one period."""
    driver, faults = armed_v2_run(params, LatencyLimits(0.1, 0.015, 0.1, "a test"), 25, frozen=range(14, 30))
    assert faults[4] == FAULT_LATENCY and not driver.armed
    assert driver.max_loop_delay == pytest.approx(driver.Ts, abs=1e-9)
    assert driver.max_command_latency == pytest.approx(driver.Ts, abs=1e-9)
    assert driver.loop_delay == pytest.approx(driver.Ts, abs=1e-9)
    assert driver.link_delay() == pytest.approx(driver.Ts, abs=1e-9)
    assert len(driver.loop_delays) == 9


# ---------------------------------------------------------------- the link (_receive, _write)

def test_a_read_takes_at_most_a_mebibyte_the_rest_waits(host, monkeypatch):
    """_receive reads at most MAX_READ_PER_TICK (1 MiB, in 64 KiB chunks) per call: of a
    flood of 17 chunks of non-zero bytes, one chunk is still waiting afterwards. (A port
    that serves the flood from memory: loop:// queues byte by byte, too slow for 1 MiB.)"""
    flood = bytearray(b"\x11" * (17 * 65536))

    def read(size=1):
        data = bytes(flood[:size])
        del flood[:size]
        return data

    monkeypatch.setattr(host.driver.port, "read", read)
    assert host.driver._receive() == []
    assert len(flood) == 65536
    assert host.driver.decoder.stats.oversized == 1


def test_dropped_frames_count_across_the_seq_wrap(host):
    """Gaps in the robot's seq are dropped frames, mod 65536: 65534, 65535, 0, 1 is no gap;
    1 then 4 is two frames lost."""
    host.seq = 65533
    for k in range(4):
        host.feed(at=0.5 + 0.01 * k)
    assert host.driver.timing_report()["dropped_frames"] == 0
    host.seq += 2
    host.feed(at=0.6)
    assert host.driver.timing_report()["dropped_frames"] == 2


def test_the_lost_link_messages_in_lockstep_in_full(params, monkeypatch):
    """The two lockstep link errors, whole: no SYNC within LOCKSTEP_WAIT, and a SYNC frame
    without --lockstep."""
    monkeypatch.setattr(driver_module, "LOCKSTEP_WAIT", 0.01)
    quiet = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1)
    LockstepRobot(quiet, lambda k: None, sync=False)
    try:
        quiet._write(protocol.HEARTBEAT)
        with pytest.raises(serial.SerialException) as err:
            quiet._receive()
        assert str(err.value) == "no SYNC from the robot in 0.01 s (is it running robot-emulator --lockstep?)"
    finally:
        quiet.port.close()
    real_time = HardwareDriver("loop://", params, clock=lambda: 0.5, version=protocol.V1)
    try:
        real_time.port.write(protocol.encode(protocol.SYNC, 1, (10000,)))
        with pytest.raises(serial.SerialException) as err:
            real_time._receive()
        assert str(err.value) == ("the robot sent a lockstep SYNC frame: it runs in lockstep (robot-emulator "
                                  "--lockstep); run with --lockstep, or start it without")
    finally:
        real_time.port.close()


class LateRobot(LockstepRobot):
    """A lockstep robot that answers each period only once the host blocks waiting for
    it (its read with the LOCKSTEP_WAIT timeout), as a robot slower than the host does."""

    def __init__(self, driver, reading):
        super().__init__(driver, reading)
        self.release, self.held = self._write, []
        self._write = self.held.append
        real_read = self.port.read

        def read(size=1):
            if self.port.timeout and self.held:  # the host waits for the SYNC: the robot answers now
                for data in self.held:
                    self.release(data)
                self.held.clear()
            return real_read(size)

        self.port.read = read


def test_a_lockstep_robot_slower_than_the_host_is_waited_for(params):
    """In lockstep the host waits for each period's SYNC: a robot that answers only while
    the host waits gives one frame per period, every period (10 in a 10-period calibration)."""
    driver = HardwareDriver("loop://", params, lockstep=True, version=protocol.V1)
    robot = LateRobot(driver, lambda k: (raw_acc(0.0), (0, 0, 0), 0))
    try:
        assert driver.calibrate(10 * driver.Ts) == 10
        assert robot.k == 10 and driver.sensor_frames == 10
    finally:
        driver.port.close()


def test_a_failed_arm_write_leaves_the_driver_disarmed(rig, monkeypatch):
    """ARM that cannot be written: a lost link, not armed."""
    rig.sample(rig.frame())

    def broken(data):
        raise serial.SerialException("write failed")

    monkeypatch.setattr(rig.driver.port, "write", broken)
    rig.driver.arm()
    assert not rig.driver.armed
    assert rig.driver.fault == FAULT_LINK_LOST and rig.driver.fault_message() == "link lost (write failed)"


def test_a_failed_torque_write_sent_nothing(rig, monkeypatch):
    """A TORQUE that cannot be written: the torque sent is zero from that send on."""
    rig.armed_sample()
    assert list(rig.driver.sent) == [0.1, -0.1]

    def broken(data):
        if data:  # the host's frames; the test's empty feed goes through
            raise serial.SerialException("write failed")
        return 0

    monkeypatch.setattr(rig.driver.port, "write", broken)
    rig.sample()
    assert rig.driver.fault == FAULT_LINK_LOST
    assert list(rig.driver.sent) == [0.0, 0.0]


def test_the_robot_files_wiring_is_undone_on_each_sensor_frame(params):
    """Wiring (robot file): encoders swapped and the right one inverted, the IMU turned
    180 deg about z, a gyro bias of 0.05 rad/s. Raw fields enc (r, l) = (a, b) are the
    wheels' (-b, a); a 180 deg turn negates the IMU's x and y (an accelerometer tilted by
    +0.1 rad reads the body tilted by -0.1 rad, gyro_y the body's -pitch rate)."""
    wiring = Wiring(swap_encoders=True, invert_encoder=("r",), imu_rotation=180.0, gyro_bias=0.05)
    rig = Rig(params, wiring=wiring)
    try:
        cpr = rig.driver.link.counts_per_rev
        rig.sample(rig.frame(counts=(40, 30), theta=0.1, raw_gyro=500, t_us=1_000_000))
        measurement, _ = rig.sample(rig.frame(counts=(52, 20), theta=0.1, raw_gyro=500, t_us=1_010_000))
        state = state_of(rig)
        (x1, a1), (x2, a2) = pose((-30, 40), params, cpr), pose((-20, 52), params, cpr)
        assert measurement[0] == pytest.approx(x2, rel=1e-12) and measurement[1] == pytest.approx(a2, rel=1e-12)
        assert state[V] == pytest.approx((x2 - x1) / 0.01, rel=1e-9)
        assert state[THETA_DOT] == pytest.approx(-500 / GYRO_LSB_PER_RADS - 0.05, rel=1e-12)
        tau, dt = rig.driver.link.filter_tau, 0.01
        k = tau / (tau + dt)
        tilt = -accel_tilt_of(0.1)
        assert state[THETA] == pytest.approx(k * (tilt + (-500 / GYRO_LSB_PER_RADS - 0.05) * dt) + (1 - k) * tilt,
                                             rel=1e-9)
    finally:
        rig.driver.port.close()


def accel_tilt_of(theta):
    """The tilt the accelerometer gives for the raw (rounded) reading Rig.frame sends at tilt theta."""
    g = 9.81
    raw = [int(round(v * protocol.ACCEL_LSB_PER_MS2)) for v in (-g * math.sin(theta), 0.0, g * math.cos(theta))]
    return math.atan2(-raw[0], raw[2])


# ---------------------------------------------------------------- TickTiming

def test_late_and_overrun_ticks_are_beyond_not_at_their_limits():
    """late: lag beyond Ts / 2; overrun: beyond Ts (TickTiming's docstring); at the limit not."""
    timing = TickTiming(0.01)
    for wall, lag in ((0.0, 0.005), (0.01, 0.0050001), (0.02, 0.01), (0.03, 0.0100001)):
        timing.add(wall, lag, 0.0, 1)
    assert (timing.late, timing.overruns) == (3, 1)


def test_a_jitter_beyond_10_s_is_in_the_last_bin():
    """JITTER_DECADES = 7 from 1 us: the last bin's upper edge is 10 s; a period 20 s long is
    counted there, its percentile 10 s (below jitter_max, 20 s)."""
    timing = TickTiming(0.01)
    timing.add(0.0, 0.0, 0.0, 1)
    timing.add(20.01, 0.0, 0.0, 1)
    assert timing.jitter_max == pytest.approx(20.0, abs=1e-9)
    assert timing.jitter_percentile(100) == pytest.approx(10.0, rel=1e-12)


# ---------------------------------------------------------------- construction (__init__)

def test_the_ports_by_name_and_no_feedthrough_from_torque_to_measurement(params):
    """The port names are a contract (input torque; outputs measurement, state, status), and
    the measurement does not depend on the torque input (a controller with direct
    feedthrough closes the loop without an algebraic loop)."""
    driver = HardwareDriver("loop://", params)
    try:
        torque = driver.GetInputPort("torque")
        assert torque.size() == 2
        assert driver.GetOutputPort("state").size() == 6 and driver.GetOutputPort("status").size() == 13
        measurement = driver.GetOutputPort("measurement")
        assert not driver.HasDirectFeedthrough(torque.get_index(), measurement.get_index())
    finally:
        driver.port.close()


def test_bad_settings_are_refused_with_their_reason(params):
    """An unknown protocol version, and read_lead + send_lag that do not fit in Ts (the send
    at or after the next read: 2 + 9 ms, 5 + 5 ms of a 10 ms period)."""
    with pytest.raises(InputError) as err:
        HardwareDriver("loop://", params, version=3)
    assert str(err.value) == f"protocol version must be one of {protocol.VERSIONS}, got 3"
    for lead, lag in ((0.002, 0.009), (0.005, 0.005)):
        with pytest.raises(InputError) as err:
            HardwareDriver("loop://", params, link=LinkSettings(read_lead=lead, send_lag=lag))
        assert str(err.value) == "link.read_lead and link.send_lag must fit in the period Ts = 0.01 s"
    HardwareDriver("loop://", params, link=LinkSettings(read_lead=0.002, send_lag=0.0079)).port.close()


def test_the_default_baud_rate_is_the_firmware_examples(params):
    """The host opens the link at the rate the firmware example's Serial.begin uses
    (115200), or at the one it is given."""
    ino = (firmware_dir() / "examples" / "balancebug_esp32" / "balancebug_esp32.ino").read_text()
    firmware_baud = int(re.search(r"Serial\.begin\((\d+)\)", ino).group(1))
    for kw, baud in (({}, firmware_baud), ({"baudrate": 57600}, 57600)):
        driver = HardwareDriver("loop://", params, **kw)
        try:
            assert driver.port.baudrate == baud
        finally:
            driver.port.close()


def test_a_command_limit_in_the_actuators_unit_replaces_the_torque_limit(params):
    """command_limit (a DC motor's V_max, say, 6 V) clips the TORQUE fields instead of
    params.torque_limit (0.4 N m)."""
    rig = Rig(params, torque=(7.5, -3.0), command_limit=6)
    try:
        rig.armed_sample()
        assert list(rig.driver.sent) == [6.0, -3.0]
    finally:
        rig.driver.port.close()


def test_a_fresh_driver(params):
    """Before anything happened: no fault time, no steps lost; the first command period of
    a disarmed, faultless driver sends a HEARTBEAT (docs/protocol.md), and a first tick
    without a frame is one missed sample."""
    rig = Rig(params)
    try:
        assert rig.driver.fault_time is None and rig.driver.fault_wall_time is None
        assert rig.driver.steps_lost_time is None
        sent = []
        rig.driver.port.write = lambda data: sent.append(data) or len(data)
        _, status = rig.sample()
        assert [f.type for data in sent for f in host_frames(data)] == [protocol.HEARTBEAT, protocol.HEARTBEAT]
        assert status[MISSED] == 1
    finally:
        rig.driver.port.close()


def test_the_crc_burst_counts_only_the_window(rig):
    """crc_burst (6) errors within crc_window (10) samples: one corrupted frame every 3rd
    sample is at most 4 in any 10, never a burst, however long it goes on (here 6 errors)."""
    rig.armed_sample()
    for n in range(6):
        good = rig.frame()
        rig.sample(good[:5] + bytes([good[5] ^ 0x40]) + good[6:] + rig.frame())
        rig.sample(rig.frame())
        rig.sample(rig.frame())
    assert rig.driver.decoder.stats.crc_errors == 6
    assert rig.driver.fault == NO_FAULT and rig.driver.armed


def test_memory_is_bounded_however_long_the_robot_does_not_acknowledge(host):
    """A v2 host whose robot never acknowledges remembers at most PENDING host frames; the
    robot-time steps it keeps for the period estimate do not grow with the run either."""
    for k in range(300):
        host.feed(at=0.5 + 0.01 * k)
        host.send()
    assert len(host.driver._pending) == driver_module.PENDING
    assert len(host.driver._steps_seen) <= 20


def _v2_link_before_arm(host, frames=5):
    """Frames every 10 ms (robot time 0, 10 ms, ...) arriving at 0.5 s + their robot time,
    a HEARTBEAT right after each, acknowledged by the next frame: the smallest command
    latency acknowledged is 10 ms. Returns the host time of the last frame."""
    ack = None
    for k in range(frames):
        host.feed(version=protocol.V2, ack=ack, at=0.5 + 0.01 * k)
        ack = host.send()
    return 0.5 + 0.01 * (frames - 1), ack


@pytest.mark.parametrize("after, acknowledged", [(32767, True), (32768, False)])
def test_the_arm_handshake_compares_seqs_modulo_65536(host, after, acknowledged):
    """ARMED with an ack_seq at or after the ARM's seq ((ack - seq) mod 65536 < 32768,
    docs/protocol.md) is the handshake; 32768 after is before it: armed without
    acknowledging the ARM. ARM seq 40000 (ack 7231 = 40000 + 32767 mod 65536)."""
    last, _ = _v2_link_before_arm(host)
    host.driver._seq = 40000
    host.driver.arm()
    assert host.driver.armed
    host.feed(version=protocol.V2, ack=(40000 + after) % 65536, at=last + 0.01, flags=protocol.FLAG_ARMED)
    assert host.driver._robot_armed_seen is acknowledged
    assert (host.driver._arm_fault is None) is acknowledged


def test_a_late_arm_acknowledgement_does_not_age_every_frame(host):
    """The ARM acknowledged 5 frames (50 ms) after it was sent: the round trip measured at
    ARM is 50 ms, but the smallest command latency acknowledged is 10 ms, and a frame's
    sampling instant is estimated with the smaller: a frame just arrived is 10 ms old."""
    last, ack = _v2_link_before_arm(host)
    host.now = last
    host.driver.arm()
    arm_seq = host.driver._seq - 1
    for k in range(1, 5):
        host.feed(version=protocol.V2, ack=ack, at=last + 0.01 * k)
    host.feed(version=protocol.V2, ack=arm_seq, at=last + 0.05, flags=protocol.FLAG_ARMED)
    assert host.driver._robot_armed_seen
    assert host.driver.timing_report()["round_trip_s"] == pytest.approx(0.05, abs=1e-9)
    assert host.driver.sensor_age(last + 0.05) == pytest.approx(0.01, abs=1e-9)
