"""``twabr simulate``: the closed loop on the nonlinear plant (the main job)."""

from __future__ import annotations

import sys
import time

import numpy as np

from twabr_drake.cli.common import (EXIT_FELL, EXIT_NOT_SETTLED, add_controller_arg, add_design_args, add_meshcat_args,
                                    add_reference_args, add_shaping_arg, add_theta0_arg, command_options,
                                    finite_float, int_in_range, keep_meshcat_open, meshcat_view, print_json,
                                    robot_control, warn_late_arrival)
from twabr_drake.controllers.design import design
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
from twabr_drake.errors import InputError
from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.simulation.closed_loop import reference_trajectory, simulate_closed_loop
from twabr_drake.simulation.limit_cycle import describe as describe_limit_cycle
from twabr_drake.simulation.metrics import ALPHA_BAND_FLOOR, SETTLING_BAND, THETA_SETTLED, X_BAND_FLOOR
from twabr_drake.simulation.reference_plan import TrajectoryPlan, plan_loop_reference, rates_of
from twabr_drake.simulation.run_log import write_run_log
from twabr_drake.cli.rerun_flags import add_rerun_args, close_recording, combine_views, rerun_view


def cmd_simulate(args):
    if args.codegen:
        from twabr_drake.codegen.command import run_simulate_codegen  # the generated C in the loop

        return run_simulate_codegen(args, print_json, EXIT_FELL)
    robot, control = robot_control(args)
    params = robot.params
    options = command_options(args, control, estimator=args.estimator, use_observer=args.use_observer,
                              noise=robot.sensors if args.noise else None, delay=args.delay, seed=args.seed,
                              rotor=args.rotor, nonideal=Nonidealities.from_section(robot.actuator))
    reference = (args.ref_x, args.ref_alpha)
    if args.trajectory and (args.ref_x, args.ref_alpha) != (0.0, 0.0):
        raise InputError("--trajectory gives the reference; drop --ref-x and --ref-alpha")
    # designed once, on the nominal robot of a robustness failure file (design_params), else on this one
    gains = design(robot.design_params, options)
    if args.trajectory:  # followed as given: the step check and shaping are for steps
        reference = reference_trajectory(args.trajectory)
        plan = TrajectoryPlan(args.trajectory)
    else:
        plan = plan_loop_reference(robot.design_params, options, reference, shape=args.shape_reference, gains=gains)
    plant = None
    if args.plant == "multibody":
        from twabr_drake.model.multibody import TwabrMultibody  # Drake's MultibodyPlant: only when asked for

        plant = TwabrMultibody(params)
    excitation, loop_options = None, options
    if args.excite:  # an identification experiment: reference chirp and command dither about the reference
        from twabr_drake.hardware.excitation import ExcitationPlan, excite_loop, sized_excitation  # start-up

        if args.trajectory:
            raise InputError("--excite makes its own reference; drop --trajectory")
        # in the command's unit, sized to the actuator; the actuator (and its nonidealities) after the dither
        excitation = sized_excitation(params, options.actuator, args.rotor, args.duration, args.seed)
        reference, plant = excite_loop(excitation, params, reference, plant, args.rotor, options.actuator,
                                       options.nonideal)
        if options.actuator is not None and not options.actuator.is_ideal_torque:
            import dataclasses  # start-up: --excite only

            loop_options = dataclasses.replace(options, nonideal=None)  # inside the dithered plant
        plan = ExcitationPlan(excitation)
    meshcat, visualize = meshcat_view(args, params)
    recording, telemetry = rerun_view(args, params)
    visualize = combine_views(visualize, telemetry)
    start = time.perf_counter()
    result = simulate_closed_loop(params, loop_options, args.theta0, reference, args.duration,
                                  reference_rates=rates_of(plan), plant=plant, visualize=visualize,
                                  realtime_rate=1.0 if args.meshcat else 0.0, gains=gains)
    wall = time.perf_counter() - start
    close_recording(recording)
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
    if excitation is not None:
        from twabr_drake.hardware.excitation import describe_excitation  # start-up: --excite only

        out["excitation"] = describe_excitation(excitation, params.sample_time)
    if args.log:
        out["log_rows"] = write_run_log(result, args.log, robot.fingerprint())
        if excitation is not None:  # the excitation's amplitudes and spectrum in the log's first lines
            from twabr_drake.hardware.excitation import log_comment_lines, prepend_log_lines  # start-up

            prepend_log_lines(args.log, log_comment_lines(excitation, params.sample_time))
    if args.animate:
        from twabr_drake.reporting.animation import write_animation  # Meshcat: only when asked for

        write_animation(args.animate, result, params, meshcat)
    if args.plot:
        from twabr_drake.reporting.plotting import plot_closed_loop  # matplotlib: only when asked for

        robot_name = args.params or "balancebug.yaml (packaged)"
        title = (f"twabr simulate --controller {args.controller}: {robot_name}, theta0 = {args.theta0} rad, "
                 f"reference x_r = {args.ref_x} m, alpha_r = {args.ref_alpha} rad"
                 + (", sensor noise" if args.noise else "") + (", 1-sample delay" if args.delay else ""))
        plot_closed_loop(result, args.plot, title=title, torque_limit=params.torque_limit)
    if args.json:
        print_json(out)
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
        unit = out.get("command_unit", "N m")
        what = "torque" if unit == "N m" else "command"  # an actuator's command: V or rad/s^2
        print(f"  max |theta| {m['max_abs_theta']:.4f} rad, max |{what}| {m['max_abs_torque']:.4f} {unit} "
              f"(limit {options.command_limit(params):g}), saturated {100 * m['saturated_fraction']:.1f} % of samples")
        if "actuator" in out:
            print(f"  actuator {out['actuator']}: the command is in {unit}; max |wheel torque| "
                  f"{out['max_abs_wheel_torque']:.4f} N m"
                  + (f", {out['lost_steps']} full steps lost" if "lost_steps" in out else ""))
        if options.nonideal.any or options.deadband_compensation:
            ni = options.nonideal
            print(f"  actuator nonidealities: deadband {ni.deadband:g} N m, backlash {ni.backlash:g} rad, Coulomb "
                  f"friction {ni.coulomb_friction:g} N m; deadband compensation {options.deadband_compensation:g} N m")
        print(f"  {describe_limit_cycle(out['limit_cycle'])}")
        for key in ("mpc_solve_time_median_s", "mpc_solve_time_max_s", "mpc_iterations_median", "mpc_fallbacks"):
            if key in out:
                print(f"  {key}: {out[key]}")
        if args.log:
            print(f"  log: {args.log} ({out['log_rows']} samples)")
        if args.plot:
            print(f"  figure: {args.plot}")
        if args.animate:
            print(f"  animation: {args.animate}")
    warn_late_arrival("simulate", plan, args.duration)
    keep_meshcat_open(args, meshcat)
    if result.metrics["fell"]:
        sys.stderr.write(f"twabr simulate: the robot fell over at t = {result.metrics['t_final']:.2f} s "
                         f"(exit code {EXIT_FELL})\n")
        return EXIT_FELL
    if result.metrics["settling_time"] is None and not args.excite:
        why = why_not_settled(result.metrics, result.reference, options.command_limit(params),
                              out.get("command_unit", "N m"))
        sys.stderr.write(f"twabr simulate: the loop did not settle within {args.duration:g} s: {why} "
                         f"(exit code {EXIT_NOT_SETTLED})\n")
        return EXIT_NOT_SETTLED
    return 0


