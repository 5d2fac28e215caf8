"""Reciprocity: ``eval(wi, wo) == eval(wo, wi)`` (docs/math.md 3-4; the conductor BRDF is symmetric).

Pairs are stratified (a scrambled Sobol sequence, ``scipy.stats.qmc``) and cover grazing angles:
half the pairs take both directions from the hemisphere with ``cos theta`` half uniform and half
log-uniform in [1e-6, 1]; the other half take ``wi'`` the same way (a quarter of them at the
check's ``wi``) and ``wo'`` from the adapter's own sampler, so that narrow lobes, where ``f`` is
large, are covered too. Deterministic tolerance check; options ``reciprocity_rtol`` (default 1e-4)
and ``reciprocity_floor`` (the absolute floor relative to the lobe's peak, default float32's
epsilon 2^-23: float32 underflow such as 9e-42 against 0 is not a violation; see
``harness/checks/tolerance.py``).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
from scipy.stats import qmc

from ..results import CheckResult, ReciprocityDetails, Status
from .base import CheckContext
from .common import protocol_failed, sample_dimension, spherical, vec_list
from .tolerance import DEFAULT_FLOOR_REL, FLOAT32_TINY, floored_relative_error
from .weight import detectable_share, relative_error

DEFAULT_RTOL = 1e-4
CHUNK = 1 << 17
MIN_COS = 1e-6


def _cos_from(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """cos theta from two stratified coordinates: uniform where y < 0.5, log-uniform in [1e-6, 1] else."""
    log_uniform = np.exp(np.log(MIN_COS) * (1.0 - x))
    return np.where(y < 0.5, np.maximum(x, MIN_COS), log_uniform)


def stratified_pairs(ctx: CheckContext, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (wi', wo') pairs, half hemisphere x hemisphere and half from the adapter's sampler.

    The sampler's ``u`` are Sobol columns 2 and 3, after column 6 (the lobe-selection number) for an
    adapter with ``sample_dimension = 3``.
    """
    dim = sample_dimension(ctx)
    sobol = qmc.Sobol(d=4 + dim, scramble=True, seed=seed)
    u_cols = [2, 3] if dim == 2 else [6, 2, 3]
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
        wo, pdf, weight = ctx.adapter.sample(wi.copy(), b[start : start + CHUNK][:, u_cols])
        keep = ~protocol_failed(pdf, weight) & np.all(np.isfinite(wo), axis=1) & (wo[:, 2] > 0.0)
        wi_list.append(wi[keep])
        wo_list.append(wo[keep] / np.linalg.norm(wo[keep], axis=1, keepdims=True))
    return np.concatenate(wi_list), np.concatenate(wo_list)


def _mirror(w: np.ndarray) -> np.ndarray:
    """The mirror direction about the normal, ``(-x, -y, z)``."""
    return w * np.array([-1.0, -1.0, 1.0])


def run_reciprocity(ctx: CheckContext) -> CheckResult:
    """Compare ``f(wi', wo')`` with ``f(wo', wi')`` on stratified pairs including grazing ones.

    A pair violates when ``|f1 - f2| > rtol max(|f1|, |f2|) + abs_floor`` with the pair's floor
    ``max(floor_rel * s, FLOAT32_TINY)``, ``s = max(f(wi', m(wi')), f(wo', m(wo')))`` the lobe's
    peak scale of its two directions (``m`` the mirror direction; ``harness/checks/tolerance.py``).
    """
    t0 = time.perf_counter()
    rtol = float(ctx.options.get("reciprocity_rtol", DEFAULT_RTOL))
    floor_rel = float(ctx.options.get("reciprocity_floor", DEFAULT_FLOOR_REL))
    wi_all, wo_all = stratified_pairs(ctx, ctx.samples, ctx.seed)
    n = len(wi_all)
    f1, f2, scale = np.empty(n), np.empty(n), np.empty(n)
    for start in range(0, n, CHUNK):
        sl = slice(start, start + CHUNK)
        wi, wo = wi_all[sl], wo_all[sl]
        f1[sl] = ctx.adapter.eval(wi, wo)
        f2[sl] = ctx.adapter.eval(wo, wi)
        # The lobe's peak scale of each direction: f at its mirror direction (where a reflection lobe peaks).
        s_i = np.abs(ctx.adapter.eval(wi, _mirror(wi)))
        s_o = np.abs(ctx.adapter.eval(wo, _mirror(wo)))
        scale[sl] = np.fmax(np.where(np.isfinite(s_i), s_i, 0.0), np.where(np.isfinite(s_o), s_o, 0.0))
    wi_scale = np.abs(ctx.adapter.eval(ctx.wi_vector[None, :], _mirror(ctx.wi_vector[None, :])))[0]
    wi_peak = float(wi_scale) if np.isfinite(wi_scale) else 0.0
    floors = np.maximum(floor_rel * scale, FLOAT32_TINY)
    # Symmetric relative error against the larger magnitude, beyond the pair's floor.
    big = np.abs(f1) >= np.abs(f2)
    ref = np.where(big, f1, f2)
    other = np.where(big, f2, f1)
    err = floored_relative_error(other, ref, floors)
    raw = relative_error(other, ref)
    nonfinite = ~(np.isfinite(f1) & np.isfinite(f2))
    err = np.where(nonfinite, np.inf, err)
    bad = err > rtol
    checked = n
    violators = int(np.count_nonzero(bad))
    nonfinite_n = int(np.count_nonzero(nonfinite))
    floored = int(np.count_nonzero((raw > rtol) & ~bad))
    max_err = float(err.max()) if n else 0.0
    worst: dict[str, Any] = {}
    if n:
        i = int(np.argmax(err))
        worst = {
            "wi": vec_list(wi_all[i]),
            "wo": vec_list(wo_all[i]),
            "eval_wi_wo": float(f1[i]),
            "eval_wo_wi": float(f2[i]),
            "relative_error": float(err[i]),
            "abs_floor": float(floors[i]),
        }
    share = violators / checked if checked else 0.0
    passed = checked > 0 and violators == 0
    reason = ""
    if not passed:
        parts = [f"{violators} of {checked} pairs ({share:.3%}) have f(wi,wo) != f(wo,wi) beyond rtol {rtol:g} "
                 f"+ the floor {floor_rel:.3g} x lobe peak"]
        if nonfinite_n:
            parts.append(f"{nonfinite_n} pairs with NaN/Inf eval()")
        parts.append(f"max relative error {max_err:.3g}")
        reason = "; ".join(parts) if checked else "no pairs could be formed"
    cos_all = np.concatenate([wi_all[:, 2], wo_all[:, 2]]) if checked else np.array([1.0])
    finite_floors = floors if n else np.array([FLOAT32_TINY])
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
            # Absolute floor (harness/checks/tolerance.py): per pair max(floor_rel * s, FLOAT32_TINY).
            floor_rel=floor_rel,
            peak_value=wi_peak,
            abs_floor=float(max(floor_rel * wi_peak, FLOAT32_TINY)),
            peak_value_max=float(scale.max()) if n else 0.0,
            abs_floor_range=[float(finite_floors.min()), float(finite_floors.max())],
            floored_pairs=floored,
            max_relative_error_unfloored=float(raw.max()) if n else 0.0,
        ),
    )
