"""Direction geometry (bsdfcheck.reference_impl.geometry): the one definition the layers share."""

from __future__ import annotations

import importlib.util

import numpy as np

from bsdfcheck.checks import common
from bsdfcheck.domain import sphere_domain
from bsdfcheck.reference_impl import bsdf, distributions
from bsdfcheck.reference_impl.geometry import half_vector, reflect, spherical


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
