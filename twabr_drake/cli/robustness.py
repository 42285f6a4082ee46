"""``twabr robustness``: the study behind the command line (cli.py holds only the parser)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from twabr_drake.simulation.closed_loop import LoopOptions
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.executors import run_tasks
from twabr_drake.studies.roa import SOS_NOT_CERTIFIED, sos_tilt_range, tilt_range


def roa_by_controller(nominal, base: LoopOptions, controllers, tolerance, theta_dot0=0.0, seed=0,
                      sos=False) -> dict:
    """Nominal recovered tilt range of each controller (designed and simulated on ``nominal``,
    with the study's design choices: poles, weights, rotor); with ``sos``, Drake's
    sums-of-squares inner estimate beside it where it applies."""
    out = {}
    for name in controllers:
        config = rb.make_config(nominal, dataclasses.replace(base, controller=name))
        lo, hi = tilt_range(lambda th: rb.recovers(config, nominal, seed, th, theta_dot0), tolerance)
        out[name] = {"theta0_min_rad": lo, "theta0_max_rad": hi, "tolerance_rad": tolerance,
                     "theta_dot0_rad_s": theta_dot0}
        if sos:
            reason = SOS_NOT_CERTIFIED.get("observer" if config.options.observed else name)
            out[name]["sos"] = ({"certified": False, "reason": reason} if reason else
                                {"certified": True, **sos_tilt_range(nominal, config.gains, config.options.mpc.get("Q"),
                                                                      config.options.rotor)})
    return out


def plot_study(rows, summary, path, title):
    """Histogram of the peak tilt and the settling time; the top driver against the peak tilt."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = np.array([r["success"] for r in rows])
    tilt = np.array([r["max_abs_theta"] for r in rows])
    fig, ax = plt.subplots(1, 3, figsize=(14, 4), constrained_layout=True)
    ax[0].hist([tilt[ok], tilt[~ok]], bins=20, stacked=True, label=["success", "failure"], color=["C0", "C3"])
    ax[0].set(xlabel="max |theta| [rad]", ylabel="samples", title="peak tilt")
    ax[0].legend()
    settle = [r["settling_time"] for r in rows if r["settling_time"] is not None]
    ax[1].hist(settle, bins=20, color="C0")
    ax[1].set(xlabel="settling time [s]", title="settling time (settled samples)")
    top = summary["drivers"][0]["parameter"] if summary["drivers"] else "theta0"
    x = np.array([r[top] for r in rows])
    ax[2].scatter(x[ok], tilt[ok], s=10, color="C0", label="success")
    ax[2].scatter(x[~ok], tilt[~ok], s=14, color="C3", marker="x", label="failure")
    ax[2].set(xlabel=top, ylabel="max |theta| [rad]", title=f"top driver: {top}")
    ax[2].legend()
    lo, hi = summary["success_rate_ci95"]
    fig.suptitle(f"{title}: success {summary['successes']}/{summary['samples']} "
                 f"(95 % Wilson CI {lo:.3f}-{hi:.3f})")
    fig.savefig(path, dpi=100)
    plt.close(fig)


def cmd_robustness(args, print_json) -> int:
    from twabr_drake.cli_options import loop_options, robot_control

    robot, control = robot_control(args)
    nominal = robot.params
    noise = robot.sensors if args.noise else None
    mpc = {"horizon": args.horizon} if args.horizon is not None else {}
    options = loop_options(control, args.controller, estimator=args.estimator, use_observer=args.observer,
                           noise=noise, delay=args.delay, mpc=mpc, rotor=args.rotor)
    spec = (rb.load_spec(args.spec, args.theta0) if args.spec
            else rb.uniform_spec(args.uncertainty, args.theta0 or rb.DEFAULT_THETA0))
    args.roa = args.roa or args.roa_sos
    start = time.perf_counter()
    config = rb.make_config(nominal, options, (args.ref_x, args.ref_alpha), args.duration, roa=args.roa,
                            roa_tolerance=args.roa_tolerance, roa_theta_dot0=args.theta_dot0)
    tasks = rb.make_tasks(spec, args.samples, args.seed, nominal)
    rows = run_tasks(rb.run_sample, config, tasks, workers=args.workers, scheduler=args.scheduler)
    summary = rb.summarize(rows, spec)
    summary.update(controller=args.controller, seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                   K=config.gains.K, N=config.gains.N)
    if args.roa:
        roa = roa_by_controller(nominal, options, args.roa_controllers, args.roa_tolerance, args.theta_dot0,
                                sos=args.roa_sos)
        lows = [r["roa_theta0_min"] for r in rows]
        highs = [r["roa_theta0_max"] for r in rows]
        roa.setdefault(args.controller, {}).update(
            sampled={"theta0_min_rad_worst": max(lows), "theta0_max_rad_worst": min(highs),
                     "theta0_min_rad_median": float(np.median(lows)),
                     "theta0_max_rad_median": float(np.median(highs)), "samples": len(rows)})
        summary["roa"] = roa
    summary["wall_time_s"] = time.perf_counter() - start
    if args.output:
        files = rb.write_outputs(args.output, rows, config, args.params or "(packaged BalanceBug)")
        summary["output"] = {"samples_csv": str(Path(args.output) / "samples.csv"),
                             "failure_files": [str(f) for f in files]}
    if args.plot:
        plot_study(rows, summary, args.plot, f"twabr robustness --controller {args.controller}")
    if args.json:
        print_json(summary)
    else:
        _print_report(summary, args)
    return 0


def _print_report(s, args):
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
    if "output" in s:
        print(f"  rows: {s['output']['samples_csv']}; {len(s['output']['failure_files'])} failure file(s)")
    if args.plot:
        print(f"  figure: {args.plot}")
