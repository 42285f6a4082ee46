"""The derived equations of motion as plain Python, cached so no process redoes the derivation.

:func:`twabr_drake.model.derivation.numeric_dynamics` runs the sympy
derivation (about 0.3 s of import and 0.3 s of algebra) and turns nu_dot into
code. The plant only needs that code: :func:`numeric_dynamics` here keeps it
in a file in the user's cache directory, named by a key of the derivation's
source (the bytes of ``derivation.py`` and ``conventions.py``), the sympy version and this module's
generator version. A changed derivation has another key, so a stale file is
never used; a missing, unreadable or corrupt file is regenerated; an
unwritable cache directory only costs the derivation in each process.

The directory is :func:`twabr_drake.cache.cache_dir`.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import numpy as np

from twabr_drake.cache import cache_dir, key_of, package_version, write_atomic
from twabr_drake.errors import InputError
from twabr_drake.model.conventions import check_rotor

# Bump when the way the cached code is written or loaded changes.
GENERATOR_VERSION = "1"
FUNCTION_NAME = "_lambdifygenerated"
MODULES = ("numpy", "math")
# The code is generated from these files: their bytes are the key.
_SOURCES = tuple(Path(__file__).with_name(name) for name in ("derivation.py", "conventions.py"))


def derivation_key(source: bytes | None = None) -> str:
    """sha256 of the derivation's source (``derivation.py``, ``conventions.py``; or
    ``source``), the sympy version and GENERATOR_VERSION."""
    source = b"".join(p.read_bytes() for p in _SOURCES) if source is None else source
    return key_of(source, package_version("sympy"), GENERATOR_VERSION)


def cache_path(rotor: str, module: str, key: str) -> Path:
    return cache_dir() / f"dynamics_{rotor}_{module}_{key[:24]}.py"


def _namespace(module):
    if module == "math":
        return {"sin": math.sin, "cos": math.cos}
    return {"sin": np.sin, "cos": np.cos}


def _load(source: str, module: str, key: str, filename: str):
    header, _, body = source.partition("\n")
    if header != f"# twabr-drake derivation {key}":
        raise InputError("cache key mismatch")
    namespace = _namespace(module)
    exec(compile(body, filename, "exec"), namespace)  # noqa: S102 - code this package wrote
    return namespace[FUNCTION_NAME]


@functools.lru_cache(maxsize=None)
def numeric_dynamics(rotor: str = "lab", module: str = "numpy"):
    """nu_dot(alpha, theta, v, alpha_dot, theta_dot, T_r, T_l, *params), as
    :func:`twabr_drake.model.derivation.numeric_dynamics`, from the cache when it is there."""
    check_rotor(rotor)
    if module not in MODULES:
        raise InputError(f"module must be one of {MODULES}, got {module!r}")
    key = derivation_key()
    path = cache_path(rotor, module, key)
    try:
        return _load(path.read_text(), module, key, str(path))
    except (OSError, ValueError, SyntaxError, KeyError, UnicodeDecodeError):
        pass
    from twabr_drake.model.derivation import dynamics_source  # sympy (via model.derivation): only on a cache miss

    text = f"# twabr-drake derivation {key}\n" + dynamics_source(rotor, module)
    write_atomic(path, text.encode())
    return _load(text, module, key, str(path))
