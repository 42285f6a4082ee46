"""The actuator's wheel torque, linearized at rest: T = T_x x + T_u u for the command u.

For the ideal torque source T_x = 0, T_u = I. For a DC motor (quasi-static current)
T = (n K_t / R_m) V - (n^2 K_t K_b / R_m + friction) omega_rel, with omega_rel = G x
(:func:`~twabr_drake.model.actuators.kinematics.relative_speed_jacobian`). For a stepper
(the ideal servo of the acceleration-input model) the inverse dynamics'
:func:`~twabr_drake.model.actuators.inverse_dynamics.required_torque`, by central differences
about upright rest (it is affine in u; in x the step is small against its curvature).
"""

from __future__ import annotations

import numpy as np

from twabr_drake.model.actuators.config import DC_MOTOR, STEPPER
from twabr_drake.model.actuators.inverse_dynamics import required_torque
from twabr_drake.model.actuators.kinematics import relative_speed_jacobian
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES

FINITE_DIFFERENCE_STEP = 1e-6


def torque_map(params, actuator, rotor: str = "lab"):
    """(T_x (2, 6), T_u (2, 2)), or None for the ideal torque source (``actuator`` None or type torque)."""
    if actuator is None or actuator.is_ideal_torque:
        return None
    if actuator.type == DC_MOTOR:
        gain = actuator.gear_ratio * actuator.K_t / actuator.R_m
        return -actuator.back_emf_damping() * relative_speed_jacobian(params), gain * np.eye(NUM_INPUTS)
    if actuator.type == STEPPER:
        h = FINITE_DIFFERENCE_STEP

        def torque(x, u):
            return np.array(required_torque(x.tolist(), u.tolist(), params, rotor, "math"))

        x0, u0 = np.zeros(NUM_STATES), np.zeros(NUM_INPUTS)
        T_x = np.column_stack([(torque(x0 + h * e, u0) - torque(x0 - h * e, u0)) / (2 * h) for e in np.eye(NUM_STATES)])
        T_u = np.column_stack([(torque(x0, u0 + h * e) - torque(x0, u0 - h * e)) / (2 * h) for e in np.eye(NUM_INPUTS)])
        return T_x, T_u
    raise ValueError(f"no torque map for actuator type {actuator.type!r}")
