"""The gains of one closed loop, designed on its ``LinearModel`` by its controller's spec."""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.analysis.linear_model import LinearModel, linear_model
from twabr_drake.estimation.observer import design_observer, kalman_gain, sensor_noise_covariances
from twabr_drake.model.params import RobotParams
from twabr_drake.model.sensors import SensorNoise


@dataclasses.dataclass
class Design:
    """The gains of one closed loop (K, N; K_i for integral action; L for the
    observer), as the lab names them, and the ``LinearModel`` they were designed
    on (its ``A_d``, ``B_d`` and ``Ts`` are the design's)."""

    model: LinearModel
    K: np.ndarray
    N: np.ndarray
    L: np.ndarray | None = None
    K_i: np.ndarray | None = None

    @property
    def A_d(self) -> np.ndarray:
        return self.model.A_d

    @property
    def B_d(self) -> np.ndarray:
        return self.model.B_d

    @property
    def Ts(self) -> float:
        return self.model.Ts


def design(params: RobotParams, options) -> Design:
    """Discretize the upright model and compute the gains of ``options.controller``
    (and L when the loop is observed)."""
    model = linear_model(params, options.rotor, actuator=options.actuator)
    gains = options.spec.design(model, options.settings, options)
    L = observer_gain(params, model, options) if options.observed else None
    return Design(model, gains["K"], gains["N"], L, gains.get("K_i"))


def observer_gain(params: RobotParams, model: LinearModel, options) -> np.ndarray:
    """The Luenberger gain by pole placement, or the steady-state Kalman gain."""
    if options.estimator == "kalman":
        W, V = sensor_noise_covariances(params, options.noise or SensorNoise(), model.B_d)
        return kalman_gain(model.A_d, model.C_meas, W, V)
    return design_observer(model.A_d, model.C_meas, options.observer_poles, model.Ts)
