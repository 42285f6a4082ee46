"""Generated C and the firmware core for DC-motor and stepper robots (issue 30, item 5).

The chain ends in the actuator's command: a voltage (V; the firmware gives its HAL the PWM duty
V / V_max) for ``nxtway_gs_motor``, a wheel acceleration relative to the body (rad/s^2; the
firmware integrates it into the step rate its HAL gives the A4988, microsteps/s) for
``balancebug_stepper``. Judged against independent references: the Python design's K and N
(``simulation.closed_loop.design``, what ``twabr run`` runs), the robot file's limits, and the
actuator's own formula (duty = V / V_max; step rate = the integral of the acceleration times the
microsteps per radian, held within max_step_rate), all in virtual time.
"""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from conftest import run_cli
from twabr_drake.hardware import firmware_core, protocol

ROBOTS = ("nxtway_gs_motor", "balancebug_stepper")
# and the two owner robots (an 8 kg hoverboard-wheel DC robot, a 0.35 kg NEMA 8 stepper robot)
OWN_ROBOTS = ("tests/data/hoverboard_dc.yaml", "tests/data/small_stepper.yaml")
CODES = {"nxtway_gs_motor": protocol.ACTUATOR_CODES["dc_motor"], "balancebug_stepper": protocol.ACTUATOR_CODES["stepper"],
         OWN_ROBOTS[0]: protocol.ACTUATOR_CODES["dc_motor"], OWN_ROBOTS[1]: protocol.ACTUATOR_CODES["stepper"]}
HOST_FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror")
ARM_FLAGS = ("-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2", "-Wall",
             "-Wextra", "-pedantic", "-Werror")
HOST_CC = shutil.which("gcc") or shutil.which("cc")
ARM_CC = shutil.which("arm-none-eabi-gcc")


def _args(robot, controller, out):
    from twabr_drake.cli.commands import build_parser

    return build_parser().parse_args(["codegen", "--params", robot, "--controller", controller, "--precision",
                                      "single", "--output", str(out)])


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """{(robot, controller): the CLI's output folder} for the observer and pole loops of both robots."""
    out = {}
    for robot in ROBOTS + OWN_ROBOTS:
        for controller in ("observer", "pole") if robot in ROBOTS else ("observer",):
            folder = tmp_path_factory.mktemp(f"{Path(robot).stem}_{controller}")
            run_cli("codegen", "--params", robot, "--controller", controller, "--precision", "single", "--output",
                    folder, "--overwrite", check=True)
            out[robot, controller] = folder
    return out


def _compile(cc, flags, sources, includes, defines=(), out=None):
    cmd = [cc, *flags, *(f"-I{i}" for i in includes), *defines, "-c", *map(str, sources)]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=out)


@pytest.mark.parametrize("robot", ROBOTS + OWN_ROBOTS)
def test_codegen_single_compiles_warning_free_for_the_host_and_the_cortex_m4(robot, generated, tmp_path):
    """The chain alone and the firmware core built with it (TWABR_WITH_CONTROLLER, the robot's
    TWABR_ACTUATOR): no warning with -Wall -Wextra -pedantic -Werror, host gcc and arm-none-eabi-gcc."""
    if HOST_CC is None:
        pytest.skip("no host C compiler")
    gen, fw = generated[robot, "observer"], firmware_core.firmware_dir()
    core = [fw / "twabr_link.c", fw / "twabr_robot.c"]
    defines = ("-DTWABR_WITH_CONTROLLER=1", f"-DTWABR_ACTUATOR={CODES[robot]}")
    compilers = [(HOST_CC, HOST_FLAGS)] + ([(ARM_CC, ARM_FLAGS)] if ARM_CC else [])
    for cc, flags in compilers:
        for sources, defs in (([gen / "twabr_controller.c"], ()), (core + [gen / "twabr_controller.c"], defines)):
            proc = _compile(cc, flags, sources, [gen, fw], defs, out=tmp_path)
            assert proc.returncode == 0 and not proc.stderr.strip(), f"{cc}: {proc.stderr}"
    if ARM_CC is None:
        pytest.skip("Cortex-M4 build not checked: no arm-none-eabi-gcc (gcc-arm-none-eabi); the host build is")


