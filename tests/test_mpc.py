"""MPC (lab 4.2): LQR equivalence, an independent dense QP, closed loop, faults."""

import json

import clarabel
import numpy as np
import pytest
import scipy.sparse as sparse
from pydrake.systems.controllers import DiscreteTimeLinearQuadraticRegulator

from conftest import run_cli
from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.lqr import DEFAULT_Q, DEFAULT_R, design_lqr
from twabr_drake.controllers.mpc import (STATUS_FAILED, STATUS_SOLVED, STATUS_TIMEOUT, MpcProblem, MpcSettings,
                                         reference_state, settings_from_dict)
from twabr_drake.controllers.mpc import FALLBACK, STATUS
from twabr_drake.model.plant import ALPHA, THETA, V, X
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop


@pytest.fixture(scope="module")
def model(params):
    A, B = linearize(params)
    A_d, B_d = discretize(A, B, params.sample_time)
    return A_d, B_d


def dense_mpc_first_input(A_d, B_d, P, s: MpcSettings, T_max, x0, y_r):
    """The same MPC, condensed to the inputs and slacks and solved by Clarabel."""
    n, m, N = 6, 2, s.horizon
    x_bar = reference_state(y_r)
    # x_j = Phi_j x0 + Gamma_j U
    Phi = [np.linalg.matrix_power(A_d, j) for j in range(N + 1)]
    Gamma = [np.zeros((n, m * N)) for _ in range(N + 1)]
    for j in range(1, N + 1):
        for i in range(j):
            Gamma[j][:, m * i:m * (i + 1)] = Phi[j - 1 - i] @ B_d
    nc = 2  # soft bounds on theta and v
    nw = m * N + nc * N
    H = np.zeros((nw, nw))
    f = np.zeros(nw)
    for j in range(N + 1):
        W = s.Q if j < N else P
        G = np.zeros((n, nw))
        G[:, :m * N] = Gamma[j]
        r = Phi[j] @ x0 - x_bar
        H += 2 * G.T @ W @ G
        f += 2 * G.T @ W @ r
    for j in range(N):
        H[m * j:m * (j + 1), m * j:m * (j + 1)] += 2 * s.R
    H[m * N:, m * N:] += 2 * s.slack_weight / 100 * np.eye(nc * N)
    f[m * N:] += s.slack_weight
    rows, rhs = [], []
    I_u = np.eye(nw)[:m * N]
    rows += [I_u, -I_u]
    rhs += [np.full(m * N, T_max)] * 2
    bound = np.array([s.theta_max, s.v_max])
    for j in range(1, N + 1):
        Sel = np.zeros((nc, nw))
        Sel[:, :m * N] = Gamma[j][[THETA, V]]
        slack = np.zeros((nc, nw))
        slack[:, m * N + nc * (j - 1): m * N + nc * j] = np.eye(nc)
        c = (Phi[j] @ x0)[[THETA, V]]
        rows += [Sel - slack, -Sel - slack, -slack]
        rhs += [bound - c, bound + c, np.zeros(nc)]
    G_all, h_all = np.vstack(rows), np.concatenate(rhs)
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-10
    solver = clarabel.DefaultSolver(sparse.triu(sparse.csc_matrix(H), format="csc"), f,
                                    sparse.csc_matrix(G_all), h_all, [clarabel.NonnegativeConeT(len(h_all))],
                                    settings)
    sol = solver.solve()
    assert str(sol.status) == "Solved"
    return np.array(sol.x[:m])


@pytest.mark.parametrize("backend", ["osqp", "drake"])
def test_unconstrained_mpc_is_the_lqr(model, params, backend):
    A_d, B_d = model
    K, _ = DiscreteTimeLinearQuadraticRegulator(A_d, B_d, DEFAULT_Q, DEFAULT_R)
    mpc = MpcProblem(A_d, B_d, params.torque_limit, MpcSettings(backend=backend))
    rng = np.random.default_rng(1)
    for _ in range(5):
        x0 = rng.normal(0, 1, 6) * [0.02, 0.05, 0.02, 0.1, 0.01, 0.05]
        y_r = rng.normal(0, 0.01, 2)
        sol = mpc.solve(x0, y_r)
        assert sol.status == STATUS_SOLVED and sol.max_slack < 1e-6
        u_lqr = -K @ (x0 - reference_state(y_r))
        assert np.max(np.abs(u_lqr)) < params.torque_limit  # no constraint active
        np.testing.assert_allclose(sol.u, u_lqr, atol=1e-5)


