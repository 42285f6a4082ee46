"""The README's figures, each printed and asserted against an independent computation (issue 24).

Each test reads the figure from README.md (so a changed README fails here until the
figure is checked again), computes it independently (a closed form, scipy, or the
independent loop of tests/independent.py: the equations of motion integrated by
scipy's solve_ivp, the linear model by central differences and expm, gains by scipy's
place_poles), prints both, and asserts the README's number to its printed precision.
Gains come from ``twabr design --json`` only where the figure is about the designed
loop; where they can be, they are re-derived (place_poles) and compared first.
``pytest -s tests/test_readme_figures.py`` prints every figure; docs/testing.md lists them.
"""

import csv
import json
import functools
import math
import re

import numpy as np
import pytest
import scipy.signal

from conftest import REPO, shared_design
from independent import (ALPHA, C_MEAS, C_TRACK, THETA, X, Model, cli_json, place, recovers, settling_time,
                         simulate)
from twabr_drake.model.params import load_params

README = " ".join((REPO / "README.md").read_text().split())  # whitespace-normalized


@functools.lru_cache(maxsize=None)
def design(*args):
    """``twabr design ARGS --json``, once per session."""
    return cli_json("design", *args)


def said(pattern, group=1):
    """The number the README states where ``pattern`` (whitespace-normalized) matches."""
    m = re.search(pattern, README)
    assert m, f"the README no longer says {pattern!r}"
    return float(m.group(group))


def decimals(_stated: float, digits: int) -> float:
    """Half a unit of the README's last printed digit (``digits`` after the point): the rounding tolerance."""
    return 0.5 * 10 ** -digits


@pytest.fixture(scope="module")
def balancebug():
    return load_params()


@pytest.fixture(scope="module")
def bb_model(balancebug):
    return Model(balancebug)


# ------------------------------------------------------------------ a constant torque disturbance

def test_readme_pole_steady_error_under_a_torque_disturbance(balancebug, bb_model):
    """'pole stays 0.228 m off' under 0.02 N m on both wheels, after a 0.3 m step.

    Closed form: at rest upright the wheels carry no net torque, so u = -d, and with
    N = K C_t' (the lab's N for this plant) -K C_t' (y - y_r) = -d: e = (K C_t')^-1 d."""
    stated = said(r"where `pole` stays ([\d.]+) m off")
    d = design("--controller", "pole")
    K, N = np.array(d["K"]), np.array(d["N"])
    A_d, B_d = bb_model.discrete()
    np.testing.assert_allclose(K, place(A_d, B_d, [p[0] for p in d["poles_s"]], balancebug.sample_time), rtol=1e-6)
    disturbance = np.array([0.02, 0.02])
    closed_form = np.linalg.solve(K @ C_TRACK.T, disturbance)
    run = simulate(bb_model, K, N, reference=(0.3, 0.0), duration=20.0, disturbance=disturbance)
    final = run.x[-1, [X, ALPHA]] - [0.3, 0.0]
    print(f"pole under 0.02 N m: closed form e = {closed_form} m, rad; independent run {final}; README {stated} m")
    np.testing.assert_allclose(final, closed_form, atol=1e-6)  # 20 s: the slowest mode has decayed
    assert abs(closed_form[0]) == pytest.approx(stated, abs=decimals(stated, 3))


def test_readme_lqi_ends_within_2e_9_under_a_torque_disturbance(balancebug, bb_model):
    """'it ends 0.3 m steps within 2e-9 m': integral action, the independent loop, 20 s."""
    stated = said(r"ends 0\.3 m steps within (\de-\d+) m")
    d = design("--controller", "lqi")
    run = simulate(bb_model, np.array(d["K"]), np.array(d["N"]), reference=(0.3, 0.0), duration=20.0,
                   disturbance=(0.02, 0.02), K_i=np.array(d["K_i"]))
    final = run.x[-1, [X, ALPHA]] - [0.3, 0.0]
    assert not np.any(np.abs(run.command) >= balancebug.torque_limit)  # no saturation: the linear argument holds
    # the linear prediction of the residual at 20 s: the loop's slowest mode from the start
    print(f"lqi under 0.02 N m: independent run ends {final[0]:.3g} m, {final[1]:.3g} rad; README {stated} m")
    assert abs(final[0]) <= stated and abs(final[1]) <= stated
    assert abs(final[0]) > stated / 100  # the figure is this run's, not a loose bound


def test_readme_pole_and_lqi_agree_with_the_project_loop(balancebug):
    """The same run on the project's diagram (simulate_closed_loop) gives the independent figures."""
    from test_design import disturbed_plant  # noqa: the tests' disturbed TwabrPlant
    from twabr_drake.controllers.options import LoopOptions
    from twabr_drake.simulation.closed_loop import simulate_closed_loop

    model = Model(balancebug)
    for controller in ("pole", "lqi"):
        project = simulate_closed_loop(balancebug, LoopOptions(controller), reference=(0.3, 0.0), duration=20.0,
                                       plant=disturbed_plant(balancebug, [0.02, 0.02])).metrics["final_error"]
        d = design("--controller", controller)
        mine = simulate(model, np.array(d["K"]), np.array(d["N"]), reference=(0.3, 0.0), duration=20.0,
                        disturbance=(0.02, 0.02), K_i=None if controller == "pole" else np.array(d["K_i"]))
        print(controller, "project", project[:2], "independent", mine.x[-1, [X, ALPHA]] - [0.3, 0.0])
        np.testing.assert_allclose(project[:2], mine.x[-1, [X, ALPHA]] - [0.3, 0.0], atol=1e-6 if controller ==
                                   "pole" else 2e-9)


# ------------------------------------------------------------------ the NXTway-GS observer, --auto

@pytest.fixture(scope="module")
def nxt_auto(tmp_path_factory):
    gains = tmp_path_factory.mktemp("auto") / "g.yaml"
    # test_design's --auto of the NXTway-GS observer, the same flags: computed once per test run
    proc = shared_design("--params", "nxtway_gs", "--controller", "observer", "--auto", "--maneuver", "1,1.5708",
                         "--theta0", 0.05, "--duration", 10.0, output=gains)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout), gains


