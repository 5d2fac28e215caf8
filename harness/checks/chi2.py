"""Pearson chi-square goodness of fit of sampled directions against the adapter's pdf.

The histogram of ``wo`` over the domain (plus one absorbed cell for failed samples) is compared
with ``N`` times the per-cell integral of ``pdf(wi, .)``; the absorbed cell expects
``N (1 - integral of pdf)`` (docs/math.md 4). Cells with expected < 5 are pooled, and samples in
a cell whose expected count is exactly 0 are a hard failure (docs/math.md 5).

The verdict separates the BSDF's errors from the harness's own (docs/math.md 5):

- integration error: the integrator's bound ``B`` on the shift of the statistic moves it by at
  most ``(sqrt(X^2) +- sqrt(B))^2`` (triangle inequality in the ``1/E``-weighted norm); a failure
  that this range could explain, or a pass that it could overturn, is ``inconclusive``;
- missed mass: when the valid-sample fraction disagrees with the integrated pdf far beyond
  binomial error, the pdf is integrated again over an independent domain
  (:func:`bsdfcheck.checks.common.alternative_domain`); if the two integrals disagree, the
  integrator has missed part of the lobe and the result is ``inconclusive``, not a failure.
"""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..binning import KERNEL_MIN_SAMPLES, Binner, opencl_started
from ..binning import UNIT_TOLERANCE as UNIT_TOLERANCE  # chi2's tolerance of | |wo| - 1 |, defined there
from ..domain import Domain
from ..integration import integrate_cells
from ..results import CheckResult, Chi2Details, Status, with_details
from ..statistics import chi2_sf, effect_size, g_statistic, min_detectable_effect, pearson, pool_cells
from .base import CheckContext
from .common import (
    CHUNK,
    alternative_domain,
    bound_pdf,
    chi2_domain,
    chunk_sizes,
    evaluation_budget,
    integrals_disagree,
    mass_p_value,
    overlapped,
    run_batches,
    sample_dimension,
)


def select_domain(ctx: CheckContext) -> Domain:
    """The domain for this check: the default grid (option ``grid``, default 100 x 50), the
    lobe-adapted grid for narrow lobes, or the slope chart for anisotropic and grazing lobes
    (:func:`bsdfcheck.checks.common.chi2_domain`)."""
    return chi2_domain(ctx)


def sample_histogram(ctx: CheckContext, domain: Domain, chunk: int = CHUNK) -> tuple[np.ndarray, dict[str, int]]:
    """Sample ``ctx.samples`` directions in chunks and histogram them.

    Returns the counts (``n_cells + 1``, last = failed samples) and a dict of protocol violations
    found in the samples (non-finite or negative pdf, non-unit ``wo``), each a sample count.
    Without the adapter's own ``histogram``, each chunk of :meth:`CheckedAdapter.sample` is
    validated and binned by :class:`bsdfcheck.binning.Binner` (option ``binning``: the OpenCL
    kernel or numpy, the same counts); the random numbers are those of
    :func:`~bsdfcheck.checks.common.draw_inputs` (every check's), drawn into reused buffers.
    """
    adapter = ctx.adapter
    wi = ctx.wi_vector
    n = ctx.samples
    report = _report_to(ctx.progress, ctx.options.get("progress"))
    if adapter.has("histogram") and not ctx.options.get("no_fast_path", False):
        # It reports as it goes where the adapter's histogram takes ``progress``, else at its end.
        return adapter.histogram(wi, n, ctx.seed, domain, progress=report), {}
    binner = Binner(domain, **binner_options(ctx, n))
    sizes = chunk_sizes(n, chunk)
    # Two input buffers where the adapter declares fresh_outputs (the C ABI, process and Mitsuba adapters):
    # run_batches then draws the next batch and bins the last one in a helper thread while the adapter
    # samples; the counts are the same (docs/adapters.md, "Optional declarations").
    inputs = _Inputs(np.random.default_rng(ctx.seed), sample_dimension(ctx), wi, sizes[0] if sizes else 0,
                     2 if overlapped(adapter, sizes) else 1)
    run_batches(adapter, sizes, inputs.draw, lambda b: adapter.sample(*b), lambda _b, out: binner.add(*out),
                report, thread="bsdfcheck-binning")
    counts, issues = binner.result()
    return counts, {k: v for k, v in issues.items() if v}


