"""Render a Drake diagram with Graphviz's ``dot`` (``apt-get install graphviz``)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from twabr_drake.errors import InputError
from twabr_drake.io_paths import atomic_path

FORMATS = {".svg": "svg", ".png": "png", ".pdf": "pdf", ".dot": None}


def render_diagram(diagram, path, max_depth: int = 2) -> Path:
    """Write ``diagram.GetGraphvizString()`` to ``path`` (.svg, .png, .pdf or .dot)."""
    path = Path(path)
    if path.suffix not in FORMATS:
        raise InputError(f"diagram file must end in one of {list(FORMATS)}, got {path.name!r}")
    dot_source = diagram.GetGraphvizString(max_depth=max_depth)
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
