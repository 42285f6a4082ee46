"""Issue 22 items 1 and 2: ``--delay`` is one sample, the delay margin agrees with the
simulated loop, ``design --auto`` keeps only robust designs, defaults scaled to the robot,
``simulate``'s exit codes.

References are independent of the code under test: the delayed loop's closed form is an
augmented linear model built here from ``tests/independent.py``'s linearization (central
differences, matrix exponential), eigenvalues by numpy, LQR gains by scipy.
"""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from conftest import run_cli
from independent import C_MEAS, C_TRACK, Model
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import design, simulate_closed_loop

X, V, ALPHA, ALPHA_DOT, THETA, THETA_DOT = range(6)

# Two robots unlike the packaged ones, as their owners would write them (the issue's): a body
# box (depth, width, height, m) of mass M gives Jxx, Jyy, Jzz = M (w^2 + h^2, d^2 + h^2, d^2 + w^2) / 12.
ROBOTS = {
    # hoverboard-sized, 18 kg: a 16 kg body 0.7 m tall on 6.5" hub-motor wheels (1 kg each), 15 N m each
    "heavy": dict(M=16.0, box=(0.2, 0.45, 0.7), m=1.0, r=0.0825, b=0.25, l=0.40, gamma=1.0, Jra=0.0,
                  c=0.02, torque_limit=15.0, sample_time=0.01),
    # geared mini, 0.3 kg: a 0.28 kg body 8 cm tall on 40 mm wheels behind 30:1 gears, 0.15 N m at the
    # wheel, at 200 Hz (it falls twice as fast as the BalanceBug: p = 13.7 1/s)
    "light": dict(M=0.28, box=(0.03, 0.06, 0.08), m=0.01, r=0.02, b=0.045, l=0.045, gamma=30.0, Jra=1e-8,
                  c=0.0005, torque_limit=0.15, sample_time=0.005),
}
PACKAGED = ("balancebug", "nxtway_gs")
CONTROLLERS = ("pole", "observer", "lqr", "lqi", "mpc")
# The step --auto tunes for: 1 m and a quarter turn; 0.3 m for the 9 cm mini robot, whose pole
# placement cannot keep both the disk-margin floor and half the tilt limit on a 1 m step
# (simulate and run shape such a step).
STEPS = {"balancebug": (1.0, 1.5708), "nxtway_gs": (1.0, 1.5708), "heavy": (1.0, 1.5708), "light": (0.3, 1.5708)}
# The NXTway-GS's full-state pole placement: on 1 m no candidate keeps both the torque limit and
# the disk-margin floor (its file's poles: +-1.87 dB), on 0.5 m one does.
STEP_OF = {("nxtway_gs", "pole"): (0.5, 1.5708)}
THETA0 = 0.05  # rad, the --auto runs' and the delayed check's initial tilt
ROBUSTNESS_SAMPLES = 50
MIN_SUCCESS = 0.95
# The done-when's floor: a design at the default floor of 1 sample has nothing left once
# --delay takes that sample, and +-20 % of model error then breaks it: measured at the default,
# robustness --delay gave 58 % (the mini robot's LQI), 94 % (the BalanceBug's LQR, R x4) and 82 %
# (the mini robot's observer at Ts = 10 ms), and the BalanceBug's MPC fell with --delay; at
# 2 samples every case measured succeeded 100 %. So the done-when asks --auto for 2.
DONE_WHEN_FLOORS = ("--min-delay-margin", 2)


def robot_file(path, name):
    """The robot file of ``ROBOTS[name]`` at ``path``; a packaged robot's name as it is."""
    if name in PACKAGED:
        return name
    s = ROBOTS[name]
    d, w, h = s["box"]
    M, m, r = s["M"], s["m"], s["r"]
    values = dict(M=M, m=m, r=r, b=s["b"], l=s["l"], g=9.81, Jxx=M * (w**2 + h**2) / 12,
                  Jyy=M * (d**2 + h**2) / 12, Jzz=M * (d**2 + w**2) / 12, Jwa=m * r**2 / 2, Jwd=m * r**2 / 4,
                  Jra=s["Jra"], Jrd=0.0, gamma=s["gamma"], c_r=s["c"], c_l=s["c"], torque_limit=s["torque_limit"],
                  sample_time=s["sample_time"])
    file = path / f"{name}.yaml"
    file.write_text("".join(f"{key}: {value!r}\n" for key, value in values.items()))
    return file


