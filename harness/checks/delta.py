"""Delta (specular) components: the sampled delta fraction, and the delta samples themselves.

An adapter marks the directions it drew from a delta component with the optional fourth array of
``sample`` (adapters/protocol.py). The smooth checks see those samples as failed samples; this
check looks at them:

- the sampled delta fraction ``k / N`` is reported; where the adapter declares
  ``delta_probability(wi)``, ``k`` is tested against ``Binomial(N, P_delta(wi))`` with the
  two-sided exact binomial test (``scipy.stats.binomtest``; docs/math.md 4), so an adapter whose
  lobe selection disagrees with its declared probability fails;
- every delta sample's weight (every channel) is finite and ``>= 0``;
- every delta sample's ``wo`` is finite and of unit length (option ``delta_unit_tolerance``,
  default 1e-5, as chi2's).

``not_applicable`` when the adapter produced no delta sample and declares no
``delta_probability`` (nothing to test). The binomial test needs no tolerance: the count is
exact, so the p-value is exact (a declared probability of 0 or 1 fails on a single
contradicting sample).
"""

from __future__ import annotations

import time

import numpy as np

from ..results import CheckResult, DeltaDetails, Status
from ..scipy_modules import load_scipy
from .base import CheckContext, NotApplicable
from .common import CHUNK, sample_dimension, vec_list

DEFAULT_UNIT_TOLERANCE = 1e-5


def binomial_p_value(k: int, n: int, p: float) -> float:
    """Two-sided exact binomial p-value of ``k`` successes in ``n`` at probability ``p``
    (``scipy.stats.binomtest``); at ``p`` 0 or 1 it is 1 when ``k`` agrees exactly, else 0."""
    if n <= 0:
        return 1.0
    if p <= 0.0:
        return 1.0 if k == 0 else 0.0
    if p >= 1.0:
        return 1.0 if k == n else 0.0
    stats = load_scipy("stats")

    return float(stats.binomtest(int(k), int(n), float(p)).pvalue)


def run_delta(ctx: CheckContext) -> CheckResult:
    """Count the delta samples of ``ctx.samples`` draws and test them (module docstring)."""
    t0 = time.perf_counter()
    unit_tol = float(ctx.options.get("delta_unit_tolerance", DEFAULT_UNIT_TOLERANCE))
    n = ctx.samples
    rng = np.random.default_rng(ctx.seed)
    wi1 = np.asarray(ctx.wi_vector, dtype=np.float64)
    dim = sample_dimension(ctx)
    k = bad_weight = bad_wo = 0
    examples: dict[str, dict[str, object]] = {}
    weight_min = np.inf
    weight_max = -np.inf
    done = 0
    while done < n:
        m = min(CHUNK, n - done)
        u = rng.random((m, dim))
        batch = ctx.adapter.sample_full(np.broadcast_to(wi1, (m, 3)).copy(), u)
        d = batch.delta
        done += m
        if not np.any(d):
            continue
        k += int(np.count_nonzero(d))
        w = batch.weight[d].reshape(int(np.count_nonzero(d)), -1)  # (k, C)
        wo = batch.wo[d]
        ud = u[d]
        fin_w = np.isfinite(w)
        if np.any(fin_w):
            weight_min = min(weight_min, float(np.min(w[fin_w])))
            weight_max = max(weight_max, float(np.max(w[fin_w])))
        wrong_w = ~np.all(fin_w & (np.where(fin_w, w, 0.0) >= 0.0), axis=1)
        with np.errstate(invalid="ignore", over="ignore"):
            norm = np.sqrt(np.einsum("ij,ij->i", wo, wo))
        wrong_wo = ~np.isfinite(norm) | (np.abs(norm - 1.0) > unit_tol)
        for kind, mask in (("weight", wrong_w), ("wo", wrong_wo)):
            if np.any(mask) and kind not in examples:
                i = int(np.flatnonzero(mask)[0])
                examples[kind] = {"u": vec_list(ud[i]), "wo": vec_list(wo[i]), "weight": vec_list(w[i])}
        bad_weight += int(np.count_nonzero(wrong_w))
        bad_wo += int(np.count_nonzero(wrong_wo))
    declared = ctx.adapter.has("delta_probability")
    if k == 0 and not declared:
        raise NotApplicable("the adapter produced no delta samples and declares no delta_probability")
    fraction = k / n if n else 0.0
    hard: list[str] = []
    p_value: float | None = None
    expected: float | None = None
    if declared:
        p_delta = float(ctx.adapter.delta_probability(wi1[None, :])[0])
        if not (np.isfinite(p_delta) and 0.0 <= p_delta <= 1.0):
            hard.append(f"delta_probability(wi) = {p_delta!r} is not a probability in [0, 1]")
        else:
            expected = p_delta
            p_value = binomial_p_value(k, n, p_delta)
    if bad_weight:
        hard.append(f"{bad_weight} delta samples with a NaN/Inf or negative weight")
    if bad_wo:
        hard.append(f"{bad_wo} delta samples with wo off the unit sphere (tolerance {unit_tol:g}) or non-finite")
    rejected = p_value is not None and p_value <= ctx.alpha
    status = Status.FAILED if hard or rejected else Status.PASSED
    if hard:
        reason = "; ".join(hard)
    elif rejected:
        assert expected is not None and p_value is not None
        reason = (f"sampled delta fraction {fraction:.6g} ({k} of {n}) disagrees with delta_probability(wi) = "
                  f"{expected:.6g}: binomial p = {p_value:.3g} <= alpha = {ctx.alpha:.3g}")
    else:
        reason = ""
    sd = float(np.sqrt(expected * (1.0 - expected) / n)) if expected is not None and n else None
    return ctx.result(
        "delta",
        status=status,
        p_value=p_value,
        statistic=float(k),
        dof=None,
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        detectable={"binomial_sd": sd, "samples": n},
        hard_failures=hard,
        details=DeltaDetails(
            delta_samples=k,
            delta_fraction=fraction,
            declared_probability=expected,
            binomial_sd=sd,
            weight_violations=bad_weight,
            wo_violations=bad_wo,
            weight_range=[weight_min, weight_max] if k and np.isfinite(weight_min) else [],
            unit_tolerance=unit_tol,
            examples=examples,
        ),
    )
