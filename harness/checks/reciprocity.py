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
from collections.abc import Callable
from typing import Any

import numpy as np

from ..results import CheckResult, ReciprocityDetails, Status
from ..scipy_modules import load_scipy
from .base import CheckContext
from .common import chunk_sizes, finite_rows, protocol_failed, row_norms, run_batches, sample_dimension, vec_list
from .tolerance import (
    DEFAULT_FLOOR_REL,
    FLOAT32_EPS,
    FLOAT32_TINY,
    adapter_precision,
    floored_relative_error,
    rounding_slack,
)
from .transmission import adjoint, describe_transport, ior, reciprocity_scales, refract_macro, transmits
from .weight import CONDITION_ULPS, detectable_share

DEFAULT_RTOL = 1e-4
CHUNK = 1 << 17
#: Rows per block of the stratified directions (their temporaries stay in cache).
BLOCK = 1 << 13
MIN_COS = 1e-6


def _cos_from(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """cos theta from two stratified coordinates: uniform where y < 0.5, log-uniform in [1e-6, 1] else."""
    log_uniform = np.exp(np.log(MIN_COS) * (1.0 - x))
    return np.where(y < 0.5, np.maximum(x, MIN_COS), log_uniform)


def _side(x: np.ndarray) -> np.ndarray:
    """A stratified hemisphere sign: -1 where ``x < 0.5``, +1 elsewhere."""
    return np.where(x < 0.5, -1.0, 1.0)


def _sobol_rows(sobol: Any, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The sampler's first ``n`` points as ``(first, rest)``: ``random(1)`` and then ``random(n - 1)``.

    The same points as ``sobol.random(n)`` (scipy continues the sequence where the last draw ended;
    tests/checks/test_check_speed_paths.py), without the copy of all ``n`` rows that scipy makes to put
    the first point in front of the others. Fewer than 2 points: ``random(n)`` and no rest.
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # n need not be a power of 2
        if n < 2:
            first = sobol.random(n)
            return first, first[:0]
        first = sobol.random(1)
        return first, sobol.random(n - 1)


def _row_block(points: tuple[np.ndarray, np.ndarray], lo: int, hi: int) -> np.ndarray:
    """Rows ``[lo, hi)`` of ``concatenate(points)`` (a view of ``rest`` unless the block holds the first row)."""
    first, rest = points
    if lo >= len(first):
        return rest[lo - len(first) : hi - len(first)]
    return np.concatenate([first[lo:hi], rest[: max(hi - len(first), 0)]])


#: One direction's Sobol columns ``(c, p, y)`` and the column of its hemisphere sign (``None``: none).
Target = tuple[np.ndarray, tuple[int, int, int], int | None]


def _directions_into(targets: list[Target], points: tuple[np.ndarray, np.ndarray], lo: int,
                     progress: Callable[[int], None] | None = None) -> None:
    """For each ``(out, (c, p, y), flip)`` of ``targets`` (outputs of the same length):
    ``out[k] = spherical(_cos_from(s[k, c], s[k, y]), 2 pi s[k, p])`` with the rows ``s = concatenate(points)[lo:]``,
    its z multiplied by ``_side(s[k, flip])`` (a hemisphere sign; ``None``: none), in blocks of :data:`BLOCK` rows;
    ``progress(m)`` after each block of ``m`` rows.

    Elementwise formulas on the same operands (the columns of ``s`` as strided views), written into
    the columns of ``out``: the same values as ``spherical`` on the whole columns at once
    (tests/checks/test_check_speed_paths.py). The targets share each block of rows (read once), and
    the blocks' temporaries stay in cache.
    """
    n = len(targets[0][0]) if targets else 0
    tmp = np.empty((3, min(BLOCK, n)))
    log_min = np.log(MIN_COS)
    for k in range(0, n, BLOCK):
        b = _row_block(points, lo + k, lo + min(k + BLOCK, n))
        t, lu, phi = tmp[:, : len(b)]
        for out, (c, p, y), flip in targets:
            o, x = out[k : k + len(b)], b[:, c]
            # _cos_from(x, b[:, y]) with its temporaries in place
            np.exp(np.multiply(log_min, np.subtract(1.0, x, out=lu), out=lu), out=lu)
            cos_theta = np.where(b[:, y] < 0.5, np.maximum(x, MIN_COS, out=t), lu)
            # spherical (reference_impl/geometry.py, docs/math.md 1) column by column into out
            np.multiply(cos_theta, cos_theta, out=t)
            sin_theta = np.sqrt(np.clip(np.subtract(1.0, t, out=t), 0.0, 1.0, out=t), out=t)
            np.multiply(2 * np.pi, b[:, p], out=phi)
            np.multiply(sin_theta, np.cos(phi, out=lu), out=o[:, 0])
            np.multiply(sin_theta, np.sin(phi, out=lu), out=o[:, 1])
            if flip is None:
                o[:, 2] = cos_theta
            else:
                np.multiply(cos_theta, _side(b[:, flip]), out=o[:, 2])
        if progress is not None:
            progress(len(b))


def _directions_kernel(mode: str, n: int) -> Any:
    """The OpenCL kernel of :func:`_directions_into` for a check of ``n`` pairs under option
    ``reciprocity_directions = mode`` (:func:`bsdfcheck.cell_directions.kernel_backend`), or ``None``: numpy."""
    from ..cell_directions import StratifiedDirections, kernel_backend

    if kernel_backend(n, mode) != "opencl":
        return None
    kernel = StratifiedDirections(MIN_COS)
    return kernel if kernel.backend == "opencl" else None


class PairSource:
    """The reciprocity pairs, block after block: half direction x direction and half from the adapter's sampler.

    A one-sided BSDF gets pairs of the upper hemisphere. A two-sided one also gets ``wi'`` below the
    horizon (``wo'`` on its side), and a transmitting one ``wi'`` and ``wo'`` on either side,
    independently stratified, and keeps sampled ``wo'`` of both hemispheres (docs/math.md 10).

    :attr:`sizes` are the blocks' rows of the Sobol sequence (:data:`CHUNK` each, the direction x
    direction half first); :meth:`draw` makes the next block from the next rows (the harness's part), and
    :meth:`pairs` turns it into pairs, sampling ``wo'`` for the sampled half (the adapter's part). A block's
    pairs are its rows' pairs of the whole-sequence form, bit for bit (tests/checks/test_check_speed_paths.py):
    memory stays that of a few blocks whatever the pair count.
    """

    def __init__(self, ctx: CheckContext, n: int, seed: int):
        qmc = load_scipy("stats.qmc")  # imported where used (start-up, docs/architecture.md)

        from .transmission import transmits, two_sided

        self.ctx = ctx
        self.trans = transmits(ctx.adapter)
        sides = self.trans or two_sided(ctx.adapter)
        self.sobol = qmc.Sobol(d=8 if sides else 6, scramble=True, seed=seed)
        self.n_a = n // 2
        n_b = n - self.n_a
        self.n_wi = n_b // 4  # these wi' (the first of the sampled half) are the check's wi
        self.side_i = 6 if sides else None
        # u for the sampler: the 2D sample from dimensions 2-3 and, for sample_dimension 3, the
        # lobe-selection number u[:, 0] from dimension 5 (unused by the sampled half otherwise).
        self.u_cols = [5, 2, 3] if sample_dimension(ctx) == 3 else [2, 3]
        # Every sampled wi' above the horizon (one-sided): sign(wi'_z) is 1 and the side test wo'_z > 0.
        self.upper = not sides and bool(ctx.wi_vector[2] > 0.0)
        self.sizes = chunk_sizes(self.n_a, CHUNK) + chunk_sizes(n_b, CHUNK)
        self._drawn = 0
        # The directions: numpy (_directions_into), or its OpenCL kernel (option reciprocity_directions;
        # bsdfcheck.cell_directions.StratifiedDirections), decided from the pair count alone.
        self.kernel = _directions_kernel(str(ctx.options.get("reciprocity_directions", "auto")).lower(), n)

    def draw(self, m: int) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The next block of ``m`` Sobol rows: ``(wi', wo', None)`` in the direction x direction half, else
        ``(wi', None, u)``, the sampler's input."""
        lo, self._drawn = self._drawn, self._drawn + m
        points = _sobol_rows(self.sobol, m) if lo == 0 else (np.empty((0, self.sobol.d)), self._random(m))
        wi = np.empty((m, 3))
        if lo < self.n_a:  # (the sizes split at n_a: a block is in one half)
            wo = np.empty((m, 3))
            self._directions([(wi, (0, 1, 4), self.side_i), (wo, (2, 3, 5), 7 if self.trans else self.side_i)],
                             points, 0)
            return wi, wo, None
        k = min(max(self.n_wi - (lo - self.n_a), 0), m)
        wi[:k] = self.ctx.wi_vector
        self._directions([(wi[k:], (0, 1, 4), self.side_i)], points, k)
        rows = _row_block(points, 0, m)
        u = np.empty((m, len(self.u_cols)))  # a C-ordered copy of the columns, as before
        for j, col in enumerate(self.u_cols):
            u[:, j] = rows[:, col]
        return wi, None, u

    def _directions(self, targets: list[Target], points: tuple[np.ndarray, np.ndarray], lo: int) -> None:
        """:func:`_directions_into` of the targets, in the kernel where :attr:`kernel` is set (its rows of the
        points as one C-ordered block)."""
        if self.kernel is None:
            _directions_into(targets, points, lo)
            return
        rows = np.ascontiguousarray(_row_block(points, lo, lo + len(targets[0][0])))
        for out, cols, flip in targets:
            self.kernel(rows, cols, flip, out)

    def _random(self, m: int) -> np.ndarray:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # m need not be a power of 2
            return self.sobol.random(m)

    def pairs(self, block: tuple[np.ndarray, np.ndarray | None, np.ndarray | None]) -> tuple[np.ndarray, np.ndarray]:
        """The block's ``(wi', wo')`` pairs: a sampled block keeps the samples that did not fail, with ``wo'``
        finite, on the side the BSDF scatters to, and normalized."""
        wi, wo, u = block
        if wo is not None:
            return wi, wo
        assert u is not None
        wo, pdf, weight = self.ctx.adapter.sample(wi.copy(), u)
        keep = ~protocol_failed(pdf, weight) & finite_rows(wo)
        if self.trans:
            keep &= wo[:, 2] != 0.0
        elif self.upper:
            keep &= wo[:, 2] > 0.0
        else:
            keep &= wo[:, 2] * np.sign(wi[:, 2]) > 0.0
        if not keep.all():
            index = np.flatnonzero(keep)  # the rows of the mask, gathered ~4x faster by take
            wi, wo = np.take(wi, index, axis=0), np.take(wo, index, axis=0)
        else:
            wo = wo.copy()  # normalized in place below, not the adapter's array
        norms = row_norms(wo)
        for k in range(3):  # wo / row_norms(wo)[:, None], column by column (the same quotients), in place
            np.divide(wo[:, k], norms, out=wo[:, k])
        return wi, wo


def stratified_pairs(ctx: CheckContext, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """All ``n`` (wi', wo') pairs of :class:`PairSource` (sampled ones that failed left out), concatenated."""
    source = PairSource(ctx, n, seed)
    got = [source.pairs(source.draw(m)) for m in source.sizes]
    if not got:
        return np.empty((0, 3)), np.empty((0, 3))
    return np.concatenate([g[0] for g in got]), np.concatenate([g[1] for g in got])


#: The mirror direction's factors per component, ``(-1, -1, 1)``.
MIRROR = np.array([-1.0, -1.0, 1.0])


def _mirror(w: np.ndarray, factors: np.ndarray | None = None) -> np.ndarray:
    """The mirror direction about the normal, ``(-x, -y, z)``: ``w * (-1, -1, 1)``, as one contiguous product
    of the flat rows with ``factors`` (:data:`MIRROR` repeated, at least ``w.size`` long; ``None``: made
    here): the same products, without the cost of a broadcast over rows of 3."""
    w = np.ascontiguousarray(w)
    if factors is None:
        factors = np.tile(MIRROR, len(w))
    return np.multiply(w.reshape(-1), factors[: w.size]).reshape(w.shape)


def _finite_magnitudes(v: np.ndarray) -> np.ndarray:
    """``|v|`` with non-finite values as 0 (a new array)."""
    s = np.abs(v)
    np.copyto(s, 0.0, where=~np.isfinite(s))
    return s


def _peak(ctx: CheckContext, w: np.ndarray, trans: bool, ext_ior: float, int_ior: float,
          factors: np.ndarray | None = None) -> np.ndarray:
    """The lobe's peak scale of each direction: ``|f|`` at its mirror direction (where a reflection
    lobe peaks) and, for a transmitting BSDF, the larger of that and ``|f|`` at its refracted
    direction (where a transmission lobe peaks); non-finite values count as 0. ``factors``: those of
    :func:`_mirror`."""
    s = _finite_magnitudes(ctx.adapter.eval(w, _mirror(w, factors)))
    if trans:
        t, _ok = refract_macro(w, ext_ior, int_ior)
        s = np.fmax(s, _finite_magnitudes(ctx.adapter.eval(w, t)))
    return s


def _pair_errors(f1: np.ndarray, f2: np.ndarray, floors: np.ndarray, err: np.ndarray, raw: np.ndarray) -> None:
    """``err, raw = relative_errors(other, ref, floors)`` in place, ``ref`` the larger of ``f1, f2`` in magnitude
    (``f1`` on ties) and ``other`` the smaller (harness/checks/tolerance.py).

    The same values from symmetric terms: ``|other - ref| = |f1 - f2|`` (IEEE subtraction is
    antisymmetric) and ``|ref| = max(|f1|, |f2|)`` where both are finite; a pair with a non-finite value
    is inf either way, and an equal pair is 0 without the test ``a == b`` (its difference is +0 and
    ``floors > 0``; tests/checks/test_check_speed_paths.py).
    """
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        diff = np.abs(np.subtract(f1, f2))
        denom = np.maximum(np.abs(f1), np.abs(f2))
        np.maximum(denom, 1e-300, out=denom)
        np.divide(diff, denom, out=raw)
        excess = np.subtract(diff, floors, out=diff)
        # where(excess > 0, excess / denom, 0) as fmax(excess, 0) / denom: the same bits (+0 / denom is +0,
        # fmax takes 0 for a NaN; denom is NaN or inf only for a non-finite pair, set to inf below)
        np.divide(np.fmax(excess, 0.0, out=excess), denom, out=err)
    bad = ~(np.isfinite(f1) & np.isfinite(f2))
    np.copyto(raw, np.inf, where=bad)
    np.copyto(err, np.inf, where=bad)


def _errors(f1: np.ndarray, f2: np.ndarray, scale: np.ndarray,
            floor_rel: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(err, raw, floors)`` of a block's pairs: the floored and the plain symmetric relative error
    (:func:`_pair_errors`) with the pairs' floors ``max(floor_rel * scale, FLOAT32_TINY)``."""
    floors = np.maximum(floor_rel * scale, FLOAT32_TINY)
    err, raw = np.empty(len(f1)), np.empty(len(f1))
    _pair_errors(f1, f2, floors, err, raw)
    return err, raw, floors


class _Tally:
    """The running counts, maxima, ranges and worst pair of :func:`run_reciprocity`, block after block
    (:meth:`add`, in block order: the worst pair is the first of the largest error, as one argmax over
    all pairs would give)."""

    def __init__(self, rtol: float):
        self.rtol = rtol
        self.checked = self.violators = self.nonfinite = self.floored = self.excused = 0
        self.max_slack = 0.0  # the largest rounding slack relative to |ref| (0: none compared)
        self.max_err = self.raw_max = self.peak_max = -np.inf
        self.floor_min, self.floor_max, self.min_cos = np.inf, -np.inf, np.inf
        self.worst: dict[str, Any] = {}

    def add(self, wi: np.ndarray, wo: np.ndarray, f1: np.ndarray, f2: np.ndarray, scale: np.ndarray, err: np.ndarray,
            raw: np.ndarray, floors: np.ndarray, slack: tuple[np.ndarray, np.ndarray] | None) -> None:
        """One block's pairs; ``slack``: the candidates' rows and rounding slack (float32 adapters), else None."""
        rtol = self.rtol
        nonfinite = ~(np.isfinite(f1) & np.isfinite(f2))
        pair_slack = np.zeros(len(err))
        if slack is not None and len(slack[0]):
            c, sl = slack
            pair_slack[c] = sl
            # ref / other (the larger / smaller magnitude, f1 on ties) only where the slack is compared
            g1, g2 = f1[c], f2[c]
            big = np.abs(g1) >= np.abs(g2)
            ref, other = np.where(big, g1, g2), np.where(big, g2, g1)
            err[c] = floored_relative_error(other, ref, floors[c], sl)
            self.excused += int(np.count_nonzero(err[c] <= rtol))  # beyond rtol + floor, within the slack
            with np.errstate(invalid="ignore", divide="ignore"):
                rel_slack = sl / np.abs(ref)
            self.max_slack = max(self.max_slack, float(np.max(np.where(np.isfinite(rel_slack), rel_slack, 0.0))))
        bad = err > rtol
        self.checked += len(err)
        self.violators += int(np.count_nonzero(bad))
        self.nonfinite += int(np.count_nonzero(nonfinite))
        self.floored += int(np.count_nonzero((raw > rtol) & ~bad))
        self.raw_max = max(self.raw_max, float(raw.max()))
        self.peak_max = max(self.peak_max, float(scale.max()))
        self.floor_min = min(self.floor_min, float(floors.min()))
        self.floor_max = max(self.floor_max, float(floors.max()))
        # the smallest cos theta of both columns (np.minimum: a NaN as one min over all pairs would give)
        self.min_cos = float(np.minimum(self.min_cos, np.minimum(wi[:, 2].min(), wo[:, 2].min())))
        i = int(np.argmax(err))
        if float(err[i]) > self.max_err:
            self.max_err = float(err[i])
            self.worst = {
                "wi": vec_list(wi[i]),
                "wo": vec_list(wo[i]),
                "eval_wi_wo": float(f1[i]),
                "eval_wo_wi": float(f2[i]),
                "relative_error": float(err[i]),
                "abs_floor": float(floors[i]),
                "precision_slack": float(pair_slack[i]),
            }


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
    source = PairSource(ctx, ctx.samples, ctx.seed)
    factors = np.tile(MIRROR, min(ctx.samples, CHUNK))  # those of _mirror for every block
    precision: tuple[str, str] | None = None
    fresh = ctx.adapter.fresh_outputs
    step32 = CONDITION_ULPS * FLOAT32_EPS  # the rounding step of a float32 adapter's slack

    def scaled(wi: np.ndarray, wo: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> tuple:
        """``(f1, f2, s1, s2)``: the values compared and the eta scales (1.0 when not transmitting)."""
        if not trans:
            return e1, e2, 1.0, 1.0
        # Generalized reciprocity with the indices of refraction (docs/math.md 10): 1 on one side.
        s1, s2 = reciprocity_scales(wi, wo, ext_ior, int_ior, is_adjoint)
        return e1 * s1, e2 * s2, s1, s2

    def compare(wi: np.ndarray, wo: np.ndarray, e1: np.ndarray, e2: np.ndarray, scale: np.ndarray) -> tuple:
        """``(f1, f2, s1, s2, err, raw, floors)`` of a block: its values, eta scales and errors."""
        f1, f2, s1, s2 = scaled(wi, wo, e1, e2)
        return (f1, f2, s1, s2, *_errors(f1, f2, scale, floor_rel))

    def call(block: tuple) -> tuple:
        # The adapter's part of a block (this thread): its pairs, f both ways, the peak scales; and for a
        # float32 adapter the rounding slack of the pairs beyond rtol + floor.
        nonlocal precision
        wi, wo = source.pairs(block)
        if not len(wi):
            return ()
        e1 = ctx.adapter.eval(wi, wo)
        if not fresh:  # an adapter may return every eval in one buffer: both are kept through the later calls
            e1 = e1.copy()
        e2 = ctx.adapter.eval(wo, wi)
        if not fresh:
            e2 = e2.copy()
        scale = np.fmax(_peak(ctx, wi, trans, ext_ior, int_ior, factors),
                        _peak(ctx, wo, trans, ext_ior, int_ior, factors))
        if precision is None:  # measured on the first block's values (as weight measures its first batch)
            precision = adapter_precision(ctx.adapter, e1, e2)
        if precision[0] != "float32":
            return wi, wo, e1, e2, scale, None, None  # compared in the reduction
        # Float32 adapters: the pairs beyond rtol + floor get the rounding slack of both evaluations
        # (docs/math.md 10, "Float32 rounding in reciprocity"); a non-finite pair is never excused.
        compared = compare(wi, wo, e1, e2, scale)
        f1, f2, s1, s2, err = compared[:5]
        c = np.flatnonzero((err > rtol) & np.isfinite(f1) & np.isfinite(f2))
        sc1, sc2 = (s1[c], s2[c]) if trans else (1.0, 1.0)
        slack = c, (sc1 * rounding_slack(ctx.adapter.eval, wi[c], wo[c], e1[c], step32)
                    + sc2 * rounding_slack(ctx.adapter.eval, wo[c], wi[c], e2[c], step32))
        return wi, wo, e1, e2, scale, slack, compared

    tally = _Tally(rtol)

    def reduce(_block: tuple, out: tuple) -> None:
        if out:
            wi, wo, e1, e2, scale, slack, compared = out
            f1, f2, _s1, _s2, err, raw, floors = compared or compare(wi, wo, e1, e2, scale)
            tally.add(wi, wo, f1, f2, scale, err, raw, floors, slack)

    # the pairs are the harness's arrays (drawn, or gathered from the samples); f both ways the adapter's
    run_batches(ctx.adapter, source.sizes, source.draw, call, reduce, ctx.progress, what="eval()",
                thread="bsdfcheck-reciprocity", returned=lambda out: out[2:4])
    wi_peak = float(_peak(ctx, ctx.wi_vector[None, :], trans, ext_ior, int_ior)[0])
    precision = precision or ("float64", "no pairs")
    step = step32 if precision[0] == "float32" else 0.0
    checked, violators, nonfinite_n, floored = tally.checked, tally.violators, tally.nonfinite, tally.floored
    excused, max_slack, worst = tally.excused, tally.max_slack, tally.worst
    n = checked
    max_err = tally.max_err if n else 0.0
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
            # the smallest cos theta of both columns (np.minimum: a NaN as concatenating them would give)
            "min_cos_theta_covered": tally.min_cos if checked else 1.0,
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
            peak_value_max=tally.peak_max if n else 0.0,
            abs_floor_range=[tally.floor_min, tally.floor_max] if n else [FLOAT32_TINY, FLOAT32_TINY],
            floored_pairs=floored,
            max_relative_error_unfloored=tally.raw_max if n else 0.0,
            precision=precision[0],
            precision_source=precision[1],
            condition_step=step,
            slack_pairs=excused,
            max_precision_slack=max_slack,
            extra={"transport": describe_transport(ctx)} if trans else {},
        ),
    )
