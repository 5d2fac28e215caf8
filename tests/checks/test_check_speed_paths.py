"""The column forms the checks use on their hot paths give bitwise the numpy expressions they replace."""

from __future__ import annotations

import numpy as np

from bsdfcheck.checks.common import finite_rows, row_norms


def _rows(n: int) -> np.ndarray:
    rng = np.random.default_rng(n)
    v = rng.standard_normal((n, 3)) * np.exp(rng.uniform(-300.0, 300.0, (n, 1)))
    v[:6] = [[0.0, -0.0, 0.0], [1e-300, 1e300, 1.0], [np.inf, 1.0, np.nan], [-np.inf, 0.0, 0.0],
             [1e-320, 5e-324, -1e-310], [0.6, 0.0, 0.8]]
    return v


def test_row_norms_is_numpys_norm_bit_for_bit():
    for n in (6, 1000, 1 << 18):
        v = _rows(n)
        with np.errstate(over="ignore", invalid="ignore"):
            assert np.array_equal(row_norms(v), np.linalg.norm(v, axis=1), equal_nan=True)


def test_finite_rows_is_all_isfinite():
    v = _rows(5000)
    v[100:200, 1] = np.nan
    v[300:310, 2] = -np.inf
    assert np.array_equal(finite_rows(v), np.all(np.isfinite(v), axis=1))
