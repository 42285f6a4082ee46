"""Reference trajectory files (``--trajectory FILE.csv``), read with the guards of a robot file.

The file is a regular UTF-8 file of at most :data:`MAX_TRAJECTORY_BYTES`
(:func:`twabr_drake.model.yaml_input.read_text`: no FIFO, no ``/dev/zero``),
with the header ``t,x_r,alpha_r`` (in any order) and one row per knot:

- every cell a plain decimal number (:func:`twabr_drake.numeric.parse_number`:
  ``1_0`` and ``inf`` are refused, ``5e-2`` is fine); every row exactly the
  header's fields (a cell beyond the header is refused, not dropped);
- t in s, strictly increasing, consecutive knots at least
  :data:`MIN_KNOT_SPACING` apart (Drake's first-order hold needs them apart;
  1e-300 s apart would also be a meaningless slope); |t| <= :data:`MAX_TIME`;
- the trajectory covers the run: its first knot is at or before t = 0 (the
  run's start), so the reference at every instant comes from the file; after
  the last knot it is held (arrive and stay). A file whose first knot is at
  t = 1e9 s is refused instead of holding its first value for the whole run;
- |x_r| and |alpha_r| <= :data:`MAX_REFERENCE` (m, rad).
"""

from __future__ import annotations

import csv
import io

import numpy as np

from twabr_drake.errors import InputError, short_repr
from twabr_drake.model.yaml_input import read_text, short_path
from twabr_drake.numeric import parse_number

COLUMNS = ("t", "x_r", "alpha_r")
MAX_TRAJECTORY_BYTES = 16 * 1024 * 1024  # bytes: 10 minutes at 1 kHz is about 15 MB
MIN_KNOT_SPACING = 1e-6  # s, between consecutive knots
MAX_TIME = 1e6  # s, |t| of any knot (11.6 days)
MAX_REFERENCE = 100.0  # m and rad, |x_r| and |alpha_r| (as --ref-x and --ref-alpha)
RUN_START = 0.0  # s


def read_trajectory(path, flag: str = "--trajectory") -> np.ndarray:
    """The knots of a trajectory file: an (n, 3) array of t (s), x_r (m), alpha_r (rad).

    A file of one row is a constant reference. Every failure is one
    :class:`InputError` line naming ``flag``, the file, and the row or rule.
    """
    name = f"{flag} {short_path(path)}"
    text = read_text(path, f"{flag} file", MAX_TRAJECTORY_BYTES)
    try:
        reader = csv.reader(io.StringIO(text, newline=""), strict=True)
        header = next(reader, None)
        rows = [row for row in reader if row]  # blank lines skipped
    except csv.Error as err:
        raise InputError(f"{name}: not a CSV file ({err})") from None
    header = [h.strip() for h in header] if header is not None else []
    if sorted(header) != sorted(COLUMNS) or not rows:
        raise InputError(f"{name}: needs a header t,x_r,alpha_r and at least one row, got header "
                         f"{short_repr(','.join(header))}")
    order = [header.index(c) for c in COLUMNS]
    data = np.empty((len(rows), 3))
    for i, row in enumerate(rows):
        line = i + 2  # the header is line 1
        if len(row) != len(header):
            raise InputError(f"{name}: line {line} has {len(row)} field(s), the header {len(header)} "
                             f"(t,x_r,alpha_r): every field is used, so an extra or missing one is refused")
        for j, (column, k) in enumerate(zip(COLUMNS, order)):
            bound = MAX_TIME if column == "t" else MAX_REFERENCE
            data[i, j] = parse_number(row[k].strip(), f"{name}: line {line}, {column}", -bound, bound)
    check_knots(data, name)
    return data


def check_knots(data: np.ndarray, name: str = "trajectory") -> None:
    """Times strictly increasing at :data:`MIN_KNOT_SPACING` at least; first knot at or before t = 0."""
    t = data[:, 0]
    gaps = np.diff(t)
    if gaps.size and np.min(gaps) < MIN_KNOT_SPACING:
        i = int(np.argmin(gaps))
        raise InputError(f"{name}: t must increase by at least {MIN_KNOT_SPACING:g} s from row to row; rows "
                         f"{i + 1} and {i + 2} (t = {float(t[i])!r} and {float(t[i + 1])!r} s) are {gaps[i]:.3g} s apart")
    if t[0] > RUN_START:
        raise InputError(f"{name}: the first knot is at t = {t[0]:g} s, after the run's start (t = 0): the "
                         "trajectory must cover the run; start it at t <= 0 s")
