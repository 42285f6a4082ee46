"""Firmware in the loop: the C firmware core as the robot's logic, the project's plant as its physics.

:class:`FirmwareEmulator` is a :class:`~twabr_drake.hardware.emulator.RobotEmulator` whose
robot logic (the link, arming, the watchdog, FELL, the torque it applies, the frames it sends)
is the reference firmware (``firmware/``, through :class:`~.firmware_core.FirmwareCore`)
instead of the Python rules; the plant, the sensor model (quantized encoders, IMU noise and
bias), the hand that holds the robot until its first ARM, fault injection, the truth file, real
time and lockstep serving stay the emulator's. ``twabr robot-emulator --firmware`` builds one
with :func:`make_emulator`.

How the two meet, per sensor period (the emulator's ``_tick``):
- host bytes are split at their delimiters and each piece is fed to the core at the robot
  time it is handled (``handle``), so lockstep still advances once per accepted TORQUE,
  HEARTBEAT or REFERENCE;
- ``_applied_torque`` (called by the emulator's ``step``): the core's watchdog and fault update
  at that time (the emulator's FELL and raised flags are the HAL's fault inputs); the plant
  then advances with the torque the core applies;
- ``sensor_frame``: the emulator's sensor model (``sensor_readings``) gives the raw readings,
  the core samples them and sends its SENSOR frame (and TELEMETRY in onboard mode); the
  injected faults act on those bytes;
- ``_sync_frame``: lockstep's SYNC is the core's, in the robot's one sequence of frames.

A DC-motor or stepper robot (``actuator``): the core is built for that actuator and the plant
has the actuator's model in front (``ActuatedPlant``), driven by what the HAL outputs: a DC
motor the voltage duty x ``V_max`` (the PWM over the battery); a stepper the step rate the core
integrated (the plant's step generator is given the acceleration that brings its rate to the
core's at the end of each physics step: the core's rate is the one the wheels follow).
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np

from twabr_drake.errors import InputError
from twabr_drake.hardware import protocol
from twabr_drake.hardware.emulator import EmulatorSettings, RobotEmulator
from twabr_drake.hardware.firmware_core import (CALIBRATION_S, FirmwareBuildError, FirmwareCore, controller_actuator,
                                                controller_constants)
from twabr_drake.model.actuators.config import DC_MOTOR, STEPPER, TORQUE
from twabr_drake.model.settings import SENSOR_FRAMES_PER_PERIOD

@dataclasses.dataclass
class _Piece:
    """Host bytes up to and with one delimiter (or a tail without one); ``type`` is known once handled."""

    data: bytes
    type: int | None = None
    seq: int | None = None
    version: int | None = None


class _PieceDecoder:
    """Stands where the emulator keeps its decoder: splits host bytes, counts with the core's stats."""

    def __init__(self, core: FirmwareCore):
        self.core = core

    @property
    def stats(self) -> protocol.DecoderStats:
        return self.core.stats

    def feed(self, data: bytes) -> list[_Piece]:
        *whole, tail = bytes(data).split(protocol.DELIMITER)
        pieces = [_Piece(part + protocol.DELIMITER) for part in whole]
        return pieces + [_Piece(tail)] if tail else pieces


def _us(t: float) -> int:
    return int(round(t * 1e6)) % 2**32


