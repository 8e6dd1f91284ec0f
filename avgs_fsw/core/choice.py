"""Site choice over a grid of figures of merit (low is smooth): the lab and the digital rules.

- "min" (laboratory): the cell with the lowest score.
- "row-column" (digital simulation): the cell lying in both the lowest-sum row and
  the lowest-sum column. The two are picked independently, so their intersection
  always exists; it need not be the lowest cell, which is the point: a smooth cell
  in rough surroundings is passed over for one in a smooth neighbourhood.

Ties are broken deterministically: the candidate nearest the grid centre, then the
lowest index (row first). For row-column the same order is applied to the tied rows
and, separately, to the tied columns. Hysteresis (`choose` with `current` and
`margin`) keeps the current site unless the rule's pick is better by more than a
fraction of the current score, so the lander does not hop between equal sites.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from avgs_fsw.errors import InputError

RULES = ("min", "row-column")


def _as_fom(fom: npt.ArrayLike) -> npt.NDArray[np.float64]:
    arr = np.asarray(fom)
    if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"figures of merit of shape {arr.shape}: need a rows x cols grid")
    if not np.issubdtype(arr.dtype, np.number) or np.issubdtype(arr.dtype, np.complexfloating):
        raise InputError(f"figures of merit of type {arr.dtype}: need real numbers")
    values = arr.astype(np.float64, copy=False)
    if np.isnan(values).any():
        raise InputError("figures of merit hold NaN")
    return values


def _centre_first(n: int) -> list[int]:
    """Indices 0..n-1 in preference order: nearest the centre first, then the lowest."""
    centre = (n - 1) / 2.0
    return sorted(range(n), key=lambda i: (abs(i - centre), i))


def _best_1d(values: npt.NDArray[np.float64]) -> int:
    """Index of the lowest value; ties go to the centre-most, then the lowest index."""
    low = float(values.min())
    for i in _centre_first(values.shape[0]):
        if values[i] == low:
            return i
    raise AssertionError("unreachable: the minimum is one of the values")


def choose_min(fom: npt.ArrayLike) -> tuple[int, int]:
    """(row, col) of the lowest score; ties to the cell nearest the centre, then row-major first."""
    values = _as_fom(fom)
    rows, cols = values.shape
    low = float(values.min())
    rc, cc = (rows - 1) / 2.0, (cols - 1) / 2.0
    tied = [(r, c) for r, c in zip(*np.nonzero(values == low), strict=True)]
    r, c = min(tied, key=lambda rc_: ((rc_[0] - rc) ** 2 + (rc_[1] - cc) ** 2, rc_[0], rc_[1]))
    return int(r), int(c)


def row_column_scores(fom: npt.ArrayLike) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Row sums (rows,) and column sums (cols,) of the scores."""
    values = _as_fom(fom)
    with np.errstate(invalid="ignore"):
        return values.sum(axis=1), values.sum(axis=0)


def choose_row_column(fom: npt.ArrayLike) -> tuple[int, int]:
    """(row, col): the lowest-sum row and the lowest-sum column, each tie to the centre, then lowest."""
    row_sums, col_sums = row_column_scores(fom)
    if np.isnan(row_sums).any() or np.isnan(col_sums).any():
        raise InputError("figures of merit mix +inf and -inf")
    return _best_1d(row_sums), _best_1d(col_sums)


def _better(pick: float, cur: float, margin: float) -> bool:
    """True if `pick` beats `cur` by more than `margin` x |cur| (an infinite current loses to any finite pick)."""
    if math.isinf(cur) and cur > 0:
        return pick < cur
    return pick < cur - margin * abs(cur)


def choose(
    fom: npt.ArrayLike,
    rule: str,
    current: tuple[int, int] | None = None,
    margin: float = 0.0,
) -> tuple[int, int]:
    """The rule's choice, with hysteresis around `current` (the site chosen last, same indexing).

    "min": keep `current` unless fom[pick] < fom[current] - margin * |fom[current]|.
    "row-column": the same test, applied to the row sums (current row against the
    lowest-sum row) and to the column sums separately; the result may keep the
    current row and move to a new column, or the reverse. With margin 0 the current
    site is kept at equal scores and left for any strictly better one.
    """
    values = _as_fom(fom)
    if rule not in RULES:
        raise InputError(f"rule {rule!r}: expected one of {', '.join(RULES)}")
    if not (math.isfinite(margin) and margin >= 0.0):
        raise InputError(f"margin {margin}: must be a finite number >= 0")
    rows, cols = values.shape
    if current is not None:
        if len(current) != 2 or not (0 <= current[0] < rows and 0 <= current[1] < cols):
            raise InputError(f"current site {current} is outside the {rows} x {cols} grid")
    if rule == "min":
        pick = choose_min(values)
        if current is None or _better(float(values[pick]), float(values[current]), margin):
            return pick
        return int(current[0]), int(current[1])
    row, col = choose_row_column(values)
    if current is None:
        return row, col
    row_sums, col_sums = row_column_scores(values)
    cr, cc = int(current[0]), int(current[1])
    if not _better(float(row_sums[row]), float(row_sums[cr]), margin):
        row = cr
    if not _better(float(col_sums[col]), float(col_sums[cc]), margin):
        col = cc
    return row, col
