"""Direction geometry shared by the oracle, the checks, the adapters and the reports (numpy float64).

Directions are unit vectors in the local frame: z is the surface normal, ``wi`` and ``wo`` point
away from the surface (docs/math.md 1). Each formula lives here once.
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi


def same_rows(a: np.ndarray) -> bool:
    """Whether every row (along axis 0) of the float64 array ``a`` equals its first row bit for bit.

    A check that holds ``wi`` fixed passes the same direction in every row; its callers then evaluate
    the terms of ``wi`` once. Bits, not values: ``-0.0`` differs from ``0.0``, equal NaNs match.
    """
    b = a.view(np.uint64)
    if len(b) < 2:
        return True
    if b.flags.c_contiguous:
        # The flat bits against themselves one row later: a contiguous comparison, ~5x faster than
        # rows against a broadcast first row (the same answer); the last row first, where most differ.
        flat = b.reshape(-1)
        c = flat.size // len(b)
        return bool((flat[-c:] == flat[:c]).all() and np.array_equal(flat[c:], flat[:-c]))
    return bool((b[-1] == b[0]).all() and (b == b[0]).all())


def spherical(cos_theta: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """Unit vectors ``(sin theta cos phi, sin theta sin phi, cos theta)`` (docs/math.md 1).

    ``sin theta = sqrt(1 - cos^2 theta)``, clipped to [0, 1] against rounding; the last axis holds
    the components.
    """
    s = np.sqrt(np.clip(1.0 - cos_theta * cos_theta, 0.0, 1.0))
    return _stack3(s * np.cos(phi), s * np.sin(phi), cos_theta)


def _stack3(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """``np.stack([x, y, z], axis=-1)`` written column by column (the same values; ~3x faster than
    ``np.stack``'s interleaving copy for long 1-D columns)."""
    x, y, z = np.broadcast_arrays(x, y, z)
    out = np.empty(x.shape + (3,), dtype=np.result_type(x, y, z))
    out[..., 0], out[..., 1], out[..., 2] = x, y, z
    return out


def reflect(wi: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Mirror reflection of ``wi`` about the microfacet normal: ``wo = 2 (wi.h) h - wi`` (docs/math.md 2)."""
    return 2.0 * np.sum(wi * h, axis=-1, keepdims=True) * h - wi


def half_vector(wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
    """``h = normalize(wi + wo)`` (docs/math.md 2); zero where wi = -wo."""
    h = wi + wo
    n = np.linalg.norm(h, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0.0, h / n, 0.0)


def refract(wi: np.ndarray, m: np.ndarray, eta: np.ndarray, cos_t: np.ndarray) -> np.ndarray:
    """Refraction of ``wi`` through the microfacet ``m`` (``wi . m > 0``) into the other medium (docs/math.md 11).

    ``eta = eta_t / eta_i`` is the relative index (the far side over ``wi``'s side) and
    ``cos_t = sqrt(1 - (1 - (wi.m)^2) / eta^2) >= 0`` the cosine of the refracted angle; the result
    ``wt = -wi / eta + ((wi.m) / eta - cos_t) m`` is a unit vector on the far side of ``m``.
    """
    c = np.sum(wi * m, axis=-1, keepdims=True)
    eta = np.asarray(eta)[..., None]
    return -wi / eta + (c / eta - np.asarray(cos_t)[..., None]) * m
