"""Issue 31, item 5: the hostile cases a tester found in files and numbers, each handled:
a truncated gains file, a log from another robot, a K_t of 1e-300, a 1 GiB log, the robot
file's comments after --write-patched, the clock-drift tolerance, the sample-time message.
Each is a file (or a fake robot in virtual time, for the clock) and the behaviour item 5 says."""

import pytest

from test_driver import Rig
from test_link_trust import FakeRobot, armed, observer_limits
from twabr_drake.hardware.driver import FAULT, FAULT_CLOCK, NO_FAULT


# ---------------------------------------------------------------- 10. the clock-drift tolerance, symmetric

@pytest.mark.parametrize("rate, faults", [(0.95, False), (1.05, False), (0.94, True), (1.06, True)])
def test_the_clock_drift_tolerance_is_the_same_fast_or_slow(params, rate, faults):
    """A robot clock 5 % fast passed and 5 % slow faulted (issue 31): both pass now, 6 %
    either way is a fault naming which way."""
    rig = Rig(params, torque=(0.0, 0.0), limits=observer_limits(params))
    try:
        bot = FakeRobot(rig, clock_rate=rate)
        armed(rig, bot, settle=0.2)
        status = bot.run(8.0)
        if faults:
            way = "slow" if rate < 1 else "fast"
            assert status[FAULT] == FAULT_CLOCK
            assert f"the robot's clock runs 6.0 % {way} against the host's (at most 5 %)" in rig.driver.fault_message()
        else:
            assert status[FAULT] == NO_FAULT, rig.driver.fault_message()
            assert rig.driver.timing_report()["robot_clock_drift"] == pytest.approx(1 - rate, abs=1e-3)
    finally:
        rig.driver.port.close()


# ---------------------------------------------------------------- 4. a gains file cut short

def _gains_text(robot, sample_time=None):
    """What `twabr design --controller observer --output` writes for ``robot``."""
    return (f"# twabr design --controller observer for {robot.source}\n"
            "control:\n"
            "  controller: observer\n"
            "  designed_for:\n"
            f"    robot: {robot.name}\n"
            f"    fingerprint: {robot.fingerprint()}\n"
            f"    sample_time: {robot.params.sample_time if sample_time is None else sample_time}\n"
            "    rotor: lab\n"
            "  poles:\n" + "".join(f"  - {p}\n" for p in (-2.5, -3.5, -4.0, -5.0, -10.0, -14.0)) +
            "  observer_poles:\n" + "".join(f"  - {p}\n" for p in (-20.0, -22.0, -24.0, -26.0, -28.0, -30.0)))


def test_a_gains_file_cut_at_any_line_is_refused(tmp_path):
    """The tester's file was cut after `designed_for:` and ran with the default poles, exit 0.
    Cut after any line (but the last), the file is refused, naming what is missing."""
    from twabr_drake.controllers.control_section import load_gains
    from twabr_drake.errors import InputError
    from twabr_drake.model.robot_file import load_robot

    robot = load_robot()
    lines = _gains_text(robot).splitlines(keepends=True)
    path = tmp_path / "g.yaml"
    path.write_text("".join(lines))
    assert load_gains(path, robot).values["poles"]  # the whole file loads
    for n in range(1, len(lines)):
        path.write_text("".join(lines[:n]))
        with pytest.raises(InputError) as err:
            load_gains(path, robot)
        assert "g.yaml" in str(err.value) and "\n" not in str(err.value), n
    path.write_text("".join(lines[:4]))  # the tester's: cut after "designed_for:"
    with pytest.raises(InputError, match=r"control.designed_for is empty: .*cut short"):
        load_gains(path, robot)
    path.write_text("".join(lines[:8]))  # designed_for whole, no gain
    with pytest.raises(InputError, match=r"control: holds no gains .*cut short"):
        load_gains(path, robot)
    path.write_text("".join(lines[:9]))  # cut after "poles:"
    with pytest.raises(InputError, match=r"control.poles is empty .*cut short"):
        load_gains(path, robot)
    path.write_text("".join(lines[:15]))  # cut between the poles and the observer poles
    with pytest.raises(InputError, match=r"control: has no observer_poles, which twabr design --output writes for "
                       r"controller 'observer' \(the file is cut short\?\)"):
        load_gains(path, robot)


def test_twabr_simulate_with_a_cut_gains_file_exits_2_in_one_line(tmp_path):
    from conftest import run_cli
    from twabr_drake.model.robot_file import load_robot

    path = tmp_path / "g.yaml"
    path.write_text("".join(_gains_text(load_robot()).splitlines(keepends=True)[:4]))
    run = run_cli("simulate", "--controller", "observer", "--gains", str(path), "--duration", "0.5")
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "designed_for is empty" in run.stderr


