"""``twabr analyze``: poles, margins and step responses of a designed loop; the report and the figure."""

from __future__ import annotations

import sys

import numpy as np

from twabr_drake.analysis.floors import Margins, floors_warning
from twabr_drake.cli.common import (add_controller_arg, add_design_args, add_reference_args, command_options,
                                    finite_float, print_json, robot_control)
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.model.plant import INPUT_NAMES
from twabr_drake.simulation.analyze import analyze_closed_loop

ANALYZE_STEP = (1.0, 1.5708)  # m, rad: the default step of the step responses


def _pole(p):
    re, im = p
    return f"{re:.5g}{im:+.4g}j" if abs(im) > 1e-12 else f"{re:.5g}"


def _db(value):
    return "inf" if value is None or not np.isfinite(value) else f"{value:+.2f}"


def run_analyze(args) -> int:
    robot, control = robot_control(args)
    params = robot.params
    options = command_options(args, control, estimator=args.estimator, use_observer=args.use_observer,
                              rotor=args.rotor, nonideal=Nonidealities.from_section(robot.actuator))
    analysis = analyze_closed_loop(params, options, (args.ref_x, args.ref_alpha), args.duration)
    r = analysis.report
    warning = floors_warning("analyze", Margins(r["delay_margin_samples"], r["delay_margin_capped"],
                                                r["disk_margin_gain_db"][1], r["disk_margin_phase_deg"]))
    if warning:
        sys.stderr.write(warning + "\n")
    if args.plot:
        from twabr_drake.reporting.analysis_plots import plot_analysis  # matplotlib: only when asked for

        plot_analysis(analysis, args.plot)
    if args.json:
        print_json(r)
        return 0
    print(f"twabr analyze --controller {args.controller} (Ts = {r['Ts']} s, "
          f"{'observer-based' if r['observed'] else 'full-state'} feedback)")
    print("open-loop poles (1/s): " + ", ".join(_pole(p) for p in r["open_loop_poles"]))
    print(f"controllable: {r['controllable']} (rank {r['controllability_rank']}, condition "
          f"{r['controllability_condition']:.3g}); observable: {r['observable']} (rank {r['observability_rank']}, "
          f"condition {r['observability_condition']:.3g})")
    tables = [("state feedback eig(A_d - B_d K)", "closed_loop_poles", "damping", "natural_frequency")]
    if r["observed"]:
        tables += [("observer eig(A_d - L C)", "observer_poles", "observer_poles_damping",
                    "observer_poles_natural_frequency"),
                   ("full loop", "loop_poles", "loop_poles_damping", "loop_poles_natural_frequency")]
    for title, key, zeta, wn in tables:
        print(f"{title}:\n  {'z':>22} {'s [1/s]':>22} {'damping':>8} {'w_n [rad/s]':>12}")
        for z, s, d, w in zip(r[f"{key}_z"], r[f"{key}_s"], r[zeta], r[wn]):
            print(f"  {_pole(z):>22} {_pole(s):>22} {d:>8.3f} {w:>12.4g}")
    lo, hi = r["disk_margin_gain_db"]
    print("margins at the plant input (the open loop is unstable; these are closed-loop statements):")
    print(f"  disk margin, both wheels at once: gain {_db(lo)} / {_db(hi)} dB "
          f"(x{r['disk_margin_gain_range'][0]:.3f} to x{r['disk_margin_gain_range'][1]:.3f}), "
          f"phase +-{r['disk_margin_phase_deg']:.1f} deg")
    for i, name in enumerate(r.get("input_names", INPUT_NAMES)):
        lo, hi = r["gain_margins_db"][i]
        print(f"  {name} alone, other wheel closed: gain {_db(lo)} / {_db(hi)} dB, "
              f"phase {r['phase_margins_deg'][i]:.1f} deg")
    at_least = "at least " if r["delay_margin_capped"] else ""
    print(f"  delay margin: {at_least}{r['delay_margin_samples']} extra samples ({r['delay_margin_s']:.3f} s) "
          "on both wheels; one more destabilizes")
    print("step responses (python-control step_info):")
    if r["step_info"].get("nonlinear_fell"):
        print("  the nonlinear plant fell over on this step")
    for kind in ("linear", "nonlinear"):
        for name, info in r["step_info"].get(kind, {}).items() if kind in r["step_info"] else ():
            if info is None:
                continue
            print(f"  {kind:>9} {name:>5}: rise {info['RiseTime']:.3f} s, settling {info['SettlingTime']:.3f} s, "
                  f"overshoot {info['Overshoot']:.2f} %")
    if args.plot:
        print(f"figure: {args.plot}")
    return 0


def add_parser(sub, func):
    p = sub.add_parser("analyze", help="poles, margins and step responses of a designed loop")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, DEFAULT_CONTROLLER, help="the loop to analyze (mpc: its unconstrained LQR)")
    add_design_args(p)
    p.add_argument("--estimator", choices=["luenberger", "kalman"], default="luenberger",
                   help="observer gain (default: luenberger)")
    p.add_argument("--observer", dest="use_observer", action="store_true", help="act on the observer's estimate (pole, lqr, mpc)")
    # the step responses need a step: the 1 m, pi/2 one of the lab (every other command's is 0, 0)
    add_reference_args(p, what="of the step responses", default=ANALYZE_STEP)
    p.add_argument("--duration", type=finite_float("--duration", lo=0, lo_strict=True, hi=600), default=10.0,
                   metavar="S", help="length of the step responses (default: 10)")
    p.add_argument("--plot", metavar="FILE.png", help="write the one-page figure")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=func)
