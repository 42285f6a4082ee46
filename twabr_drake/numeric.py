"""Numbers as numbers: one strict reading of a number, for files and flags alike.

Python's ``float`` and ``complex`` take more than a number: ``float("1_0")`` is
10, ``float(" 0.0_1 ")`` is 0.01, ``float("infinity")`` is inf. Every number a
user types (a flag, a CSV cell, a complex pole in a YAML file) is read here
instead, by :data:`DECIMAL`: an optional sign, digits with at most one dot, an
optional exponent (``5e-2``, ``-.5``, ``1E+3``); nothing else. A number must be
finite and, for a flag, inside a stated range (:func:`parse_number`,
:func:`number_flag`: no numeric flag without both ends).

Poles beyond the Nyquist frequency (:func:`check_poles_nyquist`): a continuous
pole s of a design sampled every Ts seconds is placed at z = exp(s Ts), and
exp(s Ts) = exp((s + 2 pi j / Ts) Ts): poles whose imaginary parts differ by
2 pi / Ts are one discrete pole. The rule kept here: |Im s| Ts < pi (strictly),
i.e. |Im s| below the Nyquist frequency pi / Ts, so every allowed s is the
unique preimage of its z in the strip |Im s| < pi / Ts and the design's poles
are the poles the user wrote. (At |Im s| = pi / Ts exactly, a conjugate pair
maps to one double real z; beyond it, s aliases to s - 2 pi j k / Ts.)
"""

from __future__ import annotations

import argparse
import math
import re

from twabr_drake.errors import InputError, short_repr

_DECIMAL = r"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
DECIMAL = re.compile(rf"^{_DECIMAL}$")  # a real number, as a user types it
_UNSIGNED = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
# a complex number: a, bj, a+bj, a-bj (with signs), no spaces or underscores
COMPLEX = re.compile(rf"^(?:{_DECIMAL}(?:[-+]{_UNSIGNED}[jJ])?|{_DECIMAL}[jJ])$")
INTEGER = re.compile(r"^[-+]?[0-9]+$")
_NOT_FINITE = re.compile(r"^[-+]?(inf|infinity|nan)$", re.IGNORECASE)


def _range_text(lo, hi, lo_open=False, hi_open=False):
    return f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"


def parse_number(text, name: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False,
                 hi_open: bool = False) -> float:
    """``text`` as a finite float in [lo, hi] (either end open on request); else an ``InputError``.

    Parameters
    ----------
    text : str
        The number as typed: sign, digits, at most one dot, an optional
        exponent. ``1_0``, ``0x10``, ``inf`` and spaces are refused.
    name : str
        What it is, for the message (``--ref-x``, ``trajectory row 3, t``).
    lo, hi : float, optional
        The allowed range, in the value's unit.
    """
    if not isinstance(text, str):
        raise InputError(f"{name} must be a number, got {short_repr(text)}")
    if _NOT_FINITE.match(text.strip()):
        raise InputError(f"{name} must be finite, got {short_repr(text)}")
    if not DECIMAL.match(text):
        raise InputError(f"{name} must be a number (digits, one dot, an optional exponent such as 5e-2), "
                         f"got {short_repr(text)}")
    value = float(text)
    if not math.isfinite(value):  # 1e999
        raise InputError(f"{name} must be finite, got {short_repr(text)}")
    return check_number(value, name, lo, hi, lo_open, hi_open, shown=text)


def check_number(value: float, name: str, lo=None, hi=None, lo_open=False, hi_open=False, shown=None) -> float:
    """A float already read, checked against [lo, hi]; the messages of :func:`parse_number`."""
    shown = short_repr(value if shown is None else shown)
    if lo is not None and (value <= lo if lo_open else value < lo):
        raise InputError(f"{name} must be {'>' if lo_open else '>='} {lo:g}, got {shown}")
    if hi is not None and (value >= hi if hi_open else value > hi):
        raise InputError(f"{name} must be {'<' if hi_open else '<='} {hi:g}, got {shown}")
    return value


def parse_integer(text, name: str, lo: int, hi: int) -> int:
    """``text`` as an integer in [lo, hi] (decimal digits and a sign only; ``1_0`` is refused)."""
    if not isinstance(text, str) or not INTEGER.match(text) or len(text) > 30:
        raise InputError(f"{name} must be an integer in [{lo}, {hi}], got {short_repr(text)}")
    value = int(text)
    if not lo <= value <= hi:
        raise InputError(f"{name} must be in [{lo}, {hi}], got {short_repr(text)}")
    return value


