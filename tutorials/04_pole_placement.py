# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 4. Pole placement with reference tracking (lab 4.1.1, Q3)
#
# 1. Choose stable continuous poles s_i, map them to z_i = e^{s_i Ts}.
# 2. Place them: K with eig(A_d - B_d K) = {z_i} (MATLAB's `place`; here
#    scipy's robust multi-input placement).
# 3. Track y = [x, alpha] with N = [C_d (I - (A_d - B_d K))^-1 B_d]^-1 (eq. 26).
# 4. Close the loop around the *nonlinear* plant in a Drake diagram, with the
#    torque limit, and check it.

# %%
import numpy as np

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.pole import (DEFAULT_POLES, discrete_poles, place_discrete,
                                                    reference_gain)
from twabr_drake.model.params import load_params
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.reporting.analysis_plots import plot_analysis
from twabr_drake.simulation.analyze import analyze_closed_loop
from twabr_drake.reporting.figures import show
from twabr_drake.reporting.plotting import plot_closed_loop

np.set_printoptions(precision=4, suppress=True, linewidth=120)
HERE = globals().get("__file__")  # this file when run as a script; figures are saved beside it headless
params = load_params()
Ts = params.sample_time
A, B = linearize(params)
A_d, B_d = discretize(A, B, Ts)

# %% [markdown]
# ## Poles: s-plane to z-plane

# %%
s = np.array(DEFAULT_POLES)
z = discrete_poles(s, Ts)
print("s =", s)
print("z =", z.real)
assert np.all(np.abs(z) < 1)

# %% [markdown]
# ## K and N

# %%
K = place_discrete(A_d, B_d, s, Ts)
N = reference_gain(A_d, B_d, K)
print("K =\n", K)
print("N =\n", N)
closed = np.sort(np.linalg.eigvals(A_d - B_d @ K).real)
print("eig(A_d - B_d K) =", closed)
assert np.allclose(closed, np.sort(z.real), atol=1e-8)

# %% [markdown]
# ## Closed loop on the nonlinear plant
# From a 0.15 rad tilt, then a step to x_r = 1 m and alpha_r = pi/2.

# %%
balance = simulate_closed_loop(params, LoopOptions("pole"), theta0=0.15, duration=5.0)
print("balancing from 0.15 rad:", {k: balance.metrics[k] for k in ("settling_time", "max_abs_torque", "fell")})
assert not balance.metrics["fell"] and balance.metrics["settling_time"] < 4

step = simulate_closed_loop(params, LoopOptions("pole"), theta0=0.0, reference=(1.0, np.pi / 2), duration=10.0)
show(plot_closed_loop(step, title="pole placement: 1 m, pi/2 step", torque_limit=params.torque_limit), "step", HERE)
err = step.metrics["final_error"]
print("final error [x - x_r, alpha - alpha_r, theta] =", np.array(err))
assert abs(err[0]) < 1e-3 and abs(err[1]) < 1e-3

# %% [markdown]
# ## The designed loop at a glance: `twabr analyze --controller pole`
# Pole maps in z and s, the linear closed-loop step beside the nonlinear
# plant's, and the margins at the plant input. The open loop is unstable, so
# the margins are those of the closed loop: the disk margin (both wheels at
# once), each wheel's gain range and phase margin with the other wheel's loop
# closed (less gain also makes it fall), and how many samples of extra delay it
# tolerates. From a shell: `twabr analyze --controller pole --plot pole.png`.

# %%
analysis = analyze_closed_loop(params, LoopOptions("pole"))
report = analysis.report
show(plot_analysis(analysis), "analyze", HERE)
print("closed-loop poles s:", np.array(report["closed_loop_poles_s"])[:, 0])
print("disk margin: gain %+.2f / %+.2f dB, phase +-%.1f deg" % (*report["disk_margin_gain_db"],
                                                               report["disk_margin_phase_deg"]))
print("per-wheel gain margins [dB]:", np.round(report["gain_margins_db"], 2))
print("delay margin:", report["delay_margin_samples"], "samples")
print("linear x step:", {k: round(v, 3) for k, v in report["step_info"]["linear"]["x"].items()
                         if k in ("RiseTime", "SettlingTime", "Overshoot")})
assert np.allclose(np.sort(np.array(report["closed_loop_poles_s"])[:, 0]), np.sort(s), atol=1e-5)
assert report["delay_margin_samples"] >= 1

# %% [markdown]
# ## Faster poles ask for more torque than the motors have
# The torque limit (0.4 N m) then clips the command: pole placement knows nothing
# of it. This is what MPC (tutorial 07) fixes.

# %%
fast = simulate_closed_loop(params, LoopOptions("pole", poles=(-6, -7, -8, -9, -25, -30)), 0.0, (1.0, np.pi / 2), 10.0)
print("saturated fraction of samples:", fast.metrics["saturated_fraction"])
print("max |theta|: default %.3f rad, fast %.3f rad" % (step.metrics["max_abs_theta"], fast.metrics["max_abs_theta"]))
assert fast.metrics["saturated_fraction"] > 0

# %% [markdown]
# ## See it move
# `write_animation` replays the run in Drake's Meshcat (the 3-D model of
# `twabr_drake.model.urdf.robot_urdf`) and saves it as one self-contained HTML
# file, written next to this notebook: open `04_pole_placement.html` in a
# browser (no server, no network). The same from the shell:
# `twabr simulate --ref-x 1 --ref-alpha 1.5708 --animate run.html`.

# %%
from twabr_drake.reporting.animation import start_meshcat, write_animation

html = write_animation("04_pole_placement.html", step, params, start_meshcat())  # Drake picks a free port
print("animation:", html.resolve())
assert html.stat().st_size > 100_000

# %% [markdown]
# ## Try it
# Choose your own poles: faster ones settle sooner in the linear model, until
# the torque limit bites on the nonlinear plant (the saturated fraction grows
# and the nonlinear step parts from the linear one).

# %%
my_poles = (-4, -5, -6, -7, -15, -20)  # 1/s; try (-8, -9, -10, -11, -30, -35)
mine = analyze_closed_loop(params, LoopOptions("pole", poles=my_poles), duration=5.0)
run = simulate_closed_loop(params, LoopOptions("pole", poles=my_poles), 0.0, (1.0, np.pi / 2), 5.0)
print("linear settling x: %.2f s, nonlinear: %s s; saturated %.0f %% of samples; delay margin %d samples" % (
    mine.report["step_info"]["linear"]["x"]["SettlingTime"],
    mine.report["step_info"]["nonlinear"]["x"]["SettlingTime"] if not run.metrics["fell"] else "fell,",
    100 * run.metrics["saturated_fraction"], mine.report["delay_margin_samples"]))
show(plot_analysis(mine), "try_it", HERE)
