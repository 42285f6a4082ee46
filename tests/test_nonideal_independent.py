"""The README's limit-cycle figures (section "Deadband, backlash and Coulomb friction") against an
independent loop (issue 24 item 2).

tests/independent.py's ``simulate_nonideal``: the BalanceBug's equations of motion with its own
dead zone, deadband inverse and gear play, written from the README and the models' documented
definitions (model/actuators/nonideal.py's docstrings, not its code), the prediction observer
of the module docstring there, RK4 steps of 1 ms (the backlash's update period). Measured (not
a test): on the README's case the project's loop and this one give the same cycle to 6e-8 rad
and 1e-6 s without compensation (the tilt within 3.4e-6 rad over the 60 s); with compensation
the cycle is irregular and its figures move with the integration step, in both codes alike (see
``test_readme_compensated_...``). Both loops update the backlash every 1 ms, as documented; at
0.25 ms (not a test) the independent cycle is 0.1844 rad / 3.852 s, compensated 0.00947 rad /
2.87 s: the README's figures are the 1 ms model's. A describing function of the dead zone is no
second reference here: the cycle is a relaxation one (the command rests at the dead zone's edge
for about 1.5 s of each half period, then the tilt swings in 0.4 s), and harmonic balance on the
linear loop gives a period of 1.47 s and a command amplitude of 0.069 N m against 3.88 s and
0.079 N m.
The amplitude is the README's definition computed here (half the peak-to-peak of the run's
last half); the period is the mean interval of the tilt's upward mean crossings (linear
interpolation), except where stated. ``pytest -s`` prints every row.
"""

from __future__ import annotations

import functools
import math
import re

import numpy as np
import pytest
from conftest import REPO
from independent import C_MEAS, THETA, Model, cli_json, cycle_by_crossings, place, simulate_nonideal

from twabr_drake.model.actuators.nonideal import Nonidealities
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.simulation.limit_cycle import detect_limit_cycle

README = " ".join((REPO / "README.md").read_text().split())
SECTION = README[README.index("### Deadband, backlash and Coulomb friction"):]
SECTION = SECTION[:SECTION.index("### ", 4)]
DEADBAND, BACKLASH = 0.02, math.radians(0.5)  # N m, rad: the README's case
DURATION, THETA0 = 60.0, 0.05  # s, rad
EARLY = 3.0  # s: the compensated loop's span before integration differences grow (see its test)


def said(pattern):
    """The README section's numbers as printed (strings), matching ``pattern``'s groups."""
    m = re.search(pattern, SECTION)
    assert m, f"the README no longer says {pattern!r}"
    return m.groups()


def half_digit(text):
    """Half a unit of the last printed digit of a number printed as ``text`` (its rounding)."""
    mantissa, _, exponent = text.lower().partition("e")
    decimals = len(mantissa.partition(".")[2])
    return 0.5 * 10.0 ** (-decimals + (int(exponent) if exponent else 0))


@functools.lru_cache(maxsize=None)
def observer_gains():
    """(K, L) of ``twabr design --controller observer``, checked on the independent linear model
    first: K is scipy's place_poles of the design's poles; L (a 3-output gain, not unique) puts
    the eigenvalues of A_d - L C at the design's observer poles."""
    d = cli_json("design", "--controller", "observer")
    model = Model(load_params())
    A_d, B_d = model.discrete()
    Ts = model.Ts
    K = place(A_d, B_d, [p[0] for p in d["poles_s"]], Ts)
    np.testing.assert_allclose(K, d["K"], rtol=1e-5, atol=1e-9)
    L = np.array(d["L"])
    wanted = np.sort_complex(np.exp(np.array([complex(*p) for p in d["observer_poles_s"]]) * Ts))
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A_d - L @ C_MEAS)), wanted, atol=1e-6)
    return np.array(d["K"]), L  # the design's own K (equal to 1e-5): the compensated cycle feels even that


