"""``pole``: pole placement on the full state (lab Q3).

:func:`design_pole_placement` gives K (eq. 22) and N (eq. 26); the loop's
system is the shared ``PolePlacementController``; :class:`PoleSettings` holds
the poles (``control: poles``, ``--poles``).
"""

from twabr_drake.analysis.linear_design import (NUM_REFERENCES, check_continuous_poles,  # noqa: F401
                                                discrete_poles, place_discrete, placement_error, reference_gain,
                                                tracking_output_matrix)
from twabr_drake.controllers.pole import tuning
from twabr_drake.controllers.pole.codegen import emit_law
from twabr_drake.controllers.pole.design import design_pole_placement
from twabr_drake.controllers.pole.fast import state_feedback_block
from twabr_drake.controllers.pole.settings import DEFAULT_POLES, PoleSettings
from twabr_drake.controllers.registry import ControllerSpec, register
from twabr_drake.controllers.state_feedback import PolePlacementController
from twabr_drake.estimation.observer import DEFAULT_OBSERVER_POLES  # noqa: F401  (the lab's Q3/Q4 pair)


def design_gains(model, settings, options):
    K, N = design_pole_placement(model.A_d, model.B_d, model.Ts, settings.poles)
    return {"K": K, "N": N}


def make_system(params, design, options):
    return PolePlacementController(design.K, design.N, design.Ts)


SPEC = register(ControllerSpec(
    "pole", "pole placement on the full state (lab Q3)", PoleSettings, design_gains, make_system,
    observed_on_robot=False, tuning="poles", tune=tuning.scaled, candidates=tuning.candidates, family=tuning.family,
    fast_block=state_feedback_block, linear_law=True, emit_c=emit_law,
    sos_reason="pole placement's K acts unequally on the two wheels, so a tilt excites the yaw: the pitch-plane "
               "(4-state) model is not exact, and the 6-state SDP did not finish in 10 min on the 2-core machine"))
