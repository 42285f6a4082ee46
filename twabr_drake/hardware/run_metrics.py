"""The step-response figures of ``twabr simulate`` for a run on the robot, in constant memory.

:class:`StepMetrics` takes one control sample at a time and gives the keys of
:func:`twabr_drake.simulation.metrics.step_metrics` (``settling_time``,
``overshoot_x`` (a fraction of the x step) and ``overshoot_x_percent``, ``final_error``, ``max_abs_theta``, ``max_abs_torque``,
``saturated_fraction``, ``fell``, ``t_final``) with the same definitions, with
no history kept (a run may last a day). :class:`RunMetrics` is the Drake
system that feeds it on the robot: at each control sample it reads the state
the sensors give (the driver's: x, alpha from the encoders, theta from the
complementary filter, rates from encoder differences and the gyro; a run has
no other truth), the command and the torque applied. The first sample's state
is the step's initial state, as the simulation's initial state is its own.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from twabr_drake.model.plant import ALPHA, NUM_INPUTS, NUM_STATES, THETA, X
from twabr_drake.simulation.metrics import (ALPHA_BAND_FLOOR, FELL_ANGLE, SETTLING_BAND, THETA_SETTLED,
                                            X_BAND_FLOOR, overshoot_percent)

METRIC_KEYS = ("t_final", "settling_time", "overshoot_x", "overshoot_x_percent", "final_error", "max_abs_theta", "max_abs_torque",
               "saturated_fraction", "fell")


class StepMetrics:
    """Streaming :func:`~twabr_drake.simulation.metrics.step_metrics` against a fixed reference [x_r, alpha_r]."""

    def __init__(self, reference, torque_limit: float):
        self.reference = np.asarray(reference, dtype=float)
        self.limit = torque_limit * (1 - 1e-9)
        self.n = 0
        self.saturated = 0
        self.initial = None
        self.max_theta = 0.0
        self.max_torque = 0.0
        self.peak_x = -math.inf
        self.fell = False
        self.last_t = None
        self.last_state = None
        self.last_inside = False
        self.first_t = None
        self.settle_from = None  # time of the first sample after the last one outside the bands

    def add(self, t: float, state, torque, command) -> None:
        state = np.asarray(state, dtype=float)
        if self.initial is None:
            self.initial = state.copy()
            self.first_t = t
            self.x_band = max(SETTLING_BAND * abs(self.reference[0] - state[X]), X_BAND_FLOOR)
            self.a_band = max(SETTLING_BAND * abs(self.reference[1] - state[ALPHA]), ALPHA_BAND_FLOOR)
            self.step_x = self.reference[0] - state[X]
        self.n += 1
        self.saturated += bool(np.any(np.abs(command) >= self.limit))
        self.max_theta = max(self.max_theta, abs(float(state[THETA])))
        self.max_torque = max(self.max_torque, float(np.max(np.abs(torque))))
        self.fell = self.fell or abs(float(state[THETA])) > FELL_ANGLE
        if abs(self.step_x) >= 1e-12:
            self.peak_x = max(self.peak_x, float((state[X] - self.reference[0]) * np.sign(self.step_x)))
        inside = (abs(state[THETA]) < THETA_SETTLED and abs(state[X] - self.reference[0]) <= self.x_band
                  and abs(state[ALPHA] - self.reference[1]) <= self.a_band)
        if inside and (self.settle_from is None or not self.last_inside):
            self.settle_from = t
        self.last_inside = bool(inside)
        self.last_t, self.last_state = t, state

    def metrics(self, fell: bool = False) -> dict:
        if self.n == 0:
            return {k: None for k in METRIC_KEYS}
        fell = bool(fell or self.fell)
        s = self.last_state
        return {
            "t_final": float(self.last_t),
            "settling_time": None if fell or not self.last_inside else float(self.settle_from),
            "overshoot_x": None if abs(self.step_x) < 1e-12 else float(max(0.0, self.peak_x) / abs(self.step_x)),
            "overshoot_x_percent": None if abs(self.step_x) < 1e-12 else overshoot_percent(
                float(max(0.0, self.peak_x) / abs(self.step_x))),
            "final_error": [float(s[X] - self.reference[0]), float(s[ALPHA] - self.reference[1]), float(s[THETA])],
            "max_abs_theta": self.max_theta,
            "max_abs_torque": self.max_torque,
            "saturated_fraction": self.saturated / self.n,
            "fell": fell,
        }


class RunMetrics(LeafSystem):
    """Feeds :class:`StepMetrics` half a period after each control sample t_k (inputs
    ``state`` (6), ``command`` (2), ``torque`` (2): the sample's sensed state and the
    command and torque of t_k), timed at t_k."""

    def __init__(self, Ts: float, reference, torque_limit: float):
        super().__init__()
        self.accumulator = StepMetrics(reference, torque_limit)
        self._offset = Ts / 2
        self._state = self.DeclareVectorInputPort("state", NUM_STATES)
        self._command = self.DeclareVectorInputPort("command", NUM_INPUTS)
        self._torque = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self.DeclarePeriodicPublishEvent(Ts, self._offset, self.Add)

    def Add(self, context):
        self.accumulator.add(context.get_time() - self._offset, self._state.Eval(context),
                             self._torque.Eval(context), self._command.Eval(context))

    def metrics(self) -> dict:
        return self.accumulator.metrics()


def metrics_view(params, reference, command_limit: float | None = None):
    """A ``visualize`` callback (it asks for the loop's ports) adding a :class:`RunMetrics`;
    the system is ``view.system`` once the loop is built. ``command_limit``: the command's
    (an actuator's V_max or max_acceleration; default the torque limit)."""
    limit = params.torque_limit if command_limit is None else command_limit

    def view(builder, pose_port, state_port, ports=None):
        system = builder.AddNamedSystem("run_metrics", RunMetrics(params.sample_time, reference, limit))
        builder.Connect(ports.sensed, system.GetInputPort("state"))
        builder.Connect(ports.command, system.GetInputPort("command"))
        builder.Connect(ports.torque, system.GetInputPort("torque"))
        view.system = system

    view.wants_ports = True
    view.system = None
    return view


def metric_lines(m: dict, torque_limit: float, unit: str = "N m") -> list:
    """The lines ``twabr simulate`` prints for its metrics (``unit``: the command's, an actuator's V or rad/s^2)."""
    lines = []
    if m["fell"]:
        lines.append("fell over")
    elif m["settling_time"] is None:
        lines.append("did not settle within the run")
    else:
        lines.append(f"settling time: {m['settling_time']:.3f} s")
    error = np.array2string(np.array(m["final_error"]), precision=6)
    lines.append(f"final error [x - x_r, alpha - alpha_r, theta]: {error}")
    what = "torque" if unit == "N m" else "command"  # an actuator's command: V or rad/s^2
    lines.append(f"max |theta| {m['max_abs_theta']:.4f} rad, max |{what}| {m['max_abs_torque']:.4f} {unit} "
                 f"(limit {torque_limit:g}), saturated {100 * m['saturated_fraction']:.1f} % of samples")
    return lines
