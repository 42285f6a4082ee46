"""Linearization of the nonlinear plant (lab section 3.1, Q1) and its checks.

x_dot = A x + B u with x = [x, v, alpha, alpha_dot, theta, theta_dot] and
u = [T_r, T_l], about upright (theta = 0) or downward (theta = pi).
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses

import numpy as np
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Linearize

from twabr_drake.model.actuators.systems import actuator_system, connect_actuator
from twabr_drake.model.params import RobotParams, load_params
from twabr_drake.model.plant import MEASURED, NUM_CONTINUOUS_STATES, NUM_INPUTS, NUM_STATES, THETA, TwabrPlant

EQUILIBRIA = {"upright": 0.0, "downward": np.pi}
# Rank decisions (on the scaled model) use a relative singular-value tolerance well above round-off.
RANK_TOL = 1e-9


def check_equilibrium(equilibrium: str) -> float:
    if equilibrium not in EQUILIBRIA:
        raise InputError(f"equilibrium must be one of {list(EQUILIBRIA)}, got {equilibrium!r}")
    return EQUILIBRIA[equilibrium]


def equilibrium_state(equilibrium: str = "upright") -> np.ndarray:
    x0 = np.zeros(NUM_STATES)
    x0[THETA] = check_equilibrium(equilibrium)
    return x0


def output_matrix(indices=MEASURED) -> np.ndarray:
    """The matrix picking the given state indices (default: measured x, alpha, theta)."""
    return np.eye(NUM_STATES)[list(indices)]


def linearize(params: RobotParams | None = None, equilibrium: str = "upright", rotor: str = "lab",
              actuator=None):
    """Linearize the nonlinear plant with Drake's ``Linearize`` (AutoDiffXd).

    Parameters
    ----------
    params : RobotParams, optional
        Default: the packaged BalanceBug.
    equilibrium : {"upright", "downward"}
        theta = 0 or theta = pi, at rest, zero torque.
    rotor : {"lab", "relative"}
    actuator : ActuatorConfig, optional
        None or type ``torque``: the plant's torque input. Else the plant with the
        actuator's design system in front of it (:func:`twabr_drake.model.actuators.systems.actuator_system`
        with ``design=True``), linearized from the actuator's command: a DC motor's
        voltage-input model (quasi-static current), a stepper's acceleration-input model.

    Returns
    -------
    A : (6, 6) ndarray, 1/s
    B : (6, 2) ndarray, input in N m (or the actuator's command unit: V, rad/s^2)
    """
    params = params if params is not None else load_params()
    theta0 = check_equilibrium(equilibrium)
    plant = TwabrPlant(params, rotor)
    motor = actuator_system(params, actuator, rotor, design=True)
    if motor is not None:
        builder = DiagramBuilder()
        builder.AddNamedSystem("plant", plant)
        builder.ExportInput(connect_actuator(builder, builder.AddNamedSystem("actuator", motor), plant), "command")
        builder.ExportOutput(plant.GetOutputPort("state"), "state")
        plant = builder.Build()
    context = plant.CreateDefaultContext()
    state = np.zeros(NUM_CONTINUOUS_STATES)
    state[THETA] = theta0
    context.SetContinuousState(state)
    torque = plant.get_input_port(0)
    torque.FixValue(context, np.zeros(NUM_INPUTS))
    linear = Linearize(plant, context, input_port_index=torque.get_index(),
                       output_port_index=plant.GetOutputPort("state").get_index())
    # The floor position (X, Y) only integrates the lab's states: the lab's
    # 6x6 block is exact and the coupling block is zero.
    A_full, B_full = linear.A(), linear.B()
    assert np.all(A_full[:NUM_STATES, NUM_STATES:] == 0)
    return A_full[:NUM_STATES, :NUM_STATES].copy(), B_full[:NUM_STATES].copy()


@dataclasses.dataclass(frozen=True)
class RankReport:
    """Controllability (observability) of a model, judged on its scaled form (:func:`scaled_model`).

    ``rank``: the dimension of the controllable (observable) subspace, by the orthogonal staircase
    reduction of the scaled model, a singular value counted while it is above ``RANK_TOL`` times
    the scaled model's norm; ``full_rank``: rank == n. ``condition_number``: the 2-norm condition
    number of the scaled model's [B, AB, ..., A^(n-1) B] (of [C; CA; ...]); ``unscaled_condition_number``
    that of the matrix in the model's own units (N m or V, m, rad, s: often 1e12 or more for a
    well controllable robot, its fast motor modes against its slow ones, so no rank is read from it).
    """

    rank: int
    full_rank: bool
    condition_number: float
    unscaled_condition_number: float = float("nan")


def _condition(matrix, n) -> float:
    sv = np.linalg.svd(matrix, compute_uv=False)
    return float(sv[0] / sv[n - 1]) if sv[n - 1] > 0 else float("inf")


BALANCE_SWEEPS = 100  # the scaling's sweeps (it converges in a few)
ROUND_OFF = 64 * np.finfo(float).eps  # relative: an entry this small against its matrix's largest is a residue


def _clean(matrix) -> np.ndarray:
    matrix = np.array(matrix, dtype=float)
    if matrix.size:
        matrix[np.abs(matrix) <= ROUND_OFF * np.max(np.abs(matrix))] = 0.0
    return matrix


def scaled_model(A, B, C=None):
    """(A_s, B_s, C_s, T): the model with its states, inputs, outputs and time scaled to like magnitudes.

    States: x = T x_s with T diagonal (powers of 2), chosen so that each state's row of [A, B] and
    column of [A; C] have like norms (the balancing of MATLAB's ``ssbal``, SLICOT TB01ID, on the
    system matrix [A, B; C, 0]): metres against radians, volts against N m. Time: A and B divided by
    the scaled A's norm (the fastest mode's rate is then about 1). Inputs and outputs: the columns
    of B_s and the rows of C_s of unit norm. None of these changes which modes are controllable or
    observable (a similarity, a time unit, units of the inputs and outputs); they keep the
    rank decision away from the units the robot file happens to use. Entries within round-off
    of their matrix's largest (``ROUND_OFF``: the sum of two wheels' equal and opposite columns) are
    zeroed first: the balancing would otherwise blow such a residue up into a coupling."""
    A, B = _clean(A), _clean(np.atleast_2d(np.asarray(B, dtype=float)))
    C = np.zeros((0, A.shape[0])) if C is None else _clean(np.atleast_2d(np.asarray(C, dtype=float)))
    n = A.shape[0]
    d = np.ones(n)
    off = ~np.eye(n, dtype=bool)
    for _ in range(BALANCE_SWEEPS):
        changed = False
        for i in range(n):
            row = np.sum(np.abs(A[i][off[i]])) + np.sum(np.abs(B[i]))
            col = np.sum(np.abs(A[:, i][off[:, i]])) + np.sum(np.abs(C[:, i]))
            if row == 0 or col == 0:
                continue
            f = 2.0 ** np.round(0.5 * np.log2(row / col))
            if f == 1:
                continue
            A[i, :] /= f
            A[:, i] *= f
            B[i, :] /= f
            C[:, i] *= f
            d[i] *= f
            changed = True
        if not changed:
            break
    rate = np.linalg.norm(A, 2)
    if rate > 0:
        A, B = A / rate, B / rate
    norms = np.linalg.norm(B, axis=0)
    B = B / np.where(norms > 0, norms, 1.0)
    if C.shape[0]:
        norms = np.linalg.norm(C, axis=1)
        C = C / np.where(norms > 0, norms, 1.0)[:, None]
    return A, B, C, np.diag(d)


def controllable_dimension(A, B, tol=RANK_TOL) -> int:
    """Dimension of the controllable subspace of (A, B) by the orthogonal staircase reduction
    (Van Dooren 1981; SLICOT AB01ND): a singular value counts while > ``tol`` max(||A||, ||B||)."""
    A, B = np.asarray(A, dtype=float), np.atleast_2d(np.asarray(B, dtype=float))
    threshold = tol * max(np.linalg.norm(A, 2), np.linalg.norm(B, 2))
    if threshold == 0:
        return 0
    dim, A_rest, B_rest = 0, A, B
    while A_rest.shape[0]:
        U, sv, _ = np.linalg.svd(B_rest)
        r = int(np.sum(sv > threshold))
        if r == 0:
            break
        dim += r
        if r == A_rest.shape[0]:
            break
        A_t = U.T @ A_rest @ U
        A_rest, B_rest = A_t[r:, r:], A_t[r:, :r]
    return dim


def controllability_matrix(A, B) -> np.ndarray:
    """[B, AB, ..., A^(n-1) B] (python-control's ``ctrb``, without importing it)."""
    A, B = np.asarray(A, dtype=float), np.atleast_2d(np.asarray(B, dtype=float))
    blocks = [B]
    for _ in range(A.shape[0] - 1):
        blocks.append(A @ blocks[-1])
    return np.hstack(blocks)


def controllability(A, B) -> RankReport:
    """Is (A, B) controllable, judged on the scaled model (:func:`scaled_model`, :class:`RankReport`)."""
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    A_s, B_s, _, _ = scaled_model(A, B)
    rank = controllable_dimension(A_s, B_s)
    return RankReport(rank, rank == n, _condition(controllability_matrix(A_s, B_s), n),
                      _condition(controllability_matrix(A, B), n))


def observability(A, C) -> RankReport:
    """Is (A, C) observable: the controllability of (A', C'), judged on the scaled model."""
    A, C = np.asarray(A, dtype=float), np.atleast_2d(np.asarray(C, dtype=float))
    n = A.shape[0]
    A_s, _, C_s, _ = scaled_model(A, np.zeros((n, 0)), C)
    rank = controllable_dimension(A_s.T, C_s.T)
    return RankReport(rank, rank == n, _condition(controllability_matrix(A_s.T, C_s.T), n),
                      _condition(controllability_matrix(A.T, C.T), n))


def require_controllable(A, B, what="design"):
    report = controllability(A, B)
    if not report.full_rank:
        raise InputError(f"{what}: the model (A, B) is not controllable "
                         f"(controllability rank {report.rank} < {A.shape[0]})")


def require_detectable(A_d, Q, what="LQR", names=None):
    """The discrete LQR's condition on its weights: every mode of A_d on or outside
    the unit circle shows in the cost (PBH: rank [z I - A_d; Q] = n), else the
    Riccati equation has no stabilizing solution. The error names the mode's states."""
    A_d, Q = np.asarray(A_d, dtype=float), np.asarray(Q, dtype=float)
    n = A_d.shape[0]
    for z in np.linalg.eigvals(A_d):
        if abs(z) < 1 - 1e-9:
            continue
        M = np.vstack([z * np.eye(n) - A_d, Q])
        _, sigma, Vh = np.linalg.svd(M)
        if sigma[-1] <= 1e-9 * max(1.0, sigma[0]):
            mode = np.abs(Vh[-1])
            states = [(names or [f"state {i}" for i in range(n)])[i] for i in np.flatnonzero(mode > 0.1 * mode.max())]
            raise InputError(f"{what} weights: the mode at z = {z.real:.6g}{z.imag:+.3g}j (of {', '.join(states)}) "
                             "does not decay by itself (|z| >= 1) and has no weight in Q: give it a weight > 0")


def require_stabilizing(A_d, B_d, K, what="LQR"):
    """K from a Riccati solver must be finite and stabilize A_d - B_d K; weights
    that span too many decades in double precision fail this."""
    K = np.asarray(K, dtype=float)
    radius = np.max(np.abs(np.linalg.eigvals(A_d - B_d @ K))) if np.all(np.isfinite(K)) else np.inf
    if not radius < 1:
        raise InputError(f"{what} weights: the Riccati solution is not accurate (closed-loop spectral radius "
                         f"{radius:.6g} >= 1); Q and R span too many decades, bring them closer")


def require_observable(A, C, what="design"):
    report = observability(A, C)
    if not report.full_rank:
        raise InputError(f"{what}: the model (A, C) is not observable "
                         f"(observability rank {report.rank} < {A.shape[0]})")