class _Inputs:
    """The ``(wi, u)`` of chi2's ``sample`` calls, drawn batch after batch into ``slots`` reused buffers
    (2: a batch is drawn while the adapter still reads the previous one)."""

    def __init__(self, rng: np.random.Generator, dim: int, wi: np.ndarray, size: int, slots: int):
        self.rng, self.slots = rng, slots
        self._u = [np.empty((size, dim)) for _ in range(slots)]
        self._w = [np.empty((size, 3)) for _ in range(slots)]
        self._w_all = np.empty((size, 3))
        self._w_all[:] = wi
        self._next = 0

    def draw(self, m: int) -> tuple[np.ndarray, np.ndarray]:
        """The next batch of ``m`` samples: ``(wi (m, 3), u (m, dim))``, in the next slot."""
        k, self._next = self._next, (self._next + 1) % self.slots
        u = self._u[k][:m]
        self.rng.random(out=u)  # the numbers of rng.random((m, dim)), into the buffer
        w = self._w[k][:m]
        np.copyto(w, self._w_all[:m])  # refilled every batch (an adapter may write to it); a copy is 3x a broadcast
        return w, u


def _report_to(*fns: Callable[[int], None] | None) -> Callable[[int], None] | None:
    """One ``progress(m)`` that calls each of ``fns`` that is not None (None when all are)."""
    live = [f for f in fns if f is not None]
    if not live:
        return None

    def report(m: int) -> None:
        for f in live:
            f(m)

    return report


def binner_options(ctx: CheckContext, n: int) -> dict[str, Any]:
    """:class:`~bsdfcheck.binning.Binner` arguments for option ``binning``: ``numpy``, ``opencl`` (the
    kernel where a float64 OpenCL CPU device is there) or ``auto`` (default: the kernel from
    :data:`~bsdfcheck.binning.KERNEL_MIN_SAMPLES` samples on, or whenever it is loaded in this
    process already; below that its one-time start costs more than it saves)."""
    mode = str(ctx.options.get("binning", "auto")).lower()
    if mode == "numpy" or (mode == "auto" and n < KERNEL_MIN_SAMPLES and not opencl_started()):
        return {"use_kernel": False}
    return {}


# --- chunked sample streams (docs/distributed.md) ---------------------------------------------
def chunk_samples(ctx: CheckContext) -> int | None:
    """The chunk size of ``ctx``'s histogram (option ``chunk_samples``), ``None`` when it is drawn
    in one stream: without the option, when ``N`` fits one chunk (then the result is the unchunked
    one, bit for bit), or for an adapter whose samples do not depend on the seed (a sample file:
    ``fixed_samples = True``; its chunks would repeat the same samples)."""
    chunk = ctx.options.get("chunk_samples")
    if chunk is None or ctx.samples <= int(chunk) or bool(getattr(ctx.adapter.inner, "fixed_samples", False)):
        return None
    return int(chunk)


def chunk_seed(seed: int, index: int) -> int:
    """Seed of chunk ``index`` of a task seeded ``seed``: child ``index`` of ``SeedSequence(seed).spawn``
    (numpy SeedSequence, O'Neill 2015; it does not depend on how many chunks there are or where they run)."""
    ss = np.random.SeedSequence(int(seed), spawn_key=(int(index),))
    return int(ss.generate_state(1, dtype=np.uint32)[0])


def _domain_key(domain: Domain) -> tuple:
    return (json.dumps(domain.describe(), sort_keys=True, default=str), domain.phi_edges.tobytes(),
            domain.z_edges.tobytes(), None if domain.frame is None else domain.frame.tobytes())


