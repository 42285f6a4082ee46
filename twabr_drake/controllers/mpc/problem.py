"""Constrained linear-quadratic MPC (lab section 4.2, eqs 31-36).

Over the horizon j = 0..N-1, with x_0 the measured (or estimated) state:

    min   sum_j (z_j - z_bar)' Q (z_j - z_bar) + (x_N - x_bar)' P (x_N - x_bar) + rho 1's + s's
    s.t.  x_(j+1) = A_d x_j + B_d u_j                        (eq. 31)
          -T_max <= u_j <= T_max                              (eq. 35, hard)
          x_lo - s_j <= x_j <= x_hi + s_j,  s_j >= 0, j >= 1   (eq. 34, soft)

with z = C_z x + D_z u = [x; u] and Q = blkdiag(Q_x, R), so the stage cost is
(x - x_bar)' Q_x (x - x_bar) + u' R u; x_bar = [x_r, 0, alpha_r, 0, 0, 0] is
the robot at rest at the reference (where u = 0 holds it). P is the discrete
Riccati solution for (Q_x, R): where no constraint is active, the first input is
the LQR's, -K (x_0 - x_bar) = -K x_0 + N y_r. The slack's linear weight rho
makes the penalty exact: a state bound is violated only when it must be.

Traction (``friction`` > 0, the controller's default): the lab's model rolls
without slip, but a tyre holds only while the floor's force on it stays within
mu N. The ground force on each wheel is linear in (x_j, u_j)
(:mod:`twabr_drake.model.traction`); the MPC bounds it softly, |F_j| <=
F_max + t_j (j = 0..N-1), t_j weighted as s_j. Without it the MPC commands the
BalanceBug's full 0.4 N m, 1.9 mu N of traction: on the contact plant the
wheels spin and the robot falls (issue 21).

The QP is assembled once as a Drake ``MathematicalProgram``; each sample only
changes the bounds on x_0 and the reference terms of the costs. Backends:
``"daqp"`` (:mod:`twabr_drake.controllers.mpc.condensed`: the same QP condensed
to the inputs, solved by DAQP, the default when ``daqp`` is installed),
``"drake"`` (Drake's ``OsqpSolver``, which sets up OSQP on every call) and
``"osqp"`` (one persistent OSQP workspace from the same program's matrices,
warm-started with the previous primal and dual solution).
"""

from __future__ import annotations

from twabr_drake.errors import InputError, did_you_mean

import dataclasses
import importlib.util
import time

import numpy as np
import scipy.sparse as sp
from pydrake.solvers import MathematicalProgram, OsqpSolver, SolverOptions

from twabr_drake.analysis.linearize import require_controllable
from twabr_drake.controllers.lqr.design import check_weights, design_lqr
from twabr_drake.controllers.lqr.settings import weight_q, weight_r
from twabr_drake.controllers.settings import number, setting
from twabr_drake.model.plant import ALPHA, NUM_INPUTS, NUM_STATES, THETA, V, X

BACKENDS = ("daqp", "osqp", "drake")
# DAQP (the condensed QP) when the daqp package is installed, else the OSQP workspace.
DEFAULT_BACKEND = "daqp" if importlib.util.find_spec("daqp") is not None else "osqp"
INITIAL_STATE = "initial state"
# The slack's quadratic weight, as a fraction of its linear (exact-penalty) weight.
SLACK_QUADRATIC_FRACTION = 0.01
MAX_HORIZON = 500

# Status codes on the controller's ``status`` port.
STATUS_SOLVED = 1
STATUS_INACCURATE = 2  # OSQP's "solved inaccurate": used, reported
STATUS_FAILED = -1  # no usable solution: LQR fallback
STATUS_TIMEOUT = -2  # time limit hit: LQR fallback


