"""The flags every command that closes a loop shares: the robot file, its gains, and
the design choices (``--gains``, ``--poles``, ``--observer-poles``, ``--Q``, ``--R``,
``--rotor``), turned into ``LoopOptions``. Later flags win: robot file's
``control:`` < ``--gains FILE`` < ``--poles`` etc.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import argparse


def _list(name, n):
    def parse(text):
        items = [t.strip() for t in text.split(",") if t.strip()]
        if len(items) != n:
            raise argparse.ArgumentTypeError(f"{name} takes {n} comma-separated numbers, got {text!r}")
        return items
    return parse


def add_controller_arg(p, default, hardware=False, help=None, note=None):
    """``--controller``: the registry's names; by default the one a ``--gains`` file
    was designed for, else ``default`` (resolved by :func:`robot_control`)."""
    from twabr_drake.controllers.registry import controller_names, get_controller

    text = help or "; ".join(f"{n}: {get_controller(n).help}" for n in controller_names(hardware))
    p.add_argument("--controller", choices=controller_names(hardware), default=None,
                   help=f"{text}{f' ({note})' if note else ''} (default: the --gains file's controller, "
                   f"else {default})")
    p.set_defaults(controller_default=default, controller_hardware=hardware)


def add_design_args(p, rotor=True):
    p.add_argument("--gains", metavar="FILE.yaml", help="a control: section from twabr design --output "
                   "(refused if designed for another robot or sample time)")
    p.add_argument("--poles", type=_list("--poles", 6), metavar="P1,..,P6",
                   help="continuous state-feedback poles, 1/s (complex as -3+2j; default: the robot file's, "
                   "else DEFAULT_POLES)")
    p.add_argument("--observer-poles", type=_list("--observer-poles", 6), metavar="P1,..,P6",
                   help="continuous observer poles, 1/s (default: the robot file's, else DEFAULT_OBSERVER_POLES)")
    p.add_argument("--Q", type=_list("--Q", 6), metavar="q1,..,q6", help="diagonal state weights of lqr, lqi, mpc")
    p.add_argument("--R", type=_list("--R", 2), metavar="r1,r2", help="diagonal input weights of lqr, lqi, mpc")
    p.add_argument("--feedforward", choices=["none", "lab"], default=None,
                   help="lqi's reference feedforward: none (the reference acts through the integrator only: no "
                   "torque kick) or lab (N of the lab's eq. 26: faster, the step's torque at once; default: the "
                   "robot file's, else none)")
    if rotor:
        p.add_argument("--rotor", choices=["lab", "relative"], default="lab",
                       help="rotor convention of the plant and the design model (default: lab)")


def flag_control(args):
    """A ControlSettings of what the design flags set."""
    from twabr_drake.model.settings import ControlSettings

    data = {}
    for flag, key in (("poles", "poles"), ("observer_poles", "observer_poles"), ("Q", "Q"), ("R", "R")):
        value = getattr(args, flag, None)
        if value is not None:
            data[key] = [_number(v) for v in value]
    if getattr(args, "feedforward", None) is not None:
        data["feedforward"] = args.feedforward
    try:
        return ControlSettings.from_dict(data, section="flags")
    except ValueError as err:
        raise InputError(str(err).replace("flags.", "--").replace("observer_poles", "observer-poles")) from None


def _number(text):
    try:
        return float(text)
    except ValueError:
        return text  # complex, validated by ControlSettings


def robot_control(args):
    """(RobotConfig, ControlSettings): the robot file, with --gains and the flags over its control: section."""
    from twabr_drake.model.robot_file import load_gains, load_robot

    robot = load_robot(getattr(args, "params", None))
    control = robot.control
    gains = load_gains(args.gains, robot) if getattr(args, "gains", None) else None
    if gains is not None:
        control = control.merged(gains)
    _resolve_controller(args, gains)
    rotor = (control.designed_for or {}).get("rotor")
    if rotor is not None and getattr(args, "rotor", rotor) != rotor:
        where = f"--gains {args.gains}" if gains is not None else f"{robot.source} (control:)"
        raise InputError(f"{where}: designed with --rotor {rotor}, not {args.rotor}: give --rotor {rotor} or "
                         "design again")
    return robot, control.merged(flag_control(args))


def _resolve_controller(args, gains):
    """``args.controller``: the flag, else the gains file's controller, else the command's default.
    Gains designed for one controller and run with another get a note (pole and
    observer share theirs, so that can be meant)."""
    import sys

    if not hasattr(args, "controller_default"):
        return
    designed = gains.controller if gains is not None else None
    if args.controller is None:
        args.controller = designed or args.controller_default
        from twabr_drake.controllers.registry import controller_names

        choices = controller_names(args.controller_hardware)
        if args.controller not in choices:
            raise InputError(f"--gains {args.gains}: designed for --controller {args.controller}, which this command "
                             f"does not run (choices {list(choices)}); give --controller")
    elif designed is not None and designed != args.controller:
        sys.stderr.write(f"twabr: note: {args.gains} was designed for --controller {designed}; running "
                         f"{args.controller}\n")


def loop_options(control, controller, **wiring):
    """LoopOptions of ``controller`` with the design choices of ``control``
    (a ControlSettings) and the loop's wiring (noise, delay, seed, ...)."""
    import numpy as np

    from twabr_drake.controllers.options import LoopOptions

    kw = {}
    if control.poles is not None:
        kw["poles"] = control.poles
    if control.observer_poles is not None:
        kw["observer_poles"] = control.observer_poles
    if control.Q_i is not None:
        kw["Q_i"] = np.diag(control.Q_i)
    if control.feedforward is not None:
        kw["feedforward"] = control.feedforward
    mpc = {**control.mpc, **wiring.pop("mpc", {})}
    if control.Q is not None:
        mpc["Q"] = np.diag(control.Q)
    if control.R is not None:
        mpc["R"] = np.diag(control.R)
    return LoopOptions(controller=controller, mpc=mpc, **kw, **wiring)
