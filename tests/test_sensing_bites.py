"""The tilt estimate's rules, each against a closed form that a wrong rule cannot meet.

The complementary filter (``hardware/sensing.py``)

    theta_(n+1) = k (theta_n + omega dt) + (1 - k) phi,   k = tau / (tau + dt),

with phi = atan2(-a_x, a_z) the accelerometer's tilt, is a linear recursion. With
constant inputs its solution is, exactly,

    theta_n = theta_inf + k^n (theta_0 - theta_inf),   theta_inf = phi + omega tau,

(the fixed point: theta = k (theta + omega dt) + (1 - k) phi gives
(1 - k) theta = k omega dt + (1 - k) phi, and k dt / (1 - k) = tau), and
k^n = (1 + dt / tau)^(-t / dt) -> exp(-t / tau) as dt -> 0: a first-order lag of
time constant tau towards the accelerometer's tilt.
"""

import math

import pytest

from twabr_drake.errors import InputError
from twabr_drake.hardware.sensing import ComplementaryFilter, accel_tilt, encoders_to_pose

G = 9.80665
TAU = 0.5  # s
DT = 0.005  # s, 200 Hz


def accel(theta, g=G):
    """The accelerometer of a robot at rest at tilt theta (module docstring of sensing.py)."""
    return -g * math.sin(theta), g * math.cos(theta)


@pytest.mark.parametrize("theta", [0.3, -0.3, 1.2, -1.2, 0.0, 2.5, -2.5])
def test_accel_tilt_is_the_gravity_direction(theta):
    """Leaning forward (theta > 0) the accelerometer's x axis reads -g sin(theta): all four quadrants."""
    assert accel_tilt(*accel(theta)) == pytest.approx(theta, abs=1e-12)
    assert accel_tilt(*accel(theta, g=3.0)) == pytest.approx(theta, abs=1e-12)  # independent of |g|


@pytest.mark.parametrize("tilt", [0.2, -0.15])
def test_filter_converges_to_a_tilted_accelerometer_with_time_constant_tau(tilt):
    f = ComplementaryFilter(tau=TAU)
    assert f.update(*accel(0.0), 0.0, DT) == 0.0  # the first reading sets theta from the accelerometer
    k = TAU / (TAU + DT)
    n_tau = round(TAU / DT)
    history = [f.update(*accel(tilt), 0.0, DT) for _ in range(10 * n_tau)]
    for n, theta in enumerate(history, start=1):
        assert theta == pytest.approx(tilt * (1 - k**n), abs=1e-12), n
    # one time constant: 1 - 1/e of the way, to the discretization's O(dt / tau) = 1 %
    print(f"after tau: {history[n_tau - 1] / tilt:.4f} of the step (1 - 1/e = {1 - math.exp(-1):.4f})")
    assert history[n_tau - 1] / tilt == pytest.approx(1 - math.exp(-1), rel=0.01)
    assert history[-1] == pytest.approx(tilt, rel=1e-4)  # ten time constants: e^-10


def test_filter_fixed_point_with_gyro_and_tilted_accelerometer():
    """Gyro rate omega and accelerometer tilt phi: theta -> phi + omega tau."""
    f = ComplementaryFilter(tau=TAU)
    phi, omega = 0.1, -0.03
    f.update(*accel(-0.05), omega, DT)
    theta0 = f.theta
    k = TAU / (TAU + DT)
    target = phi + omega * TAU
    for n in range(1, 3001):
        theta = f.update(*accel(phi), omega, DT)
        if n in (1, 10, 100, 3000):
            assert theta == pytest.approx(target + k**n * (theta0 - target), abs=1e-12), n


def test_gyro_is_integrated_at_high_frequency():
    """One step with a level accelerometer: theta = k (theta0 + omega dt) exactly."""
    f = ComplementaryFilter(tau=TAU)
    f.update(*accel(0.1), 0.0, DT)
    k = TAU / (TAU + DT)
    assert f.update(*accel(0.0), 2.0, DT) == pytest.approx(k * (0.1 + 2.0 * DT), abs=1e-12)


def test_filter_gain_follows_dt():
    """A longer gap trusts the accelerometer more: k = tau / (tau + dt) with the frame's own dt."""
    for dt in (0.001, 0.02, 0.5):
        f = ComplementaryFilter(tau=TAU)
        f.update(*accel(0.0), 0.0, dt)
        k = TAU / (TAU + dt)
        assert f.update(*accel(0.3), 0.0, dt) == pytest.approx((1 - k) * 0.3, abs=1e-12), dt


def test_a_negative_dt_does_not_amplify():
    """dt < 0 (a robot clock that went back) is taken as 0 in the gain: k = 1, no accelerometer step."""
    f = ComplementaryFilter(tau=TAU)
    f.update(*accel(0.1), 0.0, DT)
    assert f.update(*accel(0.5), 0.0, -0.01) == pytest.approx(0.1, abs=1e-12)


def test_a_non_finite_estimate_restarts_from_the_accelerometer():
    f = ComplementaryFilter(tau=TAU)
    f.update(*accel(0.0), 0.0, DT)
    f.theta = float("nan")
    assert f.update(*accel(0.25), 0.0, DT) == pytest.approx(0.25, abs=1e-12)


@pytest.mark.parametrize("tau", [0.0, -1.0, float("nan")])
def test_bad_tau_is_an_input_error(tau):
    with pytest.raises(InputError, match="tau must be > 0 s"):
        ComplementaryFilter(tau=tau)


def test_encoders_to_pose_closed_form(params):
    """x = r (beta_r + beta_l) / 2, alpha = r (beta_r - beta_l) / (2 b), beta = 2 pi counts / counts_per_rev."""
    cpr = 4096
    x, alpha = encoders_to_pose(1024, -3072, cpr, params)  # a quarter turn forward, three quarters back
    beta_r, beta_l = math.pi / 2, -3 * math.pi / 2
    assert x == pytest.approx(params.r * (beta_r + beta_l) / 2, rel=1e-12)
    assert alpha == pytest.approx(params.r * (beta_r - beta_l) / (2 * params.b), rel=1e-12)
