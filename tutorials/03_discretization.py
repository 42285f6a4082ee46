# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 3. Discretization (lab section 3.2, Q2)
#
# The controller runs every T = 10 ms. With the input held between samples
# (zero-order hold), the exact discrete model is
# A_d = e^{A T}, B_d = (int_0^T e^{A s} ds) B. Drake's
# `DiscreteTimeApproximation` computes it; MATLAB's `c2d` is
# `scipy.signal.cont2discrete` or `control.sample_system` in Python.

# %%
import control
import matplotlib.pyplot as plt
import numpy as np
import scipy.signal

from twabr_drake.analysis.discretize import discretize, discretize_system
from twabr_drake.analysis.linearize import linearize
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import THETA
from twabr_drake.reporting.figures import show

np.set_printoptions(precision=5, suppress=True, linewidth=120)
HERE = globals().get("__file__")  # this file when run as a script; figures are saved beside it headless
params = load_params()
Ts = params.sample_time
A, B = linearize(params)
A_d, B_d = discretize(A, B, Ts)
print("A_d =\n", A_d)
print("B_d =\n", B_d)

# %% [markdown]
# ## Checking against c2d

# %%
A_s, B_s, *_ = scipy.signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 2))), Ts, method="zoh")
sys_d = control.sample_system(control.ss(A, B, np.eye(6), np.zeros((6, 2))), Ts, method="zoh")
print("max |A_d - scipy| =", np.abs(A_d - A_s).max(), " max |B_d - control| =", np.abs(B_d - sys_d.B).max())
assert np.allclose(A_d, A_s, atol=1e-12) and np.allclose(B_d, sys_d.B, atol=1e-12)

# %% [markdown]
# ## Poles map by z = e^{s T}
# The unstable pole s = 9.8 /s becomes z = e^{9.8 T} > 1, outside the unit circle.

# %%
z = np.linalg.eigvals(A_d)
s = np.linalg.eigvals(A)
print("z:", np.sort(np.abs(z)))
assert np.allclose(np.sort(np.abs(z)), np.sort(np.abs(np.exp(s * Ts))))

# %% [markdown]
# ## The discrete and continuous models agree at the samples
# A short torque pulse (the discrete model holds it over each sample).

# %%
system = discretize_system(A, B, Ts)
n = 40
u = np.zeros((n, 2))
u[:5] = 0.05
x = np.zeros((n + 1, 6))
for k in range(n):
    x[k + 1] = A_d @ x[k] + B_d @ u[k]
t_fine = np.linspace(0, n * Ts, 20 * n + 1)
u_fine = u[np.minimum((t_fine / Ts + 1e-9).astype(int), n - 1)]
_, _, x_cont = scipy.signal.lsim((A, B, np.eye(6), np.zeros((6, 2))), u_fine, t_fine, interp=False)
plt.plot(t_fine, x_cont[:, THETA], label="continuous, ZOH input")
plt.step(np.arange(n + 1) * Ts, x[:, THETA], "o", where="post", label="discrete A_d, B_d")
plt.xlabel("t [s]")
plt.ylabel("theta [rad]")
plt.legend()
plt.grid(True)
show(plt.gcf(), "zoh", HERE)
assert np.allclose(x[:, THETA], x_cont[::20, THETA], atol=1e-6 * np.abs(x[:, THETA]).max())
print("time period of the Drake system:", system.time_period())

# %% [markdown]
# ## Try it
# A slower sample time moves every pole: z = e^{s Ts}. The unstable pole goes
# further outside the unit circle, and the loop has less time to catch it.

# %%
Ts_try = 0.05  # s; try 0.002
A_d_try, _ = discretize(A, B, Ts_try)
print(f"Ts = {Ts_try} s: largest |z| = {np.max(np.abs(np.linalg.eigvals(A_d_try))):.4f} "
      f"(Ts = {Ts} s: {np.max(np.abs(z)):.4f})")