def test_readme_nxtway_observer_auto_design(nxt_auto):
    """'keeps its motor modes (-95.6, -254.9 1/s), puts the others at -1.5 to -3.0 1/s with
    observer poles at -40 to -60 1/s': the motor modes are the open loop's (independent
    linearization), the rest as printed."""
    design, _ = nxt_auto
    nxt = load_params("nxtway_gs")
    A, _ = Model(nxt).linearized()
    motor = sorted(e.real for e in np.linalg.eigvals(A) if e.real < -50)
    stated_motor = sorted([said(r"keeps its motor modes \((-[\d.]+), (-[\d.]+) 1/s\)", g) for g in (1, 2)])
    poles = sorted(p[0] for p in design["poles_s"])
    print("motor modes: open loop", motor, "design", poles[:2], "README", stated_motor)
    np.testing.assert_allclose(poles[:2], motor, rtol=1e-6)
    np.testing.assert_allclose(motor, stated_motor, atol=0.05)
    lo, hi = said(r"puts the others at (-[\d.]+) to -[\d.]+ 1/s"), said(r"puts the others at -[\d.]+ to (-[\d.]+) 1/s")
    lo, hi = sorted((lo, hi))
    assert lo - 0.05 <= min(poles[2:]) and max(poles[2:]) <= hi + 0.05
    obs = sorted(p[0] for p in design["observer_poles_s"])
    olo, ohi = said(r"observer poles at (-[\d.]+) to -[\d.]+ 1/s"), said(r"observer poles at -[\d.]+ to (-[\d.]+) 1/s")
    olo, ohi = sorted((olo, ohi))
    print("other poles", poles[2:], "observer poles", obs)
    assert obs[0] == pytest.approx(olo, abs=0.5) and obs[-1] == pytest.approx(ohi, abs=0.5)


def test_readme_nxtway_observer_auto_settles_at_the_stated_torque(nxt_auto):
    """'settles in 3.8 s at 0.377 N m (limit 0.379)', then 'ends within 2 um': the gains
    re-derived by place_poles on the independent linear model, run on the independent loop."""
    design, gains = nxt_auto
    nxt = load_params("nxtway_gs")
    model = Model(nxt)
    A_d, B_d = model.discrete()
    Ts = nxt.sample_time
    K = place(A_d, B_d, [p[0] for p in design["poles_s"]], Ts)
    L = place(A_d.T, C_MEAS.T, [p[0] for p in design["observer_poles_s"]], Ts).T
    N = np.linalg.inv(C_TRACK @ np.linalg.solve(np.eye(6) - (A_d - B_d @ K), B_d))  # lab eq. 26
    np.testing.assert_allclose(K, design["K"], rtol=1e-5, atol=1e-9)
    step = (1.0, 1.5708)
    run = simulate(model, K, N, reference=step, theta0=0.05, duration=10.0, L=L, A_d=A_d, B_d=B_d)
    settling, torque = settling_time(run, step), float(np.max(np.abs(run.u)))
    final = run.x[-1, X] - step[0]
    stated_t = said(r"settles in ([\d.]+) s at [\d.]+ N m \(limit")
    stated_u = said(r"settles in [\d.]+ s at ([\d.]+) N m \(limit")
    stated_limit = said(r"N m \(limit ([\d.]+)\)")
    stated_end = said(r"then ends within (\d+) um")
    print(f"NXTway-GS observer --auto: independent settling {settling:.3f} s (README {stated_t}), peak torque "
          f"{torque:.5f} N m (README {stated_u}, limit {nxt.torque_limit}), final x error {final:.3g} m "
          f"(README {stated_end} um); the design's own: {design['auto']['settling_time']:.3f} s, "
          f"{design['auto']['max_abs_torque']:.5f} N m")
    assert not run.fell and settling == pytest.approx(stated_t, abs=0.05)
    assert torque == pytest.approx(stated_u, abs=5e-4) and torque <= nxt.torque_limit
    assert stated_limit == nxt.torque_limit
    assert abs(final) <= stated_end * 1e-6 * 1.25  # 2 um as printed (1.9 um; integration differences 1e-8)
    # the command, with the gains file, says the same
    out = cli_json("simulate", "--params", "nxtway_gs", "--gains", gains, "--controller", "observer", "--theta0", 0.05,
                   "--ref-x", 1, "--ref-alpha", 1.5708)
    assert out["settling_time"] == pytest.approx(settling, abs=2 * Ts)
    assert out["max_abs_torque"] == pytest.approx(torque, abs=1e-4)
    assert abs(out["final_error"][0]) <= stated_end * 1e-6


def test_readme_nxtway_next_faster_design_breaks_the_reference_check(nxt_auto):
    """'the next faster one's nominal peak is 0.381 N m': the smallest rejected scale above the
    chosen one, placed by scipy, its nominal linear step response by scipy's dlsim."""
    design, _ = nxt_auto
    stated = said(r"the next faster one's nominal peak is ([\d.]+) N m")
    nxt = load_params("nxtway_gs")
    model = Model(nxt)
    A_d, B_d = model.discrete()
    Ts = nxt.sample_time
    auto = design["auto"]
    faster = min(c["scale"] for c in auto["tried"] if not c["ok"] and c["scale"] > auto["scale"])
    poles = sorted(p[0] for p in design["poles_s"])  # the chosen design's: its four slowest scale
    candidate = poles[:2] + [p * faster / auto["scale"] for p in poles[2:]]
    K = place(A_d, B_d, candidate, Ts)
    N = np.linalg.inv(C_TRACK @ np.linalg.solve(np.eye(6) - (A_d - B_d @ K), B_d))
    F = A_d - B_d @ K
    steps = np.tile([1.0, 1.5708], (4000, 1))
    _, u, _ = scipy.signal.dlsim((F, B_d @ N, -K, N, Ts), steps)
    peak = float(np.max(np.abs(u)))
    print(f"next faster scale {faster:.4f}: nominal peak {peak:.5f} N m (README {stated}, limit {nxt.torque_limit})")
    assert peak == pytest.approx(stated, abs=5e-4) and peak > nxt.torque_limit


