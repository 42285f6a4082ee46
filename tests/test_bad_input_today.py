"""Bad input on what landed with issues 19 and 22 (actuators, nonidealities, check-robot, the
mis-wired emulator, design's floors): each case here was found wrong by a newcomer's attack
(a traceback, an error only after the wheels had moved, or a flag silently ignored).

Expected, by the project's rule for bad input: one line naming the flag or key, the bad value
and what is allowed, exit code 2, before anything moves on the robot link.
"""

import re
import socket
import subprocess
import sys

import pytest
import yaml

from conftest import REPO, run_cli
from twabr_drake.errors import InputError
from twabr_drake.model.robot_file import load_robot

EXIT_BAD_INPUT = 2
HELP_COMMANDS = ("check-robot", "robot-emulator", "simulate", "design")


def _closed_port() -> int:
    """A local TCP port where nothing listens (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_line_error(proc, *words):
    assert proc.returncode == EXIT_BAD_INPUT, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr
    line = proc.stderr.strip()
    assert len(line.splitlines()) == 1, line
    for word in words:
        assert word in line, (word, line)


def test_check_robot_write_patched_into_a_missing_folder_is_refused_before_the_link(tmp_path):
    # before: the link opened, every check ran (wheels driven), and only then the write failed
    target = tmp_path / "no_such_dir" / "fixed.yaml"
    proc = run_cli("check-robot", "--port", f"socket://127.0.0.1:{_closed_port()}", "--write-patched", target,
                   timeout=60)
    _one_line_error(proc, "--write-patched", "does not exist")
    assert "robot link" not in proc.stderr  # refused before the link is opened


def test_check_robot_write_patched_onto_a_directory_is_refused(tmp_path):
    proc = run_cli("check-robot", "--port", f"socket://127.0.0.1:{_closed_port()}", "--write-patched", tmp_path,
                   timeout=60)
    _one_line_error(proc, "--write-patched", "directory")


def test_check_robot_watch_truth_missing_file_is_refused_before_the_link(tmp_path):
    # before: a FileNotFoundError traceback (exit 1) at the first wheel question, after arming
    missing = tmp_path / "stand.csv"
    proc = run_cli("check-robot", "--port", f"socket://127.0.0.1:{_closed_port()}", "--watch-truth", missing,
                   timeout=60)
    _one_line_error(proc, "--watch-truth", str(missing))
    assert "robot link" not in proc.stderr


def test_emulator_pullout_scale_on_a_torque_robot_is_refused():
    # before: accepted and ignored (only a stepper has a pull-out curve to scale)
    proc = run_cli("robot-emulator", "--listen", "127.0.0.1:0", "--max-time", 1, "--pullout-scale", 0.5, timeout=60)
    _one_line_error(proc, "--pullout-scale", "0.5", "stepper", "torque")


def test_emulator_pullout_scale_default_on_a_torque_robot_still_starts():
    proc = run_cli("robot-emulator", "--listen", "127.0.0.1:0", "--max-time", 0.5, timeout=60)
    assert proc.returncode == 0, proc.stderr


def _robot_with(tmp_path, **actuator):
    data = yaml.safe_load((REPO / "models" / "balancebug.yaml").read_text())
    data["actuator"] = actuator
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path, data["torque_limit"]


@pytest.mark.parametrize("deadband_of_limit", [1.0, 1.25])
def test_a_deadband_at_or_beyond_the_torque_limit_is_refused(tmp_path, deadband_of_limit):
    # before: accepted; no command within the limit ever reaches the wheels (dead_zone(u) = 0 for |u| <= d)
    path, limit = _robot_with(tmp_path, deadband=deadband_of_limit * 0.4)
    assert limit == 0.4
    with pytest.raises(InputError, match=r"actuator\.deadband must be below torque_limit = 0\.4 N m"):
        load_robot(path)
    proc = run_cli("simulate", "--params", path, "--duration", 0.05, timeout=120)
    _one_line_error(proc, "actuator.deadband", f"{deadband_of_limit * 0.4:g}", "0.4 N m")


def test_a_deadband_below_the_torque_limit_is_kept(tmp_path):
    path, _ = _robot_with(tmp_path, deadband=0.39)
    assert load_robot(path).actuator.deadband == 0.39


def test_design_floor_flags_without_auto_set_the_warning_floor():
    # before: design (no --auto) warned against the default floors only; --min-disk-margin 10 was
    # silently ignored. The default observer design's balanced disk margin is +-3.16 dB (README's
    # 3 dB floor passes), below a 10 dB floor.
    quiet = run_cli("design", timeout=120)
    assert quiet.returncode == 0 and "warning" not in quiet.stderr, quiet.stderr
    proc = run_cli("design", "--min-disk-margin", 10, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "below the disk-margin floor" in proc.stderr and "--min-disk-margin 10 dB" in proc.stderr


@pytest.mark.parametrize("command", HELP_COMMANDS)
def test_help_never_shows_an_empty_default(command):
    # before: robot-emulator's --raise-flag, --invert-encoder, --invert-motor read "(default: )"
    proc = run_cli(command, "--help", timeout=60)
    assert proc.returncode == 0
    assert "(default: )" not in proc.stdout


def _emulator(*args):
    """A robot-emulator on a free port (its --max-time ends it if the host never comes)."""
    proc = subprocess.Popen([sys.executable, "-m", "twabr_drake.cli", "robot-emulator", "--listen", "127.0.0.1:0",
                             "--max-time", "30", *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO)
    found = re.search(r"socket://\S+", proc.stdout.readline())
    if not found:
        proc.kill()
        raise AssertionError(f"robot-emulator did not start: {proc.stderr.read()}")
    return proc, found.group(0)


@pytest.mark.parametrize("robot_lockstep", [False, True], ids=["host_lockstep_only", "robot_lockstep_only"])
def test_check_robot_with_lockstep_on_one_side_only_stops_with_exit_3(tmp_path, robot_lockstep):
    # before: a serial.SerialException traceback, exit 1 (check_robot caught ConnectionError only)
    truth = tmp_path / "stand.csv"
    emulator, url = _emulator("--on-stand", "--truth", truth, *(["--lockstep"] if robot_lockstep else []))
    try:
        proc = subprocess.run([sys.executable, "-m", "twabr_drake.cli", "check-robot", "--port", url,
                               "--watch-truth", truth, *([] if robot_lockstep else ["--lockstep"])],
                              capture_output=True, text=True, cwd=REPO, timeout=120)
    finally:
        emulator.kill()
        emulator.wait()
    assert proc.returncode == 3, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "check-robot: stopped: robot link:" in proc.stdout and "lockstep" in proc.stdout
    assert "zero torque sent, robot disarmed" in proc.stdout


# ---------------------------------------------------------------- --deadband-compensation on every loop

COMPENSATION = 0.02  # N m, the README's deadband
STUDY_TILT = 0.05  # rad
STUDY_DURATION = 3.0  # s


def _compensated():
    from twabr_drake.controllers.options import LoopOptions
    from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
    return LoopOptions(controller=DEFAULT_CONTROLLER, deadband_compensation=COMPENSATION)


def test_a_study_runs_the_deadband_compensation_it_was_given():
    # before: robustness ran the default controller on the batch / all-C++ loop, which have no
    # compensation: --deadband-compensation 0.39 gave the very figures of 0 (silently ignored)
    import dataclasses
    from twabr_drake.model.params import load_params
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.studies import robustness as rb
    from twabr_drake.studies.batch import runs_on_batch

    params, options = load_params(), _compensated()
    assert not runs_on_batch(options)
    config = rb.make_config(params, options, duration=STUDY_DURATION)
    x0 = rb.initial_state(STUDY_TILT)
    study = rb.run_loop(config, params, options.seed, x0, (0.0, 0.0), STUDY_DURATION)
    compensated, plain = (simulate_closed_loop(params, o, initial_state=x0, duration=STUDY_DURATION,
                                               gains=config.gains).metrics
                          for o in (options, dataclasses.replace(options, deadband_compensation=0.0)))
    # the compensation adds d sign(u) beyond its ramp: the peak command grows by about d
    assert compensated["max_abs_torque"] - plain["max_abs_torque"] == pytest.approx(COMPENSATION, abs=0.005)
    assert study["max_abs_torque"] == pytest.approx(compensated["max_abs_torque"], rel=1e-9)


def test_analyze_steps_the_loop_with_its_deadband_compensation():
    # before: analyze's nonlinear step ran on the all-C++ loop without the compensation
    import dataclasses
    from twabr_drake.model.params import load_params
    from twabr_drake.simulation.analyze import analyze_closed_loop
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.analysis.report import DEFAULT_REFERENCE

    params, options = load_params(), _compensated()
    analysis = analyze_closed_loop(params, options, duration=STUDY_DURATION)
    run = simulate_closed_loop(params, options, reference=DEFAULT_REFERENCE, duration=STUDY_DURATION)
    plain = analyze_closed_loop(params, dataclasses.replace(options, deadband_compensation=0.0),
                                duration=STUDY_DURATION)
    from twabr_drake.model.plant import ALPHA, X
    final = run.logs["state"][[X, ALPHA], -1]  # the step's x and alpha at its end
    got, other = analysis.nonlinear_step[:, -1], plain.nonlinear_step[:, -1]
    assert got == pytest.approx(final, abs=1e-9)
    assert max(abs(got - other)) > 1e-4  # the compensation changes the step (this test can fail)


@pytest.mark.parametrize("command", ["simulate", "analyze", "robustness"])
def test_a_deadband_compensation_at_or_beyond_the_torque_limit_is_refused(command):
    # before: accepted; u + d sign(u) then leaves the 0.4 N m limit at every command beyond the ramp
    proc = run_cli(command, "--deadband-compensation", 0.4, "--duration", 0.5,
                   *(["--samples", 1] if command == "robustness" else []), timeout=120)
    _one_line_error(proc, "deadband_compensation", "0.4 N m", "got 0.4")


# ---------------------------------------------------------------- the robot file's actuator nonidealities

def _study_final_errors(params_path):
    import json
    proc = run_cli("robustness", "--params", params_path, "--samples", 2, "--duration", STUDY_DURATION,
                   "--workers", 1, "--json", timeout=300)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)["metrics"]["final_error_x"]


def test_robustness_and_analyze_run_the_robot_files_nonidealities(tmp_path):
    # before: only simulate (and the API) took the actuator: section's deadband, backlash and Coulomb
    # friction; robustness and analyze ran the ideal actuator and gave the ideal robot's figures
    from twabr_drake.controllers.options import LoopOptions
    from twabr_drake.model.actuators.nonideal import Nonidealities
    from twabr_drake.model.params import load_params
    from twabr_drake.simulation.analyze import analyze_closed_loop
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.analysis.report import DEFAULT_REFERENCE
    from twabr_drake.model.plant import ALPHA, X

    nonideal = Nonidealities(deadband=0.03, backlash=0.01)
    assert LoopOptions(nonideal=nonideal).python_loop_only and not LoopOptions().python_loop_only
    params = load_params()
    options = LoopOptions(nonideal=nonideal)
    analysis = analyze_closed_loop(params, options, duration=STUDY_DURATION)
    run = simulate_closed_loop(params, options, reference=DEFAULT_REFERENCE, duration=STUDY_DURATION)
    assert analysis.nonlinear_step[:, -1] == pytest.approx(run.logs["state"][[X, ALPHA], -1], abs=1e-9)
    path, _ = _robot_with(tmp_path, deadband=0.03, backlash=0.01)
    assert _study_final_errors(path) != _study_final_errors(REPO / "models" / "balancebug.yaml")


@pytest.mark.parametrize("robot, flag", [("balancebug_stepper", "--deadband"), ("nxtway_gs_motor", "--backlash")])
def test_emulator_runs_an_actuator_robot_with_nonidealities(robot, flag):
    # before: RuntimeError "GetMyContextFromRoot(): given context must be a root context" at start-up
    # (ActuatedPlant handed its inner NonidealPlant a subsystem context where it expected the root)
    proc = run_cli("robot-emulator", "--listen", "127.0.0.1:0", "--max-time", 0.5, "--params", robot, flag, 0.01,
                   timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "listening on socket://" in proc.stdout
