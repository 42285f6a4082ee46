"""Discrete Luenberger observer from the measured [x, alpha, theta] (lab 4.1.2, Q4).

xi(k+1) = A_d xi(k) + B_d u(k) + L (y(k) - C_d xi(k)),  e(k+1) = (A_d - L C_d) e(k)

(the lab prints ``L (C_d xi - y)`` and ``A_d + L C_d``: with that sign the
error grows; see :mod:`twabr_drake.model.derivation`). L comes from pole
placement on the dual pair (A_d', C_d'), or from the steady-state Kalman filter.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.analysis.linearize import output_matrix, require_observable
from twabr_drake.analysis.linear_design import place_discrete
from twabr_drake.model.plant import MEASURED, NUM_INPUTS, NUM_STATES

NUM_MEASUREMENTS = len(MEASURED)
# Default observer poles (1/s): about three times faster than the default controller's.
DEFAULT_OBSERVER_POLES = (-20.0, -22.0, -24.0, -26.0, -28.0, -30.0)
# The observer's gain: by pole placement, or the steady-state Kalman gain.
ESTIMATORS = ("luenberger", "kalman")


def design_observer(A_d, C_d, poles, Ts) -> np.ndarray:
    """L with eig(A_d - L C_d) = {e^{s_i Ts}}, by placement on the dual system.

    Parameters
    ----------
    A_d : (n, n) array_like
    C_d : (p, n) array_like
        Measured outputs.
    poles : sequence of n complex
        Continuous observer poles s_i, 1/s.
    Ts : float
        Sample time, s.

    Returns
    -------
    L : (n, p) ndarray
    """
    A_d = np.asarray(A_d, dtype=float)
    C_d = np.asarray(C_d, dtype=float)
    require_observable(A_d, C_d, "observer design")
    return place_discrete(A_d.T, C_d.T, poles, Ts).T


def kalman_gain(A_d, C_d, W, V) -> np.ndarray:
    """Steady-state Kalman gain L = A P C' (C P C' + V)^-1 (Drake).

    W : (n, n) process noise covariance per sample; V : (p, p) measurement
    noise covariance (m^2, rad^2).
    """
    from pydrake.systems.estimators import DiscreteTimeSteadyStateKalmanFilter  # start-up: only for the Kalman filter

    require_observable(np.asarray(A_d, dtype=float), np.asarray(C_d, dtype=float), "Kalman filter design")
    W = np.atleast_2d(np.asarray(W, dtype=float))
    V = np.atleast_2d(np.asarray(V, dtype=float))
    if np.min(np.linalg.eigvalsh((W + W.T) / 2)) < 0:
        raise InputError("Kalman filter: process noise covariance W must be positive semidefinite")
    if np.min(np.linalg.eigvalsh((V + V.T) / 2)) <= 0:
        raise InputError("Kalman filter: measurement noise covariance V must be positive definite")
    return DiscreteTimeSteadyStateKalmanFilter(A_d, C_d, W, V)


def sensor_noise_covariances(params, noise, B_d, torque_disturbance: float = 0.02):
    """(W, V) for the Kalman filter from the sensor model.

    V: encoder quantization (uniform over one count, variance count^2 / 12 per
    wheel, propagated to x = r (beta_r + beta_l) / 2 and alpha = r (beta_r -
    beta_l) / (2 b)) and the IMU's tilt noise. W: a torque disturbance of
    ``torque_disturbance`` times the torque limit on each wheel, through B_d.
    """
    beta_var = (2 * np.pi / noise.counts_per_rev) ** 2 / 12
    V = np.diag([params.r**2 * beta_var / 2, (params.r / params.b) ** 2 * beta_var / 2, noise.theta_std**2])
    W = (torque_disturbance * params.torque_limit) ** 2 * B_d @ B_d.T + 1e-12 * np.eye(B_d.shape[0])
    return W, V


class PredictionObserver(LeafSystem):  # not Drake's LuenbergerObserver: other ports, the lab's prediction form
    """The lab's prediction observer as a discrete Drake system, period Ts.

    Inputs ``measurement`` [x, alpha, theta] and ``torque`` [T_r, T_l] (the
    torque applied since the previous sample); output ``estimate``
    xi(k) = xi(k | k-1) of [x, v, alpha, alpha_dot, theta, theta_dot], as a
    controller (or a logger) sampling at t_k sees it.

    A controller sampling ``estimate`` at t_k must see xi(k), which needs
    u(k-1) and y(k-1): the discrete state holds [xi(k-1), y(k-1)], and
    ``estimate`` = A_d xi(k-1) + B_d u(k-1) + L (y(k-1) - C_d xi(k-1)) is
    computed from it and the held torque, so no sample is lost to the
    simultaneous update of controller and observer.

    Parameters
    ----------
    A_d, B_d : discrete model; L : (6, 3) gain; Ts : sample time, s.
    C_d : (3, 6), optional. Default: picks [x, alpha, theta].
    initial_estimate : (6,), optional. xi(0), default zero.
    """

    def __init__(self, A_d, B_d, L, Ts, C_d=None, initial_estimate=None):
        super().__init__()
        self.A_d = np.array(A_d, dtype=float)
        self.B_d = np.array(B_d, dtype=float)
        self.C_d = output_matrix() if C_d is None else np.array(C_d, dtype=float)
        self.L = np.array(L, dtype=float).reshape(NUM_STATES, NUM_MEASUREMENTS)
        self.Ts = check_sample_time(Ts)
        xi0 = np.zeros(NUM_STATES) if initial_estimate is None else np.asarray(initial_estimate, dtype=float)
        # State [xi_prev, y_prev] chosen so that the first estimate (u = 0) is xi0.
        xi_prev = np.linalg.solve(self.A_d, xi0)
        self._state = self.DeclareDiscreteState(BasicVector(np.concatenate([xi_prev, self.C_d @ xi_prev])))
        self._measurement_port = self.DeclareVectorInputPort("measurement", NUM_MEASUREMENTS)
        self._torque_port = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self.DeclarePeriodicDiscreteUpdateEvent(self.Ts, 0.0, self.Update)
        self._estimate_port = self.DeclareVectorOutputPort("estimate", NUM_STATES, self.CalcEstimate,
                                                           prerequisites_of_calc={
                                                               self.xd_ticket(),
                                                               self.input_port_ticket(self._torque_port.get_index())})

    def CalcEstimate(self, context, output):
        s = context.get_discrete_state(self._state).value()
        xi_prev, y_prev = s[:NUM_STATES], s[NUM_STATES:]
        u_prev = self._torque_port.Eval(context)
        output.SetFromVector(self.A_d @ xi_prev + self.B_d @ u_prev + self.L @ (y_prev - self.C_d @ xi_prev))

    def Update(self, context, discrete_state):
        y = self._measurement_port.Eval(context)
        xi = self._estimate_port.Eval(context)  # cached: computed once per sample
        discrete_state.set_value(self._state, np.concatenate([xi, y]))
