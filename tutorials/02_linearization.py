# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 2. Linearization (lab section 3.1, Q1)
#
# The nonlinear model is a Drake `LeafSystem` that supports `AutoDiffXd`, so
# Drake's `Linearize` differentiates it exactly at an equilibrium. State
# x = [x, v, alpha, alpha_dot, theta, theta_dot], input u = [T_r, T_l].

# %%
import matplotlib.pyplot as plt
import numpy as np
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from twabr_drake.analysis.linearize import controllability, linearize, observability, output_matrix
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import STATE_NAMES, THETA, TwabrPlant, set_initial_state
from twabr_drake.reporting.figures import show

np.set_printoptions(precision=4, suppress=True, linewidth=120)
HERE = globals().get("__file__")  # this file when run as a script; figures are saved beside it headless
params = load_params()  # the BalanceBug
A, B = linearize(params, "upright")
print("A =\n", A)
print("B =\n", B)

# %% [markdown]
# ## The expressions of A and B (Q1)
# Q1 asks for A and B in the robot's parameters. The same linearization done
# symbolically: the Jacobians of the reduced dynamics (lab eq. 19, solved for
# nu_dot) at theta = 0, at rest, with zero torque. In a notebook they print as
# LaTeX; as a script, as text.

# %%
import sympy as sp  # noqa: E402

from twabr_drake.model import derivation as dv  # noqa: E402

nu_dot = dv.reduced_state_derivative("lab")
x_s, alpha_s, theta_s = dv.q[0], dv.q[2], dv.q[3]
v_s, alpha_dot_s, theta_dot_s = dv.nu
state_s = [x_s, v_s, alpha_s, alpha_dot_s, theta_s, theta_dot_s]
f_s = sp.Matrix([v_s, nu_dot[0], alpha_dot_s, nu_dot[1], theta_dot_s, nu_dot[2]])
upright = {theta_s: 0, v_s: 0, alpha_dot_s: 0, theta_dot_s: 0, dv.T_r: 0, dv.T_l: 0}
A_sym = f_s.jacobian(state_s).subs(upright).applyfunc(sp.factor)
B_sym = f_s.jacobian([dv.T_r, dv.T_l]).subs(upright).applyfunc(sp.factor)


def show_math(label, row, col, expr):
    """One entry, as LaTeX in a notebook and as text in a script."""
    try:
        from IPython.display import Math, display

        get_ipython()  # noqa: F821 - defined only in IPython/Jupyter
        names = ",".join(sp.latex(sp.Symbol(name)) for name in (row, col))
        display(Math(f"{label}_{{{names}}} = {sp.latex(expr)}"))
    except (ImportError, NameError):
        print(f"{label}[{row}, {col}] = {expr}")


for matrix, label, cols in ((A_sym, "A", STATE_NAMES), (B_sym, "B", ("T_r", "T_l"))):
    for (i, j), entry in np.ndenumerate(np.array(matrix.tolist(), dtype=object)):
        if entry != 0:
            show_math(label, STATE_NAMES[i], cols[j], entry)

# The symbolic matrices, evaluated at the BalanceBug's numbers, are Drake's A and B.
values = {dv.SYMBOLS[k]: getattr(params, k) for k in dv.DYNAMIC_PARAMS}
assert np.allclose(np.array(A_sym.subs(values), dtype=float), A, rtol=1e-9, atol=1e-9)
assert np.allclose(np.array(B_sym.subs(values), dtype=float), B, rtol=1e-9, atol=1e-9)

# %% [markdown]
# ## Open-loop poles
# One unstable pole (the pendulum falling), two integrators (distance and
# heading), and stable poles of the wheel velocity and the yaw rate.

# %%
poles = np.linalg.eigvals(A)
print("poles:", np.sort(poles.real))
assert np.sum(poles.real > 1e-9) == 1
assert np.sum(np.abs(poles) < 1e-9) == 2

# %% [markdown]
# ## Controllability and observability from the sensors [x, alpha, theta]

# %%
C = output_matrix()
print(controllability(A, B))
print(observability(A, C))
assert controllability(A, B).full_rank and observability(A, C).full_rank

# %% [markdown]
# ## The nonlinear plant beside the linear model
# From a 0.02 rad tilt and no torque, the robot falls. While the tilt is small,
# the linear model predicts the nonlinear motion; then the two part ways.

# %%
builder = DiagramBuilder()
plant = builder.AddSystem(TwabrPlant(params))
zero = builder.AddSystem(ConstantVectorSource([0.0, 0.0]))
builder.Connect(zero.get_output_port(), plant.get_input_port(0))
log = builder.AddSystem(VectorLogSink(6, publish_period=0.005))
builder.Connect(plant.GetOutputPort("state"), log.get_input_port())
sim = Simulator(builder.Build())
x0 = np.zeros(6)
x0[THETA] = 0.02
set_initial_state(plant, sim.get_mutable_context(), x0)
sim.AdvanceTo(0.8)
t, X = log.FindLog(sim.get_context()).sample_times(), log.FindLog(sim.get_context()).data()
X_lin = np.array([scipy.linalg.expm(A * tk) @ x0 for tk in t]).T

fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
ax[0].plot(t, X[THETA], label="nonlinear")
ax[0].plot(t, X_lin[THETA], "--", label="linear")
ax[0].set(xlabel="t [s]", ylabel="theta [rad]", ylim=(-0.1, 2.0), title="tilt")
ax[1].plot(t, X[0], label="nonlinear")
ax[1].plot(t, X_lin[0], "--", label="linear")
ax[1].set(xlabel="t [s]", ylabel="x [m]", ylim=(-0.5, 0.1), title="distance")
for a in ax:
    a.legend()
    a.grid(True)
show(fig, "falling", HERE)

small = np.abs(X_lin[THETA]) < 0.1
assert np.max(np.abs(X[THETA, small] - X_lin[THETA, small])) < 0.005
assert np.max(X[THETA]) > np.pi / 2  # the robot falls over

# %% [markdown]
# ## The downward equilibrium
# Hanging below the axle the body is a lightly damped pendulum.

# %%
A_down, B_down = linearize(params, "downward")
eig = np.linalg.eigvals(A_down)
print("downward poles:", eig)
assert np.all(eig.real < 1e-12)
for name, row in zip(STATE_NAMES, A_down):
    print(f"{name:>10}", row)

# %% [markdown]
# ## Try it
# Change the height of the body's centre of mass l (or its mass M, or Jyy) and
# watch the unstable pole, the rate at which the robot falls, move.

# %%
l_try = 2 * params.l  # try 0.5 * params.l
A_try, _ = linearize(params.replace(l=l_try), "upright")
print(f"l = {l_try:.3f} m: unstable pole {np.max(np.linalg.eigvals(A_try).real):.3f} 1/s "
      f"(l = {params.l:.3f} m: {np.max(poles.real):.3f} 1/s)")
