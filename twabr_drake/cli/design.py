"""``twabr design``: K, N (K_i, L) and the closed-loop poles of one controller, a
``control:`` section to write, and ``--auto`` tuning on the nonlinear plant."""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np
import yaml

from twabr_drake.analysis.floors import (DEFAULT_MAX_OVERSHOOT, DEFAULT_MIN_DELAY_MARGIN, DEFAULT_MIN_DISK_MARGIN_DB,
                                        DELAY_REPORT_CAP, Floors, design_margins, floors_warning)
from twabr_drake.analysis.poles import as_pairs, sort_poles
from twabr_drake.cli.common import (add_controller_arg, add_design_args, add_reference_args, add_theta0_arg,
                                    command_options, finite_float, pair, print_json, robot_control)
from twabr_drake.cli.common import int_in_range
from twabr_drake.controllers.design import design
from twabr_drake.controllers.options import control_section
from twabr_drake.controllers.reference_shaping import loop_matrices
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
from twabr_drake.controllers.settings import field_specs
from twabr_drake.errors import InputError
from twabr_drake.model.yaml_input import read_yaml, short_path
from twabr_drake.studies.autotune import STOP_WORDS, SearchIncomplete, autotune, same_family
from twabr_drake.studies.search_progress import Progress
from twabr_drake.io_paths import atomic_write

AUTO_DEFAULT_STEP = (1.0, 1.5708)  # m, rad: --auto's step when none is given (the main job's)


def closed_loop_poles(d):
    """eig of the sampled state feedback (with the integrator for LQI), z."""
    F, _, _ = loop_matrices(d)
    return sort_poles(np.linalg.eigvals(F))


def check_gains_output(path, robot) -> None:
    """``--output`` may replace a gains file, never a robot file (the --params one or another)."""
    if not os.path.isfile(path):
        return
    if robot.path is not None and os.path.isfile(robot.path) and os.path.samefile(path, robot.path):
        raise InputError(f"--output {short_path(path)}: is the robot file of --params; write the gains to another "
                         "file (use it with --gains, or paste its control: section)")
    try:
        data = read_yaml(path, "--output")
    except ValueError:
        data = None
    if not isinstance(data, dict) or set(data) - {"control"}:
        raise InputError(f"--output {short_path(path)}: exists and is not a gains file (a control: section alone); "
                         "give a new file name")


def limit_sentence(auto) -> str:
    """Why ``--auto`` stopped where it did, as a sentence: what the next faster candidate of the
    winner's family did (``auto.limited_by``, a reason of studies/autotune.py), or that the faster
    ones that pass settle later."""
    if auto.limited_by.startswith("slower settling"):
        return "the faster designs that pass settle later"
    return f"the next faster design fails: {auto.limited_by}"


def auto_step(args):
    """The step ``--auto`` tunes for, (x_r m, alpha_r rad): ``--ref-x``/``--ref-alpha`` as in every
    command, or ``--maneuver X_R,ALPHA_R`` (the older spelling, kept); None without ``--auto``."""
    given = (args.ref_x, args.ref_alpha) != (0.0, 0.0)
    if args.maneuver is not None and given:
        raise InputError("--maneuver and --ref-x/--ref-alpha both give the step: give one of them")
    step = tuple(args.maneuver) if args.maneuver is not None else (args.ref_x, args.ref_alpha)
    if not args.auto:
        if args.maneuver is not None:
            raise InputError("--maneuver is the step --auto tunes for; add --auto (or drop --maneuver)")
        if given:
            raise InputError("--ref-x/--ref-alpha give the step --auto tunes for; add --auto (or drop them)")
        return None
    if step == (0.0, 0.0):  # the main job's maneuver (firmware/README.md step 2 gives no step)
        step = AUTO_DEFAULT_STEP
        sys.stderr.write(f"design --auto: tuning for the default step {step[0]:g} m, {step[1]:g} rad "
                         "(--ref-x X_R --ref-alpha ALPHA_R for another)\n")
    return step


def floors_of(args) -> Floors:
    """The robustness floors of ``--min-delay-margin``, ``--min-disk-margin``, ``--max-overshoot``."""
    return Floors(args.min_delay_margin, args.min_disk_margin, args.max_overshoot)


def peak_command(options, value: float) -> str:
    """The run's peak command in its unit: "max |torque| 0.123 N m", "max |command| 7.91 V"."""
    a = options.actuator
    if a is None or a.is_ideal_torque:
        return f"max |torque| {value:.3f} N m"
    return f"max |command| {value:.4g} {a.command_unit}"


def candidate_json(t) -> dict:
    """One ``--auto`` candidate in ``auto.tried``: its scale, result and margins."""
    m = t.metrics or {}
    margins = t.margins.to_json() if t.margins is not None else {k: None for k in (
        "delay_margin_samples", "delay_margin_capped", "disk_margin_db", "disk_margin_phase_deg")}
    overshoot = m.get("overshoot_x")
    return {"scale": t.scale, "ok": t.ok, "reason": t.reason, "settling_time": m.get("settling_time"),
            "tier": t.tier, **margins, "overshoot_percent": None if overshoot is None else 100.0 * overshoot}


