"""The figure of ``twabr robustness``."""

from __future__ import annotations

import numpy as np

from twabr_drake.io_paths import atomic_path


def plot_study(rows, summary, path, title):
    """Histogram of the peak tilt and the settling time; the top driver against the peak tilt."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    ok = np.array([r["success"] for r in rows])
    tilt = np.array([r["max_abs_theta"] for r in rows])
    fig, ax = plt.subplots(1, 3, figsize=(14, 4), constrained_layout=True)
    ax[0].hist([tilt[ok], tilt[~ok]], bins=20, stacked=True, label=["success", "failure"], color=["C0", "C3"])
    ax[0].set(xlabel="max |theta| [rad]", ylabel="samples", title="peak tilt")
    ax[0].legend()
    settle = [r["settling_time"] for r in rows if r["settling_time"] is not None]
    ax[1].hist(settle, bins=20, color="C0")
    ax[1].set(xlabel="settling time [s]", title="settling time (settled samples)")
    top = summary["drivers"][0]["parameter"] if summary["drivers"] else "theta0"
    x = np.array([r[top] for r in rows])
    ax[2].scatter(x[ok], tilt[ok], s=10, color="C0", label="success")
    ax[2].scatter(x[~ok], tilt[~ok], s=14, color="C3", marker="x", label="failure")
    ax[2].set(xlabel=top, ylabel="max |theta| [rad]", title=f"top driver: {top}")
    ax[2].legend()
    lo, hi = summary["success_rate_ci95"]
    fig.suptitle(f"{title}: success {summary['successes']}/{summary['samples']} "
                 f"(95 % Wilson CI {lo:.3f}-{hi:.3f})")
    with atomic_path(path) as tmp:  # an interrupted write leaves the old figure
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
