"""The link trusts no clock (issue 23): fake robots that do exactly what each unsafe
case describes, against the driver in virtual time (a pyserial loop:// port and a
host clock the test sets), and the latency limit taken from the design.

The fake robot streams sensor frames at 200 Hz on its own clock (rate and offset
set by the test), with a latency (a function of time) on the way to the host, and
acknowledges (protocol v2 ack_seq) the newest host frame written before each
sample, as a robot that acts on commands at once.
"""


import numpy as np
import pytest

from test_driver import G, Rig
from twabr_drake.hardware import protocol
from twabr_drake.hardware.driver import (ARMED, FAULT, FAULT_ARM, FAULT_CLOCK, FAULT_IMPLAUSIBLE, FAULT_LATENCY,
                                         FAULT_SENSOR_TIMEOUT, FAULT_STALE, LATENCY_HOLD, NO_FAULT, ArmRefused)
from twabr_drake.hardware.latency import DELAY_MARGIN_FRACTION, delay_tolerance
from twabr_drake.hardware.run import check_link_delay, run_limits, run_options
from twabr_drake.simulation.closed_loop import design

PERIOD = 0.005  # s, the robot's sensor period


def observer_limits(params):
    """The run's limits for the default observer design (20 ms on the BalanceBug)."""
    options = run_options("observer", params)
    from twabr_drake.model.settings import LinkSettings

    return run_limits(design(params, options), "observer", LinkSettings())


class FakeRobot:
    """A robot behind the rig's loop:// port.

    clock_rate : robot seconds per host second (0.99: a crystal 1 % slow).
    latency(t) : s from sampling (host time t) to arrival at the host.
    v2 : send v2 SENSOR frames with ack_seq; else v1 frames.
    armed_flag : "obey" (ARMED after the host's ARM, until DISARM), "never", "always".
    """

    def __init__(self, rig, clock_rate=1.0, latency=lambda t: 0.0, v2=True, armed_flag="obey", start_us=1000):
        self.rig = rig
        self.clock_rate = clock_rate
        self.latency = latency
        self.v2 = v2
        self.armed_flag = armed_flag
        self.start_us = start_us
        self.n = 0  # frames sampled
        self.seq = 0
        self.writes = []  # (host time, seq, type) of the host's frames
        self.queue = []  # (arrival, bytes)
        self.counts = (0, 0)
        self.gyro = 0.0
        self.override = None  # fn(n, fields) -> fields, for one-off faults
        real_write = rig.driver.port.write
        decoder = protocol.FrameDecoder(accept=protocol.MESSAGE_TYPES - {protocol.SENSOR})

        def write(data):
            for frame in decoder.feed(data):
                if frame.type != protocol.SENSOR:  # the rig feeds the robot's frames through the same port
                    self.writes.append((rig.clock(), frame.seq, frame.type))
            return real_write(data)

        rig.driver.port.write = write

    def robot_us(self, t):
        return self.start_us + int(round(t * self.clock_rate * 1e6))

    def _armed_at(self, t):
        if self.armed_flag != "obey":
            return self.armed_flag == "always"
        armed = False
        for when, _, kind in self.writes:
            if when <= t and kind in (protocol.ARM, protocol.DISARM):
                armed = kind == protocol.ARM
        return armed

    def _ack_at(self, t):
        acked = [seq for when, seq, _ in self.writes if when <= t]
        return acked[-1] if acked else None

    def frame_at(self, t):
        a = (0.0, 0.0, G)
        raw_a = [int(round(v * protocol.ACCEL_LSB_PER_MS2)) for v in a]
        flags = protocol.FLAG_ARMED if self._armed_at(t) else 0
        ack = self._ack_at(t)
        fields = [self.robot_us(t) % 2**32, self.counts[0], self.counts[1], *raw_a, 0,
                  int(round(self.gyro * protocol.GYRO_LSB_PER_RADS)), 0, flags]
        if self.override is not None:
            fields = self.override(self.n, fields)
        if self.v2:
            fields[-1] |= protocol.FLAG_ACK_VALID if ack is not None else 0
            fields.append(ack or 0)
        self.seq += 1
        return protocol.encode(protocol.SENSOR, self.seq, tuple(fields), protocol.V2 if self.v2 else protocol.V1)

    def tick(self):
        """One control period of the rig: the frames that arrive before the driver's next read."""
        Ts = self.rig.params.sample_time
        feed = self.rig.k * Ts + Ts - 0.003
        while self.n * PERIOD <= feed:
            t = self.n * PERIOD
            self.queue.append((t + self.latency(t), self.frame_at(t)))
            self.n += 1
        due = b"".join(data for when, data in self.queue if when <= feed)
        self.queue = [(when, data) for when, data in self.queue if when > feed]
        return self.rig.sample(due)

    def run(self, seconds):
        status = None
        for _ in range(int(round(seconds / self.rig.params.sample_time))):
            _, status = self.tick()
            if status[FAULT] != NO_FAULT:
                break
        return status


