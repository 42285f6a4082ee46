"""``twabr check-robot``: the bring-up sequence on a stand (hardware/check_robot.py).

Exit code: 0 every check passed; 1 a check failed (the patch is printed; a failure with
no patch says what to change by hand); 3 the sequence stopped early (not on a stand, a
robot flag, the link; zero torque and DISARM sent); 2 bad input; 128 + the signal number
when stopped by Ctrl-C (SIGINT), SIGTERM or SIGHUP (zero torque and DISARM sent).
"""

from __future__ import annotations

import io
import os
import signal
import sys

import yaml

from twabr_drake.cli.common import EXIT_FAULT, print_json
from twabr_drake.controllers.design import design
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
from twabr_drake.errors import InputError
from twabr_drake.hardware.latency import delay_tolerance
from twabr_drake.hardware.run import run_options
from twabr_drake.hardware.check_robot import TruthWatcher, ask_person, check_robot
from twabr_drake.hardware.driver import V1_LATENCY_TEXT, HardwareDriver
from twabr_drake.hardware.wiring_faults import Wiring
from twabr_drake.io_paths import check_output_path
from twabr_drake.model.params import packaged_params_path
from twabr_drake.model.robot_file import _resolve, load_robot
from twabr_drake.model.yaml_input import read_text, read_yaml

EXIT_CHECK_FAILED = 1
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)


class _Stop(BaseException):
    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def cmd_check_robot(args):
    robot = load_robot(args.params)
    params = robot.params
    wiring = Wiring.from_robot(robot)
    say = (lambda line: print(line, file=sys.stderr, flush=True)) if args.json else \
        (lambda line: print(line, flush=True))
    if args.write_patched:
        check_output_path(args.write_patched, "--write-patched")  # before anything moves
    if args.watch_truth:
        if not os.path.isfile(args.watch_truth):
            raise InputError(f"--watch-truth {args.watch_truth!r} is not a file: give the robot-emulator's --truth "
                             "file (it writes it when it starts)")
        observe = TruthWatcher(args.watch_truth, params)
    elif sys.stdin is None or sys.stdin.closed:
        raise InputError("check-robot asks which wheel turned: it needs a terminal on stdin, or --watch-truth")
    else:
        observe = ask_person(lambda prompt: _ask(prompt, say), say)
    path = _resolve(args.params)
    if args.write_patched:
        read_yaml(path, "parameter file")  # read before anything moves: a bad file is an error now
        original = read_text(path, "parameter file")
    delay_limit = _delay_limit(robot)
    if driver_v1_note(args):
        say(f"check-robot: {driver_v1_note(args)}")
    driver = HardwareDriver(args.port, params, link=robot.link, lockstep=args.lockstep, wiring=wiring,
                            command_limit=robot.actuator.command_limit(params), allow_v1=args.allow_v1)

    def stop(signum, frame):
        raise _Stop(signum)

    previous = {s: signal.signal(s, stop) for s in STOP_SIGNALS}
    say(f"check-robot: {robot.source} on {args.port} ({'lockstep' if args.lockstep else 'real time'}); "
        f"wiring keys applied: {_describe(wiring)}; Ctrl-C stops (zero torque, DISARM)")
    try:
        report = check_robot(driver, params, wiring, robot.sensors.counts_per_rev, observe, say, robot.actuator,
                             delay_limit)
    except (KeyboardInterrupt, _Stop) as err:
        signum = err.signum if isinstance(err, _Stop) else signal.SIGINT
        sys.stderr.write(f"check-robot: stopped by {signal.Signals(signum).name}; zero torque sent, robot disarmed\n")
        return 128 + signum
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
    if args.json:
        print_json(report.as_json())
    else:
        for check in report.checks:
            print(f"check-robot: {check.line()}")
        if report.patch:
            print("check-robot: robot-file patch (merge into " + robot.source + "):")
            print(yaml.safe_dump(report.patch, default_flow_style=None, sort_keys=True).rstrip())
        print(f"check-robot: faults: {', '.join(report.faults) if report.faults else 'none'}")
    if args.write_patched:
        if report.aborted:
            say("check-robot: --write-patched: not written, the sequence stopped early")
        else:
            text = patched_text(original, report.patch, path.name)
            with open(args.write_patched, "w") as f:
                f.write(text)
            say(f"check-robot: wrote the patched robot file {args.write_patched}")
    if report.aborted:
        return EXIT_FAULT
    return 0 if report.passed else EXIT_CHECK_FAILED


