"""One figure that tells how a closed-loop run went."""

from __future__ import annotations

import numpy as np

from twabr_drake.model.plant import ALPHA, THETA, X


def plot_closed_loop(result, path=None, title=None, torque_limit=None):
    """x and alpha against their references, theta, both torques with the limit,
    and the path on the floor. Saves to ``path`` (PNG/SVG/PDF) if given."""
    import matplotlib

    if path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, logs = result.t, result.logs
    state, pose, torque = logs["state"], logs["pose"], logs["torque"]
    reference = result.reference
    fig, ax = plt.subplots(2, 3, figsize=(14, 7), constrained_layout=True)
    ax[0, 0].plot(t, state[X], label="x")
    ax[0, 0].axhline(reference[0], color="k", ls="--", lw=1, label="x_r")
    ax[0, 0].set(ylabel="x [m]", title="distance")
    ax[0, 1].plot(t, state[ALPHA], label="alpha")
    ax[0, 1].axhline(reference[1], color="k", ls="--", lw=1, label="alpha_r")
    ax[0, 1].set(ylabel="alpha [rad]", title="heading")
    ax[0, 2].plot(t, state[THETA], label="theta")
    if "estimate" in logs:
        for a, i in ((ax[0, 0], X), (ax[0, 1], ALPHA), (ax[0, 2], THETA)):
            a.plot(t, logs["estimate"][i], ":", label="estimate")
    ax[0, 2].set(ylabel="theta [rad]", title="tilt")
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
        ax[1, 2].set(ylabel="solve time [ms]", title="MPC solve time")
    else:
        ax[1, 2].plot(t, state[1], label="v [m/s]")
        ax[1, 2].plot(t, state[5], label="theta_dot [rad/s]")
        ax[1, 2].set(title="rates")
    for a in ax.flat:
        a.grid(True)
        if a is not ax[1, 1]:
            a.set_xlabel("t [s]")
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
    fig.suptitle(title or "TWABR closed loop")
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig
