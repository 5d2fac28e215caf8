"""Per-cell integration of a pdf with an error bound that tightens with the sample count.

Expected counts are ``N`` times the integral of ``pdf(wi, .)`` over each cell. An integration error
``delta_c`` in cell ``c`` moves Pearson's statistic by about ``(N delta_c)^2 / E_c``
(docs/math.md 5), so the tolerance of each cell is chosen such that the sum of those terms stays
below ``tau`` (default 0.1, against a statistic whose standard deviation is ``sqrt(2 dof)``).

The integrator is globally adaptive and vectorized over all cells: a region of a cell (in
``(phi, s)`` coordinates with ``z = +-(1 - s^2)``, which keeps the integrand smooth at the poles)
is integrated by a tensor Gauss-Legendre rule (nodes from ``numpy.polynomial.legendre.leggauss``)
on the whole region and on its four quarters; the difference bounds the error of the coarse
rule and is kept as the (conservative) error of the finer one. While the bound on the shift of
the statistic exceeds ``tau``, the regions of the cells contributing most are split and
evaluated again (globally adaptive cubature in the manner of Genz & Malik 1980).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.polynomial.legendre import leggauss

from .domain import Domain

PdfFn = Callable[[np.ndarray], np.ndarray]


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
        Whether every cell met its tolerance before ``max_level``.
    max_level : int
        Deepest subdivision level that was used.
    """

    values: np.ndarray
    errors: np.ndarray
    evaluations: int
    converged: bool
    max_level: int

    @property
    def total(self) -> float:
        """Integral of the pdf over the whole domain."""
        return float(np.sum(self.values))

    @property
    def total_error(self) -> float:
        """Bound on the error of :attr:`total` (sum of cell bounds)."""
        return float(np.sum(self.errors))

    def chi2_bound(self, n_samples: int) -> float:
        """Bound on how far integration error can move Pearson's statistic at ``n_samples``.

        ``sum_c (N err_c)^2 / max(E_c, 1)`` over the spatial cells plus the absorbed cell, whose
        expected probability ``1 - total`` carries the summed error.
        """
        return _contributions(self.values, self.errors, float(n_samples))[1]


