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
from twabr_drake.controllers.pole import DEFAULT_OBSERVER_POLES
from twabr_drake.estimation.observer import design_observer
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import STATE_NAMES, STATE_UNITS
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.reporting.analysis_plots import plot_analysis
from twabr_drake.simulation.analyze import analyze_closed_loop
from twabr_drake.reporting.figures import show
from twabr_drake.reporting.plotting import plot_closed_loop

np.set_printoptions(precision=4, suppress=True, linewidth=120)
HERE = globals().get("__file__")  # this file when run as a script; figures are saved beside it headless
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
# ## The observer-based loop: `twabr analyze --controller observer`
# By the separation principle the loop's 12 poles are the controller's
# eig(A_d - B_d K) and the observer's eig(A_d - L C_d). The observer costs
# margin: compare the disk and delay margins with tutorial 04's full-state loop.

# %%
analysis = analyze_closed_loop(params, LoopOptions("observer"))
report = analysis.report
show(plot_analysis(analysis), "analyze", HERE)
loop_z = np.array(report["loop_poles_z"])[:, 0]
both = np.concatenate([np.array(report["closed_loop_poles_z"])[:, 0], np.array(report["observer_poles_z"])[:, 0]])
assert np.allclose(np.sort(loop_z), np.sort(both), atol=1e-7)
full_state = analyze_closed_loop(params, LoopOptions("pole"), nonlinear=False).report
for name, r in (("full state", full_state), ("observer", report)):
    print(f"{name:>10}: disk margin +-{r['disk_margin_gain_db'][1]:.2f} dB / +-{r['disk_margin_phase_deg']:.1f} deg, "
          f"delay margin {r['delay_margin_samples']} samples")
assert report["delay_margin_samples"] <= full_state["delay_margin_samples"]

# %% [markdown]
# ## Control on the estimate, nonlinear plant
# The observer starts at zero while the robot starts at 0.15 rad. The errors of
# the six states have different units and sizes (the tilt rate's is largest: the
# observer learns theta_dot only through theta), so each has its own panel.

# %%
r = simulate_closed_loop(params, LoopOptions("observer"), theta0=0.15, duration=1.0)
e = r.logs["state"] - r.logs["estimate"]
fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True, constrained_layout=True)
for i, ax in enumerate(axes.T.flat):  # columns: position, heading, tilt; rows: the value, its rate
    ax.plot(r.t, e[i], color=f"C{i}")
    ax.axhline(0, color="k", lw=0.6)
    ax.set(title=f"error of {STATE_NAMES[i]}", ylabel=f"{STATE_NAMES[i]} - xi_{STATE_NAMES[i]} [{STATE_UNITS[i]}]")
    ax.grid(True)
for ax in axes[-1]:
    ax.set_xlabel("t [s]")
fig.suptitle("estimation error x - xi on the nonlinear plant (observer from zero, robot from 0.15 rad)")
show(fig, "estimation_error", HERE)
for i, name in enumerate(STATE_NAMES):
    print(f"peak |e_{name}| = {np.max(np.abs(e[i])):.3g} {STATE_UNITS[i]}")
assert np.max(np.abs(e[:, r.t > 0.6])) < 2e-3

# %% [markdown]
# ## The 1 m, pi/2 step with quantized encoders and a noisy IMU

# %%
noisy = simulate_closed_loop(params, LoopOptions("observer", noise=SensorNoise()), 0.0, (1.0, np.pi / 2), 10.0)
show(plot_closed_loop(noisy, title="observer-based control, sensor noise", torque_limit=params.torque_limit),
     "noisy_step", HERE)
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

# %% [markdown]
# ## Try it
# Faster observer poles track the true state sooner but pass more sensor noise
# on to the torque; slower ones lose margin. Change them and compare.

# %%
my_observer_poles = (-40, -42, -44, -46, -48, -50)  # 1/s; try (-10, -11, -12, -13, -14, -15)
try_run = simulate_closed_loop(params, LoopOptions("observer", observer_poles=my_observer_poles, noise=SensorNoise()),
                               0.0, (1.0, np.pi / 2), 5.0)
try_margins = analyze_closed_loop(params, LoopOptions("observer", observer_poles=my_observer_poles),
                                  nonlinear=False).report
torque_rms = np.sqrt(np.mean(np.diff(try_run.logs["torque"], axis=1) ** 2))
print(f"torque jitter (RMS sample-to-sample) {torque_rms:.2e} N m, delay margin "
      f"{try_margins['delay_margin_samples']} samples, fell: {try_run.metrics['fell']}")
