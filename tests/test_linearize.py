"""Q1: Drake's Linearize of the plant against independent references."""

import json

import numpy as np
import pytest
import sympy as sp
from pydrake.symbolic import Expression

from conftest import run_cli
from twabr_drake.analysis.linearize import (controllability, linearize, observability, output_matrix,
                                            require_controllable, require_observable)
from twabr_drake.model import derivation as dv
from twabr_drake.model.params import load_params


def symbolic_jacobian(params, rotor, theta0):
    """A, B from sympy's Jacobian of the reduced model nu_dot = f(q, nu, tau)."""
    nu_dot = dv.reduced_state_derivative(rotor)
    alpha, theta = dv.q[2], dv.q[3]
    states = [sp.Symbol("x_"), dv.nu[0], alpha, dv.nu[1], theta, dv.nu[2]]
    f = sp.Matrix([dv.nu[0], nu_dot[0], dv.nu[1], nu_dot[1], dv.nu[2], nu_dot[2]])
    point = {s: 0 for s in states}
    point[theta] = theta0
    point.update({dv.T_r: 0, dv.T_l: 0})
    values = {dv.SYMBOLS[k]: getattr(params, k) for k in dv.DYNAMIC_PARAMS}
    A = f.jacobian(states).subs(point).subs(values)
    B = f.jacobian([dv.T_r, dv.T_l]).subs(point).subs(values)
    return np.array(A.evalf(30), dtype=float), np.array(B.evalf(30), dtype=float)


def closed_form_linear_model(p, theta0=0.0):
    """Hand derivation of A, B from the energies at theta = 0 (lab convention)."""
    sign = np.cos(theta0)  # +1 upright, -1 downward
    Jr = p.Jra * p.gamma**2
    a = p.M + 2 * p.m + 2 * (p.Jwa + Jr) / p.r**2
    c = p.M * p.l * sign
    e = p.Jyy + p.M * p.l**2
    d = p.Jzz + 2 * p.Jwd + 2 * p.Jrd + 2 * p.b**2 * (p.m + (p.Jwa + Jr) / p.r**2)
    cs, cd = p.c_r + p.c_l, p.c_r - p.c_l
    Minv = np.linalg.inv([[a, c], [c, e]])
    # generalized forces in (v, theta_dot): damping, gravity, torque
    F_state = np.array([[0, -cs / p.r**2, 0, -p.b * cd / p.r**2, 0, cs / p.r],
                        [0, cs / p.r, 0, p.b * cd / p.r, p.M * p.g * p.l * sign, -cs]])
    F_input = np.array([[1 / p.r, 1 / p.r], [-1, -1]])
    A = np.zeros((6, 6))
    B = np.zeros((6, 2))
    A[0, 1] = A[2, 3] = A[4, 5] = 1
    A[[1, 5]] = Minv @ F_state
    B[[1, 5]] = Minv @ F_input
    A[3] = np.array([0, -p.b * cd / p.r**2, 0, -p.b**2 * cs / p.r**2, 0, p.b * cd / p.r]) / d
    B[3] = np.array([p.b / p.r, -p.b / p.r]) / d
    return A, B


@pytest.mark.parametrize("rotor", ["lab", "relative"])
@pytest.mark.parametrize("equilibrium, theta0", [("upright", 0.0), ("downward", np.pi)])
def test_linearize_matches_symbolic_jacobian(params, rotor, equilibrium, theta0):
    """Drake's AutoDiff Linearize of the plant against sympy's exact Jacobian of the
    same derived model: this checks the plant's code path (lambdify, ports, state
    order). The model itself is checked against independent references below
    (hand derivation, published NXTway-GS eigenvalues, MultibodyPlant in test_urdf)."""
    A, B = linearize(params, equilibrium, rotor)
    A_sym, B_sym = symbolic_jacobian(params, rotor, theta0)
    scale_A, scale_B = np.abs(A_sym).max(), np.abs(B_sym).max()
    np.testing.assert_allclose(A, A_sym, rtol=0, atol=1e-9 * scale_A)
    np.testing.assert_allclose(B, B_sym, rtol=0, atol=1e-9 * scale_B)


@pytest.mark.parametrize("seed", range(5))
def test_linearize_matches_closed_form_for_random_robots(seed):
    rng = np.random.default_rng(seed)
    base = load_params()
    scaled = {k: getattr(base, k) * rng.uniform(0.3, 3.0) for k in ["M", "m", "r", "b", "l", "Jwd", "Jra", "Jrd"]}
    # physically consistent: body inertias scaled together (triangle inequality), Jwa <= m r^2
    body = rng.uniform(0.3, 3.0)
    scaled.update({k: getattr(base, k) * body for k in ["Jxx", "Jyy", "Jzz"]},
                  Jwa=scaled["m"] * scaled["r"] ** 2 * rng.uniform(0.1, 1.0))
    p = base.replace(**scaled, c_r=rng.uniform(0, 0.05), c_l=rng.uniform(0, 0.05), gamma=rng.uniform(1, 30))
    for equilibrium, theta0 in (("upright", 0.0), ("downward", np.pi)):
        A, B = linearize(p, equilibrium)
        A_ref, B_ref = closed_form_linear_model(p, theta0)
        np.testing.assert_allclose(A, A_ref, rtol=1e-9, atol=1e-9 * np.abs(A_ref).max())
        np.testing.assert_allclose(B, B_ref, rtol=1e-9, atol=1e-9 * np.abs(B_ref).max())


