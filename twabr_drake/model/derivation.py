"""Euler-Lagrange derivation of the TWABR dynamics (lab section 2, eqs 1-19).

The energies are written once in sympy and everything else is derived from them:
the six equations of motion in q = [x, y, alpha, theta, beta_r, beta_l] (eq. 10,
M(q) q_ddot + V q_dot + H(q, q_dot) = E tau), then the no-slip constraints are
eliminated with the null-space matrix S_q (eqs 12-19), giving the reduced model

    M_hat(q) nu_dot + V_hat nu + H_hat(q, nu) = E_hat tau,   nu = [v, alpha_dot, theta_dot].

Typos found in the lab text (``tests/test_derivation.py`` checks each against
this derivation, term by term):

1. Eq. 1, z of the body's centre of mass: ``r + l cos(alpha)`` must be
   ``r + l cos(theta)``; the body's height depends on the tilt, not the heading.
2. Eq. 1, z of the body's velocity: ``-l alpha_dot sin(alpha)`` must be
   ``-l theta_dot sin(theta)`` (the time derivative of the corrected height).
3. Eq. 4: ``(J_wd + J_wr) alpha_dot^2`` must be ``(J_wd + J_rd) alpha_dot^2``
   (there is no J_wr; Eq3 itself uses 2 J_rd + 2 J_wd).
4. Eq. 5: ``KE_s = T_p + T_m`` must be ``KE_s = KE_p + KE_m``.
5. Eq4 (theta equation): ``- m g l sin(theta)`` must be ``- M g l sin(theta)``:
   the potential energy (eq. 6) is the body's, M g l cos(theta).
6. Eqs 13-14: eq. 13 is printed twice and the yaw constraint
   ``alpha_dot = r (beta_r_dot - beta_l_dot) / (2 b)`` is eq. 14.
7. Eq. 19: ``H_hat(nu, nu_dot)`` is ``H_hat(q, nu)``; it holds no acceleration.
8. Eqs 29-30: with ``y_xi = C_d xi - y`` the observer ``xi + L y_xi`` diverges;
   the observer is ``xi(k+1) = A_d xi + B_d u + L (y - C_d xi)`` and its error
   dynamics ``A_d - L C_d`` (not ``A_d + L C_d``).
9. Eq. 36: ``(z - z_bar)' Q (z z_bar)`` lacks its minus sign: ``Q (z - z_bar)``.

Lab Eq1-Eq6 otherwise agree with this derivation exactly (lab rotor convention).

Rotor conventions (``rotor``):

* ``"lab"``: rotor inertia on the absolute wheel angle, J_ra gamma^2 beta_dot^2 / 2
  per wheel, as eq. 4 of the lab.
* ``"relative"``: the rotor turns at gamma (beta - theta) relative to the body
  it is mounted on, J_ra gamma^2 (beta_dot - theta_dot)^2 / 2, as in NXTway-GS.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import re

import sympy as sp

from twabr_drake.errors import InputError
from twabr_drake.model.conventions import DYNAMIC_PARAMS, ROTOR_CONVENTIONS, check_rotor

__all__ = ["DYNAMIC_PARAMS", "ROTOR_CONVENTIONS", "derive", "energies", "lab_equations", "numeric_dynamics",
           "dynamics_source", "reduced_state_derivative"]


t = sp.Symbol("t")
SYMBOLS = {name: sp.Symbol(name, positive=True) for name in DYNAMIC_PARAMS}
T_r, T_l = sp.symbols("T_r T_l", real=True)
# Generalized coordinates q = [x, y, alpha, theta, beta_r, beta_l] and their rates.
Q_NAMES = ("x", "y", "alpha", "theta", "beta_r", "beta_l")
q = sp.Matrix(sp.symbols(" ".join(Q_NAMES), real=True))
qd = sp.Matrix(sp.symbols(" ".join(n + "_dot" for n in Q_NAMES), real=True))
qdd = sp.Matrix(sp.symbols(" ".join(n + "_ddot" for n in Q_NAMES), real=True))
# Reduced velocities nu = [v, alpha_dot, theta_dot].
nu = sp.Matrix(sp.symbols("v alpha_dot theta_dot", real=True))


def energies(rotor: str = "lab"):
    """Kinetic energy, potential energy and damping function (eqs 1-7, corrected).

    Returns sympy expressions in q and q_dot: (KE_s, PE_s, D).
    """
    check_rotor(rotor)
    M, m, r, l, g = (SYMBOLS[k] for k in ("M", "m", "r", "l", "g"))
    Jxx, Jyy, Jzz, Jwa, Jwd, Jra, Jrd, gamma, c_r, c_l = (
        SYMBOLS[k] for k in ("Jxx", "Jyy", "Jzz", "Jwa", "Jwd", "Jra", "Jrd", "gamma", "c_r", "c_l"))
    x, y, alpha, theta = q[:4]
    alpha_d, theta_d, beta_r_d, beta_l_d = qd[2:]

    # Body centre of mass (eq. 1, with its height r + l cos(theta)); its velocity
    # by the chain rule, so the velocity can't disagree with the position.
    P = sp.Matrix([x + l * sp.sin(theta) * sp.cos(alpha),
                   y + l * sp.sin(theta) * sp.sin(alpha),
                   r + l * sp.cos(theta)])
    V = P.jacobian(q) * qd
    omega_p = sp.Matrix([-alpha_d * sp.sin(theta), theta_d, alpha_d * sp.cos(theta)])  # eq. 2, body frame
    J_p = sp.diag(Jxx, Jyy, Jzz)
    KE_p = M * (V.T * V)[0] / 2 + (omega_p.T * J_p * omega_p)[0] / 2  # eq. 3

    if rotor == "lab":
        rotor_ke = Jra * gamma**2 * (beta_l_d**2 + beta_r_d**2) / 2
    else:
        rotor_ke = Jra * gamma**2 * ((beta_l_d - theta_d)**2 + (beta_r_d - theta_d)**2) / 2
    KE_m = (m * r**2 * (beta_l_d**2 + beta_r_d**2) / 2 + Jwa * (beta_l_d**2 + beta_r_d**2) / 2
            + rotor_ke + (Jwd + Jrd) * alpha_d**2)  # eq. 4
    PE_s = M * g * l * sp.cos(theta)  # eq. 6
    D = c_r * (beta_r_d - theta_d)**2 / 2 + c_l * (beta_l_d - theta_d)**2 / 2  # eq. 7
    return KE_p + KE_m, PE_s, D


@dataclasses.dataclass(frozen=True)
class Derivation:
    """The derived model, as sympy matrices.

    Full coordinates (eq. 10): ``M q_ddot + V q_dot + H = E tau`` with
    ``equations = M q_ddot + V q_dot + H - E tau`` (Eq1-Eq6).
    Reduced (eq. 19): ``M_hat nu_dot + V_hat nu + H_hat = E_hat tau``.
    """

    rotor: str
    equations: sp.Matrix
    M: sp.Matrix
    V: sp.Matrix
    H: sp.Matrix
    E: sp.Matrix
    A_q: sp.Matrix
    S_q: sp.Matrix
    M_hat: sp.Matrix
    V_hat: sp.Matrix
    H_hat: sp.Matrix
    E_hat: sp.Matrix


def _time_derivative(expr):
    """d/dt of an expression in (q, q_dot), by the chain rule."""
    return (sp.Matrix([expr]).jacobian(q) * qd + sp.Matrix([expr]).jacobian(qd) * qdd)[0]


def _tidy(matrix):
    """Expand and use sin^2 = 1 - cos^2; much cheaper than sp.simplify."""
    pythagoras = {sp.sin(angle)**2: 1 - sp.cos(angle)**2 for angle in (q[2], q[3])}
    return sp.expand(matrix).subs(pythagoras).applyfunc(sp.expand)


@functools.lru_cache(maxsize=None)
def derive(rotor: str = "lab") -> Derivation:
    """Derive the full and the reduced equations of motion (eqs 8-19)."""
    KE, PE, D = energies(rotor)
    L = KE - PE
    tau = sp.Matrix([T_r, T_l])
    # Generalized forces (eq. 11): the motors act between wheel and body.
    E = sp.Matrix([[0, 0], [0, 0], [0, 0], [-1, -1], [1, 0], [0, 1]])
    lagrange = sp.Matrix([
        _time_derivative(sp.diff(L, qd[i])) - sp.diff(L, q[i]) + sp.diff(D, qd[i]) for i in range(6)])
    equations = sp.expand(lagrange - E * tau)

    M = equations.jacobian(qdd)
    V = sp.Matrix(6, 6, lambda i, j: sp.diff(D, qd[i], qd[j]))  # D is the quadratic form q_dot' V q_dot / 2
    H = sp.expand(lagrange - M * qdd - V * qd)

    alpha = q[2]
    r, b = SYMBOLS["r"], SYMBOLS["b"]
    # No-slip constraints A_q q_dot = 0 (eqs 12-16) and their null space (eq. 17).
    A_q = sp.Matrix([[sp.sin(alpha), -sp.cos(alpha), 0, 0, 0, 0],
                     [sp.cos(alpha), sp.sin(alpha), b, 0, -r, 0],
                     [sp.cos(alpha), sp.sin(alpha), -b, 0, 0, -r]])
    S_q = sp.Matrix([[sp.cos(alpha), 0, 0],
                     [sp.sin(alpha), 0, 0],
                     [0, 1, 0],
                     [0, 0, 1],
                     [1 / r, b / r, 0],
                     [1 / r, -b / r, 0]])
    assert _tidy(A_q * S_q) == sp.zeros(3, 3)

    qd_of_nu = dict(zip(qd, S_q * nu))
    S_q_dot = S_q.diff(alpha) * nu[1]  # S_q depends on alpha only
    M_hat = _tidy(S_q.T * M * S_q)
    V_hat = _tidy(S_q.T * V * S_q)
    H_hat = _tidy(S_q.T * (M * S_q_dot * nu + H.subs(qd_of_nu)))
    E_hat = _tidy(S_q.T * E)
    return Derivation(rotor, equations, M, V, H, E, A_q, S_q, M_hat, V_hat, H_hat, E_hat)


@functools.lru_cache(maxsize=None)
def reduced_state_derivative(rotor: str = "lab") -> sp.Matrix:
    """nu_dot = M_hat^-1 (E_hat tau - V_hat nu - H_hat), as a sympy column."""
    d = derive(rotor)
    return d.M_hat.LUsolve(d.E_hat * sp.Matrix([T_r, T_l]) - d.V_hat * nu - d.H_hat)


@functools.lru_cache(maxsize=None)
def numeric_dynamics(rotor: str = "lab", module: str = "numpy"):
    """nu_dot(alpha, theta, v, alpha_dot, theta_dot, T_r, T_l, *params) as a plain function.

    It is the sympy solution of M_hat nu_dot = E_hat tau - V_hat nu - H_hat,
    turned into code that uses ``sin``/``cos`` only; ``params`` in the order of
    ``DYNAMIC_PARAMS``. With ``module="numpy"`` it evaluates on ``float``,
    ``AutoDiffXd`` and ``symbolic.Expression`` alike; ``module="math"`` is the
    same code for Python floats only, about twice as fast.
    """
    if module not in ("numpy", "math"):
        raise InputError(f"module must be 'numpy' or 'math', got {module!r}")
    params = [SYMBOLS[k] for k in DYNAMIC_PARAMS]
    args = [q[2], q[3], *nu, T_r, T_l, *params]
    return sp.lambdify(args, list(reduced_state_derivative(rotor)), modules=module, cse=True)


def dynamics_source(rotor: str = "lab", module: str = "numpy") -> str:
    """The Python source of :func:`numeric_dynamics` (a function ``_lambdifygenerated``
    that uses only ``sin`` and ``cos``), as :mod:`twabr_drake.model.dynamics` caches it."""
    source = inspect.getsource(numeric_dynamics(rotor, module))
    names = set(re.findall(r"\b([A-Za-z_][A-Za-z_0-9.]*)\(", source)) - {"_lambdifygenerated"}
    if not names <= {"sin", "cos"}:
        raise RuntimeError(f"generated dynamics call {sorted(names)}; the cache provides only sin and cos")
    return source


def lab_equations() -> sp.Matrix:
    """Lab Eq1-Eq6 exactly as printed (typos included), as ``lhs - rhs``."""
    s = SYMBOLS
    M, m, l, g, r = s["M"], s["m"], s["l"], s["g"], s["r"]
    Jxx, Jyy, Jzz, Jwa, Jwd, Jra, Jrd, gamma, c_r, c_l = (
        s[k] for k in ("Jxx", "Jyy", "Jzz", "Jwa", "Jwd", "Jra", "Jrd", "gamma", "c_r", "c_l"))
    alpha, theta = q[2], q[3]
    a_d, th_d, br_d, bl_d = qd[2:]
    x_dd, y_dd, a_dd, th_dd, br_dd, bl_dd = qdd
    sa, ca, st, ct = sp.sin(alpha), sp.cos(alpha), sp.sin(theta), sp.cos(theta)
    eq1 = (M * x_dd - M * l * ca * st * a_d**2 - M * l * ca * st * th_d**2 + M * l * ca * ct * th_dd
           - M * l * sa * st * a_dd - 2 * M * l * sa * ct * th_d * a_d)
    eq2 = (M * y_dd - M * l * sa * st * a_d**2 - M * l * sa * st * th_d**2 + M * l * ca * st * a_dd
           + M * l * sa * ct * th_dd + 2 * M * l * ca * ct * th_d * a_d)
    eq3 = ((2 * Jrd + 2 * Jwd + Jxx - Jxx * ct**2 + Jzz * ct**2 + M * l**2 - M * l**2 * ct**2) * a_dd
           + M * l * ca * st * y_dd
           + (2 * Jxx * ct * st - 2 * Jzz * ct * st + 2 * M * l**2 * ct * st) * th_d * a_d
           - M * l * sa * st * x_dd)
    eq4 = ((c_l + c_r) * th_d - c_l * bl_d - c_r * br_d + (Jyy + M * l**2) * th_dd
           + (Jzz * ct * st - Jxx * ct * st - M * l**2 * ct * st) * a_d**2 - m * g * l * st
           + M * l * ca * ct * x_dd + M * l * sa * ct * y_dd - (-T_l - T_r))
    eq5 = (Jra * gamma**2 + m * r**2 + Jwa) * br_dd + c_r * br_d - c_r * th_d - T_r
    eq6 = (Jra * gamma**2 + m * r**2 + Jwa) * bl_dd + c_l * bl_d - c_l * th_d - T_l
    return sp.Matrix([eq1, eq2, eq3, eq4, eq5, eq6])
