"""``twabr robot-emulator``: the nonlinear robot behind the wire protocol."""

from __future__ import annotations

import signal

from twabr_drake.cli.common import MAX_WALL_TIME, finite_float, flag_at, int_in_range
from twabr_drake.model.actuators.nonideal import MAX_BACKLASH, MAX_COULOMB_FRICTION, MAX_DEADBAND
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator, serve_pty, serve_tcp
from twabr_drake.errors import InputError
from twabr_drake.model.actuators.config import STEPPER
from twabr_drake.model.robot_file import load_robot
from twabr_drake.model.sensors import WHEELS
from twabr_drake.model.settings import DEFAULT_COUNTS_PER_REV, SENSOR_FRAMES_PER_PERIOD


DEFAULT_THETA0 = 0.02  # rad, the robot's tilt before the first ARM
STAND_TILT = 0.1  # rad, the body's lean on a bring-up stand (forward; check-robot reads the IMU's heading from it)


def cmd_robot_emulator(args):
    robot = load_robot(args.params)
    params = robot.params
    if args.pullout_scale != 1.0 and robot.actuator.type != STEPPER:
        raise InputError(f"--pullout-scale {args.pullout_scale:g} is for a stepper robot (actuator: type stepper); "
                         f"{robot.source} has actuator type {robot.actuator.type}")
    # by default the robot file's encoders (and the emulator's rate per control period)
    counts = robot.sensors.counts_per_rev if args.counts_per_rev is None else args.counts_per_rev
    theta0 = args.theta0 if args.theta0 is not None else STAND_TILT if args.on_stand else DEFAULT_THETA0
    settings = EmulatorSettings(counts_per_rev=counts, sensor_rate=args.sensor_rate,
                                accel_noise=args.accel_noise, gyro_noise=args.gyro_noise, gyro_bias=args.gyro_bias,
                                drop=args.drop, corrupt=args.corrupt, latency=args.latency,
                                disconnect_after=args.disconnect_after, theta0=theta0, seed=args.seed,
                                max_time=args.max_time, raise_flags=tuple(args.raise_flag),
                                encoder_jump=args.encoder_jump, swap_wheels=args.swap_wheels,
                                invert_encoder=tuple(args.invert_encoder), invert_motor=tuple(args.invert_motor),
                                imu_rotation=args.imu_rotation, on_stand=args.on_stand,
                                pullout_scale=args.pullout_scale, deadband=args.deadband, backlash=args.backlash,
                                coulomb_friction=args.coulomb_friction, hold_timeout=args.hold_timeout,
                                run_out=args.run_out)
    if args.firmware or args.controller_dir:
        from twabr_drake.hardware.firmware_emulator import make_emulator  # start-up: --firmware, --controller-dir only

        emulator = make_emulator(params, settings, truth_path=args.truth, firmware=True,
                                 controller_dir=args.controller_dir, actuator=robot.actuator)
    else:
        emulator = RobotEmulator(params, settings, truth_path=args.truth, actuator=robot.actuator)
    if args.lockstep:
        emulator.frames_per_period()  # refused here, not when a host connects
    if args.realtime:  # a robot's MCU has a CPU of its own: the emulated one asks for the same
        from twabr_drake.hardware.run import request_realtime  # start-up: --realtime only

        print(f"robot-emulator: {request_realtime()}", flush=True)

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


