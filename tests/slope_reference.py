"""Accurate references for the visible Beckmann x-slope (Jakob 2014's CDF; docs/math.md 2 and 8).

Shared by tests/reference_impl/test_beckmann_vndf_kernel.py (the kernel's Newton and table paths) and
tests/reference_impl/test_slope_table.py (the host's table in numpy): the generator's u lattice with
both tails, a bisection on the tail-accurate two-sided residual, and the conditioning bound
``eps (1 + |x| + S(x) / N'(x))`` of a solve that rounds the residual at ``x``.
"""

from __future__ import annotations

import numpy as np
from scipy import special

SQRT_PI = np.sqrt(np.pi)
EPS = {"float64": 2.0**-52, "float32": 2.0**-23}


def u_grid(precision: str) -> np.ndarray:
    """Fixed u: both tails down to the generator's resolution, and the bulk."""
    bits = 53 if precision == "float64" else 24
    k = np.arange(1, bits + 1)
    u = np.concatenate([2.0**-k, np.linspace(1e-6, 1 - 1e-6, 4001), 1.0 - 2.0**-k])
    u = np.round(u * 2.0**bits) / 2.0**bits  # on the generator's lattice k 2^-bits (2u - 1 is exact)
    return np.unique(u[(u > 0.0) & (u < 1.0)])


def terms(cos_i: float, sin_i: float):
    """(c, t, s, erfc(c), s exp(-c^2), norm) of the slope CDF, t = s = 0 at exact grazing (as the oracle)."""
    tan_i = sin_i / cos_i if cos_i > 0.0 else np.inf
    c = cos_i / sin_i if sin_i > 0.0 else np.inf
    t = tan_i if np.isfinite(tan_i) else 0.0
    s = t / SQRT_PI
    ec = s * np.exp(-c * c) if np.isfinite(c) else 0.0
    return c, t, s, special.erfc(c), ec, 1.0 + special.erf(c) + ec


def residual(x, lower, s, erfc_c, ec):
    """The kernel's two-sided residual terms: (N or Q, sum of magnitudes of its terms)."""
    e = np.exp(-x * x)
    ef = special.erfc(np.where(lower, -x, x))
    m = np.where(lower, ef + s * e, (ef - erfc_c) + (ec - s * e))
    size = np.where(lower, ef + s * e, ef + erfc_c + ec + s * e)
    return m, size


def bisect_slope(cos_i: float, sin_i: float, u: np.ndarray) -> np.ndarray:
    """Accurate reference: bisection in x of N(x) = u norm (u <= 1/2) or Q(x) = (1 - u) norm."""
    c, t, s, erfc_c, ec, norm = terms(cos_i, sin_i)
    lower = u <= 0.5
    target = np.where(lower, u, 1.0 - u) * norm
    lo, hi = np.full_like(u, -40.0), np.full_like(u, min(c, 40.0))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        m, _ = residual(mid, lower, s, erfc_c, ec)
        right = np.where(lower, m > target, m < target)
        hi, lo = np.where(right, mid, hi), np.where(right, lo, mid)
    return 0.5 * (lo + hi)


def kernel_bound(cos_i: float, sin_i: float, u: np.ndarray, x: np.ndarray, eps: float) -> np.ndarray:
    """eps (1 + |x| + S(x) / N'(x)): the slope error that rounding the residual at x causes."""
    c, t, s, erfc_c, ec, _ = terms(cos_i, sin_i)
    _, size = residual(x, u <= 0.5, s, erfc_c, ec)
    with np.errstate(divide="ignore", over="ignore"):
        dn = 2.0 / SQRT_PI * np.exp(-x * x) * (1.0 - t * x)
        return eps * (1.0 + np.abs(x) + size / dn)