# ---------------------------------------------------------------- 13. the sample-time mismatch message

def test_gains_for_another_version_of_the_same_robot_name_it_once_and_say_what_differs(tmp_path):
    """A copy of balancebug.yaml with another sample time and mass: the message named
    'balancebug' twice ("designed for robot 'balancebug' ..., not for 'balancebug'")."""
    from twabr_drake.controllers.control_section import load_gains
    from twabr_drake.errors import InputError
    from twabr_drake.model.params import packaged_params_path
    from twabr_drake.model.robot_file import load_robot

    original = load_robot()
    text = packaged_params_path().read_text()
    import re

    text = re.sub(r"(?m)^sample_time:.*$", "sample_time: 0.005", text)
    text = re.sub(r"(?m)^m: 0\.05 ", "m: 0.06 ", text)
    (tmp_path / "copy").mkdir()
    robot_path = tmp_path / "copy" / packaged_params_path().name
    robot_path.write_text(text)
    copy = load_robot(robot_path)
    assert copy.name == original.name and copy.params.sample_time == 0.005 and copy.params.m == 0.06
    gains = tmp_path / "g.yaml"
    gains.write_text(_gains_text(original))
    with pytest.raises(InputError) as err:
        load_gains(gains, copy)
    message = str(err.value)
    assert message.count(repr(original.name)) == 1, message
    assert f"whose parameters are not those of {copy.source}" in message
    assert f"fingerprint {original.fingerprint()}, not {copy.fingerprint()}" in message
    assert "and for sample time 0.01 s, not 0.005 s" in message


# ---------------------------------------------------------------- 6. ranges that mean something physically

MOTOR = {"type": "dc_motor", "R_m": 6.69, "K_t": 0.317, "K_b": 0.468, "V_max": 8.0}


@pytest.mark.parametrize("name, value, message", [
    ("K_t", 1e-300, "actuator.K_t must be in [0.0001, 100] N m/A, got 1e-300"),
    ("K_t", 1e3, "actuator.K_t must be in [0.0001, 100] N m/A, got 1000.0"),
    ("K_b", 1e-300, "actuator.K_b must be in [0.0001, 100] V s/rad, got 1e-300"),
    ("R_m", 1e-300, "actuator.R_m must be in [0.001, 1000.0] ohm, got 1e-300"),
    ("R_m", 1e300, "actuator.R_m must be in [0.001, 1000.0] ohm, got 1e+300"),
    ("V_max", 1e-300, "actuator.V_max must be in [0.1, 1000.0] V, got 1e-300"),
])
def test_a_motor_constant_no_motor_has_is_refused_naming_field_value_and_range(name, value, message):
    from twabr_drake.errors import InputError
    from twabr_drake.model.actuators.config import actuator_from_dict

    assert actuator_from_dict(MOTOR).K_t == 0.317  # the NXT motor is one
    with pytest.raises(InputError) as err:
        actuator_from_dict({**MOTOR, name: value})
    assert str(err.value) == message


@pytest.mark.parametrize("name, value, message", [
    ("max_acceleration", 1e-300, "actuator.max_acceleration must be in [0.1, 100000.0] rad/s^2, got 1e-300"),
    ("max_step_rate", 1e-300, "actuator.max_step_rate must be in [1, 10000000.0] microsteps/s, got 1e-300"),
])
def test_a_stepper_limit_no_stepper_has_is_refused(name, value, message):
    from twabr_drake.errors import InputError
    from twabr_drake.model.actuators.config import actuator_from_dict

    stepper = {"type": "stepper", "pullout_torque": [[0, 0.4], [40, 0.0]], "max_acceleration": 400}
    assert actuator_from_dict(stepper).max_acceleration == 400
    with pytest.raises(InputError) as err:
        actuator_from_dict({**stepper, name: value})
    assert str(err.value) == message


def test_twabr_design_with_k_t_1e_300_exits_2_in_one_line_not_a_slycot_traceback(tmp_path):
    """The tester's case: `design` died in slycot (exit 1, a traceback)."""
    import re

    from conftest import run_cli
    from twabr_drake.model.params import packaged_params_path

    text = (packaged_params_path().parent / "nxtway_gs_motor.yaml").read_text()
    path = tmp_path / "motor.yaml"
    path.write_text(re.sub(r"(?m)^(\s*K_t:)\s*[0-9.]+", r"\1 1e-300", text))
    run = run_cli("design", "--params", str(path), "--controller", "observer")
    assert run.returncode == 2, run.stderr[-2000:]
    assert len(run.stderr.strip().splitlines()) == 1 and "Traceback" not in run.stderr
    assert "actuator.K_t must be in [0.0001, 100] N m/A, got 1e-300" in run.stderr