# ------------------------------------------------------------------ regions of attraction

ROA = {"pole": r"pole placement \+-([\d.]+) rad", "observer": r"observer \+-([\d.]+),",
       "lqr": r"LQR \+-([\d.]+),", "lqi": r"LQI \+-([\d.]+),", "mpc": r"MPC \+-([\d.]+) \(with"}


@pytest.mark.parametrize("controller", ["pole", "lqr", "observer", "lqi"])
def test_readme_region_of_attraction_by_an_independent_loop(bb_model, controller):
    """'pole placement +-1.126 rad, observer +-0.979, LQR +-1.189, LQI +-1.096' (tolerance
    1 mrad): the independent loop recovers (never past pi/2 in 15 s, |theta| < 0.01 rad over
    its last 5 s) from 1 mrad inside the bound, both signs, and not from 2 mrad outside it."""
    stated = said(ROA[controller])
    d = design("--controller", controller)
    K, L = np.array(d["K"]), None if d.get("L") is None else np.array(d["L"])
    K_i = None if d.get("K_i") is None else np.array(d["K_i"])
    inside = [recovers(bb_model, K, s * (stated - 1e-3), L=L, K_i=K_i) for s in (1, -1)]
    outside = [recovers(bb_model, K, s * (stated + 2e-3), L=L, K_i=K_i) for s in (1, -1)]
    print(f"{controller}: README +-{stated} rad; recovers at -1 mrad {inside}, at +2 mrad {outside}")
    assert all(inside) and not any(outside)


def _logged(tmp_path, theta0, duration):
    """``twabr simulate --controller mpc --theta0 THETA0 --log``: (json, t, theta, x) from the log."""
    log = tmp_path / f"mpc_{theta0:.4f}.csv"
    out = cli_json("simulate", "--controller", "mpc", "--theta0", theta0, "--duration", duration, "--log", log)
    with open(log) as f:
        rows = list(csv.DictReader(f))
    return out, *(np.array([float(r[k]) for r in rows]) for k in ("t", "theta", "x"))


def _recovers(t, theta, duration=15.0, hold=5.0):
    """The README's criterion from the log: never past pi/2 in 15 s, |theta| < 0.01 rad over the last 5 s."""
    return t[-1] >= duration - 0.01 - 1e-9 and np.all(np.abs(theta) <= np.pi / 2) and np.all(  # last row: 15 s - Ts
        np.abs(theta[t >= duration - hold - 1e-9]) < 0.01)


def test_readme_region_of_attraction_of_mpc(tmp_path):
    """'MPC +-0.510 (with the 0.4 N m limit; from 0.512 rad it swings in a limit cycle of
    +-6.5 m, upright at 6 s and leaning 0.35 rad at 12 s; from 0.52 rad it falls)': no
    independent MPC here; the project's simulate (not the study's bisection), the criterion
    read from its log, from 1 mrad inside and 2 mrad outside. The limit cycle is the case
    a 6 s snapshot (|theta| < 0.01 rad at 6 s, the criterion until issue 24) took for a
    recovery: the README said +-0.518 then (and +-1.190 before, robots that fell later)."""
    stated = said(ROA["mpc"])
    cycle_from = said(r"from ([\d.]+) rad it swings in a limit cycle")
    amplitude = said(r"limit cycle of \+-([\d.]+) m")
    lean = said(r"leaning ([\d.]+) rad at 12 s")
    falls_from = said(r"from ([\d.]+) rad it falls\)")
    results = {theta0: _recovers(*_logged(tmp_path, theta0, 15.0)[1:3]) for theta0 in (stated - 1e-3, stated + 2e-3)}
    out, t, theta, x = _logged(tmp_path, cycle_from, 15.0)
    at = {s: float(theta[np.argmin(np.abs(t - s))]) for s in (6.0, 12.0)}
    fell = cli_json("simulate", "--controller", "mpc", "--theta0", falls_from, "--duration", 6)["fell"]
    print(f"mpc: README +-{stated} rad, recovers {results}; from {cycle_from} rad theta {at}, "
          f"max |x| {np.max(np.abs(x)):.3f} m; falls from {falls_from} rad: {fell}")
    assert list(results.values()) == [True, False] and fell
    assert not out["fell"] and not _recovers(t, theta)
    assert abs(at[6.0]) < 0.01  # what the 6 s snapshot saw
    assert at[12.0] == pytest.approx(lean, abs=5e-3) and np.max(np.abs(x)) == pytest.approx(amplitude, abs=0.05)


def test_readme_sums_of_squares_certificate():
    """'certifies +-0.292 rad for LQR ... (u reaches 0.70 N m there)': the command's bound, the
    0.70 N m as |K x| at that tilt (closed form), and the bound inside the true region of the
    unlimited continuous loop (the independent model from +-bound converges)."""
    stated = said(r"certifies \+-([\d.]+) rad for LQR")
    u_stated = said(r"u reaches ([\d.]+) N m there")
    out = cli_json("robustness", "--samples", 1, "--controller", "lqr", "--roa", "--roa-controllers", "lqr",
                   "--roa-sos")
    sos = out["roa"]["lqr"]["sos"]
    assert sos["certified"], sos
    bounds = [v for k, v in sos.items() if "theta" in k and isinstance(v, (int, float))]
    print("SOS:", sos, "README", stated)
    assert bounds and all(abs(b) == pytest.approx(stated, abs=5e-4) for b in bounds)
    K = np.array(design("--controller", "lqr")["K"])
    u = np.abs(K[:, THETA] * stated)
    print(f"|u| at theta = {stated} rad: {u} N m (README {u_stated})")
    assert np.max(u) == pytest.approx(u_stated, abs=5e-3)
    import scipy.integrate

    params = load_params()
    model = Model(params)
    for sign in (1, -1):
        x0 = np.zeros(6)
        x0[THETA] = sign * stated
        sol = scipy.integrate.solve_ivp(lambda t, s: model.f(s, -K @ s), (0, 10), x0, rtol=1e-8, atol=1e-10)
        assert np.max(np.abs(sol.y[THETA])) < math.pi / 2 and abs(sol.y[THETA, -1]) < 1e-3


