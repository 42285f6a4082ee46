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


def test_bench_applied_is_what_the_plant_gets(bench):
    bench.send(protocol.ARM)
    bench.send(protocol.TORQUE, (0.01, -0.02))
    applied, _ = bench.tick()
    np.testing.assert_array_equal(bench.emu.applied, applied)


@pytest.mark.parametrize("name, flag", [("fell", protocol.FLAG_FELL), ("watchdog", protocol.FLAG_WATCHDOG)])
def test_injected_flags_are_raised_from_their_time_and_only_theirs(params, name, flag):
    """--raise-flag NAME:T: from robot time T on (T itself included), that flag and no other."""
    other = protocol.FLAG_WATCHDOG if flag == protocol.FLAG_FELL else protocol.FLAG_FELL
    at_start = Bench(params, raise_flags=((name, 0.0),))  # from the very first period
    at_start.send(protocol.ARM)
    at_start.send(protocol.TORQUE, (0.01, 0.01))
    applied, flags = at_start.tick()
    assert flags & flag and not flags & other
    assert applied.tolist() == [0.0, 0.0]  # a robot that fell or tripped applies no torque
    later = Bench(params, raise_flags=((name, 0.05),))
    later.send(protocol.ARM)
    seen = []
    while later.now < 0.1:
        later.send(protocol.TORQUE, (0.01, 0.01))
        started = later.now
        _, flags = later.tick()
        seen.append((started, bool(flags & flag), bool(flags & other)))
    assert all(raised == (started >= 0.05 - 1e-9) for started, raised, _ in seen if abs(started - 0.05) > 1e-9)
    assert not any(o for *_, o in seen)


def test_a_fall_is_detected_and_the_robot_stays_down(params):
    """Armed, kept alive by heartbeats, no torque: from 0.3 rad it falls past pi/2; the FELL
    flag is set and the emulation of this robot stops (its state no longer changes)."""
    bench = Bench(params, theta0=0.3)
    bench.send(protocol.ARM)
    for _ in range(400):  # 2 s
        bench.send(protocol.HEARTBEAT)
        _, flags = bench.tick()
        if flags & protocol.FLAG_FELL:
            break
    assert flags & protocol.FLAG_FELL and bench.emu.fell
    assert abs(bench.emu.state()[4]) > math.pi / 2
    frozen = bench.emu.state().copy()
    for _ in range(5):
        bench.send(protocol.HEARTBEAT)
        _, flags = bench.tick()
        assert flags & protocol.FLAG_FELL
    np.testing.assert_array_equal(bench.emu.state(), frozen)


def test_v2_host_frames_switch_the_robot_to_v2_and_are_acknowledged(bench):
    """A v2 ARM (mode host) arms and is acknowledged: the robot then speaks v2 (SENSOR with
    ack_seq, ACK_VALID); a v2 ARM in onboard mode is not acted on here (not emulated)."""
    bench.emu.decoder = protocol.FrameDecoder(accept=protocol.MESSAGE_TYPES)
    bench.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR,))
    _, flags = bench.tick()
    assert flags == 0
    for frame in bench.emu.decoder.feed(protocol.encode(protocol.ARM, 5, (protocol.MODE_ONBOARD,), protocol.V2)):
        bench.emu.handle(frame, bench.now)
    assert not bench.emu.armed
    for frame in bench.emu.decoder.feed(protocol.encode(protocol.ARM, 6, (protocol.MODE_HOST,), protocol.V2)):
        bench.emu.handle(frame, bench.now)
    assert bench.emu.armed
    bench.emu._tick(bench.link, bench.now, bench.now + bench.emu.dt)
    (frame,) = bench.decoder.feed(bytes(bench.link.data))
    assert frame.version == protocol.V2
    flags, ack = frame.payload[-2], frame.payload[-1]
    assert flags & protocol.FLAG_ARMED and flags & protocol.FLAG_ACK_VALID and ack == 6


def test_a_v1_host_keeps_v1_frames(bench):
    bench.send(protocol.ARM)
    bench.emu._tick(bench.link, bench.now, bench.now + bench.emu.dt)
    (frame,) = bench.decoder.feed(bytes(bench.link.data))
    assert frame.version == protocol.V1 and not frame.payload[-1] & protocol.FLAG_ACK_VALID


def test_the_link_cut_counts_from_the_hosts_first_frame(params):
    bench = Bench(params, disconnect_after=0.5)
    assert not bench.emu._cut(10.0)  # no host frame yet: nothing to count from
    bench.now = 1.0
    bench.send(protocol.HEARTBEAT)
    bench.now = 2.0
    bench.send(protocol.HEARTBEAT)  # a later frame does not restart the count
    assert not bench.emu._cut(1.49) and bench.emu._cut(1.5)


def test_step_advances_one_sensor_period_or_to_until(params):
    emu = RobotEmulator(params, EmulatorSettings(theta0=0.0))
    emu.ever_armed = True
    dt = emu.dt
    emu.step(0.0)
    assert emu.t == pytest.approx(dt, abs=1e-15) and emu.context.get_time() == pytest.approx(dt, abs=1e-12)
    emu.step(0.0, until=emu.t + 0.1)  # a stall: the robot clock keeps wall time
    assert emu.t == pytest.approx(dt + 0.1, abs=1e-12) and emu.context.get_time() == pytest.approx(dt + 0.1, abs=1e-12)
    before = emu.t
    emu.step(0.0, until=before - 0.05)  # never backwards, never less than one period
    assert emu.t == pytest.approx(before + dt, abs=1e-12)


def test_watchdog_flag_lasts_until_the_next_arm_or_disarm(bench):
    """The watchdog disarms and keeps WATCHDOG set; DISARM (the host acknowledging) and ARM clear it."""
    for clear in (protocol.DISARM, protocol.ARM):
        bench.send(protocol.ARM)
        bench.send(protocol.TORQUE, (0.01, 0.01))
        quiet_from = bench.now
        while bench.now <= quiet_from + WATCHDOG + 2 * bench.emu.dt:
            _, flags = bench.tick()
        assert flags & protocol.FLAG_WATCHDOG
        bench.send(clear)
        applied, flags = bench.tick()
        assert not flags & protocol.FLAG_WATCHDOG, clear
        assert applied.tolist() == [0.0, 0.0]
        if clear == protocol.DISARM:
            bench.send(protocol.HEARTBEAT)
