"""``twabr run --onboard``: the host side of onboard mode (protocol v2, ``docs/protocol.md``).

The robot runs the generated controller (``twabr codegen``) from its own sensors; the host
plans the reference as ``twabr run`` does (the feasible step, or its rate-limited shaping),
sends ARM with mode 1, a REFERENCE every control period, DISARM at the end, and watches the
robot through its SENSOR and TELEMETRY frames.

A DC-motor or stepper robot (``actuator``: the options' ``actuator``) runs a chain whose command is
its actuator's (V, rad/s^2; ``twabr codegen --params``); a robot announcing another actuator (v2
INFO) is refused before the REFERENCE and the ARM.

:class:`OnboardDriver` is a :class:`~twabr_drake.hardware.driver.HardwareDriver` (its decoder,
checked robot clock, ack_seq round trips, latency limits and safety rules) whose command is a
REFERENCE instead of a TORQUE (input port ``reference`` [x_r, alpha_r], m and rad; the base's
``torque`` input is not used) and which also reads TELEMETRY (output ports ``estimate``: the
robot's x_hat [6]; ``applied_torque``: the command the robot applied [2], in its actuator's unit (N m,
V, rad/s^2); ``telemetry``:
``TELEMETRY_NAMES``). On top of host mode's rules, while armed, each a fault (zero torque: the
robot disarms at the DISARM that follows):

- the robot not ARMED and ONBOARD (acknowledging this ARM) within the ARM timeout, or ARMED
  without ONBOARD (a robot in host mode: it would hold zero torque and let the robot fall);
- no valid TELEMETRY (decoded, newer than the last, its stamp within ``sensor_timeout`` of
  the newest SENSOR frame's, finite) for ``sensor_timeout``;
- the TELEMETRY's FELL or WATCHDOG flag, or its estimate's |theta| beyond ``tilt_limit``.

A stall of the link or of this computer is not a fault here (issue 31): the design's latency
limits bound a loop through the computer, which onboard mode does not have, and a robot whose
host falls silent holds its position itself (HOLD, docs/protocol.md). So the timing rules of
host mode (no sensor frame or TELEMETRY for ``sensor_timeout``, a stale frame, the loop's delay
beyond the design's limit, the loop behind real time) are reported as stalls, each once, with
its start and length ("the link stalled 0.53 s at t = 12.1 s; the robot held its position"),
and the run goes on; the stall list is ``stalls`` in the report.

:func:`run_onboard` runs it in a small diagram (reference source, the host's reference shaper,
the driver, the ``--log`` writer, the step figures) in real time or in lockstep.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np
import serial
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from twabr_drake.controllers.reference_shaping import ReferenceShaper
from twabr_drake.errors import InputError
from twabr_drake.hardware import protocol
from twabr_drake.hardware.clock import OffsetFit
from twabr_drake.hardware.driver import (DISARM_TRIES, FAULT_ARM, FAULT_BAD_COMMAND, FAULT_CLOCK, FAULT_IMPLAUSIBLE, FAULT_LATENCY,
                                         FAULT_LINK_LOST, FAULT_LOG, FAULT_OVERRUN, FAULT_ROBOT_FLAG,
                                         FAULT_SENSOR_TIMEOUT, FAULT_STALE, FAULT_TILT, LOCKSTEP_WAIT, NO_FAULT,
                                         READ_CHUNK, STATUS_NAMES, ArmRefused, HardwareDriver, LatencyLimits)
from twabr_drake.hardware.run import (CALIBRATION_TIME, end_message, SAMPLES_AFTER_FAULT, RunLog, RunResult, Stopped, _StopSignals,
                                      check_link_delay, run_limits)
from twabr_drake.hardware.run_metrics import RunMetrics
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import INPUT_NAMES, MEASUREMENT_NAMES, NUM_INPUTS, NUM_STATES, STATE_NAMES, THETA
from twabr_drake.model.settings import LinkSettings
from twabr_drake.simulation.closed_loop import design

NUM_REFERENCES = 2
# TELEMETRY's fields besides the estimate and the torque (robot_t: its t_us, unwrapped, s; ref_*: the
# reference the robot uses; robot_flags), the reference this host sent last and its count of valid TELEMETRY
TELEMETRY_NAMES = ("robot_t", "ref_x_r", "ref_alpha_r", "step_cycles", "robot_flags", "sent_x_r", "sent_alpha_r",
                   "telemetry_frames")
ROBOT_T, REF_X, REF_ALPHA, STEP_CYCLES, ROBOT_FLAGS, SENT_X, SENT_ALPHA, TELEMETRY_FRAMES = range(len(TELEMETRY_NAMES))
DISARM_CONFIRM_WAIT = 0.25  # s of wall time for a SENSOR frame acknowledging the final DISARM
DISARM_CONFIRM_PERIODS = 20  # lockstep: periods for the same (within LOCKSTEP_WAIT s of wall time)
# Host mode's timing faults: in onboard mode a stall, reported, not a stop (the robot holds itself).
STALL_FAULTS = frozenset({FAULT_SENSOR_TIMEOUT, FAULT_STALE, FAULT_LATENCY, FAULT_OVERRUN})


@dataclasses.dataclass
class Stall:
    """A stretch of the run during which host mode's timing rules failed (s, run time)."""

    start: float
    end: float | None = None
    cause: str = ""
    held: bool = False  # the robot reported HOLD during it
    last_cause: str = ""  # the rule that failed last (the one that held the stall open longest)

    def text(self) -> str:
        length = "" if self.end is None else f" {self.end - self.start:.2f} s"
        what = "; the robot held its position (HOLD)" if self.held else "; the robot's controller ran on"
        return f"the link stalled{length} at t = {self.start:.2f} s ({self.cause}){what}"


