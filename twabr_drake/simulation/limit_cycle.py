"""Limit cycles: a sustained oscillation of the tilt, found in a run's trace and reported.

A loop with a deadband, backlash or Coulomb friction often does not settle: it ends in a
limit cycle about the upright, which the step figures (settling time, final error) hide or
call "did not settle". :func:`detect_limit_cycle` looks at the last part of a run (after
``settle_fraction`` of it, its mean removed) and reports an oscillation when it is

* periodic: the tilt's spectrum (Hann window) has at least :data:`MIN_PEAK_POWER` of its
  power within :data:`PEAK_BINS` bins of its peak, and the window holds at least
  :data:`MIN_CYCLES` periods of it (white noise spreads its power over every bin; a
  limit cycle of a dead zone and a backlash is not a pure sine, but one line dominates);
* large enough: half its peak-to-peak of at least :data:`MIN_AMPLITUDE` rad;
* sustained: half the peak-to-peak of the window's last third is at least
  :data:`MIN_SUSTAIN_RATIO` of its first third's (a decaying response fails this, however
  slowly it rings, if it decays by half over two thirds of the window).

The amplitude is half the window's peak-to-peak (rad: a sine's amplitude, an irregular
cycle's largest swing); the period is the median interval of the upward mean crossings
when they are regular (within :data:`REGULAR_SPREAD`), else that of the spectral peak.
It returns ``{"amplitude_theta": rad, "period": s, "cycles": n, "window_start": s}`` or None.
"""

from __future__ import annotations

import numpy as np

from twabr_drake.errors import InputError

SETTLE_FRACTION = 0.5  # the window: the run's last half
MIN_CYCLES = 3  # periods in the window
MIN_AMPLITUDE = 1e-5  # rad (0.0006 deg): below it the tilt is at rest for any robot
MIN_SUSTAIN_RATIO = 0.5  # last third's amplitude / first third's
MIN_PEAK_POWER = 0.25  # fraction of the spectrum's power near its peak
PEAK_BINS = 2  # bins either side of the peak
REGULAR_SPREAD = 0.1  # std / median of the crossing intervals for the crossings to give the period


def detect_limit_cycle(t, theta, settle_fraction: float = SETTLE_FRACTION, min_amplitude: float = MIN_AMPLITUDE):
    """The sustained oscillation of ``theta`` (rad) sampled at ``t`` (s), or None.

    Parameters
    ----------
    t, theta : array_like, (k,)
        Sample times (increasing, uniform: a run's control samples) and the tilt.
    settle_fraction : float
        The window starts after this fraction of the run, in [0, 1).
    min_amplitude : float
        rad; smaller oscillations are none.

    Returns
    -------
    dict or None
        ``amplitude_theta`` (rad), ``period`` (s), ``cycles`` (periods in the window),
        ``window_start`` (s).
    """
    t, theta = np.asarray(t, dtype=float), np.asarray(theta, dtype=float)
    if t.shape != theta.shape or t.ndim != 1:
        raise InputError(f"t and theta must be 1-D of the same length, got {t.shape} and {theta.shape}")
    if not 0 <= settle_fraction < 1:
        raise InputError(f"settle_fraction must be in [0, 1), got {settle_fraction!r}")
    if t.size < 8 or not np.all(np.isfinite(theta)):
        return None
    start = t[0] + settle_fraction * (t[-1] - t[0])
    keep = t >= start
    tw = t[keep]
    if tw.size < 8:
        return None
    y = theta[keep] - np.mean(theta[keep])
    amplitude = float(np.ptp(y) / 2)
    third = y.size // 3
    if amplitude < min_amplitude or np.ptp(y[-third:]) < MIN_SUSTAIN_RATIO * np.ptp(y[:third]):
        return None
    dt = (tw[-1] - tw[0]) / (tw.size - 1)
    power = np.abs(np.fft.rfft(y * np.hanning(y.size))) ** 2
    power[0] = 0.0
    peak = int(np.argmax(power))
    near = power[max(1, peak - PEAK_BINS):peak + PEAK_BINS + 1].sum()
    frequency = peak / (y.size * dt)
    if near < MIN_PEAK_POWER * power.sum() or frequency * (tw[-1] - tw[0]) < MIN_CYCLES:
        return None
    period = 1.0 / frequency
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    if up.size > MIN_CYCLES:
        crossings = tw[up] - y[up] * (tw[up + 1] - tw[up]) / (y[up + 1] - y[up])  # interpolated
        intervals = np.diff(crossings)
        if np.std(intervals) < REGULAR_SPREAD * np.median(intervals):
            period = float(np.median(intervals))
    return {"amplitude_theta": amplitude, "period": float(period), "cycles": int((tw[-1] - tw[0]) // period),
            "window_start": float(start)}


def describe(cycle) -> str:
    """One line for the text report."""
    if cycle is None:
        return "limit cycle: none (no sustained tilt oscillation in the run's last half)"
    return (f"limit cycle: tilt amplitude {cycle['amplitude_theta']:.4g} rad "
            f"({np.degrees(cycle['amplitude_theta']):.3g} deg), period {cycle['period']:.3g} s "
            f"({cycle['cycles']} periods from t = {cycle['window_start']:.3g} s)")
