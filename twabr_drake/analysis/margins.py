"""Stability margins of the discrete loop broken at the plant input.

The balancing robot is open-loop unstable (the pendulum's pole is outside the
unit circle), so the classical margins of one Bode plot mislead: python-control's
``margin`` of K (zI - A_d)^-1 B_d broken at T_r reads 0.1 dB. Here every margin
is a statement about the *closed* loop, which is stable:

* **disk margin** (Seiler, Packard and Gahinet, "An introduction to disk
  margins", IEEE Control Systems 2020): with S = (I + L)^-1 the sensitivity at
  the plant input, the balanced (skew 0) disk margin is
  alpha = 1 / ||S - I/2||_inf. Every input multiplier f in the disk
  D(alpha) = {(2 + delta) / (2 - delta) : |delta| < alpha}, on both wheels
  at once and independently (full complex block, so this is the conservative
  multivariable margin), keeps the loop stable: gains in
  [(2 - alpha) / (2 + alpha), (2 + alpha) / (2 - alpha)] and phases within
  +-2 atan(alpha / 2). This rests on the small-gain theorem for the closed
  loop and needs no stable open loop.
* **per-channel gain and phase margins**, one wheel's loop broken, the other
  closed. A closed-loop pole can reach the unit circle at z = e^{j w Ts} only
  where 1 + k L_i(e^{j w Ts}) = 0, so the gains at which stability changes are
  k = -1 / L_i where L_i is real, and 0 (the open loop has poles on the unit
  circle, the integrators, and one outside). The gain margin is the interval
  of those critical gains around k = 1; with an unstable open loop it has a
  lower end above 0: *less* gain also makes the robot fall. The phase margin is
  the smallest |angle(L_i) + 180 deg| where |L_i| = 1.
* **delay margin**: the largest number of extra samples of delay, on both
  wheels, for which the loop (and every smaller delay) stays stable, found by
  augmenting the loop with the delay line and checking the spectral radius.

The loop is broken between the controller's command and the plant's input:
an observer is fed the command (what the controller knows), the plant the
perturbed torque (what the motors make of it).

Convention: u = -r, the controller returns r = L e for a signal e injected at
the plant input, and the loop is closed by e = -r (return difference I + L).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from twabr_drake.errors import InputError

# Frequency grid for the crossing searches: w Ts in (W_MIN, pi], log-spaced.
W_MIN = 1e-5  # rad/sample
NUM_FREQUENCIES = 20000
# The frequency grid's responses through the eigenvectors (Loop.frequency_response) when
# there are more frequencies than this and cond(V) is below MODAL_CONDITION (a relative
# error of about cond(V) x 1e-16 on the grid; the crossings are then refined by solves).
MODAL_MIN_FREQUENCIES = 64
MODAL_CONDITION = 1e6
# Stability: spectral radius below 1 by at least this much.
STABILITY_TOL = 1e-9
# The delay search stops at this many samples (2 s at 100 Hz; the loop then
# tolerates at least that much).
MAX_DELAY_SAMPLES = 200


@dataclasses.dataclass(frozen=True)
class Loop:
    """The loop broken at the plant input, as a discrete state-space system.

    r(k) = C_L s(k) for an input e(k) at the plant input, s(k+1) = A_L s(k) + B_L e(k);
    closing e = -r gives the closed loop s(k+1) = (A_L - B_L C_L) s(k).
    s = [plant state x; controller state xi].
    """

    A_L: np.ndarray
    B_L: np.ndarray
    C_L: np.ndarray
    Ts: float

    @property
    def num_inputs(self) -> int:
        return self.B_L.shape[1]

    def closed_loop(self, gains=None) -> np.ndarray:
        """A_L - B_L diag(gains) C_L: the closed loop with the plant-input gains ``gains`` (default 1)."""
        g = np.ones(self.num_inputs) if gains is None else np.asarray(gains, dtype=float)
        return self.A_L - self.B_L @ np.diag(g) @ self.C_L

    def channel(self, i: int) -> Loop:
        """The SISO loop at input i with every other input's loop closed."""
        others = [j for j in range(self.num_inputs) if j != i]
        A = self.A_L - self.B_L[:, others] @ self.C_L[others, :]
        return Loop(A, self.B_L[:, [i]], self.C_L[[i], :], self.Ts)

    def frequency_response(self, w_Ts) -> np.ndarray:
        """L(e^{j w Ts}) for each normalized frequency w Ts (rad/sample): (k, m, m) complex.

        On many frequencies through the eigenvectors of A_L, L = (C V) diag(1 / (z - lambda))
        (V^-1 B), when they are well conditioned (``MODAL_CONDITION``): O(k n) instead of a
        solve per frequency; else (and on a few frequencies) by solving (zI - A_L) X = B_L."""
        z = np.exp(1j * np.asarray(w_Ts, dtype=float))
        n = self.A_L.shape[0]
        if z.size > MODAL_MIN_FREQUENCIES and n:
            lam, V = np.linalg.eig(self.A_L)
            if np.linalg.cond(V) < MODAL_CONDITION:
                left, right = self.C_L @ V, np.linalg.solve(V, self.B_L)
                return np.einsum("ik,fk,kj->fij", left, 1.0 / (z[:, None] - lam[None, :]), right)
        B = np.broadcast_to(self.B_L, (z.size, *self.B_L.shape))
        return self.C_L @ np.linalg.solve(z[:, None, None] * np.eye(n) - self.A_L, B)


