"""``twabr design``: K, N (K_i, L) and the closed-loop poles of one controller, a
``control:`` section to write, and ``--auto`` tuning on the nonlinear plant."""

from __future__ import annotations

from twabr_drake.errors import InputError

import numpy as np


def closed_loop_poles(d):
    """eig of the sampled state feedback (with the integrator for LQI), z."""
    from twabr_drake.analysis.poles import sort_poles
    from twabr_drake.controllers.reference_shaping import loop_matrices

    F, _, _ = loop_matrices(d.A_d, d.B_d, d.K, d.N, d.K_i, d.Ts, d.model.C_track)
    return sort_poles(np.linalg.eigvals(F))


def check_gains_output(path, robot) -> None:
    """``--output`` may replace a gains file, never a robot file (the --params one or another)."""
    import os

    from twabr_drake.model.yaml_input import read_yaml, short_path

    if not os.path.isfile(path):
        return
    if robot.source and os.path.isfile(robot.source) and os.path.samefile(path, robot.source):
        raise InputError(f"--output {short_path(path)}: is the robot file of --params; write the gains to another "
                         "file (use it with --gains, or paste its control: section)")
    try:
        data = read_yaml(path, "--output")
    except ValueError:
        data = None
    if not isinstance(data, dict) or set(data) - {"control"}:
        raise InputError(f"--output {short_path(path)}: exists and is not a gains file (a control: section alone); "
                         "give a new file name")


def run_design(args, print_json) -> int:
    import yaml

    from twabr_drake.analysis.poles import as_pairs, sort_poles
    from twabr_drake.cli_options import loop_options, robot_control
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.options import control_section

    robot, control = robot_control(args)
    params = robot.params
    if args.output:
        check_gains_output(args.output, robot)
    if args.maneuver is not None and not args.auto:
        raise InputError("--maneuver is the step --auto tunes for; add --auto (or drop --maneuver)")
    options = loop_options(control, args.controller, rotor=args.rotor, use_observer=args.observer)
    auto = None
    if args.auto:
        from twabr_drake.studies.autotune import autotune

        if args.maneuver is None:
            raise InputError("--auto needs --maneuver X_R,ALPHA_R (m, rad)")
        from twabr_drake.controllers.options import FEEDFORWARDS

        # a feedforward the user chose (file or flag) is kept; else --auto tries both
        feedforwards = FEEDFORWARDS if control.feedforward is None else (control.feedforward,)
        auto = autotune(params, options, args.maneuver, args.theta0, args.duration, tilt_limit=robot.link.tilt_limit,
                        feedforwards=feedforwards)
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
                       "tried": [{"scale": t.scale, "ok": t.ok, "reason": t.reason,
                                  "settling_time": t.metrics["settling_time"] if t.metrics else None}
                                 for t in auto.tried]}
    if args.output:
        with open(args.output, "w") as f:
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
        print(f"--auto: scale {b.scale:.3g} settles the maneuver {list(args.maneuver)} in "
              f"{b.metrics['settling_time']:.2f} s (max |torque| {b.metrics['max_abs_torque']:.3f} N m, "
              f"max |theta| {b.metrics['max_abs_theta']:.3f} rad); faster is limited by {auto.limited_by}")
    if args.output:
        print(f"wrote the control: section to {args.output}")
    return 0
