"""``observer``: pole placement acting on the Luenberger observer's estimate (lab Q4).

The same design and settings as ``pole``; the loop puts the estimator
(``twabr_drake.estimation.observer``) between the sensors and the controller.
"""

from twabr_drake.controllers import pole
from twabr_drake.controllers.registry import ControllerSpec, register

SPEC = register(ControllerSpec(
    "observer", "pole placement on the Luenberger observer's estimate (lab Q4)", pole.PoleSettings, pole.design_gains,
    pole.make_system, observed=True, tuning="poles", tune=pole.tuning.scaled, candidates=pole.tuning.candidates, family=pole.tuning.family,
    fast_block=pole.state_feedback_block, linear_law=True, emit_c=pole.emit_law,
    sos_reason="the loop with the observer has 12 states (plant and estimate); the 6-state SDP alone did not "
               "finish in 10 min on the 2-core machine"))
