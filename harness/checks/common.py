"""Helpers shared by the checks: chunked sampling, bound pdf/eval functions, domains, directions."""

from __future__ import annotations

import concurrent.futures
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

import numpy as np

from bsdfcheck.reference_impl.geometry import spherical as spherical  # the checks' direction helper (re-export)

from ..domain import Domain, sphere_domain
from ..errors import AdapterError
from ..scipy_modules import load_scipy
from .base import CheckContext

Inputs = TypeVar("Inputs", bound=tuple)
Outputs = TypeVar("Outputs", bound=tuple)

CHUNK = 1 << 18
DEFAULT_GRID = (100, 50)


def reflection_charts_apply(ctx: CheckContext) -> bool:
    """Whether the lobe grid and the slope chart fit: ``wi`` above the horizon and no transmission.

    Both are built around the reflection lobe of a ``wi`` above the horizon (the mirror direction,
    the half vector of reflection); for ``wi`` below the horizon (two-sided or transmitting BSDFs)
    or an adapter that declares ``transmits`` every domain mode is the sphere grid, whose even
    ``n_z`` keeps the horizon a cell edge on both sides (docs/math.md 10).
    """
    from .transmission import below_horizon, transmits

    return not below_horizon(ctx.wi_vector) and not transmits(ctx.adapter)


def check_domain(ctx: CheckContext) -> Domain:
    """The chi2 default grid, or the lobe-adapted domain for narrow lobes (chosen from the material)."""
    from ..lobe_domain import maybe_lobe_domain

    n_phi, n_z = ctx.options.get("grid", DEFAULT_GRID)
    if not reflection_charts_apply(ctx):
        return sphere_domain(int(n_phi), int(n_z))
    return maybe_lobe_domain(ctx, sphere_domain(int(n_phi), int(n_z)))


#: Above this incidence angle (degrees) the automatic choice takes the slope chart: the horizon
#: cuts the lobe and the (phi, z) grids put that cut inside their cells.
GRAZING_DEG = 80.0
#: Above this anisotropy alpha_max / alpha_min the automatic choice takes the slope chart: the
#: ridge runs diagonally through (phi, z) cells.
MAX_GRID_ANISOTROPY = 20.0
DOMAIN_MODES = ("auto", "sphere", "lobe", "slope")


def chi2_domain(ctx: CheckContext) -> Domain:
    """The domain of chi2 and pdf-integral: the slope chart wherever the ``(phi, z)`` grids fail.

    Option ``domain``: ``auto`` (default), ``sphere``, ``lobe`` or ``slope``. ``auto`` takes the
    stretched-slope chart (:mod:`bsdfcheck.slope_domain`) for a material that declares its
    roughness when the lobe is anisotropic beyond :data:`MAX_GRID_ANISOTROPY` or ``theta_i``
    exceeds :data:`GRAZING_DEG`, and otherwise :func:`check_domain` (the default grid with the
    in-kernel histogram of the reference, or the lobe-adapted grid for narrow lobes). A material
    without declared roughness (an unknown external model) gets the default grid; so does
    ``cos theta_i`` below :data:`bsdfcheck.slope_domain.MIN_COS_THETA_I`, where the chart
    degenerates. The choice uses only the material and ``wi``, never the samples. For ``wi`` below
    the horizon or a transmitting adapter every mode is the sphere grid
    (:func:`reflection_charts_apply`).
    """
    from ..slope_domain import MIN_COS_THETA_I, lobe_axes, slope_domain

    mode = str(ctx.options.get("domain", "auto")).lower()
    if mode not in DOMAIN_MODES:
        mode = "auto"
    if mode == "sphere" or not reflection_charts_apply(ctx):
        n_phi, n_z = ctx.options.get("grid", DEFAULT_GRID)
        return sphere_domain(int(n_phi), int(n_z))
    if mode == "lobe":
        return check_domain(_with_options(ctx, lobe_domain="always"))
    axes = lobe_axes(ctx.material)
    wi = np.asarray(ctx.wi_vector, dtype=np.float64)
    if axes is None or wi[2] < MIN_COS_THETA_I:
        return check_domain(ctx)
    ax, ay, radial = axes
    if mode == "auto" and str(ctx.options.get("lobe_domain", "auto")).lower() == "auto":
        theta_i = float(np.degrees(np.arccos(min(max(wi[2], -1.0), 1.0))))
        if max(ax, ay) <= MAX_GRID_ANISOTROPY * min(ax, ay) and theta_i <= GRAZING_DEG:
            return check_domain(ctx)
    elif mode == "auto":
        return check_domain(ctx)  # the legacy option lobe_domain = never / always names a grid
    n_phi, n_s = ctx.options.get("slope_grid", (0, 0)) or (0, 0)
    kw = {"n_phi": int(n_phi), "n_s": int(n_s)} if n_phi and n_s else {}
    return slope_domain(wi, ax, ay, str(ctx.options.get("slope_radial", radial)), **kw)