class OnboardDriver(HardwareDriver):
    """The robot link in onboard mode (see the module docstring); parameters as
    :class:`HardwareDriver`'s. ``version`` is 2: onboard mode does not exist in version 1."""

    ARM_MODE = protocol.MODE_ONBOARD
    COMMAND = protocol.REFERENCE

    def __init__(self, url: str, params: RobotParams, link: LinkSettings = LinkSettings(), lockstep: bool = False,
                 clock=time.monotonic, baudrate: int = 115200, limits: LatencyLimits | None = None, actuator=None):
        super().__init__(url, params, link, lockstep, clock, baudrate, limits, protocol.V2,
                         command_limit=None if actuator is None else actuator.command_limit(params), actuator=actuator)
        self.decoder = protocol.FrameDecoder(accept=(protocol.SENSOR, protocol.TELEMETRY, protocol.SYNC,
                                                     protocol.INFO))
        self.reference_sent = np.full(NUM_REFERENCES, np.nan)
        self.telemetry_frames = 0  # valid TELEMETRY frames
        self.telemetry_rejected = 0  # decoded, but stale, not newer than the last, or stamped off the robot's clock
        self.max_step_cycles = None
        self.robot_disarmed = None  # the robot's flags after the final DISARM: True, False, or None (not seen)
        self._tel_stamp = None  # t_us of the newest valid TELEMETRY
        self._tel_arrival = None  # host time it arrived
        self._tel_bad = None  # why the newest TELEMETRY's numbers cannot be used, or None
        self._tel_flags = 0  # flags of the newest valid TELEMETRY
        self._tel_time = None  # s, its t_us unwrapped
        self._tel = (np.zeros(NUM_STATES), np.zeros(NUM_INPUTS), np.zeros(len(TELEMETRY_NAMES)))
        self.stalls: list[Stall] = []
        self._stall_seen = False  # a timing rule failed in this check
        self._last_check = None  # host time of the previous safety check
        self._reference_port = self.DeclareVectorInputPort("reference", NUM_REFERENCES)
        self._estimate = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_STATES)))
        self._applied = self.DeclareDiscreteState(BasicVector(np.zeros(NUM_INPUTS)))
        self._telemetry = self.DeclareDiscreteState(BasicVector(np.zeros(len(TELEMETRY_NAMES))))
        self.DeclareStateOutputPort("estimate", self._estimate)
        self.DeclareStateOutputPort("applied_torque", self._applied)
        self.DeclareStateOutputPort("telemetry", self._telemetry)

    # ------------------------------------------------------------ frames
    def _accept_sensor(self, frame):
        """SENSOR frames as in host mode; a TELEMETRY frame is taken here, in the order it came."""
        if frame.type != protocol.TELEMETRY:
            return super()._accept_sensor(frame)
        self._accept_telemetry(frame, self.clock())
        return False, None

    def _accept_telemetry(self, frame, now):
        t_us, x_hat, T_r, T_l, x_r, alpha_r, cycles, flags, _ = frame.payload
        stamp = self.robot_clock.stamp
        if stamp is None or (self._tel_stamp is not None and not 0 < (t_us - self._tel_stamp) % 2**32 < 2**31):
            self.telemetry_rejected += 1  # before any SENSOR frame, or not newer than the last
            return
        behind = (stamp - t_us) % 2**32
        behind = (behind - 2**32 if behind >= 2**31 else behind) * 1e-6  # s older than the newest SENSOR frame
        if not -self.Ts <= behind <= self.link.sensor_timeout:
            self.telemetry_rejected += 1
            return
        values = np.array([*x_hat, T_r, T_l, x_r, alpha_r], dtype=float)
        self._tel_bad = None if np.all(np.isfinite(values)) else \
            f"non-finite values in the robot's TELEMETRY (estimate {list(x_hat)}, torque {[T_r, T_l]})"
        # the robot's clock, unwrapped: TELEMETRY stamps are checked above against the SENSOR frames'
        self._tel_time = t_us * 1e-6 if self._tel_time is None else \
            self._tel_time + ((t_us - self._tel_stamp) % 2**32) * 1e-6
        self._tel_stamp, self._tel_arrival = t_us, now
        self.telemetry_frames += 1
        if flags & protocol.FLAG_HOLD and self.stalls and self.stalls[-1].end is None:
            self.stalls[-1].held = True
        self.max_step_cycles = cycles if self.max_step_cycles is None else max(self.max_step_cycles, cycles)
        extra = np.zeros(len(TELEMETRY_NAMES))
        extra[ROBOT_T] = self._tel_time
        extra[REF_X], extra[REF_ALPHA], extra[STEP_CYCLES], extra[ROBOT_FLAGS] = x_r, alpha_r, cycles, flags
        self._tel = (values[:NUM_STATES], values[NUM_STATES:NUM_STATES + NUM_INPUTS], extra)
        self._tel_flags = flags

    # ------------------------------------------------------------ arming and safety
    def arm(self, reference=None):
        """Send the setpoint the robot arms with (REFERENCE), then ARM in onboard mode, after host
        mode's checks (fresh frames, upright, not armed before); :class:`ArmRefused` otherwise."""
        if self.peer_version != protocol.V2:
            raise ArmRefused("the robot does not speak protocol v2 (only v2 has onboard mode): "
                             f"{'it answered in v1' if self.peer_version == protocol.V1 else 'no v2 frame from it'}")
        if self.actuator_problem():  # before the REFERENCE, too: nothing of this run reaches another actuator
            raise ArmRefused(self.actuator_problem())
        if reference is not None:
            reference = np.asarray(reference, dtype=float)
            if reference.shape != (NUM_REFERENCES,) or not np.all(np.isfinite(reference)):
                raise InputError(f"reference must be two finite numbers [x_r, alpha_r], got {reference!r}")
            if self._write(protocol.REFERENCE, tuple(reference)):
                # not a loop delay to judge: the newest frame it could refer to is the calibration's last
                seq, msg_type, sent, _ = self._pending[-1]
                self._pending[-1] = (seq, msg_type, sent, None)
                if self.lockstep:  # it advanced the robot a period: take that period's frames, as a read would
                    try:
                        for frame in self._receive():
                            self._accept_sensor(frame)
                    except (serial.SerialException, OSError) as err:
                        raise ConnectionError(f"robot link {self.url} failed before ARM: {err}") from None
            self.reference_sent = reference
        self._tel_stamp = self._tel_arrival = self._tel_bad = self._tel_time = None
        super().arm()

    def _set_fault(self, code, time, text):
        """Host mode's timing faults, while the robot runs armed: a stall (see the module docstring)."""
        stalled = code in STALL_FAULTS or (code == FAULT_CLOCK and self._stall_open())
        if stalled and self.armed and self._robot_armed_seen and self.fault == NO_FAULT:
            self._note_stall(time, text.split(":")[0])
            return
        super()._set_fault(code, time, text)

    def _restart_clock_fit(self):
        """A stall's gap and its backlog of frames are no clock drift: the fit starts afresh (as after ARM)."""
        self.offset_fit, self._clock_fault = OffsetFit(), None

    def _stall_open(self) -> bool:
        return bool(self.stalls) and self.stalls[-1].end is None

    def _note_stall(self, time, cause: str):
        self._stall_seen = True
        if not self._stall_open():
            self.stalls.append(Stall(time if time is not None else 0.0, cause=cause))
            self._restart_clock_fit()
        self.stalls[-1].last_cause = cause
        if self.flags_hold():
            self.stalls[-1].held = True

    def flags_hold(self) -> bool:
        return bool((self._flags | self._tel_flags) & protocol.FLAG_HOLD)

    def _check_safety(self, t, now, lag, theta, implausible):
        self._stall_seen = False
        gap = 0.0 if self._last_check is None else now - self._last_check
        self._last_check = now
        if self.armed and self._robot_armed_seen and self.fault == NO_FAULT and \
                (lag > self.link.max_lag or gap > self.link.sensor_timeout):
            self._note_stall(t, f"this computer ran {max(lag, gap):.2f} s late")
        self._check_rules(t, now, lag, theta, implausible)
        if not self._stall_seen and self._stall_open():
            self.stalls[-1].end = t  # every rule holds again: the stall is over
            self._restart_clock_fit()
            print(f"twabr run: {self.stalls[-1].text()}", file=sys.stderr, flush=True)

    def _check_rules(self, t, now, lag, theta, implausible):
        flags, limits = self._flags, self.limits
        if self._robot_armed_seen and flags & protocol.FLAG_ARMED and not flags & protocol.FLAG_ONBOARD:
            self._set_fault(FAULT_ARM, t, "the robot armed in host mode, not onboard (no ONBOARD flag after ARM "
                            "with mode 1): it would hold zero torque")
        elif not self._robot_armed_seen and now - self._arm_time > limits.arm_ack_timeout:
            self._set_fault(FAULT_ARM, t, f"the robot did not enter onboard mode (no ARMED and ONBOARD flags "
                            f"acknowledging the ARM) within {limits.arm_ack_timeout:.3f} s (limit from "
                            f"{limits.source}): a robot built without a generated controller ignores ARM with mode 1")
        super()._check_safety(t, now, lag, theta, implausible)
        if self.fault != NO_FAULT or not self._robot_armed_seen:
            return
        since = now - (self._arm_time if self._tel_arrival is None else self._tel_arrival)
        estimate = self._tel[0]
        if since > self.link.sensor_timeout:
            self._set_fault(FAULT_SENSOR_TIMEOUT, t, f"no valid TELEMETRY frame for {since:.3f} s (limit "
                            f"{self.link.sensor_timeout} s): the robot's controller is not reporting")
        elif self._tel_bad:
            self._set_fault(FAULT_IMPLAUSIBLE, t, self._tel_bad)
        elif self._tel_flags & (protocol.FLAG_FELL | protocol.FLAG_WATCHDOG):
            names = [name for bit, name in protocol.FLAG_NAMES.items() if self._tel_flags & bit]
            self._set_fault(FAULT_ROBOT_FLAG, t, f"the robot reports {' and '.join(names)} (TELEMETRY)")
        elif not self._tel_flags & protocol.FLAG_ONBOARD or not self._tel_flags & protocol.FLAG_ARMED:
            self._set_fault(FAULT_ROBOT_FLAG, t, "the robot's TELEMETRY reports it is not armed in onboard mode")
        elif abs(estimate[THETA]) > self.link.tilt_limit:
            self._set_fault(FAULT_TILT, t, f"tilt {estimate[THETA]:.3f} rad (the robot's estimate) beyond the "
                            f"limit of {self.link.tilt_limit} rad")

    def ReadSensors(self, context, state):
        super().ReadSensors(context, state)
        estimate, applied, extra = self._tel
        extra = extra.copy()
        extra[SENT_X], extra[SENT_ALPHA] = self.reference_sent
        extra[TELEMETRY_FRAMES] = self.telemetry_frames
        discrete = state.get_mutable_discrete_state()
        discrete.set_value(self._estimate, estimate)
        discrete.set_value(self._applied, applied)
        discrete.set_value(self._telemetry, extra)

    # ------------------------------------------------------------ commands
    def SendCommand(self, context):
        """Armed: this period's REFERENCE. After a fault: DISARM (then a HEARTBEAT, which also
        advances a lockstep robot, so the log shows it stopped). Else a HEARTBEAT."""
        t = context.get_time()
        r = np.asarray(self._reference_port.Eval(context), dtype=float)
        if self.armed and not np.all(np.isfinite(r)):
            self._set_fault(FAULT_BAD_COMMAND, t, f"non-finite reference {r.tolist()}")
        if self.armed:
            if self._write(protocol.REFERENCE, tuple(r), t):
                self.reference_sent = r
        elif self.leaves_robot_holding:
            pass  # silent: the robot holds on its own (HOLD_ON_FAULTS)
        elif self.port.is_open and self.fault != FAULT_LINK_LOST:
            if self.fault != NO_FAULT:
                self._write(protocol.DISARM, (), t)
            self._write(protocol.HEARTBEAT, (), t)

    def confirm_disarm(self, tries: int = DISARM_TRIES) -> bool | None:
        """DISARM, retried while the robot's flags still say ARMED (``tries`` in all, as host mode's):
        True, False (still ARMED after every try: the run makes it a fault), None (no frame said)."""
        answer = None
        for _ in range(tries):
            self.disarm_tries += 1
            answer = self._confirm_disarm_once()
            if answer is not False:
                return answer
        return answer

    def _confirm_disarm_once(self) -> bool | None:
        """Send DISARM and read until a SENSOR frame acknowledges it (``DISARM_CONFIRM_WAIT`` s;
        lockstep: up to ``DISARM_CONFIRM_PERIODS`` periods, each asked for by a HEARTBEAT once the
        previous one's SYNC came): True if its flags say disarmed, False if not, None if no such
        frame came (the link is gone, say). Sets ``robot_disarmed``. It reads on its own, not
        through the run's SYNC accounting, which a stop signal may have cut short mid-read."""
        self.armed = False
        if not self.port.is_open or self.fault == FAULT_LINK_LOST or self.leaves_robot_holding:
            return None
        seq = self._seq
        if not self._write(protocol.DISARM):
            return None
        end = time.monotonic() + (LOCKSTEP_WAIT if self.lockstep else DISARM_CONFIRM_WAIT)
        periods, synced = 0, True
        while time.monotonic() < end:
            if self.lockstep and synced and periods < DISARM_CONFIRM_PERIODS:
                if not self._write(protocol.HEARTBEAT):
                    return None
                periods, synced = periods + 1, False
            try:
                frames = self._read_frames(0.01)
            except (serial.SerialException, OSError):
                return None
            for frame in frames:
                ack = frame.ack_seq
                if frame.type == protocol.SYNC:
                    synced = True
                elif frame.type == protocol.SENSOR and ack is not None and (ack - seq) % 65536 < 32768:
                    self.robot_disarmed = not frame.sensor[-1] & (protocol.FLAG_ARMED | protocol.FLAG_ONBOARD)
                    return self.robot_disarmed
        return None

    def _read_frames(self, wait: float) -> list:
        """The frames of what arrives within ``wait`` s (all that is buffered, once a byte came)."""
        self.port.timeout = wait
        try:
            data = self.port.read(1)
        finally:
            self.port.timeout = 0
        if not data:
            return []
        return self.decoder.feed(data + self.port.read(READ_CHUNK))

    def onboard_report(self) -> dict:
        estimate, applied, extra = self._tel
        return {"mode": "onboard", "telemetry_frames": self.telemetry_frames,
                "telemetry_rejected": self.telemetry_rejected, "max_step_cycles": self.max_step_cycles,
                "robot_disarmed": self.robot_disarmed,
                "final_estimate": estimate.tolist() if self.telemetry_frames else None,
                "final_robot_reference": [extra[REF_X], extra[REF_ALPHA]] if self.telemetry_frames else None,
                "stalls": [{"t": s.start, "duration": None if s.end is None else s.end - s.start, "cause": s.cause,
                            "last_cause": s.last_cause, "held": s.held} for s in self.stalls]}


