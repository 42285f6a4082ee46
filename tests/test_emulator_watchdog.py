"""The emulator's own safety rules, the ones a firmware author copies from it, in virtual time.

The emulator (``hardware/emulator.py``) is driven through its internal step
functions with a robot clock the test sets: ``handle(frame, now)`` for each host
frame and ``_tick(link, now, until)`` for each sensor period (physics, then the
sensor frame on the link). Nothing here sleeps or reads a wall clock. The rules:

- commands stop for ``watchdog`` seconds (0.1 s): zero torque and the WATCHDOG flag
  in the sensor frames, from the first period that starts later than that;
- a TORQUE is applied only while armed, clipped to the torque limit, non-finite
  values as zero; one received while disarmed is never applied later;
- DISARM zeroes the torque.
"""

import math

import numpy as np
import pytest

from twabr_drake.hardware import protocol
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator

WATCHDOG = 0.1  # s, EmulatorSettings' default and the protocol's "no host frame for 100 ms"


class ListLink:
    """A link that keeps what the emulator writes."""

    def __init__(self):
        self.data = bytearray()

    def write(self, data):
        self.data += data


class Bench:
    """The emulator on a bench: noise-free sensors, a hand's host frames, virtual time."""

    def __init__(self, params, **settings):
        settings = {"accel_noise": 0.0, "gyro_noise": 0.0, "gyro_bias": 0.0, "theta0": 0.0, **settings}
        self.emu = RobotEmulator(params, EmulatorSettings(**settings))
        self.link = ListLink()
        self.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR,))
        self.seq = 0
        self.now = 0.0

    def send(self, msg_type, payload=()):
        """A host frame, through the emulator's own decoder (CRC, replay), handled at self.now."""
        self.seq += 1
        for frame in self.emu.decoder.feed(protocol.encode(msg_type, self.seq, payload)):
            self.emu.handle(frame, self.now)

    def tick(self):
        """One sensor period; returns (the torque applied over it, the sensor frame's flags)."""
        self.emu._tick(self.link, self.now, self.now + self.emu.dt)
        applied = self.emu.plant.get_input_port().Eval(self.emu.context).copy()
        frames = self.decoder.feed(bytes(self.link.data))
        self.link.data.clear()
        assert len(frames) == 1
        self.now += self.emu.dt
        return applied, frames[0].payload[-1]


@pytest.fixture
def bench(params):
    return Bench(params)


def test_watchdog_zeroes_the_torque_and_raises_the_flag_within_the_watchdog_time(bench):
    emu = bench.emu
    assert emu.settings.watchdog == WATCHDOG
    bench.send(protocol.ARM)
    last_command = None
    for _ in range(10):  # commands every period: applied, no flag
        bench.send(protocol.TORQUE, (0.05, -0.05))
        last_command = bench.now
        applied, flags = bench.tick()
        assert applied.tolist() == pytest.approx([0.05, -0.05]) and not flags & protocol.FLAG_WATCHDOG
        assert flags & protocol.FLAG_ARMED
    # commands stop: the torque is held while now - last <= watchdog, zero after it
    tripped_at = None
    while bench.now < last_command + 3 * WATCHDOG:
        started = bench.now
        applied, flags = bench.tick()
        if started - last_command > WATCHDOG + 1e-9:  # (exactly at the limit, rounding decides)
            assert applied.tolist() == [0.0, 0.0], started - last_command
            assert flags & protocol.FLAG_WATCHDOG, started - last_command
            tripped_at = started if tripped_at is None else tripped_at
        elif started - last_command < WATCHDOG - 1e-9:
            assert applied.tolist() == pytest.approx([0.05, -0.05]), started - last_command
            assert not flags & protocol.FLAG_WATCHDOG
    print(f"watchdog: zero torque from {tripped_at - last_command:.3f} s after the last command "
          f"(watchdog {WATCHDOG} s, sensor period {emu.dt} s)")
    assert WATCHDOG - 1e-9 < tripped_at - last_command <= WATCHDOG + emu.dt + 1e-9


def test_heartbeats_feed_the_watchdog(bench):
    """HEARTBEAT is a host frame too: it keeps the watchdog quiet (the held torque stays)."""
    bench.send(protocol.ARM)
    bench.send(protocol.TORQUE, (0.02, 0.02))
    for k in range(100):  # 0.5 s of heartbeats only
        if k % 2 == 0:
            bench.send(protocol.HEARTBEAT)
        applied, flags = bench.tick()
        assert not flags & protocol.FLAG_WATCHDOG and applied.tolist() == pytest.approx([0.02, 0.02]), k


