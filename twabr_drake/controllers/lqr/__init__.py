"""``lqr``: discrete LQR on the full state (Drake's ``DiscreteTimeLinearQuadraticRegulator``).

The weights (:class:`LqrSettings`: ``control: Q, R``, ``--Q``, ``--R``) are
also LQI's and MPC's; the loop's system is the shared ``PolePlacementController``.
"""

from twabr_drake.analysis.linear_design import reference_gain
from twabr_drake.controllers.lqr import tuning
from twabr_drake.controllers.lqr.design import DEFAULT_Q, DEFAULT_R, check_weights, design_lqr  # noqa: F401
from twabr_drake.controllers.lqr.settings import LqrSettings
from twabr_drake.controllers.pole import emit_law, make_system, state_feedback_block
from twabr_drake.controllers.registry import ControllerSpec, register


def design_gains(model, settings, options):
    K, _ = design_lqr(model.A_d, model.B_d, settings.Q, settings.R)
    return {"K": K, "N": reference_gain(model.A_d, model.B_d, K)}


SPEC = register(ControllerSpec(
    "lqr", "discrete LQR on the full state", LqrSettings, design_gains, make_system, tune=tuning.scaled,
    candidates=tuning.candidates, family=tuning.family, tiers=tuning.tiers, fast_block=state_feedback_block,
    linear_law=True, emit_c=emit_law))
