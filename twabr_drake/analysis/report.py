"""``twabr analyze``: poles, controllability, margins and step responses of a designed loop.

:func:`analyze` returns an :class:`Analysis` whose ``report`` is the JSON of
``twabr analyze --json`` (plain numbers and lists) and whose other fields hold
the arrays the figure needs. Poles are given as [re, im] pairs.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses
import math

import numpy as np

from twabr_drake.analysis.linearize import controllability, observability, output_matrix
from twabr_drake.analysis.margins import (MAX_DELAY_SAMPLES, DiskMargin, Loop, channel_margins, delay_margin_samples, disk_margin,
                                          loop_at_plant_input, observer_feedback, state_feedback)
from twabr_drake.analysis.poles import PoleTable, as_pairs, pole_table, sort_poles
from twabr_drake.model.plant import ALPHA, INPUT_NAMES, X

# The step of the lab's main job: 1 m and a quarter turn.
DEFAULT_REFERENCE = (1.0, math.pi / 2)
DEFAULT_DURATION = 10.0  # s
STEP_OUTPUTS = {"x": X, "alpha": ALPHA}


@dataclasses.dataclass
class Analysis:
    """What :func:`analyze` found.

    report : the JSON of ``twabr analyze --json``.
    loop : the loop broken at the plant input (margins.Loop).
    state_feedback, observer, full_loop : pole tables (observer None without one).
    open_loop_z : eig(A_d). t : sample times of the steps, s.
    linear_step : (2, k) x (m) and alpha (rad) of the linear closed loop.
    nonlinear_step, nonlinear_t : the same of the nonlinear plant, or None.
    channels : margins.ChannelMargins per wheel. disk : margins.DiskMargin.
    """

    report: dict
    loop: Loop
    state_feedback: PoleTable
    observer: PoleTable | None
    full_loop: PoleTable
    open_loop_z: np.ndarray
    t: np.ndarray
    linear_step: np.ndarray  # (2, k): x, alpha
    nonlinear_step: np.ndarray | None  # (2, k'), on nonlinear_t
    nonlinear_t: np.ndarray | None
    channels: list
    disk: DiskMargin


def _controller(d, C):
    """(controller tuple for margins.loop_at_plant_input, B_cr, D_cr): the reference enters as
    u = ... + D_cr r and, with an observer, xi(k+1) = ... + B_cr r."""
    n = d.A_d.shape[0]
    K_i = d.K_i
    if K_i is not None:
        if d.L is not None:
            raise InputError("analyze covers lqi on the full state only (not with --observer)")
        # LQI: xi(k+1) = xi(k) + Ts (r - C_t x), u = -(K_i xi + K x) + N r
        C_t = d.model.C_track
        m = C_t.shape[0]
        return (np.eye(m), -d.Ts * C_t, np.asarray(K_i), d.K, np.eye(n)), d.Ts * np.eye(m), d.N
    if d.L is None:
        return state_feedback(d.K, n), np.zeros((0, d.N.shape[1])), d.N
    return observer_feedback(d.A_d, d.B_d, d.K, d.L, C), d.B_d @ d.N, d.N


def design_loop(d, C=None) -> Loop:
    """The loop of a ``Design`` broken at the plant input (as :func:`analyze` breaks it);
    ``C``: the observer's measured outputs (default [x, alpha, theta])."""
    C = output_matrix() if C is None else np.asarray(C, dtype=float)
    controller, _, _ = _controller(d, C)
    return loop_at_plant_input(d.A_d, d.B_d, controller, d.Ts)


def linear_reference_response(loop: Loop, B_ref, reference, samples: int) -> np.ndarray:
    """Closed-loop states s(k), k = 0..samples, from rest for the constant reference: (n, samples + 1)."""
    F = loop.closed_loop()
    b = B_ref @ np.asarray(reference, dtype=float)
    s = np.zeros((F.shape[0], samples + 1))
    for k in range(samples):
        s[:, k + 1] = F @ s[:, k] + b
    return s


SETTLING_THRESHOLD = 0.02  # python-control's step_info defaults
RISE_TIME_LIMITS = (0.1, 0.9)


def step_info(t, y, target):
    """python-control's ``step_info`` of one response from rest, for time series (its
    computation, without importing python-control; ``tests/test_analyze.py`` checks the two
    agree); None for a zero step or a response that never reaches 90 % of it (no rise
    time: too short a run, or a fall).

    Keys: RiseTime, SettlingTime (s; 10-90 %, 2 % band of ``target``), SettlingMin,
    SettlingMax, Overshoot, Undershoot (%), Peak, PeakTime, SteadyStateValue (= target).
    """
    y = np.asarray(y, dtype=float)
    t = np.asarray(t, dtype=float)
    if abs(target) < 1e-12 or not np.all(np.isfinite(y)) or not np.any(y / target >= 0.9):
        return None
    sign = np.sign(target)
    lower = np.nonzero(sign * (y - RISE_TIME_LIMITS[0] * target) >= 0)[0][0]
    upper = np.nonzero(sign * (y - RISE_TIME_LIMITS[1] * target) >= 0)[0][0]
    outside = np.nonzero(np.abs(y / target - 1) >= SETTLING_THRESHOLD)[0]
    settled = 0 if outside.size == 0 else outside[-1] + 1
    beyond = np.abs((sign * y).max()) - np.abs(target)
    lowest = y[(sign * y).argmin()]
    peak = np.abs(y).argmax()
    return {
        "RiseTime": float(t[upper] - t[lower]),
        "SettlingTime": float(t[settled]) if settled < len(t) else math.nan,
        "SettlingMin": float(min(y[upper:].min(), target)),
        "SettlingMax": float(max(y[upper:].max(), target)),
        "Overshoot": float(np.abs(100.0 * beyond / target)) if beyond > 0 else 0.0,
        "Undershoot": float(-100.0 * lowest / target) if sign * lowest < 0 else 0.0,
        "Peak": float(np.abs(y[peak])),
        "PeakTime": float(t[peak]),
        "SteadyStateValue": float(target),
    }


