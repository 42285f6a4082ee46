"""The linear-algebra helpers every design uses: pole placement on a discrete
model, the reference gain N (lab eq. 26), controllability and observability.

``controllers/`` and ``estimation/`` both import them from here:

- ``place_discrete(A_d, B_d, poles, Ts)``: K with eig(A_d - B_d K) = e^{s_i Ts};
- ``reference_gain(A_d, B_d, K)``: N = [C_d (I - (A_d - B_d K))^-1 B_d]^-1;
- ``controllability``, ``observability`` and the ``require_*`` checks (from
  :mod:`twabr_drake.analysis.linearize`, re-exported).
"""

from __future__ import annotations

from twabr_drake.errors import InputError

import io
import warnings
from pathlib import Path

import numpy as np

from twabr_drake.analysis.linearize import (controllability, observability, output_matrix,  # noqa: F401
                                            require_controllable, require_detectable, require_observable,
                                            require_stabilizing)
from twabr_drake import cache
from twabr_drake.cache import cache_dir, key_of, write_atomic
from twabr_drake.model.plant import TRACKED

# Tracked outputs y = [x, alpha] (eq. 24).
NUM_REFERENCES = len(TRACKED)

def tracking_output_matrix() -> np.ndarray:
    """C_d picking the tracked outputs [x, alpha] from the state."""
    return output_matrix(TRACKED)


def check_continuous_poles(poles, n: int, max_multiplicity: int, what: str = "poles") -> np.ndarray:
    """Validate requested continuous poles s_i (1/s); returns them as a complex array."""
    try:
        s = np.asarray(poles, dtype=complex).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be numbers, got {poles!r}") from None
    if s.size != n:
        raise InputError(f"{what}: need exactly {n} poles, got {s.size}")
    if not np.all(np.isfinite(s)):
        raise InputError(f"{what} must be finite, got {list(s)}")
    bad = [p for p in s if p.real >= 0]
    if bad:
        raise InputError(f"{what} must have negative real parts (stable, left half-plane), got {bad}")
    for p in s[s.imag != 0]:
        if np.sum(np.isclose(s, p.conjugate(), rtol=0, atol=1e-12 * max(1, abs(p)))) != \
                np.sum(np.isclose(s, p, rtol=0, atol=1e-12 * max(1, abs(p)))):
            raise InputError(f"{what}: complex pole {p} needs its conjugate {p.conjugate()} (same multiplicity)")
    for p in s:
        count = np.sum(np.isclose(s, p, rtol=0, atol=1e-12 * max(1, abs(p))))
        if count > max_multiplicity:
            raise InputError(f"{what}: pole {p} is repeated {count} times, more than rank(B) = {max_multiplicity}")
    return s


def discrete_poles(poles, Ts: float) -> np.ndarray:
    """z_i = e^{s_i Ts}."""
    return np.exp(np.asarray(poles, dtype=complex) * Ts)


def place_discrete(A_d, B_d, poles, Ts: float) -> np.ndarray:
    """K such that eig(A_d - B_d K) = {e^{s_i Ts}}.

    Parameters
    ----------
    A_d : (n, n) array_like, B_d : (n, m) array_like
        Discrete model.
    poles : sequence of n complex
        Continuous poles s_i, 1/s, negative real parts, conjugate pairs.
    Ts : float
        Sample time, s.

    Returns
    -------
    K : (m, n) ndarray
    """
    A_d = np.asarray(A_d, dtype=float)
    B_d = np.asarray(B_d, dtype=float)
    n = A_d.shape[0]
    s = check_continuous_poles(poles, n, np.linalg.matrix_rank(B_d))
    require_controllable(A_d, B_d, "pole placement")
    z = discrete_poles(s, Ts)
    z = np.where(np.abs(z.imag) < 1e-14, z.real, z)  # exact conjugates and reals
    path = _cache_path(A_d, B_d, z)
    K = _cached_gain(path, A_d, B_d, z)
    if K is None:
        K = _place(A_d, B_d, z)
        buffer = io.BytesIO()
        np.save(buffer, K, allow_pickle=False)
        write_atomic(path, buffer.getvalue())
    return K


def _place(A_d, B_d, z) -> np.ndarray:
    import scipy.signal  # scipy.signal: slow to import; only on this path

    # scipy's robust Tits-Yang placement first; it can miss repeated poles, and
    # then Varga's Schur method (SLICOT, through python-control) takes over.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            K = np.asarray(scipy.signal.place_poles(A_d, B_d, z, method="YT", maxiter=100).gain_matrix)
        except ValueError:
            K = None
    if K is None or placement_error(A_d - B_d @ K, z) > PLACEMENT_TOL:
        import control  # python-control: slow to import (scipy.signal, matplotlib); only on this path

        K = np.asarray(control.place_varga(A_d, B_d, z, dtime=True))
    error = placement_error(A_d - B_d @ K, z)
    if error > PLACEMENT_TOL:
        raise InputError(f"pole placement: the poles could not be placed to {PLACEMENT_TOL:g} "
                         f"(off by {error:.3g}); choose poles further apart")
    return K


# Placed gains are cached (twabr_drake.cache), keyed by A_d, B_d, the discrete
# poles, this module's source and the versions of scipy and python-control:
# the placement is deterministic, and scipy.signal alone takes 0.7 s to import.
_SOURCE = Path(__file__)


def _cache_path(A_d, B_d, z) -> Path:
    key = key_of(np.ascontiguousarray(A_d, dtype=float).tobytes(), np.ascontiguousarray(B_d, dtype=float).tobytes(),
                 A_d.shape, B_d.shape, np.ascontiguousarray(z, dtype=complex).tobytes(), cache.source_bytes(_SOURCE),
                 cache.package_version("scipy"), cache.package_version("control"))
    return cache_dir() / f"place_{key[:32]}.npy"


def _cached_gain(path, A_d, B_d, z):
    """The cached K, if there is one of the right shape that places z; else None."""
    try:
        K = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError):
        return None
    if K.shape != (B_d.shape[1], A_d.shape[0]) or not np.all(np.isfinite(K)):
        return None
    got = np.linalg.eigvals(A_d - B_d @ K)
    distance = np.abs(got[:, None] - np.asarray(z)[None, :])
    if max(distance.min(axis=0).max(), distance.min(axis=1).max()) > PLACEMENT_TOL:
        return None
    return K


# Accepted distance of the placed from the requested discrete poles; a pole
# repeated twice is only determined to about sqrt(machine epsilon).
PLACEMENT_TOL = 1e-6


def placement_error(F, z) -> float:
    """Largest distance between eig(F) and z, matched one to one."""
    import scipy.optimize  # scipy.optimize: slow to import (0.5 s); only on this path

    got = np.linalg.eigvals(F)
    cost = np.abs(got[:, None] - np.asarray(z)[None, :])
    rows, cols = scipy.optimize.linear_sum_assignment(cost)
    return float(cost[rows, cols].max())


def reference_gain(A_d, B_d, K, C_d=None) -> np.ndarray:
    """N = [C_d (I - (A_d - B_d K))^-1 B_d]^-1 (eq. 26)."""
    C_d = tracking_output_matrix() if C_d is None else np.asarray(C_d, dtype=float)
    n = A_d.shape[0]
    dc_gain = C_d @ np.linalg.solve(np.eye(n) - (A_d - B_d @ K), B_d)
    if np.linalg.cond(dc_gain) > 1e12:
        raise InputError("reference gain: C_d (I - (A_d - B_d K))^-1 B_d is singular; "
                         "the closed loop cannot track these outputs")
    return np.linalg.inv(dc_gain)
