"""Robot parameters in the lab's symbols, loaded from YAML and validated.

Every parameter file carries exactly the keys of :data:`PARAM_RANGES`; a missing
or unknown key, a non-number, or a value outside its range is a ``ValueError``
that names the key and the allowed range.
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path

import yaml

# Allowed range of every key: "> 0" (strictly positive) or ">= 0".
POSITIVE = "> 0"
NON_NEGATIVE = ">= 0"
PARAM_RANGES = {
    "M": POSITIVE,  # body mass, kg
    "m": POSITIVE,  # mass of one wheel, kg
    "r": POSITIVE,  # wheel radius, m
    "b": POSITIVE,  # half the wheel track, m
    "l": POSITIVE,  # axle to body centre of mass, m
    "g": POSITIVE,  # gravity, m/s^2
    "Jxx": NON_NEGATIVE,  # body roll inertia, kg m^2
    "Jyy": NON_NEGATIVE,  # body pitch inertia, kg m^2
    "Jzz": NON_NEGATIVE,  # body yaw inertia, kg m^2
    "Jwa": NON_NEGATIVE,  # wheel axial inertia, kg m^2
    "Jwd": NON_NEGATIVE,  # wheel diametral inertia, kg m^2
    "Jra": NON_NEGATIVE,  # rotor axial inertia, kg m^2
    "Jrd": NON_NEGATIVE,  # rotor diametral inertia, kg m^2
    "gamma": POSITIVE,  # gear ratio, rotor turns per wheel turn
    "c_r": NON_NEGATIVE,  # right motor viscous friction, N m s/rad
    "c_l": NON_NEGATIVE,  # left motor viscous friction, N m s/rad
    "torque_limit": NON_NEGATIVE,  # N m per wheel
    "sample_time": POSITIVE,  # control period, s
}

DEFAULT_ROBOT = "balancebug"


@dataclasses.dataclass(frozen=True)
class RobotParams:
    """Physical parameters of a TWABR (SI units, lab symbols)."""

    M: float
    m: float
    r: float
    b: float
    l: float  # noqa: E741 (the lab's symbol)
    g: float
    Jxx: float
    Jyy: float
    Jzz: float
    Jwa: float
    Jwd: float
    Jra: float
    Jrd: float
    gamma: float
    c_r: float
    c_l: float
    torque_limit: float
    sample_time: float

    def __post_init__(self):
        for key, allowed in PARAM_RANGES.items():
            _check_value(key, getattr(self, key), allowed)

    def replace(self, **changes) -> "RobotParams":
        """A copy with some values changed (validated again)."""
        return dataclasses.replace(self, **changes)


def _check_value(key, value, allowed):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"parameter '{key}' must be a number {allowed}, got {value!r}")
    if not math.isfinite(value):
        raise ValueError(f"parameter '{key}' must be a finite number {allowed}, got {value!r}")
    if allowed == POSITIVE and not value > 0:
        raise ValueError(f"parameter '{key}' must be > 0, got {value!r}")
    if allowed == NON_NEGATIVE and not value >= 0:
        raise ValueError(f"parameter '{key}' must be >= 0, got {value!r}")


def params_from_dict(data: dict, source: str = "parameters") -> RobotParams:
    """Validate a mapping of the lab's keys and build :class:`RobotParams`."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: expected a mapping of parameter keys, got {type(data).__name__}")
    missing = [k for k in PARAM_RANGES if k not in data]
    unknown = [k for k in data if k not in PARAM_RANGES]
    if missing:
        raise ValueError(f"{source}: missing parameter key(s) {missing}; required keys are {list(PARAM_RANGES)}")
    if unknown:
        raise ValueError(f"{source}: unknown parameter key(s) {unknown}; allowed keys are {list(PARAM_RANGES)}")
    try:
        return RobotParams(**{k: data[k] for k in PARAM_RANGES})
    except ValueError as err:
        raise ValueError(f"{source}: {err}") from None


def _models_dir() -> Path:
    """The installed ``models/`` (package ``twabr_drake.models``), or the source
    checkout's when the package is imported from the checkout itself."""
    try:
        return Path(str(resources.files("twabr_drake.models")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[2] / "models"


def packaged_params_path(name: str = DEFAULT_ROBOT) -> Path:
    """Path of a parameter file shipped with the package (``models/NAME.yaml``)."""
    path = _models_dir() / f"{name}.yaml"
    if not path.is_file():
        raise ValueError(f"no packaged robot named {name!r}")
    return path


def load_params(path: str | Path | None = None) -> RobotParams:
    """Load and validate a YAML parameter file (default: the BalanceBug).

    ``path`` may also be the name of a packaged robot: ``"balancebug"`` or
    ``"nxtway_gs"``.
    """
    if path is None:
        path = packaged_params_path()
    elif str(path) in ("balancebug", "nxtway_gs"):
        path = packaged_params_path(str(path))
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as err:
        raise ValueError(f"cannot read parameter file {str(path)!r}: {err.strerror}") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as err:
        raise ValueError(f"{path}: not valid YAML ({err.__class__.__name__})") from None
    return params_from_dict(data, source=str(path))
