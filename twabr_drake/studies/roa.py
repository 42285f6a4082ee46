"""Region of attraction in the initial tilt: the largest |theta0| each controller recovers from.

"Recovers" (zero reference, from rest or from an initial rate): the robot
never tilts past the fall angle (pi/2) and |theta| < 0.01 rad at t = 6 s, on
the nonlinear plant with the controller's saturation (and the study's noise
and delay). The bound of each sign is found by bisection on [0, pi/2) to
``tolerance`` rad, assuming that recovery is monotone in |theta0| (a tilt
beyond a failing one fails too); the reported bound recovers, the bound plus
the tolerance does not.
"""

from __future__ import annotations

RECOVERY_TIME = 6.0  # s
RECOVERED_THETA = 0.01  # rad
DEFAULT_TOLERANCE = 1e-3  # rad
# The largest tilt tried: just inside the fall angle.
MAX_TILT = 1.5  # rad, < FELL_ANGLE


def largest_recovered(recovers, sign: float, tolerance: float = DEFAULT_TOLERANCE) -> float:
    """Largest t in [0, MAX_TILT] (to ``tolerance``) with ``recovers(sign * t)``, by bisection.

    Returns ``sign * t`` (0.0 if even a tilt of ``tolerance`` is not recovered).
    """
    if not tolerance > 0:
        raise ValueError(f"tolerance must be > 0 rad, got {tolerance!r}")
    if recovers(sign * MAX_TILT):
        return sign * MAX_TILT
    good, bad = 0.0, MAX_TILT
    while bad - good > tolerance:
        mid = (good + bad) / 2
        if recovers(sign * mid):
            good = mid
        else:
            bad = mid
    return sign * good if good > 0 else 0.0


def tilt_range(recovers, tolerance: float = DEFAULT_TOLERANCE) -> tuple[float, float]:
    """(theta0_min, theta0_max), rad: the recovered tilt range of each sign."""
    lo = largest_recovered(recovers, -1.0, tolerance)
    return (lo if lo != 0 else 0.0), largest_recovered(recovers, 1.0, tolerance)

