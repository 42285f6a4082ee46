"""The analyze page (issue 22): both wheels' curves visible, the margins beside (not on)
the phase plot, an s-plane scaled to its poles, units and a title on every panel."""

import re

import numpy as np
import pytest

from twabr_drake.analysis.linearize import linearize
from twabr_drake.reporting.analysis_plots import plot_analysis, s_plane_limits
from twabr_drake.simulation.analyze import analyze_closed_loop
from twabr_drake.simulation.closed_loop import LoopOptions, simulate_closed_loop


@pytest.fixture(scope="module")
def page(params):
    analysis = analyze_closed_loop(params, LoopOptions("observer"), nonlinear=False)
    fig = plot_analysis(analysis)
    fig.canvas.draw()
    yield analysis, fig
    import matplotlib.pyplot as plt  # the figure's own module: only to close it
    plt.close(fig)


def _by_title(fig, start):
    (axis,) = [a for a in fig.axes if a.get_title().startswith(start)]
    return axis


def test_every_panel_has_a_title_and_units(page):
    _, fig = page
    panels = [a for a in fig.axes if a.axison and a.get_xlabel()]
    assert len(panels) == 6
    for axis in panels:
        assert axis.get_title(), axis
        for label in (axis.get_xlabel(), axis.get_ylabel()):
            assert "[" in label and label.endswith("]"), (axis.get_title(), label)


def test_s_plane_shows_the_poles_at_their_scale(page, params):
    """The BalanceBug's poles are all real: the old axis spanned +-0.05 rad/s. The
    open-loop poles, from numpy's eig of the linearization, are inside the limits, and
    the imaginary half-span is a fifth of the shown real span at least."""
    _, fig = page
    sp = _by_title(fig, "s-plane")
    A, _ = linearize(params, "upright")
    poles = np.linalg.eigvals(A)
    (x0, x1), (y0, y1) = sp.get_xlim(), sp.get_ylim()
    assert x0 < poles.real.min() and poles.real.max() < x1 and x0 < 0 < x1
    assert y1 == pytest.approx(-y0) and y1 >= 0.2 * (x1 - x0) > 1.0  # a fifth of the padded real span


def test_s_plane_limits_closed_form():
    (x0, x1), (y0, y1) = s_plane_limits([-3, -1 + 2j, -1 - 2j, 0.5])
    # real span 3.5, padded by 8 %: 0.28 each side; imaginary 2 * 1.08 + 0.28
    assert (x0, x1, y0, y1) == pytest.approx((-3.28, 0.78, -2.44, 2.44))
    (_, _), (y0, y1) = s_plane_limits([-10.0, -2.0])
    assert y1 == pytest.approx(0.25 * 10.0)  # all real: a quarter of the real span (0 is shown)


def test_both_wheels_show_and_the_margins_cover_no_curve(page):
    analysis, fig = page
    ph = _by_title(fig, "per-wheel phase")
    wheels = [line for line in ph.get_lines() if line.get_label().startswith("angle L_")]
    assert len(wheels) == 2
    # the two wheels nearly coincide (within 2 deg on a 600 deg axis: a line width apart): told apart
    # by the line style and markers
    assert np.allclose(wheels[0].get_ydata(), wheels[1].get_ydata(), atol=2.0)
    assert wheels[0].get_linestyle() != wheels[1].get_linestyle()
    assert wheels[0].get_marker() != wheels[1].get_marker()
    renderer = fig.canvas.get_renderer()
    (box,) = [t for a in fig.axes for t in a.texts if "delay margin" in t.get_text()]
    assert f"{analysis.report['delay_margin_samples']} samples" in box.get_text()
    extent = box.get_window_extent(renderer)
    for axis in fig.axes:
        if axis.axison:  # the box sits in its own, axis-less panel
            assert not extent.overlaps(axis.get_window_extent(renderer)), axis.get_title()


@pytest.mark.parametrize("controller", ["observer", "mpc", "pole"])
def test_closed_loop_page_has_units_and_titles(params, controller):
    """The `simulate --plot` page: every panel titled, every y axis with its unit
    (issue 22: the rates and the estimation error had none); MPC's solve time with Ts."""
    from twabr_drake.reporting.plotting import plot_closed_loop  # matplotlib: with the figure
    import matplotlib.pyplot as plt  # the figure's own module: only to close it
    run = simulate_closed_loop(params, LoopOptions(controller), 0.05, (0.2, 0.0), 0.5)
    fig = plot_closed_loop(run, torque_limit=params.torque_limit)
    panels = [a for a in fig.axes if a.axison]
    assert len(panels) == 7
    for axis in panels:
        assert axis.get_title(), axis
        assert re.search(r"\[[^\]]+\]$", axis.get_ylabel()), (axis.get_title(), axis.get_ylabel())
        assert re.search(r"\[[^\]]+\]$", axis.get_xlabel()), (axis.get_title(), axis.get_xlabel())
    if controller == "mpc":
        (solve,) = [a for a in panels if a.get_title().startswith("MPC solve time")]
        assert any(line.get_label() == f"Ts = {params.sample_time * 1e3:g} ms" for line in solve.get_lines())
    plt.close(fig)
