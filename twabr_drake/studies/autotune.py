"""``design --auto``: the fastest design that performs a maneuver on the nonlinear plant.

One knob per controller, its registry entry's: ``tune(options, scale)`` turns
it (pole placement scales its slowest poles, the weight-based controllers their
position and heading weights; see each controller's ``tuning`` module), and
``candidates(params, options, fixed)`` gives the bases it is turned from (the
observer's speeds, the heading's weights, LQI's feedforwards) and the scales.
Each candidate is checked by simulating the maneuver from rest at ``theta0`` on
the nonlinear plant: it must pass the reference check of ``twabr simulate``
(nominal peak torque within the limit, tilt within half the tilt limit; a
controller that keeps the limit itself: tilt only), not fall, settle, end within
1 mm and 1 mrad, and never command beyond the torque limit (unless it keeps the
limit itself). The scales are tried on a grid, then refined by bisection between
the fastest that passed and the next; among those that pass, the one that settles
first wins; the report says why the next faster candidate failed.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import dataclasses

import numpy as np

from twabr_drake.controllers.options import LoopOptions
from twabr_drake.model.params import RobotParams
from twabr_drake.model.settings import DEFAULT_TILT_LIMIT

REFINEMENTS = 4  # bisection steps between the fastest passing scale and the next
FINAL_ERROR = (1e-3, 1e-3)  # m, rad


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
    return options.spec.tune(options, scale)


def evaluate(params: RobotParams, options: LoopOptions, maneuver, theta0: float, duration: float,
             tilt_limit=DEFAULT_TILT_LIMIT):
    """(ok, reason, metrics) of one candidate."""
    from twabr_drake.controllers.design import design
    from twabr_drake.controllers.reference_shaping import InfeasibleStep
    from twabr_drake.simulation.closed_loop import simulate_closed_loop
    from twabr_drake.simulation.reference_plan import plan_loop_reference

    spec = options.spec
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
    def family(c):
        spec = c.options.spec
        return ((spec.family(c.options) if spec.family else ()),
                tuple(np.round(np.asarray(c.options.observer_poles, dtype=complex), 9)))
    return family(a) == family(b)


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
             scales=None, tilt_limit: float = DEFAULT_TILT_LIMIT, fixed=()) -> AutoResult:
    """Search the scales of each base the controller's ``candidates`` give;
    ``fixed``: settings fields the user fixed (not varied by the bases). The
    passing candidate that settles first wins."""
    spec = options.spec
    bases, default_scales = spec.candidates(params, options, tuple(fixed))
    scales = default_scales if scales is None else scales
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
