"""Settings of a robot beyond its physics, one dataclass per section of a robot file.

Every field is documented with its unit, and validated on construction: a bad
value is a ``ValueError`` naming the field and its allowed range. These are the
only place the defaults are written.
"""

from __future__ import annotations

import dataclasses
import math


def _check_range(section, name, value, lo, hi, lo_open=False, integer=False):
    kind = "an integer" if integer else "a number"
    bounds = f"{'(' if lo_open else '['}{lo}, {hi}]"
    if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
        raise ValueError(f"{section}.{name} must be {kind} in {bounds}, got {value!r}")
    if not math.isfinite(value) or value < lo or (lo_open and value == lo) or value > hi:
        raise ValueError(f"{section}.{name} must be in {bounds}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class LinkSettings:
    """The host's side of the robot link: timing budgets and safety limits.

    sensor_timeout : s; no valid sensor frame for this long, or a newest frame
        this old (latency, a flood), is a fault. 0.1 s is the robot's own
        command watchdog.
    max_lag : s; the host loop falling this far behind real time is a fault
        (the computer could not keep up); shorter stalls are only reported.
    tilt_limit : rad; |theta| beyond it while armed is a fault.
    arm_tilt : rad; arming is refused beyond this tilt.
    counts_per_rev : encoder counts per wheel turn.
    max_wheel_speed : rad/s; an encoder step the wheels cannot make at this
        speed is a fault (a corrupted counter, not motion).
    crc_burst, crc_window : that many CRC errors within the last crc_window
        control samples is a fault.
    filter_tau : s; complementary filter time constant.
    read_lead, send_lag : s before / after each control sample the link is
        read / written.
    """

    sensor_timeout: float = 0.1
    max_lag: float = 0.1
    tilt_limit: float = 0.8
    arm_tilt: float = 0.2
    counts_per_rev: int = 3200
    max_wheel_speed: float = 100.0
    crc_burst: int = 6
    crc_window: int = 10
    filter_tau: float = 2.0
    read_lead: float = 0.002
    send_lag: float = 0.001

    def __post_init__(self):
        check = lambda name, lo, hi, **kw: _check_range("link", name, getattr(self, name), lo, hi, **kw)  # noqa: E731
        check("sensor_timeout", 0, 10, lo_open=True)
        check("max_lag", 0, 10, lo_open=True)
        check("tilt_limit", 0, math.pi / 2, lo_open=True)
        check("arm_tilt", 0, self.tilt_limit, lo_open=True)
        check("counts_per_rev", 1, 10**7, integer=True)
        check("max_wheel_speed", 0, 1e4, lo_open=True)
        check("crc_window", 1, 10**4, integer=True)
        check("crc_burst", 1, self.crc_window, integer=True)
        check("filter_tau", 0, 100, lo_open=True)
        check("read_lead", 0, 1)
        check("send_lag", 0, 1)