def _gl_rule(order: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = leggauss(order)
    # Map to [0, 1].
    return 0.5 * (x + 1.0), 0.5 * w


# Regions are rows (phi0, phi1, s0, s1, hemisphere) where z = hemisphere * (1 - s^2): the
# substitution removes the sqrt(1 - z) singularity that directions have at the poles in (phi, z)
# coordinates (d omega = dphi dz = 2 s dphi ds), so Gauss-Legendre converges fast there too.
def _to_s(z: np.ndarray, hemi: np.ndarray | float) -> np.ndarray:
    return np.sqrt(np.maximum(1.0 - hemi * z, 0.0))


def _rule_on(regions: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes (phi, z) and weights of the tensor rule on each region, shape (R, order^2)."""
    x, w = _gl_rule(order)
    p0, p1, s0, s1, hemi = regions.T
    dp = (p1 - p0)[:, None]
    ds = (s1 - s0)[:, None]
    px = (p0[:, None, None] + dp[:, :, None] * x[None, :, None]).repeat(order, axis=2)
    sx = s0[:, None] + ds * x[None, :]  # (R, order)
    zx = (hemi[:, None] * (1.0 - sx**2))[:, None, :].repeat(order, axis=1)
    jac = 2.0 * sx * ds  # |dz/ds| ds
    ww = (w[:, None] * w[None, :])[None] * dp[:, :, None] * jac[:, None, :]
    r = len(regions)
    return px.reshape(r, -1), zx.reshape(r, -1), ww.reshape(r, -1)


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


def _initial_regions(domain: Domain) -> tuple[np.ndarray, np.ndarray]:
    """One region per cell and hemisphere part (a cell straddling z = 0 gives two)."""
    cells = domain.cell_bounds()
    rows, owner = [], []
    for hemi, lo, hi in ((1.0, 0.0, 1.0), (-1.0, -1.0, 0.0)):
        z0 = np.clip(cells[:, 2], lo, hi)
        z1 = np.clip(cells[:, 3], lo, hi)
        part = z1 > z0
        sa, sb = _to_s(z0[part], hemi), _to_s(z1[part], hemi)
        s_lo, s_hi = np.minimum(sa, sb), np.maximum(sa, sb)
        rows.append(np.stack([cells[part, 0], cells[part, 1], s_lo, s_hi, np.full(part.sum(), hemi)], -1))
        owner.append(np.nonzero(part)[0])
    return np.concatenate(rows), np.concatenate(owner)


class _Evaluator:
    """Evaluates the pdf on the nodes of many regions, in bounded batches."""

    def __init__(self, pdf_fn: PdfFn, domain: Domain, order: int, batch_points: int):
        self.pdf_fn = pdf_fn
        self.domain = domain
        self.order = order
        self.batch_points = batch_points
        self.evaluations = 0

    def integrate(self, regions: np.ndarray) -> np.ndarray:
        out = np.empty(len(regions))
        per = self.order**2
        step = max(1, self.batch_points // per)
        for start in range(0, len(regions), step):
            part = regions[start : start + step]
            px, zx, ww = _rule_on(part, self.order)
            wo = self.domain.direction(px.ravel(), zx.ravel())
            vals = np.asarray(self.pdf_fn(wo), dtype=np.float64).reshape(px.shape)
            self.evaluations += vals.size
            out[start : start + step] = np.sum(vals * ww, axis=1)
        return out


def _contributions(values, errors, n: float) -> tuple[np.ndarray, float]:
    """Per-cell share of the chi2 shift bound and the absorbed cell's term (see CellIntegrals)."""
    expected = np.maximum(n * values, 1.0)
    per_cell = (n * errors) ** 2 / expected
    absorbed = max(n * (1.0 - float(values.sum())), 1.0)
    total_err = float(errors.sum())
    # Share of the absorbed term attributed to each cell, proportional to its error.
    per_cell = per_cell + (n * n * total_err / absorbed) * errors
    return per_cell, float(per_cell.sum())


def integrate_cells(
    pdf_fn: PdfFn,
    domain: Domain,
    n_samples: int,
    tau: float = 0.1,
    order: int = 4,
    max_level: int = 12,
    batch_points: int = 1 << 19,
) -> CellIntegrals:
    """Integrate ``pdf_fn`` over every cell of ``domain`` to the accuracy ``n_samples`` needs.

    Globally adaptive: after each round the bound ``sum_c (N err_c)^2 / E_c`` (plus the absorbed
    cell's term) is computed from the current estimates; while it exceeds ``tau``, the regions of
    the cells that contribute most are split in four and integrated again.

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

    Returns
    -------
    CellIntegrals
    """
    ev = _Evaluator(pdf_fn, domain, order, batch_points)
    k = domain.n_cells
    n = float(n_samples)
    done_val = np.zeros(k)
    done_err = np.zeros(k)

    regions, owner = _initial_regions(domain)
    coarse = ev.integrate(regions)
    level = 0
    converged = True
    while len(regions):
        quarters = _quarters(regions)
        qvals = ev.integrate(quarters.reshape(-1, 5)).reshape(-1, 4)
        fine = qvals.sum(axis=1)
        err = np.abs(fine - coarse)
        val_c = done_val + np.bincount(owner, weights=fine, minlength=k)
        err_c = done_err + np.bincount(owner, weights=err, minlength=k)
        contrib, total = _contributions(val_c, err_c, n)
        if total <= tau or level >= max_level:
            converged = total <= tau
            refine = np.zeros(len(regions), dtype=bool)
        else:
            # Refine the largest contributors until the rest would sum to at most tau / 2.
            order_c = np.argsort(contrib)[::-1]
            rest = total - np.cumsum(contrib[order_c])
            n_pick = int(np.searchsorted(-rest, -0.5 * tau)) + 1
            pick = np.zeros(k, dtype=bool)
            pick[order_c[:n_pick]] = True
            # Within a picked cell, split only the regions that carry its error.
            refine = pick[owner] & (err > 1e-3 * err_c[owner])
        accept = ~refine
        np.add.at(done_val, owner[accept], fine[accept])
        np.add.at(done_err, owner[accept], err[accept])
        regions = quarters[refine].reshape(-1, 5)
        coarse = qvals[refine].reshape(-1)
        owner = np.repeat(owner[refine], 4)
        level += 1
    return CellIntegrals(values=done_val, errors=done_err, evaluations=ev.evaluations, converged=converged,
                         max_level=level)
