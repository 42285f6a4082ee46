"""The robot on a stand: wheels off the ground, body held still (``robot-emulator --on-stand``).

A bring-up stand holds the body at a fixed lean ``theta_stand`` with the wheels in the
air, so the motors only spin their wheels. Each wheel is then a free inertia about the
axle, the wheel's own and the rotor's reflected through the gear,

    J = Jwa + gamma^2 Jra,        J omega_i' = T_i - c_i omega_i     (i = r, l)

with the robot file's viscous friction ``c_r``, ``c_l`` (the body does not turn, so the
speed relative to the body is the wheel's own). Neglected: the wheel's mass (its centre
does not move) and any Coulomb friction beyond the actuator's own (an emulator
``--deadband``, or H2's friction in front of this plant).

The state keeps the plant's lab layout [x, v, alpha, alpha_dot, theta, theta_dot] so the
emulator's encoders (``wheel_angles(x, alpha)``) read the wheels as on the ground: x and
alpha are the odometry of the wheel angles, theta is ``theta_stand`` and theta_dot 0.
The body does not move: the IMU of a robot on the stand reads gravity only (the emulator's
sensor model knows it from ``EmulatorSettings.on_stand``).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, NUM_INPUTS, NUM_STATES, THETA, THETA_DOT, V, X

RIGHT, LEFT = 0, 1


class StandPlant(LeafSystem):
    """Wheels spinning freely, body fixed at ``theta_stand`` rad (see the module docstring).

    Input ``torque`` [T_r, T_l] (N m, on the wheels); output ``state`` (the lab's six
    states, continuous)."""

    def __init__(self, params: RobotParams, theta_stand: float = 0.0):
        super().__init__()
        self.params = params
        self.theta_stand = float(theta_stand)
        self.inertia = params.Jwa + params.gamma ** 2 * params.Jra  # kg m^2 per wheel, about the axle
        self.friction = np.array([params.c_r, params.c_l])  # N m s/rad
        self._torque = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        x0 = np.zeros(NUM_STATES)
        x0[THETA] = self.theta_stand
        self.DeclareContinuousState(BasicVector(x0))
        self.DeclareVectorOutputPort("state", NUM_STATES, self.CalcState, prerequisites_of_calc={self.xc_ticket()})

    def wheel_speeds(self, s) -> np.ndarray:
        """[omega_r, omega_l] (rad/s) from v and alpha_dot."""
        p = self.params
        return np.array([(s[V] + p.b * s[ALPHA_DOT]) / p.r, (s[V] - p.b * s[ALPHA_DOT]) / p.r])

    def DoCalcTimeDerivatives(self, context, derivatives):
        s = context.get_continuous_state_vector().CopyToVector()
        p = self.params
        omega = self.wheel_speeds(s)
        omega_dot = (np.asarray(self._torque.Eval(context)) - self.friction * omega) / self.inertia
        ds = np.zeros(NUM_STATES)
        ds[X], ds[ALPHA] = s[V], s[ALPHA_DOT]
        ds[V] = p.r * (omega_dot[RIGHT] + omega_dot[LEFT]) / 2
        ds[ALPHA_DOT] = p.r * (omega_dot[RIGHT] - omega_dot[LEFT]) / (2 * p.b)
        ds[THETA] = ds[THETA_DOT] = 0.0  # held by the stand
        derivatives.get_mutable_vector().SetFromVector(ds)

    def CalcState(self, context, output):
        output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

    def set_initial_state(self, context, state):
        """The lab's six states; theta is the stand's, whatever ``state`` says, and the body is still."""
        s = np.array(state, dtype=float)
        s[THETA], s[THETA_DOT] = self.theta_stand, 0.0
        try:  # this plant's own context (inside a diagram), or a root one
            self.ValidateContext(context)
            mine = context
        except RuntimeError:
            mine = self.GetMyMutableContextFromRoot(context)
        mine.SetContinuousState(s)
