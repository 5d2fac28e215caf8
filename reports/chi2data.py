"""Arrays of a chi2 result for reports: observed, expected and residual over the domain.

A chi2 result's ``data`` holds the flat histograms (index ``iz * n_phi + iphi``) with the cell
edges in ``phi`` and ``z = cos theta``; this module reshapes them to ``(n_z, n_phi)`` grids and
derives the residual ``(obs - exp) / sqrt(exp)`` (the signed root of a cell's Pearson term,
docs/math.md 5) and the densities per steradian.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass
class Chi2Grids:
    """A chi2 histogram as 2D grids; row ``iz`` is the band ``z_edges[iz] .. z_edges[iz + 1]``.

    Attributes
    ----------
    observed, expected, residual : ndarray
        ``(n_z, n_phi)`` counts and residuals. ``residual`` is 0 where both counts are 0 and
        ``+inf`` where samples fell into a cell with expected count 0 (a hard failure).
    phi_edges, z_edges : ndarray
        Cell edges (radians; cos theta).
    samples : int
        ``N``, the number of samples.
    frame : ndarray or None
        Rotation of the domain (rows are the local axes) or None for the surface frame.
    """

    observed: np.ndarray
    expected: np.ndarray
    residual: np.ndarray
    phi_edges: np.ndarray
    z_edges: np.ndarray
    samples: int
    frame: np.ndarray | None = None
    absorbed_observed: int = 0
    absorbed_expected: float = 0.0

    @property
    def cell_area(self) -> np.ndarray:
        """Solid angle of each cell, ``dphi dz`` (``d omega = dz dphi``, bsdfcheck.domain)."""
        return np.outer(np.diff(self.z_edges), np.diff(self.phi_edges))

    def density(self, counts: np.ndarray) -> np.ndarray:
        """Counts per sample and steradian: the mean pdf over each cell for the expected counts."""
        n = max(int(self.samples), 1)
        return counts / (n * self.cell_area)

    def occupied_rows(self) -> slice:
        """The z bands from the first to the last one with any observed or expected count."""
        rows = np.flatnonzero((self.observed.sum(axis=1) > 0) | (self.expected.sum(axis=1) > 0))
        if rows.size == 0:
            return slice(0, self.observed.shape[0])
        return slice(int(rows[0]), int(rows[-1]) + 1)


def residuals(observed: np.ndarray, expected: np.ndarray) -> np.ndarray:
    """``(obs - exp) / sqrt(exp)``; 0 where both are 0, ``+inf`` where only ``exp`` is 0."""
    observed = np.asarray(observed, dtype=np.float64)
    expected = np.asarray(expected, dtype=np.float64)
    out = np.zeros(np.broadcast(observed, expected).shape)
    pos = expected > 0.0
    # Signed square root of the cell's Pearson term (obs - exp)^2 / exp (docs/math.md 5).
    out[pos] = (observed[pos] - expected[pos]) / np.sqrt(expected[pos])
    out[~pos & (observed > 0.0)] = np.inf
    return out


def has_histogram(result: dict[str, Any]) -> bool:
    """True when a result dict carries a chi2-style histogram in ``data``."""
    data = result.get("data") or {}
    return all(k in data for k in ("shape", "phi_edges", "z_edges", "observed", "expected"))


def chi2_grids(result: dict[str, Any]) -> Chi2Grids:
    """Reshape the histogram of a chi2 result dict (``CheckResult.to_dict()``) into grids.

    Raises
    ------
    ValueError
        If the data is missing or its sizes disagree with ``shape``.
    """
    data = result.get("data") or {}
    if not has_histogram(result):
        raise ValueError("result has no histogram data (data.shape/phi_edges/z_edges/observed/expected)")
    n_z, n_phi = (int(v) for v in data["shape"])
    obs = np.asarray(data["observed"], dtype=np.float64)
    exp = np.asarray([np.nan if v is None else v for v in data["expected"]], dtype=np.float64)
    if obs.size != n_z * n_phi or exp.size != n_z * n_phi:
        raise ValueError(f"histogram sizes {obs.size}/{exp.size} do not match shape {n_z}x{n_phi}")
    exp = np.where(np.isfinite(exp), exp, 0.0)
    obs2, exp2 = obs.reshape(n_z, n_phi), exp.reshape(n_z, n_phi)
    frame = data.get("frame")
    return Chi2Grids(
        observed=obs2,
        expected=exp2,
        residual=residuals(obs2, exp2),
        phi_edges=np.asarray(data["phi_edges"], dtype=np.float64),
        z_edges=np.asarray(data["z_edges"], dtype=np.float64),
        samples=int(result.get("samples") or 0),
        frame=None if frame is None else np.asarray(frame, dtype=np.float64).reshape(3, 3),
        absorbed_observed=int(data.get("absorbed_observed") or 0),
        absorbed_expected=float(data.get("absorbed_expected") or 0.0),
    )
