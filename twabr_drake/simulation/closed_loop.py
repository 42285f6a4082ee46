"""The closed loop: nonlinear plant, sensors, estimator, controller, actuator limits.

``build_closed_loop`` wires the diagram the lab draws in Simulink (by
:func:`twabr_drake.simulation.wiring.wire_loop`, the one wiring of every loop)
with the Python blocks of :func:`loop_parts`. The controllers and the observer are discrete systems with period Ts; their
discrete states are the zero-order holds. ``simulate_closed_loop`` runs it with
Drake's ``Simulator`` and returns the logs and the figures of
:func:`twabr_drake.simulation.metrics.step_metrics`.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses
import time

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput, RandomSource, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from twabr_drake.analysis.linearize import equilibrium_state
from twabr_drake.analysis.linear_design import NUM_REFERENCES
from twabr_drake.controllers.deadband_compensation import DeadbandCompensation, check_below_limit, command_deadband
from twabr_drake.controllers.design import Design, design
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.controllers.reference_shaping import ReferenceShaper
from twabr_drake.controllers.registry import controller_names
from twabr_drake.estimation.observer import ESTIMATORS, PredictionObserver  # noqa: F401  (re-exported)
from twabr_drake.model.actuators.nonideal import nonideal_chain
from twabr_drake.model.actuators.stepper import lost_steps
from twabr_drake.model.actuators.systems import actuator_system
from twabr_drake.model.params import RobotParams, load_params
from twabr_drake.model.plant import NUM_STATES, THETA, TwabrPlant, set_initial_state
from twabr_drake.model.sensors import SensorModel
from twabr_drake.simulation.limit_cycle import detect_limit_cycle
from twabr_drake.simulation.metrics import FELL_ANGLE, step_metrics
from twabr_drake.simulation.wiring import LoopParts, wire_loop

__all__ = ["ClosedLoop", "Design", "LoopOptions", "SimulationResult", "build_closed_loop", "controller_names",
           "design", "simulate_closed_loop"]


@dataclasses.dataclass
class ClosedLoop:
    """The built loop and handles to its parts.

    diagram : runnable Diagram (its ``reference`` input connected, unless
        ``build_closed_loop(reference=None)``, then it is ``system``).
    system : the loop itself, with input port ``reference`` [x_r, alpha_r] and
        the output ports named in ``logs`` (``state``, ``torque``, ``command``,
        ``measurement``, and ``estimate``, ``pose``, ``status``, ``plant_status``
        where the parts have them).
    """

    diagram: object
    plant: object  # TwabrPlant, or a HardwareDriver / TwabrMultibody in its place
    controller: object
    observer: object | None
    logs: dict
    design: Design
    options: LoopOptions
    system: object = None


def loop_parts(params, options: LoopOptions, d: Design, plant=None) -> LoopParts:
    """The Python blocks of the loop: ``plant`` (default ``TwabrPlant``), the
    controller's system from its registry entry, ``SensorModel`` with a Gaussian
    source when ``options.noise``, the ``PredictionObserver`` when observed, the
    ``DeadbandCompensation`` when ``options.deadband_compensation`` and the actuator's
    nonidealities (``nonideal_chain``) when ``options.nonideal`` sets any."""
    sensors = noise = estimator = compensation = nonideal = None
    if options.noise is not None:
        sensors = SensorModel(params, options.noise)
        noise = RandomSource(RandomDistribution.kGaussian, NUM_STATES, d.Ts)
    if options.observed:
        estimator = PredictionObserver(d.A_d, d.B_d, d.L, d.Ts)
    check_below_limit(options.deadband_compensation, params.torque_limit)
    if options.deadband_compensation:
        compensation = DeadbandCompensation(command_deadband(options.deadband_compensation, options.actuator))
    if options.nonideal is not None and options.nonideal.any:
        nonideal = nonideal_chain(params, options.nonideal)
    # the actuator's model goes in front of a simulated plant (one that takes the wheel torque);
    # a robot link's plant sends the command to the robot's own actuator
    simulated = plant is None or getattr(plant, "takes_wheel_torque", False)
    actuator = actuator_system(params, options.actuator, options.rotor) if simulated else None
    return LoopParts(plant if plant is not None else TwabrPlant(params, options.rotor),
                     options.spec.make_system(params, d, options), d.Ts, options.command_limit(params), sensors,
                     noise, estimator, options.delay, compensation, nonideal, actuator)


def _closed_loop_system(params, options, d, plant, log, visualize):
    """The loop with an exported ``reference`` input: the wiring of :func:`wire_loop`, loggers."""
    builder = DiagramBuilder()
    ports = wire_loop(builder, loop_parts(params, options, d, plant))
    plant, controller = ports.plant, ports.controller
    builder.ExportInput(ports.reference, "reference")
    if visualize is not None:
        pose = plant.GetOutputPort("pose") if plant.HasOutputPort("pose") else None
        if getattr(visualize, "wants_ports", False):  # a view of more than the pose (hardware/telemetry.py)
            visualize(builder, pose, ports.acted_on, ports=ports)
        else:
            visualize(builder, pose, ports.acted_on)

    logs = {}

    def export(name, port):
        builder.ExportOutput(port, name)
        if log:
            logs[name] = LogVectorOutput(port, builder, publish_period=d.Ts)
            logs[name].set_name(f"log_{name}")

    export("state", ports.state)
    for name in ("pose", "status"):
        if plant.HasOutputPort(name):
            export(f"plant_{name}" if name == "status" else name, plant.GetOutputPort(name))
    export("torque", ports.torque)
    if ports.wheel_torque is not ports.torque:
        export("wheel_torque", ports.wheel_torque)
    if ports.actuator is not None and ports.actuator.HasOutputPort("lost_steps"):
        export("lost_steps", ports.actuator.GetOutputPort("lost_steps"))
    elif ports.actuator is None:  # a plant with its actuator inside (--excite: the dither before it)
        for name in ("wheel_torque", "lost_steps"):
            if plant.HasOutputPort(name):
                export(name, plant.GetOutputPort(name))
    export("command", ports.command)
    export("measurement", ports.measurement)
    if ports.estimate is not None:
        export("estimate", ports.estimate)
    if controller.HasOutputPort("status"):
        export("status", controller.GetOutputPort("status"))
    diagram = builder.Build()
    diagram.set_name("twabr_closed_loop")
    return ClosedLoop(diagram, plant, controller, ports.estimator, logs, d, options, diagram)


def build_closed_loop(params: RobotParams | None = None, options: LoopOptions = LoopOptions(),
                      reference=(0.0, 0.0), plant=None, log: bool = True, reference_rates=None,
                      visualize=None, gains: Design | None = None) -> ClosedLoop:
    """Assemble plant, sensors, estimator, controller, limits and (``log``) loggers.

    ``loop.system`` has an input port ``reference`` [x_r, alpha_r] (m, rad) and
    exports the signals it logs as output ports of the same names, so it can sit
    in a larger diagram. ``reference`` says what drives it here: a pair (a
    constant source), a pydrake ``Trajectory`` (a ``TrajectorySource``), or None
    (nothing: ``loop.diagram`` is ``loop.system``, for the caller to connect).
    ``reference_rates`` (m/s, rad/s): pass the reference through a
    ``ReferenceShaper`` with these rate limits (see ``plan_reference``).

    ``plant`` is any system with the plant's ports (input ``torque``, outputs
    ``state`` and ``measurement``): by default the nonlinear ``TwabrPlant``;
    a ``HardwareDriver`` runs the same diagram on the robot, ``TwabrMultibody``
    on a contact simulator. ``visualize(builder, pose_port, state_port)``, if
    given, adds a view (see :mod:`twabr_drake.reporting.animation`): the
    plant's ``pose`` (None if it has none) and the state the controller acts on.
    ``gains``: a design made elsewhere (e.g. on the nominal robot, for a
    robustness study); default: designed on ``params``.
    """
    params = params if params is not None else load_params()
    d = gains if gains is not None else design(params, options)
    loop = _closed_loop_system(params, options, d, plant, log, visualize)
    if reference is None:
        return loop
    builder = DiagramBuilder()
    system = builder.AddNamedSystem("closed_loop", loop.system)
    if hasattr(reference, "value") and hasattr(reference, "end_time"):
        source = builder.AddNamedSystem("reference", TrajectorySource(reference))
    else:
        source = builder.AddNamedSystem("reference", ConstantVectorSource(np.asarray(reference, dtype=float)))
    reference_port = source.get_output_port()
    if reference_rates is not None:
        shaper = builder.AddNamedSystem("reference_shaper", ReferenceShaper(reference_rates, d.Ts))
        builder.Connect(reference_port, shaper.GetInputPort("target"))
        reference_port = shaper.GetOutputPort("reference")
    builder.Connect(reference_port, system.GetInputPort("reference"))
    for i in range(loop.system.num_output_ports()):
        port = loop.system.get_output_port(i)
        builder.ExportOutput(system.GetOutputPort(port.get_name()), port.get_name())
    loop.diagram = builder.Build()
    loop.diagram.set_name("twabr_simulation")
    return loop


def reference_trajectory(path):
    """A first-order-hold trajectory [x_r, alpha_r](t) from a CSV file with columns
    ``t, x_r, alpha_r`` (s, m, rad), held at its ends; the file is read and checked by
    :func:`twabr_drake.model.trajectory_file.read_trajectory` (a guarded file, plain
    numbers, times strictly increasing at least 1e-6 s apart from t <= 0 on)."""
    from twabr_drake.model.trajectory_file import read_trajectory  # start-up: only with --trajectory

    data = read_trajectory(path)
    if len(data) == 1:
        data = np.vstack([data, data + [1.0, 0.0, 0.0]])
    return PiecewisePolynomial.FirstOrderHold(data[:, 0], data[:, 1:].T)


def actuator_figures(actuator, data) -> dict:
    """The JSON keys of an actuator's run: its command unit, the peak wheel torque (N m) and,
    for a stepper, the full steps lost (``twabr simulate`` prints them)."""
    if actuator is None or "wheel_torque" not in data:
        return {}
    out = {"actuator": actuator.type, "command_unit": actuator.command_unit,
           "max_abs_wheel_torque": float(np.max(np.abs(data["wheel_torque"])))}
    if "lost_steps" in data:
        out["lost_steps"] = lost_steps(data["lost_steps"])
    return out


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

    ``reference``: [x_r, alpha_r] (m, rad), or a pydrake ``Trajectory`` of them
    (the metrics then judge the run against its final value).

    ``plant`` and ``visualize`` as in :func:`build_closed_loop` (default plant:
    ``TwabrPlant``); ``realtime_rate`` > 0 paces the run to the wall clock.

    Stops early if the robot falls (|theta| > pi/2). ``accuracy`` is the
    integrator's target (relative) accuracy; the controllers' 100 Hz events
    bound the step to Ts anyway. ``reference_rates``: see :func:`build_closed_loop`.
    """
    params = params if params is not None else load_params()
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(f"duration must be > 0 s, got {duration!r}")
    if not np.isfinite(theta0) or abs(theta0) >= FELL_ANGLE:
        raise InputError(f"theta0 must be within (-pi/2, pi/2) rad, got {theta0!r}")
    trajectory = None
    if hasattr(reference, "value") and hasattr(reference, "end_time"):
        trajectory, reference = reference, np.asarray(reference.value(reference.end_time())).ravel()
    reference = np.asarray(reference, dtype=float)
    if reference.shape != (NUM_REFERENCES,) or not np.all(np.isfinite(reference)):
        raise InputError(f"reference must be two finite numbers [x_r, alpha_r], got {reference!r}")
    loop = build_closed_loop(params, options, reference if trajectory is None else trajectory, plant=plant,
                             visualize=visualize, reference_rates=reference_rates, gains=gains)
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
    metrics = step_metrics(t, data["state"], data["torque"], data["command"], reference, x0,
                           options.command_limit(params), fell=bool(fell))
    extra = {"sim_wall_time_s": wall, "realtime_factor": metrics["t_final"] / wall}
    extra.update(actuator_figures(options.actuator, data))
    # the tilt's sustained oscillation, if any (a deadband's, a backlash's): reported, not hidden
    extra["limit_cycle"] = None if metrics["fell"] else detect_limit_cycle(t, data["state"][THETA])
    if hasattr(loop.controller, "summary"):
        extra.update(loop.controller.summary())
    return SimulationResult(t, data, reference, metrics, loop.design, loop, extra)
