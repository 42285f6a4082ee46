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
limit itself). Robustness is part of a design (:mod:`twabr_drake.analysis.floors`):
a candidate's delay margin and disk margin must reach the floors (checked before it
is simulated) and its overshoot of the distance step stay within the limit. The
scales are tried on a grid, then refined by bisection between the fastest that
passed and the next (if none passed: between two neighbours of which one failed a
floor and the other for another reason, a window the grid may have stepped over); among those that pass, the one that settles first wins; the
report says why the next faster candidate failed (a floor, say). A controller's
``tiers`` (the weight-based ones: R at 1, 4, 16 and 64 times its default, unless
fixed) are ever more robust starting points, each searched so; the passing
candidate that settles first, of any tier, wins (a controller that keeps the torque
limit itself, MPC, stops at the first tier with a passing candidate: a larger R buys
it no room before the limit). A controller's ``fallback_tiers`` (LQI: the R tiers with a
ten times faster integrator) are searched only when no candidate of its tiers passes.

With a delay-margin floor of at least one sample, a passing candidate must also pass
the delay check: the same maneuver with one sample of actuation delay (the loop
``simulate --delay`` runs) must settle, within the final error, without a fall. The
margins are the linear law's; this is the nonlinear, saturating loop (MPC at its
torque limit) with the delay the floor promises to tolerate.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from twabr_drake.analysis.floors import Floors, design_margins, margin_shortfalls, overshoot_shortfall
from twabr_drake.controllers.design import design
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.controllers.reference_shaping import InfeasibleStep
from twabr_drake.errors import InputError, interrupted
from twabr_drake.model.actuators.config import STEPPER
from twabr_drake.model.params import RobotParams
from twabr_drake.model.settings import DEFAULT_TILT_LIMIT
from twabr_drake.simulation.closed_loop import simulate_closed_loop
from twabr_drake.simulation.reference_plan import plan_loop_reference
from twabr_drake.studies.search_progress import Progress, SearchStopped, quiet

REFINEMENTS = 4  # bisection steps between the fastest passing scale and the next
# Candidates of a controller with a linear law run together on the batch simulator
# (False: one by one on the Python diagram, as before; benchmarks/design_speed.py compares).
USE_BATCH = True
# The tiers' candidates together on the batch simulator: one run per stage for all tiers (False: one
# run per stage and tier, as before; tests/test_batch.py checks both try and choose the same).
TIERS_TOGETHER = True
FINAL_ERROR = (1e-3, 1e-3)  # m, rad


@dataclasses.dataclass
class Candidate:
    scale: float
    options: LoopOptions
    ok: bool
    reason: str  # why it failed ("" if it passed)
    metrics: dict | None
    margins: object = None  # analysis.floors.Margins of its design (None: no design)
    tier: str = ""  # the controller's tier it belongs to ("": none)
    checked: bool = False  # its delay check ran (or the floors ask for none): a passing candidate is accepted


@dataclasses.dataclass
class AutoResult:
    best: Candidate
    limited_by: str  # why the next faster candidate was not taken
    tried: list
    floors: Floors = Floors()
    tier: str = ""  # the tier the best belongs to ("": the options as given)
    tiers_skipped: tuple = ()  # (label, why) of the tiers before it that had no passing candidate
    stopped: str = ""  # the search stopped early: "max-time" or "interrupted" ("": it ran to its end)


def scaled_options(options: LoopOptions, scale: float) -> LoopOptions:
    """The design knob of ``options.controller`` turned to ``scale``."""
    return options.spec.tune(options, scale)


def _prepare(params: RobotParams, options: LoopOptions, maneuver, tilt_limit, floors: Floors = Floors()):
    """(gains, "", margins) of a candidate that passes its design, the margin floors and the
    reference check, else (None, reason, margins)."""
    try:
        gains = design(params, options)
    except (ValueError, RuntimeError) as err:  # a pole placement the gains cannot reach
        return None, f"no design ({_first_line(err)})", None
    margins = design_margins(gains)
    short = margin_shortfalls(margins, floors)
    if short:
        return None, short[0], margins
    try:
        plan_loop_reference(params, options, maneuver, tilt_limit, gains=gains)
    except InfeasibleStep as err:
        return None, f"the reference check: {err.reason}", margins
    except ValueError as err:  # e.g. a loop the nominal model says is unstable
        return None, f"the reference check: {_first_line(err)}", margins
    return gains, "", margins


