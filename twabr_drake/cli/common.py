"""What every ``twabr`` command shares: the parser, number flags, JSON output, and the
flags of the commands that close a loop (the robot file, its gains, the controller and
its settings' flags, from the registry), turned into ``LoopOptions``. Later wins:
robot file's ``control:`` < ``--gains FILE`` < flags.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys

import numpy as np

from twabr_drake.controllers.control_section import load_gains, load_robot
from twabr_drake.controllers.options import LOOP_SETTINGS, LoopOptions, loop_options
from twabr_drake.controllers.registry import all_controllers, controller_names, get_controller
from twabr_drake.controllers.settings import ControlSettings, field_specs
from twabr_drake.errors import InputError, closest, did_you_mean
from twabr_drake.numeric import COMPLEX, DECIMAL, parse_complex, parse_integer, parse_number
from twabr_drake.model.robot_file import POLE_KEYS
from twabr_drake.numeric import check_poles_nyquist

_NOT_FINITE_TEXT = re.compile(r"^[-+]?(inf|infinity|nan)$", re.IGNORECASE)  # refused by range, with its message
EXIT_BAD_INPUT = 2
EXIT_FAULT = 3
MAX_REF = 100.0  # m and rad, the largest |--ref-x| and |--ref-alpha|
MAX_WALL_TIME = 86400.0  # s, the longest real-time run or emulator life


# ``twabr simulate``: the robot fell over (|theta| > pi/2); the report is printed first.
EXIT_FELL = 4
# ``twabr simulate``: the loop did not settle within the run (the report first, then why on stderr).
EXIT_NOT_SETTLED = 5

# Arguments that are negative numbers, not options: -1, -.5, -1e-1, -2E+3, -inf, -nan, and
# comma-separated lists of (complex) numbers that start with one: -2,-3+1j,-3-1j (--poles).
_NUM = r"(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
_ELEMENT = rf"({_NUM}([-+]{_NUM}j)?|inf|infinity|nan)"
NEGATIVE_NUMBER = re.compile(rf"^-{_ELEMENT}(,[-+]?{_ELEMENT})*$", re.IGNORECASE)


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every flag's default in its help, unless the help already states it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False \
                or action.default == argparse.SUPPRESS or not action.option_strings:
            return text
        default = (",".join(map(str, action.default)) or "none") if isinstance(action.default, (list, tuple)) \
            else action.default
        return f"{text} (default: {default})".strip()


# Help of the flags that had none (by flag, the same meaning in every command).
FLAG_HELP = {
    "--params": "robot file (YAML), or a packaged robot's name such as nxtway_gs (default: the packaged BalanceBug)",
    "--equilibrium": "operating point: upright (theta = 0) or downward (theta = pi)",
    "--rotor": "rotor convention: lab (the lab's equations) or relative (rotor inertia on the body frame)",
    "--duration": "length of the run, s",
    "--ref-x": "distance reference x_r, m",
    "--ref-alpha": "heading reference alpha_r, rad",
    "--accel-noise": "accelerometer noise, standard deviation per sample, m/s^2",
    "--gyro-noise": "gyro noise, standard deviation per sample, rad/s",
    "--gyro-bias": "gyro bias on the pitch axis, rad/s",
    "--drop": "fault injection: probability that a sensor frame is not sent",
    "--corrupt": "fault injection: probability that one byte of a sensor frame is changed",
    "--latency": "fault injection: delay added to every sensor frame, s",
    "--disconnect-after": "fault injection: cut the link this long after the host's first frame, s",
    "--theta0": "initial tilt, rad (one value: a range is --theta0-range)",
    "--seed": "random seed",
    "--samples": "number of sampled robots",
    "--estimator": "observer gain: luenberger (pole placement) or kalman (steady state)",
    "--roa-tolerance": "bisection tolerance of the region of attraction, rad",
}

EXAMPLES = {
    "linearize": ["twabr linearize --json", "twabr linearize --params nxtway_gs --equilibrium downward"],
    "discretize": ["twabr discretize --Ts 0.005 --json"],
    "simulate": ["twabr simulate --controller observer --theta0 0.15 --ref-x 1 --ref-alpha 1.5708 --plot run.png",
                 "twabr simulate --params nxtway_gs --gains g.yaml --controller observer --ref-x 1 --json",
                 "twabr simulate --controller lqi --trajectory path.csv --log run.csv"],
    "design": ["twabr design --controller pole --poles -2,-3,-4,-5,-10,-14",
               "twabr design --params nxtway_gs --controller observer --auto --ref-x 1 --ref-alpha 1.5708 --output g.yaml"],
    "analyze": ["twabr analyze --controller observer --plot page.png", "twabr analyze --controller lqr --json"],
    "robot-emulator": ["twabr robot-emulator --listen 127.0.0.1:5555 --truth truth.csv",
                       "twabr robot-emulator --listen 127.0.0.1:5555 --lockstep --drop 0.1 --seed 1"],
    "run": ["twabr run --port socket://127.0.0.1:5555 --controller observer --duration 10 --log run.csv",
            "twabr run --port /dev/ttyUSB0 --gains g.yaml --realtime --json"],
    "robustness": ["twabr robustness --controller observer --samples 200 --uncertainty 0.2 --seed 1 --json",
                   "twabr robustness --samples 1 --controller lqr --roa"],
    "identify": ["twabr identify --log excite.csv --params balancebug --output my_robot.yaml --plot identify.png",
                 "twabr identify --log a.csv --log b.csv --json"],
    "check-robot": ["twabr check-robot --port /dev/ttyUSB0 --write-patched fixed.yaml",
                    "twabr robot-emulator --listen 127.0.0.1:5555 --lockstep --on-stand --invert-motor r "
                    "--truth stand.csv &",
                    "twabr check-robot --port socket://127.0.0.1:5555 --lockstep --watch-truth stand.csv --json"],
    "plot": ["twabr plot run.csv --output run.png", "twabr plot run.csv --compare sim.csv --output run_vs_sim.png"],
}


def finish_help(parser):
    """Help on every flag, and an examples section, for each sub-command."""
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        for action in sub._actions:
            if action.option_strings and not action.help:
                action.help = FLAG_HELP.get(action.option_strings[0], "")
        if name in EXAMPLES:
            sub.epilog = "examples:\n" + "\n".join(f"  {line}" for line in EXAMPLES[name])


class Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)
        # argparse's own pattern knows -1 and -0.5 only ("--theta0 -1e-1" was "expected one argument")
        self._negative_number_matcher = NEGATIVE_NUMBER

    def parse_args(self, args=None, namespace=None):
        """argparse's, with a "did you mean" for a misspelt flag (the sub-command's flags included)."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}{_flag_suggestion(extras, self._flags(parsed))}")
        return parsed

    def _flags(self, parsed) -> list:
        """The option strings of this parser and of the sub-command ``parsed`` chose."""
        flags = [f for action in self._actions for f in action.option_strings]
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                chosen = action.choices.get(getattr(parsed, action.dest, None) or "")
                flags += chosen._flags(parsed) if isinstance(chosen, Parser) else []
        return flags

    def error(self, message):
        choice = _INVALID_CHOICE.search(message)
        if choice and "did you mean" not in message:  # a misspelt sub-command or --controller name
            message += did_you_mean([choice.group(1)], re.findall(r"'([^']*)'", choice.group(2)))
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