def loop_at_plant_input(A_d, B_d, controller, Ts: float) -> Loop:
    """Series connection of the plant and a linear controller, broken at the plant input.

    Parameters
    ----------
    A_d : (n, n), B_d : (n, m)
        Discrete plant x(k+1) = A_d x + B_d u.
    controller : (A_c, B_c, C_c, D_c, C_y)
        The controller u = -(C_c xi + D_c y), xi(k+1) = A_c xi + B_c y, acting on
        the plant output y = C_y x. State feedback: no xi (A_c 0x0), D_c = K, C_y = I.
        Prediction observer: A_c = A_d - B_d K - L C, B_c = L, C_c = K, D_c = 0, C_y = C.
    Ts : float
        Sample time, s.
    """
    A_d, B_d = np.asarray(A_d, dtype=float), np.asarray(B_d, dtype=float)
    A_c, B_c, C_c, D_c, C_y = (np.atleast_2d(np.asarray(a, dtype=float)) for a in controller)
    n, m, nc = A_d.shape[0], B_d.shape[1], A_c.shape[0]
    if nc == 0:
        A_c, B_c, C_c = np.zeros((0, 0)), np.zeros((0, C_y.shape[0])), np.zeros((m, 0))
    A_L = np.block([[A_d, np.zeros((n, nc))], [B_c @ C_y, A_c]])
    B_L = np.vstack([B_d, np.zeros((nc, m))])
    C_L = np.hstack([D_c @ C_y, C_c])
    return Loop(A_L, B_L, C_L, float(Ts))


def state_feedback(K, n) -> tuple:
    """The controller tuple of u = -K x (full state measured)."""
    K = np.asarray(K, dtype=float)
    return np.zeros((0, 0)), np.zeros((0, n)), np.zeros((K.shape[0], 0)), K, np.eye(n)


def observer_feedback(A_d, B_d, K, L, C) -> tuple:
    """The controller tuple of u = -K xi with the prediction observer
    xi(k+1) = A_d xi + B_d u + L (y - C xi), y = C x."""
    A_d, B_d, K, L, C = (np.asarray(a, dtype=float) for a in (A_d, B_d, K, L, C))
    return A_d - B_d @ K - L @ C, L, K, np.zeros((K.shape[0], C.shape[0])), C


def spectral_radius(F) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(F)))) if F.size else 0.0


