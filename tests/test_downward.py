"""Topic 4: damping the hanging pendulum, on the nonlinear plant."""

import numpy as np
import pytest

from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.downward import design_downward_damping, pendulum_mode
from twabr_drake.model.plant import THETA, X
from twabr_drake.simulation.downward import log_decrement_damping, simulate_downward


def test_open_loop_pendulum_mode_closed_form(params):
    """Undamped frequency of the hanging body with free wheels, by hand:
    omega^2 = M g l a / (a e - c^2) with a, c, e the (v, theta) inertia terms."""
    p = params
    a = p.M + 2 * p.m + 2 * (p.Jwa + p.Jra * p.gamma**2) / p.r**2
    c, e = p.M * p.l, p.Jyy + p.M * p.l**2
    omega0 = np.sqrt(p.M * p.g * p.l * a / (a * e - c**2))
    wn, zeta = pendulum_mode(linearize(p, "downward")[0])
    assert wn == pytest.approx(omega0, rel=0.02)  # friction shifts it slightly
    assert 0 < zeta < 0.1


def test_design_reports_damping_before_and_after(params):
    d = design_downward_damping(params, zeta=0.7)
    assert 0 < d.damping_before < 0.1  # checked against the nonlinear swing below
    assert d.damping_after == pytest.approx(0.7, abs=1e-6)
    with pytest.raises(ValueError, match="zeta must be in"):
        design_downward_damping(params, zeta=1.5)


def test_nonlinear_swing_damping(params):
    t, s = simulate_downward(params, None, 0.05, 3.0)
    swing = s[THETA] - np.pi
    # the open-loop swing decays with the linear model's damping ratio
    zeta_measured = log_decrement_damping(swing)
    assert zeta_measured == pytest.approx(design_downward_damping(params).damping_before, rel=0.1)
    assert np.max(np.abs(swing[t > 1.0])) > 0.3 * 0.05  # still swinging after 1 s

    d = design_downward_damping(params, zeta=0.7)
    t, s = simulate_downward(params, d, 0.3, 3.0)
    swing = s[THETA] - np.pi
    late = swing[t > 0.5]
    assert np.max(np.abs(swing[t > 1.0])) < 0.03 * 0.3  # 3 % left after 1 s ...
    assert np.sum(np.diff(np.sign(late)) != 0) <= 1  # ... and no more swinging
    assert np.abs(s[X, -1]) < 0.25 * np.max(np.abs(s[X]))  # and it returns to its place
