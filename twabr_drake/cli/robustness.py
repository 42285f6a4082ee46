"""``twabr robustness``: Monte Carlo over model error, noise and delay; region of attraction."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from twabr_drake.cli.common import (add_controller_arg, add_design_args, add_reference_args, controller_list,
                                    finite_float, int_in_range, print_json, robot_control, command_options,
                                    tilt_pair, tilt_value_or_pair)
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER, all_controllers
from twabr_drake.errors import InputError
from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.executors import DASK_CONNECT_TIMEOUT, run_tasks
from twabr_drake.studies.roa import roa_by_controller


def cmd_robustness(args) -> int:
    robot, control = robot_control(args)
    nominal = robot.params
    noise = robot.sensors if args.noise else None
    options = command_options(args, control, estimator=args.estimator, use_observer=args.use_observer,
                              noise=noise, delay=args.delay, rotor=args.rotor,
                              nonideal=Nonidealities.from_section(robot.actuator))
    tilts = theta0_range(args)
    spec = (rb.load_spec(args.spec, tilts) if args.spec
            else rb.uniform_spec(args.uncertainty, tilts or rb.DEFAULT_THETA0))
    args.roa = args.roa or args.roa_sos
    start = time.perf_counter()
    config = rb.make_config(nominal, options, (args.ref_x, args.ref_alpha), args.duration, roa=args.roa,
                            roa_tolerance=args.roa_tolerance, roa_theta_dot0=args.theta_dot0)
    tasks = rb.make_tasks(spec, args.samples, args.seed, nominal)
    # SIGINT/SIGTERM or a lost scheduler: the rows that finished come back, marked (rows.interrupted, rows.error)
    rows = run_tasks(rb.run_samples, config, tasks, workers=args.workers, scheduler=args.scheduler, partial=True,
                     scheduler_timeout=args.scheduler_timeout)
    summary = rb.summarize(rows, spec)
    summary.update(controller=args.controller, seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                   K=config.gains.K, N=config.gains.N)
    if args.output:  # first: what finished is kept whatever comes next
        files = rb.write_outputs(args.output, rows, config, args.params or "(packaged BalanceBug)",
                                 overwrite=args.overwrite)
        summary["output"] = {"samples_csv": str(Path(args.output) / "samples.csv"),
                             "summary_json": str(Path(args.output) / "summary.json"),
                             "failure_files": [str(f) for f in files]}
    if args.roa and rows.complete:
        roa = roa_by_controller(nominal, options, args.roa_controllers, args.roa_tolerance, args.theta_dot0,
                                sos=args.roa_sos)
        lows = [r["roa_theta0_min"] for r in rows]
        highs = [r["roa_theta0_max"] for r in rows]
        roa.setdefault(args.controller, {}).update(
            sampled={"theta0_min_rad_worst": max(lows), "theta0_max_rad_worst": min(highs),
                     "theta0_min_rad_median": float(np.median(lows)),
                     "theta0_max_rad_median": float(np.median(highs)), "samples": len(rows)})
        summary["roa"] = roa
    if args.delay:
        summary["delay_margin_samples"] = _delay_left(config.gains)
    summary["wall_time_s"] = time.perf_counter() - start
    if args.output:
        rb.write_summary(args.output, summary)
    if args.plot and rows:
        from twabr_drake.reporting.robustness_plot import plot_study  # matplotlib: only when asked for

        plot_study(rows, summary, args.plot, f"twabr robustness --controller {args.controller}")
    if args.json:
        print_json(summary)
    else:
        _print_report(summary, args)
    return _stopped(rows, args)


def _delay_left(gains):
    """The design's delay margin, samples (None: not known), which ``--delay`` takes one of."""
    from twabr_drake.analysis.floors import design_margins  # python-control's margins: only with --delay

    margins = design_margins(gains)
    return None if margins is None else margins.delay_samples


def theta0_range(args):
    """The samples' initial tilts (A, B), rad: ``--theta0-range A,B``, or ``--theta0 V`` (every
    sample at V), or the older ``--theta0 A,B`` (a range, kept); None: the spec file's, else
    :data:`twabr_drake.studies.robustness.DEFAULT_THETA0`."""
    if args.theta0 is not None and args.theta0_range is not None:
        raise InputError("--theta0 and --theta0-range both give the initial tilt: give one of them")
    return args.theta0_range if args.theta0_range is not None else args.theta0


def _stopped(rows, args) -> int:
    """0 for a whole study; else one line on stderr and 128 + the signal, or 1 for a lost scheduler."""
    if rows.complete:
        return 0
    kept = f"; kept in {args.output}" if args.output else ""
    if rows.interrupted is not None:
        sys.stderr.write(f"twabr robustness: interrupted by {rows.interrupted} after {len(rows)} of {rows.total} "
                         f"samples{kept}\n")
        return 128 + rows.signal_number
    sys.stderr.write(f"twabr robustness: error: {rows.error}{kept}\n")
    return 1


