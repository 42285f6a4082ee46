"""The wheel torques that give commanded wheel accelerations (relative to the body): the
stepper's inverse dynamics, and the acceleration-input model a stepper robot is designed on.

The reduced dynamics (lab eq. 19) are affine in the torque,
nu_dot = a(s) + B_t(s) tau with nu = [v, alpha_dot, theta_dot]; the wheels' accelerations
relative to the body are phi_ddot = G nu_dot with the constant
G = [[1/r, b/r, -1], [1/r, -b/r, -1]]. The torque that makes phi_ddot = u is

    tau = (G B_t)^-1 (u - G a),

and with it nu_dot = a + B_t tau. ``a`` and ``B_t`` come from the plant's own dynamics
function (exact, as it is affine in tau), on floats and AutoDiffXd alike.
"""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import LeafSystem_
from pydrake.systems.scalar_conversion import TemplateSystem

from twabr_drake.model.conventions import DYNAMIC_PARAMS
from twabr_drake.model.dynamics import numeric_dynamics
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, NUM_INPUTS, NUM_STATES, THETA, THETA_DOT, V


def _affine(f, s, p):
    """a (3,), B_t (3, 2): nu_dot = a + B_t tau at the lab state ``s``."""
    args = (s[ALPHA], s[THETA], s[V], s[ALPHA_DOT], s[THETA_DOT])
    a = f(*args, 0.0, 0.0, *p)
    e_r = f(*args, 1.0, 0.0, *p)
    e_l = f(*args, 0.0, 1.0, *p)
    return a, [[e_r[i] - a[i], e_l[i] - a[i]] for i in range(3)]


def required_torque(state, accel, params, rotor: str = "lab", module: str = "numpy"):
    """[T_r, T_l] (N m) that give the wheels the accelerations ``accel`` = [phi_ddot_r, phi_ddot_l]
    (rad/s^2, relative to the body) at the lab ``state``; floats, arrays or AutoDiffXd."""
    f = numeric_dynamics(rotor, module)
    p = [getattr(params, k) for k in DYNAMIC_PARAMS]
    a, Bt = _affine(f, state, p)
    r, b = params.r, params.b
    G = ((1 / r, b / r, -1.0), (1 / r, -b / r, -1.0))
    Ga = [sum(G[i][k] * a[k] for k in range(3)) for i in range(2)]
    GB = [[sum(G[i][k] * Bt[k][j] for k in range(3)) for j in range(2)] for i in range(2)]
    rhs = [accel[0] - Ga[0], accel[1] - Ga[1]]
    det = GB[0][0] * GB[1][1] - GB[0][1] * GB[1][0]
    return [(GB[1][1] * rhs[0] - GB[0][1] * rhs[1]) / det, (GB[0][0] * rhs[1] - GB[1][0] * rhs[0]) / det]


def required_torques(states, accels, params, rotor: str = "lab") -> np.ndarray:
    """(2, k) N m: :func:`required_torque` along a trajectory, states (6, k), accels (2, k)."""
    states, accels = np.asarray(states, dtype=float), np.asarray(accels, dtype=float)
    out = np.empty((NUM_INPUTS, states.shape[1]))
    for k in range(states.shape[1]):
        out[:, k] = required_torque([float(v) for v in states[:, k]], accels[:, k].tolist(), params, rotor, "math")
    return out


@TemplateSystem.define("AccelerationServo_", T_list=[float, AutoDiffXd])  # (no Expression: see dc_motor.py)
def AccelerationServo_(T):
    class Impl(LeafSystem_[T]):
        """An ideal stepper: whatever torque the commanded wheel accelerations need.

        Inputs ``command`` = [phi_ddot_r, phi_ddot_l] (rad/s^2, relative to the body) and
        ``state`` (the plant's lab state); output ``torque`` = [T_r, T_l] (N m), by
        :func:`required_torque`. In front of the plant it turns the plant into the
        acceleration-input model (:func:`twabr_drake.analysis.linearize.linearize` with a
        stepper); it has no torque limit and never loses a step.
        """

        def _construct(self, params=None, rotor="lab", converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.params, self.rotor = params, rotor
            self._float = T is float
            self._command = self.DeclareVectorInputPort("command", NUM_INPUTS)
            self._state = self.DeclareVectorInputPort("state", NUM_STATES)
            self.DeclareVectorOutputPort("torque", NUM_INPUTS, self.CalcTorque)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, other.rotor, converter=converter)

        def CalcTorque(self, context, output):
            s, u = self._state.Eval(context), self._command.Eval(context)
            if self._float:
                s, u = s.tolist(), u.tolist()
            tau = required_torque(s, u, self.params, self.rotor, "math" if self._float else "numpy")
            output.SetFromVector(np.array(tau))

    return Impl


AccelerationServo = AccelerationServo_[None]