def _with_options(ctx: CheckContext, **options) -> CheckContext:
    from dataclasses import replace

    return replace(ctx, options={**ctx.options, **options})


def rows_of(v: np.ndarray) -> Callable[[int], np.ndarray]:
    """``m -> `` a new ``(m, 3)`` array with ``v`` in every row, copied from a block filled once (grown as
    needed): the values of ``np.broadcast_to(v, (m, 3)).copy()`` at about a tenth of its cost (0.009 against
    0.093 s per 1e7 rows)."""
    block = np.empty((0, 3))

    def rows(m: int) -> np.ndarray:
        nonlocal block
        if len(block) < m:
            block = np.empty((m, 3))
            block[:] = v
        return block[:m].copy()

    return rows


def bound_pdf(ctx: CheckContext, wi: np.ndarray | None = None):
    """``wo -> pdf(wi, wo)`` through the adapter (``wo``: ``(N, 3)`` rows)."""
    rows = rows_of(ctx.wi_vector if wi is None else wi)

    def fn(wo: np.ndarray) -> np.ndarray:
        return ctx.adapter.pdf(rows(len(wo)), wo)

    return fn


def sample_dimension(ctx: CheckContext) -> int:
    """How many random numbers per sample the adapter takes (2, or 3 with a lobe-selection number)."""
    return int(getattr(ctx.adapter, "sample_dimension", 2))


def chunk_sizes(n: int, chunk: int) -> list[int]:
    """``n`` samples as chunks of ``chunk`` (the last one shorter): ``ceil(n / chunk)`` entries."""
    return [min(chunk, n - start) for start in range(0, n, chunk)]


