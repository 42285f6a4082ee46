"""The ``twabr`` command line.

Every sub-command takes ``--params FILE`` (default: the packaged BalanceBug) and
prints a readable report, or one JSON object on stdout with ``--json``. Bad
input is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys

import numpy as np

from twabr_drake.errors import InputError
from twabr_drake.model.settings import (DEFAULT_COUNTS_PER_REV, DEFAULT_TILT_LIMIT, MAX_TILT_LIMIT,
                                       SENSOR_FRAMES_PER_PERIOD)

EXIT_BAD_INPUT = 2
EXIT_FAULT = 3
MAX_REF = 100.0  # m and rad, the largest |--ref-x| and |--ref-alpha|
MAX_WALL_TIME = 86400.0  # s, the longest real-time run or emulator life


# ``twabr simulate``: the robot fell over (|theta| > pi/2); the report is printed first.
EXIT_FELL = 4

# Arguments that are negative numbers, not options: -1, -.5, -1e-1, -2E+3, -inf, -nan, and
# comma-separated lists of (complex) numbers that start with one: -2,-3+1j,-3-1j (--poles).
_NUM = r"(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
_ELEMENT = rf"({_NUM}([-+]{_NUM}j)?|inf|infinity|nan)"
NEGATIVE_NUMBER = re.compile(rf"^-{_ELEMENT}(,[-+]?{_ELEMENT})*$", re.IGNORECASE)


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every flag's default in its help, unless the help already states it."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False \
                or action.default == argparse.SUPPRESS or not action.option_strings:
            return text
        default = ",".join(map(str, action.default)) if isinstance(action.default, (list, tuple)) else action.default
        return f"{text} (default: {default})".strip()


# Help of the flags that had none (by flag, the same meaning in every command).
FLAG_HELP = {
    "--params": "robot file (YAML), or a packaged robot's name such as nxtway_gs (default: the packaged BalanceBug)",
    "--equilibrium": "operating point: upright (theta = 0) or downward (theta = pi)",
    "--rotor": "rotor convention: lab (the lab's equations) or relative (rotor inertia on the body frame)",
    "--duration": "length of the run, s",
    "--ref-x": "distance reference x_r, m",
    "--ref-alpha": "heading reference alpha_r, rad",
    "--accel-noise": "accelerometer noise, standard deviation per sample, m/s^2",
    "--gyro-noise": "gyro noise, standard deviation per sample, rad/s",
    "--gyro-bias": "gyro bias on the pitch axis, rad/s",
    "--drop": "fault injection: probability that a sensor frame is not sent",
    "--corrupt": "fault injection: probability that one byte of a sensor frame is changed",
    "--latency": "fault injection: delay added to every sensor frame, s",
    "--disconnect-after": "fault injection: cut the link this long after the host's first frame, s",
    "--theta0": "initial tilt, rad",
    "--seed": "random seed",
    "--samples": "number of sampled robots",
    "--estimator": "observer gain: luenberger (pole placement) or kalman (steady state)",
    "--roa-tolerance": "bisection tolerance of the region of attraction, rad",
}

EXAMPLES = {
    "linearize": ["twabr linearize --json", "twabr linearize --params nxtway_gs --equilibrium downward"],
    "discretize": ["twabr discretize --Ts 0.005 --json"],
    "simulate": ["twabr simulate --controller observer --theta0 0.15 --ref-x 1 --ref-alpha 1.5708 --plot run.png",
                 "twabr simulate --params nxtway_gs --gains g.yaml --controller observer --ref-x 1 --json",
                 "twabr simulate --controller lqi --trajectory path.csv --log run.csv"],
    "design": ["twabr design --controller pole --poles -2,-3,-4,-5,-10,-14",
               "twabr design --params nxtway_gs --controller observer --auto --maneuver 1,1.5708 --output g.yaml"],
    "analyze": ["twabr analyze --controller observer --plot page.png", "twabr analyze --controller lqr --json"],
    "robot-emulator": ["twabr robot-emulator --listen 127.0.0.1:5555 --truth truth.csv",
                       "twabr robot-emulator --listen 127.0.0.1:5555 --lockstep --drop 0.1 --seed 1"],
    "run": ["twabr run --port socket://127.0.0.1:5555 --controller observer --duration 10 --log run.csv",
            "twabr run --port /dev/ttyUSB0 --gains g.yaml --realtime --json"],
    "robustness": ["twabr robustness --controller observer --samples 200 --uncertainty 0.2 --seed 1 --json",
                   "twabr robustness --samples 1 --controller lqr --roa"],
}


def _finish_help(parser):
    """Help on every flag, and an examples section, for each sub-command."""
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        for action in sub._actions:
            if action.option_strings and not action.help:
                action.help = FLAG_HELP.get(action.option_strings[0], "")
        if name in EXAMPLES:
            sub.epilog = "examples:\n" + "\n".join(f"  {line}" for line in EXAMPLES[name])


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _HelpFormatter)
        super().__init__(*args, **kwargs)
        # argparse's own pattern knows -1 and -0.5 only ("--theta0 -1e-1" was "expected one argument")
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(EXIT_BAD_INPUT)


def _finite_float(name, lo=None, lo_strict=False, hi=None):
    def parse(text):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be a number, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        if lo is not None and (value <= lo if lo_strict else value < lo):
            raise argparse.ArgumentTypeError(f"{name} must be {'>' if lo_strict else '>='} {lo}, got {text!r}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"{name} must be <= {hi}, got {text!r}")
        return value
    return parse


def _int_in_range(name, lo=1, hi=None):
    def parse(text):
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"{name} must be in [{lo}, {hi}], got {text!r}")
        return value
    return parse


def _flag_at(text):
    name, sep, at = text.partition(":")
    try:
        value = float(at)
    except ValueError:
        value = math.nan
    if not sep or name not in ("fell", "watchdog") or not 0 <= value < math.inf:
        raise argparse.ArgumentTypeError(f"--raise-flag must be NAME:T with NAME fell or watchdog and T >= 0 s, "
                                         f"got {text!r}")
    return name, value


def _to_json(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _finite_or_none(value):
    """Strict JSON has no NaN or infinity: such numbers become null."""
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, (list, tuple, np.ndarray)):
        return [_finite_or_none(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return None
    return value


def _print_json(obj):
    print(json.dumps(_finite_or_none(obj), default=_to_json, allow_nan=False))


def _format_matrix(name, M, row_names=None, col_names=None):
    M = np.atleast_2d(M)
    row_names = row_names or [""] * M.shape[0]
    col_names = col_names or [str(j) for j in range(M.shape[1])]
    width = max(12, *(len(c) + 2 for c in col_names))
    lines = [f"{name} =", " " * 11 + "".join(f"{c:>{width}}" for c in col_names)]
    for rn, row in zip(row_names, M):
        lines.append(f"{rn:>11}" + "".join(f"{v:>{width}.6g}" for v in row))
    return "\n".join(lines)


# ---------------------------------------------------------------- linearize

def _add_model_args(p):
    p.add_argument("--params", metavar="FILE")
    p.add_argument("--equilibrium", choices=["upright", "downward"], default="upright")
    p.add_argument("--rotor", choices=["lab", "relative"], default="lab")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _linear_report(args, discrete):
    from twabr_drake.analysis.discretize import discretize
    from twabr_drake.analysis.linearize import controllability, linearize, observability, output_matrix
    from twabr_drake.model.params import load_params
    from twabr_drake.model.plant import INPUT_NAMES, MEASUREMENT_NAMES, STATE_NAMES

    params = load_params(args.params)
    A, B = linearize(params, args.equilibrium, args.rotor)
    C = output_matrix()
    eig = np.linalg.eigvals(A)
    eig = eig[np.lexsort((eig.imag, eig.real))]
    ctrb, obsv = controllability(A, B), observability(A, C)
    result = {
        "equilibrium": args.equilibrium, "rotor": args.rotor,
        "state_names": list(STATE_NAMES), "input_names": list(INPUT_NAMES),
        "output_names": list(MEASUREMENT_NAMES),
        "A": A, "B": B, "C": C, "D": np.zeros((C.shape[0], B.shape[1])), "dt": 0.0,
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "eigenvalues_re": eig.real, "eigenvalues_im": eig.imag,
        "controllable": ctrb.full_rank, "observable": obsv.full_rank,
        "controllability_rank": ctrb.rank, "controllability_condition": ctrb.condition_number,
        "observability_rank": obsv.rank, "observability_condition": obsv.condition_number,
    }
    if discrete:
        Ts = params.sample_time if args.Ts is None else args.Ts
        Ad, Bd = discretize(A, B, Ts)
        eig_d = np.linalg.eigvals(Ad)
        eig_d = eig_d[np.lexsort((eig_d.imag, eig_d.real))]
        result.update(Ts=Ts, dt=Ts, Ad=Ad, Bd=Bd,
                      eigenvalues_discrete=[[float(z.real), float(z.imag)] for z in eig_d],
                      eigenvalues_discrete_re=eig_d.real, eigenvalues_discrete_im=eig_d.imag)
    if args.json:
        _print_json(result)
        return 0
    title = "Discretized" if discrete else "Linearized"
    print(f"{title} TWABR about {args.equilibrium} (rotor: {args.rotor}), x_dot = A x + B u")
    print(_format_matrix("A", A, STATE_NAMES, STATE_NAMES))
    print(_format_matrix("B", B, STATE_NAMES, INPUT_NAMES))
    print(_format_matrix("C", C, MEASUREMENT_NAMES, STATE_NAMES))
    print("open-loop poles (1/s): " + ", ".join(f"{e.real:.6g}{e.imag:+.6g}j" if e.imag else f"{e.real:.6g}"
                                               for e in eig))
    print(f"controllable: {ctrb.full_rank} (rank {ctrb.rank}, condition {ctrb.condition_number:.3g}); "
          f"observable from {list(MEASUREMENT_NAMES)}: {obsv.full_rank} (rank {obsv.rank}, "
          f"condition {obsv.condition_number:.3g})")
    if discrete:
        print(f"\nzero-order hold, Ts = {result['Ts']} s: x(k+1) = A_d x(k) + B_d u(k)")
        print(_format_matrix("A_d", result["Ad"], STATE_NAMES, STATE_NAMES))
        print(_format_matrix("B_d", result["Bd"], STATE_NAMES, INPUT_NAMES))
    return 0


def cmd_linearize(args):
    return _linear_report(args, discrete=False)


def cmd_discretize(args):
    return _linear_report(args, discrete=True)


# ---------------------------------------------------------------- simulate

def cmd_simulate(args):
    import time

    from twabr_drake.cli_options import loop_options, robot_control
    from twabr_drake.controllers.design import design
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    robot, control = robot_control(args)
    params = robot.params
    mpc = {"backend": args.backend}
    if args.horizon is not None:
        mpc["horizon"] = args.horizon
    options = loop_options(control, args.controller, estimator=args.estimator, use_observer=args.observer,
                           noise=robot.sensors if args.noise else None, delay=args.delay, seed=args.seed,
                           mpc=mpc, rotor=args.rotor)
    reference = (args.ref_x, args.ref_alpha)
    if args.trajectory and (args.ref_x, args.ref_alpha) != (0.0, 0.0):
        raise InputError("--trajectory gives the reference; drop --ref-x and --ref-alpha")
    # designed once, on the nominal robot of a robustness failure file (design_params), else on this one
    gains = design(robot.design_params, options)
    if args.trajectory:  # followed as given: the step check and shaping are for steps
        from twabr_drake.simulation.closed_loop import reference_trajectory
        from twabr_drake.simulation.reference_plan import TrajectoryPlan

        reference = reference_trajectory(args.trajectory)
        plan = TrajectoryPlan(args.trajectory)
    else:
        plan = plan_loop_reference(robot.design_params, options, reference, shape=args.shape_reference, gains=gains)
    plant = None
    if args.plant == "multibody":
        from twabr_drake.model.multibody import TwabrMultibody

        plant = TwabrMultibody(params)
    meshcat, visualize = _meshcat_view(args, params)
    start = time.perf_counter()
    result = simulate_closed_loop(params, options, args.theta0, reference, args.duration,
                                  reference_rates=rates_of(plan), plant=plant, visualize=visualize,
                                  realtime_rate=1.0 if args.meshcat else 0.0, gains=gains)
    wall = time.perf_counter() - start
    d = result.design
    out = {"controller": args.controller, "plant": args.plant, **result.metrics, "K": d.K, "N": d.N,
           "designed_on": "nominal" if robot.nominal is not None else "this robot"}
    if d.L is not None:
        out["L"] = d.L
    if d.K_i is not None:
        out["K_i"] = d.K_i
    out.update(result.extra)
    out.update(reference=[float(v) for v in result.reference], theta0=args.theta0, Ts=d.Ts, noise=args.noise,
               delay=args.delay, wall_time_s=wall)
    out.update(reference_mode=plan.mode, reference_ramp_time_s=plan.ramp_time,
               reference_rates=list(rates_of(plan) or [None, None]))
    if args.log:
        from twabr_drake.simulation.run_log import write_run_log

        out["log_rows"] = write_run_log(result, args.log)
    if args.animate:
        from twabr_drake.simulation.animation import write_animation

        write_animation(args.animate, result, params, meshcat)
    if args.plot:
        from twabr_drake.simulation.plotting import plot_closed_loop

        robot_name = args.params or "balancebug.yaml (packaged)"
        title = (f"twabr simulate --controller {args.controller}: {robot_name}, theta0 = {args.theta0} rad, "
                 f"reference x_r = {args.ref_x} m, alpha_r = {args.ref_alpha} rad"
                 + (", sensor noise" if args.noise else "") + (", 1-sample delay" if args.delay else ""))
        plot_closed_loop(result, args.plot, title=title, torque_limit=params.torque_limit)
    if args.json:
        _print_json(out)
    else:
        m = result.metrics
        what = "contact (multibody)" if args.plant == "multibody" else "nonlinear"
        print(f"controller {args.controller}: simulated {m['t_final']:.2f} s of the {what} plant "
              f"in {out['sim_wall_time_s']:.2f} s ({out['realtime_factor']:.0f}x real time)")
        print(f"  {plan.describe()}")
        if m["fell"]:
            print("  fell over")
        elif m["settling_time"] is None:
            print("  did not settle within the run")
        else:
            print(f"  settling time: {m['settling_time']:.3f} s")
        error = np.array2string(np.array(m["final_error"]), precision=6)
        print(f"  final error [x - x_r, alpha - alpha_r, theta]: {error}")
        print(f"  max |theta| {m['max_abs_theta']:.4f} rad, max |torque| {m['max_abs_torque']:.4f} N m "
              f"(limit {params.torque_limit}), saturated {100 * m['saturated_fraction']:.1f} % of samples")
        for key in ("mpc_solve_time_median_s", "mpc_solve_time_max_s", "mpc_iterations_median", "mpc_fallbacks"):
            if key in out:
                print(f"  {key}: {out[key]}")
        if args.log:
            print(f"  log: {args.log} ({out['log_rows']} samples)")
        if args.plot:
            print(f"  figure: {args.plot}")
        if args.animate:
            print(f"  animation: {args.animate}")
    _warn_late_arrival("simulate", plan, args.duration)
    _keep_meshcat_open(args, meshcat)
    if result.metrics["fell"]:
        sys.stderr.write(f"twabr simulate: the robot fell over at t = {result.metrics['t_final']:.2f} s "
                         f"(exit code {EXIT_FELL})\n")
        return EXIT_FELL
    return 0


def _warn_late_arrival(command, plan, duration):
    if plan.mode == "shaped" and plan.ramp_time > duration:
        sys.stderr.write(f"twabr {command}: warning: the shaped reference arrives at t = {plan.ramp_time:.3g} s, "
                         f"after the end of the run (--duration {duration:g})\n")


def _meshcat_view(args, params):
    """(meshcat, visualize) for --meshcat / --animate: a Meshcat server if either
    is asked for, and a live view in the diagram with --meshcat."""
    if not (args.meshcat or getattr(args, "animate", None)):
        return None, None
    from twabr_drake.simulation.animation import live_visualizer, start_meshcat

    meshcat = start_meshcat(args.meshcat_port)
    if not args.meshcat:
        return meshcat, None
    sys.stderr.write(f"twabr {args.command}: Meshcat at {meshcat.web_url()}\n")
    return meshcat, live_visualizer(meshcat, params, params.sample_time)


def _keep_meshcat_open(args, meshcat):
    """With --meshcat from a terminal, keep the server up until Enter."""
    if args.meshcat and sys.stdin.isatty():
        input(f"Meshcat at {meshcat.web_url()}; press Enter to quit ")


# ---------------------------------------------------------------- design

def cmd_design(args):
    from twabr_drake.cli_design import run_design

    return run_design(args, _print_json)


def _pair(name):
    def parse(text):
        try:
            a, b = (float(v) for v in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be two numbers X_R,ALPHA_R (m, rad), got {text!r}") from None
        if not all(math.isfinite(v) and abs(v) <= MAX_REF for v in (a, b)):
            raise argparse.ArgumentTypeError(f"{name} values must be finite and within +-{MAX_REF:g}, got {text!r}")
        return a, b
    return parse


# ---------------------------------------------------------------- analyze

def cmd_analyze(args):
    from twabr_drake.cli_analyze import run_analyze

    return run_analyze(args, _print_json)


# ---------------------------------------------------------------- hardware

def cmd_robot_emulator(args):
    import signal

    from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_pty, serve_tcp
    from twabr_drake.model.robot_file import load_robot

    robot = load_robot(args.params)
    params = robot.params
    # by default the robot file's encoders (and the emulator's rate per control period)
    counts = robot.sensors.counts_per_rev if args.counts_per_rev is None else args.counts_per_rev
    settings = EmulatorSettings(counts_per_rev=counts, sensor_rate=args.sensor_rate,
                                accel_noise=args.accel_noise, gyro_noise=args.gyro_noise, gyro_bias=args.gyro_bias,
                                drop=args.drop, corrupt=args.corrupt, latency=args.latency,
                                disconnect_after=args.disconnect_after, theta0=args.theta0, seed=args.seed,
                                max_time=args.max_time, raise_flags=tuple(args.raise_flag),
                                encoder_jump=args.encoder_jump)
    emulator = RobotEmulator(params, settings, truth_path=args.truth)
    if args.lockstep:
        emulator.frames_per_period()  # refused here, not when a host connects

    def log(line):
        print(line, flush=True)

    def stop(signum, frame):
        raise KeyboardInterrupt  # unwinds through serve(): link and truth file closed

    for signum in (signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, stop)
    if args.pty:
        serve_pty(emulator, log, args.lockstep)
    else:
        serve_tcp(emulator, args.listen, log, args.lockstep)
    return 0


def cmd_run(args):
    import dataclasses

    from twabr_drake.cli_options import loop_options, robot_control
    from twabr_drake.hardware.run import request_realtime, run_on_robot, run_options, timing_summary
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    robot, control = robot_control(args)
    params = robot.params
    given = {k: getattr(args, k) for k in ("sensor_timeout", "max_lag", "tilt_limit", "arm_tilt")
             if getattr(args, k) is not None}
    link = dataclasses.replace(robot.link, **given)
    options = run_options(args.controller, params, loop_options(control, args.controller, rotor=args.rotor),
                          args.horizon, args.lockstep)
    say = sys.stderr if args.json else sys.stdout  # with --json, stdout holds only the JSON object
    plan = plan_loop_reference(params, options, (args.ref_x, args.ref_alpha), link.tilt_limit,
                               shape=args.shape_reference)
    _warn_late_arrival("run", plan, args.duration)
    mode = "lockstep" if args.lockstep else "real time"
    if not args.json:
        print(f"twabr run: {plan.describe()}", flush=True)
        print(f"twabr run: {args.controller} on {args.port}, {args.duration} s ({mode}); Ctrl-C disarms", flush=True)
    if args.realtime:
        print(f"twabr run: {request_realtime()}", file=say, flush=True)
    meshcat, visualize = _meshcat_view(args, params)
    try:
        result = run_on_robot(args.port, params, args.controller, args.duration, (args.ref_x, args.ref_alpha),
                              args.log, link=link, lockstep=args.lockstep, restore_signals=False,
                              reference_rates=rates_of(plan), visualize=visualize, options=options)
    except ConnectionError as err:
        sys.stderr.write(f"twabr run: {err}; robot not armed\n")
        return EXIT_FAULT
    if args.json:
        _print_json(result.report())
    else:
        print(f"twabr run: {timing_summary(result)}")
        if args.log:
            print(f"twabr run: logged {result.samples} samples to {args.log}")
    if result.signal is not None:
        import signal

        sys.stderr.write(f"twabr run: stopped by {signal.Signals(result.signal).name} at t = {result.t_end:.2f} s; "
                         "zero torque sent, robot disarmed\n")
    elif result.fault:
        sys.stderr.write(f"twabr run: fault at t = {result.fault_time:.2f} s: {result.message}; "
                         "zero torque sent, robot disarmed\n")
    elif not args.json:
        print(f"twabr run: done at t = {result.t_end:.2f} s, disarmed")
    _keep_meshcat_open(args, meshcat)
    return result.exit_code


# ---------------------------------------------------------------- main

def build_parser():
    from twabr_drake import __version__

    parser = _Parser(prog="twabr", description="Two-wheeled auto-balancing robot with Drake")
    parser.add_argument("--version", action="version", version=f"twabr-drake {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("linearize", help="A, B about an equilibrium (lab Q1)")
    _add_model_args(p)
    p.set_defaults(func=cmd_linearize)

    p = sub.add_parser("discretize", help="zero-order-hold A_d, B_d (lab Q2)")
    _add_model_args(p)
    p.add_argument("--Ts", type=_finite_float("--Ts", lo=1e-5, hi=1.0), metavar="SECONDS",
                   help="sample time (default: sample_time of the parameter file)")
    p.set_defaults(func=cmd_discretize)

    _add_later_commands(sub)
    _add_robustness_command(sub)
    _finish_help(parser)
    return parser


def _add_later_commands(sub):
    from twabr_drake.cli_options import add_controller_arg, add_design_args

    p = sub.add_parser("simulate", help="closed loop on the nonlinear plant (the main job)")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, "pole")
    add_design_args(p)
    p.add_argument("--trajectory", metavar="FILE.csv", help="reference trajectory, columns t, x_r, alpha_r "
                   "(s, m, rad), linearly interpolated and held at its ends (instead of --ref-x/--ref-alpha)")
    p.add_argument("--theta0", type=_finite_float("--theta0", lo=-1.5707, hi=1.5707), default=0.0, metavar="RAD",
                   help="initial tilt (default 0)")
    p.add_argument("--ref-x", type=_finite_float("--ref-x", lo=-MAX_REF, hi=MAX_REF), default=0.0, metavar="M",
                   help="distance reference")
    p.add_argument("--ref-alpha", type=_finite_float("--ref-alpha", lo=-MAX_REF, hi=MAX_REF), default=0.0,
                   metavar="RAD", help="heading reference")
    p.add_argument("--shape-reference", action=argparse.BooleanOptionalAction, default=False,
                   help="rate-limit a step that is not feasible instead of refusing it (default: off)")
    p.add_argument("--duration", type=_finite_float("--duration", lo=0, lo_strict=True, hi=3600), default=10.0,
                   metavar="S")
    p.add_argument("--noise", action="store_true", help="quantized encoders and a noisy IMU")
    p.add_argument("--delay", action="store_true", help="one sample of actuation delay")
    p.add_argument("--estimator", choices=["luenberger", "kalman"], default="luenberger",
                   help="observer gain for --controller observer (or mpc with --observer)")
    p.add_argument("--observer", action="store_true", help="act on the observer's estimate (pole, lqr, mpc)")
    p.add_argument("--horizon", type=_int_in_range("--horizon", 1, 500), metavar="N",
                   help="MPC horizon, samples (default: the robot file's, else 20)")
    p.add_argument("--backend", choices=["osqp", "drake"], default="osqp", help="MPC QP backend")
    p.add_argument("--seed", type=_int_in_range("--seed", 0, 2**31 - 1), default=0, help="sensor noise seed")
    p.add_argument("--plant", choices=["lagrange", "multibody"], default="lagrange",
                   help="Euler-Lagrange model (rolling without slip) or MultibodyPlant with wheel-floor contact")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of the run")
    p.add_argument("--log", metavar="FILE.csv", help="write every control sample (states, measurements, "
                   "estimates, commands, torques, MPC solves) as CSV")
    p.add_argument("--animate", metavar="FILE.html", help="write the run as a standalone 3-D animation")
    _add_meshcat_args(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("design", help="K, N, L and the closed-loop poles; a control: section; --auto tuning")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, "observer")
    add_design_args(p)
    p.add_argument("--observer", action="store_true", help="also design the observer for a full-state controller")
    p.add_argument("--auto", action="store_true", help="tune the pole speed (pole, observer) or the weight scale "
                   "(lqr, lqi, mpc) for the fastest settling of --maneuver on the nonlinear plant")
    p.add_argument("--maneuver", type=_pair("--maneuver"), metavar="X_R,ALPHA_R", help="step for --auto (m, rad)")
    p.add_argument("--theta0", type=_finite_float("--theta0", lo=-1.5707, hi=1.5707), default=0.0, metavar="RAD",
                   help="initial tilt of the --auto runs (default 0)")
    p.add_argument("--duration", type=_finite_float("--duration", lo=0, lo_strict=True, hi=600), default=10.0,
                   metavar="S", help="length of the --auto runs (default 10)")
    p.add_argument("--output", metavar="FILE.yaml", help="write the control: section (for --gains)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_design)

    p = sub.add_parser("analyze", help="poles, margins and step responses of a designed loop")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, "observer", help="the loop to analyze (mpc: its unconstrained LQR)")
    add_design_args(p)
    p.add_argument("--estimator", choices=["luenberger", "kalman"], default="luenberger",
                   help="observer gain (default: luenberger)")
    p.add_argument("--observer", action="store_true", help="act on the observer's estimate (pole, lqr, mpc)")
    p.add_argument("--ref-x", type=_finite_float("--ref-x"), default=1.0, metavar="M",
                   help="step of x for the step responses (default: 1)")
    p.add_argument("--ref-alpha", type=_finite_float("--ref-alpha"), default=1.5708, metavar="RAD",
                   help="step of alpha (default: 1.5708)")
    p.add_argument("--duration", type=_finite_float("--duration", lo=0, lo_strict=True, hi=600), default=10.0,
                   metavar="S", help="length of the step responses (default: 10)")
    p.add_argument("--plot", metavar="FILE.png", help="write the one-page figure")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_analyze)

    p = sub.add_parser("robot-emulator", help="the nonlinear robot behind the wire protocol, in real time")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--listen", metavar="HOST:PORT", help="TCP server (connect with socket://HOST:PORT); "
                       "port 0 picks a free one, printed on stdout")
    where.add_argument("--pty", action="store_true", help="create a pseudo-terminal and print its path")
    p.add_argument("--params", metavar="FILE")
    p.add_argument("--counts-per-rev", type=_int_in_range("--counts-per-rev", 1, 10**7), default=None,
                   help="encoder counts per wheel revolution (default: the robot file's sensors:, else "
                   f"{DEFAULT_COUNTS_PER_REV})")
    p.add_argument("--sensor-rate", type=_finite_float("--sensor-rate", lo=1, hi=10000), default=None,
                   metavar="HZ", help=f"sensor frames per second (default: {SENSOR_FRAMES_PER_PERIOD} per control "
                   "period, 200 Hz for the BalanceBug)")
    p.add_argument("--accel-noise", type=_finite_float("--accel-noise", lo=0, hi=100), default=0.04, metavar="M/S2")
    p.add_argument("--gyro-noise", type=_finite_float("--gyro-noise", lo=0, hi=10), default=0.002, metavar="RAD/S")
    p.add_argument("--gyro-bias", type=_finite_float("--gyro-bias", lo=-10, hi=10), default=0.005, metavar="RAD/S")
    p.add_argument("--drop", type=_finite_float("--drop", lo=0, hi=1), default=0.0, metavar="P")
    p.add_argument("--corrupt", type=_finite_float("--corrupt", lo=0, hi=1), default=0.0, metavar="P")
    p.add_argument("--latency", type=_finite_float("--latency", lo=0, hi=10), default=0.0, metavar="S")
    p.add_argument("--disconnect-after", type=_finite_float("--disconnect-after", lo=0, hi=MAX_WALL_TIME),
                   metavar="S")
    p.add_argument("--theta0", type=_finite_float("--theta0", lo=-1.5, hi=1.5), default=0.02, metavar="RAD")
    p.add_argument("--truth", metavar="FILE.csv", help="log the true state every sample")
    p.add_argument("--seed", type=_int_in_range("--seed", 0, 2**31 - 1), default=0)
    p.add_argument("--max-time", type=_finite_float("--max-time", lo=0, lo_strict=True, hi=MAX_WALL_TIME),
                   default=3600.0,
                   metavar="S", help="stop by itself after this long")
    p.add_argument("--lockstep", action="store_true",
                   help="advance one control period per host frame, no wall clock (pair with twabr run --lockstep)")
    p.add_argument("--raise-flag", type=_flag_at, action="append", default=[], metavar="NAME:T",
                   help="fault injection: report FELL (fell) or WATCHDOG (watchdog) from robot time T s on")
    p.add_argument("--encoder-jump", type=_finite_float("--encoder-jump", lo=0), metavar="T",
                   help="fault injection: the right encoder reads 2^31 - 1 from robot time T s on")
    p.set_defaults(func=cmd_robot_emulator)

    p = sub.add_parser("run", help="the closed loop on the robot (or the emulator), in real time")
    p.add_argument("--port", required=True, metavar="URL", help="pyserial URL: /dev/ttyUSB0, socket://HOST:PORT")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, "observer", hardware=True, note="all but pole act on the observer's estimate")
    add_design_args(p)
    p.add_argument("--duration", type=_finite_float("--duration", lo=0, lo_strict=True, hi=MAX_WALL_TIME),
                   default=10.0, metavar="S")
    p.add_argument("--ref-x", type=_finite_float("--ref-x", lo=-MAX_REF, hi=MAX_REF), default=0.0, metavar="M")
    p.add_argument("--ref-alpha", type=_finite_float("--ref-alpha", lo=-MAX_REF, hi=MAX_REF), default=0.0,
                   metavar="RAD")
    p.add_argument("--shape-reference", action=argparse.BooleanOptionalAction, default=True,
                   help="rate-limit a step that is not feasible instead of refusing it (default: on)")
    p.add_argument("--horizon", type=_int_in_range("--horizon", 1, 500), metavar="N",
                   help="MPC horizon, samples (default: the robot file's, else 20)")
    p.add_argument("--tilt-limit", type=_finite_float("--tilt-limit", lo=0, lo_strict=True, hi=MAX_TILT_LIMIT),
                   metavar="RAD", help="fault beyond this tilt (default: the robot file's link: section, else "
                   f"{DEFAULT_TILT_LIMIT})")
    p.add_argument("--log", metavar="FILE.csv", help="stream one row per sample to this CSV file")
    p.add_argument("--sensor-timeout", type=_finite_float("--sensor-timeout", lo=0, lo_strict=True, hi=10),
                   metavar="S", help="fault when no valid sensor frame arrived for this long, or the "
                   "newest was this old on arrival (default: the robot file's link: section, else 0.1)")
    p.add_argument("--max-lag", type=_finite_float("--max-lag", lo=0, lo_strict=True, hi=10),
                   metavar="S", help="fault when the loop falls this far behind real time (default: the robot "
                   "file's link: section, else 0.1)")
    p.add_argument("--arm-tilt", type=_finite_float("--arm-tilt", lo=0, lo_strict=True, hi=1.5),
                   metavar="RAD", help="refuse to arm beyond this tilt (default: the robot file's link: section, "
                   "else 0.2)")
    p.add_argument("--lockstep", action="store_true",
                   help="one control period per exchanged frame, no wall clock (with robot-emulator --lockstep)")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO and locked memory")
    p.add_argument("--json", action="store_true", help="print the run's report as one JSON object")
    _add_meshcat_args(p, what="the estimated pose")
    p.set_defaults(func=cmd_run)


def _add_meshcat_args(p, what="the robot"):
    p.add_argument("--meshcat", action="store_true", help=f"show {what} live in Meshcat (in real time)")
    p.add_argument("--meshcat-port", type=_int_in_range("--meshcat-port", 1024, 65535), metavar="PORT",
                   help="Meshcat's port (default: the first free one from 7000)")


# ---------------------------------------------------------------- robustness

def _tilt_pair(text):
    try:
        lo, hi = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--theta0 must be two numbers A,B (rad), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and -1.5707 <= lo <= hi <= 1.5707):
        raise argparse.ArgumentTypeError(f"--theta0 needs -1.5707 <= A <= B <= 1.5707 rad, got {text!r}")
    return lo, hi


def _controller_list(text):
    from twabr_drake.controllers.registry import controller_names

    names = [n for n in text.split(",") if n]
    if not names or any(n not in controller_names() for n in names):
        raise argparse.ArgumentTypeError(f"--roa-controllers takes names from {','.join(controller_names())}, "
                                         f"got {text!r}")
    return names


def _add_robustness_command(sub):
    p = sub.add_parser("robustness", help="Monte Carlo over model error, noise and delay; region of attraction")
    p.add_argument("--params", metavar="FILE", help="nominal robot YAML (default: packaged BalanceBug)")
    from twabr_drake.cli_options import add_controller_arg, add_design_args

    add_controller_arg(p, "observer")
    add_design_args(p)
    p.add_argument("--samples", type=_int_in_range("--samples", 1, 10**6), default=100, metavar="N")
    what = p.add_mutually_exclusive_group()
    what.add_argument("--uncertainty", type=_finite_float("--uncertainty", lo=0, hi=0.99), default=0.2,
                      metavar="FRAC", help="scale masses, lengths, inertias, frictions by U(1-FRAC, 1+FRAC)")
    what.add_argument("--spec", metavar="FILE.yaml", help="factor distributions per parameter")
    p.add_argument("--noise", action="store_true", help="quantized encoders and a noisy IMU")
    p.add_argument("--delay", action="store_true", help="one sample of actuation delay")
    p.add_argument("--estimator", choices=["luenberger", "kalman"], default="luenberger")
    p.add_argument("--observer", action="store_true", help="act on the observer's estimate (pole, lqr, mpc)")
    p.add_argument("--horizon", type=_int_in_range("--horizon", 1, 500), metavar="N",
                   help="MPC horizon, samples (default: the robot file's, else 20)")
    p.add_argument("--theta0", type=_tilt_pair, metavar="A,B", help="initial tilt range, rad (default -0.1,0.1)")
    p.add_argument("--ref-x", type=_finite_float("--ref-x"), default=0.0, metavar="M")
    p.add_argument("--ref-alpha", type=_finite_float("--ref-alpha"), default=0.0, metavar="RAD")
    p.add_argument("--duration", type=_finite_float("--duration", lo=0, lo_strict=True, hi=3600), default=10.0,
                   metavar="S")
    p.add_argument("--seed", type=_int_in_range("--seed", 0, 2**31 - 1), default=0)
    p.add_argument("--workers", type=_int_in_range("--workers", 1, 512), default=1, metavar="K",
                   help="processes on this machine")
    p.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask cluster (tcp://HOST:PORT)")
    p.add_argument("--roa", action="store_true", help="region of attraction in the initial tilt, by bisection")
    p.add_argument("--roa-controllers", type=_controller_list, default=["pole", "observer", "lqr", "mpc"],
                   metavar="LIST", help="controllers of the nominal ROA (default pole,observer,lqr,mpc)")
    p.add_argument("--roa-sos", action="store_true",
                   help="also Drake's RegionOfAttraction (sums of squares) where it applies (LQR; about 30 s); implies --roa")
    p.add_argument("--roa-tolerance", type=_finite_float("--roa-tolerance", lo=1e-6, hi=0.5), default=1e-3,
                   metavar="RAD")
    p.add_argument("--theta-dot0", type=_finite_float("--theta-dot0", lo=-20, hi=20), default=0.0,
                   metavar="RAD/S", help="initial tilt rate of the ROA runs")
    p.add_argument("--output", metavar="DIR", help="samples.csv and one robot file per failure")
    p.add_argument("--plot", metavar="FILE.png", help="figure of the study")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_robustness)


def cmd_robustness(args):
    from twabr_drake.studies.command import cmd_robustness as run

    return run(args, _print_json)


def main(argv=None):
    from twabr_drake.io_paths import check_output_paths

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
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1


if __name__ == "__main__":
    sys.exit(main())
