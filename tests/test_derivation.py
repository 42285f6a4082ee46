"""The derived equations against the lab's printed Eq1-Eq6 and a hand derivation."""

import numpy as np
import pytest
import sympy as sp

from twabr_drake.model import derivation as dv
from twabr_drake.model.derivation import SYMBOLS as S, derive, lab_equations, q, qd, qdd


def test_lab_equations_agree_except_the_gravity_typo():
    """Typo 5: Eq4 prints m g l sin(theta); the potential (eq. 6) is M g l cos(theta)."""
    difference = sp.simplify(derive("lab").equations - lab_equations())
    expected = sp.Matrix([0, 0, 0, (S["m"] - S["M"]) * S["g"] * S["l"] * sp.sin(q[3]), 0, 0])
    assert sp.simplify(difference - expected) == sp.zeros(6, 1)


def test_body_height_typo():
    """Typos 1-2: with the printed height r + l cos(alpha), the theta_ddot
    coefficient of Eq4 would be Jyy + M l^2 cos^2(theta), not the printed Jyy + M l^2."""
    theta, alpha = q[3], q[2]
    M, l, r, Jyy = S["M"], S["l"], S["r"], S["Jyy"]

    def theta_ddot_coefficient(height):
        P = sp.Matrix([q[0] + l * sp.sin(theta) * sp.cos(alpha), q[1] + l * sp.sin(theta) * sp.sin(alpha), height])
        V = P.jacobian(q) * qd
        KE = M * (V.T * V)[0] / 2 + Jyy * qd[3]**2 / 2
        return sp.simplify(sp.diff(KE, qd[3], qd[3]))

    printed = sp.Matrix(lab_equations()).jacobian(qdd)[3, 3]
    assert sp.simplify(theta_ddot_coefficient(r + l * sp.cos(theta)) - printed) == 0
    assert sp.simplify(theta_ddot_coefficient(r + l * sp.cos(alpha)) - printed) != 0


def test_null_space_eliminates_the_constraints():
    d = derive("lab")
    assert sp.simplify(d.A_q * d.S_q) == sp.zeros(3, 3)
    # The constraints are the no-slip rolling of each wheel: v +- b alpha_dot = r beta_dot.
    v, a_d = sp.symbols("v_ a_d")
    qdot = d.S_q * sp.Matrix([v, a_d, 0])
    assert sp.simplify(S["r"] * qdot[4] - (v + S["b"] * a_d)) == 0
    assert sp.simplify(S["r"] * qdot[5] - (v - S["b"] * a_d)) == 0


@pytest.mark.parametrize("rotor", ["lab", "relative"])
def test_reduced_mass_matrix_matches_hand_derivation(rotor):
    """M_hat for nu = [v, alpha_dot, theta_dot], derived by hand from the energies."""
    s = S
    theta = q[3]
    Jr = s["Jra"] * s["gamma"]**2
    a = s["M"] + 2 * s["m"] + 2 * (s["Jwa"] + Jr) / s["r"]**2
    d = (s["Jxx"] * sp.sin(theta)**2 + s["Jzz"] * sp.cos(theta)**2 + s["M"] * s["l"]**2 * sp.sin(theta)**2
         + 2 * s["Jwd"] + 2 * s["Jrd"] + 2 * s["b"]**2 * (s["m"] + (s["Jwa"] + Jr) / s["r"]**2))
    c = s["M"] * s["l"] * sp.cos(theta)
    e = s["Jyy"] + s["M"] * s["l"]**2
    if rotor == "relative":  # the rotor turns with beta - theta
        c -= 2 * Jr / s["r"]
        e += 2 * Jr
    expected = sp.Matrix([[a, 0, c], [0, d, 0], [c, 0, e]])
    assert sp.simplify(derive(rotor).M_hat - expected) == sp.zeros(3, 3)


def test_reduced_input_matrix_and_damping():
    d = derive("lab")
    r, b = S["r"], S["b"]
    assert d.E_hat == sp.Matrix([[1 / r, 1 / r], [b / r, -b / r], [-1, -1]])
    # D = c/2 (beta_dot - theta_dot)^2 per wheel, beta_dot = (v +- b alpha_dot) / r
    nu = dv.nu
    D = (S["c_r"] * ((nu[0] + b * nu[1]) / r - nu[2])**2 + S["c_l"] * ((nu[0] - b * nu[1]) / r - nu[2])**2) / 2
    assert sp.simplify(d.V_hat - sp.hessian(D, nu)) == sp.zeros(3, 3)


def test_bad_rotor():
    with pytest.raises(ValueError, match="rotor must be one of"):
        derive("geared")


def test_energy_is_conserved_without_friction_and_torque(params):
    """A correct Euler-Lagrange model conserves KE + PE when nothing dissipates."""
    from pydrake.systems.analysis import Simulator
    from twabr_drake.model.plant import TwabrPlant, set_initial_state

    p = params.replace(c_r=0.0, c_l=0.0)
    plant = TwabrPlant(p)
    sim = Simulator(plant)
    ctx = sim.get_mutable_context()
    plant.get_input_port(0).FixValue(ctx, [0.0, 0.0])
    set_initial_state(plant, ctx, [0.0, 0.3, 0.0, 2.0, 0.4, -1.0])
    sim.get_mutable_integrator().set_target_accuracy(1e-10)

    KE, PE, _ = dv.energies("lab")
    values = {S[k]: getattr(p, k) for k in dv.DYNAMIC_PARAMS}
    energy = sp.lambdify(list(q) + list(qd), (KE + PE).subs(values))

    def total(s):
        x, v, alpha, a_d, theta, th_d = s[:6]
        beta_rd, beta_ld = (v + p.b * a_d) / p.r, (v - p.b * a_d) / p.r
        return energy(0, 0, alpha, theta, 0, 0, v * np.cos(alpha), v * np.sin(alpha), a_d, th_d, beta_rd, beta_ld)

    e0 = total(ctx.get_continuous_state_vector().CopyToVector())
    sim.AdvanceTo(2.0)
    s = ctx.get_continuous_state_vector().CopyToVector()
    assert abs(s[4] - 0.4) > 0.1  # it moved a lot
    assert total(s) == pytest.approx(e0, rel=1e-6)