# ------------------------------------------------------------------ feasible references

def _step_response(A_d, B_d, K, N, Ts, target, n=6000):
    F = A_d - B_d @ K
    C = np.vstack([-K, np.eye(6)[[THETA]]])
    D = np.vstack([N, np.zeros((1, 2))])
    _, y, _ = scipy.signal.dlsim((F, B_d @ N, C, D, Ts), np.tile(target, (n, 1)))
    return y[:, :2], y[:, 2]


def test_readme_five_metre_step_peaks_and_ramp(balancebug, bb_model):
    """'--ref-x 5 nominally needs 0.49 N m and 1.74 rad as a step ... ramps it at 1.58 m/s over
    3.2 s': the step response by dlsim, the ramp time from its l1 norms (rho Ts sum |s(k)|
    within half the limits: 0.4 N m, 0.8 rad), independently of the project's planner."""
    u_stated = said(r"`--ref-x 5` nominally needs ([\d.]+) N m and [\d.]+ rad as a step")
    tilt_stated = said(r"`--ref-x 5` nominally needs [\d.]+ N m and ([\d.]+) rad as a step")
    rate_stated = said(r"ramps it at ([\d.]+) m/s over [\d.]+ s")
    time_stated = said(r"ramps it at [\d.]+ m/s over ([\d.]+) s")
    Ts = balancebug.sample_time
    A_d, B_d = bb_model.discrete()
    d = design("--controller", "observer")
    K = place(A_d, B_d, [p[0] for p in d["poles_s"]], Ts)
    N = np.linalg.inv(C_TRACK @ np.linalg.solve(np.eye(6) - (A_d - B_d @ K), B_d))
    u, theta = _step_response(A_d, B_d, K, N, Ts, [5.0, 0.0])
    peak_u, peak_tilt = np.max(np.abs(u)), np.max(np.abs(theta))
    margin, tilt_limit = 0.5, 0.8
    T = max(Ts * np.sum(np.abs(theta)) / (margin * tilt_limit),
            Ts * np.max(np.sum(np.abs(u), axis=0)) / (margin * balancebug.torque_limit))
    print(f"5 m step: peaks {peak_u:.4f} N m, {peak_tilt:.4f} rad (README {u_stated}, {tilt_stated}); ramp "
          f"{5 / T:.4f} m/s over {T:.4f} s (README {rate_stated} m/s, {time_stated} s)")
    assert peak_u == pytest.approx(u_stated, abs=5e-3) and peak_tilt == pytest.approx(tilt_stated, abs=5e-3)
    assert 5 / T == pytest.approx(rate_stated, abs=5e-3) and T == pytest.approx(time_stated, abs=0.05)
    # the project's planner gives the same ramp (the golden 3.17 s of test_reference_shaping, derived here)
    from twabr_drake.controllers.options import LoopOptions
    from twabr_drake.simulation.reference_plan import plan_loop_reference

    plan = plan_loop_reference(balancebug, LoopOptions("observer"), (5.0, 0.0), shape=True)
    assert plan.ramp_time == pytest.approx(T, rel=1e-4)


def test_readme_five_metres_shaped_on_the_nonlinear_plant(balancebug, bb_model):
    """'reaches 5 m within 1 mm with |theta| <= 0.21 rad': the shaped reference
    r(k) = min(k rho Ts, 5 m) on the independent observer loop."""
    tilt_stated = said(r"reaches 5 m within 1 mm with \|theta\| <= ([\d.]+) rad")
    rate = said(r"ramps it at ([\d.]+) m/s over")
    Ts = balancebug.sample_time
    A_d, B_d = bb_model.discrete()
    d = design("--controller", "observer")
    K, N, L = np.array(d["K"]), np.array(d["N"]), np.array(d["L"])
    exact_rate = 5.0 / max(  # as in the test above, unrounded
        Ts * np.sum(np.abs(_step_response(A_d, B_d, K, N, Ts, [5.0, 0.0])[1])) / 0.4,
        Ts * np.max(np.sum(np.abs(_step_response(A_d, B_d, K, N, Ts, [5.0, 0.0])[0]), axis=0)) / 0.2)
    assert exact_rate == pytest.approx(rate, abs=5e-3)
    run = simulate(bb_model, K, N, reference=lambda k: (min(k * exact_rate * Ts, 5.0), 0.0), duration=10.0, L=L,
                   A_d=A_d, B_d=B_d)
    peak = float(np.max(np.abs(run.x[:, THETA])))
    print(f"shaped 5 m: independent loop ends {run.x[-1, X] - 5:.2e} m off, peak |theta| {peak:.4f} rad "
          f"(README <= {tilt_stated})")
    assert not run.fell and abs(run.x[-1, X] - 5.0) < 1e-3 and peak <= tilt_stated
    assert not np.any(np.abs(run.command) >= balancebug.torque_limit)


def test_readme_a_2_2_metre_step_falls(balancebug, bb_model):
    """'A 2.2 m step (nominal tilt 0.77 rad, under the 0.8 rad limit) falls on the nonlinear plant.'"""
    tilt_stated = said(r"A 2\.2 m step \(nominal tilt ([\d.]+) rad")
    Ts = balancebug.sample_time
    A_d, B_d = bb_model.discrete()
    d = design("--controller", "observer")
    K, N, L = np.array(d["K"]), np.array(d["N"]), np.array(d["L"])
    _, theta = _step_response(A_d, B_d, K, N, Ts, [2.2, 0.0])
    run = simulate(bb_model, K, N, reference=(2.2, 0.0), duration=3.0, L=L, A_d=A_d, B_d=B_d)
    print(f"2.2 m step: nominal tilt {np.max(np.abs(theta)):.4f} rad (README {tilt_stated}); falls: {run.fell}")
    assert np.max(np.abs(theta)) == pytest.approx(tilt_stated, abs=5e-3) and np.max(np.abs(theta)) < 0.8
    assert run.fell


