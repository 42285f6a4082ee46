"""Drake's MultibodyPlant of the URDF as an independent check of the pitch-plane model."""

import numpy as np
import pytest
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from conftest import REPO
from twabr_drake.analysis.linearize import linearize
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import THETA, THETA_DOT, V
from twabr_drake.model.urdf import planar_urdf


def multibody_pitch_model(params):
    """Linear pitch-plane model from MultibodyPlant's mass matrix and gravity,
    with the rolling constraint applied the lab's way (S' M S)."""
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(planar_urdf(params), "urdf")
    plant.Finalize()
    index = {plant.get_joint(j).name(): plant.get_joint(j).position_start() for j in plant.GetJointIndices()}
    n = plant.num_positions()
    # q_dot = S [v, theta_dot]: x_dot = v, beta_dot = v / r for both wheels
    S = np.zeros((n, 2))
    S[index["x"], 0] = 1
    S[index["beta_r"], 0] = S[index["beta_l"], 0] = 1 / params.r
    S[index["theta"], 1] = 1
    # motor torque: +T on its wheel, -T on the body
    E = np.zeros((n, 2))
    E[index["beta_r"], 0] = E[index["beta_l"], 1] = 1
    E[index["theta"], :] = -1
    context = plant.CreateDefaultContext()
    M = plant.CalcMassMatrix(context)
    delta = 1e-6
    tau_g = []
    for sign in (1, -1):
        q = np.zeros(n)
        q[index["theta"]] = sign * delta
        plant.SetPositions(context, q)
        tau_g.append(plant.CalcGravityGeneralizedForces(context))
    dtau_dtheta = (tau_g[0] - tau_g[1]) / (2 * delta)
    M_hat = S.T @ M @ S
    stiffness = np.linalg.solve(M_hat, S.T @ dtau_dtheta)  # d nu_dot / d theta
    B = np.linalg.solve(M_hat, S.T @ E)
    return stiffness, B


@pytest.mark.parametrize("robot", ["balancebug", "nxtway_gs"])
def test_pitch_plane_matches_the_derivation(robot):
    params = load_params(robot).replace(c_r=0.0, c_l=0.0)  # the URDF has no friction
    A, B = linearize(params, "upright", rotor="lab")
    stiffness, B_mb = multibody_pitch_model(params)
    np.testing.assert_allclose(A[[V, THETA_DOT], THETA], stiffness, rtol=1e-6)
    np.testing.assert_allclose(B[[V, THETA_DOT]], B_mb, rtol=1e-9)


def test_packaged_urdf_is_the_generated_one():
    assert (REPO / "models" / "balancebug_planar.urdf").read_text() == planar_urdf(load_params())


def test_robot_urdf_is_the_robot_file():
    """The 3-D model: masses, centre of mass, motor friction and actuators as in
    the parameter file; the body's box is the one balancebug.yaml's inertias
    come from (0.06 m deep, 0.17 m wide, 0.25 m tall)."""
    from twabr_drake.model.urdf import ACTUATORS, WHEEL_JOINTS, body_box, robot_urdf

    p = load_params()
    np.testing.assert_allclose(body_box(p), (0.06, 0.17, 0.25), atol=0.004)
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(robot_urdf(p), "urdf")
    plant.Finalize()
    context = plant.CreateDefaultContext()
    assert plant.CalcTotalMass(context) == pytest.approx(p.M + 2 * p.m)
    # all joints at zero: axle on the floor's plane, the body's centre of mass l above it
    np.testing.assert_allclose(plant.CalcCenterOfMassPositionInWorld(context), [0, 0, p.M * p.l / (p.M + 2 * p.m)],
                               atol=1e-12)
    assert [plant.get_joint_actuator(i).name() for i in plant.GetJointActuatorIndices()] == list(ACTUATORS)
    for joint, c in zip(WHEEL_JOINTS, (p.c_r, p.c_l)):
        assert plant.GetJointByName(joint).default_damping() == c


def test_robot_urdf_rejects_bad_contact_values():
    from twabr_drake.model.urdf import robot_urdf

    with pytest.raises(ValueError, match="friction must be > 0"):
        robot_urdf(load_params(), friction=0.0)
    with pytest.raises(ValueError, match="static_deflection must be in"):
        robot_urdf(load_params(), static_deflection=0.05)
