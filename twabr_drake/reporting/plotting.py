"""One figure that tells how a closed-loop run went."""

from __future__ import annotations

import numpy as np

from twabr_drake.io_paths import atomic_path
from twabr_drake.model.plant import ALPHA, ALPHA_DOT, THETA, THETA_DOT, V, X, state_label

# measurement rows: [x, alpha, theta]
# the command's short name in axis labels, by its unit
_SHORT = {"N m": "torque", "V": "voltage", "rad/s^2": "wheel acceleration"}
_MEASURED_ROW = {X: 0, ALPHA: 1, THETA: 2}


def _metrics_text(metrics, command_limit, unit="N m", wheel=None, lost=None):
    """The run's figures; ``wheel``: (peak wheel torque N m, its limit or None) of an actuator robot,
    ``lost``: a stepper's lost full steps."""
    what = "torque" if unit == "N m" else "command"  # an actuator's command: V or rad/s^2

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
             f"max |{what}|: {metrics['max_abs_torque']:.4f} {unit}"
             + (f" (limit {command_limit:g})" if command_limit else ""),
             f"saturated: {100 * metrics['saturated_fraction']:.1f} % of samples"]
    if wheel is not None:
        peak, limit = wheel
        lines.append(f"max |wheel torque|: {peak:.4f} N m" + (f" (limit {limit:g})" if limit else ""))
    if lost is not None:
        lines.append(f"steps lost: {lost} full steps")
    return "\n".join(lines)


def _actuator(result):
    options = getattr(result, "options", None) or getattr(getattr(result, "loop", None), "options", None)
    actuator = getattr(options, "actuator", None)
    return None if actuator is None or actuator.is_ideal_torque else actuator


def _wheel_speeds(result):
    """The wheels' speeds relative to the body (rad/s, (2, k)) from the logged state, or None."""
    from twabr_drake.model.actuators.kinematics import relative_wheel_speeds  # start-up: only an actuator's figure

    params = getattr(getattr(result.loop, "plant", None), "params", None)
    if params is None:
        return None
    return np.array([relative_wheel_speeds(x, params) for x in result.logs["state"].T]).T


