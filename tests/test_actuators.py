"""Actuators (issue 19 item 1): the ``actuator:`` section, the DC motor and stepper systems,
the designs on the actuator's input model, Yamamoto's NXTway-GS voltage model."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from twabr_drake.errors import InputError
from twabr_drake.model.actuators.config import ActuatorConfig, actuator_from_dict
from twabr_drake.controllers.control_section import load_robot as load_checked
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
    ({"type": "dc_motor", "R_m": 0, "K_t": 1, "K_b": 1, "V_max": 8}, "actuator.R_m must be in [0.001, 1000.0] ohm, got 0"),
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


# --- Yamamoto's NXTway-GS: the voltage-input model and his LQR ---------------------------------
# Y. Yamamoto, "NXTway-GS Model-Based Design" (2011), section 3: his parameters, as published
# (../shared/reference/nxtway_gs.md), and his formulation written out here independently of the
# package: E [theta_w; psi]'' + F [theta_w; psi]' + G [theta_w; psi] = H [v_l; v_r].
YAMAMOTO = dict(g=9.81, m=0.03, R=0.04, M=0.6, W=0.14, D=0.04, H=0.144, Jm=1e-5, Rm=6.69, Kb=0.468, Kt=0.317,
                n=1.0, fm=0.0022, fw=0.0)
PUBLISHED_EIGENVALUES = [-241.19374, -95.56837, -6.51986, 0.0, 0.0, 7.43672]  # 1/s, torque model, relative rotor
PUBLISHED_Q = np.diag([1, 6e5, 1, 1, 4e2])  # on [theta_w, psi, theta_w_dot, psi_dot, integral of theta_w]
PUBLISHED_R = 1e3 * np.eye(2)
PUBLISHED_K = np.array([-0.8351, -34.1896, -1.2935, -2.8141, -0.4472])


def yamamoto_model(p=YAMAMOTO):
    """(A1 (4, 4), B1 (4, 2), yaw (a, b)): his pitch model in x1 = [theta_w, psi, theta_w_dot, psi_dot],
    u = [v_l, v_r] (V), and his yaw model phi'' = a phi' + b (v_r - v_l), from his E, F, G, H, I, J, K."""
    L = p["H"] / 2
    Jw, Jpsi = p["m"] * p["R"] ** 2 / 2, p["M"] * L ** 2 / 3
    Jphi = p["M"] * (p["W"] ** 2 + p["D"] ** 2) / 12
    n, Jm, R, M, m = p["n"], p["Jm"], p["R"], p["M"], p["m"]
    alpha, beta = n * p["Kt"] / p["Rm"], n * p["Kt"] * p["Kb"] / p["Rm"] + p["fm"]
    E = np.array([[(2 * m + M) * R ** 2 + 2 * Jw + 2 * n ** 2 * Jm, M * L * R - 2 * n ** 2 * Jm],
                  [M * L * R - 2 * n ** 2 * Jm, M * L ** 2 + Jpsi + 2 * n ** 2 * Jm]])
    F = 2 * np.array([[beta + p["fw"], -beta], [-beta, beta]])
    G = np.array([[0.0, 0.0], [0.0, -M * p["g"] * L]])
    H = np.array([[alpha, alpha], [-alpha, -alpha]])
    A1 = np.zeros((4, 4))
    A1[0, 2] = A1[1, 3] = 1.0
    A1[2:, :2], A1[2:, 2:] = -np.linalg.solve(E, G), -np.linalg.solve(E, F)
    B1 = np.zeros((4, 2))
    B1[2:] = np.linalg.solve(E, H)
    W = p["W"]
    I = m * W ** 2 / 2 + Jphi + W ** 2 / (2 * R ** 2) * (Jw + n ** 2 * Jm)
    J = W ** 2 / (2 * R ** 2) * (beta + p["fw"])
    K = W / (2 * R) * alpha
    return A1, B1, (-J / I, K / I)


def yamamoto_lqr(A1, B1):
    """His servo design: the pitch model with the integral of theta_w, continuous LQR, u = -K x."""
    import scipy.linalg

    A = np.zeros((5, 5))
    A[:4, :4], A[4, 0] = A1, 1.0
    B = np.vstack([B1, np.zeros((1, 2))])
    P = scipy.linalg.solve_continuous_are(A, B, PUBLISHED_Q, PUBLISHED_R)
    return np.linalg.solve(PUBLISHED_R, B.T @ P)


def _pitch_in_yamamoto_coordinates(A, B, r):
    """The lab model's pitch block in his coordinates: [x / r, theta, v / r, theta_dot], inputs [left, right]."""
    from twabr_drake.model.plant import THETA, THETA_DOT, V, X

    idx = [X, THETA, V, THETA_DOT]
    T = np.diag([1 / r, 1.0, 1 / r, 1.0])
    A1 = T @ A[np.ix_(idx, idx)] @ np.linalg.inv(T)
    B1 = T @ B[idx][:, ::-1]
    return A1, B1


