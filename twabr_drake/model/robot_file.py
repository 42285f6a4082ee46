"""A whole robot file: the physical keys and the optional ``control:``,
``sensors:`` and ``link:`` sections, validated like the physical keys (one line,
naming the file and the key); and gains files written by ``twabr design``.
"""

from __future__ import annotations

from twabr_drake.errors import InputError, short_repr

import dataclasses
import hashlib
import re
from pathlib import Path

from twabr_drake.model.conventions import DYNAMIC_PARAMS, ROTOR_CONVENTIONS
from twabr_drake.model.params import (PACKAGED_ROBOTS, PARAM_SPECS, SECTIONS, RobotParams, check_value,
                                      packaged_params_path, params_from_dict)
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.model.settings import ControlSettings, LinkSettings, link_from_dict, section_dict
from twabr_drake.model.yaml_input import read_yaml, short_path


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Everything a robot file says. ``name``: the file's stem. ``nominal``: the
    robot the controller is designed on, if not this one (the ``nominal:``
    section, written by ``twabr robustness`` into its failure files: the gains
    come from the nominal model, the physics from this file)."""

    params: RobotParams
    control: ControlSettings
    sensors: SensorNoise
    link: LinkSettings
    name: str
    source: str
    nominal: RobotParams | None = None

    @property
    def design_params(self) -> RobotParams:
        return self.nominal if self.nominal is not None else self.params

    def fingerprint(self) -> str:
        return fingerprint(self.params)


# Keys a study never varies (it scales only the dynamic parameters): the nominal
# robot of a failure file and the sampled one share them, or the file was edited.
SHARED_WITH_NOMINAL = tuple(k for k in PARAM_SPECS if k not in DYNAMIC_PARAMS)
FINGERPRINT = re.compile(r"^[0-9a-f]{12}$")
POLE_KEYS = ("poles", "observer_poles")


def fingerprint(params: RobotParams) -> str:
    """12 hex digits of a sha256 of the physical values (what a design depends on)."""
    text = repr([(f.name, float(getattr(params, f.name))) for f in dataclasses.fields(params)])
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _sensors(data, source) -> SensorNoise:
    data = section_dict(data, SensorNoise, "sensors")
    try:
        return SensorNoise(**data)
    except ValueError as err:
        raise InputError(f"{source}: {err}") from None


def _resolve(path) -> Path:
    if path is None:
        return packaged_params_path()
    if str(path) in PACKAGED_ROBOTS:
        return packaged_params_path(str(path))
    return Path(path)


def load_robot(path=None) -> RobotConfig:
    """Load and validate a robot file (default: the packaged BalanceBug; or a
    packaged robot's name)."""
    path = _resolve(path)
    source = short_path(path)
    data = read_yaml(path, "parameter file")
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping of parameter keys, got {type(data).__name__}")
    params = params_from_dict({k: v for k, v in data.items() if k not in SECTIONS}, source)
    try:
        check_pole_spelling(data.get("control"))
        control = ControlSettings.from_dict(data.get("control"))
        sensors = _sensors(data.get("sensors"), source)
        link = link_from_dict(data.get("link"), sensors.counts_per_rev)
        set_in = {k: data[k]["counts_per_rev"] for k in ("sensors", "link")
                  if isinstance(data.get(k), dict) and "counts_per_rev" in data[k]}
        if len(set(set_in.values())) > 1:
            raise InputError(f"counts_per_rev is {set_in['sensors']} in sensors: and {set_in['link']} in link:; "
                             "give it once (sensors:)")
    except ValueError as err:
        text = str(err)
        raise InputError(text if text.startswith(source) else f"{source}: {text}") from None
    nominal = _nominal(data, params, source)
    robot = RobotConfig(params, control, sensors, link, path.stem, source, nominal)
    check_designed_for(control, robot, source)  # a control: section pasted from another robot's design
    check_control_poles(control, robot.design_params.sample_time, f"{source}: control")
    return robot


def _nominal(data: dict, params: RobotParams, source: str) -> RobotParams | None:
    """The ``nominal:`` section (a failure file's): a whole robot, sharing
    :data:`SHARED_WITH_NOMINAL` with the file's robot; absent: ``None``."""
    if "nominal" not in data:
        return None
    section = data["nominal"]
    if not isinstance(section, dict):
        raise InputError(f"{source}: nominal: must hold the physical keys of the robot the gains are designed on "
                         f"(twabr robustness writes it), got {short_repr(section)}; to design on this robot, "
                         "leave the section out")
    nominal = params_from_dict(section, f"{source}: nominal")
    for key in SHARED_WITH_NOMINAL:
        mine, theirs = getattr(params, key), getattr(nominal, key)
        if mine != theirs:
            raise InputError(f"{source}: nominal.{key} = {theirs:g} but {key} = {mine:g}: a study varies only the "
                             f"dynamic parameters, so the nominal and the sampled robot share {key}; the file was "
                             "changed after the study")
    return nominal


def check_pole_spelling(section) -> None:
    """Complex poles written as text (``"-3+2j"``) are plain numbers
    (:func:`twabr_drake.numeric.parse_complex`: no ``1_0j``); the rest of the
    section is :class:`ControlSettings`' to check."""
    from twabr_drake.numeric import parse_complex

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
    from twabr_drake.numeric import check_poles_nyquist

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
    try:
        check_pole_spelling(data["control"])
        control = ControlSettings.from_dict(data["control"])
    except ValueError as err:
        raise InputError(f"{source}: {err}") from None
    check_designed_for(control, robot, source)
    check_control_poles(control, robot.design_params.sample_time, f"{source}: control")
    return control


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
    same_robot = fingerprint(dataclasses.replace(design_params, sample_time=Ts)) == made.get("fingerprint")
    if Ts != design_params.sample_time and same_robot:  # Ts is in the fingerprint too: say what differs
        raise InputError(f"{source}: designed for sample time {Ts:g} s, not {design_params.sample_time:g} s: "
                         "design the gains for this sample time")
    if not same_robot:
        raise InputError(f"{source}: designed for robot {made.get('robot')!r} (fingerprint "
                         f"{made.get('fingerprint')}), not for {robot.name!r} ({fingerprint(design_params)}): "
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
