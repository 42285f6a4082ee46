"""``twabr run --onboard`` against ``robot-emulator --firmware`` for DC-motor and stepper robots, and the
protocol v2 actuator handshake (issue 30, item 5).

The robot is ``FirmwareEmulator``: the C firmware core built for the robot's actuator with the
generated observer chain (``twabr codegen --precision single``) as its logic, its HAL output (the
PWM duty of a DC motor, the step rate of a stepper) driving the actuator's model in front of the
plant; lockstep (virtual time). What is judged comes from the emulator's truth file (the plant's
state while the robot was armed), not from the host's figures.
"""

from __future__ import annotations

import csv
import queue
import re
import threading

import numpy as np
import pytest

from conftest import run_cli
from twabr_drake.hardware import firmware_core, protocol

if firmware_core.compiler_missing():
    pytest.skip(f"onboard mode not tested: {firmware_core.compiler_missing()}", allow_module_level=True)

from twabr_drake.hardware.driver import ArmRefused, HardwareDriver  # noqa: E402
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp  # noqa: E402
from twabr_drake.hardware.firmware_emulator import FirmwareEmulator  # noqa: E402
from twabr_drake.hardware.onboard import run_onboard  # noqa: E402

ROBOTS = ("nxtway_gs_motor", "balancebug_stepper")
CONTROLLER = "observer"
TARGET = 0.5  # m
DURATION = 10.0  # s


def _robot(name):
    from twabr_drake.controllers.control_section import load_robot

    return load_robot(name)


def _loop(robot_file, reference):
    """The loop `twabr run` plans for this robot (its actuator in the options), the reference's rates."""
    from twabr_drake.controllers.options import loop_options
    from twabr_drake.hardware.run import run_options
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    actuator = None if robot_file.actuator.is_ideal_torque else robot_file.actuator
    options = run_options(CONTROLLER, robot_file.params,
                          loop_options(robot_file.control, CONTROLLER, robot_params=robot_file.design_params,
                                       tilt_limit=robot_file.link.tilt_limit, actuator=actuator), lockstep=True)
    plan = plan_loop_reference(robot_file.params, options, reference, robot_file.link.tilt_limit, shape=True,
                               on_robot=True)
    return options, rates_of(plan)


