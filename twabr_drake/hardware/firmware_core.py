"""The reference firmware core (``firmware/``, C99) built for this computer and run through ctypes.

The core is the robot side of ``docs/protocol.md`` (versions 1 and 2): framing, replay tracking
per connection, arming, the watchdog, FELL, host mode and onboard mode. On a robot it is driven
by its HAL (``firmware/twabr_hal.h``); here the HAL is a thin shim (``firmware/host/twabr_shim.c``)
whose sensors, faults and clock are set from Python, so the core runs in virtual time:

>>> fw = FirmwareCore(torque_limit=0.25)                                # doctest: +SKIP
>>> fw.receive(protocol.encode(protocol.ARM, 0), now_us=0)              # doctest: +SKIP
>>> fw.set_sensors(0, 0, (0, 0, 8192), (0, 0, 0)); out = fw.sample(5000) # doctest: +SKIP

The core is built for one actuator (``-DTWABR_ACTUATOR``: the ideal torque source, a DC motor
on PWM or a stepper on a step generator; :class:`FirmwareCore`'s ``actuator``): its command is
clipped in that actuator's unit, and its HAL output is a torque, a PWM duty or a step rate.

The shared library is compiled once per set of sources and flags with the system C compiler
(``$CC``, else ``gcc``) into the project's cache directory (``twabr_drake.cache``). Each
:class:`FirmwareCore` loads its own copy, so two cores never share the C core's static state.
"""

from __future__ import annotations

import ctypes
import dataclasses
import os
import re
import shutil
import subprocess
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np

from twabr_drake import cache
from twabr_drake.errors import InputError
from twabr_drake.hardware import protocol

CORE_SOURCES = ("twabr_link.c", "twabr_robot.c", "host/twabr_shim.c")
# -Werror: the code that runs on the robot builds warning-free, or not at all
CFLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-Werror", "-shared", "-fPIC")
MAX_ACCEPTED = 512  # host frames reported per receive() call (the shim's log)
WATCHDOG_S = 0.1  # s, docs/protocol.md
SESSION_S = 1.0  # s of silence while disarmed: a new session (the core's default)
CALIBRATION_S = 0.5  # s before ARM, as the host calibrates
FELL_ANGLE = 1.2  # rad of accelerometer tilt ...
FELL_SAMPLES = 20  # ... for this many samples in a row: FELL (the core's defaults)


class FirmwareBuildError(RuntimeError):
    """The C compiler failed (its message is attached) or is missing."""


def firmware_dir() -> Path:
    """The firmware sources: ``$TWABR_FIRMWARE_DIR``, the source tree's ``firmware/``, or the
    copy installed with the package (``twabr_drake.firmware``)."""
    if os.environ.get("TWABR_FIRMWARE_DIR"):
        return Path(os.environ["TWABR_FIRMWARE_DIR"])
    tree = Path(__file__).resolve().parents[2] / "firmware"
    if (tree / "twabr_robot.c").is_file():
        return tree
    try:
        return Path(str(resources.files("twabr_drake.firmware")))
    except (ImportError, ModuleNotFoundError, TypeError):
        return tree


def compiler() -> str:
    return os.environ.get("CC") or "gcc"


def compiler_missing() -> str | None:
    """None if the C compiler runs, else one line saying it does not."""
    if shutil.which(compiler()) is None:
        return f"no C compiler ({compiler()!r} not found; install gcc or set $CC)"
    return None


def _sources(controller_dir) -> tuple[list[Path], list[str]]:
    fw = firmware_dir()
    sources = [fw / name for name in CORE_SOURCES]
    flags = [f"-I{fw}"]
    if controller_dir is not None:
        controller_dir = Path(controller_dir)
        if not (controller_dir / "twabr_controller.h").is_file():
            raise InputError(f"controller_dir {str(controller_dir)!r} must hold twabr_controller.h "
                             "(the output of `twabr codegen`)")
        sources += sorted(controller_dir.glob("*.c"))
        flags += [f"-I{controller_dir}", "-DTWABR_WITH_CONTROLLER=1"]
    return sources, flags


