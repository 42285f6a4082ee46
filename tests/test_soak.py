"""benchmarks/soak.py, short: both ends in real time (--realtime), memory sampled, a verdict (issue 31).

The 5-minute soaks beside two CPU burners are run by the command in docs/timing.md; here the
script itself is checked on a short run of each mode: exit 0, the robot upright, both ends'
memory sampled and each end saying what real-time priority it got.
"""

import json
import subprocess
import sys

import pytest

from conftest import REPO
from twabr_drake.hardware import firmware_core


@pytest.mark.parametrize("mode", ["host", "onboard"])
def test_a_short_soak_runs_both_ends_in_real_time_and_samples_memory(mode):
    if mode == "onboard" and firmware_core.compiler_missing():
        pytest.skip(firmware_core.compiler_missing())
    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "soak.py"), "--mode", mode, "--duration", "8",
                           "--json"], capture_output=True, text=True, timeout=300, cwd=REPO)
    result = json.loads(proc.stdout)
    print(result)
    assert proc.returncode == 0 and result["ok"], result
    assert result["t_end"] == pytest.approx(8.0) and result["max_abs_theta_truth"] < 0.2
    assert {"emulator", "run"} == set(result["memory"]) and all(m["first_mb"] > 10 for m in result["memory"].values())
    lines = result["realtime"]
    assert any(line.startswith("twabr run: real-time:") for line in lines)
    assert any(line.startswith("robot-emulator: real-time:") for line in lines)
