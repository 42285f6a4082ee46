"""The one-page figure of ``twabr analyze --plot``."""

from __future__ import annotations

import numpy as np

from twabr_drake.io_paths import atomic_path
from twabr_drake.model.plant import INPUT_NAMES

NUM_BODE_POINTS = 600
# The s-plane's limits: the poles' box grown by S_PAD of its size, the imaginary
# half-span at least S_MIN_IMAG_SHARE of the real span (all poles real: an axis
# that says so at the scale of the real one, not +-0.05 rad/s).
S_PAD = 0.08
S_MIN_IMAG_SHARE = 0.25
# One line style per wheel: the right solid, the left dashed with markers, so that
# a symmetric robot's identical curves both show.
WHEEL_STYLES = (dict(ls="-", lw=2.2), dict(ls="--", lw=1.4, marker="o", ms=3.5, markevery=0.07))


def _db(x):
    return 20 * np.log10(np.maximum(np.abs(x), 1e-300))


def plot_analysis(analysis, path=None, title=None):
    """z-plane and s-plane pole maps, linear vs nonlinear steps of x and alpha,
    the loop's singular values and per-wheel Bode plots with the margins marked.
    Saves to ``path`` (PNG/SVG/PDF) if given; returns the figure."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)

    if path is not None:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    a, r = analysis, analysis.report
    Ts = r["Ts"]
    names = r.get("input_names", INPUT_NAMES)  # the command's (V_r, V_l for a DC motor)
    fig = plt.figure(figsize=(16, 9.5), constrained_layout=True)
    grid = fig.add_gridspec(2, 3)
    ax = np.empty((2, 3), dtype=object)
    for i in range(2):
        for j in range(3):
            if (i, j) != (1, 2):
                ax[i, j] = fig.add_subplot(grid[i, j])
    # the bottom right: the phase, and under it (outside the axes: it never covers a curve) the margins
    corner = grid[1, 2].subgridspec(2, 1, height_ratios=(3, 1))
    ax[1, 2] = fig.add_subplot(corner[0])
    margins_box = fig.add_subplot(corner[1])
    margins_box.axis("off")

    # z-plane
    zp = ax[0, 0]
    circle = np.exp(1j * np.linspace(0, 2 * np.pi, 400))
    zp.plot(circle.real, circle.imag, "k-", lw=0.8)
    zp.plot(a.open_loop_z.real, a.open_loop_z.imag, "k+", ms=10, label="open loop e^{A Ts}")
    zp.plot(a.state_feedback.z.real, a.state_feedback.z.imag, "bx", ms=9, label="A_d - B_d K")
    if a.observer is not None:
        zp.plot(a.observer.z.real, a.observer.z.imag, "o", mfc="none", mec="g", ms=9, label="A_d - L C")
    zp.set(xlabel="Re z [-]", ylabel="Im z [-]", title="z-plane poles (unit circle)", aspect="equal")
    zp.legend(fontsize=8, loc="lower left")
    # the poles crowd near z = 1: a zoom of that corner
    groups = [a.open_loop_z, a.state_feedback.z] + ([a.observer.z] if a.observer is not None else [])
    every = np.concatenate(groups)
    lo, hi = min(every.real.min(), 1) - 0.03, max(every.real.max(), 1) + 0.03
    half = max((hi - lo) / 2, np.abs(every.imag).max() + 0.03)
    zoom = zp.inset_axes([0.55, 0.55, 0.42, 0.42])
    zoom.plot(circle.real, circle.imag, "k-", lw=0.8)
    for group, style in zip(groups, (dict(marker="+", color="k", ms=9), dict(marker="x", color="b", ms=8),
                                     dict(marker="o", mfc="none", mec="g", ms=8))):
        zoom.plot(group.real, group.imag, ls="none", **style)
    mid = (lo + hi) / 2
    zoom.set(xlim=(mid - half, mid + half), ylim=(-half, half), aspect="equal")
    zoom.set_title("zoom near z = 1", fontsize=7)
    zoom.tick_params(labelsize=7)
    zoom.grid(True, alpha=0.4)

    # s-plane
    sp = ax[0, 1]
    s_open = np.array([complex(*p) for p in r["open_loop_poles"]])
    sp.plot(s_open.real, s_open.imag, "k+", ms=10, label="open loop eig(A)")
    sp.plot(a.state_feedback.s.real, a.state_feedback.s.imag, "bx", ms=9, label="state feedback")
    if a.observer is not None:
        sp.plot(a.observer.s.real, a.observer.s.imag, "o", mfc="none", mec="g", ms=9, label="estimator")
    sp.axvline(0, color="k", lw=0.8)
    sp.axhline(0, color="k", lw=0.5)
    s_all = np.concatenate([s_open, a.state_feedback.s] + ([a.observer.s] if a.observer is not None else []))
    (re_lo, re_hi), (im_lo, im_hi) = s_plane_limits(s_all)
    sp.set(xlim=(re_lo, re_hi), ylim=(im_lo, im_hi), xlabel="Re s [1/s]", ylabel="Im s [rad/s]",
           title="s-plane: s = ln(z) / Ts")
    sp.legend(fontsize=8)

    # loop singular values
    w = np.geomspace(1e-2, np.pi / Ts, NUM_BODE_POINTS)
    Lw = a.loop.frequency_response(w * Ts)
    sv = np.linalg.svd(Lw, compute_uv=False)
    mag = ax[0, 2]
    mag.semilogx(w, _db(sv[:, 0]), "k-", lw=1.5, label="sigma_max(L)")
    mag.semilogx(w, _db(sv[:, -1]), "k--", lw=1, label="sigma_min(L)")
    channel_response = [a.loop.channel(i).frequency_response(w * Ts)[:, 0, 0] for i in range(len(a.channels))]
    for i, (Li, c) in enumerate(zip(channel_response, a.channels)):
        mag.semilogx(w, _db(Li), color=f"C{i}", label=f"|L_{names[i]}| (other wheel closed)",
                     **WHEEL_STYLES[i % 2])
        for wc in c.crossover:
            mag.axvline(wc, color=f"C{i}", ls=":", lw=1)
    # the disk margin: the peak of sigma_max(S - I/2), S = (I + L)^-1, is 1 / alpha
    eye = np.eye(Lw.shape[1])
    S_half = np.linalg.inv(eye + Lw) - eye / 2
    mag.semilogx(w, _db(np.linalg.svd(S_half, compute_uv=False)[:, 0]), color="m", lw=1,
                 label="sigma_max(S - I/2)")
    mag.axhline(_db(1 / a.disk.alpha), color="m", ls="--", lw=0.8,
                label=f"1 / alpha, alpha = {a.disk.alpha:.3f} at {a.disk.frequency:.3g} rad/s")
    mag.axhline(0, color="r", lw=0.8)
    mag.set(xlabel="w [rad/s]", ylabel="gain [dB]", title="loop at the plant input: singular values, |L_i|")
    mag.legend(fontsize=8)

    # phase per channel with the phase margins
    ph = ax[1, 2]
    for i, (Li, c) in enumerate(zip(channel_response, a.channels)):
        ph.semilogx(w, np.degrees(np.unwrap(np.angle(Li))), color=f"C{i}",
                    label=f"angle L_{names[i]}", **WHEEL_STYLES[i % 2])
        for wc in c.crossover:
            ph.axvline(wc, color=f"C{i}", ls=":", lw=1)
    for k in (-180, 180):
        ph.axhline(k, color="r", lw=0.8)
    ph.set_yticks(np.arange(-360, 361, 90))
    ph.set(ylim=(-300, 300), xlabel="w [rad/s]", ylabel="phase [deg]",
           title="per-wheel phase (crossovers dotted; margins below)")
    ph.legend(fontsize=8, loc="lower left")
    low, high = r["disk_margin_gain_db"]
    text = [f"disk margin (both wheels): gain {low:+.2f} / {high:+.2f} dB, "
            f"phase +-{r['disk_margin_phase_deg']:.1f} deg"]
    for i, name in enumerate(names):
        lo, hi = r["gain_margins_db"][i]
        text.append(f"{name}: gain {_fmt_db(lo)} / {_fmt_db(hi)} dB, phase {r['phase_margins_deg'][i]:.1f} deg")
    text.append(f"delay margin: {r['delay_margin_samples']} samples ({r['delay_margin_s'] * 1e3:.0f} ms)")
    margins_box.text(0.5, 0.5, "\n".join(text), transform=margins_box.transAxes, ha="center", va="center",
                     fontsize=9, bbox=dict(boxstyle="round", fc="white", alpha=0.9))

    # steps
    for j, (name, unit) in enumerate((("x", "m"), ("alpha", "rad"))):
        st = ax[1, j]
        st.plot(a.t, a.linear_step[j], "b-", label="linear")
        if a.nonlinear_step is not None:
            st.plot(a.nonlinear_t, a.nonlinear_step[j], "m--", label="nonlinear (torque limit)")
        st.axhline(r["reference"][j], color="k", ls=":", lw=1, label="reference")
        info = r["step_info"]["linear"][name]
        lines = []
        for kind in ("linear", "nonlinear"):
            i = r["step_info"].get(kind, {}).get(name)
            if i is not None:
                lines.append(f"{kind}: rise {i['RiseTime']:.2f} s, settle {i['SettlingTime']:.2f} s, "
                             f"overshoot {i['Overshoot']:.1f} %")
        if info is not None:
            st.axvline(info["SettlingTime"], color="b", ls=":", lw=1)
        st.text(0.98, 0.05, "\n".join(lines), transform=st.transAxes, ha="right", va="bottom", fontsize=8,
                bbox=dict(boxstyle="round", fc="white", alpha=0.9))
        st.set(xlabel="t [s]", ylabel=f"{name} [{unit}]", title=f"step of {name}")
        st.legend(fontsize=8, loc="center right")
    for axis in ax.flat:
        axis.grid(True, which="both", alpha=0.4)
    margins_box.set_title("margins at the plant input", fontsize=10)
    fig.suptitle(title or f"twabr analyze --controller {r.get('controller', '')}")
    if path is not None:
        with atomic_path(path) as tmp:  # an interrupted write leaves the old figure
            fig.savefig(tmp, dpi=100)
        plt.close(fig)
    return fig


def s_plane_limits(poles):
    """((re_lo, re_hi), (im_lo, im_hi)) of an s-plane that shows ``poles`` (1/s) and the
    imaginary axis with S_PAD padding; the imaginary half-span is at least
    S_MIN_IMAG_SHARE of the real span, symmetric about the real axis (the poles are
    real or in conjugate pairs)."""
    poles = np.asarray(poles, dtype=complex)
    re_lo, re_hi = min(poles.real.min(), 0.0), max(poles.real.max(), 0.0)
    span = max(re_hi - re_lo, 1e-9)
    pad = S_PAD * span
    im_half = max(np.abs(poles.imag).max() * (1 + S_PAD) + pad, S_MIN_IMAG_SHARE * span)
    return (re_lo - pad, re_hi + pad), (-im_half, im_half)


def _fmt_db(value):
    return "inf" if value is None or not np.isfinite(value) else f"{value:+.2f}"
