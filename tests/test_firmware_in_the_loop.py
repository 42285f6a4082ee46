"""Firmware in the loop: the C firmware core as the robot's logic, the project's plant as its physics.

Every lockstep link test of ``test_link_lockstep.py`` that takes the ``robot`` fixture (balance,
drops and corruption, MPC over the link, link cut, FELL, WATCHDOG, latency refused and measured,
an encoder jump, a tilted robot) runs here again, unchanged, against :class:`FirmwareEmulator`; then the
firmware's own paths: sessions and replays over the socket, onboard mode with the controller
test double (TELEMETRY, a link cut stops it within 100 ms, DISARM disarms).
"""

import inspect
import math
import queue
import re
import socket
import threading
from pathlib import Path

import numpy as np
import pytest

import test_link_lockstep
from twabr_drake.hardware import firmware_core, protocol

if firmware_core.compiler_missing():
    pytest.skip(f"firmware in the loop not tested: {firmware_core.compiler_missing()}", allow_module_level=True)

from twabr_drake.hardware.emulator import EmulatorSettings, serve_tcp  # noqa: E402
from twabr_drake.hardware.firmware_emulator import FirmwareEmulator, make_emulator  # noqa: E402

TEST_DOUBLE = Path(__file__).parent / "firmware_test_double"


class FirmwareRobot(test_link_lockstep.Robot):
    """test_link_lockstep.Robot with the firmware core as the robot's logic."""

    def __init__(self, params, tmp_path, controller_dir=None, **settings):
        self.truth_path = tmp_path / "truth.csv"
        self.emulator = FirmwareEmulator(params, EmulatorSettings(max_time=60.0, **settings),
                                         truth_path=self.truth_path, controller_dir=controller_dir)
        lines = queue.Queue()
        self.thread = threading.Thread(target=serve_tcp, args=(self.emulator, "127.0.0.1:0", lines.put, True),
                                       daemon=True)
        self.thread.start()
        self.url = re.search(r"socket://\S+", lines.get(timeout=30)).group(0)
        self.lines = lines


@pytest.fixture
def robot(params, tmp_path):
    return lambda **settings: FirmwareRobot(params, tmp_path, **settings)


# The lockstep link tests over the `robot` fixture, collected here with the fixture above (and
# any other fixture that module defines, so they resolve here too).
for _name, _obj in vars(test_link_lockstep).copy().items():
    if _name != "robot" and (hasattr(_obj, "_pytestfixturefunction")
                             or type(_obj).__name__ == "FixtureFunctionDefinition"):
        globals()[_name] = _obj
for _name, _test in inspect.getmembers(test_link_lockstep, inspect.isfunction):
    if _name.startswith("test_") and "robot" in inspect.signature(_test).parameters:
        globals()[_name] = _test
del _name, _obj, _test


def test_the_lockstep_tests_were_collected():
    names = [n for n in globals() if n.startswith("test_") and n != "test_the_lockstep_tests_were_collected"]
    assert {"test_balances_and_logs_every_sample", "test_dropped_and_corrupted_frames_balance",
            "test_link_cut_is_a_fault_with_zero_torque", "test_the_robots_flags_stop_the_run"} <= set(names)
    assert len(names) >= 9


def test_make_emulator_picks_the_logic(params):
    assert type(make_emulator(params, EmulatorSettings())).__name__ == "RobotEmulator"
    assert isinstance(make_emulator(params, EmulatorSettings(), firmware=True), FirmwareEmulator)


# ---------------------------------------------------------------- a raw host over the socket
class RawHost:
    """A lockstep host written out by hand: frames in, the robot's frames and SYNC out."""

    def __init__(self, url, version=protocol.V2):
        host, port = url.removeprefix("socket://").rsplit(":", 1)
        self.sock = socket.create_connection((host, int(port)), timeout=10)
        self.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY, protocol.SYNC))
        self.seq, self.version = 0, version

    def send(self, msg, payload=(), seq=None):
        self.sock.sendall(protocol.encode(msg, self.seq if seq is None else seq, payload, self.version))
        if seq is None:
            self.seq += 1

    def period(self, msg=protocol.HEARTBEAT, payload=()):
        """Send one frame that advances the robot, return the frames up to its SYNC."""
        self.send(msg, payload)
        frames = []
        while not frames or frames[-1].type != protocol.SYNC:
            data = self.sock.recv(65536)
            assert data, "the robot closed the link"
            frames += self.decoder.feed(data)
        return frames

    def close(self):
        self.sock.close()


def test_a_replayed_arm_over_the_link_does_not_rearm(params, tmp_path):
    bot = FirmwareRobot(params, tmp_path)
    host = RawHost(bot.url, protocol.V1)
    for _ in range(5):
        host.period()
    host.send(protocol.ARM, seq=host.seq)  # seq 5
    arm_seq = host.seq
    host.seq += 1
    armed = host.period()
    assert armed[-2].payload[-1] & protocol.FLAG_ARMED
    host.send(protocol.DISARM)
    host.period()
    host.send(protocol.ARM, seq=arm_seq)  # the old ARM again
    frames = host.period()
    assert not frames[-2].payload[-1] & protocol.FLAG_ARMED
    host.close()
    bot.truth()
    assert bot.emulator.core.stats.replayed == 1


