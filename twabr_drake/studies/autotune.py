"""``design --auto``: the fastest design that performs a maneuver on the nonlinear plant.

One knob per controller (its registry entry's ``tuning``): pole placement
scales its four slowest poles (the drive and turn modes) by c. Its two fastest
poles (the balance) are the two fastest of the requested ones and the open
loop's stable poles (a fast stable mode, like the NXTway-GS's motors at -95 and
-255 1/s, is left where it is: moving it costs gain); with an observer, its
poles are tried at 1, 2 and 4 times their requested speed. LQR, LQI and MPC
scale the weights of the position and heading (x, alpha) and the LQI integral
weights Q_i by c and those of their rates (v, alpha_dot) by sqrt(c), so the drive
and turn modes keep their damping, with the balance weights and R fixed; LQR and
LQI also try the heading's weights at 1, 0.3 and 0.1 times the position's, and LQI
both its reference feedforwards (the lab's N, and none: the reference through the
integrator only, which puts no torque kick at the step). Each candidate is
checked by simulating the maneuver from rest at ``theta0`` on the nonlinear
plant: it must pass the reference check of ``twabr simulate`` (nominal peak
torque within the limit, tilt within half the tilt limit; MPC: tilt only), not fall, settle, end within 1 mm and
1 mrad, and never command beyond the torque limit (MPC may: it keeps the limit
itself). The scales are tried on a grid, then refined by bisection between the
fastest that passed and the next; among those that pass, the one that settles
first wins; the report says why the next faster candidate failed.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses

import numpy as np

from twabr_drake.controllers.lqr import DEFAULT_Q
from twabr_drake.controllers.options import FEEDFORWARDS, LoopOptions
from twabr_drake.controllers.registry import get_controller
from twabr_drake.model.params import RobotParams
from twabr_drake.model.settings import DEFAULT_TILT_LIMIT

SCALES = tuple(np.geomspace(1e-4, 10.0, 26))  # candidates of c, a factor 1.58 apart
# the slow poles stay slower than the balance poles; 1: the requested poles themselves are a candidate
POLE_SCALES = tuple(sorted({*np.geomspace(0.1, 2.5, 15).tolist(), 1.0}))
TUNED_POLES = 4  # the slowest poles, scaled
OBSERVER_SPEEDS = (1.0, 2.0, 4.0)  # observer poles tried at these multiples of the requested ones
POSITION_STATES = [0, 2]  # x, alpha
RATE_STATES = [1, 3]  # v, alpha_dot
HEADING_RATIOS = (1.0, 0.3, 0.1)  # heading-to-position weight ratios tried for lqr and lqi
REFINEMENTS = 4  # bisection steps between the fastest passing scale and the next
FINAL_ERROR = (1e-3, 1e-3)  # m, rad
SAME_POLE = 1e-3  # relative distance within which a requested pole is an open-loop pole


@dataclasses.dataclass
class Candidate:
    scale: float
    options: LoopOptions
    ok: bool
    reason: str  # why it failed ("" if it passed)
    metrics: dict | None


@dataclasses.dataclass
class AutoResult:
    best: Candidate
    limited_by: str  # why the next faster candidate was not taken
    tried: list


def scaled_options(options: LoopOptions, scale: float) -> LoopOptions:
    """The design knob of ``options.controller`` turned to ``scale``."""
    if get_controller(options.controller).tuning == "poles":
        poles = sorted(options.poles, key=lambda p: abs(np.real(p)))
        return dataclasses.replace(options, poles=tuple(scale * p for p in poles[:TUNED_POLES]) + tuple(poles[TUNED_POLES:]))
    from twabr_drake.controllers.lqi import DEFAULT_Q_I

    mpc = dict(options.mpc)
    Q = np.array(mpc.get("Q", DEFAULT_Q), dtype=float)
    # position and heading weights by c, their rates' by sqrt(c): the drive and turn modes keep
    # their damping (as for a double integrator); the balance weights (theta, theta_dot) stay
    Q[POSITION_STATES, POSITION_STATES] *= scale
    Q[RATE_STATES, RATE_STATES] *= np.sqrt(scale)
    mpc["Q"] = Q
    Q_i = scale * np.asarray(DEFAULT_Q_I if options.Q_i is None else options.Q_i)
    return dataclasses.replace(options, mpc=mpc, Q_i=Q_i)


def evaluate(params: RobotParams, options: LoopOptions, maneuver, theta0: float, duration: float,
             tilt_limit=DEFAULT_TILT_LIMIT):
    """(ok, reason, metrics) of one candidate."""
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.reference_shaping import InfeasibleStep
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.simulation.reference_plan import plan_loop_reference

    spec = get_controller(options.controller)
    try:
        gains = design(params, options)
    except (ValueError, RuntimeError) as err:  # a pole placement the gains cannot reach
        return False, f"no design ({err})", None
    try:
        plan_loop_reference(params, options, maneuver, tilt_limit, gains=gains)
    except InfeasibleStep as err:
        return False, f"the reference check: {err.reason}", None
    except ValueError as err:  # e.g. a loop the nominal model says is unstable
        return False, f"the reference check: {err}", None
    run = simulate_closed_loop(params, options, theta0, maneuver, duration, gains=gains)
    m = run.metrics
    if m["fell"]:
        return False, f"the robot falls at t = {m['t_final']:.2f} s", m
    if not spec.saturation_allowed and m["saturated_fraction"] > 0:
        return False, f"the torque limit: {100 * m['saturated_fraction']:.1f} % of samples saturate", m
    if m["settling_time"] is None:
        return False, f"no settling within {duration:g} s", m
    error = np.abs(m["final_error"][:2])
    if np.any(error > FINAL_ERROR):
        return False, f"final error {error[0] * 1e3:.2f} mm, {error[1] * 1e3:.2f} mrad", m
    return True, "", m


def pole_base(params: RobotParams, options: LoopOptions) -> LoopOptions:
    """The poles ``--auto`` starts from (see the module docstring)."""
    from twabr_drake.analysis.linearize import linearize

    A, _ = linearize(params, "upright", options.rotor)
    stable = [float(np.real(p)) for p in np.linalg.eigvals(A) if np.real(p) < -1e-9 and abs(np.imag(p)) < 1e-9]
    poles = sorted(options.poles, key=lambda p: abs(np.real(p)))
    # a requested pole at an open-loop pole (a file's rounded motor mode) is that mode, not another one
    requested = [p for p in poles[TUNED_POLES:] if not any(abs(p - q) <= SAME_POLE * abs(q) for q in stable)]
    fast = sorted(requested + stable, key=lambda p: -abs(np.real(p)))[:len(poles) - TUNED_POLES]
    return dataclasses.replace(options, poles=tuple(poles[:TUNED_POLES]) + tuple(sorted(fast, key=abs)))


def heading_weighted(options: LoopOptions, ratio: float) -> LoopOptions:
    """The heading's weights (alpha, alpha_dot by sqrt, and its Q_i) times ``ratio``
    against the position's: a turn then asks less torque of an LQR for its speed."""
    from twabr_drake.controllers.lqi import DEFAULT_Q_I

    Q = np.array(options.mpc.get("Q", DEFAULT_Q), dtype=float)
    Q[2, 2] *= ratio
    Q[3, 3] *= np.sqrt(ratio)
    Q_i = np.array(DEFAULT_Q_I if options.Q_i is None else options.Q_i, dtype=float)
    Q_i[1, 1] *= ratio
    return dataclasses.replace(options, mpc={**options.mpc, "Q": Q}, Q_i=Q_i)