@dataclasses.dataclass(frozen=True)
class MpcSettings:
    """MPC design choices (SI units).

    horizon : prediction horizon N, samples.
    Q, R : state and input weights (Q = blkdiag(Q, R) on z = [x; u]).
    P : terminal weight; None = discrete Riccati solution (LQR cost-to-go).
    theta_max : soft bound on |theta|, rad. v_max : soft bound on |v|, m/s.
    slack_weight : linear (exact-penalty) weight rho on the slack; a small
        quadratic weight (SLACK_QUADRATIC_FRACTION rho) keeps the QP strictly convex.
    eps : OSQP's absolute and relative tolerance. max_iter : OSQP iterations.
    check_termination : OSQP checks convergence every this many iterations.
    time_limit : seconds per solve (0 = none); past it the LQR input is used.
    backend : "daqp" (default when installed), "osqp" or "drake".
    friction : tyre-floor Coulomb coefficient the traction bound assumes; 0 = no
        traction bound (the lab's MPC). Used by ``make_mpc_controller``.
    """

    horizon: int = setting(20, help="MPC horizon", unit="samples",
                           key="mpc.horizon", flag="--horizon", metavar="N", parse=number(1, MAX_HORIZON, True))
    Q: np.ndarray = weight_q()
    R: np.ndarray = weight_r()
    P: np.ndarray | None = None
    theta_max: float = setting(0.35, help="MPC's soft bound on |theta|", unit="rad", key="mpc.theta_max",
                               parse=number(1e-3, 1.5))
    v_max: float = setting(1.5, help="MPC's soft bound on |v|", unit="m/s", key="mpc.v_max", parse=number(1e-3, 100))
    slack_weight: float = setting(1e4, help="MPC's exact-penalty weight of the bound slack", key="mpc.slack_weight",
                                  parse=number(1e-3, 1e9))
    eps: float = 1e-6
    max_iter: int = 4000
    check_termination: int = 5
    time_limit: float = 0.0
    backend: str = setting(DEFAULT_BACKEND, help="MPC QP backend", flag="--backend", choices=BACKENDS,
                           default_help=f"daqp when installed, else osqp (here: {DEFAULT_BACKEND})")
    friction: float = setting(1.0, help="tyre-floor Coulomb coefficient of the MPC's traction bound (0: none)",
                              key="mpc.friction", parse=number(0.0, 10.0))

    def __post_init__(self):
        if isinstance(self.horizon, bool) or not isinstance(self.horizon, (int, np.integer)) \
                or not 1 <= self.horizon <= MAX_HORIZON:
            raise InputError(f"horizon must be an integer in [1, {MAX_HORIZON}], got {self.horizon!r}")
        if self.backend not in BACKENDS:
            raise InputError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        if self.backend == "daqp" and importlib.util.find_spec("daqp") is None:
            raise InputError("backend daqp needs the daqp package (pip install daqp); or use osqp")
        if not np.isfinite(self.friction) or not 0 <= self.friction <= 10:
            raise InputError(f"friction must be in [0, 10] (0: no traction bound), got {self.friction!r}")
        for name in ("theta_max", "v_max", "slack_weight", "eps"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise InputError(f"{name} must be a finite number > 0, got {value!r}")
        if not np.isfinite(self.time_limit) or self.time_limit < 0:
            raise InputError(f"time_limit must be >= 0 s, got {self.time_limit!r}")
        check_weights(self.Q, self.R, NUM_STATES, NUM_INPUTS)


def settings_from_dict(options: dict | None) -> MpcSettings:
    """Build MpcSettings from a plain dict (unknown keys are an error)."""
    options = dict(options or {})
    known = {f.name for f in dataclasses.fields(MpcSettings)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise InputError(f"unknown MPC setting(s) {unknown}{did_you_mean(unknown, known)}; allowed: {sorted(known)}")
    return MpcSettings(**options)


def reference_state(y_r) -> np.ndarray:
    """x_bar: at rest, upright, at distance x_r and heading alpha_r."""
    x_bar = np.zeros(NUM_STATES)
    x_bar[X], x_bar[ALPHA] = y_r[0], y_r[1]
    return x_bar


@dataclasses.dataclass
class MpcSolution:
    u: np.ndarray  # first input, N m
    status: int
    iterations: int
    solve_time: float  # s, solver only
    max_slack: float
    fallback: bool


def _qp_matrices(prog: MathematicalProgram):
    """OSQP form (P upper-triangular, q, A, l, u) of a program of quadratic
    costs and linear constraints; the rows of the first constraint of each description."""
    n = prog.num_vars()
    P = sp.csc_matrix((n, n))
    q = np.zeros(n)
    for binding in prog.quadratic_costs():
        idx = prog.FindDecisionVariableIndices(binding.variables())
        e = binding.evaluator()
        Qb = sp.coo_matrix(e.Q())
        P = P + sp.csc_matrix((Qb.data, (np.asarray(idx)[Qb.row], np.asarray(idx)[Qb.col])), shape=(n, n))
        np.add.at(q, idx, e.b())
    for binding in prog.linear_costs():
        np.add.at(q, prog.FindDecisionVariableIndices(binding.variables()), binding.evaluator().a())
    blocks, lows, highs, rows = [], [], [], {}
    start = 0
    constraints = (list(prog.linear_equality_constraints()) + list(prog.linear_constraints())
                   + list(prog.bounding_box_constraints()))
    for binding in constraints:
        idx = np.asarray(prog.FindDecisionVariableIndices(binding.variables()))
        e = binding.evaluator()
        Ab = sp.coo_matrix(e.GetDenseA())
        blocks.append(sp.csc_matrix((Ab.data, (Ab.row, idx[Ab.col])), shape=(Ab.shape[0], n)))
        lows.append(e.lower_bound())
        highs.append(e.upper_bound())
        rows.setdefault(e.get_description(), slice(start, start + Ab.shape[0]))
        start += Ab.shape[0]
    A = sp.vstack(blocks, format="csc")
    return sp.triu(P, format="csc"), q, A, np.concatenate(lows), np.concatenate(highs), rows


class MpcProblem:
    """The MPC quadratic program, built once; ``solve`` updates and solves it.

    Parameters
    ----------
    A_d, B_d : discrete model; torque_limit : N m; settings : MpcSettings.
    traction : optional :class:`~twabr_drake.model.traction.TractionBound` on the wheels' ground force.
    """

    def __init__(self, A_d, B_d, torque_limit, settings: MpcSettings = MpcSettings(), traction=None):
        self.A_d = np.asarray(A_d, dtype=float)
        self.B_d = np.asarray(B_d, dtype=float)
        self.settings = s = settings
        require_controllable(self.A_d, self.B_d, "MPC")
        self.K, S = design_lqr(self.A_d, self.B_d, s.Q, s.R)
        self.P = S if s.P is None else np.asarray(s.P, dtype=float)
        self.torque_limit = float(torque_limit)
        N, n, m = s.horizon, NUM_STATES, NUM_INPUTS

        prog = self.prog = MathematicalProgram()
        self.x = [prog.NewContinuousVariables(n, f"x{j}") for j in range(N + 1)]
        self.u = [prog.NewContinuousVariables(m, f"u{j}") for j in range(N)]
        self.constrained = [THETA, V]
        bound = np.array([s.theta_max, s.v_max])
        self.slack = [prog.NewContinuousVariables(len(bound), f"s{j}") for j in range(1, N + 1)]

        self.initial = prog.AddBoundingBoxConstraint(np.zeros(n), np.zeros(n), self.x[0])
        self.initial.evaluator().set_description(INITIAL_STATE)
        for j in range(N):
            # x_(j+1) - A_d x_j - B_d u_j = 0
            prog.AddLinearEqualityConstraint(np.hstack([np.eye(n), -self.A_d, -self.B_d]), np.zeros(n),
                                             np.concatenate([self.x[j + 1], self.x[j], self.u[j]]))
            prog.AddBoundingBoxConstraint(-self.torque_limit, self.torque_limit, self.u[j])
        select = np.eye(n)[self.constrained]
        for j in range(1, N + 1):
            # -bound <= x_c -/+ s <= bound, as two rows each
            xs = np.concatenate([self.x[j], self.slack[j - 1]])
            prog.AddLinearConstraint(np.hstack([select, -np.eye(len(bound))]), np.full(len(bound), -np.inf), bound,
                                     xs)
            prog.AddLinearConstraint(np.hstack([select, np.eye(len(bound))]), -bound, np.full(len(bound), np.inf),
                                     xs)
            prog.AddBoundingBoxConstraint(0, np.inf, self.slack[j - 1])
            prog.AddLinearCost(np.full(len(bound), s.slack_weight), 0.0, self.slack[j - 1])
            prog.AddQuadraticCost(2 * SLACK_QUADRATIC_FRACTION * s.slack_weight * np.eye(len(bound)),
                                  np.zeros(len(bound)), self.slack[j - 1], is_convex=True)
        self.traction = traction
        if traction is not None:
            # -F_max <= F_x x_j + F_u u_j -/+ t_j <= F_max, t_j >= 0, weighted as s_j (j = 0..N-1)
            F = np.hstack([traction.F_x, traction.F_u])
            F_max = np.full(len(F), float(traction.F_max))
            free = np.full(len(F), np.inf)
            self.traction_slack = [prog.NewContinuousVariables(len(F), f"t{j}") for j in range(N)]
            for j in range(N):
                xut = np.concatenate([self.x[j], self.u[j], self.traction_slack[j]])
                prog.AddLinearConstraint(np.hstack([F, -np.eye(len(F))]), -free, F_max, xut)
                prog.AddLinearConstraint(np.hstack([F, np.eye(len(F))]), -F_max, free, xut)
                prog.AddBoundingBoxConstraint(0, np.inf, self.traction_slack[j])
                prog.AddLinearCost(np.full(len(F), s.slack_weight), 0.0, self.traction_slack[j])
                prog.AddQuadraticCost(2 * SLACK_QUADRATIC_FRACTION * s.slack_weight * np.eye(len(F)),
                                      np.zeros(len(F)), self.traction_slack[j], is_convex=True)
        self.state_costs = [prog.AddQuadraticErrorCost(s.Q, np.zeros(n), self.x[j]) for j in range(N)]
        self.state_costs.append(prog.AddQuadraticErrorCost(self.P, np.zeros(n), self.x[N]))
        for j in range(N):
            prog.AddQuadraticCost(2 * s.R, np.zeros(m), self.u[j], is_convex=True)
        self._weights = [s.Q] * N + [self.P]
        self._u0_index = prog.FindDecisionVariableIndices(self.u[0])
        self._slack_index = np.concatenate([prog.FindDecisionVariableIndices(v) for v in self.slack])
        self._x_bar = np.zeros(n)
        # This is the sparse QP: Drake's OsqpSolver for "drake", else the OSQP workspace
        # (``make_problem`` gives the condensed DAQP one for "daqp").
        self.backend = "drake" if s.backend == "drake" else "osqp"
        if self.backend == "osqp":
            self._setup_osqp()
        else:
            self._setup_drake()

    # ------------------------------------------------------------ updates
    def _set_problem_data(self, x0, x_bar):
        """What changes every sample: the bounds on x_0 and the reference terms."""
        self.initial.evaluator().set_bounds(x0, x0)
        if not np.array_equal(x_bar, self._x_bar):
            for binding, W in zip(self.state_costs, self._weights):
                binding.evaluator().UpdateCoefficients(2 * W, -2 * W @ x_bar, x_bar @ W @ x_bar)
            self._x_bar = x_bar.copy()

    # ------------------------------------------------------------ drake backend
    def _setup_drake(self):
        import osqp  # Drake vendors the same OSQP major version: same status codes

        self._time_limit_status = int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED)
        self._solver = OsqpSolver()
        self._options = SolverOptions()
        sid = OsqpSolver.id()
        for name, value in (("eps_abs", self.settings.eps), ("eps_rel", self.settings.eps),
                            ("max_iter", self.settings.max_iter), ("polishing", 0), ("warm_starting", 1),
                            ("adaptive_rho_interval", 25), ("check_termination", self.settings.check_termination)):
            self._options.SetOption(sid, name, value)
        if self.settings.time_limit > 0:
            self._options.SetOption(sid, "time_limit", self.settings.time_limit)
        self._guess = None

    def _solve_drake(self):
        start = time.perf_counter()
        result = self._solver.Solve(self.prog, self._guess, self._options)
        elapsed = time.perf_counter() - start
        details = result.get_solver_details()
        z = result.GetSolution()
        ok = result.is_success() and np.all(np.isfinite(z))
        self._guess = z if ok else None
        timed_out = details.status_val == self._time_limit_status
        status = STATUS_SOLVED if ok else (STATUS_TIMEOUT if timed_out else STATUS_FAILED)
        return z, status, int(details.iter), elapsed

    # ------------------------------------------------------------ osqp backend
    def _setup_osqp(self):
        import osqp  # start-up: osqp loads only for the osqp backend

        P, q0, A, lo, hi, rows = _qp_matrices(self.prog)
        self._rows_x0 = rows[INITIAL_STATE]
        self._lo, self._hi = lo, hi
        # The linear cost is affine in the reference: q = q0 + G x_bar, with
        # G = -2 W on the rows of each state cost's variables.
        G = np.zeros((self.prog.num_vars(), NUM_STATES))
        for binding, W in zip(self.state_costs, self._weights):
            G[self.prog.FindDecisionVariableIndices(binding.variables())] = -2 * W
        q0 = q0 - G @ self._x_bar
        self._q0, self._G = q0, G
        self._osqp = osqp.OSQP()
        settings = dict(eps_abs=self.settings.eps, eps_rel=self.settings.eps, max_iter=self.settings.max_iter,
                        polishing=False, warm_starting=True, verbose=False, adaptive_rho_interval=25,
                        check_termination=self.settings.check_termination)
        if self.settings.time_limit > 0:
            settings["time_limit"] = self.settings.time_limit
        self._osqp.setup(P, q0, A, lo, hi, **settings)
        # osqp's Python solve()/update() wrap each call in checks and namespaces
        # (about 0.1 ms, as long as the solve itself); the real-time path calls
        # the workspace's extension object directly, with the bounds clipped to
        # OSQP's infinity as update() would.
        self._ext = getattr(self._osqp, "_solver", None)
        infinity = osqp.constant("OSQP_INFTY")
        self._lo, self._hi = np.maximum(lo, -infinity), np.minimum(hi, infinity)
        self._osqp_status = {int(osqp.SolverStatus.OSQP_SOLVED): STATUS_SOLVED,
                             int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE): STATUS_INACCURATE,
                             int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED): STATUS_TIMEOUT}
        self._osqp_x_bar = np.zeros(NUM_STATES)

    def _solve_osqp(self, x0, x_bar):
        self._lo[self._rows_x0] = x0
        self._hi[self._rows_x0] = x0
        q = None
        if not np.array_equal(x_bar, self._osqp_x_bar):
            q = self._q0 + self._G @ x_bar
            self._osqp_x_bar = x_bar.copy()
        # OSQP starts from its previous primal and dual iterates (warm_starting).
        start = time.perf_counter()
        if self._ext is not None:
            self._ext.update_data_vec(q=q, l=self._lo, u=self._hi)
            self._ext.solve()
            info, z = self._ext.info, self._ext.solution.x
        else:
            self._osqp.update(**({} if q is None else {"q": q}), l=self._lo, u=self._hi)
            result = self._osqp.solve(raise_error=False)
            info, z = result.info, result.x
        elapsed = time.perf_counter() - start
        status = self._osqp_status.get(int(info.status_val), STATUS_FAILED)
        if status > 0 and not np.all(np.isfinite(z)):
            status = STATUS_FAILED
        if status < 0:
            self._osqp.warm_start(x=np.zeros(self.prog.num_vars()), y=np.zeros(len(self._lo)))
        return z, status, int(info.iter), elapsed

    # ------------------------------------------------------------ public
    def lqr_input(self, x0, y_r) -> np.ndarray:
        """The fallback: -K (x_0 - x_bar), clipped to the torque limit."""
        u = -self.K @ (np.asarray(x0, dtype=float) - reference_state(y_r))
        return np.clip(u, -self.torque_limit, self.torque_limit)

    def solve(self, x0, y_r) -> MpcSolution:
        """First input of the MPC solution for state x0 and reference y_r = [x_r, alpha_r]."""
        x0 = np.asarray(x0, dtype=float)
        if x0.shape != (NUM_STATES,) or not np.all(np.isfinite(x0)):
            return MpcSolution(np.zeros(NUM_INPUTS), STATUS_FAILED, 0, 0.0, 0.0, True)
        x_bar = reference_state(y_r)
        if self.backend == "osqp":
            z, status, iterations, elapsed = self._solve_osqp(x0, x_bar)
        else:
            self._set_problem_data(x0, x_bar)
            z, status, iterations, elapsed = self._solve_drake()
        if status < 0:
            return MpcSolution(self.lqr_input(x0, y_r), status, iterations, elapsed, 0.0, True)
        u = np.clip(z[self._u0_index], -self.torque_limit, self.torque_limit)
        return MpcSolution(u, status, iterations, elapsed, float(np.max(z[self._slack_index], initial=0.0)), False)

    def qp_matrices(self, x0, y_r):
        """The QP of state x0 and reference y_r in OSQP form (P, q, A, l, u)."""
        self._set_problem_data(np.asarray(x0, dtype=float), reference_state(y_r))
        P, q, A, lo, hi, _ = _qp_matrices(self.prog)
        return P, q, A, lo, hi


def make_problem(A_d, B_d, torque_limit, settings: MpcSettings = MpcSettings(), traction=None):
    """The MPC QP of ``settings.backend``: the condensed DAQP one for "daqp",
    :class:`MpcProblem` (OSQP workspace or Drake's OsqpSolver) otherwise."""
    if settings.backend == "daqp":
        from twabr_drake.controllers.mpc.condensed import CondensedMpcProblem  # cycle: condensed.py imports this module

        return CondensedMpcProblem(A_d, B_d, torque_limit, settings, traction=traction)
    return MpcProblem(A_d, B_d, torque_limit, settings, traction=traction)
