"""Brent's root finder and bounded minimizer for scalar functions, without importing scipy.optimize.

``twabr analyze`` needs a few roots and minima of one variable (the margins'
crossing frequencies); ``scipy.optimize`` takes about 0.5 s to import (it
loads linprog, sparse and special function modules). These are the
algorithms scipy runs for ``brentq`` (Brent 1973, as scipy's ``brentq.c``)
and ``minimize_scalar(method="bounded")`` (``fminbound``), step for step, so
they give scipy's numbers; ``tests/test_analysis_norms.py`` checks that.
"""

from __future__ import annotations

import math

import numpy as np

from twabr_drake.errors import InputError

RTOL = 4 * 2.220446049250313e-16  # scipy's brentq default rtol
MAX_ITERATIONS = 100  # scipy's brentq default maxiter
MAX_EVALUATIONS = 500  # scipy's bounded minimize_scalar default maxiter
SQRT_EPS = math.sqrt(2.2e-16)  # as scipy's fminbound
GOLDEN_MEAN = 0.5 * (3.0 - math.sqrt(5.0))


class NumericalError(RuntimeError):
    """An internal numerical failure: a bug of this package, never the user's input."""


def brentq(f, a: float, b: float, xtol: float = 2e-12, rtol: float = RTOL, maxiter: int = MAX_ITERATIONS,
           fa: float | None = None, fb: float | None = None) -> float:
    """A root of ``f`` in [a, b], where f(a) and f(b) have opposite signs (scipy's ``brentq``).

    ``fa``, ``fb``: f(a) and f(b) when the caller has them already (a grid's values), so the
    bracket is the one the caller saw, not a second evaluation that may differ in the last bit."""
    xpre, xcur = float(a), float(b)
    xblk = fblk = spre = scur = 0.0
    fpre = float(f(xpre)) if fa is None else float(fa)
    fcur = float(f(xcur)) if fb is None else float(fb)
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    if math.copysign(1, fpre) == math.copysign(1, fcur):
        raise NumericalError(f"brentq: f({a}) = {fpre} and f({b}) = {fcur} must have opposite signs")
    for _ in range(maxiter):
        if fpre != 0 and fcur != 0 and math.copysign(1, fpre) != math.copysign(1, fcur):
            xblk, fblk = xpre, fpre
            spre = scur = xcur - xpre
        if abs(fblk) < abs(fcur):
            xpre, xcur, xblk = xcur, xblk, xcur
            fpre, fcur, fblk = fcur, fblk, fcur
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:  # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:  # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            if 2 * abs(stry) < min(abs(spre), 3 * abs(sbis) - delta):
                spre, scur = scur, stry  # accept the step
            else:
                spre = scur = sbis  # bisect
        else:
            spre = scur = sbis
        xpre, fpre = xcur, fcur
        xcur += scur if abs(scur) > delta else (delta if sbis > 0 else -delta)
        fcur = float(f(xcur))
    return xcur


