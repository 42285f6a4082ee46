"""HardwareDriver on a pyserial loop:// port, in virtual time: conversions, time-based
safety, host stalls, floods, the robot's flags, implausible values, and fuzzed input."""

import math

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from twabr_drake.hardware import protocol
from twabr_drake.hardware.driver import (ARMED, FAULT, FAULT_BAD_COMMAND, FAULT_CRC_BURST, FAULT_IMPLAUSIBLE,
                                         FAULT_OVERRUN, FAULT_ROBOT_FLAG, FAULT_SENSOR_TIMEOUT, FAULT_STALE,
                                         FAULT_TILT, FRAMES, FRAMES_TICK, LAG, NO_FAULT, SENSOR_AGE, SENT_T_R,
                                         ArmRefused, HardwareDriver)
from twabr_drake.hardware.sensing import ComplementaryFilter

G = 9.81
SENSOR_DT_US = 5000  # the robot streams at 200 Hz


class Rig:
    """A driver on loop://, a constant torque command, a hand-fed sensor stream, and
    a host clock the test sets (virtual time: on schedule unless a stall is made)."""

    def __init__(self, params, torque=(0.1, -0.1), **driver_args):
        self.params = params
        self.lateness = 0.0  # s the host runs behind its schedule
        driver_args.setdefault("allow_v1", True)  # the hand-fed frames are v1 ones (twabr run --allow-v1)
        self.driver = HardwareDriver("loop://", params, clock=self.clock, **driver_args)
        builder = DiagramBuilder()
        driver = builder.AddSystem(self.driver)
        self.source = builder.AddSystem(ConstantVectorSource(np.asarray(torque, dtype=float)))
        builder.Connect(self.source.get_output_port(), driver.get_input_port(0))
        self.diagram = builder.Build()
        self.sim = Simulator(self.diagram)
        self.ctx = self.sim.get_mutable_context()
        self.k = 0
        self.seq = 0
        self.t_us = 0

    def clock(self):
        return self.sim.get_context().get_time() + self.lateness

    def frame(self, counts=(0, 0), theta=0.0, gyro=0.0, flags=None, raw_gyro=None, t_us=None):
        if flags is None:  # an obedient robot: armed while the host has it armed
            flags = protocol.FLAG_ARMED if self.driver.armed else 0
        a = (-G * math.sin(theta), 0.0, G * math.cos(theta))
        raw_a = [int(round(v * protocol.ACCEL_LSB_PER_MS2)) for v in a]
        # sampled now on the robot's clock (which keeps time with the host's), just before the next read
        now_us = int(round((self.k * self.params.sample_time + self.params.sample_time - 0.003 + self.lateness) * 1e6))
        self.t_us = max(self.t_us + 1, now_us) if t_us is None else t_us
        self.seq += 1
        gy = int(round(gyro * protocol.GYRO_LSB_PER_RADS)) if raw_gyro is None else raw_gyro
        return protocol.encode(protocol.SENSOR, self.seq, (self.t_us, counts[0],
                                                          counts[1], *raw_a, 0, gy, 0, flags))

    def sample(self, data=b""):
        """Feed bytes just before the driver's next read, then run past it."""
        Ts = self.params.sample_time
        self.sim.AdvanceTo(self.k * Ts + Ts - 0.003)
        self.driver.port.write(data)
        self.k += 1
        self.sim.AdvanceTo(self.k * Ts + 0.0015)  # after the next send, too
        ctx = self.driver.GetMyContextFromRoot(self.ctx)
        return (self.driver.GetOutputPort("measurement").Eval(ctx),
                self.driver.GetOutputPort("status").Eval(ctx))

    def armed_sample(self, **frame):
        self.sample(self.frame(**frame))
        self.driver.arm()
        return self.sample(self.frame(**frame))


@pytest.fixture
def rig(params):
    r = Rig(params)
    yield r
    r.driver.port.close()