@pytest.fixture
def make(params):
    rigs = []

    def make(limits=None, **robot):
        rig = Rig(params, torque=(0.0, 0.0), limits=limits or observer_limits(params))
        rigs.append(rig)
        return rig, FakeRobot(rig, **robot)

    yield make
    for rig in rigs:
        rig.driver.port.close()


def armed(rig, bot, settle=0.5):
    """Calibrate-like: sensor frames for ``settle`` s disarmed, then ARM and one period."""
    bot.run(settle)
    check_link_delay(rig.driver)
    rig.driver.arm()
    return bot.tick()


# ---------------------------------------------------------------- the design's limit

def test_the_limit_is_the_stated_fraction_of_the_designs_delay_margin(params):
    """Default observer on the BalanceBug: `twabr analyze` reports a delay margin of
    2 samples (20 ms) (issue 23); the prediction observer computes u(k+1) from y(k),
    10 ms built in; the run accepts 10 ms + 0.5 * 20 ms."""
    d = design(params, run_options("observer", params))
    tol = delay_tolerance(d)
    assert tol.margin_samples == 2 and tol.built_in_s == pytest.approx(0.01)
    assert DELAY_MARGIN_FRACTION == 0.5 and tol.limit_s == pytest.approx(0.020)
    # independently, by hand: plant x, observer xi(k+1) = (A - BK - LC) xi + L C x, u = -K xi,
    # then `delay` samples of delay line q on u: stable with 2, unstable with 3
    from twabr_drake.analysis.linearize import output_matrix

    C = output_matrix()
    A, B, K, L = d.A_d, d.B_d, d.K, d.L
    n, m = A.shape[0], B.shape[1]
    for delay, stable in ((0, True), (1, True), (2, True), (3, False)):
        size = 2 * n + delay * m
        F = np.zeros((size, size))
        F[:n, :n] = A
        F[n:2 * n, :n] = L @ C
        F[n:2 * n, n:2 * n] = A - B @ K - L @ C
        if delay == 0:
            F[:n, n:2 * n] = -B @ K
        else:
            F[:n, size - m:] = B  # the plant gets the oldest command
            F[2 * n:2 * n + m, n:2 * n] = -K
            for i in range(1, delay):
                F[2 * n + i * m:2 * n + (i + 1) * m, 2 * n + (i - 1) * m:2 * n + i * m] = np.eye(m)
        assert (np.max(np.abs(np.linalg.eigvals(F))) < 1) == stable, delay
    limits = observer_limits(params)
    assert limits.max_command_latency == pytest.approx(0.020) and limits.max_sensor_age == pytest.approx(0.020)
    assert "observer design tolerates 20.0 ms" in limits.source


# ---------------------------------------------------------------- time stamps

def test_a_stamp_1us_back_with_a_million_count_jump_is_dropped(make):
    """Issue 23: a stamp 1 us earlier than the one before, carrying a 10^6-count encoder
    jump and a gyro at 0.3 rad/s: the frame is dropped and counted, never used: no
    phantom 33 m, no phantom tilt; the robot goes on, still."""
    rig, bot = make()
    armed(rig, bot)
    bot.gyro = 0.0

    def back(n, fields):
        if n == bot.n_bad:
            fields[0] = bot.robot_us((n - 1) * PERIOD) - 1  # 1 us before the previous frame's stamp
            fields[1] = fields[2] = 10**6
            fields[7] = int(round(0.3 * protocol.GYRO_LSB_PER_RADS))
        return fields

    bot.n_bad = bot.n + 1
    bot.override = back
    for _ in range(20):
        meas, status = bot.tick()
        assert status[FAULT] == NO_FAULT and status[ARMED] == 1, rig.driver.fault_message()
        assert abs(meas[0]) < 1e-9 and abs(meas[2]) < 1e-3  # x and theta untouched
    report = rig.driver.timing_report()
    assert report["time_stamps_backwards"] == 1 and report["time_stamps_jumped"] == 0


def test_the_jump_persisting_after_a_bad_stamp_is_an_implausible_step(make):
    """The same, but the encoders stay at 10^6 counts: the next frame with a good stamp
    is judged against the last accepted one over one bounded period: a fault."""
    rig, bot = make()
    armed(rig, bot)
    start = bot.n + 1

    def back(n, fields):
        if n >= start:
            fields[1] = fields[2] = 10**6
            if n == start:
                fields[0] = bot.robot_us((n - 1) * PERIOD) - 1
        return fields

    bot.override = back
    status = bot.run(0.1)
    assert status[FAULT] == FAULT_IMPLAUSIBLE and "encoder step of 1000000 counts" in rig.driver.fault_message()
    assert rig.driver.sent.tolist() == [0.0, 0.0]