@pytest.mark.parametrize("robot", ROBOTS)
def test_a_core_built_for_another_actuator_does_not_compile(robot, generated, tmp_path):
    """A stepper's or DC motor's controller in a torque firmware (TWABR_ACTUATOR left at 0): #error, naming it."""
    if HOST_CC is None:
        pytest.skip("no host C compiler")
    gen, fw = generated[robot, "observer"], firmware_core.firmware_dir()
    proc = _compile(HOST_CC, HOST_FLAGS, [fw / "twabr_robot.c"], [gen, fw], ("-DTWABR_WITH_CONTROLLER=1",),
                    out=tmp_path)
    assert proc.returncode != 0 and "generated for another actuator" in proc.stderr


@pytest.mark.parametrize("robot", ROBOTS)
def test_header_names_the_command_unit_and_its_limit(robot, generated):
    from twabr_drake.controllers.control_section import load_robot

    a = load_robot(robot).actuator
    c = firmware_core.controller_constants(generated[robot, "observer"])
    text = (generated[robot, "observer"] / "twabr_controller.h").read_text()
    assert c["TWABR_CONTROLLER_ACTUATOR"] == CODES[robot]
    assert f'TWABR_COMMAND_UNIT "{a.command_unit}"' in text
    if a.type == "dc_motor":
        assert c["TWABR_COMMAND_LIMIT"] == a.V_max == 8.0 and c["TWABR_V_MAX"] == 8.0
    else:
        assert c["TWABR_COMMAND_LIMIT"] == a.max_acceleration == 400.0
        assert c["TWABR_MAX_STEP_RATE"] == 20000.0 and c["TWABR_MICROSTEPS_PER_REV"] == 200 * 16


def _frames(rng, n, t0=1_000_000, period_us=4000):
    """n SENSOR frames of a wobbling robot whose motion grows from small (the law within its limit)
    to large (saturated): encoder counts a random walk, tilt and gyro readings random."""
    out, enc = [], np.zeros(2)
    for k in range(n):
        size = 10 ** (-2.5 + 2.5 * k / (n - 1))  # 0.003 .. 1 of the ranges below
        theta = size * rng.uniform(-0.3, 0.3)
        enc += size * rng.integers(-300, 300, size=2)
        acc = (-8192 * math.sin(theta), rng.integers(-200, 200), 8192 * math.cos(theta))
        gyro = size * np.array([rng.integers(-2000, 2000), rng.integers(-9000, 9000), rng.integers(-2000, 2000)])
        out.append((t0 + k * period_us, int(round(enc[0])), int(round(enc[1])), *acc, *(int(g) for g in gyro), 0))
    return out


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("controller", ["observer", "pole"])
def test_the_chains_command_is_the_python_designs_law_in_the_actuators_unit(robot, controller, generated, tmp_path):
    """On states all over the range (pole: some saturating), the C's command is clip(-K x + N r, +-limit) with
    the Python design's K and N on the state the C acted on, the limit the actuator's (V_max = 8 V,
    max_acceleration = 400 rad/s^2), in single precision (1e-4 relative to the law's scale)."""
    from twabr_drake.codegen.command import codegen_loop
    from twabr_drake.codegen.sil import ChainLibrary, compile_library

    _, options, d, _, _ = codegen_loop(_args(robot, controller, tmp_path))
    limit = {"nxtway_gs_motor": 8.0, "balancebug_stepper": 400.0}[robot]
    assert options.command_limit(None) == limit
    files = {p.name: p.read_text() for p in generated[robot, controller].iterdir()}
    chain = ChainLibrary(compile_library(files), "single")
    rng = np.random.default_rng(30)
    period = round(d.Ts * 1e6)
    frames = _frames(rng, 80, period_us=period)
    reference = (0.5, 0.3)
    chain.start(frames[:10], reference)
    saturated = 0
    for frame in frames[10:]:
        u = chain.step(frame)
        x = chain.estimate()
        law = -np.asarray(d.K) @ x + np.asarray(d.N) @ np.asarray(reference)
        scale = np.abs(np.asarray(d.K)) @ np.abs(x) + np.abs(np.asarray(d.N)) @ np.abs(reference)
        expected = np.clip(law, -limit, limit)
        saturated += int(np.any(np.abs(law) > limit))
        assert np.all(np.abs(u - expected) <= 1e-4 * scale + 1e-6), (u, expected)
        assert np.all(np.abs(u) <= limit)
    if controller == "pole":  # on the sensed state the frames drive the law past its limit (the observer filters)
        assert 0 < saturated < len(frames) - 10, "the states must span both sides of the limit"


