"""The Drake system of an actuator: in the simulated loop, and in the design model."""

from __future__ import annotations

from twabr_drake.model.actuators.config import DC_MOTOR, STEPPER, ActuatorConfig
from twabr_drake.model.actuators.dc_motor import DcMotor
from twabr_drake.model.actuators.inverse_dynamics import AccelerationServo
from twabr_drake.model.actuators.stepper import Stepper


def actuator_system(params, actuator: ActuatorConfig | None, rotor: str = "lab", design: bool = False):
    """The system between the command and the plant's ``torque`` input (inputs ``command``
    and ``state``, output ``torque``), or None for the ideal torque source.

    ``design=False``: the simulated actuator (``DcMotor`` with its inductance, ``Stepper``
    with its pull-out curve and lost steps). ``design=True``: the one the linear design model
    is made with (``DcMotor`` quasi-static: the current follows the voltage at once;
    ``AccelerationServo``: the ideal stepper, the acceleration-input model)."""
    if actuator is None or actuator.is_ideal_torque:
        return None
    if actuator.type == DC_MOTOR:
        return DcMotor(params, actuator, quasi_static=design)
    if actuator.type == STEPPER:
        return AccelerationServo(params, rotor) if design else Stepper(params, actuator)
    raise ValueError(f"no system for actuator type {actuator.type!r}")


def connect_actuator(builder, actuator, plant):
    """Add nothing: wire an added ``actuator`` system to an added ``plant`` (its ``torque``
    to the plant's ``torque``, the plant's ``state`` to its ``state``); returns its ``command`` input."""
    builder.Connect(actuator.GetOutputPort("torque"), plant.GetInputPort("torque"))
    builder.Connect(plant.GetOutputPort("state"), actuator.GetInputPort("state"))
    return actuator.GetInputPort("command")
