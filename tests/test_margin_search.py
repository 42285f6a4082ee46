"""The crossing searches at their edges (issue 29): no answer depends on the last bit.

``grid_roots`` locates the roots of a real function on a grid and refines them; the
margins use it for |L| = 1 and Im L = 0. The rules at the edges (a zero at a grid end, a
tangent touch, a close pair between grid points) are tested against closed forms, and
the margins of the tutorial's observer (which crashed on an AMD EPYC: Im L(-1) is the
rounding of a sum, of either sign) against independent eigenvalue bisection, with the
loop's matrices perturbed by 1e-12 relative: the answer must not jump.
"""

import math

import numpy as np
import pytest

from conftest import run_cli
from twabr_drake.analysis import margins as mg
from twabr_drake.analysis.scalar_search import NumericalError, brentq, grid_roots

GRID = np.linspace(0.0, np.pi, 201)


@pytest.mark.parametrize("noise", [0.0, 1e-17, -1e-17, 3e-16, -3e-16])
def test_a_root_exactly_at_the_grid_end_is_one_root_whatever_its_last_bit(noise):
    """sin(w) on [0, pi]: roots at both ends, exactly, whatever rounding puts at the ends."""
    values = np.sin(GRID)
    values[0], values[-1] = noise, -noise  # what a sum's rounding leaves at w = 0 and w = pi
    f = lambda x: math.sin(x) + (noise if x == np.pi else 0.0)  # a second evaluation may differ again
    roots = grid_roots(f, GRID, values, atol=1e-12)
    assert roots == [0.0, np.pi]


def test_a_crossing_just_inside_the_end_is_found_not_lost():
    """sin(w - (pi - 1e-6)) changes sign 1e-6 before pi: one root there, refined to 1e-14."""
    c = np.pi - 1e-6
    roots = grid_roots(lambda x: math.sin(x - c), GRID, np.sin(GRID - c), atol=1e-12)
    assert len(roots) == 1 and roots[0] == pytest.approx(c, abs=1e-13)


def test_a_tangent_touch_between_grid_points_is_one_root():
    """(w - c)^2 touches 0 at c, off the grid: one root at c (the minimum refined), not none."""
    c = 1.0 + 1e-3 * math.sqrt(2)
    f = lambda x: (x - c) ** 2
    roots = grid_roots(f, GRID, f(GRID), atol=1e-12)
    assert len(roots) == 1 and roots[0] == pytest.approx(c, abs=1e-6)


def test_a_close_pair_between_grid_points_is_two_roots():
    """(w - c)^2 - e^2: roots c -+ e, both inside one grid step (0.0157 rad)."""
    c, e = 1.0 + 1e-3 * math.sqrt(2), 1e-3
    f = lambda x: (x - c) ** 2 - e * e
    roots = grid_roots(f, GRID, f(GRID), atol=1e-12)
    np.testing.assert_allclose(roots, [c - e, c + e], atol=1e-12)


def test_a_run_of_zeros_is_one_root_and_a_gap_is_none():
    f = lambda x: max(0.0, x - 1.0) - max(0.0, 2.0 - x)  # no zero run: a crossing at 1.5
    assert grid_roots(f, GRID, np.array([f(x) for x in GRID]), atol=1e-12) == [pytest.approx(1.5, abs=1e-13)]
    flat = lambda x: 0.0 if 1.0 <= x <= 2.0 else x - 1.5
    roots = grid_roots(flat, GRID, np.array([flat(x) for x in GRID]), atol=1e-12)
    assert len(roots) == 1 and 1.0 <= roots[0] <= 2.0
    assert grid_roots(math.cos, GRID, np.cos(GRID) + 2.0, atol=1e-12) == []  # never near 0


def test_brentq_on_a_bad_bracket_is_a_numerical_error_not_bad_input():
    with pytest.raises(NumericalError, match="opposite signs") as err:
        brentq(math.cos, 0.0, 1.0)
    assert not isinstance(err.value, ValueError)  # the CLI's exit 2 is for ValueError (InputError) only


# ------------------------------------------------------------------ the tutorial's observer

def _tutorial_loop():
    """The loop of ``twabr analyze --controller observer --observer-poles=-40,...,-50``: the
    gains from ``twabr design --json``, the plant from tests/independent.py (expm of its own
    central-difference linearization)."""
    from independent import C_MEAS, Model, cli_json
    from twabr_drake.model.params import load_params

    params = load_params()
    d = cli_json("design", "--controller", "observer", "--observer-poles=-40,-42,-44,-46,-48,-50")
    A_d, B_d = Model(params).discrete()
    return A_d, B_d, np.array(d["K"]), np.array(d["L"]), C_MEAS, params.sample_time


def _margins(A_d, B_d, K, L, C, Ts):
    loop = mg.loop_at_plant_input(A_d, B_d, mg.observer_feedback(A_d, B_d, K, L, C), Ts)
    return [mg.channel_margins(loop.channel(i)) for i in range(2)]


