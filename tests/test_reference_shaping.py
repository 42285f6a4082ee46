"""Feasible references: the nominal step check, the l1 rate bound, the ReferenceShaper."""

import json

import numpy as np
import pytest
import scipy.signal
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from conftest import run_cli
from twabr_drake.controllers.reference_shaping import SHAPING_MARGIN, ReferenceShaper, plan_reference, step_peaks
from twabr_drake.model.plant import THETA
from twabr_drake.simulation.closed_loop import LoopOptions, design, simulate_closed_loop
from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of


def _scipy_response(d, reference_sequence):
    """u and theta of the nominal closed loop for a reference sequence, by scipy's dlsim."""
    F = d.A_d - d.B_d @ d.K
    C = np.vstack([-d.K, np.eye(6)[[THETA]]])
    D = np.vstack([d.N, np.zeros((1, 2))])
    _, y, _ = scipy.signal.dlsim((F, d.B_d @ d.N, C, D, d.Ts), reference_sequence)
    return y[:, :2], y[:, 2]


@pytest.fixture(scope="module")
def observer_design(params):
    return design(params, LoopOptions("observer"))


def test_step_peaks_against_scipy(observer_design):
    d = observer_design
    peaks = step_peaks(d, (1.0, np.pi / 2))
    u, theta = _scipy_response(d, np.tile([1.0, np.pi / 2], (3000, 1)))
    assert peaks.torque == pytest.approx(np.max(np.abs(u)), rel=1e-9)
    assert peaks.tilt == pytest.approx(np.max(np.abs(theta)), rel=1e-9)
    assert peaks.tilt_l1 == pytest.approx(d.Ts * np.sum(np.abs(theta)), rel=1e-6)


def test_shaped_reference_keeps_the_nominal_loop_within_the_margin(params, observer_design):
    d = observer_design
    plan = plan_reference(d, (5.0, 3.0), params.torque_limit, 0.8, shape=True)
    assert plan.mode == "shaped" and plan.peaks.tilt > 0.8 and plan.peaks.torque > params.torque_limit
    # the reference the shaper makes: r(k) = min(k rho Ts, target), in closed form
    k = np.arange(4000)[:, None]
    r = np.minimum(k * np.array(plan.rates) * d.Ts, [5.0, 3.0])
    u, theta = _scipy_response(d, r)
    assert np.max(np.abs(u)) <= SHAPING_MARGIN * params.torque_limit
    assert np.max(np.abs(theta)) <= SHAPING_MARGIN * 0.8
    assert np.max(np.abs(theta)) > 0.2 * SHAPING_MARGIN * 0.8  # the bound is not absurdly conservative
    assert plan.rates[0] / plan.rates[1] == pytest.approx(5.0 / 3.0)  # both arrive together


def test_infeasible_step_is_refused_without_shaping(params, observer_design):
    d = observer_design
    with pytest.raises(ValueError, match=r"reference \[5 m, 0 rad\] is not feasible as a step: .*peak tilt 1.74[0-9]* rad"):
        plan_reference(d, (5.0, 0.0), params.torque_limit)
    step = plan_reference(d, (1.0, np.pi / 2), params.torque_limit)
    assert step.mode == "step" and step.describe().startswith("reference: step")


def test_shaper_system_is_a_rate_limit():
    Ts, rates, target = 0.01, (0.5, 2.0), (1.0, -0.3)
    builder = DiagramBuilder()
    source = builder.AddSystem(ConstantVectorSource(np.array(target)))
    shaper = builder.AddSystem(ReferenceShaper(rates, Ts))
    sink = builder.AddSystem(VectorLogSink(2, publish_period=Ts))
    builder.Connect(source.get_output_port(), shaper.GetInputPort("target"))
    builder.Connect(shaper.GetOutputPort("reference"), sink.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.AdvanceTo(3.0)
    log = sink.FindLog(simulator.get_context())
    t = log.sample_times()
    expected = np.sign(target)[:, None] * np.minimum(np.array(rates)[:, None] * t[None, :], np.abs(target)[:, None])
    np.testing.assert_allclose(log.data(), expected, atol=1e-12)
    with pytest.raises(ValueError, match="rates must be >= 0"):
        ReferenceShaper((np.nan, 1.0), Ts)


def test_five_metres_on_the_nonlinear_plant(params):
    options = LoopOptions("observer")
    plan = plan_loop_reference(params, options, (5.0, 0.0), shape=True)
    assert plan.mode == "shaped" and plan.ramp_time == pytest.approx(3.17, abs=0.01)
    r = simulate_closed_loop(params, options, 0.0, (5.0, 0.0), 10.0, reference_rates=rates_of(plan))
    assert not r.metrics["fell"] and abs(r.metrics["final_error"][0]) < 1e-3
    assert r.metrics["max_abs_theta"] < 0.21 and r.metrics["saturated_fraction"] == 0


def test_a_step_at_the_tilt_limit_falls(params):
    """Why the check keeps half the limits: 2.2 m, nominal tilt 0.77 rad < 0.8 rad, falls."""
    options = LoopOptions("observer")
    with pytest.raises(ValueError, match="peak tilt 0.766[0-9]* rad"):
        plan_loop_reference(params, options, (2.2, 0.0))
    assert simulate_closed_loop(params, options, 0.0, (2.2, 0.0), 3.0).metrics["fell"]


def test_cli_simulate_five_metres():
    """Shaped by default (as ``twabr run`` shapes it; ``--shape-reference`` says so, the older spelling),
    refused with ``--no-shape-reference``."""
    proc = run_cli("simulate", "--controller", "observer", "--ref-x", 5, "--no-shape-reference")
    assert proc.returncode == 2 and proc.stdout == "" and len(proc.stderr.strip().splitlines()) == 1
    assert "not feasible as a step" in proc.stderr and "--shape-reference" in proc.stderr
    for given in ([], ["--shape-reference"]):
        proc = run_cli("simulate", "--controller", "observer", "--ref-x", 5, *given, "--json")
        assert proc.returncode in (0, 5), proc.stderr  # 5: the shaped 5 m may not settle within 10 s
        out = json.loads(proc.stdout)
        assert out["reference_mode"] == "shaped" and not out["fell"] and abs(out["final_error"][0]) < 1e-3


def test_run_refuses_an_infeasible_step_before_opening_the_port():
    """``twabr run`` shapes by default; ``--no-shape-reference`` refuses before the link is opened."""
    proc = run_cli("run", "--port", "socket://127.0.0.1:1", "--ref-x", 5, "--no-shape-reference", timeout=60)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert "not feasible as a step" in proc.stderr