_INVALID_CHOICE = re.compile(r"invalid choice: '([^']*)' \(choose from (.*)\)")


def _flag_suggestion(extras, flags) -> str:
    """"; did you mean '--ref-x'?" for the tokens of ``extras`` that look like misspelt flags."""
    words = [t.split("=", 1)[0] for t in extras if t.startswith("-") and not NEGATIVE_NUMBER.match(t)]
    by_name = {f.lstrip("-"): f for f in flags}  # compared without the dashes every flag shares
    pairs = [(w, closest(w.lstrip("-"), list(by_name))) for w in words]
    pairs = [(w, by_name[c]) for w, c in pairs if c is not None]
    if not pairs:
        return ""
    if len(words) == 1:
        return f"; did you mean {pairs[0][1]!r}?"
    return "; did you mean " + ", ".join(f"{c!r} for {w!r}" for w, c in pairs) + "?"


def finite_float(name, lo=None, lo_strict=False, hi=None):
    """A number flag (:func:`twabr_drake.numeric.parse_number`: plain decimal, no ``1_0``,
    finite, in [lo, hi]). Every number flag gives both ends (tests/test_input_guard.py)."""
    def parse(text):
        try:
            return parse_number(text, name, lo, hi, lo_open=lo_strict)
        except InputError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    return parse