def independent_pitch_rate(params):
    """The largest real eigenvalue of the independent linearization (central differences)."""
    A, _ = Model(params).linearized()
    return float(np.max(np.real(np.linalg.eigvals(A))))


def _delayed_model(A_d, B_d, K, samples):
    """z(k+1) = F z(k) with z = [x; q_1 .. q_d]: the plant gets q_d, q_1(k+1) = -K x(k)."""
    n, m = B_d.shape
    size = n + samples * m
    F = np.zeros((size, size))
    F[:n, :n] = A_d
    if samples == 0:
        F[:n, :n] -= B_d @ K
        return F
    F[:n, size - m:] = B_d
    F[n:n + m, :n] = -K
    for i in range(1, samples):
        F[n + i * m:n + (i + 1) * m, n + (i - 1) * m:n + i * m] = np.eye(m)
    return F


def _linear_run(F, x0, steps):
    z = np.zeros(F.shape[0])
    z[:6] = x0
    out = [z[:6].copy()]
    for _ in range(steps):
        z = F @ z
        out.append(z[:6].copy())
    return np.array(out)


@pytest.mark.parametrize("controller", ["lqr", "pole"])
def test_delay_is_one_sample_against_the_augmented_model(controller):
    """A small tilt (linear regime) on the nonlinear loop with --delay follows
    x(k+1) = A_d x(k) + B_d u(k-1), u(k) = -K x(k), u(-1) = 0 (one sample), not the
    two-sample model; without --delay it follows A_d - B_d K."""
    params = load_params()
    model = Model(params)
    A_d, B_d = model.discrete()
    theta0, steps = 1e-3, 60
    x0 = np.zeros(6)
    x0[THETA] = theta0
    for delay, samples in ((True, 1), (False, 0)):
        options = LoopOptions(controller, delay=delay)
        gains = design(params, options)
        run = simulate_closed_loop(params, options, theta0=theta0, duration=steps * params.sample_time,
                                   gains=gains, accuracy=1e-9)
        simulated = np.asarray(run.logs["state"]).T[:steps + 1]  # x(k) at t_k
        expected = _linear_run(_delayed_model(A_d, B_d, gains.K, samples), x0, steps)
        other = _linear_run(_delayed_model(A_d, B_d, gains.K, samples + 1), x0, steps)
        scale = np.max(np.abs(expected), axis=0) + 1e-12
        error = np.max(np.abs(simulated - expected) / scale)
        distinct = np.max(np.abs(other - expected) / scale)
        print(f"{controller} delay={delay}: relative error {error:.2e} to the {samples}-sample model, "
              f"{distinct:.2e} between it and the {samples + 1}-sample one")
        assert error < 5e-3
        assert distinct > 20 * error


# ---------------------------------------------------------------- the delay margin and the simulated loop

def _spectral_radius(F):
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def independent_delayed_radius(A_d, B_d, K, Ts, samples, L=None, K_i=None):
    """Spectral radius of the loop with ``samples`` of actuation delay, built here: the plant
    gets q_d, q_1(k+1) = u(k); u(k) = -K x(k) (- K_i xi(k): LQI, xi(k+1) = xi(k) - Ts C_t x(k)),
    or -K xh(k) with the prediction observer xh(k+1) = A xh + B u(k) + L C (x - xh) (fed the command)."""
    n, m = B_d.shape
    blocks = [n] + ([n] if L is not None else []) + ([2] if K_i is not None else []) + [m] * samples
    size = sum(blocks)
    F = np.zeros((size, size))
    F[:n, :n] = A_d
    if samples:
        F[:n, size - m:] = B_d
    at = n
    if L is not None:
        obs = slice(at, at + n)
        gain = -K  # u = gain @ xh
        u_of = np.zeros((m, size))
        u_of[:, obs] = gain
        F[obs, :n] = L @ C_MEAS
        F[obs, obs] = A_d - L @ C_MEAS
        F[obs, :] += B_d @ u_of
        at += n
    else:
        u_of = np.zeros((m, size))
        u_of[:, :n] = -K
    if K_i is not None:
        q = slice(at, at + 2)
        F[q, :n] = -Ts * C_TRACK
        F[q, q] = np.eye(2)
        u_of[:, q] = -K_i
        at += 2
    if samples == 0:
        F[:n, :] += B_d @ u_of
    else:
        F[at:at + m, :] = u_of
        for i in range(1, samples):
            F[at + i * m:at + (i + 1) * m, at + (i - 1) * m:at + i * m] = np.eye(m)
    return _spectral_radius(F)


