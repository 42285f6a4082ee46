"""Q2: exact zero-order hold against scipy and python-control."""

import json

import control
import numpy as np
import pytest
import scipy.signal

from conftest import run_cli
from twabr_drake.analysis.discretize import discretize, discretize_system
from twabr_drake.analysis.linearize import linearize


@pytest.mark.parametrize("equilibrium", ["upright", "downward"])
@pytest.mark.parametrize("Ts", [0.004, 0.01, 0.05])
def test_zoh_matches_scipy_and_python_control(params, equilibrium, Ts):
    A, B = linearize(params, equilibrium)
    Ad, Bd = discretize(A, B, Ts)
    Ad_s, Bd_s, *_ = scipy.signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 2))), Ts, method="zoh")
    sys_d = control.sample_system(control.ss(A, B, np.eye(6), np.zeros((6, 2))), Ts, method="zoh")
    for ref_A, ref_B in ((Ad_s, Bd_s), (sys_d.A, sys_d.B)):
        np.testing.assert_allclose(Ad, ref_A, rtol=0, atol=1e-12 * max(1, np.abs(ref_A).max()))
        np.testing.assert_allclose(Bd, ref_B, rtol=0, atol=1e-12 * max(1, np.abs(ref_B).max()))


def test_discrete_linear_system(params):
    A, B = linearize(params)
    system = discretize_system(A, B, 0.01)
    assert system.time_period() == 0.01
    # eigenvalues map by z = e^{s T}
    z = np.sort_complex(np.linalg.eigvals(system.A()))
    np.testing.assert_allclose(z, np.sort_complex(np.exp(np.linalg.eigvals(A) * 0.01)), atol=1e-12)


@pytest.mark.parametrize("Ts", [0.0, -0.01, float("nan"), float("inf"), "0.01", True])
def test_bad_sample_time(params, Ts):
    A, B = linearize(params)
    with pytest.raises(ValueError, match="sample time Ts must be"):
        discretize(A, B, Ts)


def test_cli_discretize_json(params):
    out = json.loads(run_cli("discretize", "--json", "--Ts", "0.02", check=True).stdout)
    A, B = linearize(params)
    assert out["Ts"] == 0.02
    Ad_s, Bd_s, *_ = scipy.signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 2))), 0.02)
    np.testing.assert_allclose(out["Ad"], Ad_s, atol=1e-12)
    np.testing.assert_allclose(out["Bd"], Bd_s, atol=1e-12)
    for key in ("A", "B", "C", "eigenvalues", "controllable", "observable"):
        assert key in out
    # default Ts from the parameter file
    out = json.loads(run_cli("discretize", "--json", check=True).stdout)
    assert out["Ts"] == params.sample_time