def candidate_line(t) -> str:
    """One ``--auto`` candidate as a line of the text report."""
    settling = "-" if not t.metrics or t.metrics.get("settling_time") is None else f"{t.metrics['settling_time']:.2f} s"
    margins = t.margins.text() if t.margins is not None else "no margins"
    tier = f"{t.tier}, " if t.tier else ""
    return f"  {tier}scale {t.scale:<8.3g} settling {settling:>7}  {margins}: {'ok' if t.ok else t.reason}"


def run_design(args) -> int:
    robot, control = robot_control(args)
    params = robot.params
    if args.output:
        check_gains_output(args.output, robot)
    args.maneuver = auto_step(args)
    options = command_options(args, control, rotor=args.rotor, use_observer=args.use_observer)
    auto = None
    if args.auto:
        # a setting the user chose (file or flag) is kept; --auto varies the others
        fixed = [f.name for f in field_specs(options.spec.settings) if f.key in control.values]
        show = sys.stderr.isatty() if args.progress is None else args.progress
        progress = Progress(f"design --auto {args.controller}", max_time=args.max_time, show=show)
        try:
            auto = autotune(params, options, args.maneuver, args.theta0, args.duration,
                            tilt_limit=robot.link.tilt_limit, fixed=fixed, floors=floors_of(args), progress=progress)
        except SearchIncomplete as stop:
            return report_incomplete(args, stop)
        options = auto.best.options
    d = design(params, options)
    z = closed_loop_poles(d)
    s = np.log(z.astype(complex)) / d.Ts
    section = control_section(options, {"robot": robot.name, "fingerprint": robot.fingerprint(),
                                        "sample_time": robot.params.sample_time, "rotor": options.rotor})
    out = {"controller": args.controller, "params": robot.source, "Ts": d.Ts, "K": d.K, "N": d.N,
           "L": d.L, "K_i": d.K_i, "poles_z": as_pairs(z), "poles_s": as_pairs(s),
           "observer_poles_s": as_pairs(options.observer_poles) if d.L is not None else None,
           "observer_poles_z": as_pairs(sort_poles(np.linalg.eigvals(d.A_d - d.L @ d.model.C_meas)))
           if d.L is not None else None, "control": section}
    if auto is not None:
        b = auto.best
        out["auto"] = {"scale": b.scale, "settling_time": b.metrics["settling_time"],
                       "max_abs_torque": b.metrics["max_abs_torque"], "max_abs_theta": b.metrics["max_abs_theta"],
                       "final_error": b.metrics["final_error"], "limited_by": auto.limited_by,
                       "maneuver": list(args.maneuver), "theta0": args.theta0,
                       "tried": [candidate_json(t) for t in auto.tried],
                       "margins": b.margins.to_json() if b.margins is not None else None,
                       "overshoot_percent": None if b.metrics.get("overshoot_x") is None
                       else 100.0 * b.metrics["overshoot_x"],
                       "floors": {"min_delay_margin": auto.floors.min_delay_margin,
                                  "min_disk_margin_db": auto.floors.min_disk_margin_db,
                                  "max_overshoot_percent": auto.floors.max_overshoot},
                       "tier": auto.tier, "tiers_skipped": [{"tier": label, "why": why}
                                                            for label, why in auto.tiers_skipped],
                       "stopped": auto.stopped or None}
    margins = design_margins(d)
    out["margins"] = margins.to_json() if margins is not None else None
    warning = None if auto is not None else floors_warning("design", margins, floors_of(args))
    if warning:
        sys.stderr.write(warning + "\n")
    if args.output:
        with atomic_write(args.output) as f:  # an interrupted write leaves the old gains file
            f.write(f"# twabr design --controller {args.controller} for {robot.source}; "
                    "use with --gains FILE or paste into the robot file\n")
            yaml.safe_dump({"control": section}, f, sort_keys=False)
    if args.json:
        print_json(out)
        return 0
    print(f"twabr design --controller {args.controller} for {robot.source} (Ts = {d.Ts} s)")
    np.set_printoptions(precision=5, suppress=True, linewidth=110)
    for name in ("K", "N", "K_i", "L"):
        if out[name] is not None:
            print(f"{name} =\n{np.asarray(out[name])}")
    print("closed-loop poles (z | s 1/s):")
    for zi, si in zip(z, s):
        print(f"  {zi.real:+.5f}{zi.imag:+.5f}j  |  {si.real:+.4f}{si.imag:+.4f}j")
    if d.L is not None:
        print("observer poles (s, 1/s): " + ", ".join(f"{complex(p):.4g}" for p in options.observer_poles))
    if auto is not None:
        b = auto.best
        if auto.stopped:
            print(f"--auto {STOP_WORDS[auto.stopped]} after {len(auto.tried)} candidates: the best accepted so far "
                  "(the search did not finish; a faster design may pass)")
        print(f"--auto: scale {b.scale:.3g} settles the maneuver {list(args.maneuver)} in "
              f"{b.metrics['settling_time']:.2f} s ({peak_command(options, b.metrics['max_abs_torque'])}, "
              f"max |theta| {b.metrics['max_abs_theta']:.3f} rad); {limit_sentence(auto)}")
    if margins is not None:
        print(f"margins: {margins.text()}, phase +-{margins.disk_phase_deg:.1f} deg")
    if auto is not None:
        for label, why in auto.tiers_skipped:
            print(f"--auto: tier {label} had no design within the floors ({why})")
        print(f"--auto candidates (floors: delay margin >= {auto.floors.min_delay_margin} sample(s), disk margin >= "
              f"{auto.floors.min_disk_margin_db:g} dB, overshoot <= {auto.floors.max_overshoot:g} %):")
        family = [t for t in auto.tried if t.tier == auto.best.tier and same_family(t, auto.best)]
        for t in family:
            print(candidate_line(t))
        if len(family) < len(auto.tried):
            print(f"  ({len(auto.tried) - len(family)} candidates of other bases and tiers: design --json, auto.tried)")
    if args.output:
        print(f"wrote the control: section to {args.output}")
    return 0