def test_yamamoto_formulation_gives_his_published_lqr():
    # his own formulas, his Q and R: the published K (the check of the formulation written above)
    A1, B1, _ = yamamoto_model()
    K = yamamoto_lqr(A1, B1)
    np.testing.assert_allclose(K[0], PUBLISHED_K, atol=1e-3)
    np.testing.assert_allclose(K[1], PUBLISHED_K, atol=1e-3)


def test_nxtway_voltage_model_is_yamamotos():
    from twabr_drake.analysis.linearize import linearize
    from twabr_drake.model.plant import ALPHA_DOT

    robot = load_robot(MOTOR_FILE)
    A, B = linearize(robot.params, rotor="relative", actuator=robot.actuator)
    A1, B1 = _pitch_in_yamamoto_coordinates(A, B, robot.params.r)
    A1_y, B1_y, (yaw_a, yaw_b) = yamamoto_model()
    np.testing.assert_allclose(A1, A1_y, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(B1, B1_y, rtol=1e-9, atol=1e-9)
    # yaw: alpha_ddot = a alpha_dot + b (V_r - V_l)
    assert A[ALPHA_DOT, ALPHA_DOT] == pytest.approx(yaw_a, rel=1e-9)
    assert B[ALPHA_DOT, 0] == pytest.approx(yaw_b, rel=1e-9) and B[ALPHA_DOT, 1] == pytest.approx(-yaw_b, rel=1e-9)
    # his Q and R on the package's model: his published K
    K = yamamoto_lqr(A1, B1)
    np.testing.assert_allclose(K[0], PUBLISHED_K, atol=1e-3)


def test_back_emf_folded_into_the_damping_gives_the_published_eigenvalues():
    from twabr_drake.analysis.linearize import linearize

    motor = load_robot(MOTOR_FILE)
    A_V, B_V = linearize(motor.params, rotor="relative", actuator=motor.actuator)
    torque = load_robot("nxtway_gs")  # c_r = c_l = n Kt Kb / Rm + fm
    A_T, B_T = linearize(torque.params, rotor="relative")
    np.testing.assert_allclose(np.sort(np.linalg.eigvals(A_V).real), PUBLISHED_EIGENVALUES, atol=1e-5)
    np.testing.assert_allclose(A_V, A_T, rtol=1e-9, atol=1e-9)
    # the voltage enters through the torque constant: B_V = B_T n Kt / Rm
    np.testing.assert_allclose(B_V, B_T * 0.317 / 6.69, rtol=1e-9, atol=1e-12)


def test_dc_motor_torque_and_current_closed_form():
    from twabr_drake.model.actuators.dc_motor import DcMotor

    robot = load_robot(MOTOR_FILE)
    motor = DcMotor(robot.params, robot.actuator)
    context = motor.CreateDefaultContext()
    state = np.array([0.0, 0.2, 0.0, 1.0, 0.1, -0.5])  # v = 0.2 m/s, alpha_dot = 1, theta_dot = -0.5
    motor.GetInputPort("command").FixValue(context, [6.0, -3.0])
    motor.GetInputPort("state").FixValue(context, state)
    r, b = robot.params.r, robot.params.b
    omega = np.array([(0.2 + b) / r + 0.5, (0.2 - b) / r + 0.5])  # beta_dot - theta_dot
    current = (np.array([6.0, -3.0]) - 0.468 * omega) / 6.69
    np.testing.assert_allclose(motor.GetOutputPort("current").Eval(context), current, rtol=1e-12)
    np.testing.assert_allclose(motor.GetOutputPort("torque").Eval(context), 0.317 * current - 0.0022 * omega,
                               rtol=1e-12)


def test_dc_motor_inductance_is_a_first_order_lag():
    """With L_m > 0 the current rises as 1 - exp(-t R/L) to the quasi-static one (wheels held)."""
    from pydrake.systems.analysis import Simulator

    from twabr_drake.model.actuators.config import ActuatorConfig
    from twabr_drake.model.actuators.dc_motor import DcMotor

    robot = load_robot(MOTOR_FILE)
    L_m = 0.05
    actuator = ActuatorConfig(type="dc_motor", R_m=6.69, K_t=0.317, K_b=0.468, V_max=8.0, L_m=L_m)
    motor = DcMotor(robot.params, actuator)
    simulator = Simulator(motor)
    context = simulator.get_mutable_context()
    motor.GetInputPort("command").FixValue(context, [5.0, 5.0])
    motor.GetInputPort("state").FixValue(context, np.zeros(6))
    tau = L_m / 6.69
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    simulator.AdvanceTo(tau)
    i = motor.GetOutputPort("current").Eval(context)
    np.testing.assert_allclose(i, 5.0 / 6.69 * (1 - math.exp(-1)), rtol=1e-5)


# --- the stepper: the acceleration-input model and the servo ---------------------------------------

def _constrained_model_from_the_mass_matrix(params):
    """The acceleration-input model derived independently of Linearize and of AccelerationServo: the
    derivation's reduced M_hat, V_hat, E_hat and the Jacobian of H_hat at upright rest, with the wheels'
    relative accelerations G nu_dot = u imposed: [M_hat, -E_hat; G, 0] [nu_dot; tau] = [-V_hat nu - H; u]."""
    import sympy as sp

    from twabr_drake.model.derivation import SYMBOLS, derive, nu, q

    d = derive("lab")
    values = {SYMBOLS[k]: getattr(params, k) for k in SYMBOLS}
    at_rest = {q[2]: 0, q[3]: 0, **{v: 0 for v in nu}}
    M = np.array(d.M_hat.subs(values).subs(at_rest), dtype=float)
    Vh = np.array(d.V_hat.subs(values).subs(at_rest), dtype=float)
    dH_dtheta = np.array(d.H_hat.diff(q[3]).subs(values).subs(at_rest), dtype=float).ravel()
    E = np.array(d.E_hat.subs(values), dtype=float)
    r, b = params.r, params.b
    G = np.array([[1 / r, b / r, -1.0], [1 / r, -b / r, -1.0]])
    KKT = np.block([[M, -E], [G, np.zeros((2, 2))]])
    # nu_dot as a function of (theta, nu, u): columns of the solution
    solve = np.linalg.inv(KKT)[:3]
    A = np.zeros((6, 6))
    A[0, 1] = A[2, 3] = A[4, 5] = 1.0
    rows = [1, 3, 5]
    A[np.ix_(rows, [4])] = (solve[:, :3] @ -dH_dtheta)[:, None]
    A[np.ix_(rows, [1, 3, 5])] = solve[:, :3] @ -Vh
    B = np.zeros((6, 2))
    B[rows] = solve[:, 3:]
    return A, B, sp


def test_stepper_acceleration_input_model_from_the_mass_matrix():
    from twabr_drake.analysis.linearize import linearize

    robot = load_robot(STEPPER_FILE)
    A, B = linearize(robot.params, actuator=robot.actuator)
    A_ref, B_ref, _ = _constrained_model_from_the_mass_matrix(robot.params)
    np.testing.assert_allclose(A, A_ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(B, B_ref, rtol=1e-9, atol=1e-12)
    # the yaw is pure kinematics: alpha_ddot = r / (2 b) (u_r - u_l)
    assert B[3, 0] == pytest.approx(robot.params.r / (2 * robot.params.b), rel=1e-12)


def test_required_torque_reproduces_the_commanded_acceleration():
    """The inverse dynamics' torque, fed to the plant's own dynamics, gives the commanded wheel accelerations."""
    from twabr_drake.model.actuators.inverse_dynamics import required_torque
    from twabr_drake.model.conventions import DYNAMIC_PARAMS
    from twabr_drake.model.dynamics import numeric_dynamics

    params = load_robot(STEPPER_FILE).params
    state = [0.1, 0.3, 0.2, -0.4, 0.15, 0.7]
    accel = [12.0, -5.0]
    tau = required_torque(state, accel, params, "lab", "math")
    v_dot, a_ddot, th_ddot = numeric_dynamics("lab", "math")(state[2], state[4], state[1], state[3], state[5], *tau,
                                                             *[getattr(params, k) for k in DYNAMIC_PARAMS])
    r, b = params.r, params.b
    assert (v_dot + b * a_ddot) / r - th_ddot == pytest.approx(12.0, rel=1e-10)
    assert (v_dot - b * a_ddot) / r - th_ddot == pytest.approx(-5.0, rel=1e-10)


def test_stepper_torque_and_lost_steps_closed_form():
    from twabr_drake.model.actuators.stepper import Stepper

    robot = load_robot(STEPPER_FILE)
    stepper = Stepper(robot.params, robot.actuator)
    context = stepper.CreateDefaultContext()
    stepper.GetInputPort("command").FixValue(context, [0.0, 0.0])
    stepper.GetInputPort("state").FixValue(context, np.zeros(6))  # wheels at rest: pull-out 0.40 N m
    N = 50
    e = np.array([0.2 * math.pi / N, 2 * math.pi / N + 0.01])  # right: within a cycle; left: slipped one cycle
    context.SetContinuousState(np.concatenate([e, [0.0, 0.0]]))
    np.testing.assert_allclose(stepper.GetOutputPort("torque").Eval(context), 0.40 * np.sin(N * e), rtol=1e-12)
    # one electrical cycle (4 full steps) behind on the left wheel
    np.testing.assert_array_equal(stepper.GetOutputPort("lost_steps").Eval(context), [0, 4])
    # at speed the pull-out torque is the curve's: 30 rad/s relative, (0.26 + 0.15) / 2 N m, saturating
    state = np.zeros(6)
    state[1] = 30.0 * robot.params.r  # v: both wheels at 30 rad/s relative to the body
    stepper.GetInputPort("state").FixValue(context, state)
    context.SetContinuousState([math.pi / (2 * N), math.pi / (2 * N), 40.0, 30.0])
    np.testing.assert_allclose(stepper.GetOutputPort("torque").Eval(context), [0.205, 0.205], rtol=1e-12)


# --- the reference check: the stepper's torque against its pull-out curve ----------------------------

def _weak_stepper(tmp_path, scale=0.3):
    """The BalanceBug stepper with its pull-out curve times ``scale`` (a weaker motor or supply)."""
    import yaml

    data = yaml.safe_load(open(STEPPER_FILE))
    data["actuator"]["pullout_torque"] = [[w, scale * t] for w, t in data["actuator"]["pullout_torque"]]
    path = tmp_path / "weak_stepper.yaml"
    path.write_text(yaml.safe_dump(data))
    return load_checked(path)


def test_ramp_response_is_the_loop_driven_by_the_ramp():
    """The ramp's nominal response (the step response summed over the ramp's increments) against the
    nominal loop z(k+1) = F z(k) + G r(k), u(k) = N r(k) - K z(k) driven by r(k) = target min(k / n, 1)."""
    from twabr_drake.api import options_from_files
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.reference_shaping import loop_matrices
    from twabr_drake.simulation.pullout_check import nominal_response

    robot = load_checked(STEPPER_FILE)
    d = design(robot.params, options_from_files(robot, "lqi"))
    target, n, samples = np.array([1.0, 1.5708]), 37.5, 300
    x, u = nominal_response(d, target, ramp_samples=n, n_samples=samples)
    F, G, K_z = loop_matrices(d)
    z = np.zeros(F.shape[0])
    for k in range(samples):
        r = target * min(k / n, 1.0)
        np.testing.assert_allclose(x[:, k], z[:6], atol=1e-9)
        np.testing.assert_allclose(u[:, k], d.N @ r - K_z @ z, atol=1e-7)
        z = F @ z + G @ r


def test_a_maneuver_beyond_the_pullout_torque_is_refused(tmp_path):
    from twabr_drake.api import options_from_files
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.reference_shaping import InfeasibleStep
    from twabr_drake.model.actuators.inverse_dynamics import required_torques
    from twabr_drake.simulation.pullout_check import PULLOUT_MARGIN, nominal_response
    from twabr_drake.simulation.reference_plan import plan_loop_reference

    robot = _weak_stepper(tmp_path)  # 0.12 N m at rest
    options = options_from_files(robot, "pole")
    with pytest.raises(InfeasibleStep) as err:
        plan_loop_reference(robot.params, options, (0.8, 0.0), shape=False)
    text = str(err.value)
    assert "pull-out torque" in text and "it would lose steps" in text
    quoted = text[text.index("the right stepper"):text.index(": it would lose steps") + len(": it would lose steps")]
    assert quoted in _readme()  # the README quotes this refusal
    # the numbers, from the inverse dynamics along the nominal response, recomputed here
    d = design(robot.params, options)
    x, u = nominal_response(d, (0.8, 0.0))
    torque = required_torques(x, u, robot.params)
    r, b = robot.params.r, robot.params.b
    speed = np.array([(x[1] + b * x[3]) / r - x[5], (x[1] - b * x[3]) / r - x[5]])  # beta_dot - theta_dot
    ratio = np.abs(torque) / (PULLOUT_MARGIN * robot.actuator.pullout(speed))
    wheel, k = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    assert ratio.max() > 1
    assert f"the {('right', 'left')[wheel]} stepper would need {abs(torque[wheel, k]):.3g} N m at " \
        f"{abs(speed[wheel, k]):.3g} rad/s" in text
    # shaped, it is a ramp the steppers can follow
    plan = plan_loop_reference(robot.params, options, (0.8, 0.0), shape=True)
    assert plan.mode == "shaped" and "lose steps" in plan.describe()
    x, u = nominal_response(d, (0.8, 0.0), plan.ramp_time / d.Ts)
    torque = required_torques(x, u, robot.params)
    speed = np.array([(x[1] + b * x[3]) / r - x[5], (x[1] - b * x[3]) / r - x[5]])
    assert np.all(np.abs(torque) <= PULLOUT_MARGIN * robot.actuator.pullout(speed) + 1e-12)
    # the shipped robot takes the same step
    shipped = load_checked(STEPPER_FILE)
    assert plan_loop_reference(shipped.params, options_from_files(shipped, "pole"), (0.8, 0.0)).mode == "step"


def test_past_the_pullout_torque_steps_are_lost_in_simulation(tmp_path):
    """A step forced past a weak motor's curve (no reference check): the simulated stepper slips by
    whole electrical cycles (multiples of 4 full steps)."""
    from twabr_drake.api import options_from_files
    from twabr_drake.simulation.closed_loop import simulate_closed_loop

    robot = _weak_stepper(tmp_path, 0.15)
    result = simulate_closed_loop(robot.params, options_from_files(robot, "pole"), reference=(0.8, 0.0),
                                  duration=2.0)
    lost = result.logs["lost_steps"]
    assert result.extra["lost_steps"] > 0 and result.metrics["fell"]  # it slips, loses its footing and falls
    assert np.all(lost % 4 == 0)
    shipped = load_checked(STEPPER_FILE)
    result = simulate_closed_loop(shipped.params, options_from_files(shipped, "pole"), reference=(0.8, 0.0),
                                  duration=2.0)
    assert result.extra["lost_steps"] == 0 and not result.metrics["fell"]


# --- every controller on both actuator robots: the 1 m, pi/2 maneuver -------------------------------

MANEUVER = (1.0, 1.5708)
MANEUVER_DURATION = 12.0  # s


@functools.lru_cache(maxsize=None)
def _maneuver_run(robot_file, controller):
    """The project's run of the maneuver (shaped where a step is not feasible): (robot, options,
    plan, SimulationResult); cached, the README rows' test and their independent check share it."""
    from twabr_drake.api import options_from_files
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    robot = load_checked(robot_file)
    options = options_from_files(robot, controller)
    plan = plan_loop_reference(robot.params, options, MANEUVER, shape=True)
    result = simulate_closed_loop(robot.params, options, theta0=0.0, reference=MANEUVER,
                                  duration=MANEUVER_DURATION, reference_rates=rates_of(plan))
    return robot, options, plan, result


@pytest.mark.parametrize("robot_file", [STEPPER_FILE, MOTOR_FILE])
@pytest.mark.parametrize("controller", ["pole", "observer", "lqr", "lqi", "mpc"])
def test_actuator_robots_do_the_maneuver(robot_file, controller):
    robot, options, plan, result = _maneuver_run(robot_file, controller)
    m = result.metrics
    print(f"{robot.name} {controller}: settling {m['settling_time']} s, max |theta| {m['max_abs_theta']:.3f} rad, "
          f"max |command| {m['max_abs_torque']:.4g} {robot.actuator.command_unit}, "
          f"max |wheel torque| {result.extra['max_abs_wheel_torque']:.3f} N m, lost {result.extra.get('lost_steps')}")
    assert not m["fell"] and m["settling_time"] is not None
    assert abs(m["final_error"][0]) < 0.02 and abs(m["final_error"][1]) < 0.0314  # 2 cm, 2 % of pi/2
    assert result.extra.get("lost_steps", 0) == 0
    assert m["max_abs_torque"] <= robot.actuator.command_limit(robot.params) * (1 + 1e-9)
    # the README's row: settling time, peak tilt, peak wheel torque at their printed precision
    row = (f"| {robot.name} | {controller} | {m['settling_time']:.2f} | {m['max_abs_theta']:.3f} | "
           f"{result.extra['max_abs_wheel_torque']:.3f} |")
    assert row in _readme(), f"README row {row!r}"


# The rows of the linear controllers with the full state or the prediction observer, checked against an
# independent simulation (issue 24): tests/independent.py's own equations of the DC motor (T = n K_t (V - n K_b
# omega) / R_m - friction omega) and of the stepper (the step rate integrating the acceleration command, the
# rotor a stiff servo T_po(|omega|) sin(N e) + D (w - omega) within +-T_po), the parameters read from the file's
# actuator: section with yaml, its own discrete loop, shaped reference and settling criterion, integrated by
# classical RK4 at Ts / 4. Taken from the project: the gains (K, N, L, K_i: checked against scipy elsewhere) and
# the shaped reference's rates. MPC has no independent implementation here (its row is not covered).
#
# Tolerances. Measured over these 8 rows, the independent loop and the project's (Drake's RK3 at accuracy 1e-5,
# steps of at most Ts) settle at the same sample, and the peaks of tilt and wheel torque agree to 5e-5 (the
# independent loop with DOP853 at rtol 1e-9 instead of RK4 differs from the project's by the same 4e-5: the
# project's integrator's error); RK4 at Ts / 8 instead of Ts / 4 moves them by 4e-5 at most (the stepper's servo
# modes, |lambda| about 300 1/s, are at |lambda| Ts / 4 = 0.76). So: settling within one sample, peaks within
# 1e-3 of each other (20 x the largest measured difference; the stepper's servo damping left out moves its peak
# torque by 3e-3, the DC motor's friction by 5 %); against the README's row the same, plus half its last
# printed digit.
INDEPENDENT_PEAK_RTOL = 1e-3
INDEPENDENT_SUBSTEPS = 4  # RK4 steps per sample
README_HALF_DIGIT = (0.005, 0.0005, 0.0005)  # s, rad, N m: the row prints 2, 3 and 3 decimals


def _readme_row(name, controller):
    """(settling s, peak tilt rad, peak wheel torque N m) of the README's maneuver table row."""
    import re

    found = re.search(rf"\| {name} \| {controller} \| ([0-9.]+) \| ([0-9.]+) \| ([0-9.]+) \|", _readme())
    assert found, f"no README row for {name} {controller}"
    return tuple(float(v) for v in found.groups())


@pytest.mark.parametrize("robot_file", [STEPPER_FILE, MOTOR_FILE])
@pytest.mark.parametrize("controller", ["pole", "observer", "lqr", "lqi"])
def test_actuator_maneuver_rows_against_an_independent_simulation(robot_file, controller):
    from independent import (THETA, AccelerationModel, DcMotorModel, StepperModel, actuator_section, settling_time,
                             simulate)

    robot, options, plan, result = _maneuver_run(robot_file, controller)
    d = result.design
    section = actuator_section(robot_file)
    if section["type"] == "dc_motor":
        model, design_model = DcMotorModel(robot.params, section), DcMotorModel(robot.params, section, quasi_static=True)
    else:
        model, design_model = StepperModel(robot.params, section), AccelerationModel(robot.params, section)
    # the design model (the command's input: V, rad/s^2), linearized and discretized here, is the project's
    A_d, B_d = design_model.discrete()
    assert np.max(np.abs(A_d - d.A_d)) < 1e-9 and np.max(np.abs(B_d - d.B_d)) < 1e-9 * np.max(np.abs(d.B_d))
    Ts = model.Ts
    if plan.mode == "step":
        reference = MANEUVER
    else:  # the shaper's ramp from zero: r(k) = min(k rate Ts, target), as README's "shaped" describes
        def reference(k):
            return tuple(math.copysign(min(k * rate * Ts, abs(v)), v) for v, rate in zip(MANEUVER, plan.rates))
    run = simulate(model, d.K, d.N, reference=reference, duration=MANEUVER_DURATION, L=d.L if options.observed else None,
                   K_i=d.K_i, A_d=A_d, B_d=B_d, substeps=INDEPENDENT_SUBSTEPS)
    mine = (settling_time(run, MANEUVER), float(np.max(np.abs(run.x[:, THETA]))),
            float(np.max(np.abs(run.wheel_torque))))
    m = result.metrics
    project = (m["settling_time"], m["max_abs_theta"], result.extra["max_abs_wheel_torque"])
    row = _readme_row(robot.name, controller)
    print(f"{robot.name} {controller} ({plan.mode}): settling {mine[0]:.3f} s (project {project[0]:.3f}, README "
          f"{row[0]}), max |theta| {mine[1]:.6f} rad (project {project[1]:.6f}, README {row[1]}), max |wheel torque| "
          f"{mine[2]:.6f} N m (project {project[2]:.6f}, README {row[2]}); peaks differ by "
          f"{abs(mine[1] / project[1] - 1):.1e}, {abs(mine[2] / project[2] - 1):.1e}")
    assert not run.fell and mine[0] is not None
    if d.K_i is not None:  # these LQI rows never saturate: the anti-windup (a different rule here) never acts
        assert np.max(np.abs(run.command)) < model.limit
    assert abs(mine[0] - project[0]) <= Ts + 1e-9
    assert mine[1:] == pytest.approx(project[1:], rel=INDEPENDENT_PEAK_RTOL)
    assert abs(mine[0] - row[0]) <= README_HALF_DIGIT[0] + Ts + 1e-9
    for value, printed, half in zip(mine[1:], row[1:], README_HALF_DIGIT[1:]):
        assert abs(value - printed) <= half + INDEPENDENT_PEAK_RTOL * value, (value, printed)


def test_simulate_cli_reports_the_actuator(tmp_path):
    import json
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "twabr_drake.cli", "simulate", "--params", STEPPER_FILE,
                          "--ref-x", "1", "--ref-alpha", "1.5708", "--duration", "6", "--json"],
                         capture_output=True, text=True, check=True)
    report = json.loads(out.stdout)
    assert (report["actuator"], report["command_unit"], report["lost_steps"], report["fell"]) == \
        ("stepper", "rad/s^2", 0, False)
    weak = _weak_stepper(tmp_path)
    out = subprocess.run([sys.executable, "-m", "twabr_drake.cli", "simulate", "--params", weak.source,
                          "--controller", "pole", "--ref-x", "0.8", "--no-shape-reference"],
                         capture_output=True, text=True)
    assert out.returncode == 2 and "pull-out torque" in out.stderr and "lose steps" in out.stderr


