"""Limit cycles: a sustained oscillation of the tilt, found in a run's trace and reported.

A loop with a deadband, backlash or Coulomb friction often does not settle: it ends in a
limit cycle about the upright, which the step figures (settling time, final error) hide or
call "did not settle". :func:`detect_limit_cycle` looks at the last part of a run (after
``settle_fraction`` of it, its mean removed) and reports an oscillation when it is

* periodic: the window's autocorrelation (normalized, unbiased) has a peak of at least
  :data:`MIN_CORRELATION` at a lag of at most a :data:`MIN_CYCLES`-th of the window, after
  its first zero (white noise has none; a limit cycle of a dead zone and a backlash is not a
  pure sine, but it repeats); the period is the first such peak's lag within
  :data:`PEAK_TOLERANCE` of the highest (so not a multiple of it), refined by a parabola;
* large enough: half its peak-to-peak of at least :data:`MIN_AMPLITUDE` rad;
* sustained: half the peak-to-peak of the window's last third is at least
  :data:`MIN_SUSTAIN_RATIO` of its first third's (a decaying response fails this, however
  slowly it rings, if it decays by half over two thirds of the window).

The amplitude is half the window's peak-to-peak (rad: a sine's amplitude, an irregular
cycle's largest swing).
It returns ``{"amplitude_theta": rad, "period": s, "cycles": n, "window_start": s}`` or None.
"""

from __future__ import annotations

import numpy as np

from twabr_drake.errors import InputError

SETTLE_FRACTION = 0.5  # the window: the run's last half
MIN_CYCLES = 3  # periods in the window
MIN_AMPLITUDE = 1e-5  # rad (0.0006 deg): below it the tilt is at rest for any robot
MIN_SUSTAIN_RATIO = 0.5  # last third's amplitude / first third's
MIN_CORRELATION = 0.5  # the autocorrelation's peak at the period (white noise: about 0)
PEAK_TOLERANCE = 0.9  # the period: the first autocorrelation peak within this fraction of the highest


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
    period = _autocorrelation_period(y, int(y.size // MIN_CYCLES))
    if period is None:
        return None
    period *= dt
    return {"amplitude_theta": amplitude, "period": float(period), "cycles": int((tw[-1] - tw[0]) // period),
            "window_start": float(start)}


def _autocorrelation_period(y, max_lag: int):
    """The period of ``y`` in samples (fractional), or None: see the module docstring."""
    n = y.size
    lags = np.arange(1, max(2, max_lag))
    acf = np.array([np.dot(y[:-k], y[k:]) / (n - k) for k in lags]) / np.var(y)
    negative = np.flatnonzero(acf < 0)
    if negative.size == 0:
        return None
    inner = np.arange(negative[0] + 1, acf.size - 1)
    peaks = inner[(acf[inner] >= acf[inner - 1]) & (acf[inner] > acf[inner + 1])]
    if peaks.size == 0 or acf[peaks].max() < MIN_CORRELATION:
        return None
    i = peaks[np.argmax(acf[peaks] >= PEAK_TOLERANCE * acf[peaks].max())]
    curvature = acf[i - 1] - 2 * acf[i] + acf[i + 1]
    shift = 0.5 * (acf[i - 1] - acf[i + 1]) / curvature if curvature < 0 else 0.0
    return float(lags[i] + shift)


def describe(cycle) -> str:
    """One line for the text report."""
    if cycle is None:
        return ("limit cycle: none (no sustained tilt oscillation of 3 periods or more in the run's last half; "
                "a longer --duration sees slower ones)")
    return (f"limit cycle: tilt amplitude {cycle['amplitude_theta']:.4g} rad "
            f"({np.degrees(cycle['amplitude_theta']):.3g} deg), period {cycle['period']:.3g} s "
            f"({cycle['cycles']} periods from t = {cycle['window_start']:.3g} s)")