def test_delay_margin_agrees_with_the_simulated_loop():
    """The BalanceBug's default LQR has a delay margin of 0 samples: its loop with one sample of
    delay is unstable (independent eigenvalues) and ``simulate --delay`` does not settle (exit 5);
    R x4 gives 1 sample: stable with one, unstable with two, and ``simulate --delay`` settles."""
    params = load_params()
    A_d, B_d = Model(params).discrete()
    for factor, margin in ((1.0, 0), (4.0, 1)):
        R = factor * np.diag([1 / 0.4**2] * 2)
        weights = f"{float(R[0, 0])!r},{float(R[1, 1])!r}"
        d = json.loads(run_cli("design", "--controller", "lqr", "--R", weights, "--json", check=True).stdout)
        K = np.array(d["K"])
        radii = [independent_delayed_radius(A_d, B_d, K, params.sample_time, k) for k in range(3)]
        print(f"lqr R x{factor:g}: delay margin {d['margins']['delay_margin_samples']}, independent spectral radii "
              f"with 0, 1, 2 samples {np.round(radii, 5)}")
        assert d["margins"]["delay_margin_samples"] == margin
        assert all(r < 1 for r in radii[:margin + 1]) and radii[margin + 1] > 1
        proc = run_cli("simulate", "--controller", "lqr", "--R", weights, "--delay", "--theta0", 0.02, "--json")
        assert proc.returncode == (5 if margin == 0 else 0), proc.stderr


# ---------------------------------------------------------------- simulate's exit codes

def test_simulate_exit_codes_0_4_5():
    """0: settled; 4: the robot fell over; 5: the loop did not settle, with why on stderr."""
    settled = run_cli("simulate", "--controller", "pole", "--theta0", 0.05)
    assert settled.returncode == 0 and settled.stderr == ""
    fell = run_cli("simulate", "--controller", "pole", "--theta0", 1.2, "--duration", 3)
    assert fell.returncode == 4 and "fell over" in fell.stderr
    cycle = run_cli("simulate", "--controller", "lqr", "--delay", "--theta0", 0.02)
    assert cycle.returncode == 5
    line = cycle.stderr.strip()
    assert len(line.splitlines()) == 1 and "did not settle within 10 s" in line and "exit code 5" in line
    assert "% of samples at the 0.4 N m torque limit" in line and "delay margin" in line
    assert "|theta| 0.0365 rad at the end" in line and "19 % of samples" in line  # the README's example
    short = run_cli("simulate", "--controller", "pole", "--ref-x", 1, "--duration", 0.5)
    assert short.returncode == 5 and "mm off the reference" in short.stderr
    helptext = run_cli("simulate", "--help").stdout
    assert "4 the robot fell over" in helptext and "5 the loop did not settle" in helptext


# ---------------------------------------------------------------- floors: warnings, flags, the report

def test_design_and_analyze_warn_in_one_line_below_the_floors():
    for command in ("design", "analyze"):
        below = run_cli(command, "--controller", "lqr", check=True)
        lines = below.stderr.strip().splitlines()
        assert len(lines) == 1 and f"twabr {command}: warning" in lines[0]
        assert "delay-margin floor: 0 samples < --min-delay-margin 1" in lines[0]
        above = run_cli(command, "--controller", "pole", check=True)
        assert "warning" not in above.stderr