# --- the emulated robot: the command in the actuator's unit, STEPS_LOST past the pull-out torque ---------

def _lockstep_run(tmp_path, *emulator_flags, duration=6.0, robot_file=STEPPER_FILE):
    """robot-emulator --lockstep with the stepper robot and ``twabr run --lockstep --json`` on it
    (no wall clock: the same under load): (run's exit code, its JSON report, its stderr)."""
    import json
    import re
    import subprocess
    import sys
    import time

    cli = [sys.executable, "-m", "twabr_drake.cli"]
    out = tmp_path / "emulator.log"
    emulator = subprocess.Popen([*cli, "robot-emulator", "--listen", "127.0.0.1:0", "--lockstep", "--params",
                                 robot_file, "--max-time", "120", *emulator_flags],
                                stdout=open(out, "w"), stderr=subprocess.STDOUT)
    try:
        for _ in range(1200):
            found = re.search(r"socket://\S+", out.read_text())
            if found or emulator.poll() is not None:
                break
            time.sleep(0.05)
        assert found, out.read_text()
        run = subprocess.run([*cli, "run", "--port", found.group(0), "--lockstep", "--params", robot_file,
                              "--controller", "observer", "--ref-x", "1", "--ref-alpha", "1.5708",
                              "--duration", str(duration), "--json"], capture_output=True, text=True, timeout=300)
    finally:
        emulator.terminate()
        emulator.wait(10)
    return run.returncode, json.loads(run.stdout), run.stderr