def why_not_settled(m: dict, reference, torque_limit: float, unit: str = "N m") -> str:
    """Why a run that did not fall did not settle, from its metrics: what was outside its band at
    the end (the settling bands of :mod:`twabr_drake.simulation.metrics`), and the saturation."""
    x_error, alpha_error, theta = m["final_error"]
    step = reference
    parts = []
    if abs(theta) >= THETA_SETTLED:
        parts.append(f"|theta| {abs(theta):.3g} rad at the end (settled below {THETA_SETTLED:g})")
    x_band = max(SETTLING_BAND * abs(step[0]), X_BAND_FLOOR)
    alpha_band = max(SETTLING_BAND * abs(step[1]), ALPHA_BAND_FLOOR)
    if abs(x_error) > x_band:
        parts.append(f"x {1e3 * x_error:+.1f} mm off the reference (band +-{1e3 * x_band:.1f} mm)")
    if abs(alpha_error) > alpha_band:
        parts.append(f"alpha {1e3 * alpha_error:+.1f} mrad off (band +-{1e3 * alpha_band:.1f} mrad)")
    if not parts:
        parts.append("it left its settling bands late in the run (a longer --duration may settle)")
    if m["saturated_fraction"] > 0:
        what = "torque limit" if unit == "N m" else "command limit"
        parts.append(f"{100 * m['saturated_fraction']:.0f} % of samples at the {torque_limit:g} {unit} {what}"
                     + (" (a limit cycle: a design with a larger delay margin, or a gentler step)"
                        if m["saturated_fraction"] > 0.1 else ""))
    return "; ".join(parts)


