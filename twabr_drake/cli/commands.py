"""The ``twabr`` command line: one module per command, the shared flags in
:mod:`twabr_drake.cli.common`.

Every sub-command takes ``--params FILE`` (default: the packaged BalanceBug) and
prints a readable report, or one JSON object on stdout with ``--json``. Bad
input is one line on stderr and exit code 2.
"""

from __future__ import annotations

import os
import sys

from twabr_drake.cli import analyze, codegen, design, emulator, identify, linear, plot, robustness, run, simulate
from twabr_drake.cli import check_robot
from twabr_drake.cli.common import (EXIT_BAD_INPUT, EXIT_FAULT, EXIT_FELL, Parser, finish_help,  # noqa: F401
                                    print_json)
from twabr_drake.errors import InputError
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
    # the module's names are looked up here, at build time (so a test may replace one)
    module = sys.modules[__name__]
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


def main(argv=None):
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        check_output_paths(args)  # before any work: a bad --plot/--log/--truth fails at once
        return args.func(args)
    except InputError as err:  # any other exception is a bug: its traceback shows
        sys.stderr.write(f"twabr {args.command}: error: {err}\n")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        sys.stderr.write(f"twabr {args.command}: interrupted\n")
        return 130
    except BrokenPipeError:  # the reader left (| head): no traceback, and none at exit either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except Exception:  # a bug: say so, then the traceback (raised on: a test sees it, Python exits 1)
        sys.stderr.write(f"twabr {args.command}: internal error: this is a bug of twabr-drake, not in your input; "
                         "please report it with the command line and the traceback below\n")
        raise


if __name__ == "__main__":
    sys.exit(main())
