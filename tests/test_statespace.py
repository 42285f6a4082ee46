"""Point 2 of issue 10: the linear models as control.StateSpace, and D, dt in the JSON."""

import json

import control
import numpy as np
import scipy.linalg
from conftest import run_cli

from twabr_drake.analysis.statespace import discrete_statespace, linear_statespace


def test_statespace_models(params):
    continuous = linear_statespace(params)
    assert isinstance(continuous, control.StateSpace) and continuous.dt == 0
    assert continuous.input_labels == ["T_r", "T_l"] and continuous.output_labels == ["x", "alpha", "theta"]
    discrete = discrete_statespace(params)
    assert discrete.dt == params.sample_time
    # zero-order hold by scipy's matrix exponential of [[A, B], [0, 0]] Ts
    A, B = continuous.A, continuous.B
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((2, 8))]]) * params.sample_time)
    assert np.allclose(discrete.A, E[:6, :6], atol=1e-12) and np.allclose(discrete.B, E[:6, 6:], atol=1e-12)
    assert np.allclose(discrete.C, np.eye(6)[[0, 2, 4]]) and not discrete.D.any()
    # python-control's own c2d of the continuous object agrees
    assert np.allclose(control.c2d(continuous, params.sample_time, "zoh").A, discrete.A, atol=1e-12)


def test_linearize_and_discretize_json_have_D_dt_and_split_eigenvalues():
    robot = ("--params", "nxtway_gs", "--rotor", "relative")
    lin = json.loads(run_cli("linearize", *robot, "--json", check=True).stdout)
    assert lin["dt"] == 0 and np.array(lin["D"]).shape == (3, 2) and not np.any(lin["D"])
    got = np.array(lin["eigenvalues_re"]) + 1j * np.array(lin["eigenvalues_im"])
    # Yamamoto's published open-loop eigenvalues (../shared/reference/nxtway_gs.md), 1/s
    published = np.array([-241.19374, -95.56837, -6.51986, 0, 0, 7.43672])
    np.testing.assert_allclose(np.sort(got.real), np.sort(published), rtol=1e-5, atol=1e-5)
    assert not np.any(got.imag)
    eig = got
    dis = json.loads(run_cli("discretize", *robot, "--json", "--Ts", "0.02", check=True).stdout)
    assert dis["Ts"] == dis["dt"] == 0.02 and np.array(dis["D"]).shape == (3, 2)
    got = np.array(dis["eigenvalues_discrete_re"]) + 1j * np.array(dis["eigenvalues_discrete_im"])
    assert np.allclose(np.sort_complex(got), np.sort_complex(np.exp(eig * 0.02)), atol=1e-9)
