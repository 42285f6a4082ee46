"""The ``actuator:`` section of a robot file: what drives the wheels, and in which unit the
controller's command is.

Three types:

* ``torque`` (default; the section may be left out): the ideal torque source the lab's model
  assumes. The command is the wheel torque, N m, limited at the robot's ``torque_limit``.
* ``dc_motor``: a DC motor per wheel, driven by a voltage (PWM over the battery). The command
  is the motor voltage, V, saturated at the battery voltage ``V_max``. With the current
  i = (V - n K_b omega_rel) / R_m (``L_m = 0``; else L_m di/dt = V - R_m i - n K_b omega_rel)
  the torque at the wheel is T = clip(n K_t i, +-torque_limit) - friction * omega_rel,
  omega_rel the wheel's speed relative to the body (rad/s) and n the gear ratio.
* ``stepper``: a stepper motor per wheel behind a step/direction driver (A4988). The command
  is the wheel's angular acceleration relative to the body, rad/s^2, limited at
  ``max_acceleration``; the driver integrates it to a step rate at the microstep resolution
  2 pi / (steps_per_rev microsteps) rad, and the rotor follows the commanded step position
  while the torque it needs stays below the pull-out curve; past it, steps are lost.

What each limit means, by type (per wheel; every one is enforced wherever the robot runs:
``twabr simulate``, the contact plant, ``twabr robot-emulator``, the designs' simulations):

============  ==============================  ==================================================
type          the command's limit             the robot's ``torque_limit`` (N m)
============  ==============================  ==================================================
torque        ``torque_limit`` (N m)          the command's limit: the torque saturates there
dc_motor      ``V_max`` (V), the battery      the driver's current limit at the wheel: the
                                              electrical torque n K_t i is clipped at it,
                                              |i| <= torque_limit / (n K_t) (the friction
                                              outside the clip). A limit at the stall torque
                                              n K_t V_max / R_m only acts while the back-EMF
                                              adds to the voltage (braking, reversing)
stepper       ``max_acceleration`` (rad/s^2)  not enforced: the pull-out curve is the
                                              stepper's torque limit (past it steps are
                                              lost) and the step generator's rate stays
                                              within ``max_step_rate`` (microsteps/s); give
                                              the curve's low-speed torque (it bounds the
                                              N m figures: a deadband compensation)
============  ==============================  ==================================================

``pullout_torque`` is the stepper's pull-out torque-speed curve: a list of
``[speed rad/s, torque N m]`` points, speeds strictly increasing from 0, torques >= 0,
interpolated linearly and held beyond the last point (end it with a 0 N m point to model
the speed at which the motor can no longer move).

Nonidealities, any type (default 0; see :mod:`twabr_drake.model.actuators.nonideal`):
``coulomb_friction`` (N m), ``deadband`` (N m), ``backlash`` (rad). Wiring of a real robot
(the driver applies them): ``invert_motor`` (a list of ``r``/``l``: the motors whose sign is
reversed), ``swap_motors`` (the right and left motor outputs exchanged).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twabr_drake.errors import InputError, did_you_mean, short_repr
from twabr_drake.model.settings import check_range

SECTION = "actuator"
ACTUATOR_TYPES = ("torque", "dc_motor", "stepper")
TORQUE, DC_MOTOR, STEPPER = ACTUATOR_TYPES
# The unit and the meaning of the controller's command (the ``torque`` port) for each type.
COMMAND_UNITS = {TORQUE: "N m", DC_MOTOR: "V", STEPPER: "rad/s^2"}
COMMAND_MEANINGS = {TORQUE: "wheel torque", DC_MOTOR: "motor voltage",
                    STEPPER: "wheel angular acceleration relative to the body"}
# The names of the command's two entries (right, left), as tables and plots label them.
COMMAND_NAMES = {TORQUE: ("T_r", "T_l"), DC_MOTOR: ("V_r", "V_l"), STEPPER: ("phi_ddot_r", "phi_ddot_l")}
WHEELS = ("r", "l")

# Keys each type may set (the nonidealities and the wiring keys: any type).
DC_MOTOR_KEYS = ("R_m", "K_t", "K_b", "V_max", "gear_ratio", "friction", "L_m")
STEPPER_KEYS = ("steps_per_rev", "microsteps", "pullout_torque", "max_acceleration", "max_step_rate",
                "servo_damping")
COMMON_KEYS = ("type", "coulomb_friction", "deadband", "backlash", "invert_motor", "swap_motors")
TYPE_KEYS = {TORQUE: (), DC_MOTOR: DC_MOTOR_KEYS, STEPPER: STEPPER_KEYS}
# The keys a design depends on (its model's input matrix, the command's limit): a robot's fingerprint has them.
DESIGN_KEYS = ("type", "R_m", "K_t", "K_b", "V_max", "gear_ratio", "friction", "max_acceleration")
REQUIRED_KEYS = {TORQUE: (), DC_MOTOR: ("R_m", "K_t", "K_b", "V_max"),
                 STEPPER: ("pullout_torque", "max_acceleration")}

DEFAULT_STEPS_PER_REV = 200  # a 1.8 degree hybrid stepper (NEMA 17)
DEFAULT_MICROSTEPS = 16  # A4988 with MS1 = MS2 = MS3 high
DEFAULT_MAX_STEP_RATE = 20000.0  # microsteps/s the step generator can issue (ESP32 timer, A4988 takes 500 kHz)
DEFAULT_SERVO_DAMPING = 0.02  # N m s/rad, the driver's current loop damping the rotor's following error
MAX_PULLOUT_POINTS = 64
TEETH_PER_FULL_STEPS = 4  # a hybrid stepper's electrical cycle is 4 full steps (rotor teeth = steps_per_rev / 4)


@dataclasses.dataclass(frozen=True)
class ActuatorConfig:
    """The ``actuator:`` section, validated (SI units). Fields that do not apply to the
    type are ``None``. Build it with :func:`actuator_from_dict` (a robot file's section)
    or directly (``ActuatorConfig(type="dc_motor", R_m=6.69, ...)``)."""

    type: str = TORQUE
    # dc_motor
    R_m: float | None = None  # ohm, armature resistance
    K_t: float | None = None  # N m/A, torque constant (at the motor)
    K_b: float | None = None  # V s/rad, back-EMF constant (at the motor)
    V_max: float | None = None  # V, battery: the voltage command is saturated at +-V_max
    gear_ratio: float | None = None  # motor turns per wheel turn (the robot's gamma)
    friction: float | None = None  # N m s/rad, viscous body-motor friction at the wheel (Yamamoto's fm)
    L_m: float | None = None  # H, armature inductance (electrical time constant L_m / R_m)
    # stepper
    steps_per_rev: int | None = None  # full steps per motor turn
    microsteps: int | None = None  # microsteps per full step (driver setting)
    pullout_torque: tuple | None = None  # ((speed rad/s, torque N m), ...), see the module docstring
    max_acceleration: float | None = None  # rad/s^2, limit of the acceleration command
    max_step_rate: float | None = None  # microsteps/s, the fastest step rate the driver is given
    servo_damping: float | None = None  # N m s/rad, damping of the rotor's following error
    # nonidealities, any type (N m, N m, rad)
    coulomb_friction: float = 0.0
    deadband: float = 0.0
    backlash: float = 0.0
    # wiring of a real robot (the driver applies it)
    invert_motor: tuple = ()
    swap_motors: bool = False

    def __post_init__(self):
        _validate(self)

    @property
    def command_unit(self) -> str:
        """The unit of the controller's command (the ``torque`` port): N m, V or rad/s^2."""
        return COMMAND_UNITS[self.type]

    @property
    def command_meaning(self) -> str:
        return COMMAND_MEANINGS[self.type]

    @property
    def command_names(self) -> tuple:
        """The command's entries (right, left): ``T_r, T_l`` (N m), ``V_r, V_l`` (V) or
        ``phi_ddot_r, phi_ddot_l`` (rad/s^2)."""
        return COMMAND_NAMES[self.type]

    @property
    def is_ideal_torque(self) -> bool:
        return self.type == TORQUE

    def command_limit(self, params) -> float:
        """Limit of the command per wheel in :attr:`command_unit`: the robot's
        ``torque_limit`` (N m), ``V_max`` (V) or ``max_acceleration`` (rad/s^2). ``params`` is read for
        type torque only (None will do for the others)."""
        if self.type == DC_MOTOR:
            return self.V_max
        if self.type == STEPPER:
            return self.max_acceleration
        return params.torque_limit

    @property
    def microstep_angle(self) -> float:
        """rad per microstep (stepper)."""
        return 2 * math.pi / (self.steps_per_rev * self.microsteps)

    @property
    def rotor_teeth(self) -> int:
        """Electrical cycles per turn of a hybrid stepper (steps_per_rev / 4; 50 for 200 steps)."""
        return self.steps_per_rev // TEETH_PER_FULL_STEPS

    def pullout(self, speed):
        """Pull-out torque (N m) at |speed| (rad/s), interpolated on the curve (floats or arrays)."""
        curve = np.asarray(self.pullout_torque, dtype=float)
        return np.interp(np.abs(speed), curve[:, 0], curve[:, 1])

    def stall_torque(self) -> float:
        """DC motor: the wheel torque at V_max and rest, n K_t V_max / R_m (N m)."""
        return self.gear_ratio * self.K_t * self.V_max / self.R_m

    def back_emf_damping(self) -> float:
        """DC motor: the viscous damping at the wheel with the voltage held, n^2 K_t K_b / R_m + friction
        (N m s/rad): Yamamoto's beta without the wheel-floor friction."""
        return self.gear_ratio**2 * self.K_t * self.K_b / self.R_m + self.friction


def _validate(a: ActuatorConfig) -> None:
    if a.type not in ACTUATOR_TYPES:
        raise InputError(f"{SECTION}.type must be one of {list(ACTUATOR_TYPES)}, got {short_repr(a.type)}")
    for name in DC_MOTOR_KEYS + STEPPER_KEYS:
        if getattr(a, name) is not None and name not in TYPE_KEYS[a.type]:
            owner = DC_MOTOR if name in DC_MOTOR_KEYS else STEPPER
            raise InputError(f"{SECTION}.{name} is a key of type {owner}, not of type {a.type}; allowed keys for "
                             f"{a.type} are {list(COMMON_KEYS + TYPE_KEYS[a.type])}")
    missing = [k for k in REQUIRED_KEYS[a.type] if getattr(a, k) is None]
    if missing:
        raise InputError(f"{SECTION}: type {a.type} needs the key(s) {missing}")
    check = lambda name, lo, hi, **kw: check_range(SECTION, name, getattr(a, name), lo, hi, **kw)  # noqa: E731
    if a.type == DC_MOTOR:
        defaults = {"gear_ratio": 1.0, "friction": 0.0, "L_m": 0.0}
        for name, value in defaults.items():
            if getattr(a, name) is None:
                object.__setattr__(a, name, value)
        # Physical ranges (issue 31: K_t = 1e-300 passed "> 0" and the design died in slycot). K_t and K_b
        # (equal in SI units for an ideal motor): 1e-4 is ten times below a 6 mm coreless pager motor's
        # ~1e-3 N m/A, 100 far above an industrial servo's few N m/A. R_m: 1 mohm (a large motor's winding)
        # to 1 kohm (ten times a micro motor's ~100 ohm). V_max: 0.1 V (below any one cell) to 1 kV.
        # L_m: 0 (neglected) to 10 H (an electrical time constant far beyond any motor's).
        check("R_m", 1e-3, 1e3, unit="ohm")
        check("K_t", 1e-4, 100, unit="N m/A")
        check("K_b", 1e-4, 100, unit="V s/rad")
        check("V_max", 0.1, 1e3, unit="V")
        check("gear_ratio", 0.01, 1000)
        check("friction", 0, 100, unit="N m s/rad")
        check("L_m", 0, 10, unit="H")
        for name in ("R_m", "K_t", "K_b", "V_max", "gear_ratio", "friction", "L_m"):
            object.__setattr__(a, name, float(getattr(a, name)))
    if a.type == STEPPER:
        defaults = {"steps_per_rev": DEFAULT_STEPS_PER_REV, "microsteps": DEFAULT_MICROSTEPS,
                    "max_step_rate": DEFAULT_MAX_STEP_RATE, "servo_damping": DEFAULT_SERVO_DAMPING}
        for name, value in defaults.items():
            if getattr(a, name) is None:
                object.__setattr__(a, name, value)
        check("steps_per_rev", TEETH_PER_FULL_STEPS, 10**5, integer=True)
        if a.steps_per_rev % TEETH_PER_FULL_STEPS:
            raise InputError(f"{SECTION}.steps_per_rev must be a multiple of {TEETH_PER_FULL_STEPS} (a hybrid "
                             f"stepper's electrical cycle is 4 full steps), got {a.steps_per_rev}")
        check("microsteps", 1, 256, integer=True)
        # Physical ranges: a wheel acceleration limit below 0.1 rad/s^2 (3 mm/s^2 at a 3 cm tyre) cannot
        # balance anything; 1e5 rad/s^2 is far beyond a stepper's rotor. A step rate below 1 microstep/s
        # is no motion; 1e7/s is beyond any step/direction driver (A4988: 500 kHz).
        check("max_acceleration", 0.1, 1e5, unit="rad/s^2")
        check("max_step_rate", 1, 1e7, unit="microsteps/s")
        check("servo_damping", 0, 100)
        for name in ("max_acceleration", "max_step_rate", "servo_damping"):
            object.__setattr__(a, name, float(getattr(a, name)))
        object.__setattr__(a, "pullout_torque", _pullout_curve(a.pullout_torque))
    check("coulomb_friction", 0, 100)
    check("deadband", 0, 100)
    check("backlash", 0, 0.5)
    for name in ("coulomb_friction", "deadband", "backlash"):
        object.__setattr__(a, name, float(getattr(a, name)))
    motors = a.invert_motor
    if isinstance(motors, str) or not isinstance(motors, (list, tuple)) or \
            any(m not in WHEELS for m in motors) or len(set(motors)) != len(motors):
        raise InputError(f"{SECTION}.invert_motor must be a list of distinct wheels out of {list(WHEELS)} "
                         f"(e.g. [r]), got {short_repr(motors)}")
    object.__setattr__(a, "invert_motor", tuple(motors))
    if not isinstance(a.swap_motors, bool):
        raise InputError(f"{SECTION}.swap_motors must be true or false, got {short_repr(a.swap_motors)}")


def _pullout_curve(points) -> tuple:
    """The pull-out curve as a tuple of (speed, torque) float pairs, checked."""
    where = f"{SECTION}.pullout_torque"
    form = "a list of [speed rad/s, torque N m] points, speeds strictly increasing from 0, torques >= 0"
    if isinstance(points, (str, bytes)) or not isinstance(points, (list, tuple)) or not points:
        raise InputError(f"{where} must be {form}, got {short_repr(points)}")
    if len(points) > MAX_PULLOUT_POINTS:
        raise InputError(f"{where}: at most {MAX_PULLOUT_POINTS} points, got {len(points)}")
    curve = []
    for i, point in enumerate(points):
        if not isinstance(point, (list, tuple)) or len(point) != 2 or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in point):
            raise InputError(f"{where}[{i}] must be a pair [speed rad/s, torque N m] of finite numbers, "
                             f"got {short_repr(point)}")
        speed, torque = (float(v) for v in point)
        if torque < 0 or torque > 1000:
            raise InputError(f"{where}[{i}]: torque must be in [0, 1000] N m, got {torque:g}")
        if (i == 0 and speed != 0) or (i > 0 and not speed > curve[-1][0]) or speed > 1e5:
            raise InputError(f"{where}[{i}]: speed {speed:g} rad/s: {form} (the first point at 0 rad/s)")
        curve.append((speed, torque))
    if curve[0][1] <= 0:
        raise InputError(f"{where}[0]: the torque at rest must be > 0 N m, got {curve[0][1]:g}")
    return tuple(curve)


