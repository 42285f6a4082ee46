"""``lqi``: LQR servo with integral action on [x, alpha]: no steady error under a
constant disturbance. :func:`design_lqi` (the gains), :class:`LqiController`
(the system, with anti-windup), :class:`LqiSettings` (``Q``, ``R``, ``Q_i``,
``feedforward``)."""

import dataclasses

import numpy as np

from twabr_drake.analysis.linear_design import reference_gain
from twabr_drake.controllers.lqi.codegen import emit_law
from twabr_drake.controllers.lqi.design import DEFAULT_Q_I, augmented_model, design_lqi  # noqa: F401
from twabr_drake.controllers.lqi.settings import FEEDFORWARDS, LqiSettings
from twabr_drake.controllers.lqi.system import LqiController
from twabr_drake.controllers.lqr import tuning
from twabr_drake.controllers.lqr.design import DEFAULT_Q, DEFAULT_R  # noqa: F401
from twabr_drake.controllers.registry import ControllerSpec, register


def design_gains(model, settings, options):
    K_x, K_i = design_lqi(model.A_d, model.B_d, model.C_track, model.Ts, settings.Q, settings.R, settings.Q_i)
    # "none": the reference acts through the integrator only (no torque kick at a step);
    # "lab": the lab's N on top of the integral action (faster steps; zero steady error anyway)
    N = reference_gain(model.A_d, model.B_d, K_x) if settings.feedforward == "lab" \
        else np.zeros((K_x.shape[0], 2))
    return {"K": K_x, "N": N, "K_i": K_i}


def make_system(params, design, options):
    return LqiController(design.K, design.K_i, design.Ts, N=design.N, torque_limit=options.command_limit(params))


def candidates(params, options, fixed=()):
    """LQR's heading ratios, each with both reference feedforwards (unless fixed)."""
    bases, scales = tuning.candidates(params, options, fixed)
    feedforwards = (options.settings.feedforward,) if "feedforward" in fixed else FEEDFORWARDS
    return [dataclasses.replace(b, settings=dataclasses.replace(b.settings, feedforward=f))
            for f in feedforwards for b in bases], scales


def family(options) -> tuple:
    return tuning.family(options) + (options.settings.feedforward,)


SPEC = register(ControllerSpec(
    "lqi", "LQR servo with integral action on [x, alpha]: no steady error under a constant disturbance",
    LqiSettings, design_gains, make_system, tune=tuning.scaled, candidates=candidates, family=family,
    tiers=tuning.tiers, fallback_tiers=tuning.integral_tiers,
    linear_law=True, emit_c=emit_law))
