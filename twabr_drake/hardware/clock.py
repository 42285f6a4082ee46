"""The robot's clock, checked against the host's.

Two questions about every sensor frame's ``t_us`` (a uint32 that wraps):

* Is the step from the previous frame plausible (:class:`RobotClock`)? A stamp
  that runs backwards (or stands still), or jumps forwards by more than the host
  clock allows, is rejected: the frame is dropped and counted, and dt for the
  filters comes only from accepted, bounded steps, never from a raw difference
  (a stamp 1 us earlier would otherwise wrap to a step of 4295 s).
* When was an accepted frame sampled, on the host clock (:class:`OffsetFit`)?
  ``arrival - robot time`` is the clock offset plus the link latency (>= 0). Its
  lower envelope is a line, offset + drift * t: a robot crystal 1 % slow makes it
  climb 10 ms/s. The line is fitted to the smallest value of each block of
  ``BLOCK`` s over the last ``BLOCKS`` blocks (least squares for the slope, then
  lowered under every block minimum), so a slow or fast crystal is not mistaken
  for latency. A latency that creeps up looks exactly like drift on one-way
  timing; only the round trip (protocol v2's ack_seq) can tell them apart.
"""

from __future__ import annotations

import collections
import math

import numpy as np

US = 1e-6
WRAP = 2**32
DRIFT_TOLERANCE = 0.05  # a robot clock within 5 % of the host's (crystals: < 0.01 %; RC oscillators: a few %)
# The drift is judged symmetrically, |robot rate - 1| (= |fitted slope|) against DRIFT_TOLERANCE, fast or slow,
# with this much slack for the fit's own error: arrivals are quantized to the host's reads, which biases the
# envelope's slope by up to 0.03 % (measured: 5 % slow read 5.025 %, 5 % fast 4.989 %). Without it a clock 5 %
# slow faulted and one 5 % fast passed (issue 31); now both pass, and 5.5 % either way is a fault.
DRIFT_FIT_SLACK = 0.005


class RobotClock:
    """The unwrapped robot clock of the accepted frames, with checked steps.

    Parameters
    ----------
    max_jump : s; a forward step may exceed the host time since the previous
        accepted frame (times 1 + DRIFT_TOLERANCE), plus that frame's latency
        beyond the smallest (``excess``, set by the caller from the offset fit:
        frames sampled apart can arrive together), by at most this much.
    """

    def __init__(self, max_jump: float):
        self.max_jump = max_jump
        self.stamp = None  # t_us of the newest accepted frame
        self.time = 0.0  # s, unwrapped robot time of the newest accepted frame
        self.arrival = None  # host time it arrived
        self.backwards = 0  # frames rejected: stamp not after the previous one
        self.jumps = 0  # frames rejected: forward jump beyond the bound
        self.run = 0  # rejections in a row
        self.last_rejection = ""
        self.excess = 0.0  # s, the newest accepted frame's latency beyond the smallest (caller's estimate)

    def check(self, t_us: int, now: float):
        """dt (s) if the frame's stamp is plausible (then it becomes the newest),
        else None (counted, with the reason in ``last_rejection``)."""
        if self.stamp is None:
            self.stamp, self.arrival, self.run = t_us, now, 0
            return 0.0
        step = (t_us - self.stamp) % WRAP
        if step == 0 or step >= WRAP // 2:  # as a signed difference: <= 0
            self.backwards += 1
            self.run += 1
            back = WRAP - step if step else 0
            self.last_rejection = f"the robot's time stamp ran back {back} us ({self.stamp} -> {t_us})"
            return None
        dt = step * US
        allowed = (now - self.arrival) * (1 + DRIFT_TOLERANCE) + self.excess + self.max_jump
        if dt > allowed:
            self.jumps += 1
            self.run += 1
            self.last_rejection = (f"the robot's time stamp jumped {dt:.6g} s forward in {now - self.arrival:.3f} s "
                                   f"of host time (at most {allowed:.3f} s)")
            return None
        self.stamp, self.arrival, self.run = t_us, now, 0
        self.time += dt
        self.excess = 0.0
        return dt

    def restart(self):
        """Take the next stamp as a new time base (a robot that restarted, before ARM)."""
        self.stamp = None
        self.run = 0

    @property
    def rejected(self) -> int:
        return self.backwards + self.jumps


class OffsetFit:
    """Lower envelope of ``arrival - robot_time``, a line in host time (see the module docstring)."""

    BLOCK = 0.25  # s of host time per block
    BLOCKS = 40  # blocks kept: a 10 s window
    MIN_SPAN = 1.0  # s of blocks before a slope is fitted (before: offset = smallest value, no drift)
    DRIFT_SPAN = 5.0  # s of blocks before the drift is judged

    def __init__(self):
        self._blocks = collections.deque(maxlen=self.BLOCKS)  # (host time, value) of each block's minimum
        self._current = None  # [block end, host time, value] of the block being filled
        self._origin = None  # host time origin, for numeric precision
        self.slope = 0.0  # drift: s of offset per s of host time (> 0: robot clock slow), as used (clipped)
        self.fitted_slope = 0.0  # the least-squares slope itself
        self.span = 0.0
        self._intercept = math.inf

    def add(self, arrival: float, robot_time: float) -> None:
        if self._origin is None:
            self._origin = arrival
        a = arrival - self._origin
        value = arrival - robot_time
        cur = self._current
        if cur is None or a >= cur[0]:
            if cur is not None:
                self._blocks.append((cur[1], cur[2]))
            self._current = [a + self.BLOCK, a, value]
            self._refit()
        elif value < cur[2]:
            cur[1], cur[2] = a, value
        # never above any value seen: an age is never negative
        self._intercept = min(self._intercept, value - self.slope * a)

    def _refit(self):
        points = list(self._blocks) + [(self._current[1], self._current[2])]
        a = np.array([p[0] for p in points])
        v = np.array([p[1] for p in points])
        self.span = float(a[-1] - a[0]) if len(points) > 1 else 0.0
        if self.span >= self.MIN_SPAN:
            self.fitted_slope = float(np.polyfit(a, v, 1)[0])
            self.slope = float(np.clip(self.fitted_slope, -2 * DRIFT_TOLERANCE, 2 * DRIFT_TOLERANCE))
        self._intercept = float(np.min(v - self.slope * a))

    def offset(self, at: float) -> float:
        """host time - robot time for a frame arriving at host time ``at`` with the
        window's smallest latency; inf before any frame."""
        if self._origin is None:
            return math.inf
        return self._intercept + self.slope * (at - self._origin)

    def drift_fault(self) -> str | None:
        """Why the robot's clock drifts beyond DRIFT_TOLERANCE (fast or slow alike, with
        DRIFT_FIT_SLACK for the fit), judged once the fit spans DRIFT_SPAN s; else None."""
        if self.span >= self.DRIFT_SPAN and abs(self.fitted_slope) > DRIFT_TOLERANCE + DRIFT_FIT_SLACK:
            way = "slow" if self.fitted_slope > 0 else "fast"
            return (f"the robot's clock runs {100 * abs(self.fitted_slope):.1f} % {way} against the host's "
                    f"(at most {100 * DRIFT_TOLERANCE:g} %)")
        return None
