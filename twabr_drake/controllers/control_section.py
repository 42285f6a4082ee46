"""Robot files with their ``control:`` section checked, and gains files.

The model layer reads a robot file's physics, sensors and link; the
``control:`` keys are the controllers' (:mod:`twabr_drake.controllers.settings`),
so a robot file is loaded with them here.
"""

from __future__ import annotations

import dataclasses

from twabr_drake.controllers.settings import ControlSettings
from twabr_drake.errors import InputError, short_repr
from twabr_drake.model import robot_file
from twabr_drake.model.conventions import ROTOR_CONVENTIONS
from twabr_drake.model.params import check_value
from twabr_drake.model.robot_file import FINGERPRINT, POLE_KEYS, RobotConfig, fingerprint
from twabr_drake.model.yaml_input import read_yaml, short_path
from twabr_drake.numeric import check_poles_nyquist, parse_complex


def load_robot(path=None) -> RobotConfig:
    """Load and validate a robot file (default: the packaged BalanceBug; or a
    packaged robot's name), its ``control:`` section a ``ControlSettings``."""
    robot = robot_file.load_robot(path)
    if isinstance(robot.control, ControlSettings):
        return robot
    try:
        check_pole_spelling(robot.control)
        control = ControlSettings.from_dict(robot.control)
    except ValueError as err:
        text = str(err)
        raise InputError(text if text.startswith(robot.source) else f"{robot.source}: {text}") from None
    robot = dataclasses.replace(robot, control=control)
    check_designed_for(control, robot, robot.source)  # a control: section pasted from another robot's design
    check_control_poles(control, robot.design_params.sample_time, f"{robot.source}: control")
    return robot


def check_pole_spelling(section) -> None:
    """Complex poles written as text (``"-3+2j"``) are plain numbers
    (:func:`twabr_drake.numeric.parse_complex`: no ``1_0j``); the rest of the
    section is :class:`ControlSettings`' to check."""
    if not isinstance(section, dict):
        return
    for key in POLE_KEYS:
        values = section.get(key)
        if isinstance(values, list):
            for i, v in enumerate(values):
                if isinstance(v, str):
                    parse_complex(v, f"control.{key}[{i}]")


def check_control_poles(control: ControlSettings, sample_time: float, where: str) -> None:
    """Every pole of ``control`` below the Nyquist frequency of ``sample_time``
    (:func:`twabr_drake.numeric.check_poles_nyquist`)."""
    for key in POLE_KEYS:
        poles = getattr(control, key)
        if poles is not None:
            check_poles_nyquist(poles, sample_time, f"{where}.{key}" if where else key)


def load_gains(path, robot: RobotConfig) -> ControlSettings:
    """A gains file (a ``control:`` section from ``twabr design --output``), refused
    if it was designed for another robot or sample time."""
    source = short_path(path)
    data = read_yaml(path, "gains file")
    if not isinstance(data, dict) or set(data) - {"control"} or "control" not in data:
        raise InputError(f"{source}: a gains file holds one 'control:' section (from twabr design --output)")
    if data["control"] is None:
        raise InputError(f"{source}: control is empty (the file is cut short?): write the gains again with "
                         "twabr design --output")
    try:
        check_pole_spelling(data["control"])
        control = ControlSettings.from_dict(data["control"])
    except ValueError as err:
        raise InputError(f"{source}: {err}") from None
    check_designed_for(control, robot, source)
    empty = _empty_key(data["control"], "control")
    if empty is not None:  # a key with no value: the file cut after it (designed_for: is refused by from_dict)
        raise InputError(f"{source}: {empty} is empty (the file is cut short?): write the gains again with "
                         "twabr design --output")
    if not control.values:  # controller: and designed_for: but no gain: the defaults would run, unsaid
        raise InputError(f"{source}: control: holds no gains (poles, weights, ...; the file is cut short?): write "
                         "the gains again with twabr design --output")
    missing = _missing_keys(control)
    if missing:  # a file cut between two keys: the missing ones would run with their defaults, unsaid
        raise InputError(f"{source}: control: has no {', '.join(missing)}, which twabr design --output writes for "
                         f"controller {control.controller!r} (the file is cut short?): write the gains again")
    check_control_poles(control, robot.design_params.sample_time, f"{source}: control")
    return control