def test_dc_motor_core_gives_its_hal_the_duty_v_over_v_max():
    """Host mode on a DC-motor core: TORQUE carries volts, clipped at V_max (8 V), the HAL gets V / V_max;
    NaN as 0; disarmed 0; the core's INFO says dc_motor, V, 8 V."""
    from twabr_drake.controllers.control_section import load_robot

    a = load_robot("nxtway_gs_motor").actuator
    fw = firmware_core.FirmwareCore(torque_limit=0.379, actuator=a, info_every=protocol.INFO_EVERY)
    assert fw.command_limit == pytest.approx(8.0)
    fw.set_sensors(0, 0, (0, 0, 8192), (0, 0, 0))
    out = fw.receive(protocol.encode(protocol.ARM, 0, (protocol.MODE_HOST,), protocol.V2), 1000)
    assert [f.type for f in out] == [protocol.ARM]
    info = [f for f in protocol.FrameDecoder(accept=(protocol.INFO, protocol.SENSOR)).feed(fw.sample(2000))
            if f.type == protocol.INFO]
    assert protocol.RobotInfo.from_frame(info[0]) == protocol.RobotInfo("dc_motor", "V", 8.0)
    for seq, (sent, duty) in enumerate([((4.0, -2.0), (0.5, -0.25)), ((12.0, -9.0), (1.0, -1.0)),
                                        ((math.nan, 1.0), (0.0, 0.125))], start=1):
        fw.receive(protocol.encode(protocol.TORQUE, seq, sent, protocol.V2), 3000 + seq)
        assert fw.duty == pytest.approx(duty, abs=1e-7)
        assert fw.command == pytest.approx(np.array(duty) * 8.0, abs=1e-6)
    fw.receive(protocol.encode(protocol.DISARM, 9, (), protocol.V2), 5000)
    assert np.all(fw.duty == 0)