# ---------------------------------------------------------------- 5. a log from another robot, or several

def _log(path, robot=None, rows=3, columns=("t", "meas_x", "meas_alpha", "meas_theta", "torque_T_r", "torque_T_l")):
    """A small log in simulate --log's layout, with ``robot``'s fingerprint column (None: without)."""
    header = list(columns) + ([] if robot is None else ["robot_fingerprint"])
    lines = [",".join(header)]
    for k in range(rows):
        values = [k * 0.01] + [0.0] * (len(columns) - 1) + ([] if robot is None else [int(robot.fingerprint(), 16)])
        lines.append(",".join(repr(v) for v in values))
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_log_says_which_robot_it_is_from_and_identify_refuses_another_one(tmp_path):
    from twabr_drake.errors import InputError
    from twabr_drake.hardware.identify import check_log_robots, log_robots, read_log
    from twabr_drake.model.params import packaged_params_path
    from twabr_drake.model.robot_file import load_robot

    bug = load_robot()
    nxt = load_robot(packaged_params_path().parent / "nxtway_gs.yaml")
    assert bug.fingerprint() != nxt.fingerprint()
    logs = {str(p): read_log(p) for p in (_log(tmp_path / "bug.csv", bug), _log(tmp_path / "nxt.csv", nxt),
                                          _log(tmp_path / "old.csv"))}
    assert log_robots(logs[str(tmp_path / "bug.csv")], "bug") == {bug.fingerprint()}  # exact through a float
    assert log_robots(logs[str(tmp_path / "old.csv")], "old") == set()
    bug_log, nxt_log, old_log = logs.values()
    check_log_robots({"bug.csv": bug_log, "old.csv": old_log}, bug)  # its own robot, and a log of no robot said
    with pytest.raises(InputError, match=rf"--log nxt.csv: from robot fingerprint {nxt.fingerprint()}, not from the "
                       rf"--params robot 'balancebug' \(.*fingerprint {bug.fingerprint()}\): .*--allow-other-robot"):
        check_log_robots({"nxt.csv": nxt_log}, bug)
    with pytest.raises(InputError, match=r"the logs are from 2 robots .*identify one robot at a time, or give "
                       r"--allow-other-robot"):
        check_log_robots({"bug.csv": bug_log, "nxt.csv": nxt_log}, bug)
    with pytest.raises(InputError, match="the logs are from 2 robots"):  # even when one of them is --params'
        check_log_robots({"bug.csv": bug_log, "nxt.csv": nxt_log}, nxt)
    check_log_robots({"bug.csv": bug_log, "nxt.csv": nxt_log}, bug, allow_other_robot=True)  # told


def test_twabr_identify_on_a_nxtway_log_with_the_balancebug_prior_exits_2_unless_told(tmp_path):
    """The tester's case, end to end: simulate --log on the NXTway-GS (its fingerprint in the log),
    identify with the packaged BalanceBug prior: exit 2, one line; --allow-other-robot: it runs."""
    from conftest import run_cli
    from twabr_drake.model.params import packaged_params_path

    log = tmp_path / "nxt.csv"
    sim = run_cli("simulate", "--params", str(packaged_params_path().parent / "nxtway_gs.yaml"), "--controller",
                  "observer", "--excite", "--duration", "12", "--log", str(log))
    assert log.exists(), sim.stderr
    run = run_cli("identify", "--log", str(log))
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr
    assert "not from the --params robot 'balancebug'" in run.stderr and "--allow-other-robot" in run.stderr
    both = run_cli("identify", "--log", str(log), "--log", str(log), "--params",
                   str(packaged_params_path().parent / "nxtway_gs.yaml"))
    assert both.returncode == 0, both.stderr  # the same robot twice, and its own prior
    told = run_cli("identify", "--log", str(log), "--allow-other-robot")
    # told: past the fingerprint check; the BalanceBug's geometry on the NXTway's log then identifies nothing
    # within 2 %, which identify refuses rather than write the prior back as identified (issue 30)
    assert "not from the --params robot" not in told.stderr, told.stderr
    assert told.returncode == 0 or (told.returncode == 2 and "no robot file written" in told.stderr), told.stderr


# ---------------------------------------------------------------- 8. a log larger than the job could need