def _print_report(s, args):
    if not s["samples"]:
        print(f"twabr robustness: {args.controller}, no sample finished")
        return
    lo, hi = s["success_rate_ci95"]
    print(f"twabr robustness: {args.controller}, {s['samples']} samples in {s['wall_time_s']:.1f} s")
    print(f"  success {s['successes']}/{s['samples']} = {s['success_rate']:.3f} (95 % Wilson CI {lo:.3f}-{hi:.3f})")
    for name, d in s["metrics"].items():
        if d["count"]:
            print(f"  {name:>20}: median {d['median']:.4g}, 5-95 % {d['p05']:.4g} .. {d['p95']:.4g}, "
                  f"max {d['max']:.4g} ({d['count']} samples)")
    if s["drivers"]:
        print(f"  drivers (Spearman rank correlation with {s['drivers_target']}):")
        for d in s["drivers"][:5]:
            print(f"    {d['parameter']:>8}: rho {d['spearman_rho']:+.3f} (p {d['p_value']:.2g})")
    for w in s["worst"][:3]:
        print(f"  worst: sample {w['index']}, success {w['success']}, max |theta| {w['max_abs_theta']:.4g} rad, "
              f"theta0 {w['theta0']:.4g} rad")
    for name, r in s.get("roa", {}).items():
        if "theta0_min_rad" in r:
            print(f"  ROA {name}: theta0 in [{r['theta0_min_rad']:.4f}, {r['theta0_max_rad']:.4f}] rad "
                  f"(+- {r['tolerance_rad']:g})")
        sos = r.get("sos")
        if sos and sos["certified"]:
            print(f"    sums of squares ({sos['model']}): certified [{sos['sos_theta0_min_rad']:.4f}, "
                  f"{sos['sos_theta0_max_rad']:.4f}] rad in {sos['solve_time_s']:.0f} s")
        elif sos:
            print(f"    sums of squares: not certified: {sos['reason']}")
        if "sampled" in r:
            q = r["sampled"]
            print(f"  ROA {name} over the samples (worst): [{q['theta0_min_rad_worst']:.4f}, "
                  f"{q['theta0_max_rad_worst']:.4f}] rad")
    left = s.get("delay_margin_samples")
    if left is not None and left <= 1:
        print(f"  note: the design's delay margin is {left} sample{'' if left == 1 else 's'} and --delay takes one, "
              f"leaving nothing for the model error; design --auto --min-delay-margin 2 keeps one in reserve")
    if "output" in s:
        print(f"  rows: {s['output']['samples_csv']}; {len(s['output']['failure_files'])} failure file(s)")
    if args.plot:
        print(f"  figure: {args.plot}")


def add_parser(sub, func):
    p = sub.add_parser("robustness", help="Monte Carlo over model error, noise and delay; region of attraction")
    p.add_argument("--params", metavar="FILE", help="nominal robot YAML (default: packaged BalanceBug)")
    add_controller_arg(p, DEFAULT_CONTROLLER)
    add_design_args(p)
    p.add_argument("--samples", type=int_in_range("--samples", 1, 10**6), default=100, metavar="N")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--uncertainty", type=finite_float("--uncertainty", lo=0, hi=0.99), default=0.2,
                      metavar="FRAC", help="scale masses, lengths, inertias, frictions by U(1-FRAC, 1+FRAC)")
    what.add_argument("--spec", metavar="FILE.yaml", help="factor distributions per parameter")
    p.add_argument("--noise", action="store_true", help="quantized encoders and a noisy IMU")
    p.add_argument("--delay", action="store_true", help="one sample of actuation delay")
    p.add_argument("--estimator", choices=["luenberger", "kalman"], default="luenberger")
    p.add_argument("--observer", dest="use_observer", action="store_true", help="act on the observer's estimate (pole, lqr, mpc)")
    low, high = rb.DEFAULT_THETA0
    p.add_argument("--theta0-range", type=tilt_pair, metavar="A,B", help="the samples' initial tilts, uniform "
                   f"in [A, B], rad (default: the --spec file's theta0:, else {low:g},{high:g})")
    p.add_argument("--theta0", type=tilt_value_or_pair, metavar="RAD", help="one initial tilt for every sample, "
                   "rad (default: drawn from --theta0-range; the older --theta0 A,B is that range)")
    add_reference_args(p, what="of every sample")
    p.add_argument("--duration", type=finite_float("--duration", lo=0, lo_strict=True, hi=3600), default=10.0,
                   metavar="S")
    p.add_argument("--seed", type=int_in_range("--seed", 0, 2**31 - 1), default=0)
    p.add_argument("--workers", type=int_in_range("--workers", 1, 512), default=1, metavar="K",
                   help="processes on this machine")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask cluster (tcp://HOST:PORT)")
    p.add_argument("--scheduler-timeout", type=finite_float("--scheduler-timeout", lo=0, lo_strict=True, hi=3600),
                   default=DASK_CONNECT_TIMEOUT, metavar="S",
                   help="seconds to reach the Dask scheduler and for its first worker")
    p.add_argument("--roa", action="store_true", help="region of attraction in the initial tilt, by bisection")
    p.add_argument("--roa-controllers", type=controller_list, default=[s.name for s in all_controllers() if s.roa_default],
                   metavar="LIST", help="controllers of the nominal ROA (default: "
                   f"{','.join(s.name for s in all_controllers() if s.roa_default)})")
    p.add_argument("--roa-sos", action="store_true",
                   help="also Drake's RegionOfAttraction (sums of squares) where it applies (LQR; about 30 s); implies --roa")
    p.add_argument("--roa-tolerance", type=finite_float("--roa-tolerance", lo=1e-6, hi=0.5), default=1e-3,
                   metavar="RAD")
    p.add_argument("--theta-dot0", type=finite_float("--theta-dot0", lo=-20, hi=20), default=0.0,
                   metavar="RAD/S", help="initial tilt rate of the ROA runs")
    p.add_argument("--output", metavar="DIR", help="samples.csv, summary.json and one robot file per failure "
                   "(written also when the study is interrupted)")
    p.add_argument("--overwrite", action="store_true",
                   help="allow an --output folder with files in it (an earlier study's files there are replaced)")
    p.add_argument("--plot", metavar="FILE.png", help="figure of the study")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=func)
