"""The contact plant (MultibodyPlant, wheels on a floor) against the Euler-Lagrange plant.

The two are independent: TwabrPlant is the lab's derivation with the rolling
constraint eliminated by S_q; TwabrMultibody is Drake's rigid-body dynamics of
the URDF, with rolling made by friction at two compliant point contacts. Their
differences have three physical sources, from which the bounds below follow:

* tyre deflection: each tyre yields delta = STATIC_DEFLECTION under its load, so
  it rolls on r - delta while the odometry (the ``state`` output) uses r; the
  torque-to-force ratio and the reflected wheel inertia change by eps = delta / r
  and 2 eps, so the closed-loop responses differ by about 2 eps of their range,
  and the true heading is short of the odometric one by eps more;
* time stepping: the contact plant takes first-order implicit steps of h = 1 ms,
  whose error on the plant's fastest mode lambda is h |lambda| / 2 of the signal;
* slip: wheels that ask the floor for more than mu N slide; the bounds hold
  only while no wheel does. The pole-placement runs do not slip (their true
  heading ends within a time step's error of (1 - eps) times the odometric
  one); MPC's saturated turns do (the last two tests).
"""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from conftest import run_cli
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.downward import pendulum_mode
from twabr_drake.model.multibody import TIME_STEP, TwabrMultibody, joint_indices
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import ALPHA, NUM_STATES, POSE_NAMES, THETA, X, TwabrPlant, set_initial_state
from twabr_drake.model.urdf import FRICTION, LIFT_JOINT, STATIC_DEFLECTION, wheel_inertia
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.simulation.downward import log_decrement_damping

ROBOTS = ("balancebug", "nxtway_gs")
# The 1 m / pi/2 maneuver; NXTway-GS's motors carry 0.3 m with the default gains (README).
MANEUVER = {"balancebug": (1.0, np.pi / 2), "nxtway_gs": (0.3, np.pi / 2)}


def same_robot(name):
    """The robot file, with the wheel's diametral inertia as the URDF has it
    (raised to a physically valid value), so both plants model the same robot."""
    p = load_params(name)
    return p.replace(Jwd=wheel_inertia(p)[1] - p.Jrd)


def open_loop(plant, x0, duration, torque=(0.0, 0.0), period=1e-3):
    builder = DiagramBuilder()
    plant = builder.AddSystem(plant)
    source = builder.AddSystem(ConstantVectorSource(np.asarray(torque, dtype=float)))
    builder.Connect(source.get_output_port(), plant.GetInputPort("torque"))
    logs = {}
    for name in ("state", "pose"):
        logs[name] = builder.AddSystem(VectorLogSink(plant.GetOutputPort(name).size(), publish_period=period))
        builder.Connect(plant.GetOutputPort(name), logs[name].get_input_port())
    simulator = Simulator(builder.Build())
    set_initial_state(plant, simulator.get_mutable_context(), x0)
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    simulator.AdvanceTo(duration)
    context = simulator.get_context()
    return logs["state"].FindLog(context).sample_times(), {k: v.FindLog(context).data() for k, v in logs.items()}


def test_ports_and_initial_state_match_the_plant():
    p = load_params()
    mb, el = TwabrMultibody(p), TwabrPlant(p)
    for name in ("state", "measurement", "pose"):
        assert mb.GetOutputPort(name).size() == el.GetOutputPort(name).size()
    assert mb.GetInputPort("torque").size() == el.GetInputPort("torque").size() == 2
    x0 = np.array([0.2, 0.3, 0.4, -0.5, 0.1, 0.6])
    for plant in (mb, el):
        context = plant.CreateDefaultContext()
        set_initial_state(plant, context, x0)
        np.testing.assert_allclose(plant.GetOutputPort("state").Eval(context), x0, atol=1e-12)
        np.testing.assert_allclose(plant.GetOutputPort("measurement").Eval(context), x0[[X, ALPHA, THETA]],
                                   atol=1e-12)
        pose = plant.GetOutputPort("pose").Eval(context)
        # beta_r, beta_l = (x +- b alpha) / r: zero wheel angles at x = alpha = 0
        np.testing.assert_allclose(pose[len(POSE_NAMES) - 2:], [(0.2 + p.b * 0.4) / p.r, (0.2 - p.b * 0.4) / p.r])


