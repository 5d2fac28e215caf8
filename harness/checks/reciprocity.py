"""Reciprocity: ``eval(wi, wo) == eval(wo, wi)`` (docs/math.md 3-4; the conductor BRDF is symmetric).

Pairs are stratified (a scrambled Sobol sequence, ``scipy.stats.qmc``) and cover grazing angles:
half the pairs take both directions from the hemisphere with ``cos theta`` half uniform and half
log-uniform in [1e-6, 1]; the other half take ``wi'`` the same way (a quarter of them at the
check's ``wi``) and ``wo'`` from the adapter's own sampler, so that narrow lobes, where ``f`` is
large, are covered too. Deterministic tolerance check; option ``reciprocity_rtol`` (default 1e-4).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
from scipy.stats import qmc

from ..results import CheckResult, ReciprocityDetails, Status
from .base import CheckContext
from .common import protocol_failed, spherical, vec_list
from .weight import detectable_share, relative_error

DEFAULT_RTOL = 1e-4
CHUNK = 1 << 17
MIN_COS = 1e-6


def _cos_from(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """cos theta from two stratified coordinates: uniform where y < 0.5, log-uniform in [1e-6, 1] else."""
    log_uniform = np.exp(np.log(MIN_COS) * (1.0 - x))
    return np.where(y < 0.5, np.maximum(x, MIN_COS), log_uniform)


def stratified_pairs(ctx: CheckContext, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (wi', wo') pairs, half hemisphere x hemisphere and half from the adapter's sampler."""
    sobol = qmc.Sobol(d=6, scramble=True, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # n need not be a power of 2
        s = sobol.random(n)
    n_a = n // 2
    a_wi = spherical(_cos_from(s[:n_a, 0], s[:n_a, 4]), 2 * np.pi * s[:n_a, 1])
    a_wo = spherical(_cos_from(s[:n_a, 2], s[:n_a, 5]), 2 * np.pi * s[:n_a, 3])
    b = s[n_a:]
    b_wi = spherical(_cos_from(b[:, 0], b[:, 4]), 2 * np.pi * b[:, 1])
    b_wi[: len(b) // 4] = ctx.wi_vector
    wi_list, wo_list = [a_wi], [a_wo]
    for start in range(0, len(b), CHUNK):
        wi = b_wi[start : start + CHUNK]
        wo, pdf, weight = ctx.adapter.sample(wi.copy(), b[start : start + CHUNK, 2:4])
        keep = ~protocol_failed(pdf, weight) & np.all(np.isfinite(wo), axis=1) & (wo[:, 2] > 0.0)
        wi_list.append(wi[keep])
        wo_list.append(wo[keep] / np.linalg.norm(wo[keep], axis=1, keepdims=True))
    return np.concatenate(wi_list), np.concatenate(wo_list)


def run_reciprocity(ctx: CheckContext) -> CheckResult:
    """Compare ``f(wi', wo')`` with ``f(wo', wi')`` on stratified pairs including grazing ones."""
    t0 = time.perf_counter()
    rtol = float(ctx.options.get("reciprocity_rtol", DEFAULT_RTOL))
    wi_all, wo_all = stratified_pairs(ctx, ctx.samples, ctx.seed)
    checked = violators = nonfinite_n = 0
    max_err = 0.0
    worst: dict[str, Any] = {}
    worst_err = -1.0
    for start in range(0, len(wi_all), CHUNK):
        wi, wo = wi_all[start : start + CHUNK], wo_all[start : start + CHUNK]
        f1 = ctx.adapter.eval(wi, wo)
        f2 = ctx.adapter.eval(wo, wi)
        # Symmetric relative error against the larger magnitude.
        ref = np.where(np.abs(f1) >= np.abs(f2), f1, f2)
        other = np.where(np.abs(f1) >= np.abs(f2), f2, f1)
        err = relative_error(other, ref)
        nonfinite = ~(np.isfinite(f1) & np.isfinite(f2))
        err = np.where(nonfinite, np.inf, err)
        bad = err > rtol
        checked += len(f1)
        violators += int(np.count_nonzero(bad))
        nonfinite_n += int(np.count_nonzero(nonfinite))
        max_err = max(max_err, float(err.max()))
        i = int(np.argmax(err))
        if len(err) and err[i] > worst_err:
            worst_err = float(err[i])
            worst = {
                "wi": vec_list(wi[i]),
                "wo": vec_list(wo[i]),
                "eval_wi_wo": float(f1[i]),
                "eval_wo_wi": float(f2[i]),
                "relative_error": float(err[i]),
            }
    share = violators / checked if checked else 0.0
    passed = checked > 0 and violators == 0
    reason = ""
    if not passed:
        parts = [f"{violators} of {checked} pairs ({share:.3%}) have f(wi,wo) != f(wo,wi) beyond rtol {rtol:g}"]
        if nonfinite_n:
            parts.append(f"{nonfinite_n} pairs with NaN/Inf eval()")
        parts.append(f"max relative error {max_err:.3g}")
        reason = "; ".join(parts) if checked else "no pairs could be formed"
    cos_all = np.concatenate([wi_all[:, 2], wo_all[:, 2]]) if checked else np.array([1.0])
    return ctx.result(
        "reciprocity",
        status=Status.from_passed(passed),
        p_value=None,
        statistic=max_err,
        dof=None,
        samples=checked,
        runtime_s=time.perf_counter() - t0,
        reason=reason,
        detectable={
            "rtol": rtol,
            "samples": checked,
            "min_detectable_share": detectable_share(checked),
            "confidence": 0.95,
            "min_cos_theta_covered": float(cos_all.min()),
        },
        details=ReciprocityDetails(
            pairs=checked,
            violators=violators,
            violator_share=share,
            non_finite_pairs=nonfinite_n,
            max_relative_error=max_err,
            worst_pair=worst,
        ),
    )
