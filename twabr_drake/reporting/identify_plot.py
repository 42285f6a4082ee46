"""Figures of run logs and of an identification (to move to ``twabr_drake/reporting/``).

``twabr plot LOG.csv [--compare OTHER.csv] --output FILE.png`` draws a run of
``twabr run --log`` or ``twabr simulate --log`` (distance, heading, tilt with
their references, and the torques applied), or a run over another one (e.g.
the simulation of the same maneuver); ``twabr identify --plot`` draws the
held-out data against the identified model's (and the prior's) predictions.
"""

from __future__ import annotations

import numpy as np

from twabr_drake.errors import InputError
from twabr_drake.hardware.identify import (VALIDATION_WINDOW, _column, _trim_samples, log_excitation, predict_window,
                                           read_log)
from twabr_drake.io_paths import atomic_path, check_output_path, figure_suffixes

PANELS = (("x", "distance x [m]", "x_r"), ("alpha", "heading alpha [rad]", "alpha_r"),
          ("theta", "tilt theta [rad]", None), ("T", "torque applied [N m]", None))


def log_signals(log: dict, path: str = "log") -> dict:
    """What both kinds of log say alike: t (s, the control samples t_k), the measured
    x, alpha, theta (m, rad), the torque applied T_r, T_l (N m) and, where logged,
    the reference x_r, alpha_r (m, rad).

    A ``twabr run`` log's row is written half a period after its sample (its
    ``t`` is t_k + Ts / 2) and its ``sent_T`` columns hold the previous sample's
    torque; both are put back on t_k here.
    """
    t = _column(log, ("t",), path).astype(float)
    out = {}
    run_log = "armed" in log
    for name in ("x", "alpha", "theta"):
        out[name] = _column(log, (f"meas_{name}", name), path)
    if run_log:  # what was sent (the dither of --excite included), read at the next sample
        torque = np.vstack([_column(log, (f"sent_{n}",), path) for n in ("T_r", "T_l")])
        torque = np.hstack([torque[:, 1:], torque[:, -1:]])
    else:
        torque = np.vstack([_column(log, (f"torque_{n}",), path) for n in ("T_r", "T_l")])
    out["T_r"], out["T_l"] = torque
    for name, column in (("x_r", "ref_x"), ("alpha_r", "ref_alpha")):
        if column in log:
            out[name] = log[column]
    if run_log and t.size > 1:
        t = t - 0.5 * float(np.median(np.diff(t)))
        armed = log["armed"] == 1
        if armed.any():  # the run proper: from arming on
            first = int(np.argmax(armed))
            t, out = t[first:], {k: v[first:] for k, v in out.items()}
    out["t"] = t
    return out


def plot_logs(path, output, compare=None, title=None):
    """Draw the log at ``path`` (and ``compare`` over it, dashed) into ``output``; returns the Figure."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    logs = [read_log(path)] + ([read_log(compare)] if compare else [])
    runs = [(str(p), log_signals(log, str(p))) for p, log in zip([path, compare], logs)]
    # an --excite log says its command's unit (an actuator robot's V or rad/s^2); others are taken as N m
    units = {(log_excitation(log) or {}).get("dither", {}).get("unit", "N m") for log in logs}
    fig, axes = plt.subplots(len(PANELS), 1, sharex=True, figsize=(9, 9))
    for (name, s), style in zip(runs, ("-", "--")):
        label = name.rsplit("/", 1)[-1]
        for ax, (key, ylabel, ref) in zip(axes, PANELS):
            if key == "T":
                ax.plot(s["t"], s["T_r"], style, label=f"T_r, {label}")
                ax.plot(s["t"], s["T_l"], style, label=f"T_l, {label}")
            else:
                ax.plot(s["t"], s[key], style, label=f"{key}, {label}")
                if ref and ref in s:
                    ax.plot(s["t"], s[ref], ":", color="0.4", label=f"{ref}, {label}")
            if key == "T" and units != {"N m"}:
                ylabel = f"command applied [{', '.join(sorted(units))}]"
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
    for ax in axes:
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time t [s]")
    if title is None:
        title = f"twabr plot {runs[0][0].rsplit('/', 1)[-1]}" + (
            f" over {runs[1][0].rsplit('/', 1)[-1]} (dashed)" if compare else "") + ": measured x, alpha, theta"
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, output)
    return fig


def _save(fig, output):
    try:
        with atomic_path(output) as tmp:
            fig.savefig(tmp, dpi=110)
    except OSError as err:
        raise InputError(f"cannot write figure {str(output)!r}: {err.strerror or err}") from None


def plot_command(args) -> int:
    """``twabr plot LOG.csv [--compare OTHER.csv] --output FILE.png``."""
    check_output_path(args.output, "--output", figure_suffixes())
    plot_logs(args.log, args.output, getattr(args, "compare", None), getattr(args, "title", None))
    print(f"figure: {args.output}")
    return 0


def plot_identification(result, output, windows: int = 4):
    """Held-out data (measured) against the identified and the prior model's open-loop
    predictions over the first ``windows`` validation windows of the first log."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    seg, signals, start = result.data["held_out"][0]
    Ts = result.prior.sample_time
    window = max(2, int(round(VALIDATION_WINDOW / Ts)))
    state = np.vstack([signals[k] for k in ("x", "v", "alpha", "alpha_dot", "theta", "theta_dot")])
    y = signals["measured"]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(9, 7))
    labels = (("x", "distance x [m]"), ("alpha", "heading alpha [rad]"), ("theta", "tilt theta [rad]"))
    stop = seg.t.size - _trim_samples(Ts) - window
    for n, k0 in enumerate(range(start, stop, window)):
        if n >= windows:
            break
        t = seg.t[k0:k0 + window + 1]
        measured = y[:, k0:k0 + window + 1]
        predictions = {name: predict_window(params, result.rotor, state[:, k0], seg.tau[:, k0:k0 + window],
                                            measured, Ts, actuator)
                       for name, params, actuator in (("identified", result.params, result.fitted_actuator),
                                                      ("prior", result.prior, result.actuator))}
        for i, ax in enumerate(axes):
            ax.plot(t, measured[i], "k-", lw=1.2, label="measured" if n == 0 else None)
            ax.plot(t, predictions["identified"][i], "C0--", label="identified" if n == 0 else None)
            ax.plot(t, predictions["prior"][i], "C3:", label="prior (--params)" if n == 0 else None)
    for ax, (_, ylabel) in zip(axes, labels):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("time t [s]")
    v = result.validation
    fig.suptitle(f"twabr identify: held-out data vs open-loop predictions ({v['window_s']:.2f} s windows); fit x "
                 f"{v['x']:.1f} %, alpha {v['alpha']:.1f} %, theta {v['theta']:.1f} % (prior {v['prior']['theta']:.1f} %)",
                 fontsize=9)
    fig.tight_layout()
    _save(fig, output)
    return fig
