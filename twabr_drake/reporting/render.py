"""Render a Drake diagram with Graphviz's ``dot`` (``apt-get install graphviz``)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from twabr_drake.errors import InputError
from twabr_drake.io_paths import atomic_path

FORMATS = {".svg": "svg", ".png": "png", ".pdf": "pdf", ".dot": None}
RANKDIRS = ("LR", "TB", "RL", "BT")  # Graphviz's layout directions
DOT_DPI = 96  # pixels per inch of Graphviz's PNG output
DRAKE_RANKDIR = "rankdir=LR"  # the layout line of Drake's GetGraphvizString


def graphviz_source(diagram, max_depth: int = 2, rankdir: str = "LR", max_width_px: int | None = None) -> str:
    """``diagram.GetGraphvizString(max_depth)``, laid out in ``rankdir`` and, if
    ``max_width_px`` is given, scaled down (never up) to at most that many pixels wide."""
    if rankdir not in RANKDIRS:
        raise InputError(f"rankdir must be one of {list(RANKDIRS)}, got {rankdir!r}")
    if max_width_px is not None and max_width_px < 1:
        raise InputError(f"max_width_px must be >= 1, got {max_width_px!r}")
    source = diagram.GetGraphvizString(max_depth=max_depth)
    layout = [f"rankdir={rankdir}"]
    if max_width_px is not None:
        # size is in inches; the PNG is rendered at DOT_DPI, one pixel spare for rounding
        layout += [f"dpi={DOT_DPI}", f'size="{(max_width_px - 1) / DOT_DPI:.4f},1000"']
    return source.replace(DRAKE_RANKDIR, "\n".join(layout), 1)


def render_diagram(diagram, path, max_depth: int = 2, rankdir: str = "LR", max_width_px: int | None = None) -> Path:
    """Write the diagram's Graphviz source (see :func:`graphviz_source`) to ``path``
    (.dot), or render it with ``dot`` (.svg, .png or .pdf)."""
    path = Path(path)
    if path.suffix not in FORMATS:
        raise InputError(f"diagram file must end in one of {list(FORMATS)}, got {path.name!r}")
    dot_source = graphviz_source(diagram, max_depth, rankdir, max_width_px)
    if FORMATS[path.suffix] is None:
        with atomic_path(path) as tmp:  # an interrupted write leaves the old file
            tmp.write_text(dot_source)
        return path
    dot = shutil.which("dot")
    if dot is None:
        raise RuntimeError(f"cannot write {path.name}: Graphviz's 'dot' is not installed "
                           "(apt-get install graphviz); a .dot file needs no Graphviz")
    with atomic_path(path) as tmp:
        subprocess.run([dot, f"-T{FORMATS[path.suffix]}", "-o", str(tmp)], input=dot_source, text=True, check=True,
                       capture_output=True)
    return path
