"""Issue 23, item 4: every input file guarded as a robot file is, numbers as numbers, poles
below the Nyquist frequency, numeric flags in range.

Each case is one the issue's attack found wrong (a crash, a hang, or silently wrong); the
expected values come from the rule stated in the module under test, not from its output.
"""

import math
import os
import resource
import subprocess
import sys
import time

import pytest
import yaml

from conftest import REPO
from twabr_drake.errors import InputError
from twabr_drake.model.params import load_params
from twabr_drake.controllers.control_section import load_gains, load_robot
from twabr_drake.model.robot_file import fingerprint
from twabr_drake.numeric import check_poles_nyquist, parse_complex, parse_number

HOSTILE_TIMEOUT = 60  # s: a guard answers in well under a second; a hang or a memory run-away does not
HOSTILE_MEMORY = 3 << 30  # bytes of address space for a CLI run fed a hostile file


def _limited():
    resource.setrlimit(resource.RLIMIT_AS, (HOSTILE_MEMORY, HOSTILE_MEMORY))


def hostile_cli(*args):
    """``twabr ARGS`` in a subprocess with bounded memory and time (today's code ran out of both)."""
    cmd = [sys.executable, "-m", "twabr_drake.cli", *map(str, args)]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=HOSTILE_TIMEOUT, cwd=REPO,
                          preexec_fn=_limited)


def one_line_refusal(proc, *needles):
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def robot_text():
    from twabr_drake.model.params import packaged_params_path

    return packaged_params_path().read_text()


