"""C emitter of the state-feedback controllers (pole, observer, lqr): u = -K x + N y_r.

The same arithmetic as ``PolePlacementController.UpdateTorque``:
``(-K) @ x + N @ y_r`` (operating point zero, the upright design).
"""

from __future__ import annotations

import numpy as np

from twabr_drake.codegen.law import LawCode


def emit_law(design, params, options, w) -> LawCode:
    """The law of a state-feedback design (``design.K``, ``design.N``).

    Parameters
    ----------
    design : Design (K (2, 6) N m per state unit, N (2, 2) N m per m and rad).
    params : RobotParams (unused: the torque limit is the chain's).
    options : LoopOptions (unused).
    w : CWriter of the precision.
    """
    K = np.asarray(design.K, dtype=float).reshape(2, 6)
    N = np.asarray(design.N, dtype=float).reshape(2, 2)
    source = (
        w.const_matrix("LAW_NEG_K", -K, "-K: state-feedback gain, N m per [m, m/s, rad, rad/s, rad, rad/s]")
        + w.const_matrix("LAW_N", N, "N: reference feedforward, N m per [m, rad] (lab eq. 26)")
        + """
static void law_reset(void) {}

static void law_step(const twabr_real x[6], const twabr_real r[2], twabr_real u[2])
{
    int i, j;
    for (i = 0; i < 2; ++i) {
        twabr_real fb = 0, ff = 0;
        for (j = 0; j < 6; ++j) fb += LAW_NEG_K[i][j] * x[j];
        for (j = 0; j < 2; ++j) ff += LAW_N[i][j] * r[j];
        u[i] = fb + ff;
    }
}
""")
    return LawCode(source, "state feedback u = -K x + N y_r")
