"""How ``design --auto`` tunes the weight-based controllers (LQR, LQI, MPC).

It scales the weights of the position and heading (x, alpha), and LQI's
integral weights Q_i, by c, and those of their rates (v, alpha_dot) by
sqrt(c), so the drive and turn modes keep their damping, with the balance
weights and R fixed; LQR and LQI also try the heading's weights at 1, 0.3 and
0.1 times the position's. Its tiers (:func:`tiers`) are R at 1, 4, 16 and 64 times
the given one: a larger R asks less torque of the balance, which slows its fast
modes and raises the delay margin (the BalanceBug's default LQR: 0 samples at R x1,
1 at R x4); ``design --auto`` searches each, the fastest passing design of any wins
(a larger R also leaves the position weights room before the torque limit).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from twabr_drake.model.plant import ALPHA, ALPHA_DOT, V, X

SCALES = tuple(np.geomspace(1e-4, 10.0, 26))  # candidates of c, a factor 1.58 apart
POSITION_STATES = [X, ALPHA]
RATE_STATES = [V, ALPHA_DOT]
HEADING_RATIOS = (1.0, 0.3, 0.1)  # heading-to-position weight ratios tried for lqr and lqi
R_FACTORS = (1.0, 4.0, 16.0, 64.0)  # the tiers: R times these (acceptable torque 1, 1/2, 1/4, 1/8 of R's)
# LQI's fallback tiers' integral weights (only when no candidate of the R tiers passes): the
# 18 kg robot's 1 m step settles in 3.3 s with it and in none of 10 s without (tests/test_robust_design.py)
INTEGRAL_FACTOR = 10.0


def scaled(options, scale: float):
    s = options.settings
    Q = np.array(s.Q, dtype=float)
    # position and heading weights by c, their rates' by sqrt(c): the drive and turn modes keep
    # their damping (as for a double integrator); the balance weights (theta, theta_dot) stay
    Q[POSITION_STATES, POSITION_STATES] *= scale
    Q[RATE_STATES, RATE_STATES] *= np.sqrt(scale)
    changes = {"Q": Q}
    if hasattr(s, "Q_i"):
        changes["Q_i"] = scale * np.asarray(s.Q_i, dtype=float)
    return dataclasses.replace(options, settings=dataclasses.replace(s, **changes))


def heading_weighted(options, ratio: float):
    """The heading's weights (alpha, alpha_dot by sqrt, and its Q_i) times ``ratio``
    against the position's: a turn then asks less torque of an LQR for its speed."""
    s = options.settings
    Q = np.array(s.Q, dtype=float)
    Q[ALPHA, ALPHA] *= ratio
    Q[ALPHA_DOT, ALPHA_DOT] *= np.sqrt(ratio)
    changes = {"Q": Q}
    if hasattr(s, "Q_i"):
        Q_i = np.array(s.Q_i, dtype=float)
        Q_i[1, 1] *= ratio
        changes["Q_i"] = Q_i
    return dataclasses.replace(options, settings=dataclasses.replace(s, **changes))


def candidates(params, options, fixed=()):
    return [heading_weighted(options, r) for r in HEADING_RATIOS], SCALES


def family(options) -> tuple:
    Q = np.asarray(options.settings.Q, dtype=float)
    return (round(float(Q[ALPHA, ALPHA] / Q[X, X]), 9),)


def integral_tiers(options, fixed=()):
    """LQI's fallback tiers: the R tiers with Q_i times ``INTEGRAL_FACTOR`` (none if the user
    fixed Q_i): a faster integrator for a robot whose default one is too slow for the step
    (the integral carries the whole step with ``feedforward: none``)."""
    if "Q_i" in fixed:
        return []
    s = options.settings
    faster = dataclasses.replace(options, settings=dataclasses.replace(
        s, Q_i=INTEGRAL_FACTOR * np.asarray(s.Q_i, dtype=float)))
    return [(f"{label}, Q_i x{INTEGRAL_FACTOR:g}" if label else f"Q_i x{INTEGRAL_FACTOR:g}", o)
            for label, o in tiers(faster, fixed)]


def tiers(options, fixed=()):
    """(label, options) with R times each of ``R_FACTORS``; R alone if the user fixed it."""
    if "R" in fixed:
        return [("", options)]
    s = options.settings
    return [(f"R x{k:g}", dataclasses.replace(options, settings=dataclasses.replace(
        s, R=k * np.asarray(s.R, dtype=float)))) for k in R_FACTORS]
