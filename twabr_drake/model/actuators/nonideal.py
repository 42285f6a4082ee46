"""Actuator nonidealities between the motor and the wheel: deadband, Coulomb friction, backlash.

Each is a Drake ``LeafSystem`` on the torque path (N m per wheel, [right, left]); the
chain :func:`nonideal_chain` puts them in the order they sit on a robot::

    torque command (within the limit) -> Deadband -> Backlash -> CoulombFriction -> plant torque
                                                        ^              ^
                                                        +-- state -----+   (the plant's lab state)

Models (and why these):

* :class:`Deadband`: the standard continuous dead zone (Tao and Kokotovic, *Adaptive
  control of systems with actuator and sensor nonlinearities*, 1996): a command of
  magnitude at or below ``d`` gives no torque, a larger one gives the command minus
  ``d`` (``D(u) = u - d sign(u)`` for ``|u| > d``, else 0). It is continuous, so
  it is the deadband of a driver whose torque grows from zero at the threshold, and it has the
  exact inverse ``u + d sign(u)`` that :mod:`twabr_drake.controllers.deadband_compensation` adds.
* :class:`CoulombFriction`: ``T_c tanh(omega / omega_s)`` opposing the wheel's speed relative
  to the body ``omega = (v +- b alpha_dot) / r - theta_dot`` (rad/s), subtracted from the
  torque on the wheel (and so, by the plant's E matrix, added back on the body: it acts
  between them, as the motor does). Smooth rather than stick-slip: a stick-slip (Karnopp)
  model needs the torque that holds the wheel stuck, i.e. the plant's acceleration, and a
  hybrid plant; the smooth model differs from it only below ``omega_s`` (the wheel creeps
  instead of sticking). ``omega_s`` keeps the model stiff-safe: its slope ``T_c /
  omega_s`` is a viscous damping, and :func:`friction_smoothing_speed` picks ``omega_s``
  so that this damping's time constant on the wheel's inertia is no shorter than a step.
* :class:`Backlash`: the gear's play ``g`` (rad, total) between a motor side of inertia
  ``J_m`` (the rotor reflected to the wheel, ``Jra gamma^2``) and the wheel. Inside the gap
  the motor side turns freely under the motor torque and the wheel gets none; when it
  reaches a side of the gap it hits the wheel (a plastic impact: the motor side's momentum
  relative to the wheel goes to the wheel over one update), and while the motor pushes into
  that side the torque passes unchanged. It is discrete in time (period ``h``, default
  :data:`BACKLASH_PERIOD`): no stiff contact spring, so it is stiff-safe; the plant sees a
  torque held over each ``h``, and the motor side's free flight under a held torque is
  integrated exactly. ``h`` = 1 ms: the BalanceBug's rotor (3.5e-6 kg m^2) crosses half of a
  0.5 deg gap at 0.02 N m in 1.2 ms; measured once (not a test), the 0.02 N m + 0.5 deg
  observer loop's tilt cycle over 10 s was 0.1855 / 0.1843 / 0.1841 rad at h = 1 / 0.25 /
  0.1 ms (0.0089 / 0.0094 / 0.0094 rad compensated), at 1.1 / 6.7 / 15 s of wall time.
  Neglected (all of order ``J_m``): the body's angular acceleration
  during free flight, the rotor's share of the plant's wheel inertia while disengaged
  (the plant keeps ``Jra gamma^2`` on the wheel), and the rotor's inertial load in the
  engaged side's release test (release when the motor torque no longer pushes into it).
  Angles and speeds are relative to the body (wheel side of the gear).

These systems are float-only (not scalar-convertible): they sit in a simulated loop, never
in one that is linearized (the designs use the ideal plant).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem

from twabr_drake.errors import InputError
from twabr_drake.model.plant import ALPHA_DOT, NUM_INPUTS, NUM_STATES, THETA_DOT, V, set_initial_state

BACKLASH_PERIOD = 1e-3  # s, the backlash's update period (see the module docstring for the choice)
FRICTION_SMOOTHING_FLOOR = 1e-3  # rad/s, the least omega_s (the tanh's width)
# omega_s >= T_c * step / (J * this): the friction's slope as a damping has time constant >= step / this
FRICTION_STIFFNESS_MARGIN = 0.5
MAX_DEADBAND = 100.0  # N m (the actuator: section's range)
MAX_BACKLASH = 0.5  # rad (total gap)
MAX_COULOMB_FRICTION = 100.0  # N m
# The backlash's discrete state: gap position delta (rad, -g/2..g/2), motor-side speed (rad/s), per wheel.
GAP_R, GAP_L, MOTOR_SPEED_R, MOTOR_SPEED_L = range(4)


@dataclasses.dataclass(frozen=True)
class Nonidealities:
    """The actuator's nonidealities, per wheel.

    coulomb_friction : N m, friction torque opposing the wheel's rotation relative to the body.
    deadband : N m, command magnitude below which the motor gives no torque (dead zone).
    backlash : rad, total gear play between the motor side and the wheel.
    """

    coulomb_friction: float = 0.0
    deadband: float = 0.0
    backlash: float = 0.0

    def __post_init__(self):
        for name, hi in (("coulomb_friction", MAX_COULOMB_FRICTION), ("deadband", MAX_DEADBAND),
                         ("backlash", MAX_BACKLASH)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or not 0 <= value <= hi:
                raise InputError(f"actuator.{name} must be a number in [0, {hi:g}], got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def any(self) -> bool:
        return bool(self.coulomb_friction or self.deadband or self.backlash)

    @classmethod
    def from_section(cls, section) -> "Nonidealities":
        """From an ``actuator:`` section (:class:`~twabr_drake.model.actuators.config.ActuatorConfig`),
        or anything with these attributes (missing ones are 0); None: none."""
        if section is None:
            return cls()
        return cls(*(getattr(section, f.name, 0.0) for f in dataclasses.fields(cls)))


def dead_zone(u, deadband: float):
    """``u - d sign(u)`` where ``|u| > d``, else 0 (N m; floats or arrays)."""
    u = np.asarray(u, dtype=float)
    return np.sign(u) * np.maximum(np.abs(u) - deadband, 0.0)


def relative_wheel_speeds(state, params):
    """The wheels' speeds relative to the body [right, left] (rad/s) from the lab state."""
    forward = state[V] / params.r
    turn = params.b * state[ALPHA_DOT] / params.r
    return np.array([forward + turn - state[THETA_DOT], forward - turn - state[THETA_DOT]])


