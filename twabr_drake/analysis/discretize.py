"""Exact zero-order-hold discretization (lab section 3.2, eq. 21, Q2).

A_d = e^{A T},  B_d = (int_0^T e^{A s} ds) B, computed by Drake's
``DiscreteTimeApproximation`` of a continuous ``LinearSystem``.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import math

import numpy as np
from pydrake.systems.analysis import DiscreteTimeApproximation
from pydrake.systems.primitives import LinearSystem


def check_sample_time(Ts) -> float:
    if isinstance(Ts, bool) or not isinstance(Ts, (int, float, np.floating)) or not math.isfinite(Ts) or not Ts > 0:
        raise InputError(f"sample time Ts must be a finite number > 0 s, got {Ts!r}")
    return float(Ts)


def discretize_system(A, B, Ts, C=None, D=None) -> LinearSystem:
    """The zero-order-hold equivalent as a discrete Drake ``LinearSystem``.

    Parameters
    ----------
    A : (n, n) array_like, B : (n, m) array_like
        Continuous model.
    Ts : float
        Sample time, s (> 0).
    C, D : array_like, optional
        Output matrices (default: the full state, no feedthrough).
    """
    Ts = check_sample_time(Ts)
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    C = np.eye(A.shape[0]) if C is None else np.asarray(C, dtype=float)
    D = np.zeros((C.shape[0], B.shape[1])) if D is None else np.asarray(D, dtype=float)
    return DiscreteTimeApproximation(LinearSystem(A, B, C, D), Ts)


def discretize(A, B, Ts):
    """Exact ZOH discretization: returns (A_d, B_d) as arrays."""
    system = discretize_system(A, B, Ts)
    return system.A().copy(), system.B().copy()
