"""How much link delay a design tolerates, and the run's limits from it.

The loop's delay on the robot is the time from the sampling of the sensor frame
a command is computed from to the robot applying that command (sensor age plus
command latency). The design already assumes some of it: a prediction observer
(every observed controller here) computes u(k+1) from y(k), one sample Ts; a
state feedback u(k) from y(k), none. Beyond that, ``twabr analyze``'s delay
margin (``twabr_drake.analysis.margins.delay_margin_samples``) says how many
extra samples the loop tolerates. The run accepts

    limit = built-in delay + DELAY_MARGIN_FRACTION * delay margin,

keeping the other half of the margin for what the link cannot measure (the
robot's own sampling-to-send time, the quantization of the margin to whole
samples, jitter).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.analysis.linearize import output_matrix
from twabr_drake.analysis.margins import (MAX_DELAY_SAMPLES, delay_margin_samples, loop_at_plant_input,
                                          observer_feedback, state_feedback)

DELAY_MARGIN_FRACTION = 0.5  # of the design's delay margin the run's link may use


@dataclasses.dataclass(frozen=True)
class DelayTolerance:
    """built_in_s : delay the design assumes from measurement to command (s).
    margin_samples : the delay margin, extra samples (MAX_DELAY_SAMPLES: at least).
    Ts : s. limit_s : what the run accepts (see the module docstring)."""

    built_in_s: float
    margin_samples: int
    Ts: float
    fraction: float = DELAY_MARGIN_FRACTION

    @property
    def margin_s(self) -> float:
        return self.margin_samples * self.Ts

    @property
    def limit_s(self) -> float:
        return self.built_in_s + self.fraction * self.margin_s

    def describe(self, controller: str) -> str:
        at_least = "at least " if self.margin_samples >= MAX_DELAY_SAMPLES else ""
        return (f"the {controller} design tolerates {1e3 * self.limit_s:.1f} ms: {1e3 * self.built_in_s:.0f} ms "
                f"built in + {self.fraction:g} of its delay margin of {at_least}{self.margin_samples} samples "
                f"({1e3 * self.margin_s:.0f} ms, twabr analyze)")


def _controller(d, C):
    """The controller tuple of margins.loop_at_plant_input for a Design."""
    n = d.A_d.shape[0]
    if d.K_i is None:
        if d.L is None:
            return state_feedback(d.K, n)
        return observer_feedback(d.A_d, d.B_d, d.K, d.L, C)
    K_i = np.atleast_2d(np.asarray(d.K_i, dtype=float))
    C_t = np.asarray(d.model.C_track, dtype=float)
    m = C_t.shape[0]
    if d.L is None:  # xi(k+1) = xi - Ts C_t x, u = -(K_i xi + K x)
        return np.eye(m), -d.Ts * C_t, K_i, d.K, np.eye(n)
    # on the estimate: [x_hat; xi], x_hat(k+1) = (A - B K - L C) x_hat - B K_i xi + L y, xi(k+1) = xi - Ts C_t x_hat
    A, B, K, L = d.A_d, d.B_d, np.asarray(d.K, dtype=float), np.asarray(d.L, dtype=float)
    A_c = np.block([[A - B @ K - L @ C, -B @ K_i], [-d.Ts * C_t, np.eye(m)]])
    B_c = np.vstack([L, np.zeros((m, C.shape[0]))])
    C_c = np.hstack([K, K_i])
    return A_c, B_c, C_c, np.zeros((K.shape[0], C.shape[0])), C


def delay_tolerance(d, C=None) -> DelayTolerance:
    """The delay a Design tolerates on the plant input."""
    C = output_matrix() if C is None else np.asarray(C, dtype=float)
    controller = _controller(d, C)
    loop = loop_at_plant_input(d.A_d, d.B_d, controller, d.Ts)
    D_c = np.atleast_2d(controller[3])
    built_in = 0.0 if np.any(D_c != 0) else d.Ts  # a strictly proper controller: one sample from y to u
    return DelayTolerance(built_in, delay_margin_samples(loop), d.Ts)