def test_encoder_counts_to_distance_and_heading(rig, params):
    meas, status = rig.sample(rig.frame(counts=(3200, 1600)))
    beta_r, beta_l = 2 * math.pi, math.pi
    assert meas[0] == pytest.approx(params.r * (beta_r + beta_l) / 2, rel=1e-12)
    assert meas[1] == pytest.approx(params.r * (beta_r - beta_l) / (2 * params.b), rel=1e-12)
    assert status[ARMED] == 0 and status[FAULT] == NO_FAULT


def test_tilt_from_the_imu(rig):
    meas, _ = rig.sample(rig.frame(theta=0.1))
    assert meas[2] == pytest.approx(0.1, abs=2e-4)  # accelerometer resolution


def test_complementary_filter_closed_form():
    f = ComplementaryFilter(tau=0.5)
    assert f.update(0.0, G, 0.0, 0.0) == 0.0
    # constant gyro rate and a level accelerometer: theta -> omega tau
    for _ in range(5000):
        theta = f.update(0.0, G, 0.02, 0.005)
    # fixed point of theta = k (theta + omega dt), k = tau / (tau + dt): theta = omega tau
    assert theta == pytest.approx(0.02 * 0.5, rel=1e-6)


def test_commands_are_clipped_and_sent_only_when_armed(params):
    rig = Rig(params, torque=(5.0, -5.0))
    _, status = rig.sample(rig.frame())
    assert status[ARMED] == 0 and rig.driver.sent.tolist() == [0.0, 0.0]
    rig.driver.arm()
    rig.sample(rig.frame())
    _, status = rig.sample(rig.frame())
    assert status[ARMED] == 1
    assert rig.driver.sent.tolist() == [params.torque_limit, -params.torque_limit]
    assert status[SENT_T_R] == params.torque_limit


def test_sensor_timeout_is_a_time_not_a_tick_count(rig, params):
    rig.armed_sample()
    Ts = params.sample_time
    timeout = rig.driver.link.sensor_timeout
    quiet_ticks = int(round(timeout / Ts))  # the last frame arrived at the read before these
    for k in range(quiet_ticks):
        _, status = rig.sample()
        assert status[FAULT] == NO_FAULT, k  # silence of up to sensor_timeout is ridden through
        # at least the time since arrival; at most that plus one rig period (the round trip
        # measured at ARM bounds the latency from above: the robot acknowledges at its next frame)
        assert (k + 1) * Ts <= status[SENSOR_AGE] <= (k + 2) * Ts
    _, status = rig.sample()
    assert status[FAULT] == FAULT_SENSOR_TIMEOUT and status[ARMED] == 0
    assert "no valid sensor frame for 0.110 s (limit 0.1 s)" in rig.driver.fault_message()
    rig.sample(rig.frame())
    _, status = rig.sample(rig.frame())  # frames are back: still disarmed
    assert status[ARMED] == 0 and rig.driver.sent.tolist() == [0.0, 0.0]
    rig.driver.arm()
    _, status = rig.sample(rig.frame())
    assert status[ARMED] == 1 and status[FAULT] == NO_FAULT


def test_catch_up_ticks_after_a_host_stall_are_not_missing_data(rig, params):
    """A 70 ms host stall: the robot's frames pile up, then Drake runs eight ticks back to
    back; the first drains them all, the others find none, and nothing is at fault."""
    rig.armed_sample()
    Ts = params.sample_time
    start = rig.t_us
    backlog = b"".join(rig.frame(t_us=start + (i + 1) * SENSOR_DT_US) for i in range(16))  # 80 ms at 200 Hz
    stall = 0.07
    for k in range(8):
        rig.lateness = stall - k * Ts  # each catch-up tick runs at the stall's end
        _, status = rig.sample(backlog if k == 0 else b"")
        assert status[FAULT] == NO_FAULT, k
        assert status[FRAMES_TICK] == (16 if k == 0 else 0)
    assert status[LAG] == pytest.approx(0.0, abs=1e-9)
    report = rig.driver.timing_report()
    assert report["late_ticks"] == 7 and report["max_lag_s"] == pytest.approx(stall, abs=1e-9)


