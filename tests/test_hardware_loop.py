"""The emulator and ``twabr run`` as real processes on a loopback socket, in real time.

These run on busy machines too: they assert what must hold under scheduling jitter
(the robot balances, every exit is safe and says why), not timings a loaded
computer cannot give. The timing-free checks of the link are in test_link_lockstep.py.
"""

import csv
import json
import os
import signal
import re
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import REPO

TWABR = [sys.executable, "-m", "twabr_drake.cli"]
# These test the loop's mechanics on a busy machine, not its latency budget: the
# design's (20 ms of loop delay for the observer) is tested in lockstep and virtual
# time (test_link_trust.py, test_link_latency_sweep.py); here the robot's own 0.1 s.
LOOP_LIMITS = ("--sensor-timeout", "0.1", "--max-lag", "0.1")


class Emulator:
    def __init__(self, tmp_path, *flags):
        self.truth = tmp_path / "truth.csv"
        self.out = tmp_path / "emulator.log"
        self.proc = subprocess.Popen([*TWABR, "robot-emulator", "--truth", str(self.truth), "--max-time", "60",
                                      *map(str, flags)], stdout=open(self.out, "w"), stderr=subprocess.STDOUT,
                                     cwd=REPO)
        self.where = self._wait_for(r"(socket://\S+|pty (/dev/\S+))")

    def _wait_for(self, pattern, timeout=60):
        end = time.time() + timeout
        while time.time() < end:
            m = re.search(pattern, self.out.read_text())
            if m:
                return m.group(2) or m.group(1)
            if self.proc.poll() is not None:
                raise AssertionError("emulator died: " + self.out.read_text())
            time.sleep(0.05)
        raise AssertionError("emulator did not start: " + self.out.read_text())

    def text(self):
        return self.out.read_text()

    def stop(self):
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def armed_truth(self):
        with open(self.truth) as f:
            rows = [r for r in csv.DictReader(f) if r["armed"] == "1"]
        return np.array([[float(r[k]) for k in ("t", "x", "theta")] for r in rows])


@pytest.fixture
def emulator(tmp_path):
    started = []

    def start(*flags):
        emu = Emulator(tmp_path, *flags)
        started.append(emu)
        return emu

    yield start
    for emu in started:
        emu.stop()


