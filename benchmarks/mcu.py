"""The generated controller on an emulated Cortex-M4F (QEMU mps2-an386): size and cost per step.

For each controller and precision: the chain generated for the packaged
BalanceBug (its 1 m, pi/2 maneuver planned as ``twabr run`` plans it, or with
``--step`` as a plain step) runs over the sensor frames of that maneuver
recorded from the Python host chain in the loop
(``twabr_drake.codegen.sil.run_python_loop``: 0.5 s of calibration frames at
rest, then one frame per 10 ms period), on QEMU under ``-icount shift=0``
(H1's runner, ``twabr_drake/hardware/mcu.py``). Prints ``flash_bytes`` and
``ram_bytes`` of the chain's own objects (``arm-none-eabi-size``: text + data,
data + bss), ``instructions_per_step`` (median and max over the steps, from
SysTick: a deterministic instruction count, not a cycle-accurate time) and
whether the issue's targets are met: linear controllers under 3,000
instructions per step and 16 KiB of flash in single precision; MPC (N = 20)
under 168,000 instructions per step and 256 KiB of flash.

    python benchmarks/mcu.py [--json] [--controllers pole,observer,lqr,lqi,mpc] [--duration S] [--step]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

LINEAR_TARGET = {"instructions_per_step": 3000, "flash_bytes": 16 * 1024}  # single precision
MPC_TARGET = {"instructions_per_step": 168_000, "flash_bytes": 256 * 1024}  # N = 20
MANEUVER = (1.0, math.pi / 2)


def recorded_frames(controller: str, robot_name: str = "balancebug", duration: float = 7.0, step: bool = False):
    """(setup, calibration frames, step frames) of the maneuver through the Python host chain:
    planned as ``twabr run`` plans it (``step``: as a plain step, the simulation's plan: for
    MPC the worst case, its torque box and soft bounds active over the first samples)."""
    from twabr_drake.controllers.options import loop_options
    from twabr_drake.codegen.frames import FrameSettings
    from twabr_drake.codegen.sil import run_python_loop
    from twabr_drake.hardware.run import run_options
    from twabr_drake.controllers.control_section import load_robot
    from twabr_drake.simulation.closed_loop import design
    from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of

    robot = load_robot(robot_name)
    mpc = {"horizon": 20} if controller == "mpc" else {}
    options = run_options(controller, robot.params, loop_options(robot.control, controller, mpc=mpc), lockstep=True)
    d = design(robot.params, options)
    rates = None if step else rates_of(plan_loop_reference(robot.params, options, MANEUVER, shape=True, gains=d,
                                                           on_robot=True))
    run = run_python_loop(robot.params, options, d, MANEUVER, rates, duration, 0.02,
                          FrameSettings(counts_per_rev=robot.sensors.counts_per_rev), robot.link)
    return (robot, options, d, rates), run.calibration, run.frame.T


def measure(controller: str, precision: str, setup, calibration, frames) -> dict:
    from twabr_drake.codegen.chain import emit
    from twabr_drake.hardware import mcu

    robot, options, d, rates = setup
    files = emit(d, robot.params, options, precision, rates, robot.link, robot.name)
    with tempfile.TemporaryDirectory(prefix="twabr_mcu_") as tmp:
        for name, text in files.items():
            (Path(tmp) / name).write_text(text)
        frames_all = [tuple(int(v) for v in f) for f in [*calibration, *frames]]
        result = mcu.run_on_mcu(tmp, frames_all, calibration=len(calibration), reference=MANEUVER)
    steps = result.instructions
    return {"controller": controller, "precision": precision, "flash_bytes": int(result.flash_bytes),
            "ram_bytes": int(result.ram_bytes), "instructions_per_step_median": float(np.median(steps)),
            "instructions_per_step_max": int(np.max(steps)), "steps": int(steps.size),
            "torque": result.torque, "files": files}


def targets(rows) -> list:
    """One line per target: met or not, with the figures."""
    lines = []
    for row in rows:
        if row["controller"] == "mpc":
            target = MPC_TARGET
        elif row["precision"] == "single":
            target = LINEAR_TARGET
        else:
            continue
        ok_i = row["instructions_per_step_max"] < target["instructions_per_step"]
        ok_f = row["flash_bytes"] < target["flash_bytes"]
        lines.append({"controller": row["controller"], "precision": row["precision"],
                      "met": bool(ok_i and ok_f),
                      "text": f"{row['controller']} ({row['precision']}): {row['instructions_per_step_max']} "
                              f"instructions per step at most (median {row['instructions_per_step_median']:.0f}; "
                              f"target < {target['instructions_per_step']}) {'met' if ok_i else 'NOT met'}, "
                              f"{row['flash_bytes']} bytes of flash (target < {target['flash_bytes']}) "
                              f"{'met' if ok_f else 'NOT met'}, {row['ram_bytes']} bytes of RAM"})
    return lines


def main(argv=None) -> int:
    from twabr_drake.hardware import mcu

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--controllers", default="pole,observer,lqr,lqi,mpc")
    parser.add_argument("--duration", type=float, default=7.0, help="s of the maneuver recorded (default 7)")
    parser.add_argument("--step", action="store_true",
                        help="record the maneuver as a plain step (simulate's plan) instead of run's plan (shaped "
                             "where its nominal peak torque passes 0.9 of the limit): MPC's worst case")
    args = parser.parse_args(argv)
    missing = mcu.toolchain_missing()
    if missing:
        print(f"benchmarks/mcu.py: {missing}", file=sys.stderr)
        return 1
    rows = []
    for controller in args.controllers.split(","):
        setup, calibration, frames = recorded_frames(controller, duration=args.duration, step=args.step)
        for precision in ("single", "double"):
            row = measure(controller, precision, setup, calibration, frames)
            row.pop("torque"), row.pop("files")
            rows.append(row)
            if not args.json:
                print(f"{controller:9s} {precision:6s} flash {row['flash_bytes']:6d} B  RAM {row['ram_bytes']:5d} B  "
                      f"instructions/step median {row['instructions_per_step_median']:8.0f}  max "
                      f"{row['instructions_per_step_max']:8d}  ({row['steps']} steps)", flush=True)
    lines = targets(rows)
    if args.json:
        print(json.dumps({"results": rows, "targets": lines}, indent=1))
    else:
        for line in lines:
            print(line["text"])
    return 0


if __name__ == "__main__":
    sys.exit(main())