def test_resting_robot_sits_on_its_deflected_tyres():
    """Upright, at rest, no torque: it stays, with each tyre carrying half the
    weight at the deflection that sets its stiffness (k delta = (M + 2 m) g / 2)."""
    p = load_params()
    mb = TwabrMultibody(p)
    simulator = Simulator(mb)
    mb.GetInputPort("torque").FixValue(simulator.get_mutable_context(), np.zeros(2))
    set_initial_state(mb, simulator.get_mutable_context(), np.zeros(NUM_STATES))
    simulator.AdvanceTo(0.2)
    plant_context = mb.plant.GetMyContextFromRoot(simulator.get_context())
    height = mb.plant.GetPositions(plant_context)[joint_indices(mb.plant)[LIFT_JOINT][0]]
    assert height == pytest.approx(p.r - STATIC_DEFLECTION, abs=0.02 * STATIC_DEFLECTION)
    np.testing.assert_allclose(mb.GetOutputPort("state").Eval(simulator.get_context()), 0, atol=1e-9)


@pytest.mark.parametrize("robot", ROBOTS)
def test_uncontrolled_fall_agrees(robot):
    """From theta0 = 0.05 rad with the motors off, both reach 0.5 rad within 2 %
    of each other's time, and the linear model's unstable pole predicts it:
    t = ln(0.5 / 0.05 ...) / lambda to within 15 % (the fall is nonlinear at the end)."""
    p = same_robot(robot)
    times = []
    for plant in (TwabrPlant(p), TwabrMultibody(p)):
        x0 = np.zeros(NUM_STATES)
        x0[THETA] = 0.05
        t, logs = open_loop(plant, x0, 1.0)
        theta = logs["state"][THETA]
        k = int(np.argmax(theta > 0.5))
        assert k > 0
        times.append(np.interp(0.5, theta[k - 1:k + 1], t[k - 1:k + 1]))
    print(f"{robot}: time to 0.5 rad: Euler-Lagrange {times[0]:.4f} s, multibody {times[1]:.4f} s")
    assert times[1] == pytest.approx(times[0], rel=0.02)
    lam = max(np.linalg.eigvals(linearize(p)[0]).real)
    # from rest, theta(t) = theta0 cosh(lambda t) for a single unstable mode
    assert times[0] == pytest.approx(np.arccosh(0.5 / 0.05) / lam, rel=0.15)


def test_downward_swing_agrees():
    """The hanging body released at pi + 0.05 rad swings at the linear model's
    frequency and decays with its damping ratio, on both plants (the body
    passes through the floor: only the tyres have collision geometry)."""
    p = same_robot("balancebug")
    wn, zeta = pendulum_mode(linearize(p, "downward")[0])
    periods = []
    for plant in (TwabrPlant(p), TwabrMultibody(p)):
        x0 = np.zeros(NUM_STATES)
        x0[THETA] = np.pi + 0.05
        t, logs = open_loop(plant, x0, 2.0)
        swing = logs["state"][THETA] - np.pi
        rising = t[1:][(swing[:-1] < 0) & (swing[1:] >= 0)]
        periods.append(np.mean(np.diff(rising)))
        assert log_decrement_damping(swing) == pytest.approx(zeta, rel=0.1)
    damped = 2 * np.pi / (wn * np.sqrt(1 - zeta**2))
    print(f"downward swing period: linear {damped:.4f} s, Euler-Lagrange {periods[0]:.4f} s, "
          f"multibody {periods[1]:.4f} s")
    assert periods[0] == pytest.approx(damped, rel=0.01)
    assert periods[1] == pytest.approx(damped, rel=0.01)


def relative_bound(p):
    """2 eps + h |lambda| / 2: tyre deflection and time stepping (module docstring)."""
    eps = STATIC_DEFLECTION / p.r
    fastest = max(abs(np.linalg.eigvals(linearize(p)[0])))
    return 2 * eps + TIME_STEP * fastest / 2, eps


def maneuver(robot, controller):
    p = same_robot(robot)
    ref = MANEUVER[robot]
    runs = [simulate_closed_loop(p, LoopOptions(controller), 0.0, ref, 10.0, plant=plant)
            for plant in (None, TwabrMultibody(p))]
    return p, ref, runs


@pytest.mark.parametrize("robot", ROBOTS)
def test_closed_loop_maneuver_agrees(robot):
    """Pole placement, 1 m (NXTway-GS: 0.3 m) and pi/2: no wheel slips."""
    controller = "pole"
    p, ref, runs = maneuver(robot, controller)
    el, mb = (r.logs["state"] for r in runs)
    assert not any(r.metrics["fell"] for r in runs)
    assert abs(runs[1].metrics["final_error"][0]) < 1e-3 and abs(runs[1].metrics["final_error"][1]) < 1e-3
    e, eps = relative_bound(p)
    largest = {}
    for i, name in ((X, "x"), (ALPHA, "alpha"), (THETA, "theta")):
        largest[name] = float(np.max(np.abs(mb[i] - el[i])))
        assert largest[name] < e * np.max(np.abs(el[i])), name
    heading_el, heading_mb = runs[0].logs["pose"][2], runs[1].logs["pose"][2]
    heading = float(np.max(np.abs(heading_mb - heading_el)))
    assert heading < (e + eps) * abs(ref[1])
    # the true heading falls short of the odometric one by the deflection's eps, give or take a time step's
    assert heading_mb[-1] == pytest.approx((1 - eps) * ref[1], abs=TIME_STEP * 2 * abs(ref[1]))
    print(f"{robot} {controller}: largest differences {largest}, heading {heading:.3g} rad (bound factor {e:.4f})")