def test_readme_lqr_one_metre_step_torque(balancebug, bb_model):
    """'LQR steps of 1 m are refused without shaping (nominal peak torque 0.88 N m)':
    the LQR re-derived by scipy's discrete Riccati solver, its step response by dlsim."""
    import scipy.linalg

    stated = said(r"nominal peak torque ([\d.]+) N m\)")
    Ts = balancebug.sample_time
    A_d, B_d = bb_model.discrete()
    d = design("--controller", "lqr")
    # Bryson's rule weights of the default LQR: 1 / (0.1 m, 0.5 m/s, 0.1 rad, 1 rad/s, 0.05 rad, 1 rad/s)^2, 1 / (0.4 N m)^2
    Q = np.diag(1 / np.array([0.1, 0.5, 0.1, 1.0, 0.05, 1.0]) ** 2)
    R = np.diag(1 / np.array([0.4, 0.4]) ** 2)
    P = scipy.linalg.solve_discrete_are(A_d, B_d, Q, R)
    K = np.linalg.solve(R + B_d.T @ P @ B_d, B_d.T @ P @ A_d)
    np.testing.assert_allclose(K, d["K"], rtol=1e-5, atol=1e-8)
    N = np.linalg.inv(C_TRACK @ np.linalg.solve(np.eye(6) - (A_d - B_d @ K), B_d))
    u, _ = _step_response(A_d, B_d, K, N, Ts, [1.0, 0.0])
    peak = float(np.max(np.abs(u)))
    print(f"LQR 1 m step: nominal peak {peak:.4f} N m (README {stated}; limit {balancebug.torque_limit})")
    assert peak == pytest.approx(stated, abs=5e-3) and peak > balancebug.torque_limit


# ------------------------------------------------------------------ the margins table

def _loop(A, B, K, L=None):
    """(Ac, Bc, Cc): the loop broken at the plant input, from the plant input w to -u (the
    controller's command, sign flipped: negative feedback); an observer sees the command."""
    if L is None:
        return A, B, K
    C = C_MEAS
    Ac = np.block([[A, np.zeros((6, 6))], [L @ C, A - B @ K - L @ C]])
    return Ac, np.vstack([B, np.zeros((6, 2))]), np.hstack([np.zeros((2, 6)), K])


def _freq(loop, w, Ts):
    Ac, Bc, Cc = loop
    eye = np.eye(Ac.shape[0])
    return np.array([Cc @ np.linalg.solve(np.exp(1j * wk * Ts) * eye - Ac, Bc) for wk in np.atleast_1d(w)])


def _wheel(G):
    """Wheel 1's loop with wheel 2's closed: l = G11 - G12 G21 / (1 + G22)."""
    return G[:, 0, 0] - G[:, 0, 1] * G[:, 1, 0] / (1 + G[:, 1, 1])


def _stable(M):
    return np.max(np.abs(np.linalg.eigvals(M))) < 1


def _gain_loop(A, B, K, L, k):
    """Closed loop with the multiplier k on wheel 1's plant input."""
    D = np.diag([k, 1.0])
    if L is None:
        return A - B @ D @ K
    C = C_MEAS
    return np.block([[A, -B @ D @ K], [L @ C, A - B @ K - L @ C]])


def _delay_loop(A, B, K, L, d):
    """Closed loop with d extra samples of delay on both wheels' plant input."""
    n = 6 if L is None else 12
    size = n + 2 * d
    M = np.zeros((size, size))
    if L is None:
        command = np.hstack([-K, np.zeros((2, 2 * d))])
        M[:6, :6] = A
    else:
        C = C_MEAS
        command = np.hstack([np.zeros((2, 6)), -K, np.zeros((2, 2 * d))])
        M[:6, :6] = A
        M[6:12, :6] = L @ C
        M[6:12, 6:12] = A - L @ C
        M[6:12, :] += B @ command  # the observer sees the command, undelayed
    if d == 0:
        M[:6, :] += B @ command
        return M
    M[:6, size - 2:] = B  # the oldest command in the delay line reaches the plant
    M[n:n + 2, :] = command  # newest command in
    for i in range(1, d):
        M[n + 2 * i:n + 2 * i + 2, n + 2 * (i - 1):n + 2 * i] = np.eye(2)
    return M


def _bisect(f, good, bad, tol=1e-7):
    while abs(bad - good) > tol * max(1.0, abs(good)):
        mid = (good + bad) / 2
        good, bad = (mid, bad) if f(mid) else (good, mid)
    return good


TABLE = re.compile(r"\| (pole|observer|lqr, mpc) \| \+-([\d.]+) dB, \+-([\d.]+) deg \| (-?[\d.]+) / \+([\d.]+) dB "
                   r"\| ([\d.]+) deg \| (\d+) samples(?: \((\d+) ms\))? \|")


