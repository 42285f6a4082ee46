# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 6. Damping the hanging pendulum (lab topic 4)
#
# Linearize at theta = pi. The body hangs below the axle: a lightly damped
# pendulum. A state feedback (acting on x - x_eq, with x_eq the downward state)
# moves the pendulum pair to damping ratio 0.7 at the same natural frequency.

# %%
import matplotlib.pyplot as plt
import numpy as np

from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.downward import design_downward_damping, pendulum_mode
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import THETA
from twabr_drake.simulation.downward import log_decrement_damping, simulate_downward
from twabr_drake.reporting.figures import show

np.set_printoptions(precision=4, suppress=True, linewidth=120)
HERE = globals().get("__file__")  # this file when run as a script; figures are saved beside it headless
params = load_params()
A, B = linearize(params, "downward")
wn, zeta = pendulum_mode(A)
print(f"hanging pendulum: natural frequency {wn:.3f} rad/s, damping ratio {zeta:.4f}")

# %%
design = design_downward_damping(params, zeta=0.7)
print("K =\n", design.K)
print(f"damping ratio before {design.damping_before:.4f}, after {design.damping_after:.4f}")
assert design.damping_after > 10 * design.damping_before

# %% [markdown]
# ## On the nonlinear plant: released at 0.3 rad from hanging

# %%
t0, s0 = simulate_downward(params, None, 0.3, 3.0)
t1, s1 = simulate_downward(params, design, 0.3, 3.0)
plt.plot(t0, s0[THETA] - np.pi, label="motors off")
plt.plot(t1, s1[THETA] - np.pi, label="damping controller")
plt.xlabel("t [s]")
plt.ylabel("theta - pi [rad]")
plt.legend()
plt.grid(True)
show(plt.gcf(), "released", HERE)
print("damping ratio measured by log decrement, motors off:", round(log_decrement_damping(s0[THETA] - np.pi), 4))
assert np.max(np.abs(s1[THETA, t1 > 1] - np.pi)) < 0.01 < np.max(np.abs(s0[THETA, t0 > 1] - np.pi))

# %% [markdown]
# ## Try it
# Ask for another damping ratio and measure what the nonlinear plant gives.

# %%
zeta_try = 0.3  # try 0.1 or 0.9
t_try, s_try = simulate_downward(params, design_downward_damping(params, zeta=zeta_try), 0.3, 3.0)
print(f"asked zeta = {zeta_try}; |theta - pi| after 1 s: {np.max(np.abs(s_try[THETA, t_try > 1] - np.pi)):.4f} rad")