def _first_line(err, limit: int = 120) -> str:
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _judge(options: LoopOptions, m: dict, duration: float, floors: Floors = Floors()):
    """(ok, reason, metrics) of a candidate's run."""
    if m["fell"]:
        return False, f"the robot falls at t = {m['t_final']:.2f} s", m
    if not options.spec.saturation_allowed and m["saturated_fraction"] > 0:
        return False, f"the torque limit: {100 * m['saturated_fraction']:.1f} % of samples saturate", m
    if m.get("pullout_ratio", 0.0) > 1:
        return False, _pullout_reason(m), m
    if m["settling_time"] is None:
        return False, f"no settling within {duration:g} s", m
    error = np.abs(m["final_error"][:2])
    if np.any(error > FINAL_ERROR):
        return False, f"final error {error[0] * 1e3:.2f} mm, {error[1] * 1e3:.2f} mrad", m
    overshoot = overshoot_shortfall(m.get("overshoot_x"), floors)
    if overshoot:
        return False, overshoot, m
    return True, "", m


def _pullout_reason(m) -> str:
    return (f"the pull-out torque: the wheels need {m['pullout_ratio']:.2f} x the stepper's pull-out torque at "
            "their speed (steps would be lost)")


def evaluate(params: RobotParams, options: LoopOptions, maneuver, theta0: float, duration: float,
             tilt_limit=DEFAULT_TILT_LIMIT, floors: Floors = Floors()):
    """(ok, reason, metrics, margins) of one candidate, simulated on the Python diagram."""
    gains, reason, margins = _prepare(params, options, maneuver, tilt_limit, floors)
    if gains is None:
        return False, reason, None, margins
    run = simulate_closed_loop(params, options, theta0, maneuver, duration, gains=gains)
    return (*_judge(options, run.metrics, duration, floors), margins)


def _batchable(options: LoopOptions, maneuver) -> bool:
    from twabr_drake.studies.batch import runs_on_batch  # start-up: studies.batch loads only for batched runs

    return USE_BATCH and runs_on_batch(options, actuators=True) and not hasattr(maneuver, "value")


def evaluate_many(params: RobotParams, candidates, maneuver, theta0: float, duration: float,
                  tilt_limit=DEFAULT_TILT_LIMIT, floors: Floors = Floors(), progress: Progress | None = None) -> list:
    """:func:`evaluate` of each candidate (LoopOptions that differ in their settings only):
    the runs of a controller with a linear law together on the batch simulator
    (:mod:`twabr_drake.studies.batch`), the others one by one. ``progress`` counts them (and
    stops the search at its deadline)."""
    progress = progress or quiet()
    progress.expect(len(candidates))
    if not candidates or not _batchable(candidates[0], maneuver):
        out = []
        for c in candidates:
            progress.check()
            out.append(evaluate(params, c, maneuver, theta0, duration, tilt_limit, floors))
            progress.advance(1)
        return out
    from twabr_drake.studies.batch import simulate_batch  # start-up: studies.batch loads only for batched runs

    prepared = [_prepare(params, c, maneuver, tilt_limit, floors) for c in candidates]
    out = [(False, reason, None, margins) for _, reason, margins in prepared]
    runnable = [i for i, (gains, _, _) in enumerate(prepared) if gains is not None]
    progress.advance(len(candidates) - len(runnable))
    if runnable:
        first = candidates[runnable[0]]
        if not np.isfinite(theta0) or abs(theta0) >= np.pi / 2:
            raise InputError(f"theta0 must be within (-pi/2, pi/2) rad, got {theta0!r}")
        per_step = len(runnable) / max(1, int(np.floor(duration / prepared[runnable[0]][0].Ts + 1e-9)))
        counted = [0.0]

        def on_step():
            counted[0] += per_step
            progress.advance(per_step)
        run = simulate_batch([params] * len(runnable), [prepared[i][0] for i in runnable], theta0=theta0,
                             reference=maneuver, duration=duration, noise=first.noise, delay=first.delay,
                             seeds=first.seed, observed=first.observed, rotor=first.rotor, keep_logs=False,
                             on_step=on_step, actuator=first.actuator)
        progress.advance(max(0.0, len(runnable) - counted[0]))  # the runs that ended early (all fell)
        for i, m in zip(runnable, run.metrics):
            out[i] = (*_judge(candidates[i], m, duration, floors), prepared[i][2])
    return out


