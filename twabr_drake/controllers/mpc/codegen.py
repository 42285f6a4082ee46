"""C emitter of the MPC: the condensed QP of :mod:`.condensed`, solved every sample by a
generated dual active-set solver (Goldfarb and Idnani, "A numerically stable dual method
for solving strictly convex quadratic programs", Math. Programming 27, 1983).

The QP is ``CondensedMpcProblem``'s, with its matrices: the decision V = [v_0 .. v_(N-1)]
(u_j = -K x~_j + v_j), the cost 1/2 V' H V + (F x~_0)' V, the rows
lo <= G V + E x~_0 + D x_bar <= hi, hard (the torque box) or soft (the state bounds and the
traction bound: a row violated by s costs rho s + c s^2, c = SLACK_QUADRATIC_FRACTION rho,
as DAQP's soft constraints there). In C each soft row gets a slack s_k >= 0, so the
solver works on z = [s; V] with the Hessian blkdiag(2 c I, H), strictly convex, and the
one-sided constraints n' z >= b:

* row i, lower side: g_i V (+ s_k) >= lo_i - E_i x~_0 - D_i x_bar;
* row i, upper side: -g_i V (+ s_k) >= -(hi_i - E_i x~_0 - D_i x_bar);
* s_k >= 0.

Goldfarb-Idnani starts from the unconstrained optimum and adds the most violated
constraint at a time, keeping the dual feasible (J = L^-T Q and the triangular R of the
active normals updated by Givens rotations). Here it starts with every s_k >= 0 active
(s = 0, multipliers rho: the optimum of that face, and dual feasible since rho > 0), at
V = -H^-1 F x~_0 (0 with P the Riccati solution: the LQR). The first input is
u_0 = v_0 - K x~_0, clipped to the torque limit; an iteration limit or an infeasible
problem (which the soft rows exclude) gives the LQR input -K x~_0 and a status bit,
as ``CondensedMpcProblem.solve`` falls back to ``lqr_input``. No warm start: every
sample is solved from the same start, so its solution does not depend on the past.
"""

from __future__ import annotations

import dataclasses
import importlib.util

import numpy as np

from twabr_drake.codegen.law import LawCode
from twabr_drake.controllers.mpc.problem import SLACK_QUADRATIC_FRACTION
from twabr_drake.controllers.registry import get_controller
from twabr_drake.errors import InputError

MAX_ITERATIONS_PER_CONSTRAINT = 3  # the iteration limit: this many per one-sided constraint, at least 50


def condensed_problem(design, params, options):
    """The loop's MPC QP condensed (``CondensedMpcProblem``: its settings and its traction
    bound, as the controller's ``make_system`` builds them, with the daqp backend)."""
    if importlib.util.find_spec("daqp") is None:
        raise InputError("MPC code generation reads the condensed QP of the daqp backend: pip install daqp")
    from twabr_drake.controllers.mpc.condensed import CondensedMpcProblem  # start-up: only for MPC code generation

    make_system = get_controller(options.controller).make_system
    try:
        options = dataclasses.replace(options, settings=dataclasses.replace(options.settings, backend="daqp"))
    except (InputError, TypeError):
        pass  # a settings type without the daqp backend: condensed below
    problem = make_system(params, design, options).problem
    if not isinstance(problem, CondensedMpcProblem):
        problem = CondensedMpcProblem(design.A_d, design.B_d, params.torque_limit, problem.settings,
                                      traction=getattr(problem, "traction", None))
    return problem


