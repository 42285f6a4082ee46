"""``PolePlacementController``: the sampled state feedback u(k) = -K x(k) + N y_r(k)."""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.analysis.linear_design import NUM_REFERENCES
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES


class PolePlacementController(LeafSystem):
    """Discrete state feedback with reference tracking (lab eq. 26), period Ts.

    At every sample t_k it reads ``state`` (the plant state or the observer's
    estimate, [x, v, alpha, alpha_dot, theta, theta_dot]) and ``reference``
    ([x_r, alpha_r]) and holds u(k) = -K x(k) + N y_r(k) on ``torque`` until the
    next sample: the zero-order hold is the controller's discrete state. Any K
    works (pole placement, LQR, the downward damping design).

    Parameters
    ----------
    K : (2, 6) array_like
    N : (2, 2) array_like
    Ts : float
        Sample time, s.
    operating_point : (6,) array_like, optional
        Equilibrium the design linearized about; K acts on x - operating_point
        (e.g. theta = pi for the downward position). Default zero.
    """

    def __init__(self, K, N, Ts, operating_point=None):
        super().__init__()
        self.K = np.array(K, dtype=float).reshape(NUM_INPUTS, NUM_STATES)
        self.N = np.array(N, dtype=float).reshape(NUM_INPUTS, NUM_REFERENCES)
        self.Ts = check_sample_time(Ts)
        self.x_eq = np.zeros(NUM_STATES) if operating_point is None else np.asarray(operating_point, dtype=float)
        self._state_port = self.DeclareVectorInputPort("state", NUM_STATES)
        self._reference_port = self.DeclareVectorInputPort("reference", NUM_REFERENCES)
        # The held command; zero before the first sample.
        self._u = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_INPUTS)))
        self.DeclarePeriodicDiscreteUpdateEvent(self.Ts, 0.0, self.UpdateTorque)
        self.DeclareStateOutputPort("torque", self._u)

    def UpdateTorque(self, context, discrete_state):
        x = self._state_port.Eval(context)
        y_r = self._reference_port.Eval(context)
        discrete_state.set_value(self._u, -self.K @ (x - self.x_eq) + self.N @ y_r)
