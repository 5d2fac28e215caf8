"""Reciprocity: ``eval(wi, wo) == eval(wo, wi)`` (docs/math.md 3-4; the conductor BRDF is symmetric).

For an adapter that declares ``transmits`` the generalized condition with the indices of refraction
(Veach 1997, section 5.2; docs/math.md 10): radiance ``f(wi, wo) / eta(wi)^2 == f(wo, wi) / eta(wo)^2``,
adjoint ``f(wi, wo) / eta(wo)^2 == f(wo, wi) / eta(wi)^2``, ``eta(w) = ext_ior`` above the surface
and ``int_ior`` below, with pairs on both sides of the surface.

Pairs are stratified (a scrambled Sobol sequence, ``scipy.stats.qmc``) and cover grazing angles:
half the pairs take both directions from the hemisphere with ``cos theta`` half uniform and half
log-uniform in [1e-6, 1]; the other half take ``wi'`` the same way (a quarter of them at the
check's ``wi``) and ``wo'`` from the adapter's own sampler, so that narrow lobes, where ``f`` is
large, are covered too. Deterministic tolerance check; options ``reciprocity_rtol`` (default 1e-4)
and ``reciprocity_floor`` (the absolute floor relative to the lobe's peak, default float32's
epsilon 2^-23: float32 underflow such as 9e-42 against 0 is not a violation; see
``harness/checks/tolerance.py``). For a float32 adapter (declared or measured) a pair beyond
``rtol`` + floor is also allowed the rounding slack of both evaluations: how much each value moves
when the six input components move by their float32 rounding (docs/math.md 10, "Float32 rounding
in reciprocity"; large only where ``f`` is ill-conditioned, e.g. near the critical angle).
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np

from ..results import CheckResult, ReciprocityDetails, Status
from .base import CheckContext
from .common import finite_rows, protocol_failed, row_norms, sample_dimension, spherical, vec_list
from .tolerance import (
    DEFAULT_FLOOR_REL,
    FLOAT32_EPS,
    FLOAT32_TINY,
    adapter_precision,
    floored_relative_error,
    relative_errors,
    rounding_slack,
)
from .transmission import adjoint, describe_transport, ior, reciprocity_scales, refract_macro, transmits
from .weight import CONDITION_ULPS, detectable_share

DEFAULT_RTOL = 1e-4
CHUNK = 1 << 17
#: Rows per block of the stratified directions (their temporaries stay in cache).
BLOCK = 1 << 14
MIN_COS = 1e-6


def _cos_from(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """cos theta from two stratified coordinates: uniform where y < 0.5, log-uniform in [1e-6, 1] else."""
    log_uniform = np.exp(np.log(MIN_COS) * (1.0 - x))
    return np.where(y < 0.5, np.maximum(x, MIN_COS), log_uniform)


def _side(x: np.ndarray) -> np.ndarray:
    """A stratified hemisphere sign: -1 where ``x < 0.5``, +1 elsewhere."""
    return np.where(x < 0.5, -1.0, 1.0)


def _directions_into(out: np.ndarray, s: np.ndarray, cols: tuple[int, int, int], flip: np.ndarray | None) -> None:
    """``out[k] = spherical(_cos_from(s[k, c], s[k, y]), 2 pi s[k, p])`` for ``cols = (c, p, y)``, its z
    multiplied by ``flip[k]`` (a hemisphere sign; ``None``: none), in blocks of :data:`BLOCK` rows.

    Elementwise formulas on the same operands (the columns of ``s`` as strided views, as before), so
    the same values as on the whole columns at once; the blocks' temporaries stay in cache.
    """
    c, p, y = cols
    for k in range(0, len(s), BLOCK):
        b = s[k : k + BLOCK]
        w = spherical(_cos_from(b[:, c], b[:, y]), 2 * np.pi * b[:, p])
        if flip is not None:
            w[:, 2] *= flip[k : k + BLOCK]
        out[k : k + len(b)] = w


def stratified_pairs(ctx: CheckContext, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` (wi', wo') pairs, half direction x direction and half from the adapter's sampler.

    A one-sided BSDF gets pairs of the upper hemisphere. A two-sided one also gets ``wi'`` below the
    horizon (``wo'`` on its side), and a transmitting one ``wi'`` and ``wo'`` on either side,
    independently stratified, and keeps sampled ``wo'`` of both hemispheres (docs/math.md 10).
    The pairs are written in place into two ``(n, 3)`` arrays (the returned leading rows), block by
    block: the same values as computing each half whole and concatenating.
    """
    from scipy.stats import qmc  # imported where used (start-up, docs/architecture.md)

    from .transmission import transmits, two_sided

    trans = transmits(ctx.adapter)
    sides = trans or two_sided(ctx.adapter)
    sobol = qmc.Sobol(d=8 if sides else 6, scramble=True, seed=seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # n need not be a power of 2
        s = sobol.random(n)
    n_a = n // 2
    wi_all, wo_all = np.empty((n, 3)), np.empty((n, 3))
    a, b = s[:n_a], s[n_a:]
    n_wi = len(b) // 4  # these wi' are the check's wi
    side_i = _side(a[:, 6]) if sides else None
    _directions_into(wi_all[:n_a], a, (0, 1, 4), side_i)
    _directions_into(wo_all[:n_a], a, (2, 3, 5), _side(a[:, 7]) if trans else side_i)
    b_wi = np.empty((len(b), 3))
    b_wi[:n_wi] = ctx.wi_vector
    _directions_into(b_wi[n_wi:], b[n_wi:], (0, 1, 4), _side(b[n_wi:, 6]) if sides else None)
    # u for the sampler: the 2D sample from dimensions 2-3 and, for sample_dimension 3, the
    # lobe-selection number u[:, 0] from dimension 5 (unused by the sampled half otherwise).
    dim = sample_dimension(ctx)
    u_all = b[:, [5, 2, 3]] if dim == 3 else b[:, 2:4]
    pos = n_a
    for start in range(0, len(b), CHUNK):
        wi = b_wi[start : start + CHUNK]
        wo, pdf, weight = ctx.adapter.sample(wi.copy(), u_all[start : start + CHUNK].copy())
        if ctx.progress is not None:
            ctx.progress(len(wi))
        keep = ~protocol_failed(pdf, weight) & finite_rows(wo)
        keep &= (wo[:, 2] != 0.0) if trans else (wo[:, 2] * np.sign(wi[:, 2]) > 0.0)
        if not keep.all():
            wi, wo = wi[keep], wo[keep]
        m = len(wi)
        wi_all[pos : pos + m] = wi
        norms = row_norms(wo)
        for k in range(3):  # wo / row_norms(wo)[:, None], column by column (the same quotients)
            np.divide(wo[:, k], norms, out=wo_all[pos : pos + m, k])
        pos += m
    return wi_all[:pos], wo_all[:pos]


def _mirror(w: np.ndarray) -> np.ndarray:
    """The mirror direction about the normal, ``(-x, -y, z)``: ``w * (-1, -1, 1)``, column by column
    (the same products; a broadcast over rows of 3 costs several times the three column products)."""
    out = np.empty(np.shape(w))
    np.multiply(w[:, 0], -1.0, out=out[:, 0])
    np.multiply(w[:, 1], -1.0, out=out[:, 1])
    np.multiply(w[:, 2], 1.0, out=out[:, 2])
    return out


def _peak(ctx: CheckContext, w: np.ndarray, trans: bool, ext_ior: float, int_ior: float) -> np.ndarray:
    """The lobe's peak scale of each direction: ``|f|`` at its mirror direction (where a reflection
    lobe peaks) and, for a transmitting BSDF, the larger of that and ``|f|`` at its refracted
    direction (where a transmission lobe peaks); non-finite values count as 0."""
    s = np.abs(ctx.adapter.eval(w, _mirror(w)))
    s = np.where(np.isfinite(s), s, 0.0)
    if trans:
        t, _ok = refract_macro(w, ext_ior, int_ior)
        st = np.abs(ctx.adapter.eval(w, t))
        s = np.fmax(s, np.where(np.isfinite(st), st, 0.0))
    return s


def run_reciprocity(ctx: CheckContext) -> CheckResult:
    """Compare ``f(wi', wo')`` with ``f(wo', wi')`` on stratified pairs including grazing ones.

    A pair violates when ``|f1 - f2| > rtol max(|f1|, |f2|) + abs_floor`` with the pair's floor
    ``max(floor_rel * s, FLOAT32_TINY)``, ``s = max(f(wi', m(wi')), f(wo', m(wo')))`` the lobe's
    peak scale of its two directions (``m`` the mirror direction; ``harness/checks/tolerance.py``),
    plus, for a float32 adapter, ``slack = s1 R(f, wi', wo') + s2 R(f, wo', wi')`` with ``R`` the
    :func:`~bsdfcheck.checks.tolerance.rounding_slack` at ``CONDITION_ULPS`` float32 epsilons and
    ``s1, s2`` the eta scales (docs/math.md 10).
    """
    t0 = time.perf_counter()
    rtol = float(ctx.options.get("reciprocity_rtol", DEFAULT_RTOL))
    floor_rel = float(ctx.options.get("reciprocity_floor", DEFAULT_FLOOR_REL))
    trans = transmits(ctx.adapter)
    # Indices only for a transmitting BSDF (a conductor's material may name its own complex `eta`).
    ext_ior, int_ior = ior(ctx) if trans else (1.0, 1.0)
    is_adjoint = adjoint(ctx) if trans else False
    wi_all, wo_all = stratified_pairs(ctx, ctx.samples, ctx.seed)
    n = len(wi_all)
    e1, e2, scale = np.empty(n), np.empty(n), np.empty(n)
    s1, s2 = np.ones(n), np.ones(n)
    for start in range(0, n, CHUNK):
        sl = slice(start, start + CHUNK)
        wi, wo = wi_all[sl], wo_all[sl]
        e1[sl] = ctx.adapter.eval(wi, wo)
        e2[sl] = ctx.adapter.eval(wo, wi)
        if trans:
            # Generalized reciprocity with the indices of refraction (docs/math.md 10): 1 on one side.
            s1[sl], s2[sl] = reciprocity_scales(wi, wo, ext_ior, int_ior, is_adjoint)
        scale[sl] = np.fmax(_peak(ctx, wi, trans, ext_ior, int_ior), _peak(ctx, wo, trans, ext_ior, int_ior))
    f1, f2 = (e1 * s1, e2 * s2) if trans else (e1, e2)  # s1 = s2 = 1 on one side: the same values
    wi_peak = float(_peak(ctx, ctx.wi_vector[None, :], trans, ext_ior, int_ior)[0])
    floors = np.maximum(floor_rel * scale, FLOAT32_TINY)
    # Symmetric relative error against the larger magnitude, beyond the pair's floor.
    big = np.abs(f1) >= np.abs(f2)
    ref = np.where(big, f1, f2)
    other = np.where(big, f2, f1)
    err, raw = relative_errors(other, ref, floors)
    nonfinite = ~(np.isfinite(f1) & np.isfinite(f2))
    err = np.where(nonfinite, np.inf, err)
    # Float32 adapters: the pairs beyond rtol + floor get the rounding slack of both evaluations
    # (docs/math.md 10, "Float32 rounding in reciprocity"); a non-finite pair is never excused.
    precision = adapter_precision(ctx.adapter, e1, e2) if n else ("float64", "no pairs")
    step = CONDITION_ULPS * FLOAT32_EPS if precision[0] == "float32" else 0.0
    slack = np.zeros(n)
    candidates = np.flatnonzero((err > rtol) & ~nonfinite) if step else np.zeros(0, dtype=np.intp)
    for start in range(0, len(candidates), CHUNK):
        c = candidates[start : start + CHUNK]
        wi, wo = wi_all[c], wo_all[c]
        slack[c] = (s1[c] * rounding_slack(ctx.adapter.eval, wi, wo, e1[c], step)
                    + s2[c] * rounding_slack(ctx.adapter.eval, wo, wi, e2[c], step))
    if len(candidates):
        err[candidates] = floored_relative_error(other[candidates], ref[candidates], floors[candidates],
                                                 slack[candidates])
    bad = err > rtol
    checked = n
    violators = int(np.count_nonzero(bad))
    nonfinite_n = int(np.count_nonzero(nonfinite))
    floored = int(np.count_nonzero((raw > rtol) & ~bad))
    excused = int(np.count_nonzero(~bad[candidates]))  # beyond rtol + floor, within the rounding slack
    with np.errstate(invalid="ignore", divide="ignore"):
        rel_slack = slack[candidates] / np.abs(ref[candidates])
    max_slack = float(np.max(np.where(np.isfinite(rel_slack), rel_slack, 0.0))) if len(candidates) else 0.0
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
            "precision_slack": float(slack[i]),
        }
    share = violators / checked if checked else 0.0
    passed = checked > 0 and violators == 0
    reason = ""
    if not passed:
        rule = "f(wi,wo) != f(wo,wi)"
        if trans:
            rule = ("f(wi,wo) / eta(wo)^2 != f(wo,wi) / eta(wi)^2 (adjoint)" if is_adjoint
                    else "f(wi,wo) / eta(wi)^2 != f(wo,wi) / eta(wo)^2 (radiance)")
            rule += f" with ext_ior {ext_ior:g}, int_ior {int_ior:g}"
        parts = [f"{violators} of {checked} pairs ({share:.3%}) have {rule} beyond rtol {rtol:g} "
                 f"+ the floor {floor_rel:.3g} x lobe peak" + (" + float32 rounding slack" if step else "")]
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
            precision=precision[0],
            precision_source=precision[1],
            condition_step=step,
            slack_pairs=excused,
            max_precision_slack=max_slack,
            extra={"transport": describe_transport(ctx)} if trans else {},
        ),
    )
