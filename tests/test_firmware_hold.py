"""HOLD, not drop (issue 31): a lost host leaves a robot built with a controller balancing in place.

The C core in virtual time, with the generated-controller test double (its torque is
GAIN * (pitch rate - bias) + REF_GAIN * reference, so a frozen reference shows in the torque).
The rules are docs/protocol.md's *Lost host: HOLD*: after ``watchdog`` without an accepted host
frame, armed, the robot's controller runs on with the reference frozen where the robot is
(HOLD); a REFERENCE or an ARM resumes, a DISARM, a fall, a sensor fault or ``hold_timeout``
stops; built without a controller, the watchdog zeroes the torque and disarms, as before.
"""

import pytest

from test_firmware_core import GAIN, LIMIT, REF_GAIN, TEST_DOUBLE, UPRIGHT, Host, robot_frames
from twabr_drake.hardware import firmware_core, protocol

WATCHDOG_US = 100_000


def core(hold_timeout_s=0.0, controller=True):
    fw = firmware_core.FirmwareCore(torque_limit=LIMIT, controller_dir=TEST_DOUBLE if controller else None,
                                    calib_samples=10, hold_timeout_s=hold_timeout_s)
    fw.set_sensors(0, 0, *UPRIGHT)
    for k in range(10):  # at rest before ARM: the calibration samples
        fw.sample(k * 5000)
    fw.take_output()
    return fw


def onboard_armed(fw, reference=(0.3, 0.0)):
    host = Host(fw, protocol.V2)
    host.send(protocol.ARM, (protocol.MODE_ONBOARD,), now_us=50_000)
    host.send(protocol.REFERENCE, reference, now_us=50_000)
    fw.sample(50_000)
    return host


def test_a_silent_host_in_onboard_mode_is_a_hold_with_the_reference_frozen():
    fw = core()
    onboard_armed(fw)
    assert fw.torque[0] == pytest.approx(min(REF_GAIN * 0.3, LIMIT))
    assert fw.flags & protocol.FLAG_CAN_HOLD
    t = 50_000
    while t <= 50_000 + WATCHDOG_US:  # the host is silent; the robot samples on
        t += 5000
        fw.sample(t)
    assert fw.armed and fw.onboard and fw.holding and not fw.watchdog_tripped
    assert fw.flags & protocol.FLAG_HOLD
    out = fw.sample(t + 5000) + fw.sample(t + 10_000)  # a controller period: the double's frozen reference is 0
    assert fw.torque.tolist() == pytest.approx([0.0, 0.0], abs=1e-9)  # upright, no rate: the hold's torque
    telemetry = [f for f in robot_frames(out) if f.type == protocol.TELEMETRY]
    assert telemetry and telemetry[-1].payload[-2] & protocol.FLAG_HOLD
    # an hour later it still holds (no hold_timeout): only a fall, a DISARM or a sensor fault stop it
    fw.poll(t + 3_600_000_000 % 2**31)
    assert fw.armed and fw.holding


def test_the_host_returns_with_a_reference_and_the_hold_ends():
    fw = core()
    host = onboard_armed(fw)
    fw.poll(50_000 + WATCHDOG_US + 1)
    assert fw.holding
    host.send(protocol.REFERENCE, (0.1, 0.0), now_us=200_000)
    assert not fw.holding and fw.armed and fw.onboard
    fw.sample(200_000)
    fw.sample(205_000)
    assert fw.torque[0] == pytest.approx(REF_GAIN * 0.1)  # the host's reference again


@pytest.mark.parametrize("stop", ["disarm", "fell", "sensor_fault", "hold_timeout"])
def test_a_hold_stops_only_on_a_disarm_a_fall_a_sensor_fault_or_its_timeout(stop):
    fw = core(hold_timeout_s=0.5 if stop == "hold_timeout" else 0.0)
    host = onboard_armed(fw)
    fw.poll(50_000 + WATCHDOG_US + 1)
    assert fw.holding
    t = 300_000
    if stop == "disarm":
        host.send(protocol.DISARM, now_us=t)
    elif stop == "fell":
        fw.set_hal_flags(fell=True)
    elif stop == "sensor_fault":
        fw.set_hal_flags(watchdog=True)
    else:
        fw.poll(t)
        assert fw.holding  # 0.15 s into the hold: on
        t = 50_000 + WATCHDOG_US + 1 + 500_001
    fw.poll(t)
    assert not fw.armed and not fw.holding and fw.torque.tolist() == [0.0, 0.0]
    assert fw.watchdog_tripped == (stop in ("sensor_fault", "hold_timeout"))


def test_host_mode_with_a_controller_tracks_and_hands_a_lost_host_to_it():
    fw = core()
    host = Host(fw, protocol.V2)
    host.send(protocol.ARM, (protocol.MODE_HOST,), now_us=50_000)
    host.send(protocol.TORQUE, (0.1, 0.1), now_us=50_000)
    fw.sample(50_000)
    fw.sample(55_000)
    assert fw.armed and not fw.onboard and fw.torque.tolist() == pytest.approx([0.1, 0.1])
    assert fw.flags & protocol.FLAG_CAN_HOLD and not fw.holding
    fw.poll(50_000 + WATCHDOG_US + 1)  # the host is lost: its torque no more, the robot's controller
    assert fw.armed and fw.onboard and fw.holding and not fw.watchdog_tripped
    fw.sample(160_000)
    fw.sample(165_000)
    assert fw.torque.tolist() == pytest.approx([0.0, 0.0], abs=1e-9)  # the double: upright, frozen at 0
    host.send(protocol.ARM, (protocol.MODE_HOST,), now_us=170_000)  # the host is back: host mode again
    assert fw.armed and not fw.onboard and not fw.holding
    host.send(protocol.TORQUE, (-0.05, 0.05), now_us=171_000)
    assert fw.torque.tolist() == pytest.approx([-0.05, 0.05])


def test_without_a_controller_a_lost_host_still_zeroes_the_torque_and_disarms():
    """Only the computer can balance this robot: zero torque is its safe state."""
    fw = core(controller=False)
    host = Host(fw, protocol.V2)
    host.send(protocol.ARM, (protocol.MODE_HOST,), now_us=50_000)
    host.send(protocol.TORQUE, (0.1, 0.1), now_us=50_000)
    assert not fw.flags & protocol.FLAG_CAN_HOLD
    fw.poll(50_000 + WATCHDOG_US + 1)
    assert not fw.armed and not fw.holding and fw.watchdog_tripped and fw.torque.tolist() == [0.0, 0.0]