# Published NXTway-GS open-loop eigenvalues (shared/reference/nxtway_gs.md).
NXT_RELATIVE = [-241.19374, -95.56837, -6.51986, 0, 0, 7.43672]
NXT_NO_ROTOR = [-267.46843, -99.46814, -6.52107, 0, 0, 7.43813]


def _assert_5_significant(eig, published):
    eig = np.sort(np.real_if_close(eig))
    assert np.all(np.abs(np.imag(eig)) == 0)
    for ours, ref in zip(eig, sorted(published)):
        if ref == 0:
            assert abs(ours) < 1e-9
        else:
            assert ours == pytest.approx(ref, rel=5e-6)


def test_nxtway_eigenvalues_relative_rotor():
    A, _ = linearize(load_params("nxtway_gs"), "upright", rotor="relative")
    _assert_5_significant(np.linalg.eigvals(A), NXT_RELATIVE)


@pytest.mark.parametrize("rotor", ["lab", "relative"])
def test_nxtway_eigenvalues_without_rotor_both_conventions(rotor):
    A, _ = linearize(load_params("nxtway_gs").replace(Jra=0.0), "upright", rotor=rotor)
    _assert_5_significant(np.linalg.eigvals(A), NXT_NO_ROTOR)


def test_rotor_conventions_differ_with_rotor_inertia():
    p = load_params("nxtway_gs")
    eig_lab = np.sort(np.linalg.eigvals(linearize(p, rotor="lab")[0]).real)
    assert abs(eig_lab[0] - NXT_RELATIVE[0]) > 1  # the published model is the relative one


def test_upright_is_unstable_and_downward_is_a_damped_pendulum(params):
    A_up, _ = linearize(params, "upright")
    A_down, _ = linearize(params, "downward")
    assert np.max(np.linalg.eigvals(A_up).real) > 1
    eig_down = np.linalg.eigvals(A_down)
    assert np.max(eig_down.real) < 1e-12
    omega = np.max(np.abs(eig_down.imag))
    # hanging pendulum, wheels free: omega^2 ~ M g l / (Jyy + M l^2 - (M l)^2 / a)
    assert 5 < omega < 20


def test_controllability_and_observability(params):
    A, B = linearize(params)
    assert controllability(A, B).rank == 6
    assert observability(A, output_matrix()).rank == 6
    # theta alone cannot see the distance or the heading
    assert observability(A, output_matrix([4])).rank < 6
    with pytest.raises(ValueError, match="not observable"):
        require_observable(A, output_matrix([4]))
    # one wheel's torque on a robot with a locked second wheel: same column twice
    B_sym = np.column_stack([B[:, 0] + B[:, 1], B[:, 0] + B[:, 1]])
    assert controllability(A, B_sym).rank < 6
    with pytest.raises(ValueError, match="not controllable"):
        require_controllable(A, B_sym)


def test_plant_converts_to_autodiff_and_symbolic(params):
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Linearize, MatrixGain
    from twabr_drake.model.plant import TwabrPlant

    plant = TwabrPlant(params)
    assert plant.ToAutoDiffXd() is not None
    sym = plant.ToSymbolic()
    ctx = sym.CreateDefaultContext()
    sym.get_input_port(0).FixValue(ctx, [Expression(0.0), Expression(0.0)])
    assert sym.EvalTimeDerivatives(ctx).CopyToVector().shape == (8,)
    assert not plant.HasDirectFeedthrough(0, 0)

    # Linearize a diagram that contains the plant: plant under a static state feedback.
    builder = DiagramBuilder()
    p = builder.AddSystem(TwabrPlant(params))
    gain = builder.AddSystem(MatrixGain(np.zeros((2, 6))))
    builder.Connect(p.GetOutputPort("state"), gain.get_input_port())
    builder.Connect(gain.get_output_port(), p.get_input_port(0))
    builder.ExportOutput(p.GetOutputPort("state"))
    diagram = builder.Build()
    lin = Linearize(diagram, diagram.CreateDefaultContext())
    A, _ = linearize(params)
    np.testing.assert_allclose(lin.A()[:6, :6], A, atol=1e-12)


def test_cli_linearize_json(params):
    proc = run_cli("linearize", "--json", check=True)
    out = json.loads(proc.stdout)
    A, B = closed_form_linear_model(params)  # the hand derivation, not the code under test
    np.testing.assert_allclose(out["A"], A, rtol=1e-9, atol=1e-9 * np.abs(A).max())
    np.testing.assert_allclose(out["B"], B, rtol=1e-9, atol=1e-9 * np.abs(B).max())
    np.testing.assert_array_equal(out["C"], output_matrix())
    key = lambda z: (round(z.real, 6), z.imag)  # noqa: E731
    eig = sorted((complex(*e) for e in out["eigenvalues"]), key=key)
    np.testing.assert_allclose(sorted(np.linalg.eigvals(A), key=key), eig, atol=1e-9)
    assert out["controllable"] is True and out["observable"] is True


def test_cli_linearize_nxtway_file_relative():
    from twabr_drake.model.params import packaged_params_path

    out = json.loads(run_cli("linearize", "--json", "--rotor", "relative", "--params",
                             packaged_params_path("nxtway_gs"), check=True).stdout)
    _assert_5_significant([complex(*e) for e in out["eigenvalues"]], NXT_RELATIVE)


def test_cli_readable_report():
    text = run_cli("linearize", "--equilibrium", "downward", check=True).stdout
    assert "theta_dot" in text and "open-loop poles" in text and "controllable: True" in text