def parse_complex(text, name: str) -> complex | float:
    """A pole as typed: ``-3``, ``-3+2j``, ``-3-2.5e1j``, ``2j``; a real one is a float.

    Spaces are dropped (``-3 + 2j``); ``complex`` itself also takes ``1_0j`` and
    parentheses, refused here."""
    compact = text.replace(" ", "") if isinstance(text, str) else None
    if compact is None or not COMPLEX.match(compact):
        raise InputError(f"{name} = {short_repr(text)} is not a number (complex poles as \"-3+2j\")")
    value = complex(compact)
    if not (math.isfinite(value.real) and math.isfinite(value.imag)):
        raise InputError(f"{name} = {short_repr(text)} must be finite")
    return value.real if value.imag == 0 else value


def number_flag(name: str, lo: float, hi: float, lo_open: bool = False, hi_open: bool = False):
    """An argparse ``type=`` for a numeric flag: :func:`parse_number` with both ends given."""
    if lo is None or hi is None or not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name}: a numeric flag needs a finite range, got [{lo}, {hi}]")

    def parse(text):
        try:
            return parse_number(text, name, lo, hi, lo_open, hi_open)
        except InputError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    parse.__name__ = f"number {name}"
    return parse


def integer_flag(name: str, lo: int, hi: int):
    """An argparse ``type=`` for an integer flag: :func:`parse_integer` in [lo, hi]."""
    def parse(text):
        try:
            return parse_integer(text, name, lo, hi)
        except InputError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    parse.__name__ = f"integer {name}"
    return parse


def parse_numbers(text, name: str, count: int, lo: float, hi: float, what: str = "") -> tuple:
    """``count`` comma-separated numbers, each by :func:`parse_number` in [lo, hi]."""
    items = text.split(",") if isinstance(text, str) else []
    if len(items) != count:
        raise InputError(f"{name} must be {count} comma-separated numbers{f' {what}' if what else ''}, "
                         f"got {short_repr(text)}")
    return tuple(parse_number(item.strip(), name, lo, hi) for item in items)


def numbers_flag(name: str, count: int, lo: float, hi: float, what: str = ""):
    """An argparse ``type=`` for ``count`` comma-separated numbers in [lo, hi]."""
    def parse(text):
        try:
            return parse_numbers(text, name, count, lo, hi, what)
        except InputError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    parse.__name__ = f"numbers {name}"
    return parse


def nyquist_frequency(sample_time: float) -> float:
    """pi / Ts, rad/s."""
    return math.pi / sample_time


def check_poles_nyquist(poles, sample_time: float, name: str = "poles") -> None:
    """Refuse a continuous pole s with |Im s| Ts >= pi (see the module's rule).

    Parameters
    ----------
    poles : iterable of float or complex, 1/s
    sample_time : float, s
    name : str
        The poles' name for the message (``--poles``, ``control.observer_poles``).
    """
    limit = nyquist_frequency(sample_time)
    for i, p in enumerate(poles):
        imag = abs(complex(p).imag)
        if not imag * sample_time < math.pi:
            raise InputError(f"{name}[{i}] = {complex(p).real:g}{complex(p).imag:+g}j: |Im| = {imag:g} rad/s is not "
                             f"below the Nyquist frequency pi/Ts = {limit:.6g} rad/s (Ts = {sample_time:g} s), "
                             "so its discrete pole exp(s Ts) is also another pole's: give |Im| < pi/Ts")


# Significant digits of a number compared with a limit in a message: at least this many,
# more where needed (:func:`format_compare`), at most those of a float.
COMPARE_DIGITS = 4
MAX_FLOAT_DIGITS = 17


def format_compare(value: float, limit: float, digits: int = COMPARE_DIGITS) -> tuple[str, str]:
    """(value, limit) as text for a message that compares them ("peak 0.3802 N m > the limit 0.38 N m").

    Both are printed with ``digits`` significant digits (``g`` format), or with the
    fewest more that keep the printed numbers in the order of the numbers themselves:
    ``15.0003 > 15`` prints as ``15.0003`` and ``15``, never ``15`` and ``15``. Equal
    numbers print equal. The printed strings read back (``float``) compare as
    ``value`` and ``limit`` do.
    """
    value, limit = float(value), float(limit)
    order = (value > limit) - (value < limit)
    for n in range(digits, MAX_FLOAT_DIGITS + 1):
        a, b = f"{value:.{n}g}", f"{limit:.{n}g}"
        if ((float(a) > float(b)) - (float(a) < float(b))) == order:
            return a, b
    return repr(value), repr(limit)
