"""``twabr run --onboard`` (issue 18): the host side of onboard mode against the firmware core.

The robot is ``FirmwareEmulator`` (the C firmware core with the generated observer chain,
``twabr codegen``, as the robot's logic; the project's plant as its physics), in lockstep
unless said otherwise. What is judged comes from the emulator's truth file (the plant's state,
the torque the core applied, its ARMED and WATCHDOG flags), not from the host's own figures.
"""

import csv
import json
import math
import queue
import re
import signal
import subprocess
import sys
import threading
import time

import pytest

from conftest import REPO, run_cli
from twabr_drake.hardware import firmware_core

if firmware_core.compiler_missing():
    pytest.skip(f"onboard mode not tested: {firmware_core.compiler_missing()}", allow_module_level=True)

from twabr_drake.hardware import protocol  # noqa: E402
from twabr_drake.hardware.driver import (FAULT_ARM, FAULT_LINK_LOST, FAULT_ROBOT_FLAG,  # noqa: E402
                                         FAULT_SENSOR_TIMEOUT, FAULT_TILT)
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp  # noqa: E402
from twabr_drake.hardware.firmware_emulator import FirmwareEmulator  # noqa: E402
from twabr_drake.hardware.onboard import run_onboard  # noqa: E402

TWABR = [sys.executable, "-m", "twabr_drake.cli"]
REFERENCE = (1.0, math.pi / 2)
CONTROLLER = "observer"


@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    """`twabr codegen` for the packaged BalanceBug's observer loop, in single precision."""
    out = tmp_path_factory.mktemp("onboard") / "gen"
    run_cli("codegen", "--controller", CONTROLLER, "--precision", "single", "--output", out, check=True)
    return out


@pytest.fixture(scope="module")
def robot_file():
    from twabr_drake.controllers.control_section import load_robot

    return load_robot(None)


def loop_of(robot_file, reference):
    """The loop `twabr run` plans for this robot: options and the reference's rates (None: a step)."""
    from twabr_drake.controllers.options import loop_options
    from twabr_drake.hardware.run import run_options
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    options = run_options(CONTROLLER, robot_file.params, loop_options(robot_file.control, CONTROLLER), lockstep=True)
    plan = plan_loop_reference(robot_file.params, options, reference, robot_file.link.tilt_limit, shape=True,
                               on_robot=True)
    return options, rates_of(plan)


class Robot:
    """An emulator in a thread of this process serving one host on loopback (lockstep by default)."""

    def __init__(self, emulator, truth_path, lockstep=True):
        self.emulator, self.truth_path = emulator, truth_path
        lines = queue.Queue()
        self.thread = threading.Thread(target=serve_tcp, args=(emulator, "127.0.0.1:0", lines.put, lockstep),
                                       daemon=True)
        self.thread.start()
        self.url = re.search(r"socket://\S+", lines.get(timeout=60)).group(0)

    def truth(self):
        self.thread.join(60)
        assert not self.thread.is_alive(), "the emulator did not stop when the host left"
        with open(self.truth_path) as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def firmware_robot(robot_file, gen, tmp_path, lockstep=True, **settings):
    emulator = FirmwareEmulator(robot_file.params, EmulatorSettings(
        counts_per_rev=robot_file.sensors.counts_per_rev, max_time=60.0, **settings),
        truth_path=tmp_path / "truth.csv", controller_dir=gen)
    return Robot(emulator, tmp_path / "truth.csv", lockstep)


def onboard(robot_file, bot, duration, reference=(0.0, 0.0), lockstep=True, link=None, **kw):
    options, rates = loop_of(robot_file, reference)
    return run_onboard(bot.url, robot_file.params, options, duration, reference, rates, link=link or robot_file.link,
                       lockstep=lockstep, **kw)


def read_csv(path):
    with open(path) as f:
        return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


def lockstep_pair(tmp_path, gen, run_flags, emulator_flags=()):
    """`twabr robot-emulator --firmware --controller-dir gen --lockstep` and `twabr run --onboard --lockstep`
    as two processes; the emulator's process, its URL and the run's log path."""
    emu = subprocess.Popen([*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", "--lockstep", "--firmware",
                            "--controller-dir", str(gen), "--truth", str(tmp_path / "truth.csv"), "--max-time", "60",
                            *map(str, emulator_flags)], stdout=subprocess.PIPE, text=True, cwd=REPO)
    url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
    cmd = [*TWABR, "run", "--port", url, "--lockstep", "--onboard", "--log", str(tmp_path / "run.csv"),
           *map(str, run_flags)]
    return emu, cmd


