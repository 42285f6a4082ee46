"""A whole robot file: the physical keys and the optional ``sensors:``, ``link:``,
``actuator:`` and ``nominal:`` sections, validated like the physical keys (one line, naming the
file and the key). The ``control:`` section is kept as the file gives it (a
mapping): its keys belong to the controllers, which check it
(:func:`twabr_drake.controllers.control_section.load_robot` loads a robot file
with its ``control:`` section checked, and gains files).
"""

from __future__ import annotations

from twabr_drake.errors import InputError, did_you_mean, short_repr

import dataclasses
import hashlib
import re
from pathlib import Path

from twabr_drake.model.actuators.config import DESIGN_KEYS, ActuatorConfig, actuator_from_dict
from twabr_drake.model.conventions import DYNAMIC_PARAMS, ROTOR_CONVENTIONS
from twabr_drake.model.params import (PACKAGED_ROBOTS, PARAM_SPECS, SECTIONS, RobotParams, check_value,
                                      packaged_params_path, params_from_dict)
from twabr_drake.model.sensors import WIRING_KEYS, SensorNoise, SensorWiring
from twabr_drake.model.settings import LinkSettings, link_from_dict, section_dict
from twabr_drake.model.yaml_input import read_yaml, short_path


@dataclasses.dataclass(frozen=True)
class RobotConfig:
    """Everything a robot file says. ``name``: the file's stem. ``nominal``: the
    robot the controller is designed on, if not this one (the ``nominal:``
    section, written by ``twabr robustness`` into its failure files: the gains
    come from the nominal model, the physics from this file)."""

    params: RobotParams
    control: object  # the control: mapping (a ControlSettings once the controllers checked it)
    sensors: SensorNoise
    link: LinkSettings
    name: str
    source: str
    nominal: RobotParams | None = None
    # the actuator: section (model/actuators/config.py); default the ideal torque source
    actuator: ActuatorConfig = ActuatorConfig()
    # the sensors: section's wiring keys (model/sensors.py SensorWiring; the host driver applies them)
    sensor_wiring: SensorWiring = SensorWiring()
    path: Path | None = None  # the file itself (``source`` is its name as messages show it)

    @property
    def design_params(self) -> RobotParams:
        return self.nominal if self.nominal is not None else self.params

    def fingerprint(self) -> str:
        return fingerprint(self.params, self.actuator)


# Keys a study never varies (it scales only the dynamic parameters): the nominal
# robot of a failure file and the sampled one share them, or the file was edited.
SHARED_WITH_NOMINAL = tuple(k for k in PARAM_SPECS if k not in DYNAMIC_PARAMS)
FINGERPRINT = re.compile(r"^[0-9a-f]{12}$")
POLE_KEYS = ("poles", "observer_poles")


def fingerprint(params: RobotParams, actuator: ActuatorConfig | None = None) -> str:
    """12 hex digits of a sha256 of the physical values (what a design depends on); with a DC motor
    or a stepper also its type and the keys its design model and command limit depend on (gains
    in volts or rad/s^2 are not for the torque robot of the same physics). The ideal torque
    source adds nothing: its robots keep their fingerprints."""
    text = repr([(f.name, float(getattr(params, f.name))) for f in dataclasses.fields(params)])
    if actuator is not None and not actuator.is_ideal_torque:
        text += repr([(name, getattr(actuator, name)) for name in DESIGN_KEYS])
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def _sensors(data, source) -> tuple[SensorNoise, SensorWiring]:
    """The ``sensors:`` section: its noise keys (SensorNoise) and its wiring keys (SensorWiring)."""
    if isinstance(data, dict):
        unknown = [k for k in data if k not in WIRING_KEYS and k not in NOISE_KEYS]
        if unknown:
            raise InputError(f"{source}: sensors: unknown key(s) {short_repr(unknown, 120)}"
                             f"{did_you_mean(unknown, NOISE_KEYS + WIRING_KEYS)}; allowed keys are "
                             f"{list(NOISE_KEYS + WIRING_KEYS)}")
        wiring = {k: v for k, v in data.items() if k in WIRING_KEYS}
        data = {k: v for k, v in data.items() if k not in WIRING_KEYS}
    else:
        wiring = {}
    data = section_dict(data, SensorNoise, "sensors")
    try:
        return SensorNoise(**data), SensorWiring(**wiring)
    except ValueError as err:
        raise InputError(f"{source}: {err}") from None


NOISE_KEYS = tuple(f.name for f in dataclasses.fields(SensorNoise))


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
        control = data.get("control")
        if control is not None and not isinstance(control, dict):
            raise InputError(f"control: expected a mapping of keys, got {type(control).__name__}")
        sensors, sensor_wiring = _sensors(data.get("sensors"), source)
        link = link_from_dict(data.get("link"), sensors.counts_per_rev)
        actuator = actuator_from_dict(data.get("actuator"), params)
        set_in = {k: data[k]["counts_per_rev"] for k in ("sensors", "link")
                  if isinstance(data.get(k), dict) and "counts_per_rev" in data[k]}
        if len(set(set_in.values())) > 1:
            raise InputError(f"counts_per_rev is {set_in['sensors']} in sensors: and {set_in['link']} in link:; "
                             "give it once (sensors:)")
    except ValueError as err:
        text = str(err)
        raise InputError(text if text.startswith(source) else f"{source}: {text}") from None
    nominal = _nominal(data, params, source)
    return RobotConfig(params, control or {}, sensors, link, path.stem, source, nominal, actuator,
                       sensor_wiring, path)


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
