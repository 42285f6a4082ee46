"""What drives the wheels: the ``actuator:`` section of a robot file and its Drake systems.

:mod:`~twabr_drake.model.actuators.config` parses and validates the section
(:class:`ActuatorConfig`); the systems (DC motor, stepper) are in
:mod:`~twabr_drake.model.actuators.dc_motor` and :mod:`~twabr_drake.model.actuators.stepper`.
"""

from twabr_drake.model.actuators.config import (ACTUATOR_TYPES, COMMAND_UNITS, DC_MOTOR, STEPPER, TORQUE,  # noqa: F401
                                                ActuatorConfig, actuator_from_dict)