def test_falling_behind_real_time_is_its_own_fault(rig):
    rig.armed_sample()
    rig.lateness = 0.15
    _, status = rig.sample(rig.frame())
    assert status[FAULT] == FAULT_OVERRUN and rig.driver.sent.tolist() == [0.0, 0.0]
    assert "could not keep up" in rig.driver.fault_message() and "0.150 s" in rig.driver.fault_message()


def test_stale_frames_are_a_fault(rig):
    """Frames keep arriving but were sampled ever longer ago (latency growing, a backlog)."""
    rig.armed_sample()
    t_us = rig.t_us
    for k in range(30):
        _, status = rig.sample(rig.frame(t_us=t_us + k * 1000))  # robot time advances 1 ms per 10 ms
        if status[FAULT] != NO_FAULT:
            break
    assert status[FAULT] == FAULT_STALE and "s old when it arrived (limit 0.1 s)" in rig.driver.fault_message()
    assert 0.1 < status[SENSOR_AGE] < 0.1 + 0.02  # caught at the first tick past the limit (+ the ARM round trip)


def test_a_flood_is_drained_and_the_newest_frame_used(rig, params):
    rig.driver.port.close()
    rig.driver.port.buffer_size = 1 << 20  # loop:// holds 4 kB by default
    rig.driver.port.open()
    flood = b"".join(rig.frame(counts=(k, k)) for k in range(1, 2001))
    meas, status = rig.sample(flood)
    assert status[FRAMES_TICK] == 2000
    assert meas[0] == pytest.approx(params.r * 2 * math.pi * 2000 / 3200, rel=1e-12)


@pytest.mark.parametrize("flag, name", [(protocol.FLAG_FELL, "FELL"), (protocol.FLAG_WATCHDOG, "WATCHDOG")])
def test_robot_flags_stop_the_run(rig, flag, name):
    rig.armed_sample()
    _, status = rig.sample(rig.frame(flags=protocol.FLAG_ARMED | flag))
    assert status[FAULT] == FAULT_ROBOT_FLAG and name in rig.driver.fault_message()
    assert rig.driver.sent.tolist() == [0.0, 0.0]


def test_robot_that_disarmed_itself_stops_the_run(rig):
    rig.armed_sample()
    _, status = rig.sample(rig.frame(flags=0))
    assert status[FAULT] == FAULT_ROBOT_FLAG and "disarmed" in rig.driver.fault_message()


@pytest.mark.parametrize("frame, text", [
    ({"counts": (2**31 - 1, 0)}, "right encoder step of 2147483647 counts"),
    ({"counts": (0, -2**31)}, "left encoder step of -2147483648 counts"),
    ({"raw_gyro": 32767}, "end of the gyro's range"),
    ({"raw_gyro": -32768}, "end of the gyro's range"),
])
def test_implausible_values_are_a_fault(rig, frame, text):
    rig.armed_sample()
    _, status = rig.sample(rig.frame(**frame))
    assert status[FAULT] == FAULT_IMPLAUSIBLE and text in rig.driver.fault_message()


@pytest.mark.parametrize("margin, fault", [(-1, NO_FAULT), (+1, FAULT_IMPLAUSIBLE)])
def test_the_wheel_speed_limit_is_where_the_docs_put_it(params, margin, fault):
    """Frames 10 ms apart: 100 rad/s (max_wheel_speed) for 10 ms is 509.3 counts of
    3200 per turn, plus 2 counts of quantization: a step just under passes, just over faults."""
    rig = Rig(params)
    rig.armed_sample()
    limit = 100.0 * params.sample_time * 3200 / (2 * math.pi) + 2
    step = math.floor(limit) if margin < 0 else math.ceil(limit)
    _, status = rig.sample(rig.frame(counts=(step, 0)))
    assert status[FAULT] == fault, rig.driver.fault_message()
    rig.driver.port.close()


def test_arming_is_refused_when_tilted_or_without_fresh_frames(rig, params):
    with pytest.raises(ArmRefused, match="no fresh sensor frame"):
        rig.driver.arm()
    rig.sample(rig.frame(theta=0.5))
    with pytest.raises(ArmRefused, match="tilt 0.500 rad is beyond the arming limit of 0.2 rad"):
        rig.driver.arm()
    assert not rig.driver.armed
    for _ in range(11):
        rig.sample()
    with pytest.raises(ArmRefused, match="no fresh sensor frame"):
        rig.driver.arm()


