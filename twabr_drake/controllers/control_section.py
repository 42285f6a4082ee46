"""Robot files with their ``control:`` section checked, and gains files.

The model layer reads a robot file's physics, sensors and link; the
``control:`` keys are the controllers' (:mod:`twabr_drake.controllers.settings`),
so a robot file is loaded with them here.
"""

from __future__ import annotations

import dataclasses

from twabr_drake.controllers.settings import ControlSettings
from twabr_drake.errors import InputError
from twabr_drake.model import robot_file
from twabr_drake.model.robot_file import RobotConfig, fingerprint
from twabr_drake.model.yaml_input import read_yaml, short_path


def load_robot(path=None) -> RobotConfig:
    """Load and validate a robot file (default: the packaged BalanceBug; or a
    packaged robot's name), its ``control:`` section a ``ControlSettings``."""
    robot = robot_file.load_robot(path)
    if isinstance(robot.control, ControlSettings):
        return robot
    try:
        control = ControlSettings.from_dict(robot.control)
    except ValueError as err:
        text = str(err)
        raise InputError(text if text.startswith(robot.source) else f"{robot.source}: {text}") from None
    robot = dataclasses.replace(robot, control=control)
    check_designed_for(control, robot, robot.source)  # a control: section pasted from another robot's design
    return robot


def load_gains(path, robot: RobotConfig) -> ControlSettings:
    """A gains file (a ``control:`` section from ``twabr design --output``), refused
    if it was designed for another robot or sample time."""
    source = short_path(path)
    data = read_yaml(path, "gains file")
    if not isinstance(data, dict) or set(data) - {"control"} or "control" not in data:
        raise InputError(f"{source}: a gains file holds one 'control:' section (from twabr design --output)")
    try:
        control = ControlSettings.from_dict(data["control"])
    except ValueError as err:
        raise InputError(f"{source}: {err}") from None
    check_designed_for(control, robot, source)
    return control


def check_designed_for(control: ControlSettings, robot: RobotConfig, source: str) -> None:
    """Refuse gains whose ``designed_for`` names another sample time or robot."""
    made = control.designed_for
    if made is None:
        return
    try:
        Ts = float(made.get("sample_time"))
    except (TypeError, ValueError):
        raise InputError(f"{source}: designed_for.sample_time must be a number (s), "
                         f"got {made.get('sample_time')!r}") from None
    same_robot = fingerprint(dataclasses.replace(robot.params, sample_time=Ts)) == made.get("fingerprint")
    if Ts != robot.params.sample_time and same_robot:  # Ts is in the fingerprint too: say what differs
        raise InputError(f"{source}: designed for sample time {Ts:g} s, not {robot.params.sample_time:g} s: "
                         "design the gains for this sample time")
    if not same_robot:
        raise InputError(f"{source}: designed for robot {made.get('robot')!r} (fingerprint "
                         f"{made.get('fingerprint')}), not for {robot.name!r} ({robot.fingerprint()}): "
                         "design the gains for this robot")
