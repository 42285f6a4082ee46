"""Robot files that are not robots, and flags and output paths that are bad (issue 13)."""

import os
import time

import numpy as np
import pytest
import sympy as sp
import yaml

from twabr_drake.cli import main
from twabr_drake.model.params import (MAX_UNSTABLE_POLE_SAMPLE_PRODUCT, PARAM_SPECS, RobotParams,
                                      fastest_unstable_pole, load_params, packaged_params_path)
from twabr_drake.model.yaml_input import MAX_ALIASES, MAX_FILE_BYTES

REFUSAL_TIME_LIMIT = 30.0  # s: a refusal takes well under a second; on a busy 2-core machine, a few


@pytest.fixture
def good_text():
    return packaged_params_path("balancebug").read_text()


def _with(text, key, value_text):
    """The BalanceBug file with one line ``key: value_text`` instead of its own."""
    lines = [f"{key}: {value_text}" if line.startswith(f"{key}:") else line for line in text.splitlines()]
    return "\n".join(lines) + "\n"


def _one_line_error(tmp_path, text, *must_contain, binary=False):
    path = tmp_path / "robot.yaml"
    path.write_bytes(text) if binary else path.write_text(text)
    with pytest.raises(ValueError) as info:
        load_params(path)
    message = str(info.value)
    assert "\n" not in message and len(message) < 400, message
    assert str(path) in message, message
    for part in must_contain:
        assert part in message, message
    return message


@pytest.mark.parametrize("key, value", [
    ("M", "1.0e+300"), ("M", "1" * 400), ("c_r", "1.0e+300"), ("Jyy", "1e300"), ("M", "1e-300"),
    ("gamma", "1e6"), ("r", "1e3"), ("torque_limit", "0"), ("sample_time", "1e-9"), ("g", "-.inf"),
])
def test_absurd_values_name_the_file_and_key(tmp_path, good_text, key, value):
    message = _one_line_error(tmp_path, _with(good_text, key, value), f"parameter '{key}' must be")
    assert len(message) < 250  # the 400-digit value is cut


def test_sample_time_against_the_fastest_unstable_pole(tmp_path, good_text):
    from twabr_drake.analysis.linearize import linearize

    # the bound from Drake's linearization (independent of the validator's own finite differences)
    p = load_params()
    pole = np.max(np.linalg.eigvals(linearize(p)[0]).real)
    assert pole == pytest.approx(9.8158, abs=1e-4) and fastest_unstable_pole(p) == pytest.approx(pole, rel=1e-6)
    limit = MAX_UNSTABLE_POLE_SAMPLE_PRODUCT / pole
    assert p.replace(sample_time=0.99 * limit).sample_time == 0.99 * limit
    _one_line_error(tmp_path, _with(good_text, "sample_time", 1.01 * limit), "parameter 'sample_time'", "9.816 1/s")
    _one_line_error(tmp_path, _with(good_text, "sample_time", 10), "parameter 'sample_time' must be in [1e-05, 0.5] s")


def test_inertias_must_be_physical(tmp_path, good_text):
    # BalanceBug: Jxx 0.0091 <= Jyy + Jzz = 0.0099; Jwa = m r^2 / 2 = 2.84e-5
    _one_line_error(tmp_path, _with(good_text, "Jxx", 0.0100), "parameter 'Jxx' = 0.01 kg m^2 exceeds Jyy + Jzz")
    _one_line_error(tmp_path, _with(good_text, "Jzz", 0.0158), "parameter 'Jzz'")
    load_params_text = _with(good_text, "Jwa", 0.05 * 0.0337**2)  # all of the wheel's mass at the rim: allowed
    (tmp_path / "ok.yaml").write_text(load_params_text)
    assert load_params(tmp_path / "ok.yaml").Jwa == pytest.approx(5.67845e-5)
    _one_line_error(tmp_path, _with(good_text, "Jwa", 6e-5), "parameter 'Jwa'", "exceeds m r^2 = 5.67845e-05")