def _stable_with_gain(A_d, B_d, K, L, C, k):
    """The observer loop with the multiplier k on T_r (the observer sees the command)."""
    D = np.diag([k, 1.0])
    return np.max(np.abs(np.linalg.eigvals(np.block([[A_d, -B_d @ D @ K], [L @ C, A_d - B_d @ K - L @ C]])))) < 1


def _bisect(stable, good, bad):
    while abs(bad - good) > 1e-9:
        mid = (good + bad) / 2
        good, bad = (mid, bad) if stable(mid) else (good, mid)
    return good


@pytest.fixture(scope="module")
def tutorial():
    return _tutorial_loop()


def test_tutorial_observer_gain_range_equals_eigenvalue_bisection(tutorial):
    """T_r's gain range from the crossings equals the range of k keeping the closed loop's
    eigenvalues inside the unit circle (bisection on eigenvalues: no frequency response)."""
    A_d, B_d, K, L, C, Ts = tutorial
    ch = _margins(*tutorial)[0]
    low = _bisect(lambda k: _stable_with_gain(A_d, B_d, K, L, C, k), 1.0, 0.0)
    high = _bisect(lambda k: _stable_with_gain(A_d, B_d, K, L, C, k), 1.0, 20.0)
    print(f"T_r gain range: crossings {ch.gain_range}, eigenvalue bisection ({low:.9f}, {high:.9f})")
    assert ch.gain_range[0] == pytest.approx(low, abs=1e-7)
    assert ch.gain_range[1] == pytest.approx(high, abs=1e-7)


@pytest.mark.parametrize("seed", range(8))
def test_tutorial_observer_margins_do_not_jump_under_a_1e_12_perturbation(tutorial, seed):
    """Each input matrix times (1 + 1e-12 r), r standard normal per entry: every margin stays
    within 1e-7 of the unperturbed one (the crash was a jump: a bracket lost by one bit)."""
    rng = np.random.default_rng(seed)
    A_d, B_d, K, L, C, Ts = tutorial
    perturbed = [M * (1 + 1e-12 * rng.standard_normal(M.shape)) for M in (A_d, B_d, K, L)] + [C, Ts]
    for nominal, moved in zip(_margins(*tutorial), _margins(*perturbed)):
        np.testing.assert_allclose(moved.gain_range, nominal.gain_range, rtol=1e-7)
        assert moved.phase_deg == pytest.approx(nominal.phase_deg, abs=1e-7)
        assert len(moved.crossover) == len(nominal.crossover)


def test_twabr_analyze_runs_the_tutorials_observer_poles():
    proc = run_cli("analyze", "--controller", "observer", "--observer-poles=-40,-42,-44,-46,-48,-50", "--json")
    assert proc.returncode == 0, proc.stderr
    assert "brentq" not in proc.stderr


def test_an_internal_error_says_it_is_a_bug(monkeypatch, capsys):
    import twabr_drake.cli as cli

    def bug(args):
        raise NumericalError("brentq: f(3.1) = 1e-17 and f(3.14) = 2e-17 must have opposite signs")

    monkeypatch.setattr(cli, "cmd_linearize", bug)
    with pytest.raises(NumericalError):  # a traceback in a test
        cli.main(["linearize"])
    err = capsys.readouterr().err
    assert "internal error" in err and "bug" in err and "not in your input" in err


# ------------------------------------------------------------------ the README's margins table

@pytest.mark.parametrize("controller", ["pole", "observer", "lqr"])
def test_readme_margins_do_not_jump_under_a_1e_12_perturbation(controller):
    """The README's margins table (tests/test_readme_figures.py checks its digits independently):
    each row's loop, its matrices perturbed by 1e-12 relative (4 draws), gives the same disk,
    per-wheel and delay margins to 1e-7: no figure there depends on the last bit."""
    from independent import C_MEAS, Model, cli_json
    from twabr_drake.model.params import load_params

    params = load_params()
    d = cli_json("design", "--controller", controller)
    A_d, B_d = Model(params).discrete()
    K = np.array(d["K"])
    L = None if d["L"] is None else np.array(d["L"])

    def margins(A_d, B_d, K, L):
        ctrl = mg.state_feedback(K, 6) if L is None else mg.observer_feedback(A_d, B_d, K, L, C_MEAS)
        loop = mg.loop_at_plant_input(A_d, B_d, ctrl, params.sample_time)
        channels = [mg.channel_margins(loop.channel(i)) for i in range(2)]
        return (mg.disk_margin(loop).alpha, [c.gain_range for c in channels], [c.phase_deg for c in channels],
                mg.delay_margin_samples(loop))

    nominal = margins(A_d, B_d, K, L)
    rng = np.random.default_rng(7)
    for _ in range(4):
        moved = margins(*(None if M is None else M * (1 + 1e-12 * rng.standard_normal(M.shape))
                          for M in (A_d, B_d, K, L)))
        assert moved[0] == pytest.approx(nominal[0], rel=1e-7)
        np.testing.assert_allclose(moved[1], nominal[1], rtol=1e-7)
        np.testing.assert_allclose(moved[2], nominal[2], rtol=1e-7, atol=1e-7)
        assert moved[3] == nominal[3]
