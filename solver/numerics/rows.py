"""Reductions across the few columns of tall arrays, (n, 2) residuals, (n, 3)
coordinates or their masks, and assignments to their rows.

numpy reduces along a short last axis row by row, an inner loop of two or three
elements per row: ``np.max(a, axis=1)`` takes 3 ms on (90000, 2), the same
maximum column by column (``np.maximum(a[:, 0], a[:, 1])``) 0.05 ms.  These
functions apply the operation column by column; the results are the same
(the columns combined in their order, as numpy's row reduction does for so few)."""
from __future__ import annotations

import numpy as np


def _by_columns(op, a: np.ndarray) -> np.ndarray:
    a = np.asarray(a)
    out = a[:, 0].copy()
    for j in range(1, a.shape[1]):
        op(out, a[:, j], out=out)
    return out


def row_max(a: np.ndarray) -> np.ndarray:
    """The largest element of every row of ``a`` (n, k), k >= 1."""
    return _by_columns(np.maximum, a)


def row_sum(a: np.ndarray) -> np.ndarray:
    """The sum of every row of ``a`` (n, k), k >= 1."""
    return _by_columns(np.add, a)


def row_any(a: np.ndarray) -> np.ndarray:
    """Whether any element of every row of the mask ``a`` (n, k), k >= 1, is set."""
    return _by_columns(np.logical_or, a)


def row_all(a: np.ndarray) -> np.ndarray:
    """Whether every element of every row of the mask ``a`` (n, k), k >= 1, is set."""
    return _by_columns(np.logical_and, a)


def put_rows(out: np.ndarray, idx: np.ndarray, rows: np.ndarray) -> None:
    """``out[idx] = rows`` for (n, k) arrays, column by column (numpy's fancy
    assignment of rows of 2 or 3 is 3x slower than that of single elements)."""
    for j in range(out.shape[1]):
        out[idx, j] = rows[:, j]
