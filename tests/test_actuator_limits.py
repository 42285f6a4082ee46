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
    assert not limited.metrics["fell"]
    from conftest import REPO

    readme = " ".join((REPO / "README.md").read_text().split())
    assert f"peaks at {peak:.3f} N m at the wheels, {peak_free:.3f} N m with the current limit taken away" in readme


# --- controllability and observability on the scaled model -----------------------------------------

ROBOTS = [HOVERBOARD, "models/nxtway_gs_motor.yaml", "models/nxtway_gs.yaml", "models/balancebug.yaml",
          "models/balancebug_stepper.yaml"]


def _model(path, equilibrium="upright"):
    from conftest import REPO

    from twabr_drake.analysis.linearize import linearize

    robot = load_robot(path if Path(path).is_absolute() else REPO / path)
    return linearize(robot.params, equilibrium, actuator=robot.actuator)


PBH_GAP = 1e-10  # measured: reachable modes >= 2e-6, lost ones <= 5e-18 (relative), on every robot here


def _pbh(A, B):
    """The Popov-Belevitch-Hautus test in the model's own units, by scipy's SVD: per eigenvalue of A the
    smallest singular value of [lambda I - A, B] over ||[A, B]|| (0 for a mode B cannot reach)."""
    import scipy.linalg

    n, norm = A.shape[0], np.linalg.norm(np.hstack([A, B]), 2)
    return [scipy.linalg.svdvals(np.hstack([z * np.eye(n) - A, B]))[-1] / norm for z in np.linalg.eigvals(A)]


@pytest.mark.parametrize("equilibrium", ["upright", "downward"])
@pytest.mark.parametrize("path", ROBOTS)
def test_every_robot_is_controllable_and_observable(path, equilibrium):
    """Each robot balances, so each is controllable from its command and observable from x, alpha, theta;
    the PBH test agrees, and so does python-control's ctrb (numpy's round-off rank tolerance) with time in
    units of the fastest mode (1 / max |eig A|; in seconds it says rank 5 for the NXTway-GS). The
    hoverboard's and the NXTway-GS's [B, AB, ...] in their own units span 12 to 15 decades (their motors' -100 and -250 1/s modes against the body's 4 and 7 1/s), which a relative
    rank tolerance of 1e-9 on the raw matrix read as rank 2."""
    from twabr_drake.analysis.linearize import controllability, observability, output_matrix

    A, B = _model(path, equilibrium)
    C = output_matrix()
    ctrb, obsv = controllability(A, B), observability(A, C)
    print(f"{Path(path).name} {equilibrium}: {ctrb}, {obsv}")
    assert (ctrb.rank, ctrb.full_rank, obsv.rank, obsv.full_rank) == (6, True, 6, True)
    assert min(_pbh(A, B)) > PBH_GAP and min(_pbh(A.T, C.T)) > PBH_GAP
    import control

    w = np.max(np.abs(np.linalg.eigvals(A)))
    assert np.linalg.matrix_rank(control.ctrb(A / w, B / w)) == 6 == np.linalg.matrix_rank(control.obsv(A / w, C))
    assert ctrb.condition_number <= ctrb.unscaled_condition_number


@pytest.mark.parametrize("path", ROBOTS)
def test_uncontrollable_and_unobservable_modes_are_still_found(path):
    """The scaling must not hide a lost mode. Both wheels given the same command: the yaw's two states
    (alpha, alpha_dot) are unreachable, the other four reachable. Only the tilt measured: theta and
    theta_dot are seen, and v where it enters the tilt's dynamics (A[theta_dot, v] != 0: the back-EMF
    and the viscous friction; not on the acceleration-input model), never x or the yaw. PBH agrees."""
    from twabr_drake.analysis.linearize import controllability, observability, output_matrix
    from twabr_drake.model.plant import THETA_DOT, V

    A, B = _model(path)
    same = np.column_stack([B[:, 0] + B[:, 1]] * 2)
    ctrb = controllability(A, same)
    assert (ctrb.rank, ctrb.full_rank) == (4, False) and min(_pbh(A, same)) < PBH_GAP
    C = output_matrix([4])
    obsv = observability(A, C)
    seen = 3 if A[THETA_DOT, V] != 0 else 2
    assert (obsv.rank, obsv.full_rank) == (seen, False) and min(_pbh(A.T, C.T)) < PBH_GAP


