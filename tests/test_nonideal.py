"""Actuator nonidealities (issue 19 item 2): each block against its closed form, the deadband
compensation against the dead zone it inverts, the limit-cycle detector against signals of
known amplitude and period, and the done-when loop: the observer on the BalanceBug with a
0.02 N m deadband and 0.5 degree of backlash, 60 s, with and without compensation."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pytest
from conftest import REPO, run_cli
from pydrake.systems.analysis import Simulator

from twabr_drake.controllers.deadband_compensation import RAMP_FRACTION, DeadbandCompensation, compensate
from twabr_drake.errors import InputError
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator
from twabr_drake.model.actuators.nonideal import (Backlash, CoulombFriction, Deadband, Nonidealities, dead_zone,
                                                  nonideal_chain)
from twabr_drake.model.params import load_params
from twabr_drake.model.robot_file import load_robot
from twabr_drake.model.plant import ALPHA_DOT, NUM_STATES, THETA_DOT, V
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.simulation.limit_cycle import detect_limit_cycle
from twabr_drake.studies import robustness as rb

PARAMS = load_params()


def _eval(system, torque, state=None):
    context = system.CreateDefaultContext()
    system.GetInputPort("torque").FixValue(context, np.asarray(torque, dtype=float))
    if system.HasInputPort("state"):
        system.GetInputPort("state").FixValue(context, np.zeros(NUM_STATES) if state is None else state)
    return system.GetOutputPort("torque").Eval(context)


# ---------------------------------------------------------------- deadband

def test_deadband_gives_nothing_inside_and_the_command_minus_d_outside():
    d = 0.02
    u = np.array([0.0, 0.0199, 0.02, 0.0201, 0.3, -0.01, -0.02, -0.05])
    expected = np.array([0.0, 0.0, 0.0, 0.0001, 0.28, 0.0, 0.0, -0.03])  # by hand: u - d sign(u) beyond d
    np.testing.assert_allclose(dead_zone(u, d), expected, atol=1e-15)
    for pair in ((0.01, -0.05), (0.3, -0.3), (-0.0201, 0.0)):
        np.testing.assert_allclose(_eval(Deadband(d), pair), dead_zone(pair, d), atol=1e-15)
    np.testing.assert_allclose(_eval(Deadband(d), (0.01, -0.05)), [0.0, -0.03], atol=1e-15)


def test_nonidealities_refuse_bad_values():
    for bad in (dict(deadband=-0.1), dict(backlash=0.6), dict(coulomb_friction=float("nan")), dict(deadband=True)):
        with pytest.raises(InputError, match="actuator\\."):
            Nonidealities(**bad)
    with pytest.raises(InputError, match="no nonideality"):
        nonideal_chain(PARAMS, Nonidealities())


# ---------------------------------------------------------------- Coulomb friction

def test_coulomb_friction_opposes_the_wheels_speed_relative_to_the_body():
    Tc, omega_s = 0.01, 0.05
    friction = CoulombFriction(Tc, PARAMS, smoothing_speed=omega_s)
    state = np.zeros(NUM_STATES)
    state[V], state[ALPHA_DOT], state[THETA_DOT] = 0.1, 0.4, 0.5
    r, b = PARAMS.r, PARAMS.b
    omega_r = (0.1 + b * 0.4) / r - 0.5  # 3.48 rad/s by hand: the wheel turns forward relative to the body
    omega_l = (0.1 - b * 0.4) / r - 0.5  # 1.46 rad/s
    out = _eval(friction, (0.05, -0.05), state)
    np.testing.assert_allclose(out, [0.05 - Tc * math.tanh(omega_r / omega_s),
                                     -0.05 - Tc * math.tanh(omega_l / omega_s)], rtol=1e-12)
    # far beyond omega_s: the full Coulomb torque, against the rotation
    np.testing.assert_allclose(out, [0.05 - Tc, -0.05 - Tc], atol=1e-12)
    state[THETA_DOT] = 10.0  # the body turns faster: the wheels turn backwards relative to it
    np.testing.assert_allclose(_eval(friction, (0.0, 0.0), state), [Tc, Tc], atol=1e-12)
    state[:] = 0.0  # at rest: no friction (the smooth model's zero)
    np.testing.assert_allclose(_eval(friction, (0.02, 0.0), state), [0.02, 0.0], atol=1e-15)


# ---------------------------------------------------------------- backlash

def _backlash_run(backlash, torque_of_step, steps, J, period=1e-3):
    """The Backlash block alone, the wheel held still (state 0): out[k], its output after k updates
    (the k-th used torque_of_step(k - 1))."""
    block = Backlash(backlash, J, PARAMS, period)
    context = block.CreateDefaultContext()
    block.GetInputPort("state").FixValue(context, np.zeros(NUM_STATES))
    simulator = Simulator(block, context)
    out = []
    for k in range(steps):
        block.GetInputPort("torque").FixValue(context, np.array([torque_of_step(k), 0.0]))
        simulator.AdvanceTo(k * period)  # the update at t = k h acts on the torque fixed now
        out.append(block.GetOutputPort("torque").Eval(context)[0])
    return np.array(out)


def test_backlash_transmits_nothing_inside_the_gap_and_the_torque_exactly_after_it():
    g, J, h, tau = math.radians(0.5), PARAMS.Jra * PARAMS.gamma**2, 1e-3, 0.02
    out = _backlash_run(g, lambda k: tau, 12, J, h)
    # from the gap's middle at rest, the motor side covers g/2 at tau (n h)^2 / (2 J): contact at the first
    # n with that >= g/2, n* = ceil(sqrt(g J / tau) / h) (the closed form of uniform acceleration)
    n_star = math.ceil(math.sqrt(g * J / tau) / h - 1e-12)
    assert n_star == 2  # 1.24 ms for the BalanceBug's rotor (3.5e-6 kg m^2) at 0.02 N m
    assert np.all(out[:n_star] == 0.0)  # no transmission inside the gap (update 0 is at t = 0)
    # the impact hands the motor side's momentum J omega = tau n* h to the wheel over one period
    assert out[n_star] == pytest.approx(tau * n_star, rel=1e-12)
    assert np.all(out[n_star + 1:] == tau)  # then the torque, exactly
    # momentum: the wheel has had every bit of the motor's angular impulse (out[k] follows k updates)
    assert np.sum(out) * h == pytest.approx(tau * (len(out) - 1) * h, rel=1e-12)


def test_backlash_reversal_crosses_the_whole_gap_before_transmitting():
    g, J, h, tau = math.radians(0.5), PARAMS.Jra * PARAMS.gamma**2, 2e-4, 0.05
    flip = 50  # engaged on the + side long before this
    out = _backlash_run(g, lambda k: tau if k < flip else -tau, 120, J, h)
    assert out[flip - 1] == tau
    # out[flip] follows the first update with -tau; the full gap g from rest at the + side takes
    # n updates, the first n with tau (n h)^2 / (2 J) >= g; the n-th is the impact
    n_cross = math.ceil(math.sqrt(2 * g * J / tau) / h - 1e-12)
    assert n_cross == 6  # 1.1 ms at 0.05 N m
    assert np.all(out[flip:flip + n_cross - 1] == 0.0)  # nothing while it crosses
    assert out[flip + n_cross - 1] == pytest.approx(-tau * n_cross, rel=1e-12)  # the momentum it gathered
    assert np.all(out[flip + n_cross:] == -tau)


def test_no_backlash_without_a_rotor_inertia():
    params = load_params()
    with pytest.raises(InputError, match="Jra"):
        nonideal_chain(dataclasses.replace(params, Jra=0.0), Nonidealities(backlash=0.01))


# ---------------------------------------------------------------- compensation

def test_compensation_inverts_the_dead_zone_outside_its_ramp():
    d = 0.02
    eps = RAMP_FRACTION * d
    u = np.concatenate([np.linspace(-0.3, -eps, 50), np.linspace(eps, 0.3, 50)])
    np.testing.assert_allclose(dead_zone(compensate(u, d, eps), d), u, atol=1e-15)
    # inside the ramp: u (1 + d / eps), through the dead zone: max(|u| (1 + d/eps) - d, 0) sign(u)
    inner = np.array([-eps / 2, -1e-4, 0.0, 1e-4, eps / 2])
    expected = np.sign(inner) * np.maximum(np.abs(inner) * (1 + d / eps) - d, 0.0)
    np.testing.assert_allclose(dead_zone(compensate(inner, d, eps), d), expected, atol=1e-15)
    np.testing.assert_allclose(_eval(DeadbandCompensation(d), (0.1, -0.1)), [0.12, -0.12], atol=1e-15)
    with pytest.raises(InputError, match="deadband_compensation"):
        DeadbandCompensation(0.0)


# ---------------------------------------------------------------- the limit-cycle detector

def test_detector_finds_a_sine_s_amplitude_and_period():
    t = np.arange(0, 20, 0.01)
    A, P = 0.012, 0.7
    cycle = detect_limit_cycle(t, 0.003 + A * np.sin(2 * np.pi * t / P + 0.3))
    assert cycle is not None
    # sampled at 0.01 s the peak is missed by at most A (1 - cos(pi 0.01 / 0.7)) = 1e-3 A
    assert cycle["amplitude_theta"] == pytest.approx(A, rel=1.1e-3)
    assert cycle["period"] == pytest.approx(P, rel=1e-3)
    assert cycle["cycles"] >= 13  # 10 s of window / 0.7 s, less the partial ones


def test_detector_reports_none_for_a_decaying_response_noise_and_rest():
    t = np.arange(0, 20, 0.01)
    assert detect_limit_cycle(t, 0.05 * np.exp(-t / 2.0) * np.sin(2 * np.pi * t / 0.7)) is None
    # slow decay (time constant 6 s): above the amplitude floor all along, still not sustained
    assert detect_limit_cycle(t, 0.05 * np.exp(-t / 6.0) * np.sin(2 * np.pi * t / 0.7)) is None
    rng = np.random.default_rng(1)
    assert detect_limit_cycle(t, 1e-3 * rng.normal(size=t.size)) is None  # irregular crossings
    assert detect_limit_cycle(t, np.full(t.size, 0.01)) is None
    assert detect_limit_cycle(t, 1e-6 * np.sin(2 * np.pi * t / 0.7)) is None  # below MIN_AMPLITUDE


# ---------------------------------------------------------------- the done-when loop

DEADBAND, BACKLASH = 0.02, math.radians(0.5)
DONE_WHEN_DURATION = 60.0
UPRIGHT_BOUND = 0.35  # rad (20 deg): "stays upright" with margin to the 90 deg fall


def done_when_runs(duration=DONE_WHEN_DURATION):
    """The observer loop on the BalanceBug, 0.02 N m deadband and 0.5 deg backlash, from a 0.05 rad tilt:
    {compensation N m: SimulationResult} without and with deadband compensation."""
    runs = {}
    for compensation in (0.0, DEADBAND):
        options = LoopOptions(controller="observer", nonideal=Nonidealities(deadband=DEADBAND, backlash=BACKLASH),
                              deadband_compensation=compensation)
        runs[compensation] = simulate_closed_loop(PARAMS, options, theta0=0.05, duration=duration)
    return runs


@pytest.mark.slow
def test_done_when_observer_balancebug_deadband_backlash_60s():
    runs = done_when_runs()
    cycles = {}
    for compensation, result in runs.items():
        theta = result.logs["state"][4]
        assert not result.metrics["fell"] and result.t[-1] == pytest.approx(DONE_WHEN_DURATION)
        assert np.max(np.abs(theta)) < UPRIGHT_BOUND
        cycles[compensation] = detect_limit_cycle(result.t, theta)
        print(f"deadband {DEADBAND} N m, backlash {math.degrees(BACKLASH):.1f} deg, compensation {compensation} N m: "
              f"limit cycle {cycles[compensation]}, max |theta| {np.max(np.abs(theta)):.4f} rad, "
              f"wall {result.extra['sim_wall_time_s']:.1f} s")
    # without compensation the loop rides the dead zone: a large, slow limit cycle
    plain, compensated = cycles[0.0], cycles[DEADBAND]
    assert plain is not None and plain["amplitude_theta"] > 0.05
    # with it the dead zone is undone outside the ramp |u| < 0.1 d: what is left (the ramp's, and
    # the backlash's) is at least 10x smaller, or gone
    assert compensated is None or compensated["amplitude_theta"] < plain["amplitude_theta"] / 10
    # the README's figures (section "Deadband, backlash and Coulomb friction"), to tolerances from their
    # physics, not from one quiet run: a cycle through a dead zone is a relaxation cycle whose events
    # (the command crossing +-d) shift with rounding; independent integrators give periods 0.17 s
    # and amplitudes 1.3 % apart (docs/testing.md), another machine's numpy 0.09 s (issue 29).
    stated = readme_cycle_figures()
    theta_max = np.max(np.abs(runs[DEADBAND].logs["state"][4]))
    print(f"README: {stated}")
    assert plain["amplitude_theta"] == pytest.approx(stated["plain_amplitude"], rel=CYCLE_AMPLITUDE_RTOL)
    assert plain["period"] == pytest.approx(stated["plain_period"], abs=CYCLE_PERIOD_ATOL)
    assert compensated["amplitude_theta"] == pytest.approx(stated["compensated_amplitude"], rel=CYCLE_AMPLITUDE_RTOL)
    assert compensated["period"] == pytest.approx(stated["compensated_period"], abs=CYCLE_PERIOD_ATOL)
    assert theta_max == pytest.approx(stated["peak_tilt"], abs=5e-5)  # the initial tilt: the printed digit


CYCLE_AMPLITUDE_RTOL = 0.05
CYCLE_PERIOD_ATOL = 0.25  # s


def readme_cycle_figures() -> dict:
    """The limit-cycle figures the README states (section "Deadband, backlash and Coulomb friction")."""
    readme = " ".join((REPO / "README.md").read_text().split())
    section = readme[readme.index("### Deadband, backlash and Coulomb friction"):]
    section = section[:section.index("### ", 4)]
    m = re.search(r"amplitude ([\d.]+) rad \([\d.]+ deg\) and period ([\d.]+) s; with `--deadband-compensation "
                  r"[\d.]+` the cycle that is left has amplitude ([\d.]+) rad \([\d.]+ deg\) and period ([\d.]+) s "
                  r"\(peak tilt ([\d.]+) rad.*?The backlash alone leaves a cycle of amplitude ([\d.e+-]+) rad and "
                  r"period ([\d.]+) s", section)
    assert m, "the README's limit-cycle sentence changed its form"
    keys = ("plain_amplitude", "plain_period", "compensated_amplitude", "compensated_period", "peak_tilt",
            "backlash_amplitude", "backlash_period")
    return dict(zip(keys, map(float, m.groups())))


def test_backlash_alone_leaves_a_limit_cycle_of_microradians():
    """0.5 deg of backlash with no deadband: the rotor's impacts keep a tiny, fast cycle going."""
    options = LoopOptions(controller="observer", nonideal=Nonidealities(backlash=BACKLASH))
    result = simulate_closed_loop(PARAMS, options, theta0=0.05, duration=20.0)
    cycle = detect_limit_cycle(result.t, result.logs["state"][4])
    print(f"backlash {math.degrees(BACKLASH):.1f} deg alone: limit cycle {cycle}")
    assert cycle is not None and 1e-5 < cycle["amplitude_theta"] < 1e-4
    stated = readme_cycle_figures()
    # the impacts' cycle: its period is set by the 1 ms update and the play (to a few updates), its
    # amplitude by the impacts' momentum, a fraction of it
    assert cycle["period"] == pytest.approx(stated["backlash_period"], abs=0.005)
    assert cycle["amplitude_theta"] == pytest.approx(stated["backlash_amplitude"], rel=0.1)


