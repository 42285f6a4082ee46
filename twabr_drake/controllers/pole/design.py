"""Discrete pole placement with reference tracking (lab section 4.1.1, Q3, eqs 22-26).

u(k) = -K x(k) + N y_r(k), y = C_d x = [x, alpha],
N = [C_d (I - (A_d - B_d K))^-1 B_d]^-1.
"""

from __future__ import annotations

from twabr_drake.analysis.linear_design import place_discrete, reference_gain
from twabr_drake.controllers.pole.settings import DEFAULT_POLES


def design_pole_placement(A_d, B_d, Ts, poles=DEFAULT_POLES):
    """K (eq. 22) and N (eq. 26) for the continuous poles ``poles`` (1/s)."""
    K = place_discrete(A_d, B_d, poles, Ts)
    return K, reference_gain(A_d, B_d, K)
