"""A real-time robot emulator: the nonlinear plant behind the robot side of the protocol.

It behaves as the BalanceBug's firmware would: it streams sensor frames
(quantized encoders, an IMU with noise and bias) at ``sensor_rate``, applies the
last torque command received while armed (clipped to the torque limit; a TORQUE
received while disarmed is ignored, never applied later), zeroes the torque if
commands stop for ``watchdog`` seconds, and holds the robot at ``theta0``, as a
hand would, until it is first armed. Each connection gets its own replay
tracking: a new host starts afresh, a frame replayed on the same one is dropped.
Faults can be injected: dropped, corrupted or delayed frames, a link cut, the
FELL or WATCHDOG flag, an encoder jump. ``truth`` streams the true state to a
CSV file as it runs.

The robot can be wired wrong (``twabr check-robot`` finds it): wheels swapped, an
encoder or a motor inverted, the IMU turned about the vertical axis
(:mod:`twabr_drake.hardware.wiring_faults`, applied at the robot's boundary: the raw
readings leaving it and the torques reaching it, the physics untouched), and it can sit
on a stand (``on_stand``: :class:`twabr_drake.hardware.stand.StandPlant`, wheels in the
air, body held at ``theta0``).

``serve`` runs in real time; ``serve_lockstep`` advances one control period per
HEARTBEAT, TORQUE or REFERENCE received and answers with that period's sensor
frames and a SYNC frame, with no sleeping and no wall clock (deterministic link
tests).

Protocol: it speaks version 1 on each new connection until a valid version 2
frame arrives, then version 2 (SENSOR with ``ack_seq``: the seq of the newest
host frame it acted on). It accepts v1 and v2 host frames. The onboard mode
(ARM with mode 1) is not emulated here: such an ARM is not acted on (and not
acknowledged); the compiled firmware core is meant to take the robot's logic
(:meth:`RobotEmulator.handle`, :meth:`RobotEmulator._applied_torque`,
:meth:`RobotEmulator.sensor_readings` / ``sensor_frame``, ``_sync_frame``) for that.

When the host goes away (a closed link, or its process killed), the robot does
not vanish: the emulator runs on until its watchdog has zeroed the torque, and
the truth file's last row is disarmed with zero torque.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import collections
import csv
import dataclasses
import math
import os
import select
import socket
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from twabr_drake.hardware import protocol
from twabr_drake.hardware.stand import StandPlant
from twabr_drake.hardware.wiring_faults import Wiring, wrap_degrees
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import (ALPHA, ALPHA_DOT, NUM_INPUTS, NUM_STATES, STATE_NAMES, THETA, THETA_DOT, V,
                                     X, TwabrPlant, set_initial_state, wheel_angles)
from twabr_drake.model.actuators.nonideal import Nonidealities, NonidealPlant
from twabr_drake.model.actuators.systems import ActuatedPlant, actuator_system
from twabr_drake.model.sensors import WHEELS
from twabr_drake.model.settings import DEFAULT_COUNTS_PER_REV, SENSOR_FRAMES_PER_PERIOD, check_range
from twabr_drake.simulation.metrics import FELL_ANGLE


@dataclasses.dataclass(frozen=True)
class EmulatorSettings:
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV
    sensor_rate: float | None = None  # Hz; None: SENSOR_FRAMES_PER_PERIOD per control period of the robot
    accel_noise: float = 0.04  # m/s^2, standard deviation per sample
    gyro_noise: float = 0.002  # rad/s
    gyro_bias: float = 0.005  # rad/s, on the pitch axis
    drop: float = 0.0  # probability a sensor frame is not sent
    corrupt: float = 0.0  # probability one byte of a frame is changed
    latency: float = 0.0  # s, added to every sensor frame
    disconnect_after: float | None = None  # s after the host's first frame (its ARM, usually)
    watchdog: float = 0.1  # s without a command: zero torque (a robot with a controller: HOLD)
    hold_timeout: float = 0.0  # s, --firmware with a controller: a HOLD this long stops the robot (0: never)
    run_out: float = 10.0  # s, after the host left: how long a robot that still balances (HOLD) is emulated
    theta0: float = 0.02  # rad, initial tilt
    seed: int = 0
    max_time: float = 3600.0  # s, the emulator stops by itself
    raise_flags: tuple = ()  # (flag name "fell" | "watchdog", robot time s) pairs: the flag is set from then on
    encoder_jump: float | None = None  # robot time s from which the right encoder reads 2^31 - 1
    # wiring faults (hardware/wiring_faults.py), wheels named by the physical wheel
    swap_wheels: bool = False  # motor and encoder cables of the two wheels exchanged
    invert_encoder: tuple = ()  # "r", "l": that wheel's encoder counts backwards
    invert_motor: tuple = ()  # "r", "l": that wheel's motor turns backwards
    imu_rotation: float = 0.0  # deg, the IMU turned about the body's vertical axis (180: facing backwards)
    on_stand: bool = False  # wheels off the ground, body held at theta0 (hardware/stand.py)
    # a stepper robot's pull-out torque is this times the robot file's (a weaker supply, a low battery):
    # the host's reference check passes, the robot loses steps (flag STEPS_LOST)
    pullout_scale: float = 1.0
    # actuator nonidealities on the physical wheels (model/actuators/nonideal.py), after the wiring:
    # set by flags only (the robot file's actuator: keys are what the host driver knows and undoes)
    deadband: float = 0.0  # N m: a command below it gives no torque, above it the command minus it
    backlash: float = 0.0  # rad, total gear play
    coulomb_friction: float = 0.0  # N m, against each wheel's rotation relative to the body

    def __post_init__(self):
        for name in ("drop", "corrupt"):
            p = getattr(self, name)
            if not 0 <= p <= 1:
                raise InputError(f"--{name} must be a probability in [0, 1], got {p!r}")
        if self.sensor_rate is not None:
            check_range("emulator", "sensor_rate", self.sensor_rate, 0, 1e4, lo_open=True)
        if self.latency < 0:
            raise InputError(f"--latency must be >= 0 s, got {self.latency!r}")
        check_range("emulator", "hold_timeout", self.hold_timeout, 0, 86400)
        check_range("emulator", "run_out", self.run_out, 0, 3600)
        if self.disconnect_after is not None and self.disconnect_after < 0:
            raise InputError(f"--disconnect-after must be >= 0 s, got {self.disconnect_after!r}")
        if not abs(self.theta0) < FELL_ANGLE:
            raise InputError(f"theta0 must be within (-pi/2, pi/2) rad, got {self.theta0!r}")
        check_range("emulator", "counts_per_rev", self.counts_per_rev, 1, 10**7, integer=True)
        check_range("emulator", "pullout_scale", self.pullout_scale, 0, 10, lo_open=True)
        try:
            self.nonideal  # noqa: B018  (validates deadband, backlash, coulomb_friction)
        except InputError as err:
            raise InputError(str(err).replace("actuator.", "--").replace("_", "-")) from None

    @property
    def nonideal(self) -> Nonidealities:
        return Nonidealities(coulomb_friction=self.coulomb_friction, deadband=self.deadband, backlash=self.backlash)
        if not -360 <= self.imu_rotation <= 360:
            raise InputError(f"--imu-rotation must be in [-360, 360] deg, got {self.imu_rotation!r}")
        for flag, wheels in (("--invert-encoder", self.invert_encoder), ("--invert-motor", self.invert_motor)):
            if isinstance(wheels, str) or any(w not in WHEELS for w in wheels):
                raise InputError(f"{flag} takes wheels out of {list(WHEELS)}, got {wheels!r}")
        for name, at in self.raise_flags:
            if name not in RAISABLE_FLAGS or not at >= 0:
                raise InputError(f"--raise-flag must be NAME:T with NAME in {sorted(RAISABLE_FLAGS)} and T >= 0 s, "
                                 f"got {name}:{at}")


RAISABLE_FLAGS = {name.lower(): bit for bit, name in protocol.FLAG_NAMES.items()}  # fell, watchdog


def wiring_of(settings: EmulatorSettings) -> Wiring:
    """The emulator's wiring faults as a :class:`Wiring` (the fault direction)."""
    return Wiring(swap_encoders=settings.swap_wheels, invert_encoder=tuple(dict.fromkeys(settings.invert_encoder)),
                  swap_motors=settings.swap_wheels, invert_motor=tuple(dict.fromkeys(settings.invert_motor)),
                  imu_rotation=wrap_degrees(settings.imu_rotation))


