"""LQR servo with integral action on the tracked outputs y = [x, alpha] (LQI).

The NXTway-GS's published controller is of this kind. With the tracked output
matrix C_t (2x6, y = C_t x) the integrator state is

    xi(k+1) = xi(k) + Ts (y_r(k) - C_t x(k)),    xi in [m s, rad s],

and the augmented model z = [x; xi],

    z(k+1) = [[A_d, 0], [-Ts C_t, I]] z(k) + [[B_d], [0]] u(k) + [[0], [Ts I]] y_r(k),

gets a discrete LQR gain [K_x, K_i] for the weights diag(Q, Q_i) and R:

    u(k) = -K_x x(k) - K_i xi(k) + N y_r(k).

Sign convention: xi integrates y_r - y (not y - y_r), so xi ~ -int y dt, while
the proportional part acts on +y (-K_x x); for the integral of the error to act
in the same direction as the proportional feedback of the error, K_i comes out
with the opposite sign of K_x C_t' entry by entry (for this robot K_x[0, 0] < 0
and K_i[0, 0] > 0: the balancer's position gain has the "wrong" sign).
The feedforward N is optional (default 0): integral action alone gives zero
steady error, also under a constant input disturbance, but y_r then enters only
through the integrator and the response is slow and gentle (a [0.3 m, 0.5 rad]
step: 90 % of x_r at 3.05 s, peak 0.011 N m, default weights);
N = ``reference_gain(A_d, B_d, K_x, C_t)`` of analysis/linear_design.py (lab
eq. 26 with K_x) adds the steady-state feedforward: 0.89 s, but a 0.92 N m kick,
beyond the 0.4 N m limit, so shape such references. These figures are printed by
``pytest -s tests/test_lqi.py -k feedforward``. The loop's design choice
``LqiSettings.feedforward`` ("none", the default, or "lab"; a robot file's
``control: feedforward``, ``--feedforward``) picks one; ``design --auto`` tries both.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np

from twabr_drake.analysis.discretize import check_sample_time
from twabr_drake.analysis.linearize import require_controllable, require_detectable, require_stabilizing
from twabr_drake.controllers.lqr.design import DEFAULT_Q, DEFAULT_R, check_weights
from twabr_drake.analysis.linear_design import tracking_output_matrix
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES, STATE_NAMES

# Integral weights by Bryson's rule, 1 / (acceptable accumulated error)^2: the
# DEFAULT_Q excursions (x 0.1 m, alpha 0.1 rad) held for 1 s, i.e. 0.1 m s and
# 0.1 rad s. The slowest closed-loop mode is then about -1 1/s.
DEFAULT_Q_I = np.diag(1 / np.array([0.1, 0.1]) ** 2)


def augmented_model(A_d, B_d, C_t, Ts):
    """(A_aug, B_aug) of z = [x; xi] with xi(k+1) = xi(k) - Ts C_t x(k) (y_r = 0)."""
    n, p = A_d.shape[0], C_t.shape[0]
    A_aug = np.block([[A_d, np.zeros((n, p))], [-Ts * C_t, np.eye(p)]])
    B_aug = np.vstack([B_d, np.zeros((p, B_d.shape[1]))])
    return A_aug, B_aug


def _matrix(value, name, shape):
    M = np.atleast_2d(np.asarray(value, dtype=float))
    if M.shape != shape:
        raise InputError(f"LQI: {name} must be {shape[0]}x{shape[1]}, got shape {M.shape}")
    if not np.all(np.isfinite(M)):
        raise InputError(f"LQI: {name} must be finite, got {M.tolist()}")
    return M


def design_lqi(A_d, B_d, C_t, Ts, Q=DEFAULT_Q, R=DEFAULT_R, Q_i=DEFAULT_Q_I):
    """LQR gains (K_x, K_i) of the model augmented with integrators of y_r - C_t x.

    Minimizes sum_k x'Qx + xi'Q_i xi + u'Ru by Drake's
    ``DiscreteTimeLinearQuadraticRegulator`` on ``augmented_model``.

    Parameters
    ----------
    A_d : (n, n) array_like, B_d : (n, m) array_like
        Discrete model x(k+1) = A_d x(k) + B_d u(k), u in N m.
    C_t : (p, n) array_like or None
        Tracked outputs; None for [x, alpha] (``tracking_output_matrix``).
    Ts : float
        Sample time, s.
    Q : (n, n), R : (m, m), Q_i : (p, p) array_like
        Weights: Q and Q_i symmetric positive semidefinite (Q_i in 1/(m s)^2,
        1/(rad s)^2), R positive definite (1/(N m)^2).

    Returns
    -------
    K_x : (m, n) ndarray
        State gain, N m per state unit.
    K_i : (m, p) ndarray
        Integrator gain, N m / (m s) and N m / (rad s); u = -K_x x - K_i xi.
    """
    from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator  # start-up: loads MultibodyPlant

    Ts = check_sample_time(Ts)
    A_d = np.atleast_2d(np.asarray(A_d, dtype=float))
    n = A_d.shape[0]
    A_d = _matrix(A_d, "A_d", (n, n))
    B_d = np.atleast_2d(np.asarray(B_d, dtype=float))
    B_d = _matrix(B_d, "B_d", (n, B_d.shape[-1]))
    m = B_d.shape[1]
    C_t = np.atleast_2d(np.asarray(tracking_output_matrix() if C_t is None else C_t, dtype=float))
    p = C_t.shape[0]
    C_t = _matrix(C_t, "C_t", (p, n))
    Q, R = check_weights(Q, R, n, m)
    Q_i = _matrix(Q_i, "Q_i", (p, p))
    if not np.allclose(Q_i, Q_i.T) or np.min(np.linalg.eigvalsh(Q_i)) < -1e-12:
        raise InputError(f"LQI weights: Q_i must be symmetric positive semidefinite, got {Q_i.tolist()}")
    A_aug, B_aug = augmented_model(A_d, B_d, C_t, Ts)
    require_controllable(A_aug, B_aug, "LQI (augmented with integrators)")
    Q_aug = np.block([[Q, np.zeros((n, p))], [np.zeros((p, n)), Q_i]])
    names = [*STATE_NAMES, "integral of x", "integral of alpha"] if (n, p) == (NUM_STATES, 2) else None
    require_detectable(A_aug, Q_aug, "LQI", names)
    K, _ = DiscreteTimeLinearQuadraticRegulator(A_aug, B_aug, Q_aug, R)
    K = np.asarray(K)
    require_stabilizing(A_aug, B_aug, K, "LQI")
    return K[:, :n], K[:, n:]
