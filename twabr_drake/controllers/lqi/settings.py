"""LQI's settings: LQR's weights, the integral weights and the reference feedforward."""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.controllers.lqi.design import DEFAULT_Q_I
from twabr_drake.controllers.lqr.settings import WEIGHT_RANGES, weight_q, weight_r
from twabr_drake.controllers.settings import choice, diagonal_weights, dump_diagonal, setting
from twabr_drake.errors import InputError

# The reference feedforward: none (the reference enters through the integrator
# only: no torque kick at a step; the default), or N of the lab's eq. 26 (faster,
# but the step's torque comes at once: shape large steps).
FEEDFORWARDS = ("none", "lab")


@dataclasses.dataclass(frozen=True)
class LqiSettings:
    """Q, R : as LQR's. Q_i : (2, 2) weights of the integrals of the x and alpha
    errors, 1/(m s)^2 and 1/(rad s)^2 (diagonal in files). feedforward : one of ``FEEDFORWARDS``."""

    Q: np.ndarray = weight_q()
    R: np.ndarray = weight_r()
    Q_i: np.ndarray = setting(help="diagonal weights of the integrals of the x and alpha errors of lqi "
                              "(1/(m s)^2, 1/(rad s)^2)", unit="1/(m s)^2, 1/(rad s)^2",
                              key="Q_i", flag="--Q-i", metavar="qx,qa",
                              default_help="Bryson's rule from the robot file: 1/s^2 of l and 0.1 rad held for 1 s k "
                              "(k as for --Q); the BalanceBug's "
                              + ",".join(f"{v:g}" for v in np.diag(DEFAULT_Q_I)),
                              parse=diagonal_weights(2, *WEIGHT_RANGES["Q_i"]), dump=dump_diagonal,
                              factory=lambda: np.array(DEFAULT_Q_I, dtype=float))
    feedforward: str = setting("none", help="lqi's reference feedforward: none (the reference acts through the "
                               "integrator only: no torque kick) or lab (N of the lab's eq. 26: faster, the step's "
                               "torque at once)", key="feedforward",
                               flag="--feedforward", choices=FEEDFORWARDS, parse=choice(FEEDFORWARDS))

    def __post_init__(self):
        if self.feedforward not in FEEDFORWARDS:
            raise InputError(f"feedforward must be one of {FEEDFORWARDS}, got {self.feedforward!r}")
