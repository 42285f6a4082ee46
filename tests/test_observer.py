"""Q4: the Luenberger observer (lab sign corrected) and the steady-state Kalman filter."""

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LinearSystem, MatrixGain, VectorLogSink

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize, output_matrix
from twabr_drake.controllers.pole import DEFAULT_OBSERVER_POLES, design_pole_placement
from twabr_drake.controllers.state_feedback import PolePlacementController
from twabr_drake.estimation.observer import PredictionObserver, design_observer, kalman_gain


@pytest.fixture(scope="module")
def model(params):
    A, B = linearize(params)
    A_d, B_d = discretize(A, B, params.sample_time)
    return A, B, A_d, B_d, params.sample_time


def test_observer_poles(model):
    _, _, A_d, _, Ts = model
    C_d = output_matrix()
    L = design_observer(A_d, C_d, DEFAULT_OBSERVER_POLES, Ts)
    assert L.shape == (6, 3)
    z = np.sort_complex(np.linalg.eigvals(A_d - L @ C_d))
    np.testing.assert_allclose(z, np.sort_complex(np.exp(np.array(DEFAULT_OBSERVER_POLES) * Ts)), atol=1e-8)
    # the lab's printed "A_d + L C_d" is unstable with this L
    assert np.max(np.abs(np.linalg.eigvals(A_d + L @ C_d))) > 1


def test_observer_refuses_unobservable_output(model):
    _, _, A_d, _, Ts = model
    with pytest.raises(ValueError, match="not observable"):
        design_observer(A_d, output_matrix([4]), DEFAULT_OBSERVER_POLES, Ts)


def test_observer_system_error_follows_A_d_minus_L_C_d(model):
    """On the linear continuous plant sampled with ZOH, e(k) = (A_d - L C_d)^k e(0) exactly."""
    A, B, A_d, B_d, Ts = model
    C_d = output_matrix()
    L = design_observer(A_d, C_d, DEFAULT_OBSERVER_POLES, Ts)
    K, N = design_pole_placement(A_d, B_d, Ts)
    builder = DiagramBuilder()
    plant = builder.AddSystem(LinearSystem(A, B, np.eye(6), np.zeros((6, 2))))
    sensors = builder.AddSystem(MatrixGain(C_d))
    observer = builder.AddSystem(PredictionObserver(A_d, B_d, L, Ts))
    controller = builder.AddSystem(PolePlacementController(K, N, Ts))
    ref = builder.AddSystem(ConstantVectorSource([0.3, 0.2]))
    builder.Connect(plant.get_output_port(), sensors.get_input_port())
    builder.Connect(sensors.get_output_port(), observer.GetInputPort("measurement"))
    builder.Connect(controller.GetOutputPort("torque"), plant.get_input_port())
    builder.Connect(controller.GetOutputPort("torque"), observer.GetInputPort("torque"))
    builder.Connect(observer.GetOutputPort("estimate"), controller.GetInputPort("state"))
    builder.Connect(ref.get_output_port(), controller.GetInputPort("reference"))
    logs = [builder.AddSystem(VectorLogSink(6, publish_period=Ts)) for _ in range(2)]
    builder.Connect(plant.get_output_port(), logs[0].get_input_port())
    builder.Connect(observer.GetOutputPort("estimate"), logs[1].get_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    e0 = np.array([0.01, 0.0, -0.02, 0.0, 0.05, 0.1])
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(e0)  # the estimate starts at zero
    sim.get_mutable_integrator().set_target_accuracy(1e-12)
    sim.AdvanceTo(0.5)
    x, xi = (log.FindLog(ctx).data() for log in logs)
    F = A_d - L @ C_d
    for k in range(x.shape[1]):
        np.testing.assert_allclose(x[:, k] - xi[:, k], np.linalg.matrix_power(F, k) @ e0, atol=1e-7)


def test_kalman_gain_matches_riccati(model):
    _, _, A_d, _, _ = model
    C_d = output_matrix()
    W = np.diag([1e-8, 1e-4, 1e-8, 1e-4, 1e-8, 1e-3])
    V = np.diag([1e-8, 1e-6, 4e-6])
    L = kalman_gain(A_d, C_d, W, V)
    P = scipy.linalg.solve_discrete_are(A_d.T, C_d.T, W, V)
    L_ref = A_d @ P @ C_d.T @ np.linalg.inv(C_d @ P @ C_d.T + V)
    np.testing.assert_allclose(L, L_ref, rtol=1e-6, atol=1e-10)
    assert np.max(np.abs(np.linalg.eigvals(A_d - L @ C_d))) < 1


def test_kalman_bad_covariances(model):
    _, _, A_d, _, _ = model
    C_d = output_matrix()
    with pytest.raises(ValueError, match="positive definite"):
        kalman_gain(A_d, C_d, np.eye(6), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="positive semidefinite"):
        kalman_gain(A_d, C_d, -np.eye(6), np.eye(3))
