"""``twabr identify`` (issue 20): robots whose true parameters differ from the prior by up to 30 %
(drawn from a fixed seed) run a 60 s ``--excite`` experiment on the lockstep emulator (its encoder
quantization, IMU noise, bias and 16-bit readings); the identification from the run log alone must
find every identifiable lumped parameter within 5 % of the truth, the upright linearization within
5 %, and gains designed on the identified file must balance the true robot with closed-loop poles
within 5 % of the gains designed on the truth.

References are independent of the code under test: the truth's lumped parameters are evaluated
from the physical values by the sympy expressions, A and B come from Drake's ``Linearize`` of the
true plant, and the closed-loop poles are eigenvalues of the true discrete plant under each design.
"""

import json
import queue
import re
import threading

import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.design import design
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.hardware.driver import NO_FAULT
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_tcp
from twabr_drake.hardware.excitation import Excitation, dither_samples, reference_samples
from twabr_drake.hardware.identify import (UNKNOWN_PARAMS, derive_regressor, identify, identify_command,
                                           lumped_sizes, lumped_values, write_robot_file)
from twabr_drake.hardware.run import run_on_robot
from twabr_drake.model.conventions import DYNAMIC_PARAMS
from twabr_drake.model.dynamics import numeric_dynamics
from twabr_drake.model.params import load_params
from twabr_drake.model.robot_file import load_robot

SEED = 20
ROBOTS = 2
SPREAD = 0.3  # every unknown parameter within +-30 % of the prior
DURATION = 60.0  # s, the excitation run
TOLERANCE = 0.05


def draw_robot(prior, rng):
    """The prior with every unknown, nonzero parameter scaled by U(0.7, 1.3) (redrawn until physical)."""
    while True:
        changes = {k: getattr(prior, k) * rng.uniform(1 - SPREAD, 1 + SPREAD)
                   for k in UNKNOWN_PARAMS if getattr(prior, k) != 0}
        try:
            return prior.replace(**changes)
        except ValueError:
            continue


class Emulator:
    """The lockstep emulator of ``params`` in a thread, serving one host."""

    def __init__(self, params, **settings):
        self.emulator = RobotEmulator(params, EmulatorSettings(max_time=DURATION + 30, **settings))
        lines = queue.Queue()
        self.thread = threading.Thread(target=serve_tcp, args=(self.emulator, "127.0.0.1:0", lines.put, True),
                                       daemon=True)
        self.thread.start()
        self.url = re.search(r"socket://\S+", lines.get(timeout=30)).group(0)

    def join(self):
        self.thread.join(30)


@pytest.fixture(scope="module")
def experiments(tmp_path_factory):
    """(truth, identification, robot file) for each robot drawn."""
    prior = load_robot()
    rng = np.random.default_rng(SEED)
    out = []
    for i in range(ROBOTS):
        truth = draw_robot(prior.params, rng)
        log = tmp_path_factory.mktemp(f"robot{i}") / "excite.csv"
        robot = Emulator(truth, seed=i)
        result = run_on_robot(robot.url, prior.params, "observer", duration=DURATION, log_path=log, lockstep=True,
                              excitation=Excitation())
        robot.join()
        assert result.fault == NO_FAULT, result.message
        identified = identify([log], prior)
        path = log.with_name("identified.yaml")
        write_robot_file(identified, None, path)
        out.append((truth, identified, path, log))
    return out


def test_the_regressor_is_the_plants_dynamics():
    """W(signals) pi(params) = E_hat tau wherever nu_dot is the plant's own (generated) dynamics."""
    reg = derive_regressor("lab")
    rng = np.random.default_rng(1)
    f = numeric_dynamics("lab", "math")
    for _ in range(5):
        params = draw_robot(load_params(), rng)
        pi = lumped_values(params)
        known = [getattr(params, k) for k in ("r", "b", "g", "gamma")]
        alpha, theta, v, alpha_dot, theta_dot, T_r, T_l = rng.uniform(-1, 1, 7)
        nu_dot = f(alpha, theta, v, alpha_dot, theta_dot, T_r, T_l, *(getattr(params, k) for k in DYNAMIC_PARAMS))
        W = np.array(reg.W(alpha, theta, v, alpha_dot, theta_dot, *nu_dot, *known), dtype=float)
        rhs = np.array(reg.rhs(T_r, T_l, *known), dtype=float)
        np.testing.assert_allclose(W @ pi, rhs, rtol=1e-9, atol=1e-12)


def test_excitation_is_deterministic_and_within_its_settings():
    e = Excitation()
    t, ref = reference_samples(e, 0.01)
    assert np.max(np.abs(ref[0])) <= e.x_amplitude + 1e-12 and np.max(np.abs(ref[1])) <= e.alpha_amplitude + 1e-12
    assert ref[:, 0] == pytest.approx([0, 0]) and ref[:, -1] == pytest.approx([0, 0], abs=1e-9)  # fades in and out
    _, d1 = dither_samples(e, 0.01)
    _, d2 = dither_samples(e, 0.01)
    assert np.array_equal(d1, d2) and set(np.unique(d1[:, :-1])) == {-e.dither, e.dither}
    assert abs(np.corrcoef(d1[0, :-1], d1[1, :-1])[0, 1]) < 0.05  # right and left independent


