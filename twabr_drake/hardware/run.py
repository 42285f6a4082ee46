"""Run the verified closed-loop diagram on the robot, in real time."""

from __future__ import annotations

import csv
import dataclasses

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import EventStatus

from twabr_drake.hardware.driver import NO_FAULT, STATUS_NAMES, HardwareDriver
from twabr_drake.model.params import RobotParams
from twabr_drake.model.plant import MEASUREMENT_NAMES, STATE_NAMES
from twabr_drake.simulation.closed_loop import LoopOptions, build_closed_loop

RUN_CONTROLLERS = ("pole", "observer", "mpc")
# Samples the loop goes on after a fault, so the log shows the zero commands.
SAMPLES_AFTER_FAULT = 2
CALIBRATION_TIME = 0.5  # s, gyro bias with the robot held still before arming


@dataclasses.dataclass
class RunResult:
    t_end: float
    fault: int
    fault_time: float | None
    message: str
    interrupted: bool
    samples: int


def loop_options(controller: str, params: RobotParams, horizon: int = 20) -> LoopOptions:
    """pole: pole placement on the driver's state (rates from encoder differences
    and the gyro); observer: pole placement on the Luenberger estimate; mpc: MPC
    on the Luenberger estimate, with a solve time limit of half a period."""
    if controller not in RUN_CONTROLLERS:
        raise ValueError(f"controller must be one of {RUN_CONTROLLERS}, got {controller!r}")
    if controller == "mpc":
        return LoopOptions("mpc", use_observer=True,
                           mpc={"horizon": horizon, "time_limit": 0.5 * params.sample_time})
    return LoopOptions(controller)


def run_on_robot(url: str, params: RobotParams, controller: str = "observer", duration: float = 10.0,
                 reference=(0.0, 0.0), log_path=None, horizon: int = 20, tilt_limit: float = 0.8,
                 driver: HardwareDriver | None = None, visualize=None) -> RunResult:
    """Arm, run the diagram with the driver in place of the plant for ``duration``
    seconds of wall-clock time (or until a fault or Ctrl-C), disarm, log.
    ``visualize`` as in :func:`build_closed_loop` (a live view of the estimate)."""
    if not np.isfinite(duration) or duration <= 0:
        raise ValueError(f"duration must be > 0 s, got {duration!r}")
    options = loop_options(controller, params, horizon)
    driver = driver or HardwareDriver(url, params, tilt_limit=tilt_limit)
    try:
        loop = build_closed_loop(params, options, reference, plant=driver, visualize=visualize)
        simulator = Simulator(loop.diagram)
        simulator.set_target_realtime_rate(1.0)
        Ts = params.sample_time

        def stop_after_fault(context):
            if driver.fault != NO_FAULT and context.get_time() >= (driver.fault_time or 0) + SAMPLES_AFTER_FAULT * Ts:
                return EventStatus.ReachedTermination(driver, driver.fault_message())
            return EventStatus.DidNothing()

        simulator.set_monitor(stop_after_fault)
        driver.calibrate(CALIBRATION_TIME)
        simulator.Initialize()
        driver.arm()
        interrupted = False
        try:
            simulator.AdvanceTo(duration)
        except KeyboardInterrupt:
            interrupted = True
        t_end = simulator.get_context().get_time()
    finally:
        driver.close()  # zero torque and DISARM, whatever happened
    samples = _write_log(loop, simulator.get_context(), log_path) if log_path else 0
    message = "ok" if driver.fault == NO_FAULT else driver.fault_message()
    return RunResult(t_end, driver.fault, driver.fault_time, message, interrupted, samples)


def _write_log(loop, context, path) -> int:
    """One row per sample: time, measurement, estimate, command, driver status.

    Logged at each control sample t_k before the updates at t_k: the command
    is the one held over (t_(k-1), t_k], ``sent_T_*`` what the driver last sent.
    """
    columns, blocks = ["t"], []
    t = loop.logs["measurement"].FindLog(context).sample_times()
    n = len(t)
    # the state the controller acted on: the observer's estimate, or the driver's sensed state
    estimate = "estimate" if "estimate" in loop.logs else "state"
    for name, labels in (("measurement", MEASUREMENT_NAMES), (estimate, tuple(f"est_{s}" for s in STATE_NAMES)),
                         ("command", ("command_T_r", "command_T_l")), ("plant_status", STATUS_NAMES)):
        if name in loop.logs:
            data = loop.logs[name].FindLog(context).data()[:, :n]
            columns += list(labels)
            blocks.append(data)
    rows = np.vstack([t[None, :n], *blocks]).T
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows(rows.tolist())
    return n