def add_parser(sub, func):
    p = sub.add_parser("robot-emulator", help="the nonlinear robot behind the wire protocol, in real time")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--listen", metavar="HOST:PORT", help="TCP server (connect with socket://HOST:PORT); "
                       "port 0 picks a free one, printed on stdout")
    where.add_argument("--pty", action="store_true", help="create a pseudo-terminal and print its path")
    p.add_argument("--params", metavar="FILE")
    p.add_argument("--counts-per-rev", type=int_in_range("--counts-per-rev", 1, 10**7), default=None,
                   help="encoder counts per wheel revolution (default: the robot file's sensors:, else "
                   f"{DEFAULT_COUNTS_PER_REV})")
    p.add_argument("--sensor-rate", type=finite_float("--sensor-rate", lo=1, hi=10000), default=None,
                   metavar="HZ", help=f"sensor frames per second (default: {SENSOR_FRAMES_PER_PERIOD} per control "
                   "period, 200 Hz for the BalanceBug)")
    p.add_argument("--accel-noise", type=finite_float("--accel-noise", lo=0, hi=100), default=0.04, metavar="M/S2")
    p.add_argument("--gyro-noise", type=finite_float("--gyro-noise", lo=0, hi=10), default=0.002, metavar="RAD/S")
    p.add_argument("--gyro-bias", type=finite_float("--gyro-bias", lo=-10, hi=10), default=0.005, metavar="RAD/S",
                   help="the pitch gyro's zero-rate offset (default 0.005; check-robot reports one beyond 0.05)")
    p.add_argument("--drop", type=finite_float("--drop", lo=0, hi=1), default=0.0, metavar="P")
    p.add_argument("--corrupt", type=finite_float("--corrupt", lo=0, hi=1), default=0.0, metavar="P")
    p.add_argument("--latency", type=finite_float("--latency", lo=0, hi=10), default=0.0, metavar="S")
    p.add_argument("--disconnect-after", type=finite_float("--disconnect-after", lo=0, hi=MAX_WALL_TIME),
                   metavar="S")
    p.add_argument("--theta0", type=finite_float("--theta0", lo=-1.5, hi=1.5), default=None, metavar="RAD",
                   help=f"initial tilt, held until the first ARM (default {DEFAULT_THETA0}); with --on-stand the "
                   f"body's lean on the stand (default {STAND_TILT}, forward)")
    p.add_argument("--truth", metavar="FILE.csv", help="log the true state every sample")
    p.add_argument("--seed", type=int_in_range("--seed", 0, 2**31 - 1), default=0)
    p.add_argument("--max-time", type=finite_float("--max-time", lo=0, lo_strict=True, hi=MAX_WALL_TIME),
                   default=3600.0,
                   metavar="S", help="stop by itself after this long")
    p.add_argument("--lockstep", action="store_true",
                   help="advance one control period per host frame, no wall clock (pair with twabr run --lockstep)")
    p.add_argument("--raise-flag", type=flag_at, action="append", default=[], metavar="NAME:T",
                   help="fault injection: report FELL (fell) or WATCHDOG (watchdog) from robot time T s on")
    p.add_argument("--encoder-jump", type=finite_float("--encoder-jump", lo=0, hi=MAX_WALL_TIME), metavar="T",
                   help="fault injection: the right encoder reads 2^31 - 1 from robot time T s on")
    p.add_argument("--firmware", action="store_true",
                   help="run the reference firmware (firmware/, C, compiled with gcc) as the robot's logic; "
                   "the physics stays the plant's")
    p.add_argument("--hold-timeout", type=finite_float("--hold-timeout", lo=0, hi=86400), default=0.0, metavar="S",
                   help="with --controller-dir: a robot that lost its host holds in place (HOLD); after S s of "
                   "holding it stops (zero torque, disarmed; default 0: it holds until a fall or a DISARM)")
    p.add_argument("--run-out", type=finite_float("--run-out", lo=0, hi=3600), default=10.0, metavar="S",
                   help="after the host left: emulate a robot that still balances (HOLD) this long; one that "
                   "stopped is emulated until it lies on the floor or 5 s (default 10)")
    p.add_argument("--realtime", action="store_true", help="ask for SCHED_FIFO and locked memory, as a robot's "
                   "own CPU would run (root, CAP_SYS_NICE or chrt)")
    p.add_argument("--controller-dir", metavar="DIR",
                   help="with --firmware: build in this twabr codegen output, so the robot also accepts ARM "
                   "in onboard mode (protocol v2)")
    wiring = p.add_argument_group("wiring faults (twabr check-robot finds them; any combination)")
    wiring.add_argument("--on-stand", action="store_true", help="the robot on a bring-up stand: wheels off the "
                        "ground spinning freely (wheel and rotor inertia, the robot file's c_r, c_l), body held "
                        "still at --theta0")
    wiring.add_argument("--swap-wheels", action="store_true", help="the two wheels' motor and encoder cables "
                        "exchanged (TORQUE T_r drives the left wheel, enc_r reads the left wheel)")
    wiring.add_argument("--invert-encoder", choices=WHEELS, action="append", default=[], metavar="r|l",
                        help="that wheel's encoder counts backwards (repeat for both)")
    wiring.add_argument("--invert-motor", choices=WHEELS, action="append", default=[], metavar="r|l",
                        help="that wheel's motor turns backwards (repeat for both)")
    wiring.add_argument("--imu-rotation", type=finite_float("--imu-rotation", lo=-360, hi=360), default=0.0,
                        metavar="DEG", help="the IMU mounted turned by DEG about the body's vertical axis, "
                        "counter-clockwise seen from above (180: facing backwards); its accelerometer and gyro "
                        "axes turn with it")
    p.add_argument("--pullout-scale", type=finite_float("--pullout-scale", lo=0, lo_strict=True, hi=10),
                   default=1.0, metavar="F", help="a stepper robot (actuator: type stepper): its pull-out torque "
                   "is F times the robot file's (a weaker supply): past it the robot loses steps and sets the "
                   "STEPS_LOST flag (default 1)")
    faults = p.add_argument_group("actuator nonidealities, on the physical wheels (model/actuators/nonideal.py; "
                                  "flags only: the robot file's actuator: keys are what the host compensates)")
    faults.add_argument("--deadband", type=finite_float("--deadband", lo=0, hi=MAX_DEADBAND), default=0.0,
                        metavar="NM", help="motor deadband, N m: a torque command of at most NM gives none, a "
                        "larger one the command minus NM (a dead zone; default 0)")
    faults.add_argument("--backlash", type=finite_float("--backlash", lo=0, hi=MAX_BACKLASH), default=0.0,
                        metavar="RAD", help="gear backlash, rad (radians, not degrees: 0.5 deg is 0.00873), the "
                        "total play between the rotor and the wheel (default 0)")
    faults.add_argument("--coulomb-friction", type=finite_float("--coulomb-friction", lo=0,
                                                                hi=MAX_COULOMB_FRICTION),
                        default=0.0, metavar="NM", help="Coulomb friction, N m, against each wheel's rotation "
                        "relative to the body (default 0)")
    p.set_defaults(func=func)