# ---------------------------------------------------------------- the emulator

def _emulator_run(settings, torque, steps=40):
    """The robot emulator's physics, armed, with ``torque`` held (N m): the true state after ``steps``."""
    emulator = RobotEmulator(PARAMS, settings)
    emulator.armed = emulator.ever_armed = True
    emulator.torque = np.asarray(torque, dtype=float)
    for _ in range(steps):
        emulator.last_command_time = emulator.t  # a host that keeps commanding: no watchdog
        emulator.step(emulator.t)
    return emulator.state()


def test_emulator_deadband_takes_d_off_the_command():
    # the dead zone is exact: 0.05 N m through a 0.02 N m deadband is 0.03 N m on an ideal robot
    with_deadband = _emulator_run(EmulatorSettings(deadband=0.02, theta0=0.01), (0.05, -0.05))
    ideal = _emulator_run(EmulatorSettings(theta0=0.01), (0.03, -0.03))
    np.testing.assert_allclose(with_deadband, ideal, rtol=1e-9, atol=1e-12)
    assert abs(ideal[2]) > 0.01  # it turned: the comparison means something
    # a command inside the deadband moves nothing: the robot falls as if unpowered
    inside = _emulator_run(EmulatorSettings(deadband=0.02, theta0=0.01), (0.019, 0.019))
    np.testing.assert_allclose(inside, _emulator_run(EmulatorSettings(theta0=0.01), (0.0, 0.0)), rtol=1e-9,
                               atol=1e-12)


