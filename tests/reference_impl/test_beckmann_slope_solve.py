"""The oracle's Beckmann visible-normal slope solve (safeguarded Halley in ``b = erf(x)``).

:func:`bsdfcheck.reference_impl.distributions._beckmann_visible_slope_x` once bracketed the root of
``CDF(b) - u`` with ``scipy.optimize.elementwise.find_root`` (Chandrupatla) to ``xatol = 1e-15``,
``xrtol = 4e-16``; it now takes Halley steps safeguarded by bisection to the same tolerances
(docs/math.md 2). Both locate a root of the same rounded residual, so they agree to the sum of their
tolerances in ``b`` plus what rounding the residual (at the scale of 1) moves the root by,
``eps norm / |CDF'(b) norm| = eps norm / |1 - t x|`` (large as u -> 1, where the CDF flattens).
:func:`_bracketed` is the former solve, kept here as the reference; :func:`_bisect_x` is an accurate
bisection in ``x`` on the tail-accurate residual ``erfc(-x) + s exp(-x^2)`` (as the kernel test's).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special
from scipy.optimize import elementwise

from bsdfcheck.reference_impl import distributions
from bsdfcheck.reference_impl.distributions import SLOPE_XATOL, SLOPE_XRTOL, _beckmann_visible_slope_x

SQRT_PI = np.sqrt(np.pi)
EPS = 2.0**-52
#: ulps of the residual's rounding (at the scale of 1) that the two solves' roots may differ by
RESIDUAL_ULPS = 16.0
#: theta_i of the stretched incident direction (rad): normal, moderate, grazing and exact grazing
THETAS = [0.0, 0.05, 0.2, 0.3, 0.5, np.pi / 4, 1.0, 1.3, 1.5, 1.57, np.pi / 2 - 1e-6, np.pi / 2]


def _u_grid() -> np.ndarray:
    """Both tails down to 2^-53, the bulk, and random u (the generator's lattice k 2^-53)."""
    k = np.arange(1, 54)
    rng = np.random.default_rng(3)
    u = np.concatenate([2.0**-k, np.linspace(1e-6, 1 - 1e-6, 4001), 1.0 - 2.0**-k, rng.random(20000)])
    u = np.round(u * 2.0**53) / 2.0**53
    return np.unique(u[(u > 0.0) & (u < 1.0)])


def _cos_sin(theta: float) -> tuple[float, float]:
    return (0.0, 1.0) if theta == np.pi / 2 else (float(np.cos(theta)), float(np.sin(theta)))


def _terms(cos_i: float, sin_i: float) -> tuple[float, float, float]:
    """(t, s = t / sqrt(pi), norm) as the oracle computes them (t = 0 at exact grazing)."""
    t = sin_i / cos_i if cos_i > 0.0 else 0.0
    c = cos_i / sin_i if sin_i > 0.0 else np.inf
    s = t / SQRT_PI
    return t, s, 1.0 + special.erf(c) + s * np.exp(-c * c)


def _bracketed(cos_i: np.ndarray, sin_i: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The former oracle: find_root (Chandrupatla) in b with the tolerances the new solve keeps."""
    with np.errstate(divide="ignore", invalid="ignore"):
        tan_i = np.where(cos_i > 0.0, sin_i / cos_i, np.inf)
        cot_i = np.where(sin_i > 0.0, cos_i / sin_i, np.inf)
    ts = np.where(np.isfinite(tan_i), tan_i / SQRT_PI, 0.0)
    upper = special.erf(cot_i)
    norm = 1.0 + upper + ts * np.exp(-(cot_i**2))

    def cdf_minus_u(b, uu, tt, nn):
        x = special.erfinv(b)
        return (1.0 + b + tt * np.exp(-x * x)) / nn - uu

    with np.errstate(invalid="ignore", divide="ignore"):
        res = elementwise.find_root(cdf_minus_u, (np.full_like(u, -1.0), upper), args=(u, ts, norm),
                                    tolerances=dict(xatol=SLOPE_XATOL, xrtol=SLOPE_XRTOL, fatol=0.0, frtol=0.0),
                                    maxiter=200)
    return special.erfinv(np.clip(res.x, -1.0, upper))


def _bisect_x(cos_i: float, sin_i: float, u: np.ndarray) -> np.ndarray:
    """Accurate reference: 200 halvings in x of erfc(-x) + s exp(-x^2) = u norm (u <= 1/2) or of the
    upper tail (erfc(x) - erfc(c)) + (s exp(-c^2) - s exp(-x^2)) = (1 - u) norm (u > 1/2)."""
    t, s, norm = _terms(cos_i, sin_i)
    c = cos_i / sin_i if sin_i > 0.0 else np.inf
    erfc_c, ec = special.erfc(c), (s * np.exp(-c * c) if np.isfinite(c) else 0.0)
    lower = u <= 0.5
    target = np.where(lower, u, 1.0 - u) * norm
    lo, hi = np.full_like(u, -40.0), np.full_like(u, min(c, 40.0))
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        e = np.exp(-mid * mid)
        m = np.where(lower, special.erfc(-mid) + s * e, (special.erfc(mid) - erfc_c) + (ec - s * e))
        right = np.where(lower, m > target, m < target)
        hi, lo = np.where(right, mid, hi), np.where(right, lo, mid)
    return 0.5 * (lo + hi)


@pytest.mark.parametrize("theta", THETAS)
def test_agrees_with_the_bracketed_solve(theta: float) -> None:
    """New and former solves: the same root in b to both tolerances plus the residual's conditioning."""
    u = _u_grid()
    cos_i, sin_i = _cos_sin(theta)
    ci, si = np.full_like(u, cos_i), np.full_like(u, sin_i)
    new, old = _beckmann_visible_slope_x(ci, si, u), _bracketed(ci, si, u)
    t, _, norm = _terms(cos_i, sin_i)
    b_new, b_old = special.erf(new), special.erf(old)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        slope_x = np.where(np.isfinite(new), new, old)
        bound = (2.0 * (SLOPE_XATOL + SLOPE_XRTOL * np.abs(b_old)) + 4.0 * EPS
                 + RESIDUAL_ULPS * EPS * norm / np.abs(1.0 - t * slope_x))
    both = np.isfinite(b_new) & np.isfinite(b_old)
    ratio = np.abs(b_new - b_old)[both] / bound[both]
    assert np.all(ratio <= 1.0), f"theta {theta}: worst u {u[both][np.argmax(ratio)]!r}, ratio {ratio.max():.3g}"
    # -inf only where b rounds to -1 (u ~ 2^-53); where the former solve was finite, so is the new one (the
    # former gave -inf or NaN at some u within ~1e-15 of 0 or 1)
    assert np.all(np.isfinite(new) | (u < 1e-14)), f"theta {theta}: {u[~np.isfinite(new)]}"
    assert np.all(np.isfinite(new)[np.isfinite(old)])
    assert np.all(np.isfinite(old) | (u < 1e-14) | (u > 1.0 - 1e-14))
    # mostly not bitwise (a different iteration), but identical at normal incidence, where the start
    # b0 = 2u - 1 is exact, except in the tails where the former solve stopped within xatol of b = -+1
    if theta == 0.0:
        bulk = (u > 1e-12) & (u < 1.0 - 1e-12)
        assert np.array_equal(new[bulk], old[bulk])


@pytest.mark.parametrize("theta", THETAS)
def test_matches_the_accurate_bisection(theta: float) -> None:
    """Slope within the oracle's resolution in b (its tolerance, d erfinv/db) plus the residual's conditioning."""
    u = _u_grid()
    cos_i, sin_i = _cos_sin(theta)
    new = _beckmann_visible_slope_x(np.full_like(u, cos_i), np.full_like(u, sin_i), u)
    ref = _bisect_x(cos_i, sin_i, u)
    t, _, norm = _terms(cos_i, sin_i)
    fin = np.isfinite(new)
    with np.errstate(over="ignore", divide="ignore"):
        dn = 2.0 / SQRT_PI * np.exp(-ref * ref) * (1.0 - t * ref)  # d CDF norm / dx
        bound = ((SLOPE_XATOL + 4.0 * EPS) * SQRT_PI / 2.0 * np.exp(ref * ref) + RESIDUAL_ULPS * EPS * norm / dn
                 + 4.0 * EPS * (1.0 + np.abs(ref)))
    err = np.abs(new - ref)[fin]
    assert np.all(err <= bound[fin]), f"theta {theta}: ratio {np.max(err / bound[fin]):.3g}"
    assert np.mean(fin) > 0.99


def test_limits() -> None:
    """u = 0 is -inf (a failed sample), and the result of an element does not depend on the others."""
    cos_i, sin_i = np.cos(0.8), np.sin(0.8)
    u = _u_grid()
    full = _beckmann_visible_slope_x(np.full_like(u, cos_i), np.full_like(u, sin_i), u)
    assert _beckmann_visible_slope_x(np.array([cos_i]), np.array([sin_i]), np.array([0.0]))[0] == -np.inf
    perm = np.random.default_rng(0).permutation(len(u))
    for part in np.array_split(perm, 7):
        alone = _beckmann_visible_slope_x(np.full(len(part), cos_i), np.full(len(part), sin_i), u[part])
        assert np.array_equal(alone, full[part])



@pytest.mark.parametrize("cos_i", [2.2250738585072014e-308, 1.1125369292536007e-308, 5e-309, 1e-323, 0.0])
def test_tiny_cos_theta(cos_i: float) -> None:
    """cos theta_i below ~3e-308 (sin theta_i = 1): t x overflowed in CDF' (the solve stopped at its start, 0.14
    off the root), or tan theta_i overflows (t = 0 from 1e-323 down): the accurate bisection, to the bound of
    test_matches_the_accurate_bisection (its norm / (d CDF norm / dx) divided through by t, which overflows)."""
    from tests.slope_reference import bisect_slope, terms

    u = _u_grid()
    with np.errstate(over="ignore"):  # tan_i = sin_i / cos_i overflows: t = 0
        new = _beckmann_visible_slope_x(np.full_like(u, cos_i), np.full_like(u, 1.0), u)
    ref = bisect_slope(cos_i, 1.0, u)
    _, t, _, _, _, norm = terms(cos_i, 1.0)
    w = 1.0 / (1.0 + t)
    fin = np.isfinite(new)
    with np.errstate(over="ignore", divide="ignore"):
        dn = 2.0 / SQRT_PI * np.exp(-ref * ref) * (w - t * w * ref)  # d CDF norm / dx, times w
        bound = ((SLOPE_XATOL + 4.0 * EPS) * SQRT_PI / 2.0 * np.exp(ref * ref) + RESIDUAL_ULPS * EPS * norm * w / dn
                 + 4.0 * EPS * (1.0 + np.abs(ref)))
    ratio = np.abs(new - ref)[fin] / bound[fin]
    assert np.all(ratio <= 1.0), f"ratio {ratio.max():.3g}, worst u {u[fin][np.argmax(ratio)]}"
    assert np.mean(fin) > 0.99

CASES = [
    ({"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.4, "sampling": "vndf", "backend": "numpy"}, (45.0, 30.0)),
    ({"model": "beckmann", "alpha_u": 0.2, "alpha_v": 0.4, "sampling": "vndf", "backend": "numpy"}, (80.0, 120.0)),
]


@pytest.mark.parametrize("material,wi", CASES, ids=lambda v: str(v))
def test_check_results_unchanged(material: dict, wi: tuple, monkeypatch: pytest.MonkeyPatch) -> None:
    """chi2 (numpy sampling) and weight give the same verdicts, statistics and p-values with either solve."""
    from bsdfcheck.adapters.loader import load_adapter
    from bsdfcheck.checks import REGISTRY, CheckContext
    from bsdfcheck.results import IncidentDirection

    def run(name: str):
        adapter = load_adapter("reference", material)
        ctx = CheckContext(adapter, "reference", material, "", IncidentDirection(*wi), 200_000, 5, 0.01, {})
        return REGISTRY[name].fn(ctx)

    new = {name: run(name) for name in ("chi2", "weight")}
    calls = []

    def former(cos_i, sin_i, u):
        calls.append(len(u))
        return _bracketed(cos_i, sin_i, u)

    monkeypatch.setattr(distributions, "_beckmann_visible_slope_x", former)
    old = {name: run(name) for name in ("chi2", "weight")}
    assert sum(calls) >= 400_000  # both checks sampled through the former solve
    for name in new:
        assert new[name].passed == old[name].passed, name
        assert new[name].passed, new[name].reason
    # chi2: the same histogram (samples move by ~1e-15, no sample crosses a cell edge): bitwise
    assert new["chi2"].statistic == old["chi2"].statistic
    assert new["chi2"].p_value == old["chi2"].p_value
    # weight: its statistic is a maximum relative error of pdf and weight (float64 rounding)
    assert new["weight"].statistic == pytest.approx(old["weight"].statistic, rel=1e-6, abs=1e-12)