class Robot:
    """An emulator in a thread of this process serving one host on loopback, in lockstep."""

    def __init__(self, emulator, truth_path):
        self.emulator, self.truth_path = emulator, truth_path
        lines = queue.Queue()
        self.thread = threading.Thread(target=serve_tcp, args=(emulator, "127.0.0.1:0", lines.put, True), daemon=True)
        self.thread.start()
        self.url = re.search(r"socket://\S+", lines.get(timeout=60)).group(0)

    def truth(self):
        self.thread.join(120)
        assert not self.thread.is_alive(), "the emulator did not stop when the host left"
        with open(self.truth_path) as f:
            return [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    out = {}
    for name in ROBOTS:
        folder = tmp_path_factory.mktemp(name)
        run_cli("codegen", "--params", name, "--controller", CONTROLLER, "--precision", "single", "--output", folder,
                "--overwrite", check=True)
        out[name] = folder
    return out


def _firmware_robot(robot_file, gen, tmp_path, actuator="file"):
    actuator = robot_file.actuator if actuator == "file" else actuator
    emulator = FirmwareEmulator(robot_file.params, EmulatorSettings(counts_per_rev=robot_file.sensors.counts_per_rev,
                                                                    max_time=60.0),
                                truth_path=tmp_path / "truth.csv", controller_dir=gen, actuator=actuator)
    return Robot(emulator, tmp_path / "truth.csv")


@pytest.mark.parametrize("name", ROBOTS)
def test_onboard_balances_10_s_and_tracks_half_a_metre(name, generated, tmp_path):
    """The robot's own generated controller through its actuator: 10 s armed, upright (|theta| < 0.3 rad,
    the tilt limit 0.8), x within 2 cm of 0.5 m at the end (the truth), its command within the actuator's
    limit (8 V, 400 rad/s^2), no lost steps; the run reports the robot's actuator and ends disarmed."""
    robot_file = _robot(name)
    bot = _firmware_robot(robot_file, generated[name], tmp_path)
    options, rates = _loop(robot_file, (TARGET, 0.0))
    result = run_onboard(bot.url, robot_file.params, options, DURATION, (TARGET, 0.0), rates, link=robot_file.link,
                         lockstep=True)
    truth = bot.truth()
    report = result.report()
    assert result.exit_code == 0 and not result.fault, result.message
    assert report["robot_disarmed"] is True
    a = robot_file.actuator
    assert report["robot_actuator"] == {"actuator": a.type, "unit": a.command_unit,
                                        "command_limit": a.command_limit(robot_file.params)}
    armed = [r for r in truth if r["armed"] == 1]
    assert armed[-1]["t"] - armed[0]["t"] >= DURATION - 0.05
    theta = np.array([r["theta"] for r in armed])
    assert np.max(np.abs(theta)) < 0.3
    assert armed[-1]["x"] == pytest.approx(TARGET, abs=0.02)
    command = np.array([[r["T_r"], r["T_l"]] for r in armed])
    assert np.max(np.abs(command)) <= a.command_limit(robot_file.params) + 1e-6
    assert not bot.emulator.lost_steps


def test_stepper_plant_follows_the_step_rate_the_core_gives_its_hal(generated, tmp_path):
    """The firmware emulator's stepper runs at the core's step rate: after a short onboard run the plant's
    step generator rate equals the core's (float32 rounding), and the wheels' speed is that rate."""
    robot_file = _robot("balancebug_stepper")
    bot = _firmware_robot(robot_file, generated["balancebug_stepper"], tmp_path)
    options, rates = _loop(robot_file, (TARGET, 0.0))
    result = run_onboard(bot.url, robot_file.params, options, 2.0, (TARGET, 0.0), rates, link=robot_file.link,
                         lockstep=True)
    assert result.exit_code == 0, result.message
    bot.truth()
    emu = bot.emulator
    context = emu._stepper.GetMyContextFromRoot(emu.context)
    plant_rate = emu._stepper.GetOutputPort("step_rate").Eval(context)
    assert plant_rate == pytest.approx(emu.core.step_rate, abs=0.05)


def _host_driver(url, robot_file, lockstep=True):
    actuator = None if robot_file.actuator.is_ideal_torque else robot_file.actuator
    return HardwareDriver(url, robot_file.params, link=robot_file.link, lockstep=lockstep,
                          command_limit=robot_file.actuator.command_limit(robot_file.params), actuator=actuator)


@pytest.mark.parametrize("robot_of_file,robot_of_emulator", [("balancebug_stepper", "balancebug"),
                                                            ("nxtway_gs_motor", "balancebug_stepper"),
                                                            ("balancebug", "nxtway_gs_motor")])
@pytest.mark.parametrize("firmware", [False, True])
def test_a_robot_announcing_another_actuator_is_refused_before_arm(robot_of_file, robot_of_emulator, firmware,
                                                                   tmp_path):
    """Host mode: the robot announces its actuator (v2 INFO) and the host whose robot file says
    otherwise refuses to arm, naming both; no ARM reaches the robot (it never armed)."""
    emulated, hosted = _robot(robot_of_emulator), _robot(robot_of_file)
    settings = EmulatorSettings(counts_per_rev=emulated.sensors.counts_per_rev, max_time=20.0)
    cls = FirmwareEmulator if firmware else RobotEmulator
    emulator = cls(emulated.params, settings, truth_path=tmp_path / "truth.csv", actuator=emulated.actuator)
    bot = Robot(emulator, tmp_path / "truth.csv")
    driver = _host_driver(bot.url, hosted)
    try:
        driver.calibrate(0.5)
        assert driver.robot_info is not None and driver.robot_info.actuator == emulated.actuator.type
        with pytest.raises(ArmRefused, match=f"announces actuator type {emulated.actuator.type}.*robot file says "
                                             f"type {hosted.actuator.type}"):
            driver.arm()
    finally:
        driver.close()
    bot.truth()
    assert not emulator.ever_armed


@pytest.mark.parametrize("name", ROBOTS)
def test_the_same_actuator_arms_and_a_torque_file_against_a_silent_robot_arms(name, tmp_path):
    """The robot's own file arms (host mode, v2, INFO matches); a robot that does not announce (a firmware
    from before INFO: torque) arms a torque file only."""
    robot_file = _robot(name)
    emulator = RobotEmulator(robot_file.params, EmulatorSettings(counts_per_rev=robot_file.sensors.counts_per_rev,
                                                                 max_time=20.0),
                             truth_path=tmp_path / "truth.csv", actuator=robot_file.actuator)
    bot = Robot(emulator, tmp_path / "truth.csv")
    driver = _host_driver(bot.url, robot_file)
    try:
        driver.calibrate(0.5)
        driver.arm()
    finally:
        driver.close()
    bot.truth()
    assert emulator.ever_armed
    assert protocol.unannounced_mismatch("torque") is None
    assert "has not announced its actuator" in protocol.unannounced_mismatch(robot_file.actuator.type)


def test_onboard_host_with_another_actuators_file_is_refused_before_arm(generated, tmp_path):
    """Onboard mode: a stepper firmware (its generated chain) and a host with the DC-motor file: refused
    before the REFERENCE and the ARM (exit as a refused ARM: ConnectionError), the robot never armed."""
    stepper, motor = _robot("balancebug_stepper"), _robot("nxtway_gs_motor")
    bot = _firmware_robot(stepper, generated["balancebug_stepper"], tmp_path)
    options, rates = _loop(motor, (0.0, 0.0))
    with pytest.raises(ConnectionError, match="announces actuator type stepper"):
        run_onboard(bot.url, stepper.params, options, 1.0, (0.0, 0.0), rates, link=stepper.link, lockstep=True)
    bot.truth()
    assert not bot.emulator.ever_armed


def test_check_robot_with_a_stepper_file_stops_before_arm_on_a_torque_robot(tmp_path):
    """`twabr check-robot --params balancebug_stepper` against a torque robot on its stand: stopped after the
    rest step with the robot's announcement and the file's type named, exit 3, the robot never armed."""
    import subprocess
    import sys

    from conftest import REPO

    truth = tmp_path / "truth.csv"
    emu = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", "robot-emulator", "--listen", "127.0.0.1:0",
                            "--lockstep", "--on-stand", "--truth", str(truth), "--max-time", "60"],
                           stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
        out = run_cli("check-robot", "--port", url, "--lockstep", "--params", "balancebug_stepper", "--watch-truth",
                      truth, timeout=120)
    finally:
        emu.terminate()
        emu.wait(30)
    assert out.returncode == 3, out.stdout + out.stderr
    assert "announces actuator type torque" in out.stdout + out.stderr
    with open(truth) as f:
        assert all(row["armed"] == "0" for row in csv.DictReader(f))