def test_random_states_match_an_independent_dense_qp(model, params):
    A_d, B_d = model
    s = MpcSettings(horizon=15)
    problems = {b: MpcProblem(A_d, B_d, params.torque_limit, MpcSettings(horizon=15, backend=b))
                for b in ("osqp", "drake")}
    _, P = design_lqr(A_d, B_d, s.Q, s.R)
    rng = np.random.default_rng(7)
    active = 0
    for _ in range(12):
        x0 = rng.normal(0, 1, 6) * [0.1, 0.5, 0.3, 1.0, 0.15, 1.0]
        y_r = rng.normal(0, 0.3, 2)
        u_ref = dense_mpc_first_input(A_d, B_d, P, s, params.torque_limit, x0, y_r)
        active += np.any(np.abs(u_ref) > params.torque_limit - 1e-6)
        for backend, mpc in problems.items():
            sol = mpc.solve(x0, y_r)
            assert sol.status > 0, backend
            np.testing.assert_allclose(sol.u, u_ref, atol=1e-4, err_msg=backend)
    assert active >= 3  # the test exercises the input constraints


def test_backends_agree(model, params):
    A_d, B_d = model
    a = MpcProblem(A_d, B_d, params.torque_limit, MpcSettings(backend="osqp"))
    b = MpcProblem(A_d, B_d, params.torque_limit, MpcSettings(backend="drake"))
    rng = np.random.default_rng(3)
    for _ in range(10):
        x0 = rng.normal(0, 1, 6) * [0.1, 0.3, 0.2, 0.5, 0.2, 0.5]
        np.testing.assert_allclose(a.solve(x0, (0.5, 0.3)).u, b.solve(x0, (0.5, 0.3)).u, atol=1e-4)


def test_infeasible_start_gives_a_finite_command_and_a_slack(model, params):
    A_d, B_d = model
    for backend in ("osqp", "drake"):
        mpc = MpcProblem(A_d, B_d, params.torque_limit, MpcSettings(backend=backend))
        x0 = np.zeros(6)
        x0[THETA] = 0.6  # beyond theta_max = 0.35: no input keeps the bound
        sol = mpc.solve(x0, (0.0, 0.0))
        assert np.all(np.isfinite(sol.u)) and np.all(np.abs(sol.u) <= params.torque_limit)
        assert sol.status > 0 and not sol.fallback
        assert sol.max_slack > 0.1


@pytest.mark.parametrize("backend", ["osqp", "drake"])
def test_solver_failure_and_time_out_fall_back_to_clipped_lqr(model, params, backend):
    A_d, B_d = model
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.2, 0.0])
    for settings, expected in ((MpcSettings(max_iter=1, check_termination=1, backend=backend), STATUS_FAILED),
                               (MpcSettings(time_limit=1e-9, backend=backend), STATUS_TIMEOUT)):
        mpc = MpcProblem(A_d, B_d, params.torque_limit, settings)
        sol = mpc.solve(x0, (0.0, 0.0))
        assert sol.fallback and sol.status == expected
        np.testing.assert_allclose(sol.u, np.clip(-mpc.K @ x0, -0.4, 0.4))
    nan = mpc.solve(np.full(6, np.nan), (0.0, 0.0))
    assert nan.fallback and np.all(nan.u == 0)


@pytest.mark.parametrize("changes, message", [
    (dict(horizon=0), "horizon must be an integer in"),
    (dict(horizon=2.5), "horizon must be an integer in"),
    (dict(backend="cvx"), "backend must be one of"),
    (dict(theta_max=-0.1), "theta_max must be a finite number > 0"),
    (dict(R=np.zeros((2, 2))), "R must be symmetric positive definite"),
])
def test_bad_settings(changes, message):
    with pytest.raises(ValueError, match=message):
        MpcSettings(**changes)


def test_unknown_setting():
    with pytest.raises(ValueError, match=r"unknown MPC setting\(s\) \['horizont'\]"):
        settings_from_dict({"horizont": 10})


# Fast weights: pole placement or LQR with the same closed-loop speed saturate and fall.
FAST_Q = np.diag(1 / np.array([0.02, 0.5, 0.1, 1.0, 0.05, 1.0]) ** 2)
STEP = (1.0, np.pi / 2)


@pytest.fixture(scope="module")
def fast_runs(params, model):
    A_d, B_d = model
    K, _ = design_lqr(A_d, B_d, FAST_Q, DEFAULT_R)
    poles = tuple(np.log(np.linalg.eigvals(A_d - B_d @ K).astype(complex)) / params.sample_time)
    pole = simulate_closed_loop(params, LoopOptions("pole", poles=poles), 0.0, STEP, 10.0)
    # the lab's MPC (no traction bound: this plant rolls without slip whatever the torque)
    mpc = simulate_closed_loop(params, LoopOptions("mpc", mpc={"Q": FAST_Q, "friction": 0.0}), 0.0, STEP, 10.0)
    return pole, mpc