@pytest.mark.parametrize("row", ["pole", "observer", "lqr, mpc"])
def test_readme_margins_table_by_independent_computation(balancebug, bb_model, row):
    """Each entry of the README's margins table, from the independent linear model and the
    designed gains, by definitions the README gives: the disk margin alpha = 1/||S - I/2||_inf
    by a frequency sweep (numpy); the per-wheel gain range (T_r) by closed-loop eigenvalues
    under a gain on that wheel (bisection: no frequency response at all); the phase margin
    from wheel 1's loop with wheel 2 closed, at |l| = 1; the delay margin by eigenvalues of
    the loop with d samples of delay. Tolerance: the table's last digit."""
    m = {r[0]: r for r in TABLE.findall(README)}
    assert set(m) == {"pole", "observer", "lqr, mpc"}, "the README's margins table changed its form"
    _, disk_db, disk_deg, low_db, high_db, phase, delay, delay_ms = m[row]
    controller = row.split(",")[0]
    Ts = balancebug.sample_time
    A, B = bb_model.discrete()
    d = design("--controller", controller)
    K = np.array(d["K"])
    if row == "lqr, mpc":  # MPC analyzed through its unconstrained solution: the same K
        np.testing.assert_allclose(design("--controller", "mpc")["K"], K, rtol=1e-9, atol=1e-12)
    L = None if controller != "observer" else np.array(d["L"])
    loop = _loop(A, B, K, L)
    # disk margin: a dense sweep, refined around its peak
    w = np.concatenate([np.logspace(-3, np.log10(np.pi / Ts), 4000)])
    S_half = lambda w: [np.linalg.norm(np.linalg.inv(np.eye(2) + G) - np.eye(2) / 2, 2) for G in _freq(loop, w, Ts)]
    peak = np.argmax(S_half(w))
    fine = np.linspace(w[max(peak - 1, 0)], w[min(peak + 1, w.size - 1)], 400)
    alpha = 1 / max(S_half(fine))
    gain_db = 20 * np.log10((2 + alpha) / (2 - alpha))
    phase_deg = np.degrees(2 * np.arctan(alpha / 2))
    # per-wheel gain range: eigenvalues under the multiplier k on wheel 1
    assert _stable(_gain_loop(A, B, K, L, 1.0))
    low = _bisect(lambda k: _stable(_gain_loop(A, B, K, L, k)), 1.0, 0.0)
    top = 2.0
    while _stable(_gain_loop(A, B, K, L, top)) and top < 1e4:
        top *= 2
    high = _bisect(lambda k: _stable(_gain_loop(A, B, K, L, k)), 1.0, top)
    # phase margin of wheel 1: every |l| = 1 crossing, refined
    lw = _wheel(_freq(loop, w, Ts))
    crossings = np.flatnonzero(np.diff(np.sign(np.abs(lw) - 1)))
    margins = []
    for i in crossings:
        a, b = w[i], w[i + 1]
        for _ in range(60):
            mid = (a + b) / 2
            if np.sign(abs(_wheel(_freq(loop, [mid], Ts))[0]) - 1) == np.sign(abs(lw[i]) - 1):
                a = mid
            else:
                b = mid
        angle = np.degrees(np.angle(_wheel(_freq(loop, [a], Ts))[0]))
        margins.append(abs(((angle + 180) + 180) % 360 - 180))
    pm = min(margins)
    # delay margin: stable up to D extra samples, unstable at D + 1
    stable_delays = [_stable(_delay_loop(A, B, K, L, k)) for k in range(0, 12)]
    D = stable_delays.index(False) - 1 if False in stable_delays else 11
    print(f"{row}: disk +-{gain_db:.3f} dB, +-{phase_deg:.3f} deg (README {disk_db}, {disk_deg}); wheel T_r "
          f"{20 * np.log10(low):.3f} / +{20 * np.log10(high):.3f} dB (README {low_db} / +{high_db}); phase "
          f"{pm:.3f} deg (README {phase}); delay {D} samples (README {delay})")
    assert gain_db == pytest.approx(float(disk_db), abs=0.006)
    assert phase_deg == pytest.approx(float(disk_deg), abs=0.06)
    assert 20 * np.log10(low) == pytest.approx(float(low_db), abs=0.06)
    assert 20 * np.log10(high) == pytest.approx(float(high_db), abs=0.06)
    assert pm == pytest.approx(float(phase), abs=0.06)
    assert D == int(delay) and all(stable_delays[:D + 1])
    assert delay_ms == "" or int(delay_ms) == round(D * Ts * 1000)


# ------------------------------------------------------------------ closed loops and closed forms

@pytest.mark.parametrize("controller", ["pole", "observer", "lqr"])
def test_readme_one_metre_quarter_turn_ends_within_1_mm(balancebug, bb_model, controller):
    """'the 1 m / pi/2 step ends within 1 mm and 1 mrad after 10 s with pole placement, the
    observer, LQR' (MPC: tests/test_mpc.py): the independent loop with the designed gains."""
    assert re.search(r"the 1 m / pi/2 step ends within 1 mm and 1 mrad after 10 s", README)
    d = design("--controller", controller)
    L = None if controller != "observer" else np.array(d["L"])
    run = simulate(bb_model, np.array(d["K"]), np.array(d["N"]), reference=(1.0, np.pi / 2), duration=10.0, L=L)
    err = run.x[-1, [X, ALPHA]] - [1.0, np.pi / 2]
    print(f"{controller}: 1 m, pi/2 ends {err[0] * 1e3:.3f} mm, {err[1] * 1e3:.3f} mrad off")
    assert not run.fell and abs(err[0]) < 1e-3 and abs(err[1]) < 1e-3


def test_readme_ten_percent_heavier_body_pole_ends_on_the_reference(balancebug):
    """'designed on the nominal robot and run with a 10 % heavier body, pole too ends on the
    reference (to 1e-6 m)': the nominal gains on the heavier model, independent loop, 15 s."""
    bound = said(r"`pole` too ends on the reference \(to (\de-\d+) m\)")
    heavy = Model(balancebug.replace(M=1.1 * balancebug.M))
    d = design("--controller", "pole")
    run = simulate(heavy, np.array(d["K"]), np.array(d["N"]), reference=(0.3, 0.5), duration=15.0)
    err = run.x[-1, [X, ALPHA]] - [0.3, 0.5]
    print(f"pole, 10 % heavier body: ends {err} (README within {bound} m)")
    assert np.all(np.abs(err) < bound)


