"""Issue 23's done-when: with the emulator's latency anywhere from 0 to 0.2 s, `twabr run`
(run_on_robot) with the default observer design either balances or ends with a latency
fault (or refuses to arm) before |theta| exceeds 0.2 rad. In lockstep: the latency is
counted in robot time, so the sweep is the same on any machine."""

import csv
import queue
import re
import threading

import numpy as np
import pytest

from twabr_drake.hardware.driver import FAULT_ARM, FAULT_LATENCY, FAULT_STALE, NO_FAULT, ArmRefused
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp
from twabr_drake.hardware.run import run_on_robot

LATENCY_FAULTS = (FAULT_LATENCY, FAULT_STALE, FAULT_ARM)


def lockstep_robot(params, path, **settings):
    emulator = RobotEmulator(params, EmulatorSettings(max_time=60.0, **settings), truth_path=path)
    lines = queue.Queue()
    thread = threading.Thread(target=serve_tcp, args=(emulator, "127.0.0.1:0", lines.put, True), daemon=True)
    thread.start()
    return re.search(r"socket://\S+", lines.get(timeout=30)).group(0), thread


@pytest.mark.parametrize("latency", [0, 0.005, 0.01, 0.02, 0.03, 0.05, 0.08, 0.1, 0.15, 0.2])
def test_any_latency_balances_or_ends_in_a_latency_fault(params, tmp_path, latency):
    url, thread = lockstep_robot(params, tmp_path / "truth.csv", latency=latency)
    try:
        result = run_on_robot(url, params, duration=4.0, lockstep=True)
        refused = None
    except ArmRefused as err:
        result, refused = None, str(err)
    thread.join(30)
    with open(tmp_path / "truth.csv") as f:
        truth = list(csv.DictReader(f))
    theta = np.array([float(r["theta"]) for r in truth])
    armed = np.array([r["armed"] == "1" for r in truth])
    # while the loop ran: the emulator's physics run on after the robot stops (zero torque, and a robot
    # without a controller falls: issue 31's honest truth), which is not the loop's doing
    ran = theta[:np.flatnonzero(armed)[-1] + 1] if armed.any() else theta
    print(f"latency {latency}: {'refused: ' + refused if refused else result.message}, "
          f"max |theta| {np.max(np.abs(ran)):.3f} rad while armed")
    assert np.max(np.abs(ran)) < 0.2
    if refused is not None:
        assert "measured delay" in refused and not armed.any()
    elif result.fault == NO_FAULT:
        assert np.max(np.abs(theta[armed][-100:])) < 0.05  # balanced to the end
    else:
        assert result.fault in LATENCY_FAULTS, result.message
    if latency >= 0.02:  # beyond what the design tolerates (20 ms, with the 5 ms resolution): never run on
        assert refused is not None or result.fault in LATENCY_FAULTS
