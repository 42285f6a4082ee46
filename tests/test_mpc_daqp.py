"""The condensed MPC solved by DAQP (issue 21): against an independent sparse QP
(Clarabel), the LQR in closed form, the osqp backend over a closed loop with active
bounds; the traction bound against Newton's laws and on the contact plant."""

import numpy as np
import pytest

pytest.importorskip("daqp")

from mpc_reference_qp import riccati, sparse_mpc  # noqa: E402
from twabr_drake.analysis.linearize import linearize  # noqa: E402
from twabr_drake.controllers.mpc.condensed import CondensedMpcProblem, prediction_matrices  # noqa: E402
from twabr_drake.controllers.mpc import (STATUS_FAILED, STATUS_SOLVED, STATUS_TIMEOUT, MpcProblem,  # noqa: E402
                                         MpcSettings, reference_state)
from twabr_drake.model.params import load_params  # noqa: E402
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, THETA, THETA_DOT, V  # noqa: E402
from twabr_drake.model.traction import TRACTION_USABLE_FRACTION, traction_bound, traction_model  # noqa: E402
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop  # noqa: E402


@pytest.fixture(scope="module")
def model(params):
    from twabr_drake.analysis.discretize import discretize

    A, B = linearize(params)
    A_d, B_d = discretize(A, B, params.sample_time)
    return A, B, A_d, B_d


def input_sequence(problem, x0, y_r):
    """u_0..u_(N-1) of the last solve, from its V by the prediction u_j = v_j - K (x_j - x_bar)
    (the model's own recursion, not the condensed matrices)."""
    m = problem.B_d.shape[1]
    x = np.asarray(x0, float) - reference_state(y_r)
    U = []
    for j in range(problem.settings.horizon):
        u = problem.last_solution[m * j:m * (j + 1)] - problem.K @ x
        U.append(u)
        x = problem.A_d @ x + problem.B_d @ u
    return np.array(U)


def predicted_tilt(problem, x0, y_r):
    x = np.asarray(x0, float) - reference_state(y_r)
    tilt = []
    for u in input_sequence(problem, x0, y_r):
        x = problem.A_d @ x + problem.B_d @ u
        tilt.append(x[THETA])
    return np.array(tilt)


def wheel_forces(problem, traction, x0, y_r):
    """The predicted ground forces F_x x_j + F_u u_j, j = 0..N-1."""
    x = np.asarray(x0, float).copy()
    forces = []
    for u in input_sequence(problem, x0, y_r):
        forces.append(traction.F_x @ x + traction.F_u @ u)
        x = problem.A_d @ x + problem.B_d @ u
    return np.array(forces)


@pytest.mark.parametrize("horizon, with_traction", [(5, False), (20, False), (20, True)])
def test_condensed_optimum_equals_the_sparse_qp(model, params, horizon, with_traction):
    """The whole input sequence, the slacks' cost and the optimum against the
    uncondensed QP (states, inputs, slacks as variables) solved by Clarabel."""
    A, B, A_d, B_d = model
    s = MpcSettings(horizon=horizon, theta_max=0.15)
    traction = traction_bound(params, A, B) if with_traction else None
    mpc = CondensedMpcProblem(A_d, B_d, params.torque_limit, s, traction=traction)
    S, _ = riccati(A_d, B_d, s.Q, s.R)
    rng = np.random.default_rng(11)
    active_torque = active_tilt = active_traction = slack = 0
    for _ in range(15):
        x0 = rng.normal(0, 1, 6) * [0.1, 0.5, 0.3, 1.0, 0.15, 1.0]
        y_r = rng.normal(0, 0.3, 2)
        sol = mpc.solve(x0, y_r)
        assert sol.status == STATUS_SOLVED and not sol.fallback
        U_ref, S_ref, _ = sparse_mpc(A_d, B_d, x0, y_r, N=horizon, Q=s.Q, R=s.R, P=S, T_max=params.torque_limit,
                                     theta_max=s.theta_max, v_max=s.v_max, rho=s.slack_weight, traction=traction)
        U = input_sequence(mpc, x0, y_r)
        np.testing.assert_allclose(U, U_ref, atol=1e-6)
        np.testing.assert_allclose(sol.u, U_ref[0], atol=1e-6)
        assert sol.max_slack == pytest.approx(S_ref.max(), abs=1e-6)
        active_torque += np.any(np.abs(U_ref) > params.torque_limit - 1e-6)
        active_tilt += np.any(np.abs(predicted_tilt(mpc, x0, y_r)) > s.theta_max - 1e-6)
        slack += S_ref.max() > 1e-3
        if traction is not None:
            active_traction += np.any(np.abs(wheel_forces(mpc, traction, x0, y_r)) > traction.F_max - 1e-6)
    # the bounds take part (with the traction bound, it binds before the torque box)
    assert active_tilt >= 3 and slack >= 1
    assert active_traction >= 3 if traction is not None else active_torque >= 3