def is_stable(F) -> bool:
    return spectral_radius(F) < 1 - STABILITY_TOL


def _grid():
    return np.geomspace(W_MIN, np.pi, NUM_FREQUENCIES)


# ---------------------------------------------------------------- disk margin

@dataclasses.dataclass(frozen=True)
class DiskMargin:
    """Balanced disk margin at the plant input.

    alpha : disk size, 1 / ||S - I/2||_inf.
    gain_range : (low, high) multipliers the loop tolerates on all inputs at once.
    gain_db : the same in dB. phase_deg : +- phase, degrees.
    frequency : where ||S - I/2|| peaks, rad/s.
    """

    alpha: float
    gain_range: tuple
    gain_db: tuple
    phase_deg: float
    frequency: float


HINF_TOL = 1e-10  # relative accuracy of the H-infinity norm (python-control's linfnorm default)


def hinf_norm(A, B, C, D, Ts: float, tol: float = HINF_TOL) -> tuple[float, float]:
    """(||G||_inf, frequency of the peak in rad/s) of the stable discrete system
    x(k+1) = A x + B u, y = C x + D u with sample time ``Ts`` s.

    SLICOT's AB13DD (Bruinsma-Steinbuch), called through slycot as python-control's
    ``linfnorm`` calls it (same arguments: E = I, balancing, D given), without importing
    python-control and its plotting stack (scipy.signal, matplotlib: about 1 s).
    ``tests/test_analyze.py`` checks it against ``control.linfnorm``.
    """
    from slycot import ab13dd  # slycot (Fortran): only the H-infinity norm needs it

    A, B, C, D = (np.atleast_2d(np.asarray(a, dtype=float)) for a in (A, B, C, D))
    n, m, p = A.shape[0], B.shape[1], C.shape[0]
    if n == 0:
        return float(np.linalg.svd(D, compute_uv=False)[0]), 0.0
    jobd = "Z" if not np.any(D) else "D"
    peak, frequency = ab13dd("D", "I", "S", jobd, n, m, p, A, np.eye(n), B, C, D, tol)
    return float(peak), float(frequency) / Ts


def disk_margin(loop: Loop) -> DiskMargin:
    """alpha = 1 / ||S - I/2||_inf (H-infinity norm by SLICOT AB13DD, :func:`hinf_norm`)."""
    F = loop.closed_loop()
    if not is_stable(F):
        raise InputError(f"disk margin: the nominal closed loop is unstable (spectral radius {spectral_radius(F):.6g})")
    m = loop.num_inputs
    # S maps a disturbance d at the plant input to the plant's input e = d - C_L s.
    peak, frequency = hinf_norm(F, loop.B_L, -loop.C_L, np.eye(m) / 2, loop.Ts)
    return disk_from_alpha(1.0 / peak, frequency)


def disk_from_alpha(alpha: float, frequency: float = float("nan")) -> DiskMargin:
    low = (2 - alpha) / (2 + alpha)
    high = (2 + alpha) / (2 - alpha) if alpha < 2 else math.inf
    gain_db = (20 * math.log10(low) if low > 0 else -math.inf, 20 * math.log10(high) if high < math.inf else math.inf)
    return DiskMargin(alpha, (low, high), gain_db, math.degrees(2 * math.atan(alpha / 2)), frequency)


# ---------------------------------------------------------------- one channel

@dataclasses.dataclass(frozen=True)
class ChannelMargins:
    """Margins of one input's loop with the others closed.

    gain_range : (low, high) multipliers on this input keeping the loop stable.
    gain_db : the same in dB (low < 0 dB: the loop also fails with less gain).
    phase_deg : phase margin, degrees (inf: |L_i| never crosses 1).
    crossover : gain-crossover frequencies (|L_i| = 1), rad/s.
    phase_crossover : frequencies where L_i is real and negative, rad/s.
    """

    gain_range: tuple
    gain_db: tuple
    phase_deg: float
    crossover: tuple
    phase_crossover: tuple


