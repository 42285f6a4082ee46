"""``twabr check-robot``: the first power-on of a robot on a stand, step by step.

The robot sits on a bring-up stand: wheels off the ground, body held still and leaning
forward by STAND_LEAN_MIN..STAND_LEAN_MAX (the lean shows the IMU's heading: upright,
gravity is on the vertical axis whatever way the IMU faces). The sequence, each step
announced before anything moves, torques at most RAMP_MAX_FRACTION of the torque limit:

1. **rest** (REST_TIME s, nothing moves): the gyro's pitch bias, the gravity direction
   (the IMU's heading about the vertical axis, from the horizontal part of gravity), the
   link (frame rate, loop delay from the v2 acknowledgements, period jitter);
2. **ramp**, each TORQUE channel in turn: a slow torque ramp until an encoder moves by
   MOVE_COUNTS: the torque at which the wheel starts to move (the deadband);
3. **drive**, each channel in turn, just above where it started: the wheel turns up to one
   revolution. Which wheel turned, which way, and how far is *seen* (a person at the
   stand, asked; or, on the emulator, its ``--truth`` file: :class:`TruthWatcher`):
   encoders and motors cannot be told apart otherwise (an inverted motor read by an
   inverted encoder looks right on the stand and falls on the floor). From it: which motor
   drives which wheel and its sign, which encoder reads which wheel and its sign, the
   counts per revolution.

Each check is PASS or FAIL with its measured value; the failures give the robot-file
patch (``sensors:`` and ``actuator:`` keys, :class:`~.wiring_faults.Wiring`) that the
host driver applies. The checks run *through* the robot file's present wiring keys, so
a patched file passes, and a patch is composed with the keys already there.

Safety: the robot is armed only for steps 2 and 3; every period sends a command (the
robot's 100 ms watchdog); a moving body (not on a stand), a robot flag, a lost link or a
stop signal (Ctrl-C) end the sequence with zero torque and DISARM.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time

import numpy as np

from twabr_drake.hardware import protocol
from twabr_drake.hardware.driver import HardwareDriver
from twabr_drake.hardware.sensing import accel_tilt
from twabr_drake.hardware.wiring_faults import LEFT, RIGHT, Wiring, encoder_keys, motor_keys, wrap_degrees
from twabr_drake.model.actuators.config import COMMAND_UNITS, STEPPER
from twabr_drake.model.plant import wheel_angles
from twabr_drake.model.sensors import WHEELS
from twabr_drake.model.settings import SENSOR_FRAMES_PER_PERIOD

REST_TIME = 1.0  # s at rest: gyro bias and gravity (200 samples at 200 Hz)
GYRO_BIAS_LIMIT = 0.05  # rad/s (2.9 deg/s): a larger zero-rate offset is written into the robot file
IMU_HEADING_TOLERANCE = 3.0  # deg
STAND_LEAN_MIN = 0.05  # rad (3 deg): less and the IMU's heading cannot be read from gravity
STAND_LEAN_MAX = 0.2  # rad (11 deg): the run's arming limit (link.arm_tilt default)
BODY_MOVED = 0.05  # rad of tilt change while the wheels turn: the body is not held by a stand
RAMP_RATE_FRACTION = 0.05  # of the torque limit per s (0.02 N m/s on the BalanceBug)
RAMP_MAX_FRACTION = 0.25  # of the torque limit: the ramp's end (0.1 N m)
MOVE_COUNTS = 3  # encoder counts that mean the wheel moved
DEADBAND_LIMIT_FRACTION = 0.0125  # of the torque limit (5 mN m on the BalanceBug): a larger start torque is a deadband
DRIVE_FRACTION = 0.025  # of the torque limit above the start torque (0.01 N m): the drive step
DRIVE_TIME = 3.0  # s, the longest drive step (or one revolution)
SETTLE_TIME = 0.5  # s of zero torque after a ramp or drive (the wheel coasts to rest)
COUNTS_TOLERANCE = 0.03  # relative: counts per revolution
FRAME_RATE_TOLERANCE = 0.1  # relative
JITTER_LIMIT_FRACTION = 0.5  # of Ts: p99 period jitter (the run's "late tick")
ACCELERATION_UNIT = COMMAND_UNITS[STEPPER]  # a command the wheel's speed integrates (rad/s^2)
ANNOUNCE_PAUSE = 1.0  # s between announcing a step and moving anything (real time only)
# s without a sensor frame before the sequence stops: on the stand, with torques this small and the robot's
# own 100 ms watchdog zeroing them, a host stall is ridden through (twabr run stops at link.sensor_timeout)
STALL_RIDE = 0.5


class Aborted(Exception):
    """The sequence cannot go on (not on a stand, a robot flag, the link); zero torque and DISARM follow."""


class WatchdogTripped(Aborted):
    """The robot's own watchdog zeroed the torque and disarmed (this computer stalled past it)."""


