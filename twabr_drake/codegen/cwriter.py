"""Formatting numbers and matrices as C99 source, in double or single precision.

Doubles are written with ``repr`` (the shortest decimal that reads back as the
same double), so a double build holds exactly the values Python computed with;
a single build writes the same digits with an ``f`` suffix (the compiler rounds
them to the nearest float).
"""

from __future__ import annotations

import math

import numpy as np

from twabr_drake.errors import InputError

PRECISIONS = ("double", "single")


def check_precision(precision: str) -> str:
    if precision not in PRECISIONS:
        raise InputError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    return precision


class CWriter:
    """Numbers, arrays and math functions in the C of one precision.

    Parameters
    ----------
    precision : "double" (``twabr_real`` is double) or "single" (float).
    """

    def __init__(self, precision: str = "double"):
        self.precision = check_precision(precision)
        self.single = precision == "single"
        self.real = "float" if self.single else "double"

    def num(self, value) -> str:
        """One real literal (``INFINITY`` for an infinite value; NaN is refused)."""
        v = float(value)
        if math.isnan(v):
            raise InputError("code generation: a NaN in the design")
        if math.isinf(v):
            return "INFINITY" if v > 0 else "(-INFINITY)"
        text = repr(v)
        if "e" not in text and "." not in text:
            text += ".0"
        return f"{text}f" if self.single else text

    def fn(self, name: str) -> str:
        """The <math.h> function of this precision: ``atan2`` or ``atan2f``."""
        return f"{name}f" if self.single else name

    def vector(self, values) -> str:
        return "{" + ", ".join(self.num(v) for v in np.ravel(values)) + "}"

    def matrix(self, M) -> str:
        M = np.atleast_2d(np.asarray(M, dtype=float))
        rows = ",\n    ".join(self.vector(row) for row in M)
        return "{\n    " + rows + "}"

    def const_matrix(self, name: str, M, comment: str = "") -> str:
        """``static const twabr_real name[r][c] = {...};`` with an optional comment line."""
        M = np.atleast_2d(np.asarray(M, dtype=float))
        head = f"/* {comment} */\n" if comment else ""
        return f"{head}static const twabr_real {name}[{M.shape[0]}][{M.shape[1]}] = {self.matrix(M)};\n"

    def const_vector(self, name: str, v, comment: str = "") -> str:
        v = np.ravel(np.asarray(v, dtype=float))
        head = f"/* {comment} */\n" if comment else ""
        return f"{head}static const twabr_real {name}[{v.size}] = {self.vector(v)};\n"

    def matvec(self, out: str, M: str, x: str, rows: int, cols: int, op: str = "=") -> str:
        """Loop ``out[i] op sum_j M[i][j] x[j]`` (left to right, as numpy sums small products)."""
        return (f"for (i = 0; i < {rows}; ++i) {{\n"
                f"        twabr_real acc = 0;\n"
                f"        for (j = 0; j < {cols}; ++j) acc += {M}[i][j] * {x}[j];\n"
                f"        {out}[i] {op} acc;\n"
                f"    }}\n")
