"""The reference check of a stepper robot: the torque its steppers must give (inverse dynamics)
against their pull-out curve, along the nominal response to the planned reference.

The linear design gives the nominal closed-loop response x(k), u(k) (u: the wheels'
accelerations relative to the body) to the step, or to the shaped ramp (the step response
summed over the ramp's increments: the loop is linear). At every sample the torque the
motor must give, :func:`~twabr_drake.model.actuators.inverse_dynamics.required_torque`
(the nonlinear plant's inverse dynamics at x(k)), must stay within
``PULLOUT_MARGIN`` of the pull-out torque at that wheel speed, and the speed within the
driver's largest step rate. Past either, the motor would lose steps: a step is refused
(with the numbers) or, when the reference may be shaped, the ramp is slowed until it fits.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twabr_drake.controllers.reference_shaping import InfeasibleStep, loop_matrices
from twabr_drake.errors import InputError
from twabr_drake.model.actuators.config import STEPPER
from twabr_drake.model.actuators.inverse_dynamics import required_torques
from twabr_drake.model.actuators.kinematics import relative_speed_jacobian
from twabr_drake.model.plant import NUM_STATES

# The torque a nominal response may ask of a stepper, as a fraction of its pull-out torque
# at that speed (the rest for the initial tilt, disturbances and the model's error).
PULLOUT_MARGIN = 0.8
# A shaped ramp that needs too much is slowed by this factor until it fits, at most this often.
SLOWDOWN = 1.5
MAX_SLOWDOWNS = 30
RESPONSE_SAMPLES_AFTER = 3.0  # s of response after the ramp's end (the slowest modes have decayed)


@dataclasses.dataclass(frozen=True)
class PulloutReport:
    """The worst sample of a nominal response: the largest ratio of needed to pull-out torque."""

    ok: bool
    ratio: float  # needed torque / (margin * pull-out torque), worst sample and wheel
    torque: float  # N m, needed there
    pullout: float  # N m, the pull-out torque at that speed
    speed: float  # rad/s, the wheel's speed relative to the body there
    time: float  # s
    wheel: str
    max_speed: float  # rad/s, largest |speed| of the response
    speed_limit: float  # rad/s, the driver's largest step rate

    @property
    def torque_ok(self) -> bool:
        return self.ratio <= 1

    @property
    def speed_ok(self) -> bool:
        return self.max_speed <= self.speed_limit

    def describe(self) -> str:
        """What the steppers would need: beyond their curve or step rate, or within them."""
        torque = (f"the {self.wheel} stepper would need {self.torque:.3g} N m at {abs(self.speed):.3g} rad/s "
                  f"(t = {self.time:.3g} s) {'>' if not self.torque_ok else '<='} {PULLOUT_MARGIN:g} of its "
                  f"pull-out torque there, {PULLOUT_MARGIN * self.pullout:.3g} N m of {self.pullout:.3g} N m")
        speed = (f"the wheels would turn at up to {self.max_speed:.3g} rad/s relative to the body "
                 f"{'>' if not self.speed_ok else '<='} the driver's largest step rate {self.speed_limit:.3g} rad/s")
        if self.ok:
            return f"{torque}; {speed}"
        return "; ".join(c for c, ok in ((torque, self.torque_ok), (speed, self.speed_ok)) if not ok)


def nominal_response(design, reference, ramp_samples: float = 0.0, n_samples: int | None = None):
    """(x (6, n), u (2, n)): the nominal loop's response to a step to ``reference`` (m, rad),
    or to a ramp reaching it after ``ramp_samples`` samples (the ReferenceShaper's r(k) =
    reference min(k / ramp_samples, 1))."""
    F, G, K_z = loop_matrices(design)
    N = np.atleast_2d(np.asarray(design.N, dtype=float))
    if n_samples is None:
        n_samples = int(math.ceil(ramp_samples + RESPONSE_SAMPLES_AFTER / design.Ts)) + 1
    r = np.asarray(reference, dtype=float)
    z = np.zeros(F.shape[0])
    xs, us = np.empty((NUM_STATES, n_samples)), np.empty((K_z.shape[0], n_samples))
    for k in range(n_samples):  # the step response
        us[:, k] = N @ r - K_z @ z
        xs[:, k] = z[:NUM_STATES]
        z = F @ z + G @ r
    if ramp_samples <= 1:
        return xs, us
    # the ramp: the step response, shifted to each sample j >= 1 and weighted by r(j) - r(j-1)
    j = np.arange(n_samples)
    weights = np.diff(np.minimum(j / ramp_samples, 1.0), prepend=0.0)
    x_ramp, u_ramp = np.zeros_like(xs), np.zeros_like(us)
    for shift in np.flatnonzero(weights):
        x_ramp[:, shift:] += weights[shift] * xs[:, :n_samples - shift]
        u_ramp[:, shift:] += weights[shift] * us[:, :n_samples - shift]
    return x_ramp, u_ramp


def pullout_report(design, params, actuator, reference, ramp_time: float = 0.0, rotor: str = "lab") -> PulloutReport:
    """Check the nominal response to ``reference`` (a step, or a ramp of ``ramp_time`` s)."""
    x, u = nominal_response(design, reference, ramp_time / design.Ts)
    torque = required_torques(x, u, params, rotor)
    speed = relative_speed_jacobian(params) @ x
    pullout = actuator.pullout(speed)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(pullout > 0, np.abs(torque) / (PULLOUT_MARGIN * pullout), np.inf)
    wheel, k = np.unravel_index(int(np.argmax(ratio)), ratio.shape)
    limit = actuator.max_step_rate * actuator.microstep_angle
    max_speed = float(np.max(np.abs(speed)))
    worst = float(ratio[wheel, k])
    return PulloutReport(worst <= 1 and max_speed <= limit, worst, float(abs(torque[wheel, k])),
                         float(pullout[wheel, k]), float(speed[wheel, k]), float(k * design.Ts),
                         ("right", "left")[wheel], max_speed, limit)


def check_pullout(plan, design, params, actuator, shape: bool, rotor: str = "lab"):
    """``plan`` (a ReferencePlan) if its nominal response keeps the steppers within their
    pull-out curve; else a slower ramp (``shape``), or :class:`InfeasibleStep` with the numbers."""
    if actuator is None or actuator.type != STEPPER or plan.mode not in ("step", "shaped"):
        return plan
    report = first = pullout_report(design, params, actuator, plan.target, plan.ramp_time, rotor)
    if report.ok:
        return plan
    if not shape:
        raise InfeasibleStep(f"{report.describe()}: it would lose steps", plan.target)
    ramp = max(plan.ramp_time, design.Ts)
    for _ in range(MAX_SLOWDOWNS):
        ramp *= SLOWDOWN
        report = pullout_report(design, params, actuator, plan.target, ramp, rotor)
        if report.ok:
            rates = tuple(abs(v) / ramp for v in plan.target)
            where = "" if plan.mode == "step" else f"on the ramp of {plan.ramp_time:.3g} s "
            return dataclasses.replace(plan, mode="shaped", rates=rates, ramp_time=ramp,
                                       reason=f"{where}{first.describe()}: it would lose steps")
    raise InputError(f"reference [{plan.target[0]:g} m, {plan.target[1]:g} rad]: even a ramp of {ramp:.3g} s "
                     f"needs more than the steppers give: {report.describe()}")
