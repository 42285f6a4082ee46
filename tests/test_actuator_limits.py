"""One meaning of each actuator limit (issue 30, point 1): a DC motor's ``torque_limit`` is its
current limit at the wheel, enforced wherever the motor runs; the command's unit and limit on
every figure and table; controllability and observability judged on a scaled model.

The robot of these tests is ``tests/data/hoverboard_dc.yaml``: an 8 kg body on 0.085 m hub
motors on 36 V (K_t = K_b = 0.85, R_m = 0.35 ohm: a stall torque of 87 N m at V_max, the
drivers' current limit 15 N m at the wheel)."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from twabr_drake.model.robot_file import load_robot

HOVERBOARD = str(Path(__file__).parent / "data" / "hoverboard_dc.yaml")
K_T, K_B, R_M, V_MAX, FRICTION, LIMIT = 0.85, 0.85, 0.35, 36.0, 0.02, 15.0  # the file's, read here by eye


def _cli(*args, check=True):
    return subprocess.run([sys.executable, "-m", "twabr_drake.cli", *map(str, args)], capture_output=True,
                          text=True, check=check)


def _motor_outputs(motor, command, state):
    context = motor.CreateDefaultContext()
    motor.GetInputPort("command").FixValue(context, command)
    motor.GetInputPort("state").FixValue(context, state)
    return (motor.GetOutputPort("torque").Eval(context), motor.GetOutputPort("current").Eval(context))


def _omega(state, r, b):
    """The wheels' speeds relative to the body, (v +- b alpha_dot) / r - theta_dot (rad/s)."""
    v, alpha_dot, theta_dot = state[1], state[3], state[5]
    return np.array([(v + b * alpha_dot) / r - theta_dot, (v - b * alpha_dot) / r - theta_dot])


# --- the DC motor: the current limit at the wheel --------------------------------------------------

@pytest.mark.parametrize("command, state", [
    ([36.0, -36.0], np.zeros(6)),  # stall at +-V_max: 87 N m unlimited, clipped to 15
    ([2.0, -1.0], np.zeros(6)),  # 4.86 N m and -2.43 N m: inside the limit
    ([10.0, 36.0], np.array([0.0, -1.5, 0.0, 2.0, 0.1, 0.5])),  # back-EMF adds to V (braking): past the limit
    ([36.0, 36.0], np.array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])),  # a fast wheel: back-EMF 30 V, inside
])
def test_dc_motor_torque_is_the_current_limited_closed_form(command, state):
    from twabr_drake.model.actuators.dc_motor import DcMotor

    robot = load_robot(HOVERBOARD)
    omega = _omega(state, robot.params.r, robot.params.b)
    i = (np.array(command) - K_B * omega) / R_M
    i_max = LIMIT / K_T
    expected_i = np.clip(i, -i_max, i_max)
    torque, current = _motor_outputs(DcMotor(robot.params, robot.actuator), command, state)
    print(f"V {command}, omega {omega}: unlimited {K_T * i} N m, limited {K_T * expected_i - FRICTION * omega}")
    np.testing.assert_allclose(current, expected_i, rtol=1e-12)
    # friction outside the clip: the wheel torque may pass the limit by the friction's share
    np.testing.assert_allclose(torque, K_T * expected_i - FRICTION * omega, rtol=1e-12)


def test_current_limit_gives_zero_gain_in_autodiff_and_leaves_the_linearization_at_rest():
    from pydrake.autodiffutils import AutoDiffXd, ExtractGradient, InitializeAutoDiff

    from twabr_drake.analysis.linearize import linearize
    from twabr_drake.model.actuators.dc_motor import DcMotor

    robot = load_robot(HOVERBOARD)
    motor = DcMotor(robot.params, robot.actuator).ToAutoDiffXd()
    context = motor.CreateDefaultContext()
    motor.GetInputPort("state").FixValue(context, np.array([AutoDiffXd(0.0)] * 6))  # at rest, constant
    for V, gain in ((1.0, K_T / R_M), (36.0, 0.0)):  # inside the limit n K_t / R_m (N m)/V; clipped: 0
        motor.GetInputPort("command").FixValue(context, InitializeAutoDiff(np.array([V, -V])))
        torque = motor.GetOutputPort("torque").Eval(context)
        np.testing.assert_allclose(ExtractGradient(torque), gain * np.eye(2), atol=1e-12)
    # at rest (i = 0) the limit does not enter: the model of the file equals the one with no limit to speak of,
    # and is the torque model with the back-EMF in the damping: B_V = B_T n K_t / R_m
    A, B = linearize(robot.params, actuator=robot.actuator)
    A_big, B_big = linearize(dataclasses.replace(robot.params, torque_limit=1000.0), actuator=robot.actuator)
    np.testing.assert_array_equal(A, A_big)
    np.testing.assert_array_equal(B, B_big)
    _, B_T = linearize(robot.params)
    np.testing.assert_allclose(B, B_T * K_T / R_M, rtol=1e-9, atol=1e-12)