@pytest.mark.parametrize("robot_file", [STEPPER_FILE, MOTOR_FILE])
def test_emulated_actuator_robot_balances_the_maneuver(tmp_path, robot_file):
    """The TORQUE frames carry rad/s^2 (stepper) or V (DC motor): the emulated robot's actuator takes them."""
    code, report, err = _lockstep_run(tmp_path, robot_file=robot_file)
    assert code == 0, err
    assert report["fault"] == 0 and report["steps_lost"] is False
    assert report["max_abs_theta"] < 0.3 and abs(report["final_error"][2]) < 0.01


def test_emulated_stepper_past_its_pullout_torque_loses_steps_and_run_reports_it(tmp_path):
    # the robot's motors give 0.3 of what its file says (a weak supply): the host's check passes, the robot slips
    code, report, err = _lockstep_run(tmp_path, "--pullout-scale", "0.3")
    assert report["steps_lost"] is True and report["steps_lost_time"] > 0
    assert code != 0 and report["fault"] != 0  # it slipped, leaned past the tilt limit: zero torque, disarmed


@pytest.mark.parametrize("robot_file", [STEPPER_FILE, MOTOR_FILE])
def test_contact_plant_takes_the_actuator(robot_file):
    """The actuator goes in front of the MultibodyPlant with wheel-floor contact too."""
    from twabr_drake.api import options_from_files
    from twabr_drake.model.multibody import TwabrMultibody
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    robot = load_checked(robot_file)
    options = options_from_files(robot, "pole")
    plan = plan_loop_reference(robot.params, options, MANEUVER, shape=True)
    result = simulate_closed_loop(robot.params, options, reference=MANEUVER, duration=6.0,
                                  reference_rates=rates_of(plan), plant=TwabrMultibody(robot.params))
    assert "actuator" in result.loop.diagram.GetGraphvizString() or result.extra["actuator"] == robot.actuator.type
    assert not result.metrics["fell"] and result.metrics["settling_time"] is not None
    assert result.extra.get("lost_steps", 0) == 0