def test_closed_loop_mpc_keeps_the_bounds_where_pole_placement_saturates(fast_runs, params):
    pole, mpc = fast_runs
    theta_max = MpcSettings().theta_max
    assert pole.metrics["saturated_fraction"] > 0.2
    assert pole.metrics["max_abs_theta"] > theta_max + 0.2
    m = mpc.metrics
    assert not m["fell"]
    assert np.max(np.abs(mpc.logs["torque"])) <= params.torque_limit + 1e-12
    assert np.max(np.abs(mpc.logs["command"])) <= params.torque_limit + 1e-9  # MPC itself respects it
    assert m["max_abs_theta"] <= theta_max + 0.03  # within the bound, up to the slack
    s = mpc.logs["state"]
    assert abs(s[X, -1] - 1.0) < 1e-3 and abs(s[ALPHA, -1] - np.pi / 2) < 1e-3
    # Hard samples (bounds active, penalty dominant) may hit OSQP's iteration
    # limit: then the clipped LQR input is used, and the status port says so.
    status = mpc.logs["status"][:, 1:]
    fallbacks = status[FALLBACK] == 1
    assert np.array_equal(fallbacks, status[STATUS] < 0)
    assert fallbacks.sum() <= mpc.extra["mpc_fallbacks"] <= 0.01 * status.shape[1]


@pytest.mark.parametrize("backend", ["osqp", "drake"])
def test_closed_loop_default_mpc_tracks_the_step_with_the_observer(params, backend):
    r = simulate_closed_loop(params, LoopOptions("mpc", use_observer=True, mpc={"backend": backend}), 0.1,
                             STEP, 10.0)
    assert not r.metrics["fell"]
    assert abs(r.metrics["final_error"][0]) < 1e-3 and abs(r.metrics["final_error"][1]) < 1e-3
    assert "estimate" in r.logs


def test_closed_loop_from_beyond_the_theta_bound(params):
    # settles in 4.75 s (3.8 s without the traction bound, whose 2.6 N per tyre the recovery respects)
    r = simulate_closed_loop(params, LoopOptions("mpc"), theta0=0.5, duration=6.0)
    assert not r.metrics["fell"] and r.extra["mpc_max_slack"] > 0.1
    assert r.extra["mpc_fallbacks"] == 0 and abs(r.metrics["final_error"][2]) < 1e-3


def test_cli_simulate_mpc_json():
    out = json.loads(run_cli("simulate", "--controller", "mpc", "--horizon", 15, "--ref-x", 1, "--ref-alpha",
                             np.pi / 2, "--json", check=True).stdout)
    for key in ("controller", "t_final", "settling_time", "overshoot_x", "final_error", "max_abs_theta",
                "max_abs_torque", "saturated_fraction", "fell", "K", "N", "mpc_solve_time_median_s",
                "mpc_solve_time_max_s", "mpc_iterations_median", "mpc_fallbacks"):
        assert key in out
    assert out["controller"] == "mpc" and out["mpc_horizon"] == 15 and out["mpc_fallbacks"] == 0
    assert abs(out["final_error"][0]) < 1e-3 and out["max_abs_torque"] <= 0.4
    # wall clock: the median solve within the 10 ms period (30x margin for a busy machine);
    # the worst of ~1000 solves is one preemption away from anything, so it is not bounded here
    assert 0 < out["mpc_solve_time_median_s"] <= out["mpc_solve_time_max_s"] and out["mpc_solve_time_median_s"] < 0.01


def test_cli_bad_horizon():
    proc = run_cli("simulate", "--controller", "mpc", "--horizon", "0")
    assert proc.returncode == 2 and "--horizon must be in [1, 500]" in proc.stderr


def test_latency_benchmark_runs_and_reports_its_keys():
    import subprocess
    import sys

    from conftest import REPO

    proc = subprocess.run([sys.executable, str(REPO / "benchmarks" / "mpc_latency.py"), "--json", "--horizons", "10",
                           "--duration", "1"], capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    (row,) = out["results"]
    for key in ("N", "osqp_median_s", "osqp_p99_s", "drake_median_s", "plain_osqp_median_s", "ratio_osqp_to_plain"):
        assert key in row
    assert row["N"] == 10 and row["samples"] == 101
    assert 0 < row["plain_osqp_median_s"] and row["ratio_osqp_to_plain"] == pytest.approx(
        row["osqp_median_s"] / row["plain_osqp_median_s"])
    assert out["closed_loop"]["realtime_factor"] > 0
