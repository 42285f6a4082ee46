"""LQI servo: gains against python-control, zero steady error under a constant
disturbance in closed form, and the Drake controller against the sampled law."""

import control
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.lqi import DEFAULT_Q_I, LqiController, design_lqi
from twabr_drake.controllers.lqr import DEFAULT_Q, DEFAULT_R
from twabr_drake.controllers.pole import DEFAULT_POLES, design_pole_placement, reference_gain

TS = 0.01
C_T = np.zeros((2, 6))
C_T[0, 0] = C_T[1, 2] = 1.0  # y = [x, alpha]
STEP = np.array([0.3, 0.5])  # m, rad
DISTURBANCE = np.array([0.02, 0.02])  # N m on each wheel


@pytest.fixture(scope="module")
def model(params):
    A, B = linearize(params, "upright", "lab")
    return discretize(A, B, TS)


@pytest.fixture(scope="module")
def gains(model):
    return design_lqi(*model, C_T, TS, DEFAULT_Q, DEFAULT_R, DEFAULT_Q_I)


def _q_aug():
    return np.block([[DEFAULT_Q, np.zeros((6, 2))], [np.zeros((2, 6)), DEFAULT_Q_I]])


def test_gains_equal_python_control_dlqr_on_the_augmented_model(model, gains):
    A_d, B_d = model
    K_x, K_i = gains
    assert K_x.shape == (2, 6) and K_i.shape == (2, 2)
    # Built here: xi(k+1) = xi(k) + Ts (0 - C_t x(k)).
    A_aug = np.block([[A_d, np.zeros((6, 2))], [-TS * C_T, np.eye(2)]])
    B_aug = np.vstack([B_d, np.zeros((2, 2))])
    K_ref, _, _ = control.dlqr(A_aug, B_aug, _q_aug(), DEFAULT_R)
    np.testing.assert_allclose(np.hstack([K_x, K_i]), K_ref, rtol=0, atol=1e-8 * np.abs(K_ref).max())
    # python-control's own augmentation xi(k+1) = xi(k) + C x(k), with C = -Ts C_t.
    sys = control.ss(A_d, B_d, np.eye(6), 0, TS)
    K_pc, _, _ = control.dlqr(sys, _q_aug(), DEFAULT_R, integral_action=-TS * C_T)
    np.testing.assert_allclose(np.hstack([K_x, K_i]), K_pc, rtol=0, atol=1e-8 * np.abs(K_pc).max())
    # The documented sign: integrating y_r - y, K_i has the opposite sign of K_x C_t'.
    assert np.all(np.sign(K_i) == -np.sign(K_x @ C_T.T)), (K_i, K_x @ C_T.T)


def _lqi_loop(A_d, B_d, K_x, K_i, N):
    """z(k+1) = F z + G y_r + H d for z = [x; xi], u = -K_x x - K_i xi + N y_r + d."""
    F = np.block([[A_d - B_d @ K_x, -B_d @ K_i], [-TS * C_T, np.eye(2)]])
    G = np.vstack([B_d @ N, TS * np.eye(2)])
    H = np.vstack([B_d, np.zeros((2, 2))])
    return F, G, H


@pytest.mark.parametrize("feedforward", [False, True])
def test_zero_steady_error_under_a_constant_disturbance_where_pole_placement_has_one(model, gains, feedforward):
    A_d, B_d = model
    K_x, K_i = gains
    N = reference_gain(A_d, B_d, K_x, C_T) if feedforward else np.zeros((2, 2))
    F, G, H = _lqi_loop(A_d, B_d, K_x, K_i, N)
    assert np.max(np.abs(np.linalg.eigvals(F))) < 1
    for d in (np.zeros(2), DISTURBANCE):
        z_ss = np.linalg.solve(np.eye(8) - F, G @ STEP + H @ d)  # the loop's steady state
        np.testing.assert_allclose(C_T @ z_ss[:6], STEP, rtol=0, atol=1e-9)
    # The same by simulating the linear loop for 40 s (slowest mode about -1 1/s).
    z = np.zeros(8)
    for _ in range(4000):
        z = F @ z + G @ STEP + H @ DISTURBANCE
    np.testing.assert_allclose(C_T @ z[:6], STEP, rtol=0, atol=1e-9)
    # Pole placement u = -K x + N y_r + d: x_ss = (I - A_d + B_d K)^-1 B_d (N y_r + d).
    K, N_pp = design_pole_placement(A_d, B_d, TS, DEFAULT_POLES)
    x_ss = np.linalg.solve(np.eye(6) - (A_d - B_d @ K), B_d @ (N_pp @ STEP + DISTURBANCE))
    error_pp = STEP - C_T @ x_ss
    print(f"pole placement steady error under d = {DISTURBANCE} N m: {error_pp} (m, rad)")
    assert np.abs(error_pp[0]) > 1e-3


