# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 7. Model predictive control (lab 4.2, eqs 31-36)
#
# At every sample the controller
# 1. takes the current state (measured, or the observer's estimate),
# 2. predicts N samples ahead with the discrete model x(j+1) = A_d x(j) + B_d u(j) (eq. 31),
# 3. minimizes the tracking cost (eq. 36, with its missing minus sign restored)
#    subject to input bounds (eq. 35, the motors' 0.4 N m) and state bounds
#    (eq. 34: |theta| <= 0.35 rad, |v| <= 1.5 m/s, soft),
# 4. applies only the first input.
#
# The quadratic program is built once with Drake's `MathematicalProgram` and
# solved by DAQP (OSQP when DAQP is not installed: `settings.backend`); each sample only
# changes the initial state and the reference.

# %%
import matplotlib.pyplot as plt
import numpy as np

from twabr_drake.analysis.discretize import discretize
from twabr_drake.analysis.linearize import linearize
from twabr_drake.controllers.lqr import DEFAULT_Q, DEFAULT_R, design_lqr
from twabr_drake.controllers.mpc import MpcProblem, MpcSettings, reference_state
from twabr_drake.model.params import load_params
from twabr_drake.model.plant import THETA, X
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop
from twabr_drake.reporting.figures import show

np.set_printoptions(precision=4, suppress=True, linewidth=120)
HERE = globals().get("__file__")  # this file when run as a script; figures are saved beside it headless
params = load_params()
A_d, B_d = discretize(*linearize(params), params.sample_time)
settings = MpcSettings(horizon=20)
mpc = MpcProblem(A_d, B_d, params.torque_limit, settings)
print("decision variables:", mpc.prog.num_vars(), " constraints:", len(mpc.prog.GetAllConstraints()))

# %% [markdown]
# ## Terminal cost = the LQR cost-to-go, so unconstrained MPC is LQR
# With P from the discrete Riccati equation, where no bound is active the MPC's
# first input is exactly -K_lqr (x - x_bar).

# %%
K, P = design_lqr(A_d, B_d, DEFAULT_Q, DEFAULT_R)
x0 = np.array([0.0, 0.0, 0.0, 0.0, 0.03, 0.0])
sol = mpc.solve(x0, (0.0, 0.0))
print("MPC u0 =", sol.u, " LQR u =", -K @ x0, f" {settings.backend} iterations:", sol.iterations)
assert np.allclose(sol.u, -K @ x0, atol=1e-5)

# %% [markdown]
# ## Where the bounds bite: MPC beside pole placement of the same speed
# Fast weights (x to within 2 cm) give a loop whose poles, placed by pole
# placement, ask for far more than 0.4 N m: the saturated loop loses the robot.
# MPC knows the limit and keeps theta near its bound instead.
#
# **The horizon must see the braking.** To stop, the robot leans back; with the
# tilt bound the lean, and so the braking, is limited to about
# a = g tan(theta_max) (the steady lean that holds an acceleration a is
# tan theta = a / g). From the peak speed v that takes v / a seconds. A 20-sample
# horizon (0.2 s) is shorter than that: the MPC sees the bound too late, and its
# terminal cost (the LQR cost-to-go, which knows no bound) promises a braking the
# robot cannot do; so it keeps accelerating and overshoots the 1 m step by most
# of a metre. A horizon longer than the braking time (LONG_HORIZON below) plans
# the stop in time. The cell prints the run's peak speed, braking time and
# overshoot for both horizons.

# %%
FAST_Q = np.diag(1 / np.array([0.02, 0.5, 0.1, 1.0, 0.05, 1.0]) ** 2)
LONG_HORIZON = 60  # samples: 0.6 s at Ts = 10 ms
K_fast, _ = design_lqr(A_d, B_d, FAST_Q, DEFAULT_R)
poles = tuple(np.log(np.linalg.eigvals(A_d - B_d @ K_fast).astype(complex)) / params.sample_time)
step = (1.0, np.pi / 2)
pole = simulate_closed_loop(params, LoopOptions("pole", poles=poles), 0.0, step, 10.0)
# friction 0 turns off the MPC's tyre-force bound (on by default, mpc.friction = 1): this cell
# shows the tilt bound alone. With both soft bounds the MPC trades some tilt (0.42 rad here)
# for keeping the wheels' ground force within what the tyres hold.
short_mpc = simulate_closed_loop(params, LoopOptions("mpc", mpc={"Q": FAST_Q, "friction": 0.0,
                                                                 "horizon": settings.horizon}), 0.0, step, 10.0)
