"""Direction geometry (bsdfcheck.reference_impl.geometry): the one definition the layers share."""

from __future__ import annotations

import importlib.util

import numpy as np

from bsdfcheck.checks import common
from bsdfcheck.domain import sphere_domain
from bsdfcheck.reference_impl import bsdf, distributions
from bsdfcheck.reference_impl.geometry import half_vector, reflect, same_rows, spherical


def test_spherical_reflect_and_half_vector_agree():
    """spherical gives unit vectors with z = cos theta; reflect about half_vector(wi, wo) gives wo back."""
    rng = np.random.default_rng(3)
    wi = spherical(rng.uniform(0.05, 1.0, 1000), rng.uniform(0.0, 2 * np.pi, 1000))
    wo = spherical(rng.uniform(0.05, 1.0, 1000), rng.uniform(0.0, 2 * np.pi, 1000))
    assert np.allclose(np.linalg.norm(wi, axis=1), 1.0, rtol=0, atol=1e-15)
    assert np.allclose(reflect(wi, half_vector(wi, wo)), wo, rtol=0, atol=1e-14)
    assert np.array_equal(half_vector(wi, -wi), np.zeros_like(wi))
    # cos theta = 1 + rounding: sin theta is clipped to 0, not NaN
    assert np.array_equal(spherical(np.array(1.0 + 1e-16), np.array(0.3)), np.array([0.0, 0.0, 1.0 + 1e-16]))


def test_same_rows_compares_bits_on_contiguous_and_strided_rows():
    w = np.tile([0.6, 0.0, 0.8], (1000, 1))
    assert same_rows(w) and same_rows(w[:, 0]) and same_rows(w[:1])  # (N, 3), a strided column, one row
    for row, col in ((0, 1), (999, 2), (500, 0)):
        v = w.copy()
        v[row, col] = np.nextafter(v[row, col], 1.0)
        assert not same_rows(v) and not same_rows(v[:, col])
    signed = w.copy()
    signed[7, 1] = -0.0  # equal values, other bits
    assert not same_rows(signed) and not same_rows(signed[:, 1])
    assert same_rows(np.full((5, 3), np.nan))  # the same NaN bits
    assert not same_rows(np.array([[1.0, 2.0], [2.0, 1.0], [1.0, 2.0]]))  # first and last rows alike


def test_users_share_the_one_definition():
    """The checks, the domain and the oracle use geometry's functions, not copies."""
    assert common.spherical is spherical
    assert bsdf.half_vector is half_vector
    d = sphere_domain(8, 4)
    phi, z = np.array([0.1, 2.0]), np.array([0.5, -0.2])
    assert np.array_equal(d.direction(phi, z), spherical(z, phi))
    assert distributions.TWO_PI == 2.0 * np.pi


def test_planted_adapters_are_not_in_the_package():
    """Test-only planted-bug adapters live in tests/planted_bugs.py, not in bsdfcheck.adapters."""
    assert importlib.util.find_spec("bsdfcheck.adapters.planted") is None


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    """Same shape, dtype and bits in every element (-0.0 is not 0.0, NaN is NaN)."""
    a, b = np.asarray(a), np.asarray(b)
    same = a.shape == b.shape and a.dtype == b.dtype
    return same and np.array_equal(a.reshape(-1).view(np.uint8), b.reshape(-1).view(np.uint8))


def _extreme_rows(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.standard_normal((n, 3)) * np.exp(rng.uniform(-400.0, 400.0, (n, 3)))
    special = np.array([0.0, -0.0, 1.0, -1.0, 1e16, -1e16, 1e308, -1e308, 5e-324, 1e-310, np.inf, -np.inf, np.nan])
    v[: n // 2] = rng.choice(special, (n // 2, 3))  # every combination of signed zeros, overflow, inf and NaN
    return v


def test_distribution_dot_is_numpys_sum():
    """``distributions._dot`` is ``np.sum(a * b, axis=-1)``: numpy sums a length-3 axis as ``(a0 + a1) + a2``
    (cancellation such as 1e16 - 1e16 + 1 tells the orders apart), for every shape the distributions pass
    (rows against rows, one row against many, one direction, strided views). Bit for bit but for the sign
    of a zero: numpy's sum of long arrays starts some rows from +0.0, so -0.0 + -0.0 + -0.0 may come out
    +0.0 (``G1`` only compares the dot with 0: its bits are the same, test below)."""
    dot = distributions._dot
    assert dot(np.array([[1e16, -1e16, 1.0]]), np.ones((1, 3)))[0] == 1.0 == np.sum([1e16, -1e16, 1.0])
    for n in (1, 2, 3, 7, 8, 9, 1000, 1 << 16):
        a, b = _extreme_rows(n, n), _extreme_rows(n, n + 7)
        pairs = [(a, b), (a[:1], b), (b, a[:1]), (a[0], b[0]), (a[::2], b[::2]), (a[1::2], b[: len(a[1::2])]),
                 (np.asfortranarray(a), b), (a[:, None, :], b[None, : min(n, 50), :])]
        with np.errstate(over="ignore", invalid="ignore", under="ignore"):
            for x, y in pairs:
                got, expected = dot(x, y), np.sum(x * y, axis=-1)
                zero = (np.asarray(got) == 0.0) & (np.asarray(expected) == 0.0)
                assert _bits_equal(np.where(zero, 0.0, got), np.where(zero, 0.0, expected))


def test_g1_is_the_sum_form_bit_for_bit(monkeypatch):
    """Every distribution's ``G1`` gives bit for bit the values of the ``np.sum(w * h, axis=-1)`` form it
    replaced (the same ``G1`` with ``_dot`` put back to the sum), for ``w`` per row and as one row."""
    rng = np.random.default_rng(11)
    h = spherical(rng.uniform(-1.0, 1.0, 20000), rng.uniform(0.0, 2 * np.pi, 20000))
    w = spherical(rng.uniform(-1.0, 1.0, 20000), rng.uniform(0.0, 2 * np.pi, 20000))
    h[:8] = _extreme_rows(8, 3)
    w[8:16] = _extreme_rows(8, 4)
    h[16:20] = [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -0.0, -1.0], [0.0, 1.0, 0.0]]
    w[20], h[20] = [0.6, 0.0, 0.8], [-0.8, 0.0, 0.6]  # w.h = 0 exactly
    dists = (distributions.GGX(0.2, 0.05), distributions.Beckmann(0.3, 0.1), distributions.Blinn(10.0, 100.0),
             distributions.WalterBeckmann(0.3, 0.1), distributions.WalterBlinn(10.0, 100.0))
    args = [(w, h), (w[:1], h), (w[20:21], h), (w[3], h[7])]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        got = [dist.G1(a, b) for dist in dists for a, b in args]
        monkeypatch.setattr(distributions, "_dot", lambda a, b: np.sum(a * b, axis=-1))
        expected = [dist.G1(a, b) for dist in dists for a, b in args]
    assert all(_bits_equal(g, e) for g, e in zip(got, expected, strict=True))
