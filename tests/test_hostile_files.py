"""Issue 31, item 5: the hostile cases a tester found in files and numbers, each handled:
a truncated gains file, a log from another robot, a K_t of 1e-300, a 1 GiB log, the robot
file's comments after --write-patched, the clock-drift tolerance, the sample-time message.
Each is a file (or a fake robot in virtual time, for the clock) and the behaviour item 5 says."""

import pytest

from test_driver import Rig
from test_link_trust import FakeRobot, armed, observer_limits
from twabr_drake.hardware.driver import FAULT, FAULT_CLOCK, NO_FAULT


# ---------------------------------------------------------------- 10. the clock-drift tolerance, symmetric

@pytest.mark.parametrize("rate, faults", [(0.95, False), (1.05, False), (0.94, True), (1.06, True)])
def test_the_clock_drift_tolerance_is_the_same_fast_or_slow(params, rate, faults):
    """A robot clock 5 % fast passed and 5 % slow faulted (issue 31): both pass now, 6 %
    either way is a fault naming which way."""
    rig = Rig(params, torque=(0.0, 0.0), limits=observer_limits(params))
    try:
        bot = FakeRobot(rig, clock_rate=rate)
        armed(rig, bot, settle=0.2)
        status = bot.run(8.0)
        if faults:
            way = "slow" if rate < 1 else "fast"
            assert status[FAULT] == FAULT_CLOCK
            assert f"the robot's clock runs 6.0 % {way} against the host's (at most 5 %)" in rig.driver.fault_message()
        else:
            assert status[FAULT] == NO_FAULT, rig.driver.fault_message()
            assert rig.driver.timing_report()["robot_clock_drift"] == pytest.approx(1 - rate, abs=1e-3)
    finally:
        rig.driver.port.close()
