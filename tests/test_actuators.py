"""Actuators (issue 19 item 1): the ``actuator:`` section, the DC motor and stepper systems,
the designs on the actuator's input model, Yamamoto's NXTway-GS voltage model."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twabr_drake.errors import InputError
from twabr_drake.model.actuators.config import ActuatorConfig, actuator_from_dict
from twabr_drake.model.robot_file import load_robot

STEPPER_FILE = "models/balancebug_stepper.yaml"
MOTOR_FILE = "models/nxtway_gs_motor.yaml"


# --- the actuator: section ------------------------------------------------------------------

def test_default_is_the_ideal_torque_source():
    robot = load_robot()
    assert robot.actuator == ActuatorConfig()
    assert robot.actuator.type == "torque" and robot.actuator.command_unit == "N m"
    assert robot.actuator.command_limit(robot.params) == robot.params.torque_limit


def test_shipped_actuator_files():
    motor = load_robot(MOTOR_FILE).actuator
    assert (motor.type, motor.R_m, motor.K_t, motor.K_b, motor.V_max, motor.friction) == \
        ("dc_motor", 6.69, 0.317, 0.468, 8.0, 0.0022)
    # stall torque n Kt V / Rm: the 0.379 N m of models/nxtway_gs.yaml's torque limit
    assert motor.stall_torque() == pytest.approx(0.317 * 8 / 6.69)
    assert motor.stall_torque() == pytest.approx(0.379, abs=1e-3)
    # back-EMF folded into the damping: the c_r of models/nxtway_gs.yaml
    assert motor.back_emf_damping() == pytest.approx(load_robot("nxtway_gs").params.c_r, rel=1e-12)
    stepper = load_robot(STEPPER_FILE).actuator
    assert stepper.type == "stepper" and stepper.command_unit == "rad/s^2"
    assert stepper.microstep_angle == pytest.approx(2 * math.pi / 3200)
    assert stepper.rotor_teeth == 50
    # the curve is interpolated linearly and held beyond its last point
    assert stepper.pullout(0.0) == pytest.approx(0.40)
    assert stepper.pullout(-30.0) == pytest.approx((0.26 + 0.15) / 2)
    assert stepper.pullout(1e3) == 0.0


@pytest.mark.parametrize("section, message", [
    ({"type": "hydraulic"}, "actuator.type must be one of ['torque', 'dc_motor', 'stepper'], got 'hydraulic'"),
    ({"type": "dc_motor", "R_m": 1, "K_t": 1, "K_b": 1}, "type dc_motor needs the key(s) ['V_max']"),
    ({"type": "dc_motor", "R_m": 0, "K_t": 1, "K_b": 1, "V_max": 8}, "actuator.R_m must be in (0, 1000.0]"),
    ({"type": "dc_motor", "R_m": 1, "K_t": 1, "K_b": 1, "V_max": "8"}, "actuator.V_max must be a number"),
    ({"type": "dc_motor", "R_m": 1, "K_t": 1, "K_b": 1, "V_max": 8, "microsteps": 16},
     "actuator.microsteps is a key of type stepper, not of type dc_motor"),
    ({"type": "torque", "R_m": 1}, "actuator.R_m is a key of type dc_motor, not of type torque"),
    ({"type": "stepper", "max_acceleration": 100}, "type stepper needs the key(s) ['pullout_torque']"),
    ({"type": "stepper", "max_acceleration": 100, "pullout_torque": [[1, 0.4]]}, "pullout_torque[0]: speed 1"),
    ({"type": "stepper", "max_acceleration": 100, "pullout_torque": [[0, 0.4], [0, 0.3]]},
     "pullout_torque[1]: speed 0"),
    ({"type": "stepper", "max_acceleration": 100, "pullout_torque": [[0, -0.4]]}, "torque must be in [0, 1000]"),
    ({"type": "stepper", "max_acceleration": 100, "pullout_torque": [[0, 0.4, 1]]}, "must be a pair"),
    ({"type": "stepper", "max_acceleration": 100, "pullout_torque": "0.4"}, "must be a list of [speed rad/s"),
    ({"type": "stepper", "max_acceleration": 100, "pullout_torque": [[0, 0.4]], "steps_per_rev": 202},
     "multiple of 4"),
    ({"deadband": -0.1}, "actuator.deadband must be in [0, 100]"),
    ({"backlash": 1.0}, "actuator.backlash must be in [0, 0.5]"),
    ({"invert_motor": ["x"]}, "actuator.invert_motor must be a list of distinct wheels"),
    ({"invert_motor": "r"}, "actuator.invert_motor must be a list"),
    ({"invert_motor": ["r", "r"]}, "distinct"),
    ({"swap_motors": "yes"}, "actuator.swap_motors must be true or false"),
    ({"frobnicate": 1}, "actuator: unknown key(s) ['frobnicate']"),
    ("dc_motor", "actuator: expected a mapping"),
])
def test_bad_sections_name_the_key(section, message):
    with pytest.raises(InputError) as err:
        actuator_from_dict(section)
    assert message in str(err.value)


def test_section_in_a_robot_file(tmp_path):
    text = open("models/balancebug.yaml").read()
    path = tmp_path / "robot.yaml"
    path.write_text(text + "actuator:\n  invert_motor: [l]\n  swap_motors: true\n  deadband: 0.02\n")
    actuator = load_robot(path).actuator
    assert (actuator.type, actuator.invert_motor, actuator.swap_motors, actuator.deadband) == \
        ("torque", ("l",), True, 0.02)
    path.write_text(text + "actuator:\n  type: dc_motor\n  R_m: 1\n  K_t: 0.1\n  K_b: 0.1\n  V_max: 12\n"
                    "  gear_ratio: 30\n")
    with pytest.raises(InputError, match=r"robot.yaml: actuator.gear_ratio = 30 but gamma = 1"):
        load_robot(path)
    path.write_text(text + "actuator:\n  type: dc_motor\n  R_m: 1\n  K_t: 0.1\n  K_b: 0.1\n  V_max: 12\n")
    assert load_robot(path).actuator.gear_ratio == 1.0  # the robot's gamma
