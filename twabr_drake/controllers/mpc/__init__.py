"""``mpc``: constrained linear MPC (lab eqs 31-36), solved every sample.

:class:`MpcProblem` (the QP on ``MathematicalProgram``/OSQP, updated in place),
:class:`MpcController` (the Drake system), :class:`MpcSettings` (its typed
settings: ``control: Q, R, mpc: {horizon, theta_max, v_max, slack_weight}``,
``--horizon``, ``--backend``). Its unconstrained solution is the LQR of the
same weights (the design's K, used as fallback and for analysis).
"""

import dataclasses
import math

from twabr_drake.controllers.lqr import design_gains as lqr_gains  # unconstrained, MPC is the LQR of its weights
from twabr_drake.controllers.lqr import tuning
from twabr_drake.controllers.mpc import codegen
from twabr_drake.controllers.mpc.problem import (BACKENDS, INITIAL_STATE, MAX_HORIZON, STATUS_FAILED,  # noqa: F401
                                                 STATUS_INACCURATE, STATUS_SOLVED, STATUS_TIMEOUT, MpcProblem,
                                                 MpcSolution, MpcSettings, _qp_matrices, make_problem,
                                                 reference_state, settings_from_dict)
from twabr_drake.controllers.mpc.system import (FALLBACK, HISTORY_SAMPLES, STATUS, STATUS_NAMES,  # noqa: F401
                                                MpcController, make_mpc_controller)
from twabr_drake.controllers.reference_shaping import SHAPING_MARGIN
from twabr_drake.controllers.registry import ControllerSpec, register

DEFAULT_ROBOT_HORIZON = 20  # samples, on the robot


def make_system(params, design, options):
    return make_mpc_controller(params, design, options.settings, options.rotor, actuator=options.actuator)


def on_robot(options, params, lockstep):
    """Solve within half a period on the robot (no limit in lockstep, where no wall
    clock may change the result)."""
    if lockstep:
        return options
    return dataclasses.replace(options, settings=dataclasses.replace(options.settings,
                                                                     time_limit=0.5 * params.sample_time))


def reference_rates(settings):
    """A shaped reference stays below SHAPING_MARGIN times the speed bound v_max (the MPC
    predicts a reference at rest; chasing a faster one it overshoots)."""
    return (SHAPING_MARGIN * settings.v_max, math.inf)


def candidates(params, options, fixed=()):
    return [options], tuning.SCALES


SPEC = register(ControllerSpec(
    "mpc", "constrained linear MPC solved every sample (DAQP, or OSQP)", MpcSettings, lqr_gains, make_system,
    on_robot=on_robot, tune=tuning.scaled, candidates=candidates, tiers=tuning.tiers, saturation_allowed=True,
    reference_rates=reference_rates,
    sos_reason="the MPC law is the solution of a constrained QP (piecewise affine), not a polynomial",
    emit_c=codegen.emit_law))
