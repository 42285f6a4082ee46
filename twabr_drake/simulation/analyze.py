"""The designed loop analyzed, with the nonlinear plant's response to the same step.

``analyze_closed_loop`` designs the loop of ``LoopOptions``, simulates the
nonlinear plant (torque limit included) for the step, and hands both to
:func:`twabr_drake.analysis.report.analyze`.
"""

from __future__ import annotations

from twabr_drake.analysis.linearize import linearize
from twabr_drake.analysis.report import DEFAULT_DURATION, DEFAULT_REFERENCE, Analysis, analyze
from twabr_drake.model.params import RobotParams, load_params
from twabr_drake.simulation.closed_loop import LoopOptions, design, simulate_closed_loop
from twabr_drake.simulation.fast_loop import simulate_fast_loop


def analyze_closed_loop(params: RobotParams | None = None, options: LoopOptions = LoopOptions(),
                        reference=DEFAULT_REFERENCE, duration: float = DEFAULT_DURATION,
                        nonlinear: bool = True) -> Analysis:
    """Poles, margins and steps of the loop ``options`` designs for ``params``.

    With ``nonlinear``, the nonlinear closed loop (for ``mpc`` the constrained
    MPC) is simulated from rest for ``reference`` over ``duration`` seconds.
    """
    params = params if params is not None else load_params()
    A, _ = linearize(params, "upright", options.rotor, options.actuator)
    gains = design(params, options)
    response = None
    # the all-C++ loop: the same run, 10x sooner (its plant takes the torque: not with an actuator's command,
    # nonidealities or a deadband compensation)
    if nonlinear and options.spec.fast_block is not None and not options.python_loop_only:
        run = simulate_fast_loop(params, gains, options.controller, 0.0, reference, duration, options.noise,
                                 options.delay, options.seed, options.use_observer, rotor=options.rotor)
        response = (run.t, run.state, run.metrics["fell"])
    elif nonlinear:
        run = simulate_closed_loop(params, options, 0.0, reference, duration, gains=gains)
        response = (run.t, run.logs["state"], run.metrics["fell"])
    analysis = analyze(gains, A, reference=reference, duration=duration, nonlinear=response)
    analysis.report = {"controller": options.controller, **analysis.report}
    return analysis