def test_auto_reports_margins_and_the_floor_that_stopped_a_faster_design():
    """The BalanceBug's LQR: every candidate of R x1 that passes the reference check is below
    the delay-margin floor (its default's margin is 0 samples), so --auto picks another tier;
    each candidate carries its margins in the JSON, the chosen one is at or above every floor."""
    out = json.loads(run_cli("design", "--controller", "lqr", "--auto", "--maneuver", "1,1.5708", "--json",
                             check=True, timeout=900).stdout)["auto"]
    assert out["tier"] != "R x1" and out["tiers_skipped"][0]["tier"] == "R x1"
    assert "delay-margin floor" in out["tiers_skipped"][0]["why"]
    assert out["floors"] == {"min_delay_margin": 1, "min_disk_margin_db": 3.0, "max_overshoot_percent": 10.0}
    assert out["margins"]["delay_margin_samples"] >= 1 and out["margins"]["disk_margin_db"] >= 3.0
    assert out["overshoot_percent"] <= 10.0
    first_tier = [t for t in out["tried"] if t["tier"] == "R x1"]
    assert first_tier and not any(t["ok"] for t in first_tier)
    assert any("delay-margin floor: 0 samples" in t["reason"] for t in first_tier)
    assert all(t["disk_margin_db"] is not None for t in out["tried"])
    # a stricter floor is kept: no candidate with less passes
    strict = json.loads(run_cli("design", "--controller", "lqr", "--auto", "--maneuver", "1,1.5708", "--json",
                                "--min-delay-margin", 2, check=True, timeout=900).stdout)["auto"]
    assert strict["margins"]["delay_margin_samples"] >= 2
    assert all(t["delay_margin_samples"] >= 2 for t in strict["tried"] if t["ok"])
    assert any("delay-margin floor: 1 sample < --min-delay-margin 2" in t["reason"] for t in strict["tried"])


def test_the_overshoot_limit_refuses_a_design():
    """A run that settles but overshoots the distance step by 37 % (the issue's hoverbot LQI)
    fails the 10 % limit, and passes a 40 % one; a zero step has no overshoot to judge."""
    from twabr_drake.analysis.floors import Floors
    from twabr_drake.studies.autotune import _judge

    run = {"fell": False, "saturated_fraction": 0.0, "settling_time": 4.0, "final_error": [0.0, 0.0, 0.0],
           "overshoot_x": 0.37, "t_final": 10.0}
    ok, reason, _ = _judge(LoopOptions("lqi"), run, 10.0, Floors())
    assert not ok and reason.startswith("the overshoot limit: 37") and reason.endswith("% > --max-overshoot 10 %")
    assert _judge(LoopOptions("lqi"), run, 10.0, Floors(max_overshoot=40.0))[0]
    assert _judge(LoopOptions("lqi"), {**run, "overshoot_x": None}, 10.0, Floors(max_overshoot=0.0))[0]
    bad = run_cli("design", "--controller", "lqr", "--auto", "--maneuver", "1,0", "--max-overshoot", "-1")
    assert bad.returncode == 2 and "--max-overshoot" in bad.stderr


# ---------------------------------------------------------------- defaults scaled to the robot

def test_the_balancebugs_scaled_defaults_are_the_fixed_ones():
    """The fixed defaults were the BalanceBug's: scaled to it they are unchanged, and the
    reference pitch rate is the packaged file's (independent linearization)."""
    from twabr_drake.controllers.lqi.design import DEFAULT_Q_I
    from twabr_drake.controllers.lqr.design import DEFAULT_Q, DEFAULT_R
    from twabr_drake.controllers.pole.settings import DEFAULT_POLES
    from twabr_drake.controllers.robot_defaults import (REFERENCE_PITCH_RATE, default_observer_poles,
                                                        robot_defaults)
    from twabr_drake.controllers.lqi.settings import LqiSettings
    from twabr_drake.controllers.pole.settings import PoleSettings
    from twabr_drake.estimation.observer import DEFAULT_OBSERVER_POLES

    params = load_params()
    assert independent_pitch_rate(params) == pytest.approx(REFERENCE_PITCH_RATE, rel=1e-6)
    lqi = robot_defaults(LqiSettings, params)
    np.testing.assert_allclose(lqi["Q"], DEFAULT_Q, rtol=1e-9)
    np.testing.assert_allclose(lqi["R"], DEFAULT_R, rtol=1e-12)
    np.testing.assert_allclose(lqi["Q_i"], DEFAULT_Q_I, rtol=1e-9)
    np.testing.assert_allclose(robot_defaults(PoleSettings, params)["poles"], DEFAULT_POLES, rtol=1e-9)
    np.testing.assert_allclose(default_observer_poles(params), DEFAULT_OBSERVER_POLES, rtol=1e-9)


