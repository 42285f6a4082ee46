"""``LqiController``: the LQI servo as a discrete Drake system."""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.analysis.linear_design import NUM_REFERENCES, tracking_output_matrix
from twabr_drake.controllers.lqi.design import _matrix
from twabr_drake.errors import InputError
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES


class LqiController(LeafSystem):
    """Discrete LQI servo u(k) = -K_x x(k) - K_i xi(k) + N y_r(k), period Ts.

    At every sample t_k (offset 0) it reads ``state`` ([x, v, alpha, alpha_dot,
    theta, theta_dot]) and ``reference`` ([x_r m, alpha_r rad]), computes u(k)
    from the current integrator xi(k) and holds it on ``torque`` (N m) until the
    next sample (zero-order hold, a discrete state, zero before the first
    sample); in the same event it updates xi(k+1) = xi(k) + Ts (y_r - C_t x(k))
    (a second discrete state, m s and rad s, starting at zero).

    Anti-windup (only with ``torque_limit``): the held command is clipped to
    +-torque_limit per wheel, and the integrator is frozen for the sample
    (conditional integration) when some wheel's unclipped command is beyond the
    limit and the integrator step would push it further out, i.e. when
    (-K_i Ts e)_j has the sign of u_j for a saturated wheel j.

    Parameters
    ----------
    K_x : (2, 6) array_like
    K_i : (2, 2) array_like
    Ts : float
        Sample time, s.
    N : (2, 2) array_like, optional
        Reference feedforward; default zero (integral action alone).
    torque_limit : float, optional
        N m per wheel, > 0; default None (no clipping, no anti-windup).
    """

    def __init__(self, K_x, K_i, Ts, N=None, torque_limit=None):
        super().__init__()
        self.K_x = _matrix(K_x, "K_x", (NUM_INPUTS, NUM_STATES))
        self.K_i = _matrix(K_i, "K_i", (NUM_INPUTS, NUM_REFERENCES))
        self.N = np.zeros((NUM_INPUTS, NUM_REFERENCES)) if N is None else \
            _matrix(N, "N", (NUM_INPUTS, NUM_REFERENCES))
        self.Ts = check_sample_time(Ts)
        if torque_limit is not None and (isinstance(torque_limit, bool) or
                                         not isinstance(torque_limit, (int, float, np.floating)) or
                                         not math.isfinite(torque_limit) or not torque_limit > 0):
            raise InputError(f"LQI: torque_limit must be a finite number > 0 N m, got {torque_limit!r}")
        self.torque_limit = None if torque_limit is None else float(torque_limit)
        self.C_t = tracking_output_matrix()
        self._state_port = self.DeclareVectorInputPort("state", NUM_STATES)
        self._reference_port = self.DeclareVectorInputPort("reference", NUM_REFERENCES)
        # The held command and the integrator of y_r - y; both zero before the first sample.
        self._u = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_INPUTS)))
        self._xi = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_REFERENCES)))
        self.DeclarePeriodicDiscreteUpdateEvent(self.Ts, 0.0, self.UpdateTorque)
        self.DeclareStateOutputPort("torque", self._u)

    def integrator_index(self):
        """Index of the integrator xi among the discrete state groups."""
        return self._xi

    def UpdateTorque(self, context, discrete_state):
        x = self._state_port.Eval(context)
        y_r = self._reference_port.Eval(context)
        xi = context.get_discrete_state(self._xi).get_value()
        u = -self.K_x @ x - self.K_i @ xi + self.N @ y_r
        step = self.Ts * (y_r - self.C_t @ x)
        if self.torque_limit is not None:
            saturated = np.abs(u) > self.torque_limit
            if np.any(saturated & (np.sign(-self.K_i @ step) == np.sign(u))):
                step = np.zeros_like(step)
            u = np.clip(u, -self.torque_limit, self.torque_limit)
        discrete_state.set_value(self._u, u)
        discrete_state.set_value(self._xi, xi + step)
