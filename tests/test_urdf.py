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