def test_readme_lqi_lab_feedforward_kick(tmp_path):
    """'With the lab's feedforward N the step's torque comes at t = 0 (3.9 N m nominal for
    this step on the NXTway-GS with the default weights)': u(0) = N y_r, N by eq. 26 with K_x."""
    stated = said(r"the step's torque comes at t = 0 \(([\d.]+) N m nominal")
    nxt = load_params("nxtway_gs")
    robot = tmp_path / "nxtway_gs.yaml"  # the packaged physics without its control: section (default weights)
    text = (REPO / "models" / "nxtway_gs.yaml").read_text()
    robot.write_text(text.split("\ncontrol:")[0] + "\n")
    d = cli_json("design", "--params", robot, "--controller", "lqi", "--feedforward", "lab")
    A_d, B_d = Model(nxt).discrete()
    K_x = np.array(d["K"])
    N = np.linalg.inv(C_TRACK @ np.linalg.solve(np.eye(6) - (A_d - B_d @ K_x), B_d))
    np.testing.assert_allclose(N, d["N"], rtol=1e-5)
    kick = float(np.max(np.abs(N @ [1.0, 1.5708])))
    print(f"LQI lab feedforward on the NXTway-GS: u(0) = {kick:.3f} N m (README {stated})")
    assert kick == pytest.approx(stated, abs=0.05)


def test_readme_unstable_pole_and_sample_time_limit(balancebug, bb_model):
    """'sample_time * p <= 0.5 for the fastest unstable open-loop pole p (9.82 1/s for the
    BalanceBug: sample_time <= 0.051 s)': the pole of the independent linearization."""
    p_stated = said(r"\(([\d.]+) 1/s for the BalanceBug")
    ts_stated = said(r"sample_time <= ([\d.]+) s\)")
    A, _ = bb_model.linearized()
    p = max(np.linalg.eigvals(A).real)
    print(f"BalanceBug fastest unstable pole {p:.4f} 1/s (README {p_stated}); 0.5 / p = {0.5 / p:.4f} s")
    assert p == pytest.approx(p_stated, abs=0.005) and 0.5 / p == pytest.approx(ts_stated, abs=5e-4)


@pytest.mark.parametrize("robot, force, friction", [("balancebug", r"T / r = ([\d.]+) N", r"a tyre's ([\d.]+) N"),
                                                    ("nxtway_gs", r"\(BalanceBug\) and ([\d.]+) N \(NXTway-GS\)",
                                                     r"a tyre's [\d.]+ N and ([\d.]+) N of")])
def test_readme_torque_limit_against_tyre_friction(robot, force, friction):
    """'MPC turns at the torque limit, T / r = 11.9 N (BalanceBug) and 9.5 N (NXTway-GS) against
    a tyre's 6.4 N and 3.2 N of friction': closed forms, friction 1.0 times half the weight."""
    from twabr_drake.model.urdf import FRICTION

    p = load_params(robot)
    push = p.torque_limit / p.r
    grip = FRICTION * (p.M + 2 * p.m) * p.g / 2
    print(f"{robot}: T / r = {push:.3f} N, tyre friction {grip:.3f} N")
    assert push == pytest.approx(said(force), abs=0.05) and grip == pytest.approx(said(friction), abs=0.05)
    assert FRICTION == said(r"point contacts with friction ([\d.]+)")


@pytest.mark.parametrize("robot, pattern", [("balancebug", r"0\.5 rad ([\d.]+) / [\d.]+ s \(BalanceBug\)"),
                                            ("nxtway_gs", r"and ([\d.]+) / [\d.]+ s \(NXTway-GS\)")])
def test_readme_time_to_fall_of_the_euler_lagrange_plant(robot, pattern):
    """'Motors off, from 0.05 rad: time to fall to 0.5 rad 0.2961 / 0.2960 s (BalanceBug) and
    0.3946 / 0.3940 s (NXTway-GS)': the first figure (the Euler-Lagrange plant) by solve_ivp
    on the equations of motion, the robot as the URDF has it (tests/test_multibody.py)."""
    import scipy.integrate

    from twabr_drake.model.urdf import wheel_inertia

    stated = said(pattern)
    p = load_params(robot)
    p = p.replace(Jwd=wheel_inertia(p)[1] - p.Jrd)
    model = Model(p)
    x0 = np.zeros(6)
    x0[THETA] = 0.05
    event = lambda t, s: s[THETA] - 0.5
    event.terminal = True
    sol = scipy.integrate.solve_ivp(lambda t, s: model.f(s, (0.0, 0.0)), (0, 5), x0, events=event, rtol=1e-10,
                                    atol=1e-12)
    t_fall = float(sol.t_events[0][0])
    print(f"{robot}: falls to 0.5 rad in {t_fall:.5f} s (README {stated})")
    assert t_fall == pytest.approx(stated, abs=5e-5)


def test_readme_default_lqr_with_one_sample_of_delay_does_not_settle(balancebug, bb_model):
    """'twabr simulate --controller lqr --delay --theta0 0.02 does not settle (19 % of the
    samples saturated, a limit cycle)'. The independent loop with one sample of delay (the
    plant gets sat(command(k-1)) over [t_k, t_(k+1))) does not settle either (the delay
    margin of 0 samples) and saturates as many samples; two samples would saturate far more
    (what --delay gave before issue 22: 65 %)."""
    stated = said(r"does not settle \((\d+) % of the samples saturated")
    d = design("--controller", "lqr")
    K, N = np.array(d["K"]), np.array(d["N"])
    one = simulate(bb_model, K, N, theta0=0.02, duration=10.0, delay=True)
    assert settling_time(one, (0.0, 0.0)) is None and not one.fell
    two = _two_sample_delay_run(bb_model, K, 0.02, 10.0)
    out = cli_json("simulate", "--controller", "lqr", "--delay", "--theta0", 0.02)
    saturated = lambda c: 100 * np.mean(np.any(np.abs(c) >= balancebug.torque_limit * (1 - 1e-9), axis=1))
    print(f"lqr with delay: one sample {saturated(one.command):.1f} % saturated, two samples "
          f"{saturated(two):.1f} %, twabr simulate --delay {100 * out['saturated_fraction']:.1f} % (README {stated} %)")
    assert out["settling_time"] is None and not out["fell"]
    assert 100 * out["saturated_fraction"] == pytest.approx(stated, abs=1.0)
    assert saturated(one.command) == pytest.approx(stated, abs=1.5)
    assert saturated(two) > stated + 20  # the two-sample loop is another, and not what --delay gives