@dataclasses.dataclass
class OnboardResult(RunResult):
    """A run in onboard mode: host mode's report, and the step figures of ``twabr run``
    (``figures``: ``run_metrics.METRIC_KEYS``) from the robot's own estimate and torque."""

    figures: dict = dataclasses.field(default_factory=dict)

    def report(self) -> dict:
        return {**super().report(), **self.figures}


def _log_columns() -> dict:
    return {"measurement": MEASUREMENT_NAMES, "estimate": tuple(f"est_{s}" for s in STATE_NAMES),
            "applied_torque": tuple(f"torque_{n}" for n in INPUT_NAMES), "telemetry": TELEMETRY_NAMES,
            "status": STATUS_NAMES}


def run_onboard(url: str, params: RobotParams, options, duration: float = 10.0, reference=(0.0, 0.0),
                reference_rates=None, log_path=None, link: LinkSettings = LinkSettings(), lockstep: bool = False,
                restore_signals: bool = True, max_sensor_age: float | None = None,
                max_command_latency: float | None = None, limits: LatencyLimits | None = None) -> OnboardResult:
    """Calibrate (the host's arming checks; the robot calibrates itself), arm the robot in
    onboard mode, send the reference (``reference`` m, rad, through a ``ReferenceShaper`` with
    ``reference_rates`` if given: the plan of ``twabr run``) every period for ``duration`` s
    (lockstep: robot periods), or until a fault or a stop signal; DISARM, confirmed by the
    robot's flags (``timing["robot_disarmed"]``). ``options``: the loop the robot's generated
    controller was made from (its design gives the latency limits, :func:`run.run_limits`).
    Raises ConnectionError (``ArmRefused`` among them) if the robot could not be armed.
    The result's ``timing`` holds host mode's timing keys and :meth:`OnboardDriver.onboard_report`'s."""
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(f"duration must be > 0 s, got {duration!r}")
    reference = np.asarray(reference, dtype=float)
    if reference.shape != (NUM_REFERENCES,) or not np.all(np.isfinite(reference)):
        raise InputError(f"reference must be two finite numbers [x_r, alpha_r], got {reference!r}")
    Ts = params.sample_time
    driver = OnboardDriver(url, params, link=link, lockstep=lockstep, limits=limits, actuator=options.actuator)
    run_log = None
    try:
        if limits is None:
            driver.set_limits(run_limits(design(params, options), options.controller, link, max_sensor_age,
                                         max_command_latency))
        builder = DiagramBuilder()
        builder.AddNamedSystem("driver", driver)
        port = builder.AddNamedSystem("reference", ConstantVectorSource(reference)).get_output_port()
        if reference_rates is not None:
            shaper = builder.AddNamedSystem("reference_shaper", ReferenceShaper(reference_rates, Ts))
            builder.Connect(port, shaper.GetInputPort("target"))
            port = shaper.GetOutputPort("reference")
        builder.Connect(port, driver.GetInputPort("reference"))
        metrics = builder.AddNamedSystem("run_metrics", RunMetrics(Ts, reference, options.command_limit(params)))
        builder.Connect(driver.GetOutputPort("estimate"), metrics.GetInputPort("state"))
        for name in ("command", "torque"):  # the robot's command (N m, V, rad/s^2), after its limit
            builder.Connect(driver.GetOutputPort("applied_torque"), metrics.GetInputPort(name))
        if log_path:
            columns = _log_columns()
            run_log = builder.AddNamedSystem("run_log", RunLog(log_path, Ts, columns, on_error=lambda text, t:
                                                               driver.set_fault(FAULT_LOG, text, t)))
            for name in columns:
                builder.Connect(driver.GetOutputPort(name), run_log.GetInputPort(name))
        diagram = builder.Build()
        simulator = Simulator(diagram)
        if not lockstep:
            simulator.set_target_realtime_rate(1.0)

        def stop_after_fault(context):
            if driver.fault != NO_FAULT and context.get_time() >= (driver.fault_time or 0) + SAMPLES_AFTER_FAULT * Ts:
                return EventStatus.ReachedTermination(driver, driver.fault_message())
            return EventStatus.DidNothing()

        simulator.set_monitor(stop_after_fault)
        armed = False
        with _StopSignals(restore_signals) as signals:
            try:
                driver.calibrate(CALIBRATION_TIME)
                check_link_delay(driver)
                simulator.Initialize()
                start = driver.GetInputPort("reference").Eval(driver.GetMyContextFromRoot(simulator.get_context()))
                driver.arm(start)
                armed = True
                simulator.AdvanceTo(duration)
            except Stopped:
                pass
            finally:
                signals.shutting_down = True
                if armed and driver.leaves_robot_holding:
                    driver.confirm_hold()
                elif armed:
                    driver.confirm_disarm()
                driver.close()  # zero torque and DISARM, whatever happened; no signal can interrupt it
        stopped = signals.received[0] if signals.received else None
        t_end = simulator.get_context().get_time()
    finally:
        if run_log is not None:
            run_log.close()
        driver.close()
    message = end_message(driver, armed, t_end)
    samples = run_log.rows if run_log is not None else driver.timing.ticks
    figures = metrics.accumulator.metrics()
    return OnboardResult(t_end, driver.fault, driver.fault_time, message, stopped is not None, samples, stopped,
                         driver.fault_wall_time, {**driver.timing_report(), **driver.onboard_report()},
                         figures=figures)


def onboard_summary(result: RunResult) -> str:
    """One line on what the robot reported, for people."""
    t = result.timing
    cycles = t.get("max_step_cycles")
    disarmed = {True: "its flags say disarmed", False: "its flags still say ARMED",
                None: "no frame acknowledged the DISARM"}[t.get("robot_disarmed")]
    return (f"onboard: {t['telemetry_frames']} TELEMETRY frames ({t['telemetry_rejected']} rejected), "
            f"max step {'n/a' if cycles is None else cycles} cycles; after DISARM {disarmed}")