def driver_v1_note(args) -> str | None:
    """The one line --allow-v1 gives (said before the robot is known to speak v1 or v2)."""
    if not args.allow_v1:
        return None
    return f"--allow-v1: a robot that speaks protocol version 1 is armed; {V1_LATENCY_TEXT}"


PATCHED_HEADER = "# {name} with the patch of twabr check-robot (its comments and layout kept)\n"


def patched_text(original: str, patch: dict, name: str) -> str:
    """The robot file's text with the patch's keys set, by a round-trip YAML library (ruamel.yaml):
    every comment, the key order, the quoting and the flow style of the original are kept; a new
    list is written in flow style ([a, b, c]), as a robot file writes its vectors."""
    from ruamel.yaml import YAML  # start-up: --write-patched only
    from ruamel.yaml.comments import CommentedMap, CommentedSeq  # start-up: --write-patched only

    rt = YAML()  # round trip
    rt.preserve_quotes = True
    rt.width = 4096  # no new line breaks in long lines
    doc = rt.load(original)

    def node(value):
        if isinstance(value, (list, tuple)):
            seq = CommentedSeq(node(v) for v in value)
            seq.fa.set_flow_style()
            return seq
        if isinstance(value, dict):
            out = CommentedMap()
            for k, v in value.items():
                out[k] = node(v)
            return out
        return value

    for section, keys in patch.items():
        if not isinstance(doc.get(section), dict):
            doc[section] = CommentedMap()
        for key, value in keys.items():
            doc[section][key] = node(value)
    stream = io.StringIO()
    rt.dump(doc, stream)
    header = PATCHED_HEADER.format(name=name)
    return stream.getvalue() if original.startswith(header) else header + stream.getvalue()


def _delay_limit(robot):
    """(s, why): the loop delay the default controller's design tolerates (what twabr run accepts by default;
    it judges the controller it runs)."""
    options = run_options(DEFAULT_CONTROLLER, robot.params, LoopOptions(DEFAULT_CONTROLLER, actuator=robot.actuator))
    tolerance = delay_tolerance(design(robot.params, options))
    return tolerance.limit_s, tolerance.describe(DEFAULT_CONTROLLER)


def _ask(prompt, say):
    try:
        return input(prompt)
    except EOFError:
        raise InputError("check-robot: stdin ended before the wheel question was answered (use --watch-truth with "
                         "the emulator)") from None


def _describe(wiring: Wiring) -> str:
    given = {k: v for k, v in vars(wiring).items() if v != getattr(Wiring(), k)}
    return ", ".join(f"{k} = {v}" for k, v in given.items()) or "none"


def add_parser(sub, func):
    p = sub.add_parser("check-robot", help="first power-on: the bring-up sequence on a stand (signs, wiring, IMU, "
                       "deadband, link), PASS/FAIL and the robot-file patch",
                       description="exit codes: 0 every check passed, 1 a check failed (the patch is printed),\n"
                       "2 bad input, 3 stopped early (not on a stand, a robot flag, the link; zero torque\n"
                       "and DISARM sent), 130 Ctrl-C (143 SIGTERM, 129 SIGHUP)")
    p.add_argument("--port", required=True, metavar="URL", help="pyserial URL: /dev/ttyUSB0, socket://HOST:PORT")
    p.add_argument("--params", metavar="FILE", help=f"robot file (default {packaged_params_path().name})")
    p.add_argument("--json", action="store_true", help="print one JSON object: checks (name, passed, measured, "
                   "expected, unit, note, fault, patch), patch, faults, passed, aborted")
    p.add_argument("--lockstep", action="store_true",
                   help="one control period per exchanged frame, no wall clock (with robot-emulator --lockstep)")
    p.add_argument("--watch-truth", metavar="FILE.csv", help="see the wheels through an emulator's --truth file "
                   "instead of asking which wheel turned (tests, demos)")
    p.add_argument("--write-patched", metavar="FILE", help="write the robot file with the patch merged in (its "
                   "comments and layout kept)")
    p.add_argument("--allow-v1", action="store_true", help="arm a robot that speaks protocol version 1 only (no "
                   "ack echo: its latency cannot be measured); without it such a robot is not armed")
    p.set_defaults(func=func)
