"""``twabr codegen`` and ``twabr simulate --codegen``: the commands' logic, for the CLI to call.

``twabr codegen --controller ... --output DIR [--precision double|single] [--json]``
designs the loop as ``twabr run`` would run it (pole on the sensed state, the
others on the observer; the robot file's ``control:`` section, ``--gains`` and the
design flags), plans the reference of ``--ref-x/--ref-alpha`` (shaped with
``--shape-reference``: the rates go into the C), writes the files and reports
``files``, ``controller``, ``precision``, ``Ts``, ``flash_bytes`` and ``ram_bytes``
(the chain's own objects for a Cortex-M4F, from ``arm-none-eabi-size``; null
without the cross compiler); the text output also names the chain's command (the
actuator's: N m, V or rad/s^2) and its limit.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from twabr_drake.errors import InputError
from twabr_drake.cli.common import command_options, robot_control
from twabr_drake.model.actuators.config import COMMAND_MEANINGS
from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.hardware.run import run_options
from twabr_drake.simulation.closed_loop import design
from twabr_drake.simulation.reference_plan import plan_loop_reference, rates_of
from twabr_drake.codegen.chain import HEADER, SOURCE, CommandSpec, emit
from twabr_drake.io_paths import check_own_files_dir, write_text_atomic

CODEGEN_FILES = (HEADER, SOURCE)  # what --output holds after twabr codegen

# The Cortex-M4F build of the MCU runner (H1's twabr_drake/hardware/mcu.py uses the same).
ARM_CC = "arm-none-eabi-gcc"
ARM_SIZE = "arm-none-eabi-size"
ARM_FLAGS = ("-std=c99", "-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16", "-O2",
             "-ffunction-sections", "-fdata-sections")


def cross_size(files: dict):
    """(flash_bytes, ram_bytes) of the generated ``files`` compiled for a Cortex-M4F:
    text + data and data + bss of their objects (``arm-none-eabi-size``); (None, None)
    without the cross compiler."""
    if shutil.which(ARM_CC) is None or shutil.which(ARM_SIZE) is None:
        return None, None
    with tempfile.TemporaryDirectory(prefix="twabr_size_") as tmp:
        tmp = Path(tmp)
        for name, text in files.items():
            (tmp / name).write_text(text)
        objects = []
        for name in sorted(n for n in files if n.endswith(".c")):
            obj = tmp / (name[:-2] + ".o")
            proc = subprocess.run([ARM_CC, *ARM_FLAGS, "-I", str(tmp), "-c", str(tmp / name), "-o", str(obj)],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"cross-compiling {name} failed:\n{proc.stderr}")
            objects.append(str(obj))
        out = subprocess.run([ARM_SIZE, "-t", *objects], capture_output=True, text=True, check=True).stdout
    text, data, bss = (int(v) for v in out.strip().splitlines()[-1].split()[:3])
    return text + data, data + bss


def codegen_loop(args):
    """(robot, options, design, rates, plan) of the codegen/simulate flags: the loop ``twabr run`` runs."""
    robot, control = robot_control(args)
    params = robot.params
    options = run_options(args.controller, params, command_options(args, control, rotor=getattr(args, "rotor", "lab")),
                          lockstep=True)
    d = design(robot.design_params, options)
    reference = (getattr(args, "ref_x", 0.0), getattr(args, "ref_alpha", 0.0))
    plan = plan_loop_reference(robot.design_params, options, reference, robot.link.tilt_limit,
                               shape=getattr(args, "shape_reference", False), gains=d, on_robot=True)
    return robot, options, d, rates_of(plan), plan


def generate(robot, options, d, rates, precision: str, output=None) -> dict:
    """The files of the loop and the JSON report; written to ``output`` (a directory) if given."""
    files = emit(d, robot.params, options, precision, rates, robot.link, robot.name)
    written = []
    if output is not None:
        out = Path(output)
        if out.exists() and not out.is_dir():
            raise InputError(f"--output {output}: not a directory")
        try:
            out.mkdir(parents=True, exist_ok=True)
            for name, text in files.items():
                write_text_atomic(out / name, text)  # a second run replaces its own files whole
        except OSError as err:
            raise InputError(f"--output {output}: cannot write: {err.strerror}") from None
        written = [str(out / name) for name in files]
    flash, ram = cross_size(files)
    return files, {"files": written or sorted(files), "controller": options.controller, "precision": precision,
                   "Ts": d.Ts, "flash_bytes": flash, "ram_bytes": ram}


def run_codegen(args, print_json) -> int:
    """``twabr codegen``: args.controller, args.output, args.precision, args.json and the design flags
    (``add_design_args``), ``--params``, ``--ref-x``, ``--ref-alpha``, ``--shape-reference``, ``--horizon``."""
    if args.output is not None:  # before the design: a folder of somebody else's files is refused at once
        check_own_files_dir(args.output, CODEGEN_FILES, overwrite=getattr(args, "overwrite", False))
    robot, options, d, rates, plan = codegen_loop(args)
    _, report = generate(robot, options, d, rates, args.precision, args.output)
    if args.json:
        print_json(report)
    else:
        print(f"twabr codegen: {options.controller} for {robot.name} (Ts = {d.Ts:g} s, {args.precision} precision): "
              f"{', '.join(report['files'])}")
        print(f"  {plan.describe()}")
        command = CommandSpec.of(robot.params, options.actuator)
        print(f"  command per wheel: the {COMMAND_MEANINGS[command.type]} ({command.type}), clipped to "
              f"+-{command.limit:g} {command.unit}")
        if report["flash_bytes"] is None:
            print("  size: no arm-none-eabi-gcc here (install gcc-arm-none-eabi for the Cortex-M4F figures)")
        else:
            print(f"  Cortex-M4F: {report['flash_bytes']} bytes of flash, {report['ram_bytes']} bytes of RAM")
    return 0


# simulate flags the SIL loop does not take (its plant is the Lagrange model behind the emulator's sensor frames)
SIL_REFUSED = {"trajectory": "--trajectory", "noise": "--noise", "delay": "--delay", "use_observer": "--observer",
               "log": "--log", "plot": "--plot", "animate": "--animate", "meshcat": "--meshcat"}


def run_simulate_codegen(args, print_json, exit_fell: int = 4) -> int:
    """``twabr simulate --codegen [double|single]``: :func:`simulate_codegen`, its report
    (the simulate JSON's figures), exit code ``exit_fell`` if the robot fell."""
    for name, flag in SIL_REFUSED.items():
        if getattr(args, name, None):
            raise InputError(f"{flag} does not apply with --codegen (the generated chain runs on the emulator's "
                             "sensor frames: quantized encoders and a noisy IMU)")
    if getattr(args, "plant", "lagrange") != "lagrange":
        raise InputError("--plant multibody does not apply with --codegen")
    if getattr(args, "estimator", "luenberger") != "luenberger":
        raise InputError("--estimator kalman does not apply with --codegen (the chain's observer is its design's L)")
    out = simulate_codegen(args, args.codegen)
    if args.json:
        print_json(out)
    if out["fell"]:
        sys.stderr.write(f"twabr simulate: the robot fell over at t = {out['t_final']:.2f} s (exit code {exit_fell})\n")
        return exit_fell
    return 0


def simulate_codegen(args, precision: str = "double", duration=None, theta0=None) -> dict:
    """``twabr simulate --codegen``: the generated chain compiled with the system compiler, in the
    loop with the nonlinear plant through its sensor frames (:func:`twabr_drake.codegen.sil.run_sil_loop`).
    Returns the simulate JSON's figures (``step_metrics`` keys) and ``codegen_precision``."""
    from twabr_drake.codegen.frames import FrameSettings  # only for twabr simulate --codegen, not twabr codegen
    from twabr_drake.codegen.sil import ChainLibrary, compile_library, run_sil_loop  # only for twabr simulate --codegen

    robot, options, d, rates, plan = codegen_loop(args)
    if Nonidealities.from_section(robot.actuator).any or options.deadband_compensation:
        raise InputError(f"{robot.source}: actuator deadband, backlash or coulomb_friction (or "
                         "deadband_compensation) does not apply with --codegen: the SIL loop's plant has no "
                         "nonidealities and the generated chain has no compensation; simulate without --codegen")
    files, report = generate(robot, options, d, rates, precision)
    library = ChainLibrary(compile_library(files), precision)
    frames = FrameSettings(counts_per_rev=robot.sensors.counts_per_rev, seed=getattr(args, "seed", 0))
    run = run_sil_loop(robot.params, library, (args.ref_x, args.ref_alpha),
                       getattr(args, "duration", 10.0) if duration is None else duration,
                       getattr(args, "theta0", 0.02) if theta0 is None else theta0, frames, options.rotor,
                       actuator=options.actuator)
    out = {"controller": options.controller, "codegen": True, "codegen_precision": precision, **run.metrics,
           "reference": [float(args.ref_x), float(args.ref_alpha)], "theta0": run.state[4, 0], "Ts": d.Ts,
           "reference_mode": plan.mode, "reference_ramp_time_s": plan.ramp_time,
           "reference_rates": list(rates or [None, None]), "flash_bytes": report["flash_bytes"],
           "ram_bytes": report["ram_bytes"]}
    if not getattr(args, "json", False):
        m = run.metrics
        print(f"controller {options.controller} (generated C, {precision}): simulated {m['t_final']:.2f} s of the "
              "nonlinear plant through its sensor frames", file=sys.stdout)
        print(f"  {plan.describe()}")
        print("  fell over" if m["fell"] else (f"  settling time: {m['settling_time']:.3f} s"
                                              if m["settling_time"] is not None else "  did not settle"))
    return out
