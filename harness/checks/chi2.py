"""Pearson chi-square goodness of fit of sampled directions against the adapter's pdf.

The histogram of ``wo`` over the domain (plus one absorbed cell for failed samples) is compared
with ``N`` times the per-cell integral of ``pdf(wi, .)``; the absorbed cell expects
``N (1 - integral of pdf)`` (docs/math.md 4). Cells with expected < 5 are pooled, and samples in
a cell whose expected count is exactly 0 are a hard failure (docs/math.md 5).
"""

from __future__ import annotations

import json
import time

import numpy as np

from ..domain import Domain
from ..integration import integrate_cells
from ..results import Chi2Details, Status
from ..statistics import chi2_sf, effect_size, g_statistic, min_detectable_effect, pearson, pool_cells
from .base import CheckContext, register
from .common import CHUNK, bound_pdf, check_domain, iter_samples

UNIT_TOLERANCE = 1e-5


def select_domain(ctx: CheckContext) -> Domain:
    """The domain for this check: the ``grid`` option (``(n_phi, n_z)``, default 100 x 50), or the
    lobe-adapted domain for narrow lobes (:func:`bsdfcheck.checks.common.check_domain`)."""
    return check_domain(ctx)


def sample_histogram(ctx: CheckContext, domain: Domain, chunk: int = CHUNK) -> tuple[np.ndarray, dict[str, int]]:
    """Sample ``ctx.samples`` directions in chunks and histogram them.

    Returns the counts (``n_cells + 1``, last = failed samples) and a dict of protocol violations
    found in the samples (non-finite or negative pdf, non-unit ``wo``), each a sample count.
    """
    adapter = ctx.adapter
    wi = ctx.wi_vector
    n = ctx.samples
    if adapter.has("histogram") and not ctx.options.get("no_fast_path", False):
        return adapter.histogram(wi, n, ctx.seed, domain), {}
    counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
    issues = {"non_finite_pdf": 0, "negative_pdf": 0, "non_unit_wo": 0, "non_finite_wo": 0}
    progress = ctx.options.get("progress")
    for _wi, u, wo, pdf, weight in iter_samples(ctx, n, chunk=chunk):
        bad_pdf = ~np.isfinite(pdf)
        issues["non_finite_pdf"] += int(np.count_nonzero(bad_pdf))
        issues["negative_pdf"] += int(np.count_nonzero(pdf < 0.0))
        failed = bad_pdf | (pdf <= 0.0) | (weight == 0.0)
        with np.errstate(invalid="ignore", over="ignore"):
            norm2 = np.einsum("ij,ij->i", wo, wo)  # NaN/Inf for a non-finite wo
        finite_wo = np.isfinite(norm2)
        issues["non_finite_wo"] += int(np.count_nonzero(~finite_wo & ~failed))
        off = ~failed & finite_wo & (np.abs(np.sqrt(norm2) - 1.0) > UNIT_TOLERANCE)
        issues["non_unit_wo"] += int(np.count_nonzero(off))
        failed |= ~finite_wo
        counts += domain.histogram(wo, failed)
        if progress is not None:
            progress(len(u))
    return counts, {k: v for k, v in issues.items() if v}


def expected_probabilities(ctx: CheckContext, domain: Domain, tau: float):
    """Integrate the adapter's pdf over the domain's cells for ``ctx.samples`` samples.

    The integrals depend on the pdf, wi, N and the domain, not on the seed: with a
    :attr:`CheckContext.memo` they are computed once and reused (``calibrate`` runs K seeds).
    """
    max_level = int(ctx.options.get("max_level", 10))
    if ctx.memo is None:
        return integrate_cells(bound_pdf(ctx), domain, ctx.samples, tau=tau, max_level=max_level)
    key = (
        "chi2.expected_probabilities",
        ctx.adapter_spec,
        json.dumps(ctx.material, sort_keys=True),
        tuple(ctx.wi_vector.tolist()),
        ctx.samples,
        tau,
        max_level,
        domain.phi_edges.tobytes(),
        domain.z_edges.tobytes(),
        None if domain.frame is None else domain.frame.tobytes(),
    )
    if key not in ctx.memo:
        ctx.memo[key] = integrate_cells(bound_pdf(ctx), domain, ctx.samples, tau=tau, max_level=max_level)
    return ctx.memo[key]