def wheel_inertia(params) -> float:
    """kg m^2: the inertia a wheel turns against relative to the body, at least (the wheel, its
    rotor and its share of the rolling mass, body held): the least the friction's damping acts on."""
    return params.m * params.r**2 + params.Jwa + params.Jra * params.gamma**2


def friction_smoothing_speed(coulomb_friction: float, params, step: float) -> float:
    """omega_s (rad/s) of the smooth Coulomb friction: the friction's slope ``T_c / omega_s``
    as a damping on :func:`wheel_inertia` has a time constant of at least ``step`` /
    :data:`FRICTION_STIFFNESS_MARGIN`, so an explicit integrator at ``step`` stays stable."""
    return max(FRICTION_SMOOTHING_FLOOR,
               coulomb_friction * step / (wheel_inertia(params) * FRICTION_STIFFNESS_MARGIN))


class Deadband(LeafSystem):
    """The dead zone :func:`dead_zone` on each wheel's torque.

    Input ``torque`` (N m, 2), output ``torque`` (N m, 2), direct feedthrough.

    Parameters
    ----------
    deadband : float
        N m, >= 0.
    """

    def __init__(self, deadband: float):
        super().__init__()
        self.deadband = Nonidealities(deadband=deadband).deadband
        self._u = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self.DeclareVectorOutputPort("torque", NUM_INPUTS, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(dead_zone(self._u.Eval(context), self.deadband))


class CoulombFriction(LeafSystem):
    """The torque minus a smooth Coulomb friction opposing each wheel's speed relative to the body.

    Inputs ``torque`` (N m, 2) and ``state`` (the plant's lab state, 6); output
    ``torque = torque - T_c tanh(omega / omega_s)`` (N m, 2), omega from
    :func:`relative_wheel_speeds`.

    Parameters
    ----------
    coulomb_friction : float
        T_c, N m, >= 0.
    params : RobotParams
        r, b (and the inertias for the default omega_s).
    smoothing_speed : float, optional
        omega_s, rad/s; default :func:`friction_smoothing_speed` at ``step``.
    step : float
        s, the integrator's largest step (the default omega_s is stiff-safe at it).
    """

    def __init__(self, coulomb_friction: float, params, smoothing_speed: float | None = None,
                 step: float = BACKLASH_PERIOD):
        super().__init__()
        self.coulomb_friction = Nonidealities(coulomb_friction=coulomb_friction).coulomb_friction
        self.params = params
        if smoothing_speed is None:
            smoothing_speed = friction_smoothing_speed(self.coulomb_friction, params, step)
        if not (math.isfinite(smoothing_speed) and smoothing_speed > 0):
            raise InputError(f"smoothing_speed must be > 0 rad/s, got {smoothing_speed!r}")
        self.smoothing_speed = float(smoothing_speed)
        self._u = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self._state = self.DeclareVectorInputPort("state", NUM_STATES)
        self.DeclareVectorOutputPort("torque", NUM_INPUTS, self._calc)

    def friction(self, omega):
        """N m: the friction torque on a wheel turning at ``omega`` (rad/s) relative to the body."""
        return self.coulomb_friction * np.tanh(np.asarray(omega, dtype=float) / self.smoothing_speed)

    def _calc(self, context, output):
        omega = relative_wheel_speeds(self._state.Eval(context), self.params)
        output.SetFromVector(self._u.Eval(context) - self.friction(omega))


class Backlash(LeafSystem):
    """Gear play between a motor side of inertia ``J_m`` and each wheel (see the module docstring).

    Inputs ``torque`` (the motor's, N m, 2) and ``state`` (the plant's lab state, 6);
    output ``torque`` (on the wheel, N m, 2), held over each period ``h`` (no direct
    feedthrough). Discrete state: the gap positions delta_r, delta_l (rad, in [-g/2, g/2],
    motor side minus wheel, relative to the body) and the motor sides' speeds (rad/s); the
    motor sides start at the gap's middle, at rest.

    Each update at t_k with the held motor torque ``tau`` and the wheel's relative speed
    ``w`` (both at t_k): engaged (delta at a side s = +-1 and s tau > 0): the torque passes,
    ``out = tau``, the motor side moves with the wheel. Otherwise it flies free,
    ``omega' = omega + h tau / J_m``, ``delta' = delta + h (omega + omega') / 2 - h w``;
    if that reaches a side, delta stops there and the motor side's relative momentum
    ``J_m (omega' - w)`` goes to the wheel: ``out = J_m (omega' - w) / h`` for this period,
    else ``out = 0``.

    Parameters
    ----------
    backlash : float
        g, rad, total gap, >= 0.
    motor_inertia : float
        J_m, kg m^2 (wheel side: ``Jra gamma^2``), > 0.
    params : RobotParams
        r, b (the wheels' relative speeds).
    period : float
        h, s.
    """

    def __init__(self, backlash: float, motor_inertia: float, params, period: float = BACKLASH_PERIOD):
        super().__init__()
        self.backlash = Nonidealities(backlash=backlash).backlash
        if not (math.isfinite(motor_inertia) and motor_inertia > 0):
            raise InputError(f"backlash needs a motor-side inertia > 0 kg m^2 (the rotor, Jra gamma^2), "
                             f"got {motor_inertia!r}")
        if not (math.isfinite(period) and period > 0):
            raise InputError(f"backlash period must be > 0 s, got {period!r}")
        self.motor_inertia, self.params, self.period = float(motor_inertia), params, float(period)
        self._u = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self._state = self.DeclareVectorInputPort("state", NUM_STATES)
        self._motion = self.DeclareDiscreteState(4)
        self._out = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_INPUTS)))
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._update)
        self.DeclareStateOutputPort("torque", self._out)

    def step(self, delta, omega, tau, w):
        """One period for one wheel: (delta', omega', out) from the gap position delta (rad),
        the motor side's speed omega (rad/s), the motor torque tau (N m), the wheel's speed w."""
        half, h, J = self.backlash / 2, self.period, self.motor_inertia
        side = math.copysign(1.0, delta) if abs(delta) >= half else 0.0
        if side and side * tau > 0:
            return side * half, w, tau
        omega_next = omega + h * tau / J
        delta_next = delta + h * (omega + omega_next) / 2 - h * w
        if abs(delta_next) >= half:
            return math.copysign(half, delta_next), w, J * (omega_next - w) / h
        return delta_next, omega_next, 0.0

    def _update(self, context, discrete_state):
        motion = context.get_discrete_state(self._motion).CopyToVector()
        tau = self._u.Eval(context)
        w = relative_wheel_speeds(self._state.Eval(context), self.params)
        out = np.zeros(NUM_INPUTS)
        for i, (gap, speed) in enumerate(((GAP_R, MOTOR_SPEED_R), (GAP_L, MOTOR_SPEED_L))):
            motion[gap], motion[speed], out[i] = self.step(motion[gap], motion[speed], float(tau[i]), float(w[i]))
        discrete_state.get_mutable_vector(self._motion).SetFromVector(motion)
        discrete_state.get_mutable_vector(self._out).SetFromVector(out)


