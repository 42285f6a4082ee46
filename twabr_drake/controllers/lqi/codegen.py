"""C emitter of LQI: u = -K_x x - K_i xi + N y_r with conditional-integration anti-windup.

The same arithmetic and the same anti-windup as ``LqiController.UpdateTorque``:
the integrator step Ts (y_r - [x, alpha]) is dropped for the sample when a
wheel's unclipped command is beyond the torque limit and the step would push
it further out (sign(-K_i step)_j == sign(u_j) for a saturated wheel j); then
the command is clipped to +-torque_limit.
"""

from __future__ import annotations

import numpy as np

from twabr_drake.codegen.law import LawCode


def emit_law(design, params, options, w) -> LawCode:
    """The law of an LQI design (``design.K`` = K_x, ``design.K_i``, ``design.N``).

    The limit is the command's, ``options.command_limit(params)`` (as the registry's LQI system: the
    torque limit, or a DC motor's V_max, a stepper's max_acceleration).
    """
    K_x = np.asarray(design.K, dtype=float).reshape(2, 6)
    K_i = np.asarray(design.K_i, dtype=float).reshape(2, 2)
    N = np.asarray(design.N, dtype=float).reshape(2, 2)
    source = (
        w.const_matrix("LAW_NEG_KX", -K_x, "-K_x: state gain, N m per [m, m/s, rad, rad/s, rad, rad/s]")
        + w.const_matrix("LAW_KI", K_i, "K_i: integrator gain, N m per [m s, rad s]")
        + w.const_matrix("LAW_N", N, "N: reference feedforward, N m per [m, rad]")
        + f"#define LAW_TS {w.num(design.Ts)}\n"
        + f"#define LAW_TORQUE_LIMIT {w.num(options.command_limit(params))}\n"  # the command's (V, rad/s^2)
        + """
/* The integrator xi of y_r - [x, alpha], m s and rad s. */
static twabr_real law_xi[2];

static void law_reset(void) { law_xi[0] = 0; law_xi[1] = 0; }

static int law_sign(twabr_real v) { return (v > 0) - (v < 0); }

static void law_step(const twabr_real x[6], const twabr_real r[2], twabr_real u[2])
{
    int i, j, freeze = 0;
    twabr_real step[2];
    step[0] = LAW_TS * (r[0] - x[0]);
    step[1] = LAW_TS * (r[1] - x[2]);
    for (i = 0; i < 2; ++i) {
        twabr_real fb = 0, in = 0, ff = 0;
        for (j = 0; j < 6; ++j) fb += LAW_NEG_KX[i][j] * x[j];
        for (j = 0; j < 2; ++j) in += LAW_KI[i][j] * law_xi[j];
        for (j = 0; j < 2; ++j) ff += LAW_N[i][j] * r[j];
        u[i] = fb - in + ff;
    }
    for (i = 0; i < 2; ++i) {
        twabr_real push = 0;
        for (j = 0; j < 2; ++j) push += LAW_KI[i][j] * step[j];
        if ((u[i] > LAW_TORQUE_LIMIT || u[i] < -LAW_TORQUE_LIMIT) && law_sign(-push) == law_sign(u[i])) freeze = 1;
    }
    for (i = 0; i < 2; ++i) {
        if (u[i] > LAW_TORQUE_LIMIT) u[i] = LAW_TORQUE_LIMIT;
        else if (u[i] < -LAW_TORQUE_LIMIT) u[i] = -LAW_TORQUE_LIMIT;
    }
    if (!freeze) {
        law_xi[0] += step[0];
        law_xi[1] += step[1];
    }
}
""")
    return LawCode(source, "LQI u = -K_x x - K_i xi + N y_r, conditional-integration anti-windup")
