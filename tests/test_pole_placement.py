"""Q3: discrete pole placement and reference tracking, checked independently."""

import numpy as np
import pytest
import scipy.optimize

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.pole import (DEFAULT_POLES, design_pole_placement, place_discrete,
                                                    tracking_output_matrix)


@pytest.fixture(scope="module")
def model(params):
    A, B = linearize(params)
    A_d, B_d = discretize(A, B, params.sample_time)
    return A_d, B_d, params.sample_time


def _assert_poles(F, z, tol):
    """eig(F) equals z as a multiset: matched one to one, every pair within tol."""
    got = np.linalg.eigvals(F)
    cost = np.abs(got[:, None] - np.asarray(z)[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    assert np.max(cost[rows, cols]) < tol, (got, z)


@pytest.mark.parametrize("poles", [
    DEFAULT_POLES,
    (-3 + 2j, -3 - 2j, -5, -6, -12 + 4j, -12 - 4j),
    (-1.5, -2.0, -3.0, -7.0, -20.0, -40.0),
])
def test_closed_loop_poles_are_the_requested_ones(model, poles):
    A_d, B_d, Ts = model
    K = place_discrete(A_d, B_d, poles, Ts)
    assert K.shape == (2, 6)
    _assert_poles(A_d - B_d @ K, np.exp(np.array(poles) * Ts), 1e-8)


def test_repeated_poles_up_to_rank_B(model):
    """Multiplicity 2 = rank(B): placed (scipy's YT misses this set; Varga's method
    places it), to about sqrt(eps) as a double eigenvalue allows."""
    A_d, B_d, Ts = model
    poles = (-4, -4, -6, -6, -9, -9)
    K = place_discrete(A_d, B_d, poles, Ts)
    _assert_poles(A_d - B_d @ K, np.exp(np.array(poles) * Ts), 1e-6)


def test_reference_gain_gives_unit_dc_gain(model):
    A_d, B_d, Ts = model
    K, N = design_pole_placement(A_d, B_d, Ts)
    C_d = tracking_output_matrix()
    y_r = np.array([1.0, np.pi / 2])
    # iterate the linear closed loop to its steady state
    x = np.zeros(6)
    F = A_d - B_d @ K
    for _ in range(3000):
        x = F @ x + B_d @ N @ y_r
    np.testing.assert_allclose(C_d @ x, y_r, atol=1e-10)
    np.testing.assert_allclose(x[[1, 3, 4, 5]], 0, atol=1e-10)  # at rest, upright


@pytest.mark.parametrize("poles, message", [
    ((-1, -2, -3, -4, -5, 0.0), "negative real parts"),
    ((-1, -2, -3, -4, -5, 0.5), "negative real parts"),
    ((-1, -2, -3, -4, -5), "exactly 6 poles"),
    ((-1, -2, -3, -4, -5, -6, -7), "exactly 6 poles"),
    ((-1, -2, -3, -4, -5 + 1j, -6), "needs its conjugate"),
    ((-3, -3, -3, -4, -5, -6), "more than rank"),
    ((-1, -2, -3, -4, -5, float("nan")), "finite"),
    (("a", -2, -3, -4, -5, -6), "must be numbers"),
])
def test_bad_pole_requests(model, poles, message):
    A_d, B_d, Ts = model
    with pytest.raises(ValueError, match=message):
        place_discrete(A_d, B_d, poles, Ts)


def test_uncontrollable_model_is_refused(model):
    A_d, B_d, Ts = model
    B_same = np.column_stack([B_d.sum(axis=1), B_d.sum(axis=1)])  # both wheels always equal: no turning
    with pytest.raises(ValueError, match="not controllable"):
        place_discrete(A_d, B_same, (-1, -2, -3, -4, -5, -6), Ts)
