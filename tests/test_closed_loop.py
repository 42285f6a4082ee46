"""Every linear controller against the nonlinear plant (lab topic 5)."""

import json

import numpy as np
import pytest

from conftest import run_cli
from twabr_drake.model.plant import ALPHA, THETA, X
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop

STEP = (1.0, np.pi / 2)


@pytest.fixture(scope="module")
def step_runs(params):
    return {c: simulate_closed_loop(params, LoopOptions(c), 0.0, STEP, 10.0) for c in ("pole", "observer", "lqr")}


def test_balances_from_015_rad(params):
    for controller in ("pole", "observer"):
        r = simulate_closed_loop(params, LoopOptions(controller), theta0=0.15, duration=6.0)
        m = r.metrics
        assert not m["fell"]
        assert m["settling_time"] is not None and m["settling_time"] < 4.0
        s = r.logs["state"]
        assert np.all(np.abs(s[:, -1]) < 1e-4)
        assert m["max_abs_theta"] == pytest.approx(0.15, abs=0.02)


@pytest.mark.parametrize("controller", ["pole", "observer", "lqr"])
def test_step_1m_and_quarter_turn(step_runs, params, controller):
    r = step_runs[controller]
    s = r.logs["state"]
    assert abs(s[X, -1] - 1.0) < 1e-3
    assert abs(s[ALPHA, -1] - np.pi / 2) < 1e-3
    assert abs(s[THETA, -1]) < 1e-3
    assert not r.metrics["fell"]
    # the applied torque never exceeds the motors' limit
    assert np.max(np.abs(r.logs["torque"])) <= params.torque_limit + 1e-12
    # path on the floor: it turns while driving, so it ends less than 1 m away, to the left
    X_end, Y_end = r.logs["pose"][:2, -1]
    assert 0.7 < np.hypot(X_end, Y_end) < 1.1 and Y_end > X_end > 0


def test_metrics_from_the_logs(step_runs):
    r = step_runs["pole"]
    m, s, t = r.metrics, r.logs["state"], r.t
    assert m["t_final"] == pytest.approx(10.0)
    np.testing.assert_allclose(m["final_error"], [s[X, -1] - 1, s[ALPHA, -1] - np.pi / 2, s[THETA, -1]])
    assert m["overshoot_x"] == pytest.approx(max(0, (s[X].max() - 1.0)))
    after = t >= m["settling_time"]
    assert np.all(np.abs(s[THETA, after]) < 0.01) and np.all(np.abs(s[X, after] - 1) <= 0.02)
    just_before = np.flatnonzero(~after)[-1]
    k = just_before
    assert (abs(s[THETA, k]) >= 0.01 or abs(s[X, k] - 1) > 0.02 or abs(s[ALPHA, k] - np.pi / 2) > 0.02 * np.pi / 2)


def test_observer_error_decays_at_its_designed_rate(params):
    """From theta0 = 0.15 with a zero initial estimate, the estimation error on the
    nonlinear plant follows (A_d - L C_d)^k e(0) and decays as e^{-20 t}."""
    r = simulate_closed_loop(params, LoopOptions("observer"), theta0=0.15, duration=1.0)
    d = r.design
    e = r.logs["state"] - r.logs["estimate"]
    F = d.A_d - d.L @ np.eye(6)[[X, ALPHA, THETA]]
    e_lin = np.array([np.linalg.matrix_power(F, k) @ e[:, 0] for k in range(e.shape[1])]).T
    # the designed error dynamics: spectral radius e^{-20 Ts} (slowest pole -20 /s)
    assert np.max(np.abs(np.linalg.eigvals(F))) == pytest.approx(np.exp(-20 * d.Ts), abs=1e-7)
    peak = np.max(np.linalg.norm(e_lin, axis=0))
    assert peak > 1.0  # a real transient (rates), not a trivial one
    # the nonlinear error follows the designed one to 5 % of its peak ...
    assert np.max(np.linalg.norm(e - e_lin, axis=0)) < 0.05 * peak
    # ... and is gone (below 0.1 % of the peak) after 0.6 s
    assert np.max(np.linalg.norm(e[:, r.t >= 0.6], axis=0)) < 1e-3 * peak


NOISE_LIMITS = {"x": 5e-3, "alpha": 5e-3, "theta": 0.01}  # m, rad, rad over the last 2 s


@pytest.mark.parametrize("controller", ["pole", "observer"])
@pytest.mark.parametrize("seed", [0, 1])
def test_step_with_sensor_noise_stays_within_stated_limits(params, controller, seed):
    r = simulate_closed_loop(params, LoopOptions(controller, noise=SensorNoise(), seed=seed), 0.0, STEP, 10.0)
    s, last = r.logs["state"], r.t >= 8.0
    assert not r.metrics["fell"]
    assert np.max(np.abs(s[X, last] - 1.0)) < NOISE_LIMITS["x"]
    assert np.max(np.abs(s[ALPHA, last] - np.pi / 2)) < NOISE_LIMITS["alpha"]
    assert np.max(np.abs(s[THETA, last])) < NOISE_LIMITS["theta"]
    # the noise really reached the controller
    meas = r.logs["measurement"]
    assert np.std(meas[2, last] - s[THETA, last]) > 1e-3