def _set(text, key, value_text):
    lines = [f"{key}: {value_text}" if line.startswith(f"{key}:") else line for line in text.splitlines()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------- spec files (robustness --spec)

ALIAS_BOMB = "\n".join(['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
                       + [f"{n}: &{n} [{', '.join([f'*{p}'] * 9)}]" for p, n in zip("abcdefgh", "bcdefghi")]) + "\n"


def test_the_alias_bomb_is_small():
    assert len(ALIAS_BOMB) < 1024  # nine levels of nine: 9^9 = 387 M nodes once expanded


@pytest.mark.parametrize("make, message", [
    (lambda d: "/dev/zero", "it is a device, not a regular file"),
    (lambda d: (os.mkfifo(d / "fifo.yaml"), d / "fifo.yaml")[1], "it is a FIFO"),
    (lambda d: ((d / "bomb.yaml").write_text(ALIAS_BOMB), d / "bomb.yaml")[1], "more than 16 aliases"),
    (lambda d: ((d / "bin.yaml").write_bytes(b"parameters:\n  M: \xff\xfe\n"), d / "bin.yaml")[1],
     "is not UTF-8 text (byte 0xff at offset 17)"),
    (lambda d: ((d / "dup.yaml").write_text("parameters:\n  M: {uniform: [0.9, 1.1]}\n  M: {uniform: [0.5, 2]}\n"),
                d / "dup.yaml")[1], "duplicate key 'M'"),
])
def test_hostile_spec_files_are_one_line(tmp_path, make, message):
    path = make(tmp_path)
    start = time.perf_counter()
    proc = hostile_cli("robustness", "--samples", "1", "--spec", path)
    one_line_refusal(proc, message)
    assert time.perf_counter() - start < HOSTILE_TIMEOUT


def test_a_spec_takes_numbers_in_exponent_form(tmp_path):
    from twabr_drake.studies import robustness as rb

    path = tmp_path / "spec.yaml"
    path.write_text("parameters:\n  l: {normal: [1, 5e-2]}\ntheta0: [-5e-2, 5e-2]\n")
    spec = rb.load_spec(path)
    assert spec.factors["l"] == rb.Factor("normal", 1.0, 0.05) and spec.theta0 == (-0.05, 0.05)


# ---------------------------------------------------------------- numbers as numbers

@pytest.mark.parametrize("text", ["1_0", "0.0_1", "1_0e-3", "0x10", "0o17", "1:30"])
def test_robot_file_numbers_have_no_underscores_or_other_bases(tmp_path, robot_text, text):
    path = tmp_path / "r.yaml"
    path.write_text(_set(robot_text, "M", text))
    with pytest.raises(InputError, match=rf"parameter 'M' must be a number .* got '{text}'"):
        load_params(path)


def test_a_leading_zero_is_decimal_not_octal(tmp_path, robot_text):
    path = tmp_path / "r.yaml"
    path.write_text(_set(robot_text, "torque_limit", "010"))
    assert load_params(path).torque_limit == 10.0  # YAML 1.1 (PyYAML) reads 010 as 8


@pytest.mark.parametrize("text, value", [("5e-2", 0.05), ("-.5", -0.5), ("+1E+3", 1000.0), ("7", 7.0), ("1.", 1.0)])
def test_parse_number_takes_plain_decimals(text, value):
    assert parse_number(text, "--x", -1e4, 1e4) == value


@pytest.mark.parametrize("text, message", [
    ("0.0_1", "must be a number"), ("1_0", "must be a number"), (" 1", "must be a number"), ("0x1", "must be a number"),
    ("inf", "must be finite"), ("-Infinity", "must be finite"), ("nan", "must be finite"), ("1e999", "must be finite"),
    ("1e308", "must be <= 100"), ("-101", "must be >= -100"),
])
def test_parse_number_refuses_what_float_takes(text, message):
    if "_" in text:
        float(text)  # Python takes it
    with pytest.raises(InputError, match=f"--ref-x {message}"):
        parse_number(text, "--ref-x", -100, 100)


def test_complex_poles_as_typed():
    assert parse_complex("-3+2j", "p") == complex(-3, 2) and parse_complex("-3 - 2.5e1j", "p") == complex(-3, -25)
    assert parse_complex("-4", "p") == -4.0 and isinstance(parse_complex("-4", "p"), float)
    for text in ("-3+1_0j", "(-3+2j)", "nanj", "-3+infj", "j"):
        with pytest.raises(InputError, match="is not a number"):
            parse_complex(text, "p")


def test_a_robot_files_pole_text_has_no_underscores(tmp_path, robot_text):
    path = tmp_path / "r.yaml"
    path.write_text(robot_text + 'control:\n  poles: [-2, -3, "-4+1_0j", "-4-1_0j", -10, -14]\n')
    with pytest.raises(InputError, match=r"control.poles\[2\] = '-4\+1_0j' is not a number"):
        load_robot(path)


# ---------------------------------------------------------------- designed_for and nominal:

def _gains(tmp_path, **designed_for):
    robot = load_robot()
    made = {"robot": robot.name, "fingerprint": robot.fingerprint(), "sample_time": robot.params.sample_time,
            **designed_for}
    path = tmp_path / "g.yaml"
    # a gains file holds gains (issue 31: one cut short after designed_for: is refused)
    path.write_text(yaml.safe_dump({"control": {"controller": "pole", "designed_for": made,
                                                "poles": [-2.5, -3.5, -4.0, -5.0, -10.0, -14.0]}}))
    return path, robot


def test_a_true_gains_file_loads(tmp_path):
    path, robot = _gains(tmp_path)
    assert load_gains(path, robot).designed_for["sample_time"] == robot.params.sample_time


@pytest.mark.parametrize("value, message", [
    ("abc", r"designed_for.sample_time: 'sample_time' must be a number in \[1e-05, 0.5\] s"),
    ([0.01], r"designed_for.sample_time: 'sample_time' must be a number"),
    (None, r"designed_for.sample_time: 'sample_time' must be a number"),
    (float("nan"), r"designed_for.sample_time: 'sample_time' must be a finite number"),
])
def test_gains_designed_for_a_sample_time_that_is_no_number(tmp_path, value, message):
    path, robot = _gains(tmp_path, sample_time=value)
    with pytest.raises(InputError, match=message):
        load_gains(path, robot)


def test_gains_designed_for_values_are_checked(tmp_path):
    path, robot = _gains(tmp_path, fingerprint=[1, 2])
    with pytest.raises(InputError, match="fingerprint must be 12 hex digits"):
        load_gains(path, robot)
    path, robot = _gains(tmp_path, rotor="sideways")
    with pytest.raises(InputError, match=r"designed_for.rotor must be one of \['lab', 'relative'\]"):
        load_gains(path, robot)


def test_cli_gains_with_sample_time_abc_is_one_line(tmp_path):
    path, _ = _gains(tmp_path, sample_time="abc")
    one_line_refusal(hostile_cli("simulate", "--gains", path, "--duration", "0.1"), "designed_for.sample_time")


def test_cli_robot_file_designed_for_sample_time_abc_is_one_line(tmp_path, robot_text):
    robot = load_robot()
    path = tmp_path / "r.yaml"
    path.write_text(robot_text + yaml.safe_dump({"control": {"designed_for": {
        "robot": "r", "fingerprint": robot.fingerprint(), "sample_time": "abc"}}}))
    one_line_refusal(hostile_cli("simulate", "--params", path, "--duration", "0.1"), "designed_for.sample_time")


def _failure_file(tmp_path, **nominal_changes):
    """A failure file as ``twabr robustness`` writes it (sampled robot, nominal: the packaged one)."""
    nominal = {k: float(v) for k, v in load_robot().params.__dict__.items()}
    sampled = dict(nominal, M=nominal["M"] * 1.1, l=nominal["l"] * 0.9)
    body = dict(sampled, nominal=dict(nominal, **nominal_changes))
    path = tmp_path / "fail_0000.yaml"
    path.write_text(yaml.safe_dump(body, sort_keys=False))
    return path


def test_a_true_failure_file_designs_on_its_nominal(tmp_path):
    robot = load_robot(_failure_file(tmp_path))
    assert robot.design_params == load_robot().params and robot.params.M != robot.design_params.M


@pytest.mark.parametrize("changes, message", [
    ({"sample_time": 0.04}, r"nominal.sample_time = 0.04 but sample_time = 0.01"),
    ({"torque_limit": 1000.0}, r"nominal.torque_limit = 1000 but torque_limit ="),
])
def test_a_tampered_nominal_section_is_refused(tmp_path, changes, message):
    with pytest.raises(InputError, match=message):
        load_robot(_failure_file(tmp_path, **changes))


def test_nominal_null_is_refused(tmp_path):
    path = _failure_file(tmp_path)
    path.write_text(path.read_text().split("nominal:")[0] + "nominal: null\n")
    with pytest.raises(InputError, match="nominal: must hold the physical keys"):
        load_robot(path)


def test_a_nominal_section_is_a_whole_robot(tmp_path):
    path = _failure_file(tmp_path)
    path.write_text(path.read_text().replace("  Jxx:", "  Jxx_: "))
    # the misspelt key named first, with its suggestion, then the key it leaves missing
    with pytest.raises(InputError, match=r"nominal: unknown parameter key\(s\) \['Jxx_'\]; did you mean 'Jxx'\?; "
                       r"missing parameter key\(s\) \['Jxx'\]"):
        load_robot(path)
    path.write_text("".join(line for line in path.read_text().splitlines(keepends=True)
                            if not line.startswith("  Jxx_: ")))
    with pytest.raises(InputError, match="nominal: missing parameter key"):
        load_robot(path)


# ---------------------------------------------------------------- poles and the Nyquist frequency

def test_nyquist_rule():
    Ts = 0.01
    limit = math.pi / Ts  # 314.16 rad/s
    check_poles_nyquist([-3 + 0.999 * limit * 1j, -3 - 0.999 * limit * 1j, -4.0], Ts)
    for imag in (limit, 400.0, 1e300):
        with pytest.raises(InputError, match=r"not below the Nyquist frequency pi/Ts = 314.159 rad/s"):
            check_poles_nyquist([-2.0, complex(-3, imag), complex(-3, -imag)], Ts, "--poles")


def test_nyquist_rule_is_about_aliasing():
    """Why the rule: two poles 2 pi / Ts apart in Im s are one discrete pole."""
    import cmath

    Ts, s = 0.01, complex(-3, 400)
    alias = s - 2j * math.pi / Ts  # -3 + 85.7j, inside the strip
    assert abs(cmath.exp(s * Ts) - cmath.exp(alias * Ts)) < 1e-12
    check_poles_nyquist([alias, alias.conjugate()], Ts)


def test_robot_file_poles_beyond_nyquist_are_refused(tmp_path, robot_text):
    path = tmp_path / "r.yaml"
    path.write_text(robot_text + 'control:\n  poles: [-2, -3, "-3+400j", "-3-400j", -10, -14]\n')
    with pytest.raises(InputError, match=r"control.poles\[2\] = -3\+400j: \|Im\| = 400 rad/s is not below"):
        load_robot(path)


def test_gains_file_poles_beyond_nyquist_are_refused(tmp_path):
    path = tmp_path / "g.yaml"
    path.write_text('control:\n  observer_poles: [-20, -21, "-5+1e300j", "-5-1e300j", -30, -31]\n')
    with pytest.raises(InputError, match=r"observer_poles\[2\] = -5\+1e\+300j: .* Nyquist"):
        load_gains(path, load_robot())


def test_fingerprint_unchanged():
    """The fingerprint of gains files already written stays what it was."""
    robot = load_robot()
    assert fingerprint(robot.params) == robot.fingerprint() and len(robot.fingerprint()) == 12


# ---------------------------------------------------------------- trajectory files (--trajectory)

def _trajectory(tmp_path, text):
    path = tmp_path / "traj.csv"
    path.write_text(text)
    return path


@pytest.mark.parametrize("text, message", [
    ("t,x_r,alpha_r\n0,0,0\n1e-300,1,0\n", "t must increase by at least 1e-06 s from row to row; rows 1 and 2"),
    ("t,x_r,alpha_r\n0,0,0\n2,1,0\n2,1,1\n", "rows 2 and 3 (t = 2.0 and 2.0 s) are 0 s apart"),
    ("t,x_r,alpha_r\n0,0,0\n3,1,0\n1,1,0\n", "rows 2 and 3"),
    ("t,x_r,alpha_r\n5,0,0\n6,1,0\n", "the first knot is at t = 5 s, after the run's start"),
    ("t,x_r,alpha_r\n1e9,1,0\n", "t must be <= 1e+06"),
    ("t,x_r,alpha_r\n0,0,0,7\n3,1,0\n", "line 2 has 4 field(s), the header 3"),
    ("t,x_r,alpha_r\n0,0\n", "line 2 has 2 field(s)"),
    ("t,x_r,alpha_r,speed\n0,0,0,1\n", "needs a header t,x_r,alpha_r"),
    ("t,x_r,alpha_r\n0,0,0\n3,1_0,0\n", "line 3, x_r must be a number"),
    ("t,x_r,alpha_r\n0,0,0\n3,inf,0\n", "line 3, x_r must be finite"),
    ("t,x_r,alpha_r\n0,0,0\n3,101,0\n", "line 3, x_r must be <= 100"),
])
def test_trajectory_files_are_refused_with_the_rule(tmp_path, text, message):
    from twabr_drake.model.trajectory_file import read_trajectory

    with pytest.raises(InputError, match=f"--trajectory .*traj.csv: .*{_escape(message)}"):
        read_trajectory(_trajectory(tmp_path, text))


def _escape(text):
    import re

    return re.escape(text)


def test_a_trajectory_in_any_column_order_with_exponents(tmp_path):
    from twabr_drake.model.trajectory_file import read_trajectory

    data = read_trajectory(_trajectory(tmp_path, "alpha_r,t,x_r\n0,-1,0\n\n5e-1,2.5,1e-1\n"))
    assert data.tolist() == [[-1.0, 0.0, 0.0], [2.5, 0.1, 0.5]]


@pytest.mark.parametrize("make, message", [
    (lambda d: "/dev/zero", "it is a device, not a regular file"),
    (lambda d: (os.mkfifo(d / "fifo.csv"), d / "fifo.csv")[1], "it is a FIFO"),
    (lambda d: ((d / "bin.csv").write_bytes(b"t,x_r,alpha_r\n0,\xff,0\n"), d / "bin.csv")[1], "is not UTF-8 text"),
])
def test_hostile_trajectory_files_are_one_line(tmp_path, make, message):
    proc = hostile_cli("simulate", "--trajectory", make(tmp_path), "--duration", "0.1")
    one_line_refusal(proc, "--trajectory", message)


def test_cli_trajectory_times_too_close_are_one_line(tmp_path):
    """Drake's own check ("Times must be at least 2.2e-16 apart") was a traceback."""
    proc = hostile_cli("simulate", "--trajectory", _trajectory(tmp_path, "t,x_r,alpha_r\n0,0,0\n1e-300,1,0\n"),
                       "--duration", "0.1")
    one_line_refusal(proc, "t must increase by at least 1e-06 s")


def test_cli_trajectory_starting_late_is_refused(tmp_path):
    """It held its first value all run, and the report claimed a reference [1, 0] and a 1 m error."""
    proc = hostile_cli("simulate", "--trajectory", _trajectory(tmp_path, "t,x_r,alpha_r\n1e5,1,0\n1e5+1,1,0\n"),
                       "--duration", "0.1")
    one_line_refusal(proc, "--trajectory")
    proc = hostile_cli("simulate", "--trajectory", _trajectory(tmp_path, "t,x_r,alpha_r\n100,1,0\n101,1,0\n"),
                       "--duration", "0.1")
    one_line_refusal(proc, "the first knot is at t = 100 s, after the run's start")


# ---------------------------------------------------------------- numeric flags on every command

def _number_actions():
    """(command, flag, type) of every flag that takes a value through a ``type=`` parser."""
    from twabr_drake.cli import build_parser

    parser = build_parser()
    sub = parser._subparsers._group_actions[0]
    for command, p in sub.choices.items():
        for action in p._actions:
            if action.option_strings and action.type is not None and action.nargs != 0:
                yield command, action.option_strings[0], action.type


@pytest.mark.parametrize("probe", ["1e308", "-1e308", "1_0", "0.0_1", "nan", "1e308,1e308", "1_0,0"])
def test_every_numeric_flag_refuses_what_is_no_number_or_out_of_range(probe):
    import argparse

    accepted = []
    for command, flag, parse in _number_actions():
        try:
            parse(probe)
        except (argparse.ArgumentTypeError, ValueError):
            continue
        accepted.append(f"{command} {flag}")
    assert accepted == [], f"{probe!r} accepted by {accepted}"


@pytest.mark.parametrize("args, message", [
    (["analyze", "--ref-x", "1e308"], "--ref-x must be <= 100"),
    (["discretize", "--Ts", "0.0_1"], "--Ts must be a number"),
    (["robustness", "--seed", "1_0"], "--seed must be an integer"),
    (["robustness", "--ref-alpha", "1e308"], "--ref-alpha must be <= 100"),
    (["simulate", "--theta0", "1_0e-2"], "--theta0 must be a number"),
])
def test_numeric_flags_in_range_on_every_command(args, message):
    proc = hostile_cli(*args)
    assert proc.returncode == 2 and message in proc.stderr and "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.parametrize("poles, message", [
    ("-2,-3,-3+400j,-3-400j,-10,-14", r"--poles[2] = -3+400j: |Im| = 400 rad/s is not below the Nyquist frequency"),
    ("-2,-3,-3+1e300j,-3-1e300j,-10,-14", "is not below the Nyquist frequency pi/Ts = 314.159 rad/s"),
    ("-2,-3,-3+1_0j,-3-1_0j,-10,-14", "--poles must be a number"),
])
def test_design_poles_beyond_nyquist_are_refused(poles, message):
    proc = hostile_cli("design", "--controller", "pole", f"--poles={poles}")
    one_line_refusal(proc, message)


def test_design_poles_below_nyquist_are_placed():
    import json as _json

    proc = hostile_cli("design", "--controller", "pole", "--poles=-2,-3,-3+300j,-3-300j,-10,-14", "--json")
    assert proc.returncode == 0, proc.stderr
    s = [complex(*p) for p in _json.loads(proc.stdout)["poles_s"]]
    assert any(abs(p - complex(-3, 300)) < 1e-6 * 300 for p in s)  # the pole asked for, not an alias
