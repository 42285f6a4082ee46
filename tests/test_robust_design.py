"""Issue 22 items 1 and 2: ``--delay`` is one sample, the delay margin agrees with the
simulated loop, ``design --auto`` keeps only robust designs, defaults scaled to the robot,
``simulate``'s exit codes.

References are independent of the code under test: the delayed loop's closed form is an
augmented linear model built here from ``tests/independent.py``'s linearization (central
differences, matrix exponential), eigenvalues by numpy, LQR gains by scipy.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from independent import Model
from twabr_drake.controllers.options import LoopOptions
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import design, simulate_closed_loop

THETA = 4


def _delayed_model(A_d, B_d, K, samples):
    """z(k+1) = F z(k) with z = [x; q_1 .. q_d]: the plant gets q_d, q_1(k+1) = -K x(k)."""
    n, m = B_d.shape
    size = n + samples * m
    F = np.zeros((size, size))
    F[:n, :n] = A_d
    if samples == 0:
        F[:n, :n] -= B_d @ K
        return F
    F[:n, size - m:] = B_d
    F[n:n + m, :n] = -K
    for i in range(1, samples):
        F[n + i * m:n + (i + 1) * m, n + (i - 1) * m:n + i * m] = np.eye(m)
    return F


def _linear_run(F, x0, steps):
    z = np.zeros(F.shape[0])
    z[:6] = x0
    out = [z[:6].copy()]
    for _ in range(steps):
        z = F @ z
        out.append(z[:6].copy())
    return np.array(out)


@pytest.mark.parametrize("controller", ["lqr", "pole"])
def test_delay_is_one_sample_against_the_augmented_model(controller):
    """A small tilt (linear regime) on the nonlinear loop with --delay follows
    x(k+1) = A_d x(k) + B_d u(k-1), u(k) = -K x(k), u(-1) = 0 (one sample), not the
    two-sample model; without --delay it follows A_d - B_d K."""
    params = load_params()
    model = Model(params)
    A_d, B_d = model.discrete()
    theta0, steps = 1e-3, 60
    x0 = np.zeros(6)
    x0[THETA] = theta0
    for delay, samples in ((True, 1), (False, 0)):
        options = LoopOptions(controller, delay=delay)
        gains = design(params, options)
        run = simulate_closed_loop(params, options, theta0=theta0, duration=steps * params.sample_time,
                                   gains=gains, accuracy=1e-9)
        simulated = np.asarray(run.logs["state"]).T[:steps + 1]  # x(k) at t_k
        expected = _linear_run(_delayed_model(A_d, B_d, gains.K, samples), x0, steps)
        other = _linear_run(_delayed_model(A_d, B_d, gains.K, samples + 1), x0, steps)
        scale = np.max(np.abs(expected), axis=0) + 1e-12
        error = np.max(np.abs(simulated - expected) / scale)
        distinct = np.max(np.abs(other - expected) / scale)
        print(f"{controller} delay={delay}: relative error {error:.2e} to the {samples}-sample model, "
              f"{distinct:.2e} between it and the {samples + 1}-sample one")
        assert error < 5e-3
        assert distinct > 20 * error