# A grid value within this of zero (relative to the loop's scale) is zero: see grid_roots's rules.
# Im L(e^{j pi}) is exactly 0 (z = -1 is real); on the grid it is the rounding of a sum, of either sign.
ZERO_RTOL = 1e-12


def _crossings(w, f_of_w, values, scale: float = 1.0):
    """Roots of a real function f of w Ts on the grid ``w`` (``values`` = f on the grid), by
    :func:`twabr_drake.analysis.scalar_search.grid_roots`'s rules, |f| <= ZERO_RTOL * scale being zero."""
    from twabr_drake.analysis.scalar_search import grid_roots  # start-up: only to search crossings

    return grid_roots(f_of_w, w, values, atol=ZERO_RTOL * scale, xtol=1e-14)


def channel_margins(loop: Loop) -> ChannelMargins:
    """Gain interval and phase margin of a SISO loop (see the module docstring)."""
    if loop.num_inputs != 1:
        raise InputError("channel_margins needs a single-input loop (use Loop.channel(i))")
    if not is_stable(loop.closed_loop()):
        raise InputError("channel margins: the nominal closed loop is unstable")

    def L_of(w):
        return loop.frequency_response(np.atleast_1d(w))[:, 0, 0]

    w = _grid()
    Lw = L_of(w)
    # Critical gains: -1/L where L is real (imaginary part changes sign or touches 0, and always
    # at w Ts = pi, where a root of the search is the same point), and 0.
    scale = float(np.max(np.abs(Lw)))
    phase_w = [x for x in _crossings(w, lambda x: L_of(x)[0].imag, Lw.imag, scale) if x < np.pi * (1 - 1e-12)]
    phase_w.append(np.pi)
    critical = [0.0] + [float(-1 / L_of(x)[0].real) for x in phase_w if abs(L_of(x)[0].real) > 0]
    low = max((k for k in critical if k < 1), default=-math.inf)
    high = min((k for k in critical if k > 1), default=math.inf)
    gain_db = (20 * math.log10(low) if low > 0 else -math.inf, 20 * math.log10(high) if high < math.inf else math.inf)
    # Phase margin: |L| = 1.
    gain_w = _crossings(w, lambda x: abs(L_of(x)[0]) - 1, np.abs(Lw) - 1)
    phases = [abs(math.degrees(np.angle(-L_of(x)[0]))) for x in gain_w]
    phase = min(phases, default=math.inf)
    negative_real = tuple(x / loop.Ts for x in phase_w if L_of(x)[0].real < 0)
    return ChannelMargins((low, high), gain_db, phase, tuple(x / loop.Ts for x in gain_w), negative_real)


# ---------------------------------------------------------------- delay

def delayed_closed_loop(loop: Loop, samples: int) -> np.ndarray:
    """Closed-loop matrix with ``samples`` extra samples of delay on every plant input.

    State [s; q_1 ... q_d]: q_1(k+1) = -C_L s(k), q_(i+1)(k+1) = q_i(k), the plant gets q_d.
    """
    if samples == 0:
        return loop.closed_loop()
    n, m = loop.A_L.shape[0], loop.num_inputs
    size = n + samples * m
    F = np.zeros((size, size))
    F[:n, :n] = loop.A_L
    F[:n, size - m:] = loop.B_L
    F[n:n + m, :n] = -loop.C_L
    for i in range(1, samples):
        F[n + i * m:n + (i + 1) * m, n + (i - 1) * m:n + i * m] = np.eye(m)
    return F


def delay_margin_samples(loop: Loop, max_samples: int = MAX_DELAY_SAMPLES) -> int:
    """Largest d such that the loop with 0, 1, ..., d extra samples of delay is stable.

    Returns -1 if the nominal loop is unstable, ``max_samples`` if the search reached it.
    """
    for d in range(max_samples + 1):
        if not is_stable(delayed_closed_loop(loop, d)):
            return d - 1
    return max_samples
