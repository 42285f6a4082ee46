"""Step-response figures of a closed-loop run, from logged samples."""

from __future__ import annotations

import numpy as np

from twabr_drake.model.plant import ALPHA, THETA, X

THETA_SETTLED = 0.01  # rad
SETTLING_BAND = 0.02  # fraction of the step
# Band floors when a step is zero (pure balancing): 2 % of a 10 cm / 0.1 rad step.
X_BAND_FLOOR = 0.002  # m
ALPHA_BAND_FLOOR = 0.002  # rad
FELL_ANGLE = np.pi / 2


def settling_time(t, state, reference, initial):
    """First time from which |theta| < 0.01 rad and x, alpha stay within 2 % of
    their steps (at least 2 mm, 2 mrad) until the end; None if never."""
    x_band = max(SETTLING_BAND * abs(reference[0] - initial[X]), X_BAND_FLOOR)
    a_band = max(SETTLING_BAND * abs(reference[1] - initial[ALPHA]), ALPHA_BAND_FLOOR)
    inside = ((np.abs(state[THETA]) < THETA_SETTLED) & (np.abs(state[X] - reference[0]) <= x_band)
              & (np.abs(state[ALPHA] - reference[1]) <= a_band))
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0] if outside.size == 0 else t[outside[-1] + 1])


def upright_time(t, theta):
    """First time from which |theta| < 0.01 rad (``THETA_SETTLED``) until the end; None if
    not upright at the end. A recovery from a tilt is upright for the last seconds of its
    horizon (``twabr_drake.studies.roa.recovered``)."""
    inside = np.abs(theta) < THETA_SETTLED
    if not inside[-1]:
        return None
    outside = np.flatnonzero(~inside)
    return float(t[0] if outside.size == 0 else t[outside[-1] + 1])


def overshoot(signal, initial, target):
    """Peak beyond the target as a fraction of the step (0.05: 5 %, JSON ``overshoot_x``); None for a zero step."""
    step = target - initial
    if abs(step) < 1e-12:
        return None
    return float(max(0.0, np.max((signal - target) * np.sign(step)) / abs(step)))


def overshoot_percent(fraction):
    """``overshoot_x_percent``: the overshoot ``overshoot_x`` (a fraction of the step) in percent, as the
    figures print it; None for a zero step."""
    return None if fraction is None else 100.0 * fraction


def step_metrics(t, state, applied_torque, command, reference, initial, torque_limit, fell=False):
    """The closed-loop figures of ``twabr simulate --json``.

    t : (k,) s; state : (6, k); applied_torque, command : (2, k) N m;
    reference : [x_r, alpha_r]; initial : initial state (6,); fell : the run
    was stopped because the robot fell (between two logged samples).
    """
    fell = bool(fell or np.any(np.abs(state[THETA]) > FELL_ANGLE))
    limit = torque_limit * (1 - 1e-9)
    return {
        "t_final": float(t[-1]),
        "settling_time": None if fell else settling_time(t, state, reference, initial),
        "upright_time": None if fell else upright_time(t, state[THETA]),
        "overshoot_x": overshoot(state[X], initial[X], reference[0]),  # a fraction of the x step
        "overshoot_x_percent": overshoot_percent(overshoot(state[X], initial[X], reference[0])),
        "final_error": [float(state[X, -1] - reference[0]), float(state[ALPHA, -1] - reference[1]),
                        float(state[THETA, -1])],
        "max_abs_theta": float(np.max(np.abs(state[THETA]))),
        "max_abs_torque": float(np.max(np.abs(applied_torque))),
        "saturated_fraction": float(np.mean(np.any(np.abs(command) >= limit, axis=0))),
        "fell": fell,
    }
