"""``LinearModel``: the sampled linear model every controller is designed on.

x_dot = A x + B u (continuous), x(k+1) = A_d x(k) + B_d u(k) (zero-order hold
at Ts s), measured y = C x ([x, alpha, theta], also ``C_meas``), tracked
y_t = C_track x ([x, alpha]). One object instead of ``(A_d, B_d, Ts)`` tuples,
as python-control's ``StateSpace`` carries its ``dt``; design functions take it.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize, output_matrix
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import INPUT_NAMES, MEASURED, TRACKED

LINEAR_MODELS_KEPT = 16


@dataclasses.dataclass(frozen=True)
class LinearModel:
    A_d: np.ndarray
    B_d: np.ndarray
    C_meas: np.ndarray
    C_track: np.ndarray
    Ts: float
    A: np.ndarray | None = None
    B: np.ndarray | None = None
    input_names: tuple = INPUT_NAMES  # the command's: T_r T_l (N m), V_r V_l (V), phi_ddot_r phi_ddot_l (rad/s^2)
    command_unit: str = "N m"

    @property
    def C(self) -> np.ndarray:
        return self.C_meas

    def to_statespace(self, outputs: str = "measured"):
        """A python-control ``StateSpace`` with ``dt = Ts`` and the measured
        (``"measured"``) or tracked (``"tracked"``) outputs."""
        import control  # python-control: slow to import (scipy.signal, matplotlib); only on this path

        C = self.C_meas if outputs == "measured" else self.C_track
        return control.ss(self.A_d, self.B_d, C, np.zeros((C.shape[0], self.B_d.shape[1])), self.Ts)


def linear_model(params: RobotParams, rotor: str = "lab", equilibrium: str = "upright",
                 actuator=None) -> LinearModel:
    """Linearize (Drake's ``Linearize``) and discretize (zero-order hold) at the robot's sample time.

    ``actuator`` (an ``ActuatorConfig``; None: the ideal torque source): the model's input
    is the actuator's command (V for a DC motor, rad/s^2 for a stepper), see
    :func:`twabr_drake.analysis.linearize.linearize`; every controller designs on it.

    Remembered per process for the last robots asked (``design --auto`` designs dozens of
    candidates on one robot); the arrays are read-only, as the model is shared."""
    if actuator is not None and actuator.is_ideal_torque:
        actuator = None  # one cache entry for the torque model
    return _linear_model(params, rotor, equilibrium, actuator)


@functools.lru_cache(maxsize=LINEAR_MODELS_KEPT)
def _linear_model(params: RobotParams, rotor: str, equilibrium: str, actuator=None) -> LinearModel:
    A, B = linearize(params, equilibrium, rotor, actuator)
    A_d, B_d = discretize(A, B, params.sample_time)
    arrays = (A_d, B_d, output_matrix(MEASURED), output_matrix(TRACKED), params.sample_time, A, B)
    for a in arrays:
        if isinstance(a, np.ndarray):
            a.flags.writeable = False
    if actuator is None:
        return LinearModel(*arrays)
    return LinearModel(*arrays, input_names=tuple(actuator.command_names), command_unit=actuator.command_unit)