class _SocketLink:
    def __init__(self, conn):
        self.conn = conn
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def read(self):
        try:
            data = self.conn.recv(4096)
        except (BlockingIOError, InterruptedError):
            return b""
        if data == b"":
            raise ConnectionError("host closed the link")
        return data

    def write(self, data):
        self.conn.sendall(data)

    def wait(self, timeout):
        """Block until there is something to read (True) or timeout s pass."""
        return bool(select.select([self.conn], [], [], timeout)[0])

    def close(self):
        try:
            self.conn.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.conn.close()


class _FdLink:
    def __init__(self, fd):
        self.fd = fd
        os.set_blocking(fd, False)

    def read(self):
        try:
            return os.read(self.fd, 4096)
        except (BlockingIOError, InterruptedError):
            return b""

    def write(self, data):
        try:
            os.write(self.fd, data)
        except BlockingIOError:
            pass  # nobody reads the pty: the frame is lost, as on a real UART

    def wait(self, timeout):
        return bool(select.select([self.fd], [], [], timeout)[0])

    def close(self):
        os.close(self.fd)


TRUTH_COLUMNS = ["t", *STATE_NAMES, "armed", "fell", "T_r", "T_l", "watchdog"]  # T: the torque applied, N m


class RobotEmulator:
    """The robot side of the link.

    ``truth_path`` is opened here (so a bad path is an error before any host
    connects) and written line by line, so it survives the emulator's end.
    """

    def __init__(self, params: RobotParams, settings: EmulatorSettings = EmulatorSettings(), truth_path=None,
                 rotor: str = "lab", actuator=None):
        self.params = params
        self.settings = settings
        # a DC motor or stepper robot: a TORQUE frame carries the actuator's command (V, rad/s^2)
        self.actuator = None if actuator is None or actuator.is_ideal_torque else actuator
        self.command_limit = params.torque_limit if self.actuator is None else self.actuator.command_limit(params)
        self.lost_steps = 0  # full steps a stepper has lost (FLAG_STEPS_LOST from the first on)
        self.sensor_rate = settings.sensor_rate or SENSOR_FRAMES_PER_PERIOD / params.sample_time  # Hz
        self.dt = 1.0 / self.sensor_rate
        self.rng = np.random.default_rng(settings.seed)
        self.wiring = wiring_of(settings)
        self.plant = self._make_plant(params, rotor)
        self._torque_in = self.plant.GetInputPort("torque")
        self._lost_out = self.plant.GetOutputPort("lost_steps") if self.plant.HasOutputPort("lost_steps") else None
        self.simulator = Simulator(self.plant)
        self.context = self.simulator.get_mutable_context()
        x0 = np.zeros(NUM_STATES)
        x0[THETA] = settings.theta0
        set_initial_state(self.plant, self.context, x0)
        self._torque_in.FixValue(self.context, np.zeros(NUM_INPUTS))
        self.decoder = self._new_decoder()
        self.armed = False
        self.ever_armed = False
        self.fell = False
        self.fell_at = None  # robot time s at which it came to lie on the floor (or FELL was raised)
        self.stopped_at = None  # robot time s at which it last disarmed (its torque zero)
        self.watchdog_tripped = False
        self.torque = np.zeros(NUM_INPUTS)
        self.applied = np.zeros(NUM_INPUTS)  # the torque of the last physics step
        self.last_command_time = None
        self.version = protocol.V1  # what it speaks on this connection: v1 until a v2 host frame arrives
        self._info_count = None  # v2: SENSOR frames since its INFO (None: INFO due with the next frame)
        self.ack_seq = None  # seq of the newest host frame acted on (v2)
        self.seq = 0
        self.t = 0.0  # robot time, s
        self._prev_v = 0.0
        self._span = self.dt  # s, the last physics step
        self._outbox = collections.deque()  # (due time, frame) for the latency fault
        self._first_frame = None  # robot time of the host's first frame
        self._truth_file = None
        self._truth = None
        if truth_path:
            try:
                self._truth_file = open(truth_path, "w", newline="", buffering=1)  # line-buffered
            except OSError as err:
                raise InputError(f"--truth: cannot write {str(truth_path)!r}: {err.strerror}") from None
            self._truth = csv.writer(self._truth_file)
            self._truth.writerow(TRUTH_COLUMNS)

    def _make_plant(self, params: RobotParams, rotor: str):
        """The physics: the lab's plant, or the stand (``settings.on_stand``); input ``torque``
        (N m on the wheels), output ``state`` (the lab's six states). A robot with a DC motor or
        a stepper: its actuator in front (``ActuatedPlant``), input ``torque`` then the command
        (V, rad/s^2), and a stepper's ``lost_steps``. The nonidealities of ``settings``
        (``NonidealPlant``) sit between the actuator (or the torque) and the plant."""
        plant = StandPlant(params, self.settings.theta0) if self.settings.on_stand else TwabrPlant(params, rotor)
        if self.settings.nonideal.any:  # deadband, backlash, Coulomb friction between motor and wheel
            plant = NonidealPlant(plant, params, self.settings.nonideal)
        if self.actuator is None:
            return plant
        return ActuatedPlant(plant, actuator_system(params, self.actuator, rotor,
                                                    pullout_scale=self.settings.pullout_scale))

    def _new_decoder(self):
        """A new connection: new replay tracking, and v1 until the host speaks v2."""
        self.version = protocol.V1
        self.ack_seq = None
        return protocol.FrameDecoder(accept=(protocol.TORQUE, protocol.ARM, protocol.DISARM, protocol.HEARTBEAT,
                                             protocol.REFERENCE))

    # ------------------------------------------------------------ robot
    def state(self):
        return self.context.get_continuous_state_vector().CopyToVector()[:6]

    def handle(self, frame: protocol.Frame, now: float):
        """Act on one valid host frame (robot time ``now``)."""
        if self._first_frame is None:
            self._first_frame = now
        if frame.version >= protocol.V2:
            if self.version != protocol.V2:
                self._info_count = None  # the host speaks v2: say what the wheels take with the next frame
            self.version = protocol.V2
        if frame.type == protocol.ARM and frame.version >= protocol.V2 and frame.payload[0] != protocol.MODE_HOST:
            return  # onboard mode: not emulated, not acted on, not acknowledged
        if frame.type != protocol.TORQUE or self.armed:  # a TORQUE is acted on only while armed
            self.ack_seq = frame.seq
        if frame.type == protocol.ARM:
            self.armed = self.ever_armed = True
            self.watchdog_tripped = False
            self.torque = np.zeros(NUM_INPUTS)  # only a TORQUE received from now on moves the wheels
            self.last_command_time = now
        elif frame.type == protocol.DISARM:
            self.armed = False
            self.watchdog_tripped = False  # as the reference firmware: WATCHDOG until the next ARM or DISARM
            self.torque = np.zeros(NUM_INPUTS)
        elif frame.type == protocol.TORQUE:
            self.last_command_time = now
            if self.armed:
                u = np.array(frame.payload, dtype=float)
                self.torque = np.clip(np.nan_to_num(u, nan=0.0, posinf=0.0, neginf=0.0),
                                      -self.command_limit, self.command_limit)
        elif frame.type in (protocol.HEARTBEAT, protocol.REFERENCE):
            self.last_command_time = now

    def _applied_torque(self, now: float) -> np.ndarray:
        """The torque to apply now, N m. The watchdog (no host frame for
        ``settings.watchdog`` s while armed, or the injected flag) zeroes it, sets
        WATCHDOG until the next ARM or DISARM and disarms: a late TORQUE never moves the wheels again."""
        watchdog = self.last_command_time is None or now - self.last_command_time > self.settings.watchdog \
            or self._raised(protocol.FLAG_WATCHDOG)
        if self.armed and watchdog:
            self.watchdog_tripped = True
            self.armed = False
            self.torque = np.zeros(NUM_INPUTS)
        return self.torque if self.armed else np.zeros(NUM_INPUTS)

    def status_flags(self) -> int:
        return ((protocol.FLAG_ARMED if self.armed else 0) | (protocol.FLAG_FELL if self.fell else 0)
                | (protocol.FLAG_WATCHDOG if self.watchdog_tripped else 0)
                | (protocol.FLAG_ACK_VALID if self.version >= protocol.V2 and self.ack_seq is not None else 0)
                | (protocol.FLAG_STEPS_LOST if self.lost_steps else 0))

    def _raised(self, flag):
        return any(RAISABLE_FLAGS[name] == flag and self.t >= at for name, at in self.settings.raise_flags)

    def step(self, now: float, until: float | None = None):
        """Advance the physics with the held torque by one sensor period, or (real
        time) to robot time ``until``: after a stall of the emulator's own loop the
        robot clock keeps wall time, as a robot's hardware clock does, instead of
        falling behind it for good."""
        until = self.t + self.dt if until is None else max(until, self.t + self.dt)
        self._span = until - self.t
        self.applied = self.wiring.wheel_torques(self._applied_torque(now))  # the wheels', through the wiring
        self._prev_v = self.state()[V]
        if self._raised(protocol.FLAG_FELL):
            self._fall(self.t)
        if self.ever_armed and not self.armed and self.stopped_at is None:
            self.stopped_at = self.t
        elif self.armed:
            self.stopped_at = None
        if self.ever_armed and not self.fell:
            self._torque_in.FixValue(self.context, self.applied)
            self.simulator.AdvanceTo(self.context.get_time() + self._span)
            if self._lost_out is not None:  # a stepper: steps lost past its pull-out torque
                counts = np.abs(self._lost_out.Eval(self.context))
                self.lost_steps = max(self.lost_steps, int(np.sum(counts)))
            if abs(self.state()[THETA]) > FELL_ANGLE:
                self._fall(until)  # lying on the floor: the emulation of this robot ends here
        self.t = until

    def _fall(self, t):
        if not self.fell:
            self.fell, self.fell_at = True, t

    def summary(self) -> str:
        """One line for the end: where the robot ended up (the truth's last word)."""
        s = self.state()
        if self.fell:
            after = "" if self.stopped_at is None or self.stopped_at > self.fell_at else \
                f", {self.fell_at - self.stopped_at:.2f} s after it stopped"
            return f"fell at t = {self.fell_at:.2f} s{after}"
        what = "holding (HOLD)" if self.armed and self.status_flags() & protocol.FLAG_HOLD else \
            "armed" if self.armed else "stopped" if self.ever_armed else "never armed"
        return (f"upright at t = {self.t:.2f} s, {what}: theta {s[THETA]:+.3f} rad, x {s[X]:+.3f} m")

    def info_frame(self) -> bytes:
        """v2: the INFO frame due before this SENSOR frame (when the host first spoke v2, then while
        disarmed before every ``protocol.INFO_EVERY``-th), else b""."""
        if self.version < protocol.V2:
            return b""
        if self._info_count is not None and (self.armed or self._info_count < protocol.INFO_EVERY - 1):
            self._info_count += 0 if self.armed else 1
            return b""
        self._info_count = 0
        kind = "torque" if self.actuator is None else self.actuator.type
        info = protocol.RobotInfo(kind, protocol.ACTUATOR_UNITS[kind], float(self.command_limit))
        frame = protocol.encode(protocol.INFO, self.seq, info.payload(), protocol.V2)
        self.seq = (self.seq + 1) & 0xFFFF
        return frame

    def sensor_frame(self) -> bytes:
        """The next SENSOR frame (this connection's version; v2 with ack_seq), after an INFO frame
        when one is due (:meth:`info_frame`)."""
        info = self.info_frame()
        counts, a_raw, g_raw = self.sensor_readings()
        fields = (self._t_us(), counts[0], counts[1], *a_raw, *g_raw, self.status_flags())
        if self.version >= protocol.V2:
            fields += (0 if self.ack_seq is None else self.ack_seq,)
        frame = protocol.encode(protocol.SENSOR, self.seq, fields, self.version)
        self.seq = (self.seq + 1) & 0xFFFF
        return info + frame

    def _sync_frame(self) -> bytes:
        """Lockstep: the SYNC after a period's sensor frames (one seq for all the robot's frames)."""
        frame = protocol.encode(protocol.SYNC, self.seq, (self._t_us(),), self.version)
        self.seq = (self.seq + 1) & 0xFFFF
        return frame

    def sensor_readings(self):
        """What the sensors read now: encoder counts [2], raw accelerometer [3] and gyro [3] (ints)."""
        s = self.state()
        st = self.settings
        beta_r, beta_l = wheel_angles(s[X], s[ALPHA], self.params)
        counts = self.wiring.raw_counts([round(b / (2 * math.pi) * st.counts_per_rev) for b in (beta_r, beta_l)])
        if st.encoder_jump is not None and self.t >= st.encoder_jump:
            counts[0] = 2**31 - 1
        v_dot = 0.0 if not self.ever_armed else (s[V] - self._prev_v) / self._span
        if st.on_stand:  # the wheels turn, the body is still (StandPlant): the IMU sees gravity only
            v_dot, s = 0.0, np.where(np.isin(np.arange(NUM_STATES), (ALPHA_DOT, THETA_DOT)), 0.0, s)
        g, theta = self.params.g, s[THETA]
        noise = self.rng.normal(size=6)
        accel = np.array([v_dot * math.cos(theta) - g * math.sin(theta), 0.0,
                          v_dot * math.sin(theta) + g * math.cos(theta)]) + st.accel_noise * noise[:3]
        gyro = np.array([-s[ALPHA_DOT] * math.sin(theta), s[THETA_DOT] + st.gyro_bias,
                         s[ALPHA_DOT] * math.cos(theta)]) + st.gyro_noise * noise[3:]
        accel, gyro = self.wiring.imu_reading(accel), self.wiring.imu_reading(gyro)  # the IMU's mounting
        a_raw = np.clip(np.round(accel * protocol.ACCEL_LSB_PER_MS2), -32768, 32767).astype(int)
        g_raw = np.clip(np.round(gyro * protocol.GYRO_LSB_PER_RADS), -32768, 32767).astype(int)
        return counts, [int(v) for v in a_raw], [int(v) for v in g_raw]

    def _t_us(self):
        return int(round(self.t * 1e6)) % 2**32

    def _faulty(self, frame: bytes) -> bytes | None:
        st = self.settings
        if self.rng.random() < st.drop:
            return None
        if self.rng.random() < st.corrupt:
            frame = bytearray(frame)
            i = int(self.rng.integers(0, len(frame) - 1))
            frame[i] ^= int(self.rng.integers(1, 256))
            frame = bytes(frame)
        return frame

    def _write_truth(self):
        if self._truth:
            self._truth.writerow([f"{self.t:.6f}", *(f"{v:.9g}" for v in self.state()), int(self.armed),
                                  int(self.fell), *(f"{v:.9g}" for v in self.applied), int(self.watchdog_tripped)])

    def _tick(self, link, now, until=None):
        """One sensor period: physics, truth, the sensor frame (faults injected), due frames out."""
        self.step(now, until)
        self._write_truth()
        frame = self._faulty(self.sensor_frame())
        if frame is not None:
            self._outbox.append((now + self.settings.latency, frame))
        while self._outbox and self._outbox[0][0] <= now + 1e-9:
            link.write(self._outbox.popleft()[1])

    def _cut(self, now):
        after = self.settings.disconnect_after
        return after is not None and self._first_frame is not None and now >= self._first_frame + after - 1e-9

    def _cut_reason(self):
        return (f"link cut {self.settings.disconnect_after} s after the host's first frame (fault injection) "
                f"at unix time {time.time():.3f}, monotonic time {time.monotonic():.3f}")

    def _receive(self, link):
        """The host's valid frames now on the link, or None if the host closed it."""
        try:
            return self.decoder.feed(link.read())
        except ConnectionError:
            return None

    def close(self):
        if self._truth_file:
            self._truth_file.close()

    def run_out(self, now, clock=None):
        """The host is gone: run on (physics and truth, no link), so the truth tells what a floor
        would: while the robot is armed (its watchdog stops it, or a robot with a controller holds:
        then for ``settings.run_out`` s), and once it stopped, until it lies on the floor or
        RUN_OUT_AFTER_STOP s have passed. ``clock()`` gives robot time in real time (None:
        lockstep, one sensor period a step)."""
        start = self.t
        while self.t < self.settings.max_time and self.ever_armed:
            if self.armed and self.t - start >= self.settings.run_out - 1e-9:
                break
            if not self.armed and (self.fell or (self.stopped_at is not None
                                                 and self.t - self.stopped_at >= RUN_OUT_AFTER_STOP - 1e-9)):
                break
            if clock is not None:
                delay = self.t - clock()
                if delay > 0:
                    time.sleep(delay)
                now = clock()
                self.step(now, now + self.dt)
            else:
                now = self.t
                self.step(now)
            self._write_truth()
            self.sensor_frame()  # the robot samples on (its own controller runs there), nobody listening

    # ------------------------------------------------------------ serving
    def serve(self, link, log=print):
        """Run the robot in real time on an open link until the host leaves, the
        link is cut or ``max_time`` passes."""
        self.decoder = self._new_decoder()  # a new connection: a new session
        st = self.settings
        start = time.monotonic()
        next_tick = start + self.dt
        reason = "max time reached"
        try:
            while True:
                now = time.monotonic() - start
                if self._cut(now):
                    reason = self._cut_reason()
                    link.close()  # the robot runs on, on its own, until its watchdog stops it
                    self.run_out(now, lambda: time.monotonic() - start)
                    break
                if now >= st.max_time:
                    break
                frames = self._receive(link)
                if frames is None:
                    reason = "host closed the link"
                    self.run_out(now, lambda: time.monotonic() - start)
                    break
                for frame in frames:
                    self.handle(frame, now)
                try:
                    self._tick(link, now, now + self.dt)
                except (BrokenPipeError, ConnectionError, OSError):
                    reason = "host closed the link"
                    self.run_out(now, lambda: time.monotonic() - start)
                    break
                next_tick += self.dt
                delay = next_tick - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -10 * self.dt:
                    next_tick = time.monotonic()  # fell behind: do not try to catch up
        finally:
            link.close()
            self.close()
        log(f"robot-emulator: stopped: {reason}; decoder {dataclasses.asdict(self.decoder.stats)}")
        log(f"robot-emulator: the robot {self.summary()}")
        return reason

    def frames_per_period(self) -> int:
        """Sensor frames per control period in lockstep; InputError unless a whole number."""
        per_period = self.params.sample_time / self.dt
        if abs(per_period - round(per_period)) > 1e-9 or round(per_period) < 1:
            raise InputError(f"--lockstep needs --sensor-rate * sample_time to be a whole number >= 1, got "
                             f"{self.sensor_rate:g} Hz * {self.params.sample_time:g} s = {per_period:g}")
        return round(per_period)

    def serve_lockstep(self, link, log=print):
        """Advance one control period (sample_time) per HEARTBEAT or TORQUE received,
        then send that period's sensor frames and a SYNC; robot time only."""
        self.decoder = self._new_decoder()
        per_period = self.frames_per_period()
        reason = "max time reached"
        try:
            while self.t < self.settings.max_time - 1e-9:
                if self._cut(self.t):
                    reason = self._cut_reason()
                    link.close()  # the robot runs on, on its own, until its watchdog stops it
                    self.run_out(self.t)
                    break
                if not link.wait(LOCKSTEP_IDLE):
                    reason = f"no host frame for {LOCKSTEP_IDLE} s"
                    break
                frames = self._receive(link)
                if frames is None:
                    reason = "host closed the link"
                    self.run_out(self.t)
                    break
                try:
                    for frame in frames:
                        self.handle(frame, self.t)
                        if frame.type in (protocol.TORQUE, protocol.HEARTBEAT, protocol.REFERENCE):
                            for _ in range(per_period):
                                self._tick(link, self.t)
                            link.write(self._sync_frame())
                            if self._cut(self.t):
                                break
                except (BrokenPipeError, ConnectionError, OSError):
                    reason = "host closed the link"
                    self.run_out(self.t)
                    break
        finally:
            link.close()
            self.close()
        log(f"robot-emulator: stopped: {reason}; decoder {dataclasses.asdict(self.decoder.stats)}")
        log(f"robot-emulator: the robot {self.summary()}")
        return reason