@pytest.mark.parametrize("name", ["heavy", "light", "nxtway_gs"])
def test_brysons_rule_from_the_robot_file(tmp_path, name):
    """Q, R from the file's size, torque limit and time scale (Bryson: 1 / excursion^2), as the
    module documents, checked against the robot's numbers and the independent pitch rate;
    the CLI's default design uses them."""
    file = robot_file(tmp_path, name)
    params = load_params(file)
    p = independent_pitch_rate(params)
    if name == "nxtway_gs":
        assert p == pytest.approx(7.43, abs=0.005)  # the README's figure
    ratio = 9.815817593579771 / p  # the BalanceBug's pitch rate over this robot's
    tilt = 0.8 / 16
    excursions = [params.l, params.l / (0.2 * ratio), 0.1, 0.1 / (0.1 * ratio), tilt, tilt / (0.05 * ratio)]
    d = json.loads(run_cli("design", "--params", file, "--controller", "lqr", "--json", check=True).stdout)
    Q = np.array(d["control"]["Q"])
    R = np.array(d["control"]["R"])
    np.testing.assert_allclose(Q, 1 / np.array(excursions) ** 2, rtol=1e-6)
    np.testing.assert_allclose(R, [1 / params.torque_limit**2] * 2, rtol=1e-12)
    pole = json.loads(run_cli("design", "--params", file, "--controller", "pole", "--json", check=True).stdout)
    if name != "nxtway_gs":  # the NXTway-GS file gives its own poles
        np.testing.assert_allclose(sorted(np.array(pole["poles_s"])[:, 0]),
                                   sorted(np.array([-2.5, -3.5, -4.0, -5.0, -10.0, -14.0]) / ratio), rtol=1e-6)
    observer = json.loads(run_cli("design", "--params", file, "--controller", "observer", "--json",
                                  check=True).stdout)
    if name != "nxtway_gs":
        np.testing.assert_allclose(np.array(observer["observer_poles_s"])[:, 0],
                                   np.array([-20.0, -22.0, -24.0, -26.0, -28.0, -30.0]) / ratio, rtol=1e-6)


# ---------------------------------------------------------------- the done-when

def _step(robot, controller):
    return STEP_OF.get((robot, controller), STEPS[robot])


# s, else 10 (tests/test_design.py's AUTO_DURATIONS): the NXTway-GS's LQR settles in about 5 s
# but creeps to within --auto's 1 mm only after 10 s
DURATION_OF = {("nxtway_gs", "lqr"): 20.0}


def _duration(robot, controller):
    return ("--duration", DURATION_OF[(robot, controller)]) if (robot, controller) in DURATION_OF else ()


def _auto(tmp_path, robot, controller, floors=()):
    file = robot_file(tmp_path, robot)
    x, a = _step(robot, controller)
    gains = tmp_path / f"{robot}_{controller}.yaml"
    proc = run_cli("design", "--params", file, "--controller", controller, "--auto", "--maneuver", f"{x},{a}",
                   "--theta0", THETA0, "--output", gains, "--json", *floors, *_duration(robot, controller),
                   timeout=3600)
    assert proc.returncode == 0, proc.stderr
    assert len(proc.stderr) < 450  # a failure would be one short line
    return file, gains, json.loads(proc.stdout)


def _check_margins_independently(file, out, controller):
    """The chosen design's delay margin of at least one sample, by eigenvalues built here."""
    if controller == "mpc":
        return  # its law is a QP's solution; its margins are those of its unconstrained LQR (analyze)
    params = load_params(file)
    A_d, B_d = Model(params).discrete()
    K = np.array(out["K"])
    L = None if out.get("L") is None else np.array(out["L"])
    K_i = None if out.get("K_i") is None else np.array(out["K_i"])
    radius = independent_delayed_radius(A_d, B_d, K, params.sample_time, 1, L=L, K_i=K_i)
    assert radius < 1, radius