def motor_side_inertia(params) -> float:
    """J_m = Jra gamma^2 (kg m^2): the rotor reflected to the wheel side of the gear."""
    return params.Jra * params.gamma**2


def nonideal_chain(params, nonideal: Nonidealities, backlash_period: float = BACKLASH_PERIOD,
                   motor_inertia: float | None = None) -> Diagram:
    """Deadband -> Backlash -> CoulombFriction (the ones that are nonzero) as one Diagram.

    Inputs ``torque`` (N m, 2: the motor's command within the limit) and ``state`` (the
    plant's lab state); output ``torque`` (N m at the wheels). With no nonideality it is a
    pass-through (a Diagram of nothing but the exported port is not possible: callers skip it,
    see :attr:`Nonidealities.any`). ``motor_inertia``: J_m of the backlash (default
    :func:`motor_side_inertia`; a robot with ``Jra = 0`` needs one for backlash).
    """
    if not nonideal.any:
        raise InputError("nonideal_chain: no nonideality is set (all 0): leave the chain out")
    builder = DiagramBuilder()
    blocks = []
    if nonideal.deadband:
        blocks.append(builder.AddNamedSystem("deadband", Deadband(nonideal.deadband)))
    if nonideal.backlash:
        J = motor_side_inertia(params) if motor_inertia is None else motor_inertia
        if not J > 0:
            raise InputError(f"actuator.backlash = {nonideal.backlash:g} rad needs a rotor inertia: Jra = "
                             f"{params.Jra:g} kg m^2 (give Jra > 0)")
        blocks.append(builder.AddNamedSystem("backlash", Backlash(nonideal.backlash, J, params, backlash_period)))
    if nonideal.coulomb_friction:
        step = backlash_period if nonideal.backlash else params.sample_time
        blocks.append(builder.AddNamedSystem("coulomb_friction",
                                             CoulombFriction(nonideal.coulomb_friction, params, step=step)))
    builder.ExportInput(blocks[0].GetInputPort("torque"), "torque")
    state_inputs = [b.GetInputPort("state") for b in blocks if b.HasInputPort("state")]
    if state_inputs:
        state = builder.ExportInput(state_inputs[0], "state")
        for port in state_inputs[1:]:
            builder.ConnectInput(state, port)
    else:  # the same ports whatever is in the chain: an unused state input
        builder.ExportInput(builder.AddNamedSystem("state_sink", _Sink(NUM_STATES)).get_input_port(), "state")
    for a, b in zip(blocks, blocks[1:]):
        builder.Connect(a.GetOutputPort("torque"), b.GetInputPort("torque"))
    builder.ExportOutput(blocks[-1].GetOutputPort("torque"), "torque")
    diagram = builder.Build()
    diagram.set_name("actuator_nonidealities")
    return diagram


