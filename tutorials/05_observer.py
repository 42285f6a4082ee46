# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 5. The state observer (lab 4.1.2, Q4)
#
# The robot measures only y = [x, alpha, theta] (wheel encoders and the IMU).
# The Luenberger observer
#
#     xi(k+1) = A_d xi(k) + B_d u(k) + L (y(k) - C_d xi(k))
#
# has the error dynamics e(k+1) = (A_d - L C_d) e(k). (The lab prints
# `L (C_d xi - y)` and `A_d + L C_d`: with that sign the error grows, as shown below.)
# L is found "similar to Q3": placing the poles of the dual pair (A_d', C_d').

# %%
import matplotlib.pyplot as plt
import numpy as np

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize, observability, output_matrix
from twabr_drake.controllers.pole_placement import DEFAULT_OBSERVER_POLES
from twabr_drake.estimation.observer import design_observer
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import STATE_NAMES
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.simulation.plotting import plot_closed_loop

np.set_printoptions(precision=4, suppress=True, linewidth=120)
params = load_params()
Ts = params.sample_time
A_d, B_d = discretize(*linearize(params), Ts)
C_d = output_matrix()
print("observable from [x, alpha, theta]:", observability(A_d, C_d))

# %%
L = design_observer(A_d, C_d, DEFAULT_OBSERVER_POLES, Ts)
print("L =\n", L)
print("|eig(A_d - L C_d)| =", np.sort(np.abs(np.linalg.eigvals(A_d - L @ C_d))))
print("|eig(A_d + L C_d)| (the lab's sign) =", np.sort(np.abs(np.linalg.eigvals(A_d + L @ C_d))))
assert np.max(np.abs(np.linalg.eigvals(A_d - L @ C_d))) < 1 < np.max(np.abs(np.linalg.eigvals(A_d + L @ C_d)))

# %% [markdown]
# ## Control on the estimate, nonlinear plant
# The observer starts at zero while the robot starts at 0.15 rad.

# %%
r = simulate_closed_loop(params, LoopOptions("observer"), theta0=0.15, duration=1.0)
e = r.logs["state"] - r.logs["estimate"]
fig, ax = plt.subplots(figsize=(8, 3.5))
for i, name in enumerate(STATE_NAMES):
    ax.plot(r.t, e[i], label=f"e_{name}")
ax.set(xlabel="t [s]", ylabel="x - xi", title="estimation error on the nonlinear plant")
ax.legend(ncol=3)
ax.grid(True)
plt.show()
assert np.max(np.abs(e[:, r.t > 0.6])) < 2e-3

# %% [markdown]
# ## The 1 m, pi/2 step with quantized encoders and a noisy IMU

# %%
noisy = simulate_closed_loop(params, LoopOptions("observer", noise=SensorNoise()), 0.0, (1.0, np.pi / 2), 10.0)
plot_closed_loop(noisy, title="observer-based control, sensor noise", torque_limit=params.torque_limit)
plt.show()
print("final error:", np.array(noisy.metrics["final_error"]))
assert abs(noisy.metrics["final_error"][0]) < 5e-3 and abs(noisy.metrics["final_error"][1]) < 5e-3

# %% [markdown]
# ## With a noisy IMU, a steady-state Kalman filter weighs the sensors by their noise

# %%
kalman = simulate_closed_loop(params, LoopOptions("observer", estimator="kalman", noise=SensorNoise()),
                              0.0, (1.0, np.pi / 2), 10.0)
for name, run in (("Luenberger", noisy), ("Kalman", kalman)):
    err = run.logs["state"][4] - run.logs["estimate"][4]
    print(f"{name:>10}: RMS tilt estimation error after 3 s = {np.sqrt(np.mean(err[run.t > 3] ** 2)):.2e} rad")
