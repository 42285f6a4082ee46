"""``twabr codegen``: the robot-side chain as dependency-free C99 (:mod:`twabr_drake.codegen`)."""

from __future__ import annotations

from twabr_drake.cli.common import add_controller_arg, add_design_args, add_reference_args, add_shaping_arg, print_json
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER


def cmd_codegen(args):
    from twabr_drake.codegen.command import run_codegen  # start-up: the codegen machinery loads only for twabr codegen

    return run_codegen(args, print_json)


def add_parser(sub, func):
    p = sub.add_parser("codegen", help="write the robot-side chain (sensing, observer, controller, limits) as C99")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, DEFAULT_CONTROLLER, hardware=True)
    add_design_args(p)
    p.add_argument("--output", metavar="DIR", required=True,
                   help="folder for twabr_controller.h and .c, new or holding only those (replaced)")
    p.add_argument("--overwrite", action="store_true", help="write into an --output folder that holds other files too")
    p.add_argument("--precision", choices=["double", "single"], default="double",
                   help="twabr_real: double, or single for an FPU-only-single MCU such as the Cortex-M4F")
    add_reference_args(p, what="the C's reference shaping is planned for")
    add_shaping_arg(p, what="rate-limit the reference in the C as twabr run would for the step --ref-x/--ref-alpha, "
                    "if that step is not feasible (a zero step: nothing to shape)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=func)