class _Sink(LeafSystem):
    """A vector input that nothing reads (the chain's ``state`` input when no block needs it)."""

    def __init__(self, size: int):
        super().__init__()
        self.DeclareVectorInputPort("u", size)


class NonidealPlant(Diagram):
    """A plant behind the nonidealities (the robot emulator's physics): input ``torque`` (N m, the
    motor's) -> :func:`nonideal_chain` -> the plant; the plant's outputs exported under their
    names. The plant's continuous state is the diagram's (the chain has none: its lab state is
    ``[:6]`` of the whole).

    Parameters
    ----------
    plant : a plant with input ``torque`` (N m) and output ``state`` (the lab state)
    params : RobotParams
    nonideal : Nonidealities, with at least one set
    """

    def __init__(self, plant, params, nonideal: Nonidealities):
        super().__init__()
        builder = DiagramBuilder()
        self.inner_plant = builder.AddNamedSystem("plant", plant)
        chain = builder.AddNamedSystem("nonidealities", nonideal_chain(params, nonideal))
        builder.Connect(chain.GetOutputPort("torque"), self.inner_plant.GetInputPort("torque"))
        builder.Connect(self.inner_plant.GetOutputPort("state"), chain.GetInputPort("state"))
        builder.ExportInput(chain.GetInputPort("torque"), "torque")
        for i in range(plant.num_output_ports()):
            port = plant.get_output_port(i)
            builder.ExportOutput(port, port.get_name())
        builder.ExportOutput(chain.GetOutputPort("torque"), "nonideal_torque")
        builder.BuildInto(self)
        self.set_name("nonideal_" + (plant.get_name() or "plant"))
        self.body_moves = getattr(plant, "body_moves", True)  # a stand's body is held

    def set_initial_state(self, context, state):
        """The lab's six states of the plant (the backlash starts mid-gap, at rest)."""
        try:  # this diagram's own context (inside another: an actuator around the nonidealities), or a root one
            self.ValidateContext(context)
            mine = context
        except RuntimeError:
            mine = self.GetMyMutableContextFromRoot(context)
        set_initial_state(self.inner_plant, self.GetMutableSubsystemContext(self.inner_plant, mine), state)
