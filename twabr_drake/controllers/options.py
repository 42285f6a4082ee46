"""``LoopOptions``: how to close the loop (the controller, its design choices, the loop's wiring)."""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses

from twabr_drake.controllers.pole_placement import DEFAULT_OBSERVER_POLES, DEFAULT_POLES
from twabr_drake.model.sensors import SensorNoise

ESTIMATORS = ("luenberger", "kalman")
# LQI's reference feedforward: none (the reference enters through the integrator
# only: no torque kick at a step; the default), or N of the lab's eq. 26 (faster,
# but the step's torque comes at once: shape large steps).
FEEDFORWARDS = ("none", "lab")


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """How to close the loop.

    controller : a name of the controller registry
        (``twabr_drake.controllers.registry.controller_names()``): "pole" (full
        state), "observer" (pole placement on the Luenberger/Kalman estimate),
        "lqr" (full state), "lqi" (LQR with integral action on [x, alpha]), "mpc".
    poles, observer_poles : continuous poles, 1/s.
    estimator : "luenberger" (L by pole placement) or "kalman" (steady state).
    use_observer : act on the observer's estimate with a full-state controller.
    noise : sensor quantization and noise, or None for perfect sensors.
    delay : one sample of actuation delay between controller and motors.
    seed : seed of the sensor noise.
    rotor : rotor convention of the plant and of the design model.
    mpc : MpcSettings fields as a dict (its Q and R are also the LQR's and LQI's weights).
    Q_i : LQI weights of the integrals of the x and alpha errors, 1/(m s)^2, 1/(rad s)^2
        (None: ``twabr_drake.controllers.lqi.DEFAULT_Q_I``).
    feedforward : LQI's reference feedforward N, one of ``FEEDFORWARDS``.
    """

    controller: str = "pole"
    poles: tuple = DEFAULT_POLES
    observer_poles: tuple = DEFAULT_OBSERVER_POLES
    estimator: str = "luenberger"
    use_observer: bool = False
    noise: SensorNoise | None = None
    delay: bool = False
    seed: int = 0
    rotor: str = "lab"
    mpc: dict = dataclasses.field(default_factory=dict)
    Q_i: tuple | None = None
    feedforward: str = "none"

    def __post_init__(self):
        from twabr_drake.controllers.registry import get_controller

        get_controller(self.controller)
        if self.estimator not in ESTIMATORS:
            raise InputError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.feedforward not in FEEDFORWARDS:
            raise InputError(f"feedforward must be one of {FEEDFORWARDS}, got {self.feedforward!r}")

    @property
    def observed(self) -> bool:
        from twabr_drake.controllers.registry import get_controller

        return get_controller(self.controller).observed or self.use_observer


def control_section(options: LoopOptions, designed_for: dict | None = None) -> dict:
    """The ``control:`` section (``ControlSettings``' YAML form) that reproduces the
    design of ``options``: its poles (pole placement, or an observed loop), its
    weights and MPC settings, LQI's integral weights and feedforward;
    ``designed_for``: {robot, fingerprint, sample_time, rotor} (a gains file's)."""
    import numpy as np

    from twabr_drake.controllers.registry import get_controller
    from twabr_drake.model.settings import MPC_KEYS, ControlSettings

    spec = get_controller(options.controller)
    data = {"controller": options.controller}
    if designed_for is not None:
        data["designed_for"] = designed_for
    if spec.tuning == "poles" or options.observed:
        data["poles"] = list(options.poles)
        data["observer_poles"] = list(options.observer_poles)
    if spec.tuning == "weights":
        for key in ("Q", "R"):
            if key in options.mpc:
                data[key] = np.diag(options.mpc[key]).tolist()
        if spec.feedforward_choice:  # LQI: its integral weights and feedforward too
            if options.Q_i is not None:
                data["Q_i"] = np.diag(np.atleast_2d(options.Q_i)).tolist() if np.ndim(options.Q_i) == 2 \
                    else list(options.Q_i)
            data["feedforward"] = options.feedforward
        mpc = {k: options.mpc[k] for k in MPC_KEYS if k in options.mpc}
        if mpc:
            data["mpc"] = mpc
    return ControlSettings.from_dict(data).to_dict()