def plot_closed_loop(result, path=None, title=None, torque_limit=None, command_limit=None):
    """x and alpha against their references, theta, the rates (v, alpha_dot,
    theta_dot), both commands with their limit, the path on the floor, the
    estimates and (with sensor noise) the measurements, the settling time, and
    a box with the run's figures. Saves to ``path`` (PNG/SVG/PDF) if given.

    The command is drawn in its unit (N m, V, rad/s^2: the loop's actuator's ``command_unit``)
    with its limit ``command_limit`` (default: ``torque_limit`` for the ideal torque source,
    else the actuator's ``V_max`` or ``max_acceleration``). An actuator robot gets a fifth
    column: the torque at the wheels (N m) with its limit (a DC motor's current limit,
    ``torque_limit``; a stepper's pull-out torque at the wheel's speed) and, for a stepper,
    the steps lost."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)

    if path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    t, logs = result.t, result.logs
    state, pose, torque = logs["state"], logs["pose"], logs["torque"]
    reference = result.reference
    noisy = getattr(getattr(result, "options", None) or getattr(result.loop, "options", None), "noise", None)
    settling = result.metrics.get("settling_time")
    actuator = _actuator(result)
    unit = "N m" if actuator is None else actuator.command_unit
    names = ("T_r", "T_l") if actuator is None else actuator.command_names
    if command_limit is None:
        command_limit = torque_limit if actuator is None else actuator.command_limit(None)
    wheel = actuator is not None and "wheel_torque" in logs
    fig, ax = plt.subplots(2, 5 if wheel else 4, figsize=(22 if wheel else 18, 7.5), constrained_layout=True)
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
    ax[1, 0].step(t, torque[0], where="pre", label=names[0])
    ax[1, 0].step(t, torque[1], where="pre", label=names[1])
    if command_limit is not None:
        for sign in (1, -1):
            ax[1, 0].axhline(sign * command_limit, color="r", ls="--", lw=1,
                             label=f"limit +-{command_limit:g} {unit}" if sign > 0 else None)
    what = _SHORT[unit]
    ax[1, 0].set(ylabel=f"{what} [{unit}]", title=f"applied {what} (limit dashed)")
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
        ax[1, 2].step(t, logs["command"][0] - torque[0], where="pre", label=names[0])
        ax[1, 2].step(t, logs["command"][1] - torque[1], where="pre", label=names[1])
        ax[1, 2].set(ylabel=f"clipped command [{unit}]", title="command clipped by the limit")
    peak = None
    if wheel:
        peak = _wheel_panels(ax[0, 4], ax[1, 4], t, logs, actuator, torque_limit, _wheel_speeds(result))
    box = ax[1, 3]
    box.axis("off")
    box.text(0.02, 0.98, _metrics_text(result.metrics, command_limit, unit, peak,
                                                result.extra.get("lost_steps")), transform=box.transAxes, va="top",
             family="monospace", fontsize=9, bbox=dict(boxstyle="round", fc="white", ec="0.5"))
    for a in ax.flat:
        if a is box or not a.axison:
            continue
        a.grid(True)
        if a is not ax[1, 1] and a.axison:
            a.set_xlabel("t [s]")
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
    fig.suptitle(title or "TWABR closed loop")
    if path is not None:
        with atomic_path(path) as tmp:  # an interrupted write leaves the old figure
            fig.savefig(tmp, dpi=100)
        plt.close(fig)
    return fig


def _wheel_panels(top, bottom, t, logs, actuator, torque_limit, speeds):
    """An actuator robot's wheel torque (N m) with its limit (a DC motor's current limit, a stepper's
    pull-out torque at the wheel's speed) and the wheels' speeds relative to the body (rad/s) with
    theirs (a DC motor's no-load speed at V_max, V_max / (n K_b); a stepper's largest step rate);
    returns (peak |wheel torque|, the DC motor's limit or None)."""
    wheel = logs["wheel_torque"]
    top.step(t, wheel[0], where="pre", label="T_r")
    top.step(t, wheel[1], where="pre", label="T_l")
    limit = None
    if actuator.type == "dc_motor":
        limit = torque_limit
        if limit is not None:
            for sign in (1, -1):
                top.axhline(sign * limit, color="r", ls="--", lw=1,
                            label=f"current limit +-{limit:g} N m" if sign > 0 else None)
        top.set(ylabel="wheel torque [N m]", title="wheel torque (current limit dashed)")
        fastest, which = actuator.V_max / (actuator.gear_ratio * actuator.K_b), "no-load speed at V_max"
    else:
        if speeds is not None:
            for i, style in ((0, "--"), (1, ":")):
                pullout = actuator.pullout(speeds[i])
                top.plot(t, pullout, color="r", ls=style, lw=1, label=f"pull-out {'rl'[i]}")
                top.plot(t, -pullout, color="r", ls=style, lw=1)
        top.set(ylabel="wheel torque [N m]", title="wheel torque (pull-out dashed)")
        fastest, which = actuator.max_step_rate * actuator.microstep_angle, "max_step_rate"
    if speeds is None:
        bottom.axis("off")
    else:
        bottom.plot(t, speeds[0], label="r")
        bottom.plot(t, speeds[1], label="l")
        for sign in (1, -1):
            bottom.axhline(sign * fastest, color="r", ls="--", lw=1,
                           label=f"{which} +-{fastest:.4g} rad/s" if sign > 0 else None)
        bottom.set(ylabel="wheel speed [rad/s]", title="wheel speed rel. to body (limit dashed)")
    return float(np.max(np.abs(wheel))) if wheel.size else 0.0, limit