fast_mpc = simulate_closed_loop(params, LoopOptions("mpc", mpc={"Q": FAST_Q, "friction": 0.0,
                                                                "horizon": LONG_HORIZON}), 0.0, step, 10.0)
brake_accel = params.g * np.tan(settings.theta_max)  # m/s^2, the most the tilt bound lets it brake
braking = {}
for name, run, N in (("short", short_mpc, settings.horizon), ("long", fast_mpc, LONG_HORIZON)):
    v_peak = run.logs["state"][1].max()
    braking[name] = v_peak / brake_accel
    print(f"MPC N = {N} ({N * params.sample_time:.2f} s): peak speed {v_peak:.2f} m/s, braking at the tilt bound "
          f"takes >= {braking[name]:.2f} s, peak x {run.logs['state'][X].max():.3f} m "
          f"(overshoot {100 * (run.logs['state'][X].max() - 1):.0f} %)")

runs = (("pole placement", pole), (f"MPC N = {settings.horizon}", short_mpc), (f"MPC N = {LONG_HORIZON}", fast_mpc))
fig, ax = plt.subplots(1, 3, figsize=(15, 4), constrained_layout=True)
for name, run in runs:
    ax[0].plot(run.t, run.logs["state"][X], label=name)
    ax[1].plot(run.t, run.logs["state"][THETA], label=name)
    ax[2].step(run.t, run.logs["torque"][0], where="pre", label=name)
ax[0].axhline(1.0, color="k", ls="--", lw=1, label="reference")
for sign in (1, -1):
    ax[1].axhline(sign * settings.theta_max, color="r", ls="--", lw=1)
    ax[2].axhline(sign * params.torque_limit, color="r", ls="--", lw=1)
ax[0].set(title="distance: a 1 m step", xlabel="t [s]", ylabel="x [m]")
ax[1].set(title="tilt (bound dashed)", xlabel="t [s]", ylabel="theta [rad]", ylim=(-1.7, 1.7))
ax[2].set(title="right wheel torque (limit dashed)", xlabel="t [s]", ylabel="T_r [N m]", xlim=(0, 3))
for a in ax:
    a.grid(True)
    a.legend()
show(fig, "mpc_vs_pole", HERE)

print("pole placement: fell", pole.metrics["fell"], " saturated", round(pole.metrics["saturated_fraction"], 2))
print("MPC: max |theta| = %.3f rad, final error" % fast_mpc.metrics["max_abs_theta"],
      np.array(fast_mpc.metrics["final_error"]))
assert pole.metrics["max_abs_theta"] > settings.theta_max + 0.2
assert fast_mpc.metrics["max_abs_theta"] < settings.theta_max + 0.03
assert abs(fast_mpc.metrics["final_error"][0]) < 1e-3
# the explanation holds on this run: the short horizon is shorter than the braking, the long one longer
assert settings.horizon * params.sample_time < braking["short"] and braking["long"] < LONG_HORIZON * params.sample_time
assert short_mpc.logs["state"][X].max() > 1.5 and fast_mpc.logs["state"][X].max() < 1.15

# %% [markdown]
# ## Constraint activity and solver effort over the run
# The solve time is wall-clock time, measured around each solve. Some solves take
# longer than the sample time Ts (the red line): on the robot that would be a
# missed deadline. Which and why: the first solve starts cold (no warm start:
# many iterations) and the solves where a bound becomes active take tens of
# iterations, while most take one or two. The cell prints the solver's median time
# per iteration from the run, and for each solve over Ts its iterations and what
# they would cost at that median rate: when the time is many times the work, the
# process was waiting for a CPU (other processes share this machine), not
# solving. The grey line, iterations x median time per iteration, is the
# solver's own work: compare it with the red line.
# In this simulation a late solve costs nothing (the simulated clock waits for
# it); on the robot, `twabr run` reports late samples.