def _delay_check(params, passed, maneuver, theta0, duration, tilt_limit, floors: Floors, progress=None):
    """Fail (in place) the ``passed`` candidates whose maneuver with one sample of actuation
    delay does not settle; the fastest first. Candidates on the batch simulator are checked
    together; the others one by one until one survives (the slower ones are not needed:
    the fastest survivor wins)."""
    if floors.min_delay_margin < 1 or not passed:
        for t in passed:
            t.checked = True
        return
    order = sorted(passed, key=lambda t: (t.metrics["settling_time"], -t.scale))
    delayed = [dataclasses.replace(t.options, delay=True) for t in order]
    batch = _batchable(delayed[0], maneuver)
    for start in range(0, len(order), len(order) if batch else 1):
        chunk = range(start, len(order) if batch else start + 1)
        results = evaluate_many(params, [delayed[i] for i in chunk], maneuver, theta0, duration, tilt_limit, Floors(),
                                progress)
        for i, (_, reason, m, _) in zip(chunk, results):
            why = _delayed_failure(m, reason, duration)
            order[i].checked = True
            if why:
                order[i].ok, order[i].reason = False, f"the delay check: with one sample of delay {why}"
        if not batch and order[start].ok:
            return


def _delayed_failure(m, reason, duration) -> str:
    """Why a run with the delay does not count as settled ("" if it does): saturation is allowed."""
    if m is None:
        return reason
    if m["fell"]:
        return f"the robot falls at t = {m['t_final']:.2f} s"
    if m.get("pullout_ratio", 0.0) > 1:
        return _pullout_reason(m)
    if m["settling_time"] is None:
        return f"it does not settle within {duration:g} s"
    error = np.abs(m["final_error"][:2])
    if np.any(error > FINAL_ERROR):
        return f"it ends {error[0] * 1e3:.2f} mm, {error[1] * 1e3:.2f} mrad off"
    return ""


def _search_all(params, bases, maneuver, theta0, duration, tilt_limit, scales, floors=Floors(), tier="",
                progress=None):
    """Every base's grid of scales, then its refinement by bisection between the fastest
    scale that passed and the next. Returns the tried candidates, base by base: each grid,
    then the scales its bisection tried. ``scales`` and ``tier``: one for all bases, or a
    list with one per base (the bases of several tiers searched together).

    On the batch simulator the candidates of all bases run together: first the grids, then
    every scale any bisection could try (the tree of ``REFINEMENTS`` levels of geometric
    midpoints, each computed as the bisection computes it), after which each bisection is
    replayed on those results: it tries, in order, the very scales it would have tried one
    by one, and only those are reported."""
    per_base = lambda value: list(value) if isinstance(value, list) else [value] * len(bases)  # noqa: E731
    scales, tiers = per_base(scales), per_base(tier)

    def evaluate_pairs(pairs):
        options = [scaled_options(bases[b], c) for b, c in pairs]
        results = evaluate_many(params, options, maneuver, theta0, duration, tilt_limit, floors, progress)
        done = [Candidate(float(c), o, ok, reason, metrics, margins, tiers[b])
                for (b, c), o, (ok, reason, metrics, margins) in zip(pairs, options, results)]
        if progress is not None:
            progress.done.extend(done)
        return done

    tried = [[] for _ in bases]
    grid_pairs = [(b, c) for b in range(len(bases)) for c in sorted(scales[b])]
    for (b, _), t in zip(grid_pairs, evaluate_pairs(grid_pairs)):
        tried[b].append(t)
    brackets, lower_kind = {}, {}
    for b in range(len(bases)):
        passed = [i for i, t in enumerate(tried[b]) if t.ok]
        if passed and passed[-1] + 1 < len(tried[b]):
            brackets[b] = (tried[b][passed[-1]].scale, tried[b][passed[-1] + 1].scale)
        elif not passed:  # none passed: a window the grid may have stepped over
            pairs = list(zip(tried[b], tried[b][1:]))
            # between a floor and another reason, or else between too slow and too fast (the last such pair)
            window = [(lo_t, hi_t) for lo_t, hi_t in pairs if _kind(lo_t) != _kind(hi_t) and
                      any("margin floor" in k for k in (_kind(lo_t), _kind(hi_t)))][:1] or \
                [(lo_t, hi_t) for lo_t, hi_t in pairs if _kind(lo_t) == TOO_SLOW != _kind(hi_t)][-1:]
            for lo_t, hi_t in window:
                brackets[b], lower_kind[b] = (lo_t.scale, hi_t.scale), _kind(lo_t)

    def move(b, t, lo, hi):
        """The bracket after trying t: up if it passed or failed as the lower end did, else down."""
        return (t.scale, hi) if t.ok or (b in lower_kind and _kind(t) == lower_kind[b]) else (lo, t.scale)
    if not brackets:
        return [t for per_base in tried for t in per_base]
    if _batchable(bases[0], maneuver):
        tree = {}

        def midpoints(b, lo, hi, depth):
            mid = float(np.sqrt(lo * hi))
            tree[(b, lo, hi)] = mid
            if depth > 1:
                midpoints(b, lo, mid, depth - 1)
                midpoints(b, mid, hi, depth - 1)

        for b, (lo, hi) in brackets.items():
            midpoints(b, lo, hi, REFINEMENTS)
        keys = list(tree)
        results = dict(zip(keys, evaluate_pairs([(key[0], tree[key]) for key in keys])))
        for b, (lo, hi) in brackets.items():
            for _ in range(REFINEMENTS):
                t = results[(b, lo, hi)]
                tried[b].append(t)
                lo, hi = move(b, t, lo, hi)
        return [t for per_base in tried for t in per_base]
    for b, (lo, hi) in brackets.items():  # one by one
        for _ in range(REFINEMENTS):
            mid = float(np.sqrt(lo * hi))
            t = evaluate_pairs([(b, mid)])[0]
            tried[b].append(t)
            lo, hi = move(b, t, lo, hi)
    return [t for per_base in tried for t in per_base]


