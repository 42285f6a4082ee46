"""Run the verified closed-loop diagram on the robot, in real time (or in lockstep).

``run_on_robot`` builds the closed loop with a ``HardwareDriver`` in the plant's
place, calibrates the gyro, arms, runs, and disarms whatever happens: at the
end, on a fault, on an exception, and on SIGINT, SIGTERM, SIGHUP or SIGQUIT
(a second signal during the shutdown is ignored, so it cannot skip the DISARM).
The ``--log`` CSV streams to disk, one row per control sample, as it runs.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import csv
import ctypes
import gc
import dataclasses
import os
import signal

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem

from twabr_drake.hardware.driver import FAULT_DISARM, FAULT_LOG, LATENCY_HOLD, NO_FAULT, STATUS_NAMES, ArmRefused, HardwareDriver, LatencyLimits
from twabr_drake.hardware.latency import delay_tolerance
from twabr_drake.simulation.run_log import FINGERPRINT_COLUMN, fingerprint_value
from twabr_drake.hardware.wiring_faults import Wiring
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import INPUT_NAMES, MEASUREMENT_NAMES, STATE_NAMES
from twabr_drake.model.settings import LinkSettings
from twabr_drake.controllers.registry import DEFAULT_CONTROLLER, controller_names, get_controller
from twabr_drake.simulation.closed_loop import LoopOptions, build_closed_loop

# Samples the loop goes on after a fault, so the log shows the zero commands.
SAMPLES_AFTER_FAULT = 2
CALIBRATION_TIME = 0.5  # s, gyro bias with the robot held still before arming
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT)


class Stopped(BaseException):
    """A stop signal arrived (BaseException, like KeyboardInterrupt: nothing may swallow it)."""

    def __init__(self, signum):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@dataclasses.dataclass
class RunResult:
    t_end: float
    fault: int
    fault_time: float | None
    message: str
    interrupted: bool
    samples: int
    signal: int | None = None  # the stop signal, if one ended the run
    fault_wall_time: float | None = None  # host clock (time.monotonic) when the fault was raised
    timing: dict = dataclasses.field(default_factory=dict)
    steps_lost_time: float | None = None  # robot time, s, the robot first reported STEPS_LOST (a stepper)

    @property
    def exit_code(self) -> int:
        """0 done, 3 fault, 128 + signal number when a signal stopped it."""
        if self.signal is not None:
            return 128 + self.signal
        return 3 if self.fault != NO_FAULT else 0

    def report(self) -> dict:
        """The JSON report of ``twabr run --json``."""
        return {"t_end": self.t_end, "fault": self.fault, "fault_time": self.fault_time, "message": self.message,
                "fault_wall_time": self.fault_wall_time, "interrupted": self.interrupted,
                "signal": None if self.signal is None else signal.Signals(self.signal).name,
                "exit_code": self.exit_code, "samples": self.samples,
                "steps_lost": self.steps_lost_time is not None, "steps_lost_time": self.steps_lost_time,
                **self.timing}


def run_options(controller: str, params: RobotParams, options: LoopOptions | None = None, horizon: int | None = None,
                lockstep: bool = False) -> LoopOptions:
    """The loop on the robot: a controller acts on the driver's state (rates from
    encoder differences and the gyro) or on the Luenberger estimate, as its registry
    entry says (``observed_on_robot``), with the options its entry wants on the robot
    (``on_robot``: MPC solves within half a period, no limit in lockstep, where no wall
    clock may change the result). ``options``: the design choices (default: the
    controller's defaults); ``horizon``: the MPC's, if given."""
    if controller not in controller_names(hardware=True):
        raise InputError(f"controller must be one of {controller_names(hardware=True)}, got {controller!r}")
    spec = get_controller(controller)
    options = options or LoopOptions(controller)
    options = dataclasses.replace(options, controller=controller, use_observer=spec.observed_on_robot)
    if horizon is not None and hasattr(options.settings, "horizon"):
        options = dataclasses.replace(options, settings=dataclasses.replace(options.settings, horizon=horizon))
    return spec.on_robot(options, params, lockstep)


class RunLog(LeafSystem):
    """Streams one CSV row per control sample to ``path``, flushed as it goes.

    Inputs are named after the closed loop's outputs; the row is taken half a
    period after each sample t_k, so it holds the measurement read just before
    t_k, the estimate and command of t_k, and the driver's status of that read.
    The file is opened here, so a bad path is an error before the robot is armed.
    A write that fails later (a full disk) stops the log and calls
    ``on_error(message)`` (the run makes it a fault: zero torque, DISARM).
    """

    def __init__(self, path, Ts: float, columns: dict, on_error=None, fingerprint: str | None = None):
        super().__init__()
        # the robot's fingerprint, a last column robot_fingerprint (run_log.fingerprint_value): twabr identify checks it
        self._fingerprint = None if fingerprint is None else [fingerprint_value(fingerprint)]
        self.path = str(path)
        self.on_error = on_error
        self.error = None
        try:
            self._file = open(path, "w", newline="", buffering=1)  # line-buffered: every row reaches the disk
        except OSError as err:
            raise InputError(f"--log: cannot write {str(path)!r}: {err.strerror}") from None
        self._writer = csv.writer(self._file)
        self._writer.writerow(["t", *(label for labels in columns.values() for label in labels),
                               *([FINGERPRINT_COLUMN] if fingerprint is not None else [])])
        self._ports = [self.DeclareVectorInputPort(name, len(labels)) for name, labels in columns.items()]
        self.rows = 0
        self.DeclarePeriodicPublishEvent(Ts, Ts / 2, self.WriteRow)

    def WriteRow(self, context):
        if self.error is not None:
            return
        values = [context.get_time()]
        for port in self._ports:
            values += port.Eval(context).tolist()
        if self._fingerprint is not None:
            values += self._fingerprint
        try:
            self._writer.writerow(values)
        except OSError as err:
            self.error = f"--log: cannot write {self.path!r} ({err.strerror or err}) after {self.rows} rows"
            if self.on_error is not None:
                self.on_error(self.error, context.get_time())
            return
        self.rows += 1

    def close(self):
        try:
            self._file.close()
        except OSError as err:  # the last buffered bytes could not be written either
            if self.error is None:
                self.error = f"--log: cannot write {self.path!r} ({err.strerror or err}) after {self.rows} rows"


class _StopSignals:
    """While active, the first stop signal raises :class:`Stopped`, unless the
    shutdown has begun (``shutting_down``); every signal is recorded, none is
    acted on twice."""

    def __init__(self, restore: bool = True):
        self.received = []
        self.shutting_down = False
        self.restore = restore
        self._previous = {}

    def _handler(self, signum, frame):
        first = not self.received
        self.received.append(signum)
        if first and not self.shutting_down:
            raise Stopped(signum)

    def __enter__(self):
        try:
            self._previous = {s: signal.signal(s, self._handler) for s in STOP_SIGNALS}
        except ValueError:  # not the main thread: signals stay as they are
            self._previous = {}
        return self

    def __exit__(self, *exc):
        self.shutting_down = True
        for s, old in self._previous.items():
            # SIG_IGN, unlike a Python handler, outlives the interpreter's own shutdown
            signal.signal(s, old if self.restore else signal.SIG_IGN)
        return False


def request_realtime(priority: int = 50) -> str:
    """Ask for SCHED_FIFO and locked memory; one line saying what was granted."""
    parts = []
    try:
        priority = min(priority, os.sched_get_priority_max(os.SCHED_FIFO))
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        parts.append(f"SCHED_FIFO priority {priority} granted")
    except (AttributeError, OSError) as err:
        parts.append(f"SCHED_FIFO refused ({getattr(err, 'strerror', None) or err}; it needs root, CAP_SYS_NICE "
                     f"(sudo setcap cap_sys_nice+ep on the python binary) or a start under `chrt -f {priority}`): "
                     "normal priority, so a busy computer may starve the loop")
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        MCL_CURRENT, MCL_FUTURE = 1, 2
        if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
            parts.append("memory locked")
        else:
            parts.append(f"memory not locked ({os.strerror(ctypes.get_errno())})")
    except (OSError, AttributeError) as err:
        parts.append(f"memory not locked ({err})")
    # the imports' objects (Drake, NumPy, SciPy: most of the heap) out of the cyclic collector's reach,
    # so a full collection in the loop does not walk them (a pause of its own, 100 ms at 350 MB)
    gc.collect()
    gc.freeze()
    parts.append(f"{gc.get_freeze_count()} objects frozen for the garbage collector")
    return "real-time: " + "; ".join(parts)


def _log_columns(loop) -> dict:
    """{RunLog input: (the closed loop's output port, column names)}. The first columns are the
    ones the run log always had; then the columns it shares with ``simulate --log``
    (``simulation.run_log.SHARED_COLUMNS``): the driver's sensed state as ``meas_*`` (x, alpha from
    the encoders, theta from the complementary filter, v and alpha_dot from encoder differences,
    theta_dot the gyro's) and the torque after the limit as ``torque_*`` (``sent_T_*`` is what was
    sent, read at the next sample: with ``--excite`` the dither included)."""
    columns = {"measurement": ("measurement", MEASUREMENT_NAMES)}
    # the state the controller acted on: the observer's estimate, or the driver's sensed state
    acted_on = "estimate" if loop.observer is not None else "state"
    columns["acted_on"] = (acted_on, tuple(f"est_{s}" for s in STATE_NAMES))
    columns["command"] = ("command", tuple(f"command_{n}" for n in INPUT_NAMES))
    columns["plant_status"] = ("plant_status", STATUS_NAMES)
    columns["sensed"] = ("state", tuple(f"meas_{s}" for s in STATE_NAMES))
    columns["torque"] = ("torque", tuple(f"torque_{n}" for n in INPUT_NAMES))
    return columns


def run_limits(design, controller: str, link: LinkSettings, max_sensor_age: float | None = None,
               max_command_latency: float | None = None) -> LatencyLimits:
    """The run's latency limits: what the design tolerates (``latency.delay_tolerance``)
    for the sensor age and the loop's delay, unless given explicitly (s; the CLI's
    ``--sensor-timeout`` and ``--max-lag``); the ARM must be acknowledged within
    ``link.sensor_timeout`` (the robot's own watchdog time). Either limit must be
    exceeded for ``LATENCY_HOLD`` s (at least twice ``link.max_lag``): a stall the
    loop may have (see docs/timing.md) and its catch-up are ridden through, a
    sustained latency is not; beyond ``link.sensor_timeout`` it is a fault at once."""
    tolerance = delay_tolerance(design)
    source = tolerance.describe(controller)
    if max_sensor_age is not None or max_command_latency is not None:
        source = "explicit limits" if max_sensor_age is not None and max_command_latency is not None \
            else f"explicit limit and {source}"
    return LatencyLimits(max_sensor_age if max_sensor_age is not None else tolerance.limit_s,
                         max_command_latency if max_command_latency is not None else tolerance.limit_s,
                         link.sensor_timeout, source, max(LATENCY_HOLD, 2 * link.max_lag),
                         link.sensor_timeout)


def check_link_delay(driver: HardwareDriver) -> None:
    """Before ARM: refuse a link whose delay, measured by the robot's acknowledgements
    of the calibration's HEARTBEATs (protocol v2), already uses up what the run accepts."""
    limits = driver.limits
    if driver.peer_version == 2 and driver.ack_problem():  # acks of seqs never sent: no delay measured by them
        raise ArmRefused(driver.ack_problem())
    if limits.max_command_latency is None or driver.peer_version != 2:
        return  # a v1 robot: judged from the ARM round trip once armed
    measured = driver.link_delay()
    if measured is None:
        raise ArmRefused("the robot speaks protocol v2 but acknowledged none of the HEARTBEATs before ARM: "
                         "its latency cannot be measured")
    if measured > limits.max_command_latency:
        raise ArmRefused(f"the link's measured delay, {1e3 * measured:.1f} ms from a sensor frame's sampling to the "
                         f"robot acting on the reply (median of {len(driver.loop_delays)} before ARM), uses up "
                         f"what the run accepts: {limits.source}")


def run_on_robot(url: str, params: RobotParams, controller: str = DEFAULT_CONTROLLER, duration: float = 10.0,
                 reference=(0.0, 0.0), log_path=None, horizon: int = 20, link: LinkSettings = LinkSettings(),
                 lockstep: bool = False, restore_signals: bool = True, reference_rates=None, visualize=None,
                 options: LoopOptions | None = None, max_sensor_age: float | None = None,
                 max_command_latency: float | None = None, limits: LatencyLimits | None = None,
                 excitation=None, wiring: Wiring = Wiring(), allow_v1: bool = False,
                 log_fingerprint: str | None = None) -> RunResult:
    """Arm, run the diagram with the driver in place of the plant for ``duration``
    seconds (wall clock; robot periods in ``lockstep``), or until a fault or a stop
    signal, disarm, and report. Raises ConnectionError (``ArmRefused`` among them)
    if the robot could not be armed; it is then left disarmed.

    ``restore_signals=False`` (the CLI) leaves stop signals ignored afterwards, so
    one arriving while the report is printed cannot kill the process either.
    ``reference_rates``: a rate-limited reference (see ``build_closed_loop``);
    ``visualize`` as in :func:`build_closed_loop` (a live view of the estimate);
    ``options``: the loop (default ``run_options(controller, params, None, horizon)``).
    Latency limits (:func:`run_limits`): ``max_sensor_age`` and ``max_command_latency``
    (s) override the design's, ``limits`` replaces them all. A link whose delay,
    measured before ARM, already uses up the limit is refused (``ArmRefused``).
    ``excitation``: an identification experiment (``hardware.excitation.Excitation``): the reference
    chirp about ``reference`` and the torque dither in front of the driver.
    ``wiring``: how the robot is wired (the robot file's ``sensors:`` and ``actuator:`` keys,
    ``Wiring.from_robot``), undone by the driver on every frame. ``allow_v1``: arm a robot that
    speaks protocol v1 only (its latency cannot be measured); else it is refused (``ArmRefused``).
    ``log_fingerprint``: the robot's (``RobotConfig.fingerprint()``), a last column of the log.
    At the end, DISARM is confirmed by the robot's flags and retried (``confirm_disarm``): a robot
    still ARMED after it is a fault (``FAULT_DISARM``), ``timing["robot_disarmed"]`` says which."""
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(f"duration must be > 0 s, got {duration!r}")
    options = options or run_options(controller, params, None, horizon, lockstep)
    driver = HardwareDriver(url, params, link=link, lockstep=lockstep, limits=limits, wiring=wiring,
                            command_limit=options.command_limit(params), allow_v1=allow_v1,
                            actuator=options.actuator)
    run_log = None
    try:
        plant, loop_reference = driver, reference
        if excitation is not None:
            from twabr_drake.hardware.excitation import excite_loop  # start-up: --excite only

            loop_reference, plant = excite_loop(excitation, params, reference, driver, options.rotor)
            reference_rates = None  # the chirp is followed as given
        loop = build_closed_loop(params, options, loop_reference, plant=plant, log=False,
                                 reference_rates=reference_rates, visualize=visualize)
        if limits is None:
            driver.set_limits(run_limits(loop.design, options.controller, link, max_sensor_age, max_command_latency))
        builder = DiagramBuilder()
        closed_loop = builder.AddNamedSystem("closed_loop", loop.diagram)
        if log_path:
            columns = _log_columns(loop)
            run_log = builder.AddNamedSystem("run_log", RunLog(log_path, params.sample_time,
                                                               {name: labels for name, (_, labels) in columns.items()},
                                                               on_error=lambda text, t: driver.set_fault(FAULT_LOG, text, t),
                                                               fingerprint=log_fingerprint))
            for name, (port, _) in columns.items():
                builder.Connect(closed_loop.GetOutputPort(port), run_log.GetInputPort(name))
        diagram = builder.Build()
        simulator = Simulator(diagram)
        if not lockstep:
            simulator.set_target_realtime_rate(1.0)
        Ts = params.sample_time

        def stop_after_fault(context):
            if driver.fault != NO_FAULT and context.get_time() >= (driver.fault_time or 0) + SAMPLES_AFTER_FAULT * Ts:
                return EventStatus.ReachedTermination(driver, driver.fault_message())
            return EventStatus.DidNothing()

        simulator.set_monitor(stop_after_fault)
        with _StopSignals(restore_signals) as signals:
            try:
                driver.calibrate(CALIBRATION_TIME)
                check_link_delay(driver)
                simulator.Initialize()
                driver.arm()
                simulator.AdvanceTo(duration)
            except Stopped:
                pass
            finally:
                signals.shutting_down = True
                if driver.arm_attempted and driver.leaves_robot_holding:
                    driver.confirm_hold()  # silent: the robot's watchdog hands it to its own controller
                elif driver.arm_attempted:
                    driver.confirm_disarm()  # zero torque and DISARM, retried until the robot's flags say so
                driver.close()  # zero torque and DISARM (unless left holding), whatever happened
        stopped = signals.received[0] if signals.received else None
        t_end = simulator.get_context().get_time()
    finally:
        if run_log is not None:
            run_log.close()
        driver.close()
    message = end_message(driver, driver.arm_attempted, t_end)
    samples = run_log.rows if run_log is not None else driver.timing.ticks
    return RunResult(t_end, driver.fault, driver.fault_time, message, stopped is not None, samples, stopped,
                     driver.fault_wall_time, driver.timing_report(), driver.steps_lost_time)


def end_message(driver, armed: bool, t_end: float) -> str:
    """The run's outcome, host and onboard mode alike: "ok" or the fault; a robot left holding
    (``holding_text``); a DISARM the robot's flags never confirmed, made a fault (``FAULT_DISARM``)."""
    message = "ok" if driver.fault == NO_FAULT else driver.fault_message()
    if armed and driver.leaves_robot_holding:
        message += "; " + holding_text(driver.robot_holding)
    if driver.robot_disarmed is False:  # an unconfirmed DISARM: a fault, whatever ended the run
        text = (f"the robot still reports ARMED after {driver.disarm_tries} DISARMs: it ignores DISARM; "
                "switch it off")
        if driver.fault == NO_FAULT:
            driver.set_fault(FAULT_DISARM, text, t_end)
            return text
        message = f"{message}; and {text}"
    return message


def holding_text(holding: bool | None) -> str:
    """What became of a robot that can hold, after a fault of the link or of this computer."""
    return {True: "no DISARM sent: the robot holds its position on its own controller (HOLD); DISARM it with a "
                  "new run, or by hand",
            False: "no DISARM sent, but the robot does not report HOLD: check it",
            None: "no DISARM sent: the robot has a controller built in and holds its position on its own "
                  "(no frame confirmed HOLD: the link is gone)"}[holding]


def steps_lost_text(result: RunResult) -> str:
    """One line when a stepper robot reported STEPS_LOST (flag bit 5)."""
    return (f"the robot reports STEPS_LOST from t = {result.steps_lost_time:.2f} s: a stepper's load passed its "
            "pull-out torque and it fell behind its steps (its step count and the wheel no longer agree); "
            "a gentler reference (--shape-reference) or a stronger supply")


def timing_summary(result: RunResult) -> str:
    """One line on the loop's timing, for people."""
    t = result.timing
    age = t.get("max_sensor_age_s")
    return (f"timing: {t['ticks']} ticks, period jitter p50 {1e3 * t['jitter_p50_s']:.1f} ms, "
            f"p99 {1e3 * t['jitter_p99_s']:.1f} ms, max {1e3 * t['jitter_max_s']:.1f} ms; "
            f"{t['late_ticks']} late (> Ts/2), {t['overruns']} overruns (> Ts), max lag {1e3 * t['max_lag_s']:.1f} ms; "
            f"max sensor age {'n/a' if age is None else f'{1e3 * age:.1f} ms'}; {t['frames']} frames "
            f"({t['frames_per_tick_mean']:.2f} per tick, max {t['frames_per_tick_max']}), "
            f"{t['dropped_frames']} dropped, {t['crc_errors']} CRC errors")