def chunk_key(ctx: CheckContext, domain: Domain, index: int) -> tuple:
    """The memo key of chunk ``index`` of ``ctx``'s histogram: everything its counts depend on.

    A distributed run computes the chunks on workers and hands them to the task that finishes the
    check through :attr:`CheckContext.memo` under these keys (:mod:`bsdfcheck.dask_executor`).
    """
    return ("chi2.chunk", ctx.adapter_spec, json.dumps(ctx.material, sort_keys=True), tuple(ctx.wi_vector.tolist()),
            ctx.samples, ctx.seed, chunk_samples(ctx), bool(ctx.options.get("no_fast_path", False)), index,
            *_domain_key(domain))


def histogram_chunk(ctx: CheckContext, domain: Domain, index: int) -> tuple[np.ndarray, dict[str, int]]:
    """Counts and protocol issues of chunk ``index`` alone: :func:`sample_histogram` of its size with
    :func:`chunk_seed` (the adapter's ``histogram(wi, n_chunk, chunk_seed, domain)`` on the fast path)."""
    chunk = chunk_samples(ctx)
    if chunk is None:
        raise ValueError("histogram_chunk: this check is not chunked")
    sizes = chunk_sizes(ctx.samples, chunk)
    sub = dataclasses.replace(ctx, samples=sizes[index], seed=chunk_seed(ctx.seed, index))
    return sample_histogram(sub, domain)


def sample_counts(ctx: CheckContext, domain: Domain) -> tuple[np.ndarray, dict[str, int]]:
    """The histogram of chi2: :func:`sample_histogram` in one stream, or the sum of the chunks of
    option ``chunk_samples`` (each from :attr:`CheckContext.memo` when a worker computed it there).

    Counts add exactly (int64), so the sum does not depend on where or in which order the chunks ran.
    """
    chunk = chunk_samples(ctx)
    if chunk is None:
        return sample_histogram(ctx, domain)
    counts = np.zeros(domain.n_cells + 1, dtype=np.int64)
    issues: dict[str, int] = {}
    memo = ctx.memo if ctx.memo is not None else {}
    for i in range(len(chunk_sizes(ctx.samples, chunk))):
        part = memo.get(chunk_key(ctx, domain, i))
        c, found = part if part is not None else histogram_chunk(ctx, domain, i)
        counts += c
        for k, v in found.items():
            issues[k] = issues.get(k, 0) + int(v)
    return counts, issues


def expected_probabilities(ctx: CheckContext, domain: Domain, tau: float):
    """Integrate the adapter's pdf over the domain's cells for ``ctx.samples`` samples.

    The integrals depend on the pdf, wi, N and the domain, not on the seed: with a
    :attr:`CheckContext.memo` they are computed once and reused (``calibrate`` runs K seeds).
    """
    max_level = int(ctx.options.get("max_level", 10))

    def integrate():
        return integrate_cells(bound_pdf(ctx), domain, ctx.samples, tau=tau, max_level=max_level,
                               label=_label(ctx, "chi2"), max_evaluations=evaluation_budget(ctx),
                               region_fn=region_integrator(ctx, domain))

    if ctx.memo is None:
        return integrate()
    key = (
        "chi2.expected_probabilities",
        ctx.adapter_spec,
        json.dumps(ctx.material, sort_keys=True),
        tuple(ctx.wi_vector.tolist()),
        ctx.samples,
        tau,
        max_level,
        evaluation_budget(ctx),
        *_domain_key(domain),
    )
    if key not in ctx.memo:
        ctx.memo[key] = integrate()
    return ctx.memo[key]


def region_integrator(ctx: CheckContext, domain: Domain):
    """The adapter's fast path for the integrator's region sums, bound to ``wi``, or ``None``.

    An adapter may offer ``integrate_regions(wi, regions, order)``: the tensor Gauss-Legendre sums
    of its pdf over regions of the ``(phi, s)`` chart of :meth:`Domain.points` (the reference
    adapter runs them in an OpenCL kernel; it returns ``None`` where it cannot). Only domains
    that use that chart unrotated qualify (the sphere and lobe-adapted grids, not the slope
    chart); option ``no_fast_path`` turns it off, as it does the histogram fast path.
    """
    if ctx.options.get("no_fast_path", False) or not ctx.adapter.has("integrate_regions"):
        return None
    if domain.frame is not None or type(domain).points is not Domain.points:
        return None
    fn = ctx.adapter.inner.integrate_regions
    wi = np.asarray(ctx.wi_vector, dtype=np.float64)

    def region_fn(regions: np.ndarray, order: int):
        return fn(wi, regions, order)

    return region_fn


