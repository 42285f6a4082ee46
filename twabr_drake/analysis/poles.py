"""Poles of the discrete loops, their continuous equivalents, damping and natural frequency.

A discrete pole z has the continuous equivalent s = ln(z) / Ts (principal
branch, |Im s| <= pi / Ts), natural frequency w_n = |s| (rad/s) and damping
ratio zeta = -Re(s) / |s|, as MATLAB's and python-control's ``damp``.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def sort_poles(p) -> np.ndarray:
    """Sorted by magnitude, then by imaginary part (conjugates together, negative first)."""
    p = np.asarray(p, dtype=complex).reshape(-1)
    return p[np.lexsort((p.imag, np.round(np.abs(p), 12)))]


def continuous_equivalent(z, Ts: float) -> np.ndarray:
    """s = ln(z) / Ts; a pole at z = 0 maps to -inf."""
    z = np.asarray(z, dtype=complex)
    with np.errstate(divide="ignore"):
        s = np.log(z) / Ts
    return np.where(z == 0, -np.inf + 0j, s)


def damping_and_frequency(s):
    """(zeta, w_n) of continuous poles s: zeta = -Re(s)/|s|, w_n = |s| (rad/s).

    A pole at the origin has no damping ratio (nan); a pole at -inf (z = 0) has zeta = 1.
    """
    s = np.asarray(s, dtype=complex)
    wn = np.abs(s)
    finite = np.isfinite(wn) & (wn > 0)
    zeta = np.full(s.shape, np.nan)
    zeta[finite] = -s.real[finite] / wn[finite]
    zeta[np.isinf(wn)] = 1.0
    return zeta, wn


@dataclasses.dataclass(frozen=True)
class PoleTable:
    """Discrete poles z, their continuous equivalents s (1/s), damping and w_n (rad/s)."""

    z: np.ndarray
    s: np.ndarray
    damping: np.ndarray
    natural_frequency: np.ndarray


def pole_table(z, Ts: float) -> PoleTable:
    z = sort_poles(z)
    s = continuous_equivalent(z, Ts)
    zeta, wn = damping_and_frequency(s)
    return PoleTable(z, s, zeta, wn)


def as_pairs(p) -> list:
    """Complex numbers as [[re, im], ...] for JSON."""
    return [[float(v.real), float(v.imag)] for v in np.asarray(p, dtype=complex).reshape(-1)]