def test_the_verdict_does_not_depend_on_units():
    """A change of units of the states (mm for m, mrad for rad: a similarity), of the command (mV) and of
    time (ms) leaves controllability as it is, and the scaled condition number nearly so."""
    from twabr_drake.analysis.linearize import controllability, observability, output_matrix

    A, B = _model(HOVERBOARD)
    T = np.diag([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])  # x = T x_new: x_new in mm, mrad
    T[1, 1] = 1.0  # v stays in m/s
    scale_u, scale_t = 1e-3, 1e-3
    A_new = np.linalg.solve(T, A @ T) * scale_t
    B_new = np.linalg.solve(T, B) * scale_u * scale_t
    C_new = output_matrix() @ T
    before, after = controllability(A, B), controllability(A_new, B_new)
    assert after.full_rank and observability(A_new, C_new).full_rank
    print(f"scaled condition {before.condition_number:.4g} -> {after.condition_number:.4g}, unscaled "
          f"{before.unscaled_condition_number:.4g} -> {after.unscaled_condition_number:.4g}")
    assert after.condition_number == pytest.approx(before.condition_number, rel=0.5)


def test_linearize_cli_on_the_hoverboard_robot():
    text = _cli("linearize", "--params", HOVERBOARD).stdout
    print(text)
    assert "u = [V_r, V_l] the dc_motor's motor voltage (V)" in text
    assert "B (per V) =" in text and "T_r" not in text
    assert "controllable: True (rank 6" in text and "observable from ['x', 'alpha', 'theta']: True (rank 6" in text
    out = json.loads(_cli("linearize", "--params", HOVERBOARD, "--json").stdout)
    assert (out["input_names"], out["input_unit"], out["command_unit"]) == (["V_r", "V_l"], "V", "V")
    assert out["controllable"] is True and out["observable"] is True and out["controllability_rank"] == 6
    assert out["controllability_condition_unscaled"] > 1e12 > out["controllability_condition"]
    torque = json.loads(_cli("linearize", "--json").stdout)
    assert (torque["input_names"], torque["command_unit"]) == (["T_r", "T_l"], "N m")
    stepper = _cli("discretize", "--params", "models/balancebug_stepper.yaml").stdout
    assert "u = [phi_ddot_r, phi_ddot_l]" in stepper and "B_d (per rad/s^2) =" in stepper


# --- figures in the command's unit, with its limit ---------------------------------------------------

def _lines_at(axis, value):
    return [line for line in axis.get_lines() if np.allclose(line.get_ydata(), value)]


def _panel(fig, title_start):
    (axis,) = [a for a in fig.axes if a.axison and a.get_title().startswith(title_start)]
    return axis


def test_dc_motor_run_is_drawn_in_volts_with_both_limits():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # the figure's own module: only to close it

    from twabr_drake.reporting.plotting import plot_closed_loop

    run = _hoverboard_run(LIMIT, duration=0.5)
    fig = plot_closed_loop(run, torque_limit=LIMIT)  # as twabr simulate --plot calls it
    command = _panel(fig, "applied voltage")
    assert command.get_ylabel() == "voltage [V]"
    assert [line.get_label() for line in command.get_lines()[:2]] == ["V_r", "V_l"]
    assert _lines_at(command, V_MAX) and _lines_at(command, -V_MAX)  # the battery, not 15
    assert not _lines_at(command, LIMIT)
    wheel = _panel(fig, "wheel torque")
    assert wheel.get_ylabel() == "wheel torque [N m]" and _lines_at(wheel, LIMIT) and _lines_at(wheel, -LIMIT)
    speed = _panel(fig, "wheel speed")
    assert _lines_at(speed, V_MAX / K_B)  # the no-load speed at V_max, V_max / (n K_b)
    (box,) = [t.get_text() for a in fig.axes for t in a.texts]
    assert "max |command|:" in box and "V (limit 36)" in box and "(limit 15)" in box and "N m (limit 36)" not in box
    plt.close(fig)


