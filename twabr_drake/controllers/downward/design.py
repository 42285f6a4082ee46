"""Damping the hanging pendulum (lab topic 4): state feedback about theta = pi."""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses

import numpy as np
import scipy.linalg

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import equilibrium_state, linearize
from twabr_drake.analysis.linear_design import place_discrete, reference_gain
from twabr_drake.model.params import RobotParams, load_params

# The distance and heading integrators get these poles (1/s), so the robot also
# holds its place while the swing dies out.
HOLD_POLES = (-1.0, -1.5)


def pendulum_mode(A):
    """(natural frequency rad/s, damping ratio) of the oscillatory pair of A with
    the largest frequency (the swinging body)."""
    s = np.linalg.eigvals(np.asarray(A, dtype=float))
    oscillatory = s[s.imag > 1e-9]
    if oscillatory.size == 0:
        raise InputError("no oscillatory mode: the model has no pendulum swing to damp")
    p = oscillatory[np.argmax(oscillatory.imag)]
    wn = abs(p)
    return float(wn), float(-p.real / wn)


@dataclasses.dataclass(frozen=True)
class DownwardDesign:
    K: np.ndarray
    N: np.ndarray
    Ts: float
    operating_point: np.ndarray
    poles: np.ndarray  # continuous closed-loop poles requested, 1/s
    natural_frequency: float  # rad/s, kept
    damping_before: float
    damping_after: float


def design_downward_damping(params: RobotParams | None = None, zeta: float = 0.7) -> DownwardDesign:
    """Move the pendulum pair to damping ratio ``zeta`` at its natural frequency,
    keep the other stable poles and hold distance and heading."""
    if not 0 < zeta < 1:
        raise InputError(f"zeta must be in (0, 1), got {zeta!r}")
    params = params if params is not None else load_params()
    A, B = linearize(params, "downward")
    Ts = params.sample_time
    A_d, B_d = discretize(A, B, Ts)
    wn, zeta0 = pendulum_mode(A)
    s = np.linalg.eigvals(A)
    kept = [p.real for p in s if abs(p.imag) < 1e-9 and p.real < -1e-9]
    pair = wn * np.array([-zeta + 1j * np.sqrt(1 - zeta**2), -zeta - 1j * np.sqrt(1 - zeta**2)])
    poles = np.concatenate([pair, kept, HOLD_POLES])
    K = place_discrete(A_d, B_d, poles, Ts)
    N = reference_gain(A_d, B_d, K)
    # Damping of the sampled closed loop, read back through s = log(z) / Ts.
    _, zeta_after = pendulum_mode(scipy.linalg.logm(A_d - B_d @ K).real / Ts)
    return DownwardDesign(K, N, Ts, equilibrium_state("downward"), poles, wn, zeta0, zeta_after)