def _label(ctx: CheckContext, check: str) -> str:
    return f"{check} {ctx.material_spec or ctx.material} wi=({ctx.wi.theta_deg:g},{ctx.wi.phi_deg:g})"


def statistic_range(statistic: float, bound: float) -> tuple[float, float]:
    """Range of the statistic that exact expected counts could give, for an integration bound ``B``.

    ``sqrt(X^2)`` is a ``1/E``-weighted norm of ``O - E``; moving ``E`` by ``N delta`` with
    ``sum (N delta)^2 / E <= B`` moves the norm by at most ``sqrt(B)`` (docs/math.md 5).
    """
    if not np.isfinite(bound):
        return 0.0, float("inf")
    r, b = np.sqrt(max(statistic, 0.0)), np.sqrt(max(bound, 0.0))
    return float(max(r - b, 0.0) ** 2), float((r + b) ** 2)


def _backend(ctx: CheckContext, domain: Domain) -> str:
    """How the histogram was made: the adapter's fast path (as it names it) or sample() and the
    harness's bins (``sample+opencl-bins`` by the kernel, ``sample+numpy-bins``)."""
    if ctx.adapter.has("histogram") and not ctx.options.get("no_fast_path", False):
        return str(getattr(ctx.adapter.inner, "last_backend", "") or "adapter-histogram")
    n = chunk_samples(ctx) or ctx.samples
    return f"sample+{Binner.backend_for(domain, **binner_options(ctx, n))}-bins"


def _noise_note(integ, n: int) -> str:
    noise = integ.noise_chi2_bound(n)
    if noise <= 0.0:
        return ""
    return f"; {noise:.3g} of the bound is the pdf's own rounding noise (noise-limited cells)"


