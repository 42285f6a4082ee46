"""The MPC of :mod:`twabr_drake.controllers.mpc.problem`, condensed to the inputs and solved by DAQP.

The backend ``"daqp"``. The problem is exactly ``MpcProblem``'s (lab section
4.2, eqs 31-36): stage cost (x_j - x_bar)' Q (x_j - x_bar) + u_j' R u_j,
terminal cost (x_N - x_bar)' P (x_N - x_bar), the hard torque box
|u_j| <= T_max and the soft bounds |theta_j| <= theta_max + s,
|v_j| <= v_max + s (j = 1..N), each slack s >= 0 costing
rho s + SLACK_QUADRATIC_FRACTION rho s^2; with ``traction``, also the soft
bound |F_x x_j + F_u u_j| <= F_max + t on each wheel's ground force
(j = 0..N-1, :mod:`twabr_drake.model.traction`), t weighted as s.

Condensing. With x~ = x - x_bar (x_bar is an equilibrium at u = 0) and the
LQR's K pre-stabilizing the prediction, u_j = -K x~_j + v_j, the predicted
states are x~_j = Phi_j x~_0 + Gamma_j V with Phi_j = (A_d - B_d K)^j: no
power of the open loop's unstable mode (|z| = 1.10 per sample on the BalanceBug)
enters the matrices, so the Hessian stays well conditioned at N = 500. The
decision vector is V = [v_0 .. v_(N-1)] (2 N numbers); the torque box and the
state bounds become general constraints on V,

    -T_max      <= Mu V + Nu x~_0            <= T_max        (hard)
    -bound      <= Ms V + Ns x~_0 + Cs x_bar <= bound        (soft)
    -F_max      <= Mf V + Nf x~_0 + Df x_bar <= F_max        (soft, traction)

and the cost 1/2 V' H V + (F x~_0)' V with H and F constant. With P the
Riccati solution, H = blkdiag(2 (R + B_d' P B_d)) and F = 0: the unconstrained
optimum is V = 0, the LQR. Nothing but the bounds' offsets changes per sample.

DAQP (Arnström, Bemporad, Axehill, "A dual active-set solver for embedded
quadratic programming using recursive LDL' updates", IEEE TAC 2022) is set up
once (``daqp.Model``: it factors H at setup) and warm-started from the previous
sample's active set, which its workspace keeps. The soft rows are DAQP soft
constraints: with per-row weights (``Model.soft_weights``) a row violated by s
costs w s + s^2 / (2 rho_i); w = rho and rho_i = 1 / (2 SLACK_QUADRATIC_FRACTION rho)
give the project's rho s + SLACK_QUADRATIC_FRACTION rho s^2, up to DAQP's primal
tolerance (``PRIMAL_TOLERANCE``). One slack per side instead of one per bound
changes nothing (both sides of a bound cannot be violated at once).
``tests/test_mpc_daqp.py`` checks the optimum against the uncondensed QP solved
by Clarabel.
"""

from __future__ import annotations

import time

import numpy as np

from twabr_drake.analysis.linearize import require_controllable
from twabr_drake.controllers.lqr.design import design_lqr
from twabr_drake.controllers.mpc.problem import (SLACK_QUADRATIC_FRACTION, STATUS_FAILED, STATUS_SOLVED,
                                                 STATUS_TIMEOUT, MpcSettings, MpcSolution, reference_state)
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES, THETA, V
from twabr_drake.model.traction import TractionBound

BACKEND = "daqp"
# The soft bounds, in the order of MpcProblem's slack (theta, v) and their settings.
CONSTRAINED = (THETA, V)
# DAQP's sense flags and exit flags (https://darnstrom.github.io/daqp/parameters).
SENSE_SOFT = 8
EXIT_OPTIMAL = 1
EXIT_SOFT_OPTIMAL = 2  # optimal, some soft constraint violated
# DAQP's primal feasibility tolerance. At its default, 1e-6, a soft row violated
# by less goes unpenalized: at the slack weight 1e4 that moved the inputs by up
# to 2e-5 N m from the optimum (tests/test_mpc_daqp.py); at 1e-9 they agree
# with the independent solve to 1e-6.
PRIMAL_TOLERANCE = 1e-9


def prediction_matrices(A_d, B_d, K, N):
    """x~_j = Phi[j] x~_0 + Gamma[j] V and u_j = Mu[j] V + Nu[j] x~_0 (j = 0..N)
    for u_j = -K x~_j + v_j. Returns Phi (N+1, n, n), Gamma (N+1, n, m N),
    Mu (N, m, m N), Nu (N, m, n)."""
    n, m = B_d.shape
    A_K = A_d - B_d @ K
    Phi = np.empty((N + 1, n, n))
    Gamma = np.zeros((N + 1, n, m * N))
    Phi[0] = np.eye(n)
    for j in range(N):
        Phi[j + 1] = A_K @ Phi[j]
        Gamma[j + 1] = A_K @ Gamma[j]
        Gamma[j + 1][:, m * j:m * (j + 1)] += B_d
    Mu = -np.einsum("ik,jkl->jil", K, Gamma[:N])
    for j in range(N):
        Mu[j][:, m * j:m * (j + 1)] += np.eye(m)
    Nu = -np.einsum("ik,jkl->jil", K, Phi[:N])
    return Phi, Gamma, Mu, Nu