TOO_SLOW = "too slow"  # the kind of "no settling within ..." and "final error ...": the run ends before it settles


def _kind(t: Candidate) -> str:
    """A failure's kind: its reason up to the first colon, numbers aside ("ok" if it passed;
    ``TOO_SLOW`` for a run that ends before it settles)."""
    if t.ok:
        return "ok"
    if t.reason.startswith(("no settling within", "final error")):
        return TOO_SLOW
    return re.sub(r"[-+]?\d[\d.e+-]*", "#", t.reason.split(":")[0])


def same_family(a: Candidate, b: Candidate) -> bool:
    """Candidates of the same base (the scale being the only difference)."""
    def family(c):
        spec = c.options.spec
        return ((spec.family(c.options) if spec.family else ()),
                tuple(np.round(np.asarray(c.options.observer_poles, dtype=complex), 9)))
    return family(a) == family(b)


def failure_summary(tried, kinds_shown: int = 3, reason_chars: int = 110) -> str:
    """The candidates' reasons, one per kind (numbers aside), the most frequent first, each
    as the gentlest candidate (smallest scale) gave it (cut to ``reason_chars``), with how
    many failed so: at most ``kinds_shown`` kinds."""
    kinds = {}
    for t in sorted(tried, key=lambda t: t.scale):
        kinds.setdefault(re.sub(r"[-+]?\d[\d.e+-]*", "#", t.reason), []).append(t)
    groups = sorted(kinds.values(), key=len, reverse=True)

    def cut(text):
        return text if len(text) <= reason_chars else text[:reason_chars - 3].rstrip() + "..."
    text = "; ".join(f"{cut(group[0].reason)} (scale {group[0].scale:.3g}; {len(group)} of {len(tried)} candidates)"
                     for group in groups[:kinds_shown])
    return text + (f"; {len(groups) - kinds_shown} other reasons" if len(groups) > kinds_shown else "")


def _kinds(tried) -> list:
    """The candidates grouped by reason (numbers aside), the most frequent first."""
    kinds = {}
    for t in sorted(tried, key=lambda t: t.scale):
        kinds.setdefault(re.sub(r"[-+]?\d[\d.e+-]*", "#", t.reason), []).append(t)
    return sorted(kinds.values(), key=len, reverse=True)


def _advice(reason: str) -> str:
    """What to try when no candidate passes, from the most frequent reason."""
    if "margin floor" in reason:
        return ("Try a smaller step, larger --R weights (a gentler balance), or lower floors "
                "(--min-delay-margin, --min-disk-margin)")
    if "overshoot limit" in reason:
        return "Try a smaller step or a higher --max-overshoot"
    if "reference check" in reason or "torque limit" in reason:
        return "Try a smaller step (simulate and run shape a large one: --shape-reference)"
    return "Try a smaller step or a longer --duration"