def test_a_robot_clock_running_backwards_for_good_is_a_clock_fault(make):
    rig, bot = make()
    armed(rig, bot)
    bot.start_us -= 50_000  # every stamp from now on 50 ms behind the last accepted one
    status = bot.run(0.1)
    assert status[FAULT] == FAULT_CLOCK and "time stamp ran back" in rig.driver.fault_message()
    assert rig.driver.sent.tolist() == [0.0, 0.0]


def test_a_2_31_us_forward_jump_is_dropped_and_a_clock_that_keeps_it_is_a_fault(make):
    """Issue 23: a 2^31 us forward jump (a phantom 1.0 rad before): one such frame is
    dropped and counted; a clock that stays jumped is a run of them: a fault, with the
    tilt estimate untouched."""
    rig, bot = make()
    armed(rig, bot)
    bot.gyro = 0.3  # what the bad frame would integrate over 2147 s
    one = bot.n + 1

    def jump(n, fields):
        if n == one:
            fields[0] = (fields[0] + 2**31) % 2**32
        return fields

    bot.override = jump
    bot.tick()
    bot.gyro = 0.0
    meas, status = bot.tick()
    assert status[FAULT] == NO_FAULT, rig.driver.fault_message()
    report = rig.driver.timing_report()
    assert report["time_stamps_jumped"] + report["time_stamps_backwards"] == 1  # 2^31: half the wrap either way
    assert abs(meas[2]) < 0.01  # the gyro's 0.3 rad/s over one period, not over 2147 s
    bot.override = None
    bot.start_us += 2**31  # the clock stays jumped
    status = bot.run(0.1)
    assert status[FAULT] == FAULT_CLOCK and "sensor frames in a row with a bad time stamp" in rig.driver.fault_message()
    assert abs(rig.driver.filter.theta) < 0.05


@pytest.mark.parametrize("rate", [0.99, 1.01])
def test_a_robot_crystal_1_percent_off_for_30_s_is_no_fault(make, rate):
    """Issue 23: a clock 1 % slow gave a false stale fault at 9.4 s. The offset is
    fitted with its drift: 30 s pass, the drift read within 0.1 % of the truth, and the
    sensor ages stay those of a fresh link."""
    rig, bot = make(clock_rate=rate)
    armed(rig, bot)
    status = bot.run(30.0)
    assert status[FAULT] == NO_FAULT, rig.driver.fault_message()
    report = rig.driver.timing_report()
    # arrival - robot time grows by (1 - rate) s per s
    assert report["robot_clock_drift"] == pytest.approx(1 - rate, abs=1e-3)
    assert report["max_sensor_age_s"] < 0.015
    assert report["max_loop_delay_s"] < 0.015


def test_a_robot_clock_half_again_too_fast_is_a_fault(make):
    """Each step passes the jump bound (frames 5 ms apart claim 7.5 ms), but the fitted
    drift is what it is: arrival - robot time falls 0.5 s per s, a fault once the fit
    spans 5 s, naming the 50 %."""
    rig, bot = make(clock_rate=1.5)
    armed(rig, bot, settle=0.2)
    status = bot.run(10.0)
    assert status[FAULT] == FAULT_CLOCK
    assert "the robot's clock runs 50.0 % fast against the host's (at most 5 %)" in rig.driver.fault_message()
    assert 5.0 <= rig.driver.fault_time <= 6.0


# ---------------------------------------------------------------- latency

def test_latency_creeping_up_3_ms_per_s_is_caught(make):
    """Issue 23: latency creeping 3 ms/s (to 210 ms, never caught before: it looks like
    clock drift on one-way timing). The robot's ack_seq measures the loop on every
    frame: a latency fault once the delay passes the design's 20 ms, long before 210 ms."""
    rig, bot = make(latency=lambda t: 0.003 * t)
    armed(rig, bot, settle=0.3)
    status = bot.run(20.0)
    assert status[FAULT] == FAULT_LATENCY, rig.driver.fault_message()
    t_fault = rig.driver.fault_time
    # delay = latency + 2..10 ms of sampling and reading + 5 ms resolution: past 20 ms between 1.5 and 5 s,
    # then held for LATENCY_HOLD
    assert 1.0 < t_fault < 6.0 + LATENCY_HOLD
    assert "beyond the 20.0 ms the run accepts" in rig.driver.fault_message()
    assert rig.driver.sent.tolist() == [0.0, 0.0]


