import math

import pytest
import yaml

from conftest import run_cli
from twabr_drake.model.params import PARAM_RANGES, PARAM_SPECS, load_params, packaged_params_path


def _write(tmp_path, data):
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture
def good():
    return yaml.safe_load(packaged_params_path("balancebug").read_text())


def test_packaged_files_have_the_reference_values():
    bb = load_params("balancebug")
    assert (bb.M, bb.m, bb.r, bb.b, bb.l) == (1.2, 0.05, 0.0337, 0.085, 0.10)
    assert (bb.Jwa, bb.Jra, bb.torque_limit, bb.sample_time) == (2.84e-5, 3.5e-6, 0.4, 0.01)
    nxt = load_params("nxtway_gs")
    assert nxt.b == 0.14 / 2 and nxt.l == 0.144 / 2 and nxt.r == 0.04
    assert math.isclose(nxt.c_r, 0.317 * 0.468 / 6.69 + 0.0022, rel_tol=1e-15)
    assert nxt.Jyy == pytest.approx(0.6 * 0.072**2 / 3, rel=1e-12)


def test_default_is_balancebug():
    assert load_params() == load_params("balancebug")


@pytest.mark.parametrize("key", list(PARAM_SPECS))
def test_each_key_has_a_closed_physical_range(tmp_path, good, key):
    lo, hi = PARAM_SPECS[key][:2]
    for value in (lo - max(abs(lo), 1e-3) * 0.5, hi * 1.5, -1.0, 1e300):
        good[key] = value
        with pytest.raises(ValueError, match=rf"parameter '{key}' must be in \["):
            load_params(_write(tmp_path, good))


@pytest.mark.parametrize("key", ["Jzz", "Jwa", "Jwd", "Jra", "Jrd", "c_r", "c_l"])
def test_zero_is_allowed_for_inertias_and_friction(tmp_path, key):
    # the NXTway-GS file: Jxx = Jyy, so Jzz = 0 keeps the triangle inequality
    data = yaml.safe_load(packaged_params_path("nxtway_gs").read_text())
    data[key] = 0.0
    assert getattr(load_params(_write(tmp_path, data)), key) == 0.0


@pytest.mark.parametrize("value", ["heavy", True, None, [1.0], float("nan"), float("inf")])
def test_non_numbers(tmp_path, good, value):
    good["M"] = value
    with pytest.raises(ValueError, match="'M' must be a"):
        load_params(_write(tmp_path, good))


def test_missing_and_unknown_keys(tmp_path, good):
    del good["Jzz"]
    with pytest.raises(ValueError, match=r"missing parameter key\(s\) \['Jzz'\]"):
        load_params(_write(tmp_path, good))
    good["Jzz"] = 0.0033
    good["mass"] = 1.0
    with pytest.raises(ValueError, match=r"unknown parameter key\(s\) \['mass'\]"):
        load_params(_write(tmp_path, good))


def test_not_a_mapping(tmp_path):
    path = tmp_path / "robot.yaml"
    path.write_text("- 1\n- 2\n")
    with pytest.raises(ValueError, match="expected a mapping"):
        load_params(path)
    path.write_text("M: [1\n")
    with pytest.raises(ValueError, match="not valid YAML"):
        load_params(path)


def test_all_keys_documented():
    from twabr_drake.model.params import SECTIONS

    keys = set(yaml.safe_load(packaged_params_path("nxtway_gs").read_text()))
    assert set(PARAM_RANGES) == keys - set(SECTIONS)


@pytest.mark.parametrize("args, message", [
    (["linearize", "--params", "BAD"], "parameter 'g' must be in [1, 30] m/s^2 (gravity), got -9.81"),
    (["discretize", "--params", "BAD"], "parameter 'g' must be in [1, 30] m/s^2 (gravity), got -9.81"),
    (["linearize", "--params", "/no/such/file.yaml"], "cannot read parameter file"),
    (["discretize", "--Ts", "-0.01"], "--Ts must be >= 1e-05"),
    (["discretize", "--Ts", "abc"], "--Ts must be a number"),
    (["linearize", "--equilibrium", "sideways"], "invalid choice: 'sideways'"),
    (["linearize", "--rotor", "geared"], "invalid choice: 'geared'"),
    (["linearize", "--frobnicate"], "unrecognized arguments: --frobnicate"),
])
def test_cli_bad_input_is_one_line_and_exit_2(tmp_path, good, args, message):
    good["g"] = -9.81
    bad = _write(tmp_path, good)
    proc = run_cli(*[str(bad) if a == "BAD" else a for a in args])
    assert proc.returncode == 2
    assert proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert message in lines[0]
    assert "Traceback" not in proc.stderr
