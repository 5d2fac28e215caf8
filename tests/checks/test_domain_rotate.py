"""Domain rotations (bsdfcheck.domain.rotate): the matrix product written out per component.

A row's rotated value must depend on that row alone (the same bits whatever the rows around it, their
count, the machine's BLAS or its threads), agree with ``v @ m`` to a few ulps, and keep non-finite rows
to themselves; ``to_local`` and ``from_local`` of a rotated domain are inverse to the same precision.
"""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck.domain import Domain, rotate
from bsdfcheck.lobe_domain import mirror_frame

EPS = np.finfo(np.float64).eps


def _matrices(rng: np.random.Generator) -> list[np.ndarray]:
    frame = mirror_frame(np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9]))
    return [frame, frame.T, rng.standard_normal((3, 3))]


@pytest.mark.parametrize("n", [1, 7, 16384, 16385, 3 * 16384 + 5, 1 << 19])
def test_rotate_is_the_matrix_product_row_by_row_whatever_the_rows_around(n: int):
    rng = np.random.default_rng(n)
    v = rng.standard_normal((n, 3))
    for m in _matrices(rng):
        out = rotate(v, m)
        assert out.shape == (n, 3)
        # the product to a few ulps of its terms' magnitudes
        assert np.all(np.abs(out - v @ m) <= 4 * EPS * (np.abs(v) @ np.abs(m)))
        # the same bits for any split of the rows, and for one row alone
        cuts = np.sort(rng.integers(0, n + 1, 3))
        parts = np.concatenate([rotate(p, m) for p in np.split(v, cuts)])
        assert np.array_equal(out, parts)
        k = int(rng.integers(0, n))
        assert np.array_equal(out[k], rotate(v[k], m)) and np.array_equal(out[k], rotate(v[k:k + 1], m)[0])
        # the written-out formula itself
        assert np.array_equal(out[k], [(v[k, 0] * m[0, j] + v[k, 1] * m[1, j]) + v[k, 2] * m[2, j] for j in range(3)])


def test_rotate_keeps_non_finite_rows_to_themselves_and_takes_views():
    rng = np.random.default_rng(3)
    base = rng.standard_normal((50_000, 6))
    v = base[:, ::2]  # a strided view
    v[5] = np.nan
    v[16386] = np.inf
    m = rng.standard_normal((3, 3))
    out = rotate(v, m)
    bad = ~np.isfinite(out).all(axis=1)
    assert set(np.flatnonzero(bad)) == {5, 16386}
    assert np.array_equal(out[~bad], rotate(np.ascontiguousarray(v[~bad]), m))


def test_rotated_domain_round_trip():
    frame = mirror_frame(np.array([0.5, 0.1, np.sqrt(1 - 0.26)]))
    dom = Domain(np.linspace(0.0, 2 * np.pi, 65), np.linspace(-1.0, 1.0, 33), kind="grid", frame=frame)
    rng = np.random.default_rng(9)
    w = rng.standard_normal((3 * 16384 + 11, 3))
    assert np.array_equal(dom.to_local(w), rotate(w, frame.T))
    assert np.array_equal(dom.from_local(w), rotate(w, frame))
    assert np.allclose(dom.from_local(dom.to_local(w)), w, rtol=0.0, atol=16 * EPS * np.abs(w).max())
