# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 8. From the simulated diagram to the robot
#
# "To implement the control method on the hardware" (lab 3.2) the very diagram
# verified in simulation runs with a `HardwareDriver` in the plant's place: it
# has the plant's ports (`torque` in, `state` and `measurement` out) and talks
# to the robot over a serial link (`docs/protocol.md`). Here the robot is the
# emulator, `twabr robot-emulator`: the nonlinear plant in real time behind the
# robot side of the protocol.

# %%
import csv
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from twabr_drake.hardware.run import run_on_robot, run_options
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import simulate_closed_loop

params = load_params()
options = run_options("observer", params)  # the observer on the driver's measurement

# %% [markdown]
# ## 1. In simulation

# %%
sim = simulate_closed_loop(params, options, theta0=0.02, duration=3.0)
print("simulated: max |theta| = %.4f rad" % sim.metrics["max_abs_theta"])

# %% [markdown]
# ## 2. On the emulator
# Start it on a free local port; it prints the URL to connect to.

# %%
truth = Path(tempfile.mkdtemp()) / "truth.csv"  # the emulator's true state, to check what really happened
emulator = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", "robot-emulator", "--listen", "127.0.0.1:0",
                             "--theta0", "0.02", "--max-time", "60", "--truth", str(truth)],
                            stdout=subprocess.PIPE, text=True)
url = re.search(r"socket://\S+", emulator.stdout.readline()).group(0)
print("robot at", url)

# %% [markdown]
# The one line that changes: the plant becomes the driver.
#
#     loop = build_closed_loop(params, options)                                   # simulation
#     loop = build_closed_loop(params, options, plant=HardwareDriver(url, params))  # robot
#
# `run_on_robot` does that, calibrates the gyro, arms, runs in real time and disarms.

# %%
try:
    start = time.time()
    result = run_on_robot(url, params, "observer", duration=3.0)
    print(f"ran {result.t_end:.2f} s in {time.time() - start:.2f} s of wall time; fault: {result.message}")
finally:
    emulator.wait(10)
print(emulator.stdout.read())
assert result.fault == 0
with open(truth) as f:
    theta = np.array([float(r["theta"]) for r in csv.DictReader(f) if r["armed"] == "1"])
print("on the emulator: max |theta| = %.4f rad (true state)" % np.max(np.abs(theta)))
assert np.max(np.abs(theta)) < 0.05

# %% [markdown]
# ## 3. On the real robot
# Flash firmware that speaks `docs/protocol.md`, then
#
#     twabr run --port /dev/ttyUSB0 --controller observer --duration 30 --log run.csv
#
# Faults (no sensor frames, CRC bursts, too much tilt, a lost link) end in zero
# torque and a disarmed robot. Try them on the emulator:
#
#     twabr robot-emulator --listen 127.0.0.1:5555 --drop 0.1 --corrupt 0.05
#     twabr robot-emulator --listen 127.0.0.1:5555 --disconnect-after 2

# %% [markdown]
# ## Try it
# The loop on the robot is the simulated one: check a design in simulation
# first, here with the sensors' noise and one sample of actuation delay.

# %%
from twabr_drake.model.sensors import SensorNoise  # noqa: E402
from twabr_drake.simulation.closed_loop import LoopOptions  # noqa: E402

controller_try = "observer"  # try "pole" or "mpc"
check = simulate_closed_loop(params, LoopOptions(controller_try, noise=SensorNoise(), delay=True), theta0=0.02,
                             duration=3.0)
print(f"{controller_try} with noise and a 1-sample delay: max |theta| {check.metrics['max_abs_theta']:.4f} rad, "
      f"fell: {check.metrics['fell']}")
