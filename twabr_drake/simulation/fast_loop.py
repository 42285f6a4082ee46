"""The closed loop of the linear controllers as Drake C++ systems only.

Same wiring as :func:`twabr_drake.simulation.closed_loop.build_closed_loop`
(:func:`twabr_drake.simulation.wiring.wire_loop`), with every block a C++ system, so a run never calls back into Python between
its chunks (no per-step callbacks, no GIL):

=====================  ==========================================================
closed_loop.py         here
=====================  ==========================================================
``TwabrPlant``         ``SymbolicVectorSystem`` of the same derivation
                       (:func:`twabr_drake.model.derivation.numeric_dynamics`
                       evaluated on ``symbolic.Variable``), the six lab states
``SensorModel``        stateless ``SymbolicVectorSystem`` (wheel angles rounded to
                       encoder counts with ``floor(. + 1/2)``) + ``RandomSource``
``PredictionObserver`` discrete ``LinearSystem`` with state [xi(k-1), y(k-1)]
the controller          its registry entry's ``fast_block`` (state feedback: a
                       discrete ``AffineSystem`` holding u(k) = -K x(k) + N y_r)
delay, torque limit    ``ZeroOrderHold``, ``Saturation`` (the same primitives)
loggers                one ``VectorLogSink`` of [state, torque, command]
=====================  ==========================================================

The gains come from a :class:`~twabr_drake.simulation.closed_loop.Design`
(designed once, on the nominal robot) and the plant from another robot's
parameters, as on the bench. The sensors convert wheel angles with the
design's r and b, as ``build_closed_loop`` does. ``tests/test_fast_loop.py``
checks a run against ``simulate_closed_loop`` to 1e-6.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses

import numpy as np
from pydrake.common import RandomDistribution, RandomGenerator
from pydrake.symbolic import MakeVectorVariable, floor
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (ConstantVectorSource, LinearSystem, MatrixGain, Multiplexer, RandomSource,
                                        SymbolicVectorSystem, VectorLogSink)

from twabr_drake.analysis.linearize import output_matrix
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.controllers.registry import DEFAULT_FULL_STATE_CONTROLLER, all_controllers
from twabr_drake.model.conventions import DYNAMIC_PARAMS
from twabr_drake.model.dynamics import numeric_dynamics
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import (ALPHA, ALPHA_DOT, MEASURED, NUM_INPUTS, NUM_STATES, THETA, THETA_DOT, V, X,
                                     odometry, wheel_angles)
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.metrics import FELL_ANGLE, step_metrics
from twabr_drake.simulation.wiring import LoopParts, wire_loop

NUM_MEASUREMENTS = len(MEASURED)
# Runs advance in chunks of this length and stop at the first chunk end after a fall.
CHUNK = 1.0  # s
DEFAULT_ACCURACY = 1e-5  # integrator target accuracy, as simulate_closed_loop
# Rows of the one logger: state, applied torque, command.
LOG_STATE = slice(0, NUM_STATES)
LOG_TORQUE = slice(NUM_STATES, NUM_STATES + NUM_INPUTS)
LOG_COMMAND = slice(NUM_STATES + NUM_INPUTS, NUM_STATES + 2 * NUM_INPUTS)


def symbolic_plant(params: RobotParams, rotor: str = "lab") -> SymbolicVectorSystem:
    """The nonlinear plant as a C++ ``SymbolicVectorSystem``.

    State [x, v, alpha, alpha_dot, theta, theta_dot] (the lab's six; no floor
    position), input torque [T_r, T_l] (N m), output the state. The
    expressions are the derivation's nu_dot with the numbers of ``params``
    folded in.
    """
    s = MakeVectorVariable(NUM_STATES, "x")
    u = MakeVectorVariable(NUM_INPUTS, "u")
    with np.errstate(invalid="ignore"):  # numpy's cos/sin of a Variable warn, then call its cos/sin
        nu_dot = numeric_dynamics(rotor, "numpy")(s[ALPHA], s[THETA], s[V], s[ALPHA_DOT], s[THETA_DOT], u[0], u[1],
                                                  *(getattr(params, k) for k in DYNAMIC_PARAMS))
    dynamics = np.array([s[V], nu_dot[0], s[ALPHA_DOT], nu_dot[1], s[THETA_DOT], nu_dot[2]], dtype=object)
    return SymbolicVectorSystem(state=s, input=u, dynamics=dynamics, output=s)


def symbolic_sensors(params: RobotParams, noise: SensorNoise) -> SymbolicVectorSystem:
    """Quantized encoders and noisy rates/tilt, as ``SensorModel``, stateless.

    Input [state (6), unit Gaussian noise (6)]; output the sensed state
    (x, alpha from wheel angles rounded to the nearest count).
    """
    w = MakeVectorVariable(2 * NUM_STATES, "w")
    s, n = w[:NUM_STATES], w[NUM_STATES:]
    count = 2 * np.pi / noise.counts_per_rev
    beta_r, beta_l = wheel_angles(s[X], s[ALPHA], params)
    beta_r, beta_l = (floor(beta / count + 0.5) * count for beta in (beta_r, beta_l))  # sensors.py: np.round
    std = noise.state_std()
    sensed = [s[i] + std[i] * n[i] for i in range(NUM_STATES)]
    sensed[X], sensed[ALPHA] = odometry(beta_r, beta_l, params)
    # A stateless SymbolicVectorSystem fails in DoCalcTimeDerivatives (drake 1.51):
    # carry one constant state (derivative 0; no effect on the error control).
    z = MakeVectorVariable(1, "z")
    return SymbolicVectorSystem(state=z, input=w, dynamics=np.array([0.0 * z[0]], dtype=object),
                                output=np.array(sensed, dtype=object))


def observer_system(A_d, B_d, L, C_d, Ts) -> LinearSystem:
    """``PredictionObserver`` as a discrete ``LinearSystem``.

    State s(k) = [xi(k-1), y(k-1)], input [y(k), u(k-1)], output
    xi(k) = (A_d - L C_d) xi(k-1) + L y(k-1) + B_d u(k-1) (feedthrough of the
    held torque), update s(k+1) = [xi(k), y(k)]. Zero state: xi(0) = 0.
    """
    n, p, m = NUM_STATES, NUM_MEASUREMENTS, NUM_INPUTS
    F = A_d - L @ C_d
    A = np.block([[F, L], [np.zeros((p, n)), np.zeros((p, p))]])
    B = np.block([[np.zeros((n, p)), B_d], [np.eye(p), np.zeros((p, m))]])
    C = np.hstack([F, L])
    D = np.hstack([np.zeros((n, p)), B_d])
    return LinearSystem(A, B, C, D, Ts)


@dataclasses.dataclass(frozen=True)
class FastRun:
    """One run: t (k,), state (6, k), torque and command (2, k), and the figures of ``step_metrics``."""

    t: np.ndarray
    state: np.ndarray
    torque: np.ndarray
    command: np.ndarray
    metrics: dict


def _with_ports(name, system, inputs, outputs, extra=()):
    """``system`` (and the ``extra`` systems it needs, as (system, wiring) pairs) in a
    Diagram with named ports: ``inputs`` name its input ports in order (a list: a
    ``Multiplexer`` of those sizes in front), ``outputs`` map names to output ports."""
    builder = DiagramBuilder()
    core = builder.AddNamedSystem(name, system)
    if len(inputs) == 1:
        builder.ExportInput(core.get_input_port(), inputs[0][0])
    elif inputs:
        mux = builder.AddNamedSystem(f"{name}_inputs", Multiplexer([n for _, n in inputs]))
        builder.Connect(mux.get_output_port(), core.get_input_port())
        for k, (port_name, _) in enumerate(inputs):
            builder.ExportInput(mux.get_input_port(k), port_name)
    for port_name, make in outputs.items():
        builder.ExportOutput(make(builder, core.get_output_port()), port_name)
    diagram = builder.Build()
    diagram.set_name(name)
    return diagram


def _identity(builder, port):
    return port


def _measured(builder, port):
    pick = builder.AddSystem(MatrixGain(output_matrix(MEASURED)))
    builder.Connect(port, pick.get_input_port())
    return pick.get_output_port()


def fast_parts(plant_params: RobotParams, design, options, design_params: RobotParams | None = None) -> LoopParts:
    """The C++ blocks of the loop (the ports of ``closed_loop.loop_parts``'s):
    the symbolic plant, the controller's ``fast_block``, the symbolic sensors with a
    Gaussian source, the observer as a ``LinearSystem``."""
    spec = options.spec
    if spec.fast_block is None:
        raise InputError(f"the fast loop runs controllers {fast_controllers()}, got {options.controller!r}")
    if options.observed and design.L is None:
        raise InputError("the design has no observer gain L")
    Ts = design.Ts
    plant = _with_ports("symbolic_plant", symbolic_plant(plant_params, options.rotor), [("torque", NUM_INPUTS)],
                        {"state": _identity, "measurement": _measured})
    sensors = noise = estimator = None
    if options.noise is not None:
        noise = RandomSource(RandomDistribution.kGaussian, NUM_STATES, Ts)
        sensors = _with_ports("symbolic_sensors", symbolic_sensors(design_params or plant_params, options.noise),
                              [("state", NUM_STATES), ("noise", NUM_STATES)],
                              {"state": _identity, "measurement": _measured})
    if options.observed:
        C_d = output_matrix(MEASURED)
        estimator = _with_ports("observer_system", observer_system(design.A_d, design.B_d, design.L, C_d, Ts),
                                [("measurement", NUM_MEASUREMENTS), ("torque", NUM_INPUTS)], {"estimate": _identity})
    return LoopParts(plant, spec.fast_block(design, options), Ts, plant_params.torque_limit, sensors, noise,
                     estimator, options.delay)


def fast_controllers() -> tuple:
    """The controllers with a C++ block (``ControllerSpec.fast_block``)."""
    return tuple(s.name for s in all_controllers() if s.fast_block is not None)


def build_fast_loop(plant_params: RobotParams, design, controller: str = DEFAULT_FULL_STATE_CONTROLLER, reference=(0.0, 0.0),
                    noise: SensorNoise | None = None, delay: bool = False, use_observer: bool = False,
                    design_params: RobotParams | None = None, rotor: str = "lab"):
    """The closed loop as a Drake ``Diagram`` of C++ systems and its logger: the
    wiring of :func:`twabr_drake.simulation.wiring.wire_loop` with :func:`fast_parts`.

    Parameters
    ----------
    plant_params : the robot simulated (its torque limit is the saturation's).
    design : ``Design`` (A_d, B_d, Ts, K, N, L) from the nominal robot.
    controller : a controller with a C++ block (``fast_controllers()``; any K of ``design``).
    reference : [x_r (m), alpha_r (rad)].
    noise : sensor noise, or None for perfect sensors.
    delay : one sample of actuation delay.
    use_observer : act on the observer's estimate (implied by an observed controller).
    design_params : robot whose r, b the sensors convert with (default plant_params).
    """
    if controller not in fast_controllers():
        raise InputError(f"the fast loop runs controllers {fast_controllers()}, got {controller!r}")
    options = LoopOptions(controller, noise=noise, delay=delay, use_observer=use_observer, rotor=rotor)
    builder = DiagramBuilder()
    ports = wire_loop(builder, fast_parts(plant_params, design, options, design_params))
    source = builder.AddNamedSystem("reference", ConstantVectorSource(np.asarray(reference, dtype=float)))
    builder.Connect(source.get_output_port(), ports.reference)
    logged = builder.AddNamedSystem("logged", Multiplexer([NUM_STATES, NUM_INPUTS, NUM_INPUTS]))
    builder.Connect(ports.state, logged.get_input_port(0))
    builder.Connect(ports.torque, logged.get_input_port(1))
    builder.Connect(ports.command, logged.get_input_port(2))
    log = builder.AddNamedSystem("log", VectorLogSink(logged.get_output_port().size(), publish_period=design.Ts))
    builder.Connect(logged.get_output_port(), log.get_input_port())
    diagram = builder.Build()
    diagram.set_name("twabr_fast_loop")
    return diagram, ports.plant, log


def simulate_fast_loop(plant_params: RobotParams, design, controller: str = DEFAULT_FULL_STATE_CONTROLLER, theta0: float = 0.0,
                       reference=(0.0, 0.0), duration: float = 10.0, noise: SensorNoise | None = None,
                       delay: bool = False, seed: int = 0, use_observer: bool = False,
                       design_params: RobotParams | None = None, initial_state=None,
                       accuracy: float = DEFAULT_ACCURACY, rotor: str = "lab") -> FastRun:
    """Run :func:`build_fast_loop` from rest at tilt ``theta0`` (rad) for ``duration`` s.

    Integrator and noise seeding as ``simulate_closed_loop``. The run advances
    in ``CHUNK`` s pieces and stops after the first one that ends with
    |theta| > pi/2; the logs end at the first sample past pi/2.
    """
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(f"duration must be > 0 s, got {duration!r}")
    diagram, plant, log = build_fast_loop(plant_params, design, controller, reference, noise, delay, use_observer,
                                          design_params, rotor)
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    diagram.SetRandomContext(context, RandomGenerator(seed))
    x0 = np.zeros(NUM_STATES) if initial_state is None else np.asarray(initial_state, dtype=float)
    if initial_state is None:
        x0[THETA] = theta0
    plant_context = plant.GetMyMutableContextFromRoot(context)
    plant_context.SetContinuousState(x0)
    integrator = simulator.get_mutable_integrator()
    integrator.set_maximum_step_size(design.Ts)
    integrator.set_target_accuracy(accuracy)
    simulator.Initialize()
    t = 0.0
    while t < duration:
        t = min(t + CHUNK, duration)
        simulator.AdvanceTo(t)
        if abs(plant_context.get_continuous_state_vector().GetAtIndex(THETA)) > FELL_ANGLE:
            break
    found = log.FindLog(context)
    times, data = found.sample_times(), found.data()
    past = np.flatnonzero(np.abs(data[THETA]) > FELL_ANGLE)
    fell = past.size > 0
    if fell:
        times, data = times[:past[0] + 1], data[:, :past[0] + 1]
    state, torque, command = data[LOG_STATE], data[LOG_TORQUE], data[LOG_COMMAND]
    metrics = step_metrics(times, state, torque, command, np.asarray(reference, dtype=float), x0,
                           plant_params.torque_limit, fell=fell)
    return FastRun(times, state, torque, command, metrics)