def test_stepper_run_is_drawn_in_rad_per_s2_with_its_limits():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # the figure's own module: only to close it

    from conftest import REPO

    from twabr_drake.controllers.options import LoopOptions
    from twabr_drake.reporting.plotting import plot_closed_loop
    from twabr_drake.simulation.closed_loop import simulate_closed_loop

    robot = load_robot(REPO / "models" / "balancebug_stepper.yaml")
    run = simulate_closed_loop(robot.params, LoopOptions("pole", actuator=robot.actuator), theta0=0.05, duration=0.5)
    fig = plot_closed_loop(run, torque_limit=robot.params.torque_limit)
    command = _panel(fig, "applied wheel acceleration")
    assert command.get_ylabel() == "wheel acceleration [rad/s^2]"
    assert _lines_at(command, 400.0) and _lines_at(command, -400.0)  # max_acceleration
    wheel = _panel(fig, "wheel torque (pull-out")
    pullout = [line for line in wheel.get_lines() if line.get_label().startswith("pull-out")]
    assert len(pullout) == 2 and np.all(pullout[0].get_ydata() <= 0.4) and np.max(pullout[0].get_ydata()) == 0.4
    speed = _panel(fig, "wheel speed")
    assert _lines_at(speed, 20000 * 2 * math.pi / (200 * 16))  # max_step_rate microsteps/s as rad/s
    (box,) = [t.get_text() for a in fig.axes for t in a.texts]
    assert "rad/s^2 (limit 400)" in box and "steps lost: 0 full steps" in box
    plt.close(fig)


# --- check-robot: a DC motor's deadband, in volts -----------------------------------------------------

def _check_dc_robot_on_stand(tmp_path, deadband, file_deadband=0.0):
    """check-robot on the emulated hoverboard robot on its stand, its motor-to-wheel deadband ``deadband``
    (N m at the wheel: the emulator's nonideal chain), its file stating ``file_deadband``. The emulated
    wheels have bearing friction (0.1 N m s/rad, 0.09 s with their inertia): behind a dead zone the motor's
    back-EMF cannot brake them, and a wheel coasting on from its own ramp would move while the other's ramps."""
    import queue
    import re
    import threading

    from twabr_drake.hardware.check_robot import TruthWatcher, check_robot
    from twabr_drake.hardware.driver import HardwareDriver
    from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp
    from twabr_drake.hardware.wiring_faults import Wiring

    robot = load_robot(HOVERBOARD)
    actuator = dataclasses.replace(robot.actuator, deadband=file_deadband)
    truth = tmp_path / "stand.csv"
    truth_params = dataclasses.replace(robot.params, c_r=0.1, c_l=0.1)
    bot = RobotEmulator(truth_params, EmulatorSettings(max_time=60.0, on_stand=True, theta0=0.1, deadband=deadband),
                        truth_path=truth, actuator=robot.actuator)
    lines = queue.Queue()
    thread = threading.Thread(target=serve_tcp, args=(bot, "127.0.0.1:0", lines.put, True), daemon=True)
    thread.start()
    url = re.search(r"socket://\S+", lines.get(timeout=30)).group(0)
    driver = HardwareDriver(url, robot.params, lockstep=True, command_limit=V_MAX)
    said = []
    report = check_robot(driver, robot.params, Wiring(), robot.sensors.counts_per_rev,
                         TruthWatcher(truth, robot.params), say=said.append, actuator=actuator)
    thread.join(30)
    return report, said


