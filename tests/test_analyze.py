"""``twabr analyze``: poles, margins and steps against independent computations."""

import json
import re

import control
import numpy as np
import pytest
import scipy.linalg
import scipy.optimize
import scipy.signal
from conftest import REPO, run_cli

from twabr_drake.analysis.margins import Loop, disk_margin
from twabr_drake.controllers.lqr import DEFAULT_Q, DEFAULT_R
from twabr_drake.controllers.pole import DEFAULT_OBSERVER_POLES, DEFAULT_POLES
from twabr_drake.simulation.analyze import analyze_closed_loop
from twabr_drake.simulation.closed_loop import LoopOptions

JSON_KEYS = ("open_loop_poles, closed_loop_poles_z, closed_loop_poles_s, observer_poles_z, damping, natural_frequency, "
             "disk_margin_gain_db, disk_margin_phase_deg, gain_margins_db, phase_margins_deg, delay_margin_samples, "
             "delay_margin_s, step_info").split(", ")
MEASURED = [0, 2, 4]
REPO_MODELS = REPO / "models"


@pytest.fixture(scope="module")
def model(params):
    """A_d, B_d by scipy's matrix exponential of the Drake linearization (independent of Drake's ZOH)."""
    from twabr_drake.analysis.linearize import linearize

    A, B = linearize(params)
    n, m = B.shape
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * params.sample_time)
    return A, E[:n, :n], E[:n, n:], params.sample_time


def complex_poles(pairs):
    return np.array([complex(re, im) for re, im in pairs])