def _linear_step(A_d, B_d, K_x, K_i, N, n=1000):
    """u (n, 2) and theta (n,) of the linear LQI loop after a step to STEP, written sample by sample."""
    z, u, theta = np.zeros(8), np.empty((n, 2)), np.empty(n)
    for k in range(n):
        u[k] = -K_x @ z[:6] - K_i @ z[6:] + N @ STEP
        theta[k] = z[4]
        z = np.concatenate([A_d @ z[:6] + B_d @ u[k], z[6:] + TS * (STEP - C_T @ z[:6])])
    return u, theta


def test_feedforward_speeds_up_the_step(model, gains):
    """Step [0.3 m, 0.5 rad] of the linear loop: time to 90 % of x_r and peak torque."""
    A_d, B_d = model
    K_x, K_i = gains
    figures = {}
    for name, N in (("integral only", np.zeros((2, 2))), ("with N", reference_gain(A_d, B_d, K_x, C_T))):
        z, peak, t90 = np.zeros(8), 0.0, None
        for k in range(1000):
            u = -K_x @ z[:6] - K_i @ z[6:] + N @ STEP
            peak = max(peak, np.abs(u).max())
            z = np.concatenate([A_d @ z[:6] + B_d @ u, z[6:] + TS * (STEP - C_T @ z[:6])])
            if t90 is None and z[0] >= 0.9 * STEP[0]:
                t90 = (k + 1) * TS
        figures[name] = (t90, peak)
        print(f"LQI step {STEP}, {name}: 90 % of x_r at {t90:.2f} s, peak torque {peak:.3f} N m")
    assert 2.0 < figures["integral only"][0] < 4.0 and figures["integral only"][1] < 0.05
    assert figures["with N"][0] < 1.2 and figures["with N"][1] > 0.4


@pytest.mark.parametrize("feedforward", ["none", "lab"])
def test_the_step_check_includes_the_integrator(model, gains, feedforward):
    """plan_reference's nominal peaks for LQI are those of the loop with its integrator:
    with no feedforward the step's torque is not zero (the integrator drives it)."""
    from twabr_drake.analysis.linear_model import LinearModel
    from twabr_drake.controllers.design import Design
    from twabr_drake.controllers.reference_shaping import step_peaks

    A_d, B_d = model
    K_x, K_i = gains
    N = reference_gain(A_d, B_d, K_x, C_T) if feedforward == "lab" else np.zeros((2, 2))
    u, theta = _linear_step(A_d, B_d, K_x, K_i, N, n=6000)
    linear = LinearModel(A_d, B_d, np.eye(6)[[0, 2, 4]], C_T, TS)
    peaks = step_peaks(Design(linear, K_x, N, K_i=K_i), STEP)
    assert peaks.torque == pytest.approx(np.max(np.abs(u)), rel=1e-9)
    assert peaks.tilt == pytest.approx(np.max(np.abs(theta)), rel=1e-9)
    assert peaks.tilt_l1 == pytest.approx(TS * np.sum(np.abs(theta)), rel=1e-6)
    if feedforward == "none":
        assert np.all(u[0] == 0) and peaks.torque > 1e-3
        # without the integrator (the state-feedback check) the step would look free of torque
        assert step_peaks(Design(linear, K_x, N), STEP).torque == 0


def test_feedforward_none_is_a_design_choice(params):
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.options import LoopOptions

    lab = design(params, LoopOptions("lqi", feedforward="lab"))
    none = design(params, LoopOptions("lqi"))  # the default: no kick at a step
    np.testing.assert_allclose(lab.N, reference_gain(lab.A_d, lab.B_d, lab.K), rtol=1e-12)
    assert np.all(none.N == 0) and np.array_equal(none.K, lab.K) and np.array_equal(none.K_i, lab.K_i)
    with pytest.raises(ValueError, match="feedforward must be one of"):
        LoopOptions("lqi", feedforward="half")


