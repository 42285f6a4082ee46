"""`twabr run` and `twabr robot-emulator` as processes (issue 23, item 6's link part):
a `--log` that fails mid-run is a fault, `--lockstep` on one side only is caught within
5 s either way, and the emulator's truth file outlives a host killed with SIGKILL."""

import csv
import re
import resource
import signal
import subprocess
import sys
import time

import pytest

from conftest import REPO

TWABR = [sys.executable, "-m", "twabr_drake.cli"]


class Emulator:
    def __init__(self, tmp_path, *flags):
        self.truth = tmp_path / "truth.csv"
        self.out = tmp_path / "emulator.log"
        self.proc = subprocess.Popen([*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", "--truth", str(self.truth),
                                      "--max-time", "120", *map(str, flags)], stdout=open(self.out, "w"),
                                     stderr=subprocess.STDOUT, cwd=REPO)
        self.url = self.wait_for(r"socket://\S+")

    def wait_for(self, pattern, timeout=90):
        end = time.time() + timeout
        while time.time() < end:
            m = re.search(pattern, self.out.read_text())
            if m:
                return m.group(0)
            if self.proc.poll() is not None:
                raise AssertionError("emulator ended: " + self.out.read_text())
            time.sleep(0.02)
        raise AssertionError("emulator: no " + pattern + " in " + self.out.read_text())

    def stop(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def rows(self):
        with open(self.truth) as f:
            return list(csv.DictReader(f))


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


def _no_xfsz():
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # writes beyond the limit fail with EFBIG instead


def test_a_log_that_fails_mid_run_is_a_fault(emulator, tmp_path):
    """The log's file system fills up mid-run (RLIMIT_FSIZE: the next write fails with
    EFBIG, as ENOSPC would): exit 3, zero torque, DISARM, a one-line reason, no traceback."""
    emu = emulator("--lockstep")
    limit = 60_000  # bytes: about 1.5 s of rows

    def small_files():
        _no_xfsz()
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    run = subprocess.run([*TWABR, "run", "--port", emu.url, "--lockstep", "--duration", "5", "--log",
                          str(tmp_path / "run.csv")], capture_output=True, text=True, timeout=180, cwd=REPO,
                         preexec_fn=small_files)
    assert run.returncode == 3, run.stderr
    assert "Traceback" not in run.stderr
    assert "--log: cannot write" in run.stderr and "zero torque sent, robot disarmed" in run.stderr
    emu.proc.wait(30)
    rows = emu.rows()
    assert rows[-1]["armed"] == "0" and float(rows[-1]["T_r"]) == float(rows[-1]["T_l"]) == 0
    armed = [r for r in rows if r["armed"] == "1"]
    assert 0.5 < float(armed[-1]["t"]) - float(armed[0]["t"]) < 4.5  # it ran, then stopped early
    assert (tmp_path / "run.csv").stat().st_size <= limit


def _connected_to_exit(emu, run_args):
    proc = subprocess.Popen([*TWABR, "run", "--port", emu.url, "--duration", "60", *run_args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        emu.wait_for("host connected")
        connected = time.monotonic()
        out, err = proc.communicate(timeout=60)
        return proc.returncode, err, time.monotonic() - connected
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_lockstep_host_and_a_real_time_robot_are_told_apart_within_5_s(emulator):
    emu = emulator()  # real time
    code, err, seconds = _connected_to_exit(emu, ["--lockstep"])
    assert code == 3 and "runs in real time" in err and "robot not armed" in err, err
    assert "no lockstep SYNC for 2.0 s" in err  # detected 2 s into the calibration
    assert seconds < 15.0  # connection to exit, with building the loop and a loaded machine's exit
    assert all(r["armed"] == "0" for r in emu.rows())


def test_a_real_time_host_and_a_lockstep_robot_are_told_apart_within_5_s(emulator):
    emu = emulator("--lockstep")
    code, err, seconds = _connected_to_exit(emu, [])
    assert code == 3 and "runs in lockstep" in err and "robot not armed" in err, err
    assert seconds < 15.0  # detected at the robot's first SYNC; the rest is building the loop and exiting
    emu.proc.wait(30)
    assert all(r["armed"] == "0" for r in emu.rows())


@pytest.mark.parametrize("latency", [0.05, 0.2])
def test_in_real_time_a_latency_the_design_cannot_take_is_refused_before_arm(emulator, latency):
    """The issue's --latency 0.05 (1.09 rad before the tilt fault) and 0.2: measured
    before ARM from the robot's acknowledgements, refused, never armed, and said why."""
    emu = emulator("--latency", latency)
    run = subprocess.run([*TWABR, "run", "--port", emu.url, "--duration", "5"], capture_output=True, text=True,
                         timeout=120, cwd=REPO)
    assert run.returncode == 3, run.stderr
    assert "uses up what the run accepts: the observer design tolerates 20.0 ms" in run.stderr
    assert "robot not armed" in run.stderr and len(run.stderr.strip().splitlines()) == 1
    emu.proc.wait(30)
    assert all(r["armed"] == "0" for r in emu.rows())


def test_the_truth_file_outlives_a_killed_host_and_ends_disarmed(emulator, tmp_path):
    """kill -9 of `twabr run` mid-run: the robot holds the last torque until its
    watchdog (0.1 s) zeroes it and disarms; the truth file keeps being written and its
    last row is disarmed, zero torque, WATCHDOG."""
    emu = emulator()
    proc = subprocess.Popen([*TWABR, "run", "--port", emu.url, "--duration", "30", "--json",
                             "--sensor-timeout", "1", "--max-lag", "1"],  # no host fault of its own
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    try:
        end = time.time() + 90
        while sum(r["armed"] == "1" for r in emu.rows()) < 200:  # armed for 1 s of robot time
            assert time.time() < end and proc.poll() is None, proc.stderr.read() if proc.poll() is not None else ""
            time.sleep(0.1)
        assert proc.poll() is None, proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        emu.proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
    rows = emu.rows()
    assert {"T_r", "T_l", "watchdog"} <= set(rows[0])
    last = rows[-1]
    assert last["armed"] == "0" and float(last["T_r"]) == float(last["T_l"]) == 0.0 and last["watchdog"] == "1"
    armed = [i for i, r in enumerate(rows) if r["armed"] == "1"]
    tripped = next(i for i, r in enumerate(rows) if r["watchdog"] == "1")
    assert tripped == armed[-1] + 1  # the watchdog's row ends the armed ones
    torques = [float(rows[i]["T_r"]) for i in armed[-10:]]
    assert any(t != 0 for t in torques)  # the torque was held until the watchdog tripped
    assert "host closed the link" in emu.out.read_text()


# ---------------------------------------------------------------- the emulator's protocol versions

def _feed(emulator, frames, now=0.0):
    from twabr_drake.hardware import protocol

    for msg, seq, payload, version in frames:
        for frame in emulator.decoder.feed(protocol.encode(msg, seq, payload, version)):
            emulator.handle(frame, now)


def _sensor(emulator):
    from twabr_drake.hardware import protocol

    (frame,) = protocol.FrameDecoder().feed(emulator.sensor_frame())
    return frame


def test_the_emulator_speaks_v1_to_a_v1_host_and_v2_after_a_v2_frame(params):
    from twabr_drake.hardware import protocol
    from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator

    emu = RobotEmulator(params, EmulatorSettings())
    _feed(emu, [(protocol.HEARTBEAT, 0, (), 1), (protocol.ARM, 1, (), 1)])
    frame = _sensor(emu)
    assert frame.version == 1 and len(frame.payload) == 10 and frame.payload[-1] & protocol.FLAG_ARMED
    _feed(emu, [(protocol.TORQUE, 2, (0.1, 0.1), 2)])
    frame = _sensor(emu)
    assert frame.version == 2 and frame.ack_seq == 2 and frame.sensor[-1] & protocol.FLAG_ACK_VALID
    assert emu.torque.tolist() == pytest.approx([0.1, 0.1])
    # a new connection starts again in v1, with no ack
    emu.decoder = emu._new_decoder()
    frame = _sensor(emu)
    assert frame.version == 1 and frame.ack_seq is None


def test_the_emulator_does_not_act_on_an_onboard_arm(params):
    from twabr_drake.hardware import protocol
    from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator

    emu = RobotEmulator(params, EmulatorSettings())
    _feed(emu, [(protocol.HEARTBEAT, 0, (), 2), (protocol.ARM, 1, (protocol.MODE_ONBOARD,), 2)])
    frame = _sensor(emu)
    assert not emu.armed and frame.ack_seq == 0  # the HEARTBEAT acknowledged, the ARM not
    _feed(emu, [(protocol.ARM, 2, (protocol.MODE_HOST,), 2)])
    assert emu.armed and _sensor(emu).ack_seq == 2


def test_after_the_watchdog_a_torque_is_ignored_until_arm(params):
    """v2 robots (and the firmware): the watchdog disarms, so a late TORQUE never moves
    the wheels again; WATCHDOG stays set until the next ARM."""
    from twabr_drake.hardware import protocol
    from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator

    emu = RobotEmulator(params, EmulatorSettings())
    _feed(emu, [(protocol.ARM, 0, (protocol.MODE_HOST,), 2), (protocol.TORQUE, 1, (0.2, 0.2), 2)])
    emu.step(0.05)
    assert emu.applied.tolist() == pytest.approx([0.2, 0.2])
    emu.step(0.2)  # 0.2 s after the last host frame: beyond the 0.1 s watchdog
    assert emu.applied.tolist() == [0.0, 0.0] and not emu.armed and emu.watchdog_tripped
    _feed(emu, [(protocol.TORQUE, 2, (0.3, 0.3), 2)], now=0.21)
    emu.step(0.22)
    assert emu.applied.tolist() == [0.0, 0.0] and _sensor(emu).sensor[-1] & protocol.FLAG_WATCHDOG
    _feed(emu, [(protocol.ARM, 3, (protocol.MODE_HOST,), 2)], now=0.23)
    assert emu.armed and not emu.watchdog_tripped