def _table_json(table: PoleTable | None, prefix: str) -> dict:
    if table is None:
        return {f"{prefix}_z": [], f"{prefix}_s": [], f"{prefix}_damping": [], f"{prefix}_natural_frequency": []}
    return {f"{prefix}_z": as_pairs(table.z), f"{prefix}_s": as_pairs(table.s),
            f"{prefix}_damping": table.damping.tolist(),
            f"{prefix}_natural_frequency": table.natural_frequency.tolist()}


def analyze(d, A, C=None, reference=DEFAULT_REFERENCE, duration: float = DEFAULT_DURATION,
            nonlinear=None) -> Analysis:
    """Analyze a designed loop.

    Parameters
    ----------
    d : Design
        A_d, B_d, Ts, K, N and L (None: state feedback), as
        :func:`twabr_drake.simulation.closed_loop.design` returns. MPC is
        analyzed through its unconstrained solution, the LQR with its weights.
    A : (n, n) array
        The continuous model, for the open-loop poles (1/s).
    C : (p, n) array, optional
        The observer's measured outputs (default [x, alpha, theta]).
    reference : (x_r m, alpha_r rad)
        The step of the linear responses.
    duration : float
        Length of the step responses, s.
    nonlinear : (t, state, fell), optional
        The nonlinear plant's response to the same step (times s, (6, k) states,
        whether it fell), shown beside the linear one.
    """
    if not np.isfinite(duration) or duration <= 0:
        raise InputError(f"duration must be > 0 s, got {duration!r}")
    C = output_matrix() if C is None else np.asarray(C, dtype=float)
    controller, B_cr, D_cr = _controller(d, C)
    loop = loop_at_plant_input(d.A_d, d.B_d, controller, d.Ts)

    full = pole_table(np.linalg.eigvals(loop.closed_loop()), d.Ts)
    # the state feedback's poles: with LQI's integrator, the whole loop's
    feedback = full if d.K_i is not None else pole_table(np.linalg.eigvals(d.A_d - d.B_d @ d.K),
                                                                            d.Ts)
    observer = None if d.L is None else pole_table(np.linalg.eigvals(d.A_d - d.L @ C), d.Ts)
    ctrb, obsv = controllability(d.A_d, d.B_d), observability(d.A_d, C)

    disk = disk_margin(loop)
    channels = [channel_margins(loop.channel(i)) for i in range(loop.num_inputs)]
    delay = delay_margin_samples(loop)

    samples = int(round(duration / d.Ts))
    t = np.arange(samples + 1) * d.Ts
    B_ref = np.vstack([d.B_d @ D_cr, B_cr])
    linear = linear_reference_response(loop, B_ref, reference, samples)[[X, ALPHA]]
    info = {"linear": {name: step_info(t, linear[j], reference[j]) for j, name in enumerate(STEP_OUTPUTS)}}
    nl_t = nl = None
    if nonlinear is not None:
        nl_t, state, fell = nonlinear
        nl = np.asarray(state)[[X, ALPHA]]
        info["nonlinear"] = {name: None if fell else step_info(nl_t, nl[j], reference[j])
                             for j, name in enumerate(STEP_OUTPUTS)}
        info["nonlinear_fell"] = bool(fell)

    report = {
        "observed": d.L is not None, "Ts": d.Ts,
        "input_names": list(getattr(d.model, "input_names", INPUT_NAMES)),
        "command_unit": getattr(d.model, "command_unit", "N m"), "reference": [float(r) for r in reference],
        "open_loop_poles": as_pairs(sort_poles(np.linalg.eigvals(A))),
        "closed_loop_poles_z": as_pairs(feedback.z), "closed_loop_poles_s": as_pairs(feedback.s),
        "damping": feedback.damping.tolist(), "natural_frequency": feedback.natural_frequency.tolist(),
        **_table_json(observer, "observer_poles"),
        **_table_json(full, "loop_poles"),
        "controllable": ctrb.full_rank, "controllability_rank": ctrb.rank,
        "controllability_condition": ctrb.condition_number,
        "observable": obsv.full_rank, "observability_rank": obsv.rank,
        "observability_condition": obsv.condition_number,
        "disk_margin_alpha": disk.alpha, "disk_margin_gain_range": list(disk.gain_range),
        "disk_margin_gain_db": list(disk.gain_db), "disk_margin_phase_deg": disk.phase_deg,
        "disk_margin_frequency": disk.frequency,
        "gain_margins_db": [list(c.gain_db) for c in channels],
        "gain_margin_ranges": [list(c.gain_range) for c in channels],
        "phase_margins_deg": [c.phase_deg for c in channels],
        "crossover_frequencies": [list(c.crossover) for c in channels],
        "delay_margin_samples": delay, "delay_margin_s": delay * d.Ts,
        "delay_margin_capped": delay >= MAX_DELAY_SAMPLES,
        "step_info": info,
        "K": d.K.tolist(), "N": d.N.tolist(), "L": None if d.L is None else d.L.tolist(),
        "K_i": None if d.K_i is None else np.asarray(d.K_i).tolist(),
    }
    return Analysis(report, loop, feedback, observer, full, np.linalg.eigvals(d.A_d), t, linear, nl, nl_t,
                    channels, disk)