def add_parser(sub, func):
    p = sub.add_parser("simulate", help="closed loop on the nonlinear plant (the main job)")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, DEFAULT_CONTROLLER)
    add_design_args(p)
    p.add_argument("--trajectory", metavar="FILE.csv", help="reference trajectory, columns t, x_r, alpha_r "
                   "(s, m, rad), linearly interpolated and held at its ends (instead of --ref-x/--ref-alpha)")
    add_theta0_arg(p)
    add_reference_args(p)
    add_shaping_arg(p)
    p.add_argument("--duration", type=finite_float("--duration", lo=0, lo_strict=True, hi=3600), default=10.0,
                   metavar="S")
    p.add_argument("--noise", action="store_true", help="quantized encoders and a noisy IMU")
    p.add_argument("--delay", action="store_true", help="one sample of actuation delay")
    p.add_argument("--estimator", choices=["luenberger", "kalman"], default="luenberger",
                   help="observer gain for --controller observer (or mpc with --observer)")
    p.add_argument("--observer", dest="use_observer", action="store_true", help="act on the observer's estimate (pole, lqr, mpc)")
    p.add_argument("--seed", type=int_in_range("--seed", 0, 2**31 - 1), default=0, help="sensor noise seed")
    p.add_argument("--plant", choices=["lagrange", "multibody"], default="lagrange",
                   help="Euler-Lagrange model (rolling without slip) or MultibodyPlant with wheel-floor contact")
    p.add_argument("--excite", action="store_true", help="identification experiment over the whole --duration "
                   "(60 s recommended): a reference chirp and a PRBS dither on the command (N m, V or rad/s^2, sized to "
                   "the actuator's limit) about the reference (twabr_drake/hardware/excitation.py); log it with "
                   "--log for twabr identify")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of the run")
    p.add_argument("--log", metavar="FILE.csv", help="write every control sample (states, measurements, "
                   "estimates, commands, torques, MPC solves) as CSV")
    p.add_argument("--animate", metavar="FILE.html", help="write the run as a standalone 3-D animation")
    add_meshcat_args(p)
    add_rerun_args(p)
    p.add_argument("--codegen", nargs="?", const="double", choices=["double", "single"], default=None,
                   help="software in the loop: the generated C chain (twabr codegen), compiled with the system "
                   "compiler, on the plant's sensor frames, in place of the Python controller (precision "
                   "double unless given)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.description = (
        "exit codes: 0 settled; 2 bad input; 4 the robot fell over (|theta| > pi/2); 5 the loop did not settle "
        "within --duration (why on stderr; not with --excite or --codegen)")
    p.set_defaults(func=func)