def test_stepper_core_integrates_the_acceleration_to_the_step_rate():
    """Host mode on a stepper core: the rate is the integral of the acceleration (clipped at 400 rad/s^2)
    times 3200 / (2 pi) microsteps per rad, at every call (it ramps between frames), held within
    max_step_rate (20000 /s); disarmed, it ramps down at max_acceleration to 0 and stays there."""
    from twabr_drake.controllers.control_section import load_robot

    a = load_robot("balancebug_stepper").actuator
    per_rad = 3200 / (2 * math.pi)
    fw = firmware_core.FirmwareCore(torque_limit=0.4, actuator=a)
    fw.set_sensors(0, 0, (0, 0, 8192), (0, 0, 0))
    fw.poll(0)
    fw.receive(protocol.encode(protocol.ARM, 0, (protocol.MODE_HOST,), protocol.V2), 0)
    fw.receive(protocol.encode(protocol.TORQUE, 1, (100.0, -1000.0), protocol.V2), 0)
    assert fw.command == pytest.approx([100.0, -400.0])
    for t_us in (2500, 5000, 7500, 10000):  # the rate ramps between the calls
        fw.poll(t_us)
        assert fw.step_rate == pytest.approx([100 * per_rad * t_us * 1e-6, -400 * per_rad * t_us * 1e-6], rel=1e-5)
    fw.receive(protocol.encode(protocol.TORQUE, 2, (-50.0, 0.0), protocol.V2), 10000)
    fw.poll(30000)
    assert fw.step_rate == pytest.approx([(100 * 0.01 - 50 * 0.02) * per_rad, -400 * 0.01 * per_rad], abs=1e-2)
    seq = 3
    for t_us in range(40000, 300001, 40000):  # 400 rad/s^2 for 0.3 s: 120 rad/s, past the 20000/s limit
        fw.receive(protocol.encode(protocol.TORQUE, seq, (400.0, 400.0), protocol.V2), t_us - 40000 + 1)
        seq += 1
        fw.poll(t_us)
    assert fw.step_rate == pytest.approx([20000.0, 20000.0])
    fw.receive(protocol.encode(protocol.DISARM, seq, (), protocol.V2), 300000)
    fw.poll(320000)  # 0.02 s at 400 rad/s^2: 8 rad/s less
    assert fw.step_rate == pytest.approx([20000 - 400 * 0.02 * per_rad] * 2, rel=1e-5)
    fw.poll(1_000_000)
    assert np.all(fw.step_rate == 0)


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("controller", ["observer", "lqi", "mpc"])
def test_sil_loop_drives_the_actuator_model_balances_and_tracks(robot, controller, tmp_path):
    """twabr simulate --codegen single on the actuator robot: the generated chain drives the DC motor's
    model (back EMF) or the stepper's (step generator, pull-out curve) through the emulator's sensor
    frames; 10 s, a 0.5 m step: upright, within 2 cm of 0.5 m at the end. The law's own limit (LQI's
    anti-windup, MPC's input bound) is the command's: 8 V, 400 rad/s^2."""
    from twabr_drake.codegen.command import simulate_codegen
    from twabr_drake.cli.commands import build_parser

    limit = {"nxtway_gs_motor": 8.0, "balancebug_stepper": 400.0}[robot]
    if controller != "observer":
        run_cli("codegen", "--params", robot, "--controller", controller, "--precision", "double", "--output",
                tmp_path / "gen", check=True)
        text = (tmp_path / "gen" / "twabr_controller.c").read_text()
        name = "LAW_TORQUE_LIMIT" if controller == "lqi" else "MPC_TORQUE_LIMIT"
        assert f"#define {name} {limit!r}" in text
    args = build_parser().parse_args(["simulate", "--params", robot, "--controller", controller, "--codegen", "single",
                                      "--ref-x", "0.5", "--json"])
    out = simulate_codegen(args, "single", duration=10.0)
    assert not out["fell"]
    assert abs(out["final_error"][0]) < 0.02, out["final_error"]
    assert out["max_abs_theta"] < 0.3


def test_the_balancebug_sketch_drives_its_steppers_at_the_cores_step_rate(tmp_path):
    """firmware/examples/balancebug_esp32 built with -DTWABR_ACTUATOR=2 (the stepper build) for this
    computer against stub Arduino headers (tests/esp32_host_stubs, not an ESP32): a held acceleration
    command of 20 rad/s^2 from its first TORQUE (0.11 s) to the watchdog (1.2 s), then the core's ramp
    down at 400 rad/s^2, issues 0.5 a t^2 x 3200 / (2 pi) steps plus the ramp's (the step timer's count)."""
    if shutil.which("g++") is None or HOST_CC is None:
        pytest.skip("no C/C++ compiler for the sketch")
    fw_dir = firmware_core.firmware_dir()
    stubs = Path(__file__).parent / "esp32_host_stubs"
    sketch = fw_dir / "examples" / "balancebug_esp32" / "balancebug_esp32.ino"
    objects = []
    for src, lang, std in [(fw_dir / "twabr_link.c", "c", "c99"), (fw_dir / "twabr_robot.c", "c", "c99"),
                           (sketch, "c++", "c++17"), (stubs / "host_main.cpp", "c++", "c++17")]:
        obj = tmp_path / (src.stem + ".o")
        cc = HOST_CC if lang == "c" else "g++"
        proc = subprocess.run([cc, f"-std={std}", "-Wall", "-Wextra", "-Werror", "-DTWABR_ACTUATOR=2", "-x", lang,
                               "-c", f"-I{fw_dir}", f"-I{stubs}", str(src), "-o", str(obj)], capture_output=True,
                              text=True)
        assert proc.returncode == 0, proc.stderr
        objects.append(str(obj))
    exe = tmp_path / "balancebug"
    subprocess.run(["g++", *objects, "-o", str(exe), "-lm"], check=True, capture_output=True)
    accel, n = 20.0, 100  # rad/s^2, TORQUE frames one every 10 ms from 0.11 s (after an ARM at 0.1 s)
    host = protocol.encode(protocol.ARM, 0) + b"".join(protocol.encode(protocol.TORQUE, i + 1, (accel, accel))
                                                         for i in range(n))
    (tmp_path / "in.bin").write_bytes(host)
    out = subprocess.run([str(exe), "1.5", str(tmp_path / "in.bin")], capture_output=True, check=True).stdout
    frames = protocol.FrameDecoder(accept=(protocol.SENSOR,)).feed(out)
    last = frames[-1].payload
    assert last[-1] == protocol.FLAG_WATCHDOG  # the host stopped at 1.1 s: tripped 100 ms later, disarmed
    per_rad = 3200 / (2 * math.pi)
    armed = 1.2 - 0.11
    rate = accel * armed  # rad/s at the watchdog, then down at 400 rad/s^2
    steps = (0.5 * accel * armed ** 2 + 0.5 * rate ** 2 / 400.0) * per_rad
    assert last[1] == last[2] and last[1] == pytest.approx(steps, rel=0.01)


