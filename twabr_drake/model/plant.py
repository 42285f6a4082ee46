"""The nonlinear TWABR as a Drake ``LeafSystem`` (float, AutoDiffXd, Expression).

Continuous state ``[x, v, alpha, alpha_dot, theta, theta_dot, X, Y]``: the lab's
six states, then the position on the floor, integrated from v and alpha. The
wheel angles need no state: with no slip they follow from x and alpha.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import math

import numpy as np
from pydrake.common.containers import namedview
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from twabr_drake.model.conventions import DYNAMIC_PARAMS, ROTOR_CONVENTIONS
from twabr_drake.model.dynamics import numeric_dynamics
from twabr_drake.model.params import RobotParams, load_params

# The lab's state x = [x, v, alpha, alpha_dot, theta, theta_dot], named once here:
# the index constants, the namedview and every label, log column and JSON key come from it.
STATE_NAMES = ("x", "v", "alpha", "alpha_dot", "theta", "theta_dot")
X, V, ALPHA, ALPHA_DOT, THETA, THETA_DOT = range(len(STATE_NAMES))
NUM_STATES = len(STATE_NAMES)
STATE_UNITS = ("m", "m/s", "rad", "rad/s", "rad", "rad/s")
LabState = namedview("LabState", STATE_NAMES)
# The plant's continuous state: the lab's six, then the world position on the floor.
PlantState = namedview("PlantState", STATE_NAMES + ("X", "Y"))
POS_X, POS_Y = NUM_STATES, NUM_STATES + 1
NUM_CONTINUOUS_STATES = len(PlantState.get_fields())
INPUT_NAMES = ("T_r", "T_l")
NUM_INPUTS = 2
# measurement = [x, alpha, theta], what the encoders and the IMU give.
MEASURED = (X, ALPHA, THETA)
MEASUREMENT_NAMES = tuple(STATE_NAMES[i] for i in MEASURED)
# the outputs a reference y_r = [x_r, alpha_r] tracks
TRACKED = (X, ALPHA)
POSE_NAMES = ("X", "Y", "alpha", "theta", "beta_r", "beta_l")


@TemplateSystem.define("TwabrPlant_")
def TwabrPlant_(T):
    class Impl(LeafSystem_[T]):
        """Nonlinear two-wheeled balancing robot.

        Input ``torque`` = [T_r, T_l] (N m, motor on wheel, reaction on body).
        Outputs ``state`` = [x, v, alpha, alpha_dot, theta, theta_dot],
        ``measurement`` = [x, alpha, theta] and
        ``pose`` = [X, Y, alpha, theta, beta_r, beta_l] (m, rad).

        Parameters
        ----------
        params : RobotParams, optional
            Default: the packaged BalanceBug.
        rotor : {"lab", "relative"}
            Rotor inertia convention (see :mod:`twabr_drake.model.derivation`).
        """

        def _construct(self, params: RobotParams | None = None, rotor: str = "lab", converter=None):
            LeafSystem_[T].__init__(self, converter)
            if rotor not in ROTOR_CONVENTIONS:
                raise InputError(f"rotor must be one of {ROTOR_CONVENTIONS}, got {rotor!r}")
            self.params = params if params is not None else load_params()
            self.rotor = rotor
            self.takes_wheel_torque = True  # an actuator's model goes in front of it (simulation/wiring.py)
            self._float = T is float
            self._nu_dot = numeric_dynamics(rotor, "math" if self._float else "numpy")
            self._cos, self._sin = (math.cos, math.sin) if self._float else (np.cos, np.sin)
            self._p = [getattr(self.params, k) for k in DYNAMIC_PARAMS]
            self.DeclareContinuousState(NUM_CONTINUOUS_STATES)
            self._torque = self.DeclareVectorInputPort("torque", NUM_INPUTS)
            state_only = {self.xc_ticket()}
            self.DeclareVectorOutputPort("state", NUM_STATES, self.CalcState, prerequisites_of_calc=state_only)
            self.DeclareVectorOutputPort("measurement", len(MEASURED), self.CalcMeasurement,
                                         prerequisites_of_calc=state_only)
            self.DeclareVectorOutputPort("pose", len(POSE_NAMES), self.CalcPose, prerequisites_of_calc=state_only)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.rotor, converter=converter)

        def DoCalcTimeDerivatives(self, context, derivatives):
            s = context.get_continuous_state_vector().CopyToVector()
            tau = self._torque.Eval(context)
            if self._float:  # Python floats for the math-module dynamics
                s, tau = s.tolist(), tau.tolist()
            s = PlantState(s)
            # M_hat nu_dot + V_hat nu + H_hat = E_hat tau (lab eq. 19), solved for nu_dot
            v_dot, alpha_ddot, theta_ddot = self._nu_dot(s.alpha, s.theta, s.v, s.alpha_dot, s.theta_dot,
                                                         tau[0], tau[1], *self._p)
            derivatives.get_mutable_vector().SetFromVector(np.array([
                s.v, v_dot, s.alpha_dot, alpha_ddot, s.theta_dot, theta_ddot,
                s.v * self._cos(s.alpha), s.v * self._sin(s.alpha)]))

        def CalcState(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector()[:NUM_STATES])

        def CalcMeasurement(self, context, output):
            s = context.get_continuous_state_vector().CopyToVector()
            output.SetFromVector(s[list(MEASURED)])

        def CalcPose(self, context, output):
            s = PlantState(context.get_continuous_state_vector().CopyToVector())
            beta_r, beta_l = wheel_angles(s.x, s.alpha, self.params)
            output.SetFromVector(np.array([s.X, s.Y, s.alpha, s.theta, beta_r, beta_l]))

    return Impl


TwabrPlant = TwabrPlant_[None]


def state_label(i: int) -> str:
    """``"x [m]"``: the name and unit of state ``i``, for plots and tables."""
    return f"{STATE_NAMES[i]} [{STATE_UNITS[i]}]"


def wheel_angles(x, alpha, params: RobotParams):
    """Wheel angles from distance and heading (no slip, zero at x = alpha = 0)."""
    return (x + params.b * alpha) / params.r, (x - params.b * alpha) / params.r


def odometry(beta_r, beta_l, params: RobotParams):
    """Distance and heading from the wheel angles, the inverse of :func:`wheel_angles`
    (also rates from wheel rates; floats, arrays or symbolic expressions)."""
    return params.r * (beta_r + beta_l) / 2, params.r * (beta_r - beta_l) / (2 * params.b)


def set_initial_state(plant, context, state):
    """Set the lab's six states of ``plant`` in ``context`` (X = Y = 0).

    ``context`` is the root context of the diagram that holds ``plant``
    (``simulator.get_mutable_context()``) or the plant's own context
    (``plant.GetMyMutableContextFromRoot(root)``, or one the plant created);
    a context of another subsystem is refused with a message that says so. A
    plant with a ``set_initial_state(context, state)`` method of its own (the
    contact model ``TwabrMultibody``) sets itself."""
    if hasattr(plant, "set_initial_state"):
        plant.set_initial_state(context, state)
        return
    full = np.zeros(NUM_CONTINUOUS_STATES)
    full[:NUM_STATES] = state
    try:
        plant.ValidateContext(context)
        own = context
    except RuntimeError:
        try:
            own = plant.GetMyMutableContextFromRoot(context)
        except RuntimeError:
            raise InputError("set_initial_state: give the root context (simulator.get_mutable_context()) or the "
                             "plant's own context (plant.GetMyMutableContextFromRoot(root)), not the context of "
                             "another subsystem") from None
    own.get_mutable_continuous_state_vector().SetFromVector(full)
