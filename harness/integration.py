"""Per-cell integration of a pdf with an error bound that tightens with the sample count.

Expected counts are ``N`` times the integral of ``pdf(wi, .)`` over each cell. An integration error
``delta_c`` in cell ``c`` moves Pearson's statistic by about ``(N delta_c)^2 / E_c``
(docs/math.md 5), so the tolerance of each cell is chosen such that the sum of those terms stays
below ``tau`` (default 0.1, against a statistic whose standard deviation is ``sqrt(2 dof)``).

The integrator is globally adaptive and vectorized over all cells. A domain hands it rectangles
in its own integration coordinates (:meth:`bsdfcheck.domain.Domain.integration_regions`: ``(phi, s)``
with ``z = +-(1 - s^2)`` for the sphere grids, which keeps the integrand smooth at the poles; the
stretched-slope chart for :class:`bsdfcheck.slope_domain.SlopeDomain`) and maps nodes to directions
with the measure ``d omega / (du dv)`` (:meth:`~bsdfcheck.domain.Domain.points`). A region is
integrated by a tensor Gauss-Legendre rule (nodes from ``numpy.polynomial.legendre.leggauss``) on
the whole region and on its four quarters; the difference bounds the error of the coarse rule and
is kept as the (conservative) error of the finer one. While the bound on the shift of the
statistic exceeds ``tau``, the regions of the cells contributing most are split and evaluated
again (globally adaptive cubature in the manner of Genz & Malik 1980).

A pdf computed in low precision (a float32 renderer) has rounding noise that no refinement
removes: the error estimate of a region then stops shrinking when it is split (a smooth integrand
shrinks it by about ``4^order``, a jump by 2, noise not at all). Such regions are *noise-limited*:
they are not refined further, and their error estimate (the noise of the coarse rule, larger than
that of the value kept) stays in the bound; the noise of different regions is independent and
adds in quadrature within a cell. The result says how much of the bound is noise, so a
check can tell "the harness could not reach its accuracy" from "the BSDF is wrong".
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.legendre import leggauss

from .domain import Domain

PdfFn = Callable[[np.ndarray], np.ndarray]
#: Optional fast path: regions ``(R, 5)`` and the rule's order -> the rule's value per region (the
#: same tensor Gauss-Legendre sums :class:`_Evaluator` computes, e.g. in an OpenCL kernel), or
#: ``None`` when it cannot (the numpy path then takes over).
RegionFn = Callable[[np.ndarray, int], "np.ndarray | None"]


@dataclass
class CellIntegrals:
    """Integrals of a pdf over the cells of a domain.

    Attributes
    ----------
    values : ndarray
        Integral per spatial cell (a probability).
    errors : ndarray
        Error estimate per cell (absolute, in probability).
    evaluations : int
        Number of pdf evaluations spent.
    converged : bool
        Whether the final bound (:meth:`chi2_bound` at the ``n_samples`` it was run for) is finite
        and at most ``tau``; computed once from the final values, never assumed.
    max_level : int
        Deepest subdivision level that was used.
    bound : float
        The final bound on the shift of Pearson's statistic at ``n_samples``.
    tau : float
        The target the bound was held to.
    noise_errors : ndarray or None
        Part of ``errors`` in noise-limited regions (pdf rounding noise), per cell.
    stop_reason : str
        ``tolerance`` (bound <= tau), ``max_level``, ``max_evaluations``, ``non-finite pdf``,
        ``noise floor`` (only noise-limited regions were left) or ``no refinable error``.
    runtime_s : float
        Wall time spent.
    """

    values: np.ndarray
    errors: np.ndarray
    evaluations: int
    converged: bool
    max_level: int
    bound: float = float("nan")
    tau: float = float("nan")
    noise_errors: np.ndarray | None = None
    stop_reason: str = ""
    runtime_s: float = 0.0

    @property
    def total(self) -> float:
        """Integral of the pdf over the whole domain."""
        return float(np.sum(self.values))

    @property
    def total_error(self) -> float:
        """Bound on the error of :attr:`total` (sum of cell bounds)."""
        return float(np.sum(self.errors))

    @property
    def noise_error(self) -> float:
        """Part of :attr:`total_error` in noise-limited regions."""
        return 0.0 if self.noise_errors is None else float(np.sum(self.noise_errors))

    def chi2_bound(self, n_samples: int) -> float:
        """Bound on how far integration error can move Pearson's statistic at ``n_samples``.

        ``sum_c (N err_c)^2 / max(E_c, 1)`` over the spatial cells plus the absorbed cell, whose
        expected probability ``1 - total`` carries the summed error.
        """
        return _contributions(self.values, self.errors, float(n_samples))[1]

    def noise_chi2_bound(self, n_samples: int) -> float:
        """The share of :meth:`chi2_bound` that comes from noise-limited regions."""
        if self.noise_errors is None:
            return 0.0
        return _contributions(self.values, self.noise_errors, float(n_samples))[1]

    def summary(self, n_samples: int) -> dict:
        """Plain-data figures for result details."""
        return {
            "integration_converged": bool(self.converged),
            "integration_bound": float(self.chi2_bound(n_samples)),
            "integration_noise_bound": float(self.noise_chi2_bound(n_samples)),
            "integration_noise_error": self.noise_error,
            "integration_stop_reason": self.stop_reason,
            "integration_max_level": int(self.max_level),
            "integration_evaluations": int(self.evaluations),
        }


@functools.lru_cache(maxsize=8)
def _gl_rule(order: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on [0, 1] (computed once per order; read-only arrays)."""
    x, w = leggauss(order)
    # Map to [0, 1].
    x, w = 0.5 * (x + 1.0), 0.5 * w
    x.setflags(write=False)
    w.setflags(write=False)
    return x, w