def run(url, tmp_path, *args, duration=5):
    log = tmp_path / "run.csv"
    proc = subprocess.Popen([*TWABR, "run", "--port", url, "--duration", str(duration), "--log", str(log), "--json",
                             *LOOP_LIMITS, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        while proc.poll() is None:
            time.sleep(0.01)
        exited = time.time()
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    with open(log) as f:
        rows = list(csv.DictReader(f))
    return proc.returncode, json.loads(out), err, rows, exited


HOST_STALL = re.compile(r"this computer (stalled|could not keep up)")


def skip_if_the_host_stalled(code, err, emu):
    """A machine too loaded for a real-time loop (the host fell behind beyond max_lag, or a stall
    held a limit exceeded): the run must then end safely and say why (exit 3, zero torque and
    DISARM sent, the robot disarmed at the end), which is checked; what the test is about
    (balance, the link's faults) cannot be seen, so it is skipped, not passed (issue 24: these
    wall-clock runs are the mechanics; the rules are tested in lockstep and virtual time)."""
    if code == 3 and HOST_STALL.search(err):
        assert "zero torque sent, robot disarmed" in err and len(err.strip().splitlines()) == 1, err
        end = time.time() + 30  # the robot's truth, once its last row is written (a pty robot runs on)
        while True:
            with open(emu.truth) as f:
                rows = list(csv.DictReader(f))
            if (rows and rows[-1]["armed"] == "0") or time.time() > end:
                break
            time.sleep(0.1)
        assert not rows or (rows[-1]["armed"] == "0" and float(rows[-1]["T_r"]) == float(rows[-1]["T_l"]) == 0)
        pytest.skip(f"the host could not keep up in real time on this machine: {err.strip()}")


def test_balances_on_the_emulator(emulator, tmp_path):
    emu = emulator("--listen", "127.0.0.1:0")
    code, report, err, rows, _ = run(emu.where, tmp_path)
    skip_if_the_host_stalled(code, err, emu)
    assert code == 0, err
    print("timing:", {k: v for k, v in report.items() if "jitter" in k or "late" in k or "age" in k})
    truth = emu.armed_truth()
    assert truth[-1, 0] - truth[0, 0] > 4.5  # it ran ~5 s of real time
    assert np.max(np.abs(truth[:, 2])) < 0.05  # the true robot balanced
    assert abs(truth[-1, 1]) < 0.05
    assert len(rows) >= 490 and {"x", "alpha", "theta", "est_theta", "command_T_r", "fault", "wall_time",
                                 "sensor_age"} <= set(rows[0])
    assert all(float(r["fault"]) == 0 for r in rows)


def test_balances_despite_dropped_and_corrupted_frames(emulator, tmp_path):
    emu = emulator("--listen", "127.0.0.1:0", "--drop", 0.1, "--corrupt", 0.05, "--seed", 3)
    code, _, err, rows, _ = run(emu.where, tmp_path)
    skip_if_the_host_stalled(code, err, emu)
    assert code == 0, err
    truth = emu.armed_truth()
    assert np.max(np.abs(truth[:, 2])) < 0.05
    last = rows[-1]
    assert float(last["crc_errors"]) + float(last["malformed"]) > 10  # the faults really happened


def test_link_cut_ends_in_zero_torque_and_a_clear_exit(emulator, tmp_path):
    emu = emulator("--listen", "127.0.0.1:0", "--disconnect-after", 2)
    code, report, err, rows, exited = run(emu.where, tmp_path)
    if "link lost" not in report.get("message", ""):
        skip_if_the_host_stalled(code, err, emu)
    assert code == 3 and "link lost" in report["message"]
    assert "fault" in err and "zero torque sent, robot disarmed" in err and len(err.strip().splitlines()) == 1
    emu.proc.wait(timeout=120)  # its physics run on after the cut (until the robot lies on the floor), then it says why
    cut = re.search(r"link cut .* at unix time ([0-9.]+), monotonic time ([0-9.]+)", emu.text())
    assert "the robot fell at t = " in emu.text()  # zero torque, no controller on board: the truth's honest end
    # caught at once (the next read or write fails), and the process is gone soon after
    assert 0 < report["fault_wall_time"] - float(cut.group(2)) < 0.5
    assert 0 < exited - float(cut.group(1)) < 10.0  # soon after (a loaded machine's pydrake exit takes seconds)
    t = np.array([float(r["t"]) for r in rows])
    assert 1.4 < t[-1] < 2.5  # 2 s after the host's first frame, which comes 0.5 s of calibration before t = 0
    fault_rows = [r for r in rows if float(r["fault"]) != 0]
    assert fault_rows and all(float(r["sent_T_r"]) == float(r["sent_T_l"]) == 0 for r in fault_rows[1:])
    assert float(rows[-1]["armed"]) == 0 and float(rows[-1]["sent_T_r"]) == 0


def test_pty_link(emulator, tmp_path):
    emu = emulator("--pty")
    assert os.path.exists(emu.where)
    code, _, err, rows, _ = run(emu.where, tmp_path, "--controller", "pole", duration=2)
    skip_if_the_host_stalled(code, err, emu)
    assert code == 0, err
    assert np.max(np.abs(emu.armed_truth()[:, 2])) < 0.05


def test_no_robot_is_a_clear_error(tmp_path):
    proc = subprocess.run([*TWABR, "run", "--port", "socket://127.0.0.1:9", "--duration", "1"], capture_output=True,
                          text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "cannot open robot link" in proc.stderr


def start_run(emu, tmp_path, *args):
    proc = subprocess.Popen([*TWABR, "run", "--port", emu.where, "--duration", "30", "--log", str(tmp_path / "run.csv"),
                             "--json", *LOOP_LIMITS, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    end = time.time() + 60
    while "host connected" not in emu.text() or emu.truth.stat().st_size < 20000:  # armed and running
        if proc.poll() == 3:  # a fault before it ran
            skip_if_the_host_stalled(proc.returncode, proc.stderr.read(), emu)
        assert time.time() < end and proc.poll() is None, emu.text()
        time.sleep(0.1)
    return proc


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT])
def test_a_stop_signal_disarms_and_keeps_the_log(emulator, tmp_path, signum):
    emu = emulator("--listen", "127.0.0.1:0")
    proc = start_run(emu, tmp_path)
    try:
        time.sleep(1.0)
        proc.send_signal(signum)
        time.sleep(0.01)
        proc.send_signal(signum)  # a second one during the shutdown cannot skip the DISARM
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    if proc.returncode == 3:  # a fault before the signal came
        skip_if_the_host_stalled(proc.returncode, err, emu)
    assert proc.returncode == 128 + signum, err
    assert f"stopped by {signal.Signals(signum).name}" in err and "robot disarmed" in err
    assert "Traceback" not in err
    assert json.loads(out)["signal"] == signal.Signals(signum).name
    emu.proc.wait(10)
    with open(emu.truth) as f:
        truth = list(csv.DictReader(f))
    assert any(r["armed"] == "1" for r in truth) and truth[-1]["armed"] == "0"  # the robot got the DISARM
    with open(tmp_path / "run.csv") as f:
        log = list(csv.DictReader(f))
    assert len(log) > 100 and float(log[-1]["t"]) > 1.0  # the log holds the run


def test_a_silent_robot_is_caught_within_the_sensor_timeout(emulator, tmp_path):
    """kill -STOP freezes the emulator: no frame arrives, the host faults within
    sensor_timeout + 2 Ts, sends zero torque and DISARM, and exits 3."""
    emu = emulator("--listen", "127.0.0.1:0")
    proc = start_run(emu, tmp_path)
    try:
        time.sleep(1.0)
        stopped = time.monotonic()
        emu.proc.send_signal(signal.SIGSTOP)
        out, err = proc.communicate(timeout=30)
        emu.proc.send_signal(signal.SIGCONT)
    finally:
        emu.proc.send_signal(signal.SIGCONT)
        if proc.poll() is None:
            proc.kill()
    report = json.loads(out)
    if "no valid sensor frame" not in report["message"]:
        skip_if_the_host_stalled(proc.returncode, err, emu)
    assert proc.returncode == 3 and "no valid sensor frame" in report["message"], err
    detected = report["fault_wall_time"] - stopped
    print(f"silence detected {detected:.3f} s after the stop")
    # Wall clock, with a busy machine's margins: not before the emulator could have gone
    # quiet (its last frame at most a few periods before the STOP), and not later than
    # sensor_timeout plus max_lag (beyond that the loop itself is at fault) plus scheduling.
    assert 0.1 - 0.05 <= detected <= 0.1 + 0.1 + 0.1
    # The rule itself, on the host's own clock (schedule-independent): the run's log shows
    # the sensor age crossing sensor_timeout at the fault's tick, not before.
    with open(tmp_path / "run.csv") as f:
        log = list(csv.DictReader(f))
    first = next(i for i, r in enumerate(log) if float(r["fault"]) != 0)
    assert float(log[first - 1]["sensor_age"]) <= 0.1 + 0.01 + 1e-9 < float(log[first]["sensor_age"]) + 0.01
    emu.proc.wait(10)
    with open(emu.truth) as f:
        truth = list(csv.DictReader(f))
    assert truth[-1]["armed"] == "0"  # the DISARM was waiting for the robot when it woke


@pytest.mark.parametrize("args, message", [
    (["robot-emulator"], "one of the arguments --listen --pty is required"),
    (["robot-emulator", "--listen", "nonsense"], "--listen must be HOST:PORT"),
    (["robot-emulator", "--listen", "127.0.0.1:99999"], "--listen port must be an integer in [0, 65535]"),
    (["robot-emulator", "--listen", "127.0.0.1:0", "--drop", "1.5"], "--drop must be <= 1"),
    (["robot-emulator", "--listen", "127.0.0.1:0", "--latency", "-1"], "--latency must be >= 0"),
    (["run"], "the following arguments are required: --port"),
    (["run", "--port", "loop://", "--duration", "0"], "--duration must be > 0"),
    (["run", "--port", "loop://", "--controller", "pid"], "invalid choice: 'pid'"),
])
def test_hardware_cli_bad_input(args, message):
    proc = subprocess.run([*TWABR, *args], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and message in proc.stderr, proc.stderr


def test_mpc_drives_the_emulated_robot(emulator, tmp_path):
    emu = emulator("--listen", "127.0.0.1:0")
    code, _, err, rows, _ = run(emu.where, tmp_path, "--controller", "mpc", "--ref-x", 0.2, duration=4)
    skip_if_the_host_stalled(code, err, emu)
    assert code == 0, err
    truth = emu.armed_truth()
    assert np.max(np.abs(truth[:, 2])) < 0.2  # it leans to drive ...
    assert np.max(np.abs(truth[truth[:, 0] > truth[-1, 0] - 1, 2])) < 0.01  # ... and is upright at the end
    assert 0.15 < truth[-1, 1] < 0.25  # having driven most of the 0.2 m
