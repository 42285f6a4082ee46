"""``design --auto`` on actuator robots (issue 30): one controller on each of the four robots (the packaged
DC-motor and stepper robots, and the two written from the docs), designed and then checked as a user
checks it, ``simulate --gains`` of the same step. Every controller on every robot, with its time:
``python benchmarks/auto_actuators.py`` (the README's table)."""

import json

import pytest
from conftest import REPO, run_cli, shared_design

HOVERBOARD = str(REPO / "tests" / "data" / "hoverboard_dc.yaml")
SMALL_STEPPER = str(REPO / "tests" / "data" / "small_stepper.yaml")
LIMITS = {"balancebug_stepper": (400.0, "rad/s^2"), "nxtway_gs_motor": (8.0, "V"), HOVERBOARD: (36.0, "V"),
          SMALL_STEPPER: (300.0, "rad/s^2")}  # the files' max_acceleration, V_max
CASES = [("balancebug_stepper", "lqi", (1.0, 1.5708)), ("nxtway_gs_motor", "pole", (0.5, 1.5708)),
         (HOVERBOARD, "lqr", (1.0, 1.5708)), (SMALL_STEPPER, "observer", (1.0, 1.5708))]


@pytest.mark.parametrize("robot,controller,step", CASES, ids=lambda v: str(v).split("/")[-1])
def test_auto_designs_an_actuator_robot_that_performs_the_step(robot, controller, step, tmp_path):
    gains = tmp_path / "g.yaml"
    proc = shared_design("--params", robot, "--controller", controller, "--auto", "--ref-x", step[0], "--ref-alpha",
                         step[1], output=gains)
    assert proc.returncode == 0, proc.stderr
    auto = json.loads(proc.stdout)["auto"]
    out = json.loads(run_cli("simulate", "--params", robot, "--gains", gains, "--controller", controller, "--theta0", 0,
                             "--ref-x", step[0], "--ref-alpha", step[1], "--json", check=True).stdout)
    limit, unit = LIMITS[robot]
    assert out["command_unit"] == unit
    assert not out["fell"] and out.get("lost_steps", 0) == 0
    assert abs(out["final_error"][0]) < 1e-3 and abs(out["final_error"][1]) < 1e-3
    assert out["max_abs_torque"] <= limit * (1 + 1e-9)
    # the figures --auto reports are those of the run simulate repeats (a stepper's: its confirming run)
    assert out["settling_time"] == pytest.approx(auto["settling_time"], abs=1e-9)
