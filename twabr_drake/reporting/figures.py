"""Figures of the tutorials: shown in a notebook, saved to files when run headless.

``show(fig, name, __file__)`` calls ``plt.show()`` under an interactive or
inline backend; under a non-interactive one (``MPLBACKEND=Agg``, as in the test
suite and CI) it saves ``<tutorial stem>_<name>.png`` beside the tutorial (or
in ``$TWABR_FIGURES_DIR``) and returns the path.
"""

from __future__ import annotations

import os
from pathlib import Path

from twabr_drake.io_paths import atomic_path

FIGURES_ENV = "TWABR_FIGURES_DIR"
_FILE_BACKENDS = {"agg", "pdf", "svg", "ps", "pgf", "cairo", "template"}


def show(fig, name: str, tutorial_file: str | None = None):
    """Show ``fig``, or save it headless as ``<stem>_<name>.png``; returns the saved path or None."""
    import matplotlib  # matplotlib: only when a figure is drawn (slow to import)
    import matplotlib.pyplot as plt  # matplotlib: only when a figure is drawn (slow to import)

    if matplotlib.get_backend().lower() not in _FILE_BACKENDS:
        plt.show()
        return None
    where = Path(tutorial_file) if tutorial_file else Path.cwd() / "figure"
    folder = Path(os.environ[FIGURES_ENV]) if os.environ.get(FIGURES_ENV) else where.parent
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{where.stem}_{name}.png"
    with atomic_path(path) as tmp:  # an interrupted write leaves the old figure
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    print(f"figure: {path}")
    return path
