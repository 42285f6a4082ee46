"""The robot link in lockstep: the host (``run_on_robot``) and the emulator advance one
control period per exchanged frame, with no sleeping and no wall clock, so the protocol,
the safety paths and the controllers over the link are tested alike on any machine."""

import csv
import json
import queue
import re
import subprocess
import sys
import threading

import numpy as np
import pytest

from conftest import REPO
from twabr_drake.hardware.driver import (FAULT_IMPLAUSIBLE, FAULT_LINK_LOST, FAULT_ROBOT_FLAG, FAULT_STALE, NO_FAULT,
                                         ArmRefused)
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp
from twabr_drake.hardware.run import run_on_robot

TWABR = [sys.executable, "-m", "twabr_drake.cli"]


class Robot:
    """The emulator in a thread of this process, serving one lockstep host on loopback."""

    def __init__(self, params, tmp_path, **settings):
        self.truth_path = tmp_path / "truth.csv"
        self.emulator = RobotEmulator(params, EmulatorSettings(max_time=60.0, **settings), truth_path=self.truth_path)
        lines = queue.Queue()
        self.thread = threading.Thread(target=serve_tcp, args=(self.emulator, "127.0.0.1:0", lines.put, True),
                                       daemon=True)
        self.thread.start()
        self.url = re.search(r"socket://\S+", lines.get(timeout=30)).group(0)
        self.lines = lines

    def truth(self):
        self.thread.join(30)
        assert not self.thread.is_alive(), "the emulator did not stop when the host left"
        with open(self.truth_path) as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


@pytest.fixture
def robot(params, tmp_path):
    return lambda **settings: Robot(params, tmp_path, **settings)


def read_log(path):
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def armed(truth):
    return np.array([[r["t"], r["x"], r["alpha"], r["theta"]] for r in truth if r["armed"] == 1])


def test_balances_and_logs_every_sample(robot, params, tmp_path):
    bot = robot(theta0=0.02)
    result = run_on_robot(bot.url, params, "observer", duration=5.0, log_path=tmp_path / "run.csv", lockstep=True)
    assert result.fault == NO_FAULT and result.exit_code == 0, result.message
    truth = armed(bot.truth())
    assert truth[-1, 0] - truth[0, 0] == pytest.approx(5.0, abs=0.02)  # five seconds of robot time
    assert np.max(np.abs(truth[:, 3])) < 0.05 and abs(truth[-1, 1]) < 0.05
    rows = read_log(tmp_path / "run.csv")
    assert len(rows) == 500 and result.samples == 500
    assert {"x", "theta", "est_theta", "command_T_r", "fault", "wall_time", "sensor_age"} <= set(rows[0])
    # two sensor frames per period, each at most one robot period old when acted on
    assert result.timing["frames_per_tick_max"] == 2 and result.timing["max_sensor_age_s"] <= 0.0101
    assert result.timing["dropped_frames"] == 0 and result.timing["late_ticks"] == 0


def test_dropped_and_corrupted_frames_balance(robot, params, tmp_path):
    bot = robot(drop=0.1, corrupt=0.05, seed=3)
    result = run_on_robot(bot.url, params, "observer", duration=5.0, lockstep=True)
    assert result.fault == NO_FAULT, result.message
    assert np.max(np.abs(armed(bot.truth())[:, 3])) < 0.05
    t = result.timing
    sent = 200 * 5.5  # sensor frames over 0.5 s of calibration and 5 s of run
    lost = t["dropped_frames"] / sent
    print(f"lost {lost:.3f} of the sensor frames")
    assert 0.10 < lost < 0.20  # 10 % dropped, and 5 % of the other 90 % corrupted: 14.5 %
    assert 0.03 * sent < t["crc_errors"] + t["malformed"] < 0.07 * sent


def test_mpc_drives_the_robot_over_the_link(robot, params):
    bot = robot()
    result = run_on_robot(bot.url, params, "mpc", duration=4.0, reference=(0.2, 0.0), lockstep=True)
    assert result.fault == NO_FAULT, result.message
    truth = armed(bot.truth())
    assert np.max(np.abs(truth[:, 3])) < 0.2
    assert np.max(np.abs(truth[truth[:, 0] > truth[-1, 0] - 1, 3])) < 0.01
    assert 0.15 < truth[-1, 1] < 0.25


def test_link_cut_is_a_fault_with_zero_torque(robot, params, tmp_path):
    bot = robot(disconnect_after=2.0)
    result = run_on_robot(bot.url, params, "observer", duration=5.0, log_path=tmp_path / "run.csv", lockstep=True)
    assert result.fault == FAULT_LINK_LOST and result.exit_code == 3
    assert "link lost" in result.message
    rows = read_log(tmp_path / "run.csv")
    # the cut came 2 s of robot time after the host's first frame, 0.5 s of calibration before t = 0
    assert 1.5 - 0.01 < rows[-1]["t"] < 1.5 + 0.05
    fault = [r for r in rows if r["fault"] != 0]
    assert fault and all(r["sent_T_r"] == r["sent_T_l"] == 0 for r in fault[1:])
    assert rows[-1]["armed"] == 0