# --- the README's actuator figures -------------------------------------------------------------------

def _readme() -> str:
    from conftest import REPO

    return " ".join((REPO / "README.md").read_text().split())


def test_readme_actuator_figures():
    """The README's figures of its Actuators section, each recomputed here and printed."""
    import re

    from twabr_drake.analysis.linearize import linearize

    text = _readme()
    section = text[text.index("### Actuators: DC motors and steppers"):]
    motor = load_robot(MOTOR_FILE)
    A, B = linearize(motor.params, rotor="relative", actuator=motor.actuator)
    eig = np.sort(np.linalg.eigvals(A).real)
    print("NXTway-GS voltage model eigenvalues:", eig)
    said = [float(v) for v in re.search(r"are the torque model's with the back-EMF folded into the damping, "
                                        r"(\S+), (\S+), (\S+), 0, 0 and \+(\S+) 1/s", section).groups()]
    np.testing.assert_allclose(said, [eig[0], eig[1], eig[2], eig[5]], atol=5e-6)
    np.testing.assert_allclose(said, [v for v in PUBLISHED_EIGENVALUES if v != 0], atol=5e-6)
    gain = float(re.search(r"times n K_t / R_m = (\S+) \(N m\)/V", section).group(1))
    print("B_V / B_T:", 0.317 / 6.69)
    assert gain == pytest.approx(0.317 / 6.69, abs=5e-7)
    A1, B1 = _pitch_in_yamamoto_coordinates(A, B, motor.params.r)
    K = yamamoto_lqr(A1, B1)[0]
    print("K on this model:", K, "published:", PUBLISHED_K, "max difference:", np.max(np.abs(K - PUBLISHED_K)))
    said_K = [float(v) for v in re.search(r"give, on this model, K = \[(\S+), (\S+), (\S+), (\S+), (\S+)\]",
                                          section).groups()]
    np.testing.assert_allclose(said_K, K, atol=5e-5)
    np.testing.assert_allclose(said_K, PUBLISHED_K, atol=0)
    diff = float(re.search(r"the published K to (\S+)\.", section).group(1))
    assert diff == pytest.approx(np.max(np.abs(K - PUBLISHED_K)), rel=0.01)
    stepper = load_robot(STEPPER_FILE)
    A_a, B_a = linearize(stepper.params, actuator=stepper.actuator)
    A_t, _ = linearize(stepper.params)
    unstable_a, unstable_t = np.max(np.linalg.eigvals(A_a).real), np.max(np.linalg.eigvals(A_t).real)
    print("BalanceBug unstable pole, acceleration input:", unstable_a, "torque input:", unstable_t)
    m = re.search(r"acceleration-input model has the unstable pole (\S+) 1/s \(the torque model's: (\S+) 1/s\)",
                  section)
    assert float(m.group(1)) == pytest.approx(unstable_a, abs=5e-5)
    assert float(m.group(2)) == pytest.approx(unstable_t, abs=5e-5)
    yaw = float(re.search(r"with r / \(2 b\) = (\S+)\.", section).group(1))
    assert yaw == pytest.approx(B_a[3, 0], abs=5e-6) == stepper.params.r / (2 * stepper.params.b)
    # the same from tests/independent.py's acceleration-input model (its own inverse dynamics, central differences)
    from independent import AccelerationModel, Model, actuator_section

    A_i, B_i = AccelerationModel(stepper.params, actuator_section(STEPPER_FILE)).linearized()
    assert np.max(np.linalg.eigvals(A_i).real) == pytest.approx(float(m.group(1)), abs=5e-5)
    assert np.max(np.linalg.eigvals(Model(stepper.params).linearized()[0]).real) == \
        pytest.approx(float(m.group(2)), abs=5e-5)
    assert B_i[3, 0] == pytest.approx(yaw, abs=5e-6)


