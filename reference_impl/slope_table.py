"""Piecewise-polynomial table of the visible Beckmann slopes for one incident direction (host side).

The OpenCL kernel's Beckmann VNDF sampler (``kernels/sampler_lanes.cl``, ``beckmann_slope_x_tab``)
inverts Jakob 2014's x-slope CDF. ``wi`` is fixed for a whole histogram call, so the inverse is
tabulated here once per call, in numpy float64, and the kernel only evaluates a polynomial
(docs/math.md section 8):

- ``v = u`` for ``u <= 1/2`` (lower side: ``N(x) = v norm``), ``v = 1 - u`` (exact) for ``u > 1/2``
  (upper side: ``Q(x) = v norm``), with Jakob's unnormalized CDF ``N(x) = erfc(-x) + s exp(-x^2)``,
  its upper tail ``Q = norm - N`` and ``norm = 1 + erf(c) + s exp(-c^2)`` (``c = cot theta_i``,
  ``s = tan theta_i / sqrt(pi)``; docs/math.md section 2).
- ``v`` in ``[2^-E, 1/2]`` is cut into geometric intervals: each octave ``[2^e, 2^(e+1))``,
  ``e = -E .. -2``, into ``2^M`` equal parts, so the interval index and the local coordinate
  ``t`` in ``[0, 1)`` are bit fields of ``v`` (exponent, the top ``M`` mantissa bits, the rest),
  exact and without a logarithm; ``v = 1/2`` is ``t = 1`` of the last interval. ``E`` is the
  generator's resolution (53 bits in float64, 24 in float32: ``v >= 2^-E`` for every ``u > 0`` it
  draws).
- On each interval ``x`` is the polynomial of degree ``K - 1`` in ``t - 1/2`` that interpolates
  ``x`` at the ``K`` Chebyshev points (Trefethen, "Approximation Theory and Approximation Practice",
  2013, ch. 3-8: the interpolant of an analytic function converges geometrically; the only
  singularity of ``x(v)`` is at ``v = 0``, 16 (M = 3) half-widths from any interval, so a few terms
  suffice). Coefficients are computed from ``x - mean(x)`` (the monomial conversion then rounds
  at the scale of the variation, not of ``x``).
- The node values come from Newton's method on ``log N`` resp. ``log Q`` (both log-concave, docs/math.md
  section 2), iterated until it stops moving, with the upper tail near ``c`` taken from its integral
  ``Q = 2/sqrt(pi) int_x^c (1 - t z) exp(-z^2) dz`` by Gauss-Legendre quadrature where the difference
  ``(erfc(x) - erfc(c)) + s (exp(-c^2) - exp(-x^2))`` cancels: the table is accurate to the
  conditioning of the inversion itself (tests/reference_impl/test_slope_table.py).
- The y-slope ``erfinv(2 u - 1)`` (a standard normal over ``sqrt(2)``, independent of ``wi``) has rows of
  the same layout, so the kernel's VNDF sampler evaluates two polynomials and nothing else.
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..scipy_modules import load_scipy

SQRT_PI = math.sqrt(math.pi)
#: Per precision: (E, M, K) = (resolution of v in bits, log2 of intervals per octave, coefficients per interval).
#: Measured (test_slope_table.py, bound of the kernel test): float64 (53, 3, 10) <= 2 ulps of the
#: conditioning bound, float32 (24, 3, 4) <= 0.8.
LAYOUT = {"float64": (53, 3, 10), "float32": (24, 3, 4)}
#: Newton iterations of the node solve at most (it converges in <= 7 from Jakob's start).
_MAX_NEWTON = 20
#: Gauss-Legendre nodes of the quadrature form of Q.
_GL_ORDER = 20


def n_intervals(precision: str) -> int:
    """Intervals per side: ``(E - 1) 2^M`` (octaves ``e = -E .. -2``)."""
    e, m, _ = LAYOUT[precision]
    return (e - 1) << m


def cdf_terms(cos_i: float, sin_i: float) -> tuple[float, float, float, float, float, float]:
    """``(c, t, s, erfc(c), s exp(-c^2), norm)`` of the x-slope CDF (Jakob 2014; docs/math.md 2).

    As the oracle (``distributions._beckmann_visible_slope_x``): ``t = s = 0`` at exact grazing
    (``cos_i = 0``), ``c = inf`` at normal incidence.
    """
    special = load_scipy("special")

    tan_i = sin_i / cos_i if cos_i > 0.0 else math.inf
    c = cos_i / sin_i if sin_i > 0.0 else math.inf
    t = tan_i if math.isfinite(tan_i) else 0.0
    s = t / SQRT_PI
    ec = s * math.exp(-c * c) if math.isfinite(c) else 0.0
    return c, t, s, float(special.erfc(c)), ec, 1.0 + float(special.erf(c)) + ec


def residual(x: np.ndarray, lower: np.ndarray, cos_i: float, sin_i: float) -> tuple[np.ndarray, np.ndarray]:
    """``(N(x) or Q(x), N'(x))``: the lower CDF or the upper tail at ``x``, tail-accurate, and the density.

    ``Q`` is the difference form of the kernel's Newton solve except within ``c - x <= 1.5`` with
    ``(c - x)(c + x) <= 2``, where the difference cancels (as ``x -> c``): there
    ``Q = 2/sqrt(pi) y int_0^1 ((1 - t c) + t y tau) exp(-(c - y tau)^2) d tau``, ``y = c - x``
    (the density ``2/sqrt(pi) (1 - t z) exp(-z^2)`` integrated over ``[x, c]``; docs/math.md 8), whose
    integrand varies by at most ``e^2`` there, by Gauss-Legendre quadrature.
    """
    special = load_scipy("special")

    c, t, s, erfc_c, ec, _ = cdf_terms(cos_i, sin_i)
    x = np.asarray(x, dtype=np.float64)
    e = np.exp(-x * x)
    ef = special.erfc(np.where(lower, -x, x))
    m = np.where(lower, ef + s * e, (ef - erfc_c) + (ec - s * e))
    if math.isfinite(c):
        y = c - x
        quad = ~lower & (y <= 1.5) & (y * (c + x) <= 2.0)
        if np.any(quad):
            gx, gw = np.polynomial.legendre.leggauss(_GL_ORDER)
            yq = y[quad][:, None]
            w = yq * (0.5 * (gx + 1.0))
            f = ((1.0 - t * c) + t * w) * np.exp(-(c - w) ** 2)
            m = m.copy()
            m[quad] = 2.0 / SQRT_PI * yq[:, 0] * (f @ (0.5 * gw))
    return m, 2.0 / SQRT_PI * e * (1.0 - t * x)


def solve(cos_i: float, sin_i: float, v: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """The x-slope with ``N(x) = v norm`` (``lower``) or ``Q(x) = v norm`` (else), ``v`` in ``(0, 1/2]``.

    Newton on ``log N`` / ``log Q`` (a step at or past ``c`` goes half way to ``c``), from Jakob's
    start ``erfinv(erf(c) - (1 + erf(c)) erf(sqrt(-log u)))`` kept within ``[-6.2, 6]`` and, on the
    upper side, raised to ``c - sqrt(v norm / (s exp(-c^2)))`` (docs/math.md 2), until no node moves
    by more than ``4e-16 (1 + |x|)`` (at most ``_MAX_NEWTON`` steps).
    """
    special = load_scipy("special")

    c, t, s, _, ec, norm = cdf_terms(cos_i, sin_i)
    v = np.asarray(v, dtype=np.float64)
    lower = np.asarray(lower, dtype=bool)
    tgt = v * norm
    erf_c = float(special.erf(c))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        log_u = np.where(lower, np.log(v), np.log1p(-v))
        b0 = erf_c - (1.0 + erf_c) * special.erf(np.sqrt(-log_u))
        x = special.erfinv(b0)
        x = np.minimum(np.where((b0 > -1.0) & (x > -6.2), x, -6.2), 6.0)
        xl = c - np.sqrt(tgt / ec) if ec > 0.0 else np.full_like(v, -np.inf)
        x = np.where(~lower & np.isfinite(xl) & ((xl > x) | (x >= c)), xl, x)
        for _ in range(_MAX_NEWTON):
            m, d = residual(x, lower, cos_i, sin_i)
            g = np.log(m / tgt)
            xn = x - np.where(lower, g, -g) * m / d
            xn = np.where(xn < c, xn, 0.5 * (x + c))
            xn = np.where(np.isfinite(xn), xn, x)
            moved = np.max(np.abs(xn - x) / (1.0 + np.abs(x)), initial=0.0)
            x = xn
            if moved <= 4e-16:
                break
    return x


def chebyshev_t(k: int) -> np.ndarray:
    """The ``k`` Chebyshev points (first kind) on ``[0, 1]``."""
    return 0.5 * (1.0 - np.cos(np.pi * (np.arange(k) + 0.5) / k))


def interval_starts(precision: str) -> tuple[np.ndarray, np.ndarray]:
    """``(start, width)`` of the intervals of one side: ``2^e (1 + i / 2^M)`` and ``2^(e - M)``."""
    e_bits, m, _ = LAYOUT[precision]
    j = np.arange(n_intervals(precision))
    e = -e_bits + (j >> m)
    return np.ldexp(1.0 + (j & ((1 << m) - 1)) / (1 << m), e), np.ldexp(1.0, e - m)


@functools.lru_cache(maxsize=32)
def slope_table(cos_i: float, sin_i: float, precision: str) -> np.ndarray:
    """The kernel's table for a stretched incident direction ``(cos theta_i, sin theta_i)``.

    Returns
    -------
    (3 J, K) float64 array, read-only
        Row ``j`` (lower side, ``u <= 1/2``) and row ``J + j`` (upper side): the coefficients
        ``a_0 .. a_(K-1)`` of ``x = sum a_k (t - 1/2)^k`` on interval ``j`` (``J = n_intervals``);
        row ``2 J + j``: those of the y-slope ``erfinv(2 v - 1)`` (:func:`_erfinv_rows`, the same for
        every direction). Cached per direction and precision (a histogram of one ``wi`` builds it once).
    """
    _, _, k = LAYOUT[precision]
    start, width = interval_starts(precision)
    v = (start[:, None] + chebyshev_t(k)[None, :] * width[:, None]).ravel()
    rows = [_fit(solve(float(cos_i), float(sin_i), v, np.full(v.size, lower)).reshape(-1, k), k)
            for lower in (True, False)]
    table = np.concatenate(rows + [_erfinv_rows(precision)])
    table.setflags(write=False)
    return table


def _fit(v_nodes_x: np.ndarray, k: int) -> np.ndarray:
    """Monomial coefficients in ``t - 1/2`` of the interpolants through ``x`` at the Chebyshev points
    (rows: intervals), computed from ``x - mean(x)`` so that the conversion rounds at the variation's scale."""
    t = chebyshev_t(k)
    inv = np.linalg.inv(np.vander(t - 0.5, k, increasing=True))
    mean = v_nodes_x.mean(axis=1, keepdims=True)
    coef = (v_nodes_x - mean) @ inv.T
    coef[:, 0] += mean[:, 0]
    return coef


@functools.lru_cache(maxsize=2)
def _erfinv_rows(precision: str) -> np.ndarray:
    """Rows ``2J .. 3J - 1`` of the table: the y-slope ``erfinv(2 v - 1) = Phi^-1(v) / sqrt(2)`` on the
    intervals of ``v`` in ``[2^-E, 1/2]`` (the same for every ``wi``; ``u > 1/2`` is its odd mirror).
    Node values: scipy's ``ndtri`` and one Newton step on ``erfc(-y) = 2 v`` (tail-accurate)."""
    special = load_scipy("special")

    _, _, k = LAYOUT[precision]
    start, width = interval_starts(precision)
    v = start[:, None] + chebyshev_t(k)[None, :] * width[:, None]
    y = special.ndtri(v) / math.sqrt(2.0)
    y = y - (special.erfc(-y) - 2.0 * v) / (2.0 / SQRT_PI * np.exp(-y * y))
    return _fit(y, k)


def evaluate(table: np.ndarray, u: np.ndarray, precision: str, slope: str = "x") -> np.ndarray:
    """The kernel's evaluation of ``table`` at ``u`` in numpy (same index, ``t`` and Horner order).

    ``u`` on ``(0, 1)``; ``slope``: ``"x"`` (``beckmann_slope_x_tab``) or ``"y"`` (``slope_y_tab``). The
    result is in ``precision`` (returned as float64). ``u = 0`` gives ``-inf`` as the kernel; ``v < 2^-E``
    (off the generator's lattice) takes the first interval's start.
    """
    e_bits, m, k = LAYOUT[precision]
    real = np.float64 if precision == "float64" else np.float32
    u = np.asarray(u, dtype=real)
    lower = u <= 0.5
    v = np.where(lower, u, real(1.0) - u)
    frac, ex = np.frexp(v.astype(np.float64))  # v = frac 2^ex, frac in [1/2, 1): v's octave is ex - 1
    q = (2.0 * frac - 1.0) * (1 << m)
    i = np.floor(q)
    j = (ex - 1 + e_bits) * (1 << m) + i.astype(np.int64)
    t = q - i
    n = n_intervals(precision)
    t = np.where(j >= n, 1.0, np.where(j < 0, 0.0, t))
    j = np.clip(j, 0, n - 1) + (np.where(lower, 0, n) if slope == "x" else 2 * n)
    s = (t - 0.5).astype(real)
    a = table.astype(real)[j]
    x = a[:, k - 1]
    for c in range(k - 2, -1, -1):
        x = x * s + a[:, c]
    x = x.astype(np.float64)
    if slope == "y":
        x = np.where(lower, x, -x)
    return np.where(u > 0.0, x, -np.inf)
