"""One figure that tells how a closed-loop run went."""

from __future__ import annotations

import numpy as np

from twabr_drake.io_paths import atomic_path
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, THETA, THETA_DOT, V, X, state_label

# measurement rows: [x, alpha, theta]
_MEASURED_ROW = {X: 0, ALPHA: 1, THETA: 2}


def _metrics_text(metrics, torque_limit):
    def fmt(value, unit="", scale=1.0, digits=3):
        return "-" if value is None else f"{value * scale:.{digits}g}{unit}"

    lines = ["fell over" if metrics["fell"] else f"settling time: {fmt(metrics['settling_time'], ' s')}",
             # the JSON's overshoot_x_percent (overshoot_x is the same as a fraction of the step)
             f"overshoot x: {fmt(metrics['overshoot_x'], ' % of the step', 100)}",
             "final error:",
             f"  x - x_r {metrics['final_error'][0]:+.2e} m",
             f"  alpha - alpha_r {metrics['final_error'][1]:+.2e} rad",
             f"  theta {metrics['final_error'][2]:+.2e} rad",
             f"max |theta|: {metrics['max_abs_theta']:.4f} rad",
             f"max |torque|: {metrics['max_abs_torque']:.4f} N m"
             + (f" (limit {torque_limit})" if torque_limit else ""),
             f"saturated: {100 * metrics['saturated_fraction']:.1f} % of samples"]
    return "\n".join(lines)


def plot_closed_loop(result, path=None, title=None, torque_limit=None):
    """x and alpha against their references, theta, the rates (v, alpha_dot,
    theta_dot), both torques with the limit, the path on the floor, the
    estimates and (with sensor noise) the measurements, the settling time, and
    a box with the run's figures. Saves to ``path`` (PNG/SVG/PDF) if given."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)

    if path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    t, logs = result.t, result.logs
    state, pose, torque = logs["state"], logs["pose"], logs["torque"]
    reference = result.reference
    noisy = getattr(getattr(result, "options", None) or getattr(result.loop, "options", None), "noise", None)
    settling = result.metrics.get("settling_time")
    fig, ax = plt.subplots(2, 4, figsize=(18, 7.5), constrained_layout=True)
    panels = ((ax[0, 0], X, "distance", reference[0]), (ax[0, 1], ALPHA, "heading", reference[1]),
              (ax[0, 2], THETA, "tilt", None))
    for a, i, name, ref in panels:
        label = state_label(i)
        if noisy is not None and "measurement" in logs:
            a.plot(t, logs["measurement"][_MEASURED_ROW[i]], ".", ms=2, color="0.6", label="measured")
        a.plot(t, state[i], label=label.split()[0])
        if ref is not None:
            a.axhline(ref, color="k", ls="--", lw=1, label="reference")
        if "estimate" in logs:
            a.plot(t, logs["estimate"][i], ":", label="estimate")
        if settling is not None:
            a.axvline(settling, color="g", ls="-.", lw=1, label=f"settled {settling:.2f} s")
        a.set(ylabel=label, title=name)
    rates = ax[0, 3]
    for i in (V, ALPHA_DOT, THETA_DOT):
        rates.plot(t, state[i], label=state_label(i))
    rates.set(ylabel="rate [m/s, rad/s]", title="rates")
    # torque logged at t_k is the one applied over (t_(k-1), t_k]
    ax[1, 0].step(t, torque[0], where="pre", label="T_r")
    ax[1, 0].step(t, torque[1], where="pre", label="T_l")
    if torque_limit is not None:
        for sign in (1, -1):
            ax[1, 0].axhline(sign * torque_limit, color="r", ls="--", lw=1)
    ax[1, 0].set(ylabel="torque [N m]", title="applied torque (limit dashed)")
    ax[1, 1].plot(pose[0], pose[1])
    ax[1, 1].plot(pose[0, :1], pose[1, :1], "go", label="start")
    ax[1, 1].plot(pose[0, -1:], pose[1, -1:], "rs", label="end")
    ax[1, 1].set(xlabel="X [m]", ylabel="Y [m]", title="path on the floor")
    ax[1, 1].axis("equal")
    if "status" in logs:
        ax[1, 2].semilogy(t, np.maximum(logs["status"][2], 1e-6) * 1e3)
        design = getattr(result, "design", None)
        if design is not None:  # a solve over the sample time would miss its deadline on the robot
            ax[1, 2].axhline(design.Ts * 1e3, color="r", ls="--", lw=1, label=f"Ts = {design.Ts * 1e3:g} ms")
        ax[1, 2].set(ylabel="solve time [ms]", title="MPC solve time (wall clock)")
    elif "estimate" in logs:
        for i in (X, ALPHA, THETA):
            ax[1, 2].plot(t, state[i] - logs["estimate"][i], label=state_label(i))
        ax[1, 2].set(ylabel="error [m, rad]", title="estimation error (true - estimate)")
    else:
        ax[1, 2].step(t, logs["command"][0] - torque[0], where="pre", label="T_r")
        ax[1, 2].step(t, logs["command"][1] - torque[1], where="pre", label="T_l")
        ax[1, 2].set(ylabel="clipped torque [N m]", title="command clipped by the limit")
    box = ax[1, 3]
    box.axis("off")
    box.text(0.02, 0.98, _metrics_text(result.metrics, torque_limit), transform=box.transAxes, va="top",
             family="monospace", fontsize=9, bbox=dict(boxstyle="round", fc="white", ec="0.5"))
    for a in ax.flat:
        if a is box:
            continue
        a.grid(True)
        if a is not ax[1, 1]:
            a.set_xlabel("t [s]")
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
    fig.suptitle(title or "TWABR closed loop")
    if path is not None:
        with atomic_path(path) as tmp:  # an interrupted write leaves the old figure
            fig.savefig(tmp, dpi=100)
        plt.close(fig)
    return fig