# %%
status = fast_mpc.logs["status"]
theta = fast_mpc.logs["state"][THETA]
Ts = params.sample_time
solve_time, iterations = status[2, 1:], status[1, 1:]
per_iteration = float(np.median(solve_time / np.maximum(iterations, 1)))  # s per iteration
late = np.nonzero(solve_time > Ts)[0]
print(f"backend {fast_mpc.extra['mpc_backend']}: median solve {np.median(solve_time) * 1e3:.3f} ms, "
      f"median {per_iteration * 1e6:.1f} us per iteration; {late.size} of {solve_time.size} solves over Ts = "
      f"{Ts * 1e3:.0f} ms")
for k in late:
    print(f"  t = {fast_mpc.t[k + 1]:.2f} s: {solve_time[k] * 1e3:.1f} ms, {iterations[k]:.0f} iterations "
          f"(~{iterations[k] * per_iteration * 1e3:.2f} ms of work){'  <- the first solve: cold start' if k == 0 else ''}")
fig, ax = plt.subplots(1, 2, figsize=(14, 3.8), constrained_layout=True)
ax[0].plot(fast_mpc.t, np.abs(theta) >= settings.theta_max - 1e-3, label="|theta| at its bound")
ax[0].plot(fast_mpc.t, np.any(np.abs(fast_mpc.logs["command"]) >= params.torque_limit - 1e-6, axis=0),
           label="torque at its limit")
ax[0].set(xlim=(0, 3), xlabel="t [s]", ylabel="active [0 / 1]", title="active constraints")
ax[0].legend()
ax[1].semilogy(fast_mpc.t[1:], solve_time * 1e3, label="solve time (wall clock)")
ax[1].semilogy(fast_mpc.t[1:], np.maximum(iterations, 1) * per_iteration * 1e3, color="0.35", lw=1.2, zorder=3,
               label="iterations x median time per iteration")
ax[1].axhline(Ts * 1e3, color="r", ls="--", lw=1, label=f"Ts = {Ts * 1e3:.0f} ms")
ax[1].plot(fast_mpc.t[1:][late], solve_time[late] * 1e3, "rx", label="over Ts")
ax[1].set(xlabel="t [s]", ylabel="solve time [ms]", title=f"{fast_mpc.extra['mpc_backend']} solve time per sample",
          ylim=(None, 3 * max(solve_time.max(), Ts) * 1e3))
ax[1].legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
show(fig, "constraints", HERE)
print({k: fast_mpc.extra[k] for k in ("mpc_solve_time_median_s", "mpc_iterations_median", "mpc_fallbacks")})
# the typical solve is far inside Ts (wall clock: a margin of 10 for a loaded machine)
assert np.median(solve_time) < Ts / 10

# %% [markdown]
# ## The same MPC on the observer's estimate
# (the robot measures only x, alpha, theta)

# %%
observed = simulate_closed_loop(params, LoopOptions("mpc", use_observer=True), 0.1, step, 10.0)
print("final error:", np.array(observed.metrics["final_error"]))
assert abs(observed.metrics["final_error"][0]) < 1e-3
x_bar = reference_state(step)
print("x_bar (the reference state) =", x_bar)

# %% [markdown]
# ## See it move
# The fast MPC run as a 3-D animation in one self-contained HTML file, next to
# this notebook: open `07_mpc.html` in a browser (no server needed). The robot
# leans to its theta bound, drives and turns at the torque limit.

# %%
from twabr_drake.reporting.animation import start_meshcat, write_animation

html = write_animation("07_mpc.html", fast_mpc, params, start_meshcat())  # Drake picks a free port
print("animation:", html.resolve())
assert html.stat().st_size > 100_000

# %% [markdown]
# ## Try it
# Tighten the tilt bound: MPC trades speed for it, where pole placement cannot.
# Too tight a bound and the torque limit cannot both be met: the slack gives
# way and the robot nearly falls (try 0.2).

# %%
theta_max_try = 0.3  # rad; try 0.25 or 0.2
tight = simulate_closed_loop(params, LoopOptions("mpc", mpc={"Q": FAST_Q, "theta_max": theta_max_try,
                                                             "horizon": LONG_HORIZON}), 0.0, step, 5.0)
print(f"theta_max = {theta_max_try}: max |theta| {tight.metrics['max_abs_theta']:.3f} rad, "
      f"settling {tight.metrics['settling_time']} s, largest slack {tight.extra['mpc_max_slack']:.3f}")