def _quarters(regions: np.ndarray) -> np.ndarray:
    """Split each region into 4 quarters; result shape (R, 4, 5)."""
    p0, p1, s0, s1, hemi = regions.T
    pm, sm = 0.5 * (p0 + p1), 0.5 * (s0 + s1)
    return np.stack(
        [
            np.stack([p0, pm, s0, sm, hemi], -1),
            np.stack([pm, p1, s0, sm, hemi], -1),
            np.stack([p0, pm, sm, s1, hemi], -1),
            np.stack([pm, p1, sm, s1, hemi], -1),
        ],
        axis=1,
    )


def _rule_on(regions: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nodes ``(u, v)``, tags and weights (``du dv`` only) of the tensor rule per region, ``(R, order^2)``."""
    x, w = _gl_rule(order)
    u0, u1, v0, v1, tag = regions.T
    du = (u1 - u0)[:, None]
    dv = (v1 - v0)[:, None]
    ux = (u0[:, None] + du * x[None, :])[:, :, None].repeat(order, axis=2)
    vx = (v0[:, None] + dv * x[None, :])[:, None, :].repeat(order, axis=1)
    ww = (w[:, None] * w[None, :])[None] * (du * dv)[:, :, None]
    r = len(regions)
    tags = np.broadcast_to(tag[:, None, None], ux.shape)
    return ux.reshape(r, -1), vx.reshape(r, -1), tags.reshape(r, -1), ww.reshape(r, -1)


class _Evaluator:
    """Evaluates the pdf on the nodes of many regions, in bounded batches."""

    def __init__(self, pdf_fn: PdfFn, domain: Domain, order: int, batch_points: int,
                 region_fn: RegionFn | None = None):
        self.pdf_fn = pdf_fn
        self.domain = domain
        self.order = order
        self.batch_points = batch_points
        self.region_fn = region_fn
        self.evaluations = 0

    def integrate(self, regions: np.ndarray) -> np.ndarray:
        per = self.order**2
        if self.region_fn is not None:
            fast = self.region_fn(regions, self.order)
            if fast is not None:
                self.evaluations += per * len(regions)
                return np.asarray(fast, dtype=np.float64).reshape(len(regions))
            self.region_fn = None  # not available: numpy from now on
        self.evaluations += per * len(regions)
        return rule_sums(self.pdf_fn, self.domain, regions, self.order, self.batch_points)


def rule_sums(pdf_fn: PdfFn, domain: Domain, regions: np.ndarray, order: int, batch_points: int) -> np.ndarray:
    """The tensor Gauss-Legendre rule of ``pdf_fn`` per region, ``pdf_fn`` called on at most
    ``batch_points`` nodes at a time (whole regions): the numpy path of :func:`integrate_cells`.

    Each region's value is the sum over its own nodes only, so it does not depend on the batches or
    on the other regions of the call (a :data:`RegionFn` may hand this a subset of its regions).
    """
    per = order**2
    out = np.empty(len(regions))
    step = max(1, batch_points // per)
    tensor = type(domain).points is Domain.points  # the (phi, s) grids: nodes by axis
    for start in range(0, len(regions), step):
        part = regions[start : start + step]
        if tensor:
            wo, jac, ww = _tensor_points(domain, part, order)
        else:
            ux, vx, tags, ww = _rule_on(part, order)
            wo, jac = domain.points(ux.ravel(), vx.ravel(), tags.ravel())
        vals = np.asarray(pdf_fn(wo), dtype=np.float64).reshape(jac.shape)
        with np.errstate(invalid="ignore", over="ignore"):
            # A zero measure (a degenerate node) contributes nothing, whatever the pdf says there.
            vals = np.where(jac > 0.0, vals * jac, 0.0).reshape(ww.shape)
        out[start : start + step] = np.sum(vals * ww, axis=1)
    return out


def _tensor_points(domain: Domain, regions: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_rule_on` and :meth:`Domain.points` of the ``(phi, s)`` grids, axis by axis.

    The tensor rule's nodes of a region take ``order`` values along each axis, and the point of
    node ``(i, j)`` is ``(s_j cos u_i, s_j sin u_i, z_j)`` with ``z_j = tag (1 - v_j^2)``: the
    cosines, sines, ``z`` and ``s`` are computed once per axis value and repeated out to the nodes
    (the same operations on the same operands, so the same values as :meth:`Domain.points` on every
    node; tests/checks/test_check_speed_paths.py). Flat arrays throughout: numpy's broadcasting over axes of
    length ``order`` costs ~10x a flat operation. Returns the world directions ``(R order^2, 3)``,
    the measure ``2 v`` and the weights ``du dv``, both ``(R, order^2)``.
    """
    x, w = _gl_rule(order)
    r = len(regions)
    u0, u1, v0, v1, tag = regions.T
    du = (u1 - u0)[:, None]
    dv = (v1 - v0)[:, None]
    uu = u0[:, None] + du * x[None, :]  # (R, order): the u of node (i, .)
    vv = v0[:, None] + dv * x[None, :]  # (R, order): the v of node (., j)
    ww = ((w[:, None] * w[None, :])[None] * (du * dv)[:, :, None]).reshape(r, -1)
    z, s_v = Domain.chart_z(vv, tag[:, None])  # Domain.points, per v
    s = np.tile(s_v, (1, order)).ravel()  # node (i, j): s_j
    x = s * np.repeat(np.cos(uu).ravel(), order)  # node (i, j): u_i
    y = s * np.repeat(np.sin(uu).ravel(), order)
    return Domain.local_points(domain, x, y, np.tile(z, (1, order)).ravel()), np.tile(2.0 * vv, (1, order)), ww


def _contributions(values, errors, n: float) -> tuple[np.ndarray, float]:
    """Per-cell share of the chi2 shift bound and the absorbed cell's term (see CellIntegrals)."""
    expected = np.maximum(n * values, 1.0)
    per_cell = (n * errors) ** 2 / expected
    absorbed = max(n * (1.0 - float(values.sum())), 1.0)
    total_err = float(errors.sum())
    # Share of the absorbed term attributed to each cell, proportional to its error.
    per_cell = per_cell + (n * n * total_err / absorbed) * errors
    return per_cell, float(per_cell.sum())




def _cell_errors(owner: np.ndarray, err: np.ndarray, noisy: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell error: region errors add up, except rounding noise of different regions, which is
    independent and adds in quadrature. Returns ``(total, noise part)``."""
    smooth = np.bincount(owner[~noisy], weights=err[~noisy], minlength=k)
    noise = np.sqrt(np.bincount(owner[noisy], weights=err[noisy] ** 2, minlength=k))
    return smooth + noise, noise


#: A region whose error estimate, after a split, is at least this share of its parent's (per
#: child) did not improve: smooth integrands give about 4^-order, a jump 1/2, rounding noise 1.
STALL_RATIO = 0.7
#: Consecutive non-improving splits after which a region counts as noise-limited.
STALL_LEVELS = 2
#: Noise-limited only while the region's error is below this share of its value: rounding noise
#: is small relative to the pdf; a larger non-shrinking error is under-resolution, refined on.
NOISE_MAX_RELATIVE = 0.05
#: Default budget of pdf evaluations (deterministic, unlike a time limit).
MAX_EVALUATIONS = 200_000_000
#: Seconds after which a running integration reports what it is doing on stderr, and then every
#: this many seconds.
NOTIFY_AFTER_S = 10.0


def integrate_cells(
    pdf_fn: PdfFn,
    domain: Domain,
    n_samples: int,
    tau: float = 0.1,
    order: int = 4,
    max_level: int = 12,
    batch_points: int = 1 << 19,
    max_evaluations: int = MAX_EVALUATIONS,
    label: str = "",
    notify_after_s: float | None = NOTIFY_AFTER_S,
    region_fn: RegionFn | None = None,
) -> CellIntegrals:
    """Integrate ``pdf_fn`` over every cell of ``domain`` to the accuracy ``n_samples`` needs.

    Globally adaptive: after each round the bound ``sum_c (N err_c)^2 / E_c`` (plus the absorbed
    cell's term) is computed from the current estimates; while it exceeds ``tau``, the regions of
    the cells that contribute most are split in four and integrated again. Regions whose error
    stopped shrinking under splitting at a small relative size are noise-limited and kept as they
    are (see the module docstring). ``converged`` is computed from the final bound.

    Parameters
    ----------
    pdf_fn : callable
        Maps unit directions ``(M, 3)`` to pdf values ``(M,)`` (the incident direction is bound).
    domain : Domain
        The cells.
    n_samples : int
        Sample count of the test: the tolerance tightens as it grows.
    tau : float
        Allowed shift of Pearson's statistic by integration error (sum over cells).
    order : int
        Gauss-Legendre points per dimension of the basic rule.
    max_level : int
        Deepest subdivision (each level halves a region along both axes).
    batch_points : int
        Largest number of directions passed to ``pdf_fn`` at once.
    max_evaluations : int
        Budget of pdf evaluations; refinement stops (not converged) when the next level would
        exceed it.
    label : str
        What is being integrated, for the progress lines on stderr.
    notify_after_s : float or None
        Report progress on stderr once the integration has run this long (None: never).
    region_fn : callable or None
        Fast path for the rule's sums on whole regions (:data:`RegionFn`, e.g. the reference
        adapter's OpenCL kernel): the same nodes, weights and pdf, so the refinement and the error
        bound are computed exactly as on the numpy path; ``None`` (or a call returning ``None``):
        ``pdf_fn`` on the nodes.

    Returns
    -------
    CellIntegrals
    """
    import sys
    import time

    t0 = time.perf_counter()
    next_note = None if notify_after_s is None else t0 + float(notify_after_s)
    ev = _Evaluator(pdf_fn, domain, order, batch_points, region_fn)
    k = domain.n_cells
    n = float(n_samples)

    # The active regions: each with its coarse value, the values of its quarters, the error of
    # the finer rule, its depth and how many splits in a row did not shrink its error.
    regions, owner = domain.integration_regions()
    coarse = ev.integrate(regions)
    qvals = ev.integrate(_quarters(regions).reshape(-1, 5)).reshape(-1, 4)
    depth = np.zeros(len(regions), dtype=np.int64)
    stall = np.zeros(len(regions), dtype=np.int64)
    rounds = 0
    while True:
        fine = qvals.sum(axis=1)
        err = np.abs(fine - coarse)
        with np.errstate(invalid="ignore"):
            noisy = (stall >= STALL_LEVELS) & (err <= NOISE_MAX_RELATIVE * np.abs(fine))
        val_c = np.bincount(owner, weights=fine, minlength=k)
        err_c = _cell_errors(owner, err, noisy, k)[0]
        contrib, total = _contributions(val_c, err_c, n)
        if not np.isfinite(total):
            stop = "non-finite pdf"
            break
        if total <= tau:
            stop = "tolerance"
            break
        # Refine the largest contributors until the rest would sum to at most tau / 2; within a
        # picked cell, only the regions that carry its error (and are neither noise nor too deep).
        order_c = np.argsort(contrib)[::-1]
        rest = total - np.cumsum(contrib[order_c])
        n_pick = int(np.searchsorted(-rest, -0.5 * tau)) + 1
        pick = np.zeros(k, dtype=bool)
        pick[order_c[:n_pick]] = True
        carrying = pick[owner] & (err > 1e-3 * err_c[owner])
        refine = carrying & ~noisy & (depth < max_level)
        if not np.any(refine):
            if np.any(carrying & (depth >= max_level)):
                stop = "max_level"
            else:
                stop = "noise floor" if np.any(carrying & noisy) else "no refinable error"
            break
        n_new = 4 * int(np.count_nonzero(refine))
        if ev.evaluations + 4 * n_new * order**2 > max_evaluations:
            stop = "max_evaluations"
            break
        children = _quarters(regions[refine]).reshape(-1, 5)
        c_coarse = qvals[refine].reshape(-1)
        c_q = ev.integrate(_quarters(children).reshape(-1, 5)).reshape(-1, 4)
        c_err = np.abs(c_q.sum(axis=1) - c_coarse)
        # Siblings' summed error against their parent's tells smooth (<< 1), a jump (~1/2) and
        # rounding noise (~1) apart.
        with np.errstate(invalid="ignore"):
            grown = c_err.reshape(-1, 4).sum(axis=1) >= STALL_RATIO * err[refine]
        c_stall = np.repeat(np.where(grown, stall[refine] + 1, 0), 4)
        keep = ~refine
        regions = np.concatenate([regions[keep], children])
        owner = np.concatenate([owner[keep], np.repeat(owner[refine], 4)])
        coarse = np.concatenate([coarse[keep], c_coarse])
        qvals = np.concatenate([qvals[keep], c_q])
        depth = np.concatenate([depth[keep], np.repeat(depth[refine] + 1, 4)])
        stall = np.concatenate([stall[keep], c_stall])
        rounds += 1
        now = time.perf_counter()
        if next_note is not None and now >= next_note:
            print(
                f"bsdfcheck: {label or 'integration'}: integrating the pdf over {k} cells, round {rounds}, "
                f"{ev.evaluations:.3g} pdf evaluations in {now - t0:.0f} s, error bound {total:.3g} "
                f"(target {tau:g}), {n_new} regions refined, {int(np.count_nonzero(noisy))} noise-limited",
                file=sys.stderr,
                flush=True,
            )
            next_note = now + float(notify_after_s or NOTIFY_AFTER_S)
    done_val = np.bincount(owner, weights=fine, minlength=k)
    done_err, done_noise = _cell_errors(owner, err, noisy, k)
    bound = _contributions(done_val, done_err, n)[1]
    converged = bool(np.isfinite(bound) and bound <= tau)
    level = int(depth.max()) + 1 if len(depth) else 0
    return CellIntegrals(values=done_val, errors=done_err, evaluations=ev.evaluations, converged=converged,
                         max_level=level, bound=float(bound), tau=float(tau), noise_errors=done_noise,
                         stop_reason=stop, runtime_s=time.perf_counter() - t0)
