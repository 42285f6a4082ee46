"""The hanging robot (theta near pi), with or without the damping controller."""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, Saturation, VectorLogSink

from twabr_drake.controllers.downward import DownwardDesign
from twabr_drake.controllers.pole_placement_controller import PolePlacementController
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import NUM_INPUTS, THETA, TwabrPlant, set_initial_state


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

    With ``design`` None the motors are off (open loop)."""
    builder = DiagramBuilder()
    plant = builder.AddSystem(TwabrPlant(params))
    if design is None:
        torque = builder.AddSystem(ConstantVectorSource(np.zeros(NUM_INPUTS))).get_output_port()
        period = params.sample_time
    else:
        controller = builder.AddSystem(PolePlacementController(design.K, design.N, design.Ts,
                                                               operating_point=design.operating_point))
        reference = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
        builder.Connect(reference.get_output_port(), controller.GetInputPort("reference"))
        builder.Connect(plant.GetOutputPort("state"), controller.GetInputPort("state"))
        limit = params.torque_limit
        saturation = builder.AddSystem(Saturation([-limit] * NUM_INPUTS, [limit] * NUM_INPUTS))
        builder.Connect(controller.GetOutputPort("torque"), saturation.get_input_port())
        torque = saturation.get_output_port()
        period = design.Ts
    builder.Connect(torque, plant.GetInputPort("torque"))
    log = builder.AddSystem(VectorLogSink(6, publish_period=period / 4))
    builder.Connect(plant.GetOutputPort("state"), log.get_input_port())
    simulator = Simulator(builder.Build())
    x0 = np.zeros(6)
    x0[THETA] = np.pi + theta_offset
    set_initial_state(plant, simulator.get_mutable_context(), x0)
    simulator.get_mutable_integrator().set_target_accuracy(1e-8)
    simulator.AdvanceTo(duration)
    data = log.FindLog(simulator.get_context())
    return data.sample_times(), data.data()
