"""An independent reference for the MPC tests: the uncondensed sparse QP of the
lab's MPC (eqs 31-36), states, inputs and slacks as variables, solved by Clarabel."""

import clarabel
import numpy as np
import scipy.linalg
import scipy.sparse as sparse

SLACK_QUADRATIC_FRACTION = 0.01  # the project's: rho s + 0.01 rho s^2 per slack


def riccati(A_d, B_d, Q, R):
    """The discrete Riccati solution and the LQR gain, closed form (scipy)."""
    S = scipy.linalg.solve_discrete_are(A_d, B_d, Q, R)
    K = np.linalg.solve(R + B_d.T @ S @ B_d, B_d.T @ S @ A_d)
    return S, K


def polish(P, q, A_eq, b_eq, A_le, b_le, z):
    """The interior-point solution made exact: on the inequality rows active at z
    (within a tolerance, tried from tight to loose), solve the KKT equations of the
    equality-constrained QP (numpy); keep the first such solution that is feasible
    with nonnegative multipliers (else z as it was)."""
    n = len(z)
    for active_tol in (1e-9, 1e-8, 1e-7, 1e-6):
        active = A_le @ z - b_le > -active_tol
        A = np.vstack([A_eq, A_le[active]])
        b = np.concatenate([b_eq, b_le[active]])
        kkt = np.block([[P, A.T], [A, np.zeros((len(A), len(A)))]])
        solution, *_ = np.linalg.lstsq(kkt, np.concatenate([-q, b]), rcond=None)
        z_exact, multipliers = solution[:n], solution[n:]
        feasible = np.all(A_le @ z_exact - b_le < 1e-8) and np.allclose(A_eq @ z_exact, b_eq, rtol=0, atol=1e-7)
        # P z + q + A' nu = 0: nu on the active rows of A z <= b are their multipliers, >= 0 at the optimum
        if feasible and np.all(multipliers[len(b_eq):] >= -1e-9):
            return z_exact
    return z


def sparse_mpc(A_d, B_d, x0, y_r, *, N, Q, R, P, T_max, theta_max, v_max, rho, traction=None, tol=1e-10):
    """Solve min sum_j (x_j - x_bar)' Q (x_j - x_bar) + u_j' R u_j + (x_N - x_bar)' P (x_N - x_bar)
    + rho 1's + 0.01 rho s's s.t. x_(j+1) = A_d x_j + B_d u_j, |u_j| <= T_max,
    |theta_j|, |v_j| <= bound + s_j (j = 1..N), s >= 0 [and |F_x x_j + F_u u_j| <= F_max + t_j,
    t >= 0 (j = 0..N-1)]. Returns (U (N, 2), S (N, 2), objective)."""
    n, m = B_d.shape
    x_bar = np.array([y_r[0], 0.0, y_r[1], 0.0, 0.0, 0.0])
    nx, nu, ns = n * (N + 1), m * N, 2 * N
    nt = 2 * N if traction is not None else 0
    nz = nx + nu + ns + nt
    ix = lambda j: slice(n * j, n * (j + 1))  # noqa: E731
    iu = lambda j: slice(nx + m * j, nx + m * (j + 1))  # noqa: E731
    is_ = lambda j: slice(nx + nu + 2 * j, nx + nu + 2 * (j + 1))  # noqa: E731
    it = lambda j: slice(nx + nu + ns + 2 * j, nx + nu + ns + 2 * (j + 1))  # noqa: E731
    Pz = np.zeros((nz, nz))
    q = np.zeros(nz)
    for j in range(N + 1):
        W = Q if j < N else P
        Pz[ix(j), ix(j)] = 2 * W
        q[ix(j)] = -2 * W @ x_bar
    for j in range(N):
        Pz[iu(j), iu(j)] = 2 * R
    for sl in [is_(j) for j in range(N)] + ([it(j) for j in range(N)] if nt else []):
        Pz[sl, sl] = 2 * SLACK_QUADRATIC_FRACTION * rho * np.eye(2)
        q[sl] = rho
    eq_rows, eq_rhs = [], []
    row = np.zeros((n, nz))
    row[:, ix(0)] = np.eye(n)
    eq_rows.append(row)
    eq_rhs.append(np.asarray(x0, float))
    for j in range(N):
        row = np.zeros((n, nz))
        row[:, ix(j + 1)] = np.eye(n)
        row[:, ix(j)] = -A_d
        row[:, iu(j)] = -B_d
        eq_rows.append(row)
        eq_rhs.append(np.zeros(n))
    le_rows, le_rhs = [], []
    for j in range(N):
        for sign in (1, -1):
            row = np.zeros((m, nz))
            row[:, iu(j)] = sign * np.eye(m)
            le_rows.append(row)
            le_rhs.append(np.full(m, T_max))
    select = np.eye(n)[[4, 1]]  # theta, v
    bound = np.array([theta_max, v_max])
    for j in range(1, N + 1):
        for sign in (1, -1):
            row = np.zeros((2, nz))
            row[:, ix(j)] = sign * select
            row[:, is_(j - 1)] = -np.eye(2)
            le_rows.append(row)
            le_rhs.append(bound)
        row = np.zeros((2, nz))
        row[:, is_(j - 1)] = -np.eye(2)
        le_rows.append(row)
        le_rhs.append(np.zeros(2))
    if nt:
        for j in range(N):
            for sign in (1, -1):
                row = np.zeros((2, nz))
                row[:, ix(j)] = sign * traction.F_x
                row[:, iu(j)] = sign * traction.F_u
                row[:, it(j)] = -np.eye(2)
                le_rows.append(row)
                le_rhs.append(np.full(2, traction.F_max))
            row = np.zeros((2, nz))
            row[:, it(j)] = -np.eye(2)
            le_rows.append(row)
            le_rhs.append(np.zeros(2))
    A_eq, A_le = np.vstack(eq_rows), np.vstack(le_rows)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = tol
    settings.max_iter = 500
    solver = clarabel.DefaultSolver(sparse.triu(sparse.csc_matrix(Pz), format="csc"), q,
                                    sparse.csc_matrix(np.vstack([A_eq, A_le])),
                                    np.concatenate(eq_rhs + le_rhs),
                                    [clarabel.ZeroConeT(len(A_eq)), clarabel.NonnegativeConeT(len(A_le))], settings)
    sol = solver.solve()
    assert str(sol.status) == "Solved", sol.status
    z = polish(Pz, q, A_eq, np.concatenate(eq_rhs), A_le, np.concatenate(le_rhs), np.array(sol.x))
    return z[nx:nx + nu].reshape(N, m), z[nx + nu:nx + nu + ns].reshape(N, 2), float(sol.obj_val)