def test_unconstrained_mpc_is_the_lqr_closed_form(model, params):
    """No bound active: u = -K (x - x_bar), K = (R + B'SB)^-1 B'SA from scipy's Riccati solution."""
    _, _, A_d, B_d = model
    s = MpcSettings()
    _, K = riccati(A_d, B_d, s.Q, s.R)
    mpc = CondensedMpcProblem(A_d, B_d, params.torque_limit, s)
    rng = np.random.default_rng(1)
    for _ in range(5):
        x0 = rng.normal(0, 1, 6) * [0.02, 0.05, 0.02, 0.1, 0.01, 0.05]
        y_r = rng.normal(0, 0.01, 2)
        u_lqr = -K @ (x0 - reference_state(y_r))
        assert np.max(np.abs(u_lqr)) < params.torque_limit
        sol = mpc.solve(x0, y_r)
        assert sol.status == STATUS_SOLVED and sol.max_slack == 0
        np.testing.assert_allclose(sol.u, u_lqr, atol=1e-9)


def test_prediction_matrices_follow_the_model(model, params):
    """x_j = Phi_j x_0 + Gamma_j V against stepping the pre-stabilized model."""
    _, _, A_d, B_d = model
    _, K = riccati(A_d, B_d, np.eye(6), np.eye(2))
    N = 7
    Phi, Gamma, Mu, Nu = prediction_matrices(A_d, B_d, K, N)
    rng = np.random.default_rng(4)
    x0, Vs = rng.normal(size=6), rng.normal(size=2 * N)
    x = x0
    for j in range(N):
        np.testing.assert_allclose(Phi[j] @ x0 + Gamma[j] @ Vs, x, atol=1e-12)
        u = Vs[2 * j:2 * j + 2] - K @ x
        np.testing.assert_allclose(Mu[j] @ Vs + Nu[j] @ x0, u, atol=1e-12)
        x = A_d @ x + B_d @ u


def test_closed_loop_torques_equal_the_osqp_backend_with_active_bounds(params):
    """A closed loop from 0.3 rad with a 0.2 rad tilt bound and the 1 m / pi/2 step:
    the torque box and the tilt bound are both active; replaying every sample's
    state through both backends (each warm-started along the run), the torques
    agree to 1e-4 N m. OSQP at eps 1e-8 (at its default 1e-6 it is itself off by
    up to 8e-4 N m against Clarabel on such a run)."""
    mpc = {"theta_max": 0.2, "eps": 1e-8, "max_iter": 20000}
    ref = (1.0, np.pi / 2)
    run = simulate_closed_loop(params, LoopOptions("mpc", mpc=mpc), 0.3, ref, 3.0)
    assert not run.metrics["fell"]
    d, s = run.design, MpcSettings(**mpc)
    osqp_backend = MpcProblem(d.A_d, d.B_d, params.torque_limit, s)
    daqp_backend = CondensedMpcProblem(d.A_d, d.B_d, params.torque_limit, s)
    worst, saturated, tilt_bound, iterations = 0.0, 0, 0, []
    for x in run.logs["state"].T:
        a, b = daqp_backend.solve(x, ref), osqp_backend.solve(x, ref)
        assert a.status == STATUS_SOLVED and b.status == STATUS_SOLVED
        worst = max(worst, float(np.max(np.abs(a.u - b.u))))
        saturated += np.any(np.abs(a.u) >= params.torque_limit - 1e-9)
        tilt_bound += np.max(np.abs(predicted_tilt(daqp_backend, x, ref))) >= s.theta_max - 1e-6
        iterations.append(a.iterations)
    print(f"daqp vs osqp over {len(iterations)} samples: max |du| = {worst:.2g} N m; torque at the limit in "
          f"{saturated} samples, tilt bound reached in {tilt_bound}; DAQP iterations median "
          f"{np.median(iterations):g}, max {max(iterations)}")
    assert worst < 1e-4
    assert saturated >= 3 and tilt_bound >= 10
    assert np.median(iterations) <= 1  # warm-started from the last active set


def test_infeasible_start_gives_the_slack_osqp_gives(model, params):
    _, _, A_d, B_d = model
    x0 = np.zeros(6)
    x0[THETA] = 0.6  # beyond theta_max = 0.35
    a = CondensedMpcProblem(A_d, B_d, params.torque_limit).solve(x0, (0.0, 0.0))
    b = MpcProblem(A_d, B_d, params.torque_limit, MpcSettings(eps=1e-8, max_iter=20000)).solve(x0, (0.0, 0.0))
    assert a.status == STATUS_SOLVED and not a.fallback and a.max_slack > 0.1
    assert a.max_slack == pytest.approx(b.max_slack, abs=1e-5)
    np.testing.assert_allclose(a.u, b.u, atol=1e-4)