def _missing_keys(control: ControlSettings) -> list:
    """The keys ``twabr design --output`` writes for the gains' controller (its settings, and the
    observer poles of an observed loop) that ``control`` lacks; none for a section naming no
    controller, or one this project does not know (the registry refuses it later)."""
    # start-up: reading a robot file needs neither (options pulls in the estimation layer and Drake);
    # only a gains file's completeness check does
    from twabr_drake.controllers.options import LoopOptions, control_section
    from twabr_drake.controllers.registry import controller_names  # the same: a gains file only

    if control.controller not in controller_names():
        return []
    written = ControlSettings.from_dict(control_section(LoopOptions(control.controller))).values
    return [key for key in written if key not in control.values]


def _empty_key(value, where: str) -> str | None:
    """The first key of a gains file's section with no value (``key:`` and nothing, as in a file
    cut after it), or None; twabr design writes none."""
    if value is None:
        return where
    if isinstance(value, dict):
        for key, item in value.items():
            found = _empty_key(item, f"{where}.{key}")
            if found is not None:
                return found
    return None


def check_designed_for(control: ControlSettings, robot: RobotConfig, source: str) -> None:
    """Refuse gains whose ``designed_for`` names another sample time or robot (the
    robot the gains are designed on: a failure file's ``nominal:``), or whose
    ``designed_for`` is not what ``twabr design`` writes."""
    made = control.designed_for
    if made is None:
        return
    _check_designed_for_values(made, source)
    Ts = float(made["sample_time"])
    design_params = robot.design_params
    same_robot = fingerprint(dataclasses.replace(design_params, sample_time=Ts), robot.actuator) == \
        made.get("fingerprint")
    if Ts != design_params.sample_time and same_robot:  # Ts is in the fingerprint too: say what differs
        raise InputError(f"{source}: designed for sample time {Ts:g} s, not {design_params.sample_time:g} s: "
                         "design the gains for this sample time")
    if not same_robot:
        also = "" if Ts == design_params.sample_time else \
            f", and for sample time {Ts:g} s, not {design_params.sample_time:g} s"
        here = fingerprint(design_params, robot.actuator)
        if made.get("robot") == robot.name:  # one name, two robots: say what differs, not the name twice
            raise InputError(f"{source}: designed for a robot named {robot.name!r} whose parameters are not those of "
                             f"{robot.source} (fingerprint {made.get('fingerprint')}, not {here}){also}: "
                             "design the gains for this robot")
        raise InputError(f"{source}: designed for robot {made.get('robot')!r} (fingerprint "
                         f"{made.get('fingerprint')}), not for {robot.name!r} ({here}){also}: "
                         "design the gains for this robot")


def _check_designed_for_values(made: dict, source: str) -> None:
    """``designed_for``'s values as ``twabr design`` writes them: sample_time a
    number in the range of a robot's, fingerprint 12 hex digits, robot a name,
    rotor a convention."""
    where = f"{source}: control.designed_for"
    try:
        check_value("sample_time", made.get("sample_time"))
    except ValueError as err:
        raise InputError(f"{where}.sample_time: {str(err).replace('parameter ', '', 1)}") from None
    if not (isinstance(made.get("fingerprint"), str) and FINGERPRINT.match(made["fingerprint"])):
        raise InputError(f"{where}.fingerprint must be 12 hex digits (twabr design writes it), "
                         f"got {short_repr(made.get('fingerprint'))}")
    if not isinstance(made.get("robot"), str):
        raise InputError(f"{where}.robot must be a robot's name, got {short_repr(made.get('robot'))}")
    if "rotor" in made and made["rotor"] not in ROTOR_CONVENTIONS:
        raise InputError(f"{where}.rotor must be one of {list(ROTOR_CONVENTIONS)}, got {short_repr(made['rotor'])}")
