"""The Drake system of an actuator: in the simulated loop, and in the design model."""

from __future__ import annotations

import dataclasses

from pydrake.systems.framework import Diagram, DiagramBuilder

from twabr_drake.model.actuators.config import DC_MOTOR, STEPPER, ActuatorConfig
from twabr_drake.model.actuators.dc_motor import DcMotor
from twabr_drake.model.actuators.inverse_dynamics import AccelerationServo
from twabr_drake.model.actuators.stepper import Stepper
from twabr_drake.model.plant import set_initial_state


def actuator_system(params, actuator: ActuatorConfig | None, rotor: str = "lab", design: bool = False,
                    pullout_scale: float = 1.0):
    """The system between the command and the plant's ``torque`` input (inputs ``command``
    and ``state``, output ``torque``), or None for the ideal torque source.

    ``design=False``: the simulated actuator (``DcMotor`` with its inductance, ``Stepper``
    with its pull-out curve and lost steps). ``design=True``: the one the linear design model
    is made with (``DcMotor`` quasi-static: the current follows the voltage at once;
    ``AccelerationServo``: the ideal stepper, the acceleration-input model). ``pullout_scale``:
    the simulated stepper's pull-out torque is this times the file's (a weaker supply)."""
    if actuator is None or actuator.is_ideal_torque:
        return None
    if actuator.type == DC_MOTOR:
        return DcMotor(params, actuator, quasi_static=design)
    if actuator.type == STEPPER:
        if design:
            return AccelerationServo(params, rotor)
        if pullout_scale != 1.0:
            curve = tuple((w, pullout_scale * t) for w, t in actuator.pullout_torque)
            actuator = dataclasses.replace(actuator, pullout_torque=curve)
        return Stepper(params, actuator)
    raise ValueError(f"no system for actuator type {actuator.type!r}")


def connect_actuator(builder, actuator, plant):
    """Add nothing: wire an added ``actuator`` system to an added ``plant`` (its ``torque``
    to the plant's ``torque``, the plant's ``state`` to its ``state``); returns its ``command`` input."""
    builder.Connect(actuator.GetOutputPort("torque"), plant.GetInputPort("torque"))
    builder.Connect(plant.GetOutputPort("state"), actuator.GetInputPort("state"))
    return actuator.GetInputPort("command")


class ActuatedPlant(Diagram):
    """A plant with its actuator in front: input ``torque`` carries the actuator's command
    (V, rad/s^2: what a TORQUE frame carries to a robot with this actuator), outputs the
    plant's (``state``, ``measurement``, ``pose`` where it has them), the actuator's
    ``wheel_torque`` (N m) and, for a stepper, ``lost_steps``. The plant's continuous state
    comes first in the diagram's (its lab state is ``[:6]`` of the whole).

    Parameters
    ----------
    plant : a plant with input ``torque`` (N m) and output ``state``
    actuator_system : the system of :func:`actuator_system` (inputs ``command``, ``state``)
    """

    def __init__(self, plant, actuator_system):
        super().__init__()
        builder = DiagramBuilder()
        self.inner_plant = builder.AddNamedSystem("plant", plant)
        self.actuator = builder.AddNamedSystem("actuator", actuator_system)
        builder.ExportInput(connect_actuator(builder, self.actuator, self.inner_plant), "torque")
        for i in range(plant.num_output_ports()):
            port = plant.get_output_port(i)
            builder.ExportOutput(port, port.get_name())
        builder.ExportOutput(self.actuator.GetOutputPort("torque"), "wheel_torque")
        if self.actuator.HasOutputPort("lost_steps"):
            builder.ExportOutput(self.actuator.GetOutputPort("lost_steps"), "lost_steps")
        builder.BuildInto(self)
        self.set_name("actuated_" + (plant.get_name() or "plant"))

    def set_initial_state(self, context, state):
        """The lab's six states of the plant (the actuator's state stays: in step, at rest)."""
        try:  # this diagram's own context (inside another: an actuator around the nonidealities), or a root one
            self.ValidateContext(context)
            mine = context
        except RuntimeError:
            mine = self.GetMyMutableContextFromRoot(context)
        set_initial_state(self.inner_plant, self.GetMutableSubsystemContext(self.inner_plant, mine), state)
