"""The column-by-column row reductions (solver/numerics/rows.py) give numpy's row reductions."""
from __future__ import annotations

import numpy as np
import pytest

from solver.numerics.rows import put_rows, row_all, row_any, row_max, row_sum


@pytest.mark.parametrize("k", [1, 2, 3, 5])
def test_row_reductions_are_numpys(k):
    g = np.random.default_rng(k)
    a = g.normal(size=(1000, k))
    a[::7, 0] = np.nan  # NaN propagates as in np.max
    m = g.random((1000, k)) > 0.5
    assert np.array_equal(row_max(a), np.max(a, axis=1), equal_nan=True)
    assert np.array_equal(row_sum(a), np.sum(a, axis=1), equal_nan=True)
    assert np.array_equal(row_any(m), np.any(m, axis=1))
    assert np.array_equal(row_all(m), np.all(m, axis=1))
    strided = a[:, ::-1]  # any layout
    assert np.array_equal(row_max(strided), np.max(strided, axis=1), equal_nan=True)
    assert row_max(a).base is None or not np.shares_memory(row_max(a), a)  # a new array, the input kept


def test_put_rows_is_fancy_assignment():
    g = np.random.default_rng(3)
    idx = g.permutation(50)[:30]
    rows = g.normal(size=(30, 2))
    a, b = np.full((50, 2), np.nan), np.full((50, 2), np.nan)
    a[idx] = rows
    put_rows(b, idx, rows)
    assert np.array_equal(a, b, equal_nan=True)
