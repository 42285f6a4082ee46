"""The ``twabr`` command line behind :func:`twabr_drake.cli.main` (which imports this module
with a Ctrl-C during the imports made an exit 130 of one line): the parser of every command
(one module per command, the shared flags in :mod:`twabr_drake.cli.common`) and the exit codes.

Every sub-command takes ``--params FILE`` (default: the packaged BalanceBug) and
prints a readable report, or one JSON object on stdout with ``--json``. Bad
input is one line on stderr and exit code 2; Ctrl-C at any moment exit code 130
and one line.
"""

from __future__ import annotations

import os
import sys

from twabr_drake.cli import analyze, codegen, design, emulator, identify, linear, plot, robustness, run, simulate
from twabr_drake.cli import check_robot
from twabr_drake.cli.common import (EXIT_BAD_INPUT, EXIT_FAULT, EXIT_FELL, Parser, finish_help,  # noqa: F401
                                    print_json)
from twabr_drake.errors import InputError, interrupted
from twabr_drake.io_paths import check_output_paths
from twabr_drake import __version__

cmd_linearize = linear.cmd_linearize
cmd_discretize = linear.cmd_discretize
cmd_simulate = simulate.cmd_simulate
cmd_design = design.run_design
cmd_analyze = analyze.run_analyze
cmd_robot_emulator = emulator.cmd_robot_emulator
cmd_run = run.cmd_run
cmd_robustness = robustness.cmd_robustness
cmd_codegen = codegen.cmd_codegen
cmd_identify = identify.cmd_identify
cmd_plot = plot.cmd_plot
cmd_check_robot = check_robot.cmd_check_robot


def build_parser():
    parser = Parser(prog="twabr", description="Two-wheeled auto-balancing robot with Drake")
    parser.add_argument("--version", action="version", version=f"twabr-drake {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=Parser)
    # the package's names are looked up here, at build time (so a test may replace one: twabr_drake.cli.cmd_run)
    module = sys.modules["twabr_drake.cli"]
    linear.add_parsers(sub, module.cmd_linearize, module.cmd_discretize)
    simulate.add_parser(sub, module.cmd_simulate)
    design.add_parser(sub, module.cmd_design)
    analyze.add_parser(sub, module.cmd_analyze)
    emulator.add_parser(sub, module.cmd_robot_emulator)
    run.add_parser(sub, module.cmd_run)
    robustness.add_parser(sub, module.cmd_robustness)
    codegen.add_parser(sub, module.cmd_codegen)
    identify.add_parser(sub, module.cmd_identify)
    plot.add_parser(sub, module.cmd_plot)
    check_robot.add_parser(sub, module.cmd_check_robot)
    finish_help(parser)
    return parser


EXIT_INTERRUPTED = 130  # 128 + SIGINT, as a shell reports a program Ctrl-C ended


def main(argv=None):
    command = "twabr"
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        command = f"twabr {args.command}"
        check_output_paths(args)  # before any work: a bad --plot/--log/--truth fails at once
        return args.func(args)
    except InputError as err:  # any other exception is a bug: its traceback shows
        sys.stderr.write(f"{command}: error: {err}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        sys.stderr.write(f"{command}: interrupted\n")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader left (| head): no traceback, and none at exit either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except Exception as err:  # a bug: say so, then the traceback (raised on: a test sees it, Python exits 1)
        if interrupted(err):  # Ctrl-C inside a lazy import (design --auto, identify, codegen load more on demand)
            sys.stderr.write(f"{command}: interrupted\n")
            return EXIT_INTERRUPTED
        sys.stderr.write(f"{command}: internal error: this is a bug of twabr-drake, not in your input; "
                         "please report it with the command line and the traceback below\n")
        raise
