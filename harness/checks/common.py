"""Helpers shared by the checks: chunked sampling, bound pdf/eval functions, domains, directions."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from bsdfcheck.reference_impl.geometry import spherical as spherical  # the checks' direction helper (re-export)

from ..domain import Domain, sphere_domain
from .base import CheckContext

CHUNK = 1 << 18
DEFAULT_GRID = (100, 50)


def check_domain(ctx: CheckContext) -> Domain:
    """The chi2 default grid, or the lobe-adapted domain for narrow lobes (chosen from the material)."""
    from ..lobe_domain import maybe_lobe_domain

    n_phi, n_z = ctx.options.get("grid", DEFAULT_GRID)
    return maybe_lobe_domain(ctx, sphere_domain(int(n_phi), int(n_z)))


def bound_pdf(ctx: CheckContext, wi: np.ndarray | None = None):
    """``wo -> pdf(wi, wo)`` through the adapter."""
    wi = ctx.wi_vector if wi is None else wi

    def fn(wo: np.ndarray) -> np.ndarray:
        return ctx.adapter.pdf(np.broadcast_to(wi, wo.shape).copy(), wo)

    return fn


def iter_samples(
    ctx: CheckContext, n: int, seed: int | None = None, wi: np.ndarray | None = None, chunk: int = CHUNK
) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """Yield ``(wi, u, wo, pdf, weight)`` chunks of ``n`` samples drawn with ``numpy`` from ``seed``."""
    rng = np.random.default_rng(ctx.seed if seed is None else seed)
    wi = ctx.wi_vector if wi is None else wi
    done = 0
    while done < n:
        m = min(chunk, n - done)
        u = rng.random((m, 2))
        w = np.broadcast_to(wi, (m, 3)).copy()
        wo, pdf, weight = ctx.adapter.sample(w, u)
        yield w, u, wo, pdf, weight
        done += m


def failed_mask(wo: np.ndarray, pdf: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Failed samples as chi2 counts them: pdf <= 0 or non-finite, weight == 0, or non-finite wo."""
    return ~np.isfinite(pdf) | (pdf <= 0.0) | (weight == 0.0) | ~np.all(np.isfinite(wo), axis=1)


def protocol_failed(pdf: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """Samples the adapter marked as failed (``pdf == 0`` or ``weight == 0``, the protocol's rule)."""
    return (pdf == 0.0) | (weight == 0.0)


def vec_list(v: np.ndarray) -> list[float]:
    """A direction as a plain list (for the worst-sample records)."""
    return [float(x) for x in np.asarray(v, dtype=np.float64).ravel()]