# The whole done-when study: 20 cases, about an hour on the 2-core machine, so not in the README's
# test command; run it with TWABR_DONE_WHEN=1 pytest -m slow -s tests/test_robust_design.py.
# Its two failures of 15 Dec (the heavy robot's lqi found no design settling within 10 s; the
# BalanceBug's MPC fell under simulate --delay) are fixed by LQI's fallback tiers (a ten times
# faster integrator) and --auto's delay check; the quick tests below keep both.


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("TWABR_DONE_WHEN"), reason="the done-when study (about an hour): "
                    "TWABR_DONE_WHEN=1 pytest -m slow -s tests/test_robust_design.py")
@pytest.mark.parametrize("robot,controller", [(r, c) for r in [*PACKAGED, *ROBOTS] for c in CONTROLLERS])
def test_done_when_auto_designs_keep_the_floors_and_survive_the_delay(tmp_path, robot, controller):
    """Issue 22's done-when: design --auto succeeds; the chosen design has a delay margin of at
    least 1 sample (independent eigenvalues) and the disk-margin floor; simulate --delay with
    it settles (exit 0); robustness --delay --samples 50 with it succeeds at least 95 %
    (``DONE_WHEN_FLOORS``: --auto asked for 2 samples of delay margin)."""
    file, gains, out = _auto(tmp_path, robot, controller, DONE_WHEN_FLOORS)
    auto = out["auto"]
    assert auto["margins"]["delay_margin_samples"] >= 1 and auto["margins"]["disk_margin_db"] >= 3.0
    _check_margins_independently(file, out, controller)
    x, a = _step(robot, controller)
    sim = run_cli("simulate", "--params", file, "--gains", gains, "--controller", controller, "--delay",
                  "--theta0", THETA0, "--ref-x", x, "--ref-alpha", a, "--json", *_duration(robot, controller),
                  timeout=1800)
    assert sim.returncode == 0, sim.stderr
    rob = run_cli("robustness", "--params", file, "--gains", gains, "--controller", controller, "--delay",
                  "--samples", ROBUSTNESS_SAMPLES, "--workers", 1, "--json", *_duration(robot, controller),
                  timeout=3600)
    assert rob.returncode == 0, rob.stderr[-2000:]
    rate = json.loads(rob.stdout)["success_rate"]
    settled = json.loads(sim.stdout)["settling_time"]
    print(f"{robot} {controller}: {auto['tier'] or '-'} scale {auto['scale']:.3g}, settling {auto['settling_time']:.2f} s, "
          f"delay margin {auto['margins']['delay_margin_samples']}, disk +-{auto['margins']['disk_margin_db']:.2f} dB, "
          f"overshoot {auto['overshoot_percent'] or 0:.1f} %; simulate --delay settles at {settled:.2f} s; "
          f"robustness --delay {100 * rate:.0f} %")
    assert rate >= MIN_SUCCESS


def test_done_when_quick_light_robot_lqi(tmp_path):
    """The unmarked share of the done-when: the mini robot's LQI (the issue's fragile one:
    0 samples of delay margin, 0 of 100 in robustness --delay) now keeps the floors, settles
    with --delay and passes a small robustness --delay study."""
    file, gains, out = _auto(tmp_path, "light", "lqi", DONE_WHEN_FLOORS)
    assert out["auto"]["margins"]["delay_margin_samples"] >= 1 and out["auto"]["margins"]["disk_margin_db"] >= 3
    _check_margins_independently(file, out, "lqi")
    x, a = STEPS["light"]
    sim = run_cli("simulate", "--params", file, "--gains", gains, "--controller", "lqi", "--delay", "--theta0",
                  THETA0, "--ref-x", x, "--ref-alpha", a)
    assert sim.returncode == 0, sim.stderr
    rob = json.loads(run_cli("robustness", "--params", file, "--gains", gains, "--controller", "lqi", "--delay",
                             "--samples", 10, "--workers", 1, "--json", check=True, timeout=900).stdout)
    assert rob["success_rate"] == 1.0


