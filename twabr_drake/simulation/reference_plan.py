"""The reference plan of one closed loop: a feasible step, a shaped reference, or a refusal.

:func:`plan_loop_reference` applies
:func:`twabr_drake.controllers.reference_shaping.plan_reference` to the
design of a :class:`~twabr_drake.simulation.closed_loop.LoopOptions` loop;
``twabr simulate`` and ``twabr run`` call it before any work starts. Pass the
plan's ``rates`` (``None`` for a step) as ``reference_rates`` to
``build_closed_loop`` / ``simulate_closed_loop`` / ``run_on_robot``.
"""

from __future__ import annotations

from twabr_drake.controllers.reference_shaping import DEFAULT_TILT_LIMIT, ReferencePlan, plan_reference
from twabr_drake.model.params import RobotParams
from twabr_drake.simulation.closed_loop import LoopOptions, design
from twabr_drake.simulation.pullout_check import check_pullout

# On the robot a step's nominal (unconstrained) peak torque may use this fraction of the limit,
# whatever the controller: the sensed state carries errors the simulation's has not (the
# complementary filter's tilt lags by about dv / (g tau) while the robot accelerates: 0.03 rad
# for 0.6 m/s at tau = 2 s), and a step that saturates leaves nothing to correct them with. The
# NXTway-GS's pole and observer steps (0.988 of the limit) and its MPC step (saturated, 0.29 rad
# of tilt) balance in simulation and fall on the robot's chain (tests/test_codegen.py).
ON_ROBOT_TORQUE_MARGIN = 0.9


def plan_loop_reference(params: RobotParams, options: LoopOptions, reference, tilt_limit: float = DEFAULT_TILT_LIMIT,
                        shape: bool = False, gains=None, on_robot: bool = False) -> ReferencePlan:
    """Check the step to ``reference`` (m, rad) for this loop; shape or refuse it.

    In simulation a controller that keeps the torque limit itself
    (``saturation_allowed``, MPC) is checked for its tilt only; ``on_robot``
    (``twabr run``, the generated controller) every controller's nominal peak
    torque must stay within :data:`ON_ROBOT_TORQUE_MARGIN` of the limit. A shaped
    reference also keeps the rates its registry entry allows (``reference_rates``:
    MPC's speed bound). ``gains``: the loop's ``Design`` if the caller has it
    (else designed here).
    """
    d = design(params, options) if gains is None else gains
    spec = options.spec
    # a controller that keeps the torque limit itself is checked for the tilt only (in
    # simulation); it may limit a shaped reference's rates (MPC: its speed bound)
    check_torque, max_rates = on_robot or not spec.saturation_allowed, spec.reference_rates(options.settings)
    margin = dict(step_torque_margin=ON_ROBOT_TORQUE_MARGIN) if on_robot else {}
    # the command's limit: the torque limit, or an actuator's (V_max, a stepper's max_acceleration)
    unit = "N m" if options.actuator is None else options.actuator.command_unit
    plan = plan_reference(d, reference, options.command_limit(params), tilt_limit, shape=shape,
                          check_torque=check_torque, max_rates=max_rates, unit=unit, **margin)
    # a stepper: the torque it must give against its pull-out curve (refused, or a slower ramp)
    return check_pullout(plan, d, params, options.actuator, shape, options.rotor)


def rates_of(plan: ReferencePlan):
    """``reference_rates`` for the loop: ``None`` for a step."""
    return None if plan.mode in ("step", "trajectory") else plan.rates


class TrajectoryPlan:
    """A reference trajectory from a file, followed as given (the step check and
    the shaping are for steps)."""

    mode = "trajectory"
    ramp_time = 0.0
    rates = None

    def __init__(self, path):
        self.path = path

    def describe(self) -> str:
        return f"reference: trajectory {self.path} (t, x_r, alpha_r), followed as given"