def actuator_from_dict(data, params=None, source: str | None = None) -> ActuatorConfig:
    """The ``actuator:`` section (a mapping, or None: the ideal torque source), validated.

    ``params`` (the robot's RobotParams): a DC motor's ``gear_ratio`` defaults to the
    robot's ``gamma`` and must equal it when given (it is the same gear)."""
    if data is None:
        return ActuatorConfig()
    if not isinstance(data, dict):
        raise InputError(f"{SECTION}: expected a mapping of keys, got {short_repr(data)}")
    kind = data.get("type", TORQUE)
    if kind not in ACTUATOR_TYPES:
        raise InputError(f"{SECTION}.type must be one of {list(ACTUATOR_TYPES)}, got {short_repr(kind)}"
                         f"{did_you_mean([kind], ACTUATOR_TYPES)}")
    allowed = COMMON_KEYS + TYPE_KEYS[kind]
    all_keys = COMMON_KEYS + DC_MOTOR_KEYS + STEPPER_KEYS
    unknown = [k for k in data if k not in all_keys]
    if unknown:
        raise InputError(f"{SECTION}: unknown key(s) {short_repr(unknown, 120)}{did_you_mean(unknown, all_keys)}; "
                         f"allowed keys for type {kind} are "
                         f"{list(allowed)}")
    values = dict(data)
    if kind == DC_MOTOR and params is not None:
        given = values.get("gear_ratio")
        if given is None:
            values["gear_ratio"] = params.gamma
        elif not isinstance(given, bool) and isinstance(given, (int, float)) and \
                not math.isclose(float(given), params.gamma, rel_tol=1e-9):
            raise InputError(f"{SECTION}.gear_ratio = {given:g} but gamma = {params.gamma:g}: they are the same "
                             "gear (motor turns per wheel turn); give it once (gamma) or make them equal")
    if "invert_motor" in values and isinstance(values["invert_motor"], list):
        values["invert_motor"] = tuple(values["invert_motor"])
    if "pullout_torque" in values and isinstance(values["pullout_torque"], list):
        values["pullout_torque"] = tuple(tuple(p) if isinstance(p, list) else p for p in values["pullout_torque"])
    actuator = ActuatorConfig(**values)
    if params is not None and actuator.deadband >= params.torque_limit:  # the wheels could never get a torque
        raise InputError(f"{SECTION}.deadband must be below torque_limit = {params.torque_limit:g} N m, "
                         f"got {actuator.deadband:g}")
    return actuator


def to_dict(actuator: ActuatorConfig) -> dict:
    """The section as a robot file writes it (the keys that apply to its type)."""
    out = {"type": actuator.type}
    for name in TYPE_KEYS[actuator.type]:
        value = getattr(actuator, name)
        out[name] = [list(p) for p in value] if name == "pullout_torque" else value
    for name in ("coulomb_friction", "deadband", "backlash"):
        out[name] = getattr(actuator, name)
    out["invert_motor"] = list(actuator.invert_motor)
    out["swap_motors"] = actuator.swap_motors
    return out