@pytest.mark.parametrize("flag, name", [("fell", "FELL"), ("watchdog", "WATCHDOG")])
def test_the_robots_flags_stop_the_run(robot, params, flag, name):
    bot = robot(raise_flags=((flag, 1.5),))
    result = run_on_robot(bot.url, params, "observer", duration=5.0, lockstep=True)
    assert result.fault == FAULT_ROBOT_FLAG and name in result.message
    truth = bot.truth()
    assert truth[-1]["armed"] == 0  # the DISARM reached the robot
    assert result.fault_time == pytest.approx(1.0 + 0.01, abs=0.03)  # robot time 1.5 s = 0.5 s of calibration + 1 s


def test_a_latency_the_design_cannot_take_is_refused_before_arm(robot, params):
    """150 ms of link latency: the robot's acknowledgements of the calibration's
    HEARTBEATs (protocol v2) show a loop delay of 155 ms (latency + one sensor period),
    far beyond the 20 ms the default observer design tolerates: never armed."""
    bot = robot(latency=0.15)
    with pytest.raises(ArmRefused, match=r"measured delay, 155.0 ms .* uses up what the run accepts: the observer "
                                         r"design tolerates 20.0 ms"):
        run_on_robot(bot.url, params, "observer", duration=5.0, lockstep=True)
    assert all(r["armed"] == 0 for r in bot.truth())


def test_a_small_latency_is_measured_not_fatal(robot, params):
    """5 ms of latency on the sensor frames: the loop delay, measured on every frame
    by the robot's ack_seq, reads 5 ms + one sensor period (its resolution)."""
    bot = robot(latency=0.005)
    result = run_on_robot(bot.url, params, "observer", duration=2.0, lockstep=True)
    assert result.fault == NO_FAULT, result.message
    assert result.timing["protocol_version"] == 2
    assert result.timing["max_loop_delay_s"] == pytest.approx(0.005 + 0.005, abs=1e-9)
    assert result.timing["link_delay_before_arm_s"] == pytest.approx(0.010, abs=1e-9)
    bot.truth()


def test_an_encoder_jump_is_a_fault(robot, params):
    bot = robot(encoder_jump=1.5)
    result = run_on_robot(bot.url, params, "observer", duration=5.0, lockstep=True)
    assert result.fault == FAULT_IMPLAUSIBLE and "right encoder step" in result.message
    assert result.fault_time == pytest.approx(1.0, abs=0.03)
    bot.truth()


def test_a_tilted_robot_is_not_armed(robot, params):
    bot = robot(theta0=0.5)
    with pytest.raises(ArmRefused, match="tilt 0.50. rad is beyond the arming limit of 0.2 rad"):
        run_on_robot(bot.url, params, "observer", duration=2.0, lockstep=True)
    assert all(r["armed"] == 0 for r in bot.truth())


def test_an_old_arm_replayed_after_disarm_is_dropped(params):
    """Replay tracking holds for the whole connection: after DISARM, the session's
    old ARM and TORQUE frames sent again do not re-arm the robot or move it."""
    from twabr_drake.hardware import protocol

    emulator = RobotEmulator(params, EmulatorSettings())

    def send(msg, seq, payload=()):
        for frame in emulator.decoder.feed(protocol.encode(msg, seq, payload)):
            emulator.handle(frame, 0.0)

    send(protocol.ARM, 5)
    send(protocol.TORQUE, 6, (0.1, 0.1))
    assert emulator.armed and emulator.torque.tolist() == pytest.approx([0.1, 0.1])
    send(protocol.DISARM, 7)
    send(protocol.ARM, 5)  # replayed
    send(protocol.TORQUE, 6, (0.1, 0.1))  # replayed
    assert not emulator.armed and emulator.torque.tolist() == [0.0, 0.0]
    assert emulator.decoder.stats.replayed == 2
    send(protocol.ARM, 8)  # the host's next frame is obeyed
    assert emulator.armed


def test_torque_received_while_disarmed_is_never_applied(params):
    from twabr_drake.hardware import protocol

    emulator = RobotEmulator(params, EmulatorSettings())
    for seq, (msg, payload) in enumerate([(protocol.TORQUE, (0.3, 0.3)), (protocol.ARM, ())]):
        for frame in emulator.decoder.feed(protocol.encode(msg, seq, payload)):
            emulator.handle(frame, 0.0)
    assert emulator.armed and emulator.torque.tolist() == [0.0, 0.0]


