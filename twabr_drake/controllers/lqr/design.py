"""Discrete LQR state feedback, by Drake's ``DiscreteTimeLinearQuadraticRegulator``."""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np

from twabr_drake.analysis.linearize import require_controllable, require_detectable, require_stabilizing
from twabr_drake.model.plant import STATE_NAMES

# Default weights by Bryson's rule, 1 / (acceptable excursion)^2: x 0.1 m, v 0.5 m/s,
# alpha 0.1 rad, alpha_dot 1 rad/s, theta 0.05 rad, theta_dot 1 rad/s; u 0.4 N m.
DEFAULT_Q = np.diag(1 / np.array([0.1, 0.5, 0.1, 1.0, 0.05, 1.0]) ** 2)
DEFAULT_R = np.diag(1 / np.array([0.4, 0.4]) ** 2)


def check_weights(Q, R, n, m):
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    R = np.atleast_2d(np.asarray(R, dtype=float))
    if Q.shape != (n, n) or R.shape != (m, m):
        raise InputError(f"LQR weights: Q must be {n}x{n} and R {m}x{m}, got {Q.shape} and {R.shape}")
    if not np.allclose(Q, Q.T) or np.min(np.linalg.eigvalsh(Q)) < -1e-12:
        raise InputError("LQR weights: Q must be symmetric positive semidefinite")
    if not np.allclose(R, R.T) or np.min(np.linalg.eigvalsh(R)) <= 0:
        raise InputError("LQR weights: R must be symmetric positive definite")
    return Q, R


def design_lqr(A_d, B_d, Q=DEFAULT_Q, R=DEFAULT_R):
    """K minimizing sum x'Qx + u'Ru for x(k+1) = A_d x + B_d u; returns (K, S).

    S is the solution of the discrete algebraic Riccati equation (the cost-to-go
    x' S x), used as the MPC's terminal cost.
    """
    from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator  # start-up: loads MultibodyPlant

    A_d = np.asarray(A_d, dtype=float)
    B_d = np.asarray(B_d, dtype=float)
    Q, R = check_weights(Q, R, A_d.shape[0], B_d.shape[1])
    require_controllable(A_d, B_d, "LQR")
    require_detectable(A_d, Q, "LQR", STATE_NAMES if A_d.shape[0] == len(STATE_NAMES) else None)
    K, S = DiscreteTimeLinearQuadraticRegulator(A_d, B_d, Q, R)
    require_stabilizing(A_d, B_d, K, "LQR")
    return np.asarray(K), np.asarray(S)