@dataclasses.dataclass
class Check:
    """One check: ``measured`` and ``expected`` (numbers, strings or lists), ``unit``,
    ``fault`` the name of the wiring fault it found (the emulator's flag), ``patch`` the
    robot-file keys it needs ({"sensors": {...}, "actuator": {...}})."""

    name: str
    passed: bool
    measured: object
    expected: object
    unit: str = ""
    note: str = ""
    fault: str | None = None
    patch: dict = dataclasses.field(default_factory=dict)

    def line(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        text = f"{'PASS' if self.passed else 'FAIL'} {self.name}: measured {_fmt(self.measured)}{unit}, expected " \
               f"{_fmt(self.expected)}{unit}"
        return text + (f" ({self.note})" if self.note else "")

    def as_json(self) -> dict:
        return {"name": self.name, "passed": self.passed, "measured": self.measured, "expected": self.expected,
                "unit": self.unit, "note": self.note, "fault": self.fault, "patch": self.patch}


def _fmt(value) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return str(value)


@dataclasses.dataclass
class Report:
    checks: list
    patch: dict
    faults: list
    aborted: str | None = None

    @property
    def passed(self) -> bool:
        return self.aborted is None and all(c.passed for c in self.checks)

    def as_json(self) -> dict:
        return {"passed": self.passed, "aborted": self.aborted, "faults": self.faults, "patch": self.patch,
                "checks": [c.as_json() for c in self.checks]}


@dataclasses.dataclass(frozen=True)
class WheelMotion:
    """What was seen of a drive step: ``wheel`` ("r", "l" or None: none turned) and
    ``turns`` (signed, forward positive)."""

    wheel: str | None
    turns: float


class TruthWatcher:
    """The eye on the emulator's wheels: its ``--truth`` CSV (robot time, x, alpha...),
    the true wheel angles over a step (robot time t0 to t1)."""

    def __init__(self, path, params, timeout: float = 10.0):
        self.path, self.params, self.timeout = path, params, timeout

    def _rows(self, t1):
        end = time.monotonic() + self.timeout
        while True:
            with open(self.path, newline="") as f:
                rows = [(float(r["t"]), float(r["x"]), float(r["alpha"])) for r in csv.DictReader(f)]
            if rows and rows[-1][0] >= t1 - 1e-6 or time.monotonic() > end:
                return rows
            time.sleep(0.05)

    def __call__(self, wheel_prompt: str, t0: float, t1: float) -> WheelMotion:
        rows = self._rows(t1)
        at = lambda t: min(rows, key=lambda r: abs(r[0] - t))  # noqa: E731
        (_, x0, a0), (_, x1, a1) = at(t0), at(t1)
        b0, b1 = np.array(wheel_angles(x0, a0, self.params)), np.array(wheel_angles(x1, a1, self.params))
        turns = (b1 - b0) / (2 * math.pi)
        j = int(np.argmax(np.abs(turns)))
        if abs(turns[j]) < 0.01:
            return WheelMotion(None, 0.0)
        return WheelMotion(WHEELS[j], float(turns[j]))


def ask_person(read=input, say=print):
    """The eye of a person at the stand: asks after each drive step."""

    def observe(wheel_prompt: str, t0: float, t1: float) -> WheelMotion:
        while True:
            answer = read(f"check-robot: {wheel_prompt}: which wheel turned, which way, about how many turns? "
                          "[rf | rb | lf | lb | none] [turns, default 1]: ").strip().lower().split()
            if answer and answer[0] == "none":
                return WheelMotion(None, 0.0)
            if answer and answer[0] in ("rf", "rb", "lf", "lb"):
                try:
                    turns = float(answer[1]) if len(answer) > 1 else 1.0
                except ValueError:
                    turns = -1.0
                if turns > 0:
                    return WheelMotion(answer[0][0], turns if answer[0][1] == "f" else -turns)
            say("check-robot: answer e.g. 'rf' (the right wheel, forward: its top moving to the front), 'lb 0.5', "
                "or 'none'")

    return observe


class BringUp:
    """The link for the sequence: a HardwareDriver (the robot file's wiring undone), one
    command per period, in real time or lockstep."""

    def __init__(self, driver: HardwareDriver, say=print, pause: bool = True, integrating: bool = False):
        self.driver, self.say = driver, say
        # an acceleration command (a stepper): zero holds the wheel's speed; settle() brakes it first
        self.integrating = integrating
        self.command_speed = np.zeros(2)  # rad/s, the integral of the commands sent (integrating only)
        self.Ts = driver.Ts
        self.pause = pause and not driver.lockstep
        self.samples = []  # (robot time, fields) of every accepted frame
        self.wall = []  # host clock at each period
        self._next = time.monotonic()

    def period(self, torque=None):
        """One control period: a TORQUE (armed) or HEARTBEAT, then the frames that came."""
        d = self.driver
        if torque is None:
            d._write(protocol.HEARTBEAT)
        else:
            d.sent = np.clip(np.asarray(torque, dtype=float), -d.command_limit, d.command_limit)
            d._write(protocol.TORQUE, tuple(d.sent))
            self.command_speed += d.sent * self.Ts
        if not d.lockstep:
            self._next += self.Ts
            delay = self._next - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -10 * self.Ts:
                self._next = time.monotonic()
        self.wall.append(time.monotonic())
        got = []
        for frame in d._receive():
            accepted, _ = d._accept_sensor(frame)
            if accepted:
                got.append((d.robot_clock.time, frame.sensor))
        self.samples += got
        if d.armed:
            self._safety(got)
        return got

    def _safety(self, got):
        d = self.driver
        flags = d._flags
        if flags & protocol.FLAG_WATCHDOG and not flags & protocol.FLAG_FELL:
            raise WatchdogTripped("the robot's watchdog tripped: no command from this computer for its watchdog time")
        if flags & (protocol.FLAG_FELL | protocol.FLAG_WATCHDOG):
            names = [name for bit, name in protocol.FLAG_NAMES.items() if flags & bit]
            raise Aborted(f"the robot reports {' and '.join(names)}")
        since = d.clock() - d._arrival if d._arrival is not None else math.inf
        if since > max(d.link.sensor_timeout, STALL_RIDE):
            raise Aborted(f"no valid sensor frame for {since:.3f} s")

    def run(self, seconds, torque=None):
        start = len(self.samples)
        for _ in range(max(1, round(seconds / self.Ts))):
            self.period(torque)
        return self.samples[start:]

    def settle(self):
        """The wheels to rest: a torque or voltage command set to zero (they coast down); an
        acceleration command first brakes the speed it has built up. Then SETTLE_TIME s at zero."""
        if self.integrating:
            brake = RAMP_MAX_FRACTION * self.driver.command_limit
            for _ in range(round(DRIVE_TIME / self.Ts)):
                if not np.any(np.abs(self.command_speed) > 1e-9):
                    break
                self.period(-np.clip(self.command_speed / self.Ts, -brake, brake))
        self.run(SETTLE_TIME, np.zeros(2))

    def announce(self, text):
        self.say(f"check-robot: {text}")
        if self.pause:
            self.run(ANNOUNCE_PAUSE)

    @property
    def robot_time(self):
        return self.driver.robot_clock.time

    def counts(self):
        return np.array(self.samples[-1][1][1:3], dtype=float)

    def tilt(self):
        return self.driver.filter.theta


def _rest(b: BringUp, params, wiring: Wiring, expected_rate, delay_limit=None):
    b.announce(f"step 1, rest: {REST_TIME:g} s, nothing moves. The robot must be on its stand, wheels free, body "
               "still and leaning FORWARD (nose down) by 3 to 11 degrees")
    start_wall = len(b.wall)
    samples = b.run(REST_TIME)
    if len(samples) < 2:
        raise Aborted(f"{len(samples)} valid sensor frames in {REST_TIME:g} s: is the robot on?")
    p = np.array([s for _, s in samples], dtype=float)
    t = np.array([t for t, _ in samples])
    checks = []
    bias = float(np.mean(p[:, 7])) / protocol.GYRO_LSB_PER_RADS
    new_bias = round(wiring.gyro_bias + bias, 4)
    checks.append(Check("gyro_bias", abs(bias) <= GYRO_BIAS_LIMIT, round(bias, 5), f"|bias| <= {GYRO_BIAS_LIMIT}",
                        "rad/s", "pitch gyro at rest; the run's at-rest estimate removes what is left",
                        None if abs(bias) <= GYRO_BIAS_LIMIT else "gyro-bias",
                        {} if abs(bias) <= GYRO_BIAS_LIMIT else {"sensors": {"gyro_bias": new_bias}}))
    acc = np.mean(p[:, 3:6], axis=0) / protocol.ACCEL_LSB_PER_MS2
    horizontal = math.hypot(acc[0], acc[1])
    lean = math.atan2(horizontal, acc[2])
    upright = acc[2] > 0
    checks.append(Check("imu_z_up", bool(upright), round(float(acc[2]), 3), "> 0", "m/s^2",
                        "" if upright else "gravity reads downwards: the IMU is mounted upside down (no robot-file "
                        "key undoes that: mount it z up)"))
    good_lean = STAND_LEAN_MIN <= lean <= STAND_LEAN_MAX
    checks.append(Check("stand_lean", good_lean, round(lean, 4), [STAND_LEAN_MIN, STAND_LEAN_MAX], "rad",
                        "the body's lean on the stand, from gravity" if good_lean else
                        "lean the robot forward against the stand by 3 to 11 degrees and run again"))
    if good_lean and upright:
        heading = math.degrees(math.atan2(acc[1], -acc[0]))  # the body's forward axis seen by the (fixed) IMU
        ok = abs(heading) <= IMU_HEADING_TOLERANCE
        new = float(wrap_degrees(round(wiring.imu_rotation + heading)))
        checks.append(Check("imu_rotation", ok, round(heading, 2), 0.0, "deg",
                            "the IMU's heading about the vertical axis, from gravity's forward part",
                            None if ok else f"imu-rotation {new:g}", {} if ok else {"sensors": {"imu_rotation": new}}))
    checks.append(_link_check(b, t, start_wall, expected_rate, delay_limit))
    b.driver.gyro_bias = bias  # as the run's calibration: the tilt filter from here on
    b.driver.filter.theta = accel_tilt(acc[0], acc[2])
    return checks


def _link_check(b: BringUp, t, start_wall, expected_rate, delay_limit=None) -> Check:
    """Frame rate, the loop delay (v2 acknowledgements) against ``delay_limit`` ((s, why) or
    None: not judged), the period jitter (real time)."""
    d = b.driver
    span = t[-1] - t[0]
    rate = float((len(t) - 1) / span) if span > 0 else 0.0
    delay = d.link_delay()
    wall = np.diff(np.array(b.wall[start_wall:]))
    jitter = float(np.percentile(np.abs(wall - b.Ts), 99)) if len(wall) and not d.lockstep else 0.0
    ok_rate = abs(rate - expected_rate) <= FRAME_RATE_TOLERANCE * expected_rate
    ok_jitter = jitter <= JITTER_LIMIT_FRACTION * b.Ts
    ok_delay = delay_limit is None or delay is None or delay <= delay_limit[0]
    measured = {"frame_rate_hz": round(rate, 2), "loop_delay_s": None if delay is None else round(delay, 5),
                "period_jitter_p99_s": round(jitter, 5)}
    expected = {"frame_rate_hz": expected_rate, "period_jitter_p99_s": f"<= {JITTER_LIMIT_FRACTION * b.Ts:g}"}
    if delay_limit is not None:
        expected["loop_delay_s"] = f"<= {delay_limit[0]:g}"
    note = "loop delay: v2 acknowledgements of the HEARTBEATs" if delay is not None else \
        "a v1 robot: the loop delay is measured from the ARM round trip by twabr run"
    if delay_limit is not None:
        note += f"; {delay_limit[1]}"
    if d.lockstep:
        note += "; lockstep: no wall clock, jitter not measured"
    return Check("link", ok_rate and ok_jitter and ok_delay, measured, expected, "", note)


def _ramp(b: BringUp, channel: int, limit: float, unit: str = "N m"):
    """A slow ramp of the command (a torque, N m, for a ``type: torque`` actuator) on one channel:
    (the command at which an encoder moved, or None)."""
    rate, top = RAMP_RATE_FRACTION * limit, RAMP_MAX_FRACTION * limit
    b.announce(f"step 2, ramp: the {'right' if channel == RIGHT else 'left'} wheel's command rises slowly "
               f"({rate:.3g} {unit}/s, at most {top:.3g} {unit}) until it turns")
    start = b.counts()
    torque = 0.0
    while torque < top:
        torque = min(top, torque + rate * b.Ts)
        u = np.zeros(2)
        u[channel] = torque
        b.period(u)
        if np.max(np.abs(b.counts() - start)) >= MOVE_COUNTS:
            b.settle()
            return torque
    b.settle()
    return None


def _drive(b: BringUp, channel: int, torque: float, counts_per_rev: int, observe, unit: str = "N m"):
    """Drive one channel forward (up to one revolution or DRIVE_TIME); (encoder counts moved, seen motion)."""
    name = "right" if channel == RIGHT else "left"
    b.announce(f"step 3, drive: the {name} wheel forward at {torque:.3g} {unit} for up to {DRIVE_TIME:g} s "
               "(one revolution)")
    start, t0, tilt0 = b.counts(), b.robot_time, b.tilt()
    u = np.zeros(2)
    u[channel] = torque
    for _ in range(round(DRIVE_TIME / b.Ts)):
        b.period(u)
        if abs(b.tilt() - tilt0) > BODY_MOVED:
            raise Aborted(f"the body tilted by {b.tilt() - tilt0:.3f} rad while a wheel turned: the robot is not on "
                          "a stand")
        if np.max(np.abs(b.counts() - start)) >= counts_per_rev:
            break
    b.settle()
    moved = b.counts() - start
    seen = observe(f"the {name} wheel's command", t0, b.robot_time)
    return moved, seen


def _retried(b: BringUp, step, *args):
    """A ramp or drive step, repeated once after the robot's watchdog tripped (a stall of this
    computer): the robot has zeroed its torque and disarmed; it is armed again, at rest."""
    try:
        return step(b, *args)
    except WatchdogTripped as err:
        b.say(f"check-robot: {err}; the robot zeroed its torque and disarmed: re-arming and repeating the step")
        b.driver.disarm()  # zero torque and DISARM (which clears the robot's WATCHDOG flag)
        b.run(SETTLE_TIME)
        b.driver.arm()
        b.run(0.1, np.zeros(2))
        return step(b, *args)


def _signed_unit(vector) -> np.ndarray:
    v = np.zeros(2)
    j = int(np.argmax(np.abs(vector)))
    v[j] = np.sign(vector[j])
    return v


SIGN_NOTES = {"encoder": "+1: it counts up when the {} wheel turns forward",
              "motor": "+1: a positive command turns the {} wheel forward"}


def _assignment_checks(kind, matrix) -> list:
    """Checks of a 2x2 signed permutation that should be the identity: its swap and each wheel's
    sign (``kind`` "encoder": wheel -> field, a column per wheel; "motor": command -> wheel, a row)."""
    swapped = abs(matrix[0, 0]) < 0.5
    checks = [Check(f"{kind}_assignment", not swapped, "swapped" if swapped else "straight", "straight", "",
                    f"which {kind} is which wheel's")]
    for j, wheel in enumerate(WHEELS):
        sign = int(np.sum(matrix[:, j]) if kind == "encoder" else np.sum(matrix[j, :]))
        checks.append(Check(f"{kind}_sign_{wheel}", sign > 0, sign, 1, "", SIGN_NOTES[kind].format(wheel)))
    return checks


def check_robot(driver: HardwareDriver, params, wiring: Wiring, counts_per_rev: int, observe, say=print,
                actuator=None, delay_limit=None) -> Report:
    """The whole sequence (see the module docstring) on an open ``driver`` whose wiring is
    ``wiring`` (the robot file's); ``observe(prompt, t0, t1) -> WheelMotion`` sees the
    wheels. ``actuator`` (the robot file's ActuatorConfig; None: a torque source): the
    command's unit; the steps scale with the driver's ``command_limit``, and the deadband
    check is made for a ``type: torque`` robot (N m) and a DC motor (V; :func:`_deadband_check`).
    Zero torque and DISARM at the end, whatever happens. ``delay_limit``: (s, why) the loop delay
    the link check accepts (the CLI: what the default controller's design tolerates, ``latency.delay_tolerance``)."""
    b = BringUp(driver, say, integrating=actuator is not None and actuator.command_unit == ACCELERATION_UNIT)
    if actuator is not None:  # the session's handshake: a v2 robot announcing another actuator is not armed
        driver.actuator_type = actuator.type
    limit = driver.command_limit
    unit = "N m" if actuator is None else actuator.command_unit
    checks, aborted = [], None
    expected_rate = SENSOR_FRAMES_PER_PERIOD / params.sample_time
    try:
        checks += _rest(b, params, wiring, expected_rate, delay_limit)
        if not all(c.passed for c in checks if c.name in ("stand_lean", "imu_z_up")):
            raise Aborted("the robot is not on its stand as step 1 asks (see stand_lean, imu_z_up)")
        if driver.actuator_problem():  # (protocol v2 INFO) before ARM: nothing moves in the wrong unit
            raise Aborted(driver.actuator_problem())
        b.announce("arming: the wheels may turn from now on; Ctrl-C stops (zero torque, DISARM)")
        driver.arm()
        b.run(0.1, np.zeros(2))
        starts = [_retried(b, _ramp, k, limit, unit) for k in (RIGHT, LEFT)]
        if any(s is None for s in starts):
            raise Aborted(f"no encoder moved on the {' and '.join(WHEELS[k] for k, s in enumerate(starts) if s is None)} "
                          f"channel up to {RAMP_MAX_FRACTION * limit:.3g} {unit}: is the motor driver powered?")
        deadband = _deadband_check(starts, limit, wiring, actuator, MOVE_COUNTS * 2 * math.pi / counts_per_rev)
        if deadband is not None:
            checks.append(deadband)
        motions = [_retried(b, _drive, k, starts[k] + DRIVE_FRACTION * limit, counts_per_rev, observe, unit)
                   for k in (RIGHT, LEFT)]
    except Aborted as err:
        aborted = str(err)
    except OSError as err:  # ConnectionError, and serial.SerialException (a lost link, lockstep on one side only)
        aborted = f"robot link: {err}"
    finally:
        driver.close()
    if aborted:
        say(f"check-robot: stopped: {aborted}; zero torque sent, robot disarmed")
        return Report(checks, merge_patches(checks), faults_of(checks), aborted)
    checks += _wheel_checks(motions, wiring, counts_per_rev)
    return Report(checks, merge_patches(checks), faults_of(checks))


def _deadband_check(starts, limit: float, wiring: Wiring, actuator=None, move_angle: float = 0.0):
    """The deadband from the ramps' start commands ``starts`` [right, left] (the command's unit), or None
    for a stepper (its command is an acceleration: no start threshold to read). A torque robot: the
    start torque (N m, beyond the file's deadband, which the driver already adds) within
    DEADBAND_LIMIT_FRACTION of the torque limit. A DC motor: the same in volts, of V_max, beyond the
    file's deadband in volts (d R_m / (n K_t): the wheel at rest, no back-EMF). Its wheel is seen to move
    late: past the start the back-EMF damping D (``back_emf_damping``) holds the speed at k t / D under
    the torque ramp k = rate n K_t / R_m, so ``move_angle`` (rad, MOVE_COUNTS) takes t = sqrt(2 D angle / k)
    more of the ramp, taken off. The patch gives the deadband in N m at the wheel, n K_t V / R_m."""
    if actuator is not None and actuator.type == STEPPER:
        return None
    if actuator is None or actuator.is_ideal_torque:
        measured = min(starts)
        ok = measured <= DEADBAND_LIMIT_FRACTION * limit
        new = round(wiring.deadband + measured, 3)
        return Check("deadband", ok, [round(s, 4) for s in starts], f"<= {DEADBAND_LIMIT_FRACTION * limit:.3g}",
                     "N m", "the torque at which each channel's wheel starts to turn",
                     None if ok else "deadband", {} if ok else {"actuator": {"deadband": new}})
    per_volt = actuator.gear_ratio * actuator.K_t / actuator.R_m  # N m/V at rest
    rate = RAMP_RATE_FRACTION * limit  # V/s
    lag = rate * math.sqrt(2 * actuator.back_emf_damping() * move_angle / (rate * per_volt))  # V
    starts = [max(0.0, s - lag) for s in starts]
    stated = actuator.deadband / per_volt  # V, the file's deadband
    measured = min(starts)
    ok = measured - stated <= DEADBAND_LIMIT_FRACTION * limit
    new = round(measured * per_volt, 4)
    return Check("deadband", ok, [round(s, 4) for s in starts],
                 f"<= {stated + DEADBAND_LIMIT_FRACTION * limit:.3g}", "V",
                 f"the voltage at which each channel's wheel starts to turn, seen {lag:.3g} V later "
                 f"(deadband {new:g} N m at the wheel)", None if ok else "deadband",
                 {} if ok else {"actuator": {"deadband": new}})


def _wheel_checks(motions, wiring: Wiring, counts_per_rev: int) -> list:
    seen = [m for _, m in motions]
    if any(m.wheel is None for m in seen) or seen[0].wheel == seen[1].wheel:
        return [Check("wheels_seen", False, [m.wheel for m in seen], ["one wheel each"], "",
                      "each channel must turn one wheel, a different one: check the motor wiring by hand")]
    # A: host channel k -> physical wheel j (the motors as wired, through the present fix)
    A = np.zeros((2, 2))
    for k, m in enumerate(seen):
        A[WHEELS.index(m.wheel), k] = 1.0 if m.turns > 0 else -1.0
    # S: physical wheel j -> fixed encoder fields (columns: counts per turn of wheel j)
    S = np.zeros((2, 2))
    per_turn = []
    for (moved, m) in motions:
        j = WHEELS.index(m.wheel)
        column = moved / m.turns
        S[:, j] = _signed_unit(column)
        per_turn.append(float(np.max(np.abs(column))))
    checks = _assignment_checks("motor", A) + _assignment_checks("encoder", S)
    new_motor = A @ wiring.motor_matrix()  # the robot's motor wiring: wheel = M_true sent
    new_encoder = wiring.encoder_matrix() @ S  # raw = E_true wheel
    swap_m, inv_m = motor_keys(new_motor)
    swap_e, inv_e = encoder_keys(new_encoder)
    _name_wiring_faults(checks, wiring, swap_m, inv_m, swap_e, inv_e)
    cpr = float(np.mean(per_turn))
    ok = abs(cpr - counts_per_rev) <= COUNTS_TOLERANCE * counts_per_rev
    checks.append(Check("counts_per_rev", ok, round(cpr, 1), counts_per_rev, "counts/turn",
                        "encoder counts over the turns seen", None if ok else "counts-per-rev",
                        {} if ok else {"sensors": {"counts_per_rev": int(round(cpr))}}))
    return checks


def _name_wiring_faults(checks, wiring, swap_m, inv_m, swap_e, inv_e):
    """Each failed assignment or sign check gets its fault name and its patch keys."""
    by_name = {c.name: c for c in checks}
    changed = lambda keys: {k: v for k, v in keys.items() if v != getattr(wiring, k)}  # noqa: E731
    swap_m, swap_e = bool(swap_m), bool(swap_e)
    motor_patch = {"actuator": changed({"swap_motors": swap_m, "invert_motor": inv_m})}
    encoder_patch = {"sensors": changed({"swap_encoders": swap_e, "invert_encoder": inv_e})}
    for kind, patch in (("motor", motor_patch), ("encoder", encoder_patch)):
        c = by_name[f"{kind}_assignment"]
        if not c.passed:
            c.fault, c.patch = f"swap-{kind}s", patch
        for wheel in WHEELS:
            c = by_name[f"{kind}_sign_{wheel}"]
            if not c.passed:
                c.fault, c.patch = f"invert-{kind} {wheel}", patch


def faults_of(checks) -> list:
    """The wiring faults found, in the emulator's flag words (``swap-wheels`` when both swaps)."""
    faults = [c.fault for c in checks if not c.passed and c.fault]
    if "swap-motors" in faults and "swap-encoders" in faults:
        faults = ["swap-wheels" if f == "swap-motors" else f for f in faults if f != "swap-encoders"]
    return faults


def merge_patches(checks) -> dict:
    patch = {}
    for c in checks:
        for section, keys in c.patch.items():
            patch.setdefault(section, {}).update({k: list(v) if isinstance(v, tuple) else v for k, v in keys.items()})
    return patch


def apply_patch(data: dict, patch: dict) -> dict:
    """A robot file's mapping with the patch's sections merged in (keys replaced)."""
    out = dict(data)
    for section, keys in patch.items():
        merged = dict(out.get(section) or {})
        merged.update(keys)
        out[section] = merged
    return out