def report_incomplete(args, stop: SearchIncomplete) -> int:
    """A search stopped by --max-time or Ctrl-C with no candidate accepted: the best so far and why it
    was not, on stderr (and --json); nothing written. Exit 1 (max-time) or 130 (Ctrl-C)."""
    from twabr_drake.cli.commands import EXIT_INTERRUPTED  # the commands import this module: not at its top

    sys.stderr.write(f"{stop}\n")
    if args.json:
        print_json({"controller": args.controller, "auto": {
            "stopped": stop.why, "accepted": False, "best_so_far": None if stop.best is None else candidate_json(stop.best),
            "tried": [candidate_json(t) for t in stop.tried]}})
    return EXIT_INTERRUPTED if stop.why == "interrupted" else 1


def add_parser(sub, func):
    p = sub.add_parser("design", help="K, N, L and the closed-loop poles; a control: section; --auto tuning")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, DEFAULT_CONTROLLER)
    add_design_args(p)
    p.add_argument("--observer", dest="use_observer", action="store_true", help="also design the observer for a full-state controller")
    p.add_argument("--auto", action="store_true", help="tune the pole speed (pole, observer) or the weight scale "
                   "(lqr, lqi, mpc) for the fastest settling of the step --ref-x/--ref-alpha on the nonlinear plant "
                   f"(default step {AUTO_DEFAULT_STEP[0]:g} m, {AUTO_DEFAULT_STEP[1]:g} rad)")
    add_reference_args(p, what="of the --auto runs (the step tuned for)")
    p.add_argument("--maneuver", type=pair("--maneuver"), metavar="X_R,ALPHA_R",
                   help="the same step as --ref-x X_R --ref-alpha ALPHA_R, in one flag (m, rad)")
    add_theta0_arg(p, what="initial tilt of the --auto runs")
    p.add_argument("--duration", type=finite_float("--duration", lo=0, lo_strict=True, hi=600), default=10.0,
                   metavar="S", help="length of the --auto runs (default 10)")
    p.add_argument("--min-delay-margin", type=int_in_range("--min-delay-margin", 0, DELAY_REPORT_CAP),
                   default=DEFAULT_MIN_DELAY_MARGIN, metavar="SAMPLES",
                   help="--auto keeps designs that tolerate this many extra samples of delay on both wheels (one "
                   "sample: the link and computation of a real loop, simulate --delay)")
    p.add_argument("--min-disk-margin", type=finite_float("--min-disk-margin", lo=0, hi=40),
                   default=DEFAULT_MIN_DISK_MARGIN_DB, metavar="DB",
                   help="--auto keeps designs whose balanced disk margin is at least +-DB dB (3 dB: gains x0.71 to "
                   "x1.41 with +-19 deg, at once on both wheels; the classical 6 dB gain margin's symmetric disk "
                   "would also ask for half the gain, which an unstable balancer rarely survives)")
    p.add_argument("--max-overshoot", type=finite_float("--max-overshoot", lo=0, hi=1000),
                   default=DEFAULT_MAX_OVERSHOOT, metavar="PCT",
                   help="--auto keeps designs whose distance overshoots the step by at most PCT percent")
    p.add_argument("--max-time", type=finite_float("--max-time", lo=0, lo_strict=True, hi=86400), metavar="S",
                   help="stop --auto after S seconds (Ctrl-C stops it too): the best accepted design so far is the "
                   "result, or, if none was accepted yet, the best so far is reported with why (exit 1, nothing written)")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="--auto's progress bar on stderr (default: when stderr is a terminal)")
    p.add_argument("--output", metavar="FILE.yaml", help="write the control: section (for --gains)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=func)