class _Sink:
    def __init__(self):
        self.data = b""

    def write(self, data):
        self.data += data


def test_onboard_mode_telemetry_link_cut_and_disarm(params):
    """Onboard mode with the controller test double (not a controller: the robot is not expected
    to balance), driven period by period in robot time: TELEMETRY once per control period after
    its SENSOR frame, the torque applied is the double's, a silent host stops it within 100 ms
    (issue 31: HOLD, armed, not a stop), a REFERENCE resumes, DISARM disarms it."""
    emu = FirmwareEmulator(params, EmulatorSettings(), controller_dir=TEST_DOUBLE)
    per_period = emu.frames_per_period()
    decoder = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY))
    seq = 0

    def send(msg, payload=()):
        nonlocal seq
        for piece in emu.decoder.feed(protocol.encode(msg, seq, payload, protocol.V2)):
            emu.handle(piece, emu.t)
        seq += 1

    def period():
        sink = _Sink()
        for _ in range(per_period):
            emu._tick(sink, emu.t)
        return decoder.feed(sink.data)

    for _ in range(60):  # 0.6 s at rest before ARM
        send(protocol.HEARTBEAT)
        period()
    send(protocol.REFERENCE, (0.0, 0.0))
    send(protocol.ARM, (protocol.MODE_ONBOARD,))
    for _ in range(3):
        send(protocol.HEARTBEAT)
        frames = period()
        assert [f.type for f in frames] == [protocol.SENSOR, protocol.TELEMETRY, protocol.SENSOR]
        telemetry = frames[1].payload
        assert telemetry[7] & protocol.FLAG_ONBOARD and telemetry[7] & protocol.FLAG_ARMED
        assert telemetry[1][1] == 0.5 / emu.dt  # the double saw the last 0.5 s of samples before ARM
        assert emu.core.torque.tolist() == pytest.approx(telemetry[2:4], abs=1e-7)
    assert np.any(emu.core.torque != 0)  # the double's torque reaches the plant
    t_cut = emu.t  # the host goes quiet: the robot's clock runs on; after the watchdog time it holds (issue 31)
    while not emu.core.holding:
        frames = period()
        assert emu.armed and emu.t - t_cut <= 0.1 + emu.dt + 1e-9
    assert not emu.watchdog_tripped and emu.core.onboard
    assert [f for f in period() if f.type == protocol.TELEMETRY][0].payload[7] & protocol.FLAG_HOLD
    send(protocol.REFERENCE, (0.0, 0.0))  # the host is back (the double lets the robot lean: no new ARM)
    period()
    assert emu.armed and emu.core.onboard and not emu.core.holding
    send(protocol.DISARM)
    period()
    assert not emu.armed and emu.core.torque.tolist() == [0.0, 0.0]


def _generated_controller(robot_name, controller, out_dir, reference, precision="single"):
    """`twabr codegen`'s files for the loop `twabr run` runs (as tests/test_codegen.py builds it)."""
    from twabr_drake.codegen.chain import emit
    from twabr_drake.controllers.control_section import load_robot
    from twabr_drake.controllers.options import loop_options
    from twabr_drake.hardware.run import run_options
    from twabr_drake.simulation.closed_loop import design
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    robot = load_robot(robot_name)
    options = run_options(controller, robot.params, loop_options(robot.control, controller), lockstep=True)
    d = design(robot.params, options)
    rates = rates_of(plan_loop_reference(robot.params, options, reference, shape=True, gains=d, on_robot=True))
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, text in emit(d, robot.params, options, precision, rates, robot.link, robot_name).items():
        (out_dir / name).write_text(text)
    return robot