def no_design_message(controller: str, tried, maneuver, tiers) -> str:
    """The one short line of a failed ``--auto``: the most frequent reason with its numbers, the
    next ones by name, and what to try."""
    groups = _kinds(tried)
    first = groups[0][0].reason
    first = first if len(first) <= 100 else first[:97].rstrip() + "..."
    labels = {}
    for g in groups[1:]:
        label = g[0].reason.split(":")[0]
        labels[label] = labels.get(label, 0) + len(g)
    others = ", ".join(f"{label} ({n})" for label, n in sorted(labels.items(), key=lambda kv: -kv[1])[:2])
    scales = sorted(t.scale for t in tried)
    where = f", {tiers[0][0]} to {tiers[-1][0]}" if len(tiers) > 1 else ""
    advice = _advice(first)
    slow = sum(1 for t in tried if _kind(t) == TOO_SLOW)
    if slow and "longer --duration" not in advice:  # the gentler ones may settle in a longer run
        advice += f", or a longer --duration ({slow} not settled)"
    return (f"design --auto: none of {len(tried)} {controller} candidates (scales {scales[0]:.3g}-{scales[-1]:.3g}"
            f"{where}) performs the step {[float(v) for v in maneuver]} within the floors; most fail {first} "
            f"({len(groups[0])}){f', then {others}' if others else ''}. {advice}")


def autotune(params: RobotParams, options: LoopOptions, maneuver, theta0: float = 0.0, duration: float = 10.0,
             scales=None, tilt_limit: float = DEFAULT_TILT_LIMIT, fixed=(), floors: Floors = Floors(),
             progress: Progress | None = None) -> AutoResult:
    """Search the scales of each base the controller's ``candidates`` give;
    ``fixed``: settings fields the user fixed (not varied by the bases). The
    passing candidate that settles first wins. ``floors``: the robustness floors
    (:class:`twabr_drake.analysis.floors.Floors`). Every tier of the controller's
    ``tiers`` is searched.

    ``progress`` (:class:`~twabr_drake.studies.search_progress.Progress`) shows the search and
    holds its deadline: stopped by it (or Ctrl-C), the result is the best accepted candidate so far
    (``AutoResult.stopped`` says why), or :class:`SearchIncomplete` when none was accepted yet.
    """
    spec = options.spec
    tiers = spec.tiers(options, tuple(fixed)) if spec.tiers else [("", options)]
    tried, skipped = [], []
    progress = progress or quiet()

    def plan(tiers):
        """(label, bases, scales) of each tier."""
        out = []
        for label, tier_options in tiers:
            bases, default_scales = spec.candidates(params, tier_options, tuple(fixed))
            out.append((label, bases, default_scales if scales is None else scales))
        return out

    def search(tiers):
        plans = plan(tiers)
        if TIERS_TOGETHER and not spec.saturation_allowed and _batchable(options, maneuver):
            # every tier is searched: their candidates run together on the batch (one run per stage, not
            # one per stage and tier; a sample's numbers do not depend on its batch)
            labels = [label for label, bases, _ in plans for _ in bases]
            these = _search_all(params, [b for _, bases, _ in plans for b in bases], maneuver, theta0, duration,
                                tilt_limit, [s for _, bases, s in plans for _ in bases], floors, labels, progress)
            _delay_check(params, [t for t in these if t.ok], maneuver, theta0, duration, tilt_limit, floors, progress)
            tried.extend(these)
            for label, _, _ in plans:
                mine = [t for t in these if t.tier == label]
                if not any(t.ok for t in mine):
                    skipped.append((label, failure_summary(mine, 1)))
            return
        for label, bases, tier_scales in plans:
            these = _search_all(params, bases, maneuver, theta0, duration, tilt_limit, tier_scales, floors, label,
                                progress)
            _delay_check(params, [t for t in these if t.ok], maneuver, theta0, duration, tilt_limit, floors, progress)
            tried.extend(these)
            if not any(t.ok for t in these):
                skipped.append((label, failure_summary(these, 1)))
            elif spec.saturation_allowed:
                break  # it keeps the torque limit itself: a larger R buys it no room, only a slower balance
    stopped = ""
    try:
        search(tiers)
        if spec.fallback_tiers and not any(t.ok for t in tried):
            more = spec.fallback_tiers(options, tuple(fixed))
            search(more)
            tiers = [*tiers, *more]
    except SearchStopped as stop:
        stopped = stop.why
    except KeyboardInterrupt:
        stopped = "interrupted"
    except Exception as err:  # a Ctrl-C inside an extension surfaces as its error, caused by the interrupt
        if not interrupted(err):
            raise
        stopped = "interrupted"
    finally:
        progress.close()
    if stopped:
        tried = _stopped_tried(tried, progress.done)
    passed = [t for t in tried if t.ok]
    if passed and _screened(options, maneuver) and not stopped:
        passed = _confirm_on_the_stepper(params, passed, maneuver, theta0, duration, floors, progress)
    if not passed:
        if stopped:
            raise SearchIncomplete(stopped, tried, options.controller)
        raise InputError(no_design_message(options.controller, tried, maneuver, tiers))
    best = min(passed, key=lambda t: (t.metrics["settling_time"], -t.scale))
    same_base = [t for t in tried if t.tier == best.tier and same_family(t, best)]
    faster = sorted((t for t in same_base if t.scale > best.scale and not t.ok), key=lambda t: t.scale)
    limited_by = faster[0].reason if faster else "slower settling of the faster designs"
    return AutoResult(best, limited_by, tried, floors, best.tier, tuple(skipped), stopped)