class FirmwareEmulator(RobotEmulator):
    """The emulator with the C firmware core as the robot's logic.

    Parameters
    ----------
    params, settings, truth_path, rotor : as for :class:`RobotEmulator` (the core's watchdog is
        ``settings.watchdog``, its torque limit ``params.torque_limit``).
    controller_dir : a ``twabr codegen`` output directory: the core is built with it and
        accepts ARM in onboard mode (protocol v2); None: host mode only.
    actuator : the robot file's ``ActuatorConfig`` (None: the ideal torque source): the core's
        build and limits, and the actuator model in front of the plant.
    """

    def __init__(self, params, settings: EmulatorSettings = EmulatorSettings(), truth_path=None, rotor: str = "lab",
                 controller_dir=None, actuator=None):
        rate = settings.sensor_rate or None
        dt = 1.0 / rate if rate else params.sample_time / SENSOR_FRAMES_PER_PERIOD
        if controller_dir is not None:
            check_controller(controller_dir, params, settings, actuator)
            per_period = params.sample_time / dt
            if abs(per_period - round(per_period)) > 1e-9 or round(per_period) < 1:
                raise InputError(f"--controller-dir needs --sensor-rate * sample_time to be a whole number >= 1 "
                                 f"(the controller runs every n-th sample), got {1 / dt:g} Hz * "
                                 f"{params.sample_time:g} s = {per_period:g}")
        # the core exists before RobotEmulator.__init__, which makes the first decoder
        self.core = FirmwareCore(torque_limit=params.torque_limit,
                                 samples_per_control=max(1, round(params.sample_time / dt)),
                                 watchdog_s=settings.watchdog, calib_samples=max(1, round(CALIBRATION_S / dt)),
                                 controller_dir=controller_dir, hold_timeout_s=settings.hold_timeout,
                                 actuator=actuator, info_every=protocol.INFO_EVERY)
        super().__init__(params, settings, truth_path, rotor, actuator=actuator)
        self._tx = b""  # the core's bytes sent outside a sample (INFO when the host first speaks v2)
        self._stepper = self.plant.actuator if self.actuator is not None and self.actuator.type == STEPPER else None
        if abs(self.dt - dt) > 1e-12:  # the emulator's own rule for its sensor rate changed: follow it
            raise AssertionError(f"sensor period {self.dt} s, core configured for {dt} s")

    # ------------------------------------------------------------ the link, through the core
    def _new_decoder(self):
        self.core.new_connection()
        self.version, self.ack_seq = protocol.V1, None
        return _PieceDecoder(self.core)

    def handle(self, frame, now: float):
        accepted = self.core.receive(frame.data, _us(now))
        self._tx += self.core.take_output()
        if accepted:
            frame.type, frame.seq, frame.version = accepted[-1].type, accepted[-1].seq, accepted[-1].version
            if self._first_frame is None:
                self._first_frame = now
        self._sync_status()

    def _sync_status(self):
        self.armed = self.core.armed
        self.ever_armed = self.ever_armed or self.armed
        self.watchdog_tripped = self.core.watchdog_tripped
        self.version = self.core.version

    def _hal_faults(self):
        # a stepper's lost steps (past its pull-out torque) as a driver with stall detection reports them
        self.core.set_hal_flags(fell=self.fell or self._raised(protocol.FLAG_FELL),
                                watchdog=self._raised(protocol.FLAG_WATCHDOG), steps_lost=bool(self.lost_steps))

    # ------------------------------------------------------------ the seams of RobotEmulator
    def _applied_torque(self, now: float):
        """The core's watchdog and faults at robot time ``now``; what its HAL output makes the plant's
        input over the next physics step (``self._span`` s): the torque (N m), the voltage duty x V_max
        (V), or (a stepper) the acceleration (rad/s^2) that takes the plant's step rate to the rate the
        core gives its HAL at the step's end."""
        self._hal_faults()
        self._tx += self.core.poll(_us(now))
        self._sync_status()
        if self.actuator is None:
            return self.core.torque
        if self.actuator.type == DC_MOTOR:
            return self.core.duty * self.actuator.V_max
        until = self.t + self._span
        self._tx += self.core.poll(_us(until))  # the step rate the core gives its HAL at the step's end (it ramps)
        target = self.core.step_rate * self.actuator.microstep_angle  # rad/s, per motor
        context = self._stepper.GetMyContextFromRoot(self.context)
        now_rate = self._stepper.GetOutputPort("step_rate").Eval(context) * self.actuator.microstep_angle
        motors = np.linalg.solve(self.wiring.motor_matrix(), now_rate)  # the wheels' rates as the motors' outputs
        return (target - motors) / self._span

    def status_flags(self) -> int:
        return self.core.flags

    def sensor_frame(self) -> bytes:
        """The emulator's sensor model gives the raw readings; the core samples them and sends its
        SENSOR frame (and TELEMETRY once per control period in onboard mode)."""
        counts, acc, gyro = self.sensor_readings()
        self._hal_faults()
        self.core.set_sensors(counts[0], counts[1], acc, gyro)
        out, self._tx = self._tx + self.core.sample(self._t_us()), b""
        self._sync_status()
        return out

    def _sync_frame(self) -> bytes:
        return self.core.sync(self._t_us())


def check_controller(controller_dir, params, settings: EmulatorSettings, actuator=None) -> None:
    """InputError unless the generated controller was made for this robot's sample time,
    encoders, torque limit and actuator (its type and command limit; the numbers in its header)."""
    if not (Path(controller_dir) / "twabr_controller.h").is_file():
        raise InputError(f"--controller-dir {str(controller_dir)!r} must hold twabr_controller.h "
                         "(the output of twabr codegen)")
    kind = TORQUE if actuator is None or actuator.is_ideal_torque else actuator.type
    made_for = controller_actuator(controller_dir)
    if made_for != kind:
        raise InputError(f"--controller-dir: the generated controller's command is for actuator type {made_for}, "
                         f"the robot's actuator is type {kind}: generate it for this robot (twabr codegen --params ...)")
    c = controller_constants(controller_dir)
    limit = params.torque_limit if kind == TORQUE else actuator.command_limit(params)
    unit = "N m" if kind == TORQUE else actuator.command_unit
    for name, want, what in (("TWABR_TS", params.sample_time, "the robot's sample_time (s)"),
                             ("TWABR_COUNTS_PER_REV", settings.counts_per_rev, "the emulator's counts_per_rev"),
                             ("TWABR_TORQUE_LIMIT", params.torque_limit, "the robot's torque_limit (N m)"),
                             ("TWABR_COMMAND_LIMIT", limit, f"the robot's command limit ({unit})")):
        if name in c and not math.isclose(c[name], want, rel_tol=1e-9, abs_tol=1e-12):
            raise InputError(f"--controller-dir: the generated controller has {name} = {c[name]:g}, "
                             f"not {what} = {want:g}: generate it for this robot (twabr codegen --params ...)")


def make_emulator(params, settings: EmulatorSettings, truth_path=None, rotor: str = "lab", firmware: bool = False,
                  controller_dir=None, actuator=None) -> RobotEmulator:
    """The CLI's robot: the Python rules, or (``firmware``) the C firmware core."""
    if firmware or controller_dir is not None:
        try:
            return FirmwareEmulator(params, settings, truth_path, rotor, controller_dir=controller_dir,
                                    actuator=actuator)
        except FirmwareBuildError as err:
            raise InputError(f"--firmware: {err}") from None
    return RobotEmulator(params, settings, truth_path, rotor, actuator=actuator)


