"""The C++-only closed loop against today's Python diagram (simulate_closed_loop), run for run."""

import numpy as np
import pytest

from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.closed_loop import LoopOptions, design, simulate_closed_loop
from twabr_drake.simulation.fast_loop import build_fast_loop, simulate_fast_loop, symbolic_plant

TOL = 1e-6  # the cross-check tolerance (m, rad, N m)


def _compare(params, options, gains, theta0, reference, duration=10.0):
    old = simulate_closed_loop(params, options, theta0, reference, duration, gains=gains)
    new = simulate_fast_loop(params, gains, options.controller, theta0, reference, duration, options.noise,
                             options.delay, options.seed, options.use_observer)
    assert new.state.shape == old.logs["state"].shape
    np.testing.assert_array_equal(new.t, old.t)
    np.testing.assert_allclose(new.state, old.logs["state"], rtol=0, atol=TOL)
    np.testing.assert_allclose(new.torque, old.logs["torque"], rtol=0, atol=TOL)
    np.testing.assert_allclose(new.command, old.logs["command"], rtol=0, atol=TOL)
    deviation = max(np.max(np.abs(new.state - old.logs["state"])), np.max(np.abs(new.torque - old.logs["torque"])))
    print(f"fast loop vs Python diagram, {options.controller}: largest deviation {deviation:.2g} (bound {TOL:g})")
    return old, new


@pytest.mark.parametrize("controller,noise,delay", [("observer", True, True), ("lqr", True, False)])
def test_fast_loop_matches_the_python_diagram(params, controller, noise, delay):
    # The lab's 1 m / pi/2 step from a 0.1 rad tilt, with quantized, noisy sensors (same seed).
    options = LoopOptions(controller=controller, noise=SensorNoise() if noise else None, delay=delay, seed=7)
    old, new = _compare(params, options, design(params, options), 0.1, (1.0, np.pi / 2))
    assert new.metrics["settling_time"] == old.metrics["settling_time"]
    assert new.metrics["saturated_fraction"] == old.metrics["saturated_fraction"]
    assert abs(new.state[0, -1] - 1.0) < 5e-3  # it does track the step


def test_fast_loop_with_nominal_gains_on_another_robot(params):
    # The robustness case: gains designed on the nominal robot, a heavier, taller robot simulated.
    other = params.replace(M=1.3 * params.M, l=1.2 * params.l, Jyy=0.95 * params.Jyy)
    options = LoopOptions(controller="pole", noise=SensorNoise(), seed=3)
    _compare(other, options, design(params, options), -0.12, (0.5, 0.0), duration=6.0)


def test_symbolic_plant_matches_the_python_plant_derivatives(params):
    from twabr_drake.model.plant import TwabrPlant

    fast, slow = symbolic_plant(params), TwabrPlant(params)
    fc, sc = fast.CreateDefaultContext(), slow.CreateDefaultContext()
    rng = np.random.default_rng(0)
    for _ in range(5):
        x, u = rng.uniform(-1, 1, 6), rng.uniform(-0.4, 0.4, 2)
        fc.SetContinuousState(x)
        sc.SetContinuousState(np.concatenate([x, [0, 0]]))
        fast.get_input_port().FixValue(fc, u)
        slow.GetInputPort("torque").FixValue(sc, u)
        np.testing.assert_allclose(fast.EvalTimeDerivatives(fc).CopyToVector(),
                                   slow.EvalTimeDerivatives(sc).CopyToVector()[:6], rtol=1e-12, atol=1e-12)


def test_fast_loop_is_cpp_only(params):
    diagram, _, _ = build_fast_loop(params, design(params, LoopOptions("observer")), "observer",
                                    noise=SensorNoise(), delay=True)
    from pydrake.systems.framework import Diagram

    def leaves(d):  # the blocks, inside the sub-diagrams that give them named ports too
        for s in d.GetSystems():
            yield from (leaves(s) if isinstance(s, Diagram) else [s])

    names = {type(s).__module__ for s in leaves(diagram)}
    assert names <= {"pydrake.systems.primitives"}, names  # no Python LeafSystem anywhere


def test_fast_loop_rejects_mpc(params):
    with pytest.raises(ValueError, match="fast loop runs controllers"):
        build_fast_loop(params, design(params, LoopOptions("lqr")), "mpc")


def test_a_fall_ends_the_run_early(params):
    # 0.4 N m cannot catch 1.2 rad: the run stops within a chunk of the fall.
    run = simulate_fast_loop(params, design(params, LoopOptions("pole")), "pole", theta0=1.2, duration=10.0)
    assert run.metrics["fell"] and run.metrics["settling_time"] is None
    assert run.t[-1] < 3.0 and abs(run.state[4, -1]) > np.pi / 2
