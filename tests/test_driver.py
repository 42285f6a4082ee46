"""HardwareDriver on a pyserial loop:// port: conversions, faults, and fuzzed input."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from twabr_drake.hardware import protocol
from twabr_drake.hardware.driver import (ARMED, FAULT, FAULT_BAD_COMMAND, FAULT_CRC_BURST, FAULT_SENSOR_TIMEOUT,
                                         FAULT_TILT, FRAMES, NO_FAULT, SENT_T_R, HardwareDriver)
from twabr_drake.hardware.sensing import ComplementaryFilter

G = 9.81


class Rig:
    """A driver on loop://, a constant torque command, and a hand-fed sensor stream."""

    def __init__(self, params, torque=(0.1, -0.1)):
        self.params = params
        self.driver = HardwareDriver("loop://", params)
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

    def frame(self, counts=(0, 0), theta=0.0, gyro=0.0):
        a = (-G * math.sin(theta), 0.0, G * math.cos(theta))
        raw_a = [int(round(v * protocol.ACCEL_LSB_PER_MS2)) for v in a]
        self.t_us += 5000
        self.seq += 1
        return protocol.encode(protocol.SENSOR, self.seq, (self.t_us, counts[0], counts[1], *raw_a, 0,
                                                          int(round(gyro * protocol.GYRO_LSB_PER_RADS)), 0, 0))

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


def test_sensor_timeout_disarms_until_rearmed(rig):
    rig.driver.arm()
    rig.sample(rig.frame())
    for _ in range(2):
        _, status = rig.sample()
        assert status[FAULT] == NO_FAULT
    _, status = rig.sample()  # third sample with no frame
    assert status[FAULT] == FAULT_SENSOR_TIMEOUT and status[ARMED] == 0
    rig.sample(rig.frame())
    _, status = rig.sample(rig.frame())  # frames are back: still disarmed
    assert status[ARMED] == 0 and rig.driver.sent.tolist() == [0.0, 0.0]
    assert "no valid sensor frame for 3 samples" in rig.driver.fault_message()
    rig.driver.arm()
    _, status = rig.sample(rig.frame())
    assert status[ARMED] == 1 and status[FAULT] == NO_FAULT


def test_tilt_limit(rig):
    rig.driver.arm()
    _, status = rig.sample(rig.frame(theta=1.0))
    assert status[FAULT] == FAULT_TILT and rig.driver.sent.tolist() == [0.0, 0.0]


def test_crc_burst(rig):
    rig.driver.arm()
    for _ in range(6):
        raw = bytearray(protocol.cobs_decode(rig.frame()[:-1]))
        raw[10] ^= 0x55  # payload changed, CRC not
        _, status = rig.sample(rig.frame() + protocol.cobs_encode(bytes(raw)) + b"\x00")
    assert status[FAULT] == FAULT_CRC_BURST


def test_non_finite_command(params):
    rig = Rig(params, torque=(float("nan"), 0.0))
    rig.driver.arm()
    _, status = rig.sample(rig.frame())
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
