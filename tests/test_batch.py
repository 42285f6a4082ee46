"""The batch simulator against the C++ fast loop (and, for LQI, the Python diagram), sample for sample.

Both integrate the same nonlinear plant with different integrators: the fast
loop Drake's error-controlled RK3, the batch fixed-step RK4. At the fast loop's
default accuracy (1e-5) its own error is 2e-6 to 5e-5 in state (the batch's,
by default, 1e-7), so the 1e-6 comparisons run the fast loop at accuracy 1e-10
and the batch at 16 RK4 steps per period (then they agree to 1e-9): what is left is the computation of
the loop itself (sensors, noise, observer, controller, delay, saturation).
Encoder rounding makes the runs sensitive: an integration difference of 1e-9
that moves a wheel angle across half a count changes that sample's
measurement by a count, after which the runs differ by up to 1e-3 (at these
settings 5 of 15 observer runs with noise and delay did); the cases here are
ones without such a step (the deviation is printed with ``pytest -s``); the
settling times agreed in all 15.
"""

import dataclasses

import numpy as np
import pytest

from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.closed_loop import LoopOptions, design, simulate_closed_loop
from twabr_drake.simulation.fast_loop import simulate_fast_loop, symbolic_sensors
from twabr_drake.studies.batch import (BatchDynamics, default_substeps, drake_gaussian_noise, dynamics_code,
                                       simulate_batch, split_source)

TOL = 1e-6  # m, rad, m/s, rad/s
FINE_ACCURACY = 1e-10  # the fast loop's integrator target in the 1e-6 comparisons
FINE_SUBSTEPS = 16  # the batch's RK4 steps per period there
REFERENCE = (1.0, np.pi / 2)  # the lab's step


def _robots(params):
    return [params, params.replace(M=1.3 * params.M, l=1.2 * params.l, Jyy=0.95 * params.Jyy),
            params.replace(m=0.9 * params.m, c_r=1.1 * params.c_r, r=1.05 * params.r)]


def test_vectorized_dynamics_equal_the_plant(params):
    # The batch evaluates the derivation's own code, its parameter-only terms once: the plant's numbers.
    from twabr_drake.model.plant import TwabrPlant

    rng = np.random.default_rng(0)
    for rotor in ("lab", "relative"):
        robots = [params.replace(M=params.M * f, l=params.l * g, c_l=params.c_l * h)
                  for f, g, h in rng.uniform(0.8, 1.2, (5, 3))]
        states, torques = rng.uniform(-1.5, 1.5, (6, 5)), rng.uniform(-0.4, 0.4, (2, 5))
        batch = BatchDynamics(robots, rotor).derivative(states, torques)
        for i, robot in enumerate(robots):
            plant = TwabrPlant(robot, rotor)
            context = plant.CreateDefaultContext()
            context.SetContinuousState(np.concatenate([states[:, i], [0.0, 0.0]]))
            plant.GetInputPort("torque").FixValue(context, torques[:, i])
            expected = plant.EvalTimeDerivatives(context).CopyToVector()[:6]
            np.testing.assert_allclose(batch[:, i], expected, rtol=1e-12, atol=1e-12)
        one = BatchDynamics(params, rotor).derivative(states, torques)  # one robot for all samples
        np.testing.assert_allclose(one[:, 0], BatchDynamics([params], rotor).derivative(states[:, :1],
                                                                                         torques[:, :1])[:, 0],
                                   rtol=1e-15, atol=0)


def test_split_keeps_every_state_term():
    # Only parameter-only terms are hoisted: no state name is evaluated once.
    constants, state, names = split_source(dynamics_code("lab"))
    for arg in ("alpha", "theta", "v", "alpha_dot", "theta_dot", "T_r", "T_l"):
        assert arg not in constants.split("\n", 1)[1]
    assert "cos(theta)" in state and "sin(theta)" in state