def independent_run(duration=DURATION, **nonideal):
    K, L = observer_gains()
    run = simulate_nonideal(Model(load_params()), K, L, theta0=THETA0, duration=duration, **nonideal)
    assert not run.fell and run.t[-1] == pytest.approx(duration)
    return run.t, run.x[:, THETA]


def figures(t, theta):
    """(amplitude: half the peak-to-peak of the last half, rad; crossing period, s; cycles)."""
    start = t[0] + 0.5 * (t[-1] - t[0])
    amplitude = float(np.ptp(theta[t >= start]) / 2)
    crossings = cycle_by_crossings(t, theta, start)
    assert crossings is not None
    return amplitude, crossings[2], crossings[3]


def test_deadband_alone_the_project_and_the_independent_loop_ride_the_same_cycle():
    """The dead zone alone (no README figure: it checks the independent loop and dead zone on the
    case the two codes can only differ in by their integrators): 0.02 N m, 60 s from 0.05 rad.
    Measured: 0.18387 rad, 3.882 s in both, amplitude within 7e-7 rad, period within 1e-4 s
    (the project's error-controlled RK3 at 1e-5 against RK4 at 1 ms); asserted to 1e-5 rad, 2e-3 s."""
    result = simulate_closed_loop(load_params(), LoopOptions(controller="observer",
                                                             nonideal=Nonidealities(deadband=DEADBAND)),
                                  theta0=THETA0, duration=DURATION)
    assert not result.metrics["fell"]
    project = figures(result.t, result.logs["state"][THETA])
    t, theta = independent_run(deadband=DEADBAND)
    independent = figures(t, theta)
    detector = detect_limit_cycle(result.t, result.logs["state"][THETA]), detect_limit_cycle(t, theta)
    print(f"deadband {DEADBAND} N m alone: amplitude, crossing period, cycles: project {project}, "
          f"independent {independent}; the project's detector on each: {detector}")
    assert independent[0] > 0.1  # a cycle, not a settled loop: the comparison means something
    assert project[0] == pytest.approx(independent[0], abs=1e-5)
    assert project[1] == pytest.approx(independent[1], abs=2e-3)
    assert detector[0]["period"] == pytest.approx(detector[1]["period"], abs=2e-3)


def test_readme_deadband_and_backlash_cycle_by_an_independent_loop():
    """'a limit cycle of amplitude 0.186 rad (10.6 deg) and period 3.92 s': 0.02 N m deadband,
    0.5 deg backlash, no compensation, to the README's printed digits (half a unit of the last).
    Measured: independent 0.185521 rad, crossing period 3.924 s (the detector's autocorrelation
    period 3.9208 s); the project's run 0.185521 rad, 3.9208 s."""
    printed = said(r"limit cycle of amplitude ([\d.]+) rad \(([\d.]+) deg\) and period ([\d.]+) s")
    amplitude, degrees, period = map(float, printed)
    t, theta = independent_run(deadband=DEADBAND, backlash=BACKLASH)
    ours = figures(t, theta)
    cycle = detect_limit_cycle(t, theta)
    print(f"deadband {DEADBAND} N m + backlash 0.5 deg: independent amplitude {ours[0]:.6f} rad, crossing period "
          f"{ours[1]:.4f} s ({ours[2]} cycles), detector period {cycle['period']:.4f} s; "
          f"README {amplitude} rad ({degrees} deg), {period} s")
    assert ours[0] == pytest.approx(amplitude, abs=half_digit(printed[0]))
    assert math.degrees(ours[0]) == pytest.approx(degrees, abs=half_digit(printed[1]))
    assert ours[1] == pytest.approx(period, abs=half_digit(printed[2]))
    assert cycle["period"] == pytest.approx(period, abs=half_digit(printed[2]))