def controller_constants(controller_dir) -> dict:
    """The numeric ``#define TWABR_...`` constants of a generated ``twabr_controller.h``
    (``TWABR_TS`` in s, ``TWABR_COUNTS_PER_REV``, ``TWABR_TORQUE_LIMIT`` in N m, ...)."""
    text = (Path(controller_dir) / "twabr_controller.h").read_text(errors="replace")
    constants = {}
    for name, value in re.findall(r"^\s*#define\s+(TWABR_\w+)\s+([-+0-9.eE]+)[uU]?\b", text, re.MULTILINE):
        try:
            constants[name] = float(value)
        except ValueError:
            pass
    return constants


def controller_actuator(controller_dir) -> str:
    """The actuator type a generated controller was made for (its ``TWABR_CONTROLLER_ACTUATOR``;
    a header from before the actuators: ``torque``)."""
    code = controller_constants(controller_dir).get("TWABR_CONTROLLER_ACTUATOR", 0)
    return protocol.ACTUATOR_NAMES.get(int(code), f"unknown ({code:g})")


def check_controller_actuator(controller_dir, actuator_type: str) -> None:
    """InputError unless the generated controller in ``controller_dir`` was made for ``actuator_type``."""
    made_for = controller_actuator(controller_dir)
    if made_for != actuator_type:
        raise InputError(f"controller_dir {str(controller_dir)!r}: the generated controller's command is for actuator "
                         f"type {made_for}, the robot's actuator is type {actuator_type}: generate it for this robot "
                         "(twabr codegen --params ...)")