def test_check_robot_finds_a_dc_motors_deadband_in_volts(tmp_path):
    """A 2 N m dead zone between motor and wheel: the wheel starts at 2 R_m / (n K_t) = 0.82 V (the wheel at
    rest, no back-EMF), past the 0.45 V (1.25 % of V_max) the check allows; the patch is the deadband in N m.
    Without a dead zone it passes; with the patch in the file it passes. The ramp (1.8 V/s) is seen to move
    the wheel 3 counts (5.9 mrad) about 77 ms, 0.14 V, after the start (the back-EMF holds its speed): the
    check takes that off; left on, a clean NXTway-GS (0.4 V/s, 360 counts) would show a 0.15 V deadband."""
    report, said = _check_dc_robot_on_stand(tmp_path, deadband=2.0)
    (check,) = [c for c in report.checks if c.name == "deadband"]
    print(check.line(), check.patch)
    start = 2.0 * R_M / K_T
    assert report.aborted is None and not check.passed and check.unit == "V"
    # within two periods of the ramp (2 x 9 mV) and the wheel's lag J / D = 4 ms behind the back-EMF's law
    # (the 0.1 N m s/rad bearing friction, not in the file's D, makes it 0.3 % slower still)
    tolerance = 1.8 * (2 * 0.005 + 0.009 / 2.18)
    assert min(check.measured) == pytest.approx(start, abs=tolerance)
    assert check.patch["actuator"]["deadband"] == pytest.approx(2.0, abs=tolerance * K_T / R_M)
    assert report.faults == ["deadband"]
    assert any(" V/s" in line for line in said) and not any("N m/s" in line for line in said)
    clean, _ = _check_dc_robot_on_stand(tmp_path, deadband=0.0)
    (check,) = [c for c in clean.checks if c.name == "deadband"]
    assert check.passed and max(check.measured) < tolerance and clean.faults == []
    patched, _ = _check_dc_robot_on_stand(tmp_path, deadband=2.0, file_deadband=2.0)
    (check,) = [c for c in patched.checks if c.name == "deadband"]
    assert check.passed, check.line()


# --- a stepper's limits -------------------------------------------------------------------------------

def test_stepper_step_rate_is_held_at_max_step_rate():
    """The step generator integrates the acceleration command, d w / dt = u, and stops at +-max_step_rate:
    400 rad/s^2 for 0.2 s would be 80 rad/s; the BalanceBug's 20000 microsteps/s is 39.27 rad/s, reached at
    0.098 s and held (then the other way down, from the held rate)."""
    from pydrake.systems.analysis import Simulator

    from conftest import REPO

    from twabr_drake.model.actuators.stepper import Stepper

    robot = load_robot(REPO / "models" / "balancebug_stepper.yaml")
    stepper = Stepper(robot.params, robot.actuator)
    simulator = Simulator(stepper)
    context = simulator.get_mutable_context()
    stepper.GetInputPort("state").FixValue(context, np.zeros(6))
    command = stepper.GetInputPort("command").FixValue(context, [400.0, -400.0])
    simulator.AdvanceTo(0.05)
    rate = stepper.GetOutputPort("step_rate").Eval(context)
    np.testing.assert_allclose(rate, [400 * 0.05 / (2 * math.pi / 3200)] * np.array([1, -1]), rtol=1e-6)
    simulator.AdvanceTo(0.2)
    # held from the integrator step that crosses it: over by at most u h (measured 0.04 microsteps/s)
    np.testing.assert_allclose(stepper.GetOutputPort("step_rate").Eval(context), [20000.0, -20000.0], rtol=1e-5)
    command.GetMutableData().set_value(np.array([-400.0, 400.0]))
    simulator.AdvanceTo(0.25)
    np.testing.assert_allclose(stepper.GetOutputPort("step_rate").Eval(context),
                               [20000.0 - 400 * 0.05 / (2 * math.pi / 3200)] * np.array([1, -1]), rtol=1e-5)