def _simulate(controller, x, y_r, t):
    builder = DiagramBuilder()
    ctrl = builder.AddSystem(controller)
    state = builder.AddSystem(ConstantVectorSource(x))
    reference = builder.AddSystem(ConstantVectorSource(y_r))
    builder.Connect(state.get_output_port(), ctrl.GetInputPort("state"))
    builder.Connect(reference.get_output_port(), ctrl.GetInputPort("reference"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(t)
    context = ctrl.GetMyContextFromRoot(simulator.get_context())
    return (ctrl.GetOutputPort("torque").Eval(context),
            context.get_discrete_state(ctrl.integrator_index()).get_value().copy())


def test_drake_controller_holds_the_sampled_law(gains):
    K_x, K_i = gains
    x = np.array([0.05, -0.1, 0.2, 0.3, 0.02, -0.4])
    y_r = np.array([0.3, 0.5])
    e = y_r - np.array([x[0], x[2]])
    N = np.array([[1.0, 2.0], [3.0, -4.0]])
    # Samples at 0, Ts, 2 Ts, 3 Ts: the held u(3) uses xi(3) = 3 Ts e; xi(4) = 4 Ts e.
    u, xi = _simulate(LqiController(K_x, K_i, TS, N=N), x, y_r, 3.5 * TS)
    np.testing.assert_allclose(xi, 4 * TS * e, rtol=1e-12)
    np.testing.assert_allclose(u, -K_x @ x - K_i @ (3 * TS * e) + N @ y_r, rtol=1e-12)


def test_anti_windup_clips_and_freezes_the_integrator(gains):
    K_x, K_i = gains
    # A large x error: the command saturates and the integrator would push it further.
    x = np.zeros(6)
    y_r = np.array([5.0, 0.0])
    u_free = -K_i @ (TS * np.array([5.0, 0.0]))  # u(1) without a limit
    limit = 0.5 * np.abs(u_free).min()
    u, xi = _simulate(LqiController(K_x, K_i, TS, torque_limit=limit), x, y_r, 5.5 * TS)
    # u(0) = 0 is inside the limit (xi(1) = Ts e); from u(1) on it saturates: xi frozen.
    np.testing.assert_allclose(xi, TS * np.array([5.0, 0.0]), rtol=1e-12)
    np.testing.assert_allclose(u, np.clip(u_free, -limit, limit), rtol=1e-12)
    # Without the limit it integrates every sample: xi(6) = 6 Ts e.
    _, xi_free = _simulate(LqiController(K_x, K_i, TS), x, y_r, 5.5 * TS)
    np.testing.assert_allclose(xi_free, 6 * TS * np.array([5.0, 0.0]), rtol=1e-12)


@pytest.mark.parametrize("field, change, match", [
    ("A_d", lambda a: (a[0][:5], a[1]), "A_d must be"),
    ("B_d", lambda a: (a[0], a[1][:5]), "B_d must be"),
    ("C_t", lambda a: (a[0], a[1], np.zeros((2, 5))), "C_t must be"),
    ("Q_i", lambda a: (a[0], a[1], C_T, -np.eye(2)), "Q_i must be symmetric positive semidefinite"),
    ("Q_i", lambda a: (a[0], a[1], C_T, np.eye(3)), "Q_i must be 2x2"),
    ("R", lambda a: (a[0], a[1], C_T, DEFAULT_Q_I, np.zeros((2, 2))), "R must be symmetric positive definite"),
])
def test_bad_design_input_names_the_field(model, field, change, match):
    args = change(model)
    A_d, B_d, *rest = args
    C_t = rest[0] if rest else C_T
    Q_i = rest[1] if len(rest) > 1 else DEFAULT_Q_I
    R = rest[2] if len(rest) > 2 else DEFAULT_R
    with pytest.raises(ValueError, match=match):
        design_lqi(A_d, B_d, C_t, TS, DEFAULT_Q, R, Q_i)


def test_uncontrollable_augmented_model_is_refused(model):
    A_d, B_d = model
    # Tracking x twice: the two integrators are the same mode, not controllable.
    C_twice = np.zeros((2, 6))
    C_twice[:, 0] = 1.0
    with pytest.raises(ValueError, match="not controllable"):
        design_lqi(A_d, B_d, C_twice, TS, DEFAULT_Q, DEFAULT_R, DEFAULT_Q_I)


def test_bad_controller_input_names_the_field(gains):
    K_x, K_i = gains
    with pytest.raises(ValueError, match="K_i must be 2x2"):
        LqiController(K_x, K_i[:, :1], TS)
    with pytest.raises(ValueError, match="torque_limit must be a finite number > 0"):
        LqiController(K_x, K_i, TS, torque_limit=-1.0)
    with pytest.raises(ValueError, match="sample time Ts"):
        LqiController(K_x, K_i, 0.0)