def int_in_range(name, lo=1, hi=None):
    """An integer flag (decimal digits only: ``1_0`` is refused) in [lo, hi]."""
    def parse(text):
        try:
            return parse_integer(text, name, lo, hi if hi is not None else 2**63 - 1)
        except InputError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    return parse


def flag_at(text):
    name, sep, at = text.partition(":")
    value = float(at) if DECIMAL.match(at) else math.nan
    if not sep or name not in ("fell", "watchdog") or not 0 <= value <= MAX_WALL_TIME:
        raise argparse.ArgumentTypeError(f"--raise-flag must be NAME:T with NAME fell or watchdog and T >= 0 s, "
                                         f"got {text!r}")
    return name, value


def _to_json(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _finite_or_none(value):
    """Strict JSON has no NaN or infinity: such numbers become null."""
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_finite_or_none(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return None
    return value


def print_json(obj):
    print(json.dumps(_finite_or_none(obj), default=_to_json, allow_nan=False))


def format_matrix(name, M, row_names=None, col_names=None):
    M = np.atleast_2d(M)
    row_names = row_names or [""] * M.shape[0]
    col_names = col_names or [str(j) for j in range(M.shape[1])]
    width = max(12, *(len(c) + 2 for c in col_names))
    lines = [f"{name} =", " " * 11 + "".join(f"{c:>{width}}" for c in col_names)]
    for rn, row in zip(row_names, M):
        lines.append(f"{rn:>11}" + "".join(f"{v:>{width}.6g}" for v in row))
    return "\n".join(lines)


def warn_late_arrival(command, plan, duration):
    if plan.mode == "shaped" and plan.ramp_time > duration:
        sys.stderr.write(f"twabr {command}: warning: the shaped reference arrives at t = {plan.ramp_time:.3g} s, "
                         f"after the end of the run (--duration {duration:g})\n")


def meshcat_view(args, params):
    """(meshcat, visualize) for --meshcat / --animate: a Meshcat server if either
    is asked for, and a live view in the diagram with --meshcat."""
    if not (args.meshcat or getattr(args, "animate", None)):
        return None, None
    from twabr_drake.reporting.animation import live_visualizer, start_meshcat  # Meshcat: only when asked for

    meshcat = start_meshcat(args.meshcat_port)
    if not args.meshcat:
        return meshcat, None
    sys.stderr.write(f"twabr {args.command}: Meshcat at {meshcat.web_url()}\n")
    return meshcat, live_visualizer(meshcat, params, params.sample_time)


def keep_meshcat_open(args, meshcat):
    """With --meshcat from a terminal, keep the server up until Enter."""
    if args.meshcat and sys.stdin.isatty():
        input(f"Meshcat at {meshcat.web_url()}; press Enter to quit ")


def pair(name):
    def parse(text):
        items = text.split(",")
        if len(items) != 2 or not all(DECIMAL.match(v.strip()) or _NOT_FINITE_TEXT.match(v.strip()) for v in items):
            raise argparse.ArgumentTypeError(f"{name} must be two numbers X_R,ALPHA_R (m, rad), got {text!r}")
        a, b = (float(v) for v in items)
        if not all(math.isfinite(v) and abs(v) <= MAX_REF for v in (a, b)):
            raise argparse.ArgumentTypeError(f"{name} values must be finite and within +-{MAX_REF:g}, got {text!r}")
        return a, b
    return parse


# ---------------------------------------------------------------- the concepts every command shares
# One flag, one meaning, one default (tests/test_cli_consistency.py walks the parsers for it).

MAX_THETA0 = 1.5707  # rad, the largest |--theta0|: short of pi/2, where the robot lies on the floor
THETA0_DEFAULT = 0.0  # rad: every loop starts upright unless told
# A step that is not feasible is shaped (rate limited) unless --no-shape-reference: what the robot
# gets from `twabr run`, so `simulate` shows the same reference.
SHAPE_REFERENCE_DEFAULT = True


def add_theta0_arg(p, what="initial tilt of the run", default=THETA0_DEFAULT, lo=-MAX_THETA0, hi=MAX_THETA0):
    """``--theta0 RAD``: one initial tilt, rad (a range of them is ``--theta0-range A,B``)."""
    p.add_argument("--theta0", type=finite_float("--theta0", lo=lo, hi=hi), default=default, metavar="RAD",
                   help=f"{what}, rad (default: {default:g})")


def add_reference_args(p, what="", default=(0.0, 0.0)):
    """``--ref-x M`` and ``--ref-alpha RAD``: the reference [x_r, alpha_r] (a step from rest at [0, 0])."""
    tail = f" {what}" if what else ""
    p.add_argument("--ref-x", type=finite_float("--ref-x", lo=-MAX_REF, hi=MAX_REF), default=default[0],
                   metavar="M", help=f"distance reference x_r{tail}, m (default: {default[0]:g})")
    p.add_argument("--ref-alpha", type=finite_float("--ref-alpha", lo=-MAX_REF, hi=MAX_REF), default=default[1],
                   metavar="RAD", help=f"heading reference alpha_r{tail}, rad (default: {default[1]:g})")


def add_shaping_arg(p, what="rate-limit a reference step that is not feasible instead of refusing it"):
    """``--shape-reference`` / ``--no-shape-reference`` (default: on, :data:`SHAPE_REFERENCE_DEFAULT`)."""
    p.add_argument("--shape-reference", action=argparse.BooleanOptionalAction, default=SHAPE_REFERENCE_DEFAULT,
                   help=f"{what} (default: {'on' if SHAPE_REFERENCE_DEFAULT else 'off'}; "
                   f"--{'no-' if SHAPE_REFERENCE_DEFAULT else ''}shape-reference to turn it "
                   f"{'off' if SHAPE_REFERENCE_DEFAULT else 'on'})")


def add_meshcat_args(p, what="the robot"):
    p.add_argument("--meshcat", action="store_true", help=f"show {what} live in Meshcat (in real time)")
    p.add_argument("--meshcat-port", type=int_in_range("--meshcat-port", 1024, 65535), metavar="PORT",
                   help="Meshcat's port (default: the first free one from 7000)")


def tilt_pair(text, name="--theta0-range"):
    """A range of initial tilts A,B (rad), -MAX_THETA0 <= A <= B <= MAX_THETA0."""
    items = text.split(",")
    if len(items) != 2 or not all(DECIMAL.match(v.strip()) or _NOT_FINITE_TEXT.match(v.strip()) for v in items):
        raise argparse.ArgumentTypeError(f"{name} must be two numbers A,B (rad), got {text!r}")
    lo, hi = (float(v) for v in items)
    if not (math.isfinite(lo) and math.isfinite(hi) and -MAX_THETA0 <= lo <= hi <= MAX_THETA0):
        raise argparse.ArgumentTypeError(f"{name} needs {-MAX_THETA0:g} <= A <= B <= {MAX_THETA0:g} rad, "
                                         f"got {text!r}")
    return lo, hi


def tilt_value_or_pair(text):
    """``--theta0`` of ``robustness``: one tilt V (the range V,V), or the older range A,B."""
    if "," in text:
        return tilt_pair(text, "--theta0")
    value = finite_float("--theta0", lo=-MAX_THETA0, hi=MAX_THETA0)(text)
    return value, value


def controller_list(text):
    names = [n for n in text.split(",") if n]
    if not names or any(n not in controller_names() for n in names):
        raise argparse.ArgumentTypeError(f"--roa-controllers takes names from {','.join(controller_names())}, "
                                         f"got {text!r}")
    return names




# ---------------------------------------------------------------- loops: controller, gains, settings

def add_controller_arg(p, default, hardware=False, help=None, note=None):
    """``--controller``: the registry's names; by default the one a ``--gains`` file
    was designed for, else ``default`` (resolved by :func:`robot_control`)."""
    text = help or "; ".join(f"{n}: {get_controller(n).help}" for n in controller_names(hardware))
    p.add_argument("--controller", choices=controller_names(hardware), default=None,
                   help=f"{text}{f' ({note})' if note else ''} (default: the --gains file's controller, "
                   f"else {default})")
    p.set_defaults(controller_default=default, controller_hardware=hardware)


def setting_flags() -> dict:
    """Every settings field with a CLI flag, by flag (the controllers' and the estimator's
    observer poles), and the controllers whose settings have it."""
    flags = {}
    owned = [(t, None) for t in LOOP_SETTINGS] + [(s.settings, s.name) for s in all_controllers()]
    for settings_type, owner in owned:
        for f in field_specs(settings_type):
            if f.flag is None or (owner is None and f.key is None):
                continue
            entry = flags.setdefault(f.flag, (f, []))
            if owner is not None:
                entry[1].append(owner)
    return flags


def _flag_parser(field):
    def parse(text):
        if "_" in text:
            raise argparse.ArgumentTypeError(f"{field.flag} must be a number, got {text!r}")
        if field.choices:
            if text not in field.choices:
                raise argparse.ArgumentTypeError(f"{field.flag}: one of {list(field.choices)}, got {text!r}"
                                                 f"{did_you_mean([text], field.choices)}")
            return text
        if field.metavar and "," in field.metavar:
            items = [t.strip() for t in text.split(",") if t.strip()]
            n = int(re.search(r"(\d+)$", field.metavar).group(1)) if ".." in field.metavar \
                else field.metavar.count(",") + 1
            if len(items) != n:
                raise argparse.ArgumentTypeError(f"{field.flag} takes {n} comma-separated numbers, got {text!r}")
            values = [_number(t) for t in items]
            try:
                field.parse(field.flag, values)  # every number flag range-checked as it is parsed
            except ValueError as err:
                raise argparse.ArgumentTypeError(str(err)) from None
            return values
        try:
            value = int(text)
        except ValueError:
            value = _number(text)
        try:
            return field.parse(field.flag, value)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    return parse


def _flag_form(value) -> str:
    """A default as its flag takes it: numbers joined by commas (complex as -3+2j), a choice as it is."""
    if isinstance(value, (list, tuple)):
        return ",".join(_flag_form(v) for v in value)
    if isinstance(value, complex):
        return f"{value.real:g}{value.imag:+g}j"
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return f"{value:g}"
    return str(value)


def setting_default_text(field) -> str:
    """"default: the robot file's control: poles, else -2.5,-3.5,..." for a settings flag's help:
    the field's ``default_help``, else its default value in the flag's form."""
    value = field.default_help or _flag_form(field.dump(field.default))
    return f"default: control: {field.key} of --gains or the robot file, else {value}" if field.key \
        else f"default: {value}"


def _number(text):
    if DECIMAL.match(text):
        return float(text)
    if COMPLEX.match(text.replace(" ", "")):
        return parse_complex(text, "")
    return text  # not a number: the field says so


def add_design_args(p, rotor=True):
    """``--gains``, every settings flag of the registered controllers, ``--rotor``."""
    p.add_argument("--gains", metavar="FILE.yaml", help="a control: section from twabr design --output "
                   "(refused if designed for another robot or sample time)")
    for flag, (field, owners) in setting_flags().items():
        unit = f" ({field.unit})" if field.unit and field.unit not in field.help else ""
        where = f" [{', '.join(owners)}]" if owners else ""
        metavar = field.metavar or ("{" + ",".join(field.choices) + "}" if field.choices else None)
        p.add_argument(flag, dest=f"setting_{field.name}", type=_flag_parser(field), metavar=metavar,
                       default=None, help=f"{field.help}{unit}{where} ({setting_default_text(field)})")
    if rotor:
        p.add_argument("--rotor", choices=["lab", "relative"], default="lab",
                       help="rotor convention of the plant and the design model (default: lab)")


def flag_control(args) -> tuple[ControlSettings, dict]:
    """(ControlSettings of what the file-key flags set, {field: value} of the flag-only ones)."""
    values, only = {}, {}
    for flag, (field, owners) in setting_flags().items():
        value = getattr(args, f"setting_{field.name}", None)
        if value is None:
            continue
        if owners and getattr(args, "controller", None) not in owners:
            raise InputError(f"{flag} applies to the {' and '.join(owners)} controller{'s' * (len(owners) > 1)}, "
                             f"not {args.controller!r}")
        if field.key is None:
            only[field.name] = value
        else:
            values[field.key] = field.parse(flag, value)
    return ControlSettings(values), only


def robot_control(args):
    """(RobotConfig, ControlSettings): the robot file, with --gains and the flags over its control: section."""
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
    flags, only = flag_control(args)
    check_flag_poles(flags, robot.design_params.sample_time)
    args.flag_settings = only
    args.defaults_robot = robot  # what the control: section leaves out is scaled to this robot (command_options)
    args.robot_actuator = None if robot.actuator.is_ideal_torque else robot.actuator  # command_options' actuator
    return robot, control.merged(flags)


def check_flag_poles(flags: ControlSettings, sample_time: float) -> None:
    """``--poles`` and ``--observer-poles`` below the Nyquist frequency pi/Ts
    (:func:`twabr_drake.numeric.check_poles_nyquist`; the files' poles are checked as they load)."""
    for key in POLE_KEYS:
        poles = getattr(flags, key, None)
        if poles is not None:
            check_poles_nyquist(poles, sample_time, "--" + key.replace("_", "-"))


def command_options(args, control, **wiring) -> LoopOptions:
    """The loop options of ``args.controller`` from ``control`` (``robot_control``'s) and the
    flag-only settings, with the loop's wiring."""
    wiring.setdefault("actuator", getattr(args, "robot_actuator", None))  # the robot file's (robot_control)
    robot = getattr(args, "defaults_robot", None)
    scaled = {} if robot is None else {"robot_params": robot.design_params, "tilt_limit": robot.link.tilt_limit}
    return loop_options(control, args.controller, settings=getattr(args, "flag_settings", None), **scaled, **wiring)


def _resolve_controller(args, gains):
    """``args.controller``: the flag, else the gains file's controller, else the command's default.
    Gains designed for one controller and run with another get a note (pole and
    observer share theirs, so that can be meant)."""
    if not hasattr(args, "controller_default"):
        return
    designed = gains.controller if gains is not None else None
    if args.controller is None:
        args.controller = designed or args.controller_default
        choices = controller_names(args.controller_hardware)
        if args.controller not in choices:
            raise InputError(f"--gains {args.gains}: designed for --controller {args.controller}, which this command "
                             f"does not run (choices {list(choices)}); give --controller")
    elif designed is not None and designed != args.controller:
        sys.stderr.write(f"twabr: note: {args.gains} was designed for --controller {designed}; running "
                         f"{args.controller}\n")
