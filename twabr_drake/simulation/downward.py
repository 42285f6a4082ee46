"""The hanging robot (theta near pi), with or without the damping controller, in the
loop's one wiring (:func:`twabr_drake.simulation.wiring.wire_loop`)."""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from twabr_drake.controllers.downward import DownwardDesign
from twabr_drake.controllers.state_feedback import PolePlacementController
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES, THETA, TwabrPlant, set_initial_state
from twabr_drake.simulation.wiring import LoopParts, wire_loop


def log_decrement_damping(signal):
    """Damping ratio from successive peaks of a decaying oscillation (log decrement)."""
    s = np.asarray(signal)
    peaks = [i for i in range(1, len(s) - 1) if s[i] > s[i - 1] and s[i] >= s[i + 1] and s[i] > 0]
    if len(peaks) < 2:
        raise InputError("fewer than two positive peaks: not an oscillation")
    delta = np.mean(np.log(s[peaks[:-1]] / s[peaks[1:]]))
    return float(delta / np.sqrt(4 * np.pi**2 + delta**2))


def simulate_downward(params: RobotParams, design: DownwardDesign | None, theta_offset: float, duration: float):
    """Release the hanging body at theta = pi + theta_offset; returns (t, state log).
    With ``design`` None the motors are off (open loop: a zero gain in the same wiring)."""
    if design is None:
        controller = PolePlacementController(np.zeros((NUM_INPUTS, NUM_STATES)), np.zeros((NUM_INPUTS, 2)),
                                             params.sample_time)
        period = params.sample_time
    else:
        controller = PolePlacementController(design.K, design.N, design.Ts, operating_point=design.operating_point)
        period = design.Ts
    builder = DiagramBuilder()
    ports = wire_loop(builder, LoopParts(TwabrPlant(params), controller, period, params.torque_limit))
    reference = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(reference.get_output_port(), ports.reference)
    log = builder.AddSystem(VectorLogSink(NUM_STATES, publish_period=period / 4))
    builder.Connect(ports.state, log.get_input_port())
    simulator = Simulator(builder.Build())
    x0 = np.zeros(NUM_STATES)
    x0[THETA] = np.pi + theta_offset
    set_initial_state(ports.plant, simulator.get_mutable_context(), x0)
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    simulator.AdvanceTo(duration)
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data()