def test_the_ranges_imply_a_positive_definite_mass_matrix():
    """M_hat(theta) of the sympy derivation, at random physical robots within the ranges."""
    from twabr_drake.model.derivation import SYMBOLS, derive, q

    rng = np.random.default_rng(1)
    for rotor in ("lab", "relative"):
        M_hat = sp.lambdify([q[3], *SYMBOLS.values()], derive(rotor).M_hat, "numpy")
        for _ in range(200):
            v = {k: 10 ** rng.uniform(np.log10(max(lo, 1e-9)), np.log10(hi)) for k, (lo, hi, *_) in PARAM_SPECS.items()}
            v["Jxx"], v["Jyy"], v["Jzz"] = v["Jyy"] * rng.uniform(0, 1), v["Jyy"], v["Jyy"] * rng.uniform(0, 1)
            v["Jxx"] = min(v["Jxx"], v["Jyy"] + v["Jzz"])
            v["Jwa"] = v["m"] * v["r"] ** 2 * rng.uniform(0, 1)
            theta = rng.uniform(-np.pi, np.pi)
            M = np.array(M_hat(theta, *(v[k] for k in SYMBOLS)), dtype=float)
            assert np.all(np.linalg.eigvalsh(M) > 0)


@pytest.mark.parametrize("text, value", [
    ("1e-2", 0.01), ("1E-2", 0.01), ("+1e-2", 0.01), ("1.0e-2", 0.01), ("0.01", 0.01), (".01", 0.01),
])  # "1_0e-3" is refused (issue 23: numbers as numbers; tests/test_input_guard.py)
def test_numbers_in_any_yaml_spelling(tmp_path, good_text, text, value):
    (tmp_path / "r.yaml").write_text(_with(good_text, "sample_time", text))
    assert load_params(tmp_path / "r.yaml").sample_time == pytest.approx(value, rel=1e-15)


def test_integers_are_stored_as_floats(tmp_path, good_text):
    (tmp_path / "r.yaml").write_text(_with(good_text, "M", "2"))
    M = load_params(tmp_path / "r.yaml").M
    assert M == 2.0 and type(M) is float


def test_alias_bomb_is_refused_quickly(tmp_path):
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 9)]
    start = time.perf_counter()
    _one_line_error(tmp_path, "\n".join(lines) + "\n", f"more than {MAX_ALIASES} aliases")
    assert time.perf_counter() - start < REFUSAL_TIME_LIMIT


def test_a_few_aliases_are_fine_and_a_nest_is_cut(tmp_path, good_text):
    text = good_text.replace("c_r: 0.002", "c_r: &c 0.002").replace("c_l: 0.002", "c_l: *c")
    (tmp_path / "r.yaml").write_text(text)
    assert load_params(tmp_path / "r.yaml").c_l == 0.002
    _one_line_error(tmp_path, "M: " + "[" * 5000 + "]" * 5000 + "\n", "nested deeper than")


def test_huge_values_are_cut_and_huge_files_refused(tmp_path, good_text):
    message = _one_line_error(tmp_path, _with(good_text, "M", "x" * 100_000), "parameter 'M' must be a number")
    assert len(message) < 300
    _one_line_error(tmp_path, _with(good_text, "M", "x" * (MAX_FILE_BYTES + 1)), f"larger than {MAX_FILE_BYTES}")


def test_non_regular_files_are_refused(tmp_path):
    with pytest.raises(ValueError, match="/dev/zero: it is a device, not a regular file"):
        load_params("/dev/zero")
    with pytest.raises(ValueError, match="it is a directory"):
        load_params(tmp_path)
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    start = time.perf_counter()
    with pytest.raises(ValueError, match="fifo.yaml: it is a FIFO"):
        load_params(fifo)
    assert time.perf_counter() - start < REFUSAL_TIME_LIMIT


def test_undecodable_files_name_the_file(tmp_path, good_text):
    _one_line_error(tmp_path, good_text.encode("utf-16"), "is not UTF-8 text (byte 0xff at offset 0)", binary=True)
    _one_line_error(tmp_path, b"M: \xa4\n", "byte 0xa4 at offset 3", binary=True)
    _one_line_error(tmp_path, b"M: 1\x00\n", "not valid YAML: character 0 at offset 4 is not allowed", binary=True)
    _one_line_error(tmp_path, b"M: [1\n", "not valid YAML at line 2", binary=True)


def test_duplicate_keys_are_refused(tmp_path, good_text):
    _one_line_error(tmp_path, good_text + "M: 5.0\n", "duplicate key 'M'")


def test_robot_params_from_python_are_checked_too():
    values = {k: getattr(load_params(), k) for k in PARAM_SPECS}
    with pytest.raises(ValueError, match=r"parameter 'gamma' must be in \[0.01, 1000\]"):
        RobotParams(**{**values, "gamma": 1e6})
    with pytest.raises(ValueError, match="parameter 'torque_limit' must be in"):
        load_params().replace(torque_limit=0.0)


