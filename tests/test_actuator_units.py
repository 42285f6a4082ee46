"""The analyze page names the inputs as the command they are (issue 30): V_r V_l for a DC motor,
the wheels' accelerations for a stepper, T_r T_l for the torque source, with the unit."""

import json

import pytest
from conftest import run_cli


@pytest.mark.parametrize("robot,names,unit", [("balancebug", ["T_r", "T_l"], "N m"),
                                              ("nxtway_gs_motor", ["V_r", "V_l"], "V"),
                                              ("balancebug_stepper", ["phi_ddot_r", "phi_ddot_l"], "rad/s^2")])
def test_analyze_names_the_command(robot, names, unit):
    out = json.loads(run_cli("analyze", "--params", robot, "--json", check=True).stdout)
    assert out["input_names"] == names and out["command_unit"] == unit
    text = run_cli("analyze", "--params", robot, check=True).stdout
    assert f"  {names[0]} alone, other wheel closed" in text
