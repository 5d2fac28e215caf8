"""Per-cell integration of a pdf with an error bound that tightens with the sample count.

Expected counts are ``N`` times the integral of ``pdf(wi, .)`` over each cell. An integration error
``delta_c`` in cell ``c`` moves Pearson's statistic by about ``(N delta_c)^2 / E_c``
(REFERENCE.md 5), so the tolerance of each cell is chosen such that the sum of those terms stays
below ``tau`` (default 0.1, against a statistic whose standard deviation is ``sqrt(2 dof)``).

The integrator is adaptive and vectorized over all cells: a cell (in ``(phi, z)`` coordinates,
where ``d omega = dz dphi``) is integrated by a tensor Gauss-Legendre rule (nodes from
``numpy.polynomial.legendre.leggauss``) on the whole region and on its four quarters; the
difference estimates the error. Regions whose error exceeds their share of the cell tolerance
are split, and only those are evaluated again (adaptive cubature, e.g. Genz & Malik 1980).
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
        n = float(n_samples)
        expected = np.maximum(n * self.values, 1.0)
        bound = float(np.sum((n * self.errors) ** 2 / expected))
        absorbed = max(n * (1.0 - self.total), 1.0)
        return bound + (n * self.total_error) ** 2 / absorbed


def _gl_rule(order: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = leggauss(order)
    # Map to [0, 1].
    return 0.5 * (x + 1.0), 0.5 * w


def _rule_on(regions: np.ndarray, order: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nodes (phi, z) and weights of the tensor rule on each region, shape (R, order^2)."""
    x, w = _gl_rule(order)
    p0, p1, z0, z1 = regions.T
    dp = (p1 - p0)[:, None]
    dz = (z1 - z0)[:, None]
    px = (p0[:, None, None] + dp[:, :, None] * x[None, :, None]).repeat(order, axis=2)
    zx = (z0[:, None, None] + dz[:, :, None] * x[None, None, :]).repeat(order, axis=1)
    ww = (w[:, None] * w[None, :])[None] * (dp * dz)[:, :, None]
    r = len(regions)
    return px.reshape(r, -1), zx.reshape(r, -1), ww.reshape(r, -1)


def _quarters(regions: np.ndarray) -> np.ndarray:
    """Split each region into 4 quarters; result shape (R, 4, 4)."""
    p0, p1, z0, z1 = regions.T
    pm, zm = 0.5 * (p0 + p1), 0.5 * (z0 + z1)
    q = np.stack(
        [
            np.stack([p0, pm, z0, zm], -1),
            np.stack([pm, p1, z0, zm], -1),
            np.stack([p0, pm, zm, z1], -1),
            np.stack([pm, p1, zm, z1], -1),
        ],
        axis=1,
    )
    return q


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
    cells = domain.cell_bounds()
    k = len(cells)
    area = (cells[:, 1] - cells[:, 0]) * (cells[:, 3] - cells[:, 2])

    values = np.zeros(k)
    errors = np.zeros(k)

    regions = cells
    owner = np.arange(k)
    coarse = ev.integrate(regions)
    tol_cell = None
    level = 0
    converged = True
    n = float(n_samples)
    while len(regions):
        quarters = _quarters(regions)
        qvals = ev.integrate(quarters.reshape(-1, 4)).reshape(-1, 4)
        fine = qvals.sum(axis=1)
        err = np.abs(fine - coarse)
        if tol_cell is None:
            # Tolerance per cell from a first estimate of its probability: the sum over the
            # K cells of (N tol)^2 / (N P) must stay below tau (REFERENCE.md 5).
            p_est = np.maximum(np.abs(fine), 5.0 / n)
            nonzero = max(int(np.count_nonzero(fine > 0.0)), 1)
            tol_cell = np.sqrt(tau * p_est / (nonzero * n))
            # An exactly-zero cell (e.g. below the horizon) needs no more than a few nodes.
            tol_cell = np.maximum(tol_cell, 1e-300)
        reg_area = (regions[:, 1] - regions[:, 0]) * (regions[:, 3] - regions[:, 2])
        tol_reg = tol_cell[owner] * reg_area / area[owner]
        accept = err <= tol_reg
        if level >= max_level:
            if not np.all(accept):
                converged = False
            accept[:] = True
        np.add.at(values, owner[accept], fine[accept])
        np.add.at(errors, owner[accept], err[accept])
        keep = ~accept
        regions = quarters[keep].reshape(-1, 4)
        coarse = qvals[keep].reshape(-1)
        owner = np.repeat(owner[keep], 4)
        level += 1
    return CellIntegrals(values=values, errors=errors, evaluations=ev.evaluations, converged=converged, max_level=level)