@pytest.mark.parametrize("controller, ending", [("observer", "link cut"), ("lqi", "disarm")])
def test_onboard_mode_with_the_generated_controller_balances_and_tracks(params, tmp_path, controller, ending):
    """The generated chain inside the firmware core, onboard mode, on the emulator's plant: the
    robot balances and drives the 1 m, pi/2 maneuver (leaning as far as the same chain does in
    the software-in-the-loop simulation), its TELEMETRY estimate is the truth's, and a silent
    host stops it within 100 ms (zero torque, WATCHDOG), or DISARM stops it at once."""
    reference = (1.0, math.pi / 2)
    robot = _generated_controller("balancebug", controller, tmp_path / "gen", reference)
    emu = FirmwareEmulator(robot.params, EmulatorSettings(counts_per_rev=robot.sensors.counts_per_rev),
                           controller_dir=tmp_path / "gen")
    per_period = emu.frames_per_period()
    decoder = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY))
    seq = 0

    def send(msg, payload=()):
        nonlocal seq
        for piece in emu.decoder.feed(protocol.encode(msg, seq, payload, protocol.V2)):
            emu.handle(piece, emu.t)
        seq += 1

    def period():
        sink = _Sink()
        for _ in range(per_period):
            emu._tick(sink, emu.t)
        return decoder.feed(sink.data)

    for _ in range(round(0.5 / robot.params.sample_time)):  # held at rest: the calibration samples
        send(protocol.HEARTBEAT)
        period()
    send(protocol.REFERENCE, reference)
    send(protocol.ARM, (protocol.MODE_ONBOARD,))
    thetas, telemetry = [], []
    for _ in range(round(8.0 / robot.params.sample_time)):
        send(protocol.REFERENCE, reference)
        frames = period()
        telemetry += [f.payload for f in frames if f.type == protocol.TELEMETRY]
        thetas.append(emu.state()[4])
        assert emu.armed and emu.core.onboard
    x, alpha = emu.state()[0], emu.state()[2]
    # the same generated chain in the software-in-the-loop simulation (codegen/sil.py) leans as far
    from twabr_drake.codegen.frames import FrameSettings
    from twabr_drake.codegen.sil import ChainLibrary, compile_library, run_sil_loop

    files = {p.name: p.read_text() for p in (tmp_path / "gen").iterdir()}
    sil = run_sil_loop(robot.params, ChainLibrary(compile_library(files), "single"), reference, 8.0, 0.02,
                       FrameSettings(counts_per_rev=robot.sensors.counts_per_rev))
    sil_tilt = np.max(np.abs(sil.state[4]))
    assert np.max(np.abs(thetas)) == pytest.approx(sil_tilt, rel=0.1) and sil_tilt < 0.5, (np.max(np.abs(thetas)),
                                                                                           sil_tilt)
    assert abs(x - 1.0) < 0.05 and abs(alpha - math.pi / 2) < 0.05, (x, alpha)
    assert len(telemetry) == round(8.0 / robot.params.sample_time)
    # TELEMETRY's estimate is the robot's own: close to the truth at the end
    assert abs(telemetry[-1][1][0] - x) < 0.02 and abs(telemetry[-1][1][4] - emu.state()[4]) < 0.02
    if ending == "disarm":
        send(protocol.DISARM)
        assert not emu.armed and emu.core.torque.tolist() == [0.0, 0.0]
        period()
        assert emu.applied.tolist() == [0.0, 0.0] and not emu.watchdog_tripped
        return
    t_cut = emu.t  # the host goes quiet: after the watchdog time the robot holds where it is (issue 31)
    while not emu.core.holding:
        period()
        assert emu.armed and emu.t - t_cut <= 0.1 + emu.dt + 1e-9
    held_at = emu.state().copy()
    for _ in range(round(5.0 / robot.params.sample_time)):  # 5 s on its own
        period()
    assert emu.armed and emu.core.holding and not emu.watchdog_tripped
    assert abs(emu.state()[4]) < 0.05 and abs(emu.state()[0] - held_at[0]) < 0.1, (emu.state(), held_at)


def test_cli_firmware_in_the_loop_runs_twice_the_same(tmp_path):
    """`twabr robot-emulator --firmware --lockstep` with `twabr run --lockstep`: drops and corruption
    injected, the run balances, and the same seed gives the same log and truth byte for byte."""
    flags = ("--firmware", "--drop", 0.05, "--corrupt", 0.02, "--seed", 3)
    runs = [test_link_lockstep.lockstep_cli_pair(tmp_path, f"run{i}", flags, ("--duration", 2)) for i in range(2)]
    for run, _ in runs:
        assert run.returncode == 0, run.stderr
    logs = [(folder / "run.csv").read_bytes() for _, folder in runs]
    truths = [(folder / "truth.csv").read_bytes() for _, folder in runs]
    assert logs[0] == logs[1] and truths[0] == truths[1]


def test_cli_firmware_fell_is_a_fault(tmp_path):
    run, _ = test_link_lockstep.lockstep_cli_pair(tmp_path, "fell", ("--firmware", "--raise-flag", "fell:1.0"),
                                                  ("--duration", 3))
    assert run.returncode == 3 and "the robot reports FELL" in run.stderr


def test_a_controller_for_another_robot_is_refused(params, tmp_path):
    from twabr_drake.errors import InputError

    other = tmp_path / "other"
    other.mkdir()
    header = (TEST_DOUBLE / "twabr_controller.h").read_text().replace("#define TWABR_TS 0.01", "#define TWABR_TS 0.004")
    (other / "twabr_controller.h").write_text(header)
    (other / "c.c").write_text((TEST_DOUBLE / "test_double_controller.c").read_text())
    with pytest.raises(InputError, match="TWABR_TS = 0.004, not the robot's sample_time"):
        make_emulator(params, EmulatorSettings(), firmware=True, controller_dir=other)
    with pytest.raises(InputError, match="twabr_controller.h"):
        make_emulator(params, EmulatorSettings(), firmware=True, controller_dir=tmp_path)
    with pytest.raises(InputError, match="whole number"):
        make_emulator(params, EmulatorSettings(sensor_rate=250.0), controller_dir=TEST_DOUBLE)
