"""Robot parameters in the lab's symbols, loaded from YAML and validated.

Every parameter file carries exactly the keys of :data:`PARAM_SPECS`; a missing
or unknown key, a non-number, a value outside its physical range or an
impossible combination (:func:`check_combination`) is a one-line ``ValueError``
that names the file and the key. Files are read by
:func:`twabr_drake.model.yaml_input.read_yaml` (size-limited, regular files
only, bounded aliases).
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path

import numpy as np

from twabr_drake.errors import InputError, did_you_mean
from twabr_drake.model.conventions import DYNAMIC_PARAMS
from twabr_drake.model.dynamics import numeric_dynamics
from twabr_drake.model.yaml_input import read_yaml, short_path, short_repr

# Physical range of every key: (lowest, highest, unit, meaning), SI units, both
# ends allowed. Wide enough for any real table-top to human-sized robot.
PARAM_SPECS = {
    "M": (1e-3, 500.0, "kg", "body mass"),
    "m": (1e-3, 100.0, "kg", "mass of one wheel"),
    "r": (5e-3, 1.0, "m", "wheel radius"),
    "b": (5e-3, 1.0, "m", "half the wheel track"),
    "l": (1e-3, 2.0, "m", "axle to body centre of mass"),
    "g": (1.0, 30.0, "m/s^2", "gravity"),
    "Jxx": (0.0, 500.0, "kg m^2", "body roll inertia about its centre of mass"),
    "Jyy": (0.0, 500.0, "kg m^2", "body pitch inertia about its centre of mass"),
    "Jzz": (0.0, 500.0, "kg m^2", "body yaw inertia about its centre of mass"),
    "Jwa": (0.0, 100.0, "kg m^2", "wheel axial inertia"),
    "Jwd": (0.0, 100.0, "kg m^2", "wheel diametral inertia"),
    "Jra": (0.0, 1.0, "kg m^2", "rotor axial inertia"),
    "Jrd": (0.0, 1.0, "kg m^2", "rotor diametral inertia"),
    "gamma": (0.01, 1000.0, "", "gear ratio, rotor turns per wheel turn"),
    "c_r": (0.0, 100.0, "N m s/rad", "right motor viscous friction"),
    "c_l": (0.0, 100.0, "N m s/rad", "left motor viscous friction"),
    "torque_limit": (1e-4, 1000.0, "N m", "torque limit per wheel"),
    "sample_time": (1e-5, 0.5, "s", "control period"),
}
# The keys and their ranges as text, e.g. "[0.001, 500] kg".
PARAM_RANGES = {key: f"[{lo:g}, {hi:g}] {unit}".rstrip() for key, (lo, hi, unit, _) in PARAM_SPECS.items()}
# The fastest unstable open-loop pole p (1/s, upright) limits the sample time:
# sample_time * p <= this, i.e. the tilt grows at most e^0.5 = 1.65 times per sample.
MAX_UNSTABLE_POLE_SAMPLE_PRODUCT = 0.5

DEFAULT_ROBOT = "balancebug"
# (the _stepper and _motor files: the same robots with their actuators, model/actuators/config.py)
PACKAGED_ROBOTS = ("balancebug", "nxtway_gs", "balancebug_stepper", "nxtway_gs_motor")


@dataclasses.dataclass(frozen=True)
class RobotParams:
    """Physical parameters of a TWABR (SI units, lab symbols).

    Every value is checked against its range in :data:`PARAM_SPECS` and the
    combination by :func:`check_combination`; a bad value is a one-line
    ``ValueError`` naming the key. Integers are stored as floats.
    """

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
        for key in PARAM_SPECS:
            object.__setattr__(self, key, check_value(key, getattr(self, key)))
        check_combination(self)

    def replace(self, **changes) -> "RobotParams":
        """A copy with some values changed (validated again)."""
        return dataclasses.replace(self, **changes)


def check_value(key: str, value) -> float:
    """``value`` as a float if it is a number in the range of ``key``, else a ``ValueError``."""
    lo, hi, unit, meaning = PARAM_SPECS[key]
    allowed = f"a number in {PARAM_RANGES[key]} ({meaning})"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"parameter '{key}' must be {allowed}, got {short_repr(value)}")
    if isinstance(value, float) and not math.isfinite(value):
        raise InputError(f"parameter '{key}' must be a finite number in {PARAM_RANGES[key]}, got {value!r}")
    if not lo <= value <= hi:  # exact for integers of any size
        raise InputError(f"parameter '{key}' must be in {PARAM_RANGES[key]} ({meaning}), got {short_repr(value)}")
    return float(value)


def _fmt(values) -> str:
    return ", ".join(f"{v:.6g}" for v in values)


def check_combination(p: "RobotParams") -> None:
    """Check the values together; a ``ValueError`` names the keys.

    - The body's principal inertias satisfy the triangle inequalities
      (Jxx <= Jyy + Jzz and cyclic): the body's pseudo-inertia matrix is then
      positive semidefinite, as for any real mass distribution.
    - Jwa <= m r^2: no part of the wheel is further than r from the axle.
    With these and the ranges (masses and lengths > 0, inertias >= 0) the
    reduced mass matrix M_hat(theta) of lab eq. 19 is positive definite for
    every tilt (``tests/test_input_validation.py`` checks it on the derivation).
    - sample_time * p <= MAX_UNSTABLE_POLE_SAMPLE_PRODUCT for the fastest
      unstable open-loop pole p of the upright robot.
    """
    J = {"Jxx": p.Jxx, "Jyy": p.Jyy, "Jzz": p.Jzz}
    for key, others in (("Jxx", ("Jyy", "Jzz")), ("Jyy", ("Jxx", "Jzz")), ("Jzz", ("Jxx", "Jyy"))):
        if J[key] > (J[others[0]] + J[others[1]]) * (1 + 1e-9):
            raise InputError(f"parameter '{key}' = {J[key]:.6g} kg m^2 exceeds {others[0]} + {others[1]} = "
                             f"{J[others[0]] + J[others[1]]:.6g} kg m^2: a rigid body's principal inertias satisfy "
                             f"the triangle inequality (Jxx, Jyy, Jzz = {_fmt(J.values())})")
    if p.Jwa > p.m * p.r**2 * (1 + 1e-9):
        raise InputError(f"parameter 'Jwa' = {p.Jwa:.6g} kg m^2 exceeds m r^2 = {p.m * p.r**2:.6g} kg m^2, "
                         f"the inertia of all of the wheel's mass at its rim (m = {p.m:g} kg, r = {p.r:g} m)")
    pole = fastest_unstable_pole(p)
    if pole * p.sample_time > MAX_UNSTABLE_POLE_SAMPLE_PRODUCT:
        raise InputError(f"parameter 'sample_time' = {p.sample_time:g} s is too long for the fastest unstable "
                         f"open-loop pole {pole:.4g} 1/s: need sample_time <= "
                         f"{MAX_UNSTABLE_POLE_SAMPLE_PRODUCT:g} / {pole:.4g} = "
                         f"{MAX_UNSTABLE_POLE_SAMPLE_PRODUCT / pole:.3g} s")


def fastest_unstable_pole(p: "RobotParams") -> float:
    """Largest real part (1/s, >= 0) of the upright robot's open-loop poles.

    From the derivation's dynamics (lab rotor convention) by central
    differences about upright: quick, and free of Drake, so that validating a
    file costs no diagram. ``analysis.linearize`` is the exact linear model.
    """
    f = numeric_dynamics("lab", "math")
    values = [getattr(p, k) for k in DYNAMIC_PARAMS]
    # nu_dot(theta, v, alpha_dot, theta_dot) about rest; columns of the Jacobian.
    A = np.zeros((6, 6))
    for i in (0, 2, 4):  # x_dot = v, alpha_dot, theta_dot
        A[i, i + 1] = 1.0
    for col, index in ((4, 1), (1, 2), (3, 3), (5, 4)):  # theta, v, alpha_dot, theta_dot
        h = 1e-6
        args_plus, args_minus = [0.0] * 7, [0.0] * 7  # alpha, theta, v, alpha_dot, theta_dot, T_r, T_l
        args_plus[index], args_minus[index] = h, -h
        d = (np.array(f(*args_plus, *values)) - np.array(f(*args_minus, *values))) / (2 * h)
        A[[1, 3, 5], col] = d
    with np.errstate(all="ignore"):
        eig = np.linalg.eigvals(A)
    return max(0.0, float(np.max(eig.real)))


def check_physical(data, source: str = "parameters") -> dict:
    """Validate the physical keys of a robot file; returns them as floats.

    ``data`` must hold exactly the keys of :data:`PARAM_SPECS`. A loader of a
    file with more sections (``control:``, ``sensors:``, ``link:``) takes those
    out first and passes the rest here. Every error is one line starting with
    ``source`` and naming the key.
    """
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping of parameter keys, got {short_repr(data)}")
    missing = [k for k in PARAM_SPECS if k not in data]
    unknown = [k for k in data if k not in PARAM_SPECS]
    # a misspelt key is unknown and its key missing: the unknown one is named first, with its suggestion
    suggestion = did_you_mean(unknown, [*PARAM_SPECS, *SECTIONS])
    if unknown and (suggestion or not missing):
        also = f"; missing parameter key(s) {missing}" if missing else ""
        raise InputError(f"{source}: unknown parameter key(s) {short_repr(unknown, 120)}{suggestion}{also}; "
                         f"allowed keys are {list(PARAM_SPECS)}")
    if missing:
        raise InputError(f"{source}: missing parameter key(s) {missing}; required keys are {list(PARAM_SPECS)}")
    try:
        return {k: check_value(k, data[k]) for k in PARAM_SPECS}
    except ValueError as err:
        raise InputError(f"{source}: {err}") from None


# Optional sections of a robot file beside the physical keys (see model/robot_file.py).
SECTIONS = ("control", "sensors", "link", "nominal", "actuator")


def params_from_dict(data: dict, source: str = "parameters") -> RobotParams:
    """Validate a mapping of the lab's keys and build :class:`RobotParams`."""
    values = check_physical(data, source)
    try:
        return RobotParams(**values)
    except ValueError as err:
        raise InputError(f"{source}: {err}") from None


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
        raise InputError(f"no packaged robot named {name!r}")
    return path


def load_params(path: str | Path | None = None) -> RobotParams:
    """Load and validate a YAML parameter file (default: the BalanceBug).

    ``path`` may also be the name of a packaged robot: ``"balancebug"`` or
    ``"nxtway_gs"``.
    """
    if path is None:
        path = packaged_params_path()
    elif str(path) in PACKAGED_ROBOTS:
        path = packaged_params_path(str(path))
    data = read_yaml(path, "parameter file")
    if isinstance(data, dict):  # the control:, sensors: and link: sections are model/robot_file.py's
        data = {k: v for k, v in data.items() if k not in SECTIONS}
    return params_from_dict(data, source=short_path(path))