@pytest.mark.parametrize("seed", [0, 7, 2**31 - 2])
def test_noise_is_drakes_random_source(seed):
    from pydrake.common import RandomDistribution, RandomGenerator
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import RandomSource, VectorLogSink

    builder = DiagramBuilder()
    source = builder.AddSystem(RandomSource(RandomDistribution.kGaussian, 6, 0.01))
    log = builder.AddSystem(VectorLogSink(6, publish_period=0.01))
    builder.Connect(source.get_output_port(), log.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    diagram.SetRandomContext(simulator.get_mutable_context(), RandomGenerator(seed))
    simulator.AdvanceTo(2.0)
    drawn = log.FindLog(simulator.get_context()).data().T
    # the same numbers, to an ulp of log and sqrt (numpy's against libstdc++'s)
    np.testing.assert_allclose(drake_gaussian_noise(seed, drawn.shape[0]), drawn, rtol=1e-14, atol=0)


def test_encoder_rounding_is_the_fast_loops(params):
    # The fast loop's symbolic sensors and the batch's, on states near count boundaries.
    from twabr_drake.studies import batch

    noise = SensorNoise(theta_std=0.0, v_std=0.0, alpha_dot_std=0.0, theta_dot_std=0.0)
    sensors = symbolic_sensors(params, noise)
    context = sensors.CreateDefaultContext()
    rng = np.random.default_rng(1)
    count = 2 * np.pi / noise.counts_per_rev
    states = np.zeros((6, 50))
    states[0] = (np.arange(50) - 25 + rng.uniform(0.45, 0.55, 50)) * count * params.r  # near half counts
    states[2] = rng.uniform(-0.3, 0.3, 50)
    run = batch.simulate_batch([params] * 50, design(params, LoopOptions("pole")), initial_states=states.T,
                               duration=0.01, noise=noise, keep_logs=True)
    assert run.lengths.tolist() == [2] * 50
    for i in range(50):
        sensors.get_input_port().FixValue(context, np.concatenate([states[:, i], np.zeros(6)]))
        sensed = sensors.get_output_port().Eval(context)
        # u(0) = -K sensed: the batch's first command tells its sensed state
        K = np.asarray(design(params, LoopOptions("pole")).K)
        np.testing.assert_allclose(run.command[i, :, 1], -K @ sensed, rtol=0, atol=1e-12)


def _fast(robot, gains, controller, theta0, seed, noise, delay, duration, use_observer=False):
    return simulate_fast_loop(robot, gains, controller, theta0, REFERENCE, duration, noise, delay, seed,
                              use_observer=use_observer, accuracy=FINE_ACCURACY)


@pytest.mark.parametrize("controller,delay,cases", [
    ("observer", True, [(0, 0.1, 7), (2, 0.05, 11), (1, -0.12, 3)]),
    ("pole", True, [(0, 0.1, 7), (2, 0.05, 11)]),
    ("lqr", False, [(0, 0.1, 7), (1, -0.05, 4)]),
])
def test_batch_equals_the_fast_loop(params, controller, delay, cases):
    # Several robots, tilts and seeds in one batch, quantized noisy sensors; the nominal design.
    noise = SensorNoise()
    gains = design(params, LoopOptions(controller=controller))
    robots = [_robots(params)[j] for j, _, _ in cases]
    tilts, seeds = [c[1] for c in cases], [c[2] for c in cases]
    batch = simulate_batch(robots, gains, theta0=tilts, reference=REFERENCE, duration=10.0, noise=noise, delay=delay,
                           seeds=seeds, observed=LoopOptions(controller=controller).observed, substeps=FINE_SUBSTEPS)
    for i, (robot, theta0, seed) in enumerate(zip(robots, tilts, seeds)):
        fast = _fast(robot, gains, controller, theta0, seed, noise, delay, 10.0)
        t, state, torque, command = batch.run(i)
        assert state.shape == fast.state.shape
        np.testing.assert_allclose(t, fast.t, rtol=0, atol=1e-12)
        deviation = np.max(np.abs(state - fast.state))
        print(f"batch vs fast loop, {controller} delay {delay}, sample {i}: {deviation:.2g} in state")
        np.testing.assert_allclose(state, fast.state, rtol=0, atol=TOL)
        np.testing.assert_allclose(torque, fast.torque, rtol=0, atol=10 * TOL)
        assert batch.metrics[i]["settling_time"] == fast.metrics["settling_time"]
        assert batch.metrics[i]["saturated_fraction"] == fast.metrics["saturated_fraction"]
        assert batch.metrics[i]["fell"] == fast.metrics["fell"]


def test_batch_lqi_equals_the_python_diagram(params):
    # LQI (not in the fast loop): the Python diagram with LqiController, its anti-windup active.
    noise = SensorNoise()
    options = LoopOptions(controller="lqi", noise=noise, feedforward="lab")
    gains = design(params, options)
    robots, tilts, seeds = _robots(params)[:2], [0.1, -0.05], [7, 4]
    batch = simulate_batch(robots, gains, theta0=tilts, reference=REFERENCE, duration=4.0, noise=noise,
                           seeds=seeds, substeps=FINE_SUBSTEPS)
    for i, (robot, theta0, seed) in enumerate(zip(robots, tilts, seeds)):
        old = simulate_closed_loop(robot, dataclasses.replace(options, seed=seed), theta0, REFERENCE, 4.0,
                                   gains=gains, accuracy=1e-8)
        t, state, torque, command = batch.run(i)
        assert batch.metrics[i]["saturated_fraction"] > 0  # the integrator is frozen at times
        deviation = np.max(np.abs(state - old.logs["state"]))
        print(f"batch vs Python diagram, lqi, sample {i}: {deviation:.2g} in state")
        np.testing.assert_allclose(state, old.logs["state"], rtol=0, atol=TOL)
        np.testing.assert_allclose(command, old.logs["command"], rtol=0, atol=10 * TOL)
        assert batch.metrics[i]["saturated_fraction"] == old.metrics["saturated_fraction"]


def test_default_integration_gives_the_study_figures(params):
    # The study's case at everyone's defaults: robustness samples of the observer (no noise),
    # the fast loop at accuracy 1e-5, the batch at default_substeps: same settling times.
    from twabr_drake.studies import robustness as rb

    config = rb.make_config(params, LoopOptions(controller="observer"), duration=10.0)
    tasks = rb.make_tasks(rb.uniform_spec(0.2), 6, 1, params)
    robots = [rb.sampled_params(params, t["factors"]) for t in tasks]
    batch = simulate_batch(robots, config.gains, theta0=[t["theta0"] for t in tasks], duration=10.0, observed=True,
                           keep_logs=True)
    assert default_substeps(config.gains) == 3
    for i, task in enumerate(tasks):
        fast = simulate_fast_loop(robots[i], config.gains, "observer", task["theta0"], duration=10.0)
        assert batch.metrics[i]["settling_time"] == fast.metrics["settling_time"]
        assert batch.metrics[i]["fell"] == fast.metrics["fell"]
        np.testing.assert_allclose(batch.run(i)[1], fast.state, rtol=0, atol=1e-4)  # the fast loop's own error


def test_streaming_metrics_equal_step_metrics(params):
    # keep_logs=False gathers the figures as it goes: the same dicts as step_metrics of the logs,
    # including a robot that falls (its run ends at its first sample past pi/2) beside ones that do not.
    noise = SensorNoise()
    for controller, delay in (("observer", True), ("lqi", False)):
        gains = design(params, LoopOptions(controller=controller))
        kwargs = dict(theta0=[0.1, 1.2, -0.05], reference=[(1.0, 1.5), (0.0, 0.0), (0.0, 0.3)], duration=6.0,
                      noise=noise, delay=delay, seeds=[1, 2, 3], observed=LoopOptions(controller=controller).observed)
        logged = simulate_batch(_robots(params), gains, keep_logs=True, **kwargs)
        streamed = simulate_batch(_robots(params), gains, keep_logs=False, **kwargs)
        assert logged.metrics == streamed.metrics
        assert streamed.metrics[1]["fell"] and streamed.metrics[1]["t_final"] < 3.0
        assert logged.lengths.tolist() == streamed.lengths.tolist()


def test_a_fall_ends_its_sample_only(params):
    gains = design(params, LoopOptions("pole"))
    batch = simulate_batch([params, params], gains, theta0=[1.2, 0.05], duration=10.0)
    fast = simulate_fast_loop(params, gains, "pole", theta0=1.2, duration=10.0)
    assert batch.metrics[0]["fell"] and batch.metrics[0]["t_final"] == pytest.approx(fast.metrics["t_final"])
    assert batch.lengths[0] == fast.t.size and abs(batch.run(0)[1][4, -1]) > np.pi / 2
    assert not batch.metrics[1]["fell"] and batch.metrics[1]["t_final"] == pytest.approx(10.0)


def test_per_sample_designs(params):
    # design --auto's case: one robot, S designs; each sample equals its own single run.
    nominal = design(params, LoopOptions("pole"))
    designs = [dataclasses.replace(nominal, K=c * np.asarray(nominal.K)) for c in (0.9, 1.0)]
    both = simulate_batch([params, params], designs, theta0=0.05, reference=(0.5, 0.0), duration=3.0)
    for i, d in enumerate(designs):
        alone = simulate_batch([params], d, theta0=0.05, reference=(0.5, 0.0), duration=3.0)
        np.testing.assert_allclose(both.run(i)[1], alone.run(0)[1], rtol=0, atol=1e-13)


def test_bad_input(params):
    gains = design(params, LoopOptions("lqr"))
    with pytest.raises(ValueError, match="one design or one per sample"):
        simulate_batch([params] * 3, [gains, gains])
    with pytest.raises(ValueError, match="duration"):
        simulate_batch([params], gains, duration=0.0)
    with pytest.raises(ValueError, match="observer gain L"):
        simulate_batch([params], gains, observed=True)
    with pytest.raises(ValueError, match="substeps"):
        simulate_batch([params], gains, substeps=0)
    lqi = design(params, LoopOptions("lqi"))
    with pytest.raises(ValueError, match="integral action"):
        simulate_batch([params] * 2, [gains, lqi])


def _study(params, controller, samples, roa=False, noise=None, delay=False):
    from twabr_drake.studies import robustness as rb

    options = LoopOptions(controller=controller, noise=noise, delay=delay)
    config = rb.make_config(params, options, (0.3, 0.0), 6.0, roa=roa, roa_tolerance=0.02)
    return rb, config, rb.make_tasks(rb.uniform_spec(0.2), samples, 3, params)


def test_study_rows_do_not_depend_on_the_chunking(params):
    # --workers and Dask cut the tasks in chunks: each row is the same in any chunk.
    from twabr_drake.studies.executors import run_tasks

    rb, config, tasks = _study(params, "observer", 9, noise=SensorNoise(), delay=True)
    whole = rb.run_samples(config, tasks)
    pieces = rb.run_samples(config, tasks[:2]) + rb.run_samples(config, tasks[2:7]) + rb.run_samples(config, tasks[7:])
    assert whole == pieces
    assert list(run_tasks(rb.run_samples, config, tasks, workers=2, progress=False)) == whole


def test_study_rows_agree_with_the_fast_loop(params):
    # The rows of run_sample (the fast loop, one by one) and of the batch: same keys, same verdicts.
    rb, config, tasks = _study(params, "pole", 6)
    batch_rows = rb.run_samples(config, tasks)
    for task, row in zip(tasks, batch_rows):
        old = rb.run_sample(config, task)
        assert list(row) == list(old)
        assert {k: row[k] for k in ("index", "seed", "theta0", "success", "fell", "settled", "settling_time")} == \
            {k: old[k] for k in ("index", "seed", "theta0", "success", "fell", "settled", "settling_time")}
        assert row["max_abs_theta"] == pytest.approx(old["max_abs_theta"], abs=1e-5)


def test_study_tilt_ranges_are_the_bisections(params):
    # --roa: every sample's bisection in step on the batch, against roa.tilt_range on the fast loop.
    from twabr_drake.studies.roa import tilt_range

    rb, config, tasks = _study(params, "lqr", 3, roa=True)
    rows = rb.run_samples(config, tasks)
    for task, row in zip(tasks, rows):
        robot = rb.sampled_params(params, task["factors"])
        lo, hi = tilt_range(lambda th: rb.recovers(config, robot, task["seed"], th), 0.02)
        print(f"tilt range, sample {task['index']}: batch [{row['roa_theta0_min']:.4f}, "
              f"{row['roa_theta0_max']:.4f}], fast loop [{lo:.4f}, {hi:.4f}] rad")
        assert (row["roa_theta0_min"], row["roa_theta0_max"]) == (lo, hi)


def test_auto_on_the_batch_tries_and_chooses_as_one_by_one(params, monkeypatch):
    # design --auto's search: the candidates of each stage together on the batch, the bisection
    # replayed on its tree of midpoints; against the one-by-one search on the Python diagram.
    from twabr_drake.studies import autotune

    options = LoopOptions("pole")
    scales = (0.4, 0.8, 1.6)
    batch = autotune.autotune(params, options, (0.5, 0.0), 0.02, 6.0, scales=scales)
    monkeypatch.setattr(autotune, "USE_BATCH", False)
    alone = autotune.autotune(params, options, (0.5, 0.0), 0.02, 6.0, scales=scales)
    assert [t.scale for t in batch.tried] == [t.scale for t in alone.tried]
    assert [t.ok for t in batch.tried] == [t.ok for t in alone.tried]
    assert batch.best.scale == alone.best.scale
    assert batch.best.metrics["settling_time"] == alone.best.metrics["settling_time"]
    assert len(batch.tried) > len(scales)  # a bisection ran


def test_auto_runs_its_tiers_together_and_chooses_as_tier_by_tier(params, monkeypatch):
    # design --auto's tiers (LQR: R x1 .. x64) in one batch run per stage: the same candidates, results
    # and choice as one run per stage and tier (a sample's numbers do not depend on its batch).
    from twabr_drake.studies import autotune

    options = LoopOptions("lqr")
    scales = (0.5, 2.0, 8.0)
    together = autotune.autotune(params, options, (0.5, 0.5), 0.02, 6.0, scales=scales)
    monkeypatch.setattr(autotune, "TIERS_TOGETHER", False)
    one_by_one = autotune.autotune(params, options, (0.5, 0.5), 0.02, 6.0, scales=scales)
    assert len({t.tier for t in together.tried}) == 4  # every tier searched
    assert [(t.tier, t.scale, t.ok, t.reason) for t in together.tried] == \
        [(t.tier, t.scale, t.ok, t.reason) for t in one_by_one.tried]
    assert (together.best.tier, together.best.scale) == (one_by_one.best.tier, one_by_one.best.scale)
    assert together.best.metrics["settling_time"] == one_by_one.best.metrics["settling_time"]
    assert together.tiers_skipped == one_by_one.tiers_skipped


@pytest.mark.parametrize("controller", ["observer", "lqi"])
def test_batch_dc_motor_equals_the_python_diagram(controller):
    # design --auto on a DC-motor robot (NXTway-GS with its motors: the command in volts) runs its
    # candidates on the batch: the motor's torque n K_t (V - n K_b omega) / R_m - friction omega, the
    # voltage clipped at V_max; against the Python diagram with the DcMotor system.
    from twabr_drake import load_robot
    from twabr_drake.api import options_from_files

    robot = load_robot("nxtway_gs_motor")
    options = options_from_files(robot, controller)
    assert options.actuator.type == "dc_motor" and not options.actuator.L_m
    gains = design(robot.params, options)
    step = (0.3, 0.5)
    batch = simulate_batch([robot.params], gains, theta0=0.05, reference=step, duration=2.0,
                           observed=options.observed, actuator=options.actuator, substeps=2 * default_substeps(gains))
    old = simulate_closed_loop(robot.params, options, 0.05, step, 2.0, gains=gains, accuracy=1e-8)
    t, state, torque, command = batch.run(0)
    deviation = np.max(np.abs(state - old.logs["state"]))
    print(f"batch vs Python diagram, nxtway_gs_motor {controller}: {deviation:.2g} in state, "
          f"peak |V| {np.max(np.abs(command)):.3f} V")
    assert np.max(np.abs(command)) > 1.0  # volts, not a torque in N m
    np.testing.assert_allclose(state, old.logs["state"], rtol=0, atol=TOL)
    np.testing.assert_allclose(command, old.logs["command"], rtol=0, atol=1e-4)
    assert batch.metrics[0]["settling_time"] == old.metrics["settling_time"]
    assert batch.metrics[0]["max_abs_torque"] == pytest.approx(old.metrics["max_abs_torque"], abs=1e-4)


def test_batch_stepper_servo_is_the_inverse_dynamics():
    # A stepper robot's candidates run on the ideal servo of its design model: the torque that gives the
    # commanded wheel accelerations (the inverse dynamics, required_torque), the plant under it.
    from twabr_drake import load_robot
    from twabr_drake.model.actuators.inverse_dynamics import required_torque
    from twabr_drake.model.actuators.kinematics import relative_wheel_speeds
    from twabr_drake.model.plant import TwabrPlant

    robot = load_robot("balancebug_stepper")
    rng = np.random.default_rng(3)
    states, accels = rng.uniform(-1.0, 1.0, (6, 4)), rng.uniform(-300, 300, (2, 4))
    dynamics = BatchDynamics([robot.params] * 4, "lab", robot.actuator)
    nu_dot, tau = dynamics.servo_nu_dot(states, accels)
    for i in range(4):
        expected = required_torque(states[:, i].tolist(), accels[:, i].tolist(), robot.params, "lab", "math")
        np.testing.assert_allclose(tau[:, i], expected, rtol=1e-9, atol=1e-12)
        plant = TwabrPlant(robot.params, "lab")
        context = plant.CreateDefaultContext()
        context.SetContinuousState(np.concatenate([states[:, i], [0.0, 0.0]]))
        plant.GetInputPort("torque").FixValue(context, tau[:, i])
        derivative = plant.EvalTimeDerivatives(context).CopyToVector()
        np.testing.assert_allclose(nu_dot[:, i], derivative[[1, 3, 5]], rtol=1e-9, atol=1e-9)
        # the wheels' accelerations relative to the body are the command
        r, b = robot.params.r, robot.params.b
        v_dot, alpha_ddot, theta_ddot = nu_dot[:, i]
        np.testing.assert_allclose([(v_dot + b * alpha_ddot) / r - theta_ddot, (v_dot - b * alpha_ddot) / r - theta_ddot],
                                   accels[:, i], rtol=1e-9)
        assert np.isfinite(relative_wheel_speeds(states[:, i], robot.params)).all()


def test_batch_stepper_servo_follows_the_stepper_model():
    # The ideal servo screens design --auto's candidates; the Python loop's stepper (the rotor's
    # following error behind a stiff servo) stays within a millimetre and a milliradian of it on the
    # maneuver, and its settling within a few samples: the screen's choice is the stepper's.
    from twabr_drake import load_robot
    from twabr_drake.api import options_from_files

    robot = load_robot("balancebug_stepper")
    options = options_from_files(robot, "pole")
    gains = design(robot.params, options)
    step = (0.5, 0.5)
    batch = simulate_batch([robot.params], gains, theta0=0.05, reference=step, duration=4.0,
                           actuator=options.actuator)
    full = simulate_closed_loop(robot.params, options, 0.05, step, 4.0, gains=gains)
    t, state, command, _ = batch.run(0)
    deviation = np.max(np.abs(state - full.logs["state"]), axis=1)
    print(f"ideal servo vs stepper model: {deviation} (x, v, alpha, alpha_dot, theta, theta_dot); pull-out ratio "
          f"{batch.metrics[0]['pullout_ratio']:.2f}; settling {batch.metrics[0]['settling_time']} vs "
          f"{full.metrics['settling_time']} s")
    assert full.extra["lost_steps"] == 0 and 0 < batch.metrics[0]["pullout_ratio"] < 1
    assert deviation[0] < 1e-3 and deviation[2] < 1e-3 and deviation[4] < 1e-3
    assert abs(batch.metrics[0]["settling_time"] - full.metrics["settling_time"]) <= 5 * robot.params.sample_time


def test_the_screen_fails_a_candidate_beyond_the_pullout_torque():
    # the batch's stepper reports the largest torque over the pull-out torque; above 1 --auto's judge fails it
    from twabr_drake import load_robot
    from twabr_drake.api import options_from_files
    from twabr_drake.studies.autotune import _judge

    robot = load_robot("balancebug_stepper")
    weak = dataclasses.replace(robot.actuator, pullout_torque=tuple((w, 0.02 * t) for w, t in
                                                                    robot.actuator.pullout_torque))
    options = dataclasses.replace(options_from_files(robot, "pole"), actuator=weak)
    gains = design(robot.params, options)
    run = simulate_batch([robot.params], gains, theta0=0.05, reference=(0.5, 0.0), duration=3.0, actuator=weak,
                         keep_logs=False)
    strong = simulate_batch([robot.params], gains, theta0=0.05, reference=(0.5, 0.0), duration=3.0,
                            actuator=robot.actuator, keep_logs=False)
    ratio = run.metrics[0]["pullout_ratio"]
    assert ratio == pytest.approx(50 * strong.metrics[0]["pullout_ratio"], rel=1e-9)  # the same run, 1/50 the curve
    ok, reason, _ = _judge(options, run.metrics[0], 3.0)
    assert ratio > 1 and not ok and reason.startswith(f"the pull-out torque: the wheels need {ratio:.2f} x")