class CondensedMpcProblem:
    """``MpcProblem``'s QP condensed to the inputs and solved by DAQP.

    Same interface as :class:`twabr_drake.controllers.mpc.problem.MpcProblem`
    (``solve``, ``lqr_input``, ``K``, ``P``, ``settings``, ``torque_limit``,
    ``backend``), so :class:`~twabr_drake.controllers.mpc.system.MpcController`
    takes either; ``make_problem`` picks it for ``settings.backend == "daqp"``.
    ``last_solution`` is the last solve's V.

    Parameters
    ----------
    A_d, B_d : discrete model; torque_limit : N m; settings : MpcSettings.
    traction : optional :class:`~twabr_drake.model.traction.TractionBound` on the wheels' ground force.
    """

    backend = BACKEND

    def __init__(self, A_d, B_d, torque_limit, settings: MpcSettings = MpcSettings(),
                 traction: TractionBound | None = None):
        import daqp  # optional dependency (daqp, the fast extra)

        self.A_d = np.asarray(A_d, dtype=float)
        self.B_d = np.asarray(B_d, dtype=float)
        self.settings = s = settings
        require_controllable(self.A_d, self.B_d, "MPC")
        self.K, S = design_lqr(self.A_d, self.B_d, s.Q, s.R)
        self.P = S if s.P is None else np.asarray(s.P, dtype=float)
        self.torque_limit = float(torque_limit)
        self.traction = traction
        N, n, m = s.horizon, NUM_STATES, NUM_INPUTS
        Phi, Gamma, Mu, Nu = prediction_matrices(self.A_d, self.B_d, self.K, N)

        # Cost: sum_j x~_j' Q x~_j + u_j' R u_j + x~_N' P x~_N = 1/2 V' H V + x~_0' F' V + const.
        H = np.zeros((m * N, m * N))
        F = np.zeros((m * N, n))
        for j in range(N + 1):
            W = s.Q if j < N else self.P
            H += 2 * Gamma[j].T @ W @ Gamma[j]
            F += 2 * Gamma[j].T @ W @ Phi[j]
        for j in range(N):
            H += 2 * Mu[j].T @ s.R @ Mu[j]
            F += 2 * Mu[j].T @ s.R @ Nu[j]
        H = (H + H.T) / 2
        self._H, self._F = H, F
        # F = 0 up to round-off when P is the Riccati solution (then only the bounds change per sample).
        self._f_is_zero = bool(np.max(np.abs(F), initial=0.0) <= 1e-9 * np.max(np.abs(H)))

        # General constraints: rows G V + E x~_0 + D x_bar in [lo, hi].
        C = np.eye(n)[list(CONSTRAINED)]
        bound = np.array([s.theta_max, s.v_max])
        G = [Mu.reshape(N * m, m * N), np.concatenate([C @ Gamma[j] for j in range(1, N + 1)])]
        E = [Nu.reshape(N * m, n), np.concatenate([C @ Phi[j] for j in range(1, N + 1)])]
        D = [np.zeros((N * m, n)), np.tile(C, (N, 1))]
        hi = [np.full(N * m, self.torque_limit), np.tile(bound, N)]
        soft = [np.zeros(N * m, bool), np.ones(N * len(bound), bool)]
        if traction is not None:
            F_x, F_u = np.asarray(traction.F_x, float), np.asarray(traction.F_u, float)
            # F_j = F_x (x~_j + x_bar) + F_u u_j, j = 0..N-1
            G.append(np.concatenate([F_x @ Gamma[j] + F_u @ Mu[j] for j in range(N)]))
            E.append(np.concatenate([F_x @ Phi[j] + F_u @ Nu[j] for j in range(N)]))
            D.append(np.tile(F_x, (N, 1)))
            hi.append(np.full(N * len(F_x), float(traction.F_max)))
            soft.append(np.ones(N * len(F_x), bool))
        self._G, self._E, self._D = np.vstack(G), np.vstack(E), np.vstack(D)
        self._hi = np.concatenate(hi)
        self._soft = np.concatenate(soft)
        self._rows_state = slice(N * m, N * m + N * len(bound))
        self._sense = np.where(self._soft, SENSE_SOFT, 0).astype(np.int32)

        # Per-row soft weights (Model.soft_weights): DAQP adds w s + s^2 / (2 rho_i) for a row
        # violated by s (in the row's own units), the project's rho s + SLACK_QUADRATIC_FRACTION rho s^2.
        rho = s.slack_weight
        self._w_soft = np.where(self._soft, rho, 0.0)
        self._rho_soft = np.full(len(self._hi), 1.0 / (2 * SLACK_QUADRATIC_FRACTION * rho))
        self._model = daqp.Model()
        # max_iter bounds DAQP's active-set changes. DAQP does not abort on a time
        # limit here: a solve that took longer than settings.time_limit is
        # discarded and the LQR input used (STATUS_TIMEOUT), as OSQP's would be.
        settings = {"iter_limit": s.max_iter, "primal_tol": PRIMAL_TOLERANCE}
        exit_flag, _ = self._model.setup(H, np.zeros(m * N), self._G, self._hi.copy(), -self._hi, self._sense.copy())
        if exit_flag < 0:
            raise RuntimeError(f"DAQP setup failed (exit flag {exit_flag})")
        self._model.settings = settings
        self._model.soft_weights(rho_l=self._rho_soft, rho_u=self._rho_soft, w_l=self._w_soft, w_u=self._w_soft)
        self._G_state = np.ascontiguousarray(self._G[self._rows_state])
        self._K0 = self.K.copy()
        self._reference = None
        self.last_solution = np.zeros(m * N)  # V of the last solve

    # ------------------------------------------------------------ public
    def lqr_input(self, x0, y_r) -> np.ndarray:
        """The fallback: -K (x_0 - x_bar), clipped to the torque limit."""
        u = -self.K @ (np.asarray(x0, dtype=float) - reference_state(y_r))
        return np.clip(u, -self.torque_limit, self.torque_limit)

    def _set_reference(self, y_r):
        """Cache what depends on the reference only: x_bar and the bounds less D x_bar."""
        key = (float(y_r[0]), float(y_r[1]))
        if key != self._reference:
            self._reference = key
            self._x_bar = reference_state(key)
            shift = self._D @ self._x_bar
            self._upper_r, self._lower_r = self._hi - shift, -self._hi - shift
        return self._x_bar

    def solve(self, x0, y_r) -> MpcSolution:
        """First input of the MPC solution for state x0 and reference y_r = [x_r, alpha_r]."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (NUM_STATES,) or not np.isfinite(x0).all():
            return MpcSolution(np.zeros(NUM_INPUTS), STATUS_FAILED, 0, 0.0, 0.0, True)
        dx = x0 - self._set_reference(y_r)
        start = time.perf_counter()
        offset = self._E @ dx
        if self._f_is_zero:
            self._model.update(bupper=self._upper_r - offset, blower=self._lower_r - offset)
        else:
            self._model.update(f=self._F @ dx, bupper=self._upper_r - offset, blower=self._lower_r - offset)
        V_opt, _, exit_flag, info = self._model.solve()
        self.last_solution = V_opt
        elapsed = time.perf_counter() - start
        iterations = int(info["iterations"])
        late = 0 < self.settings.time_limit < elapsed
        if late or (exit_flag != EXIT_OPTIMAL and exit_flag != EXIT_SOFT_OPTIMAL) or not np.isfinite(V_opt).all():
            status = STATUS_TIMEOUT if late else STATUS_FAILED
            self._model.update(sense=self._sense.copy())  # forget the active set
            return MpcSolution(self.lqr_input(x0, y_r), status, iterations, elapsed, 0.0, True)
        u = V_opt[:NUM_INPUTS] - self._K0 @ dx
        limit = self.torque_limit
        u = np.array([min(max(u[0], -limit), limit), min(max(u[1], -limit), limit)])
        # The largest state-bound slack: how far the prediction passes theta_max or v_max.
        # DAQP says EXIT_SOFT_OPTIMAL exactly when some soft row is violated by more
        # than its primal tolerance; otherwise every slack is 0 (and this costs nothing).
        max_slack = 0.0
        if exit_flag == EXIT_SOFT_OPTIMAL:
            rows = self._rows_state
            c = self._G_state @ V_opt + (offset[rows] + self._D[rows] @ self._x_bar)
            max_slack = max(float(np.max(np.abs(c) - self._hi[rows])), 0.0)
        return MpcSolution(u, STATUS_SOLVED, iterations, elapsed, max_slack, False)

    def condensed_qp(self, x0, y_r):
        """The condensed QP of state x0 and reference y_r: (H, f, G, lower, upper, soft)
        with 1/2 V' H V + f' V, lower <= G V <= upper (rows ``soft`` softened), and
        u_0 = V[:2] - K (x0 - x_bar)."""
        x_bar = reference_state(y_r)
        dx = np.asarray(x0, dtype=float) - x_bar
        offset = self._E @ dx + self._D @ x_bar
        return (self._H.copy(), self._F @ dx, self._G.copy(), -self._hi - offset, self._hi - offset,
                self._soft.copy())
