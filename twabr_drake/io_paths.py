"""Output paths checked before the work starts.

Every command-line flag that names a file to write (:data:`OUTPUT_PATH_FLAGS`)
goes through :func:`check_output_path` before any simulation or robot run, so
a bad path is a one-line ``ValueError`` at once instead of a crash (or a file
silently written elsewhere) at the end.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import os
import stat
from pathlib import Path

from twabr_drake.model.yaml_input import short_path

# argparse destination -> flag. ``--plot`` must also end in a suffix matplotlib
# writes (it picks the format by suffix, and appends ".png" to a name without one).
OUTPUT_PATH_FLAGS = {
    "plot": "--plot",
    "log": "--log",
    "truth": "--truth",
    "animate": "--animate",
    "output": "--output",
}
# Commands whose flag names a folder to write files into (made if missing, its parent must exist).
OUTPUT_DIR_FLAGS = {("robustness", "output")}


def figure_suffixes() -> tuple:
    """File suffixes matplotlib can write (``.png``, ``.pdf``, ``.svg``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase

    return tuple(f".{ext}" for ext in sorted(FigureCanvasBase.get_supported_filetypes()))


def check_output_path(path, flag: str, suffixes=None) -> Path:
    """Check that ``path`` can be written, without changing anything there.

    The folder must exist; the path must not be a directory or another
    non-regular file; an existing file must be writable; a new file must be
    creatable (tried: created and removed again, so ``/proc`` or a read-only
    mount are caught even for root). ``suffixes``: the allowed file suffixes.

    Returns
    -------
    The path, as a ``Path``.
    """
    text = str(path)
    name = short_path(text)
    if text == "" or "\x00" in text:
        raise InputError(f"{flag}: not a file name: {name!r}")
    p = Path(text)
    if p.is_dir():
        raise InputError(f"{flag} {name}: is a directory; give a file name")
    if suffixes is not None and p.suffix.lower() not in suffixes:
        raise InputError(f"{flag} {name}: the file name must end in one of {', '.join(suffixes)}")
    parent = p.parent if str(p.parent) else Path(".")
    try:
        if not parent.is_dir():
            raise InputError(f"{flag} {name}: folder {short_path(parent)} does not exist")
        if p.exists() or p.is_symlink():
            mode = os.stat(p).st_mode
            if stat.S_ISDIR(mode):
                raise InputError(f"{flag} {name}: is a directory; give a file name")
            if not stat.S_ISREG(mode):
                raise InputError(f"{flag} {name}: exists and is not a regular file")
            if not os.access(p, os.W_OK):
                raise InputError(f"{flag} {name}: the file is not writable")
            return p
        fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except OSError as err:
        raise InputError(f"{flag} {name}: cannot write there: {err.strerror}") from None
    os.close(fd)
    os.unlink(p)
    return p


def check_output_dir(path, flag: str) -> Path:
    """An existing writable folder, or a new one whose parent exists and is writable."""
    text = str(path)
    name = short_path(text)
    if text == "" or "\x00" in text:
        raise InputError(f"{flag}: not a folder name: {name!r}")
    p = Path(text)
    if p.exists() and not p.is_dir():
        raise InputError(f"{flag} {name}: exists and is not a folder")
    target = p if p.is_dir() else (p.parent if str(p.parent) else Path("."))
    if not target.is_dir():
        raise InputError(f"{flag} {name}: folder {short_path(target)} does not exist")
    if not os.access(target, os.W_OK | os.X_OK):
        raise InputError(f"{flag} {name}: cannot write in {short_path(target)}")
    return p


def check_output_paths(args) -> None:
    """Check every output-path flag present in an argparse namespace."""
    for dest, flag in OUTPUT_PATH_FLAGS.items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        if (getattr(args, "command", None), dest) in OUTPUT_DIR_FLAGS:
            check_output_dir(value, flag)
        else:
            check_output_path(value, flag, figure_suffixes() if dest == "plot" else None)
