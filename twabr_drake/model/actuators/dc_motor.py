"""A DC motor per wheel, driven by a voltage: the NXTway-GS's actuator (Yamamoto 2011).

Per wheel, with omega_rel the wheel's speed relative to the body (the motor is mounted on
the body), n the gear ratio:

    L_m di/dt = V - R_m i - n K_b omega_rel          (L_m > 0: the current is a state)
    i = (V - n K_b omega_rel) / R_m                  (L_m = 0)
    T = clip(n K_t i, +-torque_limit) - friction omega_rel   (the torque on the wheel, N m)

The robot's ``torque_limit`` is the driver's current limit, expressed at the wheel:
|i| <= i_max = torque_limit / (n K_t). The command's own limit is the battery, |V| <= V_max
(the loop's saturation). The friction is the gearbox's and bearings', outside the clip. With
an inductance the limited current is the state: the driver holds it at +-i_max while the
voltage would drive it further (di/dt = 0 there), so it leaves the limit as soon as the
voltage lets it.

Linearized with the voltage held at rest (i = 0, inside the limit), the motor adds the damping
n^2 K_t K_b / R_m + friction and gives the input matrix B_V = B_T n K_t / R_m: the back-EMF
folded into the damping; the current limit does not enter.
"""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from twabr_drake.model.actuators.config import DC_MOTOR, ActuatorConfig
from twabr_drake.model.actuators.kinematics import relative_wheel_speeds
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES


def current_limit(params, actuator: ActuatorConfig) -> float:
    """The driver's current limit (A): the robot's ``torque_limit`` (N m at the wheel) over n K_t."""
    return params.torque_limit / (actuator.gear_ratio * actuator.K_t)


def _clip(values, limit):
    """``values`` (floats or AutoDiffXd) within +-limit; a clipped entry's derivative is 0."""
    return np.array([limit + 0.0 * v if v > limit else (-limit + 0.0 * v if v < -limit else v) for v in values])


def _check(actuator: ActuatorConfig) -> ActuatorConfig:
    if actuator.type != DC_MOTOR:
        raise ValueError(f"DcMotor needs an actuator of type {DC_MOTOR}, got {actuator.type}")
    return actuator


# float and AutoDiffXd (Linearize); no symbolic Expression: Drake's feedthrough inspection would evaluate the
# motor on NaN-filled symbolic stand-ins (numpy warnings) and the conservative answer (feedthrough) is right
@TemplateSystem.define("DcMotor_", T_list=[float, AutoDiffXd])
def DcMotor_(T):
    class Impl(LeafSystem_[T]):
        """Two DC motors (right, left) between the voltage command and the plant's torque input.

        Inputs ``command`` = [V_r, V_l] (V) and ``state`` (the plant's lab state, for the
        back-EMF); outputs ``torque`` = [T_r, T_l] (N m, at the wheels) and ``current``
        [i_r, i_l] (A, within the current limit +-torque_limit / (n K_t)). With ``L_m > 0``
        the currents are its continuous state (``quasi_static=True`` drops them: i follows V
        at once, as in the design model).

        Parameters
        ----------
        params : RobotParams (r, b: the wheel kinematics; torque_limit: the current limit at the wheel, N m)
        actuator : ActuatorConfig of type ``dc_motor``
        quasi_static : bool, default False
        """

        def _construct(self, params=None, actuator=None, quasi_static=False, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.params, self.actuator, self.quasi_static = params, _check(actuator), quasi_static
            a = self.actuator
            self._n, self._Kt, self._Kb, self._R, self._f = a.gear_ratio, a.K_t, a.K_b, a.R_m, a.friction
            self._i_max = current_limit(params, a)  # A
            self._inductive = a.L_m > 0 and not quasi_static
            self._command = self.DeclareVectorInputPort("command", NUM_INPUTS)
            self._state = self.DeclareVectorInputPort("state", NUM_STATES)
            if self._inductive:
                self.DeclareContinuousState(NUM_INPUTS)
                self.DeclareVectorOutputPort("torque", NUM_INPUTS, self.CalcTorque,
                                             prerequisites_of_calc={self.xc_ticket(),
                                                                    self._state.ticket()})
            else:
                self.DeclareVectorOutputPort("torque", NUM_INPUTS, self.CalcTorque)
            self.DeclareVectorOutputPort("current", NUM_INPUTS, self.CalcCurrent)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.actuator, other.quasi_static, converter=converter)

        def _omega(self, context):
            return np.array(relative_wheel_speeds(self._state.Eval(context), self.params))

        def _current(self, context):
            if self._inductive:
                i = context.get_continuous_state_vector().CopyToVector()
            else:
                i = (self._command.Eval(context) - self._n * self._Kb * self._omega(context)) / self._R
            return _clip(i, self._i_max)

        def CalcCurrent(self, context, output):
            output.SetFromVector(self._current(context))

        def CalcTorque(self, context, output):
            output.SetFromVector(self._n * self._Kt * self._current(context) - self._f * self._omega(context))

        def DoCalcTimeDerivatives(self, context, derivatives):
            if not self._inductive:
                return
            i = context.get_continuous_state_vector().CopyToVector()
            V = self._command.Eval(context)
            di = (V - self._R * i - self._n * self._Kb * self._omega(context)) / self.actuator.L_m
            # at the current limit the driver holds the current while the voltage pushes it outward
            di = np.array([0.0 * d if (c >= self._i_max and d > 0) or (c <= -self._i_max and d < 0) else d
                           for c, d in zip(i, di)])
            derivatives.get_mutable_vector().SetFromVector(di)

    return Impl


DcMotor = DcMotor_[None]
