"""pdf integral: the integral of ``pdf(wi, .)`` is <= 1 and equals the valid-sample fraction.

The integral comes from :func:`bsdfcheck.integration.integrate_cells` (with its error bound) over the
chi2 domain (lobe-adapted for narrow lobes); the number of valid samples out of ``N`` is binomial
with that probability (docs/math.md 4). The two-sided binomial test (``scipy.stats.binomtest``)
is made conservative for integration error by testing against the point of
``[I - err, I + err]`` nearest to the observed fraction.
"""

from __future__ import annotations

import time

import numpy as np
from scipy import stats

from ..domain import sphere_domain
from ..integration import integrate_cells
from ..results import CheckResult, PdfIntegralDetails, Status
from .base import CheckContext
from .common import bound_pdf, check_domain, failed_mask, iter_samples

DEFAULT_TAU = 0.01
POWER = 0.8


def count_valid(ctx: CheckContext) -> tuple[int, dict[str, int], bool]:
    """Valid samples out of ``ctx.samples``; uses the adapter's ``histogram`` fast path when offered."""
    n = ctx.samples
    if ctx.adapter.has("histogram") and not ctx.options.get("no_fast_path", False):
        counts = ctx.adapter.histogram(ctx.wi_vector, n, ctx.seed, sphere_domain(2, 2))
        return int(n - counts[-1]), {}, True
    valid = 0
    issues = {"non_finite_pdf": 0, "negative_pdf": 0}
    for _wi, _u, wo, pdf, weight in iter_samples(ctx, n, chunk=1 << 20):
        issues["non_finite_pdf"] += int(np.count_nonzero(~np.isfinite(pdf)))
        issues["negative_pdf"] += int(np.count_nonzero(pdf < 0.0))
        valid += int(np.count_nonzero(~failed_mask(wo, pdf, weight)))
    return valid, {k: v for k, v in issues.items() if v}, False


def smallest_mass_error(n: int, p: float, integration_error: float, alpha: float, power: float = POWER) -> float:
    """Smallest |integral - valid fraction| the test detects with probability ``power``.

    Normal approximation of the binomial: ``delta = err + (z_{1-alpha/2} + z_power) sqrt(p (1-p) / N)``.
    """
    p = min(max(p, 1.0 / n), 1.0 - 1.0 / n) if n > 1 else 0.5
    z = stats.norm.isf(alpha / 2.0) + stats.norm.ppf(power)
    return float(integration_error + z * np.sqrt(p * (1.0 - p) / n))


def run_pdf_integral(ctx: CheckContext) -> CheckResult:
    """Binomial test of the valid-sample count against the integral of ``pdf(wi, .)``."""
    t0 = time.perf_counter()
    n = ctx.samples
    domain = check_domain(ctx)
    tau = float(ctx.options.get("pdf_integral_tau", DEFAULT_TAU))
    integ = integrate_cells(bound_pdf(ctx), domain, n, tau=tau, max_level=int(ctx.options.get("max_level", 10)))
    t_int = time.perf_counter() - t0
    valid, issues, fast = count_valid(ctx)
    hard: list[str] = []
    for key, label in (("non_finite_pdf", "NaN/Inf pdf from sample()"), ("negative_pdf", "negative pdf from sample()")):
        if issues.get(key):
            hard.append(f"{label}: {issues[key]} samples")
    values = integ.values
    if not np.all(np.isfinite(values)):
        hard.append("pdf() returned NaN/Inf on the sphere")
    if np.any(values < 0.0):
        hard.append("pdf() is negative on part of the sphere")
    total = float(np.sum(np.where(np.isfinite(values), values, 0.0)))
    err = float(integ.total_error) if np.isfinite(integ.total_error) else float("inf")
    if total - err > 1.0 + 1e-9:
        hard.append(f"pdf integrates to {total:.7g} (+- {err:.2g}) > 1 over the sphere")
    frac = valid / n
    # Test against the value of [I - err, I + err] nearest to the observation (conservative).
    p0 = float(np.clip(frac, total - err, total + err))
    p0 = float(np.clip(p0, 0.0, 1.0))
    if p0 in (0.0, 1.0):
        p_value = 1.0 if (valid == n * p0) else 0.0
    else:
        p_value = float(stats.binomtest(valid, n, p0).pvalue)
    delta = smallest_mass_error(n, total, err, ctx.alpha)
    passed = not hard and p_value > ctx.alpha
    if hard:
        reason = "; ".join(hard)
    elif not passed:
        reason = (
            f"valid-sample fraction {frac:.7f} disagrees with the pdf integral {total:.7f} (+- {err:.1e}): "
            f"binomial p = {p_value:.3g} <= alpha = {ctx.alpha:.3g}"
        )
    else:
        reason = ""
    sd = float(np.sqrt(max(total * (1.0 - total), 0.0) / n))
    return ctx.result(
        "pdf-integral",
        status=Status.from_passed(passed),
        p_value=p_value,
        statistic=float((frac - p0) / sd) if sd > 0 else 0.0,
        dof=None,
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        detectable={
            "smallest_mass_error": delta,
            "smallest_relative_mass_error": delta / total if total > 0 else float("inf"),
            "power": POWER,
            "integration_error": err,
        },
        hard_failures=hard,
        details=PdfIntegralDetails(
            pdf_integral=total,
            pdf_integral_error=err,
            valid_samples=valid,
            valid_fraction=frac,
            binomial_sd=sd,
            domain=domain.describe(),
            integration_converged=integ.converged,
            integration_evaluations=integ.evaluations,
            integration_tau=tau,
            time_integration_s=t_int,
            fast_path=fast,
        ),
    )