def test_mpc_turn_without_the_traction_bound_slips_the_nxtways_wheels():
    """The lab's MPC (no traction bound) turns at the 0.379 N m limit: T / r = 9.5 N
    against a tyre's mu (M + 2 m) g / 2 = 3.2 N. The wheels slip, so the true
    heading ends short of the odometric one by far more than the deflection's eps;
    the loop, closed on odometry, still tracks. With the traction bound (the
    default) the true heading falls short by the deflection alone."""
    p, ref = same_robot("nxtway_gs"), MANEUVER["nxtway_gs"]
    assert p.torque_limit / p.r > FRICTION * (p.M + 2 * p.m) * p.g / 2
    e, eps = relative_bound(p)
    lab = LoopOptions("mpc", mpc={"friction": 0.0})
    el, mb = (simulate_closed_loop(p, lab, 0.0, ref, 10.0, plant=plant) for plant in (None, TwabrMultibody(p)))
    assert not el.metrics["fell"] and not mb.metrics["fell"]
    for i in (X, ALPHA, THETA):
        assert np.max(np.abs(mb.logs["state"][i] - el.logs["state"][i])) < e * np.max(np.abs(el.logs["state"][i]))
    odometric, true = mb.logs["state"][ALPHA, -1], mb.logs["pose"][2, -1]
    assert abs(odometric - ref[1]) < 1e-3
    assert odometric - true > 10 * eps * ref[1]
    bounded = simulate_closed_loop(p, LoopOptions("mpc"), 0.0, ref, 10.0, plant=TwabrMultibody(p))
    odometric_b, true_b = bounded.logs["state"][ALPHA, -1], bounded.logs["pose"][2, -1]
    assert not bounded.metrics["fell"] and abs(odometric_b - ref[1]) < 1e-3
    assert odometric_b - true_b < 2 * eps * ref[1]
    print(f"nxtway_gs mpc: true heading short of the odometric one by {odometric - true:.4f} rad without the "
          f"traction bound, {odometric_b - true_b:.4f} rad with it (deflection: {eps * ref[1]:.4f} rad)")


def test_mpc_without_the_traction_bound_spins_the_balancebugs_wheels():
    """The lab's MPC starts the 1 m / pi/2 step with a wheel at the 0.4 N m limit,
    which asks for T / r = 11.9 N of traction where a tyre carries (M + 2 m) g / 2 =
    6.4 N: the wheels spin and the odometry no longer follows the robot (here half
    a radian of heading; the packaged robot, whose wheel's diametral inertia differs,
    falls at 0.56 s). The Euler-Lagrange plant cannot slip. The default MPC bounds
    the wheels' ground force and balances (tests/test_mpc_daqp.py)."""
    for name in ("balancebug", "nxtway_gs"):  # the README's figures
        q = same_robot(name)
        print(f"{name}: T / r = {q.torque_limit / q.r:.1f} N of traction at the torque limit, a tyre's friction "
              f"{FRICTION * (q.M + 2 * q.m) * q.g / 2:.1f} N")
    p = same_robot("balancebug")
    assert p.torque_limit / p.r > FRICTION * (p.M + 2 * p.m) * p.g / 2
    run = simulate_closed_loop(p, LoopOptions("mpc", mpc={"friction": 0.0}), 0.0, MANEUVER["balancebug"], 3.0,
                               plant=TwabrMultibody(p))
    slip = np.abs(run.logs["state"][ALPHA] - run.logs["pose"][2])
    assert np.max(slip[run.t < 0.1]) > 0.02  # odometric and true heading part in the first 0.1 s
    assert run.metrics["fell"] or np.max(slip) > 0.3


def test_cli_simulate_multibody():
    import json

    proc = run_cli("simulate", "--plant", "multibody", "--controller", "pole", "--ref-x", "1", "--ref-alpha",
                   "1.5708", "--json", check=True)
    out = json.loads(proc.stdout)
    plain = json.loads(run_cli("simulate", "--controller", "pole", "--duration", "0.1", "--json", check=True).stdout)
    assert set(plain) <= set(out)
    assert out["plant"] == "multibody" and not out["fell"]
    assert abs(out["final_error"][0]) < 1e-3 and abs(out["final_error"][1]) < 1e-3
    assert out["settling_time"] < 5
