"""The ground's longitudinal force on each wheel, linear in the lab's state and torque.

The lab's model rolls without slip: it never asks whether the floor can push
the wheel as hard as the motor does. A wheel of axial inertia J_wa, its rotor
J_ra gamma^2 (the rotor convention decides on which angle that acts), spun by
the motor torque T against the viscous friction c and the floor's force F at
radius r (F forward on the wheel), turns by

    J_wa beta_ddot + J_ra gamma^2 (beta_ddot - k theta_ddot) = T - c (beta_dot - theta_dot) - r F

(k = 0 for the ``lab`` convention, rotor inertia on the absolute wheel angle;
k = 1 for ``relative``). With beta_r = (x + b alpha) / r, beta_l = (x - b alpha) / r
and the accelerations of the linear model x_dot = A x + B u, F is linear:
F = F_x x + F_u u. Coulomb friction holds the tyre only while
|F| <= mu N; on level ground at rest each tyre carries N = (M + 2 m) g / 2.

On the BalanceBug T_max / r = 11.9 N where mu N = 6.4 N at mu = 1: a wheel at
the torque limit spins. :func:`traction_bound` gives the MPC a bound of
``TRACTION_USABLE_FRACTION`` mu N on |F|: the rest is left for what the linear
bound does not see (the turn's lateral force and load transfer, the vertical
acceleration of the body, the force's change within a sample).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.errors import InputError
from twabr_drake.model.conventions import check_rotor
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import ALPHA_DOT, NUM_INPUTS, NUM_STATES, THETA_DOT, V

# The Coulomb coefficient the contact plant uses by default (model/urdf.py's FRICTION).
DEFAULT_FRICTION = 1.0
# Of mu N, the part the MPC may ask of a tyre along its rolling direction. On the
# contact plant (mu = 1), the BalanceBug's 1 m / pi/2 step from 0 or 0.1 rad ends
# with at most 0.012 rad between odometric and true heading at 0.4 (0.005 rad of
# it the tyres' deflection), 0.09 rad at 0.5; at 0.7 a wheel spins and the robot
# falls. The settling time hardly moves (3.0-3.1 s from 0.3 to 0.5).
TRACTION_USABLE_FRACTION = 0.4
WHEELS = ("right", "left")


@dataclasses.dataclass(frozen=True)
class TractionModel:
    """F = F_x x + F_u u: the floor's forward force on [right, left] wheel, N.

    F_x : (2, 6), N per state unit; F_u : (2, 2), N per N m;
    normal_load : each tyre's load at rest, N.
    """

    F_x: np.ndarray
    F_u: np.ndarray
    normal_load: float


def traction_model(params: RobotParams, A, B, rotor: str = "lab", torque_map=None) -> TractionModel:
    """The linear map from (x, u) to the wheels' ground forces (see the module docstring).

    Parameters
    ----------
    params : RobotParams.
    A, B : the continuous linear model (``analysis.linearize.linearize``) of the same rotor convention.
    rotor : "lab" or "relative".
    torque_map : (T_x (2, 6), T_u (2, 2)), optional: the wheel torque T = T_x x + T_u u when the
        input u is an actuator's command (``model.actuators.linear.torque_map``); None: u is the torque.
    """
    check_rotor(rotor)
    T_x, T_u = (np.zeros((NUM_INPUTS, NUM_STATES)), np.eye(NUM_INPUTS)) if torque_map is None else torque_map
    A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
    p = params
    J_rotor = p.Jra * p.gamma**2
    k = 0.0 if rotor == "lab" else 1.0
    F_x = np.zeros((NUM_INPUTS, NUM_STATES))
    F_u = np.zeros((NUM_INPUTS, NUM_INPUTS))
    for i, (sign, c) in enumerate(((1.0, p.c_r), (-1.0, p.c_l))):
        # beta_dot - theta_dot and beta_ddot as rows over x (and u)
        rate = np.zeros(NUM_STATES)
        rate[V], rate[ALPHA_DOT], rate[THETA_DOT] = 1 / p.r, sign * p.b / p.r, -1.0
        accel_x = (A[V] + sign * p.b * A[ALPHA_DOT]) / p.r
        accel_u = (B[V] + sign * p.b * B[ALPHA_DOT]) / p.r
        F_x[i] = (T_x[i] - c * rate - (p.Jwa + J_rotor) * accel_x + k * J_rotor * A[THETA_DOT]) / p.r
        F_u[i] = (T_u[i] - (p.Jwa + J_rotor) * accel_u + k * J_rotor * B[THETA_DOT]) / p.r
    return TractionModel(F_x, F_u, (p.M + 2 * p.m) * p.g / 2)


@dataclasses.dataclass(frozen=True)
class TractionBound:
    """The MPC's soft bound |F_x x + F_u u| <= F_max (N) on [right, left] wheel."""

    F_x: np.ndarray
    F_u: np.ndarray
    F_max: float


def traction_bound(params: RobotParams, A, B, rotor: str = "lab", friction: float = DEFAULT_FRICTION,
                   fraction: float = TRACTION_USABLE_FRACTION, torque_map=None) -> TractionBound:
    """The bound on each wheel's ground force: F_max = fraction * friction * N
    (``torque_map``: see :func:`traction_model`)."""
    for name, value, hi in (("friction", friction, 10.0), ("fraction", fraction, 1.0)):
        if not np.isfinite(value) or not 0 < value <= hi:
            raise InputError(f"{name} must be in (0, {hi:g}], got {value!r}")
    model = traction_model(params, A, B, rotor, torque_map)
    return TractionBound(model.F_x, model.F_u, fraction * friction * model.normal_load)
