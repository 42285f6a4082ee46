"""``twabr run``: the closed loop on the robot (or the emulator), in real time."""

from __future__ import annotations

import dataclasses
import os
import signal
import sys
import tempfile

from twabr_drake.cli.common import (EXIT_FAULT, MAX_WALL_TIME, add_controller_arg, add_design_args, add_meshcat_args,
                                    add_reference_args, add_shaping_arg, command_options, finite_float,
                                    keep_meshcat_open, meshcat_view, print_json, robot_control, warn_late_arrival)
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER
from twabr_drake.errors import InputError
from twabr_drake.hardware.run import request_realtime, run_on_robot, run_options, steps_lost_text, timing_summary
from twabr_drake.model.settings import DEFAULT_TILT_LIMIT, MAX_TILT_LIMIT
from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of
from twabr_drake.cli.rerun_flags import add_rerun_args, close_recording, combine_views, rerun_view
from twabr_drake.hardware.driver import STATUS_NAMES, V1_LATENCY_TEXT, V1_TEXT
from twabr_drake.hardware.wiring_faults import Wiring


def cmd_run(args):
    if args.onboard:
        refuse_with_onboard(args)
    robot, control = robot_control(args)
    params = robot.params
    given = {k: getattr(args, k) for k in ("sensor_timeout", "max_lag", "tilt_limit", "arm_tilt")
             if getattr(args, k) is not None}
    link = dataclasses.replace(robot.link, **given)
    options = run_options(args.controller, params, command_options(args, control, rotor=args.rotor),
                          lockstep=args.lockstep)
    if options.deadband_compensation and args.onboard:
        raise InputError("--onboard: deadband_compensation does not apply (the generated controller has none; the "
                         "robot file's actuator: deadband is compensated by the host driver only)")
    if options.deadband_compensation and robot.actuator.deadband:
        raise InputError(f"deadband_compensation {options.deadband_compensation:g} N m and {robot.source}'s actuator: "
                         f"deadband {robot.actuator.deadband:g} N m: the host driver already compensates the latter; "
                         "give one of them, not both (it would be compensated twice)")
    say = sys.stderr if args.json else sys.stdout  # with --json, stdout holds only the JSON object
    excitation = None
    if args.excite:  # an identification experiment: reference chirp and command dither about the reference
        from twabr_drake.hardware.excitation import ExcitationPlan, sized_excitation  # start-up: --excite only

        excitation = sized_excitation(params, options.actuator, args.rotor, args.duration)  # in the command's unit
        plan = ExcitationPlan(excitation)
    else:
        plan = plan_loop_reference(params, options, (args.ref_x, args.ref_alpha), link.tilt_limit,
                                   shape=args.shape_reference, on_robot=True)
    warn_late_arrival("run", plan, args.duration)
    mode = "lockstep" if args.lockstep else "real time"
    if not args.json:
        print(f"twabr run: {plan.describe()}", flush=True)
        where = "the robot's generated controller (onboard mode)" if args.onboard else args.controller
        print(f"twabr run: {where} on {args.port}, {args.duration} s ({mode}); Ctrl-C disarms", flush=True)
    if args.realtime:
        print(f"twabr run: {request_realtime()}", file=say, flush=True)
    elif not args.lockstep and not args.json:  # (with --json, stderr keeps to the run's one outcome line)
        print("twabr run: normal priority: a busy computer may starve the loop (--realtime asks for SCHED_FIFO: "
              "root, CAP_SYS_NICE or `chrt -f 50 twabr run ...`)", file=say, flush=True)
    if args.onboard:
        if not Wiring.from_robot(robot).is_identity:
            raise InputError(f"--onboard: {robot.source} states a wiring fix (sensors: invert_encoder, swap_encoders, "
                             "imu_rotation, gyro_bias; actuator: invert_motor, swap_motors, deadband), which only the "
                             "host driver applies; the generated controller does not: rewire the robot, or run "
                             "without --onboard")
        return run_onboard_command(args, params, link, options, plan)
    meshcat, visualize = meshcat_view(args, params)
    from twabr_drake.hardware.run_metrics import metric_lines, metrics_view  # start-up: only when a run starts

    recording, telemetry = rerun_view(args, params, STATUS_NAMES)
    # simulate's figures, from the sensed state
    metrics = metrics_view(params, (args.ref_x, args.ref_alpha), options.command_limit(params))
    visualize = combine_views(visualize, telemetry, metrics)
    log_path, scratch = args.log, None
    if args.plot and not log_path:  # the figure is drawn from the log: a scratch one beside the figure
        fd, scratch = tempfile.mkstemp(suffix=".csv", prefix=".twabr_run_", dir=os.path.dirname(
            os.path.abspath(args.plot)))
        os.close(fd)
        log_path = scratch
    try:
        result = run_on_robot(args.port, params, args.controller, args.duration, (args.ref_x, args.ref_alpha),
                              log_path, link=link, lockstep=args.lockstep, restore_signals=False,
                              reference_rates=rates_of(plan), visualize=visualize, options=options,
                              max_sensor_age=args.sensor_timeout, max_command_latency=args.max_lag,
                              excitation=excitation, wiring=Wiring.from_robot(robot), allow_v1=args.allow_v1,
                              log_fingerprint=robot.fingerprint())
    except ConnectionError as err:
        sys.stderr.write(f"twabr run: {err}; robot not armed\n")
        if scratch:
            os.remove(scratch)
        return EXIT_FAULT
    finally:
        close_recording(recording)
    if result.timing.get("protocol_version") == 1 and result.timing.get("ticks"):  # armed with --allow-v1
        print(f"twabr run: {V1_TEXT} (--allow-v1): {V1_LATENCY_TEXT}", file=say, flush=True)
    figures = metrics.system.metrics() if metrics.system is not None else {}
    if excitation is not None:  # its amplitudes and spectrum: in the log's first lines and the JSON
        # start-up: --excite only
        from twabr_drake.hardware.excitation import describe_excitation, log_comment_lines, prepend_log_lines

        figures["excitation"] = describe_excitation(excitation, params.sample_time)
        if args.log and os.path.exists(args.log):
            prepend_log_lines(args.log, log_comment_lines(excitation, params.sample_time))
    if args.plot:
        from twabr_drake.reporting.identify_plot import plot_logs  # matplotlib: only when asked for

        try:
            plot_logs(log_path, args.plot, title=f"twabr run --controller {args.controller} on {args.port}: "
                      f"reference x_r = {args.ref_x} m, alpha_r = {args.ref_alpha} rad (measured)")
        finally:
            if scratch:
                os.remove(scratch)
    if args.json:
        print_json({**result.report(), **figures})
    else:
        unit = "N m" if options.actuator is None else options.actuator.command_unit
        for line in metric_lines(figures, options.command_limit(params), unit) \
                if figures.get("t_final") is not None else []:
            print(f"twabr run: {line}")
        print(f"twabr run: {timing_summary(result)}")
        if result.steps_lost_time is not None:
            print(f"twabr run: {steps_lost_text(result)}")
        if args.log:
            print(f"twabr run: logged {result.samples} samples to {args.log}")
        if args.plot:
            print(f"twabr run: figure: {args.plot}")
    if result.signal is not None:
        sys.stderr.write(f"twabr run: stopped by {signal.Signals(result.signal).name} at t = {result.t_end:.2f} s; "
                         "zero torque sent, robot disarmed\n")
    elif result.fault:
        tail = "" if result.timing.get("left_holding") else "; zero torque sent, robot disarmed"
        sys.stderr.write(f"twabr run: fault at t = {result.fault_time:.2f} s: {result.message}{tail}\n")
    elif not args.json:
        print(f"twabr run: done at t = {result.t_end:.2f} s, disarmed")
    keep_meshcat_open(args, meshcat)
    return result.exit_code


