"""``twabr analyze``: the report and the figure (the parser is in :mod:`twabr_drake.cli`)."""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np


def _pole(p):
    re, im = p
    return f"{re:.5g}{im:+.4g}j" if abs(im) > 1e-12 else f"{re:.5g}"


def _db(value):
    return "inf" if value is None or not np.isfinite(value) else f"{value:+.2f}"


def run_analyze(args, print_json) -> int:
    from twabr_drake.cli_options import loop_options, robot_control
    from twabr_drake.controllers.registry import get_controller
    from twabr_drake.model.plant import INPUT_NAMES
    from twabr_drake.simulation.analyze import analyze_closed_loop

    robot, control = robot_control(args)
    params = robot.params
    if args.poles and get_controller(args.controller).tuning != "poles":
        raise InputError(f"--poles applies to the pole and observer controllers, not {args.controller!r} "
                         "(its gain comes from the LQR weights)")
    options = loop_options(control, args.controller, estimator=args.estimator, use_observer=args.observer,
                           rotor=args.rotor)
    analysis = analyze_closed_loop(params, options, (args.ref_x, args.ref_alpha), args.duration)
    r = analysis.report
    if args.plot:
        from twabr_drake.simulation.analysis_plots import plot_analysis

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
    for i, name in enumerate(INPUT_NAMES):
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
