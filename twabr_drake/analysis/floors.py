"""Robustness floors of a design: its delay margin, disk margin and overshoot against limits.

``design --auto`` keeps only candidates at or above the floors; ``design`` (without
``--auto``) and ``analyze`` warn in one line when a design is below them.

Why these defaults (``--min-delay-margin 1``, ``--min-disk-margin 3``, ``--max-overshoot 10``):

* **delay margin 1 sample**: a real loop has at least one sample between the sensor reading
  and the torque (the link, the computation); ``simulate --delay`` is that sample. A design
  with a delay margin of 0 samples does not settle with it (tests/test_robust_design.py).
* **disk margin 3 dB**: the classical single-loop rule of thumb is a 6 dB gain margin (and
  30-45 deg of phase). The balanced disk margin (:mod:`twabr_drake.analysis.margins`) is
  its symmetric, simultaneous counterpart: a disk margin of g dB tolerates gains from
  -g to +g dB *and* phases within +-2 atan(alpha/2) at the same time, on both wheels at
  once. A 6 dB disk is x0.5 to x2 with +-36.9 deg together: that asks the loop to survive
  half the gain, which an open-loop unstable balancer barely does (its lower gain margin is
  a real limit: less gain also makes it fall), so it would refuse most good designs.
  3 dB is x0.71 to x1.41 with +-19.4 deg, simultaneously: the motors' torque 29 % low or
  41 % high on both wheels together with 19 deg of phase, which keeps each wheel's
  classical margins at or above 3 dB and 19 deg.
* **overshoot 10 %** of the distance step: a step that overshoots more has a poorly damped
  drive mode (the usual 10 % is a damping ratio of about 0.6 for a second-order mode).
"""

from __future__ import annotations

import dataclasses
import math

from twabr_drake.analysis.margins import delay_margin_samples, disk_margin, is_stable
from twabr_drake.analysis.report import design_loop
from twabr_drake.errors import InputError
from twabr_drake.numeric import format_compare

# Significant digits of a margin or overshoot compared with its floor in a reason, at least
# (more where needed for the comparison to read true: numeric.format_compare).
DISK_DIGITS = 3
OVERSHOOT_DIGITS = 3

DEFAULT_MIN_DELAY_MARGIN = 1  # samples
DEFAULT_MIN_DISK_MARGIN_DB = 3.0  # dB, of the balanced disk (gains 10^(+-3/20), phase +-19.4 deg)
DEFAULT_MAX_OVERSHOOT = 10.0  # percent of the distance step
DELAY_REPORT_CAP = 20  # samples: a candidate's delay margin is searched up to this ("at least 20")


@dataclasses.dataclass(frozen=True)
class Floors:
    """The limits a design must meet.

    min_delay_margin : samples of extra delay on both wheels the loop must tolerate.
    min_disk_margin_db : dB, the balanced disk margin's gain (the disk's +- g dB).
    max_overshoot : percent of the distance step, on the nonlinear plant.
    """

    min_delay_margin: int = DEFAULT_MIN_DELAY_MARGIN
    min_disk_margin_db: float = DEFAULT_MIN_DISK_MARGIN_DB
    max_overshoot: float = DEFAULT_MAX_OVERSHOOT

    def __post_init__(self):
        if isinstance(self.min_delay_margin, bool) or not isinstance(self.min_delay_margin, int) \
                or not 0 <= self.min_delay_margin <= DELAY_REPORT_CAP:
            raise InputError(f"--min-delay-margin must be an integer in [0, {DELAY_REPORT_CAP}] samples, "
                             f"got {self.min_delay_margin!r}")
        if not (math.isfinite(self.min_disk_margin_db) and 0 <= self.min_disk_margin_db <= 40):
            raise InputError(f"--min-disk-margin must be in [0, 40] dB, got {self.min_disk_margin_db!r}")
        if not (math.isfinite(self.max_overshoot) and 0 <= self.max_overshoot <= 1000):
            raise InputError(f"--max-overshoot must be in [0, 1000] %, got {self.max_overshoot!r}")


@dataclasses.dataclass(frozen=True)
class Margins:
    """A design's margins at the plant input.

    delay_samples : the delay margin, samples (``capped``: at least this, the search's end).
    disk_db : dB, the balanced disk margin's gain; disk_phase_deg : its +- phase, degrees.
    """

    delay_samples: int
    capped: bool
    disk_db: float
    disk_phase_deg: float

    def to_json(self) -> dict:
        return {"delay_margin_samples": self.delay_samples, "delay_margin_capped": self.capped,
                "disk_margin_db": self.disk_db, "disk_margin_phase_deg": self.disk_phase_deg}

    def text(self) -> str:
        at_least = ">= " if self.capped else ""
        unit = "sample" if self.delay_samples == 1 else "samples"
        return f"delay margin {at_least}{self.delay_samples} {unit}, disk margin +-{self.disk_db:.2f} dB"


def design_margins(d, cap: int = DELAY_REPORT_CAP) -> Margins | None:
    """The delay and disk margins of a ``Design`` (MPC through its unconstrained law, as
    ``analyze``); None if the loop cannot be analyzed (LQI with an observer) or its nominal
    closed loop is unstable."""
    try:
        loop = design_loop(d)
    except InputError:
        return None
    if not is_stable(loop.closed_loop()):
        return None
    delay = delay_margin_samples(loop, cap)
    disk = disk_margin(loop)
    return Margins(delay, delay >= cap, float(disk.gain_db[1]), float(disk.phase_deg))


def margin_shortfalls(margins: Margins | None, floors: Floors) -> list[str]:
    """What of ``margins`` is below ``floors``, one short phrase each (empty: none)."""
    if margins is None:
        return []
    out = []
    if margins.delay_samples < floors.min_delay_margin:
        unit = "sample" if margins.delay_samples == 1 else "samples"
        out.append(f"the delay-margin floor: {margins.delay_samples} {unit} < --min-delay-margin "
                   f"{floors.min_delay_margin}")
    if margins.disk_db < floors.min_disk_margin_db:
        value, floor = format_compare(margins.disk_db, floors.min_disk_margin_db, DISK_DIGITS)
        out.append(f"the disk-margin floor: +-{value} dB < --min-disk-margin {floor} dB")
    return out


def overshoot_shortfall(overshoot_fraction, floors: Floors) -> str:
    """The overshoot limit's reason ("" within it; a zero step has none)."""
    if overshoot_fraction is None:
        return ""
    percent = 100.0 * overshoot_fraction
    if percent > floors.max_overshoot:
        value, limit = format_compare(percent, floors.max_overshoot, OVERSHOOT_DIGITS)
        return f"the overshoot limit: {value} % > --max-overshoot {limit} %"
    return ""


def floors_warning(command: str, margins: Margins | None, floors: Floors = Floors()) -> str | None:
    """The one-line warning of a design below the floors, or None."""
    short = margin_shortfalls(margins, floors)
    if not short:
        return None
    return (f"twabr {command}: warning: the design is below {' and '.join(short)} "
            "(design --auto keeps designs above them)")