def match(got, want):
    """Largest distance between two pole sets, matched one to one."""
    cost = np.abs(np.asarray(got)[:, None] - np.asarray(want)[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    assert len(got) == len(want)
    return cost[rows, cols].max()


def rho(F):
    return np.max(np.abs(np.linalg.eigvals(F)))


@pytest.fixture(scope="module")
def observer_cli(tmp_path_factory):
    png = tmp_path_factory.mktemp("analyze") / "analyze.png"
    proc = run_cli("analyze", "--controller", "observer", "--json", "--plot", png, check=True)
    return json.loads(proc.stdout), png


def test_cli_prints_the_keys_and_draws_the_page(observer_cli):
    report, png = observer_cli
    assert set(JSON_KEYS) <= set(report)
    assert png.stat().st_size > 50_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert report["step_info"]["nonlinear"]["x"]["SettlingTime"] < 5


def test_observer_loop_poles_equal_an_independent_design(observer_cli, model):
    report, _ = observer_cli
    A, A_d, B_d, Ts = model
    C = np.eye(6)[MEASURED]
    K = scipy.signal.place_poles(A_d, B_d, np.exp(np.array(DEFAULT_POLES) * Ts)).gain_matrix
    L = scipy.signal.place_poles(A_d.T, C.T, np.exp(np.array(DEFAULT_OBSERVER_POLES) * Ts)).gain_matrix.T
    assert match(complex_poles(report["closed_loop_poles_z"]), np.linalg.eigvals(A_d - B_d @ K)) < 1e-7
    assert match(complex_poles(report["observer_poles_z"]), np.linalg.eigvals(A_d - L @ C)) < 1e-7
    # continuous equivalents: the requested poles; open loop: eig(A)
    assert match(complex_poles(report["closed_loop_poles_s"]), np.array(DEFAULT_POLES)) < 1e-5
    assert match(complex_poles(report["open_loop_poles"]), np.linalg.eigvals(A)) < 1e-9
    # full loop: plant and observer states together, written out from the observer equations
    K_r, L_r = np.array(report["K"]), np.array(report["L"])
    full = np.block([[A_d, -B_d @ K_r], [L_r @ C, A_d - B_d @ K_r - L_r @ C]])
    assert match(complex_poles(report["loop_poles_z"]), np.linalg.eigvals(full)) < 1e-7
    # damping and natural frequency per pole as python-control's damp
    wn, zeta, poles = control.damp(control.ss(A_d - B_d @ K, B_d, np.eye(6), 0, Ts), doprint=False)
    order = np.argsort(wn)
    assert np.allclose(np.sort(report["natural_frequency"]), wn[order], rtol=1e-6)
    assert np.allclose(report["damping"], 1.0) and np.allclose(zeta, 1.0)


def delayed_loop(A_d, B_d, K, L, C, d):
    """Closed loop with d samples of delay between the controller and both wheels,
    written independently: state [x, xi, u(k-1), ..., u(k-d)] (the observer is fed the command)."""
    n, m = B_d.shape
    nc = 0 if L is None else n
    size = n + nc + d * m
    F = np.zeros((size, size))
    feedback = -K if L is None else np.hstack([np.zeros((m, n)), -K])  # u_c = -K x or -K xi
    F[:n, :n] = A_d
    if L is not None:
        F[n:2 * n, :n] = L @ C
        F[n:2 * n, n:2 * n] = A_d - L @ C - B_d @ K  # observer sees the command u_c = -K xi
    if d == 0:
        F[:n, :n + nc] += B_d @ feedback
        return F
    F[:n, n + nc + (d - 1) * m:] = B_d  # the plant gets u(k-d)
    F[n + nc:n + nc + m, :n + nc] = feedback
    for i in range(1, d):
        F[n + nc + i * m:n + nc + (i + 1) * m, n + nc + (i - 1) * m:n + nc + i * m] = np.eye(m)
    return F


@pytest.mark.parametrize("controller", ["pole", "observer", "lqr"])
def test_delay_margin_is_the_real_one(params, model, controller):
    report = analyze_closed_loop(params, LoopOptions(controller), nonlinear=False).report
    _, A_d, B_d, Ts = model
    K = np.array(report["K"])
    L = None if report["L"] is None else np.array(report["L"])
    C = np.eye(6)[MEASURED]
    d = report["delay_margin_samples"]
    assert all(rho(delayed_loop(A_d, B_d, K, L, C, k)) < 1 for k in range(d + 1))
    assert rho(delayed_loop(A_d, B_d, K, L, C, d + 1)) > 1
    assert report["delay_margin_s"] == pytest.approx(d * Ts)
    # the margins of these designs (printed for the README)
    print(controller, "delay margin", d, "samples")


def test_lqr_poles_and_margins_against_python_control(params, model):
    _, A_d, B_d, Ts = model
    report = analyze_closed_loop(params, LoopOptions("lqr"), nonlinear=False).report
    K, _, _ = control.dlqr(A_d, B_d, DEFAULT_Q, DEFAULT_R)
    assert match(complex_poles(report["closed_loop_poles_z"]), np.linalg.eigvals(A_d - B_d @ K)) < 1e-7
    assert report["observer_poles_z"] == []
    # disk margin against python-control's frequency sweep of the same loop K (zI - A_d)^-1 B_d
    loop = control.ss(A_d, B_d, K, 0, Ts)
    dm, dgm, dpm = control.disk_margins(loop, np.linspace(1e-3, np.pi / Ts, 20000))
    assert report["disk_margin_alpha"] == pytest.approx(dm, rel=1e-3)
    assert report["disk_margin_gain_db"][1] == pytest.approx(dgm, rel=1e-3)
    assert report["disk_margin_phase_deg"] == pytest.approx(dpm, rel=1e-3)


@pytest.mark.parametrize("controller", ["pole", "lqr"])
def test_per_wheel_margins_bound_the_stable_gains(params, model, controller):
    """With one wheel's loop scaled by k, the loop is stable just inside the reported
    gain range and unstable just outside; the phase margin is python-control's."""
    _, A_d, B_d, Ts = model
    report = analyze_closed_loop(params, LoopOptions(controller), nonlinear=False).report
    K = np.array(report["K"])
    for i in range(2):
        j = 1 - i
        low, high = report["gain_margin_ranges"][i]
        assert 0 < low < 1 < high < np.inf  # unstable open loop: less gain fails too

        def scaled(k):
            g = np.ones(2)
            g[i] = k
            return A_d - B_d @ np.diag(g) @ K

        assert rho(scaled(low * 0.999)) > 1 and rho(scaled(high * 1.001)) > 1
        assert all(rho(scaled(k)) < 1 for k in np.geomspace(low * 1.001, high * 0.999, 300))
        assert report["gain_margins_db"][i] == pytest.approx([20 * np.log10(low), 20 * np.log10(high)])
        # phase margin by a direct, dense sweep of python-control's frequency response
        # (its stability_margins misplaces the crossings of this 6-state loop)
        channel = control.ss(A_d - np.outer(B_d[:, j], K[j]), B_d[:, [i]], K[[i]], 0, Ts)
        w = np.linspace(1e-3, np.pi / Ts, 200_001)
        mag, phase, _ = control.frequency_response(channel, w)
        cross = np.flatnonzero(np.diff(np.sign(mag - 1)))
        margins = np.abs(np.degrees(np.angle(-np.exp(1j * phase[cross]))))
        assert report["phase_margins_deg"][i] == pytest.approx(margins.min(), abs=0.05)
        assert report["crossover_frequencies"][i] == pytest.approx(w[cross], abs=0.01)


def test_disk_margin_of_a_delayed_gain_in_closed_form():
    """L(z) = k / z: S - 1/2 = (z - k) / (2 (z + k)) peaks at z = -1, so alpha = 2 (1 - k) / (1 + k)."""
    for k in (0.2, 0.5, 0.9):
        margin = disk_margin(Loop(np.zeros((1, 1)), np.ones((1, 1)), np.full((1, 1), k), 0.01))
        alpha = 2 * (1 - k) / (1 + k)
        assert margin.alpha == pytest.approx(alpha, rel=1e-6)
        assert margin.gain_range[1] == pytest.approx((2 + alpha) / (2 - alpha), rel=1e-6)
        assert margin.phase_deg == pytest.approx(np.degrees(2 * np.arctan(alpha / 2)), rel=1e-6)


def test_linear_step_info_is_python_controls(params, model):
    _, A_d, B_d, Ts = model
    report = analyze_closed_loop(params, LoopOptions("pole"), duration=8.0, nonlinear=False).report
    K, N = np.array(report["K"]), np.array(report["N"])
    closed = control.ss(A_d - B_d @ K, B_d @ N, np.eye(6)[[0, 2]], 0, Ts)
    t = np.arange(801) * Ts
    response = control.forced_response(closed, t, np.outer(report["reference"], np.ones(t.size)))
    for j, name in enumerate(("x", "alpha")):
        want = control.step_info(response.outputs[j], timepts=t, final_output=report["reference"][j])
        got = report["step_info"]["linear"][name]
        for key in ("RiseTime", "SettlingTime", "Overshoot", "Peak"):
            assert got[key] == pytest.approx(want[key], rel=1e-6, abs=1e-9), (name, key)


def test_bad_poles_are_exit_2():
    proc = run_cli("analyze", "--controller", "pole", "--poles", "1,-2,-3,-4,-5,-6")
    assert proc.returncode == 2
    assert "negative real part" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1


def test_the_readme_margin_table(params):
    """The README's table is what analyze prints (to the README's precision)."""
    rows = re.findall(r"^\| (pole|observer|lqr, mpc) \| \+-([\d.]+) dB, \+-([\d.]+) deg \| ([-+\d.]+) / ([-+\d.]+) dB "
                      r"\| ([\d.]+) deg \| (\d+) samples", (REPO / "README.md").read_text(), flags=re.M)
    assert [r[0] for r in rows] == ["pole", "observer", "lqr, mpc"]
    for name, disk_db, disk_deg, low, high, phase, delay in rows:
        for controller in name.split(", "):
            r = analyze_closed_loop(params, LoopOptions(controller), nonlinear=False).report
            assert r["disk_margin_gain_db"][1] == pytest.approx(float(disk_db), abs=0.006)
            assert r["disk_margin_phase_deg"] == pytest.approx(float(disk_deg), abs=0.06)
            assert r["gain_margins_db"][0] == pytest.approx([float(low), float(high)], abs=0.06)
            assert r["phase_margins_deg"][0] == pytest.approx(float(phase), abs=0.06)
            assert r["delay_margin_samples"] == int(delay)


def test_a_fall_on_the_step_is_reported_not_a_crash():
    """NXTway-GS with the BalanceBug's default gains falls on the 1 m step (README)."""
    from twabr_drake.model.params import load_params

    nxt = load_params(REPO_MODELS / "nxtway_gs.yaml")
    report = analyze_closed_loop(nxt, LoopOptions("pole")).report
    assert report["step_info"]["nonlinear_fell"] is True
    assert report["step_info"]["nonlinear"] == {"x": None, "alpha": None}
    assert report["step_info"]["linear"]["x"]["SettlingTime"] > 0