def minimize_bounded(f, lo: float, hi: float, xatol: float = 1e-5, maxiter: int = MAX_EVALUATIONS) -> tuple:
    """(x, f(x)) of a minimum of ``f`` on [lo, hi] (scipy's ``minimize_scalar(method="bounded")``)."""
    a, b = float(lo), float(hi)
    if not (math.isfinite(a) and math.isfinite(b)) or a > b:
        raise InputError(f"minimize_bounded: need finite bounds lo <= hi, got [{lo}, {hi}]")
    fulc = a + GOLDEN_MEAN * (b - a)
    nfc = xf = fulc
    rat = e = 0.0
    x = xf
    fx = float(f(x))
    num = 1
    ffulc = fnfc = fx
    xm = 0.5 * (a + b)
    tol1 = SQRT_EPS * abs(xf) + xatol / 3.0
    tol2 = 2.0 * tol1
    while abs(xf - xm) > (tol2 - 0.5 * (b - a)):
        golden = True
        if abs(e) > tol1:  # a parabolic fit
            golden = False
            r = (xf - nfc) * (fx - ffulc)
            q = (xf - fulc) * (fx - fnfc)
            p = (xf - fulc) * q - (xf - nfc) * r
            q = 2.0 * (q - r)
            if q > 0.0:
                p = -p
            q = abs(q)
            r, e = e, rat
            if abs(p) < abs(0.5 * q * r) and p > q * (a - xf) and p < q * (b - xf):
                rat = (p + 0.0) / q
                x = xf + rat
                if (x - a) < tol2 or (b - x) < tol2:
                    rat = tol1 * (_sign(xm - xf) + ((xm - xf) == 0))
            else:
                golden = True
        if golden:  # a golden-section step
            e = a - xf if xf >= xm else b - xf
            rat = GOLDEN_MEAN * e
        x = xf + (_sign(rat) + (rat == 0)) * max(abs(rat), tol1)
        fu = float(f(x))
        num += 1
        if fu <= fx:
            if x >= xf:
                a = xf
            else:
                b = xf
            fulc, ffulc = nfc, fnfc
            nfc, fnfc = xf, fx
            xf, fx = x, fu
        else:
            if x < xf:
                a = x
            else:
                b = x
            if fu <= fnfc or nfc == xf:
                fulc, ffulc = nfc, fnfc
                nfc, fnfc = x, fu
            elif fu <= ffulc or fulc == xf or fulc == nfc:
                fulc, ffulc = x, fu
        xm = 0.5 * (a + b)
        tol1 = SQRT_EPS * abs(xf) + xatol / 3.0
        tol2 = 2.0 * tol1
        if num >= maxiter:
            break
    return xf, fx


def grid_roots(f, grid, values, atol: float = 0.0, xtol: float = 1e-14) -> list[float]:
    """Roots of the real function ``f`` located on an increasing ``grid``, where ``values`` = f(grid).

    The rules, so that no answer depends on the last bit of a grid value:

    * a grid value with ``|f| <= atol`` is zero; each run of zeros is one root, at its middle
      grid point (a crossing if the neighbours' signs differ, a touch if not: both are roots;
      at an end of the grid, the end point is the root);
    * between neighbours of opposite sign, one root, refined by :func:`brentq` on the bracket
      the grid gives (its end values passed in, never re-evaluated);
    * at a local minimum of ``|f|`` between neighbours of its own sign, the minimum is refined
      (:func:`minimize_bounded`): if f changes sign there, two roots (a close pair the grid steps
      over); if it reaches ``|f| <= atol``, one (a tangent touch).
    """
    w = np.asarray(grid, dtype=float)
    v = np.asarray(values, dtype=float)
    if w.shape != v.shape or w.ndim != 1:
        raise NumericalError(f"grid_roots: grid {w.shape} and values {v.shape} must be equal 1-D shapes")
    s = np.where(np.abs(v) <= atol, 0, np.sign(v)).astype(int)
    roots = []
    k = 0
    while k < s.size:  # runs of zeros
        if s[k] != 0:
            k += 1
            continue
        end = k
        while end + 1 < s.size and s[end + 1] == 0:
            end += 1
        roots.append(float(w[k] if k == 0 else w[end] if end == s.size - 1 else w[(k + end) // 2]))
        k = end + 1
    for k in np.flatnonzero(s[:-1] * s[1:] < 0):
        roots.append(brentq(f, w[k], w[k + 1], xtol=xtol, fa=v[k], fb=v[k + 1]))
    a = np.abs(v)
    inner = np.arange(1, s.size - 1)
    minima = inner[(a[1:-1] < a[:-2]) & (a[1:-1] < a[2:]) & (s[:-2] == s[1:-1]) & (s[1:-1] == s[2:]) & (s[1:-1] != 0)]
    for k in minima:
        sign = s[k]
        x, fx = minimize_bounded(lambda x: sign * f(x), w[k - 1], w[k + 1], xatol=xtol)
        fx = sign * fx
        if abs(fx) <= atol:
            roots.append(float(x))
        elif np.sign(fx) != sign:
            roots += [brentq(f, w[k - 1], x, xtol=xtol, fa=v[k - 1], fb=fx),
                      brentq(f, x, w[k + 1], xtol=xtol, fa=fx, fb=v[k + 1])]
    return sorted(roots)


def _sign(v: float) -> float:
    return (v > 0) - (v < 0)
