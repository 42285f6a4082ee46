"""``LoopOptions``: how to close the loop (the controller and its settings, the
estimator, the loop's wiring), and the ``control:`` section that reproduces it."""

from __future__ import annotations

import dataclasses

from twabr_drake.controllers.registry import get_controller
from twabr_drake.controllers.deadband_compensation import MAX_COMPENSATION
from twabr_drake.controllers.settings import (ControlSettings, choice, control_of, convert_settings, number, poles,
                                              setting, settings_from_control, settings_with)
from twabr_drake.errors import InputError
from twabr_drake.estimation.observer import DEFAULT_OBSERVER_POLES, ESTIMATORS
from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.model.settings import DEFAULT_TILT_LIMIT


@dataclasses.dataclass(frozen=True)
class EstimatorSettings:
    """The estimator's settings (any observed loop).

    observer_poles : 6 continuous observer poles, 1/s.
    estimator : "luenberger" (L by pole placement) or "kalman" (steady state).
    """

    observer_poles: tuple = setting(DEFAULT_OBSERVER_POLES, help="continuous observer poles", unit="1/s",
                                    key="observer_poles", flag="--observer-poles", metavar="P1,..,P6",
                                    default_help="the BalanceBug's " + ",".join(f"{p:g}" for p in
                                                                               DEFAULT_OBSERVER_POLES)
                                    + " times p/9.816 with p (1/s) the robot's unstable pitch eigenvalue",
                                    parse=poles(6))
    estimator: str = setting("luenberger", help="observer gain: luenberger (pole placement) or kalman "
                             "(steady state)", flag="--estimator", choices=ESTIMATORS, parse=choice(ESTIMATORS))


@dataclasses.dataclass(frozen=True)
class CompensationSettings:
    """The actuator compensation's settings (any loop).

    deadband_compensation : N m, the deadband the block after the controller undoes
        (:mod:`twabr_drake.controllers.deadband_compensation`); 0: off.
    """

    deadband_compensation: float = setting(0.0, help="deadband compensation after the controller: the "
                                           "actuator's deadband to add back, u + d sign(u) (0: off)", unit="N m",
                                           key="deadband_compensation", flag="--deadband-compensation",
                                           metavar="NM", parse=number(0.0, MAX_COMPENSATION))


# The settings of every loop, whatever the controller: their keys and flags are the loop's.
LOOP_SETTINGS = (EstimatorSettings, CompensationSettings)


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """How to close the loop.

    controller : a name of the controller registry
        (``twabr_drake.controllers.registry.controller_names()``).
    settings : the controller's settings (its ``ControllerSpec.settings`` type;
        None: its defaults; another controller's settings: the fields they share).
    observer_poles : continuous observer poles, 1/s. estimator : "luenberger" or "kalman".
    use_observer : act on the observer's estimate with a full-state controller.
    noise : sensor quantization and noise, or None for perfect sensors.
    delay : one sample of actuation delay between controller and motors.
    seed : seed of the sensor noise.
    rotor : rotor convention of the plant and of the design model.
    actuator : the robot's ``ActuatorConfig`` (``RobotConfig.actuator``; None: the ideal
        torque source). The design model's input is its command (``linear_model``), the
        loop puts its system between the controller's ``torque`` output (then in the
        actuator's unit) and the plant, and the command is limited at its ``command_limit``.
    deadband_compensation : N m, the deadband the block after the controller adds back (0: off).
    nonideal : the plant's actuator nonidealities
        (:class:`~twabr_drake.model.actuators.nonideal.Nonidealities`; None: an ideal actuator).

    Shorthands (keywords, not fields): ``poles``, ``Q_i``, ``feedforward`` set
    the field of that name of the controller's settings, and ``mpc`` a dict of
    its fields (``{"Q": ..., "horizon": 30}``; fields it does not have are ignored).
    """

    controller: str = "pole"
    settings: object = None
    observer_poles: tuple = DEFAULT_OBSERVER_POLES
    estimator: str = "luenberger"
    use_observer: bool = False
    noise: SensorNoise | None = None
    delay: bool = False
    seed: int = 0
    rotor: str = "lab"
    actuator: object = None
    deadband_compensation: float = 0.0
    nonideal: Nonidealities | None = None
    poles: dataclasses.InitVar[tuple | None] = None
    mpc: dataclasses.InitVar[dict | None] = None
    Q_i: dataclasses.InitVar[object] = None
    feedforward: dataclasses.InitVar[str | None] = None

    def __post_init__(self, poles, mpc, Q_i, feedforward):
        spec = get_controller(self.controller)
        if self.estimator not in ESTIMATORS:
            raise InputError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        settings = convert_settings(self.settings, spec.settings)
        names = {f.name for f in dataclasses.fields(spec.settings)}
        shorthands = {k: v for k, v in (mpc or {}).items() if k in names}
        shorthands.update({k: v for k, v in (("poles", poles), ("Q_i", Q_i), ("feedforward", feedforward))
                           if v is not None and k in names})
        if shorthands:
            settings = dataclasses.replace(settings, **shorthands)
        object.__setattr__(self, "settings", settings)

    @property
    def spec(self):
        return get_controller(self.controller)

    @property
    def observed(self) -> bool:
        return self.spec.observed or self.use_observer

    @property
    def python_loop_only(self) -> bool:
        """Whether the loop has a block only the Python (Drake) loop runs: an actuator's command
        (a DC motor, a stepper), the actuator's nonidealities or a deadband compensation; the
        all-C++ and batch loops take the torque into the ideal plant."""
        return self.actuator is not None or bool(self.deadband_compensation) or \
            (self.nonideal is not None and self.nonideal.any)

    def command_limit(self, params) -> float:
        """The limit of the controller's command per wheel: ``params.torque_limit`` (N m), or the
        actuator's (``V_max``, V; ``max_acceleration``, rad/s^2)."""
        return params.torque_limit if self.actuator is None else self.actuator.command_limit(params)