def test_a_failed_write_still_uses_up_its_sequence_number(rig, monkeypatch):
    written = []
    real_write = rig.driver.port.write

    def flaky_write(data):
        written.append(protocol.FrameDecoder(accept=protocol.PAYLOADS).feed(data)[0].seq)
        if len(written) == 2:
            raise serial.SerialTimeoutException("Write timeout")
        return real_write(data)

    monkeypatch.setattr(rig.driver.port, "write", flaky_write)
    for _ in range(3):
        rig.driver._write(protocol.HEARTBEAT)
    assert written == [0, 1, 2]


def test_tilt_limit(rig):
    rig.armed_sample(theta=0.15)
    for _ in range(20):  # falling forward at 10 rad/s: the gyro carries the filtered tilt past 0.8 rad
        _, status = rig.sample(rig.frame(theta=0.15, gyro=10.0))
        if status[FAULT] != NO_FAULT:
            break
    assert status[FAULT] == FAULT_TILT and rig.driver.sent.tolist() == [0.0, 0.0]
    assert "beyond the limit of 0.8 rad" in rig.driver.fault_message()


def test_crc_burst(rig):
    rig.armed_sample()
    for _ in range(6):
        raw = bytearray(protocol.cobs_decode(rig.frame()[:-1]))
        raw[10] ^= 0x55  # payload changed, CRC not
        _, status = rig.sample(rig.frame() + protocol.cobs_encode(bytes(raw)) + b"\x00")
    assert status[FAULT] == FAULT_CRC_BURST


def test_non_finite_command(params):
    rig = Rig(params, torque=(float("nan"), 0.0))
    rig.armed_sample()
    rig.sample(rig.frame())
    assert rig.driver.fault == FAULT_BAD_COMMAND and rig.driver.sent.tolist() == [0.0, 0.0]


def test_bad_url_is_a_clear_error(params):
    with pytest.raises(ValueError, match="cannot open robot link"):
        HardwareDriver("nonsense://x", params)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(max_size=120), min_size=1, max_size=6))
def test_fuzzed_link_never_raises_and_never_yields_a_value(params, chunks):
    rig = Rig(params)
    try:
        before, _ = rig.sample(rig.frame(counts=(100, 50), theta=0.05))
        for chunk in chunks:
            meas, status = rig.sample(chunk)
            np.testing.assert_array_equal(meas, before)  # garbage changed nothing
            assert status[FRAMES] == 1  # and decoded to no frame
    finally:
        rig.driver.port.close()


def test_tick_timing_in_constant_memory_matches_numpy():
    """The day-long run's timing summary: counters and maxima exact, jitter
    percentiles within their histogram bin (at most 2.3 % high) of numpy's."""
    from twabr_drake.hardware.driver import TickTiming

    Ts = 0.01
    rng = np.random.default_rng(5)
    periods = Ts + rng.exponential(2e-4, 20000) * rng.choice([-1, 1], 20000)
    wall = np.concatenate([[0.0], np.cumsum(periods)])
    lag = rng.exponential(2e-3, wall.size)
    age = np.where(rng.random(wall.size) < 0.01, np.inf, rng.random(wall.size) * 0.02)
    frames = rng.integers(0, 4, wall.size)
    timing = TickTiming(Ts)
    for w, g, a, f in zip(wall, lag, age, frames):
        timing.add(w, g, a, int(f))
    jitter = np.abs(np.diff(wall) - Ts)
    for q in (50, 99):
        exact = np.percentile(jitter, q, method="inverted_cdf")
        assert exact <= timing.jitter_percentile(q) <= exact * 1.024, q
    assert timing.jitter_max == jitter.max() and timing.ticks == wall.size
    assert timing.late == np.sum(lag > Ts / 2) and timing.overruns == np.sum(lag > Ts)
    assert timing.max_lag == lag.max() and timing.max_age == age[np.isfinite(age)].max()
    assert timing.frames_max == frames.max() and timing.frames_sum == frames.sum()
