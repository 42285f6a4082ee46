"""HardwareDriver rules that mutation testing found unasserted (issue 24), in virtual time.

The driver on a pyserial loop:// port, its clock the simulator's, fed hand-made v1
SENSOR frames; everything counted is counted here by hand.
"""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from twabr_drake.hardware import protocol
from twabr_drake.hardware.driver import ArmRefused, HardwareDriver, TickTiming

G = 9.80665
TIMING_KEYS = {"ticks", "jitter_p50_s", "jitter_p99_s", "jitter_max_s", "late_ticks", "overruns", "max_lag_s",
               "max_sensor_age_s", "frames", "frames_per_tick_mean", "frames_per_tick_max", "dropped_frames",
               "crc_errors", "malformed", "replayed", "round_trip_s"}


class Bench:
    def __init__(self, params):
        self.params = params
        self.driver = HardwareDriver("loop://", params, clock=lambda: self.sim.get_context().get_time(),
                                     version=protocol.V1)
        builder = DiagramBuilder()
        driver = builder.AddSystem(self.driver)
        source = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
        builder.Connect(source.get_output_port(), driver.get_input_port(0))
        self.sim = Simulator(builder.Build())
        self.k = 0
        self.seq = 0
        self.t_us = 0

    def frame(self, theta=0.0, seq=None, flags=0):
        a = [int(round(v * protocol.ACCEL_LSB_PER_MS2)) for v in (-G * math.sin(theta), 0.0, G * math.cos(theta))]
        self.seq = self.seq + 1 if seq is None else seq
        Ts = self.params.sample_time
        self.t_us = max(self.t_us + 1, int(round((self.k * Ts + Ts - 0.003) * 1e6)))
        return protocol.encode(protocol.SENSOR, self.seq, (self.t_us, 0, 0, *a, 0, 0, 0, flags))

    def sample(self, data=b""):
        Ts = self.params.sample_time
        self.sim.AdvanceTo(self.k * Ts + Ts - 0.003)
        self.driver.port.reset_input_buffer()  # loop:// echoes the driver's own frames: not the robot's
        self.driver.port.write(data)
        self.k += 1
        self.sim.AdvanceTo(self.k * Ts + 0.0015)


@pytest.fixture
def bench(params):
    b = Bench(params)
    yield b
    b.driver.port.close()


def test_the_timing_report_counts_what_was_sent(bench):
    """The report's documented keys, each with the value counted by hand: 6 ticks, 5 valid
    frames (one of them after a gap of two seq numbers), one CRC error, one replay, one
    malformed frame; on schedule, so no jitter, no late tick."""
    good = [bench.frame() for _ in range(3)]
    raw = bytearray(protocol.cobs_decode(bench.frame()[:-1]))
    raw[10] ^= 0x40  # a payload byte changed, the CRC not
    corrupt = protocol.cobs_encode(bytes(raw)) + b"\x00"
    replay = good[-1]
    bench.seq += 2  # two frames lost on the way
    later = [bench.frame(), bench.frame()]
    malformed = protocol.cobs_encode(b"\x01\x02\x03") + b"\x00"
    for chunk in (good[0], good[1], good[2] + bytes(corrupt), replay, later[0] + malformed, later[1]):
        bench.sample(chunk)
    report = bench.driver.timing_report()
    assert TIMING_KEYS <= set(report)
    assert report["ticks"] == 6 and report["frames"] == 5
    assert report["crc_errors"] == 1 and report["replayed"] == 1 and report["malformed"] == 1
    assert report["dropped_frames"] == 3  # the corrupted one and the two skipped
    assert report["frames_per_tick_max"] == 1 and report["frames_per_tick_mean"] == pytest.approx(5 / 6)
    assert report["late_ticks"] == 0 and report["overruns"] == 0 and report["max_lag_s"] == pytest.approx(0, abs=1e-9)
    assert report["jitter_max_s"] == pytest.approx(0, abs=1e-9) and report["jitter_p99_s"] == pytest.approx(0, abs=1e-9)


def test_the_reports_percentiles_are_the_50th_and_the_99th(bench):
    """jitter_p50_s is the median and jitter_p99_s the 99th percentile (not the 51st or the
    98th): a distribution where each neighbour differs."""
    timing = TickTiming(0.01)
    wall, jitters = 0.0, [1e-5] * 51 + [1e-3] * 48 + [5e-2] * 1 + [0.2] * 1  # 101 periods
    timing.add(wall, 0.0, 0.0, 1)
    for j in jitters:
        wall += 0.01 + j
        timing.add(wall, 0.0, 0.0, 1)
    bench.driver.timing = timing
    report = bench.driver.timing_report()
    assert 1e-5 <= report["jitter_p50_s"] <= 1e-5 * 1.024  # the 51st of 101 (the 52nd, p51, is 1e-3)
    assert 5e-2 <= report["jitter_p99_s"] <= 5e-2 * 1.024  # the 100th (the 99th, p98, is 1e-3)
    assert report["jitter_max_s"] == pytest.approx(0.2)


def test_jitter_percentiles_at_the_edges():
    empty = TickTiming(0.01)
    assert empty.jitter_percentile(50) == 0.0 and empty.jitter_percentile(99) == 0.0
    one = TickTiming(0.01)
    one.add(0.0, 0.0, 0.0, 0)
    assert one.jitter_percentile(50) == 0.0  # one tick: no period yet
    exact = TickTiming(0.01)
    for k in range(5):
        exact.add(k * 0.01, 0.0, 0.0, 1)  # on schedule: below the 1 us floor
    assert exact.jitter_percentile(50) == 0.0 and exact.jitter_percentile(100) == 0.0
    big = TickTiming(0.01)
    big.add(0.0, 0.0, 0.0, 1)
    big.add(0.01 + 3e-3, 0.0, 0.0, 1)
    assert 3e-3 <= big.jitter_percentile(50) <= 3e-3 * 1.024 and big.jitter_percentile(50) == big.jitter_max


def test_arming_at_exactly_the_tilt_limit_and_the_refusals(bench, params):
    """arm_tilt (0.2 rad) itself is allowed, anything beyond it is not; without any frame
    there is no fresh frame; the fault's host time is recorded when a fault is raised."""
    with pytest.raises(ArmRefused, match="no fresh sensor frame"):
        bench.driver.arm()
    bench.sample(bench.frame())
    limit = bench.driver.link.arm_tilt
    bench.driver.filter.theta = limit
    bench.driver.arm()
    assert bench.driver.armed
    bench.driver.disarm()
    bench.driver.filter.theta = -limit * (1 + 1e-9)
    with pytest.raises(ArmRefused, match="beyond the arming limit"):
        bench.driver.arm()
    bench.driver.filter.theta = None
    with pytest.raises(ArmRefused, match="no tilt estimate yet"):
        bench.driver.arm()


def test_a_fault_records_the_host_time_it_was_raised(bench, params):
    bench.sample(bench.frame())
    bench.driver.arm()
    bench.sample(bench.frame(flags=protocol.FLAG_ARMED))
    before = bench.sim.get_context().get_time()
    bench.sample(bench.frame(flags=protocol.FLAG_ARMED | protocol.FLAG_FELL))
    assert bench.driver.fault != 0 and "FELL" in bench.driver.fault_message()
    assert before <= bench.driver.fault_wall_time <= bench.sim.get_context().get_time()
