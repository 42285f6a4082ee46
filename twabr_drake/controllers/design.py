"""The gains of one closed loop, designed on its ``LinearModel`` by the registry's design function."""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.analysis.linear_model import LinearModel, linear_model
from twabr_drake.model.params import RobotParams


@dataclasses.dataclass
class Design:
    """The linear model and the gains of one closed loop (K, N; K_i for integral
    action; L for the observer), as the lab names them."""

    A_d: np.ndarray
    B_d: np.ndarray
    Ts: float
    K: np.ndarray
    N: np.ndarray
    L: np.ndarray | None = None
    K_i: np.ndarray | None = None
    model: LinearModel | None = None


def design(params: RobotParams, options) -> Design:
    """Discretize the upright model and compute the gains of ``options.controller``
    (and L when the loop is observed)."""
    from twabr_drake.controllers.registry import get_controller

    model = linear_model(params, options.rotor)
    spec = get_controller(options.controller)
    gains = spec.design(model, options)
    L = None
    if options.observed:
        L = observer_gain(params, model, options)
    return Design(model.A_d, model.B_d, model.Ts, gains["K"], gains["N"], L, gains.get("K_i"), model)


def observer_gain(params: RobotParams, model: LinearModel, options) -> np.ndarray:
    """The Luenberger gain by pole placement, or the steady-state Kalman gain."""
    from twabr_drake.estimation.observer import design_observer, kalman_gain, sensor_noise_covariances
    from twabr_drake.model.sensors import SensorNoise

    if options.estimator == "kalman":
        W, V = sensor_noise_covariances(params, options.noise or SensorNoise(), model.B_d)
        return kalman_gain(model.A_d, model.C_meas, W, V)
    return design_observer(model.A_d, model.C_meas, options.observer_poles, model.Ts)
