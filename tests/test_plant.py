"""The nonlinear plant: open-loop fall against the linear model, kinematics, ports."""

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from twabr_drake.analysis.linearize import linearize
from twabr_drake.model.plant import THETA, TwabrPlant, set_initial_state


def simulate_open_loop(params, x0, torque, t_final, dt=0.005):
    builder = DiagramBuilder()
    plant = builder.AddSystem(TwabrPlant(params))
    src = builder.AddSystem(ConstantVectorSource(torque))
    builder.Connect(src.get_output_port(), plant.get_input_port(0))
    log = builder.AddSystem(VectorLogSink(6, publish_period=dt))
    pose = builder.AddSystem(VectorLogSink(6, publish_period=dt))
    builder.Connect(plant.GetOutputPort("state"), log.get_input_port())
    builder.Connect(plant.GetOutputPort("pose"), pose.get_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    set_initial_state(plant, sim.get_mutable_context(), x0)
    sim.get_mutable_integrator().set_target_accuracy(1e-8)
    sim.AdvanceTo(t_final)
    ctx = sim.get_context()
    return log.FindLog(ctx), pose.FindLog(ctx)


def test_small_tilt_falls_like_the_linear_model(params):
    x0 = np.zeros(6)
    x0[THETA] = 0.005
    log, _ = simulate_open_loop(params, x0, [0.0, 0.0], 1.2)
    t, X = log.sample_times(), log.data()
    A, _ = linearize(params)
    X_lin = np.array([scipy.linalg.expm(A * tk) @ x0 for tk in t]).T
    small = np.abs(X_lin[THETA]) < 0.05
    assert small.sum() > 50
    # while the angle is small the two agree to a few percent of the angle
    err = np.abs(X[THETA, small] - X_lin[THETA, small])
    assert np.all(err <= 0.02 * np.abs(X_lin[THETA, small]) + 1e-6)
    # ... and the nonlinear robot falls over
    assert np.max(np.abs(X[THETA])) > np.pi / 2


def test_downward_rest_is_an_equilibrium(params):
    x0 = np.zeros(6)
    x0[THETA] = np.pi
    log, _ = simulate_open_loop(params, x0, [0.0, 0.0], 1.0)
    np.testing.assert_allclose(log.data()[:, -1], x0, atol=1e-9)


def test_pose_follows_the_rolling_kinematics(params):
    """Equal and opposite torques from rest spin the robot on the spot."""
    x0 = np.zeros(6)
    x0[THETA] = np.pi  # hanging, so it does not fall
    log, pose = simulate_open_loop(params, x0, [0.01, -0.01], 1.0)
    s, P = log.data()[:, -1], pose.data()[:, -1]
    assert abs(s[2]) > 1.0  # it turned
    assert abs(s[0]) < 1e-9 and np.hypot(P[0], P[1]) < 1e-9
    np.testing.assert_allclose(P[4], (s[0] + params.b * s[2]) / params.r, rtol=1e-12)
    np.testing.assert_allclose(P[5], (s[0] - params.b * s[2]) / params.r, rtol=1e-12)
    # forward torques: the floor path follows the heading
    x0[2] = np.pi / 4
    log, pose = simulate_open_loop(params, x0, [0.01, 0.01], 1.0)
    x = log.data()[0, -1]
    assert abs(x) > 0.05
    np.testing.assert_allclose(pose.data()[:2, -1], [x * np.cos(np.pi / 4), x * np.sin(np.pi / 4)], rtol=1e-6)


def test_bad_rotor(params):
    with pytest.raises(ValueError, match="rotor must be one of"):
        TwabrPlant(params, rotor="belt")