ONBOARD_REFUSED = ("meshcat", "rerun", "rerun_save", "plot")  # views of the host's loop, which onboard mode has not


def refuse_with_onboard(args):
    given = ["--" + name.replace("_", "-") for name in ONBOARD_REFUSED if getattr(args, name, None)]
    if given:
        raise InputError(f"--onboard does not take {', '.join(given)} (the robot runs the controller; "
                         "--log records its TELEMETRY)")


def run_onboard_command(args, params, link, options, plan):
    """``twabr run --onboard``: the robot runs its generated controller, the host sends the reference."""
    from twabr_drake.hardware.onboard import onboard_summary, run_onboard  # start-up: --onboard only

    try:
        result = run_onboard(args.port, params, options, args.duration, (args.ref_x, args.ref_alpha), rates_of(plan),
                             args.log, link=link, lockstep=args.lockstep, restore_signals=False,
                             max_sensor_age=args.sensor_timeout, max_command_latency=args.max_lag)
    except ConnectionError as err:
        sys.stderr.write(f"twabr run: {err}; robot not armed\n")
        return EXIT_FAULT
    if args.json:
        print_json(result.report())
    else:
        from twabr_drake.hardware.run_metrics import metric_lines  # start-up: only when a run starts

        limit, unit = options.command_limit(params), "N m" if options.actuator is None else options.actuator.command_unit
        for line in metric_lines(result.figures, limit, unit) if result.figures.get("t_final") is not None \
                else []:
            print(f"twabr run: {line} (the robot's estimate)")
        print(f"twabr run: {timing_summary(result)}")
        print(f"twabr run: {onboard_summary(result)}")
        if args.log:
            print(f"twabr run: logged {result.samples} samples to {args.log}")
    if result.signal is not None:
        sys.stderr.write(f"twabr run: stopped by {signal.Signals(result.signal).name} at t = {result.t_end:.2f} s; "
                         "DISARM sent\n")
    elif result.fault:
        tail = "" if result.timing.get("left_holding") else "; DISARM sent"
        sys.stderr.write(f"twabr run: fault at t = {result.fault_time:.2f} s: {result.message}{tail}\n")
    elif not args.json:
        print(f"twabr run: done at t = {result.t_end:.2f} s, DISARM sent")
    return result.exit_code


