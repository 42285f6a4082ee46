"""The robustness page (issue 22): readable driver ticks, and a settling panel that
says so when no sample settled."""

import itertools

import numpy as np
import pytest

from twabr_drake.reporting.robustness_plot import MAX_DRIVERS, MAX_TICKS, NO_SETTLED, plot_study, study_figure
from twabr_drake.studies.robustness import drivers, wilson_interval

# A hoverboard-sized robot's spread: masses near 18 kg, wheel inertias ~1e-2 kg m^2 with long decimals
FACTORS = ("M", "m", "r", "b", "l", "Jxx", "Jyy", "Jzz", "Jwa", "Jwd", "c_r", "c_l")


def _rows(n, settled, seed=3):
    rng = np.random.default_rng(seed)
    nominal = {"M": 18.0, "m": 1.7, "r": 0.0825, "b": 0.25, "l": 0.4, "Jxx": 1.1, "Jyy": 1.0, "Jzz": 0.3,
               "Jwa": 0.0123456, "Jwd": 0.00617283, "c_r": 0.0123, "c_l": 0.0123}
    rows = []
    for i in range(n):
        row = {k: v * (1 + 0.2 * rng.uniform(-1, 1)) for k, v in nominal.items()}
        row["theta0"] = rng.uniform(-0.1, 0.1)
        tilt = 0.05 + 0.5 * (row["M"] - 14.4) / 7.2 + 0.02 * rng.standard_normal()
        row.update(index=i, success=bool(tilt < 0.3), max_abs_theta=abs(tilt),
                   settling_time=float(rng.uniform(1, 3)) if settled else None)
        rows.append(row)
    return rows


def _summary(rows):
    target, ranked = drivers(rows, FACTORS)
    successes = sum(r["success"] for r in rows)
    return {"samples": len(rows), "successes": successes, "success_rate_ci95": list(wilson_interval(successes, len(rows))),
            "drivers": ranked, "drivers_target": target}


def _overlaps(labels, renderer):
    boxes = [t.get_window_extent(renderer) for t in labels if t.get_text() and t.get_visible()]
    return [(a, b) for a, b in itertools.combinations(boxes, 2) if a.overlaps(b)]


@pytest.mark.parametrize("settled", [True, False])
def test_every_panel_has_a_title_units_and_ticks_that_do_not_overlap(settled):
    rows = _rows(60, settled)
    summary = _summary(rows)
    assert summary["drivers"][0]["parameter"] == "M"  # the tilt was made to grow with M
    fig = study_figure(rows, summary, "twabr robustness --controller lqr")
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    hist, settling, bars, scatter = fig.axes[:4]
    for axis in (hist, settling, bars, scatter):
        assert axis.get_title()
        assert "[" in axis.get_xlabel() and "]" in axis.get_xlabel(), axis.get_xlabel()
        assert not _overlaps(axis.get_xticklabels(), renderer), axis.get_title()
        assert not _overlaps(axis.get_yticklabels(), renderer), axis.get_title()
    assert scatter.get_xlabel() == "M [kg]"
    assert len([t for t in scatter.get_xticks() if scatter.get_xlim()[0] <= t <= scatter.get_xlim()[1]]) <= MAX_TICKS + 1
    assert len(bars.get_yticklabels()) == min(MAX_DRIVERS, len(summary["drivers"]))
    texts = [t.get_text() for t in settling.texts]
    if settled:
        assert not any(NO_SETTLED in t for t in texts) and settling.patches
    else:
        assert any(t.startswith(NO_SETTLED) and "0 of 60" in t for t in texts)
        assert "0 of 60 samples settled" in settling.get_title()


def test_the_page_is_written(tmp_path):
    rows = _rows(40, settled=False)
    out = tmp_path / "study.png"
    plot_study(rows, _summary(rows), out, "twabr robustness")
    assert out.read_bytes()[:4] == b"\x89PNG" and out.stat().st_size > 20000