def lockstep_cli_pair(tmp_path, name, emulator_flags=(), run_flags=()):
    folder = tmp_path / name
    folder.mkdir()
    emu = subprocess.Popen([*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", "--lockstep", "--truth",
                            str(folder / "truth.csv"), "--max-time", "60", *map(str, emulator_flags)],
                           stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
        run = subprocess.run([*TWABR, "run", "--port", url, "--lockstep", "--json", "--log", str(folder / "run.csv"),
                              *map(str, run_flags)], capture_output=True, text=True, timeout=120, cwd=REPO)
        emu.wait(30)
    finally:
        if emu.poll() is None:
            emu.kill()
    return run, folder


def test_cli_lockstep_pair_reports_json_and_repeats_exactly(tmp_path):
    flags = ("--drop", 0.1, "--corrupt", 0.05, "--seed", 7)
    runs = [lockstep_cli_pair(tmp_path, f"run{i}", flags, ("--duration", 3)) for i in range(2)]
    for run, _ in runs:
        assert run.returncode == 0, run.stderr
    report = json.loads(runs[0][0].stdout)
    assert {"t_end", "fault", "message", "samples", "jitter_p50_s", "jitter_p99_s", "jitter_max_s", "late_ticks",
            "max_sensor_age_s", "frames", "crc_errors"} <= set(report)
    assert report["samples"] == 300 and report["fault"] == 0 and report["crc_errors"] > 0
    logs = [(folder / "run.csv").read_bytes() for _, folder in runs]
    truths = [(folder / "truth.csv").read_bytes() for _, folder in runs]
    assert logs[0] == logs[1] and truths[0] == truths[1]  # the same seed, the same run, byte for byte


def test_cli_lockstep_fault_exit_code(tmp_path):
    run, _ = lockstep_cli_pair(tmp_path, "fell", ("--raise-flag", "fell:1.0"), ("--duration", 3))
    assert run.returncode == 3
    assert "the robot reports FELL" in run.stderr and "zero torque sent, robot disarmed" in run.stderr
    assert json.loads(run.stdout)["fault"] != 0


def test_cli_refuses_to_arm_a_tilted_robot(tmp_path):
    run, folder = lockstep_cli_pair(tmp_path, "tilted", ("--theta0", 0.5), ("--duration", 3))
    assert run.returncode == 3 and "beyond the arming limit of 0.2 rad" in run.stderr and "robot not armed" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1
    with open(folder / "truth.csv") as f:
        assert all(r["armed"] == "0" for r in csv.DictReader(f))


def test_run_shapes_a_step_too_far_for_the_robot_and_gets_there(tmp_path):
    """`twabr run --ref-x 5` (issue 13): a 5 m step would tip the robot over, so run
    (shaping on by default) ramps the reference and the robot gets there upright."""
    run, folder = lockstep_cli_pair(tmp_path, "far", (), ("--ref-x", 5, "--duration", 10))
    assert run.returncode == 0, run.stderr
    with open(folder / "truth.csv") as f:
        truth = [r for r in csv.DictReader(f) if r["armed"] == "1"]
    theta = np.array([float(r["theta"]) for r in truth])
    assert abs(float(truth[-1]["x"]) - 5.0) < 0.05 and np.max(np.abs(theta)) < 0.3
    refused = subprocess.run([*TWABR, "run", "--port", "loop://", "--ref-x", "5", "--no-shape-reference"],
                             capture_output=True, text=True, timeout=60, cwd=REPO)
    assert refused.returncode == 2 and "not feasible as a step" in refused.stderr


def test_the_emulators_clock_keeps_wall_time_after_a_stall(params):
    """A stall of the emulator's own loop must not leave its robot clock behind for
    good: the host would (rightly) judge every later frame stale."""
    emulator = RobotEmulator(params, EmulatorSettings())
    emulator.ever_armed = True  # let go by the hand: the physics runs
    emulator.step(0.0, until=0.005)
    emulator.step(0.005, until=0.130)  # its loop slept 120 ms too long
    assert emulator.t == pytest.approx(0.130, abs=1e-12)
    assert emulator.context.get_time() == pytest.approx(0.130, abs=1e-12)


def test_the_nxtway_over_the_link_with_its_own_sensor_rate_and_lqi(tmp_path):
    """The emulator's defaults follow the robot file: 2 sensor frames per control period
    (500 Hz at the NXTway-GS's 4 ms), so lockstep needs no --sensor-rate; lqi there
    drives a 1 m, pi/2 step (no kick: feedforward none) upright."""
    robot = ("--params", "nxtway_gs")
    run, folder = lockstep_cli_pair(tmp_path, "nxt", robot,
                                    (*robot, "--controller", "lqi", "--ref-x", 1, "--ref-alpha", 1.5708,
                                     "--duration", 8))
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["samples"] == 2000 and report["frames_per_tick_max"] == 2  # 8 s at Ts = 4 ms
    with open(folder / "truth.csv") as f:
        truth = [r for r in csv.DictReader(f) if r["armed"] == "1"]
    assert abs(float(truth[-1]["x"]) - 1.0) < 0.01 and abs(float(truth[-1]["alpha"]) - 1.5708) < 0.01
    assert max(abs(float(r["theta"])) for r in truth) < 0.2


def test_a_lockstep_rate_that_does_not_divide_the_period_is_refused_at_start():
    emu = subprocess.run([*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", "--lockstep", "--params", "nxtway_gs",
                          "--sensor-rate", "300"], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert emu.returncode == 2 and "listening" not in emu.stdout
    assert "300 Hz * 0.004 s = 1.2" in emu.stderr and len(emu.stderr.strip().splitlines()) == 1