def add_parser(sub, func):
    p = sub.add_parser("run", help="the closed loop on the robot (or the emulator), in real time")
    p.add_argument("--port", required=True, metavar="URL", help="pyserial URL: /dev/ttyUSB0, socket://HOST:PORT")
    p.add_argument("--params", metavar="FILE")
    add_controller_arg(p, DEFAULT_CONTROLLER, hardware=True, note="all but the full-state ones act on the observer's estimate")
    add_design_args(p)
    p.add_argument("--duration", type=finite_float("--duration", lo=0, lo_strict=True, hi=MAX_WALL_TIME),
                   default=10.0, metavar="S")
    add_reference_args(p)
    add_shaping_arg(p)
    p.add_argument("--tilt-limit", type=finite_float("--tilt-limit", lo=0, lo_strict=True, hi=MAX_TILT_LIMIT),
                   metavar="RAD", help="fault beyond this tilt (default: the robot file's link: section, else "
                   f"{DEFAULT_TILT_LIMIT})")
    p.add_argument("--log", metavar="FILE.csv", help="stream one row per sample to this CSV file")
    p.add_argument("--sensor-timeout", type=finite_float("--sensor-timeout", lo=0, lo_strict=True, hi=10),
                   metavar="S", help="fault when no valid sensor frame arrived for this long (default: the robot "
                   "file's link: section, else 0.1); given, also the largest sensor age accepted (default: what "
                   "the design's delay margin tolerates, see docs/protocol.md)")
    p.add_argument("--max-lag", type=finite_float("--max-lag", lo=0, lo_strict=True, hi=10),
                   metavar="S", help="fault when the loop falls this far behind real time (default: the robot "
                   "file's link: section, else 0.1); given, also the largest loop delay (sensor sampled to command "
                   "applied) accepted (default: what the design's delay margin tolerates)")
    p.add_argument("--arm-tilt", type=finite_float("--arm-tilt", lo=0, lo_strict=True, hi=1.5),
                   metavar="RAD", help="refuse to arm beyond this tilt (default: the robot file's link: section, "
                   "else 0.2)")
    p.add_argument("--lockstep", action="store_true",
                   help="one control period per exchanged frame, no wall clock (with robot-emulator --lockstep)")
    p.add_argument("--onboard", action="store_true",
                   help="onboard mode (protocol v2): the robot runs its generated controller (twabr codegen, built "
                   "into the firmware); this computer sends ARM, the reference every period and DISARM, and "
                   "checks the robot's TELEMETRY; give the --controller, --params and design flags the C was "
                   "generated with")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO and locked memory")
    p.add_argument("--allow-v1", action="store_true", help="arm a robot that speaks protocol version 1 only (no ack "
                   "echo: its loop latency cannot be measured, only bounded from the ARM round trip); without it "
                   "such a robot is not armed (exit 3)")
    p.add_argument("--json", action="store_true", help="print the run's report as one JSON object")
    add_meshcat_args(p, what="the estimated pose")
    add_rerun_args(p)
    p.add_argument("--excite", action="store_true", help="identification experiment over the whole --duration "
                   "(60 s recommended): a reference chirp and a PRBS dither on the command (N m, V or rad/s^2, sized to "
                   "the actuator's limit) about the reference (twabr_drake/hardware/excitation.py); log it with "
                   "--log for twabr identify")
    p.add_argument("--plot", metavar="FILE.png", help="write a figure of the run (measured x, alpha, theta, "
                   "the reference and the torques, from the log)")
    p.set_defaults(func=func)