def test_inductive_motor_current_rises_to_the_limit_and_stays_there():
    """L_m > 0: the current, a state, rises as 1 - exp(-t R/L) towards V / R_m = 103 A but the driver
    holds it at i_max = 17.6 A from t = -tau ln(1 - i_max R / V) on (wheels held)."""
    from pydrake.systems.analysis import Simulator

    from twabr_drake.model.actuators.dc_motor import DcMotor

    robot = load_robot(HOVERBOARD)
    L_m = 1e-3
    actuator = dataclasses.replace(robot.actuator, L_m=L_m)
    motor = DcMotor(robot.params, actuator)
    simulator = Simulator(motor)
    context = simulator.get_mutable_context()
    motor.GetInputPort("command").FixValue(context, [V_MAX, -V_MAX])
    motor.GetInputPort("state").FixValue(context, np.zeros(6))
    tau, i_max = L_m / R_M, LIMIT / K_T
    reach = -tau * math.log(1 - i_max * R_M / V_MAX)
    simulator.get_mutable_integrator().set_target_accuracy(1e-9)
    simulator.AdvanceTo(0.5 * reach)
    np.testing.assert_allclose(motor.GetOutputPort("current").Eval(context),
                               [V_MAX / R_M * (1 - math.exp(-0.5 * reach / tau))] * np.array([1, -1]), rtol=1e-4)
    simulator.AdvanceTo(10 * tau)
    state = context.get_continuous_state_vector().CopyToVector()
    print(f"current limit {i_max:.4f} A reached at {reach * 1e3:.4f} ms; state at 10 tau {state}")
    np.testing.assert_allclose(state, [i_max, -i_max], rtol=1e-6)
    np.testing.assert_allclose(motor.GetOutputPort("torque").Eval(context), [LIMIT, -LIMIT], rtol=1e-6)


def test_emulator_plant_enforces_the_current_limit():
    """``twabr robot-emulator``'s physics: the motor in front of the plant, the TORQUE frame's volts in."""
    from twabr_drake.hardware.emulator import RobotEmulator

    robot = load_robot(HOVERBOARD)
    emulator = RobotEmulator(robot.params, actuator=robot.actuator)
    plant = emulator.plant
    context = plant.CreateDefaultContext()
    plant.GetInputPort("torque").FixValue(context, [V_MAX, 3.0])
    np.testing.assert_allclose(plant.GetOutputPort("wheel_torque").Eval(context), [LIMIT, K_T * 3.0 / R_M],
                               rtol=1e-12)
    assert emulator.command_limit == V_MAX


GAINS_POLES = [-4.0, -5.0, -6.0, -7.0]  # the body's; the motor's own fast modes are kept where they are


def _hoverboard_run(torque_limit, theta0=0.25, duration=2.0):
    """Pole placement on the hoverboard robot (slow body poles, the motor's own modes kept) from a tilt
    that takes more than the current limit to catch."""
    from twabr_drake.analysis.linearize import linearize
    from twabr_drake.controllers.options import LoopOptions
    from twabr_drake.simulation.closed_loop import simulate_closed_loop

    robot = load_robot(HOVERBOARD)
    params = dataclasses.replace(robot.params, torque_limit=torque_limit)
    A, _ = linearize(robot.params, actuator=robot.actuator)
    eig = np.linalg.eigvals(A).real
    fast = sorted(e for e in eig if e < -20)  # the motor modes (-100.2, -60.4 1/s)
    options = LoopOptions("pole", actuator=robot.actuator, poles=tuple(GAINS_POLES + fast))
    return simulate_closed_loop(params, options, theta0=theta0, duration=duration)


def test_simulated_loop_enforces_the_current_limit():
    limited, free = _hoverboard_run(LIMIT), _hoverboard_run(1000.0)
    peak_free = np.max(np.abs(free.logs["wheel_torque"]))
    speed = np.max(np.abs(limited.logs["state"][1])) / 0.085 + np.max(np.abs(limited.logs["state"][5]))
    peak = np.max(np.abs(limited.logs["wheel_torque"]))
    print(f"peak wheel torque: {peak:.3f} N m limited (limit {LIMIT}), {peak_free:.3f} N m without; "
          f"fell {limited.metrics['fell']}, {free.metrics['fell']}")
    assert peak_free > 1.5 * LIMIT  # the scenario needs more than the limit
    assert peak <= LIMIT + FRICTION * speed + 1e-9  # the limit, and the friction outside it
    assert peak >= LIMIT - FRICTION * speed  # and it was reached
    assert limited.extra["max_abs_wheel_torque"] == pytest.approx(peak)
