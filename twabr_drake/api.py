"""The few functions of the public API (``import twabr_drake as tw``) that are not
another module's: loop options from files, and a robustness study in one call."""

from __future__ import annotations

from twabr_drake.controllers.control_section import load_gains, load_robot
from twabr_drake.controllers.options import LoopOptions, loop_options
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.model.robot_file import RobotConfig
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.executors import run_tasks


def options_from_files(robot: RobotConfig | str | None, controller: str | None = None, gains=None,
                       **wiring) -> LoopOptions:
    """``LoopOptions`` as ``twabr simulate --params ROBOT --gains GAINS`` builds them.

    Parameters
    ----------
    robot : a ``RobotConfig`` (``tw.load_robot``), a robot file's path, a packaged
        robot's name, or None (the packaged BalanceBug).
    controller : a registered controller's name; default: the gains file's, else
        the registry's default.
    gains : a gains file from ``twabr design --output`` (its ``control:`` section is
        put over the robot file's; refused for another robot or sample time).
    wiring : ``LoopOptions`` fields of the loop (``noise``, ``delay``, ``seed``,
        ``use_observer``, ``estimator``, ``rotor``; ``actuator`` and ``nonideal``: default the
        robot file's).
    """
    if not isinstance(robot, RobotConfig):
        robot = load_robot(robot)
    control = robot.control
    if gains is not None:
        made = load_gains(gains, robot)
        control = control.merged(made)
        controller = controller or made.controller
        rotor = (made.designed_for or {}).get("rotor")
        if rotor is not None:
            wiring.setdefault("rotor", rotor)
    if not robot.actuator.is_ideal_torque:  # designed on its command's model, its block in the loop
        wiring.setdefault("actuator", robot.actuator)
    wiring.setdefault("nonideal", Nonidealities.from_section(robot.actuator))  # deadband, backlash, friction
    # what the control: section leaves out is scaled to the robot (controllers/robot_defaults.py)
    wiring.setdefault("robot_params", robot.design_params)
    wiring.setdefault("tilt_limit", robot.link.tilt_limit)
    return loop_options(control, controller or DEFAULT_CONTROLLER, **wiring)


def robustness(nominal, options: LoopOptions, samples: int = 100, uncertainty: float = 0.2, seed: int = 0,
               reference=(0.0, 0.0), duration: float = 10.0, workers: int = 1) -> dict:
    """A Monte Carlo robustness study (``twabr robustness``): ``samples`` robots with
    masses, lengths, inertias and frictions scaled by U(1 - uncertainty, 1 + uncertainty),
    under ``options`` designed on ``nominal`` (``RobotParams``); returns the summary
    (``success_rate``, ``success_rate_ci95``, ``metrics``, ``drivers``, ...) and its ``rows``."""
    spec = rb.uniform_spec(uncertainty)
    config = rb.make_config(nominal, options, reference, duration)
    rows = run_tasks(rb.run_sample, config, rb.make_tasks(spec, samples, seed, nominal), workers=workers)
    summary = rb.summarize(rows, spec)
    summary["rows"] = rows
    return summary
