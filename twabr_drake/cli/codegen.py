"""``twabr codegen``: the robot-side chain as dependency-free C99 (:mod:`twabr_drake.codegen`)."""

from __future__ import annotations

import argparse

from twabr_drake.cli.common import (MAX_REF, add_controller_arg, add_design_args, finite_float, print_json)
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER


def cmd_codegen(args):
    from twabr_drake.codegen.command import run_codegen  # start-up: the codegen machinery loads only for twabr codegen

    return run_codegen(args, print_json)


def add_parser(sub, func):
    p = sub.add_parser("codegen", help="write the robot-side chain (sensing, observer, controller, limits) as C99")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, DEFAULT_CONTROLLER, hardware=True)
    add_design_args(p)
    p.add_argument("--output", metavar="DIR", required=True, help="directory for twabr_controller.h and .c")
    p.add_argument("--precision", choices=["double", "single"], default="double",
                   help="twabr_real: double, or single for an FPU-only-single MCU such as the Cortex-M4F")
    p.add_argument("--ref-x", type=finite_float("--ref-x", lo=-MAX_REF, hi=MAX_REF), default=0.0, metavar="M",
                   help="the step the reference shaping is planned for (with --shape-reference)")
    p.add_argument("--ref-alpha", type=finite_float("--ref-alpha", lo=-MAX_REF, hi=MAX_REF), default=0.0,
                   metavar="RAD", help="the heading step the reference shaping is planned for")
    p.add_argument("--shape-reference", action=argparse.BooleanOptionalAction, default=False,
                   help="rate-limit the reference in the C as twabr run would for this step (default: a step)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=func)