def test_watchdog_before_any_command_and_while_disarmed(bench):
    """Never armed: zero torque and no WATCHDOG flag (the flag is for an armed robot
    whose host went quiet); armed but no command since ARM beyond the watchdog: tripped."""
    for _ in range(30):
        applied, flags = bench.tick()
        assert applied.tolist() == [0.0, 0.0] and flags == 0
    bench.send(protocol.ARM)
    armed_at = bench.now
    while bench.now <= armed_at + WATCHDOG + 2 * bench.emu.dt:
        started = bench.now
        applied, flags = bench.tick()
        assert applied.tolist() == [0.0, 0.0]  # only a TORQUE moves the wheels
        quiet = started - armed_at
        if abs(quiet - WATCHDOG) > 1e-9:  # (exactly at the limit, rounding decides)
            assert bool(flags & protocol.FLAG_WATCHDOG) == (quiet > WATCHDOG), quiet


def test_watchdog_stops_the_wheels_in_the_physics(params):
    """Zero torque is really what the plant gets: after the watchdog, the robot whose host
    stopped moves as the same robot with the motors off from the same state."""
    from twabr_drake.model.plant import set_initial_state

    bench = Bench(params)
    bench.send(protocol.ARM)
    bench.send(protocol.TORQUE, (0.02, 0.02))
    while bench.now <= WATCHDOG + bench.emu.dt:
        bench.tick()
    reference = Bench(params)  # the same robot, motors off
    reference.emu.ever_armed = True
    set_initial_state(reference.emu.plant, reference.emu.context, bench.emu.state())
    assert np.any(bench.emu.state() != 0)
    for _ in range(10):
        assert bench.tick()[0].tolist() == [0.0, 0.0]
        reference.tick()
    # the same equations from the same state; only the integrators' step histories differ
    np.testing.assert_allclose(bench.emu.state(), reference.emu.state(), rtol=0, atol=1e-6)


def test_torque_only_while_armed_and_never_later(bench):
    bench.send(protocol.TORQUE, (0.1, 0.1))  # disarmed: ignored
    applied, _ = bench.tick()
    assert applied.tolist() == [0.0, 0.0]
    bench.send(protocol.ARM)  # arming does not apply the torque received before it
    applied, flags = bench.tick()
    assert applied.tolist() == [0.0, 0.0] and flags & protocol.FLAG_ARMED
    bench.send(protocol.TORQUE, (0.03, 0.04))
    applied, _ = bench.tick()
    assert applied.tolist() == pytest.approx([0.03, 0.04])
    bench.send(protocol.DISARM)
    applied, flags = bench.tick()
    assert applied.tolist() == [0.0, 0.0] and not flags & protocol.FLAG_ARMED
    bench.send(protocol.TORQUE, (0.1, 0.1))  # disarmed again: ignored, and not kept for the next ARM
    bench.tick()
    bench.send(protocol.ARM)
    applied, _ = bench.tick()
    assert applied.tolist() == [0.0, 0.0]


@pytest.mark.parametrize("command, expected", [
    ((5.0, -5.0), "limit"),
    ((float("nan"), 0.01), (0.0, 0.01)),
    ((float("inf"), float("-inf")), (0.0, 0.0)),
])
def test_commands_are_clipped_and_non_finite_is_zero(bench, params, command, expected):
    if expected == "limit":
        expected = (params.torque_limit, -params.torque_limit)
    bench.send(protocol.ARM)
    bench.send(protocol.TORQUE, command)
    applied, _ = bench.tick()
    assert applied.tolist() == pytest.approx(list(expected), abs=1e-7)  # float32 on the wire
    assert np.all(np.abs(applied) <= params.torque_limit)


def test_a_replayed_arm_after_disarm_does_not_rearm(bench):
    """The emulator's decoder drops a frame whose seq is not newer (replay on one connection)."""
    arm = protocol.encode(protocol.ARM, 50)
    for frame in bench.emu.decoder.feed(arm):
        bench.emu.handle(frame, bench.now)
    assert bench.emu.armed
    bench.seq = 50
    bench.send(protocol.DISARM)
    assert not bench.emu.armed
    assert bench.emu.decoder.feed(arm) == []  # the replay is dropped
    assert not bench.emu.armed


def test_sensor_frames_read_the_true_state(params):
    """Noise-free, the emulator's IMU reads the model of sensing.py: a = (-g sin theta, 0, g cos theta)
    at rest, within the int16 quantization."""
    bench = Bench(params, theta0=0.3)
    bench.emu._tick(bench.link, 0.0, bench.emu.dt)
    (frame,) = bench.decoder.feed(bytes(bench.link.data))
    _, enc_r, enc_l, ax, ay, az, gx, gy, gz, flags = frame.payload
    lsb = protocol.ACCEL_LSB_PER_MS2
    assert ax / lsb == pytest.approx(-params.g * math.sin(0.3), abs=1 / lsb)
    assert az / lsb == pytest.approx(params.g * math.cos(0.3), abs=1 / lsb)
    assert (enc_r, enc_l, ay, gx, gy, gz, flags) == (0, 0, 0, 0, 0, 0, 0)