def test_failure_time_out_and_nan_fall_back_to_the_clipped_lqr(model, params):
    _, _, A_d, B_d = model
    x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.2, 0.0])
    cases = ((MpcSettings(max_iter=1), STATUS_FAILED), (MpcSettings(time_limit=1e-9), STATUS_TIMEOUT))
    for settings, expected in cases:
        mpc = CondensedMpcProblem(A_d, B_d, params.torque_limit, settings)
        sol = mpc.solve(x0, (0.0, 0.0))
        assert sol.fallback and sol.status == expected
        np.testing.assert_allclose(sol.u, np.clip(-mpc.K @ x0, -0.4, 0.4))
    nan = mpc.solve(np.full(6, np.nan), (0.0, 0.0))
    assert nan.fallback and np.all(nan.u == 0)
    # after a failure the next sample solves from scratch
    mpc = CondensedMpcProblem(A_d, B_d, params.torque_limit)
    assert mpc.solve(x0, (0.0, 0.0)).status == STATUS_SOLVED


@pytest.mark.parametrize("robot", ["balancebug", "nxtway_gs"])
@pytest.mark.parametrize("rotor", ["lab", "relative"])
def test_traction_obeys_newtons_laws(robot, rotor):
    """The wheels' ground forces, F_r + F_l, push the robot's mass: (M + 2 m) v_dot + M l theta_ddot;
    their moment (F_r - F_l) b turns it: (J_zz + 2 (J_wd + J_rd) + 2 m b^2) alpha_ddot
    (upright, from the linear model's accelerations)."""
    p = load_params(robot)
    A, B = linearize(p, rotor=rotor)
    t = traction_model(p, A, B, rotor)
    for F, M_ in ((t.F_x, A), (t.F_u, B)):
        np.testing.assert_allclose(F[0] + F[1], (p.M + 2 * p.m) * M_[V] + p.M * p.l * M_[THETA_DOT],
                                   atol=1e-9 * np.max(np.abs(F)))
        yaw_inertia = p.Jzz + 2 * (p.Jwd + p.Jrd) + 2 * p.m * p.b**2
        np.testing.assert_allclose((F[0] - F[1]) * p.b, yaw_inertia * M_[ALPHA_DOT], atol=1e-9 * np.max(np.abs(F)))
    assert t.normal_load == pytest.approx((p.M + 2 * p.m) * p.g / 2)


def test_balancebug_torque_limit_exceeds_traction(params):
    """Why the bound: at 0.4 N m a wheel asks for more than mu N (mu = 1) of the floor."""
    A, B = linearize(params)
    t = traction_bound(params, A, B)
    at_rest = traction_model(params, A, B)
    assert np.max(np.abs(at_rest.F_u @ [params.torque_limit, 0.0])) > at_rest.normal_load
    assert t.F_max == pytest.approx(TRACTION_USABLE_FRACTION * at_rest.normal_load)


# ---------------------------------------------------------------- the contact plant (issue 21, item 4)

@pytest.mark.parametrize("theta0, reference", [(0.1, (0.0, 0.0)), (0.1, (1.0, np.pi / 2)), (0.0, (1.0, np.pi / 2))])
def test_default_mpc_balances_on_the_contact_plant(theta0, reference):
    """With the traction bound the MPC asks no tyre for more than 0.4 mu N: on the
    MultibodyPlant with wheel-floor contact it balances, tracks the 1 m / pi/2 step
    and ends with the true heading within 0.015 rad of the odometric one (the tyres'
    deflection alone is 0.005 rad). Without the bound it falls at 0.44 s from 0.1 rad
    (tests/test_multibody.py shows the spinning wheels)."""
    from twabr_drake.model.multibody import TwabrMultibody

    p = load_params()
    run = simulate_closed_loop(p, LoopOptions("mpc"), theta0, reference, 6.0, plant=TwabrMultibody(p))
    m = run.metrics
    assert not m["fell"] and run.extra["mpc_backend"] == "daqp" and run.extra["mpc_fallbacks"] == 0
    assert abs(m["final_error"][0]) < 1e-3 and abs(m["final_error"][1]) < 1e-3 and abs(m["final_error"][2]) < 1e-3
    heading_slip = float(np.max(np.abs(run.logs["state"][ALPHA] - run.logs["pose"][2])))
    assert heading_slip < 0.015
    print(f"contact plant, theta0 {theta0}, reference {reference}: settled in {m['settling_time']} s, "
          f"max |torque| {m['max_abs_torque']:.3f} N m, heading slip {heading_slip:.4f} rad")


def test_cli_simulate_mpc_on_the_contact_plant_balances():
    """The issue's command: exit 0 (it was 4, the robot fell) and the daqp backend by default."""
    import json

    from conftest import run_cli

    proc = run_cli("simulate", "--controller", "mpc", "--plant", "multibody", "--theta0", "0.1", "--ref-x", "1",
                   "--ref-alpha", "1.5708", "--duration", "5", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert not out["fell"] and out["mpc_backend"] == "daqp" and out["plant"] == "multibody"
    assert abs(out["final_error"][0]) < 1e-3 and abs(out["final_error"][1]) < 1e-3
