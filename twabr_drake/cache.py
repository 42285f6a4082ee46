"""A small on-disk cache shared by processes, so a ``twabr`` call need not redo work.

Used for the generated equations of motion (:mod:`twabr_drake.model.dynamics`)
and for pole-placement gains (:mod:`twabr_drake.analysis.linear_design`):
both are pure functions of their inputs, and every entry is named by a sha256
key of those inputs and of the source code that computes them, so an entry is
either right or not found. Writes are atomic (a reader sees a whole file or
none) and best effort: an unwritable directory only costs the computation.

The directory is ``$TWABR_CACHE_DIR``, else ``$XDG_CACHE_HOME/twabr-drake``,
else ``~/.cache/twabr-drake``.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import tempfile
from pathlib import Path

CACHE_ENV = "TWABR_CACHE_DIR"


def cache_dir() -> Path:
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "twabr-drake"


@functools.lru_cache(maxsize=None)
def package_version(name: str) -> str:
    """The installed version of package ``name``, looked up once per process (a look-up in the
    package metadata costs 2-70 ms: it reads every ``*.dist-info`` on ``sys.path``)."""
    return importlib.metadata.version(name)


@functools.lru_cache(maxsize=None)
def source_bytes(path) -> bytes:
    """The bytes of a source file of this package, read once per process (it does not change
    while the process runs)."""
    return Path(path).read_bytes()


def key_of(*parts) -> str:
    """sha256 over ``parts`` (bytes, or anything with a stable ``str``), each length-prefixed."""
    digest = hashlib.sha256()
    for part in parts:
        data = part if isinstance(part, bytes) else str(part).encode()
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


def write_atomic(path: Path, data: bytes) -> bool:
    """Write ``data`` to ``path`` through a temporary file and a rename; False if it could not."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(data)
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
        return True
    except OSError:
        return False