@pytest.mark.parametrize("name", ROBOTS)
def test_cli_run_onboard_against_robot_emulator_firmware(name, generated, tmp_path):
    """The commands of the docs as two processes, lockstep: `twabr robot-emulator --params R --firmware
    --controller-dir gen/` and `twabr run --params R --onboard --ref-x 0.5 --duration 10`: exit 0, the
    robot's actuator in --json, and the emulator's truth within 2 cm of 0.5 m at the end of the armed run."""
    import json
    import subprocess
    import sys

    from conftest import REPO

    truth = tmp_path / "truth.csv"
    emu = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", "robot-emulator", "--params", name, "--listen",
                            "127.0.0.1:0", "--lockstep", "--firmware", "--controller-dir", str(generated[name]),
                            "--truth", str(truth), "--max-time", "60"], stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
        out = run_cli("run", "--params", name, "--port", url, "--onboard", "--lockstep", "--ref-x", TARGET,
                      "--duration", DURATION, "--json", timeout=300)
        emu.wait(120)
    finally:
        if emu.poll() is None:
            emu.terminate()
            emu.wait(30)
    assert out.returncode == 0, out.stderr
    report = json.loads(out.stdout)
    assert report["robot_actuator"]["actuator"] == _robot(name).actuator.type
    with open(truth) as f:
        armed = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f) if row["armed"] == "1"]
    assert armed[-1]["t"] - armed[0]["t"] >= DURATION - 0.05
    assert max(abs(r["theta"]) for r in armed) < 0.3
    assert armed[-1]["x"] == pytest.approx(TARGET, abs=0.02)


HOVERBOARD = "tests/data/hoverboard_dc.yaml"  # an 8 kg body on 0.085 m DC hub wheels at 36 V (issue 30)
SMALL_STEPPER = "tests/data/small_stepper.yaml"  # 0.35 kg on 42 mm wheels, NEMA 8 steppers (issue 30)