@register("chi2", description="Pearson chi-square of sampled directions against the integrated pdf")
def run_chi2(ctx: CheckContext):
    """Run the chi-square goodness-of-fit test for one (material, wi)."""
    t0 = time.perf_counter()
    domain = select_domain(ctx)
    tau = float(ctx.options.get("integration_tau", 0.1))
    counts, issues = sample_histogram(ctx, domain)
    t_sample = time.perf_counter() - t0
    integ = expected_probabilities(ctx, domain, tau)
    t_integrate = time.perf_counter() - t0 - t_sample
    n = ctx.samples
    hard: list[str] = []
    for key, label in (
        ("non_finite_pdf", "non-finite pdf from sample()"),
        ("negative_pdf", "negative pdf from sample()"),
        ("non_unit_wo", "wo off the unit sphere"),
        ("non_finite_wo", "non-finite wo from sample()"),
    ):
        if issues.get(key):
            hard.append(f"{label}: {issues[key]} samples")
    prob = integ.values
    if not np.all(np.isfinite(prob)) or np.any(prob < 0.0):
        hard.append("pdf() returned non-finite or negative values on the domain")
        prob = np.where(np.isfinite(prob), np.maximum(prob, 0.0), 0.0)
    total = float(prob.sum())
    if total - integ.total_error > 1.0 + 1e-6:
        hard.append(f"pdf integrates to {total:.6g} > 1 over the sphere")
    expected = np.append(n * prob, max(n * (1.0 - total), 0.0))
    pooled = pool_cells(counts.astype(np.float64), expected)
    if pooled.zero_expected_hits:
        hard.append(
            f"{pooled.zero_expected_hits} samples in {pooled.zero_expected_cells} cells whose expected count is 0"
        )
    dof = len(pooled.expected) - 1
    statistic_name = str(ctx.options.get("statistic", "pearson"))
    statistic = p_value = None
    if dof < 1:
        hard.append(f"too few degrees of freedom ({dof}) after pooling")
    else:
        if statistic_name == "g":
            statistic = g_statistic(pooled.observed, pooled.expected)
        else:
            statistic = pearson(pooled.observed, pooled.expected)
        p_value = chi2_sf(statistic, dof)
    mde = min_detectable_effect(n, max(dof, 1), ctx.alpha)
    passed = not hard and p_value is not None and p_value > ctx.alpha
    if hard:
        reason = "; ".join(hard)
    elif not passed:
        reason = (
            f"sampled directions do not follow pdf(): {statistic_name} statistic {statistic:.1f} on {dof} dof, "
            f"p = {p_value:.3g} <= alpha = {ctx.alpha:.3g}"
        )
    else:
        reason = ""
    chi2_shift = integ.chi2_bound(n)
    details = Chi2Details(
        statistic_name=statistic_name,
        domain=domain.describe(),
        pdf_integral=total,
        pdf_integral_error=integ.total_error,
        valid_fraction=float(1.0 - counts[-1] / n) if n else 0.0,
        integration_error_bound=chi2_shift,
        integration_converged=integ.converged,
        integration_evaluations=integ.evaluations,
        integration_tau=tau,
        observed_effect_size=effect_size(pooled.observed, pooled.expected),
        pooled_groups=len(pooled.expected),
        time_sampling_s=t_sample,
        time_integration_s=t_integrate,
        fast_path=bool(ctx.adapter.has("histogram") and not ctx.options.get("no_fast_path", False)),
        histogram_backend=str(getattr(ctx.adapter.inner, "last_backend", "") or ""),
    )
    data = {
        "shape": list(domain.shape),
        "phi_edges": domain.phi_edges.tolist(),
        "z_edges": domain.z_edges.tolist(),
        "observed": counts[:-1].tolist(),
        "expected": (n * prob).tolist(),
        "absorbed_observed": int(counts[-1]),
        "absorbed_expected": float(expected[-1]),
    }
    return ctx.result(
        "chi2",
        status=Status.from_passed(passed),
        p_value=p_value,
        statistic=statistic,
        dof=dof,
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        min_detectable_effect=mde,
        detectable={"min_detectable_effect_w": mde, "power": 0.8},
        hard_failures=hard,
        details=details,
        data=data if ctx.options.get("keep_histograms", True) else {},
    )