def test_emulator_refuses_bad_nonidealities():
    with pytest.raises(InputError, match="--backlash"):
        EmulatorSettings(backlash=0.6)
    with pytest.raises(InputError, match="--coulomb-friction"):
        EmulatorSettings(coulomb_friction=-1.0)


# ---------------------------------------------------------------- robustness --spec

SPEC = """parameters:
  M: {uniform: [0.9, 1.1]}
nonidealities:
  deadband: {uniform: [0.01, 0.03]}
  backlash: {normal: [0.005, 0.001]}
"""


def test_spec_varies_the_nonidealities_as_values(tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text(SPEC)
    spec = rb.load_spec(path)
    assert spec.nonideal["deadband"].bounds == (0.01, 0.03)
    assert spec.nonideal["backlash"].bounds == pytest.approx((0.002, 0.008))  # mean -+ 3 std
    tasks = rb.make_tasks(spec, 20, seed=3)
    for task in tasks:
        assert 0.01 <= task["nonideal"]["deadband"] <= 0.03 and 0.002 <= task["nonideal"]["backlash"] <= 0.008
    # drawn after everything else: the same study without them draws the same robots, tilts and seeds
    plain = rb.make_tasks(rb.StudySpec(spec.factors, spec.theta0), 20, seed=3)
    assert [{k: v for k, v in t.items() if k != "nonideal"} for t in tasks] == plain
    for bad, match in (("  deadband: {uniform: [-0.01, 0.03]}", "0 <= low"),
                       ("  lash: {uniform: [0, 0.1]}", "backlash"),
                       ("  backlash: {uniform: [0.1, 0.7]}", "backlash must be"),
                       ("  deadband: 0.02", "needs one of")):
        path.write_text("parameters: {}\nnonidealities:\n" + bad + "\n")
        with pytest.raises(InputError, match=match):
            rb.load_spec(path)


def test_a_nonideal_sample_runs_with_its_values_and_its_failure_file_keeps_them(tmp_path):
    spec = rb.StudySpec({}, (0.05, 0.05), {"deadband": rb.Spread("deadband", "uniform", 0.02, 0.02)})
    options = LoopOptions(controller="observer")
    config = rb.make_config(PARAMS, options, duration=3.0)
    task, = rb.make_tasks(spec, 1, seed=0)
    row = rb.run_sample(config, task)
    ideal = simulate_closed_loop(PARAMS, dataclasses.replace(options, seed=task["seed"]), theta0=0.05, duration=3.0)
    assert row["deadband"] == 0.02
    # the deadband lets the tilt run further before the motors answer (the ideal loop peaks at its start)
    assert row["max_abs_theta"] > ideal.metrics["max_abs_theta"] * 1.01
    assert "limit_cycle_amplitude_theta" in row
    files = rb.write_outputs(tmp_path, [row], config, "balancebug.yaml")
    assert len(files) == 1  # a deadband loop does not settle in 3 s
    assert load_robot(files[0]).actuator.deadband == 0.02


# ---------------------------------------------------------------- the CLI

def test_simulate_reports_the_nonidealities_and_the_limit_cycle(tmp_path):
    robot = tmp_path / "bb_deadband.yaml"
    robot.write_text((REPO / "models" / "balancebug.yaml").read_text() + "actuator:\n  deadband: 0.02\n")
    ideal = json.loads(run_cli("simulate", "--controller", "observer", "--theta0", "0.05", "--duration", "2",
                               "--json").stdout)
    assert "limit_cycle" in ideal and ideal["limit_cycle"] is None and "settling_time" in ideal
    proc = run_cli("simulate", "--params", robot, "--controller", "observer", "--theta0", "0.05", "--duration", "2",
                   "--json")
    out = json.loads(proc.stdout)
    # the robot file's deadband reached the loop: the motors answer later, the tilt runs further
    assert out["max_abs_theta"] > ideal["max_abs_theta"] * 1.01
    text = run_cli("simulate", "--params", robot, "--controller", "observer", "--theta0", "0.05", "--duration", "2",
                   "--deadband-compensation", "0.02").stdout
    assert "deadband 0.02 N m" in text and "deadband compensation 0.02 N m" in text and "limit cycle: none" in text


def test_the_robustness_page_labels_the_nonidealities_with_their_units():
    from twabr_drake.reporting.robustness_plot import unit_of  # noqa: I001  (matplotlib's module: this test only)

    assert [unit_of(k) for k in rb.NONIDEAL_KEYS] == ["N m", "N m", "rad"]  # coulomb_friction, deadband, backlash


def test_simulate_codegen_refuses_the_nonidealities_it_cannot_model(tmp_path):
    robot = tmp_path / "bb_backlash.yaml"
    robot.write_text((REPO / "models" / "balancebug.yaml").read_text() + "actuator:\n  backlash: 0.01\n")
    proc = run_cli("simulate", "--codegen", "--params", robot, "--duration", "1")
    assert proc.returncode == 2 and "does not apply with --codegen" in proc.stderr
    proc = run_cli("simulate", "--codegen", "--deadband-compensation", "0.02", "--duration", "1")
    assert proc.returncode == 2 and "deadband_compensation" in proc.stderr


def test_run_refuses_a_second_or_an_onboard_deadband_compensation(tmp_path):
    robot = tmp_path / "bb_deadband.yaml"
    robot.write_text((REPO / "models" / "balancebug.yaml").read_text() + "actuator:\n  deadband: 0.02\n")
    # the host driver compensates the robot file's actuator: deadband itself (hardware/wiring_faults.py)
    proc = run_cli("run", "--port", "socket://127.0.0.1:1", "--params", robot, "--deadband-compensation", "0.02")
    assert proc.returncode == 2 and "compensated twice" in proc.stderr
    proc = run_cli("run", "--port", "socket://127.0.0.1:1", "--onboard", "--deadband-compensation", "0.02")
    assert proc.returncode == 2 and "generated controller has none" in proc.stderr