def _two_sample_delay_run(model, K, theta0, duration):
    """State feedback whose sat(command(k)) reaches the plant over [t_(k+2), t_(k+3)); the commands."""
    import scipy.integrate

    x = np.zeros(6)
    x[THETA] = theta0
    line = [np.zeros(2), np.zeros(2)]
    commands = []
    for _ in range(int(round(duration / model.Ts)) + 1):
        command = -K @ x
        commands.append(command)
        line.append(np.clip(command, -model.limit, model.limit))
        u = line.pop(0)
        x = scipy.integrate.solve_ivp(lambda t, s: model.f(s, u), (0, model.Ts), x, rtol=1e-9, atol=1e-11).y[:, -1]
    return np.array(commands)


# ------------------------------------------------------------------ the design --auto table
# Checked where the runs are made: tests/test_design.py::test_auto_design_performs_the_maneuver
# (one --auto per robot and controller) calls check_auto_table_row with its outputs.

AUTO_ROBOT = {"nxtway_gs": "NXTway-GS", "balancebug": "BalanceBug"}
AUTO_ROW = re.compile(r"\| (NXTway-GS|BalanceBug) \| ([a-z, ]+?)(?: \([^|]*\))? \| ([\d.]+)(?: \([^|]*\))? \| "
                      r"([\d.]+) s \| ([\d., ]+?) N m(?: \([^|]*\))? \| ([^|]+?) \|")


def _half_unit(text):
    return 0.5 * 10 ** -(len(text.split(".")[1]) if "." in text else 0)


def auto_table_row(robot, controller):
    """(scale, settling, torque, limited_by) as the README's table prints them (strings)."""
    for name, controllers, scale, settling, torques, limited in AUTO_ROW.findall(README):
        names = [c.strip() for c in controllers.split(",")]
        if name == AUTO_ROBOT[robot] and controller in names:
            torques = [t.strip() for t in torques.split(",")]
            return scale, settling, torques[names.index(controller) if len(torques) > 1 else 0], limited
    raise AssertionError(f"the README's --auto table has no row for {robot} {controller}")


def check_auto_table_row(robot, controller, auto, simulated, gains, step=(1.0, 1.5708)):
    """The README's row against this run of --auto and of simulate --gains, and (except MPC)
    the independent loop with the gains file's K, N, L, K_i: settling (the README's criterion)
    and peak torque."""
    scale, settling, torque, limited = auto_table_row(robot, controller)
    print(f"{robot} {controller}: --auto scale {auto['scale']:.4g}, settling {auto['settling_time']:.3f} s, "
          f"simulate peak torque {simulated['max_abs_torque']:.4f} N m, limited by {auto['limited_by']!r}; "
          f"README {scale}, {settling} s, {torque} N m, {limited!r}")
    if not scale.startswith("1 ") and scale != "1":
        assert auto["scale"] == pytest.approx(float(scale), rel=0.006)
    else:
        assert auto["scale"] == 1.0
    assert auto["settling_time"] == pytest.approx(float(settling), abs=_half_unit(settling) + 1e-9)
    assert simulated["max_abs_torque"] == pytest.approx(float(torque), abs=_half_unit(torque) + 1e-9)
    for word in ("reference check", "torque", "tilt", "final error", "settling", "delay-margin floor",
                 "disk-margin floor", "overshoot limit", "delay check"):
        if word in limited:
            assert word in auto["limited_by"] or (word == "settling" and "slower" in auto["limited_by"]), word
    if controller == "mpc":
        return  # no independent MPC
    p = load_params(robot)
    d = cli_json("design", "--params", robot, "--gains", gains, "--controller", controller)
    L = None if d.get("L") is None else np.array(d["L"])
    K_i = None if d.get("K_i") is None else np.array(d["K_i"])
    run = simulate(Model(p), np.array(d["K"]), np.array(d["N"]), reference=step, theta0=0.05, duration=10.0, L=L,
                   K_i=K_i)
    mine_settling, mine_torque = settling_time(run, step), float(np.max(np.abs(run.u)))
    print(f"  independent loop: settling {mine_settling} s, peak torque {mine_torque:.4f} N m")
    assert mine_settling == pytest.approx(simulated["settling_time"], abs=2 * p.sample_time + 1e-9)
    assert mine_torque == pytest.approx(simulated["max_abs_torque"], abs=1e-3)
    assert mine_settling == pytest.approx(float(settling), abs=_half_unit(settling) + 2 * p.sample_time)


def test_readme_three_db_disk_floor_in_gain_and_phase():
    """'3 dB is x0.71 to x1.41 with +-19.4 deg at once': the balanced disk of +-3 dB, by hand
    from the disk's definition (Seiler, Packard and Gahinet, 'An introduction to disk
    margins', 2020, skew 0: gains (2 - a) / (2 + a) to (2 + a) / (2 - a), phases +-2 atan(a / 2)):
    a / 2 = (k - 1) / (k + 1) with k = 10^(3/20); and the project's disk_from_alpha agrees."""
    from twabr_drake.analysis.margins import disk_from_alpha

    low_said, high_said, phase_said = (said(r"3 dB is x([\d.]+) to x[\d.]+ with", 1),
                                       said(r"3 dB is x[\d.]+ to x([\d.]+) with", 1),
                                       said(r"3 dB is x[\d.]+ to x[\d.]+ with \+-([\d.]+) deg at once", 1))
    k = 10 ** (3 / 20)
    half_alpha = (k - 1) / (k + 1)
    phase = math.degrees(2 * math.atan(half_alpha))
    print(f"3 dB disk: x{1 / k:.4f} to x{k:.4f}, +-{phase:.3f} deg (README x{low_said} to x{high_said}, "
          f"+-{phase_said} deg)")
    assert low_said == pytest.approx(1 / k, abs=0.005) and high_said == pytest.approx(k, abs=0.005)
    assert phase_said == pytest.approx(phase, abs=0.05)
    disk = disk_from_alpha(2 * half_alpha)
    assert disk.gain_range == pytest.approx((1 / k, k), rel=1e-12) and disk.phase_deg == pytest.approx(phase, rel=1e-12)