def iter_samples(
    ctx: CheckContext, n: int, seed: int | None = None, wi: np.ndarray | None = None, chunk: int = CHUNK
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Yield ``(wi, u, wo, pdf, weight)`` chunks of ``n`` samples of :func:`draw_inputs`' stream from ``seed``,
    one batch after the other (the checks go through :func:`run_batches`; this is the plain loop, for
    scripts and tests).

    ``u`` has ``ctx.adapter.sample_dimension`` columns (2 or 3); ``(wo, pdf, weight)`` is the smooth
    view: delta samples are failed samples (``bsdfcheck.adapters.protocol.CheckedAdapter.sample``).
    Each chunk is reported to ``ctx.progress`` (when set) as it is drawn.
    """
    draw = draw_inputs(np.random.default_rng(ctx.seed if seed is None else seed), sample_dimension(ctx),
                       ctx.wi_vector if wi is None else wi)
    for start in range(0, n, chunk):
        m = min(chunk, n - start)
        w, u = draw(m)
        wo, pdf, weight = ctx.adapter.sample(w, u)
        if ctx.progress is not None:
            ctx.progress(m)
        yield w, u, wo, pdf, weight


def overlapped(adapter: Any, sizes: Sequence[int]) -> bool:
    """Whether :func:`run_batches` runs ``sizes`` with its helper thread: the adapter declares ``fresh_outputs``
    and there is more than one batch. Then a batch's inputs are drawn while the previous one's are in use, so a
    ``draw`` into reused buffers needs two sets of them."""
    return bool(adapter.fresh_outputs) and len(sizes) > 1


def run_batches(adapter: Any, sizes: Sequence[int], draw: Callable[[int], Inputs], call: Callable[[Inputs], Outputs],
                reduce: Callable[[Inputs, Outputs], None], progress: Callable[[int], None] | None = None, *,
                what: str = "sample()", thread: str = "bsdfcheck-batches",
                returned: Callable[[Outputs], tuple] | None = None) -> None:
    """For each batch size ``m`` of ``sizes``, in order: ``inputs = draw(m)``, ``outputs = call(inputs)``,
    ``reduce(inputs, outputs)``, then ``progress(m)``.

    ``call`` is where the adapter is called; ``draw`` (the random numbers) and ``reduce`` (binning,
    comparisons, sums) are the harness's. Where the adapter declares ``fresh_outputs`` (docs/adapters.md,
    "Optional declarations") and there is more than one batch, one helper thread (named ``thread``) draws
    the next batch and reduces the last one while this thread is in ``call`` (ctypes, a pipe and Dr.Jit
    release the GIL, and so do numpy's loops). The adapter is still called from this thread only, and
    ``draw`` and ``reduce`` run one after the other in batch order, as in the plain loop: the same random
    numbers, the same results. Errors of either side reach the caller.

    The declaration is checked where that is cheap: the arrays that ``call`` took from the adapter's
    ``what`` (``returned(outputs)``; default: every array of ``outputs``) may share no memory with this
    batch's inputs or with the previous batch's such arrays, which ``reduce`` may still be reading
    (:class:`~bsdfcheck.errors.AdapterError`).
    """
    if not overlapped(adapter, sizes):
        for m in sizes:
            inputs = draw(m)
            reduce(inputs, call(inputs))
            if progress is not None:
                progress(m)
        return
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix=thread) as helper:
        drawn = helper.submit(draw, sizes[0])
        reduced: tuple[concurrent.futures.Future[None], int] | None = None
        last: tuple = ()
        for k, m in enumerate(sizes):
            inputs = drawn.result()
            if k + 1 < len(sizes):
                drawn = helper.submit(draw, sizes[k + 1])
            outputs = call(inputs)
            fresh = outputs if returned is None else returned(outputs)
            check_fresh(adapter.name, what, fresh, last + tuple(inputs))
            if reduced is not None:
                _finish(reduced, progress)
            reduced = helper.submit(reduce, inputs, outputs), m
            last = fresh
        if reduced is not None:
            _finish(reduced, progress)


def _finish(reduced: tuple[concurrent.futures.Future[None], int], progress: Callable[[int], None] | None) -> None:
    """Wait for a batch's reduction (re-raising its error) and report its samples."""
    reduced[0].result()
    if progress is not None:
        progress(reduced[1])


def check_fresh(name: str, what: str, out: tuple, held: tuple) -> None:
    """The ``fresh_outputs`` declaration, checked where it can be cheaply (:func:`run_batches`): no array of
    ``out`` shares memory with an array of ``held`` (an adapter that reuses an output buffer would change
    what the helper thread is reading)."""
    arrays = [a for a in out if isinstance(a, np.ndarray)]
    if any(np.may_share_memory(a, b) for a in arrays for b in held if isinstance(b, np.ndarray)):
        raise AdapterError(f"adapter '{name}' declares fresh_outputs = True, but {what} returned arrays that "
                           "share memory with its inputs or with the previous batch's outputs (drop the "
                           "declaration, or return new arrays)")


def draw_inputs(rng: np.random.Generator, dim: int, wi: np.ndarray) -> Callable[[int], tuple[np.ndarray, np.ndarray]]:
    """``m -> (wi (m, 3), u (m, dim))``, new arrays each batch, for :func:`run_batches`: the checks' sample stream,
    ``u = rng.random((m, dim))`` batch after batch (``dim`` is the adapter's ``sample_dimension``, 2 or 3) and
    every row of ``wi`` the check's incident direction."""

    rows = rows_of(wi)

    def draw(m: int) -> tuple[np.ndarray, np.ndarray]:
        u = rng.random((m, dim))
        return rows(m), u

    return draw


def finite_rows(v: np.ndarray) -> np.ndarray:
    """``np.all(np.isfinite(v), axis=1)`` for ``(N, 3)`` directions, by columns (a reduction over an
    axis of length 3 costs ~7x the three column tests)."""
    return np.isfinite(v[:, 0]) & np.isfinite(v[:, 1]) & np.isfinite(v[:, 2])


def row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.sum(a * b, axis=-1)`` for ``(..., 3)`` vectors: ``(a_x b_x + a_y b_y) + a_z b_z``, numpy's own
    summation order over an axis of length 3 (bitwise its result; tests/checks/test_check_speed_paths.py), by
    components (a reduction over an axis of length 3 costs several times the three component products)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def row_norms(v: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(v, axis=-1)`` for ``(..., 3)`` vectors (``(N, 3)`` directions, ``(M, 4, 3)`` steps):
    ``sqrt((x^2 + y^2) + z^2)``, numpy's own summation order (bitwise its result;
    tests/checks/test_check_speed_paths.py), by components."""
    return np.sqrt(row_dots(v, v))


def zero_weight(weight: np.ndarray) -> np.ndarray:
    """``weight == 0`` per sample; for ``(N, C)`` weights: every channel is 0."""
    zero = weight == 0.0
    return zero if zero.ndim == 1 else np.all(zero, axis=1)


def failed_mask(wo: np.ndarray, pdf: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Failed samples as chi2 counts them: pdf <= 0 or non-finite, weight == 0, or non-finite wo."""
    return ~np.isfinite(pdf) | (pdf <= 0.0) | zero_weight(weight) | ~finite_rows(wo)


def protocol_failed(pdf: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Samples the adapter marked as failed (``pdf == 0`` or ``weight == 0``, the protocol's rule)."""
    return (pdf == 0.0) | zero_weight(weight)


def vec_list(v: np.ndarray) -> list[float]:
    """A direction as a plain list (for the worst-sample records)."""
    return [float(x) for x in np.asarray(v, dtype=np.float64).ravel()]


def alternative_domain(ctx: CheckContext, domain: Domain) -> Domain:
    """An independent domain to cross-check an integral: other cells, other nodes.

    For the slope chart: the chart at twice the resolution in both coordinates. For a grid: the
    slope chart where the material declares its roughness (and :func:`reflection_charts_apply`),
    else the default grid at twice the resolution.
    """
    from ..slope_domain import MIN_COS_THETA_I, SlopeDomain, lobe_axes, slope_domain

    wi = np.asarray(ctx.wi_vector, dtype=np.float64)
    if isinstance(domain, SlopeDomain):
        return slope_domain(wi, domain.ax, domain.ay, domain.radial, n_phi=2 * domain.n_phi,
                            n_s=2 * (len(domain.chart_edges) - 1), n_low=domain.n_low)
    axes = lobe_axes(ctx.material)
    if axes is not None and wi[2] >= MIN_COS_THETA_I and reflection_charts_apply(ctx):
        return slope_domain(wi, *axes)
    n_phi, n_z = ctx.options.get("grid", DEFAULT_GRID)
    return sphere_domain(2 * int(n_phi), 2 * int(n_z))


def mass_p_value(valid: int, n: int, total: float, err: float) -> float:
    """Two-sided binomial p of ``valid`` of ``n`` against the point of ``[total - err, total + err]``
    nearest to the observed fraction (``scipy.stats.binomtest``; docs/math.md 4)."""
    stats = load_scipy("stats")

    if n <= 0:
        return 1.0
    p0 = float(np.clip(np.clip(valid / n, total - err, total + err), 0.0, 1.0))
    if p0 in (0.0, 1.0):
        return 1.0 if valid == n * p0 else 0.0
    return float(stats.binomtest(int(valid), int(n), p0).pvalue)


def integrals_disagree(a_total: float, a_err: float, b_total: float, b_err: float, n: int) -> bool:
    """Whether two integrals of one pdf differ by more than their bounds plus one binomial sd.

    The sd term keeps a disagreement that sampling could not see anyway from overruling a verdict.
    """
    p = min(max(0.5 * (a_total + b_total), 0.0), 1.0)
    sd = float(np.sqrt(max(p * (1.0 - p), 1.0 / max(n, 1)) / max(n, 1)))
    return bool(not np.isfinite(a_total + b_total) or abs(a_total - b_total) > a_err + b_err + sd)


#: pdf evaluations the integrator of chi2 / pdf-integral may spend: at least this many, and
#: :data:`EVALUATIONS_PER_SAMPLE` per sample. A float32 pdf whose rounding pattern the integrator
#: would chase for minutes stops there and the result says so (inconclusive), not silently.
MIN_EVALUATIONS = 30_000_000
EVALUATIONS_PER_SAMPLE = 0.3


def evaluation_budget(ctx: CheckContext) -> int:
    """The integrator's evaluation budget for this check (option ``integration_max_evaluations``)."""
    value = ctx.options.get("integration_max_evaluations")
    if value is not None:
        return int(float(value))
    return int(max(MIN_EVALUATIONS, EVALUATIONS_PER_SAMPLE * ctx.samples))