def build(controller_dir=None, extra_cflags=()) -> Path:
    """Compile the core (and a generated controller) into a cached shared library; its path."""
    missing = compiler_missing()
    if missing:
        raise FirmwareBuildError(missing)
    sources, flags = _sources(controller_dir)
    headers = sorted({h for s in sources for h in s.parent.glob("*.h")} | set(firmware_dir().glob("*.h")))
    version = subprocess.run([compiler(), "--version"], capture_output=True, text=True).stdout
    key = cache.key_of(version, *CFLAGS, *extra_cflags, *flags,
                       *(p.read_bytes() for p in sources), *(p.read_bytes() for p in headers))
    out = cache.cache_dir() / "firmware" / key[:32] / "twabr_core.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=out.parent, suffix=".so.tmp")
    os.close(fd)
    try:
        cmd = [compiler(), *CFLAGS, *extra_cflags, *flags, *map(str, sources), "-o", tmp, "-lm"]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise FirmwareBuildError(f"building the firmware core failed:\n{' '.join(cmd)}\n{proc.stderr}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


def _load(path: Path) -> ctypes.CDLL:
    """A private copy of the library (its own static state), unlinked once loaded."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".so")
    os.close(fd)
    try:
        shutil.copyfile(path, tmp)
        lib = ctypes.CDLL(tmp)
    finally:
        os.unlink(tmp)
    u8p, u16p = ctypes.POINTER(ctypes.c_uint8), ctypes.POINTER(ctypes.c_uint16)
    f32p, u32p = ctypes.POINTER(ctypes.c_float), ctypes.POINTER(ctypes.c_uint32)
    sig = {
        "shim_init": (None, [ctypes.c_uint32, ctypes.c_uint16, ctypes.c_uint16, ctypes.c_uint32, ctypes.c_uint32,
                             ctypes.c_float, ctypes.c_float, ctypes.c_uint16, ctypes.c_uint32]),
        "shim_new_connection": (None, []),
        "shim_receive": (ctypes.c_int, [ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint32, u8p, u16p, u8p,
                                        ctypes.c_int]),
        "shim_rx_push": (ctypes.c_size_t, [ctypes.c_char_p, ctypes.c_size_t]),
        "shim_step": (None, [ctypes.c_uint32]),
        "shim_update": (None, [ctypes.c_uint32]),
        "shim_sample": (None, [ctypes.c_uint32]),
        "shim_sync": (None, [ctypes.c_uint32]),
        "shim_take_tx": (ctypes.c_size_t, [u8p, ctypes.c_size_t]),
        "shim_set_sensors": (None, [ctypes.c_int32, ctypes.c_int32] + [ctypes.c_int16] * 6),
        "shim_set_faults": (None, [ctypes.c_uint16]),
        "shim_set_cycles_per_call": (None, [ctypes.c_uint32]),
        "shim_hal_torque": (None, [f32p]),
        "shim_core_torque": (None, [f32p]),
        "shim_flags": (ctypes.c_uint16, []),
        "shim_version": (ctypes.c_uint8, []),
        "shim_stats": (None, [u32p]),
        "shim_has_controller": (ctypes.c_int, []),
        "shim_actuator": (ctypes.c_int, []),
        "shim_configure_info": (None, [ctypes.c_uint16]),
        "shim_configure_actuator": (None, [ctypes.c_float, ctypes.c_float, ctypes.c_float, ctypes.c_uint32]),
        "shim_core_step_rate": (None, [f32p]),
        "shim_command_limit": (ctypes.c_float, []),
        "shim_hal_duty": (None, [f32p]),
        "shim_hal_step_rate": (None, [f32p]),
        "twabr_crc16": (ctypes.c_uint16, [ctypes.c_char_p, ctypes.c_size_t]),
        "twabr_cobs_encode": (ctypes.c_size_t, [ctypes.c_char_p, ctypes.c_size_t, u8p]),
        "twabr_cobs_decode": (ctypes.c_int, [ctypes.c_char_p, ctypes.c_size_t, u8p, ctypes.c_size_t]),
        "twabr_frame_encode": (ctypes.c_size_t, [ctypes.c_uint8, ctypes.c_uint8, ctypes.c_uint16, ctypes.c_char_p,
                                                 ctypes.c_size_t, u8p]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    return lib


@dataclasses.dataclass(frozen=True)
class Link:
    """The C framing functions of one loaded library (for tests and tools)."""

    lib: ctypes.CDLL

    def crc16(self, data: bytes) -> int:
        return self.lib.twabr_crc16(bytes(data), len(data))

    def cobs_encode(self, data: bytes) -> bytes:
        out = (ctypes.c_uint8 * (len(data) + len(data) // 254 + 1))()
        n = self.lib.twabr_cobs_encode(bytes(data), len(data), out)
        return bytes(out[:n])

    def cobs_decode(self, data: bytes) -> bytes | None:
        out = (ctypes.c_uint8 * max(1, len(data)))()
        n = self.lib.twabr_cobs_decode(bytes(data), len(data), out, len(out))
        return None if n < 0 else bytes(out[:n])

    def encode(self, version: int, msg_type: int, seq: int, payload: bytes) -> bytes | None:
        """One frame on the wire (delimiter included) from the payload's bytes; None if invalid."""
        out = (ctypes.c_uint8 * (protocol.MAX_ENCODED + 1))()
        n = self.lib.twabr_frame_encode(version, msg_type, seq & 0xFFFF, bytes(payload), len(payload), out)
        return bytes(out[:n]) if n else None


class FirmwareCore:
    """The C firmware core as the robot's logic; the caller supplies sensors, faults and time.

    Parameters
    ----------
    torque_limit : N m; every applied torque is clipped to +-torque_limit.
    samples_per_control : onboard mode: the controller runs every n-th sample.
    watchdog_s : s without an accepted host frame, while armed: zero torque, WATCHDOG, disarm.
    calib_samples : onboard mode: samples before ARM handed to the controller's calibrate() (0.5 s).
    session_s : s of silence while disarmed after which the next host starts afresh (0: never).
    fell_angle, fell_samples : FELL latches when |atan2(-acc_x, acc_z)| > fell_angle (rad) for
        fell_samples samples in a row (0: only the HAL's fault flag sets FELL).
    controller_dir : a directory with a generated ``twabr_controller.h`` and ``*.c`` (onboard mode);
        None builds the core without one (ARM with mode 1 is then ignored).
    hold_timeout_s : built with a controller, a lost host is a HOLD (the controller holds the robot
        where it is); after this long holding, zero torque, WATCHDOG, disarm (0: hold until a fall,
        a DISARM or a sensor fault).
    actuator : the robot's ``ActuatorConfig`` (None or type torque: the ideal torque source). A DC
        motor: the command is a voltage clipped to ``V_max``, the HAL gets the duty V / V_max
        (:attr:`duty`); a stepper: an acceleration (rad/s^2) clipped to ``max_acceleration``,
        integrated to the HAL's step rate (:attr:`step_rate`, microsteps/s) within
        ``max_step_rate``. A ``controller_dir`` must have been generated for the same type.
    info_every : protocol v2: the core's INFO frame (its actuator) when the host first speaks v2, then,
        disarmed, before every n-th SENSOR frame; 0 (the default here: the frame-level tests of the core
        see only the frames they ask for): never. A firmware's default is ``protocol.INFO_EVERY``
        (``FirmwareEmulator`` uses it).
    """

    def __init__(self, torque_limit: float, samples_per_control: int = 2, watchdog_s: float = WATCHDOG_S,
                 calib_samples: int = 100, session_s: float = SESSION_S, fell_angle: float = FELL_ANGLE,
                 fell_samples: int = FELL_SAMPLES, controller_dir=None, sensor_period_s: float = 0.0,
                 hold_timeout_s: float = 0.0, actuator=None, info_every: int = 0):
        if not 0 <= torque_limit < 1e6:
            raise InputError(f"torque_limit must be in [0, 1e6) N m, got {torque_limit!r}")
        for name, value, hi in (("samples_per_control", samples_per_control, 65535),
                                ("calib_samples", calib_samples, 65535), ("fell_samples", fell_samples, 65535)):
            if not (isinstance(value, (int, np.integer)) and 0 <= value <= hi):
                raise InputError(f"{name} must be an integer in [0, {hi}], got {value!r}")
        for name, value in (("watchdog_s", watchdog_s), ("session_s", session_s), ("sensor_period_s", sensor_period_s),
                            ("hold_timeout_s", hold_timeout_s)):
            if not 0 <= value <= 2000:
                raise InputError(f"{name} must be in [0, 2000] s, got {value!r}")
        self.actuator = None if actuator is None or actuator.is_ideal_torque else actuator
        self.actuator_type = "torque" if self.actuator is None else self.actuator.type
        code = protocol.ACTUATOR_CODES[self.actuator_type]
        if controller_dir is not None:
            check_controller_actuator(controller_dir, self.actuator_type)
        self.lib = _load(build(controller_dir, (f"-DTWABR_ACTUATOR={code}",) if code else ()))
        self.link = Link(self.lib)
        self.has_controller = bool(self.lib.shim_has_controller())
        if not (isinstance(info_every, (int, np.integer)) and 0 <= info_every <= 65535):
            raise InputError(f"info_every must be an integer in [0, 65535], got {info_every!r}")
        self.lib.shim_configure_info(info_every)
        a = self.actuator
        if a is not None and a.type == "dc_motor":
            self.lib.shim_configure_actuator(a.V_max, 0.0, 0.0, 0)
        elif a is not None:
            self.lib.shim_configure_actuator(0.0, a.max_acceleration, a.max_step_rate, a.steps_per_rev * a.microsteps)
        self.lib.shim_init(round(sensor_period_s * 1e6), samples_per_control, calib_samples, round(watchdog_s * 1e6),
                           round(session_s * 1e6), torque_limit, fell_angle, fell_samples, round(hold_timeout_s * 1e6))
        self._types = (ctypes.c_uint8 * MAX_ACCEPTED)()
        self._seqs = (ctypes.c_uint16 * MAX_ACCEPTED)()
        self._versions = (ctypes.c_uint8 * MAX_ACCEPTED)()
        self._tx = (ctypes.c_uint8 * 65536)()
        self._f2 = (ctypes.c_float * 2)()

    # ------------------------------------------------------------ inputs
    def new_connection(self) -> None:
        """A new host: replay tracking and the protocol version start afresh."""
        self.lib.shim_new_connection()

    def receive(self, data: bytes, now_us: int) -> list[protocol.Frame]:
        """Feed host bytes (any split) at robot time now_us; the host frames the core accepted
        (valid and new; acted on or, like a TORQUE while disarmed, ignored), payloads left empty."""
        data = bytes(data)
        frames = []
        for start in range(0, max(len(data), 1), 2048):  # <= 256 frames of >= 8 bytes: the shim logs MAX_ACCEPTED
            chunk = data[start:start + 2048]
            n = self.lib.shim_receive(chunk, len(chunk), int(now_us) & 0xFFFFFFFF, self._types, self._seqs,
                                      self._versions, MAX_ACCEPTED)
            frames += [protocol.Frame(self._types[i], self._seqs[i], (), self._versions[i]) for i in range(n)]
        return frames

    def push_uart(self, data: bytes) -> None:
        """Bytes for the HAL's UART input, read by the next :meth:`step`."""
        data = bytes(data)
        while data:
            n = self.lib.shim_rx_push(data, len(data))
            if n == 0:
                raise OverflowError("the shim's UART input buffer is full: call step()")
            data = data[n:]

    def set_sensors(self, enc_r: int, enc_l: int, acc, gyro) -> None:
        """The raw readings the HAL returns next: encoder counts, accelerometer and gyro (int16 x 3)."""
        self.lib.shim_set_sensors(int(enc_r), int(enc_l), *(int(a) for a in acc), *(int(g) for g in gyro))

    def set_hal_flags(self, fell: bool = False, watchdog: bool = False, steps_lost: bool = False) -> None:
        """Faults the hardware detects (a tilt switch, a hardware watchdog, a stepper driver)."""
        self.lib.shim_set_faults((protocol.FLAG_FELL if fell else 0) | (protocol.FLAG_WATCHDOG if watchdog else 0)
                                 | (protocol.FLAG_STEPS_LOST if steps_lost else 0))

    def set_cycles_per_call(self, cycles: int) -> None:
        """The fake cycle counter advances by this much per read (TELEMETRY's step_cycles)."""
        self.lib.shim_set_cycles_per_call(int(cycles))

    # ------------------------------------------------------------ the robot's logic
    def poll(self, now_us: int) -> bytes:
        """Watchdog, faults and the torque output at now_us; no frame is sampled."""
        self.lib.shim_update(int(now_us) & 0xFFFFFFFF)
        return self.take_output()

    def sample(self, now_us: int) -> bytes:
        """One sensor instant: the SENSOR frame (and TELEMETRY in onboard mode); the robot's bytes."""
        self.lib.shim_sample(int(now_us) & 0xFFFFFFFF)
        return self.take_output()

    def step(self, now_us: int) -> bytes:
        """The firmware's main-loop poll (UART input from :meth:`push_uart`, its own sensor schedule)."""
        self.lib.shim_step(int(now_us) & 0xFFFFFFFF)
        return self.take_output()

    def sync(self, t_us: int) -> bytes:
        """Lockstep test mode: a SYNC frame in the robot's own sequence."""
        self.lib.shim_sync(int(t_us) & 0xFFFFFFFF)
        return self.take_output()

    def take_output(self) -> bytes:
        n = self.lib.shim_take_tx(self._tx, len(self._tx))
        return bytes(self._tx[:n])

    # ------------------------------------------------------------ status
    @property
    def torque(self) -> np.ndarray:
        """The torque the HAL was last told to apply, N m."""
        self.lib.shim_hal_torque(self._f2)
        return np.array(self._f2[:], dtype=float)

    @property
    def command(self) -> np.ndarray:
        """The command the core applies now, in its actuator's unit (N m, V, rad/s^2)."""
        self.lib.shim_core_torque(self._f2)
        return np.array(self._f2[:], dtype=float)

    @property
    def duty(self) -> np.ndarray:
        """A DC motor build: the PWM duty the HAL was last given, in [-1, 1]."""
        self.lib.shim_hal_duty(self._f2)
        return np.array(self._f2[:], dtype=float)

    @property
    def step_rate(self) -> np.ndarray:
        """A stepper build: the step rate the HAL was last given, microsteps/s."""
        self.lib.shim_hal_step_rate(self._f2)
        return np.array(self._f2[:], dtype=float)

    @property
    def command_limit(self) -> float:
        """The limit the core clips the command to, in its unit (its INFO frame's)."""
        return float(self.lib.shim_command_limit())

    @property
    def flags(self) -> int:
        return int(self.lib.shim_flags())

    @property
    def armed(self) -> bool:
        return bool(self.flags & protocol.FLAG_ARMED)

    @property
    def fell(self) -> bool:
        return bool(self.flags & protocol.FLAG_FELL)

    @property
    def watchdog_tripped(self) -> bool:
        return bool(self.flags & protocol.FLAG_WATCHDOG)

    @property
    def onboard(self) -> bool:
        return bool(self.flags & protocol.FLAG_ONBOARD)

    @property
    def holding(self) -> bool:
        """The host was lost and the robot's controller holds it in place (HOLD)."""
        return bool(self.flags & protocol.FLAG_HOLD)

    @property
    def version(self) -> int:
        return int(self.lib.shim_version())

    @property
    def stats(self) -> protocol.DecoderStats:
        out = (ctypes.c_uint32 * 6)()
        self.lib.shim_stats(out)
        return protocol.DecoderStats(frames=out[0], crc_errors=out[1], malformed=out[2], oversized=out[3],
                                     replayed=out[4])

    @property
    def tx_dropped(self) -> int:
        out = (ctypes.c_uint32 * 6)()
        self.lib.shim_stats(out)
        return int(out[5])