CONFIRMATIONS = 6  # passing candidates at most tried on the full stepper model, fastest first


def _screened(options, maneuver) -> bool:
    """A stepper's candidates ran on the batch's ideal servo: the winner is confirmed on the stepper."""
    a = options.actuator
    return a is not None and a.type == STEPPER and _batchable(options, maneuver)


def _confirm_on_the_stepper(params, passed, maneuver, theta0, duration, floors, progress) -> list:
    """The fastest ``passed`` candidate that also performs the maneuver on the Python loop's stepper
    (the rotor's following error, the pull-out torque: no step lost), its metrics those of that
    run; the ones before it fail (in place) with the stepper's reason. [] if none of the first
    ``CONFIRMATIONS`` does."""
    order = sorted(passed, key=lambda t: (t.metrics["settling_time"], -t.scale))
    for t in order[:CONFIRMATIONS]:
        progress.expect(1)
        run = simulate_closed_loop(params, t.options, theta0, maneuver, duration)
        progress.advance(1)
        ok, reason, m = _judge(t.options, run.metrics, duration, floors)
        lost = run.extra.get("lost_steps", 0)
        if ok and not lost:
            t.metrics = m
            return [t]
        t.ok, t.reason = False, f"on the stepper model: {reason or f'{lost} steps lost'}"
    return []


def _stopped_tried(tried, done) -> list:
    """Every candidate evaluated before a stop: the finished stages' (``tried``), then the others
    that finished (``done``), once each; a passing one whose delay check did not run is not
    accepted, and says so."""
    seen = {id(t) for t in tried}
    unfinished = [t for t in done if id(t) not in seen]
    for t in unfinished:
        if t.ok and not t.checked:
            t.ok, t.reason = False, "the search stopped before its delay check"
    return list(tried) + unfinished


STOP_WORDS = {"max-time": "reached --max-time", "interrupted": "was interrupted (Ctrl-C)"}


def best_so_far(tried):
    """The candidate nearest to passing: the first to settle among those that ran, else the one
    that stayed up longest, else the first tried (None: none was tried)."""
    settled = [t for t in tried if t.metrics and t.metrics.get("settling_time") is not None]
    if settled:
        return min(settled, key=lambda t: (t.metrics["settling_time"], -t.scale))
    ran = [t for t in tried if t.metrics]
    if ran:
        return max(ran, key=lambda t: (t.metrics["t_final"], t.scale))
    return tried[0] if tried else None


class SearchIncomplete(Exception):
    """``design --auto`` stopped (``why``: ``"max-time"`` or ``"interrupted"``) before any candidate
    was accepted: ``best`` is the best so far (or None) and ``best.reason`` why it was not accepted."""

    def __init__(self, why: str, tried, controller: str):
        self.why, self.tried, self.best = why, tried, best_so_far(tried)
        best = "no candidate had finished" if self.best is None else (
            f"best so far: scale {self.best.scale:.3g}{f' ({self.best.tier})' if self.best.tier else ''}, "
            f"not accepted: {self.best.reason}")
        super().__init__(f"design --auto {STOP_WORDS[why]} after {len(tried)} {controller} candidate(s) with none "
                         f"accepted; {best}")
