"""LQR's settings: the weights (also LQI's and MPC's)."""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.controllers.lqr.design import DEFAULT_Q, DEFAULT_R
from twabr_drake.controllers.settings import diagonal_weights, dump_diagonal, setting

# Diagonal weights: beyond these the Riccati equation is ill-conditioned in double precision.
WEIGHT_RANGES = {"Q": (0.0, 1e9), "R": (1e-9, 1e9), "Q_i": (0.0, 1e9)}


def _diagonal(weights) -> str:
    """A diagonal weight as its flag takes it: "100,4,100,1,400,1"."""
    return ",".join(f"{v:g}" for v in np.diag(np.asarray(weights, dtype=float)))


def weight_q(default=DEFAULT_Q):
    return setting(help="diagonal state weights of lqr, lqi, mpc, in the order x, v, alpha, alpha_dot, theta, "
                   "theta_dot", unit="SI^-2", key="Q", flag="--Q", metavar="q1,..,q6",
                   default_help="Bryson's rule from the robot file, 1/s^2 of the excursions s = l, l/(0.2 s k), "
                   "0.1 rad, 0.1 rad/(0.1 s k), tilt_limit/16, tilt_limit/16/(0.05 s k), k = 9.816/p with p (1/s) "
                   f"the robot's unstable pitch eigenvalue (controllers/robot_defaults.py); the BalanceBug's "
                   f"{_diagonal(default)}",
                   parse=diagonal_weights(6, *WEIGHT_RANGES["Q"]), dump=dump_diagonal,
                   factory=lambda: np.array(default, dtype=float))


def weight_r(default=DEFAULT_R):
    return setting(help="diagonal input weights of lqr, lqi, mpc, right and left wheel",
                   unit="1/(N m)^2", key="R", flag="--R", metavar="r1,r2",
                   default_help=f"Bryson's rule 1/torque_limit^2 of the robot file; the BalanceBug's {_diagonal(default)}",
                   parse=diagonal_weights(2, *WEIGHT_RANGES["R"]), dump=dump_diagonal,
                   factory=lambda: np.array(default, dtype=float))


@dataclasses.dataclass(frozen=True)
class LqrSettings:
    """Q : (6, 6) state weight, diagonal in files (SI units^-2). R : (2, 2) input weight, 1/(N m)^2."""

    Q: np.ndarray = weight_q()
    R: np.ndarray = weight_r()