def test_readme_key_table_states_every_range():
    from conftest import REPO

    readme = (REPO / "README.md").read_text()
    for key, (lo, hi, unit, meaning) in PARAM_SPECS.items():
        assert f"| `{key}` | [{lo:g}, {hi:g}] | {unit} | {meaning} |" in readme, key


# ---------------------------------------------------------------- CLI: flags and output paths

def _cli(capsys, *args):
    try:
        code = main([str(a) for a in args])
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("args", [
    ["simulate", "--theta0", "-1e-1", "--duration", "0.05", "--json"],
    ["simulate", "--theta0=-1E-1", "--duration", "0.05", "--json"],
    ["simulate", "--ref-x", "-2e-1", "--duration", "0.05", "--json"],
    ["simulate", "--ref-alpha", "-.5", "--duration", "0.05", "--json"],
])
def test_negative_numbers_in_any_form(capsys, args):
    code, out, err = _cli(capsys, *args)
    assert code in (0, 5), err  # parsed and run (5: a 0.05 s run does not settle)
    assert '"settling_time"' in out


@pytest.mark.parametrize("args, message", [
    (["simulate", "--theta0", "-inf"], "--theta0 must be finite"),
    (["simulate", "--ref-x", "-1e3"], "--ref-x must be >= -100"),
    (["simulate", "--ref-alpha", "101"], "--ref-alpha must be <= 100"),
    (["discretize", "--Ts", "1e-9"], "--Ts must be >= 1e-05"),
    (["robot-emulator", "--pty", "--max-time", "1e308"], "--max-time must be <= 86400"),
    (["robot-emulator", "--pty", "--sensor-rate", "1e-300"], "--sensor-rate must be >= 1"),
    (["robot-emulator", "--pty", "--gyro-bias", "-1e9"], "--gyro-bias must be >= -10"),
])
def test_numeric_flags_have_ranges(capsys, args, message):
    code, out, err = _cli(capsys, *args)
    assert code == 2 and out == "" and len(err.strip().splitlines()) == 1 and message in err, err


@pytest.mark.parametrize("flag, where, message", [
    ("--plot", "missing/run.png", "folder"),
    ("--plot", "/proc/run.png", "cannot write there"),
    ("--plot", ".", "is a directory"),
    ("--plot", "run.txt", "must end in one of"),
    ("--plot", "run", "must end in one of"),
])
def test_simulate_output_paths_are_checked_before_the_run(capsys, tmp_path, monkeypatch, flag, where, message):
    monkeypatch.chdir(tmp_path)
    start = time.perf_counter()
    code, out, err = _cli(capsys, "simulate", "--duration", "3600", flag, where)
    assert time.perf_counter() - start < REFUSAL_TIME_LIMIT  # refused before an hour of simulation
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err and flag in err, err
    assert os.listdir(tmp_path) == []


def test_output_path_check_leaves_files_alone(tmp_path):
    from twabr_drake.io_paths import check_output_path

    existing = tmp_path / "old.csv"
    existing.write_text("keep")
    check_output_path(existing, "--log")
    assert existing.read_text() == "keep"
    check_output_path(tmp_path / "new.csv", "--log")
    assert not (tmp_path / "new.csv").exists()
    with pytest.raises(ValueError, match="--log /dev/null: exists and is not a regular file"):
        check_output_path("/dev/null", "--log")


@pytest.mark.parametrize("args, flag", [
    (["run", "--port", "socket://127.0.0.1:1", "--log", "/proc/x.csv"], "--log"),
    (["robot-emulator", "--listen", "127.0.0.1:0", "--truth", "/no/such/dir/t.csv"], "--truth"),
])
def test_hardware_output_paths_are_checked_before_the_link(capsys, args, flag):
    code, out, err = _cli(capsys, *args)
    assert code == 2 and len(err.strip().splitlines()) == 1 and flag in err, err


def test_bad_robot_file_on_the_cli(capsys, tmp_path, good_text):
    path = tmp_path / "robot.yaml"
    path.write_text(_with(good_text, "M", "1.0e+300"))
    for command in ("linearize", "discretize", "simulate"):
        code, out, err = _cli(capsys, command, "--params", path)
        assert code == 2 and out == "" and len(err.strip().splitlines()) == 1, err
        assert str(path) in err and "parameter 'M'" in err
