"""The incident directions a scene's BSDF is tested from: weighted quantiles of its first-hit directions.

:func:`choose_wi` turns the (M, 2) first-hit directions of one BSDF (theta_i, phi_i in degrees, in its
local shading frame) and their pixel weights into a few test directions:

- ``n`` (default 4) weighted theta quantiles at the levels ``(k + 1/2) / n``: the directions split into
  ``n`` groups of equal weight by theta, and each group is represented by its median theta; the group's
  phi is its weighted median phi (phi in [0, 360)). Four groups cover the body of the distribution at
  equal weight while keeping the task count (each wi is a run of every check) small;
- plus the most grazing direction seen (the largest theta with a positive weight, with its phi): samplers
  and pdfs fail first near the horizon, and a quantile never reaches the tail.

Directions closer than 0.5 degrees in theta and phi are merged (a flat scene seen head-on gives one).
"""

from __future__ import annotations

import numpy as np

#: Theta quantile groups per BSDF (plus the most grazing direction).
DEFAULT_QUANTILES = 4
_MERGE_DEG = 0.5


def weighted_quantile(values: np.ndarray, weights: np.ndarray, q: np.ndarray | float) -> np.ndarray:
    """Weighted quantile: the smallest value whose cumulative weight share reaches ``q`` (inverse CDF).

    With unit weights this is ``numpy.quantile(values, q, method="inverted_cdf")``.
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    w = np.asarray(weights, dtype=np.float64).ravel()
    order = np.argsort(v, kind="stable")
    v, w = v[order], w[order]
    cdf = np.cumsum(w)
    total = cdf[-1]
    idx = np.searchsorted(cdf, np.asarray(q, dtype=np.float64) * total, side="left")
    return v[np.clip(idx, 0, len(v) - 1)]


def choose_wi(wi: np.ndarray, weights: np.ndarray | None = None,
              n: int = DEFAULT_QUANTILES) -> list[tuple[float, float]]:
    """Test directions ``[(theta_deg, phi_deg), ...]`` for one BSDF from its first-hit directions.

    Parameters
    ----------
    wi
        (M, 2) theta_deg, phi_deg of the first hits in the BSDF's shading frame.
    weights
        (M,) pixel weights (default 1 each); directions of weight 0 are ignored.
    n
        Theta quantile groups (module docstring); the most grazing direction is added to them.

    Returns
    -------
    list of (theta, phi)
        Sorted by theta, rounded to 0.01 degree; empty when there is no direction of positive weight.
    """
    a = np.asarray(wi, dtype=np.float64).reshape(-1, 2)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    if len(w) != len(a):
        raise ValueError(f"choose_wi: {len(a)} directions but {len(w)} weights")
    keep = (w > 0) & np.isfinite(a).all(axis=1)
    a, w = a[keep], w[keep]
    if not len(a):
        return []
    theta, phi = a[:, 0], np.mod(a[:, 1], 360.0)
    order = np.argsort(theta, kind="stable")
    theta, phi, w = theta[order], phi[order], w[order]
    cdf = np.cumsum(w) / w.sum()
    out: list[tuple[float, float]] = []
    n = max(int(n), 1)
    for k in range(n):
        lo, hi = k / n, (k + 1) / n
        group = (cdf > lo - 1e-12) & (np.concatenate([[0.0], cdf[:-1]]) < hi - 1e-12)
        if not group.any():
            continue
        t = float(weighted_quantile(theta, w, (k + 0.5) / n))
        p = float(weighted_quantile(phi[group], w[group], 0.5))
        out.append((t, p))
    g = int(np.argmax(theta))  # the most grazing direction seen (the last of the largest theta)
    g = int(np.flatnonzero(theta == theta[g])[-1])
    out.append((float(theta[g]), float(phi[g])))
    merged: list[tuple[float, float]] = []
    for t, p in sorted(out):
        if merged and abs(t - merged[-1][0]) < _MERGE_DEG and _phi_gap(p, merged[-1][1]) < _MERGE_DEG:
            merged[-1] = (t, p)  # sorted by theta: keep the more grazing of the two
            continue
        merged.append((t, p))
    return [(round(t, 2), round(p, 2) % 360.0) for t, p in merged]


def _phi_gap(a: float, b: float) -> float:
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def theta_range(wi: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, float] | None:
    """(min, max) theta of the directions of positive weight, or None."""
    a = np.asarray(wi, dtype=np.float64).reshape(-1, 2)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, dtype=np.float64).ravel()
    t = a[w > 0, 0]
    return (float(t.min()), float(t.max())) if t.size else None