def _simulate_delayed(file, gains, controller, step):
    x, a = step
    return run_cli("simulate", "--params", file, "--gains", gains, "--controller", controller, "--delay",
                   "--theta0", THETA0, "--ref-x", x, "--ref-alpha", a, "--json")


def test_auto_keeps_only_designs_that_settle_with_the_delay(tmp_path):
    """The BalanceBug's MPC at the torque limit: its R x4 tier's fastest candidates have a delay
    margin of 1 sample (the unconstrained law's) yet fall with one sample of delay; --auto's delay
    check refuses them (the reason says so) and the design it keeps settles under simulate --delay."""
    file, gains, out = _auto(tmp_path, "balancebug", "mpc")
    auto = out["auto"]
    refused = [t for t in auto["tried"] if t["reason"].startswith("the delay check: with one sample of delay")]
    print(f"balancebug mpc: {auto['tier']} scale {auto['scale']:.3g}, settling {auto['settling_time']:.2f} s; "
          f"{len(refused)} candidates refused by the delay check, e.g. {refused[0]['reason'] if refused else '-'}")
    assert refused and all(not t["ok"] for t in refused)
    sim = _simulate_delayed(file, gains, "mpc", STEPS["balancebug"])
    assert sim.returncode == 0, sim.stderr


def test_lqi_falls_back_to_a_faster_integrator(tmp_path):
    """The 18 kg robot's LQI: no candidate of the R tiers settles the 1 m step within 10 s at
    2 samples of delay margin (its integrator, scaled by the robot's time scale, is too slow);
    the fallback tiers (Q_i x10) do, and the design keeps the floors and settles with the delay."""
    file, gains, out = _auto(tmp_path, "heavy", "lqi", DONE_WHEN_FLOORS)
    auto = out["auto"]
    print(f"heavy lqi: {auto['tier']} scale {auto['scale']:.3g}, settling {auto['settling_time']:.2f} s, delay margin "
          f"{auto['margins']['delay_margin_samples']}, skipped {[t['tier'] for t in auto['tiers_skipped']]}")
    assert auto["tier"].endswith("Q_i x10")
    assert [t["tier"] for t in auto["tiers_skipped"]][:4] == ["R x1", "R x4", "R x16", "R x64"]
    assert auto["margins"]["delay_margin_samples"] >= 2 and auto["overshoot_percent"] <= 10.0
    _check_margins_independently(file, out, "lqi")
    default_q_i = json.loads(run_cli("design", "--params", file, "--controller", "lqi", "--json",
                                     check=True).stdout)["control"]["Q_i"]
    factor = np.array(out["control"]["Q_i"]) / (auto["scale"] * np.array(default_q_i))
    assert factor[0] == pytest.approx(10.0, rel=1e-9)  # the heading's is 10 times a heading ratio (1, 0.3, 0.1)
    assert min(abs(factor[1] - 10 * r) for r in (1.0, 0.3, 0.1)) < 1e-9
    sim = _simulate_delayed(file, gains, "lqi", STEPS["heavy"])
    assert sim.returncode == 0, sim.stderr


def test_robustness_delay_says_when_the_delay_takes_the_whole_margin():
    """R x4's LQR has a delay margin of exactly 1 sample (independent eigenvalues in
    test_delay_margin_agrees_with_the_simulated_loop): robustness --delay reports it and notes that
    nothing is left for the model error; without --delay no such key or note."""
    weights = f"{4 / 0.4**2!r},{4 / 0.4**2!r}"
    args = ("robustness", "--controller", "lqr", "--R", weights, "--samples", 2, "--workers", 1)
    text = run_cli(*args, "--delay", check=True).stdout
    assert "note: the design's delay margin is 1 sample and --delay takes one" in text
    assert "--min-delay-margin 2" in text
    assert json.loads(run_cli(*args, "--delay", "--json", check=True).stdout)["delay_margin_samples"] == 1
    plain = run_cli(*args, "--json", check=True).stdout
    assert "delay_margin_samples" not in json.loads(plain)