def test_a_robot_that_never_acknowledges_arm_with_every_frame_half_a_second_late(make):
    """Issue 23 (reported 0.012 s of age and ran on): a v1 robot whose frames are all
    0.5 s late and never ARMED: the ARM handshake times out, a fault in 0.1 s."""
    rig, bot = make(latency=lambda t: 0.5, v2=False, armed_flag="never")
    bot.run(1.0)
    rig.driver.arm()
    status = bot.run(1.0)
    assert status[FAULT] == FAULT_ARM and "did not acknowledge ARM" in rig.driver.fault_message()
    assert 0.1 <= rig.driver.fault_wall_time - rig.driver._arm_time <= 0.1 + 0.011


def test_a_v2_robot_half_a_second_late_is_refused_before_arm(make):
    """The same robot speaking v2: its acknowledgements of the HEARTBEATs before ARM
    measure 0.5 s: never armed."""
    rig, bot = make(latency=lambda t: 0.5)
    bot.run(1.5)
    with pytest.raises(ArmRefused, match=r"measured delay, 5[01]\d.\d ms"):
        check_link_delay(rig.driver)


def test_a_robot_that_never_sets_armed_is_a_fault(make):
    """Issue 23: ran to the end with exit 0."""
    rig, bot = make(armed_flag="never")
    bot.run(0.5)
    rig.driver.arm()
    status = bot.run(1.0)
    assert status[FAULT] == FAULT_ARM and rig.driver.sent.tolist() == [0.0, 0.0]


def test_a_robot_reporting_armed_before_arm_is_refused(make):
    """Issue 23: was accepted."""
    rig, bot = make(armed_flag="always")
    bot.run(0.5)
    with pytest.raises(ArmRefused, match="reports ARMED before any ARM"):
        rig.driver.arm()
    assert not rig.driver.armed


def test_a_v1_robot_gets_v1_frames(make):
    """A v1 robot drops v2 frames: after VERSION_FALLBACK_FRAMES v1 frames and
    VERSION_FALLBACK_TIME s the host speaks v1 (and judges latency from the ARM round trip)."""
    rig, bot = make(v2=False)
    bot.run(0.3)
    assert rig.driver.peer_version == protocol.V1 and rig.driver.version == protocol.V1
    v1_only = protocol.FrameDecoder(accept=(protocol.ARM,), versions=(protocol.V1,))
    arms = []
    write = rig.driver.port.write
    rig.driver.port.write = lambda data: (arms.extend(v1_only.feed(data)), write(data))[1]
    _, status = armed(rig, bot)
    assert status[FAULT] == NO_FAULT and status[ARMED] == 1
    assert len(arms) == 1 and arms[0].payload == ()  # a v1 ARM: what a v1 robot accepts
    start = rig.clock()
    bot.latency = lambda t: 0.05  # from now on 50 ms late: judged from the ARM round trip and the offset fit
    status = bot.run(1.0)
    assert status[FAULT] == FAULT_LATENCY and "sensor age at the send, with the ARM round trip" in \
        rig.driver.fault_message()
    assert rig.driver.fault_time - start < LATENCY_HOLD + 0.1  # sustained for the hold, then a fault


def test_a_latency_jump_beyond_the_robots_watchdog_is_a_fault_at_once(make):
    """A sustained latency is judged after LATENCY_HOLD (stalls are ridden through);
    one beyond the robot's own watchdog time (sensor_timeout, 0.1 s) at once."""
    rig, bot = make()
    armed(rig, bot)
    start = rig.clock()
    bot.latency = lambda t: 0.2 if t > start else 0.0
    status = bot.run(1.0)
    assert status[FAULT] in (FAULT_LATENCY, FAULT_STALE, FAULT_SENSOR_TIMEOUT), rig.driver.fault_message()
    assert rig.driver.fault_time - start <= 0.1 + 2 * rig.params.sample_time


def test_armed_without_acknowledging_the_arm_is_a_fault(make):
    """A v2 robot that sets ARMED with an ack_seq older than the ARM was armed by
    something else than this ARM."""
    rig, bot = make()
    bot.run(0.5)
    bot.override = lambda n, fields: fields[:-1] + [fields[-1] | protocol.FLAG_ARMED] if rig.driver.armed else fields
    stale_ack = bot._ack_at
    arm_time = rig.clock()
    bot._ack_at = lambda t: stale_ack(min(t, arm_time - 0.005))  # acknowledges nothing after the ARM
    rig.driver.arm()
    status = bot.run(0.5)
    assert status[FAULT] == FAULT_ARM and "without acknowledging the ARM" in rig.driver.fault_message()
    assert rig.driver.fault_time is not None and rig.driver.sent.tolist() == [0.0, 0.0]
