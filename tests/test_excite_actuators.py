"""``--excite`` on the actuator robots (issue 30): the dither and the chirp in the command's unit (V for
the NXTway-GS's DC motors, rad/s^2 for the BalanceBug's steppers), sized to the command's limit, so the
robot stays upright; the ideal torque robots keep the excitation they were identified with.

References: the robot files' own numbers (V_max, max_acceleration, R_m, K_t, torque_limit), the log's
commanded and applied columns, and python-control's frequency response of the linearized robot.
"""

import dataclasses
import json

import control
import numpy as np
import pytest

from conftest import run_cli
from twabr_drake.analysis.linearize import linearize
from twabr_drake.hardware.excitation import (CHIRP_SHARE, DEFAULT_DITHER, DITHER_FRACTION, EXCITATION_LINE, Excitation,
                                             chirp_command, sized_excitation)
from twabr_drake.hardware.identify import read_log
from twabr_drake.model.robot_file import load_robot

UNITS = {"nxtway_gs_motor": "V", "balancebug_stepper": "rad/s^2"}


def file_limit(robot) -> float:
    """The command per wheel the excitation is sized against, from the file's own keys: V_max, or the voltage
    of the stall torque torque_limit = n K_t V / R_m where lower; a stepper's max_acceleration (its pull-out
    torque at rest, 0.4 N m, needs far more than 400 rad/s^2 of relative wheel acceleration)."""
    a, p = robot.actuator, robot.params
    if a.type == "dc_motor":
        return min(a.V_max, p.torque_limit * a.R_m / (a.gear_ratio * a.K_t))
    return a.max_acceleration


@pytest.mark.parametrize("name", UNITS)
def test_simulate_excite_stays_upright_with_the_dither_in_the_commands_unit(tmp_path, name):
    """The issue's command (it fell at 0.12 s and 0.73 s): upright, the dither +-5 % of the limit in V or
    rad/s^2, and the log's applied command is the commanded one plus exactly that dither."""
    log = tmp_path / "excite.csv"
    out = run_cli("simulate", "--params", name, "--controller", "observer", "--duration", "5", "--theta0", "0.02",
                  "--excite", "--log", log, "--json", check=True)
    report = json.loads(out.stdout)
    robot = load_robot(name)
    limit = robot.actuator.command_limit(robot.params)
    assert not report["fell"] and report["t_final"] == pytest.approx(5.0)
    assert report["max_abs_theta"] < 0.1
    assert report["command_unit"] == UNITS[name] and report["max_abs_torque"] <= limit
    assert report.get("lost_steps", 0) == 0
    dither = report["excitation"]["dither"]
    assert dither["unit"] == UNITS[name]
    assert dither["amplitude"] == pytest.approx(DITHER_FRACTION * file_limit(robot), rel=1e-9)
    assert dither["band_hz"] == pytest.approx(1 / (2 * 2 * robot.params.sample_time))
    data = read_log(log)
    # the excitation in the log's first lines, as the JSON has it
    line = next(c for c in data.comments if c.startswith(EXCITATION_LINE))
    assert json.loads(line[len(EXCITATION_LINE):])["dither"] == dither
    applied = np.vstack([data["torque_T_r"], data["torque_T_l"]])
    commanded = np.clip(np.vstack([data["command_T_r"], data["command_T_l"]]), -limit, limit)
    np.testing.assert_allclose(np.abs(applied - commanded), dither["amplitude"], rtol=1e-9)
    # right and left independent
    assert abs(np.corrcoef(applied[0] - commanded[0], applied[1] - commanded[1])[0, 1]) < 0.1


@pytest.mark.parametrize("name", ["balancebug", "nxtway_gs"])
def test_the_ideal_torque_robots_keep_their_excitation(name):
    robot = load_robot(name)
    e = sized_excitation(robot.params, robot.actuator)
    default = Excitation()
    assert e.unit == "N m" and e.dither == DEFAULT_DITHER == 0.02 and e.limit == robot.params.torque_limit
    assert (e.x_amplitude, e.x_accel, e.alpha_amplitude, e.alpha_accel, e.f_low, e.f_high) == \
        (default.x_amplitude, default.x_accel, default.alpha_amplitude, default.alpha_accel, default.f_low,
         default.f_high)


def _chirp_need(A, B, e):
    """The chirp's command per wheel by python-control's frequency response: |x_r / G_x| + |alpha_r / G_alpha|
    over the band."""
    w = 2 * np.pi * np.geomspace(e.f_low, e.f_high, 200)
    total = 0.0
    for b, row, amplitude, accel in ((B[:, 0] + B[:, 1], 0, e.x_amplitude, e.x_accel),
                                     (B[:, 0] - B[:, 1], 2, e.alpha_amplitude, e.alpha_accel)):
        response = control.ss(A, b[:, None], np.eye(6)[[row]], np.zeros((1, 1))).frequency_response(w)
        total += np.max(np.minimum(amplitude, accel / w**2) / np.abs(np.ravel(response.magnitude)))
    return total


def test_a_small_battery_scales_the_chirp_down(tmp_path):
    """A 4 V battery on the NXTway-GS: the default chirp would need more than CHIRP_SHARE of it; the sweep is
    scaled so that it needs exactly that share, and the dither stays 5 % of the limit."""
    robot = load_robot("nxtway_gs_motor")
    actuator = dataclasses.replace(robot.actuator, V_max=4.0)
    A, B = linearize(robot.params, actuator=actuator)
    need = _chirp_need(A, B, Excitation())
    assert chirp_command(robot.params, actuator) == pytest.approx(need, rel=1e-6)
    assert need > CHIRP_SHARE * 4.0  # (5.3 V)
    e = sized_excitation(robot.params, actuator)
    assert e.unit == "V" and e.limit == 4.0
    assert e.chirp_scale == pytest.approx(CHIRP_SHARE * 4.0 / need, rel=1e-6)
    assert e.x_accel == pytest.approx(e.chirp_scale * 0.6) and e.alpha_amplitude == pytest.approx(e.chirp_scale * 0.6)
    assert _chirp_need(A, B, e) == pytest.approx(CHIRP_SHARE * 4.0, rel=1e-6)
    assert e.dither == pytest.approx(DITHER_FRACTION * 4.0)
