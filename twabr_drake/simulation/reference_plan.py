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


def plan_loop_reference(params: RobotParams, options: LoopOptions, reference, tilt_limit: float = DEFAULT_TILT_LIMIT,
                        shape: bool = False, gains=None) -> ReferencePlan:
    """Check the step to ``reference`` (m, rad) for this loop; shape or refuse it.

    A controller that keeps the torque limit itself (``saturation_allowed``, MPC)
    is checked for its tilt only; a shaped reference also keeps the rates its
    registry entry allows (``reference_rates``: MPC's speed bound).
    ``gains``: the loop's ``Design`` if the caller has it (else designed here).
    """
    d = design(params, options) if gains is None else gains
    spec = options.spec
    # a controller that keeps the torque limit itself is checked for the tilt only; it may
    # limit a shaped reference's rates (MPC: its speed bound)
    check_torque, max_rates = not spec.saturation_allowed, spec.reference_rates(options.settings)
    # the command's limit: the torque limit, or an actuator's (V_max, a stepper's max_acceleration)
    unit = "N m" if options.actuator is None else options.actuator.command_unit
    plan = plan_reference(d, reference, options.command_limit(params), tilt_limit, shape=shape,
                          check_torque=check_torque, max_rates=max_rates, unit=unit)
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