def test_onboard_run_balances_tracks_and_disarms_at_the_end(tmp_path, gen, robot_file):
    """The CLI pair: the robot drives the 1 m, pi/2 maneuver on its own controller (final error
    within 1 cm and 1 deg, upright, no fault, exit 0); the DISARM at the end disarms it (its flags
    say so, no watchdog needed); --json and --log hold the run."""
    emu, cmd = lockstep_pair(tmp_path, gen, ("--ref-x", REFERENCE[0], "--ref-alpha", REFERENCE[1], "--duration", 10,
                                             "--json"))
    try:
        run = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO)
        emu.wait(60)
    finally:
        if emu.poll() is None:
            emu.kill()
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout)
    assert report["fault"] == 0 and report["exit_code"] == 0 and report["message"] == "ok"
    assert report["samples"] == 1000 and report["telemetry_frames"] == 1000 and report["telemetry_rejected"] == 0
    assert {"t_end", "fault_time", "jitter_p99_s", "max_sensor_age_s", "max_loop_delay_s", "frames", "crc_errors",
            "final_error", "settling_time", "max_abs_theta"} <= set(report)
    assert report["protocol_version"] == 2 and report["robot_disarmed"] is True
    truth = read_csv(tmp_path / "truth.csv")
    armed = [r for r in truth if r["armed"] == 1]
    end = armed[-1]
    assert abs(end["x"] - REFERENCE[0]) < 0.01 and abs(end["alpha"] - REFERENCE[1]) < math.radians(1), end
    assert max(abs(r["theta"]) for r in armed) < 0.5
    assert armed[-1]["t"] - armed[0]["t"] == pytest.approx(10.0, abs=0.03)
    assert truth[-1]["armed"] == 0 and truth[-1]["watchdog"] == 0  # disarmed by the DISARM, not the watchdog
    assert truth[-1]["T_r"] == truth[-1]["T_l"] == 0
    # the log: the robot's TELEMETRY every period; its estimate is the plant's state
    rows = read_csv(tmp_path / "run.csv")
    assert len(rows) == 1000
    assert {"est_x", "est_theta", "torque_T_r", "ref_x_r", "step_cycles", "robot_t", "sent_x_r",
            "fault"} <= set(rows[0])
    last = rows[-1]
    assert abs(last["est_x"] - end["x"]) < 0.01 and abs(last["est_theta"] - end["theta"]) < 0.01
    assert last["ref_x_r"] == pytest.approx(REFERENCE[0]) and last["ref_alpha_r"] == pytest.approx(REFERENCE[1])
    # the torque TELEMETRY reports is the one the plant got: the truth's row one sensor period later holds
    # the torque applied over that period
    dt = robot_file.params.sample_time / 2
    applied = {round(r["t"], 6): (r["T_r"], r["T_l"]) for r in truth}
    for row in rows[100::100]:
        assert applied[round(row["robot_t"] + dt, 6)] == pytest.approx((row["torque_T_r"], row["torque_T_l"]),
                                                                       abs=1e-6)


def test_a_link_cut_is_a_fault_of_the_run_and_the_robot_holds_its_position(tmp_path, gen, robot_file):
    """Issue 31: the robot with its controller built in does not drop itself when the link goes: its
    watchdog hands it to HOLD (the reference frozen where it is), and the emulator's physics run on
    after the cut (10 s, ``run_out``), so the truth shows it balancing in place."""
    bot = firmware_robot(robot_file, gen, tmp_path, disconnect_after=3.0)
    result = onboard(robot_file, bot, 6.0, REFERENCE, log_path=tmp_path / "run.csv")
    assert result.fault in (FAULT_LINK_LOST, FAULT_SENSOR_TIMEOUT) and result.exit_code == 3, result.message
    truth = bot.truth()
    t_cut = 3.0  # robot time: 3 s after the host's first frame, at robot time 0
    after = [r for r in truth if r["t"] > t_cut + 0.2]
    assert after and after[-1]["t"] >= t_cut + 10.0 - 0.05  # the physics ran on for run_out after the cut
    assert all(r["armed"] == 1 and r["watchdog"] == 0 for r in after)  # holding: armed, never stopped
    at_cut = min(truth, key=lambda r: abs(r["t"] - t_cut))
    assert max(abs(r["theta"]) for r in after) < 0.2
    assert max(abs(r["x"] - at_cut["x"]) for r in after) < 0.2 and any(r["T_r"] != 0 for r in after)
    rows = read_csv(tmp_path / "run.csv")
    assert rows[-1]["fault"] != 0
    assert result.timing["robot_disarmed"] is None  # no frame could acknowledge the DISARM


