"""Output paths checked before the work starts, and written atomically.

Every command-line flag that names a file to write (:data:`OUTPUT_PATH_FLAGS`)
goes through :func:`check_output_path` before any simulation or robot run, so
a bad path is a one-line ``ValueError`` at once instead of a crash (or a file
silently written elsewhere) at the end. A study's folder
(:func:`prepare_output_dir`) is probed by writing in it, and a folder holding
files already is refused unless the user says ``--overwrite``.

Outputs are atomic (:func:`atomic_path`, :func:`atomic_write`): written to a
temporary file beside the target and renamed over it when complete, so an
interruption (an exception, SIGTERM, a full disk) leaves the old file as it
was, never a 0-byte or half-written one.
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import contextlib
import os
import signal
import stat
import tempfile
import threading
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
# Commands whose flag names a folder for their own files: checked here as a folder, its contents
# by the command (which knows its files: :func:`check_own_files_dir`).
OWN_FILES_DIR_FLAGS = {("codegen", "output")}


def figure_suffixes() -> tuple:
    """File suffixes matplotlib can write (``.png``, ``.pdf``, ``.svg``, ...)."""
    from matplotlib.backend_bases import FigureCanvasBase  # matplotlib: slow to import; only for figure formats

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
        if (getattr(args, "command", None), dest) in OWN_FILES_DIR_FLAGS:
            check_output_dir(value, flag)
        elif (getattr(args, "command", None), dest) in OUTPUT_DIR_FLAGS:
            # probed by writing; a folder with files in it only with --overwrite (where the command has it)
            prepare_output_dir(value, flag, overwrite=getattr(args, "overwrite", True))
        else:
            check_output_path(value, flag, figure_suffixes() if dest == "plot" else None)


def check_own_files_dir(path, own, flag: str = "--output", overwrite: bool = False) -> Path:
    """A folder for a command's own files ``own`` (names): new (its parent must exist), or
    existing and holding no other files, unless ``overwrite``. Run twice into one folder, a
    command replaces its own files; it never mixes them with somebody else's."""
    p = check_output_dir(path, flag)
    if p.is_dir() and not overwrite:
        others = sorted(e for e in os.listdir(p) if e not in set(own))
        if others:
            shown = ", ".join(short_path(e, 40) for e in others[:3]) + (", ..." if len(others) > 3 else "")
            raise InputError(f"{flag} {short_path(str(path))}: the folder holds other files ({len(others)}: {shown}); "
                             f"it may hold only {', '.join(own)}: give --overwrite to write there anyway, "
                             "or another folder")
    return p


# ---------------------------------------------------------------- a study's output folder

STUDY_FILES = ("samples.csv", "summary.json")  # plus fail_NNNN.yaml: what a study writes into its folder
STUDY_FILE_PATTERN = "fail_*.yaml"


def prepare_output_dir(path, flag: str = "--output", overwrite: bool = False) -> Path:
    """Check a study's output folder before the study: writable (probed by
    writing a file there, so ``/proc/x`` or a read-only mount is caught even
    for root) and empty, unless ``overwrite``. Nothing is left behind: a folder
    made for the probe is removed again.

    Parameters
    ----------
    path : str or Path
    flag : str
        The flag, for messages.
    overwrite : bool
        Allow a folder that holds files already (the study's own files in it
        are replaced, see :func:`clear_study_files`).
    """
    p = check_output_dir(path, flag)
    name = short_path(p)
    made = not p.exists()
    try:
        if made:
            p.mkdir()
        elif not overwrite:
            entries = sorted(os.listdir(p))
            if entries:
                shown = ", ".join(short_path(e, 40) for e in entries[:3]) + (", ..." if len(entries) > 3 else "")
                raise InputError(f"{flag} {name}: the folder is not empty ({len(entries)} entries: {shown}); "
                                 "give --overwrite to replace a study's files there, or another folder")
        fd, probe = tempfile.mkstemp(prefix=".twabr-probe-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise InputError(f"{flag} {name}: cannot write there: {err.strerror}") from None
    finally:
        if made:
            with contextlib.suppress(OSError):
                p.rmdir()
    return p


def clear_study_files(directory) -> list[Path]:
    """Remove an earlier study's files from ``directory`` (``--overwrite``): its
    samples.csv, summary.json and fail_NNNN.yaml, so two studies never mix
    their failure files. Other files stay. Returns the files removed."""
    directory = Path(directory)
    removed = [directory / n for n in STUDY_FILES if (directory / n).is_file()]
    removed += sorted(f for f in directory.glob(STUDY_FILE_PATTERN) if f.is_file())
    for f in removed:
        f.unlink()
    return removed


# ---------------------------------------------------------------- atomic outputs

class _Terminated(SystemExit):
    """SIGTERM while an output is written: unwinds like SystemExit(128 + SIGTERM)."""


def _raise_terminated(signum, frame):
    raise _Terminated(128 + signum)


@contextlib.contextmanager
def atomic_path(path):
    """A temporary path beside ``path``, renamed to ``path`` when the block ends
    without an exception (and removed when it does not).

    The temporary name keeps the suffix (matplotlib picks the format by it).
    While the block runs in the main thread, SIGTERM raises ``SystemExit(143)``
    in it instead of ending the process on the spot, so the temporary file is
    removed and the old ``path`` is left as it was. The new file gets the mode
    a plain ``open(path, "w")`` would give it (0666 less the umask), or the old
    file's mode.

    Example
    -------
    >>> with atomic_path("run.png") as tmp:   # doctest: +SKIP
    ...     fig.savefig(tmp)
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=folder)
    os.close(fd)
    tmp = Path(tmp)
    old_handler = None
    if threading.current_thread() is threading.main_thread():
        old_handler = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        try:
            mode = stat.S_IMODE(os.stat(path).st_mode)
        except OSError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        yield tmp
        os.chmod(tmp, mode)
        fd = os.open(tmp, os.O_RDONLY)
        try:
            os.fsync(fd)  # the data on disk before the name points at it
        finally:
            os.close(fd)
        os.replace(tmp, path)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **open_kwargs):
    """``open(path, mode)`` that replaces ``path`` only once the block has
    written all of it (see :func:`atomic_path`)."""
    if not mode.startswith("w"):
        raise ValueError(f"atomic_write writes a whole file (mode 'w' or 'wb'), not mode {mode!r}")
    with atomic_path(path) as tmp:
        with open(tmp, mode, **open_kwargs) as f:
            yield f


def write_text_atomic(path, text: str) -> Path:
    """``Path(path).write_text(text)``, atomically."""
    with atomic_write(path, "w", encoding="utf-8") as f:
        f.write(text)
    return Path(path)
