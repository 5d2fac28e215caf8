"""Goodness-of-fit statistics: pooling, Pearson and G tests, Sidak correction, power.

Definitions follow docs/math.md section 5; the chi-square and normal tails are ``scipy.special``'s ufuncs,
the ones ``scipy.stats``'s distributions call (the same values, without importing ``scipy.stats``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .scipy_modules import load_scipy

MIN_EXPECTED = 5.0


@dataclass
class PooledCounts:
    """Observed and expected counts after pooling small cells.

    Attributes
    ----------
    observed, expected : ndarray
        One entry per pooled group.
    zero_expected_hits : int
        Samples that landed in cells whose expected count is exactly 0.
    zero_expected_cells : int
        Number of cells with zero expected count that received samples.
    """

    observed: np.ndarray
    expected: np.ndarray
    zero_expected_hits: int
    zero_expected_cells: int


def pool_cells(observed: np.ndarray, expected: np.ndarray, min_expected: float = MIN_EXPECTED) -> PooledCounts:
    """Pool cells with expected count below ``min_expected`` (docs/math.md 5).

    Cells with expected >= ``min_expected`` stay as they are. The others are sorted by expected
    count and accumulated into groups whose expected sum reaches ``min_expected``; a leftover
    group that does not reach it is kept as a group of its own. Cells with expected exactly 0 are
    excluded from the test; samples in them are reported as hard failures.
    """
    observed = np.asarray(observed, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    zero = expected <= 0.0
    hits = observed[zero]
    zero_hits = int(hits.sum())
    zero_cells = int(np.count_nonzero(hits))
    big = (~zero) & (expected >= min_expected)
    small = (~zero) & (expected < min_expected)
    obs = list(observed[big])
    exp = list(expected[big])
    if np.any(small):
        order = np.argsort(expected[small], kind="stable")
        ge_list: list[float] = []
        go_list: list[float] = []
        acc_e = acc_o = 0.0
        for e_i, o_i in zip(expected[small][order], observed[small][order], strict=True):
            acc_e += e_i
            acc_o += o_i
            if acc_e >= min_expected:
                ge_list.append(acc_e)
                go_list.append(acc_o)
                acc_e = acc_o = 0.0
        if acc_e > 0.0:
            ge_list.append(acc_e)  # the leftover group
            go_list.append(acc_o)
        ge, go = np.asarray(ge_list), np.asarray(go_list)
        exp.extend(ge.tolist())
        obs.extend(go.tolist())
    return PooledCounts(np.asarray(obs), np.asarray(exp), zero_hits, zero_cells)


def pearson(observed: np.ndarray, expected: np.ndarray) -> float:
    """Pearson's statistic ``sum (O - E)^2 / E``."""
    return float(np.sum((observed - expected) ** 2 / expected))


def g_statistic(observed: np.ndarray, expected: np.ndarray) -> float:
    """Likelihood-ratio (G) statistic ``2 sum O log(O / E)``."""
    o = observed[observed > 0]
    e = expected[observed > 0]
    return float(2.0 * np.sum(o * np.log(o / e)) - 2.0 * np.sum(observed - expected))


def sidak(alpha: float, n_tests: int) -> float:
    """Sidak-corrected per-test significance ``1 - (1 - alpha)^(1/k)`` (docs/math.md 5)."""
    if n_tests <= 1:
        return float(alpha)
    return float(-np.expm1(np.log1p(-alpha) / n_tests))


def chi2_sf(statistic: float, dof: int) -> float:
    """Upper-tail p-value of the chi-square distribution, ``Q(dof / 2, statistic / 2)``.

    ``scipy.special.chdtrc``, the ufunc behind ``scipy.stats.chi2.sf`` (same values); a statistic
    below the support (``< 0``) has p-value 1, as in ``scipy.stats``. ``scipy.special`` rather than
    ``scipy.stats``: a chi2 run does not pay for importing ``scipy.stats`` (start-up,
    docs/architecture.md).
    """
    special = load_scipy("special")  # imported where used: plans import this module

    if statistic < 0.0:
        return 1.0
    return float(special.chdtrc(dof, statistic))


def normal_sf(z: float) -> float:
    """Upper tail of the standard normal distribution, ``1 - Phi(z)``.

    ``scipy.special.ndtr(-z)``, what ``scipy.stats.norm.sf`` computes (same values): the checks that need
    only the normal distribution do not pay for importing ``scipy.stats`` (start-up, docs/architecture.md).
    """
    special = load_scipy("special")

    return float(special.ndtr(-z))


def normal_ppf(q: float) -> float:
    """Quantile of the standard normal distribution, ``Phi^-1(q)``: ``scipy.special.ndtri`` (``norm.ppf``)."""
    special = load_scipy("special")

    return float(special.ndtri(q))


def normal_isf(q: float) -> float:
    """Upper-tail quantile of the standard normal distribution, ``-Phi^-1(q)`` (``scipy.stats.norm.isf``)."""
    return -normal_ppf(q)


def min_detectable_effect(n_samples: int, dof: int, alpha: float, power: float = 0.8) -> float:
    """Smallest Cohen's ``w`` detected with probability ``power`` at ``n_samples`` and ``alpha``.

    Solves ``ncx2.sf(chi2.isf(alpha, dof), dof, N w^2) = power`` (docs/math.md 5) for the
    noncentrality ``N w^2`` with ``scipy.special.chndtrinc`` (the inverse of the noncentral
    chi-square CDF in its noncentrality; ``chi2.isf`` is ``scipy.special.chdtri``); the answer
    scales as ``1 / sqrt(N)``.
    """
    special = load_scipy("special")

    if n_samples <= 0 or dof <= 0:
        return float("inf")
    crit = special.chdtri(dof, alpha)
    lam = special.chndtrinc(crit, dof, 1.0 - power)
    return float(np.sqrt(lam / n_samples))


def effect_size(observed: np.ndarray, expected: np.ndarray) -> float:
    """Observed Cohen's ``w = sqrt(sum (p1 - p0)^2 / p0)`` of a histogram against its expectation."""
    n = observed.sum()
    if n <= 0:
        return 0.0
    p1 = observed / n
    p0 = expected / expected.sum()
    return float(np.sqrt(np.sum((p1 - p0) ** 2 / p0)))
