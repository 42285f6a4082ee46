"""The wheel speeds relative to the body, which a motor mounted on the body sees.

omega_rel = beta_dot - theta_dot per wheel (rad/s), with the wheel rates of the no-slip
kinematics beta_dot_r,l = (v +- b alpha_dot) / r: the speed the motor's back-EMF, its
friction and a stepper's step position follow. Works on floats, arrays and AutoDiffXd.
"""

from __future__ import annotations

import numpy as np

from twabr_drake.model.plant import ALPHA, ALPHA_DOT, THETA, THETA_DOT, V, X


def relative_wheel_speeds(state, params):
    """(omega_r, omega_l), rad/s: the wheels' speeds relative to the body, from the lab state."""
    v, alpha_dot, theta_dot = state[V], state[ALPHA_DOT], state[THETA_DOT]
    return ((v + params.b * alpha_dot) / params.r - theta_dot, (v - params.b * alpha_dot) / params.r - theta_dot)


def relative_wheel_angles(state, params):
    """(phi_r, phi_l), rad: the wheels' angles relative to the body, beta - theta (zero at x = alpha = theta = 0)."""
    x, alpha, theta = state[X], state[ALPHA], state[THETA]
    return ((x + params.b * alpha) / params.r - theta, (x - params.b * alpha) / params.r - theta)


def relative_speed_jacobian(params) -> np.ndarray:
    """(2, 6): d omega_rel / d state, the rows [r, l] of the linear map above."""
    G = np.zeros((2, 6))
    G[:, V] = 1 / params.r
    G[0, ALPHA_DOT], G[1, ALPHA_DOT] = params.b / params.r, -params.b / params.r
    G[:, THETA_DOT] = -1.0
    return G