def test_identifiable_lumped_parameters_within_5_percent(experiments):
    for truth, result, _, _ in experiments:
        true_pi, size = lumped_values(truth), lumped_sizes(truth)
        report = result.report()
        assert report["rank"] >= 6 and report["condition"] < 1e3
        marked = [name for name, v in report["lumped"].items() if v["identifiable"]]
        # the inertias, M l and the frictions are what an excitation run must find
        assert len(marked) >= 6, report["lumped"]
        for j, name in enumerate(result.names):
            entry = report["lumped"][name]
            if entry["identifiable"]:
                error = abs(entry["value"] - true_pi[j]) / size[j]
                print(f"{name}: {entry['value']:.6g} (truth {true_pi[j]:.6g}, {100 * error:.2f} % of its size)")
                assert error < TOLERANCE, name


def _dynamic_rows_error(M_id, M_true):
    rows = [1, 3, 5]  # v_dot, alpha_ddot, theta_ddot; the others are the kinematics (0s and 1s)
    return np.linalg.norm(M_id[rows] - M_true[rows]) / np.linalg.norm(M_true[rows])


def test_identified_linearization_within_5_percent(experiments):
    for truth, result, path, _ in experiments:
        A_true, B_true = linearize(truth)
        A_id, B_id = linearize(load_robot(path).params)
        errors = _dynamic_rows_error(A_id, A_true), _dynamic_rows_error(B_id, B_true)
        print(f"relative error of A {100 * errors[0]:.2f} %, B {100 * errors[1]:.2f} %")
        assert errors[0] < TOLERANCE and errors[1] < TOLERANCE


def _continuous(z, Ts):
    return np.log(np.asarray(z, dtype=complex)) / Ts


def _pole_errors(expected, got):
    """Largest |got - expected| / |expected| over the best one-to-one matching of two pole sets."""
    cost = np.abs(expected[:, None] - got[None, :])
    rows, cols = linear_sum_assignment(cost)
    return float(np.max(cost[rows, cols] / np.abs(expected[rows])))


def test_a_controller_designed_on_the_identified_file_balances_the_truth(experiments):
    """LQR gains (with the Luenberger observer) designed on the identified file, on the true robot:
    the state feedback's poles eig(A - B K) and the observer's error poles eig(A - L C) (the
    separation principle's two sets) are within 5 % of the same designs on the truth; and over
    the link, the emulated true robot balances and steps with them.

    Pole placement is not the measure: with the BalanceBug's default poles a 0.2 % error in the
    forward inertia alone moves eig(A - B K) by 7 % (the position loop's slow poles are
    ill-conditioned), so it would test the design, not the identification."""
    options = LoopOptions("lqr", use_observer=True)
    for i, (truth, result, path, _) in enumerate(experiments):
        identified = load_robot(path).params
        on_truth, on_identified = design(truth, options), design(identified, options)
        A, B, C, Ts = on_truth.A_d, on_truth.B_d, on_truth.model.C_meas, on_truth.Ts
        feedback = _pole_errors(_continuous(np.linalg.eigvals(A - B @ on_truth.K), Ts),
                                _continuous(np.linalg.eigvals(A - B @ on_identified.K), Ts))
        observer = _pole_errors(_continuous(np.linalg.eigvals(A - on_truth.L @ C), Ts),
                                _continuous(np.linalg.eigvals(A - on_identified.L @ C), Ts))
        print(f"robot {i}: state feedback poles within {100 * feedback:.2f} %, observer poles {100 * observer:.2f} %")
        assert feedback < TOLERANCE and observer < TOLERANCE
        robot = Emulator(truth, seed=10 + i, theta0=0.03)
        run = run_on_robot(robot.url, identified, "lqr", duration=5.0, reference=(0.2, 0.0), lockstep=True)
        robot.join()
        assert run.fault == NO_FAULT, run.message


def test_report_and_robot_file(experiments, tmp_path, capsys):
    truth, result, path, log = experiments[0]
    report = result.report()
    assert {"parameters", "lumped", "rank", "condition", "residual_rms", "validation_fit"} <= set(report)
    for name, entry in report["parameters"].items():
        assert {"value", "ci95", "identified"} <= set(entry), name
    # frictions are told apart by yaw and forward motion: each identified, the others only in their lumps
    assert report["parameters"]["c_r"]["identified"] and report["parameters"]["c_l"]["identified"]
    for k in ("c_r", "c_l"):
        value, ci = report["parameters"][k]["value"], report["parameters"][k]["ci95"]
        assert abs(value - getattr(truth, k)) < max(3 * ci, 0.05 * getattr(truth, k))
    assert not report["parameters"]["Jxx"]["identified"]
    # held-out validation: the identified model predicts better than the prior
    fit = report["validation_fit"]
    assert min(fit["x"], fit["alpha"], fit["theta"]) > 90
    assert fit["theta"] > fit["prior"]["theta"]
    robot = load_robot(path)
    assert robot.params.r == load_robot().params.r  # the geometry is the prior's
    assert robot.link == load_robot().link and robot.sensors == load_robot().sensors

    class Args:
        pass

    args = Args()
    args.log, args.params, args.output, args.json, args.plot, args.rotor = [str(log)], None, None, True, None, None
    assert identify_command(args) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["rank"] == report["rank"]
