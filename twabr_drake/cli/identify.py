"""``twabr identify``: the model's lumped parameters from the robot's own logs (issue 20)."""

from __future__ import annotations

from twabr_drake.cli.common import finite_float, print_json


def cmd_identify(args):
    from twabr_drake.hardware.identify import identify_command  # sympy and scipy: only when asked for

    return identify_command(args, print_json)


def add_parser(sub, func):
    p = sub.add_parser("identify", help="identify the robot's parameters from run logs (least squares on the "
                       "Euler-Lagrange regressor)")
    p.add_argument("--log", dest="logs", action="append", required=True, metavar="RUN.csv",
                   help="a log of twabr run --log or simulate --log (give --log more than once for several; "
                   "record them with --excite)")
    p.add_argument("--params", metavar="FILE", help="the prior robot file: kept for what the data cannot tell "
                   "(default: the packaged BalanceBug)")
    p.add_argument("--output", metavar="ROBOT.yaml",
                   help="write the identified robot file (replacing only an earlier result of identify)")
    p.add_argument("--allow-other-robot", action="store_true", help="take logs from another robot than --params, "
                   "or from several robots at once (each log's robot_fingerprint column says which robot it is from; "
                   "without this flag such logs are refused)")
    p.add_argument("--overwrite", action="store_true", help="replace an --output file that identify did not write")
    p.add_argument("--rotor", choices=["lab", "relative"], default="lab", help="rotor inertia convention")
    p.add_argument("--plot", metavar="FILE.png", help="measured vs identified on the held-out data")
    p.add_argument("--mass", type=finite_float("--mass", lo=0, lo_strict=True, hi=700), metavar="KG",
                   help="the robot's weighed mass M + 2 m (kg): fixes the scale a DC motor's voltage or a stepper's "
                   "acceleration input leaves open (default: the prior's)")
    p.add_argument("--columns", metavar="MAP", help="a log of other firmware: which column is which signal, "
                   "key=column[:unit],... (a leading - flips a sign) or a YAML file of key: column[:unit]; keys t, "
                   "theta, theta_dot, x, alpha or wheel_r, wheel_l or wheel_rate_r, wheel_rate_l, u_r, u_l (the "
                   "command: N m, V, duty, %%, rad/s^2); units s ms us, m cm mm, rad mrad deg rev counts, rad/s deg/s "
                   "rpm counts/s")
    p.add_argument("--json", action="store_true", help="print one JSON object (also when identify refuses)")
    p.set_defaults(func=func)