@pytest.mark.parametrize("flag, name", [("fell", "FELL"), ("watchdog", "WATCHDOG")])
def test_the_robots_flags_are_a_fault(tmp_path, gen, robot_file, flag, name):
    bot = firmware_robot(robot_file, gen, tmp_path, raise_flags=((flag, 1.5),))
    result = onboard(robot_file, bot, 4.0)
    assert result.fault == FAULT_ROBOT_FLAG and name in result.message and result.exit_code == 3
    assert result.fault_time == pytest.approx(1.0, abs=0.03)  # robot time 1.5 s: 0.5 s of calibration + 1 s
    truth = bot.truth()
    assert truth[-1]["armed"] == 0 and truth[-1]["T_r"] == 0


def test_tilt_beyond_the_limit_is_a_fault(tmp_path, gen, robot_file):
    """The 1 m, pi/2 maneuver leans the robot about 0.34 rad: with a tilt limit of 0.2 rad, a fault."""
    import dataclasses

    bot = firmware_robot(robot_file, gen, tmp_path)
    link = dataclasses.replace(robot_file.link, tilt_limit=0.2, arm_tilt=0.1)
    result = onboard(robot_file, bot, 5.0, REFERENCE, link=link)
    assert result.fault == FAULT_TILT and result.exit_code == 3, result.message
    truth = bot.truth()
    assert truth[-1]["armed"] == 0
    at_fault = [r for r in truth if r["armed"] == 1][-1]
    assert 0.18 < abs(at_fault["theta"]) < 0.3  # stopped as it passed the limit (within a few periods)


def test_a_latency_the_design_cannot_take_is_refused_before_arm(tmp_path, gen, robot_file):
    """As in host mode: 150 ms of link latency, measured by the acknowledged HEARTBEATs before ARM
    (155 ms: the latency and one sensor period), beyond the 20 ms the observer design tolerates."""
    from twabr_drake.hardware.driver import ArmRefused

    bot = firmware_robot(robot_file, gen, tmp_path, latency=0.15)
    with pytest.raises(ArmRefused, match=r"measured delay, 155.0 ms .* the observer design tolerates 20.0 ms"):
        onboard(robot_file, bot, 3.0)
    assert all(r["armed"] == 0 for r in bot.truth())


def test_the_loop_delay_is_measured_on_the_references(tmp_path, gen, robot_file):
    """5 ms of latency: each REFERENCE's acknowledgement (ack_seq) gives the delay from the sensor
    frame the host had to the robot acting on it: 5 ms + one sensor period, its resolution."""
    bot = firmware_robot(robot_file, gen, tmp_path, latency=0.005)
    result = onboard(robot_file, bot, 2.0)
    assert result.fault == 0 and result.exit_code == 0, result.message
    assert result.timing["max_loop_delay_s"] == pytest.approx(0.005 + 0.005, abs=1e-9)
    assert result.timing["max_command_latency_s"] is not None
    bot.truth()


class HostModeOnly(RobotEmulator):
    """A fake robot that takes ARM with mode 1 as a host-mode ARM: ARMED, never ONBOARD."""

    def handle(self, frame, now):
        if frame.type == protocol.ARM and frame.version >= protocol.V2:
            frame = protocol.Frame(frame.type, frame.seq, (protocol.MODE_HOST,), frame.version)
        super().handle(frame, now)


@pytest.mark.parametrize("fake, why", [(RobotEmulator, "did not enter onboard mode"),
                                       (HostModeOnly, "armed in host mode, not onboard")])
def test_a_robot_that_never_sets_onboard_is_refused(tmp_path, robot_file, fake, why):
    """The Python emulator ignores onboard ARM (no ARMED flag); the fake arms in host mode
    (ARMED without ONBOARD). Either is a fault within the ARM handshake's bound, and DISARM."""
    emulator = fake(robot_file.params, EmulatorSettings(counts_per_rev=robot_file.sensors.counts_per_rev,
                                                        max_time=60.0), truth_path=tmp_path / "truth.csv")
    bot = Robot(emulator, tmp_path / "truth.csv")
    result = onboard(robot_file, bot, 3.0)
    assert result.fault == FAULT_ARM and why in result.message and result.exit_code == 3, result.message
    assert result.fault_time <= result.timing["limits"]["arm_ack_timeout_s"] + 0.02
    truth = bot.truth()
    assert truth[-1]["armed"] == 0 and all(r["T_r"] == 0 for r in truth)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_disarms_and_exits_130(tmp_path, gen, signum):
    """Ctrl-C (SIGINT) or SIGTERM to `twabr run --onboard`: DISARM, the robot's flags say disarmed,
    exit 128 + the signal's number."""
    emu, cmd = lockstep_pair(tmp_path, gen, ("--duration", 600))
    try:
        run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
        log = tmp_path / "run.csv"
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (not log.exists() or len(log.read_text().splitlines()) < 200):
            time.sleep(0.1)  # armed and running: 2 s of robot time logged
        assert run.poll() is None, run.communicate()
        run.send_signal(signum)
        out, err = run.communicate(timeout=60)
        emu.wait(60)
    finally:
        for p in (emu, run):
            if p.poll() is None:
                p.kill()
    assert run.returncode == 128 + signum, err
    assert f"stopped by {signal.Signals(signum).name}" in err and "DISARM sent" in err and "Traceback" not in err
    assert "after DISARM its flags say disarmed" in out
    truth = read_csv(tmp_path / "truth.csv")
    assert any(r["armed"] == 1 for r in truth)
    # disarmed by the DISARM, not by the watchdog
    assert truth[-1]["armed"] == 0 and truth[-1]["watchdog"] == 0 and truth[-1]["T_r"] == 0


