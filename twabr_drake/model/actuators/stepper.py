"""A stepper motor per wheel behind a step/direction driver (A4988): the BalanceBug's actuator.

The controller commands the wheel's angular acceleration relative to the body, u (rad/s^2).
The step generator integrates it to a step rate w (rad/s; d w/dt = u, held within
+-``max_step_rate`` microsteps/s) and issues steps at that rate, so the commanded rotor
position relative to the body advances at w. The rotor follows that position as a stiff
servo: with the following error e = (commanded - actual relative angle) the motor gives

    T = clip(T_po(|omega_rel|) sin(N e) + D (w - omega_rel), -T_po, +T_po)

with N = steps_per_rev / 4 rotor teeth (one electrical cycle is 4 full steps),
T_po the pull-out torque at the wheel's speed and D the driver's ``servo_damping``. While
the load needs less than T_po the error stays within a quarter cycle (one full step) and
the rotor keeps step; a load beyond it pulls the error past the unstable half cycle and the
rotor slips to the next equilibrium, one electrical cycle (4 full steps) behind: those are
the lost steps, ``4 round(N e / 2 pi)`` per wheel.

``quantize=True`` rounds the commanded position to the microstep grid
(2 pi / (steps_per_rev microsteps) rad) in the torque; off by default: the error of at most
one microstep (2 mrad at 1/16) is a torque ripple that would switch at every microstep and
make the integrator crawl, and the encoder resolution (``sensors.counts_per_rev``) already
gives the controller the microstep grid.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from twabr_drake.model.actuators.config import STEPPER, TEETH_PER_FULL_STEPS, ActuatorConfig
from twabr_drake.model.actuators.kinematics import relative_wheel_angles, relative_wheel_speeds
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES

# Continuous state: the following errors [e_r, e_l] (rad), then the step rates [w_r, w_l] (rad/s).
ERRORS, RATES = slice(0, NUM_INPUTS), slice(NUM_INPUTS, 2 * NUM_INPUTS)


class Stepper(LeafSystem):
    """Two steppers (right, left) between the acceleration command and the plant's torque input.

    Inputs ``command`` = [u_r, u_l] (rad/s^2, relative to the body) and ``state`` (the
    plant's lab state). Outputs ``torque`` [T_r, T_l] (N m, at the wheels), ``lost_steps``
    [r, l] (full steps the rotor has fallen behind (+) or run ahead of (-) the driver) and
    ``step_rate`` [r, l] (microsteps/s). The zero state is the rotor in step with the driver,
    the wheels at rest relative to the body: start the plant at rest.

    Parameters
    ----------
    params : RobotParams (r, b: the wheel kinematics)
    actuator : ActuatorConfig of type ``stepper``
    quantize : round the commanded position to the microstep grid (see the module docstring)
    """

    def __init__(self, params, actuator: ActuatorConfig, quantize: bool = False):
        super().__init__()
        if actuator.type != STEPPER:
            raise ValueError(f"Stepper needs an actuator of type {STEPPER}, got {actuator.type}")
        self.params, self.actuator, self.quantize = params, actuator, quantize
        self._teeth = actuator.rotor_teeth
        self._step = actuator.microstep_angle
        self._max_rate = actuator.max_step_rate * actuator.microstep_angle  # rad/s
        curve = np.asarray(actuator.pullout_torque, dtype=float)
        self._speeds, self._torques = curve[:, 0], curve[:, 1]
        self._command = self.DeclareVectorInputPort("command", NUM_INPUTS)
        self._state = self.DeclareVectorInputPort("state", NUM_STATES)
        self.DeclareContinuousState(2 * NUM_INPUTS)
        deps = {self.xc_ticket(), self._state.ticket()}
        self.DeclareVectorOutputPort("torque", NUM_INPUTS, self.CalcTorque, prerequisites_of_calc=deps)
        self.DeclareVectorOutputPort("lost_steps", NUM_INPUTS, self.CalcLostSteps,
                                     prerequisites_of_calc={self.xc_ticket()})
        self.DeclareVectorOutputPort("step_rate", NUM_INPUTS, self.CalcStepRate,
                                     prerequisites_of_calc={self.xc_ticket()})

    def _error(self, context, x):
        e = x[ERRORS]
        if not self.quantize:
            return e
        phi = np.array(relative_wheel_angles(self._state.Eval(context), self.params))
        return np.round((phi + e) / self._step) * self._step - phi

    def CalcTorque(self, context, output):
        x = context.get_continuous_state_vector().CopyToVector()
        omega = np.array(relative_wheel_speeds(self._state.Eval(context), self.params))
        limit = np.interp(np.abs(omega), self._speeds, self._torques)
        torque = limit * np.sin(self._teeth * self._error(context, x)) + \
            self.actuator.servo_damping * (x[RATES] - omega)
        output.SetFromVector(np.clip(torque, -limit, limit))

    def CalcLostSteps(self, context, output):
        e = context.get_continuous_state_vector().CopyToVector()[ERRORS]
        output.SetFromVector(TEETH_PER_FULL_STEPS * np.round(self._teeth * e / (2 * math.pi)))

    def CalcStepRate(self, context, output):
        w = context.get_continuous_state_vector().CopyToVector()[RATES]
        output.SetFromVector(w / self._step)

    def DoCalcTimeDerivatives(self, context, derivatives):
        x = context.get_continuous_state_vector().CopyToVector()
        u = self._command.Eval(context)
        omega = np.array(relative_wheel_speeds(self._state.Eval(context), self.params))
        w = x[RATES]
        # the step generator's rate stays within +-max_step_rate
        u = np.where((w >= self._max_rate) & (u > 0) | (w <= -self._max_rate) & (u < 0), 0.0, u)
        derivatives.get_mutable_vector().SetFromVector(np.concatenate([w - omega, u]))


def lost_steps(values) -> int:
    """Total full steps lost over both wheels from a ``lost_steps`` sample or log (2,) / (2, k): the
    largest |count| each wheel reached, summed."""
    values = np.asarray(values, dtype=float).reshape(NUM_INPUTS, -1)
    return int(np.sum(np.max(np.abs(values), axis=1)))


