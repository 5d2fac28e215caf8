"""Domain rotations in blocks (bsdfcheck.domain.rotate) give bitwise the plain matrix product.

``to_local``/``from_local`` of a rotated domain multiply in blocks of ``ROTATE_BLOCK`` rows, so that
BLAS keeps its small-matrix kernel (its threaded general path is up to 300x slower for K = 3). The
blocks must not change a single bit: each row is the same dot products of the same operands.
"""

from __future__ import annotations

import numpy as np
import pytest

from bsdfcheck.domain import ROTATE_BLOCK, Domain, rotate
from bsdfcheck.lobe_domain import mirror_frame


@pytest.mark.parametrize("n", [1, 7, ROTATE_BLOCK, ROTATE_BLOCK + 1, 3 * ROTATE_BLOCK + 5, 1 << 19])
def test_rotate_is_bitwise_the_matrix_product(n: int):
    rng = np.random.default_rng(n)
    v = rng.standard_normal((n, 3))
    frame = mirror_frame(np.array([0.3, -0.2, 0.9]) / np.linalg.norm([0.3, -0.2, 0.9]))
    for m in (frame, frame.T, rng.standard_normal((3, 3))):
        out = rotate(v, m)
        assert out.shape == (n, 3)
        assert np.array_equal(out, v @ m)


def test_rotate_keeps_non_finite_rows_and_views():
    rng = np.random.default_rng(3)
    v = rng.standard_normal((4 * ROTATE_BLOCK, 6))[:, ::2]  # a strided view
    v[5] = np.nan
    v[ROTATE_BLOCK + 2] = np.inf
    m = rng.standard_normal((3, 3))
    assert np.array_equal(rotate(v, m), v @ m, equal_nan=True)


def test_rotated_domain_round_trip_is_the_plain_product():
    frame = mirror_frame(np.array([0.5, 0.1, np.sqrt(1 - 0.26)]))
    dom = Domain(np.linspace(0.0, 2 * np.pi, 65), np.linspace(-1.0, 1.0, 33), kind="grid", frame=frame)
    rng = np.random.default_rng(9)
    w = rng.standard_normal((3 * ROTATE_BLOCK + 11, 3))
    assert np.array_equal(dom.to_local(w), w @ frame.T)
    assert np.array_equal(dom.from_local(w), w @ frame)