def test_motor_inductance_in_the_loop(tmp_path):
    """The electrical time constant L_m / R_m is the simulated motor's (the design model's current follows the
    voltage at once): with L_m / R_m = 1.5 ms, 0.37 of the 4 ms period, the NXTway-GS still balances the
    maneuver."""
    import yaml

    from twabr_drake.api import options_from_files
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    data = yaml.safe_load(open(MOTOR_FILE))
    data["actuator"]["L_m"] = 0.01
    path = tmp_path / "nxtway_inductive.yaml"
    path.write_text(yaml.safe_dump(data))
    robot = load_checked(path)
    options = options_from_files(robot, "pole")
    plan = plan_loop_reference(robot.params, options, MANEUVER)
    result = simulate_closed_loop(robot.params, options, reference=MANEUVER, duration=8.0,
                                  reference_rates=rates_of(plan))
    motor = result.loop.diagram.GetSubsystemByName("closed_loop").GetSubsystemByName("actuator")
    assert motor.num_continuous_states() == 2  # the currents
    assert not result.metrics["fell"] and result.metrics["settling_time"] is not None


def test_studies_run_an_actuator_robot_on_the_python_loop():
    """The all-C++ and batch loops model the ideal torque source: an actuator robot's analyze and robustness
    runs take the Python loop with its actuator (the C++ loop would apply rad/s^2 as N m and fall)."""
    from twabr_drake.api import options_from_files
    from twabr_drake.simulation.analyze import analyze_closed_loop
    from twabr_drake.studies.batch import runs_on_batch

    robot = load_checked(STEPPER_FILE)
    options = options_from_files(robot, "observer")
    assert not runs_on_batch(options) and runs_on_batch(options_from_files(load_checked("balancebug"), "observer"))
    analysis = analyze_closed_loop(robot.params, options, duration=4.0)
    steps = analysis.report["step_info"]
    assert steps["nonlinear_fell"] is False
    # the nonlinear step settles within 0.3 s of the linear model's (the C++ torque loop fell on it)
    assert steps["nonlinear"]["x"]["SettlingTime"] == pytest.approx(steps["linear"]["x"]["SettlingTime"], abs=0.3)


def test_stepper_quantized_to_the_microstep_grid():
    """quantize=True: the rotor is pulled to the commanded position rounded to the microstep grid
    (2 pi / 3200 rad at 1/16), the driver's resolution."""
    from twabr_drake.model.actuators.stepper import Stepper

    robot = load_robot(STEPPER_FILE)
    stepper = Stepper(robot.params, robot.actuator, quantize=True)
    context = stepper.CreateDefaultContext()
    stepper.GetInputPort("command").FixValue(context, [0.0, 0.0])
    step = 2 * math.pi / 3200
    state = np.zeros(6)
    state[0] = 0.3 * step * robot.params.r  # both wheels 0.3 microstep ahead of the body's zero (phi = 0.3 step)
    stepper.GetInputPort("state").FixValue(context, state)
    e = np.array([0.1 * step, 0.3 * step])  # commanded: 0.4 and 0.6 microstep -> the grid's 0 and 1
    context.SetContinuousState(np.concatenate([e, [0.0, 0.0]]))
    error = np.array([0.0, step]) - 0.3 * step
    np.testing.assert_allclose(stepper.GetOutputPort("torque").Eval(context), 0.40 * np.sin(50 * error), rtol=1e-9)