def run_chi2(ctx: CheckContext) -> CheckResult:
    """Run the chi-square goodness-of-fit test for one (material, wi)."""
    t0 = time.perf_counter()
    domain = select_domain(ctx)
    tau = float(ctx.options.get("integration_tau", 0.1))
    counts, issues = sample_counts(ctx, domain)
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
    chi2_shift = integ.chi2_bound(n)
    inconclusive: list[str] = []
    cross: dict[str, Any] = {}
    p_range: list[float] = [1.0, 1.0] if p_value is None else [p_value, p_value]
    if statistic is not None:
        lo, hi = statistic_range(statistic, chi2_shift)
        p_range = [chi2_sf(hi, dof), chi2_sf(lo, dof)]
    protocol = [h for h in hard if "expected count is 0" not in h]
    nominal_fail = bool(hard) or p_value is None or p_value <= ctx.alpha
    valid = int(n - counts[-1])
    if nominal_fail and not protocol and n > 0:
        # Missed mass: the sampled valid fraction against the integral, beyond binomial error.
        p_mass = mass_p_value(valid, n, total, integ.total_error)
        cross["mass_p_value"] = p_mass
        if p_mass <= ctx.alpha:
            alt = alternative_domain(ctx, domain)
            t_alt = time.perf_counter()
            alt_integ = integrate_cells(bound_pdf(ctx), alt, n, tau=tau,
                                        max_level=int(ctx.options.get("max_level", 10)),
                                        max_evaluations=evaluation_budget(ctx),
                                        label=_label(ctx, f"chi2 cross-check on the {alt.kind} domain"),
                                        region_fn=region_integrator(ctx, alt))
            cross.update(alternative_domain=alt.describe(), alternative_integral=alt_integ.total,
                         alternative_error=alt_integ.total_error, alternative_converged=alt_integ.converged,
                         time_s=time.perf_counter() - t_alt)
            if integrals_disagree(total, integ.total_error, alt_integ.total, alt_integ.total_error, n):
                inconclusive.append(
                    f"the harness could not resolve this lobe: the pdf integrates to {total:.6g} (+- "
                    f"{integ.total_error:.2g}) over the {domain.kind} domain but to {alt_integ.total:.6g} (+- "
                    f"{alt_integ.total_error:.2g}) over the {alt.kind} domain, while {valid / n:.6g} of the samples "
                    f"are valid: the integrator missed part of the lobe (fix: option domain=slope, more cells, or "
                    f"a finer integration_tau)"
                )
    if not inconclusive and hard and not protocol and not integ.converged:
        # Samples where the integral is 0 only count against the BSDF if the integral can be trusted.
        inconclusive.append(
            f"{'; '.join(hard)}, but the integration did not reach its accuracy (bound {chi2_shift:.3g} > target "
            f"{tau:g}, stopped by {integ.stop_reason}): those cells may hold mass it did not find "
            f"(fix: option domain=slope, a finer integration_tau or max_level)"
        )
    if inconclusive:
        status = Status.INCONCLUSIVE
    elif hard:
        status = Status.FAILED
    elif nominal_fail:
        if p_range[1] <= ctx.alpha or p_value is None:
            status = Status.FAILED
        else:
            status = Status.INCONCLUSIVE
            inconclusive.append(
                f"p = {p_value:.3g} <= alpha = {ctx.alpha:.3g}, but the integration error bound {chi2_shift:.3g} "
                f"(target {tau:g}, stopped by {integ.stop_reason}) could explain it: with exact expected counts "
                f"p could be up to {p_range[1]:.3g}{_noise_note(integ, n)} (fix: a finer integration_tau or "
                f"max_level, fewer samples per cell, or a float64 pdf)"
            )
    elif not integ.converged and p_range[0] <= ctx.alpha and p_value is not None:
        status = Status.INCONCLUSIVE
        inconclusive.append(
            f"p = {p_value:.3g} passes, but the integration did not reach its accuracy (bound {chi2_shift:.3g} > "
            f"target {tau:g}, stopped by {integ.stop_reason}): with exact expected counts p could be as low as "
            f"{p_range[0]:.3g}{_noise_note(integ, n)} (fix: a finer integration_tau or max_level, or a float64 pdf)"
        )
    else:
        status = Status.PASSED
    passed = status is Status.PASSED
    if status == Status.INCONCLUSIVE:
        reason = "inconclusive: " + "; ".join(inconclusive)
    elif hard:
        reason = "; ".join(hard)
    elif not passed:
        reason = (
            f"sampled directions do not follow pdf(): {statistic_name} statistic {statistic:.1f} on {dof} dof, "
            f"p = {p_value:.3g} <= alpha = {ctx.alpha:.3g}"
        )
    else:
        reason = ""
    details = Chi2Details(
        statistic_name=statistic_name,
        domain=domain.describe(),
        pdf_integral=total,
        pdf_integral_error=integ.total_error,
        valid_fraction=float(1.0 - counts[-1] / n) if n else 0.0,
        integration_error_bound=chi2_shift,
        **integ.summary(n),
        integration_tau=tau,
        p_value_range=p_range,
        integration_cross_check=cross,
        observed_effect_size=effect_size(pooled.observed, pooled.expected),
        pooled_groups=len(pooled.expected),
        time_sampling_s=t_sample,
        time_integration_s=t_integrate,
        fast_path=bool(ctx.adapter.has("histogram") and not ctx.options.get("no_fast_path", False)),
        histogram_backend=_backend(ctx, domain),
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
    if domain.kind == "slope":
        # Rows below n_low are true z bands; the others are chart bands in s' (see slope_domain).
        data["chart"] = {"lower_bands": int(getattr(domain, "n_low", 0)),
                         "row_coordinate": "s' (stretched slope chart)"}
    result = ctx.result(
        "chi2",
        status=status,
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
    chunk = chunk_samples(ctx)
    if chunk is None:
        return result
    return with_details(result, chunk_samples=chunk, chunks=len(chunk_sizes(n, chunk)))
