"""``twabr linearize`` (lab Q1) and ``twabr discretize`` (lab Q2)."""

from __future__ import annotations

import numpy as np

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import controllability, linearize, observability, output_matrix
from twabr_drake.cli.common import finite_float, format_matrix, print_json
from twabr_drake.model.robot_file import load_robot
from twabr_drake.model.plant import MEASUREMENT_NAMES, STATE_NAMES


def add_model_args(p):
    p.add_argument("--params", metavar="FILE")
    p.add_argument("--equilibrium", choices=["upright", "downward"], default="upright")
    p.add_argument("--rotor", choices=["lab", "relative"], default="lab")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _linear_report(args, discrete):
    robot = load_robot(args.params)  # its actuator: the model's input is the actuator's command
    params, actuator = robot.params, robot.actuator
    A, B = linearize(params, args.equilibrium, args.rotor, actuator)
    C = output_matrix()
    eig = np.linalg.eigvals(A)
    eig = eig[np.lexsort((eig.imag, eig.real))]
    ctrb, obsv = controllability(A, B), observability(A, C)
    result = {
        "equilibrium": args.equilibrium, "rotor": args.rotor, "actuator": actuator.type,
        "input_unit": actuator.command_unit, "command_unit": actuator.command_unit,
        "state_names": list(STATE_NAMES), "input_names": list(actuator.command_names),
        "output_names": list(MEASUREMENT_NAMES),
        "A": A, "B": B, "C": C, "D": np.zeros((C.shape[0], B.shape[1])), "dt": 0.0,
        "eigenvalues": [[float(e.real), float(e.imag)] for e in eig],
        "eigenvalues_re": eig.real, "eigenvalues_im": eig.imag,
        "controllable": ctrb.full_rank, "observable": obsv.full_rank,
        "controllability_rank": ctrb.rank, "controllability_condition": ctrb.condition_number,
        "observability_rank": obsv.rank, "observability_condition": obsv.condition_number,
        # the rank and the conditions above are of the scaled model (analysis.linearize.scaled_model); these, in
        # the model's own units, say how far apart its modes are, not whether it is controllable
        "controllability_condition_unscaled": ctrb.unscaled_condition_number,
        "observability_condition_unscaled": obsv.unscaled_condition_number,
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
        print_json(result)
        return 0
    title = "Discretized" if discrete else "Linearized"
    inputs = actuator.command_names
    print(f"{title} TWABR about {args.equilibrium} (rotor: {args.rotor}), x_dot = A x + B u, "
          f"u = [{', '.join(inputs)}] "
          + (f"the wheel torques ({actuator.command_unit})" if actuator.is_ideal_torque else
             f"the {actuator.type}'s {actuator.command_meaning} ({actuator.command_unit})"))
    print(format_matrix("A", A, STATE_NAMES, STATE_NAMES))
    print(format_matrix(f"B (per {actuator.command_unit})", B, STATE_NAMES, inputs))
    print(format_matrix("C", C, MEASUREMENT_NAMES, STATE_NAMES))
    print("open-loop poles (1/s): " + ", ".join(f"{e.real:.6g}{e.imag:+.6g}j" if e.imag else f"{e.real:.6g}"
                                               for e in eig))
    print(f"controllable: {ctrb.full_rank} (rank {ctrb.rank}, condition {ctrb.condition_number:.3g}); "
          f"observable from {list(MEASUREMENT_NAMES)}: {obsv.full_rank} (rank {obsv.rank}, "
          f"condition {obsv.condition_number:.3g}); judged on the model scaled in its states, "
          f"inputs, outputs and time (unscaled conditions {ctrb.unscaled_condition_number:.3g}, "
          f"{obsv.unscaled_condition_number:.3g})")
    if discrete:
        print(f"\nzero-order hold, Ts = {result['Ts']} s: x(k+1) = A_d x(k) + B_d u(k)")
        print(format_matrix("A_d", result["Ad"], STATE_NAMES, STATE_NAMES))
        print(format_matrix(f"B_d (per {actuator.command_unit})", result["Bd"], STATE_NAMES, inputs))
    return 0


def cmd_linearize(args):
    return _linear_report(args, discrete=False)


def cmd_discretize(args):
    return _linear_report(args, discrete=True)


def add_parsers(sub, linearize_func, discretize_func):
    p = sub.add_parser("linearize", help="A, B about an equilibrium (lab Q1)")
    add_model_args(p)
    p.set_defaults(func=linearize_func)

    p = sub.add_parser("discretize", help="zero-order-hold A_d, B_d (lab Q2)")
    add_model_args(p)
    p.add_argument("--Ts", type=finite_float("--Ts", lo=1e-5, hi=1.0), metavar="SECONDS",
                   help="sample time (default: sample_time of the parameter file)")
    p.set_defaults(func=discretize_func)