@pytest.mark.parametrize("robot", ROBOTS)
def test_the_core_with_the_chain_on_the_cortex_m4_drives_as_the_host_build(robot, generated, tmp_path):
    """The firmware core built for the actuator with the generated observer chain, on QEMU's Cortex-M4F
    (mps2-an386) over tests/test_mcu.py's onboard script (v1 then v2, REFERENCE, replays, the watchdog,
    a fall): every byte it sends and its HAL output after each sample (a DC motor's duty, a stepper's
    step rate) are the host build's (FirmwareCore), within newlib's and glibc's last bits of atan2f."""
    from test_mcu import _script
    from twabr_drake.controllers.control_section import load_robot
    from twabr_drake.hardware import mcu

    missing = mcu.toolchain_missing()
    if missing:
        pytest.skip(missing)
    a = load_robot(robot).actuator
    gen = generated[robot, "observer"]
    chunks, samples = _script(np.random.default_rng(30), True)
    limit = load_robot(robot).params.torque_limit
    run = mcu.run_core_on_mcu(chunks, samples, torque_limit=limit, controller_dir=gen, actuator=a,
                              info_every=protocol.INFO_EVERY, workdir=tmp_path)
    fw = firmware_core.FirmwareCore(torque_limit=limit, controller_dir=gen, actuator=a, info_every=protocol.INFO_EVERY)
    out, hal, c = b"", [], 0
    for t, enc_r, enc_l, acc, gyro, faults in samples:
        while c < len(chunks) and chunks[c][0] <= t:
            fw.receive(chunks[c][1], chunks[c][0])
            c += 1
        fw.set_hal_flags(fell=bool(faults & protocol.FLAG_FELL), watchdog=bool(faults & protocol.FLAG_WATCHDOG),
                         steps_lost=bool(faults & protocol.FLAG_STEPS_LOST))
        fw.set_sensors(enc_r, enc_l, acc, gyro)
        out += fw.sample(t)
        hal.append(fw.duty if a.type == "dc_motor" else fw.step_rate)
    hal = np.array(hal)
    frames = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY, protocol.INFO)).feed(run.output)
    assert {f.type for f in frames} == {protocol.SENSOR, protocol.TELEMETRY, protocol.INFO}
    info = protocol.RobotInfo.from_frame(next(f for f in frames if f.type == protocol.INFO))
    assert info == protocol.RobotInfo(a.type, a.command_unit, a.command_limit(None))
    scale = 1.0 if a.type == "dc_motor" else a.max_step_rate
    assert np.any(hal != 0) and np.all(np.abs(hal) <= scale)
    np.testing.assert_allclose(run.torque, hal, rtol=0, atol=1e-4 * scale)
    same = np.array_equal(run.torque, hal)
    print(f"{robot}: Cortex-M4F HAL output {'bit for bit' if same else 'within 1e-4'} the host build's; "
          f"max |diff| {np.max(np.abs(run.torque - hal)):.3g}; bytes {'equal' if run.output == out else 'differ'}")
    if same:
        assert run.output == out  # the same bits: every frame byte for byte
