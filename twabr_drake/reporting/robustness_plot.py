"""The figure of ``twabr robustness``."""

from __future__ import annotations

import numpy as np

from twabr_drake.io_paths import atomic_path
from twabr_drake.model.params import PARAM_SPECS

MAX_DRIVERS = 8  # bars in the drivers panel (the strongest by |rho|)
MAX_TICKS = 5  # numeric ticks on the top driver's axis (its values can be long: 1.234e-05)
TICK_ROTATION = 30  # deg, the top driver's tick labels
NO_SETTLED = "no sample settled"
# study factors that are not robot-file keys (theta0, the actuator's nonidealities of --spec)
EXTRA_UNITS = {"theta0": "rad", "deadband": "N m", "backlash": "rad", "coulomb_friction": "N m"}


def unit_of(name: str) -> str:
    """The SI unit of a study factor (a robot-file key or theta0), '' if it has none."""
    return PARAM_SPECS[name][2] if name in PARAM_SPECS else EXTRA_UNITS.get(name, "")


def labelled(name: str) -> str:
    unit = unit_of(name)
    return f"{name} [{unit}]" if unit else f"{name} [-]"


def study_figure(rows, summary, title):
    """Peak tilt and settling time histograms, the drivers' rank correlations,
    and the top driver against the peak tilt: returns the figure."""
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)
    from matplotlib.ticker import MaxNLocator  # matplotlib: only when a figure is drawn (slow to import)

    ok = np.array([r["success"] for r in rows], dtype=bool)
    tilt = np.array([r["max_abs_theta"] for r in rows], dtype=float)
    fig, ax = plt.subplots(2, 2, figsize=(13, 8), constrained_layout=True)
    hist, settling, bars, scatter = ax.flat

    hist.hist([tilt[ok], tilt[~ok]], bins=20, stacked=True, label=["success", "failure"], color=["C0", "C3"])
    hist.set(xlabel="max |theta| [rad]", ylabel="samples", title="peak tilt")
    hist.legend()

    settle = [r["settling_time"] for r in rows if r["settling_time"] is not None]
    if settle:
        settling.hist(settle, bins=20, color="C0")
    else:
        settling.text(0.5, 0.5, f"{NO_SETTLED}\n(0 of {len(rows)})", transform=settling.transAxes,
                      ha="center", va="center", fontsize=14, color="C3")
        settling.set(xticks=[], yticks=[])  # no scale to show
    settling.set(xlabel="settling time [s]", ylabel="samples",
                 title=f"settling time ({len(settle)} of {len(rows)} samples settled)")

    ranked = summary["drivers"][:MAX_DRIVERS]
    target = summary.get("drivers_target", "max_abs_theta")
    if ranked:
        names = [d["parameter"] for d in ranked][::-1]
        rho = np.array([d["spearman_rho"] for d in ranked])[::-1]
        bars.barh(names, rho, color=np.where(rho >= 0, "C1", "C0"))
        bars.axvline(0, color="k", lw=0.8)
        bars.set(xlim=(-1, 1))
    else:
        bars.text(0.5, 0.5, "no driver (nothing varied, or every sample alike)", transform=bars.transAxes,
                  ha="center", va="center")
    bars.set(xlabel="Spearman rank correlation rho [-]",
             title=f"drivers of {target} (strongest {min(MAX_DRIVERS, len(summary['drivers']))} "
                   f"of {len(summary['drivers'])})")

    top = summary["drivers"][0]["parameter"] if summary["drivers"] else "theta0"
    x = np.array([r[top] for r in rows], dtype=float)
    scatter.scatter(x[ok], tilt[ok], s=10, color="C0", label="success")
    scatter.scatter(x[~ok], tilt[~ok], s=14, color="C3", marker="x", label="failure")
    scatter.set(xlabel=labelled(top), ylabel="max |theta| [rad]", title=f"top driver: {top}")
    scatter.xaxis.set_major_locator(MaxNLocator(MAX_TICKS))
    scatter.tick_params(axis="x", labelrotation=TICK_ROTATION)
    scatter.legend()
    for axis in ax.flat:
        axis.grid(True, alpha=0.4)

    lo, hi = summary["success_rate_ci95"]
    ci = "" if lo is None else f" (95 % Wilson CI {lo:.3f}-{hi:.3f})"
    fig.suptitle(f"{title}: success {summary['successes']}/{summary['samples']}{ci}")
    return fig


def plot_study(rows, summary, path, title):
    """Draw :func:`study_figure` and save it to ``path`` (PNG/SVG/PDF)."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    fig = study_figure(rows, summary, title)
    with atomic_path(path) as tmp:  # an interrupted write leaves the old figure
        fig.savefig(tmp, dpi=100)
    plt.close(fig)
