# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#   kernelspec:
#     display_name: Python 3
#     name: python3
# ---

# %% [markdown]
# # 9. How robust is the design?
#
# The BalanceBug's masses and inertias are estimates. Design the observer
# controller once, on the nominal robot, as on the bench, then run it against
# robots whose parameters are each scaled by U(0.7, 1.3), with quantized,
# noisy sensors, from random tilts. Each run is the C++ closed loop of
# `twabr_drake.simulation.fast_loop` (about 25 ms for 10 s).
#
# The same study on the command line:
# `twabr robustness --controller observer --samples 40 --uncertainty 0.3 --noise --seed 3 --plot study.png`

# %%
import matplotlib.pyplot as plt
import numpy as np

from twabr_drake.model.params import load_params
from twabr_drake.model.sensors import SensorNoise
from twabr_drake.simulation.closed_loop import LoopOptions
from twabr_drake.reporting.figures import show
from twabr_drake.studies import robustness as rb
from twabr_drake.studies.executors import run_tasks
from twabr_drake.studies.roa import tilt_range

HERE = globals().get("__file__")  # this file when run as a script; figures are saved beside it headless
nominal = load_params()
options = LoopOptions(controller="observer", noise=SensorNoise())
config = rb.make_config(nominal, options, duration=8.0)  # designed here, once
spec = rb.uniform_spec(0.3, theta0=(-0.15, 0.15))
tasks = rb.make_tasks(spec, 40, seed=3, nominal=nominal)
rows = run_tasks(rb.run_sample, config, tasks, workers=1)
summary = rb.summarize(rows, spec)
lo, hi = summary["success_rate_ci95"]
print(f"success {summary['successes']}/{summary['samples']}, 95 % Wilson interval [{lo:.3f}, {hi:.3f}]")
# Wilson's score interval in closed form, z = 1.96: the study's must be it
k, n, z = summary["successes"], summary["samples"], 1.959964
center = (k + z**2 / 2) / (n + z**2)
half = z * np.sqrt(k * (n - k) / n + z**2 / 4) / (n + z**2)
assert np.allclose([lo, hi], [max(0.0, center - half), min(1.0, center + half)], atol=1e-6), (lo, hi)

# %% [markdown]
# ## Which parameters matter?
#
# Spearman's rank correlation of each parameter's factor with the outcome
# (the failures, or the peak tilt when every robot balances).

# %%
print("drivers of", summary["drivers_target"])
for d in summary["drivers"][:4]:
    print(f"  {d['parameter']:>6}: rho {d['spearman_rho']:+.2f}")
top = summary["drivers"][0]["parameter"]
ok = np.array([r["success"] for r in rows])
tilt = np.array([r["max_abs_theta"] for r in rows])
x = np.array([r[top] for r in rows])
fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
ax[0].hist(tilt, bins=15)
ax[0].set(xlabel="max |theta| [rad]", ylabel="samples", title="peak tilt")
ax[1].scatter(x[ok], tilt[ok], s=12, label="success")
ax[1].scatter(x[~ok], tilt[~ok], s=16, marker="x", color="C3", label="failure")
ax[1].set(xlabel=top, ylabel="max |theta| [rad]", title="top driver")
ax[1].legend()
plt.tight_layout()
show(fig, "study", HERE)

# %% [markdown]
# ## From how far does it recover?
#
# The region of attraction in the initial tilt, on the nominal robot with
# perfect sensors: the largest tilt from which pole placement is upright
# (|theta| < 0.01 rad) after 6 s, by bisection to 5 mrad.

# %%
pole = rb.make_config(nominal, LoopOptions(controller="pole"))
theta_min, theta_max = tilt_range(lambda th: rb.recovers(pole, nominal, 0, th), tolerance=5e-3)
print(f"pole placement recovers from theta0 in [{theta_min:.3f}, {theta_max:.3f}] rad")
assert rb.recovers(pole, nominal, 0, theta_max) and not rb.recovers(pole, nominal, 0, theta_max + 5e-3)

# %% [markdown]
# ## Try it
# Widen the spread to 40 % and see the success rate fall, and which parameter
# drives the failures; or give the study sensor noise and a delay:
# `twabr robustness --controller observer --samples 200 --uncertainty 0.4 --noise --delay`.

# %%
wide = rb.make_tasks(rb.uniform_spec(0.4, theta0=(-0.15, 0.15)), 10, seed=3, nominal=nominal)
wide_rows = run_tasks(rb.run_sample, config, wide, workers=1)
print(f"40 % spread: {sum(r['success'] for r in wide_rows)} of {len(wide_rows)} succeed")