@pytest.mark.parametrize("robot", [SMALL_STEPPER, HOVERBOARD])
def test_robots_written_from_the_docs_balance_onboard(robot, tmp_path):
    """The issue's two owner robots through the whole chain, as the docs say: (the hoverboard: its
    observer from `design --auto`, the default poles drag the motor's fast modes) `codegen --precision
    single`, `robot-emulator --firmware --controller-dir`, `run --onboard --ref-x 0.5 --duration 10`:
    upright, within 2 cm of 0.5 m at the end (the emulator's truth), the command within its limit."""
    import subprocess
    import sys

    from conftest import REPO, shared_design

    gains = []
    if robot == HOVERBOARD:
        gains_file = tmp_path / "gains.yaml"
        proc = shared_design("--params", robot, "--controller", CONTROLLER, "--auto", "--max-time", "240",
                             output=gains_file)
        assert proc.returncode == 0, proc.stderr
        gains = ["--gains", gains_file]
    gen = tmp_path / "gen"
    run_cli("codegen", "--params", robot, *gains, "--controller", CONTROLLER, "--precision", "single", "--output", gen,
            check=True)
    truth = tmp_path / "truth.csv"
    emu = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", "robot-emulator", "--params", robot, "--listen",
                            "127.0.0.1:0", "--lockstep", "--firmware", "--controller-dir", str(gen), "--truth",
                            str(truth), "--max-time", "60"], stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
        out = run_cli("run", "--params", robot, *gains, "--port", url, "--onboard", "--lockstep", "--ref-x", TARGET,
                      "--duration", DURATION, timeout=300)
        emu.wait(120)
    finally:
        if emu.poll() is None:
            emu.terminate()
            emu.wait(30)
    assert out.returncode == 0, out.stderr
    a = _robot(robot).actuator
    with open(truth) as f:
        armed = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f) if row["armed"] == "1"]
    assert armed[-1]["t"] - armed[0]["t"] >= DURATION - 0.05
    assert max(abs(r["theta"]) for r in armed) < 0.3
    assert armed[-1]["x"] == pytest.approx(TARGET, abs=0.02)
    assert max(max(abs(r["T_r"]), abs(r["T_l"])) for r in armed) <= a.command_limit(_robot(robot).params) + 1e-6


def _types_after(out):
    return [f.type for f in protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.INFO)).feed(out)]


def test_info_is_sent_as_docs_protocol_says_by_the_core_and_the_python_emulator():
    """docs/protocol.md: no INFO in version 1; INFO before the next SENSOR frame once the host speaks v2, then
    while disarmed before every 10th SENSOR frame, none while armed; the firmware core and the Python emulator
    alike (the same frame types in the same order), each INFO naming the robot's actuator."""
    a = _robot("balancebug_stepper").actuator
    core = firmware_core.FirmwareCore(torque_limit=0.4, actuator=a, info_every=protocol.INFO_EVERY)
    core.set_sensors(0, 0, (0, 0, 8192), (0, 0, 0))
    emu = RobotEmulator(_robot("balancebug_stepper").params, EmulatorSettings(), actuator=a)
    script = {3: protocol.encode(protocol.HEARTBEAT, 0, (), protocol.V1),
              5: protocol.encode(protocol.HEARTBEAT, 1, (), protocol.V2),
              30: protocol.encode(protocol.ARM, 2, (protocol.MODE_HOST,), protocol.V2),
              45: protocol.encode(protocol.DISARM, 3, (), protocol.V2)}
    core_types, emu_types = [], []
    for k in range(60):
        t = (k + 1) * 5000
        if k in script:
            core.receive(script[k], t - 1000)
            for frame in emu.decoder.feed(script[k]):
                emu.handle(frame, t * 1e-6 - 1e-3)
        if 30 <= k < 45:  # armed: the host feeds the watchdog
            hb = protocol.encode(protocol.HEARTBEAT, 100 + k, (), protocol.V2)
            core.receive(hb, t - 500)
            for frame in emu.decoder.feed(hb):
                emu.handle(frame, t * 1e-6 - 5e-4)
        core_types.append(_types_after(core.take_output() + core.sample(t)))
        emu.t = t * 1e-6
        emu_types.append(_types_after(emu.sensor_frame()))
    info_at = [k for k, types in enumerate(core_types) if protocol.INFO in types]
    # the host's first v2 frame before frame 5; disarmed frames counted (the count waits while armed, 30..44)
    assert info_at == [5, 15, 25, 50], info_at
    assert all(protocol.INFO not in core_types[k] for k in range(30, 45))  # armed: none
    assert all(types[-1] == protocol.SENSOR for types in core_types)
    assert emu_types == core_types
    frames = protocol.FrameDecoder(accept=(protocol.INFO,)).feed(core.sample(400000))
    assert all(protocol.RobotInfo.from_frame(f) == protocol.RobotInfo("stepper", "rad/s^2", 400.0) for f in frames)