def loop_options(control: ControlSettings, controller: str, robot_params=None, tilt_limit=None,
                 **wiring) -> LoopOptions:
    """LoopOptions of ``controller`` with the design choices of ``control`` (a
    ControlSettings: a robot file's, a gains file's, flags') and the loop's wiring
    (noise, delay, seed, rotor, estimator, use_observer; ``settings``: a dict of
    the controller's fields over what ``control`` sets). ``robot_params`` (and the
    file's ``tilt_limit``, rad): what ``control`` leaves out is scaled to this robot
    (:mod:`twabr_drake.controllers.robot_defaults`) instead of the fixed defaults."""
    spec = get_controller(controller)
    overrides = wiring.pop("settings", None) or {}
    base = estimator_base = None
    if robot_params is not None:
        from twabr_drake.controllers import robot_defaults  # start-up: linearizes (Drake) only for a loop's options

        limit = DEFAULT_TILT_LIMIT if tilt_limit is None else tilt_limit
        base = spec.settings(**robot_defaults.robot_defaults(spec.settings, robot_params, limit))
        estimator_base = EstimatorSettings(observer_poles=robot_defaults.default_observer_poles(robot_params))
    settings = settings_from_control(spec.settings, control, base)
    if overrides:
        settings = dataclasses.replace(settings, **overrides)
    estimator = settings_from_control(EstimatorSettings, control, estimator_base)
    wiring.setdefault("observer_poles", estimator.observer_poles)
    wiring.setdefault("deadband_compensation",
                      settings_from_control(CompensationSettings, control).deadband_compensation)
    return LoopOptions(controller=controller, settings=settings, **wiring)


def control_section(options: LoopOptions, designed_for: dict | None = None) -> dict:
    """The ``control:`` section (YAML form) that reproduces the design of
    ``options``: its controller's settings, and the observer poles of an observed
    loop; ``designed_for``: {robot, fingerprint, sample_time, rotor} (a gains file's)."""
    values = control_of(options.settings)
    if options.observed:
        values["observer_poles"] = tuple(options.observer_poles)
    return ControlSettings(values, options.controller, designed_for).to_dict()


def settings_of(options: LoopOptions, **changes):
    """The controller's settings of ``options`` with ``changes`` (field name -> value)."""
    return settings_with(type(options.settings), {**{f.name: getattr(options.settings, f.name)
                                                    for f in dataclasses.fields(options.settings)}, **changes},
                         f"{options.controller} settings")