def test_a_1_gib_log_is_refused_by_its_size_before_it_is_read(tmp_path):
    """The tester's file: a valid header, then NUL bytes to 1 GiB (it ran past 60 s at 818 MB).
    A sparse file: the test costs no disk. Refused by size (fstat), before a row is read."""
    import resource
    import time

    from conftest import run_cli
    from twabr_drake.errors import InputError
    from twabr_drake.hardware.identify import MAX_LOG_SECONDS, max_log_bytes, read_log

    path = tmp_path / "big.csv"
    header = "t,x,v,alpha,alpha_dot,theta,theta_dot,meas_x,meas_alpha,meas_theta,command_T_r,command_T_l," \
             "torque_T_r,torque_T_l\n"
    with open(path, "w") as f:
        f.write(header)
        f.truncate(2**30)
    assert path.stat().st_size == 2**30
    assert max_log_bytes(14, 0.01) < 2**30 and MAX_LOG_SECONDS == 3600  # an hour at 100 Hz of 14 columns
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    start = time.process_time()
    with pytest.raises(InputError, match=r"big.csv: 1073741824 bytes, more than an identification could need: at "
                       r"most \d+ bytes \(1 h of 14 columns at 10 ms\)"):
        read_log(path, 0.01)
    assert time.process_time() - start < 1.0
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 50_000  # kB: nothing of it was read
    run = run_cli("identify", "--log", str(path), timeout=60)
    assert run.returncode == 2 and len(run.stderr.strip().splitlines()) == 1, run.stderr[-2000:]
    assert "more than an identification could need" in run.stderr


def test_a_log_within_the_size_bound_but_with_no_line_end_is_refused_in_bounded_memory(tmp_path):
    """Below the size bound (with the default 1 kHz assumption, 1 GiB passes it), the rows are
    read line by line: a 'row' of 200 MB of NUL bytes is refused after one line's worth."""
    import resource

    from twabr_drake.errors import InputError
    from twabr_drake.hardware.identify import max_log_bytes, read_log

    path = tmp_path / "nul.csv"
    with open(path, "w") as f:
        f.write("t,meas_x,meas_alpha,meas_theta,torque_T_r,torque_T_l\n")
        f.truncate(200 * 2**20)
    assert path.stat().st_size < max_log_bytes(6)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(InputError, match=r"nul.csv: row 1 is longer than 152 characters"):
        read_log(path)
    assert resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before < 50_000  # kB


def test_a_fifo_as_a_log_is_refused_without_waiting(tmp_path):
    import os

    from twabr_drake.errors import InputError
    from twabr_drake.hardware.identify import read_log

    os.mkfifo(tmp_path / "pipe.csv")
    with pytest.raises(InputError, match="not a regular file"):
        read_log(tmp_path / "pipe.csv")


# ---------------------------------------------------------------- 9. --write-patched keeps comments and layout

def test_the_patched_robot_file_keeps_every_comment_and_line_it_does_not_patch():
    """check-robot --write-patched dropped every comment (a yaml.safe_dump of the data). Now the
    robot file's text goes through a round-trip YAML library: only the patched lines change."""
    import yaml

    from twabr_drake.cli.check_robot import PATCHED_HEADER, patched_text
    from twabr_drake.hardware.check_robot import apply_patch
    from twabr_drake.model.params import packaged_params_path

    original = (packaged_params_path().parent / "nxtway_gs_motor.yaml").read_text()
    assert "actuator:" in original and "sensors:" not in original
    patch = {"actuator": {"invert_motor": ["r"], "deadband": 0.012}, "sensors": {"imu_rotation": [1, 2, 3]}}
    text = patched_text(original, patch, "nxtway_gs_motor.yaml")
    assert yaml.safe_load(text) == apply_patch(yaml.safe_load(original), patch)  # the same data as before
    assert text.startswith(PATCHED_HEADER.format(name="nxtway_gs_motor.yaml"))
    kept = text.splitlines()
    patched_keys = ("invert_motor:", "deadband:")
    for line in original.splitlines():
        if not line.strip().startswith(patched_keys):
            assert line in kept, line  # every comment, blank line and unpatched key as it was
    assert "  invert_motor: [r]" in kept and "sensors:" in kept and "  imu_rotation: [1, 2, 3]" in kept
    # patched again: one header, not two
    again = patched_text(text, {"actuator": {"deadband": 0.02}}, "nxtway_gs_motor.yaml")
    assert again.count("with the patch of twabr check-robot") == 1 and yaml.safe_load(again)["actuator"][
        "deadband"] == 0.02