def test_real_time_onboard_run_balances(tmp_path, gen):
    """Real time (no lockstep), the emulator and `twabr run --onboard` as two processes (as
    test_hardware_loop.py runs host mode): 3 s upright at rest, no fault, DISARM confirmed."""
    truth_path = tmp_path / "truth.csv"
    emu = subprocess.Popen([*TWABR, "robot-emulator", "--listen", "127.0.0.1:0", "--firmware", "--controller-dir",
                            str(gen), "--truth", str(truth_path), "--max-time", "60"], stdout=subprocess.PIPE,
                           text=True, cwd=REPO)
    try:
        url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
        run = subprocess.run([*TWABR, "run", "--port", url, "--onboard", "--duration", "3", "--json"],
                             capture_output=True, text=True, timeout=120, cwd=REPO)
        emu.wait(60)
    finally:
        if emu.poll() is None:
            emu.kill()
    report = json.loads(run.stdout)
    truth = read_csv(truth_path)
    armed = [r for r in truth if r["armed"] == 1]
    assert armed and max(abs(r["theta"]) for r in armed) < 0.05
    assert truth[-1]["armed"] == 0 and truth[-1]["T_r"] == truth[-1]["T_l"] == 0
    if run.returncode == 3 and re.search(r"this computer (stalled|could not keep up)", run.stderr):
        # a loaded machine (the host mode tests of test_hardware_loop.py fault the same way there): the
        # exit is safe and says why; the DISARM reached the robot, if its link still answered
        print(f"host stalled: {run.stderr.strip()}")
        assert report["robot_disarmed"] in (True, None) and "DISARM sent" in run.stderr
        return
    assert run.returncode == 0, run.stderr
    assert report["robot_disarmed"] is True and report["telemetry_frames"] >= 0.8 * 3.0 / 0.01
    assert armed[-1]["t"] - armed[0]["t"] > 2.5 and truth[-1]["watchdog"] == 0


def test_onboard_refuses_the_hosts_views():
    run = run_cli("run", "--port", "loop://", "--onboard", "--meshcat")
    assert run.returncode == 2 and "--onboard does not take --meshcat" in run.stderr
    assert len(run.stderr.strip().splitlines()) == 1


def test_a_robot_that_ignores_disarm_is_retried_and_a_fault(tmp_path, gen, robot_file):
    """Issue 31: an onboard robot still ARMED after the final DISARM is sent it again (3 in all) and
    the run is a fault (exit 3), not "ok"."""
    bot_emulator = FirmwareEmulator(robot_file.params, EmulatorSettings(
        counts_per_rev=robot_file.sensors.counts_per_rev, max_time=60.0), truth_path=tmp_path / "truth.csv",
        controller_dir=gen)
    decoder = protocol.FrameDecoder(accept=(protocol.DISARM,), versions=protocol.VERSIONS)
    handle = bot_emulator.handle

    def deaf_to_disarm(piece, now):
        if any(f.type == protocol.DISARM for f in decoder.feed(piece.data)):
            return  # this robot never hears a DISARM
        handle(piece, now)

    bot_emulator.handle = deaf_to_disarm
    bot = Robot(bot_emulator, tmp_path / "truth.csv")
    result = onboard(robot_file, bot, 2.0)
    assert result.timing["robot_disarmed"] is False and result.timing["disarm_tries"] == 3, result.timing
    assert result.exit_code == 3 and "still reports ARMED after 3 DISARMs" in result.message, result.message
    assert bot.truth()[-1]["armed"] == 1  # (the emulator's thread ends: it held on for its run-out)