def emit_law(design, params, options, w) -> LawCode:
    """The law of an MPC design: its condensed QP's matrices and the solver."""
    p = condensed_problem(design, params, options)
    G, E, D, hi, soft = p._G, p._E, p._D, p._hi, p._soft
    H, F = p._H, p._F
    n_v, n_r = G.shape[1], G.shape[0]
    slack_of = np.full(n_r, -1, dtype=int)
    slack_of[soft] = np.arange(int(np.sum(soft)))
    n_s = int(np.sum(soft))
    n_z = n_s + n_v
    n_c = 2 * n_r + n_s
    rho = float(p.settings.slack_weight)
    c = SLACK_QUADRATIC_FRACTION * rho
    L = np.linalg.cholesky(H)  # H = L L'
    J0 = np.linalg.inv(L).T  # L^-T: H^-1 = J0 J0'
    f_zero = bool(p._f_is_zero)
    single = w.single
    tol = "2e-5f" if single else "1e-10"
    tiny = "1e-5f" if single else "1e-12"
    max_iter = max(50, MAX_ITERATIONS_PER_CONSTRAINT * n_c)
    slack_index = "{" + ", ".join(str(int(k)) for k in slack_of) + "}"
    index_type = "int16_t" if n_z < 32767 else "int32_t"
    parts = [
        f"/* MPC, horizon N = {p.settings.horizon}: the condensed QP of CondensedMpcProblem, {n_v} inputs V, "
        f"{n_r} rows ({n_s} soft), z = [s; V] of {n_z} numbers, {n_c} one-sided constraints. */",
        f"#define MPC_NV {n_v}",
        f"#define MPC_NR {n_r}",
        f"#define MPC_NS {n_s}",
        f"#define MPC_NZ {n_z}",
        f"#define MPC_NC {n_c}",
        f"#define MPC_MAX_ITER {max_iter}",
        f"#define MPC_TOL {tol}      /* a constraint counts as violated below -MPC_TOL (1 + |its bound|) */",
        f"#define MPC_TINY {tiny}     /* relative: a step direction or multiplier change below it is zero */",
        f"#define MPC_RHO {w.num(rho)}      /* linear weight of a slack */",
        f"#define MPC_INV_SQRT_2C {w.num(1 / np.sqrt(2 * c))}  /* 1 / sqrt(2 c), c = quadratic weight of a slack */",
        f"#define MPC_TORQUE_LIMIT {w.num(p.torque_limit)}",
        f"#define MPC_F_ZERO {1 if f_zero else 0}",
        w.const_matrix("MPC_G", G, "G: the rows' dependence on V"),
        w.const_matrix("MPC_E", E, "E: on x~_0 = x - x_bar"),
        w.const_matrix("MPC_D", D, "D: on x_bar"),
        w.const_vector("MPC_HI", hi, "the rows' bounds: -hi <= G V + E x~_0 + D x_bar <= hi"),
        f"/* the slack of each row, -1: a hard row */\nstatic const {index_type} MPC_SLACK[MPC_NR] = {slack_index};\n",
        w.const_matrix("MPC_J0", J0, "L^-T of the Cholesky factor H = L L' (H^-1 = J0 J0')"),
        w.const_matrix("MPC_K", p.K, "K: the LQR gain of the prediction's pre-stabilization and of the fallback"),
    ]
    if not f_zero:
        parts.append(w.const_matrix("MPC_F", F, "F: the cost's linear term F x~_0"))
    parts.append(_SOLVER.replace("twabr_sqrt", w.fn("sqrt")).replace("twabr_fabs", w.fn("fabs")))
    return LawCode("\n".join(parts), f"MPC (N = {p.settings.horizon}), condensed QP by a dual active-set solver")


