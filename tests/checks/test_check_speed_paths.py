"""The column forms the checks use on their hot paths give bitwise the numpy expressions they replace."""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck.checks.common import GuideSearch, finite_rows, row_norms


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


@pytest.mark.parametrize("n_cells,concentration", [(3, 1.0), (100, 1.0), (5000, 0.3), (20000, 0.05), (4000, 1e-3)])
def test_guide_search_is_searchsorted(n_cells: int, concentration: float) -> None:
    """GuideSearch gives np.searchsorted(cdf, x, side='right') for every x: random, at and next to the entries."""
    rng = np.random.default_rng(n_cells)
    q = 0.1 / n_cells + 0.9 * rng.dirichlet(np.full(n_cells, concentration))  # the furnace's defensive mixture
    cdf = np.cumsum(q / q.sum())
    cdf[n_cells // 2: n_cells // 2 + 2] = cdf[n_cells // 2]  # a zero-mass cell: a tie
    x = np.concatenate([rng.random(1 << 16) * cdf[-1], cdf, np.nextafter(cdf, 0.0), np.nextafter(cdf, 2.0),
                        [0.0, -1.0, cdf[-1], 2.0, np.nextafter(cdf[0], 0.0)]])
    search = GuideSearch(cdf)
    assert np.array_equal(search(x), np.searchsorted(cdf, x, side="right"))
    # and the table answers most of them (not the searchsorted fallback), where the cdf is long enough
    if n_cells >= GuideSearch.MIN_ENTRIES and concentration >= 0.05:
        assert search.steps <= GuideSearch.MAX_STEPS