@pytest.mark.parametrize("name", ROBOTS)
def test_cli_host_mode_against_the_firmware_core_of_the_actuator(name, tmp_path):
    """Host mode on the firmware built for the actuator (`robot-emulator --params R --firmware`, no controller):
    the host's controller sends V or rad/s^2 in TORQUE, the core clips and turns it into the duty or the step
    rate that drives the plant's actuator; 10 s, 0.5 m: upright and within 2 cm at the end (the truth)."""
    import subprocess
    import sys

    from conftest import REPO

    truth = tmp_path / "truth.csv"
    emu = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", "robot-emulator", "--params", name, "--listen",
                            "127.0.0.1:0", "--lockstep", "--firmware", "--truth", str(truth), "--max-time", "60"],
                           stdout=subprocess.PIPE, text=True, cwd=REPO)
    try:
        url = re.search(r"socket://\S+", emu.stdout.readline()).group(0)
        out = run_cli("run", "--params", name, "--port", url, "--lockstep", "--ref-x", TARGET, "--duration", DURATION,
                      timeout=300)
        emu.wait(120)
    finally:
        if emu.poll() is None:
            emu.terminate()
            emu.wait(30)
    assert out.returncode == 0, out.stderr
    with open(truth) as f:
        armed = [{k: float(v) for k, v in row.items()} for row in csv.DictReader(f) if row["armed"] == "1"]
    assert armed[-1]["t"] - armed[0]["t"] >= DURATION - 0.05
    assert max(abs(r["theta"]) for r in armed) < 0.3
    assert armed[-1]["x"] == pytest.approx(TARGET, abs=0.02)


def test_a_chain_for_another_actuator_or_limit_is_refused_by_the_firmware_emulator(generated, tmp_path):
    """robot-emulator --controller-dir: a DC motor's chain on a stepper robot, or a stepper chain for another
    max_acceleration, is refused naming the type or the limit (no core built with the wrong command)."""
    import dataclasses

    from twabr_drake.errors import InputError

    stepper = _robot("balancebug_stepper")
    settings = EmulatorSettings(counts_per_rev=stepper.sensors.counts_per_rev)
    with pytest.raises(InputError, match="actuator type dc_motor, the robot's actuator is type stepper"):
        FirmwareEmulator(stepper.params, settings, controller_dir=generated["nxtway_gs_motor"],
                         actuator=stepper.actuator)
    other = dataclasses.replace(stepper.actuator, max_acceleration=300.0)
    with pytest.raises(InputError, match="TWABR_COMMAND_LIMIT = 400.*command limit \\(rad/s\\^2\\) = 300"):
        FirmwareEmulator(stepper.params, settings, controller_dir=generated["balancebug_stepper"], actuator=other)


def test_lost_steps_reach_the_firmware_cores_flags():
    """The firmware emulator's stepper losing steps (its plant past the pull-out torque) is the HAL fault
    STEPS_LOST the core puts in its SENSOR frames, as the Python emulator does."""
    r = _robot("balancebug_stepper")
    emu = FirmwareEmulator(r.params, EmulatorSettings(counts_per_rev=r.sensors.counts_per_rev), actuator=r.actuator)
    flags = lambda: protocol.FrameDecoder(accept=(protocol.SENSOR,)).feed(emu.sensor_frame())[-1].payload[9]  # noqa
    assert not flags() & protocol.FLAG_STEPS_LOST
    emu.lost_steps = 4  # as step() sets it from the plant's lost_steps
    assert flags() & protocol.FLAG_STEPS_LOST


@pytest.mark.parametrize("name", ROBOTS)
def test_a_cut_link_leaves_the_actuator_robot_holding_itself(name, generated, tmp_path):
    """Lost host (docs/protocol.md, HOLD) with the actuator's firmware: the link is cut 3 s after the host's
    first frame; the robot's own chain keeps driving its duty or step rate and holds it upright where it was
    for the emulator's 5 s run-out (|theta| < 0.05 rad, |x| < 5 cm), still armed (HOLD)."""
    robot_file = _robot(name)
    emulator = FirmwareEmulator(robot_file.params, EmulatorSettings(
        counts_per_rev=robot_file.sensors.counts_per_rev, max_time=60.0, disconnect_after=3.0, run_out=5.0),
        truth_path=tmp_path / "truth.csv", controller_dir=generated[name], actuator=robot_file.actuator)
    bot = Robot(emulator, tmp_path / "truth.csv")
    options, rates = _loop(robot_file, (0.0, 0.0))
    result = run_onboard(bot.url, robot_file.params, options, DURATION, (0.0, 0.0), rates, link=robot_file.link,
                         lockstep=True)
    truth = bot.truth()
    assert "link lost" in result.message and "no DISARM sent" in result.message
    cut = max(r["t"] for r in truth) - 5.0  # the run-out: 5 s after the host left
    after = [r for r in truth if r["t"] > cut]
    assert after[-1]["t"] - after[0]["t"] >= 4.9
    assert all(r["armed"] == 1 for r in after)
    assert max(abs(r["theta"]) for r in after) < 0.05 and max(abs(r["x"]) for r in after) < 0.05
    assert emulator.status_flags() & protocol.FLAG_HOLD
