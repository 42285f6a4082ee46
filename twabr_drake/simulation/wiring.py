"""The closed loop, wired once: plant, sensors, estimator, controller, delay, torque limit.

::

    reference -> controller -> saturation -> [delay] -> plant
                     ^                 |                   |
                     |                 v                   v
                [estimator] <-- limited command       [sensors] <- [noise]
                     ^                                    |
                     +-------------- measurement ---------+

:func:`wire_loop` connects the blocks of a :class:`LoopParts` by their port
names, whatever they are made of: the Python loop
(:mod:`twabr_drake.simulation.closed_loop`), the all-C++ loop
(:mod:`twabr_drake.simulation.fast_loop`) and the hanging robot
(:mod:`twabr_drake.simulation.downward`) are this wiring with other blocks.
"""

from __future__ import annotations

import dataclasses

from pydrake.systems.primitives import Saturation, ZeroOrderHold

from twabr_drake.model.plant import NUM_INPUTS


@dataclasses.dataclass
class LoopParts:
    """The blocks of one loop, each a Drake system with these named ports.

    plant : input ``torque``; outputs ``state`` and ``measurement`` (and maybe ``pose``, ``status``).
    controller : inputs ``state``, ``reference``; output ``torque`` (and maybe ``status``).
    Ts : s, the controller's period (the delay's).
    torque_limit : N m per wheel, the saturation's.
    sensors : inputs ``state`` and ``noise``; outputs ``state`` and ``measurement`` (None: perfect).
    noise : the sensors' noise source (one output), added first: ``SetRandomContext``
        seeds subsystems in the order they were added.
    estimator : inputs ``measurement`` and ``torque`` (the command within the limit, before the
        delay: what the controller knows, as on the robot); output ``estimate`` (None: the
        controller acts on the (sensed) state).
    delay : one sample of actuation delay: the command u(k) computed at t_k reaches the motors
        over [t_(k+1), t_(k+2)) (a ``ZeroOrderHold`` after the controller's own hold).
    compensation : input and output ``torque``: the controller side's deadband compensation,
        after the limit (the estimator is fed the command before it;
        :mod:`twabr_drake.controllers.deadband_compensation`). None: none.
    nonideal : inputs ``torque`` and ``state`` (the plant's), output ``torque`` (at the wheels):
        the actuator's deadband, backlash and Coulomb friction
        (:func:`twabr_drake.model.actuators.nonideal.nonideal_chain`), before the plant. None: none.
    actuator : inputs ``command`` and ``state`` (the plant's), output ``torque`` (N m at the wheels):
        a DC motor or a stepper (:func:`twabr_drake.model.actuators.systems.actuator_system`), after
        the limit and the delay, before the nonidealities. The controller's ``torque`` output then
        carries the actuator's command (V, rad/s^2) and ``torque_limit`` is the command's limit, in
        its unit. None: the command is the wheel torque.
    """

    plant: object
    controller: object
    Ts: float
    torque_limit: float
    sensors: object | None = None
    noise: object | None = None
    estimator: object | None = None
    delay: bool = False
    compensation: object | None = None
    nonideal: object | None = None
    actuator: object | None = None


@dataclasses.dataclass
class LoopPorts:
    """What :func:`wire_loop` returns: the added systems and the loop's signals."""

    plant: object
    controller: object
    estimator: object | None
    state: object  # the plant's true state
    sensed: object  # the state the sensors give (the true state without sensors)
    measurement: object
    torque: object  # applied to the plant (after the limit and the delay)
    command: object  # the controller's
    acted_on: object  # the state the controller acts on (sensed, or the estimate)
    reference: object  # the controller's reference input (unconnected)
    estimate: object | None = None
    wheel_torque: object | None = None  # at the wheels: after the actuator and the nonidealities (else ``torque``)
    actuator: object | None = None  # the added actuator system (None: ideal torque)


def wire_loop(builder, parts: LoopParts) -> LoopPorts:
    """Add the parts to ``builder`` and connect them; the controller's ``reference``
    input is left for the caller."""
    if parts.noise is not None:
        noise = builder.AddNamedSystem("sensor_noise", parts.noise)
    plant = builder.AddNamedSystem("plant", parts.plant)
    controller = builder.AddNamedSystem("controller", parts.controller)

    command = controller.GetOutputPort("torque")
    limit = parts.torque_limit
    saturation = builder.AddNamedSystem("torque_limit", Saturation([-limit] * NUM_INPUTS, [limit] * NUM_INPUTS))
    builder.Connect(command, saturation.get_input_port())
    limited = torque = saturation.get_output_port()  # the command within the limit: what the estimator is fed
    if parts.compensation is not None:
        compensation = builder.AddNamedSystem("deadband_compensation", parts.compensation)
        builder.Connect(limited, compensation.GetInputPort("torque"))
        torque = compensation.GetOutputPort("torque")
    if parts.delay:
        # One sample: the hold samples the limited command at t_k before the controller's own update
        # (Drake's simultaneous discrete updates), so u(k-1) reaches the motors over [t_k, t_(k+1)).
        # (DiscreteTimeDelay(Ts, 1) would be two samples: it outputs the value it sampled at t_(k-1).)
        delay = builder.AddNamedSystem("actuation_delay", ZeroOrderHold(parts.Ts, NUM_INPUTS))
        builder.Connect(torque, delay.get_input_port())
        torque = delay.get_output_port()
    wheel_torque = torque
    actuator = None
    if parts.actuator is not None:  # the command (V, rad/s^2) to the wheel torque
        actuator = builder.AddNamedSystem("actuator", parts.actuator)
        builder.Connect(torque, actuator.GetInputPort("command"))
        builder.Connect(plant.GetOutputPort("state"), actuator.GetInputPort("state"))
        wheel_torque = actuator.GetOutputPort("torque")
    if parts.nonideal is not None:
        nonideal = builder.AddNamedSystem("actuator_nonidealities", parts.nonideal)
        builder.Connect(wheel_torque, nonideal.GetInputPort("torque"))
        builder.Connect(plant.GetOutputPort("state"), nonideal.GetInputPort("state"))
        wheel_torque = nonideal.GetOutputPort("torque")
    builder.Connect(wheel_torque, plant.GetInputPort("torque"))

    state, sensed, measurement = plant.GetOutputPort("state"), plant.GetOutputPort("state"), \
        plant.GetOutputPort("measurement")
    if parts.sensors is not None:
        sensors = builder.AddNamedSystem("sensors", parts.sensors)
        builder.Connect(state, sensors.GetInputPort("state"))
        builder.Connect(noise.get_output_port(), sensors.GetInputPort("noise"))
        sensed, measurement = sensors.GetOutputPort("state"), sensors.GetOutputPort("measurement")

    estimator = estimate = None
    acted_on = sensed
    if parts.estimator is not None:
        estimator = builder.AddNamedSystem("estimator", parts.estimator)
        builder.Connect(measurement, estimator.GetInputPort("measurement"))
        builder.Connect(limited, estimator.GetInputPort("torque"))  # the command, not the delayed torque
        estimate = acted_on = estimator.GetOutputPort("estimate")
    builder.Connect(acted_on, controller.GetInputPort("state"))
    return LoopPorts(plant, controller, estimator, state, sensed, measurement, torque, command, acted_on,
                     controller.GetInputPort("reference"), estimate, wheel_torque, actuator)