_SOLVER = r"""
static twabr_real mpc_J[MPC_NZ][MPC_NZ];   /* J = L^-T Q */
static twabr_real mpc_R[MPC_NZ][MPC_NZ];   /* R[i][j], i <= j < q: J(:, 0:q)' N_active */
static twabr_real mpc_z[MPC_NZ];           /* z = [s; V] */
static twabr_real mpc_u[MPC_NZ + 1];       /* multipliers of the active constraints */
static twabr_real mpc_d[MPC_NZ], mpc_dir[MPC_NZ], mpc_r[MPC_NZ];
static twabr_real mpc_lo[MPC_NR], mpc_up[MPC_NR];
static int mpc_active[MPC_NZ];
static unsigned char mpc_is_active[MPC_NC];
static int mpc_q;

/* n_c' v for constraint c (0 <= c < NR: lower side of row c; NR <= c < 2 NR: upper side; then s_k >= 0) */
static twabr_real mpc_dot(int c, const twabr_real *v)
{
    int k, row;
    twabr_real acc = 0, sign = 1;
    if (c >= 2 * MPC_NR) return v[c - 2 * MPC_NR];
    row = c < MPC_NR ? c : c - MPC_NR;
    if (c >= MPC_NR) sign = -1;
    for (k = 0; k < MPC_NV; ++k) acc += MPC_G[row][k] * v[MPC_NS + k];
    acc *= sign;
    if (MPC_SLACK[row] >= 0) acc += v[MPC_SLACK[row]];
    return acc;
}

static twabr_real mpc_bound(int c)
{
    if (c >= 2 * MPC_NR) return 0;
    return c < MPC_NR ? mpc_lo[c] : -mpc_up[c - MPC_NR];
}

/* d = J' n_c */
static void mpc_project(int c)
{
    int i, j, row;
    twabr_real sign;
    if (c >= 2 * MPC_NR) {
        for (j = 0; j < MPC_NZ; ++j) mpc_d[j] = mpc_J[c - 2 * MPC_NR][j];
        return;
    }
    row = c < MPC_NR ? c : c - MPC_NR;
    sign = c < MPC_NR ? 1 : -1;
    for (j = 0; j < MPC_NZ; ++j) {
        twabr_real acc = 0;
        for (i = 0; i < MPC_NV; ++i) acc += MPC_G[row][i] * mpc_J[MPC_NS + i][j];
        acc *= sign;
        if (MPC_SLACK[row] >= 0) acc += mpc_J[MPC_SLACK[row]][j];
        mpc_d[j] = acc;
    }
}

/* sqrt(a^2 + b^2) without overflow or underflow (a, b not both zero) */
static twabr_real mpc_hypot(twabr_real a, twabr_real b)
{
    twabr_real x = twabr_fabs(a), y = twabr_fabs(b), t;
    if (x < y) { t = x; x = y; y = t; }
    t = y / x;
    return x * twabr_sqrt(1 + t * t);
}

static void mpc_rotate_columns(int a, int b, twabr_real c, twabr_real s)
{
    int i;
    for (i = 0; i < MPC_NZ; ++i) {
        twabr_real x = mpc_J[i][a], y = mpc_J[i][b];
        mpc_J[i][a] = c * x + s * y;
        mpc_J[i][b] = -s * x + c * y;
    }
}

static void mpc_add(int c, twabr_real multiplier)
{
    int j, i, q = mpc_q;
    for (j = MPC_NZ - 1; j > q; --j) {
        twabr_real a = mpc_d[j - 1], b = mpc_d[j], h, cs, sn;
        if (b == 0) continue;
        h = mpc_hypot(a, b);
        cs = a / h;
        sn = b / h;
        mpc_d[j - 1] = h;
        mpc_d[j] = 0;
        mpc_rotate_columns(j - 1, j, cs, sn);
    }
    for (i = 0; i <= q; ++i) mpc_R[i][q] = mpc_d[i];
    mpc_active[q] = c;
    mpc_u[q] = multiplier;
    mpc_is_active[c] = 1;
    mpc_q = q + 1;
}

static void mpc_drop(int l)
{
    int i, j, k, q = mpc_q;
    mpc_is_active[mpc_active[l]] = 0;
    for (j = l; j < q - 1; ++j) {
        mpc_active[j] = mpc_active[j + 1];
        mpc_u[j] = mpc_u[j + 1];
        for (i = 0; i <= j + 1; ++i) mpc_R[i][j] = mpc_R[i][j + 1];
    }
    for (j = l; j < q - 1; ++j) {
        twabr_real a = mpc_R[j][j], b = mpc_R[j + 1][j], h, cs, sn;
        if (b == 0) continue;
        h = mpc_hypot(a, b);
        cs = a / h;
        sn = b / h;
        for (k = j; k < q - 1; ++k) {
            twabr_real x = mpc_R[j][k], y = mpc_R[j + 1][k];
            mpc_R[j][k] = cs * x + sn * y;
            mpc_R[j + 1][k] = -sn * x + cs * y;
        }
        mpc_rotate_columns(j, j + 1, cs, sn);
    }
    mpc_q = q - 1;
}

/* The QP of dx = x - x_bar; V[0:2] into v0. Returns 0, or a TWABR_STATUS_QP_* bit. */
static uint32_t mpc_solve(const twabr_real dx[6], const twabr_real xbar[6], twabr_real v0[2])
{
    int i, j, k, iter = 0;
    for (i = 0; i < MPC_NR; ++i) {
        twabr_real off = 0;
        for (k = 0; k < 6; ++k) off += MPC_E[i][k] * dx[k];
        for (k = 0; k < 6; ++k) off += MPC_D[i][k] * xbar[k];
        mpc_lo[i] = -MPC_HI[i] - off;
        mpc_up[i] = MPC_HI[i] - off;
    }
    for (i = 0; i < MPC_NZ; ++i)
        for (j = 0; j < MPC_NZ; ++j) mpc_J[i][j] = 0;
    for (i = 0; i < MPC_NS; ++i) mpc_J[i][i] = MPC_INV_SQRT_2C;
    for (i = 0; i < MPC_NV; ++i)
        for (j = 0; j < MPC_NV; ++j) mpc_J[MPC_NS + i][MPC_NS + j] = MPC_J0[i][j];
    for (i = 0; i < MPC_NZ; ++i) mpc_z[i] = 0;
#if !MPC_F_ZERO
    {   /* V = -H^-1 F dx = -J0 J0' F dx */
        twabr_real f[MPC_NV], g[MPC_NV];
        for (i = 0; i < MPC_NV; ++i) {
            f[i] = 0;
            for (k = 0; k < 6; ++k) f[i] += MPC_F[i][k] * dx[k];
        }
        for (j = 0; j < MPC_NV; ++j) {
            g[j] = 0;
            for (i = 0; i < MPC_NV; ++i) g[j] += MPC_J0[i][j] * f[i];
        }
        for (i = 0; i < MPC_NV; ++i) {
            twabr_real acc = 0;
            for (j = 0; j < MPC_NV; ++j) acc += MPC_J0[i][j] * g[j];
            mpc_z[MPC_NS + i] = -acc;
        }
    }
#endif
    for (i = 0; i < MPC_NC; ++i) mpc_is_active[i] = 0;
    mpc_q = 0;
    for (i = 0; i < MPC_NS; ++i) {   /* s >= 0 active: R = I / sqrt(2c), multipliers rho */
        for (j = 0; j < MPC_NS; ++j) mpc_R[j][i] = 0;
        mpc_R[i][i] = MPC_INV_SQRT_2C;
        mpc_active[i] = 2 * MPC_NR + i;
        mpc_is_active[2 * MPC_NR + i] = 1;
        mpc_u[i] = MPC_RHO;
    }
    mpc_q = MPC_NS;
    for (;;) {
        int p = -1;
        twabr_real worst = 0, up = 0;
        for (i = 0; i < MPC_NC; ++i) {
            twabr_real slack, b;
            if (mpc_is_active[i]) continue;
            b = mpc_bound(i);
            slack = mpc_dot(i, mpc_z) - b;
            if (slack < -MPC_TOL * (1 + twabr_fabs(b)) && slack < worst) {
                worst = slack;
                p = i;
            }
        }
        if (p < 0) break;   /* every constraint holds: optimal */
        for (;;) {
            twabr_real t1 = 0, t2 = 0, t, zn, slack, dd = 0, rmax = 0;
            int l = -1, have_t1 = 0, have_t2 = 0;
            if (++iter > MPC_MAX_ITER) return TWABR_STATUS_QP_LIMIT;
            slack = mpc_dot(p, mpc_z) - mpc_bound(p);
            mpc_project(p);
            for (i = 0; i < MPC_NZ; ++i) {
                twabr_real acc = 0;
                for (k = mpc_q; k < MPC_NZ; ++k) acc += mpc_J[i][k] * mpc_d[k];
                mpc_dir[i] = acc;
            }
            for (i = mpc_q - 1; i >= 0; --i) {   /* r = R^-1 d(0:q) */
                twabr_real acc = mpc_d[i];
                for (k = i + 1; k < mpc_q; ++k) acc -= mpc_R[i][k] * mpc_r[k];
                mpc_r[i] = acc / mpc_R[i][i];
            }
            for (i = 0; i < MPC_NZ; ++i) dd += mpc_d[i] * mpc_d[i];   /* n' H^-1 n */
            for (i = 0; i < mpc_q; ++i) if (twabr_fabs(mpc_r[i]) > rmax) rmax = twabr_fabs(mpc_r[i]);
            for (i = 0; i < mpc_q; ++i) {
                if (mpc_r[i] > MPC_TINY * rmax && (!have_t1 || mpc_u[i] / mpc_r[i] < t1)) {
                    t1 = mpc_u[i] / mpc_r[i];
                    l = i;
                    have_t1 = 1;
                }
            }
            zn = mpc_dot(p, mpc_dir);
            if (zn > MPC_TINY * dd) {
                t2 = -slack / zn;
                have_t2 = 1;
            }
            if (!have_t1 && !have_t2) return TWABR_STATUS_QP_FAILED;
            if (!have_t2) {   /* a step in the dual only */
                for (i = 0; i < mpc_q; ++i) mpc_u[i] -= t1 * mpc_r[i];
                up += t1;
                mpc_drop(l);
                continue;
            }
            t = (have_t1 && t1 < t2) ? t1 : t2;
            for (i = 0; i < MPC_NZ; ++i) mpc_z[i] += t * mpc_dir[i];
            for (i = 0; i < mpc_q; ++i) mpc_u[i] -= t * mpc_r[i];
            up += t;
            if (t == t2) {   /* a full step: p joins the active set */
                mpc_add(p, up);
                break;
            }
            mpc_drop(l);
        }
    }
    v0[0] = mpc_z[MPC_NS];
    v0[1] = mpc_z[MPC_NS + 1];
    return 0;
}

static void law_reset(void) {}

static void law_step(const twabr_real x[6], const twabr_real r[2], twabr_real u[2])
{
    int i, j;
    uint32_t status;
    twabr_real xbar[6] = {0, 0, 0, 0, 0, 0}, dx[6], v0[2] = {0, 0};
    xbar[0] = r[0];
    xbar[2] = r[1];
    for (i = 0; i < 6; ++i) dx[i] = x[i] - xbar[i];
    status = mpc_solve(dx, xbar, v0);
    for (i = 0; i < 2; ++i) {
        twabr_real kx = 0;
        for (j = 0; j < 6; ++j) kx += MPC_K[i][j] * dx[j];
        u[i] = status ? -kx : v0[i] - kx;   /* the fallback: the LQR input */
        if (u[i] > MPC_TORQUE_LIMIT) u[i] = MPC_TORQUE_LIMIT;
        else if (u[i] < -MPC_TORQUE_LIMIT) u[i] = -MPC_TORQUE_LIMIT;
    }
    law_status |= status;
}
"""