LOCKSTEP_IDLE = 30.0  # s of wall time without a host frame before a lockstep emulator gives up
RUN_OUT_AFTER_STOP = 5.0  # s of physics after the robot stopped, unless it lies on the floor sooner


def parse_listen(text: str):
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise InputError(f"--listen must be HOST:PORT, got {text!r}")
    try:
        port_number = int(port)
    except ValueError:
        raise InputError(f"--listen port must be an integer in [0, 65535], got {port!r}") from None
    if not 0 <= port_number <= 65535:
        raise InputError(f"--listen port must be an integer in [0, 65535], got {port!r}")
    return host, port_number


def serve_tcp(emulator: RobotEmulator, listen: str, log=print, lockstep: bool = False):
    """Listen on HOST:PORT, announce the address, serve one host."""
    host, port = parse_listen(listen)
    server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        server.bind((host, port))
    except OSError as err:
        raise InputError(f"cannot listen on {listen}: {err.strerror}") from None
    server.listen(1)
    bound_host, bound_port = server.getsockname()[:2]
    log(f"robot-emulator: listening on socket://{bound_host}:{bound_port}")
    try:
        ready, _, _ = select.select([server], [], [], emulator.settings.max_time)
        if not ready:
            return "nobody connected"
        conn, peer = server.accept()
        log(f"robot-emulator: host connected from {peer[0]}:{peer[1]}")
        serve = emulator.serve_lockstep if lockstep else emulator.serve
        return serve(_SocketLink(conn), log)
    finally:
        server.close()
        emulator.close()


def serve_pty(emulator: RobotEmulator, log=print, lockstep: bool = False):
    """Create a pseudo-terminal, announce its path, serve whoever opens it."""
    import tty  # POSIX only (termios): this module stays importable elsewhere

    master, slave = os.openpty()
    tty.setraw(slave)
    log(f"robot-emulator: pty {os.ttyname(slave)}")
    try:
        serve = emulator.serve_lockstep if lockstep else emulator.serve
        return serve(_FdLink(master), log)
    finally:
        os.close(slave)
        emulator.close()
