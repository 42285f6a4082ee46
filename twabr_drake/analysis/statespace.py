"""The linear models as python-control ``StateSpace`` objects, which carry their ``dt``.

``linear_statespace`` is x_dot = A x + B u, y = C x + D u (``dt = 0``);
``discrete_statespace`` is its zero-order-hold equivalent with ``dt = Ts``.
States, inputs and outputs carry the lab's names, so ``control.step_response``,
``control.bode_plot``, ``control.pzmap`` label their plots.
"""

from __future__ import annotations

import numpy as np

from twabr_drake.analysis.discretize import check_sample_time, discretize
from twabr_drake.analysis.linearize import linearize, output_matrix
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import INPUT_NAMES, MEASURED, STATE_NAMES


def _statespace(A, B, C, dt, outputs):
    import control  # python-control: slow to import (scipy.signal, matplotlib); only on this path

    C = output_matrix(MEASURED) if C is None else np.atleast_2d(np.asarray(C, dtype=float))
    names = [STATE_NAMES[i] for i in MEASURED] if outputs is None else list(outputs)
    if len(names) != C.shape[0]:
        names = [f"y{i}" for i in range(C.shape[0])]
    return control.ss(A, B, C, np.zeros((C.shape[0], B.shape[1])), dt, states=list(STATE_NAMES),
                      inputs=list(INPUT_NAMES), outputs=names)


def linear_statespace(params=None, equilibrium: str = "upright", rotor: str = "lab", C=None, outputs=None):
    """The continuous linearization as ``control.StateSpace`` (dt = 0).

    Parameters
    ----------
    params : RobotParams, optional
    equilibrium : {"upright", "downward"}
    rotor : {"lab", "relative"}
    C : (p, 6) array_like, optional
        Output matrix; default the measured [x, alpha, theta]. D is zero.
    outputs : list of str, optional
        Output names (default: the measured states' names when C is default).
    """
    A, B = linearize(params, equilibrium, rotor)
    return _statespace(A, B, C, 0, outputs)


def discrete_statespace(params=None, equilibrium: str = "upright", rotor: str = "lab", Ts=None, C=None,
                        outputs=None):
    """The zero-order-hold model x(k+1) = A_d x + B_d u, y = C x as ``control.StateSpace`` (dt = Ts).

    Ts : float, optional. Sample time, s (default: the parameter file's ``sample_time``).
    """
    params = params if params is not None else load_params()
    Ts = check_sample_time(params.sample_time if Ts is None else Ts)
    A, B = linearize(params, equilibrium, rotor)
    A_d, B_d = discretize(A, B, Ts)
    return _statespace(A_d, B_d, C, Ts, outputs)