def test_readme_compensated_cycle_by_an_independent_loop():
    """'the cycle that is left has amplitude 0.0091 rad (0.52 deg) and period 2.58 s (peak tilt
    0.0505 rad)': with --deadband-compensation 0.02 (ramp 0.1 d).

    This cycle is irregular (its single swings range over 0.0048 rad about a mean of 0.0026; the
    mean-crossing period is 0.56 s), and the backlash's impacts fall on one 1 ms update or the next
    with the integration error, so its figures depend on the integrator in either code. Measured
    (60 s): the project's loop 0.009100 rad / 2.583 s at its default accuracy 1e-5 and 0.009047 /
    2.649 s at 1e-7; the independent one 0.009030 / 2.482 s at one RK4 step per ms, 0.008997 /
    2.635 s at two, 0.008985 / 2.639 s at four, and 0.009068 / 2.629 s at one with K re-derived
    by place_poles (equal to the design's to 1e-9). So the README's figures hold to about 1.3 %
    (amplitude) and 0.17 s (period,
    the project's detector's autocorrelation period: there is no crossing period of 2.6 s), not
    to their printed digits: asserted to 3 % and 0.3 s (a bit over twice the measured spread).
    The peak is the initial tilt's first swing (a smooth transient): to its printed digits."""
    printed = said(r"the cycle that is left has amplitude ([\d.]+) rad \(([\d.]+) deg\) "
                   r"and period ([\d.]+) s \(peak tilt ([\d.]+) rad")
    amplitude, degrees, period, peak = map(float, printed)
    t, theta = independent_run(deadband=DEADBAND, backlash=BACKLASH, compensation=DEADBAND)
    ours = figures(t, theta)
    cycle = detect_limit_cycle(t, theta)
    top = float(np.max(np.abs(theta)))
    print(f"deadband {DEADBAND} N m + backlash 0.5 deg, compensated: independent amplitude {ours[0]:.6f} rad, "
          f"detector period {cycle['period']:.4f} s (crossing period {ours[1]:.4f} s), peak {top:.6f} rad; "
          f"README {amplitude} rad ({degrees} deg), {period} s, peak {peak} rad")
    assert ours[0] == pytest.approx(amplitude, rel=0.03)
    assert cycle["period"] == pytest.approx(period, abs=0.3)
    # before the cycle sets in, the two loops are the same loop: over the first 3 s (the project's own run)
    # they agree to 1.3e-6 rad (measured; past 4 s any two integrators part, the project's two accuracies too)
    early = simulate_closed_loop(load_params(), LoopOptions(
        controller="observer", nonideal=Nonidealities(deadband=DEADBAND, backlash=BACKLASH),
        deadband_compensation=DEADBAND), theta0=THETA0, duration=EARLY)
    gap = float(np.max(np.abs(early.logs["state"][THETA] - theta[:early.t.size])))
    print(f"compensated, first {EARLY} s: project against independent max |dtheta| {gap:.3g} rad")
    assert early.t.size == round(EARLY / 0.01) + 1 and gap < 1e-5
    assert math.degrees(amplitude) == pytest.approx(degrees, abs=half_digit(printed[1]))  # the README's own rounding
    assert top == pytest.approx(peak, abs=half_digit(printed[3]))


def test_readme_backlash_alone_cycle_by_an_independent_loop():
    """'The backlash alone leaves a cycle of amplitude 3.3e-05 rad and period 0.365 s' (the
    project's 20 s run), to the printed digits. Measured: independent 3.272e-05 rad, crossing
    period 0.36522 s (the detector's 0.36525 s)."""
    printed = said(r"The backlash alone leaves a cycle of amplitude ([\d.e+-]+) rad and period ([\d.]+) s")
    amplitude, period = map(float, printed)
    t, theta = independent_run(duration=20.0, backlash=BACKLASH)
    ours = figures(t, theta)
    cycle = detect_limit_cycle(t, theta)
    print(f"backlash 0.5 deg alone, 20 s: independent amplitude {ours[0]:.4g} rad, crossing period {ours[1]:.5f} s, "
          f"detector period {cycle['period']:.5f} s; README {amplitude:g} rad, {period} s")
    assert ours[0] == pytest.approx(amplitude, abs=half_digit(printed[0]))
    assert ours[1] == pytest.approx(period, abs=half_digit(printed[1]))
    assert cycle["period"] == pytest.approx(period, abs=half_digit(printed[1]))
