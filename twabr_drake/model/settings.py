"""Settings of a robot beyond its physics, one dataclass per section of a robot file.

Every field is documented with its unit, and validated on construction: a bad
value is a ``ValueError`` naming the field and its allowed range. These are the
only place the defaults are written.
"""

from __future__ import annotations

from twabr_drake.errors import InputError, did_you_mean, short_repr

import dataclasses
import math


# Defaults that more than one section or system shares.
DEFAULT_COUNTS_PER_REV = 3200  # the BalanceBug's encoders: 200 steps at 1/16 microstepping
DEFAULT_TILT_LIMIT = 0.8  # rad: a fault on the robot, and the tilt a reference step is checked against
MAX_TILT_LIMIT = 1.5  # rad, the largest tilt limit: short of lying flat (pi/2)
SENSOR_FRAMES_PER_PERIOD = 2  # a robot's sensor rate by default: one lost frame does not starve a sample


def check_range(section, name, value, lo, hi, lo_open=False, integer=False, unit=""):
    kind = "an integer" if integer else "a number"
    bounds = f"{'(' if lo_open else '['}{lo}, {hi}]{' ' + unit if unit else ''}"
    if isinstance(value, bool) or not isinstance(value, int if integer else (int, float)):
        raise InputError(f"{section}.{name} must be {kind} in {bounds}, got {value!r}")
    if not math.isfinite(value) or value < lo or (lo_open and value == lo) or value > hi:
        raise InputError(f"{section}.{name} must be in {bounds}, got {value!r}")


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
    tilt_limit: float = DEFAULT_TILT_LIMIT
    arm_tilt: float = 0.2
    counts_per_rev: int = DEFAULT_COUNTS_PER_REV
    max_wheel_speed: float = 100.0
    crc_burst: int = 6
    crc_window: int = 10
    filter_tau: float = 2.0
    read_lead: float = 0.002
    send_lag: float = 0.001

    def __post_init__(self):
        check = lambda name, lo, hi, **kw: check_range("link", name, getattr(self, name), lo, hi, **kw)  # noqa: E731
        check("sensor_timeout", 0, 10, lo_open=True)
        check("max_lag", 0, 10, lo_open=True)
        check("tilt_limit", 0, MAX_TILT_LIMIT, lo_open=True)
        check("arm_tilt", 0, self.tilt_limit, lo_open=True)
        check("counts_per_rev", 1, 10**7, integer=True)
        check("max_wheel_speed", 0, 1e4, lo_open=True)
        check("crc_window", 1, 10**4, integer=True)
        check("crc_burst", 1, self.crc_window, integer=True)
        check("filter_tau", 0, 100, lo_open=True)
        check("read_lead", 0, 1)
        check("send_lag", 0, 1)


def section_dict(data, cls, section) -> dict:
    """A section's mapping (empty if absent), its keys all fields of ``cls``."""
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise InputError(f"{section}: expected a mapping of keys, got {short_repr(data)}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in data if k not in names]
    if unknown:
        raise InputError(f"{section}: unknown key(s) {unknown}{did_you_mean(unknown, names)}; allowed keys are {names}")
    return data


def link_from_dict(data, counts_per_rev=None, section="link") -> LinkSettings:
    """The ``link:`` section (keys of ``LinkSettings``); the encoder resolution
    comes from the ``sensors:`` section unless the link section sets it."""
    data = section_dict(data, LinkSettings, section)
    if counts_per_rev is not None:
        data = {"counts_per_rev": counts_per_rev, **data}
    return LinkSettings(**data)
