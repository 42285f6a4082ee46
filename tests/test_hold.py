"""A lost link never drops a robot that can hold (issue 31's done-when), in real time.

The emulated robot runs the firmware core built with the generated observer controller
(``twabr robot-emulator --firmware --controller-dir gen``), both ends ask for real-time
priority (``--realtime``; granted to root, as on the CI machine), and the host is killed
(``kill -9``) or stopped for 2 s (SIGSTOP, then SIGCONT) once the robot balances. The truth
(the emulator's physics, which run on after the host leaves) must stay within HOLD_TILT of
upright and HOLD_DRIFT of where the robot was for 10 s. A robot without a controller is
also run, to show the truth is honest: it falls, and the emulator says when.
"""

from __future__ import annotations

import csv
import json
import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import REPO, run_cli
from twabr_drake.hardware import firmware_core

if firmware_core.compiler_missing():
    pytest.skip(f"no firmware in the loop: {firmware_core.compiler_missing()}", allow_module_level=True)

TWABR = [sys.executable, "-m", "twabr_drake.cli"]
HOLD_TILT = 0.2  # rad
HOLD_DRIFT = 0.2  # m
AFTER = 10.0  # s of robot time judged after the host was lost
BALANCING = 6.0  # s of the run before the host is lost (0.5 s of calibration first)


@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    run_cli("codegen", "--controller", "observer", "--precision", "single", "--output", out, check=True)
    return out


def start_emulator(tmp_path, gen=None):
    flags = ["--firmware"] + (["--controller-dir", str(gen)] if gen else [])
    emu = subprocess.Popen([*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", *flags, "--realtime",
                            "--run-out", str(AFTER + 2), "--max-time", "120", "--truth", str(tmp_path / "truth.csv")],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=REPO)
    for line in emu.stdout:
        m = re.search(r"listening on (socket://\S+)", line)
        if m:
            return emu, m.group(1)
    raise AssertionError("the emulator did not start")


def start_run(url, tmp_path, *flags):
    return subprocess.Popen([*TWABR, "run", "--port", url, "--realtime", "--duration", "30", "--json", *flags],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def truth(tmp_path):
    with open(tmp_path / "truth.csv") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def robot_time_now(tmp_path) -> float:
    try:
        with open(tmp_path / "truth.csv") as f:
            last = f.readlines()[-1]
        return float(last.split(",")[0])
    except (OSError, IndexError, ValueError):
        return 0.0


def wait_robot_time(tmp_path, t, proc, timeout=120):
    end = time.monotonic() + timeout
    while robot_time_now(tmp_path) < t:
        assert proc.poll() is None, f"the run ended early: {proc.stderr.read()}"
        assert time.monotonic() < end, "the robot's time did not advance"
        time.sleep(0.05)


def finish(emu, timeout=120):
    out, _ = emu.communicate(timeout=timeout)
    return out


def judge_hold(tmp_path, t_lost, emu_out, left_holding=True):
    tr = truth(tmp_path)
    after = (tr["t"] >= t_lost) & (tr["t"] <= t_lost + AFTER)
    at = np.argmin(np.abs(tr["t"] - t_lost))
    assert tr["t"][-1] >= t_lost + AFTER, f"the truth ends at {tr['t'][-1]:.2f} s:\n{emu_out}"
    tilt = np.max(np.abs(tr["theta"][after]))
    drift = np.max(np.abs(tr["x"][after] - tr["x"][at]))
    print(f"lost at {t_lost:.2f} s: max |theta| {tilt:.4f} rad, drift {drift:.4f} m over {AFTER} s")
    assert tilt < HOLD_TILT and drift < HOLD_DRIFT, emu_out
    assert not np.any(tr["fell"][after]), emu_out
    if left_holding:  # else the run's own DISARM ended it: then the robot falls, as the truth shows
        assert "the robot upright" in emu_out and "holding (HOLD)" in emu_out, emu_out


@pytest.mark.parametrize("mode", ["onboard", "host"])
def test_the_host_killed_the_robot_holds_its_position(tmp_path, gen, mode):
    emu, url = start_emulator(tmp_path, gen)
    run = start_run(url, tmp_path, *(["--onboard"] if mode == "onboard" else ["--controller", "observer"]))
    wait_robot_time(tmp_path, BALANCING, run)
    t_lost = robot_time_now(tmp_path)
    run.kill()
    run.wait(timeout=30)
    out = finish(emu)
    judge_hold(tmp_path, t_lost, out)


@pytest.mark.parametrize("mode", ["onboard", "host"])
def test_the_host_stopped_for_2_s_the_robot_holds_and_onboard_goes_on(tmp_path, gen, mode):
    emu, url = start_emulator(tmp_path, gen)
    run = start_run(url, tmp_path, "--duration", str(BALANCING + AFTER + 1),
                    *(["--onboard"] if mode == "onboard" else ["--controller", "observer"]))
    wait_robot_time(tmp_path, BALANCING, run)
    t_lost = robot_time_now(tmp_path)
    os.kill(run.pid, signal.SIGSTOP)
    time.sleep(2.0)
    os.kill(run.pid, signal.SIGCONT)
    stdout, stderr = run.communicate(timeout=120)
    report = json.loads(stdout)
    if mode == "onboard":  # a stall of the host is no fault here: reported, and the run goes on to its end
        assert run.returncode == 0, stderr
        stall = report["stalls"][0]
        assert stall["held"] and 1.5 < stall["duration"] < 3.0, report["stalls"]
        assert "the link stalled" in stderr and "held its position" in stderr
    else:  # host mode cannot go on without its loop, but leaves the robot holding, not dropped
        assert run.returncode == 3 and report["left_holding"] and report["robot_holding"] is True, stderr
        assert "holds its position on its own controller" in stderr and "robot disarmed" not in stderr
    out = finish(emu)
    judge_hold(tmp_path, t_lost, out, left_holding=mode == "host")


def test_a_robot_without_a_controller_falls_and_the_truth_shows_it(tmp_path):
    """Only the computer can balance it: its watchdog zeroes the torque (the safe state), and the
    emulator's physics run on until it lies on the floor: the truth and the summary say so."""
    emu, url = start_emulator(tmp_path)
    run = start_run(url, tmp_path, "--controller", "observer")
    wait_robot_time(tmp_path, BALANCING, run)
    t_lost = robot_time_now(tmp_path)
    run.kill()
    run.wait(timeout=30)
    out = finish(emu)
    tr = truth(tmp_path)
    assert tr["fell"][-1] == 1 and abs(tr["theta"][-1]) > 1.5, out
    stopped = tr["t"][np.flatnonzero(tr["armed"] == 1)[-1]]
    assert t_lost < stopped < t_lost + 0.5 and tr["t"][-1] < stopped + 5.0 + 0.1
    m = re.search(r"the robot fell at t = ([\d.]+) s", out)
    assert m and float(m.group(1)) == pytest.approx(tr["t"][-1], abs=0.02), out
