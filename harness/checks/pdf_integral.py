"""pdf integral: the integral of ``pdf(wi, .)`` is <= 1 and equals the valid-sample fraction.

The integral comes from :func:`bsdfcheck.integration.integrate_cells` (with its error bound) over the
chi2 domain (lobe-adapted for narrow lobes); the number of valid samples out of ``N`` is binomial
with that probability (docs/math.md 4). The two-sided binomial test (``scipy.stats.binomtest``)
is made conservative for integration error by testing against the point of
``[I - err, I + err]`` nearest to the observed fraction.

Integration error and sampling error are kept apart: a disagreement is a failure only when an
integral over an independent domain (:func:`bsdfcheck.checks.common.alternative_domain`) agrees
with the first one; when the two integrals disagree the integrator has missed mass and the result
is ``inconclusive``. A pass that holds only thanks to an unconverged error bound is inconclusive
too (the bound, not the BSDF, decided it).
"""

from __future__ import annotations

import time

import numpy as np

from ..domain import sphere_domain
from ..integration import integrate_cells
from ..results import CheckResult, PdfIntegralDetails, Status
from ..statistics import normal_isf, normal_ppf
from .base import CheckContext
from .common import (
    alternative_domain,
    bound_pdf,
    chi2_domain,
    chunk_sizes,
    draw_inputs,
    evaluation_budget,
    failed_mask,
    integrals_disagree,
    mass_p_value,
    run_batches,
    sample_dimension,
)

DEFAULT_TAU = 0.01
COUNT_CHUNK = 1 << 20
POWER = 0.8


def count_valid(ctx: CheckContext) -> tuple[int, dict[str, int], bool]:
    """Valid samples out of ``ctx.samples``; uses the adapter's ``histogram`` fast path when offered."""
    n = ctx.samples
    if ctx.adapter.has("histogram") and not ctx.options.get("no_fast_path", False):
        counts = ctx.adapter.histogram(ctx.wi_vector, n, ctx.seed, sphere_domain(2, 2), progress=ctx.progress)
        return int(n - counts[-1]), {}, True
    tally = {"valid": 0, "non_finite_pdf": 0, "negative_pdf": 0}

    def count(_inputs: tuple[np.ndarray, np.ndarray], out: tuple[np.ndarray, ...]) -> None:
        wo, pdf, weight = out
        tally["non_finite_pdf"] += int(np.count_nonzero(~np.isfinite(pdf)))
        tally["negative_pdf"] += int(np.count_nonzero(pdf < 0.0))
        tally["valid"] += int(np.count_nonzero(~failed_mask(wo, pdf, weight)))

    # The checks' sample stream (draw_inputs) in chunks of 2^20, counted in a helper thread beside the
    # adapter's sampling where the adapter declares fresh_outputs (run_batches).
    draw = draw_inputs(np.random.default_rng(ctx.seed), sample_dimension(ctx), ctx.wi_vector)
    run_batches(ctx.adapter, chunk_sizes(n, COUNT_CHUNK), draw, lambda b: ctx.adapter.sample(*b), count, ctx.progress,
                thread="bsdfcheck-pdf-integral")
    valid = tally.pop("valid")
    return valid, {k: v for k, v in tally.items() if v}, False


def smallest_mass_error(n: int, p: float, integration_error: float, alpha: float, power: float = POWER) -> float:
    """Smallest |integral - valid fraction| the test detects with probability ``power``.

    Normal approximation of the binomial: ``delta = err + (z_{1-alpha/2} + z_power) sqrt(p (1-p) / N)``.
    """
    p = min(max(p, 1.0 / n), 1.0 - 1.0 / n) if n > 1 else 0.5
    z = normal_isf(alpha / 2.0) + normal_ppf(power)
    return float(integration_error + z * np.sqrt(p * (1.0 - p) / n))


def run_pdf_integral(ctx: CheckContext) -> CheckResult:
    """Binomial test of the valid-sample count against the integral of ``pdf(wi, .)``."""
    t0 = time.perf_counter()
    n = ctx.samples
    domain = chi2_domain(ctx)
    tau = float(ctx.options.get("pdf_integral_tau", DEFAULT_TAU))
    max_level = int(ctx.options.get("max_level", 10))
    label = f"pdf-integral {ctx.material_spec or ctx.material} wi=({ctx.wi.theta_deg:g},{ctx.wi.phi_deg:g})"
    integ = integrate_cells(bound_pdf(ctx), domain, n, tau=tau, max_level=max_level, label=label,
                            max_evaluations=evaluation_budget(ctx))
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
    p0 = float(np.clip(np.clip(frac, total - err, total + err), 0.0, 1.0))
    p_value = mass_p_value(valid, n, total, err)
    p_center = mass_p_value(valid, n, total, 0.0)  # as if the integral were exact
    delta = smallest_mass_error(n, total, err, ctx.alpha)
    cross: dict = {}
    inconclusive = ""
    if not hard and p_value <= ctx.alpha:
        alt = alternative_domain(ctx, domain)
        alt_integ = integrate_cells(bound_pdf(ctx), alt, n, tau=tau, max_level=max_level,
                                    max_evaluations=evaluation_budget(ctx),
                                    label=label + f" cross-check on the {alt.kind} domain")
        cross = {"alternative_domain": alt.describe(), "alternative_integral": alt_integ.total,
                 "alternative_error": alt_integ.total_error, "alternative_converged": alt_integ.converged}
        if integrals_disagree(total, err, alt_integ.total, alt_integ.total_error, n):
            inconclusive = (
                f"inconclusive: the harness could not resolve this lobe: the pdf integrates to {total:.7g} (+- "
                f"{err:.2g}) over the {domain.kind} domain but to {alt_integ.total:.7g} (+- "
                f"{alt_integ.total_error:.2g}) over the {alt.kind} domain, while the valid-sample fraction is "
                f"{frac:.7f}: the integrator missed mass (fix: option domain=slope, more cells, or a finer "
                f"pdf_integral_tau)"
            )
    elif not hard and not integ.converged and p_center <= ctx.alpha:
        inconclusive = (
            f"inconclusive: the valid-sample fraction {frac:.7f} is within the integration bound of the pdf integral "
            f"{total:.7f} (+- {err:.1e}), but the integration did not reach its accuracy (stopped by "
            f"{integ.stop_reason}): against the integral itself binomial p = {p_center:.3g} <= alpha = "
            f"{ctx.alpha:.3g} (fix: a finer pdf_integral_tau or max_level, or a float64 pdf)"
        )
    if inconclusive:
        status = Status.INCONCLUSIVE
    elif hard or p_value <= ctx.alpha:
        status = Status.FAILED
    else:
        status = Status.PASSED
    passed = status is Status.PASSED
    if inconclusive:
        reason = inconclusive
    elif hard:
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
        status=status,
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
            **integ.summary(n),
            integration_tau=tau,
            binomial_p_at_integral=p_center,
            integration_cross_check=cross,
            time_integration_s=t_int,
            fast_path=fast,
        ),
    )
