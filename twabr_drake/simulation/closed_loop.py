"""The closed loop: nonlinear plant, sensors, estimator, controller, actuator limits.

``build_closed_loop`` wires the diagram the lab draws in Simulink::

    reference -> controller -> [delay] -> saturation -> TwabrPlant
                     ^                        |             |
                     |                        v             v
                 [observer] <-------------- torque     [sensors]
                     ^                                      |
                     +---------------- measurement ---------+

The controllers and the observer are discrete systems with period Ts; their
discrete states are the zero-order holds. ``simulate_closed_loop`` runs it with
Drake's ``Simulator`` and returns the logs and the figures of
:func:`twabr_drake.simulation.metrics.step_metrics`.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import (ConstantVectorSource, DiscreteTimeDelay, RandomSource, Saturation,
                                        VectorLogSink)

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import equilibrium_state, linearize, output_matrix
from twabr_drake.controllers.lqr import DEFAULT_Q, DEFAULT_R, design_lqr
from twabr_drake.controllers.pole_placement import (DEFAULT_OBSERVER_POLES, DEFAULT_POLES, design_pole_placement,
                                                    reference_gain)
from twabr_drake.controllers.pole_placement_controller import PolePlacementController
from twabr_drake.controllers.reference_shaping import ReferenceShaper
from twabr_drake.estimation.observer import (LuenbergerObserver, design_observer, kalman_gain,
                                             sensor_noise_covariances)
from twabr_drake.model.params import RobotParams, load_params
from twabr_drake.model.plant import NUM_INPUTS, NUM_STATES, THETA, TwabrPlant, set_initial_state
from twabr_drake.model.sensors import SensorModel, SensorNoise
from twabr_drake.simulation.metrics import FELL_ANGLE, step_metrics

CONTROLLERS = ("pole", "observer", "lqr", "mpc")
ESTIMATORS = ("luenberger", "kalman")


@dataclasses.dataclass(frozen=True)
class LoopOptions:
    """How to close the loop.

    controller : "pole" (full state), "observer" (pole placement on the
        Luenberger/Kalman estimate), "lqr" (full state), "mpc".
    poles, observer_poles : continuous poles, 1/s.
    estimator : "luenberger" (L by pole placement) or "kalman" (steady state).
        With controller "mpc", an estimator is used only if ``use_observer``.
    noise : sensor quantization and noise, or None for perfect sensors.
    delay : one sample of actuation delay between controller and motors.
    seed : seed of the sensor noise.
    rotor : rotor convention of the plant and of the design model.
    mpc : MpcSettings fields as a dict (its Q and R are also the LQR's weights).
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

    def __post_init__(self):
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {self.controller!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"estimator must be one of {ESTIMATORS}, got {self.estimator!r}")

    @property
    def observed(self) -> bool:
        return self.controller == "observer" or self.use_observer


@dataclasses.dataclass
class Design:
    """The linear model and the gains of one closed loop."""

    A_d: np.ndarray
    B_d: np.ndarray
    Ts: float
    K: np.ndarray
    N: np.ndarray
    L: np.ndarray | None = None


def design(params: RobotParams, options: LoopOptions) -> Design:
    """Discretize the upright model and compute K, N (and L)."""
    A, B = linearize(params, "upright", options.rotor)
    Ts = params.sample_time
    A_d, B_d = discretize(A, B, Ts)
    if options.controller in ("lqr", "mpc"):
        # MPC's unconstrained solution is this LQR (same weights, Riccati terminal cost).
        Q, R = options.mpc.get("Q", DEFAULT_Q), options.mpc.get("R", DEFAULT_R)
        K, _ = design_lqr(A_d, B_d, Q, R)
        N = reference_gain(A_d, B_d, K)
    else:
        K, N = design_pole_placement(A_d, B_d, Ts, options.poles)
    L = None
    if options.observed:
        C_d = output_matrix()
        if options.estimator == "kalman":
            W, V = sensor_noise_covariances(params, options.noise or SensorNoise(), B_d)
            L = kalman_gain(A_d, C_d, W, V)
        else:
            L = design_observer(A_d, C_d, options.observer_poles, Ts)
    return Design(A_d, B_d, Ts, K, N, L)


@dataclasses.dataclass
class ClosedLoop:
    diagram: object
    plant: object  # TwabrPlant, or a HardwareDriver in its place
    controller: object
    observer: object | None
    logs: dict
    design: Design
    options: LoopOptions


def _make_controller(params, options, d):
    if options.controller == "mpc":
        from twabr_drake.controllers.mpc_controller import make_mpc_controller

        return make_mpc_controller(params, d, options.mpc)
    return PolePlacementController(d.K, d.N, d.Ts)


def build_closed_loop(params: RobotParams | None = None, options: LoopOptions = LoopOptions(),
                      reference=(0.0, 0.0), plant=None, log: bool = True, reference_rates=None,
                      visualize=None, gains: Design | None = None) -> ClosedLoop:
    """Assemble plant, sensors, estimator, controller, limits and (``log``) loggers.

    ``plant`` is any system with the plant's ports (input ``torque``, outputs
    ``state`` and ``measurement``): by default the nonlinear ``TwabrPlant``;
    a ``HardwareDriver`` runs the same diagram on the robot, ``TwabrMultibody``
    on a contact simulator. The diagram exports the signals it logs as output
    ports of the same names. ``reference_rates`` (m/s, rad/s): pass the reference
    through a ``ReferenceShaper`` with these rate limits (see ``plan_reference``).
    ``visualize(builder, pose_port, state_port)``, if given, adds a view (see
    :mod:`twabr_drake.simulation.animation`): the plant's ``pose`` (None if it
    has none) and the state the controller acts on.
    ``gains``: a design made elsewhere (e.g. on the nominal robot, for a
    robustness study); default: designed on ``params``.
    """
    params = params if params is not None else load_params()
    d = gains if gains is not None else design(params, options)
    builder = DiagramBuilder()
    plant = builder.AddNamedSystem("plant", plant if plant is not None else TwabrPlant(params, options.rotor))
    controller = builder.AddNamedSystem("controller", _make_controller(params, options, d))
    ref = builder.AddNamedSystem("reference", ConstantVectorSource(np.asarray(reference, dtype=float)))
    reference_port = ref.get_output_port()
    if reference_rates is not None:
        shaper = builder.AddNamedSystem("reference_shaper", ReferenceShaper(reference_rates, d.Ts))
        builder.Connect(reference_port, shaper.GetInputPort("target"))
        reference_port = shaper.GetOutputPort("reference")
    builder.Connect(reference_port, controller.GetInputPort("reference"))

    # Actuation: optional one-sample delay, then the motors' torque limit.
    command = controller.GetOutputPort("torque")
    if options.delay:
        delay = builder.AddNamedSystem("actuation_delay", DiscreteTimeDelay(d.Ts, 1, NUM_INPUTS))
        builder.Connect(command, delay.get_input_port())
        command = delay.get_output_port()
    limit = params.torque_limit
    saturation = builder.AddNamedSystem("torque_limit", Saturation([-limit] * NUM_INPUTS, [limit] * NUM_INPUTS))
    builder.Connect(command, saturation.get_input_port())
    builder.Connect(saturation.get_output_port(), plant.GetInputPort("torque"))

    # Sensing: perfect, or quantized encoders and a noisy IMU.
    state_port, measurement_port = plant.GetOutputPort("state"), plant.GetOutputPort("measurement")
    if options.noise is not None:
        sensors = builder.AddNamedSystem("sensors", SensorModel(params, options.noise))
        noise = builder.AddNamedSystem("sensor_noise", RandomSource(RandomDistribution.kGaussian, NUM_STATES, d.Ts))
        builder.Connect(plant.GetOutputPort("state"), sensors.GetInputPort("state"))
        builder.Connect(noise.get_output_port(), sensors.GetInputPort("noise"))
        state_port, measurement_port = sensors.GetOutputPort("state"), sensors.GetOutputPort("measurement")

    observer = None
    if options.observed:
        observer = builder.AddNamedSystem("observer", LuenbergerObserver(d.A_d, d.B_d, d.L, d.Ts))
        builder.Connect(measurement_port, observer.GetInputPort("measurement"))
        builder.Connect(saturation.get_output_port(), observer.GetInputPort("torque"))
        builder.Connect(observer.GetOutputPort("estimate"), controller.GetInputPort("state"))
    else:
        builder.Connect(state_port, controller.GetInputPort("state"))

    if visualize is not None:
        acted_on = observer.GetOutputPort("estimate") if observer is not None else state_port
        visualize(builder, plant.GetOutputPort("pose") if plant.HasOutputPort("pose") else None, acted_on)

    logs = {}

    def export(name, port):
        builder.ExportOutput(port, name)
        if log:
            sink = builder.AddNamedSystem(f"log_{name}", VectorLogSink(port.size(), publish_period=d.Ts))
            builder.Connect(port, sink.get_input_port())
            logs[name] = sink

    export("state", plant.GetOutputPort("state"))
    for name in ("pose", "status"):
        if plant.HasOutputPort(name):
            export(f"plant_{name}" if name == "status" else name, plant.GetOutputPort(name))
    export("torque", saturation.get_output_port())
    export("command", controller.GetOutputPort("torque"))
    export("measurement", measurement_port)
    if observer is not None:
        export("estimate", observer.GetOutputPort("estimate"))
    if controller.HasOutputPort("status"):
        export("status", controller.GetOutputPort("status"))
    diagram = builder.Build()
    diagram.set_name("twabr_closed_loop")
    return ClosedLoop(diagram, plant, controller, observer, logs, d, options)


@dataclasses.dataclass
class SimulationResult:
    t: np.ndarray
    # name -> (size, k) array sampled at t_k = k Ts, before the updates at t_k:
    # state and estimate are x(k) and xi(k); torque and command are the values
    # held over (t_(k-1), t_k].
    logs: dict
    reference: np.ndarray
    metrics: dict
    design: Design
    loop: ClosedLoop
    extra: dict = dataclasses.field(default_factory=dict)  # controller-specific figures (MPC timing)


def simulate_closed_loop(params: RobotParams | None = None, options: LoopOptions = LoopOptions(),
                         theta0: float = 0.0, reference=(0.0, 0.0), duration: float = 10.0,
                         initial_state=None, accuracy: float = 1e-5, reference_rates=None, plant=None,
                         visualize=None, realtime_rate: float = 0.0, gains: Design | None = None) -> SimulationResult:
    """Simulate the nonlinear closed loop from rest at tilt ``theta0`` (rad).

    ``plant`` and ``visualize`` as in :func:`build_closed_loop` (default plant:
    ``TwabrPlant``); ``realtime_rate`` > 0 paces the run to the wall clock.

    Stops early if the robot falls (|theta| > pi/2). ``accuracy`` is the
    integrator's target (relative) accuracy; the controllers' 100 Hz events
    bound the step to Ts anyway. ``reference_rates``: see :func:`build_closed_loop`.
    """
    params = params if params is not None else load_params()
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    if not np.isfinite(theta0) or abs(theta0) >= FELL_ANGLE:
        raise ValueError(f"theta0 must be within (-pi/2, pi/2) rad, got {theta0!r}")
    reference = np.asarray(reference, dtype=float)
    if reference.shape != (2,) or not np.all(np.isfinite(reference)):
        raise ValueError(f"reference must be two finite numbers [x_r, alpha_r], got {reference!r}")
    loop = build_closed_loop(params, options, reference, plant=plant, visualize=visualize,
                             reference_rates=reference_rates, gains=gains)
    simulator = Simulator(loop.diagram)
    simulator.set_target_realtime_rate(realtime_rate)
    context = simulator.get_mutable_context()
    loop.diagram.SetRandomContext(context, RandomGenerator(options.seed))
    x0 = equilibrium_state("upright") if initial_state is None else np.asarray(initial_state, dtype=float)
    if initial_state is None:
        x0[THETA] = theta0
    set_initial_state(loop.plant, context, x0)
    integrator = simulator.get_mutable_integrator()
    integrator.set_maximum_step_size(loop.design.Ts)
    integrator.set_target_accuracy(accuracy)
    plant_context = loop.plant.GetMyContextFromRoot(context)
    state_port = loop.plant.GetOutputPort("state")

    fell = []

    def stop_if_fallen(root_context):
        theta = state_port.Eval(plant_context)[THETA]
        if abs(theta) > FELL_ANGLE:
            fell.append(root_context.get_time())
            return EventStatus.ReachedTermination(loop.plant, "the robot fell")
        return EventStatus.DidNothing()

    simulator.set_monitor(stop_if_fallen)
    start = time.perf_counter()
    simulator.Initialize()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - start
    data = {name: sink.FindLog(context).data() for name, sink in loop.logs.items()}
    t = loop.logs["state"].FindLog(context).sample_times()
    metrics = step_metrics(t, data["state"], data["torque"], data["command"], reference, x0, params.torque_limit,
                           fell=bool(fell))
    extra = {"sim_wall_time_s": wall, "realtime_factor": metrics["t_final"] / wall}
    if hasattr(loop.controller, "summary"):
        extra.update(loop.controller.summary())
    return SimulationResult(t, data, reference, metrics, loop.design, loop, extra)
