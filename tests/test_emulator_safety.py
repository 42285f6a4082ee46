"""The emulator's safety rules that its surviving mutants showed unasserted (issue 24), in
virtual time on test_emulator_watchdog's bench: the watchdog disarms (docs/protocol.md:
"no host frame for 100 ms zeroes the torque, sets WATCHDOG and disarms"), its time is
a bound not reached at equality, and a stepper robot past its pull-out torque says so
(STEPS_LOST, bit 5).
"""

import numpy as np
import pytest
from conftest import REPO
from test_emulator_watchdog import WATCHDOG, Bench, ListLink

from twabr_drake.hardware import protocol
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator
from twabr_drake.model.robot_file import load_robot

STEPPER_FILE = REPO / "models" / "balancebug_stepper.yaml"


def test_the_watchdog_disarms_and_a_late_torque_never_moves_the_wheels(params):
    """After the watchdog: not ARMED in the SENSOR flags, and TORQUE frames that come late
    (without a new ARM) are ignored: zero torque on the wheels, period after period."""
    bench = Bench(params)
    bench.send(protocol.ARM)
    bench.send(protocol.TORQUE, (0.05, -0.05))
    quiet_from = bench.now
    while bench.now <= quiet_from + WATCHDOG + 2 * bench.emu.dt:
        applied, flags = bench.tick()
    assert flags & protocol.FLAG_WATCHDOG and not flags & protocol.FLAG_ARMED
    assert applied.tolist() == [0.0, 0.0] and bench.emu.armed is False
    for _ in range(20):  # the host comes back without ARM: its commands move nothing
        bench.send(protocol.TORQUE, (0.05, -0.05))
        applied, flags = bench.tick()
        assert applied.tolist() == [0.0, 0.0] and not flags & protocol.FLAG_ARMED
    bench.send(protocol.ARM)  # only a new ARM does
    bench.send(protocol.TORQUE, (0.05, -0.05))
    applied, flags = bench.tick()
    assert applied.tolist() == pytest.approx([0.05, -0.05]) and flags & protocol.FLAG_ARMED


def test_the_watchdog_time_is_a_bound_not_reached_at_equality(params):
    """A host frame at 1.0 s and a watchdog of 0.125 s (exact in binary): at 1.125 s the
    command still holds, a hair after it the watchdog has tripped (zero torque, WATCHDOG)."""
    emu = RobotEmulator(params, EmulatorSettings(watchdog=0.125, theta0=0.0))
    for seq, (msg_type, payload) in enumerate(((protocol.ARM, ()), (protocol.TORQUE, (0.05, 0.05))), start=1):
        for frame in emu.decoder.feed(protocol.encode(msg_type, seq, payload)):
            emu.handle(frame, 1.0)
    assert emu._applied_torque(1.125).tolist() == pytest.approx([0.05, 0.05]) and not emu.watchdog_tripped
    assert emu._applied_torque(1.125 + 1e-9).tolist() == [0.0, 0.0] and emu.watchdog_tripped
    assert not emu.status_flags() & protocol.FLAG_ARMED and emu.status_flags() & protocol.FLAG_WATCHDOG


def _stepper_bench(scale):
    robot = load_robot(STEPPER_FILE)
    bench = Bench.__new__(Bench)  # the bench, with the stepper robot's actuator in front of the plant
    bench.emu = RobotEmulator(robot.params, EmulatorSettings(accel_noise=0.0, gyro_noise=0.0, gyro_bias=0.0,
                                                             theta0=0.0, pullout_scale=scale),
                              actuator=robot.actuator)
    bench.link, bench.seq, bench.now = ListLink(), 0, 0.0
    bench.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR,))
    return bench


def test_a_stepper_past_its_pullout_torque_reports_steps_lost():
    """A stepper robot with 0.3 of its pull-out torque, commanded its largest acceleration:
    its rotors slip; from the first lost step every SENSOR frame has STEPS_LOST, never
    before, and the count only grows. A gentle command loses none."""
    bench = _stepper_bench(0.3)
    limit = bench.emu.command_limit
    bench.send(protocol.ARM)
    lost, flags_seen = [], []
    for _ in range(40):
        bench.send(protocol.TORQUE, (limit, limit))
        _, flags = bench.tick()
        lost.append(bench.emu.lost_steps)
        flags_seen.append(bool(flags & protocol.FLAG_STEPS_LOST))
    assert lost[-1] > 0 and np.all(np.diff(lost) >= 0)
    assert flags_seen == [n > 0 for n in lost]
    gentle = _stepper_bench(1.0)
    gentle.send(protocol.ARM)
    for _ in range(20):
        gentle.send(protocol.TORQUE, (0.01 * limit, 0.01 * limit))
        _, flags = gentle.tick()
        assert not flags & protocol.FLAG_STEPS_LOST
    assert gentle.emu.lost_steps == 0
