"""``LinearModel``: the sampled linear model every controller is designed on.

x(k+1) = A_d x(k) + B_d u(k), measured y = C_meas x ([x, alpha, theta]),
tracked y_t = C_track x ([x, alpha]); Ts s. One object instead of
``(A_d, B_d, Ts)`` tuples, convertible to a python-control ``StateSpace``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.analysis.linearize import output_matrix
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import MEASURED, TRACKED


@dataclasses.dataclass(frozen=True)
class LinearModel:
    A_d: np.ndarray
    B_d: np.ndarray
    C_meas: np.ndarray
    C_track: np.ndarray
    Ts: float

    def to_statespace(self, outputs: str = "measured"):
        """A python-control ``StateSpace`` with ``dt = Ts`` and the measured
        (``"measured"``) or tracked (``"tracked"``) outputs."""
        import control

        C = self.C_meas if outputs == "measured" else self.C_track
        return control.ss(self.A_d, self.B_d, C, np.zeros((C.shape[0], self.B_d.shape[1])), self.Ts)


def linear_model(params: RobotParams, rotor: str = "lab", equilibrium: str = "upright") -> LinearModel:
    """Linearize (Drake's ``Linearize``) and discretize (zero-order hold) at the robot's sample time."""
    from twabr_drake.analysis.discretize import discretize
    from twabr_drake.analysis.linearize import linearize

    A, B = linearize(params, equilibrium, rotor)
    A_d, B_d = discretize(A, B, params.sample_time)
    return LinearModel(A_d, B_d, output_matrix(MEASURED), output_matrix(TRACKED), params.sample_time)
