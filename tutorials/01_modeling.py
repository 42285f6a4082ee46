# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 1. Modeling the TWABR by Euler-Lagrange (lab section 2)
#
# The robot has six generalized coordinates q = [x, y, alpha, theta, beta_r, beta_l]:
# the axle midpoint on the floor, the heading, the body tilt and the two wheel angles.
# We write the energies (lab eqs 1-7), let sympy do the Lagrangian (eq. 8), and
# eliminate the three no-slip constraints with the null-space matrix S_q
# (eqs 12-19). Nothing below is typed in from the lab's Eq1-Eq6: they are derived,
# and then compared with the printed ones.

# %%
import sympy as sp

from twabr_drake.model import derivation as dv

KE, PE, D = dv.energies("lab")
print("PE_s =", PE)
print("D    =", D)

# %% [markdown]
# ## The six equations of motion, M(q) q_ddot + V q_dot + H = E tau (eq. 10)

# %%
d = dv.derive("lab")
for i, eq in enumerate(d.equations, start=1):
    print(f"Eq{i}: {sp.simplify(eq)} = 0\n")

# %% [markdown]
# ## Comparing with the lab's printed equations
#
# The difference of our equations and the lab's printed Eq1-Eq6 is zero except in
# Eq4, where the lab prints `m g l sin(theta)` for `M g l sin(theta)` (the potential
# energy of eq. 6 is the body's). The module docstring of
# `twabr_drake.model.derivation` lists every typo found in the lab text.

# %%
difference = sp.simplify(d.equations - dv.lab_equations())
print(difference.T)
S = dv.SYMBOLS
assert difference[3] == sp.simplify((S["m"] - S["M"]) * S["g"] * S["l"] * sp.sin(dv.q[3]))
assert all(difference[i] == 0 for i in (0, 1, 2, 4, 5))

# %% [markdown]
# ## Eliminating the no-slip constraints
# A_q q_dot = 0 (eq. 16); q_dot = S_q nu with nu = [v, alpha_dot, theta_dot] (eq. 17).

# %%
assert sp.simplify(d.A_q * d.S_q) == sp.zeros(3, 3)
print("M_hat =")
sp.pprint(d.M_hat)
print("V_hat =")
sp.pprint(d.V_hat)
print("H_hat =")
sp.pprint(d.H_hat)
print("E_hat =")
sp.pprint(d.E_hat)

# %% [markdown]
# M_hat does not depend on the heading alpha, and at theta = 0 it couples the
# forward motion and the tilt only through M l: the wheels' yaw motion is
# separate. With the rotor turning relative to the body (NXTway-GS convention),
# the rotor inertia also couples v and theta:

# %%
sp.pprint(dv.derive("relative").M_hat - d.M_hat)

# %% [markdown]
# ## Try it
# Which terms does the rotor convention change? Pick a convention and compare
# the reduced mass matrix with the lab's ("lab" against "relative").

# %%
rotor = "relative"  # try "lab"
print(f"M_hat({rotor}) - M_hat(lab) =")
sp.pprint(dv.derive(rotor).M_hat - d.M_hat)
