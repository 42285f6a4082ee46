"""A generated controller on an emulated Cortex-M4F: QEMU's ``mps2-an386`` board.

:func:`run_on_mcu` builds a controller directory (``twabr_controller.h`` and its ``*.c``, the
output of ``twabr codegen``) with ``firmware/mcu/`` (startup, linker script, UART0, SysTick,
semihosting) and a recorded sequence of sensor frames compiled in as a ``const`` table, runs it
under ``qemu-system-arm -icount shift=0`` with a timeout, and parses what it prints over UART0:
per control step the two torques and the estimate (the exact bits of each ``twabr_real``) and
the SysTick count of ``twabr_controller_step``.

Under ``-icount shift=0`` every instruction takes 1 ns of virtual time and the board's core
clock is 25 MHz, so one SysTick count is 40 instructions (:data:`INSTRUCTIONS_PER_TICK`, checked
on every run against a loop of a million instructions): the counts are deterministic instruction counts, not a
cycle-accurate time. Requires Debian's ``gcc-arm-none-eabi``, ``libnewlib-arm-none-eabi`` and
``qemu-system-arm`` (:func:`toolchain_missing` says what is not there).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from twabr_drake.errors import InputError
from twabr_drake.hardware import protocol
from twabr_drake.hardware.firmware_core import firmware_dir

CC = "arm-none-eabi-gcc"
SIZE = "arm-none-eabi-size"
QEMU = "qemu-system-arm"
MACHINE = "mps2-an386"
CPU_FLAGS = ("-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=hard", "-mfpu=fpv4-sp-d16")
# -Werror: the code that runs on the robot builds warning-free, or not at all
CFLAGS = ("-std=c99", "-Wall", "-Wextra", "-Werror", "-ffunction-sections", "-fdata-sections")
LDFLAGS = ("-Wl,--gc-sections", "--specs=nano.specs", "--specs=nosys.specs", "-nostartfiles")
MCU_SOURCES = ("mcu/startup.c", "mcu/mcu_io.c", "mcu/bench_main.c")
CORE_MCU_SOURCES = ("mcu/startup.c", "mcu/mcu_io.c", "mcu/core_main.c", "twabr_link.c", "twabr_robot.c")
LINKER_SCRIPT = "mcu/mps2_an386.ld"
CORE_CLOCK_HZ = 25_000_000  # the mps2 boards' core clock in QEMU
INSTRUCTIONS_PER_TICK = 1_000_000_000 // CORE_CLOCK_HZ  # 40 at -icount shift=0 (1 ns per instruction)
CAL_INSTRUCTIONS = 1_000_000  # bench_main.c's calibration loop
MAX_FRAMES = 200_000


class McuError(RuntimeError):
    """The cross build failed, QEMU timed out, or the program did not finish its output."""


def _which_all():
    return {tool: shutil.which(tool) for tool in (CC, SIZE, QEMU)}


def toolchain_missing() -> str | None:
    """None if the cross compiler, newlib and QEMU are installed; else one line naming what is missing."""
    tools = _which_all()
    missing = [name for name, path in tools.items() if path is None]
    if missing:
        return (f"missing {', '.join(missing)} (Debian: apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi "
                "qemu-system-arm)")
    libm = subprocess.run([CC, *CPU_FLAGS, "--specs=nano.specs", "-print-file-name=libm.a"], capture_output=True,
                          text=True).stdout.strip()
    if not os.path.isabs(libm) or not os.path.isfile(libm):
        return "missing newlib for arm-none-eabi (Debian: apt-get install libnewlib-arm-none-eabi)"
    return None


@dataclasses.dataclass
class McuResult:
    torque: np.ndarray  # (n_steps, 2) N m, the exact twabr_real values
    estimate: np.ndarray  # (n_steps, 6), twabr_controller_estimate() after each step
    systick: np.ndarray  # (n_steps,) SysTick counts of each twabr_controller_step
    instructions: np.ndarray  # systick * INSTRUCTIONS_PER_TICK
    calibration_ticks: int  # SysTick counts of CAL_INSTRUCTIONS instructions
    precision: str  # "single" | "double"
    flash_bytes: int  # the controller's objects: text + data
    ram_bytes: int  # the controller's objects: data + bss (no stack)
    image_flash_bytes: int  # the whole image, frame table included
    image_ram_bytes: int
    elf: Path
    uart: str


def _controller_sources(controller_dir, extra_sources) -> list[Path]:
    controller_dir = Path(controller_dir)
    if not (controller_dir / "twabr_controller.h").is_file():
        raise InputError(f"controller_dir {str(controller_dir)!r} must hold twabr_controller.h "
                         "(the output of `twabr codegen`)")
    return sorted(controller_dir.glob("*.c")) + [Path(s) for s in extra_sources]


def _frames_c(frames, calibration: int, reference) -> str:
    frames = [tuple(int(v) for v in f[:len(protocol.SENSOR_FIELDS)]) for f in frames]
    if not frames:
        raise InputError("frames must hold at least one sensor frame")
    if len(frames) > MAX_FRAMES:
        raise InputError(f"frames must hold at most {MAX_FRAMES} sensor frames, got {len(frames)}")
    if not 0 <= calibration <= len(frames):
        raise InputError(f"calibration must be in [0, {len(frames)}] frames, got {calibration!r}")
    ref = np.asarray(reference, dtype=float)
    steps = len(frames) - calibration
    if ref.shape == (2,):
        ref = ref[None, :]
    elif ref.shape != (steps, 2):
        raise InputError(f"reference must be one (x_r, alpha_r) pair or one per step ({steps}), got shape {ref.shape}")
    if not np.all(np.isfinite(ref)):
        raise InputError("reference must be finite")
    rows = ",\n".join(f"  {{{t}u, {er}, {el}, {{{ax}, {ay}, {az}}}, {{{gx}, {gy}, {gz}}}, {fl}u}}"
                      for t, er, el, ax, ay, az, gx, gy, gz, fl in frames)
    refs = ",\n".join(f"  {{{x!r}, {a!r}}}" for x, a in ref.tolist())
    return ("/* written by twabr_drake/hardware/mcu.py: the recorded sensor frames */\n"
            "#include \"twabr_controller.h\"\n"
            f"const twabr_sensor_t twabr_mcu_frames[] = {{\n{rows}\n}};\n"
            f"const uint32_t twabr_mcu_n_frames = {len(frames)}u;\n"
            f"const uint32_t twabr_mcu_n_calib = {calibration}u;\n"
            f"const uint32_t twabr_mcu_n_refs = {len(ref)}u;\n"
            f"const double twabr_mcu_refs[][2] = {{\n{refs}\n}};\n")


def _run(cmd, what, timeout=None):
    try:
        proc = subprocess.run([str(c) for c in cmd], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as err:
        tail = (err.stdout or b"")[-2000:]
        raise McuError(f"{what} timed out after {timeout} s; output tail:\n"
                       f"{tail.decode(errors='replace') if isinstance(tail, bytes) else tail}") from None
    if proc.returncode != 0:
        raise McuError(f"{what} failed ({proc.returncode}):\n{' '.join(map(str, cmd))}\n"
                       f"{proc.stderr[-4000:]}{proc.stdout[-2000:]}")
    return proc


def _sizes(paths) -> tuple[int, int]:
    """(text + data, data + bss) summed over object files or an ELF (arm-none-eabi-size, Berkeley format)."""
    out = _run([SIZE, "-B", *paths], "arm-none-eabi-size").stdout.splitlines()[1:]
    text = data = bss = 0
    for line in out:
        fields = line.split()
        text, data, bss = text + int(fields[0]), data + int(fields[1]), bss + int(fields[2])
    return text + data, data + bss


def _check_toolchain():
    missing = toolchain_missing()
    if missing:
        raise McuError(missing)


def controller_size(controller_dir, extra_sources=(), cflags=(), opt: str = "-O2") -> tuple[int, int]:
    """(flash_bytes, ram_bytes) of the controller's own objects built for the Cortex-M4F:
    text + data and data + bss from ``arm-none-eabi-size`` (no stack, no C library)."""
    _check_toolchain()
    sources = _controller_sources(controller_dir, extra_sources)
    with tempfile.TemporaryDirectory(prefix="twabr-mcu-size-") as tmp:
        objects = []
        for i, src in enumerate(sources):
            obj = Path(tmp) / f"{i}_{src.stem}.o"
            _run([CC, *CPU_FLAGS, *CFLAGS, opt, *cflags, f"-I{controller_dir}", "-c", src, "-o", obj],
                 f"arm-none-eabi-gcc {src.name}")
            objects.append(obj)
        return _sizes(objects)


def build_image(controller_dir, frames, calibration: int = 0, reference=(0.0, 0.0), extra_sources=(), cflags=(),
                opt: str = "-O2", workdir=None) -> Path:
    """The ELF image for QEMU: firmware/mcu + the controller + the frame table; its path."""
    _check_toolchain()
    sources = _controller_sources(controller_dir, extra_sources)
    work = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="twabr-mcu-"))
    work.mkdir(parents=True, exist_ok=True)
    table = work / "twabr_mcu_frames.c"
    table.write_text(_frames_c(frames, calibration, reference))
    fw = firmware_dir()
    elf = work / "app.elf"
    _run([CC, *CPU_FLAGS, *CFLAGS, opt, *cflags, f"-I{controller_dir}", f"-I{fw / 'mcu'}",
          *(fw / s for s in MCU_SOURCES), *sources, table, f"-T{fw / LINKER_SCRIPT}", *LDFLAGS,
          f"-Wl,-Map={work / 'app.map'}", "-o", elf, "-lm"], "arm-none-eabi-gcc (image)")
    return elf


def _real(text: str) -> float:
    if len(text) == 8:
        return float(np.frombuffer(int(text, 16).to_bytes(4, "little"), dtype="<f4")[0])
    if len(text) == 16:
        return float(np.frombuffer(int(text, 16).to_bytes(8, "little"), dtype="<f8")[0])
    raise McuError(f"unexpected value {text!r} in the MCU's output")


def qemu_command(elf) -> list[str]:
    return [QEMU, "-M", MACHINE, "-nographic", "-monitor", "none", "-icount", "shift=0",
            "-semihosting-config", "enable=on,target=native", "-serial", "stdio", "-kernel", str(elf)]


def run_image(elf, timeout: float = 120.0) -> str:
    """Run an image on QEMU until it exits through semihosting; its UART output."""
    _check_toolchain()
    return _run(qemu_command(elf), "qemu-system-arm", timeout=timeout).stdout


def parse_output(uart: str):
    """(calibration ticks, steps) from the UART text; each step (ticks, torque[2], estimate[6], hex width)."""
    cal, steps, end = None, [], None
    for line in uart.splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "CAL":
            cal = int(fields[1])
        elif fields[0] == "S" and len(fields) == 11:
            if int(fields[1]) != len(steps):
                raise McuError(f"step {fields[1]} out of order in the MCU's output")
            steps.append((int(fields[2]), [_real(v) for v in fields[3:5]], [_real(v) for v in fields[5:11]],
                          len(fields[3])))
        elif fields[0] == "END":
            end = int(fields[1])
        elif fields[0] == "FAULT":
            raise McuError(f"the MCU faulted; output tail:\n{uart[-2000:]}")
    if cal is None or end is None or end != len(steps):
        raise McuError(f"the MCU's output is incomplete; tail:\n{uart[-2000:]}")
    return cal, steps


def run_on_mcu(controller_dir, frames, *, calibration: int = 0, reference=(0.0, 0.0), extra_sources=(), cflags=(),
               opt: str = "-O2", timeout: float = 120.0, workdir=None) -> McuResult:
    """Run a generated controller on the emulated Cortex-M4F over recorded sensor frames.

    The first ``calibration`` frames go to ``twabr_controller_calibrate``, then ``arm`` and
    ``set_reference`` are called once (or ``set_reference`` before every step, when ``reference``
    holds one (x_r, alpha_r) pair per step), and every remaining frame is one
    ``twabr_controller_step``. ``frames``: 10-tuples in SENSOR order (``protocol.SENSOR_FIELDS``).
    """
    elf = build_image(controller_dir, frames, calibration, reference, extra_sources, cflags, opt, workdir)
    uart = run_image(elf, timeout)
    cal, steps = parse_output(uart)
    flash, ram = controller_size(controller_dir, extra_sources, cflags, opt)
    image_flash, image_ram = _sizes([elf])
    ticks = np.array([s[0] for s in steps], dtype=np.int64)
    width = steps[0][3] if steps else 8
    return McuResult(
        torque=np.array([s[1] for s in steps], dtype=float).reshape(-1, 2),
        estimate=np.array([s[2] for s in steps], dtype=float).reshape(-1, 6),
        systick=ticks, instructions=ticks * INSTRUCTIONS_PER_TICK, calibration_ticks=cal,
        precision="single" if width == 8 else "double",
        flash_bytes=flash, ram_bytes=ram, image_flash_bytes=image_flash, image_ram_bytes=image_ram,
        elf=elf, uart=uart)


# ---------------------------------------------------------------- the firmware core itself on the MCU
@dataclasses.dataclass
class CoreRun:
    output: bytes  # every byte the core sent, in order
    torque: np.ndarray  # (n_samples, 2) float32 values, the torque applied after each sample
    systick: np.ndarray  # (n_samples,) SysTick counts of each sample's receive + twabr_robot_sample
    instructions: np.ndarray  # systick * INSTRUCTIONS_PER_TICK
    elf: Path
    uart: str


def _f32(value: float) -> str:
    v = float(np.float32(value))
    if not np.isfinite(v):
        raise InputError(f"a configuration value must be finite, got {value!r}")
    return f"{v!r}f"


def _script_c(chunks, samples, config: dict) -> str:
    rx, table, offset = [], [], 0
    for t_us, data in chunks:
        data = bytes(data)
        table.append(f"  {{{int(t_us) & 0xFFFFFFFF}u, {offset}u, {len(data)}u}}")
        rx += [str(b) for b in data]
        offset += len(data)
    rows = []
    for t_us, enc_r, enc_l, acc, gyro, faults in samples:
        rows.append(f"  {{{int(t_us) & 0xFFFFFFFF}u, {int(enc_r)}, {int(enc_l)}, {{{', '.join(str(int(a)) for a in acc)}}}, "
                    f"{{{', '.join(str(int(g)) for g in gyro)}}}, {int(faults)}u}}")
    c = config
    return ("/* written by twabr_drake/hardware/mcu.py: a recorded script for core_main.c */\n"
            "#include \"twabr_robot.h\"\n"
            "typedef struct { uint32_t t_us, offset, len; } twabr_mcu_chunk_t;\n"
            "typedef struct { uint32_t t_us; int32_t enc_r, enc_l; int16_t acc[3]; int16_t gyro[3]; uint16_t faults; }"
            " twabr_mcu_sample_t;\n"
            f"const uint8_t twabr_mcu_rx[] = {{{', '.join(rx) or '0'}}};\n"
            f"const twabr_mcu_chunk_t twabr_mcu_chunks[] = {{\n{(',' + chr(10)).join(table) or '  {0u, 0u, 0u}'}\n}};\n"
            f"const uint32_t twabr_mcu_n_chunks = {len(table)}u;\n"
            f"const twabr_mcu_sample_t twabr_mcu_samples[] = {{\n{(',' + chr(10)).join(rows)}\n}};\n"
            f"const uint32_t twabr_mcu_n_samples = {len(rows)}u;\n"
            "const twabr_robot_config_t twabr_mcu_config = {\n"
            f"  .sensor_period_us = 0u, .samples_per_control = {int(c['samples_per_control'])}u,\n"
            f"  .calib_samples = {int(c['calib_samples'])}u, .watchdog_us = {round(c['watchdog_s'] * 1e6)}u,\n"
            f"  .session_us = {round(c['session_s'] * 1e6)}u, .torque_limit = {_f32(c['torque_limit'])},\n"
            f"  .fell_angle = {_f32(c['fell_angle'])}, .fell_samples = {int(c['fell_samples'])}u,\n"
            f"  .v_max = {_f32(c.get('v_max', 0.0))}, .max_acceleration = {_f32(c.get('max_acceleration', 0.0))},\n"
            f"  .max_step_rate = {_f32(c.get('max_step_rate', 0.0))}, "
            f".microsteps_per_rev = {int(c.get('microsteps_per_rev', 0))}u,\n"
            f"  .info_every = {int(c.get('info_every', 0))}u\n}};\n")


def run_core_on_mcu(chunks, samples, *, torque_limit: float, samples_per_control: int = 2, calib_samples: int = 100,
                    watchdog_s: float = 0.1, session_s: float = 1.0, fell_angle: float = 1.2, fell_samples: int = 20,
                    controller_dir=None, opt: str = "-O2", timeout: float = 120.0, workdir=None, actuator=None,
                    info_every: int = 0) -> CoreRun:
    """The firmware core (``firmware/``, with a generated controller if ``controller_dir``) on the
    emulated Cortex-M4F over a script: ``chunks`` of host bytes ``(t_us, bytes)``, handed to
    ``twabr_robot_receive`` at their time, and sensor ``samples`` ``(t_us, enc_r, enc_l, acc[3],
    gyro[3], hal_faults)``, each one ``twabr_robot_sample``. Chunks due at or before a sample are
    received before it. Returns every byte the core sent and the torque after each sample.
    ``actuator`` (an ActuatorConfig; None: torque): the core built for it (``-DTWABR_ACTUATOR``, its
    limits), and ``CoreRun.torque`` is then its HAL output (the PWM duty, the step rate in
    microsteps/s); ``info_every``: the core's INFO period (0: none, as ``FirmwareCore``'s default)."""
    _check_toolchain()
    if not samples:
        raise InputError("samples must hold at least one sensor sample")
    fw = firmware_dir()
    work = Path(workdir) if workdir else Path(tempfile.mkdtemp(prefix="twabr-mcu-core-"))
    work.mkdir(parents=True, exist_ok=True)
    script = work / "twabr_mcu_script.c"
    config = dict(samples_per_control=samples_per_control, calib_samples=calib_samples, watchdog_s=watchdog_s,
                  session_s=session_s, torque_limit=torque_limit, fell_angle=fell_angle, fell_samples=fell_samples,
                  info_every=info_every)
    kind = "torque" if actuator is None or actuator.is_ideal_torque else actuator.type
    if kind == "dc_motor":
        config["v_max"] = actuator.V_max
    elif kind == "stepper":
        config.update(max_acceleration=actuator.max_acceleration, max_step_rate=actuator.max_step_rate,
                      microsteps_per_rev=actuator.steps_per_rev * actuator.microsteps)
    script.write_text(_script_c(chunks, samples, config))
    flags, sources = [f"-I{fw}", f"-I{fw / 'mcu'}", f"-DTWABR_ACTUATOR={protocol.ACTUATOR_CODES[kind]}"], []
    if controller_dir is not None:
        sources = _controller_sources(controller_dir, ())
        flags += [f"-I{controller_dir}", "-DTWABR_WITH_CONTROLLER=1"]
    elf = work / "core.elf"
    _run([CC, *CPU_FLAGS, *CFLAGS, opt, *flags, *(fw / s for s in CORE_MCU_SOURCES), *sources, script,
          f"-T{fw / LINKER_SCRIPT}", *LDFLAGS, "-o", elf, "-lm"], "arm-none-eabi-gcc (core image)")
    uart = run_image(elf, timeout)
    output, torque, ticks, end = bytearray(), [], [], None
    for line in uart.splitlines():
        fields = line.split()
        if not fields:
            continue
        if fields[0] == "X" and len(fields) == 2:
            output += bytes.fromhex(fields[1])
        elif fields[0] == "T" and len(fields) == 5:
            torque.append([_real(fields[2]), _real(fields[3])])
            ticks.append(int(fields[4]))
        elif fields[0] == "END":
            end = int(fields[1])
        elif fields[0] == "FAULT":
            raise McuError(f"the MCU faulted; output tail:\n{uart[-2000:]}")
    if end is None or end != len(torque) or end != len(samples):
        raise McuError(f"the MCU's output is incomplete; tail:\n{uart[-2000:]}")
    ticks = np.array(ticks, dtype=np.int64)
    return CoreRun(bytes(output), np.array(torque, dtype=float).reshape(-1, 2), ticks, ticks * INSTRUCTIONS_PER_TICK,
                   elf, uart)
