"""Deadband compensation: the dead zone's inverse, one block after any controller.

The actuator's dead zone (:func:`twabr_drake.model.actuators.nonideal.dead_zone`) takes
``d`` off every command beyond it and gives nothing below it; its inverse adds ``d`` back
on the command's side, ``c(u) = u + d sign(u)``, so that ``dead_zone(c(u)) = u`` for every
``|u| >= eps``. The sign's jump at zero is smoothed by a ramp, ``c(u) = u + d u / eps``
for ``|u| < eps``, so that a command chattering about zero (sensor noise, an estimate's
ripple) does not throw the full ``+-d`` at the motor. ``eps`` defaults to
:data:`RAMP_FRACTION` of ``d``: inside the ramp the compensated command stays below the
deadband until ``|u| = eps^2 / (d + eps)``, so the loop's gain near zero is ``1 + d / eps``
rather than infinite (the standard smoothed inverse, Tao and Kokotovic 1996, ch. 3).

It sits after the torque limit (the estimator is fed the command before it: what the
controller means the wheels to get), in the command's unit (:func:`command_deadband`: N m,
or V for a DC motor), and is the same for every controller: the loop
option ``deadband_compensation`` (N m, the robot's deadband; 0: off), key
``control: deadband_compensation``, flag ``--deadband-compensation`` on every loop command.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.systems.framework import LeafSystem

from twabr_drake.errors import InputError
from twabr_drake.model.plant import NUM_INPUTS

RAMP_FRACTION = 0.1  # eps / d: the ramp's half-width as a fraction of the deadband
MAX_COMPENSATION = 100.0  # N m


def compensate(u, deadband: float, ramp: float):
    """``u + d sign(u)`` for ``|u| >= eps``, ``u + d u / eps`` inside (N m; floats or arrays)."""
    u = np.asarray(u, dtype=float)
    return u + deadband * np.minimum(np.maximum(u / ramp, -1.0), 1.0)  # np.clip costs 3x as much per sample


def check_below_limit(deadband: float, torque_limit: float) -> None:
    """A compensation of ``deadband`` N m must be below the robot's ``torque_limit`` (N m): at or
    beyond it, u + d sign(u) leaves the limit at every command beyond the ramp (InputError)."""
    if deadband >= torque_limit:
        raise InputError(f"deadband_compensation must be below torque_limit = {torque_limit:g} N m, "
                         f"got {deadband:g}")


def command_deadband(deadband: float, actuator=None) -> float:
    """The deadband ``d`` (N m at the wheel) in the controller's command unit: N m for the ideal
    torque source; V for a DC motor, ``d R_m / (n K_t)`` (the torque per volt at rest; with
    back-EMF the inverse is exact while the torque has the voltage's sign); a stepper's command
    is an acceleration its driver's servo turns into torque, so a torque deadband has no inverse
    there (InputError)."""
    kind = getattr(actuator, "type", "torque")
    if kind == "torque":
        return deadband
    if kind == "dc_motor":
        return deadband * actuator.R_m / (actuator.gear_ratio * actuator.K_t)
    raise InputError(f"deadband_compensation = {deadband:g} N m: a {kind} robot's command is not a torque (its "
                     "driver's servo makes the torque), so there is no deadband to add back; leave it 0")


class DeadbandCompensation(LeafSystem):
    """Input ``torque`` (N m, 2) -> output ``torque`` = :func:`compensate` (N m, 2), direct feedthrough.

    Parameters
    ----------
    deadband : float
        d, N m, > 0: the deadband to undo (the robot's ``actuator: deadband``).
    ramp : float, optional
        eps, N m, > 0; default :data:`RAMP_FRACTION` * d.
    """

    def __init__(self, deadband: float, ramp: float | None = None):
        super().__init__()
        if isinstance(deadband, bool) or not (math.isfinite(deadband) and 0 < deadband <= MAX_COMPENSATION):
            raise InputError(f"deadband_compensation must be in (0, {MAX_COMPENSATION:g}] N m, got {deadband!r}")
        ramp = RAMP_FRACTION * deadband if ramp is None else ramp
        if not (math.isfinite(ramp) and ramp > 0):
            raise InputError(f"deadband compensation ramp must be > 0 N m, got {ramp!r}")
        self.deadband, self.ramp = float(deadband), float(ramp)
        self._u = self.DeclareVectorInputPort("torque", NUM_INPUTS)
        self.DeclareVectorOutputPort("torque", NUM_INPUTS, self._calc)

    def _calc(self, context, output):
        output.SetFromVector(compensate(self._u.Eval(context), self.deadband, self.ramp))