def _search(params, options, maneuver, theta0, duration, tilt_limit, scales):
    tried = []

    def run(c):
        candidate_options = scaled_options(options, c)
        ok, reason, metrics = evaluate(params, candidate_options, maneuver, theta0, duration, tilt_limit)
        tried.append(Candidate(float(c), candidate_options, ok, reason, metrics))
        return tried[-1]

    grid = [run(c) for c in sorted(scales)]
    passed = [i for i, t in enumerate(grid) if t.ok]
    if passed and passed[-1] + 1 < len(grid):
        lo, hi = grid[passed[-1]].scale, grid[passed[-1] + 1].scale
        for _ in range(REFINEMENTS):
            mid = float(np.sqrt(lo * hi))
            if run(mid).ok:
                lo = mid
            else:
                hi = mid
    return tried


def _same_family(a: Candidate, b: Candidate) -> bool:
    """Candidates of the same base (the scale being the only difference)."""
    qa, qb = (np.asarray(c.options.mpc.get("Q", DEFAULT_Q), dtype=float) for c in (a, b))
    return bool(np.isclose(qa[2, 2] / qa[0, 0], qb[2, 2] / qb[0, 0])) and \
        a.options.feedforward == b.options.feedforward and a.options.observer_poles == b.options.observer_poles


def failure_summary(tried) -> str:
    """The candidates' reasons, one per kind (numbers aside), each as the gentlest
    candidate (smallest scale) gave it, with how many failed so."""
    import re

    kinds = {}
    for t in sorted(tried, key=lambda t: t.scale):
        kinds.setdefault(re.sub(r"[-+]?\d[\d.e+-]*", "#", t.reason), []).append(t)
    return "; ".join(f"{group[0].reason} (scale {group[0].scale:.3g}; {len(group)} of {len(tried)} candidates)"
                     for group in sorted(kinds.values(), key=len, reverse=True))


def autotune(params: RobotParams, options: LoopOptions, maneuver, theta0: float = 0.0, duration: float = 10.0,
             scales=None, tilt_limit: float = DEFAULT_TILT_LIMIT, feedforwards=FEEDFORWARDS) -> AutoResult:
    """Search the scales (and, for observer-based pole placement, the observer's
    speed; for LQR and LQI, the heading's weight; for LQI, ``feedforwards``);
    the passing candidate that settles first wins."""
    bases = [options]
    if get_controller(options.controller).tuning == "poles":
        options = pole_base(params, options)
        bases = [options]
        if options.observed:
            bases = [dataclasses.replace(options, observer_poles=tuple(k * np.asarray(options.observer_poles)))
                     for k in OBSERVER_SPEEDS]
        scales = POLE_SCALES if scales is None else scales
    elif not get_controller(options.controller).saturation_allowed:
        bases = [heading_weighted(options, ratio) for ratio in HEADING_RATIOS]
        if get_controller(options.controller).feedforward_choice:
            bases = [dataclasses.replace(b, feedforward=f) for f in feedforwards for b in bases]
    scales = SCALES if scales is None else scales
    tried = [t for base in bases for t in _search(params, base, maneuver, theta0, duration, tilt_limit, scales)]
    passed = [t for t in tried if t.ok]
    if not passed:
        raise InputError(f"design --auto: no {options.controller} design of the scales {min(scales):.3g}-"
                         f"{max(scales):.3g} performs the maneuver: {failure_summary(tried)}")
    best = min(passed, key=lambda t: (t.metrics["settling_time"], -t.scale))
    same_base = [t for t in tried if _same_family(t, best)]
    faster = sorted((t for t in same_base if t.scale > best.scale and not t.ok), key=lambda t: t.scale)
    limited_by = faster[0].reason if faster else "slower settling of the faster designs"
    return AutoResult(best, limited_by, tried)