def test_kalman_estimator_and_actuation_delay(params):
    opts = LoopOptions("observer", estimator="kalman", noise=SensorNoise(), delay=True)
    r = simulate_closed_loop(params, opts, 0.1, STEP, 10.0)
    assert not r.metrics["fell"]
    assert abs(r.metrics["final_error"][0]) < 5e-3 and abs(r.metrics["final_error"][1]) < 5e-3


def test_saturation_is_active_and_respected(params):
    """Fast poles ask for more than 0.4 N m: the limit holds and the robot survives."""
    fast = (-6, -7, -8, -9, -25, -30)
    r = simulate_closed_loop(params, LoopOptions("pole", poles=fast), 0.0, STEP, 10.0)
    assert r.metrics["saturated_fraction"] > 0
    assert np.max(np.abs(r.logs["command"])) > params.torque_limit
    assert np.max(np.abs(r.logs["torque"])) <= params.torque_limit + 1e-12
    assert r.metrics["max_abs_torque"] == pytest.approx(params.torque_limit)


def test_a_fall_is_reported(params):
    # far too slow a design for a 0.3 rad start: it falls, and the run stops there
    weak = (-0.3, -0.4, -0.5, -0.6, -0.7, -0.8)
    r = simulate_closed_loop(params, LoopOptions("pole", poles=weak), theta0=0.3, duration=5.0)
    assert r.metrics["fell"] and r.metrics["settling_time"] is None
    assert r.metrics["t_final"] < 3.0
    # the default design catches the same start
    assert not simulate_closed_loop(params, LoopOptions("pole"), theta0=0.3, duration=2.0).metrics["fell"]


@pytest.mark.parametrize("kwargs, message", [
    (dict(theta0=2.0), "theta0 must be within"),
    (dict(duration=0.0), "duration must be > 0"),
    (dict(reference=(1.0, float("nan"))), "reference must be two finite numbers"),
])
def test_bad_simulation_requests(params, kwargs, message):
    with pytest.raises(ValueError, match=message):
        simulate_closed_loop(params, LoopOptions("pole"), **kwargs)


def test_bad_options():
    with pytest.raises(ValueError, match="controller must be one of"):
        LoopOptions("pid")
    with pytest.raises(ValueError, match="estimator must be one of"):
        LoopOptions("observer", estimator="particle")


def test_cli_simulate_json_observer(tmp_path):
    png = tmp_path / "run.png"
    proc = run_cli("simulate", "--controller", "observer", "--ref-x", 1, "--ref-alpha", np.pi / 2,
                   "--duration", 10, "--json", "--plot", png, check=True)
    out = json.loads(proc.stdout)
    for key in ("controller", "t_final", "settling_time", "overshoot_x", "final_error", "max_abs_theta",
                "max_abs_torque", "saturated_fraction", "fell", "K", "N", "L"):
        assert key in out
    assert out["controller"] == "observer" and out["fell"] is False
    assert abs(out["final_error"][0]) < 1e-3 and abs(out["final_error"][1]) < 1e-3
    assert np.shape(out["K"]) == (2, 6) and np.shape(out["N"]) == (2, 2) and np.shape(out["L"]) == (6, 3)
    assert 0 < out["settling_time"] < 10 and out["max_abs_torque"] <= 0.4
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000


def test_cli_simulate_noise_and_report():
    proc = run_cli("simulate", "--theta0", 0.15, "--noise", "--duration", 5, check=True)
    assert "settling time" in proc.stdout and "fell" not in proc.stdout


@pytest.mark.parametrize("args, message", [
    (["--theta0", "2"], "--theta0 must be <= 1.5707"),
    (["--duration", "-1"], "--duration must be > 0"),
    (["--controller", "pid"], "invalid choice: 'pid'"),
    (["--ref-x", "nan"], "--ref-x must be finite"),
    (["--params", "/nope.yaml"], "cannot read parameter file"),
])
def test_cli_simulate_bad_input(args, message):
    proc = run_cli("simulate", *args)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert message in proc.stderr


def test_nxtway_with_the_default_gains():
    """README: the NXTway-GS balances and tracks small steps with the BalanceBug's
    default gains, but its motors cannot carry the 1 m step at that speed."""
    from twabr_drake.model.params import load_params

    nxt = load_params("nxtway_gs")
    assert not simulate_closed_loop(nxt, LoopOptions("pole"), theta0=0.1, duration=5.0).metrics["fell"]
    small = simulate_closed_loop(nxt, LoopOptions("pole"), 0.0, (0.3, np.pi / 2), 10.0)
    assert not small.metrics["fell"] and abs(small.metrics["final_error"][0]) < 1e-3
    assert simulate_closed_loop(nxt, LoopOptions("pole"), 0.0, STEP, 10.0).metrics["fell"]
