"""Pole placement's settings."""

from __future__ import annotations

import dataclasses

from twabr_drake.controllers.settings import poles, setting

# Default continuous closed-loop poles for the BalanceBug (1/s): the distance
# and tilt modes at -2.5, -3.5, -10, -14 (slow enough that a 1 m step stays near
# the 0.4 N m torque limit), the heading at -4, -5 (a pi/2 turn in about 1.5 s).
DEFAULT_POLES = (-2.5, -3.5, -4.0, -5.0, -10.0, -14.0)


@dataclasses.dataclass(frozen=True)
class PoleSettings:
    """poles : 6 continuous closed-loop poles, 1/s (complex ones in conjugate pairs)."""

    poles: tuple = setting(DEFAULT_POLES, help="continuous state-feedback poles (complex as -3+2j)", unit="1/s",
                           key="poles", flag="--poles",
                           default_help="the BalanceBug's " + ",".join(f"{p:g}" for p in DEFAULT_POLES)
                           + " times p/9.816 with p (1/s) the robot's unstable pitch eigenvalue",
                           metavar="P1,..,P6", parse=poles(6))
