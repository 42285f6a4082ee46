"""The project's controllers in the registry: pole, observer, lqr, lqi, mpc."""

from __future__ import annotations

import numpy as np

from twabr_drake.controllers.registry import ControllerSpec, register


def _pole_placement(model, options):
    from twabr_drake.controllers.pole_placement import design_pole_placement

    K, N = design_pole_placement(model.A_d, model.B_d, model.Ts, options.poles)
    return {"K": K, "N": N}


def _lqr(model, options):
    from twabr_drake.controllers.lqr import DEFAULT_Q, DEFAULT_R, design_lqr
    from twabr_drake.controllers.pole_placement import reference_gain

    # MPC's unconstrained solution is this LQR (same weights, Riccati terminal cost).
    K, _ = design_lqr(model.A_d, model.B_d, options.mpc.get("Q", DEFAULT_Q), options.mpc.get("R", DEFAULT_R))
    return {"K": K, "N": reference_gain(model.A_d, model.B_d, K)}


def _state_feedback(params, design, options):
    from twabr_drake.controllers.pole_placement_controller import PolePlacementController

    return PolePlacementController(design.K, design.N, design.Ts)


def _mpc(params, design, options):
    from twabr_drake.controllers.mpc_controller import make_mpc_controller

    return make_mpc_controller(params, design, options.mpc)


register(ControllerSpec("pole", _pole_placement, _state_feedback, "pole placement on the full state (lab Q3)",
                        tuning="poles"))
register(ControllerSpec("observer", _pole_placement, _state_feedback,
                        "pole placement on the Luenberger observer's estimate (lab Q4)", observed=True, tuning="poles"))
register(ControllerSpec("lqr", _lqr, _state_feedback, "discrete LQR on the full state"))


def _lqi(model, options):
    from twabr_drake.controllers.lqi import DEFAULT_Q_I, design_lqi
    from twabr_drake.controllers.lqr import DEFAULT_Q, DEFAULT_R
    from twabr_drake.controllers.pole_placement import reference_gain

    Q_i = DEFAULT_Q_I if options.Q_i is None else options.Q_i
    K_x, K_i = design_lqi(model.A_d, model.B_d, model.C_track, model.Ts, options.mpc.get("Q", DEFAULT_Q),
                          options.mpc.get("R", DEFAULT_R), Q_i)
    # "none": the reference acts through the integrator only (no torque kick at a step);
    # "lab": the lab's N on top of the integral action (faster steps; zero steady error anyway)
    N = reference_gain(model.A_d, model.B_d, K_x) if options.feedforward == "lab" else np.zeros((K_x.shape[0], 2))
    return {"K": K_x, "N": N, "K_i": K_i}


def _lqi_system(params, design, options):
    from twabr_drake.controllers.lqi import LqiController

    return LqiController(design.K, design.K_i, design.Ts, N=design.N, torque_limit=params.torque_limit)


register(ControllerSpec("lqi", _lqi, _lqi_system,
                        "LQR servo with integral action on [x, alpha]: no steady error under a constant disturbance",
                        feedforward_choice=True))


register(ControllerSpec("mpc", _lqr, _mpc, "constrained linear MPC solved by OSQP every sample",
                        saturation_allowed=True))
